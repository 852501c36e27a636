"""Compiled evaluators of the extended fit (:mod:`qcar_id.fit.nonlinear`), for every structure.

The nonlinear fit's cost, exact gradient ``J'e`` and Gauss-Newton matrix
``J'J`` come, as the linear fit's do (:mod:`qcar_id.fit.timedomain`), from one
pass over each record of a compiled step that carries the state ``x`` (``nx``: 4, and
one Dahl state per ``hysteresis=`` place, :attr:`~qcar_id.structure.ModelStructure.n_states`),
its forward sensitivities ``S = dx / d(p, v0)`` to the shared scaled parameters
``p`` and the record's initial state ``v0`` (the four mechanical states: a Dahl state
starts at 0), and the three sums.  The step is
the RK4 step of :func:`qcar_id.extended.rhs` with ``substeps`` sub-steps and the
inputs at every stage time precomputed (as the interpreted fit and the
simulator hold them), so the numbers are those of the interpreted CasADi graph
up to rounding.

Code size: the generated C holds one RK4 sub-step with its sensitivities
(``qcar_ext_sub``, forward-mode ``jtimes``) and one output-and-sums function
(``qcar_ext_out``), each written once and called ``substeps`` times and once
per sample by a small MX block function of :data:`_BLOCK` samples, which is
what is compiled and cached (:func:`qcar_id.fit._compile.compiled`); two
nested :meth:`casadi.Function.fold` of it make a chunk of :data:`_CHUNK`
samples (the end of a record: chunks of :data:`_TAIL`, one fold), driven over
the record from numpy.  The sample interval is an input,
not a constant, so one object serves every sample rate.  Without a compiler
(``QCAR_ID_NO_COMPILE=1``) the same functions run interpreted: same numbers.

One problem class, :class:`ExtProblem`, serves every structure.  The sums kernel is its
fast path where no channel is delayed, filtered or derived (:func:`sums_kernel_serves`).
Otherwise a compiled block (:func:`output_block_function`, the same RK4 step) emits per
sample the model outputs the measurement chain needs and their forward sensitivities;
input delays enter as data, the delayed stage inputs computed in numpy for the current
delay (:func:`delayed_stage_inputs`) with their slope as one more direction, so
``dY/dtau`` comes out of the same pass; the chain
(:meth:`qcar_id.chain.MeasurementChain.apply_channel`, channel by channel, the
sensitivities in blocks of columns), the offsets, the cost, ``J'e`` and ``J'J`` follow in
numpy.  :func:`record_kernel` is also what ``validate`` simulates an
extended model with (:mod:`qcar_id.fit.extsim`).
"""

from __future__ import annotations

import hashlib
import time

import casadi as ca
import numpy as np

from ..extended import inputs_at_plain, rhs
from ..structure import ModelStructure
from ._compile import compiled

__all__ = ["ExtProblem", "block_function", "delayed_stage_inputs", "ext_problem",
           "output_block_function", "record_kernel", "sim_function", "stage_inputs",
           "state_scale", "sums_kernel_serves"]

_NP = 7
_BLOCK = 4  # samples per call of the compiled block function
_LEVELS = (32, 8)  # blocks per inner fold, inner folds per chunk: 1024 samples a chunk
_CHUNK = _BLOCK * _LEVELS[0] * _LEVELS[1]
_TAIL = _BLOCK * _LEVELS[0]  # the rest of a record in chunks of 128 samples: little padding
_STAGE_BLOCK = 1 << 16  # stage times interpolated at once (stage_inputs)


def stage_inputs(u: np.ndarray, dt: float, substeps: int) -> np.ndarray:
    """Inputs at every RK4 stage time, shape ``(4 (2 substeps + 1), N)`` (as the simulator).

    Computed in blocks of samples (the spline is local): the interpolation's temporaries
    are of one block, not some twenty arrays of the record's stage times.
    """
    N = u.shape[0]
    K = 2 * substeps + 1
    out = np.empty((N, K, 4))
    frac = np.arange(K)[None, :] / (2 * substeps)
    step = max(1, _STAGE_BLOCK // K)
    for a in range(0, N, step):
        b = min(a + step, N)
        out[a:b] = inputs_at_plain(u, np.arange(a, b)[:, None] + frac, dt)
    return out.reshape(N, -1).T


def state_scale(u: np.ndarray) -> np.ndarray:
    """Scale of the initial state ``x_s, v_s, x_u, v_u``: the RMS of ``w`` and ``w_dot``."""
    rms_u = np.sqrt(np.mean(u**2, axis=0))
    xsc = np.array([rms_u[0], rms_u[1], rms_u[0], rms_u[1]])
    xsc[xsc <= 0] = 1.0
    return xsc


class _CaOps:
    tanh = staticmethod(ca.tanh)
    sqrt = staticmethod(ca.sqrt)


def _initial(xsc: np.ndarray, v0: np.ndarray, nx: int, nS: int, col: int):
    """The initial state (``x_s v_s x_u v_u`` at ``xsc * v0``, the Dahl states 0) and its
    sensitivities ``(nx, nS)``: the identity times ``xsc`` from column ``col``."""
    x0 = np.zeros(nx)
    x0[:4] = xsc * v0
    S0 = np.zeros((nx, nS))
    S0[:4, col:col + 4] = np.diag(xsc)
    return x0, S0


def _outputs(x, u, th, structure):
    d0, Ft, Fs = rhs(tuple(x[i] for i in range(structure.n_states)), u, th, structure, _CaOps)
    return d0, {"a_s": d0[1], "a_u": d0[3], "x_s": x[0], "v_s": x[1], "x_u": x[2], "v_u": x[3],
                "F_t": Ft, "F_s": Fs}


def block_function(extensions, names, ne: int, nh: int, substeps: int, channels, no: int,
                   L: int = _BLOCK) -> ca.Function:
    """``(acc, data) -> acc``: ``L`` samples of the state, its sensitivities and the sums.

    ``acc`` is ``[x (nx), S (nx x (np + 4), column-major), cost, g (nv), triu(H) (nv (nv+1)/2),
    p (np), c, O (ny x nv), y_off (ny)]`` with ``np = 7 + ne`` shared scaled parameters,
    ``nv = np + 4 + no`` local variables and ``c = [p_ref (7), ext refs (ne), held (nh), dt]``;
    ``data`` holds per sample the inputs at the ``2 substeps + 1`` stage times, the measured
    channels and their residual weights.  ``names`` orders the parameters as ``theta`` =
    ``[p_ref exp(p[:7]), ext refs * p[7:], held]``.
    """
    structure = ModelStructure(tuple(extensions), {})
    nx = structure.n_states
    ny = len(channels)
    npp = _NP + ne
    nS = npp + 4
    nv = nS + no
    nc = _NP + ne + nh + 1
    K = 2 * substeps + 1
    x = ca.SX.sym("x", nx)
    S = ca.SX.sym("S", nx, nS)
    p = ca.SX.sym("p", npp)
    c = ca.SX.sym("c", nc)
    # theta and its derivative in p (diagonal), once per block: not an exp per RK4 stage
    th_p = ca.vertcat(c[:_NP] * ca.exp(p[:_NP]), c[_NP:npp] * p[_NP:], c[npp:npp + nh])
    thf = ca.Function("qcar_ext_th", [p, c], [th_p, ca.vertcat(th_p[:_NP], c[_NP:npp]), c[nc - 1]])
    th_v = ca.SX.sym("th", npp + nh)
    dth = ca.SX.sym("dth", npp)
    dt = ca.SX.sym("dt")
    th = {n: th_v[i] for i, n in enumerate(names)}
    zs = ca.vertcat(x, th_v)
    Dz = ca.vertcat(S, ca.horzcat(ca.diag(dth), ca.SX.zeros(npp, 4)), ca.SX.zeros(nh, nS))

    def f(xx, uu):
        return ca.vertcat(*rhs(tuple(xx[i] for i in range(nx)), tuple(uu[i] for i in range(4)), th,
                               structure, _CaOps)[0])

    ua, um, ub = (ca.SX.sym(n, 4) for n in ("ua", "um", "ub"))
    h = dt / substeps
    k1 = f(x, ua)
    k2 = f(x + 0.5 * h * k1, um)
    k3 = f(x + 0.5 * h * k2, um)
    k4 = f(x + h * k3, ub)
    xn = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    Sn = ca.jtimes(xn, zs, Dz)
    # the initial-state sensitivities decay; flush them to zero before they turn subnormal
    # (where floating-point arithmetic is ~100 times slower), as the linear kernel does
    S0 = Sn[:, npp:]
    Sn = ca.horzcat(Sn[:, :npp], ca.if_else(ca.fabs(S0) < 1e-200, 0, S0))
    sub = ca.Function("qcar_ext_sub", [x, S, ua, um, ub, th_v, dth, dt], [xn, Sn], {"cse": True})

    u0 = ca.SX.sym("u0", 4)
    ym = ca.SX.sym("ym", ny)
    wg = ca.SX.sym("wg", ny)
    Osym = ca.SX.sym("O", ny, nv)
    yoff = ca.SX.sym("yoff", ny)
    cost = ca.SX.sym("cost")
    g = ca.SX.sym("g", nv)
    nH = nv * (nv + 1) // 2
    Hv = ca.SX.sym("H", nH)
    _, outs = _outputs(x, tuple(u0[i] for i in range(4)), th, structure)
    y = ca.vertcat(*[outs[ch] for ch in channels])
    Jy = ca.jtimes(y, zs, Dz)
    J = ca.repmat(wg, 1, nv) * (ca.horzcat(Jy, ca.SX.zeros(ny, no)) + Osym)
    e = wg * (y + yoff - ym)
    iu = np.triu_indices(nv)
    JJ = ca.mtimes(J.T, J)
    Hn = Hv + ca.vertcat(*[JJ[int(a), int(b)] for a, b in zip(*iu, strict=True)])
    out = ca.Function("qcar_ext_out", [x, S, u0, ym, wg, th_v, dth, Osym, yoff, cost, g, Hv],
                      [cost + ca.sumsqr(e), g + ca.mtimes(J.T, e), Hn], {"cse": True})

    nacc = nx + nx * nS + 1 + nv + nH + npp + nc + ny * nv + ny
    w = 4 * K + 2 * ny
    acc = ca.MX.sym("acc", nacc)
    data = ca.MX.sym("data", L * w)
    parts = ca.vertsplit(acc, np.cumsum([0, nx, nx * nS, 1, nv, nH, npp, nc, ny * nv, ny]).tolist())
    xm, Sm, cm, gm, Hm, pm, ccm, Om, yom = parts
    Sm = ca.reshape(Sm, nx, nS)
    Om = ca.reshape(Om, ny, nv)
    cuts = [b * w + o for b in range(L) for o in range(0, 4 * K, 4)] + \
        [b * w + 4 * K + o for b in range(L) for o in (0, ny)] + [L * w]
    pieces = dict(zip(sorted(set(cuts[:-1]) | {0}), ca.vertsplit(data, sorted(set(cuts))), strict=True))
    thm, dthm, dtm = thf(pm, ccm)
    for b in range(L):
        o = b * w
        cm, gm, Hm = out(xm, Sm, pieces[o], pieces[o + 4 * K], pieces[o + 4 * K + ny], thm, dthm,
                         Om, yom, cm, gm, Hm)
        for j in range(substeps):
            xm, Sm = sub(xm, Sm, pieces[o + 8 * j], pieces[o + 8 * j + 4], pieces[o + 8 * j + 8], thm,
                         dthm, dtm)
    res = ca.vertcat(xm, ca.vec(Sm), cm, gm, Hm, pm, ccm, ca.vec(Om), yom)
    tag = hashlib.sha256(repr((tuple(extensions), tuple(names), ne, nh, substeps, tuple(channels),
                               no, L)).encode()).hexdigest()[:10]
    return ca.Function(f"qcar_ext_blk_{tag}", [acc, data], [res])


def sim_function(extensions, names, substeps: int, channels) -> ca.Function:
    """``(x, u_stages, [theta, dt]) -> (x_k+1, y_k)``: one sample of the fit's RK4 step without
    sensitivities, ``dt`` an input (as :func:`qcar_id.extended.step_function`, whose ``dt`` is
    a constant); for the fitted model's outputs, compiled once per structure."""
    structure = ModelStructure(tuple(extensions), {})
    nx = structure.n_states
    x = ca.SX.sym("x", nx)
    us = ca.SX.sym("us", 4 * (2 * substeps + 1))
    thd = ca.SX.sym("th", len(names) + 1)
    th = {n: thd[i] for i, n in enumerate(names)}
    h = thd[len(names)] / substeps

    def U(i):
        return tuple(us[4 * i + c] for c in range(4))

    def f(xx, uu):
        return ca.vertcat(*rhs(tuple(xx[i] for i in range(nx)), uu, th, structure, _CaOps)[0])

    _, outs = _outputs(x, U(0), th, structure)
    xx = x
    for j in range(substeps):
        k1 = f(xx, U(2 * j))
        k2 = f(xx + 0.5 * h * k1, U(2 * j + 1))
        k3 = f(xx + 0.5 * h * k2, U(2 * j + 1))
        k4 = f(xx + h * k3, U(2 * j + 2))
        xx = xx + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    tag = hashlib.sha256(repr((tuple(extensions), tuple(names), substeps,
                               tuple(channels))).encode()).hexdigest()[:10]
    return ca.Function(f"qcar_ext_sim_{tag}", [x, us, thd],
                       [xx, ca.vertcat(*[outs[c] for c in channels])], {"cse": True})


_SIMS: dict[tuple, tuple[ca.Function, dict]] = {}


def _simulator(extensions, names, substeps, channels):
    key = (tuple(extensions), tuple(names), substeps, tuple(channels))
    if key not in _SIMS:
        _SIMS[key] = (compiled(sim_function(*key))[0], {})
    return _SIMS[key]


_FOLDS: dict[tuple, tuple[ca.Function, ca.Function, str]] = {}


def _chunk_functions(extensions, names, ne, nh, substeps, channels, no):
    """The compiled block function folded into chunks of :data:`_CHUNK` and :data:`_TAIL`
    samples, and how it was obtained (cached per structure)."""
    key = (tuple(extensions), tuple(names), ne, nh, substeps, tuple(channels), no)
    if key not in _FOLDS:
        blk, how = compiled(block_function(*key))
        tail = blk.fold(_LEVELS[0])
        _FOLDS[key] = (tail.fold(_LEVELS[1]), tail, how)
    return _FOLDS[key]


class _RecordKernel:
    """One record's part of the evaluation: the chunk function and sizes (no data)."""

    def __init__(self, folds, npp, no, ny, nc, nx=4):
        self.folds, self.npp, self.no, self.ny, self.nc = folds, npp, no, ny, nc
        self.nx = nx
        self.nS = npp + 4
        self.nv = self.nS + no
        self._nout = folds[0].nnz_out(0)

    def evaluate(self, V, data, cvec):
        """Cost, ``J'e``, ``J'J`` at the local variables ``V = [p, v0 (4), offsets]``."""
        xsc, Osel, samples, nchunks, dt = data  # nchunks: (full chunks, tail chunks)
        npp, nv = self.npp, self.nv
        x0, S0 = _initial(xsc, V[npp:npp + 4], self.nx, self.nS, npp)
        nH = nv * (nv + 1) // 2
        acc = np.concatenate([x0, S0.ravel(order="F"), [0.0], np.zeros(nv), np.zeros(nH), V[:npp],
                              cvec, [dt], Osel.ravel(order="F"), Osel @ V])
        bufs = (np.empty(self._nout), np.empty(self._nout))
        width = samples.size // (nchunks[0] * _CHUNK + nchunks[1] * _TAIL)
        # chunk after chunk, each starting from the accumulator the one before ended with
        pos, k = 0, 0
        for fold, n, size in zip(self.folds, nchunks, (_CHUNK, _TAIL), strict=True):
            if not n:
                continue
            buf, run = fold.buffer()
            for _ in range(n):
                buf.set_arg(0, memoryview(acc))
                buf.set_arg(1, memoryview(samples[pos:pos + size * width]))
                buf.set_res(0, memoryview(bufs[k % 2]))
                run()
                acc = bufs[k % 2]
                pos += size * width
                k += 1
            del buf, run
        q = self.nx + self.nx * self.nS
        Hu = np.zeros((nv, nv))
        Hu[np.triu_indices(nv)] = acc[q + 1 + nv:q + 1 + nv + nH]
        return float(acc[q]), acc[q + 1:q + 1 + nv].copy(), Hu + np.triu(Hu, 1).T


# --- every structure: per-sample outputs and sensitivities, then the measurement chain -------


def output_block_function(extensions, names, ne: int, nh: int, substeps: int, sources,
                          tau_cols=(), param_dirs: bool = True, L: int = _BLOCK) -> ca.Function:
    """``(acc, data) -> (acc, out)``: ``L`` samples of the model outputs ``sources`` and their
    forward sensitivities, for the measurement chain to act on.

    ``acc`` is ``[x (nx), S (nx x nS, column-major), theta (np + nh), dtheta (np), dt]`` with
    ``np = 7 + ne`` shared scaled parameters and ``nS = np + 4`` local variables (the
    parameters and the record's initial state); ``theta`` in the order ``names`` and
    ``dtheta`` its (diagonal) derivative in the scaled parameters.  ``data`` holds per
    sample, stage after stage of the ``2 substeps + 1`` stage times, the four inputs and
    their derivatives ``(4 x len(tau_cols), column-major)`` in the scaled parameters
    ``tau_cols`` (the input delays: the delayed stage inputs are computed outside for the
    current delay and come with their slope); ``out`` per sample the outputs at the start
    of the sample (``len(sources)``) and their sensitivities ``(len(sources) x nS,
    column-major)``.  Without ``param_dirs`` the sensitivities are to the initial state only
    (``nS = 4``; ``validate``, which fits nothing else).
    """
    structure = ModelStructure(tuple(extensions), {})
    tau_cols = tuple(int(c) for c in tau_cols) if param_dirs else ()
    nt = len(tau_cols)
    npp = _NP + ne
    pd = npp if param_dirs else 0  # parameter directions
    nS = pd + 4
    nth = npp + nh
    K = 2 * substeps + 1
    nx = structure.n_states
    x = ca.SX.sym("x", nx)
    S = ca.SX.sym("S", nx, nS)
    th_v = ca.SX.sym("th", nth)
    dth = ca.SX.sym("dth", npp)
    dt = ca.SX.sym("dt")
    th = {n: th_v[i] for i, n in enumerate(names)}
    Dth = (ca.vertcat(ca.horzcat(ca.diag(dth), ca.SX.zeros(npp, 4)), ca.SX.zeros(nh, nS))
           if param_dirs else ca.SX.zeros(nth, nS))

    def Du(d):  # an input's derivative in the scaled parameters, as columns of nS
        M = ca.SX.zeros(4, nS)
        for k, col in enumerate(tau_cols):
            M[:, col] = d[:, k]
        return M

    def f(xx, uu):
        return ca.vertcat(*rhs(tuple(xx[i] for i in range(nx)), tuple(uu[i] for i in range(4)), th,
                               structure, _CaOps)[0])

    ua, um, ub = (ca.SX.sym(n, 4) for n in ("ua", "um", "ub"))
    da, dm, db = (ca.SX.sym(n, 4, nt) for n in ("da", "dm", "db"))
    h = dt / substeps
    k1 = f(x, ua)
    k2 = f(x + 0.5 * h * k1, um)
    k3 = f(x + 0.5 * h * k2, um)
    k4 = f(x + h * k3, ub)
    xn = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    Sn = ca.jtimes(xn, ca.vertcat(x, th_v, ua, um, ub), ca.vertcat(S, Dth, Du(da), Du(dm), Du(db)))
    S0 = Sn[:, pd:]  # flush the decaying initial-state sensitivities before they turn subnormal
    Sn = ca.horzcat(Sn[:, :pd], ca.if_else(ca.fabs(S0) < 1e-200, 0, S0))
    sub = ca.Function("qcar_ext_osub", [x, S, ua, um, ub, da, dm, db, th_v, dth, dt], [xn, Sn],
                      {"cse": True})
    _, outs = _outputs(x, tuple(ua[i] for i in range(4)), th, structure)
    y = ca.vertcat(*[outs[s] for s in sources])
    Jy = ca.jtimes(y, ca.vertcat(x, th_v, ua), ca.vertcat(S, Dth, Du(da)))
    outf = ca.Function("qcar_ext_oy", [x, S, ua, da, th_v, dth], [ca.vertcat(y, ca.vec(Jy))],
                       {"cse": True})

    wst = 4 + 4 * nt  # numbers per stage
    w = K * wst
    nacc = nx + nx * nS + nth + npp + 1
    acc = ca.MX.sym("acc", nacc)
    data = ca.MX.sym("data", L * w)
    xm, Sm, thm, dthm, dtm = ca.vertsplit(acc, np.cumsum([0, nx, nx * nS, nth, npp, 1]).tolist())
    Sm = ca.reshape(Sm, nx, nS)
    cuts = sorted({b * w + i * wst + o for b in range(L) for i in range(K) for o in (0, 4)} | {L * w})
    pieces = dict(zip(cuts[:-1], ca.vertsplit(data, cuts), strict=True))

    def stage(o, i):
        u = pieces[o + i * wst]
        d = ca.reshape(pieces[o + i * wst + 4], 4, nt) if nt else ca.MX(4, 0)
        return u, d

    ys = []
    for b in range(L):
        o = b * w
        u0, d0 = stage(o, 0)
        ys.append(outf(xm, Sm, u0, d0, thm, dthm))
        for j in range(substeps):
            (a_, da_), (m_, dm_), (b_, db_) = stage(o, 2 * j), stage(o, 2 * j + 1), stage(o, 2 * j + 2)
            xm, Sm = sub(xm, Sm, a_, m_, b_, da_, dm_, db_, thm, dthm, dtm)
    res = ca.vertcat(xm, ca.vec(Sm), thm, dthm, dtm)
    tag = hashlib.sha256(repr(("out", tuple(extensions), tuple(names), ne, nh, substeps,
                               tuple(sources), tau_cols, param_dirs, L)).encode()).hexdigest()[:10]
    return ca.Function(f"qcar_ext_oblk_{tag}", [acc, data], [res, ca.vertcat(*ys)])


_OFOLDS: dict[tuple, tuple[ca.Function, ca.Function, str]] = {}


def _output_chunks(extensions, names, ne, nh, substeps, sources, tau_cols, param_dirs=True):
    """The compiled output block in chunks of :data:`_CHUNK` and :data:`_TAIL` samples (cached)."""
    key = (tuple(extensions), tuple(names), ne, nh, substeps, tuple(sources), tuple(tau_cols),
           bool(param_dirs))
    if key not in _OFOLDS:
        blk, how = compiled(output_block_function(*key))
        tail = _last_state(blk, _LEVELS[0])
        _OFOLDS[key] = (_last_state(tail, _LEVELS[1]), tail, how)
    return _OFOLDS[key]


def _last_state(f: ca.Function, n: int) -> ca.Function:
    """``f`` (``(acc, data) -> (acc, out)``) over ``n`` consecutive pieces of ``data``: the
    last accumulator and every ``out``, stacked (``mapaccum`` keeps every accumulator)."""
    acc = ca.MX.sym("acc", f.size1_in(0))
    data = ca.MX.sym("data", f.size1_in(1) * n)
    A, out = f.mapaccum(n)(acc, ca.reshape(data, f.size1_in(1), n))
    return ca.Function(f"{f.name()}_x{n}", [acc, data], [A[:, n - 1], ca.vec(out)])


def _hermite_delayed(w, wd, q, S: int, dt: float):
    """Road and rate at ``k - q`` (samples, ``q`` one per stage: shape ``(K,)``) on the cubic
    Hermite spline through ``w``, ``w_dot``, and their derivatives in ``q``: arrays ``(N, K)``.

    The kernels ``K0(s) = (1 - a)^2 (1 + 2 a)``, ``K1(s) = s (1 - a)^2`` (``a = min(|s|, 1)``)
    of the simulator's spline on the nodes ``-2 .. S + 2``
    (held at the ends), numerically, with their first and second derivatives.
    """
    N = w.size
    out = [np.zeros((N, q.size)) for _ in range(4)]
    for o in range(-2, S + 3):
        s = o - q
        a = np.minimum(np.abs(s), 1.0)
        inside = np.abs(s) < 1.0
        k0, k1 = (1 - a) ** 2 * (1 + 2 * a), s * (1 - a) ** 2
        dk0, dk1 = -6 * s * (1 - a), (1 - a) * (1 - 3 * a)
        d2k0 = np.where(inside, -6.0 + 12.0 * a, 0.0)
        d2k1 = np.where(inside, np.sign(s) * (6.0 * a - 4.0), 0.0)
        if not np.any(inside | (a < 1)):
            continue
        idx = np.clip(np.arange(N) - o, 0, N - 1)
        Ws, Wds = w[idx, None], wd[idx, None]
        out[0] += k0 * Ws + dt * k1 * Wds
        out[1] += dk0 / dt * Ws + dk1 * Wds
        out[2] -= dk0 * Ws + dt * dk1 * Wds  # d/dq: ds/dq = -1
        out[3] -= d2k0 / dt * Ws + d2k1 * Wds
    return out


def _lagrange_delayed(y, q, S: int):
    """``y`` at ``k - q`` by the Lagrange polynomial on the nodes ``-2 .. S + 2`` (as
    the chain's output delay, held at the ends) and its derivative in ``q``;
    ``q`` one per stage: arrays ``(N, K)``."""
    nodes = range(-2, S + 3)
    N = y.size
    v, d = np.zeros((N, q.size)), np.zeros((N, q.size))
    for j, oj in enumerate(nodes):
        wj, dj = np.ones_like(q), np.zeros_like(q)
        for m, om in enumerate(nodes):
            if m != j:
                c = 1.0 / (oj - om)
                dj = dj * (q - om) * c + wj * c
                wj = wj * (q - om) * c
        ys = y[np.clip(np.arange(N) - oj, 0, N - 1), None]
        v += wj * ys
        d += dj * ys
    return v, d


_DELAY_COLS = {"w": (0, 1), "F_d": (2,), "F_c": (3,)}


def delayed_stage_inputs(u, us_plain, dt: float, substeps: int, taus: dict, S: int):
    """The stage inputs with the input delays ``taus`` (``{"w": s, "F_c": s}``) applied, and
    their derivatives in each delay (1/s times the input's unit).

    Parameters
    ----------
    u : ndarray, shape (N, 4)
        ``w, w_dot, F_d, F_c`` at the samples.
    us_plain : ndarray, shape (N, K, 4)
        The undelayed stage inputs (``K = 2 substeps + 1``).
    dt : float
        Sample interval, s.
    taus : dict
        Delay of each delayed input, s.
    S : int
        The delay bracket, samples.

    Returns
    -------
    us : ndarray (N, K, 4)
    dus : dict of ch to ndarray (N, K, 4)
    """
    K = 2 * substeps + 1
    us = us_plain.copy()
    dus = {}
    for ch, tau in taus.items():
        q = tau / dt - np.arange(K) / (K - 1)
        d = np.zeros_like(us)
        if ch == "w":
            wv, wdv, dw, dwd = _hermite_delayed(u[:, 0], u[:, 1], q, S, dt)
            us[:, :, 0], us[:, :, 1] = wv, wdv
            d[:, :, 0], d[:, :, 1] = dw / dt, dwd / dt
        else:
            c = _DELAY_COLS[ch][0]
            v, dv = _lagrange_delayed(u[:, c], q, S)
            us[:, :, c] = v
            d[:, :, c] = dv / dt
        dus[ch] = d
    return us, dus


class _ChainRecord:
    """One record's part of the evaluation through its measurement chain (no data)."""

    def __init__(self, folds, npp, no, nsrc, nt, nx=4):
        # npp: the parameter directions (0 when only the initial state and offsets are local)
        self.folds, self.npp, self.no, self.nsrc, self.nt = folds, npp, no, nsrc, nt
        self.nx = nx
        self.nS = npp + 4
        self.nv = self.nS + no

    def outputs(self, V, d, th, dth):
        """Raw model outputs ``(N, nsrc)`` and their sensitivities ``(N, nsrc, nS)``."""
        npp, nS, nsrc = self.npp, self.nS, self.nsrc
        N = d["N"]
        rows = d["rows"]
        if d["tau_in"] or d.get("lag"):  # the delayed stage inputs for the current delays, with their slopes
            taus = {ch: float(th[i]) for ch, i in d["tau_in"]}
            us, dus = delayed_stage_inputs(d["u"], d["us"], d["dt"], d["substeps"], taus, d["S"])
            K = us.shape[1]
            blk = rows[:N].reshape(N, K, 4 + 4 * self.nt)
            k = 0
            for ch, i in d["tau_in"]:
                if i < npp:  # a fitted delay: its direction (a held one only shifts the inputs)
                    blk[:, :, 4 + 4 * k:8 + 4 * k] = dus[ch] * dth[i]
                    k += 1
            if d.get("lag"):  # actuator=lag: the applied force and its slopes (qcar_id.actuator)
                from ..actuator import lag_with_derivatives

                it, ig = d["lag"]
                grid = np.arange(N)[:, None] + np.arange(K)[None, :] / (K - 1)
                us[:, :, 3], dF_tau, dF_g = lag_with_derivatives(d["u"][:, 3], d["dt"], grid,
                                                                 float(th[it]), float(th[ig]))
                for i, dF in ((it, dF_tau), (ig, dF_g)):
                    if i < npp:
                        blk[:, :, 4 + 4 * k:8 + 4 * k] = 0.0
                        blk[:, :, 7 + 4 * k] = dF * dth[i]
                        k += 1
            blk[:, :, :4] = us
            rows[N:] = rows[N - 1]
        x0, S0 = _initial(d["xsc"], V[npp:npp + 4], self.nx, nS, npp)
        acc = np.concatenate([x0, S0.ravel(order="F"), th, dth, [d["dt"]]])
        nout = nsrc * (1 + nS)
        out = d["out"]
        flat_rows, flat_out = rows.reshape(-1), out.reshape(-1)
        width = rows.shape[1]
        pos, k = 0, 0
        bufs = (np.empty(acc.size), np.empty(acc.size))
        for fold, n, size in zip(self.folds, d["nchunks"], (_CHUNK, _TAIL), strict=True):
            if not n:
                continue
            buf, run = fold.buffer()
            for _ in range(n):
                buf.set_arg(0, memoryview(acc))
                buf.set_arg(1, memoryview(flat_rows[pos * width:(pos + size) * width]))
                buf.set_res(0, memoryview(bufs[k % 2]))
                buf.set_res(1, memoryview(flat_out[pos * nout:(pos + size) * nout]))
                run()
                acc = bufs[k % 2]
                pos += size
                k += 1
            del buf, run
        Y = out[:N, :nsrc]
        Sy = out[:N, nsrc:].reshape(N, nS, nsrc).transpose(0, 2, 1)
        return Y, Sy

    def evaluate(self, V, d, th, dth, keep=False):
        """``(sum e^2, J'e, J'J)`` of the record, and with ``keep`` its channels ``(N, ny)``.

        Channel by channel, the sensitivities in blocks of columns through the chain
        (:func:`qcar_id.chain.column_blocks`; ``d["block"]`` columns, default from
        :data:`qcar_id.chain.BLOCK_ELEMENTS`) into one ``(N, nS)`` buffer: besides the
        compiled pass's outputs, one channel's weighted Jacobian is held, not all of them,
        and the operations' copies are of one block.
        """
        from ..chain import column_blocks

        Y, Sy = self.outputs(V, d, th, dth)
        chain = d["chain"]
        taus = {n: float(th[i]) for n, i in d["tau_out"]}
        fitted_tau = {n: i for n, i in d["tau_out"] if i < self.npp}  # a fitted output delay
        N = Y.shape[0]
        nS, nv = self.nS, self.nv
        scale = d["scale"]
        srcs = chain.sources
        off = {j: k for k, j in enumerate(d["off_idx"])}
        no_off = len(d["off_idx"])
        # the AC couplings' initial states (MeasurementChain.ac_transients): offsets of shape T
        acs = {j: (nS + no_off + k, T) for k, (j, T) in enumerate(d["ac_cols"])}
        Sj = np.empty((N, nS))
        blocks = column_blocks(N, nS, d.get("block"))
        cost, g, H = 0.0, np.zeros(nv), np.zeros((nv, nv))
        Yc = np.empty((N, len(chain.channels))) if keep else None
        for j, ch in enumerate(chain.channels):
            i = srcs.index(ch.source)
            yj, dtau = chain.apply_channel(j, Y[:, i:i + 1], taus, slope=True)
            yj = yj[:, 0]
            for cols in blocks:
                Sj[:, cols] = chain.apply_channel(j, Sy[:, i, cols], taus)[0]
            if ch.delay in fitted_tau:
                it = fitted_tau[ch.delay]
                Sj[:, it] += dtau * dth[it]
            if j in off:
                yj = yj + scale[j] * V[nS + off[j]]
            if j in acs:
                m, T = acs[j]
                yj = yj + (scale[j] * V[m]) * T
            if keep:
                Yc[:, j] = yj
            e = (yj - d["y"][:, j]) / scale[j]
            Sj /= scale[j]  # the weighted Jacobian, in place
            cost += float(e @ e)
            g[:nS] += Sj.T @ e
            H[:nS, :nS] += Sj.T @ Sj
            if j in off:  # an offset's column is 1 on its channel's rows (weighted), 0 elsewhere
                k = nS + off[j]
                g[k] = e.sum()
                H[:nS, k] = H[k, :nS] = Sj.sum(axis=0)
                H[k, k] = N
            if j in acs:  # the coupling's column: T on its channel's rows (weighted)
                m, T = acs[j]
                g[m] = e @ T
                H[:nS, m] = H[m, :nS] = T @ Sj
                H[m, m] = T @ T
                if j in off:
                    k = nS + off[j]
                    H[k, m] = H[m, k] = T.sum()
        return cost, g, H, Yc


def _chain_data(u, us, y, scale, xsc, dt, chain, substeps, S, tau_in, tau_out, offsets, nt,
                nsrc, nS, block=None):
    """The data of one record for :class:`_ChainRecord` (buffers allocated once)."""
    N = u.shape[0]
    K = 2 * substeps + 1
    nchunks = (N // _CHUNK, -(-(N % _CHUNK) // _TAIL))
    Np = nchunks[0] * _CHUNK + nchunks[1] * _TAIL
    wst = 4 + 4 * nt
    rows = np.zeros((Np, K * wst))
    blk = rows[:N].reshape(N, K, wst)
    blk[:, :, :4] = us
    rows[N:] = rows[N - 1]
    channels = [c.channel for c in chain.channels]
    return {"N": N, "u": u, "us": us, "y": y, "scale": np.asarray(scale, dtype=float),
            "xsc": np.asarray(xsc, dtype=float), "dt": float(dt), "chain": chain,
            "substeps": substeps, "S": int(S), "tau_in": tuple(tau_in), "tau_out": tuple(tau_out),
            "off_idx": tuple(channels.index(c) for c in offsets), "rows": rows,
            "ac_cols": chain.ac_transients(N),
            "out": np.empty((Np, nsrc * (1 + nS))), "nchunks": nchunks,
            "block": block}


def record_kernel(structure, names, ne, nh, substeps, u, y, scale, xsc, dt, chain, S, offsets,
                  param_dirs: bool = True, block: int | None = None):
    """One record's evaluator through its chain and its data (arguments as :class:`ExtProblem`),
    and how the code was obtained (``"compiled"``, ``"cached"`` or ``"interpreted"``).

    Without ``param_dirs`` the local variables are the initial state and the offsets only
    (the parameters given, as ``validate`` has them).  ``block``: sensitivity columns put
    through the chain at once (default from :data:`qcar_id.chain.BLOCK_ELEMENTS`).
    """
    names = tuple(names)
    npp = _NP + ne if param_dirs else 0
    tau_in = tuple((ch, names.index(f"tau_{ch}")) for ch in ("w", "F_d", "F_c")
                   if ch in structure.delays)
    tau_cols = tuple(i for _, i in tau_in if i < npp)  # the fitted ones get a direction
    lag = ((names.index("tau_act"), names.index("g_act")) if structure.has("actuator=lag")
           else None)
    if lag:  # the actuator lag's fitted parameters: directions of the input F_c
        tau_cols += tuple(i for i in lag if i < npp)
    sources = chain.sources
    big, tail, how = _output_chunks(structure.extensions, names, ne, nh, substeps, sources,
                                    tau_cols, param_dirs)
    K = 2 * substeps + 1
    us = stage_inputs(u, dt, substeps).T.reshape(-1, K, 4)
    tau_out = tuple((c.delay, names.index(c.delay)) for c in chain.channels if c.delay)
    d = _chain_data(u, us, y, scale, xsc, dt, chain, substeps, S, tau_in,
                    tau_out, offsets, len(tau_cols), len(sources), npp + 4, block)
    d["lag"] = lag
    if not (tau_in or lag):  # the undelayed stage inputs are only read to delay them: in rows
        d["us"] = None
    # local variables: the initial state, the offsets, the AC couplings' initial states
    return (_ChainRecord((big, tail), npp, len(offsets) + len(d["ac_cols"]), len(sources),
                         len(tau_cols), structure.n_states), d, how)


def sums_kernel_serves(structure: ModelStructure, chains) -> bool:
    """The compiled sums kernel serves the records: no delay, no actuator lag, and every
    record's measurement chain the identity."""
    return (not structure.delays and not structure.has("actuator=lag")
            and all(ch.is_identity for ch in chains))


def _sums_record(us, y, scale, offsets, channels, npp):
    """One record's data for :class:`_RecordKernel`: the samples in chunks, padded."""
    N, ny = y.shape
    K = us.shape[0]
    no = len(offsets)
    nchunks = (N // _CHUNK, -(-(N % _CHUNK) // _TAIL))
    rows = np.zeros((nchunks[0] * _CHUNK + nchunks[1] * _TAIL, K + 2 * ny))
    rows[:N, :K] = us.T
    rows[N:, :K] = us[:, -1]  # padding: the last input held, weight 0
    rows[:N, K:K + ny] = y
    rows[:N, K + ny:] = 1.0 / np.asarray(scale, dtype=float)[None, :]
    Osel = np.zeros((ny, npp + 4 + no))
    for i, ch in enumerate(offsets):
        j = channels.index(ch)
        Osel[j, npp + 4 + i] = scale[j]
    return Osel, rows.ravel(), nchunks


class _Joint:
    """The records together: ``x = [p (np), per record v0 (4) and offsets]``, NLP parameter
    ``[n_obs, c]`` (``c = [p_ref (7), ext refs (ne), held (nh)]``; ``dt`` comes with each
    record's data); what a cached solver (:func:`qcar_id.fit.solver.get_solver`) holds (no
    data).  ``chain``: the kernels are :class:`_ChainRecord` (they take ``theta``), else
    :class:`_RecordKernel` (they take ``c``)."""

    def __init__(self, kernels, npp, nc, signature, chain: bool):
        self.kernels, self.npp, self.chain = kernels, npp, chain
        self.offsets, pos = [], npp
        for k in kernels:
            self.offsets.append(pos)
            pos += k.nv - npp
        self.nv, self.npar = pos, 1 + nc
        self.signature = signature
        #: CPU seconds spent in :meth:`evaluate` (all threads of the process)
        self.t_cpu = 0.0

    def theta(self, X, cvec):
        """``theta`` in the order of the names and its derivative in the scaled parameters."""
        npp = self.npp
        lin = cvec[:_NP] * np.exp(X[:_NP])
        th = np.concatenate([lin, cvec[_NP:npp] * X[_NP:npp], cvec[npp:]])
        return th, np.concatenate([lin, cvec[_NP:npp]])

    def evaluate(self, X, P, data, keep=False):
        t0 = time.process_time()
        cvec = P[1:]
        if self.chain:
            th, dth = self.theta(X, cvec)
        cost, g, H = 0.0, np.zeros(self.nv), np.zeros((self.nv, self.nv))
        kept = []
        for k, o, d in zip(self.kernels, self.offsets, data, strict=True):
            idx = np.r_[0:self.npp, o:o + k.nv - self.npp]
            if self.chain:
                c, gi, Hi, Yc = k.evaluate(X[idx], d, th, dth, keep)
            else:
                (c, gi, Hi), Yc = k.evaluate(X[idx], d, cvec), None
            cost += c
            g[idx] += gi
            H[np.ix_(idx, idx)] += Hi
            kept.append(Yc)
        self.t_cpu += time.process_time() - t0
        return (cost, g, H, kept) if keep else (cost, g, H)


class ExtProblem:
    """The extended fit's NLP for any structure, on compiled code.

    Two evaluators, the same numbers (tested to 1e-12): where :func:`sums_kernel_serves`,
    the compiled sums kernel (state, sensitivities and the cost, ``J'e`` and ``J'J`` in one
    pass, :func:`block_function`); otherwise compiled per-sample outputs and sensitivities
    (:func:`output_block_function`), the measurement chain, the offsets and the sums in numpy
    (:class:`_ChainRecord`).

    Parameters
    ----------
    structure : ModelStructure
        The extensions (values unused: they come in ``cvec``).
    names : tuple of str
        Parameter order of ``theta``: the seven linear, the fitted extension parameters,
        the held ones.
    ne, nh : int
        Fitted and held extension parameters.
    substeps : int
        RK4 steps per sample.
    records : list of (u, y, scale, xsc, dt, chain, S)
        Per record: inputs ``w, w_dot, F_d, F_c`` ``(N, 4)`` (SI), measured channels
        ``(N, ny)``, residual scales (channel RMS), initial-state scales, sample interval
        (s), the :class:`~qcar_id.chain.MeasurementChain` of the fitted channels and the
        delay bracket ``S`` (samples) of the input delays (the chain's ``delay_samples`` is
        that of its output delays).
    offsets : tuple of str
        Channels with an estimated offset.
    cvec : ndarray
        ``[p_ref (7), ext refs (ne), held values (nh)]`` (SI).
    sums : bool, optional
        The sums kernel (default: where it serves); False: the chain path always.
    block : int, optional
        Sensitivity columns put through the chain at once (default from
        :data:`qcar_id.chain.BLOCK_ELEMENTS`); the same numbers for any.
    """

    def __init__(self, structure, names, ne, nh, substeps, records, offsets, cvec, *, tol,
                 max_iter, verbose, sums: bool | None = None, block: int | None = None):
        from .solver import get_solver

        serves = sums_kernel_serves(structure, [r[5] for r in records])
        if sums and not serves:
            raise ValueError("the sums kernel serves identity chains without delays or lag only")
        self.sums = serves if sums is None else bool(sums)
        self.structure, self.names, self.substeps = structure, tuple(names), substeps
        self.offsets = tuple(offsets)
        self.channels = records[0][5].names
        npp = _NP + ne
        no = len(offsets)
        kernels, self.data, self.n_obs = [], [], 0
        if self.sums:
            big, tail, how = _chunk_functions(structure.extensions, names, ne, nh, substeps,
                                              self.channels, no)
            nc = _NP + ne + nh + 1
            self._stages = []
            for u, y, scale, xsc, dt, _, _ in records:
                us = stage_inputs(u, dt, substeps)
                self._stages.append(us)
                Osel, rows, nchunks = _sums_record(us, y, scale, offsets, self.channels, npp)
                self.data.append((np.asarray(xsc, dtype=float), Osel, rows, nchunks, float(dt)))
                kernels.append(_RecordKernel((big, tail), npp, no, y.shape[1], nc,
                                              structure.n_states))
                self.n_obs += y.size
            signature = ("ext", id(big), npp, no, len(self.channels), nc,
                         tuple(d[3] for d in self.data))
        else:
            how = "cached"
            for u, y, scale, xsc, dt, chain, S in records:
                k, d, how_r = record_kernel(structure, names, ne, nh, substeps, u, y, scale, xsc,
                                            dt, chain, S, offsets, block=block)
                how = how_r if how_r != "cached" else how
                kernels.append(k)
                self.data.append(d)
                self.n_obs += y.size
            signature = ("extchain", tuple(id(k.folds[0]) for k in kernels), npp, no,
                         tuple(d["N"] for d in self.data),
                         tuple(len(d["ac_cols"]) for d in self.data))
        self.records = records
        self.compile_status = how
        self.kernel = _Joint(kernels, npp, _NP + ne + nh, signature, chain=not self.sums)
        self.nv = self.kernel.nv
        self.P = np.concatenate([[float(self.n_obs)], np.asarray(cvec, dtype=float)])
        self.handle = get_solver(self.kernel, tol=tol, max_iter=max_iter, verbose=verbose)

    def solve(self, x0, lb, ub):
        """One IPOPT solve: ``x``, objective, stats, evaluations, their seconds and CPU seconds."""
        kernel = self.handle.memo.kernel  # the cached solver's (same structure as self.kernel)
        cpu = kernel.t_cpu
        x, f, st, _ = self.handle.solve(x0, lb, ub, self.P, self.data)
        return x, f, st, self.handle.n_evals, self.handle.t_eval, kernel.t_cpu - cpu

    def evaluate(self, x, keep=False):
        """``(sum e^2, J'e, J'J)`` at ``x`` (unnormalised, scaled variables); with ``keep``
        also per record the channels ``(N, ny)`` (through the chain, offsets added)."""
        x = np.asarray(x, dtype=float)
        if not self.sums:
            return self.kernel.evaluate(x, self.P, self.data, keep)
        got = self.handle.evaluated_at(x) if keep else None  # IPOPT's last point: no second pass
        cost, g, H = got if got is not None else self.kernel.evaluate(x, self.P, self.data)
        return (cost, g, H, self._simulate(x)) if keep else (cost, g, H)

    def _simulate(self, x):
        """The sums kernel's records simulated at ``x``: per record ``(N, ny)``, offsets added."""
        from ..extended import run_steps

        npp = self.kernel.npp
        cvec = self.P[1:]
        th = np.concatenate([cvec[:_NP] * np.exp(x[:_NP]), cvec[_NP:npp] * x[_NP:npp], cvec[npp:]])
        step, cache = _simulator(self.structure.extensions, self.names, self.substeps, self.channels)
        sims = []
        for (_, y, scale, xsc, dt, _, _), us, o in zip(self.records, self._stages,
                                                        self.kernel.offsets, strict=True):
            x0 = _initial(xsc, x[o:o + 4], self.structure.n_states, 4, 0)[0]
            _, Y = run_steps(step, x0, us, np.append(th, dt), y.shape[0], cache=cache)
            Y = np.array(Y)
            for i, ch in enumerate(self.offsets):
                j = self.channels.index(ch)
                Y[j] += scale[j] * x[o + 4 + i]
            sims.append(Y.T)
        return sims


def ext_problem(structure, names, ne, nh, substeps, records, offsets, cvec, options, *,
                sums: bool | None = None):
    """The fit's ``solve(x0, lb, ub)``, ``final(x)`` and how the code was obtained
    (``"compiled"``, ``"cached"`` or ``"interpreted"``), for any structure (arguments as
    :class:`ExtProblem`).

    ``solve`` returns ``x``, the objective, IPOPT's stats, the evaluations, their seconds
    and CPU seconds; ``final`` the residual sum of squares, ``J'J`` and per record the
    channels ``(ny, N)`` (offsets added), all at ``x``; ``final.evaluate(x)`` the cost,
    ``J'e`` and ``J'J`` (the score test, :mod:`qcar_id.fit.score`).
    """
    prob = ExtProblem(structure, names, ne, nh, substeps, records, offsets, cvec,
                      tol=options.tol, max_iter=options.max_iter, verbose=options.verbose,
                      sums=sums)

    def final(x):
        cost, _, H, kept = prob.evaluate(x, keep=True)
        return float(cost), H, [Yc.T.copy() for Yc in kept]

    final.evaluate = prob.evaluate
    return prob.solve, final, prob.compile_status
