"""What a new user still broke (issue 24): each case as a test that failed before the fix."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from qcar_id.cli import app

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "datasets"
RUN1 = DATA / "rig_csv" / "run1.csv"
MAP = ["--map", "a_s=acc_body_g", "--map", "a_u=acc_wheel_g", "--map", "w=actuator_mm"]
LONG = "x" * 300  # a file name longer than any file system's 255 bytes
runner = CliRunner()


def _cli(*args, cwd=None, preexec_fn=None):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run([sys.executable, "-m", "qcar_id", *args], capture_output=True,
                          text=True, cwd=cwd or ROOT, env=env, timeout=600,
                          preexec_fn=preexec_fn)


def _one_line(res, code, *words):
    """The user's mistake: exit ``code``, one stderr line naming each of ``words``."""
    assert res.exit_code == code, (res.exit_code, res.output)
    err = res.stderr.strip()
    assert "\n" not in err and err.startswith("qcar-id: error:"), err
    assert "internal error" not in err
    for w in words:
        assert w in err, (w, err)


# --- item 1: every OSError on an output is one line naming the path, before the work ------

def _outputs(tmp_path):
    """Unwritable outputs that fail for root too: a name too long, a folder where the parent
    is a regular file, a folder in /proc (no file can be made there)."""
    afile = tmp_path / "afile"
    afile.write_text("")
    return {"long": tmp_path / f"{LONG}.out", "under_file": afile / "sub" / "o.out",
            "proc": Path("/proc/o.out")}


@pytest.mark.parametrize("kind", ["long", "under_file", "proc"])
@pytest.mark.parametrize("cmd", ["fit", "import", "evaluate", "validate", "simulate"])
def test_an_output_that_cannot_be_written_is_one_line_before_the_work(tmp_path, kind, cmd):
    out = _outputs(tmp_path)[kind]
    rec = str(DATA / "rig_random.h5")
    args = {
        "fit": ["fit", rec, "--out", str(out.with_suffix(".json"))],
        "import": ["import", str(RUN1), "-o", str(out.with_suffix(".h5")), *MAP],
        "evaluate": ["evaluate", rec, "--csv", str(out.with_suffix(".csv"))],
        "validate": ["validate", rec, rec, "--csv", str(out.with_suffix(".csv"))],
        "simulate": ["simulate", "random", str(out.with_suffix(".h5")), "--duration", "2"],
    }[cmd]
    res = runner.invoke(app, args)
    _one_line(res, 2, out.parent.name if kind == "under_file" else out.stem[:40])
    assert res.stdout == ""  # refused before any result was printed
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile"]  # nothing left behind


@pytest.mark.parametrize("kind", ["long", "under_file", "proc"])
def test_report_checks_its_folder_before_the_first_section(tmp_path, monkeypatch, kind):
    monkeypatch.chdir(ROOT)  # the default --data, datasets/rig_random.h5
    out = _outputs(tmp_path)[kind].with_suffix("")
    res = runner.invoke(app, ["report", "--out", str(out), "--no-sweep"])
    _one_line(res, 2, out.name[:40])
    assert "done" not in res.stderr  # no section ran


@pytest.mark.slow
def test_a_full_disk_while_writing_is_one_line_and_leaves_no_temporary_file(tmp_path):
    """A file-size limit (RLIMIT_FSIZE, which binds root too) makes the write fail with
    EFBIG part way, as a full disk does with ENOSPC."""
    import resource
    import signal

    def limit():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # EFBIG instead of the signal
        resource.setrlimit(resource.RLIMIT_FSIZE, (100_000, 100_000))

    out = tmp_path / "e.csv"
    res = _cli("evaluate", str(DATA / "rig_random.h5"), "--csv", str(out), preexec_fn=limit)
    assert res.returncode == 2, res.stderr
    err = res.stderr.strip()
    assert "\n" not in err and str(out) in err and "File too large" in err, err
    assert list(tmp_path.iterdir()) == []


# --- item 3: every integer and float option is range-checked, one line, exit 2 -------------

@pytest.mark.parametrize("args, word", [
    (["fit", "R", "--max-iter", "0"], "--max-iter"),
    (["fit", "R", "--max-iter", "2147483648"], "--max-iter"),
    (["fit", "R", "--max-iter", "4294967296"], "--max-iter"),  # was: 0 iterations, "units"
    (["fit", "R", "--starts", "0"], "--starts"),
    (["fit", "R", "--starts-seed", "-1"], "--starts-seed"),
    (["batch", "fit", "R", "--max-iter", "4294967296"], "--max-iter"),
    (["import", str(RUN1), "-o", "o.h5", *MAP, "--fs", "1e308"], "--fs"),
    (["import", str(RUN1), "-o", "o.h5", *MAP, "--fs", "0.5"], "--fs"),
    (["simulate", "random", "o.h5", "--duration", "inf"], "--duration"),
    (["simulate", "random", "o.h5", "--oversample", "100000"], "--oversample"),
    (["simulate", "random", "o.h5", "--fs", "2e6"], "--fs"),
    (["evaluate", "R", "--break-hz", "0"], "--break-hz"),
    (["evaluate", "R", "--road-order", "0"], "--road-order"),
    (["frf", "random", "R", "--nperseg", "1"], "--nperseg"),
])
def test_a_number_option_out_of_range_is_one_line_exit_2(tmp_path, monkeypatch, args, word):
    monkeypatch.chdir(tmp_path)
    args = [str(DATA / "rig_random.h5") if a == "R" else a for a in args]
    res = runner.invoke(app, args)
    _one_line(res, 2, word)
    assert list(tmp_path.iterdir()) == []


def test_every_number_option_of_every_command_is_range_checked():
    """No integer option takes 2**31 (IPOPT's int, numpy's seeds) and no float option NaN."""
    import typer

    from qcar_id.cli import COMMANDS, build_command

    def leaves(cmd, path):
        if hasattr(cmd, "commands"):
            for n, c in cmd.commands.items():
                yield from leaves(c, (*path, n))
        else:
            yield path, cmd

    n = 0
    for name in COMMANDS:
        for path, cmd in leaves(build_command(name), (name,)):
            ctx = typer.Context(cmd, info_name=" ".join(path))
            for p in cmd.params:
                ann = str(getattr(getattr(p, "type_descriptor", None), "annotation", ""))
                if "bool" in ann or not ("int" in ann or "float" in ann):
                    continue
                bad = "2147483648" if "int" in ann else "nan"
                conv = p._runtime_param if p._runtime_param is not None else None
                assert conv is not None, (path, p.name)
                if p.opts and p.opts[-1] in ("--lag", "--skip", "--harmonics", "--coherence-min"):
                    continue  # the library's own check, with its message (tests elsewhere)
                with pytest.raises(typer.BadParameter):
                    conv.coerce(bad, p, ctx)
                n += 1
    assert n > 100, n


# --- item 4: rates outside 1 Hz-1 MHz refused; --fs against a time column unless forced -----

def test_an_fs_that_contradicts_the_time_column_is_refused_unless_forced(tmp_path):
    out = tmp_path / "r.h5"
    res = runner.invoke(app, ["import", str(RUN1), "-o", str(out), *MAP, "--fs", "1000"])
    _one_line(res, 2, "1000 Hz", "time_s", "500 Hz", "--force-fs")
    assert not out.exists()
    ok = runner.invoke(app, ["import", str(RUN1), "-o", str(out), *MAP, "--fs", "500"])
    assert ok.exit_code == 0, ok.output  # agrees with the column: accepted
    out.unlink()
    forced = runner.invoke(app, ["import", str(RUN1), "-o", str(out), *MAP, "--fs", "1000",
                                 "--force-fs"])
    assert forced.exit_code == 0, forced.output
    import h5py

    with h5py.File(out) as f:
        assert f.attrs["sample_rate_hz"] == 1000.0


def test_a_rate_from_the_time_column_outside_1_hz_to_1_mhz_is_refused(tmp_path):
    # a time column in ms, named as seconds: 500 Hz read as 0.5 Hz
    lines = [ln for ln in RUN1.read_text().splitlines() if not ln.startswith("#")]
    rows = [lines[0]] + [",".join([f"{float(r.split(',')[0]) * 1000:g}", *r.split(",")[1:]])
                         for r in lines[1:]]
    src = tmp_path / "ms.csv"
    src.write_text("\n".join(rows) + "\n")
    res = runner.invoke(app, ["import", str(src), "-o", str(tmp_path / "r.h5"), *MAP])
    _one_line(res, 3, "ms.csv", "0.5 Hz", "1 Hz", "ms")


def test_a_record_stored_with_an_absurd_rate_is_refused_when_read(tmp_path):
    import h5py
    import numpy as np

    f = tmp_path / "big.h5"
    with h5py.File(f, "w") as h:
        h.attrs["sample_rate_hz"] = 1e308
        for ch in ("a_s", "a_u", "w"):
            h[ch] = np.zeros(100)
    for cmd in (["fit", str(f)], ["evaluate", str(f)], ["info", str(f)]):
        _one_line(runner.invoke(app, cmd), 3, "big.h5", "1e+308")


# --- item 5: an absurd sample named; no raw numpy warning reaches the user ----------------

def _with_sample(tmp_path, value, name="o.h5"):
    import shutil

    import h5py

    f = tmp_path / name
    shutil.copy(DATA / "rig_random.h5", f)
    with h5py.File(f, "r+") as h:
        h["a_s"][500] = value
        fs = float(h.attrs["sample_rate_hz"])
    return f, fs


@pytest.mark.parametrize("cmd", [["fit"], ["evaluate"], ["frf", "random"], ["info"]])
def test_a_1e300_sample_is_named_by_channel_sample_and_time(tmp_path, cmd):
    f, fs = _with_sample(tmp_path, 1e300)
    res = runner.invoke(app, [*cmd, str(f)])
    _one_line(res, 3, "o.h5", "a_s", "1e+300", "sample 500", f"t = {500 / fs:g} s")
    assert "RuntimeWarning" not in res.stderr and res.stdout == ""


def test_a_spike_is_a_data_check_finding_and_the_first_cause_of_a_poor_fit(tmp_path):
    from qcar_id.checks import check_records
    from qcar_id.records import read_records

    f, fs = _with_sample(tmp_path, 1e6)  # 1e6 m/s^2: within the absurd limit, far out of scale
    found = [x for x in check_records(read_records(f)) if x.check == "outlier"]
    assert len(found) == 1 and found[0].channel == "a_s" and found[0].value == 1e6
    assert "sample 500" in found[0].message and f"t = {500 / fs:g} s" in found[0].message
    res = runner.invoke(app, ["fit", str(f)])
    assert res.exit_code == 0, res.output
    assert "(1) a corrupt sample: a_s: sample 500" in res.stderr
    # the same record without the spike: no finding (the check is silent on clean data)
    clean = read_records(DATA / "rig_random.h5")
    assert [x for x in check_records(clean) if x.check == "outlier"] == []


def test_a_numerical_warning_is_one_clean_note_once():
    import contextlib
    import io
    import warnings

    import numpy as np

    from qcar_id.cli import _clean_warnings

    err = io.StringIO()
    with contextlib.redirect_stderr(err), _clean_warnings(False):
        for _ in range(3):
            np.array([1e300]) * 1e300  # numpy's own RuntimeWarning, three times
        warnings.warn("overflow encountered in multiply", RuntimeWarning, stacklevel=1)
    lines = err.getvalue().splitlines()
    assert lines == ["note: numerical warning (RuntimeWarning: overflow encountered in multiply); "
                     "a result may hold inf or nan"], lines
    # restored after the command
    assert not isinstance(getattr(warnings.showwarning, "__self__", None), _clean_warnings)


# --- item 8: a file of the wrong kind is named as what it is ------------------------------

def test_a_record_where_the_fit_belongs_is_named_a_record(tmp_path):
    rec, other = str(DATA / "rig_random.h5"), str(DATA / "clean_random.h5")
    _one_line(runner.invoke(app, ["validate", rec, other]), 3,
              f"{rec} is a record, not a fit or parameter file")
    _one_line(runner.invoke(app, ["evaluate", rec, "--params", other]), 3,
              f"{other} is a record, not a fit or parameter file")
    _one_line(runner.invoke(app, ["fit", rec, "--initial", other]), 3, "is a record, not a fit")
    toml = str(DATA / "rig_csv" / "rig.toml")
    _one_line(runner.invoke(app, ["simulate", "random", str(tmp_path / "x.h5"), "--params",
                                  toml]), 3, f"{toml} is a channel map, not a fit or parameter")


def test_a_fit_or_a_table_where_the_record_belongs_is_named(tmp_path):
    fitted = tmp_path / "fit.json"
    fitted.write_text('{"schema": "qcar-id.fit/1", "parameters": {}}')
    _one_line(runner.invoke(app, ["fit", str(fitted)]), 3,
              f"{fitted} is a fit result, not a record")
    _one_line(runner.invoke(app, ["evaluate", str(RUN1)]), 3,
              f"{RUN1} is a text table, not a record", "qcar-id import")
    _one_line(runner.invoke(app, ["import", str(RUN1), "-o", str(tmp_path / "r.h5"), "--config",
                                  str(DATA / "rig_random.h5")]), 3,
              "rig_random.h5 is a record, not a TOML channel map")


# --- items 10, 12, 13, 15, 11 -------------------------------------------------------------

@pytest.mark.parametrize("args, words", [
    (["validate", "thesis", "R", "--detrend", "--no-detrend"], ("--detrend", "--no-detrend")),
    (["evaluate", str(DATA / "sweep.h5"), "--steady-state", "--from-rest"],
     ("--steady-state", "--from-rest")),
    (["evaluate", "R", "--road", "iso8608"], ("--road", "--estimator kalman")),
    (["evaluate", "R", "--lag", "0.1"], ("--lag", "--estimator kalman")),
    (["fit", "R", "--domain", "frequency", "--hold", "tustin"], ("--hold", "frequency")),
    (["import", str(RUN1), "-o", "o.h5", "--map", "a_s=acc_body_g", "--map", "a_u=acc_body_g",
      "--map", "w=actuator_mm"], ("acc_body_g", "a_s and a_u")),
])
def test_conflicting_options_are_a_usage_error(tmp_path, monkeypatch, args, words):
    monkeypatch.chdir(tmp_path)
    res = runner.invoke(app, [str(DATA / "rig_random.h5") if a == "R" else a for a in args])
    _one_line(res, 2, *words)
    assert list(tmp_path.iterdir()) == []


def test_kalman_options_with_the_kalman_estimator_still_work():
    res = runner.invoke(app, ["evaluate", str(DATA / "rig_random.h5"), "--estimator", "kalman",
                              "--road", "iso8608", "--json"])
    assert res.exit_code == 0, res.output


def test_the_readme_outputs_in_the_checkout_are_ignored_by_git():
    import re
    import shutil

    if shutil.which("git") is None or not (ROOT / ".git").exists():
        pytest.skip("not a git checkout")
    readme = (ROOT / "README.md").read_text()
    blocks = re.findall(r"```bash\n(.*?)```", readme, flags=re.S)
    outs = {m for b in blocks for m in re.findall(r"(?:--out|-o) (\S+)", b)
            if not m.startswith(("$", "/", '"'))}
    assert {"fit.json", "run1.h5", "run1_fit.json"} <= outs, outs
    for name in sorted(outs):
        r = subprocess.run(["git", "check-ignore", "-q", name], cwd=ROOT)
        assert r.returncode == 0, f"{name}: written by the README, not ignored by git"


def test_a_utf16_csv_is_read_as_text(tmp_path):
    import h5py
    import numpy as np

    text = RUN1.read_text()
    outs = []
    for enc, raw in (("bom", text.encode("utf-16")), ("le", text.encode("utf-16-le")),
                     ("be", b"\xfe\xff" + text.encode("utf-16-be"))):
        src = tmp_path / f"{enc}.csv"
        src.write_bytes(raw)
        out = tmp_path / f"{enc}.h5"
        res = runner.invoke(app, ["import", str(src), "-o", str(out), *MAP])
        assert res.exit_code == 0, res.output
        with h5py.File(out) as f:
            outs.append(np.asarray(f["a_s"]))
    ref = tmp_path / "ref.h5"
    assert runner.invoke(app, ["import", str(RUN1), "-o", str(ref), *MAP]).exit_code == 0
    with h5py.File(ref) as f:
        for a in outs:
            np.testing.assert_array_equal(a, f["a_s"])


def test_report_checks_the_sweep_before_the_first_section(tmp_path, monkeypatch):
    monkeypatch.chdir(ROOT)  # the default --data, datasets/rig_random.h5
    res = runner.invoke(app, ["report", "--sweep", str(DATA / "rig_random.h5"), "--quick",
                              "--out", str(tmp_path / "rep")])
    _one_line(res, 3, "rig_random.h5", "not a sine")
    assert "done" not in res.stderr and not (tmp_path / "rep").exists()


@pytest.mark.parametrize("cmd", [["fit"], ["batch", "fit"], ["batch", "evaluate"],
                                 ["batch", "info"]])
def test_a_missing_file_is_exit_3_in_a_batch_as_in_fit(tmp_path, cmd):
    extra = ["-o", str(tmp_path / "b")] if cmd[0] == "batch" else []
    _one_line(runner.invoke(app, [*cmd, str(tmp_path / "nope.h5"), *extra]), 3, "nope.h5")


# --- item 16: the verdict knows rigs of every scale ----------------------------------------

#: A tabletop rig (about 1.9 kg sprung, 1 kg unsprung plate), SI units.
TABLETOP = dict(m_s=1.82, m_u=0.97, k_s=2597.0, k_u=3262.0, b_s=23.9, b_u=0.01, b_sf=7.7)


def test_tabletop_parameters_are_a_quarter_car():
    import numpy as np

    from qcar_id.fit.verdict import implausible
    from qcar_id.params import QuarterCarParams

    p = QuarterCarParams(**TABLETOP)
    # the modes, independently: the undamped eigenfrequencies of M^-1 K (closed form, 2 dof)
    M = np.diag([p.m_s, p.m_u])
    K = np.array([[p.k_s, -p.k_s], [-p.k_s, p.k_s + p.k_u]])
    f = np.sort(np.sqrt(np.linalg.eigvals(np.linalg.solve(M, K)).real)) / (2 * np.pi)
    assert 1 < f[0] < f[1] < 250  # within the band of a 500 Hz record
    assert implausible(p, fs_hz=500.0) == []
    # a mode the record cannot sample is no plausible fit of it
    assert any("sampled band" in o for o in implausible(p, fs_hz=2.2 * f[0]))


@pytest.mark.slow
def test_a_correct_tabletop_record_is_not_judged_poor_nor_blamed_on_units():
    """A record simulated by the package from tabletop parameters at 500 Hz, fitted from the
    right start and with --wide from the thesis car's: good, no plausibility reason, no units
    cause (it was "poor: mass ratio 0.533 ... (1) units")."""
    from qcar_id.fit import FitOptions, fit_records
    from qcar_id.params import QuarterCarParams
    from qcar_id.simulate import RandomSettings, SensorSettings, random_record

    p = QuarterCarParams(**TABLETOP)
    rec = random_record(p, RandomSettings(duration_s=60.0, fs=500.0, seed=3),
                        SensorSettings(noise=0.01))
    for opts in (FitOptions(initial=p), FitOptions(wide=True)):
        q = fit_records(rec, opts).to_dict()["quality"]
        assert q["verdict"] == "good", q
        assert not any("no quarter car" in r for r in q["reasons"])
        assert not any(c.startswith("units") for c in q["causes"])


# --- item 6: a simulation larger than the free disk is refused before it starts -----------

@pytest.mark.parametrize("kind", ["random", "road"])
def test_a_simulation_larger_than_the_free_disk_is_refused_at_once(tmp_path, kind):
    import shutil

    from qcar_id.simulate import record_bytes

    out = tmp_path / "x.h5"
    free = shutil.disk_usage(tmp_path).free
    duration = 10 * free / record_bytes(1000.0)  # ten times the free space at 1 kHz
    assert duration <= 1e9, "a disk this large needs a longer --duration than allowed"
    res = runner.invoke(app, ["simulate", kind, str(out), "--duration", f"{duration:.6g}"])
    _one_line(res, 2, str(out), "free")
    assert list(tmp_path.iterdir()) == []


def test_the_size_estimate_is_close_to_a_written_record(tmp_path):
    from qcar_id.simulate import record_bytes

    out = tmp_path / "r.h5"
    assert runner.invoke(app, ["simulate", "random", str(out), "--duration", "60"]).exit_code == 0
    assert 0.8 < out.stat().st_size / record_bytes(60_000) < 1.25


# --- item 7: import says what it assumed, and warns at a rate no rig has ------------------

def _retimed(tmp_path, name, interval):
    lines = [ln for ln in RUN1.read_text().splitlines() if not ln.startswith("#")]
    head = "time," + lines[0].split(",", 1)[1]  # no unit in the time column's name
    rows = [f"{k * interval:g}," + r.split(",", 1)[1] for k, r in enumerate(lines[1:])]
    src = tmp_path / name
    src.write_text("\n".join([head, *rows]) + "\n")
    return src


def test_import_prints_the_time_base_it_assumed(tmp_path):
    res = runner.invoke(app, ["import", str(RUN1), "-o", str(tmp_path / "r.h5"), *MAP])
    assert res.exit_code == 0, res.output
    line = next(ln for ln in res.stdout.splitlines() if ln.strip().startswith("time"))
    assert "time column 'time_s'" in line and "(s)" in line and "0.002 s" in line
    assert "500 Hz" in line and "20 s" in line
    src = _retimed(tmp_path, "t.csv", 0.002)
    res = runner.invoke(app, ["import", str(src), "-o", str(tmp_path / "t.h5"), *MAP])
    assert res.exit_code == 0, res.output
    assert "(s, assumed: no unit in its name or the map)" in res.stdout
    assert "warning:" not in res.stderr  # 500 Hz: a rig's rate


def test_import_warns_at_a_rate_under_20_hz_and_at_an_interval_that_looks_like_ms(tmp_path):
    src = _retimed(tmp_path, "ms.csv", 1.0)  # a 1 kHz record with its time in ms
    res = runner.invoke(app, ["import", str(src), "-o", str(tmp_path / "a.h5"), *MAP])
    assert res.exit_code == 0, res.output
    warns = [ln for ln in res.stderr.splitlines() if ln.startswith("warning:")]
    assert any("1 Hz is implausible for a rig" in w for w in warns), warns
    assert any("looks like 1 ms read as seconds" in w and 'units = "ms"' in w for w in warns)
    src = _retimed(tmp_path, "slow.csv", 0.1)  # 10 Hz: slow, not a ms column
    res = runner.invoke(app, ["import", str(src), "-o", str(tmp_path / "b.h5"), *MAP])
    warns = [ln for ln in res.stderr.splitlines() if ln.startswith("warning:")]
    assert len(warns) == 1 and "10 Hz is implausible" in warns[0], warns


# --- item 18: the quick subset covers every test module -----------------------------------

def test_every_test_module_has_tests_outside_the_slow_mark():
    """``pytest -m "not slow"`` (README) runs something of every module: no module is slow
    as a whole, and each has a test function without the mark."""
    import ast

    def slow(dec):
        return "mark.slow" in ast.unparse(dec)

    for path in sorted((ROOT / "tests").glob("test_*.py")):
        tree = ast.parse(path.read_text())
        assert not any(isinstance(n, ast.Assign) and any(getattr(t, "id", "") == "pytestmark"
                                                         for t in n.targets)
                       and "slow" in ast.unparse(n.value) for n in tree.body), path.name
        quick = [n.name for n in ast.walk(tree) if isinstance(n, ast.FunctionDef)
                 and n.name.startswith("test_") and not any(slow(d) for d in n.decorator_list)]
        assert quick, f"{path.name}: every test is marked slow"
