"""Estimators with the fitted model structure (friction, delays, unilateral contact).

:class:`ExtendedOpenLoop` is the open-loop inverse model of
:mod:`qcar_id.estimator.openloop` with the extensions of a
:class:`~qcar_id.structure.ModelStructure` (equations in :mod:`qcar_id.extended`),
added at the velocities and displacements the inverse model estimates
(``T(v) = tanh(v / v_eps)``)::

    dF_s = Ff_su T(v_u - v_s) + (b(d') - b_s) d' + k3_s d^3      suspension beyond linear
    F_s  = F_s,lin + dF_s
    F_d  = F_d,lin - dF_s + Ff_s T(v_s)                          sprung-mass balance
    F_t  = F_t,lin + dF_s + Ff_u T(v_u)                          unsprung-mass balance
    w    = w_lin + Z_u^-1 (F_t - F_t,lin),   w' from Eq. 3.16 with the same correction

With ``hysteresis=PLACE`` the Dahl force ``Fh z`` joins the friction of ``PLACE``, its
bristle ``z`` integrated along the estimated velocity of ``PLACE`` from 0 at the start
(:func:`dahl_state`, exact for a velocity held over each sample).

(``Z_u^-1`` the same discrete block; with ``spring=cubic`` the tire is inverted
with its cubic term, :func:`tire_deflection`, ``w = x_u + e``).  Delays: a measured
channel delayed by ``tau`` (``delay=a_s``, ``delay=a_u``) is advanced by
``tau`` before the inverse model (a batch estimate may look ahead), a delayed
control force (``delay=F_c``) is delayed as the car felt it; a delay of
``w``, ``F_d`` or ``F_t`` shifts the estimate of that channel.

:class:`ContactHold` wraps any estimator for ``contact=unilateral``: while
the estimated total tire force ``F_static + F_t`` is not positive the tire is
off the road, the tire force says nothing about the road, so ``F_t`` is held
at ``-F_static`` (the tire cannot pull) and ``w`` at its value at lift-off,
``w'`` at zero, until the tire is estimated back on the road.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..params import QuarterCarParams
from ..structure import ModelStructure
from .base import check_inputs
from .ekf import FRICTION_SLOPES, ExtendedKalman
from .openloop import EstimatorSettings, OpenLoopEstimator

__all__ = ["FRICTION_SLOPES", "ContactHold", "ExtendedKalman", "ExtendedOpenLoop", "dahl_state",
           "hold_lost_contact",
           "structure_notes", "tire_deflection"]


def _shift(x: np.ndarray, tau_samples: float) -> np.ndarray:
    """``x`` delayed by ``tau_samples`` (negative: advanced), held at the ends."""
    from ..extended import delay_output

    return delay_output(np.asarray(x, dtype=float), tau_samples)


def hold_lost_contact(out: dict[str, np.ndarray], F_static: float) -> np.ndarray:
    """Apply the lost-contact rule to estimates in place; return the contact flags.

    Parameters
    ----------
    out : dict of str to ndarray
        Estimates with ``F_t`` (N), ``w`` (m) and ``w_dot`` (m/s).
    F_static : float
        Static tire load, N.

    Returns
    -------
    ndarray of bool
        True where the tire is estimated on the road.
    """
    Ft = np.asarray(out["F_t"], dtype=float)
    contact = F_static + Ft > 0.0
    if contact.all():
        return contact
    w = np.array(out["w"], dtype=float)
    wd = np.array(out["w_dot"], dtype=float)
    idx = np.arange(w.size)
    # the last sample in contact before each sample (the first value before any contact)
    last = np.maximum.accumulate(np.where(contact, idx, -1))
    held = np.where(last >= 0, w[np.maximum(last, 0)], w[0])
    w[~contact] = held[~contact]
    wd[~contact] = 0.0
    Ft = Ft.copy()
    Ft[~contact] = -F_static
    out["w"], out["w_dot"], out["F_t"] = w, wd, Ft
    return contact


class ExtendedOpenLoop:
    """The open-loop inverse model with the extensions of a fitted structure.

    Parameters
    ----------
    params : QuarterCarParams
        The linear part, SI.
    structure : ModelStructure
        Extensions and their values, SI.
    fs : float
        Sample rate, Hz.
    settings : EstimatorSettings, optional
        The open-loop settings (integrators, high-pass).
    """

    name = "open-loop"

    def __init__(self, params: QuarterCarParams, structure: ModelStructure, *, fs: float,
                 settings: EstimatorSettings | None = None,
                 lowpass_hz: float | None = None) -> None:
        self.linear = OpenLoopEstimator(params, fs=fs, settings=settings)
        self.params, self.structure, self.fs = params, structure, float(fs)
        self.lowpass_hz = None if lowpass_hz is None else float(lowpass_hz)
        # the tire's time constant b_u / k_u against the sample: below a fifth of it the
        # Tustin map of 1 / (b_u s + k_u) has its pole near z = -1 and rings at Nyquist on
        # every step of the extension forces (a friction reversal); the correction then takes
        # the backward-Euler map (L-stable: no ringing), w' its backward difference
        self.stiff_tire = params.b_u / params.k_u < 0.2 / self.fs
        self.settings = self.linear.settings
        self._zu_inv = self.linear.sections["zu_inv"]
        s = structure
        self.liftoff_handling = (
            "contact=unilateral: while static load + estimated F_t <= 0 the tire force is not "
            "trusted: F_t held at -F_static, w at its lift-off value, w' at 0"
            if s.has("contact=unilateral") else None)

    def estimate(self, a_s, a_u, F_c=None) -> dict[str, np.ndarray]:
        """Whole records: as :meth:`OpenLoopEstimator.estimate`, with the extensions (SI)."""
        from scipy import signal
        a_s, a_u, F_c = check_inputs(a_s, a_u, F_c)
        s, p, th = self.structure, self.params, self.structure.values
        dts = self.fs  # samples per second
        tau = {ch: th.get(f"tau_{ch}", 0.0) * dts for ch in s.delays}
        if tau.get("a_s"):
            a_s = _shift(a_s, -tau["a_s"])
        if tau.get("a_u"):
            a_u = _shift(a_u, -tau["a_u"])
        if F_c is not None and tau.get("F_c"):
            F_c = _shift(F_c, tau["F_c"])
        out = dict(self.linear.estimate(a_s, a_u, F_c))
        v_s, v_u, x_s, x_u = out["v_s"], out["v_u"], out["x_s"], out["x_u"]
        dd, d = v_u - v_s, x_u - x_s
        veps = th.get("v_eps", 1e-3)
        dFs = _suspension_extra(s, th, p, dd, d, veps)
        if "suspension" in s.hystereses:
            dFs = dFs + th["Fh_su"] * dahl_state(dd, th["xh_su"], veps, self.fs)
        dFd = -dFs
        dFt = dFs.copy()
        if "sprung" in s.frictions:
            dFd += th["Ff_s"] * np.tanh(v_s / veps)
        if "unsprung" in s.frictions:
            dFt += th["Ff_u"] * np.tanh(v_u / veps)
        if "sprung" in s.hystereses:
            dFd += th["Fh_s"] * dahl_state(v_s, th["xh_s"], veps, self.fs)
        if "unsprung" in s.hystereses:
            dFt += th["Fh_u"] * dahl_state(v_u, th["xh_u"], veps, self.fs)
        out["F_s"] = out["F_s"] + dFs
        out["F_d"] = out["F_d"] + dFd
        out["F_t"] = out["F_t"] + dFt
        k3u = th.get("k3_u", 0.0) if s.has("spring=cubic") else 0.0
        if k3u:
            # the cubic tire inverted: the deflection e from b_u e' + k_u e + k3_u e^3 = F_t
            # (trapezoidal, the Tustin map of Z_u^-1), w = x_u + e; w' as Eq. 3.16 with the cubic
            Ft = out["F_t"]
            zx = p.b_u * out["w_dot"] - (Ft - dFt) + p.k_u * out["w"]  # Z_u' x_u of the linear pass
            e = tire_deflection(Ft, p, k3u, fs=self.fs)
            out["w"] = out["x_u"] + e
            out["w_dot"] = (Ft + zx - p.k_u * out["w"] - k3u * e**3) / p.b_u
        elif self.stiff_tire:
            # b_u (e_k - e_k-1) / dt + k_u e_k = dF_t,k (backward Euler), w' correction de/dt
            c = p.b_u * self.fs
            dFt_l = self._chain(dFt)
            dw = signal.lfilter([1.0 / (c + p.k_u)], [1.0, -c / (c + p.k_u)], dFt_l)
            out["F_t"] = out["F_t"] - dFt + dFt_l
            out["w"] = out["w"] + dw
            out["w_dot"] = out["w_dot"] + np.diff(dw, prepend=0.0) * self.fs
        else:
            # w and w' are linear in F_t (Eqs. 3.15, 3.16): the same block on the correction
            dw = signal.sosfilt(self._zu_inv, dFt)
            out["w"] = out["w"] + dw
            out["w_dot"] = out["w_dot"] + (dFt - p.k_u * dw) / p.b_u
        for ch in ("w", "F_d", "F_t"):
            if tau.get(ch):  # the estimate of a delayed channel, as the record holds it
                out[ch] = _shift(out[ch], tau[ch])
                if ch == "w":
                    out["w_dot"] = _shift(out["w_dot"], tau[ch])
        if s.has("contact=unilateral"):
            out["contact"] = hold_lost_contact(out, th["F_static"]).astype(float)
        return out

    def _chain(self, x: np.ndarray) -> np.ndarray:
        """``x`` through the accelerations' import low-pass (zero phase), when they had one:
        the extension forces computed at the estimated velocities step at each reversal, the
        measured accelerations that balance them do not (they were low-passed)."""
        if self.lowpass_hz is None or not 0 < self.lowpass_hz < self.fs / 2 or x.size <= 27:
            return x
        from ..importers.filters import lowpass

        return lowpass(x, self.lowpass_hz, fs=self.fs)

    def settings_dict(self) -> dict[str, Any]:
        d = {**self.linear.settings_dict(), "model": self.structure.to_dict()}
        if self.stiff_tire:
            d["tire_correction"] = ("backward Euler (tire time constant b_u/k_u below 0.2 "
                                    "sample)" + (f", extension forces low-passed at "
                                                 f"{self.lowpass_hz:g} Hz like the accelerations"
                                                 if self.lowpass_hz else ""))
        return d

    def describe(self) -> str:
        return f"{self.linear.describe()}; model {','.join(self.structure.extensions)}"


def tire_deflection(F_t, p: QuarterCarParams, k3_u: float = 0.0, *, fs: float) -> np.ndarray:
    """Tire compression ``e`` (m) from the dynamic tire force: ``b_u e' + k_u e + k3_u e^3 = F_t``.

    The trapezoidal rule from ``e = 0`` (with ``k3_u = 0`` the Tustin-discretised
    ``1 / (b_u s + k_u)`` of the open-loop estimator), each sample's implicit equation solved
    by Newton's method; ``k3_u < 0`` is accepted while ``k_u + 3 k3_u e^2`` stays positive.

    Parameters
    ----------
    F_t : array_like
        Dynamic tire force, N.
    p : QuarterCarParams
        ``k_u`` (N/m), ``b_u`` (N s/m).
    k3_u : float
        Cubic tire term, N/m^3.
    fs : float
        Sample rate, Hz.
    """
    F = np.asarray(F_t, dtype=float)
    e = np.empty_like(F)
    h = 0.5 / fs
    b, k = p.b_u, p.k_u
    prev_e = 0.0
    prev_g = 0.0  # e' at rest
    for i, Fi in enumerate(F.tolist()):
        # e_i - h (Fi - k e_i - k3 e_i^3) / b = prev_e + h prev_g
        rhs_ = prev_e + h * prev_g + h * Fi / b
        x = prev_e
        for _ in range(20):
            r = x + h * (k * x + k3_u * x ** 3) / b - rhs_
            dx = r / (1.0 + h * (k + 3 * k3_u * x * x) / b)
            x -= dx
            if abs(dx) <= 1e-15 + 1e-13 * abs(x):
                break
        e[i] = x
        prev_e, prev_g = x, (Fi - k * x - k3_u * x ** 3) / b
    return e


def dahl_state(v, xh: float, veps: float, fs: float) -> np.ndarray:
    """The Dahl bristle ``z`` (1) of :mod:`qcar_id.extended` along the velocity ``v`` (m/s),
    from ``z = 0``: ``z' = (v - v tanh(v / v_eps) z) / xh`` solved exactly with ``v`` held over
    each sample of ``1 / fs`` s (``xh`` in m)."""
    v = np.asarray(v, dtype=float)
    a = v * np.tanh(v / veps) / xh  # the decay rate |v| / xh, 1/s
    dt = 1.0 / fs
    decay = np.exp(-a * dt)
    # the step's forced part (v / xh) (1 - exp(-a dt)) / a, v dt / xh as a -> 0
    small = a * dt < 1e-8
    gain = np.where(small, v * dt / xh, (v / xh) * -np.expm1(-a * dt) / np.where(small, 1.0, a))
    z = np.empty_like(v)
    zk = 0.0
    for k in range(v.size):
        z[k] = zk
        zk = decay[k] * zk + gain[k]
    return z


def _suspension_extra(s: ModelStructure, th: dict, p: QuarterCarParams, dd, d, veps):
    """Suspension force beyond the linear spring and damper (on the sprung mass, +), N."""
    out = 0.0 * dd
    if "suspension" in s.frictions:
        out = out + th["Ff_su"] * np.tanh(dd / veps)
    if s.has("damper=asymmetric"):
        b = th["b_sr"] + (p.b_s - th["b_sr"]) * 0.5 * (1 + np.tanh(dd / veps))
        out = out + (b - p.b_s) * dd
    if s.has("spring=cubic"):
        out = out + th["k3_s"] * d**3
    return out


class ContactHold:
    """Any estimator with the lost-contact rule of ``contact=unilateral`` applied to its output.

    The wrapped estimator's own state still follows its (linear) model through the lift-off;
    only its estimates are held (see the module docstring).
    """

    def __init__(self, est, F_static: float) -> None:
        self.est, self.F_static = est, float(F_static)
        self.name = getattr(est, "name", type(est).__name__)
        self.liftoff_handling = (
            f"contact=unilateral: while static load + estimated F_t <= 0 the tire force is not "
            f"trusted: F_t held at -F_static, w at its lift-off value, w' at 0 (estimates only; the "
            f"{self.name} filter itself runs on the linear model)")

    @property
    def settings(self):
        return self.est.settings

    def estimate(self, a_s, a_u, F_c=None) -> dict[str, np.ndarray]:
        out = dict(self.est.estimate(a_s, a_u, F_c))
        out["contact"] = hold_lost_contact(out, self.F_static).astype(float)
        return out

    def settings_dict(self) -> dict[str, Any]:
        return {**self.est.settings_dict(), "contact_hold_n": self.F_static}

    def describe(self) -> str:
        return f"{self.est.describe()}; estimates held while the tire is off the road"


def structure_notes(structure: ModelStructure, estimator: str) -> list[str]:
    """What an estimator does with a fitted structure: one line each (never silent).

    Parameters
    ----------
    structure : ModelStructure
        The model of the parameter file.
    estimator : str
        ``"open-loop"``, ``"kalman"`` or another registered name; ``"tune"`` for the tuner.

    Returns
    -------
    list of str
        Empty for the linear car.
    """
    if structure.is_linear:
        return []
    exts = ",".join(structure.extensions)
    if estimator == "open-loop":
        out = [f"open-loop estimator with the model's extensions {exts} (friction at the estimated "
               "velocities, delays by shifting the channels"
               + (", Dahl bristles integrated along them" if structure.hystereses else "") + ")"]
        return out
    contact = (" (contact=unilateral: its estimates are held while the tire is off the road)"
               if structure.has("contact=unilateral") else "")
    if estimator == "kalman" and not set(structure.extensions) <= {"contact=unilateral"}:
        return [f"kalman estimator as an extended Kalman filter with the model's extensions {exts} "
                "(relinearised at the estimate each sample; friction averaged over the estimate's "
                "error, its slope kept out of the gain)" + contact]
    return [f"the {estimator} estimator uses the linear part of the model: the extensions {exts} "
            f"are not in its model{contact}"]
