"""The linear fit through the measurement chain (qcar_id/fit/tdchain.py): the evaluator
against the plain time-domain kernel and finite differences, the fit on channels derived
and low-passed on import, the fit file's record of the chain."""

from __future__ import annotations

import json

import numpy as np
import pytest

from qcar_id.chain import MeasurementChain
from qcar_id.fit import FitOptions, fit_records, tdchain
from qcar_id.fit.core import prepare_inputs, record_chain
from qcar_id.fit.tdchain import ChainedTimeRecord
from qcar_id.fit.timedomain import TimeDomainRecord
from qcar_id.importers.filters import LOWPASS_METHOD, LOWPASS_ORDER, derivative, lowpass
from qcar_id.params import QuarterCarParams
from qcar_id.records import Record
from qcar_id.simulate import RandomSettings, SensorSettings, random_record

P = QuarterCarParams.preset("thesis")
LP = {"lowpass_order": LOWPASS_ORDER, "lowpass_method": LOWPASS_METHOD}
START = P.replace(**{n: getattr(P, n) * 1.1 for n in ("k_s", "k_u", "b_s")})


def encoder_record(seed=3, duration=20.0, fs=500.0, fc=12.0, noise=0.0, name="enc"):
    """a_s, a_u as qcar-id import derives them from encoder positions: low-passed at ``fc``,
    then the second derivative; the positions themselves kept raw."""
    rec = random_record(P, RandomSettings(duration_s=duration, fs=fs, seed=seed),
                        SensorSettings(), positions=True)
    rng = np.random.default_rng(seed)
    ch = {c: rec[c] for c in ("w", "w_dot")}
    for c in ("x_s", "x_u"):
        ch[c] = rec[c] + noise * rng.standard_normal(rec.n)
    ch["a_s"] = derivative(lowpass(ch["x_s"], fc, fs=fs), 2, fs=fs)
    ch["a_u"] = derivative(lowpass(ch["x_u"], fc, fs=fs), 2, fs=fs)
    attrs = {c: {"derived_from": "x" + c[1:], "derivative_order": 2, "lowpass_hz": fc, **LP}
             for c in ("a_s", "a_u")}
    return Record(ch, fs, name=name, channel_attrs=attrs)


def _parts(rec, channels, chain, detrend=True):
    opts = FitOptions(channels=channels)
    u, y, scale, ac, _ = prepare_inputs(rec, opts)
    offs = tuple(c for c in channels if c != "F_t") if detrend else ()
    return u, y, scale, ac, offs


@pytest.mark.parametrize("channels", [("a_s", "a_u"), ("a_s", "x_u", "F_t")])
def test_identity_chain_equals_the_plain_kernel(channels):
    rec = random_record(P, RandomSettings(duration_s=6, fs=500, seed=1),
                        SensorSettings(noise=0.02), positions=True)
    rec = Record(rec.channels, rec.sample_rate_hz, name="r",
                 channel_attrs={"F_t": {"ac_coupling_hz": 0.5}})
    u, y, scale, ac, offs = _parts(rec, channels, None)
    mask = np.ones(rec.n, bool)
    plain = TimeDomainRecord(u.copy(), y.copy(), scale, mask, 500.0, "hermite", channels, ac, offs)
    chained = ChainedTimeRecord(u.copy(), y.copy(), scale, mask, 500.0, "hermite", channels, ac, offs,
                                MeasurementChain.identity(channels, 500.0))
    rng = np.random.default_rng(0)
    V = np.concatenate([0.05 * rng.standard_normal(7), 0.3 * rng.standard_normal(plain.nv - 7)])
    c0, g0, H0 = plain.evaluate(V, P.as_array())
    c1, g1, H1 = chained.evaluate(V, P.as_array())
    assert c1 == pytest.approx(c0, rel=1e-10)
    np.testing.assert_allclose(g1, g0, rtol=1e-8, atol=1e-8 * np.abs(g0).max())
    np.testing.assert_allclose(H1, H0, rtol=1e-8, atol=1e-8 * np.abs(H0).max())
    np.testing.assert_allclose(chained.simulate(V, P.as_array()), plain.simulate(V, P.as_array()),
                               rtol=0, atol=1e-9 * np.abs(y).max())


def _chained(rec, channels=("a_s", "a_u")):
    u, y, scale, ac, offs = _parts(rec, channels, None)
    return ChainedTimeRecord(u, y, scale, np.ones(rec.n, bool), rec.sample_rate_hz, "hermite",
                             channels, ac, offs, record_chain(rec, channels))


def test_gradient_and_gauss_newton_are_those_of_the_chained_residuals():
    part = _chained(encoder_record(duration=6, noise=2e-6))
    pref = P.as_array()
    rng = np.random.default_rng(2)
    V = np.concatenate([0.05 * rng.standard_normal(7), 0.3 * rng.standard_normal(part.nv - 7)])
    c, g, H = part.evaluate(V, pref)

    def resid(V):
        return ((part.simulate(V, pref) - part.y) / part.scale).ravel()

    e = resid(V)
    assert c == pytest.approx(e @ e, rel=1e-12)
    J = np.empty((e.size, part.nv))
    for i in range(part.nv):
        h = 1e-6
        dV = np.zeros(part.nv)
        dV[i] = h
        J[:, i] = (resid(V + dV) - resid(V - dV)) / (2 * h)
    np.testing.assert_allclose(g, J.T @ e, rtol=1e-5, atol=1e-6 * np.abs(g).max())
    np.testing.assert_allclose(H, J.T @ J, rtol=1e-5, atol=1e-6 * np.abs(H).max())


def test_numpy_fallback_is_the_compiled_loop(monkeypatch):
    part = _chained(encoder_record(duration=2))
    V = np.linspace(-0.05, 0.05, part.nv)
    c, g, H = part.evaluate(V, P.as_array())
    monkeypatch.setattr(tdchain, "_lib", lambda *a: None)
    c2, g2, H2 = part.evaluate(V, P.as_array())
    assert c2 == pytest.approx(c, rel=1e-12)
    np.testing.assert_allclose(g2, g, rtol=1e-10, atol=1e-12 * np.abs(g).max())
    np.testing.assert_allclose(H2, H, rtol=1e-10, atol=1e-12 * np.abs(H).max())


def test_fit_through_the_chain_recovers_the_car_and_records_the_chain(tmp_path):
    rec = encoder_record(noise=1e-6)
    res = fit_records(rec, FitOptions(initial=START))
    assert res.success
    for k, v in P.ratios().items():
        assert res.ratios[k] == pytest.approx(v, rel=2e-3), k
    assert any("derived from x_s (derivative 2) and low-pass filtered at 12 Hz" in n for n in res.notes)
    chain = res.provenance["chain"][0]
    assert [c["source"] for c in chain["channels"]] == ["x_s", "x_u"]
    assert MeasurementChain.from_dict(json.loads(json.dumps(chain))) == record_chain(rec, ("a_s", "a_u"))
    # taken as raw model outputs, the same record is fitted visibly worse
    raw = Record(rec.channels, rec.sample_rate_hz, name="raw")
    res0 = fit_records(raw, FitOptions(initial=START))
    assert "chain" not in res0.provenance
    err0 = max(abs(res0.ratios[k] / v - 1) for k, v in P.ratios().items())
    err1 = max(abs(res.ratios[k] / v - 1) for k, v in P.ratios().items())
    assert err0 > 10 * err1
