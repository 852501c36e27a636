"""The former extended fit's operations on whole channels as CasADi rows (fractional delays, the
import's filters and derivatives): the interpreted reference (with tests/_extgraph.py) the
compiled path is tested against.  Not product code: the fit and validate use
:mod:`qcar_id.chain` and :mod:`qcar_id.fit.extkernel`.

Fractional delay
    The road ``w`` (with ``w_dot``) of a delayed input is read at ``t - tau`` on the
    simulator's cubic Hermite spline (:func:`hermite_delay`, C1 in ``tau``); a delayed
    force input or output channel ``y(t_k - tau)`` from the samples ``y[k - o]`` by one Lagrange polynomial on the fixed
    nodes ``o = -2, ..., S + 2`` (samples), evaluated at ``q = tau / dt`` (and, for an
    input, ``q - theta`` at the RK4 stage ``theta`` of a sample): a polynomial in ``tau``,
    so IPOPT gets smooth derivatives over the whole bracket ``0 <= tau <= S dt`` (the
    Farrow form of a Lagrange fractional-delay filter).  Samples before the start are held
    at the first, after the end at the last.
Low-pass
    The import's zero-phase Butterworth (:func:`qcar_id.importers.filters.lowpass`:
    ``scipy.signal.sosfiltfilt`` with its default odd padding and ``sosfilt_zi`` initial
    states), as a forward and a backward pass of the second-order sections.
Derivative
    The import's five-point stencils with one-sided ends
    (:func:`qcar_id.importers.filters.derivative`), as a sparse banded matrix.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from qcar_id.chain import delay_nodes, lagrange_weights
from qcar_id.errors import RecordError

__all__ = ["channel_ops", "delay_nodes", "delay_row", "hermite_delay", "derivative_matrix", "lagrange_weights", "sosfiltfilt_row"]


def _shift(Y, o: int, N: int):
    """``Y[k - o]`` for a CasADi row (held at the ends)."""
    if o == 0:
        return Y
    if o > 0:
        return ca.horzcat(ca.repmat(Y[0, 0], 1, o), Y[0, 0:N - o])
    return ca.horzcat(Y[0, -o:N], ca.repmat(Y[0, N - 1], 1, -o))


def _shift_np(y: np.ndarray, o: int) -> np.ndarray:
    N = y.size
    idx = np.clip(np.arange(N) - o, 0, N - 1)
    return y[idx]


def delay_row(Y, q, S: int, N: int):
    """Row ``Y`` (1 x N; CasADi or numpy) delayed by ``q`` samples, ``0 <= q <= S`` (or an
    RK4 stage ``q - theta >= -1``)."""
    nodes = delay_nodes(S)
    wts = lagrange_weights(q, nodes)
    if isinstance(Y, np.ndarray):
        y = np.asarray(Y, dtype=float).ravel()
        return sum(w * _shift_np(y, o) for w, o in zip(wts, nodes, strict=True))
    out = 0
    for w, o in zip(wts, nodes, strict=True):
        out = out + w * _shift(Y, o, N)
    return out


def hermite_delay(W, Wd, q, S: int, N: int, dt: float):
    """Road ``w`` and its rate at ``t - q dt`` on the simulator's cubic Hermite spline through
    the samples of ``w`` and ``w_dot`` (CasADi rows ``W``, ``Wd``; ``-1 <= q <= S``).

    The spline is written as ``sum_j w_j K0(x - j) + dt w_dot_j K1(x - j)`` with the
    kernels ``K0(s) = (1 - a)^2 (1 + 2 a)``, ``K1(s) = s (1 - a)^2`` (``a = min(|s|, 1)``),
    continuous with their first derivatives in ``q``: the fit's delayed road is the
    simulator's (:func:`qcar_id.extended.simulate_extended`), smooth enough for IPOPT.
    """
    w = wd = 0
    for o in range(-2, S + 3):
        s = o - q  # x - j with x = k - q, j = k - o
        a = ca.fmin(ca.fabs(s), 1)
        k0, k1 = (1 - a) ** 2 * (1 + 2 * a), s * (1 - a) ** 2
        dk0, dk1 = -6 * s * (1 - a), (1 - a) * (1 - 3 * a)
        Ws, Wds = _shift(W, o, N), _shift(Wd, o, N)
        w = w + k0 * Ws + dt * k1 * Wds
        wd = wd + dk0 / dt * Ws + dk1 * Wds
    return w, wd


def _sos_pass(sos: np.ndarray, L: int) -> ca.Function:
    """``mapaccum`` of scipy's ``sosfilt`` (direct form II transposed): ``(z0, x) -> (z, y)``."""
    ns = sos.shape[0]
    z = ca.SX.sym("z", 2 * ns)
    x = ca.SX.sym("x")
    v = x
    znew = []
    for i in range(ns):
        b0, b1, b2, _, a1, a2 = (float(c) for c in sos[i])
        y = b0 * v + z[2 * i]
        znew += [b1 * v - a1 * y + z[2 * i + 1], b2 * v - a2 * y]
        v = y
    return ca.Function("sos_step", [z, x], [ca.vertcat(*znew), v]).mapaccum(L)


def sosfiltfilt_row(Y, sos: np.ndarray, N: int):
    """``scipy.signal.sosfiltfilt(sos, Y)`` of a CasADi row ``Y`` (1 x N), default padding."""
    from scipy.signal import sosfilt_zi

    sos = np.asarray(sos, dtype=float)
    n_zero = min(int(np.sum(sos[:, 2] == 0)), int(np.sum(sos[:, 5] == 0)))
    edge = 3 * (2 * sos.shape[0] + 1 - n_zero)
    if N <= edge:
        raise RecordError(f"{N} samples are too few for the import's low-pass (need more than {edge})")
    zi = sosfilt_zi(sos).ravel()
    x0, xN = Y[0, 0], Y[0, N - 1]
    ext = ca.horzcat(2 * x0 - Y[0, list(range(edge, 0, -1))], Y,
                     2 * xN - Y[0, list(range(N - 2, N - 2 - edge, -1))])
    L = N + 2 * edge
    F = _sos_pass(sos, L)
    _, y = F(ca.DM(zi) * ext[0, 0], ext)
    rev = list(range(L - 1, -1, -1))
    _, y2 = F(ca.DM(zi) * y[0, L - 1], y[0, rev])
    return y2[0, rev][0, edge:edge + N]


def derivative_matrix(N: int, order: int, fs: float):
    """Sparse ``D`` (N x N, CasADi DM) with ``D @ x`` the import's ``derivative(x, order, fs=fs)``."""
    from qcar_id.importers.filters import derivative

    if N < 12:
        raise RecordError(f"{N} samples are too few to differentiate in the fit (need 12)")
    dt = 1.0 / fs
    rows, cols, vals = [], [], []
    stencil = ([1, -8, 0, 8, -1], 12 * dt) if order == 1 else ([-1, 16, -30, 16, -1], 12 * dt**2)
    for k in range(2, N - 2):
        for j, c in enumerate(stencil[0]):
            if c:
                rows.append(k)
                cols.append(k - 2 + j)
                vals.append(c / stencil[1])
    # the ends: one-sided np.gradient, read off by differentiating unit vectors of a short record
    n0 = 12
    E = np.column_stack([derivative(np.eye(n0)[:, i], order, fs=fs) for i in range(n0)])
    for k in (0, 1):
        for c in range(n0):
            if E[k, c] != 0:
                rows.append(k)
                cols.append(c)
                vals.append(E[k, c])
            if E[n0 - 1 - k, n0 - 1 - c] != 0:
                rows.append(N - 1 - k)
                cols.append(N - 1 - c)
                vals.append(E[n0 - 1 - k, n0 - 1 - c])
    import scipy.sparse as sps

    A = sps.csc_matrix((vals, (rows, cols)), shape=(N, N))
    A.sort_indices()
    return ca.DM(ca.Sparsity(N, N, A.indptr.tolist(), A.indices.tolist()), A.data.tolist())


def channel_ops(rec, channels, u, notes: list[str], warnings: list[str]):
    """What each fitted channel went through on import, and the inputs to simulate from
    (the rules of :meth:`qcar_id.chain.MeasurementChain.from_record`).

    Returns
    -------
    ops : list of (src, sos or None, derivative order)
        The model channel ``src`` goes through the low-pass ``sos`` then the derivative.
    u : ndarray
        The inputs, with a filtered ``w_dot`` that was derived from ``w`` derived again.

    Raises
    ------
    RecordError
        A filtered input, a filter or derivation the record does not describe.
    """
    from qcar_id.chain import MeasurementChain

    chain = MeasurementChain.from_record(rec, channels)
    if "w_dot" in chain.rederived_inputs:
        from qcar_id.excitation import derivative

        u = u.copy()
        u[:, 1] = derivative(u[:, 0], fs=rec.sample_rate_hz)
    notes += chain.notes
    warnings += chain.warnings
    ops = [(ch.source, None if ch.lowpass_hz is None else chain.sos(ch.lowpass_hz), ch.derivative_order)
           for ch in chain.channels]
    return ops, u
