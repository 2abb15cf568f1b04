/* Windows of feature frames: Hermite gap filling, layout changes and
 * standardisation.  See window.h for the conventions. */
#include "model/window.h"

#include <math.h>
#include <string.h>

/* ---- cubic Hermite gap filling ------------------------------------------ */

/* The core fill over an arbitrary layout: element (frame t, channel c) of
 * the source is at src[t*fs + c*cs], frames of the window numbered 0 ..
 * 2*ctx + nz - 1; the gap frames are written to dst with the same strides
 * and dst pointing at frame ctx.  a0/a1 point at frames ctx-2 and ctx-1
 * (a0 == a1 when ctx < 2), b0/b1 at frames ctx+nz and ctx+nz+1 (b1 == b0
 * when ctx < 2). */
static void hermite_core(const float *a0, const float *a1, const float *b0,
                         const float *b1, float *dst, int nz, int C, ptrdiff_t fs,
                         ptrdiff_t cs)
{
    float D = (float)(nz + 1);
    for (int i = 0; i < nz; i++) {
        float s = (float)(i + 1) / D, s2 = s * s, s3 = s2 * s;
        float h00 = 2.0f * s3 - 3.0f * s2 + 1.0f;
        float h10 = (s3 - 2.0f * s2 + s) * D;
        float h01 = -2.0f * s3 + 3.0f * s2;
        float h11 = (s3 - s2) * D;
        for (int c = 0; c < C; c++) {
            ptrdiff_t o = (ptrdiff_t)c * cs;
            float p0 = a1[o], p1 = b0[o];
            float v0 = a1[o] - a0[o], v1 = b1[o] - b0[o];
            dst[(ptrdiff_t)i * fs + o] = h00 * p0 + h10 * v0 + h01 * p1 + h11 * v1;
        }
    }
}

void nn_reverse_frames(float *p, int T, int n)
{
    for (int a = 0, b = T - 1; a < b; a++, b--)
        for (int k = 0; k < n; k++) {
            float t = p[(size_t)a * (size_t)n + (size_t)k];
            p[(size_t)a * (size_t)n + (size_t)k] = p[(size_t)b * (size_t)n + (size_t)k];
            p[(size_t)b * (size_t)n + (size_t)k] = t;
        }
}

void nn_hermite_gap(const float *x1, const float *x2, int ctx, int nz, int C,
                    float *z)
{
    ptrdiff_t fs = C;
    const float *a1 = x1 + (ptrdiff_t)(ctx - 1) * fs;
    const float *a0 = ctx >= 2 ? a1 - fs : a1;
    const float *b0 = x2, *b1 = ctx >= 2 ? x2 + fs : x2;
    hermite_core(a0, a1, b0, b1, z, nz, C, fs, 1);
}

void nn_hermite_fill(float *win, int ctx, int nz, int C)
{
    nn_hermite_gap(win, win + (ptrdiff_t)(ctx + nz) * C, ctx, nz, C,
                   win + (ptrdiff_t)ctx * C);
}

void nn_hermite_fill_cm(float *x, int ld, int ctx, int nz, int C)
{
    const float *a1 = x + (ctx - 1);
    const float *a0 = ctx >= 2 ? a1 - 1 : a1;
    const float *b0 = x + (ctx + nz), *b1 = ctx >= 2 ? b0 + 1 : b0;
    hermite_core(a0, a1, b0, b1, x + ctx, nz, C, 1, ld);
}

/* ---- jerk-penalised smoothing ------------------------------------------- */

void nn_jerk_smooth(float *z, const float *before, const float *after, int n, int C,
                    double lam, double *scratch)
{
    if (n < 1 || !(lam > 0.0)) return;
    static const double cf[4] = {-1.0, 3.0, -3.0, 1.0}; /* D3 on x_f .. x_f+3 */
    double *M = scratch, *rhs = M + (size_t)n * (size_t)n, *y = rhs + (size_t)n * (size_t)C;
    memset(M, 0, (size_t)n * (size_t)n * sizeof *M);
    for (int i = 0; i < n; i++) M[(size_t)i * (size_t)n + (size_t)i] = 1.0;
    for (size_t q = 0; q < (size_t)n * (size_t)C; q++) rhs[q] = (double)z[q];
    /* Difference f covers x frames f .. f+3; x frame k is gap frame k - 3,
     * so before holds x frames 0..2 and after x frames n+3 .. n+5.  Its
     * gap terms go into the normal matrix, its known terms into the
     * right-hand side: rhs_i -= lam c_i sum_known c_k x_k. */
    for (int f = 0; f < n + 3; f++) {
        int gi[4], ng = 0;
        double gc[4];
        for (int u = 0; u < 4; u++) {
            int g = f + u - 3;
            if (g >= 0 && g < n) gi[ng] = g, gc[ng++] = cf[u];
        }
        for (int a = 0; a < ng; a++)
            for (int b = 0; b < ng; b++)
                M[(size_t)gi[a] * (size_t)n + (size_t)gi[b]] += lam * gc[a] * gc[b];
        for (int u = 0; u < 4; u++) {
            int g = f + u - 3;
            if (g >= 0 && g < n) continue;
            const float *kx = g < 0 ? before + (size_t)(3 + g) * (size_t)C
                                    : after + (size_t)(g - n) * (size_t)C;
            for (int a = 0; a < ng; a++) {
                double w = lam * gc[a] * cf[u];
                double *r = rhs + (size_t)gi[a] * (size_t)C;
                for (int c = 0; c < C; c++) r[c] -= w * (double)kx[c];
            }
        }
    }
    /* Cholesky, M = L L^T, L in the lower triangle. */
    for (int j = 0; j < n; j++) {
        double *Lj = M + (size_t)j * (size_t)n, d = Lj[j];
        for (int k = 0; k < j; k++) d -= Lj[k] * Lj[k];
        d = sqrt(d);
        Lj[j] = d;
        for (int i = j + 1; i < n; i++) {
            double *Li = M + (size_t)i * (size_t)n, v = Li[j];
            for (int k = 0; k < j; k++) v -= Li[k] * Lj[k];
            Li[j] = v / d;
        }
    }
    for (int c = 0; c < C; c++) {
        for (int i = 0; i < n; i++) { /* L y = rhs */
            const double *Li = M + (size_t)i * (size_t)n;
            double v = rhs[(size_t)i * (size_t)C + (size_t)c];
            for (int k = 0; k < i; k++) v -= Li[k] * y[k];
            y[i] = v / Li[i];
        }
        for (int i = n - 1; i >= 0; i--) { /* L^T z = y */
            double v = y[i];
            for (int k = i + 1; k < n; k++) v -= M[(size_t)k * (size_t)n + (size_t)i] * y[k];
            y[i] = v / M[(size_t)i * (size_t)n + (size_t)i];
        }
        for (int i = 0; i < n; i++) z[(size_t)i * (size_t)C + (size_t)c] = (float)y[i];
    }
}

/* ---- layout --------------------------------------------------------------- */

void nn_pack_window(float *dst, const float *src, int T, int C, int Tc)
{
    for (int c = 0; c < C; c++) {
        float *row = dst + (size_t)c * (size_t)Tc;
        for (int t = 0; t < T; t++) row[t] = src[(size_t)t * (size_t)C + (size_t)c];
        if (Tc > T) memset(row + T, 0, (size_t)(Tc - T) * sizeof *row);
    }
}

void nn_unpack_window(float *dst, const float *src, int t0, int T, int C, int Tc)
{
    for (int t = 0; t < T; t++)
        for (int c = 0; c < C; c++)
            dst[(size_t)t * (size_t)C + (size_t)c] =
                src[(size_t)c * (size_t)Tc + (size_t)(t0 + t)];
}

/* ---- sampling windows ------------------------------------------------------ */

uint32_t nn_rng_below(nn_rng *rng, uint32_t n)
{
    /* Multiply-shift instead of %: no division, and the bias is at most
     * n / 2^32, far below anything a training run could notice. */
    return (uint32_t)(((uint64_t)nn_rng_u32(rng) * (uint64_t)n) >> 32);
}

const float *nn_window_pick(const float *const *seq, const int *len, int n, int C, int T,
                            nn_rng *rng)
{
    uint64_t total = 0;
    for (int i = 0; i < n; i++)
        if (len[i] >= T) total += (uint64_t)(len[i] - T + 1);
    if (total == 0) return NULL;
    /* Two draws give 64 bits, enough for any number of starts. */
    uint64_t r = ((uint64_t)nn_rng_u32(rng) << 32) | nn_rng_u32(rng);
    uint64_t k = r % total;
    for (int i = 0; i < n; i++) {
        if (len[i] < T) continue;
        uint64_t starts = (uint64_t)(len[i] - T + 1);
        if (k < starts) return seq[i] + (size_t)k * (size_t)C;
        k -= starts;
    }
    return NULL; /* not reached */
}

int nn_sample_connector_batch(const float *const *seq, const int *len, int n, int ctx,
                              int min_gap, int max_gap, int B, const float **win, int *nz,
                              nn_rng *rng, pnb_err *err)
{
    if (min_gap < 1 || max_gap < min_gap)
        return pnb_err_set(err, "window sampling: gap range %d..%d", min_gap, max_gap);
    for (int b = 0; b < B; b++) {
        nz[b] = min_gap + (int)nn_rng_below(rng, (uint32_t)(max_gap - min_gap + 1));
        win[b] = nn_window_pick(seq, len, n, NN_FEAT, 2 * ctx + nz[b], rng);
        if (!win[b])
            return pnb_err_set(err, "window sampling: no sequence has %d frames",
                               2 * ctx + nz[b]);
    }
    return 0;
}

/* ---- standardisation ------------------------------------------------------ */

void nn_stats_init(nn_stats *s, int C)
{
    memset(s, 0, sizeof *s);
    s->C = C < 1 ? 1 : C > NN_FEAT ? NN_FEAT : C;
}

void nn_stats_add(nn_stats *s, const float *feat, int T)
{
    for (int t = 0; t < T; t++) {
        const float *f = feat + (size_t)t * (size_t)s->C;
        for (int c = 0; c < s->C; c++) {
            double x = (double)f[c];
            s->sum[c] += x;
            s->sumsq[c] += x * x;
        }
    }
    if (T > 0) s->n += (double)T;
}

int nn_stats_finish(const nn_stats *s, float std_floor, float *mean, float *std,
                    pnb_err *err)
{
    if (s->n <= 0.0) return pnb_err_set(err, "feature statistics: no frames");
    for (int c = 0; c < s->C; c++) {
        double m = s->sum[c] / s->n;
        /* E[x^2] - E[x]^2 in double: features are O(1), so the
         * cancellation costs far less than float precision. */
        double var = s->sumsq[c] / s->n - m * m;
        if (!isfinite(m) || !isfinite(var))
            return pnb_err_set(err, "feature statistics: channel %d is not finite", c);
        double sd = var > 0.0 ? sqrt(var) : 0.0;
        mean[c] = (float)m;
        std[c] = sd < (double)std_floor ? std_floor : (float)sd;
    }
    return 0;
}

void nn_standardise(float *feat, int T, int C, const float *mean, const float *std)
{
    for (int t = 0; t < T; t++) {
        float *f = feat + (size_t)t * (size_t)C;
        for (int c = 0; c < C; c++) f[c] = (f[c] - mean[c]) / std[c];
    }
}

void nn_unstandardise(float *feat, int T, int C, const float *mean, const float *std)
{
    for (int t = 0; t < T; t++) {
        float *f = feat + (size_t)t * (size_t)C;
        for (int c = 0; c < C; c++) f[c] = f[c] * std[c] + mean[c];
    }
}
