"""The extended simulator against independent references: the linear simulator, solve_ivp of
the same ODE, the closed form of Coulomb friction's dissipation, the phase of a pure delay."""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.interpolate import CubicHermiteSpline
from typer.testing import CliRunner

from qcar_id.cli import app
from qcar_id.extended import simulate_extended
from qcar_id.model import simulate
from qcar_id.params import QuarterCarParams
from qcar_id.records import read_record
from qcar_id.simulate import RandomSettings, random_record
from qcar_id.structure import ModelStructure, params_document

THESIS = QuarterCarParams.preset("thesis")
FS = 1000.0


def _rel(a, b):
    return float(np.sqrt(np.mean((a - b) ** 2)) / np.sqrt(np.mean(b**2)))


@pytest.fixture(scope="module")
def rec():
    return random_record(THESIS, RandomSettings(duration_s=4, seed=5, fd_rms=40.0))


def test_no_extension_equals_the_linear_simulator(rec):
    y = simulate_extended(THESIS, ModelStructure(), fs=FS, w=rec["w"], w_dot=rec["w_dot"], F_d=rec["F_d"])
    yl = simulate(THESIS, fs=FS, w=rec["w"], w_dot=rec["w_dot"], F_d=rec["F_d"])
    for c in ("a_s", "a_u", "x_s", "x_u", "v_s", "v_u", "F_t", "F_s"):
        assert _rel(y[c], yl[c]) < 1e-7, c


def test_friction_against_solve_ivp(rec):
    s = ModelStructure.from_spec("friction=sprung,friction=unsprung,friction=suspension", THESIS,
                                 {"Ff_s": 10.0, "Ff_u": 15.0, "Ff_su": 8.0, "v_eps": 2e-3})
    rec = rec.slice(0, 1000)
    y = simulate_extended(THESIS, s, fs=FS, w=rec["w"], w_dot=rec["w_dot"], F_d=rec["F_d"])
    t = np.arange(rec.n) / FS
    road = CubicHermiteSpline(t, rec["w"], rec["w_dot"])
    ms, mu, ks, ku, bs, bu, bsf = THESIS.as_array()
    T = lambda v: np.tanh(v / 2e-3)  # noqa: E731

    def f(tt, x):  # written out here, from the equations of motion in the docs
        xs, vs, xu, vu = x
        w, wd = road(tt), road(tt, 1)
        Fd = np.interp(tt, t, rec["F_d"])
        Fs = ks * (xu - xs) + bs * (vu - vs)
        Fsu = 8.0 * T(vu - vs)
        return [vs, (Fs - bsf * vs + Fd - 10.0 * T(vs) + Fsu) / ms,
                vu, (-Fs + ku * (w - xu) + bu * (wd - vu) - 15.0 * T(vu) - Fsu) / mu]

    # sample by sample: the inputs have kinks at the samples, which an adaptive step would chase
    x, X = [0.0, 0.0, 0.0, 0.0], [[0.0] * 4]
    for k in range(rec.n - 1):
        x = solve_ivp(f, (t[k], t[k + 1]), x, rtol=1e-10, atol=1e-13, method="DOP853").y[:, -1]
        X.append(list(x))
    X = np.array(X).T
    for i, c in enumerate(("x_s", "v_s", "x_u", "v_u")):
        assert _rel(y[c], X[i]) < 1e-6, c
    # and friction changes the response (the test can fail)
    assert _rel(y["a_s"], rec["a_s"]) > 0.02


def test_friction_dissipation_per_cycle_is_4_Ff_x0():
    """Energy balance over one cycle of a slow sine: the road's work minus the viscous
    dissipation minus the change of stored energy is the friction's, 4 F_f x0."""
    fs, f0, A, Ff = 2000.0, 1.0, 10e-3, 25.0
    t = np.arange(int(5 / f0 * fs) + 1) / fs
    ramp = np.clip(t * f0 / 2, 0, 1)
    w = A * np.sin(2 * np.pi * f0 * t) * ramp
    wd = A * (2 * np.pi * f0 * np.cos(2 * np.pi * f0 * t) * ramp
              + np.sin(2 * np.pi * f0 * t) * np.where(t * f0 / 2 < 1, f0 / 2, 0))
    s = ModelStructure.from_spec("friction=unsprung", THESIS, {"Ff_u": Ff})
    y = simulate_extended(THESIS, s, fs=fs, w=w, w_dot=wd)
    ms, mu, ks, ku, bs, bu, bsf = THESIS.as_array()
    k0, k1 = int(3 / f0 * fs), int(4 / f0 * fs)
    sl = slice(k0, k1 + 1)
    xs, vs, xu, vu = (y[c][sl] for c in ("x_s", "v_s", "x_u", "v_u"))
    ww, wwd, Ft = w[sl], wd[sl], y["F_t"][sl]
    tt = t[sl]
    work_in = np.trapezoid(Ft * wwd, tt)
    viscous = np.trapezoid(bs * (vu - vs) ** 2 + bu * (wwd - vu) ** 2 + bsf * vs**2, tt)
    E = 0.5 * ms * vs**2 + 0.5 * mu * vu**2 + 0.5 * ks * (xu - xs) ** 2 + 0.5 * ku * (ww - xu) ** 2
    friction = work_in - viscous - (E[-1] - E[0])
    x0 = 0.5 * (xu.max() - xu.min())
    assert friction == pytest.approx(4 * Ff * x0, rel=5e-3)
    assert friction > 0.1 * viscous  # friction is a visible share of the losses


@pytest.mark.parametrize("channel", ["a_s", "w"])
def test_delay_is_a_phase_of_minus_2_pi_f_tau(channel):
    fs, f0, tau = 1000.0, 5.0, 3.3e-3
    t = np.arange(int(4 * fs)) / fs
    w = 1e-3 * np.sin(2 * np.pi * f0 * t)
    wd = 1e-3 * 2 * np.pi * f0 * np.cos(2 * np.pi * f0 * t)
    s = ModelStructure.from_spec(f"delay={channel}", THESIS, {f"tau_{channel}": tau})
    y0 = simulate_extended(THESIS, ModelStructure(), fs=fs, w=w, w_dot=wd)["a_s"]
    y1 = simulate_extended(THESIS, s, fs=fs, w=w, w_dot=wd)["a_s"]
    k = slice(int(2 * fs), int(4 * fs))  # 10 whole cycles after the start transient
    e = np.exp(-2j * np.pi * f0 * t[k])
    phase = np.angle(np.sum(y1[k] * e) / np.sum(y0[k] * e))
    assert phase == pytest.approx(-2 * np.pi * f0 * tau, abs=2e-4)


def test_cli_simulate_random_uses_the_model(tmp_path):
    s = ModelStructure.from_spec("friction=unsprung", THESIS, {"Ff_u": 20.0})
    pfile = tmp_path / "car.json"
    pfile.write_text(json.dumps(params_document(THESIS, s)))
    out = tmp_path / "r.h5"
    res = CliRunner().invoke(app, ["simulate", "random", str(out), "--params", str(pfile),
                                   "--duration", "2", "--seed", "4"])
    assert res.exit_code == 0, res.output
    r = read_record(out)
    lin = random_record(THESIS, RandomSettings(duration_s=2, seed=4))
    assert np.array_equal(r["w"], lin["w"])  # same inputs
    ref = simulate_extended(THESIS, s, fs=1000.0, w=r["w"], w_dot=r["w_dot"])
    assert _rel(r["a_u"], ref["a_u"]) < 1e-12
    assert _rel(r["a_u"], lin["a_u"]) > 0.02
    with h5py.File(out) as h:
        assert json.loads(h.attrs.get("model") or h["/"].attrs["model"])["extensions"] == ["friction=unsprung"]


def test_damper_spring_contact_against_solve_ivp(rec):
    """Asymmetric damper, cubic springs and a tire that lifts off (static load 400 N, below the
    dynamic tire force's peaks), against the equations written out here and solve_ivp."""
    rec = rec.slice(0, 600)
    vals = {"b_sr": 2000.0, "k3_s": 3e9, "k3_u": -2e10, "F_static": 400.0}
    s = ModelStructure.from_spec("damper=asymmetric,spring=cubic,contact=unilateral", THESIS, vals)
    y = simulate_extended(THESIS, s, fs=FS, w=rec["w"], w_dot=rec["w_dot"], F_d=rec["F_d"])
    t = np.arange(rec.n) / FS
    road = CubicHermiteSpline(t, rec["w"], rec["w_dot"])
    ms, mu, ks, ku, bs, bu, bsf = THESIS.as_array()

    def f(tt, x):
        xs, vs, xu, vu = x
        w, wd = road(tt), road(tt, 1)
        Fd = np.interp(tt, t, rec["F_d"])
        d, dd, e = xu - xs, vu - vs, w - xu
        blend = 0.5 * (1 + np.tanh(dd / 1e-3))  # b_s compressing, b_sr extending
        Fs = ks * d + 3e9 * d**3 + (2000.0 + (bs - 2000.0) * blend) * dd
        z = 400.0 + ku * e - 2e10 * e**3 + bu * (wd - vu)
        Ft = 0.5 * (z + np.sqrt(z * z + (1e-4 * 400.0) ** 2)) - 400.0
        return [vs, (Fs - bsf * vs + Fd) / ms, vu, (-Fs + Ft) / mu]

    x, X = [0.0, 0.0, 0.0, 0.0], [[0.0] * 4]
    for k in range(rec.n - 1):
        x = solve_ivp(f, (t[k], t[k + 1]), x, rtol=1e-10, atol=1e-13, method="DOP853").y[:, -1]
        X.append(list(x))
    X = np.array(X).T
    for i, c in enumerate(("x_s", "v_s", "x_u", "v_u")):
        assert _rel(y[c], X[i]) < 1e-5, c
    assert np.min(y["F_t"]) == pytest.approx(-400.0, abs=1.0)  # the tire did lift off


def test_lift_off_instant_and_free_fall_in_closed_form():
    """A road falling away at 2 g under a wheel on an undamped tire, suspension negligible:
    in contact ``x_u = -A t^2 / 2 + (A / w^2)(1 - cos w t)`` (``w^2 = k_u / m_u``), so the
    tire load ``F_static + k_u (w - x_u)`` reaches zero at ``cos w t = 1 - g / A``
    (``F_static = m_u g``); afterwards the wheel falls freely, ``x_u'' = -g``."""
    g, A, fs = 9.80665, 2 * 9.80665, 20000.0
    p = THESIS.replace(k_s=1e-6, b_s=1e-6, b_u=1e-6, b_sf=1e-6)
    s = ModelStructure.from_spec("contact=unilateral", p, {"F_static": p.m_u * g})
    t = np.arange(int(0.04 * fs)) / fs
    y = simulate_extended(p, s, fs=fs, w=-0.5 * A * t**2, w_dot=-A * t)
    om = np.sqrt(p.k_u / p.m_u)
    t_off = np.arccos(1 - g / A) / om  # 9.38 ms
    load = p.m_u * g + y["F_t"]  # total tire load, N
    k = int(np.flatnonzero(load < 1e-3 * p.m_u * g)[0])  # first sample (nearly) off the road
    t_sim = t[k - 1] + (t[k] - t[k - 1]) * load[k - 1] / (load[k - 1] - load[k])
    assert t_sim == pytest.approx(t_off, abs=2e-5)
    before = t < t_off - 1e-3
    x_contact = -0.5 * A * t**2 + A / om**2 * (1 - np.cos(om * t))
    assert np.max(np.abs(y["x_u"][before] - x_contact[before])) < 1e-6 * np.max(np.abs(x_contact))
    # the flight: a parabola at -g from the state at lift-off (closed form at t_off)
    x_off = -0.5 * A * t_off**2 + A / om**2 * (1 - np.cos(om * t_off))
    v_off = -A * t_off + A / om * np.sin(om * t_off)
    after = t > t_off + 1e-3
    fall = x_off + v_off * (t - t_off) - 0.5 * g * (t - t_off) ** 2
    assert np.max(np.abs(y["x_u"][after] - fall[after])) < 1e-3 * np.max(np.abs(fall[after] - x_off))
    assert np.all(y["F_t"][after] == pytest.approx(-p.m_u * g, rel=1e-3))  # nothing holds the wheel
