"""CLI: qcar-id evaluate --estimator kalman, --compare, --smooth, lift-off flags."""

import json
from pathlib import Path

import _measured as measured
import pandas as pd
import pytest
from typer.testing import CliRunner

from qcar_id.cli import app
from qcar_id.params import QuarterCarParams
from qcar_id.records import write_records
from qcar_id.simulate import RandomSettings, SensorSettings, random_record

DATA = Path(__file__).resolve().parents[1] / "datasets"
RIG = str(DATA / "rig_random.h5")


def run(*args):
    return CliRunner().invoke(app, [str(a) for a in args])


@pytest.mark.slow
def test_compare_json_and_outputs(tmp_path):
    csv, png = tmp_path / "ts.csv", tmp_path / "est.png"
    r = run("evaluate", RIG, "--compare", "--json", "--csv", csv, "--plot", png)
    assert r.exit_code == 0, r.output
    doc = json.loads(r.output)
    assert doc["schema"] == "qcar-id.compare/1"
    ol = doc["estimators"]["open-loop"]["metrics"]
    ka = doc["estimators"]["kalman"]["metrics"]
    assert ka["F_t"]["db"] <= ol["F_t"]["db"] - 3.0 and ka["w_dot"]["db"] <= ol["w_dot"]["db"] - 3.0
    # absolutely: docs/measured.toml's rig_random.h5 rows plus its margin_db (measured kalman
    # -11.61 / -31.73 / -18.67, open-loop -8.84 / -20.73 / -12.92)
    k_lim = measured.limits("rig_random", "kalman", table="kalman")
    o_lim = measured.limits("rig_random", "open-loop", table="open-loop")
    for name in ("w", "w_dot", "F_t"):
        assert ka[name]["db"] <= k_lim[name], (name, ka[name])
        assert ol[name]["db"] <= o_lim[name], (name, ol[name])
    assert doc["difference_db"]["kalman"]["w"] == pytest.approx(ka["w"]["db"] - ol["w"]["db"])
    assert doc["liftoff"]["kalman"]["samples"] == 0
    df = pd.read_csv(csv)
    assert {"t [s]", "F_t [N]", "F_t_hat_open-loop [N]", "F_t_hat_kalman [N]",
            "liftoff_kalman [1]"} <= set(df.columns)
    assert len(df) == 60000
    assert (tmp_path / "est_open-loop.png").stat().st_size > 0
    assert (tmp_path / "est_kalman.png").stat().st_size > 0
    assert not png.exists()  # --compare writes one figure per estimator, not OUT itself
    r = run("evaluate", RIG, "--compare", "--plot", png)
    assert r.exit_code == 2 and "est_open-loop.png" in r.output and "--force" in r.output


def test_compare_table_text():
    r = run("evaluate", RIG, "--compare", "--smooth", "--skip", "10")
    assert r.exit_code == 0, r.output
    assert "kalman-smoother" in r.output and "d(kalman)" in r.output
    assert "skipping 10 s" in r.output and "tire lift-off: none" in r.output


def test_kalman_options_reach_the_settings():
    r = run("evaluate", RIG, "--estimator", "kalman", "--fd", "markov", "--fd-hz", "10",
            "--road", "iso8608", "--iso-class", "B", "--speed", "15", "--no-bias",
            "--noise-std-a-s", "0.012", "--lag", "0.1", "--json")
    assert r.exit_code == 0, r.output
    s = json.loads(r.output)["settings"]["settings"]
    assert (s["road"], s["iso_class"], s["speed_m_s"], s["fd"], s["fd_corner_hz"], s["bias"],
            s["noise_a_s"], s["lag_s"]) == ("iso8608", "B", 15.0, "markov", 10.0, False, 0.012, 0.1)


def test_kalman_road_fit_text():
    r = run("evaluate", str(DATA / "reference" / "thesis_random_rig.h5"), "--estimator", "kalman",
            "--road", "fit")
    assert r.exit_code == 0, r.output
    assert "road filter fitted to" in r.output and "order 6" in r.output


def test_usage_errors():
    assert run("evaluate", RIG, "--smooth").exit_code == 2
    assert run("evaluate", RIG, "--estimator", "bogus").exit_code == 2
    assert run("evaluate", RIG, "--compare", "--tune").exit_code == 2
    r = run("evaluate", RIG, "--estimator", "kalman", "--road-band", "x")
    assert r.exit_code == 2 and "--road-band" in r.output
    r = run("evaluate", str(DATA / "clean_random.h5"), "--estimator", "kalman", "--road", "fit",
            "--road-from", str(DATA / "missing.h5"))
    assert r.exit_code == 3


@pytest.mark.slow
def test_liftoff_flags_in_evaluate(tmp_path):
    # a road 8x the rig's: the tire leaves the road about 12 % of the time
    p = QuarterCarParams.preset("thesis")
    rec = random_record(p, RandomSettings(duration_s=10.0, w_rms=8e-3, seed=4),
                        SensorSettings(noise=0.01))
    path = tmp_path / "rough.h5"
    write_records(path, rec)
    png, csv = tmp_path / "lo.png", tmp_path / "lo.csv"
    r = run("evaluate", path, "--estimator", "kalman", "--json", "--plot", png, "--csv", csv)
    assert r.exit_code == 0, r.output
    lo = json.loads(r.output)["liftoff"]
    assert lo["samples"] > 0.05 * 10000 and lo["episodes"] > 10 and lo["min_total_force_n"] < 0
    df = pd.read_csv(csv)
    assert df["liftoff [1]"].sum() == lo["samples"]
    # flagged: episodes of static + F_t <= 0 of at least the minimum duration (issue 27); the
    # samples of shorter dips are counted apart
    off, flagged = df["F_total_hat [N]"] <= 0, df["liftoff [1]"] == 1
    assert not (flagged & ~off).any()
    assert int((off & ~flagged).sum()) == lo["short_samples"]
    assert lo["min_duration_s"] == 0.005
    assert png.stat().st_size > 0
    r = run("evaluate", path, "--static-load", "1e6")
    assert r.exit_code == 0 and "tire lift-off: none (static load 1000000 N" in r.output


@pytest.mark.slow
def test_unknown_estimator_lists_kalman_in_a_fresh_process():
    # registration happens on import: a fresh process must still name every estimator
    import os
    import subprocess
    import sys

    root = DATA.parent
    proc = subprocess.run([sys.executable, "-m", "qcar_id", "evaluate", RIG, "--estimator", "bogus"],
                          capture_output=True, text=True, cwd=root,
                          env={**os.environ, "PYTHONPATH": str(root)})
    assert proc.returncode == 2
    assert "unknown estimator 'bogus'" in proc.stderr and "kalman" in proc.stderr, proc.stderr
