"""Data checks (qcar_id.checks) and the verdict on a fit (qcar_id.fit.verdict)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from _reference import THESIS, char_poly
from typer.testing import CliRunner

from qcar_id.checks import CHECKS, check_record, check_records, checks_report
from qcar_id.cli import app
from qcar_id.errors import RecordError
from qcar_id.fit import FitOptions, fit_records, fit_report
from qcar_id.params import QuarterCarParams
from qcar_id.records import Record, read_records, write_records
from qcar_id.simulate import RandomSettings, SensorSettings, random_record

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = sorted(ROOT.glob("datasets/*.h5")) + sorted(ROOT.glob("datasets/reference/*.h5"))
TRUTH = QuarterCarParams.preset("thesis")
G = 9.80665  # standard gravity, typed here on purpose


@pytest.fixture(scope="module")
def rec():
    return random_record(TRUTH, RandomSettings(duration_s=10, seed=4), SensorSettings(noise=0.01),
                         positions=True)


def _mod(rec, fs=None, **changes):
    ch = dict(rec.channels)
    for k, f in changes.items():
        ch[k] = f(np.array(ch[k]))
    return Record(ch, rec.sample_rate_hz if fs is None else fs)


def _only(findings, check):
    assert [f.check for f in findings] == [check], [f.message for f in findings]
    return findings[0]


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.name)
@pytest.mark.parametrize("params", ["thesis-initial", "thesis"])
def test_every_check_is_silent_on_the_shipped_datasets(path, params):
    assert check_records(read_records(path), params) == []


def test_a_good_record_passes(rec):
    assert check_record(rec) == []


def test_gravity_left_in_an_accelerometer(rec):
    f = _only(check_record(_mod(rec, a_s=lambda x: x - G)), "gravity")
    assert f.channel == "a_s" and f.value == pytest.approx(np.mean(rec["a_s"]) - G)
    assert "a_s" in f.message and "-1.00" in f.message and "gravity" in f.message
    assert "--detrend" in f.message
    again = _only(check_record(_mod(rec, a_s=lambda x: x - G), detrend=True), "gravity")
    assert "use --detrend" not in again.message  # given already
    # a bias of 0.1 g is no gravity
    assert check_record(_mod(rec, a_u=lambda x: x + 0.1 * G)) == []


def test_static_load_left_in_the_tire_force(rec):
    static = (TRUTH.m_s + TRUTH.m_u) * G
    f = _only(check_record(_mod(rec, F_t=lambda x: x + static), TRUTH), "static_load")
    assert f.channel == "F_t" and f.value == pytest.approx(static, rel=1e-3)
    assert "1.00 times the static wheel load" in f.message and "remove_static" in f.message


def test_sample_interval_written_as_the_rate_is_an_input_error(rec):
    bad = Record(dict(rec.channels), 0.001)
    with pytest.raises(RecordError, match=r"sample_rate_hz 0\.001: did you write the sample interval"):
        check_record(bad)
    with pytest.raises(RecordError, match="sample interval"):
        fit_records([bad])
    # at or below twice the highest mode the model cannot be sampled: an input error, not a crash
    for fs in (1.5, 5.0, 30.0):
        with pytest.raises(RecordError, match="twice the highest mode"):
            fit_records([Record(dict(rec.channels), fs)])
        with pytest.raises(RecordError, match="Nyquist"):
            fit_records([Record(dict(rec.channels), fs)], FitOptions(domain="frequency"))


def test_sample_rate_below_ten_times_the_highest_mode(rec):
    low = random_record(TRUTH, RandomSettings(duration_s=20, fs=100.0, oversample=20, seed=2))
    f = _only(check_record(low, "thesis"), "sample_rate")
    # the highest mode of Table 4-2: roots of det(M s^2 + C s + K), typed independently
    f_top = max(abs(np.roots(char_poly(THESIS)))) / (2 * np.pi)
    assert f.value == 100.0 and f"{f_top:.3g} Hz" in f.message and f"{f_top:.3g}" == "22.6"
    ok = random_record(TRUTH, RandomSettings(duration_s=20, fs=10.5 * f_top, oversample=20, seed=2))
    assert check_record(ok, "thesis") == []


@pytest.mark.parametrize("ch", ["a_s", "a_u", "x_s", "x_u"])
def test_inverted_sign(rec, ch):
    f = _only(check_record(_mod(rec, **{ch: lambda x: -x})), "sign")
    assert f.channel == ch and f.value < -0.7 and f"--scale {ch}=-1" in f.message


def test_clipping(rec):
    lim = 0.6 * np.max(np.abs(rec["a_u"]))
    found = check_record(_mod(rec, a_u=lambda x: np.clip(x, -lim, lim)))
    assert {x.check for x in found} == {"clipping"} and {x.channel for x in found} == {"a_u"}
    assert any("upper extreme" in x.message for x in found)


def test_stuck_sensor(rec):
    def hold(x):
        x[3000:3400] = x[3000]
        return x

    f = _only(check_record(_mod(rec, x_s=hold)), "stuck")
    assert f.channel == "x_s" and f.value == pytest.approx(0.4) and "t = 3 s" in f.message
    whole = _only(check_record(_mod(rec, a_s=lambda x: np.full_like(x, 0.3))), "stuck")
    assert "whole record" in whole.message and "0.3 m/s^2" in whole.message
    assert check_record(_mod(rec, a_s=lambda x: np.zeros_like(x))) == []  # the fit says "all zero"
    # a run of 0.1 s is not stuck
    def short(x):
        x[3000:3100] = x[3000]
        return x

    assert check_record(_mod(rec, x_s=short)) == []


def test_report_and_names(rec):
    found = check_record(_mod(rec, a_s=lambda x: x + G, a_u=lambda x: -x))
    assert [f.check for f in found] == ["gravity", "sign"]
    text = checks_report(found)
    assert text.splitlines()[0].startswith("warning: <memory>: a_s: mean")
    assert checks_report([f.to_dict() for f in found]) == text
    assert set(CHECKS) >= {f.check for f in found}


# --- the verdict ------------------------------------------------------------------------

def _fit(record, **kw):
    return fit_records([record], FitOptions(wide=True, **kw))


def test_verdict_good_on_a_good_record_and_shipped_rig_record():
    r = _fit(random_record(TRUTH, RandomSettings(duration_s=10, seed=4), SensorSettings(noise=0.01)))
    assert r.verdict == {"verdict": "good", "reasons": [], "causes": []}
    assert json.loads(r.to_json())["quality"]["verdict"] == "good"
    assert "verdict: good" in fit_report(r)


def test_inverted_a_u_is_poor_and_says_sign_first(rec):
    r = _fit(_mod(rec, a_u=lambda x: -x), detrend=True)
    assert r.verdict["verdict"] == "poor"
    assert r.verdict["causes"][0].startswith("sign: a_u")
    assert [c["check"] for c in r.checks] == ["sign"]
    lines = [w for w in r.warnings if w.startswith("the fit is poor")]
    assert len(lines) == 1 and "(1) sign: a_u" in lines[0]
    # never an option given already
    assert not any("--wide" in w or "--detrend" in w for w in r.warnings)


def test_gravity_in_a_s_is_poor_and_says_offsets_first(rec):
    r = _fit(_mod(rec, a_s=lambda x: x + G))
    assert r.verdict["verdict"] == "poor"
    first = r.verdict["causes"][0]
    assert first.startswith("offsets: a_s") and "--detrend" in first
    assert any("a_s: output error" in x for x in r.verdict["reasons"])
    # with --detrend the offset is estimated: the fit is good, the check still reports the mean
    rd = _fit(_mod(rec, a_s=lambda x: x + G), detrend=True)
    assert rd.verdict["verdict"] == "good" and rd.offsets[0]["a_s"] == pytest.approx(G, abs=1e-3)
    assert [c["check"] for c in rd.checks] == ["gravity"]


def test_static_load_in_f_t_is_poor_and_says_offsets_first(rec):
    static = (TRUTH.m_s + TRUTH.m_u) * G
    r = _fit(_mod(rec, F_t=lambda x: x + static), channels=("a_s", "a_u", "F_t"))
    assert r.verdict["verdict"] == "poor"
    first = r.verdict["causes"][0]
    assert first.startswith("offsets: F_t") and "static load" in first
    assert "--detrend" not in first  # it does not act on F_t


def test_doubtful_when_coloured_residuals_and_parameters_on_bounds():
    rec4 = random_record(TRUTH, RandomSettings(duration_s=4, seed=7))
    r = fit_records([rec4], FitOptions())  # thesis-initial, thesis bounds: k_s, b_s, ... on bounds
    assert r.verdict["verdict"] in ("doubtful", "poor")
    assert any("or --wide" in c for c in r.verdict["causes"])  # --wide not given: suggested


def test_cli_fit_prints_checks_on_stderr_and_verdict_in_json(rec, tmp_path):
    path = tmp_path / "inv.h5"
    write_records(path, _mod(rec, a_u=lambda x: -x))
    res = CliRunner().invoke(app, ["fit", str(path), "--wide", "--json"])
    assert res.exit_code in (0, 4), res.output
    doc = json.loads(res.stdout)
    assert doc["quality"]["verdict"] == "poor" and doc["checks"][0]["channel"] == "a_u"
    err = [ln for ln in res.stderr.splitlines() if ln.startswith("warning:")]
    assert any(": a_u: the measured transfer" in ln for ln in err)
    assert any(ln.startswith("warning: the fit is poor") for ln in err)
    bad = tmp_path / "dt.h5"
    write_records(bad, Record(dict(rec.channels), 0.001))
    res = CliRunner().invoke(app, ["fit", str(bad)])
    assert res.exit_code == 3
    assert "sample_rate_hz 0.001: did you write the sample interval?" in res.stderr
    assert "internal error" not in res.stderr
    res = CliRunner().invoke(app, ["evaluate", str(bad), "--params", "thesis"])
    assert res.exit_code == 3 and "did you write the sample interval?" in res.stderr


def test_cli_evaluate_warns_on_stderr_and_in_json(rec, tmp_path):
    path = tmp_path / "grav.h5"
    write_records(path, _mod(rec, a_s=lambda x: x + G))
    res = CliRunner().invoke(app, ["evaluate", str(path), "--params", "thesis", "--json"])
    assert res.exit_code == 0, res.output
    json.loads(res.stdout)  # the document alone on stdout
    assert "warning: " in res.stderr and "a_s: mean" in res.stderr and "near 1 g" in res.stderr


def test_welch_pair_matches_scipy():
    """The checks' own Welch estimate (no scipy.signal import on a fit) is scipy's."""
    from scipy import signal

    from qcar_id.checks import _welch_pair

    rng = np.random.default_rng(3)
    for n, nper in ((10_000, 1024), (5000, 5000), (7001, 333), (70_000, 512)):
        x = rng.standard_normal(n) + 0.3
        y = np.convolve(x, [0.5, -0.2, 0.1], mode="same") + 0.1 * rng.standard_normal(n)
        f, Pxx, Pxy = _welch_pair(x, y, fs=250.0, nperseg=nper)
        fr, Pr = signal.welch(x, fs=250.0, nperseg=nper)
        _, Cr = signal.csd(x, y, fs=250.0, nperseg=nper)
        np.testing.assert_allclose(f, fr, rtol=1e-15)
        np.testing.assert_allclose(Pxx, Pr, rtol=1e-10, atol=1e-14 * Pr.max())
        np.testing.assert_allclose(Pxy, Cr, rtol=1e-10, atol=1e-14 * np.abs(Cr).max())


def test_welch_pair_memo_reuses_x_and_matches_scipy():
    """With a memo (the sign check of several channels against w), x's transforms are kept:
    every channel's cross spectrum is still scipy's, and the same numbers as without it."""
    from scipy import signal

    from qcar_id.checks import _welch_pair

    rng = np.random.default_rng(4)
    for n, nper in ((10_000, 1024), (7001, 333), (70_000, 512)):
        x = rng.standard_normal(n) + 0.3
        memo: dict = {}
        for taps in ([0.5, -0.2, 0.1], [-1.0, 0.3], [0.2, 0.2, 0.2, 0.2]):
            y = np.convolve(x, taps, mode="same") + 0.1 * rng.standard_normal(n)
            f, Pxx, Pxy = _welch_pair(x, y, fs=250.0, nperseg=nper, memo=memo)
            fr, Pr = signal.welch(x, fs=250.0, nperseg=nper)
            _, Cr = signal.csd(x, y, fs=250.0, nperseg=nper)
            np.testing.assert_allclose(Pxx, Pr, rtol=1e-10, atol=1e-14 * Pr.max())
            np.testing.assert_allclose(Pxy, Cr, rtol=1e-10, atol=1e-14 * np.abs(Cr).max())
            f0, P0, C0 = _welch_pair(x, y, fs=250.0, nperseg=nper)
            assert np.array_equal(P0, Pxx) and np.array_equal(C0, Pxy) and np.array_equal(f0, f)
        assert len(memo) == 1  # one x, transformed once
        Pxx[:] = 0.0  # a caller's change to the returned spectrum does not reach the memo
        assert np.array_equal(_welch_pair(x, y, fs=250.0, nperseg=nper, memo=memo)[1], P0)
