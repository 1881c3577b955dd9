"""The command line's conventions that need no simulation: flags matched
whole, floor and protector names checked where they are parsed, errors
naming the flag as the user wrote it, warnings printed one way."""

import logging
import warnings

import pytest

from hipjax import cli
from hipjax.commands import _common


def refused(capsys, *argv):
    """The one-line error of a command refused before it runs (exit 2)."""
    capsys.readouterr()
    try:
        code = cli.main(list(argv))
    except SystemExit as e:  # argparse's refusals
        code = e.code
    assert code == 2
    return capsys.readouterr().err.strip().splitlines()[-1]


def test_an_abbreviated_flag_is_refused_not_guessed(capsys):
    # argparse's default would read --height as --height-m (and population's
    # --n 10 as --num-processes 10, waiting for nine processes that never come)
    assert "unrecognized arguments: --height 1.6" in refused(
        capsys, "predict", "--sex", "F", "--height", "1.6", "--mass-kg", "60")


@pytest.mark.parametrize("argv, words", [
    (("population", "--floor", "nosuch"), "argument --floor: unknown floor 'nosuch'"),
    (("protector-design", "--floor", "NoSuch"), "argument --floor: unknown floor 'NoSuch'"),
    (("sobol", "--vary", "mass_kg=uniform:50,80", "--floor", "carpet"),
     "argument --floor: unknown floor 'carpet'"),
    (("protector-design", "--like", "nosuch"), "argument --like: unknown protector"),
    (("rig", "--protector", "nosuch"), "argument --protector: unknown protector"),
    (("population", "--protector", "nosuch"), "argument --protector: unknown protector"),
    (("floor-design", "--min-thickness-m", "0.2"),
     "--min-thickness-m 0.2 must be below --max-thickness-m 0.15"),
    (("protector-design", "--min-stiffness-N-per-m", "3e6"),
     "--min-stiffness-N-per-m 3e+06 must be below --max-stiffness-N-per-m 2e+06"),
    (("protector-design", "--pad-thickness-m", "0.01"),
     "--pad-thickness-m and --pad-stiffness-N-per-m are what the design chooses"),
    (("sobol", "--vary", "mass_kg=uniform:50,80", "--vary", "mass_kg=uniform:50,90"),
     "--vary names mass_kg more than once"),
    # the same name in other case is the same input; a fixed value is not
    # silently replaced by the samples; a category is not sampled as a number
    (("sobol", "--vary", "Mass_Kg=uniform:50,80", "--vary", "mass_kg=uniform:50,90"),
     "--vary names mass_kg more than once"),
    (("sobol", "--vary", "mass_kg=uniform:50,80", "--mass-kg", "70"),
     "--mass-kg and --vary mass_kg: give the mass one way"),
    (("sobol", "--vary", "height_m=uniform:1.5,1.8", "--height-m", "1.2"),
     "--height-m and --vary height_m: give the height one way"),
    (("sobol", "--vary", "sex=uniform:0,1"), "--vary sex: sex is not a number"),
    (("sobol", "--vary", "velocty_m_s=uniform:1,3"),
     "not a numeric input that can vary; inputs are drop_height_m"),
    (("sobol", "--vary", "velocty_m_s=uniform:1,3"), "protector_thickness_m"),
    (("sobol", "--vary", "velocity_m_s=uniform:1,2", "--fall", "given"),
     "--fall given needs --effective-mass-kg (or --vary effective_mass_kg=uniform:A,B)"),
    (("sobol", "--vary", "velocity_m_s=uniform:1,2", "--velocity-m-s", "2"),
     "--velocity-m-s and --vary velocity_m_s: give it one way"),
    (("sobol", "--vary", "mass_kg=uniform:50,80", "--fall", "pointmass", "--velocity-m-s",
      "2.5", "--drop-height-m", "0.1"), "not both: drop the drop height"),
    (("sobol", "--vary", "mass_kg=uniform:50,80", "--floor", "custom"),
     "--floor custom needs --floor-stiffness-N-per-m and --floor-thickness-m (or --vary "
     "floor_stiffness_N_per_m=uniform:A,B)"),
    (("sobol", "--vary", "mass_kg=uniform:50,80", "--floor", "soft",
      "--floor-stiffness-N-per-m", "2e5"), "--floor soft is a catalogue floor"),
    (("sobol", "--vary", "mass_kg=uniform:50,80", "--floor-damping-ratio", "0.3"),
     "--floor rigid has no damping ratio"),
    (("sobol", "--vary", "floor_thickness_m=uniform:0.01,0.05", "--floor", "custom",
      "--floor-thickness-m", "0.03"), "--floor-thickness-m and --vary floor_thickness_m"),
    (("sobol", "--vary", "mass_kg=uniform:50,80", "--fall", "pointmass"),
     "--fall pointmass needs --drop-height-m, or --vary drop_height_m=uniform:A,B"),
    (("sobol", "--vary", "velocity_m_s=uniform:1,3", "--fall", "pointmass",
      "--drop-height-m", "0.05"), "a pointmass fall takes its velocity from the drop height or "
     "from --vary velocity_m_s (or --velocity-m-s), not both"),
    (("sobol", "--vary", "mass_kg=uniform:50,80", "--drop-height-m", "0.05"),
     "the drop height is used by a pointmass fall only (--fall pointmass), not by --fall "
     "jackknife"),
    (("sobol", "--vary", "protector_thickness_m=uniform:0.01,0.03"),
     "a custom pad needs --pad-stiffness-N-per-m (or --vary protector_stiffness_N_per_m"),
    (("sobol", "--vary", "protector_thickness_m=uniform:0.01,0.03", "--pad-thickness-m",
      "0.02"), "--pad-thickness-m and --vary protector_thickness_m: give the pad's property"),
    (("sobol", "--vary", "mass_kg=uniform:50,80", "--pad-stiffness-N-per-m", "4e5",
      "--pad-thickness-m", "0.02", "--protector", "hipsaver"),
     "--protector 'Hipsaver' and a custom pad (--pad-* flags or varied protector_* columns)"),
    (("sobol", "--vary", "protector_thickness_m=uniform:0.01,0.3", "--pad-stiffness-N-per-m",
      "4e5"), "reaches 0.01 to 0.3, outside the input's valid range (0, 0.1]"),
    # options that would be ignored
    (("floor-design", "--quantile", "0.9"), "--quantile: used with --objective quantile only"),
    (("population", "--subjects", "10", "--drop-height-m", "0.3"),
     "--drop-height-m: used by a pointmass fall only"),
    (("population", "--subjects", "10", "--floor", "custom", "--floor-stiffness-N-per-m",
      "6e4"), "--floor custom needs --floor-thickness-m"),
    (("population", "--subjects", "10", "--floor", "soft", "--floor-thickness-m", "0.1"),
     "--floor-thickness-m: used with --floor custom only"),
    (("population", "--subjects", "10", "--floor", "all", "--floor", "custom"),
     "--floor custom needs --floor-stiffness-N-per-m and --floor-thickness-m"),
    (("population", "--coordinator", "10.0.0.1:1234"),
     "--coordinator: used with --num-processes above 1 only"),
    # the budget, before anything is built: 5e6 x 150 optimiser passes
    (("floor-design", "--subjects", "5000000"),
     "the largest cohort at these passes is 66,666"),
    (("protector-design", "--subjects", "100000", "--grid", "20"),
     "100,000 subjects x 480 passes (--steps plus --grid squared)"),
    (("population", "--devices", "256", "--chunk-size", "1000000"),
     "--chunk-size 1,000,000 on 256 devices holds 256,000,000 subjects at once"),
])
def test_a_bad_flag_is_named_as_written(capsys, argv, words):
    assert words in refused(capsys, *argv)


def test_predict_has_a_flag_for_every_custom_pad_column():
    # A pad column added to hipjax.frame without a predict flag would leave
    # one-subject runs unable to set it.
    from hipjax import frame
    from hipjax.commands import predict

    assert set(predict._PAD_TEXT) == set(frame.PAD_COLUMNS)


def test_floor_design_counts_a_padded_subject_six_times_in_its_budget(capsys, monkeypatch):
    # 20,000 bare subjects x 150 steps fit the budget (1e7); padded, each
    # counts six times (1.8e7) and the command is refused before any work.
    # The design itself is replaced, so that a budget that let the padded
    # cohort through fails here at once instead of running it.
    from hipjax import population

    ran = []

    def design(frame, **kwargs):
        ran.append(len(frame))
        raise RuntimeError("the design ran")  # cli.main reports it and returns non-zero

    monkeypatch.setattr(population, "floor_design", design)
    assert ("20,000 subjects (20,000 with a protector, each counted 6 times: its pass costs "
            "that many) x 150 passes (--steps) = 1.8e+07") in refused(
        capsys, "floor-design", "--subjects", "20000", "--protector", "Hipsaver")
    assert ran == []
    cli.main(["floor-design", "--subjects", "20000"])
    assert ran == [20000]


def test_protector_design_s_help_offers_only_the_pad_fields_it_keeps(capsys):
    # the pad's thickness and stiffness are the design's variables: their
    # flags are refused (above), so its help does not offer them
    with pytest.raises(SystemExit):
        cli.main(["protector-design", "--help"])
    text = capsys.readouterr().out
    assert "--pad-thickness-m" not in text and "--pad-stiffness-N-per-m" not in text
    assert "--pad-plateau-force-N" in text and "--min-thickness-m" in text


def test_names_are_read_in_any_case():
    assert _common.floor_name("all")("SOFT") == "soft"
    assert _common.protector_name("none")("safehip SOFT") == "Safehip Soft"
    assert _common.protector_name("none")("None") == "none"


def test_warnings_print_one_way(capsys):
    log = logging.Logger("somelib")  # like ArviZ's, outside logging's registry
    log.addHandler(logging.StreamHandler())
    with _common.printed_warnings(loggers=[log]):
        warnings.warn("hipjax's own notice")
        warnings.warn_explicit("invalid value encountered in divide", RuntimeWarning,
                               "/env/lib/python3.11/site-packages/numpyro/diagnostics.py", 207)
        warnings.warn_explicit("an old keyword", DeprecationWarning,
                               "/env/lib/python3.11/site-packages/arviz/plots/x.py", 3)
        log.warning("Shape validation failed")
        warnings.warn("hipjax's own notice")
    err = capsys.readouterr().err.splitlines()
    assert err == ["warning: hipjax's own notice",
                   "warning: numpyro: invalid value encountered in divide",
                   "warning: somelib: Shape validation failed"]
    # the logger is given back as it was
    assert len(log.handlers) == 1 and isinstance(log.handlers[0], logging.StreamHandler)


def test_inputs_that_would_be_ignored_or_overwritten_are_refused(tmp_path, capsys):
    cohort = tmp_path / "cohort.csv"
    cohort.write_text("sex,height_m,mass_kg\nF,1.6,60\n")
    assert "--subjects --seed: shape the default cohort only" in refused(
        capsys, "floor-design", "--input", str(cohort), "--subjects", "10", "--seed", "3")
    assert "--male-fraction: shapes the default cohort only" in refused(
        capsys, "population", "--input", str(cohort), "--male-fraction", "0.3")
    assert "--input: not used with --template" in refused(
        capsys, "fit", "--template", str(tmp_path / "t.csv"), "--input", str(cohort))
    fit = tmp_path / "fit.json"
    fit.write_text('{"parameter_set_base": "lau2022", "parameters": {}}')
    subject = ("predict", "--sex", "F", "--height-m", "1.6", "--mass-kg", "60")
    assert "is the input file (--parameter-set)" in refused(
        capsys, *subject, "--parameter-set", str(fit), "--output", str(fit))
    assert "--curves " + str(tmp_path / "x.csv") + " is --output's file too" in refused(
        capsys, *subject, "--output", str(tmp_path / "x.csv"), "--curves", str(tmp_path / "x.csv"))
    assert "is not a plain file" in refused(capsys, *subject, "--output", "/dev/null")
    # an output's format is its command's, and its name says so
    assert "hipjax predict writes CSV there; give a path ending in .csv" in refused(
        capsys, *subject, "--output", str(tmp_path / "x.json"))
    assert "--curves " + str(tmp_path / "c.png") + ": hipjax predict writes CSV" in refused(
        capsys, *subject, "--curves", str(tmp_path / "c.png"))
    assert "hipjax floor-design writes JSON there" in refused(
        capsys, "floor-design", "--subjects", "10", "--output", str(tmp_path / "d.csv"))
    assert "hipjax fit writes JSON there" in refused(
        capsys, "fit", "--input", str(cohort), "--fit", "stiffness", "--output",
        str(tmp_path / "f.csv"))
    # nor may a file fit writes beside its --output be the input
    beside = tmp_path / "f.residuals.csv"
    beside.write_text(cohort.read_text())
    assert "would write " + str(beside) + " beside it, which is the input file" in refused(
        capsys, "fit", "--input", str(beside), "--fit", "stiffness", "--output",
        str(tmp_path / "f.json"))
    assert beside.read_text() == cohort.read_text()
    assert not any((tmp_path / n).exists() for n in ("x.csv", "x.json", "c.png", "t.csv",
                                                     "d.csv", "f.csv", "f.json"))
    # An empty path (`--output "$OUT"` with OUT unset) ran and wrote nothing,
    # and reproduce wrote into the current folder.
    for argv, shown in ((subject + ("--output", ""), "--output"),
                        (subject + ("--curves", " "), "--curves"),
                        (subject + ("--plot", ""), "--plot"),
                        (("reproduce", "--output", ""), "--output"),
                        (("population", "--subjects", "4", "--risk-plot", ""), "--risk-plot"),
                        (("fit", "--template", ""), "--template")):
        assert f"{shown}: an empty path" in refused(capsys, *argv)


def test_a_parameter_set_whose_law_leaves_the_stiffness_range_is_refused(tmp_path, capsys):
    # each value inside its own range (exponent in [-5, 5]), together a
    # stiffness of 1.4e13 N/m at BMI 23.4: 1936 kN/m x 23.4^5 (Lau et al.'s
    # coefficient), which no given stiffness could be
    fit = tmp_path / "steep.json"
    fit.write_text('{"parameter_set_base": "lau2022", "parameters": '
                   '{"stiffness_exponent_F": 5}}')
    line = refused(capsys, "predict", "--sex", "F", "--height-m", "1.6", "--mass-kg", "60",
                   "--parameter-set", str(fit))
    assert "gives a tissue stiffness of 1.37e+13 N/m, outside [100, 1e+07]" in line


def test_sobol_s_pointmass_fall_takes_a_varied_velocity_without_a_drop_height():
    import types

    from hipjax.commands import sobol
    assert sobol._drop_height(types.SimpleNamespace(fall="pointmass", drop_height_m=None),
                              {"velocity_m_s": object()}) == {}
    assert sobol._drop_height(types.SimpleNamespace(fall="pointmass", drop_height_m=0.1),
                              {"mass_kg": object()}) == {"drop_height_m": 0.1}


def test_predict_s_help_names_the_input_columns_no_flag_sets(capsys):
    # "--input: columns as the flags" left the floor's density and contact
    # area, which no flag sets, for the user to find by a refused flag.
    from hipjax import frame

    sub = next(a for a in cli.build_parser()._actions if a.dest == "command").choices["predict"]
    dests = {a.dest for a in sub._actions}
    only = [col for col in frame.INPUT_COLUMNS if col not in dests]
    assert "floor_density_kg_per_m3" in only
    given = next(a for a in sub._actions if a.dest == "input")
    assert f"and {', '.join(only)}, which no flag sets" in given.help


def test_sobol_holds_a_given_fall_s_velocity_and_mass_fixed(capsys, monkeypatch, tmp_path):
    # A given fall could not be studied with one of its inputs fixed: sobol had
    # no flag for the velocity or the effective mass. The flags' values reach
    # every sample (the study itself is replaced: no simulation here).
    import pandas as pd

    from hipjax import sobol

    seen = {}

    def indices(base, dist, n, **kwargs):
        seen.update(base=base, dist=dist)
        return pd.DataFrame({"input": list(dist), "S1": 1.0, "S1_low": 1.0, "S1_high": 1.0,
                             "ST": 1.0, "ST_low": 1.0, "ST_high": 1.0})

    monkeypatch.setattr(sobol, "peak_force_indices", indices)
    assert cli.main(["sobol", "--fall", "given", "--effective-mass-kg", "31",
                     "--vary", "velocity_m_s=uniform:1,2", "--output",
                     str(tmp_path / "s.csv")]) == 0
    assert seen["base"]["effective_mass_kg"] == 31.0 and seen["base"]["fall"] == "given"
    assert "velocity_m_s" not in seen["base"]
    assert pd.read_csv(tmp_path / "s.csv").fixed_effective_mass_kg[0] == 31.0


def test_predict_s_end_time_is_a_flag(capsys, tmp_path):
    # The end-time warning pointed command-line users to hipjax.predict's
    # t_end, which no flag set. A 10 ms end stops before the peak (about
    # 20 ms in): flagged, where the default end confirms it.
    import pandas as pd

    out = tmp_path / "p.csv"
    argv = ["predict", "--sex", "F", "--height-m", "1.62", "--mass-kg", "60", "--output",
            str(out)]
    assert cli.main(argv) == 0
    assert bool(pd.read_csv(out).peak_reached[0])
    assert cli.main(argv + ["--t-end-s", "0.01"]) == 0
    assert not bool(pd.read_csv(out).peak_reached[0])
    err = capsys.readouterr().err
    assert "--t-end-s on the command line" in err
    # 200 steps run as 256: both warnings say the time simulated (the end-time
    # warning gave 0.01 s, and the peak could lie past it)
    assert "t_end 0.01 s: the run goes on to 0.0128 s (whole blocks of 256 steps" in err
    assert "by the end time, 0.0128 s," in err
    assert pd.read_csv(out).time_to_peak_s[0] <= 0.0128
    assert "outside (0, 10]" in refused(capsys, *argv, "--t-end-s", "0")


def test_json_output_keeps_every_digit_the_csv_has(capsys, tmp_path):
    # pandas' to_json keeps 10 decimal places: a fracture probability of
    # 1.018e-09 was printed 0.000000001 beside the CSV's full value
    import json

    import pandas as pd

    argv = ["predict", "--sex", "F", "--height-m", "1.7", "--mass-kg", "59.6",
            "--velocity-m-s", "0.001"]
    assert cli.main(argv + ["--output", str(tmp_path / "p.csv")]) == 0
    capsys.readouterr()
    assert cli.main(argv + ["--json"]) == 0
    printed = json.loads(capsys.readouterr().out)[0]
    written = pd.read_csv(tmp_path / "p.csv").iloc[0]
    assert 0 < written.fracture_probability < 1e-8
    for column in ("fracture_probability", "peak_force_N", "velocity_m_s",
                   "max_compression_m"):
        assert printed[column] == written[column], column
    # no NaN in the JSON (not JSON), and the flags stay booleans
    assert printed["peak_reached"] is True


def test_a_posterior_over_the_sampler_s_budget_is_refused_before_it_runs(capsys):
    # every flag in its range, 64 chains x 200,000 iterations ran for minutes
    # without a line; the refusal names what would fit
    from fitting.cli import bayes as cli_bayes

    import pathlib

    targets = pathlib.Path(__file__).resolve().parents[1] / "data" / "calibration_targets.csv"
    base = ["fit", "--method", "nuts", "--input", str(targets)]
    err = refused(capsys, *base, "--chains", "4", "--draws", "12000")
    fit = cli_bayes.MAX_SAMPLER_WORK // (4 * 31) - 300
    assert f"give at most {fit:,} --draws with these chains and warm-up" in err
    assert 4 * (300 + fit) * 31 <= cli_bayes.MAX_SAMPLER_WORK < 4 * (301 + fit) * 31
    assert "fewer --chains or a shorter --warmup" in refused(
        capsys, *base, "--chains", "64", "--draws", "100000", "--warmup", "100000")


def test_a_one_subject_flag_in_the_wrong_unit_is_asked_about(capsys):
    # the CSV's refusal asked "in cm or mm?"; the flag's did not
    base = ["predict", "--sex", "F"]
    assert refused(capsys, *base, "--height-m", "170", "--mass-kg", "60").endswith(
        "170 is outside (0.5, 2.5] (in cm or mm? give metres)")
    assert refused(capsys, *base, "--height-m", "1.7", "--mass-kg", "60000").endswith(
        "60000 is outside (10, 300] (in grams? give kilograms)")
    # a BMI names both inputs (either may be the wrong one)
    assert "--height-m/--mass-kg: BMI 240.0" in refused(capsys, *base, "--height-m", "0.50001",
                                                          "--mass-kg", "60")


def test_json_records_write_what_json_can_hold():
    # NaN and infinities as null (pandas' to_json did; json.dumps would write
    # Infinity, which is not JSON), every float's digits kept
    import json

    import numpy as np
    import pandas as pd

    from hipjax import io

    frame = pd.DataFrame({"a": [np.inf, -np.inf, np.nan, 1.018352e-09], "b": [1, 2, 3, 4]})
    text = json.dumps(io.records(frame), allow_nan=False)
    assert json.loads(text) == [{"a": None, "b": 1}, {"a": None, "b": 2},
                                {"a": None, "b": 3}, {"a": 1.018352e-09, "b": 4}]
