"""``qcar-id evaluate`` and the scoring library: references, AC coupling, tuning, outputs."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from qcar_id.cli import app
from qcar_id.errors import UsageError
from qcar_id.estimator import EstimatorSettings, register_estimator
from qcar_id.estimator.registry import ESTIMATORS
from qcar_id.evaluation import evaluate_record, evaluate_report, tune_record, tune_report
from qcar_id.params import QuarterCarParams
from qcar_id.records import Record, read_record, write_records

P = QuarterCarParams.preset("thesis")
ROOT = Path(__file__).resolve().parents[1]
RIG = str(ROOT / "datasets" / "rig_random.h5")          # F_t AC-coupled at 0.1 Hz
REF_RIG = str(ROOT / "datasets" / "reference" / "thesis_random_rig.h5")
REF_CLEAN = str(ROOT / "datasets" / "reference" / "thesis_random_clean.h5")
runner = CliRunner()


@pytest.fixture(scope="module")
def rig():
    return read_record(RIG)


@pytest.fixture(scope="module")
def ref_rig():
    return read_record(REF_RIG)


def test_cli_table_and_defaults_reach_targets(rig):
    r = runner.invoke(app, ["evaluate", RIG])
    assert r.exit_code == 0, r.output
    assert "Estimate" in r.output and "w'" in r.output and "high-passed at 0.1 Hz" in r.output
    r = runner.invoke(app, ["evaluate", RIG, "--json"])
    assert r.exit_code == 0, r.output
    doc = json.loads(r.output)
    m = doc["metrics"]
    assert set(m) == {"w", "w_dot", "F_t", "F_d"}
    # issue 4's floor for the defaults on a rig-like record; reached: -8.8/-20.7/-12.9 dB
    assert m["w"]["db"] < -6 and m["w_dot"]["db"] < -15 and m["F_t"]["db"] < -10
    assert m["w"]["db"] < -8.5 and m["w_dot"]["db"] < -20 and m["F_t"]["db"] < -12.5
    for v in m.values():  # Eq. 5.2 follows from Eq. 5.1
        assert v["percent"] == pytest.approx(100 * 10 ** (v["db"] / 20), rel=1e-12)
    assert doc["settings"] == EstimatorSettings().to_dict() and doc["skip_s"] == 5.0


def test_reference_rig_record(ref_rig):
    # independent simulator, 1 % noise, +-0.05 m/s^2 bias, no AC coupling
    res = evaluate_record(ref_rig, P)
    m = {k: v["db"] for k, v in res.metrics.items()}
    assert m["w"] < -8 and m["w_dot"] < -20 and m["F_t"] < -12.5  # -8.4 / -20.8 / -12.8
    assert m["F_d"] > 0  # F_d is not recoverable open loop (+3.1 dB)
    assert not any("high-passed" in n for n in res.notes)


class _Scaled:
    """A second estimator with the same batch interface: 0.9 x the true inputs."""

    name = "scaled-truth"

    def __init__(self, truth):
        self.truth = truth

    def estimate(self, a_s, a_u, F_c=None):
        return {k: 0.9 * self.truth[k] for k in ("w", "w_dot", "F_t", "F_d")}

    def settings_dict(self):
        return {"gain": 0.9}

    def describe(self):
        return "0.9 x truth"


def test_ac_coupled_ft_is_compared_high_passed(rig, ref_rig):
    from scipy import signal

    res = evaluate_record(rig, P)
    assert res.metrics["F_t"]["db"] < -12.5
    assert any("high-passed at 0.1 Hz" in n for n in res.notes)
    # an estimate of the true tire force against AC-coupled load cells: the same
    # high-pass on both sides leaves exactly the estimate's own error (-20 dB)
    truth = dict(ref_rig.channels)
    sos = signal.butter(1, 0.5, btype="highpass", fs=1000.0, output="sos")
    coupled = dict(truth, F_t=signal.sosfilt(sos, truth["F_t"]))
    rec = Record(coupled, 1000.0, source="mem", channel_attrs={"F_t": {"ac_coupling_hz": 0.5}})
    m = evaluate_record(rec, P, skip_s=0.0, estimator=_Scaled(truth)).metrics["F_t"]["db"]
    assert m == pytest.approx(-20.0, abs=1e-9)
    # without the matching high-pass the load cell's missing low band counts as error
    rec_plain = Record(coupled, 1000.0, source="mem")
    assert evaluate_record(rec_plain, P, skip_s=0.0, estimator=_Scaled(truth)).metrics["F_t"]["db"] > -19


def test_scoring_pipeline_with_another_estimator(ref_rig):
    # a second estimator with the same batch interface slots in: one that returns
    # 0.9 x the truth scores exactly 20 log10(0.1) = -20 dB on every estimate
    res = evaluate_record(ref_rig, P, skip_s=0.0, estimator=_Scaled(ref_rig.channels))
    for k in ("w", "w_dot", "F_t", "F_d"):
        assert res.metrics[k]["db"] == pytest.approx(-20.0, abs=1e-9)
        assert res.metrics[k]["percent"] == pytest.approx(10.0, rel=1e-9)
        assert res.metrics[k]["fit_percent"] == pytest.approx(
            100 * (1 - 0.1 * np.linalg.norm(ref_rig[k]) / np.linalg.norm(ref_rig[k] - ref_rig[k].mean())))
    assert res.estimator == "scaled-truth" and res.settings == {"gain": 0.9}
    register_estimator("scaled-truth-test", lambda params, fs, settings=None: _Scaled(ref_rig.channels))
    try:
        r = runner.invoke(app, ["evaluate", REF_RIG, "--estimator", "scaled-truth-test", "--json"])
        assert r.exit_code == 0, r.output
        assert json.loads(r.output)["metrics"]["w"]["db"] == pytest.approx(-20.0, abs=1e-9)
    finally:
        ESTIMATORS.pop("scaled-truth-test")
    r = runner.invoke(app, ["evaluate", REF_RIG, "--estimator", "nope"])
    assert r.exit_code == 2 and "unknown estimator" in r.output


def test_w_dot_from_spline_when_missing(ref_rig):
    no_wd = Record({k: v for k, v in ref_rig.channels.items() if k != "w_dot"},
                   ref_rig.sample_rate_hz, source="mem")
    a = evaluate_record(ref_rig, P).metrics["w_dot"]["db"]
    res = evaluate_record(no_wd, P)
    assert any("cubic spline" in n for n in res.notes)
    assert res.metrics["w_dot"]["db"] == pytest.approx(a, abs=0.05)


def test_zero_channel_not_scored_and_report_shape():
    res = evaluate_record(read_record(REF_CLEAN), P)
    assert "F_d" not in res.metrics and any("F_d not scored" in n for n in res.notes)
    text = evaluate_report(res)
    lines = [ln for ln in text.splitlines() if ln.split()[:1] and ln.split()[0] in ("w", "w'", "F_t")]
    assert len(lines) == 3 and all(" dB" in ln and " %" in ln for ln in lines)
    assert "Table 5-3" in text


def test_missing_accelerations_is_exit_3(tmp_path):
    path = tmp_path / "w_only.h5"
    write_records(path, Record({"w": np.zeros(100), "F_t": np.ones(100)}, 1000.0))
    r = runner.invoke(app, ["evaluate", str(path)])
    assert r.exit_code == 3
    assert "a_s" in r.output and "w_only.h5" in r.output


def test_bad_options_are_usage_errors():
    r = runner.invoke(app, ["evaluate", REF_RIG, "--integrator", "trapezoid"])
    assert r.exit_code == 2 and "integrator" in r.output
    r = runner.invoke(app, ["evaluate", REF_RIG, "--skip", "100"])
    assert r.exit_code == 2 and "skip" in r.output


@pytest.mark.slow
def test_csv_and_plot(tmp_path):
    csv, png = tmp_path / "est.csv", tmp_path / "est.png"
    r = runner.invoke(app, ["evaluate", RIG, "--csv", str(csv), "--plot", str(png),
                            "--integrator", "single", "--break-hz", "0.3",
                            "--highpass", "single", "--hp-hz", "0.2"])
    assert r.exit_code == 0, r.output
    import pandas as pd

    df = pd.read_csv(csv)
    assert list(df.columns) == ["t [s]", "w [m]", "w_hat [m]", "w_dot [m/s]", "w_dot_hat [m/s]",
                                "F_t [N]", "F_t_hat [N]", "F_d [N]", "F_d_hat [N]",
                                "F_total_hat [N]", "liftoff [1]"]
    assert len(df) == 60000 and df["t [s]"].iloc[-1] == pytest.approx(59.999)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    r = runner.invoke(app, ["evaluate", RIG, "--csv", str(csv)])
    assert r.exit_code == 2 and "--force" in r.output


def test_tune_finds_settings_at_least_as_good(ref_rig):
    rec = ref_rig.slice(0, 30000)
    default = evaluate_record(rec, P)
    base_obj = np.mean([default.metrics[k]["db"] for k in ("w", "w_dot", "F_t")])
    tr = tune_record(rec, P, breaks_hz=(0.1, 0.3, 0.5), zetas=(0.5, 0.7), hp_hz=(0.1, 0.3),
                     hp_zetas=(0.7,))
    best_obj = min(c[2] for c in tr.candidates)
    assert best_obj <= base_obj + 1e-12
    assert best_obj == pytest.approx(np.mean([tr.best.metrics[k]["db"] for k in tr.targets]))
    assert tr.settings.integrator == "complex"
    df = tr.to_pandas()
    assert len(df) == len(tr.candidates) and "objective" in df
    text = tune_report(tr)
    assert "best: --integrator complex" in text and "rank" in text and "Table 5-3" in text


def test_cli_tune(tmp_path, ref_rig):
    path = tmp_path / "short.h5"
    write_records(path, ref_rig.slice(0, 12000))
    r = runner.invoke(app, ["evaluate", str(path), "--tune", "--json"])
    assert r.exit_code == 0, r.output
    doc = json.loads(r.stdout)  # the tuner's progress lines are on stderr
    assert "evaluate --tune: pattern search done (3/3)" in r.stderr
    assert doc["tune"]["evaluated"] == len(doc["tune"]["candidates"]) > 50
    assert set(doc["metrics"]) >= {"w", "w_dot", "F_t"}
    best = min(c["objective"] for c in doc["tune"]["candidates"])
    assert np.mean([doc["metrics"][k]["db"] for k in ("w", "w_dot", "F_t")]) == pytest.approx(best)
    r = runner.invoke(app, ["evaluate", str(path), "--tune", "--estimator", "kalman"])
    assert r.exit_code == 2


@pytest.mark.parametrize("f", [3.0, 12.0])
def test_dwell_steady_state_matches_frequency_response(f):
    # a running estimator on a sine dwell: its error is |1 - estimate/truth| at the
    # dwell frequency, from the model's closed-form responses and Table 4-1's integrator
    from qcar_id.model import frequency_response

    jw = 2j * np.pi * f
    a, z = 2 * np.pi * 0.3, 0.7
    integ = jw / (jw**2 + 2 * z * a * jw + a**2)
    A_s, A_u, F_t = (frequency_response(P, [f], o, "w")[0] for o in ("a_s", "a_u", "F_t"))
    v_s, x_s, v_u, x_u = integ * A_s, integ**2 * A_s, integ * A_u, integ**2 * A_u
    F_t_hat = P.m_u * A_u + P.b_s * (v_u - v_s) + P.k_s * (x_u - x_s)
    w_hat = F_t_hat / (P.b_u * jw + P.k_u) + x_u
    pole = 100 * P.k_u / P.b_u
    w_dot_hat = (F_t_hat + (P.b_u * jw + P.k_u) / (1 + jw / pole) ** 2 * x_u - P.k_u * w_hat) / P.b_u
    want = {"w": abs(1 - w_hat), "w_dot": abs(1 - w_dot_hat / jw), "F_t": abs(1 - F_t_hat / F_t)}
    rec = read_record(ROOT / "datasets" / "reference" / "thesis_sweep_clean.h5", f"dwell_{int(f):02d}Hz")
    res = evaluate_record(rec, P)
    assert res.skip_s == 0.0 and any("steady state" in n for n in res.notes)
    for k, v in want.items():
        assert res.metrics[k]["db"] == pytest.approx(20 * np.log10(v), abs=0.1), k
    # from rest the same 3 s dwell is dominated by the start-up transient
    rest = evaluate_record(rec, P, steady_state=False)
    assert rest.skip_s == 1.5 and rest.metrics["w"]["db"] > res.metrics["w"]["db"] + 10
    with pytest.raises(UsageError, match="whole cycles"):
        evaluate_record(read_record(REF_RIG), P, steady_state=True)


@pytest.mark.slow
def test_run_evaluate_is_what_the_command_prints(tmp_path):
    # the command parses, calls run_evaluate and prints: the library call gives the same
    # document, and the CSV's lift-off columns follow from the F_t estimate and the load
    from qcar_id.evaluation import evaluate_run_report, run_evaluate

    csv = tmp_path / "ts.csv"
    run = run_evaluate(REF_RIG, "thesis", csv=csv, static_load_n=2000.0)
    assert run.kind == "evaluate" and run.written == (("time series", csv),)
    r = runner.invoke(app, ["evaluate", REF_RIG, "--json", "--static-load", "2000"])
    assert r.exit_code == 0, r.output
    assert json.loads(r.output) == json.loads(run.to_json())
    text = evaluate_run_report(run)
    assert text.endswith(f"wrote {csv}") and "tire lift-off" in text
    import pandas as pd

    df = pd.read_csv(csv)
    res = run.result
    np.testing.assert_allclose(df["F_total_hat [N]"], 2000.0 + res.estimates["F_t"], rtol=1e-8)
    assert (df["liftoff [1]"] == (2000.0 + res.estimates["F_t"] <= 0)).all()
    assert run.to_dict()["liftoff"]["static_load_n"] == 2000.0
    # the command module does no computing of its own
    import qcar_id.commands.evaluate as command  # the module imported (checkout or wheel)

    src = Path(command.__file__).read_text()
    assert "run_evaluate(" in src
    for word in ("detect_liftoff", "static_load(", "to_csv", "plot_estimates", "dumps"):
        assert word not in src, word
