"""Closed-loop disturbance estimator: a steady-state Kalman filter (thesis sec. 6.2).

The thesis ends by recommending a closed-loop, disturbance-accommodating
observer in place of its open-loop inverse model, whose pseudo-integrators
drift at low frequency.  This module is that observer: the two-port quarter
car (:func:`qcar_id.model.state_space`) augmented with models of the unknown
inputs, driven by white noise, with a steady-state Kalman gain.

Augmented continuous state ``x = [x_s, v_s, x_u, v_u, r..., f..., b_s, b_u]``:

* ``r`` -- the road shaping filter, output ``w = C_r r`` and ``w' = C_r A_r r``
  (relative degree >= 2, so ``w'`` is the exact derivative of ``w``).
  Choices (:attr:`KalmanSettings.road`): ``"bandpass"`` (the thesis's 6-pole
  band-pass Butterworth), ``"second-order"`` (``w = g/(s^2 + 2 zeta w0 s + w0^2)``
  white noise), ``"iso8608"`` (class and speed), ``"random-walk"`` (``w''``
  white: ``w'`` a random walk), or any :class:`~qcar_id.excitation.ShapingFilter`
  (e.g. :func:`fit_road_filter` of a record that measures ``w``).
* ``f`` -- the disturbance force ``F_d``: the thesis's 4-pole Butterworth
  low-pass (``"lowpass"``, the default), a first-order Gauss-Markov process
  (``"markov"``; with a high corner it absorbs model error), a random walk, a
  given shaping filter, or absent (``"none"``).
* ``b_s, b_u`` -- accelerometer biases, slow random walks.

Measurements: ``a_s``, ``a_u`` (the accelerometers, biases included) and,
where the model leaves a level unobservable, weak *pseudo-measurements*
``0 = w + v`` and ``0 = F_d + v`` (see below).  ``F_c`` is a known input.

The system is discretised at the record's rate exactly: the state transition
by the matrix exponential (zero-order hold on ``F_c``,
``scipy.signal.cont2discrete``) and the process noise by Van Loan's method.
The steady-state gain comes from ``scipy.linalg.solve_discrete_are``.

Observability.  Accelerometers cannot see levels: a constant ``w`` moves the
whole car rigidly (every spring and damper force unchanged) and a constant
``F_d`` only deflects the springs statically.  So a road model with an
integrator (``"random-walk"``) leaves absolute ``w`` unobservable, and a
random-walk ``F_d`` leaves its mean unobservable.  The design anchors such a
level by a pseudo-measurement that pulls it weakly toward zero mean (standard
deviation :attr:`KalmanSettings.w_anchor_m`, :attr:`KalmanSettings.fd_anchor_n`),
which makes the mode observable with a long time constant.  Without an
anchor the design raises :class:`UnobservableError` naming the mode.
Stationary road models (band-pass, second-order, ISO 8608 with its
low-frequency pole) and the Gauss-Markov ``F_d`` need no anchor.

Tuning (:class:`KalmanSettings`, every field overridable).  ``None`` fields
are derived from the record: the accelerometer noise from the flat floor of
each acceleration spectrum near the Nyquist frequency (:func:`noise_floor`),
the RMS of the road and of ``F_d`` by fitting the model's acceleration
spectra to the measured ones (non-negative least squares,
:func:`fit_intensities`).

Two forms, one truth: :meth:`KalmanEstimator.estimate` runs whole arrays
through the closed-loop steady-state filter in modal form (balanced; one
first-order ``scipy.signal.lfilter`` recursion per mode, or the complex
Schur form when the modes are ill conditioned), and
:meth:`KalmanEstimator.step` advances one sample with one matrix-vector
product.  Both start from the prior mean (zero) and agree to 1e-9 (tests).
:meth:`KalmanEstimator.smooth` is the offline fixed-interval smoother
(batch only: it uses future samples).

Results (true parameters, defaults, 5 s skipped, Eq. 5.1): on the reference
rig record ``w`` -11.9, ``w'`` -31.9, ``F_t`` -18.2 dB against -8.4, -20.8,
-12.8 dB for the open-loop estimator at its defaults; smoothed -21.1, -35.7,
-22.0 dB.  See README, "The closed-loop estimator".
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from typing import Any

import numpy as np
from scipy import linalg, optimize, signal

from ..errors import UsageError
from ..estimator.openloop import check_inputs
from ..excitation import ShapingFilter, fd_lowpass, iso8608_road, w_bandpass
from ..model import OUTPUTS, state_space
from ..params import QuarterCarParams

__all__ = [
    "ESTIMATES",
    "FD_MODELS",
    "ROAD_MODELS",
    "KalmanDesign",
    "KalmanEstimator",
    "KalmanSettings",
    "UnobservableError",
    "design",
    "fit_intensities",
    "fit_road_filter",
    "noise_floor",
    "settings_from_dict",
]

#: Estimates returned by :meth:`KalmanEstimator.step` (and the main ones of the batch form).
ESTIMATES: tuple[str, ...] = ("w", "w_dot", "F_t", "F_d")
#: Road (``w``) models.
ROAD_MODELS: tuple[str, ...] = ("bandpass", "second-order", "iso8608", "random-walk")
#: Disturbance-force models.
FD_MODELS: tuple[str, ...] = ("lowpass", "markov", "random-walk", "none")


class UnobservableError(UsageError):
    """The chosen augmentation has a mode the measurements cannot see (exit 2)."""


def _pos(name: str, v, unit: str, *, allow_none: bool = False, allow_zero: bool = False) -> None:
    if v is None and allow_none:
        return
    ok = isinstance(v, (int, float)) and math.isfinite(v) and (v >= 0 if allow_zero else v > 0)
    if not ok:
        need = ">= 0" if allow_zero else "> 0"
        raise UsageError(f"Kalman setting {name} must be finite and {need}{' ' + unit if unit else ''}, got {v!r}")


@dataclass(frozen=True)
class KalmanSettings:
    """Settings of the closed-loop (Kalman) estimator.

    ``None`` means "derive from the record" (see the module docstring).
    The default shapes are the thesis's excitation models (sec. 4.4): the road
    a 0.5-15 Hz 6-pole band-pass Butterworth, ``F_d`` a 2 Hz 4-pole low-pass
    Butterworth; their levels and the accelerometer noise are derived from the
    record's accelerations.  For another road give its class and speed
    (``road="iso8608"``), or a filter fitted to a record that measures ``w``
    (:func:`fit_road_filter`)."""

    road: str = "bandpass"
    """Road model: ``"bandpass"``, ``"second-order"``, ``"iso8608"`` or
    ``"random-walk"`` (ignored when :attr:`road_filter` is given)."""
    road_filter: ShapingFilter | None = None
    """An explicit road shaping filter from white noise to ``w`` (m), e.g. from
    :func:`fit_road_filter`; its own gain is ignored, :attr:`road_scale` sets it."""
    band_hz: tuple[float, float] = (0.5, 15.0)
    """Pass band of the ``"bandpass"`` road, Hz."""
    band_order: int = 6
    """Total order of the ``"bandpass"`` road (even, >= 4)."""
    road_f0_hz: float = 3.0
    """Natural frequency of the ``"second-order"`` road, Hz."""
    road_zeta: float = 0.7
    """Damping ratio of the ``"second-order"`` road (dimensionless)."""
    iso_class: str = "C"
    """ISO 8608 road class A-H of the ``"iso8608"`` road."""
    speed_m_s: float = 20.0
    """Vehicle speed of the ``"iso8608"`` road, m/s."""
    road_scale: float | None = None
    """Level of the road model.  Stationary models: RMS of ``w``, m.
    ``"random-walk"``: intensity of the white noise driving ``w''``,
    m/s^2/sqrt(Hz) (two-sided).  ``None``: fitted to the acceleration spectra."""
    fd: str = "lowpass"
    """Disturbance-force model: ``"lowpass"`` (the thesis's Butterworth low-pass),
    ``"markov"`` (first-order Gauss-Markov), ``"random-walk"`` or ``"none"``
    (ignored when :attr:`fd_filter` is given)."""
    fd_filter: ShapingFilter | None = None
    """An explicit ``F_d`` shaping filter from white noise to ``F_d`` (N); its gain
    is ignored, :attr:`fd_scale` sets it."""
    fd_corner_hz: float = 2.0
    """Corner frequency of the ``"lowpass"`` and ``"markov"`` ``F_d`` models, Hz."""
    fd_order: int = 4
    """Order of the ``"lowpass"`` ``F_d`` model (Butterworth)."""
    fd_scale: float | None = None
    """Level of the ``F_d`` model.  Stationary models: RMS of ``F_d``, N.
    ``"random-walk"``: intensity of the white noise driving ``F_d'``, N/sqrt(s).
    ``None``: fitted to the acceleration spectra."""
    bias: bool = True
    """Estimate a slowly drifting bias on each accelerometer."""
    bias_drift: float = 1e-3
    """Random-walk intensity of each accelerometer bias, m/s^2/sqrt(s)."""
    noise_a_s: float | None = None
    """Standard deviation of the white noise on ``a_s``, m/s^2 (``None``: from the
    record's spectral floor, :func:`noise_floor`)."""
    noise_a_u: float | None = None
    """Standard deviation of the white noise on ``a_u``, m/s^2 (``None``: from the
    record's spectral floor)."""
    w_anchor_m: float | None = None
    """Standard deviation of the pseudo-measurement ``w = 0``, m; ``None``: 0.01 m
    (the wheel pan stays within about a centimetre of its mean) when the road
    model has an integrator (``"random-walk"``), none otherwise; 0: none."""
    fd_anchor_n: float | None = None
    """Standard deviation of the pseudo-measurement ``F_d = 0``, N; ``None``: 1e4 N
    for a random-walk ``F_d``, none otherwise; 0: none."""
    static_load_n: float | None = None
    """Static wheel load for the lift-off flag, N (``None``: ``(m_s + m_u) g``)."""
    lag_s: float = 0.0
    """Fixed-lag smoothing, s: the estimate of each sample also uses the samples up to
    ``lag_s`` later (the streaming form answers ``lag_s`` late); 0: the filter."""

    def __post_init__(self) -> None:
        if self.road_filter is None and self.road not in ROAD_MODELS:
            raise UsageError(f"unknown road model {self.road!r}; use {', '.join(ROAD_MODELS)}")
        if self.fd_filter is None and self.fd not in FD_MODELS:
            raise UsageError(f"unknown F_d model {self.fd!r}; use {', '.join(FD_MODELS)}")
        lo, hi = self.band_hz
        if not (0 < lo < hi):
            raise UsageError(f"Kalman setting band_hz must satisfy 0 < lo < hi Hz, got {self.band_hz!r}")
        if not (isinstance(self.fd_order, int) and 1 <= self.fd_order <= 8):
            raise UsageError(f"Kalman setting fd_order must be an integer 1..8, got {self.fd_order!r}")
        if self.band_order % 2 or self.band_order < 4:
            raise UsageError(f"Kalman setting band_order must be even and >= 4, got {self.band_order!r}")
        _pos("road_f0_hz", self.road_f0_hz, "Hz")
        _pos("road_zeta", self.road_zeta, "")
        _pos("speed_m_s", self.speed_m_s, "m/s")
        _pos("road_scale", self.road_scale, "", allow_none=True)
        _pos("fd_corner_hz", self.fd_corner_hz, "Hz")
        _pos("fd_scale", self.fd_scale, "", allow_none=True, allow_zero=True)
        _pos("bias_drift", self.bias_drift, "m/s^2/sqrt(s)")
        _pos("noise_a_s", self.noise_a_s, "m/s^2", allow_none=True)
        _pos("noise_a_u", self.noise_a_u, "m/s^2", allow_none=True)
        _pos("w_anchor_m", self.w_anchor_m, "m", allow_none=True, allow_zero=True)
        _pos("fd_anchor_n", self.fd_anchor_n, "N", allow_none=True, allow_zero=True)
        _pos("static_load_n", self.static_load_n, "N", allow_none=True)
        _pos("lag_s", self.lag_s, "s", allow_zero=True)
        if self.iso_class.upper() not in "ABCDEFGH" or len(self.iso_class) != 1:
            raise UsageError(f"ISO 8608 road class must be one of A-H, got {self.iso_class!r}")

    def to_dict(self) -> dict[str, Any]:
        """The settings as a plain dict (explicit filters as their matrices)."""
        d = {}
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, ShapingFilter):
                v = {"A": v.A.tolist(), "B": v.B.tolist(), "C": v.C.tolist()}
            elif isinstance(v, tuple):
                v = list(v)
            d[f.name] = v
        return d

    def describe(self) -> str:
        """One line for reports."""
        road = "fitted road filter" if self.road_filter is not None else {
            "bandpass": f"{self.band_order}-pole band-pass road {self.band_hz[0]:g}-{self.band_hz[1]:g} Hz",
            "second-order": f"second-order road {self.road_f0_hz:g} Hz zeta {self.road_zeta:g}",
            "iso8608": f"ISO 8608 class {self.iso_class.upper()} road at {self.speed_m_s:g} m/s",
            "random-walk": "random-walk w'",
        }[self.road]
        fd = "given F_d filter" if self.fd_filter is not None else {
            "lowpass": f"{self.fd_order}-pole low-pass F_d {self.fd_corner_hz:g} Hz",
            "markov": f"Gauss-Markov F_d {self.fd_corner_hz:g} Hz",
            "random-walk": "random-walk F_d", "none": "no F_d"}[self.fd]
        lag = f", fixed lag {self.lag_s:g} s" if self.lag_s else ""
        return f"Kalman: {road}, {fd}{', bias states' if self.bias else ''}{lag}"


# --- disturbance models -----------------------------------------------------

def _unit_filter(f: ShapingFilter, stationary: bool) -> ShapingFilter:
    """Scale ``B`` so unit-intensity white noise gives unit output RMS (stationary)."""
    B = np.asarray(f.B, dtype=float).reshape(-1, 1)
    A = np.asarray(f.A, dtype=float)
    C = np.asarray(f.C, dtype=float).reshape(1, -1)
    if not stationary:
        return ShapingFilter(A, B / np.abs(B).max(), C)
    if np.max(np.linalg.eigvals(A).real) >= 0:
        raise UsageError("a stationary shaping filter must be stable")
    P = linalg.solve_continuous_lyapunov(A, -B @ B.T)
    return ShapingFilter(A, B / math.sqrt(float((C @ P @ C.T).item())), C)


def _road_filter(s: KalmanSettings, fs: float) -> tuple[ShapingFilter, bool]:
    """Unit-level road filter and whether it is stationary."""
    if s.road_filter is not None:
        f = s.road_filter
        stationary = bool(np.max(np.linalg.eigvals(np.asarray(f.A)).real) < 0)
    elif s.road == "bandpass":
        f, stationary = w_bandpass(s.band_hz, s.band_order), True
    elif s.road == "second-order":
        w0 = 2 * np.pi * s.road_f0_hz
        f = ShapingFilter(np.array([[0.0, 1.0], [-w0 * w0, -2 * s.road_zeta * w0]]),
                          np.array([[0.0], [1.0]]), np.array([[1.0, 0.0]]))
        stationary = True
    elif s.road == "iso8608":
        f, _ = iso8608_road(s.iso_class, s.speed_m_s, fs=fs)
        stationary = True
    else:  # random-walk w'
        f = ShapingFilter(np.array([[0.0, 1.0], [0.0, 0.0]]), np.array([[0.0], [1.0]]),
                          np.array([[1.0, 0.0]]))
        stationary = False
    if not f.relative_degree_ok:
        raise UsageError("the road shaping filter must have relative degree >= 2 so w' = C A x")
    return _unit_filter(f, stationary), stationary


def _fd_filter(s: KalmanSettings) -> tuple[ShapingFilter | None, bool]:
    if s.fd_filter is not None:
        f = s.fd_filter
        stationary = bool(np.max(np.linalg.eigvals(np.asarray(f.A)).real) < 0)
    elif s.fd == "none":
        return None, True
    elif s.fd == "lowpass":
        f, stationary = fd_lowpass(s.fd_corner_hz, s.fd_order), True
    elif s.fd == "markov":
        a = 2 * np.pi * s.fd_corner_hz
        f, stationary = ShapingFilter(np.array([[-a]]), np.array([[1.0]]), np.array([[1.0]])), True
    else:
        f, stationary = ShapingFilter(np.array([[0.0]]), np.array([[1.0]]), np.array([[1.0]])), False
    return _unit_filter(f, stationary), stationary


# --- the augmented continuous model ---------------------------------------

@dataclass(frozen=True)
class _Augmented:
    A: np.ndarray           # n x n
    G: np.ndarray           # n x m, unit-intensity white noise inputs [road, F_d, bias_s, bias_u]
    Bc: np.ndarray          # n x 1, F_c
    Cm: np.ndarray          # 2 x n, accelerometers a_s, a_u
    Dm: np.ndarray          # 2 x 1, F_c feedthrough
    H: np.ndarray           # 4 x n, estimates w, w_dot, F_t, F_d
    Ca: np.ndarray          # k x n, pseudo-measurement rows
    anchor_names: tuple[str, ...]
    anchor_std: tuple[float, ...]
    states: tuple[str, ...]
    noise_names: tuple[str, ...]


def _augment(p: QuarterCarParams, s: KalmanSettings, fs: float, road_scale: float,
             fd_scale: float) -> _Augmented:
    A4, B4, C4, D4 = state_space(p)
    rf, road_stat = _road_filter(s, fs)
    ff, fd_stat = _fd_filter(s)
    nr = rf.A.shape[0]
    nf = 0 if ff is None else ff.A.shape[0]
    nb = 2 if s.bias else 0
    n = 4 + nr + nf + nb
    sr, sf, sb = slice(4, 4 + nr), slice(4 + nr, 4 + nr + nf), slice(4 + nr + nf, n)
    A = np.zeros((n, n))
    A[:4, :4] = A4
    A[sr, sr] = rf.A
    U = np.zeros((3, n))   # augmented state -> car inputs [w, w_dot, F_d]
    U[0, sr] = rf.C
    U[1, sr] = rf.C @ rf.A
    noise = ["road"]
    G = np.zeros((n, 1 + (ff is not None) + nb))
    G[sr, 0:1] = rf.B * road_scale
    if ff is not None:
        A[sf, sf] = ff.A
        U[2, sf] = ff.C
        G[sf, 1:2] = ff.B * fd_scale
        noise.append("F_d")
    A[:4, :] += B4[:, :3] @ U
    if nb:
        G[sb.start, -2] = G[sb.start + 1, -1] = s.bias_drift
        noise += ["bias_a_s", "bias_a_u"]
    Bc = np.zeros((n, 1))
    Bc[:4, 0] = B4[:, 3]
    car_out = np.zeros((len(OUTPUTS), n))
    car_out[:, :4] = C4
    car_out += D4[:, :3] @ U
    iy = [OUTPUTS.index("a_s"), OUTPUTS.index("a_u")]
    Cm = car_out[iy].copy()
    if nb:
        Cm[0, sb.start] = Cm[1, sb.start + 1] = 1.0
    Dm = D4[iy, 3:4].copy()
    H = np.vstack([U[0], U[1], car_out[OUTPUTS.index("F_t")], U[2]])
    anchors, stds, rows = [], [], []
    wa = s.w_anchor_m if s.w_anchor_m is not None else (0.0 if road_stat else 0.01)
    if wa > 0:
        anchors.append("w")
        stds.append(float(wa))
        rows.append(U[0])
    fa = s.fd_anchor_n if s.fd_anchor_n is not None else (0.0 if fd_stat else 1e4)
    if fa > 0 and ff is not None:
        anchors.append("F_d")
        stds.append(float(fa))
        rows.append(U[2])
    Ca = np.array(rows).reshape(len(rows), n)
    states = (("x_s", "v_s", "x_u", "v_u") + tuple(f"road_{i}" for i in range(nr))
              + tuple(f"F_d_{i}" for i in range(nf)) + (("bias_a_s", "bias_a_u") if nb else ()))
    return _Augmented(A, G, Bc, Cm, Dm, H, Ca, tuple(anchors), tuple(stds), states, tuple(noise))


def _check_observable(A: np.ndarray, C: np.ndarray, states: tuple[str, ...]) -> None:
    """Eigenvector (PBH) test on the marginal and unstable modes of ``(A, C)``.

    A mode is unobservable when some eigenvector ``v`` of ``A`` has ``C v = 0``.
    Only modes with ``Re(lambda) >= -1e-6 |lambda|_max`` are tested: stable
    unobservable modes are harmless (the pair stays detectable).  Eigenvalues
    within ``1e-6 |lambda|_max`` of each other are tested together (the
    smallest singular value of ``C`` on an orthonormal basis of their
    eigenspace), which also covers Jordan blocks (a random walk's
    integrators: the eigenspace is the null space of ``A - lambda I``).
    The state is equilibrated first (columns of ``[A; C]``
    scaled to unit norm) so m, N and m/s^2 compare alike; the limit is
    ``1e-9`` of ``||C||``.
    """
    scale = np.linalg.norm(np.vstack([A, C]), axis=0)
    scale[scale == 0] = 1.0
    As = A / scale[None, :] * scale[:, None]
    Cs = C / scale[None, :]
    lam, V = np.linalg.eig(As)
    rate = np.abs(lam).max()
    cnorm = np.linalg.norm(Cs, 2)
    done = np.zeros(lam.size, dtype=bool)
    for k in np.argsort(-lam.real):
        if done[k] or lam[k].real < -1e-6 * rate:
            continue
        idx = np.flatnonzero(np.abs(lam - lam[k]) <= 1e-6 * rate)
        done[idx] = True
        # the eigenspace: null space of As - lambda I (a Jordan block has one vector)
        _, s, vh = np.linalg.svd(As - lam[k] * np.eye(lam.size))
        Q = vh[s <= 1e-13 * s[0]].conj().T  # exact integrators: ~1e-16 or 0
        if Q.shape[1] == 0:
            Q = V[:, [k]] / np.linalg.norm(V[:, k])
        _, sv, wh = np.linalg.svd(Cs @ Q)
        smin = sv[-1] if sv.size == Q.shape[1] else 0.0
        if smin > 1e-9 * cnorm:
            continue
        v = np.abs(Q @ wh[-1].conj())  # equilibrated: comparable across units
        names = [states[i] for i in np.argsort(v)[::-1][:5] if v[i] > 1e-3 * v.max()]
        hints = []
        if any(s.startswith("road") for s in names):
            hints.append("a constant w moves the whole car rigidly: set w_anchor_m > 0 "
                         "or use a stationary road model")
        if any(s.startswith("F_d") for s in names):
            hints.append("a constant F_d only deflects the springs: set fd_anchor_n > 0 "
                         "or use a stationary F_d model")
        li = lam[k]
        raise UnobservableError(
            "Kalman estimator: the augmented model has a mode at "
            f"{li.real:.3g}{li.imag:+.3g}j rad/s that a_s and a_u cannot see "
            f"(states {', '.join(names)}; |C v| = {smin / cnorm:.2g} of |C|, limit 1e-9)"
            + (": " + "; ".join(hints) if hints else "") + ".")


# --- deriving the tuning from a record ------------------------------------

def noise_floor(a, *, fs: float, band: tuple[float, float] = (0.8, 0.98)) -> float:
    """Standard deviation of the white noise on an acceleration, from its spectral floor.

    The median of the Welch PSD over ``band`` (fractions of the Nyquist
    frequency), where the car's response to the road and to ``F_d`` has
    mostly died out, times the noise bandwidth ``fs/2``.  On ``a_u`` the tire
    damper's path ``(b_u/m_u) w'`` still reaches the floor: on the thesis-like
    records (1 % noise, 1 kHz) the estimate is about 7 % high there, 0.5 % on
    ``a_s``; the scores hardly move with it (a flat optimum).

    Parameters
    ----------
    a : array_like
        Acceleration, m/s^2.
    fs : float
        Sample rate, Hz.
    band : (float, float)
        Band of the floor, fractions of ``fs/2``.

    Returns
    -------
    float
        Noise standard deviation, m/s^2.
    """
    a = np.asarray(a, dtype=float)
    nper = int(min(a.size, 1024))
    f, S = signal.welch(a, fs=fs, nperseg=nper)
    sel = (f >= band[0] * fs / 2) & (f <= band[1] * fs / 2)
    if np.count_nonzero(sel) < 3:
        raise UsageError(f"noise floor: {a.size} samples give too few spectral bins in "
                         f"{band[0] * fs / 2:g}-{band[1] * fs / 2:g} Hz; give the noise level explicitly")
    return float(np.sqrt(np.median(S[sel]) * fs / 2))


def _psd_model(aug: _Augmented, f_hz: np.ndarray) -> np.ndarray:
    """One-sided PSD of ``a_s``, ``a_u`` per noise input: shape (inputs, 2, len(f))."""
    from ..model import ss_frequency_response

    Hf = ss_frequency_response(aug.A, aug.G, aug.Cm, np.zeros((2, aug.G.shape[1])), 2j * np.pi * f_hz)
    return 2.0 * np.transpose(np.abs(Hf) ** 2, (2, 1, 0))  # unit two-sided -> one-sided 2


def fit_intensities(p: QuarterCarParams, s: KalmanSettings, a_s, a_u, *, fs: float,
                    noise: tuple[float, float], band: tuple[float, float] = (0.3, 80.0),
                    peak_db: float = 20.0) -> tuple[float, float]:
    """Levels of the road and ``F_d`` models that best explain the acceleration spectra.

    The Welch PSDs of ``a_s`` and ``a_u`` (4 s segments) are fitted, bin by bin
    over ``band`` (Hz), by ``g_r^2 S_r + g_f^2 S_f + noise`` where ``S_r``,
    ``S_f`` are the model's spectra for a unit-level road and ``F_d``: a
    non-negative least-squares problem in ``g^2`` with relative weights
    (each bin divided by the measured PSD, and by ``sqrt(f)`` so each decade
    counts about equally) on the bins within ``peak_db`` of each channel's
    peak.  With the record's own shapes this returns the true levels (1 mm
    for the reference record's road); a shape that misses the record's
    roll-off (a random-walk ``w'`` on a band-limited road) is scaled where the
    excitation has its power instead of being dragged to zero by the tails.

    Parameters
    ----------
    p : QuarterCarParams
        The estimator's model of the car, SI units.
    s : KalmanSettings
        The road and ``F_d`` model shapes (their levels are ignored).
    a_s, a_u : array_like
        Measured accelerations, m/s^2, 1-D of one length (at least 4 spectral
        bins over ``band``).
    fs : float
        Sample rate, Hz.
    noise : (float, float)
        White noise standard deviations on ``a_s`` and ``a_u``, m/s^2
        (e.g. :func:`noise_floor`), subtracted as a flat floor.
    band : (float, float)
        Frequencies fitted, Hz.
    peak_db : float
        Bins fitted: those within this many dB of each channel's PSD peak.

    Returns
    -------
    (road_scale, fd_scale) : (float, float)
        In the units of :attr:`KalmanSettings.road_scale` (m RMS for a
        stationary road) and :attr:`KalmanSettings.fd_scale` (N RMS);
        ``fd_scale`` is 0 when the model has no ``F_d``.

    Raises
    ------
    UsageError
        A record too short for ``band``, an acceleration without power in
        ``band`` (constant or zero), or spectra that show no road excitation.
    """
    aug = _augment(p, replace(s, bias=False), fs, 1.0, 1.0)
    nper = int(min(len(a_s), round(4 * fs)))
    f, S = signal.welch(np.vstack([a_s, a_u]), fs=fs, nperseg=nper, detrend="constant")
    sel = (f >= band[0]) & (f <= band[1])
    if np.count_nonzero(sel) < 4:
        raise UsageError(f"Kalman tuning: {len(a_s)} samples ({len(a_s) / fs:g} s) are too short to "
                         f"fit the excitation levels over {band[0]:g}-{band[1]:g} Hz; give road_scale "
                         "and fd_scale explicitly (qcar-id evaluate --road-rms, --fd-rms)")
    f, S = f[sel], S[:, sel]
    for name, row in zip(("a_s", "a_u"), S, strict=True):
        # the fit weighs each bin by 1/PSD: a channel without power has no scale to fit
        if not (np.all(np.isfinite(row)) and row.max() > 0):
            raise UsageError(f"Kalman tuning: {name} has no power over {band[0]:g}-{band[1]:g} Hz "
                             f"(largest PSD {row.max():g} (m/s^2)^2/Hz): the excitation levels cannot "
                             "be fitted; give road_scale and fd_scale explicitly "
                             "(qcar-id evaluate --road-rms, --fd-rms)")
    M = _psd_model(aug, f)                       # inputs x 2 x nf
    floor = 2.0 * np.square(noise)[:, None] / fs  # one-sided white PSD of each channel
    # relative weights, about equal per decade, on the bins within 20 dB of
    # each channel's peak: where the excitation acts (so a road model whose
    # shape misses the record's roll-off is scaled where the power is)
    peak = (S >= S.max(axis=1, keepdims=True) * 10 ** (-peak_db / 10)) & (S > 0)
    wgt = np.divide(peak, S * np.sqrt(f)[None, :], out=np.zeros_like(S), where=peak)
    Amat = (M * wgt[None]).reshape(M.shape[0], -1).T
    b = ((S - floor) * wgt).ravel()
    g2, _ = optimize.nnls(Amat, b)
    road = float(np.sqrt(g2[0]))
    fd = float(np.sqrt(g2[1])) if M.shape[0] > 1 else 0.0
    if road <= 0:
        raise UsageError("Kalman tuning: the acceleration spectra show no road excitation; "
                         "give road_scale explicitly (qcar-id evaluate --road-rms)")
    return road, fd


def fit_road_filter(w, *, fs: float, orders: tuple[int, ...] = (4, 6, 8),
                    band: tuple[float, float] = (0.05, 100.0), segment_s: float = 30.0,
                    max_resolution_hz: float = 0.1) -> tuple[ShapingFilter, dict]:
    """Fit a band-pass Butterworth road filter to the spectrum of a measured ``w``.

    For each total order in ``orders`` the two band edges and the gain are
    fitted by least squares on the log of the Welch PSD over ``band`` (Hz);
    the order with the smallest residual wins.  Long segments (``segment_s``,
    default 30 s) keep the Hann window's leakage from filling the stop band
    below the lower edge.

    Parameters
    ----------
    w : array_like
        Measured road (wheel-pan) displacement, m.
    fs : float
        Sample rate, Hz.
    orders : tuple of int
        Total band-pass orders tried (even).
    band : (float, float)
        Frequencies fitted, Hz (the upper one capped at ``fs / 2.5``).
    segment_s : float
        Welch segment length, s (shorter records use one segment of their length).
    max_resolution_hz : float
        Coarsest Welch bin spacing accepted, Hz: a road's lower edge (about
        0.5 Hz) needs bins below it, so the record must last at least
        ``1 / max_resolution_hz`` seconds (10 s by default).

    Returns
    -------
    filter : ShapingFilter
        Road filter (unit white noise to ``w``) for :attr:`KalmanSettings.road_filter`.
    info : dict
        ``order``, ``band_hz`` (fitted edges, Hz), ``rms_m`` (of ``w``, m),
        ``residual_db`` (RMS log-PSD misfit, dB).

    Raises
    ------
    UsageError
        A record too short for ``max_resolution_hz``, a ``w`` without power in
        ``band``, or a fit whose band edges are not finite.
    """
    w = np.asarray(w, dtype=float)
    nper = int(min(w.size, round(segment_s * fs)))
    if nper < 2 or fs / nper > max_resolution_hz:
        raise UsageError(
            f"w: {w.size} samples ({w.size / fs:g} s) are too short to fit the road filter: "
            f"their spectral resolution is {fs / max(nper, 1):g} Hz, the fit needs at most "
            f"{max_resolution_hz:g} Hz (a record of at least {1 / max_resolution_hz:g} s)")
    f, S = signal.welch(w, fs=fs, nperseg=nper)
    sel = (f >= band[0]) & (f <= min(band[1], fs / 2.5)) & (S > 0)
    if np.count_nonzero(sel) < 8:
        raise UsageError(f"w: {np.count_nonzero(sel)} spectral bins with power over "
                         f"{band[0]:g}-{min(band[1], fs / 2.5):g} Hz, the road filter fit needs "
                         "at least 8 (is w constant?)")
    f, S = f[sel], S[sel]
    wt = 1.0 / np.sqrt(f)  # about equal weight per decade
    best = None
    for order in orders:
        def resid(th, order=order):
            # log edges kept within e^+-30 so neither overflows nor reaches 0 Hz
            e0, e1 = np.clip(th[:2], -30.0, 30.0)
            lo, hi, lg = np.exp(e0), np.exp(e1) + np.exp(e0), th[2]
            b, a = signal.butter(order // 2, 2 * np.pi * np.array([lo, hi]), "bandpass", analog=True)
            _, h = signal.freqs(b, a, 2 * np.pi * f)
            return (np.log(np.abs(h) ** 2 + 1e-300) + lg - np.log(S)) * wt

        th0 = np.array([np.log(0.3), np.log(10.0), 0.0])
        th0[2] = float(np.median(-resid(th0) / wt))
        sol = optimize.least_squares(resid, th0, method="lm")
        rms_db = float(10 / np.log(10) * np.sqrt(np.mean((sol.fun / wt) ** 2)))
        if np.isfinite(rms_db) and (best is None or rms_db < best[0]):
            e0, e1 = np.clip(sol.x[:2], -30.0, 30.0)
            lo = float(np.exp(e0))
            best = (rms_db, order, (lo, lo + float(np.exp(e1))))
    if best is None:
        raise UsageError(f"w: no band-pass road filter fits its spectrum over "
                         f"{f[0]:g}-{f[-1]:g} Hz (every residual non-finite)")
    rms_db, order, edges = best
    filt = w_bandpass(edges, order)
    info = {"order": order, "band_hz": list(edges), "rms_m": float(np.sqrt(np.mean(w**2))),
            "residual_db": rms_db}
    return filt, info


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
                                   fs=fs, noise=(ns, nu))
        if s.road_scale is None:
            derived["road_scale"] = road
            s = replace(s, road_scale=road)
        if s.fd_scale is None:
            # keep a floor so a record without F_d still gives a well-posed design
            fd = max(fd, 1e-3 * s.road_scale * p.k_u)
            derived["fd_scale"] = fd
            s = replace(s, fd_scale=fd)
    aug = _augment(p, s, fs, float(s.road_scale), float(s.fd_scale))
    C = np.vstack([aug.Cm, aug.Ca])
    _check_observable(aug.A, C, aug.states)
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

    def settings_dict(self) -> dict[str, Any]:
        """The resolved settings and derived levels, for result documents."""
        return self.design.summary()

    def describe(self) -> str:
        """One line for reports."""
        return self.settings.describe()


def settings_from_dict(data: dict[str, Any]) -> KalmanSettings:
    """Settings from a plain dict (unknown keys are a :class:`UsageError`).

    Parameters
    ----------
    data : dict
        Field names to values, as :meth:`KalmanSettings.to_dict` gives
        (explicit filters as ``{"A", "B", "C"}`` matrices).

    Returns
    -------
    KalmanSettings
    """
    known = {f.name for f in fields(KalmanSettings)}
    bad = set(data) - known
    if bad:
        raise UsageError(f"unknown Kalman setting(s) {sorted(bad)}; known: {sorted(known)}")
    data = dict(data)
    for k in ("road_filter", "fd_filter"):
        if isinstance(data.get(k), dict):
            m = data[k]
            data[k] = ShapingFilter(np.array(m["A"], float), np.array(m["B"], float), np.array(m["C"], float))
    if "band_hz" in data:
        data["band_hz"] = tuple(data["band_hz"])
    return KalmanSettings(**data)

