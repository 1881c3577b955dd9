"""Observation models and calibration targets against closed forms and an
independent path (hipjax.predict on the same subjects)."""

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest

import hipjax
from helpers import inputs
from hipjax import data, runner, reference
from fitting import observe

M, V, K = 30.0, 2.0, 30e3


def linear_run(p):
    """A linear undamped spring without gravity: F = v sqrt(k m), delta = F / k."""
    b = jax.tree.map(lambda x: jnp.atleast_1d(x), p)
    res = runner.kernel(b, runner.config(b, dt=1e-5, t_end=0.12, spring="exact"))
    return res


def one(quantity, **extra):
    frame = pd.DataFrame([dict(target_id="t", study="s", quantity=quantity,
                               protocol="cadaver_rig", fall="given", male_fraction=0.0,
                               height_m=1.7, mass_kg=60.0, velocity_m_s=V,
                               effective_mass_kg=M, floor="rigid", reference_floor="rigid",
                               **extra)])
    return observe.design(frame)


@pytest.mark.parametrize("quantity", ["energy_stiffness", "secant_stiffness"])
def test_stiffness_definitions_recover_a_linear_spring(quantity):
    res = linear_run(inputs(M, V, K, 0.5, 0.0, t3=1.0, s2=1.0, g=0.0))
    value = observe.observe(one(quantity), res.peak_force_N, res.max_compression_m,
                            res.time_to_peak_s, jnp.array([M]), jnp.array([V]))
    # Both definitions give k exactly for this spring; Newmark at dt = 1e-5 s
    # (w dt = 3e-4) is within (w dt)^2 ~ 1e-7 of it; 1e-6 leaves a margin.
    assert float(value[0]) == pytest.approx(K, rel=1e-6)


def test_attenuation_of_a_light_floor_in_series():
    k_f, m_f = 30e3, 0.01
    rigid = linear_run(inputs(M, V, K, 0.5, 0.0, t3=1.0, s2=1.0, g=0.0))
    soft = linear_run(inputs(M, V, K, 0.5, 0.0, t3=1.0, s2=1.0, g=0.0,
                             floor=(m_f, k_f, 0.0)))
    design = observe.Design(pd.DataFrame(), np.array([[0.0, 1.0]]), np.array([[1.0, 0.0]]),
                            np.array([observe.QUANTITIES.index("attenuation")]))
    peaks = jnp.concatenate([rigid.peak_force_N, soft.peak_force_N])
    value = observe.observe(design, peaks, jnp.ones(2), jnp.ones(2), jnp.ones(2), jnp.ones(2))
    # Against the peaks of the SciPy reference (rtol 1e-10) on both floors:
    # hipjax's peaks at dt = 1e-5 s are within 1e-6 of them, so 1e-3 pp.
    ref_rigid = reference.peak_force(M, V, K, 0.5, 0.0, t3=1.0, g=0.0)[0]
    ref_soft = reference.peak_force(M, V, K, 0.5, 0.0, t3=1.0, g=0.0, floor=(m_f, k_f, 0.0),
                                    method="LSODA", window=0.12)[0]
    assert float(value[0]) == pytest.approx(100 * (1 - ref_soft / ref_rigid), abs=1e-3)
    # Massless, the floor is a spring in series: F = v sqrt(k_s m), k_s = k k_f /
    # (k + k_f), an attenuation of 1 - sqrt(k_f / (k + k_f)) = 29.3 %; the
    # floor's 10 g ringing takes 0.6 pp off it (measured: it shrinks as sqrt(m_f)).
    assert float(value[0]) == pytest.approx(100 * (1 - np.sqrt(k_f / (K + k_f))), abs=1.0)


def test_a_mixed_group_is_the_weighted_mean_of_predict():
    targets = data.load_calibration_targets()
    row = targets[targets["target_id"] == "choi2023_F_extrot"]
    design = observe.design(row)
    cal_inputs, *_ = hipjax.prepare(design.subjects)
    res = runner.simulate_batch(cal_inputs, runner.config(cal_inputs), progress=False)
    value = observe.observe(design, res.peak_force_N, res.max_compression_m,
                            res.time_to_peak_s, cal_inputs.effective_mass_kg,
                            cal_inputs.velocity_m_s)
    share = float(row["male_fraction"].iloc[0])
    people = pd.DataFrame([dict(sex=s, height_m=1.70, mass_kg=64.0, fall="pointmass",
                                drop_height_m=0.05) for s in "FM"])
    peaks = hipjax.predict(people, spring="smooth").peak_force_N.to_numpy()
    # The same subjects through predict; smooth spring in both (1e-12: rounding).
    assert float(value[0]) == pytest.approx((1 - share) * peaks[0] + share * peaks[1],
                                            rel=1e-9)


def test_the_targets_table_is_what_its_builder_makes():
    from fitting import targets
    built = targets.build()
    shipped = data.load_calibration_targets()
    assert list(built["target_id"]) == list(shipped["target_id"])
    np.testing.assert_allclose(built["value"].astype(float), shipped["value"], rtol=1e-12)
    # Every target cites the row it was read from, and that row's value.
    t3 = data.load_table3().set_index("case_id")
    exp = data.load_experiments().set_index("row_id")
    for r in shipped.itertuples():
        if r.source_table == "table3_cases.csv" and r.quantity == "peak_force":
            src = t3.loc[r.source_row]
            if np.isfinite(src.experiment_peak_N):
                assert r.value == src.experiment_peak_N
            else:
                assert src.experiment_low_N < r.value < src.experiment_high_N
        if r.source_table == "experiments.csv":
            unit = exp.loc[r.source_row, "unit"]
            scale = {"kN/m": 1e3, "mm": 1e-3, "cm": 1e-2}.get(unit, 1.0)
            printed = scale * exp.loc[r.source_row, "value_mean"]
            if r.source_row == "tstt2021_tstt_supine":
                # side-lying, from supine: "69 % greater than in side-lying"
                printed /= 1.69
            assert r.value == pytest.approx(printed, rel=1e-4)
        if r.source_table == "table3_cases.csv" and r.quantity == "effective_mass":
            assert r.value == t3.loc[r.source_row].effective_mass_kg
        assert r.source and r.obtained


def test_bad_targets_are_refused(tmp_path):
    table = pd.read_csv(data.data_dir() / "calibration_targets.csv")
    bad = table.copy()
    bad.loc[0, "quantity"] = "stiffness"
    path = tmp_path / "t.csv"
    bad.to_csv(path, index=False)
    with pytest.raises(hipjax.InputError, match="quantity"):
        data.load_calibration_targets(path)
    bad = table.copy()
    bad.loc[2, "male_fraction"] = 1.5
    bad.to_csv(path, index=False)
    with pytest.raises(hipjax.InputError, match="male_fraction"):
        data.load_calibration_targets(path)


def test_the_fit_error_plot_puts_each_target_at_its_own_error():
    # Targets in different units share the error axis: relative errors in %,
    # attenuations in percentage points on their own panel.
    import matplotlib

    matplotlib.use("Agg")
    from hipjax import plots

    residuals = pd.DataFrame({
        "target_id": ["f1", "k1", "a1", "f2"],
        "quantity": ["peak_force", "secant_stiffness", "attenuation", "peak_force"],
        "error": [0.10, -0.25, 1.5, 0.05],
        "error_unit": ["relative", "relative", "absolute", "relative"]})
    fig = plots.fit_errors(residuals)
    top, bottom = fig.axes[0], fig.axes[1]
    placed = {}
    for ax in (top, bottom):
        names = [t.get_text() for t in ax.get_yticklabels()]
        for line in ax.lines:
            x, y = line.get_xdata(), line.get_ydata()
            if len(x) and line.get_linestyle() == "None":
                for xi, yi in zip(x, y):
                    placed[names[int(yi)]] = float(xi)
    assert placed == pytest.approx({"f1": 10.0, "f2": 5.0, "k1": -25.0, "a1": 1.5})
    assert [t.get_text() for t in bottom.get_yticklabels()] == ["a1"]
    # The first row on top, every marker half a row clear of the frame (a
    # marker on the frame is cut in half).
    for ax in (top, bottom):
        low, high = ax.get_ylim()
        rows = len(ax.get_yticklabels())
        assert (low, high) == pytest.approx((rows - 0.5, -0.5))
