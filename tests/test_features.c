/* Features: hand-made motions with known features, invariance to a global
 * yaw and translation, re-rooting, and the positions -> features ->
 * positions round trip on synthetic and real (Bandai-Namco) motion. */
#include <dirent.h>
#include <time.h>

#include "src/bvh/bvh.h"
#include "src/bvh/features.h"
#include "src/bvh/jointmap.h"
#include "src/bvh/skeleton.h"
#include "tests/support/check.h"

#define NJ PNB_MODEL_NJOINTS
#define PI 3.14159265358979323846

static double rest[NJ][3]; /* PN rest pose, hips at (0, 95, 0), cm */

/* The rest pose from the PN built-in's offsets, summed without pnb_fk. */
static void build_rest(void)
{
    pnb_skeleton s;
    pnb_err err = {0};
    double g[59][3];
    if (pnb_skeleton_builtin(&s, PNB_SKEL_PN, PNB_LAYOUT_NODISP, &err) != 0) {
        CHECK_MSG(0, "builtin: %s", err.msg);
        return;
    }
    for (int i = 0; i < s.njoints; i++)
        for (int c = 0; c < 3; c++)
            g[i][c] = s.joints[i].offset[c] + (s.joints[i].parent < 0 ? 0 : g[s.joints[i].parent][c]);
    for (int j = 0; j < NJ; j++) {
        int i = pnb_skeleton_find(&s, pnb_model_joint_name(j));
        for (int c = 0; c < 3; c++) rest[j][c] = g[i][c];
    }
    pnb_skeleton_free(&s);
}

/* Rotation about +Y by a: +Z turns towards +X. */
static void roty(double a, const double v[3], double out[3])
{
    double c = cos(a), s = sin(a);
    double x = v[0], z = v[2];
    out[0] = c * x + s * z;
    out[1] = v[1];
    out[2] = -s * x + c * z;
}

/* One frame: the rest pose about its hip, each joint offset by wiggle
 * (21, 3) or not, turned by theta and put at hip. */
static void pose(double theta, const double hip[3], const double (*wiggle)[3], float *out)
{
    for (int j = 0; j < NJ; j++) {
        double r[3], w[3];
        for (int c = 0; c < 3; c++) r[c] = rest[j][c] - rest[0][c] + (wiggle && j ? wiggle[j][c] : 0);
        roty(theta, r, w);
        for (int c = 0; c < 3; c++) out[3 * j + c] = (float)(hip[c] + w[c]);
    }
}

/* A lively motion: a weaving path, a bobbing hip, a heading that turns by
 * `spin` per frame on top of a sway, and every joint moving. */
static void lively(float *pos, int T, double spin)
{
    for (int t = 0; t < T; t++) {
        double hip[3] = {40 * sin(0.02 * t), 95 + 3 * sin(0.3 * t), 2.0 * t};
        double w[NJ][3];
        for (int j = 0; j < NJ; j++) {
            double a = 5 * sin(0.1 * t + j);
            w[j][0] = a;
            w[j][1] = 0.5 * a;
            w[j][2] = 0.3 * a * cos(0.07 * t);
        }
        pose(0.5 * sin(0.05 * t) + spin * t, hip, (const double(*)[3])w, pos + (size_t)t * NJ * 3);
    }
}

static void test_basics(void)
{
    CHECK_NEAR(pnb_wrap_angle(PI), PI, 1e-12);
    CHECK_NEAR(pnb_wrap_angle(-PI), PI, 1e-12);
    CHECK_NEAR(pnb_wrap_angle(3 * PI), PI, 1e-12);
    CHECK_NEAR(pnb_wrap_angle(-0.5), -0.5, 1e-15);
    CHECK_NEAR(pnb_wrap_angle(7.0), 7.0 - 2 * PI, 1e-12);
    CHECK_NEAR(pnb_wrap_angle(-7.0), -7.0 + 2 * PI, 1e-12);

    float p[NJ * 3];
    double hip[3] = {0, 95, 0};
    pose(0, hip, NULL, p);
    CHECK_NEAR(pnb_leg_length(p), 85.0, 1e-4);
    CHECK_NEAR(pnb_heading(p, 9), 0.0, 1e-9);
    double angles[] = {0.3, -1.2, 2.5, -3.1, 3.1415, PI / 2};
    for (size_t i = 0; i < PNB_ARRAY_LEN(angles); i++) {
        pose(angles[i], hip, NULL, p);
        CHECK_NEAR(pnb_heading(p, 9), angles[i], 1e-6);
        CHECK_NEAR(pnb_leg_length(p), 85.0, 1e-4);
    }
    /* Shoulders turned by 0.4 against the hips: the heading is halfway,
     * because both lines count as unit vectors. */
    pose(0, hip, NULL, p);
    for (int j = PNB_MJ_SPINE; j < NJ; j++) {
        double r[3] = {(double)p[3 * j] - hip[0], (double)p[3 * j + 1] - hip[1],
                       (double)p[3 * j + 2] - hip[2]}, w[3];
        roty(0.4, r, w);
        for (int c = 0; c < 3; c++) p[3 * j + c] = (float)(hip[c] + w[c]);
    }
    CHECK_NEAR(pnb_heading(p, 9), 0.2, 1e-6);
    /* Degenerate: every joint at one point. */
    for (int i = 0; i < NJ * 3; i++) p[i] = 1.0f;
    CHECK_NEAR(pnb_heading(p, 9), 9.0, 0);
    CHECK_NEAR(pnb_leg_length(p), 0.0, 0);

    /* Bent knees do not change the leg length: it is bone lengths. */
    pnb_skeleton s;
    pnb_err err = {0};
    CHECK_INT(pnb_skeleton_builtin(&s, PNB_SKEL_PN, PNB_LAYOUT_NODISP, &err), 0);
    float frame[180] = {0};
    frame[1] = 95.0f;
    int rl = pnb_skeleton_find(&s, "RightLeg"), ll = pnb_skeleton_find(&s, "LeftLeg");
    frame[s.joints[rl].ch_start + 1] = 60.0f; /* YXZ: the second is X */
    frame[s.joints[ll].ch_start + 1] = 25.0f;
    pnb_vec3 g[59];
    pnb_quat q[59];
    pnb_fk(&s, frame, g, q);
    for (int j = 0; j < NJ; j++) {
        int i = pnb_skeleton_find(&s, pnb_model_joint_name(j));
        p[3 * j] = (float)g[i].x;
        p[3 * j + 1] = (float)g[i].y;
        p[3 * j + 2] = (float)g[i].z;
    }
    CHECK_NEAR(pnb_leg_length(p), 85.0, 1e-4);
    pnb_skeleton_free(&s);

    float f[PNB_FEATURES];
    CHECK_INT(pnb_features_from_positions(p, 1, 0.0, f, &err), -1);
    CHECK(strstr(err.msg, "leg length") != NULL);
    CHECK_INT(pnb_features_from_positions(p, -1, 85.0, f, &err), -1);
    CHECK_INT(pnb_features_from_positions(p, 0, 85.0, f, &err), 0);
    /* One frame: no motion, joints only. */
    CHECK_INT(pnb_features_from_positions(p, 1, 85.0, f, &err), 0);
    CHECK_NEAR(f[0], 0, 0);
    CHECK_NEAR(f[3], 0, 0);
    CHECK_INT(PNB_FEAT_SLOT(1, 0), 4);
    CHECK_INT(PNB_FEAT_SLOT(20, 2), 63);
}

static void test_straight_walk(void)
{
    enum { T = 50 };
    static float pos[T * NJ * 3], feat[T * PNB_FEATURES];
    pnb_err err = {0};
    double theta = 0.7, fwd = 3.0, left = 0.5; /* cm per frame */
    for (int t = 0; t < T; t++) {
        /* Left of a performer facing theta is Ry(theta) (+X). */
        double hip[3] = {10 + t * (fwd * sin(theta) + left * cos(theta)), 95,
                         -20 + t * (fwd * cos(theta) - left * sin(theta))};
        pose(theta, hip, NULL, pos + t * NJ * 3);
    }
    CHECK_INT(pnb_features_from_positions(pos, T, 85.0, feat, &err), 0);
    for (int t = 0; t < T; t++) {
        const float *f = feat + t * PNB_FEATURES;
        CHECK_NEAR(f[0], left / 85.0, 1e-6);
        CHECK_NEAR(f[1], 0, 1e-6);
        CHECK_NEAR(f[2], fwd / 85.0, 1e-6);
        CHECK_NEAR(f[3], 0, 1e-6);
        for (int j = 1; j < NJ; j++)
            for (int c = 0; c < 3; c++)
                CHECK_NEAR(f[PNB_FEAT_SLOT(j, c)], (rest[j][c] - rest[0][c]) / 85.0, 1e-6);
    }
}

static void check_turn(double theta0, double omega)
{
    enum { T = 100 };
    static float pos[T * NJ * 3], feat[T * PNB_FEATURES];
    pnb_err err = {0};
    double hip[3] = {30, 90, -40};
    for (int t = 0; t < T; t++) pose(theta0 + omega * t, hip, NULL, pos + t * NJ * 3);
    CHECK_INT(pnb_features_from_positions(pos, T, 85.0, feat, &err), 0);
    int bad = 0;
    for (int t = 0; t < T; t++) {
        const float *f = feat + t * PNB_FEATURES;
        bad += fabs((double)f[3] - omega) > 1e-5;
        bad += fabs((double)f[0]) + fabs((double)f[1]) + fabs((double)f[2]) > 1e-6;
        for (int j = 1; j < NJ; j++)
            for (int c = 0; c < 3; c++)
                bad += fabs((double)f[PNB_FEAT_SLOT(j, c)] - (rest[j][c] - rest[0][c]) / 85.0) > 1e-5;
    }
    CHECK_MSG(bad == 0, "turn from %g at %g rad/frame: %d features off (frame 1 yaw %.9g)",
              theta0, omega, bad, (double)feat[PNB_FEATURES + 3]);
}

/* Max distance in cm between two (T, 21, 3) sequences. */
static double max_err(const float *a, const float *b, int T)
{
    double m = 0;
    for (size_t i = 0; i < (size_t)T * NJ; i++) {
        double dx = (double)a[3 * i] - (double)b[3 * i];
        double dy = (double)a[3 * i + 1] - (double)b[3 * i + 1];
        double dz = (double)a[3 * i + 2] - (double)b[3 * i + 2];
        double d = sqrt(dx * dx + dy * dy + dz * dz);
        if (d > m) m = d;
    }
    return m;
}

/* Inverse from frame 0's hip and heading; returns the max error in cm. */
static double round_trip(const float *pos, int T, double leg)
{
    float *feat = malloc((size_t)T * PNB_FEATURES * sizeof *feat);
    float *back = malloc((size_t)T * NJ * 3 * sizeof *back);
    pnb_err err = {0};
    double e = 1e30;
    double hip[3] = {(double)pos[0], (double)pos[1], (double)pos[2]};
    if (feat && back && pnb_features_from_positions(pos, T, leg, feat, &err) == 0 &&
        pnb_features_to_positions(feat, T, leg, hip, pnb_heading(pos, 0), back, &err) == 0)
        e = max_err(pos, back, T);
    free(feat);
    free(back);
    return e;
}

static void test_invariance_and_round_trip(void)
{
    enum { T = 300 };
    static float pos[T * NJ * 3], moved[T * NJ * 3];
    static float fa[T * PNB_FEATURES], fb[T * PNB_FEATURES];
    pnb_err err = {0};
    lively(pos, T, 0.01);
    /* The whole motion turned about Y by 2.1 rad and moved. */
    for (int i = 0; i < T * NJ; i++) {
        double v[3] = {(double)pos[3 * i], (double)pos[3 * i + 1], (double)pos[3 * i + 2]}, w[3];
        roty(2.1, v, w);
        moved[3 * i] = (float)(w[0] + 100);
        moved[3 * i + 1] = (float)(w[1] - 7);
        moved[3 * i + 2] = (float)(w[2] - 300);
    }
    CHECK_INT(pnb_features_from_positions(pos, T, 85.0, fa, &err), 0);
    CHECK_INT(pnb_features_from_positions(moved, T, 85.0, fb, &err), 0);
    double worst = 0;
    int worst_slot = -1;
    for (int i = 0; i < T * PNB_FEATURES; i++)
        {
        double dv = fabs((double)fa[i] - (double)fb[i]);
        if (dv > worst) worst = dv, worst_slot = i % PNB_FEATURES;
    }
    CHECK_MSG(worst < 1e-5, "features not invariant: slot %d off by %g", worst_slot, worst);
    /* The motion really moves: yaw rate and velocity are not trivially 0. */
    CHECK(fabs((double)fa[10 * PNB_FEATURES + 3]) > 1e-3);
    CHECK(fabs((double)fa[10 * PNB_FEATURES + 2]) > 1e-3);

    double e = round_trip(pos, T, 85.0);
    printf("synthetic round trip, %d frames: max error %.3g cm\n", T, e);
    CHECK(e < 0.01);
    /* A long take that spins through many turns (90 rad in 3000 frames). */
    enum { T2 = 3000 };
    float *longp = malloc((size_t)T2 * NJ * 3 * sizeof *longp);
    lively(longp, T2, 0.03);
    e = round_trip(longp, T2, 85.0);
    printf("synthetic round trip, %d frames spinning: max error %.3g cm\n", T2, e);
    CHECK(e < 0.01);
    /* The inverse from a wrong start heading does not match: the test can
     * fail. */
    float *feat = malloc((size_t)T2 * PNB_FEATURES * sizeof *feat);
    float *back = malloc((size_t)T2 * NJ * 3 * sizeof *back);
    double hip[3] = {(double)longp[0], (double)longp[1], (double)longp[2]};
    CHECK_INT(pnb_features_from_positions(longp, T2, 85.0, feat, &err), 0);
    CHECK_INT(pnb_features_to_positions(feat, T2, 85.0, hip, pnb_heading(longp, 0) + 0.01,
                                        back, &err), 0);
    CHECK(max_err(longp, back, T2) > 1.0);
    free(feat);
    free(back);
    free(longp);
}

static void test_reroot(void)
{
    enum { T = 300, F = 150 };
    static float pos[T * NJ * 3], orig[T * NJ * 3];
    static float fa[T * PNB_FEATURES], fb[T * PNB_FEATURES];
    pnb_err err = {0};
    lively(pos, T, 0.01);
    memcpy(orig, pos, sizeof pos);
    CHECK_INT(pnb_reroot(pos, T, F, 0, 0, 0, &err), 0);
    const float *p = pos + F * NJ * 3;
    CHECK_NEAR(p[0], 0, 1e-4);
    CHECK_NEAR(p[2], 0, 1e-4);
    CHECK_NEAR(pnb_heading(p, 9), 0, 1e-6);
    for (int i = 0; i < T * NJ; i++) CHECK_NEAR(pos[3 * i + 1], orig[3 * i + 1], 0);
    CHECK_INT(pnb_features_from_positions(orig, T, 85.0, fa, &err), 0);
    CHECK_INT(pnb_features_from_positions(pos, T, 85.0, fb, &err), 0);
    double worst = 0;
    for (int i = 0; i < T * PNB_FEATURES; i++)
        if (fabs((double)fa[i] - (double)fb[i]) > worst) worst = fabs((double)fa[i] - (double)fb[i]);
    CHECK_NEAR(worst, 0, 1e-5);
    CHECK_INT(pnb_reroot(pos, T, F, 10, -5, 1.2, &err), 0);
    CHECK_NEAR(p[0], 10, 1e-4);
    CHECK_NEAR(p[2], -5, 1e-4);
    CHECK_NEAR(pnb_heading(p, 9), 1.2, 1e-6);
    CHECK_INT(pnb_reroot(pos, T, T, 0, 0, 0, &err), -1);
    CHECK_INT(pnb_reroot(pos, T, -1, 0, 0, 0, &err), -1);
}

static int is_bvh(const char *n)
{
    size_t l = strlen(n);
    return l > 4 && strcmp(n + l - 4, ".bvh") == 0;
}

/* Every Bandai-Namco clip through FK and the map, then features and back. */
static void test_bandai_namco(void)
{
    const char *shared = check_shared_data();
    if (!shared) {
        printf("SKIP: Bandai-Namco round trip (shared data absent)\n");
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
    struct timespec t0, t1;
    clock_gettime(CLOCK_MONOTONIC, &t0);
    int clips = 0, frames = 0, failed = 0;
    double worst = 0, leg_spread = 0, walk_err = -1;
    char worst_name[256] = "";
    struct dirent *de;
    while ((de = readdir(d)) != NULL) {
        if (!is_bvh(de->d_name)) continue;
        snprintf(path, sizeof path, "%s/%s", dir, de->d_name);
        pnb_motion mo;
        pnb_jointmap m;
        pnb_err err = {0};
        if (pnb_bvh_read(path, &mo, NULL, &err) != 0) {
            CHECK_MSG(0, "%s", err.msg);
            failed++;
            continue;
        }
        if (pnb_jointmap_load_bound(mpath, &mo.skel, &m, &err) != 0) {
            CHECK_MSG(0, "%s", err.msg);
            pnb_motion_free(&mo);
            failed++;
            continue;
        }
        float *pos = malloc((size_t)mo.nframes * NJ * 3 * sizeof *pos);
        CHECK_INT(pnb_jointmap_apply_motion(&m, &mo, pos, &err), 0);
        double leg = pnb_leg_length(pos);
        /* Bones are rigid: every frame gives the same leg length. */
        for (int f = 0; f < mo.nframes; f++) {
            double s = fabs(pnb_leg_length(pos + (size_t)f * NJ * 3) - leg);
            if (s > leg_spread) leg_spread = s;
        }
        CHECK_NEAR(leg, 39.0811 + 40.9854, 0.05);
        double e = round_trip(pos, mo.nframes, leg);
        if (e > worst) {
            worst = e;
            snprintf(worst_name, sizeof worst_name, "%s", de->d_name);
        }
        if (strcmp(de->d_name, "dataset-1_walk_normal_001.bvh") == 0) {
            walk_err = e;
            /* A real walk along +Z: in the heading frame the hip moves
             * forward (+z) at about 800 cm / 195 frames, hardly sideways. */
            float *feat = malloc((size_t)mo.nframes * PNB_FEATURES * sizeof *feat);
            CHECK_INT(pnb_features_from_positions(pos, mo.nframes, leg, feat, &err), 0);
            double fwd = 0, side = 0;
            for (int f = 0; f < mo.nframes; f++) {
                fwd += (double)feat[f * PNB_FEATURES + 2] * leg;
                side += (double)feat[f * PNB_FEATURES + 0] * leg;
            }
            CHECK_NEAR(fwd / mo.nframes, 4.2, 0.5);
            CHECK_NEAR(side / mo.nframes, 0, 0.5);
            CHECK_NEAR(pnb_heading(pos, 9), 0, 0.3);
            free(feat);
        }
        clips++;
        frames += mo.nframes;
        free(pos);
        pnb_motion_free(&mo);
    }
    closedir(d);
    clock_gettime(CLOCK_MONOTONIC, &t1);
    double secs = (double)(t1.tv_sec - t0.tv_sec) + 1e-9 * (double)(t1.tv_nsec - t0.tv_nsec);
    printf("Bandai-Namco: %d clips, %d frames, %.2f s; round trip max error %.3g cm (%s); "
           "walk_normal_001 %.3g cm; leg length spread %.3g cm\n",
           clips, frames, secs, worst, worst_name, walk_err, leg_spread);
    CHECK(clips >= 1);
    CHECK_INT(failed, 0);
    CHECK(worst < 0.01);
    CHECK(walk_err >= 0 && walk_err < 0.01);
    CHECK(leg_spread < 0.01);
}

int main(void)
{
    build_rest();
    test_basics();
    test_straight_walk();
    check_turn(0.0, 0.1);
    check_turn(3.0, 0.1);   /* crosses +pi: the rate stays 0.1, not 0.1 - 2 pi */
    check_turn(-3.0, -0.9); /* fast and backwards, across -pi */
    check_turn(1.0, 0.0);
    test_invariance_and_round_trip();
    test_reroot();
    test_bandai_namco();
    return check_summary("test_features");
}
