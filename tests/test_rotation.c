/* Rotations: Euler round trips in all six orders (also at gimbal lock),
 * Euler matrices against an independent product of axis matrices, quaternion
 * and matrix agreement, slerp, between, swing-twist. */
#include "src/base/common.h"
#include "src/bvh/rotation.h"

#include "tests/support/check.h"

#include <stdint.h>

static const double PI = 3.14159265358979323846;

/* xorshift64*, fixed seed: the same samples on every run. */
static uint64_t rng_state = 0x9E3779B97F4A7C15ull;

static double rnd(void)
{
    rng_state ^= rng_state >> 12;
    rng_state ^= rng_state << 25;
    rng_state ^= rng_state >> 27;
    return (double)((rng_state * 0x2545F4914F6CDD1Dull) >> 11) / 9007199254740992.0;
}

static double rnd_range(double lo, double hi) { return lo + (hi - lo) * rnd(); }

static pnb_vec3 rnd_vec(double scale)
{
    return (pnb_vec3){rnd_range(-scale, scale), rnd_range(-scale, scale),
                      rnd_range(-scale, scale)};
}

static pnb_quat rnd_quat(void)
{
    pnb_quat q;
    double n;
    do {
        q = (pnb_quat){rnd_range(-1, 1), rnd_range(-1, 1), rnd_range(-1, 1), rnd_range(-1, 1)};
        n = sqrt(q.w * q.w + q.x * q.x + q.y * q.y + q.z * q.z);
    } while (n < 0.1 || n > 1.0);
    return (pnb_quat){q.w / n, q.x / n, q.y / n, q.z / n};
}

/* Componentwise distance between two rotations, q and -q being equal. */
static double rot_dist(pnb_quat a, pnb_quat b)
{
    double dp = 0, dm = 0;
    double av[4] = {a.w, a.x, a.y, a.z}, bv[4] = {b.w, b.x, b.y, b.z};
    for (int i = 0; i < 4; i++) {
        dp = fmax(dp, fabs(av[i] - bv[i]));
        dm = fmax(dm, fabs(av[i] + bv[i]));
    }
    return fmin(dp, dm);
}

static double quat_exact_dist(pnb_quat a, pnb_quat b)
{
    return fmax(fmax(fabs(a.w - b.w), fabs(a.x - b.x)), fmax(fabs(a.y - b.y), fabs(a.z - b.z)));
}

static double mat_dist(const pnb_mat3 *a, const pnb_mat3 *b)
{
    double d = 0;
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++) d = fmax(d, fabs(a->m[i][j] - b->m[i][j]));
    return d;
}

static double vec_dist(pnb_vec3 a, pnb_vec3 b)
{
    return fmax(fmax(fabs(a.x - b.x), fabs(a.y - b.y)), fabs(a.z - b.z));
}

/* Angle wrapped to (-180, 180]. */
static double wrap180(double d)
{
    d = fmod(d, 360.0);
    if (d > 180.0) d -= 360.0;
    if (d <= -180.0) d += 360.0;
    return d;
}

/* ---- independent reference: elementary matrices written out ------------ */

typedef struct { double m[3][3]; } ref_mat;

static ref_mat ref_axis(char axis, double deg)
{
    double r = deg * PI / 180.0, c = cos(r), s = sin(r);
    ref_mat x = {{{1, 0, 0}, {0, c, -s}, {0, s, c}}};
    ref_mat y = {{{c, 0, s}, {0, 1, 0}, {-s, 0, c}}};
    ref_mat z = {{{c, -s, 0}, {s, c, 0}, {0, 0, 1}}};
    return axis == 'X' ? x : axis == 'Y' ? y : z;
}

static ref_mat ref_mul(ref_mat a, ref_mat b)
{
    ref_mat r;
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++) {
            r.m[i][j] = 0;
            for (int k = 0; k < 3; k++) r.m[i][j] += a.m[i][k] * b.m[k][j];
        }
    return r;
}

/* R = R_a R_b R_c, with the axes read from the order's name. */
static ref_mat ref_euler(const char *name, const double deg[3])
{
    ref_mat r = ref_axis(name[0], deg[0]);
    r = ref_mul(r, ref_axis(name[1], deg[1]));
    return ref_mul(r, ref_axis(name[2], deg[2]));
}

static double ref_dist(const pnb_mat3 *a, const ref_mat *b)
{
    double d = 0;
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++) d = fmax(d, fabs(a->m[i][j] - b->m[i][j]));
    return d;
}

/* ---- tests -------------------------------------------------------------- */

static void test_orders(void)
{
    const char *names[6] = {"XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX"};
    for (int o = 0; o < 6; o++) {
        CHECK_STR(pnb_euler_order_name((pnb_euler_order)o), names[o]);
        int a = names[o][0] - 'X', b = names[o][1] - 'X', c = names[o][2] - 'X';
        CHECK_INT(pnb_euler_axis((pnb_euler_order)o, 0), a);
        CHECK_INT(pnb_euler_axis((pnb_euler_order)o, 1), b);
        CHECK_INT(pnb_euler_axis((pnb_euler_order)o, 2), c);
        CHECK_INT(pnb_euler_order_from_axes(a, b, c), o);
    }
    CHECK_INT(pnb_euler_order_from_axes(0, 0, 1), -1);
    CHECK_INT(pnb_euler_order_from_axes(0, 1, 3), -1);
    CHECK_INT(pnb_euler_axis(PNB_XYZ, 3), -1);
    CHECK(pnb_euler_order_name((pnb_euler_order)7) != NULL);
}

/* Right-handedness and the order of application, pinned by hand. */
static void test_known_values(void)
{
    double rx[3] = {90, 0, 0};
    pnb_quat q = pnb_quat_from_euler(PNB_XYZ, rx);
    CHECK(vec_dist(pnb_quat_rotate(q, (pnb_vec3){0, 1, 0}), (pnb_vec3){0, 0, 1}) < 1e-15);
    /* YXZ with Y 90 then X 90: R = Ry(90) Rx(90); z -> Rx: -y -> Ry: -y. */
    double yx[3] = {90, 90, 0};
    q = pnb_quat_from_euler(PNB_YXZ, yx);
    CHECK(vec_dist(pnb_quat_rotate(q, (pnb_vec3){0, 0, 1}), (pnb_vec3){0, -1, 0}) < 1e-15);
    /* x -> Rx: x -> Ry(90): -z. */
    CHECK(vec_dist(pnb_quat_rotate(q, (pnb_vec3){1, 0, 0}), (pnb_vec3){0, 0, -1}) < 1e-15);
}

static void test_euler_matrix_reference(void)
{
    double worst = 0;
    for (int o = 0; o < 6; o++) {
        const char *name = pnb_euler_order_name((pnb_euler_order)o);
        for (int n = 0; n < 2000; n++) {
            double d[3] = {rnd_range(-360, 360), rnd_range(-360, 360), rnd_range(-360, 360)};
            pnb_mat3 m = pnb_mat3_from_euler((pnb_euler_order)o, d);
            ref_mat r = ref_euler(name, d);
            worst = fmax(worst, ref_dist(&m, &r));
        }
    }
    CHECK_MSG(worst < 1e-14, "mat3_from_euler vs axis product: worst %.3g", worst);
}

static void test_quat_matrix_consistency(void)
{
    double wq = 0, wv = 0, wm = 0, wmul = 0;
    int neg_w = 0;
    for (int o = 0; o < 6; o++) {
        for (int n = 0; n < 2000; n++) {
            double d[3] = {rnd_range(-180, 180), rnd_range(-180, 180), rnd_range(-180, 180)};
            pnb_quat q = pnb_quat_from_euler((pnb_euler_order)o, d);
            pnb_mat3 m = pnb_mat3_from_euler((pnb_euler_order)o, d);
            pnb_mat3 mq = pnb_mat3_from_quat(q);
            wm = fmax(wm, mat_dist(&m, &mq));
            pnb_vec3 v = rnd_vec(10);
            wv = fmax(wv, vec_dist(pnb_quat_rotate(q, v), pnb_mat3_apply(&m, v)));
            pnb_quat back = pnb_quat_from_mat3(&m);
            wq = fmax(wq, rot_dist(back, q));
            if (back.w < 0.0) neg_w++;
        }
    }
    CHECK_INT(neg_w, 0);
    CHECK_MSG(wm < 1e-14, "mat3_from_quat vs mat3_from_euler: worst %.3g", wm);
    CHECK_MSG(wv < 1e-13, "quat_rotate vs mat3_apply: worst %.3g", wv);
    CHECK_MSG(wq < 1e-14, "quat_from_mat3 vs quat_from_euler: worst %.3g", wq);

    /* Products agree: mat(a*b) = mat(a) mat(b). */
    for (int n = 0; n < 1000; n++) {
        pnb_quat a = rnd_quat(), b = rnd_quat();
        pnb_mat3 ma = pnb_mat3_from_quat(a), mb = pnb_mat3_from_quat(b);
        pnb_mat3 mab = pnb_mat3_mul(&ma, &mb), mq = pnb_mat3_from_quat(pnb_quat_mul(a, b));
        wmul = fmax(wmul, mat_dist(&mab, &mq));
    }
    CHECK_MSG(wmul < 1e-14, "mat(a*b) vs mat(a)mat(b): worst %.3g", wmul);

    /* Shepperd's four branches: near-180-degree turns about each axis and a
     * diagonal, where the trace branch alone would lose precision. */
    pnb_vec3 axes[4] = {{1, 0, 0}, {0, 1, 0}, {0, 0, 1}, {1, -1, 1}};
    for (int a = 0; a < 4; a++) {
        for (int k = 0; k < 5; k++) {
            double ang = PI - (k == 0 ? 0.0 : pow(10.0, -3.0 * k));
            pnb_quat q = pnb_quat_axis_angle(axes[a], ang);
            pnb_mat3 m = pnb_mat3_from_quat(q);
            pnb_quat back = pnb_quat_from_mat3(&m);
            CHECK_MSG(rot_dist(back, q) < 1e-15, "axis %d angle pi-%g: dist %.3g", a,
                      PI - ang, rot_dist(back, q));
            CHECK(back.w >= 0.0);
        }
    }
    pnb_mat3 id = pnb_mat3_identity();
    CHECK(rot_dist(pnb_quat_from_mat3(&id), pnb_quat_identity()) == 0.0);
}

static void test_euler_round_trip(void)
{
    double worst_q = 0, worst_m = 0, worst_ang = 0;
    int mid_out_of_range = 0;
    for (int o = 0; o < 6; o++) {
        pnb_euler_order ord = (pnb_euler_order)o;
        for (int n = 0; n < 5000; n++) {
            double d[3] = {rnd_range(-180, 180), rnd_range(-180, 180), rnd_range(-180, 180)};
            pnb_quat q = pnb_quat_from_euler(ord, d);
            double e[3];
            pnb_quat_to_euler(q, ord, e);
            if (!(e[1] >= -90.0 && e[1] <= 90.0)) mid_out_of_range++;
            worst_q = fmax(worst_q, rot_dist(q, pnb_quat_from_euler(ord, e)));

            pnb_mat3 m = pnb_mat3_from_euler(ord, d);
            pnb_mat3_to_euler(&m, ord, e);
            pnb_mat3 m2 = pnb_mat3_from_euler(ord, e);
            worst_m = fmax(worst_m, mat_dist(&m, &m2));

            /* Inside the canonical ranges the angles themselves come back. */
            double c[3] = {rnd_range(-179, 179), rnd_range(-89, 89), rnd_range(-179, 179)};
            pnb_quat_to_euler(pnb_quat_from_euler(ord, c), ord, e);
            for (int i = 0; i < 3; i++) worst_ang = fmax(worst_ang, fabs(e[i] - c[i]));
        }
    }
    CHECK_INT(mid_out_of_range, 0);
    CHECK_MSG(worst_q < 1e-9, "euler->quat->euler->quat: worst %.3g", worst_q);
    CHECK_MSG(worst_m < 1e-9, "euler->mat->euler->mat: worst %.3g", worst_m);
    CHECK_MSG(worst_ang < 1e-9, "canonical angles recovered: worst %.3g deg", worst_ang);
}

/* +1 for the cyclic orders (XYZ, YZX, ZXY), -1 for the others. */
static const double parity[6] = {1, -1, -1, 1, 1, -1};

static void test_gimbal(void)
{
    const double mids[] = {89.9999, 90.0, -90.0, -89.9999, 90.0 - 1e-7, -90.0 + 1e-7,
                           89.99999, 90.0 - 2e-6};
    for (int o = 0; o < 6; o++) {
        pnb_euler_order ord = (pnb_euler_order)o;
        for (size_t mi = 0; mi < PNB_ARRAY_LEN(mids); mi++) {
            double worst = 0;
            for (int n = 0; n < 500; n++) {
                double d[3] = {rnd_range(-180, 180), mids[mi], rnd_range(-180, 180)};
                pnb_quat q = pnb_quat_from_euler(ord, d);
                double e[3];
                pnb_quat_to_euler(q, ord, e);
                CHECK_MSG(fabs(e[1]) <= 90.0, "%s mid %.9g: got %.17g",
                          pnb_euler_order_name(ord), mids[mi], e[1]);
                worst = fmax(worst, rot_dist(q, pnb_quat_from_euler(ord, e)));

                pnb_mat3 m = pnb_mat3_from_euler(ord, d);
                double em[3];
                pnb_mat3_to_euler(&m, ord, em);
                pnb_mat3 m2 = pnb_mat3_from_euler(ord, em);
                worst = fmax(worst, mat_dist(&m, &m2));

                if (fabs(mids[mi]) == 90.0) {
                    /* Locked: third angle 0, and the first carries a +/- c:
                     * R_j(b) R_k(c) = R_i(s sign(b) c) R_j(b) at |b| = 90. */
                    double want = wrap180(d[0] + parity[o] * (mids[mi] > 0 ? 1 : -1) * d[2]);
                    CHECK_NEAR(e[2], 0.0, 0.0);
                    CHECK_NEAR(e[1], mids[mi], 1e-6);
                    CHECK_NEAR(wrap180(e[0] - want), 0.0, 1e-6);
                }
            }
            /* Inside the lock band (|90 - mid| < 1e-6 deg) dropping the third
             * angle costs up to 1.7e-8 * pi; elsewhere only rounding. */
            double tol = (90.0 - fabs(mids[mi]) < PNB_EULER_GIMBAL_DEG &&
                          fabs(mids[mi]) != 90.0) ? 1e-7 : 1e-9;
            CHECK_MSG(worst < tol, "%s mid %.9g: reconstruction %.3g (tol %g)",
                      pnb_euler_order_name(ord), mids[mi], worst, tol);
        }
    }
}

static void test_slerp(void)
{
    for (int n = 0; n < 500; n++) {
        pnb_quat a = rnd_quat(), b = rnd_quat();
        double total = pnb_quat_angle(a, b);
        CHECK(rot_dist(pnb_quat_slerp(a, b, 0.0), a) < 1e-15);
        CHECK(rot_dist(pnb_quat_slerp(a, b, 1.0), b) < 1e-15);
        CHECK_NEAR(pnb_quat_angle(a, pnb_quat_slerp(a, b, 0.5)), 0.5 * total, 1e-12);
        /* The shortest path, whichever sign b carries. */
        pnb_quat nb = {-b.w, -b.x, -b.y, -b.z};
        CHECK(rot_dist(pnb_quat_slerp(a, b, 0.3), pnb_quat_slerp(a, nb, 0.3)) < 1e-14);

        /* Constant angular speed along the geodesic a * exp(t log(a* b)). */
        pnb_quat rel = pnb_quat_mul(pnb_quat_conj(a), b);
        if (rel.w < 0) rel = (pnb_quat){-rel.w, -rel.x, -rel.y, -rel.z};
        pnb_vec3 axis = {rel.x, rel.y, rel.z};
        double worst = 0, step_dev = 0;
        pnb_quat prev = a;
        for (int k = 1; k <= 10; k++) {
            double t = k / 10.0;
            pnb_quat s = pnb_quat_slerp(a, b, t);
            pnb_quat want = pnb_quat_mul(a, pnb_quat_axis_angle(axis, t * total));
            worst = fmax(worst, rot_dist(s, want));
            step_dev = fmax(step_dev, fabs(pnb_quat_angle(prev, s) - total / 10.0));
            prev = s;
        }
        CHECK_MSG(worst < 1e-12, "slerp vs geodesic: %.3g", worst);
        CHECK_MSG(step_dev < 1e-12, "slerp step angle deviation: %.3g", step_dev);
    }
    /* Nearly equal inputs: the linear branch stays unit and in between. */
    pnb_quat a = pnb_quat_axis_angle((pnb_vec3){0, 1, 0}, 0.7);
    pnb_quat b = pnb_quat_axis_angle((pnb_vec3){0, 1, 0}, 0.7 + 1e-9);
    pnb_quat m = pnb_quat_slerp(a, b, 0.5);
    CHECK_NEAR(sqrt(pnb_quat_dot(m, m)), 1.0, 1e-15);
    CHECK(rot_dist(m, pnb_quat_axis_angle((pnb_vec3){0, 1, 0}, 0.7 + 5e-10)) < 1e-15);
    m = pnb_quat_slerp(a, a, 0.25);
    CHECK(rot_dist(m, a) < 1e-15);
}

static void check_between(pnb_vec3 a, pnb_vec3 b, double tol, const char *what)
{
    pnb_quat q = pnb_quat_between(a, b);
    pnb_vec3 ua = pnb_vec3_normalize(a), ub = pnb_vec3_normalize(b);
    CHECK_NEAR(sqrt(pnb_quat_dot(q, q)), 1.0, 1e-15);
    double d = vec_dist(pnb_quat_rotate(q, ua), ub);
    CHECK_MSG(d <= tol, "between %s: rotated a misses b by %.3g", what, d);
    /* Shortest: the turn equals the angle between the directions. */
    double want = atan2(pnb_vec3_norm(pnb_vec3_cross(ua, ub)), pnb_vec3_dot(ua, ub));
    CHECK_NEAR(pnb_quat_angle(pnb_quat_identity(), q), want, 1e-12);
}

static void test_between(void)
{
    for (int n = 0; n < 2000; n++)
        check_between(rnd_vec(5), rnd_vec(0.01), 1e-14, "random");
    pnb_vec3 basis[3] = {{1, 0, 0}, {0, 1, 0}, {0, 0, 1}};
    for (int i = 0; i < 3; i++) {
        check_between(basis[i], pnb_vec3_scale(basis[i], -3.0), 1e-15, "opposite axis");
        check_between(basis[i], basis[i], 0.0, "identical axis");
        CHECK(rot_dist(pnb_quat_between(basis[i], basis[i]), pnb_quat_identity()) == 0.0);
    }
    for (int n = 0; n < 200; n++) {
        pnb_vec3 a = rnd_vec(2);
        check_between(a, pnb_vec3_scale(a, -0.5), 4e-15, "opposite random");
        check_between(a, pnb_vec3_scale(a, 4.0), 4e-15, "same direction");
        pnb_vec3 near = pnb_vec3_add(pnb_vec3_scale(a, -1.0), pnb_vec3_scale(rnd_vec(1), 1e-9));
        check_between(a, near, 1e-14, "nearly opposite");
    }
    pnb_quat z = pnb_quat_between((pnb_vec3){0, 0, 0}, (pnb_vec3){1, 2, 3});
    CHECK(rot_dist(z, pnb_quat_identity()) == 0.0);
}

static void check_swing_twist(pnb_quat q, pnb_vec3 axis, const char *what)
{
    pnb_quat sw, tw;
    pnb_quat_swing_twist(q, axis, &sw, &tw);
    pnb_vec3 n = pnb_vec3_normalize(axis);
    double prod = quat_exact_dist(pnb_quat_mul(sw, tw), q);
    CHECK_MSG(prod < 1e-15, "%s: swing*twist misses q by %.3g", what, prod);
    double par = pnb_vec3_norm(pnb_vec3_cross((pnb_vec3){tw.x, tw.y, tw.z}, n));
    CHECK_MSG(par < 1e-15, "%s: twist off the axis by %.3g", what, par);
    double perp = fabs(pnb_vec3_dot((pnb_vec3){sw.x, sw.y, sw.z}, n));
    CHECK_MSG(perp < 1e-15, "%s: swing along the axis by %.3g", what, perp);
    CHECK_NEAR(sqrt(pnb_quat_dot(tw, tw)), 1.0, 1e-15);
    CHECK_NEAR(sqrt(pnb_quat_dot(sw, sw)), 1.0, 1e-15);
    CHECK(sw.w >= 0.0);
    CHECK(tw.w * q.w >= 0.0);
}

static void test_swing_twist(void)
{
    for (int n = 0; n < 2000; n++) check_swing_twist(rnd_quat(), rnd_vec(3), "random");
    /* Sign kept: q with w < 0 still comes back as q, not -q. */
    pnb_quat q = rnd_quat();
    if (q.w > 0) q = (pnb_quat){-q.w, -q.x, -q.y, -q.z};
    check_swing_twist(q, (pnb_vec3){0, 1, 0}, "negative w");

    /* Pure twist: the swing is the identity. */
    pnb_vec3 ax = {0.3, -1.0, 0.2};
    pnb_quat tw_only = pnb_quat_axis_angle(ax, 2.0);
    pnb_quat sw, tw;
    pnb_quat_swing_twist(tw_only, ax, &sw, &tw);
    CHECK(quat_exact_dist(sw, pnb_quat_identity()) < 1e-15);
    CHECK(quat_exact_dist(tw, tw_only) < 1e-15);
    check_swing_twist(tw_only, ax, "pure twist");

    /* Pure swing of 180 degrees about an axis perpendicular to the twist
     * axis: the twist is undefined, so identity, and swing == q. */
    pnb_quat half = pnb_quat_axis_angle((pnb_vec3){1, 0, 0}, PI);
    pnb_quat_swing_twist(half, (pnb_vec3){0, 0, 2}, &sw, &tw);
    CHECK(quat_exact_dist(tw, pnb_quat_identity()) == 0.0);
    CHECK(quat_exact_dist(sw, half) == 0.0);
    pnb_quat exact_half = {0.0, 0.6, 0.8, 0.0};
    pnb_quat_swing_twist(exact_half, (pnb_vec3){0, 0, 1}, &sw, &tw);
    CHECK(quat_exact_dist(tw, pnb_quat_identity()) == 0.0);
    CHECK(quat_exact_dist(sw, exact_half) == 0.0);

    /* A 180-degree swing followed by a twist is itself a 180-degree swing
     * about another perpendicular axis, so the split is the trivial one. */
    pnb_quat s180 = pnb_quat_axis_angle((pnb_vec3){0, 1, 0}, PI);
    pnb_quat t30 = pnb_quat_axis_angle((pnb_vec3){0, 0, 1}, 0.5);
    pnb_quat st = pnb_quat_mul(s180, t30);
    pnb_quat_swing_twist(st, (pnb_vec3){0, 0, 1}, &sw, &tw);
    CHECK(quat_exact_dist(tw, pnb_quat_identity()) == 0.0);
    CHECK(quat_exact_dist(sw, st) == 0.0);
    check_swing_twist(st, (pnb_vec3){0, 0, 1}, "swing 180 + twist");

    /* Just short of 180 degrees the twist is well defined and recovered. */
    for (int k = 1; k <= 3; k++) {
        pnb_quat s_near = pnb_quat_axis_angle((pnb_vec3){0, 1, 0}, PI - pow(10.0, -2.0 * k));
        pnb_quat_swing_twist(pnb_quat_mul(s_near, t30), (pnb_vec3){0, 0, 1}, &sw, &tw);
        CHECK_MSG(rot_dist(tw, t30) < 1e-9, "swing pi-1e-%d: twist off by %.3g", 2 * k,
                  rot_dist(tw, t30));
        CHECK_MSG(rot_dist(sw, s_near) < 1e-9, "swing pi-1e-%d: swing off by %.3g", 2 * k,
                  rot_dist(sw, s_near));
    }

    /* Zero axis: everything is swing. */
    pnb_quat_swing_twist(q, (pnb_vec3){0, 0, 0}, &sw, &tw);
    CHECK(quat_exact_dist(sw, q) == 0.0);
    CHECK(quat_exact_dist(tw, pnb_quat_identity()) == 0.0);
}

static void test_helpers(void)
{
    pnb_vec3 a = {1, 2, 3}, b = {-4, 5, 0.5};
    CHECK(vec_dist(pnb_vec3_add(a, b), (pnb_vec3){-3, 7, 3.5}) == 0.0);
    CHECK(vec_dist(pnb_vec3_sub(a, b), (pnb_vec3){5, -3, 2.5}) == 0.0);
    CHECK(vec_dist(pnb_vec3_scale(a, 2), (pnb_vec3){2, 4, 6}) == 0.0);
    CHECK_NEAR(pnb_vec3_dot(a, b), 7.5, 0.0);
    CHECK(vec_dist(pnb_vec3_cross(a, b), (pnb_vec3){2 * 0.5 - 3 * 5, 3 * -4 - 1 * 0.5, 1 * 5 - 2 * -4}) == 0.0);
    CHECK_NEAR(pnb_vec3_norm((pnb_vec3){3, 4, 12}), 13.0, 0.0);
    CHECK_NEAR(pnb_vec3_norm(pnb_vec3_normalize(b)), 1.0, 1e-15);
    CHECK(vec_dist(pnb_vec3_normalize((pnb_vec3){0, 0, 0}), (pnb_vec3){0, 0, 0}) == 0.0);
    CHECK(rot_dist(pnb_quat_normalize((pnb_quat){0, 0, 0, 0}), pnb_quat_identity()) == 0.0);
    CHECK(rot_dist(pnb_quat_normalize((pnb_quat){2, 0, 0, 0}), pnb_quat_identity()) == 0.0);
    pnb_quat q = rnd_quat();
    CHECK(rot_dist(pnb_quat_mul(q, pnb_quat_conj(q)), pnb_quat_identity()) < 1e-15);
    CHECK_NEAR(pnb_quat_angle(q, (pnb_quat){-q.w, -q.x, -q.y, -q.z}), 0.0, 1e-15);
    CHECK_NEAR(pnb_quat_angle(pnb_quat_identity(), pnb_quat_axis_angle(a, 3.0)), 3.0, 1e-14);
    CHECK_NEAR(pnb_quat_angle(pnb_quat_identity(), pnb_quat_axis_angle(a, 1e-10)), 1e-10, 1e-24);
    pnb_mat3 m = pnb_mat3_from_quat(q), mt = pnb_mat3_transpose(&m);
    pnb_mat3 mtm = pnb_mat3_mul(&mt, &m), id = pnb_mat3_identity();
    CHECK(mat_dist(&mtm, &id) < 1e-15);
}

int main(void)
{
    test_orders();
    test_known_values();
    test_euler_matrix_reference();
    test_quat_matrix_consistency();
    test_euler_round_trip();
    test_gimbal();
    test_slerp();
    test_between();
    test_swing_twist();
    test_helpers();
    return check_summary("test_rotation");
}
