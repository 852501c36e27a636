"""Time-domain output-error problem: the discretised model simulated over a record.

For one record the decision variables are ``V = [z (7), v0 (n), v_off]``:
``z = log(p / p_ref)`` the log-scaled parameters, ``v0`` the initial state in
units of the record's input RMS (estimated, so a record need not start at
rest) and ``v_off`` the offsets of the motion channels (accelerometers,
positions) in units of the channel's residual scale (with ``detrend``).  The residual of channel ``c`` at sample ``k`` is
``e = (y_model - y_meas) / s_c`` with ``s_c`` the channel's RMS.

The simulation drives a compiled chunk function (two nested
:meth:`casadi.Function.fold` of a compiled block step, at most 16 384 samples)
over the record chunk by chunk from numpy, the accumulator of one chunk being
the start of the next, so neither the expression graph nor the memory of the
built functions grows with the record length (a third fold over the whole
record took 31 s and 0.8 GB to build for 600 s at 1 kHz).
The step propagates the state ``xi`` together with its forward sensitivities
``S = d xi / d V`` and accumulates the cost ``sum e^2``, the gradient ``J' e``
and the Gauss-Newton matrix ``J' J`` -- the three things IPOPT asks for, exact
(the gradient) and Gauss-Newton (the Hessian), in one pass over the data.

With a C compiler the pass is a hand-written C loop instead
(:mod:`qcar_id.fit._tdpass`, :class:`_PassKernel`): the same sums, the
matrices as constant arguments rather than part of a fold's accumulator, the
initial-state columns dropped once their free response has decayed and the
offsets' columns in closed form, on vector rows as wide as the machine's
instruction set (``benchmarks/bench_tdpass.py``; benchmarks/README.md).
The discretised matrices and their derivatives come from numpy
(:mod:`qcar_id.fit._nummats`); :func:`_matrices_function`, the CasADi function of
the same, is their reference in the tests.  The CasADi fold
stays as the path without a compiler (``QCAR_ID_NO_COMPILE``); both are
tested against finite differences of a ``scipy.signal.dlsim`` simulation
(tests/test_fit_timedomain_kernel.py).
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from ..model.discrete import simulate_discrete
from ._compile import compiled_for
from ._nummats import discrete_matrices
from .symbolic import discretize_sx

__all__ = ["TimeDomainRecord"]

_BLOCK = 4  # samples per compiled step: amortises the per-call overhead of the fold
_NP = 7
#: the C pass drops the initial-state columns once they are below this fraction of their
#: start: their further terms are then 1e-20 (in J'J 1e-40) of the sums', far below double
#: rounding. Measured at 60 s, 1 kHz: the sums bit for bit those with 1e-30, dropped after
#: 20 480 instead of 28 672 samples, 10 % less per pass
_DROP = 1e-20


def _step_function(n: int, ny: int, nv: int, L: int) -> ca.Function:
    """The compiled block step (independent of parameters, sample rate and length)."""
    nm = n * n + 8 * n + ny * n + 4 * ny  # Ad, B0, B1 (n x 4 each), C (ny x n), D (ny x 4)
    nS = n * nv
    nH = nv * (nv + 1) // 2
    nconst = nm * (1 + _NP) + ny * nv + ny  # matrices, their z-derivatives, O, y_off
    acc = ca.SX.sym("acc", n + nS + 1 + nv + nH + nconst)
    data = ca.SX.sym("data", L * (8 + 2 * ny))
    pos = 0

    def take(k):
        nonlocal pos
        out = acc[pos:pos + k]
        pos += k
        return out

    xi = take(n)
    S = ca.reshape(take(nS), n, nv)
    cost = take(1)
    g = take(nv)
    Hv = take(nH)
    const = acc[pos:]

    def mats(v):
        q = 0
        out = []
        for r, c in ((n, n), (n, 4), (n, 4), (ny, n), (ny, 4)):
            out.append(ca.reshape(v[q:q + r * c], r, c))
            q += r * c
        return out

    Ad, B0, B1, C, D = mats(const[:nm])
    dM = [mats(const[nm * (j + 1):nm * (j + 2)]) for j in range(_NP)]
    Osel = ca.reshape(const[nm * (1 + _NP):nm * (1 + _NP) + ny * nv], ny, nv)
    yoff = const[nm * (1 + _NP) + ny * nv:]
    iu = np.triu_indices(nv)
    H = ca.SX.zeros(nv, nv)
    for k in range(len(iu[0])):
        H[iu[0][k], iu[1][k]] = Hv[k]
    w = 8 + 2 * ny
    for b in range(L):
        d = data[b * w:(b + 1) * w]
        u, u1, y, wgt = d[:4], d[4:8], d[8:8 + ny], d[8 + ny:]
        e = wgt * (ca.mtimes(C, xi) + ca.mtimes(D, u) + yoff - y)
        dy = [ca.mtimes(dM[j][3], xi) + ca.mtimes(dM[j][4], u) for j in range(_NP)]
        Jy = ca.mtimes(C, S) + ca.horzcat(*dy, ca.SX.zeros(ny, nv - _NP)) + Osel
        J = ca.diag(wgt) @ Jy
        cost = cost + ca.sumsqr(e)
        g = g + ca.mtimes(J.T, e)
        H = H + ca.triu(ca.mtimes(J.T, J))
        dx = [ca.mtimes(dM[j][0], xi) + ca.mtimes(dM[j][1], u) + ca.mtimes(dM[j][2], u1)
              for j in range(_NP)]
        S = ca.mtimes(Ad, S) + ca.horzcat(*dx, ca.SX.zeros(n, nv - _NP))
        # the initial-state sensitivities decay as Ad^k; flush them to zero before they turn
        # subnormal (after ~70 s), where floating-point arithmetic is ~100 times slower
        if b == L - 1:
            S0 = S[:, _NP:_NP + n]
            S[:, _NP:_NP + n] = ca.if_else(ca.fabs(S0) < 1e-200, 0, S0)
        xi = ca.mtimes(Ad, xi) + ca.mtimes(B0, u) + ca.mtimes(B1, u1)
    Hout = ca.vertcat(*[H[iu[0][k], iu[1][k]] for k in range(len(iu[0]))])
    out = ca.vertcat(xi, ca.vec(S), cost, g, Hout, const)
    return ca.Function(f"qcar_fit_step_n{n}_y{ny}_v{nv}_L{L}", [acc, data], [out],
                       {"cse": True})


_STEP_CACHE: dict[tuple, tuple[ca.Function, str]] = {}
_FOLD_CACHE: dict[tuple, ca.Function] = {}
_MAT_CACHE: dict[tuple, ca.Function] = {}


def _matrices_function(dt, hold, channels, ac):
    """``(z, pref) -> (m, dm/dz, Ad, B0, B1, C, D)`` as an interpreted CasADi function of
    :func:`~qcar_id.fit.symbolic.discretize_sx`: the reference of
    :func:`qcar_id.fit._nummats.discrete_matrices`,
    which the fit and validate use (this one's graph takes 63-100 ms to build)."""
    key = _matrices_key(dt, hold, channels, ac)
    f = _MAT_CACHE.get(key)
    if f is None:
        z = ca.SX.sym("z", _NP)
        pref = ca.SX.sym("pref", _NP)
        th = pref * ca.exp(z)
        Ad, B0, B1, C, D = discretize_sx(th, dt, hold, channels, ac)
        m = ca.vertcat(*[ca.vec(x) for x in (Ad, B0, B1, C, D)])
        f = ca.Function("qcar_fit_mats", [z, pref], [m, ca.jacobian(m, z), Ad, B0, B1, C, D])
        _MAT_CACHE[key] = f
    return f


def _matrices_key(dt, hold, channels, ac):
    return (dt, hold, tuple(channels), tuple(sorted((k, tuple(v[0]), tuple(v[1])) for k, v in ac.items())))


class _TimeKernel:
    """The data-free part of a time-domain record: compiled functions and sizes.

    :meth:`evaluate` reads the record from ``seg``
    (:attr:`TimeDomainRecord.packed`, handed to each solve): initial-state
    scales (n), the offset selector (ny x nv, column-major) and the samples.
    """

    def __init__(self, n, ny, nv, fold, mats, size, signature, nchunks=1):
        self.n, self.ny, self.nv = n, ny, nv
        self.fold, self.mats = fold, mats
        #: the compiled chunk function is called this many times per evaluation
        self.nchunks = nchunks
        self.size = size
        #: sizes and model settings, and the identity of the functions (alive as long as
        #: this kernel, so the ids are not reused while a solver holds it)
        self.signature = signature
        self._nout = fold.nnz_out(0)

    def evaluate(self, V: np.ndarray, seg: np.ndarray, pref: np.ndarray, factor=None):
        """Cost, ``J'e`` and ``J'J`` at ``V`` over the record segment ``seg``.

        ``factor`` (one per channel, optional) multiplies the residual weights of
        each channel, applied to a copy of one chunk at a time (never a copy of
        the record).
        """
        n, ny, nv = self.n, self.ny, self.nv
        z = V[:_NP]
        m, dm, *_ = self.mats(z, pref)
        m = np.asarray(m).ravel()
        dm = np.asarray(dm)
        xi_scale = seg[:n]
        Ovec = seg[n:n + ny * nv]
        data = seg[n + ny * nv:]
        xi0 = xi_scale * V[_NP:_NP + n]
        S0 = np.zeros((n, nv))
        S0[:, _NP:_NP + n] = np.diag(xi_scale)
        yoff = Ovec.reshape((ny, nv), order="F") @ V
        const = np.concatenate([m, dm.T.ravel(), Ovec, yoff])
        nH = nv * (nv + 1) // 2
        acc0 = np.concatenate([xi0, S0.ravel(order="F"), [0.0], np.zeros(nv), np.zeros(nH), const])
        bufs = (np.empty(self._nout), np.empty(self._nout))  # output c is input c+1: two
        data = np.ascontiguousarray(data)
        step = data.size // self.nchunks
        # through a buffer: the samples are read where they lie (a DM copy of a 60 s record
        # costs more than the evaluation); a fresh buffer per call keeps no pointer to them.
        # Chunk c starts from the accumulator chunk c-1 ended with: the same sums in the same
        # order as one fold over the whole record
        buf, run = self.fold.buffer()
        acc = acc0
        w = 8 + 2 * ny
        if factor is not None:
            factor = np.asarray(factor, dtype=float)[None, :]
        for c in range(self.nchunks):
            chunk = data[c * step:(c + 1) * step]
            if factor is not None:
                chunk = chunk.copy()
                chunk.reshape(-1, w)[:, 8 + ny:] *= factor  # a view: one row per sample
            buf.set_arg(0, memoryview(acc))
            buf.set_arg(1, memoryview(chunk))
            buf.set_res(0, memoryview(bufs[c % 2]))
            run()
            acc = bufs[c % 2]
        out = acc
        del buf, run
        p = n + n * nv
        cost = out[p]
        g = out[p + 1:p + 1 + nv]
        Hu = np.zeros((nv, nv))
        Hu[np.triu_indices(nv)] = out[p + 1 + nv:p + 1 + nv + nH]
        H = Hu + np.triu(Hu, 1).T
        return cost, g, H


def _split_matrices(m, dm, n, ny):
    """``Ad, B0, B1, C, D`` and their z-derivatives (each ``(rows, cols, 7)``), row-major,
    from the column-major vector ``m`` of :func:`_matrices_function` and its Jacobian."""
    out, dout = [], []
    q = 0
    for r, c in ((n, n), (n, 4), (n, 4), (ny, n), (ny, 4)):
        out.append(np.ascontiguousarray(m[q:q + r * c].reshape((r, c), order="F")))
        # entry (i, j) is element q + j r + i of the vector; the C loop wants [i, j, param]
        dout.append(np.ascontiguousarray(dm[q:q + r * c, :].reshape((c, r, _NP)).transpose(1, 0, 2)))
        q += r * c
    return out, dout


class _PassKernel:
    """The time-domain evaluator on the compiled C loop (:mod:`qcar_id.fit._tdpass`).

    Same interface and sums as :class:`_TimeKernel`; ``seg`` holds the
    initial-state scales, the offset selector and the samples without padding.
    """

    def __init__(self, n, ny, nv, mats, full, param, size, signature):
        self.n, self.ny, self.nv = n, ny, nv
        self.mats = mats
        self._full, self._param = full, param  # 7 + n columns, and the 7 parameters'
        self.size = size
        self.signature = signature
        #: sample after which the last evaluation dropped the initial-state columns (or None)
        self.dropped_at = None

    def evaluate(self, V: np.ndarray, seg: np.ndarray, pref: np.ndarray, factor=None):
        """Cost, ``J'e`` and ``J'J`` at ``V`` over the record segment ``seg`` (see
        :meth:`_TimeKernel.evaluate`); keeps each channel's ``J'J`` (:meth:`channel_jtj_at`)."""
        from ._tdpass import CHUNK, acc_size

        n, ny, nv = self.n, self.ny, self.nv
        m_, dm_, *_ = self.mats(V[:_NP], pref)
        mats, dmats = _split_matrices(np.asarray(m_).ravel(), np.asarray(dm_), n, ny)
        xs = seg[:n]
        Osel = seg[n:n + ny * nv].reshape((ny, nv), order="F")
        w = 8 + 2 * ny
        rows = seg[n + ny * nv:].reshape(-1, w)
        N = rows.shape[0]
        args = (*mats, *dmats, np.ascontiguousarray(Osel @ V))
        xi = np.ascontiguousarray(xs * V[_NP:_NP + n])
        m = _NP + n
        S = np.zeros((n, m))
        S[:, _NP:] = np.diag(xs)
        acc = np.zeros(acc_size(ny, m))
        fn = self._full
        fac = None if factor is None else np.asarray(factor, dtype=float)[None, :]
        frozen = None  # the initial-state columns' sums once the loop has dropped them
        self.dropped_at = None
        for s in range(0, N, CHUNK):
            chunk = rows[s:s + CHUNK]
            if fac is not None:
                chunk = chunk.copy()  # one chunk's weights scaled, never a copy of the record
                chunk[:, 8 + ny:] *= fac
            fn(chunk.shape[0], *args, chunk, xi, S, acc)
            if m > _NP and s + CHUNK < N and np.all(np.abs(S[:, _NP:]) < _DROP * xs[:, None]):
                # the free response has decayed: its further terms lie 20 orders of magnitude
                # below the sums; from here on only the parameters' columns are propagated
                parts = _unpack(acc, ny, m)
                frozen = parts
                c, g, H, sWJ, sWe, sW2 = parts
                m = _NP
                S = np.ascontiguousarray(S[:, :_NP])
                acc = np.concatenate([[c], g[:_NP], H[:, :_NP, :_NP].ravel(), sWJ[:, :_NP].ravel(),
                                      sWe, sW2])
                fn = self._param
                self.dropped_at = s + CHUNK
        cost, g, H, sWJ, sWe, sW2 = _unpack(acc, ny, m)
        k = _NP + n
        G = np.zeros(nv)
        Hc = np.zeros((ny, nv, nv))  # each channel's J'J, upper triangle
        G[:m], Hc[:, :m, :m] = g, np.triu(H)
        if frozen is not None:
            _, g0, H0, sWJ0, _, _ = frozen
            G[_NP:k] = g0[_NP:]
            Hc[:, :_NP, _NP:k] = H0[:, :_NP, _NP:]
            Hc[:, _NP:k, _NP:k] = np.triu(H0[:, _NP:, _NP:])
            sWJ = np.hstack([sWJ, sWJ0[:, _NP:]])
        Oo = Osel[:, k:]  # offsets: constant columns w_c s_c of J, closed-form sums
        if Oo.shape[1]:
            G[k:] = Oo.T @ sWe
            Hc[:, :k, k:] = sWJ[:, :, None] * Oo[:, None, :]
            Hc[:, k:, k:] = np.triu(sW2[:, None, None] * Oo[:, :, None] * Oo[:, None, :])
        Hc += np.triu(Hc, 1).transpose(0, 2, 1)
        if factor is None:  # each channel's J'J at the last evaluation of seg, keyed by V, pref
            _KEPT_JTJ.pop(id(seg), None)
            _KEPT_JTJ[id(seg)] = (weakref.ref(seg), V.copy(), np.array(pref, dtype=float), Hc)
            while len(_KEPT_JTJ) > _KEPT_MAX:
                _KEPT_JTJ.pop(next(iter(_KEPT_JTJ)))
        return cost, G, Hc.sum(axis=0)

    @staticmethod
    def channel_jtj_at(V, seg, pref, factor):
        """``sum_c factor[c]**2 J_c' J_c`` from the last evaluation of ``seg`` when it was
        at ``V`` and ``pref`` (the solver's answer usually is), else ``None``.

        Kept per record segment, not per kernel: a cached solver evaluates a later fit's
        records with the kernel objects of the first one of the same structure."""
        last = _KEPT_JTJ.get(id(seg))
        if (last is None or last[0]() is not seg or not np.array_equal(last[1], V)
                or not np.array_equal(last[2], pref)):
            return None
        f2 = np.asarray(factor, dtype=float) ** 2
        return np.tensordot(f2, last[3], axes=1)


#: per record segment (by id, checked by a weak reference: a freed one never matches) the
#: per-channel J'J of the C pass's last evaluation of it: ``(ref, V, pref, Hc)``
_KEPT_JTJ: dict[int, tuple] = {}
_KEPT_MAX = 32


def _unpack(acc, ny, m):
    """``cost, g, H (per channel, upper), sum w J, sum w e, sum w^2`` of a C loop's accumulator."""
    p = 1 + m
    H = acc[p:p + ny * m * m].reshape(ny, m, m)
    q = p + ny * m * m
    return (float(acc[0]), acc[1:p].copy(), H.copy(), acc[q:q + ny * m].reshape(ny, m).copy(),
            acc[q + ny * m:q + ny * m + ny].copy(), acc[q + ny * m + ny:].copy())


@dataclass
class TimeDomainRecord:
    """The data of one record prepared for the time-domain fit.

    Attributes
    ----------
    u : ndarray, shape (N, 4)
        Inputs ``w, w_dot, F_d, F_c`` (SI).
    y : ndarray, shape (N, ny)
        Measured channels (SI).
    scale : ndarray, shape (ny,)
        Residual scale of each channel (its RMS), SI.
    mask : ndarray of bool, shape (N,)
        Samples in the cost.
    fs : float
        Sample rate, Hz.
    hold : {"hermite", "tustin"}
        Input hold of the discretisation.
    channels : tuple of str
        Names of the columns of ``y``.
    ac : dict
        ``{"F_t": (b, a, fc)}`` for an AC-coupled channel (``fc`` in Hz).
    offset_channels : tuple of str
        Motion channels with an estimated constant offset (m/s^2, m).
    chain : MeasurementChain, optional
        The operations the channels went through on import (:mod:`qcar_id.chain`); None
        or the identity: the model outputs are the channels.  Otherwise the residual is
        ``chain(y_model) + offset - y_meas`` (:mod:`qcar_id.fit.tdchain`).
    through_chain : bool, optional
        Evaluate through the chain's per-sample path even for an identity chain (the
        same numbers, slower); default: where the chain is not the identity.
    chained : bool
        Set on construction: whether the chain's per-sample path evaluates this record.
    packed : ndarray
        The record's data as the evaluator reads it (initial-state scales,
        offset selector, samples; padded to whole chunks for the CasADi fold
        only), set on construction; ``u`` and ``y`` are then replaced by views
        of it (same values, no second copy).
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
    chain: Any = None
    through_chain: bool | None = None

    def __post_init__(self):
        ch = self.chain
        self.chained = ch is not None and (not ch.is_identity if self.through_chain is None
                                           else bool(self.through_chain))
        # the AC-coupling filter states of the model outputs computed (through a chain, its
        # sources)
        ac = {k: v for k, v in self.ac.items() if k in ch.sources} if self.chained else self.ac
        ny = len(self.channels)
        self.n = 4 + len(ac)
        # the chain's own AC couplings (not the matrices'): one initial state each, last
        self.ac_channels = (tuple(c.channel for c in ch.channels if c.applies_ac) if self.chained
                            else ())
        self.nv = _NP + self.n + len(self.offset_channels) + len(self.ac_channels)
        self.ny = ny
        rms_u = np.sqrt(np.mean(self.u**2, axis=0))
        # initial-state scale: positions ~ w RMS, velocities ~ w_dot RMS, filter ~ channel RMS
        xs = [rms_u[0], rms_u[1], rms_u[0], rms_u[1]]
        for c in ac:
            xs.append(self.scale[self.channels.index(c)] if c in self.channels else 1.0)
        self.xi_scale = np.array([x if x > 0 else 1.0 for x in xs])
        self.n_obs = int(self.mask.sum()) * ny
        N = self.u.shape[0]
        Osel = np.zeros((ny, self.nv))
        for i, c in enumerate(self.offset_channels):
            j = self.channels.index(c)
            Osel[j, _NP + self.n + i] = self.scale[j]
        for i, c in enumerate(self.ac_channels):
            j = self.channels.index(c)
            Osel[j, _NP + self.n + len(self.offset_channels) + i] = self.scale[j]
        self._O = Osel
        if self.chained:  # channels filtered or derived on import: the model output goes through the same
            from .tdchain import chained_kernel

            (self.packed, self.u, self.y, self._mats, self.kernel,
             self.compile_status) = chained_kernel(self, ac, Osel)
            return
        from ._tdpass import pass_function

        full, param = pass_function(self.n, ny, _NP + self.n), pass_function(self.n, ny, _NP)
        use_c = full is not None and param is not None
        L = 1 if use_c else _BLOCK
        nb = -(-N // L)
        # two nested folds of <= 64 blocks each make a chunk: one fold of nb steps takes
        # seconds to build, and small inner folds keep the working set in cache
        levels = [min(64, nb)]
        levels.append(min(64, -(-nb // levels[0])))
        # the chunk (<= 64 x 64 blocks) is driven from numpy as many times as it takes: a fold
        # over the chunks costs time and memory in its construction that grow with the record
        nchunks = -(-nb // (levels[0] * levels[1]))
        if not use_c:  # the C loop takes the samples as they are; the folds whole chunks
            nb = levels[0] * levels[1] * nchunks
        # the samples are written once, straight into the record's parameter segment (no
        # stacked intermediates: each would be another copy of the record): per row u_k,
        # u_k+1, y_k and the residual weights; the padding holds the last input, weight 0
        head = self.n + ny * self.nv
        w = 8 + 2 * ny
        packed = np.empty(head + nb * L * w)
        packed[:self.n] = self.xi_scale
        packed[self.n:head] = Osel.ravel(order="F")
        cols = packed[head:].reshape(nb * L, w)
        cols[:N, :4] = self.u
        cols[:N - 1, 4:8] = self.u[1:]
        cols[N - 1:, :8] = np.concatenate([self.u[-1], self.u[-1]])
        cols[:N, 8:8 + ny] = self.y
        cols[:N, 8 + ny:] = self.mask[:, None] / self.scale[None, :]
        cols[N:, 8:] = 0.0
        # the inputs and outputs are kept as views of the packed samples, not as copies: the
        # caller's arrays can go (48 bytes per sample with two channels, 0.17 GB for an hour)
        self.u = cols[:N, :4]
        self.y = cols[:N, 8:8 + ny]
        # column b of the fold's (L*w x nb) data input is block b: its column-major nonzeros
        # are the padded samples row by row
        self.nblocks = nb
        mkey = _matrices_key(1.0 / self.fs, self.hold, self.channels, self.ac)
        # numpy, one object per model (so a kernel's signature names it): no CasADi graph
        self._mats = discrete_matrices(1.0 / self.fs, self.hold, self.channels, self.ac)
        #: the data of this record in the evaluator's layout (handed to each solve)
        self.packed = packed
        if use_c:
            self.compile_status = "compiled"
            self.nchunks = 1
            self.kernel = _PassKernel(self.n, ny, self.nv, self._mats, full, param, packed.size,
                                      ("time-c", self.n, ny, self.nv, mkey, id(self._mats),
                                       id(full), id(param)))
            return
        key = (self.n, ny, self.nv, L)
        if key not in _STEP_CACHE:  # from the disk cache without building the graph when there
            _STEP_CACHE[key] = compiled_for("qcar_fit_step", key, lambda: _step_function(*key),
                                            (_step_function,))
        step, self.compile_status = _STEP_CACHE[key]
        fkey = key + tuple(levels) + (id(step),)
        if fkey not in _FOLD_CACHE:
            f = step
            for m in levels:
                f = f.fold(m)
            _FOLD_CACHE[fkey] = f
        self.nchunks = nchunks
        self.kernel = _TimeKernel(self.n, ny, self.nv, _FOLD_CACHE[fkey], self._mats, self.packed.size,
                                  ("time", fkey[:-1], nchunks, mkey, id(_FOLD_CACHE[fkey]),
                                   id(self._mats)), nchunks)

    def evaluate(self, V: np.ndarray, pref: np.ndarray):
        """Cost ``sum e^2``, gradient ``J'e`` and ``J'J`` at local variables ``V``.

        Parameters
        ----------
        V : ndarray, shape (nv,)
            Log-scaled parameters, initial state (units of the input RMS), offsets
            (units of the channel RMS).
        pref : ndarray, shape (7,)
            Reference parameters, SI.

        Returns
        -------
        cost : float
        g : ndarray, shape (nv,)
        H : ndarray, shape (nv, nv)
            All dimensionless (scaled residuals, scaled variables).
        """
        return self.kernel.evaluate(V, self.packed, pref)

    def channel_rss(self, V: np.ndarray, pref: np.ndarray, y_model: np.ndarray | None = None):
        """Sum of squared weighted residuals per channel, and the count of each.

        Parameters
        ----------
        V : ndarray, shape (nv,)
            Local variables (see :meth:`evaluate`).
        pref : ndarray, shape (7,)
            Reference parameters, SI.
        y_model : ndarray, shape (N, ny), optional
            :meth:`simulate` at ``V`` when the caller has it (not simulated again).

        Returns
        -------
        rss : ndarray, shape (ny,)
            Dimensionless.
        n_obs : ndarray, shape (ny,)
            Samples in the cost per channel.
        """
        ym = self.simulate(V, pref) if y_model is None else y_model
        rss = np.empty(self.ny)
        for j in range(self.ny):  # a channel at a time: no (N, ny) temporaries
            e = (self.y[:, j] - ym[:, j]) * (self.mask / self.scale[j])
            rss[j] = e @ e
        return rss, np.full(self.ny, int(self.mask.sum()))

    def channel_jtj(self, V: np.ndarray, pref: np.ndarray, factor) -> np.ndarray:
        """``J' D J`` with ``D`` multiplying channel ``c``'s residuals by ``factor[c]**2``.

        From the compiled C pass's per-channel sums of its last evaluation when
        that was at ``V`` (the solver's answer); else evaluated by the same
        kernel with the residual weights scaled by ``factor``, one chunk at a
        time (no copy of the record's data).

        Parameters
        ----------
        V : ndarray, shape (nv,)
            Local variables (see :meth:`evaluate`).
        pref : ndarray, shape (7,)
            Reference parameters, SI.
        factor : ndarray, shape (ny,)
            Dimensionless factor per channel.

        Returns
        -------
        ndarray, shape (nv, nv)
        """
        kept = getattr(self.kernel, "channel_jtj_at", None)
        M = None if kept is None else kept(V, self.packed, pref, factor)
        return self.kernel.evaluate(V, self.packed, pref, factor)[2] if M is None else M

    def simulate(self, V: np.ndarray, pref: np.ndarray) -> np.ndarray:
        """Model outputs at ``V``, offsets included.

        Parameters
        ----------
        V : ndarray, shape (nv,)
            Local variables (see :meth:`evaluate`).
        pref : ndarray, shape (7,)
            Reference parameters, SI.

        Returns
        -------
        ndarray, shape (N, ny)
            Outputs in the channels' units (m/s^2, N), through the chain.
        """
        if self.chained:  # the chain applied, offsets added
            return self.kernel.outputs(V, self.packed, pref)
        from ._simpass import sim_function
        from ._simpass import simulate as simulate_c

        z = V[:_NP]
        _, _, Ad, B0, B1, C, D = (np.asarray(x) for x in self._mats(z, pref))
        xi0 = self.xi_scale * V[_NP:_NP + self.n]
        lib = sim_function(self.n, self.ny)  # the compiled loop: 20x less than the modal numpy
        y = (simulate_discrete(Ad, B0, B1, C, D, self.u, xi0) if lib is None else
             simulate_c(lib, Ad, B0, B1, C, D, self.u, xi0))
        y += (self._O @ V)[None, :]
        return y
