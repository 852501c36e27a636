/* Frequency-domain output error over K DFT bins (qcar_id/fit/_fdpass.py): the accumulation
   only.  The model comes from qcar_fd_physics, which CasADi generates from the one
   definition of the car (_fdpass.generated_source puts it in place of physics.h, so it
   inlines): from theta and VW bins' first 10 numbers of the table (lane l: bin k0 + l) it
   writes, for each of the QY channels and then for the denominator den = Delta / Delta(0),
   BLK vectors: the derivatives in the seven log-scaled parameters of the real part (7 and a
   zero), of the imaginary part (7 and a zero), the value (re, im).
   NCF[c] complex transient coefficients a channel (FILT[c]: its transient term goes through
   the channel's H, a channel filtered or derived on import); NV = 7 + 2 sum NCF variables.
   Row of the bin table (ND numbers): omega, sigma, 4 input spectra (re, im), per channel
   Y (re, im), H (re, im), 1/omega_c, weight.  acc: cost, g (NV), H (NV x NV, upper
   triangle, row-major).  res: per bin and channel, re and im.
   The seven parameters' columns are lanes of vectors (vec.h); a channel's row of J (and of
   g, and the parameters' rows of J'J) continues with its transient coefficients, lane m of
   two more vectors.  Each lane is one column and gets its terms in a fixed order: no sum is
   split across lanes, so every vector width gives the same numbers to the bit. */
#include "vec.h"
#include "physics.h"
#define ND (10 + 6 * QY)
#define BLK 18                                /* vectors of a block of qcar_fd_physics */
#define PB 24                                 /* a bin's block: BLK numbers, aligned */
#define NW ((NCMAX + VW - 1) / VW)           /* vectors of the coefficients, lane m */
#define NW1 (NW > 0 ? NW : 1)

typedef struct { double re, im; } cx;
typedef struct { vd re, im; } vc;             /* 8 complex numbers, one per lane */
static inline cx mk(double re, double im) { cx z; z.re = re; z.im = im; return z; }
static inline cx add(cx a, cx b) { return mk(a.re + b.re, a.im + b.im); }
static inline cx mul(cx a, cx b) { return mk(a.re * b.re - a.im * b.im, a.re * b.im + a.im * b.re); }
static inline cx scl(cx a, double t) { return mk(a.re * t, a.im * t); }
static inline cx dvd(cx a, cx b) {
    double d = b.re * b.re + b.im * b.im;
    return mk((a.re * b.re + a.im * b.im) / d, (a.im * b.re - a.re * b.im) / d);
}
/* the same on lanes; a scalar operand is the same number in every lane */
static inline vc vmk(vd re, vd im) { vc z; z.re = re; z.im = im; return z; }
static inline vc vsub(vc a, vc b) { return vmk(a.re - b.re, a.im - b.im); }
static inline vc vmuls(vc a, cx b) { return vmk(a.re * b.re - a.im * b.im, a.re * b.im + a.im * b.re); }

int qcar_fd_pass(int64_t K, const double *V, const double *pref, const double *table,
                 double *acc, double *res)
{
    double th[NP];
    /* the generated model's inputs and outputs for VW bins (lane l: bin k0 + l), and the
       outputs bin by bin: one block per channel and den */
    vd thv[NP], din[10], po[(QY + 1) * BLK];
    double phys[VW][(QY + 1) * PB] __attribute__((aligned(64)));
    const vd *arg[2] = {thv, din};
    vd *out[1] = {po};
    /* per channel, over its own columns (the parameters, then its transient coefficients):
       g and the parameters' rows of J'J as lane vectors, the coefficients' sums of powers
       of sigma; added into acc after the last bin */
    vd gp[QY][NV0], Hp[QY][NP][NV0], Jp[2][NV0];
    /* the coefficients' columns 2m (re) and 2m + 1 (im) on lane m of two vectors */
    vd ge[QY][NW1], go[QY][NW1], He[QY][NP][NW1], Ho[QY][NP][NW1];
    /* sigma^m (a product chain), and the signs that make it the real and imaginary parts
       of (j sigma)^m, zeros' signs included: +, -0, -, +0 and +0, +, -0, - */
    double pw[NW1 * VW] __attribute__((aligned(64)));
    vd cre[NW1], cim[NW1];
    double gl[QY][MM], Hl[QY][MM * MM], Sl[QY][2 * NCMAX + 1];
    double *cost = acc, *g = acc + 1, *H = acc + 1 + NV;
    int p, c, a, b, m, v, l, q0[QY];
    int64_t k, k0;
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
    for (p = 0; p < NP; ++p) {
        th[p] = pref[p] * exp(V[p]);
        thv[p] = bc(th[p]);
    }
    for (c = 0; c <= QY; ++c)  /* the blocks' pads */
        for (a = BLK; a < PB; ++a)
            for (l = 0; l < VW; ++l) phys[l][c * PB + a] = 0.0;
    for (k0 = 0; k0 < K; k0 += VW) {
      /* the last bin fills the lanes past the end */
      const int nb = K - k0 < VW ? (int)(K - k0) : VW;
      for (a = 0; a < 10; ++a)
          for (l = 0; l < VW; ++l) din[a][l] = table[(k0 + (l < nb ? l : nb - 1)) * ND + a];
      qcar_fd_physics(arg, out);
      for (c = 0; c <= QY; ++c)
          for (a = 0; a < BLK; ++a)
              for (l = 0; l < VW; ++l) phys[l][c * PB + a] = po[c * BLK + a][l];
      for (l = 0; l < nb; ++l) {
        k = k0 + l;
        const double *d = table + k * ND;
        const double om = d[0], sig = d[1];
        if (NCMAX > 0) {
            double t = 1.0;
            for (m = 0; m < NW1 * VW; ++m) {
                pw[m] = t;
                t *= sig;
            }
        }
        const double *pd = phys[l] + QY * PB;
        const cx den = mk(pd[16], pd[17]);
        const cx iden = NCMAX > 0 ? dvd(mk(1.0, 0.0), den) : mk(0.0, 0.0);
        for (c = 0; c < QY; ++c) {
            const double *e = d + 10 + 6 * c, *pc = phys[l] + c * PB;
            const cx Y = mk(e[0], e[1]), Hc = mk(e[2], e[3]);
            const double inv_wc = e[4], wgt = e[5];
            const int NWC = (NCF[c] + VW - 1) / VW;
            const double *J0 = (const double *)Jp[0], *J1 = (const double *)Jp[1];
            vc dm[NV0];
            for (v = 0; v < NV0; ++v)
                dm[v] = vmuls(vmk(((const vd *)pc)[v], ((const vd *)(pc + PW))[v]), Hc);
            cx model = mul(Hc, mk(pc[16], pc[17]));
            vd A[NW1], B[NW1];  /* J of columns 2m: A (re), B (im); of 2m + 1: -B, A */
            if (NCF[c] > 0) {
                cx poly = mk(0, 0), sp = mk(1, 0);  /* sum c_m (j sigma)^m */
                const double level = 1.0 / wgt;
                cx iDL = scl(dvd(mk(1.0, 0.0), mul(den, mk(1.0, om * inv_wc))), level);
                if (FILT[c]) iDL = mul(iDL, Hc);  /* the channel's leakage through its H too */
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
                const cx ti = mul(tr, iden);
                for (v = 0; v < NV0; ++v)
                    dm[v] = vsub(dm[v], vmuls(vmk(((const vd *)pd)[v], ((const vd *)(pd + PW))[v]), ti));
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
