"""Subjects: validated per-subject inputs as arrays, and their resolution into
model inputs under a ParameterSet (pure JAX, differentiable in both).

A missing optional value is carried as 0 with a False mask rather than NaN, so
that no NaN can enter a gradient through an unused branch of a where().
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp

from hipjax import fall, floor, tissue
from hipjax.records import ModelInputs


class Subjects(NamedTuple):
    sex: jax.Array                 # tissue.FEMALE / tissue.MALE
    height_m: jax.Array
    mass_kg: jax.Array
    fall: jax.Array                # fall.JACKKNIFE / POINTMASS / GIVEN
    drop_height_m: jax.Array
    velocity_m_s: jax.Array        # override where has_velocity
    has_velocity: jax.Array
    effective_mass_kg: jax.Array   # override where has_effective_mass
    has_effective_mass: jax.Array
    tissue_stiffness_N_per_m: jax.Array
    has_tissue_stiffness: jax.Array
    tissue_thickness_m: jax.Array
    has_tissue_thickness: jax.Array
    tissue_damping_N_s_per_m: jax.Array
    has_tissue_damping: jax.Array
    tissue_stiffness_factor: jax.Array
    third_stage_factor: jax.Array
    has_third_stage_factor: jax.Array
    floor_rigid: jax.Array
    floor_stiffness_N_per_m: jax.Array
    floor_thickness_m: jax.Array
    floor_density_kg_per_m3: jax.Array
    floor_contact_area_m2: jax.Array
    floor_damping_ratio: jax.Array


# One compiled program per cohort size (inlined where a caller traces it): op
# by op it is about thirty small programs, each compiled anew for every size.
@jax.jit
def resolve(s: Subjects, params) -> ModelInputs:
    """Model inputs of each subject: overrides where given, else the model."""
    bmi = tissue.bmi(s.height_m, s.mass_kg)
    m_model, v_model = fall.resolve(s.fall, s.height_m, s.mass_kg, s.drop_height_m, params)
    k_model = tissue.stiffness_N_per_m(s.sex, bmi, params)
    stt_model = tissue.thickness_m(s.sex, bmi, params)
    c_model = tissue.damping_N_s_per_m(s.sex, bmi, params)
    k = jnp.where(s.has_tissue_stiffness, s.tissue_stiffness_N_per_m, k_model)
    floor_mass, floor_k = floor.properties(
        s.floor_stiffness_N_per_m, s.floor_thickness_m, s.floor_density_kg_per_m3,
        s.floor_contact_area_m2, s.floor_rigid)
    ones = jnp.ones_like(bmi)
    return ModelInputs(
        effective_mass_kg=jnp.where(s.has_effective_mass, s.effective_mass_kg, m_model),
        velocity_m_s=jnp.where(s.has_velocity, s.velocity_m_s, v_model),
        stiffness_N_per_m=k * s.tissue_stiffness_factor,
        thickness_m=jnp.where(s.has_tissue_thickness, s.tissue_thickness_m, stt_model),
        damping_N_s_per_m=jnp.where(s.has_tissue_damping, s.tissue_damping_N_s_per_m, c_model),
        threshold_1=params.threshold_1 * ones,
        threshold_2=params.threshold_2 * ones,
        stage2_factor=params.stage2_factor * ones,
        stage3_factor=jnp.where(s.has_third_stage_factor, s.third_stage_factor,
                                params.stage3_factor),
        floor_mass_kg=floor_mass,
        floor_stiffness_N_per_m=floor_k,
        floor_damping_ratio=jnp.where(s.floor_rigid, 0.0, s.floor_damping_ratio),
        rigid=s.floor_rigid,
        gravity_m_s2=params.gravity_m_s2 * ones,
        densification_onset=params.densification_onset * ones,
        densification_factor=params.densification_factor * ones,
        power_exponent=params.power_exponent * ones,
        skeletal_stiffness_N_per_m=1e3 * params.skeletal_stiffness_kN_per_m * ones,
    )
