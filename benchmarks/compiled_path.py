"""The compiled batch path alone, for A/B comparisons between two trees:

    PYTHONPATH=OLD_TREE python benchmarks/compiled_path.py --label before
    python benchmarks/compiled_path.py --label after

10,000 subjects of hipjax.synthetic.standing (catalogue floors), 2,000 fixed
steps, exact spring, float64, on 2 CPU devices and on 1; median of --repeats.
Works with trees from before runner.simulate_batch (devices.simulate_chunked).
"""

import argparse
import time

import numpy as np

from hipjax import devices

devices.use_all_cores(2)
import jax  # noqa: E402

import hipjax  # noqa: E402,F401
from hipjax import runner  # noqa: E402

from hipjax.synthetic import standing as cohort  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--label", default="this tree")
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args(argv)
    inputs = cohort(10_000)
    cfg = runner.config(inputs, dt=5e-5, t_end=0.1, spring="exact")._replace(
        n_steps=2000, early_exit=False)

    def go(devs):
        if hasattr(devices, "simulate_chunked"):
            return devices.simulate_chunked(inputs, cfg, devices=devs, progress=False)
        return runner.simulate_batch(inputs, cfg, devices=devs, progress=False)

    for devs in (jax.local_devices(), jax.local_devices()[:1]):
        go(devs)
        times = []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            go(devs)
            times.append(time.perf_counter() - t0)
        print(f"{args.label}: {len(devs)} device(s): median {np.median(times):.4f} s, "
              f"{2e7 / np.median(times):.3g} subject-steps/s", flush=True)


if __name__ == "__main__":
    main()
