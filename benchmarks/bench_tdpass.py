"""Microbenchmark of the time-domain fit's compiled pass (qcar_id/fit/_tdpass.py).

Run from the repository root::

    python benchmarks/bench_tdpass.py [--duration 60] [--fs 1000] [--repeat 5]

One pass of the C loop over a simulated record (60 s at 1 kHz by default,
channels ``a_s, a_u``) at the model's matrices near the thesis parameters:
with all 11 columns (7 parameters and the 4 initial-state columns, which is
how every evaluation starts) and with the 7 parameter columns alone (after the
initial-state columns have decayed).  Prints ms per pass (best of
``--repeat``, CPU time of this process) of

* the loop :func:`qcar_id.fit._tdpass.pass_function` builds on this machine
  (``-march=native`` where it compiles, else the portable flags),
* the same source with the portable flags (what a machine without native
  flags runs),
* the scalar loop it replaced (main at e781c46, kept below for comparison,
  its flags ``-O2 -funroll-loops -ffp-contract=off``),

the ratio of each to the scalar loop, and the largest difference of their
outputs (the loops add the same terms in the same order: 0 expected).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from qcar_id.fit import _compile, _tdpass  # noqa: E402
from qcar_id.fit import timedomain as td_mod  # noqa: E402
from qcar_id.fit.inputs import prepare_inputs  # noqa: E402
from qcar_id.fit.options import FitOptions  # noqa: E402
from qcar_id.params import QuarterCarParams  # noqa: E402
from qcar_id.simulate import RandomSettings, SensorSettings, random_record  # noqa: E402

# the scalar loop of main e781c46 (qcar_id/fit/_tdpass.py before the vector layout)
_SCALAR = r"""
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
#include <stdint.h>
#define NP 7
#define W (8 + 2 * QY)

int qcar_td_pass(int64_t nrow, const double *Ad, const double *B0, const double *B1,
                 const double *C, const double *D, const double *dAd, const double *dB0,
                 const double *dB1, const double *dC, const double *dD, const double *yoff,
                 const double *data, double *xi_io, double *S_io, double *acc)
{
    double x[QN], S[QN * QM], xn[QN], Sn[QN * QM], e[QY], J[QY * QM];
    double *cost = acc, *g = acc + 1, *H = acc + 1 + QM, *sWJ = H + QY * QM * QM;
    double *sWe = sWJ + QY * QM, *sW2 = sWe + QY;
    int i, j, l, c;
    int64_t k;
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


def _wrap(lib):
    import ctypes

    cf = lib.qcar_td_pass
    cf.restype = ctypes.c_int
    cf.argtypes = [ctypes.c_int64] + [ctypes.c_void_p] * 15
    return lambda nrow, *a: cf(nrow, *(x.ctypes.data for x in a))


def _loops(n, ny, m):
    head = f"#define QN {n}\n#define QY {ny}\n#define QM {m}\n"
    native = _tdpass.pass_function(n, ny, m)
    portable = _compile.compiled_c(f"bench_td_portable_n{n}_y{ny}_m{m}", head + _tdpass._SOURCE)
    scalar = _compile.compiled_c(f"bench_td_scalar_n{n}_y{ny}_m{m}", head + _SCALAR)
    return {"this machine": native, "portable": _wrap(portable), "scalar (e781c46)": _wrap(scalar)}


def _cpu():
    return time.process_time()


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--fs", type=float, default=1000.0)
    ap.add_argument("--repeat", type=int, default=5)
    a = ap.parse_args(argv)
    p = QuarterCarParams.preset("thesis")
    rec = random_record(p, RandomSettings(duration_s=a.duration, fs=a.fs, fd_rms=50.0, seed=3),
                        SensorSettings(noise=0.01))
    opt = FitOptions()
    u, y, scale, ac, _ = prepare_inputs(rec, opt)
    td = td_mod.TimeDomainRecord(u, y, scale, np.ones(rec.n, bool), rec.sample_rate_hz,
                                 opt.hold, opt.channels, ac, ())
    n, ny, nv = td.n, td.ny, td.nv
    pref = opt.initial_params().as_array()
    V = np.zeros(nv)
    V[:7] = 0.05
    V[7:7 + n] = 0.3
    m_, dm_, *_ = td._mats(V[:7], pref)
    mats, dmats = td_mod._split_matrices(np.asarray(m_).ravel(), np.asarray(dm_), n, ny)
    seg = td.packed
    rows = np.ascontiguousarray(seg[n + ny * nv:].reshape(-1, 8 + 2 * ny))
    N = rows.shape[0]
    args = (*mats, *dmats, np.zeros(ny))
    xs = seg[:n]
    print(f"{N} samples, n={n}, ny={ny}; ms per pass (CPU, best of {a.repeat}, the loops in turn); "
          f"native flags {'used' if _compile._machine() else 'not available'}")
    for m in (7 + n, 7):
        loops = _loops(n, ny, m)
        res, ts = {}, {name: [] for name in loops}
        for _ in range(a.repeat):  # the loops in turn: a load on the machine hits each alike
            for name, fn in loops.items():
                xi = np.ascontiguousarray(xs * V[7:7 + n])
                S = np.zeros((n, m))
                if m > 7:
                    S[:, 7:] = np.diag(xs)
                acc = np.zeros(_tdpass.acc_size(ny, m))
                t0 = _cpu()
                fn(N, *args, rows, xi, S, acc)
                ts[name].append(_cpu() - t0)
                res[name] = np.concatenate([xi, S.ravel(), acc])
        best = {name: min(t) for name, t in ts.items()}
        ref = res["scalar (e781c46)"]
        for name in loops:
            d = np.abs(res[name] - ref).max() / np.abs(ref).max()
            print(f"  m={m:2d}  {name:17s} {1e3 * best[name]:7.2f} ms   "
                  f"{best['scalar (e781c46)'] / best[name]:5.2f}x   max rel diff {d:.1e}")


if __name__ == "__main__":
    main()
