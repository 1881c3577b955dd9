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
    (("sobol", "--vary", "mass_kg=uniform:50,80", "--floor", "custom"),
     "--floor custom: vary its floor_stiffness_N_per_m and floor_thickness_m"),
])
def test_a_bad_flag_is_named_as_written(capsys, argv, words):
    assert words in refused(capsys, *argv)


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
