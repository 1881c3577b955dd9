"""The Bayesian calibration (fitting.bayes): its log density written out
again, its forward-mode gradient against reverse mode and finite differences,
recovery of known coefficients, and the predictive quantiles of predict."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest
from scipy import stats

import hipjax
from hipjax import data
from fitting import bayes

THETA = np.array([-0.3, -0.2, 0.25, -0.1, -0.5])


@pytest.fixture(scope="module")
def rigid():
    """The calibration targets on rigid floors (one scan length group)."""
    t = data.load_calibration_targets()
    return bayes.prepare(t[t["floor"] == "rigid"].iloc[:12])


def test_log_density_is_the_stated_model(rigid):
    from numpyro.infer.util import log_density
    import numpyro.distributions as dist

    cal = rigid
    z = np.linspace(-1, 1, len(cal.studies))
    z = z - z.mean()
    values = dict(zip(bayes.PHYSICAL, THETA), sigma_model=0.15, sigma_attenuation=3.0,
                  tau=0.2, study_z=jnp.asarray(z))
    got, _ = log_density(bayes.numpyro_model(cal), (), {}, values)
    pred = np.asarray(bayes.predict(cal, THETA))
    mu = np.log(pred) + 0.2 * z[cal.study]
    scale = np.sqrt(cal.scale**2 + 0.15**2)
    want = stats.norm.logpdf(np.log(cal.value), mu, scale).sum()
    want += sum(stats.norm.logpdf(THETA[i], 0, bayes.PRIOR_SD[n])
                for i, n in enumerate(bayes.PHYSICAL))
    want += stats.halfnorm.logpdf(0.15, scale=0.2) + stats.halfnorm.logpdf(3.0, scale=5.0)
    want += stats.halfnorm.logpdf(0.2, scale=0.2)
    want += float(dist.ZeroSumNormal(1.0, event_shape=(len(z),)).log_prob(jnp.asarray(z)))
    # All terms float64; 1e-9 relative is rounding over a few dozen terms.
    assert float(got) == pytest.approx(want, rel=1e-9)


def test_forward_mode_gradient(rigid):
    cal = rigid
    weights = jnp.linspace(0.5, 1.5, cal.n_targets)
    f = bayes.predictor(cal)

    def loss(t):
        return jnp.sum(weights * jnp.log(f(t)))

    def plain(t):
        return jnp.sum(weights * jnp.log(bayes.predict(cal, t)))
    x = jnp.asarray(THETA)
    g = jax.jit(jax.grad(loss))(x)
    g_rev = jax.jit(jax.jacfwd(plain))(x)
    # The same derivative by two routes through the same scans (the rule's
    # transposed stacked tangents; plain forward mode): rounding.
    np.testing.assert_allclose(g, g_rev, rtol=1e-9, atol=1e-9)
    value = jax.jit(plain)
    h = 1e-5
    for i in range(5):
        e = jnp.zeros(5).at[i].set(h)
        fd = (value(x + e) - value(x - e)) / (2 * h)
        # Central differences: truncation ~h^2 |f'''|, rounding ~1e-16 |f| / h;
        # 1e-6 relative (or 1e-6 absolute near zero) sits above both.
        assert float(g[i]) == pytest.approx(float(fd), rel=1e-6, abs=1e-6)


def test_chains_vectorised_as_one_batch_equal_each_chain_alone():
    # numpyro's vectorised chains vmap the predictor; its vmap rule runs the
    # chains' subjects as one batch (runner.repeated). Each chain's values
    # and gradient must be those it has alone. Targets from four protocols,
    # two floors and an input sub-model (so some subjects are not simulated),
    # with the inputs calibrated (every factor column). Tolerance 1e-10
    # relative: the same float64 arithmetic in a larger batch differs by
    # rounding only (4e-13 measured on the full calibration).
    t = data.load_calibration_targets()
    cal = bayes.prepare(t.iloc[[0, 5, 15, 18, 21, 25]], inputs=True)
    f = bayes.predictor(cal)
    weights = jnp.linspace(0.5, 1.5, cal.n_targets)

    def loss(x):
        return jnp.sum(weights * jnp.log(jnp.abs(f(x))))

    rng = np.random.default_rng(1)
    thetas = jnp.asarray(0.2 * rng.standard_normal((3, len(cal.names))))
    values = jax.jit(jax.vmap(f))(thetas)
    grads = jax.jit(jax.vmap(jax.grad(loss)))(thetas)
    alone_f, alone_g = jax.jit(f), jax.jit(jax.grad(loss))
    for i in range(3):
        np.testing.assert_allclose(values[i], alone_f(thetas[i]), rtol=1e-10)
        np.testing.assert_allclose(grads[i], alone_g(thetas[i]), rtol=1e-10, atol=1e-12)


def test_map_recovers_known_coefficients(rigid):
    import dataclasses

    truth = np.asarray(bayes.predict(rigid, THETA))
    cal = dataclasses.replace(rigid, value=truth, scale=np.full(rigid.n_targets, 1e-4))
    values = bayes.map_fit(cal).values
    got = np.array([float(values[n]) for n in bayes.PHYSICAL])
    # Noise-free targets at a 1e-4 scale: the priors' pull on the mode is of
    # order (1e-4 / 0.5)^2, so it lands on the truth to the optimiser's
    # tolerance (measured: < 1e-4). At a 1 % scale the same twelve peaks do not
    # separate damping from stiffness: the mode's log_c moved by 0.2 (measured).
    np.testing.assert_allclose(got, THETA, atol=1e-3)


def test_a_map_fit_without_a_mode_is_not_converged(rigid):
    """Noise-free targets with no sd: the model reproduces them exactly at
    THETA, so the density grows without bound as sigma_model -> 0 and
    L-BFGS runs to its cap. The fit must say so (MapFit.converged and
    bayes.collapsed_error), where it used to hand back its last point as a
    mode."""
    import dataclasses

    truth = np.asarray(bayes.predict(rigid, THETA))
    cal = dataclasses.replace(rigid, value=truth, scale=np.zeros(rigid.n_targets))
    mode = bayes.map_fit(cal, steps=60)
    assert not mode.converged and mode.iterations == 60
    # it still unpacks as the README's `mode, _ = bayes.map_fit(cal)`
    values, unconstrained = mode
    assert values is mode.values and unconstrained is mode.unconstrained
    text = bayes.collapsed_error(cal, mode.values["sigma_model"])
    assert text is not None and "sigma_model" in text and "no sd" in text
    # the same scale with an sd on every row: bounded, nothing to say
    with_sd = dataclasses.replace(cal, scale=np.full(rigid.n_targets, 0.01))
    assert bayes.collapsed_error(with_sd, mode.values["sigma_model"]) is None
    # the measured targets themselves have a mode, which L-BFGS reaches
    real = bayes.map_fit(rigid)
    assert real.converged and bayes.collapsed_error(rigid, real.values["sigma_model"]) is None


def test_a_map_fit_with_rows_without_an_sd_says_its_intervals_are_too_narrow(rigid):
    # Rows without an sd take sigma_model, fitted at the mode; with few rows
    # the mode of a scale sits low (six pelvis-release drops without sds gave
    # sigma_model 0.0096 and tight intervals, with no word). The caveat gives
    # sqrt((n - p) / n) (by hand: n rows, p coefficients).
    import dataclasses

    bare = dataclasses.replace(rigid, scale=np.zeros(rigid.n_targets))
    n, p = rigid.n_targets, len(rigid.names)
    text = bayes.mode_error_caveat(bare, 0.02)
    assert text.startswith(f"{n} of {n} measurements have no sd")
    assert f"about {np.sqrt((n - p) / n):.2f} of its unbiased value" in text
    one = dataclasses.replace(rigid, scale=np.where(np.arange(n) == 0, 0.0, 0.05))
    assert bayes.mode_error_caveat(one, 0.02).startswith(f"1 of {n} measurements")
    assert bayes.mode_error_caveat(dataclasses.replace(rigid, scale=np.full(n, 0.05)),
                                   0.02) is None


def _draws_file(path, base, rows):
    """A fit result with given draws, written out without fitting.bayes."""
    draws = {k: [r[k] for r in rows] for k in rows[0]}
    med = rows[0]
    parameters = {"stiffness_coefficient_F": med["stiffness_coefficient_F"],
                  "stiffness_exponent_F": med["stiffness_exponent_F"],
                  "stiffness_coefficient_M": med["stiffness_coefficient_M"],
                  "stiffness_exponent_M": med["stiffness_exponent_M"]}
    path.write_text(json.dumps({"parameter_set_base": base, "parameters": parameters,
                                "spring_law": "nested", "contact": "kelvin_voigt",
                                "draws": draws}))


def test_predict_quantiles_are_those_of_the_draws(tmp_path):
    rng = np.random.default_rng(3)
    rows = [{"stiffness_coefficient_F": float(1935.6 * rng.uniform(0.5, 1.2)),
             "stiffness_exponent_F": float(-1.4 + rng.uniform(-0.3, 0.3)),
             "stiffness_coefficient_M": float(395.6 * rng.uniform(0.5, 1.2)),
             "stiffness_exponent_M": float(-0.755 + rng.uniform(-0.3, 0.3)),
             "damping_factor": float(rng.uniform(0.5, 1.5)), "sigma_model": 0.0, "tau": 0.0}
            for _ in range(5)]
    rows[0]["damping_factor"] = 1.0
    path = tmp_path / "post.json"
    _draws_file(path, "lau2022", rows)
    frame = pd.DataFrame([dict(sex="F", height_m=1.62, mass_kg=70.0, fall="pointmass",
                               drop_height_m=0.05),
                          dict(sex="M", height_m=1.80, mass_kg=82.0, floor="soft")])
    out = hipjax.predict(frame, parameter_set=str(path), uncertainty=True)
    # the set loaded first is the same set: its draws are its file's
    loaded = hipjax.predict(frame, parameter_set=hipjax.load_parameter_set(str(path)),
                            uncertainty=True)
    pd.testing.assert_frame_equal(loaded, out)
    # The independent route: one parameter set per draw, each a fit file of its
    # own, through plain predict.
    lau = hipjax.load_parameter_set("lau2022")
    peaks = []
    for k, r in enumerate(rows):
        params = {key: r[key] for key in ("stiffness_coefficient_F", "stiffness_exponent_F",
                                          "stiffness_coefficient_M", "stiffness_exponent_M")}
        table = np.asarray(lau.damping_N_s_per_m) * r["damping_factor"]
        for s, sex in enumerate("FM"):
            for j, label in enumerate(lau.bmi_class_labels):
                params[f"damping_{sex}_{label}"] = float(table[s, j])
        one = tmp_path / f"draw{k}.json"
        one.write_text(json.dumps({"parameter_set_base": "lau2022", "parameters": params}))
        peaks.append(hipjax.predict(frame, parameter_set=str(one)).peak_force_N.to_numpy())
    peaks = np.array(peaks)
    for q in (0.05, 0.5, 0.95):
        column = f"peak_force_q{round(100 * q):02d}_N"
        # Same subjects and coefficients by two routes: only rounding differs.
        # Without error scales the predictive distribution is the draws' own
        # (a step at each draw's peak), whose q-quantile is the smallest peak
        # with a share >= q at or below it: NumPy's "inverted_cdf".
        np.testing.assert_allclose(out[column], np.quantile(peaks, q, axis=0,
                                                            method="inverted_cdf"), rtol=1e-9)
    assert (out.peak_force_q05_N <= out.peak_force_q95_N).all()


def test_predictive_quantiles_are_the_mixture_s_and_do_not_depend_on_the_row_s_place():
    # With the error scales on, the quantiles were sampled with noise drawn
    # per position: four rows of one subject got q95 from 6684 to 7677 N. They
    # are now the mixture's, checked against 4,000,000 samples of it.
    from hipjax import posterior

    rng = np.random.default_rng(5)
    peaks = rng.uniform(2000.0, 4000.0, (200, 1))
    draws = {"sigma_model": rng.uniform(0.05, 0.2, 200), "tau": rng.uniform(0.1, 0.3, 200)}
    got = posterior.predictive_quantiles(peaks, draws)[:, 0]
    k = rng.integers(0, 200, 4_000_000)
    sample = peaks[k, 0] * np.exp(draws["sigma_model"][k] * rng.standard_normal(k.size)
                                  + draws["tau"][k] * rng.standard_normal(k.size))
    # Monte Carlo error of a sample quantile, sqrt(q (1 - q) / N) / density:
    # at most ~2e-4 relative here; 1e-3 is five of them.
    np.testing.assert_allclose(got, np.quantile(sample, posterior.QUANTILES), rtol=1e-3)
    # the same subject anywhere in any batch: the same quantiles, to the bit
    batch = np.concatenate([rng.uniform(1000.0, 5000.0, (200, 3)), peaks,
                            rng.uniform(1000.0, 5000.0, (200, 2)), peaks], axis=1)
    q = posterior.predictive_quantiles(batch, draws)
    np.testing.assert_array_equal(q[:, 3], got)
    np.testing.assert_array_equal(q[:, 6], got)


def test_posterior_draws_out_of_their_range_or_malformed_are_refused(tmp_path):
    # A damping factor of 1e6 gave "90 % predictive: 1.2e9 - 2.0e9 N" and a
    # negative sigma a wider interval, both with exit 0; a missing or short
    # column an IndexError. Each is refused, naming the file and the draws.
    good = {"stiffness_coefficient_F": 1935.6, "stiffness_exponent_F": -1.4,
            "stiffness_coefficient_M": 395.6, "stiffness_exponent_M": -0.755,
            "damping_factor": 1.0, "sigma_model": 0.2, "tau": 0.1}
    frame = pd.DataFrame([dict(sex="F", height_m=1.62, mass_kg=70.0)])
    path = tmp_path / "post.json"
    for change, match in (({"damping_factor": 1e6}, r"damping_factor must lie in \[0.01, 100\]"),
                          ({"sigma_model": -0.5}, r"sigma_model must lie in \[0, 10\]"),
                          ({"sigma_model": None}, r"lack \['sigma_model'\]"),
                          ({"tau": "a"}, "must be numbers")):
        rows = [{**good, **change} for _ in range(3)]
        rows = [{k: v for k, v in r.items() if v is not None} for r in rows]
        _draws_file(path, "lau2022", rows)
        with pytest.raises(hipjax.InputError, match=match) as err:
            hipjax.predict(frame, parameter_set=str(path), uncertainty=True)
        assert "post.json" in str(err.value)
    _draws_file(path, "lau2022", [good] * 3)
    report = json.loads(path.read_text())
    report["draws"]["tau"] = [0.1]
    path.write_text(json.dumps(report))
    with pytest.raises(hipjax.InputError, match="all of the same length"):
        hipjax.predict(frame, parameter_set=str(path), uncertainty=True)


def test_uncertainty_needs_draws():
    frame = pd.DataFrame([dict(sex="F", height_m=1.62, mass_kg=70.0)])
    with pytest.raises(hipjax.InputError, match="no posterior draws"):
        hipjax.predict(frame, parameter_set="lau2022", uncertainty=True)



def test_workers_must_be_at_least_one(rigid):
    with pytest.raises(ValueError, match="workers 0 must be at least 1"):
        bayes.sample(rigid, chains=2, draws=1, warmup=1, workers=0)


SAMPLER_SCRIPT = """
import json, sys
import numpy as np
from hipjax import data
from fitting import bayes

if __name__ == "__main__":
    t = data.load_calibration_targets()
    cal = bayes.prepare(t[t["floor"] == "rigid"].iloc[:4])
    # One process running the chains one after another compiles the one-chain
    # program that each spawned worker then reads from the compilation cache.
    runs = [bayes.sample(cal, chains=2, draws=10, warmup=10, workers=1,
                         chain_method="sequential"),
            bayes.sample(cal, chains=2, draws=10, warmup=10, workers=2)]
    with open(sys.argv[1], "w") as f:
        json.dump([bayes.theta_draws(r).tolist() for r in runs], f)
"""


def test_two_processes_draw_what_one_draws(tmp_path):
    """The multi-process sampler (spawned workers, one chain each) gives the
    draws of the one-process run (each chain has its own key). Run in a child
    process with a timeout, so that a hung pool fails the test instead of
    hanging the suite. Tolerance 1e-8: the same one-chain program in every
    process (the chains' keys and starts, the MAP fit, the pickled
    calibration and the gathering of the parts are what could differ)."""
    import subprocess
    import sys

    script = tmp_path / "sample.py"
    script.write_text(SAMPLER_SCRIPT)
    # The draws go to a file: the workers' runtimes may write to stdout too.
    result = tmp_path / "draws.json"
    done = subprocess.run([sys.executable, str(script), str(result)], capture_output=True,
                          text=True, timeout=420)
    assert done.returncode == 0, done.stderr[-2000:]
    one, two = (np.asarray(x) for x in json.loads(result.read_text()))
    assert one.shape == two.shape == (20, 5)
    assert np.allclose(one, two, rtol=0, atol=1e-8)


def test_a_combination_the_data_leave_to_the_prior_is_not_identified():
    # A linear-Gaussian posterior in closed form: priors N(0, 0.5^2) on two
    # parameters, and measurements that fix only their sum (noise sd 0.01).
    # Each alone has sd 0.5 / sqrt(2) = 0.35, under the coordinatewise test's
    # 0.9 x 0.5, but along a - b the spread is the prior's (ratio 1): the fit
    # must say identified: false and name both. With a second measurement of
    # their difference, it is identified.
    from types import SimpleNamespace

    from fitting.cli import bayes as cli_bayes

    names = ("log_k_F", "dexp_F")
    prior = np.array([bayes.PRIOR_SD[n] for n in names])
    sum_only = np.array([[1.0, 1.0]])
    both = np.array([[1.0, 1.0], [1.0, -1.0]])
    cal = SimpleNamespace(names=names)
    for design, want in ((sum_only, False), (both, True)):
        precision = np.diag(1 / prior**2) + design.T @ design / 0.01**2
        cov = np.linalg.inv(precision)
        sd = np.sqrt(np.diag(cov))
        assert np.all(sd < cli_bayes.PRIOR_LIKE * prior)
        identified, notes = cli_bayes._identified(cal, sd, cov)
        assert identified is want, notes
        if not want:
            assert len(notes) == 1 and "log_k_F" in notes[0] and "dexp_F" in notes[0]
            (found, ratio), = cli_bayes.prior_like_directions(names, cov, prior)
            # the direction a - b: precision 1 / 0.5^2 exactly, ratio 1 to rounding
            assert ratio == pytest.approx(1.0, rel=1e-9)


def test_a_non_finite_gradient_stops_the_map_fit_with_a_message(rigid):
    # A predictor whose value is finite everywhere but whose gradient is not
    # (d sqrt(u) / du at u = 0 is infinite, times 0: NaN): the start is not
    # checked for its gradient, so the fit's end point must be.
    def predict(theta):
        return jnp.ones(rigid.n_targets) * (1.0 + jnp.sqrt(jnp.abs(theta[0] - theta[0])))

    with pytest.raises(ValueError, match="MAP fit ended on non-finite values"):
        bayes.map_fit(rigid, predict=predict)


def test_nuts_on_the_compiled_potential_draws_what_nuts_on_the_model_draws():
    # bayes._nuts hands numpyro the model's potential instead of the model
    # (no op-by-op set-up); the mass matrix must be laid out as numpyro lays it
    # out for a model, or the momenta and so every draw differ. A small model
    # with a positive and a vector site, warm-up long enough for numpyro to
    # adapt the mass matrix (its first window closes at iteration 100). The
    # same program but for where the potential is compiled: 1e-10. (The
    # default diagonal mass; the dense one's block is laid out the same way.)
    import numpyro
    import numpyro.distributions as dist
    from numpyro.infer import MCMC, NUTS

    def model():
        a = numpyro.sample("a", dist.Normal(0.0, 1.0))
        s = numpyro.sample("s", dist.HalfNormal(1.0))
        b = numpyro.sample("b", dist.Normal(jnp.zeros(2), 2.0))
        numpyro.sample("y", dist.Normal(a + b[0] - 0.5 * b[1], s),
                       obs=jnp.array([0.3, 0.5, 0.1, -0.2]))

    init = {"a": jnp.array([0.1, 0.2]), "s": jnp.array([0.0, -0.1]),
            "b": jnp.array([[0.1, -0.3], [0.2, 0.0]])}
    keys = jax.random.split(jax.random.PRNGKey(3), 2)
    draws = []
    for kernel in (NUTS(model, target_accept_prob=0.9, max_tree_depth=6),
                   bayes._nuts(model, init, target_accept=0.9, dense_mass=False,
                               max_tree_depth=6)):
        mcmc = MCMC(kernel, num_warmup=150, num_samples=20, num_chains=2,
                    chain_method="vectorized", progress_bar=False)
        mcmc.run(keys, init_params=init)
        draws.append(mcmc.get_samples(group_by_chain=True))
    # the model's draws are constrained, the potential's unconstrained (s = exp)
    np.testing.assert_allclose(draws[1]["a"], draws[0]["a"], rtol=0, atol=1e-10)
    np.testing.assert_allclose(draws[1]["b"], draws[0]["b"], rtol=0, atol=1e-10)
    np.testing.assert_allclose(np.exp(draws[1]["s"]), draws[0]["s"], rtol=1e-10)


def test_the_calibrations_relaxed_steps_against_steps_four_times_finer():
    # The sampler's plan (light floors FINE_RELAX and the body's mode
    # BODY_RELAX levels coarser than the general criterion, centred as
    # `sample` centres it) against dt / 4 with neither relaxation, for every
    # target of data/calibration_targets.csv under the recommended series law,
    # at its centre and at two draws across half the prior SDs. The bars are a
    # hundredth of the likelihood's smallest scales: 1e-3 relative on forces
    # and stiffnesses (model error ~0.2 on the log scale) and 5e-3 pp on
    # attenuations (the smallest reported SD, 0.5 pp). Measured: 2.5e-5 and
    # 2.1e-4 pp; with the light floors one level coarser still (FINE_RELAX 2)
    # 0.099 pp, which fails. The body's relaxation already puts every rigid
    # row at the base step here (a larger BODY_RELAX changes nothing).
    t = data.load_calibration_targets()
    cal = bayes.centred(bayes.prepare(t, law="series"), np.zeros(6))
    fine = bayes.prepare(t, law="series", dt=bayes.CALIBRATION_DT_S / 4, fine_relax=0,
                         body_relax=0)
    sd = np.array([bayes.PRIOR_SD[n] for n in cal.names])
    theta = np.stack([np.zeros(6), 0.5 * sd, -0.5 * sd * np.array([1, -1, 1, -1, 1, -1])])
    a = np.asarray(jax.jit(jax.vmap(lambda x: bayes.predict(cal, x)))(theta))
    b = np.asarray(jax.jit(jax.vmap(lambda x: bayes.predict(fine, x)))(theta))
    assert min(g.cfg.dt for g in cal.plan.groups) > min(g.cfg.dt for g in fine.plan.groups)
    rel = np.abs(a[:, cal.log_target] / b[:, cal.log_target] - 1)
    assert rel.max() < 1e-3, rel.max()
    assert np.abs(a - b)[:, ~cal.log_target].max() < 5e-3


def test_a_measurement_given_twice_is_named_by_the_bayesian_fit(tmp_path):
    # map and nuts counted a row repeated under another id (and cited from
    # another notebook) as a second measurement without a word; lsq says it
    # counts it once.
    from fitting.cli.bayes import _warnings

    rows = pd.DataFrame({"target_id": ["d1", "d2", "d1b"], "study": "lab",
                         "sex": ["F", "M", "F"], "height_m": [1.60, 1.78, 1.60],
                         "mass_kg": [55.0, 78.0, 55.0], "fall": "pointmass",
                         "drop_height_m": 0.05, "floor": "rigid", "quantity": "peak_force",
                         "value": [1150.0, 1450.0, 1150.0], "sd": 80.0,
                         "source": ["nb1", "nb1", "nb2"], "obtained": "reported"})
    for frame, want in ((rows, True), (rows.iloc[:2], False)):
        path = tmp_path / "m.csv"
        frame.to_csv(path, index=False)
        cal = bayes.prepare(str(path))
        said = _warnings(cal, None, np.ones(np.shape(cal.design.weights)[1]))
        assert any("target(s) ['d1b'] repeat an earlier row" in w for w in said) == want


def test_a_measurements_file_s_bad_row_is_named_by_the_file_and_row(tmp_path):
    # The Bayesian fit's errors said "targets, row 1"; they name the file and
    # its row, and a height in cm says so.
    rows = pd.DataFrame({"target_id": ["d1", "d2"], "study": "lab", "sex": ["F", "M"],
                         "height_m": [1.60, 178.0], "mass_kg": [55.0, 78.0],
                         "fall": "pointmass", "drop_height_m": 0.05, "floor": "rigid",
                         "quantity": "peak_force", "value": [1150.0, 1450.0], "sd": 80.0})
    path = tmp_path / "m.csv"
    rows.to_csv(path, index=False)
    with pytest.raises(hipjax.InputError, match=r"m.csv, row 2, column 'height_m': 178 is "
                                                r"outside .* \(in cm or mm\? give metres\)"):
        bayes.prepare(str(path))
    from fitting import experiments

    with pytest.raises(hipjax.InputError, match=r"m.csv, row 2, column 'height_m'"):
        bayes.prepare(experiments.read(str(path)))


def test_priors_centred_on_a_set_fitted_to_the_same_targets_are_warned(tmp_path):
    # Priors centred on a set fitted to these targets count them twice. The
    # shipped sets fitted to data/calibration_targets.csv, a fit result (by
    # its residuals' target ids) and a set hipjax fitted elsewhere are named;
    # the paper's set is not.
    targets = data.load_calibration_targets()
    two = targets.iloc[:2]
    assert bayes.reused_targets("lau2022", targets) is None
    said = bayes.reused_targets("hipjax-calibrated", two)
    assert f"2 of these 2 targets were among its data ({sorted(two.target_id)})" in said
    assert "hipjax-calibrated" in said and "lau2022" in said
    assert "where these targets were among its data" in \
        bayes.reused_targets("hipjax-experiments", two)
    fit = tmp_path / "fit.json"
    fit.write_text(json.dumps({"parameter_set_base": "lau2022", "method": "map",
                               "spring_law": "nested", "contact": "kelvin_voigt",
                               "parameters": {},
                               "residuals": [{"target_id": targets.target_id[1]},
                                             {"target_id": "elsewhere"}]}))
    said = bayes.reused_targets(str(fit), two)
    assert f"1 of these 2 targets were among its data (['{targets.target_id[1]}'])" in said


def test_theta_of_the_wrong_length_or_a_missing_value_is_refused(rigid):
    # A theta one short ran with log_c read from the next entry (JAX clamps an
    # index past the end): 4025 N where the full theta gives 4659 N; a NaN
    # measured value failed inside numpyro ("invalid scale parameter").
    zeros = np.zeros(len(rigid.names))
    with pytest.raises(ValueError, match="theta of shape \\(4,\\): give the 5 coefficients"):
        bayes.predict(rigid, zeros[:-1])
    with pytest.raises(ValueError, match="theta of shape \\(6,\\)"):
        bayes.predict(rigid, np.zeros(6))
    # a dict by name (map_fit's values) is the same point
    np.testing.assert_array_equal(bayes.predict(rigid, dict(zip(rigid.names, zeros))),
                                  bayes.predict(rigid, zeros))
    targets = data.load_calibration_targets()
    targets.loc[3, "value"] = np.nan
    with pytest.raises(hipjax.InputError, match="row 4, column 'value': the measured value is "
                                                "missing"):
        bayes.prepare(targets)


def test_a_posterior_fit_names_bmi_outliers_and_reports_only_the_scales_its_data_inform():
    # least squares said so; map and nuts did not (predict flags such rows)
    import warnings

    from fitting import experiments
    from fitting.cli.bayes import _warnings

    frame = pd.DataFrame({"target_id": ["s0", "s1", "s2"], "study": "lab",
                          "sex": ["F", "M", "M"], "height_m": [1.2, 1.8, 1.8],
                          "mass_kg": [102.4, 48.0, 80.0], "fall": "pointmass",
                          "drop_height_m": 0.05, "floor": "rigid",
                          "quantity": "peak_force", "value": [1500.0, 1000.0, 1300.0],
                          "sd": 100.0})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # no provenance columns
        cal = bayes.prepare(experiments.read(frame))
    said = _warnings(cal, None, np.full(cal.design.weights.shape[1], 0.01))
    # BMI 102.4 / 1.2^2 = 71.1 and 48 / 1.8^2 = 14.8, by hand
    assert "target(s) s0 (71.1), s1 (14.8): a BMI outside 17-38" in " ".join(said)
    # one study, no attenuation: tau and sigma_attenuation are their priors'
    # (tau's 0.2 was reported as a result)
    from fitting.cli.bayes import informed_scales

    scales = {"sigma_model": 0.1, "sigma_attenuation": 5.0, "tau": 0.2}
    assert informed_scales(cal, scales) == {"sigma_model": 0.1}
