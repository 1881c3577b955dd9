"""Batches: the plan of a batch (which step each subject runs at, which
subjects share a compiled scan, how long each scan is), and the two ways to
run one: `run` (traceable: for objectives that JAX differentiates) and
`simulate_batch` (NumPy in and out, chunked over devices, with progress).

    plan(inputs, cfg, ...)             -> Plan       made once, a plain value
    run(plan, inputs, protector)       -> Results    traceable, jit/grad/jvp it
    simulate_batch(inputs, cfg, ...)   -> Results    plans and runs a batch

Every feature (predict, trajectory, sensitivity, sobol, population, floor and
protector design, the rig, fitting and the Bayesian calibration) goes through
`plan` and one of the two runners; the one compiled kernel is
jit(vmap(hipjax.loop.simulate)).

Defaults (time step, smoothing width, Newton iterations) come from the
convergence study in benchmarks/convergence.py; its numbers are in docs/numerics.md.
"""

import dataclasses
import functools
import itertools
import math
import sys
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from hipjax import devices as _devices
from hipjax import loop, options, tissue
from hipjax import protector as _protector
from hipjax.records import ModelInputs, Results, StepConfig

DEFAULT_DT_S = 5e-5
DEFAULT_WIDTH_M = options.WIDTH_M
END_TIME_SAFETY = 1.25
STEP_BUCKET = 256  # n_steps is rounded up to a multiple of this: fewer recompiles
GRADIENT_FIELDS = ("effective_mass_kg", "velocity_m_s", "stiffness_N_per_m",
                   "damping_N_s_per_m", "thickness_m", "floor_stiffness_N_per_m")
# A pad's fields as gradient fields (a row without a pad: derivative 0).
PAD_PREFIX = "protector_"
PAD_GRADIENT_FIELDS = tuple(PAD_PREFIX + f for f in _protector.ProtectorInputs._fields
                            if f != "present")

# The kernel takes dt as an argument (and, where the loop exits early, the
# step count; else None): one compilation per option set and batch shape
# serves every step level and end time (loop.Timed).
_batched = jax.jit(jax.vmap(loop.simulate, in_axes=(0, None, 0, None, None)), static_argnums=1)
# ... with the early exit, the while loop around the batch (loop.simulate_exiting)
_exiting = jax.jit(loop.simulate_exiting, static_argnums=1)
# ... and per subject: the groups of a small traced run merged (`_merged`).
_batched_each = jax.jit(jax.vmap(loop.simulate, in_axes=(0, None, 0, 0, 0)), static_argnums=1)

# Forward mode, 4 fields, 2,048 subjects, relative to the unroll-4 forward pass:
# 28.6x with unroll 4 (XLA fuses the tangent chain across the unrolled steps
# and recomputes it), 14x with 1; 2 and 4 stay slower than 1.
GRADIENT_UNROLL = 1
# Steps per scan iteration of a compliant-floor group without a pad, where
# cfg asks for the default: 3 ran the kernel 4-6 % faster than 4 on the soft
# and firm floors in float64 (0-3 % in float32); rigid-floor and padded
# groups are as fast or faster at 4 (300,000 subjects, AMD EPYC, 2 cores).
COMPLIANT_UNROLL = 3


def gradient_config(cfg: StepConfig, derivative=options.Derivative.FORWARD) -> StepConfig:
    """cfg for a differentiated simulation: no unrolling, and for reverse
    mode a fixed-length scan (reverse-mode AD cannot pass the early exit's
    while loop; forward mode can; the results stop at the same step either
    way)."""
    derivative = options.parse(options.Derivative, derivative, "derivative")
    if derivative == options.Derivative.NONE:
        return cfg
    return cfg._replace(unroll=GRADIENT_UNROLL,
                        fixed_length=derivative == options.Derivative.REVERSE)


def end_times_s(inputs: ModelInputs, protector=None, law=options.SPRING_LAW) -> np.ndarray:
    """Per subject, a time past its maximum compression: END_TIME_SAFETY times
    the time of maximum compression of the undamped linear system with
    gravity, t = (pi - atan(v w / g)) / w, w^2 = k_series / m, with the
    initial (softest) tissue stiffness in series with the floor (and a
    protector's initial stiffness where present, and the series law's
    skeleton). Stiffening and damping both make the real maximum come
    earlier; the safety factor covers the floor's own dynamics, and
    `peak_reached` checks the outcome."""
    k = np.asarray(inputs.stiffness_N_per_m, float)
    k_f = np.asarray(inputs.floor_stiffness_N_per_m, float)
    rigid = np.asarray(inputs.rigid, bool)
    compliance = 1.0 / k + np.where(rigid, 0.0, 1.0 / k_f)
    if options.parse(options.SpringLaw, law, "spring_law") == options.SpringLaw.SERIES:
        compliance = compliance + 1.0 / np.asarray(inputs.skeletal_stiffness_N_per_m, float)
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


def end_time_s(inputs: ModelInputs, protector=None, law=options.SPRING_LAW) -> float:
    """An end time past every subject's maximum compression (end_times_s)."""
    return float(np.max(end_times_s(inputs, protector, law)))


def _n_steps(t_end, dt):
    # t_end / dt to a millionth of a step: an end time of n steps, n * dt,
    # divides back to a rounding above n, which would add a bucket.
    # At least one bucket: an end time far below dt (an effective mass of
    # 1e-30 kg) still runs, and its rows are flagged, as any unresolved row.
    return STEP_BUCKET * max(1, math.ceil(round(t_end / dt, 6) / STEP_BUCKET))


def simulated_end_s(t_end, dt):
    """The time a run given the end time t_end (s) at the step dt simulates:
    t_end rounded up to whole blocks of STEP_BUCKET steps."""
    return _n_steps(float(t_end), float(dt)) * float(dt)


def config(inputs, *, dt=None, t_end=None, scheme=options.SCHEME, newton_iterations=None,
           width_m=DEFAULT_WIDTH_M, spring=options.SPRING_FOR_GRADIENTS,
           spring_law=options.SPRING_LAW, trajectory=False, protector=None,
           contact=options.CONTACT) -> StepConfig:
    """The StepConfig for a batch: dt (default DEFAULT_DT_S), the steps to
    t_end (default end_time_s, rounded up to STEP_BUCKET), and the options
    (hipjax.options; the smooth spring by default, the traceable paths'
    choice; predict and the other result paths pass the exact one). `plan`
    takes the options and dt from it and sets each group's own length."""
    spring = options.parse(options.Spring, spring, "spring")
    dt = DEFAULT_DT_S if dt is None else float(dt)
    if not 0 < dt <= 1e-2:
        raise ValueError(f"dt {dt!r} s is outside the valid range (0, 0.01]")
    if t_end is not None and not float(t_end) > 0:
        raise ValueError(f"t_end {t_end!r} s must be > 0 (the simulated time; None: each "
                         "batch's own bound)")
    if (options.parse(options.Scheme, scheme, "scheme") == options.Scheme.PARTITIONED
            and protector is not None and np.asarray(protector.present).any()):
        raise ValueError("scheme 'partitioned' (the paper's order of the two-mass update) has "
                         "no form for the layered stack: rows with a protector run only the "
                         "monolithic update; give scheme 'monolithic', or leave the pads off")
    t_end = end_time_s(inputs, protector, spring_law) if t_end is None else float(t_end)
    return StepConfig(
        dt=dt, n_steps=_n_steps(t_end, dt), scheme=scheme,
        newton_iterations=newton_iterations,
        width_m=None if spring == options.Spring.EXACT else float(width_m),
        trajectory=trajectory,
        spring_law=spring_law, contact=contact,
        # The stage law's force jumps at d1 and d2: there the compression can
        # dip and recover, and the early-exit test found subjects it changed.
        early_exit=spring_law != options.SpringLaw.STAGE)


def kernel(inputs: ModelInputs, cfg: StepConfig, protector=None) -> Results:
    """One compiled, vmapped call for every subject of one group, all at cfg
    (the two-mass model, or with cfg.layered the stack with `protector`).
    Traceable; `run` calls it once per group of a plan."""
    static, dt, n_steps = _timed(cfg)
    return _call(inputs, static, protector, dt, n_steps)


def _timed(cfg: StepConfig):
    """(cfg with dt and, for a loop that exits early, n_steps set to
    placeholders; dt; n_steps or None): what of cfg the kernels take as
    run-time values (loop.Timed)."""
    if loop.exits_early(cfg):
        return cfg._replace(dt=1.0, n_steps=loop.EXIT_BLOCK), float(cfg.dt), int(cfg.n_steps)
    return cfg._replace(dt=1.0), float(cfg.dt), None


def at_level(cfg: StepConfig, level) -> StepConfig:
    """cfg at step level `level`: dt / 2**level, with 2**level times the steps
    (the same end time); cfg itself at level 0."""
    level = int(level)
    return cfg if level == 0 else cfg._replace(dt=cfg.dt / 2**level,
                                               n_steps=cfg.n_steps * 2**level)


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
# The body's own mode on the tissue, sqrt(k_t / M_h), carries the peak: the
# average-acceleration rule lengthens its period by (w dt)^2 / 12, so w dt <=
# BODY_FREQUENCY_STEPS keeps that below 1e-5 (the trilinear laws stay far
# below it at the default step; a tissue that bottoms out can need more).
BODY_FREQUENCY_STEPS = 0.011
MAX_LEVEL = 10


def step_levels(inputs: ModelInputs, dt: float, protector=None, reach_m=None,
                law=options.SPRING_LAW, tissue_reach_m=None, body_relax=0):
    """(level, resolved) per subject: the subject runs at dt / 2**level, and
    resolved is False where even MAX_LEVEL leaves the floor's fast mode
    unresolved. Rigid floors have no floor mode: level 0.

    With a protector (rows where it is present) the same two limits apply to
    the pad's own mode, of rate (c + c_p) / m_p and frequency
    sqrt((stage3 K + k_p,max) / m_p), and the floor's mode is loaded by the
    pad, at rate (c_p + C_f) / M_f and frequency sqrt((K_f + k_p,max) / M_f);
    k_p,max is the pad law's largest tangent (hipjax.protector.stiffest_N_per_m)
    up to a compression of reach_m per row (default: the largest it can reach;
    simulate_batch passes the compression a first pass reached, with a margin).
    The tissue's largest tangent is its law's up to a compression of
    tissue_reach_m (tissue.stiffest_N_per_m; default: the largest it can
    reach), and the body's own mode on it, sqrt(k_max / M_h), is held to
    BODY_FREQUENCY_STEPS (body_relax levels coarser: a calibration's budget)."""
    return _levels(step_need(inputs, dt, protector, reach_m, law, tissue_reach_m, body_relax))


def _levels(need):
    with np.errstate(divide="ignore"):
        level = np.ceil(np.log2(np.maximum(need, 1e-300)))
    level = np.clip(level, 0, MAX_LEVEL).astype(int)
    return level, need <= 2.0**level


def step_need(inputs: ModelInputs, dt: float, protector=None, reach_m=None,
              law=options.SPRING_LAW, tissue_reach_m=None, body_relax=0) -> np.ndarray:
    """The step refinement each subject needs (step_levels' level is
    ceil(log2(need)), clipped to 0..MAX_LEVEL; plan(need=) takes it), the
    body's own mode body_relax levels coarser than BODY_FREQUENCY_STEPS."""
    rigid = np.asarray(inputs.rigid, bool)
    m_f = np.asarray(inputs.floor_mass_kg, float)
    k_f = np.asarray(inputs.floor_stiffness_N_per_m, float)
    c_f = 2.0 * np.asarray(inputs.floor_damping_ratio, float) * np.sqrt(k_f * m_f)
    k_max = tissue.stiffest_N_per_m(inputs, law, tissue_reach_m)
    rate = (np.asarray(inputs.damping_N_s_per_m, float) + c_f) / m_f
    omega = np.sqrt((k_f + k_max) / m_f)
    need = np.where(rigid, 0.0, np.maximum(rate * dt / FAST_RATE_STEPS,
                                           omega * dt / FAST_FREQUENCY_STEPS))
    body = np.sqrt(k_max / np.asarray(inputs.effective_mass_kg, float)) * dt
    need = np.maximum(need, body / (BODY_FREQUENCY_STEPS * 2.0**int(body_relax)))
    if protector is not None:
        need = np.where(np.asarray(protector.present, bool),
                        _pad_need(inputs, protector, dt, rigid, m_f, k_f, c_f, k_max,
                                  reach_m),
                        need)
    return need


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


@dataclasses.dataclass(frozen=True, eq=False)
class Plan:
    """How a batch runs, made once by `plan`: a plain value (compared by
    identity, so it can close over or be a static argument of a jitted
    function).

    groups: Group per compiled scan shape (indices into the batch, StepConfig).
    level, resolved: per subject, its step level (it runs at dt / 2**level)
        and whether that step resolves its floor's (and pad's) fast mode.
    end_s: per subject, the end time it is planned for (its scan runs at
        least that long).
    dt: the batch's largest step; derivative and record: as planned for.
    """

    groups: tuple
    level: np.ndarray
    resolved: np.ndarray
    end_s: np.ndarray
    dt: float
    derivative: options.Derivative
    record: options.Record

    @property
    def n(self):
        return int(self.level.size)

    @property
    def time_step_s(self):
        return self.dt / 2.0 ** self.level


def repeated(plan: Plan, copies: int) -> Plan:
    """plan for `copies` copies of its batch one after another (subject i of
    copy c at c * plan.n + i), each in the group, at the step and to the end
    time it has in plan: a batch of batches (a sampler's vectorised chains)
    as one batch, one loop per group instead of a loop under vmap."""
    copies = int(copies)
    if copies < 1:
        raise ValueError(f"copies {copies} must be at least 1")
    if copies == 1:
        return plan
    offsets = plan.n * np.arange(copies)
    return dataclasses.replace(
        plan,
        groups=tuple(g._replace(index=(offsets[:, None] + g.index[None, :]).ravel())
                     for g in plan.groups),
        level=np.tile(plan.level, copies), resolved=np.tile(plan.resolved, copies),
        end_s=np.tile(plan.end_s, copies))


# The budget every plan is held to before anything runs (docs/limits.md): no
# subject may need more than MAX_STEPS_PER_SUBJECT time steps (1e7: a tenth of
# a second of compute each, 500 s of impact at the default step), and no
# recorded trajectory more than MAX_TRAJECTORY_BYTES. What would exceed it is
# refused with a BudgetError that names the row and the input behind it.
MAX_STEPS_PER_SUBJECT = 10_000_000
MAX_TRAJECTORY_BYTES = 2 * 1024**3


class BudgetError(ValueError):
    """A run that would exceed the budget, refused before it starts."""


def _check_budget(inputs, protector, level, end, bounds, dt, trajectory, law):
    # each row by its own bound (a batch runs to its latest, but the early
    # exit stops the others; a fixed-length group is split by length)
    steps = np.ceil(np.minimum(bounds, end) / dt) * 2.0**level
    worst = int(np.argmax(steps))
    if steps[worst] > MAX_STEPS_PER_SUBJECT:
        raise BudgetError(f"row {worst + 1} would need {steps[worst]:.3g} time steps "
                          f"(the budget is {MAX_STEPS_PER_SUBJECT:.0e} per subject): "
                          + _driver(inputs, protector, worst, level[worst],
                                    min(bounds[worst], end[worst]), dt, law))
    if trajectory:
        size = float(np.sum(np.ceil(end / dt) + 1)) * 6 * 8
        if size > MAX_TRAJECTORY_BYTES:
            raise BudgetError(f"the trajectories of {end.size:,} subjects would take "
                              f"{size / 1024**3:.1f} GiB (the budget is "
                              f"{MAX_TRAJECTORY_BYTES / 1024**3:.0f} GiB): ask for the "
                              "curves of fewer subjects")


def _driver(inputs, protector, i, level, end, dt, law):
    """Why row i needs so many steps, and the input value that would fit."""
    row = jax.tree.map(lambda x: np.asarray(x)[[i]], inputs)
    if level > 0 and 2.0**level * end / dt > MAX_STEPS_PER_SUBJECT:
        pad = protector is not None and bool(np.asarray(protector.present)[i])
        what = ("its protector's mass and stiffness" if pad else
                "a floor this light (floor_thickness_m x floor_density_kg_per_m3 x "
                "floor_contact_area_m2) under this tissue's stiffness and damping")
        return (f"{what} give a mode that needs time steps of {dt / 2.0**level:.2g} s; use a "
                "heavier floor (or pad) or a softer, less damped tissue")
    if dt < DEFAULT_DT_S and end * 2.0**level / DEFAULT_DT_S <= MAX_STEPS_PER_SUBJECT:
        return (f"the time step dt = {dt:.3g} s over an impact of about {end:.3g} s; the "
                f"smallest dt that fits is about {end * 2.0**level / MAX_STEPS_PER_SUBJECT:.3g} "
                f"s (the default is {DEFAULT_DT_S:g} s)")
    k = float(row.stiffness_N_per_m[0])
    m = float(row.effective_mass_kg[0])
    parts = {"tissue_stiffness_N_per_m": k}
    if not bool(row.rigid[0]):
        parts["floor_stiffness_N_per_m"] = float(row.floor_stiffness_N_per_m[0])
    if protector is not None and bool(np.asarray(protector.present)[i]):
        parts["protector_stiffness_N_per_m"] = float(np.asarray(protector.stiffness_N_per_m)[i])
    softest = min(parts, key=parts.get)
    # The end-time bound scales as 1 / w, w^2 = k / m: the stiffness at which
    # it fits the budget (at the default step, with the other springs kept).
    factor = (end * 2.0**level / dt / MAX_STEPS_PER_SUBJECT) ** 2
    return (f"its {softest} ({parts[softest]:.3g}) against an effective mass of {m:.3g} kg makes "
            f"the impact last about {end:.3g} s; the smallest {softest} that fits is about "
            f"{parts[softest] * factor:.3g}")


# Reverse-mode scans (fixed length) cost per step about
# SCAN_STEP_COST subjects' worth plus one per subject (benchmarks/bayes.py:
# 5 us a step plus 1.3 us a subject), so subjects are split by scan length
# into at most LENGTH_GROUPS scans where that is cheaper.
SCAN_STEP_COST = 4.0
LENGTH_GROUPS = 3


def plan(inputs: ModelInputs, cfg: StepConfig, *, protector=None,
         derivative=options.Derivative.NONE, record=None, cover=(), reach_m=None,
         tissue_reach_m=None, relax=0, body_relax=0, levels=None, t_end=None,
         need=None) -> Plan:
    """The Plan of a batch: every subject's step and scan, once.

    Main arguments:
        inputs: ModelInputs, one row per subject (concrete values).
        cfg: the batch's StepConfig (`config`): its dt and options.

    Other arguments (keyword only):
        protector: ProtectorInputs per row (rows where `present` is False
            have none), or None.
        derivative: "none", "forward" or "reverse" (hipjax.options.Derivative):
            how `run`'s results will be differentiated.
        record: "peaks" or "trajectory" (default: cfg.trajectory's).
        cover: more (inputs, protector) pairs of the same rows that the plan
            must also hold for: each subject runs at the finest step and to
            the longest end any of them needs (a fit's parameter range, a
            design's bounds).
        reach_m, tissue_reach_m: the pad's and the tissue's compressions up
            to which their stiffening is resolved (step_levels; default: the
            largest they can reach).
        relax: run every row this many levels coarser than step_levels asks
            (light floors' fast modes and the body's alike: a calibration's
            accuracy budget; 0 for results).
        body_relax: resolve the body's own mode on its tissue this many
            levels coarser still than BODY_FREQUENCY_STEPS (with relax, a
            period error of (w dt)^2 / 12 <= 1e-5 * 4^(relax + body_relax));
            0 for results.
        levels: the step level of every row, as an earlier run chose it
            (`levels_of` its time_step_s), instead of step_levels: so that
            the derivatives of a run are taken at its own steps.
        t_end: one end time for every subject, in s (default: cfg's end,
            or the cover's latest end_times_s bound if later; in reverse mode
            each subject's own bound, over inputs and cover).
        need: every row's step refinement as `step_need` computed it for
            these inputs, protector, reaches and body_relax (no cover), so
            that it is not computed again.

    The groups (no grouping changes any subject's result, tested bit for bit):
    - by time step: a subject whose floor's fast mode cfg.dt does not resolve
      runs at dt / 2^level;
    - rows with a protector apart, through the layered stack;
    - rigid-floor subjects apart, with a step that leaves the floor out
      (continuous laws only: under the stage law's force jumps the shorter
      step differs in the last bit);
    - one scan per group to the batch's end, its subjects sorted by their
      end-time bound (with the early exit a chunk runs until its slowest
      subject has unloaded); for reverse mode (fixed-length scans, where
      every step costs) split by length where that is cheaper (at most
      LENGTH_GROUPS), each part to its own latest bound: a subject that has
      not peaked by its own bound may then differ, and `peak_reached` says so;
    - every trajectory to one common end time, so that the curves share a
      time axis.
    """
    derivative = options.parse(options.Derivative, derivative, "derivative")
    record = options.parse(options.Record, record or (
        options.Record.TRAJECTORY if cfg.trajectory else options.Record.PEAKS), "record")
    inputs = ModelInputs(*(np.asarray(x) for x in inputs))
    n = inputs.effective_mass_kg.shape[0]
    cases = [(inputs, protector)] + [(ModelInputs(*(np.asarray(x) for x in i)), pp)
                                     for i, pp in cover]
    if need is None:
        need = np.max([step_need(i, cfg.dt, pp, reach_m, cfg.spring_law, tissue_reach_m,
                                 body_relax) for i, pp in cases], axis=0)
    elif cover:
        raise ValueError("plan: need= is the rows' own refinement; it cannot hold for a cover")
    level = _levels(need)[0]
    if levels is not None:
        level = np.broadcast_to(np.asarray(levels, int), (n,)).copy()
    resolved = need <= 2.0**level
    level = np.clip(level - int(relax), 0, None)
    trajectory = record == options.Record.TRAJECTORY
    with np.errstate(over="ignore", invalid="ignore"):
        bounds = np.max([end_times_s(i, pp, cfg.spring_law) for i, pp in cases], axis=0)
    if t_end is not None:
        end = np.full(n, float(t_end))
    elif derivative == options.Derivative.REVERSE and not trajectory:
        end = bounds
    else:
        # cfg's end (config sets it from the inputs' bounds), or the cover's
        # latest bound where that is later
        later = max((float(end_times_s(i, pp, cfg.spring_law).max()) for i, pp in cases[1:]),
                    default=0.0)
        end = np.full(n, max(cfg.n_steps * cfg.dt, later))
    _check_budget(inputs, protector, level, end, bounds, cfg.dt, trajectory, cfg.spring_law)
    base = gradient_config(cfg._replace(trajectory=trajectory), derivative)
    continuous = cfg.spring_law != options.SpringLaw.STAGE
    layered = np.zeros(n, bool) if protector is None else np.asarray(protector.present, bool)
    rigid = np.asarray(inputs.rigid, bool) & continuous
    groups = []
    for key in sorted(set(zip(level.tolist(), layered.tolist(), rigid.tolist()))):
        lv, pad, on_rigid = key
        at = np.flatnonzero((level == lv) & (layered == pad) & (rigid == on_rigid))
        # by each subject's own bound (its end time in reverse mode), so that
        # a chunk's early exit waits on subjects of about its own length
        at = at[_sorted_by(bounds[at])]
        group_cfg = at_level(base, lv)._replace(layered=pad, rigid_floor=on_rigid)
        if not pad and not on_rigid and base.unroll == StepConfig._field_defaults["unroll"]:
            group_cfg = group_cfg._replace(unroll=COMPLIANT_UNROLL)
        if derivative != options.Derivative.REVERSE or trajectory:
            # Every group runs to the batch's latest end (with the early exit,
            # which decides when a subject stops; a subject that has not
            # unloaded by its own bound keeps going, as in one plain batch).
            parts, ends = [at], [end.max()]
        else:
            parts = _by_length(at, end, group_cfg.dt)
            ends = [end[part].max() for part in parts]
        for part, t in zip(parts, ends):
            steps = _n_steps(float(t), cfg.dt) * 2**lv
            groups.append(Group(part, group_cfg._replace(n_steps=steps)))
    return Plan(tuple(groups), level, resolved, end, cfg.dt, derivative, record)


def _sorted_by(values):
    """A stable argsort of `values` by 16-bit keys (a radix sort, 10x faster
    than a float sort at 1e6 rows): ties within 1/65535 of their range keep
    their order, far finer than a chunk's early exit (blocks of
    loop.EXIT_BLOCK steps) can tell apart. No order changes any result."""
    values = np.asarray(values, float)
    lo, hi = (values.min(), values.max()) if values.size else (0.0, 0.0)
    if not (np.isfinite(lo) and np.isfinite(hi)) or hi <= lo:
        return np.argsort(values, kind="stable")
    keys = ((values - lo) * (65535.0 / (hi - lo))).astype(np.uint16)
    return np.argsort(keys, kind="stable")


def within(inputs: ModelInputs, factor, protector=None):
    """The `cover` of a plan that holds for stiffness and damping anywhere
    within `factor` of theirs (the series law's skeleton's too): the
    stiffest and most damped corner (the finest step) and the softest (the
    latest end)."""
    def scaled(f):
        return inputs._replace(stiffness_N_per_m=inputs.stiffness_N_per_m * f,
                               damping_N_s_per_m=inputs.damping_N_s_per_m * f,
                               skeletal_stiffness_N_per_m=inputs.skeletal_stiffness_N_per_m * f)
    return ((scaled(float(factor)), protector), (scaled(1.0 / float(factor)), protector))


def _by_length(at, end, dt):
    """`at` (sorted by end time) split into at most LENGTH_GROUPS consecutive
    parts, the split minimising sum(steps * (SCAN_STEP_COST + subjects))."""
    if at.size < 2:
        return [at]

    def cost(parts):
        return sum(math.ceil(end[p].max() / dt) * (SCAN_STEP_COST + p.size) for p in parts)

    # Cut candidates where the step count changes (at most 64 of them).
    steps = np.ceil(end[at] / dt / STEP_BUCKET)
    edges = np.flatnonzero(np.diff(steps)) + 1
    if edges.size > 64:
        edges = edges[np.linspace(0, edges.size - 1, 64).astype(int)]
    cuts = [c for k in range(LENGTH_GROUPS)
            for c in itertools.combinations(edges.tolist(), k)]
    return min((np.split(at, list(c)) for c in cuts), key=cost)


def _take(tree, index):
    return None if tree is None else jax.tree.map(lambda x: x[index], tree)


# A traced run of at most MERGE_UP_TO subjects (a calibration's, a fit's or a
# small design's objective) runs the groups of one option set as one vmapped
# call, each subject at its own dt and step count: the program then holds one
# copy of the loop per option set instead of one per step level. Loops that
# exit early: under vmap the merged loop runs until its slowest subject has
# unloaded and holds the others where they stopped. Fixed-length scans
# (reverse mode): the merged scan runs the longest group's steps, each
# subject's results frozen after its own (loop.Timed's limit); merged only
# where that costs at most MERGE_COST times the steps of the separate scans
# (sum of steps * (SCAN_STEP_COST + subjects)). No subject's result changes
# beyond rounding (tests/test_studies.py). The calibration's MAP fit (21
# subjects, 6 groups -> 2): compile 13.3 s -> 5.5 s for its Jacobian.
MERGE_UP_TO = 64
MERGE_COST = 1.5


def _merged(plan, dtype):
    """plan's groups as (index, static cfg, dt, n_steps) kernel calls: dt and
    n_steps scalars (or n_steps None: a static-length scan), or per-subject
    arrays for merged groups."""
    calls = [(g.index,) + _timed(g.cfg) for g in plan.groups]
    if plan.n > MERGE_UP_TO or len(calls) < 2 or np.dtype(dtype) != np.float64:
        return calls
    keyed, out = {}, []
    for g, call in zip(plan.groups, calls):
        static = call[1]
        if call[3] is not None:
            key = ("exit", static)
        elif (g.cfg.fixed_length and not g.cfg.trajectory and g.cfg.early_exit
              and g.cfg.n_steps % loop.EXIT_BLOCK == 0):
            key = ("fixed", static._replace(n_steps=loop.EXIT_BLOCK))
        else:
            out.append(call)
            continue
        keyed.setdefault(key, []).append((call, int(g.cfg.n_steps)))
    for (kind, static), parts in keyed.items():
        longest = max(n for _, n in parts)
        size = sum(c[0].size for c, _ in parts)
        separate = sum(n * (SCAN_STEP_COST + c[0].size) for c, n in parts)
        if len(parts) == 1 or (kind == "fixed" and
                               longest * (SCAN_STEP_COST + size) > MERGE_COST * separate):
            out += [c for c, _ in parts]
            continue
        out.append((np.concatenate([c[0] for c, _ in parts]),
                    static._replace(n_steps=longest) if kind == "fixed" else static,
                    np.concatenate([np.full(c[0].size, c[2]) for c, _ in parts]),
                    np.concatenate([np.full(c[0].size, n) for c, n in parts])))
    return out


def _call(inputs, static, pads, dt, n_steps):
    pads = pads if static.layered else None
    if n_steps is not None and loop.exits_early(static):
        return _exiting(inputs, static, pads, dt if np.ndim(dt) == 0 else jnp.asarray(dt),
                        n_steps if np.ndim(n_steps) == 0 else jnp.asarray(n_steps))
    if np.ndim(dt) == 0:
        return _batched(inputs, static, pads, dt, n_steps)
    return _batched_each(inputs, static, pads, jnp.asarray(dt), jnp.asarray(n_steps))


def run(plan: Plan, inputs: ModelInputs, protector=None) -> Results:
    """Every group of `plan` through the kernel, the results in the order of
    `inputs`. Traceable: inputs and protector may be JAX values (a fit's or a
    design's parameters), differentiated as the plan's `derivative` says.
    Trajectories come at the batch's time step (finer groups strided)."""
    if protector is not None and not any(g.cfg.layered for g in plan.groups):
        protector = None
    if len(plan.groups) == 1:
        return _strided(kernel(inputs, plan.groups[0].cfg, protector), plan, plan.groups[0].cfg.dt)
    calls = _merged(plan, jnp.result_type(inputs.effective_mass_kg))
    parts = [_strided(_call(_take(inputs, index), static, _take(protector, index), dt, n_steps),
                      plan, dt) for index, static, dt, n_steps in calls]
    order = np.concatenate([c[0] for c in calls])
    back = np.empty_like(order)
    back[order] = np.arange(order.size)
    return jax.tree.map(lambda *xs: jnp.concatenate(xs)[back], *parts)


def _strided(res, plan, dt):
    """A finer group's curves at the batch's time grid (rectangular output)."""
    if res.trajectory is None:
        return res
    stride = round(plan.dt / float(dt))
    if stride == 1:
        return res
    return res._replace(trajectory={k: v[..., ::stride] for k, v in res.trajectory.items()})


def run_gradients(plan: Plan, inputs: ModelInputs, fields, protector=None) -> jax.Array:
    """d peak / d (fields of ModelInputs) per subject, shape (n, len(fields)),
    through `run`'s groups (traceable). The plan's derivative must be
    forward or reverse: one jacfwd or grad per subject."""
    fields = _gradient_fields(fields)
    if plan.derivative == options.Derivative.NONE:
        raise ValueError("plan a gradient run with derivative='forward' or 'reverse'")
    mode = plan.derivative.value
    theta = _theta(fields, inputs, protector)
    if len(plan.groups) == 1:
        return _batched_gradient(theta, inputs, protector, plan.groups[0].cfg, fields, mode)
    parts = [_batched_gradient(theta[g.index], _take(inputs, g.index),
                               _take(protector, g.index) if g.cfg.layered else None,
                               g.cfg, fields, mode) for g in plan.groups]
    order = np.concatenate([g.index for g in plan.groups])
    back = np.empty_like(order)
    back[order] = np.arange(order.size)
    return jnp.concatenate(parts)[back]


def _peak_of(theta, p, pp, cfg, fields, dt, n_steps):
    p = p._replace(**{name: theta[i] for i, name in enumerate(fields)
                      if not name.startswith(PAD_PREFIX)})
    if pp is not None:
        pp = pp._replace(**{name.removeprefix(PAD_PREFIX): theta[i]
                            for i, name in enumerate(fields) if name.startswith(PAD_PREFIX)})
    return loop.simulate(p, cfg, pp, dt, n_steps).peak_force_N


def _theta(fields, p, pp):
    """The differentiated values, one column per field: a pad's field from
    pp (zeros where the rows have no pad: their derivative is 0)."""
    def value(name):
        if not name.startswith(PAD_PREFIX):
            return jnp.asarray(getattr(p, name))
        if pp is None:
            return jnp.zeros(jnp.shape(p.velocity_m_s), jnp.result_type(p.velocity_m_s))
        return jnp.asarray(getattr(pp, name.removeprefix(PAD_PREFIX)), p.velocity_m_s.dtype)
    return jnp.stack([value(f) for f in fields], axis=-1)


_GRADIENT_MODES = {
    # forward mode: one tangent per field, memory independent of the step count
    "forward": jax.jacfwd,
    # reverse mode: the scan stores its carry at every step
    "reverse": jax.grad,
}


def _batched_gradient(theta, p, pp, cfg, fields, mode):
    static, dt, n_steps = _timed(cfg)
    return _batched_gradient_timed(theta, p, pp if cfg.layered else None, static, fields,
                                   mode, dt, n_steps)


@functools.partial(jax.jit, static_argnums=(3, 4, 5))
def _batched_gradient_timed(theta, p, pp, cfg, fields, mode, dt, n_steps):
    per_subject = _GRADIENT_MODES[mode](_peak_of)
    return jax.vmap(per_subject, in_axes=(0, 0, 0, None, None, None, None))(
        theta, p, pp, cfg, fields, dt, n_steps)


def simulate_batch(inputs: ModelInputs, cfg: StepConfig, *, protector=None, gradients=(),
                   mode="forward", chunk_size=None, devices=None, progress=None,
                   t_end=None) -> Results:
    """Results of every subject of a batch, planned (`plan`) and run chunk by
    chunk over all local devices (hipjax.devices.map_chunked).

    Main arguments:
        inputs: ModelInputs with one row per subject (any number of subjects).
        cfg: the batch's StepConfig (`config`); cfg.trajectory records curves.

    Other arguments (keyword only):
        protector: hipjax.protector.ProtectorInputs, one row per subject (rows
            where `present` is False have none), or None: no protector at all.
            Rows with a protector run through the layered stack (hipjax.stack).
        gradients: ModelInputs field names; d peak / d field per subject comes
            back in `Results.gradients`, shape (n, len(gradients)).
        mode: "forward" (default: memory independent of the step count) or
            "reverse" autodiff for the gradients.
        chunk_size, devices, progress: how the groups are run
            (hipjax.devices.map_chunked: cache-sized chunks over all local
            devices; progress None shows it on a terminal only).
        t_end: one end time for all (default: cfg's, cfg.n_steps * cfg.dt).

    Returns:
        Results of numpy arrays, in the order of `inputs`, with time_step_s
        and step_resolved per subject.
    """
    if mode not in _GRADIENT_MODES:
        raise ValueError(f"mode '{mode}' must be one of {list(_GRADIENT_MODES)}")
    inputs = ModelInputs(*(np.asarray(x) for x in inputs))
    protector = _as_protector(protector, inputs)
    if protector is not None and not protector.present.any():
        protector = None

    def run_plan(p, sub, pads, quiet=False):
        return _run_groups(p.groups, lambda chunk, g: kernel(chunk[0], g.cfg, chunk[1]),
                           inputs=sub, protector=pads, chunk_size=chunk_size,
                           devices=devices, progress=False if quiet else progress, dt=p.dt)

    if protector is None and not tissue.bottoms_out(cfg.spring_law):
        batch_plan = plan(inputs, cfg, t_end=t_end)
        res = run_plan(batch_plan, inputs, None)
    else:
        res, batch_plan = _planned_for_reach(inputs, protector, cfg, t_end, run_plan,
                                             progress=progress)
    res = res._replace(time_step_s=batch_plan.time_step_s, step_resolved=batch_plan.resolved)
    if gradients:
        res = res._replace(gradients=batch_gradients(
            inputs, cfg, gradients, protector=protector, levels=batch_plan.level, mode=mode,
            chunk_size=chunk_size, devices=devices, progress=progress, t_end=t_end))
    return res


# A pad's law stiffens without bound near its crush depth, and a tissue that
# bottoms out near its thickness; planning every row for the stiffest tangent
# either law can reach costs up to 16x the steps. simulate_batch first runs
# the rows with a pad without it, at 2**PREPASS_COARSER times the step (a
# tenth of the cost of one padded pass): the pad is planned for its tangent
# up to REACH_MARGIN times the compression at which its law carries that
# unpadded peak (at least FIRST_REACH of its crush depth), a tissue that
# bottoms out up to REACH_MARGIN times the compression it reached (at least
# its bottoming onset; rows without a pad start from the onset). Then it
# reruns, at the step their reached compressions (plus REACH_MARGIN) need,
# the rows whose reached compressions ask for a finer step; until none does.
# Every row's step then resolves the modes of its pad and tissue up to
# REACH_MARGIN times the compressions it reached (a compression a resolved
# step gets right to 1e-5; at margins of 1.02, 1.1 and 1.25 the worst of
# benchmarks/protector_accuracy.py's rows against SciPy was the same,
# 2.6e-5 and 2.8e-4, and the mean step count 2.2, 2.4 and 2.9 times the
# default's; at 1.05 one row of tests/test_protector.py's went from 5.9e-6 to
# 2.4e-5, at 1.1 none moved). The first guess only decides how often a row
# runs: on a standing-fall cohort under a catalogue pad no row ran twice,
# against 980 of 2,000 from FIRST_REACH alone.
FIRST_REACH = 0.5
REACH_MARGIN = 1.1
PREPASS_COARSER = 2


def pad_reach_m(res: Results, protector):
    """The compression up to which a pad's tangent is resolved: REACH_MARGIN
    times what it reached."""
    if protector is None:
        return None
    return REACH_MARGIN * np.asarray(res.max_protector_compression_m, float)


def levels_of(time_step_s, dt) -> np.ndarray:
    """The step level of each row that ran at time_step_s (a Results'
    time_step_s) in a batch of step dt: time_step_s = dt / 2**level."""
    return np.round(np.log2(float(dt) / np.asarray(time_step_s, float))).astype(int)


def step_change(inputs: ModelInputs, cfg: StepConfig, res: Results, rows, *, protector=None,
                t_end=None) -> np.ndarray:
    """|peak at half the step / peak - 1| for `rows` (indices) of a batch
    that simulate_batch ran as `res`: where no step the plan may take
    resolves a light floor's fast mode (step_resolved False), the size of
    the time step's effect on the peak, for the flag that reports it. It
    estimates the error's order, not a bound (for a second-order step that
    has begun to converge, 3/4 of the error). Half the step, not twice it:
    at twice the finest step the unresolved mode can move the peak by far
    more than the error of the run reported (a 1 um, 1e9 N/m floor: 16 %
    at twice the step, 1e-6 at half, the run 3.6e-6 from one at an eighth).
    NaN where half the step would exceed the run budget (BudgetError)."""
    rows = np.asarray(rows, int)
    sub = ModelInputs(*(np.asarray(x)[rows] for x in inputs))
    pads = _as_protector(protector, inputs)
    pads = None if pads is None else _protector.ProtectorInputs(
        *(np.asarray(x)[rows] for x in pads))
    # each row's own level, counted from half the base step
    level = levels_of(np.asarray(res.time_step_s)[rows], cfg.dt)
    half = cfg._replace(trajectory=False, dt=0.5 * cfg.dt, n_steps=2 * cfg.n_steps)
    try:
        finer_plan = plan(sub, half, protector=pads, levels=level, t_end=t_end)
    except BudgetError:
        return np.full(rows.size, np.nan)  # past the run budget: not measured
    finer = _run_groups(finer_plan.groups,
                        lambda chunk, g: kernel(chunk[0], g.cfg, chunk[1]), inputs=sub,
                        protector=pads, chunk_size=None, devices=None, progress=False)
    ran = np.asarray(res.peak_force_N, float)[rows]
    return np.abs(np.asarray(finer.peak_force_N, float) / ran - 1)


def _planned_for_reach(inputs, protector, cfg, t_end, run_plan, progress=None):
    """(results, the plan they ran at) for rows planned by the compressions
    their pads and tissues reach (see FIRST_REACH)."""
    show = _devices.shows_progress(progress)
    n = inputs.effective_mass_kg.shape[0]
    pad, flesh = None, None
    if tissue.bottoms_out(cfg.spring_law):
        flesh = np.asarray(inputs.densification_onset, float) * np.asarray(inputs.thickness_m,
                                                                           float)
    if protector is not None:
        pad = np.where(protector.present,
                       FIRST_REACH * np.asarray(_protector.crush_depth_m(protector), float), 0.0)
        # the guess from the rows with a pad, run without it (fmax passes
        # over a NaN in it)
        padded = np.flatnonzero(protector.present)
        first = _prepass(ModelInputs(*(x[padded] for x in inputs)), cfg, t_end, run_plan)
        guess = _protector.compression_at(
            first.peak_force_N, _protector.ProtectorInputs(*(x[padded] for x in protector)))
        pad[padded] = np.fmax(pad[padded], REACH_MARGIN * np.asarray(guess, float))
        if flesh is not None:
            flesh[padded] = np.fmax(flesh[padded],
                                    REACH_MARGIN * np.asarray(first.max_compression_m, float))

    def reaches(rows):
        return dict(reach_m=None if pad is None else pad[rows],
                    tissue_reach_m=None if flesh is None else flesh[rows])

    rows = np.arange(n)
    need = step_need(inputs, cfg.dt, protector, law=cfg.spring_law, **reaches(rows))
    res = None
    while rows.size:
        if res is not None and show:
            print(f"{rows.size:,} rows again at a finer step (their pad or tissue compressed "
                  "further than the step was planned for)", file=sys.stderr, flush=True)
        sub, sub_pads = _take(inputs, rows), _take(protector, rows)
        part_plan = plan(sub, cfg, protector=sub_pads, t_end=t_end, need=need[rows],
                         **reaches(rows))
        part = run_plan(part_plan, sub, sub_pads)
        res = part if res is None else jax.tree.map(_put(rows), res, part)
        old = part_plan.level  # step_levels at the same reaches
        grown = np.zeros(rows.size, bool)
        if pad is not None:
            reached = np.maximum(pad[rows], REACH_MARGIN * part.max_protector_compression_m)
            grown |= reached > pad[rows]
            pad[rows] = reached
        if flesh is not None:
            reached = np.maximum(flesh[rows], REACH_MARGIN * part.max_compression_m)
            grown |= reached > flesh[rows]
            flesh[rows] = reached
        # the need again where a reach grew (elsewhere it is the one just run)
        again = rows[grown]
        if again.size:
            sub, sub_pads = _take(inputs, again), _take(protector, again)
            need[again] = step_need(sub, cfg.dt, sub_pads, law=cfg.spring_law,
                                    **reaches(again))
        rows = rows[_levels(need[rows])[0] > old]
    return res, plan(inputs, cfg, protector=protector, t_end=t_end, need=need,
                     **reaches(np.arange(n)))


def _prepass(inputs, cfg, t_end, run_plan):
    """Every row without its pad at 2**PREPASS_COARSER times cfg's step (its
    light floors as much coarser than they need): for a first guess of the
    compressions, not for results."""
    coarse = cfg._replace(dt=cfg.dt * 2**PREPASS_COARSER,
                          n_steps=max(cfg.n_steps // 2**PREPASS_COARSER, loop.EXIT_BLOCK),
                          trajectory=False)
    if t_end is None:
        t_end = cfg.n_steps * cfg.dt
    # quiet: its progress line would read as a second run of the same rows
    return run_plan(plan(inputs, coarse, relax=PREPASS_COARSER, t_end=t_end), inputs, None,
                    quiet=True)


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
    # the pad's numbers in the subjects' dtype (float32 is an opt-in for the
    # whole run; mixed, the pad's compression guess would fail on the types)
    real = np.asarray(inputs.effective_mass_kg).dtype
    protector = _protector.ProtectorInputs(*(
        x if x.dtype == bool else x.astype(real, copy=False) for x in map(np.asarray, protector)))
    n = inputs.effective_mass_kg.shape[0]
    if protector.present.shape != (n,):
        raise ValueError(f"protector has {protector.present.shape} rows; the batch has {n}")
    return protector


def batch_gradients(inputs: ModelInputs, cfg: StepConfig, fields=GRADIENT_FIELDS, *,
                    protector=None, levels=None, mode="forward", chunk_size=None,
                    devices=None, progress=None, t_end=None) -> np.ndarray:
    """d peak / d (fields of ModelInputs) per subject, shape (n, len(fields)),
    planned and chunked like simulate_batch (which calls it for `gradients=`).
    levels: the rows' step levels in the forward run (`levels_of` its
    time_step_s), so that each derivative is taken at its peak's step;
    without them, step_levels' (for a pad, at its stiffest)."""
    if mode not in _GRADIENT_MODES:
        raise ValueError(f"mode '{mode}' must be one of {list(_GRADIENT_MODES)}")
    fields = _gradient_fields(fields)
    inputs = ModelInputs(*(np.asarray(x) for x in inputs))
    protector = _as_protector(protector, inputs)
    if protector is not None and not protector.present.any():
        protector = None
    grad_plan = plan(inputs, cfg._replace(trajectory=False), protector=protector,
                     derivative=mode, levels=levels, t_end=t_end)

    def grad(chunk, group):
        p, pp = chunk
        return _batched_gradient(_theta(fields, p, pp), p, pp, group.cfg, fields, mode)

    return _run_groups(grad_plan.groups, grad, inputs=inputs, protector=protector,
                       chunk_size=chunk_size, devices=devices, progress=progress)


def _run_groups(groups, fn, *, inputs, protector=None, chunk_size, devices, progress,
                dt=None):
    """fn((inputs, protector) of a chunk, group) over every group through
    hipjax.devices.map_chunked; the results back in the order of `inputs`.
    Trajectories of finer groups come strided to the step dt."""
    parts, index = [], []
    total, done = sum(g.index.size for g in groups), 0
    for group in groups:
        sub = (_take(inputs, group.index),
               _take(protector, group.index) if group.cfg.layered else None)
        out = _devices.map_chunked(lambda chunk, g=group: fn(chunk, g), sub,
                                   chunk_size=chunk_size, devices=devices, progress=progress,
                                   count=(done, total))
        done += group.index.size
        stride = 1 if dt is None else round(dt / group.cfg.dt)
        if isinstance(out, Results) and out.trajectory is not None and stride > 1:
            out = out._replace(trajectory={k: v[:, ::stride] for k, v in out.trajectory.items()})
        parts.append(out)
        index.append(group.index)
    n = sum(i.size for i in index)

    def placed(*xs):
        # each group's rows written to their places: one pass, no concatenation
        out = np.empty((n,) + xs[0].shape[1:], xs[0].dtype)
        for x, at in zip(xs, index):
            out[at] = x
        return out
    return jax.tree.map(placed, *parts)


def _gradient_fields(fields):
    fields = tuple(fields)
    known = [f for f in ModelInputs._fields if f != "rigid"] + list(PAD_GRADIENT_FIELDS)
    unknown = [f for f in fields if f not in known]
    if unknown:
        raise ValueError(f"cannot differentiate with respect to {unknown}; fields are {known}")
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
    return _batched_gradient(_theta(fields, inputs, None), inputs, None,
                             gradient_config(cfg, mode), fields, mode)


def cast(inputs: ModelInputs, dtype) -> ModelInputs:
    return ModelInputs(*(x if x.dtype == bool else x.astype(dtype)
                         for x in map(jnp.asarray, inputs)))
