import jax.numpy as jnp
import numpy as np

from hipjax.newmark import ModelInputs

ZETA, AREA, RHO = 0.1, 0.04, 46.6  # Lau et al. 2022 Sec. 2.2
FLOORS = {"firm": (263e3, 0.015), "semifirm": (95e3, 0.045),
          "semisoft": (67e3, 0.075), "soft": (59e3, 0.105)}


def floor_tuple(name):
    """(M_f, K_f, C_f) of a catalogue floor, written out again from the paper."""
    if name == "rigid":
        return None
    k, t = FLOORS[name]
    m = AREA * RHO * t
    return m, k, 2 * ZETA * np.sqrt(k * m)


def inputs(m, v, k, stt, c, t3=2.74, floor=None, s2=2.24, g=9.81):
    if floor is None:
        mf, kf, zeta, rigid = 1.0, 1.0, 0.0, True
    else:
        mf, kf, cf = floor
        zeta, rigid = cf / (2 * np.sqrt(kf * mf)), False
    values = (m, v, k, stt, c, 0.1865, 0.373, s2, t3, mf, kf, zeta, rigid, g)
    return ModelInputs(*map(jnp.asarray, values))
