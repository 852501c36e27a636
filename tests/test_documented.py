"""Behaviour README.md documents, checked through the CLI against independent facts
(hashlib, the 1.96 rule, the truth of the records, the unit definitions)."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import _measured as measured
import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from qcar_id.cli import app
from qcar_id.params import PARAM_NAMES, QuarterCarParams
from qcar_id.records import read_record, write_records
from qcar_id.simulate import RandomSettings, SensorSettings, random_record

ROOT = Path(__file__).resolve().parents[1]
REF = ROOT / "datasets" / "reference"
THESIS = QuarterCarParams.preset("thesis")


def run(*args):
    return CliRunner().invoke(app, [str(a) for a in args])


@pytest.fixture(scope="module")
def noisy(tmp_path_factory):
    """8 s of the thesis car with 1 % accelerometer noise (its own seeds)."""
    path = tmp_path_factory.mktemp("doc") / "noisy.h5"
    write_records(path, random_record(THESIS, RandomSettings(duration_s=8, seed=21),
                                      SensorSettings(noise=0.01)))
    return path


def test_fix_holds_one_parameter_at_its_initial_value(noisy, tmp_path):
    out = tmp_path / "fit.json"
    init = tmp_path / "init.json"
    # 10 % off but for m_s (its --wide bounds are +-2 %) and k_u, which is then held
    start = {n: getattr(THESIS, n) * (1.0 if n in ("m_s", "k_u") else 1.1) for n in PARAM_NAMES}
    init.write_text(json.dumps(start))
    r = run("fit", noisy, "--initial", init, "--wide", "--fix", "k_u", "--out", out)
    assert r.exit_code == 0, r.output
    doc = json.loads(out.read_text())
    assert doc["parameters"]["k_u"] == THESIS.k_u  # exactly the initial value
    assert doc["fixed"] == ["k_u"] and doc["std_errors"]["k_u"] is None
    # the others are fitted: with k_u held at its true value the scale is fixed too, so every
    # value comes back (1 % noise on 8 s: within a few tenths of a percent)
    for n in PARAM_NAMES:
        assert doc["parameters"][n] == pytest.approx(getattr(THESIS, n), rel=0.01), n
    assert doc["initial"]["b_s"] == pytest.approx(1.1 * THESIS.b_s)


def test_fit_document_intervals_and_provenance(noisy, tmp_path):
    out = tmp_path / "fit.json"
    r = run("fit", noisy, "--wide", "--channels", "a_s,a_u", "--out", out)
    assert r.exit_code == 0, r.output
    doc = json.loads(out.read_text())
    assert doc["solver"]["success"] is True
    for n in PARAM_NAMES:
        p, se, (lo, hi) = doc["parameters"][n], doc["std_errors"][n], doc["ci95"][n]
        if se is None:
            continue
        # a 95 % interval of a Gaussian estimate: p +- 1.96 se (the normal quantile)
        assert lo == pytest.approx(p - 1.959964 * se, rel=1e-6)
        assert hi == pytest.approx(p + 1.959964 * se, rel=1e-6)
    corr = np.array([[np.nan if v is None else v for v in row] for row in doc["correlation"]])
    ok = ~np.isnan(np.diag(corr))
    assert np.allclose(np.diag(corr)[ok], 1.0) and np.allclose(corr, corr.T, equal_nan=True)
    # accelerations alone leave the common scale undetermined (rank 6 of 7): J'J is singular,
    # and the sign of its smallest eigenvalue in floating point is rounding, so the number is
    # either huge or infinite (null in JSON); a full-rank J'J has a finite one
    assert doc["rank"] == 6
    assert doc["condition_number"] is None or doc["condition_number"] >= 1e12
    (inp,) = doc["provenance"]["inputs"]
    assert inp["sha256"] == hashlib.sha256(noisy.read_bytes()).hexdigest()
    assert inp["samples"] == 8000 and inp["sample_rate_hz"] == 1000.0
    import casadi
    import scipy

    v = doc["provenance"]["versions"]
    assert v["casadi"] == casadi.__version__ and v["scipy"] == scipy.__version__
    # the document is a parameter file
    assert run("evaluate", noisy, "--params", out).exit_code == 0


def test_frf_json_schema_on_the_reference_sweep():
    r = run("frf", "sweep", REF / "thesis_sweep_clean.h5", "--json")
    assert r.exit_code == 0, r.output
    doc = json.loads(r.stdout)
    assert doc["schema"] == "qcar-id.frf/1" and doc["kind"] == "sweep"
    freqs = sorted({p["frequency_hz"] for p in doc["points"]})
    assert freqs == [float(f) for f in range(3, 20)]  # the dwells of the truth file
    truth = json.loads((REF / "thesis_sweep_clean.truth.json").read_text())
    # the default model (--params thesis) is the car that made the record
    assert doc["params"] == pytest.approx(truth["true_params"], rel=1e-12)
    for p in doc["points"]:
        assert abs(p["magnitude_ratio_db"]) < 1e-6 and abs(p["phase_diff_deg"]) < 1e-5


def _copy_in_unit(dst: Path, channels: tuple[str, ...], unit: str, factor: float) -> None:
    """The clean reference record with ``channels`` stored in ``unit`` (1 unit = factor SI)."""
    with h5py.File(REF / "thesis_random_clean.h5", "r") as a, h5py.File(dst, "w") as b:
        for k, v in a.attrs.items():
            b.attrs[k] = v
        for name in a:
            data, unit_here = a[name][()], a[name].attrs["units"]
            if name in channels:
                data, unit_here = data / factor, unit
            b.create_dataset(name, data=data).attrs["units"] = unit_here


@pytest.mark.parametrize("channels, unit, factor", [
    (("a_s", "a_u"), "m/s2", 1.0), (("a_s", "a_u"), "m s^-2", 1.0),
    (("a_s", "a_u"), "g", 9.80665), (("a_s", "a_u"), "mm/s^2", 1e-3),
    (("w",), "mm", 1e-3), (("w",), "um", 1e-6)])
def test_unit_aliases(tmp_path, channels, unit, factor):
    """README's unit table: each alias read back in SI (g is the standard 9.80665 m/s^2)."""
    ref = read_record(REF / "thesis_random_clean.h5")
    f = tmp_path / "u.h5"
    _copy_in_unit(f, channels, unit, factor)
    got = read_record(f)
    for ch in channels:
        np.testing.assert_allclose(got[ch], ref[ch], rtol=1e-12, atol=0)


def test_fit_hold_tustin_on_the_independent_record():
    """docs/measured.toml: the Tustin hold's model error shows in the ratios, within issue
    3's 1.5 %; the Hermite hold is exact for the record's cubic-Hermite input (0.001 %)."""
    truth = json.loads((REF / "thesis_random_clean.truth.json").read_text())["true_params"]
    worst = {}
    for hold in ("tustin", "hermite"):
        r = run("fit", REF / "thesis_random_clean.h5", "--wide", "--hold", hold, "--json")
        assert r.exit_code == 0, r.output
        p = json.loads(r.stdout)["parameters"]
        worst[hold] = max(abs(p[n] / p["m_s"] / (truth[n] / truth["m_s"]) - 1)
                          for n in PARAM_NAMES[1:])
    assert measured.in_band("fit_hold_tustin_ratios", worst["tustin"], 100)  # measured 1.18 %
    assert measured.in_band("fit_hold_hermite_ratios", worst["hermite"], 100)  # measured 1.0e-5


def test_evaluate_options_reach_the_estimator():
    clean = REF / "thesis_random_clean.h5"
    ideal = json.loads(run("evaluate", clean, "--integrator", "ideal", "--far-pole", 0,
                           "--json").stdout)
    # --far-pole 0: the exact Z_u' form, no far poles (stored as None)
    assert ideal["settings"]["far_pole_factor"] is None and ideal["settings"]["integrator"] == "ideal"
    # docs/measured.toml: the trapezoid rule on the exact record gets w' but drifts in w
    documented = measured.scores("reference/thesis_random_clean", table="ideal",
                                 about="ideal integrator, exact Z_u' form")
    assert ideal["metrics"]["w_dot"]["db"] == pytest.approx(documented["w_dot"], abs=0.15)
    assert ideal["metrics"]["w"]["db"] > 15
    warped = json.loads(run("evaluate", clean, "--prewarp", "--json").stdout)
    plain = json.loads(run("evaluate", clean, "--json").stdout)
    assert warped["settings"]["prewarp"] is True and plain["settings"]["prewarp"] is False
    assert warped["metrics"]["w"]["db"] != plain["metrics"]["w"]["db"]
    # a dwell: the periodic steady state by default, the run from rest (transient) on request
    sweep = REF / "thesis_sweep_clean.h5"
    steady = json.loads(run("evaluate", sweep, "--group", "dwell_05Hz", "--json").stdout)
    rest = json.loads(run("evaluate", sweep, "--group", "dwell_05Hz", "--from-rest",
                          "--json").stdout)
    assert rest["metrics"]["w"]["db"] > steady["metrics"]["w"]["db"] + 10  # start-up transient


@pytest.mark.slow
def test_run_batch_in_an_unguarded_script_names_the_main_guard(tmp_path):
    """README: a script must call run_batch under `if __name__ == "__main__":`."""
    import os
    import subprocess
    import sys

    script = tmp_path / "noguard.py"
    script.write_text(
        "from qcar_id.batch import plan_jobs, run_batch\n"
        f"specs = plan_jobs([{str(REF / 'thesis_random_clean.h5')!r}], 'summary', {{}})\n"
        f"run_batch(specs, {str(tmp_path / 'out')!r}, table='t', workers=1)\n")
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.run([sys.executable, str(script)], capture_output=True, text=True,
                          cwd=tmp_path, env=env, timeout=120)
    assert proc.returncode != 0
    last = proc.stderr.strip().splitlines()[-1]
    assert "UsageError" in last and 'if __name__ == "__main__":' in last, proc.stderr[-2000:]
