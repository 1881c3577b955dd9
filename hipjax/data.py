"""Loading the CSV files of data/ with validation.

Every data file has `source`, `location`, `doi` and `obtained` columns; a bad
entry raises InputError naming the file, the row (1-based, header excluded)
and the column.
"""

import functools
import importlib.resources
from pathlib import Path

import numpy as np
import pandas as pd

from hipjax.errors import InputError

# "assumed": an assumption, said in the row's `assumption` or `note` column.
OBTAINED = {"reported", "digitised", "derived", "recovered-by-fit", "fitted", "assumed"}
PROVENANCE = ("source", "location", "doi", "obtained")


def data_dir() -> Path:
    """The data folder: inside the installed package, else the source tree's."""
    packaged = importlib.resources.files("hipjax") / "data"
    if packaged.is_dir():
        return Path(str(packaged))
    return Path(__file__).resolve().parent.parent / "data"


def read_csv(path, *, required, numeric=(), positive=(), provenance=True, unbounded=()):
    """Read a CSV and check columns, numbers and provenance, row by row.
    Columns in `unbounded` may hold inf (an open upper class edge)."""
    path = Path(path)
    try:
        frame = pd.read_csv(path, dtype=str, keep_default_na=False)
    except FileNotFoundError:
        raise InputError("file not found", source=path) from None
    except (pd.errors.ParserError, UnicodeDecodeError) as err:
        raise InputError(f"not a readable CSV ({err})", source=path) from None
    needed = list(required) + (list(PROVENANCE) if provenance else [])
    missing = [c for c in needed if c not in frame.columns]
    if missing:
        raise InputError(f"missing column(s) {missing}", source=path)
    out = frame.copy()
    for column in numeric:
        if column not in frame.columns:
            continue
        values = []
        for i, text in enumerate(frame[column], start=1):
            text = text.strip()
            if text == "":
                values.append(np.nan)
                continue
            try:
                value = float(text)
            except ValueError:
                raise InputError(f"'{text}' is not a number", source=path, row=i,
                                 column=column) from None
            if not np.isfinite(value) and not (column in unbounded and value == np.inf):
                raise InputError(f"'{text}' is not a finite number", source=path,
                                 row=i, column=column)
            if column in positive and value <= 0:
                raise InputError(f"{value} must be > 0", source=path, row=i, column=column)
            values.append(value)
        out[column] = np.array(values, dtype=float)
    if provenance:
        for i, (src, how) in enumerate(zip(frame["source"], frame["obtained"]), start=1):
            if not src.strip():
                raise InputError("every number needs its source", source=path, row=i,
                                 column="source")
            if how not in OBTAINED:
                raise InputError(f"'{how}' is not one of {sorted(OBTAINED)}", source=path,
                                 row=i, column="obtained")
    return out


def load_parameters(path=None):
    return read_csv(path or data_dir() / "parameters.csv",
                    required=("parameter_set", "name", "sex", "value", "unit"),
                    numeric=("value",))


def load_parameter_sets(path=None):
    """data/parameter_sets.csv: each named set's tissue law and contact."""
    return read_csv(path or data_dir() / "parameter_sets.csv",
                    required=("parameter_set", "spring_law", "contact", "description"))


def load_floors(path=None):
    if path is None:
        return _default_floors().copy()
    return _load_floors(path)


@functools.lru_cache(maxsize=1)
def _default_floors():
    return _load_floors(None)


def _load_floors(path):
    floors = read_csv(path or data_dir() / "floors.csv",
                      required=("floor", "thickness_m", "stiffness_N_per_m"),
                      numeric=("thickness_m", "stiffness_N_per_m"),
                      positive=("thickness_m", "stiffness_N_per_m"))
    for i, row in enumerate(floors.itertuples(), start=1):
        if row.floor != "rigid" and (np.isnan(row.thickness_m) or np.isnan(row.stiffness_N_per_m)):
            raise InputError("a compliant floor needs thickness_m and stiffness_N_per_m",
                             source=path or "floors.csv", row=i)
    return floors


def load_damping(path=None):
    """The recovered damping table, or None when the file does not exist."""
    path = Path(path) if path else data_dir() / "damping_recovered.csv"
    if not path.exists():
        return None
    table = read_csv(path, required=("sex", "bmi_class", "bmi_low", "bmi_high",
                                     "damping_N_s_per_m"),
                     numeric=("bmi_low", "bmi_high", "damping_N_s_per_m", "ci95_low",
                              "ci95_high"),
                     positive=("damping_N_s_per_m",), unbounded=("bmi_high",))
    for i, sex in enumerate(table["sex"], start=1):
        if sex not in ("F", "M"):
            raise InputError(f"sex '{sex}' must be F or M", source=path, row=i, column="sex")
    return table


def load_table3(path=None):
    return read_csv(path or data_dir() / "table3_cases.csv",
                    required=("case_id", "case", "study", "sex", "height_m", "mass_kg",
                              "fall", "paper_model_peak_N"),
                    numeric=("height_m", "mass_kg", "drop_height_m", "velocity_m_s",
                             "effective_mass_kg", "tissue_stiffness_factor",
                             "experiment_peak_N", "experiment_low_N", "experiment_high_N",
                             "experiment_sd_N", "paper_model_peak_N", "paper_error_pct"),
                    positive=("height_m", "mass_kg", "paper_model_peak_N"))


def load_table4(path=None):
    return read_csv(path or data_dir() / "table4_attenuation.csv",
                    required=("floor", "paper_attenuation_pct",
                              "experiment_attenuation_low_pct",
                              "experiment_attenuation_high_pct"),
                    numeric=("paper_attenuation_pct", "experiment_attenuation_low_pct",
                             "experiment_attenuation_high_pct"))


# Hip protectors and femoral strength (data/protectors.md).
PROTECTOR_TYPES = {"soft", "shell", "unknown", "none"}
PROTECTOR_QUANTITIES = {"attenuation", "peak_force", "force_ratio", "stiffness", "thickness",
                        "other"}
FEMORAL_QUANTITIES = {"failure_load", "fracture_threshold", "strength_change", "other"}
FEMORAL_SEXES = {"F", "M", "both", "unknown"}
_VALUES = ("value_mean", "value_sd", "value_low", "value_high")


def _check_quoted_rows(table, path, allowed):
    """Unique row_id, allowed categories, a non-empty quote and location, and at
    least one value."""
    seen = set()
    for i, row in enumerate(table.itertuples(index=False), start=1):
        if not row.row_id.strip() or row.row_id in seen:
            raise InputError(f"row_id '{row.row_id}' is empty or repeated", source=path,
                             row=i, column="row_id")
        seen.add(row.row_id)
        for column, valid in allowed.items():
            if getattr(row, column) not in valid:
                raise InputError(f"'{getattr(row, column)}' is not one of {sorted(valid)}",
                                 source=path, row=i, column=column)
        if not row.quote.strip():
            raise InputError("every row needs the quoted text its numbers come from",
                             source=path, row=i, column="quote")
        if not str(row.location).strip() or str(row.location) == "nan":
            raise InputError("every row needs where in its source the number is (a table, "
                             "a figure, the abstract)", source=path, row=i, column="location")
        if all(np.isnan(getattr(row, c)) for c in _VALUES):
            raise InputError("no value: give value_mean, value_low or value_high",
                             source=path, row=i, column="value_mean")
    return table


def load_protectors(path=None):
    path = Path(path) if path else data_dir() / "protectors.csv"
    table = read_csv(path, required=("row_id", "study", "year", "url", "quote", "protector",
                                     "protector_type", "quantity", "unit") + _VALUES,
                     numeric=("year", "thickness_mm", "mass_g", "stiffness_N_per_m",
                              "impact_velocity_m_s", "effective_mass_kg",
                              "pelvis_stiffness_N_per_m") + _VALUES,
                     positive=("thickness_mm", "mass_g", "stiffness_N_per_m",
                               "impact_velocity_m_s", "effective_mass_kg",
                               "pelvis_stiffness_N_per_m"))
    return _check_quoted_rows(table, path, {"protector_type": PROTECTOR_TYPES,
                                            "quantity": PROTECTOR_QUANTITIES})


def load_femoral_strength(path=None):
    path = Path(path) if path else data_dir() / "femoral_strength.csv"
    table = read_csv(path, required=("row_id", "study", "year", "url", "quote", "population",
                                     "n", "sex", "configuration", "quantity", "unit") + _VALUES,
                     numeric=("year", "n", "age_mean_y", "age_sd_y") + _VALUES,
                     positive=("n", "age_mean_y"))
    return _check_quoted_rows(table, path, {"quantity": FEMORAL_QUANTITIES,
                                            "sex": FEMORAL_SEXES})


PROTECTOR_PARAMETERS = ("thickness_m", "stiffness_N_per_m", "plateau_force_N",
                        "densification_strain", "damping_N_s_per_m", "mass_kg", "load_share")


def load_protector_models(path=None):
    """The protector catalogue (data/protector_models.csv): one row per
    (protector, parameter), each with its provenance; every protector must
    give every parameter of hipjax.protector.ProtectorInputs once."""
    path = Path(path) if path else data_dir() / "protector_models.csv"
    table = read_csv(path, required=("protector", "protector_type", "parameter", "value",
                                     "unit", "note"), numeric=("value",))
    for i, row in enumerate(table.itertuples(index=False), start=1):
        if row.parameter not in PROTECTOR_PARAMETERS:
            raise InputError(f"'{row.parameter}' is not one of {list(PROTECTOR_PARAMETERS)}",
                             source=path, row=i, column="parameter")
        if np.isnan(row.value):
            raise InputError("no value", source=path, row=i, column="value")
        if row.protector_type not in ("soft", "shell"):
            raise InputError(f"'{row.protector_type}' is not one of ['shell', 'soft']",
                             source=path, row=i, column="protector_type")
    for name, rows in table.groupby("protector", sort=False):
        given = list(rows.parameter)
        if sorted(given) != sorted(PROTECTOR_PARAMETERS):
            raise InputError(f"protector '{name}' gives {sorted(given)}; it needs each of "
                             f"{list(PROTECTOR_PARAMETERS)} once", source=path)
    return table


def load_protector_fit(path=None):
    """The protector fit's table (data/protector_fit.csv): published, fitted,
    planned and held-out attenuation per Laing 2008 row."""
    path = Path(path) if path else data_dir() / "protector_fit.csv"
    return read_csv(path, required=("row_id", "protector", "kind", "attenuation_percent",
                                    "fitted_percent", "planned_percent", "held_out_percent"),
                    numeric=("velocity_m_s", "attenuation_percent", "fitted_percent",
                             "planned_percent", "held_out_percent"))


# Published hip-impact experiments (data/experiments.md).
EXPERIMENT_QUANTITIES = {"peak_force", "effective_stiffness", "effective_mass", "impact_velocity",
                         "soft_tissue_thickness", "attenuation", "force_ratio", "time_to_peak",
                         "other"}
EXPERIMENT_PROTOCOLS = {"pelvis_release", "standing_fall", "kneeling_fall", "martial_arts_fall",
                        "drop_tower", "cadaver_rig", "other"}
EXPERIMENT_SEXES = {"M", "F", "mixed"}


def load_experiments(path=None):
    """The literature table of hip-impact experiment measurements, one quoted number a row."""
    path = Path(path) if path else data_dir() / "experiments.csv"
    table = read_csv(path, required=("row_id", "study", "quantity", "unit", "protocol", "sex"),
                     numeric=("n", "age_mean_y", "age_sd_y", "height_mean_m", "mass_mean_kg",
                              "bmi_mean_kg_per_m2", "bmi_sd_kg_per_m2", "drop_height_m",
                              "value_mean", "value_sd", "value_low", "value_high"))
    missing = [c for c in ("quote",) + _VALUES if c not in table.columns]
    if missing:
        raise InputError(f"missing column(s) {missing}", source=path)
    return _check_quoted_rows(table, path, {"quantity": EXPERIMENT_QUANTITIES,
                                            "protocol": EXPERIMENT_PROTOCOLS,
                                            "sex": EXPERIMENT_SEXES})


CALIBRATION_QUANTITIES = ("peak_force", "energy_stiffness", "secant_stiffness", "attenuation",
                          "time_to_peak", "soft_tissue_thickness", "impact_velocity",
                          "effective_mass")
CALIBRATION_PROTOCOLS = ("pelvis_release", "standing_fall", "cadaver_rig", "drop_tower",
                         "video_fall", "other")
_TARGET_NUMBERS = ("male_fraction", "height_m", "mass_kg", "drop_height_m", "velocity_m_s",
                   "effective_mass_kg", "tissue_stiffness_factor", "value", "sd", "n", "low",
                   "high")


def load_calibration_targets(path=None):
    """The calibration targets (fitting.targets builds them from the tables
    above): one measured number a row, with the inputs that simulate it."""
    path = Path(path) if path else data_dir() / "calibration_targets.csv"
    table = read_csv(path, required=("target_id", "study", "quantity", "protocol", "floor",
                                     "male_fraction", "height_m", "mass_kg", "value"),
                     numeric=_TARGET_NUMBERS, positive=("height_m", "mass_kg"))
    for i, row in enumerate(table.itertuples(index=False), start=1):
        for column, allowed in (("quantity", CALIBRATION_QUANTITIES),
                                ("protocol", CALIBRATION_PROTOCOLS)):
            if getattr(row, column) not in allowed:
                raise InputError(f"'{getattr(row, column)}' is not one of {list(allowed)}",
                                 source=path, row=i, column=column)
        if not 0.0 <= row.male_fraction <= 1.0:
            raise InputError(f"{row.male_fraction} is outside [0, 1]", source=path, row=i,
                             column="male_fraction")
        if np.isnan(row.value):
            raise InputError("every target needs a value", source=path, row=i, column="value")
        if row.quantity == "attenuation" and not str(row.reference_floor).strip():
            raise InputError("an attenuation needs its reference floor", source=path, row=i,
                             column="reference_floor")
        if row.quantity != "attenuation" and row.value <= 0:
            raise InputError(f"{row.value} must be > 0", source=path, row=i, column="value")
    if table["target_id"].duplicated().any():
        i = int(np.argmax(table["target_id"].duplicated().to_numpy())) + 1
        raise InputError("repeated target_id", source=path, row=i, column="target_id")
    return table
