"""DataFrame <-> arrays: the input columns, their validation, the output frame.

Validation happens here, on the host, before anything is compiled: a bad value
raises InputError naming the row (1-based, as in a spreadsheet below its
header), the column and the valid range.
"""

import difflib
import os
from collections.abc import Mapping
import types
import warnings

import numpy as np
import pandas as pd

from hipjax import data, fall, protector, tissue
from hipjax import params as _params
from hipjax.errors import InputError
from hipjax.io import OTHER_SEPARATORS
from hipjax.subjects import Subjects

# column -> (lowest, highest, lowest is exclusive)
RANGES = {
    "height_m": (0.5, 2.5, True),
    "mass_kg": (10.0, 300.0, True),
    "drop_height_m": (0.0, 2.0, True),
    "velocity_m_s": (0.0, 10.0, True),
    "effective_mass_kg": (0.0, 300.0, True),
    # Springs below 100 N/m make an impact last minutes: beyond the run budget
    # (runner.MAX_STEPS_PER_SUBJECT) for any body; the budget check refuses
    # what these ranges still let through, naming the input.
    "floor_stiffness_N_per_m": (100.0, 1e9, False),
    "floor_thickness_m": (0.0, 1.0, True),
    "floor_damping_ratio": (0.0, 5.0, False),
    # 1 kg/m^3: lighter than air; no floor is lighter.
    "floor_density_kg_per_m3": (1.0, 5000.0, False),
    "floor_contact_area_m2": (0.0, 1.0, True),
    "tissue_stiffness_N_per_m": (100.0, 1e7, False),
    "tissue_thickness_m": (0.0, 0.3, True),
    "tissue_damping_N_s_per_m": (0.0, 1e5, False),
    "tissue_stiffness_factor": (0.0, 10.0, True),
    "third_stage_factor": (1.0, 10.0, False),
    # a custom protector (protector=custom), at the ranges of its law
    **{f"protector_{name}": bounds for name, bounds in protector.RANGES.items()},
}
PAD_COLUMNS = tuple(c for c in RANGES if c.startswith("protector_"))
TEXT_COLUMNS = ("sex", "fall", "floor", "protector")
INPUT_COLUMNS = TEXT_COLUMNS + tuple(RANGES)
REQUIRED = ("sex", "height_m", "mass_kg")
# Columns carried through untouched (labels for the user's own bookkeeping).
PASSTHROUGH = ("id", "subject_id", "case_id", "case", "study", "label", "name", "note")
# BMI range over which hipjax treats the Table 1 regressions as validated: the
# range of the accuracy study. Lau et al. do not print Nasiri & Luo's.
BMI_RANGE = (17.0, 38.0)
# BMI outside this range is refused: beyond what adult bodies reach (an
# assumption of hipjax; the Table 1 lines would give, e.g., 4.4 m of tissue at
# BMI 1150). Between it and BMI_RANGE a row is computed and flagged.
BMI_LIMITS = (10.0, 80.0)
# the inputs a BMI error names (either may be the wrong one)
BMI_COLUMNS = "height_m/mass_kg"

SEXES = {"f": "F", "female": "F", "m": "M", "male": "M"}


def as_frame(subjects):
    """The subjects as a DataFrame: a DataFrame as it is; one subject as a
    dict of scalars or a Series (one row); a dict of equal-length columns; a
    list of dicts (one row each). TypeError for anything else."""
    if isinstance(subjects, pd.DataFrame):
        return subjects
    if isinstance(subjects, pd.Series):
        # one row, under the Series' name where it has one (df.loc[9] -> index 9)
        row = subjects.to_frame().T
        return row if subjects.name is not None else row.reset_index(drop=True)
    if isinstance(subjects, Mapping):
        if all(np.ndim(v) == 0 for v in subjects.values()):
            return pd.DataFrame([dict(subjects)])
        lengths = {k: np.shape(v)[0] if np.ndim(v) == 1 else None
                   for k, v in subjects.items() if np.ndim(v) != 0}
        if any(n is None for n in lengths.values()) or len(set(lengths.values())) > 1:
            raise TypeError("a dict of subjects needs one scalar or one 1-D column of the "
                            f"same length per key; got lengths {lengths}")
        return pd.DataFrame(dict(subjects))
    if isinstance(subjects, (list, tuple)) and all(isinstance(x, Mapping) for x in subjects):
        return pd.DataFrame(list(subjects))
    if isinstance(subjects, (list, tuple)) and subjects and all(
            isinstance(x, pd.Series) for x in subjects):
        return pd.DataFrame(list(subjects))  # rows, under their names
    if isinstance(subjects, (str, os.PathLike)):
        raise TypeError(f"subjects is a path ({str(subjects)!r}); read the CSV first: "
                        "hipjax.io.read_table(path) or pandas.read_csv(path)")
    raise TypeError("subjects must be a pandas DataFrame (one row per subject), a dict "
                    "(one subject's values, or columns), a Series or a list of dicts, not "
                    f"{type(subjects).__name__}")


def _text(frame, column, default):
    """(distinct stripped values, code of each row): a text column by its
    distinct values, so that checking and mapping cost O(distinct), not O(rows).
    An empty or missing cell reads as `default`."""
    if column not in frame:
        return np.array([default], dtype=object), np.zeros(len(frame), int)
    codes, uniques = pd.factorize(frame[column], use_na_sentinel=True)
    values = [str(v).strip() or default for v in uniques] + [default]
    codes = np.where(codes < 0, len(values) - 1, codes)
    # Distinct raw values may strip to the same text: merge them, and keep
    # only the names some row has.
    names, inverse = np.unique(np.array(values, dtype=object), return_inverse=True)
    used, codes = np.unique(inverse[codes], return_inverse=True)
    return names[used], codes.reshape(-1)


def _first_row(codes, bad_code):
    return int(np.argmax(codes == bad_code)) + 1


def _numbers(frame, column, source):
    """(values with NaN where empty, mask of given) of a numeric column."""
    if column not in frame:
        return np.full(len(frame), np.nan), np.zeros(len(frame), bool)
    raw = frame[column]
    if raw.dtype == bool or pd.api.types.is_complex_dtype(raw.dtype):
        raise InputError(f"'{raw.iloc[0]}' is not a real number", source=source, row=1,
                         column=column)
    if raw.dtype == object:
        odd = raw.map(lambda x: isinstance(x, (bool, np.bool_, complex, np.complexfloating)))
        if odd.any():
            i = int(np.argmax(odd.to_numpy()))
            raise InputError(f"'{raw.iloc[i]}' is not a real number", source=source,
                             row=i + 1, column=column)
    values = pd.to_numeric(raw, errors="coerce").to_numpy(dtype=float)
    given = raw.notna().to_numpy()
    if not pd.api.types.is_numeric_dtype(raw.dtype):  # text cells: blank means empty
        given = given & (raw.astype(str).str.strip() != "").to_numpy()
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
        hint = unit_hint(column, values[i], high)
        raise InputError(f"{values[i]:.12g} is outside the valid range {bracket}{low:g}, "
                         f"{high:g}]{hint}", source=source, row=i + 1, column=column)
    return values, given


def unit_hint(column, value, high):
    """A hint where a value over its range looks like one in a smaller unit
    (a height in cm, a mass in grams): up to 1000 times the range's top."""
    if high < value <= 1000 * high:
        if column.endswith("_m"):
            return " (in cm or mm? give metres)"
        if column.endswith("_kg"):
            return " (in grams? give kilograms)"
    return ""


class ExtraColumnsWarning(UserWarning):
    """Columns that are not hipjax inputs (carried to predict's output
    unchanged, ignored by a summary), or predict's own outputs read back."""


# The columns predict adds to its input's (its output read back as input:
# they are replaced by the new run's, not carried).
OUTPUT_COLUMNS = ("bmi_kg_per_m2", "floor_mass_kg", "parameter_set", "damping_class",
                  "given_inputs",
                  "peak_force_N", "time_to_peak_s", "max_compression_m",
                  "max_tissue_compression_m", "peak_reached", "max_floor_deflection_m",
                  "time_step_s", "max_protector_compression_m", "factor_of_risk",
                  "fracture_probability", "spring_law", "contact", "scheme", "dtype",
                  "warnings")
OUTPUT_PREFIXES = ("d_peak_d_", "peak_force_q")
# The input columns predict's output fills with the values it used, given or
# derived (from the fall model and the parameter set's regressions). Its
# given_inputs column names, per row, those that were given; read back, the
# others are derived again (by this run's set), so that an output reruns as
# its input did: under another set, with --uncertainty, in a sensitivity.
DERIVED_COLUMNS = ("effective_mass_kg", "velocity_m_s", "tissue_stiffness_N_per_m",
                   "tissue_thickness_m", "tissue_damping_N_s_per_m", "third_stage_factor")
GIVEN = "given_inputs"


def output_columns(frame):
    """The columns of frame that are predict's own outputs."""
    return [c for c in frame.columns if c in OUTPUT_COLUMNS
            or str(c).startswith(OUTPUT_PREFIXES)]


def misspelt(column, names):
    """The name of `names` that `column` (not itself one of them) looks like
    a misspelling of, or None: the same name in another case or with spaces,
    a close spelling (difflib, 0.8, without regard to case), or a name of 7
    or more characters with a prefix (impact_velocity_m_s, body_mass_kg)."""
    text = str(column).strip().lower()
    lower = {n.lower(): n for n in names}
    if text in lower:
        return lower[text]
    close = difflib.get_close_matches(text, list(lower), n=1, cutoff=0.8)
    if close:
        return lower[close[0]]
    for name in sorted(lower, key=len, reverse=True):
        if len(name) >= 7 and text.endswith("_" + name):
            return lower[name]
    return None


def check_columns(frame, source, allowed=(), carried=True):
    """Refuse duplicated columns, missing required ones, an empty frame and a
    column that looks like a misspelt input; other extra columns (the user's
    own labels) pass through to the output unchanged (carried; else, for a
    summary, ignored), with a warning, and predict's own output columns are
    said to be replaced."""
    duplicated = sorted(set(frame.columns[frame.columns.duplicated()]))
    if duplicated:
        raise InputError(f"duplicated column(s) {duplicated}", source=source)
    outputs = output_columns(frame)
    extra = [c for c in frame.columns if c not in INPUT_COLUMNS and c not in PASSTHROUGH
             and c not in allowed and c not in outputs]
    for column in extra:
        close = misspelt(column, INPUT_COLUMNS)
        if close:
            raise InputError(f"unknown column '{column}': did you mean '{close}'? Input "
                             f"columns are {list(INPUT_COLUMNS)} (names are matched exactly; "
                             "rename a label of your own that looks like one)", source=source)
    missing = [c for c in REQUIRED if c not in frame.columns]
    if missing:
        hint = ""
        if len(frame.columns) == 1 and any(char in str(frame.columns[0])
                                           for char, _ in OTHER_SEPARATORS):
            hint = (f" (the header is one column, '{frame.columns[0]}': columns must be "
                    "separated by commas)")
        raise InputError(f"missing required column(s) {missing}{hint}", source=source)
    if len(frame) == 0:
        raise InputError("no rows", source=source)
    # Only for a frame that is otherwise accepted: a refused one says why, alone.
    if extra:
        fate = ("they are carried to the output unchanged" if carried else
                "they are ignored")
        warnings.warn(f"{source}: column(s) {extra} are not hipjax inputs; {fate}",
                      ExtraColumnsWarning, stacklevel=4)
    if outputs:
        fate = "this run's replace them" if carried else "they are ignored"
        derived = ""
        if GIVEN in outputs:
            filled = ", ".join(c for c in DERIVED_COLUMNS if c in frame.columns)
            derived = (f", and the values it derived ({filled}, where {GIVEN} does not name "
                       "them) are derived again")
        warnings.warn(f"{source}: column(s) {outputs} are predict's own outputs (an earlier "
                      f"run's); {fate}{derived}", ExtraColumnsWarning, stacklevel=4)


def to_protectors(frame, *, source="input", default="none"):
    """(ProtectorInputs, name per row) from the `protector` column: a name of
    data/protector_models.csv, 'none' / empty (no protector), or 'custom' with
    protector_thickness_m and protector_stiffness_N_per_m (and, optionally,
    the other protector_* columns; their defaults: no plateau, densification
    strain 0.8, no damping, 80 g, load share 0). `default` fills a missing
    column or an empty cell."""
    names, codes = _text(frame, "protector", default)
    known = protector.catalogue()
    # names without regard to case, as floor names
    canonical = {k.lower(): k for k in known} | {protector.NONE: protector.NONE,
                                                 "custom": "custom"}
    names = np.array([canonical.get(str(n).lower(), n) for n in names], dtype=object)
    num = {c: _numbers(frame, c, source) for c in PAD_COLUMNS}
    text = names[codes]
    custom = text == "custom"
    for j, name in enumerate(names):
        if name not in known and name not in (protector.NONE, "custom"):
            raise InputError(f"unknown protector '{name}'; protectors are "
                             f"{[protector.NONE] + list(known)} or 'custom' with "
                             "protector_thickness_m and protector_stiffness_N_per_m",
                             source=source, row=_first_row(codes, j), column="protector")
    for column in ("protector_thickness_m", "protector_stiffness_N_per_m"):
        missing = custom & ~num[column][1]
        if missing.any():
            raise InputError(f"a custom protector needs {column}", source=source,
                             row=int(np.argmax(missing)) + 1, column=column)
    # each distinct name resolved once, the rows taking theirs by code
    per_name = protector.from_names(np.where(names == "custom", protector.NONE, names))
    pads = protector.ProtectorInputs(*(np.asarray(x)[codes] for x in per_name))
    for column, own in pad_columns(pads).items():
        values, given = num[column]
        # a catalogue pad's own values are consistent (predict's output read
        # back, as a catalogue floor's); other values would be unused
        stray = ~custom & given & ~(values == own)
        if stray.any():
            i = int(np.argmax(stray))
            why = ("it has no pad" if text[i] == protector.NONE else
                   f"a catalogue pad, whose {column} is {own[i]:g}")
            raise InputError(f"{column} {values[i]:g} is used only by protector=custom, and "
                             f"this row's protector is '{text[i]}' ({why})", source=source,
                             row=i + 1, column=column)
    if custom.any():
        fields = {}
        for column in PAD_COLUMNS:
            field = column.removeprefix("protector_")
            values, given = num[column]
            default_value = protector.CUSTOM_DEFAULTS.get(field, protector.ABSENT[field])
            own = np.where(given, values, default_value)
            fields[field] = np.where(custom, own, getattr(pads, field))
        pads = protector.make(pads.present | custom, **fields)
    return pads, text


def pad_columns(pads):
    """{protector_* column: values} of ProtectorInputs as predict's output
    gives them: a padded row's values, NaN where a row has no pad or its pad
    no plateau."""
    present = np.asarray(pads.present, bool)
    out = {}
    for column in PAD_COLUMNS:
        values = np.asarray(getattr(pads, column.removeprefix("protector_")), float)
        if column == "protector_plateau_force_N":
            values = np.where(values == protector.NO_PLATEAU_N, np.nan, values)
        out[column] = np.where(present, values, np.nan)
    return out


def with_pads(out, pads):
    """out with every protector_* column of the pad that ran (pad_columns: a
    catalogue pad's values from data/protector_models.csv, a custom pad's
    defaults where its row left them empty), so that the output reads back
    as input. New columns go after `protector`."""
    at = out.columns.get_loc("protector") + 1
    for column, values in pad_columns(pads).items():
        if column in out:
            at = out.columns.get_loc(column) + 1
            out[column] = values
        else:
            out.insert(at, column, values)
            at += 1
    return out


# A compliant floor's own columns: a rigid floor has none (prepare refuses them there).
COMPLIANT_FLOOR_COLUMNS = ("floor_damping_ratio", "floor_density_kg_per_m3",
                           "floor_contact_area_m2")


def on_floor(frame, name):
    """frame with every row on floor `name`, for a study that sets the
    floor itself: on the rigid floor without the compliant floors' columns,
    which the cohort may carry for its compliant passes."""
    out = frame.assign(floor=name)
    if str(name).lower() == "rigid":
        out = out.drop(columns=[c for c in COMPLIANT_FLOOR_COLUMNS if c in out])
    return out


def refuse_protectors(frame, why, *, source="input"):
    """InputError if the frame's protector columns give any row a pad, for
    a function that does not run them (`why` says so): it would otherwise
    drop them and run the row bare."""
    pads, _ = to_protectors(frame, source=source)
    present = np.asarray(pads.present)
    if present.any():
        raise InputError(f"{why}; this row wears a protector by its own columns, which "
                         "would be ignored: drop them", source=source,
                         row=int(np.argmax(present)) + 1, column="protector")


def _given_inputs(frame, source):
    """{column: whether each row names it} of the given_inputs column
    (names of DERIVED_COLUMNS separated by ';', empty for none)."""
    codes, cells = pd.factorize(frame[GIVEN])  # empty cells: code -1
    table = {column: np.zeros(len(cells) + 1, bool) for column in DERIVED_COLUMNS}
    for j, cell in enumerate(cells):
        for name in (n.strip() for n in str(cell).split(";")):
            if not name:
                continue
            if name not in table:
                raise InputError(f"'{name}' is not a column predict derives; given_inputs "
                                 f"names those of {list(DERIVED_COLUMNS)} a row gave, "
                                 "separated by ';'", source=source,
                                 row=int(np.argmax(codes == j)) + 1, column=GIVEN)
            table[name][j] = True
    return {column: mask[codes] for column, mask in table.items()}


def to_subjects(frame, params, *, source="input", allowed=(), carried=True):
    """Validate a frame of subjects; returns (Subjects of numpy arrays, floor
    names, flags).

    flags is a Flags record of per-row warnings (rows without any are not
    in it), e.g. a BMI outside the range over which the regressions are
    trusted. The checks run in a fixed order (columns, required values, sex,
    fall, floor, damping, tissue thickness, BMI), so the first error a frame
    has is the one reported.
    """
    check_columns(frame, source, allowed, carried)
    num = {c: _numbers(frame, c, source) for c in RANGES}
    if GIVEN in frame.columns:  # predict's output read back: derive again what it derived
        listed = _given_inputs(frame, source)
        for column in DERIVED_COLUMNS:
            values, given = num[column]
            num[column] = (values, given & listed[column])
    for column in REQUIRED[1:]:
        values, given = num[column]
        if not given.all():
            i = int(np.argmax(~given))
            raise InputError("missing value (required)", source=source, row=i + 1,
                             column=column)
    sex = _sexes(frame, source)
    fall_code = _falls(frame, num, source, float(params.gravity_m_s2))
    floor_text, k_f, t_f = _floors(frame, num, source)
    bmi = tissue.bmi(num["height_m"][0], num["mass_kg"][0])
    damping_given = num["tissue_damping_N_s_per_m"][1]
    if not params.has_damping and not damping_given.all():
        i = int(np.argmax(~damping_given))
        raise InputError(
            f"parameter set '{params.name}' has no tissue damping table: give "
            "tissue_damping_N_s_per_m (N s/m) for every subject, e.g. 700",
            source=source, row=i + 1, column="tissue_damping_N_s_per_m")

    def value_or(column, default):
        values, given = num[column]
        return np.where(given, values, default)

    def masked(column):
        values, given = num[column]
        return np.where(given, values, 0.0), given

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
        floor_rigid=floor_text == "rigid", floor_stiffness_N_per_m=k_f, floor_thickness_m=t_f,
        floor_density_kg_per_m3=value_or("floor_density_kg_per_m3",
                                         float(params.floor_density_kg_per_m3)),
        floor_contact_area_m2=value_or("floor_contact_area_m2",
                                       float(params.floor_contact_area_m2)),
        floor_damping_ratio=value_or("floor_damping_ratio", float(params.floor_damping_ratio)),
    )
    _check_tissue(subjects, bmi, params, source)
    flags = Flags()
    outside = np.flatnonzero((bmi < BMI_RANGE[0]) | (bmi > BMI_RANGE[1]))
    flags.add_rows(outside, [f"bmi {b:.1f} outside {BMI_RANGE[0]:g}-{BMI_RANGE[1]:g}"
                             for b in np.asarray(bmi, float)[outside].tolist()])
    return subjects, floor_text, flags


class Flags:
    """Per-row warnings, in the order they were raised: `add_rows` takes
    rows (indices) and one message each (or one message for all), `column`
    joins them into the output's warnings column ("; " between two of a
    row). Kept as batches, not a dict of lists: a standing-fall cohort under
    lau2022 flags most of its rows, and a million per-row list appends cost
    more than the simulation of a rigid floor's chunk."""

    def __init__(self):
        self._batches = []

    def add_rows(self, rows, messages):
        rows = np.asarray(rows, int).reshape(-1)
        if rows.size == 0:
            return
        if isinstance(messages, str):
            messages = [messages] * rows.size
        values = np.empty(rows.size, dtype=object)
        values[:] = list(messages)
        self._batches.append((rows, values))

    def column(self, n):
        """The warnings of n rows as an object array of strings ("" for none)."""
        out = np.full(n, "", dtype=object)
        has = np.zeros(n, bool)
        for rows, values in self._batches:
            # joined only where a row has a message already: a string
            # concatenation per row, not per row of the batch
            joined = has[rows]
            if joined.any():
                values = values.copy()
                values[joined] = out[rows[joined]] + "; " + values[joined]
            out[rows] = values
            has[rows] = True
        return out


def _sexes(frame, source):
    """The sex code (tissue.SEXES) of every row."""
    names, codes = _text(frame, "sex", "")
    sex_of = np.empty(len(names), int)
    for j, name in enumerate(names):
        if name.lower() not in SEXES:
            raise InputError(f"sex '{name}' must be M or F", source=source,
                             row=_first_row(codes, j), column="sex")
        sex_of[j] = tissue.SEXES[SEXES[name.lower()]]
    return sex_of[codes]


def _falls(frame, num, source, gravity_m_s2):
    """The fall code (fall.FALLS) of every row, with the columns its fall needs."""
    names, codes = _text(frame, "fall", "jackknife")
    fall_of = np.empty(len(names), int)
    for j, name in enumerate(names):
        if name.lower() not in fall.FALLS:
            raise InputError(f"fall '{name}' must be one of {list(fall.FALLS)}", source=source,
                             row=_first_row(codes, j), column="fall")
        fall_of[j] = fall.FALLS.index(name.lower())
    fall_code = fall_of[codes]
    need = {fall.POINTMASS: ("drop_height_m",),
            fall.GIVEN: ("velocity_m_s", "effective_mass_kg")}
    for code, columns in need.items():
        for column in columns:
            missing = (fall_code == code) & ~num[column][1]
            # A point-mass fall with a given velocity needs no drop height.
            if column == "drop_height_m":
                missing &= ~num["velocity_m_s"][1]
            if missing.any():
                raise InputError(f"a '{fall.FALLS[code]}' fall needs {column}", source=source,
                                 row=int(np.argmax(missing)) + 1, column=column)
    unused = (fall_code != fall.POINTMASS) & num["drop_height_m"][1]
    if unused.any():
        i = int(np.argmax(unused))
        raise InputError(f"drop_height_m is used only by a 'pointmass' fall, and this row's "
                         f"fall is '{fall.FALLS[fall_code[i]]}'", source=source, row=i + 1,
                         column="drop_height_m")
    # Both given: the velocity must be the drop height's own, sqrt(2 g H) (as
    # in predict's output read back); another would win and leave the drop
    # height unused.
    both = (fall_code == fall.POINTMASS) & num["drop_height_m"][1] & num["velocity_m_s"][1]
    with np.errstate(invalid="ignore"):
        own = np.sqrt(2.0 * gravity_m_s2 * num["drop_height_m"][0])
    clash = both & ~(np.abs(num["velocity_m_s"][0] - own) <= 1e-9 * own)
    if clash.any():
        i = int(np.argmax(clash))
        raise InputError(f"a 'pointmass' fall takes its velocity from drop_height_m (here "
                         f"{own[i]:.6g} m/s) or from velocity_m_s ({num['velocity_m_s'][0][i]:g} "
                         "m/s), not both: leave one empty", source=source, row=i + 1,
                         column="drop_height_m")
    return fall_code


def _floors(frame, num, source):
    """(floor name, stiffness N/m, thickness m) of every row: a catalogue
    floor's from data/floors.csv, a custom floor's from its columns."""
    floors = data.load_floors()
    catalogue = {r.floor: r for r in floors.itertuples()}
    names, codes = _text(frame, "floor", "rigid")
    names = np.array([name.lower() for name in names], dtype=object)
    own_k, own_t = num["floor_stiffness_N_per_m"][1], num["floor_thickness_m"][1]
    k_of, t_of = np.zeros(len(names)), np.zeros(len(names))
    for j, name in enumerate(names):
        rows = codes == j
        if name == "custom":
            for column, given in (("floor_stiffness_N_per_m", own_k),
                                  ("floor_thickness_m", own_t)):
                if not given[rows].all():
                    raise InputError(f"a custom floor needs {column}", source=source,
                                     row=int(np.argmax(rows & ~given)) + 1, column=column)
            continue
        if name not in catalogue:
            raise InputError(f"unknown floor '{name}'; floors are {list(catalogue)} or "
                             "'custom' with floor_stiffness_N_per_m and floor_thickness_m",
                             source=source, row=_first_row(codes, j), column="floor")
        # a catalogue floor's own values are consistent (predict's output read
        # back); other values (any, on the rigid floor: its are NaN) would be unused
        row = catalogue[name]
        own = rows & ((own_k & (num["floor_stiffness_N_per_m"][0] != row.stiffness_N_per_m))
                      | (own_t & (num["floor_thickness_m"][0] != row.thickness_m)))
        if own.any():
            i = int(np.argmax(own))
            raise InputError(f"floor '{name}' is a catalogue floor: give floor=custom to set "
                             "its stiffness or thickness", source=source, row=i + 1,
                             column="floor_stiffness_N_per_m" if own_k[i]
                             else "floor_thickness_m")
        if name != "rigid":
            k_of[j], t_of[j] = catalogue[name].stiffness_N_per_m, catalogue[name].thickness_m
    floor_text = names[codes]
    # a rigid floor has no mass, spring or damper: its columns would be unused
    for column in COMPLIANT_FLOOR_COLUMNS:
        unused = (floor_text == "rigid") & num[column][1]
        if unused.any():
            raise InputError(f"{column} is a compliant floor's, and this row's floor is rigid "
                             "(it has none): leave it empty or give a compliant floor",
                             source=source, row=int(np.argmax(unused)) + 1, column=column)
    custom = floor_text == "custom"
    k_f = np.where(custom, num["floor_stiffness_N_per_m"][0], k_of[codes])
    t_f = np.where(custom, num["floor_thickness_m"][0], t_of[codes])
    return floor_text, k_f, t_f


def _check_tissue(subjects, bmi, params, source):
    """A positive soft-tissue thickness (or a given one), and a BMI hipjax accepts."""
    sex = subjects.sex
    # the regressions on the host: the set's lines and power laws as numpy
    # arrays (JAX would compile each operation anew for every cohort size)
    host = types.SimpleNamespace(**{name: np.asarray(getattr(params, name)) for name in (
        "thickness_slope_mm", "thickness_intercept_mm", "stiffness_coefficient_kN_per_m",
        "stiffness_exponent")})
    stt = np.asarray(tissue.thickness_m(sex, bmi, host))
    extreme = (bmi < BMI_LIMITS[0]) | (bmi > BMI_LIMITS[1])
    if extreme.any():
        i = int(np.argmax(extreme))
        raise InputError(f"BMI {bmi[i]:.1f} kg/m^2 (mass / height^2) is outside the range "
                         f"hipjax accepts, [{BMI_LIMITS[0]:g}, {BMI_LIMITS[1]:g}]",
                         source=source, row=i + 1, column=BMI_COLUMNS)
    no_tissue = (stt <= 0) & ~subjects.has_tissue_thickness
    if no_tissue.any():
        i = int(np.argmax(no_tissue))
        s = "FM"[sex[i]]
        slope = float(params.thickness_slope_mm[sex[i]])
        low = -float(params.thickness_intercept_mm[sex[i]]) / slope
        raise InputError(
            f"BMI {bmi[i]:.2f} gives soft tissue thickness {1e3 * stt[i]:.1f} mm <= 0 for sex "
            f"{s} (the Table 1 line needs BMI > {low:.2f}); give tissue_thickness_m to override",
            source=source, row=i + 1, column=BMI_COLUMNS)
    # A factor scales the set's stiffness; with a given stiffness it would be
    # ambiguous (is the given one the stiffness meant?). predict's output
    # holds the stiffness used beside the factor: read back, given_inputs
    # leaves that stiffness to be derived again, so the factor applies once.
    both = subjects.has_tissue_stiffness & (subjects.tissue_stiffness_factor != 1.0)
    if both.any():
        raise InputError("tissue_stiffness_factor scales the parameter set's tissue stiffness; "
                         "with tissue_stiffness_N_per_m given, give the stiffness meant (the "
                         "product) and leave the factor empty", source=source,
                         row=int(np.argmax(both)) + 1,
                         column="tissue_stiffness_factor")
    # The stiffness a row runs with (the set's power law or the given one,
    # times the factor) is held to the range a given stiffness is: a set's
    # coefficient and exponent, each inside its own range, can together give
    # one no accepted input could.
    with np.errstate(over="ignore"):
        k = np.where(subjects.has_tissue_stiffness, subjects.tissue_stiffness_N_per_m,
                     np.asarray(tissue.stiffness_N_per_m(sex, bmi, host)))
        k = k * subjects.tissue_stiffness_factor
    lo, hi, _ = RANGES["tissue_stiffness_N_per_m"]
    outside = ~((k >= lo) & (k <= hi))
    if outside.any():
        i = int(np.argmax(outside))
        given = bool(subjects.has_tissue_stiffness[i])
        why = ("the given tissue_stiffness_N_per_m" if given else
               f"parameter set {params.name}'s stiffness law (coefficient "
               f"{float(host.stiffness_coefficient_kN_per_m[sex[i]]):.4g} kN/m, exponent "
               f"{float(host.stiffness_exponent[sex[i]]):.4g} at BMI {bmi[i]:.1f})")
        factor = float(subjects.tissue_stiffness_factor[i])
        times = f" times tissue_stiffness_factor {factor:g}" if factor != 1 else ""
        raise InputError(f"{why}{times} gives a tissue stiffness of "
                         f"{k[i]:.3g} N/m, outside [{lo:g}, {hi:g}] N/m, the range hipjax "
                         "computes", source=source, row=i + 1,
                         column="tissue_stiffness_factor" if times else
                         "tissue_stiffness_N_per_m" if given else None)


# The columns d_peak_d_<name> of predict(gradients=True), one per entry of
# hipjax.runner.GRADIENT_FIELDS, in that order; with a pad, then one per
# entry of hipjax.runner.PAD_GRADIENT_FIELDS (the PAD_COLUMNS).
GRADIENT_COLUMNS = ("effective_mass_kg", "velocity_m_s", "tissue_stiffness_N_per_m",
                    "tissue_damping_N_s_per_m", "tissue_thickness_m",
                    "floor_stiffness_N_per_m")


def to_frame(frame, inputs, subjects, floors, flags, params, res, pads=None):
    """The output frame of predict: the input columns, the values actually
    used, the results (and gradients, if res has them: those of the pad's
    columns too where `pads` is given, empty where a row has no pad or its
    pad no plateau) and the warnings."""
    out = frame.drop(columns=output_columns(frame))  # an earlier run's, replaced
    bmi = tissue.bmi(subjects.height_m, subjects.mass_kg)
    # the text inputs as read ('f ' as F, 'POINTMASS' as pointmass), the fall
    # also where the default ran
    out["sex"] = np.array([s for s, _ in sorted(tissue.SEXES.items(), key=lambda kv: kv[1])],
                          dtype=object)[np.asarray(subjects.sex, int)]
    out["fall"] = np.array(fall.FALLS, dtype=object)[np.asarray(subjects.fall, int)]
    out["floor"] = floors
    out["bmi_kg_per_m2"] = bmi
    out["effective_mass_kg"] = np.asarray(inputs.effective_mass_kg, float)
    out["velocity_m_s"] = np.asarray(inputs.velocity_m_s, float)
    out["tissue_stiffness_N_per_m"] = np.asarray(inputs.stiffness_N_per_m, float)
    out["tissue_thickness_m"] = np.asarray(inputs.thickness_m, float)
    out["tissue_damping_N_s_per_m"] = np.asarray(inputs.damping_N_s_per_m, float)
    out["tissue_stiffness_factor"] = subjects.tissue_stiffness_factor
    out["third_stage_factor"] = np.asarray(inputs.stage3_factor, float)
    rigid = subjects.floor_rigid
    nan = np.full(len(out), np.nan)
    # a rigid floor has none of a compliant floor's properties: empty cells
    # (NaN), as its input row has, so that the output reads back as input
    out["floor_stiffness_N_per_m"] = np.where(rigid, nan, subjects.floor_stiffness_N_per_m)
    out["floor_thickness_m"] = np.where(rigid, nan, subjects.floor_thickness_m)
    out["floor_mass_kg"] = np.where(rigid, nan, np.asarray(inputs.floor_mass_kg, float))
    out["floor_damping_ratio"] = np.where(rigid, nan, subjects.floor_damping_ratio)
    out["parameter_set"] = _params.label(params)
    out["damping_class"] = np.where(subjects.has_tissue_damping, "given",
                                    params.class_labels(subjects.sex, bmi))
    given = np.stack([np.asarray(m, bool) for m in (
        subjects.has_effective_mass, subjects.has_velocity, subjects.has_tissue_stiffness,
        subjects.has_tissue_thickness, subjects.has_tissue_damping,
        subjects.has_third_stage_factor)], axis=1)
    names = np.array([";".join(c for j, c in enumerate(DERIVED_COLUMNS) if code >> j & 1)
                      for code in range(1 << len(DERIVED_COLUMNS))], dtype=object)
    out[GIVEN] = names[given @ (1 << np.arange(len(DERIVED_COLUMNS)))]
    out["peak_force_N"] = res.peak_force_N.astype(float)
    out["time_to_peak_s"] = res.time_to_peak_s.astype(float)
    out["max_compression_m"] = res.max_compression_m.astype(float)
    out["peak_reached"] = res.peak_reached
    deflection = res.max_floor_deflection_m.astype(float)
    out["max_floor_deflection_m"] = np.where(rigid, 0.0, deflection)
    out["time_step_s"] = res.time_step_s
    if res.max_protector_compression_m is not None:
        out["max_protector_compression_m"] = res.max_protector_compression_m.astype(float)
    if res.gradients is not None:
        grads = res.gradients.astype(float)
        names = GRADIENT_COLUMNS + (PAD_COLUMNS if grads.shape[1] > len(GRADIENT_COLUMNS)
                                    else ())
        # a pad's derivatives where the row has that value (pad_columns)
        used = {} if pads is None else {k: ~np.isnan(v) for k, v in pad_columns(pads).items()}
        for j, name in enumerate(names):
            column = grads[:, j]
            if name == "floor_stiffness_N_per_m":
                column = np.where(rigid, np.nan, column)
            if name in used:
                column = np.where(used[name], column, np.nan)
            out[f"d_peak_d_{name}"] = column
    out["warnings"] = flags.column(len(out))
    return out
