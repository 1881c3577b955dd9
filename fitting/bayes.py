"""Bayesian calibration of the tissue regressions against the calibration
targets (data/calibration_targets.csv), with numpyro's NUTS.

Why numpyro: its NUTS runs a whole chain (warm-up included) inside one compiled
loop, vectorises chains into one batch (`chain_method="vectorized"`, which on
a 2-core CPU turns four chains into one simulation of four times the subjects),
and ships the diagnostics (split R-hat, effective sample size) and the
predictive machinery; blackjax would need all three written around it.

The model (priors centred on the base set, lau2022 by default):

    K_s(BMI) = K_base,s(BMI) exp(log_k_s + dexp_s log(BMI / 25))  per sex s
    c        = c_base exp(log_c)                 (the whole damping table)
    log_k_s ~ N(0, 0.5)       a factor 1.65 per SD on the stiffness at BMI 25
    dexp_s  ~ N(0, 0.5)       a change of the BMI exponent, pivoting at BMI 25
    log_c   ~ N(0, 0.7)       a factor 2 per SD on the damping
    sigma_model ~ HalfNormal(0.2)      relative model error of a measurement
    sigma_attenuation ~ HalfNormal(5)  its analogue for attenuations, in pp
    sigma_input ~ HalfNormal(0.2)      that of an input sub-model (thickness,
                                       velocity, effective mass; no study effect)
    tau ~ HalfNormal(0.2), u_study = tau z_study, z ~ N(0, 1): a study's set-up
        shifts all its forces and stiffnesses by the same factor exp(u)

Likelihood: for forces, stiffnesses and times, log y ~ N(log f(theta) + u_study,
sqrt(s^2 + sigma_model^2)) with s = the target's sd / value (its own
uncertainty: a group mean's standard error, or the printed spread where no n
is printed, as the target's `assumption` says; 0 where none is reported); for
attenuations, which are ratios within a study (so the study's factor cancels), y ~ N(f(theta),
sqrt(SD^2 + sigma_attenuation^2)).

The gradient of the log density comes from forward mode (one jacfwd of the
five physical parameters through the scans, wrapped in a custom VJP), which is
cheaper than reverse mode through a 3,000-step scan (benchmarks/bayes.py).
"""

import dataclasses
import functools
import os
import sys
import time
import warnings

import jax
import jax.numpy as jnp
from jax.flatten_util import ravel_pytree
import numpy as np
import pandas as pd

import hipjax
from hipjax import runner, options, tissue
from hipjax.errors import InputError

from fitting import observe

PHYSICAL = ("log_k_F", "log_k_M", "dexp_F", "dexp_M", "log_c")
# The laws' own parameters: the bottoming term's steepness beta (times K,
# log_beta ~ N(0, 1): a factor e per SD around 1) and the power law's
# exponent n = 1 + power_n1, power_n1 ~ HalfNormal(0.5) (from the linear
# spring of the pelvis-release literature up); the series law's skeletal
# stiffness, the base set's times exp(log_ks), log_ks ~ N(0, 1) (the base
# value is an assumption: data/parameters.csv).
LAW_PARAMETERS = {"nested": (), "stage": (), "bottoming": ("log_beta",),
                  "power": ("log_beta", "power_n1"), "series": ("log_ks",)}
# The input sub-models, where data/calibration_targets.csv touches them: the
# soft-tissue thickness (the Table 1 line times exp(log_t) per sex), the
# jack-knife's effective-mass fraction (times exp(log_m_jk)), the video
# fall's velocity (times exp(log_v_video)).
INPUT_PARAMETERS = ("log_t_F", "log_t_M", "log_m_jk", "log_v_video")
PRIOR_SD = {"log_k_F": 0.5, "log_k_M": 0.5, "dexp_F": 0.5, "dexp_M": 0.5, "log_c": 0.7,
            "sigma_model": 0.2, "sigma_attenuation": 5.0, "tau": 0.2,
            "log_beta": 1.0, "power_n1": 0.5, "log_ks": 1.0, "log_t_F": 0.5, "log_t_M": 0.5,
            "log_m_jk": 0.2, "log_v_video": 0.3, "sigma_input": 0.2}
HALF_NORMAL = ("power_n1",)
# Per simulated subject, the factors the parameters set (columns of
# log_factors): log stiffness, log damping, log thickness, log effective
# mass, log velocity; and the law's beta (log), n - 1 and log skeletal stiffness.
FACTORS = ("k", "c", "t", "m", "v", "beta", "n1", "ks")


def parameter_names(law=options.SPRING_LAW, inputs=False):
    """The calibrated parameters of a model: PHYSICAL, the law's, and with
    inputs the input sub-models'."""
    law = options.parse(options.SpringLaw, law, "spring_law").value
    return PHYSICAL + LAW_PARAMETERS[law] + (INPUT_PARAMETERS if inputs else ())
PIVOT_BMI = 25.0
# The plan (runner.plan) is made once, for stiffness and damping up to
# PLAN_FACTOR times (and down to 1/PLAN_FACTOR of) those of its centre, more
# than 2 prior SDs either way: the end time of the softest, the step of the
# stiffest; draws outside are flagged (plan_check). The centre is the base set
# for the MAP fit and the MAP for the sampler (`centred`), so that the
# sampler's steps fit the posterior rather than the whole prior.
PLAN_FACTOR = 3.0
# The calibration's time steps: 2e-4 s, and for the subjects whose light
# floors need a finer one, FINE_RELAX levels (factors of 2) coarser than the
# general criterion (runner.step_levels) asks for. Against steps four times
# finer with no relaxation, the targets differ by at most 7e-5 relative
# (forces, stiffnesses) and 5e-4 pp (attenuations) at the MAP fit's plan over
# the prior and at the sampler's plan over the posterior (benchmarks/bayes.py),
# some thousand times below the smallest likelihood scale. The smooth spring
# (softplus width 1e-5 m) keeps the log density differentiable everywhere.
CALIBRATION_DT_S = 2e-4
FINE_RELAX = 1
# The body's own mode on its tissue: the general criterion holds it to a
# period error of (w dt)^2 / 12 <= 1e-5 (runner.BODY_FREQUENCY_STEPS). The
# calibration runs it BODY_RELAX levels coarser still (runner.plan's
# body_relax; with FINE_RELAX a period error up to 6.4e-4 at the plan's
# stiffest corner). Under the nested and series laws that puts every rigid
# floor at 2e-4 s: the sampler's two-chain gradient 9-12 % cheaper (series 6.37
# -> 5.61 ms, nested 3.65 -> 3.31 ms; `python benchmarks/bayes_laws.py`), the
# targets within 8.3e-5 relative and 3.5e-4 pp of dt / 4 without either
# relaxation (tests/test_bayes.py holds the series law to it). A law
# that bottoms out stiffens near the thickness, up to 32 times the nested
# law's steps under the general criterion; its rows run BODY_RELAX levels
# coarser too (a period error up to 16 times larger), never coarser than the
# nested law's plan: a gradient 3x cheaper. Against the general criterion's
# steps the targets differ by at most 5e-4 (bottoming) and 5.7e-4 (power)
# relative and 3e-3 pp at draws over the prior (`python
# benchmarks/bayes_laws.py`), some 300 times below the likelihood's scales
# (sigma_model ~ 0.2).
BODY_RELAX = 2


@dataclasses.dataclass(frozen=True, eq=False)
class Calibration:
    """A targets table made ready to simulate: design, base inputs, plan."""

    targets: pd.DataFrame
    design: observe.Design
    params: object
    inputs: object          # ModelInputs of design.subjects under params
    sex: np.ndarray         # 0 F, 1 M per simulated subject
    log_bmi_ratio: np.ndarray
    plan: object            # runner.Plan of the simulated subjects
    study: np.ndarray       # study index of each target
    studies: tuple
    log_target: np.ndarray  # bool per target: likelihood on a log scale
    value: np.ndarray
    scale: np.ndarray       # reported spread: relative (log targets) or absolute
    fine_relax: int = FINE_RELAX
    dt: float = CALIBRATION_DT_S
    contact: str = "kelvin_voigt"
    centre: tuple | None = None   # theta the step plan is centred on (None: base set)
    law: str = "nested"           # the tissue's spring law
    names: tuple = PHYSICAL       # the calibrated parameters, in theta's order
    fall: np.ndarray | None = None  # fall code per simulated subject
    input_target: np.ndarray | None = None  # bool per target: an input sub-model's
    # the subjects some force, stiffness or attenuation needs simulated (an
    # input sub-model's target needs its subject's inputs only); None: all
    simulated: np.ndarray | None = None
    body_relax: int = BODY_RELAX  # the body's mode this many levels coarser still

    @property
    def n_targets(self):
        return len(self.value)

    @property
    def factors(self):
        """The FACTORS the parameters move (the rest stay at the base set's)."""
        out = ["k", "c"]
        if "log_t_F" in self.names:
            out += ["t", "m", "v"]
        if "log_beta" in self.names:
            out.append("beta")
        if "power_n1" in self.names:
            out.append("n1")
        if "log_ks" in self.names:
            out.append("ks")
        return tuple(out)


# How data/parameter_sets.csv marks a set that hipjax fitted to data.
FITTED_BY_HIPJAX = ("fitted", "recovered-by-fit")


def reused_targets(parameter_set, targets):
    """A warning (or None) where the priors would be centred on a set that was
    itself fitted to data (a fit result, or a stored set hipjax fitted): the
    targets it was fitted to count twice, and the posterior is too narrow.
    Names how many of `targets` (by target_id) were among its data, where
    that is known: a fit result's residuals, or data/calibration_targets.csv
    for the stored sets fitted to it."""
    import json

    from hipjax import data

    params = hipjax.load_parameter_set(parameter_set) if isinstance(parameter_set, str) \
        else parameter_set
    ids = set(pd.Series(targets["target_id"]).astype(str))
    if params.fit_file:
        try:
            rows = json.loads(open(params.fit_file).read()).get("residuals", [])
            fitted_on = {str(r["target_id"]) for r in rows if "target_id" in r}
        except (OSError, ValueError, TypeError, AttributeError):
            fitted_on = set()
        what = f"the fit result {params.fit_file}"
    else:
        sets = data.load_parameter_sets().set_index("parameter_set")
        if params.stored_name not in sets.index or \
                sets.loc[params.stored_name, "obtained"] not in FITTED_BY_HIPJAX:
            return None
        row = sets.loc[params.stored_name]
        source = str(row["source"])
        fitted_on = (set(data.load_calibration_targets()["target_id"].astype(str))
                     if "calibration_targets.csv" in source + str(row["description"])
                     else set())
        what = f"the set {params.stored_name}, which hipjax fitted ({source})"
    shared = sorted(ids & fitted_on)
    count = (f"{len(shared)} of these {len(ids)} targets were among its data "
             f"({shared[:5]}{'...' if len(shared) > 5 else ''})" if shared else
             "where these targets were among its data")
    return (f"the priors are centred on {what}: {count}, they count twice and the "
            "posterior is too narrow; centre them on a set not fitted to these data "
            "(the default, lau2022, holds the paper's regressions)")


def prepare(targets, parameter_set="lau2022", *, dt=None, contact=None,
            fine_relax=FINE_RELAX, law=None, inputs=False, body_relax=BODY_RELAX):
    """A Calibration of a targets frame (data/calibration_targets.csv's schema),
    under the tissue contact law `contact` (hipjax.tissue.CONTACTS; default:
    the parameter set's), at the
    time step dt (default CALIBRATION_DT_S) and, for light floors, the step
    fine_relax levels coarser than the general criterion's (0: that step), and
    the body's own mode body_relax levels coarser still (0: fine_relax's).
    law: the tissue's spring law (default: the parameter set's); inputs:
    calibrate the input sub-models too (INPUT_PARAMETERS).
    targets may also be a measurements file's path or frame (the columns
    `hipjax fit --template` writes): fitting.experiments.read reads it."""
    calibrate_inputs = bool(inputs)
    if isinstance(targets, dict):
        targets = pd.DataFrame(targets)
    source = targets.attrs.get("source", "targets") if isinstance(targets, pd.DataFrame) \
        else "targets"
    if not isinstance(targets, pd.DataFrame) or "protocol" not in targets.columns:
        from fitting import experiments

        if not isinstance(targets, pd.DataFrame):
            source = str(targets)
        targets = experiments.read(targets)
    targets = targets.reset_index(drop=True)
    for column in ("value", "quantity", "study"):
        if column not in targets:
            raise InputError(f"no column '{column}': a targets frame has the columns of "
                             "data/calibration_targets.csv (or `hipjax fit --template`'s)",
                             source=source)
    bad = np.flatnonzero(~np.isfinite(pd.to_numeric(targets["value"], errors="coerce")
                                      .to_numpy(float)))
    if bad.size:
        raise InputError("the measured value is missing or not a finite number",
                         source=source, row=int(bad[0]) + 1, column="value")
    des = observe.design(targets)
    params = hipjax.load_parameter_set(parameter_set) if isinstance(parameter_set, str) \
        else parameter_set
    try:
        inputs, subjects, _, _, _ = hipjax.prepare(des.subjects, parameter_set=params,
                                                   source=source)
    except InputError as err:
        # the design's subject named by the first target (a file row) that simulates it
        row = None
        if err.row is not None:
            uses = (np.asarray(des.weights) != 0) | (np.asarray(des.ref_weights) != 0)
            first = np.flatnonzero(uses[:, err.row - 1])
            row = int(first[0]) + 1 if first.size else None
        raise InputError(err.detail, source=source, row=row, column=err.column) from None
    sex = np.asarray(subjects.sex, int)
    bmi = np.asarray(tissue.bmi(np.asarray(subjects.height_m), np.asarray(subjects.mass_kg)))
    dt = CALIBRATION_DT_S if dt is None else float(dt)
    law = options.parse(options.SpringLaw, law or params.spring_law, "spring_law").value
    contact = options.parse(options.Contact, contact or params.contact, "contact").value
    if law in ("bottoming", "power"):
        # The bottoming term's starting steepness: beta = 1 (log_beta's prior median).
        inputs = inputs._replace(densification_factor=jnp.ones_like(inputs.thickness_m))
    inputs_only = np.isin(targets["quantity"], observe.INPUT_QUANTITIES)
    needed = (des.weights[~inputs_only] > 0).any(axis=0) | \
        (des.ref_weights[~inputs_only] > 0).any(axis=0)
    simulated = None if needed.all() else np.flatnonzero(needed)
    plan = _plan(_subset(inputs, simulated), dt, contact, fine_relax, law, body_relax) \
        if needed.any() else None
    studies = tuple(dict.fromkeys(targets["study"]))
    value = targets["value"].to_numpy(float)
    sd = np.nan_to_num(targets["sd"].to_numpy(float), nan=0.0)
    log_target = np.isin(targets["quantity"], observe.LOG_QUANTITIES)
    if np.any(value[log_target] <= 0):
        raise ValueError("forces, stiffnesses and times must be > 0")
    scale = np.where(log_target, sd / np.where(log_target, value, 1.0), sd)
    input_target = np.isin(targets["quantity"], observe.INPUT_QUANTITIES)
    return Calibration(targets, des, params, inputs, sex, np.log(bmi / PIVOT_BMI), plan,
                       np.array([studies.index(s) for s in targets["study"]]), studies,
                       log_target, value, scale, int(fine_relax), dt, contact, law=law,
                       names=parameter_names(law, calibrate_inputs),
                       fall=np.asarray(subjects.fall, int),
                       input_target=input_target, simulated=simulated,
                       body_relax=int(body_relax))


def _subset(tree, index):
    return tree if index is None else jax.tree.map(lambda x: x[index], tree)


def centred(cal, theta):
    """cal with its time steps planned around theta (cal.names order) instead
    of the base set: PLAN_FACTOR times theta's stiffness and damping."""
    theta = tuple(float(x) for x in np.asarray(theta))
    stiff = scaled_inputs(cal, np.asarray(theta))
    plan = None if cal.plan is None else \
        _plan(_subset(stiff, cal.simulated), cal.dt, cal.contact, cal.fine_relax, cal.law,
              cal.body_relax)
    return dataclasses.replace(cal, plan=plan, centre=theta)


def _plan(centre, dt, contact=options.CONTACT, fine_relax=FINE_RELAX, law=options.SPRING_LAW,
          body_relax=BODY_RELAX):
    """The plan of the calibration's subjects around `centre` (ModelInputs):
    it holds for stiffness and damping within PLAN_FACTOR of the centre's,
    with light floors fine_relax levels coarser than the general criterion
    and the body's own mode body_relax levels coarser still (BODY_RELAX),
    for forward-mode derivatives (the sampler's gradient). A law that bottoms
    out is planned at the steps simulate_batch chooses for the compressions
    the centre and its stiffest and softest corners reach (at the centre's
    bottoming steepness: draws much steeper are flagged by plan_check)."""
    cfg = runner.config(centre, dt=dt, spring="smooth", contact=contact, spring_law=law)
    cover = runner.within(centre, PLAN_FACTOR)
    if not tissue.bottoms_out(law):
        return runner.plan(centre, cfg, derivative="forward", cover=cover, relax=fine_relax,
                           body_relax=body_relax)
    corners = [centre] + [c for c, _ in cover]
    levels = np.max([runner.levels_of(runner.simulate_batch(c, cfg, progress=False).time_step_s,
                                     dt) for c in corners], axis=0)
    nested = runner.plan(centre, cfg._replace(spring_law=options.SPRING_LAW), derivative="forward",
                        cover=cover, relax=fine_relax, body_relax=body_relax).level
    levels = np.maximum(levels - int(fine_relax) - int(body_relax), nested)
    return runner.plan(centre, cfg, derivative="forward", cover=cover, levels=levels)


def _fine_level(level, fine_relax):
    """The step level a light floor runs at: the criterion's, fine_relax coarser."""
    return np.maximum(np.asarray(level, int) - int(fine_relax), 0)


def log_factors(cal, theta):
    """Per simulated subject, its factors (n, len(cal.factors)) at theta
    (cal.names order): the log of its stiffness and damping factors, and as
    the model has them, of its thickness, effective mass and velocity, and
    the law's log beta and n - 1.

    theta: an array of the coefficients in cal.names order, or {name: value}
    (map_fit's values, say)."""
    if isinstance(theta, dict):
        missing = [n for n in cal.names if n not in theta]
        if missing:
            raise ValueError(f"theta has no {missing}: give {list(cal.names)}")
        theta = jnp.stack([jnp.asarray(theta[n]) for n in cal.names])
    theta = jnp.asarray(theta)
    if theta.shape != (len(cal.names),):
        raise ValueError(f"theta of shape {theta.shape}: give the {len(cal.names)} "
                         f"coefficients {list(cal.names)}, in that order")
    at = {name: theta[i] for i, name in enumerate(cal.names)}
    sex = jnp.asarray(cal.sex)
    log_k = theta[sex] + theta[2 + sex] * cal.log_bmi_ratio
    cols = {"k": log_k, "c": jnp.broadcast_to(at["log_c"], log_k.shape)}
    zero = jnp.zeros_like(log_k)
    if "t" in cal.factors:
        from hipjax import fall

        code = jnp.asarray(cal.fall)
        cols["t"] = jnp.where(sex == 1, at["log_t_M"], at["log_t_F"])
        cols["m"] = jnp.where((code == fall.JACKKNIFE) | (code == fall.VIDEO),
                              at["log_m_jk"], zero)
        cols["v"] = jnp.where(code == fall.VIDEO, at["log_v_video"], zero)
    if "beta" in cal.factors:
        cols["beta"] = zero + at["log_beta"]
    if "n1" in cal.factors:
        cols["n1"] = zero + at["power_n1"]
    if "ks" in cal.factors:
        cols["ks"] = zero + at["log_ks"]
    return jnp.stack([cols[f] for f in cal.factors], axis=1)


def scaled_inputs(cal, theta):
    """The base inputs at theta."""
    return _scaled(cal, cal.inputs, log_factors(cal, theta))


def _scaled(cal, inputs, factors):
    """inputs moved by the factors (n, len(cal.factors)): rows whose input
    the target gives (a measured velocity or mass) keep it."""
    col = {f: factors[:, i] for i, f in enumerate(cal.factors)}
    p = inputs._replace(stiffness_N_per_m=inputs.stiffness_N_per_m * jnp.exp(col["k"]),
                        damping_N_s_per_m=inputs.damping_N_s_per_m * jnp.exp(col["c"]))
    if "t" in col:
        p = p._replace(thickness_m=p.thickness_m * jnp.exp(col["t"]),
                       effective_mass_kg=p.effective_mass_kg * jnp.exp(col["m"]),
                       velocity_m_s=p.velocity_m_s * jnp.exp(col["v"]))
    if "beta" in col:
        p = p._replace(densification_factor=jnp.exp(col["beta"]))
    if "n1" in col:
        p = p._replace(power_exponent=1.0 + col["n1"])
    if "ks" in col:
        p = p._replace(skeletal_stiffness_N_per_m=inputs.skeletal_stiffness_N_per_m
                       * jnp.exp(col["ks"]))
    return p


def _run(cal, factors):
    """(peak, max compression, time to peak, peak reached) per subject (1,
    1, 0, True for a subject no simulated target needs). factors (n, F), or
    (B, n, F): B sets of factors (a sampler's chains) run as one batch of
    B n subjects (runner.repeated), each output then (B, n)."""
    stacked = factors.ndim == 3
    copies = factors.shape[0] if stacked else 1
    n = factors.shape[-2]
    size = copies * n
    fill = (jnp.ones(size), jnp.ones(size), jnp.zeros(size), jnp.ones(size, bool))
    if cal.plan is None:
        out = fill
    else:
        inputs = cal.inputs
        simulated = cal.simulated
        if copies > 1:
            inputs = jax.tree.map(lambda x: jnp.tile(x, copies) if jnp.ndim(x) == 1 else x,
                                  inputs)
            if simulated is not None:
                simulated = (n * np.arange(copies)[:, None] + simulated[None, :]).ravel()
        p = _scaled(cal, inputs, factors.reshape(size, factors.shape[-1]))
        res = runner.run(runner.repeated(cal.plan, copies), _subset(p, simulated))
        out = (res.peak_force_N, res.max_compression_m, res.time_to_peak_s, res.peak_reached)
        if simulated is not None:
            out = tuple(f.at[simulated].set(x) for f, x in zip(fill, out))
    return tuple(x.reshape(copies, n) for x in out) if stacked else out


def simulate(cal, theta):
    """(peak, max compression, time to peak, peak reached) of every simulated
    subject at theta; traceable."""
    return _run(cal, log_factors(cal, theta))


def _stacked_under_vmap(fn):
    """fn(factors) -> a tuple of arrays whose leading axis is the subjects',
    with a vmap rule that runs the mapped factor sets as one batch of
    subjects (_run's (B, n, F) form) instead of mapping the simulation's
    early-exit loops over the sets: four chains' gradient 1.5x faster under
    the series law (`python benchmarks/bayes.py --law series`), numpyro's
    vectorised sampling 1.8x (docs/calibration.md). Results equal the mapped
    ones to rounding (tests/test_bayes.py)."""
    from jax.custom_batching import custom_vmap

    wrapped = custom_vmap(fn)

    @wrapped.def_vmap
    def rule(axis_size, in_batched, factors):
        out = fn(factors)   # factors (B, n, F) where mapped
        return out, jax.tree.map(lambda _: in_batched[0], out)

    return wrapped


def _responses(cal):
    """factors -> (peak, max compression, time to peak), with a JVP rule that
    uses the structure of the batch: subject i depends on its own factors
    only, so one stacked forward-mode tangent per factor column (all
    subjects' log_k, all log_c, ...) gives every subject's derivatives,
    whatever the number of parameters above; the rule is linear in the
    tangents, so reverse mode transposes it. Vectorised over sets of factors
    (chains), both run the sets as one batch of subjects
    (_stacked_under_vmap)."""

    def run(factors):
        return _run(cal, factors)[:3]

    def pushed(factors):
        # (values, per factor column the derivatives (F, ..., n))
        def push(e):
            return jax.jvp(run, (factors,), (jnp.broadcast_to(e, factors.shape),))

        value, derivatives = jax.vmap(push, out_axes=(None, 0))(jnp.eye(factors.shape[-1]))
        if factors.ndim == 3:  # (F, B, n) -> (B, F, n): the set's axis leads
            derivatives = tuple(jnp.swapaxes(d, 0, 1) for d in derivatives)
        return value, derivatives

    primal, tangents = _stacked_under_vmap(run), _stacked_under_vmap(pushed)

    @jax.custom_jvp
    def f(factors):
        return primal(factors)

    @f.defjvp
    def f_jvp(primals, tangents_in):
        (factors,), (t,) = primals, tangents_in
        value, derivatives = tangents(factors)
        return value, tuple(jnp.einsum("jn,nj->n", d, t) for d in derivatives)

    return f


def _observed(cal, factors, peak, comp, t_peak):
    p = _scaled(cal, cal.inputs, factors)
    return observe.observe(cal.design, peak, comp, t_peak, p.effective_mass_kg,
                           p.velocity_m_s, p.thickness_m)


def predictor(cal):
    """theta -> the predicted value of every target (traceable, with the
    forward-mode derivatives of _responses)."""
    responses = _responses(cal)

    def f(theta):
        factors = log_factors(cal, theta)
        return _observed(cal, factors, *responses(factors))
    # Compiled as one program: numpyro runs the model once outside any trace
    # (to find its sites and a valid start), which would otherwise execute,
    # and compile, the simulation operation by operation.
    return jax.jit(f)


def predict(cal, theta):
    """The predicted value of every target at theta (zeros: the prepared
    parameter set itself), differentiable by plain JAX in forward mode
    (jax.jacfwd, jax.jvp: the simulation's early exit is a while loop,
    which reverse mode cannot pass): the reference for predictor's
    forward-mode rule, and the path without gradients."""
    factors = log_factors(cal, theta)
    return _observed(cal, factors, *_run(cal, factors)[:3])


def _prior(name):
    import numpyro.distributions as dist

    if name in HALF_NORMAL:
        return dist.HalfNormal(PRIOR_SD[name])
    return dist.Normal(0.0, PRIOR_SD[name])


def _sites(cal):
    """Indices of the targets of each likelihood site: forces, stiffnesses and
    times (log scale, model error sigma_model), the input sub-models' (log
    scale, sigma_input), attenuations (absolute, sigma_attenuation)."""
    inputs = cal.input_target if cal.input_target is not None else \
        np.zeros(cal.n_targets, bool)
    return (np.flatnonzero(cal.log_target & ~inputs), np.flatnonzero(cal.log_target & inputs),
            np.flatnonzero(~cal.log_target))


def target_log_likelihood(cal, pred, sigma, sigma_att, sigma_input, tau, z):
    """The log density of every target at one draw (predictions pred and
    the draw's error scales and study effects): the terms of numpyro_model's
    likelihood, one per target (for PSIS-LOO)."""
    from jax.scipy.stats import norm

    log_sim, log_in, att = _sites(cal)
    out = jnp.zeros(cal.n_targets)
    for idx, spread, effect in ((log_sim, sigma, tau), (log_in, sigma_input, 0.0)):
        if idx.size:
            mu = jnp.log(pred[idx]) + effect * z[cal.study[idx]]
            scale = jnp.sqrt(cal.scale[idx] ** 2 + spread**2)
            out = out.at[idx].set(norm.logpdf(jnp.log(cal.value[idx]), mu, scale))
    if att.size:
        scale = jnp.sqrt(cal.scale[att] ** 2 + sigma_att**2)
        out = out.at[att].set(norm.logpdf(cal.value[att], pred[att], scale))
    return out


def numpyro_model(cal, predict=None):
    """The hierarchical model (see the module docstring) as a numpyro model."""
    import numpyro
    import numpyro.distributions as dist

    predict = predictor(cal) if predict is None else predict
    log_y = jnp.log(jnp.where(cal.log_target, cal.value, 1.0))
    log_sim, log_in, att_idx = _sites(cal)
    n_studies = len(cal.studies)

    def fn():
        theta = jnp.stack([numpyro.sample(name, _prior(name)) for name in cal.names])
        sigma = numpyro.sample("sigma_model", dist.HalfNormal(PRIOR_SD["sigma_model"]))
        sigma_att = numpyro.sample("sigma_attenuation",
                                   dist.HalfNormal(PRIOR_SD["sigma_attenuation"]))
        if log_in.size:
            sigma_in = numpyro.sample("sigma_input", dist.HalfNormal(PRIOR_SD["sigma_input"]))
        tau = numpyro.sample("tau", dist.HalfNormal(PRIOR_SD["tau"]))
        # Study effects that sum to zero: their common part is the stiffness
        # scale's (a ridge between the two otherwise slows the sampler).
        z = numpyro.sample("study_z", dist.ZeroSumNormal(1.0, event_shape=(n_studies,)))
        pred = predict(theta)
        # An input's measurement (a thickness, a velocity) is its own study's:
        # no set-up effect, which one number could not tell from the input.
        for site, idx, spread, effect in (
                ("log_y", log_sim, sigma, tau),
                ("log_input", log_in, sigma_in if log_in.size else None, 0.0)):
            if idx.size:
                mu = jnp.log(pred[idx]) + effect * z[cal.study[idx]]
                scale = jnp.sqrt(cal.scale[idx] ** 2 + spread**2)
                numpyro.sample(site, dist.Normal(mu, scale), obs=log_y[idx])
        if att_idx.size:
            scale = jnp.sqrt(cal.scale[att_idx] ** 2 + sigma_att**2)
            numpyro.sample("attenuation", dist.Normal(pred[att_idx], scale),
                           obs=jnp.asarray(cal.value[att_idx]))
    return fn


@dataclasses.dataclass
class Posterior:
    samples: dict           # site -> (chains, draws, ...) array
    summary: pd.DataFrame   # mean, sd, 2.5 %, 97.5 %, r_hat, ess per coefficient
    divergences: int
    map_values: dict
    wall_time_s: float
    sampling_time_s: float
    studies: tuple
    mean_leapfrog_steps: float
    calibration: object = None   # the Calibration sampled (its plan centred on the MAP)

    def flat(self, name):
        x = np.asarray(self.samples[name])
        return x.reshape((-1,) + x.shape[2:])


# L-BFGS stops where the gradient's norm in the unconstrained space falls
# below this (the mode), or after `steps` iterations (then not converged).
MAP_GRADIENT_TOL = 1e-6
# A model error scale below this at the mode (0.1 % of a measurement, below
# any measurement's precision) with rows that carry no sd of their own: the
# fit reproduces those rows exactly and the density grows without bound as
# sigma_model -> 0, so the "mode" is an artefact of where L-BFGS stopped.
COLLAPSED_SIGMA = 1e-3


class MapFit(tuple):
    """map_fit's result: the pair (values by site, {site: value}; the same
    in numpyro's unconstrained space), as `values, unconstrained =
    map_fit(cal)` unpacks it, with the L-BFGS iterations taken
    (`iterations`) and the gradient's norm where it stopped
    (`gradient_norm`)."""

    def __new__(cls, values, unconstrained, iterations, gradient_norm):
        self = super().__new__(cls, (values, unconstrained))
        self.iterations, self.gradient_norm = int(iterations), float(gradient_norm)
        return self

    @property
    def values(self) -> dict:
        return self[0]

    @property
    def unconstrained(self) -> dict:
        return self[1]

    @property
    def converged(self) -> bool:
        """Whether L-BFGS stopped on its gradient tolerance (not its cap)."""
        return self.gradient_norm < MAP_GRADIENT_TOL


def map_fit(cal, *, steps=200, predict=None, progress=False) -> MapFit:
    """The posterior mode by L-BFGS (optax) in numpyro's unconstrained space:
    the fast path, and the sampler's start. Returns a MapFit (its
    `converged` is False where the iterations ran out first). progress:
    print the iteration and the negative log density on stderr (at most
    every two seconds, from inside the compiled loop)."""
    import optax
    from numpyro.infer import init_to_median
    from numpyro.infer.util import initialize_model

    fn = numpyro_model(cal, predict)
    # The start's gradient is not checked here (numpyro would take it op by
    # op, several seconds from a cold compilation cache); a non-finite one
    # shows in the fit's end point, which is checked below.
    info = initialize_model(jax.random.PRNGKey(0), fn, init_strategy=init_to_median,
                            validate_grad=False)
    potential, postprocess = info.potential_fn, info.postprocess_fn
    flat, unravel = ravel_pytree(info.param_info.z)
    opt = optax.lbfgs()

    def fun(x):
        return potential(unravel(x))

    shown = [time.perf_counter()]

    def show(count, value):
        now = time.perf_counter()
        if now - shown[0] >= 2.0:
            shown[0] = now
            print(f"map: L-BFGS iteration {int(count)}, -log density {float(value):.6g}",
                  file=sys.stderr, flush=True)

    def body(carry):
        x, state = carry
        value, grad = optax.value_and_grad_from_state(fun)(x, state=state)
        if progress:
            jax.debug.callback(show, optax.tree_utils.tree_get(state, "count"), value)
        updates, state = opt.update(grad, state, x, value=value, grad=grad, value_fn=fun)
        return optax.apply_updates(x, updates), state

    def running(carry):
        count = optax.tree_utils.tree_get(carry[1], "count")
        grad = optax.tree_utils.tree_get(carry[1], "grad")
        far = optax.tree_utils.tree_norm(grad) >= MAP_GRADIENT_TOL
        return (count == 0) | ((count < steps) & far)

    if progress:
        print("map: compiling the posterior's log density and its gradient...",
              file=sys.stderr, flush=True)
    x, state = jax.jit(lambda x0: jax.lax.while_loop(running, body, (x0, opt.init(x0))))(flat)
    count = int(optax.tree_utils.tree_get(state, "count"))
    norm = float(optax.tree_utils.tree_norm(optax.tree_utils.tree_get(state, "grad")))
    if progress:
        above = "" if norm < MAP_GRADIENT_TOL else f", above its tolerance {MAP_GRADIENT_TOL:g}"
        print(f"map: L-BFGS done after {count} iterations (|gradient| {norm:.2g}{above})",
              file=sys.stderr, flush=True)
    if not np.all(np.isfinite(np.asarray(x))):
        raise ValueError("the MAP fit ended on non-finite values: the posterior's gradient is "
                         "not finite at its start (the prior median) or along the way")
    unconstrained = unravel(x)
    return MapFit({k: np.asarray(v) for k, v in postprocess(unconstrained).items()},
                  unconstrained, count, norm)


def collapsed_error(cal, sigma_model) -> str | None:
    """A warning where the model error scale went to about 0 with rows that
    have no sd of their own (COLLAPSED_SIGMA), else None."""
    bare = np.flatnonzero(np.asarray(cal.scale) == 0)
    if not bare.size or not float(sigma_model) < COLLAPSED_SIGMA:
        return None
    ids = cal.targets["target_id"].iloc[bare].tolist()
    return (f"the model error sigma_model went to {float(sigma_model):.2g} (below "
            f"{COLLAPSED_SIGMA:g}): target(s) {ids[:10]}{' ...' if len(ids) > 10 else ''} "
            "have no sd, the fit reproduces them exactly, and the posterior density then "
            "grows without bound as sigma_model -> 0, so it has no mode and the intervals "
            "are not to be trusted; give those rows their sd (or a range)")


def mode_error_caveat(cal, sigma_model) -> str | None:
    """A warning for a posterior-mode fit where rows have no sd of their own:
    their error is sigma_model, fitted with the coefficients. At the mode a
    scale held by few residuals sits low (the mode of a variance from n
    residuals and p fitted coefficients is near RSS / n, its unbiased value
    RSS / (n - p)), so the Laplace intervals come out narrower than the
    posterior's; None where every row has its sd."""
    bare = int(np.sum(np.asarray(cal.scale) == 0))
    if not bare:
        return None
    n, p = int(cal.n_targets), len(cal.names)
    ratio = np.sqrt(max(n - p, 0) / n)
    return (f"{bare} of {n} measurements have no sd: their error is the model error "
            f"sigma_model, here {float(sigma_model):.3g}, fitted at the posterior mode with "
            f"the {p} coefficients; with {n} measurements a scale's mode sits low (about "
            f"{ratio:.2f} of its unbiased value, sqrt((n - p) / n)), so the Laplace "
            "intervals are too narrow: give those rows their sd (or a range), or sample the "
            "posterior (--method nuts)")


def sample(cal, *, chains=4, draws=1000, warmup=500, seed=0, progress=False,
           target_accept=0.9, dense_mass=False, max_tree_depth=6, workers=1,
           chain_method="vectorized"):
    """NUTS from the MAP point (chains jittered by 0.1 in the unconstrained
    space). Returns a Posterior.

    The chains are split into `workers` parts (at most one per chain; None:
    one per CPU core); a part's chains are vectorised into one batch. With
    workers > 1 each part runs in its own spawned process (numpyro's handlers
    are not thread-safe), so that on a CPU every core works and a part waits
    only for its own slowest chain's tree; as with any multiprocessing, a
    script that calls it needs the `if __name__ == "__main__":` guard (the CLI,
    the calibration job and notebooks have it or need none). Each chain has
    its own random key, so the draws do not depend on the number of workers.
    chain_method: how a part's chains run in its process, "vectorized" (one
    batch, in lockstep) or "sequential" (one after another, each with the
    one-chain program a worker of one chain compiles; numpyro's names)."""
    from concurrent.futures import ProcessPoolExecutor
    import multiprocessing

    from numpyro.diagnostics import summary as np_summary

    workers = (os.cpu_count() or 1) if workers is None else int(workers)
    if workers < 1:
        raise ValueError(f"workers {workers} must be at least 1")
    if chain_method not in ("vectorized", "sequential"):
        raise ValueError(f"chain_method {chain_method!r} must be 'vectorized' or 'sequential'")
    t0 = time.perf_counter()
    mode = map_fit(cal, predict=predictor(cal))
    map_values, unconstrained = mode.values, mode.unconstrained
    cal = centred(cal, [float(map_values[n]) for n in cal.names])
    keys = jax.random.split(jax.random.PRNGKey(seed), len(unconstrained) + 1)
    init = {name: np.asarray(value + 0.1 * jax.random.normal(k, (chains,) + jnp.shape(value)))
            for (name, value), k in zip(unconstrained.items(), keys[1:])}
    chain_keys = np.asarray(jax.random.split(keys[0], chains))
    parts = np.array_split(np.arange(chains), min(workers, chains))
    jobs = [(cal, {k: v[p] for k, v in init.items()}, chain_keys[p],
             dict(warmup=warmup, draws=draws, target_accept=target_accept,
                  dense_mass=dense_mass, max_tree_depth=max_tree_depth,
                  chain_method=chain_method, progress=progress and i == 0))
            for i, p in enumerate(parts)]
    t1 = time.perf_counter()
    if len(jobs) == 1:
        runs = [_run_chains(jobs[0])]
    else:
        context = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(len(jobs), mp_context=context) as pool:
            runs = list(pool.map(_run_chains, jobs))
    samples = {k: np.concatenate([r[0][k] for r in runs]) for k in runs[0][0]}
    extra = {k: np.concatenate([r[1][k] for r in runs]) for k in runs[0][1]}
    t2 = time.perf_counter()
    with warnings.catch_warnings():
        # a site with no spread (one study's zero-sum effect) has an r_hat of
        # 0/0: NaN in the summary, not a warning to the user
        warnings.filterwarnings("ignore", "invalid value encountered", RuntimeWarning)
        stats = np_summary(samples, prob=0.95)
    rows = []
    for name, s in stats.items():
        values = np.atleast_1d(s["mean"])
        for i in range(values.size):
            label = name if values.size == 1 else f"{name}[{cal.studies[i]}]"
            rows.append({"parameter": label,
                         **{k: float(np.atleast_1d(s[k])[i]) for k in
                            ("mean", "std", "2.5%", "97.5%", "r_hat", "n_eff")}})
    summary = pd.DataFrame(rows).rename(columns={"std": "sd", "n_eff": "ess"})
    return Posterior(samples, summary, int(np.sum(extra["diverging"])), map_values,
                     time.perf_counter() - t0, t2 - t1, cal.studies,
                     float(np.mean(extra["num_steps"])), cal)


def _nuts(model, sites, *, target_accept, dense_mass, max_tree_depth):
    """numpyro's NUTS on `model`'s potential, compiled, for a run given its
    start (init_params, unconstrained): the draws NUTS(model) gives from the
    same start and keys (one mass-matrix block of the latent `sites` in name
    order, as numpyro lays it out for a model)."""
    from numpyro.infer import NUTS
    from numpyro.infer.util import potential_energy

    return NUTS(potential_fn=jax.jit(functools.partial(potential_energy, model, (), {})),
                target_accept_prob=target_accept,
                dense_mass=[tuple(sorted(sites))] if dense_mass else [],
                max_tree_depth=max_tree_depth)


def _run_chains(job):
    """One part of the chains, job = (cal, init {site: (chains, ...)}, keys
    (chains, 2), settings): (samples, extra fields), each {name: (chains, draws, ...)}."""
    from numpyro.infer import MCMC
    from numpyro.infer.util import constrain_fn

    cal, init, key, opt = job
    n = len(next(iter(init.values())))
    # Given the model itself, numpyro would first evaluate it and its gradient
    # op by op (several hundred compilations from a cold cache) to find a
    # start that `init` already gives; _nuts takes its compiled potential.
    kernel = _nuts(numpyro_model(cal), sorted(init), target_accept=opt["target_accept"],
                   dense_mass=opt["dense_mass"], max_tree_depth=opt["max_tree_depth"])
    mcmc = MCMC(kernel, num_warmup=opt["warmup"], num_samples=opt["draws"], num_chains=n,
                chain_method=opt["chain_method"], progress_bar=opt["progress"])
    start = {k: jnp.asarray(v if n > 1 else v[0]) for k, v in init.items()}
    mcmc.run(jnp.asarray(key if n > 1 else key[0]), init_params=start,
             extra_fields=("diverging", "num_steps"))
    # To the constrained space by the model's own transforms, traced with a
    # stand-in for the simulation (the latent sites' transforms do not use it).
    stand_in = numpyro_model(cal, predict=lambda theta: jnp.ones(cal.n_targets))
    constrain = jax.jit(jax.vmap(jax.vmap(lambda z: constrain_fn(stand_in, (), {}, z))))
    samples = {k: np.asarray(v)
               for k, v in constrain(mcmc.get_samples(group_by_chain=True)).items()}
    extra = {k: np.asarray(v) for k, v in mcmc.get_extra_fields(group_by_chain=True).items()}
    return samples, extra


def predictive(cal, theta_draws, sigma, sigma_att, shift, *, seed=0, sigma_input=None):
    """Predictive draws of every target: the model at each parameter draw,
    times the study factor exp(shift) (draws, targets) for the log-scale
    targets, plus measurement noise at the target's own reported spread and
    the model error of that draw (sigma_input for the input sub-models'
    targets). Returns (model values, predictive)."""
    f = jax.jit(jax.vmap(lambda t: predict(cal, t)))
    values = np.asarray(f(jnp.asarray(theta_draws)))
    rng = np.random.default_rng(seed)
    noise = rng.standard_normal(values.shape)
    error = np.asarray(sigma)[:, None] * np.ones(cal.n_targets)
    if sigma_input is not None and cal.input_target is not None:
        error = np.where(cal.input_target, np.asarray(sigma_input)[:, None], error)
    log_sd = np.sqrt(cal.scale**2 + error**2)
    att_sd = np.sqrt(cal.scale**2 + np.asarray(sigma_att)[:, None] ** 2)
    with np.errstate(invalid="ignore", divide="ignore"):
        logged = np.exp(np.log(values) + shift + log_sd * noise)
    out = np.where(cal.log_target, logged, values + att_sd * noise)
    return values, out


def theta_draws(posterior):
    names = posterior.calibration.names if posterior.calibration is not None else PHYSICAL
    return np.stack([posterior.flat(n) for n in names], axis=1)


def plan_check(cal, theta, *, n=200):
    """Whether the plan (time steps, scan lengths) holds at posterior draws:
    (fraction of draws at which every subject reached its peak, fraction at
    which no subject needs a finer step than planned), over up to n draws."""
    theta = np.asarray(theta)
    theta = theta[np.unique(np.linspace(0, len(theta) - 1, min(n, len(theta))).astype(int))]
    if cal.plan is None:
        return 1.0, 1.0
    comp, reached = jax.jit(jax.vmap(lambda t: simulate(cal, t)[1::2]))(jnp.asarray(theta))
    comp, reached = np.asarray(comp), np.asarray(reached)
    planned = cal.plan.time_step_s
    covered = []
    for t, c in zip(theta, comp):
        level, _ = runner.step_levels(_subset(scaled_inputs(cal, t), cal.simulated),
                                     cal.plan.dt, law=cal.law, body_relax=cal.body_relax,
                                     tissue_reach_m=runner.REACH_MARGIN * _subset(c, cal.simulated))
        step = cal.plan.dt / 2.0 ** _fine_level(level, cal.fine_relax)
        covered.append(bool(np.all(step >= planned * (1 - 1e-12))))
    return float(np.mean(reached.all(axis=1))), float(np.mean(covered))


def parameter_set_at(cal, theta, name):
    """The ParameterSet that theta (cal.names order) makes of the base set:
    the stiffness regressions K = a BMI^b of each sex, the damping table times
    exp(log_c), and as the model has them the thickness lines times exp(log_t)
    per sex, the jack-knife's mass fraction and the video fall's velocity
    times their factors, the law's beta, exponent and skeletal stiffness; named `name`, with the
    calibration's law and contact."""
    base = cal.params
    at = dict(zip(cal.names, np.asarray(theta, float)))
    a0 = np.asarray(base.stiffness_coefficient_kN_per_m, float)
    b0 = np.asarray(base.stiffness_exponent, float)
    log_k = np.array([at["log_k_F"], at["log_k_M"]])
    dexp = np.array([at["dexp_F"], at["dexp_M"]])
    changes = dict(stiffness_coefficient_kN_per_m=jnp.asarray(a0 * np.exp(log_k)
                                                              * PIVOT_BMI ** (-dexp)),
                   stiffness_exponent=jnp.asarray(b0 + dexp),
                   damping_N_s_per_m=base.damping_N_s_per_m * np.exp(at["log_c"]))
    if "log_t_F" in at:
        factor = np.exp(np.array([at["log_t_F"], at["log_t_M"]]))
        changes.update(
            thickness_slope_mm=jnp.asarray(np.asarray(base.thickness_slope_mm) * factor),
            thickness_intercept_mm=jnp.asarray(np.asarray(base.thickness_intercept_mm)
                                               * factor),
            jackknife_mass_fraction=base.jackknife_mass_fraction * np.exp(at["log_m_jk"]),
            video_fall_velocity_m_s=base.video_fall_velocity_m_s * np.exp(at["log_v_video"]))
    if "log_beta" in at:
        changes["densification_factor"] = jnp.asarray(np.exp(at["log_beta"]))
    if "power_n1" in at:
        changes["power_exponent"] = jnp.asarray(1.0 + at["power_n1"])
    if "log_ks" in at:
        changes["skeletal_stiffness_kN_per_m"] = jnp.asarray(
            float(base.skeletal_stiffness_kN_per_m) * np.exp(at["log_ks"]))
    return base.replace(name=name, spring_law=cal.law, contact=cal.contact,
                        citations=base.citations + (f"hipjax Bayesian calibration ({name})",),
                        **changes)


def pointwise_log_likelihood(cal, post, *, batch=256):
    """log p(target | draw) for every draw and target, (chains, draws,
    targets): the likelihood's terms (target_log_likelihood) at each draw's
    parameters, error scales and study effects, for PSIS-LOO."""
    theta = theta_draws(post)
    z = post.flat("study_z")
    zeros = np.zeros(len(theta))
    scales = [post.flat(n) if n in post.samples else zeros
              for n in ("sigma_model", "sigma_attenuation", "sigma_input", "tau")]

    @jax.jit
    def one(t, s, sa, si, tau, zz):
        return target_log_likelihood(cal, predict(cal, t), s, sa, si, tau, zz)

    batched = jax.jit(jax.vmap(one))
    parts = [np.asarray(batched(*(jnp.asarray(x[i:i + batch]) for x in (theta, *scales, z))))
             for i in range(0, len(theta), batch)]
    ll = np.concatenate(parts)
    chains = post.samples["tau"].shape[0]
    return ll.reshape(chains, -1, cal.n_targets)


def inference_data(cal, post, log_likelihood=None):
    """The posterior as ArviZ InferenceData: the sampled sites (study effects
    by study), the pointwise log likelihood (for az.loo / az.compare) and
    the observed targets."""
    import arviz as az

    ll = pointwise_log_likelihood(cal, post) if log_likelihood is None else log_likelihood
    samples = {k: np.asarray(v) for k, v in post.samples.items()}
    return az.from_dict(posterior=samples, log_likelihood={"target": ll},
                        observed_data={"target": np.asarray(cal.value)},
                        coords={"study": list(cal.studies),
                                "target_id": list(cal.targets["target_id"])},
                        dims={"study_z": ["study"], "target": ["target_id"]})
