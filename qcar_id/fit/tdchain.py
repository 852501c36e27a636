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

Records whose chain is the identity keep the fit of :mod:`qcar_id.fit.timedomain`.
"""

from __future__ import annotations

import ctypes
from dataclasses import dataclass

import numpy as np

from ._compile import c_source, compiled_c
from ._nummats import discrete_matrices

__all__ = ["ChainedTimeRecord", "chained_free_fit", "model_sensitivities"]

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

    ``seg`` (:attr:`ChainedTimeRecord.packed`): initial-state scales (n), the offset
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

    def outputs(self, V, seg, pref, sens=True):
        """Chained outputs with offsets ``(N, ny)`` and, with ``sens``, ``J`` before weighting
        ``(N, ny, nv)``."""
        n = self.n
        xs, Osel, u, _, _ = self.unpack(seg)
        m = _NP + n
        S0 = np.zeros((n, m))
        S0[:, _NP:] = np.diag(xs)
        Y, SY = model_sensitivities(self.mats, V[:_NP], pref, u, xs * V[_NP:_NP + n], S0)
        Yc, Sc, _ = self.chain.apply(Y, SY if sens else None)
        a0 = self.ac0
        Yc += (Osel[:, :a0] @ V[:a0])[None, :]
        for k, (j, T) in enumerate(self.ac_cols):
            Yc[:, j] += (Osel[j, a0 + k] * V[a0 + k]) * T
        if not sens:
            return Yc, None
        J = np.empty((Yc.shape[0], self.ny, self.nv))
        J[:, :, :m] = Sc
        J[:, :, m:] = Osel[None, :, m:]
        for k, (j, T) in enumerate(self.ac_cols):
            J[:, j, a0 + k] = Osel[j, a0 + k] * T
        return Yc, J

    def evaluate(self, V, seg, pref, factor=None):
        """Cost ``sum e^2``, ``J'e`` and ``J'J`` at ``V`` (``factor`` per channel scales the
        residual weights)."""
        _, _, _, y, wgt = self.unpack(seg)
        Ym, J = self.outputs(V, seg, pref)
        w = wgt if factor is None else wgt * np.asarray(factor, dtype=float)[None, :]
        e = (Ym - y) * w
        J *= w[:, :, None]
        Jm = J.reshape(-1, self.nv)
        ev = e.ravel()
        return float(ev @ ev), Jm.T @ ev, Jm.T @ Jm


@dataclass
class ChainedTimeRecord:
    """A record prepared for the linear time-domain fit through its measurement chain.

    The same interface as :class:`~qcar_id.fit.timedomain.TimeDomainRecord` (``evaluate``,
    ``simulate``, ``channel_rss``, ``channel_jtj``, ``packed``, ``kernel``), with ``chain``
    the record's :class:`~qcar_id.chain.MeasurementChain` of ``channels``.
    """

    u: np.ndarray
    y: np.ndarray
    scale: np.ndarray
    mask: np.ndarray
    fs: float
    hold: str
    channels: tuple[str, ...]
    ac: dict
    offset_channels: tuple[str, ...]
    chain: object

    def __post_init__(self):
        ny = len(self.channels)
        srcs = self.chain.sources
        ac_src = {k: v for k, v in self.ac.items() if k in srcs}
        self.n = 4 + len(ac_src)
        # the chain's own AC couplings (not the matrices'): one initial state each, last
        self.ac_channels = tuple(c.channel for c in self.chain.channels if c.applies_ac)
        self.nv = _NP + self.n + len(self.offset_channels) + len(self.ac_channels)
        self.ny = ny
        rms_u = np.sqrt(np.mean(self.u**2, axis=0))
        xs = [rms_u[0], rms_u[1], rms_u[0], rms_u[1]]
        for ch in ac_src:
            j = self.channels.index(ch) if ch in self.channels else None
            xs.append(self.scale[j] if j is not None else 1.0)
        self.xi_scale = np.array([x if x > 0 else 1.0 for x in xs])
        self.n_obs = int(self.mask.sum()) * ny
        N = self.u.shape[0]
        Osel = np.zeros((ny, self.nv))
        for i, ch in enumerate(self.offset_channels):
            c = self.channels.index(ch)
            Osel[c, _NP + self.n + i] = self.scale[c]
        for i, ch in enumerate(self.ac_channels):
            c = self.channels.index(ch)
            Osel[c, _NP + self.n + len(self.offset_channels) + i] = self.scale[c]
        self._O = Osel
        head = self.n + ny * self.nv
        packed = np.empty(head + N * (4 + 2 * ny))
        packed[:self.n] = self.xi_scale
        packed[self.n:head] = Osel.ravel(order="F")
        p = head
        packed[p:p + 4 * N] = np.asarray(self.u, dtype=float).ravel()
        self.u = packed[p:p + 4 * N].reshape(N, 4)
        p += 4 * N
        packed[p:p + ny * N] = np.asarray(self.y, dtype=float).ravel()
        self.y = packed[p:p + ny * N].reshape(N, ny)
        p += ny * N
        packed[p:] = (self.mask[:, None] / self.scale[None, :]).ravel()
        self.packed = packed
        self._mats = discrete_matrices(1.0 / self.fs, self.hold, srcs, ac_src)
        self.compile_status = ("compiled" if _lib(self.n, len(srcs), _NP + self.n) is not None
                               else "interpreted")
        ch = self.chain
        self.kernel = _ChainKernel(ch, self._mats, self.n, ny, self.nv, N,
                                   ("time-chain", self.n, ny, self.nv, N, ch.fs, ch.channels,
                                    ch.delay_samples, id(self._mats)))

    def evaluate(self, V, pref):
        """Cost, gradient ``J'e`` and ``J'J`` at the local variables ``V`` (dimensionless)."""
        return self.kernel.evaluate(V, self.packed, pref)

    def simulate(self, V, pref) -> np.ndarray:
        """The record's channels from the model at ``V``: chain applied, offsets added."""
        return self.kernel.outputs(V, self.packed, pref, sens=False)[0]

    def channel_rss(self, V, pref, y_model=None):
        """Sum of squared weighted residuals per channel, and the count of each."""
        ym = self.simulate(V, pref) if y_model is None else y_model
        rss = np.empty(self.ny)
        for j in range(self.ny):
            e = (self.y[:, j] - ym[:, j]) * (self.mask / self.scale[j])
            rss[j] = e @ e
        return rss, np.full(self.ny, int(self.mask.sum()))

    def channel_jtj(self, V, pref, factor) -> np.ndarray:
        """``J' D J`` with channel ``c``'s residuals multiplied by ``factor[c]``."""
        return self.kernel.evaluate(V, self.packed, pref, factor)[2]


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
