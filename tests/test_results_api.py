"""The evaluation results' ``report()`` / ``plot()``, the lazy estimator registry, and
library errors that name parameters (the CLI spells them as flags)."""

from __future__ import annotations

import os
import pickle
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from qcar_id.errors import RecordError, UsageError
from qcar_id.estimator import ESTIMATORS, check_estimator, make_estimator
from qcar_id.params import QuarterCarParams
from qcar_id.records import read_record

ROOT = Path(__file__).resolve().parents[1]
REF_RIG = ROOT / "datasets" / "reference" / "thesis_random_rig.h5"
P = QuarterCarParams.preset("thesis")


@pytest.fixture(scope="module")
def rec():
    return read_record(REF_RIG).slice(0, 12000)  # 12 s


# --- errors that name parameters ---------------------------------------------

def test_naming_spells_parameters_as_names_and_respelled_as_flags():
    e = UsageError.naming("{static_load_n} must be > 0 N, got -5", "static_load_n")
    assert str(e) == "static_load_n must be > 0 N, got -5"
    f = e.respelled({"static_load_n": "--static-load"})
    assert str(f) == "--static-load must be > 0 N, got -5" and type(f) is UsageError
    assert e.respelled({"skip_s": "--skip"}) is e  # names none of them: unchanged
    # the library's own word for a placeholder, and other braces left alone
    g = RecordError.naming("x.h5: {tune} needs w; got {a_s}", tune="tuning")
    assert str(g) == "x.h5: tuning needs w; got {a_s}"
    assert str(g.respelled({"tune": "--tune"})) == "x.h5: --tune needs w; got {a_s}"
    # batch workers send errors through pickle
    h = pickle.loads(pickle.dumps(g))
    assert str(h) == str(g) and str(h.respelled({"tune": "--tune"})).startswith("x.h5: --tune")


def test_plain_errors_are_never_respelled():
    e = UsageError("skip_s must be >= 0")
    assert e.respelled({"skip_s": "--skip"}) is e


# --- the registry --------------------------------------------------------------

@pytest.mark.slow
def test_unknown_name_lists_every_builtin_without_importing_them():
    code = ("import sys\nfrom qcar_id.estimator import check_estimator\n"
            "try:\n    check_estimator('bogus')\nexcept ValueError as e:\n    print(e)\n"
            "print('qcar_id.estimator.kalman' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)}).stdout.splitlines()
    assert out == ["unknown estimator 'bogus'; known: kalman, open-loop", "False"]
    assert set(ESTIMATORS) >= {"open-loop", "kalman"}
    check_estimator("kalman")


def test_make_estimator_with_the_record_derives_the_kalman_levels(rec):
    from qcar_id.estimator.kalman import kalman_for_record

    est = make_estimator("kalman", P, record=rec)
    ref = kalman_for_record(rec, P)
    assert est.settings == ref.settings and est.settings.road_scale is not None
    np.testing.assert_array_equal(est.design.K, ref.design.K)
    with pytest.raises(UsageError, match="derived from a record"):
        make_estimator("kalman", P, fs=1000.0)  # no record: nothing to derive the levels from
    with pytest.raises(UsageError, match="fs"):
        make_estimator("open-loop", P)


# --- report() and plot() -------------------------------------------------------

@pytest.mark.slow
def test_estimate_result_report_and_plot(rec, tmp_path):
    from matplotlib.figure import Figure

    from qcar_id.evaluation import evaluate_record, evaluate_report

    res = evaluate_record(rec, P, skip_s=2.0)
    assert res.report() == evaluate_report(res)
    fig = res.plot()  # nothing written
    assert isinstance(fig, Figure) and not list(tmp_path.iterdir())
    assert len(fig.axes) == 2 * len(res.measured)  # a full and a zoomed panel per estimate
    out = tmp_path / "e.png"
    fig = res.plot(path=out)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # into the caller's axes
    import matplotlib.pyplot as plt

    f2, axes = plt.subplots(len(res.measured), 2)
    assert res.plot(ax=axes) is f2
    plt.close("all")


def test_compare_and_tune_results_report_and_plot(rec):
    from qcar_id.evaluation import compare_record, compare_report, tune_record, tune_report

    cmp = compare_record(rec, P, skip_s=2.0)
    assert cmp.report() == compare_report(cmp)
    fig = cmp.plot()
    bars = [p for p in fig.axes[0].patches]
    assert len(bars) == sum(len(r.metrics) for r in cmp.results.values())
    heights = sorted(b.get_height() for b in bars)
    dbs = sorted(m["db"] for r in cmp.results.values() for m in r.metrics.values())
    np.testing.assert_allclose(heights, dbs)
    tr = tune_record(rec, P, skip_s=2.0, breaks_hz=(0.2, 0.3), zetas=(0.7,), hp_hz=(0.1,),
                     hp_zetas=(0.7,), max_rounds=1)
    assert tr.report() == tune_report(tr)
    fig = tr.plot()
    xs, ys = fig.axes[0].lines[0].get_data()
    np.testing.assert_allclose(ys, [o for _, _, o in tr.candidates])
    import matplotlib.pyplot as plt

    plt.close("all")
