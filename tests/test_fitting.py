"""fitting/: recovery of known coefficients, loss gradients, intervals."""

import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest

import hipjax
from fitting import Problem, fit, intervals, with_scheme
from fitting.spec import ParameterSpec, apply, get

TRUE = {"stiffness_coefficient_F": 1500.0, "stiffness_exponent_F": -1.25,
        "damping_F_all": 520.0}
DT = 1e-4  # the synthetic data use the same dt: the test is of the fit, not of dt


def synthetic_cases(n=10, seed=3):
    rng = np.random.default_rng(seed)
    height = rng.uniform(1.5, 1.8, n)
    bmi = np.linspace(18, 36, n)
    return pd.DataFrame({"sex": "F", "height_m": height, "mass_kg": bmi * height**2,
                         "fall": "given", "velocity_m_s": rng.uniform(1.0, 3.5, n),
                         "effective_mass_kg": rng.uniform(20, 40, n)})


def true_params():
    base = with_scheme(hipjax.load_parameter_set(), "sex")
    return apply(base, list(TRUE), [jnp.asarray(v) for v in TRUE.values()])


def make_problem(cases, targets, start):
    cases = cases.assign(target_peak_N=targets)
    specs = [ParameterSpec("stiffness_coefficient_F", start[0], 100.0, 1e4),
             ParameterSpec("stiffness_exponent_F", start[1], -3.0, 0.0, "identity"),
             ParameterSpec("damping_F_all", start[2], 50.0, 3000.0)]
    base = with_scheme(hipjax.load_parameter_set(), "sex")
    return Problem(cases, base, specs, dt=DT)


def truth_peaks(cases):
    p = make_problem(cases, np.ones(len(cases)), list(TRUE.values()))
    return np.asarray(p.peaks(p.z0))


def test_noise_free_recovery():
    cases = synthetic_cases()
    problem = make_problem(cases, truth_peaks(cases), [1935.6, -1.4, 700.0])
    result = fit(problem, n_starts=1, lbfgs_steps=60, progress=False)
    assert result.converged
    # where each start ended, for the check for other minima
    assert len(result.start_points) == 1 and np.allclose(result.start_points[0], result.z)
    # Noise-free: residuals at round-off of the simulator (1e-12), well below
    # any fit tolerance; 1e-6 allows for the optimiser's stopping point.
    assert np.max(np.abs(np.asarray(problem.residuals(result.z)))) < 1e-6
    for name, value in TRUE.items():
        assert result.values[name] == pytest.approx(value, rel=5e-3), name


def test_noisy_intervals_cover_the_truth_at_about_the_nominal_rate():
    cases = synthetic_cases(n=12)
    clean = truth_peaks(cases)
    rng = np.random.default_rng(11)
    # Started away from the truth (the paper's coefficients and 700 N s/m), so
    # that an optimiser that does nothing cannot pass.
    problem = make_problem(cases, clean, [1935.6, -1.4, 700.0])
    hits, total, widths = 0, 0, []
    for _ in range(6):
        # One problem, new targets: the compiled optimiser steps are reused.
        problem = problem.with_targets(clean * (1 + 0.02 * rng.standard_normal(clean.size)))
        # gtol 1e-7 on a loss of ~2e-3: parameters to ~1e-5 relative, far
        # inside the ~5 % interval half-widths being checked.
        result = fit(problem, n_starts=1, adam_steps=0, lbfgs_steps=80, gtol=1e-7,
                     progress=False)
        assert result.converged
        ci, _ = intervals(problem, result)
        for name, value in TRUE.items():
            low, high = ci[name]
            hits += low <= value <= high
            total += 1
            widths.append((high - low) / abs(value))
    # Coverage must not come from width: full widths measured 0.12-0.95 of the
    # value (the exponent's widest); 2 leaves a margin of 2.
    assert max(widths) < 2.0, widths
    # 18 interval checks at a nominal 95 %: P(fewer than 14 hits) < 0.2 % for
    # a calibrated interval; a badly calibrated one (say 60 %) fails it.
    assert hits >= 14, f"{hits}/{total}"


def test_loss_gradient_against_central_differences():
    cases = synthetic_cases(n=6)
    problem = make_problem(cases, truth_peaks(cases) * 1.05, [1700.0, -1.3, 600.0])
    z = problem.z0
    grad = np.asarray(jax.grad(problem.loss)(z))
    for i in range(z.size):
        h = 1e-5
        e = jnp.zeros_like(z).at[i].set(h)
        fd = (float(problem.loss(z + e)) - float(problem.loss(z - e))) / (2 * h)
        # Central differences in z with h = 1e-5: truncation ~h^2 = 1e-10
        # relative; 1e-5 allows for the round-off of a loss ~1e-3.
        assert grad[i] == pytest.approx(fd, rel=1e-5, abs=1e-9)


def test_jacobian_matches_jacfwd():
    cases = synthetic_cases(n=4)
    problem = make_problem(cases, truth_peaks(cases), [1700.0, -1.3, 600.0])
    np.testing.assert_allclose(problem.jacobian(problem.z0),
                               jax.jacfwd(problem.residuals)(problem.z0), rtol=1e-10)


def test_range_targets_are_zero_inside():
    cases = synthetic_cases(n=3)
    peaks = truth_peaks(cases)
    cases = cases.assign(target_low_N=peaks * [0.9, 1.1, 0.5],
                         target_high_N=peaks * [1.1, 1.2, 0.6])
    p = make_problem(cases, np.full(3, np.nan), list(TRUE.values()))
    r = np.asarray(p.residuals(p.z0))
    assert r[0] == 0.0
    assert r[1] == pytest.approx(1 / 1.1 - 1)
    assert r[2] == pytest.approx(1 / 0.6 - 1)


def test_spec_validation_and_names():
    with pytest.raises(ValueError, match="outside"):
        ParameterSpec("damping_F_all", 10000.0, 10.0, 5000.0)
    with pytest.raises(ValueError, match="log transform"):
        ParameterSpec("stiffness_exponent_F", -1.0, -3.0, 0.0, "log")
    p = true_params()
    assert get(p, "damping_F_all") == pytest.approx(520.0)
    with pytest.raises(ValueError, match="unknown parameter"):
        get(p, "spring_constant")


def test_cli_fit_writes_the_promised_json(tmp_path):
    from hipjax import cli

    cases = synthetic_cases(n=6).assign(tissue_damping_N_s_per_m=TRUE["damping_F_all"])
    base = hipjax.load_parameter_set()
    truth = apply(base, ["stiffness_coefficient_F", "stiffness_exponent_F"],
                  [jnp.asarray(1500.0), jnp.asarray(-1.25)])
    cases["target_peak_N"] = hipjax.predict(cases, parameter_set=truth).peak_force_N
    cases["study"] = ["a", "a", "b", "b", "c", "c"]
    src, out = tmp_path / "cases.csv", tmp_path / "fit.json"
    cases.to_csv(src, index=False)
    assert cli.main(["fit", "--cases", str(src), "--fit", "stiffness_coefficient_F",
                     "--fit", "stiffness_exponent_F", "--starts", "1",
                     "--output", str(out)]) == 0
    report = __import__("json").loads(out.read_text())
    for key in ("parameters", "ci95", "residuals", "loss", "converged", "identified"):
        assert key in report
    # what produced it: the input file and the flags given
    assert report["run"]["input"] == str(src) and report["run"]["starts"] == 1
    assert report["run"]["fit"] == ["stiffness_coefficient_F", "stiffness_exponent_F"]
    assert report["parameters"]["stiffness_coefficient_F"] == pytest.approx(1500.0, rel=5e-3)
    assert report["parameters"]["stiffness_exponent_F"] == pytest.approx(-1.25, rel=5e-3)
    low, high = report["ci95"]["stiffness_coefficient_F"]
    assert low <= report["parameters"]["stiffness_coefficient_F"] <= high
    assert len(report["residuals"]) == 6
    assert {"measured", "fitted", "rel_error"} <= set(report["residuals"][0])
    # the residuals and a parity plot beside the result
    assert len(pd.read_csv(tmp_path / "fit.residuals.csv")) == 6
    assert (tmp_path / "fit.parity.png").stat().st_size > 1000
    # what the input was told goes into the file too (stderr only, before): here,
    # a file of one's own without provenance columns
    assert any(w.startswith(f"{src}: no provenance columns") for w in report["warnings"])


def test_an_unidentified_fit_says_so(tmp_path, capsys):
    # Six pelvis-release drops of one BMI per sex cannot fix a BMI exponent:
    # the fit must say `identified: false`, naming the exponents, and print
    # its fitted values; the stiffness at BMI 25 (what the `stiffness` group
    # fits) is identified.
    from hipjax import cli

    cases = pd.DataFrame({"sex": ["F", "F", "F", "M", "M", "M"],
                          "height_m": [1.62, 1.62, 1.62, 1.78, 1.78, 1.78],
                          "mass_kg": [60.0] * 3 + [80.0] * 3, "fall": "pointmass",
                          "drop_height_m": [0.03, 0.05, 0.07] * 2,
                          "target_peak_N": [700, 900, 1050, 950, 1200, 1400]})
    src, out = tmp_path / "own.csv", tmp_path / "own.json"
    cases.to_csv(src, index=False)
    assert cli.main(["fit", "--input", str(src), "--fit", "stiffness", "--starts", "2",
                     "--output", str(out)]) == 0
    report = __import__("json").loads(out.read_text())
    assert report["identified"] is False
    # both sexes' exponents are named, each with an unbounded interval
    # (the data cannot move them), while the stiffness at BMI 25 keeps a
    # finite one
    rank = next(w for w in report["warnings"] if "rank deficient" in w)
    assert "stiffness_exponent_F" in rank and "stiffness_exponent_M" in rank
    # (JSON writes an unbounded end as null)
    for s in "FM":
        assert report["ci95"][f"stiffness_exponent_{s}"] == [None, None]
        assert all(np.isfinite(report["ci95"][f"stiffness_at_25_{s}"]))
    assert not any("stiffness_at_25" in w for w in report["warnings"])
    printed = capsys.readouterr().out
    assert "stiffness_at_25_F" in printed and "identified: False" in printed
    # each fitted value with its unit
    row = next(line for line in printed.splitlines() if "stiffness_at_25_F" in line)
    assert row.split()[2] == "kN/m"


def test_a_fit_pressed_on_its_bound_says_so_and_predict_s_refusal_is_passed_on(tmp_path,
                                                                              capsys):
    # Peaks of 40 kN from 5 cm drops push the stiffness onto its upper bound:
    # the fit reported converged: true, a value past the bound (10000.18),
    # an interval past it, advised refitting from a file that predict then
    # refused (1.19e7 N/m of tissue), and said nothing of that.
    import json

    from hipjax import cli

    cases = pd.DataFrame({"target_id": ["b1", "b2", "b3", "b4"], "sex": "F",
                          "height_m": [1.62, 1.70, 1.58, 1.58],
                          "mass_kg": [58.0, 66.0, 72.0, 72.0], "fall": "pointmass",
                          "drop_height_m": 0.05, "value": [40000, 42000, 41000, 41000]})
    src, out = tmp_path / "bound.csv", tmp_path / "bound.json"
    cases.to_csv(src, index=False)
    assert cli.main(["fit", "--input", str(src), "--fit", "stiffness_at_25_F", "--starts", "1",
                     "--output", str(out)]) == 0
    report = json.loads(out.read_text())
    assert report["converged"] is False and "stiffness_at_25_F" in report["message"]
    upper = 10000.0  # fitting.spec's bound of a stiffness at BMI 25, kN/m
    # on the bound, not past it (to rounding of exp(log(1e4))), and so its interval
    assert report["fitted_values"]["stiffness_at_25_F"] <= upper * (1 + 1e-12)
    assert report["ci95"]["stiffness_at_25_F"][1] <= upper * (1 + 1e-12)
    # an interval clipped at the bound says so, and the printout says converged: False
    assert any(w.startswith("stiffness_at_25_F: the 95 % interval is cut at its upper bound")
               for w in report["warnings"])
    assert "converged: False (" in capsys.readouterr().out
    refused = [w for w in report["warnings"] if w.startswith("predict refuses")]
    assert refused and "outside [100, 1e+07] N/m" in refused[0]
    assert not any("refit from the fitted values" in w for w in report["warnings"])
    # the fourth row copies the third: named, and counted once
    assert any("['b4'] repeat an earlier row" in w for w in report["warnings"])
    assert report["identified"] is False
    with pytest.raises(hipjax.InputError, match="outside"):
        hipjax.predict(cases.drop(columns=["target_id", "value"]), parameter_set=str(out))


def test_a_fit_of_a_group_frees_only_the_sexes_the_cases_hold():
    # Women only, `--fit stiffness`: the men's stiffness was left wherever a
    # random start put it (1200 kN/m at BMI 25, a file predict refused).
    women = pd.DataFrame({"sex": "F", "height_m": [1.62, 1.70], "mass_kg": [58.0, 66.0],
                          "fall": "pointmass", "drop_height_m": 0.05,
                          "target_peak_N": [1150.0, 1240.0]})
    with pytest.warns(UserWarning, match=r"no case is a man, so \['stiffness_at_25_M', "
                                         r"'stiffness_exponent_M'\] keep"):
        problem = Problem(women, "lau2022", ["stiffness"])
    assert problem.names == ("stiffness_at_25_F", "stiffness_exponent_F")
    with pytest.raises(hipjax.InputError, match="--fit stiffness_at_25_M: no case is a man"):
        Problem(women, "lau2022", ["stiffness_at_25_F", "stiffness_at_25_M"])
    # `--fit damping` on the same women (BMI 22.1 and 22.8, both WHO "normal")
    # froze the other seven classes without a word
    with pytest.warns(UserWarning, match=r"BMI class of \['damping_F_underweight', "
                                         r"'damping_F_overweight'.*'damping_M_obese'\]"):
        problem = Problem(women, "lau2022", ["damping"])
    assert problem.names == ("damping_F_normal",)
    # every weight 0: nothing to fit (the start was reported as the fit)
    with pytest.raises(hipjax.InputError, match="every row's weight is 0"):
        Problem(women.assign(weight=0.0), "lau2022", ["stiffness"])


def test_fit_names_are_read_without_regard_to_case():
    # --fit STIFFNESS was refused as unknown, where --floor SOFT and
    # --method LSQ are read (the README: names without regard to case)
    from fitting import spec

    params = hipjax.load_parameter_set("lau2022")
    assert spec.canonical(params, "STIFFNESS") == "stiffness"
    assert spec.canonical(params, "Damping") == "damping"
    assert spec.canonical(params, "Stiffness_At_25_F") == "stiffness_at_25_F"
    assert spec.canonical(params, "STIFFNESS_COEFFICIENT_F") == "stiffness_coefficient_F"
    assert spec.canonical(params, "nosuch") == "nosuch"  # refused later, with the list


def test_an_exact_copy_is_not_a_second_measurement(tmp_path):
    # One drop written twice: the residual variance of an exact fit is 0,
    # and the interval was [22.93, 22.93], "identified". One row gives an
    # unbounded interval; so do two copies of it.
    import json

    from hipjax import cli

    row = {"sex": "F", "height_m": 1.62, "mass_kg": 58.0, "fall": "pointmass",
           "drop_height_m": 0.05, "value": 1150.0}
    src, out = tmp_path / "dup.csv", tmp_path / "dup.json"
    pd.DataFrame([row, row]).to_csv(src, index=False)
    assert cli.main(["fit", "--input", str(src), "--fit", "stiffness_at_25_F", "--starts", "1",
                     "--output", str(out)]) == 0
    report = json.loads(out.read_text())
    assert report["ci95"]["stiffness_at_25_F"][1] is None and report["identified"] is False


def test_cli_fit_refuses_bad_cases(tmp_path):
    from hipjax import cli

    src = tmp_path / "cases.csv"
    synthetic_cases(n=3).assign(target_peak_N=[1000, -5, 2000],
                                tissue_damping_N_s_per_m=500).to_csv(src, index=False)
    assert cli.main(["fit", "--cases", str(src), "--fit", "stiffness_exponent_F"]) == 2


def test_a_fit_s_input_errors_name_the_file_s_row_and_its_template_is_csv(tmp_path, capsys):
    # lsq leaves out the attenuation row 1; the bad floor of file row 3 was
    # reported as "cases, row 2".
    from hipjax import cli

    src = tmp_path / "rows.csv"
    pd.DataFrame({"target_id": ["a1", "p2", "p3"], "sex": "F", "height_m": [1.62, 1.7, 1.7],
                  "mass_kg": [58.0, 66.0, 66.0], "fall": "pointmass", "drop_height_m": 0.05,
                  "quantity": ["attenuation", "peak_force", "peak_force"],
                  "value": [14.0, 1200.0, 1200.0], "reference_floor": ["rigid", "", ""],
                  "floor": ["soft", "rigid", "carpet"]}).to_csv(src, index=False)
    capsys.readouterr()
    assert cli.main(["fit", "--input", str(src), "--fit", "stiffness_at_25_F"]) == 2
    assert f"{src}, row 3, column 'floor': unknown floor 'carpet'" in capsys.readouterr().err
    # a template named .json was written as CSV; flags it does not use were accepted
    assert cli.main(["fit", "--template", str(tmp_path / "t.json")]) == 2
    assert "name it FILE.csv" in capsys.readouterr().err
    assert cli.main(["fit", "--template", str(tmp_path / "t.csv"), "--draws", "5"]) == 2
    assert "--draws: not used with --template" in capsys.readouterr().err
    assert not (tmp_path / "t.csv").exists() and not (tmp_path / "t.json").exists()


def test_uncertainty_from_an_unconverged_or_short_posterior_warns(tmp_path):
    # A nuts fit of 2 x 30 draws, converged: false, gave 5/50/95 % quantiles
    # with no word.
    import json

    from hipjax import posterior

    draws = {k: [1.0] * 10 for k in posterior.DRAW_COLUMNS}
    path = tmp_path / "nuts.json"
    path.write_text(json.dumps({"converged": False, "draws": draws}))
    with pytest.warns(posterior.PosteriorWarning) as caught:
        posterior.load(str(path))
    text = " ".join(str(w.message) for w in caught)
    assert "did not converge" in text and "10 posterior draws" in text
    path.write_text(json.dumps({"converged": True,
                                "draws": {k: [1.0] * posterior.PREDICT_DRAWS
                                          for k in posterior.DRAW_COLUMNS}}))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        posterior.load(str(path))


def test_a_measurements_file_s_misspelt_columns_and_sexes_are_refused_not_ignored():
    # A column the fit does not know was dropped without a word: `FLOOR` or
    # `flor` = soft fitted the rows on the rigid floor. Sex was read by its
    # first letter: 'mixed' and 'M/F' fitted as men.
    from fitting import experiments

    cases = synthetic_cases(n=2).assign(target_peak_N=[1500.0, 2500.0])
    for column, close in (("FLOOR", "floor"), ("flor", "floor"), ("mass_kgs", "mass_kg"),
                          ("tissue_thickness_mm", "tissue_thickness_m"),
                          ("Target_Peak_N", "target_peak_N")):
        with pytest.raises(hipjax.InputError, match=f"unknown column '{column}': did you "
                           f"mean '{close}'"):
            experiments.read(cases.assign(**{column: 1.0}))
    with pytest.warns(UserWarning, match=r"\['my_label'\] are not columns of the "
                      "measurements format.*ignored"):
        assert len(experiments.read(cases.assign(my_label="x"))) == 2
    for sex in ("mixed", "M/F", "Frau"):
        with pytest.raises(hipjax.InputError, match=f"row 1, column 'sex': sex '{sex}' must "
                           "be F or M"):
            experiments.read(cases.assign(sex=sex))
    with pytest.warns(UserWarning):
        read = experiments.read(cases.assign(sex=["female", "Male"]))
        assert list(read.male_fraction) == [0.0, 1.0]
        # a group's male_fraction stands in for its sex
        assert list(experiments.read(cases.assign(sex="mixed", male_fraction=0.4))
                    .male_fraction) == [0.4, 0.4]


def test_a_measurement_with_a_protector_is_refused_not_fitted_bare(tmp_path, capsys):
    # No fit simulates a pad: a padded row (a named protector, or a custom
    # pad's column) is refused by name for every method, where lsq once ran
    # it bare. 'none' and empty cells are bare rows and read as such.
    from fitting import experiments
    from hipjax import cli

    cases = synthetic_cases(n=3).assign(target_peak_N=[1500.0, 2500.0, 2000.0])
    for column, cells in (("protector", ["none", "Hipsaver", ""]),
                          ("protector_thickness_m", [None, 0.01, None])):
        with pytest.raises(hipjax.InputError, match=f"row 2, column '{column}': hipjax fit "
                           "simulates hips without a protector"):
            experiments.read(cases.assign(**{column: cells}))
    with pytest.warns(UserWarning, match="no provenance columns"):
        assert len(experiments.read(cases.assign(protector=["none", "", "None"]))) == 3
    with pytest.raises(hipjax.InputError, match="cases, row 3, column 'protector': a fit "
                       "simulates hips without a protector"):
        Problem(cases.assign(protector=["none", None, "Hipsaver"]), "lau2022", ["damping"])
    src = tmp_path / "padded.csv"
    cases.assign(protector="Safehip Soft").to_csv(src, index=False)
    capsys.readouterr()
    assert cli.main(["fit", "--input", str(src), "--fit", "damping"]) == 2
    assert "without a protector" in capsys.readouterr().err


def test_problem_takes_names_and_a_fit_warns_where_it_means_little(tmp_path):
    from hipjax import cli

    cases = synthetic_cases(n=2).assign(target_peak_N=[1500.0, 2500.0])
    # Names as `hipjax fit --fit` takes them, and the parameter set by name.
    problem = Problem(cases, "lau2022", ["damping", "stiffness_exponent_F"])
    assert "stiffness_exponent_F" in problem.names
    assert any(n.startswith("damping_F_") for n in problem.names)
    src, out = tmp_path / "cases.csv", tmp_path / "fit.json"
    cases.to_csv(src, index=False)
    assert cli.main(["fit", "--input", str(src), "--fit", "damping", "--fit",
                     "stiffness_exponent_F", "--starts", "1", "--output", str(out)]) == 0

    def no_infinity(token):
        raise AssertionError(f"{token} is not valid JSON")

    report = __import__("json").loads(out.read_text(), parse_constant=no_infinity)
    assert any("free parameters for 2 targets" in w for w in report["warnings"])
    assert report["parameter_set_base"] == "lau2022"
    assert all("time_to_peak_s" in r for r in report["residuals"])


def test_a_fit_result_file_is_a_parameter_set(tmp_path):
    """The JSON that `hipjax fit` writes is accepted by predict (CLI and Python),
    gives the fitted values, and names itself in the output."""
    import json
    from hipjax import cli

    path = tmp_path / "fit.json"
    path.write_text(json.dumps({"parameter_set_base": "lau2022",
                                "parameters": {"stiffness_exponent_F": -1.25,
                                               "damping_F_normal": 600.0}}))
    subject = pd.DataFrame({"sex": ["F"], "height_m": [1.65], "mass_kg": [60.0]})
    out = hipjax.predict(subject, parameter_set=str(path))
    expected = apply(hipjax.load_parameter_set(), ["stiffness_exponent_F", "damping_F_normal"],
                     [jnp.asarray(-1.25), jnp.asarray(600.0)])
    ref = hipjax.predict(subject, parameter_set=expected)
    assert out.peak_force_N[0] == ref.peak_force_N[0]
    assert out.tissue_damping_N_s_per_m[0] == 600.0
    assert out.parameter_set[0] == "lau2022+fit.json"
    csv = tmp_path / "out.csv"
    assert cli.main(["predict", "--sex", "F", "--height-m", "1.65", "--mass-kg", "60",
                     "--parameter-set", str(path), "--output", str(csv)]) == 0
    assert pd.read_csv(csv).peak_force_N[0] == pytest.approx(ref.peak_force_N[0], rel=1e-12)
    bad = tmp_path / "bad.json"
    bad.write_text("{}")
    with pytest.raises(hipjax.InputError, match="not a hipjax fit result"):
        hipjax.predict(subject, parameter_set=str(bad))
    # A fit with its own BMI classes (`--bmi-classes sex`: damping_F_all, ...)
    # records them, and predict takes its damping from them (such a file was
    # refused: lau2022's classes have no 'all').
    by_sex = tmp_path / "by_sex.json"
    by_sex.write_text(json.dumps({"parameter_set_base": "lau2022",
                                  "parameters": {"damping_F_all": 610.0, "damping_M_all": 820.0},
                                  "damping_classes": {"edges": [], "labels": ["all"]}}))
    two = pd.concat([subject, subject.assign(sex="M", height_m=1.8, mass_kg=85.0)])
    got = hipjax.predict(two, parameter_set=str(by_sex))
    assert list(got.tissue_damping_N_s_per_m) == [610.0, 820.0]
    assert list(got.damping_class) == ["F_all", "M_all"]
    by_sex.write_text(json.dumps({"parameter_set_base": "lau2022",
                                  "parameters": {"damping_F_all": 610.0},
                                  "damping_classes": {"edges": [], "labels": ["all"]}}))
    with pytest.raises(hipjax.InputError, match="a class without its damping"):
        hipjax.predict(two, parameter_set=str(by_sex))
    # classes out of order gave a BMI-27 woman one class's label and another's damping
    by_sex.write_text(json.dumps({"parameter_set_base": "lau2022",
                                  "parameters": {f"damping_{s}_{c}": 500.0
                                                 for s in "FM" for c in "abc"},
                                  "damping_classes": {"edges": [30, 25],
                                                      "labels": ["a", "b", "c"]}}))
    with pytest.raises(hipjax.InputError, match=r"edges \[30.0, 25.0\] must be finite BMIs in "
                                                "increasing order"):
        hipjax.predict(two, parameter_set=str(by_sex))


def test_huber_loss_is_the_documented_function():
    cases = synthetic_cases(n=5)
    targets = truth_peaks(cases) * np.array([1.0, 1.05, 0.7, 1.3, 0.98])  # two outliers
    cases = cases.assign(target_peak_N=targets)
    specs = [ParameterSpec("damping_F_all", 600.0, 50.0, 3000.0)]
    base = with_scheme(hipjax.load_parameter_set(), "sex")
    problem = Problem(cases, base, specs, loss="huber", huber_delta=0.1, dt=DT)
    r = np.asarray(problem.residuals(problem.z0))
    # rho(r) = r^2 inside the knee, 2 d |r| - d^2 outside (module docstring).
    rho = np.where(np.abs(r) <= 0.1, r**2, 2 * 0.1 * np.abs(r) - 0.1**2)
    assert (np.abs(r) > 0.1).sum() >= 2  # both sides of the knee are exercised
    assert float(problem.loss(problem.z0)) == pytest.approx(0.5 * rho.sum(), rel=1e-12)


def test_problem_is_immutable_and_new_targets_reuse_the_compilation():
    from fitting import optimize

    cases = synthetic_cases(n=4)
    clean = truth_peaks(cases)
    problem = make_problem(cases, clean, [1935.6, -1.4, 700.0])
    with pytest.raises(AttributeError, match="immutable"):
        problem.cfg = None
    with pytest.raises(AttributeError, match="immutable"):
        problem.targets = None
    # Named targets, read from the cases' columns.
    np.testing.assert_array_equal(np.asarray(problem.targets.peak_N), clean)
    assert not np.asarray(problem.targets.is_range).any()
    # A pytree whose leaves are the targets alone.
    assert len(jax.tree.leaves(problem)) == len(problem.targets)
    z = problem.z0
    optimize._value_and_grad(problem, z)
    compiled = optimize._value_and_grad._cache_size()
    noisy = clean * 1.03
    other = problem.with_targets(noisy)
    value, _ = optimize._value_and_grad(other, z)
    assert optimize._value_and_grad._cache_size() == compiled
    # The same loss as a problem built from scratch on those targets (same
    # program, same inputs: to rounding, 1e-12).
    fresh = make_problem(cases, noisy, [1935.6, -1.4, 700.0])
    assert float(value) == pytest.approx(float(fresh.loss(z)), rel=1e-12)
    assert float(problem.loss(z)) != pytest.approx(float(value), rel=1e-6)
    with pytest.raises(ValueError, match="shape"):
        problem.with_targets(clean[:2])


def test_problem_runs_light_floors_at_the_step_predict_plans():
    """Cases on 1-2 mm floors, whose fast mode the default step does not
    resolve (at 5e-5 s their peaks come out 2-4x too high), run at predict's
    finer steps."""
    cases = pd.DataFrame({"sex": "F", "height_m": 1.65, "mass_kg": 60.0,
                          "floor": ["custom", "custom", "rigid"],
                          "floor_stiffness_N_per_m": [5e4, 2e5, np.nan],
                          "floor_thickness_m": [0.001, 0.002, np.nan],
                          "target_peak_N": 3000.0})
    problem = Problem(cases, "lau2022", ["stiffness_exponent_F"])
    assert problem.step_levels[0] > 0 and problem.step_levels[1] > 0
    assert problem.step_levels[2] == 0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        planned = hipjax.predict(cases.drop(columns="target_peak_N"), spring="smooth")
        # The problem's plan holds for a stiffness and damping within
        # PLAN_FACTOR of the start: at least as fine as predict's step.
        steps = problem.cfg.dt / 2.0**problem.step_levels
        assert np.all(steps <= planned.time_step_s.to_numpy())
        # predict at the problem's own steps, row by row: the same equations
        # at the same steps, differing only in the scan's unroll and early
        # exit, i.e. in rounding: 1e-9.
        same = [hipjax.predict(cases.drop(columns="target_peak_N").iloc[[i]], spring="smooth",
                               dt=steps[i]) for i in range(len(cases))]
    assert all(float(s.time_step_s.iloc[0]) == steps[i] for i, s in enumerate(same))
    np.testing.assert_allclose(np.asarray(problem.peaks(problem.z0)),
                               [float(s.peak_force_N.iloc[0]) for s in same], rtol=1e-9)
    assert problem.unresolved(problem.z0).size == 0
    # A much stiffer tissue (exponent -1.4 -> 0.5: about 350x at BMI 22, far
    # past the plan's PLAN_FACTOR) raises the 2 mm floor's mode frequency
    # beyond its planned step (the 1 mm floor's step is set by its damping
    # rate, which the stiffness leaves alone), and the body's own mode on the
    # tissue beyond the rigid floor's (from about 16x, exponent -0.5, on).
    assert problem.unresolved(problem.z0.at[0].set(-1.0)).size == 0
    assert list(problem.unresolved(problem.z0.at[0].set(-0.5))) == [2]
    stiff = problem.z0.at[0].set(0.5)
    assert list(problem.unresolved(stiff)) == [1, 2]


def test_a_problem_runs_its_parameter_set_s_own_law_and_contact():
    # hipjax-calibrated brings the series law and Hunt-Crossley contact:
    # a fit from it must simulate them, as predict does (run with the
    # problem's smooth spring, at the problem's own step). Under the nested
    # law and Kelvin-Voigt contact these drops peak up to 4 % apart.
    cases = pd.DataFrame({"sex": ["F", "M", "F"], "height_m": [1.62, 1.78, 1.70],
                          "mass_kg": [60.0, 85.0, 52.0], "fall": "pointmass",
                          "drop_height_m": [0.05, 0.05, 0.03], "target_peak_N": 1000.0})
    problem = Problem(cases, "hipjax-calibrated", ["stiffness_exponent_F"])
    assert (problem.cfg.spring_law.value, problem.cfg.contact.value) == ("series",
                                                                          "hunt_crossley")
    steps = problem.cfg.dt / 2.0**problem.step_levels
    same = [hipjax.predict(cases.drop(columns="target_peak_N").iloc[[i]], spring="smooth",
                           dt=steps[i], parameter_set="hipjax-calibrated")
            for i in range(len(cases))]
    # the same equations at the same steps: rounding only
    np.testing.assert_allclose(np.asarray(problem.peaks(problem.z0)),
                               [float(s.peak_force_N.iloc[0]) for s in same], rtol=1e-9)
    nested = Problem(cases, "hipjax-calibrated", ["stiffness_exponent_F"],
                     spring_law="nested", contact="kelvin_voigt")
    assert nested.cfg.spring_law.value == "nested"
    moved = np.asarray(nested.peaks(nested.z0)) / np.asarray(problem.peaks(problem.z0)) - 1
    assert np.max(np.abs(moved)) > 0.02


def test_lsq_warnings_name_the_targets_by_their_ids():
    # A warning about particular targets names them as the measurements file
    # does (target_id), not by position or as NumPy scalars.
    import types

    from fitting.cli.lsq import _warnings

    problem = types.SimpleNamespace(targets=types.SimpleNamespace(peak_N=np.ones(3)),
                                    specs=(), unresolved=lambda z: np.array([2], np.int64),
                                    cases=pd.DataFrame({"case_id": ["drop_a", "drop_b",
                                                                    "drop_c"],
                                                        "study": "s", "height_m": [1, 2, 3]}))
    out = _warnings(["damping_F_normal"], problem, np.array([0.0, 0.02, 0.0]), {}, None,
                    ["drop_a", "drop_b", "drop_c"])
    assert any("['drop_a', 'drop_c']" in w and "instant of contact" in w for w in out)
    assert any("['drop_c']" in w and "finer time step" in w for w in out)
    assert not any("np." in w or "int64" in w for w in out)


def test_a_second_minimum_as_good_as_the_fit_s_unidentifies_it():
    # A start that ends as well as the best one, at a point outside the best's
    # 95 % intervals, is a second minimum the data cannot tell from the first.
    # Residuals z^2 - a_i have minima at z = +1 and -1 with the same loss;
    # s^2 = sum r^2 / (4 - 1) = 0.025 / 3, and the intervals admit a loss up
    # to q^2 s^2 / 2 = 0.0422 above the best, q = 3.1824 the 97.5 % quantile of
    # Student's t with 3 degrees of freedom (by hand, the quantile from tables
    # and scipy.stats.t.ppf; not from the code).
    import types

    from fitting.optimize import FitResult
    from fitting.uncertainty import identification

    a = np.array([0.9, 1.1, 0.95, 1.05])
    spec = types.SimpleNamespace(name="k", transform="identity", lower=-2.0, upper=2.0,
                                 from_z=lambda z: z)
    problem = types.SimpleNamespace(
        specs=(spec,), names=["k"], values=lambda z: np.asarray(z, float),
        lower=np.array([-2.0]), upper=np.array([2.0]),
        residuals=lambda z: np.asarray(z, float)[0] ** 2 - a,
        jacobian=lambda z: np.full((4, 1), 2.0 * np.asarray(z, float)[0]),
        targets=types.SimpleNamespace(weight=np.ones(4)),
        cases=pd.DataFrame({"case_id": list("abcd"), "study": "s", "a": a}))
    best = 0.5 * np.sum((1 - a) ** 2)  # 0.0125

    def result(*others, gradients=None):
        starts = [(0, best)] + [(k + 1, loss) for k, (loss, _) in enumerate(others)]
        points = [np.array([1.0])] + [np.array([z]) for _, z in others]
        return FitResult(names=["k"], values={"k": 1.0}, z=np.array([1.0]), loss=best,
                         converged=True, grad_norm=0.0, history=[], starts=starts,
                         wall_time_s=0.0, start_points=points,
                         start_gradients=gradients or [1e-9] * len(starts))

    ci, _ = intervals(problem, result())
    assert ci["k"][0] == pytest.approx(1 - 3.1824 * np.sqrt(0.025 / 3 / 16), rel=1e-4)
    assert identification(problem, result(), ci) == (True, [])
    # the same minimum reached twice is one minimum
    assert identification(problem, result((best, 1.0 + 1e-4)), ci)[0]
    identified, notes = identification(problem, result((best, -1.0)), ci)
    assert not identified and len(notes) == 1
    assert "start 2 ended at another minimum" in notes[0] and "k -1 (fitted 1)" in notes[0]
    # a loss just within, and just past, what the intervals admit
    assert not identification(problem, result((best + 0.0421, -1.0)), ci)[0]
    assert identification(problem, result((best + 0.0423, -1.0)), ci)[0]
    # a start stopped where the gradient is exactly 0 is on a plateau (a peak
    # that does not depend on the parameter there), said as such
    notes = identification(problem, result((best, -1.0), gradients=[1e-9, 0.0]), ci)[1]
    assert "start 2 ended on a plateau" in notes[0] and "another minimum" not in notes[0]


def test_a_fit_started_from_a_fit_result_is_a_parameter_set_on_its_own(tmp_path):
    # A fit from --parameter-set first.json wrote parameter_set_base
    # "lau2022+first.json", which no command could read back. It now names
    # the stored set, and carries the first file's values with its own.
    import json
    from hipjax import cli

    first = tmp_path / "first.json"
    first.write_text(json.dumps({"parameter_set_base": "lau2022",
                                 "parameters": {"stiffness_exponent_F": -1.25},
                                 "spring_law": "nested", "contact": "kelvin_voigt"}))
    cases = synthetic_cases(n=4)
    cases = cases.assign(target_peak_N=truth_peaks(cases) * 1.05)
    src, out = tmp_path / "cases.csv", tmp_path / "second.json"
    cases.to_csv(src, index=False)
    assert cli.main(["fit", "--input", str(src), "--fit", "damping_F_normal", "--starts", "1",
                     "--parameter-set", str(first), "--output", str(out)]) == 0
    report = json.loads(out.read_text())
    assert report["parameter_set_base"] == "lau2022"
    assert report["parameters"]["stiffness_exponent_F"] == -1.25
    second = hipjax.load_parameter_set(str(out))
    assert hipjax.params.value_of(second, "stiffness_exponent_F") == -1.25
    assert second.stored_name == "lau2022" and second.fit_file == str(out.resolve())
    # a file of the old form says what is wrong with it
    report["parameter_set_base"] = "lau2022+first.json"
    out.write_text(json.dumps(report))
    with pytest.raises(hipjax.InputError, match="another fit result's set, not a stored one"):
        hipjax.load_parameter_set(str(out))


def test_a_set_changed_in_python_is_recorded_as_changed():
    # with_values kept the set's name: a 20 kN/m skeleton gave 2252 N against
    # the set's 3806 N, and the output said "hipjax-calibrated".
    subject = pd.DataFrame({"sex": ["F"], "height_m": [1.62], "mass_kg": [58.0]})
    calibrated = hipjax.load_parameter_set("hipjax-calibrated")
    moved = hipjax.params.with_values(calibrated, ["skeletal_stiffness_kN_per_m"],
                                      [jnp.asarray(20.0)])
    same, other = (hipjax.predict(subject, parameter_set=p) for p in (calibrated, moved))
    assert same.parameter_set[0] == "hipjax-calibrated"
    assert other.parameter_set[0] == "hipjax-calibrated, modified (skeletal_stiffness_kN_per_m)"
    assert other.peak_force_N[0] < same.peak_force_N[0]
    from hipjax import population

    summary, _ = population.peaks_by_floor(subject, ["rigid"], parameter_set=moved,
                                           progress=False)
    assert summary.parameter_set[0] == other.parameter_set[0]


def test_a_fit_result_s_value_its_law_does_not_use_is_named(tmp_path):
    # a bottoming steepness in a series-law file was dropped without a word
    import json

    path = tmp_path / "series.json"
    path.write_text(json.dumps({"parameter_set_base": "lau2022",
                                "parameters": {"densification_factor": 5.0},
                                "spring_law": "series", "contact": "kelvin_voigt"}))
    with pytest.warns(UserWarning, match=r"\['densification_factor'\] are not constants of "
                                         "the series law"):
        hipjax.load_parameter_set(str(path))


def test_an_sd_in_another_unit_is_warned():
    # sd 0.07 N on a 1150 N peak (given in kN?) was taken as given
    from fitting import experiments

    rows = pd.DataFrame({"target_id": ["d1", "d2"], "sex": ["F", "M"],
                         "height_m": [1.60, 1.78], "mass_kg": [55.0, 78.0],
                         "fall": "pointmass", "drop_height_m": 0.05, "floor": "rigid",
                         "quantity": "peak_force", "value": [1150.0, 1450.0],
                         "sd": [0.07, 80.0]})
    with pytest.warns(UserWarning, match=r"row\(s\) \[1\]: sd is 6.1e-05 times the value"):
        experiments.read(rows)
    with warnings.catch_warnings():
        warnings.filterwarnings("error", message=".*sd is")
        experiments.read(rows.assign(sd=[80.0, 90.0]))


def test_a_fit_result_not_written_by_this_hipjax_is_named(tmp_path):
    import json

    path = tmp_path / "odd.json"
    path.write_text(json.dumps({"parameter_set_base": "lau2022", "parameters": {},
                                "spring_law": "nested", "contact": "kelvin_voigt",
                                "method": "bogus", "run": {"hipjax_version": "9.9.9"}}))
    with pytest.warns(UserWarning) as said:
        hipjax.load_parameter_set(str(path))
    text = " ".join(str(w.message) for w in said)
    assert "method 'bogus' is none of hipjax fit's" in text
    assert "written by hipjax 9.9.9, newer than this" in text


def test_a_problem_refuses_what_its_constructor_would_and_reads_one_name_as_one():
    # Found by using the Python API: a weight of -1 fitted "converged" (and
    # the intervals failed in an SVD), with_targets took negative and NaN
    # targets (a NaN fit said only "did not meet the gradient tolerance"), a
    # single name was read letter by letter, a dict of columns failed with
    # 'dict' has no attribute 'reset_index', and n_starts=0 ran one start.
    cases = synthetic_cases(n=4)
    cases = cases.assign(target_peak_N=truth_peaks(cases))
    with pytest.raises(hipjax.InputError, match=r"row 1, column 'weight': weight must be "
                                                r"finite and >= 0, not -1"):
        Problem(cases.assign(weight=[-1.0, 1.0, 1.0, 1.0]), "lau2022", ["stiffness_exponent_F"])
    problem = Problem(cases.to_dict("list"), "lau2022", "stiffness_exponent_F")
    assert problem.names == ("stiffness_exponent_F",)
    for bad in (-1000.0, np.nan):
        with pytest.raises(hipjax.InputError, match="row 1, column 'target_peak_N': targets "
                                                    "must be finite and > 0 N"):
            problem.with_targets([bad, 2000.0, 3000.0, 4000.0])
    with pytest.raises(TypeError, match="cases must be a DataFrame"):
        Problem([1.62, 1.70], "lau2022", "stiffness")
    with pytest.raises(ValueError, match="n_starts 0 must be a whole number >= 1"):
        fit(problem, n_starts=0)
