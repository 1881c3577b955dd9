"""`hipjax reproduce`: Lau et al. (2022) Tables 3 and 4 and Figure 3, side by
side with hipjax. Reference numbers come from the paper's printed tables in
data/, never from hipjax itself."""

import json
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

import hipjax
from hipjax import data, io, runner, plots
from hipjax.metrics import error_vs_experiment

TABLE3_INPUTS = ["case_id", "study", "sex", "height_m", "mass_kg", "fall", "drop_height_m",
                 "velocity_m_s", "effective_mass_kg", "tissue_stiffness_factor"]
FLOORS = ("firm", "semifirm", "semisoft", "soft")


def _say(text):
    print(text, file=sys.stderr, flush=True)


def table3(parameter_set=None):
    """Every Table 3 row: experiment, paper model, hipjax and the errors (%)."""
    t3 = data.load_table3()
    out = hipjax.predict(t3[TABLE3_INPUTS], parameter_set=parameter_set, source="table3")
    rows = pd.DataFrame({
        "case": t3.case_id, "sex": t3.sex, "height_m": t3.height_m, "mass_kg": t3.mass_kg,
        "bmi": out.bmi_kg_per_m2, "experiment_peak_N": t3.experiment_peak_N,
        "experiment_low_N": t3.experiment_low_N, "experiment_high_N": t3.experiment_high_N,
        "paper_model_peak_N": t3.paper_model_peak_N, "hipjax_peak_N": out.peak_force_N,
        "damping_N_s_per_m": out.tissue_damping_N_s_per_m, "damping_class": out.damping_class,
        "peak_reached": out.peak_reached, "warnings": out.warnings})
    rows["hipjax_vs_paper_pct"] = 100 * (rows.hipjax_peak_N / rows.paper_model_peak_N - 1)
    rows["paper_vs_experiment_pct"] = error_vs_experiment(rows, rows.paper_model_peak_N)
    rows["hipjax_vs_experiment_pct"] = error_vs_experiment(rows, rows.hipjax_peak_N)
    return rows


def _case3_on(floors, **overrides):
    t3 = data.load_table3()
    subject = t3[t3.case_id == "3"][TABLE3_INPUTS].iloc[0].to_dict()
    frame = pd.DataFrame([{**subject, "floor": f} for f in ("rigid",) + tuple(floors)])
    for column, value in overrides.items():
        frame[column] = value
    return frame


def attenuation(*, scheme="monolithic", dt=None, floor_mass_factor=1.0, parameter_set=None):
    """% attenuation of the Case 3 subject's peak on each foam floor vs rigid."""
    frame = _case3_on(FLOORS)
    if floor_mass_factor != 1.0:
        # Heavier floor: same stiffness and thickness, density scaled.
        floors = data.load_floors().set_index("floor")
        frame.loc[1:, "floor_stiffness_N_per_m"] = [floors.stiffness_N_per_m[f] for f in FLOORS]
        frame.loc[1:, "floor_thickness_m"] = [floors.thickness_m[f] for f in FLOORS]
        frame.loc[1:, "floor"] = "custom"
        frame.loc[1:, "floor_density_kg_per_m3"] = 46.6 * floor_mass_factor  # the foam floors
    out = hipjax.predict(frame, scheme=scheme, dt=dt, parameter_set=parameter_set)
    peaks = out.peak_force_N.to_numpy()
    return 100 * (1 - peaks[1:] / peaks[0]), peaks


def table4(parameter_set=None):
    t4 = data.load_table4()
    att, peaks = attenuation(parameter_set=parameter_set)
    return pd.DataFrame({
        "floor": t4.floor, "paper_attenuation_pct": t4.paper_attenuation_pct,
        "experiment_attenuation_low_pct": t4.experiment_attenuation_low_pct,
        "experiment_attenuation_high_pct": t4.experiment_attenuation_high_pct,
        "hipjax_attenuation_pct": att, "hipjax_peak_N": peaks[1:],
        "hipjax_rigid_peak_N": peaks[0]})


def table4_variants(parameter_set=None):
    """Attenuation under the readings that could explain a gap to the paper:
    scheme and time step (the paper's partitioned Newmark at coarse steps), and
    the floor mass (the paper gives density and area, but a heavier floor is
    the one free assumption that shifts attenuation)."""
    paper = data.load_table4().paper_attenuation_pct.to_numpy()
    rows = []
    variants = [("monolithic", dt, 1.0) for dt in (5e-5, 1e-4, 5e-4, 1e-3)]
    variants += [("partitioned", dt, 1.0) for dt in (5e-5, 1e-4, 1e-3, 2e-3, 5e-3)]
    variants += [("monolithic", 5e-5, k) for k in (10.0, 100.0)]
    for scheme, dt, mass in variants:
        att, _ = attenuation(scheme=scheme, dt=dt, floor_mass_factor=mass,
                             parameter_set=parameter_set)
        rows.append({"scheme": scheme, "dt_s": dt, "floor_mass_factor": mass,
                     **{f"{f}_pct": a for f, a in zip(FLOORS, att)},
                     "rms_vs_paper_pct": float(np.sqrt(np.mean((att - paper) ** 2)))})
    return pd.DataFrame(rows)


def figure3_curves(parameter_set=None):
    t3 = data.load_table3()
    frame = t3[t3["case"] == "1"][TABLE3_INPUTS].reset_index(drop=True)
    traj = hipjax.trajectory(frame, parameter_set=parameter_set)
    curves = []
    for i, sex in enumerate(frame.sex):
        part = traj[traj.row == i]
        label = f"Case 1 {'male' if sex == 'M' else 'female'} (paper: " \
                f"{t3[t3['case'] == '1'].paper_model_peak_N.iloc[i]:.0f} N)"
        curves.append((label, part.time_s.to_numpy(), part.force_N.to_numpy()))
    return curves


def _markdown(frame, columns, fmt="{:.1f}"):
    head = "| " + " | ".join(columns) + " |\n|" + "---|" * len(columns) + "\n"
    body = ""
    for _, r in frame[columns].iterrows():
        cells = []
        for v in r:
            if isinstance(v, (float, np.floating)):
                cells.append("" if np.isnan(v) else fmt.format(v))
            else:
                cells.append(str(v))
        body += "| " + " | ".join(cells) + " |\n"
    return head + body


def summary(t3, t4):
    err = np.abs(t3.hipjax_vs_paper_pct)
    return {"table3_max_abs_vs_paper_pct": float(err.max()),
            "table3_median_abs_vs_paper_pct": float(np.median(err)),
            "table3_median_abs_vs_experiment_pct":
                float(np.median(np.abs(t3.hipjax_vs_experiment_pct))),
            "paper_median_abs_vs_experiment_pct":
                float(np.median(np.abs(t3.paper_vs_experiment_pct))),
            "table4_max_abs_vs_paper_pct":
                float(np.max(np.abs(t4.hipjax_attenuation_pct - t4.paper_attenuation_pct)))}


def report(t3, t4, variants, s, out_dir):
    t3_cols = ["case", "sex", "bmi", "experiment_peak_N", "experiment_low_N",
               "experiment_high_N", "paper_model_peak_N", "hipjax_peak_N",
               "hipjax_vs_paper_pct", "hipjax_vs_experiment_pct", "paper_vs_experiment_pct",
               "damping_N_s_per_m"]
    t4_cols = ["floor", "paper_attenuation_pct", "experiment_attenuation_low_pct",
               "experiment_attenuation_high_pct", "hipjax_attenuation_pct"]
    best = variants.sort_values("rms_vs_paper_pct").iloc[0]
    return f"""# Lau et al. (2022) reproduced by hipjax

{_provenance()}

Paper: {hipjax.citations()[0]}.
Parameters: `lau2022` (Table 1 regressions, Table 2 floors) with the damping table
that hipjax **recovered** by fitting the paper's own Table 3 model column
(`data/damping_recovered.csv`; not measured values).

## Table 3: rigid floor

{_markdown(t3, t3_cols)}
hipjax vs the paper's model: max |error| {s['table3_max_abs_vs_paper_pct']:.2f} %,
median {s['table3_median_abs_vs_paper_pct']:.2f} % (target: max 5 %, median 1 %;
{_verdict(s)}).
{_alone(t3)}Against the experiments, hipjax's median |error| is
{s['table3_median_abs_vs_experiment_pct']:.1f} % and the paper's
{s['paper_median_abs_vs_experiment_pct']:.1f} % (a range target counts 0 inside it).

{_flagged(t3)}
![parity](parity.png)

## Table 4: attenuation on foam floors, Case 3 subject

{_markdown(t4, t4_cols)}
![attenuation](attenuation.png)

hipjax vs the paper: max |difference| {s['table4_max_abs_vs_paper_pct']:.1f} percentage
points. Readings tried to explain the gap (RMS difference to the paper's four numbers):

{_markdown(variants, list(variants.columns), fmt="{:.3g}")}
Closest: scheme {best.scheme}, dt {best.dt_s:g} s, floor mass x{best.floor_mass_factor:g}
(RMS {best.rms_vs_paper_pct:.1f} points).

## Figure 3: Case 1 force-time curves

![figure 3](figure3.png)
"""


def _verdict(s):
    """Whether the Table 3 targets (max 5 %, median 1 %) are met, and by how much not."""
    parts = []
    for what, value, target in (("max", s["table3_max_abs_vs_paper_pct"], 5.0),
                                ("median", s["table3_median_abs_vs_paper_pct"], 1.0)):
        parts.append(f"{what} met" if value <= target else
                     f"{what} missed by {value - target:.2f} points")
    return ", ".join(parts)


def _alone(t3):
    """The cases whose damping class holds no other case: the recovered
    damping was fitted to them alone, so they match the paper by construction."""
    counts = t3.damping_class.value_counts()
    alone = [f"{c} ({k})" for c, k in zip(t3.case, t3.damping_class) if counts[k] == 1]
    if not alone:
        return ""
    return (f"Cases alone in their damping class, {', '.join(alone)}, match the paper by "
            "construction (the recovered damping of that class was fitted to them alone): "
            f"{len(t3) - len(alone)} rows test the {counts.size - len(alone)} other classes' "
            "dampings.\n")


def _flagged_rows(t3):
    """(case, warnings) of the Table 3 rows hipjax predict flags."""
    return [(c, w) for c, w in zip(t3.case, t3.warnings) if w]


def _flagged(t3):
    """The Table 3 rows hipjax predict flags, with its warnings (docs/limits.md)."""
    rows = _flagged_rows(t3)
    if not rows:
        return ""
    lines = "".join(f"- case {c}: {w}\n" for c, w in rows)
    return (f"\n{len(rows)} of the {len(t3)} rows are ones `hipjax predict` flags (the "
            "paper's inputs take these subjects past what the model vouches for; the "
            "numbers are the model's, as the paper's are; docs/limits.md):\n\n" + lines)


def _provenance():
    """Which code and settings made this report."""
    import platform
    import subprocess

    import jax

    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                                text=True, timeout=10, cwd=Path(__file__).parent).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        commit = ""
    return (f"Made by hipjax {hipjax.__version__} (commit {commit or 'unknown'}), JAX "
            f"{jax.__version__}, Python {platform.python_version()}, on "
            f"{time.strftime('%Y-%m-%d %H:%M %Z')}; parameter set `lau2022`, time step "
            f"{runner.DEFAULT_DT_S:g} s (finer where a floor needs it), exact piecewise spring.")


def main(out_dir="reproduce_out", as_json=False, parameter_set=None):
    t0 = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    _say("[1/4] Table 3 (15 rows, rigid floor) ...")
    t3 = table3(parameter_set)
    _say(f"      done in {time.perf_counter() - t0:.1f} s")
    _say("[2/4] Table 4 (Case 3 on four foam floors) and the readings behind its gap ...")
    t4 = table4(parameter_set)
    variants = table4_variants(parameter_set)
    _say(f"      done in {time.perf_counter() - t0:.1f} s")
    _say("[3/4] Figure 3, parity plot, attenuation bars ...")
    plots.save(plots.force_time(figure3_curves(parameter_set),
                                title="Case 1, jack-knife fall on a rigid floor"),
               out / "figure3.png")
    measured = np.where(t3.experiment_peak_N.notna().to_numpy()[:, None],
                        t3.experiment_peak_N.to_numpy()[:, None].repeat(2, 1),
                        t3[["experiment_low_N", "experiment_high_N"]].to_numpy())
    plots.save(plots.parity(measured, {"paper model": t3.paper_model_peak_N.to_numpy(),
                                       "hipjax": t3.hipjax_peak_N.to_numpy()},
                            labels=t3.case.tolist(), title="Table 3: predicted vs measured"),
               out / "parity.png")
    plots.save(plots.attenuation_bars(
        list(t4.floor), {"paper": t4.paper_attenuation_pct.to_numpy(),
                         "hipjax": t4.hipjax_attenuation_pct.to_numpy()},
        t4[["experiment_attenuation_low_pct", "experiment_attenuation_high_pct"]].to_numpy(),
        title="Table 4: attenuation of the Case 3 subject's peak against the rigid floor"),
        out / "attenuation.png")
    _say("[4/4] tables and report ...")
    s = summary(t3, t4)
    io.write_csv(t3, out / "table3.csv")
    io.write_csv(t4, out / "table4.csv")
    io.write_csv(variants, out / "table4_variants.csv")
    io.write_text(report(t3, t4, variants, s, out), out / "report.md")
    _say(f"wrote {out}/report.md, table3.csv, table4.csv, figure3.png, parity.png, "
         f"attenuation.png in {time.perf_counter() - t0:.1f} s")
    for case, text in _flagged_rows(t3):
        _say(f"warning: Table 3 case {case}: {text}")
    if as_json:
        def records(frame):
            return io.records(frame)
        print(json.dumps({"table3": records(t3), "table4": records(t4), "summary": s},
                         indent=1))
    else:
        # A measured range (case 1M: 4050-6420 N) is shown as the range, not as NaN.
        measured = [f"{p:g}" if pd.notna(p) else f"{lo:g}-{hi:g}" for p, lo, hi in
                    zip(t3.experiment_peak_N, t3.experiment_low_N, t3.experiment_high_N)]
        show = t3[["case", "sex", "paper_model_peak_N", "hipjax_peak_N", "hipjax_vs_paper_pct"]
                  ].assign(experiment_N=measured, hipjax_vs_experiment_pct=t3.
                           hipjax_vs_experiment_pct, paper_vs_experiment_pct=t3.
                           paper_vs_experiment_pct)
        print("Table 3 (rigid floor; errors in %)")
        print(show.to_string(index=False, float_format=lambda v: f"{v:.1f}"))
        print("\nTable 4 (attenuation vs rigid, %, Case 3 subject)")
        print(t4[["floor", "paper_attenuation_pct", "experiment_attenuation_low_pct",
                  "experiment_attenuation_high_pct", "hipjax_attenuation_pct"]]
              .to_string(index=False, float_format=lambda v: f"{v:.1f}"))
        print("\n" + "\n".join(f"{k}: {v:.2f}" for k, v in s.items()))
    return 0
