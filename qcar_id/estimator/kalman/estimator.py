"""The Kalman estimator: batch, streaming, fixed-lag and smoothed forms.

:class:`KalmanEstimator` runs a :class:`~.design.KalmanDesign`;
:func:`kalman_for_record` derives its ``None`` levels from the record it runs
on; :class:`SmoothedKalman` is its offline (smoothed) form with the batch
interface of every estimator.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import numpy as np
from scipy import linalg

from ...errors import RecordError, UsageError
from ...params import QuarterCarParams
from ...records import Record
from ..base import check_inputs
from .design import design
from .settings import ESTIMATES, KalmanSettings

__all__ = ["KalmanEstimator", "SmoothedKalman", "kalman_for_record"]

class _Modal:
    """A discrete linear recursion ``x[k+1] = M x[k] + G u[k]`` run over whole records.

    ``M`` is balanced (``scipy.linalg.matrix_balance``, a diagonal similarity
    ``S``: the states span m, N and m/s^2, so ``M`` spans about 1e8) and split
    into modes, each a first-order :func:`scipy.signal.lfilter` recursion:
    independent modes (one of each conjugate pair) when the eigenvector
    matrix of ``S^-1 M S`` is well conditioned (condition number <=
    ``cond_limit``, so round-off stays near 1e-11), otherwise the triangular
    modes of the complex Schur form ``Z T Z^H`` (``Z`` unitary), solved from
    the last, each driven by the input and the modes already solved.
    """

    def __init__(self, M: np.ndarray, G: np.ndarray, cond_limit: float) -> None:
        _, (sc, _) = linalg.matrix_balance(M, permute=False, separate=True)
        Mb = M / sc[:, None] * sc[None, :]
        Gb = G / sc[:, None]
        lam, V = np.linalg.eig(Mb)
        if np.linalg.cond(V) <= cond_limit:
            keep = lam.imag >= 0
            wgt = np.where(lam.imag > 0, 2.0, 1.0)[keep]  # a pair contributes 2 Re(.)
            self.T = None
            self.lam = lam[keep]
            self.ZG = np.linalg.solve(V, Gb)[keep]
            self.Z = sc[:, None] * V[:, keep] * wgt[None, :]
        else:
            T, Z = linalg.schur(Mb, output="complex")
            self.T = T
            self.lam = np.diag(T).copy()
            self.ZG = Z.conj().T @ Gb
            self.Z = sc[:, None] * Z

    def run(self, u: np.ndarray, out: np.ndarray | None = None, delay: bool = True) -> np.ndarray:
        """States (or ``out @ x``) over the record from ``x = 0``; ``u`` is (inputs, N).

        ``delay=True``: ``x[k]`` before input ``k`` (``x[0] = 0``);
        ``delay=False``: ``x[k] = M x[k-1] + G u[k]`` (input ``k`` included).
        """
        from scipy import signal
        drive = self.ZG @ u                       # modes x N complex
        T, lam = self.T, self.lam
        q = np.empty_like(drive)
        m = lam.size
        b = [0.0, 1.0] if delay else [1.0]
        for i in range(m - 1, -1, -1):
            di = drive[i]
            if T is not None and i < m - 1:
                c = T[i, i + 1:] @ q[i + 1:]       # coupling: M acts on the previous state
                if delay:
                    di = di + c
                else:
                    di = di.copy()
                    di[1:] += c[:-1]
            q[i] = signal.lfilter(b, [1.0, -lam[i]], di)
        Z = self.Z if out is None else out @ self.Z
        return (Z @ q).real


# --- the estimator ----------------------------------------------------------

class KalmanEstimator:
    """Steady-state Kalman estimator of ``w``, ``w'``, ``F_t``, ``F_d`` from ``a_s``, ``a_u``.

    Same interface as the open-loop estimator: :meth:`estimate` (batch, from
    the prior mean), :meth:`step` / :meth:`reset` (streaming).

    Parameters
    ----------
    params : QuarterCarParams
        The estimator's model of the car.
    fs : float
        Sample rate, Hz.
    settings : KalmanSettings, optional
    a_s, a_u : array_like, optional
        Accelerations to derive ``None`` levels from (see :func:`design`).

    Examples
    --------
    >>> from qcar_id.params import QuarterCarParams
    >>> s = KalmanSettings(road_scale=1e-3, fd_scale=50.0, noise_a_s=0.01, noise_a_u=0.04)
    >>> est = KalmanEstimator(QuarterCarParams.preset("thesis"), fs=1000.0, settings=s)
    >>> est.step(0.0, 0.0)
    (0.0, 0.0, 0.0, 0.0)
    """

    name = "kalman"
    #: Largest eigenvector condition number for the independent-mode batch form.
    _EIG_COND_LIMIT = 1e5

    def __init__(self, params: QuarterCarParams, *, fs: float,
                 settings: KalmanSettings | None = None, a_s=None, a_u=None) -> None:
        self.design = design(params, fs=fs, settings=settings, a_s=a_s, a_u=a_u)
        self.params = params
        self.fs = float(fs)
        self.settings = self.design.settings
        d = self.design
        n = d.Ad.shape[0]
        ny = 2  # the pseudo-measurements are always zero: they drop out of the input
        IKC = np.eye(n) - d.K @ d.C
        Km = d.K[:, :ny]
        KD = d.K @ d.D                                  # n x 1 (F_c into the innovation)
        # prior x-[k] -> posterior x+[k] = IKC x- + Km y - KD F_c;  x-[k+1] = Ad x+ + Bd F_c
        # outputs: the estimates, then the bias states when there are any
        Hx = d.H
        self._out_names = ESTIMATES
        if self.settings.bias:
            Hx = np.vstack([d.H, np.eye(n)[-2:]])
            self._out_names = ESTIMATES + ("bias_a_s", "bias_a_u")
        self._Phi = d.Ad @ IKC
        self._Gam = np.hstack([d.Ad @ Km, d.Bd - d.Ad @ KD])     # inputs [a_s, a_u, F_c]
        self._Hc = Hx @ IKC
        self._Dc = np.hstack([Hx @ Km, -Hx @ KD])
        # streaming: one product [z; x-next] = M [x-; a_s; a_u; F_c]
        self._M = np.block([[self._Hc[:4], self._Dc[:4]], [self._Phi, self._Gam]])
        self._n = n
        # batch: the same recursion in modal form (see _Modal)
        self._fwd = _Modal(self._Phi, self._Gam, self._EIG_COND_LIMIT)
        self._IKC, self._Km, self._KD = IKC, Km, KD
        self._Hx = Hx
        self._bwd: _Modal | None = None
        # fixed lag L: z[k] = Hx x-[k] + sum_j W_j nu[k+j], W_j = Hx P (Phi^T)^j C^T S^-1
        # (the Bryson-Frazier smoother truncated after L future innovations)
        self._lag = int(round(self.settings.lag_s * self.fs))
        if self._lag:
            L, ny = self._lag, d.C.shape[0]
            M = d.C.T @ np.linalg.inv(d.C @ d.P @ d.C.T + d.R)
            HP = Hx @ d.P
            W = np.empty((L + 1, Hx.shape[0], ny))
            for j in range(L + 1):
                W[j] = HP @ M
                M = self._Phi.T @ M
            self._W = W
            # streaming: nu = [y; 0] - C x- - D F_c, Hx x-, and x-next from one product
            Sel = np.zeros((ny, 3))
            Sel[0, 0] = Sel[1, 1] = 1.0
            Sel[:, 2:3] = -d.D
            self._Mlag = np.block([[-d.C, Sel], [d.H, np.zeros((4, 3))], [self._Phi, self._Gam]])
            self._Wflat = np.ascontiguousarray(W[:, :4, :].transpose(1, 0, 2).reshape(4, -1))
        self.reset()

    # --- batch --------------------------------------------------------
    def _check(self, a_s, a_u, F_c):
        a_s, a_u, F_c = check_inputs(a_s, a_u, F_c)
        return np.vstack([a_s, a_u, np.zeros_like(a_s) if F_c is None else F_c])

    def _innovations(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Prior states ``x-[k]`` (n x N) and innovations ``nu = [y; 0] - C x- - D F_c``."""
        d = self.design
        xm = self._fwd.run(u)
        y = np.zeros((d.C.shape[0], u.shape[1]))
        y[:2] = u[:2]
        return xm, y - d.C @ xm - d.D @ u[2:3]

    def states(self, a_s, a_u, F_c=None) -> np.ndarray:
        """Prior state estimates ``x-[k]`` (before sample ``k``).

        Parameters
        ----------
        a_s, a_u : array_like
            Sprung and unsprung mass accelerations, m/s^2, 1-D of one length.
        F_c : array_like, optional
            Control force, N (default zero).

        Returns
        -------
        ndarray
            Shape ``(N, n)``, columns :attr:`KalmanDesign.states` (SI units:
            m, m/s, N, m/s^2 by state).
        """
        return self._fwd.run(self._check(a_s, a_u, F_c)).T

    def estimate(self, a_s, a_u, F_c=None) -> dict[str, np.ndarray]:
        """Run whole records from the prior mean (batch form; streaming state untouched).

        Parameters
        ----------
        a_s, a_u : array_like
            Sprung and unsprung mass accelerations, m/s^2, 1-D of one length.
        F_c : array_like, optional
            Control force, N (default zero).

        Returns
        -------
        dict of str to ndarray
            ``w`` (m), ``w_dot`` (m/s), ``F_t`` (N, dynamic tire force),
            ``F_d`` (N), and the bias estimates ``bias_a_s``, ``bias_a_u``
            (m/s^2) when the design has bias states; posterior estimates at
            each sample, as :meth:`step` returns them.
        """
        u = self._check(a_s, a_u, F_c)
        if self._lag:
            return self._fixed_lag(u)
        z = self._fwd.run(u, out=self._Hc) + self._Dc @ u
        return {name: z[i] for i, name in enumerate(self._out_names)}

    def _fixed_lag(self, u: np.ndarray) -> dict[str, np.ndarray]:
        from scipy import signal
        xm, nu = self._innovations(u)
        z = self._Hx @ xm
        N = u.shape[1]
        # sum_j W_j nu[k+j]: a causal FIR on the time-reversed innovations
        # (innovations past the end are zero: there the smoother's lam is zero)
        rev = nu[:, ::-1]
        for o in range(z.shape[0]):
            acc = np.zeros(N)
            for c in range(nu.shape[0]):
                acc += signal.oaconvolve(rev[c], self._W[:, o, c])[:N]
            z[o] += acc[::-1]
        return {name: z[i] for i, name in enumerate(self._out_names)}

    def smooth(self, a_s, a_u, F_c=None) -> dict[str, np.ndarray]:
        """Offline estimates: the steady-state fixed-interval smoother (batch only).

        Uses the whole record, future samples included, so it is not a
        real-time estimator; it removes the filter's lag and most of its
        low-frequency error (on the reference rig record ``w`` improves from
        about -12 to -21 dB, ``F_t`` from -18 to -22 dB).  It equals the
        Rauch-Tung-Striebel smoother, computed in the Bryson-Frazier form that
        needs no inverse of ``P`` (ill-conditioned across m, N and m/s^2):
        ``x^s[k] = x-[k] + P lam[k]``, ``lam[k] = C^T S^-1 nu[k] + Phi^T lam[k+1]``
        with the innovation ``nu``, ``S = C P C^T + R`` and the closed-loop
        ``Phi = Ad (I - K C)``, run backward in modal form.

        Parameters
        ----------
        a_s, a_u : array_like
            Sprung and unsprung mass accelerations, m/s^2, 1-D of one length.
        F_c : array_like, optional
            Control force, N (default zero).

        Returns
        -------
        dict of str to ndarray
            As :meth:`estimate`.
        """
        u = self._check(a_s, a_u, F_c)
        d = self.design
        xm, nu = self._innovations(u)                           # x-[k], n x N; innovations
        if self._bwd is None:
            S = d.C @ d.P @ d.C.T + d.R
            self._CS = d.C.T @ np.linalg.inv(S)
            self._bwd = _Modal(self._Phi.T, self._CS, self._EIG_COND_LIMIT)
            self._HP = self._Hx @ d.P
        # lam[k] = Phi^T lam[k+1] + C^T S^-1 nu[k]: a recursion in reversed time
        corr = self._bwd.run(nu[:, ::-1], out=self._HP, delay=False)[:, ::-1]
        z = self._Hx @ xm + corr
        return {name: z[i] for i, name in enumerate(self._out_names)}

    # --- streaming ----------------------------------------------------
    @property
    def n_states(self) -> int:
        """Number of filter states (the car's and the shaping filters')."""
        return self._n

    @property
    def step_matrix(self) -> np.ndarray:
        """The streaming form, read-only: ``[z; x-[k+1]] = M [x-[k]; a_s; a_u; F_c]``, with
        ``z`` the estimates ``(w, w_dot, F_t, F_d)`` (m, m/s, N, N) and ``x-`` the prior
        state (:attr:`n_states` values, SI by state, ``design.states``)."""
        m = self._M.view()
        m.flags.writeable = False
        return m

    def predict(self, F_c: float = 0.0) -> tuple[float, float, float, float]:
        """Advance one sample without a measurement (a lost sample): the prior through the model.

        Parameters
        ----------
        F_c : float
            Control force of this sample, N.

        Returns
        -------
        (w, w_dot, F_t, F_d) : tuple of float
            m, m/s, N, N: the model's prediction from the prior ``x-[k]`` (no correction),
            which then becomes ``x-[k+1] = Ad x-[k] + Bd F_c``.
        """
        d, n, v = self.design, self._n, self._v
        x = v[:n]
        z = d.H[:4] @ x
        v[:n] = d.Ad @ x + d.Bd[:, 0] * F_c
        return float(z[0]), float(z[1]), float(z[2]), float(z[3])

    def reset(self) -> None:
        """Return the streaming state to the prior mean (zero)."""
        self._v = np.zeros(self._n + 3)
        if self._lag:
            L1, ny = self._lag + 1, self.design.C.shape[0]
            # each ring written twice, so the last L+1 entries are one contiguous slice
            self._nu = np.zeros((2 * L1, ny))
            self._hx = np.zeros((2 * L1, 4))
            self._k = 0

    def step(self, a_s: float, a_u: float, F_c: float = 0.0) -> tuple[float, float, float, float]:
        """Advance one sample (streaming form, O(1): one matrix-vector product).

        Parameters
        ----------
        a_s, a_u : float
            Accelerations of this sample, m/s^2.
        F_c : float
            Control force, N.

        Returns
        -------
        (w, w_dot, F_t, F_d) : tuple of float
            m, m/s, N, N (posterior estimates at this sample).  With a fixed lag
            of ``L`` samples: the estimates of the sample ``L`` calls earlier
            (NaN during the first ``L`` calls).
        """
        if self._lag:
            return self._step_lag(a_s, a_u, F_c)
        v = self._v
        n = self._n
        v[n] = a_s
        v[n + 1] = a_u
        v[n + 2] = F_c
        r = self._M @ v
        v[:n] = r[4:]
        return float(r[0]), float(r[1]), float(r[2]), float(r[3])

    def _step_lag(self, a_s: float, a_u: float, F_c: float) -> tuple[float, float, float, float]:
        v = self._v
        n = self._n
        v[n] = a_s
        v[n + 1] = a_u
        v[n + 2] = F_c
        r = self._Mlag @ v
        ny = self._nu.shape[1]
        L1 = self._lag + 1
        i = self._k % L1
        self._nu[i] = self._nu[i + L1] = r[:ny]
        self._hx[i] = self._hx[i + L1] = r[ny:ny + 4]
        v[:n] = r[ny + 4:]
        self._k += 1
        if self._k < L1:
            return (math.nan,) * 4
        j = self._k % L1          # oldest entry of the window: sample k - L
        z = self._hx[j] + self._Wflat @ self._nu[j:j + L1].reshape(-1)
        return float(z[0]), float(z[1]), float(z[2]), float(z[3])

    @classmethod
    def for_record(cls, record: Record, params: QuarterCarParams,
                   settings: KalmanSettings | None = None) -> KalmanEstimator:
        """:func:`kalman_for_record`: the levels left ``None`` derived from ``record``."""
        return kalman_for_record(record, params, settings)

    def settings_dict(self) -> dict[str, Any]:
        """The resolved settings and derived levels, for result documents."""
        return self.design.summary()

    def describe(self) -> str:
        """One line for reports."""
        return self.settings.describe()


#: The settings derived from the accelerations, by the parameter that sets each.
_DERIVED = ("noise_a_s", "noise_a_u", "road_scale", "fd_scale")


def kalman_for_record(record: Record, params: QuarterCarParams,
                      settings: KalmanSettings | None = None) -> KalmanEstimator:
    """A Kalman estimator whose ``None`` levels are derived from ``record``'s accelerations.

    Parameters
    ----------
    record : Record
        Needs ``a_s`` and ``a_u``, m/s^2; their spectra give every level of
        ``settings`` left ``None`` (:func:`~.design.design`).
    params : QuarterCarParams
        The estimator's model of the car (SI units).
    settings : KalmanSettings, optional
        Defaults when ``None``.

    Returns
    -------
    KalmanEstimator

    Raises
    ------
    RecordError
        The record lacks ``a_s`` or ``a_u``, or a level must be derived from
        an acceleration that is constant (no spectrum to derive it from).
    """
    a_s, a_u = record.require("a_s", "a_u", purpose="the Kalman estimator")
    s = settings if settings is not None else KalmanSettings()
    need = [k for k in _DERIVED if getattr(s, k) is None]
    if need:
        for name, a in (("a_s", a_s), ("a_u", a_u)):
            a = np.asarray(a, dtype=float)
            if a.size and np.ptp(a) == 0:
                raise RecordError.naming(
                    f"{record.label}: {name} is constant ({float(a[0]):g} m/s^2 in all {a.size} "
                    f"samples): the Kalman estimator derives its levels ({', '.join(need)}) from "
                    "the acceleration spectra; give them explicitly "
                    f"({' '.join('{' + k + '}' for k in need)})", *need)
    s = _noise_below_lowpass(record, s, a_s, a_u)
    return KalmanEstimator(params, fs=record.sample_rate_hz, settings=s, a_s=a_s, a_u=a_u)


def _noise_below_lowpass(record: Record, s: KalmanSettings, a_s, a_u) -> KalmanSettings:
    """Noise levels of accelerations low-passed on import (channel attribute ``lowpass_hz``,
    as ``qcar-id import`` writes it): the floor just below the corner, not near Nyquist.

    Accelerations derived from encoders are low-passed before the derivative; the band near
    the Nyquist frequency then holds nothing (1e-7 m/s^2 on the tabletop rig of issue 27), and a
    filter told that the accelerometers are that exact follows every sample, model error and
    all, and diverges.  What is left of the noise is below the corner: the floor is measured at
    0.8-0.98 of it (:func:`~.tuning.noise_floor`) and taken as white over the record's band.
    """
    from .tuning import noise_floor

    fs = record.sample_rate_hz
    out = {}
    for name, a, field_ in (("a_s", a_s, "noise_a_s"), ("a_u", a_u, "noise_a_u")):
        fc = record.channel_attrs.get(name, {}).get("lowpass_hz")
        if getattr(s, field_) is not None or fc is None or not 0 < float(fc) < 0.8 * fs / 2:
            continue
        r = float(fc) / (fs / 2)
        try:
            n = noise_floor(np.asarray(a, dtype=float), fs=fs, band=(0.8 * r, 0.98 * r))
        except UsageError:  # too few bins below the corner: the design's own floor
            continue
        out[field_] = max(n, 1e-6 * float(np.std(a)), 1e-9)
    return replace(s, **out) if out else s


class SmoothedKalman:
    """The offline (fixed-interval smoothed) form of a :class:`KalmanEstimator`, batch only."""

    name = "kalman-smoother"

    def __init__(self, est: KalmanEstimator) -> None:
        self.kalman = est

    @property
    def settings(self) -> KalmanSettings:
        """The filter's resolved settings."""
        return self.kalman.settings

    def estimate(self, a_s, a_u, F_c=None) -> dict[str, np.ndarray]:
        """:meth:`KalmanEstimator.smooth` (uses the whole record: not real time).

        Parameters
        ----------
        a_s, a_u : array_like
            Accelerations, m/s^2.
        F_c : array_like, optional
            Control force, N.

        Returns
        -------
        dict of str to ndarray
            ``w`` (m), ``w_dot`` (m/s), ``F_t``, ``F_d`` (N) and the bias
            estimates (m/s^2).
        """
        return self.kalman.smooth(a_s, a_u, F_c)

    def settings_dict(self) -> dict[str, Any]:
        d = self.kalman.settings_dict()
        d["smoothed"] = True
        return d

    def describe(self) -> str:
        return self.kalman.describe() + ", smoothed offline (RTS)"
