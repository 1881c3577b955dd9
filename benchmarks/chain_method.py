"""Chains in one process, vectorised against one after another
(fitting.bayes.sample's chain_method), on the full calibration (the
recommended model, nested+inputs, data/calibration_targets.csv).

    python benchmarks/chain_method.py                # 2 x (10 + 10), then 2 x (150 + 150)
    python benchmarks/chain_method.py --draws 10     # the short run only

For each method (one after the other in the same run; measured with
JAX_COMPILATION_CACHE_DIR set, so that later runs read the MAP fit's program
from the cache): wall time, the sampling time (for a short
run almost all compilation) and the mean leapfrog steps; then the ratio of
sequential to vectorised sampling time for each length. 2026-12-19, this 2-core
CPU: 2 x (10 + 10) 44.3 s sequential against 79.8 s vectorised (0.56), 2 x (150 + 150)
226.2 s against 217.5 s (1.04).
"""

import argparse
import time

from hipjax import data
from fitting import bayes


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--draws", type=int, action="append",
                    help="draws (and as many warm-up iterations) per chain; repeatable "
                         "(default: 10 and 150)")
    ap.add_argument("--chains", type=int, default=2)
    args = ap.parse_args(argv)
    cal = bayes.prepare(data.load_calibration_targets(), law="nested", inputs=True)
    times = {}
    for method in ("vectorized", "sequential"):
        for draws in args.draws or (10, 150):
            t0 = time.time()
            r = bayes.sample(cal, chains=args.chains, draws=draws, warmup=draws, workers=1,
                             chain_method=method)
            times[method, draws] = r.sampling_time_s
            print(f"{method:10s} {args.chains} x ({draws} + {draws}): "
                  f"wall {time.time() - t0:.1f} s, sampling {r.sampling_time_s:.1f} s, "
                  f"mean leapfrog {r.mean_leapfrog_steps:.1f}",
                  flush=True)
    for draws in args.draws or (10, 150):
        print(f"sequential / vectorised sampling time, {draws} draws: "
              f"{times['sequential', draws] / times['vectorized', draws]:.2f}")


if __name__ == "__main__":
    main()
