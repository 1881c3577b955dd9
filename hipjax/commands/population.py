"""`hipjax population`: a virtual cohort's peak forces and fracture risk per
floor and protector."""

import os

from hipjax.commands import _common as c

HELP = "peak-force distribution and fracture risk of a virtual cohort"
# The flags of --floor custom (column: help).
CUSTOM_FLOOR = {"floor_stiffness_N_per_m": "the custom floor's stiffness (N/m)",
                "floor_thickness_m": "the custom floor's thickness (m)",
                "floor_damping_ratio": "the custom floor's damping ratio (0.1 if not given)"}


def add(sub, sets):
    p = c.make_parser(sub, "population", HELP,
                      "hipjax population --subjects 100000 --floor all --threshold-N 4000 "
                      "--plot violins.png",
                      "hipjax population --subjects 10000 --floor rigid --floor soft "
                      "--output summary.csv",
                      "hipjax population --subjects 2000 --floor rigid --floor soft --protector "
                      "none --protector 'Safehip Soft' --risk-plot risk.png",
                      "hipjax population --input cohort.csv --floor rigid --pad-thickness-m 0.015 "
                      "--pad-stiffness-N-per-m 4e5")
    p.add_argument("--input", help="CSV cohort (predict's columns; its floor and protector "
                   "columns are replaced by --floor and --protector); default: the default "
                   "cohort")
    c.add_subjects(p, 100_000)
    p.add_argument("--floor", action="append", default=None, type=c.floor_name("all", "custom"),
                   help="a floor name, repeatable, 'all' (all if not given), or 'custom' (a "
                        "floor of --floor-stiffness-N-per-m and --floor-thickness-m, such as "
                        "one floor-design chose)")
    from hipjax.frame import RANGES

    for column, text in CUSTOM_FLOOR.items():
        lo, hi, open_lo = RANGES[column]
        p.add_argument(c.flag(column), dest=column, default=None,
                       type=c.number(lo, hi, lo_open=open_lo),
                       help=f"{text} (with --floor custom only)")
    p.add_argument("--male-fraction", type=c.number(0.0, 1.0), default=c.default(0.5),
                   help="share of men in the default cohort")
    p.add_argument("--fall", default=None, choices=["jackknife", "pointmass", "video"],
                   type=str.lower, help="fall model of every subject of the default cohort "
                   "(jackknife if not given)")
    p.add_argument("--drop-height-m", type=c.number(0.0, 2.0, lo_open=True),
                   default=c.default(0.05), help="drop height of a pointmass fall (m)")
    p.add_argument("--threshold-N", dest="threshold_n", type=c.number(0.0, 1e6, lo_open=True),
                   default=None, help="report the fraction of peaks above this force (N)")
    p.add_argument("--parameter-set", default=None, help=sets)
    p.add_argument("--chunk-size", type=c.number(1, 1_000_000, integer=True), default=None,
                   help="subjects per device per call (sized to the cache if not given)")
    p.add_argument("--devices", type=c.number(1, 256, integer=True), default=None,
                   help="CPU devices (one per core if not given)")
    p.add_argument("--seed", type=c.number(0, None, integer=True), default=c.default(0),
                   help="random seed of the default cohort")
    p.add_argument("--output", help="CSV of the per-floor summary")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.add_argument("--protector", action="append", default=None, type=c.protector_name("none"),
                   help="'none' or a protector of data/protector_models.csv, repeatable "
                        "(none if neither this nor a custom pad is given); every floor is "
                        "run with each")
    c.add_pad_flags(p, "a custom protector, run beside the --protector ones (add "
                       "--protector none for the bare cohort too)")
    p.add_argument("--plot", help="figure (.png, .pdf or .svg): violin plot of the peaks per "
                   "floor (and protector)")
    p.add_argument("--risk-plot", help="figure (.png, .pdf or .svg) of the fracture probability "
                   "against BMI, by floor and protector")
    p.add_argument("--coordinator", default=c.default("127.0.0.1:47701"),
                   help="multi-host: address of process 0 (host:port)")
    p.add_argument("--num-processes", type=c.number(1, 1024, integer=True), default=1,
                   help="multi-host: process count")
    p.add_argument("--process-id", type=c.number(0, 1023, integer=True), default=0,
                   help="multi-host: this process")
    p.add_argument("--join-timeout-s", type=c.number(1, 3600, integer=True), default=120,
                   help="multi-host: how long to wait for the other processes to join")
    c.add_law_flags(p)
    p.set_defaults(func=run, before_jax=before_jax)


BYTES_IN_FLIGHT = 1024


def before_jax(args):
    """Devices are asked for before JAX starts."""
    from hipjax import devices

    if args.chunk_size is not None:
        # each device holds its chunk's subjects while it runs (about 400 bytes
        # each measured at 200,000 a chunk; BYTES_IN_FLIGHT allows for the
        # outputs and a margin)
        count = args.devices or os.cpu_count()
        need = count * args.chunk_size * BYTES_IN_FLIGHT
        budget = c.memory_budget_bytes()
        if need > budget:
            raise c.InputError(
                f"--chunk-size {args.chunk_size:,} on {count} devices holds "
                f"{count * args.chunk_size:,} subjects at once, about {need / 1024**3:.1f} GiB, "
                f"over the budget of {budget / 1024**3:.1f} GiB (half this machine's memory): "
                f"the largest chunk that fits is {budget // (count * BYTES_IN_FLIGHT):,}")
    devices.use_all_cores(args.devices or os.cpu_count())
    if args.process_id >= args.num_processes:
        from hipjax.errors import InputError

        raise InputError(f"--process-id {args.process_id} must be below --num-processes "
                         f"{args.num_processes}")
    if args.num_processes == 1 and c.given(args, "coordinator"):
        raise c.InputError("--coordinator: used with --num-processes above 1 only")
    if args.num_processes > 1:
        c.warn(f"process {args.process_id} of {args.num_processes}: waiting up to "
               f"{args.join_timeout_s} s (--join-timeout-s) for the others to join at "
               f"{args.coordinator}; each runs this command with its own --process-id "
               f"0-{args.num_processes - 1}, and without them the run stops")
        devices.initialize_distributed(args.coordinator, args.num_processes, args.process_id,
                                       args.join_timeout_s)


def run(args):
    import jax

    from hipjax import plots, population

    # 'all' among others means all (and a custom floor beside them); a floor
    # named twice runs once
    floors = list(dict.fromkeys(args.floor or []))
    if "all" in floors:
        from hipjax import data

        floors = list(data.load_floors().floor) + ["custom"] if "custom" in floors else []
    floors = floors or None
    given = {k: getattr(args, k) for k in CUSTOM_FLOOR if getattr(args, k) is not None}
    if floors is not None and "custom" in floors:
        missing = [k for k in ("floor_stiffness_N_per_m", "floor_thickness_m") if k not in given]
        if missing:
            raise c.InputError(f"--floor custom needs {' and '.join(map(c.flag, missing))}")
        floors = [("custom", given) if f == "custom" else f for f in floors]
    elif given:
        raise c.InputError(f"{', '.join(map(c.flag, given))}: used with --floor custom only")
    c.only_without_input(args, "subjects", "male_fraction", "seed", "fall", "drop_height_m")
    fall = args.fall or "jackknife"
    if fall != "pointmass" and c.given(args, "drop_height_m"):
        raise c.InputError(f"--drop-height-m: used by a pointmass fall only (--fall pointmass), "
                         f"and this cohort's fall is {fall}")
    frame = c.cohort_input(args, ("floor", "protector"))
    if frame is None:
        frame = population.cohort(args.subjects, male_fraction=args.male_fraction,
                                  seed=args.seed, fall=fall)
        if fall == "pointmass":
            frame["drop_height_m"] = float(args.drop_height_m)
    protectors = list(dict.fromkeys(args.protector or ([] if c.custom_pad(args) else ["none"])))
    pad = c.custom_pad(args)
    if pad:
        protectors.append(("custom", pad))
    with c.printed_warnings():
        summary, peaks = population.peaks_by_floor(frame, floors, protectors=protectors,
                                                   threshold_N=args.threshold_n,
                                                   chunk_size=args.chunk_size, progress=True,
                                                   parameter_set=args.parameter_set,
                                                   source=args.input or "the default cohort",
                                                   **c.law_options(args))
    if jax.process_index() != 0:
        return 0
    # forces to the newton; ratios, fractions and probabilities to 3 decimals
    # (a factor of risk of 1.12 is not 1)
    forces = {col: "{:.0f}".format for col in summary.columns
              if col.endswith("_N") and not col.startswith("fraction")}
    # the pads' properties are the output file's and --json's, not the screen's
    from hipjax import frame as _frame

    shown = summary.drop(columns=[col for col in _frame.PAD_COLUMNS if col in summary])
    # --json and --output say which cohort they summarise, alike
    recorded = summary.assign(**cohort_record(args, fall))
    c.print_table(recorded, args, shown.to_string(
        index=False, formatters=forces, float_format="{:.3f}".format))
    from hipjax import protector

    c.note(protector.ranking_caveat([p for p in protectors if isinstance(p, str)]))
    if args.output:
        c.write_csv(recorded, args.output)

    def floor_label(name):
        # a custom floor drawn with what it is
        if name != "custom":
            return name
        return (f"custom ({given['floor_stiffness_N_per_m'] / 1e3:.3g} kN/m, "
                f"{1e3 * given['floor_thickness_m']:.3g} mm)")

    # the model the figures are of
    model = "; ".join(dict.fromkeys(
        f"{r.parameter_set}, {r.spring_law} spring, {r.contact} damping"
        for r in summary.itertuples())) if "contact" in summary else None
    if args.plot:
        named = {floor_label(k) if isinstance(k, str) else
                 (floor_label(k[0]) if k[1] == "none" else f"{floor_label(k[0])}, {k[1]}"): v
                 for k, v in peaks.items()}
        padded = any(not isinstance(k, str) and k[1] != "none" for k in peaks)
        title = ("Peak hip force by floor" + (" and protector" if padded else "")
                 + (f" ({model})" if model else ""))
        c.save_plot(plots.violins(named, threshold_N=args.threshold_n, title=title), args.plot)
    if args.risk_plot:
        risk = population.risk_frame(frame, peaks)
        risk["floor"] = risk.floor.map(floor_label)
        c.save_plot(plots.risk_by_bmi(risk, title="Fracture probability by BMI"
                                      + (f" ({model})" if model else "")), args.risk_plot)
    return 0


def cohort_record(args, fall):
    """The columns a written summary adds to say which cohort it summarises:
    the input file, or the default cohort's seed, share of men and fall (its
    size is the summary's `n`); and hipjax's version."""
    import hipjax

    if args.input:
        record = {"input": str(args.input)}
    else:
        record = {"input": "the default cohort", "seed": int(args.seed),
                  "male_fraction": float(args.male_fraction), "fall": fall}
        if fall == "pointmass":
            record["drop_height_m"] = float(args.drop_height_m)
    return {**record, "hipjax_version": hipjax.__version__}
