"""Global sensitivity: first-order and total Sobol indices of the peak force.

Estimators (Saltelli et al. 2010, Comput. Phys. Commun. 181:259, Table 2):
    first order  S_i  = mean(f_B (f_ABi - f_A)) / V
    total        ST_i = mean((f_A - f_ABi)^2) / (2 V)          (Jansen 1999)
with A, B two independent sample matrices and AB_i = A with column i from B;
N (d + 2) model runs, the outputs centred first (as SALib does; checked against
SALib in the tests). Intervals by bootstrap over the N rows.
"""

import collections
import re
import warnings

import numpy as np
import pandas as pd

from hipjax import options

DISTRIBUTIONS = ("uniform", "normal", "lognormal")


def check(distributions, ranges=None):
    """ValueError naming the input unless every distribution is one of
    DISTRIBUTIONS with finite parameters (uniform low < high; normal and
    lognormal sd > 0, lognormal median > 0) and, given the valid `ranges`
    {name: (lo, hi, lo_open)} of the inputs, over an input with a range and
    inside it (normal: mean +- 5 sd; lognormal: median exp(+-5 sd))."""
    if not distributions:
        raise ValueError("give at least one input to vary")
    for name, spec in distributions.items():
        if isinstance(spec, str) or not hasattr(spec, "__len__") or len(spec) != 3:
            raise ValueError(f"{name}: a distribution is (kind, a, b), such as "
                             f"('uniform', 2.5, 4.0), not {spec!r}")
        kind, a, b = spec
        try:
            a, b = float(a), float(b)
        except (TypeError, ValueError):
            raise ValueError(f"{name}: the distribution's numbers must be numbers, not "
                             f"{spec[1]!r}, {spec[2]!r}") from None
        if kind not in DISTRIBUTIONS:
            raise ValueError(f"{name}: distribution '{kind}' must be one of "
                             f"{list(DISTRIBUTIONS)}")
        if not (np.isfinite(a) and np.isfinite(b)):
            raise ValueError(f"{name}: the distribution's numbers must be finite")
        if kind == "uniform" and not a < b:
            raise ValueError(f"{name}: uniform needs low < high (got {a:g}, {b:g})")
        if kind in ("normal", "lognormal") and not b > 0:
            raise ValueError(f"{name}: {kind} needs sd > 0 (got {b:g})")
        if kind == "lognormal" and not a > 0:
            raise ValueError(f"{name}: lognormal needs a median > 0 (got {a:g})")
        if ranges is None:
            continue
        if name not in ranges:
            raise ValueError(f"'{name}' is not a numeric input that can vary; inputs are "
                             f"{sorted(ranges)}")
        lo, hi, lo_open = ranges[name]
        if kind == "uniform":
            span = (a, b)
        elif kind == "normal":
            span = (a - 5 * b, a + 5 * b)
        else:
            with np.errstate(over="ignore"):  # a huge sd of log reaches inf: refused below
                span = (a * np.exp(-5 * b), a * np.exp(5 * b))
        if (span[0] <= lo if lo_open else span[0] < lo) or span[1] > hi:
            raise ValueError(f"{name}: {kind}({a:g}, {b:g}) reaches {span[0]:.3g} to "
                             f"{span[1]:.3g}, outside the input's valid range "
                             f"{'(' if lo_open else '['}{lo:g}, "
                             f"{hi:g}]")


def sample(distributions, n, rng):
    """(n, d) samples; distributions: {name: (kind, a, b)}: uniform(a=low, b=high),
    normal(a=mean, b=sd), lognormal(a=median, b=sd of log)."""
    cols = []
    for name, (kind, a, b) in distributions.items():
        if kind == "uniform":
            cols.append(rng.uniform(a, b, n))
        elif kind == "normal":
            cols.append(rng.normal(a, b, n))
        elif kind == "lognormal":
            cols.append(a * np.exp(b * rng.standard_normal(n)))
        else:
            raise ValueError(f"{name}: distribution '{kind}' must be one of {list(DISTRIBUTIONS)}")
    return np.column_stack(cols)


# The fewest base samples (the command line's --base-samples minimum).
MIN_SAMPLES = 16


def indices(f, distributions, n, *, seed=0, bootstrap=200):
    """Sobol indices of f over the given input distributions.

    f maps an (m, d) array of inputs to (m,) outputs in one call (batched).
    It is called once per sample matrix (A, B, then each A_B^i: d + 2 calls
    of n rows), so that the memory a call takes does not grow with d.
    Returns a DataFrame: input, S1, S1_low, S1_high, ST, ST_low, ST_high
    (95 % bootstrap percentile intervals).
    """
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < MIN_SAMPLES:
        raise ValueError(f"n (base samples) must be a whole number of at least {MIN_SAMPLES}, "
                         f"not {n!r}")
    if isinstance(bootstrap, bool) or not isinstance(bootstrap, (int, np.integer)) \
            or bootstrap < 1:
        raise ValueError(f"bootstrap must be a whole number of at least 1, not {bootstrap!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a whole number of at least 0, not {seed!r}")
    check(distributions)
    rng = np.random.default_rng(seed)
    names = list(distributions)
    d = len(names)
    a = sample(distributions, n, rng)
    b = sample(distributions, n, rng)

    def evaluate(x):
        y = np.asarray(f(x), float)
        if y.shape != (len(x),):
            raise ValueError(f"f must return one number per row of its ({len(x)}, {d}) input "
                             f"array, shape ({len(x)},); it returned shape {y.shape}")
        return y

    fa, fb = (evaluate(x) for x in (a, b))
    fab = np.stack([evaluate(np.where(np.arange(d) == i, b, a)) for i in range(d)])
    y = np.concatenate([fa, fb, fab.ravel()])
    if not np.all(np.isfinite(y)):
        raise ValueError("some model evaluations are not finite")
    if np.ptp(np.concatenate([fa, fb])) == 0:
        raise ValueError("the output does not vary over these distributions: no index is "
                         "defined (widen a range, or vary an input the output depends on)")
    s1, st = estimate(fa, fb, fab)
    boots = [estimate(*_rows(fa, fb, fab, rng.integers(0, n, n))) for _ in range(bootstrap)]
    b1 = np.array([x[0] for x in boots])
    bt = np.array([x[1] for x in boots])
    return pd.DataFrame({"input": names, "S1": s1,
                         "S1_low": np.percentile(b1, 2.5, axis=0),
                         "S1_high": np.percentile(b1, 97.5, axis=0),
                         "ST": st, "ST_low": np.percentile(bt, 2.5, axis=0),
                         "ST_high": np.percentile(bt, 97.5, axis=0)})


def estimate(fa, fb, fab):
    """(S1, ST) from f(A) (n,), f(B) (n,) and f(A_B^i) (d, n), A_B^i being A with
    column i from B: Saltelli et al. (2010)'s first-order and Jansen's total
    estimator, on outputs centred by their mean over all evaluations (as SALib
    does): a peak force of ~4,000 N with a spread of a few hundred would
    otherwise make the first-order estimator's variance large (negative S1 at
    N = 256)."""
    centre = np.mean(np.concatenate([fa, fb, fab.ravel()]))
    fa, fb, fab = fa - centre, fb - centre, fab - centre
    var = np.var(np.concatenate([fa, fb]))
    s1 = np.mean(fb * (fab - fa), axis=1) / var
    st = 0.5 * np.mean((fa - fab) ** 2, axis=1) / var
    return s1, st


def _rows(fa, fb, fab, rows):
    return fa[rows], fb[rows], fab[:, rows]


def ishigami(x, a=7.0, b=0.1):
    """Ishigami & Homma (1990) test function on [-pi, pi]^3."""
    return np.sin(x[:, 0]) + a * np.sin(x[:, 1]) ** 2 + b * x[:, 2] ** 4 * np.sin(x[:, 0])


def peak_force_indices(base, distributions, n, *, seed=0, bootstrap=200,
                       spring=options.SPRING_FOR_RESULTS,
                       parameter_set=None, progress=None, spring_law=None, contact=None):
    """Sobol indices of hipjax's peak force. base: dict of fixed predict
    columns (sex, floor, fall, protector, ...); distributions over predict
    input columns, the protector_* columns among them when base's protector
    is 'custom' (every sample then wears that pad: its columns fixed in base
    or varied); spring_law, contact: as predict's (default: the parameter
    set's own)."""
    from hipjax import api, frame as _frame

    both = sorted(set(base) & set(distributions))
    if both:
        raise ValueError(f"{', '.join(both)}: fixed in base and varied at once (the fixed "
                         "value would replace every sample); give each input in one of them")
    custom_pad = str(base.get("protector", "none")).lower() == "custom"
    ranges = {k: v for k, v in _frame.RANGES.items()
              if custom_pad or not k.startswith("protector_")}
    pad_varied = sorted(k for k in distributions if k in _frame.PAD_COLUMNS)
    if pad_varied and not custom_pad:
        raise ValueError(f"{', '.join(pad_varied)} can vary only on a custom pad "
                         "(protector 'custom'), not on "
                         f"'{base.get('protector', 'none')}'")
    if custom_pad:
        missing = [k for k in ("protector_thickness_m", "protector_stiffness_N_per_m")
                   if k not in distributions and k not in base]
        if missing:
            raise ValueError(f"a custom pad needs {' and '.join(missing)}, fixed or varied")
    check(distributions, ranges)

    flagged = []

    def f(x):
        frame = pd.DataFrame(x, columns=list(distributions))
        for column, value in base.items():
            frame[column] = value
        out = api.predict(frame, spring=spring, parameter_set=parameter_set,
                          source="sobol sample", progress=progress, spring_law=spring_law,
                          contact=contact)
        flagged.extend(out.warnings[out.warnings != ""])
        return out.peak_force_N
    table = indices(f, distributions, n, seed=seed, bootstrap=bootstrap)
    _warn_flagged(flagged, n * (len(distributions) + 2))
    _warn_wide(table, n)
    return table


# An index whose 95 % interval is wider than this is reported as noise.
WIDE_INTERVAL = 0.2


def _warn_wide(table, n):
    """A warning where the base sample is too small for the indices: an
    interval wider than WIDE_INTERVAL (the estimators can then give S1 above
    ST, or values outside [0, 1])."""
    width = np.maximum(table.S1_high - table.S1_low, table.ST_high - table.ST_low)
    if width.max() <= WIDE_INTERVAL:
        return
    from hipjax.population import StudyWarning

    worst = int(np.argmax(width.to_numpy()))
    warnings.warn(f"sobol: at {n} base samples the 95 % intervals are up to {width.max():.2f} "
                  f"wide ({table.input.iloc[worst]}): the indices are that uncertain, and may "
                  "fall outside [0, 1] or give S1 above ST; more base samples narrow them "
                  "(about as 1 / sqrt(n))", StudyWarning, stacklevel=3)


# the kinds of predict's row flags a study names (the text before any number)
_KIND = re.compile(r"^[^0-9(]*")


def _warn_flagged(flagged, total):
    """One warning saying how many of the study's evaluations predict flags,
    and the commonest kinds of flag (indices of such peaks are no better
    than the peaks)."""
    if not flagged:
        return
    from hipjax.population import StudyWarning

    kinds = collections.Counter(_KIND.match(part.strip()).group(0).strip() or part.strip()
                                for text in flagged for part in text.split("; "))
    common = "; ".join(f"{kind} ({count})" for kind, count in kinds.most_common(3))
    warnings.warn(f"sobol: predict flags {len(flagged)} of the {total} evaluations ({common}): "
                  "indices of flagged peaks are no better than the peaks", StudyWarning,
                  stacklevel=3)
