"""Where hipjax.predict spends its time on a large cohort: wall time of a warm
run, and cProfile's top functions by cumulative time (kernel calls against
the Python around them).

    python benchmarks/predict_profile.py [--subjects 200000] [--top 25]

The cohort: rigid-floor adults, 1.5-1.9 m, 50-100 kg, both sexes (seed 0),
predict's defaults. Run it in two trees (PYTHONPATH=...) to compare them.
"""

import argparse
import cProfile
import pstats
import time

from hipjax import devices

devices.use_all_cores()

import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

import hipjax  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--subjects", type=int, default=200_000)
    ap.add_argument("--top", type=int, default=25)
    args = ap.parse_args(argv)
    n = args.subjects
    rng = np.random.default_rng(0)
    frame = pd.DataFrame(dict(sex=rng.choice(["F", "M"], n), height_m=rng.uniform(1.5, 1.9, n),
                              mass_kg=rng.uniform(50, 100, n)))
    hipjax.predict(frame.iloc[:300], progress=False)
    t0 = time.perf_counter()
    hipjax.predict(frame, progress=False)
    print(f"first call: {time.perf_counter() - t0:.2f} s")
    t0 = time.perf_counter()
    hipjax.predict(frame, progress=False)
    print(f"warm call: {time.perf_counter() - t0:.2f} s ({n:,} subjects)")
    profile = cProfile.Profile()
    profile.enable()
    hipjax.predict(frame, progress=False)
    profile.disable()
    pstats.Stats(profile).sort_stats("cumulative").print_stats(args.top)


if __name__ == "__main__":
    main()
