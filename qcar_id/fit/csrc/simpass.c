/* The fitted model over a record (qcar_id/fit/_simpass.py): QN states, QY channels.
   xi+ = Ad xi + B0 u_k + B1 u_k+1 (u_N = u_N-1), y = C xi + D u_k; matrices row-major,
   u and y rows su and sy doubles apart (views of wider tables). */
#include <math.h>
#include <stdint.h>
#define NI 4
#define QM (QN + QY)
#define BLOCK 1024

static void step(const double *Ad, const double *B0, const double *B1, const double *uk,
                 const double *u1, double *x)
{
    double xn[QN];
    int i, l;
    for (i = 0; i < QN; ++i) {
        double s = 0.0;
        for (l = 0; l < QN; ++l) s += Ad[i * QN + l] * x[l];
        for (l = 0; l < NI; ++l) s += B0[i * NI + l] * uk[l];
        for (l = 0; l < NI; ++l) s += B1[i * NI + l] * u1[l];
        xn[i] = s;
    }
    for (i = 0; i < QN; ++i) x[i] = xn[i];
}

static void output(const double *C, const double *D, const double *x, const double *uk,
                   double *yk)
{
    int c, i, l;
    for (c = 0; c < QY; ++c) {
        double s = 0.0;
        for (i = 0; i < QN; ++i) s += C[c * QN + i] * x[i];
        for (l = 0; l < NI; ++l) s += D[c * NI + l] * uk[l];
        yk[c] = s;
    }
}

/* the outputs from state x_io (updated to the state after the last sample) */
int qcar_sim_run(int64_t N, const double *Ad, const double *B0, const double *B1, const double *C,
                 const double *D, const double *u, int64_t su, double *x_io, double *y)
{
    double x[QN];
    int64_t k;
    int i;
    for (i = 0; i < QN; ++i) x[i] = x_io[i];
    for (k = 0; k < N; ++k) {
        const double *uk = u + k * su, *u1 = k + 1 < N ? uk + su : uk;
        output(C, D, x, uk, y + k * QY);
        step(Ad, B0, B1, uk, u1, x);
    }
    for (i = 0; i < QN; ++i) x_io[i] = x[i];
    return 0;
}

/* y0: the outputs from rest; G (QM x QM, upper triangle), b: the normal equations of the
   weighted least squares of ym - y0 on the columns C Ad^k e_i (i < QN) and a constant for
   each channel c with osel[c] >= 0 (column QN + osel[c]), weight w[c]^2; only the first
   nm = QN + (offset columns) rows and columns are used.  The sums of each block of BLOCK
   samples are added to the totals block by block (the rounding of N terms grows as
   N / BLOCK + BLOCK instead of N).  The free-response columns cover the first nfree samples;
   kdead: the samples after which they were dropped (nfree, or fewer where they had decayed
   below 1e-30 of their start). */
int qcar_sim_normal(int64_t N, const double *Ad, const double *B0, const double *B1,
                    const double *C, const double *D, const double *u, int64_t su,
                    const double *ym, int64_t sy, const double *w, const int64_t *osel, double *y0,
                    double *G, double *b, int64_t nfree, int64_t *kdead)
{
    /* P = C Ad^k: row c holds channel c's free responses to the n unit initial states */
    double x[QN], P[QY * QN], Pn[QY * QN], Gb[QM * QM], bb[QM], thr[QY];
    int i, j, l, c, live = 1;
    int64_t k, k0;
    for (i = 0; i < QN; ++i) x[i] = 0.0;
    for (i = 0; i < QY * QN; ++i) P[i] = C[i];
    for (c = 0; c < QY; ++c) {
        thr[c] = 0.0;
        for (j = 0; j < QN; ++j)
            if (fabs(C[c * QN + j]) > thr[c]) thr[c] = fabs(C[c * QN + j]);
        thr[c] *= 1e-30;
    }
    *kdead = N;
    for (i = 0; i < QM * QM; ++i) G[i] = 0.0;
    for (i = 0; i < QM; ++i) b[i] = 0.0;
    for (k0 = 0; k0 < N; k0 += BLOCK) {
        int64_t k1 = k0 + BLOCK < N ? k0 + BLOCK : N;
        for (i = 0; i < QM * QM; ++i) Gb[i] = 0.0;
        for (i = 0; i < QM; ++i) bb[i] = 0.0;
        for (k = k0; k < k1; ++k) {
            const double *uk = u + k * su, *u1 = k + 1 < N ? uk + su : uk, *yk = ym + k * sy;
            double *y0k = y0 + k * QY;
            if (live && k == nfree) {  /* the free responses count over the first nfree only */
                live = 0;
                *kdead = k;
            }
            output(C, D, x, uk, y0k);
            for (c = 0; c < QY; ++c) {
                double r = yk[c] - y0k[c], w2 = w[c] * w[c];
                const double *a = P + c * QN;
                int64_t o = osel[c];
                if (live)
                    for (j = 0; j < QN; ++j) {
                        double p = w2 * a[j];
                        bb[j] += p * r;
                        for (l = j; l < QN; ++l) Gb[j * QM + l] += p * a[l];
                        if (o >= 0) Gb[j * QM + QN + o] += p;
                    }
                if (o >= 0) {
                    Gb[(QN + o) * QM + QN + o] += w2;
                    bb[QN + o] += w2 * r;
                }
            }
            step(Ad, B0, B1, uk, u1, x);
            if (live) {
                for (c = 0; c < QY; ++c)
                    for (j = 0; j < QN; ++j) {
                        double s = 0.0;
                        for (l = 0; l < QN; ++l) s += P[c * QN + l] * Ad[l * QN + j];
                        Pn[c * QN + j] = s;
                    }
                for (i = 0; i < QY * QN; ++i) P[i] = Pn[i];
                /* the free responses decayed below 1e-30 of their start: their further terms
                   lie 30 orders of magnitude (in G 60) below the sums; no longer propagated,
                   and the fitted initial state's response is added up to here */
                if ((k & 63) == 63) {
                    live = 0;
                    for (c = 0; c < QY; ++c)
                        for (j = 0; j < QN; ++j)
                            if (fabs(P[c * QN + j]) >= thr[c]) live = 1;
                    if (!live) *kdead = k + 1;
                }
            }
        }
        for (i = 0; i < QM * QM; ++i) G[i] += Gb[i];
        for (i = 0; i < QM; ++i) b[i] += bb[i];
    }
    return 0;
}

/* y_k += C Ad^k z (z updated to Ad^N z): the free response of the fitted initial state */
int qcar_sim_free(int64_t N, const double *Ad, const double *C, double *z_io, double *y)
{
    double z[QN], zn[QN];
    int i, l, c, live = 1;
    int64_t k;
    for (i = 0; i < QN; ++i) z[i] = z_io[i];
    for (k = 0; k < N && live; ++k) {
        for (c = 0; c < QY; ++c) {
            double s = 0.0;
            for (i = 0; i < QN; ++i) s += C[c * QN + i] * z[i];
            y[k * QY + c] += s;
        }
        for (i = 0; i < QN; ++i) {
            double s = 0.0;
            for (l = 0; l < QN; ++l) s += Ad[i * QN + l] * z[l];
            zn[i] = s;
        }
        for (i = 0; i < QN; ++i) z[i] = zn[i];
        if ((k & 63) == 63) {
            live = 0;
            for (i = 0; i < QN; ++i) {
                if (fabs(z[i]) < 1e-200) z[i] = 0.0;
                else live = 1;
            }
        }
    }
    for (i = 0; i < QN; ++i) z_io[i] = z[i];
    return 0;
}
