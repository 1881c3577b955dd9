"""`hipjax fit`: calibrate parameters to the target peaks of a cases file."""

import json
import sys

import numpy as np

import hipjax
from hipjax import io

from fitting import spec as _spec
from fitting.classes import with_scheme
from fitting.optimize import fit
from fitting.problem import Problem, damping_names_with_cases
from fitting.uncertainty import intervals

REPORTED = ("stiffness_coefficient_F", "stiffness_exponent_F", "stiffness_coefficient_M",
            "stiffness_exponent_M")


def run(args):
    cases = io.read_table(args.cases)
    params = hipjax.load_parameter_set(args.parameter_set or "lau2022")
    if args.bmi_classes:
        params = with_scheme(params, args.bmi_classes)
    names = []
    for item in args.fit:
        if item == "damping":
            if not params.has_damping:
                params = with_scheme(params, "who4")
            names += damping_names_with_cases(params, cases)
        else:
            names += _spec.expand_groups(params, [item])
    names = list(dict.fromkeys(names))
    problem = Problem(cases, params, _spec.default_specs(params, names), loss=args.loss,
                      target_column=args.target_column)
    result = fit(problem, n_starts=args.starts, progress=True)
    ci, _ = intervals(problem, result)
    fitted = problem.params_at(result.z)
    keys = list(REPORTED) + [f"damping_{s}_{c}" for s in "FM" for c in fitted.bmi_class_labels]
    parameters = {k: _spec.get(fitted, k) for k in keys if fitted.has_damping or
                  not k.startswith("damping")}
    peaks = np.asarray(problem.peaks(result.z))
    residuals = np.asarray(problem.residuals(result.z))
    reached = np.asarray(problem.simulate(result.z).peak_reached)
    report = {
        "parameters": parameters,
        "fitted": names,
        "ci95": {k: (list(ci[k]) if k in ci else None) for k in parameters},
        "residuals": [{"row": i + 1,
                       "target_peak_N": None if problem.is_range[i] else _float(problem.targets[i]),
                       "target_low_N": _float(problem.low[i]) if problem.is_range[i] else None,
                       "target_high_N": _float(problem.high[i]) if problem.is_range[i] else None,
                       "fitted_peak_N": float(peaks[i]), "rel_error": float(residuals[i]),
                       "peak_reached": bool(reached[i])} for i in range(len(peaks))],
        "loss": result.loss,
        "converged": result.converged,
        "wall_time_s": result.wall_time_s,
        "units": {"stiffness_coefficient": "kN/m (K = a * BMI^b)", "damping": "N s/m"},
    }
    text = json.dumps(report, indent=1)
    if args.output:
        io.write_text(text + "\n", args.output)
        print(f"wrote {args.output}", file=sys.stderr)
    else:
        print(text)
    return 0


def _float(x):
    return float(np.asarray(x))
