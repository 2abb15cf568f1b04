/* The connector: canvas layout, forward, backward, training step and
 * inference.  See connector.h for the model.
 *
 * Backward, for the loss L = mse(Z, T; weight M):
 *   dZ  = 2 M (Z - T) / sum(M)                  (nn_mse_backward)
 *   dR  = M .* dZ = dZ                          (Z = X + M .* R; the loss
 *                                                weight is M, so dZ is 0
 *                                                off the gap; X needs no
 *                                                gradient)
 *   out, hidden: conv backward into dW, db and the layer input's gradient,
 *        then through the ReLU (its output > 0; the zeroed padding frames
 *        have output 0, so they pass no gradient either);
 *   l0:  dW0, db0 from the canvas X (skipped when frozen), dWm from M; no
 *        input gradient.
 */
#include "model/connector.h"

#include "src/bvh/features.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

nn_conn_config nn_conn_defaults(void)
{
    nn_conn_config c;
    memset(&c, 0, sizeof c);
    c.m = 256;
    c.w0 = 25;
    c.n_hidden = 2;
    c.hidden_width[0] = 128;
    c.hidden_width[1] = 128;
    c.hidden_kernel[0] = 5;
    c.hidden_kernel[1] = 5;
    c.hidden_dilation[0] = 2;
    c.hidden_dilation[1] = 4;
    c.out_kernel = 3;
    c.out_dilation = 1;
    c.context = 10;
    c.min_gap = 4;
    c.max_gap = 30;
    c.rate = 30;
    c.max_batch = 16;
    c.freeze_first = 1;
    c.first_lr_scale = 1.0f;
    c.adam = nn_adam_defaults();
    return c;
}

int nn_conn_mask_channels(const nn_conn_config *cfg)
{
    return cfg->root_hint ? 1 + NN_CONN_HINTS : 1;
}

int nn_connector_needs_root(const nn_connector *c)
{
    return c->cfg.pin_root || c->cfg.root_hint;
}

static size_t align16(size_t n)
{
    return (n + 15u) & ~(size_t)15u;
}

static int check_config(const nn_conn_config *c, pnb_err *err)
{
    if (c->m < 1 || c->m > 4096 || c->w0 < 1 || c->w0 > 255)
        return pnb_err_set(err, "connector: m = %d, w0 = %d (1..4096, 1..255)", c->m,
                           c->w0);
    if (c->n_hidden < 0 || c->n_hidden > NN_CONN_MAX_HIDDEN)
        return pnb_err_set(err, "connector: %d hidden layers (0..%d)", c->n_hidden,
                           NN_CONN_MAX_HIDDEN);
    for (int i = 0; i < c->n_hidden; i++)
        if (c->hidden_width[i] < 1 || c->hidden_width[i] > 4096 || c->hidden_kernel[i] < 1
            || c->hidden_kernel[i] > 255 || c->hidden_dilation[i] < 1
            || c->hidden_dilation[i] > 64)
            return pnb_err_set(err, "connector: hidden layer %d: width %d, kernel %d, "
                               "dilation %d out of range", i + 1, c->hidden_width[i],
                               c->hidden_kernel[i], c->hidden_dilation[i]);
    if (c->out_kernel < 1 || c->out_kernel > 255 || c->out_dilation < 1
        || c->out_dilation > 64)
        return pnb_err_set(err, "connector: output kernel %d, dilation %d out of range",
                           c->out_kernel, c->out_dilation);
    if (c->context < 1 || c->context > 1000)
        return pnb_err_set(err, "connector: context %d frames (1..1000)", c->context);
    if (c->max_gap < 1 || c->max_gap > 10000 || c->min_gap < 1 || c->min_gap > c->max_gap)
        return pnb_err_set(err, "connector: gap range %d..%d frames invalid", c->min_gap,
                           c->max_gap);
    if (c->rate < 1 || c->rate > 1000)
        return pnb_err_set(err, "connector: rate %d fps (1..1000)", c->rate);
    if (c->max_batch < 1 || c->max_batch > NN_CONN_MAX_BATCH)
        return pnb_err_set(err, "connector: max_batch %d (1..%d)", c->max_batch,
                           NN_CONN_MAX_BATCH);
    return 0;
}

/* Registers "NAME.w" (cout, cin, K) and "NAME.b" (cout) for layer L. */
static int add_layer(nn_params *p, nn_conn_layer *L, const char *name, pnb_err *err)
{
    char nm[NN_NAME_MAX];
    int sw[3] = {L->cout, L->cin, L->K}, sb[1] = {L->cout};
    snprintf(nm, sizeof nm, "%s.w", name);
    if ((L->iw = nn_params_add(p, nm, 3, sw, err)) < 0) return -1;
    snprintf(nm, sizeof nm, "%s.b", name);
    if ((L->ib = nn_params_add(p, nm, 1, sb, err)) < 0) return -1;
    return 0;
}

static int create(nn_connector *c, const nn_conn_config *cfg, int train, pnb_err *err)
{
    memset(c, 0, sizeof *c);
    if (check_config(cfg, err) < 0) return -1;
    c->cfg = *cfg;
    c->n_layers = cfg->n_hidden + 2;
    c->max_frames = 2 * cfg->context + cfg->max_gap;
    nn_params *p = &c->p;
    nn_params_init(p);

    int sw[3] = {cfg->m, NN_FEAT, cfg->w0}, sb[1] = {cfg->m};
    int sm[3] = {cfg->m, nn_conn_mask_channels(cfg), cfg->w0};
    if (nn_params_add(p, "ae.w0", 3, sw, err) < 0 || nn_params_add(p, "ae.b0", 1, sb, err) < 0)
        goto fail;
    int cin = NN_FEAT;
    for (int i = 0; i < c->n_layers; i++) {
        nn_conn_layer *L = &c->L[i];
        char name[16];
        L->cin = cin;
        if (i == 0) {
            L->cout = cfg->m, L->K = cfg->w0, L->dil = 1;
            snprintf(name, sizeof name, "l0");
        } else if (i <= cfg->n_hidden) {
            L->cout = cfg->hidden_width[i - 1], L->K = cfg->hidden_kernel[i - 1];
            L->dil = cfg->hidden_dilation[i - 1];
            snprintf(name, sizeof name, "l%d", i);
        } else {
            L->cout = NN_FEAT, L->K = cfg->out_kernel, L->dil = cfg->out_dilation;
            snprintf(name, sizeof name, "out");
        }
        if (add_layer(p, L, name, err) < 0) goto fail;
        /* l0.wm right after l0.b: a frozen first layer is then the block
         * prefix up to l0.wm, and Adam runs over one contiguous tail. */
        if (i == 0 && (c->iwm = nn_params_add(p, "l0.wm", 3, sm, err)) < 0) goto fail;
        cin = L->cout;
    }
    if ((train ? nn_params_alloc(p, err) : nn_params_alloc_infer(p, err)) < 0) goto fail;
    c->adam_from = cfg->freeze_first ? p->t[c->iwm].offset : p->t[c->L[0].iw].offset;

    /* Buffers, all sized for max_batch windows of max_frames frames. */
    size_t bt = (size_t)cfg->max_batch * (size_t)c->max_frames;
    int wmax = NN_FEAT;
    size_t work = 0;
    for (int i = 0; i < c->n_layers; i++) {
        nn_conn_layer *L = &c->L[i];
        if (L->cout > wmax) wmax = L->cout;
        size_t w = nn_conv1d_work_floats(cfg->max_batch, L->cin, c->max_frames, L->cout,
                                         L->K);
        if (w > work) work = w;
    }
    size_t n64 = align16(bt * NN_FEAT), n1 = align16(bt * (size_t)nn_conn_mask_channels(cfg));
    size_t nm = align16(bt * (size_t)cfg->m);
    size_t np = align16(4 * (size_t)c->max_frames);
    size_t nd = align16(bt * (size_t)wmax), total = 4 * n64 + n1 + nm + 2 * nd
                                                    + align16(work) + np;
    for (int i = 0; i < c->n_layers; i++) total += align16(bt * (size_t)c->L[i].cout);
    void *mem = NULL;
    if (posix_memalign(&mem, 64, total * sizeof(float)) != 0) {
        pnb_err_set(err, "connector: out of memory (%zu MiB of activations)",
                    total * sizeof(float) >> 20);
        goto fail;
    }
    memset(mem, 0, total * sizeof(float));
    float *q = mem;
    c->mem = q;
    c->x = q; q += n64;
    c->tgt = q; q += n64;
    c->wt = q; q += n64;
    c->pred = q; q += n64;
    c->mk = q; q += n1;
    c->tmp = q; q += nm;
    c->d0 = q; q += nd;
    c->d1 = q; q += nd;
    for (int i = 0; i < c->n_layers; i++) {
        c->L[i].a = q;
        q += align16(bt * (size_t)c->L[i].cout);
    }
    c->work = q;
    q += align16(work);
    c->pin = q; /* last, so that the buffers before keep their places */
    for (int ch = 0; ch < NN_FEAT; ch++) c->chw[ch] = 1.0f;
    return 0;

fail:
    nn_params_free(p);
    memset(c, 0, sizeof *c);
    return -1;
}

int nn_connector_create(nn_connector *c, const nn_conn_config *cfg, pnb_err *err)
{
    return create(c, cfg, 1, err);
}

int nn_connector_create_infer(nn_connector *c, const nn_conn_config *cfg, pnb_err *err)
{
    return create(c, cfg, 0, err);
}

void nn_connector_free(nn_connector *c)
{
    if (c->p.params) nn_params_free(&c->p);
    free(c->mem);
    memset(c, 0, sizeof *c);
}

size_t nn_connector_param_count(const nn_connector *c)
{
    return c->p.total;
}

double nn_connector_flops(const nn_conn_config *cfg, int B, int T)
{
    double macs = (double)cfg->m * (NN_FEAT + nn_conn_mask_channels(cfg)) * cfg->w0;
    int cin = cfg->m;
    for (int i = 0; i < cfg->n_hidden; i++) {
        macs += (double)cfg->hidden_width[i] * cin * cfg->hidden_kernel[i];
        cin = cfg->hidden_width[i];
    }
    macs += (double)NN_FEAT * cin * cfg->out_kernel;
    return 2.0 * macs * (double)B * (double)T;
}

/* ---- initialisation -------------------------------------------------------- */

static void reset_adam(nn_params *p)
{
    if (!p->grads) return; /* an inference-only block has no optimiser state */
    memset(p->m, 0, p->total * sizeof(float));
    memset(p->v, 0, p->total * sizeof(float));
    memset(p->grads, 0, p->total * sizeof(float));
    p->step = 0;
}

void nn_connector_init(nn_connector *c, uint64_t seed)
{
    nn_params *p = &c->p;
    nn_rng rng;
    nn_rng_seed(&rng, seed);
    memset(p->params, 0, p->total * sizeof(float));
    for (int i = 0; i < c->n_layers; i++) {
        nn_conn_layer *L = &c->L[i];
        size_t nw = (size_t)L->cout * (size_t)L->cin * (size_t)L->K;
        float fan_in = (float)(L->cin * L->K);
        if (i == 0) {
            /* As nn_ae_init: the filter bank's own scale. */
            float bound = 1.0f / sqrtf(fan_in);
            nn_fill_uniform(nn_params_get(p, L->iw), nw, bound, &rng);
            nn_fill_uniform(nn_params_get(p, L->ib), (size_t)L->cout, bound, &rng);
        } else if (i < c->n_layers - 1) {
            /* He-uniform keeps the activation scale through ReLU layers. */
            nn_fill_uniform(nn_params_get(p, L->iw), nw, sqrtf(6.0f / fan_in), &rng);
        }
        /* out stays 0: the untrained connector is the Hermite fill. */
    }
    memcpy(nn_params_get(p, 0), nn_params_get(p, c->L[0].iw), p->t[0].size * sizeof(float));
    memcpy(nn_params_get(p, 1), nn_params_get(p, c->L[0].ib), p->t[1].size * sizeof(float));
    reset_adam(p);
}

int nn_connector_from_ae(nn_connector *c, const nn_ae *ae, uint64_t seed, pnb_err *err)
{
    if (ae->cfg.m != c->cfg.m || ae->cfg.w0 != c->cfg.w0)
        return pnb_err_set(err, "connector: autoencoder has m = %d, w0 = %d, connector "
                           "wants %d, %d", ae->cfg.m, ae->cfg.w0, c->cfg.m, c->cfg.w0);
    nn_connector_init(c, seed);
    size_t nw = (size_t)c->cfg.m * NN_FEAT * (size_t)c->cfg.w0, nb = (size_t)c->cfg.m;
    memcpy(nn_params_get(&c->p, 0), ae->w0, nw * sizeof(float));
    memcpy(nn_params_get(&c->p, 1), ae->b0, nb * sizeof(float));
    memcpy(nn_params_get(&c->p, c->L[0].iw), ae->w0, nw * sizeof(float));
    memcpy(nn_params_get(&c->p, c->L[0].ib), ae->b0, nb * sizeof(float));
    return 0;
}

int nn_ae_from_connector(nn_ae *ae, const nn_connector *c, int max_frames, pnb_err *err)
{
    nn_ae_config ac = nn_ae_defaults();
    ac.m = c->cfg.m;
    ac.w0 = c->cfg.w0;
    ac.max_batch = 1;
    ac.max_frames = max_frames;
    if (nn_ae_create(ae, &ac, err) < 0) return -1;
    memcpy(ae->w0, nn_params_get(&c->p, 0), c->p.t[0].size * sizeof(float));
    memcpy(ae->b0, nn_params_get(&c->p, 1), c->p.t[1].size * sizeof(float));
    return 0;
}

/* ---- the canvas -------------------------------------------------------------- */

void nn_connector_set_stats(nn_connector *c, const float *mean, const float *std)
{
    for (int k = 0; k < 4; k++) {
        c->rmean[k] = mean[k];
        c->rstd[k] = std[k] > 0 ? std[k] : 1.0f;
    }
    c->stats_set = 1;
}

void nn_connector_set_loss_weights(nn_connector *c, const float *w)
{
    memcpy(c->chw, w, sizeof c->chw);
}

void nn_connector_position_weights(const float *std, float *w)
{
    double s = 0.0;
    for (int ch = 4; ch < NN_FEAT; ch++) s += (double)std[ch] * (double)std[ch];
    s /= (double)(NN_FEAT - 4);
    for (int ch = 0; ch < NN_FEAT; ch++)
        w[ch] = ch < 4 || !(s > 0.0) ? 1.0f : (float)((double)std[ch] * (double)std[ch] / s);
}

/* Raw root channel k of a standardised value. */
static double raw_root(const nn_connector *c, int k, float v)
{
    return (double)v * (double)c->rstd[k] + (double)c->rmean[k];
}

/* Adds heading-frame step (vx, vz) at heading th to a world position. */
static void advance(double *h, double th, double vx, double vy, double vz)
{
    double cs = cos(th), sn = sin(th);
    h[0] += cs * vx + sn * vz;
    h[1] += vy;
    h[2] += -sn * vx + cs * vz;
}

void nn_connector_root_target(const nn_connector *c, const float *win, int nz, float root[4])
{
    int ctx = c->cfg.context;
    double h[3] = {0, 0, 0}, th = 0;
    for (int t = ctx; t <= ctx + nz; t++) {
        const float *f = win + (size_t)t * NN_FEAT;
        th += raw_root(c, 3, f[3]);
        advance(h, th, raw_root(c, 0, f[0]), raw_root(c, 1, f[1]), raw_root(c, 2, f[2]));
    }
    root[0] = (float)h[0];
    root[1] = (float)h[1];
    root[2] = (float)h[2];
    root[3] = (float)th;
}

/* Pins the gap of canvas window b (channels-major, T_ = c->T) so that its
 * root, integrated from X1's last frame with X2's first frame as it is,
 * lands on root: yaw rates first, then hip velocities, equal shares per
 * gap frame, in raw units. */
static void pin_gap(nn_connector *c, int b, int nz, const float root[4])
{
    int ctx = c->cfg.context;
    size_t T_ = (size_t)c->T;
    float *x = c->x + (size_t)b * NN_FEAT * T_;
    float *v[4];
    for (int k = 0; k < 4; k++) v[k] = c->pin + (size_t)k * (size_t)c->max_frames;
    for (int k = 0; k < 4; k++)
        for (int t = ctx; t <= ctx + nz; t++)
            v[k][t] = (float)raw_root(c, k, x[(size_t)k * T_ + (size_t)t]);
    double th = 0;
    for (int t = ctx; t <= ctx + nz; t++) th += (double)v[3][t];
    double dth = ((double)root[3] - th) / nz;
    for (int t = ctx; t < ctx + nz; t++) v[3][t] = (float)((double)v[3][t] + dth);
    double h[3] = {0, 0, 0};
    th = 0;
    for (int t = ctx; t <= ctx + nz; t++) {
        th += (double)v[3][t];
        advance(h, th, (double)v[0][t], (double)v[1][t], (double)v[2][t]);
    }
    double d[3] = {((double)root[0] - h[0]) / nz, ((double)root[1] - h[1]) / nz,
                   ((double)root[2] - h[2]) / nz};
    th = 0;
    for (int t = ctx; t < ctx + nz; t++) {
        th += (double)v[3][t];
        double cs = cos(th), sn = sin(th);
        v[0][t] = (float)((double)v[0][t] + cs * d[0] - sn * d[2]);
        v[1][t] = (float)((double)v[1][t] + d[1]);
        v[2][t] = (float)((double)v[2][t] + sn * d[0] + cs * d[2]);
    }
    for (int k = 0; k < 4; k++)
        for (int t = ctx; t < ctx + nz; t++)
            x[(size_t)k * T_ + (size_t)t] =
                (float)(((double)v[k][t] - (double)c->rmean[k]) / (double)c->rstd[k]);
}

/* The hint channels of window b (cfg.root_hint, connector.h): the root's
 * mean velocity over the nz + 1 steps from X1's last frame to X2's first
 * (root / (nz + 1), the heading wrapped), standardised as the root
 * channels are; on the gap frames of the mask rows 1..4. */
static void hint_gap(nn_connector *c, int b, int nz, const float root[4])
{
    int ctx = c->cfg.context;
    size_t T_ = (size_t)c->T;
    float *mk = c->mk + (size_t)b * (size_t)nn_conn_mask_channels(&c->cfg) * T_;
    for (int k = 0; k < NN_CONN_HINTS; k++) {
        double r = k == 3 ? pnb_wrap_angle((double)root[3]) : (double)root[k];
        float h = (float)((r / (nz + 1) - (double)c->rmean[k]) / (double)c->rstd[k]);
        float *row = mk + (size_t)(k + 1) * T_;
        for (int t = 0; t < c->T; t++) row[t] = (t >= ctx && t < ctx + nz) ? h : 0.0f;
    }
}

/* Lays out window b of the current canvas (T frames): x1 (ctx, 64) and x2
 * (ctx, 64) frame-major on both sides of a gap of nz frames filled by
 * Hermite; mid (nz, 64) is the truth or NULL (inference: no target); root
 * the root target (nn_connector_root_target) or NULL when the canvas needs
 * none (nn_connector_needs_root). */
static void layout_window(nn_connector *c, int b, const float *x1, const float *x2,
                          const float *mid, int nz, const float *root)
{
    int ctx = c->cfg.context, T = c->T, len = 2 * ctx + nz;
    size_t T_ = (size_t)T;
    float *x = c->x + (size_t)b * NN_FEAT * T_;
    for (int ch = 0; ch < NN_FEAT; ch++) {
        float *row = x + (size_t)ch * T_;
        for (int t = 0; t < ctx; t++) {
            row[t] = x1[(size_t)t * NN_FEAT + (size_t)ch];
            row[ctx + nz + t] = x2[(size_t)t * NN_FEAT + (size_t)ch];
        }
        if (T > len) memset(row + len, 0, (size_t)(T - len) * sizeof *row);
    }
    nn_hermite_fill_cm(x, T, ctx, nz, NN_FEAT);
    if (root && c->cfg.root_hint) hint_gap(c, b, nz, root);
    if (root && c->cfg.pin_root) pin_gap(c, b, nz, root);
    float *mk = c->mk + (size_t)b * (size_t)nn_conn_mask_channels(&c->cfg) * T_;
    for (int t = 0; t < T; t++) mk[t] = (t >= ctx && t < ctx + nz) ? 1.0f : 0.0f;
    c->len[b] = len;
    c->gap[b] = nz;
    if (!mid) return;
    float *tg = c->tgt + (size_t)b * NN_FEAT * T_, *wt = c->wt + (size_t)b * NN_FEAT * T_;
    memcpy(tg, x, (size_t)NN_FEAT * T_ * sizeof *tg);
    for (int ch = 0; ch < NN_FEAT; ch++) {
        float *row = tg + (size_t)ch * T_;
        for (int t = 0; t < nz; t++) row[ctx + t] = mid[(size_t)t * NN_FEAT + (size_t)ch];
        float w = c->chw[ch], *wr = wt + (size_t)ch * T_;
        for (int t = 0; t < T; t++) wr[t] = mk[t] * w;
    }
}

int nn_connector_set_batch(nn_connector *c, const float *const *win, const int *nz,
                           int B, pnb_err *err)
{
    if (B < 1 || B > c->cfg.max_batch)
        return pnb_err_set(err, "connector: batch of %d windows (1..%d)", B,
                           c->cfg.max_batch);
    int ctx = c->cfg.context, maxnz = 0;
    for (int b = 0; b < B; b++) {
        if (nz[b] < 1 || nz[b] > c->cfg.max_gap)
            return pnb_err_set(err, "connector: window %d has a gap of %d frames (1..%d)",
                               b, nz[b], c->cfg.max_gap);
        if (nz[b] > maxnz) maxnz = nz[b];
    }
    int need = nn_connector_needs_root(c);
    if (need && !c->stats_set)
        return pnb_err_set(err, "connector: the root target needs the feature statistics");
    c->B = B;
    c->T = 2 * ctx + maxnz;
    for (int b = 0; b < B; b++) {
        const float *w = win[b];
        float root[4];
        if (need) nn_connector_root_target(c, w, nz[b], root);
        layout_window(c, b, w, w + (size_t)(ctx + nz[b]) * NN_FEAT, w + (size_t)ctx * NN_FEAT,
                      nz[b], need ? root : NULL);
    }
    return 0;
}

/* ---- forward and backward ---------------------------------------------------- */

/* Elementwise passes, branch-free and in blocks of 8 with a scalar tail,
 * which GCC vectorises at -O2 (a loop of unknown count it does not); an
 * if per element would mispredict on the random ReLU pattern. */

/* a (n) := max(a + b, 0). */
static void add_relu(float *restrict a, const float *restrict b, size_t n)
{
    size_t i = 0;
    for (; i + 8 <= n; i += 8)
        for (int k = 0; k < 8; k++) {
            float v = a[i + k] + b[i + k];
            a[i + k] = v > 0.0f ? v : 0.0f;
        }
    for (; i < n; i++) {
        float v = a[i] + b[i];
        a[i] = v > 0.0f ? v : 0.0f;
    }
}

/* a (n) := max(a, 0). */
static void relu(float *restrict a, size_t n)
{
    size_t i = 0;
    for (; i + 8 <= n; i += 8)
        for (int k = 0; k < 8; k++) {
            float v = a[i + k];
            a[i + k] = v > 0.0f ? v : 0.0f;
        }
    for (; i < n; i++) {
        float v = a[i];
        a[i] = v > 0.0f ? v : 0.0f;
    }
}

/* g (n) := 0 where the ReLU output a is off (its subgradient at 0 is 0). */
static void relu_mask(float *restrict g, const float *restrict a, size_t n)
{
    size_t i = 0;
    for (; i + 8 <= n; i += 8)
        for (int k = 0; k < 8; k++) {
            float gv = g[i + k];
            g[i + k] = a[i + k] > 0.0f ? gv : 0.0f;
        }
    for (; i < n; i++) {
        float gv = g[i];
        g[i] = a[i] > 0.0f ? gv : 0.0f;
    }
}

/* z (n) := x + m .* r, one canvas row. */
static void masked_residual(float *restrict z, const float *restrict x,
                            const float *restrict m, const float *restrict r, int n)
{
    int i = 0;
    for (; i + 8 <= n; i += 8)
        for (int k = 0; k < 8; k++) z[i + k] = x[i + k] + m[i + k] * r[i + k];
    for (; i < n; i++) z[i] = x[i] + m[i] * r[i];
}

/* Zeroes frames [len_b, T) of every channel of a (B, C, T). */
static void zero_padding(const nn_connector *c, float *a, int C)
{
    size_t T = (size_t)c->T;
    for (int b = 0; b < c->B; b++) {
        if (c->len[b] >= c->T) continue;
        size_t n = T - (size_t)c->len[b];
        for (int ch = 0; ch < C; ch++)
            memset(a + ((size_t)b * (size_t)C + (size_t)ch) * T + (size_t)c->len[b], 0,
                   n * sizeof *a);
    }
}

/* The stack up to pred, no loss. */
static void forward_net(nn_connector *c)
{
    int B = c->B, T = c->T, m = c->cfg.m;
    nn_params *p = &c->p;
    nn_conn_layer *L0 = &c->L[0];
    size_t n0 = (size_t)B * (size_t)m * (size_t)T;
    nn_conv1d_forward(L0->a, c->x, nn_params_get(p, L0->iw), nn_params_get(p, L0->ib), B,
                      NN_FEAT, T, m, L0->K, 1, c->work);
    int nmk = nn_conn_mask_channels(&c->cfg);
    nn_conv1d_forward(c->tmp, c->mk, nn_params_get(p, c->iwm), NULL, B, nmk, T, m, L0->K, 1,
                      c->work);
    add_relu(L0->a, c->tmp, n0);
    zero_padding(c, L0->a, m);
    for (int i = 1; i < c->n_layers; i++) {
        nn_conn_layer *L = &c->L[i];
        nn_conv1d_forward(L->a, c->L[i - 1].a, nn_params_get(p, L->iw),
                          nn_params_get(p, L->ib), B, L->cin, T, L->cout, L->K, L->dil,
                          c->work);
        if (i < c->n_layers - 1) {
            relu(L->a, (size_t)B * (size_t)L->cout * (size_t)T);
            zero_padding(c, L->a, L->cout);
        }
    }
    const float *r = c->L[c->n_layers - 1].a;
    for (int b = 0; b < B; b++) {
        const float *mk = c->mk + (size_t)b * (size_t)nmk * (size_t)T;
        for (int ch = 0; ch < NN_FEAT; ch++) {
            size_t off = ((size_t)b * NN_FEAT + (size_t)ch) * (size_t)T;
            masked_residual(c->pred + off, c->x + off, mk, r + off, T);
        }
    }
}

/* Share of the pinned root correction reached after gap frame k of nz:
 * S((k + 1) / (nz + 1)), S(x) = 3 x^2 - 2 x^3, the runtime's smoothstep
 * pin over the nz + 1 steps to X2's first frame (model/infer.c). */
static double pin_share(int k, int nz)
{
    return nn_smoothstep((double)(k + 1) / (double)(nz + 1));
}

/* The root drift term of the last forward (see connector.h); with grad,
 * also adds its gradient into d (B, 64, T). */
static double root_drift(const nn_connector *c, float *d)
{
    int ctx = c->cfg.context, pin = c->cfg.root_loss_pinned;
    size_t T_ = (size_t)c->T;
    double norm = 0, s = 0;
    for (int b = 0; b < c->B; b++) norm += 4.0 * (double)c->gap[b] * (double)c->gap[b];
    if (!(c->cfg.root_loss > 0) || norm == 0) return 0;
    double scale = 2.0 * (double)c->cfg.root_loss / norm;
    for (int b = 0; b < c->B; b++)
        for (int ch = 0; ch < 4; ch++) {
            int nz = c->gap[b];
            size_t off = ((size_t)b * NN_FEAT + (size_t)ch) * T_ + (size_t)ctx;
            const float *p = c->pred + off, *t = c->tgt + off;
            double D = 0;
            for (int k = 0; k < nz; k++) D += (double)p[k] - (double)t[k];
            /* E'_k = E_k - share_k D (pinned) or E_k (free). */
            double E = 0, wsum = 0;
            for (int k = 0; k < nz; k++) {
                E += (double)p[k] - (double)t[k];
                double Ep = pin ? E - pin_share(k, nz) * D : E;
                s += Ep * Ep;
                if (pin) wsum += Ep * pin_share(k, nz);
            }
            if (!d) continue;
            /* dL/dZ_t = scale (sum_{k >= t} E'_k - sum_k share_k E'_k), from
             * the end backwards (the second sum only when pinned). */
            double tail = 0;
            E = D;
            for (int k = nz - 1; k >= 0; k--) {
                double Ep = pin ? E - pin_share(k, nz) * D : E;
                tail += Ep;
                E -= (double)p[k] - (double)t[k];
                d[off + (size_t)k] += (float)(scale * (tail - wsum));
            }
        }
    return (double)c->cfg.root_loss * s / norm;
}

float nn_connector_forward(nn_connector *c)
{
    forward_net(c);
    size_t n = (size_t)c->B * NN_FEAT * (size_t)c->T;
    c->loss = nn_mse_forward(c->pred, c->tgt, c->wt, n);
    c->drift = (float)root_drift(c, NULL);
    return c->loss;
}

void nn_connector_backward(nn_connector *c)
{
    if (!c->p.grads) return; /* inference only: nowhere to accumulate */
    int B = c->B, T = c->T;
    nn_params *p = &c->p;
    size_t n = (size_t)B * NN_FEAT * (size_t)T;
    float *dcur = c->d0, *dnext = c->d1;
    memset(dcur, 0, n * sizeof *dcur);
    /* dR = M .* dZ, and dZ is already zero off the gap (its weight is M,
     * which is 0 or 1), so dZ is dR as it stands. */
    nn_mse_backward(dcur, c->pred, c->tgt, c->wt, n, 1.0f);
    root_drift(c, dcur);
    for (int i = c->n_layers - 1; i >= 1; i--) {
        nn_conn_layer *L = &c->L[i];
        const float *ain = c->L[i - 1].a;
        size_t nin = (size_t)B * (size_t)L->cin * (size_t)T;
        memset(dnext, 0, nin * sizeof *dnext);
        nn_conv1d_backward(dnext, nn_params_grad(p, L->iw), nn_params_grad(p, L->ib), dcur,
                           ain, nn_params_get(p, L->iw), B, L->cin, T, L->cout, L->K, L->dil,
                           c->work);
        relu_mask(dnext, ain, nin);
        float *s = dcur;
        dcur = dnext;
        dnext = s;
    }
    nn_conn_layer *L0 = &c->L[0];
    if (!c->cfg.freeze_first)
        nn_conv1d_backward(NULL, nn_params_grad(p, L0->iw), nn_params_grad(p, L0->ib), dcur,
                           c->x, nn_params_get(p, L0->iw), B, NN_FEAT, T, L0->cout, L0->K, 1,
                           c->work);
    nn_conv1d_backward(NULL, nn_params_grad(p, c->iwm), NULL, dcur, c->mk,
                       nn_params_get(p, c->iwm), B, nn_conn_mask_channels(&c->cfg), T, L0->cout,
                       L0->K, 1, c->work);
}

/* cfg.rel_eps: scales window b's loss weights by 1 / (h_b + rel_eps), h_b
 * the loss of its Hermite canvas.  nn_mse divides by the weights' sum, so
 * the batch loss is the mean of the windows' losses weighted by
 * nz_b / (h_b + rel_eps). */
static void weigh_relative(nn_connector *c)
{
    size_t n = NN_FEAT * (size_t)c->T;
    for (int b = 0; b < c->B; b++) {
        float *wt = c->wt + (size_t)b * n;
        float h = nn_mse_forward(c->x + (size_t)b * n, c->tgt + (size_t)b * n, wt, n);
        float s = 1.0f / (h + c->cfg.rel_eps);
        for (size_t i = 0; i < n; i++) wt[i] *= s;
    }
}

int nn_connector_train_step(nn_connector *c, const float *const *win, const int *nz,
                            int B, float *loss, pnb_err *err)
{
    nn_params *p = &c->p;
    if (!p->grads)
        return pnb_err_set(err, "connector: created for inference only, it cannot train");
    if (nn_connector_set_batch(c, win, nz, B, err) < 0) return -1;
    if (c->cfg.rel_eps > 0.0f) weigh_relative(c);
    size_t a = c->adam_from;
    /* Only the trained tail: nothing ever writes the gradients of ae.* or
     * of a frozen l0, so they stay zero from create. */
    memset(p->grads + a, 0, (p->total - a) * sizeof(float));
    float l = nn_connector_forward(c);
    nn_connector_backward(c);
    p->step++;
    /* A fine-tuned l0 (W0, b0, the block from a up to l0.wm) may step at
     * its own rate; l0.wm and the rest at Adam's. */
    size_t w = a;
    if (!c->cfg.freeze_first && c->cfg.first_lr_scale != 1.0f) {
        nn_adam first = c->cfg.adam;
        first.lr *= c->cfg.first_lr_scale;
        w = p->t[c->iwm].offset;
        nn_adam_step(p->params + a, p->grads + a, p->m + a, p->v + a, w - a, &first, p->step);
    }
    nn_adam_step(p->params + w, p->grads + w, p->m + w, p->v + w, p->total - w, &c->cfg.adam,
                 p->step);
    if (loss) *loss = l;
    return 0;
}

int nn_connector_eval(nn_connector *c, const float *const *win, const int *nz, int B,
                      float *loss, float *hermite_loss, pnb_err *err)
{
    if (nn_connector_set_batch(c, win, nz, B, err) < 0) return -1;
    float l = nn_connector_forward(c);
    if (loss) *loss = l;
    if (hermite_loss)
        *hermite_loss = nn_mse_forward(c->x, c->tgt, c->wt, (size_t)B * NN_FEAT * (size_t)c->T);
    return 0;
}

int nn_connector_infer(nn_connector *c, const float *x1, const float *x2, int nz, float *z,
                       pnb_err *err)
{
    return nn_connector_infer_pinned(c, x1, x2, nz, NULL, z, err);
}

int nn_connector_infer_pinned(nn_connector *c, const float *x1, const float *x2, int nz,
                              const float root[4], float *z, pnb_err *err)
{
    return nn_connector_infer_batch(c, 1, &x1, &x2, nz, &root, &z, err);
}

int nn_connector_infer_batch(nn_connector *c, int n, const float *const *x1,
                             const float *const *x2, int nz, const float *const *root,
                             float *const *z, pnb_err *err)
{
    if (n < 1 || n > c->cfg.max_batch)
        return pnb_err_set(err, "connector: %d windows at once (1..%d)", n, c->cfg.max_batch);
    if (nz < 1 || nz > c->cfg.max_gap)
        return pnb_err_set(err, "connector: gap of %d frames (1..%d)", nz, c->cfg.max_gap);
    int need = nn_connector_needs_root(c);
    if (need && (!root || !c->stats_set))
        return pnb_err_set(err, "connector: this model's canvas needs %s",
                           root ? "the feature statistics" : "the root target");
    for (int b = 0; need && b < n; b++)
        if (!root[b]) return pnb_err_set(err, "connector: this model's canvas needs the root "
                                         "target");
    c->B = n;
    c->T = 2 * c->cfg.context + nz;
    for (int b = 0; b < n; b++)
        layout_window(c, b, x1[b], x2[b], NULL, nz, need ? root[b] : NULL);
    forward_net(c);
    for (int b = 0; b < n; b++)
        nn_unpack_window(z[b], c->pred + (size_t)b * NN_FEAT * (size_t)c->T, c->cfg.context, nz,
                         NN_FEAT, c->T);
    return 0;
}
