"""Least-squares sine fit: the Fourier coefficient of a dwell channel at a known frequency.

Offset, linear trend, fundamental and harmonics 2..K in one least-squares
solve; exact for any window length (unlike a DFT bin), and the offset, trend
and harmonics stay out of the fundamental.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import RecordError, UsageError

__all__ = ["ChannelFit", "fit_sine"]


@dataclass(frozen=True)
class ChannelFit:
    """Least-squares sine fit of one channel over a dwell's analysis window."""

    phasor: complex
    """Complex Fourier coefficient at the excitation frequency: the fundamental
    is ``Re(phasor exp(j 2 pi f t))``, channel's SI unit, ``t`` from the window start."""
    offset: float
    """Fitted constant (bias) over the window, SI unit."""
    outside_share: float
    """Share of the channel's power (offset and linear trend removed) outside the
    fundamental: harmonics plus everything else (noise, non-periodic), 0..1."""
    harmonic_share: float
    """Share of that power in harmonics 2..K of the excitation, 0..1."""

    @property
    def amplitude(self) -> float:
        """Amplitude of the fundamental, SI unit."""
        return float(abs(self.phasor))


def check_harmonics(harmonics) -> int:
    """``harmonics`` as an int >= 1 (1: the fundamental alone), else a UsageError."""
    try:
        h = int(harmonics)
    except (TypeError, ValueError, OverflowError):
        h = None
    if isinstance(harmonics, bool) or h is None or h != harmonics or h < 1:
        raise UsageError(f"--harmonics (highest harmonic fitted) must be an integer >= 1 "
                         f"(1: the fundamental alone), got {harmonics!r}")
    return h


def fit_sine(x, *, fs: float, frequency_hz: float, harmonics: int = 5) -> ChannelFit:
    """Least-squares fit of offset + linear trend + fundamental + harmonics.

    Parameters
    ----------
    x : array_like
        Samples over the analysis window (a whole number of periods), any unit.
    fs : float
        Sample rate, Hz.
    frequency_hz : float
        Excitation (fundamental) frequency, Hz.
    harmonics : int
        Highest harmonic fitted (>= 1); harmonics at or above ``fs/2`` are left out.

    Returns
    -------
    ChannelFit
        Phasor and offset in the unit of ``x``; shares 0..1.

    Raises
    ------
    UsageError
        ``harmonics`` is not an integer >= 1.
    """
    x = np.asarray(x, dtype=float)
    return fit_columns(x[:, None], fs=fs, frequency_hz=frequency_hz,
                        harmonics=check_harmonics(harmonics))[0]


def fit_columns(X, *, fs: float, frequency_hz: float, harmonics: int,
                 decay_rate: float | None = None) -> list[ChannelFit]:
    """:func:`fit_sine` of each column of ``X`` (one least-squares solve).

    ``decay_rate`` (1/s) adds the column ``exp(-decay_rate t)``: the start-up
    transient of a first-order high-pass (AC coupling, ``2 pi f_c``), removed
    with the offset and trend rather than counted as distortion.
    """
    n = X.shape[0]
    t = np.arange(n) / fs
    om = 2 * np.pi * frequency_hz
    ks = [k for k in range(1, harmonics + 1) if k == 1 or k * frequency_hz < fs / 2]
    tau = (t - t.mean()) / max(t[-1] - t[0], 1.0 / fs)  # trend column of order 1
    cols = [np.ones(n), tau]
    if decay_rate and decay_rate * n / fs > 0.05:  # slower: offset and trend absorb it
        cols.append(np.exp(-decay_rate * t))
    nb = len(cols)  # background columns: offset, trend (, decay)
    for k in ks:
        cols += [np.cos(k * om * t), np.sin(k * om * t)]
    M = np.column_stack(cols)
    # normal equations: the sines are near-orthogonal over whole periods (condition of
    # M^T M ~ 12; up to ~1e7 with a slow decay column, whose ill-conditioning stays among
    # the background columns), as accurate as QR here and far cheaper
    C = np.linalg.solve(M.T @ M, M.T @ X)
    out = []
    for j in range(X.shape[1]):
        x, c = X[:, j], C[:, j]
        detr = x - M[:, :nb] @ c[:nb]
        fund = M[:, nb:nb + 2] @ c[nb:nb + 2]
        harm = M[:, nb + 2:] @ c[nb + 2:] if len(ks) > 1 else np.zeros(n)
        p_tot = float(np.mean(detr**2))
        if p_tot == 0.0:
            share = harm_share = 0.0
        else:
            share = float(np.mean((detr - fund) ** 2) / p_tot)
            harm_share = float(np.mean(harm**2) / p_tot)
        # x = a cos + b sin = Re((a - j b) e^{j om t}); the offset is the mean level
        out.append(ChannelFit(complex(c[nb], -c[nb + 1]), float(c[0]), share, harm_share))
    return out


def dominant_frequency(w, fs: float, label: str) -> float:
    """Frequency of the strongest sine in ``w``: FFT peak refined by the LS fit, Hz."""
    from scipy.optimize import minimize_scalar

    w = np.asarray(w, dtype=float) - np.mean(w)
    n = w.size
    nfft = 1 << int(np.ceil(np.log2(8 * n)))
    spec = np.abs(np.fft.rfft(w * np.hanning(n), nfft))
    spec[0] = 0.0
    k = int(np.argmax(spec))
    if k == 0 or spec[k] == 0.0:
        raise RecordError(f"{label}: channel w has no oscillation; cannot find a dwell frequency")
    df = fs / nfft
    t = np.arange(n) / fs

    def neg_power(f):  # minus the power explained by [1, cos, sin] at f: least residual
        M = np.column_stack([np.ones(n), np.cos(2 * np.pi * f * t), np.sin(2 * np.pi * f * t)])
        b = M.T @ w
        return -float(np.linalg.solve(M.T @ M, b) @ b)

    lo, hi = max((k - 4) * df, df / 4), min((k + 4) * df, fs / 2)
    res = minimize_scalar(neg_power, bounds=(lo, hi), method="bounded",
                          options={"xatol": 1e-9 * fs})
    return float(res.x)
