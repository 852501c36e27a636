"""Frequency-domain fit of a long record on Welch-averaged spectra.

The full-DFT problem (:class:`~qcar_id.fit.freqdomain.FreqDomainRecord`) has
one bin per ``1/T`` Hz, so its size (and the FFT's memory) grows with the
record.  Here the record is cut into segments of ``nperseg`` samples (Hann
window, half overlap, each segment's mean removed: the conventions of
:func:`scipy.signal.csd`), and each segment's DFT ``z_s = [U_s, Y_s]`` at the
bins of the band is accumulated into the cross-spectral matrix
``S(k) = sum_s conj(z_s) z_s^T`` of inputs and outputs; nothing else of the
record is kept.  The output error summed over the segments is exactly a
quadratic form in ``S``::

    sum_s |Y_c,s - G_c U_s|^2 = v' S v,   v = [-G_c, 1]  (inputs and channel c)

and with ``S = R^H R`` (``R = diag(sqrt(lambda)) V^H`` from ``eigh``) each row
of ``R`` is a pseudo-bin with inputs ``R[i, :4]`` and output ``R[i, 4 + c]``:
the same compiled bin function as the full DFT, on ``(4 + ny) K`` rows
where ``K`` is the number of bins in the band at resolution ``fs / nperseg``.
The problem size depends on the band and resolution only.

Transients.  A record that does not start and end at rest leaks a transient
into every segment (and the segment edges cut the response).  A transient
term per segment would need ``2 (deg + 1)`` variables per segment and
channel; instead the segments are windowed and the transient is treated as
leakage, part of the noise: this is the fit to H1-type estimates.  Its bias
is the Hann window's smoothing of ``G`` over about two bins, relative
``O((df / B)^2)`` with ``df = fs / nperseg`` and ``B`` the half-power
bandwidth of the lightest-damped mode (a body mode about 1 Hz wide against
``df = 1/60`` Hz with the default 60 s segments), plus the leakage of the
record's own start-up transient, which the averaging over the segments
divides by their number.  On simulated records (tests/test_fit_welch.py) the
estimates lay within about one standard error of the truth.

Weights.  Each segment's bin has variance ``sigma_c^2 sum w^2`` under white
output noise, and the sum over ``nseg`` segments replaces ``N / nperseg``
independent ones, so each residual is weighted by ``sqrt(2 N / (nperseg nseg
sum w^2)) / rms_c``: the full DFT's Parseval weights, the cost comparable to
the time domain's, and the white-noise maximum-likelihood fit, as the time
domain and the full DFT assume.  ``weights="noise"`` (``FitOptions.welch_weights``)
weights each bin by the inverse of its estimated noise standard deviation
instead (sample maximum likelihood, for coloured noise): the residual spectrum
of the nonparametric (H1) estimate, ``S_cc - S_cu S_uu^+ S_uc``, divided by
``nseg - rank(S_uu)``, smoothed over 9 bins, relative to its mean over the band.
On a 300 s, 200 Hz record with 2 % white sensor noise those weights widened
the standard errors 1.5-1.7x against white weights (from 5-29 segments the
estimate is noisy, and the H1 residual at the resonances holds leakage), so
they are not the default.  With white weights, 60 s segments gave standard
errors within 3 % of the full DFT's, 20 s segments 18 % wider (the Hann
window and the coarser resolution lose information).  The half-overlapping
segments are correlated (Welch: the variance of an average is about 1.06
times that of independent segments' for the Hann window), so the
observations are counted as ``2 K N / nperseg`` per channel, the number of
real numbers of the band in the record's full DFT.
"""

from __future__ import annotations

import numpy as np

from ..frf.spectra import WelchSpectra, welch_spectra
from .freqdomain import FreqDomainRecord, FreqKernel, bin_evaluator
from .symbolic import MOTION

__all__ = ["WelchFreqDomainRecord", "simulate_chunked", "welch_band"]

_NP = 7  # the seven linear parameters (qcar_id.params.PARAM_NAMES)

#: Bins over which each bin's noise variance is smoothed (odd).
NOISE_SMOOTH_BINS = 9


def welch_band(sp: WelchSpectra, fs: float) -> tuple[float, float]:
    """:func:`~qcar_id.fit.freqdomain.default_band` on the averaged input spectra.

    The inputs ``w``, ``F_d``, ``F_c`` (columns 0, 2, 3) each normalised by
    their mean square, smoothed over 0.1 % of the bins, within 30 dB of the peak.
    """
    P = np.zeros(sp.f.size)
    for j in (0, 2, 3):
        if sp.mean_square[j] > 0:
            P += sp.S[:, j, j].real / sp.mean_square[j]
    P[0] = 0.0
    k = max(3, sp.nperseg // 2000)
    Ps = np.convolve(P, np.ones(k) / k, mode="same")
    sel = np.nonzero(Ps >= 1e-3 * Ps.max())[0]
    lo, hi = sp.f[max(sel[0], 1)], min(sp.f[sel[-1]], 0.4 * fs)
    return float(lo), float(hi)


def _smooth(x: np.ndarray, k: int) -> np.ndarray:
    """Running mean over ``k`` bins along axis 0, edges averaged over the bins that exist."""
    ker = np.ones(k)
    num = np.apply_along_axis(lambda c: np.convolve(c, ker, mode="same"), 0, x)
    den = np.convolve(np.ones(x.shape[0]), ker, mode="same")
    return num / den[:, None]


class WelchFreqDomainRecord(FreqDomainRecord):
    """A long record prepared for the frequency-domain fit on Welch-averaged spectra.

    Same interface as :class:`~qcar_id.fit.freqdomain.FreqDomainRecord` (the
    same compiled bin function, without transient variables).

    Parameters
    ----------
    u, y, scale, fs, channels, ac, band, label
        As :class:`~qcar_id.fit.freqdomain.FreqDomainRecord`.
    nperseg : int
        Segment length, samples (resolution ``fs / nperseg`` Hz).
    weights : {"white", "noise"}
        Per-bin weights: white output noise (every bin's variance the window's energy
        times the noise variance), or each bin's estimated noise variance (module docs).
    """

    def __init__(self, u, y, scale, fs, channels, ac, band, nperseg, label="record",
                 weights="white", chain=None):
        from ..errors import UsageError

        self.u, self.y, self.scale, self.fs = u, y, scale, fs
        self.channels = tuple(channels)
        self.ac = ac
        self.chain = chain if chain is not None and not chain.is_identity else None
        self.model_channels = (tuple(c.source for c in self.chain.channels) if self.chain
                               else self.channels)
        self.deg = -1  # no transient term: leakage of the windowed segments
        N = u.shape[0]
        self.N = N
        ny = len(self.channels)
        nperseg = int(min(nperseg, N))
        self.nperseg = nperseg
        cols = [u[:, j] for j in range(4)] + [y[:, i] for i in range(ny)]
        f_max = 0.4 * fs if band is None else band[1]
        sp = welch_spectra(cols, nperseg, f_max=f_max, fs=fs)
        self.spectra = sp
        self.nseg = sp.nseg
        if band is None:
            band = welch_band(sp, fs)
        lo, hi = band
        sel = np.nonzero((sp.f >= lo) & (sp.f <= hi) & (sp.f > 0))[0]
        if sel.size < 20:
            raise UsageError(f"{label}: band {lo:g}:{hi:g} Hz holds {sel.size} bins of "
                             f"{nperseg / fs:g} s Welch segments; need >= 20")
        f = sp.f[sel]
        self.band = (float(f[0]), float(f[-1]))
        self.freqs_hz = f
        K = sel.size
        S = sp.S[sel]
        m = 4 + ny
        # the factor R (S = R^H R): row i of R is a pseudo-bin, inputs R[i, :4], outputs R[i, 4:]
        lam, Vv = np.linalg.eigh(S)
        lam = np.clip(lam, 0.0, None)
        R = np.sqrt(lam)[:, :, None] * np.conj(np.swapaxes(Vv, 1, 2))  # (K, m rows, m)
        # noise variance of each bin: the residual spectrum of the H1 estimate
        Suu = S[:, :4, :4]
        Suy = S[:, :4, 4:]
        Sinv = np.linalg.pinv(Suu, rcond=1e-10, hermitian=True)
        resid = np.einsum("kii->ki", S[:, 4:, 4:]).real - np.einsum(
            "kuc,kuv,kvc->kc", Suy.conj(), Sinv, Suy).real
        rank = int(np.max(np.linalg.matrix_rank(Suu, hermitian=True, rtol=1e-10)))
        var = np.maximum(resid, 0.0) / max(self.nseg - rank, 1)
        var = _smooth(var, min(NOISE_SMOOTH_BINS, K))
        mean_var = var.mean(axis=0)
        tiny = 1e-12 * np.maximum(mean_var, 1e-300)
        rel = np.sqrt(mean_var[None, :] / np.maximum(var, tiny[None, :]))  # (K, ny)
        if weights == "white":
            rel = np.ones_like(rel)
        white = np.sqrt(2.0 * N / (nperseg * self.nseg * sp.win_energy)) / np.asarray(scale)
        wgt = rel * white[None, :]
        om = 2 * np.pi * f
        w_hi = 2 * np.pi * self.band[1]
        zk = np.exp(-1j * om / fs)
        KP = K * m
        rows = [np.repeat(om, m), np.repeat(om / w_hi, m)]
        Rf = R.reshape(KP, m)
        for j in range(4):
            rows += [Rf[:, j].real, Rf[:, j].imag]
        ac_flags = []
        Hch = self.chain.frequency_response(f) if self.chain else None
        for i, ch in enumerate(self.channels):
            if ch in ac:
                b, a, _fc = ac[ch]
                H = (b[0] + b[1] * zk) / (a[0] + a[1] * zk)
                ac_flags.append(True)
            else:
                H = np.ones(K, dtype=complex)
                ac_flags.append(False)
            if Hch is not None:  # the chain's exact response (its end transients: leakage)
                H = H * Hch[i]
            Hp = np.repeat(H, m)
            rows += [Rf[:, 4 + i].real, Rf[:, 4 + i].imag, Hp.real, Hp.imag, np.zeros(KP),
                     np.repeat(wgt[:, i], m)]
        self.ac_flags = tuple(ac_flags)
        self.packed = np.vstack(rows).ravel(order="F")
        self.K = KP  # rows of the bin table (pseudo-bins)
        self.n_bins = K
        self._rj, self.compile_status = bin_evaluator(self.model_channels, self.ac_flags, self.deg, KP)
        self.nc = self._rj.size1_in(0) - _NP
        self.nv = _NP + self.nc
        self.kernel = FreqKernel(self._rj, self.nv, ("welch", self.model_channels, self.ac_flags, KP,
                                                       id(self._rj)))
        self.n = 0
        #: real observations of the band in the record's full DFT, per channel
        self.obs_per_channel = max(int(round(2 * K * N / nperseg)), 1)
        self.n_obs = self.obs_per_channel * ny
        self.Y = None

    def channel_rss(self, V, pref, y_model=None, residuals=None):
        """Sum of squared weighted residuals per channel, and the observations of each.

        ``residuals``: :meth:`residuals` at ``V`` when the caller has them (the solver's
        last evaluation), not evaluated again.

        Returns
        -------
        rss : ndarray, shape (ny,)
            Dimensionless: ``sum_s |e_s|^2`` over segments and bins, weighted.
        n_obs : ndarray, shape (ny,)
            ``2 K N / nperseg`` (see the module docs).
        """
        r = (self.residuals(V, pref) if residuals is None else np.asarray(residuals)).reshape(
            self.K, len(self.channels), 2)
        return (r**2).sum(axis=(0, 2)), np.full(len(self.channels), self.obs_per_channel)

    def simulate(self, V, pref, chunk: int = 1 << 18):
        """Time-domain outputs at the fitted parameters (Hermite model), in chunks.

        As :meth:`FreqDomainRecord.simulate`, with the initial state fitted
        on the first segment (``nperseg`` samples: the free response has died
        out long before its end) and the offsets of the motion channels on the
        whole record; the simulation carries its modal state from chunk to chunk.

        Returns
        -------
        ndarray, shape (N, ny)
            Model outputs in the channels' units (m/s^2, N).
        """
        from ..model.discrete import free_responses
        from ._nummats import discrete_matrices
        from ._simpass import fit_free

        M = min(self.N, self.nperseg)
        if self.chain is not None:
            return self._simulate_chain(V, pref, [ch in MOTION for ch in self.channels], nfree=M)
        mats = discrete_matrices(1.0 / self.fs, "hermite", self.channels, self.ac)
        Ad, B0, B1, C, D = (np.asarray(x) for x in mats(V[:_NP], pref)[-5:])
        n = Ad.shape[0]
        ny = len(self.channels)
        # the same sums in one compiled pass (the state's over M samples)
        got = fit_free(Ad, B0, B1, C, D, self.u, self.y,
                       1.0 / np.asarray(self.scale, dtype=float),
                       [ch in MOTION for ch in self.channels], nfree=M,
                       solve=lambda G, b: np.linalg.lstsq(G, b, rcond=None)[0])
        if got is not None:
            return got[0]
        y0 = simulate_chunked(Ad, B0, B1, C, D, self.u, chunk=chunk)
        basis = free_responses(Ad, C, M)  # (M, ny, n)
        off = [i for i, ch in enumerate(self.channels) if ch in MOTION]
        w2 = 1.0 / np.asarray(self.scale, dtype=float) ** 2
        r = self.y - y0
        nt = n + len(off)
        G = np.zeros((nt, nt))
        b = np.zeros(nt)
        G[:n, :n] = np.einsum("kci,kcj,c->ij", basis, basis, w2)
        b[:n] = np.einsum("kci,kc,c->i", basis, r[:M], w2)
        for q, c in enumerate(off):
            G[n + q, n + q] = self.N * w2[c]
            G[:n, n + q] = G[n + q, :n] = basis[:, c, :].sum(axis=0) * w2[c]
            b[n + q] = r[:, c].sum() * w2[c]
        coef = np.linalg.lstsq(G, b, rcond=None)[0]
        y0[:M] += np.einsum("kci,i->kc", basis, coef[:n])
        for q, c in enumerate(off):
            y0[:, c] += coef[n + q]
        del r
        return y0.reshape(self.N, ny)


def simulate_chunked(Ad, B0, B1, C, D, u, xi0=None, *, chunk: int = 1 << 18) -> np.ndarray:
    """:func:`~qcar_id.model.discrete.simulate_discrete` over chunks of ``u``, the modal state
    carried from chunk to chunk (memory: the outputs plus one chunk's modes).

    Parameters
    ----------
    Ad, B0, B1, C, D : ndarray
        Discrete model, SI.
    u : ndarray, shape (N, 4)
        Inputs ``w`` (m), ``w_dot`` (m/s), ``F_d``, ``F_c`` (N).
    xi0 : ndarray, optional
        Initial state (zero when ``None``).
    chunk : int
        Samples per chunk.

    Returns
    -------
    ndarray, shape (N, ny)
        Outputs in the channels' units.
    """
    from scipy.signal import lfilter

    from ..model.discrete import modal

    lam, Vm, Vi = modal(Ad)
    N = u.shape[0]
    CV = C @ Vm
    out = np.empty((N, C.shape[0]))
    q = (Vi @ (np.zeros(Ad.shape[0]) if xi0 is None else np.asarray(xi0, dtype=float))).astype(complex)
    Bm0, Bm1 = Vi @ B0, Vi @ B1  # modal input matrices
    for a in range(0, N, chunk):
        e = min(N, a + chunk)
        uc = u[a:e]
        u1 = u[a + 1:e + 1] if e < N else np.vstack([u[a + 1:e], u[-1:]])
        # column by column: skinny products (L x 4 by 4 x n) are slow as matrix products
        y = _cols(uc, D.T)
        for i, li in enumerate(lam):
            ci = _cols(uc, Bm0[i][:, None])[:, 0] + _cols(u1, Bm1[i][:, None])[:, 0]
            # q_k = lam q_(k-1) + c_(k-1): lfilter([0, 1], [1, -lam]); zi is the state at sample a
            qi, zf = lfilter([0.0, 1.0], [1.0, -li], ci, zi=q[i:i + 1])
            q[i] = zf[0]
            for j in range(y.shape[1]):
                y[:, j] += (qi * CV[j, i]).real
        out[a:e] = y
    return out


def _cols(x: np.ndarray, M: np.ndarray) -> np.ndarray:
    """``x @ M`` for a tall ``x`` with few columns, as a sum of scaled columns."""
    out = np.zeros((x.shape[0], M.shape[1]), dtype=np.result_type(x, M))
    for j in range(x.shape[1]):
        for m in range(M.shape[1]):
            if M[j, m] != 0:
                out[:, m] += x[:, j] * M[j, m]
    return out
