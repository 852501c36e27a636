"""The extended Kalman filter and the open-loop estimator with a fitted friction structure.

References independent of the estimator code: scipy's discrete Riccati solution and
python-control's ``dlqe`` (the EKF without extension forces is the steady-state linear
filter after its transient), central finite differences (the Jacobian), the simulator's
equations of motion (the extension forces), the truth in simulated records (the scores).
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy import linalg

from qcar_id.estimator import EstimatorSettings
from qcar_id.estimator.extended import ExtendedKalman, ExtendedOpenLoop
from qcar_id.estimator.kalman import kalman_for_record
from qcar_id.evaluation import run_evaluate
from qcar_id.extended import rhs, simulate_extended
from qcar_id.fit import FitOptions
from qcar_id.fit.nonlinear import fit_extended
from qcar_id.params import QuarterCarParams
from qcar_id.records import write_records
from qcar_id.simulate import RandomSettings, SensorSettings, random_record
from qcar_id.structure import ModelStructure

THESIS = QuarterCarParams.preset("thesis")
WEIGHT = (THESIS.m_s + THESIS.m_u) * 9.80665
START = THESIS.replace(**{n: getattr(THESIS, n) * 1.05 for n in ("m_u", "k_s", "k_u", "b_s", "b_u", "b_sf")})
ALL = "friction=sprung,friction=unsprung,friction=suspension,damper=asymmetric,spring=cubic"


@pytest.fixture(scope="module")
def linear_record():
    return random_record(THESIS, RandomSettings(duration_s=4, fs=500, seed=1), SensorSettings(noise=0.005))


@pytest.mark.slow
def test_ekf_without_extension_forces_is_the_steady_state_filter(linear_record):
    """Started far from steady state (P0 = 30 P), the gain converges to the gain of the discrete
    Riccati solution (scipy, python-control), and the estimates to the linear filter's."""
    control = pytest.importorskip("control")
    est = kalman_for_record(linear_record, THESIS)
    d = est.design
    s = ModelStructure.from_spec("friction=unsprung", THESIS, {"Ff_u": 0.0})
    ekf = ExtendedKalman(est, s, P0=30 * d.P, backend="numpy", friction_slope="full")
    # without forces the gain does not depend on the data: 30 s, 17 closed-loop time constants
    zeros = np.zeros(int(30 * d.fs))
    _, gains = ekf.run(zeros, zeros, keep_gain=True)
    # the reference gain, from the raw (not equilibrated) matrices
    n = d.Ad.shape[0]
    T = np.sqrt(np.diag(d.Qd)) + 1e-12
    Ps = linalg.solve_discrete_are((d.Ad / T[:, None] * T).T, (d.C * T).T, d.Qd / np.outer(T, T), d.R)
    P = Ps * np.outer(T, T)
    K = P @ d.C.T @ np.linalg.inv(d.C @ P @ d.C.T + d.R)
    _, Pc, _ = control.dlqe(d.Ad, np.eye(n), d.C, d.Qd, d.R)
    Kc = Pc @ d.C.T @ np.linalg.inv(d.C @ Pc @ d.C.T + d.R)
    scale = np.abs(K).max(axis=1, keepdims=True)
    assert np.abs(gains[0] - K).max() > 1e-3 * scale.max()  # the transient is there
    for ref in (K, Kc):
        assert np.all(np.abs(gains[-1] - ref) <= 1e-6 * scale + 1e-300)
    # started at the steady state it is the linear filter at every sample
    a_s, a_u = linear_record.channels["a_s"], linear_record.channels["a_u"]
    Z, _ = ExtendedKalman(est, s, friction_slope="full").run(a_s, a_u)
    lin = est.estimate(a_s, a_u)
    for i, ch in enumerate(("w", "w_dot", "F_t")):
        assert np.abs(Z[:, i] - lin[ch]).max() < 1e-8 * np.std(lin[ch]), ch


@pytest.fixture(scope="module")
def all_ext(linear_record):
    s = ModelStructure.from_spec(ALL, THESIS, {"Ff_s": 9.0, "Ff_u": 25.0, "Ff_su": 14.0, "b_sr": 2500.0,
                                               "k3_s": 4e10, "k3_u": 6e10})
    return ExtendedKalman(kalman_for_record(linear_record, THESIS), s), s


def test_extension_forces_are_the_simulators_and_their_jacobian_the_finite_differences(all_ext):
    ekf, s = all_ext
    rng = np.random.default_rng(3)
    n = ekf.est.design.Ad.shape[0]
    th = {**THESIS.to_dict(), **s.values}
    lin = ModelStructure()
    Hw = ekf.est.design.H[0]
    for _ in range(6):
        x = rng.normal(scale=1e-3, size=n)  # velocities near v_eps: the tanh is curved there
        x[4:] = rng.normal(scale=2e-4, size=n - 4) / np.maximum(np.abs(Hw[4:]), 1.0)
        # the forces: the simulator's accelerations with and without the extensions, times the masses
        u = (float(Hw @ x), 0.01, 0.0, 0.0)
        a_ext, _, _ = rhs(tuple(x[:4]), u, th, s)
        a_lin, _, _ = rhs(tuple(x[:4]), u, th, lin)
        ref = [THESIS.m_s * (a_ext[1] - a_lin[1]), THESIS.m_u * (a_ext[3] - a_lin[3])]
        f, J = ekf.forces(x, jacobian=True)
        np.testing.assert_allclose(f, ref, rtol=1e-9, atol=1e-9)
        ve = {"s": 1.7e-3, "u": 2.3e-3, "su": 1.4e-3}
        f, J = ekf.forces(x, ve, jacobian=True)
        Jfd = np.empty_like(J)
        for i in range(n):
            h = 1e-7 * max(abs(x[i]), 1e-3)
            e = np.zeros(n)
            e[i] = h
            Jfd[:, i] = (ekf.forces(x + e, ve) - ekf.forces(x - e, ve)) / (2 * h)
        np.testing.assert_allclose(J, Jfd, rtol=1e-5, atol=1e-6 * np.abs(Jfd).max())
        assert np.abs(J[:, :4]).max() > 1e3  # the slopes are there (N/m, N s/m)


@pytest.mark.slow
def test_compiled_step_equals_the_numpy_loop(all_ext, linear_record):
    ekf, s = all_ext
    a_s, a_u = linear_record.channels["a_s"][:600], linear_record.channels["a_u"][:600]
    Fc = np.sin(np.arange(600) / 30.0)
    fr = ModelStructure.from_spec("friction=unsprung,friction=suspension", THESIS, {"Ff_u": 25.0, "Ff_su": 14.0})
    # (with friction_slope="full" two round-offs part by x10 every 50 samples: the covariance
    # prediction through a +-20 kN s/m switching slope is that sensitive, so it is not compared)
    # friction alone with its slope out of the gain runs as the steady-state filter: the numpy
    # EKF loop (covariance propagated) must give the same
    for slope, st in (("none", s), ("measurement", fr), ("none", fr)):
        kw = {"friction_slope": slope}
        ref, _ = ExtendedKalman(ekf.est, st, backend="numpy", **kw).run(a_s, a_u, Fc)
        got, _ = ExtendedKalman(ekf.est, st, **kw).run(a_s, a_u, Fc)
        assert np.all(np.isfinite(ref)) and np.abs(ref).max() > 0
        assert np.all(np.abs(got - ref) <= 1e-8 * np.abs(ref).max(axis=0)), slope


def test_compiled_steady_state_step_equals_the_numpy_loop(all_ext, linear_record):
    """The steady-state-gain filter (friction alone, its slope out of the gain; or
    ``relinearise=False`` with every extension) compiled with its loop over chunks of samples
    gives the numpy loop's numbers to 1e-9 of each estimate's peak, also for a record length
    that is not a whole number of chunks (the last chunk padded) and a record shorter than one."""
    from qcar_id.estimator import ekf as ekf_mod

    ekf, _ = all_ext
    fr = ModelStructure.from_spec("friction=unsprung,friction=suspension", THESIS,
                                  {"Ff_u": 25.0, "Ff_su": 14.0})
    # every extension, the cubic terms mild enough for the fixed gain
    s = ModelStructure.from_spec(ALL, THESIS, {"Ff_s": 9.0, "Ff_u": 25.0, "Ff_su": 14.0,
                                               "b_sr": 2500.0, "k3_s": 4e8, "k3_u": 6e8})
    N = ekf_mod.CHUNK + 77
    a_s, a_u = linear_record.channels["a_s"][:N], linear_record.channels["a_u"][:N]
    Fc = np.sin(np.arange(N) / 30.0)
    for st, kw in ((fr, {}), (s, {"relinearise": False})):
        for n in (N, 300):
            ref, _ = ExtendedKalman(ekf.est, st, **kw).run(a_s[:n], a_u[:n], Fc[:n], keep_gain=True)
            got, gains = ExtendedKalman(ekf.est, st, **kw).run(a_s[:n], a_u[:n], Fc[:n])
            assert gains is None and got.shape == ref.shape == (n, 4)
            assert np.all(np.isfinite(ref)) and np.abs(ref).max() > 0
            assert np.all(np.abs(got - ref) <= 1e-9 * np.abs(ref).max(axis=0)), (kw, n)


CASES = {
    "unsprung": ("friction=unsprung", {"Ff_u": 0.01 * WEIGHT}),
    "suspension": ("friction=suspension", {"Ff_su": 0.01 * WEIGHT}),
    "both": ("friction=unsprung,friction=suspension", {"Ff_u": 0.006 * WEIGHT, "Ff_su": 0.004 * WEIGHT}),
}


@pytest.fixture(scope="module", params=sorted(CASES))
def fitted(request, tmp_path_factory):
    """The issue's scenario: a car with friction plus 0.5 % noise, fitted with the structure;
    the fit file and its linear part, and a held-out record."""
    spec, vals = CASES[request.param]
    true = ModelStructure.from_spec(spec, THESIS, vals)
    train = random_record(THESIS, RandomSettings(duration_s=8, fs=500, seed=21), SensorSettings(noise=0.005),
                          structure=true)
    held = random_record(THESIS, RandomSettings(duration_s=16, fs=500, seed=22), SensorSettings(noise=0.005),
                         structure=true)
    res = fit_extended([train], spec, FitOptions(initial=START, wide=True))
    tmp = tmp_path_factory.mktemp(request.param)
    fit, lin, rec = tmp / "fit.json", tmp / "lin.json", tmp / "held.h5"
    fit.write_text(res.to_json())
    doc = json.loads(res.to_json())
    doc.pop("model")
    lin.write_text(json.dumps(doc))
    write_records(rec, held)
    return request.param, fit, lin, rec


def test_kalman_with_the_fitted_friction_scores_better_on_w_and_F_t(fitted):
    case, fit, lin, rec = fitted
    ext = run_evaluate(rec, fit, estimator="kalman").result.metrics
    base = run_evaluate(rec, lin, estimator="kalman").result.metrics
    assert ext["F_t"]["db"] < base["F_t"]["db"] - 2.0, case
    assert ext["w"]["db"] < base["w"]["db"], case
    assert ext["w_dot"]["db"] < base["w_dot"]["db"] - 4.0, case


def test_open_loop_friction_is_added_at_the_estimated_velocities():
    """The open-loop F_t error is exactly the spring, damper and friction terms evaluated at the
    integrators' states minus the same terms at the simulator's true states (plus the sensor
    noise on m_u a_u): the friction enters with the right velocity, sign and units."""
    true = ModelStructure.from_spec("friction=unsprung,friction=suspension", THESIS,
                                    {"Ff_u": 0.01 * WEIGHT, "Ff_su": 0.005 * WEIGHT})
    rec = random_record(THESIS, RandomSettings(duration_s=4, fs=500, seed=4), SensorSettings(noise=0.005),
                        structure=true)
    ch = rec.channels
    tr = simulate_extended(THESIS, true, fs=500.0, w=ch["w"], w_dot=ch["w_dot"])
    o = ExtendedOpenLoop(THESIS, true, fs=500.0).estimate(ch["a_s"], ch["a_u"])
    th, p = true.values, THESIS

    def terms(xs, vs, xu, vu):
        ve = th["v_eps"]
        return (p.k_s * (xu - xs) + p.b_s * (vu - vs) + th["Ff_su"] * np.tanh((vu - vs) / ve)
                + th["Ff_u"] * np.tanh(vu / ve))

    pred = (terms(o["x_s"], o["v_s"], o["x_u"], o["v_u"]) - terms(tr["x_s"], tr["v_s"], tr["x_u"], tr["v_u"])
            + p.m_u * (ch["a_u"] - tr["a_u"]))
    np.testing.assert_allclose(o["F_t"] - ch["F_t"], pred, atol=1e-9 * np.abs(ch["F_t"]).max())


@pytest.mark.slow
def test_point_sampled_friction_accelerations_integrate_to_a_velocity_random_walk():
    """Why the open-loop integrators gain little from the friction model at 500 Hz: the friction
    switches within v_eps / a ~ 0.1 ms, far inside a 2 ms sample, so the trapezoid of the
    sampled a_u - a_s misses part of each reversal's impulse: its velocity error wanders ten
    times the linear car's, and falls twentyfold at 2 kHz."""
    out = {}
    for fs in (500.0, 2000.0):
        for ff in (0.0, 0.01 * WEIGHT):
            s = ModelStructure.from_spec("friction=suspension", THESIS, {"Ff_su": ff})
            rec = random_record(THESIS, RandomSettings(duration_s=10, fs=fs, seed=3), SensorSettings(),
                                structure=s)
            tr = simulate_extended(THESIS, s, fs=fs, w=rec.channels["w"], w_dot=rec.channels["w_dot"])
            a, v = tr["a_u"] - tr["a_s"], tr["v_u"] - tr["v_s"]
            out[fs, ff > 0] = np.std(np.cumsum(0.5 * (a[1:] + a[:-1]) / fs - np.diff(v)))
    assert out[500.0, True] > 5 * out[500.0, False]
    assert out[2000.0, True] < out[500.0, True] / 8


def test_open_loop_settings_unchanged_by_the_structure():
    est = ExtendedOpenLoop(THESIS, ModelStructure.from_spec("friction=unsprung", THESIS), fs=500.0,
                           settings=EstimatorSettings(break_hz=0.2))
    assert est.settings.break_hz == 0.2 and est.settings_dict()["model"]["extensions"] == ["friction=unsprung"]


def test_the_cubic_tire_is_inverted():
    """The simulator's tire force of a car with a cubic tire gives back its tire compression
    w - x_u (the linear inverse does not); k3_u = 0 is the linear Tustin block."""
    from scipy import signal

    from qcar_id.estimator.extended import tire_deflection
    from qcar_id.estimator.openloop import OpenLoopEstimator

    s = ModelStructure.from_spec("spring=cubic", THESIS, {"k3_s": 0.0, "k3_u": 2e11})
    rec = random_record(THESIS, RandomSettings(duration_s=3, fs=1000, seed=6, w_rms=2e-3), SensorSettings(),
                        structure=s)
    ch = rec.channels
    tr = simulate_extended(THESIS, s, fs=1000.0, w=ch["w"], w_dot=ch["w_dot"])
    e_true = ch["w"] - tr["x_u"]
    assert np.abs(2e11 * e_true**3).max() > 0.1 * np.abs(ch["F_t"]).max()  # the cubic is large
    e = tire_deflection(ch["F_t"], THESIS, 2e11, fs=1000.0)
    e_lin = tire_deflection(ch["F_t"], THESIS, 0.0, fs=1000.0)
    rel = np.std(e - e_true) / np.std(e_true)
    assert rel < 2e-3 and np.std(e_lin - e_true) / np.std(e_true) > 20 * rel
    zinv = OpenLoopEstimator(THESIS, fs=1000.0).sections["zu_inv"]
    np.testing.assert_allclose(e_lin, signal.sosfilt(zinv, ch["F_t"]), atol=1e-12 * np.abs(e_lin).max())
    # and the open-loop estimator's w through it, with the ideal integrator from rest
    st = EstimatorSettings(integrator="ideal", far_pole_factor=None)
    out = ExtendedOpenLoop(THESIS, s, fs=1000.0, settings=st).estimate(tr["a_s"], tr["a_u"])
    np.testing.assert_allclose(out["w"] - out["x_u"], tire_deflection(out["F_t"], THESIS, 2e11, fs=1000.0))


@pytest.mark.slow
def test_relinearised_filter_on_a_strongly_nonlinear_car():
    """Asymmetric damper (rebound 0.4 b_s) and cubic springs (1e11 N/m^3: a quarter of the
    linear force at 1 mm): the linear filter's w and F_t errors exceed the signals, the EKF
    relinearised at each sample scores them better than -8 dB, and better than the filter
    with the forces as known inputs at the steady-state gain (which diverges here)."""
    s = ModelStructure.from_spec("damper=asymmetric,spring=cubic", THESIS,
                                 {"b_sr": 0.4 * THESIS.b_s, "k3_s": 1e11, "k3_u": 1e11})
    rec = random_record(THESIS, RandomSettings(duration_s=12, fs=500, seed=3), SensorSettings(noise=0.005),
                        structure=s)
    est = kalman_for_record(rec, THESIS)
    ch, sk = rec.channels, int(4 * 500)

    def db(o, k):
        e = o[k][sk:] - ch[k][sk:]
        return 10 * np.log10(np.mean(e**2) / np.mean(ch[k][sk:] ** 2)) if np.all(np.isfinite(e)) else np.inf

    lin = est.estimate(ch["a_s"], ch["a_u"])
    with np.errstate(all="ignore"):
        ss = ExtendedKalman(est, s, relinearise=False).estimate(ch["a_s"], ch["a_u"])
    ekf = ExtendedKalman(est, s).estimate(ch["a_s"], ch["a_u"])
    for k in ("w", "F_t"):
        assert db(lin, k) > -3 and db(ekf, k) < -8 and db(ekf, k) < db(ss, k), k
