/* The network core: convolutions by im2col + sgemm, elementwise layers,
 * losses, Adam, the parameter block and scratch memory.  See nn.h for the
 * conventions (layouts, += gradients, NULL outputs, determinism).
 *
 * Convolution plan.  The whole batch is unrolled into ONE im2col matrix
 * col (C*K, B*T), col[(c*K + k), b*T + t] = in[b, c, t + k*d - left]
 * (zero outside [0, T)), so each pass is a single large GEMM whose inner
 * dimension is C*K (forward, dinput) or B*T (dweight).  A long inner sum
 * over the batch is what makes the weight gradient one GEMM instead of B
 * small ones.  The price is a transpose between the activation layout
 * (B, OC, T) and the GEMM layout (OC, B*T), which costs O(B*OC*T) against
 * the GEMM's O(B*OC*T*C*K).
 */
#include "model/nn.h"

#include <cblas.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

/* ---- threads --------------------------------------------------------- */

void nn_set_threads(int n)
{
    openblas_set_num_threads(n < 1 ? 1 : n);
}

int nn_get_threads(void)
{
    return openblas_get_num_threads();
}

/* ---- random numbers -------------------------------------------------- */

/* splitmix64 spreads a 64-bit seed over the 128-bit xoshiro state, so that
 * nearby seeds give unrelated streams. */
static uint64_t splitmix64_next(uint64_t *x)
{
    uint64_t z = (*x += 0x9E3779B97F4A7C15ull);
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
    return z ^ (z >> 31);
}

void nn_rng_seed(nn_rng *rng, uint64_t seed)
{
    uint64_t x = seed;
    uint64_t a = splitmix64_next(&x), b = splitmix64_next(&x);
    rng->s[0] = (uint32_t)a;
    rng->s[1] = (uint32_t)(a >> 32);
    rng->s[2] = (uint32_t)b;
    rng->s[3] = (uint32_t)(b >> 32);
    /* The all-zero state is the one fixed point of xoshiro. */
    if (!(rng->s[0] | rng->s[1] | rng->s[2] | rng->s[3])) rng->s[0] = 1;
}

static uint32_t rotl32(uint32_t x, int k)
{
    return (x << k) | (x >> (32 - k));
}

/* xoshiro128+ (Blackman and Vigna). */
uint32_t nn_rng_u32(nn_rng *rng)
{
    uint32_t *s = rng->s;
    uint32_t result = s[0] + s[3];
    uint32_t t = s[1] << 9;
    s[2] ^= s[0];
    s[3] ^= s[1];
    s[1] ^= s[2];
    s[0] ^= s[3];
    s[2] ^= t;
    s[3] = rotl32(s[3], 11);
    return result;
}

float nn_rng_uniform(nn_rng *rng)
{
    /* The low bits of xoshiro128+ are its weakest; keep the top 24, which
     * is exactly a float's mantissa, so the value is exact and < 1. */
    return (float)(nn_rng_u32(rng) >> 8) * (1.0f / 16777216.0f);
}

float nn_rng_normal(nn_rng *rng)
{
    float u1 = 1.0f - nn_rng_uniform(rng); /* (0, 1]: log is finite */
    float u2 = nn_rng_uniform(rng);
    return sqrtf(-2.0f * logf(u1)) * cosf(6.28318530718f * u2);
}

void nn_fill_uniform(float *x, size_t n, float bound, nn_rng *rng)
{
    for (size_t i = 0; i < n; i++)
        x[i] = (2.0f * nn_rng_uniform(rng) - 1.0f) * bound;
}

/* ---- convolution helpers ---------------------------------------------- */

int nn_conv1d_pad_left(int K, int dilation)
{
    return dilation * (K - 1) / 2;
}

size_t nn_conv1d_work_floats(int B, int C, int T, int OC, int K)
{
    size_t bt = (size_t)B * (size_t)T;
    return (size_t)C * (size_t)K * bt + (size_t)OC * bt;
}

/* For tap k, output time t reads input time t + off with off = k*d - left;
 * [*t0, *t1) is the range of t for which that input time is inside [0, T). */
static void tap_range(int T, int off, int *t0, int *t1)
{
    int a = off < 0 ? -off : 0;
    int b = off > 0 ? T - off : T;
    if (a > T) a = T;
    if (b < a) b = a;
    *t0 = a;
    *t1 = b;
}

/* col (C*K, B*T) = the unrolled, zero-padded input (B, C, T). */
static void im2col(float *col, const float *in, int B, int C, int T, int K,
                   int d)
{
    size_t bt = (size_t)B * (size_t)T;
    int left = nn_conv1d_pad_left(K, d);
    for (int c = 0; c < C; c++) {
        for (int k = 0; k < K; k++) {
            float *row = col + ((size_t)c * (size_t)K + (size_t)k) * bt;
            int off = k * d - left, t0, t1;
            tap_range(T, off, &t0, &t1);
            for (int b = 0; b < B; b++) {
                float *dst = row + (size_t)b * (size_t)T;
                const float *src = in + ((size_t)b * (size_t)C + (size_t)c) * (size_t)T;
                if (t0 > 0) memset(dst, 0, (size_t)t0 * sizeof *dst);
                if (t1 > t0)
                    memcpy(dst + t0, src + t0 + off, (size_t)(t1 - t0) * sizeof *dst);
                if (t1 < T) memset(dst + t1, 0, (size_t)(T - t1) * sizeof *dst);
            }
        }
    }
}

/* x (B, C, T) += col2im(col (C*K, B*T)), the adjoint of im2col: every
 * column entry is added back onto the input time it was copied from;
 * entries that came from padding are dropped. */
static void col2im_add(float *x, const float *col, int B, int C, int T, int K,
                       int d)
{
    size_t bt = (size_t)B * (size_t)T;
    int left = nn_conv1d_pad_left(K, d);
    for (int b = 0; b < B; b++) {
        for (int c = 0; c < C; c++) {
            float *dst = x + ((size_t)b * (size_t)C + (size_t)c) * (size_t)T;
            for (int k = 0; k < K; k++) {
                const float *src = col + ((size_t)c * (size_t)K + (size_t)k) * bt
                                   + (size_t)b * (size_t)T;
                int off = k * d - left, t0, t1;
                tap_range(T, off, &t0, &t1);
                for (int t = t0; t < t1; t++) dst[t + off] += src[t];
            }
        }
    }
}

/* dst (OC, B*T) = src (B, OC, T) rearranged. */
static void to_gemm_layout(float *dst, const float *src, int B, int OC, int T)
{
    size_t bt = (size_t)B * (size_t)T;
    for (int b = 0; b < B; b++)
        for (int o = 0; o < OC; o++)
            memcpy(dst + (size_t)o * bt + (size_t)b * (size_t)T,
                   src + ((size_t)b * (size_t)OC + (size_t)o) * (size_t)T,
                   (size_t)T * sizeof *dst);
}

/* dst (B, OC, T) = src (OC, B*T) rearranged (+= when accumulate), plus
 * bias[o] (NULL = none). */
static void from_gemm_layout(float *dst, const float *src, const float *bias,
                             int B, int OC, int T, int accumulate)
{
    size_t bt = (size_t)B * (size_t)T;
    for (int b = 0; b < B; b++) {
        for (int o = 0; o < OC; o++) {
            float *y = dst + ((size_t)b * (size_t)OC + (size_t)o) * (size_t)T;
            const float *s = src + (size_t)o * bt + (size_t)b * (size_t)T;
            float add = bias ? bias[o] : 0.0f;
            if (accumulate)
                for (int t = 0; t < T; t++) y[t] += s[t] + add;
            else
                for (int t = 0; t < T; t++) y[t] = s[t] + add;
        }
    }
}

/* dbias[c] += sum over b, t of g[b, c, t]; the sum runs in double in a
 * fixed order. */
static void bias_grad_add(float *dbias, const float *g, int B, int C, int T)
{
    for (int c = 0; c < C; c++) {
        double s = 0.0;
        for (int b = 0; b < B; b++) {
            const float *row = g + ((size_t)b * (size_t)C + (size_t)c) * (size_t)T;
            for (int t = 0; t < T; t++) s += (double)row[t];
        }
        dbias[c] += (float)s;
    }
}

/* ---- convolution ------------------------------------------------------- */

void nn_conv1d_forward(float *out, const float *in, const float *w,
                       const float *bias, int B, int C, int T, int OC, int K,
                       int dilation, float *work)
{
    int ck = C * K, bt = B * T;
    float *col = work;                          /* (C*K, B*T) */
    float *y = work + (size_t)ck * (size_t)bt;  /* (OC, B*T) */
    im2col(col, in, B, C, T, K, dilation);
    /* y (OC, B*T) = w (OC, C*K) @ col (C*K, B*T) */
    cblas_sgemm(CblasRowMajor, CblasNoTrans, CblasNoTrans, OC, bt, ck,
                1.0f, w, ck, col, bt, 0.0f, y, bt);
    from_gemm_layout(out, y, bias, B, OC, T, 0);
}

void nn_conv1d_backward(float *din, float *dw, float *dbias, const float *dout,
                        const float *in, const float *w, int B, int C, int T,
                        int OC, int K, int dilation, float *work)
{
    int ck = C * K, bt = B * T;
    float *col = work;                          /* (C*K, B*T) */
    float *g = work + (size_t)ck * (size_t)bt;  /* (OC, B*T) */
    if (dbias) bias_grad_add(dbias, dout, B, OC, T);
    if (!dw && !din) return;
    to_gemm_layout(g, dout, B, OC, T);
    if (dw) {
        /* dw (OC, C*K) += g (OC, B*T) @ col^T (B*T, C*K) */
        im2col(col, in, B, C, T, K, dilation);
        cblas_sgemm(CblasRowMajor, CblasNoTrans, CblasTrans, OC, ck, bt,
                    1.0f, g, bt, col, bt, 1.0f, dw, ck);
    }
    if (din) {
        /* dcol (C*K, B*T) = w^T (C*K, OC) @ g (OC, B*T), reusing col */
        cblas_sgemm(CblasRowMajor, CblasTrans, CblasNoTrans, ck, bt, OC,
                    1.0f, w, ck, g, bt, 0.0f, col, bt);
        col2im_add(din, col, B, C, T, K, dilation);
    }
}

void nn_conv1d_transpose_forward(float *out, const float *in, const float *w,
                                 const float *bias, int B, int C, int T,
                                 int OC, int K, int dilation, float *work)
{
    int ck = C * K, bt = B * T;
    float *col = work;                          /* (C*K, B*T) */
    float *h = work + (size_t)ck * (size_t)bt;  /* (OC, B*T) */
    to_gemm_layout(h, in, B, OC, T);
    /* col (C*K, B*T) = w^T (C*K, OC) @ h (OC, B*T); out = col2im(col) */
    cblas_sgemm(CblasRowMajor, CblasTrans, CblasNoTrans, ck, bt, OC,
                1.0f, w, ck, h, bt, 0.0f, col, bt);
    memset(out, 0, (size_t)B * (size_t)C * (size_t)T * sizeof *out);
    col2im_add(out, col, B, C, T, K, dilation);
    if (bias) {
        for (int b = 0; b < B; b++)
            for (int c = 0; c < C; c++) {
                float *y = out + ((size_t)b * (size_t)C + (size_t)c) * (size_t)T;
                for (int t = 0; t < T; t++) y[t] += bias[c];
            }
    }
}

void nn_conv1d_transpose_backward(float *din, float *dw, float *dbias,
                                  const float *dout, const float *in,
                                  const float *w, int B, int C, int T, int OC,
                                  int K, int dilation, float *work)
{
    int ck = C * K, bt = B * T;
    float *col = work;                          /* (C*K, B*T) */
    float *h = work + (size_t)ck * (size_t)bt;  /* (OC, B*T) */
    if (dbias) bias_grad_add(dbias, dout, B, C, T);
    if (!dw && !din) return;
    /* The forward is col2im(w^T h), so its adjoint in h is w @ im2col(g)
     * and its weight gradient h @ im2col(g)^T. */
    im2col(col, dout, B, C, T, K, dilation);
    if (dw) {
        to_gemm_layout(h, in, B, OC, T);
        /* dw (OC, C*K) += h (OC, B*T) @ col^T (B*T, C*K) */
        cblas_sgemm(CblasRowMajor, CblasNoTrans, CblasTrans, OC, ck, bt,
                    1.0f, h, bt, col, bt, 1.0f, dw, ck);
    }
    if (din) {
        /* dh (OC, B*T) = w (OC, C*K) @ col (C*K, B*T), reusing h */
        cblas_sgemm(CblasRowMajor, CblasNoTrans, CblasNoTrans, OC, bt, ck,
                    1.0f, w, ck, col, bt, 0.0f, h, bt);
        from_gemm_layout(din, h, NULL, B, OC, T, 1);
    }
}

/* ---- elementwise layers ------------------------------------------------ */

void nn_relu_forward(float *out, const float *in, size_t n)
{
    for (size_t i = 0; i < n; i++) out[i] = in[i] > 0.0f ? in[i] : 0.0f;
}

void nn_relu_backward(float *din, const float *dout, const float *out, size_t n)
{
    for (size_t i = 0; i < n; i++)
        if (out[i] > 0.0f) din[i] += dout[i];
}

void nn_dropout_mask(float *mask, size_t n, float p, nn_rng *rng)
{
    if (p <= 0.0f) {
        for (size_t i = 0; i < n; i++) mask[i] = 1.0f;
        return;
    }
    float keep = 1.0f / (1.0f - p);
    for (size_t i = 0; i < n; i++) mask[i] = nn_rng_uniform(rng) < p ? 0.0f : keep;
}

void nn_dropout_forward(float *out, const float *in, const float *mask, size_t n)
{
    for (size_t i = 0; i < n; i++) out[i] = in[i] * mask[i];
}

void nn_dropout_backward(float *din, const float *dout, const float *mask,
                         size_t n)
{
    for (size_t i = 0; i < n; i++) din[i] += dout[i] * mask[i];
}

float nn_l1_forward(const float *x, size_t n, float alpha)
{
    double s = 0.0;
    for (size_t i = 0; i < n; i++) s += fabs((double)x[i]);
    return (float)((double)alpha * s);
}

void nn_l1_backward(float *dx, const float *x, size_t n, float alpha)
{
    for (size_t i = 0; i < n; i++) {
        if (x[i] > 0.0f) dx[i] += alpha;
        else if (x[i] < 0.0f) dx[i] -= alpha;
    }
}

/* Sum of the weights (n when there are none). */
static double weight_sum(const float *wt, size_t n)
{
    if (!wt) return (double)n;
    double s = 0.0;
    for (size_t i = 0; i < n; i++) s += (double)wt[i];
    return s;
}

float nn_mse_forward(const float *pred, const float *target, const float *wt,
                     size_t n)
{
    double sw = weight_sum(wt, n), s = 0.0;
    if (sw == 0.0) return 0.0f;
    for (size_t i = 0; i < n; i++) {
        double e = (double)pred[i] - (double)target[i];
        s += (wt ? (double)wt[i] : 1.0) * e * e;
    }
    return (float)(s / sw);
}

void nn_mse_backward(float *dpred, const float *pred, const float *target,
                     const float *wt, size_t n, float dloss)
{
    double sw = weight_sum(wt, n);
    if (sw == 0.0) return;
    float scale = (float)(2.0 * (double)dloss / sw);
    for (size_t i = 0; i < n; i++) {
        float e = pred[i] - target[i];
        dpred[i] += scale * (wt ? wt[i] : 1.0f) * e;
    }
}

/* ---- optimiser ---------------------------------------------------------- */

nn_adam nn_adam_defaults(void)
{
    nn_adam a = {1e-3f, 0.9f, 0.999f, 1e-8f, 0.0f};
    return a;
}

void nn_adam_step(float *p, const float *g, float *m, float *v, size_t n,
                  const nn_adam *cfg, long t)
{
    float b1 = cfg->beta1, b2 = cfg->beta2, lr = cfg->lr;
    float eps = cfg->eps, wd = cfg->weight_decay;
    /* Bias corrections in double: 1 - 0.999^t loses digits in float. */
    float c1 = (float)(1.0 - pow((double)b1, (double)t));
    float c2 = (float)(1.0 - pow((double)b2, (double)t));
    for (size_t i = 0; i < n; i++) {
        float mi = b1 * m[i] + (1.0f - b1) * g[i];
        float vi = b2 * v[i] + (1.0f - b2) * g[i] * g[i];
        m[i] = mi;
        v[i] = vi;
        float mhat = mi / c1, vhat = vi / c2;
        p[i] -= lr * (mhat / (sqrtf(vhat) + eps) + wd * p[i]);
    }
}

/* ---- the parameter block ------------------------------------------------ */

void nn_params_init(nn_params *p)
{
    memset(p, 0, sizeof *p);
}

int nn_params_add(nn_params *p, const char *name, int ndim, const int *shape,
                  pnb_err *err)
{
    if (p->params)
        return pnb_err_set(err, "nn_params_add '%s': block already allocated", name);
    if (p->count >= NN_PARAMS_MAX)
        return pnb_err_set(err, "nn_params_add '%s': more than %d tensors", name,
                           NN_PARAMS_MAX);
    size_t len = strlen(name);
    if (len == 0 || len >= NN_NAME_MAX)
        return pnb_err_set(err, "nn_params_add: name '%s' empty or longer than %d",
                           name, NN_NAME_MAX - 1);
    if (nn_params_find(p, name) >= 0)
        return pnb_err_set(err, "nn_params_add: duplicate tensor name '%s'", name);
    if (ndim < 1 || ndim > NN_MAX_DIMS)
        return pnb_err_set(err, "nn_params_add '%s': %d dims (1..%d)", name, ndim,
                           NN_MAX_DIMS);
    nn_tensor *t = &p->t[p->count];
    size_t size = 1;
    for (int i = 0; i < NN_MAX_DIMS; i++) {
        int d = i < ndim ? shape[i] : 1;
        if (d < 1)
            return pnb_err_set(err, "nn_params_add '%s': dim %d is %d", name, i, d);
        t->shape[i] = d;
        size *= (size_t)d;
    }
    memcpy(t->name, name, len + 1);
    t->ndim = ndim;
    t->offset = p->total;
    t->size = size;
    p->total += size;
    return p->count++;
}

static float *alloc_block(size_t n)
{
    void *mem = NULL;
    if (posix_memalign(&mem, 64, n * sizeof(float)) != 0) return NULL;
    memset(mem, 0, n * sizeof(float));
    return mem;
}

/* The parameters always; the gradients and Adam's moments (three times
 * the parameters again) only for a block that will train. */
static int params_alloc(nn_params *p, int train, pnb_err *err)
{
    if (p->params) return pnb_err_set(err, "nn_params_alloc: already allocated");
    if (p->total == 0) return pnb_err_set(err, "nn_params_alloc: no tensors registered");
    p->params = alloc_block(p->total);
    if (train) {
        p->grads = alloc_block(p->total);
        p->m = alloc_block(p->total);
        p->v = alloc_block(p->total);
    }
    if (!p->params || (train && (!p->grads || !p->m || !p->v))) {
        size_t mb = (train ? 4u : 1u) * p->total * sizeof(float) >> 20;
        free(p->params);
        free(p->grads);
        free(p->m);
        free(p->v);
        p->params = p->grads = p->m = p->v = NULL;
        return pnb_err_set(err, "nn_params_alloc: out of memory (%zu MiB)", mb);
    }
    p->step = 0;
    return 0;
}

int nn_params_alloc(nn_params *p, pnb_err *err)
{
    return params_alloc(p, 1, err);
}

int nn_params_alloc_infer(nn_params *p, pnb_err *err)
{
    return params_alloc(p, 0, err);
}

void nn_params_free(nn_params *p)
{
    free(p->params);
    free(p->grads);
    free(p->m);
    free(p->v);
    nn_params_init(p);
}

int nn_params_find(const nn_params *p, const char *name)
{
    for (int i = 0; i < p->count; i++)
        if (strcmp(p->t[i].name, name) == 0) return i;
    return -1;
}

float *nn_params_get(const nn_params *p, int i)
{
    return p->params + p->t[i].offset;
}

float *nn_params_grad(const nn_params *p, int i)
{
    return p->grads + p->t[i].offset;
}

void nn_params_zero_grad(nn_params *p)
{
    memset(p->grads, 0, p->total * sizeof *p->grads);
}

void nn_params_adam(nn_params *p, const nn_adam *cfg)
{
    p->step++;
    nn_adam_step(p->params, p->grads, p->m, p->v, p->total, cfg, p->step);
}

/* ---- scratch memory ----------------------------------------------------- */

float *nn_workspace_reserve(nn_workspace *ws, size_t n, pnb_err *err)
{
    if (n <= ws->cap && ws->buf) return ws->buf;
    float *buf = alloc_block(n ? n : 1);
    if (!buf) {
        pnb_err_set(err, "nn_workspace: out of memory (%zu floats)", n);
        return NULL;
    }
    free(ws->buf);
    ws->buf = buf;
    ws->cap = n;
    return buf;
}

void nn_workspace_free(nn_workspace *ws)
{
    free(ws->buf);
    ws->buf = NULL;
    ws->cap = 0;
}
