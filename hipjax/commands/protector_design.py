"""`hipjax protector-design`: the pad thickness and stiffness that minimise a
cohort's expected fracture probability."""

from hipjax.commands import _common as c

HELP = ("pad thickness and stiffness minimising a cohort's expected fracture probability, "
        "by gradient")


def add(sub, sets):
    e = c.make_parser(sub, "protector-design", HELP,
                      "hipjax protector-design --subjects 16 --max-thickness-m 0.015 --grid 5 "
                      "--plot design.png",
                      "hipjax protector-design --input subjects.csv --floor soft --output pad.json")
    c.design_exit_status(e, "the designed pad bottoms out for some subject")
    e.add_argument("--input", help="CSV cohort (predict's columns; its floor and protector "
                   "columns are replaced); default: the default cohort, standing falls")
    c.add_subjects(e, 16)
    e.add_argument("--floor", default="rigid", type=c.floor_name(),
                   help="the floor every subject falls on")
    e.add_argument("--min-thickness-m", dest="min_thickness",
                   type=c.number(0.0, 0.1, lo_open=True), default=0.004, help="thinnest pad (m)")
    e.add_argument("--max-thickness-m", dest="max_thickness",
                   type=c.number(0.0, 0.1, lo_open=True), default=0.02,
                   help="thickest pad (m): the comfort bound")
    e.add_argument("--min-stiffness-N-per-m", dest="min_stiffness",
                   type=c.number(100.0, 1e8), default=2e4,
                   help="lowest initial pad stiffness (N/m)")
    e.add_argument("--max-stiffness-N-per-m", dest="max_stiffness",
                   type=c.number(100.0, 1e8), default=2e6,
                   help="highest initial pad stiffness (N/m)")
    e.add_argument("--like", default="Safehip Soft", type=c.protector_name(),
                   help="the catalogue protector whose other properties (plateau, load share, "
                   "mass, densification strain, damping) the pad keeps")
    # the pad's thickness and stiffness are what the design chooses (refused in run)
    c.add_pad_flags(e, "instead of --like's", hidden=("thickness_m", "stiffness_N_per_m"),
                    defaults=False)
    e.add_argument("--steps", type=c.number(1, 10_000, integer=True), default=80,
                   help="optimiser steps")
    e.add_argument("--grid", type=c.number(2, 50, integer=True), default=None,
                   help="also evaluate an N x N grid over the bounds (the check)")
    e.add_argument("--parameter-set", default=None, help=sets)
    e.add_argument("--seed", type=c.number(0, None, integer=True), default=c.default(0),
                   help="random seed of the default cohort")
    e.add_argument("--output", help="JSON file to write")
    e.add_argument("--json", action="store_true", help="print the result as JSON")
    e.add_argument("--plot", help="figure (.png, .pdf or .svg): the grid's map with both optima "
                   "(with --grid), else the objective by step")
    c.add_law_flags(e)
    e.set_defaults(func=run)


def run(args):
    from hipjax import plots, population

    c.ordered(args, "min_thickness", "max_thickness", "--min-thickness-m",
              "--max-thickness-m")
    c.ordered(args, "min_stiffness", "max_stiffness", "--min-stiffness-N-per-m",
              "--max-stiffness-N-per-m")
    if args.pad_thickness_m is not None or args.pad_stiffness_N_per_m is not None:
        from hipjax.errors import InputError

        raise InputError("--pad-thickness-m and --pad-stiffness-N-per-m are what the design "
                         "chooses: give their bounds instead (--min-thickness-m, ...)")
    c.only_without_input(args, "subjects", "seed")
    passes = args.steps + (args.grid**2 if args.grid else 0)
    what = "--steps" + (" plus --grid squared" if args.grid else "")
    if not args.input:
        c.check_design_work(args.subjects, passes, what)
    frame = c.cohort_input(args, ("floor", "protector"))
    if frame is not None:
        c.check_design_work(len(frame), passes, what)
    if frame is None:
        frame = population.cohort(args.subjects, seed=args.seed)
    pad = {field: getattr(args, dest) for dest, field, _ in c.pad_flags()
           if getattr(args, dest) is not None}
    with c.printed_warnings():
        r = population.protector_design(
            frame, floor=args.floor, thickness_bounds=(args.min_thickness, args.max_thickness),
            stiffness_bounds=(args.min_stiffness, args.max_stiffness), like=args.like,
            steps=args.steps, grid=(args.grid, args.grid) if args.grid else None,
            parameter_set=args.parameter_set, progress=True,
            source=args.input or "the default cohort", **pad, **c.law_options(args))
    summary = {k: v for k, v in r.items() if k not in ("history", "grid")}
    # what `objective` (and `planned_objective`, `unprotected`) is, for a reader of the file
    summary["objective_is"] = "expected_fracture_probability"
    summary["run"] = c.run_record(args)
    # the properties the pad keeps: --like's, or the --pad-* flags' where given
    given = {k for k in r["held_fixed"] if getattr(args, f"pad_{k}", None) is not None}
    if not r["feasible"]:
        grid = r.get("grid_best")
        if grid is not None and grid["bottomed_out_fraction"] == 0:
            better = (f"the grid's best cell where no subject bottoms out is "
                      f"{1e3 * grid['thickness_m']:.3g} mm, "
                      f"{grid['stiffness_N_per_m'] / 1e3:.4g} kN/m "
                      f"({grid['objective']:.4f}): take that one, or raise the lower bounds")
        else:
            better = ("raise --min-thickness-m or --min-stiffness-N-per-m, or map the box "
                      "with --grid for a cell where no subject bottoms out")
        c.warn(f"the designed pad bottoms out for {100 * r['bottomed_out_fraction']:.0f} % of "
               "the cohort: the model's pad then passes its own thickness, so its low peak "
               f"is no pad's (docs/protectors.md); not a design to take: {better}")
    elif r.get("best_unbottomed_step"):
        c.warn("the optimiser's last step bottomed the pad out for some subject: the design "
               "is its best step where no subject did (converged: false)")
    elif not r["converged"]:
        c.warn(f"the design is not converged after {args.steps} steps (the optimiser was "
               "still moving it): give more --steps")
    if "grid_best" in r and r["grid_best"]["bottomed_out_fraction"] > 0:
        c.warn("every pad of the grid bottoms out for some subject: its best is not a design "
               "to take either")
    if args.json:
        import json

        print(json.dumps(summary, indent=1))
    else:
        fixed = ", ".join(f"{k} {v:g}" + (" (given)" if k in given else "")
                          for k, v in r["held_fixed"].items())
        print(f"pad: {1e3 * r['thickness_m']:.3g} mm, initial stiffness "
              f"{r['stiffness_N_per_m'] / 1e3:.4g} kN/m on the {args.floor} floor (held "
              f"fixed, as {r['like']} unless given: {fixed})\n"
              f"expected fracture probability: {r['objective']:.4f} (planned path "
              f"{r['planned_objective']:.4f}) against {r['unprotected']:.4f} without a pad\n"
              f"on bounds: {', '.join(r['on_bound']) or 'none'}; converged: {r['converged']}; "
              f"feasible (no subject bottoms the pad out): {r['feasible']}"
              + (f"\ngrid best: {1e3 * r['grid_best']['thickness_m']:.3g} mm, "
                 f"{r['grid_best']['stiffness_N_per_m'] / 1e3:.4g} kN/m, "
                 f"{r['grid_best']['objective']:.4f}" if "grid_best" in r else ""))
    if {"max thickness", "max stiffness"} <= set(r["on_bound"]):
        c.note("the design sits on the box's thickest, stiffest corner: under the pad's "
               "plateau and its load share (force diverted past the trochanter while the pad "
               "is uncrushed, an assumed form with a fitted share) the thickest, stiffest pad "
               "wins, so the bounds decide it, not the optimiser (docs/protectors.md)")
    if args.output:
        c.write_json(summary, args.output)
    if args.plot:
        fig = plots.design_map(r, title="Protector design on the "
                               f"{args.floor} floor: expected fracture probability") \
            if "grid" in r else plots.history(
            r["history"], ylabel="expected fracture probability",
            reference=(f"without a pad: {r['unprotected']:.4f}", r["unprotected"]),
            title=f"Protector design on the {args.floor} floor: objective by step")
        c.save_plot(fig, args.plot)
    return 0 if r["feasible"] else c.INFEASIBLE_EXIT
