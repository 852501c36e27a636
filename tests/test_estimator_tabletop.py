"""Issue 27: the extended estimators on a stiff tabletop rig (small masses, 1 mm/s friction).

The rig is simulated by ``solve_ivp`` of the equations written out in tests/_tabletop.py, its
accelerations derived from 1 um encoders as ``qcar-id import`` derives them (low-pass 50 Hz,
five-point second derivative).  The linear estimators run on the rig's linear part (the true
m, k, b without the friction: the linearisation the extended model reduces to), the extended
ones on the true extended model.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from _tabletop import rig_params, rig_structure, tabletop_record
from scipy import signal

from qcar_id.estimator.kalman import kalman_for_record
from qcar_id.evaluation.compare import evaluate_kalman, open_loop_for
from qcar_id.evaluation.scoring import evaluate_record
from qcar_id.liftoff import detect_liftoff, liftoff_report


def _four(rec, v_eps=1e-3):
    p, s = rig_params(), rig_structure(v_eps)
    return {"open-loop linear": evaluate_record(rec, p, None, estimator="open-loop"),
            "open-loop extended": evaluate_record(rec, p, None, estimator=open_loop_for(rec, p, s)),
            "kalman linear": evaluate_kalman(rec, p, None),
            "kalman extended": evaluate_kalman(rec, p, None, structure=s)}


def _check(res):
    db = {n: {k: m["db"] for k, m in r.metrics.items()} for n, r in res.items()}
    for n, r in res.items():
        assert r.warnings == (), (n, r.warnings)  # nothing diverges
        assert r.liftoff.count == 0, (n, liftoff_report(r.liftoff))  # the tire never leaves
    best = {k: min(db["open-loop linear"][k], db["kalman linear"][k]) for k in ("w", "w_dot", "F_t")}
    for n in ("open-loop extended", "kalman extended"):
        # w' and F_t: at least 1 dB better than the better linear estimator
        for k in ("w_dot", "F_t"):
            lin = db[n.replace("extended", "linear")][k]
            assert db[n][k] <= lin - 1.0, (n, k, db)
        # w: the friction hardly touches it (measured within 0.3 dB of the linear one)
        assert db[n]["w"] <= db[n.replace("extended", "linear")]["w"] + 0.5, (n, db)
    # the EKF's F_t beats the best linear F_t of either estimator
    assert db["kalman extended"]["F_t"] <= best["F_t"] - 1.0, db
    return db


def test_tabletop_500hz_extended_estimators_are_stable_and_better():
    _check(_four(tabletop_record(500.0, 20.0)))


@pytest.mark.slow
@pytest.mark.parametrize("fs, v_eps", [(200.0, 1e-3), (1000.0, 1e-3), (500.0, 1e-4), (500.0, 1e-2),
                                       (200.0, 1e-4)])
def test_tabletop_rates_and_friction_widths_stay_stable(fs, v_eps):
    _check(_four(tabletop_record(fs, 20.0, v_eps=v_eps), v_eps))


def test_noise_floor_of_lowpassed_accelerations_is_measured_below_the_corner():
    """The cause of the divergence: the floor near Nyquist of an encoder-derived acceleration is
    empty (the import low-pass removed it); the level is taken just below the corner."""
    rec = tabletop_record(500.0, 20.0)
    est = kalman_for_record(rec, rig_params())
    for ch, got in (("a_s", est.settings.noise_a_s), ("a_u", est.settings.noise_a_u)):
        f, S = signal.welch(rec[ch], fs=500.0, nperseg=1024)
        sel = (f >= 40.0) & (f <= 49.0)
        assert got == pytest.approx(np.sqrt(np.median(S[sel]) * 250.0), rel=1e-12)
        near_nyquist = np.sqrt(np.median(S[(f >= 200) & (f <= 245)]) * 250.0)
        assert got > 1e4 * near_nyquist


def test_a_divergent_estimate_is_a_warning_with_its_cause():
    """The filter told the accelerometers are exact (the former near-Nyquist levels) diverges:
    the result says so, and why, instead of only printing +30 dB."""
    rec = tabletop_record(500.0, 20.0)
    p, s = rig_params(), rig_structure()
    est = kalman_for_record(rec, p)
    ks = replace(est.settings, noise_a_s=1e-7, noise_a_u=2e-7)
    r = evaluate_kalman(rec, p, ks, structure=s)
    text = "\n".join(r.warnings)
    assert "w estimate diverges" in text and "F_t estimate diverges" in text
    assert "lift-off chattering" in text
    assert r.to_dict()["warnings"] == list(r.warnings)
    assert "warning: F_t estimate diverges" in r.report()


def test_liftoff_minimum_duration_closed_form():
    F = np.zeros(100)
    F[10] = -30.0  # one sample below -static: chatter
    F[40:50] = -30.0  # 10 ms: a lift-off
    r = detect_liftoff(F, static_load_n=27.0, fs=1000.0)
    assert r.intervals_s == [(0.04, 0.05)] and r.count == 10
    assert (r.short_episodes, r.short_samples, r.min_samples) == (1, 1, 5)
    d = r.to_dict()
    assert d["min_duration_s"] == 0.005 and d["short_episodes"] == 1
    assert "episodes of at least 5 ms (5 samples); 1 shorter dips" in liftoff_report(r)
    r0 = detect_liftoff(F, static_load_n=27.0, fs=1000.0, min_duration_s=0.0)
    assert r0.count == 11 and len(r0.intervals_s) == 2
