"""The standard test rig for hip protectors, as a preset of the layered stack.

The international consensus on biomechanical testing of hip protectors
(Robinovitch et al. 2009, Osteoporos Int 20:1977-1988, doi
10.1007/s00198-009-1045-4; data/protectors.csv rows robinovitch2009-*)
recommends an impact velocity of 3.4 m/s, an effective mass of 22-33 kg and a
pelvic stiffness of 39-55 kN/m. The preset takes those numbers from the data
file: the velocity as given and, as an ASSUMPTION of hipjax, the midpoints of
the two ranges (27.5 kg, 47 kN/m).

The rig's "pelvis" is a linear spring (no stiffening stages: the consensus
gives one stiffness) on a rigid force plate. The consensus gives no damping:
the preset's is 0 N s/m, an ASSUMPTION (an elastic surrogate), which users can
change. Attenuation is 1 - F_protected / F_unprotected of the peak force on the
femur, in percent, each against the same rig without the pad.
"""

from typing import NamedTuple

import numpy as np
import pandas as pd

from hipjax import data, runner, protector as _protector
from hipjax.records import ModelInputs

# Placeholder thickness of the rig's pelvis spring: with no stiffening stages
# its thresholds have no effect, and the rig checks no thickness.
_RIG_THICKNESS_M = 0.3
GRAVITY_M_S2 = 9.81


class Rig(NamedTuple):
    velocity_m_s: float
    effective_mass_kg: float
    stiffness_N_per_m: float
    damping_N_s_per_m: float = 0.0


def consensus() -> Rig:
    """The consensus rig, from data/protectors.csv (midpoints of its ranges)."""
    rows = data.load_protectors().set_index("row_id")
    velocity = float(rows.loc["robinovitch2009-velocity", "value_mean"])
    mass = rows.loc["robinovitch2009-effective-mass", ["value_low", "value_high"]].astype(float)
    k = rows.loc["robinovitch2009-pelvic-stiffness", ["value_low", "value_high"]].astype(float)
    # the stiffness range is printed in kN/m
    return Rig(velocity, float(mass.mean()), 1e3 * float(k.mean()))


def consensus_ranges():
    """(effective mass range in kg, pelvic stiffness range in N/m) of the consensus."""
    rows = data.load_protectors().set_index("row_id")
    mass = rows.loc["robinovitch2009-effective-mass", ["value_low", "value_high"]]
    k = rows.loc["robinovitch2009-pelvic-stiffness", ["value_low", "value_high"]]
    return tuple(map(float, mass)), tuple(1e3 * float(x) for x in k)


def inputs(rig: Rig, n=1, velocity_m_s=None) -> ModelInputs:
    """ModelInputs of n rig impacts (velocity per row if given)."""
    ones = np.ones(n)
    v = ones * (rig.velocity_m_s if velocity_m_s is None else np.asarray(velocity_m_s, float))
    return ModelInputs(
        effective_mass_kg=rig.effective_mass_kg * ones, velocity_m_s=v,
        stiffness_N_per_m=rig.stiffness_N_per_m * ones, thickness_m=_RIG_THICKNESS_M * ones,
        damping_N_s_per_m=rig.damping_N_s_per_m * ones, threshold_1=0.1865 * ones,
        threshold_2=0.373 * ones, stage2_factor=ones, stage3_factor=ones, floor_mass_kg=ones,
        floor_stiffness_N_per_m=ones, floor_damping_ratio=0.0 * ones, rigid=np.ones(n, bool),
        gravity_m_s2=GRAVITY_M_S2 * ones, densification_onset=0.5 * ones,
        densification_factor=0.0 * ones, power_exponent=ones,
        skeletal_stiffness_N_per_m=1e8 * ones)


def test(pads: _protector.ProtectorInputs, names, rig: Rig | None = None, *, velocity_m_s=None,
         trajectory=False, progress=False):
    """Each pad through the rig, against the unprotected rig.

    Returns (DataFrame: protector, velocity, unprotected and protected peak
    force on the femur, attenuation %, pad compression, bottomed out; and, with
    trajectory, a long DataFrame of force-time curves, `protector` "none" for
    the unprotected rig)."""
    rig = rig or consensus()
    pads = _protector.ProtectorInputs(*(np.asarray(x) for x in pads))
    n = pads.present.size
    p = inputs(rig, 2 * n, None if velocity_m_s is None else np.tile(velocity_m_s, 2))
    both = _protector.ProtectorInputs(*(np.concatenate([x, np.zeros_like(x)]) if x.dtype == bool
                                        else np.concatenate([x, x]) for x in pads))
    both = both._replace(present=np.concatenate([pads.present, np.zeros(n, bool)]))
    t_end = None
    if trajectory:
        from hipjax.api import TRAJECTORY_SPAN

        # the curves through the unloading, as predict's (the peaks the same)
        t_end = TRAJECTORY_SPAN * runner.end_time_s(p, both)
    cfg = runner.config(p, spring="exact", protector=both, trajectory=trajectory, t_end=t_end)
    res = runner.simulate_batch(p, cfg, protector=both, progress=progress, t_end=t_end)
    bare, padded = res.peak_force_N[n:], res.peak_force_N[:n]
    table = pd.DataFrame({
        "protector": list(names), "velocity_m_s": p.velocity_m_s[:n],
        "effective_mass_kg": rig.effective_mass_kg, "pelvic_stiffness_N_per_m":
        rig.stiffness_N_per_m, "rig_damping_N_s_per_m": rig.damping_N_s_per_m,
        "unprotected_peak_N": bare, "protected_peak_N": padded,
        "attenuation_percent": 100.0 * (1.0 - padded / bare),
        "max_protector_compression_m": res.max_protector_compression_m[:n],
        "protector_bottomed_out": res.protector_bottomed_out[:n],
        "peak_reached": res.peak_reached[:n] & res.peak_reached[n:],
    })
    # the pad each row ran, as predict's protector_* columns give it
    from hipjax.frame import pad_columns

    for column, values in pad_columns(pads).items():
        table[column] = values
    if not trajectory:
        return table, None
    curves, seen = [], set()
    for i in range(2 * n):
        name = names[i] if i < n else "none"
        v = float(p.velocity_m_s[i])
        if name == "none":
            if v in seen:
                continue  # one unprotected curve per velocity
            seen.add(v)
        part = pd.DataFrame({k: np.asarray(x[i]) for k, x in res.trajectory.items()})
        part.insert(0, "velocity_m_s", v)
        part.insert(0, "protector", name)
        curves.append(part)
    return table, pd.concat(curves, ignore_index=True)
