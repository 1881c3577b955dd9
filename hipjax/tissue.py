"""Trochanteric soft tissue: regressions, damping table, trilinear spring.

Regressions (Lau et al. 2022, Table 1, from Nasiri & Luo 2016), BMI in kg/m^2:
    STT (mm) = slope * BMI + intercept
    K (kN/m) = coefficient * BMI ** exponent
converted to SI here, once.

Trilinear "nested" spring in compression d (m): three springs engage one after
another at d1 = threshold_1 * STT and d2 = threshold_2 * STT, so that the
tangent stiffness is K, stage2 * K, stage3 * K:
    F_s(d) = K d + (stage2 - 1) K ramp(d - d1) + (stage3 - stage2) K ramp(d - d2)
The smooth form replaces ramp(x) by w * softplus(x / w), shifted so that
F_s(0) = 0 exactly; it converges to the exact form as w -> 0.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp

from hipjax import options

FEMALE, MALE = 0, 1
SPRING_LAWS = options.values(options.SpringLaw)
# Damping of the contact: the paper's linear Kelvin-Voigt c d' (a force jump
# c v at first contact), or Hunt-Crossley's (c / STT) d d', which grows with
# the compression and starts from zero; the damping c keeps its units (N s/m),
# the Hunt-Crossley force equalling c d' at a compression of one STT.
CONTACTS = options.values(options.Contact)
SEXES = {"F": FEMALE, "M": MALE}


def bmi(height_m, mass_kg):
    return mass_kg / height_m**2


def stiffness_N_per_m(sex, bmi_value, params):
    """Initial tissue stiffness K from the Table 1 power law, in N/m."""
    coefficient = params.stiffness_coefficient_kN_per_m[sex]
    exponent = params.stiffness_exponent[sex]
    return 1e3 * coefficient * bmi_value**exponent


def thickness_m(sex, bmi_value, params):
    """Soft tissue thickness STT from the Table 1 line, in m (may be <= 0:
    the caller must refuse such subjects)."""
    slope = params.thickness_slope_mm[sex]
    intercept = params.thickness_intercept_mm[sex]
    return 1e-3 * (slope * bmi_value + intercept)


def bmi_class(bmi_value, edges):
    """Index of the BMI class: number of class edges at or below the BMI."""
    return jnp.sum(bmi_value[..., None] >= jnp.asarray(edges), axis=-1)


def damping_N_s_per_m(sex, bmi_value, params):
    """Tissue damping from the parameter set's table by (sex, BMI class)."""
    return params.damping_N_s_per_m[sex, bmi_class(bmi_value, params.bmi_class_edges)]


def _ramp(x, width):
    """(ramp(x), ramp'(x)); exact when width is None, else w * softplus(x / w).

    softplus and its derivative (the sigmoid) share one exp(-|z|): the
    integrator evaluates this three times a step, and exp/log1p dominate its
    cost.
    """
    if width is None:
        return jnp.maximum(x, 0.0), (x > 0).astype(x.dtype)
    z = x / width
    e = jnp.exp(-jnp.abs(z))
    inv = 1.0 / (1.0 + e)
    return width * (jnp.maximum(z, 0.0) + jnp.log1p(e)), jnp.where(z >= 0, inv, e * inv)


class SpringConstants(NamedTuple):
    """Per-subject constants of the trilinear spring, computed once."""

    k: jax.Array
    d1: jax.Array
    d2: jax.Array
    k2: jax.Array
    k3: jax.Array
    offset: jax.Array | None  # k2 ramp(-d1) + k3 ramp(-d2): F_s(0) = 0 exactly (smooth)


def spring_constants(inputs, width=None):
    k = inputs.stiffness_N_per_m
    d1 = inputs.threshold_1 * inputs.thickness_m
    d2 = inputs.threshold_2 * inputs.thickness_m
    k2 = (inputs.stage2_factor - 1.0) * k
    k3 = (inputs.stage3_factor - inputs.stage2_factor) * k
    if width is None:
        # ramp(-d) = 0 for d >= 0, and d1, d2 are non-negative fractions of a
        # positive thickness: no offset to carry (one array less per step).
        return SpringConstants(k, d1, d2, k2, k3, None)
    offset = k2 * _ramp(-d1, width)[0] + k3 * _ramp(-d2, width)[0]
    return SpringConstants(k, d1, d2, k2, k3, offset)


def spring(d, inputs, width=None, law="nested", constants=None):
    """Trilinear spring force F_s(d) in N and its tangent dF_s/dd in N/m.

    `inputs` carries stiffness_N_per_m, thickness_m, threshold_1, threshold_2,
    stage2_factor and stage3_factor. width (m) selects the smooth form.
    `constants` (from spring_constants) saves recomputing per-subject terms.

    law="nested" (default): springs engage in parallel, the force is continuous
    and the tangent stiffness steps K -> stage2 K -> stage3 K.
    law="stage": the stage stiffness times the whole compression,
    F_s = K_stage(d) d, which is what the paper's Eq. (6) computes when it
    applies K_h,i to the displacement; the force then jumps at d1 and d2.
    """
    if law not in SPRING_LAWS:
        raise ValueError(f"spring law '{law}' must be one of {list(SPRING_LAWS)}")
    if law == "stage":
        return _stage_spring(d, inputs, width)
    c = spring_constants(inputs, width) if constants is None else constants
    r1, g1 = _ramp(d - c.d1, width)
    r2, g2 = _ramp(d - c.d2, width)
    fs = c.k * d + c.k2 * r1 + c.k3 * r2
    if c.offset is not None:
        fs = fs - c.offset
    return fs, c.k + c.k2 * g1 + c.k3 * g2


def _stage_spring(d, inputs, width):
    k = inputs.stiffness_N_per_m
    d1 = inputs.threshold_1 * inputs.thickness_m
    d2 = inputs.threshold_2 * inputs.thickness_m
    if width is None:
        h1, h2 = (d > d1).astype(d.dtype), (d > d2).astype(d.dtype)
        dh1 = dh2 = jnp.zeros_like(d)
    else:
        h1, h2 = jax.nn.sigmoid((d - d1) / width), jax.nn.sigmoid((d - d2) / width)
        dh1, dh2 = h1 * (1 - h1) / width, h2 * (1 - h2) / width
    a2, a3 = inputs.stage2_factor - 1.0, inputs.stage3_factor - inputs.stage2_factor
    k_stage = k * (1.0 + a2 * h1 + a3 * h2)
    return k_stage * d, k_stage + k * (a2 * dh1 + a3 * dh2) * d


def contact_force(d, d_dot, inputs, width=None, law="nested", constants=None,
                  contact="kelvin_voigt"):
    """One-sided contact: F = max(0, F_s(d) + damping) while d > 0, the damping
    c d' (Kelvin-Voigt) or (c / STT) d d' (Hunt-Crossley; see CONTACTS).

    Returns (F, dF/dd, dF/dd') in N, N/m, N s/m.
    """
    if contact not in CONTACTS:
        raise ValueError(f"contact '{contact}' must be one of {list(CONTACTS)}")
    fs, ks = spring(d, inputs, width, law, constants)
    c = inputs.damping_N_s_per_m
    if contact == "hunt_crossley":
        lam = c / inputs.thickness_m
        raw = fs + lam * d * d_dot
        kd, cd = ks + lam * d_dot, lam * d
    else:
        raw = fs + c * d_dot
        kd, cd = ks, c
    active = (d > 0) & (raw > 0)
    zero = jnp.zeros_like(raw)
    return (
        jnp.where(active, raw, zero),
        jnp.where(active, kd, zero),
        jnp.where(active, cd, zero),
    )
