"""Accuracy wherever the validator lets a user go: thin, light and stiff floors.

A light floor (M_f = A rho t) under the tissue has a fast mode, of rate
(c + C_f) / M_f, that average-acceleration Newmark does not damp when the step
does not resolve it; hipjax then runs that subject at a finer step
(runner.step_levels). The reference is SciPy's LSODA (it switches to a stiff
method where the floor mode needs one) at rtol 1e-10 on the independently
written equations of hipjax/reference.py, over the same window [0, T] as the
simulation. (Radau, tried first, is off by up to 97 % on a row where the body
leaves the floor: the contact law's kinks defeat its step control; LSODA agrees
with DOP853 to 3e-10 there.)
"""

import functools

import numpy as np
import pytest

from hipjax import runner, reference
from hipjax.records import ModelInputs
from helpers import wide_batch

N = 40


@functools.lru_cache(maxsize=None)
def _reference(seed, window):
    p = ModelInputs(*(np.asarray(x) for x in wide_batch(N, seed)))
    out = []
    for i in range(N):
        mf, kf, zeta = p.floor_mass_kg[i], p.floor_stiffness_N_per_m[i], p.floor_damping_ratio[i]
        floor = (mf, kf, 2 * zeta * np.sqrt(kf * mf))
        out.append(reference.peak_force(p.effective_mass_kg[i], p.velocity_m_s[i],
                                        p.stiffness_N_per_m[i], p.thickness_m[i],
                                        p.damping_N_s_per_m[i], p.stage3_factor[i],
                                        floor=floor, method="LSODA", window=window)[0])
    return np.array(out)


@pytest.mark.slow
@pytest.mark.parametrize("spring", ["exact", "smooth"])
def test_every_row_accurate_or_flagged(spring):
    p = wide_batch(N, seed=11)
    cfg = runner.config(p, spring=spring)
    res = runner.simulate_batch(p, cfg, progress=False)
    ref = _reference(11, cfg.n_steps * cfg.dt)
    err = np.abs(res.peak_force_N / ref - 1)
    # hipjax's accuracy promise: 0.1 % of the continuous model, or a flag.
    bad = (err > 1e-3) & res.step_resolved
    assert not bad.any(), (np.flatnonzero(bad), err[bad])
    # The test is about the light floors: several rows must have needed a
    # finer step, and the remedy must leave (almost) none flagged.
    assert np.sum(res.time_step_s < cfg.dt) >= 8
    assert res.step_resolved.all()
    # What the remedy delivers, with a margin of about 10 (measured: docs/numerics.md).
    assert np.median(err) < 1e-5


@pytest.mark.slow
def test_at_the_batch_step_the_light_floors_ring():
    """The claim the remedy rests on: without the finer steps (every subject at
    the batch's dt), some of these rows miss the promised 0.1 % (with the
    exact spring's closed-form step, by up to 0.18 %; with Newton's two
    iterations on the smooth spring, where the unresolved mode also slows
    Newton down, by far more)."""
    p = wide_batch(N, seed=11)
    ref = _reference(11, runner.config(p, spring="exact").n_steps * runner.DEFAULT_DT_S)
    for spring, worse_than in (("exact", 1e-3), ("smooth", 1e-2)):
        cfg = runner.config(p, spring=spring)
        plain = np.asarray(runner.kernel(p, cfg).peak_force_N)
        err = np.abs(plain / ref - 1)
        assert np.max(err) > worse_than, spring


def test_step_levels_leave_the_catalogue_alone():
    """The catalogue floors (and every recovered damping) run at the default
    step: their results are those of the convergence study."""
    import hipjax
    from hipjax import population

    frame = population.cohort(400, seed=1)
    for name in ("firm", "semifirm", "semisoft", "soft"):
        inputs, *_ = hipjax.prepare(frame.assign(floor=name))
        level, resolved = runner.step_levels(inputs, runner.DEFAULT_DT_S)
        assert (level == 0).all() and resolved.all(), name


def test_unresolvable_floor_is_flagged():
    """A floor lighter than any foam (density 1 kg/m^3, 0.1 mm): even the finest
    step leaves its mode unresolved; predict says so in the row's warnings."""
    import pandas as pd
    import hipjax

    frame = pd.DataFrame({"sex": ["M"], "height_m": [1.8], "mass_kg": [80.0],
                          "floor": ["custom"], "floor_stiffness_N_per_m": [2e6],
                          "floor_thickness_m": [1e-4], "floor_density_kg_per_m3": [1.0],
                          "tissue_damping_N_s_per_m": [3000.0]})
    with pytest.warns(hipjax.api.AccuracyWarning, match="does not resolve"):
        out = hipjax.predict(frame, progress=False)
    assert "not resolved" in out.warnings[0]


def test_unresolvable_floor_flag_gives_the_step_s_effect():
    """The flag of an unresolved floor reports how far the peak moves when the
    step is halved. Reference: predict at half the base step, whose finest
    level is half the default's (both end at MAX_LEVEL), a separate run
    through the public path. Tolerance: the flag prints 2 significant digits.
    At twice the step the peak moves by 16 %, far more than the run's own
    error: against a quarter of the base step the peak is within 1e-5."""
    import re

    import pandas as pd
    import hipjax
    from hipjax import runner

    frame = pd.DataFrame({"sex": ["F"], "height_m": [1.65], "mass_kg": [60.0],
                          "floor": ["custom"], "floor_stiffness_N_per_m": [1e9],
                          "floor_thickness_m": [1e-6], "floor_density_kg_per_m3": [1.0],
                          "floor_damping_ratio": [1.0]})
    with pytest.warns(hipjax.api.AccuracyWarning, match="when the step is halved"):
        out = hipjax.predict(frame, progress=False)
    with pytest.warns(hipjax.api.AccuracyWarning):
        finer = hipjax.predict(frame, dt=0.5 * runner.DEFAULT_DT_S, progress=False)
    with pytest.warns(hipjax.api.AccuracyWarning):
        finest = hipjax.predict(frame, dt=0.25 * runner.DEFAULT_DT_S, progress=False)
    assert out.time_step_s[0] == pytest.approx(2 * finer.time_step_s[0], rel=1e-12)
    printed = float(re.search(r"the peak moves by ([0-9.e+-]+) %", out.warnings[0]).group(1))
    expected = 100 * abs(finer.peak_force_N[0] / out.peak_force_N[0] - 1)
    assert expected > 1e-12  # a difference of the runs, not of rounding
    assert printed == pytest.approx(expected, rel=0.05)
    # the flag's order is the run's error's (measured: 1.1e-6 against 3.3e-6)
    error = abs(out.peak_force_N[0] / finest.peak_force_N[0] - 1)
    assert 0.1 * error < expected / 100 < 10 * error
