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

Each row of ``S`` (and each ``J`` row, ``J'J`` row, the gradient) is held as
a few vectors (GCC/clang vector extensions, as wide as the build's
instruction set: 8 doubles with AVX-512, 4 with AVX, 2 otherwise): the seven
parameters in lanes 0-6, a zero pad in lane 7, the initial-state columns from
lane 8 padded with zeros to a whole vector; ``d(Ad, B0, B1)/dV`` as one
``n x (n + 8)`` array of parameter-lane vectors multiplying ``[x; u; u_next]``;
the next state and the model's outputs as one vector over the states and
channels, ``[0; y_off] + [Ad B0 B1; C D 0] [x; u; u_next]`` column by column.
A lane is a column: no sum is split across lanes, and each column adds the
same terms in the same order as the scalar loop over columns it replaced (a
pad adds only ``+0.0``), so the numbers are those of that loop, and those of
every vector width, to the bit.  Built for this machine (``-march=native``,
the object named by the CPU's identification,
:func:`~qcar_id.fit._compile.compiled_c` with ``native=True``), else with the
portable flags; benchmarks/bench_tdpass.py times both against the scalar loop
(60 s, 1 kHz, AVX-512 Xeon: 8.8 against 32 ms with 11 columns, 6.6 against
23 ms with 7; the portable build about the scalar loop's speed).  The next
sensitivities come first in each sample: they are the chain from sample to
sample, the outputs' Jacobian and the sums are filled in beside it.
"""

from __future__ import annotations

import ctypes
import weakref

import numpy as np

from ._compile import compiled_c

__all__ = ["CHUNK", "pass_function"]

#: samples per call of the compiled loop (the phase switch is checked between calls)
CHUNK = 4096

_SOURCE = r"""
/* One pass of the time-domain output-error fit over nrow samples (qcar_id/fit/_tdpass.py).
   QN states, QY channels, QM propagated sensitivity columns (7 parameters first).
   Arguments as the caller's layout: matrices row-major; a derivative array holds entry (r, c)
   of the 7 parameters' matrices side by side, d[(r * cols + c) * 7 + j].
   Row of data: u (4), u_next (4), y (QY), weight (QY).
   acc: cost, g (QM), H (QY x QM x QM: each channel's J'J, upper triangle), sum w J (QY x QM),
   sum w e (QY), sum w^2 (QY).
   Inside, every row of sensitivities is a few vectors of VW doubles (GCC/clang vector
   extensions): lanes 0..6 the parameters, lane 7 a zero pad, lanes 8.. the initial-state
   columns (zero-padded to whole vectors). Each lane is one column and gets the same sums
   in the same order as a scalar loop over the columns would give it: no sum is split
   across lanes, and a zero pad only ever adds +0.0. */
#include <math.h>
#include <string.h>
#define NP 7
#define W (8 + 2 * QY)
#ifdef VW
#elif defined(__AVX512F__)
#define VW 8
#elif defined(__AVX__)
#define VW 4
#else
#define VW 2
#endif
#define PW 8                                  /* lanes of the parameter block */
#define NV0 (PW / VW)                         /* its vectors */
#define NV (NV0 + (QM - NP + VW - 1) / VW)    /* vectors of a row */
#define NL (NV * VW)                          /* lanes of a row */
#define NZ (QN + 8)                           /* stacked [x; u; u_next] */
#define NZY (QN + 4)                          /* stacked [x; u] */
#define NXV ((QN + QY + VW - 1) / VW)          /* vectors of the stacked [x_next; y_model] */
typedef double vd __attribute__((vector_size(VW * 8), may_alias));

/* lane of external column j */
#define LANE(j) ((j) < NP ? (j) : PW + (j) - NP)

int qcar_td_pass(long nrow, const double *Ad, const double *B0, const double *B1,
                 const double *C, const double *D, const double *dAd, const double *dB0,
                 const double *dB1, const double *dC, const double *dD, const double *yoff,
                 const double *data, double *xi_io, double *S_io, double *acc)
{
    /* d(Ad, B0, B1) / dV as one (QN x NZ) array of parameter-block vectors, the same for
       d(C, D) / dV with NZY columns */
    vd DZ[QN][NZ][NV0], DY[QY][NZY][NV0];
    vd SS[2][QN][NV], (*S)[NV] = SS[0], (*Sn)[NV] = SS[1]; /* this sample's and the next */
    vd J[QY][NV], G[NV], H[QY][NL][NV], WJ[QY][NV];
    /* XY0 + sum_l AC[l] z[l] is [x_next; y_model] (lanes: states, then channels): column l of
       [Ad B0 B1; C D 0] as vectors, started from [0; yoff] */
    vd AC[NZ][NXV], XY0[NXV], XY[NXV];
    double z[NZ], e[QY], Az[QN][NZ], Cz[QY][NZY];
    double *cost = acc, *g = acc + 1, *Ha = acc + 1 + QM, *sWJ = Ha + QY * QM * QM;
    double *sWe = sWJ + QY * QM, *sW2 = sWe + QY;
    int i, j, l, c, v;
    long k;
    memset(DZ, 0, sizeof DZ);
    memset(DY, 0, sizeof DY);
    memset(SS, 0, sizeof SS);
    memset(G, 0, sizeof G);
    memset(H, 0, sizeof H);
    memset(WJ, 0, sizeof WJ);
    memset(AC, 0, sizeof AC);
    memset(XY0, 0, sizeof XY0);
    for (i = 0; i < QN; ++i) {
        for (j = 0; j < NP; ++j) {
            for (l = 0; l < QN; ++l) ((double *)DZ[i][l])[j] = dAd[(i * QN + l) * NP + j];
            for (l = 0; l < 4; ++l) ((double *)DZ[i][QN + l])[j] = dB0[(i * 4 + l) * NP + j];
            for (l = 0; l < 4; ++l) ((double *)DZ[i][QN + 4 + l])[j] = dB1[(i * 4 + l) * NP + j];
        }
        for (l = 0; l < QN; ++l) Az[i][l] = Ad[i * QN + l];
        for (l = 0; l < 4; ++l) Az[i][QN + l] = B0[i * 4 + l];
        for (l = 0; l < 4; ++l) Az[i][QN + 4 + l] = B1[i * 4 + l];
        z[i] = xi_io[i];
        for (l = 0; l < NZ; ++l) ((double *)AC[l])[i] = Az[i][l];
        for (j = 0; j < QM; ++j) ((double *)S[i])[LANE(j)] = S_io[i * QM + j];
    }
    for (c = 0; c < QY; ++c) {
        for (j = 0; j < NP; ++j) {
            for (l = 0; l < QN; ++l) ((double *)DY[c][l])[j] = dC[(c * QN + l) * NP + j];
            for (l = 0; l < 4; ++l) ((double *)DY[c][QN + l])[j] = dD[(c * 4 + l) * NP + j];
        }
        for (l = 0; l < QN; ++l) Cz[c][l] = C[c * QN + l];
        for (l = 0; l < 4; ++l) Cz[c][QN + l] = D[c * 4 + l];
        for (l = 0; l < NZY; ++l) ((double *)AC[l])[QN + c] = Cz[c][l];
        ((double *)XY0)[QN + c] = yoff[c];
        for (j = 0; j < QM; ++j) {
            ((double *)G)[LANE(j)] = g[j];
            ((double *)WJ[c])[LANE(j)] = sWJ[c * QM + j];
            for (l = j; l < QM; ++l)
                ((double *)H[c][LANE(j)])[LANE(l)] = Ha[(c * QM + j) * QM + l];
        }
    }
    for (k = 0; k < nrow; ++k) {
        const double *u = data + k * W, *u1 = u + 4, *y = u + 8, *wt = u + 8 + QY;
        for (l = 0; l < 4; ++l) z[QN + l] = u[l];
        for (l = 0; l < 4; ++l) z[QN + 4 + l] = u1[l];
        /* the model's state and outputs: each lane the scalar sum in its order (the output
           lanes' u_next terms are +0.0) */
        for (v = 0; v < NXV; ++v) {
            vd a = XY0[v];
            for (l = 0; l < NZ; ++l) a += AC[l][v] * z[l];
            XY[v] = a;
        }
        /* the next sensitivities first: the chain from sample to sample */
        for (i = 0; i < QN; ++i) {
            for (v = 0; v < NV; ++v) {
                vd a = {0};
                for (l = 0; l < QN; ++l) a += Az[i][l] * S[l][v];
                if (v < NV0)
                    for (l = 0; l < NZ; ++l) a += DZ[i][l][v] * z[l];
                Sn[i][v] = a;
            }
        }
        for (c = 0; c < QY; ++c) {
            e[c] = wt[c] * (((const double *)XY)[QN + c] - y[c]);
            for (v = 0; v < NV; ++v) {
                vd a = {0};
                for (i = 0; i < QN; ++i) a += Cz[c][i] * S[i][v];
                if (v < NV0)
                    for (l = 0; l < NZY; ++l) a += DY[c][l][v] * z[l];
                J[c][v] = a * wt[c];
            }
        }
        for (c = 0; c < QY; ++c) {
            cost[0] += e[c] * e[c];
            sWe[c] += wt[c] * e[c];
            sW2[c] += wt[c] * wt[c];
            for (v = 0; v < NV; ++v) WJ[c][v] += wt[c] * J[c][v];
        }
        for (v = 0; v < NV; ++v) {
            vd s = {0};
            for (c = 0; c < QY; ++c) s += J[c][v] * e[c];
            G[v] += s;
        }
        /* each channel's J'J: the row of column j from the vector holding lane j on (the
           lanes left of the diagonal in that vector are summed too, never read) */
        for (c = 0; c < QY; ++c)
            for (j = 0; j < QM; ++j) {
                const double a = ((const double *)J[c])[LANE(j)];
                for (v = LANE(j) / VW; v < NV; ++v) H[c][LANE(j)][v] += a * J[c][v];
            }
        for (i = 0; i < QN; ++i) z[i] = ((const double *)XY)[i];
        { vd (*t)[NV] = S; S = Sn; Sn = t; } /* swapped, not copied */
        /* decaying initial-state columns: flushed to zero before they turn subnormal, where
           floating-point arithmetic is ~100 times slower */
        if (QM > NP && (k & 63) == 63)
            for (i = 0; i < QN; ++i)
                for (j = PW; j < NL; ++j)
                    if (fabs(((double *)S[i])[j]) < 1e-200) ((double *)S[i])[j] = 0.0;
    }
    for (i = 0; i < QN; ++i) {
        xi_io[i] = z[i];
        for (j = 0; j < QM; ++j) S_io[i * QM + j] = ((double *)S[i])[LANE(j)];
    }
    for (c = 0; c < QY; ++c)
        for (j = 0; j < QM; ++j) {
            if (c == 0) g[j] = ((double *)G)[LANE(j)];
            sWJ[c * QM + j] = ((double *)WJ[c])[LANE(j)];
            for (l = j; l < QM; ++l)
                Ha[(c * QM + j) * QM + l] = ((double *)H[c][LANE(j)])[LANE(l)];
        }
    return 0;
}
"""

_FUNCS: dict[tuple, object] = {}


def _wrap(lib):
    """The Python callable of the loop in the shared object ``lib`` (checks its arrays)."""
    cf = lib.qcar_td_pass
    cf.restype = ctypes.c_int
    cf.argtypes = [ctypes.c_long] + [ctypes.c_void_p] * 15

    # the previous call's arrays (weakly: a record's data is not kept alive) and addresses:
    # a pass over a record calls this once per chunk with the same matrices, and numpy's
    # ``a.ctypes.data`` costs 2 us an array (16 of them, 15 chunks at 60 s, 1 kHz)
    last_refs: list = []
    last_ptrs: list = []

    def fn(nrow, *arrays, _cf=cf, _lib=lib):
        ptrs = []
        for i, a in enumerate(arrays):  # a wrong array here would be read out of bounds by C
            if a.dtype != np.float64 or not a.flags.c_contiguous:
                raise ValueError("qcar_td_pass takes C-contiguous float64 arrays")
            if i < len(last_refs) and last_refs[i]() is a and last_ptrs[i][1] == a.shape:
                ptrs.append(last_ptrs[i][0])  # the same array, not resized since
            else:
                ptrs.append(a.ctypes.data)
                if i < len(last_refs):
                    last_refs[i], last_ptrs[i] = weakref.ref(a), (ptrs[i], a.shape)
                else:
                    last_refs.append(weakref.ref(a))
                    last_ptrs.append((ptrs[i], a.shape))
        if _cf(nrow, *ptrs) != 0:
            raise RuntimeError("qcar_td_pass failed")

    return fn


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
    lib = compiled_c(f"qcar_td_pass_n{n}_y{ny}_m{m}", src, native=True)
    fn = None if lib is None else _wrap(lib)
    _FUNCS[key] = fn
    return fn
