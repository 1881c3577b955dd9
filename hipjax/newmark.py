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
`TwoMass` is the step that hipjax.loop runs: its state is (x_h, x_f, v_h, v_f,
a_h, a_f); the loop keeps the running results, so memory does not grow with
the number of steps unless a trajectory is asked for.
"""

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp

from hipjax import loop, options
from hipjax.floor import damping_N_s_per_m as floor_damping_N_s_per_m
from hipjax.tissue import contact_force, spring, spring_constants

SCHEMES = options.values(options.Scheme)
# Newton iterations per step where cfg.newton_iterations is None (the laws
# without a closed form): at two the peaks match six iterations to 9e-16 on
# 3,000 subjects spread past the input range (tests/test_integrator.py).
NEWTON_ITERATIONS = 2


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
    lin: "_Segments | None"  # the spring's corners, for the closed form


def _hoist(p, cfg, sc):
    _, c_f, k_f, floor_diag = _floor_terms(p, cfg)
    zero = jnp.zeros_like(c_f)
    inv_m = 1.0 / p.effective_mass_kg
    inv_floor = jnp.where(p.rigid, zero, 1.0 / floor_diag)
    return _Hoisted(jnp.where(p.rigid, zero, c_f), jnp.where(p.rigid, zero, k_f),
                    inv_m, inv_floor, inv_m + inv_floor, 1.0 / (inv_m + inv_floor),
                    _segments(sc) if closed_form(cfg) else None)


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
    x_h, x_f, v_h, v_f, a_h, a_f = state[:6]
    dt, h = cfg.dt, 0.5 * cfg.dt
    g = p.gravity_m_s2
    h2 = 0.25 * dt * dt
    if cfg.rigid_floor:
        # The general expressions with x_f = v_f = a_f = 0, 1/D = 0, E = 0.
        d0 = x_h + dt * v_h + h2 * a_h
        q = _solve_q(cfg, a_h, d0, v_h + h * a_h, g, p, sc, hc.inv_m, hc.lin)
        f_lin = (g - q) * hc.inv_alpha
        return g - hc.inv_m * f_lin, jnp.zeros_like(a_h), f_lin
    # compression and its rate at the end of the step, as functions of q
    d0 = (x_h - x_f) + dt * (v_h - v_f) + h2 * (a_h - a_f)
    r0 = (v_h - v_f) + h * (a_h - a_f)
    e = hc.c_f * (v_f + h * a_f) + hc.k_f * (x_f + dt * v_f + h2 * a_f)
    known = g + hc.inv_floor * e
    q = _solve_q(cfg, a_h - a_f, d0, r0, known, p, sc, hc.alpha, hc.lin)
    # The linearised force at the last iterate solves the linear equation
    # exactly (with the closed form, it is the force at the new state).
    f_lin = (known - q) * hc.inv_alpha
    return g - hc.inv_m * f_lin, hc.inv_floor * (f_lin - e), f_lin


def _residual(cfg, q, d0, r0, known, p, sc, alpha):
    """R(q) and dR/dq of the reduced equation (see _monolithic)."""
    h, h2 = 0.5 * cfg.dt, 0.25 * cfg.dt * cfg.dt
    f, kt, ct = contact_force(d0 + h2 * q, r0 + h * q, p, cfg.width_m, cfg.spring_law, sc,
                              cfg.contact)
    return q - known + alpha * f, 1.0 + alpha * (kt * h2 + ct * h)


def closed_form(cfg):
    """Whether the step's equation has the closed-form solution of
    _solve_linear: the exact nested spring, or the series law's (a nested
    spring with a third corner, hipjax.tissue._series_constants), under
    Kelvin-Voigt contact, whose force is piecewise linear in q."""
    return (cfg.width_m is None
            and cfg.spring_law in (options.SpringLaw.NESTED, options.SpringLaw.SERIES)
            and cfg.contact == options.Contact.KELVIN_VOIGT)


class _Segments(NamedTuple):
    """The exact spring's corners in order: the compression and the added
    stiffness of the first and the second corner (d1 <= d2 for the paper's
    thresholds; either order is allowed), and under the series law the
    third (the tissue's thickness reached; d_top, k_top; else None)."""

    d_lo: jax.Array
    d_hi: jax.Array
    k_lo: jax.Array
    k_hi: jax.Array
    d_top: jax.Array | None = None
    k_top: jax.Array | None = None


def _segments(sc):
    first = sc.d1 <= sc.d2
    seg = _Segments(jnp.where(first, sc.d1, sc.d2), jnp.where(first, sc.d2, sc.d1),
                    jnp.where(first, sc.k2, sc.k3), jnp.where(first, sc.k3, sc.k2))
    if sc.x3 is None:
        return seg
    # the third corner put in order among the first two (a sum of ramps
    # does not depend on the order of its terms)
    x, k = sc.x3, sc.k4
    top = x >= seg.d_hi
    mid = x >= seg.d_lo
    return _Segments(jnp.where(mid, seg.d_lo, x),
                     jnp.where(top, seg.d_hi, jnp.where(mid, x, seg.d_lo)),
                     jnp.where(mid, seg.k_lo, k),
                     jnp.where(top, seg.k_hi, jnp.where(mid, k, seg.k_lo)),
                     jnp.where(top, x, seg.d_hi), jnp.where(top, k, seg.k_hi))


def _solve_linear(cfg, d0, r0, known, p, sc, alpha, seg, with_slope=False):
    """The root of R(q) = q - known + alpha F(q) for the exact nested spring
    (or the series law's) under Kelvin-Voigt contact, without iterating.

    In contact F = k d + k_lo ramp(d - d_lo) + k_hi ramp(d - d_hi) + c d' (plus
    k_top ramp(d - d_top) under the series law) is linear in q between the
    corners (d = d0 + dt^2/4 q, d' = r0 + dt/2 q), and R increases with q.
    The signs of R at the corners (where the spring's
    force is known in closed form) say which piece holds the root; its linear
    equation gives q. That q is the solution if it is in contact (d > 0 and a
    positive force, i.e. q < known); otherwise the tissue carries nothing and
    q = known. Where R jumps over zero at first contact (the damper's c d'),
    which only happens in a step that makes or breaks contact, the in-contact
    piece's root is taken if it is in contact.
    """
    h, h2 = 0.5 * cfg.dt, 0.25 * cfg.dt * cfg.dt
    k, c = sc.k, p.damping_N_s_per_m
    q_lo = (seg.d_lo - d0) * (1.0 / h2)
    q_hi = (seg.d_hi - d0) * (1.0 / h2)
    on_lo = q_lo - known + alpha * (k * seg.d_lo + c * (r0 + h * q_lo)) < 0
    on_hi = q_hi - known + alpha * (k * seg.d_hi + seg.k_lo * (seg.d_hi - seg.d_lo)
                                    + c * (r0 + h * q_hi)) < 0
    zero = jnp.zeros_like(d0)
    slope = k * h2 + c * h + jnp.where(on_lo, seg.k_lo * h2, zero) \
        + jnp.where(on_hi, seg.k_hi * h2, zero)
    at_zero = k * d0 + c * r0 + jnp.where(on_lo, seg.k_lo * (d0 - seg.d_lo), zero) \
        + jnp.where(on_hi, seg.k_hi * (d0 - seg.d_hi), zero)
    if seg.d_top is not None:
        q_top = (seg.d_top - d0) * (1.0 / h2)
        on_top = q_top - known + alpha * (k * seg.d_top + seg.k_lo * (seg.d_top - seg.d_lo)
                                          + seg.k_hi * (seg.d_top - seg.d_hi)
                                          + c * (r0 + h * q_top)) < 0
        slope = slope + jnp.where(on_top, seg.k_top * h2, zero)
        at_zero = at_zero + jnp.where(on_top, seg.k_top * (d0 - seg.d_top), zero)
    # with_slope: also dF/dq at the root (its dt^2/4 k + dt/2 c, 0 where the
    # tissue carries nothing), for hipjax.stack's reduced Newton.
    q = (known - alpha * at_zero) / (1.0 + alpha * slope)
    touching = (q < known) & (d0 + h2 * q > 0)
    if with_slope:
        return jnp.where(touching, q, known), jnp.where(touching, slope, zero)
    return jnp.where(touching, q, known)


def _solve_q(cfg, q0, d0, r0, known, p, sc, alpha, seg):
    """The root of R(q): in closed form where the law is piecewise linear
    (closed_form), else cfg.newton_iterations Newton steps from q0."""
    static, dt = loop.split_timed(cfg)
    return _solve_q_at(static, dt, q0, d0, r0, known, p, sc, alpha, seg)


@functools.partial(jax.custom_jvp, nondiff_argnums=(0,))
def _solve_q_at(cfg, dt, q0, d0, r0, known, p, sc, alpha, seg):
    cfg = loop.joined_timed(cfg, dt)
    if closed_form(cfg):
        return _solve_linear(cfg, d0, r0, known, p, sc, alpha, seg)
    q = q0
    for _ in range(cfg.newton_iterations or NEWTON_ITERATIONS):
        r, slope = _residual(cfg, q, d0, r0, known, p, sc, alpha)
        q = q - r / slope
    return q


@_solve_q_at.defjvp
def _solve_q_jvp(cfg, primals, tangents):
    """Implicit differentiation: dq = -(dR at fixed q) / (dR/dq).

    The derivative of the solution of R(q) = 0, not of the fixed number of
    Newton steps: they agree where Newton has converged (at the default two
    iterations the peak matches six iterations to 9e-16 on 3,000 subjects spread
    past the input range; tests compare against finite differences of the
    discrete model). One tangent of R per step instead of
    one per Newton iteration, and none of the iteration's division; the guess
    q0 gets no derivative, nor dt (a setting, not an input).
    """
    q = _solve_q_at(cfg, *primals)
    (dt, _, d0, r0, known, p, sc, alpha, _), (_, _, td0, tr0, tknown, tp, tsc, talpha, _) = \
        primals, tangents
    timed = loop.joined_timed(cfg, dt)
    (_, slope), (dr, _) = jax.jvp(
        lambda *args: _residual(timed, q, *args), (d0, r0, known, p, sc, alpha),
        (td0, tr0, tknown, tp, tsc, talpha))
    return q, -dr / slope


def _partitioned(state, p, cfg, sc, hc=None):
    m_h, g = p.effective_mass_kg, p.gravity_m_s2
    m_f, c_f, k_f, floor_diag = _floor_terms(p, cfg)
    a_h1, a_f1 = state[4], state[5]
    # The human first, against the floor held at its old position and velocity.
    for _ in range(cfg.newton_iterations or NEWTON_ITERATIONS):
        f, s = _contact_lagged(state, a_h1, p, cfg, sc)
        a_h1 = a_h1 - (m_h * a_h1 + f - m_h * g) / (m_h + s)
    # Then the floor, loaded by the tissue with the human at its new state.
    for _ in range(cfg.newton_iterations or NEWTON_ITERATIONS):
        f, s, xf1, vf1 = _contact(state, a_h1, a_f1, p, cfg, sc)
        r_f = m_f * a_f1 + c_f * vf1 + k_f * xf1 - f
        a_f1 = a_f1 - r_f / (floor_diag + s)
    return a_h1, jnp.where(p.rigid, 0.0, a_f1), None


def _contact_lagged(state, a_h1, p, cfg, sc):
    """Contact force with the human advanced and the floor at its old state."""
    x_h, x_f, v_h, v_f, a_h, _ = state
    xh1, vh1 = _advance(x_h, v_h, a_h, a_h1, cfg.dt)
    f, kt, ct = contact_force(xh1 - x_f, vh1 - v_f, p, cfg.width_m, cfg.spring_law, sc,
                              cfg.contact)
    return f, kt * (0.25 * cfg.dt * cfg.dt) + ct * (0.5 * cfg.dt)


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




class TwoMass:
    """The two-mass model as a step of hipjax.loop: body on tissue on floor.

    Its fast paths: the reduced scalar Newton with an implicit derivative
    (_solve_q), the per-subject constants hoisted out of the loop, and on a
    rigid-floor group (cfg.rigid_floor) a step without the floor's arrays.
    """

    def __init__(self, p, cfg):
        self.p, self.cfg = p, cfg
        self.sc = spring_constants(p, cfg.width_m, cfg.spring_law)
        self.hc = _hoist(p, cfg, self.sc)
        monolithic = cfg.scheme == options.Scheme.MONOLITHIC
        self.solve = _monolithic if monolithic else _partitioned
        # With the closed form the step's force is the force at the new state:
        # carried in the state, it need not be evaluated again.
        self.carries_force = monolithic and closed_form(cfg)

    def init(self):
        state, f0 = initial_state(self.p, self.cfg.contact)
        zero = jnp.zeros_like(f0)
        if self.carries_force:
            state = state + (f0,)
        return state, loop.Observation(f0, zero, zero,
                                       None if self.cfg.rigid_floor else zero, None)

    def step(self, state):
        p, cfg = self.p, self.cfg
        a_h1, a_f1, f = self.solve(state, p, cfg, self.sc, self.hc)
        x_h, x_f, v_h, v_f, a_h, a_f = state[:6]
        xh1, vh1 = _advance(x_h, v_h, a_h, a_h1, cfg.dt)
        if cfg.rigid_floor:
            xf1, vf1 = x_f, v_f
        else:
            xf1, vf1 = _advance(x_f, v_f, a_f, a_f1, cfg.dt)
        if self.carries_force:
            return (xh1, xf1, vh1, vf1, a_h1, a_f1, jnp.maximum(f, 0.0))
        return (xh1, xf1, vh1, vf1, a_h1, a_f1)

    def observe(self, state):
        cfg = self.cfg
        x_h, x_f, v_h, v_f = state[:4]
        if cfg.rigid_floor:
            d, rate = x_h, v_h
        else:
            d, rate = x_h - x_f, v_h - v_f
        if self.carries_force:
            f = state[6]
        else:
            f, _, _ = contact_force(d, rate, self.p, cfg.width_m, cfg.spring_law, self.sc,
                                    cfg.contact)
        return loop.Observation(f, d, x_h, None if cfg.rigid_floor else x_f, None)

    def past_static(self, r):
        # F_s(d_max) > M_h g: the condition under which the rigid-floor energy
        # argument shows that d never again exceeds d_max (docs/numerics.md).
        # Without it (a light body on a soft, heavily damped tissue) gravity can
        # push the compression past its first maximum: a creep to the static load.
        fs, _ = spring(r.max_compression_m, self.p, self.cfg.width_m, self.cfg.spring_law,
                       self.sc)
        return fs > self.p.effective_mass_kg * self.p.gravity_m_s2

    def settled(self, state, r):
        # On a compliant floor the rigid-floor energy argument does not hold:
        # the floor's stored energy can drive the tissue past d_max again while
        # the body still moves down (a heavy, springy floor that springs back),
        # and a light, slow body can creep on past a maximum barely above its
        # static load while the floor oscillates (both found by the wide-domain
        # tests). A compliant subject stops only once the body itself moves up
        # and away from the floor (v_h < 0, d' < 0) after a maximum with
        # F_s(d_max) > 2 M_h g, and the floor is below loop.UNLOADED of its own
        # largest deflection. Not a proof: the early-exit tests compare
        # against plain runs, bit for bit.
        p = self.p
        if r.max_floor_m is None:
            return p.rigid
        _, x_f, v_h, v_f = state[:4]
        fs, _ = spring(r.max_compression_m, p, self.cfg.width_m, self.cfg.spring_law, self.sc)
        away = (v_h < 0) & (v_h - v_f < 0) & (fs > 2.0 * p.effective_mass_kg * p.gravity_m_s2)
        return p.rigid | (away & (x_f < loop.UNLOADED * r.max_floor_m))

    def bottomed_out(self, max_pad_m):
        return jnp.zeros_like(max_pad_m, dtype=bool)


def simulate(p, cfg):
    """One subject through the two-mass model (hipjax.loop.run of TwoMass)."""
    return loop.run(TwoMass(p, cfg), cfg)
