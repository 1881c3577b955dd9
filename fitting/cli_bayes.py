"""`hipjax fit --method map|nuts`: the hierarchical calibration (fitting.bayes)
on a calibration-targets file, written as a fit result that `predict
--parameter-set FILE` (and `--uncertainty`, for nuts) accepts."""

import json
import sys

import numpy as np

import hipjax
from hipjax import data, io, params as hparams

from fitting import bayes
from fitting.calibrate_bayes import draws_frame, physical_values, predictive_check

# Below these the chains have not mixed or explored enough to trust an
# interval (the thresholds of Vehtari et al. 2021, doi:10.1214/20-BA1221).
MAX_R_HAT = 1.01
MIN_ESS = 400


def run(args):
    try:
        import numpyro  # noqa: F401
    except ImportError:
        raise hipjax.InputError("--method map and nuts need numpyro: pip install "
                                "'hipjax[bayes]'", column="--method") from None
    if args.output:
        io.check_writable(args.output)
    targets = data.load_calibration_targets(args.cases)
    base_name = args.parameter_set or "lau2022"
    base = hipjax.load_parameter_set(base_name)
    cal = bayes.prepare(targets, base)
    if args.method == "map":
        values, _ = bayes.map_fit(cal)
        theta = np.array([float(values[n]) for n in bayes.PHYSICAL])
        post = None
    else:
        post = bayes.sample(cal, chains=args.chains, draws=args.draws, warmup=args.warmup,
                            progress=sys.stderr.isatty(), workers=args.workers)
        theta = np.median(bayes.theta_draws(post), axis=0)
    a_f, b_f, a_m, b_m = physical_values(theta, base)[0]
    fitted = {"stiffness_coefficient_F": a_f, "stiffness_exponent_F": b_f,
              "stiffness_coefficient_M": a_m, "stiffness_exponent_M": b_m}
    factor = float(np.exp(theta[4]))
    table = np.asarray(base.damping_N_s_per_m, float) * factor
    for s, sex in enumerate("FM"):
        for j, label in enumerate(base.bmi_class_labels):
            fitted[f"damping_{sex}_{label}"] = table[s, j]
    sim = bayes.simulate(cal, theta)
    warnings = _warnings(cal, post, np.asarray(sim[2]))
    for text in warnings:
        print(f"warning: {text}", file=sys.stderr)
    report = {"method": args.method, "parameter_set_base": base.name,
              "parameters": {k: float(v) for k, v in fitted.items()},
              "coefficients": {n: float(v) for n, v in zip(bayes.PHYSICAL, theta)},
              "priors_sd": bayes.PRIOR_SD, "targets": int(cal.n_targets),
              "studies": list(cal.studies), "warnings": warnings,
              "units": {"stiffness_coefficient": "kN/m (K = a * BMI^b)",
                        "damping": "N s/m"}}
    if post is not None:
        summary = post.summary
        report["posterior"] = json.loads(summary.to_json(orient="records"))
        report["diagnostics"] = {"divergences": post.divergences,
                                 "max_r_hat": float(summary["r_hat"].max()),
                                 "min_ess": float(summary["ess"].min()),
                                 "mean_leapfrog_steps": post.mean_leapfrog_steps,
                                 "sampling_time_s": post.sampling_time_s,
                                 "wall_time_s": post.wall_time_s}
        report["checks"] = json.loads(predictive_check(cal, post).to_json(orient="records"))
        frame = draws_frame(post, base)  # damping_factor relative to the median above
        report["draws"] = {c: frame[c].round(8).tolist() for c in
                           ("stiffness_coefficient_F", "stiffness_exponent_F",
                            "stiffness_coefficient_M", "stiffness_exponent_M",
                            "damping_factor", "sigma_model", "tau")}
    text = json.dumps(report, indent=1, allow_nan=False)
    if args.output:
        io.write_text(text + "\n", args.output)
        print(f"wrote {args.output}", file=sys.stderr)
        hparams.from_fit(args.output)  # the file must load as a parameter set
    else:
        print(text)
    return 0


def _warnings(cal, post, time_to_peak):
    out = []
    free = len(bayes.PHYSICAL)
    if free >= cal.n_targets:
        out.append(f"{free} physical coefficients for {cal.n_targets} targets: the priors "
                   "decide the result")
    at_contact = np.flatnonzero(np.asarray(cal.design.weights)[:, time_to_peak == 0].any(axis=1))
    if at_contact.size:
        ids = cal.targets["target_id"].iloc[at_contact].tolist()
        out.append(f"target(s) {ids}: the peak sits at the instant of contact (the damper's "
                   "c v), an artefact of Kelvin-Voigt contact")
    if post is not None:
        s = post.summary
        if post.divergences:
            out.append(f"{post.divergences} divergent transitions: the intervals may be "
                       "biased; raise the target acceptance or reparametrise")
        bad = s.loc[s["r_hat"] > MAX_R_HAT, "parameter"].tolist()
        if bad:
            out.append(f"R-hat above {MAX_R_HAT} for {bad}: the chains have not mixed; "
                       "draw more")
        low = s.loc[s["ess"] < MIN_ESS, "parameter"].tolist()
        if low:
            out.append(f"effective sample size below {MIN_ESS} for {low}")
    return out
