"""Tire lift-off flags: closed forms, and estimated against simulated truth."""

import _measured as measured
import numpy as np
import pytest

from qcar_id.errors import UsageError
from qcar_id.estimator.kalman import KalmanEstimator
from qcar_id.liftoff import detect_liftoff, liftoff_report, static_load
from qcar_id.params import QuarterCarParams
from qcar_id.simulate import RandomSettings, SensorSettings, random_record


def test_static_load_is_weight_of_both_masses():
    p = QuarterCarParams.preset("thesis")
    assert static_load(p) == pytest.approx((250.0 + 34.0) * 9.80665, rel=1e-12)


def test_flags_and_episodes_closed_form():
    F = np.array([0.0, -100.0, -101.0, -150.0, 50.0, -100.0, -99.0, -120.0])
    r = detect_liftoff(F, static_load_n=100.0, fs=10.0)
    # total force 100 + F <= 0 at samples 1, 2, 3, 5, 7 (exactly zero counts as off)
    assert r.flags.tolist() == [False, True, True, True, False, True, False, True]
    assert r.count == 5 and r.fraction == pytest.approx(5 / 8)
    assert r.intervals_s == [(0.1, 0.4), (0.5, 0.6), (0.7, 0.8)]
    assert r.first_s == pytest.approx(0.1)
    assert r.min_total_n == pytest.approx(-50.0)
    d = r.to_dict()
    assert d["episodes"] == 3 and d["samples"] == 5
    assert liftoff_report(r).startswith("tire lift-off: 5 samples (62.50 %) in 3 episodes, first at 0.100 s")


def test_no_liftoff_and_bad_load():
    r = detect_liftoff(np.full(5, -10.0), static_load_n=2785.0, fs=1000.0)
    assert r.count == 0 and r.first_s is None and r.intervals_s == []
    with pytest.raises(UsageError, match="static wheel load"):
        detect_liftoff(np.zeros(3), static_load_n=-1.0, fs=1000.0)


def test_estimated_liftoff_matches_true_liftoff():
    # a road 8x the rig's (8 mm RMS): the tire leaves the road about 12 % of the time
    p = QuarterCarParams.preset("thesis")
    rec = random_record(p, RandomSettings(duration_s=20.0, w_rms=8e-3, seed=4),
                        SensorSettings(noise=0.01, bias_a_s=0.05, bias_a_u=-0.05))
    est = KalmanEstimator(p, fs=rec.sample_rate_hz, a_s=rec["a_s"], a_u=rec["a_u"])
    out = est.estimate(rec["a_s"], rec["a_u"])
    load = static_load(p)
    truth = detect_liftoff(rec["F_t"], static_load_n=load, fs=rec.sample_rate_hz)
    found = detect_liftoff(out["F_t"], static_load_n=load, fs=rec.sample_rate_hz)
    k = 5000  # start-up
    assert truth.flags[k:].mean() > 0.05
    # docs/measured.toml: "the flags match the true lift-off on 99 % of the samples";
    # measured 98.74 %, which is 99 % only as rounded, so the band starts at the rounding edge
    assert measured.in_band("liftoff_flags_match", np.mean(truth.flags[k:] == found.flags[k:]), 100)
    assert found.flags[k:].mean() == pytest.approx(truth.flags[k:].mean(), rel=0.15)
