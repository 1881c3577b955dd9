"""Batched simulation: one compiled, vmapped call for a whole batch of subjects.

Defaults (time step, smoothing width, Newton iterations) come from the
convergence study in benchmarks/convergence.py; its numbers are in the README.
"""

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from hipjax.newmark import SCHEMES, ModelInputs, StepConfig, simulate

DEFAULT_DT_S = 5e-5
DEFAULT_NEWTON_ITERATIONS = 2
DEFAULT_WIDTH_M = 1e-5
END_TIME_SAFETY = 1.25
STEP_BUCKET = 256  # n_steps is rounded up to a multiple of this: fewer recompiles
GRADIENT_FIELDS = ("effective_mass_kg", "velocity_m_s", "stiffness_N_per_m",
                   "damping_N_s_per_m", "thickness_m", "floor_stiffness_N_per_m")

_batched = jax.jit(jax.vmap(simulate, in_axes=(0, None)), static_argnums=1)


def _peak_of(theta, p, cfg, fields):
    p = p._replace(**{name: theta[i] for i, name in enumerate(fields)})
    return simulate(p, cfg).peak_force_N


# Forward mode, 4 fields, 2,048 subjects, relative to the unroll-4 forward pass
# (before the implicit Newton derivative): 28.6x with unroll 4 (XLA fuses the
# tangent chain across the unrolled steps and recomputes it), 14x with 1; 2 and
# 4 stay slower than 1 with it too.
GRADIENT_UNROLL = 1

def gradient_config(cfg: StepConfig) -> StepConfig:
    """cfg for a differentiated simulation: a fixed-length scan (reverse mode
    cannot pass the early-exit while loop) without unrolling."""
    return cfg._replace(unroll=GRADIENT_UNROLL, early_exit=False)


_GRADIENT_MODES = {
    # forward mode: one tangent per field, memory independent of the step count
    "forward": jax.jacfwd,
    # reverse mode: the scan stores its carry at every step
    "reverse": jax.grad,
}


@functools.partial(jax.jit, static_argnums=(2, 3, 4))
def _batched_gradient(theta, p, cfg, fields, mode):
    per_subject = _GRADIENT_MODES[mode](_peak_of)
    return jax.vmap(per_subject, in_axes=(0, 0, None, None))(theta, p, cfg, fields)


def end_times_s(inputs: ModelInputs) -> np.ndarray:
    """Per subject, a time past its maximum compression (see end_time_s)."""
    k = np.asarray(inputs.stiffness_N_per_m, float)
    k_f = np.asarray(inputs.floor_stiffness_N_per_m, float)
    rigid = np.asarray(inputs.rigid, bool)
    k_series = np.where(rigid, k, k * k_f / (k + k_f))
    m = np.asarray(inputs.effective_mass_kg, float)
    v = np.asarray(inputs.velocity_m_s, float)
    g = np.asarray(inputs.gravity_m_s2, float)
    w = np.sqrt(k_series / m)
    return END_TIME_SAFETY * (np.pi - np.arctan(v * w / g)) / w


def end_time_s(inputs: ModelInputs) -> float:
    """An end time past every subject's maximum compression.

    The bound is the time of maximum compression of the undamped linear system
    with gravity, t = (pi - atan(v w / g)) / w, w^2 = k_series / m, using the
    initial (softest) tissue stiffness in series with the floor; stiffening and
    damping both make the real maximum come earlier. A safety factor covers the
    floor's own dynamics, and `peak_reached` checks the outcome.
    """
    return float(np.max(end_times_s(inputs)))


def config(inputs, *, dt=None, t_end=None, scheme="monolithic", newton_iterations=None,
           width_m=DEFAULT_WIDTH_M, spring="smooth", spring_law="nested",
           trajectory=False) -> StepConfig:
    if scheme not in SCHEMES:
        raise ValueError(f"scheme '{scheme}' must be one of {list(SCHEMES)}")
    if spring not in ("smooth", "exact"):
        raise ValueError(f"spring '{spring}' must be 'smooth' or 'exact'")
    if spring_law not in ("nested", "stage"):
        raise ValueError(f"spring_law '{spring_law}' must be 'nested' or 'stage'")
    dt = DEFAULT_DT_S if dt is None else float(dt)
    if not 0 < dt <= 1e-2:
        raise ValueError(f"dt {dt!r} s is outside the valid range (0, 0.01]")
    t_end = end_time_s(inputs) if t_end is None else float(t_end)
    n_steps = STEP_BUCKET * math.ceil(t_end / dt / STEP_BUCKET)
    return StepConfig(
        dt=dt, n_steps=n_steps, scheme=scheme,
        newton_iterations=newton_iterations or DEFAULT_NEWTON_ITERATIONS,
        width_m=None if spring == "exact" else float(width_m), trajectory=trajectory,
        spring_law=spring_law,
        # The stage law's force jumps at d1 and d2: there the compression can
        # dip and recover, and the early-exit test found subjects it changed.
        early_exit=spring_law == "nested")


def simulate_batch(inputs: ModelInputs, cfg: StepConfig):
    """Results for every subject of a batch (leading axis), in one compiled call."""
    return _batched(inputs, cfg)


def peak_gradients(inputs: ModelInputs, cfg: StepConfig, fields=GRADIENT_FIELDS,
                   mode="forward") -> jax.Array:
    """d peak / d (fields of ModelInputs) per subject, shape (n, len(fields)).

    mode "forward" (default: one JVP per field, memory independent of the
    number of steps) or "reverse" (one backward pass, memory grows with the
    steps); both give the exact derivative of the discrete model.
    """
    if mode not in _GRADIENT_MODES:
        raise ValueError(f"mode '{mode}' must be one of {list(_GRADIENT_MODES)}")
    fields = tuple(fields)
    unknown = [f for f in fields if f not in ModelInputs._fields or f == "rigid"]
    if unknown:
        raise ValueError(f"cannot differentiate with respect to {unknown}; fields are "
                         f"{[f for f in ModelInputs._fields if f != 'rigid']}")
    theta = jnp.stack([getattr(inputs, f) for f in fields], axis=-1)
    return _batched_gradient(theta, inputs, gradient_config(cfg), fields, mode)


def cast(inputs: ModelInputs, dtype) -> ModelInputs:
    return ModelInputs(*(x if x.dtype == bool else x.astype(dtype)
                         for x in map(jnp.asarray, inputs)))
