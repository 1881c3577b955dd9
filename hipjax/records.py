"""The records that pass between hipjax's layers: what a subject is made of
(ModelInputs), how it is stepped (StepConfig) and what comes back (Results).

ModelInputs and Results are pytrees of arrays (one row per subject when
batched); StepConfig is static (hashable: part of the jit cache key).
"""

from typing import NamedTuple

import jax

from hipjax import options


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
    # The tissue laws' own constants (hipjax.tissue): where the tissue starts
    # to bottom out (a fraction of its thickness), how steeply (times K; 0:
    # not at all), the power law's exponent, and the series law's skeletal
    # stiffness (N/m). Unused by the trilinear laws.
    densification_onset: jax.Array
    densification_factor: jax.Array
    power_exponent: jax.Array
    skeletal_stiffness_N_per_m: jax.Array


class _StepFields(NamedTuple):
    dt: float
    n_steps: int
    scheme: str = options.SCHEME
    # Newton iterations per step; None: each step's own default
    # (hipjax.newmark.NEWTON_ITERATIONS, hipjax.stack.ITERATIONS and
    # REDUCED_ITERATIONS).
    newton_iterations: int | None = None
    width_m: float | None = options.WIDTH_M
    trajectory: bool = False
    spring_law: str = options.SPRING_LAW
    # Steps per scan iteration. 4 lets XLA fuse the running results of four
    # steps (1.45x faster forward); differentiated scans do better with 1,
    # where the tangent chain is not fused across steps (runner.gradient_config).
    unroll: int = 4
    # The first impact only: a subject's results stop once its compression is
    # below loop.COMPRESSION_UNLOADED of a maximum where F_s(d_max) > M_h g and its step
    # says it has settled (checked every loop.EXIT_BLOCK steps), and its
    # simulation stops there too (a while loop; forward-mode derivatives pass
    # it). A later rebound onto the floor is not part of the results.
    early_exit: bool = True
    # Run every step of the scan even so (results still frozen at the stop):
    # reverse-mode AD cannot pass the while loop; its plans set True.
    fixed_length: bool = False
    # The peak as the vertex of the parabola through the best grid point and its
    # two neighbours (accurate between grid points, with a derivative that does
    # not jump with the grid); off for the stage law, whose force jumps.
    refine_peak: bool = True
    # Every subject of the batch is on a rigid floor: the step leaves the floor
    # degree of freedom out (fewer arrays per step; with a continuous law the
    # same results bit for bit, tested). Set by runner.plan.
    rigid_floor: bool = False
    # The group runs through the layered stack (hipjax.stack: a protector
    # between tissue and floor). Set by runner.plan for rows with a protector.
    layered: bool = False
    # The contact's damping law (tissue.CONTACTS).
    contact: str = options.CONTACT


class StepConfig(_StepFields):
    """Static settings of one simulation (hashable: part of the jit cache key),
    checked when made: the options become hipjax.options enums (a misspelt
    one is a ValueError naming it), and the numbers must be in range.
    `_replace` makes (and so checks) a new one."""

    __slots__ = ()

    def __new__(cls, *args, **kwargs):
        cfg = super().__new__(cls, *args, **kwargs)
        fixed = cfg._asdict()
        fixed["scheme"] = options.parse(options.Scheme, cfg.scheme, "scheme")
        fixed["spring_law"] = options.parse(options.SpringLaw, cfg.spring_law, "spring_law")
        fixed["contact"] = options.parse(options.Contact, cfg.contact, "contact")
        if not cfg.dt > 0:
            raise ValueError(f"dt {cfg.dt!r} s must be > 0")
        if int(cfg.n_steps) != cfg.n_steps or cfg.n_steps < 1:
            raise ValueError(f"n_steps {cfg.n_steps!r} must be a whole number >= 1")
        if cfg.width_m is not None and not cfg.width_m > 0:
            raise ValueError(f"width_m {cfg.width_m!r} must be > 0 m, or None (exact spring)")
        for name in ("newton_iterations", "unroll"):
            if name == "newton_iterations" and fixed[name] is None:
                continue
            if int(fixed[name]) != fixed[name] or fixed[name] < 1:
                raise ValueError(f"{name} {fixed[name]!r} must be a whole number >= 1")
        return super().__new__(cls, **fixed)

    @classmethod
    def _make(cls, iterable):
        return cls(*iterable)

    def _replace(self, **changes):
        return type(self)(**{**self._asdict(), **changes})


class Results(NamedTuple):
    """What a simulation returns, per subject.

    peak_force_N is the force on the femur (with a protector, the tissue force
    less the share a shell shunts past it), refined between grid points;
    max_compression_m the tissue's. Without a protector the protector fields
    are 0 and False."""

    peak_force_N: jax.Array
    time_to_peak_s: jax.Array
    max_compression_m: jax.Array
    time_to_max_compression_s: jax.Array
    peak_reached: jax.Array
    max_floor_deflection_m: jax.Array
    max_protector_compression_m: jax.Array
    protector_bottomed_out: jax.Array
    trajectory: dict | None = None
    # From runner.simulate_batch: d peak / d fields (n, fields), the time step
    # each subject ran at, and whether it resolves the floor's fast mode.
    gradients: jax.Array | None = None
    time_step_s: jax.Array | None = None
    step_resolved: jax.Array | None = None


TRAJECTORY_KEYS = ("time_s", "force_N", "compression_m", "protector_compression_m",
                   "hip_displacement_m", "floor_displacement_m")
