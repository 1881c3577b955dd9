"""`hipjax predict`: the peak force of one subject (flags) or a CSV batch."""

import contextlib
import sys

import pandas as pd

from hipjax.commands import _common as c
from hipjax.errors import InputError

HELP = "peak hip force of one subject (flags) or a CSV batch"


def _subject_flags():
    """(column, type, help) of the one-subject flags, their ranges the
    validator's (hipjax.frame.RANGES), so that argparse refuses what predict
    would."""
    from hipjax import frame

    def num(column):
        lo, hi, open_lo = frame.RANGES[column]
        return c.number(lo, hi, lo_open=open_lo, column=column)

    return [
        ("sex", str, "M or F"),
        ("height_m", num("height_m"), "body height (m)"),
        ("mass_kg", num("mass_kg"), "body mass (kg)"),
        ("fall", str.lower, "jackknife (default), pointmass, given or video (a real fall of an "
                            "older adult, at the set's video_fall_velocity_m_s)"),
        ("drop_height_m", num("drop_height_m"), "drop height of a pointmass fall (m)"),
        ("velocity_m_s", num("velocity_m_s"), "impact velocity (m/s), overrides the fall model"),
        ("effective_mass_kg", num("effective_mass_kg"),
         "effective mass (kg), overrides the fall model"),
        ("floor", str.lower, "rigid (default), firm, semifirm, semisoft, soft or custom"),
        ("floor_stiffness_N_per_m", num("floor_stiffness_N_per_m"),
         "custom floor stiffness (N/m)"),
        ("floor_thickness_m", num("floor_thickness_m"), "custom floor thickness (m)"),
        ("floor_damping_ratio", num("floor_damping_ratio"),
         "floor damping ratio (0.1 if not given)"),
        ("tissue_stiffness_N_per_m", num("tissue_stiffness_N_per_m"),
         "tissue stiffness override (N/m)"),
        ("tissue_thickness_m", num("tissue_thickness_m"), "tissue thickness override (m)"),
        ("tissue_damping_N_s_per_m", num("tissue_damping_N_s_per_m"),
         "tissue damping override (N s/m)"),
        ("tissue_stiffness_factor", num("tissue_stiffness_factor"),
         "tissue stiffness factor (gelatine: 2)"),
        ("third_stage_factor", num("third_stage_factor"),
         "third-stage tangent factor (2.74 or 3.36)"),
        ("protector", str, "none (default), a protector of data/protector_models.csv, or "
                           "custom (with --protector-thickness-m and "
                           "--protector-stiffness-N-per-m)"),
        *((column, num(column), f"a custom protector's {text}")
          for column, text in _PAD_TEXT.items()),
    ]


# The custom protector's columns (hipjax.frame.PAD_COLUMNS), as flags.
_PAD_TEXT = {"protector_thickness_m": "pad thickness (m)",
             "protector_stiffness_N_per_m": "initial pad stiffness (N/m)",
             "protector_plateau_force_N": "collapse plateau force (N; none if not given)",
             "protector_densification_strain": "crush depth / thickness (0.8 if not given)",
             "protector_damping_N_s_per_m": "pad damping (N s/m; 0 if not given)",
             "protector_mass_kg": "pad mass (kg; 0.08 if not given)",
             "protector_load_share": "share of the force diverted past the trochanter "
                                     "while the pad is uncrushed (0 if not given)"}


SUMMARY = [("peak_force_N", "peak hip force", "N", 1.0, "{:.1f}"),
           ("time_to_peak_s", "time to peak", "ms", 1e3, "{:.2f}"),
           ("max_compression_m", "max compression", "mm", 1e3, "{:.2f}"),
           ("max_tissue_compression_m", "of it the tissue", "mm", 1e3, "{:.2f}"),
           ("effective_mass_kg", "effective mass", "kg", 1.0, "{:.2f}"),
           ("velocity_m_s", "impact velocity", "m/s", 1.0, "{:.3f}"),
           ("tissue_stiffness_N_per_m", "tissue stiffness", "kN/m", 1e-3, "{:.2f}"),
           ("tissue_thickness_m", "tissue thickness", "mm", 1e3, "{:.2f}"),
           ("tissue_damping_N_s_per_m", "tissue damping", "N s/m", 1.0, "{:.1f}"),
           ("factor_of_risk", "factor of risk", "", 1.0, "{:.2f}"),
           ("fracture_probability", "fracture prob.", "", 1.0, "{:.2g}")]
MAX_ROW_WARNINGS = 10  # per-row warnings printed; the output's column has them all
# --curves writes every time step of every row: at the default step about a
# third of a megabyte of CSV per subject (2,000-4,000 lines, to twice the
# end-time bound), so a batch of MAX_CURVE_ROWS is a few hundred megabytes.
# Larger batches are refused before the run; hipjax.trajectory gives any
# number of curves from Python.
MAX_CURVE_ROWS = 1000
# ... and at most MAX_CURVE_POINTS lines in all (about 1 GB; 1,000 standing
# falls make 4.9 million), for batches whose common end time is long (a soft
# custom floor): checked after the run, before any file is written.
MAX_CURVE_POINTS = 8_000_000
PLOT_ROWS = 10


def add(sub, sets):
    p = c.make_parser(sub, "predict", HELP,
                      "hipjax predict --sex F --height-m 1.70 --mass-kg 59.6 --fall pointmass "
                      "--drop-height-m 0.05 --floor soft",
                      "hipjax predict --input subjects.csv --output results.csv --gradients")
    add_subject_flags(p)
    p.add_argument("--input", help="CSV of subjects, one row each (columns as the flags); the "
                   "subject flags then do not apply")
    p.add_argument("--output", help="CSV to write: input columns, values used, results")
    p.add_argument("--json", action="store_true", help="print JSON records")
    p.add_argument("--plot", help="figure (.png, .pdf or .svg) of the force-time curves (the "
                   f"first {PLOT_ROWS} subjects)")
    p.add_argument("--curves", help="CSV of every row's force-time curve from the same run "
                   "as the table, in long format (columns row, counted from 1 in the "
                   "input's order as in the warnings, time_s, force_N, compression_m, "
                   "protector_compression_m, hip_displacement_m, floor_displacement_m), "
                   "sampled at the --dt step (a row that ran finer, every so many of its "
                   "steps: the table's peak_force_N, refined between steps, can lie "
                   f"between two samples); at most {MAX_CURVE_ROWS:,} rows")
    p.add_argument("--gradients", action="store_true",
                   help="add d_peak_d_* columns (a padded row's also for its pad's "
                        "protector_* values)")
    p.add_argument("--dt", type=c.number(0.0, 1e-2, lo_open=True),
                   help="largest time step in s (5e-5 if not given)")
    p.add_argument("--t-end-s", dest="t_end_s", type=c.number(0.0, 10.0, lo_open=True),
                   default=None,
                   help="simulated time in s, for a peak the default end does not confirm, "
                        "rounded up to whole blocks of 256 time steps (12.8 ms at the default "
                        "step; each row's own bound past its maximum compression if not "
                        "given)")
    p.add_argument("--scheme", default="monolithic", choices=["monolithic", "partitioned"],
                   type=str.lower, help="Newmark update: both masses together, or the paper's "
                   "order")
    p.add_argument("--dtype", default="float64", choices=["float64", "float32"], type=str.lower,
                   help="floating-point precision")
    p.add_argument("--parameter-set", default=None, help=sets + " (lau2022 if not given)")
    p.add_argument("--uncertainty", action="store_true",
                   help="add the 5/50/95 %% predictive quantiles of the peak, from the "
                        "parameter set's posterior draws (hipjax-calibrated, hipjax-bayes or a "
                        "`fit --method nuts` file)")
    c.add_law_flags(p)
    # the input columns no flag sets (a CSV's or the Python API's only)
    from hipjax import frame as _frame

    dests = {a.dest for a in p._actions}
    only = [col for col in _frame.INPUT_COLUMNS if col not in dests]
    given = next(a for a in p._actions if a.dest == "input")
    if only:
        given.help = given.help.replace(
            "(columns as the flags)",
            f"(columns as the flags, and {', '.join(only)}, which no flag sets)")
    p.set_defaults(func=run)


def add_subject_flags(parser, skip=()):
    """The one-subject flags (all of predict's but `skip`) on another command."""
    for name, kind, text in _subject_flags():
        if name not in skip:
            # a pad's flags also in the spelling of the other commands
            # (--pad-thickness-m, as rig, population and sobol write them)
            alias = ((c.flag(name.replace("protector_", "pad_", 1)),)
                     if name.startswith("protector_") else ())
            parser.add_argument(c.flag(name), *alias, dest=name, type=kind, help=text)


def subject_frame(args, skip=()):
    """(frame, source) of a command with --input and the one-subject flags:
    the CSV, or one row from the flags (source "flags")."""
    names = [name for name, _, _ in _subject_flags() if name not in skip]
    if args.input:
        given = [c.flag(name) for name in names if getattr(args, name) is not None]
        if given:
            raise InputError(f"{' '.join(given)}: the subject flags do not apply with --input "
                             "(put them in the CSV's columns)")
        return c.read_input(args.input), args.input
    row = {name: getattr(args, name) for name in names if getattr(args, name) is not None}
    missing = [c.flag(n) for n in ("sex", "height_m", "mass_kg") if n not in row]
    if missing:
        raise InputError(f"give {' '.join(missing)} (or --input FILE.csv)")
    return pd.DataFrame([row]), "flags"


@contextlib.contextmanager
def flag_errors():
    """An input error of a one-subject run named by its flag, not by a column."""
    try:
        yield
    except InputError as err:
        if err.source == "flags" and err.column:
            names = "/".join(c.flag(name) for name in err.column.split("/"))
            raise InputError(f"{names}: {err.detail}") from None
        if err.source == "flags":
            raise InputError(err.detail) from None
        raise


def run(args):
    import hipjax

    frame, source = subject_frame(args)
    if args.curves and len(frame) > MAX_CURVE_ROWS:
        raise InputError(f"--curves: {len(frame):,} rows; the curves of at most "
                         f"{MAX_CURVE_ROWS:,} are written (about a third of a megabyte of "
                         "CSV each): give fewer rows, or call hipjax.trajectory from Python")
    # The table, the curves and the plot come from the same options (the
    # plot's curves are those of the first rows' very run).
    run_options = dict(dt=args.dt, t_end=args.t_end_s, scheme=args.scheme, dtype=args.dtype,
                       parameter_set=args.parameter_set, source=source, **c.law_options(args))
    curves = None
    with flag_errors(), c.printed_warnings():
        out = hipjax.predict(frame, gradients=args.gradients, uncertainty=args.uncertainty,
                             trajectory=bool(args.curves), **run_options)
    if args.curves:
        out, curves = out
        if len(curves) > MAX_CURVE_POINTS:
            raise InputError(f"--curves: {len(curves):,} time points over {len(out):,} rows, "
                             f"more than the {MAX_CURVE_POINTS:,} written at most (their "
                             "impacts are long): give fewer rows, or call hipjax.trajectory "
                             "from Python; nothing was written")
    flagged = [(i, text) for i, text in enumerate(out["warnings"]) if text]
    for i, text in flagged[:MAX_ROW_WARNINGS]:
        c.warn(f"row {i + 1}: {text}")
    if len(flagged) > MAX_ROW_WARNINGS:
        c.warn(f"{len(flagged) - MAX_ROW_WARNINGS} more row(s) have warnings (the output's "
               "`warnings` column has them all)")
    if args.plot:
        _plot(frame, out, run_options, args.plot, curves)
    if curves is not None:
        # rows counted from 1, as the warnings and the plot count them
        c.write_csv(curves.assign(row=curves.row + 1), args.curves,
                    f"the curves of {len(out)} row"
                    f"{'' if len(out) == 1 else 's'} ({len(curves):,} time points)")
    if args.output:
        c.write_csv(out, args.output, f"{len(out)} row{'' if len(out) == 1 else 's'}")
    if args.json:  # with --output too, as every command's --json
        import json

        from hipjax import io

        print(json.dumps(io.records(out), indent=1))
    elif args.output:
        pass  # the table is in the file
    elif len(out) == 1:
        _one(out.iloc[0], args, out.columns)
    else:
        # The same units as the one-subject view; the output file keeps SI.
        shown = ["sex", "height_m", "mass_kg", "floor", "peak_force_N"]
        # a padded row and a bare one look alike without the pad's name; the
        # user's label links a printed row to its input row
        if "protector" in out and (out.protector.astype(str) != "none").any():
            shown.insert(4, "protector")
        if "subject_id" in out:
            shown.insert(0, "subject_id")
        view = out[shown].copy()
        if args.uncertainty:
            view["q05_N"], view["q95_N"] = out.peak_force_q05_N, out.peak_force_q95_N
        view["time_to_peak_ms"] = 1e3 * out.time_to_peak_s
        view["peak_reached"] = out.peak_reached
        print(view.to_string(index=False, formatters={
            "height_m": "{:.3f}".format, "mass_kg": "{:.1f}".format,
            "peak_force_N": "{:.1f}".format, "time_to_peak_ms": "{:.2f}".format,
            "q05_N": "{:.1f}".format, "q95_N": "{:.1f}".format}))
    return 0


def _curve_label(r, i):
    """A plotted row as the table gives it: its number, the user's label, sex,
    floor and pad (a custom floor or pad with its stiffness and thickness)."""
    from hipjax import frame as _frame

    named = next((str(r[col]) for col in _frame.PASSTHROUGH
                  if col in r.index and str(r[col]) not in ("", "nan")), None)
    floor = r.floor
    if floor == "custom":
        floor = (f"custom floor ({r.floor_stiffness_N_per_m / 1e3:.3g} kN/m, "
                 f"{1e3 * r.floor_thickness_m:.3g} mm)")
    text = f"row {i + 1}" + (f" ({named})" if named else "") + f": {r.sex}, {floor}"
    pad = r.get("protector", "none")
    if pad == "custom":
        pad = (f"custom pad ({1e3 * r.protector_thickness_m:.3g} mm, "
               f"{r.protector_stiffness_N_per_m / 1e3:.3g} kN/m)")
    return text if pad == "none" else f"{text}, {pad}"


def _model_caption(out):
    """The parameter set, spring law and contact of the rows drawn."""
    parts = []
    for column in ("parameter_set", "spring_law", "contact"):
        values = list(dict.fromkeys(out[column].astype(str)))
        parts.append(values[0] if len(values) == 1 else "/".join(values))
    return f"{parts[0]}: {parts[1]} spring, {parts[2]} damping"


def _plot(frame, out, run_options, path, curves=None):
    import warnings

    import hipjax
    from hipjax import plots

    first = frame.iloc[:PLOT_ROWS].reset_index(drop=True)
    shown = out.iloc[:PLOT_ROWS].reset_index(drop=True)
    if curves is None:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # said once above
            curves = hipjax.trajectory(first, **run_options)
    else:
        curves = curves[curves.row < PLOT_ROWS]
    label = [_curve_label(shown.iloc[i], i) for i in range(len(first))]
    # the legend gives the table's peak (the curve is sampled at the base step,
    # a row may have run finer)
    drawn = curves.row.nunique()
    title = f"Hip force in a sideways fall ({_model_caption(shown)})" + (
        "" if drawn == len(out) else f", the first {drawn} of {len(out)} rows")
    rows = list(curves.groupby("row"))
    c.save_plot(plots.force_time([(label[i], g.time_s, g.force_N,
                                   (out.time_to_peak_s.iloc[i], out.peak_force_N.iloc[i]))
                                  for i, g in rows], title=title,
                                 displacements=[{"tissue": g.compression_m,
                                                 "pad": g.protector_compression_m,
                                                 "floor": g.floor_displacement_m}
                                                for _, g in rows]),
                path,
                None if drawn == len(out) else
                f"the curves of the first {drawn} of {len(out)} rows (--curves writes all)")


def _one(r, args, columns):
    for column, label, unit, scale, fmt in SUMMARY:
        if column not in columns:  # the tissue's share: the series law only
            continue
        line = f"{label:>18s}: {fmt.format(r[column] * scale)} {unit}".rstrip()
        if column == "max_tissue_compression_m" and \
                r[column] >= r.tissue_thickness_m * (1 - 1e-9):
            # the series law's tissue stops at its thickness: the bone's contact
            line += " (all of it: the skeleton's spring takes the rest)"
        print(line)
    print(f"{'peak reached':>18s}: {bool(r.peak_reached)}")
    if args.uncertainty:
        print(f"{'90 % predictive':>18s}: {r.peak_force_q05_N:.1f} - "
              f"{r.peak_force_q95_N:.1f} N (median {r.peak_force_q50_N:.1f})")
    print(f"{'protector':>18s}: {r.protector}")
    if "max_protector_compression_m" in columns and r.protector != "none":
        print(f"{'pad compression':>18s}: {r.max_protector_compression_m * 1e3:.2f} mm")
    print(f"{'tissue law':>18s}: {r.spring_law if 'spring_law' in columns else ''}".rstrip())
    if "contact" in columns:
        print(f"{'tissue damping law':>18s}: {r.contact}")
    print(f"{'damping from':>18s}: {r.damping_class} ({r.parameter_set})")
    if args.gradients:
        # the derivatives the subject has (none for a rigid floor's stiffness)
        for column in columns:
            if column.startswith("d_peak_d_") and not pd.isna(r[column]):
                print(f"{column:>18s}: {r[column]:.6g}")
    sys.stdout.flush()
