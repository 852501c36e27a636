"""The linear fit through the measurement chain (qcar_id/fit/tdchain.py): the evaluator
against the plain time-domain kernel and finite differences, the fit on channels derived
and low-passed on import, the fit file's record of the chain."""

from __future__ import annotations

import json

import numpy as np
import pytest

from qcar_id.chain import MeasurementChain
from qcar_id.fit import FitOptions, fit_records, tdchain
from qcar_id.fit.inputs import prepare_inputs, record_chain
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
    chained = TimeDomainRecord(u.copy(), y.copy(), scale, mask, 500.0, "hermite", channels, ac, offs,
                               MeasurementChain.identity(channels, 500.0), through_chain=True)
    assert chained.chained and not plain.chained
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
    return TimeDomainRecord(u, y, scale, np.ones(rec.n, bool), rec.sample_rate_hz, "hermite",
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


def lowpassed_record(fc=25.0, seed=3, duration=30.0):
    """Accelerometers low-passed on import at ``fc`` (attributes as qcar-id import writes)."""
    rec = random_record(P, RandomSettings(duration_s=duration, fs=500, seed=seed), SensorSettings())
    ch = {c: rec[c] for c in ("w", "w_dot")}
    for c in ("a_s", "a_u"):
        ch[c] = lowpass(rec[c], fc, fs=500.0)
    return Record(ch, 500.0, name="lp", channel_attrs={c: {"lowpass_hz": fc, **LP} for c in ("a_s", "a_u")})


@pytest.mark.parametrize("kw", [{}, {"welch_above_s": 10.0, "welch_segment_s": 10.0}],
                         ids=["dft", "welch"])
def test_frequency_and_time_domain_agree_through_a_declared_low_pass(kw):
    rec = lowpassed_record()
    td = fit_records(rec, FitOptions(initial=START))
    fd = fit_records(rec, FitOptions(initial=START, domain="frequency", **kw))
    assert td.success and fd.success
    assert fd.provenance["chain"][0]["channels"][0]["lowpass_hz"] == 25.0
    for k, v in P.ratios().items():
        assert td.ratios[k] == pytest.approx(v, rel=2e-4), k
        assert fd.ratios[k] == pytest.approx(td.ratios[k], rel=5e-3), k
    # the same spectra taken as the raw model output: the wheel's damping comes out wrong
    raw = fit_records(Record(rec.channels, 500.0, name="raw"),
                      FitOptions(initial=START, domain="frequency", **kw))
    err = abs(raw.ratios["b_u/m_s"] / P.ratios()["b_u/m_s"] - 1)
    assert err > 5 * abs(fd.ratios["b_u/m_s"] / P.ratios()["b_u/m_s"] - 1)


@pytest.mark.parametrize(("channels", "detrend", "domain"),
                         [(("a_s", "a_u"), False, "time"), (("a_s", "a_u", "x_u"), True, "time"),
                          (("a_s", "a_u"), False, "frequency")])
def test_validate_on_the_training_record_is_the_fit_in_sample(channels, detrend, domain):
    from qcar_id.fit.validate import validate_records

    rec = encoder_record(noise=3e-6)
    res = fit_records(rec, FitOptions(initial=START, channels=channels, detrend=detrend,
                                      domain=domain, tol=1e-12))
    assert res.success
    v = validate_records(json.loads(res.to_json()), rec)
    assert tuple(v.settings["channels"]) == channels
    for q in res.quality:
        got = v.records[0]["channels"][q["channel"]]["percent"]
        assert got == pytest.approx(q["percent"], rel=1e-6), q["channel"]
    assert any("same operation" in n for n in v.notes)


def test_validate_scores_through_the_chain_not_the_raw_output():
    from qcar_id.fit.validate import validate_records

    rec = encoder_record(fc=8.0)
    v = validate_records(P, rec)
    # the true car through the import's own operations: only the ends' rounding remains
    assert max(c["percent"] for c in v.records[0]["channels"].values()) < 0.05
    v0 = validate_records(P, Record(rec.channels, rec.sample_rate_hz, name="raw"))
    assert min(c["percent"] for c in v0.records[0]["channels"].values()) > 10


def test_compare_models_goes_through_the_same_chain():
    from qcar_id.fit.compare import compare_fits, compare_structures

    train, held = encoder_record(seed=3, noise=3e-6), encoder_record(seed=4, noise=3e-6, name="held")
    cmp = compare_structures(train, "linear", FitOptions(initial=START))
    row = cmp.rows[0]
    for c in ("a_s", "a_u"):  # scored on the training record: the fit's own figure
        assert row["heldout"][c] == pytest.approx(row["training"][c], rel=1e-6)
    fit = cmp.fits["linear"]
    side = compare_fits([fit, P], held, names=["fit", "true"])
    from qcar_id.fit.validate import validate_records

    v = validate_records(P, held)
    true_row = next(r for r in side.rows if r["name"] == "true")
    assert true_row["heldout"]["a_u"] == pytest.approx(v.records[0]["channels"]["a_u"]["percent"],
                                                       rel=1e-12)
    fit_row = next(r for r in side.rows if r["name"] == "fit")
    for c in ("a_s", "a_u"):  # the fitted car is as good as the true one through the chain
        assert fit_row["heldout"][c] < 1.1 * true_row["heldout"][c]


def test_a_chain_the_fit_cannot_apply_is_one_line_exit_3(tmp_path):
    from typer.testing import CliRunner

    from qcar_id.cli import app
    from qcar_id.records import write_records

    rec = encoder_record(duration=4)
    odd = Record(rec.channels, rec.sample_rate_hz, name="odd",
                 channel_attrs={**rec.channel_attrs, "a_s": {"lowpass_hz": 12.0,
                                                             "lowpass_method": "RC, first order"}})
    path = tmp_path / "odd.h5"
    write_records(path, odd)
    for args in (["validate", "thesis", str(path)], ["fit", str(path)]):
        r = CliRunner().invoke(app, args)
        assert r.exit_code == 3, r.output
        err = r.stderr if hasattr(r, "stderr") else r.output
        lines = [ln for ln in err.splitlines() if ln.strip()]
        assert len(lines) == 1 and "odd.h5: channel a_s was low-pass filtered at 12 Hz by a filter" in lines[0]
        assert "'RC, first order'" in lines[0]
