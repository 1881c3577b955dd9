"""A fixed random cohort through every public batch path, saved for a bitwise
comparison between two trees (or a tree before and after a change):

    PYTHONPATH=OLD_TREE python benchmarks/snapshot.py before.npz
    python benchmarks/snapshot.py after.npz
    python benchmarks/snapshot.py --compare before.npz after.npz

--no-step-levels runs every subject at the batch's time step (the plan's other
groupings stay), to compare with a tree that has no per-subject steps.

600 subjects on all floors (catalogue and custom), three fall models; predict
with both springs and both spring laws (gradients with the nested law), 150
of them with a protector (with gradients), the force-time curves of five,
sensitivity.local of twenty, and fitting's calibration problem on Table 3
(loss, gradient and Jacobian at two points).
"""

import argparse
import sys
import warnings

import numpy as np
import pandas as pd


def cohort(n=600, seed=7):
    rng = np.random.default_rng(seed)
    floors = np.array(["rigid", "firm", "semifirm", "semisoft", "soft", "custom"])
    fl = floors[rng.integers(0, 6, n)]
    frame = pd.DataFrame({
        "sex": rng.choice(["M", "F"], n), "height_m": rng.uniform(1.5, 1.9, n),
        "mass_kg": rng.uniform(50, 100, n), "floor": fl,
        "fall": rng.choice(["jackknife", "pointmass", "given"], n)})
    pointmass, given, custom = frame.fall == "pointmass", frame.fall == "given", fl == "custom"
    frame["drop_height_m"] = np.where(pointmass, rng.uniform(0.02, 0.2, n), np.nan)
    frame["velocity_m_s"] = np.where(given, rng.uniform(1, 4, n), np.nan)
    frame["effective_mass_kg"] = np.where(given, rng.uniform(20, 40, n), np.nan)
    frame["floor_stiffness_N_per_m"] = np.where(custom, rng.uniform(5e4, 5e5, n), np.nan)
    frame["floor_thickness_m"] = np.where(custom, rng.uniform(0.01, 0.1, n), np.nan)
    return frame


def snapshot(path):
    import hipjax
    from hipjax import sensitivity

    frame = cohort()
    out = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for spring in ("exact", "smooth"):
            for law in ("nested", "stage"):
                r = hipjax.predict(frame, spring=spring, spring_law=law,
                                   gradients=law == "nested", progress=False)
                for c in r.columns:
                    if r[c].dtype.kind == "f":
                        out[f"{spring}_{law}_{c}"] = r[c].to_numpy()
                out[f"{spring}_{law}_reached"] = r["peak_reached"].to_numpy()
        padded = hipjax.predict(frame.iloc[:150], protector="Safehip Soft", gradients=True,
                                progress=False)
        for c in padded.columns:
            if padded[c].dtype.kind == "f":
                out[f"protector_{c}"] = padded[c].to_numpy()
        for c, v in hipjax.trajectory(frame.iloc[:5]).items():
            out[f"trajectory_{c}"] = v.to_numpy()
        sens = sensitivity.local(frame.iloc[:20])
        for c in sens.columns:
            if sens[c].dtype.kind == "f":
                out[f"sensitivity_{c}"] = sens[c].to_numpy()
        out.update(fitting_snapshot())
    np.savez(path, **out)
    print(f"{len(out)} arrays to {path}")


def fitting_snapshot():
    import jax
    import jax.numpy as jnp

    from fitting import optimize
    from fitting.jobs import calibrate
    from fitting.recover import table3_cases

    problem = calibrate.make_problem(table3_cases(target="experiment"))
    out = {}
    for name, z in (("z0", problem.z0), ("z1", problem.z0 + 0.05)):
        z = jnp.asarray(z)
        value, grad = jax.value_and_grad(problem.loss)(z)
        out[f"fitting_{name}_loss"] = np.asarray(value)
        out[f"fitting_{name}_grad"] = np.asarray(grad)
        out[f"fitting_{name}_residuals"] = np.asarray(problem.residuals(z))
        out[f"fitting_{name}_jacobian"] = np.asarray(problem.jacobian(z))
    result = optimize.fit(problem, n_starts=1, adam_steps=5, lbfgs_steps=5, progress=False)
    out["fitting_fit_z"] = np.asarray(result.z)
    return out


def compare(a, b):
    a, b = np.load(a), np.load(b)
    common = sorted(set(a.files) & set(b.files))
    only = sorted(set(a.files) ^ set(b.files))
    differ = [k for k in common
              if not np.array_equal(a[k], b[k], equal_nan=a[k].dtype.kind == "f")]
    print(f"{len(common)} arrays in both, {len(differ)} differ: {differ}")
    if only:
        print(f"in one file only: {only}")
    return 1 if differ else 0


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("paths", nargs="+")
    ap.add_argument("--compare", action="store_true")
    ap.add_argument("--no-step-levels", action="store_true")
    args = ap.parse_args(argv)
    if args.no_step_levels:
        from hipjax import runner

        runner.MAX_LEVEL = 0
    if args.compare:
        return compare(*args.paths)
    snapshot(args.paths[0])
    return 0


if __name__ == "__main__":
    sys.exit(main())
