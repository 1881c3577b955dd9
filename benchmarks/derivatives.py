"""Accuracy of the peak's derivatives: hipjax (forward-mode autodiff of the discrete
model, with the refined peak or the grid maximum) against central differences of the
SciPy reference's peak (hipjax/reference.py, DOP853 at rtol 1e-10).

    python benchmarks/derivatives.py [--n 12] [--seed 7]

Errors are in elasticity units, |dF/dp - FD| p / F.
"""

import argparse

import jax
import numpy as np


import hipjax  # noqa: E402,F401
from hipjax import reference  # noqa: E402
from hipjax.synthetic import cases as random_subjects  # noqa: E402
from hipjax.synthetic import floor_tuple  # noqa: E402
from hipjax.synthetic import one as inputs  # noqa: E402
from hipjax import runner  # noqa: E402

FIELDS = {"velocity_m_s": "v", "effective_mass_kg": "m", "stiffness_N_per_m": "k",
          "damping_N_s_per_m": "c", "thickness_m": "stt"}


def reference_peak(x, t3, floor):
    return reference.peak_force(x["m"], x["v"], x["k"], x["stt"], x["c"], t3,
                                floor=floor_tuple(floor))[0]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=12)
    ap.add_argument("--seed", type=int, default=7)
    args = ap.parse_args(argv)
    cases = random_subjects(args.seed, args.n)
    print("| dt (s) | peak | value error max | " + " | ".join(FIELDS) + " |")
    print("|---|---|---|" + "---|" * len(FIELDS))
    for dt in (5e-5, 2.5e-5):
        for refine in (False, True):
            value, deriv = [], {f: [] for f in FIELDS}
            for m, v, k, stt, c, t3, floor in cases:
                x = {"m": m, "v": v, "k": k, "stt": stt, "c": c}
                p = jax.tree.map(lambda a: a[None], inputs(m, v, k, stt, c, t3,
                                                          floor=floor_tuple(floor)))
                cfg = runner.config(p, dt=dt, spring="exact")._replace(refine_peak=refine)
                res = runner.simulate_batch(p, cfg, gradients=tuple(FIELDS), progress=False)
                ref = reference_peak(x, t3, floor)
                value.append(abs(res.peak_force_N[0] / ref - 1))
                for j, (field, key) in enumerate(FIELDS.items()):
                    h = 1e-4 * x[key]
                    up, down = dict(x), dict(x)
                    up[key] += h
                    down[key] -= h
                    fd = (reference_peak(up, t3, floor) - reference_peak(down, t3, floor)) / (2 * h)
                    deriv[field].append(abs(res.gradients[0, j] - fd) * x[key] / ref)
            cells = " | ".join(f"{max(e):.1e} / {np.median(e):.1e}" for e in deriv.values())
            print(f"| {dt:g} | {'refined' if refine else 'grid maximum'} | {max(value):.1e} | "
                  f"{cells} |", flush=True)


if __name__ == "__main__":
    main()
