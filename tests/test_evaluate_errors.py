"""``qcar-id evaluate`` on records it cannot score well: one error line, or a note.

Each case runs through the CLI (CliRunner) and checks the exit code, that
stderr holds exactly one ``qcar-id: error:`` line (or nothing) with no
traceback, and that no Python warning was emitted.
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from qcar_id.cli import app
from qcar_id.estimator import register_estimator
from qcar_id.estimator.registry import ESTIMATORS
from qcar_id.records import Record, read_record, write_records

DATA = Path(__file__).resolve().parents[1] / "datasets"
REF_RIG = DATA / "reference" / "thesis_random_rig.h5"
REF_SWEEP = DATA / "reference" / "thesis_sweep_clean.h5"


def invoke(*args):
    """Run the CLI; return the result and the warnings it emitted."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        r = CliRunner().invoke(app, [str(a) for a in args])
    return r, [str(w.message) for w in caught]


def assert_one_error(r, caught, code: int, *words: str) -> str:
    """Exit ``code``, one ``qcar-id: error:`` line on stderr and nothing else, no warnings."""
    assert r.exit_code == code, (r.exit_code, r.stdout, r.stderr)
    lines = r.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("qcar-id: error: "), r.stderr
    assert "Traceback" not in r.stderr and "Traceback" not in r.stdout
    assert not caught, caught
    for w in words:
        assert w in lines[0], (w, lines[0])
    return lines[0]


def assert_clean(r, caught) -> None:
    assert r.exit_code == 0, (r.stdout, r.stderr)
    assert r.stderr == "" and not caught, (r.stderr, caught)


def assert_noted(r, caught, text: str) -> None:
    """Exit 0, ``text`` in a ``note:`` line on stderr (stdout holds results only)."""
    assert r.exit_code == 0, (r.stdout, r.stderr)
    assert not caught, caught
    assert all(ln.startswith("note: ") for ln in r.stderr.splitlines()), r.stderr
    assert text in r.stderr and text not in r.stdout, (r.stdout, r.stderr)


@pytest.fixture(scope="module")
def zeros(tmp_path_factory) -> Path:
    """20 s at 1 kHz, every channel measured and identically zero."""
    n = 20000
    path = tmp_path_factory.mktemp("rec") / "zeros.h5"
    write_records(path, Record({k: np.zeros(n) for k in ("a_s", "a_u", "w", "w_dot", "F_t")}, 1000.0))
    return path


@pytest.fixture(scope="module")
def short(tmp_path_factory) -> Path:
    """The first 50 samples (0.05 s) of the independent reference rig record."""
    path = tmp_path_factory.mktemp("rec") / "short.h5"
    rec = read_record(REF_RIG).slice(0, 50)
    write_records(path, Record(dict(rec.channels), rec.sample_rate_hz))
    return path


# --- finding 1: Kalman on an all-zero record ---------------------------------

def test_kalman_on_zero_accelerations_is_one_line_exit_3(zeros):
    r, caught = invoke("evaluate", zeros, "--estimator", "kalman")
    line = assert_one_error(r, caught, 3, "zeros.h5", "a_s")
    assert "--road-rms" in line  # says how to run anyway
    r, caught = invoke("evaluate", zeros, "--compare")
    assert_one_error(r, caught, 3, "zeros.h5", "a_s")


def test_fit_intensities_rejects_a_flat_spectrum():
    from qcar_id.errors import UsageError
    from qcar_id.estimator.kalman import KalmanSettings, fit_intensities
    from qcar_id.params import QuarterCarParams

    z = np.zeros(20000)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(UsageError, match="a_s"):
            fit_intensities(QuarterCarParams.preset("thesis"), KalmanSettings(), z, z,
                            fs=1000.0, noise=(1e-9, 1e-9))


def test_kalman_with_explicit_levels_runs_on_a_zero_record(zeros):
    # nothing is derived from the record, so there is nothing to refuse: zero estimates,
    # zero measurements, nothing scored
    r, caught = invoke("evaluate", zeros, "--estimator", "kalman", "--road-rms", "1e-3",
                       "--fd-rms", "50", "--noise-std-a-s", "0.01", "--noise-std-a-u", "0.04", "--json")
    assert_clean(r, caught)
    doc = json.loads(r.stdout)
    assert doc["metrics"] == {} and doc["liftoff"]["samples"] == 0


# --- finding 2: --road fit on a short record ----------------------------------

def test_road_fit_on_short_record_is_one_line_exit_3(short):
    r, caught = invoke("evaluate", short, "--estimator", "kalman", "--road", "fit",
                       "--road-rms", "1e-3", "--fd-rms", "50")
    assert_one_error(r, caught, 3, "short.h5", "w", "0.05 s")


def test_fit_road_filter_needs_resolved_band():
    from qcar_id.errors import UsageError
    from qcar_id.estimator.kalman import fit_road_filter

    w = read_record(REF_RIG)["w"]
    with pytest.raises(UsageError, match="too short"):
        fit_road_filter(w[:50], fs=1000.0)
    # a 20 s record is enough: the fitted band brackets the reference's 0.5-15 Hz
    _, info = fit_road_filter(w[:20000], fs=1000.0)
    lo, hi = info["band_hz"]
    assert 0.2 < lo < 1.0 and 10 < hi < 25


# --- finding 3 (evaluate half): a dwell that is not whole cycles --------------

def test_dwell_without_whole_cycles_is_scored_from_rest_with_a_note(tmp_path):
    rec = read_record(REF_SWEEP, "dwell_03Hz")
    n = rec.n - 7  # no longer whole cycles of 3 Hz
    cut = Record({k: v[:n] for k, v in rec.channels.items()}, rec.sample_rate_hz,
                 attrs={"frequency_hz": 3.0})
    path = tmp_path / "cut.h5"
    write_records(path, cut)
    r, caught = invoke("evaluate", path, "--json")
    assert_clean(r, caught)
    doc = json.loads(r.stdout)
    notes = " ".join(doc["notes"])
    assert "not whole cycles" in notes and "from rest" in notes
    assert f"{3.0 * n / 1000.0:.4g} cycles" in notes
    assert doc["skip_s"] == pytest.approx(n / 2000.0)
    r, caught = invoke("evaluate", path)
    assert_noted(r, caught, "not whole cycles")
    # the whole-cycle dwell keeps its steady-state scoring, without that note
    r, caught = invoke("evaluate", REF_SWEEP, "--group", "dwell_03Hz", "--json")
    assert_clean(r, caught)
    doc = json.loads(r.stdout)
    assert doc["skip_s"] == 0.0 and not any("whole cycles" in x for x in doc["notes"])


# --- finding 4: --tune with nothing to score ----------------------------------

def test_tune_with_nothing_to_score_is_one_line_exit_3(zeros):
    r, caught = invoke("evaluate", zeros, "--tune")
    assert_one_error(r, caught, 3, "zeros.h5", "zero")
    assert r.stdout == ""


# --- finding 15: nothing scored on a measured but zero record -----------------

def test_zero_record_says_measured_but_zero(zeros):
    r, caught = invoke("evaluate", zeros)
    assert_noted(r, caught, "w not scored: the measured w is zero after the skip")
    assert "measures none" not in r.stdout + r.stderr
    assert "w, w', F_t measured but zero after the skip" in r.stdout
    assert "F_d not measured" in r.stdout


# --- finding 16: a record far shorter than the estimator's settling time ------

def test_short_record_is_scored_with_a_note(short):
    r, caught = invoke("evaluate", short, "--json")
    assert_clean(r, caught)
    doc = json.loads(r.stdout)
    assert doc["samples_scored"] == 25
    notes = " ".join(doc["notes"])
    assert "start-up transient" in notes and "25 samples" in notes and "0.025 s" in notes
    r, caught = invoke("evaluate", short)
    assert_noted(r, caught, "start-up transient")
    # a record long enough for the default skip gets no such note
    r, caught = invoke("evaluate", REF_RIG, "--json")
    assert_clean(r, caught)
    assert not any("start-up transient" in x for x in json.loads(r.stdout)["notes"])


# --- finding 20 (evaluate half): outputs and options checked before computing -

class _Refuse:
    """An estimator that fails the test if it is ever run."""

    name = "refuse"

    def estimate(self, a_s, a_u, F_c=None):
        raise AssertionError("computed before the outputs were checked")

    def settings_dict(self):
        return {}

    def describe(self):
        return "refuses to run"


@pytest.fixture
def refuse():
    register_estimator("refuse-test", lambda params, fs, settings=None: _Refuse())
    yield "refuse-test"
    ESTIMATORS.pop("refuse-test")


@pytest.mark.parametrize("opt", ["--csv", "--plot"])
def test_output_in_missing_folder_is_refused_before_computing(tmp_path, refuse, opt):
    out = tmp_path / "nodir" / "x.png"
    r, caught = invoke("evaluate", REF_RIG, "--estimator", refuse, opt, out)
    assert_one_error(r, caught, 2, str(out.parent), "does not exist")
    r, caught = invoke("evaluate", REF_RIG, "--estimator", refuse, opt, tmp_path)
    assert_one_error(r, caught, 2, str(tmp_path), "folder")
    exists = tmp_path / "exists.png"
    exists.write_text("keep")
    r, caught = invoke("evaluate", REF_RIG, "--estimator", refuse, opt, exists)
    assert_one_error(r, caught, 2, "--force")
    assert exists.read_text() == "keep"


def test_compare_plot_folder_checked_before_computing(tmp_path, monkeypatch):
    from qcar_id.estimator import openloop as ev

    def boom(*a, **k):
        raise AssertionError("computed before the outputs were checked")

    monkeypatch.setattr(ev.OpenLoopEstimator, "estimate", boom)
    r, caught = invoke("evaluate", REF_RIG, "--compare", "--plot", tmp_path / "no" / "f.png")
    assert_one_error(r, caught, 2, "does not exist")


def test_kalman_options_checked_before_the_road_fit(monkeypatch):
    import qcar_id.estimator.kalman.tuning as kf

    def boom(*a, **k):
        raise AssertionError("road filter fitted before the options were checked")

    monkeypatch.setattr(kf, "fit_road_filter", boom)
    r, caught = invoke("evaluate", REF_RIG, "--estimator", "kalman", "--road", "fit", "--lag", "-1")
    assert_one_error(r, caught, 2, "lag_s")
    r, caught = invoke("evaluate", REF_RIG, "--estimator", "kalman", "--road", "fit",
                       "--road-band", "15:0.5")
    assert_one_error(r, caught, 2, "band_hz")
    r, caught = invoke("evaluate", REF_RIG, "--estimator", "kalman", "--road", "fit",
                       "--skip", "1000")
    assert_one_error(r, caught, 2, "skip")


def test_option_values_checked_before_the_record_is_read(tmp_path):
    missing = tmp_path / "missing.h5"
    for args, word in ((["--estimator", "kalman", "--lag", "-1"], "lag_s"),
                       (["--compare", "--fd", "bogus"], "F_d model"),
                       (["--integrator", "trapezoid"], "integrator"),
                       (["--static-load", "-5"], "--static-load"),
                       (["--road-from", REF_RIG], "--road-from")):
        r, caught = invoke("evaluate", missing, *args)
        assert_one_error(r, caught, 2, word)
