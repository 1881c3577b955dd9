"""`hipjax sensitivity`: derivatives and elasticities of the peak force."""

from hipjax.commands import _common as c
from hipjax.commands import predict as _predict

HELP = "elasticities of the peak force (forward-mode AD)"


def add(sub, sets):
    s = c.make_parser(sub, "sensitivity", HELP,
                      "hipjax sensitivity --input subjects.csv --output elasticities.csv "
                      "--plot tornado.png",
                      "hipjax sensitivity --input subjects.csv --protector 'Safehip Soft' --json",
                      "hipjax sensitivity --sex F --height-m 1.62 --mass-kg 60 --floor soft")
    _predict.add_subject_flags(s, skip=("protector",))
    s.add_argument("--input", help="CSV of subjects (as predict); the subject flags then do "
                   "not apply")
    s.add_argument("--output", help="CSV to write (one row per subject and quantity)")
    s.add_argument("--json", action="store_true", help="print the mean elasticities as JSON")
    s.add_argument("--plot", help="figure (.png, .pdf or .svg): tornado plot of the mean "
                   "elasticities")
    s.add_argument("--parameter-set", default=None, help=sets)
    s.add_argument("--protector", default=None, type=c.protector_name("none", "custom"),
                   help="a protector of data/protector_models.csv for rows without a "
                   "`protector` cell (none if not given), or custom (with the "
                   "--protector-* flags or columns)")
    c.add_law_flags(s)
    s.set_defaults(func=run)


def run(args):
    from hipjax import plots, sensitivity

    frame, source = _predict.subject_frame(args, skip=("protector",))
    with _predict.flag_errors(), c.printed_warnings():
        table = sensitivity.local(frame, parameter_set=args.parameter_set,
                                  protector=args.protector, source=source,
                                  **c.law_options(args))
    flagged = table.drop_duplicates("row")
    flagged = flagged[flagged.warnings != ""]
    for row, text in zip(flagged.row[:_predict.MAX_ROW_WARNINGS],
                         flagged.warnings[:_predict.MAX_ROW_WARNINGS]):
        c.warn(f"row {row}: {text} (its derivatives are no better than its peak)")
    if len(flagged) > _predict.MAX_ROW_WARNINGS:
        c.warn(f"{len(flagged) - _predict.MAX_ROW_WARNINGS} more row(s) have warnings (the "
               "output's `warnings` column has them all)")
    mean = table.groupby("quantity", sort=False)["elasticity"].mean()
    mean = mean.sort_values(key=abs, ascending=False)
    c.print_table(mean.rename("mean_elasticity").reset_index(), args,
                  f"mean elasticity d ln F / d ln p over {len(frame)} subject(s)"
                  " (a floor's and a pad's quantities over the rows that have one):\n"
                  + mean.rename_axis(None).to_string(float_format=lambda v: f"{v:+.3f}"))
    if args.output:
        c.write_csv(table, args.output)
    if args.plot:
        c.save_plot(plots.tornado(mean.index, mean.values,
                                  title=f"Mean elasticity over {len(frame)} subject(s)"
                                  + (" (a floor's, a pad's over the rows with one)"
                                     if len(frame) > 1 else "")),
                    args.plot)
    return 0
