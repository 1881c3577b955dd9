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

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp

from hipjax import options
from hipjax.floor import damping_N_s_per_m as floor_damping_N_s_per_m
from hipjax.tissue import contact_force, spring, spring_constants

SCHEMES = options.values(options.Scheme)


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


class _StepFields(NamedTuple):
    dt: float
    n_steps: int
    scheme: str = options.SCHEME
    newton_iterations: int = 2
    width_m: float | None = options.WIDTH_M
    trajectory: bool = False
    spring_law: str = options.SPRING_LAW
    # Steps per scan iteration. 4 lets XLA fuse the running results of four
    # steps (1.45x faster forward); differentiated scans do better with 1,
    # where the tangent chain is not fused across steps (model.peak_gradients).
    unroll: int = 4
    # Stop a subject once its compression is below UNLOADED of a maximum where
    # F_s(d_max) > M_h g (checked every EXIT_BLOCK steps; results unchanged, tested).
    # Reverse-mode AD cannot pass a while loop: differentiated paths set False.
    early_exit: bool = True
    # The peak as the vertex of the parabola through the best grid point and its
    # two neighbours (accurate between grid points, with a derivative that does
    # not jump with the grid); off for the stage law, whose force jumps.
    refine_peak: bool = True
    # Every subject of the batch is on a rigid floor: the step leaves the floor
    # degree of freedom out (fewer arrays per step; with the nested law the same
    # results bit for bit, tested). Set by model.plan, which batches rigid
    # subjects apart under the nested law.
    rigid_floor: bool = False
    # The group runs through the layered stack (hipjax.stack: a protector
    # between tissue and floor). Set by model.plan for rows with a protector.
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
            if int(fixed[name]) != fixed[name] or fixed[name] < 1:
                raise ValueError(f"{name} {fixed[name]!r} must be a whole number >= 1")
        return super().__new__(cls, **fixed)

    @classmethod
    def _make(cls, iterable):
        return cls(*iterable)

    def _replace(self, **changes):
        return type(self)(**{**self._asdict(), **changes})


EXIT_BLOCK = 64
UNLOADED = 0.9  # stop when compression < UNLOADED * max compression


class Results(NamedTuple):
    peak_force_N: jax.Array
    time_to_peak_s: jax.Array
    max_compression_m: jax.Array
    time_to_max_compression_s: jax.Array
    peak_reached: jax.Array
    max_floor_deflection_m: jax.Array
    trajectory: dict | None = None
    # From model.simulate_batch: d peak / d fields (n, fields), the time step
    # each subject ran at, and whether it resolves the floor's fast mode.
    gradients: jax.Array | None = None
    time_step_s: jax.Array | None = None
    step_resolved: jax.Array | None = None
    # With a protector (model.simulate_batch(..., protector=)): its largest
    # compression, and whether it passed the range of its law (hipjax.protector).
    max_protector_compression_m: jax.Array | None = None
    protector_bottomed_out: jax.Array | None = None


def _advance(x, v, a, a1, dt):
    dv = 0.5 * dt * (a + a1)
    dx = dt * v + 0.25 * dt * dt * (a + a1)
    return x + dx, v + dv


def _contact(state, a_h1, a_f1, p, cfg, sc):
    x_h, x_f, v_h, v_f, a_h, a_f = state
    xh1, vh1 = _advance(x_h, v_h, a_h, a_h1, cfg.dt)
    xf1, vf1 = _advance(x_f, v_f, a_f, a_f1, cfg.dt)
    f, kt, ct = contact_force(xh1 - xf1, vh1 - vf1, p, cfg.width_m, cfg.spring_law, sc,
                              cfg.contact)
    # dF/da1 of the human's acceleration; the floor's is its negative.
    s = kt * (0.25 * cfg.dt * cfg.dt) + ct * (0.5 * cfg.dt)
    return f, s, xf1, vf1


def _floor_terms(p, cfg):
    m_f, k_f = p.floor_mass_kg, p.floor_stiffness_N_per_m
    c_f = floor_damping_N_s_per_m(k_f, m_f, p.floor_damping_ratio)
    return m_f, c_f, k_f, m_f + 0.5 * cfg.dt * c_f + 0.25 * cfg.dt * cfg.dt * k_f


class _Hoisted(NamedTuple):
    """Per-subject constants of the monolithic step, formed once before the scan."""

    c_f: jax.Array  # floor damping (0 where rigid)
    k_f: jax.Array  # floor stiffness (0 where rigid)
    inv_m: jax.Array  # 1 / M_h
    inv_floor: jax.Array  # 1 / (M_f + dt/2 C_f + dt^2/4 K_f), 0 where rigid
    alpha: jax.Array  # inv_m + inv_floor
    inv_alpha: jax.Array


def _hoist(p, cfg):
    _, c_f, k_f, floor_diag = _floor_terms(p, cfg)
    zero = jnp.zeros_like(c_f)
    inv_m = 1.0 / p.effective_mass_kg
    inv_floor = jnp.where(p.rigid, zero, 1.0 / floor_diag)
    return _Hoisted(jnp.where(p.rigid, zero, c_f), jnp.where(p.rigid, zero, k_f),
                    inv_m, inv_floor, inv_m + inv_floor, 1.0 / (inv_m + inv_floor))


def _monolithic(state, p, cfg, sc, hc):
    """Newton on the 2x2 system, reduced to one scalar unknown.

    The tissue force depends on the accelerations only through their difference
    q = a_h1 - a_f1, and both equations are linear in a_h1 and a_f1 otherwise:
        a_h1 = g - F / M_h,     a_f1 = (F - E) / D,
    with D = M_f + dt/2 C_f + dt^2/4 K_f and E the floor's known terms. So
        R(q) = q - g + (1/M_h + 1/D) F(q) - E / D = 0,
    and Newton on R from q = a_h - a_f gives the same iterates as Newton on the
    2x2 system (both solve the same linearisation), with one division instead
    of a 2x2 solve. After the last iteration the accelerations use the
    linearised force, exactly as the 2x2 update does. A rigid floor has
    1/D = 0, hence a_f1 = 0.
    """
    x_h, x_f, v_h, v_f, a_h, a_f = state
    dt, h = cfg.dt, 0.5 * cfg.dt
    g = p.gravity_m_s2
    h2 = 0.25 * dt * dt
    if cfg.rigid_floor:
        # The general expressions with x_f = v_f = a_f = 0, 1/D = 0, E = 0.
        d0 = x_h + dt * v_h + h2 * a_h
        q = _solve_q(cfg, a_h, d0, v_h + h * a_h, g, p, sc, hc.inv_m)
        return g - hc.inv_m * ((g - q) * hc.inv_alpha), jnp.zeros_like(a_h)
    # compression and its rate at the end of the step, as functions of q
    d0 = (x_h - x_f) + dt * (v_h - v_f) + h2 * (a_h - a_f)
    r0 = (v_h - v_f) + h * (a_h - a_f)
    e = hc.c_f * (v_f + h * a_f) + hc.k_f * (x_f + dt * v_f + h2 * a_f)
    known = g + hc.inv_floor * e
    q = _solve_q(cfg, a_h - a_f, d0, r0, known, p, sc, hc.alpha)
    # The linearised force at the last iterate solves the linear equation exactly.
    f_lin = (known - q) * hc.inv_alpha
    return g - hc.inv_m * f_lin, hc.inv_floor * (f_lin - e)


def _residual(cfg, q, d0, r0, known, p, sc, alpha):
    """R(q) and dR/dq of the reduced equation (see _monolithic)."""
    h, h2 = 0.5 * cfg.dt, 0.25 * cfg.dt * cfg.dt
    f, kt, ct = contact_force(d0 + h2 * q, r0 + h * q, p, cfg.width_m, cfg.spring_law, sc,
                              cfg.contact)
    return q - known + alpha * f, 1.0 + alpha * (kt * h2 + ct * h)


@functools.partial(jax.custom_jvp, nondiff_argnums=(0,))
def _solve_q(cfg, q0, d0, r0, known, p, sc, alpha):
    """cfg.newton_iterations Newton steps on R(q) = 0 from q0."""
    q = q0
    for _ in range(cfg.newton_iterations):
        r, slope = _residual(cfg, q, d0, r0, known, p, sc, alpha)
        q = q - r / slope
    return q


@_solve_q.defjvp
def _solve_q_jvp(cfg, primals, tangents):
    """Implicit differentiation: dq = -(dR at fixed q) / (dR/dq).

    The derivative of the solution of R(q) = 0, not of the fixed number of
    Newton steps: they agree where Newton has converged (at the default two
    iterations the peak matches six iterations to 9e-16 on 3,000 subjects spread
    past the input range; tests compare against finite differences of the
    discrete model). One tangent of R per step instead of
    one per Newton iteration, and none of the iteration's division; the guess
    q0 gets no derivative.
    """
    q = _solve_q(cfg, *primals)
    (_, d0, r0, known, p, sc, alpha), (_, td0, tr0, tknown, tp, tsc, talpha) = primals, tangents
    (_, slope), (dr, _) = jax.jvp(
        lambda *args: _residual(cfg, q, *args), (d0, r0, known, p, sc, alpha),
        (td0, tr0, tknown, tp, tsc, talpha))
    return q, -dr / slope


def _partitioned(state, p, cfg, sc, hc=None):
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
    f, kt, ct = contact_force(xh1 - x_f, vh1 - v_f, p, cfg.width_m, cfg.spring_law, sc,
                              cfg.contact)
    return f, kt * (0.25 * cfg.dt * cfg.dt) + ct * (0.5 * cfg.dt)


def _parabola_vertex(f0, t0, f_before, f_after, last, dt):
    """The maximum of the parabola through (t0 - dt, f_before), (t0, f0) and
    (t0 + dt, f_after), where the grid maximum f0 has both neighbours (not at
    first contact, not at the last step); else the grid maximum itself. The
    vertex lies within dt / 2 of t0, because f0 is the largest of the three."""
    curvature = f_before - 2.0 * f0 + f_after  # < 0 at a strict maximum
    ok = (t0 > 0) & ~last & (curvature < 0)
    safe = jnp.where(ok, curvature, -1.0)
    slope = 0.5 * (f_after - f_before)
    return (jnp.where(ok, f0 - slope * slope / (2.0 * safe), f0),
            jnp.where(ok, t0 - dt * slope / safe, t0))


def initial_state(p, contact="kelvin_voigt"):
    """State (x_h, x_f, v_h, v_f, a_h, a_f) at first contact and F(0+): c v
    for Kelvin-Voigt contact, 0 for Hunt-Crossley's."""
    f0 = p.damping_N_s_per_m * p.velocity_m_s
    if contact == "hunt_crossley":
        f0 = jnp.zeros_like(f0)
    zero = jnp.zeros_like(f0)
    a_h = p.gravity_m_s2 - f0 / p.effective_mass_kg
    a_f = jnp.where(p.rigid, zero, f0 / p.floor_mass_kg)
    return (zero, zero, p.velocity_m_s, zero, a_h, a_f), f0


def simulate(p: ModelInputs, cfg: StepConfig) -> Results:
    """Integrate one subject from first contact to cfg.n_steps * cfg.dt (or,
    with cfg.early_exit, until its compression has fallen below UNLOADED of a
    maximum with F_s(d_max) > M_h g, whichever comes first).

    The peak includes F(0+) = c v. `peak_reached` is True when the compression
    has passed its maximum by the end and F_s(d_max) > M_h g: then (for a rigid
    floor, by the energy argument in docs/numerics.md) d never again exceeds d_max,
    and no later force can exceed F_s(d_max), which is at most the recorded peak.
    """
    # cfg's options were checked when it was made (StepConfig).
    solve = _monolithic if cfg.scheme == options.Scheme.MONOLITHIC else _partitioned
    state0, f0 = initial_state(p, cfg.contact)
    sc = spring_constants(p, cfg.width_m)
    hc = _hoist(p, cfg)
    zero = jnp.zeros_like(f0)
    # running results: peak, time of peak, max compression, its time, last d,
    # max floor deflection; for the refined peak: the force at the last step,
    # the forces before and after the peak, and whether the peak is the last step
    res0 = (f0, zero, zero, zero, zero, zero, f0, f0, f0, jnp.zeros_like(f0, dtype=bool))
    dt = jnp.asarray(cfg.dt, f0.dtype)

    def body(carry, i):
        state, res = carry
        a_h1, a_f1 = solve(state, p, cfg, sc, hc)
        x_h, x_f, v_h, v_f, a_h, a_f = state
        xh1, vh1 = _advance(x_h, v_h, a_h, a_h1, cfg.dt)
        if cfg.rigid_floor:
            xf1, vf1 = x_f, v_f
            d1, dd1 = xh1, vh1
        else:
            xf1, vf1 = _advance(x_f, v_f, a_f, a_f1, cfg.dt)
            d1, dd1 = xh1 - xf1, vh1 - vf1
        new_state = (xh1, xf1, vh1, vf1, a_h1, a_f1)
        f, _, _ = contact_force(d1, dd1, p, cfg.width_m, cfg.spring_law, sc, cfg.contact)
        t = (i + 1).astype(f0.dtype) * dt
        higher = f > res[0]
        deeper = d1 > res[2]
        new_res = (
            jnp.where(higher, f, res[0]),
            jnp.where(higher, t, res[1]),
            jnp.where(deeper, d1, res[2]),
            jnp.where(deeper, t, res[3]),
            d1,
            res[5] if cfg.rigid_floor else jnp.maximum(res[5], xf1),
            f,
            jnp.where(higher, res[6], res[7]),
            jnp.where(res[9] & ~higher, f, res[8]),
            higher,
        )
        out = (t, f, d1, xh1, xf1) if cfg.trajectory else None
        return (new_state, new_res), out

    def past_static(res):
        # F_s(d_max) > M_h g: the condition under which the rigid-floor energy
        # argument shows that d never again exceeds d_max (docs/numerics.md).
        # Without it (a light body on a soft, heavily damped tissue) gravity can
        # push the compression past its first maximum: a creep to the static load.
        fs, _ = spring(res[2], p, cfg.width_m, cfg.spring_law, sc)
        return fs > p.effective_mass_kg * p.gravity_m_s2

    def floor_settled(state, res):
        # On a compliant floor the rigid-floor energy argument does not hold:
        # the floor's stored energy can drive the tissue past d_max again while
        # the body still moves down (a heavy, springy floor that springs back),
        # and a light, slow body can creep on past a maximum barely above its
        # static load while the floor oscillates (both found by the wide-domain
        # tests). A compliant subject stops only once the body itself moves up
        # and away from the floor (v_h < 0, d' < 0) after a maximum with
        # F_s(d_max) > 2 M_h g, and the floor is below UNLOADED of its own
        # largest deflection. Not a proof: the early-exit tests compare
        # against plain runs, bit for bit.
        _, x_f, v_h, v_f = state[:4]
        fs, _ = spring(res[2], p, cfg.width_m, cfg.spring_law, sc)
        away = (v_h < 0) & (v_h - v_f < 0) & (fs > 2.0 * p.effective_mass_kg * p.gravity_m_s2)
        return p.rigid | (away & (x_f < UNLOADED * res[5]))

    carry0 = (state0, res0)
    if cfg.early_exit and not cfg.trajectory and cfg.n_steps % EXIT_BLOCK == 0:
        # Blocks of EXIT_BLOCK steps until this subject has unloaded. Under
        # vmap the loop runs until the last subject of the batch is done and
        # holds the others where they stopped, so a subject's results do not
        # depend on its batch.
        def unloading(carry):
            (state, res), k = carry
            # Unloaded: compression below UNLOADED of a maximum that exceeds
            # the static load. The second condition also covers light floors
            # under high tissue damping, where F(0+) = c v throws the floor
            # down and the compression dips at the very start, long before its
            # maximum (both cases found by the test on 6,000 subjects).
            done = (res[4] < UNLOADED * res[2]) & past_static(res) & floor_settled(state, res)
            return (k < cfg.n_steps // EXIT_BLOCK) & ~done

        def block(carry):
            c, k = carry
            c, _ = jax.lax.scan(body, c, k * EXIT_BLOCK + jnp.arange(EXIT_BLOCK),
                                unroll=cfg.unroll)
            return c, k + 1

        (_, res), _ = jax.lax.while_loop(unloading, block, (carry0, jnp.asarray(0)))
        out = None
    else:
        (_, res), out = jax.lax.scan(body, carry0, jnp.arange(cfg.n_steps), unroll=cfg.unroll)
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
    peak, t_peak = res[0], res[1]
    if cfg.refine_peak and cfg.spring_law == "nested":
        peak, t_peak = _parabola_vertex(peak, t_peak, res[7], res[8], res[9], dt)
    return Results(
        peak_force_N=peak,
        time_to_peak_s=t_peak,
        max_compression_m=res[2],
        time_to_max_compression_s=res[3],
        peak_reached=(res[4] < res[2]) & past_static(res),
        max_floor_deflection_m=res[5],
        trajectory=trajectory,
    )
