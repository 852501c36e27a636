"""``hysteresis=PLACE``, the Dahl bristle state, against independent references: the closed
form of a constant-velocity ramp from rest (solve_ivp of the model's right-hand side), the
independent rig of tests/_rigs.py (solve_ivp of the car with ``F' = sigma (v - |v| F / Fh)``
written out there) against the package simulator, and on that rig's encoder records the fit
recovers ``Fh`` and ``xh`` and ``--model auto`` finds the extension."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from qcar_id.errors import ParameterError
from qcar_id.extended import rhs, simulate_extended
from qcar_id.params import QuarterCarParams
from qcar_id.structure import G, ModelStructure, parse_extensions

sys.path.insert(0, str(Path(__file__).parent))

P = QuarterCarParams.preset("thesis")
#: The hidden Dahl friction of the rig: 1.2 % of the static weight, 0.2 mm pre-sliding.
TRUTH = {"Fh_u": 0.012 * (P.m_s + P.m_u) * G, "xh_u": 2e-4, "v_eps": 1e-3}


def test_parse_states_and_defaults():
    exts = parse_extensions("hysteresis=suspension,friction=unsprung,hysteresis=sprung")
    assert exts == ("friction=unsprung", "hysteresis=sprung", "hysteresis=suspension")
    s = ModelStructure.from_spec(exts, P)
    assert s.hystereses == ("sprung", "suspension") and s.n_states == 6
    assert s.param_names() == ("Ff_u", "Fh_s", "xh_s", "Fh_su", "xh_su", "v_eps")
    assert s.values["Fh_s"] == pytest.approx(0.01 * (P.m_s + P.m_u) * G)
    assert s.values["xh_s"] == 1e-3 and s.values["v_eps"] == 1e-3
    assert ModelStructure.from_spec("hysteresis=unsprung", P).param_names() == ("Fh_u", "xh_u", "v_eps")
    with pytest.raises(ParameterError, match="xh_u must be > 0"):
        ModelStructure.from_spec("hysteresis=unsprung", P, {"xh_u": 0.0})


@pytest.mark.parametrize("place,v", [("sprung", 0.05), ("unsprung", -0.02), ("suspension", 0.03)])
def test_dahl_ramp_closed_form(place, v):
    """At a constant velocity v from F = 0, Dahl with alpha = 1 gives
    ``F(x) = Fh (1 - exp(-sigma |x| / Fh)) sgn(v)``, ``sigma = Fh / xh``: the model's force
    (read from its accelerations) along a solve_ivp of its bristle state."""
    from scipy.integrate import solve_ivp

    Fh, xh = 30.0, 2e-4
    sfx = {"sprung": "s", "unsprung": "u", "suspension": "su"}[place]
    s = ModelStructure.from_spec(f"hysteresis={place}", P, {f"Fh_{sfx}": Fh, f"xh_{sfx}": xh,
                                                           "v_eps": 1e-6})
    th = {**P.to_dict(), **s.values, "b_sf": 0.0}
    # the masses move together with the road (no spring, damper or tire force) except across
    # the suspension, where the unsprung mass moves at v and the sprung one stays
    vs = 0.0 if place == "suspension" else v
    state = (0.0, vs, 0.0, v)

    def f(t, z):
        return [rhs((*state, z[0]), (0.0, v, 0.0, 0.0), th, s)[0][4]]

    T = 10 * xh / abs(v)
    t = np.linspace(0.0, T, 200)
    sol = solve_ivp(f, (0.0, T), [0.0], t_eval=t, method="LSODA", rtol=1e-10, atol=1e-12)
    assert sol.success
    sig = Fh / xh
    want = Fh * (1 - np.exp(-sig * np.abs(v) * t / Fh)) * np.sign(v)
    got = []
    for z in sol.y[0]:
        # a tire force k_u (w - x_u) + b_u (w_dot - v_u) = b_u (v - v) = 0 with w = x_u = 0
        xdot = rhs((*state, z), (0.0, v, 0.0, 0.0), th, s)[0]
        F = {"sprung": -P.m_s * xdot[1], "unsprung": -P.m_u * xdot[3],
             "suspension": P.m_s * xdot[1] - P.b_s * v}[place]  # less the damper b_s v
        got.append(F)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-6 * Fh)
    assert abs(want[-1]) > 0.9999 * Fh  # ten pre-sliding lengths: sliding at the Dahl level


def test_simulator_against_the_independent_rig():
    """The package's simulator (RK4 on the Hermite-held inputs) against the rig's solve_ivp
    of the car with its Dahl force written out: positions agree to the encoder's resolution;
    the linear car is 100 times further off."""
    import _rigs

    t, w, xs, xu, Fc = _rigs.simulate(TRUTH, 1, 3.0)
    w_, wd_ = _rigs._sines(1, 0.5, 25.0, 30, 3e-3)
    x0 = [w_(0.0)[0], wd_(0.0)[0], w_(0.0)[0], wd_(0.0)[0]]
    s = ModelStructure.from_spec("hysteresis=unsprung", P, TRUTH)
    got = simulate_extended(P, s, fs=_rigs.FS, w=w_(t), w_dot=wd_(t), F_c=Fc, x0=x0)
    lin = simulate_extended(P, ModelStructure(), fs=_rigs.FS, w=w_(t), w_dot=wd_(t), F_c=Fc, x0=x0)
    for ch, y in (("x_s", xs), ("x_u", xu)):
        err = math.sqrt(np.mean((got[ch] - y) ** 2))
        assert err < 0.6 * _rigs.Q, (ch, err)  # quantisation alone: Q / sqrt(12) = 0.29 um
        assert math.sqrt(np.mean((lin[ch] - y) ** 2)) > 100 * err


def test_fit_recovers_the_dahl_friction_from_exact_accelerations():
    """The compiled sums kernel (no measurement chain: channels as the car has them) with the
    five-state car: on the independent rig's exact accelerations the fit recovers ``Fh`` and
    ``xh`` to 1 %."""
    import _rigs

    from qcar_id.fit import FitOptions
    from qcar_id.fit.nonlinear import fit_extended
    from qcar_id.records import Record

    t, w, wd, a_s, a_u, Fc = _rigs.simulate(TRUTH, 3, 4.0, exact=True)
    rec = Record({"w": w, "w_dot": wd, "a_s": a_s, "a_u": a_u, "F_c": Fc}, _rigs.FS)
    res = fit_extended([rec], "hysteresis=unsprung", FitOptions(wide=True))
    assert res.success, res.status
    got = res.structure.values
    assert got["Fh_u"] == pytest.approx(TRUTH["Fh_u"], rel=0.01)
    assert got["xh_u"] == pytest.approx(TRUTH["xh_u"], rel=0.01)
    assert all(q["percent"] < 1.0 for q in res.quality), res.quality


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    import _rigs

    tmp = tmp_path_factory.mktemp("dahl")
    train = [_rigs.import_run(tmp, f"run{s}", TRUTH, s, 8.0)[0] for s in (1, 2)]
    held = _rigs.import_run(tmp, "held", TRUTH, 7, 8.0)
    return tmp, train, held


@pytest.mark.slow
def test_fit_recovers_the_dahl_friction(rig):
    tmp, train, _ = rig
    out = tmp / "dahl.json"
    res = CliRunner().invoke(app_(), ["fit", *map(str, train), "--model", "hysteresis=unsprung",
                                      "--wide", "--out", str(out)])
    assert res.exit_code == 0, res.output
    doc = json.loads(out.read_text())
    got = doc["model"]["parameters"]
    assert got["Fh_u"] == pytest.approx(TRUTH["Fh_u"], rel=0.03)
    assert got["xh_u"] == pytest.approx(TRUTH["xh_u"], rel=0.05)
    assert doc["solver"]["success"]


@pytest.mark.slow
def test_search_finds_the_dahl_friction(rig):
    """``--model auto`` with the frictions and the Dahl states of both masses as candidates
    finds ``hysteresis=unsprung`` (an extra at most one, negligible), at 1.1x the true model's
    held-out error through the same chain; the linear fit is visibly worse."""
    import _rigs

    from qcar_id.fit.compare import compare_fits

    tmp, train, (held_path, held) = rig
    out = tmp / "best.json"
    res = CliRunner().invoke(app_(), [
        "fit", *map(str, train), "--model",
        "auto:friction=sprung,friction=unsprung,hysteresis=sprung,hysteresis=unsprung",
        "--validate", str(held_path), "--wide", "--workers", "2", "--out", str(out)])
    assert res.exit_code == 0, res.output
    doc = json.loads(out.read_text())
    found = set(doc["model"]["extensions"])
    assert "hysteresis=unsprung" in found and len(found) <= 2, found
    for e in found - {"hysteresis=unsprung"}:  # an extra's parameters within their interval of 0
        for n in ModelStructure((e,), {}).param_names():
            if doc["std_errors"].get(n) is not None:
                assert abs(doc["model"]["parameters"][n]) <= 1.96 * doc["std_errors"][n] + 1e-12, n
    steps = doc["search"]["steps"]
    true_row = compare_fits([_rigs.true_document(("hysteresis=unsprung",), TRUTH)], [held]).rows[0]
    for c in ("a_s", "a_u"):
        assert steps[-1]["heldout"][c] <= 1.1 * true_row["heldout"][c], (c, steps[-1], true_row)
        assert steps[0]["heldout"][c] > 2.0 * true_row["heldout"][c], (c, steps[0], true_row)
    # the score test at the linear fit ranks it first (no refit)
    first = max(steps[1]["candidates"], key=lambda r: r["score"] or 0.0)
    assert first["added"] == "hysteresis=unsprung", steps[1]["candidates"]


def app_():
    from qcar_id.cli import app

    return app


def test_open_loop_bristle_against_the_closed_form():
    """The open-loop estimator's bristle (:func:`qcar_id.estimator.extended.dahl_state`) along a
    velocity held at +v, then reversed to -v: ``z = 1 - exp(-v t / xh)``, then from ``z_r``
    ``z = -1 + (1 + z_r) exp(-v t / xh)`` (Dahl with alpha = 1)."""
    from qcar_id.estimator.extended import dahl_state

    fs, v, xh, n = 1000.0, 0.01, 2e-4, 40
    vel = np.r_[np.full(n, v), np.full(n, -v)]
    z = dahl_state(vel, xh, 1e-7, fs)
    t = np.arange(n) / fs
    up = 1 - np.exp(-v * t / xh)
    zr = 1 - np.exp(-v * n / fs / xh)
    np.testing.assert_allclose(z[:n], up, atol=1e-12)
    np.testing.assert_allclose(z[n:], -1 + (1 + zr) * np.exp(-v * t / xh), atol=1e-12)


def test_kalman_refuses_a_dahl_model(tmp_path):
    """evaluate --estimator kalman with a hysteresis model: one line, exit 3 (the open-loop
    estimator integrates the bristle)."""
    from qcar_id.records import Record, write_records

    fs, n = 200.0, 400
    t = np.arange(n) / fs
    rec = write_records(tmp_path / "r.h5", Record({"a_s": np.sin(t), "a_u": np.cos(t),
                                                   "w": 1e-3 * np.sin(t)}, fs))
    par = tmp_path / "p.json"
    par.write_text(json.dumps({**json.loads(P.to_json()),
                               "model": {"extensions": ["hysteresis=unsprung"],
                                         "parameters": {"Fh_u": 30.0, "xh_u": 2e-4}}}))
    res = CliRunner().invoke(app_(), ["evaluate", str(rec), "--params", str(par),
                                      "--estimator", "kalman"])
    assert res.exit_code == 3, res.output
    lines = [ln for ln in res.stderr.strip().splitlines() if not ln.startswith(("note: ", "warning: "))]
    assert len(lines) == 1 and "hysteresis=unsprung" in lines[0] and "open-loop" in lines[0], lines
    assert str(par) in lines[0], lines
    ok = CliRunner().invoke(app_(), ["evaluate", str(rec), "--params", str(par)])
    assert ok.exit_code == 0, ok.output
