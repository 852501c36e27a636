"""The open-loop estimator: algebra, blocks, drift, the two forms, reference records.

References are independent of the estimator's code: a Tustin plant built
with python-control from the equations of motion written out here, closed
forms of the transfer functions of Tables 4-1 and 5-2, scipy.signal.freqs,
and the independent reference records in datasets/reference/.
"""

from __future__ import annotations

from pathlib import Path

import _measured as measured
import numpy as np
import pytest
from scipy import signal

from qcar_id.errors import UsageError
from qcar_id.estimator import EstimatorSettings, OpenLoopEstimator, highpass_tf, integrator_tf
from qcar_id.metrics import rms_error_db
from qcar_id.params import QuarterCarParams
from qcar_id.records import read_record
from qcar_id.simulate import RandomSettings, random_record

P = QuarterCarParams.preset("thesis")
FS = 1000.0
ROOT = Path(__file__).resolve().parents[1]
CLEAN = ROOT / "datasets" / "reference" / "thesis_random_clean.h5"
RIG = ROOT / "datasets" / "reference" / "thesis_random_rig.h5"


def _db(est, ref, skip=0):
    return rms_error_db(est[skip:], ref[skip:])


def _tustin_plant(p, fs, w_dot, F_d, F_c=None):
    """The thesis's plant (state [x_s, v_s, x_u, v_u, w], inputs [F_d, w', F_c])
    discretised with Tustin by python-control and run from rest; outputs a_s, a_u, w, F_t."""
    import control as ct

    ms, mu, ks, ku, bs, bu, bsf = p.m_s, p.m_u, p.k_s, p.k_u, p.b_s, p.b_u, p.b_sf
    A = np.array([[0, 1, 0, 0, 0],
                  [-ks / ms, -(bs + bsf) / ms, ks / ms, bs / ms, 0],
                  [0, 0, 0, 1, 0],
                  [ks / mu, bs / mu, -(ks + ku) / mu, -(bs + bu) / mu, ku / mu],
                  [0, 0, 0, 0, 0]])
    B = np.array([[0, 0, 0], [1 / ms, 0, 1 / ms], [0, 0, 0], [0, bu / mu, -1 / mu], [0, 1, 0]])
    C = np.vstack([A[1], A[3], [0, 0, 0, 0, 1], [0, 0, -ku, -bu, ku]])
    D = np.array([[1 / ms, 0, 1 / ms], [0, bu / mu, -1 / mu], [0, 0, 0], [0, bu, 0]])
    sysd = ct.c2d(ct.ss(A, B, C, D), 1 / fs, "tustin")
    n = w_dot.size
    F_c = np.zeros(n) if F_c is None else F_c
    r = ct.forced_response(sysd, T=np.arange(n) / fs, U=np.vstack([F_d, w_dot, F_c]))
    a_s, a_u, w, F_t = r.outputs
    return a_s, a_u, w, F_t


@pytest.fixture(scope="module")
def tustin_record():
    rec = random_record(P, RandomSettings(duration_s=8, fd_rms=50.0, seed=3))
    w_dot, F_d = rec["w_dot"], rec["F_d"]
    a_s, a_u, w, F_t = _tustin_plant(P, FS, w_dot, F_d)
    return {"a_s": a_s, "a_u": a_u, "w": w, "w_dot": w_dot, "F_t": F_t, "F_d": F_d}


@pytest.fixture(scope="module")
def clean():
    return read_record(CLEAN)


@pytest.fixture(scope="module")
def rig():
    return read_record(RIG)


def test_inverse_of_tustin_plant_to_round_off(tustin_record):
    # ideal integrator, exact parameters, exact Z_u form: the exact inverse
    r = tustin_record
    est = OpenLoopEstimator(P, fs=FS, settings=EstimatorSettings(integrator="ideal",
                                                                 far_pole_factor=None))
    out = est.estimate(r["a_s"], r["a_u"])
    for k in ("w", "w_dot", "F_t", "F_d"):
        assert _db(out[k], r[k]) < -100, (k, _db(out[k], r[k]))


def test_far_poles_cost_little(tustin_record):
    # the thesis's Z_u' with poles p = 100 k_u/b_u only touches w': its error is
    # (1 - (1 + s/p)^-2) Z_u x_u / b_u ~ (2 s/p)(k_u/b_u) x_u = (2/100) v_u,
    # a floor of about -38 dB on w' that the exact form (far_pole_factor=None) avoids
    r = tustin_record
    for factor in (100.0, 1000.0):
        est = OpenLoopEstimator(P, fs=FS, settings=EstimatorSettings(integrator="ideal",
                                                                     far_pole_factor=factor))
        out = est.estimate(r["a_s"], r["a_u"])
        for k in ("w", "F_t", "F_d"):
            assert _db(out[k], r[k]) < -100
        err = np.sqrt(np.mean((out["w_dot"] - r["w_dot"]) ** 2))
        assert err == pytest.approx(2 / factor * np.sqrt(np.mean(out["v_u"] ** 2)), rel=0.15)


def test_far_pole_placement():
    for factor in (100.0, 30.0):
        est = OpenLoopEstimator(P, fs=FS, settings=EstimatorSettings(far_pole_factor=factor))
        z, pz, k = signal.sos2zpk(est.sections["zu_far"])
        s_poles = 2 * FS * (pz - 1) / (pz + 1)  # inverse bilinear map
        np.testing.assert_allclose(s_poles.real, -factor * P.k_u / P.b_u, rtol=1e-5)
        np.testing.assert_allclose(s_poles.imag, 0, atol=1e-6 * factor * P.k_u / P.b_u)


def test_ideal_integrator_drifts_on_exact_record(clean):
    # continuous (exact) record from rest, noise-free: trapezoid error integrates
    # into position: w' fine, w and F_t useless
    est = OpenLoopEstimator(P, fs=FS, settings=EstimatorSettings(integrator="ideal",
                                                                 far_pole_factor=None))
    out = est.estimate(clean["a_s"], clean["a_u"])
    assert _db(out["w_dot"], clean["w_dot"]) < -38  # measured -41.5 dB
    assert _db(out["w"], clean["w"]) > 10           # measured +23.5 dB
    assert _db(out["F_t"], clean["F_t"]) > 10       # measured +18.6 dB


def test_defaults_on_reference_records(clean, rig):
    # the numbers docs/measured.toml states (plus its margin_db): clean -10.3 / -21.1 /
    # -20.3 dB, rig (1 % noise, +-0.05 m/s^2 bias) -8.4 / -20.8 / -12.8 dB, F_d +3 dB
    est = OpenLoopEstimator(P, fs=FS)
    k0 = 5000  # the default 5 s start-up skip
    for rec, name in ((clean, "reference/thesis_random_clean"), (rig, "reference/thesis_random_rig")):
        o = est.estimate(rec["a_s"], rec["a_u"])
        for ch, limit in measured.limits(name, "open-loop", table="open-loop").items():
            if ch != "F_d":
                assert _db(o[ch], rec[ch], k0) <= limit, (name, ch)
    assert _db(o["F_d"], rig["F_d"], k0) > 0  # not recoverable open loop


FREQS = np.geomspace(0.01, 20.0, 60)


def _closed_form_zpk(kind: str, a: float, zeta: float):
    """Zeros, poles and gain of Table 4-1's integrators / Table 5-2's high-passes, written
    out here (not through the product's integrator_tf / highpass_tf)."""
    pair = [-zeta * a + 1j * a * np.sqrt(1 - zeta**2), -zeta * a - 1j * a * np.sqrt(1 - zeta**2)]
    return {"ideal": ([], [0.0], 1.0), "single": ([], [-a], 1.0), "complex": ([0.0], pair, 1.0),
            "hp_single": ([0.0], [-a], 1.0), "hp_complex": ([0.0, 0.0], pair, 1.0)}[kind]


def _scipy_tustin(kind: str, fb: float, zeta: float, prewarp: bool):
    """The block discretised by scipy.signal.bilinear_zpk, pre-warped at its break (the
    bilinear map s = c (z - 1)/(z + 1) with c = w_b / tan(w_b T / 2), i.e. fs = c / 2)."""
    a = 2 * np.pi * fb
    fs_map = a / (2 * np.tan(a / (2 * FS))) if prewarp else FS
    zd, pd, kd = signal.bilinear_zpk(*_closed_form_zpk(kind, a, zeta), fs=fs_map)
    return signal.freqz_zpk(zd, pd, kd, worN=FREQS, fs=FS)[1], fs_map, signal.zpk2sos(zd, pd, kd)


@pytest.mark.parametrize("kind", ["ideal", "single", "complex"])
def test_integrator_response_matches_transfer_function(kind):
    fb, z = 0.5, 0.75
    a = 2 * np.pi * fb
    jw = 2j * np.pi * FREQS
    closed = {"ideal": 1 / jw, "single": 1 / (jw + a),
              "complex": jw / (jw**2 + 2 * z * a * jw + a**2)}[kind]
    _, h_s = signal.freqs(*integrator_tf(kind, fb, z), worN=2 * np.pi * FREQS)
    np.testing.assert_allclose(h_s, closed, rtol=1e-12)
    for prewarp in (False, True):
        st = EstimatorSettings(integrator=kind, break_hz=fb, zeta=z, prewarp=prewarp)
        est = OpenLoopEstimator(P, fs=FS, settings=st)
        _, h_d = signal.sosfreqz(est.sections["integrator"], worN=FREQS, fs=FS)
        # the ideal integrator has no break: nothing to pre-warp
        ref, fs_map, sos = _scipy_tustin(kind, fb, z, prewarp and kind != "ideal")
        np.testing.assert_allclose(est.sections["integrator"], sos, rtol=1e-9, atol=1e-15)
        np.testing.assert_allclose(h_d, ref, rtol=1e-9)
        # and the bilinear map's closed form: H_d(e^{j w T}) = H(j 2 fs_map tan(w T / 2))
        om = 2 * fs_map * np.tan(np.pi * FREQS / FS)
        _, h_w = signal.freqs(*integrator_tf(kind, fb, z), worN=om)
        np.testing.assert_allclose(h_d, h_w, rtol=1e-9)


@pytest.mark.parametrize("kind", ["single", "complex"])
def test_highpass_response_matches_transfer_function(kind):
    fb, z = 0.2, 0.6
    a = 2 * np.pi * fb
    jw = 2j * np.pi * FREQS
    closed = {"single": jw / (jw + a), "complex": jw**2 / (jw**2 + 2 * z * a * jw + a**2)}[kind]
    _, h_s = signal.freqs(*highpass_tf(kind, fb, z), worN=2 * np.pi * FREQS)
    np.testing.assert_allclose(h_s, closed, rtol=1e-12)
    for prewarp in (False, True):
        st = EstimatorSettings(highpass=kind, hp_hz=fb, hp_zeta=z, prewarp=prewarp)
        est = OpenLoopEstimator(P, fs=FS, settings=st)
        _, h_d = signal.sosfreqz(est.sections["highpass"], worN=FREQS, fs=FS)
        ref, _, sos = _scipy_tustin(f"hp_{kind}", fb, z, prewarp)
        np.testing.assert_allclose(est.sections["highpass"], sos, rtol=1e-9, atol=1e-15)
        # the double zero at z = 1 makes sosfreqz's (1 - 2/z + 1/z^2) cancel far below the
        # break (|H| 2.5e-3 at 0.01 Hz: round-off 1e-16 on 4e-9, measured 5e-11 absolute,
        # 1e-8 relative; freqz_zpk's (z - 1)^2 does not cancel): an absolute 1e-10 there
        np.testing.assert_allclose(h_d, ref, rtol=1e-9, atol=1e-10)
    # pre-warped: exact at the break frequency
    _, hb = signal.sosfreqz(est.sections["highpass"], worN=[fb], fs=FS)
    _, hb_s = signal.freqs(*highpass_tf(kind, fb, z), worN=[a])
    np.testing.assert_allclose(hb, hb_s, rtol=1e-9)


def test_complex_integrator_keeps_bias_from_drifting():
    n = int(120 * FS)
    bias = np.full(n, 0.05)
    zero = np.zeros(n)
    tail = slice(-10000, None)
    ideal = OpenLoopEstimator(P, fs=FS, settings=EstimatorSettings(integrator="ideal"))
    x_ideal = ideal.estimate(bias, zero)["x_s"]
    t_end = (n - 1) / FS
    # trapezoid double integral of a step: 0.05 t^2 / 2 (plus half-sample terms)
    assert x_ideal[-1] == pytest.approx(0.05 * t_end**2 / 2, rel=1e-3)
    cpx = OpenLoopEstimator(P, fs=FS, settings=EstimatorSettings(integrator="complex",
                                                                 break_hz=0.3, zeta=0.7))
    o = cpx.estimate(bias, zero)
    assert np.max(np.abs(o["x_s"][tail])) < 1e-9  # DC gain of s/(s^2+..) is zero
    assert np.max(np.abs(o["v_s"][tail])) < 1e-9
    assert np.max(np.abs(o["w"][tail])) < 1e-9
    # the single pole holds a constant offset instead: x_s -> bias / a^2
    a = 2 * np.pi * 0.3
    sgl = OpenLoopEstimator(P, fs=FS, settings=EstimatorSettings(integrator="single", break_hz=0.3))
    np.testing.assert_allclose(sgl.estimate(bias, zero)["x_s"][tail], 0.05 / a**2, rtol=1e-6)


SETTINGS = [
    EstimatorSettings(),
    EstimatorSettings(integrator="ideal", far_pole_factor=None),
    EstimatorSettings(integrator="single", break_hz=0.05, highpass="single", hp_hz=0.2),
    EstimatorSettings(integrator="complex", break_hz=0.03, zeta=0.3, highpass="complex",
                      hp_hz=0.1, prewarp=True, far_pole_factor=None),
]


@pytest.mark.parametrize("st", SETTINGS, ids=lambda s: s.describe())
def test_streaming_agrees_with_batch(rig, st):
    n = 3000
    a_s, a_u = rig["a_s"][:n], rig["a_u"][:n]
    F_c = 10.0 * np.sin(np.arange(n) / FS * 2 * np.pi * 3.0)
    est = OpenLoopEstimator(P, fs=FS, settings=st)
    batch = est.estimate(a_s, a_u, F_c)
    stream = np.array([est.step(float(x), float(y), float(c)) for x, y, c in zip(a_s, a_u, F_c, strict=True)])
    for j, k in enumerate(("w", "w_dot", "F_t", "F_d")):
        scale = np.sqrt(np.mean(batch[k] ** 2))
        assert np.max(np.abs(stream[:, j] - batch[k])) <= 1e-9 * scale, k
    # chunks continue the streaming state; reset returns to rest
    est.reset()
    first = est.process(a_s[:1234], a_u[:1234], F_c[:1234])
    rest = est.process(a_s[1234:], a_u[1234:], F_c[1234:])
    for k in ("w", "w_dot", "F_t", "F_d", "x_u"):
        chunked = np.concatenate([first[k], rest[k]])
        assert np.max(np.abs(chunked - batch[k])) <= 1e-9 * np.sqrt(np.mean(batch[k] ** 2)), k
    est.reset()
    assert est.step(float(a_s[0]), float(a_u[0]), float(F_c[0])) == pytest.approx(
        tuple(batch[k][0] for k in ("w", "w_dot", "F_t", "F_d")), rel=1e-12, abs=1e-300)


def test_control_force_enters_both_balances(tustin_record):
    # F_c acts +F_c on the sprung and -F_c on the unsprung mass; an estimator told
    # F_c keeps it out of F_d, and F_t stays the tire force
    r = tustin_record
    n = r["a_s"].size
    F_c = 40.0 * np.sin(2 * np.pi * 1.7 * np.arange(n) / FS)
    a_s, a_u, w, F_t = _tustin_plant(P, FS, r["w_dot"], r["F_d"], F_c)
    est = OpenLoopEstimator(P, fs=FS, settings=EstimatorSettings(integrator="ideal",
                                                                 far_pole_factor=None))
    out = est.estimate(a_s, a_u, F_c)
    for k, ref in (("F_d", r["F_d"]), ("F_t", F_t), ("w", w), ("w_dot", r["w_dot"])):
        assert _db(out[k], ref) < -100, k
    # ignoring F_c puts it into F_d
    blind = est.estimate(a_s, a_u)
    assert _db(blind["F_d"], r["F_d"] + F_c) < -100


def test_settings_validation():
    with pytest.raises(UsageError, match="integrator"):
        EstimatorSettings(integrator="trapezoid")
    with pytest.raises(UsageError, match="high-pass"):
        EstimatorSettings(highpass="band")
    with pytest.raises(UsageError, match="break_hz"):
        EstimatorSettings(break_hz=-1.0)
    with pytest.raises(UsageError, match="far_pole_factor"):
        EstimatorSettings(far_pole_factor=0.5)
    with pytest.raises(UsageError, match="below fs/2"):
        OpenLoopEstimator(P, fs=100.0, settings=EstimatorSettings(break_hz=60.0))
    with pytest.raises(UsageError, match="one length"):
        OpenLoopEstimator(P, fs=FS).estimate(np.zeros(5), np.zeros(6))
    assert EstimatorSettings.from_dict(EstimatorSettings().to_dict()) == EstimatorSettings()
