"""The closed-loop (Kalman) estimator against independent references.

References: python-control's ``dlqe`` and the Riccati identity for the gain;
closed forms for the noise discretisation; the truth of the independent
reference record (datasets/reference/thesis_random_rig.*: true parameters,
noise, bias) for the estimates; the issue's open-loop figures for the goal.
"""

import json
from dataclasses import replace
from pathlib import Path

import _measured as measured
import control
import numpy as np
import pytest
from scipy import signal

from qcar_id.errors import QcarIdError, UsageError
from qcar_id.estimator.kalman import (
    KalmanEstimator,
    KalmanSettings,
    UnobservableError,
    design,
    fit_road_filter,
    noise_floor,
)
from qcar_id.estimator.kalman.design import _van_loan
from qcar_id.metrics import rms_error_db
from qcar_id.params import QuarterCarParams
from qcar_id.records import Record, read_record

REF = Path(__file__).resolve().parents[1] / "datasets" / "reference"
DATA = Path(__file__).resolve().parents[1] / "datasets"
TRUTH = json.loads((REF / "thesis_random_rig.truth.json").read_text())
P_TRUE = QuarterCarParams(**TRUTH["true_params"])
SKIP = 10000  # 10 s start-up at 1 kHz

# Best open-loop figures on such a record quoted by issue 7 (w, w', F_t, dB);
# the goal is >= 3 dB better on w' and F_t and no worse on w.
OPEN_LOOP_BEST = {"w": -9.0, "w_dot": -24.0, "F_t": -13.6}
# Absolute: docs/measured.toml's real-time filter rows (reference record -11.9 / -31.9 /
# -18.2 dB, rig_random.h5 -11.6 / -31.7 / -18.7 dB) plus its margin_db. Measured here
# (10 s skipped): reference -11.85 / -31.99 / -18.08, rig_random.h5 -11.63 / -31.80 / -18.70.
_ESTIMATES = ("w", "w_dot", "F_t")
KALMAN_REF_DB = {k: v for k, v in measured.limits("reference/thesis_random_rig", "kalman",
                                                  table="kalman").items() if k in _ESTIMATES}
KALMAN_RIG_DB = {k: v for k, v in measured.limits("rig_random", "kalman",
                                                  table="kalman").items() if k in _ESTIMATES}


@pytest.fixture(scope="module")
def rig():
    return read_record(REF / "thesis_random_rig.h5")


@pytest.fixture(scope="module")
def rig_estimate(rig):
    est = KalmanEstimator(P_TRUE, fs=rig.sample_rate_hz, a_s=rig["a_s"], a_u=rig["a_u"])
    return est, est.estimate(rig["a_s"], rig["a_u"])


def _fixed_settings(**kw):
    return KalmanSettings(road_scale=1e-3, fd_scale=50.0, noise_a_s=0.0116, noise_a_u=0.036, **kw)


# --- design -----------------------------------------------------------------

def test_van_loan_matches_closed_forms():
    dt, a, q = 1e-3, 3.0, 2.0
    # Ornstein-Uhlenbeck x' = -a x + q xi: Qd = q^2 (1 - e^{-2 a dt}) / (2 a)
    Ad, Qd = _van_loan(np.array([[-a]]), np.array([[q]]), dt)
    assert Ad[0, 0] == pytest.approx(np.exp(-a * dt), rel=1e-13)
    assert Qd[0, 0] == pytest.approx(q * q * (1 - np.exp(-2 * a * dt)) / (2 * a), rel=1e-10)
    # double integrator x'' = q xi: Qd = q^2 [[dt^3/3, dt^2/2], [dt^2/2, dt]]
    Ad, Qd = _van_loan(np.array([[0.0, 1.0], [0.0, 0.0]]), np.array([[0.0], [q]]), dt)
    np.testing.assert_allclose(Ad, [[1, dt], [0, 1]], rtol=1e-13, atol=1e-16)
    np.testing.assert_allclose(Qd, q * q * np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]]),
                               rtol=1e-9)


def test_gain_matches_python_control_and_riccati():
    d = design(P_TRUE, fs=1000.0, settings=_fixed_settings())
    L, Pc, E = control.dlqe(d.Ad, np.eye(d.Ad.shape[0]), d.C, d.Qd, d.R)
    # dlqe's L is the predictor gain Ad K; its P the prior covariance
    np.testing.assert_allclose(d.Ad @ d.K, L, rtol=1e-5, atol=1e-9 * np.abs(L).max())
    np.testing.assert_allclose(d.P, Pc, rtol=1e-5, atol=1e-8 * np.abs(Pc).max())
    # the Riccati identity P = A P A' - A P C' (C P C' + R)^-1 C P A' + Q
    S = d.C @ d.P @ d.C.T + d.R
    rhs = d.Ad @ d.P @ d.Ad.T - d.Ad @ d.P @ d.C.T @ np.linalg.solve(S, d.C @ d.P @ d.Ad.T) + d.Qd
    assert np.abs(rhs - d.P).max() <= 1e-7 * np.abs(d.P).max()
    assert np.abs(d.closed_loop_poles).max() < 1.0


def test_random_walk_road_needs_its_anchor():
    with pytest.raises(UnobservableError, match="w_anchor_m") as exc:
        design(P_TRUE, fs=1000.0, settings=_fixed_settings(road="random-walk", w_anchor_m=0.0))
    assert isinstance(exc.value, QcarIdError) and exc.value.exit_code == 2
    assert "road" in str(exc.value)
    d = design(P_TRUE, fs=1000.0, settings=_fixed_settings(road="random-walk"))  # default anchor
    assert d.measurements[-1] == "anchor_w" and np.abs(d.closed_loop_poles).max() < 1.0


def test_random_walk_fd_needs_its_anchor():
    # a constant F_d only deflects the springs: invisible to accelerometers
    with pytest.raises(UnobservableError, match="F_d"):
        design(P_TRUE, fs=1000.0, settings=_fixed_settings(fd="random-walk", fd_anchor_n=0.0))
    d = design(P_TRUE, fs=1000.0, settings=_fixed_settings(fd="random-walk"))
    assert "anchor_F_d" in d.measurements


def test_derived_levels_need_the_record():
    with pytest.raises(UsageError, match="road_scale"):
        design(P_TRUE, fs=1000.0, settings=KalmanSettings(noise_a_s=0.01, noise_a_u=0.01))
    with pytest.raises(UsageError, match="road model"):
        KalmanSettings(road="cobblestones")


def test_noise_floor_recovers_white_noise():
    rng = np.random.default_rng(3)
    fs, n, sigma = 1000.0, 60000, 0.02
    t = np.arange(n) / fs
    x = 2.0 * np.sin(2 * np.pi * 4.0 * t) + sigma * rng.standard_normal(n)
    assert noise_floor(x, fs=fs) == pytest.approx(sigma, rel=0.03)


def test_noise_estimate_on_reference_record(rig, rig_estimate):
    est, _ = rig_estimate
    q = 2 * TRUTH["full_scale_m_s2"] / 2 ** TRUTH["quant_bits"]  # ADC step
    for ch, tol in (("a_s", 0.03), ("a_u", 0.10)):
        # 1 % of the channel's RMS (the bias and noise barely change it) plus q^2/12
        rms = np.sqrt(np.mean((rig[ch] - np.mean(rig[ch])) ** 2))
        truth = np.hypot(TRUTH["noise_pct"] / 100 * rms, q / np.sqrt(12))
        assert est.design.derived[f"noise_{ch}"] == pytest.approx(truth, rel=tol)


def test_fitted_levels_on_reference_record(rig_estimate):
    est, _ = rig_estimate
    assert est.design.derived["road_scale"] == pytest.approx(TRUTH["w_rms_m"], rel=0.1)


def test_fit_road_filter_recovers_band(rig):
    filt, info = fit_road_filter(rig["w"], fs=rig.sample_rate_hz)
    assert info["order"] == TRUTH["bp_order_total"]
    lo, hi = info["band_hz"]
    assert lo == pytest.approx(TRUTH["band_hz"][0], rel=0.1)
    assert hi == pytest.approx(TRUTH["band_hz"][1], rel=0.1)
    assert filt.relative_degree_ok


# --- two forms, one truth --------------------------------------------------

def test_streaming_matches_batch(rig):
    n = 3000
    a_s, a_u = rig["a_s"][:n], rig["a_u"][:n]
    F_c = 20.0 * np.sin(np.arange(n) / 50.0)  # exercise the control-force path too
    est = KalmanEstimator(P_TRUE, fs=1000.0, settings=_fixed_settings())
    batch = est.estimate(a_s, a_u, F_c)
    for _ in range(2):  # and again after reset()
        est.reset()
        stream = np.array([est.step(float(a), float(b), float(c)) for a, b, c in zip(a_s, a_u, F_c, strict=True)])
        for i, name in enumerate(("w", "w_dot", "F_t", "F_d")):
            scale = np.sqrt(np.mean(batch[name] ** 2))
            assert np.abs(stream[:, i] - batch[name]).max() <= 1e-9 * scale, name


@pytest.mark.parametrize("form", ["modal", "schur"])
def test_batch_states_are_the_kalman_recursion(form, monkeypatch):
    # the batch run (independent modes, or the Schur fallback for defective
    # closed loops) equals the textbook predictor recursion
    if form == "schur":
        monkeypatch.setattr(KalmanEstimator, "_EIG_COND_LIMIT", 0.0)
    rng = np.random.default_rng(5)
    n = 400
    a_s, a_u = rng.standard_normal(n), rng.standard_normal(n)
    est = KalmanEstimator(P_TRUE, fs=1000.0, settings=_fixed_settings(road="random-walk"))
    assert (est._fwd.T is None) == (form == "modal")
    d = est.design
    x = np.zeros(d.Ad.shape[0])
    X = np.empty((n, x.size))
    for k in range(n):
        X[k] = x
        y = np.concatenate([[a_s[k], a_u[k]], np.zeros(d.C.shape[0] - 2)])
        xp = x + d.K @ (y - d.C @ x)
        x = d.Ad @ xp
    err = np.abs(est.states(a_s, a_u) - X).max(axis=0) / np.abs(X).max(axis=0)
    assert err.max() <= 1e-9, dict(zip(d.states, err, strict=True))


# --- accuracy on the independent reference records ------------------------

def _db(est, meas):
    return rms_error_db(est[SKIP:], meas[SKIP:])


def test_reference_record_beats_open_loop_figures(rig, rig_estimate):
    _, out = rig_estimate
    scores = {n: _db(out[n], rig[n]) for n in ("w", "w_dot", "F_t")}
    assert scores["w"] <= OPEN_LOOP_BEST["w"], scores
    assert scores["w_dot"] <= OPEN_LOOP_BEST["w_dot"] - 3.0, scores
    assert scores["F_t"] <= OPEN_LOOP_BEST["F_t"] - 3.0, scores
    for n, db in KALMAN_REF_DB.items():
        assert scores[n] <= db, (n, scores)


def test_reference_record_estimates_bias(rig_estimate):
    _, out = rig_estimate
    for ch, truth in zip(("a_s", "a_u"), TRUTH["bias_m_s2"], strict=True):
        assert np.mean(out[f"bias_{ch}"][SKIP:]) == pytest.approx(truth, rel=0.1)


def test_reference_record_does_not_drift(rig, rig_estimate):
    # closed loop: the error is stationary.  Ten-second windows of a stationary
    # error of these spectra scatter by about +-20 %, so the last 10 s are
    # compared with the 10 s after start-up at that tolerance, and the second
    # half of the record with the first half after start-up more tightly.
    _, out = rig_estimate
    for n in ("w", "w_dot", "F_t"):
        e = out[n] - rig[n]

        def rms(a, b, e=e):
            return np.sqrt(np.mean(e[a:b] ** 2))

        assert rms(50000, 60000) <= 1.25 * rms(10000, 20000), n
        assert rms(35000, 60000) <= 1.10 * rms(10000, 35000), n


def test_rig_record_ac_coupled_tire_force():
    rec = read_record(DATA / "rig_random.h5")
    fc = rec.ft_ac_coupling_hz
    assert fc == pytest.approx(0.1)
    p = QuarterCarParams(**json.loads(rec.attrs["params"]))
    est = KalmanEstimator(p, fs=rec.sample_rate_hz, a_s=rec["a_s"], a_u=rec["a_u"])
    out = est.estimate(rec["a_s"], rec["a_u"])
    # the load cells' first-order high-pass, applied to the estimate alike
    sos = signal.butter(1, fc, btype="highpass", fs=rec.sample_rate_hz, output="sos")
    ft_ac = signal.sosfilt(sos, out["F_t"])
    assert _db(ft_ac, rec["F_t"]) <= OPEN_LOOP_BEST["F_t"] - 3.0
    assert _db(out["w_dot"], rec["w_dot"]) <= OPEN_LOOP_BEST["w_dot"] - 3.0
    assert _db(out["w"], rec["w"]) <= OPEN_LOOP_BEST["w"]
    got = {"w": _db(out["w"], rec["w"]), "w_dot": _db(out["w_dot"], rec["w_dot"]),
           "F_t": _db(ft_ac, rec["F_t"])}
    for n, db in KALMAN_RIG_DB.items():
        assert got[n] <= db, (n, got)


def test_fd_estimate_tracks_disturbance_band(rig, rig_estimate):
    # F_d (50 N RMS below 2 Hz) is weakly observable from accelerations; between
    # 1 and 3 Hz the estimate carries most of it
    _, out = rig_estimate
    sos = signal.butter(2, [1.0, 3.0], btype="bandpass", fs=1000.0, output="sos")
    est = signal.sosfiltfilt(sos, out["F_d"])[SKIP:]
    true = signal.sosfiltfilt(sos, rig["F_d"])[SKIP:]
    assert rms_error_db(est, true) <= -6.0



@pytest.mark.parametrize("form", ["modal", "schur"])
def test_smoother_is_the_rts_recursion(form, monkeypatch):
    # the batch smoother equals the textbook steady-state Rauch-Tung-Striebel pass
    if form == "schur":
        monkeypatch.setattr(KalmanEstimator, "_EIG_COND_LIMIT", 0.0)
    rng = np.random.default_rng(8)
    n = 300
    a_s, a_u = rng.standard_normal(n), rng.standard_normal(n)
    est = KalmanEstimator(P_TRUE, fs=1000.0, settings=_fixed_settings())
    d = est.design
    nx = d.Ad.shape[0]
    xm, xp = np.zeros((n, nx)), np.zeros((n, nx))
    x = np.zeros(nx)
    for k in range(n):
        xm[k] = x
        y = np.concatenate([[a_s[k], a_u[k]], np.zeros(d.C.shape[0] - 2)])
        xp[k] = x + d.K @ (y - d.C @ x)
        x = d.Ad @ xp[k]
    # J = P+ Ad^T (P-)^-1, formed in states scaled by sqrt(diag P) (P spans ~1e12)
    sd = np.sqrt(np.diag(d.P))
    Ps = d.P / np.outer(sd, sd)
    Pps = (d.P - d.K @ d.C @ d.P) / np.outer(sd, sd)
    Ads = d.Ad / sd[:, None] * sd[None, :]
    J = (Pps @ Ads.T @ np.linalg.inv(Ps)) * sd[:, None] / sd[None, :]
    xs = xp.copy()
    for k in range(n - 2, -1, -1):
        xs[k] = xp[k] + J @ (xs[k + 1] - xm[k + 1])
    got = est.smooth(a_s, a_u)
    # the RTS form inverts P (its correlation matrix has a condition number of
    # about 3e6 here), so the two formulations agree to about 1e-9, not round-off
    for i, name in enumerate(("w", "w_dot", "F_t", "F_d")):
        ref = xs @ d.H[i]
        assert np.abs(got[name] - ref).max() <= 1e-7 * np.abs(ref).max(), name


def test_smoother_on_reference_record(rig, rig_estimate):
    # offline (non-causal): the thesis's rig figure for F_t (-21.8 dB) is reached
    est, filt = rig_estimate
    sm = est.smooth(rig["a_s"], rig["a_u"])
    for n in ("w", "w_dot", "F_t"):
        assert _db(sm[n], rig[n]) <= _db(filt[n], rig[n]) - 3.0, n
    assert _db(sm["F_t"], rig["F_t"]) <= -21.8


def test_broadband_fd_absorbs_model_error(rig):
    # a 20 % error in m_s: the matched (2 Hz) F_d model cannot explain it and
    # F_t breaks down; a broadband Gauss-Markov F_d (10 Hz) treats the model
    # error as a disturbance (the disturbance-accommodating idea of sec. 6.2)
    p = P_TRUE.replace(m_s=0.8 * P_TRUE.m_s)
    scores = {}
    for label, s in (("matched", KalmanSettings()),
                     ("broadband", KalmanSettings(fd="markov", fd_corner_hz=10.0))):
        est = KalmanEstimator(p, fs=1000.0, settings=s, a_s=rig["a_s"], a_u=rig["a_u"])
        scores[label] = _db(est.estimate(rig["a_s"], rig["a_u"])["F_t"], rig["F_t"])
    assert scores["broadband"] <= -10.0
    assert scores["broadband"] <= scores["matched"] - 10.0


def test_settings_round_trip_and_short_record(rig):
    from qcar_id.estimator.kalman import settings_from_dict

    filt, _ = fit_road_filter(rig["w"], fs=1000.0)
    s = KalmanSettings(road_filter=filt, fd="markov", band_hz=(0.4, 12.0), noise_a_s=0.01)
    back = settings_from_dict(json.loads(json.dumps(s.to_dict())))
    assert back.band_hz == (0.4, 12.0) and back.fd == "markov" and back.noise_a_s == 0.01
    np.testing.assert_array_equal(back.road_filter.A, filt.A)
    with pytest.raises(UsageError, match="unknown Kalman setting"):
        settings_from_dict({"gain": 1.0})
    # 20 ms of data cannot give the noise and excitation levels: a clear error, not a NaN design
    with pytest.raises(UsageError, match="too few spectral bins"):
        KalmanEstimator(P_TRUE, fs=1000.0, a_s=rig["a_s"][:20], a_u=rig["a_u"][:20])
    with pytest.raises(UsageError, match="too short"):
        KalmanEstimator(P_TRUE, fs=1000.0, settings=KalmanSettings(noise_a_s=0.01, noise_a_u=0.04),
                        a_s=rig["a_s"][:20], a_u=rig["a_u"][:20])


def test_fixed_lag_spanning_the_record_is_the_smoother(rig):
    n = 400
    a_s, a_u = rig["a_s"][:n], rig["a_u"][:n]
    full = KalmanEstimator(P_TRUE, fs=1000.0, settings=_fixed_settings()).smooth(a_s, a_u)
    lagged = KalmanEstimator(P_TRUE, fs=1000.0, settings=_fixed_settings(lag_s=n / 1000.0))
    got = lagged.estimate(a_s, a_u)
    for name in ("w", "w_dot", "F_t", "F_d"):
        assert np.abs(got[name] - full[name]).max() <= 1e-9 * np.abs(full[name]).max(), name


def test_fixed_lag_streaming_matches_batch(rig):
    n, lag = 1500, 40
    a_s, a_u = rig["a_s"][:n], rig["a_u"][:n]
    F_c = 20.0 * np.sin(np.arange(n) / 50.0)
    est = KalmanEstimator(P_TRUE, fs=1000.0, settings=_fixed_settings(lag_s=lag / 1000.0))
    batch = est.estimate(a_s, a_u, F_c)
    out = np.array([est.step(float(a), float(b), float(c)) for a, b, c in zip(a_s, a_u, F_c, strict=True)])
    assert np.isnan(out[:lag]).all()
    for i, name in enumerate(("w", "w_dot", "F_t", "F_d")):
        ref = batch[name][: n - lag]
        assert np.abs(out[lag:, i] - ref).max() <= 1e-9 * np.sqrt(np.mean(ref**2)), name


def test_fixed_lag_improves_on_the_filter(rig, rig_estimate):
    est, filt = rig_estimate
    lag = KalmanEstimator(P_TRUE, fs=1000.0, settings=replace(est.settings, lag_s=0.5))
    out = lag.estimate(rig["a_s"], rig["a_u"])
    assert _db(out["w"], rig["w"]) <= _db(filt["w"], rig["w"]) - 5.0
    assert _db(out["F_t"], rig["F_t"]) <= _db(filt["F_t"], rig["F_t"]) - 2.0
    # absolutely: docs/measured.toml's 0.5 s lag row, -20.2 / -21.0 dB, plus its margin
    # (measured here -20.39 / -21.02)
    lim = measured.limits("reference/thesis_random_rig", "kalman-lag", table="lag",
                          about="fixed lag 0.5 s")
    assert _db(out["w"], rig["w"]) <= lim["w"]
    assert _db(out["F_t"], rig["F_t"]) <= lim["F_t"]


def test_ft_error_is_the_fd_error(rig):
    """Force balance (sum of the equations of motion): from measured accelerations an
    F_t error is an F_d error with the sign turned; the Kalman run shows it."""
    from qcar_id.evaluation.compare import evaluate_kalman, ft_floor

    res = evaluate_kalman(rig, P_TRUE)
    floor = ft_floor(res)
    assert floor["correlation"] > 0.99, floor
    assert floor["fd_error_on_F_t_db"] == pytest.approx(res.metrics["F_t"]["db"], abs=0.5)
    # without F_d in the record there is nothing to compare
    no_fd = Record({k: v for k, v in rig.channels.items() if k != "F_d"}, rig.sample_rate_hz)
    assert ft_floor(evaluate_kalman(no_fd, P_TRUE)) is None


def test_predict_is_the_model_run_without_measurements():
    # a lost sample: the prior through Ad, Bd (no correction); n of them from rest are the
    # discrete model's response to F_c, as scipy.signal.dlsim runs it
    est = KalmanEstimator(P_TRUE, fs=1000.0, settings=_fixed_settings())
    d = est.design
    F_c = np.sin(np.arange(50) * 0.3) * 100.0
    got = np.array([est.predict(f) for f in F_c])
    _, ref, _ = signal.dlsim((d.Ad, d.Bd[:, :1], d.H[:4], np.zeros((4, 1)), 1e-3), F_c[:, None])
    assert np.allclose(got, ref, rtol=1e-12, atol=1e-12 * np.abs(ref).max(axis=0))
    assert est.n_states == d.Ad.shape[0]
    m = est.step_matrix
    assert m.shape == (4 + est.n_states, est.n_states + 3)
    with pytest.raises(ValueError):
        m[0, 0] = 1.0  # read-only: the filter's own matrix
