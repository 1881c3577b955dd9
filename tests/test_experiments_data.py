"""data/experiments.csv: published hip-impact experiment measurements, each with its quote."""

import csv

import numpy as np
import pytest

import hipjax
from hipjax import data


def test_packaged_table_loads_with_provenance():
    table = data.load_experiments()
    assert len(table) > 0
    assert table.row_id.is_unique
    assert table.source.str.strip().ne("").all()
    assert table.quote.str.strip().ne("").all()
    assert table.url.str.strip().ne("").all()
    assert table.quantity.isin(data.EXPERIMENT_QUANTITIES).all()
    assert table.protocol.isin(data.EXPERIMENT_PROTOCOLS).all()
    assert table.sex.isin(data.EXPERIMENT_SEXES).all()
    assert table.obtained.isin(data.OBTAINED).all()
    has_value = table[["value_mean", "value_low", "value_high"]].notna().any(axis=1)
    assert has_value.all()


def test_every_number_is_in_its_quote():
    # The value columns are copied, not computed: each must appear in the row's quote
    # as printed (e.g. "9.10" stays "9.10"); negative range ends may be printed "-12".
    for row in csv.DictReader((data.data_dir() / "experiments.csv").open(encoding="utf-8")):
        for column in ("value_mean", "value_sd", "value_low", "value_high"):
            text = row[column]
            if text:
                assert text in row["quote"], (row["row_id"], column, text)


def test_spot_values():
    t = data.load_experiments().set_index("row_id")
    assert t.loc["choi2023_ksec_introt", "value_mean"] == 35.6
    assert t.loc["choi2015_v_pelvis", "value_sd"] == 0.63
    assert t.loc["bhan2013_att_lowbmi_m", "n"] == 7
    assert np.isnan(t.loc["groen2010a_side_stand_mattress", "value_mean"])
    assert t.loc["groen2010a_side_stand_mattress", "value_high"] == 2012


def _broken_copy(tmp_path, edit):
    path = tmp_path / "experiments.csv"
    with (data.data_dir() / "experiments.csv").open(encoding="utf-8", newline="") as f:
        rows = list(csv.DictReader(f))
        columns = list(rows[0].keys())
    edit(rows)
    with path.open("w", encoding="utf-8", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=columns)
        writer.writeheader()
        writer.writerows(rows)
    return path


def _refused(path, row, column):
    with pytest.raises(hipjax.InputError) as err:
        data.load_experiments(path)
    message = str(err.value)
    assert "experiments.csv" in message
    assert f"row {row}" in message and f"'{column}'" in message
    return message


def test_duplicate_row_id_is_refused(tmp_path):
    def edit(rows):
        rows[2]["row_id"] = rows[0]["row_id"]
    _refused(_broken_copy(tmp_path, edit), row=3, column="row_id")


def test_unknown_quantity_is_refused(tmp_path):
    def edit(rows):
        rows[4]["quantity"] = "peak_forse"
    assert "peak_forse" in _refused(_broken_copy(tmp_path, edit), row=5, column="quantity")


def test_unknown_protocol_and_sex_are_refused(tmp_path):
    def protocol(rows):
        rows[1]["protocol"] = "trampoline"
    _refused(_broken_copy(tmp_path, protocol), row=2, column="protocol")

    def sex(rows):
        rows[1]["sex"] = "both"
    _refused(_broken_copy(tmp_path, sex), row=2, column="sex")


def test_missing_value_is_refused(tmp_path):
    def edit(rows):
        for column in ("value_mean", "value_sd", "value_low", "value_high"):
            rows[6][column] = ""
    _refused(_broken_copy(tmp_path, edit), row=7, column="value_mean")


def test_missing_quote_is_refused(tmp_path):
    def edit(rows):
        rows[0]["quote"] = "  "
    _refused(_broken_copy(tmp_path, edit), row=1, column="quote")


def test_missing_location_is_refused(tmp_path):
    # three rows had no location in their source (the abstract, as their neighbours)
    def edit(rows):
        rows[2]["location"] = ""
    _refused(_broken_copy(tmp_path, edit), row=3, column="location")


def test_non_number_is_refused(tmp_path):
    def edit(rows):
        rows[3]["value_mean"] = "about 900"
    _refused(_broken_copy(tmp_path, edit), row=4, column="value_mean")


def test_the_columns_job_prints_the_table_docs_experiments_shows(capsys):
    """`python -m fitting.jobs columns` prints the experiment format's columns
    (it printed nothing without --docs), and docs/experiments.md carries the
    same table, so the doc cannot drift from fitting.experiments.COLUMNS."""
    from pathlib import Path

    from fitting import jobs

    assert jobs.main(["columns"]) == 0
    printed = capsys.readouterr().out
    assert printed.startswith("| column | unit | required | default | meaning |")
    doc = (Path(__file__).resolve().parents[1] / "docs" / "experiments.md").read_text()
    assert printed.strip() in doc


def test_a_protocol_its_fall_contradicts_is_warned_of():
    # protocol standing_fall with fall pointmass ran as the pointmass drop
    # without a word (the fall is what is simulated)
    import warnings

    import pandas as pd
    import pytest

    from fitting import experiments

    rows = pd.DataFrame({"target_id": ["a", "b"], "study": "x", "sex": "F", "height_m": 1.6,
                         "mass_kg": 60.0, "fall": ["pointmass", "jackknife"],
                         "drop_height_m": [0.05, None], "protocol": "standing_fall",
                         "floor": "rigid", "quantity": "peak_force", "value": 1200.0,
                         "sd": 100.0, "source": "s", "location": "l", "doi": "d",
                         "obtained": "reported"})
    with pytest.warns(UserWarning, match=r"row\(s\) \[1\]: protocol 'standing_fall' with "
                                         r"fall 'pointmass'"):
        experiments.read(rows)
    # the shipped targets (Fleps et al.'s rig as Lau et al.'s jack-knife) say nothing
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        experiments.read(pd.read_csv(experiments.__file__.rsplit("/", 2)[0]
                                     + "/data/calibration_targets.csv"))
