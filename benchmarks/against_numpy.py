"""hipjax.predict at its defaults against the vectorised NumPy Newmark, in one run.

    python benchmarks/against_numpy.py [--subjects 20000] [--rounds 3]

The issue-22 comparison: a standing-fall cohort (population.cohort, seed 0)
over the five catalogue floors through hipjax.predict at its defaults
(validation, plan, early exit and output included, float64, all CPU cores),
and the same subjects' resolved inputs through baselines.numpy_newmark (the
same monolithic average-acceleration scheme, vectorised over subjects, a
Python loop over steps) at predict's time step to predict's end time. Each
round times both, one after the other; the ratio is the median over rounds
of NumPy's time over predict's in the same round.
"""

import argparse
import statistics
import time

import numpy as np

from hipjax import devices

devices.use_all_cores()

import hipjax  # noqa: E402
from hipjax import api, population, runner  # noqa: E402

import baselines  # noqa: E402  (benchmarks/, this script's folder)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--subjects", type=int, default=20_000)
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args(argv)
    floors = np.array(["rigid", "firm", "semifirm", "semisoft", "soft"])
    frame = population.cohort(args.subjects, seed=0)
    frame = frame.assign(floor=floors[np.arange(len(frame)) % floors.size])
    inputs, *_ = api.prepare(frame)
    cfg = runner.config(inputs, spring="exact")
    x = {f: np.asarray(getattr(inputs, f), float) for f in inputs._fields}

    def with_numpy():
        return baselines.numpy_newmark(
            x["effective_mass_kg"], x["velocity_m_s"], x["stiffness_N_per_m"],
            x["thickness_m"], x["damping_N_s_per_m"], x["stage3_factor"], x["floor_mass_kg"],
            x["floor_stiffness_N_per_m"], x["floor_damping_ratio"], x["rigid"].astype(bool),
            dt=cfg.dt, n_steps=cfg.n_steps, g=float(x["gravity_m_s2"][0]))

    def with_hipjax():
        return hipjax.predict(frame, progress=False)

    def seconds(fn):
        t0 = time.perf_counter()
        out = fn()
        return time.perf_counter() - t0, out

    first, table = seconds(with_hipjax)
    rounds = []
    for _ in range(args.rounds):
        t_np, peaks = seconds(with_numpy)
        t_hip, _ = seconds(with_hipjax)
        rounds.append((t_np, t_hip))
    agree = np.max(np.abs(peaks / table.peak_force_N.to_numpy() - 1))
    ratio = statistics.median(a / b for a, b in rounds)
    print(f"{args.subjects:,} standing falls over five floors, dt {cfg.dt:g} s, "
          f"{cfg.n_steps} steps to predict's end time; {args.rounds} rounds\n")
    print("| method | run (s) | subjects/s | ratio |")
    print("|---|---|---|---|")
    t_np = statistics.median(r[0] for r in rounds)
    t_hip = statistics.median(r[1] for r in rounds)
    print(f"| hipjax.predict at defaults (first call {first:.2f} s) | {t_hip:.3f} | "
          f"{args.subjects / t_hip:,.0f} | 1 |")
    print(f"| NumPy vectorised, loop over steps | {t_np:.3f} | {args.subjects / t_np:,.0f} | "
          f"{ratio:.1f} |")
    print(f"\nLargest relative difference of the peaks: {agree:.1e}.")


if __name__ == "__main__":
    main()
