"""The foundation's CLI: simulate (acceptance criterion of issue 2), info,
parameter-file errors, usage errors, --help without heavy imports."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from _reference import derivative_mismatch, ode_check
from typer.testing import CliRunner

from qcar_id._io import sha256_file
from qcar_id.cli import app
from qcar_id.params import QuarterCarParams
from qcar_id.records import read_record, read_records

ROOT = Path(__file__).resolve().parent.parent
ENV = {**os.environ, "PYTHONPATH": str(ROOT)}  # a fresh process imports this tree's qcar_id
# a car that is not a preset, so the test sees that P.json is what gets simulated
CAR = {"m_s": 300.0, "m_u": 40.0, "k_s": 50000.0, "k_u": 300000.0, "b_s": 2000.0, "b_u": 300.0,
       "b_sf": 500.0}


def run(*args):
    return CliRunner().invoke(app, [str(a) for a in args])


def test_simulate_random_acceptance(tmp_path):
    pj = tmp_path / "P.json"
    pj.write_text(json.dumps(CAR))
    pj_hash = sha256_file(pj)
    out = tmp_path / "x.h5"
    res = run("simulate", "random", out, "--params", pj, "--seed", 1, "--duration", 3,
              "--fd-rms", 40)
    assert res.exit_code == 0, res.output
    rec = read_record(out)
    assert rec.sample_rate_hz == 1000.0 and rec.n == 3000
    assert set(rec.channels) == {"a_s", "a_u", "w", "w_dot", "F_t", "F_d", "F_c"}
    # accelerations (and F_t) follow from w, w', F_d under the equations of motion of P.json
    err = ode_check(rec, QuarterCarParams(**CAR))
    assert max(err.values()) < 1e-4, err
    err = ode_check(rec, QuarterCarParams.preset("thesis"))
    assert max(err.values()) > 0.1, err
    assert derivative_mismatch(rec["w"], rec["w_dot"], 1000.0, 50.0) < 1e-3
    assert json.loads(rec.attrs["params"]) == CAR
    # seeded: the same command gives the same data; another seed other data
    out2, out3 = tmp_path / "y.h5", tmp_path / "z.h5"
    run("simulate", "random", out2, "--params", pj, "--seed", 1, "--duration", 3, "--fd-rms", 40)
    run("simulate", "random", out3, "--params", pj, "--seed", 2, "--duration", 3, "--fd-rms", 40)
    r2, r3 = read_record(out2), read_record(out3)
    for ch in rec.channels:
        np.testing.assert_array_equal(rec[ch], r2[ch])
    assert not np.allclose(rec["w"], r3["w"])
    # never replaced without --force (exit 2), replaced with it
    h = sha256_file(out)
    res = run("simulate", "random", out, "--seed", 5, "--duration", 1)
    assert res.exit_code == 2 and "--force" in res.stderr and sha256_file(out) == h
    res = run("simulate", "random", out, "--seed", 5, "--duration", 1, "--force")
    assert res.exit_code == 0 and read_record(out).n == 1000
    assert sha256_file(pj) == pj_hash  # the parameter file is only read


def test_simulate_random_knobs_and_sensors(tmp_path):
    out = tmp_path / "r.h5"
    res = run("simulate", "random", out, "--seed", 3, "--duration", 20, "--fs", 500,
              "--w-rms", 0.002, "--w-band", "1:10", "--noise", 0.02, "--bias-a-s", 0.1,
              "--ft-ac-hz", 0.2, "--adc-bits", 14)
    assert res.exit_code == 0, res.output
    rec = read_record(out)
    assert rec.sample_rate_hz == 500.0 and rec.n == 10000
    assert np.sqrt(np.mean(rec["w"] ** 2)) == pytest.approx(0.002, rel=0.25)
    assert rec.ft_ac_coupling_hz == 0.2
    assert np.mean(rec["a_s"]) == pytest.approx(0.1, abs=0.02)  # the bias survives
    q = 2 * 5 * 9.80665 / 2**14
    np.testing.assert_allclose(rec["a_u"] / q, np.round(rec["a_u"] / q), atol=1e-6)
    assert np.all(rec["F_d"] == 0)


def test_simulate_sweep_and_road(tmp_path):
    out = tmp_path / "s.h5"
    res = run("simulate", "sweep", out, "--freqs", "4,9", "--settle", 1, "--dwell", 1)
    assert res.exit_code == 0, res.output
    recs = read_records(out)
    assert [r.name for r in recs] == ["dwell_04Hz", "dwell_09Hz"]
    for r in recs:
        assert np.max(np.abs(r["w"])) == pytest.approx(2e-3, rel=1e-3)
        assert (r.n * r.frequency_hz / r.sample_rate_hz) % 1 == pytest.approx(0, abs=1e-9)
    out = tmp_path / "road.h5"
    res = run("simulate", "road", out, "--class", "D", "--speed", 15, "--duration", 2)
    assert res.exit_code == 0, res.output
    rec = read_record(out)
    assert rec.n == 2000 and json.loads(rec.attrs["generator"])["road_class"] == "D"


def test_info_reports_channels_units_length_rate_rms(tmp_path):
    f = ROOT / "datasets" / "reference" / "thesis_sweep_clean.h5"
    h = sha256_file(f)
    res = run("info", f, "--json")
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    recs = read_records(f)
    assert len(doc["records"]) == len(recs) == 17
    for d, r in zip(doc["records"], recs, strict=True):
        assert d["name"] == r.name and d["samples"] == r.n
        assert d["sample_rate_hz"] == r.sample_rate_hz and d["frequency_hz"] == r.frequency_hz
        for ch, c in d["channels"].items():
            assert c["rms"] == pytest.approx(float(np.sqrt(np.mean(r[ch] ** 2))), rel=1e-12)
    assert doc["records"][0]["channels"]["a_s"]["units"] == "m/s^2"
    assert list(doc["records"][0]["channels"]) == ["a_s", "a_u", "w", "w_dot", "F_t", "F_d", "F_c"]
    res = run("info", ROOT / "datasets" / "rig_random.h5")
    assert res.exit_code == 0 and "AC-coupled, 0.1 Hz" in res.stdout
    assert sha256_file(f) == h


@pytest.mark.parametrize("content,match", [
    ("{oops", "not valid JSON"),
    (json.dumps({k: v for k, v in CAR.items() if k != "k_u"}), "missing parameter"),
    (json.dumps(dict(CAR, b_u=-3.0)), "b_u must be positive"),
    (json.dumps(dict(CAR, m_s=0)), "m_s must be positive"),
])
def test_bad_parameter_file_exit_3(tmp_path, content, match):
    pj = tmp_path / "P.json"
    pj.write_text(content)
    res = run("simulate", "random", tmp_path / "x.h5", "--params", pj, "--duration", 1)
    assert res.exit_code == 3, res.output
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and match in lines[0] and str(pj) in lines[0]
    assert not (tmp_path / "x.h5").exists()


def test_unknown_preset_exit_3(tmp_path):
    res = run("simulate", "sweep", tmp_path / "x.h5", "--params", "porsche")
    assert res.exit_code == 3
    assert len(res.stderr.strip().splitlines()) == 1 and "porsche" in res.stderr


@pytest.mark.parametrize("args", [
    ["simulate", "random", "x.h5", "--w-band", "15"],
    ["simulate", "random", "x.h5", "--w-band", "15:0.5"],
    ["simulate", "random", "x.h5", "--duration", "abc"],
    ["simulate", "random", "x.h5", "--noise", "-0.1"],
    ["simulate", "random", "x.h5", "--fs", "0"],
    ["simulate", "random", "x.h5", "--w-rms", "0"],
    ["simulate", "sweep", "x.h5", "--freqs", "3:x"],
    ["simulate", "sweep", "x.h5", "--freqs", "600", "--fs", "1000"],
    ["simulate", "road", "x.h5", "--class", "Z"],
    ["simulate", "road", "x.h5", "--speed", "-1"],
    ["simulate", "random", "x.h5", "--no-such-option"],
    ["info"],
])
def test_usage_errors_exit_2(tmp_path, monkeypatch, args):
    monkeypatch.chdir(tmp_path)
    res = run(*args)
    assert res.exit_code == 2, (res.exit_code, res.output)
    assert "Traceback" not in res.output
    assert not (tmp_path / "x.h5").exists()


def test_debug_shows_the_exception(tmp_path):
    res = CliRunner().invoke(app, ["--debug", "info", str(tmp_path / "nope.h5")])
    assert res.exit_code != 0 and type(res.exception).__name__ == "RecordError"


def test_help_does_not_import_heavy_modules():
    code = ("import sys\n"
            "from qcar_id.cli import main\n"
            "sys.argv = ['qcar-id', '--help']\n"
            "try:\n    main()\nexcept SystemExit:\n    pass\n"
            "heavy = [m for m in ('numpy', 'scipy', 'h5py', 'casadi', 'matplotlib', 'pandas')"
            " if m in sys.modules]\n"
            "print('HEAVY', ','.join(heavy))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT,
                         env=ENV, check=True).stdout
    assert "Exit codes" in out and "simulate" in out
    assert out.strip().splitlines()[-1] == "HEAVY", out


def test_module_entry_point_and_version():
    out = subprocess.run([sys.executable, "-m", "qcar_id", "--version"], capture_output=True,
                         text=True, cwd=ROOT, env=ENV)
    assert out.returncode == 0 and out.stdout.startswith("qcar-id 0.")
    res = run("simulate", "--help")
    assert res.exit_code == 0 and "random" in res.stdout and "road" in res.stdout


@pytest.mark.parametrize("args", [
    ["simulate", "random", "x.h5", "--fs", "-5"],
    ["simulate", "random", "x.h5", "--duration", "0"],
    ["simulate", "random", "x.h5", "--oversample", "0"],
    ["simulate", "random", "x.h5", "--w-band", "0.5:600"],
    ["simulate", "random", "x.h5", "--fd-rms", "5", "--fd-fc", "800"],
    ["simulate", "road", "x.h5", "--fs", "0"],
    ["simulate", "road", "x.h5", "--duration", "-1"],
    ["simulate", "sweep", "x.h5", "--fs", "0"],
    ["simulate", "sweep", "x.h5", "--settle", "-1"],
    ["simulate", "sweep", "x.h5", "--dwell", "0"],
    ["simulate", "sweep", "x.h5", "--amplitude", "0"],
    ["simulate", "sweep", "x.h5", "--freqs", "5:3:1"],
    ["simulate", "random", "x.h5", "--ft-ac-hz", "600"],
    ["simulate", "random", "x.h5", "--seed", "-1"],
    ["simulate", "sweep", "x.h5", "--seed", "-1"],
    ["simulate", "road", "x.h5", "--seed", "-1"],
    ["simulate", "random", "x.h5", "--noise-channels", "a_x"],
    ["simulate", "random", "x.h5", "--adc-bits", "1"],
    ["simulate", "random", "x.h5", "--bias-a-u", "nan"],
    ["simulate", "random", "x.h5", "--duration", "nan"],
    ["simulate", "random", "x.h5", "--fs", "inf"],
    ["simulate", "sweep", "x.h5", "--freqs", "3:19:0"],
    ["simulate", "road", "x.h5", "--oversample", "0"],
])
def test_bad_generator_settings_exit_2(tmp_path, monkeypatch, args):
    monkeypatch.chdir(tmp_path)
    res = run(*args)
    assert res.exit_code == 2, (res.exit_code, res.output)
    assert len(res.stderr.strip().splitlines()) == 1 and res.stderr.startswith("qcar-id: error:")
    assert not (tmp_path / "x.h5").exists()


def test_internal_error_exit_1_one_line(tmp_path, monkeypatch):
    import qcar_id.records

    def boom(path, group=None):
        raise RuntimeError("unexpected\nsecond line")

    monkeypatch.setattr(qcar_id.records, "file_summary", boom)  # what info calls
    res = run("info", ROOT / "datasets" / "sweep.h5")
    assert res.exit_code == 1
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "internal error: RuntimeError" in lines[0] and "--debug" in lines[0]


def test_output_records_the_command_line(tmp_path):
    out = tmp_path / "r.h5"
    res = run("simulate", "random", out, "--duration", 1, "--seed", 9)
    assert res.exit_code == 0
    import h5py

    with h5py.File(out) as f:
        assert f.attrs["command"] == f"qcar-id simulate random {out} --duration 1 --seed 9"


def test_output_is_a_folder_exit_2(tmp_path):
    res = run("simulate", "sweep", tmp_path, "--freqs", "5", "--force")
    assert res.exit_code == 2 and "is a folder" in res.stderr


def test_info_group(tmp_path):
    f = ROOT / "datasets" / "sweep.h5"
    res = run("info", f, "--group", "dwell_07Hz", "--json")
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    assert [r["name"] for r in doc["records"]] == ["dwell_07Hz"]
    assert doc["records"][0]["frequency_hz"] == 7.0
    res = run("info", f, "--group", "dwell_99Hz")
    assert res.exit_code == 3 and "dwell_99Hz" in res.stderr


def _run_quiet(*args):
    """Invoke with every Python warning recorded."""
    import warnings

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = run(*args)
    return res, [str(w.message) for w in caught]


def test_simulate_sweep_records_the_true_cycle_count(tmp_path):
    # review 3: 3.1 Hz at 1 kHz kept 1290 samples = 3.999 cycles while the record said 4.
    # A cycle of 3.1 Hz is 10000/31 samples, so whole cycles span whole samples only every
    # 31 cycles (10 s), far more than twice the 4 cycles a 1 s dwell needs.
    out = tmp_path / "sw.h5"
    res, caught = _run_quiet("simulate", "sweep", out, "--freqs", "3,3.1", "--dwell", 1,
                             "--settle", 0.5)
    assert res.exit_code == 0 and caught == [], (res.output, caught)
    r3, r31 = read_records(out)
    assert (r3.n, r3.attrs["cycles"]) == (1000, 3)  # 3 cycles of 3 Hz: 1000 samples exactly
    assert r31.n == 1290 and r31.attrs["cycles"] == pytest.approx(3.999, abs=1e-12)
    for r in (r3, r31):  # the attribute is what the record holds
        assert r.attrs["cycles"] == pytest.approx(r.n * r.frequency_hz / r.sample_rate_hz,
                                                  abs=1e-12)
    # notes go to stderr, stdout holds results only
    assert "note:" not in res.stdout
    notes = [ln for ln in res.stderr.splitlines() if ln.startswith("note:")]
    assert len(notes) == 1 and len(res.stderr.splitlines()) == 1, res.stderr
    assert all(s in notes[0] for s in ("dwell_3.1Hz", "3.1 Hz", "3.999 cycles", "31 cycles",
                                        "--dwell 10"))
    # the dwell the note names does give whole cycles spanning whole samples
    out2 = tmp_path / "sw10.h5"
    res, caught = _run_quiet("simulate", "sweep", out2, "--freqs", "3.1", "--dwell", 10,
                             "--settle", 0.5)
    assert res.exit_code == 0 and "note:" not in res.stdout and caught == []
    (r,) = read_records(out2)
    assert (r.n, r.attrs["cycles"]) == (10000, 31)


def test_simulate_sweep_float_step_gives_exact_decimal_frequencies(tmp_path):
    # review 19: np.arange stored 3.3000000000000003 Hz
    out = tmp_path / "grid.h5"
    res, caught = _run_quiet("simulate", "sweep", out, "--freqs", "3:4:0.1", "--dwell", 0.5,
                             "--settle", 0)
    assert res.exit_code == 0 and caught == [], res.output
    recs = sorted(read_records(out), key=lambda r: r.frequency_hz)  # groups read by name
    want = [float(f"3.{i}") for i in range(10)] + [4.0]
    assert [r.frequency_hz for r in recs] == want
    assert [json.loads(r.attrs["generator"])["frequency_hz"] for r in recs] == want
    assert [r.name for r in recs] == ["dwell_03Hz", *[f"dwell_3.{i}Hz" for i in range(1, 10)],
                                      "dwell_04Hz"]
    out = tmp_path / "grid2.h5"
    res = run("simulate", "sweep", out, "--freqs", "2.05:2.8:0.25", "--dwell", 0.5, "--settle", 0)
    assert res.exit_code == 0, res.output
    assert sorted(r.frequency_hz for r in read_records(out)) == [2.05, 2.3, 2.55, 2.8]


@pytest.mark.parametrize("freqs,needle", [("3:4:1e-9", "dwells"), ("3:nan:1", "finite"),
                                          ("5:3:1", "STOP")])
def test_simulate_sweep_bad_grid_exit_2(tmp_path, monkeypatch, freqs, needle):
    monkeypatch.chdir(tmp_path)
    res, caught = _run_quiet("simulate", "sweep", "x.h5", "--freqs", freqs)
    assert res.exit_code == 2 and caught == [], res.output
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("qcar-id: error:") and needle in lines[0]
    assert freqs in lines[0] and not (tmp_path / "x.h5").exists()


def test_simulate_sweep_two_frequencies_one_name_exit_2(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    res, caught = _run_quiet("simulate", "sweep", "x.h5", "--freqs", "3.1,3.1000001")
    assert res.exit_code == 2 and caught == [], res.output
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "dwell_3.1Hz" in lines[0] and "3.1000001" in lines[0]
    assert not (tmp_path / "x.h5").exists()


@pytest.mark.parametrize("cmd", ["random", "sweep", "road"])
def test_simulate_checks_the_output_folder_before_simulating(tmp_path, monkeypatch, cmd):
    import qcar_id.simulate

    def boom(*a, **k):
        raise AssertionError("simulated before the output was checked")

    for fn in ("random_record", "sweep_records", "road_record"):
        monkeypatch.setattr(qcar_id.simulate, fn, boom)
    res, caught = _run_quiet("simulate", cmd, tmp_path / "no_dir" / "x.h5")
    assert res.exit_code == 2 and caught == [], res.output
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "no_dir" in lines[0] and "does not exist" in lines[0]
    res, _ = _run_quiet("simulate", cmd, tmp_path, "--force")
    assert res.exit_code == 2 and "is a folder" in res.stderr


@pytest.mark.parametrize("argv, words", [
    (["bogus"], ["No such command", "'qcar-id --help'"]),
    (["fit"], ["Missing argument", "'qcar-id fit --help'"]),
    (["fit", "x.h5", "--nope"], ["No such option: --nope", "'qcar-id fit --help'"]),
    (["simulate", "random", "x.h5", "--seed", "abc"], ["Invalid value for '--seed'", "'qcar-id simulate random --help'"]),
])
def test_parse_errors_are_one_line_exit_2(argv, words):
    # as a real process: the console script's standalone mode, not only CliRunner
    proc = subprocess.run([sys.executable, "-m", "qcar_id", *argv], capture_output=True, text=True,
                          cwd=ROOT, env=ENV)
    assert proc.returncode == 2 and proc.stdout == ""
    lines = proc.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("qcar-id: error: "), proc.stderr
    assert all(w in lines[0] for w in words), lines[0]


def test_every_command_help_ends_with_the_exit_codes():
    import typer

    root = typer.main.get_command(app)

    def leaves(group, path):
        for name, cmd in group.commands.items():
            if hasattr(cmd, "commands"):
                yield from leaves(cmd, [*path, name])
            else:
                yield [*path, name]

    paths = list(leaves(root, []))
    assert len(paths) >= 15, paths
    runner = CliRunner()
    for path in paths:
        res = runner.invoke(app, [*path, "--help"])
        assert res.exit_code == 0 and "Exit codes" in res.output, path
