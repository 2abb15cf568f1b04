/* The splicer's inference interface: stream-rate positions in and out
 * around the connector (model/infer.h for the steps and their reasons). */
#include "model/infer.h"

#include <limits.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "model/checkpoint.h"
#include "model/connector.h"
#include "model/contact.h"
#include "model/gate.h"
#include "model/retarget.h"
#include "model/window.h"
#include "src/bvh/features.h"
#include "src/bvh/jointmap.h"
#include "src/bvh/resample.h"

#define NJ3 (PNB_MODEL_NJOINTS * 3)
#define NN_VIEWS 4

struct nn_runtime {
    nn_connector c[NN_MODEL_MAX_MEMBERS]; /* the model's members (one, or an
                                             ensemble's), each run on every view */
    int nm;
    nn_sidecar sc;
    double R;             /* model rate, fps */
    int ctx, min_gap, max_gap;
    /* Model-rate buffers, sized for max_gap (W = 2 ctx + max_gap frames). */
    float *pos;           /* (W, 63) the joined curve X1, Z, X2 in cm */
    /* Per view v: bit 0 the mirror image (step 3b), bit 1 played
     * backwards (X2 reversed before X1 reversed); view 0 is the motion as
     * given. */
    float *f1[NN_VIEWS], *f2[NN_VIEWS]; /* (ctx, 64) raw features of X1, X2 */
    float *s1[NN_VIEWS], *s2[NN_VIEWS]; /* (ctx, 64) the same standardised */
    float *zf[NN_VIEWS];  /* (max_gap + 2, 64) X1 last, Z, X2 first, raw */
    float *zp[NN_VIEWS];  /* (max_gap + 2, 63) their positions */
    float root[NN_VIEWS][4]; /* the root target of each view */
    double th0[NN_VIEWS], th1[NN_VIEWS]; /* X1's last and X2's first heading */
    float *v1[NN_VIEWS], *v2[NN_VIEWS]; /* (ctx, 63) each view's X1 and X2 */
    float *vz;            /* (max_gap, 63) a view's gap, turned back */
    int mirror;           /* 1: average with the mirror view (the default) */
    int reverse;          /* 1: average with the backwards views */
    double jerk_weight;   /* step 4b, nn_runtime_set_smoothing; < 0: by the gap */
    int bone_fit;         /* step 4b, nn_runtime_set_bone_fit */
    int gate;             /* step 4c, nn_runtime_set_gate */
    int contact;          /* step 4d, nn_runtime_set_contact */
    int retarget;         /* steps 1b and 3d, nn_runtime_set_retarget */
    nn_skeleton sk;       /* the training proportions, when has_sk */
    int has_sk;
    float *r1, *r2;       /* (ctx, 63) X1 and X2 in those proportions */
    nn_gate_info gi;      /* the last connect's gate */
    nn_gate_bounds gb;    /* the rule's bounds, the sidecar's or NN_GATE_* */
    char gate_note[320];  /* nn_runtime_gate_note; empty with the model's own */
    float *hz;            /* (max_gap, 63) the Hermite fill, step 4c */
    float *acc1, *acc2;   /* (max_gap, 63) the spread sums over the fills */
    float *gw;            /* nn_gate_novelty_floats scratch */
    double *js;           /* NN_JERK_SCRATCH(max_gap, 63) doubles, owned */
    float *mem;           /* the one block behind the buffers, owned */
};

void nn_runtime_free(nn_runtime *rt)
{
    if (!rt) return;
    for (int k = 0; k < rt->nm; k++) nn_connector_free(&rt->c[k]);
    nn_sidecar_free(&rt->sc);
    free(rt->mem);
    free(rt->js);
    free(rt);
}

int nn_runtime_load(nn_runtime **out, const char *pnm_path, pnb_err *err)
{
    *out = NULL;
    nn_runtime *rt = calloc(1, sizeof *rt);
    if (!rt) return pnb_err_set(err, "%s: out of memory", pnm_path);
    /* A batch of up to four: the motion, its mirror image and both played
     * backwards, in one pass. */
    if (nn_model_load_members(pnm_path, NN_VIEWS, rt->c, NN_MODEL_MAX_MEMBERS, &rt->nm, &rt->sc,
                              err) < 0) {
        free(rt);
        return -1;
    }
    const nn_conn_config *cfg = &rt->c[0].cfg;
    rt->R = (double)cfg->rate;
    rt->ctx = cfg->context;
    rt->min_gap = cfg->min_gap < 1 ? 1 : cfg->min_gap;
    rt->max_gap = cfg->max_gap;
    if (!(rt->R > 0.0) || rt->ctx < 3 || rt->max_gap < rt->min_gap) {
        pnb_err_set(err, "%s: model rate %d, context %d or gaps %d..%d unusable", pnm_path,
                    cfg->rate, cfg->context, cfg->min_gap, cfg->max_gap);
        nn_runtime_free(rt);
        return -1;
    }
    size_t W = (size_t)(2 * rt->ctx + rt->max_gap), G = (size_t)(rt->max_gap + 2);
    size_t nc = (size_t)rt->ctx * NN_FEAT;
    size_t n = W * NJ3 + NN_VIEWS * (4 * nc + G * NN_FEAT + G * NJ3 + 2 * (size_t)rt->ctx * NJ3)
               + (size_t)rt->max_gap * NJ3 + 2 * (size_t)rt->ctx * NJ3;
    size_t ng = 3 * (size_t)rt->max_gap * NJ3 + nn_gate_novelty_floats(cfg->m, cfg->w0, rt->ctx);
    rt->mem = malloc((n + ng) * sizeof *rt->mem);
    rt->js = malloc(NN_JERK_SCRATCH(rt->max_gap, NJ3) * sizeof *rt->js);
    if (!rt->mem || !rt->js) {
        nn_runtime_free(rt);
        return pnb_err_set(err, "%s: out of memory", pnm_path);
    }
    float *p = rt->mem;
    rt->pos = p, p += W * NJ3;
    for (int v = 0; v < NN_VIEWS; v++) {
        rt->f1[v] = p, p += nc;
        rt->f2[v] = p, p += nc;
        rt->s1[v] = p, p += nc;
        rt->s2[v] = p, p += nc;
        rt->zf[v] = p, p += G * NN_FEAT;
        rt->zp[v] = p, p += G * NJ3;
        rt->v1[v] = p, p += (size_t)rt->ctx * NJ3;
        rt->v2[v] = p, p += (size_t)rt->ctx * NJ3;
    }
    rt->vz = p, p += (size_t)rt->max_gap * NJ3;
    rt->r1 = p, p += (size_t)rt->ctx * NJ3;
    rt->r2 = p, p += (size_t)rt->ctx * NJ3;
    rt->hz = p, p += (size_t)rt->max_gap * NJ3;
    rt->acc1 = p, p += (size_t)rt->max_gap * NJ3;
    rt->acc2 = p, p += (size_t)rt->max_gap * NJ3;
    rt->gw = p;
    rt->gate = 1;
    rt->has_sk = rt->sc.has_skeleton;
    rt->sk = rt->sc.skeleton;
    rt->retarget = 0; /* off by default: model/README.md, "The retarget" */
    rt->gb = rt->sc.has_gate ? rt->sc.gate : nn_gate_bounds_default();
    if (!rt->sc.has_gate)
        snprintf(rt->gate_note, sizeof rt->gate_note,
                 "%.200s: no gate bounds in its sidecar; the gate uses the shipped model's "
                 "(model/gate.h)", pnm_path);
    rt->contact = 1;
    rt->jerk_weight = NN_RUNTIME_SMOOTH_AUTO;
    rt->bone_fit = 1;
    rt->mirror = 1;
    rt->reverse = cfg->trained_reversed != 0;
    *out = rt;
    return 0;
}

void nn_runtime_info(const nn_runtime *rt, double *model_rate, int *context, int *min_gap,
                     int *max_gap)
{
    if (model_rate) *model_rate = rt->R;
    if (context) *context = rt->ctx;
    if (min_gap) *min_gap = rt->min_gap;
    if (max_gap) *max_gap = rt->max_gap;
}

/* The gap is smoothed against jerk (step 4b, model/infer.h): the raw fill
 * wiggles from frame to frame.  One weight cannot serve every gap: the fill
 * at gap 15 is best with little smoothing, while at gap 30 only a heavy
 * weight keeps the jerk below linear interpolation's.  So the default
 * (NN_RUNTIME_SMOOTH_AUTO) follows the gap: 20 up to 15 model frames,
 * rising linearly to 300 at 30.  Model 1.0, `pnbridge eval`, four views:
 * 1.48 cm and 35 m/s^3 at gap 15, 3.20 cm and 19 m/s^3 at gap 30 (linear:
 * 45 and 21); the grid of weights is in model/README.md, "Smoothing". */
int nn_runtime_set_smoothing(nn_runtime *rt, double lam, pnb_err *err)
{
    if (!(lam >= 0.0 && lam <= NN_RUNTIME_MAX_JERK_WEIGHT) && lam != NN_RUNTIME_SMOOTH_AUTO)
        return pnb_err_set(err, "smoothing: weight %g must be in 0..%g", lam,
                           NN_RUNTIME_MAX_JERK_WEIGHT);
    rt->jerk_weight = lam;
    return 0;
}

double nn_runtime_smoothing(const nn_runtime *rt, int nz)
{
    if (rt->jerk_weight >= 0.0) return rt->jerk_weight;
    const double lo = NN_RUNTIME_JERK_WEIGHT_SHORT, hi = NN_RUNTIME_JERK_WEIGHT_LONG;
    double u = (double)(nz - NN_RUNTIME_JERK_KNEE)
               / (double)(NN_RUNTIME_JERK_FULL - NN_RUNTIME_JERK_KNEE);
    u = u < 0.0 ? 0.0 : u > 1.0 ? 1.0 : u;
    return lo + u * (hi - lo);
}

void nn_runtime_set_bone_fit(nn_runtime *rt, int on)
{
    rt->bone_fit = on != 0;
}

int nn_runtime_bone_fit(const nn_runtime *rt)
{
    return rt->bone_fit;
}

void nn_runtime_set_mirror(nn_runtime *rt, int on)
{
    rt->mirror = on != 0;
}

int nn_runtime_mirror(const nn_runtime *rt)
{
    return rt->mirror;
}

void nn_runtime_set_reverse(nn_runtime *rt, int on)
{
    rt->reverse = on != 0;
}

int nn_runtime_reverse(const nn_runtime *rt)
{
    return rt->reverse;
}

/* Share of root correction step k of n (1 <= k <= n): S(k / n) - S((k -
 * 1) / n) with S(x) = 3 x^2 - 2 x^3, so the shares sum to exactly 1 and
 * the correction's speed rises from almost 0 at each join (3 / n^2 of
 * the whole) to 1.5 times the equal share in the middle. */
static double smooth_share(int k, int n)
{
    return nn_smoothstep((double)k / (double)n) - nn_smoothstep((double)(k - 1) / (double)n);
}

/* Step 4's root pinning on zf (n + 1, 64), raw features, frame 0 X1's last
 * and frame n X2's first: the yaw rates and hip velocities of frames 1 ..
 * n are corrected by smooth_share, so that integrating from (h0 cm, th0
 * rad) at frame 0 reaches exactly h1 and th1 at frame n.  The same
 * integration as nn_pin_root (model/train.h), which spreads the
 * correction in equal shares instead: that is a constant velocity added
 * to the gap, so a velocity jump at both joins (the figures are above
 * nn_residual_smooth). */
static void pin_root_smooth(float *zf, int n, double leg, const double h0[3], double th0,
                            const double h1[3], double th1)
{
    double th = th0;
    for (int t = 1; t <= n; t++) th = pnb_wrap_angle(th + (double)zf[(size_t)t * NN_FEAT + 3]);
    double dth = pnb_wrap_angle(th1 - th);
    for (int t = 1; t <= n; t++)
        zf[(size_t)t * NN_FEAT + 3] += (float)(dth * smooth_share(t, n));
    /* The hip, integrated as pnb_features_to_positions does, with the
     * headings now final; the miss d is then handed out in world
     * coordinates, each share turned into its frame's heading. */
    double h[3] = {h0[0], h0[1], h0[2]};
    th = th0;
    for (int t = 1; t <= n; t++) {
        const float *f = zf + (size_t)t * NN_FEAT;
        th = pnb_wrap_angle(th + (double)f[3]);
        double c = cos(th), s = sin(th);
        h[0] += (c * (double)f[0] + s * (double)f[2]) * leg;
        h[1] += (double)f[1] * leg;
        h[2] += (-s * (double)f[0] + c * (double)f[2]) * leg;
    }
    double d[3] = {h1[0] - h[0], h1[1] - h[1], h1[2] - h[2]};
    th = th0;
    for (int t = 1; t <= n; t++) {
        float *f = zf + (size_t)t * NN_FEAT;
        th = pnb_wrap_angle(th + (double)f[3]);
        double c = cos(th), s = sin(th), w = smooth_share(t, n) / leg;
        f[0] += (float)(w * (c * d[0] - s * d[2]));
        f[1] += (float)(w * d[1]);
        f[2] += (float)(w * (s * d[0] + c * d[2]));
    }
}

/* Step 3 for view v: the features of P1 and P2 (ctx model frames each),
 * standardised, and where P2 starts relative to P1's end, for a connector
 * that reads the root target (the root hint, or a pinned canvas): in P1's
 * last heading frame and leg lengths. */
static int prepare_view(nn_runtime *rt, int v, const float *P1, const float *P2, double leg,
                        pnb_err *err)
{
    const int ctx = rt->ctx;
    const float *last = P1 + (size_t)(ctx - 1) * NJ3;
    if (pnb_features_from_positions(P1, ctx, leg, rt->f1[v], err) < 0 ||
        pnb_features_from_positions(P2, ctx, leg, rt->f2[v], err) < 0)
        return -1;
    size_t nc = (size_t)ctx * NN_FEAT;
    memcpy(rt->s1[v], rt->f1[v], nc * sizeof(float));
    memcpy(rt->s2[v], rt->f2[v], nc * sizeof(float));
    nn_standardise(rt->s1[v], ctx, NN_FEAT, rt->sc.mean, rt->sc.std);
    nn_standardise(rt->s2[v], ctx, NN_FEAT, rt->sc.mean, rt->sc.std);
    double th0 = pnb_heading(last, 0.0), th1 = pnb_heading(P2, th0);
    double dx = ((double)P2[0] - (double)last[0]) / leg, dy = ((double)P2[1] - (double)last[1]) / leg;
    double dz = ((double)P2[2] - (double)last[2]) / leg, cs = cos(th0), sn = sin(th0);
    float *r = rt->root[v];
    r[0] = (float)(cs * dx - sn * dz);
    r[1] = (float)dy;
    r[2] = (float)(sn * dx + cs * dz);
    r[3] = (float)pnb_wrap_angle(th1 - th0);
    rt->th0[v] = th0;
    rt->th1[v] = th1;
    return 0;
}

/* Step 4 for view v, once the connector has written its gap into zf[v]:
 * [P1 last, Z, P2 first] integrated from P1's last root and pinned to
 * P2's; the nz gap poses go to Pz. */
static int finish_view(nn_runtime *rt, int v, const float *P1, const float *P2, int nz,
                       double leg, float *Pz, pnb_err *err)
{
    const int ctx = rt->ctx;
    const float *last = P1 + (size_t)(ctx - 1) * NJ3;
    float *zf = rt->zf[v];
    nn_unstandardise(zf + NN_FEAT, nz, NN_FEAT, rt->sc.mean, rt->sc.std);
    memcpy(zf, rt->f1[v] + (size_t)(ctx - 1) * NN_FEAT, NN_FEAT * sizeof *zf);
    memcpy(zf + (size_t)(nz + 1) * NN_FEAT, rt->f2[v], NN_FEAT * sizeof *zf);
    double h0[3] = {last[0], last[1], last[2]}, h1[3] = {P2[0], P2[1], P2[2]};
    pin_root_smooth(zf, nz + 1, leg, h0, rt->th0[v], h1, rt->th1[v]);
    if (pnb_features_to_positions(zf, nz + 2, leg, h0, rt->th0[v], rt->zp[v], err) < 0)
        return -1;
    memcpy(Pz, rt->zp[v] + NJ3, (size_t)nz * NJ3 * sizeof *Pz);
    return 0;
}

/* Weight of view v in the mean of step 4 at gap frame k of nz, so that
 * the weights of the views filled sum to their count at every frame.
 * Each view is integrated from its own X1 (for a view played backwards,
 * the motion's X2), so its root is nearest the truth there and drifts
 * until the pin pulls it onto its X2.  With reverse averaging, the views
 * forwards in time therefore weigh 2 (1 - u) and those played backwards
 * 2 u, u = (k + 1) / (nz + 1): each direction counts most next to the
 * context it starts from, and the two count equally in the middle.
 * Without it every view weighs 1.  (Against the plain mean, on model 0.4:
 * the root error 1.19 cm instead of 1.21 at gap 15; model/README.md.) */
static float view_weight(const nn_runtime *rt, int v, int k, int nz)
{
    if (!rt->reverse) return 1.0f;
    double u = (double)(k + 1) / (double)(nz + 1);
    return (float)(2.0 * ((v & 2) ? u : 1.0 - u));
}

/* The mirror image of T poses (T, 63) in place: x negated, left and right
 * swapped.  Which horizontal axis is negated does not matter: the two
 * choices differ by a half turn about +Y, which the features do not see. */
static void mirror_poses(float *pos, int T)
{
    static const int partner[PNB_MODEL_NJOINTS] = {
        [PNB_MJ_HIPS] = PNB_MJ_HIPS,
        [PNB_MJ_RIGHT_UP_LEG] = PNB_MJ_LEFT_UP_LEG, [PNB_MJ_RIGHT_LEG] = PNB_MJ_LEFT_LEG,
        [PNB_MJ_RIGHT_FOOT] = PNB_MJ_LEFT_FOOT,
        [PNB_MJ_LEFT_UP_LEG] = PNB_MJ_RIGHT_UP_LEG, [PNB_MJ_LEFT_LEG] = PNB_MJ_RIGHT_LEG,
        [PNB_MJ_LEFT_FOOT] = PNB_MJ_RIGHT_FOOT,
        [PNB_MJ_SPINE] = PNB_MJ_SPINE, [PNB_MJ_SPINE1] = PNB_MJ_SPINE1,
        [PNB_MJ_SPINE2] = PNB_MJ_SPINE2, [PNB_MJ_SPINE3] = PNB_MJ_SPINE3,
        [PNB_MJ_NECK] = PNB_MJ_NECK, [PNB_MJ_HEAD] = PNB_MJ_HEAD,
        [PNB_MJ_RIGHT_SHOULDER] = PNB_MJ_LEFT_SHOULDER, [PNB_MJ_RIGHT_ARM] = PNB_MJ_LEFT_ARM,
        [PNB_MJ_RIGHT_FORE_ARM] = PNB_MJ_LEFT_FORE_ARM, [PNB_MJ_RIGHT_HAND] = PNB_MJ_LEFT_HAND,
        [PNB_MJ_LEFT_SHOULDER] = PNB_MJ_RIGHT_SHOULDER, [PNB_MJ_LEFT_ARM] = PNB_MJ_RIGHT_ARM,
        [PNB_MJ_LEFT_FORE_ARM] = PNB_MJ_RIGHT_FORE_ARM, [PNB_MJ_LEFT_HAND] = PNB_MJ_RIGHT_HAND,
    };
    float t[NJ3];
    for (int f = 0; f < T; f++) {
        float *p = pos + (size_t)f * NJ3;
        for (int j = 0; j < PNB_MODEL_NJOINTS; j++) {
            float *q = t + 3 * partner[j];
            q[0] = -p[3 * j];
            q[1] = p[3 * j + 1];
            q[2] = p[3 * j + 2];
        }
        memcpy(p, t, sizeof t);
    }
}

/* View v's X1 and X2 (step 3b) from the motion's P1 and P2 (ctx frames
 * each): played backwards, X1 is P2 reversed and X2 is P1 reversed. */
static void make_view(nn_runtime *rt, int v, const float *P1, const float *P2)
{
    size_t n = (size_t)rt->ctx * NJ3 * sizeof(float);
    memcpy(rt->v1[v], v & 2 ? P2 : P1, n);
    memcpy(rt->v2[v], v & 2 ? P1 : P2, n);
    if (v & 2) {
        nn_reverse_frames(rt->v1[v], rt->ctx, NJ3);
        nn_reverse_frames(rt->v2[v], rt->ctx, NJ3);
    }
    if (v & 1) {
        mirror_poses(rt->v1[v], rt->ctx);
        mirror_poses(rt->v2[v], rt->ctx);
    }
}

static int rate_ok(double rate)
{
    return rate > 0.0 && isfinite(rate) && rate < 1e6;
}

int nn_runtime_context_frames(const nn_runtime *rt, double rate)
{
    if (!rate_ok(rate)) return -1;
    /* X1 spans (ctx - 1) model frames back from x1's last frame; the 1e-9
     * keeps an exact multiple (120 / 30 * 9 = 36) from rounding up. */
    return (int)ceil((double)(rt->ctx - 1) * rate / rt->R - 1e-9) + 1;
}

/* The model gap of a stream gap, before the min_gap clamp. */
static long model_gap(const nn_runtime *rt, int gap, double rate)
{
    return lround((double)gap * rt->R / rate);
}

int nn_runtime_model_gap(const nn_runtime *rt, int gap, double rate)
{
    if (!rate_ok(rate) || gap < 1) return -1;
    long nz = model_gap(rt, gap, rate);
    return nz < rt->min_gap ? rt->min_gap : nz > INT_MAX ? INT_MAX : (int)nz;
}

int nn_runtime_members(const nn_runtime *rt)
{
    return rt->nm;
}

int nn_runtime_max_gap(const nn_runtime *rt, double rate)
{
    if (!rate_ok(rate)) return -1;
    /* round(g R / r) <= max_gap holds for g below about (max_gap + 0.5) r
     * / R; step from just above that down to the exact limit. */
    int g = (int)floor(((double)rt->max_gap + 0.5) * rate / rt->R) + 1;
    while (g > 0 && model_gap(rt, g, rate) > rt->max_gap) g--;
    return g;
}

/* Index of the first non-finite value of n floats, or -1. */
static long first_bad(const float *v, size_t n)
{
    for (size_t i = 0; i < n; i++)
        if (!isfinite(v[i])) return (long)i;
    return -1;
}

/* Step 4b's bone fit on the nz gap poses, when it is on.  Eight sweeps:
 * the spread of bone lengths at gap 15 is 0.356 cm after 4, 0.336 after 8
 * and 0.331 after 16, on model 0.3 (model/README.md, "Bone fit"). */
static void fit_gap_bones(const nn_runtime *rt, float *Pz, int nz,
                          const double len[PNB_MODEL_NJOINTS])
{
    for (int f = 0; f < nz && rt->bone_fit; f++)
        pnb_model_fit_bones(Pz + (size_t)f * NJ3, len, NN_RUNTIME_BONE_PASSES);
}

/* Step 4c: the gate's signals, its shares and the gated fill in Pz
 * (model/gate.h).  The connector's standardised contexts of view 0 (the
 * motion as given) are the autoencoder's input. */
static void gate_fill(nn_runtime *rt, const float *P1, const float *P2, float *Pz, int nz,
                      int fills, double leg, const double len[PNB_MODEL_NJOINTS])
{
    nn_gate_info *gi = &rt->gi;
    const nn_connector *c = &rt->c[0];
    nn_hermite_gap(P1, P2, rt->ctx, nz, NJ3, rt->hz);
    gi->novelty = nn_gate_novelty(nn_params_get(&c->p, 0), nn_params_get(&c->p, 1), c->cfg.m,
                                  c->cfg.w0, rt->s1[0], rt->s2[0], rt->ctx, rt->gw);
    nn_gate_spread(rt->acc1, rt->acc2, fills, nz, leg, &gi->spread_root, &gi->spread_pose);
    nn_gate_residual(Pz, rt->hz, nz, leg, &gi->resid_root, &gi->resid_pose);
    nn_gate_motion(P1, P2, rt->ctx, rt->R, leg, &gi->motion_root, &gi->motion_pose);
    gi->turn = nn_gate_turn(rt->f1[0], rt->f2[0], rt->ctx, rt->R);
    gi->skeleton = -1.0;
    if (!rt->retarget && rt->sc.learnt.n > 0) {
        double bones[PNB_MODEL_NJOINTS] = {0.0};
        for (int j = 1; j < PNB_MODEL_NJOINTS; j++) bones[j] = len[j] / leg;
        gi->skeleton = nn_skeleton_distance(&rt->sc.learnt, bones);
    }
    gi->g_root = gi->g_pose = 1.0;
    if (rt->gate) nn_gate_decide(gi, &rt->gb);
    if (gi->g_root < 1.0 || gi->g_pose < 1.0) nn_gate_blend(Pz, rt->hz, nz, gi->g_root, gi->g_pose);
}

void nn_runtime_set_gate(nn_runtime *rt, int on)
{
    rt->gate = on != 0;
}

int nn_runtime_gate(const nn_runtime *rt)
{
    return rt->gate;
}

int nn_runtime_gate_bounds(const nn_runtime *rt, nn_gate_bounds *out)
{
    *out = rt->gb;
    return rt->sc.has_gate;
}

const char *nn_runtime_gate_note(const nn_runtime *rt)
{
    return rt->gate_note[0] ? rt->gate_note : NULL;
}

void nn_runtime_set_retarget(nn_runtime *rt, int on)
{
    rt->retarget = on != 0 && rt->has_sk;
}

int nn_runtime_retarget(const nn_runtime *rt)
{
    return rt->retarget;
}

void nn_runtime_set_contact(nn_runtime *rt, int on)
{
    rt->contact = on != 0;
}

int nn_runtime_contact(const nn_runtime *rt)
{
    return rt->contact;
}

void nn_runtime_gate_info(const nn_runtime *rt, nn_gate_info *out)
{
    *out = rt->gi;
}

int nn_runtime_connect(nn_runtime *rt, const float *x1, int n1, const float *x2, int n2,
                       double rate, int gap, float *z, pnb_err *err)
{
    if (!rate_ok(rate)) return pnb_err_set(err, "connect: rate %g fps is not positive", rate);
    if (!x1 || !x2 || !z) return pnb_err_set(err, "connect: NULL frames");
    int need = nn_runtime_context_frames(rt, rate), gmax = nn_runtime_max_gap(rt, rate);
    if (gap < 1) return pnb_err_set(err, "connect: gap of %d frames (at least 1)", gap);
    if (gap > gmax)
        return pnb_err_set(err, "connect: gap too long: %d frames at %g fps (at most %d, "
                           "%d model frames)", gap, rate, gmax, rt->max_gap);
    if (n1 < need || n2 < need)
        return pnb_err_set(err, "connect: too few context frames: x1 %d, x2 %d, need %d at %g fps",
                           n1, n2, need, rate);
    /* Only the frames the cubic can touch are read and checked. */
    int m1 = n1 < need + 2 ? n1 : need + 2, m2 = n2 < need + 2 ? n2 : need + 2;
    const float *t1 = x1 + (size_t)(n1 - m1) * NJ3;
    long bad = first_bad(t1, (size_t)m1 * NJ3);
    if (bad >= 0)
        return pnb_err_set(err, "connect: non-finite value in x1 frame %ld",
                           (long)(n1 - m1) + bad / NJ3);
    if ((bad = first_bad(x2, (size_t)m2 * NJ3)) >= 0)
        return pnb_err_set(err, "connect: non-finite value in x2 frame %ld", bad / NJ3);

    const int ctx = rt->ctx;
    int nz = nn_runtime_model_gap(rt, gap, rate);
    const double step = rate / rt->R; /* stream frames per model frame */

    /* 1. X1 and X2 at the model rate into the joined curve's ends. */
    float *P1 = rt->pos, *Pz = rt->pos + (size_t)ctx * NJ3, *P2 = Pz + (size_t)nz * NJ3;
    for (int i = 0; i < ctx; i++) {
        pnb_resample_at(t1, m1, NJ3, (double)(m1 - 1) - (double)(ctx - 1 - i) * step,
                        PNB_INTERP_CUBIC, P1 + (size_t)i * NJ3);
        pnb_resample_at(x2, m2, NJ3, (double)i * step, PNB_INTERP_CUBIC, P2 + (size_t)i * NJ3);
    }
    /* Exact ends, so the joins land on the given poses bit for bit. */
    memcpy(P1 + (size_t)(ctx - 1) * NJ3, t1 + (size_t)(m1 - 1) * NJ3, NJ3 * sizeof *P1);
    memcpy(P2, x2, NJ3 * sizeof *P2);

    const float *last = P1 + (size_t)(ctx - 1) * NJ3;
    double leg = pnb_leg_length(last);
    if (!(leg > 1e-3))
        return pnb_err_set(err, "connect: x1's last pose is degenerate (leg length %g cm)", leg);

    /* The context's bone lengths, the mean of X1's last pose's and X2's
     * first's: the gap's own (steps 3d and 4b). */
    double len[PNB_MODEL_NJOINTS], len2[PNB_MODEL_NJOINTS];
    pnb_model_bone_lengths(last, len);
    pnb_model_bone_lengths(P2, len2);
    for (int j = 0; j < PNB_MODEL_NJOINTS; j++) len[j] = 0.5 * (len[j] + len2[j]);
    /* 1b. X1 and X2 in the training skeleton's proportions at this leg
     * length (model/retarget.h); the network sees those. */
    const float *Q1 = P1, *Q2 = P2;
    if (rt->retarget) {
        double tl[PNB_MODEL_NJOINTS];
        for (int j = 0; j < PNB_MODEL_NJOINTS; j++) tl[j] = rt->sk.bones[j] * leg;
        nn_skeleton_apply(P1, rt->r1, ctx, tl);
        nn_skeleton_apply(P2, rt->r2, ctx, tl);
        Q1 = rt->r1, Q2 = rt->r2;
    }

    /* 3. Features, standardised, and the root target of each view; 3b.
     * the mirror and backwards views. */
    int views[NN_VIEWS], nv = 0;
    for (int v = 0; v < NN_VIEWS; v++)
        if ((!(v & 1) || rt->mirror) && (!(v & 2) || rt->reverse)) views[nv++] = v;
    const float *s1[NN_VIEWS], *s2[NN_VIEWS], *roots[NN_VIEWS];
    float *zs[NN_VIEWS];
    for (int i = 0; i < nv; i++) {
        int v = views[i];
        make_view(rt, v, Q1, Q2);
        if (prepare_view(rt, v, rt->v1[v], rt->v2[v], leg, err) < 0)
            return pnb_err_prefix(err, "connect");
        s1[i] = rt->s1[v], s2[i] = rt->s2[v], roots[i] = rt->root[v];
        zs[i] = rt->zf[v] + NN_FEAT;
    }
    /* 4. Each member on all views in one batch; each view back to
     * positions, turned back to the motion's own time and side; the mean
     * over members and views, the two directions of time cross-faded
     * (view_weight). */
    memset(Pz, 0, (size_t)nz * NJ3 * sizeof *Pz);
    memset(rt->acc1, 0, (size_t)nz * NJ3 * sizeof *rt->acc1);
    memset(rt->acc2, 0, (size_t)nz * NJ3 * sizeof *rt->acc2);
    for (int k = 0; k < rt->nm; k++) {
        if (nn_connector_infer_batch(&rt->c[k], nv, s1, s2, nz, roots, zs, err) < 0)
            return pnb_err_prefix(err, "connect");
        for (int i = 0; i < nv; i++) {
            int v = views[i];
            if (finish_view(rt, v, rt->v1[v], rt->v2[v], nz, leg, rt->vz, err) < 0)
                return pnb_err_prefix(err, "connect");
            if (v & 1) mirror_poses(rt->vz, nz);
            if (v & 2) nn_reverse_frames(rt->vz, nz, NJ3);
            nn_gate_spread_add(rt->acc1, rt->acc2, rt->vz, nz);
            for (int f = 0; f < nz; f++) {
                float w = view_weight(rt, v, f, nz) / (float)(nv * rt->nm);
                float *dst = Pz + (size_t)f * NJ3;
                const float *src = rt->vz + (size_t)f * NJ3;
                for (int q = 0; q < NJ3; q++) dst[q] += w * src[q];
            }
        }
    }
    /* 3d. The fill back in this skeleton's own proportions, the
     * directions of its bones kept. */
    if (rt->retarget) nn_skeleton_apply(Pz, Pz, nz, len);
    /* 4b. The bone lengths of the context restored in every gap pose; the
     * gap smoothed against jerk, the three context frames each side
     * fixed; the lengths restored once more (the smoothing shortens bones
     * that turn fast). */
    fit_gap_bones(rt, Pz, nz, len);
    nn_jerk_smooth(Pz, P1 + (size_t)(ctx - 3) * NJ3, P2, nz, NJ3, nn_runtime_smoothing(rt, nz),
                   rt->js);
    fit_gap_bones(rt, Pz, nz, len);
    if (first_bad(Pz, (size_t)nz * NJ3) >= 0)
        return pnb_err_set(err, "connect: the model produced a non-finite pose");
    gate_fill(rt, P1, P2, Pz, nz, nv * rt->nm, leg, len);
    if (rt->contact) nn_contact_pin(P1, P2, ctx, rt->R, leg, Pz, nz);

    /* 5. The gap's stream times on the joined curve, stretched from the
     * model gap's nz + 1 steps to the stream gap's gap + 1. */
    int W = 2 * ctx + nz;
    double scale = (double)(nz + 1) / (double)(gap + 1);
    for (int k = 0; k < gap; k++)
        pnb_resample_at(rt->pos, W, NJ3, (double)(ctx - 1) + (double)(k + 1) * scale,
                        PNB_INTERP_CUBIC, z + (size_t)k * NJ3);
    return 0;
}
