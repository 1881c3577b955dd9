"""Job 1, the recovery of the paper's damping: every interpretation of its
open points fitted to Table 3's model column, the best one shipped.

    python -m fitting.jobs recover      # interpretation table + damping table
    python -m fitting.jobs recover --law nested --work A.csv   # a part, resumable
"""

import argparse
import time
from pathlib import Path

import numpy as np
import pandas as pd

from hipjax import data

from fitting import recover as _recover


PROVENANCE = {"source": "hipjax fit to Lau et al. 2022 Table 3 model column",
              "location": "Table 3", "doi": "10.14716/ijtech.v13i5.5824",
              "obtained": "recovered-by-fit"}


def run_interpretations(path, laws, n_starts=3):
    """Fit every combination of the open points for the given spring laws,
    appending each row to `path` as it finishes (a rerun skips rows present)."""
    done = pd.read_csv(path) if path.exists() else pd.DataFrame()
    for law, t3, gel, scheme in _recover.COMBINATIONS:
        if law not in laws:
            continue
        if len(done) and ((done.spring_law == law) & (done.third_stage_factor == t3) &
                          (done.case4_stiffness_factor == gel) &
                          (done.bmi_classes == scheme)).any():
            continue
        row = _recover.interpretation_row(law, t3, gel, scheme, n_starts=n_starts)
        print(f"{law:6s} t3={t3} gel={gel} {scheme:5s}  max {row['max_abs_error_pct']:6.2f} %  "
              f"median {row['median_abs_error_pct']:6.2f} %  ({row['wall_time_s']:.1f} s)",
              flush=True)
        done = pd.concat([done, pd.DataFrame([{**row, **PROVENANCE}])], ignore_index=True)
        done.to_csv(path, index=False, float_format="%.6g")


def ship_best(path, n_starts=6):
    """Ship the damping table of the combination with the smallest max error."""
    t0 = time.perf_counter()
    table = pd.read_csv(path)
    table = table.sort_values(["max_abs_error_pct", "median_abs_error_pct"]).reset_index(drop=True)
    table.to_csv(data.data_dir() / "damping_interpretations.csv", index=False,
                 float_format="%.6g")
    best = table.iloc[0]
    print(f"best: {best.to_dict()}", flush=True)
    problem, result, errors = _recover.recover(
        third_stage=best.third_stage_factor, case4_factor=best.case4_stiffness_factor,
        scheme=best.bmi_classes, spring_law=best.spring_law, n_starts=n_starts)
    combination = (f"spring_law={best.spring_law}; third_stage_factor={best.third_stage_factor:g}; "
                   f"case4_tissue_stiffness_factor={best.case4_stiffness_factor:g}; "
                   f"bmi_classes={best.bmi_classes}")
    shipped = _recover.shipped_table(problem, result, errors, combination=combination)
    shipped.to_csv(data.data_dir() / "damping_recovered.csv", index=False, float_format="%.6g")
    t3 = data.load_table3()
    rows = pd.DataFrame({"case_id": t3.case_id, "paper_model_peak_N": t3.paper_model_peak_N,
                         "hipjax_peak_N": np.asarray(problem.peaks(result.z)),
                         "rel_error_pct": 100 * errors, **PROVENANCE})
    rows.to_csv(data.data_dir() / "damping_recovered_residuals.csv", index=False,
                float_format="%.6g")
    print(rows.drop(columns=list(PROVENANCE)).to_string(index=False))
    print(shipped[["sex", "bmi_class", "damping_N_s_per_m", "ci95_low", "ci95_high",
                   "obtained"]].to_string(index=False))
    print(f"shipping fit: {result.wall_time_s:.0f} s ({n_starts} starts); total "
          f"{time.perf_counter() - t0:.0f} s; converged {result.converged}")


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m fitting.jobs recover",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("--starts", type=int, default=3)
    ap.add_argument("--law", action="append", choices=["nested", "stage"],
                    help="recover: only these spring laws (default both), then stop")
    ap.add_argument("--work", default="damping_interpretations_work.csv",
                    help="recover: the resumable table of finished combinations")
    ap.add_argument("--ship", action="store_true", help="recover: ship the best combination")
    args = ap.parse_args(argv)
    work = Path(args.work)
    if not args.ship or args.law:
        run_interpretations(work, args.law or ["nested", "stage"], args.starts)
    if args.ship or not args.law:
        ship_best(work, 2 * args.starts)
    return 0
