/* Tests of model/connector and model/window: the Hermite fill (exact on
 * linear motion, C0 at the joins, three entry points agreeing), the
 * layout helpers and standardisation, the whole connector gradient
 * against central finite differences on a tiny configuration with a
 * mixed-gap batch, per-window equivalence of mixed batches, the untrained
 * connector being exactly the Hermite fill, frozen versus fine-tuned first
 * layers, no allocation after the first step, bit-identical training for
 * one seed, and a smoke run on sums of sines where the trained connector
 * must beat Hermite interpolation on held-out windows.
 */
#include "model/connector.h"
#include "src/bvh/features.h"
#include "tests/support/check.h"
#include "tests/support/util.h"

#include <stdint.h>
#if defined(__GLIBC__)
#include <malloc.h>
#endif

/* A tiny configuration for gradient checks: every layer kind present. */
static nn_conn_config tiny_config(void)
{
    nn_conn_config c = nn_conn_defaults();
    c.m = 4;
    c.w0 = 5;
    c.n_hidden = 2;
    c.hidden_width[0] = 5;
    c.hidden_kernel[0] = 3;
    c.hidden_dilation[0] = 2;
    c.hidden_width[1] = 3;
    c.hidden_kernel[1] = 2;
    c.hidden_dilation[1] = 1;
    c.out_kernel = 3;
    c.out_dilation = 1;
    c.context = 3;
    c.min_gap = 1;
    c.max_gap = 5;
    c.max_batch = 3;
    return c;
}

/* ---- window helpers -------------------------------------------------------- */

static void test_hermite(void)
{
    enum { CTX = 4, NZ = 7, C = 5, T = 2 * CTX + NZ };
    float win[T * C], z[NZ * C], cm[C * T], fm[T * C];
    /* Linear motion: the one-frame tangents are exact, so is the fill. */
    for (int t = 0; t < T; t++)
        for (int c = 0; c < C; c++) win[t * C + c] = 0.5f * (float)c - 0.25f * (float)(t * (c + 1));
    memcpy(fm, win, sizeof win);
    for (int t = CTX; t < CTX + NZ; t++)
        for (int c = 0; c < C; c++) fm[t * C + c] = 1e6f; /* must be overwritten */
    nn_hermite_fill(fm, CTX, NZ, C);
    int bad = 0;
    for (int i = 0; i < T * C; i++)
        if (fabsf(fm[i] - win[i]) > 1e-5f) bad++;
    CHECK_INT(bad, 0);

    /* A curved signal: the three entry points agree, and the curve leaves
     * p0 and arrives at p1 continuously. */
    for (int t = 0; t < T; t++)
        for (int c = 0; c < C; c++)
            win[t * C + c] = sinf(0.3f * (float)t + (float)c) + 0.1f * (float)(t * t);
    nn_hermite_gap(win, win + (CTX + NZ) * C, CTX, NZ, C, z);
    memcpy(fm, win, sizeof win);
    nn_hermite_fill(fm, CTX, NZ, C);
    nn_pack_window(cm, win, T, C, T);
    nn_hermite_fill_cm(cm, T, CTX, NZ, C);
    float back[T * C];
    nn_unpack_window(back, cm, 0, T, C, T);
    bad = 0;
    for (int i = 0; i < NZ * C; i++) {
        if (z[i] != fm[CTX * C + i]) bad++;
        if (fabsf(back[CTX * C + i] - z[i]) > 1e-6f) bad++;
    }
    CHECK_INT(bad, 0);
    for (int c = 0; c < C; c++) {
        float p0 = win[(CTX - 1) * C + c], p1 = win[(CTX + NZ) * C + c];
        float step0 = fabsf(z[c] - p0), step1 = fabsf(p1 - z[(NZ - 1) * C + c]);
        float span = fabsf(p1 - p0) + 1.0f;
        CHECK_MSG(step0 < span && step1 < span, "channel %d jumps at a join", c);
    }
    /* Tangent continuity: the first gap step continues X1's velocity to
     * second order (z0 - p0 = v0 + O(1/D^2 curvature)). */
    float lin[T * C];
    for (int t = 0; t < T; t++)
        for (int c = 0; c < C; c++) lin[t * C + c] = (float)t * 2.0f;
    nn_hermite_fill(lin, CTX, NZ, C);
    CHECK_NEAR(lin[CTX * C] - lin[(CTX - 1) * C], 2.0f, 1e-5);

    /* pack pads with zeros */
    float pk[C * (T + 3)];
    for (size_t i = 0; i < PNB_ARRAY_LEN(pk); i++) pk[i] = 7.0f;
    nn_pack_window(pk, win, T, C, T + 3);
    CHECK(pk[T] == 0.0f && pk[T + 2] == 0.0f && pk[(T + 3) + T + 1] == 0.0f);
    CHECK(pk[1] == win[C]);
}

static void test_stats(void)
{
    enum { T = 100, C = 3 };
    float f[T * C], mean[C], sd[C];
    for (int t = 0; t < T; t++) {
        f[t * C + 0] = (float)(t % 2) * 2.0f + 1.0f; /* 1, 3: mean 2, std 1 */
        f[t * C + 1] = 5.0f;                         /* constant: std floored */
        f[t * C + 2] = (float)t;
    }
    nn_stats s;
    pnb_err err = {0};
    nn_stats_init(&s, C);
    CHECK(nn_stats_finish(&s, NN_STD_FLOOR, mean, sd, &err) < 0);
    nn_stats_add(&s, f, 60);
    nn_stats_add(&s, f + 60 * C, 40);
    CHECK(nn_stats_finish(&s, NN_STD_FLOOR, mean, sd, &err) == 0);
    CHECK_NEAR(mean[0], 2.0, 1e-6);
    CHECK_NEAR(sd[0], 1.0, 1e-6);
    CHECK_NEAR(mean[1], 5.0, 1e-6);
    CHECK_NEAR(sd[1], NN_STD_FLOOR, 1e-9);
    CHECK_NEAR(mean[2], 49.5, 1e-4);
    CHECK_NEAR(sd[2], sqrt((100.0 * 100.0 - 1.0) / 12.0), 1e-3);
    float g[T * C];
    memcpy(g, f, sizeof f);
    nn_standardise(g, T, C, mean, sd);
    CHECK_NEAR(g[0], -1.0, 1e-6);
    CHECK_NEAR(g[C], 1.0, 1e-6);
    nn_unstandardise(g, T, C, mean, sd);
    int bad = 0;
    for (int i = 0; i < T * C; i++)
        if (fabsf(g[i] - f[i]) > 1e-4f) bad++;
    CHECK_INT(bad, 0);
}

static void test_sampling(void)
{
    enum { C = NN_FEAT };
    float *a = tu_falloc(10 * C), *b = tu_falloc(30 * C);
    const float *seq[3] = {a, b, a};
    int len[3] = {10, 30, 4}; /* the third is too short for any window */
    nn_rng rng;
    nn_rng_seed(&rng, 12);
    int in_a = 0, bad = 0, start_b[21] = {0};
    enum { N = 22000 };
    for (int i = 0; i < N; i++) {
        const float *w = nn_window_pick(seq, len, 3, C, 10, &rng);
        if (w == a) in_a++;
        else if (w >= b && w <= b + 20 * C && (w - b) % C == 0) start_b[(w - b) / C]++;
        else bad++;
    }
    CHECK_INT(bad, 0);
    /* 1 start in a, 21 in b: each start ~1000 times */
    CHECK_MSG(in_a > 800 && in_a < 1200, "first sequence picked %d of %d times", in_a, N);
    int lo = N, hi = 0;
    for (int k = 0; k < 21; k++) {
        if (start_b[k] < lo) lo = start_b[k];
        if (start_b[k] > hi) hi = start_b[k];
    }
    CHECK_MSG(lo > 800 && hi < 1200, "starts in b picked %d..%d times", lo, hi);
    CHECK(nn_window_pick(seq, len, 3, C, 31, &rng) == NULL);
    uint32_t mx = 0;
    for (int i = 0; i < 1000; i++) {
        uint32_t v = nn_rng_below(&rng, 7);
        if (v > mx) mx = v;
    }
    CHECK_INT(mx, 6);

    /* batches: gaps in range, windows long enough, a seed replays */
    const float *w1[8], *w2[8];
    int z1[8], z2[8];
    pnb_err err = {0};
    nn_rng r1, r2;
    nn_rng_seed(&r1, 5);
    nn_rng_seed(&r2, 5);
    CHECK(nn_sample_connector_batch(seq, len, 3, 3, 2, 9, 8, w1, z1, &r1, &err) == 0);
    CHECK(nn_sample_connector_batch(seq, len, 3, 3, 2, 9, 8, w2, z2, &r2, &err) == 0);
    CHECK(memcmp(w1, w2, sizeof w1) == 0 && memcmp(z1, z2, sizeof z1) == 0);
    bad = 0;
    for (int i = 0; i < 8; i++) {
        if (z1[i] < 2 || z1[i] > 9) bad++;
        const float *base = w1[i] >= b ? b : a;
        int blen = base == b ? 30 : 10;
        if ((w1[i] - base) / C + 6 + z1[i] > blen) bad++;
    }
    CHECK_INT(bad, 0);
    CHECK(nn_sample_connector_batch(seq, len, 3, 3, 2, 30, 8, w1, z1, &r1, &err) < 0);
    CHECK(strstr(err.msg, "no sequence") != NULL);
    free(a);
    free(b);
}

/* ---- finite differences of the whole loss ----------------------------------- */

static double loss_d(nn_connector *c)
{
    nn_connector_forward(c);
    size_t n = (size_t)c->B * NN_FEAT * (size_t)c->T;
    double s = 0.0, sw = 0.0;
    for (size_t i = 0; i < n; i++) {
        double e = (double)c->pred[i] - (double)c->tgt[i];
        s += (double)c->wt[i] * e * e;
        sw += (double)c->wt[i];
    }
    /* The root drift term, written out as connector.h states it. */
    double drift = 0, norm = 0;
    for (int b = 0; b < c->B; b++) {
        norm += 4.0 * c->gap[b] * c->gap[b];
        for (int ch = 0; ch < 4; ch++) {
            int nz = c->gap[b];
            double E = 0, D = 0;
            size_t i0 = ((size_t)b * NN_FEAT + (size_t)ch) * (size_t)c->T
                        + (size_t)c->cfg.context;
            for (int k = 0; k < nz; k++) D += (double)c->pred[i0 + k] - (double)c->tgt[i0 + k];
            for (int k = 0; k < nz; k++) {
                E += (double)c->pred[i0 + k] - (double)c->tgt[i0 + k];
                /* pinned: minus the smoothstep share of the whole miss */
                double x = (double)(k + 1) / (double)(nz + 1);
                double Ep = c->cfg.root_loss_pinned ? E - (3 * x * x - 2 * x * x * x) * D : E;
                drift += Ep * Ep;
            }
        }
    }
    return s / sw + (double)c->cfg.root_loss * drift / norm;
}

static uint64_t relu_pattern(const nn_connector *c)
{
    uint64_t h = 1469598103934665603ull;
    for (int l = 0; l < c->n_layers - 1; l++) {
        size_t n = (size_t)c->B * (size_t)c->L[l].cout * (size_t)c->T;
        for (size_t i = 0; i < n; i++) h = (h ^ (c->L[l].a[i] > 0.0f)) * 1099511628211ull;
    }
    return h;
}

/* Windows of random features for a batch with gaps nz (B). */
static void random_windows(float *buf, const float **win, const int *nz, int B, int ctx,
                           nn_rng *rng)
{
    size_t off = 0;
    for (int b = 0; b < B; b++) {
        size_t n = (size_t)(2 * ctx + nz[b]) * NN_FEAT;
        nn_fill_uniform(buf + off, n, 1.0f, rng);
        win[b] = buf + off;
        off += n;
    }
}

/* Feature statistics for the connectors that need a root target. */
static void some_stats(float *mean, float *sd)
{
    for (int k = 0; k < NN_FEAT; k++) {
        mean[k] = 0.01f * (float)k;
        sd[k] = 0.5f + 0.02f * (float)k;
    }
}

static void check_gradient(int freeze, float root_loss, int weighted, int pinned, int hint)
{
    nn_conn_config cfg = tiny_config();
    cfg.freeze_first = freeze;
    cfg.root_hint = hint;
    cfg.root_loss = root_loss;
    cfg.root_loss_pinned = pinned;
    nn_connector c;
    pnb_err err = {0};
    CHECK_MSG(nn_connector_create(&c, &cfg, &err) == 0, "%s", err.msg);
    if (weighted) {
        float w[NN_FEAT];
        for (int ch = 0; ch < NN_FEAT; ch++) w[ch] = 0.25f + (float)(ch % 5);
        nn_connector_set_loss_weights(&c, w);
    }
    if (hint) {
        float mean[NN_FEAT], sd[NN_FEAT];
        some_stats(mean, sd);
        nn_connector_set_stats(&c, mean, sd);
    }
    nn_rng rng;
    nn_rng_seed(&rng, 77);
    nn_connector_init(&c, 1);
    /* Every tensor random, so that no path is switched off at zero. */
    nn_fill_uniform(c.p.params, c.p.total, 0.4f, &rng);
    enum { B = 3 };
    int nz[B] = {5, 2, 3};
    float *buf = tu_falloc((size_t)B * (2 * 3 + 5) * NN_FEAT);
    const float *win[B];
    random_windows(buf, win, nz, B, cfg.context, &rng);
    CHECK(nn_connector_set_batch(&c, win, nz, B, &err) == 0);
    CHECK_INT(c.T, 2 * 3 + 5);
    nn_params_zero_grad(&c.p);
    nn_connector_forward(&c);
    nn_connector_backward(&c);

    const float h = 2e-3f;
    int bad = 0, skipped = 0, tested = 0, frozen_bad = 0;
    double worst = 0.0;
    size_t first_trained = c.p.t[c.L[0].iw].offset, l0_end = c.p.t[c.iwm].offset;
    for (size_t i = 0; i < c.p.total; i++) {
        double an = (double)c.p.grads[i];
        if (freeze && i >= first_trained && i < l0_end) {
            if (an != 0.0) frozen_bad++;
            continue;
        }
        float *v = c.p.params + i, v0 = *v, vp = v0 + h, vm = v0 - h;
        *v = vp;
        double lp = loss_d(&c);
        uint64_t pp = relu_pattern(&c);
        *v = vm;
        double lm = loss_d(&c);
        uint64_t pm = relu_pattern(&c);
        *v = v0;
        if (pp != pm) {
            skipped++;
            continue;
        }
        double fd = (lp - lm) / ((double)vp - (double)vm);
        double r = fabs(fd - an) / fmax(fmax(fabs(fd), fabs(an)), 1e-3);
        if (r > worst) worst = r;
        tested++;
        if (r > 2e-2) {
            if (bad < 5) {
                int ti = 0;
                while (ti + 1 < c.p.count && c.p.t[ti + 1].offset <= i) ti++;
                fprintf(stderr, "  %s[%zu]: analytic %.7g fd %.7g\n", c.p.t[ti].name,
                        i - c.p.t[ti].offset, an, fd);
            }
            bad++;
        }
    }
    printf("connector gradient (%s first layer, root drift weight %g%s%s%s): %d of %zu "
           "components tested, %d skipped at kinks, worst rel %.3g\n",
           freeze ? "frozen" : "fine-tuned", (double)root_loss, pinned ? ", after the pin" : "",
           weighted ? ", channel weights" : "", hint ? ", root hint" : "", tested, c.p.total,
           skipped, worst);
    CHECK_INT(bad, 0);
    CHECK_INT(frozen_bad, 0);
    CHECK(tested > (int)(c.p.total - (freeze ? l0_end - first_trained : 0)) * 3 / 4);
    free(buf);
    nn_connector_free(&c);
}

static void test_gradient(void)
{
    check_gradient(0, 0.0f, 0, 0, 0);
    check_gradient(1, 0.0f, 0, 0, 0);
    check_gradient(1, 2.0f, 0, 0, 0);
    check_gradient(1, 0.0f, 1, 0, 0); /* channel loss weights */
    check_gradient(1, 2.0f, 0, 1, 0); /* the drift taken after the pin */
    check_gradient(0, 0.0f, 0, 0, 1); /* the root hint's mask filters */
}

/* ---- batch semantics ----------------------------------------------------------- */

static void test_mixed_batch_and_inference(void)
{
    nn_conn_config cfg = tiny_config();
    nn_connector c;
    pnb_err err = {0};
    CHECK(nn_connector_create(&c, &cfg, &err) == 0);
    nn_rng rng;
    nn_rng_seed(&rng, 8);
    nn_connector_init(&c, 2);

    /* Untrained, the connector is the Hermite fill, bit for bit. */
    enum { B = 3 };
    int nz[B] = {2, 5, 4};
    float *buf = tu_falloc((size_t)B * 11 * NN_FEAT);
    const float *win[B];
    random_windows(buf, win, nz, B, cfg.context, &rng);
    float z[5 * NN_FEAT], zh[5 * NN_FEAT];
    CHECK(nn_connector_infer(&c, win[1], win[1] + (3 + 5) * NN_FEAT, 5, z, &err) == 0);
    nn_hermite_gap(win[1], win[1] + (3 + 5) * NN_FEAT, 3, 5, NN_FEAT, zh);
    CHECK(memcmp(z, zh, sizeof z) == 0);
    float l = -1.0f, lh = -1.0f;
    CHECK(nn_connector_eval(&c, win, nz, B, &l, &lh, &err) == 0);
    CHECK(l == lh && l > 0.0f);

    /* Trained-looking weights: a mixed batch gives every window what it
     * gets alone, and inference agrees with the batch path. */
    nn_fill_uniform(c.p.params, c.p.total, 0.4f, &rng);
    nn_connector_set_batch(&c, win, nz, B, &err);
    nn_connector_forward(&c);
    float *mixed = tu_falloc((size_t)B * NN_FEAT * (size_t)c.T);
    memcpy(mixed, c.pred, (size_t)B * NN_FEAT * (size_t)c.T * sizeof *mixed);
    int Tm = c.T;
    double worst = 0.0;
    for (int b = 0; b < B; b++) {
        nn_connector_set_batch(&c, &win[b], &nz[b], 1, &err);
        nn_connector_forward(&c);
        for (int ch = 0; ch < NN_FEAT; ch++)
            for (int t = 0; t < c.T; t++) {
                double d = fabs((double)c.pred[(size_t)ch * (size_t)c.T + (size_t)t]
                                - (double)mixed[((size_t)b * NN_FEAT + (size_t)ch) * (size_t)Tm
                                                + (size_t)t]);
                if (d > worst) worst = d;
            }
        float zi[5 * NN_FEAT], zb[5 * NN_FEAT];
        nn_unpack_window(zb, c.pred, 3, nz[b], NN_FEAT, c.T);
        nn_connector_infer(&c, win[b], win[b] + (3 + nz[b]) * NN_FEAT, nz[b], zi, &err);
        CHECK(memcmp(zi, zb, (size_t)nz[b] * NN_FEAT * sizeof(float)) == 0);
    }
    CHECK_MSG(worst < 1e-5, "mixed batch differs from single windows by %g", worst);
    /* the context frames pass through untouched */
    CHECK(c.pred[0] == win[B - 1][0] && c.pred[c.T - 1] == win[B - 1][(size_t)(c.T - 1) * NN_FEAT]);

    /* Batch inference: windows of one gap length in one pass give what
     * each gives alone. */
    {
        int g = 4;
        const float *x1s[B], *x2s[B];
        float zb[B][5 * NN_FEAT], zi[5 * NN_FEAT], *zs[B];
        for (int b = 0; b < B; b++) {
            x1s[b] = win[b];
            x2s[b] = win[b] + (size_t)(3 + 1) * NN_FEAT; /* any frames will do */
            zs[b] = zb[b];
        }
        CHECK(nn_connector_infer_batch(&c, B, x1s, x2s, g, NULL, zs, &err) == 0);
        double wb = 0.0;
        for (int b = 0; b < B; b++) {
            CHECK(nn_connector_infer(&c, x1s[b], x2s[b], g, zi, &err) == 0);
            for (int i = 0; i < g * NN_FEAT; i++) wb = fmax(wb, fabs((double)zi[i] - (double)zb[b][i]));
        }
        CHECK_MSG(wb < 1e-5, "batch inference differs from single windows by %g", wb);
        CHECK(nn_connector_infer_batch(&c, 0, x1s, x2s, g, NULL, zs, &err) < 0);
        CHECK(nn_connector_infer_batch(&c, B + 1, x1s, x2s, g, NULL, zs, &err) < 0);
        CHECK(strstr(err.msg, "windows at once") != NULL);
    }

    int bad_nz[1] = {6};
    CHECK(nn_connector_set_batch(&c, win, bad_nz, 1, &err) < 0);
    CHECK(strstr(err.msg, "gap of 6") != NULL);
    CHECK(nn_connector_infer(&c, win[0], win[0], 0, z, &err) < 0);
    CHECK(nn_connector_set_batch(&c, win, nz, 4, &err) < 0);
    free(mixed);
    free(buf);
    nn_connector_free(&c);
}

/* Channel loss weights: the gap loss is sum_ch w_ch sum_gap e^2 over
 * sum_ch w_ch * gap frames, computed here from pred and the windows
 * themselves; the gradient check holds with them; the position weights
 * follow std^2. */
static void test_loss_weights(void)
{
    nn_conn_config cfg = tiny_config();
    nn_connector c;
    pnb_err err = {0};
    CHECK(nn_connector_create(&c, &cfg, &err) == 0);
    nn_rng rng;
    nn_rng_seed(&rng, 21);
    nn_connector_init(&c, 5);
    nn_fill_uniform(c.p.params, c.p.total, 0.4f, &rng);
    float w[NN_FEAT];
    for (int ch = 0; ch < NN_FEAT; ch++) w[ch] = (float)(ch % 7) * 0.5f; /* some 0 */
    nn_connector_set_loss_weights(&c, w);
    enum { B = 2 };
    int nz[B] = {3, 5};
    float *buf = tu_falloc((size_t)B * 11 * NN_FEAT);
    const float *win[B];
    random_windows(buf, win, nz, B, cfg.context, &rng);
    CHECK(nn_connector_set_batch(&c, win, nz, B, &err) == 0);
    float l = nn_connector_forward(&c);
    double s = 0.0, sw = 0.0;
    for (int b = 0; b < B; b++)
        for (int t = 0; t < nz[b]; t++)
            for (int ch = 0; ch < NN_FEAT; ch++) {
                double pr = c.pred[((size_t)b * NN_FEAT + (size_t)ch) * (size_t)c.T
                                   + (size_t)(cfg.context + t)];
                double tr = win[b][(size_t)(cfg.context + t) * NN_FEAT + (size_t)ch];
                s += (double)w[ch] * (pr - tr) * (pr - tr);
                sw += (double)w[ch];
            }
    CHECK_NEAR(l, s / sw, 1e-5 * (s / sw));
    free(buf);
    nn_connector_free(&c);

    float sd[NN_FEAT], pw[NN_FEAT];
    for (int ch = 0; ch < NN_FEAT; ch++) sd[ch] = ch < 4 ? 9.0f : (ch % 2 ? 1.0f : 3.0f);
    nn_connector_position_weights(sd, pw);
    /* joint channels: std^2 1 and 9, mean 5 -> 0.2 and 1.8; root: 1 */
    CHECK_NEAR(pw[0], 1.0, 0);
    CHECK_NEAR(pw[3], 1.0, 0);
    CHECK_NEAR(pw[5], 0.2, 1e-6);
    CHECK_NEAR(pw[4], 1.8, 1e-6);
}

/* cfg.rel_eps: the training loss is the windows' losses weighted by
 * nz_b / (h_b + eps), h_b the window's Hermite loss. */
static void test_relative_loss(void)
{
    nn_conn_config cfg = tiny_config();
    nn_connector c;
    pnb_err err = {0};
    CHECK(nn_connector_create(&c, &cfg, &err) == 0);
    nn_rng rng;
    nn_rng_seed(&rng, 33);
    nn_connector_init(&c, 7);
    nn_fill_uniform(c.p.params, c.p.total, 0.4f, &rng);
    enum { B = 3 };
    int nz[B] = {3, 5, 4};
    float *buf = tu_falloc((size_t)B * 11 * NN_FEAT);
    const float *win[B];
    random_windows(buf, win, nz, B, cfg.context, &rng);
    /* Window 1 barely moves: its Hermite loss is tiny, so it must weigh
     * far more than its share of the plain loss. */
    float *still = buf + (size_t)(2 * cfg.context + nz[0]) * NN_FEAT; /* win[1] */
    for (int i = 0; i < (2 * cfg.context + nz[1]) * NN_FEAT; i++)
        still[i] = 0.3f + 0.001f * still[i];
    CHECK(nn_connector_set_batch(&c, win, nz, B, &err) == 0);
    float plain = nn_connector_forward(&c);
    const double eps = 0.05;
    size_t n = NN_FEAT * (size_t)c.T;
    double num = 0, den = 0, wsmall = 0, wall = 0;
    for (int b = 0; b < B; b++) {
        double sse = 0, herm = 0, W = 0;
        for (size_t i = b * n; i < (b + 1) * n; i++) {
            double e = (double)c.pred[i] - (double)c.tgt[i];
            double h = (double)c.x[i] - (double)c.tgt[i], w = (double)c.wt[i];
            sse += w * e * e;
            herm += w * h * h;
            W += w;
        }
        double s = 1.0 / (herm / W + eps);
        num += s * sse;
        den += s * W;
        if (b == 1) wsmall = s * W;
        wall += s * W;
    }
    c.cfg.rel_eps = (float)eps;
    c.cfg.adam.lr = 0.0f; /* the loss of the step, the weights kept */
    float rel;
    CHECK(nn_connector_train_step(&c, win, nz, B, &rel, &err) == 0);
    CHECK_NEAR(rel, num / den, 1e-5 * (num / den));
    CHECK(fabs((double)rel - (double)plain) > 1e-3 * (double)plain);
    /* window 1 has 5 of 12 gap frames, and over 9 in 10 of the weight */
    CHECK(wsmall / wall > 0.9);
    /* off: the plain loss again */
    c.cfg.rel_eps = 0.0f;
    CHECK(nn_connector_train_step(&c, win, nz, B, &rel, &err) == 0);
    CHECK_NEAR(rel, plain, 1e-6 * (double)plain);
    free(buf);
    nn_connector_free(&c);
}

/* ---- synthetic motion ------------------------------------------------------------ */

/* Motion-like synthetic features: four latent rhythms (0.5, 0.9, 1.4 and
 * 2 Hz at 30 fps) with random amplitude and phase per window, mixed into
 * the 64 channels by one fixed random matrix, the way joints move
 * together.  Smooth and predictable from the context, but curved enough
 * over a long gap that the Hermite curve from the end tangents misses. */
static void synth_window(float *w, int T, nn_rng *rng)
{
    static float mix[NN_FEAT][4];
    static int ready;
    static const float fr[4] = {0.5f, 0.9f, 1.4f, 2.0f};
    if (!ready) {
        nn_rng r;
        nn_rng_seed(&r, 9);
        for (int c = 0; c < NN_FEAT; c++)
            for (int k = 0; k < 4; k++) mix[c][k] = 2.0f * nn_rng_uniform(&r) - 1.0f;
        ready = 1;
    }
    float amp[4], ph[4];
    for (int k = 0; k < 4; k++) {
        amp[k] = 0.3f + 0.7f * nn_rng_uniform(rng);
        ph[k] = 6.2831853f * nn_rng_uniform(rng);
    }
    for (int t = 0; t < T; t++) {
        float lat[4];
        for (int k = 0; k < 4; k++)
            lat[k] = amp[k] * sinf(6.2831853f * fr[k] * (float)t / 30.0f + ph[k]);
        for (int c = 0; c < NN_FEAT; c++) {
            float v = 0.0f;
            for (int k = 0; k < 4; k++) v += mix[c][k] * lat[k];
            w[(size_t)t * NN_FEAT + (size_t)c] = v;
        }
    }
}

static nn_conn_config small_config(void)
{
    nn_conn_config c = nn_conn_defaults();
    c.m = 64;
    c.w0 = 15;
    c.hidden_width[0] = 64;
    c.hidden_width[1] = 64;
    c.max_gap = 20;
    c.max_batch = 16;
    return c;
}

/* Trains steps [first, first + steps) on deterministic synthetic batches
 * (the batch content depends on the step number only). */
static float train_steps(nn_connector *c, int first, int steps)
{
    int B = c->cfg.max_batch, ctx = c->cfg.context;
    size_t wl = (size_t)(2 * ctx + c->cfg.max_gap) * NN_FEAT;
    float *buf = tu_falloc((size_t)B * wl), loss = 0.0f;
    const float *win[NN_CONN_MAX_BATCH];
    int nz[NN_CONN_MAX_BATCH];
    pnb_err err = {0};
    for (int s = first; s < first + steps; s++) {
        nn_rng rng;
        nn_rng_seed(&rng, 1000u + (uint64_t)s);
        for (int b = 0; b < B; b++) {
            nz[b] = c->cfg.min_gap + (int)(nn_rng_u32(&rng)
                                           % (uint32_t)(c->cfg.max_gap - c->cfg.min_gap + 1));
            synth_window(buf + (size_t)b * wl, 2 * ctx + nz[b], &rng);
            win[b] = buf + (size_t)b * wl;
        }
        if (nn_connector_train_step(c, win, nz, B, &loss, &err) < 0) {
            fprintf(stderr, "train step: %s\n", err.msg);
            loss = -1.0f;
            break;
        }
    }
    free(buf);
    return loss;
}

static void test_freeze(void)
{
    nn_conn_config cfg = small_config();
    nn_ae_config acfg = nn_ae_defaults();
    acfg.m = cfg.m;
    acfg.w0 = cfg.w0;
    acfg.max_batch = 1;
    acfg.max_frames = 8;
    nn_ae ae;
    pnb_err err = {0};
    CHECK(nn_ae_create(&ae, &acfg, &err) == 0);
    nn_ae_init(&ae, 5);
    size_t nw = (size_t)cfg.m * NN_FEAT * (size_t)cfg.w0, nb = (size_t)cfg.m;
    for (int freeze = 0; freeze <= 1; freeze++) {
        cfg.freeze_first = freeze;
        nn_connector c;
        CHECK(nn_connector_create(&c, &cfg, &err) == 0);
        CHECK(nn_connector_from_ae(&c, &ae, 9, &err) == 0);
        const float *l0w = nn_params_get(&c.p, c.L[0].iw), *l0b = nn_params_get(&c.p, c.L[0].ib);
        CHECK(memcmp(l0w, ae.w0, nw * sizeof(float)) == 0);
        train_steps(&c, 0, 5);
        int w_same = memcmp(l0w, ae.w0, nw * sizeof(float)) == 0;
        int b_same = memcmp(l0b, ae.b0, nb * sizeof(float)) == 0;
        CHECK_INT(w_same, freeze);
        CHECK_INT(b_same, freeze);
        /* ae.* is the filter bank as the autoencoder left it, always */
        CHECK(memcmp(nn_params_get(&c.p, 0), ae.w0, nw * sizeof(float)) == 0);
        CHECK(memcmp(nn_params_get(&c.p, 1), ae.b0, nb * sizeof(float)) == 0);
        /* the mask weights train either way */
        const float *wm = nn_params_get(&c.p, c.iwm);
        double s = 0.0;
        for (size_t i = 0; i < c.p.t[c.iwm].size; i++) s += fabs((double)wm[i]);
        CHECK_MSG(s > 0.0, "l0.wm did not train (freeze %d)", freeze);
        nn_connector_free(&c);
    }
    acfg.m = 32;
    nn_ae ae2;
    nn_connector c;
    CHECK(nn_ae_create(&ae2, &acfg, &err) == 0);
    CHECK(nn_connector_create(&c, &cfg, &err) == 0);
    CHECK(nn_connector_from_ae(&c, &ae2, 1, &err) < 0);
    CHECK(strstr(err.msg, "m = 32") != NULL);
    nn_connector_free(&c);
    nn_ae_free(&ae2);
    nn_ae_free(&ae);
}

/* The largest |change| of tensor i between before (a copy of the block)
 * and now. */
static double max_step(const nn_connector *c, const float *before, int i)
{
    const nn_tensor *t = &c->p.t[i];
    double m = 0.0;
    for (size_t q = 0; q < t->size; q++) {
        double d = fabs((double)c->p.params[t->offset + q] - (double)before[t->offset + q]);
        m = d > m ? d : m;
    }
    return m;
}

/* A fine-tuned l0 steps at first_lr_scale times Adam's rate (pnbridge
 * train --l0-lr), the rest at the rate.  Adam's first step moves every
 * weight with a clear gradient by the rate itself (m / sqrt(v) = +-1), so
 * the largest step of each tensor is its rate. */
static void test_first_layer_rate(void)
{
    nn_conn_config cfg = small_config();
    cfg.freeze_first = 0;
    const float scales[] = {1.0f, 0.1f};
    for (int k = 0; k < 2; k++) {
        cfg.first_lr_scale = scales[k];
        nn_connector c;
        pnb_err err = {0};
        CHECK(nn_connector_create(&c, &cfg, &err) == 0);
        nn_connector_init(&c, 3);
        /* A nonzero output layer, so that every layer gets a gradient. */
        float *ow = nn_params_get(&c.p, c.L[c.n_layers - 1].iw);
        for (size_t q = 0; q < c.p.t[c.L[c.n_layers - 1].iw].size; q++)
            ow[q] = 0.01f * (float)((int)(q % 7) - 3);
        float *before = tu_falloc(c.p.total);
        memcpy(before, c.p.params, c.p.total * sizeof *before);
        CHECK(train_steps(&c, 0, 1) > 0.0f);
        double lr = (double)cfg.adam.lr;
        double w0 = max_step(&c, before, c.L[0].iw), b0 = max_step(&c, before, c.L[0].ib);
        double wm = max_step(&c, before, c.iwm), w1 = max_step(&c, before, c.L[1].iw);
        double sk = (double)scales[k];
        CHECK_MSG(fabs(w0 / lr - sk) < 0.02 * sk, "l0.w step %g, rate %g x %g", w0, lr, sk);
        CHECK_MSG(b0 <= 1.0001 * sk * lr && b0 > 0.5 * sk * lr, "l0.b step %g, rate %g x %g",
                  b0, lr, sk);
        CHECK_MSG(fabs(wm / lr - 1.0) < 0.02 && fabs(w1 / lr - 1.0) < 0.02,
                  "l0.wm step %g, l1.w step %g, rate %g", wm, w1, lr);
        /* ae.* never moves */
        CHECK(max_step(&c, before, 0) == 0.0 && max_step(&c, before, 1) == 0.0);
        free(before);
        nn_connector_free(&c);
    }
}

static void test_no_alloc_and_determinism(void)
{
    nn_conn_config cfg = small_config();
    nn_connector a, b;
    pnb_err err = {0};
    CHECK(nn_connector_create(&a, &cfg, &err) == 0);
    CHECK(nn_connector_create(&b, &cfg, &err) == 0);
    nn_connector_init(&a, 3);
    nn_connector_init(&b, 3);
    float *ptrs[] = {a.p.params, a.p.grads, a.x, a.pred, a.L[0].a, a.L[1].a, a.work, a.mem};
    train_steps(&a, 0, 1);
    /* The batch generator allocates, so count around the steps alone. */
    int B = cfg.max_batch, ctx = cfg.context;
    size_t wl = (size_t)(2 * ctx + cfg.max_gap) * NN_FEAT;
    float *buf = tu_falloc((size_t)B * wl);
    const float *win[16];
    int nz[16];
    nn_rng rng;
    nn_rng_seed(&rng, 4);
    for (int i = 0; i < B; i++) {
        nz[i] = 4 + i;
        synth_window(buf + (size_t)i * wl, 2 * ctx + nz[i], &rng);
        win[i] = buf + (size_t)i * wl;
    }
    int rc = 0;
#if defined(__GLIBC__) && defined(__GLIBC_PREREQ)
#if __GLIBC_PREREQ(2, 33)
    struct mallinfo2 before = mallinfo2();
    for (int s = 0; s < 5; s++) rc |= nn_connector_train_step(&a, win, nz, B, NULL, &err);
    float z[20 * NN_FEAT];
    rc |= nn_connector_infer(&a, win[0], win[0] + (ctx + nz[0]) * NN_FEAT, nz[0], z, &err);
    struct mallinfo2 after = mallinfo2();
    CHECK_INT(after.uordblks, before.uordblks);
    CHECK_INT(after.hblkhd, before.hblkhd);
#endif
#endif
    CHECK_INT(rc, 0);
    float *ptrs2[] = {a.p.params, a.p.grads, a.x, a.pred, a.L[0].a, a.L[1].a, a.work, a.mem};
    CHECK(memcmp(ptrs, ptrs2, sizeof ptrs) == 0);
    free(buf);

    /* Same seed, same batches, same threads: bit-identical weights. */
    nn_connector_init(&a, 3);
    train_steps(&a, 0, 2);
    train_steps(&a, 2, 4);
    train_steps(&b, 0, 6);
    CHECK_INT(a.p.step, 6);
    CHECK(memcmp(a.p.params, b.p.params, a.p.total * sizeof(float)) == 0);
    nn_connector_init(&b, 4);
    train_steps(&b, 0, 6);
    CHECK(memcmp(a.p.params, b.p.params, a.p.total * sizeof(float)) != 0);
    nn_connector_free(&a);
    nn_connector_free(&b);
}

static void test_config_errors(void)
{
    nn_connector c;
    pnb_err err = {0};
    nn_conn_config cfg = nn_conn_defaults();
    cfg.min_gap = 31;
    CHECK(nn_connector_create(&c, &cfg, &err) < 0);
    CHECK(strstr(err.msg, "gap range") != NULL);
    cfg = nn_conn_defaults();
    cfg.n_hidden = NN_CONN_MAX_HIDDEN + 1;
    CHECK(nn_connector_create(&c, &cfg, &err) < 0);
    cfg = nn_conn_defaults();
    cfg.hidden_dilation[1] = 0;
    CHECK(nn_connector_create(&c, &cfg, &err) < 0);
    CHECK(strstr(err.msg, "hidden layer 2") != NULL);
    nn_connector_free(&c);
    cfg = nn_conn_defaults();
    CHECK(nn_connector_create(&c, &cfg, &err) == 0);
    /* ae.* (m*64*w0 + m), l0 the same plus l0.wm (m*w0), two hidden
     * layers, out */
    size_t want = 2 * (256 * 64 * 25 + 256) + 256 * 25 + (128 * 256 * 5 + 128)
                  + (128 * 128 * 5 + 128) + (64 * 128 * 3 + 64);
    CHECK_INT(nn_connector_param_count(&c), want);
    CHECK_INT(c.p.count, 11);
    nn_connector_free(&c);
}

/* ---- smoke training ---------------------------------------------------------------- */

static void test_smoke(void)
{
    nn_conn_config cfg = small_config();
    cfg.adam.lr = 1e-3f;
    nn_connector c;
    pnb_err err = {0};
    CHECK(nn_connector_create(&c, &cfg, &err) == 0);
    nn_connector_init(&c, 1);
    enum { STEPS = 400, HELD = 16 };
    int ctx = cfg.context;
    size_t wl = (size_t)(2 * ctx + cfg.max_gap) * NN_FEAT;
    float *held = tu_falloc((size_t)HELD * wl);
    const float *hw[HELD];
    int hz[HELD];
    nn_rng rng;
    nn_rng_seed(&rng, 555); /* not a training seed (1000 + step) */
    for (int i = 0; i < HELD; i++) {
        hz[i] = cfg.min_gap + i % (cfg.max_gap - cfg.min_gap + 1);
        synth_window(held + (size_t)i * wl, 2 * ctx + hz[i], &rng);
        hw[i] = held + (size_t)i * wl;
    }
    float l0 = 0.0f, h0 = 0.0f, l1 = 0.0f, h1 = 0.0f;
    nn_connector_eval(&c, hw, hz, HELD, &l0, &h0, &err);
    float last = train_steps(&c, 0, STEPS);
    nn_connector_eval(&c, hw, hz, HELD, &l1, &h1, &err);
    printf("connector smoke: held-out gap mse %.4f (Hermite %.4f) -> %.4f after %d steps "
           "(last training loss %.4f)\n", (double)l0, (double)h0, (double)l1, STEPS,
           (double)last);
    CHECK(l0 == h0);
    CHECK(h1 == h0);
    CHECK_MSG(l1 < 0.25f * h1, "connector %.4f vs Hermite %.4f on held-out windows",
              (double)l1, (double)h1);
    free(held);
    nn_connector_free(&c);
}

/* Root pinning: the canvas's gap root, integrated in raw units from X1's
 * last frame with X2's first as it is, lands on the target; the body
 * channels and the context are the plain canvas's; a pinning connector
 * refuses inference without its target or statistics. */
/* Two tiny connectors with the same seed, plain and with a root target
 * (pin_root or root_hint), and one batch of random windows laid out on
 * both; the second refuses the batch until it has its statistics. */
enum { RP_B = 3 };
typedef struct root_pair {
    nn_connector plain, rt;
    int nz[RP_B];
    float *buf;
    const float *win[RP_B];
    float mean[NN_FEAT], sd[NN_FEAT];
    nn_rng rng;
} root_pair;

static void root_pair_setup(root_pair *r, int pin, int hint)
{
    nn_conn_config cfg = tiny_config();
    pnb_err err = {0};
    CHECK(nn_connector_create(&r->plain, &cfg, &err) == 0);
    cfg.pin_root = pin;
    cfg.root_hint = hint;
    CHECK(nn_connector_create(&r->rt, &cfg, &err) == 0);
    nn_connector_init(&r->plain, 3);
    nn_connector_init(&r->rt, 3);
    some_stats(r->mean, r->sd);
    nn_rng_seed(&r->rng, 9);
    const int nz[RP_B] = {5, 2, 4};
    memcpy(r->nz, nz, sizeof nz);
    r->buf = tu_falloc((size_t)RP_B * (2 * 3 + 5) * NN_FEAT);
    random_windows(r->buf, r->win, r->nz, RP_B, cfg.context, &r->rng);
    CHECK(nn_connector_set_batch(&r->rt, r->win, r->nz, RP_B, &err) < 0);
    CHECK(strstr(err.msg, "statistics") != NULL);
    nn_connector_set_stats(&r->rt, r->mean, r->sd);
    CHECK(nn_connector_set_batch(&r->rt, r->win, r->nz, RP_B, &err) == 0);
    CHECK(nn_connector_set_batch(&r->plain, r->win, r->nz, RP_B, &err) == 0);
}

static void root_pair_free(root_pair *r)
{
    free(r->buf);
    nn_connector_free(&r->plain);
    nn_connector_free(&r->rt);
}

static void test_pin_root(void)
{
    root_pair rp;
    root_pair_setup(&rp, 1, 0);
    nn_connector *pin = &rp.rt, *plain = &rp.plain;
    const float *const *win = rp.win;
    const int *nz = rp.nz;
    const float *mean = rp.mean, *sd = rp.sd;
    enum { B = RP_B };
    pnb_err err = {0};
    const nn_conn_config cfg = pin->cfg;
    int ctx = cfg.context, T = pin->T, body_same = 1;
    double worst = 0;
    for (int b = 0; b < B; b++) {
        float root[4];
        nn_connector_root_target(pin, win[b], nz[b], root);
        const float *x = pin->x + (size_t)b * NN_FEAT * (size_t)T;
        const float *y = plain->x + (size_t)b * NN_FEAT * (size_t)T;
        double h[3] = {0, 0, 0}, th = 0;
        for (int t = ctx; t <= ctx + nz[b]; t++) {
            double v[4];
            for (int k = 0; k < 4; k++)
                v[k] = (double)x[(size_t)k * (size_t)T + (size_t)t] * (double)sd[k] + (double)mean[k];
            th += v[3];
            h[0] += cos(th) * v[0] + sin(th) * v[2];
            h[1] += v[1];
            h[2] += -sin(th) * v[0] + cos(th) * v[2];
        }
        double e[4] = {h[0] - (double)root[0], h[1] - (double)root[1], h[2] - (double)root[2],
                       th - (double)root[3]};
        for (int k = 0; k < 4; k++)
            if (fabs(e[k]) > worst) worst = fabs(e[k]);
        for (int ch = 0; ch < NN_FEAT; ch++)
            for (int t = 0; t < 2 * ctx + nz[b]; t++) {
                int gap_root = ch < 4 && t >= ctx && t < ctx + nz[b];
                if (!gap_root && x[(size_t)ch * (size_t)T + (size_t)t] != y[(size_t)ch * (size_t)T + (size_t)t])
                    body_same = 0;
            }
    }
    printf("pin_root: the canvas root reaches the target within %.2e\n", worst);
    CHECK(worst < 1e-4);
    CHECK(body_same);
    float z[5 * NN_FEAT];
    CHECK(nn_connector_infer(pin, win[0], win[0] + (size_t)(ctx + 5) * NN_FEAT, 5, z, &err) < 0);
    CHECK(strstr(err.msg, "root target") != NULL);
    float root[4] = {0.1f, 0.0f, 0.4f, 0.2f};
    CHECK(nn_connector_infer_pinned(pin, win[0], win[0] + (size_t)(ctx + 5) * NN_FEAT, 5, root,
                                    z, &err) == 0);
    root_pair_free(&rp);
}

/* The root hint: the canvas is the plain one; rows 1..4 of the mask hold
 * the target's mean velocity over the gap, standardised, on the gap frames
 * only; the net's output follows the hint once its filters are not 0;
 * inference without the target is refused. */
static void test_root_hint(void)
{
    root_pair rp;
    root_pair_setup(&rp, 0, 1);
    nn_connector *hint = &rp.rt, *plain = &rp.plain;
    const float *const *win = rp.win;
    const int *nz = rp.nz;
    const float *mean = rp.mean, *sd = rp.sd;
    enum { B = RP_B };
    pnb_err err = {0};
    const nn_conn_config cfg = hint->cfg;
    CHECK_INT(nn_conn_mask_channels(&cfg), 1 + NN_CONN_HINTS);
    CHECK_INT(hint->p.t[hint->iwm].shape[1], 1 + NN_CONN_HINTS);
    CHECK(nn_connector_needs_root(hint) && !nn_connector_needs_root(plain));
    int ctx = cfg.context, T = hint->T, nmk = 1 + NN_CONN_HINTS;
    CHECK(memcmp(hint->x, plain->x, (size_t)B * NN_FEAT * (size_t)T * sizeof(float)) == 0);
    double worst = 0;
    int outside = 0, mask_same = 1;
    for (int b = 0; b < B; b++) {
        float root[4];
        nn_connector_root_target(hint, win[b], nz[b], root);
        const float *mk = hint->mk + (size_t)b * (size_t)nmk * (size_t)T;
        for (int t = 0; t < T; t++)
            if (mk[t] != plain->mk[(size_t)b * (size_t)T + (size_t)t]) mask_same = 0;
        for (int k = 0; k < NN_CONN_HINTS; k++) {
            double r = k == 3 ? pnb_wrap_angle((double)root[3]) : (double)root[k];
            double want = (r / (nz[b] + 1) - (double)mean[k]) / (double)sd[k];
            for (int t = 0; t < T; t++) {
                float v = mk[(size_t)(k + 1) * (size_t)T + (size_t)t];
                if (t >= ctx && t < ctx + nz[b]) worst = fmax(worst, fabs((double)v - want));
                else if (v != 0.0f) outside++;
            }
        }
    }
    printf("root hint: the hint channels hold the target's mean velocity within %.2e\n", worst);
    CHECK(worst < 1e-5);
    CHECK_INT(outside, 0);
    CHECK(mask_same);
    /* With filters on the hint, another target gives another fill. */
    nn_fill_uniform(hint->p.params, hint->p.total, 0.4f, &rp.rng);
    float z1[5 * NN_FEAT], z2[5 * NN_FEAT];
    const float *x2 = win[0] + (size_t)(ctx + 5) * NN_FEAT;
    float ra[4] = {0.1f, 0.0f, 0.4f, 0.2f}, rb[4] = {0.1f, 0.0f, 0.9f, 0.2f};
    CHECK(nn_connector_infer_pinned(hint, win[0], x2, 5, ra, z1, &err) == 0);
    CHECK(nn_connector_infer_pinned(hint, win[0], x2, 5, rb, z2, &err) == 0);
    CHECK(memcmp(z1, z2, sizeof z1) != 0);
    CHECK(nn_connector_infer(hint, win[0], x2, 5, z1, &err) < 0);
    CHECK(strstr(err.msg, "root target") != NULL);
    root_pair_free(&rp);
}

int main(void)
{
    nn_set_threads(1);
    test_hermite();
    test_stats();
    test_sampling();
    test_gradient();
    test_mixed_batch_and_inference();
    test_loss_weights();
    test_relative_loss();
    test_freeze();
    test_first_layer_rate();
    test_no_alloc_and_determinism();
    test_config_errors();
    test_smoke();
    test_pin_root();
    test_root_hint();
    return check_summary("test_connector");
}
