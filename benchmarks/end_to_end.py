"""hipjax.predict end to end on a large cohort, against issue 22's target of
1,000,000 subjects on one floor in at most 5 s:

    python benchmarks/end_to_end.py [--subjects 1000000]

The cohort: population.cohort (seed 0) spread over the five catalogue floors
in turn, predict at its defaults (validation, planning, early exit, risk and
the output frame included), on all CPU cores. Prints the first call
(compilation included) and a second, warm call.
"""

import argparse
import time

from hipjax import devices

devices.use_all_cores()

import jax  # noqa: E402
import numpy as np  # noqa: E402

import hipjax  # noqa: E402
from hipjax import population  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--subjects", type=int, default=1_000_000)
    args = ap.parse_args(argv)
    n = args.subjects
    floors = np.array(["rigid", "firm", "semifirm", "semisoft", "soft"])
    frame = population.cohort(n, seed=0).assign(floor=floors[np.arange(n) % 5])
    times = []
    for _ in range(2):
        t = time.perf_counter()
        hipjax.predict(frame, progress=False)
        times.append(time.perf_counter() - t)
    print(f"{n:,} subjects over five floors, hipjax.predict at defaults on "
          f"{len(jax.local_devices())} devices: first call {times[0]:.1f} s, warm {times[1]:.1f} s")


if __name__ == "__main__":
    main()
