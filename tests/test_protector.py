"""The layered stack (body, tissue, protector, floor): against the unprotected
integrator, an independent SciPy reference, closed forms and finite differences."""

import jax
import numpy as np
import pandas as pd
import pytest

import hipjax
from helpers import random_batch, wide_batch
from hipjax import runner, protector, reference
from hipjax.records import ModelInputs
from hipjax.reference import protected_row as reference_row
from hipjax.synthetic import pads as _pads


def _np(tree):
    return type(tree)(*(np.asarray(x) for x in tree))


def test_the_stack_s_fast_paths_change_no_result():
    # simulate_batch runs protected rows with the early exit (the body moving
    # up and away, pad and floor unloaded), at the step each pad's reached
    # compression needs, rigid floors with a step that leaves the floor out.
    # 400 rows of the wide domain (floors 0.5 mm-20 cm, 1e4-1e7 N/m, up to
    # 4 kg; bodies of 5-60 kg) under random pads of 5-30 mm. A stop rule without
    # the stack's own settled test (stopping once the compression is below 90 %
    # of its maximum) cuts a second impact short here (row 374), which the
    # comparison with the runs to the end finds.
    p = wide_batch(400, 2)
    pads = _pads(400, 2, 0.005, 0.03)
    cfg = runner.config(p, spring="exact", protector=pads)
    planned = runner.simulate_batch(p, cfg, protector=pads, progress=False)
    plan = runner.plan(p, cfg, protector=pads, levels=runner.levels_of(planned.time_step_s,
                                                                      cfg.dt))
    fields = ("peak_force_N", "time_to_peak_s", "max_compression_m",
              "max_floor_deflection_m", "max_protector_compression_m", "peak_reached")
    rebounds = 0
    for group in plan.groups:
        at = group.index
        sub = jax.tree.map(lambda x: np.asarray(x)[at], (p, pads))
        # (1) The early exit is only a shortcut: each group run to its end
        # time without it gives the same results wherever the body, once it
        # left, did not come down again. The same arithmetic up to the stop,
        # which XLA fuses differently inside a while loop and a plain scan
        # (the stack's longer expressions): 1.4e-15 relative measured, 1e-13
        # allowed; the refined peak time divides by the parabola's curvature,
        # which amplifies rounding about 100-fold: 1e-11. The rigid-floor step
        # against the general one: the same equations with x_f = 0 (1e-15
        # measured; 1e-13).
        full = runner.kernel(sub[0], group.cfg._replace(early_exit=False), sub[1])
        same = np.isclose(np.asarray(full.peak_force_N), planned.peak_force_N[at],
                          rtol=1e-12, atol=0)
        for field in fields:
            np.testing.assert_allclose(getattr(planned, field)[at][same],
                                       np.asarray(getattr(full, field))[same], err_msg=field,
                                       rtol=1e-11 if field == "time_to_peak_s" else 1e-13)
        if group.cfg.rigid_floor:
            general = runner.kernel(sub[0], group.cfg._replace(rigid_floor=False,
                                                               early_exit=False), sub[1])
            np.testing.assert_allclose(general.peak_force_N, full.peak_force_N, rtol=1e-13)
        later = np.flatnonzero(~same)
        if later.size == 0:
            continue
        # (2) Where the run to the end differs, the stop kept the first impact:
        # after the recorded peak the body left the pad (force 0) and came
        # down on it again (a light, heavily damped body bouncing); and up to
        # the stop the early exit is the fixed-length scan with its results
        # frozen at the same stop.
        rows = jax.tree.map(lambda x: x[later], sub)
        frozen = runner.kernel(rows[0], group.cfg._replace(fixed_length=True), rows[1])
        for field in fields:
            np.testing.assert_allclose(getattr(planned, field)[at[later]],
                                       np.asarray(getattr(frozen, field)), err_msg=field,
                                       rtol=1e-11 if field == "time_to_peak_s" else 1e-13)
        curves = runner.kernel(rows[0], group.cfg._replace(early_exit=False, trajectory=True),
                              rows[1])
        for j, i in enumerate(at[later]):
            t = np.asarray(curves.trajectory["time_s"][j])
            f = np.asarray(curves.trajectory["force_N"][j])
            after = (t > planned.time_to_peak_s[i]) & (t < float(curves.time_to_peak_s[j]))
            assert np.any(f[after] == 0), i
            rebounds += 1
    assert rebounds <= 3
    assert planned.peak_reached.mean() > 0.95
    assert (planned.time_step_s < cfg.dt).any() and (planned.time_step_s == cfg.dt).any()


@pytest.mark.parametrize("spring, law, seed, thick, rtol", [
    ("exact", "nested", 3, 0.006, 1e-11), ("exact", "series", 3, 0.006, 1e-11),
    ("smooth", "nested", 21, 0.03, 1e-12)])
def test_newton_iterations_of_the_stack_have_converged(spring, law, seed, thick, rtol):
    # The default iterations against eight, at the finest planned step. The
    # exact spring takes the reduced Newton (one iteration on the pad's
    # equation, the tissue in closed form): measured 7e-13 relative on these
    # 5-6 mm pads (the worst of four draws; the series law's, with skeletons
    # of 50-500 kN/m, 6.7e-13), 1e-14 on 5-30 mm ones. The
    # smooth spring takes two on the 2x2 system: measured 9e-15 on these
    # (one misses by 1.3e-8). Both far below the discretisation's error
    # (1e-5 against SciPy).
    p = random_batch(100, seed=seed)
    if law == "series":
        p = p._replace(skeletal_stiffness_N_per_m=np.random.default_rng(seed).uniform(
            5e4, 5e5, 100))
    pads = _pads(100, seed, 0.005, thick)
    cfg = runner.config(p, spring=spring, protector=pads, spring_law=law)
    fine = runner.at_level(cfg, runner.plan(p, cfg, protector=pads).level.max())
    default, eight = (runner.kernel(p, fine._replace(layered=True, newton_iterations=k),
                                   pads).peak_force_N for k in (None, 8))
    np.testing.assert_allclose(default, eight, rtol=rtol)


def test_rows_without_a_pad_are_untouched_by_the_protector_argument():
    p = random_batch(40, seed=5)
    present = np.arange(40) % 3 == 0
    pads = protector.make(present, thickness_m=0.02, stiffness_N_per_m=4e5)
    cfg = runner.config(p, spring="exact", protector=pads)
    with_pads = runner.simulate_batch(p, cfg, protector=pads, progress=False)
    alone = runner.simulate_batch(p, cfg, progress=False)
    np.testing.assert_array_equal(with_pads.peak_force_N[~present], alone.peak_force_N[~present])
    assert not np.any(with_pads.peak_force_N[present] == alone.peak_force_N[present])
    assert np.all(with_pads.max_protector_compression_m[~present] == 0)
    assert np.all(with_pads.max_protector_compression_m[present] > 0)


def test_rows_whose_pads_pass_the_planned_reach_run_again_at_the_step_it_needs(monkeypatch,
                                                                            capsys):
    # A first guess of the pads' reach far too small (a twentieth of the
    # crush depth, no guess from the run without pads): every row compresses
    # its pad past what its step was planned for and runs again until its
    # step resolves the pad up to REACH_MARGIN times the compression it
    # reached. Each row's final level is then at least what step_levels asks
    # for at that reach, computed here from scratch (a need kept from an
    # earlier reach would leave rows too coarse).
    p = random_batch(30, seed=5)
    pads = _pads(30, 5)
    cfg = runner.config(p, spring="exact", protector=pads)
    monkeypatch.setattr(runner, "FIRST_REACH", 0.05)
    monkeypatch.setattr(protector, "compression_at", lambda force, pp: 0.0 * force)
    res = runner.simulate_batch(p, cfg, protector=pads, progress=True)
    assert "rows again at a finer step" in capsys.readouterr().err
    reach = np.maximum(0.05 * np.asarray(protector.crush_depth_m(pads)),
                       runner.REACH_MARGIN * res.max_protector_compression_m)
    level, _ = runner.step_levels(p, cfg.dt, pads, reach_m=reach, law=cfg.spring_law)
    ran = runner.levels_of(res.time_step_s, cfg.dt)
    assert np.all(ran >= level), (ran, level)
    first, _ = runner.step_levels(p, cfg.dt, pads, reach_m=0.05 * np.asarray(
        protector.crush_depth_m(pads)), law=cfg.spring_law)
    assert np.sum(ran > first) >= 10  # most rows did run again at a finer step


N = 10


@pytest.mark.parametrize("seed,thin,thick", [(21, 0.005, 0.03), (22, 0.005, 0.006)])
def test_protected_peaks_match_the_scipy_reference(seed, thin, thick):
    # Rigid, catalogue and custom floors (random_batch) under random pads, the
    # second case all 5-6 mm thin. Reference: the equations written out again
    # (hipjax/reference.py), LSODA at rtol 1e-10 over the same window.
    # hipjax promises 1e-3. Measured max 5.9e-6 (rows planned at the step their
    # reached compression needs: runner.FIRST_REACH, REACH_MARGIN; 2.4e-5 with a
    # margin of 1.05 instead of 1.1; with every row at the step of its stiffest
    # possible tangent it was 7e-9); 1e-5 still fails on any modelling error.
    p = random_batch(N, seed=seed)
    pads = _pads(N, seed, thin, thick)
    cfg = runner.config(p, spring="exact", protector=pads)
    res = runner.simulate_batch(p, cfg, protector=pads, progress=False)
    for i in range(N):
        ref, ref_dp = reference_row(p, pads, i, cfg.n_steps * cfg.dt)
        assert res.peak_force_N[i] == pytest.approx(ref, rel=1e-5), i
        assert res.max_protector_compression_m[i] == pytest.approx(ref_dp, rel=1e-5), i
    assert res.step_resolved.all()


def test_protected_peaks_under_the_recommended_law_match_the_scipy_reference():
    # hipjax-calibrated's model, the series law under Hunt-Crossley contact:
    # its padded rows take the stack's 2x2 Newton (the reduced one needs a
    # tissue force piecewise linear in the step's unknowns, which Hunt-Crossley
    # damping is not). Rigid, catalogue and custom floors under random pads,
    # skeletons of 80-300 kN/m, against the same equations written out again
    # (hipjax/reference.py), LSODA at rtol 1e-10; three of the six bodies
    # compress past their tissue's thickness, so the skeleton carries load.
    # The bar is the other protected test's, 1e-5. Measured 1.0e-6; the
    # reference under Kelvin-Voigt contact instead misses by up to 27 %, under
    # the nested law by up to 60 %.
    n = 6
    p = random_batch(n, seed=23)
    p = p._replace(skeletal_stiffness_N_per_m=np.random.default_rng(23).uniform(8e4, 3e5, n))
    pads = _pads(n, 23, 0.005, 0.03)
    cfg = runner.config(p, spring="exact", protector=pads, spring_law="series",
                        contact="hunt_crossley")
    res = runner.simulate_batch(p, cfg, protector=pads, progress=False)
    for i in range(n):
        ref, ref_dp = reference_row(p, pads, i, cfg.n_steps * cfg.dt, law="hunt_crossley",
                                    tissue_law="series")
        assert res.peak_force_N[i] == pytest.approx(ref, rel=1e-5), (i, res.peak_force_N[i], ref)
        assert res.max_protector_compression_m[i] == pytest.approx(ref_dp, rel=1e-5), i
    assert res.step_resolved.all() and res.peak_reached.all()


def test_undamped_stack_energy_balance():
    # Undamped linear tissue and a pad with a plateau on a rigid floor, pad of
    # negligible mass. At the body's lowest point X it is at rest, the tissue
    # and pad carry the same force F, and energy is conserved:
    #     M v^2 / 2 + M g X = F^2 / (2 k) + E_p(d_p),   X = F / k + d_p,
    # with d_p the pad compression at which its law gives F (SciPy brentq) and
    # E_p its integral (SciPy quad at epsrel 1e-12), on the law of
    # hipjax/reference.py. F from brentq at xtol 1e-9 N.
    # The check is on X, the body's travel: the 1 g pad's own mode, struck at
    # contact, rings with a force amplitude of ~1 % of F (dv sqrt(k m_p)), but
    # it moves the pad between its two springs, not the 30 kg body; what it
    # takes from the balance is its energy, m_p v^2 / 2 = 5 mJ of 135 J
    # (4e-5); measured 1e-6. Tolerance 2e-5. The peak force itself is checked
    # against the reference with the ringing included.
    from scipy.integrate import quad
    from scipy.optimize import brentq

    m, v, k, k_p, g, depth, f_y = 30.0, 3.0, 1e5, 1e6, 9.81, 0.02, 2500.0
    p = ModelInputs(*(np.asarray([x]) for x in
                      (m, v, k, 0.3, 0.0, 0.1865, 0.373, 1.0, 1.0, 1.0, 1.0, 0.0, True, g,
                       0.5, 0.0, 1.0, 1e8)))
    pad = protector.make([True], thickness_m=0.025, stiffness_N_per_m=k_p,
                         plateau_force_N=f_y, densification_strain=0.8, mass_kg=1e-3)
    cfg = runner.config(p, spring="exact", protector=pad, trajectory=True)
    res = runner.simulate_batch(p, cfg, protector=pad, progress=False)

    def law(d):
        return reference.pad_elastic(d, k_p, depth, f_y)

    def pad_at(f):
        return brentq(lambda d: law(d) - f, 0.0, 0.9 * depth, xtol=1e-15)

    def balance(f):
        d_p = pad_at(f)
        stored = f * f / (2 * k) + quad(law, 0.0, d_p, epsabs=0, epsrel=1e-12)[0]
        return 0.5 * m * v * v + m * g * (f / k + d_p) - stored

    f = brentq(balance, 1.0, law(0.89 * depth), xtol=1e-9)
    travel = f / k + pad_at(f)
    assert res.trajectory["hip_displacement_m"][0].max() == pytest.approx(travel, rel=2e-5)
    u = res.max_protector_compression_m[0] / depth
    assert 0.3 < u < protector.CAP  # past the plateau, into densification
    assert not res.protector_bottomed_out[0]


def test_pad_law_has_its_three_regimes():
    depth, k, f_y = 0.008, 1e7, 2000.0
    pad = _np(protector.make([True], thickness_m=0.01, stiffness_N_per_m=k, plateau_force_N=f_y,
                             densification_strain=0.8))
    law = lambda d: float(protector.elastic(np.asarray([d]), pad)[0][0])  # noqa: E731
    tangent = lambda d: float(protector.elastic(np.asarray([d]), pad)[1][0])  # noqa: E731
    # against the reference's own writing of the law, and its derivative
    # against central differences (h = 1e-9 m: truncation ~1e-10 relative)
    for d in (1e-5, 0.002, 0.005, 0.007):
        assert law(d) == pytest.approx(reference.pad_elastic(d, k, depth, f_y), rel=1e-12)
        fd = (law(d + 1e-9) - law(d - 1e-9)) / 2e-9
        assert tangent(d) == pytest.approx(fd, rel=1e-6)
    assert law(1e-6) == pytest.approx(k * 1e-6, rel=1e-2)  # linear at first
    assert tangent(0.002) < 0.05 * k  # a plateau in the middle
    assert tangent(0.0071) > 10 * tangent(0.002)  # and densification near D
    dc = protector.CAP * depth
    # the bound the time-step plan uses
    assert protector.stiffest_N_per_m(pad)[0] >= max(tangent(d) for d in
                                                    np.linspace(0, 1.5 * dc, 1001))
    # Past CAP the law is straight on with the tangent at CAP: continuous, C1.
    assert law(dc * (1 + 1e-9)) == pytest.approx(law(dc * (1 - 1e-9)), rel=1e-7)
    assert tangent(dc * (1 + 1e-9)) == pytest.approx(tangent(dc * (1 - 1e-9)), rel=1e-6)
    assert tangent(1.2 * dc) == pytest.approx(tangent(dc), rel=1e-12)
    # No plateau: F_y = 1e9 leaves k_p d / (1 - d/D), up to tanh(z) / z =
    # 1 - z^2 / 3 with z = k_p d / F_y = 4e-5 here: 5e-10, tolerance 1e-9.
    plain = _np(protector.make([True], thickness_m=0.01, stiffness_N_per_m=k,
                               densification_strain=0.8))
    f, _ = protector.elastic(np.asarray([0.004]), plain)
    assert float(f[0]) == pytest.approx(k * 0.004 / (1 - 0.004 / depth), rel=1e-9)


def test_a_thin_soft_pad_in_a_hard_fall_is_flagged():
    p = random_batch(4, seed=6)._replace(velocity_m_s=np.full(4, 4.0),
                                         effective_mass_kg=np.full(4, 40.0))
    pads = protector.make(np.ones(4, bool), thickness_m=0.005, stiffness_N_per_m=1e5)
    cfg = runner.config(p, spring="exact", protector=pads)
    res = runner.simulate_batch(p, cfg, protector=pads, progress=False)
    assert res.protector_bottomed_out.all()
    assert np.all(res.max_protector_compression_m > protector.CAP * 0.8 * 0.005)


def test_bad_pad_input_names_the_field_and_range():
    with pytest.raises(ValueError, match=r"protector thickness_m -0.01 \(row 2\).*\(0, 0.1\]"):
        protector.make([True, True], thickness_m=[0.01, -0.01])
    with pytest.raises(ValueError, match="load_share"):
        protector.make([True], load_share=1.0)
    # Absent rows are not checked: their fields are placeholders.
    protector.make([False], thickness_m=-1.0)
    # A present pad without its stiffness would take the placeholder's; a
    # misspelt field would be dropped. Both refused.
    with pytest.raises(ValueError, match=r"needs its stiffness_N_per_m \(row 2 has a pad\)"):
        protector.make([False, True], thickness_m=0.01)
    with pytest.raises(ValueError, match=r"unknown protector field\(s\) \['stiffness'\]"):
        protector.make([True], thickness_m=0.01, stiffness=3e5)


def test_protected_gradients_match_finite_differences():
    # d peak / d field for protected rows (forward mode through the stack)
    # against central differences of the planned batch; steps of 1e-6
    # relative, where the O(h^2) truncation and the rounding of peaks
    # (~1e-13 relative) both stay below 1e-7; tolerance 1e-5 relative.
    p = random_batch(3, seed=8)
    pads = _pads(3, 8)
    fields = ("velocity_m_s", "stiffness_N_per_m")
    cfg = runner.config(p, spring="smooth", protector=pads)._replace(early_exit=False)
    # through simulate_batch: the gradients' groups run at the steps of the
    # forward run (planned for the compression each pad reached)
    grads = runner.simulate_batch(p, cfg, protector=pads, gradients=fields,
                                 progress=False).gradients
    P = _np(p)
    for j, name in enumerate(fields):
        x = getattr(P, name)
        h = 1e-6 * x
        up = runner.simulate_batch(P._replace(**{name: x + h}), cfg, protector=pads,
                                  progress=False).peak_force_N
        down = runner.simulate_batch(P._replace(**{name: x - h}), cfg, protector=pads,
                                    progress=False).peak_force_N
        np.testing.assert_allclose(grads[:, j], (up - down) / (2 * h), rtol=1e-5)


def test_a_near_rigid_pad_s_first_contact_spike_is_flagged():
    # A 15 mm pad of 1e8 N/m (80 g) on a rigid floor: the pad's own mass
    # bounces at first contact, and that spike (3343 N at 0.089 ms) was
    # reported as the row's peak, 1.7 % above the bare hip's, unflagged (57
    # steps after contact: not an early peak by the step count). A
    # 1e7 N/m pad peaks with the body (no flag).
    import warnings

    rows = pd.DataFrame({"sex": "F", "height_m": 1.62, "mass_kg": 60.0,
                         "protector": ["none", "custom", "custom"],
                         "protector_thickness_m": [np.nan, 0.015, 0.015],
                         "protector_stiffness_N_per_m": [np.nan, 1e8, 1e7],
                         "protector_plateau_force_N": [np.nan, 1e9, np.nan]})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        out = hipjax.predict(rows)
    # the quarter period of a 60 kg woman's effective mass on her tissue is
    # tens of ms; the spike is at a fraction of a ms
    assert out.time_to_peak_s[1] < 1e-3 < out.time_to_peak_s[0]
    flagged = out.warnings.str.contains("first-contact transient")
    assert flagged.tolist() == [False, True, False]


def test_the_rig_s_curves_run_through_the_unloading_and_leave_its_table_alone():
    # rig --plot drew the curves only to just past the peak (51 ms, the
    # unprotected rig still at 3.7 kN): they now run on until every contact
    # has ended (force 0), and the table is the one without curves.
    from hipjax import rig

    names = list(protector.catalogue())
    pads = protector.from_names(names)
    table, _ = rig.test(pads, names)
    with_curves, curves = rig.test(pads, names, trajectory=True)
    pd.testing.assert_frame_equal(table, with_curves)
    # each row names the pad it ran (data/protector_models.csv's values)
    for name, row in zip(names, table.itertuples()):
        for field, value in protector.catalogue()[name].items():
            assert getattr(row, f"protector_{field}") == value, (name, field)
    last = curves.groupby(["protector", "velocity_m_s"]).force_N.last()
    assert len(last) == len(names) + 1 and (last == 0).all()
