"""hipjax.options: the simulation's options are checked when a StepConfig is
made, and an enum member and its string are the same value."""

import pytest

from hipjax import StepConfig, runner, options


@pytest.mark.parametrize("field, bad", [("scheme", "explicit"), ("spring_law", "nested "),
                                        ("contact", "kelvin")])
def test_a_misspelt_option_is_refused_when_the_config_is_made(field, bad):
    with pytest.raises(ValueError, match=rf"{field} '{bad}' must be one of \["):
        StepConfig(dt=1e-5, n_steps=10, **{field: bad})
    good = StepConfig(dt=1e-5, n_steps=10)
    with pytest.raises(ValueError, match=field):
        good._replace(**{field: bad})


@pytest.mark.parametrize("field, bad", [("dt", 0.0), ("dt", -1e-5), ("n_steps", 0),
                                        ("n_steps", 2.5), ("width_m", 0.0),
                                        ("newton_iterations", 0), ("unroll", 0)])
def test_numbers_out_of_range_are_refused(field, bad):
    with pytest.raises(ValueError, match=field):
        StepConfig(**{"dt": 1e-5, "n_steps": 10, field: bad})


def test_members_and_strings_are_one_value():
    by_string = StepConfig(dt=1e-5, n_steps=10, scheme="partitioned", contact="hunt_crossley")
    by_member = StepConfig(dt=1e-5, n_steps=10, scheme=options.Scheme.PARTITIONED,
                           contact=options.Contact.HUNT_CROSSLEY)
    # Equal with the same hash: one entry in jit's cache of static arguments.
    assert by_string == by_member and hash(by_string) == hash(by_member)
    assert isinstance(by_string.scheme, options.Scheme)
    assert {"partitioned": 1}[by_member.scheme] == 1
    assert "scheme='partitioned'" in repr(by_member)


def test_config_defaults_are_the_stated_ones():
    from helpers import inputs

    p = inputs(30.0, 3.0, 30000.0, 0.04, 500.0)
    cfg = runner.config(p)
    assert cfg.scheme == options.SCHEME and cfg.spring_law == options.SPRING_LAW
    assert cfg.contact == options.CONTACT
    # The smooth spring (options.SPRING_FOR_GRADIENTS) at its width.
    assert cfg.width_m == options.WIDTH_M
    assert runner.config(p, spring="exact").width_m is None
    with pytest.raises(ValueError, match=r"spring 'rounded' must be one of \['exact', 'smooth'\]"):
        runner.config(p, spring="rounded")
