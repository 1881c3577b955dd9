"""Independent reference: the same equations in continuous time, integrated by
SciPy's DOP853 at tight tolerance with the exact piecewise spring. The tests
and benchmarks check hipjax against it; a user can too.

Nothing here imports hipjax's integrator: the model is written out again in
NumPy, so an error in hipjax's force law or equations would show up as a
disagreement rather than be copied.
"""

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import brentq, minimize_scalar


def spring_exact(d, k, stt, t3, r1=0.1865, r2=0.373, s2=2.24, tissue_law="nested",
                 onset=0.5, beta=0.0, n=1.0, cap=0.95, ks=None):
    """The tissue spring, written out again. tissue_law "nested": the
    trilinear law; "bottoming": it plus the bottoming term beta K (STT - d_b)
    x^2 / (1 - x), x = (d - d_b)+ / (STT - d_b), d_b = onset STT, straight on
    past x = cap with its tangent there (by a central difference: no
    derivative copied); "power": K STT (d / STT)^n plus the same term;
    "series": the body's compression d shared by the nested tissue, which
    stops at stt, and a linear spring ks: the force where the two carry the
    same load, found by root finding on the tissue's share."""
    if tissue_law == "series":
        return _series_exact(d, k, stt, t3, r1, r2, s2, ks)
    if tissue_law == "power":
        base = k * stt * (max(d, 0.0) / stt) ** n
    else:
        d1, d2 = r1 * stt, r2 * stt
        base = k * d + (s2 - 1) * k * max(d - d1, 0.0) + (t3 - s2) * k * max(d - d2, 0.0)
    if tissue_law == "nested" or beta == 0.0:
        return base
    span = stt * (1.0 - onset)

    def term(x):
        return beta * k * span * x * x / (1.0 - x)
    x = max(d - onset * stt, 0.0) / span
    if x <= cap:
        return base + term(x)
    h = 1e-7
    tangent = (term(cap + h) - term(cap - h)) / (2 * h)
    return base + term(cap) + tangent * (x - cap)


def _series_exact(d, k, stt, t3, r1, r2, s2, ks):
    def tissue(x):
        return spring_exact(x, k, stt, t3, r1, r2, s2)
    if d <= 0.0:
        return k * ks / (k + ks) * d
    if tissue(stt) <= ks * (d - stt):
        return ks * (d - stt)  # the tissue at its thickness, the skeleton takes the rest
    x = brentq(lambda x: tissue(x) - ks * (d - x), 0.0, min(d, stt), xtol=1e-16, rtol=1e-15)
    return tissue(x)


def contact(d, dd, k, stt, c, t3, law="kelvin_voigt", **tissue):
    """The one-sided contact force, written out again: damping c d'
    (Kelvin-Voigt) or (c / stt) d d' (Hunt-Crossley); `tissue`: the spring's
    law and constants (spring_exact)."""
    if d < 0:
        return 0.0
    damper = c * dd if law == "kelvin_voigt" else (c / stt) * d * dd
    return max(spring_exact(d, k, stt, t3, **tissue) + damper, 0.0)


def peak_force(m, v, k, stt, c, t3=2.74, floor=None, g=9.81, t_end=0.5,
               rtol=1e-10, atol=1e-13, method="DOP853", window=None, law="kelvin_voigt",
               **tissue):
    """Peak hip force (N), its time (s) and max compression (m).

    floor: None for rigid, else (M_f, K_f, C_f). method: a solve_ivp method;
    "LSODA" (it switches to a stiff method) for light or thin floors, whose
    fast mode makes the problem too stiff for DOP853. window: None to stop where the tissue
    unloads past its maximum compression, or a time T (s): the maxima over
    [0, T], with no event (an event can be stepped over where a fast floor
    mode makes the compression rate change sign within one solver step).
    """
    if floor is None:
        def rhs(t, y):
            f = contact(y[0], y[1], k, stt, c, t3, law, **tissue)
            return [y[1], g - f / m]
        y0 = [0.0, v]
    else:
        mf, kf, cf = floor

        def rhs(t, y):
            f = contact(y[0] - y[1], y[2] - y[3], k, stt, c, t3, law, **tissue)
            return [y[2], y[3], g - f / m, (f - cf * y[3] - kf * y[1]) / mf]
        y0 = [0.0, 0.0, v, 0.0]

    def comp(y):
        return (y[0], y[1]) if floor is None else (y[0] - y[1], y[2] - y[3])

    # Stop when the tissue has unloaded past its maximum compression.
    def unloading(t, y):
        return comp(y)[1] + 1e-9
    unloading.terminal = True
    unloading.direction = -1

    sol = solve_ivp(rhs, (0.0, t_end if window is None else window), y0, method=method,
                    rtol=rtol, atol=atol, dense_output=True,
                    events=unloading if window is None else None)
    t_stop = sol.t[-1]
    # Continue a little past max compression: the force peak is before it.
    ts = np.linspace(0.0, t_stop, 20001)
    if window is not None:
        # The solver's own steps join the grid: they cluster where the force moves fast.
        ts = np.union1d(ts, sol.t)
    ys = sol.sol(ts)
    forces = np.array([contact(*comp(ys[:, i]), k, stt, c, t3, law, **tissue)
                       for i in range(ts.size)])
    i = int(np.argmax(forces))
    if i == 0:
        return forces[0], 0.0, max(comp(ys[:, j])[0] for j in range(ts.size))
    lo, hi = ts[max(i - 1, 0)], ts[min(i + 1, ts.size - 1)]
    best = minimize_scalar(lambda t: -contact(*comp(sol.sol(t)), k, stt, c, t3, law, **tissue),
                           bounds=(lo, hi), method="bounded",
                           options={"xatol": 1e-12})
    dmax = comp(sol.sol(t_stop))[0] if window is None else \
        max(comp(ys[:, j])[0] for j in range(ts.size))
    return -best.fun, best.x, dmax


def pad_elastic(d, k_p, depth, f_y, cap=0.9):
    """The protector's law (hipjax.protector), written out again:
    F_y tanh(k_p d / F_y) / (1 - d/D) up to cap * D, then straight on with the
    tangent there (by a central difference: no derivative copied)."""
    def law(x):
        return f_y * np.tanh(k_p * x / f_y) / (1 - x / depth)
    dc = min(d, cap * depth)
    if d <= dc:
        return law(d)
    h = 1e-7 * dc
    return law(dc) + (law(dc + h) - law(dc - h)) / (2 * h) * (d - dc)


def pad_contact(d, dd, k_p, depth, c_p, f_y=1e9):
    if d <= 0:
        return 0.0
    return max(pad_elastic(d, k_p, depth, f_y) + c_p * dd, 0.0)


def peak_force_protected(m, v, k, stt, c, t3, pad, floor=None, g=9.81, window=0.1,
                         rtol=1e-10, atol=1e-13, method="LSODA", law="kelvin_voigt",
                         **tissue):
    """Peak force on the femur, max F_t (1 - share(d_p)) over [0, window], of
    the body / tissue / pad / floor stack, share(d_p) = share (1 - min(d_p /
    (0.9 D), 1)). pad: (k_p, crush depth D, c_p, m_p,
    share, F_y); floor: None for rigid, else (M_f, K_f, C_f); law, tissue:
    the tissue's contact and spring (contact)."""
    k_p, depth, c_p, m_p, share, f_y = pad
    mf, kf, cf = floor if floor is not None else (1.0, 0.0, 0.0)

    def rhs(t, y):
        xh, xp, xf, vh, vp, vf = y
        ft = contact(xh - xp, vh - vp, k, stt, c, t3, law, **tissue)
        fp = pad_contact(xp - xf, vp - vf, k_p, depth, c_p, f_y)
        af = 0.0 if floor is None else (fp - cf * vf - kf * xf) / mf
        return [vh, vp, vf, g - ft / m, g + (ft - fp) / m_p, af]

    sol = solve_ivp(rhs, (0.0, window), [0, 0, 0, v, v, 0], method=method, rtol=rtol,
                    atol=atol, dense_output=True)
    ts = np.union1d(np.linspace(0.0, window, 20001), sol.t)
    ys = sol.sol(ts)

    def femur(y):
        shunted = share * (1 - min(max((y[1] - y[2]) / (0.9 * depth), 0.0), 1.0))
        return contact(y[0] - y[1], y[3] - y[4], k, stt, c, t3, law, **tissue) * (1 - shunted)

    def femur_at(t):
        return femur(sol.sol(t))

    forces = np.array([femur(ys[:, i]) for i in range(ts.size)])
    i = int(np.argmax(forces))
    if 0 < i < ts.size - 1:
        best = minimize_scalar(lambda t: -femur_at(t), bounds=(ts[i - 1], ts[i + 1]),
                               method="bounded", options={"xatol": 1e-12})
        peak = max(-best.fun, forces[i])
    else:
        peak = forces[i]
    return peak, float(np.max(ys[1] - ys[2]))


def protected_row(p, pads, i, window, law="kelvin_voigt", tissue_law="nested"):
    """(peak on the femur, max pad compression) of row i of a batch (p:
    ModelInputs, pads: ProtectorInputs, read by field name only) by
    peak_force_protected, under the tissue contact `law` and spring
    `tissue_law` (the series law's skeleton read from p)."""
    P = type(p)(*(np.asarray(x) for x in p))
    Q = type(pads)(*(np.asarray(x) for x in pads))
    mf, kf = P.floor_mass_kg[i], P.floor_stiffness_N_per_m[i]
    floor = None if P.rigid[i] else (mf, kf, 2 * P.floor_damping_ratio[i] * np.sqrt(kf * mf))
    pad = (Q.stiffness_N_per_m[i], Q.densification_strain[i] * Q.thickness_m[i],
           Q.damping_N_s_per_m[i], Q.mass_kg[i], Q.load_share[i], Q.plateau_force_N[i])
    return peak_force_protected(
        P.effective_mass_kg[i], P.velocity_m_s[i], P.stiffness_N_per_m[i], P.thickness_m[i],
        P.damping_N_s_per_m[i], P.stage3_factor[i], pad, floor=floor, window=window, law=law,
        tissue_law=tissue_law, ks=P.skeletal_stiffness_N_per_m[i])
