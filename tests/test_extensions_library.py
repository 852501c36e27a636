"""The search library's extensions (stribeck, inerter, freeplay, actuator=lag) against
independent references: a ramped-force break-away simulated with solve_ivp, the closed-form
FRF of the two-mass car with an inerter, the closed-form dead zone, the first-order lag's
gain and phase."""

from __future__ import annotations

import math

import numpy as np
import pytest

from qcar_id.errors import UsageError
from qcar_id.extended import FREEPLAY_EPS, rhs, simulate_extended
from qcar_id.params import QuarterCarParams
from qcar_id.structure import ModelStructure, parse_extensions

P = QuarterCarParams.preset("thesis")


def _sine_fit(y, t, f):
    """Amplitude and phase (rad) of the f-Hz component of y by least squares."""
    A = np.column_stack([np.sin(2 * np.pi * f * t), np.cos(2 * np.pi * f * t), np.ones_like(t)])
    c = np.linalg.lstsq(A, y, rcond=None)[0]
    return math.hypot(c[0], c[1]), math.atan2(c[1], c[0])


def test_parse_new_kinds():
    assert parse_extensions("inerter,friction=sprung,stribeck=sprung") == (
        "friction=sprung", "stribeck=sprung", "inerter=on")
    assert parse_extensions("freeplay=tire,freeplay=suspension") == (
        "freeplay=tire", "freeplay=suspension")
    with pytest.raises(UsageError, match="needs friction=unsprung"):
        parse_extensions("stribeck=unsprung")
    with pytest.raises(UsageError, match="delay=F_c"):
        parse_extensions("actuator=lag,delay=F_c")
    s = ModelStructure.from_spec("actuator=lag,inerter", P)
    assert s.values == {"b_in": 0.0, "tau_act": 0.0, "g_act": 1.0}


@pytest.mark.parametrize("stribeck", [False, True])
def test_stribeck_breakaway_under_a_slow_ramp(stribeck):
    """A slowly ramped force on the sprung mass (friction to ground) first moves it at
    Ff + Fst (Ff without Stribeck): solve_ivp of the model's right-hand side."""
    from scipy.integrate import solve_ivp

    Ff, Fst, vst, veps = 20.0, 30.0, 0.01, 1e-4
    spec = "friction=sprung" + (",stribeck=sprung" if stribeck else "")
    s = ModelStructure.from_spec(spec, P, {"Ff_s": Ff, "v_eps": veps,
                                           **({"Fst_s": Fst, "vst_s": vst} if stribeck else {})})
    th = {**P.to_dict(), **s.values, "k_s": 1.0, "b_s": 0.0, "b_sf": 0.0,
          "m_s": 1.0}  # a light mass: it runs off soon after break-away
    rate = 10.0  # N/s

    def f(t, z):  # the sprung mass alone: x_u = v_u = 0, road 0
        d = rhs((z[0], z[1], 0.0, 0.0), (0.0, 0.0, rate * t, 0.0), th, s)[0]
        return [d[0], d[1]]

    T = 1.5 * (Ff + Fst) / rate
    sol = solve_ivp(f, (0.0, T), [0.0, 0.0], method="LSODA", rtol=1e-8, atol=1e-12,
                    max_step=0.01, dense_output=True)
    t = np.linspace(0.0, T, 20001)
    v = sol.sol(t)[1]
    moved = np.flatnonzero(v > 20 * veps)[0]
    expect = Ff + (Fst if stribeck else 0.0)
    assert rate * t[moved] == pytest.approx(expect, rel=0.02)
    # before break-away the mass creeps at a few v_eps
    assert np.all(np.abs(v[t < 0.95 * expect / rate]) < 5 * veps)


def test_inerter_adds_mass_in_the_frf():
    """a_s / w of the car with an inerter: steady sines of the simulator against the closed
    form of the two-mass FRF with the inertance b_in in the mass matrix."""
    b = 8.0
    s = ModelStructure.from_spec("inerter", P, {"b_in": b})
    fs, T = 1000.0, 8.0
    t = np.arange(int(T * fs)) / fs
    M = np.array([[P.m_s + b, -b], [-b, P.m_u + b]])
    C = np.array([[P.b_s + P.b_sf, -P.b_s], [-P.b_s, P.b_s + P.b_u]])
    K = np.array([[P.k_s, -P.k_s], [-P.k_s, P.k_s + P.k_u]])
    M0 = np.diag([P.m_s, P.m_u])
    shows = []
    for f in (1.5, 6.0, 11.0):
        om = 2 * np.pi * f
        F = np.array([0.0, P.k_u + 1j * om * P.b_u])
        X = np.linalg.solve(-om**2 * M + 1j * om * C + K, F)
        X0 = np.linalg.solve(-om**2 * M0 + 1j * om * C + K, F)
        H, H0 = -om**2 * X[0], -om**2 * X0[0]
        A = 1e-3
        out = simulate_extended(P, s, fs=fs, w=A * np.sin(om * t), w_dot=A * om * np.cos(om * t))
        keep = t > T - 3.0
        amp, ph = _sine_fit(out["a_s"][keep], t[keep], f)
        assert amp / A == pytest.approx(abs(H), rel=2e-3)
        assert ph == pytest.approx(np.angle(H), abs=2e-3)
        shows.append(abs(H - H0) / abs(H))
    assert max(shows) > 0.03  # the inerter shows (the agreement above is 10x finer)


@pytest.mark.parametrize("place", ["suspension", "tire"])
def test_freeplay_dead_zone_closed_form(place):
    """The spring force of freeplay=PLACE at rest is k (d - clip(d, -gap, gap)) away from the
    corners (within eps^2 / (4 delta) of them, delta the distance to a corner)."""
    gap = 2e-3
    name = "gap_s" if place == "suspension" else "gap_u"
    s = ModelStructure.from_spec(f"freeplay={place}", P, {name: gap})
    th = {**P.to_dict(), **s.values}
    d = np.linspace(-6e-3, 6e-3, 1201)
    exact = d - np.clip(d, -gap, gap)
    for di, ex in zip(d, exact, strict=True):
        delta = min(abs(abs(di) - gap), 1.0)
        if place == "suspension":  # compression d = x_u - x_s: x_u = d
            _, _, Fs = rhs((0.0, 0.0, di, 0.0), (di, 0.0, 0.0, 0.0), th, s)
            got = Fs / P.k_s
        else:  # tire compression e = w - x_u
            _, Ft, _ = rhs((0.0, 0.0, 0.0, 0.0), (di, 0.0, 0.0, 0.0), th, s)
            got = Ft / P.k_u
        tol = FREEPLAY_EPS**2 / (4 * delta) * 1.01 if delta > 0 else FREEPLAY_EPS
        assert abs(got - ex) <= tol + 1e-15


@pytest.mark.parametrize("f", [3.0, 15.0, 40.0])
def test_actuator_lag_gain_and_phase(f):
    """On a long sine the lag is a gain 1/sqrt(1 + (2 pi f tau)^2) and a phase
    -atan(2 pi f tau); g_act scales it; the slope in tau is the difference quotient's."""
    from qcar_id.actuator import lag_stage_values, lag_with_derivatives

    tau, fs, T = 0.008, 2000.0, 4.0
    t = np.arange(int(T * fs)) / fs
    Fc = np.sin(2 * np.pi * f * t)
    s = np.arange(t.size, dtype=float)
    Fa = lag_stage_values(Fc, 1 / fs, s, tau, 1.3)
    keep = t > 1.0
    amp, ph = _sine_fit(Fa[keep], t[keep], f)
    wt = 2 * np.pi * f * tau
    # the command is held linear between samples: its amplitude is low by ~(w dt)^2 / 12
    interp = (2 * np.pi * f / fs) ** 2 / 6
    assert amp == pytest.approx(1.3 / math.sqrt(1 + wt**2), rel=1e-4 + interp)
    assert ph == pytest.approx(-math.atan(wt), abs=2e-3)
    # between samples (the RK4 stages) as well, and the derivative against a difference quotient
    sm = s[:-1] + 0.25
    v, dtau, dg = lag_with_derivatives(Fc, 1 / fs, sm, tau, 1.3)
    h = 1e-6
    fd = (lag_stage_values(Fc, 1 / fs, sm, tau + h, 1.3)
          - lag_stage_values(Fc, 1 / fs, sm, tau - h, 1.3)) / (2 * h)
    np.testing.assert_allclose(dtau, fd, atol=1e-6 * np.max(np.abs(fd)))
    np.testing.assert_allclose(dg * 1.3, v, rtol=1e-12, atol=1e-15)


def test_actuator_lag_in_the_simulator():
    """The car driven through actuator=lag equals the linear car driven by the lagged force
    (the ODE F_a' = (g F_c - F_a) / tau solved by solve_ivp on a smooth command)."""
    from scipy.integrate import solve_ivp

    tau, g, fs = 0.01, 0.9, 500.0
    t = np.arange(2000) / fs
    Fc = 200 * np.sin(2 * np.pi * 4 * t) * np.sin(2 * np.pi * 0.3 * t)
    s = ModelStructure.from_spec("actuator=lag", P, {"tau_act": tau, "g_act": g})
    z = np.zeros(t.size)
    lagged = solve_ivp(lambda tt, y: [(g * np.interp(tt, t, Fc) - y[0]) / tau], (0, t[-1]), [0.0],
                       t_eval=t, rtol=1e-10, atol=1e-10, max_step=1 / fs).y[0]
    a = simulate_extended(P, s, fs=fs, w=z, w_dot=z, F_c=Fc)
    b = simulate_extended(P, ModelStructure(), fs=fs, w=z, w_dot=z, F_c=lagged)
    np.testing.assert_allclose(a["a_s"], b["a_s"], atol=2e-3 * np.max(np.abs(b["a_s"])))
