"""Fracture risk: the failure-load distribution against SciPy and the published
numbers, and the risk columns of predict and population."""

import numpy as np
import pandas as pd
import pytest
from scipy import stats

import hipjax
from hipjax import population, risk


def test_strength_is_the_published_distribution():
    # 3951 +- 1659 N (J Bone Miner Res, doi 10.1359/JBMR.0301247, abstract).
    s = risk.strength()
    assert (s.mean_N, s.sd_N) == (3951.0, 1659.0)
    # The log-normal has that mean and SD (SciPy's own moments, to rounding).
    dist = stats.lognorm(s=s.log_sigma, scale=np.exp(s.log_mu))
    assert dist.mean() == pytest.approx(3951.0, rel=1e-12)
    assert dist.std() == pytest.approx(1659.0, rel=1e-12)


def test_probability_is_the_lognormal_cdf():
    s = risk.strength()
    dist = stats.lognorm(s=s.log_sigma, scale=np.exp(s.log_mu))
    forces = np.array([500.0, 2000.0, 3951.0, 6000.0, 12000.0])
    np.testing.assert_allclose(risk.fracture_probability(forces, s), dist.cdf(forces),
                               rtol=1e-12, atol=1e-15)
    assert float(risk.fracture_probability(0.0, s)) == 0.0
    np.testing.assert_allclose(risk.factor_of_risk(forces, s), forces / 3951.0, rtol=1e-15)


def test_unknown_strength_row_is_refused():
    with pytest.raises(ValueError, match="no femoral strength row 'nope'"):
        risk.strength("nope")
    with pytest.raises(ValueError, match="not a failure load with a mean and an SD"):
        risk.strength("ageDep-low-strength")


def test_predict_has_risk_and_protector_columns():
    frame = pd.DataFrame({"sex": ["F", "F", "M"], "height_m": [1.62, 1.62, 1.75],
                          "mass_kg": [60.0, 60.0, 80.0],
                          "protector": ["none", "Safehip Soft", ""]})
    out = hipjax.predict(frame, protector="Hipsaver")
    assert list(out.protector) == ["none", "Safehip Soft", "Hipsaver"]
    s = risk.strength()
    dist = stats.lognorm(s=s.log_sigma, scale=np.exp(s.log_mu))
    np.testing.assert_allclose(out.fracture_probability, dist.cdf(out.peak_force_N), rtol=1e-12)
    np.testing.assert_allclose(out.factor_of_risk, out.peak_force_N / 3951.0, rtol=1e-15)
    # the protected row is the same subject as the first, with a lower peak
    assert out.peak_force_N[1] < out.peak_force_N[0]
    assert out.max_protector_compression_m[0] == 0 < out.max_protector_compression_m[1]
    # the unprotected row is what it is without any protector in the batch
    alone = hipjax.predict(frame.iloc[[0]].drop(columns="protector"))
    assert out.peak_force_N[0] == alone.peak_force_N[0]


def test_unknown_protector_is_refused_with_the_names():
    frame = pd.DataFrame({"sex": ["F"], "height_m": [1.62], "mass_kg": [60.0],
                          "protector": ["Safehip Sofft"]})
    with pytest.raises(hipjax.InputError, match=r"unknown protector 'Safehip Sofft'.*Hipsaver"):
        hipjax.predict(frame)


def test_population_risk_by_floor_and_protector():
    cohort = population.cohort(24, seed=3)
    summary, peaks = population.peaks_by_floor(cohort, ["rigid", "soft"],
                                               protectors=["none", "Safehip Classic"],
                                               progress=False)
    assert len(summary) == 4
    s = risk.strength()
    dist = stats.lognorm(s=s.log_sigma, scale=np.exp(s.log_mu))
    for row in summary.itertuples():
        p = peaks[(row.floor, row.protector)]
        assert row.expected_fracture_probability == pytest.approx(np.mean(dist.cdf(p)),
                                                                  rel=1e-12)
        assert row.fraction_factor_of_risk_above_1 == np.mean(p > 3951.0)
    by = summary.set_index(["floor", "protector"]).expected_fracture_probability
    # a softer floor and a protector each lower the cohort's risk
    assert by["soft", "none"] < by["rigid", "none"]
    assert by["rigid", "Safehip Classic"] < by["rigid", "none"]


def test_a_custom_protector_from_columns():
    from hipjax import protector

    hipsaver = protector.catalogue()["Hipsaver"]
    columns = {f"protector_{k}": v for k, v in hipsaver.items()}
    base = {"sex": "F", "height_m": 1.62, "mass_kg": 60.0}
    frame = pd.DataFrame([{**base, "protector": "Hipsaver"},
                          {**base, "protector": "custom", **columns}])
    out = hipjax.predict(frame)
    assert list(out.protector) == ["Hipsaver", "custom"]
    assert out.peak_force_N[1] == out.peak_force_N[0]
    # a custom pad's defaults: no plateau, 0.8, no damping, 80 g, no load share
    lean = pd.DataFrame([{**base, "protector": "custom", "protector_thickness_m": 0.02,
                          "protector_stiffness_N_per_m": 3e5}])
    assert hipjax.predict(lean).peak_force_N[0] > out.peak_force_N[0]
    with pytest.raises(hipjax.InputError, match="needs protector_stiffness_N_per_m"):
        hipjax.predict(lean.drop(columns="protector_stiffness_N_per_m"))
    with pytest.raises(hipjax.InputError, match="used only by protector=custom"):
        hipjax.predict(lean.assign(protector="none"))
    # The output names the pad that ran: the catalogue's values (these of
    # data/protector_models.csv's Hipsaver, read from the file), a custom
    # pad's defaults, empty cells for no plateau; it reads back as input.
    table = pd.read_csv(hipjax.data.data_dir() / "protector_models.csv")
    hipsaver = table[table.protector == "Hipsaver"].set_index("parameter").value
    assert set(hipsaver.index) == {c.removeprefix("protector_") for c in columns}
    for field, value in hipsaver.items():
        assert out[f"protector_{field}"][0] == value, field
        assert out[f"protector_{field}"][1] == columns[f"protector_{field}"], field
    ran = hipjax.predict(lean)
    assert ran.protector_mass_kg[0] == 0.08 and ran.protector_load_share[0] == 0.0
    assert np.isnan(ran.protector_plateau_force_N[0])
    again = hipjax.predict(pd.concat([out, ran], ignore_index=True))
    assert list(again.peak_force_N) == list(out.peak_force_N) + list(ran.peak_force_N)
    with pytest.raises(hipjax.InputError, match="a catalogue pad, whose protector_mass_kg is"):
        hipjax.predict(out.assign(protector_mass_kg=0.1))
    with pytest.raises(hipjax.InputError, match=r"outside the valid range \[0, 0.95\]"):
        hipjax.predict(lean.assign(protector_load_share=1.2))
