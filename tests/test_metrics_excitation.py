"""Scores of Eq. 5.1/5.2 and the excitation helpers against closed forms."""

import numpy as np
import pytest
from scipy import signal

from qcar_id.errors import UsageError
from qcar_id.excitation import derivative, fd_lowpass, w_bandpass
from qcar_id.metrics import fit_percent, rms_error_db, rms_error_percent, score


def test_scores_are_eq_5_1_and_5_2():
    t = np.arange(1000) / 1000
    p = np.sin(2 * np.pi * 5 * t)
    est = 0.9 * p  # e = 0.1 p exactly
    assert rms_error_db(est, p) == pytest.approx(-20.0, abs=1e-9)
    assert rms_error_percent(est, p) == pytest.approx(10.0, rel=1e-12)
    assert fit_percent(est, p) == pytest.approx(100 * (1 - 0.1 * np.linalg.norm(p)
                                                       / np.linalg.norm(p - p.mean())))
    # Table 5-3's dB column through Eq. 5.2: % = 100 * 10^(dB/20) = 32.4, 17.0, 8.1, on
    # signals built so that rms(e) / rms(p) = 10^(dB/20), whatever the error's waveform
    rng = np.random.default_rng(0)
    q = rng.standard_normal(5000)
    noise = rng.standard_normal(5000)
    for db, pct in ((-9.8, 32.4), (-15.4, 17.0), (-21.8, 8.1)):
        e = noise * (10 ** (db / 20) * np.sqrt(np.mean(q**2)) / np.sqrt(np.mean(noise**2)))
        assert rms_error_db(q + e, q) == pytest.approx(db, abs=1e-9)
        assert rms_error_percent(q + e, q) == pytest.approx(pct, abs=0.05)
        assert rms_error_percent(q - e, q) == pytest.approx(100 * 10 ** (db / 20), rel=1e-12)
    s = score(np.r_[np.zeros(100), est[100:]], np.r_[np.ones(100), p[100:]], fs=1000.0,
              skip_s=0.1)
    assert s["db"] == pytest.approx(10 * np.log10(0.01), abs=1e-9)
    with pytest.raises(UsageError):
        score(est, p, skip_s=0.1)
    with pytest.raises(UsageError):
        rms_error_db(est[:-1], p)


def test_derivative_is_fourth_order_accurate_for_smooth_signals():
    fs = 1000.0
    t = np.arange(2000) / fs
    x = np.sin(2 * np.pi * 7 * t) + 0.3 * np.cos(2 * np.pi * 31 * t)
    dx = 2 * np.pi * 7 * np.cos(2 * np.pi * 7 * t) - 0.3 * 2 * np.pi * 31 * np.sin(2 * np.pi * 31 * t)
    err = np.max(np.abs(derivative(x, fs=fs) - dx)[5:-5]) / np.max(np.abs(dx))
    assert err < 1e-5
    assert np.max(np.abs(np.gradient(x, 1 / fs) - dx)[5:-5]) / np.max(np.abs(dx)) > 1e-3


def test_shaping_filters_are_the_scipy_butterworths():
    f = np.array([0.2, 0.5, 2.0, 4.2, 15.0, 40.0])
    om = 2 * np.pi * f
    for filt, (b, a) in (
        (w_bandpass((0.5, 15.0)), signal.butter(3, 2 * np.pi * np.array([0.5, 15.0]), "bandpass",
                                                analog=True)),
        (fd_lowpass(2.0), signal.butter(4, 2 * np.pi * 2.0, analog=True)),
    ):
        n = filt.A.shape[0]
        h = np.array([(filt.C @ np.linalg.solve(1j * w * np.eye(n) - filt.A, filt.B)).item()
                      for w in om])
        _, ref = signal.freqs(b, a, om)
        np.testing.assert_allclose(h, ref, rtol=1e-8)
        assert filt.relative_degree_ok
    assert w_bandpass().A.shape == (6, 6)  # "6-pole band-pass"
