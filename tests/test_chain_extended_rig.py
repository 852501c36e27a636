"""A synthetic encoder rig with friction, made here by an independent simulator: the car's
equations with qcar_id's friction law (``F tanh(v / v_eps)``) written out and integrated by
``scipy.integrate.solve_ivp``; the road a sum of sines (exact ``w``), positions sampled at
1 kHz and quantised to 1 um as encoders give them; ``qcar-id import`` derives ``w_dot`` from
``w`` and ``a_s``, ``a_u`` from the positions, low-passed.  ``fit --model`` and ``validate``
through the measurement chain recover the friction levels and the ratios ``p / m_s``, and the
held-out error is that of the true model through the same chain."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from typer.testing import CliRunner

from qcar_id.cli import app
from qcar_id.fit import FitOptions
from qcar_id.fit.nonlinear import fit_extended
from qcar_id.fit.validate import validate_records
from qcar_id.params import QuarterCarParams
from qcar_id.records import read_records

P = QuarterCarParams.preset("thesis")
G = 9.80665
WEIGHT = (P.m_s + P.m_u) * G
MODEL = "friction=unsprung,friction=suspension"
FF_U, FF_SU, V_EPS = 0.01 * WEIGHT, 0.006 * WEIGHT, 1e-3
FS, Q = 1000.0, 1e-6  # encoder rate (Hz) and resolution (m)
LOWPASS_HZ = 30.0


def _road(seed, duration):
    """``w(t)``, ``w_dot(t)``: 60 sines 0.5..25 Hz, amplitude ~ 1/f, RMS 3 mm."""
    rng = np.random.default_rng(seed)
    f = np.geomspace(0.5, 25.0, 60)
    a = 1.0 / f
    ph = rng.uniform(0, 2 * np.pi, f.size)
    a *= 3e-3 / np.sqrt(0.5 * np.sum(a**2))
    om = 2 * np.pi * f

    def w(t):
        return np.sum(a[:, None] * np.sin(om[:, None] * np.atleast_1d(t) + ph[:, None]), axis=0)

    def wd(t):
        return np.sum(a[:, None] * om[:, None] * np.cos(om[:, None] * np.atleast_1d(t) + ph[:, None]), axis=0)

    return w, wd


def _simulate(seed, duration):
    """Encoder positions ``w, x_s, x_u`` (m) of the friction car, quantised to 1 um."""
    w, wd = _road(seed, duration)
    ms, mu, ks, ku, bs, bu, bsf = P.as_array()

    def f(t, z):
        xs, vs, xu, vu = z
        d, dd = xu - xs, vu - vs
        fsu = FF_SU * np.tanh(dd / V_EPS)
        Fs = ks * d + bs * dd
        Ft = ku * (w(t)[0] - xu) + bu * (wd(t)[0] - vu)
        return [vs, (Fs - bsf * vs + fsu) / ms,
                vu, (-Fs + Ft - FF_U * np.tanh(vu / V_EPS) - fsu) / mu]

    t = np.arange(int(duration * FS)) / FS
    sol = solve_ivp(f, (0, t[-1]), [w(0.0)[0], wd(0.0)[0], w(0.0)[0], wd(0.0)[0]], t_eval=t,
                    method="DOP853", rtol=1e-10, atol=1e-12, max_step=5e-4)
    assert sol.success
    quant = lambda x: np.round(x / Q) * Q  # noqa: E731
    return t, quant(w(t)), quant(sol.y[0]), quant(sol.y[2])


def _import(tmp, name, seed, duration):
    t, w, xs, xu = _simulate(seed, duration)
    csv = tmp / f"{name}.csv"
    np.savetxt(csv, np.column_stack([t, w, xs, xu]), delimiter=",", header="time_s,w_m,xs_m,xu_m",
               comments="", fmt="%.9g")
    out = tmp / f"{name}.h5"
    res = CliRunner().invoke(app, ["import", str(csv), "-o", str(out), "--map", "w=w_m",
                                   "--map", "x_s=xs_m", "--map", "x_u=xu_m", "--unit", "w=m",
                                   "--unit", "x_s=m", "--unit", "x_u=m",
                                   "--derive", "w_dot=w", "--derive", "a_s=x_s", "--derive", "a_u=x_u",
                                   "--lowpass", f"a_s={LOWPASS_HZ}", "--lowpass", f"a_u={LOWPASS_HZ}"])
    assert res.exit_code == 0, res.output
    return read_records(out)[0]


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("rig")
    train = [_import(tmp, f"run{s}", s, 8.0) for s in (1, 2)]
    held = _import(tmp, "test1", 7, 8.0)
    return train, held


def test_the_chain_read_from_the_import_repeats_the_import(tmp_path):
    # quick: one second of the rig, imported; the record's chain applied to its own encoder
    # position x_s gives the imported a_s (the import's filter and derivative, one definition)
    from qcar_id.chain import MeasurementChain

    rec = _import(tmp_path, "short", 3, 1.0)
    chain = MeasurementChain.from_record(rec, ("a_s", "a_u"))
    got = {c.channel: (c.source, c.derivative_order, c.lowpass_hz) for c in chain.channels}
    assert got == {"a_s": ("x_s", 2, LOWPASS_HZ), "a_u": ("x_u", 2, LOWPASS_HZ)}
    Y = np.column_stack([rec[s] for s in chain.sources])
    Yc, _, _ = chain.apply(Y)
    for j, c in enumerate(("a_s", "a_u")):
        peak = float(np.max(np.abs(rec[c])))
        assert np.max(np.abs(Yc[:, j] - rec[c])) <= 1e-9 * peak, c


@pytest.mark.slow
def test_fit_and_validate_recover_the_friction_car_through_the_chain(rig):
    train, held = rig
    assert train[0].channel_attrs["a_s"]["derived_from"] == "x_s"
    assert train[0].channel_attrs["a_u"]["lowpass_hz"] == LOWPASS_HZ
    r = fit_extended(train, MODEL, FitOptions(initial=P.replace(k_s=1.05 * P.k_s, b_s=0.95 * P.b_s,
                                                                b_sf=1.05 * P.b_sf), wide=True))
    assert r.success, r.status
    assert r.structure.values["Ff_u"] == pytest.approx(FF_U, rel=0.02)
    assert r.structure.values["Ff_su"] == pytest.approx(FF_SU, rel=0.02)
    for k, v in P.ratios().items():
        assert r.ratios[k] == pytest.approx(v, rel=2e-3), k
    # held out: the fitted model's error within 1.1x of the true model's, both through the chain
    true_doc = {**json.loads(P.to_json()),
                "model": {"extensions": MODEL.split(","),
                          "parameters": {"Ff_u": FF_U, "Ff_su": FF_SU, "v_eps": V_EPS}}}
    got = validate_records(r.to_dict(), [held])
    ref = validate_records(true_doc, [held], channels=("a_s", "a_u"), offsets=False)
    for c in ("a_s", "a_u"):
        e_fit = got.records[0]["channels"][c]["percent"]
        e_true = ref.records[0]["channels"][c]["percent"]
        assert e_fit <= 1.1 * e_true, (c, e_fit, e_true)
