"""`hipjax fit --method lsq`: least squares of chosen parameters to the
measured peak forces of a measurements file (fitting.experiments)."""

import json
import sys

import numpy as np
import pandas as pd

import hipjax
from hipjax import io
from hipjax import params as hparams
from hipjax.commands import _common

from fitting import experiments
from fitting import spec as _spec
from fitting.classes import with_scheme
from fitting.optimize import fit
from fitting.problem import Problem
from fitting.uncertainty import copies, identification, intervals

REPORTED = ("stiffness_coefficient_F", "stiffness_exponent_F", "stiffness_coefficient_M",
            "stiffness_exponent_M")


beside = io.beside


def write_results(report, residuals, args, parity, check=None):
    """What every fit method writes: the parity plot (--plot, or beside
    --output), the report as JSON to --output (with the residuals beside it;
    check(path) then reads it back) or to stdout."""
    plot = args.plot or (beside(args.output, ".parity.png") if args.output else None)
    if plot:
        parity(residuals, plot)
    report["run"] = _common.run_record(args, "cases")
    text = json.dumps(report, indent=1, allow_nan=False)
    if not args.output:
        print(text)
        return
    io.write_text(text + "\n", args.output)
    io.announce(args.output)
    io.write_csv(residuals, beside(args.output, ".residuals.csv"))
    io.announce(beside(args.output, ".residuals.csv"), "the residuals")
    if check is not None:
        check(args.output)


def read_measurements(path):
    """experiments.read(path) and the texts of the warnings it gave, which
    are warned again (printed as every warning is) and go to the result's
    `warnings` too: a file of the fit says what its input was told."""
    import warnings as _w

    with _w.catch_warnings(record=True) as caught:
        _w.simplefilter("always")
        table = experiments.read(path)
    texts = list(dict.fromkeys(str(w.message) for w in caught))
    for w in caught:
        _w.warn_explicit(w.message, w.category, w.filename, w.lineno)
    return table, texts


def run(args):
    if not args.fit:
        raise hipjax.InputError("--method lsq needs at least one --fit (stiffness, damping, "
                                "thickness or a parameter name)")
    table, read_notes = read_measurements(args.cases)
    cases = experiments.as_cases(table)
    params = hipjax.load_parameter_set(args.parameter_set or "lau2022")
    if args.bmi_classes:
        params = with_scheme(params, args.bmi_classes)
    args.fit = [_spec.canonical(params, item) for item in args.fit]
    # Problem turns the --fit names and groups into specs (damping: the classes
    # that hold a case, on a WHO-class table if the set has none).
    try:
        _spec.expand_groups(params, args.fit)
    except ValueError as err:
        raise hipjax.InputError(f"--fit: {err}") from None
    if table.attrs.get("sd_given"):
        read_notes.append("least squares weights rows by `weight`; the `sd` column is used by "
                          "--method map and nuts only")
        print(f"warning: {read_notes[-1]}", file=sys.stderr)
    try:
        problem = Problem(cases, params, list(args.fit), loss=args.loss or "relative",
                          target_column="target_peak_N", source=args.cases)
    except hipjax.InputError as err:
        # rows as the file numbers them (the cases leave out rows lsq does not fit)
        rows = cases.attrs.get("file_rows")
        if err.row is None or rows is None or err.source != args.cases:
            raise
        raise hipjax.InputError(err.detail, source=err.source, row=rows[err.row - 1],
                                column=err.column) from None
    params, names = problem.params, problem.names
    result = fit(problem, n_starts=args.starts or 4, progress=True)
    ci, _ = intervals(problem, result)
    identified, notes = identification(problem, result, ci)
    fitted = problem.params_at(result.z)
    # The set's own names (what `--parameter-set FILE` loads); the fitted
    # names (a stiffness at the reference BMI) beside them.
    keys = list(dict.fromkeys([n for n in names if not n.startswith(_spec.AT_REFERENCE)]
                              + list(REPORTED)
                              + [f"damping_{s}_{c}" for s in "FM"
                                 for c in fitted.bmi_class_labels]))
    parameters = {k: _spec.get(fitted, k) for k in keys
                  if fitted.has_damping or not k.startswith("damping")}
    # on top of the stored set: what a start from another fit result moved too
    root = hparams.load(params.stored_name)
    parameters = {**hparams.differing(fitted, root), **parameters}
    values = {n: _spec.get(fitted, n) for n in names}
    peaks = np.asarray(problem.peaks(result.z))
    sim = problem.simulate(result.z)
    reached = np.asarray(sim.peak_reached)
    t_peak = np.asarray(sim.time_to_peak_s)
    ids = cases["case_id"].astype(str).tolist()
    checked = _predict_check(problem, fitted, ids, args.cases)
    warnings = read_notes + notes + _warnings(names, problem, t_peak, ci, result.z, ids,
                                 refit=checked is None) + (checked or [])
    if checked and checked[0].startswith("predict refuses"):
        identified = False
    t = problem.targets
    residuals = pd.DataFrame({
        "target_id": cases["case_id"], "study": cases["study"], "quantity": "peak_force",
        "measured": np.where(t.is_range, np.nan, np.asarray(t.peak_N)),
        "measured_low": np.where(t.is_range, np.asarray(t.low_N), np.nan),
        "measured_high": np.where(t.is_range, np.asarray(t.high_N), np.nan),
        "fitted": peaks, "rel_error": _relative_errors(peaks, t),
        "time_to_peak_s": t_peak, "peak_reached": reached})
    if problem.loss_kind == "log":
        residuals.insert(residuals.columns.get_loc("rel_error") + 1, "log_error",
                         np.asarray(problem.residuals(result.z)))
    _print_table(names, values, ci, identified)
    print(f"converged: {bool(result.converged)}"
          + ("" if result.converged or not result.message else f" ({result.message})"))
    for text in warnings[len(read_notes):]:  # (the input's were printed as it was read)
        print(f"warning: {text}", file=sys.stderr)
    report = {
        "method": "lsq",
        "parameters": parameters,
        "fitted": names,
        "fitted_values": values,
        "parameter_set_base": params.stored_name,
        # the damping table's classes (--bmi-classes may differ from the base set's)
        **({"damping_classes": {"edges": list(map(float, fitted.bmi_class_edges)),
                                "labels": list(fitted.bmi_class_labels)}}
           if fitted.has_damping else {}),
        "spring_law": params.spring_law, "contact": params.contact,
        "ci95": {k: [_finite(v) for v in ci[k]] for k in names},
        "identified": identified,
        "warnings": warnings,
        "residuals": io.records(residuals),
        "loss": result.loss,
        "converged": result.converged,
        "message": result.message,
        "wall_time_s": result.wall_time_s,
        "units": {"stiffness_at_25": "kN/m (K at BMI 25)",
                  "stiffness_coefficient": "kN/m (K = a * BMI^b)", "damping": "N s/m"},
    }
    write_results(report, residuals, args, _parity)
    return 0


def _print_table(names, parameters, ci, identified):
    print(f"{'parameter':>26s}  {'fitted':>11s}  {'unit':5s}  95 % interval")
    for name in names:
        low, high = ci.get(name, (np.nan, np.nan))
        print(f"{name:>26s}  {parameters[name]:11.5g}  {_spec.unit(name):5s}  "
              f"[{low:.4g}, {high:.4g}]")
    print(f"identified: {identified}")


def _parity(residuals, path):
    from hipjax import plots

    measured = np.column_stack([residuals["measured_low"].fillna(residuals["measured"]),
                                residuals["measured_high"].fillna(residuals["measured"])])
    plots.save(plots.parity(measured, {"fitted": residuals["fitted"].to_numpy()},
                            labels=list(residuals["target_id"].astype(str)),
                            title="Fitted against measured peak"), path)
    io.announce(path)


def _float(x):
    return float(np.asarray(x))


def _finite(x):
    """JSON has no Infinity: an unbounded end is null."""
    x = float(x)
    return x if np.isfinite(x) else None


def _relative_errors(peaks, t):
    """fitted / measured - 1, and for a range the relative distance to its
    nearer end (0 inside), whatever the loss."""
    f, point = np.asarray(peaks, float), np.asarray(t.peak_N, float)
    low, high = np.asarray(t.low_N, float), np.asarray(t.high_N, float)
    ranged = np.where(f < low, f / low - 1, np.where(f > high, f / high - 1, 0.0))
    return np.where(np.asarray(t.is_range), ranged, f / point - 1)


# predict's row warnings passed on by a fit, at most this many by name
MAX_PASSED = 5


def _predict_check(problem, fitted, ids, source):
    """What hipjax.predict says of the cases at the fitted values: None if
    nothing, else warnings (the first starts "predict refuses" if predict
    refuses the fitted set for a case, so that the fit file would not load)."""
    import warnings as _w

    from fitting.problem import CASE_COLUMNS

    frame = problem.cases.drop(columns=[c for c in CASE_COLUMNS + ("case_id", "study")
                                        if c in problem.cases])
    try:
        with _w.catch_warnings():
            _w.simplefilter("ignore")
            flagged = hipjax.predict(frame, parameter_set=fitted,
                                     spring_law=problem.cfg.spring_law,
                                     contact=problem.cfg.contact, source=source).warnings
    except hipjax.InputError as err:
        case = ids[err.row - 1] if err.row else "a case"
        return [f"predict refuses the fitted values for target {case}: {err.detail}: "
                "--parameter-set with this file is refused; bound the fit tighter, or check "
                "the measurements' units"]
    rows = [(i, text) for i, text in zip(ids, flagged) if text]
    if not rows:
        return None
    out = [f"target {i}: at the fitted values predict flags: {text}"
           for i, text in rows[:MAX_PASSED]]
    if len(rows) > MAX_PASSED:
        out.append(f"{len(rows) - MAX_PASSED} more target(s) that predict flags at the fitted "
                   "values (`hipjax predict --parameter-set` with this file lists them)")
    return out


def _warnings(names, problem, t_peak, ci, z, ids, refit=True):
    """The fit's warnings; a case is named by its target_id (ids, in the
    order of the problem's targets). refit: whether to advise a refit from
    the fitted values (not when predict refuses them)."""
    out = []
    repeated = copies(problem)
    if repeated.any():
        out.append(f"target(s) {[ids[i] for i in np.flatnonzero(repeated)]} repeat an earlier "
                   "row's inputs and measured value: counted once for the intervals (a copy "
                   "is not a second measurement), but weighed twice by the fit itself; drop "
                   "it if it is a copy")
    for spec in problem.specs:
        # an interval clipped at a bound of the fit: its end there is the
        # bound's, not the data's
        low, high = ci.get(spec.name, (np.nan, np.nan))
        cut = [f"{side} bound ({bound:g})" for side, end, bound in (
            ("lower", low, spec.lower), ("upper", high, spec.upper))
            if np.isfinite(end) and np.isclose(end, bound, rtol=1e-9, atol=0)]
        if cut:
            out.append(f"{spec.name}: the 95 % interval is cut at its {' and '.join(cut)}, "
                       "where the fit stops it; the data would reach past it")
    n_targets = len(problem.targets.peak_N)
    if len(names) >= n_targets:
        out.append(f"{len(names)} free parameters for {n_targets} targets: the fit can match "
                   "every target exactly and still mean nothing; free fewer parameters or add "
                   "cases")
    at_contact = [ids[i] for i in np.flatnonzero(t_peak == 0)]
    if at_contact:
        out.append(f"target(s) {at_contact}: the fitted peak is the damper's c v at the instant of "
                   "contact (time to peak 0), an artefact of Kelvin-Voigt contact that a fit can "
                   "exploit")
    finer = [ids[int(i)] for i in problem.unresolved(z)]
    if finer:
        out.append(f"target(s) {finer}: at the fitted values the impact's fast mode (a "
                   "light floor's, or a stiff tissue's) needs a finer time step than the one "
                   "planned at the start values, so their fitted peaks are less accurate than "
                   "predict's" + ("; refit from the fitted values (--parameter-set with this "
                                  "file)" if refit else ""))
    return out
