"""The Kalman estimator on the evaluate scoring path, against the open-loop estimator.

Both estimators are scored by qcar_id.estimator.evaluate_record (same
references, skip, AC coupling of F_t); the numbers compared are the two
estimators' scores on the independent reference record and on the rig-like
record, each against the record's truth.
"""

import json
from pathlib import Path

import _measured as measured
import numpy as np
import pytest

import qcar_id.evaluation as compare
import qcar_id.evaluation as estimator
from qcar_id.estimator.kalman import KalmanSettings
from qcar_id.evaluation.analysis import report_section
from qcar_id.params import QuarterCarParams
from qcar_id.records import read_record

ROOT = Path(__file__).resolve().parents[1] / "datasets"
TRUTH = json.loads((ROOT / "reference" / "thesis_random_rig.truth.json").read_text())
P_TRUE = QuarterCarParams(**TRUTH["true_params"])
# docs/measured.toml's "kalman" rows (true parameters, defaults, 5 s skipped, Eq. 5.1 dB)
# plus its margin_db; measured on the reference record: kalman w -11.87, w' -31.89, F_t
# -18.19, F_d -2.33; smoother -21.07 / -35.67 / -21.97 / -6.21; on rig_random.h5: kalman
# -11.61 / -31.73 / -18.67 / -2.55
RECORDS = {"reference": "reference/thesis_random_rig", "rig_random": "rig_random"}


def _assert_readme_scores(metrics, key):
    record, estimator = key
    for name, limit in measured.limits(RECORDS[record], estimator, table="kalman").items():
        assert metrics[name]["db"] <= limit, (key, name, metrics[name]["db"], limit)


@pytest.fixture(scope="module")
def reference_compare():
    rec = read_record(ROOT / "reference" / "thesis_random_rig.h5")
    return compare.compare_record(rec, P_TRUE, smooth=True)


def test_kalman_beats_open_loop_defaults_on_reference(reference_compare):
    r = reference_compare
    ol, ka = r.results["open-loop"].metrics, r.results["kalman"].metrics
    assert ka["w_dot"]["db"] <= ol["w_dot"]["db"] - 3.0
    assert ka["F_t"]["db"] <= ol["F_t"]["db"] - 3.0
    assert ka["w"]["db"] <= ol["w"]["db"]
    _assert_readme_scores(ka, ("reference", "kalman"))  # and absolutely, against the truth
    # same scoring path: same skip, same estimates scored
    assert r.results["kalman"].skip_s == r.results["open-loop"].skip_s
    assert set(ka) == set(ol) == {"w", "w_dot", "F_t", "F_d"}


def test_offline_smoother_reaches_thesis_rig_figure(reference_compare):
    sm = reference_compare.results["kalman-smoother"].metrics
    assert sm["F_t"]["db"] <= -21.8  # Table 5-3's F_t on the rig
    _assert_readme_scores(sm, ("reference", "kalman-smoother"))


def test_compare_report_and_json(reference_compare):
    text = compare.compare_report(reference_compare)
    assert "open-loop" in text and "kalman" in text and "tire lift-off: none" in text
    doc = json.loads(reference_compare.to_json())
    d = doc["difference_db"]["kalman"]
    m = doc["estimators"]
    assert d["F_t"] == pytest.approx(m["kalman"]["metrics"]["F_t"]["db"] - m["open-loop"]["metrics"]["F_t"]["db"])
    assert doc["liftoff"]["kalman"]["samples"] == 0


def test_rig_record_ac_coupled_scores():
    rec = read_record(ROOT / "rig_random.h5")
    p = QuarterCarParams(**json.loads(rec.attrs["params"]))
    ka = compare.evaluate_kalman(rec, p)
    ol = estimator.evaluate_record(rec, p)
    assert isinstance(ka, estimator.EstimateResult) and ka.estimator == "kalman"
    assert any("high-passed at 0.1 Hz" in n for n in ka.notes)
    assert ka.metrics["F_t"]["db"] <= ol.metrics["F_t"]["db"] - 3.0
    assert ka.metrics["w_dot"]["db"] <= ol.metrics["w_dot"]["db"] - 3.0
    assert ka.metrics["w"]["db"] <= ol.metrics["w"]["db"]
    _assert_readme_scores(ka.metrics, ("rig_random", "kalman"))
    assert "bias_a_s" in ka.estimates and np.isfinite(ka.estimates["bias_a_s"]).all()


def test_explicit_settings_are_used():
    rec = read_record(ROOT / "rig_random.h5")
    p = QuarterCarParams(**json.loads(rec.attrs["params"]))
    r = compare.evaluate_kalman(rec.slice(0, 10000), p, KalmanSettings(road="iso8608", fd="markov"))
    assert r.settings["settings"]["road"] == "iso8608"
    assert "ISO 8608" in r.description


@pytest.mark.slow
def test_report_section(tmp_path):
    from qcar_id.document import Document

    rec = read_record(ROOT / "rig_random.h5").slice(0, 20000)
    p = QuarterCarParams(**json.loads(rec.attrs["params"]))
    doc, figs = Document("t"), []
    nums = report_section(doc, rec, p, tmp_path, figs)
    md = doc.to_markdown()
    assert "| F_t |" in md and "kalman - open-loop (dB)" in md and "Model error" in md
    assert figs and figs[0].stat().st_size > 0
    assert nums["difference_db"]["kalman"]["F_t"] < 0
    # the broadband F_d model survives the m_s error far better than the matched one
    ft = nums["m_s_minus_20pct_F_t_db"]
    assert ft["kalman, F_d markov 10 Hz"] < ft["kalman"] - 10.0
