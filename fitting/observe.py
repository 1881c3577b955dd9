"""Observation models: each measured quantity computed from simulations the way
its study defined it, for the protocol its study used.

A calibration target (a row of data/calibration_targets.csv) is one number
measured on one group under one protocol. It is observed on up to two
simulated subjects per sex (the group's representative woman and man, mixed
by `male_fraction`), and for an attenuation also on the same subjects on the
study's own reference floor.

Quantities (SI units in the table):
    peak_force        N     the group mean of the peak force, sum_s w_s F_s
    energy_stiffness  N/m   k = F^2 / (m v^2), per subject then averaged: the
                            stiffness of the undamped linear spring whose peak,
                            for the protocol's effective mass m and impact
                            velocity v, is F (F = v sqrt(k m))
    secant_stiffness  N/m   F_peak / delta_max, per subject then averaged (the
                            force-deflection secant to the peak; delta is the
                            tissue compression)
    attenuation       %     100 (1 - sum_s w_s F_s / sum_s w_s F_s,ref), the
                            reference floor the study's own
    time_to_peak      s     sum_s w_s t_peak,s
    soft_tissue_thickness   m     sum_s w_s STT_s: the thickness sub-model's
    impact_velocity         m/s   sum_s w_s v_s: the fall sub-model's
    effective_mass          kg    sum_s w_s m_s: the fall sub-model's
        (the input sub-models, observed directly: no simulation enters)

Protocols map onto the simulator's falls:
    pelvis_release  fall "pointmass" from the drop height (v = sqrt(2 g H),
                    m = 0.43 body mass)
    standing_fall   fall "jackknife" (v and m from height and mass)
    cadaver_rig, drop_tower   fall "given" (the rig's velocity and effective mass)
    video_fall      fall "video" (a real fall captured on video)
    other           a measurement of an input alone (thickness): fall "jackknife"
A target's `fall` column may name another fall (say, a rig that drops a point
mass), and its velocity or effective mass columns override the fall's where
its study measured them.
"""

import dataclasses

import jax.numpy as jnp
import numpy as np
import pandas as pd

QUANTITIES = ("peak_force", "energy_stiffness", "secant_stiffness", "attenuation",
              "time_to_peak", "soft_tissue_thickness", "impact_velocity", "effective_mass")
# The input sub-models' quantities (observed without a simulation; their own
# error scale in the likelihood).
INPUT_QUANTITIES = ("soft_tissue_thickness", "impact_velocity", "effective_mass")
# Quantities on a log scale in the likelihood (positive, relative errors) and
# the one on an absolute scale (a difference of percentages).
LOG_QUANTITIES = ("peak_force", "energy_stiffness", "secant_stiffness",
                  "time_to_peak") + INPUT_QUANTITIES
PROTOCOL_FALLS = {"pelvis_release": "pointmass", "standing_fall": "jackknife",
                  "cadaver_rig": "given", "drop_tower": "given", "video_fall": "video",
                  "other": "jackknife"}
SUBJECT_COLUMNS = ("sex", "height_m", "mass_kg", "fall", "drop_height_m", "velocity_m_s",
                   "effective_mass_kg", "tissue_stiffness_factor", "floor")


@dataclasses.dataclass(frozen=True)
class Design:
    """How targets are observed on a batch of simulated subjects.

    subjects: the DataFrame of simulated subjects (hipjax.predict columns).
    weights, ref_weights: (n_targets, n_subjects) arrays; row i mixes the
        subjects that target i is measured on (its reference floor's in
        ref_weights; zero where the target is no attenuation).
    quantity: the quantity code of each target (index into QUANTITIES).
    """

    subjects: pd.DataFrame
    weights: np.ndarray
    ref_weights: np.ndarray
    quantity: np.ndarray

    @property
    def n_targets(self):
        return self.weights.shape[0]


def design(targets):
    """The Design of a targets frame (data/calibration_targets.csv's schema).
    predict input columns beyond SUBJECT_COLUMNS (a tissue override, a
    custom floor) are refused where filled: the calibration simulates each
    group from these columns only."""
    from hipjax import frame as _frame

    extra = [c for c in _frame.INPUT_COLUMNS if c in targets and c not in SUBJECT_COLUMNS
             and c != "sex" and targets[c].notna().any()]
    if extra:
        raise ValueError(f"columns {extra}: the hierarchical calibration (--method map, nuts) "
                         f"simulates each measurement from {list(SUBJECT_COLUMNS)} only; drop "
                         "them, or fit with --method lsq")
    rows, w, w_ref = [], [], []
    index = {}

    def subject(spec):
        key = tuple(spec.get(c) for c in SUBJECT_COLUMNS)
        if key not in index:
            index[key] = len(rows)
            rows.append(spec)
        return index[key]

    quantity = []
    for t in targets.itertuples(index=False):
        q = str(t.quantity)
        if q not in QUANTITIES:
            raise ValueError(f"target {t.target_id}: quantity '{q}' must be one of "
                             f"{list(QUANTITIES)}")
        protocol = str(t.protocol)
        if protocol not in PROTOCOL_FALLS:
            raise ValueError(f"target {t.target_id}: protocol '{protocol}' must be one of "
                             f"{list(PROTOCOL_FALLS)}")
        quantity.append(QUANTITIES.index(q))
        male = float(t.male_fraction)
        if not 0.0 <= male <= 1.0:
            raise ValueError(f"target {t.target_id}: male_fraction {male} must be in [0, 1]")
        fall = getattr(t, "fall", "")
        fall = fall if isinstance(fall, str) and fall else PROTOCOL_FALLS[protocol]
        base = {"fall": fall, "height_m": float(t.height_m),
                "mass_kg": float(t.mass_kg),
                "drop_height_m": _cell(getattr(t, "drop_height_m", None)),
                "velocity_m_s": _cell(getattr(t, "velocity_m_s", None)),
                "effective_mass_kg": _cell(getattr(t, "effective_mass_kg", None)),
                "tissue_stiffness_factor": _cell(getattr(t, "tissue_stiffness_factor", None),
                                                 1.0)}
        wi, ri = {}, {}
        for sex, share in (("F", 1.0 - male), ("M", male)):
            if share == 0.0:
                continue
            wi[subject({**base, "sex": sex, "floor": str(t.floor)})] = share
            if q == "attenuation":
                ri[subject({**base, "sex": sex,
                            "floor": str(getattr(t, "reference_floor", ""))})] = share
        if q == "attenuation" and not ri:
            raise ValueError(f"target {t.target_id}: an attenuation needs a reference_floor")
        w.append(wi)
        w_ref.append(ri)
    n = len(rows)
    weights = np.zeros((len(w), n))
    ref = np.zeros((len(w), n))
    for i, (wi, ri) in enumerate(zip(w, w_ref)):
        for j, s in wi.items():
            weights[i, j] = s
        for j, s in ri.items():
            ref[i, j] = s
    frame = pd.DataFrame(rows, columns=list(SUBJECT_COLUMNS))
    return Design(frame, weights, ref, np.asarray(quantity, int))


def _cell(value, default=np.nan):
    try:
        value = float(value)
    except (TypeError, ValueError):
        return default
    return default if np.isnan(value) else value


def observe(design, peak_N, max_compression_m, time_to_peak_s, mass_kg, velocity_m_s,
            thickness_m=None):
    """The predicted value of every target (traceable), in the table's units
    (thickness_m: the subjects' soft-tissue thickness, for its targets)."""
    w, w_ref = jnp.asarray(design.weights), jnp.asarray(design.ref_weights)
    energy = peak_N**2 / (mass_kg * velocity_m_s**2)
    secant = peak_N / max_compression_m
    mixed_peak = w @ peak_N
    reference = w_ref @ peak_N
    thickness = jnp.zeros_like(peak_N) if thickness_m is None else thickness_m
    by_quantity = jnp.stack([
        mixed_peak,
        w @ energy,
        w @ secant,
        100.0 * (1.0 - mixed_peak / jnp.where(reference > 0, reference, 1.0)),
        w @ time_to_peak_s,
        w @ thickness,
        w @ velocity_m_s,
        w @ mass_kg,
    ])
    return by_quantity[jnp.asarray(design.quantity), jnp.arange(design.n_targets)]
