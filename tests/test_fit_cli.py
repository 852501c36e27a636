"""qcar-id fit through the CLI: usage errors before the fit, exit-4 message, provenance."""

from __future__ import annotations

import json
import os
import re
import shlex
from pathlib import Path

import pytest
from typer.testing import CliRunner

from qcar_id.cli import app
from qcar_id.params import PARAM_NAMES, load_params
from qcar_id.records import write_records
from qcar_id.simulate import RandomSettings, random_record

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def rec_path(tmp_path_factory):
    path = tmp_path_factory.mktemp("fitcli") / "r.h5"
    write_records(path, random_record(load_params("thesis"), RandomSettings(duration_s=4, seed=8)))
    return path


def _one_error_line(res) -> str:
    """The single ``qcar-id: error:`` line on stderr (no traceback, nothing else but the
    report's own ``warning:`` / ``note:`` lines, which go to stderr: stdout holds results)."""
    lines = [ln for ln in res.stderr.strip().splitlines()
             if not ln.startswith(("warning: ", "note: "))]
    assert len(lines) == 1, res.stderr
    assert lines[0].startswith("qcar-id: error: "), res.stderr
    assert "Traceback" not in res.output
    return lines[0]


@pytest.fixture
def fit_calls(monkeypatch):
    """Counts calls of the library fit, so a test can check a usage error comes first."""
    import qcar_id.fit

    calls = []
    real = qcar_id.fit.fit_records

    def counted(*a, **k):
        calls.append(1)
        return real(*a, **k)

    monkeypatch.setattr(qcar_id.fit, "fit_records", counted)
    return calls


@pytest.mark.parametrize("opt", ["--out", "--plot"])
def test_missing_output_folder_is_a_usage_error_before_the_fit(rec_path, tmp_path, fit_calls, opt):
    target = tmp_path / "no_such_dir" / ("f.json" if opt == "--out" else "f.png")
    res = CliRunner().invoke(app, ["fit", str(rec_path), opt, str(target)])
    assert res.exit_code == 2
    line = _one_error_line(res)
    assert str(target.parent) in line and "does not exist" in line
    assert fit_calls == []  # refused before fitting, not after
    assert not target.parent.exists()


def test_output_that_is_a_folder_is_a_usage_error_before_the_fit(rec_path, tmp_path, fit_calls):
    res = CliRunner().invoke(app, ["fit", str(rec_path), "--out", str(tmp_path)])
    assert res.exit_code == 2
    assert "is a folder" in _one_error_line(res)
    assert fit_calls == []


@pytest.mark.slow
def test_failed_fit_message_says_whether_the_result_was_written(rec_path, tmp_path):
    runner = CliRunner()
    res = runner.invoke(app, ["fit", str(rec_path), "--max-iter", "1"])
    assert res.exit_code == 4
    line = _one_error_line(res)
    assert "IPOPT did not succeed" in line and "written" not in line.replace("not written", "")
    assert "NOT CONVERGED" in res.stdout  # the report is still printed
    out = tmp_path / "fail.json"
    res = runner.invoke(app, ["fit", str(rec_path), "--max-iter", "1", "--out", str(out)])
    assert res.exit_code == 4
    line = _one_error_line(res)
    assert str(out) in line and "marked failed" in line
    assert json.loads(out.read_text())["solver"]["success"] is False


@pytest.mark.parametrize("band, bad", [("0:1e6", "1e+06"), ("600:700", "700"), ("0.5:501", "501")])
def test_band_above_nyquist_is_a_usage_error(rec_path, fit_calls, band, bad):
    res = CliRunner().invoke(app, ["fit", str(rec_path), "--domain", "frequency", "--band", band])
    assert res.exit_code == 2
    line = _one_error_line(res)
    assert "Nyquist" in line and "500 Hz" in line and bad in line  # names the limit and the value


def test_band_at_nyquist_and_from_zero_still_fits(rec_path):
    res = CliRunner().invoke(app, ["fit", str(rec_path), "--domain", "frequency", "--band", "0:500",
                                   "--initial", "thesis", "--json"])
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout)["solver"]["success"] is True


def test_all_parameters_fixed_is_a_usage_error(rec_path):
    args = ["fit", str(rec_path)]
    for n in PARAM_NAMES:
        args += ["--fix", n]
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 2
    line = _one_error_line(res)
    assert "all seven parameters" in line and "converged" not in res.output
    # the same through collapsed bounds
    p0 = load_params("thesis-initial")
    args = ["fit", str(rec_path)]
    for n in PARAM_NAMES:
        v = getattr(p0, n)
        args += ["--bound", f"{n}={v!r}:{v!r}"]
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 2 and "all seven parameters" in _one_error_line(res)


def test_provenance_records_the_real_command_line(rec_path, tmp_path):
    out = tmp_path / "fit.json"
    args = ["fit", str(rec_path), "--initial", "thesis", "--bound", "k_s=10%", "--out", str(out)]
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 0, res.output
    doc = json.loads(out.read_text())
    assert doc["provenance"]["command"] == " ".join(shlex.quote(a) for a in ["qcar-id", *args])


def _ratios_from(res):
    from qcar_id.params import QuarterCarParams

    assert res.exit_code == 0, res.output
    return QuarterCarParams.from_mapping(json.loads(res.stdout)["parameters"]).ratios()


@pytest.mark.slow
def test_a_changed_symbolic_function_never_loads_a_stale_compiled_object(rec_path, tmp_path, monkeypatch):
    """Review 17: the compiled-function cache is keyed by the function itself, not its shape.

    Through the CasADi per-bin function: the fit's evaluator where the hand-written C loop
    (qcar_id/fit/_fdpass.py, cached by its source text) does not compile."""
    from qcar_id.fit import _compile, _fdpass, freqdomain

    if _compile._compiler() is None:
        pytest.skip("no C compiler: nothing is compiled, so nothing can be stale")
    monkeypatch.delenv("QCAR_ID_NO_COMPILE", raising=False)
    monkeypatch.setattr(_fdpass, "bin_pass", lambda *args: None)
    monkeypatch.setenv("QCAR_ID_CACHE", str(tmp_path / "cache"))
    args = ["fit", str(rec_path), "--domain", "frequency", "--initial", "thesis", "--json"]
    real = freqdomain.frf_sx

    def older_model(th, omega, inputs, channels):  # an "earlier version" of the symbolic step
        out = real(th, omega, inputs, channels)
        out["a_s"] = out["a_s"] * 1.05
        return out

    def fresh_process():
        for name in ("_FN_CACHE", "_RJ_CACHE", "_EV_CACHE"):
            monkeypatch.setattr(freqdomain, name, {})
        monkeypatch.setattr(_compile, "_LOADED", {})

    fresh_process()
    monkeypatch.setattr(freqdomain, "frf_sx", older_model)
    stale = _ratios_from(CliRunner().invoke(app, args))  # compiles the older step into the cache
    assert list((tmp_path / "cache").glob("*.so"))
    fresh_process()
    monkeypatch.setattr(freqdomain, "frf_sx", real)
    now = _ratios_from(CliRunner().invoke(app, args))
    truth = load_params("thesis").ratios()
    assert max(abs(now[k] / truth[k] - 1) for k in truth) < 1e-3  # 4 s record: 0.013 %
    assert max(abs(stale[k] / truth[k] - 1) for k in truth) > 1e-2  # the older step really differs


def test_multistart_with_an_overflowing_start_is_quiet_and_says_so(rec_path):
    """A wide Latin-hypercube start can overflow the simulation: CasADi's own NaN lines
    and a redrawn progress line must not reach a non-terminal stderr; the result says it."""
    import subprocess
    import sys

    proc = subprocess.run([sys.executable, "-m", "qcar_id", "fit", str(rec_path), "--wide",
                           "--starts", "4"], capture_output=True, text=True, cwd=ROOT,
                          env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert proc.returncode == 0, proc.stderr
    # a log file gets one line per finished start (no CasADi NaN lines, no \r redraws)
    lines = [ln for ln in proc.stderr.splitlines() if not ln.startswith(("note: ", "warning: "))]
    assert "\r" not in proc.stderr and len(lines) == 4, proc.stderr
    # the overflowing start is "failed", not "done ... cost 0.000e+00" (issue 24 item 12)
    assert all(ln.startswith(f"fit: start {k}/4 {'failed' if k == 2 else 'done'}: ")
               for k, ln in enumerate(lines, 1)), lines
    assert "cost 0.000e+00" not in proc.stderr
    assert "multi-start: 4 starts, 3 converged" in proc.stdout
    # the note is the report's, on stderr: stdout holds results only
    assert "note: start 2 of 4: the model's response overflows" in proc.stderr
    assert "note:" not in proc.stdout


def test_readme_headline_command_on_the_shipped_rig_record(monkeypatch):
    """README's first command, `qcar-id fit datasets/rig_random.h5 --wide --detrend`, exactly
    as typed (from the repository root): converged, and the printed fit is the thesis car
    (Table 4-2, the truth rig_random.h5 was simulated from) with it inside the printed
    95 % intervals."""
    monkeypatch.chdir(ROOT)
    res = CliRunner().invoke(app, shlex.split("fit datasets/rig_random.h5 --wide --detrend"))
    assert res.exit_code == 0, res.output
    assert "converged (Solve_Succeeded" in res.stdout and "NOT CONVERGED" not in res.stdout
    truth = load_params("thesis")
    from qcar_id.records import read_record

    assert json.loads(read_record(ROOT / "datasets" / "rig_random.h5").attrs["params"]) == truth.to_dict()
    rows = {}
    for line in res.stdout.splitlines():
        m = re.match(r"^(\w+)\s+(\S+)\s+(\S+)\s+(\S+)\s+(kg|N/m|N s/m)\s*(.*)$", line)
        if m and m.group(1) in PARAM_NAMES:
            rows[m.group(1)] = (float(m.group(3)), float(m.group(4)), m.group(6).strip())
    assert sorted(rows) == sorted(PARAM_NAMES), res.stdout
    for n, (fitted, half95, flag) in rows.items():
        t = getattr(truth, n)
        assert abs(fitted / t - 1) < 5e-3, (n, fitted, t)  # measured 0.18-0.23 % (b_u worst)
        assert abs(fitted - t) <= half95, (n, fitted, half95, t)  # worst b_u: 1.68 of 1.99
        assert flag == "", (n, flag)  # nothing on a bound
    assert "0 of 25 lags outside" in res.stdout  # white residuals on both channels
