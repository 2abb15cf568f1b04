/* The motion autoencoder: forward, backward and training step over nn.h's
 * layers.  See autoencoder.h for the model and the loss.
 *
 * Gradient of L with respect to the parameters, for one forward:
 *   dY   = 2 (Y - X) / n                      (nn_mse_backward)
 *   dHb, dW0 += convT^T                       (nn_conv1d_transpose_backward)
 *   db0 -= sum_{b,t} dHb                       (from Hb = H - b0)
 *   dA   = dHb where H > 0                     (ReLU, A the pre-activation)
 *   dW0, db0 += conv^T(dA)                     (nn_conv1d_backward; no dX,
 *                                               the input needs none)
 *   dW0 += alpha/|W0| sign(W0)                 (nn_l1_backward)
 * W0 thus receives the decoder's and the encoder's parts, which the +=
 * convention of nn.h adds up.
 */
#include "model/autoencoder.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>

nn_ae_config nn_ae_defaults(void)
{
    nn_ae_config c;
    c.m = 256;
    c.w0 = 25;
    c.max_batch = 16;
    c.max_frames = 64;
    c.dropout = 0.25f;
    c.alpha = 0.01f;
    c.adam = nn_adam_defaults();
    return c;
}

size_t nn_ae_param_count(const nn_ae_config *cfg)
{
    return (size_t)cfg->m * NN_FEAT * (size_t)cfg->w0 + (size_t)cfg->m;
}

/* Rounds a float count up to a multiple of 16 (64 bytes), so that every
 * buffer carved out of one block stays 64-byte aligned. */
static size_t align16(size_t n)
{
    return (n + 15u) & ~(size_t)15u;
}

/* The elementwise passes below are fused and branch-free: a step's code
 * units switch on and off at random, so an if per element mispredicts,
 * and separate passes re-read the activations.  Each runs in blocks of 8
 * with a scalar tail: GCC's -O2 vectorises a fixed-count inner loop but
 * not a loop of unknown count. */

/* h (n) := max(h, 0) in place; hb (n) := h - bias. */
static void relu_shift(float *restrict h, float *restrict hb, float bias, int n)
{
    int t = 0;
    for (; t + 8 <= n; t += 8)
        for (int k = 0; k < 8; k++) {
            float v = h[t + k];
            v = v > 0.0f ? v : 0.0f;
            h[t + k] = v;
            hb[t + k] = v - bias;
        }
    for (; t < n; t++) {
        float v = h[t];
        v = v > 0.0f ? v : 0.0f;
        h[t] = v;
        hb[t] = v - bias;
    }
}

/* Returns the sum of g (n) in double, in index order (the bias gradient
 * of Hb = H - b0), then zeroes g where the ReLU output h is off. */
static double relu_grad_sum(float *restrict g, const float *restrict h, int n)
{
    double s = 0.0;
    for (int t = 0; t < n; t++) s += (double)g[t];
    int t = 0;
    for (; t + 8 <= n; t += 8)
        for (int k = 0; k < 8; k++) {
            float gv = g[t + k];
            g[t + k] = h[t + k] > 0.0f ? gv : 0.0f;
        }
    for (; t < n; t++) {
        float gv = g[t];
        g[t] = h[t] > 0.0f ? gv : 0.0f;
    }
    return s;
}

/* dx (n) += alpha * sign(x) with sign(0) = 0: nn_l1_backward's result,
 * computed without a branch. */
static void l1_grad_add(float *restrict dx, const float *restrict x, size_t n, float alpha)
{
    size_t i = 0;
    for (; i + 8 <= n; i += 8)
        for (int k = 0; k < 8; k++) {
            float xv = x[i + k];
            dx[i + k] += alpha * (float)((xv > 0.0f) - (xv < 0.0f));
        }
    for (; i < n; i++) {
        float xv = x[i];
        dx[i] += alpha * (float)((xv > 0.0f) - (xv < 0.0f));
    }
}

static int check_config(const nn_ae_config *c, pnb_err *err)
{
    if (c->m < 1 || c->m > 4096)
        return pnb_err_set(err, "autoencoder: m = %d (1..4096)", c->m);
    if (c->w0 < 1 || c->w0 > 255)
        return pnb_err_set(err, "autoencoder: w0 = %d (1..255)", c->w0);
    if (c->max_batch < 1 || c->max_frames < 1
        || (double)c->max_batch * (double)c->max_frames > 1e7)
        return pnb_err_set(err, "autoencoder: capacity %d x %d frames out of range",
                           c->max_batch, c->max_frames);
    if (!(c->dropout >= 0.0f && c->dropout < 1.0f))
        return pnb_err_set(err, "autoencoder: dropout %g not in [0, 1)",
                           (double)c->dropout);
    if (!(c->alpha >= 0.0f) || !isfinite(c->alpha))
        return pnb_err_set(err, "autoencoder: alpha %g must be >= 0", (double)c->alpha);
    return 0;
}

int nn_ae_create(nn_ae *ae, const nn_ae_config *cfg, pnb_err *err)
{
    memset(ae, 0, sizeof *ae);
    if (check_config(cfg, err) < 0) return -1;
    ae->cfg = *cfg;
    nn_params_init(&ae->p);
    int sw[3] = {cfg->m, NN_FEAT, cfg->w0}, sb[1] = {cfg->m};
    if (nn_params_add(&ae->p, "ae.w0", 3, sw, err) < 0
        || nn_params_add(&ae->p, "ae.b0", 1, sb, err) < 0
        || nn_params_alloc(&ae->p, err) < 0) {
        nn_params_free(&ae->p);
        return -1;
    }
    ae->w0 = nn_params_get(&ae->p, 0);
    ae->b0 = nn_params_get(&ae->p, 1);
    ae->gw0 = nn_params_grad(&ae->p, 0);
    ae->gb0 = nn_params_grad(&ae->p, 1);

    size_t bt = (size_t)cfg->max_batch * (size_t)cfg->max_frames;
    size_t n64 = align16(bt * NN_FEAT), nm = align16(bt * (size_t)cfg->m);
    size_t nw = align16(nn_conv1d_work_floats(cfg->max_batch, NN_FEAT, cfg->max_frames,
                                              cfg->m, cfg->w0));
    size_t total = 5 * n64 + 3 * nm + nw;
    void *mem = NULL;
    if (posix_memalign(&mem, 64, total * sizeof(float)) != 0) {
        nn_params_free(&ae->p);
        memset(ae, 0, sizeof *ae);
        return pnb_err_set(err, "autoencoder: out of memory (%zu MiB of activations)",
                           total * sizeof(float) >> 20);
    }
    memset(mem, 0, total * sizeof(float));
    float *q = mem;
    ae->mem = q;
    ae->x = q; q += n64;
    ae->drop = q; q += n64;
    ae->xd = q; q += n64;
    ae->y = q; q += n64;
    ae->dy = q; q += n64;
    ae->h = q; q += nm;
    ae->hb = q; q += nm;
    ae->dh = q; q += nm;
    ae->work = q;
    nn_rng_seed(&ae->rng, 0);
    return 0;
}

void nn_ae_free(nn_ae *ae)
{
    if (ae->p.params) nn_params_free(&ae->p);
    free(ae->mem);
    memset(ae, 0, sizeof *ae);
}

void nn_ae_init(nn_ae *ae, uint64_t seed)
{
    nn_rng rng;
    nn_rng_seed(&rng, seed);
    float bound = 1.0f / sqrtf((float)(NN_FEAT * ae->cfg.w0));
    nn_fill_uniform(ae->w0, (size_t)ae->cfg.m * NN_FEAT * (size_t)ae->cfg.w0, bound, &rng);
    nn_fill_uniform(ae->b0, (size_t)ae->cfg.m, bound, &rng);
    /* The dropout stream is a separate generator, so the weights do not
     * depend on how many masks were drawn. */
    nn_rng_seed(&ae->rng, seed ^ 0xD0D0D0D0D0D0D0D0ull);
    memset(ae->p.m, 0, ae->p.total * sizeof(float));
    memset(ae->p.v, 0, ae->p.total * sizeof(float));
    ae->p.step = 0;
}

static int check_shape(const nn_ae *ae, int B, int T, pnb_err *err)
{
    if (B < 1 || B > ae->cfg.max_batch || T < 1 || T > ae->cfg.max_frames)
        return pnb_err_set(err, "autoencoder: batch %d x %d frames outside capacity "
                           "%d x %d", B, T, ae->cfg.max_batch, ae->cfg.max_frames);
    return 0;
}

int nn_ae_set_input(nn_ae *ae, const float *const *win, int B, int T, pnb_err *err)
{
    if (check_shape(ae, B, T, err) < 0) return -1;
    for (int b = 0; b < B; b++)
        nn_pack_window(ae->x + (size_t)b * NN_FEAT * (size_t)T, win[b], T, NN_FEAT, T);
    return 0;
}

void nn_ae_draw_dropout(nn_ae *ae, int B, int T)
{
    nn_dropout_mask(ae->drop, (size_t)B * NN_FEAT * (size_t)T, ae->cfg.dropout, &ae->rng);
}

float nn_ae_forward(nn_ae *ae, int B, int T, int train)
{
    int m = ae->cfg.m, K = ae->cfg.w0;
    size_t nx = (size_t)B * NN_FEAT * (size_t)T;
    size_t nw = (size_t)m * NN_FEAT * (size_t)K;
    const float *in = ae->x;
    if (train) {
        nn_dropout_forward(ae->xd, ae->x, ae->drop, nx);
        in = ae->xd;
    }
    nn_conv1d_forward(ae->h, in, ae->w0, ae->b0, B, NN_FEAT, T, m, K, 1, ae->work);
    /* ReLU and the decoder's input Hb = H - b0 in one pass. */
    for (int b = 0; b < B; b++)
        for (int o = 0; o < m; o++) {
            size_t off = ((size_t)b * (size_t)m + (size_t)o) * (size_t)T;
            relu_shift(ae->h + off, ae->hb + off, ae->b0[o], T);
        }
    nn_conv1d_transpose_forward(ae->y, ae->hb, ae->w0, NULL, B, NN_FEAT, T, m, K, 1,
                                ae->work);
    ae->loss_rec = nn_mse_forward(ae->y, ae->x, NULL, nx);
    ae->loss_l1 = nn_l1_forward(ae->w0, nw, ae->cfg.alpha / (float)nw);
    ae->loss = ae->loss_rec + ae->loss_l1;
    return ae->loss;
}

void nn_ae_backward(nn_ae *ae, int B, int T, int train)
{
    int m = ae->cfg.m, K = ae->cfg.w0;
    size_t nx = (size_t)B * NN_FEAT * (size_t)T, nh = (size_t)B * (size_t)m * (size_t)T;
    size_t nw = (size_t)m * NN_FEAT * (size_t)K;
    memset(ae->dy, 0, nx * sizeof *ae->dy);
    nn_mse_backward(ae->dy, ae->y, ae->x, NULL, nx, 1.0f);
    memset(ae->dh, 0, nh * sizeof *ae->dh);
    nn_conv1d_transpose_backward(ae->dh, ae->gw0, NULL, ae->dy, ae->hb, ae->w0, B,
                                 NN_FEAT, T, m, K, 1, ae->work);
    /* Hb = H - b0, then through the ReLU, one pass per row. */
    for (int o = 0; o < m; o++) {
        double s = 0.0;
        for (int b = 0; b < B; b++) {
            size_t off = ((size_t)b * (size_t)m + (size_t)o) * (size_t)T;
            s += relu_grad_sum(ae->dh + off, ae->h + off, T);
        }
        ae->gb0[o] -= (float)s;
    }
    nn_conv1d_backward(NULL, ae->gw0, ae->gb0, ae->dh, train ? ae->xd : ae->x, ae->w0, B,
                       NN_FEAT, T, m, K, 1, ae->work);
    l1_grad_add(ae->gw0, ae->w0, nw, ae->cfg.alpha / (float)nw);
}

int nn_ae_train_step(nn_ae *ae, const float *const *win, int B, int T, float *loss,
                     pnb_err *err)
{
    if (nn_ae_set_input(ae, win, B, T, err) < 0) return -1;
    nn_params_zero_grad(&ae->p);
    nn_ae_draw_dropout(ae, B, T);
    float l = nn_ae_forward(ae, B, T, 1);
    nn_ae_backward(ae, B, T, 1);
    nn_params_adam(&ae->p, &ae->cfg.adam);
    if (loss) *loss = l;
    return 0;
}

int nn_ae_eval(nn_ae *ae, const float *const *win, int B, int T, float *loss_rec,
               pnb_err *err)
{
    if (nn_ae_set_input(ae, win, B, T, err) < 0) return -1;
    nn_ae_forward(ae, B, T, 0);
    if (loss_rec) *loss_rec = ae->loss_rec;
    return 0;
}

int nn_ae_encode(nn_ae *ae, const float *feat, int T, float *h, pnb_err *err)
{
    if (nn_ae_set_input(ae, &feat, 1, T, err) < 0) return -1;
    nn_conv1d_forward(h, ae->x, ae->w0, ae->b0, 1, NN_FEAT, T, ae->cfg.m, ae->cfg.w0, 1,
                      ae->work);
    nn_relu_forward(h, h, (size_t)ae->cfg.m * (size_t)T);
    return 0;
}
