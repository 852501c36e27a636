/* The scalar loop of qcar_id/fit/_fdpass.py at 2f3e631 (before the lane vectors), kept as the
   reference the vector loop is compared with to the bit (tests/test_fit_fdpass.py) and timed
   against (benchmarks/bench_fdpass.py); compiled with the header of _fdpass._header and the
   KIND table of channel codes the tests add (a_s 0, a_u 1, x_s 2, x_u 3, F_t 4). */
/* Frequency-domain output error over K DFT bins (qcar_id/fit/_fdpass.py).
   QY channels of kinds KIND (a_s, a_u, x_s, x_u, F_t), NCF[c] complex transient
   coefficients each; NV = 7 + 2 sum NCF variables.  Row of the bin table (ND numbers):
   omega, sigma, W, Wdot, F_d, F_c (re, im), per channel Y (re, im), H (re, im),
   1/omega_c, weight.  acc: cost, g (NV), H (NV x NV, upper triangle, row-major).
   res: per bin and channel, re and im. */
#include <stdint.h>
#define NP 7
#define ND (10 + 6 * QY)

typedef struct { double re, im; } cx;
static inline cx mk(double re, double im) { cx z; z.re = re; z.im = im; return z; }
static inline cx add(cx a, cx b) { return mk(a.re + b.re, a.im + b.im); }
static inline cx sub(cx a, cx b) { return mk(a.re - b.re, a.im - b.im); }
static inline cx mul(cx a, cx b) { return mk(a.re * b.re - a.im * b.im, a.re * b.im + a.im * b.re); }
static inline cx scl(cx a, double t) { return mk(a.re * t, a.im * t); }
static inline cx dvd(cx a, cx b) {
    double d = b.re * b.re + b.im * b.im;
    return mk((a.re * b.re + a.im * b.im) / d, (a.im * b.re - a.re * b.im) / d);
}

int qcar_fd_pass(int64_t K, const double *V, const double *pref, const double *table,
                 double *acc, double *res)
{
    double th[NP];
    /* per channel, over its own columns (the parameters, then its transient coefficients):
       g and the upper triangle of J'J, contiguous rows the inner loop runs along; added
       into acc after the last bin */
    double gl[QY][MM], Hl[QY][MM * MM], Sl[QY][2 * NCMAX + 1];
    double *cost = acc, *g = acc + 1, *H = acc + 1 + NV;
    int p, c, a, b, m, q0[QY];
    int64_t k;
    for (c = 0; c < QY; ++c) {
        for (a = 0; a < MM; ++a) gl[c][a] = 0.0;
        for (a = 0; a < MM * MM; ++a) Hl[c][a] = 0.0;
        for (a = 0; a < 2 * NCMAX + 1; ++a) Sl[c][a] = 0.0;
        q0[c] = c == 0 ? NP : q0[c - 1] + 2 * NCF[c - 1];
    }
    for (p = 0; p < NP; ++p) th[p] = pref[p] * exp(V[p]);
    const double ms = th[0], mu = th[1], ks = th[2], ku = th[3], bs = th[4], bu = th[5],
                 bsf = th[6];
    for (k = 0; k < K; ++k) {
        const double *d = table + k * ND;
        const double om = d[0], sig = d[1];
        const cx s = mk(0.0, om), s2 = mul(s, s);
        const cx W = mk(d[2], d[3]), Wd = mk(d[4], d[5]), Fd = mk(d[6], d[7]), Fc = mk(d[8], d[9]);
        const cx Zs = mk(ks, bs * om), Zu = mk(ku, bu * om);
        const cx Ds = add(add(scl(s2, ms), scl(s, bsf)), Zs);
        const cx Du = add(scl(s2, mu), Zu);
        const cx DuZs = add(Du, Zs);
        const cx Delta = sub(mul(Ds, DuZs), mul(Zs, Zs));
        const cx Q = add(scl(W, ku), scl(Wd, bu));
        /* one division per bin for 1/Delta (and one per channel for 1/(den L)): the
           quotients below are products with it */
        const cx iDelta = dvd(mk(1.0, 0.0), Delta);
        const cx xs = mul(add(add(mul(Zs, Q), mul(DuZs, Fd)), mul(Du, Fc)), iDelta);
        const cx xu = mul(add(add(mul(Ds, Q), mul(Zs, Fd)), mul(sub(Zs, Ds), Fc)), iDelta);
        const cx den = scl(Delta, 1.0 / (ks * ku)), iden = scl(iDelta, ks * ku);
        /* derivatives with respect to z_p: dX = theta_p dX/dtheta_p */
        cx dxs[NP], dxu[NP], dQ[NP], dZu[NP], dden[NP];
        for (p = 0; p < NP; ++p) {
            cx dDs = mk(0, 0), dDu = mk(0, 0), dZs = mk(0, 0), dZ = mk(0, 0), dq = mk(0, 0);
            switch (p) {
            case 0: dDs = s2; break;
            case 1: dDu = s2; break;
            case 2: dZs = mk(1, 0); dDs = mk(1, 0); break;
            case 3: dZ = mk(1, 0); dDu = mk(1, 0); dq = W; break;
            case 4: dZs = s; dDs = s; break;
            case 5: dZ = s; dDu = s; dq = Wd; break;
            default: dDs = s; break;
            }
            const double t = th[p];
            const cx dDelta = sub(add(mul(dDs, DuZs), mul(Ds, add(dDu, dZs))), scl(mul(Zs, dZs), 2.0));
            const cx dNs = add(add(add(mul(dZs, Q), mul(Zs, dq)), mul(add(dDu, dZs), Fd)), mul(dDu, Fc));
            const cx dNu = add(add(add(mul(dDs, Q), mul(Ds, dq)), mul(dZs, Fd)), mul(sub(dZs, dDs), Fc));
            dxs[p] = scl(mul(sub(dNs, mul(xs, dDelta)), iDelta), t);
            dxu[p] = scl(mul(sub(dNu, mul(xu, dDelta)), iDelta), t);
            dQ[p] = scl(dq, t);
            dZu[p] = scl(dZ, t);
            dden[p] = scl(dDelta, t / (ks * ku));
            if (p == 2 || p == 3) dden[p] = sub(dden[p], den);  /* 1/(k_s k_u) */
        }
        for (c = 0; c < QY; ++c) {
            const double *e = d + 10 + 6 * c;
            const cx Y = mk(e[0], e[1]), Hc = mk(e[2], e[3]);
            const double inv_wc = e[4], wgt = e[5];
            cx G, dG[NP];
            switch (KIND[c]) {
            case 0: G = mul(s2, xs); for (p = 0; p < NP; ++p) dG[p] = mul(s2, dxs[p]); break;
            case 1: G = mul(s2, xu); for (p = 0; p < NP; ++p) dG[p] = mul(s2, dxu[p]); break;
            case 2: G = xs; for (p = 0; p < NP; ++p) dG[p] = dxs[p]; break;
            case 3: G = xu; for (p = 0; p < NP; ++p) dG[p] = dxu[p]; break;
            default:
                G = sub(Q, mul(Zu, xu));
                for (p = 0; p < NP; ++p) dG[p] = sub(sub(dQ[p], mul(dZu[p], xu)), mul(Zu, dxu[p]));
                break;
            }
            cx model = mul(Hc, G);
            double J[2][MM];
            const int M = NP + 2 * NCF[c];
            for (p = 0; p < NP; ++p) {
                cx dm = mul(Hc, dG[p]);
                J[0][p] = dm.re; J[1][p] = dm.im;
            }
            if (NCF[c] > 0) {
                cx poly = mk(0, 0), sp = mk(1, 0);  /* sum c_m (j sigma)^m */
                const double level = 1.0 / wgt;
                const cx iDL = scl(dvd(mk(1.0, 0.0), mul(den, mk(1.0, om * inv_wc))), level);
                for (m = 0; m < NCF[c]; ++m) {
                    const double cr = V[q0[c] + 2 * m], ci = V[q0[c] + 2 * m + 1];
                    poly = mk(poly.re + (cr * sp.re - ci * sp.im), poly.im + (cr * sp.im + ci * sp.re));
                    const cx P = mul(sp, iDL);  /* d model / d c_m,re */
                    J[0][NP + 2 * m] = P.re; J[1][NP + 2 * m] = P.im;
                    J[0][NP + 2 * m + 1] = -P.im; J[1][NP + 2 * m + 1] = P.re;
                    sp = mk(-sp.im * sig, sp.re * sig);
                }
                {  /* the coefficients' block of J'J from sum wgt^2 |iDL|^2 sigma^l */
                    double w2 = wgt * wgt * (iDL.re * iDL.re + iDL.im * iDL.im);
                    for (m = 0; m < 2 * NCF[c] - 1; ++m) {
                        Sl[c][m] += w2;
                        w2 *= sig;
                    }
                }
                const cx tr = mul(poly, iDL);
                model = add(model, tr);
                for (p = 0; p < NP; ++p) {  /* d tr / d z_p = -tr dden / den */
                    const cx dt = mul(mul(tr, dden[p]), iden);
                    J[0][p] -= dt.re; J[1][p] -= dt.im;
                }
            }
            const double r0 = wgt * (model.re - Y.re), r1 = wgt * (model.im - Y.im);
            res[(k * QY + c) * 2] = r0;
            res[(k * QY + c) * 2 + 1] = r1;
            cost[0] += r0 * r0 + r1 * r1;
            for (a = 0; a < M; ++a) {
                J[0][a] *= wgt; J[1][a] *= wgt;
            }
            for (a = 0; a < M; ++a) gl[c][a] += J[0][a] * r0 + J[1][a] * r1;
            for (a = 0; a < NP; ++a) {  /* rows of the parameters */
                const double j0 = J[0][a], j1 = J[1][a];
                double *Hrow = Hl[c] + a * MM;
                for (b = a; b < M; ++b) Hrow[b] += j0 * J[0][b] + j1 * J[1][b];
            }
        }
    }
    /* the coefficients' rows: dr/dc_m = (j sigma)^m iDL (real part; j times it for the
       imaginary part), so the products of two columns are sum wgt^2 |iDL|^2 sigma^(m+n)
       times the real or imaginary part of j^(m-n) */
    for (c = 0; c < QY; ++c)
        for (a = 0; a < NCF[c]; ++a)
            for (b = a; b < NCF[c]; ++b) {
                static const double RE[4] = {1, 0, -1, 0}, IM[4] = {0, 1, 0, -1};
                const int d = ((a - b) % 4 + 4) % 4;
                const double S = Sl[c][a + b];
                double *Hr = Hl[c] + (NP + 2 * a) * MM, *Hi = Hr + MM;
                Hr[NP + 2 * b] += S * RE[d];
                Hr[NP + 2 * b + 1] += S * IM[d];
                if (b > a) Hi[NP + 2 * b] -= S * IM[d];
                Hi[NP + 2 * b + 1] += S * RE[d];
            }
    for (c = 0; c < QY; ++c) {  /* local column a is global column a (< NP) or q0 + a - NP */
        const int M = NP + 2 * NCF[c];
        for (a = 0; a < M; ++a) {
            const int ga = a < NP ? a : q0[c] + a - NP;
            g[ga] += gl[c][a];
            for (b = a; b < M; ++b) H[ga * NV + (b < NP ? b : q0[c] + b - NP)] += Hl[c][a * MM + b];
        }
    }
    return 0;
}
