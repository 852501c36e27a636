"""Fits on position channels x_s, x_u (encoders, LVDTs): accuracy, identifiability, offsets."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from _reference import THESIS, two_port
from scipy.integrate import solve_ivp
from scipy.interpolate import CubicHermiteSpline

from qcar_id.errors import UsageError
from qcar_id.fit import FitOptions, fit_records
from qcar_id.fit.symbolic import discretize_sx
from qcar_id.model.discrete import simulate_discrete
from qcar_id.params import QuarterCarParams
from qcar_id.records import Record
from qcar_id.simulate import RandomSettings, SensorSettings, random_record

TRUTH = QuarterCarParams.from_mapping(THESIS)
OFF = np.array([1.1, 0.9, 1.1, 0.9, 1.1, 0.9, 1.1])
START = QuarterCarParams.from_array(TRUTH.as_array() * OFF)
NOISY = ("a_s", "a_u", "x_s", "x_u")


def _ratio_err(p):
    t = TRUTH.ratios()
    return max(abs(v / t[k] - 1) for k, v in p.ratios().items())


@pytest.fixture(scope="module")
def clean():
    return random_record(TRUTH, RandomSettings(duration_s=20, seed=3), positions=True)


@pytest.fixture(scope="module")
def noisy():
    return random_record(TRUTH, RandomSettings(duration_s=20, seed=3),
                         SensorSettings(noise=0.01, noise_channels=NOISY), positions=True)


@pytest.mark.slow
def test_position_outputs_match_an_ode_solution():
    """The symbolic x_s, x_u rows (both holds) against solve_ivp of the equations of motion
    typed by hand (tests/_reference.py), w the cubic Hermite spline of w and w_dot."""
    rec = random_record(TRUTH, RandomSettings(duration_s=3, seed=11, fd_rms=30.0), positions=True)
    fs, n = rec.sample_rate_hz, rec.n
    t = rec.t
    wsp = CubicHermiteSpline(t, rec["w"], rec["w_dot"])
    A, B, C, D = two_port(THESIS)

    def rhs(tt, x):
        fd = np.interp(tt, t, rec["F_d"])
        return A @ x + B @ np.array([wsp(tt), wsp(tt, 1), fd, 0.0])

    sol = solve_ivp(rhs, (0, t[-1]), np.zeros(4), t_eval=t, rtol=1e-10, atol=1e-13, max_step=1 / fs)
    ref = {"x_s": sol.y[0], "x_u": sol.y[2]}
    th = ca.SX.sym("th", 7)
    u = np.column_stack([rec["w"], rec["w_dot"], rec["F_d"], np.zeros(n)])
    for hold, tol in (("hermite", 2e-4), ("tustin", 2e-2)):
        f = ca.Function("f", [th], list(discretize_sx(th, 1 / fs, hold, ["x_s", "x_u"])))
        Ad, B0, B1, Cd, Dd = (np.array(m) for m in f(TRUTH.as_array()))
        y = simulate_discrete(Ad, B0, B1, Cd, Dd, u, np.zeros(4))
        for j, c in enumerate(("x_s", "x_u")):
            err = np.sqrt(np.mean((y[:, j] - ref[c]) ** 2) / np.mean(ref[c] ** 2))
            assert err < tol, (hold, c, err)  # measured hermite ~1e-6 (F_d held linearly)
    # the simulator's positions are the same physics
    for c in ("x_s", "x_u"):
        assert np.sqrt(np.mean((rec[c] - ref[c]) ** 2) / np.mean(ref[c] ** 2)) < 2e-4


def test_positions_only_fit_recovers_the_ratios_not_the_scale(clean):
    """x_s/w and x_u/w are homogeneous of degree 0 in the seven parameters, as a_s/w and a_u/w
    are: positions alone leave the common scale free and fix the ratios p/m_s."""
    r = fit_records([clean], FitOptions(initial=START, channels=("x_s", "x_u")))
    assert r.success and not r.scale_identified
    assert _ratio_err(r.params) < 3e-4  # measured 5.2e-5 (accelerations: 8.2e-6)
    assert all(q["db"] < -90 for q in r.quality)  # measured -106 dB
    assert any("positions alone" in n for n in r.notes)
    # a wide m_s bound: the warning names the positions and the scale it cannot fix
    rw = fit_records([clean], FitOptions(initial=START, channels=("x_s", "x_u"),
                                         bounds=(("m_s", "20%"),)))
    assert any("not identifiable from positions" in w and "x_s and x_u unchanged" in w
               for w in rw.warnings)


@pytest.mark.parametrize("domain", ["time", "frequency"])
def test_positions_with_noise_as_accurate_as_accelerations(noisy, domain):
    """1 % white noise on every channel: the position fit is at least as accurate in the ratios
    as the acceleration fit on the same record (measured time domain 2.0e-4 against 2.0e-3)."""
    acc = fit_records([noisy], FitOptions(initial=START, domain=domain))
    pos = fit_records([noisy], FitOptions(initial=START, domain=domain, channels=("x_s", "x_u")))
    assert acc.success and pos.success
    assert _ratio_err(acc.params) < 5e-3
    assert _ratio_err(pos.params) < 2e-3
    assert _ratio_err(pos.params) < 1.5 * _ratio_err(acc.params)
    if domain == "time":
        assert all(w["white"] for w in pos.whiteness)


def test_positions_and_tire_force_fix_the_scale(clean):
    r = fit_records([clean], FitOptions(initial=START, channels=("x_s", "x_u", "F_t"),
                                        bounds=(("m_s", "20%"),)))
    assert r.success and r.scale_identified
    for k, v in r.params.to_dict().items():
        assert abs(v / getattr(TRUTH, k) - 1) < 1e-3, k


def test_detrend_estimates_encoder_zeros(clean):
    ch = dict(clean.channels)
    ch["x_s"] = ch["x_s"] + 0.35  # an encoder's zero: 0.35 m from the static equilibrium
    ch["x_u"] = ch["x_u"] - 0.012
    rec = Record(ch, clean.sample_rate_hz)
    r = fit_records([rec], FitOptions(initial=START, channels=("x_s", "x_u"), detrend=True))
    assert r.success and _ratio_err(r.params) < 3e-4
    assert r.offsets[0]["x_s"] == pytest.approx(0.35, abs=1e-7)
    assert r.offsets[0]["x_u"] == pytest.approx(-0.012, abs=1e-7)
    rf = fit_records([rec], FitOptions(initial=START, channels=("x_s", "x_u"), domain="frequency"))
    assert rf.success and _ratio_err(rf.params) < 3e-4  # the DC bin is not fitted
    assert all(q["fit_percent"] > 99 for q in rf.quality)  # offsets in the time-domain figures


def test_positions_only_record_fits_and_unknown_channel_is_refused(clean):
    rec = Record({k: clean[k] for k in ("w", "w_dot", "x_s", "x_u")}, clean.sample_rate_hz)
    r = fit_records([rec], FitOptions(initial=START, channels=("x_s", "x_u")))
    assert r.success and _ratio_err(r.params) < 3e-4
    with pytest.raises(Exception, match="a_s"):
        fit_records([rec], FitOptions(initial=START))  # default a_s,a_u: not in the record
    with pytest.raises(UsageError, match="x_s, x_u"):
        FitOptions(channels=("v_s",))
