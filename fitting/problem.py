"""A calibration problem: cases with target peaks, free parameters, a loss.

Residual of case i (before weighting):
    relative: (F_i - T_i) / T_i           log: log(F_i / T_i)
    a range target [L, U] gives 0 inside it and the relative distance to the
    nearer end outside.
Loss = 0.5 sum_i w_i rho(r_i) + priors, rho(r) = r^2 ("relative", "log") or
the Huber function with knee `huber_delta` ("huber", robust to outliers).
"""

import jax
import jax.numpy as jnp
import numpy as np
import optax

import hipjax
from hipjax import model, options, tissue
from hipjax.subjects import Subjects, resolve

from fitting import spec as _spec

LOSSES = ("relative", "log", "huber")
CASE_COLUMNS = ("target_peak_N", "target_low_N", "target_high_N", "weight")


class Problem:
    """Peak-force targets for a set of cases under a parameter set.

    Arguments:
        cases: DataFrame with hipjax.predict input columns plus
            `target_peak_N` (or `target_low_N`/`target_high_N`), optional
            `weight` and `study`.
        params: the ParameterSet to start from, or its name ("lau2022").
        specs: the free parameters: ParameterSpecs, or names and groups as
            `hipjax fit --fit` takes them ("stiffness", "damping", "thickness",
            "stiffness_exponent_F", ...; "damping" frees the classes that hold
            a case), with default bounds and transforms.
        loss: "relative", "log" or "huber".
    """

    def __init__(self, cases, params, specs, *, loss="relative", huber_delta=0.1,
                 target_column="target_peak_N", spring_law=options.SPRING_LAW, dt=None):
        if loss not in LOSSES:
            raise ValueError(f"loss '{loss}' must be one of {list(LOSSES)}")
        self.cases = cases.reset_index(drop=True)
        if isinstance(params, str):
            params = hipjax.load_parameter_set(params)
        params, specs = _resolve_specs(params, self.cases, specs)
        self.params, self.specs = params, list(specs)
        self.names = [s.name for s in self.specs]
        self.loss_kind, self.huber_delta = loss, huber_delta
        allowed = CASE_COLUMNS + (target_column,)
        inputs, subjects, _, _, _ = hipjax.prepare(self.cases, parameter_set=params,
                                                   source="cases", allowed=allowed)
        self.subjects = Subjects(*map(jnp.asarray, subjects))
        self.targets, self.low, self.high, self.is_range = _targets(self.cases, target_column)
        w = self.cases["weight"].to_numpy(float) if "weight" in self.cases else np.ones(len(cases))
        self.weights = jnp.asarray(np.nan_to_num(w, nan=1.0))
        # Parameters move the peak time: leave room (and check peak_reached).
        base = model.gradient_config(model.config(
            inputs, dt=dt, spring=options.SPRING_FOR_GRADIENTS, spring_law=spring_law))
        self.cfg = base._replace(n_steps=int(1.5 * base.n_steps))
        self.lower = jnp.array([float(s.to_z(s.lower)) for s in self.specs])
        self.upper = jnp.array([float(s.to_z(s.upper)) for s in self.specs])
        self.z0 = jnp.array([float(s.to_z(s.initial)) for s in self.specs])

    def values(self, z):
        return [s.from_z(z[i]) for i, s in enumerate(self.specs)]

    def params_at(self, z):
        return _spec.apply(self.params, self.names, self.values(z))

    def simulate(self, z):
        """Results of every case at z."""
        inputs = resolve(self.subjects, self.params_at(z))
        return model.kernel(inputs, self.cfg)

    def peaks(self, z):
        return self.simulate(z).peak_force_N

    @property
    def data(self):
        """The targets and weights, passed to compiled functions as arguments so
        that new targets (say, a noisy replicate) reuse one compilation."""
        return (self.targets, self.low, self.high, self.is_range, self.weights)

    def residuals(self, z, data=None):
        """Unweighted residuals, one per case."""
        targets, low, high, is_range, _ = self.data if data is None else data
        f = self.peaks(z)
        if self.loss_kind == "log":
            point = jnp.log(f / targets)
        else:
            point = (f - targets) / targets
        below = (f - low) / low
        above = (f - high) / high
        ranged = jnp.where(f < low, below, jnp.where(f > high, above, 0.0))
        return jnp.where(is_range, ranged, point)

    def loss(self, z, data=None):
        data = self.data if data is None else data
        r = self.residuals(z, data)
        if self.loss_kind == "huber":
            # optax's Huber is 0.5 r^2 inside the knee: twice it continues r^2.
            rho = 2.0 * optax.losses.huber_loss(r, delta=self.huber_delta)
        else:
            rho = r**2
        total = 0.5 * jnp.sum(data[4] * rho)
        for i, s in enumerate(self.specs):
            if s.prior is not None:
                mean, sd = s.prior
                total = total + 0.5 * ((s.from_z(z[i]) - mean) / sd) ** 2
        # Bounds as a stiff penalty keep the optimisers (L-BFGS included)
        # unconstrained; a converged fit never touches it unless at a bound.
        outside = jnp.maximum(z - self.upper, 0.0) + jnp.maximum(self.lower - z, 0.0)
        return total + 1e4 * jnp.sum(outside**2)

    def set_targets(self, targets):
        """New point targets for the same cases (keeps the compiled functions)."""
        self.targets = jnp.asarray(targets, dtype=float)
        self.is_range = jnp.zeros_like(self.is_range)

    def jacobian(self, z):
        """d residuals / d z (n_cases x n_params), by forward mode: one JVP per
        parameter (on XLA:CPU, p separate JVPs through the scan run several
        times faster than jacfwd's p stacked tangents)."""
        jvp = _jvp_fn(self)
        z = jnp.asarray(z)
        return jnp.stack([jvp(z, jnp.zeros_like(z).at[i].set(1.0))
                          for i in range(z.size)], axis=1)


def _jvp_fn(problem):
    if not hasattr(problem, "_jvp"):
        problem._jvp = jax.jit(lambda z, t, data: jax.jvp(
            lambda y: problem.residuals(y, data), (z,), (t,))[1])
    return lambda z, t: problem._jvp(z, t, problem.data)


def _targets(cases, target_column):
    def column(name):
        return cases[name].to_numpy(float) if name in cases else np.full(len(cases), np.nan)
    point, low, high = column(target_column), column("target_low_N"), column("target_high_N")
    is_range = np.isnan(point) & ~np.isnan(low) & ~np.isnan(high)
    missing = np.isnan(point) & ~is_range
    if missing.any():
        i = int(np.argmax(missing))
        raise hipjax.InputError(f"no target: give {target_column} or target_low_N and "
                                "target_high_N", source="cases", row=i + 1, column=target_column)
    bad = (~is_range & (point <= 0)) | (is_range & ((low <= 0) | (high < low)))
    if bad.any():
        i = int(np.argmax(bad))
        raise hipjax.InputError("targets must be > 0 N (and low <= high)", source="cases",
                                row=i + 1, column=target_column)
    fill = np.where(is_range, 1.0, point)
    return (jnp.asarray(fill), jnp.asarray(np.nan_to_num(low, nan=1.0)),
            jnp.asarray(np.nan_to_num(high, nan=1.0)), jnp.asarray(is_range))


def _resolve_specs(params, cases, specs):
    """(params, ParameterSpecs): names and groups become default specs."""
    if all(isinstance(s, _spec.ParameterSpec) for s in specs):
        return params, specs
    names = []
    for item in specs:
        if isinstance(item, _spec.ParameterSpec):
            raise TypeError("give specs either all as ParameterSpecs or all as names")
        if item == "damping":
            if not params.has_damping:
                from fitting.classes import with_scheme
                params = with_scheme(params, "who4")
            names += damping_names_with_cases(params, cases)
        else:
            names += _spec.expand_groups(params, [item])
    names = list(dict.fromkeys(names))
    return params, _spec.default_specs(params, names)


def damping_names_with_cases(params, cases):
    """damping_<S>_<class> of the classes that hold at least one case without an
    explicit damping: the only damping entries the cases can identify."""
    names = []
    bmi = tissue.bmi(cases["height_m"].to_numpy(float), cases["mass_kg"].to_numpy(float))
    given = cases["tissue_damping_N_s_per_m"].notna().to_numpy() \
        if "tissue_damping_N_s_per_m" in cases else np.zeros(len(cases), bool)
    for sex, b, g in zip(cases["sex"], bmi, given):
        if not g:
            names.append("damping_" + params.class_label(tissue.SEXES[str(sex).upper()[0]], b))
    return list(dict.fromkeys(sorted(names)))
