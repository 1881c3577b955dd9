"""Uncertainty: Gauss-Newton (Laplace) intervals and leave-one-study-out
cross-validation."""

from statistics import NormalDist

import numpy as np

from fitting import optimize as _optimize
from fitting.optimize import fit


def intervals(problem, result, level=0.95):
    """Intervals (default 95 %) of every fitted parameter from the residual Jacobian.

    Cov(z) = s^2 (J^T W J)^-1 in the fitted (transformed) coordinates, with
    s^2 = sum w r^2 / (n - p), n the distinct cases (distinct_cases); an
    interval z +- q sd, q the Student t quantile of the level with n - p
    degrees of freedom (s^2 is estimated from the residuals: at 6 degrees of
    freedom the quantile is 2.45, where the normal's 1.96 is a fifth
    narrower), maps back through
    the transform (so log-fitted parameters get multiplicative intervals),
    within the parameter's bounds. A parameter the cases cannot identify gets
    an infinite interval.

    Returns {name: (low, high)} and the covariance in z.
    """
    if not 0 < level < 1:
        raise ValueError(f"level {level} must be in (0, 1)")
    q = quantile(problem, level)
    z = np.asarray(result.z)
    j = np.asarray(problem.jacobian(z))
    w = np.asarray(problem.targets.weight)
    s2 = residual_variance(problem, z)
    jw = j * np.sqrt(w)[:, None]
    info = jw.T @ jw
    free = null_loads(info) > NULL_LOAD
    cov = s2 * np.linalg.pinv(info)
    out = {}
    for i, s in enumerate(problem.specs):
        sd = np.sqrt(cov[i, i]) if np.isfinite(cov[i, i]) else np.inf
        if free[i]:
            sd = np.inf
        lo, hi = z[i] - q * sd, z[i] + q * sd
        if np.isfinite(sd):
            # within the bounds, which the parameter cannot leave
            lo, hi = max(lo, float(problem.lower[i])), min(hi, float(problem.upper[i]))
        out[s.name] = (float(s.from_z(lo)), float(s.from_z(hi)))
    return out, cov


def quantile(problem, level):
    """The two-sided quantile of `level` for an interval whose scale s is
    estimated from n - p degrees of freedom (Student t; the normal's where
    there are none, when s^2 is NaN and the interval with it)."""
    dof = _dof(problem)
    if dof <= 0:
        return NormalDist().inv_cdf(0.5 + level / 2)
    from scipy.stats import t

    return float(t.ppf(0.5 + level / 2, dof))


def residual_variance(problem, z):
    """s^2 = sum w r^2 / (n - p) at z, n the distinct cases (a case given
    twice, the same inputs and target, is one measurement: it would halve the
    residual variance of an exact fit, to a zero width); NaN when n <= p."""
    r = np.asarray(problem.residuals(z))
    w = np.asarray(problem.targets.weight)
    dof = _dof(problem)
    return float(np.sum(w * r**2) / dof) if dof > 0 else np.nan


def _dof(problem):
    """n - p: the distinct cases less the fitted parameters."""
    return distinct_cases(problem) - len(problem.specs)


def other_minima(problem, result, ci, level=0.95):
    """Warnings for starts that ended as well as the best one, within what
    the intervals' own level admits (a loss at most q^2 s^2 / 2 above the
    best: the loss is half the weighted sum of squares, q the intervals'
    own Student t quantile), at a point outside the best's intervals: the data then hold
    more than one minimum, and intervals from the curvature at one of them
    understate the uncertainty."""
    if len(result.start_points) < 2:
        return []  # one start: nothing to compare (and no simulation for s^2)
    s2 = residual_variance(problem, result.z)
    if not np.isfinite(s2):
        return []
    q = quantile(problem, level)
    admitted = 0.5 * q**2 * s2
    notes = []
    gradients = result.start_gradients or [None] * len(result.starts)
    for (k, loss), z, gnorm in zip(result.starts, result.start_points, gradients):
        if not loss - result.loss <= admitted:
            continue
        values = dict(zip(problem.names, map(float, problem.values(z))))
        outside = [n for n in problem.names if n in ci
                   and not ci[n][0] <= values[n] <= ci[n][1]]
        if outside:
            shown = ", ".join(f"{n} {values[n]:.4g} (fitted {result.values[n]:.4g})"
                              for n in outside)
            # A gradient of exactly 0: the peaks do not depend on the
            # parameters there (a peak at contact, the damper's c v, or a
            # tissue past its wall), a plateau rather than a minimum.
            where = ("on a plateau (the loss's gradient is 0 there: the peaks do not depend "
                     "on the parameters) with a loss" if gnorm == 0 else
                     "at another minimum")
            notes.append(f"start {k + 1} ended {where} as good as the fit's "
                         f"(loss {loss:.4g} against {result.loss:.4g}), outside its "
                         f"{100 * level:.0f} % intervals: {shown}; the data do not pick "
                         "one, and the intervals, from the curvature at one minimum, are "
                         "too narrow")
    return notes


def repeated_rows(frame, labels):
    """Per row, whether it repeats an earlier row in every column but the
    `labels` (its ids, study, provenance)."""
    return frame.drop(columns=[c for c in labels if c in frame]).astype(str).duplicated() \
        .to_numpy()


def copies(problem):
    """Per case, whether it repeats an earlier case's inputs and target."""
    return repeated_rows(problem.cases, ("case_id", "study", "target_id"))


def distinct_cases(problem):
    """How many of the problem's cases differ in their inputs or target (a
    row given twice counts once)."""
    return int(np.sum(~copies(problem)))


# A fit is not identified when a parameter sits at (within this share of the
# range of) a bound, when its 95 % interval spans more than WIDE_DECADES
# decades (log-fitted) or more than half its allowed range (the others), or
# when the information matrix J^T W J is rank deficient (its smallest
# eigenvalue below RANK_TOLERANCE of its largest).
AT_BOUND = _optimize.AT_BOUND
WIDE_DECADES = 2.0
RANK_TOLERANCE = 1e-10
# A parameter whose unit vector has more than this share (the norm of its
# projection) in the information matrix's null space is mostly a direction
# the data do not see: its interval is unbounded and it is named. A parameter
# with a smaller share is mostly a combination the data fix (the stiffness at
# BMI 25 of cases at BMI 23: a share of 0.09 beside the free exponent's
# 0.996), and keeps the interval of that combination.
NULL_LOAD = 0.3


def null_loads(info):
    """Per parameter, the norm of its unit vector's projection onto the null
    space of the information matrix (eigenvalues at most RANK_TOLERANCE of
    the largest): 0 for a parameter the data fix, 1 for one they do not see."""
    eig, vec = np.linalg.eigh(info)
    top = max(float(eig.max()), 0.0)
    null = vec[:, eig <= RANK_TOLERANCE * top] if top > 0 else vec
    return np.sqrt(np.sum(null**2, axis=1))


def identification(problem, result, ci):
    """(identified, warnings naming the parameters) of a least-squares fit."""
    z = np.asarray(result.z)
    notes = []
    for i, s in enumerate(problem.specs):
        lo, hi = float(problem.lower[i]), float(problem.upper[i])
        if min(z[i] - lo, hi - z[i]) <= AT_BOUND * (hi - lo):
            side = "lower" if z[i] - lo <= hi - z[i] else "upper"
            notes.append(f"{s.name} ends on its {side} bound "
                         f"({s.lower if side == 'lower' else s.upper:g}): the data do not "
                         "hold it inside the bounds")
        a, b = ci[s.name]
        if not (np.isfinite(a) and np.isfinite(b)):
            notes.append(f"{s.name}: the 95 % interval is unbounded")
        elif s.transform == "log" and a > 0 and np.log10(b / a) > WIDE_DECADES:
            notes.append(f"{s.name}: the 95 % interval [{a:.3g}, {b:.3g}] spans "
                         f"{np.log10(b / a):.1f} decades")
        elif s.transform != "log" and b - a > 0.5 * (s.upper - s.lower):
            notes.append(f"{s.name}: the 95 % interval [{a:.3g}, {b:.3g}] spans more than "
                         "half its allowed range")
    j = np.asarray(problem.jacobian(z)) * np.sqrt(np.asarray(problem.targets.weight))[:, None]
    loads = null_loads(j.T @ j)
    if (loads > NULL_LOAD).any():
        names = [problem.specs[i].name for i in np.flatnonzero(loads > NULL_LOAD)]
        notes.append(f"the information matrix is rank deficient: the data fix combinations "
                     f"of the parameters, not each of {names}")
    notes += other_minima(problem, result, ci)
    return not notes, notes


def cross_validate(make_problem, cases, *, study_column="study", progress=False, **fit_kwargs):
    """Leave one study out: fit on the rest, predict the held-out cases.

    make_problem(train_cases) -> Problem; the held-out peaks come from the
    parameters fitted on the training cases. Parameters that only the held-out
    study could identify keep their initial values (make_problem decides).

    Returns a list of dicts: study, case index, target, predicted, rel_error.
    """
    rows = []
    for study in dict.fromkeys(cases[study_column]):
        held = cases[study_column] == study
        train = make_problem(cases[~held])
        result = fit(train, progress=progress, **fit_kwargs)
        test = make_problem(cases[held], base=train.params_at(result.z))
        peaks = np.asarray(test.peaks(test.z0))
        residuals = np.asarray(test.residuals(test.z0))
        for i, (pk, r) in enumerate(zip(peaks, residuals)):
            rows.append({"study": study, "index": int(np.flatnonzero(held)[i]),
                         "predicted_peak_N": float(pk), "rel_error": float(r)})
    return rows
