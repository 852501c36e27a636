"""``qcar-id frf sweep|random`` through typer's CliRunner."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import _measured as measured
import numpy as np
import pytest
from typer.testing import CliRunner

from qcar_id.cli import app
from qcar_id.params import QuarterCarParams
from qcar_id.records import Record, read_record, write_records
from qcar_id.simulate import sweep_records

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "datasets"
REF_SWEEP = str(DATA / "reference" / "thesis_sweep_clean.h5")
RIG = str(DATA / "rig_random.h5")
CLEAN = str(DATA / "clean_random.h5")
SWEEP = str(DATA / "sweep.h5")


def _run(*args):
    return CliRunner().invoke(app, list(args))


@pytest.mark.slow
def test_sweep_json_csv_plot(tmp_path):
    csv, png = tmp_path / "frf.csv", tmp_path / "frf.png"
    r = _run("frf", "sweep", REF_SWEEP, "--json", "--csv", str(csv), "--plot", str(png),
             "--phase-ref", "F_t")
    assert r.exit_code == 0, r.output
    doc = json.loads(r.stdout)  # --json: the document only
    assert doc["kind"] == "sweep" and len(doc["points"]) == 4 * 17 and len(doc["dwells"]) == 17
    # the independent simulator's dwells against the thesis model (its truth): exact
    # (docs/measured.toml: 3e-10 dB and 2e-9 degrees; measured 2.9e-10 dB, 1.6e-9 deg)
    assert measured.in_band("frf_sweep_reference_db",
                            max(abs(p["magnitude_ratio_db"]) for p in doc["points"]))
    assert measured.in_band("frf_sweep_reference_deg",
                            max(abs(p["phase_diff_deg"]) for p in doc["points"]))
    assert csv.read_text().splitlines()[0].startswith("frequency_hz [Hz],output,magnitude_unit,")
    assert len(csv.read_text().splitlines()) == 1 + 68
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000
    # outputs are not replaced without --force (exit 2), and are with it
    r = _run("frf", "sweep", REF_SWEEP, "--csv", str(csv))
    assert r.exit_code == 2 and "--force" in r.output
    r = _run("frf", "sweep", REF_SWEEP, "--csv", str(csv), "--force")
    assert r.exit_code == 0 and "a_s / w" in r.stdout and f"wrote {csv}\n" in r.stdout


def test_sweep_params_file_changes_the_model(tmp_path):
    pf = tmp_path / "fit.json"
    pf.write_text(QuarterCarParams.preset("thesis").replace(k_u=300000.0).to_json())
    r = _run("frf", "sweep", REF_SWEEP, "--json", "--params", str(pf))
    assert r.exit_code == 0, r.output
    doc = json.loads(r.stdout)
    assert doc["params"]["k_u"] == 300000.0
    assert max(abs(s["max_abs_magnitude_db"]) for s in doc["summary"].values()) > 0.5


@pytest.mark.slow
def test_random_json_and_plot(tmp_path):
    png = tmp_path / "r.png"
    r = _run("frf", "random", RIG, "--json", "--band", "1:20",
             "--plot", str(png))
    assert r.exit_code == 0, r.output
    doc = json.loads(r.stdout)
    assert doc["kind"] == "random" and doc["ft_ac_coupling_hz"] == 0.1
    assert doc["settings"]["nperseg"] == 4096 and doc["settings"]["band_hz"] == [1.0, 20.0]
    pts = doc["points"]
    assert {p["output"] for p in pts} == {"a_s", "a_u", "F_t", "w_dot"}
    assert all(0 <= p["coherence"] <= 1 + 1e-12 and -180 < p["measured"]["phase_deg"] <= 180
               for p in pts)
    assert png.read_bytes()[:4] == b"\x89PNG"


def test_errors_are_one_line_with_exit_codes(tmp_path):
    p = QuarterCarParams.preset("thesis")
    (rec,) = sweep_records(p, freqs_hz=[3.0], settle_s=1.0, dwell_s=3.0)
    short = tmp_path / "short.h5"
    write_records(short, [Record({k: v[:500] for k, v in rec.channels.items()}, 1000.0,
                                 "dwell_03Hz", attrs={"frequency_hz": 3.0})])
    r = _run("frf", "sweep", str(short))
    assert r.exit_code == 3
    assert "short.h5:dwell_03Hz" in r.output and "need at least 3" in r.output
    assert "Traceback" not in r.output and len(r.output.strip().splitlines()) == 1
    no_w = tmp_path / "no_w.h5"
    write_records(no_w, [Record({"a_s": rec["a_s"]}, 1000.0, "dwell_03Hz",
                                attrs={"frequency_hz": 3.0})])
    r = _run("frf", "sweep", str(no_w))
    assert r.exit_code == 3 and "needs channel(s) w" in r.output
    not_sine = tmp_path / "noise.h5"
    rng = np.random.default_rng(0)
    write_records(not_sine, [Record({"w": rng.standard_normal(3000) * 1e-3,
                                     "a_s": rng.standard_normal(3000)}, 1000.0, "d",
                                    attrs={"frequency_hz": 5.0})])
    r = _run("frf", "sweep", str(not_sine))
    assert r.exit_code == 3 and "not a sine" in r.output
    assert _run("frf", "sweep", str(tmp_path / "missing.h5")).exit_code == 3
    assert _run("frf", "random", RIG, "--band", "x").exit_code == 2
    r = _run("frf", "sweep", REF_SWEEP, "--phase-ref", "a_s")
    assert r.exit_code == 2 and "--phase-ref" in r.output


@pytest.mark.parametrize("cmd", [["frf", "--help"], ["frf", "sweep", "--help"],
                                 ["frf", "random", "--help"]])
def test_help(cmd):
    r = _run(*cmd)
    assert r.exit_code == 0 and "Usage" in r.output


def test_cli_import_stays_light():
    code = ("import sys, qcar_id.cli; "
            "print([m for m in ('numpy', 'scipy', 'matplotlib', 'pandas') if m in sys.modules])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert out.stdout.strip() == "[]"


# --- review findings: one error line, right exit code, no traceback, no warnings -----

def _run_quiet(*args):
    """Invoke with every Python warning recorded (a RuntimeWarning is a finding too)."""
    import warnings

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        r = _run(*[str(a) for a in args])
    return r, [str(w.message) for w in caught]


def _one_error(r, caught, code, *needles):
    assert r.exit_code == code, (r.exit_code, r.output)
    assert caught == [], caught
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("qcar-id: error:"), r.stderr
    assert "Traceback" not in r.output and r.stdout == ""
    for s in needles:
        assert s in lines[0], (s, lines[0])
    return lines[0]


def _zeros(path, n=20000, **chans):
    ch = {c: np.zeros(n) for c in ("a_s", "a_u", "w", "w_dot", "F_t")}
    ch.update(chans)
    write_records(path, Record(ch, 1000.0, "/"))
    return path


def test_random_all_zero_w_is_an_input_error(tmp_path):
    # review 5: a NaN table, a RuntimeWarning and exit 0 before
    f = _zeros(tmp_path / "zeros.h5")
    r, caught = _run_quiet("frf", "random", f, "--nperseg", "1024")
    _one_error(r, caught, 3, "zeros.h5", "channel w", "constant")
    # a constant, non-zero w (an offset only) has no excitation either
    f = _zeros(tmp_path / "offset.h5", w=np.full(20000, 1e-3))
    r, caught = _run_quiet("frf", "random", f, "--nperseg", "1024")
    _one_error(r, caught, 3, "offset.h5", "channel w")


def test_a_dead_response_channel_is_left_out_with_a_warning(tmp_path):
    # a flat output channel gave |H| = 0: -inf dB and RuntimeWarnings; now it is left out
    rec = read_record(CLEAN)
    ch = dict(rec.channels)
    ch["a_s"] = np.zeros(rec.n)
    f = tmp_path / "dead_a_s.h5"
    write_records(f, Record(ch, rec.sample_rate_hz, "/"))
    r, caught = _run_quiet("frf", "random", f, "--json", "--band", "1:20")
    assert r.exit_code == 0 and caught == [], (r.output, caught)
    doc = json.loads(r.stdout)
    assert {p["output"] for p in doc["points"]} == {"a_u", "F_t", "w_dot"}
    assert any("a_s" in w and "constant" in w for w in doc["warnings"])
    # the other outputs are unaffected: H1 of the noise-free record within 5 % of the model
    checked = [p for p in doc["points"] if p["output"] == "a_u" and p["coherence"] > 0.95]
    assert len(checked) > 60, len(checked)  # measured 76 of the 77 bins in 1..20 Hz
    for p in checked:
        assert abs(p["magnitude_ratio_db"]) < 0.5, p
    # sweep: the same for one dwell's dead channel
    (dw,) = sweep_records(QuarterCarParams.preset("thesis"), freqs_hz=[5.0], settle_s=1.0,
                          dwell_s=2.0)
    ch = dict(dw.channels)
    ch["a_s"] = np.full(dw.n, 0.3)
    f = tmp_path / "dead_sweep.h5"
    write_records(f, [Record(ch, 1000.0, "dwell_05Hz", attrs={"frequency_hz": 5.0})])
    r, caught = _run_quiet("frf", "sweep", f, "--json")
    assert r.exit_code == 0 and caught == [], (r.output, caught)
    doc = json.loads(r.stdout)
    assert {p["output"] for p in doc["points"]} == {"a_u", "F_t", "w_dot"}
    assert all(abs(p["magnitude_ratio_db"]) < 1e-3 for p in doc["points"])
    assert any("a_s" in w and "constant" in w for w in doc["warnings"])
    # nothing left to compare: an input error
    f = _zeros(tmp_path / "only_w.h5", n=3000,
               w=1e-3 * np.sin(2 * np.pi * 5.0 * np.arange(3000) / 1000.0))
    r, caught = _run_quiet("frf", "random", f, "--nperseg", "256")
    _one_error(r, caught, 3, "only_w.h5", "constant")


@pytest.mark.parametrize("value", ["-1", "0"])
def test_sweep_harmonics_below_one_is_a_usage_error(value):
    # review 9: treated as 1 while the settings said -1
    r, caught = _run_quiet("frf", "sweep", SWEEP, "--harmonics", value, "--json")
    _one_error(r, caught, 2, "--harmonics", ">= 1", value)


@pytest.mark.parametrize("value", ["2", "0", "-0.5", "nan", "1.0000001"])
def test_random_coherence_min_outside_unit_interval_is_a_usage_error(value):
    # review 9: --coherence-min 2 ran and summarised "nan dB over 0 point(s)"
    r, caught = _run_quiet("frf", "random", RIG, "--coherence-min", value)
    _one_error(r, caught, 2, "--coherence-min", "(0, 1]", value)


def test_coherence_min_of_one_is_allowed():
    r, caught = _run_quiet("frf", "random", CLEAN, "--coherence-min", "1",
                           "--band", "2:10", "--json")
    assert r.exit_code == 0 and caught == [], r.output
    assert json.loads(r.stdout)["settings"]["coherence_min"] == 1.0


def test_sweep_on_a_random_record_does_not_contradict_itself():
    # review 14: "not a sine at 5.60174 Hz ... its dominant frequency is 5.602 Hz"
    r, caught = _run_quiet("frf", "sweep", RIG)
    line = _one_error(r, caught, 3, "rig_random.h5", "channel w", "not a sine",
                      "frequency_hz", "limit 50 %", "frf random")
    import re

    freqs = set(re.findall(r"(\d+\.\d+) Hz", line))
    assert len(freqs) == 1, line  # one frequency, named once
    # with an attribute frequency the message names the attribute and w's own peak
    rec = read_record(CLEAN)
    bad = Record({k: v[:5000] for k, v in rec.channels.items()}, 1000.0, "d",
                 attrs={"frequency_hz": 9.0})
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        f = f"{d}/attr.h5"
        write_records(f, [bad])
        r, caught = _run_quiet("frf", "sweep", f)
    _one_error(r, caught, 3, "attr.h5:d", "not a sine at 9 Hz", "attribute frequency_hz",
               "dominant frequency")


def _slow_not_called(monkeypatch):
    import qcar_id.frf

    def boom(*a, **k):
        raise AssertionError("computed before the options were checked")

    monkeypatch.setattr(qcar_id.frf, "sweep_frf", boom)
    monkeypatch.setattr(qcar_id.frf, "random_frf", boom)


@pytest.mark.parametrize("cmd", [["sweep", SWEEP],
                                 ["random", RIG]])
def test_phase_ref_and_outputs_checked_before_computing(tmp_path, monkeypatch, cmd):
    # review 20: --phase-ref and --csv/--plot were checked only after the FRF was computed
    _slow_not_called(monkeypatch)
    r, caught = _run_quiet("frf", *cmd, "--phase-ref", "x")
    _one_error(r, caught, 2, "--phase-ref", "'x'")
    existing = tmp_path / "old.csv"
    existing.write_text("keep\n")
    r, caught = _run_quiet("frf", *cmd, "--csv", existing)
    _one_error(r, caught, 2, "old.csv", "--force")
    assert existing.read_text() == "keep\n"
    r, caught = _run_quiet("frf", *cmd, "--plot", existing)  # a figure needs .png/.pdf/.svg
    _one_error(r, caught, 2, "old.csv", ".png")
    r, caught = _run_quiet("frf", *cmd, "--plot", tmp_path / "no_dir" / "f.png")
    _one_error(r, caught, 2, "no_dir", "does not exist")
    r, caught = _run_quiet("frf", *cmd, "--csv", tmp_path)
    _one_error(r, caught, 2, "is a folder")
    same = tmp_path / "same.out"
    r, caught = _run_quiet("frf", *cmd, "--csv", same, "--plot", same)
    _one_error(r, caught, 2, "same.out", "--csv", "--plot")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["old.csv"]


def test_sweep_harmonics_one_fits_the_fundamental_alone():
    r, caught = _run_quiet("frf", "sweep", REF_SWEEP, "--harmonics", "1", "--json")
    assert r.exit_code == 0 and caught == [], r.output
    doc = json.loads(r.stdout)
    assert doc["settings"]["harmonics"] == 1 and "no harmonics" in doc["settings"]["method"]
    assert all(c["harmonic_share"] == 0.0 for d in doc["dwells"] for c in d["channels"].values())
    # the independent reference dwells are clean sines: still exact against their truth
    # (measured 2.9e-10 dB, 1.6e-9 deg, as with harmonics)
    assert max(abs(p["magnitude_ratio_db"]) for p in doc["points"]) < 1e-9
    assert max(abs(p["phase_diff_deg"]) for p in doc["points"]) < 1e-8
