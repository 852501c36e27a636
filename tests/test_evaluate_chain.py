"""``evaluate`` through the record's measurement chain (issue 23, Eq. 5.1 of the thesis).

The record is an encoder rig made here by an independent simulator: the linear quarter car
integrated by ``scipy.integrate.solve_ivp`` from a hand-written right-hand side, driven by a
sum of sines; the road encoder's ``w`` quantised to 1 um, low-passed at 12 Hz and ``w_dot``
derived from it as ``qcar-id import`` does (``importers.filters``), the load cell's ``F_t``
low-passed at 12 Hz; the accelerometers (the estimators' inputs) exact.  The scores of the
true car's estimates through the chain are checked against Eq. 5.1 computed here with
``scipy.signal.butter``/``sosfiltfilt`` and a hand-written five-point stencil.
"""

from __future__ import annotations

import functools
import json

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.signal import butter, sosfiltfilt
from typer.testing import CliRunner

from qcar_id.cli import app
from qcar_id.errors import RecordError
from qcar_id.evaluation import evaluate_record
from qcar_id.evaluation.run import evaluate_records, run_evaluate
from qcar_id.evaluation.scoring import estimate_chain
from qcar_id.importers.filters import LOWPASS_METHOD, LOWPASS_ORDER, derivative, lowpass
from qcar_id.params import QuarterCarParams
from qcar_id.records import Record, write_records

P = QuarterCarParams.preset("thesis")
FS = 1000.0
FC = 12.0
QUANTUM = 1e-6
runner = CliRunner()


def _road(seed=5, rms=1e-3, band=(0.5, 30.0), n=80):
    rng = np.random.default_rng(seed)
    f = np.exp(rng.uniform(np.log(band[0]), np.log(band[1]), n))
    ph = rng.uniform(0, 2 * np.pi, n)
    om = 2 * np.pi * f
    a = np.full(n, rms * np.sqrt(2.0 / n))
    return (lambda t: np.sum(a * np.sin(om * np.asarray(t, float)[..., None] + ph), axis=-1),
            lambda t: np.sum(a * om * np.cos(om * np.asarray(t, float)[..., None] + ph), axis=-1))


@functools.lru_cache(maxsize=2)
def encoder_record(duration_s: float = 20.0) -> Record:
    ms, mu, ks, ku, bs, bu, bsf = (getattr(P, k) for k in ("m_s", "m_u", "k_s", "k_u", "b_s",
                                                           "b_u", "b_sf"))
    w, wd = _road()

    def f(t, x):
        xs, vs, xu, vu = x
        Fs = ks * (xu - xs) + bs * (vu - vs)
        Ft = ku * (w(t) - xu) + bu * (wd(t) - vu)
        return [vs, (Fs - bsf * vs) / ms, vu, (-Fs + Ft) / mu]

    t = np.arange(int(duration_s * FS)) / FS
    w0 = float(w(0.0))
    sol = solve_ivp(f, (0, t[-1]), [w0, 0, w0, 0], t_eval=t, method="LSODA", rtol=1e-10,
                    atol=1e-13, max_step=0.5 / FS)
    assert sol.success
    xs, vs, xu, vu = sol.y
    acc = np.array([f(tt, xx) for tt, xx in zip(t, sol.y.T, strict=True)]).T
    wt, wdt = w(t), wd(t)
    Ft = ku * (wt - xu) + bu * (wdt - vu)
    w_enc = np.round(wt / QUANTUM) * QUANTUM
    lp = {"lowpass_hz": FC, "lowpass_order": LOWPASS_ORDER, "lowpass_method": LOWPASS_METHOD}
    ch = {"a_s": acc[1], "a_u": acc[3], "w": lowpass(w_enc, FC, fs=FS),
          "w_dot": derivative(lowpass(w_enc, FC, fs=FS), 1, fs=FS), "F_t": lowpass(Ft, FC, fs=FS)}
    attrs = {"w": dict(lp), "w_dot": {**lp, "derived_from": "w", "derivative_order": 1},
             "F_t": dict(lp)}
    return Record(ch, FS, name="encoder_rig", channel_attrs=attrs)


def _five_point(x, dt):
    """First derivative: five-point central differences inside, np.gradient's second-order
    one-sided differences on the two samples at each end."""
    y = np.gradient(x, dt, edge_order=2)
    y[2:-2] = (x[:-4] - 8 * x[1:-3] + 8 * x[3:-1] - x[4:]) / (12 * dt)
    return y


def _eq51(e, m, k0):
    return 10 * np.log10(np.sum((e[k0:] - m[k0:]) ** 2) / np.sum(m[k0:] ** 2))


def test_scores_through_the_chain_match_a_hand_computation_and_improve():
    rec = encoder_record()
    res = evaluate_record(rec, P)
    raw = evaluate_record(rec, P, chain=False)
    k0 = int(round(res.skip_s * FS))
    sos = butter(4, FC, btype="low", output="sos", fs=FS)
    hand = {"w": sosfiltfilt(sos, res.estimates["w"]),
            "w_dot": _five_point(sosfiltfilt(sos, res.estimates["w"]), 1 / FS),
            "F_t": sosfiltfilt(sos, res.estimates["F_t"])}
    for k, e in hand.items():
        assert res.compared[k] == pytest.approx(e, abs=1e-9 * np.abs(e).max())
        assert res.metrics[k]["db"] == pytest.approx(_eq51(e, rec[k], k0), abs=1e-9)
        # the raw estimate against the same reference: what the import did counted as error
        assert raw.metrics[k]["db"] == pytest.approx(_eq51(res.estimates[k], rec[k], k0),
                                                     abs=1e-9)
    gain = {k: raw.metrics[k]["db"] - res.metrics[k]["db"] for k in hand}
    # measured here: w 2.9 dB, w_dot 22.7 dB, F_t 17.9 dB better through the chain (raw:
    # -1.5, +8.2, +2.0 dB; through it -4.4, -14.5, -15.9 dB)
    assert gain["w"] > 2 and gain["w_dot"] > 10 and gain["F_t"] > 5, gain
    assert "chain" not in raw.to_dict()
    doc = res.to_dict()
    assert doc["chain"]["w_dot"] == {"source": "w", "lowpass_hz": FC, "derivative_order": 1,
                                     "operations": "d/dt w, low-pass 12 Hz"}
    assert doc["chain"]["F_t"]["derivative_order"] == 0 and "F_d" not in doc["chain"]
    assert ("w_dot: the estimate derived and low-passed as the record's w_dot was "
            "(d/dt w, low-pass 12 Hz)") in res.notes
    assert "F_t: the estimate low-passed as the record's F_t was (low-pass 12 Hz)" in res.notes
    back = type(res).from_dict(json.loads(res.to_json()))
    assert back.to_dict()["chain"] == doc["chain"]


def test_compare_and_kalman_score_through_the_chain():
    rec = encoder_record()
    run = evaluate_records(rec, P, compare=True)
    sos = butter(4, FC, btype="low", output="sos", fs=FS)
    for name, r in run.result.results.items():
        e = _five_point(sosfiltfilt(sos, r.estimates["w"]), 1 / FS)
        k0 = int(round(r.skip_s * FS))
        assert r.metrics["w_dot"]["db"] == pytest.approx(_eq51(e, rec["w_dot"], k0), abs=1e-9), name
        assert r.to_dict()["chain"]["w_dot"]["source"] == "w"


def test_cli_json_says_it_and_stream_refuses(tmp_path, monkeypatch):
    rec = encoder_record(12.0)
    path = tmp_path / "enc.h5"
    write_records(path, rec)
    r = runner.invoke(app, ["evaluate", str(path), "--json"])
    assert r.exit_code == 0, r.output
    doc = json.loads(r.stdout)
    assert doc["chain"]["w"]["operations"] == "low-pass 12 Hz"
    direct = evaluate_record(rec, P)
    r = runner.invoke(app, ["evaluate", str(path), "--compare", "--json"])
    assert r.exit_code == 0, r.output
    both = json.loads(r.stdout)["estimators"]
    assert both["kalman"]["chain"] == both["open-loop"]["chain"] == doc["chain"]
    assert doc["metrics"]["w_dot"]["db"] == pytest.approx(direct.metrics["w_dot"]["db"], abs=1e-9)
    # a record read in chunks cannot go through zero-phase filters: refused when asked for,
    # evaluated whole when chosen automatically
    from qcar_id.errors import UsageError

    with pytest.raises(UsageError, match="stream.*zero-phase"):
        run_evaluate(path, stream=True)
    from qcar_id.evaluation.streamed import evaluate_stream
    from qcar_id.stream import open_record

    with pytest.raises(UsageError, match="read in chunks cannot.*w_dot: d/dt w, low-pass 12 Hz"):
        evaluate_stream(open_record(path, None), P)
    monkeypatch.setattr("qcar_id.evaluation.streamed.STREAM_ABOVE_S", 1.0)  # "long": 12 s
    whole = run_evaluate(path)
    assert whole.result.samples is None and "chain" in whole.to_dict()
    assert whole.result.metrics["w_dot"]["db"] == pytest.approx(doc["metrics"]["w_dot"]["db"],
                                                                abs=1e-12)


def test_a_filter_the_record_does_not_describe_is_refused(tmp_path):
    rec = encoder_record(12.0)
    bad = Record(dict(rec.channels), FS, name="bad",
                 channel_attrs={**rec.channel_attrs, "w": {"lowpass_hz": 12.0,
                                                           "lowpass_method": "moving average"}})
    with pytest.raises(RecordError, match="bad: channel w was low-pass filtered at 12 Hz"):
        evaluate_record(bad, P)
    write_records(tmp_path / "bad.h5", bad)
    r = runner.invoke(app, ["evaluate", str(tmp_path / "bad.h5")])
    assert r.exit_code == 3 and r.stderr.count("\n") == 1, r.output
    assert "channel w was low-pass filtered at 12 Hz by a filter the record does not describe" in r.stderr
    odd = Record(dict(rec.channels), FS, name="odd",
                 channel_attrs={"w_dot": {"derived_from": "x_s", "derivative_order": 1}})
    with pytest.raises(RecordError, match="odd: channel w_dot was derived on import from 'x_s'"):
        estimate_chain(odd)


def test_spline_reference_of_a_filtered_w_filters_the_w_dot_estimate():
    rec = encoder_record(12.0)
    chans = {k: v for k, v in rec.channels.items() if k != "w_dot"}
    no_wd = Record(chans, FS, name="no_wdot", channel_attrs={"w": rec.channel_attrs["w"]})
    cc = estimate_chain(no_wd)
    assert cc["w_dot"].source == "w_dot" and cc["w_dot"].lowpass_hz == FC
    res = evaluate_record(no_wd, P)
    sos = butter(4, FC, btype="low", output="sos", fs=FS)
    assert res.compared["w_dot"] == pytest.approx(sosfiltfilt(sos, res.estimates["w_dot"]),
                                                  abs=1e-12)
