"""Accuracy on thin, light and stiff floors: hipjax with and without its per-subject
time steps, against SciPy LSODA at rtol 1e-10 (hipjax/reference.py).

    python benchmarks/wide_domain.py [--n 200] [--seed 5]

Subjects are drawn from hipjax.synthetic.wide (the domain is in its docstring).
"""

import argparse
import sys
import time

import jax
import numpy as np


import hipjax  # noqa: E402,F401
from hipjax import reference, synthetic  # noqa: E402
from hipjax import runner  # noqa: E402


def references(q, window):
    out = []
    for i in range(q.effective_mass_kg.size):
        m_f, k_f = q.floor_mass_kg[i], q.floor_stiffness_N_per_m[i]
        floor = (m_f, k_f, 2 * q.floor_damping_ratio[i] * np.sqrt(k_f * m_f))
        out.append(reference.peak_force(q.effective_mass_kg[i], q.velocity_m_s[i],
                                        q.stiffness_N_per_m[i], q.thickness_m[i],
                                        q.damping_N_s_per_m[i], q.stage3_factor[i],
                                        floor=floor, method="LSODA", window=window)[0])
    return np.array(out)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=200)
    ap.add_argument("--seed", type=int, default=5)
    args = ap.parse_args(argv)
    p = synthetic.wide(args.n, args.seed)
    cfg = runner.config(p, spring="exact")
    window = cfg.n_steps * cfg.dt
    t0 = time.perf_counter()
    ref = references(jax.tree.map(np.asarray, p), window)
    print(f"reference: {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    print(f"{args.n} subjects (seed {args.seed}); LSODA rtol 1e-10 over [0, {window:.3f} s]\n")
    print("| spring | time step | max error | median | rows > 1e-3, unflagged | flagged |")
    print("|---|---|---|---|---|---|")
    for spring in ("exact", "smooth"):
        c = runner.config(p, spring=spring)
        plain = np.asarray(runner.kernel(p, c).peak_force_N)
        runner.simulate_batch(p, c, progress=False)  # compile
        t0 = time.perf_counter()
        res = runner.simulate_batch(p, c, progress=False)
        seconds = time.perf_counter() - t0
        for name, value, flagged in ((f"{c.dt:g} s for all", plain, np.zeros(args.n, bool)),
                                     ("per subject (default)", res.peak_force_N,
                                      ~res.step_resolved)):
            err = np.abs(value / ref - 1)[~flagged]
            print(f"| {spring} | {name} | {err.max():.2e} | {np.median(err):.2e} | "
                  f"{int(np.sum(err > 1e-3))} | {int(flagged.sum())} |")
        level = np.round(np.log2(c.dt / res.time_step_s)).astype(int)
        print(f"{spring}: subjects per level {np.bincount(level).tolist()}, mean step "
              f"multiple {np.mean(2.0**level):.2f}, planned run {seconds:.2f} s",
              file=sys.stderr)


if __name__ == "__main__":
    main()
