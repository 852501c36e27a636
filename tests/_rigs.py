"""Synthetic encoder rigs for the structure search, made by an independent simulator: the
car's equations written out here (friction ``F tanh(v / v_eps)`` on any mass, an inerter,
an actuator lag as a fifth state ``F_a' = (g F_c - F_a) / tau``, a Dahl bristle force per
place as one more state ``F' = sigma (v - |v| F / Fh)`` with ``sigma = Fh / xh``, from 0)
and integrated by
``scipy.integrate.solve_ivp``; road and command sums of sines (exact), positions sampled at
:data:`FS` and quantised to 1 um, the command logged; ``qcar-id import`` derives ``w_dot``
from ``w`` and ``a_s``, ``a_u`` from the positions and low-passes them (as
tests/test_chain_extended_rig.py)."""

from __future__ import annotations

import json

import numpy as np
from scipy.integrate import solve_ivp
from typer.testing import CliRunner

from qcar_id.cli import app
from qcar_id.params import QuarterCarParams
from qcar_id.records import read_records

P = QuarterCarParams.preset("thesis")
G = 9.80665
WEIGHT = (P.m_s + P.m_u) * G
FS, Q = 500.0, 1e-6  # encoder rate (Hz) and resolution (m)
LOWPASS_HZ = 30.0


def _sines(seed, f_lo, f_hi, n, rms):
    rng = np.random.default_rng(seed)
    f = np.geomspace(f_lo, f_hi, n)
    a = 1.0 / f
    ph = rng.uniform(0, 2 * np.pi, f.size)
    a *= rms / np.sqrt(0.5 * np.sum(a**2))
    om = 2 * np.pi * f

    def x(t):
        return np.sum(a[:, None] * np.sin(om[:, None] * np.atleast_1d(t) + ph[:, None]), axis=0)

    def xd(t):
        return np.sum(a[:, None] * om[:, None] * np.cos(om[:, None] * np.atleast_1d(t) + ph[:, None]),
                      axis=0)

    return x, xd


def simulate(truth: dict, seed: int, duration: float, exact: bool = False):
    """Sampled ``t, w, x_s, x_u`` (quantised) and ``F_c`` of the rig hiding ``truth``; with
    ``exact`` instead ``t, w, w_dot, a_s, a_u, F_c`` as the car has them (no quantisation)."""
    w, wd = _sines(seed, 0.5, 25.0, 30, 3e-3)
    fc, _ = _sines(seed + 1000, 0.5, 20.0, 20, 150.0)
    ms, mu, ks, ku, bs, bu, bsf = P.as_array()
    veps = truth.get("v_eps", 1e-3)
    Ffs, Ffu, Ffsu = (truth.get(k, 0.0) for k in ("Ff_s", "Ff_u", "Ff_su"))
    b = truth.get("b_in", 0.0)
    tau, g = truth.get("tau_act"), truth.get("g_act", 1.0)
    dahl = [k for k in ("s", "u", "su") if truth.get(f"Fh_{k}")]  # Dahl places, state order
    nmech = 5 if tau else 4

    def f(t, z):
        xs, vs, xu, vu = z[:4]
        d, dd = xu - xs, vu - vs
        Fa = z[4] if tau else fc(t)[0]
        fsu = Ffsu * np.tanh(dd / veps)
        Fh = dict(zip(dahl, z[nmech:], strict=True))
        fsu = fsu + Fh.get("su", 0.0)
        Fs = ks * d + bs * dd
        Ft = ku * (w(t)[0] - xu) + bu * (wd(t)[0] - vu)
        r_s = Fs - bsf * vs + fsu + Fa - Ffs * np.tanh(vs / veps) - Fh.get("s", 0.0)
        r_u = -Fs + Ft - Fa - Ffu * np.tanh(vu / veps) - fsu - Fh.get("u", 0.0)
        # (m_s + b) a_s - b a_u = r_s ; -b a_s + (m_u + b) a_u = r_u
        a_s, a_u = np.linalg.solve([[ms + b, -b], [-b, mu + b]], [r_s, r_u])
        out = [vs, a_s, vu, a_u]
        if tau:
            out.append((g * fc(t)[0] - z[4]) / tau)
        for k in dahl:
            v = {"s": vs, "u": vu, "su": dd}[k]
            lvl = truth[f"Fh_{k}"]
            out.append(lvl / truth[f"xh_{k}"] * (v - abs(v) * Fh[k] / lvl))
        return out

    t = np.arange(int(duration * FS)) / FS
    z0 = [w(0.0)[0], wd(0.0)[0], w(0.0)[0], wd(0.0)[0]] + ([g * fc(0.0)[0]] if tau else []) \
        + [0.0] * len(dahl)
    sol = solve_ivp(f, (0, t[-1]), z0, t_eval=t, method="DOP853", rtol=1e-9, atol=1e-12,
                    max_step=2e-3)
    assert sol.success
    if exact:
        acc = np.array([f(ti, zi)[1:4:2] for ti, zi in zip(t, sol.y.T, strict=True)])
        return t, w(t), wd(t), acc[:, 0], acc[:, 1], fc(t)
    quant = lambda x: np.round(x / Q) * Q  # noqa: E731
    return t, quant(w(t)), quant(sol.y[0]), quant(sol.y[2]), fc(t)


def import_run(tmp, name, truth, seed, duration):
    """The rig's run imported by ``qcar-id import`` (a record with derived, filtered a_s, a_u)."""
    t, w, xs, xu, Fc = simulate(truth, seed, duration)
    csv = tmp / f"{name}.csv"
    np.savetxt(csv, np.column_stack([t, w, xs, xu, Fc]), delimiter=",",
               header="time_s,w_m,xs_m,xu_m,Fc_N", comments="", fmt="%.9g")
    out = tmp / f"{name}.h5"
    res = CliRunner().invoke(app, ["import", str(csv), "-o", str(out), "--map", "w=w_m",
                                   "--map", "x_s=xs_m", "--map", "x_u=xu_m", "--map", "F_c=Fc_N",
                                   "--unit", "w=m", "--unit", "x_s=m", "--unit", "x_u=m",
                                   "--unit", "F_c=N",
                                   "--derive", "w_dot=w", "--derive", "a_s=x_s", "--derive", "a_u=x_u",
                                   "--lowpass", f"a_s={LOWPASS_HZ}", "--lowpass", f"a_u={LOWPASS_HZ}"])
    assert res.exit_code == 0, res.output
    return out, read_records(out)[0]


def true_document(extensions, truth: dict) -> dict:
    """The parameter file of the rig's true car (linear part exact)."""
    return {**json.loads(P.to_json()),
            "model": {"extensions": list(extensions),
                      "parameters": {k: v for k, v in truth.items()}}}
