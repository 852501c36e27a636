"""Zero-phase low-pass and derivatives for imported channels.

Low-pass: a Butterworth of order :data:`LOWPASS_ORDER` in second-order
sections (``scipy.signal.butter(..., output="sos", fs=fs)``) run forward and
backward (``scipy.signal.sosfiltfilt``): zero phase, magnitude
``1 / (1 + (f/fc)^(2*order))`` (the square of the filter's), -6.02 dB at the
corner ``fc``.

Derivative: central differences on the uniform grid, five-point stencils
(fourth order in ``dt``, zero phase; relative gain error ``(w dt)^4 / 30`` for the
first and ``(w dt)^4 / 90`` for the second derivative: 3e-6 at 15 Hz and 1 kHz),
second-order one-sided differences on the two samples at each end.  Applied
after the low-pass, which bounds the noise a derivative amplifies by ``f^k``.
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError

__all__ = ["DERIVATIVE_METHOD", "LOWPASS_METHOD", "LOWPASS_ORDER", "derivative", "lowpass", "lowpass_sos",
           "settling_samples"]

LOWPASS_ORDER = 4
LOWPASS_METHOD = (f"Butterworth order {LOWPASS_ORDER}, SOS, scipy.signal.sosfiltfilt "
                  "(zero phase, -6.02 dB at the corner)")
DERIVATIVE_METHOD = "five-point central differences (zero phase, O(dt^4)), after the low-pass"


def lowpass_sos(fc_hz: float, *, fs: float) -> np.ndarray:
    """Second-order sections of the import's Butterworth at ``fc_hz`` (Hz), rate ``fs`` (Hz)
    (designed once per corner and rate: a fit filters at every evaluation; a copy is
    returned)."""
    key = (float(fc_hz), float(fs))
    sos = _SOS.get(key)
    if sos is None:
        from scipy.signal import butter

        sos = butter(LOWPASS_ORDER, fc_hz, btype="low", output="sos", fs=fs)
        if len(_SOS) > 64:
            _SOS.clear()
        _SOS[key] = sos
    return sos.copy()


_SOS: dict[tuple[float, float], np.ndarray] = {}

#: Tail of the impulse response left after the settling length (of its absolute sum).
SETTLING_TOL = 1e-6


def settling_samples(fc_hz: float, *, fs: float) -> int:
    """Samples after which the import's Butterworth at ``fc_hz`` (Hz, rate ``fs`` Hz) has
    settled: the impulse response of one pass holds less than :data:`SETTLING_TOL` of its
    absolute sum beyond them.  A record filtered and then cropped differs from the cropped
    record filtered again within that many samples of a cropped end (measured: below 1e-8
    of the peak after them, 2 % at the end itself at 12 Hz and 500 Hz, where it is 247)."""
    from scipy.signal import sosfilt

    n = int(40 * fs / fc_hz) + 64
    h = np.abs(sosfilt(lowpass_sos(fc_hz, fs=fs), np.r_[1.0, np.zeros(n - 1)]))
    tail = np.cumsum(h[::-1])[::-1]
    return int(np.argmax(tail < SETTLING_TOL * tail[0]))


def lowpass(x: np.ndarray, fc_hz: float, *, fs: float, where: str = "", axis: int = 0) -> np.ndarray:
    """Zero-phase Butterworth low-pass of ``x`` at ``fc_hz`` (Hz), sample rate ``fs`` (Hz).

    ``x`` is 1-D, or 2-D with time along ``axis`` (each column filtered alone: the fit puts
    a model output and its sensitivities through the very same filter).
    """
    from scipy.signal import sosfiltfilt

    if not 0 < fc_hz < fs / 2:
        raise InputError(f"{where}lowpass_hz {fc_hz:g} must be between 0 and the Nyquist "
                         f"frequency {fs / 2:g} Hz")
    sos = lowpass_sos(fc_hz, fs=fs)
    pad = 3 * (2 * len(sos) + 1)
    n = np.shape(x)[axis]
    if n <= pad:
        raise InputError(f"{where}{n} samples are too few to low-pass (need more than {pad})")
    return sosfiltfilt(sos, x, axis=axis)


def derivative(x: np.ndarray, order: int, *, fs: float, axis: int = 0) -> np.ndarray:
    """``order``-th time derivative (1 or 2) of uniformly sampled ``x``, per s^order.

    ``x`` is 1-D, or 2-D with time along ``axis`` (each column differentiated alone).
    """
    x = np.asarray(x, dtype=float)
    if x.ndim > 1 and axis % x.ndim != 0:
        return np.moveaxis(derivative(np.moveaxis(x, axis, 0), order, fs=fs), 0, axis)
    dt = 1.0 / fs
    if x.shape[0] < 5:
        raise InputError(f"{x.shape[0]} samples are too few to differentiate (need 5)")
    y = np.empty_like(x)
    if order == 1:
        y[2:-2] = (-x[4:] + 8 * x[3:-1] - 8 * x[1:-3] + x[:-4]) / (12 * dt)

        def grad(f):
            return np.gradient(f, dt, edge_order=2, axis=0)
    elif order == 2:
        y[2:-2] = (-x[4:] + 16 * x[3:-1] - 30 * x[2:-2] + 16 * x[1:-3] - x[:-4]) / (12 * dt**2)

        def grad(f):
            return np.gradient(np.gradient(f, dt, edge_order=2, axis=0), dt, edge_order=2, axis=0)
    else:  # pragma: no cover - callers pass 1 or 2
        raise ValueError(f"derivative order must be 1 or 2, got {order}")
    # the one-sided differences of the two samples at each end: np.gradient of the first and
    # last 8 samples does the same operations on the same numbers there as over the record
    if x.shape[0] <= 16:
        g = grad(x)
        y[:2], y[-2:] = g[:2], g[-2:]
    else:
        y[:2], y[-2:] = grad(x[:8])[:2], grad(x[-8:])[-2:]
    return y
