"""The measurement chain (:mod:`qcar_id.chain`) against the import's own functions, scipy's
filters, finite differences and the closed-form response of a sine."""

from __future__ import annotations

import json

import numpy as np
import pytest
from _extops import delay_row
from scipy.signal import butter, freqz, sos2tf, sosfiltfilt

from qcar_id.chain import ChannelChain, MeasurementChain
from qcar_id.errors import RecordError
from qcar_id.importers.filters import LOWPASS_METHOD, LOWPASS_ORDER, derivative, lowpass
from qcar_id.records import Record

FS = 500.0
LP = {"lowpass_order": LOWPASS_ORDER, "lowpass_method": LOWPASS_METHOD}


def _signal(n=3000, seed=0, fs=FS):
    """A smooth random signal: a sum of sines below 60 Hz."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / fs
    f = rng.uniform(0.5, 60, 12)
    return sum(rng.normal() * np.sin(2 * np.pi * fi * t + rng.uniform(0, 6.3)) for fi in f)


def _record(attrs, n=3000, prov=None):
    ch = {c: _signal(n, seed=i) for i, c in enumerate(("w", "w_dot", "a_s", "a_u", "x_s", "x_u"))}
    at = {} if prov is None else {"provenance": json.dumps(prov)}
    return Record(ch, FS, name="rig", attrs=at, channel_attrs=attrs)


ATTRS = {"a_s": {"lowpass_hz": 25.0, **LP},
         "a_u": {"derived_from": "x_u", "derivative_order": 2, "lowpass_hz": 12.0, **LP},
         "x_s": {"lowpass_hz": 12.0, **LP}}


def test_from_record_reads_the_import_attributes():
    ch = MeasurementChain.from_record(_record(ATTRS), ("a_s", "a_u", "x_s", "x_u"), linear=True)
    assert ch.channels == (ChannelChain("a_s", "a_s", 25.0, 0, None),
                           ChannelChain("a_u", "x_u", 12.0, 2, None),
                           ChannelChain("x_s", "x_s", 12.0, 0, None),
                           ChannelChain("x_u", "x_u", None, 0, None))
    assert ch.sources == ("a_s", "x_u", "x_s") and not ch.is_identity
    assert MeasurementChain.from_record(_record({}), ("a_s", "x_u")).is_identity
    assert MeasurementChain.from_dict(json.loads(json.dumps(ch.to_dict()))) == ch


def test_apply_equals_the_import_on_the_same_signal():
    ch = MeasurementChain.from_record(_record(ATTRS), ("a_s", "a_u", "x_s", "x_u"), linear=True)
    Y = np.column_stack([_signal(seed=10 + i) for i in range(len(ch.sources))])
    Yc, Sc, dtau = ch.apply(Y)
    ys, xu, xs = Y.T
    assert Sc is None and dtau == {}
    np.testing.assert_allclose(Yc[:, 0], lowpass(ys, 25.0, fs=FS), rtol=0, atol=1e-12)
    np.testing.assert_allclose(Yc[:, 1], derivative(lowpass(xu, 12.0, fs=FS), 2, fs=FS),
                               rtol=0, atol=1e-9 * np.abs(Yc[:, 1]).max())
    np.testing.assert_allclose(Yc[:, 3], xu, rtol=0, atol=0)
    # independent of the import module: scipy's Butterworth forward and back, the stencil
    sos = butter(4, 12.0, output="sos", fs=FS)
    np.testing.assert_allclose(Yc[:, 2], sosfiltfilt(sos, xs), rtol=0, atol=1e-12)
    f = sosfiltfilt(sos, xu)
    d2 = (-f[4:] + 16 * f[3:-1] - 30 * f[2:-2] + 16 * f[1:-3] - f[:-4]) * FS**2 / 12
    np.testing.assert_allclose(Yc[2:-2, 1], d2, rtol=1e-10, atol=1e-9 * np.abs(d2).max())


def test_sensitivities_are_central_differences_of_apply():
    ch = MeasurementChain((FS), (ChannelChain("a_s", "a_s", 25.0, 0, None),
                                 ChannelChain("a_u", "x_u", 12.0, 2, None),
                                 ChannelChain("x_s", "x_s", None, 1, "tau_x_s")), delay_samples=4)
    t = np.arange(2000) / FS

    def outputs(th):
        a, b, c = th
        return np.column_stack([a * np.sin(2 * np.pi * b * t), np.exp(-c * t) * np.cos(7 * t),
                                a * b * np.sin(3 * t)])

    def sens(th):
        a, b, c = th
        S = np.zeros((t.size, 3, 3))
        S[:, 0, 0] = np.sin(2 * np.pi * b * t)
        S[:, 0, 1] = a * 2 * np.pi * t * np.cos(2 * np.pi * b * t)
        S[:, 1, 2] = -t * np.exp(-c * t) * np.cos(7 * t)
        S[:, 2, 0] = b * np.sin(3 * t)
        S[:, 2, 1] = a * np.sin(3 * t)
        return S

    th = np.array([1.3, 2.1, 0.7])
    tau = {"tau_x_s": 0.0047}
    _, Sc, dtau = ch.apply(outputs(th), sens(th), tau=tau)
    for k in range(3):
        # a step large enough that a second derivative of the rounding stays small
        h = 1e-4 * np.eye(3)[k]
        fd = (ch.apply(outputs(th + h), tau=tau)[0] - ch.apply(outputs(th - h), tau=tau)[0]) / 2e-4
        np.testing.assert_allclose(Sc[:, :, k], fd, rtol=0, atol=1e-6 * np.abs(fd).max() + 1e-9)
    ht = 1e-7
    fd = (ch.apply(outputs(th), tau={"tau_x_s": tau["tau_x_s"] + ht})[0]
          - ch.apply(outputs(th), tau={"tau_x_s": tau["tau_x_s"] - ht})[0]) / (2 * ht)
    np.testing.assert_allclose(dtau["tau_x_s"], fd, rtol=0, atol=1e-5 * np.abs(fd).max())
    assert not dtau["tau_x_s"][:, :2].any()
    # a long record's sensitivities go through in blocks of columns: the same numbers
    for block in (1, 2):
        Yb, Sb, db = ch.apply(outputs(th), sens(th), tau=tau, block=block)
        np.testing.assert_allclose(Sb, Sc, rtol=0, atol=1e-12 * np.abs(Sc).max())
        np.testing.assert_allclose(db["tau_x_s"], dtau["tau_x_s"], rtol=0,
                                   atol=1e-12 * np.abs(dtau["tau_x_s"]).max())


@pytest.mark.parametrize("q", [0.0, 1.0, 2.37, 5.9])
def test_delay_is_delay_row_and_a_fractional_shift_of_a_sine(q):
    S = 6
    ch = MeasurementChain(FS, (ChannelChain("a_s", "a_s", None, 0, "tau_a_s"),), delay_samples=S)
    t = np.arange(4000) / FS
    f = 7.0
    y = np.sin(2 * np.pi * f * t)
    tau = q / FS
    Yc, _, dtau = ch.apply(y[:, None], tau={"tau_a_s": tau})
    np.testing.assert_allclose(Yc[:, 0], delay_row(y[None, :], q, S, t.size), rtol=0, atol=1e-13)
    inner = slice(S + 3, -3)
    np.testing.assert_allclose(Yc[inner, 0], np.sin(2 * np.pi * f * (t[inner] - tau)), rtol=0, atol=1e-9)
    np.testing.assert_allclose(dtau["tau_a_s"][inner, 0],
                               -2 * np.pi * f * np.cos(2 * np.pi * f * (t[inner] - tau)),
                               rtol=0, atol=1e-6 * 2 * np.pi * f)


@pytest.mark.parametrize("f", [1.0, 9.0, 12.0, 30.0])
def test_frequency_response_is_freqz_squared_and_the_stencil_on_a_steady_sine(f):
    chans = (ChannelChain("x_s", "x_s", 12.0, 0, None), ChannelChain("a_s", "x_s", None, 2, None),
             ChannelChain("v_s", "x_s", 12.0, 1, None),
             ChannelChain("a_u", "a_u", None, 0, "tau_a_u"))
    ch = MeasurementChain(FS, chans, delay_samples=4)
    tau = {"tau_a_u": 0.0063}
    H = ch.frequency_response([f], tau=tau)[:, 0]
    b, a = sos2tf(butter(4, 12.0, output="sos", fs=FS))
    _, hb = freqz(b, a, worN=[f], fs=FS)
    assert H[0] == pytest.approx(abs(hb[0]) ** 2, rel=1e-9, abs=1e-12)
    # a long sine: the steady-state amplitude and phase of each channel's output
    t = np.arange(40000) / FS
    x = np.sin(2 * np.pi * f * t)
    Yc, _, _ = ch.apply(np.column_stack([x, x]), tau=tau)
    inner = slice(5000, -5000)
    M = np.column_stack([np.sin(2 * np.pi * f * t[inner]), np.cos(2 * np.pi * f * t[inner])])
    for j in range(4):
        (s, c), *_ = np.linalg.lstsq(M, Yc[inner, j], rcond=None)
        # y = Re(H e^{j w t}) sin-part: |H| sin(wt + phi) = |H| (cos phi sin + sin phi cos)
        meas = s + 1j * c
        assert meas == pytest.approx(H[j], rel=1e-7, abs=1e-9 * max(1.0, abs(H[j]))), j


def test_refusals_name_record_channel_and_value():
    odd = _record({"a_s": {"lowpass_hz": 25.0, "lowpass_method": "moving average"}})
    with pytest.raises(RecordError, match="rig: channel a_s was low-pass filtered at 25 Hz by a "
                                          "filter the record does not describe.*moving average"):
        MeasurementChain.from_record(odd, ("a_s",), linear=True)
    vel = _record({"a_s": {"derived_from": "v_s", "derivative_order": 1}})
    with pytest.raises(RecordError, match="rig: channel a_s was derived on import from 'v_s'"):
        MeasurementChain.from_record(vel, ("a_s",), linear=True)
    assert MeasurementChain.from_record(vel, ("a_s",)).channels[0].source == "v_s"
    filt_in = _record({"w": {"lowpass_hz": 12.0, **LP}})
    with pytest.raises(RecordError, match="rig: input w was low-pass filtered at 12 Hz"):
        MeasurementChain.from_record(filt_in, ("a_s",))


def test_linear_inputs_filtered_at_the_outputs_corner_carry_the_filter():
    same = {c: {"lowpass_hz": 12.0, **LP} for c in ("w", "w_dot", "a_s")}
    same["a_u"] = {"derived_from": "x_u", "derivative_order": 2, "lowpass_hz": 12.0, **LP}
    ch = MeasurementChain.from_record(_record(same), ("a_s", "a_u"), linear=True)
    assert ch.channels == (ChannelChain("a_s", "a_s"), ChannelChain("a_u", "x_u", None, 2))
    assert any("carries the same filter" in n for n in ch.notes)
    other = {**same, "a_s": {"lowpass_hz": 20.0, **LP}}
    ch = MeasurementChain.from_record(_record(other), ("a_s",), linear=True)
    assert ch.channels[0].lowpass_hz == 20.0 and any("inputs' filter" in w for w in ch.warnings)


def test_anti_alias_is_a_warning_of_the_extended_rules():
    prov = {"channels": {"a_s": {"anti_alias_hz": 40.0}}}
    ch = MeasurementChain.from_record(_record({}, prov=prov), ("a_s",))
    assert any("a_s was low-pass filtered at 40 Hz when resampled" in w for w in ch.warnings)


def test_short_record_is_a_record_error():
    ch = MeasurementChain(FS, (ChannelChain("a_s", "a_s", 25.0, 0, None),), label="tiny")
    with pytest.raises(RecordError, match="tiny: channel a_s: 10 samples are too few to low-pass"):
        ch.apply(np.zeros((10, 1)))


def test_delays_of_output_channels_only():
    rec = _record(ATTRS)
    ch = MeasurementChain.from_record(rec, ("a_s", "x_u"), delays=("a_s", "tau_w"), delay_samples=4)
    assert [c.delay for c in ch.channels] == ["tau_a_s", None] and ch.delay_samples == 4
    assert ch.delays == ("tau_a_s",) and not ch.is_identity
    assert MeasurementChain.from_record(rec, ("x_u",), delays=("w",), delay_samples=4).delay_samples == 0
