"""Frequency-domain fit of long records on Welch-averaged spectra (qcar_id.fit.welch)."""

import numpy as np
import pytest
from scipy import signal

from qcar_id.errors import UsageError
from qcar_id.fit import fit_records
from qcar_id.fit.options import FitOptions
from qcar_id.fit.welch import simulate_chunked
from qcar_id.frf.spectra import welch_spectra
from qcar_id.params import PARAM_NAMES, QuarterCarParams
from qcar_id.simulate import RandomSettings, SensorSettings, random_record


def test_welch_spectra_match_scipy_csd():
    rng = np.random.default_rng(3)
    N, fs, nper = 10_037, 250.0, 512
    x = rng.standard_normal(N) + 0.3
    y = signal.lfilter([0.2, 0.1], [1.0, -0.7], x) + 0.1 * rng.standard_normal(N)
    sp = welch_spectra([x, y], nper, fs=fs, block=3)
    for i, a in enumerate((x, y)):
        for j, b in enumerate((x, y)):
            f, P = signal.csd(a, b, fs=fs, window="hann", nperseg=nper)
            np.testing.assert_allclose(sp.f, f, rtol=0, atol=1e-12)
            np.testing.assert_allclose(sp.csd(i, j, fs=fs), P, rtol=1e-10, atol=1e-14 * np.abs(P).max())


def test_welch_spectra_of_an_all_zero_column_are_scipys():
    """A zero column (a fit's absent F_c) is not transformed: its spectra are still scipy's
    (zero), the others' the same; with a NaN in another column, scipy's NaN products."""
    rng = np.random.default_rng(5)
    N, fs, nper = 9_001, 200.0, 400
    x = rng.standard_normal(N) - 0.2
    y = signal.lfilter([0.3], [1.0, -0.5], x) + 0.1 * rng.standard_normal(N)
    z = np.zeros(N)
    cols = (x, z, y)
    sp = welch_spectra(list(cols), nper, fs=fs, block=4)
    for i, a in enumerate(cols):
        for j, b in enumerate(cols):
            f, P = signal.csd(a, b, fs=fs, window="hann", nperseg=nper)
            np.testing.assert_allclose(sp.csd(i, j, fs=fs), P, rtol=1e-10,
                                       atol=1e-14 * np.abs(sp.csd(0, 0, fs=fs)).max())
            if 1 in (i, j):
                assert not np.any(sp.S[:, i, j])
    np.testing.assert_array_equal(sp.mean_square, [np.mean(x**2), 0.0, np.mean(y**2)])
    yn = y.copy()
    yn[4000] = np.nan
    spn = welch_spectra([x, z, yn], nper, fs=fs)
    _, Pn = signal.csd(z, yn, fs=fs, window="hann", nperseg=nper)
    assert np.array_equal(np.isnan(spn.csd(1, 2, fs=fs)), np.isnan(Pn)) and np.isnan(Pn).any()


def test_chunked_simulation_equals_lfilter_of_the_state_space():
    rng = np.random.default_rng(0)
    Ad = np.array([[0.9, 0.2, 0.0], [-0.3, 0.8, 0.1], [0.0, 0.05, 0.95]])
    B0 = rng.standard_normal((3, 4)) * 0.1
    B1 = rng.standard_normal((3, 4)) * 0.1
    C = rng.standard_normal((2, 3))
    D = rng.standard_normal((2, 4)) * 0.01
    u = rng.standard_normal((5000, 4))
    x0 = np.array([0.3, -0.2, 0.1])
    # reference: the recursion written out, sample by sample
    xi = x0.copy()
    ref = np.empty((5000, 2))
    u1 = np.vstack([u[1:], u[-1:]])
    for k in range(5000):
        ref[k] = C @ xi + D @ u[k]
        xi = Ad @ xi + B0 @ u[k] + B1 @ u1[k]
    for chunk in (5000, 777, 64):
        got = simulate_chunked(Ad, B0, B1, C, D, u, x0, chunk=chunk)
        np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12 * np.abs(ref).max())


TRUTH = QuarterCarParams.preset("thesis")


@pytest.fixture(scope="module")
def long_record():
    # 300 s at 200 Hz: 60 000 samples, long enough for 29 half-overlapping 20 s segments
    return random_record(TRUTH, RandomSettings(duration_s=300.0, fs=200.0, fd_rms=50.0, seed=4),
                         SensorSettings(noise=0.02))


def test_welch_fit_recovers_the_car(long_record):
    start = QuarterCarParams.from_array(TRUTH.as_array() * [1.0, 1.1, 0.9, 1.1, 0.9, 1.1, 0.9])
    res = fit_records(long_record, FitOptions(domain="frequency", initial=start, welch_above_s=100.0,
                                              welch_segment_s=20.0))
    assert res.success
    assert any("Welch-averaged spectra (29 Hann segments of 20 s" in n for n in res.notes)
    est, true = res.params.as_array(), TRUTH.as_array()
    se = np.array([res.std_errors[n] for n in PARAM_NAMES], dtype=float)
    assert np.all(np.isfinite(se)) and np.all(se > 0)
    # within 4.5 standard errors of the truth, and the errors are small (2 % noise on a_s, a_u)
    assert np.all(np.abs(est - true) < 4.5 * se), (est / true - 1, se / true)
    assert np.all(np.abs(est / true - 1) < 0.02)
    # the time-domain quality lines: the residual is the sensor noise (2 % of RMS, -34 dB)
    for q in res.quality:
        assert q["percent"] == pytest.approx(2.0, rel=0.1)
    # the cost is comparable with the full-DFT fit's (Parseval weights): sigma2 ~ noise^2
    assert 0.5 * 0.02**2 < res.sigma2 < 2.0 * 0.02**2


def test_threshold_keeps_the_full_dft(long_record):
    short = long_record.slice(0, 12_000)  # 60 s: below the default 300 s
    res = fit_records(short, FitOptions(domain="frequency", initial="thesis"))
    assert not any("Welch" in n for n in res.notes)
    assert res.solver["n_variables"] > 7  # the transient coefficients of the full DFT


def test_noise_weights_also_recover_the_car(long_record):
    start = QuarterCarParams.from_array(TRUTH.as_array() * [1.0, 0.9, 1.1, 0.9, 1.1, 0.9, 1.1])
    res = fit_records(long_record, FitOptions(domain="frequency", initial=start, welch_above_s=0.0,
                                              welch_segment_s=30.0, welch_weights="noise"))
    assert res.success
    se = np.array([res.std_errors[n] for n in PARAM_NAMES], dtype=float)
    est, true = res.params.as_array(), TRUTH.as_array()
    assert np.all(np.abs(est - true) < 4.5 * se), (est / true - 1, se / true)
    assert np.all(np.abs(est / true - 1) < 0.03)


@pytest.mark.parametrize("kw", [{"welch_above_s": -1.0}, {"welch_segment_s": 0.0},
                                {"welch_above_s": float("inf")}, {"welch_weights": "pink"}])
def test_bad_welch_options(kw):
    with pytest.raises(UsageError):
        FitOptions(**kw)


def test_time_domain_warm_start_reaches_the_time_domain_optimum():
    # 60 s at 200 Hz, "long" for welch_above_s = 30 s: the time-domain fit starts from the
    # Welch fit and must end where the fit from the initial values ends (same NLP, same test)
    rec = random_record(TRUTH, RandomSettings(duration_s=60.0, fs=200.0, fd_rms=50.0, seed=5),
                        SensorSettings(noise=0.01))
    start = QuarterCarParams.from_array(TRUTH.as_array() * np.array([1.0, 0.9, 1.1, 0.9, 1.1, 0.9, 1.1]))
    base = dict(initial=start, welch_above_s=30.0, welch_segment_s=10.0)
    cold = fit_records(rec, FitOptions(time_warm_start=False, **base))
    warm = fit_records(rec, FitOptions(**base))
    assert cold.success and warm.success
    assert any("warm-started from the frequency-domain fit" in n for n in warm.notes)
    assert not any("warm-started" in n for n in cold.notes)
    assert warm.solver["iterations"] < cold.solver["iterations"]
    # both converged to tol 1e-10 on the normalised cost: along the poorly determined
    # common scale (cond(J'J) ~ 2e4) the two points differ by about 1e-6 relative, far below
    # the standard errors (tests/test_fit_warm.py: at tol 1e-12 the same optimum to 1e-9)
    a, b = cold.params.as_array(), warm.params.as_array()
    np.testing.assert_allclose(b, a, rtol=1e-5)
    for i, n in enumerate(PARAM_NAMES):
        se = cold.std_errors[n]
        assert se is not None and abs(b[i] - a[i]) < 1e-3 * se, n
    # the true car lies far outside 1e-6: the answer is not the start
    assert np.max(np.abs(b / start.as_array() - 1)) > 0.01


def test_a_failed_warm_started_solve_is_solved_again_from_the_initial_values(monkeypatch):
    # the warm-started time-domain solve is cut to one iteration (IPOPT then ends
    # Maximum_Iterations_Exceeded): the fit must not take it as its answer but solve again from
    # the initial values, and end where the fit without the warm start ends
    from qcar_id.fit import core

    rec = random_record(TRUTH, RandomSettings(duration_s=60.0, fs=200.0, fd_rms=50.0, seed=5),
                        SensorSettings(noise=0.01))
    start = QuarterCarParams.from_array(TRUTH.as_array() * np.array([1.0, 0.9, 1.1, 0.9, 1.1, 0.9, 1.1]))
    base = dict(initial=start, welch_above_s=30.0, welch_segment_s=10.0)
    cold = fit_records(rec, FitOptions(time_warm_start=False, **base))
    real = core.get_solver

    def crippled(kernel, **kw):
        if kw.get("warm"):
            kw["max_iter"] = 1
        return real(kernel, **kw)

    monkeypatch.setattr(core, "get_solver", crippled)
    again = fit_records(rec, FitOptions(**base))
    assert any("warm-started solve ended Maximum_Iterations_Exceeded" in n for n in again.notes)
    assert again.success and again.solver["status"] == "Solve_Succeeded"
    np.testing.assert_allclose(again.params.as_array(), cold.params.as_array(), rtol=1e-9)
