"""qcar-id validate: the fitted model on held-out records (compare + resid), library and CLI."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from qcar_id.cli import app
from qcar_id.fit.validate import SCHEMA, ValidateResult, octave_bands, validate_records
from qcar_id.params import QuarterCarParams
from qcar_id.records import Record, read_record, write_records

ROOT = Path(__file__).resolve().parents[1]
REF = ROOT / "datasets" / "reference"
TRUTH = QuarterCarParams.from_mapping(
    json.loads((REF / "thesis_random_rig.truth.json").read_text())["true_params"])


@pytest.fixture(scope="module")
def rig():
    return read_record(REF / "thesis_random_rig.h5")


@pytest.fixture(scope="module")
def at_truth(rig):
    return validate_records(TRUTH, [rig])


def _worst(res, ch):
    bands = res.records[0]["channels"][ch]["bands"]
    return max(bands, key=lambda b: b["db"])


def test_true_parameters_reach_the_noise_floor_with_white_residuals(at_truth, rig):
    """The rig reference has 1 % white noise on a_s, a_u: the floor is 20 log10(0.01) = -40 dB.
    Its bias (+-0.05 m/s^2) is the offset the validation estimates."""
    rec = at_truth.records[0]
    for ch, bias in (("a_s", 0.05), ("a_u", -0.05)):
        c = rec["channels"][ch]
        assert c["db"] == pytest.approx(-40.0, abs=0.3)
        assert c["percent"] == pytest.approx(100 * 10 ** (c["db"] / 20), rel=1e-9)
        assert c["white"] and c["independent"]
        assert set(c["cross"]) == {"w", "F_d"}  # both recorded inputs are tested
        assert c["offset"] == pytest.approx(bias, abs=2e-3)
    assert at_truth.verdict["verdict"] == "good" and not at_truth.warnings


def test_the_clean_reference_shows_the_discretisation_floor():
    r = validate_records(TRUTH, [read_record(REF / "thesis_random_clean.h5")])
    for c in r.records[0]["channels"].values():
        assert c["db"] < -90 and c["fit_percent"] > 99.99  # Hermite model vs exact simulator
    assert r.verdict["verdict"] == "good"


def test_metrics_against_numpy(at_truth, rig):
    """fit % and dB recomputed from the simulated signals; the residual-input cross-correlation
    at lag 0 from numpy."""
    s = at_truth.signals[0]
    y, ym = s["measured"]["a_s"], s["simulated"]["a_s"]
    e = y - ym
    c = at_truth.records[0]["channels"]["a_s"]
    assert c["db"] == pytest.approx(10 * np.log10(np.mean(e**2) / np.mean(y**2)), abs=1e-9)
    assert c["fit_percent"] == pytest.approx(
        100 * (1 - np.linalg.norm(e) / np.linalg.norm(y - y.mean())), abs=1e-9)
    w = rig["w"] - rig["w"].mean()
    e0 = e - e.mean()
    r0 = abs(e0 @ w) / np.sqrt((e0 @ e0) * (w @ w))
    assert r0 <= c["cross"]["w"]["max_abs"] + 1e-12
    assert c["cross"]["w"]["band"] == pytest.approx(2.5758 / np.sqrt(e.size), rel=0.1)


@pytest.mark.parametrize("name, factor, ch, lo, hi", [
    ("k_u", 1.1, "a_u", 11.3, 50.0),  # wheel hop, 22.6 Hz
    ("k_s", 1.1, "a_s", 2.0, 8.0),    # body bounce, 4.2 Hz
])
def test_a_parameter_ten_percent_off_shows_in_its_band(rig, at_truth, name, factor, ch, lo, hi):
    p = TRUTH.replace(**{name: getattr(TRUTH, name) * factor})
    r = validate_records(p, [rig])
    c = r.records[0]["channels"][ch]
    assert c["db"] > -30 and not c["white"] and not c["independent"]
    worst = _worst(r, ch)
    assert lo <= worst["lo_hz"] and worst["hi_hz"] <= hi, (worst, c["bands"])
    ref = {(b["lo_hz"], b["hi_hz"]): b["db"] for b in at_truth.records[0]["channels"][ch]["bands"]}
    assert worst["db"] - ref[(worst["lo_hz"], worst["hi_hz"])] > 15  # far above the floor
    assert r.verdict["verdict"] == "doubtful"
    assert any("validation is doubtful" in w for w in r.warnings)


def test_octave_bands():
    got = np.array(octave_bands(1.0, 10.0))
    want = np.array([(1.0, 2 ** 0.5), (2 ** 0.5, 2 ** 1.5), (2 ** 1.5, 2 ** 2.5), (2 ** 2.5, 10.0)])
    assert got.shape == want.shape and np.allclose(got, want)
    assert octave_bands(1.0, 2 ** 1.55)[-1][1] == 2 ** 1.55  # a sliver joins the last octave
    assert octave_bands(3.0, 3.0) == []


def test_result_forms(at_truth, tmp_path):
    doc = json.loads(at_truth.to_json())
    assert doc["schema"] == SCHEMA == "qcar-id.validate/1"
    rec = doc["records"][0]
    assert rec["file"].endswith("thesis_random_rig.h5") and rec["group"] == "/"
    for c in rec["channels"].values():
        assert {"db", "percent", "fit_percent", "white", "bands"} <= set(c)
        assert all(set(b) == {"lo_hz", "hi_hz", "db"} for b in c["bands"])
    df = at_truth.to_pandas()
    assert set(df["channel"]) == {"a_s", "a_u"} and (df["band"] == "all").sum() == 2
    text = at_truth.report()
    assert "a_s" in text and "per octave" in text and "verdict: good" in text
    fig = at_truth.plot(path=tmp_path / "v.png")
    assert (tmp_path / "v.png").stat().st_size > 1000 and len(fig.axes) == 6
    assert isinstance(at_truth, ValidateResult)


def test_fit_result_settings_are_used(tmp_path, rig):
    """A fit document carries its channels and offsets: validate simulates as the fit did."""
    from qcar_id.fit import FitOptions, fit_records

    part = rig.slice(0, 10000)
    fit = fit_records([part], FitOptions(initial=TRUTH, detrend=True))
    path = tmp_path / "fit.json"
    path.write_text(fit.to_json())
    r = validate_records(str(path), [rig.slice(30000, 60000)])
    assert r.settings["channels"] == ("a_s", "a_u") and r.settings["offsets"] is True
    assert all(abs(c["db"] + 40) < 1 for c in r.records[0]["channels"].values())


# --- CLI ----------------------------------------------------------------------------------

def _params_file(tmp_path, p):
    path = tmp_path / "p.json"
    path.write_text(p.to_json())
    return path


@pytest.mark.slow
def test_cli_validate_text_json_csv_plot(tmp_path, rig):
    rec = tmp_path / "r.h5"
    write_records(rec, rig.slice(0, 20000))
    pf = _params_file(tmp_path, TRUTH.replace(k_u=TRUTH.k_u * 1.1))
    runner = CliRunner()
    res = runner.invoke(app, ["validate", str(pf), str(rec), str(rec), "--csv", str(tmp_path / "v.csv"),
                              "--plot", str(tmp_path / "v.png")])
    assert res.exit_code == 0, res.output  # a bad model is still exit 0
    assert "verdict: doubtful" in res.stdout and "warning: the validation is doubtful" in res.stderr
    assert "warning:" not in res.stdout  # stdout holds results only
    import pandas as pd

    table = pd.read_csv(tmp_path / "v.csv")
    assert len(set(table["file"])) == 1 and (table["band"] == "all").sum() == 4  # 2 records x 2
    assert (tmp_path / "v.png").exists()
    res = runner.invoke(app, ["validate", str(pf), str(rec), "--json", "--channels", "a_u"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    assert list(doc["records"][0]["channels"]) == ["a_u"] and doc["quality"]["verdict"] == "doubtful"
    assert "warning: the validation is doubtful" in res.stderr
    res = runner.invoke(app, ["validate", "thesis", str(REF / "thesis_sweep_clean.h5"),
                              "--group", "dwell_05Hz", "--json"])
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout)["records"][0]["group"].endswith("dwell_05Hz")


def test_cli_validate_bad_inputs(tmp_path, rig):
    runner = CliRunner()
    rec = tmp_path / "r.h5"
    write_records(rec, rig.slice(0, 5000))
    nofd = tmp_path / "nofd.h5"
    write_records(nofd, Record({k: rig[k][:5000] for k in ("a_s", "a_u", "F_d")}, 1000.0))
    cases = [
        (["validate", str(tmp_path / "missing.json"), str(rec)], 3, "neither a parameter preset"),
        (["validate", "thesis", str(tmp_path / "missing.h5")], 3, "no such file"),
        (["validate", "thesis", str(nofd)], 3, "needs channel(s) w"),
        (["validate", "thesis", str(rec), "--channels", "x_s"], 3, "needs channel(s) x_s"),
        (["validate", "thesis", str(rec), "--channels", "v_s"], 2, "channels must be names"),
        (["validate", "thesis"], 2, "Missing argument"),
    ]
    for args, code, text in cases:
        res = runner.invoke(app, args)
        assert res.exit_code == code, (args, res.output)
        assert text in res.stderr and "internal error" not in res.stderr, (args, res.stderr)
    out = tmp_path / "exists.csv"
    out.write_text("x")
    res = runner.invoke(app, ["validate", "thesis", str(rec), "--csv", str(out)])
    assert res.exit_code == 2 and out.read_text() == "x"
    failed = tmp_path / "failed.json"
    failed.write_text(json.dumps({"schema": "qcar-id.fit/1", "parameters": TRUTH.to_dict(),
                                  "solver": {"success": False, "status": "Maximum_Iterations_Exceeded"}}))
    res = runner.invoke(app, ["validate", str(failed), str(rec)])
    assert res.exit_code == 3 and "did not converge" in res.stderr
    dt = tmp_path / "dt.h5"
    write_records(dt, Record(dict(rig.slice(0, 5000).channels), 0.001))
    res = runner.invoke(app, ["validate", "thesis", str(dt)])
    assert res.exit_code == 3 and "did you write the sample interval?" in res.stderr
