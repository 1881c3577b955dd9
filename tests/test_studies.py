"""Sensitivity, Sobol indices, populations, floor design, sharding."""

import os
import subprocess
import sys
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest

import hipjax
from hipjax import frame as _frame
from hipjax import runner, population, sensitivity, sobol

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


# The Ishigami function's indices (a = 7, b = 0.1, inputs uniform on [-pi, pi]):
# first order as printed in SALib's documentation of its Ishigami test function
# (from Saltelli et al. 2008, Global Sensitivity Analysis: The Primer), total
# order from the closed-form variances V1 = (1 + b pi^4 / 5)^2 / 2, V2 = a^2 / 8,
# V13 = 8 b^2 pi^8 / 225 given by UQWorld's Ishigami page, to four places.
ISHIGAMI_S1 = (0.3139, 0.4424, 0.0)
ISHIGAMI_ST = (0.5576, 0.4424, 0.2437)


def test_sobol_ishigami_against_published_indices():
    dist = {f"x{i}": ("uniform", -np.pi, np.pi) for i in (1, 2, 3)}
    est = sobol.indices(sobol.ishigami, dist, 20000, seed=1, bootstrap=100)
    s1, st = np.array(ISHIGAMI_S1), np.array(ISHIGAMI_ST)
    # Monte Carlo error of these estimators at N = 2e4 is ~0.01 (bootstrap
    # widths below); 0.03 is three of those.
    np.testing.assert_allclose(est.S1, s1, atol=0.03)
    np.testing.assert_allclose(est.ST, st, atol=0.03)
    assert np.all(est.ST_high - est.ST_low < 0.06)


def test_sobol_evaluates_one_sample_matrix_at_a_time():
    # f sees A, B and each A_B^i apart (d + 2 calls of n rows), so that a
    # call's memory does not grow with the number of inputs (1,000,000 base
    # samples of 5 inputs: one 7,000,000-row predict before).
    shapes = []

    def f(x):
        shapes.append(x.shape)
        return sobol.ishigami(x)

    dist = {f"x{i}": ("uniform", -np.pi, np.pi) for i in (1, 2, 3)}
    sobol.indices(f, dist, 64, seed=0, bootstrap=5)
    assert shapes == [(64, 3)] * 5


def test_sobol_samples_wear_the_protector_they_are_given():
    # The indices equal those of the same samples (same seed) run through
    # hipjax.predict with the pad in every row (padded peaks: SciPy-checked in
    # test_protector.py); 1e-9 allows for the summation order of one batch
    # against another. The pad must change them: a pad lost on the way would
    # give the bare rows' indices.
    dist = {"velocity_m_s": ("uniform", 2.0, 4.0), "mass_kg": ("uniform", 50.0, 90.0)}
    custom = {"protector": "custom", "protector_stiffness_N_per_m": 2e5,
              "protector_plateau_force_N": 2000.0, "protector_load_share": 0.3}
    pad_dist = {"protector_thickness_m": ("uniform", 0.005, 0.03), **dist}
    base = {"sex": "F", "height_m": 1.65, "floor": "rigid", "fall": "jackknife"}
    bare = sobol.peak_force_indices({**base, "protector": "none"}, dist, 32, seed=2,
                                    bootstrap=10)
    for fixed, varied in (({"protector": "Hipsaver"}, dist), (custom, pad_dist)):
        got = sobol.peak_force_indices({**base, **fixed}, varied, 32, seed=2, bootstrap=10)

        def f(x):
            frame = pd.DataFrame(x, columns=list(varied)).assign(**base, **fixed)
            return hipjax.predict(frame).peak_force_N

        ref = sobol.indices(f, varied, 32, seed=2, bootstrap=10)
        columns = ["S1", "S1_low", "S1_high", "ST", "ST_low", "ST_high"]
        np.testing.assert_allclose(got[columns], ref[columns], rtol=1e-9, atol=1e-12)
        shared = got.set_index("input").loc[list(dist), "ST"].to_numpy()
        assert np.abs(shared - bare["ST"].to_numpy()).max() > 1e-3, fixed
    with pytest.raises(ValueError, match="protector_thickness_m can vary only on a custom pad"):
        sobol.peak_force_indices({**base, "protector": "Hipsaver"}, pad_dist, 16)
    with pytest.raises(ValueError, match="a custom pad needs protector_stiffness_N_per_m"):
        sobol.peak_force_indices({**base, "protector": "custom"}, pad_dist, 16)


def test_elasticities_against_finite_differences():
    frame = pd.DataFrame({"sex": ["M", "F"], "height_m": [1.757, 1.70], "mass_kg": [88.8, 59.6],
                          "floor": ["rigid", "soft"], "tissue_damping_N_s_per_m": [600.0, 500.0]})
    sens = sensitivity.local(frame)
    base = hipjax.predict(frame)
    t_end = 0.2
    for quantity in ("height_m", "mass_kg", "velocity_m_s", "tissue_thickness_m",
                     "floor_damping_ratio"):
        for _, r in sens[sens.quantity == quantity].iterrows():
            i = r["row"] - 1
            one = frame.iloc[[i]].reset_index(drop=True)
            if quantity not in ("height_m", "mass_kg"):
                for column in ("velocity_m_s", "effective_mass_kg", "tissue_thickness_m"):
                    one[column] = base[column][i]
                one["fall"] = "given"
            h = 1e-6 * r["value"]
            up, down = one.copy(), one.copy()
            up[quantity] = r["value"] + h
            down[quantity] = r["value"] - h
            fd = (hipjax.predict(up, t_end=t_end).peak_force_N[0]
                  - hipjax.predict(down, t_end=t_end).peak_force_N[0]) / (2 * h)
            # relative step 1e-6: truncation ~1e-12, round-off ~1e-7; 1e-5.
            assert r["d_peak"] == pytest.approx(fd, rel=1e-5, abs=1e-6), (quantity, i)


def test_pad_elasticities_against_finite_differences():
    # A padded row gets its pad's derivatives (through the layered stack);
    # an unpadded row none. Against central differences of predict with the
    # row's resolved inputs given, relative step 1e-5: truncation ~1e-10,
    # round-off ~1e-16 / 1e-5; 1e-5 leaves room for the refined peak's
    # parabola (measured: under 1e-7).
    frame = pd.DataFrame({"sex": ["F", "M"], "height_m": [1.62, 1.80], "mass_kg": [60.0, 80.0],
                          "floor": ["rigid", "soft"], "protector": ["custom", "none"],
                          "protector_thickness_m": [0.02, np.nan],
                          "protector_stiffness_N_per_m": [1.5e5, np.nan],
                          "protector_plateau_force_N": [1800.0, np.nan],
                          "protector_damping_N_s_per_m": [200.0, np.nan],
                          "protector_load_share": [0.3, np.nan]})
    sens = sensitivity.local(frame)
    pads = sens[sens.quantity.str.startswith("protector_")]
    assert set(pads.row) == {1}
    assert {q for q, _ in sensitivity.PAD_INPUTS} == set(pads.quantity)
    base = hipjax.predict(frame)
    # predict's own gradients carry the pad's columns too, empty on the bare row
    grads = hipjax.predict(frame, gradients=True)
    assert runner.PAD_GRADIENT_FIELDS == hipjax.frame.PAD_COLUMNS
    for column in runner.PAD_GRADIENT_FIELDS:
        assert np.isnan(grads[f"d_peak_d_{column}"][1]), column
    one = frame.iloc[[0]].reset_index(drop=True).assign(fall="given")
    for column in ("velocity_m_s", "effective_mass_kg", "tissue_thickness_m",
                   "tissue_stiffness_N_per_m", "tissue_damping_N_s_per_m"):
        one[column] = base[column][0]
    for quantity in ("protector_thickness_m", "protector_stiffness_N_per_m",
                     "protector_plateau_force_N", "protector_damping_N_s_per_m",
                     "protector_load_share"):
        r = pads[pads.quantity == quantity].iloc[0]
        h = 1e-5 * r["value"]
        up, down = one.copy(), one.copy()
        up[quantity] = r["value"] + h
        down[quantity] = r["value"] - h
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            fd = (hipjax.predict(up).peak_force_N[0]
                  - hipjax.predict(down).peak_force_N[0]) / (2 * h)
        assert r["d_peak"] == pytest.approx(fd, rel=1e-5), quantity
        assert grads[f"d_peak_d_{quantity}"][0] == pytest.approx(fd, rel=1e-5), quantity
    # more of the force shunted past the femur lowers the peak on it
    assert pads[pads.quantity == "protector_load_share"].elasticity.iloc[0] < -0.05


def test_floor_design_matches_grid_search():
    # The constrained design (no subject's floor deflection past half its
    # thickness) against a grid over the box: it keeps the constraint, and its
    # peak is at least as low as the best grid point that keeps it (1e-3:
    # the augmented Lagrangian stops within that of the boundary).
    c = population.cohort(32, seed=1).assign(tissue_damping_N_s_per_m=500.0)
    # Started inside the box, off every grid point below.
    r = population.floor_design(c, steps=150, learning_rate=0.05, start=(1e5, 0.05))
    assert r["feasible"] and r["converged"]
    assert r["max_deflection_fraction"] <= 0.5 * (1 + 1e-3)
    ks = np.geomspace(20e3, 500e3, 13)   # spacing: factor 1.31
    ts = np.geomspace(0.01, 0.15, 7)     # spacing: factor 1.57
    zs = [jnp.log(jnp.array([k, t])) for k in ks for t in ts]
    peak = np.array([float(r["score"](z)) for z in zs])
    fraction = np.array([float(r["deflection"](z)) for z in zs])
    kept = fraction <= 0.5
    assert kept.any() and (~kept).any()  # the constraint binds somewhere in the box
    best = int(np.argmin(np.where(kept, peak, np.inf)))
    assert r["peak_N"] <= peak[best] * (1 + 1e-3)
    # and it binds at the design: the unconstrained grid optimum breaks it
    assert not kept[int(np.argmin(peak))]


def test_derivatives_on_a_thin_floor_run_at_the_peak_s_step():
    """On a 1 mm floor the peak runs at a finer step than 5e-5 s; so must its
    derivatives (at 5e-5 s alone d peak / d v came out 52 % low)."""
    frame = pd.DataFrame({"sex": ["F"], "height_m": [1.65], "mass_kg": [60.0],
                          "fall": ["given"], "velocity_m_s": [3.0], "effective_mass_kg": [30.0],
                          "floor": ["custom"], "floor_stiffness_N_per_m": [5e4],
                          "floor_thickness_m": [0.001]})
    table = sensitivity.local(frame)
    d = float(table[table.quantity == "velocity_m_s"].d_peak.iloc[0])
    h = 1e-4 * 3.0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        up, down = (hipjax.predict(frame.assign(velocity_m_s=3.0 + s)).peak_force_N[0]
                    for s in (h, -h))
    # Central difference of predict's peaks, h = 1e-4 relative: truncation
    # ~1e-8, round-off ~1e-15 * 3 kN / 3e-4 m/s ~ 1e-8 relative; 1e-6 covers both
    # (measured: 1.4e-10).
    assert d == pytest.approx((up - down) / (2 * h), rel=1e-6)
    # the table names the peak its derivatives are of (predict's, the same
    # run) and the pad; the elasticity is d_peak * value / that peak
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        peak = hipjax.predict(frame).peak_force_N[0]
    assert set(table.peak_force_N) == {peak} and set(table.protector) == {"none"}
    np.testing.assert_allclose(table.elasticity, table.d_peak * table.value / peak,
                               rtol=1e-12)


def test_sensitivity_lists_only_the_constants_its_law_uses():
    # Under the power law the trilinear spring's thresholds and stage factors
    # were listed, each with a derivative of exactly 0.
    frame = pd.DataFrame({"sex": ["F"], "height_m": [1.62], "mass_kg": [60.0]})
    table = sensitivity.local(frame, spring_law="power")
    listed = set(table.quantity)
    assert "power_exponent" in listed
    assert not listed & set(sensitivity.CONSTANTS)
    assert set(sensitivity.CONSTANTS) <= set(sensitivity.local(frame).quantity)


def test_sensitivity_carries_each_row_s_warnings_as_predict_gives_them(tmp_path, capsys):
    # A row whose peak is flagged (a fast mode not resolved, a peak not
    # reached) had its elasticities printed with no word: a stiffer 1 nm
    # floor gave "a faster fall, a lower peak". Each row now carries
    # predict's warnings, and the command prints them.
    from hipjax import cli

    frame = pd.DataFrame({"sex": ["F", "F", "M"], "height_m": [1.62, 1.62, 1.8],
                          "mass_kg": [60.0, 60.0, 80.0],
                          "fall": ["jackknife", "jackknife", "pointmass"],
                          "drop_height_m": [np.nan, np.nan, 0.05],
                          "floor": ["custom", "rigid", "rigid"],
                          "floor_stiffness_N_per_m": [1e9, np.nan, np.nan],
                          "floor_thickness_m": [1e-9, np.nan, np.nan],
                          "tissue_stiffness_N_per_m": [np.nan, 100.0, np.nan],
                          "subject_id": ["p07", "p11", "p02"]})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        want = hipjax.predict(frame).warnings
    assert "fast mode not resolved" in want[0] and "peak not confirmed" in want[1]
    assert want[2] == ""
    # (sensitivity.local's table, as the command writes it: one run of the
    # three rows, whose unresolved floor runs to the step budget, serves both)
    src, out = tmp_path / "subjects.csv", tmp_path / "elasticities.csv"
    frame.to_csv(src, index=False)
    capsys.readouterr()
    assert cli.main(["sensitivity", "--input", str(src), "--output", str(out)]) == 0
    err = capsys.readouterr().err
    table = pd.read_csv(out, keep_default_na=False)
    for row in (1, 2, 3):
        assert set(table[table.row == row].warnings) == {want[row - 1]}
        # the user's label stays beside the row it names
        assert set(table[table.row == row].subject_id) == {frame.subject_id[row - 1]}
    assert "warning: row 1: fast mode not resolved" in err
    assert "warning: row 2: peak not confirmed" in err and "row 3:" not in err


def test_a_population_under_the_stage_law_counts_the_rows_predict_flags_for_its_jumps():
    # predict flags every row past the stage law's first threshold (its force
    # jumps there); the population summary said nothing of it
    frame = pd.DataFrame({"sex": ["F", "M", "F"], "height_m": [1.62, 1.8, 1.7],
                          "mass_kg": [60.0, 95.0, 58.0],
                          "tissue_stiffness_N_per_m": [np.nan, np.nan, 1e7]})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        flagged = int(hipjax.predict(frame, spring_law="stage").warnings.str.contains(
            "stage law: the force jumps").sum())
    assert flagged == 2  # the stiff tissue stays below its first threshold
    with pytest.warns(population.StudyWarning) as caught:
        population.peaks_by_floor(frame, floors=["rigid"], spring_law="stage", source="cohort")
    said = " ".join(str(w.message) for w in caught)
    assert f"{flagged} past the stage law's first threshold, where its force jumps" in said


def test_studies_say_when_a_subject_s_peak_is_one_predict_would_flag():
    # A 100 N/m tissue's impact outlasts the end time: predict flags "peak not
    # reached"; the population summary, floor design and protector design
    # counted its largest force so far without a word (floor design called
    # it 1926 N against 1926 N, converged).
    frame = pd.DataFrame({"sex": ["F", "M"], "height_m": [1.62, 1.8], "mass_kg": [60.0, 80.0],
                          "tissue_stiffness_N_per_m": [100.0, np.nan]})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert list(hipjax.predict(frame).peak_reached) == [False, True]
    with pytest.warns(population.StudyWarning, match=r"cohort, floor rigid: of 2 subjects, 1 "
                      r"peak\(s\) not confirmed"):
        summary, _ = population.peaks_by_floor(frame, floors=["rigid"], source="cohort")
    assert summary.peak_reached_fraction[0] == 0.5
    with pytest.warns(population.StudyWarning, match="the designed floor: of 2 subjects, 1 "
                      "peak") as caught:
        r = population.floor_design(frame, steps=1, source="cohort")
    assert r["peak_reached_fraction"] == 0.5
    # ... and the model's states predict flags, which the designs left out
    # (population's summary gave them): predict's count on the designed floor
    designed = frame.assign(floor="custom", floor_stiffness_N_per_m=r["stiffness_N_per_m"],
                            floor_thickness_m=r["thickness_m"])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        past = int(hipjax.predict(designed).warnings.str.contains(
            "exceeds the tissue thickness").sum())
        bare = int(hipjax.predict(frame).warnings.str.contains(
            "exceeds the tissue thickness").sum())
    said = " ".join(str(w.message) for w in caught)
    assert past > 0 and f"the designed floor: of 2 subjects, 1 peak(s) not confirmed by the " \
        f"end time (the largest force up to then is counted); {past} with the tissue " \
        "compressed past its own thickness" in said
    assert f"the rigid floor (the reference): of 2 subjects, 1 peak(s) not confirmed by the " \
        f"end time (the largest force up to then is counted); {bare} with the tissue" in said
    with pytest.warns(population.StudyWarning, match="cohort, the designed pad: of 2") as caught:
        r = population.protector_design(frame, steps=1, source="cohort")
    assert r["peak_reached_fraction"] == 0.5
    said = " ".join(str(w.message) for w in caught)
    assert f"without a pad (the reference): of 2 subjects, 1 peak(s) not confirmed by the end " \
        f"time (the largest force up to then is counted); {bare} with the tissue" in said
    # predict's count with the designed pad (the catalogue pad it is like,
    # at the design's thickness and stiffness)
    from hipjax import protector

    like = protector.from_names([r["like"]])
    pad = {f"protector_{f}": float(np.asarray(getattr(like, f))[0])
           for f in protector.ProtectorInputs._fields if f != "present"}
    worn = frame.assign(protector="custom", **{**pad, "protector_thickness_m": r["thickness_m"],
                                               "protector_stiffness_N_per_m":
                                               r["stiffness_N_per_m"]})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        padded = int(hipjax.predict(worn).warnings.str.contains(
            "exceeds the tissue thickness").sum())
    assert padded > 0 and "the designed pad: of 2 subjects, 1 peak(s) not confirmed by the " \
        f"end time (the largest force up to then is counted); {padded} with the tissue " \
        "compressed" in said


def test_the_population_runs_a_custom_floor_as_predict_does():
    # A floor floor-design chose could not be run through population: only
    # catalogue floors. A custom floor's summary is predict's on those rows.
    cohort = population.cohort(40, seed=2)
    floor = {"floor_stiffness_N_per_m": 57077.67, "floor_thickness_m": 0.15}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        summary, peaks = population.peaks_by_floor(cohort, [("custom", floor), "rigid"])
        want = hipjax.predict(cohort.assign(floor="custom", **floor)).peak_force_N.to_numpy()
    np.testing.assert_array_equal(peaks["custom"], want)
    row = summary[summary.floor == "custom"].iloc[0]
    assert row.mean_N == pytest.approx(want.mean(), rel=1e-12)
    assert row.floor_stiffness_N_per_m == 57077.67 and row.floor_thickness_m == 0.15
    assert summary[summary.floor == "rigid"].mean_N.iloc[0] > row.mean_N


def test_the_population_summary_counts_the_model_s_states_predict_flags():
    # The summary counted peaks of tissue driven through the bone, damper
    # spikes at first contact and BMIs outside the regressions' range without
    # a word while predict flagged them row by row: its warning gives
    # predict's counts; under the series law with Hunt-Crossley contact (a
    # wall at the thickness, no force at contact) and a cohort in range there
    # is none.
    cohort = population.cohort(400, seed=1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        said = hipjax.predict(_frame.on_floor(cohort, "rigid")).warnings
    flagged, first, bmi = (int(said.str.contains(text).sum()) for text in (
        "exceeds the tissue thickness", "peak at first contact", "bmi .* outside"))
    assert 0 < flagged < 400 and first > 0 and bmi > 0
    with pytest.warns(population.StudyWarning,
                      match=rf"of 400 subjects, {flagged} with the tissue compressed past.*; "
                            rf"{first} with the peak at first contact.*; {bmi} with a BMI "):
        population.peaks_by_floor(cohort, floors=["rigid"])
    with warnings.catch_warnings():
        warnings.simplefilter("error", population.StudyWarning)
        inside = cohort[~said.str.contains("bmi .* outside").to_numpy()]
        population.peaks_by_floor(inside, floors=["rigid"], spring_law="series",
                                  contact="hunt_crossley")


def test_floor_design_on_thin_floors_runs_at_predict_s_step():
    """With thickness bounds of 1-1.5 mm (light floors whose fast mode the
    default 5e-5 s does not resolve) the design's peaks are predict's."""
    c = population.cohort(2, seed=3)  # lau2022's damping table
    r = population.floor_design(c, stiffness_bounds=(5e4, 2e5), thickness_bounds=(0.001, 0.0015),
                                steps=3, max_deflection_fraction=None)
    assert r["time_step_s"] < 5e-5
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        out = hipjax.predict(c.assign(floor="custom",
                                      floor_stiffness_N_per_m=r["stiffness_N_per_m"],
                                      floor_thickness_m=r["thickness_m"]), spring="smooth")
    # Both resolve the floor's mode, predict at its own (possibly coarser)
    # step: they agree to the simulator's accuracy on resolved rows (1e-3,
    # tests/test_accuracy_wide.py). At 5e-5 s alone the design's peak came
    # out 68 % high (7,322 N against predict's 4,349 N).
    assert r["peak_N"] == pytest.approx(out.peak_force_N.mean(), rel=1e-3)


def test_floor_design_runs_the_cohort_with_its_protectors():
    # A cohort in which some wear pads: the design's peak, its rigid-floor
    # reference and its largest deflection are those predict gives the same
    # cohort, pads on, on the chosen floor (padded peaks: SciPy-checked in
    # test_protector.py). The two run at different steps (the design at the
    # lightest floor's in its bounds), each within 3e-6 of the exact
    # solution: 1e-5 covers both (measured 9e-8); the pads change the rigid
    # peak by over 10 %, so a lost pad fails.
    c = population.cohort(6, seed=1).assign(protector=["Safehip Soft", "Hipsaver", "none"] * 2)
    r = population.floor_design(c, steps=4, progress=False)
    assert r["protectors"] == {"Safehip Soft": 2, "Hipsaver": 2, "none": 2}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        at = hipjax.predict(c.assign(floor="custom", floor_stiffness_N_per_m=r["stiffness_N_per_m"],
                                     floor_thickness_m=r["thickness_m"]), spring="smooth")
        rigid = hipjax.predict(c.assign(floor="rigid"), spring="smooth")
        bare = hipjax.predict(c.drop(columns="protector").assign(floor="rigid"), spring="smooth")
    assert r["peak_N"] == pytest.approx(at.peak_force_N.mean(), rel=1e-5)
    assert r["rigid_N"] == pytest.approx(rigid.peak_force_N.mean(), rel=1e-5)
    assert r["max_deflection_fraction"] == pytest.approx(
        (at.max_floor_deflection_m / r["thickness_m"]).max(), rel=1e-5)
    assert r["rigid_N"] < 0.9 * bare.peak_force_N.mean()


def test_studies_that_set_the_pads_refuse_a_cohort_s_own():
    # peaks_by_floor (its `protectors`) and protector_design (the designed
    # pad) put their own pads on every subject: a cohort whose columns give
    # some subject a pad is refused, not run without it. A cohort whose
    # protector column says 'none' throughout runs.
    worn = population.cohort(4, seed=0).assign(protector=["none", "Hipsaver", "none", "none"])
    with pytest.raises(ValueError, match=r"row 2, column 'protector': peaks_by_floor runs"):
        population.peaks_by_floor(worn, ["rigid"], progress=False)
    with pytest.raises(ValueError, match=r"protector_design puts the designed pad"):
        population.protector_design(worn, steps=1, progress=False)
    summary, _ = population.peaks_by_floor(worn.assign(protector="none"), ["rigid"],
                                           progress=False)
    assert summary.n.tolist() == [4]


def test_a_cohort_and_an_end_time_out_of_range_are_refused():
    for n in (-1, 2.5, True):
        with pytest.raises(ValueError, match="must be a whole number >= 0"):
            population.cohort(n)
    for bad in (2, True, "0.5"):
        # (True ran as all men, "0.5" raised a bare TypeError)
        with pytest.raises(ValueError, match=r"male_fraction .* must be a number in \[0, 1\]"):
            population.cohort(10, male_fraction=bad)
    assert len(population.cohort(np.int64(3))) == 3
    one = {"sex": "F", "height_m": 1.6, "mass_kg": 60.0}
    for t_end in (-1.0, 0.0, float("nan")):
        with pytest.raises(ValueError, match="t_end .* s must be > 0"):
            hipjax.predict(one, t_end=t_end)


def test_floor_design_refuses_bounds_no_step_resolves():
    # 1 micrometre at 1e9 N/m: a floor mode near 2e7 rad/s, 13 halvings of
    # 5e-5 s, beyond runner.MAX_LEVEL (10).
    with pytest.raises(ValueError, match="thickness_bounds from 1e-06 m"):
        population.floor_design(population.cohort(2, seed=3), stiffness_bounds=(5e4, 1e9),
                                thickness_bounds=(1e-6, 0.01), steps=0)


def test_designs_run_the_steps_asked_and_do_not_call_one_step_converged():
    # floor design splits its steps over rounds (21 over 2 ran 20); protector
    # design called one step converged (the spread of fewer than five
    # objectives is 0).
    c = population.cohort(2, seed=3)
    assert len(population.floor_design(c, steps=21, progress=False)["history"]) == 21
    r = population.protector_design(c, steps=1, progress=False)
    assert len(r["history"]) == 1 and r["converged"] is False


def test_a_design_says_after_its_first_step_how_long_the_run_may_take(capsys, monkeypatch):
    # 66,000 subjects x 150 steps printed nothing for five minutes: a line came
    # every tenth of the steps only
    c = population.cohort(4, seed=3)
    population.floor_design(c, steps=25, progress=True)
    lines = capsys.readouterr().err.splitlines()
    assert lines[0].startswith("floor design: step 1/25, Lagrangian ")
    assert "min for all 25 steps at that rate)" in lines[0]
    # then every tenth of the steps (2 of 25) ...
    assert [line.split(",")[0] for line in lines[1:]] == [
        f"floor design: step {k}/25" for k in range(2, 26, 2)]
    # ... or sooner, once PROGRESS_SECONDS have passed since the last line
    monkeypatch.setattr(population, "PROGRESS_SECONDS", 0.0)
    population.protector_design(c, steps=20, progress=True)
    lines = capsys.readouterr().err.splitlines()
    assert [line.split(",")[0] for line in lines] == [
        f"protector design: step {k}/20" for k in range(1, 21)]


def test_protector_design_does_not_offer_a_pad_that_bottoms_out():
    # A pad that bottoms out passes its own thickness in the model, so a box
    # reaching down to 1 um and 100 N/m "designed" a pad that lowered the
    # risk from 0.47 to 0.05 through the model's failure (grid best: 1 um,
    # 100 N/m). Such a design is now infeasible, and the grid's best is a
    # cell no subject bottoms out (predict, the reference, flags the pad).
    c = population.cohort(4, seed=3)
    r = population.protector_design(c, thickness_bounds=(1e-6, 0.02),
                                    stiffness_bounds=(100.0, 1e6), steps=3, grid=(3, 3),
                                    start=(1e-6, 100.0), progress=False)
    thin = hipjax.predict(c.assign(protector="custom", protector_thickness_m=1e-6,
                                   protector_stiffness_N_per_m=100.0,
                                   protector_plateau_force_N=r["held_fixed"]["plateau_force_N"]))
    assert thin.warnings.str.contains("bottomed out").all()
    assert r["grid"]["bottomed_out_fraction"][0, 0] == 1.0
    best = r["grid_best"]
    assert best["bottomed_out_fraction"] == 0.0 and best["thickness_m"] > 1e-3
    usable = r["grid"]["bottomed_out_fraction"] == 0
    assert best["objective"] == pytest.approx(r["grid"]["objective"][usable].min(), rel=1e-12)
    # three steps from the thin corner stay where the pad bottoms out: infeasible
    assert r["bottomed_out_fraction"] > 0 and r["feasible"] is False
    # the map hatches where the pad bottoms out, and ticks the grid's values
    from hipjax import plots

    fig = plots.design_map(r)
    ax = fig.axes[0]
    assert any(list(getattr(c, "hatches", None) or []) == ["xx"] for c in ax.collections)
    assert "the pad bottoms out (some subject)" in [t.get_text()
                                                    for t in ax.get_legend().get_texts()]
    np.testing.assert_allclose(ax.get_yticks(), 1e3 * r["grid"]["thickness_m"], rtol=1e-12)
    plots.plt.close(fig)


def test_floor_design_gradient_against_central_differences():
    """The peak's derivatives with respect to log stiffness and log
    thickness (the latter through the floor's mass and damping) against
    central differences, at an interior point."""
    c = population.cohort(16, seed=2).assign(tissue_damping_N_s_per_m=500.0)
    r = population.floor_design(c, steps=0)
    z = jnp.log(jnp.array([6e4, 0.03]))
    # floor design plans forward-mode derivatives (its early exit kept)
    grad = np.asarray(jax.jacfwd(r["score"])(z))
    for i in range(2):
        h = 1e-5
        e = jnp.zeros(2).at[i].set(h)
        fd = (float(r["score"](z + e)) - float(r["score"](z - e))) / (2 * h)
        # h = 1e-5 in log space: truncation ~1e-10 relative, round-off of a
        # ~3000 N objective ~1e-12 / 1e-5; 1e-5 relative covers both.
        assert grad[i] == pytest.approx(fd, rel=1e-5), (i, grad[i], fd)


def test_chunked_equals_batch_equals_one_by_one():
    frame = population.cohort(10, seed=4).assign(floor=["rigid", "firm", "soft", "semifirm",
                                                        "semisoft"] * 2)
    inputs, *_ = hipjax.prepare(frame)
    cfg = runner.config(inputs)
    batch = np.asarray(runner.kernel(inputs, cfg).peak_force_N)
    chunked = runner.simulate_batch(inputs, cfg, chunk_size=3, progress=False)
    np.testing.assert_array_equal(chunked.peak_force_N, batch)


def test_one_compilation_serves_every_step_level_and_end_time():
    # dt, and an early-exit loop's step count, are run-time values of the
    # kernel (loop.Timed): four step levels at two end times each add one
    # early-exit program to its jit cache, not eight; four steps at one step
    # count one plain-scan program (its length stays static). The
    # peaks move with the step by the discretisation error only (< 1e-3; a
    # dt left at a placeholder would move them by orders of magnitude).
    inputs, *_ = hipjax.prepare(population.cohort(3, seed=8).assign(floor="soft"))
    cfg = runner.config(inputs)
    plain = cfg._replace(early_exit=False)
    for cfgs in ([runner.at_level(cfg._replace(n_steps=cfg.n_steps * k), lv)
                  for lv in range(4) for k in (1, 2)],
                 [plain._replace(dt=plain.dt / 2**lv, n_steps=plain.n_steps * 8)
                  for lv in range(4)]):
        before = runner._batched._cache_size()
        peaks = np.array([np.asarray(runner.kernel(inputs, c).peak_force_N) for c in cfgs])
        assert runner._batched._cache_size() - before <= 1
        np.testing.assert_allclose(peaks, np.broadcast_to(peaks[-1], peaks.shape), rtol=1e-3)


def _light_floor_batch():
    """Six subjects on compliant floors of 50, 0.2 and 0.05 kg: three step levels."""
    inputs, *_ = hipjax.prepare(population.cohort(6, seed=11).assign(floor="rigid"))
    return inputs._replace(rigid=np.zeros(6, bool),
                           floor_mass_kg=np.array([50.0, 50.0, 0.2, 0.2, 0.05, 0.05]),
                           floor_stiffness_N_per_m=np.full(6, 2e6),
                           floor_damping_ratio=np.full(6, 0.3))


def test_a_small_traced_run_merges_its_step_levels_without_changing_a_result():
    # runner.run on a small batch whose subjects need more than one step level
    # (light floors) runs each option set as one call with dt and the step
    # count per subject; every subject's peak and derivative equal those of
    # one call per group to rounding (rtol 1e-12: the
    # step's arithmetic is the same, only its vectorisation differs; a subject
    # run at another subject's dt would move its peak by the discretisation
    # error, 1.3e-7 measured).
    inputs = _light_floor_batch()
    cfg = runner.config(inputs)

    def merged(plan, k):
        return runner.run(plan, inputs._replace(stiffness_N_per_m=k)).peak_force_N

    def grouped(plan, k):
        p = inputs._replace(stiffness_N_per_m=k)
        parts = [runner.kernel(jax.tree.map(lambda x: x[g.index], p), g.cfg).peak_force_N
                 for g in plan.groups]
        order = np.argsort(np.concatenate([g.index for g in plan.groups]))
        return jnp.concatenate(parts)[order]

    k = jnp.asarray(inputs.stiffness_N_per_m)
    # Forward mode: loops that exit early, each subject at its own length.
    # Reverse mode: fixed-length scans merged into the longest, each subject's
    # results frozen after its own step count; with an end time before the
    # peak (8 ms), a subject run past its own count would move by far more.
    plans = [runner.plan(inputs, cfg, derivative="forward"),
             runner.plan(inputs, cfg, derivative="reverse", t_end=0.008)]
    # Derivatives: of the peaks' sum, one tangent or cotangent per subject's
    # stiffness; the tangent chain rounds more than the peak (measured 1.5e-12
    # on the calibration's subjects), hence 1e-10.
    diff = {"forward": jax.jacfwd, "reverse": jax.grad}
    for plan in plans:
        assert len(set(plan.level.tolist())) >= 2
        assert len(runner._merged(plan, np.float64)) < len(plan.groups)
        np.testing.assert_allclose(merged(plan, k), grouped(plan, k), rtol=1e-12)
        d = diff[plan.derivative.value]
        np.testing.assert_allclose(d(lambda k: merged(plan, k).sum())(k),
                                   d(lambda k: grouped(plan, k).sum())(k), rtol=1e-10)


def test_a_repeated_plan_runs_each_copy_as_the_plan_runs_the_batch():
    # runner.repeated(plan, 3) on three copies of a batch (each copy with its
    # own stiffness factor): copy c's peaks are those of plan on copy c alone.
    # A batch of three step levels (light floors), planned for forward mode
    # (loops that exit early, merged). rtol 1e-12: the same arithmetic in a
    # larger batch, vectorised differently; a subject run at another's step or
    # from another copy's inputs moves by far more (1.3e-7 and more).
    inputs = _light_floor_batch()
    plan = runner.plan(inputs, runner.config(inputs), derivative="forward")
    assert len(set(plan.level.tolist())) >= 2
    factors = np.array([0.8, 1.0, 1.3])
    tiled = jax.tree.map(lambda x: np.tile(x, 3) if np.ndim(x) == 1 else x, inputs)
    tiled = tiled._replace(stiffness_N_per_m=tiled.stiffness_N_per_m * np.repeat(factors, 6))
    together = runner.run(runner.repeated(plan, 3), tiled).peak_force_N.reshape(3, 6)
    for c, f in enumerate(factors):
        alone = runner.run(plan, inputs._replace(stiffness_N_per_m=inputs.stiffness_N_per_m * f))
        np.testing.assert_allclose(together[c], alone.peak_force_N, rtol=1e-12)
    assert runner.repeated(plan, 1) is plan
    with pytest.raises(ValueError, match="copies"):
        runner.repeated(plan, 0)


def test_small_batches_pad_to_few_sizes_at_little_cost():
    # devices.small_size: every n up to SMALL_BATCH maps to one of 15 sizes
    # (one compilation each), never below n, at most 1.5x n from 4 on (a
    # power of two or 1.5 times one) and n itself below 3; and a padded
    # batch's results are its own (the padding rows are dropped).
    from hipjax import devices

    sizes = [devices.small_size(n) for n in range(1, devices.SMALL_BATCH + 1)]
    assert all(n <= s for n, s in enumerate(sizes, 1))
    assert all(s <= 1.5 * n for n, s in enumerate(sizes, 1) if n >= 4)
    assert sizes[:3] == [1, 2, 4] and len(set(sizes)) == 15
    inputs, *_ = hipjax.prepare(population.cohort(5, seed=3).assign(floor="soft"))
    cfg = runner.config(inputs)
    seen = []

    def fn(chunk):
        seen.append(chunk.effective_mass_kg.shape[0])
        return runner.kernel(chunk, cfg).peak_force_N

    padded = devices.map_chunked(fn, inputs, progress=False)
    assert seen == [6] and padded.shape == (5,)
    np.testing.assert_array_equal(padded, np.asarray(runner.kernel(inputs, cfg).peak_force_N))


def test_progress_of_a_run_in_groups_counts_the_whole_run(capsys):
    # A run whose subjects fall into groups (step levels, a pad) is one run
    # to its user: the log's lines count every group's subjects against the
    # whole (here 3 + 500 of 503 subjects), never a group against itself.
    from hipjax import devices

    def rows(n):
        return {"x": np.arange(n, dtype=float)}

    devices.map_chunked(lambda c: c["x"], rows(3), progress=True, count=(0, 503))
    devices.map_chunked(lambda c: c["x"], rows(500), chunk_size=100, devices=jax.devices()[:1],
                        progress=True, count=(3, 503))
    lines = [line.split()[0] for line in capsys.readouterr().err.splitlines()]
    assert lines[0] == "3/503" and lines[-1] == "503/503"
    assert all(line.endswith("/503") for line in lines)


def test_gradients_forward_equals_reverse_and_chunked_equals_batch():
    frame = population.cohort(7, seed=5).assign(floor=["rigid", "firm", "soft", "semifirm",
                                                       "semisoft", "rigid", "soft"])
    inputs, *_ = hipjax.prepare(frame)
    cfg = runner.config(inputs, spring="exact")
    fields = runner.GRADIENT_FIELDS + ("threshold_1", "stage3_factor")
    fwd = np.asarray(runner.peak_gradients(inputs, cfg, fields))
    rev = np.asarray(runner.peak_gradients(inputs, cfg, fields, mode="reverse"))
    # Two orders of the same chain rule: they differ by rounding only
    # (measured 6e-15 relative); 1e-10 still catches any missing term.
    np.testing.assert_allclose(fwd, rev, rtol=1e-10, atol=1e-12 * np.abs(fwd).max())
    chunked = runner.simulate_batch(inputs, cfg, gradients=fields, chunk_size=3,
                                   progress=False).gradients
    # The planned path runs the rigid floors with the step that leaves the
    # floor out: the same primal bit for bit, tangents to the last bit or two
    # (measured 3.5e-16 relative); 1e-13.
    np.testing.assert_allclose(chunked, fwd, rtol=1e-13, atol=1e-13 * np.abs(fwd).max())
    with pytest.raises(ValueError, match="rigid"):
        runner.peak_gradients(inputs, cfg, ("rigid",))


def test_sharded_over_two_cpu_devices_equals_unsharded():
    code = f"""
import sys; sys.path.insert(0, {ROOT!r})
from hipjax import devices
devices.use_all_cores(2)
import jax, numpy as np, hipjax
from hipjax import runner, population
assert jax.local_device_count() == 2, jax.devices()
frame = population.cohort(9, seed=4)
inputs, *_ = hipjax.prepare(frame)
cfg = runner.config(inputs)
a = runner.simulate_batch(inputs, cfg, chunk_size=2, progress=False).peak_force_N
b = np.asarray(runner.kernel(inputs, cfg).peak_force_N)
print(np.max(np.abs(a - b)))
"""
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert float(r.stdout.strip()) == 0.0


def test_population_quantiles():
    c = population.cohort(200, seed=2)
    summary, peaks = population.peaks_by_floor(c, ["rigid", "soft"], threshold_N=3000,
                                               progress=False)
    assert list(summary.floor) == ["rigid", "soft"]
    assert summary.peak_reached_fraction.eq(1.0).all()
    # A soft floor never raises a peak (series compliance) and lowers most;
    # where the peak is the damper's c v at first contact (t = 0), no floor
    # can lower it, and the two are equal.
    assert np.all(peaks["soft"] <= peaks["rigid"])
    assert np.mean(peaks["soft"] < peaks["rigid"]) > 0.9
    assert summary["fraction_above_3000_N"][0] == pytest.approx(np.mean(peaks["rigid"] > 3000))
    # A cohort's own compliant-floor column (predict refuses it on a rigid
    # floor) is worn on the compliant floors and left off on the rigid one.
    damped = c.assign(floor_damping_ratio=0.8)
    _, again = population.peaks_by_floor(damped, ["rigid", "soft"], progress=False)
    np.testing.assert_array_equal(again["rigid"], peaks["rigid"])
    on_soft = hipjax.predict(damped.assign(floor="soft"), progress=False).peak_force_N
    np.testing.assert_allclose(again["soft"], on_soft, rtol=1e-12)
    assert np.max(np.abs(again["soft"] / peaks["soft"] - 1)) > 1e-3


def test_sobol_estimators_equal_salib_on_the_same_samples():
    """hipjax's estimators against SALib's (an independent implementation) on
    the same model evaluations, in SALib's row layout."""
    from SALib.analyze import sobol as salib_sobol

    rng = np.random.default_rng(4)
    n, d = 512, 3
    a = rng.uniform(-np.pi, np.pi, (n, d))
    b = rng.uniform(-np.pi, np.pi, (n, d))
    # Outputs around 4,000 with a spread of tens, like peak forces.
    f = lambda x: 4000.0 + 20.0 * sobol.ishigami(x)  # noqa: E731
    fa, fb = f(a), f(b)
    fab = np.stack([f(np.where(np.arange(d) == i, b, a)) for i in range(d)])
    s1, st = sobol.estimate(fa, fb, fab)
    layout = np.column_stack([fa, fab.T, fb]).ravel()  # per sample: A, AB_1..AB_d, B
    problem = {"num_vars": d, "names": ["x1", "x2", "x3"], "bounds": [[-np.pi, np.pi]] * d}
    ref = salib_sobol.analyze(problem, layout, calc_second_order=False, num_resamples=10,
                              seed=1)
    # Same formulas on the same numbers: equal to rounding.
    np.testing.assert_allclose(s1, ref["S1"], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(st, ref["ST"], rtol=1e-9, atol=1e-12)


def test_sobol_checks_a_wide_uniform_range_without_numpy_warnings():
    """A uniform damping range of 300-900 N s/m is valid; checking it must not
    evaluate the other kinds' spans (exp(5 * 900) overflows and warns), and a
    lognormal whose sd of log is too large is refused by range, not by NaN."""
    ranges = {"tissue_damping_N_s_per_m": (0.0, 1e5, False)}
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sobol.check({"tissue_damping_N_s_per_m": ("uniform", 300.0, 900.0)}, ranges)
        with pytest.raises(ValueError, match="outside the input's valid range"):
            sobol.check({"tissue_damping_N_s_per_m": ("lognormal", 500.0, 900.0)}, ranges)


def test_sobol_says_how_many_of_its_evaluations_predict_flags():
    # Every sample of a 1 mm pad bottoms out; sobol gave ST = 0.97 for its
    # stiffness with no word, where population and the designs warn.
    from hipjax import sobol
    from hipjax.population import StudyWarning

    base = {"sex": "F", "height_m": 1.62, "floor": "rigid", "protector": "custom",
            "protector_thickness_m": 0.001}
    dist = {"protector_stiffness_N_per_m": ("uniform", 100.0, 1000.0),
            "mass_kg": ("uniform", 50.0, 90.0)}
    with pytest.warns(StudyWarning, match=r"predict flags 64 of the 64 evaluations "
                                          r"\(protector bottomed out \(64\)"):
        sobol.peak_force_indices(base, dist, 16, bootstrap=10)


def test_a_floor_design_a_feasible_move_would_still_improve_is_not_converged():
    # 60 steps stopped at 3736 kN/m, 56 mm: 0.2 % below the rigid floor, off
    # every bound and off the deflection limit, and it said converged: True
    # (the rounds' shrinking steps moved it little). Run longer, the design
    # reaches the limit and the thickness bound, about 1 % lower. Here on 8 of
    # those subjects (half the time): 60 steps leave an open gain of 8 %, and
    # 300 find a peak 1.4 % lower.
    c = population.cohort(8, seed=0)
    args = dict(max_deflection_fraction=0.05, stiffness_bounds=(20e3, 1e7))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        short = population.floor_design(c, steps=60, **args)
        long = population.floor_design(c, steps=300, **args)
    assert short["feasible"] and not short["on_bound"]
    assert short["open_gain"] > population.OPEN_GAIN and short["converged"] is False
    assert long["converged"] is True and long["open_gain"] <= population.OPEN_GAIN
    # the open gain was real: the longer run found a lower peak
    assert long["peak_N"] < short["peak_N"] * (1 - 5e-3)


def test_a_protector_design_started_where_the_pad_bottoms_out_finds_one_that_does_not():
    # The box's centre (4.5 mm, 14 kN/m) bottoms out for every subject, and
    # the gradient of a bottomed pad's (no pad's) low peak led to a 1 mm,
    # 1 kN/m pad, infeasible (0.396), where a 4 x 4 grid's best cell that
    # does not bottom out gives 0.0925 (20 mm, 2000 kN/m).
    c = population.cohort(8, seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = population.protector_design(c, thickness_bounds=(0.001, 0.02),
                                        stiffness_bounds=(100.0, 2e6), load_share=0.9,
                                        steps=40)
    assert r["feasible"] and r["bottomed_out_fraction"] == 0
    assert r["objective"] < 0.1


def test_sobol_says_when_its_base_sample_is_too_small_for_its_indices():
    # At 16 base samples the indices are noise (S1 above ST, outside [0, 1]);
    # the 95 % intervals say so, and now a warning does.
    from hipjax.population import StudyWarning

    base = {"sex": "F", "height_m": 1.62, "mass_kg": 60.0, "floor": "soft"}
    dist = {"velocity_m_s": ("uniform", 2.5, 4.0), "effective_mass_kg": ("uniform", 20.0, 40.0)}
    with pytest.warns(StudyWarning, match=r"at 16 base samples the 95 % intervals are up to"):
        table = sobol.peak_force_indices(base, dist, 16, bootstrap=50)
    assert (np.maximum(table.S1_high - table.S1_low, table.ST_high - table.ST_low)
            > sobol.WIDE_INTERVAL).any()
    # the rule: narrow intervals are not warned
    narrow = table.assign(S1_low=table.S1 - 0.05, S1_high=table.S1 + 0.05,
                          ST_low=table.ST - 0.05, ST_high=table.ST + 0.05)
    with warnings.catch_warnings():
        warnings.simplefilter("error", StudyWarning)
        sobol._warn_wide(narrow, 16)


def test_sobol_refuses_an_input_both_fixed_and_varied_and_bad_arguments():
    # A velocity in base replaced every varied sample: its indices came out 0
    # and the other input's 1.08, with no word.
    base = {"sex": "F", "height_m": 1.6, "mass_kg": 62.0, "velocity_m_s": 3.0}
    dist = {"velocity_m_s": ("uniform", 2.0, 4.0)}
    with pytest.raises(ValueError, match="velocity_m_s: fixed in base and varied at once"):
        sobol.peak_force_indices(base, dist, 16)
    base.pop("velocity_m_s")
    for kwargs, match in ((dict(n=1), "at least 16"), (dict(n=32.5), "at least 16"),
                          (dict(n=16, bootstrap=0), "bootstrap must be"),
                          (dict(n=16, seed=-1), "seed must be")):
        with pytest.raises(ValueError, match=match):
            sobol.peak_force_indices(base, dist, **kwargs)
    for spec in ("uniform:2,4", ("uniform", 2.0), ("uniform", "a", 4.0)):
        with pytest.raises(ValueError, match="velocity_m_s: "):
            sobol.peak_force_indices(base, {"velocity_m_s": spec}, 16)


def test_population_arguments_are_checked_before_the_run():
    cohort = population.cohort(4, seed=1)
    # one floor's name is that floor (it was read letter by letter: "unknown floor 's'")
    summary, _ = population.peaks_by_floor(cohort, "soft", progress=False)
    assert list(summary.floor) == ["soft"]
    for kwargs, match in ((dict(floors=[]), "at least one floor"),
                          (dict(floors=["rigid"], threshold_N=-1.0), "threshold_N -1.0 must be")):
        with pytest.raises(ValueError, match=match):
            population.peaks_by_floor(cohort, progress=False, **kwargs)
    with pytest.raises(ValueError, match="fall 'walk' must be one of"):
        population.cohort(10, fall="walk")
    with pytest.warns(population.StudyWarning, match="floor column is replaced"):
        population.peaks_by_floor(cohort.assign(floor="soft"), ["rigid"], progress=False)


def test_the_study_functions_refuse_what_they_would_get_wrong():
    c = population.cohort(4, seed=3)
    # two custom floors under one label: the second's row and peaks replaced
    # the first's (both rows said 5e5 N/m, 0.02 m)
    with pytest.raises(ValueError, match=r"floors: \['custom'\] given more than once"):
        population.peaks_by_floor(c, [("custom", {"floor_stiffness_N_per_m": 5e4,
                                                  "floor_thickness_m": 0.05}),
                                      ("custom", {"floor_stiffness_N_per_m": 5e5,
                                                  "floor_thickness_m": 0.02})])
    with pytest.raises(ValueError, match=r"protectors: \['hipsaver'\] given more than once"):
        population.peaks_by_floor(c, ["rigid"], protectors=["Hipsaver", "hipsaver"])
    # a start outside the bounds was returned as the design (steps=0), a
    # negative one as NaN beside a normal-looking peak
    for kwargs, match in ((dict(start=(1e6, 0.3), steps=0), "start's stiffness 1e.06 is "
                           r"outside its bounds \[20000, 500000\]"),
                          (dict(start=(-1.0, 0.05)), "start's stiffness -1 is outside"),
                          (dict(learning_rate=np.nan), "learning_rate nan must be"),
                          (dict(steps=True), "steps True must be a whole number"),
                          (dict(thickness_bounds=(0.01, 0.05, 0.1)), "must be two numbers")):
        with pytest.raises(ValueError, match=match):
            population.floor_design(c, progress=False, **kwargs)
    for kwargs, match in ((dict(steps=0), "steps 0 must be a whole number of at least 1"),
                          (dict(grid=3), r"grid 3 must be \(n_thickness, n_stiffness\)"),
                          (dict(start=(0.05, 5e5)), "start's thickness 0.05 is outside")):
        with pytest.raises(ValueError, match=match):
            population.protector_design(c, progress=False, **kwargs)
    # a negative mass in a cohort's spec gave BMI-15 bodies (the clip)
    spec = {"M": {"height_m": (1.75, 0.07), "mass_kg": -70.0},
            "F": {"height_m": (1.62, 0.06), "mass_kg": 60.0}}
    with pytest.raises(ValueError, match=r"spec\['M'\]\['mass_kg'\] -70 must be a mass"):
        population.cohort(3, spec=spec)
    with pytest.raises(ValueError, match=r"spec\['F'\] must give height_m"):
        population.cohort(3, spec={"M": DEFAULT_M})
    # peaks of another cohort's length
    with pytest.raises(ValueError, match="the peaks of 'rigid' are 3 for a frame of 4 rows"):
        population.risk_frame(c, {"rigid": np.full(3, 3000.0)})
    # sobol.indices with a function of one's own: the distributions are checked
    # as peak_force_indices checks them, and f must give one number per row
    with pytest.raises(ValueError, match="lognormal needs a median > 0"):
        sobol.indices(lambda x: x[:, 0], {"a": ("lognormal", -1.0, 0.5)}, 16)
    with pytest.raises(ValueError, match="uniform needs low < high"):
        sobol.indices(lambda x: x[:, 0], {"a": ("uniform", 1.0, 1.0)}, 16)
    with pytest.raises(ValueError, match=r"it returned shape \(16, 1\)"):
        sobol.indices(lambda x: x[:, :1], {"a": ("uniform", 0.0, 1.0)}, 16)


DEFAULT_M = population.DEFAULT_COHORT["M"]


def test_a_design_says_the_cohort_s_floor_column_is_not_used():
    # floor_design and protector_design ran a frame's `floor` column on the
    # designed (or given) floor without a word, where peaks_by_floor warns
    c = population.cohort(4, seed=3).assign(floor="soft")
    with pytest.warns(population.StudyWarning, match="its floor column is not used"):
        population.floor_design(c, steps=0, progress=False)
