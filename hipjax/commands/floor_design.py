"""`hipjax floor-design`: the floor stiffness and thickness that minimise a
cohort's peak force, the floor's deflection kept within a fraction of its
thickness."""

from hipjax.commands import _common as c

HELP = "floor stiffness and thickness minimising the peak, deflection limited"


# A padded subject's pass costs about six bare ones in floor design (its stack
# runs at the step of the lightest floor in the bounds: 510 against 3,009
# subject-passes a second, 2,000 standing falls under Safehip Soft, 20 steps,
# 2026-12-24); the budget counts it so.
PADDED_PASS_COST = 6


def add(sub, sets):
    d = c.make_parser(sub, "floor-design", HELP,
                      "hipjax floor-design --subjects 64 --output floor.json",
                      "hipjax floor-design --min-stiffness-N-per-m 50000 --max-thickness-m 0.05",
                      "hipjax floor-design --subjects 32 --protector 'Safehip Soft'")
    c.design_exit_status(d, "no design in the bounds keeps the deflection limit")
    d.add_argument("--input", help="CSV cohort (predict's columns; its floor columns are "
                   "replaced, its protector columns kept); default: the default cohort, "
                   "standing falls")
    d.add_argument("--protector", default=None, type=c.protector_name("none"),
                   help="a protector of data/protector_models.csv worn by the whole cohort "
                   "(it replaces the --input CSV's protector columns); default: the CSV's "
                   "own, or none")
    c.add_subjects(d, 64)
    d.add_argument("--min-stiffness-N-per-m", dest="min_stiffness",
                   type=c.number(100.0, 1e9), default=20e3, help="lowest floor stiffness (N/m)")
    d.add_argument("--max-stiffness-N-per-m", dest="max_stiffness",
                   type=c.number(100.0, 1e9), default=500e3, help="highest floor stiffness (N/m)")
    d.add_argument("--min-thickness-m", dest="min_thickness",
                   type=c.number(0.0, 1.0, lo_open=True), default=0.01, help="thinnest floor (m)")
    d.add_argument("--max-thickness-m", dest="max_thickness",
                   type=c.number(0.0, 1.0, lo_open=True), default=0.15, help="thickest floor (m)")
    d.add_argument("--objective", default="mean", choices=["mean", "quantile"], type=str.lower,
                   help="minimise the cohort's mean peak or a quantile of it")
    d.add_argument("--quantile", type=c.number(0.0, 1.0, lo_open=True, hi_open=True),
                   default=c.default(0.95), help="the quantile, with --objective quantile")
    d.add_argument("--max-deflection-fraction", type=c.number(0.0, 1.0, lo_open=True),
                   default=0.5, help="the constraint: no subject's floor deflection beyond this "
                   "fraction of the floor's thickness (an assumption of hipjax)")
    d.add_argument("--steps", type=c.number(1, 10_000, integer=True), default=150,
                   help="optimiser steps (over the augmented Lagrangian's rounds)")
    d.add_argument("--parameter-set", default=None, help=sets)
    d.add_argument("--seed", type=c.number(0, None, integer=True), default=c.default(0),
                   help="random seed of the default cohort")
    d.add_argument("--output", help="JSON file to write")
    d.add_argument("--json", action="store_true", help="print the result as JSON")
    d.add_argument("--plot", help="figure (.png, .pdf or .svg) of the Lagrangian over the "
                   "optimiser's steps")
    c.add_law_flags(d)
    d.set_defaults(func=run)


def run(args):
    from hipjax import plots, population

    c.ordered(args, "min_stiffness", "max_stiffness", "--min-stiffness-N-per-m",
              "--max-stiffness-N-per-m")
    c.ordered(args, "min_thickness", "max_thickness", "--min-thickness-m",
              "--max-thickness-m")
    c.only_without_input(args, "subjects", "seed")
    if args.objective != "quantile" and c.given(args, "quantile"):
        raise c.InputError("--quantile: used with --objective quantile only (the objective "
                           f"is the {args.objective})")
    worn = args.protector not in (None, "none")
    if not args.input:
        c.check_design_work(args.subjects, args.steps, "--steps",
                            padded=args.subjects if worn else 0,
                            padded_cost=PADDED_PASS_COST)
    frame = c.cohort_input(args, ("floor",) + (("protector",) if args.protector else ()))
    if frame is not None:
        if args.protector:
            frame = frame.assign(protector=args.protector)
        from hipjax import frame as _frame

        padded = int(_frame.to_protectors(frame, source=args.input)[0].present.sum())
        c.check_design_work(len(frame), args.steps, "--steps", padded=padded,
                            padded_cost=PADDED_PASS_COST)
    if frame is None:
        frame = population.cohort(args.subjects, seed=args.seed)
        if worn:
            frame = frame.assign(protector=args.protector)
    with c.printed_warnings():
        r = population.floor_design(
            frame, stiffness_bounds=(args.min_stiffness, args.max_stiffness),
            thickness_bounds=(args.min_thickness, args.max_thickness),
            objective=args.objective, quantile=args.quantile,
            max_deflection_fraction=args.max_deflection_fraction, steps=args.steps,
            parameter_set=args.parameter_set, progress=True,
            source=args.input or "the default cohort", **c.law_options(args))
    result = {k: v for k, v in r.items() if k not in ("history", "score", "deflection")}
    # what was run, for a reader of the file
    result.update(objective=args.objective,
                  quantile=float(args.quantile) if args.objective == "quantile" else None,
                  run=c.run_record(args))
    objective = ("mean" if args.objective == "mean" else f"{args.quantile:g} quantile of the")
    if args.json:
        import json

        print(json.dumps(result, indent=1))
    else:
        kept = "kept" if r["feasible"] else "NOT kept (the closest design found)"
        print(f"floor: {r['stiffness_N_per_m'] / 1e3:.1f} kN/m, {1e3 * r['thickness_m']:.1f} mm "
              f"thick (step {r['time_step_s']:.2g} s)\n"
              f"{objective} peak: {r['peak_N']:.0f} N against {r['rigid_N']:.0f} N on a "
              f"rigid floor ({abs(r['attenuation_pct']):.1f} % "
              f"{'lower' if r['attenuation_pct'] >= 0 else 'higher'})\n"
              f"largest deflection: {r['max_deflection_fraction']:.3f} of the thickness, limit "
              f"{r['limit']}: {kept}\n"
              f"on bounds: {', '.join(r['on_bound']) or 'none'}; converged: {r['converged']}"
              + (f" (first-order gain still open: {100 * r['open_gain']:.1f} %)\n"
                 if r["feasible"] else " (no design in the bounds keeps the limit)\n")
              + f"protectors: {', '.join(f'{k} ({v})' for k, v in r['protectors'].items())}")
    if not r["feasible"]:
        c.warn("no design within the bounds keeps the deflection limit; the result is the "
               "closest found (raise the stiffness or thickness bounds)")
    elif not r["converged"]:
        c.warn(f"the design is not converged: a feasible move could still lower the peak by "
               f"about {100 * r['open_gain']:.1f} % to first order; give more --steps")
    if args.output:
        c.write_json(result, args.output)
    if args.plot:
        pad = "" if not worn else f", {args.protector}"
        c.save_plot(plots.history(
            r["history"], ylabel="Lagrangian (N)",
            reference=(f"rigid floor: {r['rigid_N']:.0f} N", r["rigid_N"]),
            title=f"Floor design{pad}: the augmented Lagrangian by step; design "
                  f"{r['stiffness_N_per_m'] / 1e3:.1f} kN/m, {1e3 * r['thickness_m']:.1f} mm, "
                  f"{objective} peak {r['peak_N']:.0f} N"
                  + ("" if r["converged"] else " (not converged)")), args.plot)
    return 0 if r["feasible"] else c.INFEASIBLE_EXIT
