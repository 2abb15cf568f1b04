/* Rotations: quaternions, matrices and Euler angles (conventions in
 * rotation.h).
 *
 * Numerics.  Angles between directions or rotations are always taken with
 * atan2 of two well-conditioned lengths (never acos or asin of a dot
 * product), so they keep full precision at 0 and at 180 degrees and need no
 * clamping.  The Euler inverse follows the same rule and recovers the third
 * angle from the matrix with the first rotation undone, so that whatever
 * rounding the first angle picks up near gimbal lock, the three angles
 * together still rebuild the rotation.
 */
#include "src/bvh/rotation.h"

#include <math.h>
#include <stddef.h>

static const double PI = 3.14159265358979323846;

/* cos(90 deg - 1e-6 deg): below this |cos(middle)| the Euler inverse treats
 * the middle axis as locked (sin x == x to far below double precision). */
#define GIMBAL_COS (PNB_EULER_GIMBAL_DEG * 3.14159265358979323846 / 180.0)

/* Rotations of 4-vectors closer than this (radians) interpolate linearly:
 * nlerp differs from slerp by O(angle^3), far below double precision. */
#define SLERP_LINEAR_RAD 1e-6

static double deg2rad(double d) { return d * (PI / 180.0); }
static double rad2deg(double r) { return r * (180.0 / PI); }

/* ---- Euler orders ------------------------------------------------------ */

static const int order_axes[6][3] = {
    {0, 1, 2}, {0, 2, 1}, {1, 0, 2}, {1, 2, 0}, {2, 0, 1}, {2, 1, 0}
};
static const char *const order_names[6] = {"XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX"};

static int order_valid(pnb_euler_order order)
{
    return (int)order >= 0 && (int)order < 6;
}

int pnb_euler_axis(pnb_euler_order order, int i)
{
    if (!order_valid(order) || i < 0 || i > 2) return -1;
    return order_axes[order][i];
}

int pnb_euler_order_from_axes(int a, int b, int c)
{
    for (int o = 0; o < 6; o++)
        if (order_axes[o][0] == a && order_axes[o][1] == b && order_axes[o][2] == c)
            return o;
    return -1;
}

const char *pnb_euler_order_name(pnb_euler_order order)
{
    return order_valid(order) ? order_names[order] : "?";
}

/* ---- vectors ----------------------------------------------------------- */

pnb_vec3 pnb_vec3_add(pnb_vec3 a, pnb_vec3 b)
{
    return (pnb_vec3){a.x + b.x, a.y + b.y, a.z + b.z};
}

pnb_vec3 pnb_vec3_sub(pnb_vec3 a, pnb_vec3 b)
{
    return (pnb_vec3){a.x - b.x, a.y - b.y, a.z - b.z};
}

pnb_vec3 pnb_vec3_scale(pnb_vec3 a, double s)
{
    return (pnb_vec3){a.x * s, a.y * s, a.z * s};
}

double pnb_vec3_dot(pnb_vec3 a, pnb_vec3 b)
{
    return a.x * b.x + a.y * b.y + a.z * b.z;
}

pnb_vec3 pnb_vec3_cross(pnb_vec3 a, pnb_vec3 b)
{
    return (pnb_vec3){a.y * b.z - a.z * b.y, a.z * b.x - a.x * b.z, a.x * b.y - a.y * b.x};
}

double pnb_vec3_norm(pnb_vec3 a)
{
    return sqrt(a.x * a.x + a.y * a.y + a.z * a.z);
}

pnb_vec3 pnb_vec3_normalize(pnb_vec3 a)
{
    double n = pnb_vec3_norm(a);
    if (!(n > 0.0) || !isfinite(n)) return (pnb_vec3){0.0, 0.0, 0.0};
    return pnb_vec3_scale(a, 1.0 / n);
}

/* ---- quaternions ------------------------------------------------------- */

pnb_quat pnb_quat_identity(void)
{
    return (pnb_quat){1.0, 0.0, 0.0, 0.0};
}

pnb_quat pnb_quat_mul(pnb_quat a, pnb_quat b)
{
    return (pnb_quat){
        a.w * b.w - a.x * b.x - a.y * b.y - a.z * b.z,
        a.w * b.x + a.x * b.w + a.y * b.z - a.z * b.y,
        a.w * b.y - a.x * b.z + a.y * b.w + a.z * b.x,
        a.w * b.z + a.x * b.y - a.y * b.x + a.z * b.w,
    };
}

pnb_quat pnb_quat_conj(pnb_quat q)
{
    return (pnb_quat){q.w, -q.x, -q.y, -q.z};
}

double pnb_quat_dot(pnb_quat a, pnb_quat b)
{
    return a.w * b.w + a.x * b.x + a.y * b.y + a.z * b.z;
}

static double quat_norm(pnb_quat q)
{
    return sqrt(pnb_quat_dot(q, q));
}

static pnb_quat quat_scale(pnb_quat q, double s)
{
    return (pnb_quat){q.w * s, q.x * s, q.y * s, q.z * s};
}

static pnb_quat quat_add(pnb_quat a, pnb_quat b)
{
    return (pnb_quat){a.w + b.w, a.x + b.x, a.y + b.y, a.z + b.z};
}

static pnb_quat quat_sub(pnb_quat a, pnb_quat b)
{
    return (pnb_quat){a.w - b.w, a.x - b.x, a.y - b.y, a.z - b.z};
}

pnb_quat pnb_quat_normalize(pnb_quat q)
{
    double n = quat_norm(q);
    if (!(n > 0.0) || !isfinite(n)) return pnb_quat_identity();
    return quat_scale(q, 1.0 / n);
}

pnb_quat pnb_quat_axis_angle(pnb_vec3 axis, double angle_rad)
{
    pnb_vec3 n = pnb_vec3_normalize(axis);
    if (n.x == 0.0 && n.y == 0.0 && n.z == 0.0) return pnb_quat_identity();
    double s = sin(0.5 * angle_rad);
    return (pnb_quat){cos(0.5 * angle_rad), n.x * s, n.y * s, n.z * s};
}

pnb_vec3 pnb_quat_rotate(pnb_quat q, pnb_vec3 v)
{
    /* v' = v + 2w (u x v) + 2 u x (u x v), u the vector part: the expanded
     * q v q* for a unit q, without building the pure quaternion. */
    pnb_vec3 u = {q.x, q.y, q.z};
    pnb_vec3 t = pnb_vec3_scale(pnb_vec3_cross(u, v), 2.0);
    return pnb_vec3_add(pnb_vec3_add(v, pnb_vec3_scale(t, q.w)), pnb_vec3_cross(u, t));
}

double pnb_quat_angle(pnb_quat a, pnb_quat b)
{
    a = pnb_quat_normalize(a);
    b = pnb_quat_normalize(b);
    if (pnb_quat_dot(a, b) < 0.0) b = quat_scale(b, -1.0);
    /* The 4-vectors are phi = 2 atan2(|a-b|, |a+b|) apart, and the relative
     * rotation turns by twice that. */
    return 4.0 * atan2(quat_norm(quat_sub(a, b)), quat_norm(quat_add(a, b)));
}

pnb_quat pnb_quat_slerp(pnb_quat a, pnb_quat b, double t)
{
    a = pnb_quat_normalize(a);
    b = pnb_quat_normalize(b);
    if (pnb_quat_dot(a, b) < 0.0) b = quat_scale(b, -1.0); /* shortest path */
    double phi = 2.0 * atan2(quat_norm(quat_sub(a, b)), quat_norm(quat_add(a, b)));
    double wa, wb;
    if (phi < SLERP_LINEAR_RAD) {
        wa = 1.0 - t;
        wb = t;
    } else {
        double s = sin(phi);
        wa = sin((1.0 - t) * phi) / s;
        wb = sin(t * phi) / s;
    }
    return pnb_quat_normalize(quat_add(quat_scale(a, wa), quat_scale(b, wb)));
}

/* A unit vector perpendicular to unit v: v crossed with the basis axis it
 * is least aligned with, so the cross product is never small. */
static pnb_vec3 any_perpendicular(pnb_vec3 v)
{
    double ax = fabs(v.x), ay = fabs(v.y), az = fabs(v.z);
    pnb_vec3 e = (ax <= ay && ax <= az) ? (pnb_vec3){1, 0, 0}
               : (ay <= az)             ? (pnb_vec3){0, 1, 0}
                                        : (pnb_vec3){0, 0, 1};
    return pnb_vec3_normalize(pnb_vec3_cross(v, e));
}

pnb_quat pnb_quat_between(pnb_vec3 a, pnb_vec3 b)
{
    pnb_vec3 ua = pnb_vec3_normalize(a), ub = pnb_vec3_normalize(b);
    if (pnb_vec3_dot(ua, ua) == 0.0 || pnb_vec3_dot(ub, ub) == 0.0)
        return pnb_quat_identity();
    pnb_vec3 c = pnb_vec3_cross(ua, ub);
    double cn = pnb_vec3_norm(c);
    /* For unit a, b at angle theta: |a+b| = 2 cos(theta/2) and
     * |a-b| = 2 sin(theta/2), both accurate where the dot product is not. */
    double ch = 0.5 * pnb_vec3_norm(pnb_vec3_add(ua, ub));
    double sh = 0.5 * pnb_vec3_norm(pnb_vec3_sub(ua, ub));
    pnb_vec3 axis;
    if (cn > 1e-300) {
        /* Nearly opposite inputs make c tiny and its direction uncertain by
         * ~1e-16 / |c|.  The part of that error along a would tilt a's
         * image by twice as much, so remove it; the rest turns a's image
         * only by (error) * sin(theta), which is then negligible. */
        c = pnb_vec3_sub(c, pnb_vec3_scale(ua, pnb_vec3_dot(c, ua)));
        axis = pnb_vec3_normalize(c);
    } else if (pnb_vec3_dot(ua, ub) > 0.0) {
        return pnb_quat_identity();
    } else {
        /* Opposite: every axis perpendicular to a is a shortest path. */
        axis = any_perpendicular(ua);
    }
    return pnb_quat_normalize((pnb_quat){ch, axis.x * sh, axis.y * sh, axis.z * sh});
}

void pnb_quat_swing_twist(pnb_quat q, pnb_vec3 axis, pnb_quat *swing, pnb_quat *twist)
{
    pnb_vec3 n = pnb_vec3_normalize(axis);
    pnb_quat t = pnb_quat_identity();
    if (n.x != 0.0 || n.y != 0.0 || n.z != 0.0) {
        /* The twist is q's vector part projected on the axis, with q's own
         * w, so twist.w has q.w's sign and swing = q * twist* comes out with
         * swing.w >= 0 and no component along the axis. */
        double p = q.x * n.x + q.y * n.y + q.z * n.z;
        double k = sqrt(q.w * q.w + p * p);
        /* k == 0 is the 180-degree swing: no twist can be told apart, and
         * the identity keeps swing == q. */
        if (k > 1e-12 * quat_norm(q)) t = (pnb_quat){q.w / k, p * n.x / k, p * n.y / k, p * n.z / k};
    }
    if (twist) *twist = t;
    if (swing) *swing = pnb_quat_mul(q, pnb_quat_conj(t));
}

/* ---- matrices ---------------------------------------------------------- */

pnb_mat3 pnb_mat3_identity(void)
{
    return (pnb_mat3){{{1, 0, 0}, {0, 1, 0}, {0, 0, 1}}};
}

pnb_mat3 pnb_mat3_transpose(const pnb_mat3 *m)
{
    pnb_mat3 r;
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++) r.m[i][j] = m->m[j][i];
    return r;
}

pnb_mat3 pnb_mat3_mul(const pnb_mat3 *a, const pnb_mat3 *b)
{
    pnb_mat3 r;
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++)
            r.m[i][j] = a->m[i][0] * b->m[0][j] + a->m[i][1] * b->m[1][j] +
                        a->m[i][2] * b->m[2][j];
    return r;
}

pnb_vec3 pnb_mat3_apply(const pnb_mat3 *m, pnb_vec3 v)
{
    return (pnb_vec3){
        m->m[0][0] * v.x + m->m[0][1] * v.y + m->m[0][2] * v.z,
        m->m[1][0] * v.x + m->m[1][1] * v.y + m->m[1][2] * v.z,
        m->m[2][0] * v.x + m->m[2][1] * v.y + m->m[2][2] * v.z,
    };
}

pnb_mat3 pnb_mat3_from_quat(pnb_quat q)
{
    /* s = 2 / |q|^2 makes the result a rotation even for a non-unit q. */
    double n2 = pnb_quat_dot(q, q);
    pnb_mat3 r = pnb_mat3_identity();
    if (!(n2 > 0.0) || !isfinite(n2)) return r;
    double s = 2.0 / n2;
    double xx = q.x * q.x * s, yy = q.y * q.y * s, zz = q.z * q.z * s;
    double xy = q.x * q.y * s, xz = q.x * q.z * s, yz = q.y * q.z * s;
    double wx = q.w * q.x * s, wy = q.w * q.y * s, wz = q.w * q.z * s;
    r.m[0][0] = 1.0 - (yy + zz); r.m[0][1] = xy - wz;         r.m[0][2] = xz + wy;
    r.m[1][0] = xy + wz;         r.m[1][1] = 1.0 - (xx + zz); r.m[1][2] = yz - wx;
    r.m[2][0] = xz - wy;         r.m[2][1] = yz + wx;         r.m[2][2] = 1.0 - (xx + yy);
    return r;
}

pnb_quat pnb_quat_from_mat3(const pnb_mat3 *mp)
{
    /* Shepperd: take the square root of the largest of 4w^2, 4x^2, 4y^2,
     * 4z^2 (never near zero, as they sum to 4), and get the other three
     * components from the off-diagonal sums and differences. */
    const double (*m)[3] = mp->m;
    double tr = m[0][0] + m[1][1] + m[2][2];
    pnb_quat q;
    if (tr >= m[0][0] && tr >= m[1][1] && tr >= m[2][2]) {
        double r = sqrt(1.0 + tr), f = 0.5 / r;
        q = (pnb_quat){0.5 * r, (m[2][1] - m[1][2]) * f, (m[0][2] - m[2][0]) * f,
                       (m[1][0] - m[0][1]) * f};
    } else if (m[0][0] >= m[1][1] && m[0][0] >= m[2][2]) {
        double r = sqrt(1.0 + m[0][0] - m[1][1] - m[2][2]), f = 0.5 / r;
        q = (pnb_quat){(m[2][1] - m[1][2]) * f, 0.5 * r, (m[0][1] + m[1][0]) * f,
                       (m[0][2] + m[2][0]) * f};
    } else if (m[1][1] >= m[2][2]) {
        double r = sqrt(1.0 - m[0][0] + m[1][1] - m[2][2]), f = 0.5 / r;
        q = (pnb_quat){(m[0][2] - m[2][0]) * f, (m[0][1] + m[1][0]) * f, 0.5 * r,
                       (m[1][2] + m[2][1]) * f};
    } else {
        double r = sqrt(1.0 - m[0][0] - m[1][1] + m[2][2]), f = 0.5 / r;
        q = (pnb_quat){(m[1][0] - m[0][1]) * f, (m[0][2] + m[2][0]) * f,
                       (m[1][2] + m[2][1]) * f, 0.5 * r};
    }
    if (q.w < 0.0) q = quat_scale(q, -1.0);
    return pnb_quat_normalize(q);
}

/* ---- Euler angles ------------------------------------------------------ */

/* +1 when the order's axes are a cyclic (even) permutation of XYZ, so that
 * e_a x e_b = +e_c; -1 for the odd orders. */
static double order_parity(pnb_euler_order order)
{
    const int *ax = order_axes[order];
    return ((ax[1] - ax[0] + 3) % 3 == 1) ? 1.0 : -1.0;
}

static pnb_mat3 axis_matrix(int axis, double rad)
{
    double c = cos(rad), s = sin(rad);
    pnb_mat3 r = pnb_mat3_identity();
    int u = (axis + 1) % 3, v = (axis + 2) % 3; /* the plane the axis turns */
    r.m[u][u] = c;
    r.m[u][v] = -s;
    r.m[v][u] = s;
    r.m[v][v] = c;
    return r;
}

pnb_quat pnb_quat_from_euler(pnb_euler_order order, const double deg[3])
{
    pnb_quat q = pnb_quat_identity();
    if (!order_valid(order)) return q;
    for (int i = 0; i < 3; i++) {
        double h = 0.5 * deg2rad(deg[i]);
        double v[3] = {0.0, 0.0, 0.0};
        v[order_axes[order][i]] = sin(h);
        q = pnb_quat_mul(q, (pnb_quat){cos(h), v[0], v[1], v[2]});
    }
    return q;
}

pnb_mat3 pnb_mat3_from_euler(pnb_euler_order order, const double deg[3])
{
    pnb_mat3 r = pnb_mat3_identity();
    if (!order_valid(order)) return r;
    for (int i = 0; i < 3; i++) {
        pnb_mat3 e = axis_matrix(order_axes[order][i], deg2rad(deg[i]));
        r = pnb_mat3_mul(&r, &e);
    }
    return r;
}

void pnb_mat3_to_euler(const pnb_mat3 *mp, pnb_euler_order order, double deg[3])
{
    if (!order_valid(order)) {
        deg[0] = deg[1] = deg[2] = 0.0;
        return;
    }
    /* R = R_i(a) R_j(b) R_k(c) with s the parity.  Column k of R is
     * s sin(b) e_i + cos(b) R_i(a) e_k, so b comes from R[i][k] against the
     * length of the rest of that column, and a from that rest.  Then row j
     * of R_i(a)^T R equals row j of R_k(c), which gives c from the rotation
     * with a undone: any error in a is absorbed by c. */
    const double (*m)[3] = mp->m;
    int i = order_axes[order][0], j = order_axes[order][1], k = order_axes[order][2];
    double s = order_parity(order);
    double cb = hypot(m[j][k], m[k][k]);
    double b = atan2(s * m[i][k], cb);
    double a, c;
    if (cb < GIMBAL_COS) {
        /* Locked: only a +/- c is defined.  With c = 0, column j of R is
         * R_i(a) e_j = cos(a) e_j + s sin(a) e_k. */
        a = atan2(s * m[k][j], m[j][j]);
        c = 0.0;
    } else {
        a = atan2(-s * m[j][k], m[k][k]);
        double ca = cos(a), sa = sin(a);
        double mji = ca * m[j][i] + s * sa * m[k][i];
        double mjj = ca * m[j][j] + s * sa * m[k][j];
        c = atan2(s * mji, mjj);
    }
    deg[0] = rad2deg(a);
    deg[1] = rad2deg(b);
    deg[2] = rad2deg(c);
}

void pnb_quat_to_euler(pnb_quat q, pnb_euler_order order, double deg[3])
{
    pnb_mat3 m = pnb_mat3_from_quat(q);
    pnb_mat3_to_euler(&m, order, deg);
}
