/* Frequency-domain output error over K DFT bins (qcar_id/fit/_fdpass.py).
   QY channels of kinds KIND (a_s, a_u, x_s, x_u, F_t), NCF[c] complex transient
   coefficients each; NV = 7 + 2 sum NCF variables.  Row of the bin table (ND numbers):
   omega, sigma, W, Wdot, F_d, F_c (re, im), per channel Y (re, im), H (re, im),
   1/omega_c, weight.  acc: cost, g (NV), H (NV x NV, upper triangle, row-major).
   res: per bin and channel, re and im.
   The seven parameters' derivatives are held on lanes (GCC/clang vector extensions, VW
   doubles a vector: 8 with AVX-512, 4 with AVX, 2 otherwise): lanes 0..6 the parameters,
   lane 7 a zero pad (NV0 vectors); a channel's row of J (and of g, and the parameters' rows
   of J'J) continues with its transient coefficients from lane 8, zero-padded to whole
   vectors.  Each lane is one column and gets the terms the scalar loop over the columns
   gave it, in the same order (its structural zeros included): no sum is split across
   lanes, so the numbers are that loop's to the bit. */
#include <math.h>
#include <stdint.h>
#include <string.h>
#define NP 7
#define ND (10 + 6 * QY)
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
#define NW ((NCMAX + VW - 1) / VW)           /* vectors of the coefficients, lane m */
#define NW1 (NW > 0 ? NW : 1)
#define LANE(j) ((j) < NP ? (j) : PW + (j) - NP)  /* lane of local column j */

typedef double vd __attribute__((vector_size(VW * 8), may_alias));
typedef long long vm __attribute__((vector_size(VW * 8)));
/* vector v of the parameter block (a0..a7 its lanes; v a constant once the loop unrolls) */
#if VW == 8
#define LV(v, a0, a1, a2, a3, a4, a5, a6, a7) ((vd){a0, a1, a2, a3, a4, a5, a6, a7})
#elif VW == 4
#define LV(v, a0, a1, a2, a3, a4, a5, a6, a7) ((v) == 0 ? (vd){a0, a1, a2, a3} : (vd){a4, a5, a6, a7})
#else
#define LV(v, a0, a1, a2, a3, a4, a5, a6, a7) \
    ((v) == 0 ? (vd){a0, a1} : (v) == 1 ? (vd){a2, a3} : (v) == 2 ? (vd){a4, a5} : (vd){a6, a7})
#endif
typedef struct { double re, im; } cx;
typedef struct { vd re, im; } vc;             /* 8 complex numbers, one per lane */
static inline cx mk(double re, double im) { cx z; z.re = re; z.im = im; return z; }
static inline cx add(cx a, cx b) { return mk(a.re + b.re, a.im + b.im); }
static inline cx sub(cx a, cx b) { return mk(a.re - b.re, a.im - b.im); }
static inline cx mul(cx a, cx b) { return mk(a.re * b.re - a.im * b.im, a.re * b.im + a.im * b.re); }
static inline cx scl(cx a, double t) { return mk(a.re * t, a.im * t); }
static inline cx dvd(cx a, cx b) {
    double d = b.re * b.re + b.im * b.im;
    return mk((a.re * b.re + a.im * b.im) / d, (a.im * b.re - a.re * b.im) / d);
}
/* the same on lanes; a scalar operand is the same number in every lane (IEEE products and
   two-term sums commute, so mul(a, b) is mul(b, a) to the bit) */
static inline vc vmk(vd re, vd im) { vc z; z.re = re; z.im = im; return z; }
static inline vc vadd(vc a, vc b) { return vmk(a.re + b.re, a.im + b.im); }
static inline vc vsub(vc a, vc b) { return vmk(a.re - b.re, a.im - b.im); }
static inline vc vmul(vc a, vc b) { return vmk(a.re * b.re - a.im * b.im, a.re * b.im + a.im * b.re); }
static inline vc vmuls(vc a, cx b) { return vmk(a.re * b.re - a.im * b.im, a.re * b.im + a.im * b.re); }
static inline vc vscl(vc a, vd t) { return vmk(a.re * t, a.im * t); }
static inline vd bc(double x) { vd r; for (int i = 0; i < VW; ++i) r[i] = x; return r; }

int qcar_fd_pass(int64_t K, const double *V, const double *pref, const double *table,
                 double *acc, double *res)
{
    double th[PW] __attribute__((aligned(64)));
    /* per channel, over its own columns (the parameters, then its transient coefficients):
       g and the parameters' rows of J'J as lane vectors, the coefficients' sums of powers
       of sigma; added into acc after the last bin */
    vd gp[QY][NV0], Hp[QY][NP][NV0], Jp[2][NV0];
    /* the coefficients' columns 2m (re) and 2m + 1 (im) on lane m of two vectors */
    vd ge[QY][NW1], go[QY][NW1], He[QY][NP][NW1], Ho[QY][NP][NW1];
    /* sigma^m (the product chain of the scalar loop), and the signs that make it the real
       and imaginary parts of (j sigma)^m, zeros' signs included: +, -0, -, +0 and +0, +, -0, - */
    double pw[NW1 * VW] __attribute__((aligned(64)));
    vd cre[NW1], cim[NW1];
    double gl[QY][MM], Hl[QY][MM * MM], Sl[QY][2 * NCMAX + 1];
    double *cost = acc, *g = acc + 1, *H = acc + 1 + NV;
    int p, c, a, b, m, v, q0[QY];
    int64_t k;
    memset(gp, 0, sizeof gp);
    memset(Hp, 0, sizeof Hp);
    memset(ge, 0, sizeof ge);
    memset(go, 0, sizeof go);
    memset(He, 0, sizeof He);
    memset(Ho, 0, sizeof Ho);
    for (m = 0; m < NW1 * VW; ++m) {
        static const double RS[4] = {1.0, -0.0, -1.0, 0.0}, IS[4] = {0.0, 1.0, -0.0, -1.0};
        cre[m / VW][m % VW] = RS[m % 4];
        cim[m / VW][m % VW] = IS[m % 4];
    }
    for (c = 0; c < QY; ++c) {
        for (a = 0; a < MM; ++a) gl[c][a] = 0.0;
        for (a = 0; a < MM * MM; ++a) Hl[c][a] = 0.0;
        for (a = 0; a < 2 * NCMAX + 1; ++a) Sl[c][a] = 0.0;
        q0[c] = c == 0 ? NP : q0[c - 1] + 2 * NCF[c - 1];
    }
    for (p = 0; p < NP; ++p) th[p] = pref[p] * exp(V[p]);
    th[NP] = 0.0;
    const double ms = th[0], mu = th[1], ks = th[2], ku = th[3], bs = th[4], bu = th[5],
                 bsf = th[6];
    vd tv[NV0], tk[NV0];
    /* the lanes of k_s, k_u: 1/(k_s k_u) */
    static const long long m23l[PW] __attribute__((aligned(64))) = {0, 0, -1, -1, 0, 0, 0, 0};
    const vm *m23 = (const vm *)m23l;
    memcpy(tv, th, sizeof tv);
    for (v = 0; v < NV0; ++v) tk[v] = tv[v] / bc(ks * ku);
    for (k = 0; k < K; ++k) {
        const double *d = table + k * ND;
        const double om = d[0], sig = d[1];
        if (NCMAX > 0) {
            double t = 1.0;
            for (m = 0; m < NW1 * VW; ++m) {
                pw[m] = t;
                t *= sig;
            }
        }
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
        /* derivatives with respect to z_p (lane p): dX = theta_p dX/dtheta_p; d/dtheta_p of
           D_s, D_u, Z_s, Z_u, Q lane by lane (m_s, m_u, k_s, k_u, b_s, b_u, b_sf) */
        vc dxs[NV0], dxu[NV0], dQ[NV0], dZu[NV0], dden[NV0];
        for (v = 0; v < NV0; ++v) {
            const vc dDs = vmk(LV(v, s2.re, 0, 1, 0, s.re, 0, s.re, 0), LV(v, s2.im, 0, 0, 0, s.im, 0, s.im, 0));
            const vc dDu = vmk(LV(v, 0, s2.re, 0, 1, 0, s.re, 0, 0), LV(v, 0, s2.im, 0, 0, 0, s.im, 0, 0));
            const vc dZs = vmk(LV(v, 0, 0, 1, 0, s.re, 0, 0, 0), LV(v, 0, 0, 0, 0, s.im, 0, 0, 0));
            const vc dZ = vmk(LV(v, 0, 0, 0, 1, 0, s.re, 0, 0), LV(v, 0, 0, 0, 0, 0, s.im, 0, 0));
            const vc dq = vmk(LV(v, 0, 0, 0, W.re, 0, Wd.re, 0, 0), LV(v, 0, 0, 0, W.im, 0, Wd.im, 0, 0));
            const vc dDuZs = vadd(dDu, dZs);
            const vc dDelta = vsub(vadd(vmuls(dDs, DuZs), vmuls(dDuZs, Ds)),
                                   vscl(vmuls(dZs, Zs), bc(2.0)));
            const vc dNs = vadd(vadd(vadd(vmuls(dZs, Q), vmuls(dq, Zs)), vmuls(dDuZs, Fd)),
                                vmuls(dDu, Fc));
            const vc dNu = vadd(vadd(vadd(vmuls(dDs, Q), vmuls(dq, Ds)), vmuls(dZs, Fd)),
                                vmuls(vsub(dZs, dDs), Fc));
            dxs[v] = vscl(vmuls(vsub(dNs, vmuls(dDelta, xs)), iDelta), tv[v]);
            dxu[v] = vscl(vmuls(vsub(dNu, vmuls(dDelta, xu)), iDelta), tv[v]);
            dQ[v] = vscl(dq, tv[v]);
            dZu[v] = vscl(dZ, tv[v]);
            dden[v] = vscl(dDelta, tk[v]);
            dden[v].re -= (vd)((vm)bc(den.re) & m23[v]);  /* den in lanes 2, 3; +0.0 elsewhere */
            dden[v].im -= (vd)((vm)bc(den.im) & m23[v]);
        }
        for (c = 0; c < QY; ++c) {
            const double *e = d + 10 + 6 * c;
            const cx Y = mk(e[0], e[1]), Hc = mk(e[2], e[3]);
            const double inv_wc = e[4], wgt = e[5];
            const int NWC = (NCF[c] + VW - 1) / VW;
            const double *J0 = (const double *)Jp[0], *J1 = (const double *)Jp[1];
            cx G;
            vc dm[NV0];
            switch (KIND[c]) {
            case 0: G = mul(s2, xs); break;
            case 1: G = mul(s2, xu); break;
            case 2: G = xs; break;
            case 3: G = xu; break;
            default: G = sub(Q, mul(Zu, xu)); break;
            }
            for (v = 0; v < NV0; ++v) {
                vc dG;
                switch (KIND[c]) {
                case 0: dG = vmuls(dxs[v], s2); break;
                case 1: dG = vmuls(dxu[v], s2); break;
                case 2: dG = dxs[v]; break;
                case 3: dG = dxu[v]; break;
                default: dG = vsub(vsub(dQ[v], vmuls(dZu[v], xu)), vmuls(dxu[v], Zu)); break;
                }
                dm[v] = vmuls(dG, Hc);
            }
            cx model = mul(Hc, G);
            vd A[NW1], B[NW1];  /* J of columns 2m: A (re), B (im); of 2m + 1: -B, A */
            if (NCF[c] > 0) {
                cx poly = mk(0, 0), sp = mk(1, 0);  /* sum c_m (j sigma)^m */
                const double level = 1.0 / wgt;
                const cx iDL = scl(dvd(mk(1.0, 0.0), mul(den, mk(1.0, om * inv_wc))), level);
                for (m = 0; m < NCF[c]; ++m) {
                    const double cr = V[q0[c] + 2 * m], ci = V[q0[c] + 2 * m + 1];
                    poly = mk(poly.re + (cr * sp.re - ci * sp.im), poly.im + (cr * sp.im + ci * sp.re));
                    sp = mk(-sp.im * sig, sp.re * sig);
                }
                for (v = 0; v < NWC; ++v) {  /* P = (j sigma)^m iDL = d model / d c_m,re */
                    const vd p = ((const vd *)pw)[v], spr = p * cre[v], spi = p * cim[v];
                    A[v] = (spr * iDL.re - spi * iDL.im) * wgt;
                    B[v] = (spr * iDL.im + spi * iDL.re) * wgt;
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
                /* d tr / d z_p = -tr dden / den */
                for (v = 0; v < NV0; ++v) dm[v] = vsub(dm[v], vmuls(vmuls(dden[v], tr), iden));
            }
            const double r0 = wgt * (model.re - Y.re), r1 = wgt * (model.im - Y.im);
            res[(k * QY + c) * 2] = r0;
            res[(k * QY + c) * 2 + 1] = r1;
            cost[0] += r0 * r0 + r1 * r1;
            for (v = 0; v < NV0; ++v) {
                Jp[0][v] = dm[v].re * wgt; Jp[1][v] = dm[v].im * wgt;
                gp[c][v] += Jp[0][v] * r0 + Jp[1][v] * r1;
            }
            for (v = 0; v < NWC; ++v) {
                ge[c][v] += A[v] * r0 + B[v] * r1;
                go[c][v] += -B[v] * r0 + A[v] * r1;
            }
            for (a = 0; a < NP; ++a) {  /* rows of the parameters (lanes left of a: not read) */
                const double j0 = J0[a], j1 = J1[a];
                for (v = a / VW; v < NV0; ++v) Hp[c][a][v] += j0 * Jp[0][v] + j1 * Jp[1][v];
                for (v = 0; v < NWC; ++v) {
                    He[c][a][v] += j0 * A[v] + j1 * B[v];
                    Ho[c][a][v] += j0 * -B[v] + j1 * A[v];
                }
            }
        }
    }
    for (c = 0; c < QY; ++c) {  /* the lanes back to local columns */
        const int M = NP + 2 * NCF[c];
        for (a = 0; a < M; ++a) {
            const int l = (a - NP) / 2;
            gl[c][a] = a < NP ? ((const double *)gp[c])[a]
                       : ((const double *)((a - NP) % 2 ? go[c] : ge[c]))[l];
        }
        for (a = 0; a < NP; ++a)
            for (b = a; b < M; ++b)
                Hl[c][a * MM + b] = b < NP ? ((const double *)Hp[c][a])[b]
                    : ((const double *)((b - NP) % 2 ? Ho[c][a] : He[c][a]))[(b - NP) / 2];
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
