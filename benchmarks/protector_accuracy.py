"""Accuracy of the layered stack (body, tissue, protector, floor) against the
SciPy reference of hipjax/reference.py (LSODA, rtol 1e-10, the same window),
on random subjects and floors (hipjax.synthetic.past_range) under random pads
of 5-30 mm (and a run with every pad 5-6 mm thin).

    python benchmarks/protector_accuracy.py --n 100 --seed 3
"""

import argparse
import time

import numpy as np

from hipjax import runner
from hipjax.reference import protected_row as reference_row
from hipjax.synthetic import pads as _pads
from hipjax.synthetic import past_range as random_batch


def errors(n, seed, thin, thick):
    p = random_batch(n, seed=seed)
    pads = _pads(n, seed, thin, thick)
    cfg = runner.config(p, spring="exact", protector=pads)
    t0 = time.perf_counter()
    res = runner.simulate_batch(p, cfg, protector=pads, progress=False)
    wall = time.perf_counter() - t0
    err = np.empty(n)
    for i in range(n):
        ref, _ = reference_row(p, pads, i, cfg.n_steps * cfg.dt)
        err[i] = abs(res.peak_force_N[i] / ref - 1)
    return err, res, wall


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=100)
    ap.add_argument("--seed", type=int, default=3)
    args = ap.parse_args()
    print("| pads | rows | max error | median | max, rows not bottomed out | rows > 1e-3 | "
          "bottomed out | flagged | mean steps / default | hipjax s |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for label, thin, thick in (("5-30 mm", 0.005, 0.03), ("5-6 mm", 0.005, 0.006)):
        err, res, wall = errors(args.n, args.seed, thin, thick)
        steps = np.mean(runner.DEFAULT_DT_S / res.time_step_s)
        ok = ~res.protector_bottomed_out
        print(f"| {label} | {args.n} | {err.max():.2g} | {np.median(err):.2g} | "
              f"{err[ok].max():.2g} | {int(np.sum(err > 1e-3))} | "
              f"{int(res.protector_bottomed_out.sum())} | "
              f"{int(np.sum(~res.step_resolved))} | {steps:.1f} | {wall:.1f} |")


if __name__ == "__main__":
    main()
