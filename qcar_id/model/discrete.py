"""Running a discrete linear model over a record: the modal simulator and free responses.

The fits (:mod:`qcar_id.fit`) discretise the car (:mod:`qcar_id.fit._nummats`,
:func:`qcar_id.fit.symbolic.discretize_sx`) into ``xi+ = Ad xi + B0 u_k + B1 u_k+1``,
``y = C xi + D u_k``; this module runs such a model in numpy (the compiled loop of
:mod:`qcar_id.fit._simpass` does the same where a C compiler is found) and gives the
free responses the least squares of an initial state needs.  Nothing here depends on
the car: any discrete linear model of this form runs.
"""

from __future__ import annotations

import numpy as np

__all__ = ["first_order", "free_responses", "modal", "simulate_discrete"]


def modal(Ad):
    """``Ad = Vm diag(lam) Vm^-1`` after diagonal balancing (states of mixed units)."""
    n = Ad.shape[0]
    d = np.ones(n)
    A = Ad.copy()
    for _ in range(20):  # Osborne balancing: equal row and column norms
        off = A - np.diag(np.diag(A))
        c = np.linalg.norm(off, axis=0)
        r = np.linalg.norm(off, axis=1)
        ok = (c > 0) & (r > 0)
        f = np.ones(n)
        f[ok] = np.sqrt(r[ok] / c[ok])
        if np.all(np.abs(f - 1) < 1e-3):
            break
        d *= f
        A = Ad * d[None, :] / d[:, None]
    lam, Vb = np.linalg.eig(A)
    Vm = d[:, None] * Vb  # A = D^-1 Ad D, D = diag(d)  =>  Ad = (D Vb) diag(lam) (D Vb)^-1
    return lam, Vm, np.linalg.inv(Vm)


def first_order(lam: complex, c: np.ndarray, block: int = 32) -> np.ndarray:
    """``q_k = sum_{i<k} lam^(k-1-i) c_i`` (zero start), vectorised in short blocks.

    Inside a block of ``block`` samples the recursion is a product with the
    triangular Toeplitz matrix of powers of ``lam``; the states carried from
    block to block follow the same recursion with factor ``lam^block``, solved
    the same way (recursively), so nothing loops in Python over the samples.
    """
    N = c.size
    nb = -(-N // block)
    cp = np.zeros(nb * block, dtype=complex)
    cp[:N] = c
    C = cp.reshape(nb, block)
    j = np.arange(block)
    # within a block, from zero: s_j = sum_{i<=j} lam^(j-i) c_i
    dj = j[None, :] - j[:, None]  # T[i, j] = lam^(j - i) for j >= i (only non-negative powers)
    T = np.where(dj >= 0, lam ** np.maximum(dj, 0), 0.0)
    inner = C @ T
    # state entering each block: the same recursion over blocks, with factor lam^block
    if nb == 1:
        carry = np.zeros(1, dtype=complex)
    else:
        carry = first_order(lam**block, inner[:, -1], block)
    out = inner + carry[:, None] * (lam ** (j + 1))[None, :]
    s_full = out.ravel()[:N]
    # q_k = s_{k-1} (the state after sample k-1), q_0 = 0
    q = np.empty(N, dtype=complex)
    q[0] = 0.0
    q[1:] = s_full[:-1]
    return q


_SIM_CHUNK = 65536  # samples per block of simulate_discrete: bounds its working memory


def simulate_discrete(Ad, B0, B1, C, D, u, xi0) -> np.ndarray:
    """Run ``xi+ = Ad xi + B0 u_k + B1 u_k+1``, ``y = C xi + D u_k`` (numpy).

    Modal form: the (balanced) ``Ad`` is diagonalised and each mode is a
    first-order complex recursion (:func:`first_order`), run over blocks of
    :data:`_SIM_CHUNK` samples with the modal state carried from block to
    block, so the working memory beyond the output does not grow with the
    record (one pass over the whole record held complex arrays of all modes:
    about 290 bytes per sample, 1 GB for an hour at 1 kHz).

    Parameters
    ----------
    Ad, B0, B1, C, D : ndarray
        Discrete model (:func:`~qcar_id.fit.symbolic.discretize_sx`), SI.
    u : ndarray, shape (N, 4)
        Inputs ``w`` (m), ``w_dot`` (m/s), ``F_d``, ``F_c`` (N).
    xi0 : ndarray, shape (n,)
        Initial state (m, m/s; filter states in the channel's unit).

    Returns
    -------
    ndarray, shape (N, ny)
        Outputs in the channels' units (m/s^2, N).
    """
    u = np.asarray(u, dtype=float)
    lam, Vm, Vi = modal(Ad)
    CV = C @ Vm  # y = Re(q (C Vm)') + D u: the outputs straight from the modal states
    ViB0, ViB1 = Vi @ B0, Vi @ B1
    q = Vi @ np.asarray(xi0, dtype=float)  # modal state at the start of the block
    N = u.shape[0]
    y = np.empty((N, C.shape[0]))
    for s in range(0, N, _SIM_CHUNK):
        e = min(s + _SIM_CHUNK, N)
        uk = u[s:e]
        u1 = u[s + 1:e + 1]
        if u1.shape[0] < uk.shape[0]:  # the record's last sample: u_N+1 = u_N
            u1 = np.vstack([u1, u[-1:]])
        c = uk @ ViB0.T + u1 @ ViB1.T  # modal inputs of the block, (e - s) x n complex
        Q = np.empty((e - s, lam.size), dtype=complex)
        for i, li in enumerate(lam):
            # the block's initial state enters as one more input sample before its first: q_k =
            # lam^k q0 + ...; an array power lam**k instead cost 9 ms of the 10 ms per mode at
            # 60 000 samples
            Q[:, i] = first_order(li, np.concatenate([[q[i]], c[:, i]]))[1:]
        q = lam * Q[-1] + c[-1]
        y[s:e] = (Q @ CV.T).real + uk @ D.T
    return y


def free_responses(Ad, C, N: int) -> np.ndarray:
    """``y_k = C Ad^k e_i`` for each state ``i``.

    Parameters
    ----------
    Ad : ndarray, shape (n, n)
        Discrete state matrix.
    C : ndarray, shape (ny, n)
        Output matrix (SI).
    N : int
        Number of samples.

    Returns
    -------
    ndarray, shape (N, ny, n)
        Free response of each output to a unit initial value of each state
        (output unit per state unit).
    """
    lam, Vm, Vi = modal(Ad)
    k = np.arange(N)
    P = lam[None, :] ** k[:, None]  # N x n
    CV = C @ Vm  # ny x n
    # C Vm diag(lam^k) Vi
    return np.einsum("ym,km,mi->kyi", CV, P, Vi).real
