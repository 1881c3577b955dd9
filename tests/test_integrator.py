"""The integrator against closed forms, SciPy, and itself."""

import jax
import numpy as np
import pytest

import helpers
from helpers import floor_tuple, inputs
from hipjax import runner, reference, tissue
from hipjax.synthetic import cases as random_subjects
from hipjax.newmark import simulate
from hipjax.records import StepConfig

run = jax.jit(simulate, static_argnums=1)


def kelvin_voigt_peak(m, v, k, c):
    """Closed-form peak of F = k x + c x' for m x'' + c x' + k x = 0, x(0)=0,
    x'(0)=v (underdamped). F(t) = v e^{-at} (B sin wd t + c cos wd t)."""
    w = np.sqrt(k / m)
    a = c / (2 * m)
    wd = np.sqrt(w**2 - a**2)
    b = (k - c * a) / wd
    t = np.arctan2(b * wd - a * c, a * b + c * wd) / wd
    if t <= 0:
        return c * v
    return max(c * v, v * np.exp(-a * t) * (b * np.sin(wd * t) + c * np.cos(wd * t)))


@pytest.mark.parametrize("m,v,k,c", [(30.0, 3.5, 30e3, 200.0), (25.0, 1.0, 50e3, 900.0),
                                     (40.0, 2.0, 15e3, 50.0)])
def test_linear_kelvin_voigt_closed_form(m, v, k, c):
    # stage factors 1 make the spring linear; g = 0 matches the closed form.
    p = inputs(m, v, k, 0.05, c, t3=1.0, s2=1.0, g=0.0)
    res = run(p, StepConfig(dt=1e-5, n_steps=8000, width_m=None))
    exact = kelvin_voigt_peak(m, v, k, c)
    # Newmark's error at dt = 1e-5 s: (w dt)^2 ~ 1e-6 relative; the discrete
    # max adds at most (w dt)^2 / 8. 1e-5 leaves a margin of ten.
    assert abs(float(res.peak_force_N) / exact - 1) < 1e-5


@pytest.mark.parametrize("case", random_subjects(0, 10))
def test_against_scipy_at_defaults(case):
    m, v, k, stt, c, t3, floor = case
    ref, t_ref, _ = reference.peak_force(m, v, k, stt, c, t3, floor=floor_tuple(floor))
    p = inputs(m, v, k, stt, c, t3, floor=floor_tuple(floor))
    batch = jax.tree.map(lambda x: x[None], p)
    cfg = runner.config(batch)
    res = runner.kernel(batch, cfg)
    assert bool(res.peak_reached[0])
    # The accuracy requirement at the defaults is 0.1 % of the exact piecewise
    # continuous-time solution (reference at rtol 1e-10); what the defaults
    # deliver is 4.5e-7 at most over the 40 subjects of the convergence study
    # (docs/numerics.md). 5e-6 asserts that, with a margin of about 10 for other
    # subjects, and fails with one Newton iteration (7e-4 there).
    assert abs(float(res.peak_force_N[0]) / ref - 1) < 5e-6
    assert abs(float(res.time_to_peak_s[0]) - t_ref) <= 1.01 * cfg.dt
    # predict's own default, the exact spring, through the planned batch path.
    exact = runner.simulate_batch(batch, runner.config(batch, spring="exact"), progress=False)
    assert abs(float(exact.peak_force_N[0]) / ref - 1) < 5e-6


@pytest.mark.parametrize("case", random_subjects(1, 5))
def test_against_scipy_tight(case):
    m, v, k, stt, c, t3, floor = case
    ref, _, _ = reference.peak_force(m, v, k, stt, c, t3, floor=floor_tuple(floor))
    p = inputs(m, v, k, stt, c, t3, floor=floor_tuple(floor))
    res = run(p, StepConfig(dt=1e-5, n_steps=30000, width_m=None))
    # At dt = 1e-5 s the model error is ~1e-7 (docs/numerics.md); 2e-6 allows for
    # the reference's own peak location error (~1e-8) and kink crossings.
    assert abs(float(res.peak_force_N) / ref - 1) < 2e-6


@pytest.mark.parametrize("floor,c,dts", [
    ("rigid", 600.0, (4e-4, 2e-4, 1e-4, 5e-5, 2.5e-5)),
    ("firm", 100.0, (4e-4, 2e-4, 1e-4, 5e-5, 2.5e-5)),
    # High tissue damping on a stiff floor makes a fast mode (rate c / M_f ~
    # 2e4 1/s) that Newmark resolves only below dt ~ 5e-5 s: the order is 2
    # there, erratic above (the reason the default dt is 5e-5 s).
    ("firm", 600.0, (5e-5, 2.5e-5, 1.25e-5, 6.25e-6)),
])
def test_observed_order_is_two(floor, c, dts):
    # The hip displacement at a fixed time, on a smooth spring (width 2 mm so
    # the solution is smooth): successive differences need no reference.
    p = inputs(30.0, 3.0, 30e3, 0.05, c, floor=floor_tuple(floor))
    values = []
    for dt in dts:
        res = run(p, StepConfig(dt=dt, n_steps=round(0.016 / dt), width_m=2e-3,
                                trajectory=True))
        values.append(float(res.trajectory["hip_displacement_m"][-1]))
    diffs = np.abs(np.diff(values))
    orders = np.log2(diffs[:-1] / diffs[1:])
    assert np.all(np.abs(orders - 2) < 0.1), orders


def test_smooth_spring_converges_to_exact():
    p = inputs(31.0, 3.6, 31e3, 0.065, 700.0)
    cfg = StepConfig(dt=5e-5, n_steps=1200, width_m=None)
    exact = float(run(p, cfg).peak_force_N)
    errors = [abs(float(run(p, cfg._replace(width_m=w)).peak_force_N) - exact)
              for w in (1e-3, 1e-4, 1e-5, 1e-6)]
    assert all(a > b for a, b in zip(errors, errors[1:])), errors
    assert errors[-1] / exact < 1e-6


def test_stiff_floor_converges_to_rigid():
    m, v, k, stt, c = 31.0, 3.6, 31e3, 0.065, 700.0
    cfg = StepConfig(dt=2e-5, n_steps=3000, width_m=None)
    rigid = float(run(inputs(m, v, k, stt, c), cfg).peak_force_N)
    errors = []
    for kf in (1e6, 1e7, 1e8, 1e9):
        mf = 0.03
        floor = (mf, kf, 2 * 0.1 * np.sqrt(kf * mf))
        errors.append(abs(float(run(inputs(m, v, k, stt, c, floor=floor), cfg).peak_force_N)
                          - rigid))
    assert all(a > b for a, b in zip(errors, errors[1:])), errors
    assert errors[-1] / rigid < 1e-3


def test_partitioned_converges_to_monolithic():
    p = inputs(25.6, 0.99, 28e3, 0.037, 600.0, floor=floor_tuple("firm"))
    gaps = []
    for dt in (2e-4, 1e-4, 5e-5, 2.5e-5):
        cfg = StepConfig(dt=dt, n_steps=round(0.06 / dt), width_m=None)
        mono = float(run(p, cfg).peak_force_N)
        part = float(run(p, cfg._replace(scheme="partitioned")).peak_force_N)
        gaps.append(abs(part - mono) / mono)
    assert all(a > b for a, b in zip(gaps, gaps[1:])), gaps
    assert gaps[-1] < 2e-3


@pytest.mark.parametrize("spring,law,dtype", [("exact", "nested", "float64"),
                                              ("smooth", "nested", "float64"),
                                              ("exact", "stage", "float64"),
                                              ("exact", "nested", "float32")])
def test_early_exit_and_rigid_batches_change_no_result(spring, law, dtype):
    # predict's path (rigid-floor subjects batched apart with the floor left out
    # of the step, chunks sorted by duration, each subject stopped once its
    # compression is below 98 % of a maximum above the static load) against one plain batch
    # run to the end time, on 6,000 subjects spread past the input range
    # (floors 20-2000 kN/m, damping 50-2000 N s/m, floor damping ratio 0-0.5,
    # effective mass 10-60 kg): nothing may change. The same arithmetic runs up
    # to the stop, so equality is exact, not within a tolerance. (This seed has
    # the light, overdamped subjects whose compression dips at the start and
    # later creeps past its first maximum: they caught two weaker criteria.)
    p = runner.cast(helpers.random_batch(6000, seed=3), dtype)
    _assert_planned_equals_plain(p, spring, law)


def test_creeping_subjects_run_to_the_same_end_planned_or_plain():
    # This seed has rows that creep towards their static compression and do
    # not peak by the end: their results depend on where the run ends. The
    # plan must end where the config does; n_steps * dt divided back by dt
    # once came out a rounding above n_steps and added a bucket of 256 steps
    # (7 of these rows then differed).
    p = helpers.random_batch(6000, seed=4)
    cfg = runner.config(p, spring="exact", spring_law="nested")
    plan = runner.plan(p, cfg)
    assert {g.cfg.n_steps // 2**round(np.log2(cfg.dt / g.cfg.dt)) for g in plan.groups} \
        == {cfg.n_steps}
    _assert_planned_equals_plain(p, "exact", "nested")


def test_plan_orders_subjects_by_their_bound_to_within_its_key_resolution():
    # runner._sorted_by: a stable radix sort by 16-bit keys. The sorted values
    # may step down only by less than 1/65535 of their range (a key's width);
    # equal values keep their input order; infinities fall back to a float sort.
    rng = np.random.default_rng(0)
    values = np.concatenate([rng.uniform(0.05, 0.3, 20000), np.full(50, 0.1)])
    order = runner._sorted_by(values)
    assert np.array_equal(np.sort(order), np.arange(values.size))
    width = (values.max() - values.min()) / 65535
    assert np.diff(values[order]).min() > -width
    tied = order[values[order] == 0.1]
    assert np.all(np.diff(tied) > 0)
    with_inf = np.array([0.2, np.inf, 0.1])
    assert runner._sorted_by(with_inf).tolist() == [2, 0, 1]


def test_early_exit_changes_no_result_on_heavy_springy_floors():
    # The wide domain (floors 1e4-1e7 N/m, 0.5 mm-20 cm, 10-500 kg/m^3, so up to
    # 4 kg; bodies of 5-60 kg): a heavy, soft floor springs back and compresses
    # the tissue again after it first unloaded (found by the wide-domain
    # accuracy test). Bitwise, as above. This seed holds the two subjects that
    # caught the weaker compliant-floor criteria (a creep past a maximum barely
    # above the static load; a floor deflection growing after the body left);
    # seeds 1 and 3-6 and the smooth spring were checked by hand.
    _assert_planned_equals_plain(helpers.wide_batch(3000, 2), "exact", "nested")


def _assert_planned_equals_plain(p, spring, law):
    cfg = runner.config(p, spring=spring, spring_law=law)
    # The stage law (force jumps) runs without early exit or rigid batches.
    assert cfg.early_exit == (law == "nested")
    fields = [f for f in runner.Results._fields
              if f not in ("trajectory", "gradients", "time_step_s", "step_resolved",
                           "max_protector_compression_m", "protector_bottomed_out")]
    # The plain run: every subject at its own time step (runner.step_levels:
    # about 1 % of the 6,000 above and half the wide batch need a finer one).
    level, _ = runner.step_levels(p, cfg.dt)
    full = {f: np.zeros(level.size, np.asarray(p.effective_mass_kg).dtype) for f in fields}
    full["peak_reached"] = np.zeros(level.size, bool)
    for lv in np.unique(level):
        at = np.flatnonzero(level == lv)
        sub = jax.tree.map(lambda x: np.asarray(x)[at], p)
        res = runner.kernel(sub, cfg._replace(early_exit=False, dt=cfg.dt / 2**int(lv),
                                             n_steps=cfg.n_steps * 2**int(lv)))
        for f in fields:
            full[f][at] = np.asarray(getattr(res, f))
    planned = runner.simulate_batch(p, cfg, progress=False)
    early = {f: getattr(planned, f) for f in fields}
    # Most subjects stop early (the test is about them); a few heavily
    # overdamped ones creep to the static compression and run to the end.
    assert full["peak_reached"].mean() > 0.95
    for field, values in full.items():
        np.testing.assert_array_equal(early[field], values, err_msg=field)


@pytest.mark.parametrize("law", ["nested", "series"])
def test_closed_form_step_is_the_converged_newton_step(monkeypatch, law):
    # The exact nested spring (and the series law's, with a third corner where
    # the tissue reaches its thickness) under Kelvin-Voigt contact is solved
    # per step in closed form (newmark._solve_linear). Against Newton run to
    # convergence (eight iterations) on the same equations, on the subjects of
    # 3,000 spread past the input range whose floor mode the step resolves
    # (every floor, stiffening into the third stage): equal to rounding
    # accumulated over the steps, 1e-11 relative (measured 4e-15, series 6e-15;
    # without the series law's third corner 3e-5). (Where the mode is not
    # resolved, eight Newton iterations can land on the far side of the
    # contact's force jump and ring: two such rows here; the planner runs them
    # finer, where both agree.)
    from hipjax import newmark

    p = helpers.random_batch(3000, seed=9)
    if law == "series":
        # skeletons of 50-500 kN/m (the calibrated 151), so that most run at
        # the default step and a third reach the tissue's thickness
        p = p._replace(skeletal_stiffness_N_per_m=np.random.default_rng(9).uniform(5e4, 5e5,
                                                                                  3000))
    level, _ = runner.step_levels(p, runner.DEFAULT_DT_S, law=law)
    p = jax.tree.map(lambda x: np.asarray(x)[level == 0], p)
    cfg = runner.config(p, spring="exact", spring_law=law)._replace(early_exit=False)
    assert newmark.closed_form(cfg)
    closed = runner.kernel(p, cfg)
    monkeypatch.setattr(newmark, "closed_form", lambda cfg: False)
    newton = runner.kernel(p, cfg._replace(newton_iterations=8))
    for field in ("peak_force_N", "max_compression_m", "max_floor_deflection_m"):
        np.testing.assert_allclose(getattr(closed, field), getattr(newton, field), rtol=1e-11,
                                   err_msg=field)
    assert np.mean(np.asarray(closed.max_compression_m) > 0.373 * np.asarray(p.thickness_m)) > 0.5
    if law == "series":
        x3 = np.asarray(tissue.spring_constants(p, None, law).x3)
        assert np.mean(np.asarray(closed.max_compression_m) > x3) > 0.2  # measured 0.34
