"""The linear time-domain fit of a record whose channels went through a measurement chain.

When a fitted channel was low-pass filtered or derived on import
(:class:`qcar_id.chain.MeasurementChain` is not the identity), the residual is
``e = (chain(y_model) + offset - y_meas) / s_c``: the model outputs the chain
needs (its :attr:`~qcar_id.chain.MeasurementChain.sources`, e.g. ``x_s`` for an
``a_s`` derived from the encoder) and their sensitivities to the seven
log-parameters and the initial state are computed per sample, then put through
the chain (the import's own low-pass and derivative, which are linear, so the
sensitivity columns go through the very same functions), then the cost, ``J'e``
and ``J'J`` are summed in numpy.  The offsets (``detrend``) are added after the
chain, as constant columns.

The per-sample pass is one generic C loop (``qcar_id/fit/csrc/chainsens.c``, sizes fixed per object,
``int64_t`` indices; :func:`qcar_id.fit._compile.compiled_c`):
``xi+ = Ad xi + B0 u_k + B1 u_k+1``, ``y = C xi + D u_k`` with the forward
sensitivities ``S+ = Ad S + dAd/dz xi + dB0/dz u_k + dB1/dz u_k+1`` and
``dy = C S + dC/dz xi + dD/dz u_k`` (the matrices and their z-derivatives from
:mod:`qcar_id.fit._nummats`).  Without a compiler the same recursion runs in numpy
(one sample at a time over the small matrices: slower, same numbers to rounding).

One record type serves both: :class:`~qcar_id.fit.timedomain.TimeDomainRecord` with the
record's ``chain``; where the chain is the identity it keeps its own compiled pass, else
its construction calls :func:`chained_kernel`.
"""

from __future__ import annotations

import ctypes

import numpy as np

from ._compile import c_source, compiled_c
from ._nummats import discrete_matrices

__all__ = ["chained_free_fit", "chained_kernel", "model_sensitivities"]

_NP = 7

_SOURCE = c_source("chainsens.c")

_LIBS: dict = {}


def _lib(n: int, ny: int, m: int):
    """The compiled loop for ``n`` states, ``ny`` outputs and ``m`` sensitivity columns, or
    None (no compiler, ``QCAR_ID_NO_COMPILE``)."""
    key = (n, ny, m)
    if key not in _LIBS:
        lib = compiled_c(f"qcar_chain_sens_n{n}_y{ny}_m{m}",
                         f"#define QN {n}\n#define QY {ny}\n#define QM {m}\n#define QP {_NP}\n"
                         + _SOURCE)
        if lib is not None:
            f = lib.qcar_chain_sens
            f.argtypes = [ctypes.c_int64] + [ctypes.c_void_p] * 16
            f.restype = ctypes.c_int
        _LIBS[key] = lib
    return _LIBS[key]


def _split(m, dm, n, ny):
    """``Ad, B0, B1, C, D`` (row-major) and their z-derivatives ``(7, rows, cols)`` from the
    column-major vector of :class:`~qcar_id.fit._nummats.DiscreteMatrices` and its Jacobian."""
    out, dout = [], []
    q = 0
    for r, c in ((n, n), (n, 4), (n, 4), (ny, n), (ny, 4)):
        out.append(np.ascontiguousarray(m[q:q + r * c].reshape((r, c), order="F")))
        # entry (i, j) is element q + j r + i of the vec
        dout.append(np.ascontiguousarray(dm[q:q + r * c, :].reshape((c, r, _NP)).transpose(2, 1, 0)))
        q += r * c
    return out, dout


def model_sensitivities(mats, z, pref, u, xi0, S0):
    """Model outputs and their derivatives with respect to ``z`` and the initial state.

    Parameters
    ----------
    mats : DiscreteMatrices
        The model of the outputs wanted (:func:`~qcar_id.fit._nummats.discrete_matrices`).
    z, pref : ndarray, shape (7,)
        Log-scaled parameters and their reference (SI).
    u : ndarray, shape (N, 4)
        Inputs ``w, w_dot, F_d, F_c`` (SI).
    xi0 : ndarray, shape (n,)
        Initial state.
    S0 : ndarray, shape (n, m)
        ``d xi0 / d V`` of the ``m - 7`` columns after the seven parameters (the first seven
        columns are zero).

    Returns
    -------
    Y : ndarray, shape (N, ny)
    SY : ndarray, shape (N, ny, m)
    """
    m_, dm_, *_ = mats(z, pref)
    n = S0.shape[0]
    ny = len(mats.channels)
    (Ad, B0, B1, C, D), (dAd, dB0, dB1, dC, dD) = _split(np.asarray(m_).ravel(), np.asarray(dm_), n, ny)
    u = np.ascontiguousarray(u, dtype=float)
    N, m = u.shape[0], S0.shape[1]
    Y = np.empty((N, ny))
    SY = np.empty((N, ny, m))
    lib = _lib(n, ny, m)
    xi0 = np.ascontiguousarray(xi0, dtype=float)
    S0 = np.ascontiguousarray(S0, dtype=float)
    if lib is not None:
        work = np.empty(2 * n + 2 * n * m)
        lib.qcar_chain_sens(N, *(a.ctypes.data for a in (
            Ad, B0, B1, C, D, dAd, dB0, dB1, dC, dD, u, xi0, S0, Y, SY, work)))
        return Y, SY
    # numpy: the same recursion, one sample at a time
    xi, S = xi0.copy(), S0.copy()
    u1 = np.vstack([u[1:], u[-1:]])
    for k in range(N):
        uk, un = u[k], u1[k]
        Y[k] = C @ xi + D @ uk
        SY[k] = C @ S
        SY[k, :, :_NP] += (dC @ xi + dD @ uk).T
        Sn = Ad @ S
        Sn[:, :_NP] += (dAd @ xi + dB0 @ uk + dB1 @ un).T
        xi = Ad @ xi + B0 @ uk + B1 @ un
        S = Sn
    return Y, SY


class _ChainKernel:
    """Data-free evaluator of a chained record: the chain, the model, the sizes.

    ``seg`` (``packed`` of :func:`chained_kernel`): initial-state scales (n), the offset
    selector (ny x nv, column-major), the inputs (N x 4), the measured channels and their
    residual weights (N x ny each), all row-major.
    """

    def __init__(self, chain, mats, n, ny, nv, N, signature):
        self.chain, self.mats = chain, mats
        self.n, self.ny, self.nv, self.N = n, ny, nv, N
        self.size = n + ny * nv + N * (4 + 2 * ny)
        self.signature = signature
        # the chain's AC couplings' initial states: the last local variables, one column each
        # (MeasurementChain.ac_transients), weighted as the offsets by the selector's entry
        self.ac_cols = chain.ac_transients(N)
        self.ac0 = nv - len(self.ac_cols)

    def unpack(self, seg):
        n, ny, nv, N = self.n, self.ny, self.nv, self.N
        xs = seg[:n]
        Osel = seg[n:n + ny * nv].reshape((ny, nv), order="F")
        p = n + ny * nv
        u = seg[p:p + 4 * N].reshape(N, 4)
        p += 4 * N
        y = seg[p:p + ny * N].reshape(N, ny)
        wgt = seg[p + ny * N:p + 2 * ny * N].reshape(N, ny)
        return xs, Osel, u, y, wgt

    def outputs(self, V, seg, pref):
        """Chained outputs with offsets ``(N, ny)``."""
        n = self.n
        xs, Osel, u, _, _ = self.unpack(seg)
        m = _NP + n
        S0 = np.zeros((n, m))
        S0[:, _NP:] = np.diag(xs)
        Y, _ = model_sensitivities(self.mats, V[:_NP], pref, u, xs * V[_NP:_NP + n], S0)
        Yc = self.chain.apply(Y)[0]
        a0 = self.ac0
        Yc += (Osel[:, :a0] @ V[:a0])[None, :]
        for k, (j, T) in enumerate(self.ac_cols):
            Yc[:, j] += (Osel[j, a0 + k] * V[a0 + k]) * T
        return Yc

    def evaluate(self, V, seg, pref, factor=None):
        """Cost ``sum e^2``, ``J'e`` and ``J'J`` at ``V`` (``factor`` per channel scales the
        residual weights).

        Channel by channel, the sensitivities through the chain in blocks of columns
        (:func:`qcar_id.chain.column_blocks`) into one ``(N, nv)`` buffer: besides the
        model's sensitivities, one channel's weighted Jacobian is held, not all of them.
        """
        from ..chain import column_blocks

        n, nv = self.n, self.nv
        xs, Osel, u, y, wgt = self.unpack(seg)
        m = _NP + n
        S0 = np.zeros((n, m))
        S0[:, _NP:] = np.diag(xs)
        Y, SY = model_sensitivities(self.mats, V[:_NP], pref, u, xs * V[_NP:_NP + n], S0)
        N = Y.shape[0]
        chain = self.chain
        srcs = chain.sources
        a0 = self.ac0
        off = Osel[:, :a0] @ V[:a0]
        acs = {j: (a0 + k, T) for k, (j, T) in enumerate(self.ac_cols)}
        fac = np.ones(self.ny) if factor is None else np.asarray(factor, dtype=float)
        blocks = column_blocks(N, m)
        cost, g, H = 0.0, np.zeros(nv), np.zeros((nv, nv))
        J = np.empty((N, nv))
        for j, ch in enumerate(chain.channels):
            i = srcs.index(ch.source)
            yj = chain.apply_channel(j, Y[:, i:i + 1])[0][:, 0] + off[j]
            for cols in blocks:
                J[:, cols] = chain.apply_channel(j, SY[:, i, cols])[0]
            J[:, m:] = Osel[j, m:][None, :]  # the offsets: constant columns after the chain
            if j in acs:  # the chain's AC coupling's initial state: its decaying transient
                k, T = acs[j]
                yj = yj + (Osel[j, k] * V[k]) * T
                J[:, k] = Osel[j, k] * T
            w = wgt[:, j] * fac[j]
            e = (yj - y[:, j]) * w
            J *= w[:, None]
            cost += float(e @ e)
            g += J.T @ e
            H += J.T @ J
        return cost, g, H


def chained_kernel(rec, ac, osel):
    """The chained path of a :class:`~qcar_id.fit.timedomain.TimeDomainRecord` whose chain is
    not the identity (called by its construction, which has set ``n``, ``nv``, ``ny`` and
    ``xi_scale``).

    Parameters
    ----------
    rec : TimeDomainRecord
    ac : dict
        The AC-coupled channels among the chain's sources (``{"F_t": (b, a, fc)}``).
    osel : ndarray, shape (ny, nv)
        The offset selector: channel ``c``'s offset is ``(osel @ V)[c]`` (SI).

    Returns
    -------
    packed : ndarray
        Initial-state scales, offset selector (column-major), inputs, channels and residual
        weights (row-major): what :class:`_ChainKernel` reads.
    u, y : ndarray
        Views of ``packed`` (the record keeps no second copy).
    mats : DiscreteMatrices
        The model of the chain's sources.
    kernel : _ChainKernel
    compile_status : str
        ``"compiled"`` or ``"interpreted"`` (no compiler: the same recursion in numpy).
    """
    chain = rec.chain
    n, ny, nv = rec.n, rec.ny, rec.nv
    srcs = chain.sources
    N = rec.u.shape[0]
    head = n + ny * nv
    packed = np.empty(head + N * (4 + 2 * ny))
    packed[:n] = rec.xi_scale
    packed[n:head] = osel.ravel(order="F")
    p = head
    packed[p:p + 4 * N] = np.asarray(rec.u, dtype=float).ravel()
    u = packed[p:p + 4 * N].reshape(N, 4)
    p += 4 * N
    packed[p:p + ny * N] = np.asarray(rec.y, dtype=float).ravel()
    y = packed[p:p + ny * N].reshape(N, ny)
    p += ny * N
    packed[p:] = (rec.mask[:, None] / rec.scale[None, :]).ravel()
    mats = discrete_matrices(1.0 / rec.fs, rec.hold, srcs, ac)
    status = "compiled" if _lib(n, len(srcs), _NP + n) is not None else "interpreted"
    kernel = _ChainKernel(chain, mats, n, ny, nv, N,
                          ("time-chain", n, ny, nv, N, chain.fs, chain.channels,
                           chain.delay_samples, id(mats)))
    return packed, u, y, mats, kernel, status


def chained_free_fit(Ad, B0, B1, C, D, u, y, weight, chain, offset, nfree=None):
    """Model outputs through ``chain`` with the initial state (and offsets) fitted by linear
    least squares: what :func:`qcar_id.fit._simpass.fit_free` does for raw outputs.

    The forced response from rest and the free response of each state (``C Ad^k e_i``) of
    the chain's sources go through the chain (linear: the same operations on every
    column), the offsets are constant columns added after it; the weighted least squares
    of the record's channels ``y`` on those columns is solved by its normal equations.

    Parameters
    ----------
    Ad, B0, B1, C, D : ndarray
        Discrete model of ``chain.sources``, SI.
    u : ndarray, shape (N, 4)
        Inputs, SI.
    y : ndarray, shape (N, ny)
        The record's channels (``chain.channels``), SI.
    weight : ndarray, shape (ny,)
        Residual weight of each channel (``1 / rms``).
    chain : MeasurementChain
    offset : sequence of bool
        Per channel, estimate a constant offset.
    nfree : int, optional
        Samples over which the free responses are computed (zero after: they have decayed;
        the chain's filter is run over ``min(N, 3 nfree)`` samples of them). Default all.

    Returns
    -------
    ym : ndarray, shape (N, ny)
    coef : ndarray
        Initial state (n), the offsets of the channels with one, then the initial states of
        the chain's AC couplings (:meth:`~qcar_id.chain.MeasurementChain.ac_transients`).
    """
    from ..model.discrete import free_responses, simulate_discrete
    from ._simpass import sim_function
    from ._simpass import simulate as simulate_c

    Ad, B0, B1, C, D = (np.ascontiguousarray(x, dtype=float) for x in (Ad, B0, B1, C, D))
    n = Ad.shape[0]
    N, ny = y.shape
    lib = sim_function(n, C.shape[0])
    y0 = (simulate_c(lib, Ad, B0, B1, C, D, u, np.zeros(n)) if lib is not None else
          simulate_discrete(Ad, B0, B1, C, D, u, np.zeros(n)))
    Yc0 = chain.apply(y0)[0]
    M = N if nfree is None else min(N, 3 * int(nfree))
    basis = free_responses(Ad, C, M)  # (M, nsrc, n)
    if nfree is not None and M > nfree:
        basis[int(nfree):] = 0.0
    if M < N:  # the filter's end: the free responses are zero there, so is their filtered form
        Bc = chain.apply(np.zeros((M, len(chain.sources))), basis)[1]
    else:
        Bc = chain.apply(y0, basis)[1]
    # one column per channel after the chain: the offsets (constant), then the chain's AC
    # couplings' initial states (MeasurementChain.ac_transients)
    extra = [(j, np.ones(N)) for j in range(ny) if offset[j]] + list(chain.ac_transients(N))
    w2 = np.asarray(weight, dtype=float) ** 2
    r = y - Yc0
    nt = n + len(extra)
    G = np.zeros((nt, nt))
    b = np.zeros(nt)
    G[:n, :n] = np.einsum("kci,kcj,c->ij", Bc, Bc, w2)
    b[:n] = np.einsum("kci,kc,c->i", Bc, r[:M], w2)
    for q, (c, v) in enumerate(extra):
        G[:n, n + q] = G[n + q, :n] = (v[:M] @ Bc[:, c, :]) * w2[c]
        b[n + q] = (r[:, c] @ v) * w2[c]
        for q2, (c2, v2) in enumerate(extra):
            if c2 == c:
                G[n + q, n + q2] = (v @ v2) * w2[c]
    # equilibrated: states of mixed units
    d = np.sqrt(np.maximum(np.diag(G), 1e-300))
    coef = np.linalg.lstsq(G / np.outer(d, d), b / d, rcond=None)[0] / d
    ym = Yc0
    ym[:M] += np.einsum("kci,i->kc", Bc, coef[:n])
    for q, (c, v) in enumerate(extra):
        ym[:, c] += coef[n + q] * v
    return ym, coef
