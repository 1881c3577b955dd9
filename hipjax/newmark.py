"""Newmark average-acceleration time stepping of the two-mass impact model.

    M_h x_h'' + F(d, d')             = M_h g
    M_f x_f'' + C_f x_f' + K_f x_f   = F(d, d'),      d = x_h - x_f

Both schemes solve for the new accelerations (the "acceleration form"):
    x1 = x + dt v + dt^2/4 (a + a1),   v1 = v + dt/2 (a + a1)
so that every update is a small increment added to the state, which keeps
float32 usable, and the Newton Jacobian is a well-scaled mass matrix plus small
corrections.

- monolithic (default): both accelerations together, Newton on the 2x2 system;
- partitioned: the paper's order, the human first with the floor lagged by one
  step, then the floor with the human's new state (each a scalar Newton solve).

A rigid floor replaces the floor equation by a_f = 0 (and x_f = v_f = 0 follow).
The scan carry holds only the state (6,) and running results (6,): memory does
not grow with the number of steps unless a trajectory is asked for.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp

from hipjax.floor import damping_N_s_per_m as floor_damping_N_s_per_m
from hipjax.tissue import contact_force, spring_constants

SCHEMES = ("monolithic", "partitioned")


class ModelInputs(NamedTuple):
    """Resolved inputs of one subject (or, batched, of many: one row each)."""

    effective_mass_kg: jax.Array
    velocity_m_s: jax.Array
    stiffness_N_per_m: jax.Array
    thickness_m: jax.Array
    damping_N_s_per_m: jax.Array
    threshold_1: jax.Array
    threshold_2: jax.Array
    stage2_factor: jax.Array
    stage3_factor: jax.Array
    floor_mass_kg: jax.Array
    floor_stiffness_N_per_m: jax.Array
    floor_damping_ratio: jax.Array
    rigid: jax.Array
    gravity_m_s2: jax.Array


class StepConfig(NamedTuple):
    """Static settings of one simulation (hashable: part of the jit cache key)."""

    dt: float
    n_steps: int
    scheme: str = "monolithic"
    newton_iterations: int = 2
    width_m: float | None = 1e-5
    trajectory: bool = False
    spring_law: str = "nested"


class Results(NamedTuple):
    peak_force_N: jax.Array
    time_to_peak_s: jax.Array
    max_compression_m: jax.Array
    time_to_max_compression_s: jax.Array
    peak_reached: jax.Array
    max_floor_deflection_m: jax.Array
    trajectory: dict | None = None


def _advance(x, v, a, a1, dt):
    dv = 0.5 * dt * (a + a1)
    dx = dt * v + 0.25 * dt * dt * (a + a1)
    return x + dx, v + dv


def _contact(state, a_h1, a_f1, p, cfg, sc):
    x_h, x_f, v_h, v_f, a_h, a_f = state
    xh1, vh1 = _advance(x_h, v_h, a_h, a_h1, cfg.dt)
    xf1, vf1 = _advance(x_f, v_f, a_f, a_f1, cfg.dt)
    f, kt, ct = contact_force(xh1 - xf1, vh1 - vf1, p, cfg.width_m, cfg.spring_law, sc)
    # dF/da1 of the human's acceleration; the floor's is its negative.
    s = kt * (0.25 * cfg.dt * cfg.dt) + ct * (0.5 * cfg.dt)
    return f, s, xf1, vf1


def _floor_terms(p, cfg):
    m_f, k_f = p.floor_mass_kg, p.floor_stiffness_N_per_m
    c_f = floor_damping_N_s_per_m(k_f, m_f, p.floor_damping_ratio)
    return m_f, c_f, k_f, m_f + 0.5 * cfg.dt * c_f + 0.25 * cfg.dt * cfg.dt * k_f


def _monolithic(state, p, cfg, sc):
    m_h, g = p.effective_mass_kg, p.gravity_m_s2
    m_f, c_f, k_f, floor_diag = _floor_terms(p, cfg)
    a_h1, a_f1 = state[4], state[5]
    for _ in range(cfg.newton_iterations):
        f, s, xf1, vf1 = _contact(state, a_h1, a_f1, p, cfg, sc)
        r_h = m_h * a_h1 + f - m_h * g
        r_f = m_f * a_f1 + c_f * vf1 + k_f * xf1 - f
        # Rigid floor: the floor row becomes a_f1 = 0 (residual a_f1, row [0 1]).
        r_f = jnp.where(p.rigid, a_f1, r_f)
        j11, j12 = m_h + s, -s
        j21 = jnp.where(p.rigid, 0.0, -s)
        j22 = jnp.where(p.rigid, 1.0, floor_diag + s)
        det = j11 * j22 - j12 * j21
        a_h1 = a_h1 - (j22 * r_h - j12 * r_f) / det
        a_f1 = a_f1 - (j11 * r_f - j21 * r_h) / det
    return a_h1, a_f1


def _partitioned(state, p, cfg, sc):
    m_h, g = p.effective_mass_kg, p.gravity_m_s2
    m_f, c_f, k_f, floor_diag = _floor_terms(p, cfg)
    a_h1, a_f1 = state[4], state[5]
    # The human first, against the floor held at its old position and velocity.
    for _ in range(cfg.newton_iterations):
        f, s = _contact_lagged(state, a_h1, p, cfg, sc)
        a_h1 = a_h1 - (m_h * a_h1 + f - m_h * g) / (m_h + s)
    # Then the floor, loaded by the tissue with the human at its new state.
    for _ in range(cfg.newton_iterations):
        f, s, xf1, vf1 = _contact(state, a_h1, a_f1, p, cfg, sc)
        r_f = m_f * a_f1 + c_f * vf1 + k_f * xf1 - f
        a_f1 = a_f1 - r_f / (floor_diag + s)
    return a_h1, jnp.where(p.rigid, 0.0, a_f1)


def _contact_lagged(state, a_h1, p, cfg, sc):
    """Contact force with the human advanced and the floor at its old state."""
    x_h, x_f, v_h, v_f, a_h, _ = state
    xh1, vh1 = _advance(x_h, v_h, a_h, a_h1, cfg.dt)
    f, kt, ct = contact_force(xh1 - x_f, vh1 - v_f, p, cfg.width_m, cfg.spring_law, sc)
    return f, kt * (0.25 * cfg.dt * cfg.dt) + ct * (0.5 * cfg.dt)


def initial_state(p):
    """State (x_h, x_f, v_h, v_f, a_h, a_f) at first contact and F(0+) = c v."""
    f0 = p.damping_N_s_per_m * p.velocity_m_s
    zero = jnp.zeros_like(f0)
    a_h = p.gravity_m_s2 - f0 / p.effective_mass_kg
    a_f = jnp.where(p.rigid, zero, f0 / p.floor_mass_kg)
    return jnp.stack([zero, zero, p.velocity_m_s, zero, a_h, a_f]), f0


def simulate(p: ModelInputs, cfg: StepConfig) -> Results:
    """Integrate one subject from first contact to cfg.n_steps * cfg.dt.

    The peak includes F(0+) = c v. `peak_reached` is True when the compression
    has passed its maximum by the end: after that the tissue unloads, and (for a
    rigid floor, by the energy argument in the README) no later force can exceed
    F_s(d_max), which is at most the recorded peak.
    """
    solve = _monolithic if cfg.scheme == "monolithic" else _partitioned
    state0, f0 = initial_state(p)
    sc = spring_constants(p, cfg.width_m)
    zero = jnp.zeros_like(f0)
    # running results: peak, time of peak, max compression, its time, last d,
    # max floor deflection
    res0 = jnp.stack([f0, zero, zero, zero, zero, zero])
    dt = jnp.asarray(cfg.dt, f0.dtype)

    def body(carry, i):
        state, res = carry
        a_h1, a_f1 = solve(state, p, cfg, sc)
        x_h, x_f, v_h, v_f, a_h, a_f = state
        xh1, vh1 = _advance(x_h, v_h, a_h, a_h1, cfg.dt)
        xf1, vf1 = _advance(x_f, v_f, a_f, a_f1, cfg.dt)
        xf1 = jnp.where(p.rigid, zero, xf1)
        vf1 = jnp.where(p.rigid, zero, vf1)
        new_state = jnp.stack([xh1, xf1, vh1, vf1, a_h1, a_f1])
        d1, dd1 = xh1 - xf1, vh1 - vf1
        f, _, _ = contact_force(d1, dd1, p, cfg.width_m, cfg.spring_law, sc)
        t = (i + 1).astype(f0.dtype) * dt
        higher = f > res[0]
        deeper = d1 > res[2]
        new_res = jnp.stack([
            jnp.where(higher, f, res[0]),
            jnp.where(higher, t, res[1]),
            jnp.where(deeper, d1, res[2]),
            jnp.where(deeper, t, res[3]),
            d1,
            jnp.maximum(res[5], xf1),
        ])
        out = (t, f, d1, xh1, xf1) if cfg.trajectory else None
        return (new_state, new_res), out

    (_, res), out = jax.lax.scan(body, (state0, res0), jnp.arange(cfg.n_steps))
    trajectory = None
    if cfg.trajectory:
        t, f, d, xh, xf = out
        trajectory = {
            "time_s": jnp.concatenate([zero[None], t]),
            "force_N": jnp.concatenate([f0[None], f]),
            "compression_m": jnp.concatenate([zero[None], d]),
            "hip_displacement_m": jnp.concatenate([zero[None], xh]),
            "floor_displacement_m": jnp.concatenate([zero[None], xf]),
        }
    return Results(
        peak_force_N=res[0],
        time_to_peak_s=res[1],
        max_compression_m=res[2],
        time_to_max_compression_s=res[3],
        peak_reached=res[4] < res[2],
        max_floor_deflection_m=res[5],
        trajectory=trajectory,
    )
