"""The extended fit for every structure (qcar_id.fit.extkernel.ExtProblem): compiled per-sample
outputs and sensitivities through the measurement chain give the optimum of the former interpreted
CasADi graph (tests/_extgraph.py, CasADi's own derivatives of the whole record) for channels
derived and low-passed on import, output and input delays; and for plain channels the numbers of
the compiled sums kernel."""

from __future__ import annotations

import numpy as np
import pytest
from _extgraph import graph_problem

from qcar_id.fit import FitOptions, nonlinear
from qcar_id.fit.nonlinear import fit_extended
from qcar_id.importers.filters import LOWPASS_METHOD, LOWPASS_ORDER, derivative, lowpass
from qcar_id.params import QuarterCarParams
from qcar_id.records import Record
from qcar_id.simulate import RandomSettings, SensorSettings, random_record
from qcar_id.structure import G, ModelStructure

THESIS = QuarterCarParams.preset("thesis")
WEIGHT = (THESIS.m_s + THESIS.m_u) * G
START = THESIS.replace(**{n: getattr(THESIS, n) * 1.05 for n in ("m_u", "k_s", "k_u", "b_s", "b_u", "b_sf")})
VALUES = {"Ff_u": 0.01 * WEIGHT, "Ff_su": 0.005 * WEIGHT, "tau_a_s": 2e-3, "tau_w": 2e-3,
          "tau_F_c": 2e-3, "tau_a_u": 1e-3}


def _imported(model, seed=11, duration=2.0, fs=500.0):
    """A record as qcar-id import writes it from encoders: a_s low-passed at 25 Hz, a_u the second
    derivative of x_u low-passed at 40 Hz; the car simulated with the model's true values."""
    exts = tuple(model.split(","))
    true = ModelStructure.from_spec(model, THESIS, {k: v for k, v in VALUES.items()
                                                    if k in ModelStructure.defaults(exts, THESIS)})
    r = random_record(THESIS, RandomSettings(duration_s=duration, fs=fs, seed=seed),
                      SensorSettings(noise=0.005), positions=True, structure=true)
    ch = {c: r[c] for c in ("w", "w_dot", "x_s", "x_u", "F_c")}
    lp = {"lowpass_order": LOWPASS_ORDER, "lowpass_method": LOWPASS_METHOD}
    ch["a_s"] = lowpass(r["a_s"], 25.0, fs=fs)
    ch["a_u"] = derivative(lowpass(r["x_u"], 40.0, fs=fs), 2, fs=fs)
    at = {"a_s": {"lowpass_hz": 25.0, **lp},
          "a_u": {"derived_from": "x_u", "derivative_order": 2, "lowpass_hz": 40.0, **lp}}
    return Record(ch, fs, name=f"imported{seed}", channel_attrs=at)


@pytest.mark.parametrize("model", ["friction=unsprung,friction=suspension,delay=a_s",
                                   pytest.param("friction=unsprung,delay=w", marks=pytest.mark.slow),
                                   pytest.param("friction=suspension,delay=F_c,delay=a_u",
                                                marks=pytest.mark.slow)])
def test_compiled_chain_fit_is_the_interpreted_graphs(model, monkeypatch):
    recs = [_imported(model, 11), _imported(model, 12, duration=1.6)]
    opts = FitOptions(initial=(START, ModelStructure.from_spec(model, START, {})), wide=True,
                      detrend=True)
    got = fit_extended(recs, model, opts)
    monkeypatch.setattr(nonlinear, "_problem", graph_problem)
    ref = fit_extended(recs, model, opts)
    assert got.solver["evaluator"] in ("compiled", "cached") and ref.solver["evaluator"] == "graph"
    assert got.success and ref.success
    assert got.solver["cost"] == pytest.approx(ref.solver["cost"], rel=1e-6)
    assert np.allclose(got.params.as_array(), ref.params.as_array(), rtol=1e-6, atol=0)
    for n, v in ref.structure.values.items():
        assert got.structure.values[n] == pytest.approx(v, rel=1e-6, abs=1e-12), n
        if ref.std_errors.get(n):
            assert got.std_errors[n] == pytest.approx(ref.std_errors[n], rel=1e-5), n
    for a, b in zip(got.quality, ref.quality, strict=True):
        assert a["percent"] == pytest.approx(b["percent"], rel=1e-6)


def test_plain_channels_through_the_chain_give_the_sums_kernels_fit(monkeypatch):
    model = "friction=unsprung,friction=suspension"
    true = ModelStructure.from_spec(model, THESIS, {"Ff_u": VALUES["Ff_u"], "Ff_su": VALUES["Ff_su"]})
    rec = random_record(THESIS, RandomSettings(duration_s=2, fs=500, seed=5), SensorSettings(noise=0.005),
                        structure=true)
    opts = FitOptions(initial=START, wide=True, detrend=True)
    ref = fit_extended([rec], model, opts)
    monkeypatch.setattr(nonlinear, "_USE_KERNEL", False)
    got = fit_extended([rec], model, opts)
    assert got.success and ref.success
    # the same problem; IPOPT stops within its tolerance of the same optimum
    assert got.solver["cost"] == pytest.approx(ref.solver["cost"], rel=1e-9)
    assert np.allclose(got.params.as_array(), ref.params.as_array(), rtol=1e-7, atol=0)
    for n in ("Ff_u", "Ff_su"):
        assert got.structure.values[n] == pytest.approx(ref.structure.values[n], rel=1e-7)


def _encoder_rig(model, seed, duration=3.0, fs=500.0, hz=12.0, delay_s=1.3e-3):
    """Encoder record: a_s and a_u the second derivatives of x_s, x_u low-passed at ``hz``; a_s
    then read ``delay_s`` late (a cubic spline through it, as an acquisition delay)."""
    from scipy.interpolate import CubicSpline

    exts = tuple(model.split(","))
    true = ModelStructure.from_spec(model, THESIS, {k: v for k, v in VALUES.items()
                                                    if k in ModelStructure.defaults(exts, THESIS)})
    r = random_record(THESIS, RandomSettings(duration_s=duration, fs=fs, seed=seed),
                      SensorSettings(noise=0.002, noise_channels=("x_s", "x_u")), positions=True,
                      structure=true)
    ch = {c: r[c] for c in ("w", "w_dot", "x_s", "x_u")}
    lp = {"lowpass_order": LOWPASS_ORDER, "lowpass_method": LOWPASS_METHOD, "lowpass_hz": hz}
    for a, x in (("a_s", "x_s"), ("a_u", "x_u")):
        ch[a] = derivative(lowpass(r[x], hz, fs=fs), 2, fs=fs)
    t = np.arange(r.n) / fs
    ch["a_s"] = CubicSpline(t, ch["a_s"])(np.maximum(t - delay_s, 0.0))
    at = {a: {"derived_from": x, "derivative_order": 2, **lp} for a, x in (("a_s", "x_s"), ("a_u", "x_u"))}
    return Record(ch, fs, name=f"rig{seed}", channel_attrs=at)


@pytest.mark.parametrize("detrend,bound", [(False, None), (True, None), (False, "0:0.004")])
def test_validate_on_a_training_record_gives_the_fits_own_figure(detrend, bound):
    """validate puts the extended model's outputs through the record's chain, the output delay
    on the fit's bracket (recorded in the fit file: 10 ms by default, 4 ms with the bound)."""
    from qcar_id.fit.validate import validate_records

    model = "friction=unsprung,friction=suspension,delay=a_s"
    recs = [_encoder_rig(model, 21), _encoder_rig(model, 22, duration=2.5)]
    fit = fit_extended(recs, model, FitOptions(initial=(START, ModelStructure.from_spec(model, START, {})),
                                               wide=True, detrend=detrend, tol=1e-12),
                       ext_bounds=(("tau_a_s", bound),) if bound else ())
    assert fit.success
    assert fit.solver["delay_bracket_s"] == pytest.approx(0.004 if bound else 0.01)
    assert fit.solver["delay_samples"] == [2 if bound else 5] * 2
    assert fit.structure.values["tau_a_s"] == pytest.approx(1.3e-3, rel=0.05)
    v = validate_records(fit.to_dict(), recs)
    got = {(r["label"], c): q["percent"] for r in v.records for c, q in r["channels"].items()}
    for q in fit.quality:
        assert got[(q["record"], q["channel"])] == pytest.approx(q["percent"], rel=1e-6), q


# --- the evaluation itself --------------------------------------------------------------------

def _chain_problem(rec, model, channels=("a_s", "a_u"), chain=None, block=None, sums=False):
    """A one-record ExtProblem of ``model`` at its default values (``tau_*`` fitted, in ms),
    through the chain (``sums``: on the sums kernel)."""
    from qcar_id.chain import MeasurementChain
    from qcar_id.fit.extkernel import ExtProblem, state_scale
    from qcar_id.params import PARAM_NAMES

    s0 = ModelStructure.from_spec(model, START, {})
    fitted = [n for n in s0.param_names() if n != "v_eps"]
    refs = [1e-3 if n.startswith("tau_") else 0.01 * WEIGHT for n in fitted]
    u = np.column_stack([rec["w"], rec["w_dot"], np.zeros(rec.n), rec["F_c"] if "F_c" in rec else np.zeros(rec.n)])
    y = np.column_stack([rec[c] for c in channels])
    scale = np.sqrt(np.mean(y**2, axis=0))
    S = 5 if s0.delays else 0
    chain = chain or MeasurementChain.from_record(rec, channels, delays=s0.delays, delay_samples=S)
    cvec = np.concatenate([START.as_array(), refs, [1e-3]])
    prob = ExtProblem(s0, PARAM_NAMES + tuple(fitted) + ("v_eps",), len(fitted), 1, 4,
                      [(u, y, scale, state_scale(u), 1.0 / rec.sample_rate_hz, chain, S)],
                      tuple(channels), cvec, tol=1e-10, max_iter=20, verbose=False, block=block,
                      sums=sums)
    X = np.zeros(prob.nv)
    X[:7] = [0.01, -0.02, 0.03, -0.01, 0.02, 0.01, -0.03]
    for i, n in enumerate(fitted):
        X[7 + i] = 1.7 if n.startswith("tau_") else 0.8 - 0.2 * i
    X[7 + len(fitted):7 + len(fitted) + 4] = [0.3, -0.2, 0.1, 0.4]
    X[-len(channels):] = [0.02, -0.03][:len(channels)]
    return prob, X


def test_identity_chain_evaluation_is_the_sums_kernels():
    """One problem, two evaluators: identity chains through the chain path give the sums
    kernel's cost, J'e, J'J and channels (offsets on); the sums kernel is the default."""
    from qcar_id.chain import MeasurementChain

    model = "friction=unsprung,friction=suspension"
    rec = random_record(THESIS, RandomSettings(duration_s=0.7, fs=1000, seed=3), SensorSettings(noise=0.005))
    ch = ("a_s", "a_u")
    prob, X = _chain_problem(rec, model, ch, MeasurementChain.identity(ch, 1000.0))
    sums, _ = _chain_problem(rec, model, ch, MeasurementChain.identity(ch, 1000.0), sums=None)
    assert sums.sums and not prob.sums
    want, got = sums.evaluate(X, keep=True), prob.evaluate(X, keep=True)
    assert got[0] == pytest.approx(want[0], rel=1e-12)
    for a, b in zip(got[1:3], want[1:3], strict=True):
        assert np.max(np.abs(a - b)) < 1e-11 * np.max(np.abs(b))
    for a, b in zip(got[3], want[3], strict=True):
        assert a.shape == b.shape == (rec.n, 2)
        assert np.max(np.abs(a - b)) < 1e-11 * np.max(np.abs(b))


def test_input_delay_gradient_is_the_cost_slope_and_no_compiler_gives_the_same(monkeypatch):
    """The input delay's direction carried by the compiled pass: J'e against central differences
    of the cost in tau_w and tau_F_c (through a derived, filtered and delayed chain); without a
    compiler the same functions run interpreted, same numbers."""
    from qcar_id.fit import extkernel

    model = "friction=unsprung,delay=w,delay=F_c,delay=a_s"
    rec = _imported(model, seed=4, duration=0.8)
    rec.channels["F_c"] = 50.0 * np.sin(2 * np.pi * 3.0 * np.arange(rec.n) / rec.sample_rate_hz)
    prob, X = _chain_problem(rec, model)
    cost, g, H = prob.evaluate(X)
    names = ModelStructure.from_spec(model, START, {}).param_names()
    for n in ("tau_w", "tau_F_c", "tau_a_s"):
        i = 7 + [m for m in names if m != "v_eps"].index(n)
        h = 1e-4
        Xp, Xm = X.copy(), X.copy()
        Xp[i] += h
        Xm[i] -= h
        fd = (prob.evaluate(Xp)[0] - prob.evaluate(Xm)[0]) / (2 * h)
        assert 2 * g[i] == pytest.approx(fd, rel=1e-6), n
        assert abs(g[i]) > 1e-6 * cost  # the delay moves the cost here (can fail)
    monkeypatch.setenv("QCAR_ID_NO_COMPILE", "1")
    monkeypatch.setattr(extkernel, "_OFOLDS", {})
    slow, _ = _chain_problem(rec, model)
    assert slow.compile_status == "interpreted"
    c2, g2, H2 = slow.evaluate(X)
    assert c2 == pytest.approx(cost, rel=1e-12)
    assert np.max(np.abs(g2 - g)) < 1e-10 * np.max(np.abs(g))
    assert np.max(np.abs(H2 - H)) < 1e-10 * np.max(np.abs(H))


# --- long records: the chain in blocks of columns, the stage inputs in blocks of samples ------

def test_blocked_chain_evaluation_equals_one_block():
    """The sensitivities through a derived, filtered and delayed chain in blocks of 1 and 5
    columns give the cost, J'e, J'J and the channels of one block to 1e-12 (offsets on)."""
    model = "friction=unsprung,friction=suspension,delay=a_s"
    rec = _imported(model, seed=5, duration=0.8)
    whole, X = _chain_problem(rec, model, block=10**9)
    want = whole.evaluate(X, keep=True)
    assert abs(want[1][9]) > 1e-6 * want[0]  # the delay moves the cost here (can fail)
    for block in (1, 5):
        got = _chain_problem(rec, model, block=block)[0].evaluate(X, keep=True)
        assert got[0] == pytest.approx(want[0], rel=1e-12)
        for a, b in zip(got[1:3], want[1:3], strict=True):
            assert np.max(np.abs(a - b)) <= 1e-12 * np.max(np.abs(b))
        for a, b in zip(got[3], want[3], strict=True):
            assert np.max(np.abs(a - b)) <= 1e-12 * np.max(np.abs(b))


def test_blocked_evaluation_holds_one_channels_jacobian():
    """What one evaluation allocates beyond the problem's buffers (tracemalloc traces numpy's
    arrays): with blocks of one column, under the two channels' sensitivities (N x 2 x nS
    numbers, what the evaluation through the whole chain at once held, with the operations'
    copies of them on top)."""
    import tracemalloc

    model = "friction=unsprung,friction=suspension,delay=a_s"
    rec = _imported(model, seed=6, duration=8.0)
    prob, X = _chain_problem(rec, model, block=1)
    prob.evaluate(X)  # first-call allocations of CasADi's buffers are not the evaluation's
    tracemalloc.start()
    try:
        h0 = tracemalloc.get_traced_memory()[0]
        prob.evaluate(X)
        peak = tracemalloc.get_traced_memory()[1] - h0
    finally:
        tracemalloc.stop()
    nS = prob.kernel.kernels[0].nS
    assert peak < rec.n * 2 * nS * 8
