"""Records read in chunks (qcar_id.stream): Welch accumulated across chunks, the data checks,
``evaluate`` and ``frf random`` on a lazily read record equal to the whole-record results."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy import signal

from qcar_id.checks import check_lazy_record, check_record
from qcar_id.params import QuarterCarParams
from qcar_id.records import Record, read_record, write_records
from qcar_id.simulate import RandomSettings, SensorSettings, random_record
from qcar_id.stream import RunningStats, WelchAccumulator, open_record

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = [ROOT / "datasets/rig_random.h5", ROOT / "datasets/clean_random.h5",
           ROOT / "datasets/reference/thesis_random_rig.h5"]
TRUTH = QuarterCarParams.preset("thesis")
G = 9.80665


@pytest.mark.parametrize(("nper", "nover", "chunk"),
                         [(512, 256, 777), (500, 100, 1), (256, 0, 5000), (1024, 1023, 300),
                          (513, 256, 10_007)])
def test_welch_accumulated_over_chunks_equals_scipy_on_the_whole_record(nper, nover, chunk):
    x = np.random.default_rng(1).standard_normal((3, 10_007))
    acc = WelchAccumulator(3, signal.get_window("hann", nper), nper - nover)
    for a in range(0, x.shape[1], chunk):
        acc.update(x[:, a:a + chunk])
    f, P02 = signal.csd(x[0], x[2], fs=100.0, nperseg=nper, noverlap=nover)
    _, P11 = signal.welch(x[1], fs=100.0, nperseg=nper, noverlap=nover)
    assert np.allclose(acc.freqs(100.0), f, rtol=0, atol=1e-12)
    np.testing.assert_allclose(acc.csd(0, 2, fs=100.0), P02, rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(acc.csd(1, 1, fs=100.0).real, P11, rtol=1e-10, atol=1e-14)
    assert acc.nseg == (x.shape[1] - nper) // (nper - nover) + 1


def test_running_stats_equal_numpy():
    x = np.random.default_rng(2).normal(3.0, 0.01, 10_001)
    st = RunningStats()
    for a in range(0, x.size, 333):
        st.update(x[a:a + 333])
    assert st.mean == pytest.approx(np.mean(x), rel=1e-14)
    assert st.m2 == pytest.approx(np.sum((x - x.mean()) ** 2), rel=1e-10)
    assert (st.min, st.max) == (x.min(), x.max())


@pytest.fixture(scope="module")
def rec():
    return random_record(TRUTH, RandomSettings(duration_s=10, seed=4), SensorSettings(noise=0.01),
                         positions=True)


def _hold(x):
    x[3000:3400] = x[3000]
    return x


def _clip(x):
    lim = 0.6 * np.max(np.abs(x))
    return np.clip(x, -lim, lim)


MODS = {
    "good": {},
    "gravity": {"a_s": lambda x: x - G},
    "static": {"F_t": lambda x: x + 2500.0},
    "sign": {"a_u": lambda x: -x, "x_s": lambda x: -x},
    "clipping": {"a_u": _clip},
    "stuck": {"x_s": _hold},
    "constant": {"a_s": lambda x: np.full_like(x, 0.3)},
}


@pytest.mark.parametrize("case", list(MODS))
def test_chunked_checks_equal_the_whole_record_checks(rec, case, tmp_path):
    ch = {k: MODS[case].get(k, lambda x: x)(np.array(v)) for k, v in rec.channels.items()}
    r = Record(ch, rec.sample_rate_hz)
    path = write_records(tmp_path / "r.h5", r)
    whole = check_record(read_record(path))
    for chunk in (997, 4096, 10**6):  # chunk boundaries inside runs and segments
        lazy = check_lazy_record(open_record(path), chunk=chunk)
        assert [(f.check, f.channel, f.message) for f in lazy] == \
            [(f.check, f.channel, f.message) for f in whole]
        for a, b in zip(lazy, whole, strict=True):
            assert a.value == pytest.approx(b.value, rel=1e-9)
    if case != "good":
        assert whole


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.name)
def test_chunked_checks_silent_on_the_shipped_records(path):
    assert check_lazy_record(open_record(path), "thesis", chunk=7000) == []


# --- evaluate ---------------------------------------------------------------

def _same_scores(a, b, rel=1e-12):
    assert a.metrics.keys() == b.metrics.keys() and a.unscored == b.unscored
    for k, m in a.metrics.items():
        for q, v in m.items():
            assert b.metrics[k][q] == pytest.approx(v, rel=rel, abs=1e-12), (k, q)
    assert b.liftoff.count == a.liftoff.count
    assert np.array_equal(b.liftoff.flags, a.liftoff.flags)
    assert b.liftoff.min_total_n == pytest.approx(a.liftoff.min_total_n, rel=1e-12)
    assert b.samples_scored == a.samples_scored


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.name)
@pytest.mark.parametrize("chunk", [1000, 4096, 10**6])
def test_chunked_evaluate_equals_the_whole_record(path, chunk):
    from qcar_id.evaluation.scoring import evaluate_record
    from qcar_id.evaluation.streamed import evaluate_stream

    whole = evaluate_record(read_record(path), TRUTH)
    _same_scores(whole, evaluate_stream(open_record(path), TRUTH, chunk=chunk))


def test_chunked_evaluate_estimates_equal_the_whole_record_filters():
    """The open-loop chain run chunk by chunk from the carried state equals one run from rest
    (the filters' zi carried by lfilter/sosfilt), with a high-pass and the exact Z_u form."""
    from qcar_id.estimator.openloop import EstimatorSettings, OpenLoopEstimator

    r = read_record(SHIPPED[0])
    s = EstimatorSettings(highpass="complex", far_pole_factor=None)
    whole = OpenLoopEstimator(TRUTH, fs=r.sample_rate_hz, settings=s).estimate(r["a_s"], r["a_u"],
                                                                                 r["F_c"])
    est = OpenLoopEstimator(TRUTH, fs=r.sample_rate_hz, settings=s)
    parts = [est.process(r["a_s"][a:a + 777], r["a_u"][a:a + 777], r["F_c"][a:a + 777])
             for a in range(0, r.n, 777)]
    for k, v in whole.items():
        got = np.concatenate([p[k] for p in parts])
        assert np.max(np.abs(got - v)) <= 1e-12 * np.max(np.abs(v)), k


def test_chunked_evaluate_without_w_dot_uses_the_spline_derivative(tmp_path):
    from qcar_id.evaluation.scoring import evaluate_record
    from qcar_id.evaluation.streamed import evaluate_stream

    r = read_record(SHIPPED[0])
    ch = {k: v for k, v in r.channels.items() if k != "w_dot"}
    path = write_records(tmp_path / "nowdot.h5", Record(ch, r.sample_rate_hz,
                                                        channel_attrs=r.channel_attrs))
    whole = evaluate_record(read_record(path), TRUTH)
    lazy = evaluate_stream(open_record(path), TRUTH, chunk=5000)
    _same_scores(whole, lazy, rel=1e-10)
    assert any("cubic spline" in n for n in lazy.notes)


@pytest.mark.slow
def test_run_evaluate_streamed_writes_the_same_csv_and_document(tmp_path):
    from qcar_id.evaluation.run import run_evaluate

    a = run_evaluate(SHIPPED[0], csv=tmp_path / "a.csv")
    b = run_evaluate(SHIPPED[0], csv=tmp_path / "b.csv", stream=True)
    assert (tmp_path / "a.csv").read_bytes() == (tmp_path / "b.csv").read_bytes()
    da, db = a.to_dict(), b.to_dict()
    assert [n for n in db.pop("notes") if "chunks" not in n] == da.pop("notes")
    _same_scores(a.result, b.result)
    da.pop("metrics"), db.pop("metrics")
    assert da == db
    assert "read in chunks" in b.report()


def test_run_evaluate_stream_refuses_what_needs_the_whole_record(tmp_path):
    from qcar_id.errors import UsageError
    from qcar_id.evaluation.run import run_evaluate

    for kw in ({"tune": True}, {"compare": True}, {"estimator": "kalman"},
               {"plot": tmp_path / "p.png"}):
        with pytest.raises(UsageError, match="stream"):
            run_evaluate(SHIPPED[0], stream=True, **kw)


# --- frf random ---------------------------------------------------------------

@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.name)
@pytest.mark.parametrize(("chunk", "kw"), [(3001, {}), (10**6, {}),
                                           (4999, {"nperseg": 1000, "noverlap": 300})])
def test_random_frf_in_chunks_equals_the_whole_record(path, chunk, kw):
    from qcar_id.frf import random_frf

    whole = random_frf(read_record(path), **kw)
    lazy = random_frf(open_record(path), chunk=chunk, **kw)
    assert lazy.settings == whole.settings and lazy.warnings == whole.warnings
    assert len(lazy.points) == len(whole.points)
    for a, b in zip(lazy.points, whole.points, strict=True):
        assert (a.frequency_hz, a.output) == (b.frequency_hz, b.output)
        assert abs(a.measured - b.measured) <= 1e-10 * abs(b.measured)
        assert abs(a.h2 - b.h2) <= 1e-10 * abs(b.h2)
        assert a.coherence == pytest.approx(b.coherence, rel=1e-10)


def test_random_frf_in_chunks_matches_scipy_csd(tmp_path):
    """H1 of the chunked pass against scipy.signal.csd / welch of the whole record."""
    from qcar_id.frf import random_frf

    r = read_record(SHIPPED[1])
    got = random_frf(open_record(SHIPPED[1]), chunk=1234, band_hz=(1.0, 20.0))
    f, Pww = signal.welch(r["w"], fs=r.sample_rate_hz, nperseg=4096)
    _, Pwy = signal.csd(r["w"], r["a_u"], fs=r.sample_rate_hz, nperseg=4096)
    pts = [p for p in got.points if p.output == "a_u"]
    for p in pts:
        k = int(np.argmin(np.abs(f - p.frequency_hz)))
        assert abs(p.measured - Pwy[k] / Pww[k]) <= 1e-9 * abs(p.measured)
    assert len(pts) > 60


def test_long_records_in_memory_are_checked_in_chunks(rec, monkeypatch):
    """check_record on a record over CHUNKED_ABOVE samples takes the chunked path, same findings."""
    import qcar_id.checks as checks

    ch = {k: MODS["stuck"].get(k, lambda x: x)(np.array(v)) for k, v in rec.channels.items()}
    ch["a_s"] = ch["a_s"] - G
    r = Record(ch, rec.sample_rate_hz)
    whole = check_record(r)
    monkeypatch.setattr(checks, "CHUNKED_ABOVE", 1000)
    called = []
    real = checks.check_lazy_record
    monkeypatch.setattr(checks, "check_lazy_record", lambda *a, **k: called.append(1) or real(*a, **k))
    got = check_record(r)
    assert called and [f.message for f in got] == [f.message for f in whole]
    assert {f.check for f in got} == {"gravity", "stuck"}


@pytest.mark.parametrize("seed", range(6))
def test_runs_in_chunks_equal_the_whole_channel(seed):
    """Runs at the extremes and the first longest run, chunk boundaries anywhere, extremes
    that move as the chunks come (the counts at an extreme restart when it moves)."""
    from qcar_id.checks import _Runs, _runs

    rng = np.random.default_rng(seed)
    x = np.repeat(rng.integers(-3, 4, 400), rng.integers(1, 9, 400)).astype(float)
    x += np.linspace(0, 2, x.size).round()  # the maximum rises late
    starts, lengths = _runs(x)
    vals = x[starts]
    k = int(np.argmax(lengths))
    want = ({v: (int(np.sum((vals == v) & (lengths >= 3))), int(np.sum(lengths[vals == v])))
             for v in (x.max(), x.min())}, (int(lengths[k]), float(vals[k]), int(starts[k])))
    for chunk in (1, 7, 64, x.size):
        r = _Runs()
        for a in range(0, x.size, chunk):
            r.update(a, x[a:a + chunk])
        assert (r.lo, r.hi) == (x.min(), x.max())
        assert r.result() == want, chunk


def test_cli_evaluate_reads_a_long_record_in_chunks(monkeypatch, tmp_path):
    """``qcar-id evaluate`` on a record over STREAM_ABOVE_S (lowered here to 30 s): read in
    chunks, the same JSON scores as the whole-record run; with --plot it reads it whole."""
    import json

    from typer.testing import CliRunner

    import qcar_id.evaluation.streamed as streamed
    from qcar_id.cli import app

    f = str(SHIPPED[0])
    whole = json.loads(CliRunner().invoke(app, ["evaluate", f, "--json"]).stdout)
    monkeypatch.setattr(streamed, "STREAM_ABOVE_S", 30.0)
    r = CliRunner().invoke(app, ["evaluate", f, "--json"])
    assert r.exit_code == 0, r.output
    doc = json.loads(r.stdout)
    assert any("read in chunks" in n for n in doc["notes"])
    for k, m in whole["metrics"].items():
        for q, v in m.items():
            assert doc["metrics"][k][q] == pytest.approx(v, rel=1e-12)
    r = CliRunner().invoke(app, ["evaluate", f, "--json", "--plot", str(tmp_path / "p.png")])
    assert r.exit_code == 0 and not any("read in chunks" in n
                                        for n in json.loads(r.stdout)["notes"])
