"""`batch evaluate`, `batch fit` and `study montecarlo` on the engine (one shared cluster)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from qcar_id import fit
from qcar_id.batch import plan_jobs, run_batch
from qcar_id.cli import app
from qcar_id.params import PARAM_NAMES, QuarterCarParams
from qcar_id.records import read_record, write_records
from qcar_id.simulate import RandomSettings, SensorSettings, random_record

ROOT = Path(__file__).resolve().parents[1]


# the module-scoped `cluster` fixture is in conftest.py


@pytest.fixture(scope="module")
def noisy(tmp_path_factory):
    """Three 8 s records of the thesis car, 1 % accelerometer noise, and a truncated file."""
    d = tmp_path_factory.mktemp("fitrecs")
    p = QuarterCarParams.preset("thesis")
    for i in range(3):
        write_records(d / f"run{i}.h5", random_record(p, RandomSettings(duration_s=8, seed=20 + i),
                                                      SensorSettings(noise=0.01)))
    data = (d / "run0.h5").read_bytes()
    (d / "cut.h5").write_bytes(data[: len(data) // 2])
    return d


@pytest.mark.slow
def test_batch_evaluate_passes_every_option(cluster, tmp_path):
    """Each row equals evaluate_record on that record with the same (non-default) options."""
    from qcar_id.estimator import EstimatorSettings
    from qcar_id.evaluation import evaluate_record

    sweep = ROOT / "datasets" / "sweep.h5"
    rig = ROOT / "datasets" / "rig_random.h5"
    args = ["batch", "evaluate", str(rig), str(sweep), "--group", "dwell_05Hz", "-o",
            str(tmp_path / "a"), "--integrator", "single", "--break-hz", "0.2", "--skip", "1.5",
            "--scheduler", cluster, "-q"]
    r = CliRunner().invoke(app, args)
    # rig_random.h5 has no group dwell_05Hz: a row, not an abort
    assert r.exit_code == 5, r.output
    df = pd.read_parquet(tmp_path / "a" / "evaluations.parquet").set_index("file")
    assert df.loc[str(rig), "status"] == "input-error"
    assert "dwell_05Hz" in df.loc[str(rig), "message"]
    row = df.loc[str(sweep)]
    ref = evaluate_record(read_record(sweep, "dwell_05Hz"), QuarterCarParams.preset("thesis"),
                          EstimatorSettings(integrator="single", break_hz=0.2), skip_s=1.5)
    assert row["status"] == "ok" and row["skip_s"] == 1.5
    for est, m in ref.metrics.items():
        assert row[f"{est}_db"] == pytest.approx(m["db"], rel=1e-12)
    csv = pd.read_csv(tmp_path / "a" / "evaluations.csv").set_index("file")
    for col in ("skip_s [s]", "w_db [dB]", "w_percent [%]", "F_t_fit_percent [%]",
                "liftoff_fraction [1]", "liftoff_episodes", "estimator", "settings"):
        assert col in csv.columns, (col, list(csv.columns))
    assert csv.loc[str(sweep), "skip_s [s]"] == 1.5
    item = json.loads(next((tmp_path / "a" / "items").glob("*.json")).read_text())
    assert item["schema"] == "qcar-id.batch-item/1"


@pytest.mark.slow
def test_batch_evaluate_kalman_fits_the_road_on_the_worker(cluster, tmp_path):
    """--estimator kalman --road fit: each worker fits the road filter to its record's w."""
    from qcar_id.estimator.kalman import settings_from_options
    from qcar_id.evaluation import evaluate_kalman

    rig = ROOT / "datasets" / "rig_random.h5"
    r = CliRunner().invoke(app, ["batch", "evaluate", str(rig), "-o", str(tmp_path / "k"),
                                 "--estimator", "kalman", "--road", "fit", "--no-bias",
                                 "--scheduler", cluster, "-q", "--json"])
    assert r.exit_code == 0, r.output
    row = pd.read_parquet(tmp_path / "k" / "evaluations.parquet").iloc[0]
    rec = read_record(rig)
    ks, info = settings_from_options(road="fit", road_record=rec, bias=False)
    ref = evaluate_kalman(rec, QuarterCarParams.preset("thesis"), ks)
    assert row["estimator"] == ref.estimator
    for est, m in ref.metrics.items():
        assert row[f"{est}_db"] == pytest.approx(m["db"], rel=1e-9)
    item = json.loads(next((tmp_path / "k" / "items").glob("*.json")).read_text())
    assert item["result"]["road_fit"]["order"] == info["order"]
    assert "liftoff" in item["result"] and row["liftoff_episodes"] == 0


def test_batch_fit_mixed_records(cluster, noisy, tmp_path):
    """Good fits, a truncated file and a solve that fails: one row each, the right status."""
    from qcar_id.batch.jobs import fit_options_to_dict

    opts = fit_options_to_dict(fit.FitOptions(initial="thesis"))
    specs = plan_jobs([noisy / "run0.h5", noisy / "run1.h5", noisy / "cut.h5"], "fit", opts)
    # the same record with an iteration limit IPOPT cannot meet: a failed solve
    specs += plan_jobs([noisy / "run2.h5"], "fit", {**opts, "max_iter": 1,
                                                     "initial": QuarterCarParams.preset(
                                                         "thesis-initial").to_dict()})
    res = run_batch(specs, tmp_path / "out", table="fits", scheduler=cluster)
    by = {Path(it["file"]).name: it for it in res.items}
    assert [by[n]["status"] for n in ("run0.h5", "run1.h5", "cut.h5", "run2.h5")] == \
        ["ok", "ok", "input-error", "failed"]
    assert "cut.h5" in by["cut.h5"]["message"]
    assert "IPOPT did not succeed" in by["run2.h5"]["message"]
    assert by["run2.h5"]["result"]["solver"]["success"] is False  # the failed result is kept
    truth = QuarterCarParams.preset("thesis")
    df = pd.read_parquet(tmp_path / "out" / "fits.parquet").set_index("file")
    for n in ("run0.h5", "run1.h5"):
        row = df.loc[str(noisy / n)]
        assert row["success"] and row["solver_status"] == "Solve_Succeeded"
        for k, v in truth.ratios().items():  # 1 % noise, 8 s: the ratios within 1 %
            assert abs(row[k.replace("/", "_")] / v - 1) < 0.01, (n, k)
        assert row["sha256"] == by[n]["sha256"] and len(row["sha256"]) == 64
        for p in PARAM_NAMES[1:]:
            assert row[f"{p}_lo"] < row[p] < row[f"{p}_hi"]
    # each item holds the full fit document, a valid parameter file
    doc = by["run0.h5"]["result"]
    assert doc["schema"] == "qcar-id.fit/1"
    p = QuarterCarParams.from_mapping(doc["parameters"])
    assert p.k_s == pytest.approx(df.loc[str(noisy / "run0.h5"), "k_s"], rel=1e-12)
    # the CSV beside the Parquet table says each column's unit (issue 13), the fit
    # document's units for the parameters; a ratio p/m_s is p's unit per kg
    csv = pd.read_csv(tmp_path / "out" / "fits.csv").set_index("file")
    expect = {"m_s [kg]": ("m_s", "kg"), "k_s [N/m]": ("k_s", "N/m"),
              "b_sf_se [N s/m]": ("b_sf_se", "N s/m"), "k_u_hi [N/m]": ("k_u_hi", "N/m"),
              "k_s_m_s [N/m/kg]": ("k_s_m_s", None), "m_u_m_s [1]": ("m_u_m_s", None),
              "a_s_percent [%]": ("a_s_percent", None), "a_u_db [dB]": ("a_u_db", None),
              "solve_s [s]": ("solve_s", None), "condition_number [1]": ("condition_number", None)}
    for col, (bare, unit) in expect.items():
        assert col in csv.columns, (col, list(csv.columns))
        if unit is not None:
            assert doc["units"][bare.removesuffix("_se").removesuffix("_hi")] == unit
        np.testing.assert_allclose(csv.loc[str(noisy / "run0.h5"), col],
                                   df.loc[str(noisy / "run0.h5"), bare], rtol=1e-12)
    for col in ("status", "solver_status", "iterations", "k_s_at_bound", "warnings"):
        assert col in csv.columns  # text and counts keep their names


def test_batch_fit_cli_resume_and_local_equals_in_process(cluster, noisy, tmp_path):
    """`batch fit` rows equal fit_records on each record; --resume refits nothing."""
    files = [str(noisy / "run0.h5"), str(noisy / "run1.h5")]
    args = ["batch", "fit", *files, "-o", str(tmp_path / "o"), "--initial", "thesis",
            "--bound", "k_s=30%", "--scheduler", cluster, "-q", "--json"]
    r = CliRunner().invoke(app, args)
    assert r.exit_code == 0, r.output
    assert json.loads(r.output)["counts"] == {"ok": 2}
    df = pd.read_parquet(tmp_path / "o" / "fits.parquet").set_index("file")
    ref = fit.fit_records([read_record(files[1])],
                          fit.FitOptions(initial="thesis", bounds=(("k_s", "30%"),)))
    row = df.loc[files[1]]
    for n in PARAM_NAMES:
        assert row[n] == pytest.approx(getattr(ref.params, n), rel=1e-9)
    assert row["k_s_se"] == pytest.approx(ref.std_errors["k_s"], rel=1e-6)
    lo, hi = ref.bounds["k_s"]
    assert lo == pytest.approx(0.7 * 286716) and hi == pytest.approx(1.3 * 286716)
    again = CliRunner().invoke(app, [*args, "--resume"])
    assert again.exit_code == 0 and json.loads(again.output)["ran"] == 0


@pytest.mark.slow
def test_montecarlo_cli_small(cluster, tmp_path):
    """A short study end to end: table, summary, plot, and coverage that is a fraction."""
    out = tmp_path / "mc"
    r = CliRunner().invoke(app, ["study", "montecarlo", "--seeds", "6", "--duration", "6",
                                 "-o", str(out), "--scheduler", cluster, "-q"])
    assert r.exit_code == 0, r.output
    assert "k_s/m_s" in r.output and "cover 95%" in r.output
    summary = json.loads((out / "summary.json").read_text())
    assert summary["seeds"] == summary["converged"] == 6
    checked = 0
    for name, p in summary["parameters"].items():
        if p["n"]:
            assert 0 <= p["coverage"] <= 1, name
            assert math.isclose(p["coverage"] * p["n"], round(p["coverage"] * p["n"]))
            checked += 1
    assert checked > 0 and summary["parameters"]["k_s/m_s"]["n"] == 6  # the ratios have intervals
    per_seed = pd.read_parquet(out / "montecarlo.parquet")
    assert sorted(per_seed["seed"]) == list(range(6)) and set(per_seed["status"]) == {"ok"}
    # different seeds, different noise, different estimates; same excitation
    assert per_seed["k_s"].nunique() == 6
    assert (out / "montecarlo.png").stat().st_size > 10_000
    # coverage recomputed from the per-seed table agrees with the summary
    k = per_seed["k_s_m_s_covered"].astype(bool).sum()
    assert summary["parameters"]["k_s/m_s"]["coverage"] == pytest.approx(k / 6)
    np.testing.assert_allclose(summary["parameters"]["k_s"]["std"],
                               per_seed["k_s"].std(ddof=1), rtol=1e-12)
    # units in both CSV files (issue 13): the per-seed table in its header, the summary's
    # values in each row's `unit` (a stiffness in N/m, a stiffness per mass in N/m/kg)
    table = pd.read_csv(out / "montecarlo.csv")
    for col in ("k_s [N/m]", "k_s_true [N/m]", "b_s_se [N s/m]", "m_s [kg]",
                "k_s_m_s [N/m/kg]", "k_s_m_s_covered [1]", "a_s_percent [%]", "seed"):
        assert col in table.columns, (col, list(table.columns))
    np.testing.assert_allclose(np.sort(table["k_s [N/m]"]), np.sort(per_seed["k_s"]), rtol=1e-12)
    mc = pd.read_csv(out / "summary.csv").set_index("name")
    for col in ("unit", "truth", "std", "coverage [1]", "coverage_lo [1]", "se_ratio [1]",
                "std_percent [%]", "bias_percent [%]", "n"):
        assert col in mc.columns, (col, list(mc.columns))
    assert mc.loc["k_s", "unit"] == "N/m" and mc.loc["m_s", "unit"] == "kg"
    assert mc.loc["b_sf", "unit"] == "N s/m" and mc.loc["k_s/m_s", "unit"] == "N/m/kg"
    assert mc.loc["m_u/m_s", "unit"] == "1"
    for name in ("k_s", "k_s/m_s"):
        assert mc.loc[name, "unit"] == summary["parameters"][name]["unit"]
        assert mc.loc[name, "truth"] == pytest.approx(summary["parameters"][name]["truth"])
        assert mc.loc[name, "coverage [1]"] == pytest.approx(summary["parameters"][name]["coverage"])
        assert mc.loc[name, "std_percent [%]"] == pytest.approx(
            100 * summary["parameters"][name]["std"] / summary["parameters"][name]["truth"])


def test_resume_and_force_exclude_each_other(tmp_path):
    rig = Path(__file__).resolve().parents[1] / "datasets" / "rig_random.h5"
    out = tmp_path / "out"
    r = CliRunner().invoke(app, ["batch", "info", str(rig), "-o", str(out), "--resume", "--force"])
    assert r.exit_code == 2 and "--resume and --force" in r.stderr
    assert not out.exists()  # refused before anything was written
