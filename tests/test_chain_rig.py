"""A synthetic encoder rig, end to end: an independent simulator (``solve_ivp`` of the quarter-car
equations of docs/model.md, written out here), encoder positions sampled at 1 kHz and quantised
to 1 um, a CSV file and a TOML map imported with ``qcar-id import`` (``a_s``, ``a_u`` derived
from the encoders and low-passed, ``w`` raw, ``w_dot`` derived), then the linear fit through
the record's measurement chain and ``validate`` on a second record."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from typer.testing import CliRunner

from qcar_id.cli import app
from qcar_id.fit import FitOptions, fit_records
from qcar_id.fit.validate import validate_records
from qcar_id.params import QuarterCarParams
from qcar_id.records import read_record

P = QuarterCarParams.preset("thesis")
FS = 1000.0
Q = 1e-6  # encoder resolution, m
FC = 40.0  # the import's low-pass of the derived accelerations, Hz
MAP = f"""
[time]
column = "time_s"

[channels.w]
column = "pan_mm"
units = "mm"

[channels.w_dot]
derive = "w"

[channels.x_s]
column = "body_mm"
units = "mm"

[channels.x_u]
column = "wheel_mm"
units = "mm"

[channels.a_s]
derive = "x_s"
lowpass_hz = {FC}

[channels.a_u]
derive = "x_u"
lowpass_hz = {FC}
"""


def rig_run(seed: int, duration: float = 12.0):
    """Positions (m) of the true car driven by a multisine road ``w`` (0.5-30 Hz), from rest."""
    rng = np.random.default_rng(seed)
    f = np.geomspace(0.5, 30.0, 24)
    amp = 1.2e-3 / np.sqrt(f.size) * (f[0] / f) ** 0.5  # m: more travel at low frequency
    ph = rng.uniform(0, 2 * np.pi, f.size)
    om = 2 * np.pi * f
    ramp_s = 1.0  # a smooth start: w and its rate are zero at t = 0

    def road(t):
        s = np.sin(om * t + ph) - np.sin(ph) - om * t * np.cos(ph) * np.exp(-t / ramp_s)
        ds = om * np.cos(om * t + ph) - om * np.cos(ph) * np.exp(-t / ramp_s) * (1 - t / ramp_s)
        return float(amp @ s), float(amp @ ds)

    ms, mu, ks, ku, bs, bu, bsf = P.as_array()

    def rhs(t, x):  # docs/model.md, "Equations of motion"
        xs, vs, xu, vu = x
        w, wd = road(t)
        Fs = ks * (xu - xs) + bs * (vu - vs)
        Ft = ku * (w - xu) + bu * (wd - vu)
        return [vs, (Fs - bsf * vs) / ms, vu, (Ft - Fs) / mu]

    t = np.arange(int(duration * FS)) / FS
    sol = solve_ivp(rhs, (0.0, t[-1]), [0.0, 0.0, 0.0, 0.0], method="DOP853", t_eval=t,
                    rtol=1e-10, atol=1e-13, max_step=2e-3)
    assert sol.success
    w = np.array([road(ti)[0] for ti in t])
    quant = lambda x: np.round(x / Q) * Q  # noqa: E731 - the encoders' counts
    return t, quant(w), quant(sol.y[0]), quant(sol.y[2])


def _imported(tmp_path, seed, name):
    t, w, xs, xu = rig_run(seed)
    csv = tmp_path / f"{name}.csv"
    rows = np.column_stack([t, w * 1e3, xs * 1e3, xu * 1e3])
    np.savetxt(csv, rows, delimiter=",", header="time_s,pan_mm,body_mm,wheel_mm", comments="",
               fmt=["%.3f", "%.3f", "%.3f", "%.3f"])
    (tmp_path / "rig.toml").write_text(MAP)
    out = tmp_path / f"{name}.h5"
    r = CliRunner().invoke(app, ["import", str(csv), "-o", str(out), "--config", str(tmp_path / "rig.toml")])
    assert r.exit_code == 0, r.output
    return read_record(out)


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("rig")
    return _imported(tmp, 1, "train"), _imported(tmp, 2, "held")


def test_the_import_declares_the_chain(rig):
    train, _ = rig
    a = train.channel_attrs
    assert a["a_s"]["derived_from"] == "x_s" and a["a_s"]["derivative_order"] == 2
    assert a["a_u"]["lowpass_hz"] == FC and "lowpass_hz" not in a.get("w", {})


@pytest.mark.slow
def test_linear_fit_through_the_chain_recovers_the_rig(rig):
    train, held = rig
    start = P.replace(**{n: getattr(P, n) * 1.1 for n in ("m_u", "k_s", "k_u", "b_s", "b_u")})
    res = fit_records(train, FitOptions(initial=start))
    assert res.success
    assert res.provenance["chain"][0]["channels"][0]["source"] == "x_s"
    for k, v in P.ratios().items():
        assert res.ratios[k] == pytest.approx(v, rel=2e-3), k
    # held out: within 1.1x of the true car's own error through the same chain
    mine = validate_records(json.loads(res.to_json()), held)
    true = validate_records(P, held)
    for c in ("a_s", "a_u"):
        e_fit = mine.records[0]["channels"][c]["percent"]
        e_true = true.records[0]["channels"][c]["percent"]
        assert e_fit <= 1.1 * e_true, (c, e_fit, e_true)
