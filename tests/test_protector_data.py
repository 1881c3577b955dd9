"""data/protectors.csv and data/femoral_strength.csv: quoted provenance, checked loaders."""

import csv

import numpy as np
import pytest

from hipjax import data
from hipjax.errors import InputError

VALUES = ("value_mean", "value_sd", "value_low", "value_high")
LOADERS = {"protectors.csv": data.load_protectors,
           "femoral_strength.csv": data.load_femoral_strength}


@pytest.mark.parametrize("name", sorted(LOADERS))
def test_packaged_table_is_quoted_and_valid(name):
    table = LOADERS[name]()
    assert len(table) > 0
    assert table.row_id.is_unique
    assert table.quote.str.strip().ne("").all()
    assert table.source.str.strip().ne("").all()
    assert table.obtained.isin(data.OBTAINED).all()
    # Every value printed in a row is in the text quoted for it.
    for row in table.itertuples():
        for column in VALUES:
            value = getattr(row, column)
            if not np.isnan(value):
                assert f"{value:g}" in row.quote, (row.row_id, column, value)


def test_protector_categories_and_spot_values():
    table = data.load_protectors()
    assert table.protector_type.isin(data.PROTECTOR_TYPES).all()
    assert table.quantity.isin(data.PROTECTOR_QUANTITIES).all()
    by_id = table.set_index("row_id")
    assert by_id.loc["laing2008-soft-avg", "value_mean"] == 27
    assert by_id.loc["laing2008-classic-4ms", "impact_velocity_m_s"] == 4
    assert by_id.loc["robinovitch2009-velocity", "value_mean"] == 3.4
    assert (by_id.loc["robinovitch2009-pelvic-stiffness", ["value_low", "value_high"]]
            .tolist() == [39, 55])
    attenuation = table[table.quantity == "attenuation"]
    assert attenuation[list(VALUES)].stack().dropna().between(0, 100).all()


def test_femoral_categories_and_spot_values():
    table = data.load_femoral_strength()
    assert table.quantity.isin(data.FEMORAL_QUANTITIES).all()
    assert table.sex.isin(data.FEMORAL_SEXES).all()
    loads = table[table.quantity == "failure_load"]
    assert len(loads) >= 3 and (loads.unit == "N").all()
    assert loads.value_mean.between(1000, 10000).all()


def _rows(name):
    with open(data.data_dir() / name, newline="", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


def _write(path, rows):
    with open(path, "w", newline="", encoding="utf-8") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    return path


def _broken(name, row, column, value):
    rows = _rows(name)
    rows[row - 1][column] = value
    return rows


CASES = [
    ("protectors.csv", 2, "quote", "  ", "quote"),
    ("protectors.csv", 3, "quantity", "efficacy", "quantity"),
    ("protectors.csv", 1, "protector_type", "foam", "protector_type"),
    ("protectors.csv", 2, "value_mean", "", "value_mean"),
    ("protectors.csv", 4, "obtained", "guessed", "obtained"),
    ("protectors.csv", 5, "impact_velocity_m_s", "fast", "impact_velocity_m_s"),
    ("femoral_strength.csv", 1, "quote", "", "quote"),
    ("femoral_strength.csv", 2, "quantity", "strength", "quantity"),
    ("femoral_strength.csv", 3, "sex", "female", "sex"),
    ("femoral_strength.csv", 3, "value_mean", "", "value_mean"),
]


@pytest.mark.parametrize("name,row,column,value,blamed", CASES)
def test_loaders_refuse_broken_copies(tmp_path, name, row, column, value, blamed):
    rows = _broken(name, row, column, value)
    if column == "value_mean":          # no value at all on that row
        for other in VALUES:
            rows[row - 1][other] = ""
    path = _write(tmp_path / name, rows)
    with pytest.raises(InputError) as err:
        LOADERS[name](path)
    assert err.value.row == row and err.value.column == blamed
    assert str(path) in str(err.value)


@pytest.mark.parametrize("name", sorted(LOADERS))
def test_loaders_refuse_repeated_row_id(tmp_path, name):
    rows = _rows(name)
    rows[1]["row_id"] = rows[0]["row_id"]
    with pytest.raises(InputError) as err:
        LOADERS[name](_write(tmp_path / name, rows))
    assert err.value.row == 2 and err.value.column == "row_id"


@pytest.mark.parametrize("name", sorted(LOADERS))
def test_loaders_refuse_missing_quote_column(tmp_path, name):
    rows = [{k: v for k, v in r.items() if k != "quote"} for r in _rows(name)]
    with pytest.raises(InputError, match="quote"):
        LOADERS[name](_write(tmp_path / name, rows))


def test_assumed_is_an_allowed_provenance(tmp_path):
    rows = _rows("protectors.csv")
    rows[0]["obtained"] = "assumed"
    rows[0]["assumption"] = "test: a value taken as given"
    assert data.load_protectors(_write(tmp_path / "p.csv", rows)).obtained.iloc[0] == "assumed"


def test_protector_models_catalogue_loads_and_is_checked(tmp_path):
    from hipjax import data, protector

    models = protector.catalogue()
    assert set(models) == {"Safehip Soft", "Safehip Classic", "Hipsaver"}
    for fields in models.values():
        assert set(fields) == set(data.PROTECTOR_PARAMETERS)
    table = data.load_protector_models()
    bad = table.copy()
    bad.loc[0, "parameter"] = "thicknes_m"
    path = tmp_path / "models.csv"
    bad.to_csv(path, index=False)
    with pytest.raises(InputError, match="thicknes_m"):
        data.load_protector_models(path)
    table.iloc[1:].to_csv(path, index=False)
    with pytest.raises(InputError, match="needs each of"):
        data.load_protector_models(path)


def test_shipped_protectors_reproduce_their_fit_table():
    # data/protector_fit.csv was made by `python -m fitting.jobs protectors`; its
    # planned_percent column is the shipped catalogue through the planned rig.
    # Rerunning it must give the same numbers (to the 0.05 pp the table's
    # rounding to 6 significant digits of the parameters allows), and they must
    # lie within the fit's in-sample residuals of the published attenuations
    # (largest 7.4 pp: the model's misfit, reported in docs/protectors.md).
    import numpy as np

    from hipjax import data, protector, rig
    from fitting.protectors import AVERAGE_VELOCITIES

    fit = data.load_protector_fit()
    models = protector.catalogue()
    rows, names, velocities = [], [], []
    for i, r in enumerate(fit.itertuples()):
        v = AVERAGE_VELOCITIES if np.isnan(r.velocity_m_s) else (r.velocity_m_s,)
        rows += [i] * len(v)
        names += [r.protector] * len(v)
        velocities += list(v)
    fields = {f: [models[name][f] for name in names] for f in data.PROTECTOR_PARAMETERS}
    pads = protector.make(np.ones(len(names), bool), **fields)
    att, _ = rig.test(pads, names, velocity_m_s=np.array(velocities))
    mean = att.attenuation_percent.groupby(np.array(rows)).mean()
    for i, r in enumerate(fit.itertuples()):
        assert mean[i] == pytest.approx(r.planned_percent, abs=0.05), r.row_id
        assert abs(mean[i] - r.attenuation_percent) < 8.0, r.row_id


def test_a_ranking_of_catalogue_pads_says_what_sets_them_apart():
    # rig and population ranked the three products to 0.1 % with no word that
    # they share every property but a fitted one. The reference is the data
    # files themselves, read here with pandas.
    from hipjax import protector

    models = data.load_protector_models()
    names = ["Safehip Soft", "Hipsaver"]
    wide = models[models.protector.isin(names)].pivot(index="parameter", columns="protector",
                                                      values="value")
    differ = sorted(wide.index[wide.nunique(axis=1) > 1])
    assert differ == ["load_share"]  # what the shipped fit frees per product
    fit = data.load_protector_fit()
    fit = fit[fit.protector.isin(names)]
    miss = (fit.held_out_percent - fit.attenuation_percent).abs().max()
    said = protector.ranking_caveat(["none", "hipsaver", "Safehip Soft"])
    assert said.startswith(f"the catalogue's pads {['Hipsaver', 'Safehip Soft']} differ only "
                           f"in {differ}")
    assert f"misses a measured attenuation by up to {miss:.1f} points" in said
    assert protector.ranking_caveat(["Hipsaver", "none"]) is None
    assert protector.ranking_caveat(["Hipsaver", "HIPSAVER"]) is None
