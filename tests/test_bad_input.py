"""Every bad input gets an InputError that names the row, the column, the range."""

import numpy as np
import pandas as pd
import pytest

import hipjax
from hipjax import params as _params


def one(**changes):
    row = {"sex": "M", "height_m": 1.757, "mass_kg": 88.8, "tissue_damping_N_s_per_m": 700.0}
    row.update(changes)
    return pd.DataFrame([row])


@pytest.mark.parametrize("changes,words", [
    ({"mass_kg": -5.0}, ["row 1", "mass_kg", "valid range"]),
    ({"mass_kg": 0.0}, ["mass_kg", "valid range"]),
    ({"mass_kg": np.nan}, ["mass_kg", "missing"]),
    ({"height_m": 3.1}, ["height_m", "(0.5, 2.5]"]),
    ({"height_m": "tall"}, ["height_m", "not a number"]),
    ({"velocity_m_s": -1.0}, ["velocity_m_s", "valid range"]),
    ({"sex": "X"}, ["sex", "M or F"]),
    ({"fall": "trip"}, ["fall", "jackknife"]),
    ({"floor": "carpet"}, ["floor", "carpet", "firm"]),
    ({"fall": "pointmass"}, ["drop_height_m", "pointmass"]),
    ({"fall": "given", "velocity_m_s": 2.0}, ["effective_mass_kg"]),
    ({"floor": "custom", "floor_thickness_m": 0.02}, ["custom floor", "floor_stiffness_N_per_m"]),
    ({"floor": "firm", "floor_stiffness_N_per_m": 1e5}, ["catalogue floor", "custom"]),
    ({"shoe_size": 42}, ["unknown column", "shoe_size"]),
    # Male STT line 3.8429 BMI - 45.254 <= 0 below BMI 11.78
    ({"mass_kg": 33.0}, ["soft tissue thickness", "BMI > 11.78", "row 1"]),
])
def test_bad_input(changes, words):
    with pytest.raises(hipjax.InputError) as err:
        hipjax.predict(one(**changes))
    for word in words:
        assert word in str(err.value), str(err.value)


def test_row_number_points_at_the_bad_row():
    f = pd.concat([one(), one(), one(mass_kg=-1.0)], ignore_index=True)
    with pytest.raises(hipjax.InputError, match="row 3"):
        hipjax.predict(f)


def test_missing_required_column():
    with pytest.raises(hipjax.InputError, match="missing required column"):
        hipjax.predict(one().drop(columns="height_m"))


def test_no_damping_table_refuses_with_instructions():
    p = _params.load()
    bare = p.replace(has_damping=False)
    with pytest.raises(hipjax.InputError, match="give tissue_damping_N_s_per_m"):
        hipjax.predict(one().drop(columns="tissue_damping_N_s_per_m"), parameter_set=bare)


def test_bmi_outside_range_is_flagged_not_refused():
    out = hipjax.predict(one(mass_kg=50.0))  # BMI 16.2
    assert "outside 17-38" in out.warnings[0]
    assert np.isfinite(out.peak_force_N[0])


def test_bad_options():
    with pytest.raises(ValueError, match="scheme"):
        hipjax.predict(one(), scheme="explicit")
    with pytest.raises(ValueError, match="dtype"):
        hipjax.predict(one(), dtype="float16")
    with pytest.raises(ValueError, match="dt"):
        hipjax.predict(one(), dt=-1.0)
    with pytest.raises(TypeError, match="DataFrame"):
        hipjax.predict([1, 2, 3])
