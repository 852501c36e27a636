"""The compiled simulation of a fit's result (qcar_id/fit/_simpass.py) against independent
references: ``scipy.signal.dlsim`` on the same matrices, the normal equations and the
least squares of explicitly stacked free responses (plain numpy loops), and the numpy path
it replaces (the quality figures of a fit unchanged)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy import signal

from qcar_id.fit import FitOptions, _simpass, fit_records
from qcar_id.fit import freqdomain as fd
from qcar_id.fit import timedomain as td
from qcar_id.model.discrete import simulate_discrete
from qcar_id.records import read_record

ROOT = Path(__file__).resolve().parents[1]
PREF = np.array([246.0, 45, 33000, 385000, 1400, 100, 10])
AC = {"F_t": (np.array([0.99, -0.99]), np.array([1.0, -0.98]), 0.3)}
CASES = [("hermite", ("a_s", "a_u"), {}), ("tustin", ("a_s", "F_t"), AC),
         ("hermite", ("a_s", "a_u", "F_t"), AC), ("hermite", ("x_s", "x_u"), {})]


def _lib(n, ny):
    lib = _simpass.sim_function(n, ny)
    if lib is None:
        pytest.skip("no C compiler: the numpy paths are the only ones")
    return lib


def _mats(hold, channels, ac, z, fs=1000.0):
    f = td._matrices_function(1.0 / fs, hold, channels, ac)
    return [np.asarray(x) for x in f(z, PREF)[2:]]


def _inputs(N, fs, seed):
    rng = np.random.default_rng(seed)
    t = np.arange(N) / fs
    w = 2e-3 * np.sin(2 * np.pi * 1.3 * t) + 5e-4 * rng.standard_normal(N).cumsum() / np.sqrt(N)
    return np.column_stack([w, np.gradient(w, 1 / fs), 40 * rng.standard_normal(N),
                            10 * np.sin(2 * np.pi * 7 * t)])


@pytest.mark.parametrize(("hold", "channels", "ac"), CASES)
def test_the_compiled_simulation_is_scipys_dlsim(hold, channels, ac):
    z = np.array([0.02, -0.05, 0.1, 0.0, -0.1, 0.05, 0.2])
    Ad, B0, B1, C, D = _mats(hold, channels, ac, z)
    n, ny = Ad.shape[0], C.shape[0]
    lib = _lib(n, ny)
    N, fs = 5000, 1000.0
    u = _inputs(N, fs, 2)
    xi0 = np.random.default_rng(5).normal(0, 1e-3, n)
    # x+ = Ad x + [B0 B1] [u_k; u_k+1], y = C x + [D 0] [u_k; u_k+1]: the standard form
    v = np.hstack([u, np.vstack([u[1:], u[-1:]])])
    _, want, _ = signal.dlsim((Ad, np.hstack([B0, B1]), C, np.hstack([D, np.zeros_like(D)]),
                               1 / fs), v, x0=xi0)
    got = _simpass.simulate(lib, Ad, B0, B1, C, D, u, xi0)
    scale = np.abs(want).max(axis=0)
    assert np.max(np.abs(got - want) / scale) < 1e-12
    # the numpy path (modal recursion) agrees too
    ref = simulate_discrete(Ad, B0, B1, C, D, u, xi0)
    assert np.max(np.abs(ref - got) / scale) < 1e-10
    # inputs as a view with rows apart (the time-domain record's packed samples)
    wide = np.zeros((N, 11))
    wide[:, 3:7] = u
    assert np.array_equal(_simpass.simulate(lib, Ad, B0, B1, C, D, wide[:, 3:7], xi0), got)


def _stacked(Ad, B0, B1, C, D, u, N, offset):
    """Forced response, free-response columns and offset columns by plain loops."""
    n, ny = Ad.shape[0], C.shape[0]
    y0 = np.empty((N, ny))
    x = np.zeros(n)
    F = np.eye(n)
    cols = np.zeros((N, ny, n + sum(offset)))
    for k in range(N):
        u1 = u[k + 1] if k + 1 < N else u[k]
        y0[k] = C @ x + D @ u[k]
        cols[k, :, :n] = C @ F
        x = Ad @ x + B0 @ u[k] + B1 @ u1
        F = Ad @ F
    for j, c in enumerate(np.flatnonzero(offset)):
        cols[:, c, n + j] = 1.0
    return y0, cols


@pytest.mark.parametrize(("hold", "channels", "ac"), CASES)
def test_the_normal_equations_are_those_of_the_stacked_columns(hold, channels, ac):
    z = np.array([-0.03, 0.04, -0.1, 0.05, 0.1, -0.05, 0.1])
    Ad, B0, B1, C, D = _mats(hold, channels, ac, z)
    n, ny = Ad.shape[0], C.shape[0]
    lib = _lib(n, ny)
    N = 4000
    u = _inputs(N, 1000.0, 3)
    rng = np.random.default_rng(4)
    y = rng.normal(0, 1, (N, ny)) * np.arange(1, ny + 1) + 0.2
    weight = 1 / np.sqrt(np.mean(y**2, axis=0))
    offset = [c.startswith(("a_", "x_")) for c in channels]
    y0, G, b, kdead = _simpass.normal_equations(lib, Ad, B0, B1, C, D, u, y, weight, offset)
    ry0, cols = _stacked(Ad, B0, B1, C, D, u, N, offset)
    assert np.max(np.abs(y0 - ry0)) <= 1e-12 * np.abs(ry0).max()
    W = weight**2
    rG = np.einsum("kci,c,kcj->ij", cols, W, cols)
    rb = np.einsum("kci,c,kc->i", cols, W, y - ry0)
    np.testing.assert_allclose(G, rG, rtol=1e-11, atol=1e-12 * np.abs(rG).max())
    np.testing.assert_allclose(b, rb, rtol=1e-11, atol=1e-12 * np.abs(rb).max())
    assert kdead == N  # 4 s: the free responses have not decayed by 30 orders
    # the solution is lstsq's on the stacked, weighted rows
    A = (cols * weight[None, :, None]).reshape(N * ny, -1)
    want = np.linalg.lstsq(A, ((y - ry0) * weight).ravel(), rcond=None)[0]
    got = _simpass.solve_normal(G, b, N * ny)
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12 * np.abs(want).max())


def test_decayed_free_responses_are_dropped_far_below_rounding():
    Ad, B0, B1, C, D = _mats("hermite", ("a_s", "a_u"), {}, np.zeros(7))
    lib = _lib(4, 2)
    N = 60000  # |lambda| = 0.9972 at 1 kHz: 1e-30 after about 24 000 samples
    u = _inputs(N, 1000.0, 6)
    y = simulate_discrete(Ad, B0, B1, C, D, u, np.array([1e-3, 0, -1e-3, 0.01]))
    y += np.random.default_rng(0).normal(0, 0.1, y.shape) + [0.3, -0.2]
    w = 1 / np.sqrt(np.mean(y**2, axis=0))
    y0, G, b, kdead = _simpass.normal_equations(lib, Ad, B0, B1, C, D, u, y, w, [True, True])
    assert 20000 < kdead < 30000
    # the free responses at the drop: below 1e-30 of their start
    P = C @ np.linalg.matrix_power(Ad, kdead)
    assert np.all(np.abs(P) < 1e-30 * np.abs(C).max(axis=1, keepdims=True))
    # the least squares on the full columns (numpy, modal powers) gives the same initial
    # state and offsets, and the same fitted outputs
    basis = fd._free_basis(Ad, C, N)
    A = np.column_stack([basis, np.repeat(np.eye(2), N, axis=0)])
    wv = np.repeat(w, N)
    r0 = y - simulate_discrete(Ad, B0, B1, C, D, u, np.zeros(4))
    want = np.linalg.lstsq(A * wv[:, None], r0.ravel(order="F") * wv, rcond=None)[0]
    got = _simpass.solve_normal(G, b, 2 * N)
    np.testing.assert_allclose(got, want, rtol=1e-9)
    y_got = y0.copy()
    _simpass.free_add(lib, Ad, C, got[:4], y_got, kdead)
    y_got += got[4:]
    y_want = y - r0 + (A @ want).reshape(N, 2, order="F")
    assert np.max(np.abs(y_got - y_want)) <= 1e-11 * np.abs(y_want).max()


def test_an_ill_conditioned_system_is_left_to_the_stacked_least_squares():
    G = np.diag([1.0, 2.0, 3.0])
    assert _simpass.solve_normal(G, np.ones(3), 100) == pytest.approx([1, 0.5, 1 / 3], rel=1e-15)
    G[2, 2] = 0.0  # a state no channel sees
    assert _simpass.solve_normal(G, np.ones(3), 100) is None
    # two columns that differ by 1e-5 of their norm: condition 4e10 of the equilibrated G
    G = np.array([[1, 1, 0], [1, 1 + 1e-10, 0], [0, 0, 1]])
    assert _simpass.solve_normal(G, np.ones(3), 100) is None


def _both_paths(part, V, monkeypatch):
    """``part.simulate`` by the compiled pass, then by the numpy path (no compiled loop)."""
    got = part.simulate(V, PREF)
    monkeypatch.setattr(_simpass, "sim_function", lambda n, ny: None)
    return got, part.simulate(V, PREF)


def _noisy_record(channels, ac, N, fs, seed_u, seed_noise):
    """Inputs, outputs of a car near PREF from a small initial state, with 5 % noise and an
    offset of 0.1 RMS on every channel, their RMS, and the log-parameter offset used."""
    u = _inputs(N, fs, seed_u)
    z = np.array([0.02, -0.05, 0.1, 0.0, -0.1, 0.05, 0.2])
    Ad, B0, B1, C, D = _mats("hermite", channels, ac, z)
    _lib(Ad.shape[0], C.shape[0])
    y = simulate_discrete(Ad, B0, B1, C, D, u, np.full(Ad.shape[0], 1e-3))
    noise = np.random.default_rng(seed_noise).normal(0, 0.05, y.shape)
    y = y + noise * y.std(axis=0) + 0.1 * y.std(axis=0)
    return u, y, np.sqrt(np.mean(y**2, axis=0)), z


@pytest.mark.parametrize(("hold", "channels", "ac"), CASES)
def test_the_frequency_domain_quality_simulation_is_the_numpy_paths(hold, channels, ac,
                                                                    monkeypatch):
    fs = 1000.0
    u, y, scale, z = _noisy_record(channels, ac, 6000, fs, 8, 1)
    part = fd.FreqDomainRecord(u, y, scale, fs, channels, ac, (0.5, 40.0), 2)
    V = np.zeros(part.nv)
    V[:7] = -z / 2
    got, want = _both_paths(part, V, monkeypatch)
    assert np.max(np.abs(got - want)) <= 1e-12 * np.abs(want).max()


def test_the_time_domain_result_simulation_is_the_numpy_paths(monkeypatch):
    N, fs = 5000, 1000.0
    u = _inputs(N, fs, 9)
    y = np.random.default_rng(2).normal(0, 1, (N, 2))
    rec = td.TimeDomainRecord(u=u, y=y, scale=np.ones(2), mask=np.ones(N, bool), fs=fs,
                              hold="hermite", channels=("a_s", "a_u"), ac={},
                              offset_channels=("a_s", "a_u"))
    V = np.random.default_rng(3).normal(0, 0.1, rec.nv)
    _lib(rec.n, rec.ny)
    got, want = _both_paths(rec, V, monkeypatch)
    assert np.max(np.abs(got - want)) <= 1e-11 * np.abs(want).max()


@pytest.mark.parametrize("domain", ["frequency", "time"])
def test_a_fits_quality_figures_are_those_of_the_numpy_path(domain, monkeypatch):
    rec = read_record(ROOT / "datasets/clean_random.h5")
    opts = FitOptions(domain=domain)
    _lib(4, 2)
    got = fit_records(rec, opts)
    monkeypatch.setattr(_simpass, "sim_function", lambda n, ny: None)
    want = fit_records(rec, opts)
    np.testing.assert_array_equal(got.params.as_array(), want.params.as_array())
    for a, b in zip(got.quality, want.quality, strict=True):
        for k in ("db", "percent", "fit_percent"):
            assert a[k] == pytest.approx(b[k], rel=1e-10, abs=1e-12), k
    for a, b in zip(got.whiteness, want.whiteness, strict=True):
        assert a["n_outside"] == b["n_outside"] and a["white"] == b["white"]
        assert a["max_abs"] == pytest.approx(b["max_abs"], rel=1e-9)
    for a, b in zip(got.outputs, want.outputs, strict=True):
        for c in a:
            assert np.max(np.abs(a[c] - b[c])) <= 1e-11 * np.abs(b[c]).max()
    assert got.verdict == want.verdict


@pytest.mark.parametrize(("channels", "ac"), [(("a_s", "a_u"), {}), (("a_s", "a_u", "F_t"), AC)])
def test_the_welch_records_quality_simulation_is_the_numpy_paths(channels, ac, monkeypatch):
    from qcar_id.fit.welch import WelchFreqDomainRecord

    fs = 1000.0  # 40000 samples: the state's columns over the first segment (4096) only
    u, y, scale, z = _noisy_record(channels, ac, 40000, fs, 12, 4)
    part = WelchFreqDomainRecord(u, y, scale, fs, channels, ac, (0.5, 40.0), 4096)
    V = np.zeros(part.nv)
    V[:7] = -z / 2
    got, want = _both_paths(part, V, monkeypatch)
    assert np.max(np.abs(got - want)) <= 1e-10 * np.abs(want).max()


@pytest.mark.parametrize(("hold", "offsets"), [("hermite", True), ("tustin", False)])
def test_the_validation_simulation_is_the_numpy_paths(hold, offsets, monkeypatch):
    from qcar_id.fit import validate
    from qcar_id.params import load_params

    rec = read_record(ROOT / "datasets/rig_random.h5")
    p = load_params("thesis-initial")
    _lib(5, 3)
    ch = ("a_s", "a_u", "F_t")
    _, _, got, off, _ = validate._simulate(rec, p, ch, hold, offsets)
    monkeypatch.setattr(_simpass, "sim_function", lambda n, ny: None)
    _, _, want, off_ref, _ = validate._simulate(rec, p, ch, hold, offsets)
    assert np.max(np.abs(got - want) / np.abs(want).max(axis=0)) <= 1e-11
    assert off.keys() == off_ref.keys()
    for c in off:
        assert off[c] == pytest.approx(off_ref[c], rel=1e-9, abs=1e-12)
