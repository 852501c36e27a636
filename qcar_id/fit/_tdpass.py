"""The time-domain fit's pass over a record as a small compiled C loop.

The CasADi chunk function (:func:`~qcar_id.fit.timedomain._step_function`) runs
every block of samples through a fold whose accumulator carries the model's
matrices and their seven z-derivatives (536 numbers with two channels), read
and written back every block: measured at 1 kHz, 60 s, about 1.8 us per block on
top of 1.6 us per sample.  Here the same recursion is a C loop over the rows of
the record with the matrices as constant arguments, compiled once per size
(``n`` states, ``ny`` channels, ``m`` propagated sensitivity columns, fixed at
compile time so the loops unroll) with the system compiler, cached like the
CasADi objects (:func:`~qcar_id.fit._compile.compiled_c`).

Per sample it propagates the state ``xi`` and ``S = d xi / d V`` for the seven
parameters and, while they matter, the ``n`` initial-state columns
(``Ad^k diag(scale)``: no forcing); the offsets' columns are constant selectors,
so their parts of ``J'e`` and ``J'J`` are closed-form in three per-channel sums
(``sum w e``, ``sum w J``, ``sum w^2``) instead of dense columns.  ``J'J`` is
summed per channel (no more flops than one sum: the products are the same), so
the covariance's ``J' diag(sigma2_c) J`` comes from the solver's last
evaluation instead of one more pass over the record.  The caller
(:meth:`~qcar_id.fit.timedomain._PassKernel.evaluate`) drives it over chunks
of :data:`CHUNK` samples and drops the initial-state columns once they have
decayed below ``1e-20`` of their start (their further terms are then 20 orders
of magnitude below the sums they would add to), switching to the 7-column loop.
Same sums as the CasADi fold, in another order: the results agree to rounding.
No ``-ffast-math`` (no reassociation, no FMA contraction): the order of every
sum is the one written here.
"""

from __future__ import annotations

import ctypes

import numpy as np

from ._compile import compiled_c

__all__ = ["CHUNK", "pass_function"]

#: samples per call of the compiled loop (the phase switch is checked between calls)
CHUNK = 4096

_SOURCE = r"""
/* One pass of the time-domain output-error fit over nrow samples (qcar_id/fit/_tdpass.py).
   QN states, QY channels, QM propagated sensitivity columns (7 parameters first).
   Matrices row-major; a derivative array holds entry (r, c) of the 7 parameters' matrices
   side by side: d[(r * cols + c) * 7 + j], so the loops over the columns j run innermost
   (independent chains the compiler can interleave and vectorise; each sum still adds its
   terms in the order written).
   Row of data: u (4), u_next (4), y (QY), weight (QY).
   acc: cost, g (QM), H (QY x QM x QM: each channel's J'J, upper triangle), sum w J (QY x QM),
   sum w e (QY), sum w^2 (QY). */
#include <math.h>
#define NP 7
#define W (8 + 2 * QY)

int qcar_td_pass(long nrow, const double *Ad, const double *B0, const double *B1,
                 const double *C, const double *D, const double *dAd, const double *dB0,
                 const double *dB1, const double *dC, const double *dD, const double *yoff,
                 const double *data, double *xi_io, double *S_io, double *acc)
{
    double x[QN], S[QN * QM], xn[QN], Sn[QN * QM], e[QY], J[QY * QM];
    double *cost = acc, *g = acc + 1, *H = acc + 1 + QM, *sWJ = H + QY * QM * QM;
    double *sWe = sWJ + QY * QM, *sW2 = sWe + QY;
    int i, j, l, c;
    long k;
    for (i = 0; i < QN; ++i) x[i] = xi_io[i];
    for (i = 0; i < QN * QM; ++i) S[i] = S_io[i];
    for (k = 0; k < nrow; ++k) {
        const double *u = data + k * W, *u1 = u + 4, *y = u + 8, *wt = u + 8 + QY;
        for (c = 0; c < QY; ++c) {
            double s = yoff[c], *Jc = J + c * QM;
            for (i = 0; i < QN; ++i) s += C[c * QN + i] * x[i];
            for (l = 0; l < 4; ++l) s += D[c * 4 + l] * u[l];
            e[c] = wt[c] * (s - y[c]);
            for (j = 0; j < QM; ++j) Jc[j] = 0.0;
            for (i = 0; i < QN; ++i)
                for (j = 0; j < QM; ++j) Jc[j] += C[c * QN + i] * S[i * QM + j];
            for (i = 0; i < QN; ++i)
                for (j = 0; j < NP; ++j) Jc[j] += dC[(c * QN + i) * NP + j] * x[i];
            for (l = 0; l < 4; ++l)
                for (j = 0; j < NP; ++j) Jc[j] += dD[(c * 4 + l) * NP + j] * u[l];
            for (j = 0; j < QM; ++j) Jc[j] *= wt[c];
        }
        for (c = 0; c < QY; ++c) {
            cost[0] += e[c] * e[c];
            sWe[c] += wt[c] * e[c];
            sW2[c] += wt[c] * wt[c];
            for (j = 0; j < QM; ++j) sWJ[c * QM + j] += wt[c] * J[c * QM + j];
        }
        for (j = 0; j < QM; ++j) {
            double s = 0.0;
            for (c = 0; c < QY; ++c) s += J[c * QM + j] * e[c];
            g[j] += s;
        }
        for (c = 0; c < QY; ++c) {
            const double *Jc = J + c * QM;
            double *Hc = H + c * QM * QM;
            for (j = 0; j < QM; ++j)
                for (l = j; l < QM; ++l) Hc[j * QM + l] += Jc[j] * Jc[l];
        }
        for (i = 0; i < QN; ++i) {
            double *Si = Sn + i * QM, s = 0.0;
            for (j = 0; j < QM; ++j) Si[j] = 0.0;
            for (l = 0; l < QN; ++l)
                for (j = 0; j < QM; ++j) Si[j] += Ad[i * QN + l] * S[l * QM + j];
            for (l = 0; l < QN; ++l)
                for (j = 0; j < NP; ++j) Si[j] += dAd[(i * QN + l) * NP + j] * x[l];
            for (l = 0; l < 4; ++l)
                for (j = 0; j < NP; ++j) Si[j] += dB0[(i * 4 + l) * NP + j] * u[l];
            for (l = 0; l < 4; ++l)
                for (j = 0; j < NP; ++j) Si[j] += dB1[(i * 4 + l) * NP + j] * u1[l];
            for (l = 0; l < QN; ++l) s += Ad[i * QN + l] * x[l];
            for (l = 0; l < 4; ++l) s += B0[i * 4 + l] * u[l];
            for (l = 0; l < 4; ++l) s += B1[i * 4 + l] * u1[l];
            xn[i] = s;
        }
        for (i = 0; i < QN; ++i) x[i] = xn[i];
        for (i = 0; i < QN * QM; ++i) S[i] = Sn[i];
        /* decaying initial-state columns: flushed to zero before they turn subnormal, where
           floating-point arithmetic is ~100 times slower */
        if (QM > NP && (k & 63) == 63)
            for (i = 0; i < QN; ++i)
                for (j = NP; j < QM; ++j)
                    if (fabs(S[i * QM + j]) < 1e-200) S[i * QM + j] = 0.0;
    }
    for (i = 0; i < QN; ++i) xi_io[i] = x[i];
    for (i = 0; i < QN * QM; ++i) S_io[i] = S[i];
    return 0;
}
"""

_FUNCS: dict[tuple, object] = {}


def acc_size(ny: int, m: int) -> int:
    """Length of the accumulator of the ``m``-column loop."""
    return 1 + m + ny * m * m + ny * m + 2 * ny


def pass_function(n: int, ny: int, m: int):
    """The compiled loop for ``n`` states, ``ny`` channels, ``m`` columns, or ``None``.

    ``None`` without a working C compiler (or with ``QCAR_ID_NO_COMPILE``): the
    caller then uses the CasADi chunk function.

    Returns
    -------
    callable or None
        ``f(nrow, Ad, B0, B1, C, D, dAd, dB0, dB1, dC, dD, yoff, rows, xi, S, acc)``
        on C-contiguous float64 arrays; ``xi``, ``S`` and ``acc`` are updated in place.
    """
    key = (n, ny, m)
    if key in _FUNCS:
        return _FUNCS[key]
    src = f"#define QN {n}\n#define QY {ny}\n#define QM {m}\n" + _SOURCE
    lib = compiled_c(f"qcar_td_pass_n{n}_y{ny}_m{m}", src)
    fn = None
    if lib is not None:
        cf = lib.qcar_td_pass
        cf.restype = ctypes.c_int
        cf.argtypes = [ctypes.c_long] + [ctypes.c_void_p] * 15

        def fn(nrow, *arrays, _cf=cf, _lib=lib):
            for a in arrays:  # a wrong array here would be read out of bounds by C
                if a.dtype != np.float64 or not a.flags.c_contiguous:
                    raise ValueError("qcar_td_pass takes C-contiguous float64 arrays")
            if _cf(nrow, *(a.ctypes.data for a in arrays)) != 0:
                raise RuntimeError("qcar_td_pass failed")

    _FUNCS[key] = fn
    return fn
