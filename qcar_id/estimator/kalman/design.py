"""The resolved, discretised Kalman design: :func:`design` and :class:`KalmanDesign`.

Exact discretisation (matrix exponential, zero-order hold on ``F_c``; Van
Loan's method for the process noise) and the steady-state gain of
``scipy.linalg.solve_discrete_are``, solved in equilibrated coordinates.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from scipy import linalg

from ...errors import UsageError
from ...params import QuarterCarParams
from .model import augment, check_observable
from .settings import KalmanSettings, UnobservableError
from .tuning import fit_intensities, noise_floor

__all__ = ["KalmanDesign", "design"]

# --- the design ------------------------------------------------------------

@dataclass(frozen=True)
class KalmanDesign:
    """A resolved, discretised Kalman design (everything the filter runs on).

    Discrete model at ``fs``: ``x[k+1] = Ad x[k] + Bd F_c[k] + noise`` (covariance
    ``Qd``), ``y[k] = C x[k] + D F_c[k] + v`` (covariance ``R``), with ``y`` the
    accelerometers then the pseudo-measurements (always zero).  ``K`` is the
    steady-state filter gain, ``P`` the prior (one-step) error covariance.
    """

    settings: KalmanSettings
    """Settings with every derived (``None``) level filled in."""
    params: QuarterCarParams
    fs: float
    """Sample rate, Hz."""
    states: tuple[str, ...]
    measurements: tuple[str, ...]
    Ad: np.ndarray
    Bd: np.ndarray
    C: np.ndarray
    D: np.ndarray
    Qd: np.ndarray
    R: np.ndarray
    K: np.ndarray
    P: np.ndarray
    H: np.ndarray
    """Rows giving the estimates :data:`ESTIMATES` from the state."""
    derived: dict = field(default_factory=dict)
    """Which levels were derived from the record, and their values."""

    @property
    def closed_loop_poles(self) -> np.ndarray:
        """Eigenvalues of ``Ad (I - K C)`` (inside the unit circle)."""
        n = self.Ad.shape[0]
        return np.linalg.eigvals(self.Ad @ (np.eye(n) - self.K @ self.C))

    def summary(self) -> dict[str, Any]:
        """JSON-able description: settings, derived levels, slowest closed-loop pole."""
        lam = self.closed_loop_poles
        slow = float(np.max(np.abs(lam)))
        return {"estimator": "kalman", "settings": self.settings.to_dict(),
                "derived": dict(self.derived), "states": list(self.states),
                "measurements": list(self.measurements),
                "slowest_time_constant_s": float(-1 / (self.fs * np.log(slow))) if slow < 1 else math.inf}


def _van_loan(A: np.ndarray, G: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact discretisation of ``x' = A x + G xi`` (unit white ``xi``): ``Ad``, ``Qd``."""
    n = A.shape[0]
    M = np.zeros((2 * n, 2 * n))
    M[:n, :n] = -A
    M[:n, n:] = G @ G.T
    M[n:, n:] = A.T
    E = linalg.expm(M * dt)
    Ad = E[n:, n:].T
    Qd = Ad @ E[:n, n:]
    return Ad, 0.5 * (Qd + Qd.T)


def design(p: QuarterCarParams, *, fs: float, settings: KalmanSettings | None = None,
           a_s=None, a_u=None) -> KalmanDesign:
    """Resolve the settings, build, discretise and solve the steady-state Kalman filter.

    Parameters
    ----------
    p : QuarterCarParams
        The estimator's model of the car.
    fs : float
        Sample rate, Hz.
    settings : KalmanSettings, optional
    a_s, a_u : array_like, optional
        The record's accelerations, m/s^2: needed when a noise level or a
        disturbance level is left ``None`` (derived from them).

    Returns
    -------
    KalmanDesign

    Raises
    ------
    UnobservableError
        When a marginal mode of the augmented model is invisible to the measurements.
    UsageError
        When a level must be derived but no accelerations are given.
    """
    from scipy import signal
    if not (isinstance(fs, (int, float)) and math.isfinite(fs) and fs > 0):
        raise UsageError(f"sample rate fs must be positive and finite, got {fs!r} Hz")
    s = settings if settings is not None else KalmanSettings()
    derived: dict[str, Any] = {}
    need = [n for n in ("noise_a_s", "noise_a_u", "road_scale", "fd_scale") if getattr(s, n) is None]
    if need and (a_s is None or a_u is None):
        raise UsageError(f"Kalman settings {', '.join(need)} are derived from a record: pass its "
                         "a_s and a_u, or give them explicitly")
    if a_s is not None:
        a_s = np.asarray(a_s, dtype=float)
        a_u = np.asarray(a_u, dtype=float)
    ns, nu = s.noise_a_s, s.noise_a_u
    if ns is None:
        ns = max(noise_floor(a_s, fs=fs), 1e-6 * float(np.std(a_s)), 1e-9)
        derived["noise_a_s"] = ns
    if nu is None:
        nu = max(noise_floor(a_u, fs=fs), 1e-6 * float(np.std(a_u)), 1e-9)
        derived["noise_a_u"] = nu
    s = replace(s, noise_a_s=ns, noise_a_u=nu)
    if s.road_scale is None or s.fd_scale is None:
        road, fd = fit_intensities(p, replace(s, road_scale=1.0, fd_scale=1.0), a_s, a_u,
                                   fs=fs, noise=(ns, nu),
                                   band=tuple(s.level_band_hz))
        if s.road_scale is None:
            derived["road_scale"] = road
            s = replace(s, road_scale=road)
        if s.fd_scale is None:
            # keep a floor so a record without F_d still gives a well-posed design
            fd = max(fd, 1e-3 * s.road_scale * p.k_u)
            derived["fd_scale"] = fd
            s = replace(s, fd_scale=fd)
    aug = augment(p, s, fs, float(s.road_scale), float(s.fd_scale))
    C = np.vstack([aug.Cm, aug.Ca])
    check_observable(aug.A, C, aug.states)
    dt = 1.0 / fs
    Ad, Qd = _van_loan(aug.A, aug.G, dt)
    Bd = signal.cont2discrete((aug.A, aug.Bc, C, np.zeros((C.shape[0], 1))), dt, method="zoh")[1]
    D = np.vstack([aug.Dm, np.zeros((aug.Ca.shape[0], 1))])
    R = np.diag(np.square([ns, nu, *aug.anchor_std]))
    # solve in equilibrated coordinates (states span m, N and m/s^2)
    T = np.sqrt(np.maximum(np.diag(Qd), 0.0))
    T[T == 0] = 1.0
    T = np.maximum(T, 1e-12 * T.max())
    Ads = Ad / T[:, None] * T[None, :]
    Cs = C * T[None, :]
    Qs = Qd / np.outer(T, T)
    try:
        Ps = linalg.solve_discrete_are(Ads.T, Cs.T, Qs, R)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise UnobservableError(f"Kalman estimator: the discrete Riccati equation has no "
                                f"stabilising solution ({exc}); the augmentation is not detectable") from None
    Ks = Ps @ Cs.T @ np.linalg.inv(Cs @ Ps @ Cs.T + R)
    P = Ps * np.outer(T, T)
    K = Ks * T[:, None]
    meas = ("a_s", "a_u") + tuple(f"anchor_{a}" for a in aug.anchor_names)
    return KalmanDesign(s, p, float(fs), aug.states, meas, Ad, Bd, C, D, Qd, R, K,
                        0.5 * (P + P.T), aug.H, derived)
