"""One experiment format for every fit method (`hipjax fit --input FILE` with
--method lsq, map or nuts): predict's input columns plus the measured value,
one row per measurement. The columns, their units and defaults are COLUMNS
(docs/experiments.md is written from it: `python -m fitting.jobs columns --docs`);
`hipjax fit --template FILE` writes a template.

read() returns the file in the calibration-targets schema (fitting.observe
and fitting.bayes read it; the least-squares Problem reads its peak forces).
data/calibration_targets.csv is a file of this format with every column filled.
"""

import argparse
import warnings

import numpy as np
import pandas as pd

from hipjax import io
from hipjax.errors import InputError

# (column, unit, required, default, meaning)
COLUMNS = (
    ("sex", "", "yes", "", "F or M (or give male_fraction for a mixed group)"),
    ("height_m", "m", "yes", "", "body height"),
    ("mass_kg", "kg", "yes", "", "body mass"),
    ("value", "as quantity", "yes*", "",
     "the measured value; *or target_peak_N, or target_low_N and target_high_N for a range"),
    ("target_peak_N", "N", "", "",
     "a measured peak force (the least-squares files' name for value)"),
    ("target_low_N", "N", "", "", "lower end of a measured range (with target_high_N)"),
    ("target_high_N", "N", "", "", "upper end of a measured range"),
    ("quantity", "", "", "peak_force",
     "peak_force (N), secant_stiffness (N/m), energy_stiffness (N/m), attenuation (%), "
     "time_to_peak (s), soft_tissue_thickness (m), impact_velocity (m/s), effective_mass (kg)"),
    ("sd", "as quantity", "", "", "the measurement's spread (empty: none reported)"),
    ("protocol", "", "", "from fall",
     "pelvis_release, standing_fall, cadaver_rig, drop_tower, video_fall, other "
     "(default: pelvis_release for a pointmass fall, standing_fall for jackknife, "
     "cadaver_rig for given, video_fall for video)"),
    ("fall", "", "", "from protocol", "jackknife, pointmass, given or video (as predict)"),
    ("drop_height_m", "m", "", "", "drop height of a pointmass fall"),
    ("velocity_m_s", "m/s", "", "", "measured impact velocity (overrides the fall model)"),
    ("effective_mass_kg", "kg", "", "", "measured effective mass (overrides the fall model)"),
    ("tissue_stiffness_factor", "", "", "1", "tissue stiffness factor (gelatine: 2)"),
    ("floor", "", "", "rigid", "a floor of data/floors.csv"),
    ("reference_floor", "", "", "", "an attenuation's reference floor (needed for attenuation)"),
    ("male_fraction", "", "", "from sex", "share of men in the group (0-1)"),
    ("study", "", "", "own data", "the study (its set-up effect is shared by its rows)"),
    ("weight", "", "", "1", "least squares only: the row's weight (>= 0)"),
    ("target_id", "", "", "row<N>", "an identifier of the row"),
    ("source", "", "", "", "provenance: the paper or lab notebook (warned if missing)"),
    ("location", "", "", "", "provenance: table, figure or page"),
    ("doi", "", "", "", "provenance: DOI or URL"),
    ("obtained", "", "", "reported", "provenance: reported, digitised, derived, assumed"),
)
PROVENANCE = ("source", "location", "doi", "obtained")
MAX_PEAK_N = 1e5  # a measured peak force above this is refused (units)
# Per quantity, the values a measurement in the file's units can take; one
# outside is in other units (a force in kN, a stiffness in kN/m, a time in
# ms, a thickness in mm), and is refused with the unit it should be in. The
# limits are hipjax's, wide of any measurement in data/experiments.csv: a
# hip's peak is hundreds of N to about 10 kN (cadaver rigs), an effective
# stiffness 10-500 kN/m (the floor, 1 kN/m, is ten times below the softest
# measured, so that a stiffness typed in kN/m is caught), a
# time to peak 5-100 ms, a trochanteric soft tissue 5-150 mm, a fall 1-6 m/s,
# an effective mass 5-100 kg.
# (low, high, unit, the unit a value below low is likely in, the one above
# high is; None: no such slip, the value itself is to be checked)
PLAUSIBLE = {"peak_force": (50.0, MAX_PEAK_N, "N", "kN", None),
             "secant_stiffness": (1e3, 1e8, "N/m", "kN/m", None),
             "energy_stiffness": (1e3, 1e8, "N/m", "kN/m", None),
             "time_to_peak": (1e-4, 1.0, "s", None, "ms"),
             "soft_tissue_thickness": (1e-4, 0.5, "m", None, "mm"),
             "impact_velocity": (0.01, 20.0, "m/s", None, "cm/s or km/h"),
             "effective_mass": (0.1, 500.0, "kg", None, "g")}
FALL_PROTOCOL = {"pointmass": "pelvis_release", "jackknife": "standing_fall",
                 "given": "cadaver_rig", "video": "video_fall"}
PROTOCOL_FALL = {"pelvis_release": "pointmass", "standing_fall": "jackknife",
                 "cadaver_rig": "given", "drop_tower": "given", "video_fall": "video",
                 "other": "jackknife"}
# The falls that simulate each protocol (a given fall: its measured velocity
# and mass, for any); a row whose fall is none of them is warned of. 'other'
# takes any fall.
PROTOCOL_FALLS_ALLOWED = {"pelvis_release": ("pointmass", "given"),
                          "standing_fall": ("jackknife", "video", "given"),
                          "video_fall": ("video", "given"),
                          # Lau et al.'s Table 3 runs Fleps et al.'s rig as a
                          # jack-knife fall of the specimen's body
                          "cadaver_rig": ("given", "pointmass", "jackknife"),
                          "drop_tower": ("given", "pointmass")}
# Columns a row may carry beside these: predict's inputs (they pass to the
# simulation) and labels.
KNOWN = {c[0] for c in COLUMNS} | {"case_id", "n", "low", "high", "unit", "assumption",
                                    "note", "source_table", "source_row", "label", "id"}


def read(path_or_frame, *, source=None):
    """The experiments of a file (or frame) in the calibration-targets
    schema, checked: every missing required column named at once, numbers
    finite and in range, provenance optional (warned)."""
    if isinstance(path_or_frame, pd.DataFrame):
        frame, source = path_or_frame.copy(), source or "experiments"
    else:
        frame, source = io.read_table(path_or_frame), source or path_or_frame
    frame.columns = [str(c).strip() for c in frame.columns]
    if len(frame) == 0:
        raise InputError("no rows", source=source)
    from hipjax import frame as _frame

    known = KNOWN | set(_frame.INPUT_COLUMNS) | set(_frame.PASSTHROUGH)
    extra = [c for c in frame.columns if c not in known]
    for column in extra:
        close = _frame.misspelt(column, sorted(known))
        if close:
            raise InputError(f"unknown column '{column}': did you mean '{close}'? The columns "
                             "are in docs/experiments.md (names are matched exactly; rename a "
                             "label of your own that looks like one)", source=source)
    has_value = "value" in frame or "target_peak_N" in frame or \
        {"target_low_N", "target_high_N"} <= set(frame.columns)
    missing = [c for c in ("height_m", "mass_kg") if c not in frame]
    if "sex" not in frame and "male_fraction" not in frame:
        missing.insert(0, "sex")
    if not has_value:
        missing.append("value (or target_peak_N)")
    if missing:
        raise InputError(f"missing column(s) {missing}; the format is in docs/experiments.md "
                         "(`hipjax fit --template FILE` writes one)", source=source)
    out = pd.DataFrame(index=frame.index)
    n = len(frame)

    def text(column, default):
        if column not in frame:
            return pd.Series([default] * n, index=frame.index)
        return frame[column].astype(object).where(frame[column].notna(), default).astype(str) \
            .str.strip().replace("", default)

    def number(column):
        if column not in frame:
            return np.full(n, np.nan)
        values = pd.to_numeric(frame[column], errors="coerce").to_numpy(float)
        bad = frame[column].notna().to_numpy() & ~np.isfinite(values)
        if bad.any():
            i = int(np.argmax(bad))
            raise InputError(f"'{frame[column].iloc[i]}' is not a finite number",
                             source=source, row=i + 1, column=column)
        return values

    # No fit simulates a protector (a pad's own fit: python -m fitting.jobs
    # protectors), so a padded measurement is refused, not run bare.
    pad = text("protector", "none").str.lower().isin(["none"]).to_numpy()
    for column in ("protector",) + _frame.PAD_COLUMNS:
        if column not in frame:
            continue
        worn = ~pad if column == "protector" else frame[column].notna().to_numpy()
        if worn.any():
            raise InputError("hipjax fit simulates hips without a protector; this row has "
                             f"one ({column} '{frame[column].iloc[int(np.argmax(worn))]}'): "
                             "drop the row, or the column", source=source,
                             row=int(np.argmax(worn)) + 1, column=column)
    quantity = text("quantity", "peak_force").str.lower()
    from fitting import observe

    for i, q in enumerate(quantity):
        if q not in observe.QUANTITIES:
            raise InputError(f"quantity '{q}' must be one of {list(observe.QUANTITIES)}",
                             source=source, row=i + 1, column="quantity")
    value = number("value")
    peak, low, high = number("target_peak_N"), number("target_low_N"), number("target_high_N")
    both = np.isfinite(np.where(np.isnan(value), peak, value)) & (np.isfinite(low)
                                                                 | np.isfinite(high))
    for i in np.flatnonzero(both):
        raise InputError("a measured value and a range (target_low_N, target_high_N) in one "
                         "row: give one (a range alone is fitted as 'anywhere inside')",
                         source=source, row=int(i) + 1, column="target_low_N")
    value = np.where(np.isnan(value), peak, value)
    ranged = np.isnan(value) & np.isfinite(low) & np.isfinite(high)
    value = np.where(ranged, np.sqrt(np.abs(low * high)), value)
    for i in np.flatnonzero(np.isnan(value)):
        raise InputError("no measured value: give value (or target_peak_N, or target_low_N "
                         "and target_high_N)", source=source, row=int(i) + 1, column="value")
    positive = quantity != "attenuation"
    for i in np.flatnonzero(positive & ~(value > 0)):
        raise InputError(f"{value[i]:g} must be > 0 for a {quantity.iloc[i]}", source=source,
                         row=int(i) + 1, column="value")
    # A value far outside what its quantity can measure is in other units
    # (PLAUSIBLE), not a measurement to fit.
    for name, (lo, hi, unit, below, above) in PLAUSIBLE.items():
        rows = (quantity == name).to_numpy()
        ends = ([("target_low_N", low), ("target_high_N", high)]
                if name == "peak_force" else []) + [("value", value)]
        for column, v in ends:
            for i in np.flatnonzero(rows & np.isfinite(v) & ((v < lo) | (v > hi))):
                where, other = ("below", below) if v[i] < lo else ("above", above)
                hint = (f"is it in {unit} (not {other})?" if other else
                        f"is it in {unit}, and is the number right?")
                raise InputError(
                    f"a {name} of {v[i]:g} {unit} is {where} the {lo:g}-{hi:g} {unit} a "
                    f"measurement of it can take: {hint}",
                    source=source, row=int(i) + 1, column=column)
    att = (quantity == "attenuation").to_numpy()
    if att.sum() >= 1 and np.all(np.abs(value[att]) < 1) and np.any(value[att] != 0):
        warnings.warn(f"{source}: every attenuation is below 1 %: attenuations are in percent "
                      "(14 for 14 %), so a fraction (0.14) reads as 0.14 %", stacklevel=2)
    for i in np.flatnonzero(ranged & ~(low <= high)):
        raise InputError("target_low_N must not exceed target_high_N", source=source,
                         row=int(i) + 1, column="target_low_N")
    sd = number("sd")
    sd_given = bool(np.isfinite(sd).any())  # (not those derived from a range, below)
    # A printed range read as mean +- 2 SD on a log scale (as fitting.targets).
    sd = np.where(ranged & np.isnan(sd), value * np.log(np.abs(high / low)) / 4.0, sd)
    for i in np.flatnonzero(np.isfinite(sd) & (sd < 0)):
        raise InputError("sd must be >= 0", source=source, row=int(i) + 1, column="sd")
    # a spread in the value's own unit is a share of it (attenuations, in
    # points, can be near 0): far below 0.1 % or above twice it, in another unit?
    share = np.abs(sd) / np.where(np.abs(value) > 0, np.abs(value), np.nan)
    odd = np.isfinite(share) & ~att & ((share < 1e-3) | (share > 2.0)) & ~ranged
    if odd.any():
        rows = (np.flatnonzero(odd) + 1).tolist()
        warnings.warn(f"{source}: row(s) {rows[:10]}: sd is {share[odd][0]:.2g} times the value "
                      "(a measured spread is mostly 1-50 % of it): is it in the value's unit "
                      "(N for forces, N/m for stiffnesses)?", stacklevel=2)
    weight = number("weight")
    for i in np.flatnonzero(np.isfinite(weight) & (weight < 0)):
        raise InputError("weight must be >= 0", source=source, row=int(i) + 1, column="weight")
    fall = text("fall", "").str.lower()
    protocol = text("protocol", "").str.lower()
    protocol = protocol.where(protocol != "", fall.map(FALL_PROTOCOL).fillna("pelvis_release"))
    for i, p in enumerate(protocol):
        if p not in PROTOCOL_FALL:
            raise InputError(f"protocol '{p}' must be one of {list(PROTOCOL_FALL)}",
                             source=source, row=i + 1, column="protocol")
    both = (fall != "") & (text("protocol", "") != "")
    clash = [i for i, (f, p) in enumerate(zip(fall, protocol))
             if both.iloc[i] and f not in PROTOCOL_FALLS_ALLOWED.get(p, (f,))]
    if clash:
        i = clash[0]
        warnings.warn(f"{source}: row(s) {[j + 1 for j in clash][:10]}: protocol "
                      f"'{protocol.iloc[i]}' with fall '{fall.iloc[i]}': the fall is what is "
                      f"simulated (a {protocol.iloc[i]} is usually "
                      f"{' or '.join(PROTOCOL_FALLS_ALLOWED[protocol.iloc[i]])}); is one of "
                      "them wrong?", stacklevel=2)
    fall = fall.where(fall != "", protocol.map(PROTOCOL_FALL))
    male = number("male_fraction")
    if "sex" in frame:
        # as predict reads it (F, M, female, male, in any case); a group of
        # both gives male_fraction instead
        sex = text("sex", "").str.lower().map(_frame.SEXES).fillna("")
        bad = ~sex.isin(["F", "M"]) & np.isnan(male)
        if bad.any():
            i = int(np.argmax(bad.to_numpy()))
            raise InputError(f"sex '{frame['sex'].iloc[i]}' must be F or M (female or male; "
                             "for a group of both, give male_fraction)", source=source,
                             row=i + 1, column="sex")
        single = sex.isin(["F", "M"]).to_numpy()
        clash = single & np.isfinite(male) & (male != (sex == "M").to_numpy(float))
        for i in np.flatnonzero(clash):
            raise InputError(f"sex {sex.iloc[i]} but male_fraction {male[i]:g}: give one "
                             f"(male_fraction 1 for a man, 0 for a woman, between for a group; "
                             "sex then empty or mixed)", source=source, row=int(i) + 1,
                             column="male_fraction")
        male = np.where(np.isnan(male), (sex == "M").to_numpy(float), male)
    for i in np.flatnonzero(~((male >= 0) & (male <= 1))):
        raise InputError(f"male_fraction {male[i]:g} must be in [0, 1]", source=source,
                         row=int(i) + 1, column="male_fraction")
    for column in ("height_m", "mass_kg"):
        v = number(column)
        for i in np.flatnonzero(~(v > 0)):
            raise InputError(f"{column} must be a number > 0", source=source, row=int(i) + 1,
                             column=column)
        out[column] = v
    attenuation = (quantity == "attenuation").to_numpy()
    ref = text("reference_floor", "")
    for i in np.flatnonzero(attenuation & (ref == "").to_numpy()):
        raise InputError("an attenuation needs its reference_floor", source=source,
                         row=int(i) + 1, column="reference_floor")
    if extra:
        warnings.warn(f"{source}: column(s) {extra} are not columns of the measurements "
                      "format (docs/experiments.md); they are ignored", stacklevel=2)
    absent = [c for c in PROVENANCE if c not in frame]
    if absent:
        warnings.warn(f"{source}: no provenance columns {absent}: fine for your own data, but "
                      "a published number should say where it was read", stacklevel=2)
    ids = text("target_id", "")
    if "case_id" in frame:
        ids = ids.where(ids != "", text("case_id", ""))
    ids = ids.where(ids != "", pd.Series([f"row{i + 1}" for i in range(n)], index=frame.index))
    if ids.duplicated().any():
        i = int(np.argmax(ids.duplicated().to_numpy()))
        raise InputError(f"target_id '{ids.iloc[i]}' appears twice", source=source,
                         row=i + 1, column="target_id")
    out = out.assign(
        target_id=ids.to_numpy(), study=text("study", "own data").to_numpy(),
        quantity=quantity.to_numpy(), protocol=protocol.to_numpy(), fall=fall.to_numpy(),
        male_fraction=male, drop_height_m=number("drop_height_m"),
        velocity_m_s=number("velocity_m_s"), effective_mass_kg=number("effective_mass_kg"),
        tissue_stiffness_factor=np.nan_to_num(number("tissue_stiffness_factor"), nan=1.0),
        floor=text("floor", "rigid").str.lower().to_numpy(),
        reference_floor=ref.str.lower().to_numpy(), value=value, sd=sd,
        low=np.where(ranged, low, number("low")), high=np.where(ranged, high, number("high")),
        weight=np.nan_to_num(weight, nan=1.0),
        source=text("source", "").to_numpy(), location=text("location", "").to_numpy(),
        doi=text("doi", "").to_numpy(), obtained=text("obtained", "reported").to_numpy())
    # predict's other input columns (tissue overrides, custom floors) pass
    # through to the simulation; a method that cannot use one refuses it.
    for column in _frame.INPUT_COLUMNS:
        if column in frame and column not in out and column != "sex":
            out[column] = frame[column].to_numpy()
    out = out.reset_index(drop=True)
    # whether the file gave measurement spreads
    out.attrs["sd_given"] = sd_given
    # its rows are the file's, in order: errors found later name the file
    out.attrs["source"] = str(source)
    return out


def as_cases(experiments):
    """The least-squares cases of experiments (fitting.Problem's input):
    predict's columns per sex, target_peak_N or the range, weight. Least
    squares fits peak forces of single subjects: other rows (attenuations,
    stiffnesses, mixed groups) are left out with a warning naming them, and
    a file with none is refused."""
    left_out = []
    for name, bad, why in (
            ("quantity", (experiments["quantity"] != "peak_force").to_numpy(),
             "not peak forces"),
            ("male_fraction", (~experiments["male_fraction"].isin([0.0, 1.0])).to_numpy(),
             "mixed groups (male_fraction between 0 and 1)")):
        rows = [i + 1 for i in np.flatnonzero(bad) if i + 1 not in
                {r for _, rs in left_out for r in rs}]
        if rows:
            left_out.append((f"row{'s' if len(rows) > 1 else ''} "
                             f"{', '.join(map(str, rows))} ({why})", rows))
    keep = np.ones(len(experiments), bool)
    for _, rows in left_out:
        keep[np.asarray(rows) - 1] = False
    if left_out:
        what = "; ".join(text for text, _ in left_out)
        if not keep.any():
            raise InputError(f"--method lsq fits peak forces of single subjects, and no row "
                             f"is one ({what}): use --method map or nuts",
                             column="quantity")
        warnings.warn(f"--method lsq fits peak forces of single subjects; left out {what} "
                      "(--method map or nuts fits them)", stacklevel=2)
        experiments = experiments[keep].reset_index(drop=True)
    cases = pd.DataFrame({
        "case_id": experiments["target_id"], "study": experiments["study"],
        "sex": np.where(experiments["male_fraction"] == 1.0, "M", "F"),
        "height_m": experiments["height_m"], "mass_kg": experiments["mass_kg"],
        "fall": experiments["fall"], "drop_height_m": experiments["drop_height_m"],
        "velocity_m_s": experiments["velocity_m_s"],
        "effective_mass_kg": experiments["effective_mass_kg"],
        "tissue_stiffness_factor": experiments["tissue_stiffness_factor"],
        "floor": experiments["floor"], "weight": experiments["weight"]})
    from hipjax import frame as _frame

    for column in _frame.INPUT_COLUMNS:
        if column in experiments and column not in cases and column != "sex":
            cases[column] = experiments[column].to_numpy()
    ranged = (np.isfinite(experiments["low"]) & np.isfinite(experiments["high"])).to_numpy()
    cases["target_peak_N"] = np.where(ranged, np.nan, experiments["value"])
    cases["target_low_N"] = np.where(ranged, experiments["low"], np.nan)
    cases["target_high_N"] = np.where(ranged, experiments["high"], np.nan)
    # each case's row in the file (errors name it)
    cases.attrs["file_rows"] = [int(i) + 1 for i in np.flatnonzero(keep)]
    return cases


TEMPLATE = pd.DataFrame([
    {"target_id": "drop1", "study": "my lab 2026", "sex": "F", "height_m": 1.65,
     "mass_kg": 62.0, "fall": "pointmass", "drop_height_m": 0.05, "floor": "rigid",
     "quantity": "peak_force", "value": 1010.0, "sd": 60.0,
     "source": "lab notebook 3, p. 12", "obtained": "reported"},
    {"target_id": "drop2", "study": "my lab 2026", "sex": "M", "height_m": 1.80,
     "mass_kg": 80.0, "fall": "pointmass", "drop_height_m": 0.05, "floor": "rigid",
     "quantity": "peak_force", "value": 1240.0, "sd": 75.0,
     "source": "lab notebook 3, p. 13", "obtained": "reported"},
    {"target_id": "drop3", "study": "my lab 2026", "sex": "F", "height_m": 1.65,
     "mass_kg": 62.0, "fall": "pointmass", "drop_height_m": 0.05, "floor": "soft",
     "quantity": "attenuation", "value": 14.0, "sd": 2.0, "reference_floor": "rigid",
     "source": "lab notebook 3, p. 14", "obtained": "derived"},
])


def write_template(path):
    """A template experiments file (three rows: two drops, one attenuation)."""
    io.write_csv(TEMPLATE, path)


def docs_table():
    """COLUMNS as the Markdown table of docs/experiments.md."""
    lines = ["| column | unit | required | default | meaning |", "|---|---|---|---|---|"]
    for name, unit, required, default, meaning in COLUMNS:
        lines.append(f"| `{name}` | {unit} | {required} | {default} | {meaning} |")
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m fitting.jobs columns", description=__doc__)
    ap.add_argument("--docs", action="store_true",
                    help="print the columns table (what the job does with or without it)")
    ap.parse_args(argv)
    print(docs_table())
    return 0
