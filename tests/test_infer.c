/* Tests of model/infer with the shipped model: input validation, the
 * context and gap limits, and on a synthetic walk (the PN built-in through
 * FK and model/maps/pn.json) at 120, 60 and 30 fps that the gap has the
 * right length, is finite, joins x1 and x2 continuously and is no worse
 * than linear interpolation by more than a stated margin; on Bandai-Namco
 * validation clips (when ../shared/data is present) the MPJPE against
 * linear at 30 fps; and the time of one 0.5 s gap at 120 fps.  The
 * jerk smoothing: nn_jerk_smooth on known inputs, the runtime's
 * option, and on the Bandai-Namco windows that the default lowers the
 * jerk of the raw connector and keeps it ahead of linear.  Mirror
 * averaging: a mirrored window gets the mirrored fill.  Reverse
 * averaging: a window played backwards gets the fill played backwards.
 * Members: an ensemble's fill is the mean of its members' fills.
 */
#include "model/infer.h"
#include "model/nn.h"
#include "tests/support/check.h"
#include "tests/support/util.h"

#include <dirent.h>
#include <time.h>

#include <sys/stat.h>

#include "model/checkpoint.h"
#include "model/dataset.h"
#include "model/window.h"
#include "src/bvh/bvh.h"
#include "src/bvh/features.h"
#include "src/bvh/jointmap.h"
#include "src/bvh/skeleton.h"

#define NJ PNB_MODEL_NJOINTS
#define NJ3 (PNB_MODEL_NJOINTS * 3)
#define PI 3.14159265358979323846

/* Mean over the 21 joints of the distance between two poses, cm. */
static double pose_dist(const float *a, const float *b)
{
    double s = 0.0;
    for (int j = 0; j < NJ; j++) {
        double dx = (double)a[3 * j] - (double)b[3 * j];
        double dy = (double)a[3 * j + 1] - (double)b[3 * j + 1];
        double dz = (double)a[3 * j + 2] - (double)b[3 * j + 2];
        s += sqrt(dx * dx + dy * dy + dz * dz);
    }
    return s / NJ;
}

/* Mean pose distance over n frames. */
static double mpjpe(const float *a, const float *b, int n)
{
    double s = 0.0;
    for (int f = 0; f < n; f++) s += pose_dist(a + (size_t)f * NJ3, b + (size_t)f * NJ3);
    return n > 0 ? s / n : 0.0;
}

/* Linear interpolation from a to b over n gap frames. */
static void linear_gap(const float *a, const float *b, int n, float *out)
{
    for (int f = 0; f < n; f++) {
        float t = (float)(f + 1) / (float)(n + 1);
        for (int q = 0; q < NJ3; q++) out[(size_t)f * NJ3 + q] = a[q] + t * (b[q] - a[q]);
    }
}

static void set_rot(const pnb_skeleton *s, float *frame, const char *name, double y, double x,
                    double zr)
{
    int i = pnb_skeleton_find(s, name);
    if (i < 0) {
        fprintf(stderr, "no joint %s\n", name);
        exit(2);
    }
    int c = s->joints[i].ch_start + s->joints[i].nch - 3; /* YXZ rotations */
    frame[c] = (float)y;
    frame[c + 1] = (float)x;
    frame[c + 2] = (float)zr;
}

/* T frames at rate fps of a slow walk: the root moving forward at 80 cm/s
 * with a slight bob and a slow yaw sway, legs and arms swinging at 0.9 Hz,
 * knees and elbows bending; model positions (T, 63) cm into pos. */
static void synth_walk(const pnb_skeleton *s, const pnb_jointmap *map, double rate, int T,
                       float *pos)
{
    float *frame = tu_falloc((size_t)s->nchannels);
    pnb_vec3 *g = malloc((size_t)s->njoints * sizeof *g);
    pnb_quat *q = malloc((size_t)s->njoints * sizeof *q);
    for (int f = 0; f < T; f++) {
        double t = f / rate, w = 2 * PI * 0.9 * t, sw = sin(w);
        memset(frame, 0, (size_t)s->nchannels * sizeof *frame);
        double yaw = 12.0 * sin(2 * PI * 0.15 * t);
        frame[0] = (float)(20.0 * sin(2 * PI * 0.1 * t));
        frame[1] = (float)(95.0 + 1.5 * cos(2 * w));
        frame[2] = (float)(80.0 * t);
        frame[3] = (float)yaw;
        set_rot(s, frame, "RightUpLeg", 0, 25 * sw, 0);
        set_rot(s, frame, "LeftUpLeg", 0, -25 * sw, 0);
        set_rot(s, frame, "RightLeg", 0, 20 + 15 * cos(w), 0);
        set_rot(s, frame, "LeftLeg", 0, 20 - 15 * cos(w), 0);
        set_rot(s, frame, "RightArm", 30 * sw, 0, 65);
        set_rot(s, frame, "LeftArm", 30 * sw, 0, -65);
        set_rot(s, frame, "RightForeArm", 20 + 10 * sw, 0, 0);
        set_rot(s, frame, "LeftForeArm", -20 + 10 * sw, 0, 0);
        set_rot(s, frame, "Spine1", 4 * sw, 0, 0);
        pnb_fk(s, frame, g, q);
        pnb_jointmap_apply(map, g, pos + (size_t)f * NJ3);
    }
    free(frame);
    free(g);
    free(q);
}

static void test_validation(nn_runtime *rt, const float *pos)
{
    pnb_err err = {0};
    float z[64 * NJ3];
    CHECK_INT(nn_runtime_context_frames(rt, 120), 37);
    CHECK_INT(nn_runtime_context_frames(rt, 60), 19);
    CHECK_INT(nn_runtime_context_frames(rt, 30), 10);
    CHECK_INT(nn_runtime_context_frames(rt, 0), -1);
    /* round(g * 30 / r) <= 30. */
    CHECK_INT(nn_runtime_max_gap(rt, 30), 30);
    CHECK_INT(nn_runtime_max_gap(rt, 120), 121);
    CHECK_INT(nn_runtime_max_gap(rt, 60), 60);
    const float *x2 = pos + 100 * NJ3;
    CHECK_INT(nn_runtime_connect(rt, pos, 10, x2, 10, 0.0, 5, z, &err), -1);
    CHECK(strstr(err.msg, "rate") != NULL);
    CHECK_INT(nn_runtime_connect(rt, pos, 10, x2, 10, NAN, 5, z, &err), -1);
    CHECK_INT(nn_runtime_connect(rt, pos, 9, x2, 10, 30, 5, z, &err), -1);
    CHECK(strstr(err.msg, "too few context frames") != NULL);
    CHECK_INT(nn_runtime_connect(rt, pos, 10, x2, 9, 30, 5, z, &err), -1);
    CHECK_INT(nn_runtime_connect(rt, pos, 10, x2, 10, 30, 31, z, &err), -1);
    CHECK(strstr(err.msg, "gap too long") != NULL);
    CHECK_INT(nn_runtime_connect(rt, pos, 10, x2, 10, 30, 0, z, &err), -1);
    float *bad = tu_falloc(40 * NJ3);
    memcpy(bad, pos, 40 * NJ3 * sizeof *bad);
    bad[39 * NJ3 + 7] = INFINITY;
    CHECK_INT(nn_runtime_connect(rt, bad, 40, x2, 10, 30, 5, z, &err), -1);
    CHECK(strstr(err.msg, "non-finite value in x1 frame 39") != NULL);
    /* A NaN far before the context is never read. */
    memcpy(bad, pos, 40 * NJ3 * sizeof *bad);
    bad[3] = NAN;
    CHECK_INT(nn_runtime_connect(rt, bad, 40, x2, 10, 30, 5, z, &err), 0);
    memcpy(bad, x2, 10 * NJ3 * sizeof *bad);
    bad[2 * NJ3] = NAN;
    CHECK_INT(nn_runtime_connect(rt, pos, 10, bad, 10, 30, 5, z, &err), -1);
    CHECK(strstr(err.msg, "non-finite value in x2 frame 2") != NULL);
    /* Every accepted gap length works, the shortest ones included. */
    for (int g = 1; g <= 30; g++) CHECK_INT(nn_runtime_connect(rt, pos, 10, x2, 10, 30, g, z, &err), 0);
    free(bad);
}

/* One cut of a stream at rate: frames [s - C, s) are x1, the gap frames
 * [s, s + gap), x2 from s + gap.  Checks and prints the errors. */
/* Mean distance of the gap's bone lengths from the context's (the mean
 * of last's and x2's), cm. */
static double bone_error(const float *z, const float *last, const float *x2, int gap)
{
    double lc[NJ], l2[NJ], lz[NJ], e = 0.0;
    pnb_model_bone_lengths(last, lc);
    pnb_model_bone_lengths(x2, l2);
    for (int f = 0; f < gap; f++) {
        pnb_model_bone_lengths(z + (size_t)f * NJ3, lz);
        for (int j = 1; j < NJ; j++) e += fabs(lz[j] - 0.5 * (lc[j] + l2[j]));
    }
    return e / ((double)gap * (NJ - 1));
}

static void check_cut(nn_runtime *rt, const float *pos, int s, double rate, int gap,
                      const char *what, double *conn_cm, double *lin_cm)
{
    pnb_err err = {0};
    int C = nn_runtime_context_frames(rt, rate);
    float *z = tu_falloc((size_t)gap * NJ3), *lin = tu_falloc((size_t)gap * NJ3);
    const float *last = pos + (size_t)(s - 1) * NJ3, *truth = pos + (size_t)s * NJ3;
    const float *x2 = truth + (size_t)gap * NJ3;
    int rc = nn_runtime_connect(rt, pos + (size_t)(s - C) * NJ3, C, x2, C, rate, gap, z, &err);
    CHECK_MSG(rc == 0, "%s: %s", what, err.msg);
    int finite = 1;
    for (size_t i = 0; i < (size_t)gap * NJ3; i++) finite &= isfinite(z[i]) != 0;
    CHECK(finite);
    /* Continuity: the first gap frame is as close to x1's last as the
     * true one is, within 3 cm, and the last one likewise to x2's first. */
    double d0 = pose_dist(z, last), t0 = pose_dist(truth, last);
    double d1 = pose_dist(z + (size_t)(gap - 1) * NJ3, x2);
    double t1 = pose_dist(truth + (size_t)(gap - 1) * NJ3, x2);
    CHECK_MSG(d0 <= t0 + 3.0, "%s: first gap frame %.2f cm from x1's last (true %.2f)", what,
              d0, t0);
    CHECK_MSG(d1 <= t1 + 3.0, "%s: last gap frame %.2f cm from x2's first (true %.2f)", what,
              d1, t1);
    /* The bone fit (step 4b) keeps the bones nearer the context's lengths
     * than the fill without it: less than half as far off on average, or
     * within 0.05 cm (the smoothing after it bends them a little). */
    double bone = bone_error(z, last, x2, gap), raw = bone;
    nn_runtime_set_bone_fit(rt, 0);
    if (nn_runtime_connect(rt, pos + (size_t)(s - C) * NJ3, C, x2, C, rate, gap, lin, &err) == 0)
        raw = bone_error(lin, last, x2, gap);
    nn_runtime_set_bone_fit(rt, 1);
    CHECK_MSG(bone < 0.5 * raw || bone < 0.05, "%s: bones %.3f cm off the context's with the "
              "fit, %.3f without", what, bone, raw);
    linear_gap(last, x2, gap, lin);
    *conn_cm = mpjpe(z, truth, gap);
    *lin_cm = mpjpe(lin, truth, gap);
    printf("%s: gap %d frames at %g fps: MPJPE connector %.2f cm, linear %.2f cm; join "
           "%.2f / %.2f cm (true step %.2f / %.2f); bones %.3f cm off (%.3f without the fit)\n",
           what, gap, rate, *conn_cm, *lin_cm, d0, d1, t0, t1, bone, raw);
    free(z);
    free(lin);
}

/* The objective nn_jerk_smooth minimises, for channel c. */
static double jerk_objective(const float *z, const float *y, const float *before,
                             const float *after, int n, int C, int c, double lam)
{
    double fit = 0.0, jk = 0.0;
    for (int i = 0; i < n; i++) {
        double d = (double)z[i * C + c] - (double)y[i * C + c];
        fit += d * d;
    }
    for (int f = 0; f < n + 3; f++) {
        double v[4];
        for (int u = 0; u < 4; u++) {
            int k = f + u - 3;
            v[u] = k < 0 ? before[(3 + k) * C + c] : k >= n ? after[(k - n) * C + c] : z[k * C + c];
        }
        double d3 = v[3] - 3.0 * v[2] + 3.0 * v[1] - v[0];
        jk += d3 * d3;
    }
    return fit + lam * jk;
}

/* nn_jerk_smooth on hand-computed cases, and its result is the minimiser. */
static void test_jerk_smooth(void)
{
    enum { N = 12, C = 3 };
    float z[N * C], y[N * C], before[3 * C], after[3 * C];
    double sc[NN_JERK_SCRATCH(N, C)];
    nn_rng rng;
    nn_rng_seed(&rng, 77);
    for (int i = 0; i < N * C; i++) y[i] = 10.0f * nn_rng_uniform(&rng) - 5.0f;
    for (int i = 0; i < 3 * C; i++) {
        before[i] = nn_rng_uniform(&rng);
        after[i] = nn_rng_uniform(&rng);
    }
    /* Weight 0: untouched, bit for bit. */
    memcpy(z, y, sizeof z);
    nn_jerk_smooth(z, before, after, N, C, 0.0, sc);
    CHECK(memcmp(z, y, sizeof z) == 0);
    /* One gap frame between zeros: it sits in four differences with
     * coefficients 1, -3, 3, -1, so z = y / (1 + 20 lam). */
    float z1[1] = {1.0f}, zero[3] = {0};
    double sc1[NN_JERK_SCRATCH(1, 1)];
    nn_jerk_smooth(z1, zero, zero, 1, 1, 0.5, sc1);
    CHECK_NEAR(z1[0], 1.0 / 11.0, 1e-6);
    /* The result is the minimiser: each frame moved by +-eps raises the
     * objective, for every channel, at three weights; and more weight
     * gives less jerk and a worse fit. */
    double last_jk = INFINITY, last_fit = -1.0;
    for (int li = 0; li < 3; li++) {
        double lam = li == 0 ? 1.0 : li == 1 ? 10.0 : 100.0;
        memcpy(z, y, sizeof z);
        nn_jerk_smooth(z, before, after, N, C, lam, sc);
        double fit = 0.0, jk = 0.0;
        for (int c = 0; c < C; c++) {
            double j0 = jerk_objective(z, y, before, after, N, C, c, lam);
            for (int i = 0; i < N; i++) {
                float keep = z[i * C + c];
                z[i * C + c] = keep + 1e-2f;
                double jp = jerk_objective(z, y, before, after, N, C, c, lam);
                z[i * C + c] = keep - 1e-2f;
                double jm = jerk_objective(z, y, before, after, N, C, c, lam);
                z[i * C + c] = keep;
                CHECK_MSG(jp > j0 && jm > j0, "lam %g channel %d frame %d: %.9g %.9g %.9g", lam,
                          c, i, jm, j0, jp);
            }
            double f0 = jerk_objective(z, y, before, after, N, C, c, 0.0);
            fit += f0;
            jk += (j0 - f0) / lam;
        }
        CHECK_MSG(jk < last_jk && fit > last_fit, "lam %g: jerk %g (before %g), fit %g (%g)",
                  lam, jk, last_jk, fit, last_fit);
        last_jk = jk, last_fit = fit;
    }
    /* A quadratic through the context and the gap has no third difference:
     * kept at any weight.  With noise in the gap and a huge weight, the
     * gap goes to that quadratic, the least-jerk curve between the sides. */
    for (int k = 0; k < N + 6; k++)
        for (int c = 0; c < C; c++) {
            double t = (double)k, v = (c + 1) * 0.05 * t * t - 0.7 * t + c;
            float *dst = k < 3 ? before + k * C : k >= N + 3 ? after + (k - N - 3) * C
                                                              : z + (k - 3) * C;
            dst[c] = (float)v;
            if (k >= 3 && k < N + 3) y[(k - 3) * C + c] = (float)v;
        }
    nn_jerk_smooth(z, before, after, N, C, 1e3, sc);
    double worst = 0.0;
    for (int i = 0; i < N * C; i++) worst = fmax(worst, fabs((double)z[i] - (double)y[i]));
    CHECK_MSG(worst < 1e-4, "quadratic moved by %g", worst);
    for (int i = 0; i < N * C; i++) z[i] = y[i] + nn_rng_uniform(&rng) - 0.5f;
    nn_jerk_smooth(z, before, after, N, C, 1e6, sc);
    worst = 0.0;
    for (int i = 0; i < N * C; i++) worst = fmax(worst, fabs((double)z[i] - (double)y[i]));
    CHECK_MSG(worst < 0.02, "noisy gap %g from the quadratic at weight 1e6", worst);
}

/* The runtime's option: the default by the model gap, the same whatever
 * the views; limits; a weight set is kept at every gap. */
static void test_smoothing_option(nn_runtime *rt)
{
    pnb_err err = {0};
    /* The model gap the weight is taken at (30 fps model, min_gap 4). */
    CHECK_INT(nn_runtime_model_gap(rt, 60, 120.0), 15);
    CHECK_INT(nn_runtime_model_gap(rt, 15, 30.0), 15);
    CHECK_INT(nn_runtime_model_gap(rt, 1, 120.0), 4);
    CHECK_INT(nn_runtime_model_gap(rt, 0, 30.0), -1);
    CHECK_INT(nn_runtime_model_gap(rt, 15, 0.0), -1);
    const double S = NN_RUNTIME_JERK_WEIGHT_SHORT, L = NN_RUNTIME_JERK_WEIGHT_LONG;
    const int K = NN_RUNTIME_JERK_KNEE, F = NN_RUNTIME_JERK_FULL;
    CHECK(S < L && K < F);
    CHECK_NEAR(nn_runtime_smoothing(rt, 4), S, 0.0);
    CHECK_NEAR(nn_runtime_smoothing(rt, K), S, 0.0);
    CHECK_NEAR(nn_runtime_smoothing(rt, F), L, 0.0);
    CHECK_NEAR(nn_runtime_smoothing(rt, F + 10), L, 0.0);
    int mid = (K + F) / 2;
    CHECK_NEAR(nn_runtime_smoothing(rt, mid), S + (L - S) * (mid - K) / (double)(F - K), 1e-9);
    for (int nz = K; nz < F; nz++)
        CHECK(nn_runtime_smoothing(rt, nz) < nn_runtime_smoothing(rt, nz + 1));
    nn_runtime_set_mirror(rt, 0);
    CHECK_NEAR(nn_runtime_smoothing(rt, F), L, 0.0);
    nn_runtime_set_mirror(rt, 1);
    CHECK_INT(nn_runtime_set_smoothing(rt, -2.0, &err), -1);
    CHECK(strstr(err.msg, "smoothing") != NULL);
    CHECK_INT(nn_runtime_set_smoothing(rt, NN_RUNTIME_MAX_JERK_WEIGHT * 2.0, &err), -1);
    CHECK_INT(nn_runtime_set_smoothing(rt, NAN, &err), -1);
    CHECK_NEAR(nn_runtime_smoothing(rt, F), L, 0.0);
    /* A weight set is kept at every gap and whatever the views. */
    CHECK_INT(nn_runtime_set_smoothing(rt, 0.0, &err), 0);
    CHECK_NEAR(nn_runtime_smoothing(rt, 4), 0.0, 0.0);
    CHECK_NEAR(nn_runtime_smoothing(rt, F), 0.0, 0.0);
    nn_runtime_set_mirror(rt, 0);
    CHECK_NEAR(nn_runtime_smoothing(rt, F), 0.0, 0.0);
    nn_runtime_set_mirror(rt, 1);
    CHECK_INT(nn_runtime_set_smoothing(rt, NN_RUNTIME_SMOOTH_AUTO, &err), 0);
    CHECK_NEAR(nn_runtime_smoothing(rt, F), L, 0.0);
}

/* Mirror averaging: the fill of a mirrored window is the mirror image of
 * the fill (the map's own mirror, pnb_jointmap_mirror, not the runtime's
 * table); off, the single fill differs from the average and is not. */
static void test_mirror(nn_runtime *rt, const pnb_skeleton *s, const pnb_jointmap *map)
{
    double rate = 30;
    int T = 180, st = 70, gap = 15, C = nn_runtime_context_frames(rt, rate);
    size_t n = (size_t)gap * NJ3;
    float *pos = tu_falloc((size_t)T * NJ3), *mpos = tu_falloc((size_t)T * NJ3);
    float *z = tu_falloc(n), *zm = tu_falloc(n), *zo = tu_falloc(n), *zom = tu_falloc(n);
    synth_walk(s, map, rate, T, pos);
    memcpy(mpos, pos, (size_t)T * NJ3 * sizeof *mpos);
    /* Turned away from the axes first, so the mirror is not a symmetry of
     * the walk itself. */
    for (int f = 0; f < T; f++)
        for (int j = 0; j < NJ; j++) {
            float *p = mpos + (size_t)f * NJ3 + 3 * j, x = p[0], zz = p[2];
            p[0] = 0.8f * x - 0.6f * zz + 7.0f;
            p[2] = 0.6f * x + 0.8f * zz - 3.0f;
        }
    memcpy(pos, mpos, (size_t)T * NJ3 * sizeof *pos);
    pnb_jointmap_mirror(map, mpos, T);
    pnb_err err = {0};
    CHECK_INT(nn_runtime_mirror(rt), 1);
    const float *x1 = pos + (size_t)(st - C) * NJ3, *x2 = pos + (size_t)(st + gap) * NJ3;
    const float *m1 = mpos + (size_t)(st - C) * NJ3, *m2 = mpos + (size_t)(st + gap) * NJ3;
    CHECK_INT(nn_runtime_connect(rt, x1, C, x2, C, rate, gap, z, &err), 0);
    CHECK_INT(nn_runtime_connect(rt, m1, C, m2, C, rate, gap, zm, &err), 0);
    pnb_jointmap_mirror(map, zm, gap);
    double worst = 0.0;
    for (size_t i = 0; i < n; i++) worst = fmax(worst, fabs((double)z[i] - (double)zm[i]));
    printf("mirror averaging on: a mirrored window's fill, mirrored back, differs by %.2g cm\n",
           worst);
    CHECK_MSG(worst < 1e-3, "mirrored fill off by %g cm", worst);
    /* Without the bone fit (not linear in the poses), the average of the
     * two fills lies between them. */
    nn_runtime_set_bone_fit(rt, 0);
    CHECK_INT(nn_runtime_set_smoothing(rt, 100.0, &err), 0);
    CHECK_INT(nn_runtime_connect(rt, x1, C, x2, C, rate, gap, z, &err), 0);
    nn_runtime_set_mirror(rt, 0);
    CHECK_INT(nn_runtime_mirror(rt), 0);
    CHECK_INT(nn_runtime_connect(rt, x1, C, x2, C, rate, gap, zo, &err), 0);
    CHECK_INT(nn_runtime_connect(rt, m1, C, m2, C, rate, gap, zom, &err), 0);
    pnb_jointmap_mirror(map, zom, gap);
    double d_avg = 0.0, d_mir = 0.0;
    for (size_t i = 0; i < n; i++) {
        d_avg = fmax(d_avg, fabs((double)z[i] - (double)zo[i]));
        d_mir = fmax(d_mir, fabs((double)zo[i] - (double)zom[i]));
        /* The average lies between the two single fills. */
        double lo = fmin((double)zo[i], (double)zom[i]), hi = fmax((double)zo[i], (double)zom[i]);
        if (!((double)z[i] >= lo - 1e-3 && (double)z[i] <= hi + 1e-3)) d_avg = INFINITY;
    }
    printf("mirror averaging off: the single fill is %.3f cm from the average at most; its "
           "mirrored twin %.3f cm from it\n", d_avg, d_mir);
    CHECK_MSG(isfinite(d_avg) && d_avg > 1e-3, "single fill vs average: %g cm", d_avg);
    CHECK_MSG(d_mir > 1e-3, "single fills of mirrored windows agree to %g cm", d_mir);
    nn_runtime_set_mirror(rt, 1);
    nn_runtime_set_bone_fit(rt, 1);
    CHECK_INT(nn_runtime_set_smoothing(rt, NN_RUNTIME_SMOOTH_AUTO, &err), 0);
    free(pos);
    free(mpos);
    free(z);
    free(zm);
    free(zo);
    free(zom);
}

/* Reverse averaging: with it on, the fill of the window played backwards,
 * reversed, is the fill (every view of the one is a view of the other);
 * off, the two single fills differ.  Without the bone fit and the
 * smoothing (both nonlinear in the views or spread over frames), the fill
 * with it on is the cross-fade of the two single fills, the forward one
 * weighing 1 - u at gap frame k, u = (k + 1) / (gap + 1). */
static void test_reverse(nn_runtime *rt, const pnb_skeleton *s, const pnb_jointmap *map)
{
    double rate = 30;
    int T = 180, st = 70, gap = 15, C = nn_runtime_context_frames(rt, rate);
    int rst = T - st - gap; /* the gap's start in the reversed clip */
    size_t n = (size_t)gap * NJ3;
    float *pos = tu_falloc((size_t)T * NJ3), *rpos = tu_falloc((size_t)T * NJ3);
    float *z = tu_falloc(n), *zr = tu_falloc(n);
    synth_walk(s, map, rate, T, pos);
    for (int f = 0; f < T; f++)
        memcpy(rpos + (size_t)f * NJ3, pos + (size_t)(T - 1 - f) * NJ3, NJ3 * sizeof *rpos);
    pnb_err err = {0};
    /* The shipped model is trained with --reverse, so it is on by default. */
    CHECK_INT(nn_runtime_reverse(rt), 1);
    double worst[2] = {0.0, 0.0};
    for (int on = 1; on >= 0; on--) {
        nn_runtime_set_reverse(rt, on);
        CHECK_INT(nn_runtime_reverse(rt), on);
        CHECK_INT(nn_runtime_connect(rt, pos + (size_t)(st - C) * NJ3, C,
                                     pos + (size_t)(st + gap) * NJ3, C, rate, gap, z, &err), 0);
        CHECK_INT(nn_runtime_connect(rt, rpos + (size_t)(rst - C) * NJ3, C,
                                     rpos + (size_t)(rst + gap) * NJ3, C, rate, gap, zr, &err),
                  0);
        for (int k = 0; k < gap; k++)
            for (int q = 0; q < NJ3; q++) {
                double d = fabs((double)z[(size_t)k * NJ3 + q]
                                - (double)zr[(size_t)(gap - 1 - k) * NJ3 + q]);
                worst[on] = fmax(worst[on], d);
            }
    }
    printf("reverse averaging on: a reversed window's fill, reversed, differs by %.2g cm; "
           "off, by %.3f cm\n", worst[1], worst[0]);
    CHECK_MSG(worst[1] < 1e-3, "reversed fill off by %g cm", worst[1]);
    CHECK_MSG(worst[0] > 1e-3, "single fills of reversed windows agree to %g cm", worst[0]);

    float *zf = tu_falloc(n);
    nn_runtime_set_bone_fit(rt, 0);
    nn_runtime_set_mirror(rt, 0);
    CHECK_INT(nn_runtime_set_smoothing(rt, 0.0, &err), 0);
    for (int on = 0; on <= 1; on++) {
        nn_runtime_set_reverse(rt, on);
        float *dst = on ? zf : z;
        CHECK_INT(nn_runtime_connect(rt, pos + (size_t)(st - C) * NJ3, C,
                                     pos + (size_t)(st + gap) * NJ3, C, rate, gap, dst, &err), 0);
        if (on) continue;
        CHECK_INT(nn_runtime_connect(rt, rpos + (size_t)(rst - C) * NJ3, C,
                                     rpos + (size_t)(rst + gap) * NJ3, C, rate, gap, zr, &err),
                  0);
    }
    double fade = 0.0, mean = 0.0;
    for (int k = 0; k < gap; k++) {
        double u = (double)(k + 1) / (double)(gap + 1);
        for (int q = 0; q < NJ3; q++) {
            double f = (double)z[(size_t)k * NJ3 + q], b = (double)zr[(size_t)(gap - 1 - k) * NJ3 + q];
            double got = (double)zf[(size_t)k * NJ3 + q];
            fade = fmax(fade, fabs(got - ((1.0 - u) * f + u * b)));
            mean = fmax(mean, fabs(got - 0.5 * (f + b)));
        }
    }
    printf("reverse averaging: the fill is the cross-fade of the two single fills within %.2g "
           "cm, and %.3f cm from their plain mean\n", fade, mean);
    CHECK_MSG(fade < 1e-3, "cross-fade off by %g cm", fade);
    CHECK_MSG(mean > 1e-2, "the fill is the plain mean (%g cm)", mean);
    free(zf);
    nn_runtime_set_bone_fit(rt, 1);
    nn_runtime_set_mirror(rt, 1);
    CHECK_INT(nn_runtime_set_smoothing(rt, NN_RUNTIME_SMOOTH_AUTO, &err), 0);
    nn_runtime_set_reverse(rt, 1);
    free(pos);
    free(rpos);
    free(z);
    free(zr);
}

/* An ensemble (model/checkpoint.h, members) of the shipped connector
 * (its first member) and a second one (the same, its output layer halved)
 * fills a gap with the mean of the two single models' fills: every step
 * after the views' mean is linear in it, once the bone fit (nonlinear) is
 * off. */
static void test_members(const char *model, const pnb_skeleton *s, const pnb_jointmap *map)
{
    const char *tmp = getenv("PNB_TEST_TMP");
    char dir[1024], path[3][1100];
    snprintf(dir, sizeof dir, "%s/test_infer", tmp && *tmp ? tmp : "/tmp");
    if (tmp && *tmp) mkdir(tmp, 0777);
    mkdir(dir, 0777);
    snprintf(path[0], sizeof path[0], "%s/first.pnm", dir);
    snprintf(path[1], sizeof path[1], "%s/half.pnm", dir);
    snprintf(path[2], sizeof path[2], "%s/pair.pnm", dir);
    nn_connector a, b;
    nn_sidecar sc;
    pnb_err err = {0};
    CHECK_INT(nn_model_load(model, 1, &a, &sc, &err), 0);
    CHECK_INT(nn_model_load(model, 1, &b, NULL, &err), 0);
    const nn_tensor *t = &b.p.t[b.L[b.n_layers - 1].iw];
    for (size_t q = 0; q < t->size; q++) b.p.params[t->offset + q] *= 0.5f;
    const nn_connector *cs[2] = {&a, &b};
    CHECK_MSG(nn_model_save(path[0], &a, &sc, &err) == 0, "%s", err.msg);
    CHECK_MSG(nn_model_save(path[1], &b, &sc, &err) == 0, "%s", err.msg);
    CHECK_MSG(nn_model_save_members(path[2], cs, 2, &sc, &err) == 0, "%s", err.msg);
    nn_connector_free(&a);
    nn_connector_free(&b);
    nn_sidecar_free(&sc);
    nn_runtime *r[3] = {NULL, NULL, NULL};
    for (int i = 0; i < 3; i++)
        CHECK_MSG(nn_runtime_load(&r[i], path[i], &err) == 0, "%s", err.msg);
    if (r[0] && r[1] && r[2]) {
        CHECK_INT(nn_runtime_members(r[0]), 1);
        CHECK_INT(nn_runtime_members(r[2]), 2);
        double rate = 60;
        int T = 240, st = 100, gap = 24, C = nn_runtime_context_frames(r[0], rate);
        size_t n = (size_t)gap * NJ3;
        float *pos = tu_falloc((size_t)T * NJ3), *z[3] = {tu_falloc(n), tu_falloc(n), tu_falloc(n)};
        synth_walk(s, map, rate, T, pos);
        for (int i = 0; i < 3; i++) {
            nn_runtime_set_bone_fit(r[i], 0);
            nn_runtime_set_gate(r[i], 0); /* the members' own fills */
            CHECK_INT(nn_runtime_connect(r[i], pos + (size_t)(st - C) * NJ3, C,
                                         pos + (size_t)(st + gap) * NJ3, C, rate, gap, z[i],
                                         &err),
                      0);
        }
        double off = 0.0, apart = 0.0;
        for (size_t q = 0; q < n; q++) {
            off = fmax(off, fabs((double)z[2][q] - 0.5 * ((double)z[0][q] + (double)z[1][q])));
            apart = fmax(apart, fabs((double)z[0][q] - (double)z[1][q]));
        }
        printf("members: the pair's fill is the mean of the two within %.2g cm (the two %.2f "
               "cm apart)\n", off, apart);
        CHECK_MSG(off < 1e-3, "the ensemble's fill is %g cm from the members' mean", off);
        /* Two members, not one twice (model 1.2's: 0.06 cm apart here). */
        CHECK_MSG(apart > 0.01, "the members' fills agree to %g cm", apart);
        free(pos);
        for (int i = 0; i < 3; i++) free(z[i]);
    }
    for (int i = 0; i < 3; i++) nn_runtime_free(r[i]);
}

/* Mean over frames and joints of |third difference| (cm / frame^3) of the
 * stream pos with gap frames [s, s + gap) replaced by z, over frames s - 3
 * .. s + gap + 1 (every difference touching a gap frame). */
static double jerk3(const float *pos, int s, int gap, const float *z)
{
    double sum = 0.0;
    int n = 0;
    for (int f = s; f <= s + gap + 2; f++) {
        for (int j = 0; j < NJ; j++) {
            double d[3] = {0, 0, 0};
            static const double k[4] = {-1, 3, -3, 1};
            for (int q = 0; q < 4; q++) {
                int fr = f - 3 + q;
                const float *p = fr >= s && fr < s + gap ? z + (size_t)(fr - s) * NJ3
                                                         : pos + (size_t)fr * NJ3;
                for (int a = 0; a < 3; a++) d[a] += k[q] * (double)p[3 * j + a];
            }
            sum += sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2]);
            n++;
        }
    }
    return sum / n;
}

static void test_synthetic(nn_runtime *rt, const pnb_skeleton *s, const pnb_jointmap *map)
{
    static const double rates[3] = {120, 60, 30};
    for (int r = 0; r < 3; r++) {
        double rate = rates[r];
        int T = (int)(6 * rate);
        float *pos = tu_falloc((size_t)T * NJ3);
        synth_walk(s, map, rate, T, pos);
        if (r == 2) test_validation(rt, pos);
        /* Gaps of 0.25 s and 0.5 s (and 0.8 s), at several phases. */
        static const double secs[3] = {0.25, 0.5, 0.8};
        for (int g = 0; g < 3; g++) {
            int gap = (int)lround(secs[g] * rate);
            double sc = 0, sl = 0;
            int n = 0;
            for (double t = 1.5; t < 4.5; t += 0.7) {
                char what[64];
                snprintf(what, sizeof what, "walk t=%.1f s", t);
                double c, l;
                check_cut(rt, pos, (int)lround(t * rate), rate, gap, what, &c, &l);
                sc += c;
                sl += l;
                n++;
            }
            sc /= n;
            sl /= n;
            printf("synthetic walk %g fps, %.2f s gap: mean MPJPE connector %.2f cm, linear "
                   "%.2f cm\n", rate, secs[g], sc, sl);
            /* The stated bound: within 1.5x linear + 2 cm on this walk,
             * which is off the model's training data (a PN skeleton). */
            CHECK_MSG(sc <= 1.5 * sl + 2.0, "connector %.2f cm vs linear %.2f cm", sc, sl);
        }
        free(pos);
    }
}

static int by_name(const void *a, const void *b)
{
    return strcmp(*(char *const *)a, *(char *const *)b);
}

/* Bandai-Namco validation clips (sorted index % 5 == 4, never trained
 * on) at 30 fps, 0.5 s gaps every 20 frames. */
static void test_bandai_namco(nn_runtime *rt)
{
    const char *shared = check_shared_data();
    if (!shared) {
        printf("SKIP: Bandai-Namco part (shared data absent)\n");
        return;
    }
    char dir[4096], path[8192], mpath[4096];
    snprintf(dir, sizeof dir, "%s/bandai-namco-1/data", shared);
    const char *src = getenv("PNB_SOURCE_DIR");
    snprintf(mpath, sizeof mpath, "%s/model/maps/bandai-namco.json", src && *src ? src : ".");
    DIR *d = opendir(dir);
    if (!d) {
        printf("SKIP: %s not found\n", dir);
        return;
    }
    char *names[512];
    int nn = 0;
    struct dirent *de;
    while ((de = readdir(d)) != NULL && nn < 512) {
        size_t l = strlen(de->d_name);
        if (l > 4 && strcmp(de->d_name + l - 4, ".bvh") == 0) names[nn++] = strdup(de->d_name);
    }
    closedir(d);
    qsort(names, (size_t)nn, sizeof *names, by_name);
    double sc = 0, sl = 0, js = 0, jr = 0, cr = 0;
    int windows = 0, clips = 0;
    for (int i = 0; i < nn && clips < 12; i++) {
        if (!nn_data_is_val(i)) continue;
        snprintf(path, sizeof path, "%s/%s", dir, names[i]);
        pnb_motion mo;
        pnb_jointmap m;
        pnb_err err = {0};
        if (pnb_bvh_read(path, &mo, NULL, &err) != 0) {
            CHECK_MSG(0, "%s", err.msg);
            continue;
        }
        if (fabs(mo.rate - 30.0) > 1e-6 || pnb_jointmap_load_bound(mpath, &mo.skel, &m, &err)) {
            pnb_motion_free(&mo);
            continue;
        }
        float *pos = tu_falloc((size_t)mo.nframes * NJ3);
        CHECK_INT(pnb_jointmap_apply_motion(&m, &mo, pos, &err), 0);
        int C = nn_runtime_context_frames(rt, 30), gap = 15;
        double cc = 0, cl = 0;
        int w = 0;
        float *z = tu_falloc((size_t)gap * NJ3);
        for (int s = C; s + gap + C <= mo.nframes; s += 20) {
            double c, l;
            check_cut(rt, pos, s, 30, gap, names[i], &c, &l);
            cc += c;
            cl += l;
            w++;
            /* The jerk with the default smoothing and without it. */
            const float *x1 = pos + (size_t)(s - C) * NJ3, *x2 = pos + (size_t)(s + gap) * NJ3;
            if (nn_runtime_connect(rt, x1, C, x2, C, 30, gap, z, &err) == 0)
                js += jerk3(pos, s, gap, z);
            nn_runtime_set_smoothing(rt, 0.0, &err);
            if (nn_runtime_connect(rt, x1, C, x2, C, 30, gap, z, &err) == 0) {
                jr += jerk3(pos, s, gap, z);
                cr += mpjpe(z, pos + (size_t)s * NJ3, gap);
            }
            nn_runtime_set_smoothing(rt, NN_RUNTIME_SMOOTH_AUTO, &err);
        }
        free(z);
        if (w) printf("%s: %d windows, MPJPE connector %.2f cm, linear %.2f cm\n", names[i], w,
                      cc / w, cl / w);
        sc += cc;
        sl += cl;
        windows += w;
        clips++;
        free(pos);
        pnb_motion_free(&mo);
    }
    for (int i = 0; i < nn; i++) free(names[i]);
    CHECK(windows > 0);
    if (windows) {
        sc /= windows;
        sl /= windows;
        printf("Bandai-Namco validation, %d clips, %d windows, 0.5 s gaps at 30 fps: MPJPE "
               "connector %.2f cm, linear %.2f cm\n", clips, windows, sc, sl);
        /* On the model's own kind of data it must beat linear. */
        CHECK_MSG(sc < sl, "connector %.2f cm vs linear %.2f cm", sc, sl);
        js /= windows;
        jr /= windows;
        cr /= windows;
        printf("jerk (mean |third difference|) with the default smoothing %.3f, raw %.3f "
               "cm/frame^3; MPJPE raw %.2f cm\n", js, jr, cr);
        /* The smoothing's purpose: much less jerk (eval: 126 -> 24 m/s^3
         * at gap 15), no worse error than the raw net by more than 8%
         * (model 1.2: 0.86 against 0.82 cm on these clips, 1.43 either
         * way on the whole validation split with eval --smooth 0). */
        CHECK_MSG(js < 0.7 * jr, "jerk smoothed %.3f vs raw %.3f", js, jr);
        CHECK_MSG(sc < 1.08 * cr, "MPJPE smoothed %.2f vs raw %.2f cm", sc, cr);
    }
}

static int cmp_double(const void *a, const void *b)
{
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

static double connect_ms(nn_runtime *rt, const float *pos, int st, int C, int gap, double rate,
                         float *z, int *ok)
{
    pnb_err err = {0};
    struct timespec a, b;
    clock_gettime(CLOCK_MONOTONIC, &a);
    *ok &= nn_runtime_connect(rt, pos + (size_t)(st - C) * NJ3, C, pos + (size_t)(st + gap) * NJ3,
                              C, rate, gap, z, &err) == 0;
    clock_gettime(CLOCK_MONOTONIC, &b);
    return (double)(b.tv_sec - a.tv_sec) * 1e3 + (double)(b.tv_nsec - a.tv_nsec) * 1e-6;
}

/* One connect's time, with the gate (step 4c) and without it, interleaved
 * so that a load that comes and goes hits both alike. */
static void test_timing(nn_runtime *rt, const pnb_skeleton *s, const pnb_jointmap *map)
{
    double rate = 120;
    int T = 720, gap = 60, C = nn_runtime_context_frames(rt, rate);
    float *pos = tu_falloc((size_t)T * NJ3), *z = tu_falloc((size_t)gap * NJ3);
    synth_walk(s, map, rate, T, pos);
    double on[100], off[100];
    int ok = 1, was = nn_runtime_gate(rt);
    for (int i = 0; i < 100; i++) {
        int st = 200 + 3 * i;
        nn_runtime_set_gate(rt, 1);
        on[i] = connect_ms(rt, pos, st, C, gap, rate, z, &ok);
        nn_runtime_set_gate(rt, 0);
        off[i] = connect_ms(rt, pos, st, C, gap, rate, z, &ok);
    }
    nn_runtime_set_gate(rt, was);
    CHECK(ok);
    qsort(on, 100, sizeof *on, cmp_double);
    qsort(off, 100, sizeof *off, cmp_double);
    printf("timing: one connect at 120 fps, 0.5 s gap (60 frames, 15 model frames): median "
           "%.3f ms of 100 (min %.3f, max %.3f) with the gate, %.3f ms (min %.3f, max %.3f) "
           "without\n", (on[49] + on[50]) / 2, on[0], on[99], (off[49] + off[50]) / 2, off[0],
           off[99]);
    free(pos);
    free(z);
}

/* ---- the foot contact step (model/contact.h) ---------------------------------- */

/* Standing on one foot with the upper body swaying, the network's fill
 * (the gate off) keeps that foot where it stands, with the leg bones'
 * lengths; a walk, whose feet leave the ground, is left as it was. */
static void test_contact(nn_runtime *rt, const pnb_skeleton *s, const pnb_jointmap *map)
{
    const int ctx = 10, gap = 20, W = 2 * ctx + gap;
    float *pos = tu_falloc((size_t)W * NJ3), *walk = tu_falloc(180 * NJ3);
    float z[30 * NJ3], zoff[30 * NJ3];
    synth_walk(s, map, 30, 180, walk);
    pnb_err err = {0};
    nn_runtime_set_gate(rt, 0);
    /* A pose of the walk lowered onto its lower foot, the arms and spine
     * swinging 10 cm over the window, the legs still. */
    for (int f = 0; f < W; f++)
        for (int j = 0; j < NJ; j++)
            for (int c = 0; c < 3; c++) {
                int upper = j >= PNB_MJ_SPINE;
                pos[(size_t)f * NJ3 + 3 * j + c] =
                    walk[60 * NJ3 + 3 * j + c]
                    + (upper && c == 0 ? (float)(10.0 * sin(2.0 * M_PI * f / W)) : 0.0f);
            }
    const float *x2 = pos + (size_t)(ctx + gap) * NJ3;
    CHECK_INT(nn_runtime_contact(rt), 1); /* the default */
    CHECK_MSG(nn_runtime_connect(rt, pos, ctx, x2, ctx, 30, gap, z, &err) == 0, "%s", err.msg);
    nn_runtime_set_contact(rt, 0);
    CHECK_MSG(nn_runtime_connect(rt, pos, ctx, x2, ctx, 30, gap, zoff, &err) == 0, "%s", err.msg);
    nn_runtime_set_contact(rt, 1);
    double slide = 0.0, slide_off = 0.0, bone = 0.0;
    static const int feet[2] = {PNB_MJ_RIGHT_FOOT, PNB_MJ_LEFT_FOOT};
    static const int knees[2] = {PNB_MJ_RIGHT_LEG, PNB_MJ_LEFT_LEG};
    const float *last = pos + (size_t)(ctx - 1) * NJ3;
    /* The foot on the ground (the walk's other foot is in the air). */
    int down = last[3 * feet[0] + 1] < last[3 * feet[1] + 1] ? 0 : 1;
    for (int f = 0; f < gap; f++)
        for (int k = down; k == down; k++) {
            const float *a = z + (size_t)f * NJ3, *b = zoff + (size_t)f * NJ3;
            const float *q = last + 3 * feet[k];
            slide = fmax(slide, hypot((double)a[3 * feet[k]] - (double)q[0],
                                      (double)a[3 * feet[k] + 2] - (double)q[2]));
            slide_off = fmax(slide_off, hypot((double)b[3 * feet[k]] - (double)q[0],
                                              (double)b[3 * feet[k] + 2] - (double)q[2]));
            double lz[NJ], l0[NJ];
            pnb_model_bone_lengths(a, lz);
            pnb_model_bone_lengths(b, l0);
            bone = fmax(bone, fmax(fabs(lz[feet[k]] - l0[feet[k]]),
                                   fabs(lz[knees[k]] - l0[knees[k]])));
        }
    printf("contact: standing, the feet slide %.3f cm with the step, %.3f without; leg bones "
           "changed by %.2g cm\n", slide, slide_off, bone);
    CHECK_MSG(slide < 1e-3, "the planted feet slide %.3f cm", slide);
    CHECK_MSG(bone < 0.5, "the leg bones change by %.3g cm", bone);
    /* Walking, a gap of a second: longer than a foot stays on the ground,
     * so no foot is planted on one spot at both joins. */
    const float *w2 = walk + (size_t)(60 + ctx + 30) * NJ3;
    CHECK_MSG(nn_runtime_connect(rt, walk + 60 * NJ3, ctx, w2, ctx, 30, 30, z, &err) == 0, "%s",
              err.msg);
    nn_runtime_set_contact(rt, 0);
    CHECK_MSG(nn_runtime_connect(rt, walk + 60 * NJ3, ctx, w2, ctx, 30, 30, zoff, &err) == 0,
              "%s", err.msg);
    nn_runtime_set_contact(rt, 1);
    CHECK(memcmp(z, zoff, 30 * NJ3 * sizeof *z) == 0);
    nn_runtime_set_gate(rt, 1);
    free(pos);
    free(walk);
}

/* ---- the gate (model/gate.h) --------------------------------------------------- */

/* Rotates frames [0, T) of pos about the vertical axis through (cx, cz)
 * by w * t radians at frame t of rate fps: the motion as a fast spin. */
static void spin(float *pos, int T, double rate, double w, double cx, double cz)
{
    for (int t = 0; t < T; t++) {
        double a = w * t / rate, c = cos(a), sn = sin(a);
        for (int j = 0; j < NJ; j++) {
            float *q = pos + (size_t)t * NJ3 + 3 * j;
            double x = (double)q[0] - cx, z = (double)q[2] - cz;
            q[0] = (float)(cx + c * x + sn * z);
            q[2] = (float)(cz - sn * x + c * z);
        }
    }
}

/* Connects the 30 fps window win (2 ctx + gap frames) with the gate on:
 * *gi its gate, and how far (cm, the largest coordinate) the fill is
 * from the Hermite fill and from the network's own (the gate off). */
static void gate_window(nn_runtime *rt, const float *win, int ctx, int gap, nn_gate_info *gi,
                        double *from_hermite, double *from_net)
{
    pnb_err err = {0};
    float z[30 * NJ3], zn[30 * NJ3], h[30 * NJ3];
    const float *x2 = win + (size_t)(ctx + gap) * NJ3;
    nn_runtime_set_gate(rt, 0);
    int ok = nn_runtime_connect(rt, win, ctx, x2, ctx, 30, gap, zn, &err) == 0;
    nn_runtime_set_gate(rt, 1);
    ok &= nn_runtime_connect(rt, win, ctx, x2, ctx, 30, gap, z, &err) == 0;
    CHECK_MSG(ok, "%s", err.msg);
    nn_runtime_gate_info(rt, gi);
    CHECK(gi->g_root <= gi->g_pose + 1e-12 && gi->g_root >= 0.0 && gi->g_pose <= 1.0);
    nn_hermite_gap(win, x2, ctx, gap, NJ3, h);
    double dh = 0.0, dn = 0.0;
    for (size_t i = 0; i < (size_t)gap * NJ3; i++) {
        dh = fmax(dh, fabs((double)z[i] - (double)h[i]));
        dn = fmax(dn, fabs((double)z[i] - (double)zn[i]));
    }
    *from_hermite = dh;
    *from_net = dn;
}

/* Far from the training data the gate falls back to the Hermite fill.
 * Windows of 10 + 15 + 10 frames at 30 fps: a performer held still (a
 * pose with 1 mm of sway), the motion spun about the vertical at two
 * turns a second, and the motion as recorded, whose windows that move
 * (motion_pose at least NN_GATE_STILL_HI) are counted into *moving_sum
 * and those of them that keep the network whole into *kept_sum. */
static void check_gate(nn_runtime *rt, const float *pos, int T, const char *what,
                       int *moving_sum, int *kept_sum)
{
    const int ctx = 10, gap = 15, W = 2 * ctx + gap;
    float *win = tu_falloc((size_t)W * NJ3);
    int n = 0, kept = 0, moving = 0;
    double worst_still = 0.0, worst_spin = 0.0, worst_kept = 0.0;
    for (int s = 0; s + W <= T; s += W, n++) {
        nn_gate_info gi;
        double dh, dn;
        /* Still: the window's first pose, swaying 1 mm over two seconds. */
        for (int f = 0; f < W; f++)
            for (int q = 0; q < NJ3; q++)
                win[(size_t)f * NJ3 + q] = pos[(size_t)s * NJ3 + q]
                                           + (float)(0.1 * sin(M_PI * f / 30.0 + q));
        gate_window(rt, win, ctx, gap, &gi, &dh, &dn);
        CHECK_MSG(gi.g_pose == 0.0, "%s, still at %d: the gate keeps %.3f of the network", what,
                  s, gi.g_pose);
        worst_still = fmax(worst_still, dh);
        /* Spun at 4 pi rad/s about its hip. */
        memcpy(win, pos + (size_t)s * NJ3, (size_t)W * NJ3 * sizeof *win);
        spin(win, W, 30, 4.0 * M_PI, win[0], win[2]);
        gate_window(rt, win, ctx, gap, &gi, &dh, &dn);
        CHECK_MSG(gi.g_pose == 0.0, "%s, spinning at %d: the gate keeps %.3f of the network",
                  what, s, gi.g_pose);
        worst_spin = fmax(worst_spin, dh);
        /* As recorded. */
        memcpy(win, pos + (size_t)s * NJ3, (size_t)W * NJ3 * sizeof *win);
        gate_window(rt, win, ctx, gap, &gi, &dh, &dn);
        if (gi.g_pose == 1.0) worst_kept = fmax(worst_kept, dn);
        if (gi.motion_pose >= NN_GATE_STILL_HI) {
            moving++;
            kept += gi.g_pose == 1.0;
        }
    }
    CHECK(n > 0);
    CHECK_MSG(worst_still < 1e-3 && worst_spin < 1e-3, "%s: still %.2g cm, spinning %.2g cm "
              "from the Hermite fill", what, worst_still, worst_spin);
    CHECK_MSG(worst_kept < 1e-4, "%s: where the gate keeps all, %.2g cm from the network's fill",
              what, worst_kept);
    printf("gate, %s: %d windows; still and spinning all Hermite (%.1g, %.1g cm off it); as "
           "recorded, %d moving, the network kept whole in %d of them\n", what, n, worst_still,
           worst_spin, moving, kept);
    *moving_sum += moving;
    *kept_sum += kept;
    free(win);
}

/* The sorted Bandai-Namco 1 clips of the shared data and their map:
 * 1, 0 with a SKIP line naming what (the data absent), -1 with a failed
 * check. */
static int bandai_namco(char ***files, int *nf, pnb_jointmap *m, const char *what)
{
    const char *shared = check_shared_data();
    if (!shared) {
        printf("SKIP: %s (shared data absent)\n", what);
        return 0;
    }
    char dir[4096], mpath[4096];
    snprintf(dir, sizeof dir, "%s/bandai-namco-1/data", shared);
    const char *src = getenv("PNB_SOURCE_DIR");
    snprintf(mpath, sizeof mpath, "%s/model/maps/bandai-namco.json", src && *src ? src : ".");
    const char *paths[1] = {dir};
    pnb_err err = {0};
    if (nn_data_list(paths, 1, files, nf, &err) < 0 || pnb_jointmap_load(mpath, m, &err) < 0) {
        CHECK_MSG(0, "%s", err.msg);
        nn_data_list_free(*files, *nf);
        *files = NULL;
        *nf = 0;
        return -1;
    }
    return 1;
}

static void test_gate(nn_runtime *rt, const pnb_skeleton *s, const pnb_jointmap *map)
{
    CHECK_INT(nn_runtime_gate(rt), 1); /* the default after nn_runtime_load */
    /* The fill of step 4c itself: the foot contact step after it moves
     * planted feet of the Hermite fill too. */
    nn_runtime_set_contact(rt, 0);
    /* A synthetic walk on the PN skeleton, which the shipped model never
     * saw: still and spinning fall back, and so does the walk itself (the
     * skeleton's proportions are novel to the filters). */
    int T = 180, moving = 0, kept = 0;
    float *pos = tu_falloc((size_t)T * NJ3);
    synth_walk(s, map, 30, T, pos);
    check_gate(rt, pos, T, "synthetic PN walk", &moving, &kept);
    CHECK_MSG(moving > 0 && kept == 0, "the PN walk: the network kept in %d of %d", kept, moving);
    free(pos);
    char **files = NULL;
    int nf = 0;
    pnb_err err = {0};
    pnb_jointmap m;
    if (bandai_namco(&files, &nf, &m, "the gate on Bandai-Namco") <= 0) {
        nn_runtime_set_contact(rt, 1);
        return;
    }
    /* Eight validation clips (never trained on), as recorded at 30 fps:
     * where they move, the network is kept whole in nine windows of ten
     * or more (the novelty bound is the 99th percentile of the training
     * windows'). */
    moving = kept = 0;
    for (int i = 0, used = 0; i < nf && used < 8; i++) {
        if (!nn_data_is_val(i)) continue;
        float *p;
        int Tc;
        double rate, leg;
        if (nn_clip_read(files[i], &m, &p, &Tc, &rate, &leg, &err) < 0) {
            CHECK_MSG(0, "%s", err.msg);
            continue;
        }
        if (fabs(rate - 30.0) < 1e-6) {
            check_gate(rt, p, Tc, strrchr(files[i], '/') + 1, &moving, &kept);
            used++;
        }
        free(p);
    }
    nn_data_list_free(files, nf);
    nn_runtime_set_contact(rt, 1);
    printf("gate, Bandai-Namco validation: the network kept whole in %d of %d moving windows\n",
           kept, moving);
    CHECK_MSG(moving >= 20 && kept >= (9 * moving) / 10, "Bandai-Namco: the network kept in %d "
              "of %d moving windows", kept, moving);
}

/* The retarget (model/retarget.h).  nn_skeleton_apply keeps the hip and
 * every bone's direction and sets its length, and a pose given its own
 * lengths is kept.  In the runtime it is off after load; on, the
 * synthetic PN walk (a skeleton the shipped model never saw) reaches the
 * network in the training proportions, so its novelty falls below the
 * gate's lower bound, to a tenth of what it is without, and the fill comes
 * back with the walk's own bone lengths. */
static void test_retarget(nn_runtime *rt, const char *model, const pnb_skeleton *s,
                          const pnb_jointmap *map)
{
    pnb_err err = {0};
    nn_model_header h;
    nn_sidecar sc;
    char json[4200];
    nn_sidecar_path(model, json, sizeof json);
    if (nn_model_read_header(model, &h, &err) < 0 || nn_sidecar_read(json, &h, &sc, &err) < 0) {
        CHECK_MSG(0, "%s", err.msg);
        return;
    }
    CHECK_MSG(sc.has_skeleton, "the shipped sidecar has no training skeleton");
    const int T = 60, ctx = 10, gap = 15;
    float *pos = tu_falloc((size_t)T * NJ3), *q = tu_falloc((size_t)T * NJ3);
    synth_walk(s, map, 30, T, pos);
    double own[NJ], tl[NJ], got[NJ], leg = pnb_leg_length(pos);
    pnb_model_bone_lengths(pos, own);
    nn_skeleton_apply(pos, q, T, own);
    CHECK_MSG(mpjpe(pos, q, T) < 1e-4, "own lengths: %.2g cm", mpjpe(pos, q, T));
    for (int j = 0; j < NJ; j++) tl[j] = sc.skeleton.bones[j] * leg;
    memcpy(q, pos, (size_t)T * NJ3 * sizeof *q);
    nn_skeleton_apply(q, q, T, tl); /* in place */
    double worst_len = 0.0, worst_dir = 0.0, worst_hip = 0.0;
    for (int f = 0; f < T; f++) {
        const float *a = pos + (size_t)f * NJ3, *b = q + (size_t)f * NJ3;
        pnb_model_bone_lengths(b, got);
        for (int c = 0; c < 3; c++) worst_hip = fmax(worst_hip, fabs((double)a[c] - (double)b[c]));
        for (int j = 1; j < NJ; j++) {
            int p = pnb_model_joint_parent(j);
            double da[3], db[3], na = 0, nb = 0, dot = 0;
            for (int c = 0; c < 3; c++) {
                da[c] = (double)a[3 * j + c] - (double)a[3 * p + c];
                db[c] = (double)b[3 * j + c] - (double)b[3 * p + c];
                na += da[c] * da[c], nb += db[c] * db[c], dot += da[c] * db[c];
            }
            worst_len = fmax(worst_len, fabs(got[j] - tl[j]));
            if (na > 1e-12 && nb > 1e-12) worst_dir = fmax(worst_dir, 1.0 - dot / sqrt(na * nb));
        }
    }
    CHECK_MSG(worst_len < 1e-3 && worst_dir < 1e-6 && worst_hip == 0.0,
              "retargeted: lengths %.2g cm off, directions %.2g, hip %.2g cm", worst_len,
              worst_dir, worst_hip);

    CHECK_INT(nn_runtime_retarget(rt), 0); /* off after load */
    nn_gate_bounds b;
    nn_runtime_gate_bounds(rt, &b);
    const float *x2 = pos + (size_t)(ctx + gap) * NJ3;
    float z[30 * NJ3];
    nn_gate_info off, on;
    CHECK(nn_runtime_connect(rt, pos, ctx, x2, ctx, 30, gap, z, &err) == 0);
    nn_runtime_gate_info(rt, &off);
    nn_runtime_set_retarget(rt, 1);
    CHECK_INT(nn_runtime_retarget(rt), 1);
    CHECK_MSG(nn_runtime_connect(rt, pos, ctx, x2, ctx, 30, gap, z, &err) == 0, "%s", err.msg);
    nn_runtime_gate_info(rt, &on);
    nn_runtime_set_retarget(rt, 0);
    printf("retarget, synthetic PN walk: novelty %.3f off, %.3f on (bounds %.3f .. %.3f)\n",
           off.novelty, on.novelty, b.novelty_lo, b.novelty_hi);
    /* With Bandai-Namco alone (model 1.1) the walk's novelty lay above the
     * bounds' hi; the CMU rig among the sources (1.2) took the bounds up
     * past it, and the skeleton signal closes the gate there now. */
    CHECK_MSG(on.novelty < b.novelty_lo && on.novelty < 0.1 * off.novelty,
              "novelty %.3f off, %.3f on", off.novelty, on.novelty);
    double ctxlen[NJ], l2[NJ], spread = 0.0;
    pnb_model_bone_lengths(pos + (size_t)(ctx - 1) * NJ3, ctxlen);
    pnb_model_bone_lengths(x2, l2);
    for (int f = 0; f < gap; f++) {
        pnb_model_bone_lengths(z + (size_t)f * NJ3, got);
        for (int j = 1; j < NJ; j++) spread = fmax(spread, fabs(got[j] - 0.5 * (ctxlen[j] + l2[j])));
    }
    CHECK_MSG(spread < 0.5, "the retargeted fill's bones %.2f cm off the walk's", spread);
    free(pos);
    free(q);
    nn_sidecar_free(&sc);
}

/* A copy of the shipped model at dir/name.pnm whose sidecar has the gate
 * bounds *b, or, with b NULL, none (a sidecar as written before models
 * carried them).  Returns 0 or -1. */
static int gate_model(const char *model, const char *dir, const char *name,
                      const nn_gate_bounds *b, char *pnm, size_t cap)
{
    char json[1200];
    snprintf(pnm, cap, "%s/%s.pnm", dir, name);
    snprintf(json, sizeof json, "%s/%s.json", dir, name);
    size_t n = 0;
    char *bytes = tu_slurp(model, &n);
    FILE *f = bytes ? fopen(pnm, "wb") : NULL;
    int ok = f && fwrite(bytes, 1, n, f) == n;
    ok = f && fclose(f) == 0 && ok;
    free(bytes);
    pnb_err err = {0};
    if (ok && b) ok = nn_sidecar_write_gate(model, json, b, &err) == 0;
    if (ok && !b) {
        char orig[4096];
        nn_model_header h;
        nn_sidecar sc;
        ok = nn_sidecar_path(model, orig, sizeof orig) == 0
             && nn_model_read_header(model, &h, &err) == 0
             && nn_sidecar_read(orig, &h, &sc, &err) == 0;
        if (ok) {
            sc.has_gate = 0;
            ok = nn_sidecar_write(json, &h, &sc, &err) == 0;
            nn_sidecar_free(&sc);
        }
    }
    CHECK_MSG(ok, "%s: %s", pnm, err.msg[0] ? err.msg : "copy failed");
    return ok ? 0 : -1;
}

/* 1 when a and b hold the same bounds, bit for bit. */
static int same_bounds(const nn_gate_bounds *a, const nn_gate_bounds *b)
{
    return a->novelty_lo == b->novelty_lo && a->novelty_hi == b->novelty_hi
           && a->turn_lo == b->turn_lo && a->turn_hi == b->turn_hi && a->fast_lo == b->fast_lo
           && a->fast_hi == b->fast_hi && a->still_lo == b->still_lo
           && a->still_hi == b->still_hi && a->windows == b->windows;
}

/* The gate's share g_pose of the 30 fps window win (10 + 15 + 10 frames)
 * under rt, the foot contact step off. */
static double gate_share(nn_runtime *rt, const float *win)
{
    nn_gate_info gi;
    double dh, dn;
    nn_runtime_set_contact(rt, 0);
    gate_window(rt, win, 10, 15, &gi, &dh, &dn);
    return gi.g_pose;
}

/* The largest and smallest skeleton signal and the largest share of the
 * windows (10 + 15 + 10 frames at 30 fps) of T poses pos under r; with
 * ref, also whether every window's shares equal ref's bit for bit. */
static void skeleton_windows(nn_runtime *r, nn_runtime *ref, const float *pos, int T,
                             double *lo, double *hi, double *g_max, int *same)
{
    const int ctx = 10, gap = 15, W = 2 * ctx + gap;
    for (int st = 0; st + W <= T; st += W) {
        nn_gate_info gi, gr;
        double dh, dn;
        gate_window(r, pos + (size_t)st * NJ3, ctx, gap, &gi, &dh, &dn);
        *lo = fmin(*lo, gi.skeleton);
        *hi = fmax(*hi, gi.skeleton);
        *g_max = fmax(*g_max, gi.g_pose);
        if (gi.g_pose == 0.0)
            CHECK_MSG(dh < 1e-3, "share 0 but %.2g cm from the Hermite fill", dh);
        if (!ref) continue;
        gate_window(ref, pos + (size_t)st * NJ3, ctx, gap, &gr, &dh, &dn);
        *same &= gi.g_pose == gr.g_pose && gi.g_root == gr.g_root;
    }
}

/* The skeleton signal (model/gate.h): a model whose sidecar names the
 * skeletons it learnt from keeps the network only on those.  The shipped
 * model's weights and bounds, its sidecar's "skeletons" set to the
 * synthetic PN walk's proportions, to Bandai-Namco's (the shipped
 * training skeleton), or to both. */
static void test_gate_skeleton(nn_runtime *rt, const char *model, const pnb_skeleton *s,
                               const pnb_jointmap *map)
{
    const char *tmp = getenv("PNB_TEST_TMP");
    char dir[1024], pnm[1100], json[4200];
    snprintf(dir, sizeof dir, "%s/test_infer", tmp && *tmp ? tmp : "/tmp");
    if (tmp && *tmp) mkdir(tmp, 0777);
    mkdir(dir, 0777);
    pnb_err err = {0};
    nn_model_header h;
    nn_sidecar sc;
    nn_sidecar_path(model, json, sizeof json);
    if (nn_model_read_header(model, &h, &err) < 0 || nn_sidecar_read(json, &h, &sc, &err) < 0) {
        CHECK_MSG(0, "%s", err.msg);
        return;
    }
    nn_skeleton bn = sc.skeleton;
    int has_bn = sc.has_skeleton;
    nn_sidecar_free(&sc);
    CHECK_MSG(has_bn, "the shipped sidecar has no training skeleton");
    const int T = 180;
    float *walk = tu_falloc((size_t)T * NJ3);
    synth_walk(s, map, 30, T, walk);
    nn_skeleton pn = {{0.0}, 1};
    CHECK_INT(nn_skeleton_of_pose(walk, pn.bones), 0);
    nn_gate_bounds b;
    nn_runtime_gate_bounds(rt, &b);
    nn_runtime_set_contact(rt, 0);

    char **files = NULL;
    int nf = 0;
    pnb_jointmap m;
    float *clip = NULL;
    int Tc = 0;
    if (bandai_namco(&files, &nf, &m, "the skeleton signal on Bandai-Namco") > 0) {
        for (int i = 0; i < nf && !clip; i++) {
            double rate, leg;
            if (!nn_data_is_val(i)) continue;
            if (nn_clip_read(files[i], &m, &clip, &Tc, &rate, &leg, &err) < 0) {
                CHECK_MSG(0, "%s", err.msg);
                break;
            }
            if (fabs(rate - 30.0) > 1e-6 || Tc < 140) {
                free(clip);
                clip = NULL;
            }
        }
        nn_data_list_free(files, nf);
    }
    static const char *const names[3] = {"learnt-pn", "learnt-bn", "learnt-both"};
    for (int c = 0; c < 3; c++) {
        nn_skeleton_set set = {0};
        if (c != 1) set.s[set.n++] = pn;
        if (c != 0) set.s[set.n++] = bn;
        nn_runtime *r = NULL;
        if (gate_model(model, dir, names[c], &b, pnm, sizeof pnm) < 0) continue;
        CHECK_MSG(nn_sidecar_write_calibration(pnm, NULL, &b, NULL, &set, &err) == 0, "%s",
                  err.msg);
        CHECK_MSG(nn_runtime_load(&r, pnm, &err) == 0, "%s", err.msg);
        if (!r) continue;
        nn_runtime_set_contact(r, 0);
        if (c == 0) { /* the sidecar keeps them bit for bit */
            nn_sidecar_path(pnm, json, sizeof json);
            if (nn_model_read_header(pnm, &h, &err) == 0 && nn_sidecar_read(json, &h, &sc, &err) == 0) {
                CHECK_INT(sc.learnt.n, 1);
                CHECK(memcmp(sc.learnt.s[0].bones, pn.bones, sizeof pn.bones) == 0);
                nn_sidecar_free(&sc);
            } else {
                CHECK_MSG(0, "%s", err.msg);
            }
        }
        double lo = 1e9, hi = -1e9, g = 0.0;
        int same = 1;
        skeleton_windows(r, NULL, walk, T, &lo, &hi, &g, &same);
        printf("skeleton signal, %s, the PN walk: %.4f .. %.4f leg lengths, largest share %.3f\n",
               names[c], lo, hi, g);
        if (c == 1)
            CHECK_MSG(lo > NN_GATE_SKELETON_HI && g == 0.0,
                      "%s: the PN walk is %.3f .. %.3f from Bandai-Namco's skeleton, share %.3f",
                      names[c], lo, hi, g);
        else
            CHECK_MSG(hi < 0.01, "%s: the PN walk %.4f .. %.4f from its own skeleton", names[c],
                      lo, hi);
        if (clip) {
            lo = 1e9, hi = -1e9, g = 0.0, same = 1;
            skeleton_windows(r, c ? rt : NULL, clip, Tc, &lo, &hi, &g, &same);
            printf("skeleton signal, %s, a Bandai-Namco validation clip: %.4f .. %.4f, largest "
                   "share %.3f%s\n", names[c], lo, hi, g, c ? (same ? ", the shipped shares" : ", "
                   "other shares than the shipped") : "");
            if (c == 0)
                CHECK_MSG(lo > NN_GATE_SKELETON_HI && g == 0.0, "learnt-pn: Bandai-Namco is "
                          "%.3f .. %.3f from the PN walk's skeleton, share %.3f", lo, hi, g);
            else
                CHECK_MSG(hi < NN_GATE_SKELETON_LO && same && g > 0.0, "%s: Bandai-Namco %.4f "
                          ".. %.4f from its skeleton, shares %s the shipped runtime's, largest "
                          "%.3f", names[c], lo, hi, same ? "equal to" : "not", g);
        }
        nn_runtime_free(r);
    }
    nn_runtime_set_contact(rt, 1);
    free(clip);
    free(walk);
}

/* The gate's bounds are the model's: they round-trip through the sidecar,
 * a model with tighter bounds gives the Hermite fill where the shipped
 * one keeps the network, one with looser bounds keeps it where the shipped
 * one does not, a sidecar without them loads with NN_GATE_* and a note,
 * and a bad gate object is refused with one line. */
static void test_gate_bounds(nn_runtime *rt, const char *model, const pnb_skeleton *s,
                             const pnb_jointmap *map)
{
    const char *tmp = getenv("PNB_TEST_TMP");
    char dir[1024], pnm[1100];
    snprintf(dir, sizeof dir, "%s/test_infer", tmp && *tmp ? tmp : "/tmp");
    if (tmp && *tmp) mkdir(tmp, 0777);
    mkdir(dir, 0777);
    pnb_err err = {0};
    nn_gate_bounds shipped, got;
    int own = nn_runtime_gate_bounds(rt, &shipped);
    printf("gate bounds of the shipped model: %s, novelty %.4g .. %.4g, turn %.4g .. %.4g, "
           "fastest joint %.4g .. %.4g, %d windows\n", own ? "its own" : "the fallback",
           shipped.novelty_lo, shipped.novelty_hi, shipped.turn_lo, shipped.turn_hi,
           shipped.fast_lo, shipped.fast_hi, shipped.windows);
    CHECK(nn_gate_bounds_check(&shipped) == NULL);

    /* Round trip: odd values come back bit for bit. */
    nn_gate_bounds odd = {0.1234567890123, 2.718281828459045, 1.0 / 3.0, 7.0, 4.5, 6.25,
                          0.01, 0.3, 4321};
    nn_runtime *r = NULL;
    if (gate_model(model, dir, "odd", &odd, pnm, sizeof pnm) == 0) {
        CHECK_MSG(nn_runtime_load(&r, pnm, &err) == 0, "%s", err.msg);
        if (r) {
            CHECK_INT(nn_runtime_gate_bounds(r, &got), 1);
            CHECK(same_bounds(&got, &odd));
            CHECK(nn_runtime_gate_note(r) == NULL);
            nn_runtime_free(r);
            r = NULL;
        }
    }
    /* A sidecar without them: NN_GATE_*, and a note naming the file. */
    if (gate_model(model, dir, "old", NULL, pnm, sizeof pnm) == 0) {
        CHECK_MSG(nn_runtime_load(&r, pnm, &err) == 0, "%s", err.msg);
        if (r) {
            nn_gate_bounds d = nn_gate_bounds_default();
            CHECK_INT(nn_runtime_gate_bounds(r, &got), 0);
            CHECK(same_bounds(&got, &d));
            const char *note = nn_runtime_gate_note(r);
            CHECK(note && strstr(note, pnm) && strstr(note, "no gate bounds")
                  && !strchr(note, '\n'));
            printf("without bounds: %s\n", note ? note : "(no note)");
            nn_runtime_free(r);
            r = NULL;
        }
    }
    /* Bad bounds in the file: one line, no runtime. */
    nn_gate_bounds bad = shipped;
    bad.turn_lo = bad.turn_hi + 1.0;
    char json[1200];
    snprintf(json, sizeof json, "%s/bad.json", dir);
    CHECK_INT(nn_sidecar_write_gate(model, json, &bad, &err), -1);
    CHECK(strstr(err.msg, "lo must be below its hi") != NULL);
    if (gate_model(model, dir, "bad", &shipped, pnm, sizeof pnm) == 0) {
        size_t len = 0;
        char *text = tu_slurp(json, &len);
        char *at = text ? strstr(text, "\"turn_lo\":") : NULL;
        CHECK(at != NULL);
        if (at) {
            /* turn_lo 99 is above its hi. */
            char *num = at + strlen("\"turn_lo\":");
            while (*num == ' ' || *num == '\t') num++;
            size_t w = strcspn(num, ",\n}");
            memset(num, ' ', w);
            memcpy(num, "99", 2);
            FILE *f = fopen(json, "w");
            CHECK(f && fputs(text, f) >= 0 && fclose(f) == 0);
            CHECK_INT(nn_runtime_load(&r, pnm, &err), -1);
            CHECK(r == NULL);
            CHECK_MSG(strstr(err.msg, "bad field: gate") && !strchr(err.msg, '\n'), "%s",
                      err.msg);
            printf("bad bounds: %s\n", err.msg);
        }
        free(text);
    }

    /* Looser bounds, and no skeleton signal, keep the network on the
     * synthetic PN walk, which the shipped model gives the Hermite fill
     * (a skeleton it did not learn from). */
    int T = 180;
    float *pos = tu_falloc((size_t)T * NJ3);
    synth_walk(s, map, 30, T, pos);
    nn_gate_bounds loose = shipped;
    loose.novelty_lo = 100.0;
    loose.novelty_hi = 1000.0;
    loose.turn_lo = loose.fast_lo = 100.0;
    loose.turn_hi = loose.fast_hi = 1000.0;
    nn_skeleton_set none = {0};
    if (gate_model(model, dir, "loose", &loose, pnm, sizeof pnm) == 0
        && nn_sidecar_write_calibration(pnm, NULL, &loose, NULL, &none, &err) == 0
        && nn_runtime_load(&r, pnm, &err) == 0) {
        int kept_loose = 0, kept_shipped = 0, n = 0;
        for (int st = 0; st + 35 <= T; st += 35, n++) {
            kept_loose += gate_share(r, pos + (size_t)st * NJ3) == 1.0;
            kept_shipped += gate_share(rt, pos + (size_t)st * NJ3) == 1.0;
        }
        printf("gate bounds, PN walk: the network kept whole in %d of %d windows with loose "
               "bounds, %d with the shipped\n", kept_loose, n, kept_shipped);
        CHECK_MSG(kept_loose == n && kept_shipped == 0, "PN walk: kept %d / %d loose, %d "
                  "shipped", kept_loose, n, kept_shipped);
        nn_runtime_free(r);
        r = NULL;
    }
    free(pos);

    /* Tighter bounds give the Hermite fill on a Bandai-Namco validation
     * window that the shipped bounds keep whole. */
    char **files = NULL;
    int nf = 0;
    pnb_jointmap m;
    if (bandai_namco(&files, &nf, &m, "tighter gate bounds on Bandai-Namco") <= 0) {
        nn_runtime_set_contact(rt, 1);
        return;
    }
    nn_gate_bounds tight = shipped;
    tight.novelty_lo = 1e-4;
    tight.novelty_hi = 2e-4;
    float *p = NULL;
    int Tc = 0;
    double rate = 0.0, leg;
    int ok = gate_model(model, dir, "tight", &tight, pnm, sizeof pnm) == 0
             && nn_runtime_load(&r, pnm, &err) == 0;
    for (int i = 0; ok && i < nf && !p; i++) {
        if (!nn_data_is_val(i)) continue;
        ok = nn_clip_read(files[i], &m, &p, &Tc, &rate, &leg, &err) == 0;
        if (ok && fabs(rate - 30.0) > 1e-6) {
            free(p);
            p = NULL;
        }
    }
    CHECK_MSG(ok && p, "%s", err.msg);
    int both = 0, n = 0;
    for (int st = 0; p && st + 35 <= Tc; st += 35) {
        if (gate_share(rt, p + (size_t)st * NJ3) < 1.0) continue;
        n++;
        both += gate_share(r, p + (size_t)st * NJ3) > 0.0;
    }
    printf("gate bounds, Bandai-Namco: of %d windows the shipped bounds keep whole, tight "
           "bounds keep any of the network in %d\n", n, both);
    CHECK_MSG(n > 0 && both == 0, "tight bounds: %d of %d kept", both, n);
    free(p);
    nn_runtime_free(r);
    nn_data_list_free(files, nf);
    nn_runtime_set_contact(rt, 1);
}

int main(void)
{
    /* One OpenBLAS thread, as pnbridge eval, run and connect set it: with
     * more, a loaded machine parks the threads between the small products
     * (88 s for this test's eval with two trainings running, 3.7 s with
     * one thread). */
    nn_set_threads(1);
    const char *src = getenv("PNB_SOURCE_DIR");
    if (!src || !*src) src = ".";
    char path[4096], mpath[4096];
    snprintf(path, sizeof path, "%s/model/default.pnm", src);
    snprintf(mpath, sizeof mpath, "%s/model/maps/pn.json", src);
    pnb_err err = {0};
    nn_runtime *rt = NULL;
    CHECK_INT(nn_runtime_load(&rt, "/nonexistent/x.pnm", &err), -1);
    CHECK(rt == NULL);
    CHECK(strstr(err.msg, "cannot open") != NULL);
    if (nn_runtime_load(&rt, path, &err) != 0) {
        CHECK_MSG(0, "%s", err.msg);
        return check_summary("test_infer");
    }
    pnb_skeleton s;
    pnb_jointmap map;
    CHECK_INT(pnb_skeleton_builtin(&s, PNB_SKEL_PN, PNB_LAYOUT_NODISP, &err), 0);
    if (pnb_jointmap_load_bound(mpath, &s, &map, &err) != 0) {
        CHECK_MSG(0, "%s", err.msg);
        return check_summary("test_infer");
    }
    test_gate(rt, &s, &map);
    test_gate_bounds(rt, path, &s, &map);
    test_gate_skeleton(rt, path, &s, &map);
    test_retarget(rt, path, &s, &map);
    test_contact(rt, &s, &map);
    /* The checks below are of the network's own fill: with the gate on,
     * the PN walks they use (a skeleton the shipped model never saw) would
     * get the Hermite fill, and the foot contact step moves feet after the
     * averaging they check. */
    nn_runtime_set_gate(rt, 0);
    nn_runtime_set_contact(rt, 0);
    test_jerk_smooth();
    test_smoothing_option(rt);
    test_mirror(rt, &s, &map);
    test_reverse(rt, &s, &map);
    test_members(path, &s, &map);
    test_synthetic(rt, &s, &map);
    test_bandai_namco(rt);
    test_timing(rt, &s, &map);
    pnb_skeleton_free(&s);
    nn_runtime_free(rt);
    nn_runtime_free(NULL);
    return check_summary("test_infer");
}
