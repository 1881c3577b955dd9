"""`hipjax fit`: calibrate parameters to the target peaks of a cases file."""

import json
import sys

import numpy as np

import hipjax
from hipjax import io

from fitting import spec as _spec
from fitting.classes import with_scheme
from fitting.optimize import fit
from fitting.problem import Problem
from fitting.uncertainty import intervals

REPORTED = ("stiffness_coefficient_F", "stiffness_exponent_F", "stiffness_coefficient_M",
            "stiffness_exponent_M")


def run(args):
    if getattr(args, "method", "lsq") in ("map", "nuts"):
        from fitting import cli_bayes
        return cli_bayes.run(args)
    if not args.fit:
        raise hipjax.InputError("--method lsq needs at least one --fit (stiffness, damping, "
                                "thickness or a parameter name)", column="--fit")
    cases = io.read_table(args.cases)
    params = hipjax.load_parameter_set(args.parameter_set or "lau2022")
    if args.bmi_classes:
        params = with_scheme(params, args.bmi_classes)
    # Problem turns the --fit names and groups into specs (damping: the classes
    # that hold a case, on a WHO-class table if the set has none).
    problem = Problem(cases, params, list(args.fit), loss=args.loss,
                      target_column=args.target_column)
    params, names = problem.params, problem.names
    result = fit(problem, n_starts=args.starts, progress=True)
    ci, _ = intervals(problem, result)
    fitted = problem.params_at(result.z)
    keys = list(REPORTED) + [f"damping_{s}_{c}" for s in "FM" for c in fitted.bmi_class_labels]
    parameters = {k: _spec.get(fitted, k) for k in keys if fitted.has_damping or
                  not k.startswith("damping")}
    peaks = np.asarray(problem.peaks(result.z))
    residuals = np.asarray(problem.residuals(result.z))
    sim = problem.simulate(result.z)
    reached = np.asarray(sim.peak_reached)
    t_peak = np.asarray(sim.time_to_peak_s)
    warnings = _warnings(names, problem, t_peak, ci, result.z)
    for text in warnings:
        print(f"warning: {text}", file=sys.stderr)
    t = problem.targets
    report = {
        "parameters": parameters,
        "fitted": names,
        "parameter_set_base": params.name,
        "ci95": {k: ([_finite(v) for v in ci[k]] if k in ci else None) for k in parameters},
        "warnings": warnings,
        "residuals": [{"row": i + 1,
                       "target_peak_N": None if t.is_range[i] else _float(t.peak_N[i]),
                       "target_low_N": _float(t.low_N[i]) if t.is_range[i] else None,
                       "target_high_N": _float(t.high_N[i]) if t.is_range[i] else None,
                       "fitted_peak_N": float(peaks[i]), "rel_error": float(residuals[i]),
                       "time_to_peak_s": float(t_peak[i]),
                       "peak_reached": bool(reached[i])} for i in range(len(peaks))],
        "loss": result.loss,
        "converged": result.converged,
        "wall_time_s": result.wall_time_s,
        "units": {"stiffness_coefficient": "kN/m (K = a * BMI^b)", "damping": "N s/m"},
    }
    if getattr(args, "plot", None):
        from hipjax import plots

        t = problem.targets
        targets = np.where(np.asarray(t.is_range)[:, None],
                           np.column_stack([t.low_N, t.high_N]),
                           np.asarray(t.peak_N)[:, None] * np.ones((1, 2)))
        plots.save(plots.parity(targets, {"fitted": peaks}, labels=[str(i + 1) for i in
                                                                   range(len(peaks))],
                                title="Fitted vs target peak"), args.plot)
        print(f"wrote {args.plot}", file=sys.stderr)
    text = json.dumps(report, indent=1)
    if args.output:
        io.write_text(text + "\n", args.output)
        print(f"wrote {args.output}", file=sys.stderr)
    else:
        print(text)
    return 0


def _float(x):
    return float(np.asarray(x))


def _finite(x):
    """JSON has no Infinity: an unbounded end is null."""
    x = float(x)
    return x if np.isfinite(x) else None


def _warnings(names, problem, t_peak, ci, z):
    out = []
    n_targets = len(problem.targets.peak_N)
    if len(names) >= n_targets:
        out.append(f"{len(names)} free parameters for {n_targets} targets: the fit can match "
                   "every target exactly and still mean nothing; free fewer parameters or add "
                   "cases")
    at_contact = [i + 1 for i in np.flatnonzero(t_peak == 0)]
    if at_contact:
        out.append(f"case(s) {at_contact}: the fitted peak is the damper's c v at the instant of "
                   "contact (time to peak 0), an artefact of Kelvin-Voigt contact that a fit can "
                   "exploit")
    finer = [int(i) + 1 for i in problem.unresolved(z)]
    if finer:
        out.append(f"case(s) {finer}: at the fitted values the floor's fast mode needs a finer "
                   "time step than the one planned at the start values, so their fitted peaks "
                   "are less accurate than predict's; refit from the fitted values "
                   "(--parameter-set with this file)")
    unbounded = [k for k, (lo, hi) in ci.items() if not (np.isfinite(lo) and np.isfinite(hi))]
    if unbounded:
        out.append(f"unbounded 95 % interval for {unbounded}: the cases do not identify them")
    return out
