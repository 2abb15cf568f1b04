/* Tests of model/nn: every backward pass against central finite
 * differences of its forward, the forward convolutions against a direct
 * double-precision loop, the adjoint identity of the transposed conv, a
 * small conv-relu-dropout-convT-mse chain with tied weights, Adam against
 * hand-computed steps, the parameter block, the workspace and thread
 * determinism.  PyTorch agreement is in test_nn_golden.c.
 *
 * Finite differences run in float32 (the layers are float32) with the
 * loss summed in double.  The step h is measured as the difference of the
 * two perturbed floats, not assumed to be 2*eps.  A gradient component
 * passes when |fd - analytic| <= FD_RTOL * max(|fd|, |analytic|, FD_FLOOR).
 */
#include "model/nn.h"
#include "tests/support/check.h"
#include "tests/support/util.h"

#define FD_EPS 1e-3f
/* Convolutions are linear in each of x, w and b separately, so their
 * central difference has no truncation error at any step; a larger step
 * only divides the float32 rounding noise of the forward (which reaches
 * ~1e-2 relative at K = 25 with 1e-3). */
#define FD_EPS_LINEAR 1e-2f
#define FD_RTOL 1e-2
#define FD_FLOOR 1e-1
/* Gradient outputs are pre-filled with this, to check they accumulate. */
#define PREFILL 0.5f

static void fill(float *x, size_t n, float bound, nn_rng *rng)
{
    nn_fill_uniform(x, n, bound, rng);
}

static void set_all(float *x, size_t n, float v)
{
    for (size_t i = 0; i < n; i++) x[i] = v;
}

static double dot_d(const float *a, const float *b, size_t n)
{
    double s = 0.0;
    for (size_t i = 0; i < n; i++) s += (double)a[i] * (double)b[i];
    return s;
}

static int close_rel(double a, double b, double rtol, double floor_)
{
    double m = fmax(fmax(fabs(a), fabs(b)), floor_);
    return fabs(a - b) <= rtol * m;
}

/* Compares analytic gradients (an - PREFILL) with finite differences fd
 * over n components; returns the number of mismatches and reports the
 * first few. */
static int compare_grad(const char *what, const float *an, const double *fd,
                        const unsigned char *skip, size_t n, double *worst)
{
    int bad = 0;
    for (size_t i = 0; i < n; i++) {
        if (skip && skip[i]) continue;
        double a = (double)an[i] - (double)PREFILL;
        double m = fmax(fmax(fabs(a), fabs(fd[i])), FD_FLOOR);
        double r = fabs(a - fd[i]) / m;
        if (r > *worst) *worst = r;
        if (r > FD_RTOL) {
            if (bad < 5)
                fprintf(stderr, "  %s[%zu]: analytic %.7g fd %.7g\n", what, i, a, fd[i]);
            bad++;
        }
    }
    return bad;
}

/* ---- convolution: reference, finite differences ----------------------- */

typedef struct conv_case {
    int B, C, T, OC, K, d;
} conv_case;

/* Direct double-precision conv1d with the documented 'same' padding. */
static void ref_conv(double *out, const float *x, const float *w,
                     const float *b, const conv_case *q)
{
    int left = q->d * (q->K - 1) / 2;
    for (int bb = 0; bb < q->B; bb++)
        for (int o = 0; o < q->OC; o++)
            for (int t = 0; t < q->T; t++) {
                double s = b ? (double)b[o] : 0.0;
                for (int c = 0; c < q->C; c++)
                    for (int k = 0; k < q->K; k++) {
                        int ti = t + k * q->d - left;
                        if (ti < 0 || ti >= q->T) continue;
                        s += (double)w[(o * q->C + c) * q->K + k]
                             * (double)x[(bb * q->C + c) * q->T + ti];
                    }
                out[(bb * q->OC + o) * q->T + t] = s;
            }
}

/* Direct transposed conv: scatter every input sample through the kernel. */
static void ref_convt(double *out, const float *h, const float *w,
                      const float *b, const conv_case *q)
{
    int left = q->d * (q->K - 1) / 2;
    for (int bb = 0; bb < q->B; bb++)
        for (int c = 0; c < q->C; c++)
            for (int s = 0; s < q->T; s++)
                out[(bb * q->C + c) * q->T + s] = b ? (double)b[c] : 0.0;
    for (int bb = 0; bb < q->B; bb++)
        for (int o = 0; o < q->OC; o++)
            for (int t = 0; t < q->T; t++)
                for (int c = 0; c < q->C; c++)
                    for (int k = 0; k < q->K; k++) {
                        int s = t + k * q->d - left;
                        if (s < 0 || s >= q->T) continue;
                        out[(bb * q->C + c) * q->T + s] +=
                            (double)w[(o * q->C + c) * q->K + k]
                            * (double)h[(bb * q->OC + o) * q->T + t];
                    }
}

/* loss = <g, layer(x, w, b)>, summed in double. */
static double conv_loss(const conv_case *q, int transpose, const float *x,
                        const float *w, const float *b, const float *g,
                        float *out, float *work)
{
    size_t nout;
    if (transpose) {
        nn_conv1d_transpose_forward(out, x, w, b, q->B, q->C, q->T, q->OC, q->K,
                                    q->d, work);
        nout = (size_t)q->B * (size_t)q->C * (size_t)q->T;
    } else {
        nn_conv1d_forward(out, x, w, b, q->B, q->C, q->T, q->OC, q->K, q->d, work);
        nout = (size_t)q->B * (size_t)q->OC * (size_t)q->T;
    }
    return dot_d(out, g, nout);
}

/* Finite differences of conv_loss in every component of v (n). */
static void fd_all(double *fd, float *v, size_t n, const conv_case *q,
                   int transpose, const float *x, const float *w,
                   const float *b, const float *g, float *out, float *work)
{
    for (size_t i = 0; i < n; i++) {
        float v0 = v[i];
        float vp = v0 + FD_EPS_LINEAR, vm = v0 - FD_EPS_LINEAR;
        v[i] = vp;
        double lp = conv_loss(q, transpose, x, w, b, g, out, work);
        v[i] = vm;
        double lm = conv_loss(q, transpose, x, w, b, g, out, work);
        v[i] = v0;
        fd[i] = (lp - lm) / ((double)vp - (double)vm);
    }
}

static void test_conv_case(const conv_case *q, int transpose, nn_rng *rng)
{
    /* For the transposed conv the input has OC channels, the output C. */
    int cin = transpose ? q->OC : q->C, cout = transpose ? q->C : q->OC;
    size_t nx = (size_t)q->B * (size_t)cin * (size_t)q->T;
    size_t ny = (size_t)q->B * (size_t)cout * (size_t)q->T;
    size_t nw = (size_t)q->OC * (size_t)q->C * (size_t)q->K;
    size_t nb = (size_t)cout;
    float *x = tu_falloc(nx), *w = tu_falloc(nw), *b = tu_falloc(nb), *g = tu_falloc(ny);
    float *y = tu_falloc(ny), *dx = tu_falloc(nx), *dw = tu_falloc(nw), *db = tu_falloc(nb);
    float *dx2 = tu_falloc(nx), *dw2 = tu_falloc(nw), *db2 = tu_falloc(nb);
    float *work = tu_falloc(nn_conv1d_work_floats(q->B, q->C, q->T, q->OC, q->K));
    double *ref = calloc(ny, sizeof *ref);
    double *fd = calloc(nx + nw + nb, sizeof *fd);
    fill(x, nx, 1.0f, rng);
    fill(w, nw, 1.0f, rng);
    fill(b, nb, 1.0f, rng);
    fill(g, ny, 1.0f, rng);
    char tag[96];
    snprintf(tag, sizeof tag, "%s B=%d C=%d T=%d OC=%d K=%d d=%d",
             transpose ? "convT" : "conv", q->B, q->C, q->T, q->OC, q->K, q->d);

    /* Forward against the direct loop. */
    conv_loss(q, transpose, x, w, b, g, y, work);
    if (transpose) ref_convt(ref, x, w, b, q);
    else ref_conv(ref, x, w, b, q);
    int fbad = 0;
    for (size_t i = 0; i < ny; i++)
        if (!close_rel((double)y[i], ref[i], 1e-5, 1.0)) fbad++;
    CHECK_MSG(fbad == 0, "%s: forward differs from direct loop at %d points", tag, fbad);

    /* Backward, pre-filled to check accumulation. */
    set_all(dx, nx, PREFILL);
    set_all(dw, nw, PREFILL);
    set_all(db, nb, PREFILL);
    if (transpose)
        nn_conv1d_transpose_backward(dx, dw, db, g, x, w, q->B, q->C, q->T, q->OC,
                                     q->K, q->d, work);
    else
        nn_conv1d_backward(dx, dw, db, g, x, w, q->B, q->C, q->T, q->OC, q->K, q->d,
                           work);
    double worst = 0.0;
    fd_all(fd, x, nx, q, transpose, x, w, b, g, y, work);
    int bx = compare_grad("dx", dx, fd, NULL, nx, &worst);
    fd_all(fd, w, nw, q, transpose, x, w, b, g, y, work);
    int bw = compare_grad("dw", dw, fd, NULL, nw, &worst);
    fd_all(fd, b, nb, q, transpose, x, w, b, g, y, work);
    int bb = compare_grad("db", db, fd, NULL, nb, &worst);
    CHECK_MSG(bx + bw + bb == 0, "%s: %d dx, %d dw, %d db mismatches (worst rel %.3g)",
              tag, bx, bw, bb, worst);

    /* NULL outputs skip work but do not change the others' values. */
    set_all(dx2, nx, PREFILL);
    set_all(dw2, nw, PREFILL);
    set_all(db2, nb, PREFILL);
    if (transpose) {
        nn_conv1d_transpose_backward(dx2, NULL, NULL, g, x, w, q->B, q->C, q->T,
                                     q->OC, q->K, q->d, work);
        nn_conv1d_transpose_backward(NULL, dw2, NULL, g, x, w, q->B, q->C, q->T,
                                     q->OC, q->K, q->d, work);
        nn_conv1d_transpose_backward(NULL, NULL, db2, g, x, w, q->B, q->C, q->T,
                                     q->OC, q->K, q->d, work);
    } else {
        nn_conv1d_backward(dx2, NULL, NULL, g, x, w, q->B, q->C, q->T, q->OC, q->K,
                           q->d, work);
        nn_conv1d_backward(NULL, dw2, NULL, g, x, w, q->B, q->C, q->T, q->OC, q->K,
                           q->d, work);
        nn_conv1d_backward(NULL, NULL, db2, g, x, w, q->B, q->C, q->T, q->OC, q->K,
                           q->d, work);
    }
    CHECK_MSG(memcmp(dx, dx2, nx * sizeof *dx) == 0 && memcmp(dw, dw2, nw * sizeof *dw) == 0
                  && memcmp(db, db2, nb * sizeof *db) == 0,
              "%s: gradients with NULL outputs differ", tag);

    free(x); free(w); free(b); free(g); free(y); free(dx); free(dw); free(db);
    free(dx2); free(dw2); free(db2); free(work); free(ref); free(fd);
}

static void test_conv_gradients(void)
{
    static const int ks[] = {1, 2, 5, 25};
    static const int ds[] = {1, 2, 3};
    nn_rng rng;
    nn_rng_seed(&rng, 12345);
    for (size_t i = 0; i < PNB_ARRAY_LEN(ks); i++)
        for (size_t j = 0; j < PNB_ARRAY_LEN(ds); j++) {
            conv_case q = {2, 3, 30, 4, ks[i], ds[j]};
            test_conv_case(&q, 0, &rng);
            test_conv_case(&q, 1, &rng);
        }
    /* A receptive field far longer than the signal, and a single sample. */
    conv_case shortq = {3, 2, 7, 5, 25, 1};
    test_conv_case(&shortq, 0, &rng);
    test_conv_case(&shortq, 1, &rng);
    conv_case one = {2, 2, 1, 3, 4, 2};
    test_conv_case(&one, 0, &rng);
    test_conv_case(&one, 1, &rng);
}

static void test_pad_left(void)
{
    CHECK_INT(nn_conv1d_pad_left(1, 1), 0);
    CHECK_INT(nn_conv1d_pad_left(5, 1), 2);
    CHECK_INT(nn_conv1d_pad_left(5, 2), 4);
    CHECK_INT(nn_conv1d_pad_left(4, 1), 1); /* total 3: 1 left, 2 right */
    CHECK_INT(nn_conv1d_pad_left(4, 3), 4); /* total 9: 4 left, 5 right */
    CHECK_INT(nn_conv1d_pad_left(2, 1), 0);
    CHECK_INT(nn_conv1d_pad_left(25, 1), 12);
}

/* <conv(x), y> = <x, convT(y)> for the bias-free layers. */
static void test_adjoint(void)
{
    static const conv_case cases[] = {
        {2, 3, 17, 4, 5, 2}, {1, 64, 40, 256, 25, 1}, {3, 5, 20, 2, 4, 1},
        {2, 4, 16, 6, 2, 3}, {4, 3, 9, 3, 1, 1},      {2, 2, 11, 3, 6, 2},
    };
    nn_rng rng;
    nn_rng_seed(&rng, 777);
    for (size_t i = 0; i < PNB_ARRAY_LEN(cases); i++) {
        const conv_case *q = &cases[i];
        size_t nx = (size_t)q->B * (size_t)q->C * (size_t)q->T;
        size_t ny = (size_t)q->B * (size_t)q->OC * (size_t)q->T;
        size_t nw = (size_t)q->OC * (size_t)q->C * (size_t)q->K;
        float *x = tu_falloc(nx), *y = tu_falloc(ny), *w = tu_falloc(nw);
        float *cx = tu_falloc(ny), *ty = tu_falloc(nx);
        float *work = tu_falloc(nn_conv1d_work_floats(q->B, q->C, q->T, q->OC, q->K));
        fill(x, nx, 1.0f, &rng);
        fill(y, ny, 1.0f, &rng);
        fill(w, nw, 1.0f, &rng);
        nn_conv1d_forward(cx, x, w, NULL, q->B, q->C, q->T, q->OC, q->K, q->d, work);
        nn_conv1d_transpose_forward(ty, y, w, NULL, q->B, q->C, q->T, q->OC, q->K,
                                    q->d, work);
        double a = dot_d(cx, y, ny), b = dot_d(x, ty, nx);
        /* Scale: the sum of |terms|, so the tolerance tracks float rounding. */
        double scale = 0.0;
        for (size_t j = 0; j < ny; j++) scale += fabs((double)cx[j] * (double)y[j]);
        CHECK_MSG(fabs(a - b) <= 1e-5 * scale,
                  "adjoint K=%d d=%d C=%d OC=%d: <conv x, y> %.9g vs <x, convT y> %.9g",
                  q->K, q->d, q->C, q->OC, a, b);
        free(x); free(y); free(w); free(cx); free(ty); free(work);
    }
}

/* ---- elementwise layers, losses ----------------------------------------- */

static void test_relu(void)
{
    enum { N = 200 };
    float x[N], g[N], y[N], dx[N], z[N];
    double fd[N];
    unsigned char skip[N];
    nn_rng rng;
    nn_rng_seed(&rng, 3);
    fill(x, N, 1.0f, &rng);
    fill(g, N, 1.0f, &rng);
    x[0] = 0.0f; /* the kink itself: subgradient 0 */
    nn_relu_forward(y, x, N);
    set_all(dx, N, PREFILL);
    nn_relu_backward(dx, g, y, N);
    for (int i = 0; i < N; i++) {
        float xp = x[i] + FD_EPS, xm = x[i] - FD_EPS;
        double lp = xp > 0.0f ? (double)xp : 0.0, lm = xm > 0.0f ? (double)xm : 0.0;
        fd[i] = (double)g[i] * (lp - lm) / ((double)xp - (double)xm);
        skip[i] = fabsf(x[i]) <= FD_EPS; /* no derivative across the kink */
    }
    double worst = 0.0;
    CHECK_INT(compare_grad("relu dx", dx, fd, skip, N, &worst), 0);
    CHECK_NEAR(dx[0], PREFILL, 0.0);
    int neg = 0;
    for (int i = 0; i < N; i++) neg += x[i] < 0.0f && y[i] == 0.0f;
    CHECK(neg > N / 4);
    memcpy(z, x, sizeof z);
    nn_relu_forward(z, z, N); /* in place */
    CHECK(memcmp(z, y, sizeof z) == 0);
}

static void test_dropout(void)
{
    enum { N = 20000 };
    static float mask[N], mask2[N], x[N], g[N], y[N], dx[N];
    nn_rng rng, rng2;
    nn_rng_seed(&rng, 99);
    rng2 = rng;
    const float p = 0.3f, keep = 1.0f / (1.0f - p);
    nn_dropout_mask(mask, N, p, &rng);
    nn_dropout_mask(mask2, N, p, &rng2);
    CHECK(memcmp(mask, mask2, sizeof mask) == 0); /* same seed, same mask */
    int zeros = 0, others = 0;
    for (int i = 0; i < N; i++) {
        if (mask[i] == 0.0f) zeros++;
        else if (mask[i] != keep) others++;
    }
    CHECK_NEAR((double)zeros / N, (double)p, 0.015);
    CHECK_INT(others, 0);
    nn_dropout_mask(mask2, N, p, &rng2); /* the stream moves on */
    CHECK(memcmp(mask, mask2, sizeof mask) != 0);

    /* The layer is linear for a fixed mask: check value and gradient. */
    fill(x, N, 1.0f, &rng);
    fill(g, N, 1.0f, &rng);
    nn_dropout_forward(y, x, mask, N);
    set_all(dx, N, PREFILL);
    nn_dropout_backward(dx, g, mask, N);
    int bad = 0;
    for (int i = 0; i < N; i++) {
        float xp = x[i] + FD_EPS, xm = x[i] - FD_EPS;
        double fd = (double)g[i] * ((double)(xp * mask[i]) - (double)(xm * mask[i]))
                    / ((double)xp - (double)xm);
        if (!close_rel((double)dx[i] - (double)PREFILL, fd, FD_RTOL, FD_FLOOR)) bad++;
        if (y[i] != x[i] * mask[i]) bad++;
    }
    CHECK_INT(bad, 0);
    nn_dropout_mask(mask2, 16, 0.0f, &rng);
    for (int i = 0; i < 16; i++) CHECK_NEAR(mask2[i], 1.0, 0.0);
}

static void test_l1(void)
{
    enum { N = 100 };
    float x[N], dx[N];
    double fd[N];
    unsigned char skip[N];
    nn_rng rng;
    nn_rng_seed(&rng, 5);
    fill(x, N, 2.0f, &rng);
    x[0] = 0.0f;
    const float alpha = 0.25f;
    double s = 0.0;
    for (int i = 0; i < N; i++) s += fabs((double)x[i]);
    CHECK_NEAR(nn_l1_forward(x, N, alpha), 0.25 * s, 1e-5 * s);
    set_all(dx, N, PREFILL);
    nn_l1_backward(dx, x, N, alpha);
    for (int i = 0; i < N; i++) {
        float v = x[i], vp = v + FD_EPS, vm = v - FD_EPS;
        x[i] = vp;
        double lp = (double)nn_l1_forward(x, N, alpha);
        x[i] = vm;
        double lm = (double)nn_l1_forward(x, N, alpha);
        x[i] = v;
        fd[i] = (lp - lm) / ((double)vp - (double)vm);
        skip[i] = fabsf(v) <= FD_EPS;
    }
    double worst = 0.0;
    CHECK_INT(compare_grad("l1 dx", dx, fd, skip, N, &worst), 0);
    CHECK_NEAR(dx[0], PREFILL, 0.0); /* sign(0) = 0 */
}

static void test_mse(void)
{
    float p3[3] = {1, 2, 3}, t3[3] = {0, 0, 0}, w3[3] = {1, 0, 1};
    CHECK_NEAR(nn_mse_forward(p3, t3, NULL, 3), 14.0 / 3.0, 1e-6);
    CHECK_NEAR(nn_mse_forward(p3, t3, w3, 3), 5.0, 1e-6);
    float z3[3] = {0, 0, 0}, d3[3] = {0, 0, 0};
    CHECK_NEAR(nn_mse_forward(p3, t3, z3, 3), 0.0, 0.0);
    nn_mse_backward(d3, p3, t3, z3, 3, 1.0f);
    CHECK_NEAR(d3[0], 0.0, 0.0);

    enum { N = 60 };
    float pred[N], tgt[N], wt[N], dp[N];
    double fd[N];
    nn_rng rng;
    nn_rng_seed(&rng, 8);
    fill(pred, N, 1.0f, &rng);
    fill(tgt, N, 1.0f, &rng);
    for (int i = 0; i < N; i++) wt[i] = (i % 3) ? 1.0f : 0.0f;
    for (int weighted = 0; weighted < 2; weighted++) {
        const float *wp = weighted ? wt : NULL;
        const float dloss = 1.5f;
        set_all(dp, N, PREFILL);
        nn_mse_backward(dp, pred, tgt, wp, N, dloss);
        for (int i = 0; i < N; i++) {
            float v = pred[i], vp = v + FD_EPS, vm = v - FD_EPS;
            pred[i] = vp;
            double lp = (double)nn_mse_forward(pred, tgt, wp, N);
            pred[i] = vm;
            double lm = (double)nn_mse_forward(pred, tgt, wp, N);
            pred[i] = v;
            fd[i] = (double)dloss * (lp - lm) / ((double)vp - (double)vm);
        }
        /* The loss is ~0.3 and each probe moves it by ~1e-5, so the float
         * loss leaves ~1e-2 relative noise in the difference. */
        int bad = 0;
        for (int i = 0; i < N; i++)
            if (!close_rel((double)dp[i] - (double)PREFILL, fd[i], 2e-2, 0.05)) bad++;
        CHECK_MSG(bad == 0, "mse %s: %d gradient mismatches", weighted ? "weighted" : "plain",
                  bad);
    }
}

/* ---- a small tied autoencoder chain ------------------------------------ */

/* x (B,C,T) -> conv(w, b1) -> relu -> dropout(mask) -> convT(w, b2) -> y,
 * loss = mse(y, x) + l1(w).  Returns the loss and the relu pattern. */
typedef struct chain {
    conv_case q;
    float *x, *w, *b1, *b2, *mask, *h, *hr, *hd, *y, *work;
    float alpha;
} chain;

static double chain_loss(chain *c, unsigned char *pattern)
{
    const conv_case *q = &c->q;
    size_t nh = (size_t)q->B * (size_t)q->OC * (size_t)q->T;
    size_t nx = (size_t)q->B * (size_t)q->C * (size_t)q->T;
    size_t nw = (size_t)q->OC * (size_t)q->C * (size_t)q->K;
    nn_conv1d_forward(c->h, c->x, c->w, c->b1, q->B, q->C, q->T, q->OC, q->K, q->d,
                      c->work);
    nn_relu_forward(c->hr, c->h, nh);
    nn_dropout_forward(c->hd, c->hr, c->mask, nh);
    nn_conv1d_transpose_forward(c->y, c->hd, c->w, c->b2, q->B, q->C, q->T, q->OC,
                                q->K, q->d, c->work);
    if (pattern)
        for (size_t i = 0; i < nh; i++) pattern[i] = c->h[i] > 0.0f;
    return (double)nn_mse_forward(c->y, c->x, NULL, nx)
           + (double)nn_l1_forward(c->w, nw, c->alpha);
}

static void test_chain(void)
{
    chain c;
    memset(&c, 0, sizeof c);
    c.q = (conv_case){2, 3, 24, 6, 5, 2};
    const conv_case *q = &c.q;
    size_t nx = (size_t)q->B * (size_t)q->C * (size_t)q->T;
    size_t nh = (size_t)q->B * (size_t)q->OC * (size_t)q->T;
    size_t nw = (size_t)q->OC * (size_t)q->C * (size_t)q->K;
    nn_rng rng;
    nn_rng_seed(&rng, 2024);
    c.alpha = 0.01f;
    c.x = tu_falloc(nx); c.w = tu_falloc(nw); c.b1 = tu_falloc((size_t)q->OC);
    c.b2 = tu_falloc((size_t)q->C); c.mask = tu_falloc(nh); c.h = tu_falloc(nh);
    c.hr = tu_falloc(nh); c.hd = tu_falloc(nh); c.y = tu_falloc(nx);
    c.work = tu_falloc(nn_conv1d_work_floats(q->B, q->C, q->T, q->OC, q->K));
    fill(c.x, nx, 1.0f, &rng);
    fill(c.w, nw, 0.3f, &rng);
    fill(c.b1, (size_t)q->OC, 0.2f, &rng);
    fill(c.b2, (size_t)q->C, 0.2f, &rng);
    nn_dropout_mask(c.mask, nh, 0.2f, &rng);

    /* Analytic gradients, in reverse order; w gets three contributions. */
    float *dx = tu_falloc(nx), *dw = tu_falloc(nw), *db1 = tu_falloc((size_t)q->OC);
    float *db2 = tu_falloc((size_t)q->C), *dy = tu_falloc(nx), *dhd = tu_falloc(nh);
    float *dhr = tu_falloc(nh), *dh = tu_falloc(nh);
    unsigned char *pat0 = malloc(nh), *patp = malloc(nh), *patm = malloc(nh);
    chain_loss(&c, pat0);
    set_all(dx, nx, PREFILL);
    set_all(dw, nw, PREFILL);
    set_all(db1, (size_t)q->OC, PREFILL);
    set_all(db2, (size_t)q->C, PREFILL);
    nn_mse_backward(dy, c.y, c.x, NULL, nx, 1.0f);
    nn_mse_backward(dx, c.x, c.y, NULL, nx, 1.0f); /* x is also the target */
    nn_conv1d_transpose_backward(dhd, dw, db2, dy, c.hd, c.w, q->B, q->C, q->T, q->OC,
                                 q->K, q->d, c.work);
    nn_dropout_backward(dhr, dhd, c.mask, nh);
    nn_relu_backward(dh, dhr, c.hr, nh);
    nn_conv1d_backward(dx, dw, db1, dh, c.x, c.w, q->B, q->C, q->T, q->OC, q->K, q->d,
                       c.work);
    nn_l1_backward(dw, c.w, nw, c.alpha);

    struct { const char *name; float *v, *g; size_t n; } ts[] = {
        {"x", c.x, dx, nx}, {"w", c.w, dw, nw},
        {"b1", c.b1, db1, (size_t)q->OC}, {"b2", c.b2, db2, (size_t)q->C},
    };
    for (size_t k = 0; k < PNB_ARRAY_LEN(ts); k++) {
        double *fd = calloc(ts[k].n, sizeof *fd);
        unsigned char *skip = calloc(ts[k].n, 1);
        int skipped = 0;
        for (size_t i = 0; i < ts[k].n; i++) {
            float v = ts[k].v[i], vp = v + FD_EPS, vm = v - FD_EPS;
            ts[k].v[i] = vp;
            double lp = chain_loss(&c, patp);
            ts[k].v[i] = vm;
            double lm = chain_loss(&c, patm);
            ts[k].v[i] = v;
            fd[i] = (lp - lm) / ((double)vp - (double)vm);
            /* A relu crossing its kink between the two probes, or an L1
             * term crossing zero, makes the difference meaningless. */
            skip[i] = memcmp(patp, pat0, nh) != 0 || memcmp(patm, pat0, nh) != 0
                      || (ts[k].v == c.w && fabsf(v) <= FD_EPS);
            skipped += skip[i];
        }
        double worst = 0.0;
        int bad = compare_grad(ts[k].name, ts[k].g, fd, skip, ts[k].n, &worst);
        CHECK_MSG(bad == 0 && skipped * 4 < (int)ts[k].n,
                  "chain d%s: %d mismatches, %d of %zu skipped (worst rel %.3g)",
                  ts[k].name, bad, skipped, ts[k].n, worst);
        free(fd);
        free(skip);
    }
    free(c.x); free(c.w); free(c.b1); free(c.b2); free(c.mask); free(c.h);
    free(c.hr); free(c.hd); free(c.y); free(c.work);
    free(dx); free(dw); free(db1); free(db2); free(dy); free(dhd); free(dhr); free(dh);
    free(pat0); free(patp); free(patm);
}

/* ---- Adam --------------------------------------------------------------- */

static void test_adam(void)
{
    nn_adam cfg = {0.01f, 0.9f, 0.999f, 1e-8f, 0.0f};
    float p[4] = {1.0f, -2.0f, 0.5f, 0.0f};
    float g1[4] = {0.1f, -0.2f, 0.0f, 3.0f};
    float g2[4] = {0.3f, 0.1f, 1.0f, -1.0f};
    float m[4] = {0}, v[4] = {0};
    /* Step 1: mhat = g, vhat = g^2, so each moves by lr * g / (|g| + eps),
     * i.e. by lr against the sign of its gradient, and not at all at 0. */
    nn_adam_step(p, g1, m, v, 4, &cfg, 1);
    CHECK_NEAR(p[0], 0.99, 1e-6);
    CHECK_NEAR(p[1], -1.99, 1e-6);
    CHECK_NEAR(p[2], 0.5, 0.0);
    CHECK_NEAR(p[3], -0.01, 1e-6);
    CHECK_NEAR(m[0], 0.01, 1e-8);
    CHECK_NEAR(v[3], 0.009, 2e-7); /* 1 - 0.999f is 1.3e-5 off in float */
    /* Step 2, component 0 by hand: m = 0.9*0.01 + 0.1*0.3 = 0.039,
     * v = 0.999*1e-5 + 0.001*0.09 = 9.999e-5, mhat = 0.039/0.19,
     * vhat = 9.999e-5/0.001999; p = 0.99 - 0.01*mhat/sqrt(vhat). */
    nn_adam_step(p, g2, m, v, 4, &cfg, 2);
    double mhat = 0.039 / 0.19, vhat = 9.999e-5 / 0.001999;
    CHECK_NEAR(p[0], 0.99 - 0.01 * mhat / sqrt(vhat), 1e-6);
    CHECK_NEAR(m[0], 0.039, 1e-7);
    CHECK_NEAR(v[0], 9.999e-5, 1e-8);
    /* Component 2 saw g = 0 then 1: m = 0.1, v = 0.001. */
    CHECK_NEAR(p[2], 0.5 - 0.01 * (0.1 / 0.19) / sqrt(0.001 / 0.001999), 1e-6);

    /* Decoupled weight decay with a zero gradient: p -= lr * wd * p. */
    nn_adam wd = {0.01f, 0.9f, 0.999f, 1e-8f, 0.1f};
    float q = 2.0f, gq = 0.0f, mq = 0.0f, vq = 0.0f;
    nn_adam_step(&q, &gq, &mq, &vq, 1, &wd, 1);
    CHECK_NEAR(q, 1.998, 1e-6);

    nn_adam d = nn_adam_defaults();
    CHECK_NEAR(d.lr, 1e-3, 1e-9);
    CHECK_NEAR(d.beta2, 0.999, 1e-7);
    CHECK_NEAR(d.weight_decay, 0.0, 0.0);
}

/* ---- parameter block, workspace ----------------------------------------- */

static void test_params(void)
{
    nn_params p;
    pnb_err err = {0};
    nn_params_init(&p);
    int iw = nn_params_add(&p, "enc.w", 3, (const int[]){6, 3, 5}, &err);
    int ib = nn_params_add(&p, "enc.b", 1, (const int[]){6}, &err);
    int ic = nn_params_add(&p, "dec.b", 1, (const int[]){3}, &err);
    CHECK_INT(iw, 0);
    CHECK_INT(ib, 1);
    CHECK_INT(ic, 2);
    CHECK_INT(nn_params_add(&p, "enc.b", 1, (const int[]){2}, &err), -1);
    CHECK(strstr(err.msg, "duplicate") != NULL);
    CHECK_INT(nn_params_add(&p, "bad", 2, (const int[]){2, 0}, &err), -1);
    CHECK_INT(nn_params_add(&p, "bad", 5, (const int[]){1, 1, 1, 1, 1}, &err), -1);
    CHECK_INT(p.total, 90 + 6 + 3);
    CHECK_INT(p.t[1].offset, 90);
    CHECK_INT(p.t[2].offset, 96);
    CHECK_INT(p.t[0].shape[3], 1);
    CHECK_INT(nn_params_alloc(&p, &err), 0);
    CHECK_INT(nn_params_add(&p, "late", 1, (const int[]){1}, &err), -1);
    CHECK_INT(((uintptr_t)p.params | (uintptr_t)p.grads | (uintptr_t)p.m
               | (uintptr_t)p.v) % 64, 0);
    CHECK_INT(nn_params_find(&p, "enc.b"), 1);
    CHECK_INT(nn_params_find(&p, "nope"), -1);
    CHECK(nn_params_get(&p, 1) == p.params + 90);
    CHECK(nn_params_grad(&p, 2) == p.grads + 96);
    int nonzero = 0;
    for (size_t i = 0; i < p.total; i++) nonzero += p.params[i] != 0.0f || p.grads[i] != 0.0f;
    CHECK_INT(nonzero, 0);
    set_all(p.grads, p.total, 1.0f);
    nn_params_zero_grad(&p);
    for (size_t i = 0; i < p.total; i++) nonzero += p.grads[i] != 0.0f;
    CHECK_INT(nonzero, 0);
    /* The block-wide Adam equals per-element Adam and counts steps. */
    set_all(p.grads, p.total, -1.0f);
    nn_adam cfg = nn_adam_defaults();
    nn_params_adam(&p, &cfg);
    CHECK_INT(p.step, 1);
    CHECK_NEAR(p.params[0], 1e-3, 1e-8);
    CHECK_NEAR(p.params[p.total - 1], 1e-3, 1e-8);
    nn_params_free(&p);
    CHECK(p.params == NULL && p.count == 0 && p.total == 0);
    nn_params_init(&p);
    CHECK_INT(nn_params_alloc(&p, &err), -1);

    nn_workspace ws = {0};
    float *a = nn_workspace_reserve(&ws, 1000, &err);
    CHECK(a != NULL && ws.cap == 1000 && (uintptr_t)a % 64 == 0);
    CHECK(nn_workspace_reserve(&ws, 10, &err) == a); /* no regrowth */
    CHECK(nn_workspace_reserve(&ws, 1000, &err) == a);
    float *b = nn_workspace_reserve(&ws, 5000, &err);
    CHECK(b != NULL && ws.cap == 5000);
    nn_workspace_free(&ws);
    CHECK(ws.buf == NULL && ws.cap == 0);
}

static void test_rng(void)
{
    nn_rng a, b;
    nn_rng_seed(&a, 0);
    nn_rng_seed(&b, 0);
    int same = 1;
    for (int i = 0; i < 100; i++) same &= nn_rng_u32(&a) == nn_rng_u32(&b);
    CHECK(same);
    nn_rng_seed(&b, 1);
    CHECK(nn_rng_u32(&a) != nn_rng_u32(&b));
    double s = 0.0, s2 = 0.0, mn = 1.0, mx = 0.0;
    enum { N = 100000 };
    for (int i = 0; i < N; i++) {
        double u = (double)nn_rng_uniform(&a);
        s += u;
        mn = fmin(mn, u);
        mx = fmax(mx, u);
    }
    CHECK_NEAR(s / N, 0.5, 0.005);
    CHECK(mn >= 0.0 && mx < 1.0);
    s = 0.0;
    for (int i = 0; i < N; i++) {
        double z = (double)nn_rng_normal(&a);
        s += z;
        s2 += z * z;
    }
    CHECK_NEAR(s / N, 0.0, 0.02);
    CHECK_NEAR(s2 / N, 1.0, 0.02);
}

/* Same inputs and thread count give bit-identical results, on shapes big
 * enough for OpenBLAS to actually split the work. */
static void test_determinism(void)
{
    const int B = 4, C = 64, T = 64, OC = 256, K = 25, d = 1;
    size_t nx = (size_t)B * C * T, ny = (size_t)B * OC * T, nw = (size_t)OC * C * K;
    float *x = tu_falloc(nx), *w = tu_falloc(nw), *g = tu_falloc(ny);
    float *work = tu_falloc(nn_conv1d_work_floats(B, C, T, OC, K));
    float *y[2], *dx[2], *dw[2];
    nn_rng rng;
    nn_rng_seed(&rng, 4242);
    fill(x, nx, 1.0f, &rng);
    fill(w, nw, 0.1f, &rng);
    fill(g, ny, 1.0f, &rng);
    int old = nn_get_threads();
    nn_set_threads(2);
    for (int r = 0; r < 2; r++) {
        y[r] = tu_falloc(ny);
        dx[r] = tu_falloc(nx);
        dw[r] = tu_falloc(nw);
        nn_conv1d_forward(y[r], x, w, NULL, B, C, T, OC, K, d, work);
        nn_conv1d_backward(dx[r], dw[r], NULL, g, x, w, B, C, T, OC, K, d, work);
    }
    CHECK(memcmp(y[0], y[1], ny * sizeof(float)) == 0);
    CHECK(memcmp(dx[0], dx[1], nx * sizeof(float)) == 0);
    CHECK(memcmp(dw[0], dw[1], nw * sizeof(float)) == 0);
    nn_set_threads(1);
    CHECK_INT(nn_get_threads(), 1);
    nn_set_threads(old);
    for (int r = 0; r < 2; r++) {
        free(y[r]);
        free(dx[r]);
        free(dw[r]);
    }
    free(x); free(w); free(g); free(work);
}

int main(void)
{
    test_pad_left();
    test_rng();
    test_conv_gradients();
    test_adjoint();
    test_relu();
    test_dropout();
    test_l1();
    test_mse();
    test_chain();
    test_adam();
    test_params();
    test_determinism();
    return check_summary("test_nn");
}
