"""Job 2: calibrate the tissue regressions and damping to the experiments of
Table 3 (Case 1 as the range 4050-6420 N), with leave-one-study-out
cross-validation, and ship the result as the parameter set
`hipjax-experiments`.

Free parameters: K = a * BMI^b per sex (4) and one damping per sex (2): six
parameters for fifteen cases, two of which are a single range. More (a damping
per BMI class) would leave some classes with one or two cases, which the
intervals show they cannot pin down.
"""

import time

import numpy as np
import pandas as pd

import hipjax
from hipjax import data
from hipjax.metrics import error_vs_experiment

from fitting.classes import with_scheme
from fitting.optimize import fit
from fitting.problem import Problem
from fitting.recover import table3_cases
from fitting.spec import default_specs, get
from fitting.uncertainty import cross_validate, intervals

SET_NAME = "hipjax-experiments"
# The shipped set was fitted in the regressions' own coefficients.
STIFFNESS = ("stiffness_coefficient_F", "stiffness_exponent_F", "stiffness_coefficient_M",
             "stiffness_exponent_M")
NAMES = list(STIFFNESS) + ["damping_F_all", "damping_M_all"]


def base_params():
    """Start: the paper's regressions with the recovered damping averaged by sex."""
    params = hipjax.load_parameter_set()
    recovered = np.asarray(params.damping_N_s_per_m)
    start = with_scheme(params, "sex")
    return start.with_damping(np.median(recovered, axis=1, keepdims=True), (), ("all",))


def make_problem(cases, base=None):
    params = base_params() if base is None else base
    return Problem(cases, params, default_specs(params, NAMES))


def run(n_starts=4):
    t0 = time.perf_counter()
    t3 = data.load_table3()
    factor = float(t3.loc[t3["case"] == "4", "tissue_stiffness_factor"].iloc[0])
    cases = table3_cases(case4_factor=factor, target="experiment")
    problem = make_problem(cases)
    result = fit(problem, n_starts=n_starts, progress=True)
    ci, _ = intervals(problem, result)
    fitted = problem.params_at(result.z)
    in_sample = np.asarray(problem.residuals(result.z))
    t_fit = time.perf_counter() - t0
    cv = pd.DataFrame(cross_validate(make_problem, cases, n_starts=max(1, n_starts // 2)))
    t_total = time.perf_counter() - t0
    paper = error_vs_experiment(t3, t3.paper_model_peak_N) / 100
    cv_error = cv.sort_values("index").rel_error.to_numpy()
    per_row = pd.DataFrame({"case_id": t3.case_id, "study": t3.study,
                            "hipjax_fitted_peak_N": np.asarray(problem.peaks(result.z)),
                            "in_sample_rel_error_pct": 100 * in_sample,
                            "cross_validated_rel_error_pct": 100 * cv_error,
                            "paper_rel_error_pct": 100 * paper})
    _write_set(fitted, result, ci)
    per_row_out = per_row.assign(source="hipjax fit to Lau et al. 2022 Table 3 experiments",
                                 location="Table 3", doi="10.14716/ijtech.v13i5.5824",
                                 obtained="recovered-by-fit")
    per_row_out.to_csv(data.data_dir() / "calibration_residuals.csv", index=False,
                       float_format="%.6g")
    print(per_row.to_string(index=False, float_format=lambda v: f"{v:.1f}"))
    for label, column in (("in-sample", "in_sample_rel_error_pct"),
                          ("leave-one-study-out", "cross_validated_rel_error_pct"),
                          ("paper", "paper_rel_error_pct")):
        e = np.abs(per_row[column])
        print(f"{label:>20s}: median |error| {np.median(e):5.1f} %, max {e.max():5.1f} %")
    for name in NAMES:
        low, high = ci[name]
        print(f"{name:>26s} = {get(fitted, name):10.4g}   95 % CI [{low:.4g}, {high:.4g}]")
    print(f"fit {t_fit:.0f} s, with cross-validation {t_total:.0f} s; converged {result.converged}")
    return per_row


def _write_set(fitted, result, ci):
    """Append (or replace) the set in parameters.csv; damping in its own file."""
    path = data.data_dir() / "parameters.csv"
    table = pd.read_csv(path, dtype=str, keep_default_na=False)
    table = table[table.parameter_set != SET_NAME]
    rows = []
    for name in STIFFNESS:
        field = "stiffness_coefficient_kN_per_m" if "coefficient" in name else "stiffness_exponent"
        rows.append({"parameter_set": SET_NAME, "name": field, "sex": name[-1],
                     "value": f"{result.values[name]:.6g}",
                     "unit": "kN/m" if "coefficient" in name else "1",
                     "source": "hipjax fit to Lau et al. 2022 Table 3 experiments",
                     "location": "Table 3", "doi": "10.14716/ijtech.v13i5.5824",
                     "obtained": "recovered-by-fit",
                     "note": f"95 % CI [{ci[name][0]:.4g}, {ci[name][1]:.4g}]; other constants "
                             "as lau2022"})
    pd.concat([table, pd.DataFrame(rows)]).to_csv(path, index=False)
    damping = pd.DataFrame([{
        "sex": s, "bmi_class": "all", "bmi_low": 0.0, "bmi_high": np.inf,
        "damping_N_s_per_m": result.values[f"damping_{s}_all"],
        "ci95_low": ci[f"damping_{s}_all"][0], "ci95_high": ci[f"damping_{s}_all"][1],
        "combination": "fitted with the stiffness regressions to the Table 3 experiments",
        "source": "hipjax fit to Lau et al. 2022 Table 3 experiments", "location": "Table 3",
        "doi": "10.14716/ijtech.v13i5.5824", "obtained": "recovered-by-fit",
        "note": "recovered, not measured"} for s in "FM"])
    damping.to_csv(data.data_dir() / f"damping_{SET_NAME}.csv", index=False, float_format="%.6g")


def main(argv=None):
    import argparse

    ap = argparse.ArgumentParser(prog="python -m fitting.jobs calibrate",
                                 description="Job 2: refit the tissue regressions to the "
                                 "experiments (least squares), with leave-one-study-out checks")
    ap.add_argument("--starts", type=int, default=3)
    args = ap.parse_args(argv)
    run(n_starts=args.starts)
    return 0
