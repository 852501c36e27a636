"""A synthetic tabletop rig (issue 27): small masses, stiff friction, encoders.

The car is simulated here by ``scipy.integrate.solve_ivp`` of the equations of motion written
out below (those of docs/extensions.md, independent of qcar_id's RK4 simulator)::

    d = x_u - x_s,  e = w - x_u,  T(v) = tanh(v / v_eps)
    F_s = k_s d + b_s d'                          F_t = k_u e + b_u e'
    m_s x_s'' = F_s - b_sf x_s' + Ff_su T(d')
    m_u x_u'' = -F_s + F_t - Ff_u T(x_u') - Ff_su T(d')

The road is a sum of sines (0.5-15 Hz, a few mm: a tabletop shaker), exact at any time, so
``w`` and ``w'`` enter the ODE without interpolation.  The rig's encoders read ``x_s``,
``x_u`` and ``w`` quantised to 1 um; the accelerations are derived from the positions as
``qcar-id import`` derives them (:mod:`qcar_id.importers.filters`: zero-phase Butterworth
low-pass, then five-point second derivative), ``w'`` likewise (first derivative).  ``F_t`` is
the true dynamic tire force (a load cell the real rig lacks, for scoring only).
"""

from __future__ import annotations

import functools

import numpy as np
from scipy.integrate import solve_ivp

from qcar_id.importers.filters import derivative, lowpass
from qcar_id.params import QuarterCarParams
from qcar_id.records import Record
from qcar_id.structure import ModelStructure

#: The tabletop rig's fit of issue 27 (SI).
RIG = {"m_s": 1.82, "m_u": 0.97, "k_s": 2597.0, "k_u": 3262.0, "b_s": 23.9, "b_u": 0.01,
       "b_sf": 7.7}
FRICTION = {"Ff_u": 0.74, "Ff_su": 0.56, "v_eps": 1e-3}
SPEC = "friction=unsprung,friction=suspension"
#: Encoder resolution, m.
QUANTUM = 1e-6


def rig_params() -> QuarterCarParams:
    return QuarterCarParams(**RIG)


def rig_structure(v_eps: float = 1e-3, tau_a_s: float = 0.0) -> ModelStructure:
    if tau_a_s:
        return ModelStructure.from_spec(SPEC + ",delay=a_s", rig_params(),
                                        {**FRICTION, "v_eps": v_eps, "tau_a_s": tau_a_s})
    return ModelStructure.from_spec(SPEC, rig_params(), {**FRICTION, "v_eps": v_eps})


def _road(seed: int, rms_m: float, band=(0.5, 15.0), n_sines: int = 60):
    rng = np.random.default_rng(seed)
    f = rng.uniform(band[0], band[1], n_sines)
    ph = rng.uniform(0, 2 * np.pi, n_sines)
    # band-limited white displacement (a shaker's random test), scaled to rms_m
    a = np.ones(n_sines)
    a *= rms_m / np.sqrt(0.5 * np.sum(a * a))
    om = 2 * np.pi * f

    def w(t):
        t = np.asarray(t, dtype=float)[..., None]
        return np.sum(a * np.sin(om * t + ph), axis=-1)

    def wd(t):
        t = np.asarray(t, dtype=float)[..., None]
        return np.sum(a * om * np.cos(om * t + ph), axis=-1)

    return w, wd


_TRUTH: dict = {}


def tabletop_truth(fs: float = 500.0, duration_s: float = 20.0, *, v_eps: float = 1e-3,
                   seed: int = 27, rms_m: float = 2e-3, lowpass_hz: float | None = 50.0,
                   quantum: float = QUANTUM, tau_a_s: float = 0.0) -> dict[str, np.ndarray]:
    """The simulated truth behind :func:`tabletop_record` (same arguments), per sample:
    the states ``x_s, v_s, x_u, v_u`` (m, m/s), the road ``w, w_dot`` and the friction forces
    ``Ff_u = -Ff_u T(v_u)`` and ``Ff_su = Ff_su T(v_u - v_s)`` (N, on the sprung mass +)."""
    tabletop_record(fs, duration_s, v_eps=v_eps, seed=seed, rms_m=rms_m, lowpass_hz=lowpass_hz,
                    quantum=quantum, tau_a_s=tau_a_s)
    return _TRUTH[(fs, duration_s, v_eps, seed, rms_m, lowpass_hz, quantum, tau_a_s)]


@functools.lru_cache(maxsize=16)
def tabletop_record(fs: float = 500.0, duration_s: float = 20.0, *, v_eps: float = 1e-3,
                    seed: int = 27, rms_m: float = 2e-3, lowpass_hz: float | None = 50.0,
                    quantum: float = QUANTUM, tau_a_s: float = 0.0) -> Record:
    """The rig's record: ``a_s``, ``a_u`` (from encoders), ``w`` (encoder), ``w_dot``, ``F_t``.

    ``tau_a_s`` (s): the sprung-mass channel read that much late (``delay=a_s``).
    """
    ms, mu, ks, ku, bs, bu, bsf = (RIG[k] for k in ("m_s", "m_u", "k_s", "k_u", "b_s", "b_u", "b_sf"))
    Fu, Fsu = FRICTION["Ff_u"], FRICTION["Ff_su"]
    w, wd = _road(seed, rms_m)

    def f(t, x):
        xs, vs, xu, vu = x
        Fs = ks * (xu - xs) + bs * (vu - vs)
        Ft = ku * (w(t) - xu) + bu * (wd(t) - vu)
        fsu = Fsu * np.tanh((vu - vs) / v_eps)
        return [vs, (Fs - bsf * vs + fsu) / ms,
                vu, (-Fs + Ft - Fu * np.tanh(vu / v_eps) - fsu) / mu]

    n = int(round(duration_s * fs))
    t = np.arange(n) / fs
    # the road starts at w(0): the car starts at rest on it (x = w(0) for both masses)
    w0 = float(w(0.0))
    sol = solve_ivp(f, (0.0, t[-1]), [w0, 0.0, w0, 0.0], method="LSODA", t_eval=t,
                    rtol=1e-9, atol=1e-12, max_step=0.5 / fs, dense_output=bool(tau_a_s))
    assert sol.success, sol.message
    xs, vs, xu, vu = sol.y
    _TRUTH[(fs, duration_s, v_eps, seed, rms_m, lowpass_hz, quantum, tau_a_s)] = {
        "x_s": xs, "v_s": vs, "x_u": xu, "v_u": vu, "w": w(t), "w_dot": wd(t),
        # the friction forces on the unsprung mass (N): its own, and the suspension's reaction
        "Ff_u": -Fu * np.tanh(vu / v_eps), "Ff_su": Fsu * np.tanh((vu - vs) / v_eps)}
    if tau_a_s:  # the sprung encoder read late: x_s(t - tau), at rest before the start
        late = t - tau_a_s
        xs_read = np.where(late > 0, sol.sol(np.clip(late, 0.0, None))[0], w0)
        as_read = np.where(late > 0, np.array([f(tt, sol.sol(tt))[1] for tt in np.clip(late, 0, None)]), 0.0)
    else:
        xs_read, as_read = xs, None
    wt, wdt = w(t), wd(t)
    Ft = ku * (wt - xu) + bu * (wdt - vu)

    def enc(x):
        return np.round(x / quantum) * quantum if quantum else x

    def acc(x, exact):
        if lowpass_hz is None:  # ideal accelerometers: the ODE's own accelerations
            return exact
        return derivative(lowpass(enc(x), lowpass_hz, fs=fs), 2, fs=fs)

    acc_exact = np.array([f(tt, xx) for tt, xx in zip(t, sol.y.T, strict=True)]).T
    if as_read is not None:
        acc_exact[1] = as_read

    w_enc = enc(wt)
    wd_meas = wdt if lowpass_hz is None else derivative(lowpass(w_enc, lowpass_hz, fs=fs), 1, fs=fs)
    ch = {"a_s": acc(xs_read, acc_exact[1]), "a_u": acc(xu, acc_exact[3]), "w": w_enc, "w_dot": wd_meas,
          "F_t": Ft,
          "x_s": enc(xs_read), "x_u": enc(xu)}
    # the channel attributes qcar-id import writes for a low-passed, derived channel
    from qcar_id.importers.filters import LOWPASS_METHOD, LOWPASS_ORDER

    if lowpass_hz is None:
        attrs = {}
    else:
        lp = {"lowpass_hz": float(lowpass_hz), "lowpass_order": LOWPASS_ORDER,
              "lowpass_method": LOWPASS_METHOD}
        attrs = {"a_s": {**lp, "derived_from": "x_s", "derivative_order": 2},
                 "a_u": {**lp, "derived_from": "x_u", "derivative_order": 2},
                 "w_dot": {**lp, "derived_from": "w", "derivative_order": 1}}
    return Record(ch, float(fs), name=f"tabletop_{fs:g}Hz_veps{v_eps * 1e3:g}mm_tau{tau_a_s * 1e3:g}ms",
                  attrs={"true_v_u_rms": float(np.sqrt(np.mean(vu ** 2)))},
                  channel_attrs=attrs)
