"""Welch-accumulated cross-spectral matrices (the conventions of :func:`scipy.signal.csd`).

Every auto- and cross-spectrum of several signals in one pass over the
segments, with a block of segments in memory at a time: the random-record FRF
and the frequency-domain fit of long records use it.
"""

from __future__ import annotations

import numpy as np

__all__ = ["WelchSpectra", "welch_spectra"]


class WelchSpectra:
    """Welch-accumulated cross-spectra of the columns of ``x`` (scipy's ``csd`` conventions).

    Attributes
    ----------
    S : ndarray, shape (nbins, m, m), complex
        ``sum_s conj(Z_s) Z_s^T`` over the segments (unscaled: the window's
        DFT of each detrended segment).
    f : ndarray
        Bin frequencies, Hz.
    nseg, nperseg : int
    win_energy : float
        ``sum w^2`` of the window.
    mean_square : ndarray, shape (m,)
        Mean square of each column over the whole record.
    """

    def __init__(self, S, f, nseg, nperseg, win_energy, mean_square):
        self.S, self.f, self.nseg, self.nperseg = S, f, nseg, nperseg
        self.win_energy, self.mean_square = win_energy, mean_square

    def csd(self, i: int, j: int, *, fs: float) -> np.ndarray:
        """``scipy.signal.csd(x[:, i], x[:, j], fs=fs, window=..., nperseg=nperseg,
        noverlap=...)`` (density, one-sided, ``conj(X_i) X_j``), units of the columns squared
        per Hz."""
        P = self.S[:, i, j] / (self.nseg * fs * self.win_energy)
        P = P.copy()
        P[1:] *= 2.0
        if self.nperseg % 2 == 0:
            P[-1] /= 2.0
        return P


def welch_spectra(columns, nperseg: int, *, noverlap: int | None = None, window="hann",
                  f_max: float | None = None, fs: float, block: int = 16) -> WelchSpectra:
    """Accumulate the cross-spectral matrix of ``columns`` over windowed, overlapping segments.

    Parameters
    ----------
    columns : sequence of ndarray, each shape (N,)
        Signals (SI); read segment by segment.
    nperseg : int
        Segment length, samples.
    noverlap : int, optional
        Overlap, samples (default ``nperseg // 2``).
    window : str or tuple
        Window of :func:`scipy.signal.get_window` (default Hann, DFT-even as ``csd``'s).
    f_max : float, optional
        Keep bins up to this frequency, Hz (default: all).
    fs : float
        Sample rate, Hz.
    block : int
        Segments transformed at once.

    Returns
    -------
    WelchSpectra
    """
    N = columns[0].shape[0]
    m = len(columns)
    step = nperseg - (nperseg // 2 if noverlap is None else int(noverlap))
    nseg = (N - nperseg) // step + 1
    if isinstance(window, str) and window in ("hann", "hanning") and nperseg > 1:
        # get_window's DFT-even Hann written out: importing scipy.signal costs a fit's
        # frequency-domain warm start about 0.5 s of a 1 s process
        win = 0.5 - 0.5 * np.cos(2 * np.pi * np.arange(nperseg) / nperseg)
    else:
        from scipy.signal import get_window

        win = get_window(window, nperseg)
    f = np.fft.rfftfreq(nperseg, 1 / fs)
    nb = f.size if f_max is None else int(np.searchsorted(f, f_max, side="right"))
    ms = np.array([float(np.mean(np.square(c))) for c in columns])
    # an all-zero column (an absent F_c of a fit's inputs) has zero spectra: its rows and
    # columns of S are left zero instead of transformed (with finite data only, where a
    # zero times the others' transforms is zero, not NaN)
    live = [j for j, c in enumerate(columns) if np.any(c)]
    if len(live) < m and not all(np.all(np.isfinite(columns[j])) for j in live):
        live = list(range(m))
    ml = len(live)
    Sl = np.zeros((nb, ml, ml), dtype=complex)
    for s0 in range(0, nseg, block):
        ss = range(s0, min(nseg, s0 + block))
        seg = np.empty((len(ss), ml, nperseg))
        for i, s in enumerate(ss):
            a = s * step
            for jl, j in enumerate(live):
                seg[i, jl] = columns[j][a:a + nperseg]
        seg -= seg.mean(axis=2, keepdims=True)  # detrend="constant"
        seg *= win
        Z = np.fft.rfft(seg, axis=2)[:, :, :nb]  # (segments, live columns, nb)
        Sl += np.einsum("sik,sjk->kij", Z.conj(), Z)
    if ml == m:
        S = Sl
    else:
        S = np.zeros((nb, m, m), dtype=complex)
        S[:, np.array(live)[:, None], np.array(live)[None, :]] = Sl
    return WelchSpectra(S, f[:nb], nseg, nperseg, float(np.sum(win**2)), ms)
