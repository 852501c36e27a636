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

(``Z_u^-1`` the same discrete block; the cubic tire term ``k3_u`` is not
inverted: ``w`` comes from the linear tire, with a note).  Delays: a measured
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

import math
from typing import Any

import numpy as np
from scipy import signal

from ..params import QuarterCarParams
from ..structure import ModelStructure
from .base import check_inputs
from .openloop import EstimatorSettings, OpenLoopEstimator

__all__ = ["ContactHold", "ExtendedKalman", "ExtendedOpenLoop", "hold_lost_contact", "structure_notes"]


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
                 settings: EstimatorSettings | None = None) -> None:
        self.linear = OpenLoopEstimator(params, fs=fs, settings=settings)
        self.params, self.structure, self.fs = params, structure, float(fs)
        self.settings = self.linear.settings
        self._zu_inv = self.linear.sections["zu_inv"]
        s = structure
        self.liftoff_handling = (
            "contact=unilateral: while static load + estimated F_t <= 0 the tire force is not "
            "trusted: F_t held at -F_static, w at its lift-off value, w' at 0"
            if s.has("contact=unilateral") else None)

    def estimate(self, a_s, a_u, F_c=None) -> dict[str, np.ndarray]:
        """Whole records: as :meth:`OpenLoopEstimator.estimate`, with the extensions (SI)."""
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
        dFd = -dFs
        dFt = dFs.copy()
        if "sprung" in s.frictions:
            dFd += th["Ff_s"] * np.tanh(v_s / veps)
        if "unsprung" in s.frictions:
            dFt += th["Ff_u"] * np.tanh(v_u / veps)
        out["F_s"] = out["F_s"] + dFs
        out["F_d"] = out["F_d"] + dFd
        out["F_t"] = out["F_t"] + dFt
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

    def settings_dict(self) -> dict[str, Any]:
        return {**self.linear.settings_dict(), "model": self.structure.to_dict()}

    def describe(self) -> str:
        return f"{self.linear.describe()}; model {','.join(self.structure.extensions)}"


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


class ExtendedKalman:
    """The Kalman estimator with the extensions of a fitted structure in its prediction.

    The forces the extensions add (friction at the estimated velocities, the asymmetric
    damper and the cubic suspension spring at the estimated suspension motion) enter the
    filter as known inputs evaluated at the state estimate: at the prior estimate in the
    measurement (the accelerometers feel them directly), at the posterior estimate in the
    one-step prediction (held over the sample, discretised like ``F_c``); each friction is
    its mean over the estimate's error (``v_eps`` widened to
    ``sqrt(v_eps^2 + (pi/2) sigma_v^2)``, ``sigma_v`` from the prior or posterior covariance
    of that velocity), so an estimate near zero velocity does not switch the full friction
    on and off.  The gain is the
    steady-state gain of the linear design (``est.design``), so this is an extended Kalman
    filter whose covariance is not relinearised at each sample.  Measured channels delayed
    by the structure (``delay=a_s``, ``delay=a_u``) are advanced first, as in
    :class:`ExtendedOpenLoop`.  Batch form only (a per-sample loop).

    Parameters
    ----------
    est : KalmanEstimator
        The linear design (its levels derived from the record as usual).
    structure : ModelStructure
        Extensions and their values, SI.
    """

    name = "kalman"

    def __init__(self, est, structure: ModelStructure) -> None:
        from scipy.signal import cont2discrete

        from ..model import OUTPUTS, state_space
        from .kalman.model import _augment

        self.est, self.structure = est, structure
        self.settings = est.settings
        d = est.design
        p = est.params
        s = d.settings
        aug = _augment(p, s, d.fs, float(s.road_scale), float(s.fd_scale))
        _, B4, _, D4 = state_space(p)
        n = d.Ad.shape[0]
        # known forces on the sprung mass alone (the F_d column) and on the unsprung mass alone
        # (F_d minus F_c: F_c pushes the sprung mass up and the unsprung mass down)
        B2 = np.zeros((n, 2))
        B2[:4, 0] = B4[:, 2]
        B2[:4, 1] = B4[:, 2] - B4[:, 3]
        self._Bd2 = cont2discrete((aug.A, B2, d.C, np.zeros((d.C.shape[0], 2))), 1.0 / d.fs,
                                  method="zoh")[1]
        iy = [OUTPUTS.index("a_s"), OUTPUTS.index("a_u")]
        self._D2 = np.zeros((d.C.shape[0], 2))
        self._D2[:2, 0] = D4[iy, 2]
        self._D2[:2, 1] = D4[iy, 2] - D4[iy, 3]
        self.liftoff_handling = None
        # the friction the filter expects is its mean over the estimate's error: for
        # v ~ N(v_hat, sigma^2) the mean of tanh(v / v_eps) is close to tanh(v_hat / v_eff),
        # v_eff = sqrt(v_eps^2 + (pi/2) sigma^2) (equal slopes at zero of erf and tanh), with
        # sigma from the prior covariance (measurement) and the posterior one (prediction)
        veps = structure.values.get("v_eps", 1e-3)
        Ppost = (np.eye(n) - d.K @ d.C) @ d.P
        self._veff = []
        for P in (d.P, Ppost):
            var = {"s": P[1, 1], "u": P[3, 3], "su": P[1, 1] + P[3, 3] - 2 * P[1, 3]}
            self._veff.append({k: math.sqrt(veps**2 + 0.5 * math.pi * max(v, 0.0))
                               for k, v in var.items()})

    def _forces(self, x, which: int = 0) -> np.ndarray:
        s, th, p = self.structure, self.structure.values, self.est.params
        vs, vu, xs, xu = x[1], x[3], x[0], x[2]
        ve = self._veff[which]
        dd, dx = vu - vs, xu - xs
        ex = _suspension_extra(s, th, p, dd, dx, ve["su"])
        f_s, f_u = ex, -ex
        if "sprung" in s.frictions:
            f_s = f_s - th["Ff_s"] * math.tanh(vs / ve["s"])
        if "unsprung" in s.frictions:
            f_u = f_u - th["Ff_u"] * math.tanh(vu / ve["u"])
        return np.array([f_s, f_u])

    def estimate(self, a_s, a_u, F_c=None) -> dict[str, np.ndarray]:
        """Whole records from the prior mean: ``w``, ``w_dot``, ``F_t``, ``F_d`` (SI)."""
        a_s, a_u, F_c = check_inputs(a_s, a_u, F_c)
        s, th = self.structure, self.structure.values
        fs = self.est.fs
        if "a_s" in s.delays and th["tau_a_s"] > 0:
            a_s = _shift(a_s, -th["tau_a_s"] * fs)
        if "a_u" in s.delays and th["tau_a_u"] > 0:
            a_u = _shift(a_u, -th["tau_a_u"] * fs)
        if F_c is not None and "F_c" in s.delays and th["tau_F_c"] > 0:
            F_c = _shift(F_c, th["tau_F_c"] * fs)
        d = self.est.design
        Ad, Bd, C, D, K, H = d.Ad, d.Bd[:, 0], d.C, d.D[:, 0], d.K, d.H
        Bd2, D2 = self._Bd2, self._D2
        N = a_s.size
        Fc = np.zeros(N) if F_c is None else F_c
        y = np.zeros(C.shape[0])
        x = np.zeros(Ad.shape[0])
        Z = np.empty((N, H.shape[0]))
        forces = self._forces
        for k in range(N):
            y[0], y[1] = a_s[k], a_u[k]
            xp = x + K @ (y - C @ x - D * Fc[k] - D2 @ forces(x))
            Z[k] = H @ xp
            x = Ad @ xp + Bd * Fc[k] + Bd2 @ forces(xp, 1)
        out = {name: Z[:, i].copy() for i, name in enumerate(("w", "w_dot", "F_t", "F_d"))}
        for ch in ("w", "F_d", "F_t"):
            tau = th.get(f"tau_{ch}", 0.0)
            if ch in s.delays and tau > 0:
                out[ch] = _shift(out[ch], tau * fs)
                if ch == "w":
                    out["w_dot"] = _shift(out["w_dot"], tau * fs)
        return out

    def settings_dict(self) -> dict[str, Any]:
        return {**self.est.settings_dict(), "model": self.structure.to_dict(),
                "extended": "extensions as known inputs at the state estimate; steady-state gain "
                            "of the linear design"}

    def describe(self) -> str:
        return f"{self.est.describe()}; model {','.join(self.structure.extensions)} (extended)"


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
               "velocities, delays by shifting the channels)"]
        if structure.has("spring=cubic"):
            out.append("spring=cubic: the cubic tire term k3_u is not inverted; w comes from the "
                       "linear tire")
        return out
    contact = (" (contact=unilateral: its estimates are held while the tire is off the road)"
               if structure.has("contact=unilateral") else "")
    if estimator == "kalman" and not set(structure.extensions) <= {"contact=unilateral"}:
        out = [f"kalman estimator as an extended Kalman filter with the model's extensions {exts} "
               "(forces at the state estimate, steady-state gain of the linear part)" + contact]
        if structure.has("spring=cubic"):
            out.append("spring=cubic: the cubic tire term k3_u is not in the Kalman model")
        return out
    return [f"the {estimator} estimator uses the linear part of the model: the extensions {exts} "
            f"are not in its model{contact}"]
