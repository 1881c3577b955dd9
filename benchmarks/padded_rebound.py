"""How often a padded row's later impact (the body thrown back by a soft,
heavy pad) is harder than the first, whose peak predict reports: random
subjects, falls and floors under random custom pads, their curves run to
1 s (docs/numerics.md, `peak_reached`).

    python benchmarks/padded_rebound.py --n 300 --seed 3
"""

import argparse
import warnings

import numpy as np
import pandas as pd

import hipjax


def rows(n, seed):
    rng = np.random.default_rng(seed)
    f = pd.DataFrame({
        "sex": rng.choice(["F", "M"], n), "height_m": rng.uniform(1.5, 1.9, n),
        "mass_kg": rng.uniform(45, 110, n), "protector": "custom",
        "protector_thickness_m": rng.uniform(0.005, 0.1, n),
        "protector_stiffness_N_per_m": np.exp(rng.uniform(np.log(1e2), np.log(3e4), n)),
        "protector_damping_N_s_per_m": rng.uniform(0, 300, n),
        "protector_mass_kg": rng.uniform(0.02, 5.0, n),
        "fall": rng.choice(["jackknife", "pointmass"], n)})
    f["drop_height_m"] = np.where(f.fall == "pointmass", rng.uniform(0.02, 0.5, n), np.nan)
    f["floor"] = rng.choice(["rigid", "soft"], n)
    return f


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=300)
    ap.add_argument("--seed", type=int, default=3)
    args = ap.parse_args()
    frame = rows(args.n, args.seed)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        table, curves = hipjax.predict(frame, t_end=1.0, trajectory=True, progress=False)
    largest = curves.groupby("row").force_N.max().to_numpy()
    at = curves.loc[curves.groupby("row").force_N.idxmax(), "time_s"].to_numpy()
    later = largest > 1.001 * table.peak_force_N.to_numpy()
    bottomed = table.warnings.str.contains("protector bottomed out").to_numpy()
    ratio = largest[later] / table.peak_force_N.to_numpy()[later]
    print(f"{int(later.sum())} of {args.n} rows reach a later force above the reported peak "
          f"(by 0.1 %): up to {ratio.max() if later.any() else 0:.2f} times it, "
          f"{at[later].min() if later.any() else 0:.2f}-{at[later].max() if later.any() else 0:.2f}"
          f" s after contact; {int((later & bottomed).sum())} of them flagged 'protector "
          "bottomed out'")


if __name__ == "__main__":
    main()
