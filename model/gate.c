/* The connector's gate: run-time signals of how far a window is from what
 * the network knows, and the rule that turns them into the share of its
 * fill to keep (model/gate.h). */
#include "model/gate.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "model/nn.h"
#include "model/window.h"
#include "src/bvh/jointmap.h"

#define NJ PNB_MODEL_NJOINTS
#define NJ3 (NJ * 3)

size_t nn_gate_novelty_floats(int m, int K, int ctx)
{
    /* x and y (2, 64, ctx), h (2, m, ctx), and the conv scratch. */
    return 2 * (size_t)NN_FEAT * (size_t)ctx * 2 + 2 * (size_t)m * (size_t)ctx
           + nn_conv1d_work_floats(2, NN_FEAT, ctx, m, K);
}

double nn_gate_novelty(const float *w0, const float *b0, int m, int K, const float *s1,
                       const float *s2, int ctx, float *work)
{
    size_t nx = 2 * (size_t)NN_FEAT * (size_t)ctx, nh = 2 * (size_t)m * (size_t)ctx;
    float *x = work, *y = x + nx, *h = y + nx, *cw = h + nh;
    /* Frame-major contexts into the (B, C, T) layout of the convolutions. */
    for (int b = 0; b < 2; b++) {
        const float *s = b ? s2 : s1;
        for (int t = 0; t < ctx; t++)
            for (int c = 0; c < NN_FEAT; c++)
                x[((size_t)b * NN_FEAT + (size_t)c) * (size_t)ctx + (size_t)t] =
                    s[(size_t)t * NN_FEAT + (size_t)c];
    }
    nn_conv1d_forward(h, x, w0, b0, 2, NN_FEAT, ctx, m, K, 1, cw);
    for (int b = 0; b < 2; b++)
        for (int o = 0; o < m; o++) {
            float *r = h + ((size_t)b * (size_t)m + (size_t)o) * (size_t)ctx;
            for (int t = 0; t < ctx; t++) r[t] = (r[t] > 0.0f ? r[t] : 0.0f) - b0[o];
        }
    nn_conv1d_transpose_forward(y, h, w0, NULL, 2, NN_FEAT, ctx, m, K, 1, cw);
    double e = 0.0;
    for (size_t i = 0; i < nx; i++) {
        double d = (double)y[i] - (double)x[i];
        e += d * d;
    }
    return e / (double)nx;
}

void nn_gate_spread_add(float *acc1, float *acc2, const float *fill, int nz)
{
    for (int f = 0; f < nz; f++) {
        const float *p = fill + (size_t)f * NJ3;
        float *a = acc1 + (size_t)f * NJ3, *b = acc2 + (size_t)f * NJ3;
        for (int q = 0; q < NJ3; q++) {
            float v = q < 3 ? p[q] : p[q] - p[q % 3];
            a[q] += v;
            b[q] += v * v;
        }
    }
}

void nn_gate_spread(const float *acc1, const float *acc2, int n, int nz, double leg,
                    double *root, double *pose)
{
    double r = 0.0, s = 0.0;
    for (int f = 0; f < nz; f++)
        for (int j = 0; j < NJ; j++) {
            double var = 0.0;
            for (int c = 0; c < 3; c++) {
                size_t q = (size_t)f * NJ3 + 3 * (size_t)j + (size_t)c;
                double m = (double)acc1[q] / n, v = (double)acc2[q] / n - m * m;
                var += v > 0.0 ? v : 0.0;
            }
            if (j == 0) r += sqrt(var);
            else s += sqrt(var);
        }
    *root = r / (nz * leg);
    *pose = s / ((double)nz * (NJ - 1) * leg);
}

static double dist3(const float *a, const float *b)
{
    double x = (double)a[0] - (double)b[0], y = (double)a[1] - (double)b[1];
    double z = (double)a[2] - (double)b[2];
    return sqrt(x * x + y * y + z * z);
}

/* |(a_j - a_hip) - (b_j - b_hip)| for one joint. */
static double rel_dist(const float *a, const float *b, int j)
{
    float u[3], v[3];
    for (int c = 0; c < 3; c++) {
        u[c] = a[3 * j + c] - a[c];
        v[c] = b[3 * j + c] - b[c];
    }
    return dist3(u, v);
}

void nn_gate_residual(const float *N, const float *H, int nz, double leg, double *root,
                      double *pose)
{
    double r = 0.0, s = 0.0;
    for (int f = 0; f < nz; f++) {
        const float *a = N + (size_t)f * NJ3, *b = H + (size_t)f * NJ3;
        r += dist3(a, b);
        for (int j = 1; j < NJ; j++) s += rel_dist(a, b, j);
    }
    *root = r / (nz * leg);
    *pose = s / ((double)nz * (NJ - 1) * leg);
}

void nn_gate_motion(const float *P1, const float *P2, int ctx, double rate, double leg,
                    double *root, double *pose)
{
    double r = 0.0, s[NJ] = {0};
    for (int k = 0; k < 2; k++) {
        const float *P = k ? P2 : P1;
        for (int f = 1; f < ctx; f++) {
            const float *a = P + (size_t)f * NJ3, *b = a - NJ3;
            r += dist3(a, b);
            for (int j = 1; j < NJ; j++) s[j] += rel_dist(a, b, j);
        }
    }
    double fastest = 0.0;
    for (int j = 1; j < NJ; j++) fastest = fmax(fastest, s[j]);
    double steps = 2.0 * (ctx - 1);
    *root = r * rate / (steps * leg);
    *pose = fastest * rate / (steps * leg);
}

double nn_gate_turn(const float *f1, const float *f2, int ctx, double rate)
{
    /* Frame 0 of each context has no frame before it: its velocities are
     * its neighbour's (pnb_features_from_positions), so it is left out. */
    double s = 0.0;
    for (int t = 1; t < ctx; t++)
        s += fabs((double)f1[(size_t)t * NN_FEAT + 3]) + fabs((double)f2[(size_t)t * NN_FEAT + 3]);
    return s * rate / (2.0 * (ctx - 1));
}

/* The smoothstep of x between lo and hi: 0 below, 1 above. */
static double ramp(double x, double lo, double hi)
{
    double u = (x - lo) / (hi - lo);
    u = u < 0.0 ? 0.0 : u > 1.0 ? 1.0 : u;
    return u * u * (3.0 - 2.0 * u);
}

/* 1 - S(x; lo, hi): 1 up to lo, 0 from hi; a NaN gives 0. */
static double within(double x, double lo, double hi)
{
    return isfinite(x) ? 1.0 - ramp(x, lo, hi) : 0.0;
}

nn_gate_bounds nn_gate_bounds_default(void)
{
    return (nn_gate_bounds){NN_GATE_NOVELTY_LO, NN_GATE_NOVELTY_HI, NN_GATE_TURN_LO,
                            NN_GATE_TURN_HI,    NN_GATE_FAST_LO,    NN_GATE_FAST_HI,
                            NN_GATE_STILL_LO,   NN_GATE_STILL_HI,   0};
}

const char *nn_gate_bounds_check(const nn_gate_bounds *b)
{
    const double v[8] = {b->novelty_lo, b->novelty_hi, b->turn_lo,  b->turn_hi,
                         b->fast_lo,    b->fast_hi,    b->still_lo, b->still_hi};
    for (int i = 0; i < 8; i++)
        if (!isfinite(v[i])) return "a bound is not a finite number";
    if (!(b->novelty_lo > 0.0)) return "novelty_lo must be above 0 (the rule takes its log)";
    for (int i = 0; i < 8; i += 2)
        if (!(v[i] < v[i + 1])) return "every lo must be below its hi";
    if (b->windows < 0) return "windows must not be negative";
    return NULL;
}

static int cmp_double(const void *a, const void *b)
{
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

/* The 99th percentile and the maximum of v (n >= 2 finite values), sorted
 * in place.  The percentile is an order statistic, not an interpolation
 * between two, so the bound is a value some training window had. */
static void upper_pair(double *v, int n, double *lo, double *hi)
{
    qsort(v, (size_t)n, sizeof *v, cmp_double);
    *lo = v[(size_t)(0.99 * (double)(n - 1))];
    *hi = v[n - 1];
}

int nn_gate_bounds_measure(double *novelty, double *turn, double *fast, int n,
                           nn_gate_bounds *out, pnb_err *err)
{
    if (n < 2) return pnb_err_set(err, "gate bounds: %d windows measured, at least 2 needed", n);
    for (int i = 0; i < n; i++)
        if (!isfinite(novelty[i]) || !isfinite(turn[i]) || !isfinite(fast[i]))
            return pnb_err_set(err, "gate bounds: window %d has a signal that is not finite", i);
    nn_gate_bounds b = nn_gate_bounds_default();
    upper_pair(novelty, n, &b.novelty_lo, &b.novelty_hi);
    upper_pair(turn, n, &b.turn_lo, &b.turn_hi);
    upper_pair(fast, n, &b.fast_lo, &b.fast_hi);
    b.windows = n;
    const char *why = nn_gate_bounds_check(&b);
    if (why) return pnb_err_set(err, "gate bounds measured on %d windows: %s", n, why);
    *out = b;
    return 0;
}

void nn_gate_decide(nn_gate_info *info, const nn_gate_bounds *b)
{
    double nov = info->novelty > 1e-12 ? info->novelty : 1e-12;
    double known = within(log(nov), log(b->novelty_lo), log(b->novelty_hi))
                   * within(info->turn, b->turn_lo, b->turn_hi)
                   * within(info->motion_pose, b->fast_lo, b->fast_hi);
    if (info->skeleton >= 0.0)
        known *= within(info->skeleton, NN_GATE_SKELETON_LO, NN_GATE_SKELETON_HI);
    double moving = ramp(info->motion_pose, b->still_lo, b->still_hi);
    double g = known * (isfinite(moving) ? moving : 0.0);
    info->g_pose = g;
    info->g_root = g * g;
}

void nn_gate_blend(float *N, const float *H, int nz, double g_root, double g_pose)
{
    float gr = (float)g_root, gp = (float)g_pose;
    if (g_root <= 0.0 && g_pose <= 0.0) {
        memcpy(N, H, (size_t)nz * NJ3 * sizeof *N);
        return;
    }
    for (int f = 0; f < nz; f++) {
        float *n = N + (size_t)f * NJ3;
        const float *h = H + (size_t)f * NJ3;
        float hip[3], nh[3];
        for (int c = 0; c < 3; c++) {
            nh[c] = n[c];
            hip[c] = h[c] + gr * (n[c] - h[c]);
        }
        for (int j = 1; j < NJ; j++)
            for (int c = 0; c < 3; c++) {
                float hr = h[3 * j + c] - h[c], nr = n[3 * j + c] - nh[c];
                n[3 * j + c] = hip[c] + hr + gp * (nr - hr);
            }
        memcpy(n, hip, sizeof hip);
    }
}
