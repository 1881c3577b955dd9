"""The hipjax command: exit codes, outputs, and no half-written files."""

import json
import os
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

import hipjax
from hipjax import cli, runner, population
from hipjax.commands import predict as predict_command

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def run(*args):
    return subprocess.run([sys.executable, "-m", "hipjax.cli", *args], capture_output=True,
                          text=True, timeout=300)


def call(capsys, *args):
    """cli.main in this process (its compilations shared with the other tests
    here): (exit code, stdout, stderr). `run` keeps the `python -m` entry tested."""
    capsys.readouterr()
    code = cli.main(list(args))
    out, err = capsys.readouterr()
    return code, out, err


def test_a_custom_protector_from_the_flags_is_the_one_its_columns_give(capsys):
    # One subject with a custom pad from predict's --protector-* flags: the
    # JSON record equals hipjax.predict of the frame with those columns
    # (padded peaks: SciPy-checked in test_protector.py), and the one-line
    # summary shows the pad's compression. sensitivity takes the same flags.
    pad = {"protector_thickness_m": 0.015, "protector_stiffness_N_per_m": 4e5,
           "protector_plateau_force_N": 2000.0, "protector_load_share": 0.3}
    flags = [arg for column, value in pad.items()
             for arg in ("--" + column.replace("_", "-"), str(value))]
    subject = ["--sex", "F", "--height-m", "1.62", "--mass-kg", "60"]
    code, out, err = call(capsys, "predict", *subject, "--protector", "custom", *flags,
                          "--json")
    assert code == 0, err
    got = json.loads(out)[0]
    ref = hipjax.predict(pd.DataFrame([{"sex": "F", "height_m": 1.62, "mass_kg": 60.0,
                                        "protector": "custom", **pad}])).iloc[0]
    assert got["protector"] == "custom"
    for column in ("peak_force_N", "max_protector_compression_m", "time_to_peak_s"):
        # --json writes 10 decimals (pandas' to_json): 5e-11 of rounding.
        assert got[column] == pytest.approx(ref[column], rel=1e-12, abs=1e-10), column
    bare = hipjax.predict(pd.DataFrame([{"sex": "F", "height_m": 1.62, "mass_kg": 60.0}]))
    assert got["peak_force_N"] < 0.95 * bare.peak_force_N[0]
    code, out, err = call(capsys, "predict", *subject, "--protector", "custom", *flags)
    assert code == 0 and f"pad compression: {ref.max_protector_compression_m * 1e3:.2f} mm" in out
    # the other commands' spelling, --pad-*, is the same flag
    pad_flags = [arg.replace("--protector-", "--pad-") for arg in flags]
    assert pad_flags != flags
    code, out, err = call(capsys, "predict", *subject, "--protector", "custom", *pad_flags,
                          "--json")
    assert code == 0, err
    assert json.loads(out)[0]["peak_force_N"] == got["peak_force_N"]
    code, out, err = call(capsys, "predict", *subject, *flags)
    assert code == 2 and "used only by protector=custom" in err
    code, out, err = call(capsys, "sensitivity", *subject, "--protector", "custom", *flags,
                          "--json")
    assert code == 0, err
    assert {"protector_thickness_m", "protector_plateau_force_N"} <= {
        r["quantity"] for r in json.loads(out)}


def test_sobol_runs_every_sample_on_the_custom_floor_its_flags_give(capsys):
    # The fixed floor flags reach every sample: the command's indices equal
    # those of sobol.peak_force_indices with the same floor columns (and the
    # same seed), and the floor changes them.
    from hipjax import sobol

    dist = {"velocity_m_s": ("uniform", 2.0, 4.0), "mass_kg": ("uniform", 50.0, 90.0)}
    vary = ["--vary", "velocity_m_s=uniform:2,4", "--vary", "mass_kg=uniform:50,90"]
    code, out, err = call(capsys, "sobol", *vary, "--floor", "custom",
                          "--floor-stiffness-N-per-m", "6e4", "--floor-thickness-m", "0.05",
                          "--floor-damping-ratio", "0.3", "--base-samples", "32", "--json")
    assert code == 0, err
    got = pd.DataFrame(json.loads(out))
    base = {"sex": "F", "height_m": 1.65, "fall": "jackknife", "protector": "none"}
    ref = sobol.peak_force_indices({**base, "floor": "custom", "floor_stiffness_N_per_m": 6e4,
                                    "floor_thickness_m": 0.05, "floor_damping_ratio": 0.3},
                                   dist, 32)
    rigid = sobol.peak_force_indices({**base, "floor": "rigid"}, dist, 32)
    # --json writes 10 decimals (pandas' to_json): 5e-11 of rounding.
    np.testing.assert_allclose(got.ST, ref.ST, rtol=0, atol=1e-10)
    np.testing.assert_allclose(got.S1, ref.S1, rtol=0, atol=1e-10)
    assert np.abs(got.ST - rigid.ST).max() > 1e-3


def test_predict_one_subject_json():
    r = run("predict", "--sex", "F", "--height-m", "1.70", "--mass-kg", "59.6", "--fall",
            "pointmass", "--drop-height-m", "0.05", "--floor", "soft", "--json")
    assert r.returncode == 0, r.stderr
    rec = json.loads(r.stdout)[0]
    assert rec["floor"] == "soft" and rec["peak_force_N"] > 0 and rec["peak_reached"]


def test_predict_batch_and_bad_row_leaves_no_file(tmp_path, capsys):
    good = pd.DataFrame({"sex": ["M", "F"], "height_m": [1.75, 1.62], "mass_kg": [80, 60],
                         "floor": ["rigid", "firm"]})
    src, out = tmp_path / "in.csv", tmp_path / "out.csv"
    good.to_csv(src, index=False)
    capsys.readouterr()
    assert cli.main(["predict", "--input", str(src), "--output", str(out), "--gradients",
                     "--json"]) == 0
    result = pd.read_csv(out)
    assert len(result) == 2 and "d_peak_d_velocity_m_s" in result
    # --json prints the table beside the file (it was ignored with --output)
    printed = pd.DataFrame(json.loads(capsys.readouterr().out))
    np.testing.assert_allclose(printed.peak_force_N, result.peak_force_N, rtol=1e-9)
    bad = good.copy()
    bad.loc[1, "mass_kg"] = -60
    bad.to_csv(src, index=False)
    out2 = tmp_path / "out2.csv"
    r = run("predict", "--input", str(src), "--output", str(out2))
    assert r.returncode == 2
    assert "row 2" in r.stderr and "mass_kg" in r.stderr
    assert not out2.exists()
    assert list(tmp_path.glob(".*tmp")) == []


def test_predict_writes_the_curves_of_the_run_the_table_reports(tmp_path, capsys,
                                                                monkeypatch):
    # Three subjects on three floors, one under a pad: the curves file is in
    # long format, every row of the input in it, from the table's own run.
    src = tmp_path / "in.csv"
    pd.DataFrame({"sex": ["M", "F", "F"], "height_m": [1.757, 1.616, 1.70],
                  "mass_kg": [88.8, 76.4, 59.6], "floor": ["rigid", "soft", "firm"],
                  "protector": ["", "", "Hipsaver"]}).to_csv(src, index=False)
    curves, out, png = tmp_path / "c.csv", tmp_path / "o.csv", tmp_path / "p.png"
    code, _, err = call(capsys, "predict", "--input", str(src), "--curves", str(curves),
                        "--output", str(out), "--plot", str(png))
    assert code == 0, err
    assert png.stat().st_size > 1000
    c, table = pd.read_csv(curves), pd.read_csv(out)
    # Recording the curves changes no number of the table (the results are
    # those of the first impact; the curve runs on past it).
    plain = tmp_path / "plain.csv"
    assert call(capsys, "predict", "--input", str(src), "--output", str(plain))[0] == 0
    pd.testing.assert_frame_equal(pd.read_csv(plain), table, check_exact=True)
    assert list(c.columns) == ["row", "time_s", "force_N", "compression_m",
                               "protector_compression_m", "hip_displacement_m",
                               "floor_displacement_m"]
    # rows counted from 1, as the warnings ("row 2: ...") and the plot count them
    assert sorted(c.row.unique()) == [1, 2, 3]
    c["row"] -= 1
    # The columns are what their names say: the tissue's compression is the
    # hip's displacement less the pad's compression and the floor's
    # (d_t = x_h - x_p, x_p = d_p + x_f), to rounding.
    np.testing.assert_allclose(c.compression_m, c.hip_displacement_m
                               - c.protector_compression_m - c.floor_displacement_m,
                               rtol=0, atol=1e-15)
    assert (c.protector_compression_m[c.row != 2] == 0).all()
    assert (c.protector_compression_m[c.row == 2] > 0).any()
    # the console table names each row's pad (a padded row looked like a bare one)
    code, printed, _ = call(capsys, "predict", "--input", str(src))
    rows = printed.splitlines()
    assert "protector" in rows[0].split() and "Hipsaver" in rows[3] and "none" in rows[1]
    # a plot of fewer rows than the table says so
    monkeypatch.setattr(predict_command, "PLOT_ROWS", 2)
    from hipjax import plots

    titles, real = [], plots.force_time
    monkeypatch.setattr(plots, "force_time", lambda curves, **kw: titles.append(kw["title"])
                        or real(curves, **kw))
    code, _, err = call(capsys, "predict", "--input", str(src), "--plot", str(png))
    assert code == 0 and f"wrote the curves of the first 2 of 3 rows (--curves writes all) " \
        f"to {png}" in err
    # ... and the figure too (stderr only, before)
    assert titles[0].endswith(", the first 2 of 3 rows")
    for r, g in c.groupby("row"):
        # One sample per step of the batch (finer rows strided to it).
        dt = g.time_s.iloc[1]
        assert np.allclose(np.diff(g.time_s), dt, rtol=1e-9) and dt == 5e-5
        # The curve's largest sample against the table's peak, the vertex of
        # the parabola through it and its neighbours. For a pulse like a half
        # sine of length 2 t_peak the sample lies at most half a step off the
        # vertex and below it by at most (pi dt / (2 t_peak))^2 / 8 relative:
        # 1.9e-6 for t_peak >= 20 ms (these peaks: 23-50 ms; measured up to
        # 1.5e-7), 3e-6 allowed. Its time is within one step of the peak's.
        i = g.force_N.idxmax()
        assert table.time_to_peak_s[r] > 0.02
        assert g.force_N[i] == pytest.approx(table.peak_force_N[r], rel=3e-6)
        assert g.force_N[i] <= table.peak_force_N[r] * (1 + 1e-12)
        assert abs(g.time_s[i] - table.time_to_peak_s[r]) <= dt
    # Past MAX_CURVE_ROWS the run is refused before it starts, and writes nothing.
    from hipjax.commands import predict

    big = tmp_path / "big.csv"
    pd.DataFrame({"sex": ["F"] * (predict.MAX_CURVE_ROWS + 1), "height_m": 1.6,
                  "mass_kg": 60.0}).to_csv(big, index=False)
    refused = tmp_path / "refused.csv"
    code, _, err = call(capsys, "predict", "--input", str(big), "--curves", str(refused))
    assert code == 2 and "--curves: 1,001 rows" in err and "at most 1,000" in err
    assert not refused.exists()
    code, _, err = call(capsys, "predict", "--input", str(src), "--curves", str(out),
                        "--output", str(out))
    assert code == 2 and "--output's file too" in err
    # More time points than MAX_CURVE_POINTS (here lowered to 1,000): refused
    # after the run, before any of its files is written.
    monkeypatch.setattr(predict, "MAX_CURVE_POINTS", 1000)
    late = [tmp_path / name for name in ("late_c.csv", "late_o.csv", "late.png")]
    code, _, err = call(capsys, "predict", "--input", str(src), "--curves", str(late[0]),
                        "--output", str(late[1]), "--plot", str(late[2]))
    assert code == 2 and "more than the 1,000 written at most" in err, err
    assert not any(path.exists() for path in late)


def test_malformed_csv(tmp_path):
    src = tmp_path / "bad.csv"
    src.write_text('sex,height_m,mass_kg\nM,1.7,70\nF,"1.6,60\n')
    r = run("predict", "--input", str(src))
    assert r.returncode == 2 and "bad.csv" in r.stderr


def test_missing_flags_say_which():
    r = run("predict", "--sex", "M")
    assert r.returncode == 2 and "--height-m" in r.stderr and "--mass-kg" in r.stderr


def test_parameter_set_flag_is_checked_first_and_case_insensitive(capsys):
    """An unknown --parameter-set is refused before any work, naming the flag
    and the sets there are; a set's name in capitals is that set."""
    for command in (["predict", "--sex", "F", "--height-m", "1.6", "--mass-kg", "60"],
                    ["population", "--subjects", "5"], ["floor-design"]):
        capsys.readouterr()
        assert cli.main([*command, "--parameter-set", "/tmp"]) == 2, command
        err = capsys.readouterr().err
        assert "--parameter-set: unknown parameter set '/tmp'" in err and "lau2022" in err
    args = cli.build_parser().parse_args(["population", "--parameter-set", "HIPJAX-Calibrated"])
    cli._check_parameter_set(args)
    assert args.parameter_set == "hipjax-calibrated"


@pytest.mark.parametrize("argv", [["predict", "--help"], ["fit", "--help"],
                                  ["reproduce", "--help"]])
def test_help(argv):
    with pytest.raises(SystemExit) as e:
        cli.main(argv)
    assert e.value.code == 0


def test_simulator_never_imports_fitting():
    code = ("import sys, hipjax, hipjax.reproduce, hipjax.plots, hipjax.io, hipjax.rig, "
            "hipjax.population, hipjax.risk, hipjax.stack; "
            "print(any(m == 'fitting' or m.startswith('fitting.') for m in sys.modules))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.stdout.strip() == "False", r.stderr


def test_study_commands(tmp_path, capsys):
    """sensitivity, sobol and population through cli.main, in this process."""
    subjects = tmp_path / "s.csv"
    pd.DataFrame({"sex": ["M", "F"], "height_m": [1.757, 1.616], "mass_kg": [88.8, 76.4],
                  "floor": ["rigid", "soft"]}).to_csv(subjects, index=False)
    code, out, err = call(capsys, "sensitivity", "--input", str(subjects), "--output",
                          str(tmp_path / "e.csv"), "--plot", str(tmp_path / "tornado.png"))
    assert code == 0, err
    assert "velocity_m_s" in out and (tmp_path / "tornado.png").stat().st_size > 10_000
    assert out.startswith("mean elasticity d ln F / d ln p over 2 subject(s) (")
    # One subject by predict's flags: the CSV's first row gives the same
    # elasticities (the same subject through the same run, to rounding).
    code, out, err = call(capsys, "sensitivity", "--sex", "M", "--height-m", "1.757",
                          "--mass-kg", "88.8", "--json")
    assert code == 0, err
    by_flags = {r["quantity"]: r["mean_elasticity"] for r in json.loads(out)}
    table = pd.read_csv(tmp_path / "e.csv")
    first = table[table["row"] == table["row"].min()].set_index("quantity")["elasticity"]
    assert by_flags.keys() == set(first.index)
    assert all(abs(by_flags[q] - first[q]) <= 1e-9 * max(1.0, abs(first[q])) for q in by_flags)
    code, out, err = call(capsys, "sensitivity", "--sex", "Q", "--height-m", "1.7",
                          "--mass-kg", "60")
    assert code == 2 and "--sex" in err and "Traceback" not in err
    code, out, err = call(capsys, "sensitivity", "--input", str(subjects), "--sex", "F")
    assert code == 2 and "do not apply with --input" in err
    code, out, err = call(capsys, "sobol", "--vary", "velocity_m_s=uniform:2,4", "--vary",
                          "effective_mass_kg=uniform:20,40", "--base-samples", "64", "--plot",
                          str(tmp_path / "s.png"))
    assert code == 0, err
    assert "velocity_m_s" in out
    code, out, err = call(capsys, "sobol", "--vary", "velocity_m_s=uniform2,4")
    assert code == 2 and "NAME=KIND:A,B" in err
    code, out, err = call(capsys, "population", "--subjects", "300", "--floor", "rigid", "--floor",
                          "soft", "--threshold-N", "3000", "--plot", str(tmp_path / "v.png"))
    assert code == 0, err
    assert "fraction_above_3000_N" in out
    # 'all' beside a floor means all; a floor or protector named twice runs once
    code, out, err = call(capsys, "population", "--subjects", "20", "--floor", "all", "--floor",
                          "rigid", "--protector", "hipsaver", "--protector", "Hipsaver", "--json")
    assert code == 0, err
    rows = pd.DataFrame(json.loads(out))
    assert sorted(rows.floor) == sorted(["rigid", "firm", "semifirm", "semisoft", "soft"])
    assert set(rows.protector) == {"Hipsaver"}
    assert "protector_bottomed_out_fraction" in rows
    # --json says which cohort it summarises, as --output does
    assert set(rows.input) == {"the default cohort"} and set(rows.seed) == {0}
    assert set(rows.fall) == {"jackknife"} and "hipjax_version" in rows
    # and the pad that ran, as data/protector_models.csv gives it
    table = pd.read_csv(hipjax.data.data_dir() / "protector_models.csv")
    for field, value in table[table.protector == "Hipsaver"].set_index("parameter").value.items():
        assert (rows[f"protector_{field}"] == value).all(), field
    # each row says the model it ran
    assert set(zip(rows.parameter_set, rows.spring_law, rows.contact)) == {
        ("lau2022", "nested", "kelvin_voigt")}
    # The printed summary shows what the CSV holds: forces to the newton,
    # every other number (factor of risk, fractions) to three decimals. Men
    # only, so that the mean factor of risk is above 1 (1.2).
    code, out, err = call(capsys, "population", "--subjects", "300", "--floor", "rigid",
                          "--male-fraction", "1", "--threshold-N", "3000",
                          "--output", str(tmp_path / "men.csv"))
    assert code == 0, err
    saved = pd.read_csv(tmp_path / "men.csv")
    lines = [line.split() for line in out.strip().splitlines()]
    header = next(i for i, words in enumerate(lines) if words[:2] == ["floor", "protector"])
    printed = dict(zip(lines[header], lines[header + 1]))
    assert saved["mean_factor_of_risk"].iloc[0] > 1
    # no pad ran: no pad's bottoming-out share (it was given as 0)
    assert "protector_bottomed_out_fraction" not in saved
    # the file says which cohort it summarises
    assert saved[["input", "seed", "male_fraction", "fall", "hipjax_version"]].iloc[0].tolist() \
        == ["the default cohort", 0, 1.0, "jackknife", hipjax.__version__]
    for col in saved.columns.drop(["seed", "male_fraction"]):
        value = saved[col].iloc[0]
        if isinstance(value, str):
            continue
        if col.endswith("_N") and not col.startswith("fraction"):
            assert printed[col] == f"{value:.0f}", col
        elif float(value).is_integer() and saved[col].dtype.kind == "i":
            assert printed[col] == str(value), col
        else:
            assert printed[col] == f"{value:.3f}", col


def test_two_process_population_equals_one_process(tmp_path):
    """The multi-host path, with two local processes (gloo collectives)."""
    args = ["population", "--subjects", "500", "--floor", "rigid", "--floor", "soft",
            "--devices", "1",
            "--seed", "3"]
    one = run(*args, "--output", str(tmp_path / "one.csv"))
    assert one.returncode == 0, one.stderr
    port = str(47000 + (os.getpid() % 900))
    procs = [subprocess.Popen([sys.executable, "-m", "hipjax.cli", *args, "--num-processes", "2",
                               "--process-id", str(i), "--coordinator", f"127.0.0.1:{port}",
                               "--output", str(tmp_path / "two.csv")],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for i in range(2)]
    for p in procs:
        _, err = p.communicate(timeout=300)
        assert p.returncode == 0, err
    assert (tmp_path / "one.csv").read_text() == (tmp_path / "two.csv").read_text()


def test_closed_pipe_is_not_a_traceback(tmp_path):
    """`hipjax predict --json | head`: the reader leaves early; exit quietly."""
    src = tmp_path / "many.csv"
    pd.DataFrame({"sex": ["F"] * 400, "height_m": [1.62] * 400,
                  "mass_kg": [60.0] * 400}).to_csv(src, index=False)
    p = subprocess.Popen([sys.executable, "-m", "hipjax.cli", "predict", "--input", str(src),
                          "--json"], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    p.stdout.readline()
    p.stdout.close()
    err = p.stderr.read().decode()
    assert p.wait(timeout=300) == 0, err
    assert "Traceback" not in err and "BrokenPipe" not in err


def test_version():
    r = run("--version")
    assert r.returncode == 0 and r.stdout.startswith("hipjax ")


def test_two_processes_each_simulate_their_share(tmp_path):
    """Each process of a two-process run simulates only its half of the cohort
    (counted by the function it maps), and the gathered per-subject peaks equal
    a one-process run's, subject by subject."""
    script = tmp_path / "share.py"
    script.write_text(f"""
import json, sys
sys.path.insert(0, {ROOT!r})
from hipjax import devices
devices.initialize_distributed(sys.argv[1], 2, int(sys.argv[2]))
import jax, numpy as np, hipjax
from hipjax import runner, population
inputs, *_ = hipjax.prepare(population.cohort(300, seed=5).assign(floor="soft"))
cfg = runner.config(inputs)
seen = []
def fn(chunk):
    if not isinstance(chunk.effective_mass_kg, jax.core.Tracer):  # not the shape probe
        seen.append(int(chunk.effective_mass_kg.shape[0]))
    return runner.kernel(chunk, cfg).peak_force_N
peaks = devices.map_chunked(fn, inputs, progress=False)
with open(sys.argv[3], "w") as f:
    json.dump({{"slice": devices.process_slice(300), "seen": seen,
               "peaks": np.asarray(peaks).tolist()}}, f)
""")
    one, *_ = hipjax.prepare(population.cohort(300, seed=5).assign(floor="soft"))
    expected = np.asarray(runner.kernel(one, runner.config(one)).peak_force_N)
    port = str(48000 + (os.getpid() % 900))
    # Each process writes its result to a file of its own: the distributed runtime
    # logs to stdout (Gloo's "Rank 0 is connected" line can land on the same line
    # as a print).
    outs = [tmp_path / f"share{i}.json" for i in range(2)]
    procs = [subprocess.Popen([sys.executable, str(script), f"127.0.0.1:{port}", str(i),
                               str(outs[i])],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for i in range(2)]
    results = []
    for p, out in zip(procs, outs):
        _, err = p.communicate(timeout=300)
        assert p.returncode == 0, err
        results.append(json.loads(out.read_text()))
    assert [r["slice"] for r in results] == [[0, 150], [150, 300]]
    for r in results:
        # 150 subjects: one call (below devices.SMALL_BATCH), padded to 192
        # (devices.small_size), never all 300 (one call of 512).
        assert r["seen"] == [192], r["seen"]
        np.testing.assert_array_equal(np.array(r["peaks"]), expected)


def test_cli_convention_across_subcommands(tmp_path, capsys):
    """The new spellings, sobol varying height and mass (once refused), floor
    design from a cohort CSV with --output and --plot, fit and predict plots."""
    sob = tmp_path / "sobol.csv"
    code, _, err = call(capsys, "sobol", "--vary", "height_m=uniform:1.5,1.9", "--vary",
                        "mass_kg=uniform:50,90", "--base-samples", "16", "--output", str(sob))
    assert code == 0, err
    written = pd.read_csv(sob)
    assert set(written.input) == {"height_m", "mass_kg"}
    # the file says what was sampled, and how
    assert dict(zip(written.input, written.distribution))["mass_kg"] == "uniform:50,90"
    assert set(written.base_samples) == {16} and set(written.parameter_set) == {"lau2022"}
    assert set(written.hipjax_version) == {hipjax.__version__}
    # and what was held fixed (the defaults here: a woman on the rigid floor)
    assert written[["fixed_sex", "fixed_floor", "fixed_fall", "fixed_protector"]].iloc[0]\
        .tolist() == ["F", "rigid", "jackknife", "none"]
    assert "fixed_height_m" not in written  # varied
    cohort = tmp_path / "cohort.csv"
    # A cohort file that carries floor columns of its own: floor design replaces them.
    population.cohort(8, seed=1).assign(floor="custom", floor_stiffness_N_per_m=1e5,
                                        floor_thickness_m=0.03).to_csv(cohort, index=False)
    out, png = tmp_path / "floor.json", tmp_path / "floor.png"
    code, _, err = call(capsys, "floor-design", "--input", str(cohort), "--output", str(out),
                        "--plot", str(png), "--max-thickness-m", "0.05")
    assert code == 0, err
    design = json.loads(out.read_text())
    for key in ("peak_N", "feasible", "max_deflection_fraction", "on_bound", "converged"):
        assert key in design
    # the file says what ran: the objective and the model
    assert {k: design[k] for k in ("objective", "quantile", "parameter_set", "spring_law",
                                   "contact")} == {
        "objective": "mean", "quantile": None, "parameter_set": "lau2022",
        "spring_law": "nested", "contact": "kelvin_voigt"}
    # and how: the input file (not the default cohort's size), the bounds, the steps
    assert design["run"]["input"] == str(cohort) and "subjects" not in design["run"]
    assert design["run"]["max_thickness"] == 0.05 and design["run"]["steps"] == 150
    assert design["run"]["hipjax_version"] == hipjax.__version__
    assert design["thickness_m"] <= 0.05 * (1 + 1e-9)
    assert png.stat().st_size > 1000
    curve = tmp_path / "curve.png"
    r = run("predict", "--sex", "F", "--height-m", "1.6", "--mass-kg", "60", "--plot",
            str(curve))
    assert r.returncode == 0, r.stderr
    assert curve.stat().st_size > 1000
    for command in ("population", "floor-design"):
        with pytest.raises(SystemExit) as e:
            cli.main([command, "--help"])
        assert e.value.code == 0
        text = capsys.readouterr().out
        assert "(default:" in text and "examples:" in text


def test_rig_and_protector_commands(tmp_path, capsys):
    helps = {}
    for command in ("rig", "protector-design"):
        with pytest.raises(SystemExit) as e:
            cli.main([command, "--help"])
        assert e.value.code == 0
        helps[command] = capsys.readouterr().out
        assert "(default:" in helps[command] and "examples:" in helps[command]
    assert "3.4 m/s" in helps["rig"] and "39-55 kN/m" in helps["rig"]
    out, png = tmp_path / "rig.csv", tmp_path / "rig.png"
    code, _, err = call(capsys, "rig", "--protector", "safehip soft", "--pad-thickness-m",
                        "0.015", "--pad-stiffness-N-per-m", "3e5", "--output", str(out),
                        "--plot", str(png))
    assert code == 0, err
    table = pd.read_csv(out)
    assert list(table.protector) == ["Safehip Soft", "custom"]
    assert (table.velocity_m_s == 3.4).all() and (table.effective_mass_kg == 27.5).all()
    # The unprotected consensus rig, linear and undamped: M g + sqrt((M g)^2 + k M v^2)
    # (the peak of a spring-mass under gravity; 1e-6 covers the time step).
    m, k, v, g = 27.5, 47e3, 3.4, 9.81
    bare = m * g + (m * m * g * g + k * m * v * v) ** 0.5
    assert table.unprotected_peak_N.to_numpy() == pytest.approx(bare, rel=1e-6)
    assert (table.attenuation_percent > 0).all() and png.stat().st_size > 1000
    assert (table.rig_damping_N_s_per_m == 0).all()
    # a protector named twice is tested once; the rig's damping is in the table
    assert "note:" not in err  # one catalogue pad: no ranking to qualify
    code, _, err = call(capsys, "rig", "--protector", "hipsaver", "--protector", "Hipsaver",
                        "--protector", "Safehip Classic", "--rig-damping-N-s-per-m", "800",
                        "--output", str(out))
    assert code == 0, err
    again = pd.read_csv(out)
    assert list(again.protector) == ["Hipsaver", "Safehip Classic"]
    assert list(again.rig_damping_N_s_per_m) == [800, 800]
    # two catalogue pads ranked: what sets them apart is said (protectors' data tests)
    assert "note: the catalogue's pads ['Hipsaver', 'Safehip Classic'] differ only in" in err
    with pytest.raises(SystemExit) as refused:  # argparse's, naming the flag
        cli.main(["rig", "--protector", "Safehip Sofft"])
    assert refused.value.code == 2
    assert "argument --protector: unknown protector" in capsys.readouterr().err
    assert cli.main(["rig", "--pad-thickness-m", "0.015"]) == 2
    assert "--pad-stiffness-N-per-m" in capsys.readouterr().err
    risk_png = tmp_path / "risk.png"
    code, printed, err = call(capsys, "population", "--subjects", "40", "--floor", "rigid",
                              "--protector", "none", "--protector", "Hipsaver",
                              "--risk-plot", str(risk_png))
    assert code == 0, err
    assert "expected_fracture_probability" in printed and "Hipsaver" in printed
    assert risk_png.stat().st_size > 1000


def test_bayesian_fit_commands(tmp_path, capsys):
    """fit --method map|nuts on a targets file, and its result used by predict
    (--parameter-set FILE, --uncertainty)."""
    from hipjax import data

    targets = data.load_calibration_targets()
    small = targets[targets["target_id"].isin(["table3_2a", "table3_2c", "table3_3",
                                               "choi2023_F_extrot"])]
    src = tmp_path / "targets.csv"
    small.to_csv(src, index=False)
    fit_map, fit_nuts = tmp_path / "map.json", tmp_path / "post.json"
    # Flags a method does not use are refused, by name, before any work.
    capsys.readouterr()
    assert cli.main(["fit", "--method", "lsq", "--input", str(src), "--fit", "stiffness",
                     "--contact", "hunt_crossley"]) == 2
    assert "--contact: not used by --method lsq" in capsys.readouterr().err
    assert cli.main(["fit", "--method", "map", "--input", str(src), "--starts", "2"]) == 2
    assert "--starts: not used by --method map" in capsys.readouterr().err
    assert cli.main(["fit", "--method", "map", "--input", str(src), "--chain-method",
                     "sequential"]) == 2
    assert "--chain-method: not used by --method map" in capsys.readouterr().err
    # MAP and NUTS under Hunt-Crossley damping: the result files carry their
    # contact, and predict with such a file runs under it. (NUTS starts from
    # the same MAP fit, which the persistent compilation cache then serves.)
    assert cli.main(["fit", "--method", "map", "--contact", "hunt_crossley", "--input",
                     str(src), "--output", str(fit_map)]) == 0
    report = json.loads(fit_map.read_text())
    # the console gives the fitted set's values with their units, as the file
    # has them, after the optimiser's progress
    captured = capsys.readouterr()
    printed = captured.out
    assert "map: L-BFGS done after" in captured.err
    rows = {line.split()[0]: line.split()[1:] for line in printed.splitlines()
            if line.strip().startswith("stiffness_coefficient_F")}
    assert float(rows["stiffness_coefficient_F"][0]) == pytest.approx(
        report["parameters"]["stiffness_coefficient_F"], rel=1e-4)
    assert rows["stiffness_coefficient_F"][1] == "kN/m"
    assert report["method"] == "map" and "draws" not in report
    # the mode says whether L-BFGS reached it (its printout too)
    assert isinstance(report["converged"], bool)
    # no attenuation among the targets: no attenuation scale (its prior's 5.0 was reported)
    assert "sigma_attenuation" not in report["error_scales"]
    assert "sigma_model" in report["error_scales"]
    assert report["contact"] == "hunt_crossley"
    assert (tmp_path / "map.parity.png").stat().st_size > 10_000
    # 4 targets for 5 coefficients: not identified. Whether the finite-difference
    # curvature at this mode leaves an end unbounded (written as null: JSON has
    # no Infinity; tests/test_fitting.py holds an unbounded case) depends on
    # rounding; either way the file is strict JSON and each interval ordered.
    assert report["identified"] is False
    json.loads(fit_map.read_text(),
               parse_constant=lambda c: pytest.fail(f"{c} in the report: not JSON"))
    assert all(len(v) == 2 and (None in v or v[0] < v[1])
               for v in report["intervals95"].values())
    assert hipjax.load_parameter_set(str(fit_map)).contact == "hunt_crossley"
    assert "physical coefficients for 4 targets" in " ".join(report["warnings"])
    assert cli.main(["fit", "--method", "nuts", "--contact", "hunt_crossley", "--input",
                     str(src), "--chains", "2", "--draws", "20", "--warmup", "20",
                     "--workers", "1", "--parameter-set", str(fit_map),
                     "--output", str(fit_nuts)]) == 0
    report = json.loads(fit_nuts.read_text())
    assert len(report["draws"]["tau"]) == 40
    # its priors centred on the MAP fit of the same four targets: said
    assert any(w.startswith(f"the priors are centred on the fit result {fit_map.resolve()}: "
                            "4 of these 4 targets were among its data") for w in
               report["warnings"])
    assert report["contact"] == "hunt_crossley"
    assert hipjax.load_parameter_set(str(fit_nuts)).contact == "hunt_crossley"
    assert {"max_r_hat", "divergences", "min_ess"} <= set(report["diagnostics"])
    # 40 draws cannot reach the effective sample size the warning asks for,
    # and the report says the draws are not yet a posterior to trust.
    assert any("effective sample size" in w for w in report["warnings"])
    assert report["converged"] is False
    assert "effective sample size below 400 for" in \
        capsys.readouterr().out.split("converged: False (")[1].split("\n")[0]
    out = tmp_path / "pred.csv"
    capsys.readouterr()
    assert cli.main(["predict", "--sex", "F", "--height-m", "1.62", "--mass-kg", "60",
                     "--parameter-set", str(fit_nuts), "--uncertainty"]) == 0
    assert "90 % predictive" in capsys.readouterr().out
    assert cli.main(["predict", "--sex", "F", "--height-m", "1.62", "--mass-kg", "60",
                     "--parameter-set", str(fit_map), "--output", str(out)]) == 0
    assert pd.read_csv(out)["parameter_set"][0] == "lau2022+map.json"
    # lsq without --fit says what is missing.
    assert cli.main(["fit", "--input", str(src)]) != 0
    assert "--fit" in capsys.readouterr().err


def test_one_subject_console_names_the_sets_law_and_contact(capsys):
    # The recommended set brings the series law and Hunt-Crossley damping
    # (data/parameter_sets.csv); the console says both, as the table does.
    code, out, _ = call(capsys, "predict", "--sex", "F", "--height-m", "1.62", "--mass-kg",
                        "60", "--parameter-set", "hipjax-calibrated")
    assert code == 0
    lines = {line.split(":")[0].strip(): line.split(":", 1)[1].strip()
             for line in out.splitlines() if ":" in line}
    assert lines["tissue law"] == "series"
    assert lines["tissue damping law"] == "hunt_crossley"
    # a standing fall compresses this woman's tissue to its whole thickness
    # (the series law's wall), and the line says so; a 5 cm drop does not
    assert lines["of it the tissue"] == lines["tissue thickness"] + \
        " (all of it: the skeleton's spring takes the rest)"
    code, out, _ = call(capsys, "predict", "--sex", "F", "--height-m", "1.62", "--mass-kg",
                        "60", "--parameter-set", "hipjax-calibrated", "--fall", "pointmass",
                        "--drop-height-m", "0.05")
    tissue_line = next(line for line in out.splitlines() if "of it the tissue" in line)
    assert tissue_line.endswith(" mm") and "all of it" not in tissue_line
    # a small fracture probability keeps two digits (it printed 0.000 for 9.6e-05)
    code, out, _ = call(capsys, "predict", "--sex", "F", "--height-m", "1.70", "--mass-kg",
                        "59.6", "--fall", "pointmass", "--drop-height-m", "0.02")
    printed = float(next(line for line in out.splitlines()
                         if "fracture prob." in line).split(":")[1])
    want = hipjax.predict({"sex": "F", "height_m": 1.70, "mass_kg": 59.6, "fall": "pointmass",
                           "drop_height_m": 0.02}).fracture_probability[0]
    assert want < 1e-3 and printed == pytest.approx(want, rel=0.05)
    code, out, _ = call(capsys, "predict", "--sex", "F", "--height-m", "1.62", "--mass-kg", "60")
    assert "tissue damping law: kelvin_voigt" in out


def test_the_command_keeps_its_compiled_programs_in_the_user_s_cache(tmp_path):
    # A command run with no JAX cache of its own (the test suite's removed from
    # its environment) writes JAX's compiled programs under
    # $XDG_CACHE_HOME/hipjax/jax, and the next run, reading them back, prints
    # the same result; HIPJAX_CACHE_DIR=off writes nothing.
    env = {k: v for k, v in os.environ.items()
           if k not in ("JAX_COMPILATION_CACHE_DIR", "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS")}
    args = [sys.executable, "-m", "hipjax.cli", "predict", "--sex", "F", "--height-m", "1.62",
            "--mass-kg", "60", "--json"]

    def once(**extra):
        r = subprocess.run(args, capture_output=True, text=True, timeout=300,
                           env={**env, **extra})
        assert r.returncode == 0, r.stderr
        assert "cache" not in r.stderr.lower(), r.stderr
        return r.stdout

    first = once(XDG_CACHE_HOME=str(tmp_path / "home"))
    kept = list((tmp_path / "home" / "hipjax" / "jax").iterdir())
    assert len(kept) >= 3
    assert once(XDG_CACHE_HOME=str(tmp_path / "home")) == first
    assert json.loads(first)[0]["peak_force_N"] > 0
    once(XDG_CACHE_HOME=str(tmp_path / "off"), HIPJAX_CACHE_DIR="off")
    assert not (tmp_path / "off" / "hipjax").exists()


def test_predict_s_plot_labels_the_table_s_peak(tmp_path, capsys, monkeypatch):
    # The legend gave the sampled curve's largest force: a near-rigid pad's
    # first-contact spike (3343 N at 0.089 ms, run at a finer step) was
    # labelled 3288 N at 18.6 ms, the table's row said 3343 N.
    from hipjax import plots

    drawn, titles = [], []
    real = plots.force_time
    monkeypatch.setattr(plots, "force_time", lambda curves, **kw: drawn.extend(curves)
                        or titles.append(kw.get("title")) or real(curves, **kw))
    src, out, png = tmp_path / "in.csv", tmp_path / "o.csv", tmp_path / "p.png"
    pd.DataFrame({"subject_id": ["ann", "bea"], "sex": "F", "height_m": 1.62, "mass_kg": 60.0,
                  "protector": ["none", "custom"], "protector_thickness_m": [np.nan, 0.015],
                  "protector_stiffness_N_per_m": [np.nan, 1e8],
                  "protector_plateau_force_N": [np.nan, 1e9]}).to_csv(src, index=False)
    code, _, err = call(capsys, "predict", "--input", str(src), "--output", str(out),
                        "--plot", str(png))
    assert code == 0, err
    table = pd.read_csv(out)
    assert [peak for *_, peak in drawn] == list(zip(table.time_to_peak_s, table.peak_force_N))
    fig = real([(label, t, f, peak) for label, t, f, peak in drawn])
    legend = [x.get_text() for x in fig.axes[0].get_legend().get_texts()]
    assert legend[1].endswith(f"{table.peak_force_N[1]:.0f} N at "
                              f"{1e3 * table.time_to_peak_s[1]:.1f} ms")
    # the legend names a row as the user did, and a custom pad by what it is
    # ("row 2: F, rigid, custom" before); the title names the model
    assert [label for label, *_ in drawn] == ["row 1 (ann): F, rigid",
                                              "row 2 (bea): F, rigid, custom pad (15 mm, "
                                              "1e+05 kN/m)"]
    assert titles == ["Hip force in a sideways fall (lau2022: nested spring, kelvin_voigt "
                      "damping)"]


def test_protector_design_says_when_its_steps_ran_out(capsys, tmp_path):
    # converged: False was printed with no advice, where floor-design says
    # to give more steps
    code, out, err = call(capsys, "protector-design", "--subjects", "4", "--steps", "2",
                          "--output", str(tmp_path / "pad.json"))
    assert code == 0, err
    # the file says what its objective is (a bare number before)
    result = json.loads((tmp_path / "pad.json").read_text())
    assert result["objective_is"] == "expected_fracture_probability"
    assert 0 < result["objective"] < 1
    assert "converged: False" in out
    assert "not converged after 2 steps" in err and "give more --steps" in err
    assert "note:" not in err
    # a design on the box's thickest, stiffest corner says the bounds decide it
    code, out, err = call(capsys, "protector-design", "--subjects", "4", "--steps", "2",
                          "--min-thickness-m", "0.0199", "--min-stiffness-N-per-m", "1.99e6")
    assert code == 0 and "on bounds: max thickness, max stiffness" in out
    assert "note: the design sits on the box's thickest, stiffest corner" in err


def test_a_pad_design_that_bottoms_out_exits_3_and_still_writes_its_file(capsys, tmp_path):
    # exit 0 let a script take a pad the model drives through its own thickness
    out_file = tmp_path / "pad.json"
    code, out, err = call(capsys, "protector-design", "--subjects", "4", "--steps", "2",
                          "--min-thickness-m", "1e-4", "--max-thickness-m", "2e-4",
                          "--min-stiffness-N-per-m", "100", "--max-stiffness-N-per-m", "2000",
                          "--output", str(out_file))
    assert code == 3, err
    assert "feasible (no subject bottoms the pad out): False" in out
    assert "not a design to take" in err
    assert json.loads(out_file.read_text())["feasible"] is False


def test_an_infeasible_floor_design_says_why_it_is_not_converged(capsys):
    # "converged: False (first-order gain still open: 0.0 %)" on a box where
    # no floor keeps the deflection limit read as a contradiction
    code, out, err = call(capsys, "floor-design", "--subjects", "4", "--steps", "2",
                          "--min-stiffness-N-per-m", "100", "--max-stiffness-N-per-m", "1000",
                          "--max-thickness-m", "1")
    # the result is printed, but a script reading the status learns it is no design
    assert code == 3, err
    assert "NOT kept" in out
    assert "converged: False (no design in the bounds keeps the limit)" in out
    assert "first-order gain" not in out
    assert "no design within the bounds keeps the deflection limit" in err
