/* Motion features from model positions and back (layout in features.h).
 * Everything is computed in double; only the stored features and positions
 * are float. */
#include "src/bvh/features.h"

#include <math.h>
#include <string.h>

#define NJ PNB_MODEL_NJOINTS

static const double two_pi = 6.283185307179586476925;
static const double pi = 3.141592653589793238463;

typedef struct v3 { double x, y, z; } v3;

static v3 joint_at(const float *pos, int j)
{
    v3 v = {(double)pos[3 * j], (double)pos[3 * j + 1], (double)pos[3 * j + 2]};
    return v;
}

static double dist(v3 a, v3 b)
{
    double dx = a.x - b.x, dy = a.y - b.y, dz = a.z - b.z;
    return sqrt(dx * dx + dy * dy + dz * dz);
}

/* Unit vector from a to b, or zero when they coincide. */
static v3 unit_from_to(v3 a, v3 b)
{
    v3 d = {b.x - a.x, b.y - a.y, b.z - a.z};
    double n = sqrt(d.x * d.x + d.y * d.y + d.z * d.z);
    if (n > 0) {
        d.x /= n;
        d.y /= n;
        d.z /= n;
    }
    return d;
}

double pnb_leg_length(const float *pos)
{
    double r = dist(joint_at(pos, PNB_MJ_RIGHT_UP_LEG), joint_at(pos, PNB_MJ_RIGHT_LEG)) +
               dist(joint_at(pos, PNB_MJ_RIGHT_LEG), joint_at(pos, PNB_MJ_RIGHT_FOOT));
    double l = dist(joint_at(pos, PNB_MJ_LEFT_UP_LEG), joint_at(pos, PNB_MJ_LEFT_LEG)) +
               dist(joint_at(pos, PNB_MJ_LEFT_LEG), joint_at(pos, PNB_MJ_LEFT_FOOT));
    return 0.5 * (r + l);
}

double pnb_wrap_angle(double a)
{
    double r = fmod(a, two_pi); /* (-2 pi, 2 pi), same sign as a */
    if (r > pi) r -= two_pi;
    else if (r <= -pi) r += two_pi;
    return r;
}

double pnb_heading(const float *pos, double fallback)
{
    v3 hip = unit_from_to(joint_at(pos, PNB_MJ_RIGHT_UP_LEG), joint_at(pos, PNB_MJ_LEFT_UP_LEG));
    v3 sh = unit_from_to(joint_at(pos, PNB_MJ_RIGHT_ARM), joint_at(pos, PNB_MJ_LEFT_ARM));
    /* Each line is a unit vector, so hips and shoulders weigh the same
     * whatever the performer's proportions. */
    double ax = hip.x + sh.x, az = hip.z + sh.z;
    /* Below this the across vector is near vertical (a performer lying on
     * their side) and its floor direction is noise. */
    if (ax * ax + az * az < 1e-12) return fallback;
    /* forward = across x up = (-az, 0, ax); theta = atan2(fx, fz). */
    return atan2(-az, ax);
}

static int check_args(int T, double leg_length, pnb_err *err)
{
    if (T < 0) return pnb_err_set(err, "features: negative frame count %d", T);
    if (!isfinite(leg_length) || leg_length <= 0)
        return pnb_err_set(err, "features: leg length must be a positive number of cm, not %g",
                           leg_length);
    return 0;
}

int pnb_features_from_positions(const float *pos, int T, double leg_length, float *feat,
                                pnb_err *err)
{
    if (check_args(T, leg_length, err) != 0) return -1;
    double inv = 1.0 / leg_length, prev_theta = 0;
    v3 prev_hip = {0, 0, 0};
    for (int t = 0; t < T; t++) {
        const float *p = pos + (size_t)t * NJ * 3;
        float *f = feat + (size_t)t * PNB_FEATURES;
        double theta = pnb_heading(p, prev_theta);
        double c = cos(theta), s = sin(theta);
        v3 hip = joint_at(p, PNB_MJ_HIPS);
        if (t > 0) {
            double dx = hip.x - prev_hip.x, dy = hip.y - prev_hip.y, dz = hip.z - prev_hip.z;
            f[0] = (float)((c * dx - s * dz) * inv);
            f[1] = (float)(dy * inv);
            f[2] = (float)((s * dx + c * dz) * inv);
            f[3] = (float)pnb_wrap_angle(theta - prev_theta);
        } else {
            f[0] = f[1] = f[2] = f[3] = 0;
        }
        for (int j = 1; j < NJ; j++) {
            v3 q = joint_at(p, j);
            double rx = q.x - hip.x, ry = q.y - hip.y, rz = q.z - hip.z;
            f[PNB_FEAT_SLOT(j, 0)] = (float)((c * rx - s * rz) * inv);
            f[PNB_FEAT_SLOT(j, 1)] = (float)(ry * inv);
            f[PNB_FEAT_SLOT(j, 2)] = (float)((s * rx + c * rz) * inv);
        }
        /* Frame 0 borrows frame 1's motion so that the sequence has no
         * artificial stop at its start. */
        if (t == 1) memcpy(feat, f, 4 * sizeof *f);
        prev_theta = theta;
        prev_hip = hip;
    }
    return 0;
}

int pnb_features_to_positions(const float *feat, int T, double leg_length,
                              const double start_hip[3], double start_heading, float *pos,
                              pnb_err *err)
{
    if (check_args(T, leg_length, err) != 0) return -1;
    if (!isfinite(start_heading) || !isfinite(start_hip[0]) || !isfinite(start_hip[1]) ||
        !isfinite(start_hip[2]))
        return pnb_err_set(err, "features: start pose is not finite");
    double L = leg_length;
    double theta = pnb_wrap_angle(start_heading);
    double hx = start_hip[0], hy = start_hip[1], hz = start_hip[2];
    for (int t = 0; t < T; t++) {
        const float *f = feat + (size_t)t * PNB_FEATURES;
        float *p = pos + (size_t)t * NJ * 3;
        if (t > 0) {
            /* Yaw first: the velocity of frame t is in frame t's heading. */
            theta = pnb_wrap_angle(theta + (double)f[PNB_FEAT_YAW_RATE]);
            double c = cos(theta), s = sin(theta);
            double vx = (double)f[0] * L, vy = (double)f[1] * L, vz = (double)f[2] * L;
            hx += c * vx + s * vz;
            hy += vy;
            hz += -s * vx + c * vz;
        }
        double c = cos(theta), s = sin(theta);
        p[0] = (float)hx;
        p[1] = (float)hy;
        p[2] = (float)hz;
        for (int j = 1; j < NJ; j++) {
            double rx = (double)f[PNB_FEAT_SLOT(j, 0)] * L;
            double ry = (double)f[PNB_FEAT_SLOT(j, 1)] * L;
            double rz = (double)f[PNB_FEAT_SLOT(j, 2)] * L;
            p[3 * j + 0] = (float)(hx + c * rx + s * rz);
            p[3 * j + 1] = (float)(hy + ry);
            p[3 * j + 2] = (float)(hz - s * rx + c * rz);
        }
    }
    return 0;
}

int pnb_reroot(float *pos, int T, int frame, double x, double z, double heading,
               pnb_err *err)
{
    if (frame < 0 || frame >= T)
        return pnb_err_set(err, "re-root: frame %d outside the window of %d frames", frame, T);
    const float *ref = pos + (size_t)frame * NJ * 3;
    double phi = pnb_wrap_angle(heading - pnb_heading(ref, 0));
    double c = cos(phi), s = sin(phi);
    v3 h = joint_at(ref, PNB_MJ_HIPS);
    /* Where frame's hip lands after the turn, and the shift that brings it
     * to (x, z). */
    double ox = x - (c * h.x + s * h.z), oz = z - (-s * h.x + c * h.z);
    for (size_t i = 0; i < (size_t)T * NJ; i++) {
        double px = (double)pos[3 * i], pz = (double)pos[3 * i + 2];
        pos[3 * i] = (float)(c * px + s * pz + ox);
        pos[3 * i + 2] = (float)(-s * px + c * pz + oz);
    }
    return 0;
}
