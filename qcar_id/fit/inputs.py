"""What a fit of one record works on: its input and output arrays, scales and chain.

:func:`prepare_inputs` is shared by the fits (:mod:`qcar_id.fit.core`, the extended
fit), ``validate`` (linear and extended) and the benchmarks; it imports nothing of the
solvers, so each of them reaches it without the fit's internals.
"""

from __future__ import annotations

import numpy as np

from ..errors import RecordError
from ..records import Record
from .options import FitOptions

__all__ = ["highpass1", "prepare_inputs", "record_chain"]


def prepare_inputs(rec: Record, options: FitOptions):
    """The arrays a fit of one record works on.

    Parameters
    ----------
    rec : Record
        Needs ``w`` (m) and the channels of ``options``; ``w_dot`` (m/s) is
        derived from ``w`` when absent, a recorded ``F_d``/``F_c`` (N) is a
        known input when ``options.use_fd``.
    options : FitOptions

    Returns
    -------
    u : ndarray, shape (N, 4)
        Inputs ``w`` (m), ``w_dot`` (m/s), ``F_d``, ``F_c`` (N; zero when absent).
    y : ndarray, shape (N, ny)
        Measured channels of ``options.channels`` (m/s^2, m, N).
    scale : ndarray, shape (ny,)
        RMS of each measured channel (its unit), the residual scale; for a position
        the RMS about its mean (an encoder's zero is arbitrary and must not weigh).
    ac : dict
        ``{"F_t": (b, a, fc)}`` for an AC-coupled ``F_t`` (``fc`` in Hz), else empty.
    notes : list of str
        Remarks for the result (derived ``w_dot``, AC coupling).

    Raises
    ------
    RecordError
        Missing channel, fewer than 200 samples, an all-zero channel or no excitation.
    """
    rec.require("w", *options.channels, purpose="fit")
    notes = []
    w = rec["w"]
    if "w_dot" in rec:
        wd = rec["w_dot"]
    else:
        from ..excitation import derivative

        wd = derivative(w, fs=rec.sample_rate_hz)
        notes.append(f"{rec.label}: no w_dot channel; derived from w by the cubic-spline derivative")
    n = rec.n
    cols = [w, wd]
    for ch in ("F_d", "F_c"):
        if options.use_fd and ch in rec:
            cols.append(rec[ch])
        else:
            cols.append(np.zeros(n))
    u = np.column_stack(cols)
    y = np.column_stack([rec[c] for c in options.channels])
    if n < 200:
        raise RecordError(f"{rec.label}: {n} samples is too short to fit (need >= 200)")
    scale = np.sqrt(np.mean(y**2, axis=0))
    for j, c in enumerate(options.channels):
        if c in ("x_s", "x_u"):
            scale[j] = np.std(y[:, j])
    for c, s in zip(options.channels, scale, strict=True):
        if not s > 0:
            raise RecordError(f"{rec.label}: channel {c} is all zero; cannot fit to it")
    if not np.sqrt(np.mean(w**2)) > 0 and not np.any(u[:, 2:]):
        raise RecordError(f"{rec.label}: inputs w, F_d, F_c are all zero; nothing excites the model")
    ac = {}
    fc = rec.ft_ac_coupling_hz
    if "F_t" in options.channels and fc:
        ac["F_t"] = (*highpass1(fc, fs=rec.sample_rate_hz), fc)
        notes.append(f"{rec.label}: F_t is AC-coupled at {fc:g} Hz; the model's F_t is high-passed the same way")
    return u, y, scale, ac, notes


def highpass1(fc: float, *, fs: float) -> tuple[tuple[float, float], tuple[float, float]]:
    """``b, a`` of ``scipy.signal.butter(1, fc, "highpass", fs=fs)`` (bilinear, prewarped).

    Written out so a fit does not import :mod:`scipy.signal` (about a second).

    Parameters
    ----------
    fc : float
        Corner frequency, Hz.
    fs : float
        Sample rate, Hz.

    Returns
    -------
    b, a : tuple of float
        Numerator and denominator of the digital filter in ``z^-1`` (dimensionless).
    """
    K = np.tan(np.pi * fc / fs)
    return (1 / (1 + K), -1 / (1 + K)), (1.0, (K - 1) / (K + 1))


def record_chain(rec: Record, channels):
    """The measurement chain of ``channels`` of ``rec`` by the linear model's rules
    (:meth:`qcar_id.chain.MeasurementChain.from_record` with ``linear=True``)."""
    from ..chain import MeasurementChain

    return MeasurementChain.from_record(rec, channels, linear=True)
