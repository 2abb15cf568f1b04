/* The splicer's inference interface: stream-rate positions in and out
 * around the connector (model/infer.h for the steps and their reasons). */
#include "model/infer.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "model/checkpoint.h"
#include "model/connector.h"
#include "model/train.h"
#include "model/window.h"
#include "src/features.h"
#include "src/jointmap.h"
#include "src/resample.h"

#define NJ3 (PNB_MODEL_NJOINTS * 3)

struct nn_runtime {
    nn_connector c;
    nn_sidecar sc;
    double R;             /* model rate, fps */
    int ctx, min_gap, max_gap;
    /* Model-rate buffers, sized for max_gap (W = 2 ctx + max_gap frames). */
    float *pos;           /* (W, 63) the joined curve X1, Z, X2 in cm */
    float *f1, *f2;       /* (ctx, 64) raw features of X1, X2 */
    float *s1, *s2;       /* (ctx, 64) the same standardised */
    float *zf;            /* (max_gap + 2, 64) X1 last, Z, X2 first, raw */
    float *zp;            /* (max_gap + 2, 63) their positions */
    float *hz;            /* (max_gap, 64) the Hermite fill, standardised */
    float *sm;            /* (2, 64) nn_residual_smooth scratch */
    int passes, taper;    /* residual smoothing, nn_runtime_set_smoothing */
    float *mem;           /* the one block behind the buffers, owned */
};

void nn_runtime_free(nn_runtime *rt)
{
    if (!rt) return;
    nn_connector_free(&rt->c);
    nn_sidecar_free(&rt->sc);
    free(rt->mem);
    free(rt);
}

int nn_runtime_load(nn_runtime **out, const char *pnm_path, pnb_err *err)
{
    *out = NULL;
    nn_runtime *rt = calloc(1, sizeof *rt);
    if (!rt) return pnb_err_set(err, "%s: out of memory", pnm_path);
    if (nn_model_load(pnm_path, 1, &rt->c, &rt->sc, err) < 0) {
        free(rt);
        return -1;
    }
    const nn_conn_config *cfg = &rt->c.cfg;
    rt->R = (double)cfg->rate;
    rt->ctx = cfg->context;
    rt->min_gap = cfg->min_gap < 1 ? 1 : cfg->min_gap;
    rt->max_gap = cfg->max_gap;
    if (!(rt->R > 0.0) || rt->ctx < 2 || rt->max_gap < rt->min_gap) {
        pnb_err_set(err, "%s: model rate %d, context %d or gaps %d..%d unusable", pnm_path,
                    cfg->rate, cfg->context, cfg->min_gap, cfg->max_gap);
        nn_runtime_free(rt);
        return -1;
    }
    size_t W = (size_t)(2 * rt->ctx + rt->max_gap), G = (size_t)(rt->max_gap + 2);
    size_t nc = (size_t)rt->ctx * NN_FEAT;
    size_t n = W * NJ3 + 4 * nc + G * NN_FEAT + G * NJ3 + (size_t)rt->max_gap * NN_FEAT
               + 2 * NN_FEAT;
    rt->mem = malloc(n * sizeof *rt->mem);
    if (!rt->mem) {
        nn_runtime_free(rt);
        return pnb_err_set(err, "%s: out of memory", pnm_path);
    }
    float *p = rt->mem;
    rt->pos = p, p += W * NJ3;
    rt->f1 = p, p += nc;
    rt->f2 = p, p += nc;
    rt->s1 = p, p += nc;
    rt->s2 = p, p += nc;
    rt->zf = p, p += G * NN_FEAT;
    rt->zp = p, p += G * NJ3;
    rt->hz = p, p += (size_t)rt->max_gap * NN_FEAT;
    rt->sm = p;
    rt->passes = NN_RUNTIME_SMOOTH_PASSES;
    rt->taper = NN_RUNTIME_TAPER_FRAMES;
    *out = rt;
    return 0;
}

void nn_runtime_info(const nn_runtime *rt, double *model_rate, int *context, int *min_gap,
                     int *max_gap)
{
    if (model_rate) *model_rate = rt->R;
    if (context) *context = rt->ctx;
    if (min_gap) *min_gap = rt->min_gap;
    if (max_gap) *max_gap = rt->max_gap;
}

/* Why the residual is filtered (step 3b, model/infer.h).  The raw
 * connector wiggles from frame to frame: `pnbridge eval --model
 * model/default.pnm --data <bandai-namco-1>/data --map bandai-namco` (34
 * validation clips, 30 fps, gaps 5 / 15 / 30) gave it a jerk of 197 / 135
 * / 98 m/s^3 against the truth's 88 / 84 / 82 and Hermite's 56 / 16 / 4.
 * Connector MPJPE cm, L2P, jerk, join cm/frame per gap 5 | 15 | 30, by
 * passes and taper (taper applied first):
 *   0 0  0.57 .280 197 .081 | 2.25 1.051 135 .144 | 5.00 1.893 98 .236
 *   2 0  0.53 .265  96 .076 | 2.22 1.048  66 .161 | 4.97 1.886 46 .276
 *   4 0  0.51 .259  90 .071 | 2.22 1.059  55 .181 | 4.96 1.882 38 .309
 *   4 3  0.48 .247  84 .057 | 2.23 1.087  56 .145 | 4.94 1.878 39 .258
 *   8 3  0.48 .247  84 .058 | 2.25 1.117  46 .181 | 4.93 1.883 32 .316
 *  16 0  0.48 .248  83 .058 | 2.31 1.177  41 .216 | 4.93 1.900 27 .383
 * (Hermite 0.41 .228 | 2.50 1.450 | 5.90 2.609.)  Filtering also lowers
 * the error: the wiggle is noise.  More passes keep lowering the jerk, but
 * past about 4 the gap-15 error and the join jump grow; the taper brings
 * the join back to the raw connector's.  Taper after the filter instead
 * (3 passes, taper 1: jerk 102 / 70 / 48) bends the curve near the ends. */
void nn_residual_smooth(float *z, const float *base, int n, int C, int passes, int taper,
                        float *scratch)
{
    if (n < 1 || (passes <= 0 && taper <= 0)) return;
    size_t N = (size_t)n * (size_t)C;
    for (size_t j = 0; j < N; j++) z[j] -= base[j];
    /* The taper first: the residual fades in from each join, towards the
     * base's join velocity (Hermite: the context's own); the filter then
     * rounds the window's corners off. */
    for (int i = 0; i < n && taper > 0; i++) {
        int d = i + 1 < n - i ? i + 1 : n - i;
        if (d > taper) continue;
        double s = sin(M_PI * (double)d / (2.0 * (double)(taper + 1)));
        float w = (float)(s * s);
        float *r = z + (size_t)i * (size_t)C;
        for (int c = 0; c < C; c++) r[c] *= w;
    }
    /* [1 2 1] / 4 in place, one frame at a time: prev keeps the frame
     * before i as it was before this pass, the zero residual at the first
     * join to start with. */
    float *prev = scratch, *cur = scratch + C;
    for (int p = 0; p < passes; p++) {
        memset(prev, 0, (size_t)C * sizeof *prev);
        for (int i = 0; i < n; i++) {
            float *r = z + (size_t)i * (size_t)C;
            const float *next = i + 1 < n ? r + C : NULL;
            memcpy(cur, r, (size_t)C * sizeof *cur);
            for (int c = 0; c < C; c++)
                r[c] = 0.25f * prev[c] + 0.5f * cur[c] + (next ? 0.25f * next[c] : 0.0f);
            float *t = prev;
            prev = cur, cur = t;
        }
    }
    for (size_t j = 0; j < N; j++) z[j] += base[j];
}

int nn_runtime_set_smoothing(nn_runtime *rt, int passes, int taper, pnb_err *err)
{
    if (passes < 0 || passes > NN_RUNTIME_MAX_SMOOTH || taper < 0
        || taper > NN_RUNTIME_MAX_SMOOTH)
        return pnb_err_set(err, "smoothing: passes %d and taper %d must be in 0..%d", passes,
                           taper, NN_RUNTIME_MAX_SMOOTH);
    rt->passes = passes;
    rt->taper = taper;
    return 0;
}

void nn_runtime_smoothing(const nn_runtime *rt, int *passes, int *taper)
{
    if (passes) *passes = rt->passes;
    if (taper) *taper = rt->taper;
}

static int rate_ok(double rate)
{
    return rate > 0.0 && isfinite(rate) && rate < 1e6;
}

int nn_runtime_context_frames(const nn_runtime *rt, double rate)
{
    if (!rate_ok(rate)) return -1;
    /* X1 spans (ctx - 1) model frames back from x1's last frame; the 1e-9
     * keeps an exact multiple (120 / 30 * 9 = 36) from rounding up. */
    return (int)ceil((double)(rt->ctx - 1) * rate / rt->R - 1e-9) + 1;
}

/* The model gap of a stream gap, before the min_gap clamp. */
static long model_gap(const nn_runtime *rt, int gap, double rate)
{
    return lround((double)gap * rt->R / rate);
}

int nn_runtime_max_gap(const nn_runtime *rt, double rate)
{
    if (!rate_ok(rate)) return -1;
    /* round(g R / r) <= max_gap holds for g below about (max_gap + 0.5) r
     * / R; step from just above that down to the exact limit. */
    int g = (int)floor(((double)rt->max_gap + 0.5) * rate / rt->R) + 1;
    while (g > 0 && model_gap(rt, g, rate) > rt->max_gap) g--;
    return g;
}

/* Index of the first non-finite value of n floats, or -1. */
static long first_bad(const float *v, size_t n)
{
    for (size_t i = 0; i < n; i++)
        if (!isfinite(v[i])) return (long)i;
    return -1;
}

int nn_runtime_connect(nn_runtime *rt, const float *x1, int n1, const float *x2, int n2,
                       double rate, int gap, float *z, pnb_err *err)
{
    if (!rate_ok(rate)) return pnb_err_set(err, "connect: rate %g fps is not positive", rate);
    if (!x1 || !x2 || !z) return pnb_err_set(err, "connect: NULL frames");
    int need = nn_runtime_context_frames(rt, rate), gmax = nn_runtime_max_gap(rt, rate);
    if (gap < 1) return pnb_err_set(err, "connect: gap of %d frames (at least 1)", gap);
    if (gap > gmax)
        return pnb_err_set(err, "connect: gap too long: %d frames at %g fps (at most %d, "
                           "%d model frames)", gap, rate, gmax, rt->max_gap);
    if (n1 < need || n2 < need)
        return pnb_err_set(err, "connect: too few context frames: x1 %d, x2 %d, need %d at %g fps",
                           n1, n2, need, rate);
    /* Only the frames the cubic can touch are read and checked. */
    int m1 = n1 < need + 2 ? n1 : need + 2, m2 = n2 < need + 2 ? n2 : need + 2;
    const float *t1 = x1 + (size_t)(n1 - m1) * NJ3;
    long bad = first_bad(t1, (size_t)m1 * NJ3);
    if (bad >= 0)
        return pnb_err_set(err, "connect: non-finite value in x1 frame %ld",
                           (long)(n1 - m1) + bad / NJ3);
    if ((bad = first_bad(x2, (size_t)m2 * NJ3)) >= 0)
        return pnb_err_set(err, "connect: non-finite value in x2 frame %ld", bad / NJ3);

    const int ctx = rt->ctx;
    long nzl = model_gap(rt, gap, rate);
    int nz = nzl < rt->min_gap ? rt->min_gap : (int)nzl;
    const double step = rate / rt->R; /* stream frames per model frame */

    /* 1. X1 and X2 at the model rate into the joined curve's ends. */
    float *P1 = rt->pos, *Pz = rt->pos + (size_t)ctx * NJ3, *P2 = Pz + (size_t)nz * NJ3;
    for (int i = 0; i < ctx; i++) {
        pnb_resample_at(t1, m1, NJ3, (double)(m1 - 1) - (double)(ctx - 1 - i) * step,
                        PNB_INTERP_CUBIC, P1 + (size_t)i * NJ3);
        pnb_resample_at(x2, m2, NJ3, (double)i * step, PNB_INTERP_CUBIC, P2 + (size_t)i * NJ3);
    }
    /* Exact ends, so the joins land on the given poses bit for bit. */
    memcpy(P1 + (size_t)(ctx - 1) * NJ3, t1 + (size_t)(m1 - 1) * NJ3, NJ3 * sizeof *P1);
    memcpy(P2, x2, NJ3 * sizeof *P2);

    const float *last = P1 + (size_t)(ctx - 1) * NJ3;
    double leg = pnb_leg_length(last);
    if (!(leg > 1e-3))
        return pnb_err_set(err, "connect: x1's last pose is degenerate (leg length %g cm)", leg);

    /* 3. Features, standardised, the connector, back to raw features. */
    if (pnb_features_from_positions(P1, ctx, leg, rt->f1, err) < 0 ||
        pnb_features_from_positions(P2, ctx, leg, rt->f2, err) < 0)
        return pnb_err_prefix(err, "connect");
    size_t nc = (size_t)ctx * NN_FEAT;
    memcpy(rt->s1, rt->f1, nc * sizeof *rt->s1);
    memcpy(rt->s2, rt->f2, nc * sizeof *rt->s2);
    nn_standardise(rt->s1, ctx, NN_FEAT, rt->sc.mean, rt->sc.std);
    nn_standardise(rt->s2, ctx, NN_FEAT, rt->sc.mean, rt->sc.std);
    float *zf = rt->zf;
    if (nn_connector_infer(&rt->c, rt->s1, rt->s2, nz, zf + NN_FEAT, err) < 0)
        return pnb_err_prefix(err, "connect");
    /* 3b. The residual over the Hermite fill the connector started from
     * (the same curve as its canvas, model/connector.h), smoothed. */
    if (rt->passes > 0 || rt->taper > 0) {
        nn_hermite_gap(rt->s1, rt->s2, ctx, nz, NN_FEAT, rt->hz);
        nn_residual_smooth(zf + NN_FEAT, rt->hz, nz, NN_FEAT, rt->passes, rt->taper, rt->sm);
    }
    nn_unstandardise(zf + NN_FEAT, nz, NN_FEAT, rt->sc.mean, rt->sc.std);

    /* 4. [X1 last, Z, X2 first] from X1's last root, pinned to X2's. */
    memcpy(zf, rt->f1 + (size_t)(ctx - 1) * NN_FEAT, NN_FEAT * sizeof *zf);
    memcpy(zf + (size_t)(nz + 1) * NN_FEAT, rt->f2, NN_FEAT * sizeof *zf);
    double h0[3] = {last[0], last[1], last[2]}, h1[3] = {P2[0], P2[1], P2[2]};
    double th0 = pnb_heading(last, 0.0), th1 = pnb_heading(P2, th0);
    nn_pin_root(zf, nz + 2, 0, nz + 1, leg, h0, th0, h1, th1);
    if (pnb_features_to_positions(zf, nz + 2, leg, h0, th0, rt->zp, err) < 0)
        return pnb_err_prefix(err, "connect");
    memcpy(Pz, rt->zp + NJ3, (size_t)nz * NJ3 * sizeof *Pz);
    if (first_bad(Pz, (size_t)nz * NJ3) >= 0)
        return pnb_err_set(err, "connect: the model produced a non-finite pose");

    /* 5. The gap's stream times on the joined curve, stretched from the
     * model gap's nz + 1 steps to the stream gap's gap + 1. */
    int W = 2 * ctx + nz;
    double scale = (double)(nz + 1) / (double)(gap + 1);
    for (int k = 0; k < gap; k++)
        pnb_resample_at(rt->pos, W, NJ3, (double)(ctx - 1) + (double)(k + 1) * scale,
                        PNB_INTERP_CUBIC, z + (size_t)k * NJ3);
    return 0;
}
