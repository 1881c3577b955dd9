"""`hipjax rig`: protectors in the consensus test rig, against the unprotected rig."""

from hipjax.commands import _common as c

HELP = ("a protector in the consensus test rig (Robinovitch et al. 2009: 3.4 m/s, 22-33 kg, "
        "39-55 kN/m), against the unprotected rig")


def add(sub, sets):
    t = c.make_parser(sub, "rig", HELP, "hipjax rig",
                      "hipjax rig --protector 'Safehip Soft' --plot rig.png",
                      "hipjax rig --pad-thickness-m 0.016 --pad-stiffness-N-per-m 1e6 "
                      "--pad-plateau-force-N 2000 --velocity-m-s 2")
    t.add_argument("--protector", action="append", type=c.protector_name(),
                   help="a protector of data/protector_models.csv, repeatable (all of them if "
                   "neither this nor a custom pad is given)")
    c.add_pad_flags(t)
    t.add_argument("--velocity-m-s", type=c.number(0.0, 10.0, lo_open=True), default=None,
                   help="impact velocity (m/s; the consensus 3.4 if not given)")
    t.add_argument("--effective-mass-kg", type=c.number(0.0, 300.0, lo_open=True), default=None,
                   help="effective mass (kg; 27.5, the middle of 22-33, if not given)")
    t.add_argument("--pelvic-stiffness-N-per-m", type=c.number(100.0, 1e8), default=None,
                   help="pelvic stiffness (N/m; 47000, the middle of 39-55 kN/m, if not given)")
    t.add_argument("--rig-damping-N-s-per-m", dest="rig_damping", type=c.number(0.0, 1e5),
                   default=0.0, help="the rig pelvis's damping (N s/m; an assumption)")
    t.add_argument("--output", help="CSV of the results per protector")
    t.add_argument("--json", action="store_true", help="print the results as JSON")
    t.add_argument("--plot", help="figure (.png, .pdf or .svg) of the force-time curves, with "
                   "the unprotected rig")
    t.set_defaults(func=run)


def _pads(args):
    """(ProtectorInputs, names): catalogue names, plus one custom pad when
    the pad flags are given."""
    import numpy as np

    from hipjax import protector

    # a protector named twice (in any case: --protector's type spells it as the
    # catalogue does) is tested once
    names = list(dict.fromkeys(args.protector or []))
    custom = c.custom_pad(args)
    if not names and not custom:
        names = list(protector.catalogue())
    pads = protector.from_names(names) if names else None
    if custom:
        extra = protector.make([True], **{**protector.CUSTOM_DEFAULTS, **custom})
        pads = extra if pads is None else protector.ProtectorInputs(
            *(np.concatenate([a, b]) for a, b in zip(pads, extra)))
        names.append("custom")
    return pads, names


def run(args):
    from hipjax import plots, protector, rig

    pads, names = _pads(args)
    base = rig.consensus()
    the_rig = rig.Rig(args.velocity_m_s or base.velocity_m_s,
                      args.effective_mass_kg or base.effective_mass_kg,
                      args.pelvic_stiffness_N_per_m or base.stiffness_N_per_m,
                      args.rig_damping)
    with c.printed_warnings():
        table, curves = rig.test(pads, names, the_rig, trajectory=bool(args.plot))
    view = table[["protector", "unprotected_peak_N", "protected_peak_N", "attenuation_percent",
                  "max_protector_compression_m", "protector_bottomed_out"]]
    if not args.json:
        print(f"rig: {the_rig.velocity_m_s:g} m/s, {the_rig.effective_mass_kg:g} kg, "
              f"{the_rig.stiffness_N_per_m / 1e3:g} kN/m, damping {the_rig.damping_N_s_per_m:g} "
              "N s/m (consensus: 3.4 m/s, 22-33 kg, 39-55 kN/m)")
    c.print_table(table, args, view.to_string(
        index=False, float_format=lambda v: f"{v:.1f}",
        formatters={"max_protector_compression_m": lambda v: f"{v:.4f}"}))
    c.note(protector.ranking_caveat(names))
    for row in table.itertuples():
        if row.protector_bottomed_out:
            c.warn(f"{row.protector}: the pad bottomed out (past the range of its law; the "
                   "model's pad then passes its own thickness, so its attenuation is not a "
                   "pad's)")
    if args.output:
        c.write_csv(table, args.output)
    if args.plot:
        series = [("unprotected" if name == "none" else name, g.time_s, g.force_N)
                  for name, g in curves.groupby("protector", sort=False)]
        consensus = the_rig == base
        title = ("Consensus rig" if consensus else "Rig") + (
            f" ({the_rig.velocity_m_s:g} m/s, {the_rig.effective_mass_kg:g} kg, "
            f"{the_rig.stiffness_N_per_m / 1e3:g} kN/m"
            + (f", {the_rig.damping_N_s_per_m:g} N s/m" if the_rig.damping_N_s_per_m else "")
            + "): force on the femur")
        c.save_plot(plots.force_time(series, title=title), args.plot)
    return 0
