/* pnbridge eval (model/eval.h): the baselines against hand-computed values
 * on tiny synthetic windows (both inertializations), the metrics'
 * properties, and a timed run on the validation split of the Bandai-Namco
 * clips with the acceptance of issue 6 (skipped when they are absent). */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "tests/support/check.h"
#include "model/dataset.h"
#include "model/eval.h"
#include "model/infer.h"
#include "model/nn.h"
#include "model/train.h"
#include "src/bvh/features.h"
#include "src/bvh/jointmap.h"

#define D3 NN_EVAL_D
#define MAXW 64

/* A standing pose (21, 3) cm: hips at 90, feet on the floor (y 8), facing
 * +Z (right side on -X). */
static void stand(float *p)
{
    static const float xyz[PNB_MODEL_NJOINTS][3] = {
        {0, 90, 0}, {-10, 90, 0}, {-10, 50, 0}, {-10, 8, 0}, {10, 90, 0}, {10, 50, 0},
        {10, 8, 0}, {0, 100, 0}, {0, 110, 0}, {0, 120, 0}, {0, 130, 0}, {0, 145, 0},
        {0, 160, 0}, {-5, 140, 0}, {-18, 140, 0}, {-45, 140, 0}, {-70, 140, 0}, {5, 140, 0},
        {18, 140, 0}, {45, 140, 0}, {70, 140, 0},
    };
    memcpy(p, xyz, sizeof xyz);
}

static nn_eval_params params(void)
{
    nn_eval_opts o = nn_eval_defaults();
    return o.p;
}

static void ones(float *s)
{
    for (int q = 0; q < D3; q++) s[q] = 1.0f;
}

static void test_baselines_1d(void)
{
    enum { C = 3, G = 4, T = 2 * C + G };
    float w[T], z[G];
    /* A straight line 2 + 3 t: linear, Hermite, inertialization and dead
     * blending are exact. */
    for (int t = 0; t < T; t++) w[t] = 2.0f + 3.0f * (float)t;
    nn_fill_linear(w, C, G, 1, z);
    for (int i = 0; i < G; i++) CHECK_NEAR(z[i], w[C + i], 1e-5);
    nn_fill_hermite(w, C, G, 1, z);
    for (int i = 0; i < G; i++) CHECK_NEAR(z[i], w[C + i], 1e-4);
    nn_fill_inertialize(w, C, G, 1, 3.0, z);
    for (int i = 0; i < G; i++) CHECK_NEAR(z[i], w[C + i], 1e-4);
    nn_fill_dead_blend(w, C, G, 1, z);
    for (int i = 0; i < G; i++) CHECK_NEAR(z[i], w[C + i], 1e-4);
    nn_fill_inertialize_quintic(w, C, G, 1, 0.0, z);
    for (int i = 0; i < G; i++) CHECK_NEAR(z[i], w[C + i], 1e-4);
    /* Zero velocity holds the last context frame. */
    nn_fill_zero_velocity(w, C, G, 1, z);
    for (int i = 0; i < G; i++) CHECK_NEAR(z[i], w[C - 1], 0);

    /* A parabola t^2.  The tangents are one-frame differences of the
     * context (backward at x1, forward at x2), 2 t0 - 1 and 2 t1 + 1, so the
     * cubic is off by exactly -(t - t0)(t1 - t) / (t1 - t0) (worked out
     * from the Hermite basis: D (s^2 - s) with t - t0 = s D). */
    for (int t = 0; t < T; t++) w[t] = (float)(t * t);
    nn_fill_hermite(w, C, G, 1, z);
    double t0 = C - 1, t1 = C + G;
    for (int i = 0; i < G; i++) {
        double t = C + i;
        CHECK_NEAR(z[i], t * t - (t - t0) * (t1 - t) / (t1 - t0), 1e-4);
    }
    /* Linear on the parabola: the chord. */
    nn_fill_linear(w, C, G, 1, z);
    for (int i = 0; i < G; i++) {
        double t = C + i;
        CHECK_NEAR(z[i], t0 * t0 + (t - t0) * (t1 + t0), 1e-4);
    }

    /* A step 0 -> 1 between the contexts. */
    for (int t = 0; t < T; t++) w[t] = t < C + G ? 0.0f : 1.0f;
    for (int t = C; t < C + G; t++) w[t] = 0.5f; /* the (unused) truth */
    nn_fill_zero_velocity(w, C, G, 1, z);
    for (int i = 0; i < G; i++) CHECK_NEAR(z[i], 0.0, 0);
    nn_fill_linear(w, C, G, 1, z);
    for (int i = 0; i < G; i++) CHECK_NEAR(z[i], (i + 1) / 5.0, 1e-6);
    /* Inertialization of the step, half-life 3 frames: target 1, offset
     * -1 at rest, so z(k) = 1 - exp(-y k) (1 + y k), y = 2 ln 2 / 3. */
    nn_fill_inertialize(w, C, G, 1, 3.0, z);
    double y = 2.0 * log(2.0) / 3.0;
    for (int k = 1; k <= G; k++) CHECK_NEAR(z[k - 1], 1.0 - exp(-y * k) * (1.0 + y * k), 1e-5);
    /* Bollo's quintic on the step, blended over the whole gap (T = 5
     * steps to x2): offset -1 at rest, a0 = max(0, -20 / T^2) = 0, so
     * x(t) = -(1 - 10 u^3 + 15 u^4 - 6 u^5), u = t / T, and z is the
     * smootherstep from 0 to 1. */
    nn_fill_inertialize_quintic(w, C, G, 1, 0.0, z);
    for (int k = 1; k <= G; k++) {
        double u = k / 5.0;
        CHECK_NEAR(z[k - 1], u * u * u * (10 - 15 * u + 6 * u * u), 1e-6);
    }
    /* ... and over 2.5 frames: done after step 2, then the target. */
    nn_fill_inertialize_quintic(w, C, G, 1, 2.5, z);
    for (int k = 1; k <= G; k++) {
        double u = k / 2.5, want = u < 1 ? u * u * u * (10 - 15 * u + 6 * u * u) : 1.0;
        CHECK_NEAR(z[k - 1], want, 1e-6);
    }
    /* Dead blending of the step: smoothstep from 0 to 1. */
    nn_fill_dead_blend(w, C, G, 1, z);
    for (int k = 1; k <= G; k++) {
        double s = k / 5.0;
        CHECK_NEAR(z[k - 1], s * s * (3 - 2 * s), 1e-6);
    }

    /* The quintic with a moving source: x1 moving at 1 per frame and
     * ending on 0, a target at rest at 0, so offset x0 = 0 and rate v0 =
     * 1 over T = 5: a0 = max(0, -8 v0 / T) = 0, C = -12 v0 T / (2 T^3) =
     * -0.24, B = 16 v0 T / (2 T^4) = 0.064, A = -6 v0 T / (2 T^5) =
     * -0.0048, so x(t) = t - 0.24 t^3 + 0.064 t^4 - 0.0048 t^5 = t (1 -
     * u)^3 (1 + 3 u): 0.8192, 0.9504, 0.5376, 0.1088 at t = 1 .. 4. */
    for (int t = 0; t < T; t++) w[t] = t < C ? (float)(t - (C - 1)) : 0.0f;
    nn_fill_inertialize_quintic(w, C, G, 1, 0.0, z);
    static const double moving[G] = {0.8192, 0.9504, 0.5376, 0.1088};
    for (int i = 0; i < G; i++) CHECK_NEAR(z[i], moving[i], 1e-5);

    /* An offset of 1 closing at 1 per frame (x1 ... 3, 2, 1; target at
     * rest at 0) over a 9-frame gap: the whole gap would be T = 10, but
     * -5 x0 / v0 = 5 is shorter, so T = 5; a0 = (40 - 20) / 25 = 0.8,
     * C = -(60 - 60 + 20) / 250 = -0.08, B = (60 - 80 + 30) / 1250 =
     * 0.008, A = -(20 - 30 + 12) / 6250 = -0.00032: x(t) = (1 - t / 5)^5,
     * no overshoot, and 0 from step 5 on. */
    {
        enum { G9 = 9, T9 = 2 * C + G9 };
        float w9[T9], z9[G9];
        for (int t = 0; t < T9; t++) w9[t] = t < C ? (float)(C - t) : 0.0f;
        nn_fill_inertialize_quintic(w9, C, G9, 1, 0.0, z9);
        for (int k = 1; k <= G9; k++) {
            double want = k < 5 ? pow(1.0 - k / 5.0, 5.0) : 0.0;
            CHECK_NEAR(z9[k - 1], want, 1e-6);
            CHECK(z9[k - 1] >= 0.0f);
        }
    }
}

/* A window of T frames: the standing pose translated by (vx t, 0, vz t)
 * and the right hand raised by a t^3 cm. */
static void walk(float *w, int T, float vx, float vz, float a)
{
    for (int t = 0; t < T; t++) {
        float *p = w + (size_t)t * D3;
        stand(p);
        for (int j = 0; j < PNB_MODEL_NJOINTS; j++) {
            p[3 * j] += vx * (float)t;
            p[3 * j + 2] += vz * (float)t;
        }
        p[3 * PNB_MJ_RIGHT_HAND + 1] += a * (float)(t * t * t);
    }
}

static void test_metrics(void)
{
    enum { C = 10, G = 15, T = 2 * C + G };
    static float truth[T * D3], pred[T * D3];
    float sd[D3];
    ones(sd);
    nn_eval_params p = params();
    nn_eval_metrics m;

    /* Truth against itself scores 0 on every error metric; its bones are
     * rigid and its motion here is at constant velocity: no jerk. */
    walk(truth, T, 0.5f, 0.3f, 0.0f);
    nn_eval_window(truth, truth, C, G, sd, 8.0, &p, &m);
    CHECK_NEAR(m.mpjpe_cm, 0, 0);
    CHECK_NEAR(m.l2p, 0, 0);
    CHECK_NEAR(m.join_cm, 0, 0);
    CHECK_NEAR(m.bone_cm, 0, 1e-4);
    CHECK_NEAR(m.jerk, 0, 1e-2);
    CHECK_NEAR(m.root_cm, 0, 0);
    CHECK_NEAR(m.pose_cm, 0, 0);
    /* Moving at 0.58 cm/frame = 17.5 cm/s, under 30: the feet are "in
     * contact" and travel 0.58 cm per step, gap + 1 steps, both feet. */
    CHECK_NEAR(m.skate_cm, 2 * (G + 1) * sqrt(0.25 + 0.09), 1e-3);

    /* A planted foot (no translation): skating 0, even for a prediction
     * that moves the hands. */
    walk(truth, T, 0, 0, 0);
    memcpy(pred, truth, sizeof pred);
    for (int t = C; t < C + G; t++) pred[(size_t)t * D3 + 3 * PNB_MJ_LEFT_HAND] += 3.0f;
    nn_eval_window(truth, pred, C, G, sd, 8.0, &p, &m);
    CHECK_NEAR(m.skate_cm, 0, 0);
    CHECK_NEAR(m.mpjpe_cm, 3.0 / 21.0, 1e-5);
    CHECK_NEAR(m.l2p, 3.0, 1e-5);
    CHECK(m.bone_cm == 0.0); /* the hand moves as a block over the gap */
    /* The hand's error is the body's, not the root's. */
    CHECK_NEAR(m.root_cm, 0, 0);
    CHECK_NEAR(m.pose_cm, 3.0 / 21.0, 1e-5);
    /* The whole body moved (3, 0, 4) cm: all of it is the root's, and
     * the MPJPE is the root's error exactly. */
    memcpy(pred, truth, sizeof pred);
    for (int t = C; t < C + G; t++)
        for (int j = 0; j < PNB_MODEL_NJOINTS; j++) {
            pred[(size_t)t * D3 + 3 * j] += 3.0f;
            pred[(size_t)t * D3 + 3 * j + 2] += 4.0f;
        }
    nn_eval_window(truth, pred, C, G, sd, 8.0, &p, &m);
    CHECK_NEAR(m.root_cm, 5.0, 1e-5);
    CHECK_NEAR(m.pose_cm, 0, 1e-5);
    CHECK_NEAR(m.mpjpe_cm, 5.0, 1e-5);
    memcpy(pred, truth, sizeof pred);
    for (int t = C; t < C + G; t++) pred[(size_t)t * D3 + 3 * PNB_MJ_LEFT_HAND] += 3.0f;
    /* ... but a predicted foot that slides 1 cm per frame skates G cm. */
    for (int t = C; t <= C + G + C - 1; t++)
        pred[(size_t)t * D3 + 3 * PNB_MJ_RIGHT_FOOT] += (float)(t - C + 1);
    nn_eval_window(truth, pred, C, G, sd, 8.0, &p, &m);
    CHECK_NEAR(m.skate_cm, G + 1, 1e-4);
    /* A foot lifted above the contact height does not count. */
    nn_eval_window(truth, pred, C, G, sd, 0.0, &p, &m);
    CHECK_NEAR(m.skate_cm, 0, 0);

    /* Jerk of a t^3 cm hand: third difference 6 cm/frame^3 on one joint of
     * 21 -> 6 / 21 * 30^3 / 100 m/s^3. */
    walk(truth, T, 0, 0, 0.01f);
    nn_eval_window(truth, truth, C, G, sd, 8.0, &p, &m);
    CHECK_NEAR(m.jerk, 0.06 / 21.0 * 27000.0 / 100.0, 1e-3);

    /* MPJPE does not change when both windows are re-rooted alike. */
    walk(truth, T, 0.7f, -0.2f, 0.002f);
    memcpy(pred, truth, sizeof pred);
    nn_fill_linear(truth, C, G, D3, pred + (size_t)C * D3);
    nn_eval_window(truth, pred, C, G, sd, 8.0, &p, &m);
    double before = m.mpjpe_cm;
    CHECK(before > 0.01);
    pnb_err err = {0};
    CHECK_INT(pnb_reroot(truth, T, C - 1, 12.0, -40.0, 1.1, &err), 0);
    CHECK_INT(pnb_reroot(pred, T, C - 1, 12.0, -40.0, 1.1, &err), 0);
    nn_eval_window(truth, pred, C, G, sd, 8.0, &p, &m);
    CHECK_NEAR(m.mpjpe_cm, before, 1e-3);
    /* The hip moves in a straight line, which linear fills exactly: the
     * error is the cubic hand's, the body's share. */
    CHECK_NEAR(m.root_cm, 0, 1e-3);
    CHECK_NEAR(m.pose_cm, m.mpjpe_cm, 1e-3);
    /* Holding the last frame misses the hip too; the MPJPE is bounded by
     * its two shares. */
    memcpy(pred, truth, sizeof pred);
    nn_fill_zero_velocity(truth, C, G, D3, pred + (size_t)C * D3);
    nn_eval_window(truth, pred, C, G, sd, 8.0, &p, &m);
    CHECK(m.root_cm > 1.0 && m.pose_cm > 0.01);
    CHECK(m.mpjpe_cm <= m.root_cm + m.pose_cm + 1e-9);

    /* Join discontinuity: zero velocity on a body moving 0.5 cm/frame
     * loses 0.5 cm/frame at the start and jumps (G + 1) 0.5 cm into x2 at
     * the end, where the truth moves on at 0.5: the mean of 0.5 and
     * 8 - 0.5. */
    walk(truth, T, 0.5f, 0, 0);
    memcpy(pred, truth, sizeof pred);
    nn_fill_zero_velocity(truth, C, G, D3, pred + (size_t)C * D3);
    nn_eval_window(truth, pred, C, G, sd, 8.0, &p, &m);
    CHECK_NEAR(m.join_cm, (0.5 + ((G + 1) * 0.5 - 0.5)) / 2.0, 1e-4);
}

/* The whole run on the shared clips: timed, the truth row zero, and the
 * issue's acceptance of the connector. */
static void test_shared(void)
{
    const char *shared = check_shared_data();
    if (!shared) return;
    const char *src = getenv("PNB_SOURCE_DIR");
    char dir[4096], map_path[4096], model[4096];
    snprintf(dir, sizeof dir, "%s/bandai-namco-1/data", shared);
    snprintf(map_path, sizeof map_path, "%s/model/maps/bandai-namco.json",
             src && *src ? src : ".");
    snprintf(model, sizeof model, "%s/model/default.pnm", src && *src ? src : ".");
    pnb_err err = {0};
    pnb_jointmap map;
    char **files = NULL;
    int n = 0;
    const char *paths[1] = {dir};
    double t0 = nn_now_s();
    if (pnb_jointmap_load(map_path, &map, &err) < 0 || nn_data_list(paths, 1, &files, &n, &err) < 0) {
        CHECK_MSG(0, "%s", err.msg);
        return;
    }
    nn_runtime *rt = NULL;
    nn_eval_clip *clips = NULL;
    int nc = 0;
    nn_eval_result *res = calloc(1, sizeof *res);
    int ok = nn_runtime_load(&rt, model, &err) == 0
             && nn_eval_load_clips((const char *const *)files, n, &map, 30.0, 0, &clips, &nc,
                                   &err) == 0;
    CHECK_MSG(ok, "%s", err.msg);
    if (ok && res) {
        nn_eval_opts o = nn_eval_defaults();
        o.p.feet[0] = map.feet[0];
        o.p.feet[1] = map.feet[1];
        CHECK_INT(nn_eval_run(rt, clips, n, &o, res, &err), 0);
        double dt = nn_now_s() - t0;
        printf("eval on %d clips (%d evaluated): %.2f s\n", n, res->n_eval_clips, dt);
        CHECK_MSG(dt < 60.0, "eval took %.1f s", dt);
        CHECK_INT(res->n_eval_clips, 34);
        for (int g = 0; g < o.n_gaps; g++) {
            CHECK(res->windows[g] > 50);
            CHECK_NEAR(res->m[g][NN_EVAL_TRUTH].mpjpe_cm, 0, 0);
            CHECK_NEAR(res->m[g][NN_EVAL_TRUTH].l2p, 0, 0);
            CHECK_NEAR(res->m[g][NN_EVAL_TRUTH].join_cm, 0, 0);
            /* The gap is filled: every method is off the truth but bounded. */
            for (int m = 0; m < NN_EVAL_TRUTH; m++)
                CHECK(res->m[g][m].mpjpe_cm > 0.0 && res->m[g][m].mpjpe_cm < 100.0);
            /* The acceptance at gaps 15 and 30 with the shipped
             * model and the runtime's default smoothing: MPJPE and L2P
             * below every baseline's, foot skating and jerk no worse
             * than linear interpolation's. */
            if (o.gaps[g] != 15 && o.gaps[g] != 30) continue;
            const nn_eval_metrics *c = &res->m[g][NN_EVAL_CONNECTOR];
            const nn_eval_metrics *lin = &res->m[g][NN_EVAL_LINEAR];
            for (int m = 0; m < NN_EVAL_CONNECTOR; m++) {
                const nn_eval_metrics *b = &res->m[g][m];
                CHECK_MSG(c->mpjpe_cm < b->mpjpe_cm, "gap %d: connector MPJPE %.3f vs %s %.3f",
                          o.gaps[g], c->mpjpe_cm, nn_eval_method_name(m), b->mpjpe_cm);
                CHECK_MSG(c->l2p < b->l2p, "gap %d: connector L2P %.3f vs %s %.3f", o.gaps[g],
                          c->l2p, nn_eval_method_name(m), b->l2p);
            }
            CHECK_MSG(c->skate_cm <= lin->skate_cm, "gap %d: connector skate %.2f vs linear %.2f",
                      o.gaps[g], c->skate_cm, lin->skate_cm);
            CHECK_MSG(c->jerk <= lin->jerk, "gap %d: connector jerk %.1f vs linear %.1f",
                      o.gaps[g], c->jerk, lin->jerk);
            printf("gap %d: connector MPJPE %.2f L2P %.3f skate %.2f jerk %.1f; linear %.2f "
                   "%.3f %.2f %.1f\n", o.gaps[g], c->mpjpe_cm, c->l2p, c->skate_cm, c->jerk,
                   lin->mpjpe_cm, lin->l2p, lin->skate_cm, lin->jerk);
        }
        nn_eval_result_free(res);
    }
    free(res);
    nn_eval_clips_free(clips, n);
    nn_runtime_free(rt);
    nn_data_list_free(files, n);
}

int main(void)
{
    /* One OpenBLAS thread, as pnbridge eval, run and connect set it: with
     * more, a loaded machine parks the threads between the small products
     * (88 s for this test's eval with two trainings running, 3.7 s with
     * one thread). */
    nn_set_threads(1);
    test_baselines_1d();
    test_metrics();
    test_shared();
    return check_summary("test_eval");
}
