"""Excitation shaping filters and exact simulation of the car with them.

An excitation is a continuous shaping filter driven by white noise.  The car
and the filters form one linear system, driven by noise held constant over
``1/(fs*oversample)`` s and discretised exactly (matrix exponential), then read
at ``fs``.  ``w'`` is the filter's exact derivative output ``C A x``, never a
finite difference.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import linalg

from . import thesis
from .errors import UsageError
from .model import INPUTS, OUTPUTS, state_space
from .params import QuarterCarParams

__all__ = [
    "ISO8608_GD0",
    "ShapingFilter",
    "derivative",
    "fd_lowpass",
    "iso8608_road",
    "shaped_chunks",
    "simulate_shaped",
    "simulate_sine",
    "w_bandpass",
    "whole_cycle_count",
]

#: A cycle count "spans a whole number of samples" when ``k fs / f`` lies within this
#: many samples of an integer (round-off of the float product, not a modelling choice).
WHOLE_SAMPLE_TOL = 1e-6

#: ISO 8608 geometric-mean displacement PSD ``G_d(n0)`` at ``n0 = 0.1`` cycles/m, m^3.
ISO8608_GD0: dict[str, float] = {c: 16e-6 * 4.0**i for i, c in enumerate("ABCDEFGH")}


@dataclass(frozen=True)
class ShapingFilter:
    """A continuous, strictly proper SISO filter ``x' = A x + B u, y = C x``."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray

    def gain_for_rms(self, rms: float, dt: float) -> ShapingFilter:
        """Scale so unit-variance white noise held over ``dt`` s gives output RMS ``rms``.

        Parameters
        ----------
        rms : float
            Wanted stationary output RMS, in the output's unit (m for ``w``, N for ``F_d``).
        dt : float
            Time each noise sample is held, s (zero-order hold).

        Returns
        -------
        ShapingFilter
            The same filter with ``B`` scaled.
        """
        from scipy import signal
        Ad, Bd, *_ = signal.cont2discrete((self.A, self.B, self.C, np.zeros((1, 1))), dt, "zoh")
        P = linalg.solve_discrete_lyapunov(Ad, Bd @ Bd.T)
        std = float(np.sqrt((self.C @ P @ self.C.T).item()))
        return ShapingFilter(self.A, self.B * (rms / std), self.C)

    @property
    def relative_degree_ok(self) -> bool:
        """True when ``C B = 0``, so the output's derivative is ``C A x``."""
        return bool(abs((self.C @ self.B).item()) <= 1e-12 * np.abs(self.C).max() * np.abs(self.B).max())


def _sos_to_ss(sos: np.ndarray, gain: float = 1.0) -> ShapingFilter:
    """Cascade of analog second-order sections as one state space (well conditioned)."""
    from scipy import signal
    A = np.zeros((0, 0))
    B = np.zeros((0, 1))
    C = np.zeros((1, 0))
    D = np.array([[gain]])
    for sec in sos:
        b, a = sec[:3], sec[3:]
        b, a = np.trim_zeros(b, "f"), np.trim_zeros(a, "f")
        Ai, Bi, Ci, Di = signal.tf2ss(b, a)
        if Ai.size == 0:  # a constant section
            D = D * Di
            continue
        n0, ni = A.shape[0], Ai.shape[0]
        An = np.zeros((n0 + ni, n0 + ni))
        An[:n0, :n0] = A
        An[n0:, :n0] = Bi @ C
        An[n0:, n0:] = Ai
        B = np.vstack([B, Bi @ D])
        C = np.hstack([Di @ C, Ci])
        D = Di @ D
        A = An
    if abs(D.item()) > 0:
        raise UsageError("shaping filter must be strictly proper")
    return ShapingFilter(A, B, C)


def _analog_butter(order: int, wn_hz, btype: str) -> ShapingFilter:
    from scipy import signal
    z, p, k = signal.butter(order, 2 * np.pi * np.asarray(wn_hz, dtype=float), btype=btype,
                            analog=True, output="zpk")
    sos = signal.zpk2sos(z, p, k, analog=True)
    return _sos_to_ss(sos)


def w_bandpass(band_hz=thesis.ROAD_BAND_HZ, order: int = thesis.ROAD_ORDER) -> ShapingFilter:
    """Road-input filter of the thesis: a 6-pole band-pass Butterworth.

    Parameters
    ----------
    band_hz : (float, float)
        Pass band, Hz; the default 0.5-15 Hz puts the power at the sprung mode
        (4.2 Hz) and an order of magnitude less near wheel hop (22.6 Hz).
    order : int
        Total order (even, >= 4): ``order/2`` poles per band edge.

    Returns
    -------
    ShapingFilter
        Unit-gain band-pass from white noise to ``w`` (scale it with
        :meth:`ShapingFilter.gain_for_rms`).

    Raises
    ------
    UsageError
        A band not ``0 < lo < hi`` or an odd or too small order.
    """
    lo, hi = map(float, band_hz)
    if not (0 < lo < hi):
        raise UsageError(f"band must satisfy 0 < lo < hi Hz, got {band_hz!r}")
    if order % 2 or order < 4:
        raise UsageError(f"band-pass order must be even and >= 4, got {order}")
    return _analog_butter(order // 2, [lo, hi], "bandpass")


def fd_lowpass(fc_hz: float = thesis.FD_CUTOFF_HZ, order: int = thesis.FD_ORDER) -> ShapingFilter:
    """Disturbance-force filter: a 4-pole low-pass Butterworth (handling and aero band).

    Parameters
    ----------
    fc_hz : float
        Cut-off (-3 dB) frequency, Hz, > 0.
    order : int
        Number of poles.

    Returns
    -------
    ShapingFilter
        Unit-gain low-pass from white noise to ``F_d`` (scale it with
        :meth:`ShapingFilter.gain_for_rms`).

    Raises
    ------
    UsageError
        A cut-off that is not positive.
    """
    if not fc_hz > 0:
        raise UsageError(f"F_d cut-off must be positive, got {fc_hz!r} Hz")
    return _analog_butter(order, fc_hz, "lowpass")


def iso8608_road(road_class: str = "C", speed_m_s: float = 20.0, *, n_lo: float = 0.011,
                 n_hi: float = 2.83, fs: float | None = None) -> tuple[ShapingFilter, float]:
    """ISO 8608 road of a class A-H at a speed, as a shaping filter.

    The displacement PSD ``G_d(n) = G_d(n0) (n/n0)^-2`` (``n0 = 0.1`` cycles/m)
    becomes, in time at speed ``v``, ``S_w(f) = G_d(n0) n0^2 v / f^2`` (one-sided,
    m^2/Hz): integrated white noise.  It is realised as ``g/(s + 2 pi v n_lo)``
    (bounded at very low frequency) followed by a 2-pole Butterworth low-pass at
    ``v n_hi`` (the end of the ISO band, standing for tire enveloping), capped at
    a quarter of ``fs``.

    Parameters
    ----------
    road_class : str
        ISO 8608 class ``A`` (smoothest) to ``H``.
    speed_m_s : float
        Vehicle speed, m/s, > 0.
    n_lo, n_hi : float
        Spatial frequencies of the low corner and the end of the band, cycles/m.
    fs : float, optional
        Sample rate, Hz; caps the low-pass corner at ``fs/4``.

    Returns
    -------
    filter : ShapingFilter
        Unit input gain; output ``w`` in m.
    g : float
        Gain, m/sqrt(s): unit-variance noise held over ``dt`` s and scaled by
        ``g / sqrt(2 dt)`` realises the PSD through ``filter``.

    Raises
    ------
    UsageError
        An unknown class or a speed that is not positive.
    """
    road_class = road_class.upper()
    if road_class not in ISO8608_GD0:
        raise UsageError(f"ISO 8608 road class must be one of A-H, got {road_class!r}")
    if not speed_m_s > 0:
        raise UsageError(f"speed must be positive, got {speed_m_s!r} m/s")
    f_lo = speed_m_s * n_lo
    f_hi = speed_m_s * n_hi
    if fs is not None:
        f_hi = min(f_hi, fs / 4)
    gd0 = ISO8608_GD0[road_class]
    g = 2 * np.pi * np.sqrt(gd0 * 0.1**2 * speed_m_s)
    lp = _analog_butter(2, f_hi, "lowpass")
    first = ShapingFilter(np.array([[-2 * np.pi * f_lo]]), np.array([[1.0]]), np.array([[1.0]]))
    # cascade: first -> lp
    n1, n2 = 1, lp.A.shape[0]
    A = np.zeros((n1 + n2, n1 + n2))
    A[:n1, :n1] = first.A
    A[n1:, :n1] = lp.B @ first.C
    A[n1:, n1:] = lp.A
    B = np.vstack([first.B, np.zeros((n2, 1))])
    C = np.hstack([np.zeros((1, n1)), lp.C])
    return ShapingFilter(A, B, C), float(g)


def simulate_shaped(
    p: QuarterCarParams,
    *,
    fs: float,
    duration_s: float,
    w_filter: ShapingFilter | None,
    fd_filter: ShapingFilter | None = None,
    oversample: int = 10,
    rng: np.random.Generator,
    noise_scale: tuple[float, float] = (1.0, 1.0),
) -> dict[str, np.ndarray]:
    """Exact simulation of the car driven by shaped white noise, from rest.

    Parameters
    ----------
    p : QuarterCarParams
        The car (SI units).
    fs : float
        Output sample rate, Hz.
    duration_s : float
        Record length, s.
    w_filter, fd_filter : ShapingFilter or None
        Filters from unit white noise to ``w`` (m) and ``F_d`` (N); ``None``
        for an input that stays zero.
    oversample : int
        Noise is held constant over ``1/(fs*oversample)`` s.
    rng : numpy.random.Generator
        Source of the white noise (unit variance per held sample).
    noise_scale : (float, float)
        Extra factors on the two noise inputs.

    Returns
    -------
    dict
        Channels ``t``, ``w``, ``w_dot``, ``F_d``, ``F_c`` and every model
        output of :data:`qcar_id.model.OUTPUTS`, sampled at ``fs``.
    """
    return next(shaped_chunks(p, fs=fs, duration_s=duration_s, w_filter=w_filter,
                              fd_filter=fd_filter, oversample=oversample, rng=rng,
                              noise_scale=noise_scale, chunk=None))[1]


def shaped_chunks(p: QuarterCarParams, *, fs: float, duration_s: float,
                  w_filter: ShapingFilter | None, fd_filter: ShapingFilter | None = None,
                  oversample: int = 10, rng: np.random.Generator,
                  noise_scale: tuple[float, float] = (1.0, 1.0), chunk: int | None = None):
    """:func:`simulate_shaped` in chunks of ``chunk`` samples, the state carried across.

    The white noise is drawn chunk by chunk from ``rng`` in the order of the
    one-shot draw, so the chunks put together are the one-shot record.

    Yields
    ------
    start : int
        Index of the chunk's first sample.
    channels : dict of str to ndarray
        As :func:`simulate_shaped`, for samples ``start:start + len``.
    """
    from scipy import signal
    n = int(round(duration_s * fs))
    if n < 2:
        raise UsageError(f"duration {duration_s!r} s at {fs!r} Hz gives fewer than 2 samples")
    if oversample < 1:
        raise UsageError(f"oversample must be >= 1, got {oversample}")
    A4, B4, C4, D4 = state_space(p)
    blocks_A = [A4]
    nw = 0 if w_filter is None else w_filter.A.shape[0]
    nd = 0 if fd_filter is None else fd_filter.A.shape[0]
    N = 4 + nw + nd
    A = np.zeros((N, N))
    B = np.zeros((N, 2))
    # maps from augmented state to the car's inputs [w, w_dot, F_d, F_c]
    U = np.zeros((4, N))
    A[:4, :4] = blocks_A[0]
    if w_filter is not None:
        if not w_filter.relative_degree_ok:
            raise UsageError("the w filter must have relative degree >= 2 so w' is C A x")
        sl = slice(4, 4 + nw)
        A[sl, sl] = w_filter.A
        B[sl, 0:1] = w_filter.B * noise_scale[0]
        U[0, sl] = w_filter.C
        U[1, sl] = w_filter.C @ w_filter.A
    if fd_filter is not None:
        sl = slice(4 + nw, N)
        A[sl, sl] = fd_filter.A
        B[sl, 1:2] = fd_filter.B * noise_scale[1]
        U[2, sl] = fd_filter.C
    A[:4, :] += B4 @ U
    dto = 1.0 / (fs * oversample)
    Ad, Bd, *_ = signal.cont2discrete((A, B, np.eye(N), np.zeros((N, 2))), dto, "zoh")
    # exact step over one output sample: x+ = Ad^os x + sum_i Ad^(os-1-i) Bd xi_i
    Apow = [np.eye(N)]
    for _ in range(oversample - 1):
        Apow.append(Ad @ Apow[-1])
    Bblock = np.hstack([Apow[oversample - 1 - i] @ Bd for i in range(oversample)])
    Afs = Ad @ Apow[-1]
    x = np.zeros(N)
    step = n if chunk is None else int(chunk)
    for a in range(0, n, step):
        m = min(step, n - a)
        xi = rng.standard_normal((m, oversample, 2))
        if w_filter is None:
            xi[:, :, 0] = 0.0
        if fd_filter is None:
            xi[:, :, 1] = 0.0
        drive = xi.reshape(m, 2 * oversample) @ Bblock.T
        del xi
        X = np.empty((m, N))
        for k in range(m):
            X[k] = x
            x = Afs @ x + drive[k]
        u = X @ U.T
        y = X[:, :4] @ C4.T + u @ D4.T
        out = {name: y[:, i] for i, name in enumerate(OUTPUTS)}
        for i, name in enumerate(INPUTS):
            out[name] = u[:, i]
        out["t"] = np.arange(a, a + m) / fs
        yield a, out


def simulate_sine(
    p: QuarterCarParams,
    *,
    fs: float,
    frequency_hz: float,
    amplitude_m: float,
    settle_s: float,
    dwell_s: float,
    keep_settling: bool = False,
) -> dict[str, np.ndarray]:
    """Exact simulation of a sine dwell ``w = A sin(2 pi f t)`` from rest.

    The car and a harmonic oscillator (state ``[w, w']``) are discretised
    exactly.  The first ``settle_s`` (rounded up to whole cycles) are
    discarded.  The kept dwell is the fewest whole cycles at least ``dwell_s``
    long, lengthened (up to twice that count) to the first count that spans a
    whole number of samples (e.g. 13 cycles = 2 s for 6.5 Hz at 1 kHz).  When
    no count up to twice does (3.1 Hz at 1 kHz: a cycle is 10000/31 samples,
    whole only every 31 cycles), the dwell is the whole-sample length nearest
    to the fewest whole cycles (1290 samples for 1 s of 3.1 Hz), and
    ``cycles`` is the true, non-integer count it holds (3.999).

    Parameters
    ----------
    p : QuarterCarParams
        The car.
    fs : float
        Sample rate, Hz.
    frequency_hz : float
        Dwell frequency, Hz, in ``(0, fs/2)``.
    amplitude_m : float
        Amplitude of ``w``, m.
    settle_s : float
        Settling time discarded from the start (from rest), s; rounded up to
        whole cycles.
    dwell_s : float
        Shortest kept dwell, s.
    keep_settling : bool
        Return the settling samples too (the kept dwell starts at index
        ``n_settle``), so sensor dynamics such as an AC-coupled load cell can
        run through the settling as on a rig.

    Returns
    -------
    dict
        As :func:`simulate_shaped` (SI units, ``t`` in s from the kept dwell's
        start), plus scalar entries ``cycles`` (cycles kept: an ``int`` when
        they span a whole number of samples, else the true count, a ``float``),
        ``whole_cycles`` (bool), ``settle_s_used`` (s) and ``n_settle``
        (samples).

    Raises
    ------
    UsageError
        ``frequency_hz`` outside ``(0, fs/2)``.
    """
    f = float(frequency_hz)
    if not (0 < f < fs / 2):
        raise UsageError(f"dwell frequency must lie in (0, fs/2) = (0, {fs / 2:g}) Hz, got {f!r}")
    om = 2 * np.pi * f
    A4, B4, C4, D4 = state_space(p)
    A = np.zeros((6, 6))
    A[:4, :4] = A4
    A[4:, 4:] = [[0, 1], [-(om**2), 0]]
    U = np.zeros((4, 6))
    U[0, 4] = 1.0
    U[1, 5] = 1.0
    A[:4, :] += B4 @ U
    cycles_settle = int(np.ceil(settle_s * f - 1e-9))
    cycles_keep, whole = _whole_cycles(dwell_s * f, f, fs)
    n_settle = int(round(cycles_settle * fs / f))
    n_keep = int(round(cycles_keep * fs / f))
    Ad = linalg.expm(A / fs)
    x = np.zeros(6)
    x[5] = amplitude_m * om  # w(0) = 0, w'(0) = A om
    X = np.empty((n_settle + n_keep, 6))
    for k in range(n_settle + n_keep):
        X[k] = x
        x = Ad @ x
    if not keep_settling:
        X = X[n_settle:]
    u = X @ U.T
    y = X[:, :4] @ C4.T + u @ D4.T
    out = {name: y[:, i] for i, name in enumerate(OUTPUTS)}
    for i, name in enumerate(INPUTS):
        out[name] = u[:, i]
    out["t"] = (np.arange(X.shape[0]) - (n_settle if keep_settling else 0)) / fs
    # the record says what it holds: a whole count, or the true count when not whole
    out["cycles"] = cycles_keep if whole else n_keep * f / fs
    out["whole_cycles"] = whole
    out["settle_s_used"] = n_settle / fs
    out["n_settle"] = n_settle if keep_settling else 0
    return out


def _spans_whole_samples(k, f: float, fs: float):
    n = np.asarray(k, dtype=float) * (fs / f)
    return np.abs(n - np.round(n)) < WHOLE_SAMPLE_TOL


def _whole_cycles(min_cycles: float, f: float, fs: float) -> tuple[int, bool]:
    """``(k, True)``: the fewest cycles ``k >= min_cycles`` (up to twice as many) that
    span a whole number of samples, so a Fourier coefficient over the record has no
    leakage; ``(ceil(min_cycles), False)`` when none does."""
    c = max(1, int(np.ceil(min_cycles - 1e-9)))
    ks = np.arange(c, 2 * c + 1)
    hit = np.flatnonzero(_spans_whole_samples(ks, f, fs))
    return (int(ks[hit[0]]), True) if hit.size else (c, False)


def whole_cycle_count(frequency_hz: float, *, fs: float, max_cycles: int = 1_000_000) -> int | None:
    """Fewest cycles of a sine that span a whole number of samples.

    Parameters
    ----------
    frequency_hz : float
        Sine frequency, Hz.
    fs : float
        Sample rate, Hz.
    max_cycles : int
        Largest count tried.

    Returns
    -------
    int or None
        ``k``, cycles (``k fs / frequency_hz`` samples, ``k / frequency_hz`` s;
        every whole-sample count is a multiple of it); ``None`` when no count
        up to ``max_cycles`` does.  At 1 kHz: 1 for 4 Hz, 13 for 6.5 Hz, 31
        for 3.1 Hz (10000 samples).
    """
    f, fs = float(frequency_hz), float(fs)
    for lo in range(1, int(max_cycles) + 1, 100_000):  # in blocks: the answer is mostly small
        ks = np.arange(lo, min(lo + 100_000, int(max_cycles) + 1))
        hit = np.flatnonzero(_spans_whole_samples(ks, f, fs))
        if hit.size:
            return int(ks[hit[0]])
    return None


def derivative(x, *, fs: float) -> np.ndarray:
    """Derivative of a sampled signal: the slope of its interpolating cubic spline.

    Used when a record has ``w`` but no ``w_dot``: the derivative of the
    interpolating cubic spline (``scipy.interpolate.CubicSpline``, not-a-knot
    ends) is fourth-order accurate in the sample period for smooth signals,
    far better than a finite difference.

    Parameters
    ----------
    x : array_like
        Signal, any unit.
    fs : float
        Sample rate, Hz.

    Returns
    -------
    ndarray
        ``dx/dt`` in the unit of ``x`` per second.
    """
    from scipy.interpolate import CubicSpline

    x = np.asarray(x, dtype=float)
    t = np.arange(x.size) / fs
    return CubicSpline(t, x)(t, 1)
