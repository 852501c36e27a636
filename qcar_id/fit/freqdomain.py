"""Frequency-domain output-error problem: the exact continuous model at the DFT bins.

For each record and channel ``c``, at the DFT bins ``k`` inside the band::

    Y_c(k) = H_c(k) [G_c,w(jw) W(k) + G_c,wdot(jw) Wdot(k) + G_c,Fd(jw) Fd(k) + G_c,Fc(jw) Fc(k)]
             + T_c(jw) / (Delta(jw) L_c(jw))

with ``G`` the closed-form transfer functions of the continuous model
(:func:`qcar_id.fit.symbolic.frf_sx`), ``H_c`` the digital AC-coupling
high-pass for an AC-coupled ``F_t`` (1 otherwise), ``Delta`` the model's
denominator and ``T_c`` a complex polynomial of low degree in
``j w / w_hi``: the transient (leakage) term of a record that does not start
and end at rest, as in frequency-domain system identification (Pintelon and
Schoukens).  ``L_c`` is ``1 + j w / w_c`` for an AC-coupled channel (its own
transient), else 1.  The decision variables are the seven log-scaled
parameters and the polynomial coefficients (linear, in units of the
channel's spectrum level).  Residuals are weighted by ``sqrt(2/N) / rms_c``,
so the cost is comparable to the time domain's by Parseval.
"""

from __future__ import annotations

import os

import casadi as ca
import numpy as np

from ._compile import compiled_for
from ._fdpass import n_coefficients
from ._nummats import discrete_matrices
from .symbolic import MOTION, frf_sx

__all__ = ["FreqDomainRecord", "default_band"]

_NP = 7
_FN_CACHE: dict[tuple, ca.Function] = {}


def default_band(u: np.ndarray, fs: float) -> tuple[float, float]:
    """Band where the input has power: the smoothed input spectrum within 30 dB of its peak.

    The input spectrum is ``|W|^2`` plus ``|F_d|^2`` and ``|F_c|^2``, each
    normalised by its channel's mean square, smoothed over 0.1 % of the bins.

    Parameters
    ----------
    u : ndarray, shape (N, 4)
        Inputs ``w`` (m), ``w_dot`` (m/s), ``F_d``, ``F_c`` (N).
    fs : float
        Sample rate, Hz.

    Returns
    -------
    (float, float)
        Lowest and highest frequency of the band, Hz (at most ``0.4 fs``).
    """
    N = u.shape[0]
    P = np.zeros(N // 2 + 1)
    for j in (0, 2, 3):
        x = u[:, j]
        r = np.sqrt(np.mean(x**2))
        if r > 0:
            P += np.abs(np.fft.rfft(x / r)) ** 2
    P[0] = 0.0
    k = max(3, N // 2000)
    Ps = np.convolve(P, np.ones(k) / k, mode="same")
    sel = np.nonzero(Ps >= 1e-3 * Ps.max())[0]
    f = np.fft.rfftfreq(N, 1 / fs)
    lo, hi = f[max(sel[0], 1)], min(f[sel[-1]], 0.4 * fs)
    return float(lo), float(hi)


def _bin_function(channels, ac_flags, deg, filt=()):
    """Per bin the weighted residuals; ``filt[c]``: channel ``c``'s transient term goes through
    its ``H`` too (a channel filtered or derived on import: its leakage is filtered)."""
    filt = tuple(bool(x) for x in filt) or (False,) * len(channels)
    key = (tuple(channels), tuple(ac_flags), deg) + ((filt,) if any(filt) else ())
    f = _FN_CACHE.get(key)
    if f is not None:
        return f
    ny = len(channels)
    z = ca.SX.sym("z", _NP)
    pref = ca.SX.sym("pref", _NP)
    th = pref * ca.exp(z)
    ncoef = [n_coefficients(deg, a) for a in ac_flags]
    c = ca.SX.sym("c", 2 * sum(ncoef))
    # per bin: omega, sigma = omega/omega_hi, 4 inputs (re, im), per channel Y (re, im),
    # H (re, im), 1/omega_c (0 if not AC), weight
    d = ca.SX.sym("d", 2 + 8 + ny * 6)
    om, sig = d[0], d[1]
    inputs = {k: (d[2 + 2 * i], d[3 + 2 * i]) for i, k in enumerate(("w", "w_dot", "F_d", "F_c"))}
    out = frf_sx(th, om, inputs, channels)
    den = out["den"]
    res = []
    q = 0
    for i, ch in enumerate(channels):
        b = 10 + 6 * i
        Yr, Yi, Hr, Hi, inv_wc, wgt = (d[b + j] for j in range(6))
        G = out[ch]
        Hc = type(G)(Hr, Hi)
        model = Hc * G
        # transient polynomial sum c_m (j sigma)^m, complex coefficients
        pr, pi = 0, 0
        sp_re, sp_im = 1.0, 0.0  # (j sigma)^m
        for _m in range(ncoef[i]):
            cr, ci = c[q], c[q + 1]
            q += 2
            pr = pr + cr * sp_re - ci * sp_im
            pi = pi + cr * sp_im + ci * sp_re
            sp_re, sp_im = -sp_im * sig, sp_re * sig
        if ncoef[i]:
            poly = type(G)(pr, pi)
            L = type(G)(1.0, om * inv_wc)
            tr = poly / (den * L)
            if filt[i]:
                tr = Hc * tr
            # spectrum level of the channel: the transient coefficients are relative to it
            level = 1.0 / wgt
            model = model + tr * level
        res += [wgt * (model.re - Yr), wgt * (model.im - Yi)]
    f = ca.Function("qcar_bin", [z, pref, c, d], [ca.vertcat(*res)])
    _FN_CACHE[key] = f
    return f


_RJ_CACHE: dict[tuple, tuple[ca.Function, str]] = {}


def _rj_function(channels, ac_flags, deg, K, filt=()):
    """Cost, ``J'r``, ``J'J`` summed over ``K`` bins, and the residuals (compiled per bin)."""
    filt = tuple(bool(x) for x in filt) if any(filt) else ()
    key = (tuple(channels), tuple(ac_flags), deg, K) + ((filt,) if filt else ())
    got = _RJ_CACHE.get(key)
    if got is None:
        # per-bin residual and its Jacobian, symbolic (SX), compiled once (independent of K)
        name = ("qcar_freq_bin_" + "_".join(channels) + "".join("A" if a else "n" for a in ac_flags)
                + (f"_d{deg}" if deg >= 0 else "_welch")
                + ("_f" + "".join("1" if x else "0" for x in filt) if filt else ""))
        # from the disk cache without building the graph when it is there
        fbj, how = compiled_for(name, key[:3] + key[4:],
                                lambda: _bin_jacobian(name, channels, ac_flags, deg, filt),
                                (_bin_jacobian, _bin_function, frf_sx))
        got = (_BinMap(fbj, K), how)
        _RJ_CACHE[key] = got
    return got


_EV_CACHE: dict[tuple, tuple[object, str]] = {}


def bin_evaluator(channels, ac_flags, deg, K, filt=()):
    """What evaluates the fit over ``K`` bins: the compiled pass
    (:func:`qcar_id.fit._fdpass.bin_pass`: the C loop with the model generated from the one
    definition; faster than the mapped CasADi function, ``benchmarks/bench_fdpass.py`` and
    benchmarks/README.md; same numbers to rounding) when it compiles, else
    :func:`_rj_function`'s map.

    Returns
    -------
    evaluator, str
        ``evaluate(V, pref, table) -> (cost, J'r, J'J column-major, residuals)``, and how
        it was obtained (``"compiled"``, or :func:`_rj_function`'s status).
    """
    filt = tuple(bool(x) for x in filt) if deg >= 0 and any(filt) else ()
    key = (tuple(channels), tuple(ac_flags), deg, K, bool(os.environ.get("QCAR_ID_NO_COMPILE")), filt)
    got = _EV_CACHE.get(key)
    if got is None:
        from ._fdpass import bin_pass

        bp = bin_pass(channels, ac_flags, deg, K, filt)
        got = (bp, "compiled") if bp is not None else _rj_function(channels, ac_flags, deg, K, filt)
        _EV_CACHE[key] = got
    return got


def _bin_jacobian(name, channels, ac_flags, deg, filt=()):
    """Per bin: cost, gradient ``J'r``, Gauss-Newton ``J'J`` and the residuals (SX)."""
    fb = _bin_function(channels, ac_flags, deg, filt)
    nc = fb.size1_in(2)
    nd = fb.size1_in(3)
    v = ca.SX.sym("v", _NP + nc)
    ps = ca.SX.sym("pref", _NP)
    ds = ca.SX.sym("d", nd)
    rb = fb(v[:_NP], ps, v[_NP:], ds)
    Jb = ca.densify(ca.jacobian(rb, v))
    # summed over bins by the map
    return ca.Function(name, [v, ps, ds], [ca.sumsqr(rb), ca.mtimes(Jb.T, rb), ca.mtimes(Jb.T, Jb), rb],
                       {"cse": True})


_BINS = 256  # bins per call of the mapped bin function


class _BinMap:
    """The compiled per-bin function driven over ``K`` bins, ``_BINS`` at a time.

    Equivalent to ``fbj.map(name, "serial", K, [0, 1], [0, 1, 2])`` (the first
    three outputs summed over the bins, the residuals stacked), to the last bit:
    the sums run bin after bin in the same order, the running total entering
    each chunk as its first row.  That reducing map built a graph of ``K``
    calls: 0.23 s of a 1.3 s ``fit --domain frequency`` process at 60 s and
    1 kHz (K = 1900), growing with ``K``; a plain map is built in O(1).
    """

    def __init__(self, fbj, K):
        self.fbj, self.K = fbj, K
        self.nd = fbj.nnz_in(2)
        self._maps = {}

    def size1_in(self, i):
        return self.fbj.size1_in(i)

    def nnz_in(self, i):
        return self.fbj.nnz_in(i) * (self.K if i == 2 else 1)

    def _map(self, k):
        m = self._maps.get(k)
        if m is None:
            m = self._maps[k] = self.fbj.map("qcar_freq_fgh", "serial", k, [0, 1], [], {})
        return m

    def evaluate(self, V, pref, table):
        """``(cost, J'r, J'J column-major, residuals)`` over all bins (``table``: nd x K, F order)."""
        table = np.ascontiguousarray(table).ravel(order="F") if table.ndim > 1 else table
        sizes = [self.fbj.nnz_out(i) for i in range(4)]
        acc = [np.zeros(n) for n in sizes[:3]]
        res = np.empty(sizes[3] * self.K)
        for k0 in range(0, self.K, _BINS):
            k = min(_BINS, self.K - k0)
            rows = [np.empty((k + 1, n)) for n in sizes[:3]]
            buf, run = self._map(k).buffer()
            buf.set_arg(0, memoryview(V))
            buf.set_arg(1, memoryview(pref))
            buf.set_arg(2, memoryview(table[k0 * self.nd:(k0 + k) * self.nd]))
            for i, r in enumerate(rows):
                r[0] = acc[i]
                buf.set_res(i, memoryview(r[1:]))
            buf.set_res(3, memoryview(res[k0 * sizes[3]:(k0 + k) * sizes[3]]))
            run()
            del buf, run
            # axis 0 of a C-ordered array sums row after row: total + bin k0 + bin k0+1 ...
            # (a single column would be summed pairwise: the cost runs through cumsum)
            acc = [np.cumsum(rows[0][:, 0])[-1:], rows[1].sum(axis=0), rows[2].sum(axis=0)]
        return acc[0][0], acc[1], acc[2], res


class FreqKernel:
    """The data-free part of a frequency-domain record: the mapped bin function and sizes.

    :meth:`evaluate` reads the bins from ``seg`` (:attr:`FreqDomainRecord.packed`,
    handed to each solve: the ``nd x K`` bin table, column-major).
    """

    def __init__(self, rj, nv, signature):
        self.rj, self.nv, self.signature = rj, nv, signature
        self.size = rj.nnz_in(2)
        #: the weighted residuals of the last :meth:`evaluate` (re, im per channel, bin by
        #: bin), which the map computes anyway: the fit's quality figures reuse them
        self.last_residuals = None

    def evaluate(self, V, seg, pref):
        nv = self.nv
        V = np.ascontiguousarray(V, dtype=float)
        pref = np.ascontiguousarray(pref, dtype=float)
        # through buffers: the bins are read where they lie; fresh buffers keep no pointer
        c, g, H, r = self.rj.evaluate(V, pref, np.ascontiguousarray(seg))
        self.last_residuals = r
        return float(c), g, H.reshape(nv, nv, order="F")


def _free_basis(Ad: np.ndarray, C: np.ndarray, N: int) -> np.ndarray:
    """Column ``i``: ``y_k = C Ad^k e_i`` for ``k < N``, the channels one after another.

    :func:`qcar_id.model.discrete.free_responses` stacked as the least-squares columns of
    :meth:`FreqDomainRecord.simulate`, with the modal powers as ``exp(k log(lam))`` and one
    matrix product per channel (an array power and an einsum took ~0.7 s of a 60 s record).

    Returns
    -------
    ndarray, shape (N * ny, n)
        Output unit per state unit.
    """
    from ..model.discrete import modal

    lam, Vm, Vi = modal(Ad)
    P = np.exp(np.outer(np.arange(N), np.log(lam.astype(complex))))  # N x n
    CV = C @ Vm
    return np.vstack([((P * CV[y][None, :]) @ Vi).real for y in range(C.shape[0])])


class FreqDomainRecord:
    """The data of one record prepared for the frequency-domain fit.

    Parameters
    ----------
    u : ndarray, shape (N, 4)
        Inputs ``w`` (m), ``w_dot`` (m/s), ``F_d``, ``F_c`` (N).
    y : ndarray, shape (N, ny)
        Measured channels (m/s^2, N).
    scale : ndarray, shape (ny,)
        Residual scale of each channel (its RMS), SI.
    fs : float
        Sample rate, Hz.
    channels : sequence of str
        Names of the columns of ``y``.
    ac : dict
        ``{"F_t": (b, a, fc)}`` for an AC-coupled channel (``fc`` in Hz).
    band : (float, float) or None
        Band of DFT bins used, Hz (None: :func:`default_band`).
    deg : int
        Degree of the transient polynomial.
    label : str
        Record name, for messages.
    chain : MeasurementChain, optional
        The record's measurement chain (:mod:`qcar_id.chain`): each channel's model is its
        source's transfer function times the chain's exact frequency response (the
        transient term is not filtered: the filter's own end transients count as leakage).
    """

    compile_status = "interpreted"
    offset_channels: tuple[str, ...] = ()

    def __init__(self, u, y, scale, fs, channels, ac, band, deg, label="record", chain=None):
        from ..errors import UsageError

        self.u, self.y, self.scale, self.fs = u, y, scale, fs
        self.channels = tuple(channels)
        self.ac = ac
        self.chain = chain if chain is not None and not chain.is_identity else None
        #: the model output of each channel (its chain's source)
        self.model_channels = (tuple(c.source for c in self.chain.channels) if self.chain
                               else self.channels)
        self.deg = deg
        N = u.shape[0]
        self.N = N
        f = np.fft.rfftfreq(N, 1 / fs)
        if band is None:
            band = default_band(u, fs)
        lo, hi = band
        sel = np.nonzero((f >= lo) & (f <= hi) & (f > 0))[0]
        if sel.size < 20:
            raise UsageError(f"{label}: band {lo:g}:{hi:g} Hz holds {sel.size} DFT bins of a "
                             f"{N / fs:g} s record; need >= 20")
        self.band = (float(f[sel[0]]), float(f[sel[-1]]))
        K = sel.size
        self.K = K
        om = 2 * np.pi * f[sel]
        U = np.fft.rfft(u, axis=0)[sel]
        Y = np.fft.rfft(y, axis=0)[sel]
        ny = len(channels)
        w_hi = 2 * np.pi * self.band[1]
        cols = [om, om / w_hi]
        for j in range(4):
            cols += [U[:, j].real, U[:, j].imag]
        ac_flags = []
        zk = np.exp(-1j * om / fs)
        Hch = self.chain.frequency_response(f[sel]) if self.chain else None
        for i, ch in enumerate(channels):
            wgt = np.sqrt(2.0 / N) / scale[i]
            if ch in ac:
                b, a, fc = ac[ch]
                H = (b[0] + b[1] * zk) / (a[0] + a[1] * zk)
                inv_wc = 1.0 / (2 * np.pi * fc)
                ac_flags.append(True)
            elif self.chain is not None and self.chain.channels[i].applies_ac:
                # an AC coupling of the chain (the response in Hch): its own transient as the
                # matrices' F_t has it, one more coefficient and L_c
                H = np.ones(K, dtype=complex)
                inv_wc = 1.0 / (2 * np.pi * self.chain.channels[i].ac_coupling_hz)
                ac_flags.append(True)
            else:
                H = np.ones(K, dtype=complex)
                inv_wc = 0.0
                ac_flags.append(False)
            if Hch is not None:
                H = H * Hch[i]
            cols += [Y[:, i].real, Y[:, i].imag, H.real, H.imag, np.full(K, inv_wc), np.full(K, wgt)]
        self.ac_flags = tuple(ac_flags)
        table = np.vstack(cols)
        #: the data of this record in the evaluator's layout (handed to each solve)
        self.packed = table.ravel(order="F")
        #: channels whose transient term goes through the chain's response too
        self.filt = (tuple(not c.is_identity_but_ac for c in self.chain.channels) if self.chain
                     else ())
        self._rj, self.compile_status = bin_evaluator(self.model_channels, self.ac_flags, deg, K,
                                                       self.filt)
        self.nc = self._rj.size1_in(0) - _NP
        self.nv = _NP + self.nc
        self.kernel = FreqKernel(self._rj, self.nv, ("frequency", self.model_channels, self.ac_flags,
                                                       deg, K, self.filt, id(self._rj)))
        self.n = 0
        self.n_obs = 2 * K * ny
        self.freqs_hz = f[sel]
        self.Y = Y

    def residuals(self, V, pref):
        """Weighted residuals (re, im per channel, bin by bin) at ``V``.

        Parameters
        ----------
        V : ndarray
            Local variables (log-scaled parameters, transient coefficients).
        pref : ndarray, shape (7,)
            Reference parameters, SI.

        Returns
        -------
        ndarray
            Dimensionless residuals, ``2 ny K`` of them.
        """
        res = self._rj.evaluate(np.ascontiguousarray(V, dtype=float),
                                np.ascontiguousarray(pref, dtype=float), self.packed)[3]
        return res  # bin after bin, the residuals of each bin together

    def channel_rss(self, V, pref, y_model=None, residuals=None):
        """Sum of squared weighted residuals per channel, and the count of each.

        Parameters
        ----------
        V : ndarray
            Local variables (log-scaled parameters, transient coefficients).
        pref : ndarray, shape (7,)
            Reference parameters, SI.
        y_model : ndarray, optional
            Unused: the residuals are the DFT bins' (the time-domain interface's argument).
        residuals : ndarray, optional
            :meth:`residuals` at ``V`` when the caller has them (the solver's last
            evaluation, :attr:`FreqKernel.last_residuals`): not evaluated again.

        Returns
        -------
        rss : ndarray, shape (ny,)
            Dimensionless.
        n_obs : ndarray, shape (ny,)
            Real observations per channel (``2 K``: real and imaginary part of each bin).
        """
        r = (self.residuals(V, pref) if residuals is None else np.asarray(residuals)).reshape(
            self.K, len(self.channels), 2)
        return (r**2).sum(axis=(0, 2)), np.full(len(self.channels), 2 * self.K)

    def channel_jtj(self, V, pref, factor):
        """``J' D J`` with ``D`` multiplying channel ``c``'s residuals by ``factor[c]**2``.

        Evaluated by the same compiled kernel on a copy of the bin table whose
        weights are scaled by ``factor``.  The transient term of a channel is
        relative to its spectrum level (the inverse weight), so its
        coefficients are scaled by ``factor`` too (the residuals are then
        exactly ``factor`` times the original ones) and its columns of the
        Jacobian scaled back.

        Parameters
        ----------
        V : ndarray
            Local variables (log-scaled parameters, transient coefficients).
        pref : ndarray, shape (7,)
            Reference parameters, SI.
        factor : ndarray, shape (ny,)
            Dimensionless factor per channel.

        Returns
        -------
        ndarray, shape (nv, nv)
        """
        table = self.packed.reshape(-1, self.K, order="F").copy()
        V2 = np.array(V, dtype=float)
        T = np.ones(self.nv)
        q = _NP
        for i, a in enumerate(self.ac_flags):
            table[10 + 6 * i + 5] *= factor[i]  # the channel's weight row
            nc = 2 * n_coefficients(self.deg, a)
            V2[q:q + nc] *= factor[i]
            T[q:q + nc] = factor[i]
            q += nc
        _, _, H = self.kernel.evaluate(V2, table.ravel(order="F"), pref)
        return H * np.outer(T, T)

    def evaluate(self, V, pref):
        """Cost ``sum r^2``, gradient ``J'r`` and ``J'J`` at local variables ``V``.

        Parameters
        ----------
        V : ndarray
            Local variables (log-scaled parameters, transient coefficients).
        pref : ndarray, shape (7,)
            Reference parameters, SI.

        Returns
        -------
        cost : float
        g : ndarray, shape (nv,)
        H : ndarray, shape (nv, nv)
            All dimensionless (scaled residuals, log-scaled variables).
        """
        return self.kernel.evaluate(V, self.packed, pref)

    def simulate(self, V, pref):
        """Time-domain outputs at the fitted parameters (Hermite model).

        The initial state (and, for accelerations and positions, a constant offset) are the
        linear least-squares fit to the record, so the time-domain quality
        figures are comparable with the time-domain fit's.

        Parameters
        ----------
        V : ndarray
            Local variables; the first seven are the log-scaled parameters.
        pref : ndarray, shape (7,)
            Reference parameters, SI.

        Returns
        -------
        ndarray, shape (N, ny)
            Model outputs in the channels' units (m/s^2, N).
        """
        from ._simpass import fit_free

        motion = [ch in MOTION for ch in self.channels]
        if self.chain is not None:
            return self._simulate_chain(V, pref, motion)
        # the time-domain fit's numpy matrices (the same object when this process has them)
        mats = discrete_matrices(1.0 / self.fs, "hermite", self.channels, self.ac)
        Ad, B0, B1, C, D = (np.asarray(x) for x in mats(V[:_NP], pref)[-5:])
        # one compiled pass: the normal equations of the same least squares
        got = fit_free(Ad, B0, B1, C, D, self.u, self.y, 1.0 / self.scale, motion)
        if got is not None:
            return got[0]
        return self._simulate_lstsq(Ad, B0, B1, C, D)

    def _simulate_chain(self, V, pref, motion, nfree=None):
        """:meth:`simulate` through the record's chain (:func:`~qcar_id.fit.tdchain.chained_free_fit`)."""
        from .tdchain import chained_free_fit

        src = self.chain.sources
        mats = discrete_matrices(1.0 / self.fs, "hermite", src,
                                 {k: v for k, v in self.ac.items() if k in src})
        Ad, B0, B1, C, D = (np.asarray(x) for x in mats(V[:_NP], pref)[-5:])
        return chained_free_fit(Ad, B0, B1, C, D, self.u, self.y,
                                1.0 / np.asarray(self.scale, dtype=float), self.chain, motion,
                                nfree=nfree)[0]

    def _simulate_lstsq(self, Ad, B0, B1, C, D):
        """:meth:`simulate` in numpy: the free responses stacked as least-squares columns
        (without a compiler, or when the normal equations are ill-conditioned)."""
        from ..model.discrete import simulate_discrete

        n = Ad.shape[0]
        y0 = simulate_discrete(Ad, B0, B1, C, D, self.u, np.zeros(n))
        N = self.N
        basis = _free_basis(Ad, C, N)
        cols = [basis[:, i] for i in range(n)]
        for i, ch in enumerate(self.channels):
            if ch in MOTION:
                o = np.zeros((N, len(self.channels)))
                o[:, i] = 1.0
                cols.append(o.ravel(order="F"))
        A = np.column_stack(cols)
        wv = np.repeat(1.0 / self.scale, N)
        rhs = (self.y - y0).ravel(order="F")
        coef, *_ = np.linalg.lstsq(A * wv[:, None], rhs * wv, rcond=None)
        return y0 + (A @ coef).reshape(N, -1, order="F")
