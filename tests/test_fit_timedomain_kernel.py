"""The time-domain evaluator's cost, J'e and J'J against an independent reference.

The reference simulates the discrete model with ``scipy.signal.dlsim`` (the
matrices of the model at each point, nothing of the kernel's recursion or its
sums) and differentiates the weighted residuals by central finite differences.
Both evaluators are checked: the compiled C loop (:mod:`qcar_id.fit._tdpass`,
including the switch to the seven parameter columns once the free response has
decayed, and the offsets' closed-form sums) and the CasADi chunk fold (the path
without a C compiler).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import signal

from qcar_id.fit import _tdpass
from qcar_id.fit import timedomain as td_mod
from qcar_id.fit.inputs import prepare_inputs
from qcar_id.fit.options import FitOptions
from qcar_id.params import QuarterCarParams
from qcar_id.simulate import RandomSettings, SensorSettings, random_record

TRUTH = QuarterCarParams.preset("thesis")


def _record(channels, ac_hz, detrend, c_loop, fs=100.0, duration=45.0):
    rec = random_record(TRUTH, RandomSettings(duration_s=duration, fs=fs, fd_rms=30.0, seed=21),
                        SensorSettings(noise=0.02, bias_a_s=0.05, ft_ac_hz=ac_hz))
    opt = FitOptions(channels=channels, detrend=detrend)
    u, y, scale, ac, _ = prepare_inputs(rec, opt)
    offs = tuple(c for c in channels if c in ("a_s", "a_u")) if detrend else ()
    real = _tdpass.pass_function
    try:
        if not c_loop:
            _tdpass.pass_function = lambda *a: None
        td = td_mod.TimeDomainRecord(u, y, scale, np.ones(rec.n, bool), rec.sample_rate_hz,
                                     opt.hold, channels, ac, offs)
    finally:
        _tdpass.pass_function = real
    return td, opt.initial_params().as_array()


def _residuals(td, V, pref):
    """Weighted residuals (N, ny) of the model at ``V``: scipy's simulation of the matrices."""
    _, _, Ad, B0, B1, C, D = (np.asarray(x) for x in td._mats(V[:7], pref))
    u = np.asarray(td.u)
    u1 = np.vstack([u[1:], u[-1:]])
    sys_d = (Ad, np.hstack([B0, B1]), C, np.hstack([D, np.zeros_like(D)]), 1.0)
    _, ym, _ = signal.dlsim(sys_d, np.hstack([u, u1]), x0=td.xi_scale * V[7:7 + td.n])
    ym = ym.reshape(u.shape[0], -1) + (td._O @ V)[None, :]
    return (ym - np.asarray(td.y)) * (td.mask[:, None] / td.scale[None, :])


def _reference(td, V, pref, h=1e-6):
    e = _residuals(td, V, pref).ravel()
    J = np.empty((e.size, V.size))
    for i in range(V.size):
        d = np.zeros(V.size)
        d[i] = h
        J[:, i] = (_residuals(td, V + d, pref) - _residuals(td, V - d, pref)).ravel() / (2 * h)
    return e @ e, J.T @ e, J.T @ J


CASES = [(("a_s", "a_u"), None, True), (("a_s", "F_t"), 1.0, False), (("a_u", "F_t"), 1.0, True)]


@pytest.mark.slow
@pytest.mark.parametrize("c_loop", [True, False], ids=["c-loop", "casadi-fold"])
@pytest.mark.parametrize("channels,ac_hz,detrend", CASES)
def test_cost_gradient_and_gauss_newton_match_finite_differences_of_dlsim(channels, ac_hz, detrend,
                                                                          c_loop, monkeypatch):
    if c_loop and _tdpass.pass_function(4, 1, 7) is None:
        pytest.skip("no C compiler: the C loop is not used")
    # short chunks: the 45 s record (4500 samples) runs the switch to the parameter columns
    monkeypatch.setattr(_tdpass, "CHUNK", 256)
    td, pref = _record(channels, ac_hz, detrend, c_loop)
    assert isinstance(td.kernel, td_mod._PassKernel) == c_loop
    rng = np.random.default_rng(5)
    V = np.zeros(td.nv)
    V[:7] = 0.05 * rng.standard_normal(7)
    V[7:] = 0.5 * rng.standard_normal(td.nv - 7)  # a start away from rest, offsets nonzero
    cost, g, H = td.evaluate(V, pref)
    if c_loop:
        assert td.kernel.dropped_at is not None and td.kernel.dropped_at < 0.7 * td.u.shape[0]
    c_ref, g_ref, H_ref = _reference(td, V, pref)
    np.testing.assert_allclose(cost, c_ref, rtol=1e-11)
    # central differences with h = 1e-6: truncation ~1e-12, rounding ~1e-10 of the scale
    np.testing.assert_allclose(g, g_ref, rtol=0, atol=2e-7 * np.abs(g_ref).max())
    np.testing.assert_allclose(H, H_ref, rtol=0, atol=2e-7 * np.abs(H_ref).max())
    # entry by entry where an entry is not tiny against the matrix (the initial-state
    # columns' blocks are 1e-3 .. 1e-6 of the largest entries); the differences' own
    # rounding (1e-16 / h of the residuals) limits the small entries to ~1e-5
    big = np.abs(H_ref) > 1e-6 * np.abs(H_ref).max()
    np.testing.assert_allclose(H[big], H_ref[big], rtol=2e-4)
    np.testing.assert_allclose(g[np.abs(g_ref) > 1e-6 * np.abs(g_ref).max()],
                               g_ref[np.abs(g_ref) > 1e-6 * np.abs(g_ref).max()], rtol=2e-4)
    # J'DJ with per-channel factors on the residuals: J'J of the residuals scaled by them
    f = np.array([1.5, 0.5])
    Jd = []
    for i in range(V.size):
        d = np.zeros(V.size)
        d[i] = 1e-6
        Jd.append(((_residuals(td, V + d, pref) - _residuals(td, V - d, pref)) / 2e-6 * f).ravel())
    Jd = np.array(Jd)
    np.testing.assert_allclose(td.channel_jtj(V, pref, f), Jd @ Jd.T, rtol=0,
                               atol=2e-7 * np.abs(Jd @ Jd.T).max())


@pytest.mark.slow
def test_c_loop_and_casadi_fold_agree_to_rounding():
    if _tdpass.pass_function(4, 2, 7) is None:
        pytest.skip("no C compiler: the C loop is not used")
    a, pref = _record(("a_s", "a_u"), None, True, True, fs=200.0, duration=120.0)
    b, _ = _record(("a_s", "a_u"), None, True, False, fs=200.0, duration=120.0)
    V = np.zeros(a.nv)
    V[:7] = 0.03
    V[7:] = 0.2
    ca, ga, Ha = a.evaluate(V, pref)
    cb, gb, Hb = b.evaluate(V, pref)
    assert a.kernel.dropped_at is not None  # 24 000 samples: the 7-column loop ran
    assert abs(ca - cb) <= 1e-12 * abs(cb)
    np.testing.assert_allclose(ga, gb, rtol=0, atol=1e-12 * np.abs(gb).max())
    np.testing.assert_allclose(Ha, Hb, rtol=0, atol=1e-12 * np.abs(Hb).max())


@pytest.mark.parametrize("channels,ac_hz,detrend", CASES)
def test_channel_jtj_from_the_last_pass_matches_a_pass_with_scaled_weights(channels, ac_hz,
                                                                           detrend, monkeypatch):
    """The per-channel J'J the C loop keeps of its last evaluation gives the covariance's
    J' diag(f^2) J without another pass: the same as a pass with the weights scaled by f
    (to rounding), and only at the point and record it was evaluated for."""
    if _tdpass.pass_function(4, 1, 7) is None:
        pytest.skip("no C compiler: the C loop is not used")
    monkeypatch.setattr(_tdpass, "CHUNK", 256)  # the switch to the parameter columns runs
    td, pref = _record(channels, ac_hz, detrend, True)
    V = np.zeros(td.nv)
    V[:7] = 0.04
    V[7:] = 0.3
    f = np.array([1.7, 0.6])
    _, _, H = td.evaluate(V, pref)
    assert td.kernel.dropped_at is not None
    kept = td.kernel.channel_jtj_at(V, td.packed, pref, f)
    ref = td.kernel.evaluate(V, td.packed, pref, f)[2]  # a pass over the scaled weights
    np.testing.assert_allclose(kept, ref, rtol=0, atol=1e-13 * np.abs(ref).max())
    np.testing.assert_allclose(td.kernel.channel_jtj_at(V, td.packed, pref, [1.0, 1.0]), H,
                               rtol=0, atol=1e-14 * np.abs(H).max())
    td.evaluate(V + 0.01, pref)  # another point: the kept sums are not those at V
    assert td.kernel.channel_jtj_at(V, td.packed, pref, f) is None
    assert td.kernel.channel_jtj_at(V + 0.01, td.packed.copy(), pref, f) is None  # other data
    np.testing.assert_allclose(td.channel_jtj(V, pref, f), ref, rtol=0,
                               atol=1e-13 * np.abs(ref).max())
    # a cached solver evaluates a second record of the same structure with the first
    # record's kernel: the sums are kept for the record's data, found from its own kernel
    td2, _ = _record(channels, ac_hz, detrend, True, duration=40.0)
    td.kernel.evaluate(V, td2.packed, pref)
    ref2 = td2.kernel.evaluate(V, td2.packed, pref, f)[2]
    kept2 = td2.kernel.channel_jtj_at(V, td2.packed, pref, f)
    np.testing.assert_allclose(kept2, ref2, rtol=0, atol=1e-13 * np.abs(ref2).max())
    assert np.abs(kept2 - ref).max() > 1e-6 * np.abs(ref).max()  # not the first record's
