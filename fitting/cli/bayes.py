"""`hipjax fit --method map|nuts`: the hierarchical calibration (fitting.bayes)
of a measurements file (fitting.experiments), written as a fit result that
`predict --parameter-set FILE` (and `--uncertainty`, for nuts) accepts.

Every run prints the fitted values with their intervals (MAP: the Laplace
approximation at the mode; NUTS: the posterior's 2.5-97.5 % quantiles), says
whether the data identify them (a posterior as wide as its prior is the
prior's), and writes the residuals (fitted against measured, per row) and a
parity plot beside the result; NUTS also the posterior as ArviZ
InferenceData (netCDF) with az.summary's diagnostics and trace and pair plots.
"""

import sys

import numpy as np
import pandas as pd

import hipjax
from hipjax import io, params as hparams

from fitting import bayes
from fitting import spec as _spec
from fitting.cli.lsq import _finite, beside, read_measurements, write_results
from fitting.uncertainty import repeated_rows

# Below these the chains have not mixed or explored enough to trust an
# interval (the thresholds of Vehtari et al. 2021, doi:10.1214/20-BA1221).
MAX_R_HAT = 1.01
MIN_ESS = 400
# A parameter whose posterior (or Laplace) spread is this close to its
# prior's is not identified by the data: the prior decides it.
PRIOR_LIKE = 0.9

# The sampler's budget: chains x (warm-up + draws) iterations x measurements.
# The full posterior of the 31 targets (4 x (300 + 1000)) is 161,200 and takes
# about 14 min in one process on a 2-core machine (docs/calibration.md); this
# is about nine times that, two hours. Without it, 64 chains of 100,000 draws
# (each flag in its range) would run for days and hold gigabytes of draws.
MAX_SAMPLER_WORK = 1_500_000


def check_sampler_work(chains, draws, warmup, measurements):
    """InputError unless chains x (warmup + draws) x measurements fits
    MAX_SAMPLER_WORK, naming the flags and the most draws that fit."""
    work = chains * (warmup + draws) * measurements
    if work > MAX_SAMPLER_WORK:
        fit = MAX_SAMPLER_WORK // (chains * measurements) - warmup
        more = (f"at most {fit:,} --draws with these chains and warm-up" if fit >= 1 else
                "fewer --chains or a shorter --warmup")
        raise hipjax.InputError(
            f"--chains {chains} x (--warmup {warmup:,} + --draws {draws:,}) x {measurements} "
            f"measurements = {work:.3g} over the sampler's budget of {MAX_SAMPLER_WORK:.2g} "
            f"(about two hours in one process on a 2-core machine): give {more}")


def run(args):
    try:
        import numpyro  # noqa: F401
    except ImportError:
        raise hipjax.InputError("--method map and nuts need numpyro: pip install "
                                "'hipjax[bayes]'") from None
    targets, read_notes = read_measurements(args.cases)
    if (targets["weight"].fillna(1.0) != 1.0).any():
        read_notes.append(f"--method {args.method} weighs each measurement by its sd and the "
                          "fitted error scales; the `weight` column is used by least squares "
                          "only")
        print(f"warning: {read_notes[-1]}", file=sys.stderr)
    if args.method == "nuts":
        check_sampler_work(args.chains or 4, args.draws or 1000, args.warmup or 300,
                           len(targets))
    base = hipjax.load_parameter_set(args.parameter_set or "lau2022")
    cal = bayes.prepare(targets, base, law=args.law, contact=args.contact,
                        inputs=bool(args.inputs))
    print(f"{args.method}: {cal.n_targets} measurements of {len(cal.studies)} "
          f"{'study' if len(cal.studies) == 1 else 'studies'}, law "
          f"{cal.law}, contact {cal.contact}"
          f"{', input sub-models calibrated' if args.inputs else ''}; parameters "
          f"{list(cal.names)}", file=sys.stderr, flush=True)
    if args.method == "map":
        mode = bayes.map_fit(cal, progress=True)
        values, unconstrained = mode.values, mode.unconstrained
        theta = np.array([float(values[n]) for n in cal.names])
        sd, cov = laplace_cov(cal, unconstrained)
        lows, highs = theta - 1.96 * sd, theta + 1.96 * sd
        post, scales = None, {k: float(values[k]) for k in _SCALES if k in values}
    else:
        # the sampler's bar on a terminal only (in a log it is hundreds of \r updates)
        post = bayes.sample(cal, chains=args.chains or 4, draws=args.draws or 1000,
                            warmup=args.warmup or 300, progress=sys.stderr.isatty(),
                            workers=args.workers or 1,
                            chain_method=args.chain_method or "vectorized",
                            target_accept=args.target_accept or 0.9)
        draws = bayes.theta_draws(post)
        theta = np.median(draws, axis=0)
        sd = draws.std(axis=0)
        cov = np.atleast_2d(np.cov(draws, rowvar=False))
        lows, highs = np.quantile(draws, [0.025, 0.975], axis=0)
        scales = {k: float(np.median(post.flat(k))) for k in _SCALES if k in post.samples}
    scales = informed_scales(cal, scales)
    fitted_set = bayes.parameter_set_at(cal, theta, f"{base.name}+fit")
    identified, notes = _identified(cal, sd, cov)
    fitted = _native(fitted_set, base, cal)
    table = pd.DataFrame({"parameter": list(cal.names), "fitted": theta, "low_95": lows,
                          "high_95": highs, "sd": sd,
                          "prior_sd": [bayes.PRIOR_SD[n] for n in cal.names]})
    print("coefficients (log factors on the base set's values; 0: the base set):")
    print(table.to_string(index=False, float_format=lambda v: f"{v:.4g}"))
    print(f"the fitted parameter set (what --parameter-set {args.output or 'FILE'} uses):")
    for name, value in fitted.items():
        print(f"{name:>32s}  {value:11.5g}  {_spec.unit(name)}".rstrip())
    print(f"identified: {identified}")
    converged, unsettled = None, []
    if post is None:
        # The Laplace intervals hold at a mode: where L-BFGS ran out of
        # iterations, or the density has none (a collapsed model error),
        # the point is not one.
        if not mode.converged:
            unsettled.append(f"L-BFGS stopped at its cap of {mode.iterations} iterations with "
                             f"|gradient| {mode.gradient_norm:.2g} (tolerance "
                             f"{bayes.MAP_GRADIENT_TOL:g}): the point is not the posterior's "
                             "mode, and the Laplace intervals at it do not hold")
        collapsed = bayes.collapsed_error(cal, values["sigma_model"])
        if collapsed:
            unsettled.append(collapsed)
        converged = not unsettled
        caveat = None if collapsed else bayes.mode_error_caveat(cal, values["sigma_model"])
        if caveat:
            notes.append(caveat)
        print(f"converged: {converged}" + ("" if converged else " (the warnings say why)"))
    else:
        # Whether the draws can be trusted as a posterior (the sampler's
        # business), apart from whether the data fix the parameters
        # (identified: the data's business).
        bad, low = _unmixed(cal, post)
        collapsed = bayes.collapsed_error(cal, np.median(post.flat("sigma_model")))
        if collapsed:
            unsettled.append(collapsed)
        converged = not bad and not low and not collapsed
        why = ([f"R-hat above {MAX_R_HAT} for {len(bad)} parameter(s)"] if bad else []) + \
              ([f"effective sample size below {MIN_ESS} for {len(low)}"] if low else []) + \
              (["the model error collapsed"] if collapsed else [])
        print(f"converged: {converged}" +
              ("" if converged else f" ({'; '.join(why)}: the warnings name them)"))
    reused = bayes.reused_targets(base, cal.targets)
    warnings_ = unsettled + notes + \
        _warnings(cal, post, np.asarray(bayes.simulate(cal, theta)[2])) + \
        ([reused] if reused else [])
    for text in warnings_:
        print(f"warning: {text}", file=sys.stderr)
    warnings_ = read_notes + warnings_  # (the input's were printed as it was read)
    pred = np.asarray(bayes.predict(cal, theta))
    residuals = pd.DataFrame({"target_id": cal.targets["target_id"],
                              "study": cal.targets["study"],
                              "quantity": cal.targets["quantity"], "measured": cal.value,
                              "fitted": pred,
                              "error": np.where(cal.log_target, pred / cal.value - 1,
                                                pred - cal.value),
                              "error_unit": np.where(cal.log_target, "relative", "absolute")})
    report = {"method": args.method, "parameter_set_base": base.stored_name,
              "spring_law": cal.law, "contact": cal.contact,
              "parameters": fitted,
              "coefficients": {n: float(v) for n, v in zip(cal.names, theta)},
              # null: unbounded (the curvature at the mode is not positive there)
              "intervals95": {n: [_finite(a), _finite(b)] for n, a, b in zip(cal.names, lows,
                                                                             highs)},
              "error_scales": scales, "identified": identified,
              **({} if converged is None else {"converged": converged}),
              "priors_sd": {n: bayes.PRIOR_SD[n] for n in cal.names},
              "targets": int(cal.n_targets), "studies": list(cal.studies),
              "warnings": warnings_,
              "residuals": io.records(residuals),
              "units": {"stiffness_coefficient": "kN/m (K = a * BMI^b)", "damping": "N s/m"}}
    if post is not None:
        _posterior_parts(report, cal, post, base, args)
    # the file must load as a parameter set
    write_results(report, residuals, args, _parity, check=hparams.from_fit)
    return 0


_SCALES = ("sigma_model", "sigma_attenuation", "sigma_input", "tau")


def informed_scales(cal, scales):
    """The error scales the measurements inform: without an attenuation its
    scale is its prior's, and with one study the set-up effects' tau is (the
    effects sum to zero: one study's is 0), not results to report."""
    scales = dict(scales)
    if not (cal.targets["quantity"] == "attenuation").any():
        scales.pop("sigma_attenuation", None)
    if len(cal.studies) < 2:
        scales.pop("tau", None)
    return scales


def laplace_cov(cal, unconstrained, h=1e-4):
    """The posterior sd of each parameter, and their covariance, by the
    Laplace approximation at the mode: the inverse Hessian of the negative log density in numpyro's
    unconstrained space, the Hessian by central differences of its gradient
    (step 1e-4: truncation ~1e-8 of the curvature, rounding ~1e-12 / 1e-4);
    the physical parameters are unconstrained, so their sd is read off directly
    (power_n1, positive, by its log: sd ~ value x sd of log). Returns (sd,
    covariance) over cal.names (the others marginalised: the block of the
    inverse Hessian)."""
    import jax
    from jax.flatten_util import ravel_pytree
    from numpyro.infer.util import potential_energy

    fn = bayes.numpyro_model(cal)
    flat, unravel = ravel_pytree(unconstrained)
    grad = jax.jit(jax.grad(lambda x: potential_energy(fn, (), {}, unravel(x))))
    n = flat.size
    hess = np.zeros((n, n))
    for i in range(n):
        e = np.zeros(n)
        e[i] = h
        hess[:, i] = (np.asarray(grad(flat + e)) - np.asarray(grad(flat - e))) / (2 * h)
    hess = 0.5 * (hess + hess.T)
    try:
        cov = np.linalg.inv(hess)
    except np.linalg.LinAlgError:
        cov = np.full((n, n), np.inf)
    index = unravel(np.arange(n, dtype=float))
    rows, scale = [], []
    for name in cal.names:
        rows.append(int(np.asarray(index[name]).ravel()[0]))
        # numpyro's space for a half-normal is its log: d value = value d log.
        scale.append(float(np.exp(np.asarray(unconstrained[name])))
                     if name in bayes.HALF_NORMAL else 1.0)
    scale = np.array(scale)
    block = cov[np.ix_(rows, rows)] * np.outer(scale, scale)
    diag = np.diag(block)
    sd = np.sqrt(np.where(diag > 0, diag, np.inf))
    return sd, block


def _identified(cal, sd, cov):
    """(identified, warnings): a parameter whose spread is its prior's, or a
    combination of them that the data leave as the prior has it."""
    notes, flagged = [], set()
    prior = np.array([bayes.PRIOR_SD[name] for name in cal.names])
    for name, s, p in zip(cal.names, sd, prior):
        if not np.isfinite(s) or s >= PRIOR_LIKE * p:
            flagged.add(name)
            notes.append(f"{name}: its spread ({s:.3g}) is that of its prior ({p:g}): the "
                         "measurements do not identify it, the prior decides it")
    for names, ratio in prior_like_directions(cal.names, cov, prior):
        if len(names) > 1 and not flagged & set(names):
            notes.append(f"{names} trade off: along one combination of them the spread is "
                         f"{ratio:.2f} of the prior's (the measurements fix a combination, not "
                         "each; the prior decides the rest)")
    return not notes, notes


# An eigenvector of the prior-scaled covariance loads a parameter when its
# component exceeds this (a unit vector spread over up to ~11 parameters).
LOADING = 0.3


def prior_like_directions(names, cov, prior_sd, like=PRIOR_LIKE):
    """The directions in parameter space along which the posterior is as wide
    as the prior: the eigenvectors of D^-1 C D^-1 (C the posterior
    covariance, D the prior sds; independent priors) whose eigenvalue, the
    posterior-to-prior variance ratio along that direction, is at least
    like^2 (the coordinatewise test's threshold, squared). A rank-deficient
    likelihood Hessian (a combination the data do not touch) has ratio 1 there.
    Returns [(names loading the direction, its sd ratio)]; a covariance that is
    not finite is one such direction over every parameter."""
    cov = np.asarray(cov, float)
    prior_sd = np.asarray(prior_sd, float)
    if not np.all(np.isfinite(cov)):
        return [(list(names), float("inf"))]
    scaled = cov / np.outer(prior_sd, prior_sd)
    eig, vec = np.linalg.eigh(0.5 * (scaled + scaled.T))
    out = []
    for value, v in zip(eig[::-1], vec.T[::-1]):
        if value < like**2:
            break
        out.append(([names[i] for i in np.flatnonzero(np.abs(v) > LOADING)],
                    float(np.sqrt(value))))
    return out


def _native(fitted_set, base, cal):
    """The fitted set as `parameters` of a fit result (names of
    hipjax.params.known_names that differ from the base set)."""
    # on top of the stored set (a start from a fit result moved more than this fit)
    base = hparams.load(base.stored_name)
    out = hparams.differing(fitted_set, base)
    for name in ("densification_factor", "power_exponent", "jackknife_mass_fraction",
                 "video_fall_velocity_m_s", "skeletal_stiffness_kN_per_m"):
        if name not in out and not np.isclose(hparams.value_of(fitted_set, name),
                                              hparams.value_of(base, name)):
            out[name] = hparams.value_of(fitted_set, name)
    return out


def _posterior_parts(report, cal, post, base, args):
    """NUTS: diagnostics, checks and draws in the report; InferenceData,
    az.summary, trace and pair plots beside the output."""
    import arviz as az

    from fitting.report import draws_table, predictive_check

    summary = post.summary
    report["posterior"] = io.records(summary)
    report["diagnostics"] = {"divergences": post.divergences,
                             "max_r_hat": float(summary["r_hat"].max()),
                             "min_ess": float(summary["ess"].min()),
                             "mean_leapfrog_steps": post.mean_leapfrog_steps,
                             "sampling_time_s": post.sampling_time_s,
                             "wall_time_s": post.wall_time_s}
    report["checks"] = io.records(predictive_check(cal, post))
    theta = bayes.theta_draws(post)
    saved = {k: post.flat(k) for k in ("sigma_model", "tau")}
    frame = draws_table(cal, theta, saved, np.median(theta, axis=0))
    keep = [c for c in frame.columns if c not in ("draw", "source", "location", "doi",
                                                  "obtained", "note")]
    report["draws"] = {c: frame[c].round(8).tolist() for c in keep}
    if not args.output:
        return
    idata = bayes.inference_data(post.calibration, post)
    nc = beside(args.output, ".posterior.nc")
    io.write_atomic(nc, lambda tmp: idata.to_netcdf(tmp))
    io.announce(nc, "the posterior (ArviZ InferenceData)")
    report["az_summary"] = io.records(az.summary(idata, var_names=list(cal.names)).reset_index()
                                      .rename(columns={"index": "parameter"}))
    import matplotlib.pyplot as plt

    from hipjax import plots

    for suffix, draw in ((".trace.png", lambda: az.plot_trace(idata, var_names=list(cal.names))),
                         (".pair.png", lambda: az.plot_pair(idata, var_names=list(cal.names)))):
        axes = draw()
        fig = np.asarray(axes).ravel()[0].figure
        fig.tight_layout()
        plots.save(fig, beside(args.output, suffix))
        io.announce(beside(args.output, suffix))
        plt.close("all")


def _parity(residuals, path):
    from hipjax import plots

    # The targets mix forces, stiffnesses, thicknesses and attenuations: their
    # errors, not their values, share an axis.
    plots.save(plots.fit_errors(residuals), path)
    io.announce(path)


def _warnings(cal, post, time_to_peak):
    out = []
    # a row given twice (another id, the same inputs and value) is two
    # measurements to the likelihood: said, as lsq says it counts it once
    repeated = repeated_rows(cal.targets, ("target_id", "case_id", "study", "source",
                                           "location", "doi", "obtained", "note", "id"))
    if repeated.any():
        ids = cal.targets["target_id"].iloc[np.flatnonzero(repeated)].tolist()
        out.append(f"target(s) {ids} repeat an earlier row's inputs and measured value: the "
                   "likelihood counts each as a second measurement; drop it if it is a copy")
    # a BMI the regressions were not made for (predict flags it; lsq says it)
    from hipjax import frame as _hframe

    t = cal.targets
    if {"height_m", "mass_kg"} <= set(t.columns):
        with np.errstate(invalid="ignore"):
            bmi = pd.to_numeric(t["mass_kg"], errors="coerce") / pd.to_numeric(
                t["height_m"], errors="coerce") ** 2
        lo, hi = _hframe.BMI_RANGE
        outside = np.flatnonzero(((bmi < lo) | (bmi > hi)).to_numpy())
        if outside.size:
            shown = ", ".join(f"{t['target_id'].iloc[i]} ({bmi.iloc[i]:.1f})"
                              for i in outside[:10])
            out.append(f"target(s) {shown}: a BMI outside {lo:g}-{hi:g}, the Table 1 "
                       "regressions' range (predict flags such rows)")
    free = len(cal.names)
    if free >= cal.n_targets:
        out.append(f"{free} physical coefficients for {cal.n_targets} targets: the priors "
                   "decide the result")
    at_contact = np.flatnonzero(np.asarray(cal.design.weights)[:, time_to_peak == 0].any(axis=1)
                                & ~cal.input_target)
    if at_contact.size:
        ids = cal.targets["target_id"].iloc[at_contact].tolist()
        out.append(f"target(s) {ids}: the peak sits at the instant of contact (the damper's "
                   "c v), an artefact of Kelvin-Voigt contact")
    if post is not None:
        if post.divergences:
            out.append(f"{post.divergences} divergent transitions: the intervals may be "
                       "biased; raise the target acceptance (--target-accept, 0.9 if not "
                       "given; bayes.sample(target_accept=)) or give the rows their sd")
        bad, low = _unmixed(cal, post)
        if bad:
            out.append(f"R-hat above {MAX_R_HAT} for {bad}: the chains have not mixed; "
                       "draw more")
        if low:
            out.append(f"effective sample size below {MIN_ESS} for {low}")
    return out


def _unmixed(cal, post):
    """(sites with R-hat above MAX_R_HAT, sites with ESS below MIN_ESS). An
    error scale no measurement informs follows its prior: its diagnostics say
    nothing about the fit, so it is left out."""
    s = post.summary
    unused = set()
    if not (cal.targets["quantity"] == "attenuation").any():
        unused.add("sigma_attenuation")
    s = s[~s["parameter"].isin(unused)]
    return (s.loc[s["r_hat"] > MAX_R_HAT, "parameter"].tolist(),
            s.loc[s["ess"] < MIN_ESS, "parameter"].tolist())
