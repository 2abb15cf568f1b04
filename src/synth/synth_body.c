/* The per-frame body solver of the kata generator: the rig measured on
 * the built-in skeleton, the legs onto their feet, the torso and head, and
 * the arms onto the naginata (two-bone IK with a hand that grips the pole).
 *
 * Axes and units as in synth_internal.h.
 */
#include "src/synth/synth_internal.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

static const double PI = 3.14159265358979323846;

/* ---- the rig: joint indices and lengths measured on the skeleton ------ */

int pnb_synth_rig_init(pnb_synth_rig *g, pnb_err *err)
{
    static const char *const side[2] = {"Right", "Left"};
    memset(g, 0, sizeof *g);
    if (pnb_skeleton_builtin(&g->skel, PNB_SKEL_PN, PNB_LAYOUT_NODISP, err) != 0) return -1;
    const pnb_skeleton *s = &g->skel;
    static const char *const spine[4] = {"Spine", "Spine1", "Spine2", "Spine3"};
    char name[PNB_NAME_MAX];
    g->hips = pnb_skeleton_find(s, "Hips");
    for (int k = 0; k < 4; k++) g->spine[k] = pnb_skeleton_find(s, spine[k]);
    g->neck = pnb_skeleton_find(s, "Neck");
    g->head = pnb_skeleton_find(s, "Head");
    int ok = g->hips == 0 && g->neck > 0 && g->head > 0;
    for (int k = 0; k < 4; k++) ok = ok && g->spine[k] > 0;
    for (int i = 0; i < 2; i++) {
        int *dst[7] = {&g->upleg[i], &g->leg[i], &g->foot[i], &g->clav[i],
                       &g->arm[i], &g->forearm[i], &g->hand[i]};
        static const char *const part[7] = {"UpLeg", "Leg", "Foot", "Shoulder",
                                            "Arm", "ForeArm", "Hand"};
        for (int k = 0; k < 7; k++) {
            snprintf(name, sizeof name, "%s%s", side[i], part[k]);
            *dst[k] = pnb_skeleton_find(s, name);
            ok = ok && *dst[k] > 0;
        }
    }
    if (!ok || s->njoints != PNB_SYNTH_JOINTS || s->joints[0].nch != 6) {
        pnb_skeleton_free(&g->skel);
        return pnb_err_set(err, "synth: the built-in PN skeleton lacks a joint the rig needs");
    }

    /* Lengths from FK of the rest pose (all channels zero), so that they
     * follow the skeleton's offsets rather than numbers copied here: the
     * hip height of every frame follows from them (see pnb_synth_solve). */
    float *zero = calloc((size_t)s->nchannels, sizeof *zero);
    pnb_vec3 *pos = malloc((size_t)s->njoints * sizeof *pos);
    pnb_vec3 *end = malloc((size_t)s->njoints * sizeof *end);
    pnb_quat *rot = malloc((size_t)s->njoints * sizeof *rot);
    if (!zero || !pos || !end || !rot) {
        free(zero), free(pos), free(end), free(rot);
        pnb_skeleton_free(&g->skel);
        return pnb_err_set(err, "synth: out of memory");
    }
    pnb_fk(s, zero, pos, rot);
    pnb_fk_end_sites(s, pos, rot, end);
    for (int i = 0; i < 2; i++) {
        g->thigh[i] = pnb_vec3_norm(pnb_vec3_sub(pos[g->leg[i]], pos[g->upleg[i]]));
        g->shin[i] = pnb_vec3_norm(pnb_vec3_sub(pos[g->foot[i]], pos[g->leg[i]]));
        g->upper[i] = pnb_vec3_norm(pnb_vec3_sub(pos[g->forearm[i]], pos[g->arm[i]]));
        g->lower[i] = pnb_vec3_norm(pnb_vec3_sub(pos[g->hand[i]], pos[g->forearm[i]]));
        g->ankle_h = pos[g->foot[i]].y - end[g->foot[i]].y;
    }
    free(zero), free(pos), free(end), free(rot);

    /* The grip: a fixed curl of every finger (deg, YXZ, right hand; the left
     * mirrors it: Y and Z negate).  Flexion of the right fingers is +Z. */
    for (int j = 0; j < s->njoints; j++) {
        g->fixed[j] = pnb_quat_identity();
        int p = s->joints[j].parent;
        g->finger[j] = p >= 0 && (p == g->hand[0] || p == g->hand[1] || g->finger[p]);
    }
    static const struct { const char *part; double deg[3]; } curl[] = {
        {"HandThumb1", {-20, 10, 15}}, {"HandThumb2", {0, 0, 25}}, {"HandThumb3", {0, 0, 20}},
        {"HandIndex1", {0, 0, 50}}, {"HandIndex2", {0, 0, 65}}, {"HandIndex3", {0, 0, 35}},
        {"HandMiddle1", {0, 0, 55}}, {"HandMiddle2", {0, 0, 65}}, {"HandMiddle3", {0, 0, 35}},
        {"HandRing1", {0, 0, 60}}, {"HandRing2", {0, 0, 65}}, {"HandRing3", {0, 0, 35}},
        {"HandPinky1", {0, 0, 65}}, {"HandPinky2", {0, 0, 60}}, {"HandPinky3", {0, 0, 35}},
    };
    for (int i = 0; i < 2; i++)
        for (size_t k = 0; k < PNB_ARRAY_LEN(curl); k++) {
            snprintf(name, sizeof name, "%s%s", side[i], curl[k].part);
            int j = pnb_skeleton_find(s, name);
            if (j < 0) continue;
            double m = i == 0 ? 1.0 : -1.0;
            double d[3] = {curl[k].deg[0] * m, curl[k].deg[1], curl[k].deg[2] * m};
            g->fixed[j] = pnb_quat_from_euler(PNB_YXZ, d);
        }
    return 0;
}

void pnb_synth_rig_free(pnb_synth_rig *g)
{
    pnb_skeleton_free(&g->skel);
}

/* ---- two-bone IK -------------------------------------------------------- */

static void vec_of(pnb_vec3 v, double out[3])
{
    out[0] = v.x, out[1] = v.y, out[2] = v.z;
}

/* The rotation taking the orthonormal pair (b0, e0) onto (b, e):
 * R = sum over k of to_k from_k^T, for the frames (b, e, b x e). */
static pnb_quat frame_rot(pnb_vec3 b0, pnb_vec3 e0, pnb_vec3 b, pnb_vec3 e)
{
    double from[3][3], to[3][3];
    vec_of(b0, from[0]), vec_of(e0, from[1]), vec_of(pnb_vec3_cross(b0, e0), from[2]);
    vec_of(b, to[0]), vec_of(e, to[1]), vec_of(pnb_vec3_cross(b, e), to[2]);
    pnb_mat3 m;
    for (int r = 0; r < 3; r++)
        for (int c = 0; c < 3; c++) {
            double sum = 0.0;
            for (int k = 0; k < 3; k++) sum += to[k][r] * from[k][c];
            m.m[r][c] = sum;
        }
    return pnb_quat_from_mat3(&m);
}

/* Component of v perpendicular to unit u, normalised (fallback if v is
 * (nearly) along u). */
static pnb_vec3 perp(pnb_vec3 v, pnb_vec3 u, pnb_vec3 fallback)
{
    pnb_vec3 p = pnb_vec3_sub(v, pnb_vec3_scale(u, pnb_vec3_dot(v, u)));
    if (pnb_vec3_norm(p) < 1e-6)
        p = pnb_vec3_sub(fallback, pnb_vec3_scale(u, pnb_vec3_dot(fallback, u)));
    return pnb_vec3_normalize(p);
}

/* Unit vector perpendicular to u near v, leaning a little towards the
 * secondary direction w, which takes over as v comes into line with u: it
 * turns smoothly where a plain projection of v would flip. */
static pnb_vec3 perp_blend(pnb_vec3 v, pnb_vec3 u, pnb_vec3 w)
{
    pnb_vec3 a = pnb_vec3_sub(v, pnb_vec3_scale(u, pnb_vec3_dot(v, u)));
    pnb_vec3 b = pnb_vec3_sub(w, pnb_vec3_scale(u, pnb_vec3_dot(w, u)));
    return perp(pnb_vec3_add(pnb_vec3_normalize(a), pnb_vec3_scale(b, 0.15)), u, w);
}

/* A chain root at a with bones l1, l2 reaching for target t, its middle
 * joint pushed towards pole (towards pole2 where pole comes near the
 * line from a to t).  Outputs the two bone directions and their
 * perpendiculars towards the pole side (the direction the knee or elbow
 * points).  Returns the reach |t - a| / (l1 + l2) before clamping. */
static double ik2(pnb_vec3 a, pnb_vec3 t, double l1, double l2, pnb_vec3 pole, pnb_vec3 pole2,
                  pnb_vec3 *b1, pnb_vec3 *e1, pnb_vec3 *b2, pnb_vec3 *e2)
{
    pnb_vec3 at = pnb_vec3_sub(t, a);
    double d = pnb_vec3_norm(at), reach = d / (l1 + l2);
    pnb_vec3 u = d > 1e-9 ? pnb_vec3_scale(at, 1.0 / d) : (pnb_vec3){0, -1, 0};
    d = fmin(fmax(d, fabs(l1 - l2) + 1e-3), (l1 + l2) * PNB_SYNTH_REACH_MAX);
    double ca = (l1 * l1 + d * d - l2 * l2) / (2.0 * l1 * d);
    ca = fmin(1.0, fmax(-1.0, ca));
    double sa = sqrt(1.0 - ca * ca);
    pnb_vec3 v = perp_blend(pole, u, pole2);
    *b1 = pnb_vec3_add(pnb_vec3_scale(u, ca), pnb_vec3_scale(v, sa));
    pnb_vec3 k = pnb_vec3_add(a, pnb_vec3_scale(*b1, l1));
    pnb_vec3 tt = pnb_vec3_add(a, pnb_vec3_scale(u, d));
    *b2 = pnb_vec3_normalize(pnb_vec3_sub(tt, k));
    *e1 = perp(v, *b1, u);
    *e2 = perp(v, *b2, u);
    return reach;
}

static pnb_vec3 offset_of(const pnb_synth_rig *g, int j)
{
    const double *o = g->skel.joints[j].offset;
    return (pnb_vec3){o[0], o[1], o[2]};
}

/* Global pose of joint j from its parent's (parents come first). */
static void chain(const pnb_synth_rig *g, const pnb_quat *lq, pnb_vec3 *gp, pnb_quat *gq, int j)
{
    int p = g->skel.joints[j].parent;
    gp[j] = pnb_vec3_add(gp[p], pnb_quat_rotate(gq[p], offset_of(g, j)));
    gq[j] = pnb_quat_normalize(pnb_quat_mul(gq[p], lq[j]));
}

static double softmin(double a, double b, double k)
{
    double m = fmin(a, b);
    return m - k * log1p(exp(-fabs(a - b) / k));
}

/* Where the pole sits in the closed hand (cm, right hand's frame: along the
 * fingers -X, towards the palm -Y); the left hand mirrors X. */
#define GRIP_ALONG 8.0
#define GRIP_PALM 3.5
/* The grip axis leans from the thumb's line towards the fingers by this
 * tangent (the pole crosses the palm diagonally). */
#define GRIP_SLANT 0.45
/* Share of the wrist's turn about the forearm that the forearm takes (the
 * radius turns), and its most, radians. */
#define FOREARM_TWIST 0.6
#define FOREARM_TWIST_MAX (60.0 * 3.14159265358979323846 / 180.0)
/* How far (deg) an arm looks for less strain each frame, and how fast
 * (natural frequency, Hz) its elbow side and hand roll follow it. */
#define ARM_LOOK 20.0
#define ARM_HZ 3.0
/* sin 70 deg: beyond it the upper arm's Euler angles near gimbal lock. */
#define GIMBAL_SIN 0.94
/* Share of the way the clavicle turns towards its hand's target. */
#define CLAVICLE_FOLLOW 0.15
/* The range of shoulder-to-grip distances, in arm lengths (shoulder to
 * wrist), that keep_in_reach holds the grips in. */
#define REACH_LO 0.45
#define REACH_HI 0.98
/* Share of the head's turn from the chest that the neck takes. */
#define LOOK_NECK 0.4

static void note_reach(pnb_synth_stats *st, int arm, double reach, int *clamped)
{
    if (arm) st->arm_reach = fmax(st->arm_reach, reach);
    else st->leg_reach = fmax(st->leg_reach, reach);
    if (reach > PNB_SYNTH_REACH_MAX) *clamped = 1;
}

/* An arm's goal on one frame: reach from shoulder sh for grip on the pole
 * (d towards the blade), elbow near hint. */
typedef struct arm_goal {
    pnb_vec3 sh, grip, d, hint, outward;
    pnb_quat parent;      /* the clavicle's global rotation */
} arm_goal;

typedef struct arm_out {
    pnb_quat q1, q2, qh;  /* global rotations: upper arm, forearm (untwisted), hand */
    pnb_quat tw;          /* the hand's turn about the forearm's axis */
    double twist;         /* its angle, rad, about the bone's rest direction */
    double reach;
} arm_out;

/* Solves arm i with its elbow pushed towards side and the fingers, across
 * the pole, along fing; returns how strained that is (wrist turn and bend,
 * the elbow's distance from its hint, an elbow pointing up or into the
 * chest, an upper arm near gimbal lock).
 *
 * The hand holds the pole across the palm along the grip axis, thumb side
 * towards the blade for the right (rear) hand and towards the butt for the
 * left (front) one: a staff grip (of the two ways to hold it, the one that
 * asks the least turn of the forearms over the kata).  The wrist sits back
 * from the pole by the grip offset, and the forearm depends on the wrist,
 * so iterate: the offset is small and this settles in a few rounds. */
static double arm_eval(const pnb_synth_rig *g, int i, const arm_goal *goal, pnb_vec3 side,
                       pnb_vec3 fing, arm_out *o)
{
    double m = i == 0 ? 1.0 : -1.0;   /* mirror of X for the left side */
    const pnb_vec3 down = {0, -1, 0}, elbow0 = {0, 0, -1};
    const pnb_vec3 along = pnb_vec3_normalize(offset_of(g, g->forearm[i]));
    const pnb_vec3 axis0 = pnb_vec3_normalize((pnb_vec3){-m * GRIP_SLANT, 0, 1});
    const pnb_vec3 off0 = {-m * GRIP_ALONG, -GRIP_PALM, 0};
    const pnb_vec3 fing0 = perp((pnb_vec3){-m, 0, 0}, axis0, down);
    const pnb_vec3 thumb = pnb_vec3_scale(goal->d, m);
    pnb_vec3 b1, e1, b2, e2, wrist = goal->grip;
    o->qh = frame_rot(axis0, fing0, thumb, perp(fing, thumb, down));
    for (int it = 0;; it++) {
        o->reach = ik2(goal->sh, wrist, g->upper[i], g->lower[i], side, down, &b1, &e1, &b2,
                       &e2);
        if (it == 4) break;
        wrist = pnb_vec3_sub(goal->grip, pnb_quat_rotate(o->qh, off0));
    }
    o->q1 = frame_rot(along, elbow0, b1, e1);
    o->q2 = frame_rot(along, elbow0, b2, e2);
    pnb_quat_swing_twist(pnb_quat_mul(pnb_quat_conj(o->q2), o->qh), along, NULL, &o->tw);
    if (o->tw.w < 0) o->tw = (pnb_quat){-o->tw.w, -o->tw.x, -o->tw.y, -o->tw.z};
    o->twist = 2.0 * atan2(o->tw.x * along.x + o->tw.y * along.y + o->tw.z * along.z, o->tw.w);

    pnb_vec3 f = pnb_quat_rotate(o->qh, (pnb_vec3){-m, 0, 0});
    double bend = atan2(pnb_vec3_norm(pnb_vec3_cross(f, b2)), pnb_vec3_dot(f, b2));
    pnb_vec3 u = pnb_vec3_normalize(pnb_vec3_sub(goal->grip, goal->sh));
    pnb_vec3 h = pnb_vec3_sub(goal->hint, pnb_vec3_scale(u, pnb_vec3_dot(goal->hint, u)));
    double hn = pnb_vec3_norm(h), off = 0.0;
    if (hn > 1e-9) off = atan2(pnb_vec3_norm(pnb_vec3_cross(side, h)), pnb_vec3_dot(side, h));
    double c = pow(o->twist / (45.0 * PI / 180.0), 2) + pow(bend / (40.0 * PI / 180.0), 2) +
               hn * pow(off / (60.0 * PI / 180.0), 2);
    if (side.y > 0.3) c += pow((side.y - 0.3) / 0.2, 2);
    double in = pnb_vec3_dot(side, goal->outward);
    if (in < -0.3) c += pow((-0.3 - in) / 0.2, 2);
    /* Keep the upper arm's middle Euler angle (X of YXZ, sin X = -R[1][2])
     * off +-90 deg, where its channels would spin. */
    pnb_quat lq = pnb_quat_mul(pnb_quat_conj(goal->parent), o->q1);
    double sx = fabs(2.0 * (lq.y * lq.z - lq.w * lq.x));
    if (sx > GIMBAL_SIN) c += pow((sx - GIMBAL_SIN) / 0.02, 2);
    return c;
}

/* The angle about axis that would move dir (side when which is 0, fing
 * when 1) to the least strain, from a parabola through three costs (at
 * most ARM_LOOK either way): a smooth function of the costs. */
static double arm_offset(const pnb_synth_rig *g, int i, const arm_goal *goal, pnb_vec3 side,
                         pnb_vec3 fing, int which, pnb_vec3 axis)
{
    const double h = 1.5 * PI / 180.0, most = ARM_LOOK * PI / 180.0;
    pnb_vec3 dir = which ? fing : side;
    double c[3];
    arm_out o;
    for (int k = 0; k < 3; k++) {
        pnb_vec3 v = pnb_quat_rotate(pnb_quat_axis_angle(axis, (k - 1) * h), dir);
        c[k] = which ? arm_eval(g, i, goal, side, v, &o) : arm_eval(g, i, goal, v, fing, &o);
    }
    double curv = (c[2] + c[0] - 2.0 * c[1]) / (h * h), slope = (c[2] - c[0]) / (2.0 * h);
    double x = curv > 1e-9 ? -slope / curv : (slope > 0 ? -most : most);
    return fmax(-most, fmin(most, x));
}

/* Solves arm i for this frame from where it was on the last one (tr): the
 * elbow's side and the fingers' direction are carried over (turned with the
 * shoulder-grip line and the pole) and follow the least strained angles
 * like a critically damped spring, so they never flip and their speed
 * never jumps.  On the first frame a search over both finds the least
 * strained start.  dt: s since the last frame. */
static void arm_solve(const pnb_synth_rig *g, int i, const arm_goal *goal, double dt,
                      pnb_synth_arm *tr, arm_out *o)
{
    const pnb_vec3 down = {0, -1, 0};
    const double wn = 2.0 * PI * ARM_HZ;
    pnb_vec3 u = pnb_vec3_normalize(pnb_vec3_sub(goal->grip, goal->sh));
    pnb_vec3 d = goal->d;
    pnb_vec3 side, fing;
    if (!tr->init) {
        pnb_vec3 s0 = perp(goal->hint, u, down), f0 = perp(u, d, down);
        double best = INFINITY;
        side = s0, fing = f0;
        for (int a = 0; a < 24; a++)
            for (int b = 0; b < 24; b++) {
                pnb_vec3 sv = pnb_quat_rotate(pnb_quat_axis_angle(u, a * PI / 12.0), s0);
                pnb_vec3 fv = pnb_quat_rotate(pnb_quat_axis_angle(d, b * PI / 12.0), f0);
                double c = arm_eval(g, i, goal, sv, fv, o);
                if (c < best) best = c, side = sv, fing = fv;
            }
        for (int round = 0; round < 100; round++) {
            double x = arm_offset(g, i, goal, side, fing, 0, u);
            side = pnb_quat_rotate(pnb_quat_axis_angle(u, x), side);
            x = arm_offset(g, i, goal, side, fing, 1, d);
            fing = pnb_quat_rotate(pnb_quat_axis_angle(d, x), fing);
        }
        tr->init = 1;
        tr->w[0] = tr->w[1] = 0.0;
    } else {
        side = perp(tr->side, u, goal->hint);
        fing = perp(tr->fing, d, down);
        for (int k = 0; k < 2; k++) {
            pnb_vec3 axis = k ? d : u;
            double x = arm_offset(g, i, goal, side, fing, k, axis);
            tr->w[k] += (wn * wn * x - 2.0 * wn * tr->w[k]) * dt;
            pnb_quat q = pnb_quat_axis_angle(axis, tr->w[k] * dt);
            if (k) fing = pnb_quat_rotate(q, fing);
            else side = pnb_quat_rotate(q, side);
        }
    }
    side = perp(side, u, down);
    fing = perp(fing, d, down);
    arm_eval(g, i, goal, side, fing, o);
    tr->side = side;
    tr->fing = fing;
}

/* Moves the grip centre c (pole along d, grips spacing apart) so that
 * neither grip comes nearer its shoulder than REACH_LO of the arm's length
 * or farther than REACH_HI: the keys keep well inside, but a move between
 * two keys can pass a hand through its shoulder.  The push is a softplus
 * of the overshoot, so it is smooth and all but zero inside the range. */
static void keep_in_reach(const pnb_synth_rig *g, pnb_vec3 chest_p, pnb_quat chest_q, pnb_vec3 d,
                          double spacing, pnb_vec3 *c)
{
    const double k = 0.02;
    for (int round = 0; round < 3; round++) {
        pnb_vec3 push = {0, 0, 0};
        for (int i = 0; i < 2; i++) {
            pnb_vec3 rest = pnb_vec3_add(offset_of(g, g->clav[i]), offset_of(g, g->arm[i]));
            pnb_vec3 sh = pnb_vec3_add(chest_p, pnb_quat_rotate(chest_q, rest));
            pnb_vec3 grip = pnb_vec3_add(*c, pnb_vec3_scale(d, (i == 0 ? -0.5 : 0.5) * spacing));
            pnb_vec3 v = pnb_vec3_sub(grip, sh);
            double len = g->upper[i] + g->lower[i], r = pnb_vec3_norm(v) / len;
            double out = k * log1p(exp((REACH_LO - r) / k)) - k * log1p(exp((r - REACH_HI) / k));
            push = pnb_vec3_add(push, pnb_vec3_scale(pnb_vec3_normalize(v), out * len));
        }
        *c = pnb_vec3_add(*c, push);
    }
}

/* See synth_internal.h. */
int pnb_synth_solve(const pnb_synth_rig *g, const pnb_synth_frame *fr, double dt,
                    pnb_synth_arm *arms, pnb_quat *lq, pnb_vec3 *gp, pnb_quat *gq,
                    pnb_synth_stats *stats)
{
    const pnb_synth_frame *st = fr;
    int clamped = 0;

    /* Root over the feet: its ground point between the two mid-feet. */
    pnb_vec3 mid[2];
    for (int i = 0; i < 2; i++)
        mid[i] = pnb_vec3_add((pnb_vec3){st->foot[i].x, 0, st->foot[i].z},
                              pnb_quat_rotate(st->foot_q[i], (pnb_vec3){0, 0, 5.0}));
    pnb_vec3 root = pnb_vec3_add(pnb_vec3_scale(mid[0], 1.0 - st->weight),
                                 pnb_vec3_scale(mid[1], st->weight));
    root.x += st->shift.x;
    root.z += st->shift.z;

    /* Hip height: the farther leg reaches ext of its length from hip joint
     * to its ankle on the floor; a soft minimum keeps it smooth. */
    double h[2];
    for (int i = 0; i < 2; i++) {
        pnb_vec3 hj = pnb_quat_rotate(st->root, offset_of(g, g->upleg[i]));
        double dx = root.x + hj.x - st->foot[i].x, dz = root.z + hj.z - st->foot[i].z;
        double r = st->ext * (g->thigh[i] + g->shin[i]);
        double v = r * r - dx * dx - dz * dz;
        if (v < 0.25 * r * r) return -1;
        h[i] = g->ankle_h - hj.y + sqrt(v);
    }
    root.y = softmin(h[0], h[1], 1.5);
    gp[g->hips] = root;
    gq[g->hips] = st->root;
    lq[g->hips] = st->root;

    /* Legs: knee towards the toes, a little outward; foot flat, turned to
     * its own yaw, so its toe End Site stays on the floor. */
    for (int i = 0; i < 2; i++) {
        const double out = i == 0 ? -0.15 : 0.15;
        pnb_vec3 a = pnb_vec3_add(root, pnb_quat_rotate(st->root, offset_of(g, g->upleg[i])));
        pnb_vec3 target = {st->foot[i].x, g->ankle_h + st->foot[i].y, st->foot[i].z};
        pnb_vec3 pole = pnb_quat_rotate(st->foot_q[i], (pnb_vec3){out, 0, 1});
        pnb_vec3 b1, e1, b2, e2;
        double reach = ik2(a, target, g->thigh[i], g->shin[i], pole, (pnb_vec3){0, 0, 1}, &b1,
                           &e1, &b2, &e2);
        note_reach(stats, 0, reach, &clamped);
        const pnb_vec3 down = pnb_vec3_normalize(offset_of(g, g->leg[i]));
        const pnb_vec3 knee0 = {0, 0, 1};
        pnb_quat q1 = frame_rot(down, knee0, b1, e1), q2 = frame_rot(down, knee0, b2, e2);
        lq[g->upleg[i]] = pnb_quat_mul(pnb_quat_conj(st->root), q1);
        lq[g->leg[i]] = pnb_quat_mul(pnb_quat_conj(q1), q2);
        lq[g->foot[i]] = pnb_quat_mul(pnb_quat_conj(q2), st->foot_q[i]);
    }

    /* Torso; the head looks where keyed, the neck taking a share. */
    for (int k = 0; k < 4; k++) {
        lq[g->spine[k]] = st->spine[k];
        chain(g, lq, gp, gq, g->spine[k]);
    }
    int chest = g->spine[3];
    pnb_quat look = st->look;
    pnb_quat need = pnb_quat_mul(pnb_quat_conj(gq[chest]), look);
    lq[g->neck] = pnb_quat_slerp(pnb_quat_identity(), need, LOOK_NECK);
    chain(g, lq, gp, gq, g->neck);
    lq[g->head] = pnb_quat_mul(pnb_quat_conj(gq[g->neck]), look);
    chain(g, lq, gp, gq, g->head);

    /* The naginata: grip centre (from the root) and the pole towards the
     * blade; the left hand holds nearer the blade. */
    pnb_vec3 d = pnb_quat_rotate(st->dir, (pnb_vec3){0, 0, 1});
    pnb_vec3 c = pnb_vec3_add(root, st->grip);
    keep_in_reach(g, gp[chest], gq[chest], d, st->spacing, &c);
    for (int i = 0; i < 2; i++) {
        pnb_vec3 grip = pnb_vec3_add(c, pnb_vec3_scale(d, (i == 0 ? -0.5 : 0.5) * st->spacing));

        /* Clavicle: a share of the turn towards the hand's target. */
        int cl = g->clav[i];
        gp[cl] = pnb_vec3_add(gp[chest], pnb_quat_rotate(gq[chest], offset_of(g, cl)));
        pnb_vec3 want = pnb_quat_rotate(pnb_quat_conj(gq[chest]), pnb_vec3_sub(grip, gp[cl]));
        pnb_quat swing = pnb_quat_between(offset_of(g, g->arm[i]), want);
        lq[cl] = pnb_quat_slerp(pnb_quat_identity(), swing, CLAVICLE_FOLLOW);
        chain(g, lq, gp, gq, cl);
        chain(g, lq, gp, gq, g->arm[i]);
        pnb_vec3 sh = gp[g->arm[i]];

        arm_goal goal = {sh, grip, d, st->elbow[i],
                         pnb_quat_rotate(gq[chest], (pnb_vec3){i == 0 ? -1.0 : 1.0, 0, 0}),
                         gq[cl]};
        arm_out o;
        arm_solve(g, i, &goal, dt, &arms[i], &o);
        note_reach(stats, 1, o.reach, &clamped);
        stats->twist = fmax(stats->twist, fabs(o.twist) * (180.0 / PI));
        /* The forearm takes a share of the wrist's turn about its own axis
         * (pronation), at most FOREARM_TWIST_MAX. */
        double tw = fabs(o.twist);
        double share = tw > 0.0 ? fmin(FOREARM_TWIST, FOREARM_TWIST_MAX / tw) : 0.0;
        pnb_quat q1 = o.q1, qh = o.qh;
        pnb_quat q2 = pnb_quat_mul(o.q2, pnb_quat_slerp(pnb_quat_identity(), o.tw, share));
        lq[g->arm[i]] = pnb_quat_mul(pnb_quat_conj(gq[cl]), q1);
        lq[g->forearm[i]] = pnb_quat_mul(pnb_quat_conj(q1), q2);
        lq[g->hand[i]] = pnb_quat_mul(pnb_quat_conj(q2), qh);
    }
    for (int j = 0; j < g->skel.njoints; j++)
        if (g->finger[j]) lq[j] = g->fixed[j];
    stats->clamped += clamped;
    return 0;
}
