"""What a fit says about itself: quality lines, identifiability, excitation, plausibility (issue 13)."""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from qcar_id.fit import FitOptions, fit_records
from qcar_id.fit.core import _check_excitation, excitation_lines
from qcar_id.fit.inputs import prepare_inputs
from qcar_id.fit.result import conditioning, fit_report
from qcar_id.fit.verdict import implausible, judge, unit_factors
from qcar_id.params import PARAM_NAMES, QuarterCarParams, load_params
from qcar_id.records import Record, read_record

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def freq_fit():
    rec = read_record(ROOT / "datasets/clean_random.h5")
    return fit_records(rec, FitOptions(domain="frequency", wide=True)), rec


def test_each_channel_has_one_quality_line_with_named_figures(freq_fit):
    r, rec = freq_fit
    text = fit_report(r)
    assert "residual RMS / channel RMS" not in text  # the old, unnamed second figure
    for q in r.quality:
        lines = [ln for ln in text.splitlines() if ln.startswith(f"  {q['record']}: {q['channel']} ")]
        assert len(lines) == 1, lines
        assert "RMS error" in lines[0] and "in band" in lines[0] and "lags outside" in lines[0]
    # Eq. 5.2 and Eq. 5.1 are one quantity: % = 100 * 10**(dB/20)
    for q in r.quality:
        assert q["percent"] == pytest.approx(100 * 10 ** (q["db"] / 20), rel=1e-9)
    # the in-band figure is the cost's own residual: by Parseval its squares, times the channel's
    # mean square over its residual scale, add up to the solver's (normalised) cost
    n_obs, N = r.solver["n_obs"], rec.n
    total = sum((q["band_percent"] / 100) ** 2 * N for q in r.quality)  # RMS == scale for a_s, a_u
    assert total / (2 * n_obs) == pytest.approx(r.solver["cost"], rel=1e-6)
    assert all(q["band_hz"][0] > 0 for q in r.quality)


def test_infinite_condition_number_is_explained(freq_fit):
    r, _ = freq_fit
    inf = dataclasses.replace(r, condition_number=float("inf"))
    line = next(ln for ln in fit_report(inf).splitlines() if ln.startswith("condition number"))
    assert "inf" in line and "rank 6 of 7" in line and "common scale" in line  # accelerations only
    assert r.rank == 6 and r.undetermined[0].startswith("the common scale")


def test_a_note_prints_once():
    recs = [read_record(ROOT / "datasets/clean_random.h5")] * 2
    r = fit_records(recs, FitOptions(domain="frequency", detrend=True, max_iter=3))
    text = fit_report(r)
    for nt in r.notes:
        assert text.count(f"note: {nt}") == 1
    assert sum("--detrend has no effect" in n for n in r.notes) == 1
    doubled = dataclasses.replace(r, warnings=("w1", "w1"), notes=("n1", "n1"))
    assert fit_report(doubled).count("warning: w1") == 1 and fit_report(doubled).count("note: n1") == 1


def test_conditioning_names_the_null_directions():
    rng = np.random.default_rng(1)
    J = rng.standard_normal((200, 7))
    J -= J.mean(axis=1, keepdims=True)  # every row orthogonal to (1, ..., 1): the scale is free
    cond, rank, und = conditioning(J.T @ J, list(PARAM_NAMES))
    assert rank == 6 and len(und) == 1 and und[0].startswith("the common scale")
    assert cond > 1e12
    J2 = rng.standard_normal((200, 7))
    J2[:, 4] = 3.0 * J2[:, 2]  # b_s acts as k_s does: one combination of the two is free
    cond, rank, und = conditioning(J2.T @ J2, list(PARAM_NAMES))
    assert rank == 6 and und == ("a combination of k_s, b_s",)
    cond, rank, und = conditioning(np.eye(7), list(PARAM_NAMES))
    assert (cond, rank, und) == (1.0, 7, ())


def test_excitation_lines_count_a_sine_once_and_noise_many():
    fs, n = 1000.0, 3000
    t = np.arange(n) / fs
    u = np.zeros((n, 4))
    u[:, 0] = 2e-3 * np.sin(2 * np.pi * 8.15 * t)  # not a whole number of cycles: leakage
    f = excitation_lines(u, fs)
    assert f.size == 1 and abs(f[0] - 8.15) < fs / n
    u[:, 0] += 2e-3 * np.sin(2 * np.pi * 13.0 * t)
    assert excitation_lines(u, fs).size == 2
    u[:, 0] = np.random.default_rng(0).standard_normal(n)
    assert excitation_lines(u, fs).size > 100


def _check(recs, **kw):
    opts = FitOptions(**kw)
    from qcar_id.fit.options import resolve_bounds

    bounds = resolve_bounds(opts, opts.initial_params())
    return _check_excitation(recs, [prepare_inputs(r, opts) for r in recs], opts, bounds)


def test_a_single_dwell_is_flagged_and_a_sweep_or_random_record_is_not():
    dwell = read_record(ROOT / "datasets/sweep.h5", group="dwell_08Hz")
    (f,) = _check([dwell])
    assert f.check == "excitation" and f.value == 1
    assert "1 frequency" in f.message and "8 Hz" in f.message and "sine dwell" in f.message
    groups = [f"dwell_{k:02d}Hz" for k in range(3, 20)]
    assert _check([read_record(ROOT / "datasets/sweep.h5", group=g) for g in groups]) == []
    assert _check([read_record(ROOT / "datasets/clean_random.h5")]) == []
    # one channel, two dwells: 2 x 2 numbers for the six ratios is too few
    two = [read_record(ROOT / "datasets/sweep.h5", group=g) for g in ("dwell_05Hz", "dwell_12Hz")]
    assert _check(two, channels=("a_s",))[0].value == 2
    assert _check(two) == []  # 2 channels x 2 dwells x (gain, phase) = 8 numbers >= 6


def test_cli_one_dwell_says_why_in_one_line_on_stderr(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    p = subprocess.run([sys.executable, "-m", "qcar_id", "fit", str(ROOT / "datasets/sweep.h5"),
                        "--group", "dwell_08Hz", "--max-iter", "3"], capture_output=True, text=True,
                       env=env, cwd=tmp_path, timeout=300)
    why = [ln for ln in p.stderr.splitlines() if "frequenc" in ln and "sine dwell" in ln]
    assert len(why) == 1 and why[0].startswith("warning: ")
    assert "sine dwell" not in p.stdout


def test_implausible_parameters():
    assert implausible(load_params("thesis")) == []
    assert implausible(load_params("thesis-initial")) == []
    # what a --wide fit made of a record with a_s in g (measured: all four poles real)
    odd = implausible(QuarterCarParams(250.9, 1.59, 33.0, 42400.0, 689.0, 10.5, 1400.0))
    assert any("mass ratio" in o for o in odd) and any("no oscillating mode" in o for o in odd)
    p0 = load_params("thesis-initial")
    p = dataclasses.replace(p0, k_s=p0.k_s * 9.80665)
    assert unit_factors(p, p0) == ["k_s 9.81 times its start (about 9.80665: g written as m/s^2?)"]
    assert unit_factors(p0, p0) == []


def test_verdict_poor_for_parameters_no_car_has():
    q = [{"record": "r", "channel": "a_s", "db": -40.0, "percent": 1.0, "fit_percent": 99.0}]
    w = [{"record": "r", "channel": "a_s", "n_outside": 0, "lags": 25, "white": True}]
    assert judge(q, w, params=load_params("thesis"))["verdict"] == "good"
    v = judge(q, w, params=QuarterCarParams(250.9, 1.59, 33.0, 42400.0, 689.0, 10.5, 1400.0))
    assert v["verdict"] == "poor" and "no quarter car" in v["reasons"][0]
    assert any(c.startswith("units:") for c in v["causes"])
    p0 = load_params("thesis-initial")
    # k_s in N/m read from a file in kgf/m: a plausible car (body mode within 0.3-8 Hz), a doubt
    v = judge(q, w, params=dataclasses.replace(p0, k_s=p0.k_s * 9.80665), initial=p0)
    assert v["verdict"] == "doubtful" and "9.81" in v["reasons"][0]
    # a damping the data barely determine may wander 1000x from its start: no unit doubt
    v = judge(q, w, params=dataclasses.replace(p0, b_u=p0.b_u * 1000), initial=p0)
    assert v["verdict"] == "good"


def test_a_s_in_g_fails_loudly_with_wide():
    rec = read_record(ROOT / "datasets/clean_random.h5")
    ch = dict(rec.channels)
    ch["a_s"] = ch["a_s"] / 9.80665  # left in g
    r = fit_records(Record(ch, rec.sample_rate_hz), FitOptions(domain="frequency", wide=True))
    assert r.verdict["verdict"] == "poor"
    assert any("no quarter car" in x for x in r.verdict["reasons"])
    assert any(w.startswith("the fit is poor") and "units" in w for w in r.warnings)


def test_frequency_domain_quality_reuses_the_solvers_last_evaluation(freq_fit, monkeypatch):
    from qcar_id.fit.freqdomain import FreqDomainRecord

    def no(*a, **k):
        raise AssertionError("the bin residuals were evaluated again after the solve")

    monkeypatch.setattr(FreqDomainRecord, "residuals", no)
    rec = read_record(ROOT / "datasets/clean_random.h5")
    r = fit_records(rec, FitOptions(domain="frequency", wide=True))
    ref, _ = freq_fit  # the same fit, its figures from the same numbers
    for a, b in zip(r.channel_sigma2, ref.channel_sigma2, strict=True):
        assert a["rss"] == pytest.approx(b["rss"], rel=1e-12)
    assert [q["band_percent"] for q in r.quality] == pytest.approx(
        [q["band_percent"] for q in ref.quality], rel=1e-12)


def test_free_basis_is_the_free_response():
    from qcar_id.fit.freqdomain import _free_basis
    from qcar_id.fit.timedomain import _matrices_function

    mats = _matrices_function(1e-3, "hermite", ("a_s", "a_u"), {})
    _, _, Ad, _, _, C, _ = (np.asarray(x) for x in mats(np.zeros(7), load_params("thesis").as_array()))
    B = _free_basis(Ad, C, 3000)
    x = np.eye(Ad.shape[0])  # the recursion itself, state by state
    ref = np.zeros((3000, 2, Ad.shape[0]))
    for k in range(3000):
        ref[k] = C @ x
        x = Ad @ x
    np.testing.assert_allclose(B, np.vstack([ref[:, 0, :], ref[:, 1, :]]), rtol=0, atol=1e-12 * np.abs(ref).max())
