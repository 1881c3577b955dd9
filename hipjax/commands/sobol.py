"""`hipjax sobol`: first-order and total Sobol indices of the peak force."""

from hipjax.commands import _common as c
from hipjax.errors import InputError

HELP = "first-order and total Sobol indices of the peak force"


def add(sub, sets):
    g = c.make_parser(sub, "sobol", HELP,
                      "hipjax sobol --vary velocity_m_s=uniform:2.5,4 "
                      "--vary effective_mass_kg=uniform:20,40 --floor soft --base-samples 2048",
                      "hipjax sobol --vary height_m=uniform:1.5,1.9 "
                      "--vary mass_kg=uniform:50,90 --json")
    g.add_argument("--vary", action="append", required=True,
                   help="COLUMN=KIND:A,B, a numeric predict input column with KIND uniform "
                        "(low,high), normal (mean,sd) or lognormal (median,sd of log); "
                        "repeatable")
    g.add_argument("--sex", default="F", type=str.upper, choices=["F", "M"],
                   help="M or F, for every sample")
    g.add_argument("--height-m", type=c.number(0.5, 2.5, lo_open=True), default=1.65,
                   help="body height (m), unless varied")
    g.add_argument("--mass-kg", type=c.number(10.0, 300.0, lo_open=True), default=65.0,
                   help="body mass (kg), unless varied")
    g.add_argument("--fall", default="jackknife", type=str.lower,
                   choices=["jackknife", "pointmass", "given", "video"],
                   help="fall model (varied velocity or effective mass override it)")
    g.add_argument("--floor", default="rigid", type=c.floor_name("custom"),
                   help="floor name, for every sample")
    g.add_argument("--base-samples", type=c.number(16, 1_000_000, integer=True), default=2000,
                   help="base sample size N (N (d + 2) simulations for d varied inputs)")
    g.add_argument("--seed", type=c.number(0, None, integer=True), default=0,
                   help="random seed")
    g.add_argument("--parameter-set", default=None, help=sets)
    g.add_argument("--output", help="CSV of the indices with their 95 %% intervals")
    g.add_argument("--json", action="store_true", help="print the indices as JSON")
    g.add_argument("--plot", help="PNG bar chart of the indices")
    c.add_law_flags(g)
    g.set_defaults(func=run)


def _distribution(text):
    name, _, rest = text.partition("=")
    kind, _, numbers = rest.partition(":")
    try:
        a, b = (float(x) for x in numbers.split(","))
    except ValueError:
        raise InputError(f"--vary '{text}': write NAME=KIND:A,B, e.g. "
                         "velocity_m_s=uniform:2,4") from None
    return name.strip(), (kind.strip().lower(), a, b)


def run(args):
    from hipjax import plots, sobol

    dist = dict(_distribution(t) for t in args.vary)
    if len(dist) < len(args.vary):
        raise InputError("--vary names an input twice")
    missing = [k for k in ("floor_stiffness_N_per_m", "floor_thickness_m") if k not in dist]
    if args.floor == "custom" and missing:
        raise InputError(f"--floor custom: vary its {' and '.join(missing)} too (--vary "
                         f"{missing[0]}=uniform:A,B), or name a catalogue floor")
    try:
        base = {"sex": args.sex, "floor": args.floor, "fall": args.fall}
        for column, value in (("height_m", args.height_m), ("mass_kg", args.mass_kg)):
            if column not in dist:
                base[column] = value
        with c.printed_warnings():
            table = sobol.peak_force_indices(base, dist, args.base_samples, seed=args.seed,
                                             parameter_set=args.parameter_set,
                                             **c.law_options(args))
    except InputError:
        raise
    except ValueError as err:
        raise InputError(f"--vary: {err}") from None
    c.print_table(table, args, table.to_string(index=False,
                                               float_format=lambda v: f"{v:.3f}"))
    if args.output:
        c.write_csv(table, args.output)
    if args.plot:
        c.save_plot(plots.sobol_bars(table), args.plot)
    return 0
