"""The Hunt-Crossley contact option against SciPy, finite differences and the
Kelvin-Voigt law it replaces."""

import jax
import jax.numpy as jnp
import pandas as pd
import pytest

import hipjax
from helpers import floor_tuple, inputs
from hipjax import runner, reference

CASES = [(25.6, 0.99, 28e3, 0.037, 556.0, 2.74, "rigid"),
         (30.0, 3.1, 60e3, 0.025, 900.0, 3.36, "rigid"),
         (35.0, 2.5, 20e3, 0.060, 1500.0, 2.74, "semisoft"),
         (28.0, 1.5, 40e3, 0.030, 300.0, 2.74, "firm")]


def batch(case):
    m, v, k, stt, c, t3, floor = case
    return jax.tree.map(lambda x: x[None], inputs(m, v, k, stt, c, t3, floor=floor_tuple(floor)))


@pytest.mark.parametrize("case", CASES)
def test_hunt_crossley_against_scipy(case):
    m, v, k, stt, c, t3, floor = case
    ref, t_ref, _ = reference.peak_force(m, v, k, stt, c, t3, floor=floor_tuple(floor),
                                         law="hunt_crossley", method="LSODA", window=0.2)
    p = batch(case)
    res = runner.simulate_batch(p, runner.config(p, spring="exact", contact="hunt_crossley"),
                               progress=False)
    # The same accuracy as the Kelvin-Voigt law at the defaults (5e-6 asserted in
    # test_integrator); the reference runs at rtol 1e-10.
    assert abs(float(res.peak_force_N[0]) / ref - 1) < 5e-6
    assert abs(float(res.time_to_peak_s[0]) - t_ref) <= 1.01 * float(res.time_step_s[0])


def test_no_force_jump_at_contact():
    # Heavy damping: under Kelvin-Voigt the peak is the c v spike at t = 0;
    # under Hunt-Crossley the force starts from zero.
    frame = pd.DataFrame([dict(sex="F", height_m=1.7, mass_kg=59.6, fall="pointmass",
                               drop_height_m=0.05, tissue_damping_N_s_per_m=3000.0)])
    kv = hipjax.predict(frame)
    hc = hipjax.predict(frame, contact="hunt_crossley")
    assert kv.time_to_peak_s[0] == 0.0
    assert kv.peak_force_N[0] == pytest.approx(3000.0 * kv.velocity_m_s[0], rel=1e-12)
    assert hc.time_to_peak_s[0] > 0.0
    assert hc.peak_force_N[0] < 0.5 * kv.peak_force_N[0]


def test_no_damping_makes_the_laws_equal():
    p = batch((25.6, 0.99, 28e3, 0.037, 0.0, 2.74, "firm"))
    a = runner.simulate_batch(p, runner.config(p), progress=False)
    b = runner.simulate_batch(p, runner.config(p, contact="hunt_crossley"), progress=False)
    assert float(a.peak_force_N[0]) == float(b.peak_force_N[0])


def test_gradient_matches_finite_differences():
    p = batch(CASES[2])
    cfg = runner.gradient_config(runner.config(p, contact="hunt_crossley"), "reverse")

    def peak(scale):
        q = p._replace(damping_N_s_per_m=p.damping_N_s_per_m * scale[0],
                       stiffness_N_per_m=p.stiffness_N_per_m * scale[1])
        return runner.kernel(q, cfg).peak_force_N[0]
    x = jnp.array([1.0, 1.0])
    g = jax.grad(peak)(x)
    h = 1e-5
    for i in range(2):
        e = jnp.zeros(2).at[i].set(h)
        fd = (peak(x + e) - peak(x - e)) / (2 * h)
        # Central differences of the discrete model: truncation ~h^2, rounding
        # ~1e-16 / h relative; 1e-6 relative is well above both.
        assert float(g[i]) == pytest.approx(float(fd), rel=1e-6)


def test_unknown_contact_is_refused():
    p = batch(CASES[0])
    with pytest.raises(ValueError, match="contact"):
        runner.config(p, contact="hertz")


def test_a_misspelt_contact_law_is_refused():
    """tissue.contact_force names the valid laws instead of falling back to
    Kelvin-Voigt."""
    from hipjax import tissue

    p = inputs(30.0, 3.0, 30000.0, 0.04, 500.0)
    with pytest.raises(ValueError, match=r"contact 'kelvin' must be one of \['kelvin_voigt'"):
        tissue.contact_force(jnp.asarray(0.01), jnp.asarray(1.0), p, contact="kelvin")
