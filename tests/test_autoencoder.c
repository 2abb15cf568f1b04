/* Tests of model/autoencoder: the forward against a direct double-precision
 * evaluation of paper eq. 1-3, the whole gradient (W0 through both the
 * encoder and the tied decoder, b0 through the encoder bias and the
 * H - b0 shift, the L1 term, the dropout mask) against central finite
 * differences, no allocation after the first step, bit-identical
 * training for the same seed, and a smoke run on a smooth synthetic
 * signal whose held-out reconstruction error must fall by a clear factor.
 */
#include "model/autoencoder.h"
#include "tests/support/check.h"
#include "tests/support/util.h"

#include <stdint.h>
#if defined(__GLIBC__)
#include <malloc.h>
#endif

/* Smooth synthetic motion-like features: per channel a sum of three sines
 * with fixed frequencies (0.1 .. 1.5 Hz at 30 fps) and per-sequence random
 * amplitude and phase, roughly unit variance. */
static void synth_sequence(float *seq, int T, nn_rng *rng)
{
    for (int c = 0; c < NN_FEAT; c++) {
        float amp[3], ph[3], fr[3];
        for (int k = 0; k < 3; k++) {
            amp[k] = 0.4f + 0.6f * nn_rng_uniform(rng);
            ph[k] = 6.2831853f * nn_rng_uniform(rng);
            fr[k] = 0.1f + 1.4f * (float)((c * 7 + k * 13) % 29) / 29.0f;
        }
        for (int t = 0; t < T; t++) {
            float v = 0.0f;
            for (int k = 0; k < 3; k++)
                v += amp[k] * sinf(6.2831853f * fr[k] * (float)t / 30.0f + ph[k]);
            seq[(size_t)t * NN_FEAT + (size_t)c] = v;
        }
    }
}

static nn_ae_config small_config(int m, int w0, int B, int T)
{
    nn_ae_config c = nn_ae_defaults();
    c.m = m;
    c.w0 = w0;
    c.max_batch = B;
    c.max_frames = T;
    return c;
}

/* ---- forward against the paper's equations ------------------------------ */

static void test_forward_reference(void)
{
    enum { B = 2, T = 11, M = 6, K = 5 };
    nn_ae_config cfg = small_config(M, K, B, T);
    cfg.alpha = 0.3f;
    nn_ae ae;
    pnb_err err = {0};
    CHECK_MSG(nn_ae_create(&ae, &cfg, &err) == 0, "%s", err.msg);
    nn_ae_init(&ae, 7);
    nn_rng rng;
    nn_rng_seed(&rng, 99);
    float *seq = tu_falloc((size_t)B * T * NN_FEAT);
    nn_fill_uniform(seq, (size_t)B * T * NN_FEAT, 1.0f, &rng);
    const float *win[B] = {seq, seq + (size_t)T * NN_FEAT};
    CHECK(nn_ae_set_input(&ae, win, B, T, &err) == 0);
    nn_ae_draw_dropout(&ae, B, T);
    nn_ae_forward(&ae, B, T, 1);

    /* Direct loops: H = ReLU(Xd * W0 + b0), Y = (H - b0) *^T W0. */
    static double h[B][M][T];
    int left = (K - 1) / 2, bad_h = 0, bad_y = 0;
    double rec = 0.0, l1 = 0.0;
    for (int b = 0; b < B; b++)
        for (int o = 0; o < M; o++)
            for (int t = 0; t < T; t++) {
                double s = (double)ae.b0[o];
                for (int c = 0; c < NN_FEAT; c++)
                    for (int k = 0; k < K; k++) {
                        int ti = t + k - left;
                        if (ti < 0 || ti >= T) continue;
                        size_t xi = ((size_t)b * NN_FEAT + (size_t)c) * T + (size_t)ti;
                        double xd = (double)win[b][(size_t)ti * NN_FEAT + (size_t)c]
                                    * (double)ae.drop[xi];
                        s += (double)ae.w0[((size_t)o * NN_FEAT + (size_t)c) * K + (size_t)k] * xd;
                    }
                h[b][o][t] = s > 0.0 ? s : 0.0;
                if (fabs(h[b][o][t] - (double)ae.h[((size_t)b * M + (size_t)o) * T + (size_t)t])
                    > 1e-4)
                    bad_h++;
            }
    for (int b = 0; b < B; b++)
        for (int c = 0; c < NN_FEAT; c++)
            for (int s = 0; s < T; s++) {
                /* Y[c, s] = sum_o sum_k W0[o, c, k] (H - b0)[o, s - k + left] */
                double v = 0.0;
                for (int o = 0; o < M; o++)
                    for (int k = 0; k < K; k++) {
                        int t = s - k + left;
                        if (t < 0 || t >= T) continue;
                        v += (double)ae.w0[((size_t)o * NN_FEAT + (size_t)c) * K + (size_t)k]
                             * (h[b][o][t] - (double)ae.b0[o]);
                    }
                if (fabs(v - (double)ae.y[((size_t)b * NN_FEAT + (size_t)c) * T + (size_t)s]) > 1e-4)
                    bad_y++;
                double e = v - (double)win[b][(size_t)s * NN_FEAT + (size_t)c];
                rec += e * e;
            }
    size_t nw = (size_t)M * NN_FEAT * K;
    for (size_t i = 0; i < nw; i++) l1 += fabs((double)ae.w0[i]);
    rec /= (double)B * NN_FEAT * T;
    l1 *= (double)cfg.alpha / (double)nw;
    CHECK_INT(bad_h, 0);
    CHECK_INT(bad_y, 0);
    CHECK_NEAR(ae.loss_rec, rec, 1e-5 * rec);
    CHECK_NEAR(ae.loss_l1, l1, 1e-5 * l1);
    CHECK_NEAR(ae.loss, rec + l1, 1e-5 * (rec + l1));

    /* encode = the code of a dropout-free forward */
    float *hc = tu_falloc((size_t)M * T);
    nn_ae_forward(&ae, 1, T, 0);
    CHECK(nn_ae_encode(&ae, win[0], T, hc, &err) == 0);
    int bad_e = 0;
    nn_ae_forward(&ae, 1, T, 0);
    for (size_t i = 0; i < (size_t)M * T; i++)
        if (hc[i] != ae.h[i]) bad_e++;
    CHECK_INT(bad_e, 0);
    free(hc);
    free(seq);
    nn_ae_free(&ae);
}

/* ---- finite differences of the whole loss ----------------------------------- */

/* The loss recomputed in double from the forward's float outputs. */
static double loss_d(nn_ae *ae, int B, int T)
{
    nn_ae_forward(ae, B, T, 1);
    size_t n = (size_t)B * NN_FEAT * (size_t)T, nw = (size_t)ae->cfg.m * NN_FEAT * ae->cfg.w0;
    double rec = 0.0, l1 = 0.0;
    for (size_t i = 0; i < n; i++) {
        double e = (double)ae->y[i] - (double)ae->x[i];
        rec += e * e;
    }
    for (size_t i = 0; i < nw; i++) l1 += fabs((double)ae->w0[i]);
    return rec / (double)n + (double)ae->cfg.alpha * l1 / (double)nw;
}

/* A hash of which code units are active, to skip finite differences that
 * straddle a ReLU kink. */
static uint64_t relu_pattern(const nn_ae *ae, int B, int T)
{
    uint64_t hsh = 1469598103934665603ull;
    size_t n = (size_t)B * (size_t)ae->cfg.m * (size_t)T;
    for (size_t i = 0; i < n; i++) hsh = (hsh ^ (ae->h[i] > 0.0f)) * 1099511628211ull;
    return hsh;
}

static void test_gradient(void)
{
    enum { B = 2, T = 12, M = 5, K = 5 };
    nn_ae_config cfg = small_config(M, K, B, T);
    cfg.alpha = 0.5f; /* large enough that a wrong L1 gradient shows */
    nn_ae ae;
    pnb_err err = {0};
    CHECK_MSG(nn_ae_create(&ae, &cfg, &err) == 0, "%s", err.msg);
    nn_ae_init(&ae, 3);
    nn_rng rng;
    nn_rng_seed(&rng, 5);
    float *seq = tu_falloc((size_t)B * T * NN_FEAT);
    nn_fill_uniform(seq, (size_t)B * T * NN_FEAT, 1.0f, &rng);
    /* Larger biases, so that the H - b0 shift matters and some units are
     * off. */
    nn_fill_uniform(ae.b0, M, 0.5f, &rng);
    const float *win[B] = {seq, seq + (size_t)T * NN_FEAT};
    nn_ae_set_input(&ae, win, B, T, &err);
    nn_ae_draw_dropout(&ae, B, T);

    nn_params_zero_grad(&ae.p);
    nn_ae_forward(&ae, B, T, 1);
    nn_ae_backward(&ae, B, T, 1);

    const float h = 2e-3f;
    int bad = 0, skipped = 0, tested = 0;
    double worst = 0.0;
    size_t nw = (size_t)M * NN_FEAT * K;
    for (size_t i = 0; i < ae.p.total; i++) {
        float *v = ae.p.params + i, v0 = *v;
        /* the L1 kink */
        if (i < nw && fabsf(v0) < 2.0f * h) {
            skipped++;
            continue;
        }
        float vp = v0 + h, vm = v0 - h;
        *v = vp;
        double lp = loss_d(&ae, B, T);
        uint64_t pp = relu_pattern(&ae, B, T);
        *v = vm;
        double lm = loss_d(&ae, B, T);
        uint64_t pm = relu_pattern(&ae, B, T);
        *v = v0;
        if (pp != pm) {
            skipped++;
            continue;
        }
        double fd = (lp - lm) / ((double)vp - (double)vm);
        double an = (double)ae.p.grads[i];
        double r = fabs(fd - an) / fmax(fmax(fabs(fd), fabs(an)), 1e-3);
        if (r > worst) worst = r;
        tested++;
        if (r > 2e-2) {
            if (bad < 5)
                fprintf(stderr, "  param %zu (%s): analytic %.7g fd %.7g\n", i,
                        i < nw ? "w0" : "b0", an, fd);
            bad++;
        }
    }
    printf("ae gradient: %d components tested, %d skipped at kinks, worst rel %.3g\n",
           tested, skipped, worst);
    CHECK_INT(bad, 0);
    CHECK(tested > (int)ae.p.total * 3 / 4);
    /* backward accumulates: a second pass doubles the gradient */
    float g0 = ae.p.grads[nw], g1 = ae.p.grads[10];
    nn_ae_forward(&ae, B, T, 1);
    nn_ae_backward(&ae, B, T, 1);
    CHECK_NEAR(ae.p.grads[nw], 2.0f * g0, 1e-5 * fabs(g0) + 1e-9);
    CHECK_NEAR(ae.p.grads[10], 2.0f * g1, 1e-5 * fabs(g1) + 1e-9);
    free(seq);
    nn_ae_free(&ae);
}

/* ---- no allocation, determinism ------------------------------------------- */

/* Trains `steps` steps on fixed random windows; returns the final loss. */
static float train_some(nn_ae *ae, const float *seq, int B, int T, int first, int steps)
{
    const float *win[16];
    float loss = 0.0f;
    pnb_err err = {0};
    for (int s = first; s < first + steps; s++) {
        for (int b = 0; b < B; b++)
            win[b] = seq + (size_t)((s * B + b) % 24) * 8 * NN_FEAT;
        if (nn_ae_train_step(ae, win, B, T, &loss, &err) < 0) {
            fprintf(stderr, "train step: %s\n", err.msg);
            return -1.0f;
        }
    }
    return loss;
}

static void test_no_alloc_and_determinism(void)
{
    enum { B = 8, T = 48, M = 32, K = 9, LEN = 24 * 8 + T };
    nn_ae_config cfg = small_config(M, K, B, T);
    nn_ae a, b;
    pnb_err err = {0};
    CHECK(nn_ae_create(&a, &cfg, &err) == 0);
    CHECK(nn_ae_create(&b, &cfg, &err) == 0);
    nn_rng rng;
    nn_rng_seed(&rng, 11);
    float *seq = tu_falloc((size_t)LEN * NN_FEAT);
    synth_sequence(seq, LEN, &rng);

    nn_ae_init(&a, 42);
    nn_ae_init(&b, 42);
    float *ptrs[] = {a.p.params, a.p.grads, a.p.m, a.p.v, a.x, a.h, a.y, a.work, a.mem};
    train_some(&a, seq, B, T, 0, 1);
#if defined(__GLIBC__) && defined(__GLIBC_PREREQ)
#if __GLIBC_PREREQ(2, 33)
    struct mallinfo2 before = mallinfo2();
    train_some(&a, seq, B, T, 1, 5);
    struct mallinfo2 after = mallinfo2();
    CHECK_INT(after.uordblks, before.uordblks);
    CHECK_INT(after.hblkhd, before.hblkhd);
#else
    train_some(&a, seq, B, T, 1, 5);
#endif
#else
    train_some(&a, seq, B, T, 1, 5);
#endif
    float *ptrs2[] = {a.p.params, a.p.grads, a.p.m, a.p.v, a.x, a.h, a.y, a.work, a.mem};
    CHECK(memcmp(ptrs, ptrs2, sizeof ptrs) == 0);

    /* Same seed, same steps, same thread count: bit-identical weights. */
    train_some(&b, seq, B, T, 0, 6);
    CHECK_INT(a.p.step, 6);
    CHECK(memcmp(a.p.params, b.p.params, a.p.total * sizeof(float)) == 0);
    CHECK(memcmp(a.p.m, b.p.m, a.p.total * sizeof(float)) == 0);
    /* A different seed gives different weights. */
    nn_ae_init(&b, 43);
    train_some(&b, seq, B, T, 0, 6);
    CHECK(memcmp(a.p.params, b.p.params, a.p.total * sizeof(float)) != 0);

    /* Shapes outside the capacity are refused, and nothing moves. */
    const float *win[1] = {seq};
    CHECK(nn_ae_train_step(&a, win, B + 1, T, NULL, &err) < 0);
    CHECK(strstr(err.msg, "capacity") != NULL);
    CHECK(nn_ae_train_step(&a, win, 1, T + 1, NULL, &err) < 0);
    CHECK_INT(a.p.step, 6);
    free(seq);
    nn_ae_free(&a);
    nn_ae_free(&b);
}

static void test_config_errors(void)
{
    nn_ae ae;
    pnb_err err = {0};
    nn_ae_config c = nn_ae_defaults();
    c.m = 0;
    CHECK(nn_ae_create(&ae, &c, &err) < 0);
    CHECK(strstr(err.msg, "m = 0") != NULL);
    c = nn_ae_defaults();
    c.dropout = 1.0f;
    CHECK(nn_ae_create(&ae, &c, &err) < 0);
    CHECK(strstr(err.msg, "dropout") != NULL);
    CHECK(ae.mem == NULL && ae.p.params == NULL);
    nn_ae_free(&ae); /* safe on a failed create */
    c = nn_ae_defaults();
    CHECK_INT(nn_ae_param_count(&c), 256 * 64 * 25 + 256);
}

/* ---- smoke training ---------------------------------------------------------- */

static void test_smoke(void)
{
    enum { B = 16, T = 64, M = 128, K = 15, STEPS = 300, HELD = 16 };
    nn_ae_config cfg = small_config(M, K, B, T);
    cfg.adam.lr = 3e-3f;
    nn_ae ae;
    pnb_err err = {0};
    CHECK(nn_ae_create(&ae, &cfg, &err) == 0);
    nn_ae_init(&ae, 1);
    nn_rng rng;
    nn_rng_seed(&rng, 2024);
    /* Every window is a fresh draw of amplitudes and phases, so the model
     * must learn the family of signals, not one trajectory. */
    float *train = tu_falloc((size_t)B * T * NN_FEAT), *held = tu_falloc((size_t)HELD * T * NN_FEAT);
    const float *hw[HELD], *win[B];
    for (int i = 0; i < HELD; i++) {
        synth_sequence(held + (size_t)i * T * NN_FEAT, T, &rng);
        hw[i] = held + (size_t)i * T * NN_FEAT;
    }
    float before = 0.0f, after = 0.0f, loss = 0.0f;
    double var = 0.0; /* the error of reconstructing everything as 0 */
    for (size_t i = 0; i < (size_t)HELD * T * NN_FEAT; i++) var += (double)held[i] * (double)held[i];
    var /= (double)HELD * T * NN_FEAT;
    nn_ae_eval(&ae, hw, HELD, T, &before, &err);
    for (int s = 0; s < STEPS; s++) {
        for (int b = 0; b < B; b++) {
            synth_sequence(train + (size_t)b * T * NN_FEAT, T, &rng);
            win[b] = train + (size_t)b * T * NN_FEAT;
        }
        nn_ae_train_step(&ae, win, B, T, &loss, &err);
    }
    nn_ae_eval(&ae, hw, HELD, T, &after, &err);
    printf("ae smoke: held-out reconstruction mse %.4f -> %.4f after %d steps "
           "(signal variance %.4f, last training loss %.4f)\n", (double)before,
           (double)after, STEPS, var, (double)loss);
    CHECK(isfinite(after));
    CHECK_MSG(after < before / 5.0f, "held-out mse %.4f -> %.4f, wanted a factor 5",
              (double)before, (double)after);
    CHECK_MSG((double)after < 0.15 * var, "held-out mse %.4f vs signal variance %.4f",
              (double)after, var);
    free(train);
    free(held);
    nn_ae_free(&ae);
}

int main(void)
{
    nn_set_threads(1);
    test_forward_reference();
    test_gradient();
    test_no_alloc_and_determinism();
    test_config_errors();
    test_smoke();
    return check_summary("test_autoencoder");
}
