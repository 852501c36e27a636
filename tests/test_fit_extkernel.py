"""The compiled kernel of the extended fit (qcar_id.fit.extkernel): the interpreted CasADi graph's
numbers, an exact gradient (finite differences of solve_ivp of the friction car written out here),
the interpreted fallback without a compiler, and the linear problem solved once by compare."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from _extgraph import graph_problem
from scipy.integrate import solve_ivp
from scipy.interpolate import CubicHermiteSpline

from qcar_id.chain import MeasurementChain
from qcar_id.extended import run_steps, step_function
from qcar_id.fit import FitOptions, core, extkernel
from qcar_id.fit.compare import compare_structures
from qcar_id.fit.extkernel import stage_inputs as _stage_inputs
from qcar_id.fit.extkernel import state_scale as _state_scale
from qcar_id.fit.nonlinear import fit_extended
from qcar_id.params import PARAM_NAMES, QuarterCarParams
from qcar_id.simulate import RandomSettings, SensorSettings, random_record
from qcar_id.structure import ModelStructure

THESIS = QuarterCarParams.preset("thesis")
WEIGHT = (THESIS.m_s + THESIS.m_u) * 9.80665
MODEL = "friction=unsprung,friction=suspension"
TRUE = ModelStructure.from_spec(MODEL, THESIS, {"Ff_u": 0.01 * WEIGHT, "Ff_su": 0.005 * WEIGHT})
START = THESIS.replace(**{n: getattr(THESIS, n) * 1.05 for n in ("m_u", "k_s", "k_u", "b_s", "b_u", "b_sf")})
CH = ("a_s", "a_u")
NAMES = PARAM_NAMES + ("Ff_u", "Ff_su", "v_eps")
REFS = np.array([0.01 * WEIGHT, 0.01 * WEIGHT])  # friction in units of 1 % of the weight
SUB = 4  # the fit's RK4 steps per sample
#: against solve_ivp: the gradient's discretisation error (1.5e-5 relative at 8 steps, with
#: friction this sharp: v_eps = 1 mm/s) well below the tolerance
SUB_IVP = 16


@pytest.fixture(scope="module")
def rec():
    return random_record(THESIS, RandomSettings(duration_s=0.3, fs=1000, seed=3),
                         SensorSettings(noise=0.005), structure=TRUE)


def _data(rec):
    u = np.column_stack([rec["w"], rec["w_dot"], np.zeros(rec.n), np.zeros(rec.n)])
    y = np.column_stack([rec[c] for c in CH])
    scale = np.sqrt(np.mean(y**2, axis=0))
    dt = 1.0 / rec.sample_rate_hz
    return u, y, scale, _state_scale(u), dt


def _problem(rec, sub=SUB):
    u, y, scale, xsc, dt = _data(rec)
    cvec = np.concatenate([START.as_array(), REFS, [1e-3]])
    chain = MeasurementChain.identity(CH, rec.sample_rate_hz)
    return extkernel.ExtProblem(TRUE, NAMES, 2, 1, sub, [(u, y, scale, xsc, dt, chain, 0)], CH, cvec,
                                tol=1e-10, max_iter=50, verbose=False, sums=True)


def _point():
    # away from the optimum (start 5 % off, friction 20 % off, a state and offsets), so the
    # gradient is large
    X = np.zeros(7 + 2 + 4 + 2)
    X[7:9] = [0.8, 0.6]
    X[9:13] = [0.3, -0.2, 0.1, 0.4]
    X[13:] = [0.02, -0.03]
    return X


def _graph(rec):
    """Residuals and their Jacobian by the interpreted graph (mapaccum of the SX step, CasADi AD)."""
    u, y, scale, xsc, dt = _data(rec)
    X = ca.MX.sym("X", 15)
    th = ca.vertcat(ca.DM(START.as_array()) * ca.exp(X[:7]), ca.DM(REFS) * X[7:9], 1e-3)
    step = step_function(TRUE, NAMES, SUB, dt, CH)
    _, Y = run_steps(step, ca.DM(xsc) * X[9:13], ca.DM(_stage_inputs(u, dt, SUB)), th, rec.n)
    E = (Y + ca.DM(scale) * X[13:] - ca.DM(y.T)) / ca.repmat(ca.DM(scale), 1, rec.n)
    R = ca.vec(E)
    return ca.Function("ref", [X], [R, ca.jacobian(R, X)])


def _close(a, b, tol):
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b))) < tol


def test_compiled_kernel_equals_the_interpreted_graph(rec):
    prob = _problem(rec)
    assert prob.compile_status in ("compiled", "cached")
    X = _point()
    cost, g, H = prob.evaluate(X)
    R, J = (np.asarray(v) for v in _graph(rec)(X))
    R = R.ravel()
    assert cost == pytest.approx(R @ R, rel=1e-12)
    assert _close(g, J.T @ R, 1e-12)
    assert _close(H, J.T @ J, 1e-12)
    assert abs(g[2]) > 1e-3 * np.max(np.abs(g))  # a stiffness moves the cost here (can fail)


def _ivp_cost(rec, X):
    """sum e^2 of the friction car integrated by solve_ivp (equations written out here)."""
    u, y, scale, xsc, dt = _data(rec)
    ms, mu, ks, ku, bs, bu, bsf = START.as_array() * np.exp(X[:7])
    Ffu, Ffsu = REFS * X[7:9]
    t = np.arange(rec.n) * dt
    road = CubicHermiteSpline(t, rec["w"], rec["w_dot"])

    def f(tt, x):
        xs, vs, xu, vu = x
        Fs = ks * (xu - xs) + bs * (vu - vs) + Ffsu * np.tanh((vu - vs) / 1e-3)
        Ft = ku * (road(tt) - xu) + bu * (road(tt, 1) - vu)
        return np.array([vs, (Fs - bsf * vs) / ms, vu, (-Fs + Ft - Ffu * np.tanh(vu / 1e-3)) / mu])

    x = xsc * X[9:13]
    cost = 0.0
    for k in range(rec.n):  # sample by sample: the inputs have kinks at the samples
        d = f(t[k], x)
        e = (np.array([d[1], d[3]]) + scale * X[13:] - y[k]) / scale
        cost += e @ e
        if k + 1 < rec.n:
            x = solve_ivp(f, (t[k], t[k + 1]), x, rtol=1e-12, atol=1e-15, method="DOP853").y[:, -1]
    return cost


@pytest.mark.slow
def test_gradient_equals_finite_differences_of_solve_ivp(rec):
    prob = _problem(rec, SUB_IVP)
    X = _point()
    cost, g, _ = prob.evaluate(X)
    assert cost == pytest.approx(_ivp_cost(rec, X), rel=1e-8)
    h = 1e-4
    for i in (2, 4, 7, 8, 12, 13):  # k_s, b_s, Ff_u, Ff_su, v_u(0), offset of a_s
        dX = np.zeros_like(X)
        dX[i] = h
        fd = (_ivp_cost(rec, X + dX) - _ivp_cost(rec, X - dX)) / (2 * h)
        assert 2 * g[i] == pytest.approx(fd, rel=1e-5), i


def test_without_a_compiler_the_same_kernel_runs_interpreted(rec, monkeypatch):
    X = _point()
    want = _problem(rec).evaluate(X)
    monkeypatch.setenv("QCAR_ID_NO_COMPILE", "1")
    monkeypatch.setattr(extkernel, "_FOLDS", {})
    prob = _problem(rec)
    assert prob.compile_status == "interpreted"
    got = prob.evaluate(X)
    assert got[0] == pytest.approx(want[0], rel=1e-12)
    assert _close(got[1], want[1], 1e-12) and _close(got[2], want[2], 1e-12)


@pytest.mark.slow
def test_fit_without_a_compiler_gives_the_same_fit(monkeypatch):
    r = random_record(THESIS, RandomSettings(duration_s=2, fs=500, seed=4),
                      SensorSettings(noise=0.005), structure=TRUE)
    ref = fit_extended([r], MODEL, FitOptions(initial=START, wide=True))
    monkeypatch.setenv("QCAR_ID_NO_COMPILE", "1")
    monkeypatch.setattr(extkernel, "_FOLDS", {})
    got = fit_extended([r], MODEL, FitOptions(initial=START, wide=True))
    assert ref.solver["evaluator"] in ("compiled", "cached")
    assert got.solver["evaluator"] == "interpreted" and got.success
    assert np.allclose(got.params.as_array(), ref.params.as_array(), rtol=1e-8, atol=0)
    for n in ("Ff_u", "Ff_su"):
        assert got.structure.values[n] == pytest.approx(ref.structure.values[n], rel=1e-8)


@pytest.mark.slow
def test_compare_structures_solves_the_linear_problem_once(monkeypatch):
    r = random_record(THESIS, RandomSettings(duration_s=2, fs=500, seed=6),
                      SensorSettings(noise=0.005), structure=TRUE)
    calls = []
    real = core.fit_records

    def counted(*a, **k):
        calls.append(1)
        return real(*a, **k)

    monkeypatch.setattr(core, "fit_records", counted)
    cmp = compare_structures([r], "friction=unsprung,linear,friction=unsprung+friction=suspension",
                             FitOptions(initial=START, wide=True), [r])
    assert len(calls) == 1
    lin = cmp.fits["linear"]
    assert cmp.fits["friction=unsprung"].linear is lin
    assert cmp.fits["friction=unsprung+friction=suspension"].linear is lin
    assert lin.params == real([r], FitOptions(initial=START, wide=True)).params


@pytest.mark.slow
def test_two_records_with_offsets_fit_as_on_the_interpreted_graph(monkeypatch):
    """Joint fit of two records of different rates and lengths, offsets estimated (--detrend):
    the kernel's fit is the interpreted graph's."""
    from qcar_id.fit import nonlinear

    recs = [random_record(THESIS, RandomSettings(duration_s=d, fs=fs, seed=s),
                          SensorSettings(noise=0.005), structure=TRUE)
            for d, fs, s in ((1.5, 500, 7), (1.2, 400, 8))]
    for r in recs:  # offsets on the accelerometers
        r.channels["a_s"] = r["a_s"] + 0.02
    opts = FitOptions(initial=START, wide=True, detrend=True)
    fast = fit_extended(recs, MODEL, opts)
    monkeypatch.setattr(nonlinear, "_problem", graph_problem)
    ref = fit_extended(recs, MODEL, opts)
    assert fast.solver["evaluator"] != "graph" and ref.solver["evaluator"] == "graph"
    assert fast.success and ref.success
    assert np.allclose(fast.params.as_array(), ref.params.as_array(), rtol=1e-8, atol=0)
    for n in ("Ff_u", "Ff_su"):
        assert fast.structure.values[n] == pytest.approx(ref.structure.values[n], rel=1e-8)
        assert fast.std_errors[n] == pytest.approx(ref.std_errors[n], rel=1e-6)
    for a, b in zip(fast.outputs, ref.outputs, strict=True):
        for c in a:
            assert np.max(np.abs(a[c] - b[c])) < 1e-9 * np.max(np.abs(b[c])), c
    assert fast.solver["cost"] == pytest.approx(ref.solver["cost"], rel=1e-9)


@pytest.mark.parametrize("block", [50, 1 << 16])
def test_stage_inputs_are_scipys_hermite_spline_in_blocks_of_samples(rec, block, monkeypatch):
    """The inputs at every RK4 stage time, computed in blocks of samples (50 stage times:
    five samples a block), are scipy's cubic Hermite spline through w and w_dot (its slope
    for w_dot) and the forces linear, held after the last sample."""
    monkeypatch.setattr(extkernel, "_STAGE_BLOCK", block)
    n, dt = rec.n, 1.0 / rec.sample_rate_hz
    rng = np.random.default_rng(2)
    u = np.column_stack([rec["w"], rec["w_dot"], rng.normal(size=n), rng.normal(size=n)])
    got = _stage_inputs(u, dt, SUB).T.reshape(n, 2 * SUB + 1, 4)
    t = (np.arange(n)[:, None] + np.arange(2 * SUB + 1)[None, :] / (2 * SUB)) * dt
    inside = t <= (n - 1) * dt + 1e-15
    sp = CubicHermiteSpline(np.arange(n) * dt, u[:, 0], u[:, 1])
    tt = np.minimum(t, (n - 1) * dt)
    want = np.stack([sp(tt), sp(tt, 1)] + [np.interp(tt, np.arange(n) * dt, u[:, c]) for c in (2, 3)],
                    axis=-1)
    for c in range(4):
        scale = np.abs(u[:, c]).max()
        assert np.max(np.abs(got[..., c] - want[..., c])[inside]) < 1e-12 * scale
        assert np.all(got[~inside, c] == u[-1, c])  # held after the last sample
