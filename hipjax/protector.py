"""Hip protector: a pad between the skin over the trochanter and the floor.

The pad is a mass m_p carried by the skin, with a one-sided Kelvin-Voigt
contact on the floor side: F_p = max(0, F_e(d_p) + c_p d_p') while d_p > 0.
Its elastic law has the three regimes of a crushable foam in compression
(linear elastic, a collapse plateau, densification: Gibson & Ashby, "Cellular
Solids", 2nd ed. 1997, Ch. 5) in one smooth expression,

    F_e(d) = F_y tanh(k_p d / F_y) / (1 - d / D)      for d <= CAP * D,

with k_p the initial stiffness, F_y the plateau (collapse) force and D the
crush depth, D = densification_strain * thickness. The force rises as k_p d,
levels off near F_y (a large F_y, the default 1e9 N, leaves no plateau:
F_e = k_p d / (1 - d/D)), and stiffens without bound as d nears D, where the
cells close. The law is phenomenological, chosen by hipjax for its readable
parameters; it is not taken from a protector test. Past CAP * D it continues
with its tangent there, and the subject is flagged "protector bottomed out":
beyond that point the pad no longer attenuates and the law is outside what it
was made for.

A hard shell bridges over the trochanter and diverts part of the load into
the soft tissue around it ("a semi-rigid plastic shield to divert force from
the trochanteric region to the soft tissues of the thigh", BMJ editorial,
https://pmc.ncbi.nlm.nih.gov/articles/PMC1122321; "hard hip protectors, which
primarily shunt away energy", van Schoor et al., data/protectors.csv). hipjax's
model of that is the simplest one with the shell's known weakness: a fraction

    share(d_p) = load_share * (1 - min(d_p / (CAP D), 1))

of the tissue force bypasses the femur, largest while the pad is uncrushed and
gone once it has bottomed out (the shell then rests on the trochanter). The
force on the femur is (1 - share) F_t, while the whole F_t decelerates the
body. A soft pad that spreads the load over a wider area is described by the
same parameter. The form is an ASSUMPTION of hipjax, and load_share is fitted
(data/protector_models.csv), not measured.
"""

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from hipjax import devices as _devices

CAP = 0.9  # the law continues linearly past CAP of the crush depth (flagged)

# name -> (lowest, highest, lowest exclusive): the validated range of each field
RANGES = {
    "thickness_m": (0.0, 0.1, True),
    "stiffness_N_per_m": (100.0, 1e8, False),
    "plateau_force_N": (0.0, 1e9, True),
    "densification_strain": (0.05, 1.0, False),
    "damping_N_s_per_m": (0.0, 1e4, False),
    "mass_kg": (1e-3, 5.0, False),
    "load_share": (0.0, 0.95, False),
}


class ProtectorInputs(NamedTuple):
    """One row per subject; `present` False means no protector (the other
    fields are then unused placeholders)."""

    present: jax.Array
    thickness_m: jax.Array
    stiffness_N_per_m: jax.Array      # initial stiffness k_p of the pad
    plateau_force_N: jax.Array        # collapse plateau F_y (1e9: none)
    densification_strain: jax.Array   # crush depth / thickness
    damping_N_s_per_m: jax.Array
    mass_kg: jax.Array
    load_share: jax.Array             # fraction of the tissue force shunted past the femur


# Placeholders for rows without a protector: finite, positive, never used.
NO_PLATEAU_N = 1e9
ABSENT = dict(thickness_m=0.01, stiffness_N_per_m=1e5, plateau_force_N=NO_PLATEAU_N,
              densification_strain=0.8,
              damping_N_s_per_m=0.0, mass_kg=0.1, load_share=0.0)


def none(n) -> ProtectorInputs:
    """n rows without a protector."""
    return make(np.zeros(n, bool), **{k: np.full(n, v) for k, v in ABSENT.items()})


def make(present, **fields) -> ProtectorInputs:
    """ProtectorInputs from arrays (or scalars, broadcast to `present`),
    checked against RANGES where present; placeholders where absent. A
    present pad needs its thickness_m and stiffness_N_per_m (the other
    fields default to ABSENT's values: give CUSTOM_DEFAULTS for a custom
    pad's); a field name not in RANGES is refused."""
    present = np.asarray(present, bool).reshape(-1)
    n = present.size
    unknown = sorted(set(fields) - set(RANGES))
    if unknown:
        raise ValueError(f"unknown protector field(s) {unknown}; the fields are {list(RANGES)}")
    values = {}
    for name, (lo, hi, open_lo) in RANGES.items():
        x = np.broadcast_to(np.asarray(fields.get(name, ABSENT[name]), float), (n,)).copy()
        bad = present & ~(((x > lo) if open_lo else (x >= lo)) & (x <= hi))
        if bad.any():
            i = int(np.argmax(bad))
            bracket = "(" if open_lo else "["
            raise ValueError(f"protector {name} {float(x[i])!r} (row {i + 1}) is outside the valid "
                             f"range {bracket}{lo:g}, {hi:g}]")
        values[name] = np.where(present, x, ABSENT[name])
    missing = [k for k in ("thickness_m", "stiffness_N_per_m") if k not in fields]
    if present.any() and missing:
        raise ValueError(f"a protector needs its {' and '.join(missing)} (row "
                         f"{int(np.argmax(present)) + 1} has a pad)")
    return ProtectorInputs(present=present, **values)


NONE = "none"
# A custom pad's values where its CSV columns leave them empty.
CUSTOM_DEFAULTS = dict(plateau_force_N=NO_PLATEAU_N, densification_strain=0.8,
                       damping_N_s_per_m=0.0, mass_kg=0.08, load_share=0.0)


def catalogue(path=None) -> dict:
    """Protector name -> {field: value} from data/protector_models.csv (read
    once per path; a fresh copy each call)."""
    return {name: dict(fields) for name, fields in _catalogue(path).items()}


@functools.lru_cache(maxsize=8)
def _catalogue(path):
    from hipjax import data

    table = data.load_protector_models(path)
    return {name: dict(zip(rows.parameter, rows.value.astype(float)))
            for name, rows in table.groupby("protector", sort=False)}


def _spelled(known):
    """Catalogue names by their lower-case spelling: names are matched without
    regard to case, as floor names are."""
    return {k.lower(): k for k in known}


def ranking_caveat(names, path=None, fit_path=None):
    """A note for a comparison of two or more catalogue pads (None for fewer):
    which of their properties differ (the rest they share), and how far the
    pads' fit misses the measured attenuations it held out
    (data/protector_fit.csv), so that their order is read as the fit's."""
    from hipjax import data

    known = catalogue(path)
    shown = [n for n in dict.fromkeys(_spelled(known).get(str(x).strip().lower())
                                      for x in names) if n]
    if len(shown) < 2:
        return None
    fields = sorted({f for name in shown for f in known[name]})
    differ = [f for f in fields if len({known[name].get(f) for name in shown}) > 1]
    fit = data.load_protector_fit(fit_path)
    fit = fit[fit.protector.isin(shown)]
    miss = (fit.held_out_percent - fit.attenuation_percent).abs().max() if len(fit) else None
    held = "" if miss is None or not np.isfinite(miss) else (
        f"; held out, the fit misses a measured attenuation by up to {miss:.1f} points "
        "(data/protector_fit.csv)")
    return (f"the catalogue's pads {shown} differ only in {differ or 'nothing'} (the rest "
            f"shared or assumed: data/protector_models.csv){held}: their order is the fitted "
            "model's, not a measured ranking (docs/protectors.md)")


def rows(n, **fields) -> ProtectorInputs:
    """n rows with a protector, traceable (fields may be JAX values: scalars,
    broadcast, or arrays of n); a field not given takes CUSTOM_DEFAULTS, then
    ABSENT. Unchecked: for objectives that move the pad (`make` checks)."""
    ones = jnp.ones(n)
    values = {**ABSENT, **CUSTOM_DEFAULTS, **fields}
    return ProtectorInputs(present=jnp.ones(n, bool),
                           **{f: values[f] * ones for f in ABSENT})


def from_names(names, path=None) -> ProtectorInputs:
    """ProtectorInputs of catalogue names, one per row ('none' or '': no protector)."""
    known = catalogue(path)
    canonical = _spelled(known)
    # Each distinct name is resolved once; rows take theirs by index.
    distinct, index = np.unique(np.asarray(names, dtype=object).astype(str),
                                return_inverse=True)
    index = index.reshape(-1)
    resolved = [canonical.get(x.strip().lower(), x.strip()) for x in distinct]
    resolved = [NONE if x.lower() == NONE else x for x in resolved]
    unknown = sorted({x for x in resolved if x not in known and x not in ("", NONE)})
    if unknown:
        raise ValueError(f"unknown protector(s) {unknown}; protectors are "
                         f"{[NONE] + list(known)}")
    present = np.array([x in known for x in resolved], bool)[index]
    fields = {f: np.array([known[x][f] if x in known else ABSENT[f] for x in resolved],
                          float)[index]
              for f in ABSENT}
    return make(present, **fields)


def crush_depth_m(pp):
    return pp.densification_strain * pp.thickness_m


class Constants(NamedTuple):
    """Per-pad constants of its law, formed once (`constants`): the
    integrator evaluates the law a few times a step, and divisions cost
    several multiplications each."""

    k: jax.Array              # initial stiffness
    f_y: jax.Array            # plateau force
    k_over_f_y: jax.Array
    inv_depth: jax.Array      # 1 / D
    cap_depth: jax.Array      # CAP D
    inv_cap_depth: jax.Array  # 1 / (CAP D)
    c: jax.Array              # damping
    share: jax.Array          # load share


def constants(pp) -> Constants:
    depth = crush_depth_m(pp)
    return Constants(pp.stiffness_N_per_m, pp.plateau_force_N,
                     pp.stiffness_N_per_m / pp.plateau_force_N, 1.0 / depth, CAP * depth,
                     1.0 / (CAP * depth), pp.damping_N_s_per_m, pp.load_share)


def elastic(d, pp, pc=None):
    """(F_e(d), dF_e/dd) of the pad's elastic law, for d >= 0 (pc: the pad's
    `constants`, formed here when not given)."""
    pc = constants(pp) if pc is None else pc
    # F_e = f_y tanh(k dc / f_y) / u + F_e'(dc) (d - dc), u = 1 - dc / D, each
    # output formed by one final division: XLA computes a division once and
    # reads it where it is used, where the products before it would be
    # recomputed in every fused consumer of the stack's step (about a fifth of
    # the step's time; benchmarks/RESULTS.md).
    dc = jnp.minimum(d, pc.cap_depth)
    u = 1.0 - dc * pc.inv_depth
    t = jnp.tanh(pc.k_over_f_y * dc)
    f_t = pc.f_y * t
    top = pc.k * (1.0 - t * t) * u + f_t * pc.inv_depth
    u2 = u * u
    return (f_t * u + top * (d - dc)) / u2, top / u2


@jax.jit
def compression_at(force_N, pp):
    """The compression d >= 0 at which the pad's elastic law carries
    force_N, F_e(d) = force_N (the law increases with d): bisection to the
    last bit below CAP D, the law's linear continuation past it."""
    pc = constants(pp)
    at_cap, tangent = elastic(pc.cap_depth, pp, pc)
    force_N = jnp.maximum(force_N, 0.0)

    def halve(_, bracket):
        lo, hi = bracket
        mid = 0.5 * (lo + hi)
        over = elastic(mid, pp, pc)[0] > force_N
        return jnp.where(over, lo, mid), jnp.where(over, mid, hi)

    lo, hi = jax.lax.fori_loop(0, 60, halve, (jnp.zeros_like(force_N),
                                              jnp.broadcast_to(pc.cap_depth, force_N.shape)))
    return jnp.where(force_N > at_cap, pc.cap_depth + (force_N - at_cap) / tangent,
                     0.5 * (lo + hi))


def contact_force(d, d_dot, pp, pc=None):
    """One-sided contact of the pad on the floor: (F, dF/dd, dF/dd')."""
    pc = constants(pp) if pc is None else pc
    fe, ke = elastic(jnp.maximum(d, 0.0), pp, pc)
    raw = fe + pc.c * d_dot
    active = (d > 0) & (raw > 0)
    zero = jnp.zeros_like(raw)
    return (jnp.where(active, raw, zero), jnp.where(active, ke, zero),
            jnp.where(active, pc.c, zero))


def femur_fraction(d, pp, pc=None):
    """The fraction of the tissue force that reaches the femur, 1 - share(d)."""
    pc = constants(pp) if pc is None else pc
    closed = jnp.clip(d * pc.inv_cap_depth, 0.0, 1.0)
    return 1.0 - pc.share * (1.0 - closed)


def stiffest_N_per_m(pp, reach_m=None):
    """The largest tangent of each row's law over compressions from 0 to
    min(reach_m, CAP D) (default: to CAP D, the largest it can reach, which
    covers a pad that bottoms out): the maximum over 257 compressions, with
    10 % added for the grid (the law is smooth, its tangent varies by far less
    between neighbouring points)."""
    pp = ProtectorInputs(*(np.asarray(x, float) for x in pp))
    top = CAP * crush_depth_m(pp)
    if reach_m is not None:
        top = np.minimum(np.asarray(reach_m, float), top)
    n = top.shape[0]
    if n == 0:
        return np.zeros(0)
    # One compiled, fused pass (the 257 x n grid is never formed in memory),
    # over rows padded as the kernels' batches are, so that few sizes compile.
    peak = _largest_tangent(*_devices.pad((top, pp), max(256, _devices.small_size(n))))
    return 1.1 * np.asarray(peak)[:n]


@jax.jit
def _largest_tangent(top, pp):
    d = jnp.linspace(0.0, 1.0, 257, dtype=top.dtype)[:, None] * top[None, :]
    _, tangent = elastic(d, jax.tree.map(lambda x: x[None, :], pp))
    return jnp.max(tangent, axis=0)
