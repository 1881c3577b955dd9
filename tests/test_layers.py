"""The layering: hipjax never imports fitting (the command line reaches it
through an entry point), and the SciPy reference imports nothing of hipjax."""

import ast
from importlib import metadata
from pathlib import Path

import pytest

from hipjax import cli

ROOT = Path(__file__).resolve().parent.parent


def imported_modules(path):
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            yield from (a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0:
            yield node.module


def test_hipjax_never_imports_fitting_by_name():
    found = {(p.name, m) for p in (ROOT / "hipjax").glob("*.py")
             for m in imported_modules(p) if m == "fitting" or m.startswith("fitting.")}
    assert not found


def test_the_reference_is_written_without_hipjax():
    modules = set(imported_modules(ROOT / "hipjax" / "reference.py"))
    assert not {m for m in modules if m.split(".")[0] == "hipjax"}, modules


def subcommands(parser):
    action = next(a for a in parser._actions if a.dest == "command")
    return set(action.choices)


def test_fit_is_registered_through_the_entry_point(monkeypatch, capsys):
    entries = metadata.entry_points(group=cli.COMMANDS_GROUP)
    assert {e.name: e.value for e in entries}["fit"] == "fitting.cli.command:add_command"
    assert "fit" in subcommands(cli.build_parser())
    # Without the entry point there is no fit: nothing else adds it.
    monkeypatch.setattr(metadata, "entry_points", lambda group: [])
    assert "fit" not in subcommands(cli.build_parser())
    assert "predict" in subcommands(cli.build_parser())


def test_a_broken_command_plugin_is_reported_and_the_rest_run(monkeypatch, capsys):
    broken = metadata.EntryPoint("broken", "no_such_module_xyz:add", cli.COMMANDS_GROUP)
    monkeypatch.setattr(metadata, "entry_points", lambda group: [broken])
    parser = cli.build_parser()
    assert "command 'broken' (no_such_module_xyz:add) did not load" in capsys.readouterr().err
    args = parser.parse_args(["predict", "--sex", "F", "--height-m", "1.7", "--mass-kg", "60"])
    assert args.command == "predict"
    with pytest.raises(SystemExit):
        parser.parse_args(["broken"])


def _names(path):
    """Modules an import statement names, with `from X import y` also as X.y."""
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            yield from (a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            yield node.module
            yield from (f"{node.module}.{a.name}" for a in node.names)


def test_the_fitting_library_imports_neither_its_command_line_nor_its_jobs():
    # A job module imported by the library (or the command line) breaks it.
    found = {(p.name, m) for p in (ROOT / "fitting").glob("*.py") for m in _names(p)
             if m.startswith(("fitting.cli", "fitting.jobs"))}
    found |= {(p.name, m) for p in (ROOT / "fitting" / "cli").glob("*.py") for m in _names(p)
              if m.startswith("fitting.jobs")}
    # The notebooks are users: they import the library, never a job.
    import json

    for nb in (ROOT / "notebooks").glob("*.ipynb"):
        for cell in json.loads(nb.read_text())["cells"]:
            if cell["cell_type"] == "code":
                text = "".join(cell["source"])
                found |= {(nb.name, line) for line in text.splitlines()
                          if "import" in line and "fitting.jobs" in line}
    assert not found


def test_every_data_job_runs_through_the_one_entry(capsys):
    import importlib

    from fitting import jobs

    for name, module in jobs.JOBS.items():
        assert callable(importlib.import_module(module).main), name
        assert f"\n{name} " in jobs.__doc__, name
    assert jobs.main(["no-such-job"]) == 2
    assert "unknown job 'no-such-job'" in capsys.readouterr().err
    # No module but the entry runs as a script.
    scripts = [p for p in (ROOT / "fitting").rglob("*.py") if p.name != "__main__.py"
               and any(line.startswith("if __name__ ==") for line in p.read_text().splitlines())]
    assert not scripts


def test_compare_without_finished_models_says_so(tmp_path, capsys):
    from fitting import jobs

    assert jobs.main(["compare", "--work", str(tmp_path), "--report"]) == 2
    assert "no finished model" in capsys.readouterr().err


def test_a_partial_comparison_keeps_the_earlier_rows_of_models_it_did_not_run(tmp_path):
    # A rerun of some models replaces their rows; the others stay, marked
    # with the run they were compared in, and none of them is recommended
    # where this run ships its own choice.
    import pandas as pd

    from fitting.jobs import compare

    pd.DataFrame({"model": ["a", "b", "c"], "elpd_loo": [-1.0, -2.0, -3.0],
                  "recommended": [True, False, False], "run": ["old", "old", "old"],
                  "source": "s", "note": "n"}).to_csv(tmp_path / "model_comparison.csv",
                                                       index=False)
    pd.DataFrame({"target_id": ["t1", "t2", "t1"], "model": ["a", "b", "c"]}).to_csv(
        tmp_path / "model_comparison_validation.csv", index=False)
    table = pd.DataFrame({"model": ["b", "d"], "elpd_loo": [-0.5, -4.0],
                          "recommended": [True, False], "run": "new"})
    val = pd.DataFrame({"target_id": ["t1", "t1"], "model": ["b", "d"], "run": "new"})
    kept, kept_val = compare._with_earlier(table, val, tmp_path)
    assert list(kept["model"]) == ["b", "d", "a", "c"]
    assert list(kept["run"]) == ["new", "new", "old", "old"]
    assert list(kept["recommended"]) == [True, False, False, False]
    assert float(kept.set_index("model").loc["b", "elpd_loo"]) == -0.5
    assert sorted(kept_val["model"]) == ["a", "b", "c", "d"]
    assert set(kept_val.loc[kept_val["model"] == "a", "run"]) == {"old"}
    # The kept rows keep the notes that name the commands that made them.
    assert list(kept["note"].iloc[2:]) == ["n", "n"]
    # A run that ships nothing (--no-ship) leaves the shipped set's row recommended.
    kept, _ = compare._with_earlier(table, val, tmp_path, ships=False)
    assert list(kept["recommended"]) == [False, False, True, False]


def test_the_comparison_recommends_a_converged_model_and_prefers_the_simpler_within_2_se():
    import pandas as pd

    from fitting.jobs import compare

    table = pd.DataFrame({"model": ["a", "b", "c"], "rank": [0, 1, 2],
                          "elpd_loo": [-4.0, -7.0, -9.0], "elpd_diff": [0.0, 3.0, 5.0],
                          "elpd_diff_se": [0.0, 2.0, 2.0], "parameters": [10, 9, 5],
                          "max_r_hat": [1.01, 1.01, 1.01]})
    assert compare.recommended(table) == "b"   # within 2 SE of a, simpler; c is not
    table["elpd_diff_se"] = [0.0, 1.0, 1.0]
    assert compare.recommended(table) == "a"   # nothing simpler within 2 SE
    table["max_r_hat"] = [1.6, 1.01, 1.01]
    table["elpd_diff_se"] = [0.0, 1.0, 0.5]
    assert compare.recommended(table) == "b"   # a's chains disagree; c is 2 below b
    # Against b, the first converged model, c's difference has its own standard
    # error (1.2, from az.compare over b and c): within 2 of it, and simpler.
    table["elpd_diff_se_converged"] = [float("nan"), 0.0, 1.2]
    assert compare.recommended(table) == "c"


def test_a_row_sampled_by_an_earlier_command_names_it():
    from fitting.jobs import compare

    run = "python -m fitting.jobs compare --models a b --no-ship"
    earlier = "python -m fitting.jobs compare --models a --dense-mass --no-ship"
    assert compare.notes(run, [earlier, run, "", float("nan")]) == [
        f"fitted: {run}; sampled by: {earlier}", f"fitted: {run}", f"fitted: {run}",
        f"fitted: {run}"]


def test_also_ship_writes_a_second_set_beside_the_recommended_one(tmp_path, capsys):
    # --also-ship MODEL=SET: refused before any work where MODEL is unknown or
    # unfinished, SET is the recommended set's or another job's, or --no-ship
    # is given; else the model's set is written next to hipjax-calibrated,
    # whose rows stay as they were.
    import shutil

    import arviz as az
    import numpy as np
    import pandas as pd

    from hipjax import data
    from fitting import bayes
    from fitting.jobs import compare

    for name in ("parameters.csv", "parameter_sets.csv", "damping_recovered.csv"):
        shutil.copy(data.data_dir() / name, tmp_path / name)
    for pair, words in (("nope=x", "MODEL one of"), ("series=hipjax-calibrated", "new name"),
                        ("series=lau2022", "new name"), ("series=Bad_Name", "new name")):
        with pytest.raises(ValueError, match=words):
            compare._also_ship([pair], tmp_path)
    with pytest.raises(ValueError, match="--no-ship"):
        compare._also_ship(["series=x"], tmp_path, no_ship=True)
    work = tmp_path / "work"
    assert compare.main(["--data", str(tmp_path), "--work", str(work), "--models", "series",
                         "--also-ship", "power=p"]) == 2
    assert "power has not finished" in capsys.readouterr().err and not work.exists()
    # A finished series+hunt_crossley of 8 draws, shipped as "hc-test".
    cal = bayes.prepare(data.load_calibration_targets(), law="series", contact="hunt_crossley")
    rng = np.random.default_rng(0)
    theta = 0.1 * rng.standard_normal((8, len(cal.names)))
    folder = work / "series+hunt_crossley"
    folder.mkdir(parents=True)
    np.savez(folder / "draws.npz", theta=theta, names=np.array(cal.names),
             sigma_model=np.full(8, 0.2), tau=np.full(8, 0.2))
    az.from_dict({n: theta[None, :, i] for i, n in enumerate(cal.names)}).to_netcdf(
        folder / "posterior.nc")
    before = pd.read_csv(tmp_path / "parameters.csv", dtype=str, keep_default_na=False)
    compare.ship(data.load_calibration_targets(), work, "series+hunt_crossley", tmp_path,
                 None, "hc-test")
    after = pd.read_csv(tmp_path / "parameters.csv", dtype=str, keep_default_na=False)
    pd.testing.assert_frame_equal(after[after.parameter_set != "hc-test"].reset_index(drop=True),
                                  before[before.parameter_set != "hc-test"].reset_index(drop=True))
    mine = after[after.parameter_set == "hc-test"].set_index(["name", "sex"])["value"]
    k_s = float(data.load_parameters().query("parameter_set == 'lau2022' and "
                                             "name == 'skeletal_stiffness_kN_per_m'").value.iloc[0])
    at = dict(zip(cal.names, np.median(theta, axis=0)))
    assert np.isclose(float(mine["skeletal_stiffness_kN_per_m", ""]),
                      k_s * np.exp(at["log_ks"]), rtol=1e-5)
    sets = pd.read_csv(tmp_path / "parameter_sets.csv", dtype=str, keep_default_na=False)
    row = sets.set_index("parameter_set").loc["hc-test"]
    assert (row.spring_law, row.contact) == ("series", "hunt_crossley")
    assert "not the recommended model" in row.description
    assert "hipjax-calibrated" in set(sets.parameter_set)
    assert (tmp_path / "damping_hc-test.csv").exists()
    assert len(pd.read_csv(tmp_path / "posterior_hc-test.csv", comment="#")) == 8
