"""fit --model: fitted delays, channels filtered or derived on import, v_eps freed, --plot and
--starts; the channel operations against scipy and closed forms."""

from __future__ import annotations

import json

import casadi as ca
import numpy as np
import pytest
from _extops import delay_row, derivative_matrix, sosfiltfilt_row
from scipy.signal import butter, sosfiltfilt
from typer.testing import CliRunner

from qcar_id.cli import app
from qcar_id.errors import RecordError
from qcar_id.fit import FitOptions
from qcar_id.fit.nonlinear import fit_extended
from qcar_id.importers.filters import LOWPASS_METHOD, LOWPASS_ORDER, derivative, lowpass
from qcar_id.params import QuarterCarParams
from qcar_id.records import Record, write_records
from qcar_id.simulate import RandomSettings, SensorSettings, random_record
from qcar_id.structure import ModelStructure

THESIS = QuarterCarParams.preset("thesis")
WEIGHT = (THESIS.m_s + THESIS.m_u) * 9.80665
MODEL = "friction=unsprung,friction=suspension"
TRUE = ModelStructure.from_spec(MODEL, THESIS, {"Ff_u": 0.01 * WEIGHT, "Ff_su": 0.005 * WEIGHT})
START = THESIS.replace(**{n: getattr(THESIS, n) * 1.05 for n in ("m_u", "k_s", "k_u", "b_s", "b_u", "b_sf")})


# --- the operations, against closed forms and scipy -------------------------------------------

@pytest.mark.parametrize("tau_samples", [0.4, 3.3, 7.9])
def test_fractional_delay_is_a_phase_of_minus_2_pi_f_tau(tau_samples):
    fs, f0, N = 1000.0, 8.0, 3000
    t = np.arange(N) / fs
    y = np.sin(2 * np.pi * f0 * t)
    Y = ca.MX.sym("Y", 1, N)
    q = ca.MX.sym("q")
    f = ca.Function("d", [Y, q], [delay_row(Y, q, 8, N)])
    yd = np.asarray(f(y, tau_samples)).ravel()
    k = slice(1000, 2875)  # 15 whole cycles, clear of the held ends
    e = np.exp(-2j * np.pi * f0 * t[k])
    phase = np.angle(np.sum(yd[k] * e) / np.sum(y[k] * e))
    assert phase == pytest.approx(-2 * np.pi * f0 * tau_samples / fs, abs=1e-9)
    assert np.max(np.abs(yd[k] - np.sin(2 * np.pi * f0 * (t[k] - tau_samples / fs)))) < 1e-10
    # smooth in tau: the derivative by CasADi equals a central difference
    g = ca.Function("g", [Y, q], [ca.jacobian(delay_row(Y, q, 8, N)[0, 1500], q)])
    h = 1e-6
    fd = (np.asarray(f(y, tau_samples + h)).ravel()[1500] - np.asarray(f(y, tau_samples - h)).ravel()[1500]) / (2 * h)
    assert float(g(y, tau_samples)) == pytest.approx(fd, rel=1e-6)


def test_channel_filter_and_derivative_equal_the_import():
    fs, N = 500.0, 800
    x = np.cumsum(np.random.default_rng(1).standard_normal(N))
    sos = butter(LOWPASS_ORDER, 20.0, output="sos", fs=fs)
    Y = ca.MX.sym("Y", 1, N)
    out = np.asarray(ca.Function("f", [Y], [sosfiltfilt_row(Y, sos, N)])(x)).ravel()
    assert np.max(np.abs(out - sosfiltfilt(sos, x))) < 1e-12 * np.max(np.abs(x))
    assert np.max(np.abs(out - lowpass(x, 20.0, fs=fs))) < 1e-12 * np.max(np.abs(x))
    # the derivative matrix against the closed-form derivative of a sine
    t = np.arange(N) / fs
    s = np.sin(2 * np.pi * 3 * t)
    for k, ref in ((1, 2 * np.pi * 3 * np.cos(2 * np.pi * 3 * t)), (2, -(2 * np.pi * 3) ** 2 * s)):
        d = np.asarray(ca.mtimes(derivative_matrix(N, k, fs), ca.DM(s))).ravel()
        assert np.max(np.abs(d[2:-2] - ref[2:-2])) < 1e-6 * np.max(np.abs(ref)), k
        # the ends too: the import's one-sided differences, whatever their error
        assert np.max(np.abs(d - derivative(s, k, fs=fs))) < 1e-12 * np.max(np.abs(ref)), k


# --- delays fitted ------------------------------------------------------------------------

@pytest.mark.slow
@pytest.mark.parametrize("channel", ["a_s", "w"])
def test_delay_recovered(channel):
    true = ModelStructure.from_spec(f"delay={channel}", THESIS, {f"tau_{channel}": 3e-3})
    rec = random_record(THESIS, RandomSettings(duration_s=4, fs=500, seed=3), SensorSettings(noise=0.005),
                        structure=true)
    r = fit_extended([rec], f"delay={channel}", FitOptions(initial=START, wide=True))
    assert r.success
    tau = r.structure.values[f"tau_{channel}"]
    assert tau == pytest.approx(3e-3, rel=0.02)
    se = r.std_errors[f"tau_{channel}"]
    assert 0 < se < 1e-4
    assert abs(tau - 3e-3) < 4 * se + 1e-6  # the interval holds the truth
    for k, v in THESIS.ratios().items():
        assert r.ratios[k] == pytest.approx(v, rel=5e-3), k
    q = {x["channel"]: x["percent"] for x in r.quality}
    lin = {x["channel"]: x["percent"] for x in r.linear.quality}
    assert q["a_s"] == pytest.approx(0.5, rel=0.15) and lin["a_s"] > 2 * q["a_s"]
    assert r.verdict["verdict"] == "good" and r.at_bound[f"tau_{channel}"] is None


# --- channels filtered or derived on import ---------------------------------------------------

def _imported(rec, drop_attrs=False):
    """A record as qcar-id import writes it: a_s low-passed at 25 Hz, a_u the second derivative
    of the encoder x_u low-passed at 40 Hz (channel attributes as build.py writes them)."""
    fs = rec.sample_rate_hz
    ch = {c: rec[c] for c in ("w", "w_dot", "x_u")}
    ch["a_s"] = lowpass(rec["a_s"], 25.0, fs=fs)
    ch["a_u"] = derivative(lowpass(rec["x_u"], 40.0, fs=fs), 2, fs=fs)
    lp = {"lowpass_order": LOWPASS_ORDER, "lowpass_method": LOWPASS_METHOD}
    attrs = {"a_s": {"lowpass_hz": 25.0, **lp},
             "a_u": {"derived_from": "x_u", "derivative_order": 2, "lowpass_hz": 40.0, **lp}}
    return Record(ch, fs, name="imported", channel_attrs={} if drop_attrs else attrs)


@pytest.fixture(scope="module")
def friction_record():
    return random_record(THESIS, RandomSettings(duration_s=8, fs=500, seed=11),
                         SensorSettings(noise=0.005, noise_channels=("a_s",)), positions=True,
                         structure=TRUE)


@pytest.mark.slow
def test_filtered_and_derived_channels_go_through_the_same_operation(friction_record):
    r = fit_extended([_imported(friction_record)], MODEL, FitOptions(initial=START, wide=True))
    assert r.success
    for n in ("Ff_u", "Ff_su"):
        assert r.structure.values[n] == pytest.approx(TRUE.values[n], rel=0.02), n
    assert any("same operation" in n for n in r.notes)
    # the same data taken as unfiltered: the fit is visibly off
    r0 = fit_extended([_imported(friction_record, drop_attrs=True)], MODEL,
                      FitOptions(initial=START, wide=True))
    e0 = max(abs(r0.structure.values[n] / TRUE.values[n] - 1) for n in ("Ff_u", "Ff_su"))
    e1 = max(abs(r.structure.values[n] / TRUE.values[n] - 1) for n in ("Ff_u", "Ff_su"))
    assert e0 > 3 * e1 and e0 > 0.03


def test_filtered_input_or_undescribed_filter_is_refused(friction_record):
    rec = _imported(friction_record)
    w = Record({**rec.channels, "w": lowpass(rec["w"], 30.0, fs=500.0)}, 500.0, name="lp",
               channel_attrs={**rec.channel_attrs, "w": {"lowpass_hz": 30.0}})
    with pytest.raises(RecordError, match="input w was low-pass filtered at 30 Hz.*re-import w"):
        fit_extended([w], MODEL, FitOptions(initial=START))
    odd = Record(rec.channels, 500.0, name="odd",
                 channel_attrs={**rec.channel_attrs, "a_s": {"lowpass_hz": 25.0}})
    with pytest.raises(RecordError, match="a_s was low-pass filtered at 25 Hz by a filter the record "
                                          "does not describe"):
        fit_extended([odd], MODEL, FitOptions(initial=START))


# --- v_eps, --plot, --starts, the verdict ---------------------------------------------------------

@pytest.mark.slow
def test_v_eps_freed_is_fitted():
    true = TRUE.replace_values(v_eps=4e-3)
    rec = random_record(THESIS, RandomSettings(duration_s=6, fs=500, seed=4), SensorSettings(noise=0.002),
                        structure=true)
    held = fit_extended([rec], MODEL, FitOptions(initial=START, wide=True))
    r = fit_extended([rec], MODEL, FitOptions(initial=START, wide=True), ext_free=("v_eps",))
    assert held.structure.values["v_eps"] == 1e-3 and held.std_errors.get("v_eps") is None
    assert r.success and r.std_errors["v_eps"] > 0
    assert r.structure.values["v_eps"] == pytest.approx(4e-3, rel=0.1)
    assert r.solver["cost"] < 0.5 * held.solver["cost"]


@pytest.mark.slow
def test_cli_model_with_plot_starts_and_verdict(tmp_path):
    path = tmp_path / "r.h5"
    write_records(path, random_record(THESIS, RandomSettings(duration_s=3, fs=500, seed=2),
                                      SensorSettings(noise=0.005), structure=TRUE))
    init = tmp_path / "init.json"
    init.write_text(START.to_json())
    png, out = tmp_path / "fit.png", tmp_path / "fit.json"
    res = CliRunner().invoke(app, ["fit", str(path), "--model", MODEL, "--initial", str(init), "--wide",
                                   "--starts", "2", "--plot", str(png), "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert png.stat().st_size > 1000 and "verdict: good" in res.output
    doc = json.loads(out.read_text())
    assert doc["quality"]["verdict"] == "good" and doc["quality"]["channels"]
    assert doc["solver"]["starts"] == 2 and set(doc["at_bound"]) >= {"Ff_u", "Ff_su", "k_s"}


def test_cli_delay_on_a_channel_the_record_lacks(tmp_path):
    rec = random_record(THESIS, RandomSettings(duration_s=2, fs=500, seed=2))
    path = tmp_path / "r.h5"
    write_records(path, Record({c: rec[c] for c in ("w", "w_dot", "a_s", "a_u")}, 500.0, name="r"))
    res = CliRunner().invoke(app, ["fit", str(path), "--model", "delay=F_d"])
    assert res.exit_code == 3, res.output
    assert "no F_d channel to delay" in res.output and "Traceback" not in res.output
