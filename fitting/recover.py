"""Job 1: recover the paper's damping table from its own Table 3 model column.

Lau et al. (2022) cite damping values by sex and BMI class (Nasiri & Luo 2016)
without printing them. For every reading of what the paper leaves open
(third-stage factor, Case 4 gelatine factor, BMI class scheme, spring law) we
fit one damping per (sex, BMI class) to the paper's model peaks and report the
max and median row error; the best-supported reading is shipped.
"""

import itertools

import numpy as np
import pandas as pd

import hipjax
from hipjax import data, options, tissue

from fitting.classes import SCHEMES, with_scheme
from fitting.optimize import fit
from fitting.problem import Problem, damping_names_with_cases
from fitting.spec import default_specs
from fitting.uncertainty import intervals

INPUT = ["case_id", "study", "sex", "height_m", "mass_kg", "fall", "drop_height_m",
         "velocity_m_s", "effective_mass_kg", "tissue_stiffness_factor"]


def table3_cases(case4_factor=1.0, target="paper_model_peak_N"):
    """Table 3 as fitting cases; target = the paper's model column (Job 1) or
    'experiment' (Job 2: the measured peaks, Case 1 as a range)."""
    t3 = data.load_table3()
    cases = t3[INPUT].copy()
    for column in ("height_m", "mass_kg", "drop_height_m", "velocity_m_s",
                   "effective_mass_kg", "tissue_stiffness_factor"):
        cases[column] = t3[column]
    cases.loc[t3["case"] == "4", "tissue_stiffness_factor"] = case4_factor
    if target == "experiment":
        cases["target_peak_N"] = t3["experiment_peak_N"]
        cases["target_low_N"] = t3["experiment_low_N"]
        cases["target_high_N"] = t3["experiment_high_N"]
    else:
        cases["target_peak_N"] = t3[target]
    return cases


def damping_problem(cases, *, third_stage=2.74, scheme="who4", spring_law=options.SPRING_LAW,
                    initial=600.0):
    params = with_scheme(hipjax.load_parameter_set().replace(
        stage3_factor=np.float64(third_stage)), scheme, initial)
    names = damping_names_with_cases(params, cases)
    return Problem(cases, params, default_specs(params, names), spring_law=spring_law)


def recover(*, third_stage=2.74, case4_factor=2.0, scheme="who4", spring_law=options.SPRING_LAW,
            n_starts=6, seed=0, progress=False):
    cases = table3_cases(case4_factor)
    problem = damping_problem(cases, third_stage=third_stage, scheme=scheme,
                              spring_law=spring_law)
    result = fit(problem, n_starts=n_starts, seed=seed, progress=progress)
    errors = np.asarray(problem.residuals(result.z))
    return problem, result, errors


COMBINATIONS = tuple(itertools.product(("nested", "stage"), (2.74, 3.36), (1.0, 2.0), SCHEMES))


def interpretation_row(law, t3, gel, scheme, *, n_starts=3):
    """Max and median |row error| against the paper's model column for one
    reading of the open points."""
    problem, result, errors = recover(third_stage=t3, case4_factor=gel, scheme=scheme,
                                      spring_law=law, n_starts=n_starts)
    return {"spring_law": law, "third_stage_factor": t3, "case4_stiffness_factor": gel,
            "bmi_classes": scheme, "n_damping": len(problem.names),
            "max_abs_error_pct": 100 * np.abs(errors).max(),
            "median_abs_error_pct": 100 * np.median(np.abs(errors)),
            "loss": result.loss, "converged": result.converged,
            "wall_time_s": result.wall_time_s}


def per_row_damping(*, third_stage=2.74, case4_factor=2.0, spring_law=options.SPRING_LAW,
                    grid=np.arange(0.0, 3000.0, 5.0)):
    """For each Table 3 row alone, the damping values at which the model meets
    the paper's peak (all roots on a grid, refined linearly): the evidence of
    whether any table by BMI class can fit."""
    cases = table3_cases(case4_factor)
    big = cases.loc[cases.index.repeat(len(grid))].reset_index(drop=True)
    big["tissue_damping_N_s_per_m"] = np.tile(grid, len(cases))
    big["third_stage_factor"] = third_stage
    out = hipjax.predict(big.drop(columns=["target_peak_N"]), spring_law=spring_law)
    rows = []
    for i, case in cases.iterrows():
        p = out.peak_force_N.to_numpy()[i * len(grid):(i + 1) * len(grid)]
        t = case["target_peak_N"]
        idx = np.flatnonzero(np.diff(np.sign(p - t)) != 0)
        roots = [grid[j] + (t - p[j]) * (grid[j + 1] - grid[j]) / (p[j + 1] - p[j]) for j in idx]
        bmi = tissue.bmi(case["height_m"], case["mass_kg"])
        rows.append({"case_id": case["case_id"], "sex": case["sex"], "bmi": bmi,
                     "paper_model_peak_N": t, "roots_N_s_per_m": roots,
                     "peak_at_min_N": float(p.min())})
    return pd.DataFrame(rows)


def shipped_table(problem, result, errors, *, combination):
    """Rows of data/damping_recovered.csv for a recovery."""
    ci, _ = intervals(problem, result)
    params = problem.params_at(result.z)
    labels, edges = params.bmi_class_labels, (0.0,) + params.bmi_class_edges + (np.inf,)
    rows = []
    for s in "FM":
        for k, label in enumerate(labels):
            name = f"damping_{s}_{label}"
            fitted = name in result.values
            donor = name
            if not fitted:
                # No Table 3 case in this class: take the nearest fitted class of
                # the same sex, and say so.
                order = sorted(range(len(labels)), key=lambda j: abs(j - k))
                donor = next(f"damping_{s}_{labels[j]}" for j in order
                             if f"damping_{s}_{labels[j]}" in result.values)
            low, high = ci[donor] if fitted else (np.nan, np.nan)
            rows.append({
                "sex": s, "bmi_class": label, "bmi_low": edges[k], "bmi_high": edges[k + 1],
                "damping_N_s_per_m": result.values[donor], "ci95_low": low, "ci95_high": high,
                "combination": combination,
                "source": "hipjax fit to Lau et al. 2022 Table 3 model column",
                "location": "Table 3", "doi": "10.14716/ijtech.v13i5.5824",
                "obtained": "recovered-by-fit" if fitted else "derived",
                "note": "recovered, not measured" if fitted else
                        f"no Table 3 case in this class: copied from {donor}"})
    return pd.DataFrame(rows)
