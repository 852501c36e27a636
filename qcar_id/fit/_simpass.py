"""The fitted model simulated over a record for the quality lines, as a small compiled C loop.

A fit's result simulates the fitted discrete model over the whole record
(:meth:`~qcar_id.fit.freqdomain.FreqDomainRecord.simulate`,
:meth:`~qcar_id.fit.timedomain.TimeDomainRecord.simulate`).  In numpy that is
a modal recursion per mode (:func:`~qcar_id.model.discrete.simulate_discrete`)
and, in the frequency domain, the ``n`` free responses ``C Ad^k e_i`` stacked as
the columns of a least-squares fit of the initial state and the offsets
(``N ny`` rows): measured 0.21 s of a 60 s, 1 kHz ``qcar-id fit --domain
frequency`` process, a sixth of it.  Here one C pass over the samples runs the
forced response and ``Ad^k`` together and accumulates the normal equations
``A' W A``, ``A' W r`` of that least-squares problem (``W`` the channels'
weights ``1 / s_c^2``); a second pass adds the free response of the fitted
initial state.  The columns are equilibrated (scaled to unit norm) before the
small system is solved: the condition number of the equilibrated matrix is
below 3 on the shipped records, so the normal equations lose nothing against
``numpy.linalg.lstsq`` on the stacked columns; when it exceeds
:data:`COND_MAX` (a state the channels barely see), the caller uses that
stacked least squares instead.

The loops are ``qcar_id/fit/csrc/simpass.c`` (package data), compiled at first use
once per size (``n`` states, ``ny`` channels, fixed at compile time so
the loops unroll) with the system compiler and cached like the time-domain
pass (:func:`~qcar_id.fit._compile.compiled_c`); ``None`` without a compiler or
with ``QCAR_ID_NO_COMPILE``, the callers then keep their numpy paths.  No
``-ffast-math``: every sum adds its terms in the order written.

The discrete matrices of the simulation come from numpy
(:func:`qcar_id.fit._nummats.discrete_matrices`): no CasADi graph to build or compile
for each new model (benchmarks/README.md).
"""

from __future__ import annotations

import ctypes

import numpy as np

from ._compile import c_source, compiled_c

__all__ = ["COND_MAX", "free_add", "normal_equations", "sim_function", "solve_normal",
           "simulate"]

#: largest condition number of the equilibrated normal matrix solved as such (that of the
#: equilibrated stacked columns squared): at 1e8 the solution keeps about 8 digits, like
#: ``lstsq`` on a problem with large residuals; beyond it the stacked least squares is used
COND_MAX = 1e8

#: the C translation unit (qcar_id/fit/csrc/simpass.c, package data) without the sizes'
#: ``#define``s that precede it
_SOURCE = c_source("simpass.c")

_LIBS: dict[tuple, object] = {}


def _lib(n: int, ny: int):
    key = (n, ny)
    if key not in _LIBS:
        lib = compiled_c(f"qcar_sim_n{n}_y{ny}", f"#define QN {n}\n#define QY {ny}\n" + _SOURCE)
        if lib is not None:
            # sizes, strides and the index arrays are int64_t in C and int64 here (a C
            # ``long`` is 32 bits on Windows)
            vp, lg = ctypes.c_void_p, ctypes.c_int64
            lib.qcar_sim_run.argtypes = [lg] + [vp] * 6 + [lg, vp, vp]
            lib.qcar_sim_normal.argtypes = [lg] + [vp] * 6 + [lg, vp, lg] + [vp] * 5 + [lg, vp]
            lib.qcar_sim_free.argtypes = [lg, vp, vp, vp, vp]
            for f in (lib.qcar_sim_run, lib.qcar_sim_normal, lib.qcar_sim_free):
                f.restype = ctypes.c_int
        _LIBS[key] = lib
    return _LIBS[key]


def sim_function(n: int, ny: int):
    """The compiled loops for ``n`` states and ``ny`` channels, or ``None`` (no compiler,
    or ``QCAR_ID_NO_COMPILE`` set)."""
    return _lib(n, ny)


def _mat(a, shape) -> np.ndarray:
    a = np.ascontiguousarray(a, dtype=np.float64)
    if a.shape != shape:
        raise ValueError(f"matrix of shape {a.shape}, expected {shape}")
    return a


def _rows(a: np.ndarray, width: int) -> tuple[np.ndarray, int]:
    """``a`` (rows of ``width`` float64 numbers, contiguous within a row) and its row stride
    in numbers; a copy when it is not laid out so (C reads it by pointer)."""
    a = np.asarray(a)
    if (a.dtype != np.float64 or a.ndim != 2 or a.shape[1] != width or a.strides[1] != 8
            or a.strides[0] % 8 or a.strides[0] < 8 * width):
        a = np.ascontiguousarray(a, dtype=np.float64)
        if a.ndim != 2 or a.shape[1] != width:
            raise ValueError(f"array of shape {a.shape}, expected (N, {width})")
    return a, a.strides[0] // 8


def _matrices(Ad, B0, B1, C, D):
    n, ny = np.shape(Ad)[0], np.shape(C)[0]
    return (_mat(Ad, (n, n)), _mat(B0, (n, 4)), _mat(B1, (n, 4)), _mat(C, (ny, n)),
            _mat(D, (ny, 4)))


def simulate(lib, Ad, B0, B1, C, D, u, xi0) -> np.ndarray:
    """:func:`~qcar_id.model.discrete.simulate_discrete` by the compiled loop ``lib``
    (:func:`sim_function`): the outputs from the initial state ``xi0``.

    Parameters
    ----------
    lib : ctypes.CDLL
        From :func:`sim_function` for these sizes.
    Ad, B0, B1, C, D : ndarray
        Discrete model (:func:`~qcar_id.fit.symbolic.discretize_sx`), SI.
    u : ndarray, shape (N, 4)
        Inputs ``w`` (m), ``w_dot`` (m/s), ``F_d``, ``F_c`` (N); rows may be apart (a view).
    xi0 : ndarray, shape (n,)
        Initial state (m, m/s; filter states in the channel's unit).

    Returns
    -------
    ndarray, shape (N, ny)
        Outputs in the channels' units (m/s^2, m, N).
    """
    Ad, B0, B1, C, D = _matrices(Ad, B0, B1, C, D)
    u, su = _rows(u, 4)
    x = _mat(np.array(xi0, dtype=np.float64), (Ad.shape[0],)).copy()
    y = np.empty((u.shape[0], C.shape[0]))
    lib.qcar_sim_run(u.shape[0], *(a.ctypes.data for a in (Ad, B0, B1, C, D, u)), su,
                     x.ctypes.data, y.ctypes.data)
    return y


def normal_equations(lib, Ad, B0, B1, C, D, u, y, weight, offset, nfree=None):
    """The outputs from rest and the normal equations of the initial state and offsets.

    Parameters
    ----------
    lib : ctypes.CDLL
        From :func:`sim_function` for these sizes.
    Ad, B0, B1, C, D : ndarray
        Discrete model, SI.
    u : ndarray, shape (N, 4)
        Inputs (m, m/s, N, N).
    y : ndarray, shape (N, ny)
        Measured channels (their units).
    weight : ndarray, shape (ny,)
        Residual weight of each channel (``1 / s_c``, per channel unit).
    offset : sequence of bool, length ny
        Which channels get a constant offset (a column each, after the ``n`` states).
    nfree : int, optional
        The state columns cover the first ``nfree`` samples only (zero after); default all.

    Returns
    -------
    y0 : ndarray, shape (N, ny)
        Outputs from rest.
    G : ndarray, shape (m, m)
        ``A' W A`` (symmetric), ``m = n`` plus the offsets; ``A`` the columns
        ``C Ad^k e_i`` of the states then a constant per offset channel, ``W`` the
        squared weights.
    b : ndarray, shape (m,)
        ``A' W (y - y0)``.
    kdead : int
        Samples after which the free responses had decayed below 1e-30 of their start
        (``C``) and were dropped from the sums (``nfree`` when they did not): add the
        fitted initial state's response over these samples (:func:`free_add`).
    """
    Ad, B0, B1, C, D = _matrices(Ad, B0, B1, C, D)
    n, ny = Ad.shape[0], C.shape[0]
    u, su = _rows(u, 4)
    ym, sy = _rows(y, ny)
    if ym.shape[0] != u.shape[0]:
        raise ValueError(f"{u.shape[0]} input rows but {ym.shape[0]} output rows")
    w = _mat(weight, (ny,))
    osel = np.full(ny, -1, dtype=np.int64)
    where = np.flatnonzero(np.asarray(offset, dtype=bool))
    osel[where] = np.arange(where.size)
    m = n + ny
    N = u.shape[0]
    y0 = np.empty((N, ny))
    G = np.empty((m, m))
    b = np.empty(m)
    kdead = np.zeros(1, dtype=np.int64)
    lib.qcar_sim_normal(u.shape[0], *(a.ctypes.data for a in (Ad, B0, B1, C, D, u)), su,
                        ym.ctypes.data, sy, w.ctypes.data, osel.ctypes.data, y0.ctypes.data,
                        G.ctypes.data, b.ctypes.data, N if nfree is None else min(int(nfree), N),
                        kdead.ctypes.data)
    nm = n + where.size
    G = np.triu(G[:nm, :nm])
    return y0, G + np.triu(G, 1).T, b[:nm], int(kdead[0])


def solve_normal(G: np.ndarray, b: np.ndarray, rows: int) -> np.ndarray | None:
    """``G c = b`` with the columns equilibrated, or ``None`` when that is not as good as
    ``numpy.linalg.lstsq`` on the ``rows`` stacked rows.

    ``None`` when a column is zero, the equilibrated ``G`` has a condition number above
    :data:`COND_MAX`, or ``G`` itself one at which ``lstsq`` (``rcond = eps max(rows, m)``
    of the stacked columns' singular values) would drop a direction.
    """
    d = np.sqrt(np.diag(G))
    if not np.all(np.isfinite(G)) or not np.all(d > 0):
        return None
    Gs = G / np.outer(d, d)
    ev = np.linalg.eigvalsh(Gs)
    if not ev[0] > ev[-1] / COND_MAX:
        return None
    ev_raw = np.linalg.eigvalsh(G)  # lstsq's cut: singular values below eps * rows of the largest
    if not ev_raw[0] > 100 * (np.finfo(float).eps * max(rows, G.shape[0])) ** 2 * ev_raw[-1]:
        return None
    return np.linalg.solve(Gs, b / d) / d


def free_add(lib, Ad, C, z, y: np.ndarray, upto: int | None = None) -> None:
    """``y_k += C Ad^k z`` in place for ``k < upto`` (default all; ``y`` C-contiguous, shape
    (N, ny))."""
    Ad, C = _mat(Ad, np.shape(Ad)), _mat(C, np.shape(C))
    if not (y.dtype == np.float64 and y.flags.c_contiguous and y.shape[1] == C.shape[0]):
        raise ValueError("free_add adds to a C-contiguous float64 array of the channels")
    zz = _mat(np.array(z, dtype=np.float64), (Ad.shape[0],)).copy()
    k = y.shape[0] if upto is None else min(int(upto), y.shape[0])
    lib.qcar_sim_free(k, Ad.ctypes.data, C.ctypes.data, zz.ctypes.data, y.ctypes.data)


def fit_free(Ad, B0, B1, C, D, u, y, weight, offset, nfree=None, solve=None):
    """The model's outputs with the initial state and the ``offset`` channels' constants
    fitted by weighted least squares, from one compiled pass (:func:`normal_equations`).

    ``solve(G, b)`` solves the normal equations (default :func:`solve_normal`).

    Returns
    -------
    (ndarray, ndarray) or None
        Outputs, shape (N, ny), and the coefficients (initial state, then the offsets);
        ``None`` without the compiled loop or when ``solve`` gives ``None`` (the caller's
        numpy path then).
    """
    n = Ad.shape[0]
    lib = sim_function(n, C.shape[0])
    if lib is None:
        return None
    ym, G, b, kdead = normal_equations(lib, Ad, B0, B1, C, D, u, y, weight, offset, nfree=nfree)
    coef = solve_normal(G, b, ym.size) if solve is None else solve(G, b)
    if coef is None:
        return None
    free_add(lib, Ad, C, coef[:n], ym, kdead)
    ym[:, offset] += coef[n:]
    return ym, coef
