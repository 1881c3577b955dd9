"""DataFrame <-> arrays: the input columns, their validation, the output frame.

Validation happens here, on the host, before anything is compiled: a bad value
raises InputError naming the row (1-based, as in a spreadsheet below its
header), the column and the valid range.
"""

import numpy as np
import pandas as pd

from hipjax import data, fall, tissue
from hipjax.errors import InputError
from hipjax.subjects import Subjects

# column -> (lowest, highest, lowest is exclusive)
RANGES = {
    "height_m": (0.5, 2.5, True),
    "mass_kg": (10.0, 300.0, True),
    "drop_height_m": (0.0, 2.0, True),
    "velocity_m_s": (0.0, 10.0, True),
    "effective_mass_kg": (0.0, 300.0, True),
    "floor_stiffness_N_per_m": (0.0, 1e9, True),
    "floor_thickness_m": (0.0, 1.0, True),
    "floor_damping_ratio": (0.0, 5.0, False),
    "floor_density_kg_per_m3": (0.0, 5000.0, True),
    "floor_contact_area_m2": (0.0, 1.0, True),
    "tissue_stiffness_N_per_m": (0.0, 1e7, True),
    "tissue_thickness_m": (0.0, 0.3, True),
    "tissue_damping_N_s_per_m": (0.0, 1e5, False),
    "tissue_stiffness_factor": (0.0, 10.0, True),
    "third_stage_factor": (1.0, 10.0, False),
}
TEXT_COLUMNS = ("sex", "fall", "floor")
INPUT_COLUMNS = TEXT_COLUMNS + tuple(RANGES)
REQUIRED = ("sex", "height_m", "mass_kg")
# Columns carried through untouched (labels for the user's own bookkeeping).
PASSTHROUGH = ("id", "subject_id", "case_id", "case", "study", "label", "name", "note")
# BMI range over which hipjax treats the Table 1 regressions as validated: the
# range of the accuracy study. Lau et al. do not print Nasiri & Luo's.
BMI_RANGE = (17.0, 38.0)

_SEX = {"f": "F", "female": "F", "m": "M", "male": "M"}


def _text(frame, column, default, row_offset=1):
    if column not in frame:
        return np.array([default] * len(frame), dtype=object)
    values = frame[column].astype(object).where(frame[column].notna(), "")
    return np.array([str(v).strip() or default for v in values], dtype=object)


def _numbers(frame, column, source):
    """(values with NaN where empty, mask of given) of a numeric column."""
    if column not in frame:
        return np.full(len(frame), np.nan), np.zeros(len(frame), bool)
    raw = frame[column]
    values = pd.to_numeric(raw, errors="coerce").to_numpy(dtype=float)
    given = raw.notna().to_numpy() & (raw.astype(str).str.strip() != "").to_numpy()
    bad = given & np.isnan(values)
    if bad.any():
        i = int(np.argmax(bad))
        raise InputError(f"'{raw.iloc[i]}' is not a number", source=source, row=i + 1,
                         column=column)
    low, high, open_low = RANGES[column]
    ok = np.where(given, (values > low if open_low else values >= low) & (values <= high), True)
    if not ok.all():
        i = int(np.argmax(~ok))
        bracket = "(" if open_low else "["
        raise InputError(f"{values[i]:g} is outside the valid range {bracket}{low:g}, {high:g}]",
                         source=source, row=i + 1, column=column)
    return values, given


def check_columns(frame, source, allowed=()):
    unknown = [c for c in frame.columns
               if c not in INPUT_COLUMNS and c not in PASSTHROUGH and c not in allowed]
    if unknown:
        raise InputError(f"unknown column(s) {unknown}; input columns are "
                         f"{list(INPUT_COLUMNS)} (and labels {list(PASSTHROUGH)})",
                         source=source)
    missing = [c for c in REQUIRED if c not in frame.columns]
    if missing:
        raise InputError(f"missing required column(s) {missing}", source=source)
    if len(frame) == 0:
        raise InputError("no rows", source=source)


def to_subjects(frame, params, *, source="input", allowed=()):
    """Validate a frame of subjects; returns (Subjects of numpy arrays, flags).

    flags is a list (one per row) of warnings, e.g. a BMI outside the range
    over which the regressions are trusted.
    """
    check_columns(frame, source, allowed)
    n = len(frame)
    num = {c: _numbers(frame, c, source) for c in RANGES}
    for column in REQUIRED[1:]:
        values, given = num[column]
        if not given.all():
            i = int(np.argmax(~given))
            raise InputError("missing value (required)", source=source, row=i + 1,
                             column=column)

    sex_text = _text(frame, "sex", "")
    sex = np.empty(n, int)
    for i, s in enumerate(sex_text):
        if s.lower() not in _SEX:
            raise InputError(f"sex '{s}' must be M or F", source=source, row=i + 1,
                             column="sex")
        sex[i] = tissue.SEXES[_SEX[s.lower()]]

    fall_text = _text(frame, "fall", "jackknife")
    fall_code = np.empty(n, int)
    for i, f in enumerate(fall_text):
        if f.lower() not in fall.FALLS:
            raise InputError(f"fall '{f}' must be one of {list(fall.FALLS)}", source=source,
                             row=i + 1, column="fall")
        fall_code[i] = fall.FALLS.index(f.lower())
    need = {fall.POINTMASS: ("drop_height_m",),
            fall.GIVEN: ("velocity_m_s", "effective_mass_kg")}
    for i, code in enumerate(fall_code):
        for column in need.get(code, ()):
            # A point-mass fall with a given velocity needs no drop height.
            if column == "drop_height_m" and num["velocity_m_s"][1][i]:
                continue
            if not num[column][1][i]:
                raise InputError(f"a '{fall.FALLS[code]}' fall needs {column}", source=source,
                                 row=i + 1, column=column)

    floors = data.load_floors()
    catalogue = {r.floor: r for r in floors.itertuples()}
    floor_text = _text(frame, "floor", "rigid")
    rigid = np.zeros(n, bool)
    k_f, t_f = num["floor_stiffness_N_per_m"][0].copy(), num["floor_thickness_m"][0].copy()
    for i, name in enumerate(floor_text):
        name = name.lower()
        floor_text[i] = name
        own_k, own_t = num["floor_stiffness_N_per_m"][1][i], num["floor_thickness_m"][1][i]
        if name == "custom":
            for column, given in (("floor_stiffness_N_per_m", own_k),
                                  ("floor_thickness_m", own_t)):
                if not given:
                    raise InputError(f"a custom floor needs {column}", source=source,
                                     row=i + 1, column=column)
            continue
        if name not in catalogue:
            raise InputError(f"unknown floor '{name}'; floors are {list(catalogue)} or "
                             "'custom' with floor_stiffness_N_per_m and floor_thickness_m",
                             source=source, row=i + 1, column="floor")
        if own_k or own_t:
            raise InputError(f"floor '{name}' is a catalogue floor: give floor=custom to set "
                             "its stiffness or thickness", source=source, row=i + 1,
                             column="floor_stiffness_N_per_m" if own_k else "floor_thickness_m")
        rigid[i] = name == "rigid"
        k_f[i] = 0.0 if rigid[i] else catalogue[name].stiffness_N_per_m
        t_f[i] = 0.0 if rigid[i] else catalogue[name].thickness_m

    def value_or(column, default):
        values, given = num[column]
        return np.where(given, values, default)

    def masked(column):
        values, given = num[column]
        return np.where(given, values, 0.0), given

    bmi = num["mass_kg"][0] / num["height_m"][0] ** 2
    damping_given = num["tissue_damping_N_s_per_m"][1]
    if not params.has_damping and not damping_given.all():
        i = int(np.argmax(~damping_given))
        raise InputError(
            f"parameter set '{params.name}' has no tissue damping table: give "
            "tissue_damping_N_s_per_m (N s/m) for every subject, e.g. 700",
            source=source, row=i + 1, column="tissue_damping_N_s_per_m")

    subjects = Subjects(
        sex=sex, height_m=num["height_m"][0], mass_kg=num["mass_kg"][0], fall=fall_code,
        drop_height_m=value_or("drop_height_m", 0.0),
        velocity_m_s=masked("velocity_m_s")[0], has_velocity=masked("velocity_m_s")[1],
        effective_mass_kg=masked("effective_mass_kg")[0],
        has_effective_mass=masked("effective_mass_kg")[1],
        tissue_stiffness_N_per_m=masked("tissue_stiffness_N_per_m")[0],
        has_tissue_stiffness=masked("tissue_stiffness_N_per_m")[1],
        tissue_thickness_m=masked("tissue_thickness_m")[0],
        has_tissue_thickness=masked("tissue_thickness_m")[1],
        tissue_damping_N_s_per_m=masked("tissue_damping_N_s_per_m")[0],
        has_tissue_damping=damping_given,
        tissue_stiffness_factor=value_or("tissue_stiffness_factor", 1.0),
        third_stage_factor=masked("third_stage_factor")[0],
        has_third_stage_factor=masked("third_stage_factor")[1],
        floor_rigid=rigid, floor_stiffness_N_per_m=k_f, floor_thickness_m=t_f,
        floor_density_kg_per_m3=value_or("floor_density_kg_per_m3",
                                         float(params.floor_density_kg_per_m3)),
        floor_contact_area_m2=value_or("floor_contact_area_m2",
                                       float(params.floor_contact_area_m2)),
        floor_damping_ratio=value_or("floor_damping_ratio", float(params.floor_damping_ratio)),
    )

    stt = np.asarray(tissue.thickness_m(sex, bmi, params))
    no_tissue = (stt <= 0) & ~subjects.has_tissue_thickness
    if no_tissue.any():
        i = int(np.argmax(no_tissue))
        s = "FM"[sex[i]]
        slope = float(params.thickness_slope_mm[sex[i]])
        low = -float(params.thickness_intercept_mm[sex[i]]) / slope
        raise InputError(
            f"BMI {bmi[i]:.2f} gives soft tissue thickness {1e3 * stt[i]:.1f} mm <= 0 for sex "
            f"{s} (the Table 1 line needs BMI > {low:.2f}); give tissue_thickness_m to override",
            source=source, row=i + 1, column="mass_kg")
    flags = [[] for _ in range(n)]
    for i, b in enumerate(bmi):
        if not BMI_RANGE[0] <= b <= BMI_RANGE[1]:
            flags[i].append(f"bmi {b:.1f} outside {BMI_RANGE[0]:g}-{BMI_RANGE[1]:g}")
    return subjects, floor_text, flags
