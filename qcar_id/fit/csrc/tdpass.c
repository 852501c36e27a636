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
#include "vec.h"
#define W (8 + 2 * QY)
#define NV (NV0 + (QM - NP + VW - 1) / VW)    /* vectors of a row */
#define NL (NV * VW)                          /* lanes of a row */
#define NZ (QN + 8)                           /* stacked [x; u; u_next] */
#define NZY (QN + 4)                          /* stacked [x; u] */
#define NXV ((QN + QY + VW - 1) / VW)          /* vectors of the stacked [x_next; y_model] */

int qcar_td_pass(int64_t nrow, const double *Ad, const double *B0, const double *B1,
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
    int64_t k;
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
