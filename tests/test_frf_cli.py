"""``qcar-id frf sweep|random`` through typer's CliRunner."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from typer.testing import CliRunner

from qcar_id.cli import app
from qcar_id.params import QuarterCarParams
from qcar_id.records import Record, write_records
from qcar_id.simulate import sweep_records

REF_SWEEP = "datasets/reference/thesis_sweep_clean.h5"


def _run(*args):
    return CliRunner().invoke(app, list(args))


def test_sweep_json_csv_plot(tmp_path):
    csv, png = tmp_path / "frf.csv", tmp_path / "frf.png"
    r = _run("frf", "sweep", REF_SWEEP, "--json", "--csv", str(csv), "--plot", str(png),
             "--phase-ref", "F_t")
    assert r.exit_code == 0, r.output
    doc = json.loads(r.stdout)  # --json: the document only
    assert doc["kind"] == "sweep" and len(doc["points"]) == 4 * 17 and len(doc["dwells"]) == 17
    # the independent simulator's dwells against the thesis model (its truth): exact
    assert all(abs(p["magnitude_ratio_db"]) < 1e-3 and abs(p["phase_diff_deg"]) < 1e-2
               for p in doc["points"])
    assert csv.read_text().splitlines()[0].startswith("frequency_hz,output,")
    assert len(csv.read_text().splitlines()) == 1 + 68
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000
    # outputs are not replaced without --force (exit 2), and are with it
    r = _run("frf", "sweep", REF_SWEEP, "--csv", str(csv))
    assert r.exit_code == 2 and "--force" in r.output
    r = _run("frf", "sweep", REF_SWEEP, "--csv", str(csv), "--force")
    assert r.exit_code == 0 and "a_s / w" in r.stdout and "wrote csv" in r.stdout


def test_sweep_params_file_changes_the_model(tmp_path):
    pf = tmp_path / "fit.json"
    pf.write_text(QuarterCarParams.preset("thesis").replace(k_u=300000.0).to_json())
    r = _run("frf", "sweep", REF_SWEEP, "--json", "--params", str(pf))
    assert r.exit_code == 0, r.output
    doc = json.loads(r.stdout)
    assert doc["params"]["k_u"] == 300000.0
    assert max(abs(s["max_abs_magnitude_db"]) for s in doc["summary"].values()) > 0.5


def test_random_json_and_plot(tmp_path):
    png = tmp_path / "r.png"
    r = _run("frf", "random", "datasets/rig_random.h5", "--json", "--band", "1:20",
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
    assert _run("frf", "random", "datasets/rig_random.h5", "--band", "x").exit_code == 2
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
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
