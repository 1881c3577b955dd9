"""Every bad input gets an InputError that names the row, the column, the range."""

import warnings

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
    # just past a bound: the value as given, not rounded onto the bound
    ({"velocity_m_s": 10.0000001}, ["10.0000001 is outside the valid range (0, 10]"]),
    ({"sex": "X"}, ["sex", "M or F"]),
    ({"fall": "trip"}, ["fall", "jackknife"]),
    ({"floor": "carpet"}, ["floor", "carpet", "firm"]),
    ({"fall": "pointmass"}, ["drop_height_m", "pointmass"]),
    ({"fall": "given", "velocity_m_s": 2.0}, ["effective_mass_kg"]),
    ({"floor": "custom", "floor_thickness_m": 0.02}, ["custom floor", "floor_stiffness_N_per_m"]),
    ({"floor": "firm", "floor_stiffness_N_per_m": 1e5}, ["catalogue floor", "custom"]),
    # a misspelt input column is refused (other extra columns pass through)
    ({"velocity_ms": 3.0}, ["unknown column 'velocity_ms'", "did you mean 'velocity_m_s'"]),
    # in another case, or behind a prefix (each would have run the default)
    ({"FLOOR": "soft"}, ["unknown column 'FLOOR'", "did you mean 'floor'"]),
    ({"Fall": "video"}, ["did you mean 'fall'"]),
    ({"impact_velocity_m_s": 1.0}, ["did you mean 'velocity_m_s'"]),
    ({"body_mass_kg": 60.0}, ["did you mean 'mass_kg'"]),
    # Male STT line 3.8429 BMI - 45.254 <= 0 below BMI 11.78
    ({"mass_kg": 33.0}, ["soft tissue thickness", "BMI > 11.78", "row 1"]),
    # a BMI below hipjax's range is refused as such, not as a thickness that a
    # BMI of 11.78 would mend (and that range then refuses); both inputs named
    ({"height_m": 1.7, "mass_kg": 10.0001}, ["BMI 3.5", "[10, 80]", "height_m/mass_kg"]),
    # a mass in grams is asked about, as a height in cm is
    ({"mass_kg": 59600.0}, ["(10, 300]", "in grams? give kilograms"]),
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


def test_a_csv_with_another_separator_is_named_as_such(tmp_path):
    # A semicolon- or tab-separated file reads as one column: the error says
    # that the columns must be separated by commas, not only what is missing.
    from hipjax import frame, io

    for sep in (";", "\t"):
        path = tmp_path / "s.csv"
        path.write_text(sep.join(["sex", "height_m", "mass_kg"]) + "\n" +
                        sep.join(["F", "1.6", "60"]) + "\n")
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            with pytest.raises(hipjax.InputError, match="separated by commas"):
                hipjax.predict(io.read_table(path))
        # the refusal alone: no warning that the one-column header is an extra column
        assert not [w for w in caught if issubclass(w.category, frame.ExtraColumnsWarning)]


def test_a_spreadsheet_s_empty_columns_and_rows_are_named_as_such(tmp_path):
    # A trailing separator in the header was reported as column [''] "appearing
    # more than once"; a row emptied in a spreadsheet (",,") as a missing
    # height; a byte-order mark was shown as '\ufeffsex;...'.
    from hipjax import io

    path = tmp_path / "s.csv"
    path.write_text("sex,height_m,mass_kg,,\nF,1.6,60,,\n")
    with pytest.raises(hipjax.InputError, match=r"the header has 2 empty column name\(s\) "
                       r"\(column\(s\) \[4, 5\] of 5\): a trailing separator"):
        io.read_table(path)
    path.write_text("sex,height_m,mass_kg\nF,1.6,60\n,,\n")
    with pytest.raises(hipjax.InputError, match="line 3 is blank in every column"):
        io.read_table(path)
    path.write_bytes(b"\xef\xbb\xbfsex;height_m;mass_kg\nF;1.6;60\n")
    with pytest.raises(hipjax.InputError, match="the header is one column, 'sex;height_m"):
        io.read_table(path)
    path.write_bytes(b"\xef\xbb\xbfsex,height_m,mass_kg\nF,1.6,60\n")
    assert list(io.read_table(path).columns) == ["sex", "height_m", "mass_kg"]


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


# The holes a new user found: each is refused with a message naming what is wrong.

@pytest.mark.parametrize("changes,words", [
    # a drop height only means something for a point-mass fall
    ({"drop_height_m": 0.1}, ["drop_height_m", "pointmass", "jackknife", "row 1"]),
    ({"fall": "given", "velocity_m_s": 2.0, "effective_mass_kg": 30.0, "drop_height_m": 0.1},
     ["drop_height_m", "given"]),
    # a boolean or complex value is not a number, though pandas would take it as one
    ({"velocity_m_s": True}, ["velocity_m_s", "not a real number"]),
    ({"effective_mass_kg": 3 + 1j}, ["effective_mass_kg", "not a real number"]),
    # the text 'nan' is not an empty cell
    ({"velocity_m_s": "nan"}, ["velocity_m_s", "'nan' is not a number"]),
    # BMI 1150 (1.0 m, 1150 kg would be refused by mass; 0.5 m is below height)
    ({"height_m": 1.0, "mass_kg": 115.0}, ["BMI 115.0", "[10, 80]", "height_m/mass_kg"]),
    # lighter than air
    ({"floor": "custom", "floor_stiffness_N_per_m": 1e5, "floor_thickness_m": 0.02,
      "floor_density_kg_per_m3": 1e-3}, ["floor_density_kg_per_m3", "valid range"]),
    # a point-mass fall's velocity from its drop height or given, not both (the
    # given one won, and any drop height gave the same peak)
    ({"fall": "pointmass", "drop_height_m": 1.5, "velocity_m_s": 1.0},
     ["drop_height_m", "velocity_m_s", "not both", "row 1"]),
    # (a velocity that is its drop height's own, sqrt(2 g H), is consistent: below)
    # a rigid floor has no damper, mass or contact area (they were unused)
    ({"floor": "rigid", "floor_damping_ratio": 2.0}, ["floor_damping_ratio", "rigid"]),
    ({"floor_density_kg_per_m3": 10.0}, ["floor_density_kg_per_m3", "rigid"]),
    ({"floor": "rigid", "floor_contact_area_m2": 0.5}, ["floor_contact_area_m2", "rigid"]),
    # a factor on a given stiffness: ambiguous, and predict's own output (the
    # stiffness used beside its factor) read back ran the factor twice
    ({"tissue_stiffness_N_per_m": 4e4, "tissue_stiffness_factor": 2.0},
     ["tissue_stiffness_factor", "give the stiffness meant", "row 1"]),
])
def test_bad_input_holes(changes, words):
    with pytest.raises(hipjax.InputError) as err:
        hipjax.predict(one(**changes))
    for word in words:
        assert word in str(err.value), str(err.value)


def test_duplicated_column_is_an_input_error():
    f = pd.concat([one(), one()[["mass_kg"]]], axis=1)
    with pytest.raises(hipjax.InputError, match=r"duplicated column\(s\) \['mass_kg'\]"):
        hipjax.predict(f)


def test_ragged_and_nan_csv_rows_are_refused(tmp_path):
    from hipjax import io

    ragged = tmp_path / "ragged.csv"
    ragged.write_text("sex,height_m,mass_kg,fall,drop_height_m,floor\n"
                      "M,1.75,80,jackknife,,rigid\nF,1.62,70,jackknife\n")
    with pytest.raises(hipjax.InputError, match="line 3 has 4 field"):
        io.read_table(ragged)
    text_nan = tmp_path / "nan.csv"
    text_nan.write_text("sex,height_m,mass_kg,velocity_m_s\nF,1.62,70,nan\nM,1.8,80,\n")
    frame = io.read_table(text_nan)
    assert frame.velocity_m_s.iloc[0] == "nan" and pd.isna(frame.velocity_m_s.iloc[1])
    with pytest.raises(hipjax.InputError, match="row 1.*'nan' is not a number"):
        hipjax.predict(frame)


def test_a_huge_cell_is_refused_naming_its_line(tmp_path):
    """A cell over io.MAX_CELL_CHARACTERS is refused with its line and column;
    one past what csv reads at once (io.READ_CELL_CHARACTERS) with its line."""
    from hipjax import io

    path = tmp_path / "long.csv"
    for size, match in ((io.MAX_CELL_CHARACTERS + 1, r"column 'participant': line 3 has a cell"),
                        (io.READ_CELL_CHARACTERS + 1, "line 3 has a cell of more than 100,000")):
        path.write_text("sex,height_m,mass_kg,participant\nF,1.6,60,a\n"
                        f"M,1.8,80,{'x' * size}\nF,1.6,60,b\n")
        with pytest.raises(hipjax.InputError, match=match):
            io.read_table(path)


def test_a_file_with_another_separator_says_so_before_counting_fields(tmp_path):
    # A spreadsheet saved in a locale with decimal commas writes ';' between
    # fields: the header then reads as one column, which the error names.
    from hipjax import io

    path = tmp_path / "subjects.csv"
    for text, sep in (("sex;height_m;mass_kg\nF;1,6;60\n", "';'"),
                      ("sex\theight_m\tmass_kg\nF\t1.6\t60\n", "tabs"),
                      ("sex|height_m|mass_kg\nF|1.6|60\n", "'\\|'")):
        path.write_text(text)
        with pytest.raises(hipjax.InputError, match=f"looks separated by {sep}"):
            io.read_table(path)
    # a one-column file without any of them reads as one column (predict then
    # names the missing ones)
    path.write_text("sex\nF\n")
    assert list(io.read_table(path).columns) == ["sex"]


def test_unwritable_output_is_refused_before_the_run(tmp_path):
    from hipjax import cli

    blocker = tmp_path / "a_file"
    blocker.write_text("")
    # a folder cannot be made under a file: refused at once, exit 2, nothing written
    code = cli.main(["predict", "--sex", "F", "--height-m", "1.6", "--mass-kg", "60",
                     "--output", str(blocker / "out.csv")])
    assert code == 2
    assert list(tmp_path.iterdir()) == [blocker]
    # a path that ends with a separator names a folder, even one not made yet:
    # refused (Path() would drop the "/" and write a file of that name)
    for flag in ("--output", "--curves", "--plot"):
        code = cli.main(["predict", "--sex", "F", "--height-m", "1.6", "--mass-kg", "60",
                         flag, str(tmp_path / "results") + "/"])
        assert code == 2
        assert list(tmp_path.iterdir()) == [blocker]


def test_extra_columns_pass_through_with_a_warning():
    f = one().assign(participant=["P07"], shoe_size=[42])
    with pytest.warns(UserWarning, match=r"\['participant', 'shoe_size'\] are not hipjax"):
        out = hipjax.predict(f)
    assert out.participant[0] == "P07" and out.shoe_size[0] == 42
    # a summary (sensitivity's long table) does not carry them, and says so
    from hipjax import sensitivity

    with pytest.warns(UserWarning, match=r"\['participant', 'shoe_size'\] are not hipjax "
                                         r"inputs; they are ignored"):
        table = sensitivity.local(f)
    assert "participant" not in table
    # a study names its frame as its caller does (the command: the file)
    from hipjax import population

    with pytest.warns(UserWarning, match=r"my_cohort.csv: column\(s\) \['participant', "):
        population.peaks_by_floor(f, ["rigid"], progress=False, source="my_cohort.csv")


def test_a_column_the_tissue_law_does_not_use_is_refused():
    # the power law has no stages: a third-stage factor gave the same peak
    # for any value
    with pytest.raises(hipjax.InputError, match=r"row 1, column 'third_stage_factor'.*power "
                                                r"law has no stages"):
        hipjax.predict(one(third_stage_factor=5.0), spring_law="power")
    from hipjax import sensitivity

    with pytest.raises(hipjax.InputError, match="third_stage_factor"):
        sensitivity.local(one(third_stage_factor=5.0), spring_law="power")


def test_an_accepted_tiny_effective_mass_runs_and_is_flagged():
    # 1e-30 kg is inside (0, 300]: its end time, far below one step, gave
    # zero steps and an error about n_steps; it runs now, flagged.
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        out = hipjax.predict(one(fall="given", velocity_m_s=3.0, effective_mass_kg=1e-30))
    assert "fast mode not resolved" in out.warnings.iloc[0]


def test_an_effective_mass_above_the_body_s_is_flagged():
    # A share of the body's mass cannot exceed it; given (in g, or another
    # body's), it runs as given and says so.
    out = hipjax.predict([{"sex": "F", "height_m": 1.62, "mass_kg": 60.0, "fall": "given",
                           "velocity_m_s": 3.0, "effective_mass_kg": 300.0},
                          {"sex": "F", "height_m": 1.62, "mass_kg": 60.0, "fall": "given",
                           "velocity_m_s": 3.0, "effective_mass_kg": 30.0}])
    assert "effective mass 300 kg exceeds the body mass 60 kg" in out.warnings[0]
    assert "effective mass" not in out.warnings[1]


def test_a_measured_peak_far_past_any_hip_s_is_refused_by_the_fit():
    from fitting import experiments

    frame = pd.DataFrame({"sex": ["F"], "height_m": [1.62], "mass_kg": [60.0],
                          "fall": ["pointmass"], "drop_height_m": [0.05],
                          "value": [1e12], "source": ["x"], "location": ["x"], "doi": ["x"],
                          "obtained": ["assumed"]})
    with pytest.raises(hipjax.InputError, match=r"row 1, column 'value': a peak_force of "
                       r"1e\+12 N is above the 50-100000 N a measurement of it can "
                       r"take: is it in N, and is the number right\?"):
        # (not "in N (not kN)?": a force in kN is too small, not too large)
        experiments.read(frame)
    assert len(experiments.read(frame.assign(value=1500.0))) == 1
    # A value in other units is refused with the unit it should be in: a
    # force in kN (1.15 was fitted to 47,800 % off, "converged"), a pelvis
    # release stiffness in kN/m, a time in ms, a thickness in mm.
    for quantity, value, unit in (("peak_force", 1.15, "in N \\(not kN\\)"),
                                  ("secant_stiffness", 35.0, "in N/m \\(not kN/m\\)"),
                                  # (150 and 200 kN/m were fitted as N/m, "converged")
                                  ("secant_stiffness", 200.0, "in N/m \\(not kN/m\\)"),
                                  ("time_to_peak", 25.0, "in s \\(not ms\\)"),
                                  ("soft_tissue_thickness", 40.0, "in m \\(not mm\\)")):
        with pytest.raises(hipjax.InputError, match=unit):
            experiments.read(frame.assign(quantity=quantity, value=value))
    # ... and a range's ends too
    with pytest.raises(hipjax.InputError, match="column 'target_low_N': .*in N"):
        experiments.read(frame.drop(columns="value").assign(target_low_N=1.0,
                                                            target_high_N=1500.0))
    # an attenuation as a fraction reads as a tiny percentage: warned
    att = frame.assign(quantity="attenuation", value=0.15, floor="soft",
                       reference_floor="rigid")
    with pytest.warns(UserWarning, match="every attenuation is below 1 %"):
        experiments.read(att)


def test_a_measurements_row_says_one_thing():
    from fitting import experiments

    frame = pd.DataFrame({"sex": ["F"], "height_m": [1.62], "mass_kg": [60.0],
                          "fall": ["pointmass"], "drop_height_m": [0.05], "value": [1200.0],
                          "source": ["x"], "location": ["x"], "doi": ["x"],
                          "obtained": ["assumed"]})
    # sex F with male_fraction 1 was fitted as a man, with no word
    with pytest.raises(hipjax.InputError, match="sex F but male_fraction 1"):
        experiments.read(frame.assign(male_fraction=1.0))
    assert experiments.read(frame.assign(male_fraction=0.0)).male_fraction[0] == 0
    # a value beside a range dropped the range, with no word
    with pytest.raises(hipjax.InputError, match="a measured value and a range"):
        experiments.read(frame.assign(target_low_N=1000.0, target_high_N=1400.0))


def test_a_parameter_set_made_in_python_is_checked_as_a_whole():
    # with_values paired names and values with zip (a missing value dropped a
    # name without a word), read a single name letter by letter, and predict
    # ran a spring whose stages were out of order (threshold_1 0.9 over
    # threshold_2 0.1: 3981 N; stage2_factor 5 over stage3_factor 1: 4142 N).
    ps = hipjax.load_parameter_set("lau2022")
    with pytest.raises(ValueError, match="2 name\\(s\\) for 1 value\\(s\\)"):
        _params.with_values(ps, ["stiffness_exponent_F", "stiffness_exponent_M"], [1.0])
    one = _params.with_values(ps, "stiffness_exponent_F", -1.3)
    assert float(one.stiffness_exponent[0]) == -1.3
    for names, values, words in (
            (["threshold_1", "threshold_2"], [0.9, 0.1],
             "threshold_1 = 0.9 must be below threshold_2 = 0.1"),
            (["stage2_factor", "stage3_factor"], [5.0, 1.0],
             "stage2_factor = 5 must be at most stage3_factor = 1")):
        with pytest.raises(hipjax.InputError, match=words):
            hipjax.predict(one_row(), parameter_set=_params.with_values(ps, names, values))


def one_row():
    return pd.DataFrame({"sex": ["F"], "height_m": [1.62], "mass_kg": [60.0]})


def test_predict_s_options_take_numpy_s_dtypes_and_refuse_a_field_list():
    # dtype=np.float32 was refused ("dtype '<class 'numpy.float32'>' ..."), and
    # gradients="velocity_m_s" read as True, every d_peak_d_* column
    a = hipjax.predict(one_row(), dtype=np.float32)
    b = hipjax.predict(one_row(), dtype="float32")
    pd.testing.assert_frame_equal(a, b)
    # ... and a custom pad's float32 caveat comes with either spelling (the
    # type lost it: the check compared with the string)
    pad = one_row().assign(protector="custom", protector_thickness_m=0.015,
                           protector_stiffness_N_per_m=2e5)
    for dtype in (np.float32, "float32"):
        assert "float32 with a custom protector: the peak may be off by up to 0.5 %" in \
            hipjax.predict(pad, dtype=dtype).warnings[0]
    for bad in ("velocity_m_s", ["velocity_m_s"]):
        with pytest.raises(ValueError, match="must be True or False"):
            hipjax.predict(one_row(), gradients=bad)
