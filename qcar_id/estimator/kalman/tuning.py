"""Deriving the Kalman estimator's tuning from a record.

The accelerometer noise from the spectral floor (:func:`noise_floor`), the
road and ``F_d`` levels from the acceleration spectra (:func:`fit_intensities`),
a road filter from a measured ``w`` (:func:`fit_road_filter`), and the settings
from flat option values (:func:`settings_from_options`).
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np

from ...errors import RecordError, UsageError
from ...excitation import ShapingFilter, w_bandpass
from ...params import QuarterCarParams
from ...records import Record
from .model import Augmented, augment
from .settings import KalmanSettings

__all__ = ["fit_intensities", "fit_road_filter", "noise_floor", "settings_from_options"]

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
    from scipy import signal
    a = np.asarray(a, dtype=float)
    nper = int(min(a.size, 1024))
    f, S = signal.welch(a, fs=fs, nperseg=nper)
    sel = (f >= band[0] * fs / 2) & (f <= band[1] * fs / 2)
    if np.count_nonzero(sel) < 3:
        raise UsageError(f"noise floor: {a.size} samples give too few spectral bins in "
                         f"{band[0] * fs / 2:g}-{band[1] * fs / 2:g} Hz; give the noise level explicitly")
    return float(np.sqrt(np.median(S[sel]) * fs / 2))


def _psd_model(aug: Augmented, f_hz: np.ndarray) -> np.ndarray:
    """One-sided PSD of ``a_s``, ``a_u`` per noise input: shape (inputs, 2, len(f))."""
    from ...model import ss_frequency_response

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
    from scipy import optimize, signal

    aug = augment(p, replace(s, bias=False), fs, 1.0, 1.0)
    nper = int(min(len(a_s), round(4 * fs)))
    f, S = signal.welch(np.vstack([a_s, a_u]), fs=fs, nperseg=nper, detrend="constant")
    sel = (f >= band[0]) & (f <= band[1])
    if np.count_nonzero(sel) < 4:
        raise UsageError.naming(
            f"Kalman tuning: {len(a_s)} samples ({len(a_s) / fs:g} s) are too short to fit the "
            f"excitation levels over {band[0]:g}-{band[1]:g} Hz; give {{road_scale}} and "
            "{fd_scale} explicitly", "road_scale", "fd_scale")
    f, S = f[sel], S[:, sel]
    for name, row in zip(("a_s", "a_u"), S, strict=True):
        # the fit weighs each bin by 1/PSD: a channel without power has no scale to fit
        if not (np.all(np.isfinite(row)) and row.max() > 0):
            raise UsageError.naming(
                f"Kalman tuning: {name} has no power over {band[0]:g}-{band[1]:g} Hz (largest "
                f"PSD {row.max():g} (m/s^2)^2/Hz): the excitation levels cannot be fitted; give "
                "{road_scale} and {fd_scale} explicitly", "road_scale", "fd_scale")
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
        raise UsageError.naming("Kalman tuning: the acceleration spectra show no road excitation; "
                                "give {road_scale} explicitly", "road_scale")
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
    from scipy import optimize, signal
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


def settings_from_options(*, road: str = "bandpass", road_band: tuple[float, float] | None = None,
                          road_order: int = 6, road_f0_hz: float = 3.0, road_zeta: float = 0.7,
                          iso_class: str = "C", speed_m_s: float = 20.0,
                          road_record: Record | None = None, road_rms: float | None = None,
                          fd: str = "lowpass", fd_hz: float = 2.0, fd_rms: float | None = None,
                          noise_a_s: float | None = None, noise_a_u: float | None = None,
                          bias: bool = True, static_load_n: float | None = None,
                          lag_s: float = 0.0) -> tuple[KalmanSettings, dict[str, Any]]:
    """:class:`KalmanSettings` from flat option values (``qcar-id evaluate``'s), road fit included.

    Every value is checked before the road filter is fitted (``road="fit"``).

    Parameters
    ----------
    road : str
        A road model of :data:`~.settings.ROAD_MODELS`, or ``"fit"``: a band-pass
        road filter fitted (:func:`fit_road_filter`) to the spectrum of
        ``road_record``'s ``w``.
    road_band : (float, float), optional
        Band-pass road edges ``(lo, hi)``, Hz (default 0.5, 15).
    road_order : int
        Total order of the band-pass road (even, >= 4).
    road_f0_hz, road_zeta : float
        Natural frequency (Hz) and damping ratio of the second-order road.
    iso_class : str
        ISO 8608 road class A-H.
    speed_m_s : float
        Vehicle speed of the ISO 8608 road, m/s.
    road_record : Record, optional
        The record whose ``w`` ``road="fit"`` fits (needs >= 10 s).
    road_rms : float, optional
        Road level: RMS of ``w``, m (random walk: intensity of ``w''``,
        m/s^2/sqrt(Hz)); ``None``: fitted to the acceleration spectra.
    fd : str
        ``F_d`` model of :data:`~.settings.FD_MODELS`.
    fd_hz : float
        ``F_d`` model corner, Hz.
    fd_rms : float, optional
        ``F_d`` level, RMS N; ``None``: fitted to the acceleration spectra.
    noise_a_s, noise_a_u : float, optional
        Accelerometer noise standard deviations, m/s^2; ``None``: from the
        spectral floor.
    bias : bool
        Estimate accelerometer bias states.
    static_load_n : float, optional
        Static wheel load for the lift-off flags, N.
    lag_s : float
        Fixed-lag smoothing, s.

    Returns
    -------
    settings : KalmanSettings
    info : dict
        The road fit (``order``, ``band_hz`` in Hz, ``rms_m`` in m,
        ``residual_db``, ``from``: the record's label); empty without one.

    Raises
    ------
    UsageError
        A bad option value (exit 2).
    RecordError
        ``road="fit"`` on a record whose ``w`` is missing, too short or flat (exit 3).
    """
    kw: dict[str, Any] = {}
    if road_band is not None:
        try:
            if isinstance(road_band, str):  # a pair, not the command line's spelling of one
                raise TypeError
            lo, hi = (float(x) for x in road_band)
        except (ValueError, TypeError):
            raise UsageError.naming(f"{{road_band}} must be a pair (LO, HI) in Hz, got {road_band!r}",
                                    "road_band") from None
        kw["band_hz"] = (lo, hi)
    # validate every value first (a placeholder road for "fit"), then fit
    s = KalmanSettings(road="bandpass" if road == "fit" else road, band_order=road_order,
                       road_f0_hz=road_f0_hz, road_zeta=road_zeta, iso_class=iso_class,
                       speed_m_s=speed_m_s, road_scale=road_rms, fd=fd, fd_corner_hz=fd_hz,
                       fd_scale=fd_rms, bias=bias, noise_a_s=noise_a_s, noise_a_u=noise_a_u,
                       static_load_n=static_load_n, lag_s=lag_s, **kw)
    info: dict[str, Any] = {}
    if road == "fit":
        if road_record is None:
            raise UsageError.naming("{road} fit needs a record that measures w (the evaluated one "
                                    "or {road_from})", "road", "road_from")
        try:
            (w,) = road_record.require("w", purpose="fitting the road filter ({road} fit)")
        except RecordError as exc:
            raise RecordError.naming(str(exc), "road") from None
        try:
            filt, info = fit_road_filter(w, fs=road_record.sample_rate_hz)
        except UsageError as exc:
            raise RecordError.naming(f"{road_record.label}: {{road}} fit: {exc}", "road") from None
        info["from"] = road_record.label
        # the settings say what was used: the fitted band and order, not the placeholder's
        s = replace(s, road="fit", road_filter=filt, band_hz=tuple(info["band_hz"]),
                    band_order=int(info["order"]))
    return s, info
