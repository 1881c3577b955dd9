"""What people compute this with today, written out for the benchmarks.

- numpy_newmark: vectorised over subjects, a Python loop over time steps (what a
  careful user writes without JAX). Same scheme as hipjax (monolithic Newmark,
  acceleration form, Newton on the exact piecewise spring).
- scalar_newmark: one subject, plain Python floats (the paper's MATLAB-style
  script).
- scipy_peak: solve_ivp per subject (hipjax/reference.py's equations).
"""

import numpy as np


def _spring_np(d, k, d1, d2, k2, k3):
    r1 = np.maximum(d - d1, 0.0)
    r2 = np.maximum(d - d2, 0.0)
    return k * d + k2 * r1 + k3 * r2, k + k2 * (d > d1) + k3 * (d > d2)


def numpy_newmark(m, v, k, stt, c, t3, mf, kf, zeta, rigid, *, dt, n_steps, g=9.81,
                  newton=2):
    """Peak force of every subject (arrays of shape (n,))."""
    d1, d2 = 0.1865 * stt, 0.373 * stt
    k2, k3 = 1.24 * k, (t3 - 2.24) * k
    cf = np.where(rigid, 0.0, 2 * zeta * np.sqrt(kf * mf))
    floor_diag = mf + 0.5 * dt * cf + 0.25 * dt * dt * kf
    xh = np.zeros_like(m)
    xf = np.zeros_like(m)
    vh = v.copy()
    vf = np.zeros_like(m)
    f0 = c * v
    ah = g - f0 / m
    af = np.where(rigid, 0.0, f0 / mf)
    peak = f0.copy()
    for _ in range(n_steps):
        ah1, af1 = ah.copy(), af.copy()
        for _ in range(newton):
            xh1 = xh + dt * vh + 0.25 * dt * dt * (ah + ah1)
            vh1 = vh + 0.5 * dt * (ah + ah1)
            xf1 = xf + dt * vf + 0.25 * dt * dt * (af + af1)
            vf1 = vf + 0.5 * dt * (af + af1)
            d, dd = xh1 - xf1, vh1 - vf1
            fs, ks = _spring_np(d, k, d1, d2, k2, k3)
            raw = fs + c * dd
            on = (d > 0) & (raw > 0)
            f = np.where(on, raw, 0.0)
            s = np.where(on, ks * 0.25 * dt * dt + c * 0.5 * dt, 0.0)
            rh = m * ah1 + f - m * g
            rf = np.where(rigid, af1, mf * af1 + cf * vf1 + kf * xf1 - f)
            j11, j12 = m + s, -s
            j21 = np.where(rigid, 0.0, -s)
            j22 = np.where(rigid, 1.0, floor_diag + s)
            det = j11 * j22 - j12 * j21
            ah1 = ah1 - (j22 * rh - j12 * rf) / det
            af1 = af1 - (j11 * rf - j21 * rh) / det
        xh, vh = xh + dt * vh + 0.25 * dt * dt * (ah + ah1), vh + 0.5 * dt * (ah + ah1)
        xf, vf = xf + dt * vf + 0.25 * dt * dt * (af + af1), vf + 0.5 * dt * (af + af1)
        xf = np.where(rigid, 0.0, xf)
        vf = np.where(rigid, 0.0, vf)
        ah, af = ah1, af1
        d, dd = xh - xf, vh - vf
        fs, _ = _spring_np(d, k, d1, d2, k2, k3)
        raw = fs + c * dd
        peak = np.maximum(peak, np.where((d > 0) & (raw > 0), raw, 0.0))
    return peak


def scalar_newmark(m, v, k, stt, c, t3, *, dt, n_steps, g=9.81, newton=2):
    """One subject on a rigid floor, in plain Python floats."""
    d1, d2 = 0.1865 * stt, 0.373 * stt
    k2, k3 = 1.24 * k, (t3 - 2.24) * k
    x, vel = 0.0, v
    a = g - c * v / m
    peak = c * v
    for _ in range(n_steps):
        a1 = a
        for _ in range(newton):
            x1 = x + dt * vel + 0.25 * dt * dt * (a + a1)
            v1 = vel + 0.5 * dt * (a + a1)
            fs = k * x1 + k2 * max(x1 - d1, 0.0) + k3 * max(x1 - d2, 0.0)
            kt = k + (k2 if x1 > d1 else 0.0) + (k3 if x1 > d2 else 0.0)
            raw = fs + c * v1
            on = x1 > 0 and raw > 0
            f = raw if on else 0.0
            s = (kt * 0.25 * dt * dt + c * 0.5 * dt) if on else 0.0
            a1 = a1 - (m * a1 + f - m * g) / (m + s)
        x, vel = x + dt * vel + 0.25 * dt * dt * (a + a1), vel + 0.5 * dt * (a + a1)
        a = a1
        fs = k * x + k2 * max(x - d1, 0.0) + k3 * max(x - d2, 0.0)
        raw = fs + c * vel
        if x > 0 and raw > peak:
            peak = raw
    return peak


def scipy_peak(m, v, k, stt, c, t3, method="LSODA", rtol=1e-6, atol=1e-9):
    """Peak force of one subject on a rigid floor by solve_ivp."""
    from scipy.integrate import solve_ivp

    d1, d2 = 0.1865 * stt, 0.373 * stt

    def force(x, xd):
        fs = k * x + 1.24 * k * max(x - d1, 0.0) + (t3 - 2.24) * k * max(x - d2, 0.0)
        return max(fs + c * xd, 0.0) if x >= 0 else 0.0

    def rhs(t, y):
        return [y[1], 9.81 - force(y[0], y[1]) / m]

    def unloading(t, y):
        return y[1]
    unloading.terminal = True
    unloading.direction = -1
    sol = solve_ivp(rhs, (0, 1.0), [0.0, v], method=method, rtol=rtol, atol=atol,
                    dense_output=True, events=unloading)
    ts = np.linspace(0, sol.t[-1], 4001)
    ys = sol.sol(ts)
    return max(force(ys[0, i], ys[1, i]) for i in range(ts.size)), sol.nfev


def diffrax_peaks(m, v, k, stt, c, t3, *, solver="Tsit5", rtol=1e-6, t_end=0.1, n_save=2001,
                  g=9.81):
    """Peak force of a batch of rigid-floor subjects with diffrax, vmapped.

    Adaptive steps with a PID controller (atol = rtol * 1e-3 m); the force is
    sampled at n_save evenly spaced times, as hipjax samples it at its steps.
    Returns (a compiled function of the subject arrays, the arrays) so that
    compilation can be timed apart from the run.
    """
    import diffrax
    import jax
    import jax.numpy as jnp

    def force(x, xd, k, stt, c, t3):
        d1, d2 = 0.1865 * stt, 0.373 * stt
        fs = k * x + 1.24 * k * jnp.maximum(x - d1, 0.0) + (t3 - 2.24) * k * jnp.maximum(
            x - d2, 0.0)
        return jnp.where(x >= 0, jnp.maximum(fs + c * xd, 0.0), 0.0)

    def one(m, v, k, stt, c, t3):
        def rhs(t, y, args):
            return jnp.stack([y[1], g - force(y[0], y[1], k, stt, c, t3) / m])
        ts = jnp.linspace(0.0, t_end, n_save)
        kind = getattr(diffrax, solver)()
        sol = diffrax.diffeqsolve(
            diffrax.ODETerm(rhs), kind, 0.0, t_end, 1e-5, jnp.stack([0.0 * v, v]),
            saveat=diffrax.SaveAt(ts=ts),
            stepsize_controller=diffrax.PIDController(rtol=rtol, atol=rtol * 1e-3),
            max_steps=200_000)
        return jnp.max(force(sol.ys[:, 0], sol.ys[:, 1], k, stt, c, t3))

    fn = jax.jit(jax.vmap(one))
    return fn, tuple(jnp.asarray(x) for x in (m, v, k, stt, c, t3))
