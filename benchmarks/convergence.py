"""Convergence study behind hipjax's defaults (time step, smoothing width,
Newton iterations), against the SciPy DOP853 reference at rtol 1e-10 with the
exact piecewise spring (hipjax/reference.py).

    python benchmarks/convergence.py [--n 40] [--out benchmarks/convergence.md]

Subjects span the issue's input range: BMI 17-38, both sexes, every floor,
damping 150-1100 N s/m, velocity 0.8-4 m/s, third-stage factor 2.74 and 3.36.
"""

import argparse
import sys
import time
from pathlib import Path

import jax
import numpy as np


import hipjax  # noqa: E402,F401
from hipjax import reference  # noqa: E402
from hipjax.synthetic import cases as random_subjects  # noqa: E402
from hipjax.synthetic import floor_tuple  # noqa: E402
from hipjax.synthetic import one as inputs  # noqa: E402
from hipjax import runner  # noqa: E402


def batch_of(cases):
    ps = [inputs(m, v, k, stt, c, t3, floor=floor_tuple(f)) for m, v, k, stt, c, t3, f in cases]
    return jax.tree.map(lambda *xs: np.stack(xs), *ps)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=40)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    cases = random_subjects(args.seed, args.n)
    t0 = time.perf_counter()
    refs = np.array([reference.peak_force(m, v, k, stt, c, t3, floor=floor_tuple(f))[0]
                     for m, v, k, stt, c, t3, f in cases])
    print(f"reference: {args.n} subjects in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    batch = batch_of(cases)
    lines = ["| dt (s) | width (m) | Newton its | scheme | max rel. error | median "
             "| all peaks reached |",
             "|---|---|---|---|---|---|---|"]

    def row(dt, width, its, scheme="monolithic"):
        cfg = runner.config(batch, dt=dt, width_m=width if width else 1.0,
                           spring="exact" if width is None else "smooth",
                           scheme=scheme)._replace(newton_iterations=its)
        res = runner.kernel(batch, cfg)
        err = np.abs(np.asarray(res.peak_force_N) / refs - 1)
        lines.append(f"| {dt:g} | {width if width else 'exact'} | {its} | {scheme} | "
                     f"{err.max():.2e} | {np.median(err):.2e} | {bool(np.all(res.peak_reached))} |")
        print(lines[-1], file=sys.stderr)
        return err

    for dt in (2e-4, 1e-4, 5e-5, 2.5e-5, 1e-5):
        row(dt, 1e-5, 3)
    for width in (None, 1e-3, 1e-4, 1e-5, 1e-6):
        row(5e-5, width, 3)
    for its in (1, 2, 3, 4, 6):
        row(5e-5, 1e-5, its)
    for dt in (1e-4, 5e-5, 2.5e-5, 1e-5):
        row(dt, 1e-5, 3, "partitioned")
    text = "\n".join(lines)
    print(text)
    if args.out:
        Path(args.out).write_text(text + "\n")


if __name__ == "__main__":
    main()
