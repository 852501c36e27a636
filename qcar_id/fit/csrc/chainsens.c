/* Forward sensitivities of a discrete linear model (qcar_id/fit/tdchain.py reads this file).
   xi+ = Ad xi + B0 u_k + B1 u_k+1 (u_N = u_N-1), y = C xi + D u_k; S = d xi / dV with
   m columns, the first np driven by the z-derivatives of the matrices. Row-major:
   Ad (n n), B0 B1 (n 4), C (ny n), D (ny 4), dAd (np n n), dB0 dB1 (np n 4),
   dC (np ny n), dD (np ny 4), u (N 4), S0 (n m); out Y (N ny), SY (N ny m);
   work: 2 n + 2 n m doubles. The sizes QN, QY, QM, QP are defined before this text (one
   object per size: the loops unroll). */
#include <stdint.h>
#include <string.h>

#define n ((int64_t)QN)
#define ny ((int64_t)QY)
#define m ((int64_t)QM)
#define np_ ((int64_t)QP)

int qcar_chain_sens(int64_t N,
                    const double *Ad, const double *B0, const double *B1,
                    const double *C, const double *D,
                    const double *dAd, const double *dB0, const double *dB1,
                    const double *dC, const double *dD,
                    const double *u, const double *xi0, const double *S0,
                    double *Y, double *SY, double *work)
{
    double *xi = work, *xn = work + n, *S = work + 2 * n, *Sn = work + 2 * n + n * m;
    int64_t k, i, j, l, c;
    memcpy(xi, xi0, (size_t)n * sizeof(double));
    memcpy(S, S0, (size_t)(n * m) * sizeof(double));
    for (k = 0; k < N; ++k) {
        const double *uk = u + 4 * k;
        const double *u1 = (k + 1 < N) ? u + 4 * (k + 1) : uk;
        double *yk = Y + ny * k, *sk = SY + ny * m * k;
        for (i = 0; i < ny; ++i) {
            double s = 0.0;
            for (l = 0; l < n; ++l) s += C[i * n + l] * xi[l];
            for (c = 0; c < 4; ++c) s += D[i * 4 + c] * uk[c];
            yk[i] = s;
            for (j = 0; j < m; ++j) {
                double t = 0.0;
                for (l = 0; l < n; ++l) t += C[i * n + l] * S[l * m + j];
                if (j < np_) {
                    const double *dc = dC + (j * ny + i) * n, *dd = dD + (j * ny + i) * 4;
                    for (l = 0; l < n; ++l) t += dc[l] * xi[l];
                    for (c = 0; c < 4; ++c) t += dd[c] * uk[c];
                }
                sk[i * m + j] = t;
            }
        }
        for (l = 0; l < n; ++l) {
            double s = 0.0;
            for (i = 0; i < n; ++i) s += Ad[l * n + i] * xi[i];
            for (c = 0; c < 4; ++c) s += B0[l * 4 + c] * uk[c] + B1[l * 4 + c] * u1[c];
            xn[l] = s;
            for (j = 0; j < m; ++j) {
                double t = 0.0;
                for (i = 0; i < n; ++i) t += Ad[l * n + i] * S[i * m + j];
                if (j < np_) {
                    const double *da = dAd + (j * n + l) * n;
                    const double *d0 = dB0 + (j * n + l) * 4, *d1 = dB1 + (j * n + l) * 4;
                    for (i = 0; i < n; ++i) t += da[i] * xi[i];
                    for (c = 0; c < 4; ++c) t += d0[c] * uk[c] + d1[c] * u1[c];
                }
                Sn[l * m + j] = t;
            }
        }
        memcpy(xi, xn, (size_t)n * sizeof(double));
        memcpy(S, Sn, (size_t)(n * m) * sizeof(double));
    }
    return 0;
}
