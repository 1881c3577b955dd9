"""Batched simulation: one compiled, vmapped call for a whole batch of subjects.

Defaults (time step, smoothing width, Newton iterations) come from the
convergence study in benchmarks/convergence.py; its numbers are in docs/numerics.md.
"""

import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from hipjax import devices as _devices
from hipjax import options
from hipjax import protector as _protector
from hipjax import stack as _stack
from hipjax.newmark import ModelInputs, Results, StepConfig, simulate

DEFAULT_DT_S = 5e-5
DEFAULT_NEWTON_ITERATIONS = 2
DEFAULT_WIDTH_M = options.WIDTH_M
END_TIME_SAFETY = 1.25
STEP_BUCKET = 256  # n_steps is rounded up to a multiple of this: fewer recompiles
GRADIENT_FIELDS = ("effective_mass_kg", "velocity_m_s", "stiffness_N_per_m",
                   "damping_N_s_per_m", "thickness_m", "floor_stiffness_N_per_m")

_batched = jax.jit(jax.vmap(simulate, in_axes=(0, None)), static_argnums=1)
_batched_stack = jax.jit(jax.vmap(_stack.simulate, in_axes=(0, 0, None)), static_argnums=2)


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


def end_times_s(inputs: ModelInputs, protector=None) -> np.ndarray:
    """Per subject, a time past its maximum compression (see end_time_s)."""
    k = np.asarray(inputs.stiffness_N_per_m, float)
    k_f = np.asarray(inputs.floor_stiffness_N_per_m, float)
    rigid = np.asarray(inputs.rigid, bool)
    compliance = 1.0 / k + np.where(rigid, 0.0, 1.0 / k_f)
    if protector is not None:
        present = np.asarray(protector.present, bool)
        compliance = compliance + np.where(
            present, 1.0 / np.asarray(protector.stiffness_N_per_m, float), 0.0)
    k_series = 1.0 / compliance
    m = np.asarray(inputs.effective_mass_kg, float)
    v = np.asarray(inputs.velocity_m_s, float)
    g = np.asarray(inputs.gravity_m_s2, float)
    w = np.sqrt(k_series / m)
    return END_TIME_SAFETY * (np.pi - np.arctan(v * w / g)) / w


def end_time_s(inputs: ModelInputs, protector=None) -> float:
    """An end time past every subject's maximum compression.

    The bound is the time of maximum compression of the undamped linear system
    with gravity, t = (pi - atan(v w / g)) / w, w^2 = k_series / m, using the
    initial (softest) tissue stiffness in series with the floor; stiffening and
    damping both make the real maximum come earlier. A safety factor covers the
    floor's own dynamics, and `peak_reached` checks the outcome. A protector
    adds its initial (softest) stiffness in series.
    """
    return float(np.max(end_times_s(inputs, protector)))


def config(inputs, *, dt=None, t_end=None, scheme=options.SCHEME, newton_iterations=None,
           width_m=DEFAULT_WIDTH_M, spring=options.SPRING_FOR_GRADIENTS,
           spring_law=options.SPRING_LAW, trajectory=False, protector=None,
           contact=options.CONTACT) -> StepConfig:
    """The StepConfig for a batch: dt (default DEFAULT_DT_S), the steps to
    t_end (default end_time_s, rounded up to STEP_BUCKET), and the options
    (hipjax.options; the smooth spring by default, the traceable paths'
    choice; predict and the other result paths pass the exact one)."""
    spring = options.parse(options.Spring, spring, "spring")
    dt = DEFAULT_DT_S if dt is None else float(dt)
    if not 0 < dt <= 1e-2:
        raise ValueError(f"dt {dt!r} s is outside the valid range (0, 0.01]")
    t_end = end_time_s(inputs, protector) if t_end is None else float(t_end)
    n_steps = STEP_BUCKET * math.ceil(t_end / dt / STEP_BUCKET)
    return StepConfig(
        dt=dt, n_steps=n_steps, scheme=scheme,
        newton_iterations=newton_iterations or DEFAULT_NEWTON_ITERATIONS,
        width_m=None if spring == options.Spring.EXACT else float(width_m),
        trajectory=trajectory,
        spring_law=spring_law, contact=contact,
        # The stage law's force jumps at d1 and d2: there the compression can
        # dip and recover, and the early-exit test found subjects it changed.
        early_exit=spring_law == options.SpringLaw.NESTED)


def kernel(inputs: ModelInputs, cfg: StepConfig) -> Results:
    """One compiled, vmapped call for every subject of a batch, all at cfg.

    Traceable: use it where the inputs are themselves computed by JAX and
    differentiated (fitting, floor design, sensitivity to model constants).
    Everything else goes through simulate_batch, which plans the batch.
    """
    return _batched(inputs, cfg)


def at_level(cfg: StepConfig, level) -> StepConfig:
    """cfg at step level `level`: dt / 2**level, with 2**level times the steps
    (the same end time); cfg itself at level 0."""
    level = int(level)
    return cfg if level == 0 else cfg._replace(dt=cfg.dt / 2**level,
                                               n_steps=cfg.n_steps * 2**level)


def step_groups(inputs: ModelInputs, cfg: StepConfig):
    """((index, StepConfig), ...): the subjects of a batch by the time step
    step_levels plans for them (level 0 runs at cfg itself), for kernel_groups.
    One group of everyone when no floor needs a finer step."""
    level, _ = step_levels(inputs, cfg.dt)
    if not level.any():
        return ((np.arange(level.size), cfg),)
    return tuple((np.flatnonzero(level == lv), at_level(cfg, lv)) for lv in np.unique(level))


def kernel_groups(inputs: ModelInputs, groups) -> Results:
    """kernel for each (index, cfg) of `groups` (step_groups), the results in
    the order of `inputs`. Traceable, like kernel, which it is for one group."""
    if len(groups) == 1:
        return kernel(inputs, groups[0][1])
    parts = [(index, kernel(jax.tree.map(lambda x, i=index: x[i], inputs), cfg))
             for index, cfg in groups]
    n = sum(index.size for index, _ in groups)

    def gather(*fields):
        if fields[0] is None or isinstance(fields[0], dict):
            return None
        out = jnp.zeros((n,) + fields[0].shape[1:], fields[0].dtype)
        for (index, _), field in zip(parts, fields):
            out = out.at[index].set(field)
        return out

    return Results(*(gather(*f) for f in zip(*(r for _, r in parts))))


def stack_kernel(inputs: ModelInputs, protector, cfg: StepConfig):
    """The layered stack (hipjax.stack) for every subject of a batch, all at
    cfg, in one compiled call: traceable, for objectives differentiated with
    respect to the protector (fitting, protector design). Returns
    hipjax.stack.StackResults."""
    return _batched_stack(inputs, protector, cfg._replace(layered=True, early_exit=False,
                                                          rigid_floor=False, unroll=1))


# The floor's fast mode. A light floor (M_f = A rho t) under the tissue has a
# mode of decay rate (c + C_f) / M_f and frequency sqrt((K_f + k_t) / M_f).
# Average-acceleration Newmark is A-stable but not L-stable: where the step
# does not resolve that mode, it rings instead of dying out, and the ringing
# can multiply the peak (x10 measured). A subject whose mode is not resolved at
# cfg.dt runs at dt / 2^level, the smallest level with
#     (c + C_f) dt_level / M_f <= FAST_RATE_STEPS   and
#     sqrt((K_f + stage3 K) / M_f) dt_level <= FAST_FREQUENCY_STEPS,
# up to MAX_LEVEL; beyond it the subject is flagged (Results.step_resolved).
# Limits from the wide-domain study against SciPy LSODA (docs/numerics.md).
FAST_RATE_STEPS = 2.0
FAST_FREQUENCY_STEPS = 0.2
MAX_LEVEL = 10


def step_levels(inputs: ModelInputs, dt: float, protector=None, reach_m=None):
    """(level, resolved) per subject: the subject runs at dt / 2**level, and
    resolved is False where even MAX_LEVEL leaves the floor's fast mode
    unresolved. Rigid floors have no floor mode: level 0.

    With a protector (rows where it is present) the same two limits apply to
    the pad's own mode, of rate (c + c_p) / m_p and frequency
    sqrt((stage3 K + k_p,max) / m_p), and the floor's mode is loaded by the
    pad, at rate (c_p + C_f) / M_f and frequency sqrt((K_f + k_p,max) / M_f);
    k_p,max is the pad law's largest tangent (hipjax.protector.stiffest_N_per_m)
    up to a compression of reach_m per row (default: the largest it can reach;
    simulate_batch passes the compression a first pass reached, with a margin)."""
    rigid = np.asarray(inputs.rigid, bool)
    m_f = np.asarray(inputs.floor_mass_kg, float)
    k_f = np.asarray(inputs.floor_stiffness_N_per_m, float)
    c_f = 2.0 * np.asarray(inputs.floor_damping_ratio, float) * np.sqrt(k_f * m_f)
    k = np.asarray(inputs.stiffness_N_per_m, float)
    stiffest = np.maximum(1.0, np.maximum(np.asarray(inputs.stage2_factor, float),
                                          np.asarray(inputs.stage3_factor, float)))
    rate = (np.asarray(inputs.damping_N_s_per_m, float) + c_f) / m_f
    omega = np.sqrt((k_f + stiffest * k) / m_f)
    need = np.where(rigid, 0.0, np.maximum(rate * dt / FAST_RATE_STEPS,
                                           omega * dt / FAST_FREQUENCY_STEPS))
    if protector is not None:
        need = np.where(np.asarray(protector.present, bool),
                        _pad_need(inputs, protector, dt, rigid, m_f, k_f, c_f, stiffest * k,
                                  reach_m),
                        need)
    with np.errstate(divide="ignore"):
        level = np.ceil(np.log2(np.maximum(need, 1e-300)))
    level = np.clip(level, 0, MAX_LEVEL).astype(int)
    return level, need <= 2.0**level


def _pad_need(inputs, pp, dt, rigid, m_f, k_f, c_f, k_tissue, reach_m):
    """Step refinement needed by the pad's mode and the pad-loaded floor mode."""
    m_p = np.asarray(pp.mass_kg, float)
    c_p = np.asarray(pp.damping_N_s_per_m, float)
    k_p = np.asarray(_protector.stiffest_N_per_m(pp, reach_m), float)
    c = np.asarray(inputs.damping_N_s_per_m, float)
    pad = np.maximum((c + c_p) / m_p * dt / FAST_RATE_STEPS,
                     np.sqrt((k_tissue + k_p) / m_p) * dt / FAST_FREQUENCY_STEPS)
    on_floor = np.maximum((c_p + c_f) / m_f * dt / FAST_RATE_STEPS,
                          np.sqrt((k_f + k_p) / m_f) * dt / FAST_FREQUENCY_STEPS)
    return np.where(rigid, pad, np.maximum(pad, on_floor))


class Group(NamedTuple):
    """Subjects (indices into the batch) that run together, and their settings."""

    index: np.ndarray
    cfg: StepConfig


def plan(inputs: ModelInputs, cfg: StepConfig, *, for_gradients=False,
         protector=None, reach_m=None) -> list[Group]:
    """How simulate_batch runs a batch: a list of groups, each one compiled call
    shape. No grouping changes any subject's result (tested bit for bit):

    - by time step (`step_levels`): a subject whose floor's fast mode cfg.dt
      does not resolve runs at dt / 2^level, with 2^level times the steps
      (the same end time);
    - rigid-floor subjects apart, with a step that leaves the floor out
      (`rigid_floor`; nested law only: under the stage law's force jumps the
      shorter step differs from the general one in the last bit);
    - with early exit, subjects sorted by their end-time bound, so that a
      chunk (which runs until its slowest subject has unloaded) holds subjects
      of similar duration;
    - rows with a protector apart, through the layered stack (`layered`,
      hipjax.stack: a fixed-length scan), by time step.
    Differentiated runs (for_gradients) are grouped by time step only, each a
    fixed-length scan (`gradient_config`).
    """
    n = np.asarray(inputs.effective_mass_kg).shape[0]
    level, _ = step_levels(inputs, cfg.dt, protector, reach_m)
    layered = np.zeros(n, bool) if protector is None else np.asarray(protector.present, bool)
    rigid = np.asarray(inputs.rigid, bool) & (cfg.spring_law == "nested" and not for_gradients)
    key = end_times_s(inputs) if cfg.early_exit and not for_gradients else np.zeros(n)
    order = np.lexsort((key, ~rigid, level))  # by level, rigid first, then by duration
    groups = []
    for lv in np.unique(level):
        at = order[level[order] == lv]
        lv_cfg = at_level(cfg, lv)
        pad_cfg = lv_cfg._replace(layered=True, early_exit=False, rigid_floor=False,
                                  unroll=1)
        groups.append(Group(at[layered[at]], gradient_config(pad_cfg) if for_gradients
                            else pad_cfg))
        at = at[~layered[at]]
        if for_gradients:
            groups.append(Group(at, gradient_config(lv_cfg)))
            continue
        on_rigid = rigid[at]
        groups += [Group(at[on_rigid], lv_cfg._replace(rigid_floor=True)),
                   Group(at[~on_rigid], lv_cfg)]
    return [g for g in groups if g.index.size]


def simulate_batch(inputs: ModelInputs, cfg: StepConfig, *, protector=None, gradients=(),
                   mode="forward", chunk_size=None, devices=None, progress=None) -> Results:
    """Results of every subject of a batch: the one entry point of a batch run.

    Main arguments:
        inputs: ModelInputs with one row per subject (any number of subjects).
        cfg: the batch's StepConfig (`config`; pass it the same `protector`).

    Other arguments (keyword only):
        protector: hipjax.protector.ProtectorInputs, one row per subject (rows
            where `present` is False have none), or None: no protector at all.
            Rows with a protector run through the layered stack
            (hipjax.stack); the others exactly as without the argument.
        gradients: ModelInputs field names; d peak / d field per subject comes
            back in `Results.gradients`, shape (n, len(gradients)).
        mode: "forward" (default: memory independent of the step count) or
            "reverse" autodiff for the gradients.
        chunk_size, devices, progress: how the groups are run
            (hipjax.devices.map_chunked: cache-sized chunks over all local
            devices; progress None shows it on a terminal only).

    Returns:
        Results of numpy arrays, in the order of `inputs`; `trajectory` when
        cfg.trajectory; with a protector, `max_protector_compression_m` and
        `protector_bottomed_out` (0 and False on rows without one).

    The batch is planned by `plan` and every group is run by
    hipjax.devices.map_chunked, which knows nothing of the physics.
    """
    if mode not in _GRADIENT_MODES:
        raise ValueError(f"mode '{mode}' must be one of {list(_GRADIENT_MODES)}")
    inputs = ModelInputs(*(np.asarray(x) for x in inputs))
    protector = _as_protector(protector, inputs)
    def run(groups, fn, inputs=inputs, protector=protector):
        return _run_groups(groups, fn, inputs=inputs, protector=protector,
                           chunk_size=chunk_size, devices=devices, progress=progress)

    groups = plan(inputs, cfg, protector=protector)

    def forward(chunk, group_cfg):
        p, pp = chunk
        if group_cfg.layered:
            out = _batched_stack(p, pp, group_cfg)
            res = out.results._replace(max_protector_compression_m=out.max_protector_compression_m,
                                       protector_bottomed_out=out.protector_bottomed_out)
        else:
            res = _batched(p, group_cfg)
            if pp is not None:
                zero = jnp.zeros_like(res.peak_force_N)
                res = res._replace(max_protector_compression_m=zero,
                                   protector_bottomed_out=zero > 0)
        stride = round(cfg.dt / group_cfg.dt)
        if res.trajectory is not None:
            traj = res.trajectory
            if pp is not None and "protector_compression_m" not in traj:
                traj = {**traj, "protector_compression_m": jnp.zeros_like(traj["time_s"])}
            if pp is not None:
                traj = {k: traj[k] for k in _stack.TRAJECTORY_KEYS}
            if stride > 1:
                # A finer group's curves at the batch's time grid (rectangular output).
                traj = {k: v[:, ::stride] for k, v in traj.items()}
            res = res._replace(trajectory=traj)
        return res

    reach = None
    if protector is None or not protector.present.any():
        res = run(groups, forward)
    else:
        res, reach = _planned_for_reach(inputs, protector, cfg, forward, run)
    level, resolved = step_levels(inputs, cfg.dt, protector, reach)
    res = res._replace(time_step_s=cfg.dt / 2.0**level, step_resolved=resolved)
    if gradients:
        res = res._replace(gradients=batch_gradients(
            inputs, cfg, gradients, protector=protector, reach_m=reach, mode=mode,
            chunk_size=chunk_size, devices=devices, progress=progress))
    return res


# A pad's law stiffens without bound near its crush depth, and planning every
# protected row for the stiffest tangent its law can reach costs up to 16x the
# steps. simulate_batch plans for the tangent up to FIRST_REACH of the crush
# depth, and reruns, at the step their reached compression (plus REACH_MARGIN)
# needs, the rows whose reached compression asks for a finer step; until none
# does. Every row's step then resolves its pad's mode up to 1.25 times the
# compression it reached (the same limits as the floor's fast mode).
FIRST_REACH = 0.5
REACH_MARGIN = 1.25


def pad_reach_m(res: Results, protector):
    """The compression up to which a pad's tangent is resolved: REACH_MARGIN
    times what it reached (for batch_gradients after simulate_batch)."""
    if protector is None:
        return None
    return REACH_MARGIN * np.asarray(res.max_protector_compression_m, float)


def _planned_for_reach(inputs, protector, cfg, forward, run):
    reach = np.where(protector.present,
                     FIRST_REACH * np.asarray(_protector.crush_depth_m(protector), float), 0.0)
    rows = np.arange(reach.size)
    res = None
    while rows.size:
        sub = ModelInputs(*(x[rows] for x in inputs))
        sub_pads = _protector.ProtectorInputs(*(x[rows] for x in protector))
        part = run(plan(sub, cfg, protector=sub_pads, reach_m=reach[rows]), forward,
                   inputs=sub, protector=sub_pads)
        res = part if res is None else jax.tree.map(_put(rows), res, part)
        old, _ = step_levels(sub, cfg.dt, sub_pads, reach[rows])
        reach[rows] = np.maximum(reach[rows], REACH_MARGIN * part.max_protector_compression_m)
        new, _ = step_levels(sub, cfg.dt, sub_pads, reach[rows])
        rows = rows[new > old]
    return res, reach


def _put(rows):
    def put(whole, part):
        if whole is None:
            return None
        whole = np.array(whole)
        whole[rows] = part
        return whole
    return put


def _as_protector(protector, inputs):
    if protector is None:
        return None
    protector = _protector.ProtectorInputs(*(np.asarray(x) for x in protector))
    n = inputs.effective_mass_kg.shape[0]
    if protector.present.shape != (n,):
        raise ValueError(f"protector has {protector.present.shape} rows; the batch has {n}")
    return protector


def batch_gradients(inputs: ModelInputs, cfg: StepConfig, fields=GRADIENT_FIELDS, *,
                    protector=None, reach_m=None, mode="forward", chunk_size=None,
                    devices=None, progress=None) -> np.ndarray:
    """d peak / d (fields of ModelInputs) per subject, shape (n, len(fields)),
    planned and chunked like simulate_batch (which calls it for `gradients=`).
    With a protector, reach_m (`pad_reach_m` of a forward run) plans the step
    for the compressions reached; without it, for the largest possible."""
    if mode not in _GRADIENT_MODES:
        raise ValueError(f"mode '{mode}' must be one of {list(_GRADIENT_MODES)}")
    fields = _gradient_fields(fields)
    inputs = ModelInputs(*(np.asarray(x) for x in inputs))
    protector = _as_protector(protector, inputs)

    def grad(chunk, cfg):
        p, pp = chunk
        theta = jnp.stack([getattr(p, f) for f in fields], axis=-1)
        if cfg.layered:
            return _batched_stack_gradient(theta, p, pp, cfg, fields, mode)
        return _batched_gradient(theta, p, cfg, fields, mode)

    return _run_groups(plan(inputs, cfg, for_gradients=True, protector=protector,
                            reach_m=reach_m), grad,
                       inputs=inputs, protector=protector, chunk_size=chunk_size,
                       devices=devices, progress=progress)


def _stack_peak_of(theta, p, pp, cfg, fields):
    p = p._replace(**{name: theta[i] for i, name in enumerate(fields)})
    return _stack.simulate(p, pp, cfg).results.peak_force_N


@functools.partial(jax.jit, static_argnums=(3, 4, 5))
def _batched_stack_gradient(theta, p, pp, cfg, fields, mode):
    per_subject = _GRADIENT_MODES[mode](_stack_peak_of)
    return jax.vmap(per_subject, in_axes=(0, 0, 0, None, None))(theta, p, pp, cfg, fields)


def _run_groups(groups, fn, *, inputs, protector=None, chunk_size, devices, progress):
    """fn((inputs, protector) of a chunk, group cfg) over every group through
    hipjax.devices.map_chunked; the results back in the order of `inputs`."""
    parts, index = [], []
    for group in groups:
        sub = (ModelInputs(*(x[group.index] for x in inputs)),
               None if protector is None else
               _protector.ProtectorInputs(*(x[group.index] for x in protector)))
        parts.append(_devices.map_chunked(lambda chunk, cfg=group.cfg: fn(chunk, cfg), sub,
                                          chunk_size=chunk_size, devices=devices,
                                          progress=progress))
        index.append(group.index)
    order = np.concatenate(index)
    back = np.empty_like(order)
    back[order] = np.arange(order.size)
    return jax.tree.map(lambda *xs: np.concatenate(xs)[back], *parts)


def _gradient_fields(fields):
    fields = tuple(fields)
    unknown = [f for f in fields if f not in ModelInputs._fields or f == "rigid"]
    if unknown:
        raise ValueError(f"cannot differentiate with respect to {unknown}; fields are "
                         f"{[f for f in ModelInputs._fields if f != 'rigid']}")
    return fields


def peak_gradients(inputs: ModelInputs, cfg: StepConfig, fields=GRADIENT_FIELDS,
                   mode="forward") -> jax.Array:
    """d peak / d (fields of ModelInputs) per subject, shape (n, len(fields)),
    in one compiled call at cfg (traceable; simulate_batch(..., gradients=)
    plans and chunks it).

    mode "forward" (default: one JVP per field, memory independent of the
    number of steps) or "reverse" (one backward pass, memory grows with the
    steps); both give the exact derivative of the discrete model.
    """
    if mode not in _GRADIENT_MODES:
        raise ValueError(f"mode '{mode}' must be one of {list(_GRADIENT_MODES)}")
    fields = _gradient_fields(fields)
    theta = jnp.stack([getattr(inputs, f) for f in fields], axis=-1)
    return _batched_gradient(theta, inputs, gradient_config(cfg), fields, mode)


def cast(inputs: ModelInputs, dtype) -> ModelInputs:
    return ModelInputs(*(x if x.dtype == bool else x.astype(dtype)
                         for x in map(jnp.asarray, inputs)))
