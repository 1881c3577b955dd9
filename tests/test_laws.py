"""The tissue laws beside the paper's trilinear one: the bottoming law (the
tissue stiffens without bound as its compression nears its thickness), the
power-law pelvis spring, and the series law (the trilinear tissue with a wall
at its thickness, in series with a linear skeletal spring). Against their
writing in hipjax.reference, SciPy at tight tolerance, an energy bound and
finite differences."""

import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest

import hipjax
from hipjax import runner, population, reference, tissue
from hipjax.synthetic import past_range

LAWS = {"bottoming": dict(onset=0.5, beta=1.5, n=1.0, ks=1e8),
        "power": dict(onset=0.6, beta=0.8, n=1.4, ks=1e8),
        "series": dict(onset=0.5, beta=0.0, n=1.0, ks=6e4)}


def _subject(law, k=3e4, stt=0.04, **over):
    c = LAWS[law] | over
    values = dict(effective_mass_kg=25.0, velocity_m_s=3.0, stiffness_N_per_m=k,
                  thickness_m=stt, damping_N_s_per_m=500.0, threshold_1=0.1865,
                  threshold_2=0.373, stage2_factor=2.24, stage3_factor=2.74,
                  floor_mass_kg=1.0, floor_stiffness_N_per_m=1.0, floor_damping_ratio=0.0,
                  rigid=True, gravity_m_s2=9.81, densification_onset=c["onset"],
                  densification_factor=c["beta"], power_exponent=c["n"],
                  skeletal_stiffness_N_per_m=c["ks"])
    return hipjax.ModelInputs(**{f: np.asarray([v]) for f, v in values.items()})


@pytest.mark.parametrize("law", list(LAWS))
def test_law_is_its_written_form_with_its_derivative(law):
    p = _subject(law)
    c = LAWS[law]
    stt = 0.04
    for d in (0.002, 0.01, 0.021, 0.03, 0.037, 0.0395, 0.04, 0.05, 0.07):
        if law != "series" and d > stt:
            continue
        f, k = tissue.spring(jnp.asarray([d]), p, None, law)
        ref = reference.spring_exact(d, 3e4, stt, 2.74, tissue_law=law, onset=c["onset"],
                                     beta=c["beta"], n=c["n"], ks=c["ks"])
        # The same expression written twice (series: the reference finds the
        # tissue's share by root finding at xtol 1e-16 m), and past the cap a
        # central difference of step 1e-7 for the tangent: 1e-9 relative.
        assert float(f[0]) == pytest.approx(ref, rel=1e-9), d
        # Tangent against central differences of the law itself (h = 1e-9 m:
        # truncation ~1e-9 relative even near the cap; rounding ~1e-7 / 1e-9).
        up, _ = tissue.spring(jnp.asarray([d + 1e-9]), p, None, law)
        down, _ = tissue.spring(jnp.asarray([d - 1e-9]), p, None, law)
        assert float(k[0]) == pytest.approx(float(up[0] - down[0]) / 2e-9, rel=1e-5), d
    # The smooth form converges to the exact one as its width shrinks.
    d = jnp.linspace(0.0, 0.09 if law == "series" else 0.045, 301)
    p_many = jax.tree.map(lambda x: np.repeat(x, 301), p)
    exact, _ = tissue.spring(d, p_many, None, law)
    gaps = [float(jnp.max(jnp.abs(tissue.spring(d, p_many, w, law)[0] - exact)))
            for w in (1e-4, 1e-5, 1e-6)]
    assert gaps[0] > gaps[1] > gaps[2] and gaps[2] < 1e-3 * float(exact.max())


def test_bottoming_stiffens_without_bound_near_the_thickness():
    p = _subject("bottoming")
    stt = 0.04
    f_mid, _ = tissue.spring(jnp.asarray([0.5 * stt]), p, None, "bottoming")
    f_nested, _ = tissue.spring(jnp.asarray([0.5 * stt]), p, None, "nested")
    assert float(f_mid[0]) == pytest.approx(float(f_nested[0]), rel=1e-12)  # at the onset
    near = [float(tissue.spring(jnp.asarray([u * stt]), p, None, "bottoming")[1][0])
            for u in (0.7, 0.9, 0.97)]
    assert near[0] < near[1] < near[2] and near[2] > 100 * 3e4
    # the plan's bound holds the largest tangent the law reaches (the cap's)
    top = tissue.stiffest_N_per_m(p, "bottoming")[0]
    assert top >= max(float(tissue.spring(jnp.asarray([u * stt]), p, None, "bottoming")[1][0])
                      for u in np.linspace(0, 1.2, 241))


def test_series_tissue_stops_at_its_thickness_and_the_skeleton_takes_the_rest():
    p = _subject("series")
    stt, ks = 0.04, 6e4
    d = jnp.linspace(0.0, 0.2, 2001)
    p_many = jax.tree.map(lambda x: np.repeat(x, d.size), p)
    f, k = tissue.spring(d, p_many, None, "series")
    share = tissue.tissue_compression(d, p_many, "series")
    assert float(share.max()) == pytest.approx(stt, rel=1e-12)
    # the skeleton's share is its force over its stiffness, and past the wall
    # the tangent is k_s alone
    np.testing.assert_allclose(d - share, f / ks, rtol=1e-12, atol=1e-15)
    bottomed = np.asarray(share >= stt * (1 - 1e-12))
    np.testing.assert_allclose(np.asarray(k)[bottomed], ks, rtol=1e-12)
    # before the wall the nested tissue carries the same force: F = F_tissue(share)
    tissue_f, _ = tissue.spring(share, p_many, None, "nested")
    np.testing.assert_allclose(np.asarray(f)[~bottomed], np.asarray(tissue_f)[~bottomed],
                               rtol=1e-12, atol=1e-9)
    assert bottomed.sum() > 100 and (~bottomed).sum() > 100
    # the plan's bound holds the largest tangent it reaches, over all
    # compressions and up to a reach short of the wall (below k_s there)
    assert tissue.stiffest_N_per_m(p, "series")[0] >= float(k.max())
    reach = 0.95 * float(d[np.argmax(bottomed)])
    bound = tissue.stiffest_N_per_m(p, "series", np.asarray([reach]))[0]
    assert float(k[d <= reach].max()) <= bound < ks


CASES = [  # (law, contact, floor, seed)
    ("bottoming", "kelvin_voigt", None, 1),
    ("bottoming", "hunt_crossley", "soft", 2),
    ("power", "kelvin_voigt", "firm", 3),
    ("power", "hunt_crossley", None, 4),
    ("series", "kelvin_voigt", None, 5),
    ("series", "hunt_crossley", "firm", 6),
]


@pytest.mark.parametrize("law,contact,floor,seed", CASES)
def test_laws_match_the_scipy_reference(law, contact, floor, seed):
    # Four subjects per case from past the input range, falls hard enough to
    # reach the bottoming term (2.5-4.5 m/s), each law's constants drawn at
    # random; hipjax's planned batch against the continuous model written out
    # again (hipjax.reference), DOP853/LSODA at rtol 1e-10. The integrator's
    # promise is 1e-3; measured below 1e-5 (the default step); 1e-4 fails on
    # any error in the law, its tangent or its plan.
    rng = np.random.default_rng(seed)
    p = past_range(4, seed=seed)
    p = p._replace(velocity_m_s=jnp.asarray(rng.uniform(2.5, 4.5, 4)),
                   densification_onset=jnp.asarray(rng.uniform(0.3, 0.7, 4)),
                   densification_factor=jnp.asarray(rng.uniform(0.3, 3.0, 4)),
                   power_exponent=jnp.asarray(rng.uniform(1.0, 2.0, 4)),
                   skeletal_stiffness_N_per_m=jnp.asarray(rng.uniform(3e4, 3e5, 4)))
    if floor is None:
        p = p._replace(rigid=jnp.ones(4, bool), floor_mass_kg=jnp.ones(4),
                       floor_stiffness_N_per_m=jnp.ones(4), floor_damping_ratio=jnp.zeros(4))
    else:
        from hipjax.synthetic import AREA, FLOORS, RHO, ZETA

        k_f, t_f = FLOORS[floor]
        p = p._replace(rigid=jnp.zeros(4, bool), floor_mass_kg=jnp.full(4, AREA * RHO * t_f),
                       floor_stiffness_N_per_m=jnp.full(4, k_f),
                       floor_damping_ratio=jnp.full(4, ZETA))
    cfg = runner.config(p, spring="exact", spring_law=law, contact=contact)
    res = runner.simulate_batch(p, cfg, progress=False)
    P = jax.tree.map(np.asarray, p)
    for i in range(4):
        fl = None if floor is None else (P.floor_mass_kg[i], P.floor_stiffness_N_per_m[i],
                                         2 * ZETA_OF(P, i))
        ref, _, dmax = reference.peak_force(
            P.effective_mass_kg[i], P.velocity_m_s[i], P.stiffness_N_per_m[i],
            P.thickness_m[i], P.damping_N_s_per_m[i], P.stage3_factor[i], floor=fl,
            law=contact, method="LSODA" if floor else "DOP853",
            tissue_law=law, onset=P.densification_onset[i], beta=P.densification_factor[i],
            n=P.power_exponent[i], ks=P.skeletal_stiffness_N_per_m[i])
        assert res.peak_force_N[i] == pytest.approx(ref, rel=1e-4), (i, res.peak_force_N[i], ref)
    # The tissue within its thickness unless past the bottoming term's cap
    # (flagged): these falls are hard, some tissues soft and thin.
    past = tissue.past_cap(res.max_compression_m, P, law)
    share = np.asarray(tissue.tissue_compression(res.max_compression_m, P, law))
    assert np.all((share <= P.thickness_m * (1 + 1e-12)) | past)
    assert res.peak_reached.all()


def ZETA_OF(P, i):
    """C_f / 2 of row i: zeta sqrt(K_f M_f)."""
    return P.floor_damping_ratio[i] * np.sqrt(P.floor_stiffness_N_per_m[i] * P.floor_mass_kg[i])


def test_a_standing_fall_cannot_drive_the_bottoming_tissue_through_the_bone():
    # 400 standing falls (jack-knife, 1.5-1.9 m, BMI 18-35, rigid floor): the
    # nested law compresses the tissue past its own thickness in most rows;
    # the bottoming law steep enough to take a jack-knife fall's energy within
    # the tissue (beta 10, onset 0.5) in none, and its force is higher for
    # every row (the energy stored in less travel). With beta 1 the fall
    # drives a share of the rows past the cap, and every one of them is flagged.
    rng = np.random.default_rng(3)
    h = rng.uniform(1.5, 1.9, 400)
    cohort = pd.DataFrame({"sex": rng.choice(["F", "M"], 400), "height_m": h,
                           "mass_kg": rng.uniform(18, 35, 400) * h**2, "floor": "rigid"})
    out = {}
    for law, beta in (("nested", 0.0), ("bottoming", 10.0), ("bottoming", 1.0)):
        params = hipjax.load_parameter_set("lau2022").replace(
            densification_factor=jnp.asarray(beta), densification_onset=jnp.asarray(0.5))
        out[law, beta] = hipjax.predict(cohort, parameter_set=params, spring_law=law,
                                        progress=False)
    past = {key: np.mean(o.max_compression_m > o.tissue_thickness_m) for key, o in out.items()}
    assert past["nested", 0.0] > 0.5
    assert past["bottoming", 10.0] == 0.0
    assert np.all(out["bottoming", 10.0].peak_force_N > out["nested", 0.0].peak_force_N)
    soft = out["bottoming", 1.0]
    through = soft.max_compression_m > soft.tissue_thickness_m
    assert through.any() and soft.warnings[through].str.contains("tissue bottomed out").all()


def test_a_parameter_set_brings_its_own_law():
    frame = population.cohort(6, seed=2)
    base = hipjax.load_parameter_set("lau2022")
    own = base.replace(spring_law="bottoming", densification_factor=jnp.asarray(2.0))
    by_set = hipjax.predict(frame, parameter_set=own, progress=False)
    by_name = hipjax.predict(frame, parameter_set=own, spring_law="bottoming", progress=False)
    nested = hipjax.predict(frame, parameter_set=own, spring_law="nested", progress=False)
    np.testing.assert_array_equal(by_set.peak_force_N, by_name.peak_force_N)
    assert np.all(by_set.peak_force_N > nested.peak_force_N)


@pytest.mark.parametrize("law,fields", [("bottoming", ("densification_factor",
                                                      "densification_onset")),
                                         ("power", ("power_exponent", "stiffness_N_per_m")),
                                         ("series", ("skeletal_stiffness_N_per_m",
                                                     "thickness_m"))])
def test_law_constants_have_exact_gradients(law, fields):
    # d peak / d (the law's constants) per subject by forward mode through the
    # planned batch (simulate_batch's gradients, the smooth spring) against
    # central differences of the planned peaks; steps 1e-6 relative, where
    # truncation and the peaks' rounding (1e-13) stay below 1e-7; 1e-5.
    p = past_range(3, seed=5)._replace(velocity_m_s=jnp.full(3, 3.5),
                                       densification_onset=jnp.full(3, 0.45),
                                       densification_factor=jnp.full(3, 1.2),
                                       power_exponent=jnp.full(3, 1.3),
                                       skeletal_stiffness_N_per_m=jnp.full(3, 8e4))
    cfg = runner.config(p, spring="smooth", spring_law=law)
    grads = runner.simulate_batch(p, cfg, gradients=fields, progress=False).gradients
    P = jax.tree.map(np.asarray, p)
    for j, name in enumerate(fields):
        x = getattr(P, name)
        h = 1e-6 * x
        up = runner.simulate_batch(P._replace(**{name: x + h}), cfg, progress=False).peak_force_N
        down = runner.simulate_batch(P._replace(**{name: x - h}), cfg,
                                    progress=False).peak_force_N
        np.testing.assert_allclose(grads[:, j], (up - down) / (2 * h), rtol=1e-5)


def test_the_series_calibration_moves_the_skeleton_with_exact_derivatives():
    # The calibration's log_ks scales every subject's skeletal stiffness; its
    # predictions' derivative in log_ks (the predictor's stacked forward-mode
    # rule) against central differences of bayes.predict (h = 1e-5:
    # truncation ~1e-10, rounding ~1e-11 relative; 1e-6), and the parameter
    # set a theta makes carries the same stiffness.
    from hipjax import data
    from fitting import bayes

    t = data.load_calibration_targets()
    cal = bayes.prepare(t[t["floor"] == "rigid"].iloc[:6], law="series")
    assert cal.names[-1] == "log_ks" and "ks" in cal.factors
    theta = np.array([-0.3, -0.2, 0.25, -0.1, -0.5, 0.4])
    i = cal.names.index("log_ks")
    jac = jax.jit(jax.jacfwd(bayes.predictor(cal)))(jnp.asarray(theta))
    h = 1e-5
    e = np.zeros(len(theta))
    e[i] = h
    fd = (np.asarray(bayes.predict(cal, theta + e)) - np.asarray(bayes.predict(cal, theta - e))) \
        / (2 * h)
    np.testing.assert_allclose(np.asarray(jac)[:, i], fd, rtol=1e-6, atol=1e-6)
    assert np.all(np.abs(fd) > 0)  # the skeleton's compliance moves every target here
    ks = bayes.scaled_inputs(cal, theta).skeletal_stiffness_N_per_m
    np.testing.assert_allclose(ks, 1e5 * np.exp(0.4), rtol=1e-12)
    made = bayes.parameter_set_at(cal, theta, "x")
    assert made.spring_law == "series"
    assert float(made.skeletal_stiffness_kN_per_m) == pytest.approx(100 * np.exp(0.4), rel=1e-12)


def test_sensitivity_reports_the_skeleton_under_the_series_law():
    # The series law's own constant, the skeleton's stiffness, is among the
    # elasticities, and its derivative is the central difference of predict's
    # peaks (h = 1e-4 relative: truncation ~1e-8, round-off ~1e-11; 1e-6 covers
    # both). Under the nested law it is not reported: the law does not use it.
    from hipjax import sensitivity

    frame = pd.DataFrame({"sex": ["F"], "height_m": [1.62], "mass_kg": [60.0]})
    table = sensitivity.local(frame, spring_law="series")
    row = table[table.quantity == "skeletal_stiffness_kN_per_m"]
    assert len(row) == 1
    base = hipjax.load_parameter_set("lau2022")
    ks = float(base.skeletal_stiffness_kN_per_m)
    h = 1e-4 * ks
    up, down = (hipjax.predict(frame, parameter_set=base.replace(
        skeletal_stiffness_kN_per_m=ks + s), spring_law="series").peak_force_N[0]
        for s in (h, -h))
    assert float(row.d_peak.iloc[0]) == pytest.approx((up - down) / (2 * h), rel=1e-6)
    assert 0 < float(row.elasticity.iloc[0]) < 1
    nested = sensitivity.local(frame)
    assert "skeletal_stiffness_kN_per_m" not in set(nested.quantity)


def test_fit_calibrates_every_law_the_calibration_knows(capsys):
    # `hipjax fit --law` offers every law fitting.bayes can calibrate (all
    # but the stage law, whose force jumps), the shipped sets' series law too.
    import re

    from hipjax import cli
    from fitting import bayes

    with pytest.raises(SystemExit) as e:
        cli.main(["fit", "--help"])
    assert e.value.code == 0
    choices = re.search(r"--law \{([a-z,]+)\}", capsys.readouterr().out).group(1).split(",")
    assert sorted(choices) == sorted(set(bayes.LAW_PARAMETERS) - {"stage"})


def test_the_stage_law_flags_a_peak_its_force_jump_makes_uncertain():
    # The stage law's force jumps where the compression passes a threshold;
    # a peak at a jump is sampled where a step lands. This row's compression
    # just passes the first threshold (18.10 mm against 18.09): 1296 N at the
    # planned step, 1422 N at 1e-6 s (9 % apart), and it was not flagged.
    # Flagged now are exactly the rows that pass the first threshold; a row
    # that stays below it is linear and not flagged.
    row = dict(sex="M", height_m=1.8842, mass_kg=131.4038, fall="given",
               velocity_m_s=0.8217, effective_mass_kg=31.9636, floor="custom",
               floor_stiffness_N_per_m=107755, floor_thickness_m=0.0556,
               floor_damping_ratio=0.859, tissue_damping_N_s_per_m=1235)
    gentle = dict(row, velocity_m_s=0.2)
    with pytest.warns(hipjax.api.AccuracyWarning, match=r"row\(s\) \[1\]: under the stage law"):
        out = hipjax.predict([row, gentle], spring_law="stage")
    fine = hipjax.predict([row, gentle], spring_law="stage", dt=1e-6)
    assert abs(out.peak_force_N[0] / fine.peak_force_N[0] - 1) > 0.05
    assert "stage law: the force jumps" in out.warnings[0]
    d1 = 0.1865 * out.tissue_thickness_m  # lau2022's threshold_1
    assert out.max_compression_m[0] > d1[0] and out.max_compression_m[1] < d1[1]
    assert out.warnings[1] == ""
    # below the threshold the spring is linear: the peak holds the stated 1e-3
    assert abs(out.peak_force_N[1] / fine.peak_force_N[1] - 1) < 1e-3


def test_a_peak_a_few_steps_after_contact_is_flagged():
    # A 1 mg effective mass at 10 m/s under Hunt-Crossley contact peaks 0.2 us
    # after contact, 4 steps in: 0.6 % off a 1e-9 s run (the reference), and
    # under the power law no other flag marked it. A normal fall peaks
    # hundreds of steps in and is not flagged.
    row = dict(sex="F", height_m=1.62, mass_kg=60.0, fall="given", velocity_m_s=10.0,
               effective_mass_kg=1e-6, tissue_damping_N_s_per_m=1e5)
    normal = dict(sex="F", height_m=1.62, mass_kg=60.0)
    out = hipjax.predict([row, normal], spring_law="power", contact="hunt_crossley")
    fine = hipjax.predict([row], spring_law="power", contact="hunt_crossley", dt=1e-9)
    assert abs(out.peak_force_N[0] / fine.peak_force_N[0] - 1) > 1e-3
    assert "after contact, within 4 time steps" in out.warnings[0]
    assert "after contact" not in out.warnings[1]


def test_the_bottoming_law_with_its_term_off_says_so_and_a_set_out_of_range_is_refused():
    # No shipped set has a bottoming term (densification_factor 0): asking
    # for the law under one gives the nested law's peaks, and says so.
    frame = population.cohort(4, seed=5)
    with pytest.warns(hipjax.api.LawWarning, match="densification_factor 0"):
        off = hipjax.predict(frame, spring_law="bottoming", progress=False)
    nested = hipjax.predict(frame, spring_law="nested", progress=False)
    # to rounding (measured 4e-16: the zero term changes the order of the
    # sums); 1e-13 leaves room for the platform's
    np.testing.assert_allclose(off.peak_force_N, nested.peak_force_N, rtol=1e-13)
    # a set made in Python is checked as a fit file's values are
    base = hipjax.load_parameter_set("lau2022")
    for name, value, bounds in (("densification_factor", -1.0, r"\[0, 1000\]"),
                                ("densification_onset", 1.5, r"\[0.01, 0.99\]"),
                                ("stage3_factor", float("nan"), "")):
        bad = hipjax.params.with_values(base, [name], [jnp.asarray(value)])
        with pytest.raises(hipjax.InputError,
                           match=rf"{name} = .* is outside its physical range ?{bounds}"):
            hipjax.predict(frame, parameter_set=bad, spring_law="bottoming", progress=False)


def test_overriding_a_fitted_set_s_law_is_warned_and_recorded():
    # hipjax-calibrated under the nested law gave 4144 N against its own
    # 3806 N with no word (with --uncertainty the same override is refused).
    from hipjax import sensitivity

    frame = pd.DataFrame({"sex": ["F"], "height_m": [1.62], "mass_kg": [58.0]})
    with pytest.warns(hipjax.api.LawWarning, match=r"spring_law nested \(its own: series\)"):
        out = hipjax.predict(frame, parameter_set="hipjax-calibrated", spring_law="nested")
    assert (out.spring_law[0], out.contact[0]) == ("nested", "hunt_crossley")
    with warnings.catch_warnings():
        # lau2022's regressions were measured, not fitted under a law; a
        # fit that refits a set under another law is no override
        warnings.simplefilter("error", hipjax.api.LawWarning)
        hipjax.predict(frame, spring_law="series")
        hipjax.predict(frame, parameter_set="hipjax-calibrated")
        cases = frame.assign(fall="pointmass", drop_height_m=0.05, target_peak_N=1000.0)
        from fitting import Problem

        Problem(cases, "hipjax-calibrated", ["stiffness_exponent_F"], spring_law="nested")
    with pytest.warns(hipjax.api.LawWarning):
        table = sensitivity.local(frame, parameter_set="hipjax-calibrated", spring_law="nested")
    assert set(zip(table.parameter_set, table.spring_law, table.contact)) == {
        ("hipjax-calibrated", "nested", "hunt_crossley")}
