/* The synthetic kata engine: keyframe tracks, minimum-jerk easing, the
 * idle sway, and the conversion to BVH channels.  The body is solved each
 * frame by synth_body.c; the kata themselves (the scripts) are in
 * synth_kata.c.
 *
 * Frames.  World axes are the built-in skeleton's: +Y up, +Z forward (to
 * the opponent), the performer's left on +X; cm and degrees.  Index 0 of
 * every per-side array is the right side, 1 the left, as the skeleton
 * lists them.
 */
#include "src/synth/synth.h"
#include "src/synth/synth_internal.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

static const double PI = 3.14159265358979323846;

/* ---- tracks ------------------------------------------------------------ */

static double minjerk(double u)
{
    if (u <= 0.0) return 0.0;
    if (u >= 1.0) return 1.0;
    return u * u * u * (10.0 + u * (-15.0 + 6.0 * u));
}

static double lerp(double a, double b, double s) { return a + (b - a) * s; }

static pnb_vec3 lerp3(const double a[3], const double b[3], double s)
{
    return (pnb_vec3){lerp(a[0], b[0], s), lerp(a[1], b[1], s), lerp(a[2], b[2], s)};
}

/* Directions: along the great circle between a and b (any lengths). */
static pnb_vec3 slerp3(const double a[3], const double b[3], double s)
{
    pnb_vec3 u = pnb_vec3_normalize((pnb_vec3){a[0], a[1], a[2]});
    pnb_vec3 v = pnb_vec3_normalize((pnb_vec3){b[0], b[1], b[2]});
    double ang = atan2(pnb_vec3_norm(pnb_vec3_cross(u, v)), pnb_vec3_dot(u, v));
    if (ang < 1e-6)
        return pnb_vec3_normalize(pnb_vec3_add(u, pnb_vec3_scale(pnb_vec3_sub(v, u), s)));
    double sa = sin(ang);
    return pnb_vec3_add(pnb_vec3_scale(u, sin((1.0 - s) * ang) / sa),
                        pnb_vec3_scale(v, sin(s * ang) / sa));
}

static pnb_quat yaw_quat(double deg)
{
    return pnb_quat_axis_angle((pnb_vec3){0, 1, 0}, deg * (PI / 180.0));
}

/* The pole's rotation: +Z turned to azimuth az (towards +X) and elevation el. */
static pnb_quat dir_quat(const double dir[2])
{
    return pnb_quat_mul(yaw_quat(dir[0]),
                        pnb_quat_axis_angle((pnb_vec3){1, 0, 0}, -dir[1] * (PI / 180.0)));
}

static const double spine_share[4] = {0.2, 0.25, 0.25, 0.3};

static pnb_quat euler_scaled(double frac, const double deg[3])
{
    double d[3] = {deg[0] * frac, deg[1] * frac, deg[2] * frac};
    return pnb_quat_from_euler(PNB_YXZ, d);
}

/* The pair of keys (a, b) around t on track tr and the eased parameter:
 * keys not carrying the track are passed through, so its motion runs
 * from one key that carries it to the next. */
static double track_at(const pnb_synth_script *sc, unsigned tr, double t, const pnb_synth_key **a,
                       const pnb_synth_key **b)
{
    int prev = -1;
    for (int k = 0; k < sc->n; k++) {
        if (!(sc->keys[k].mask & tr)) continue;
        if (sc->keys[k].t > t && prev >= 0) {
            *a = &sc->keys[prev];
            *b = &sc->keys[k];
            return minjerk((t - (*a)->t) / ((*b)->t - (*a)->t));
        }
        prev = k;
    }
    /* At or after the track's last key (the first key carries every track). */
    *a = *b = &sc->keys[prev < 0 ? 0 : prev];
    return 0.0;
}

/* The tracks at time t into st; returns the weight of the idle sway. */
static double tracks_eval(const pnb_synth_script *sc, double t, pnb_synth_frame *st)
{
    const pnb_synth_key *a, *b;
    double s = track_at(sc, PNB_SYNTH_ROOT, t, &a, &b);
    double ra[3] = {a->s.heading, a->s.pitch, a->s.roll};
    double rb[3] = {b->s.heading, b->s.pitch, b->s.roll};
    st->root = pnb_quat_slerp(pnb_quat_from_euler(PNB_YXZ, ra),
                              pnb_quat_from_euler(PNB_YXZ, rb), s);
    st->weight = lerp(a->s.weight, b->s.weight, s);
    st->ext = lerp(a->s.ext, b->s.ext, s);
    st->shift = (pnb_vec3){0, 0, 0};
    double sway = lerp(a->s.sway, b->s.sway, s);

    s = track_at(sc, PNB_SYNTH_TORSO, t, &a, &b);
    for (int k = 0; k < 4; k++)
        st->spine[k] = pnb_quat_slerp(euler_scaled(spine_share[k], a->s.spine),
                                      euler_scaled(spine_share[k], b->s.spine), s);
    double la[3] = {a->s.look[0], a->s.look[1], 0}, lb[3] = {b->s.look[0], b->s.look[1], 0};
    st->look = pnb_quat_slerp(pnb_quat_from_euler(PNB_YXZ, la),
                              pnb_quat_from_euler(PNB_YXZ, lb), s);

    s = track_at(sc, PNB_SYNTH_WEAPON, t, &a, &b);
    st->grip = lerp3(a->s.grip, b->s.grip, s);
    /* 4s(1 - s): the bulge, at rest at both ends like the ease itself. */
    st->grip = pnb_vec3_add(st->grip, pnb_vec3_scale((pnb_vec3){b->s.arc[0], b->s.arc[1],
                                                                b->s.arc[2]},
                                                     4.0 * s * (1.0 - s)));
    st->dir = pnb_quat_slerp(dir_quat(a->s.dir), dir_quat(b->s.dir), s);
    st->spacing = lerp(a->s.spacing, b->s.spacing, s);
    for (int i = 0; i < 2; i++) st->elbow[i] = slerp3(a->s.elbow[i], b->s.elbow[i], s);

    for (int i = 0; i < 2; i++) {
        s = track_at(sc, i == 0 ? PNB_SYNTH_FOOT_R : PNB_SYNTH_FOOT_L, t, &a, &b);
        st->foot[i] = (pnb_vec3){lerp(a->s.foot[i][0], b->s.foot[i][0], s),
                                 b->s.lift[i] * 4.0 * s * (1.0 - s),
                                 lerp(a->s.foot[i][1], b->s.foot[i][1], s)};
        st->foot_q[i] = pnb_quat_slerp(yaw_quat(a->s.foot[i][2]), yaw_quat(b->s.foot[i][2]), s);
    }
    return sway;
}

/* ---- idle sway: small smooth signals with seeded frequencies ----------- */

enum { SW_X, SW_Z, SW_ROLL, SW_BREATH, SW_GX, SW_GY, SW_GZ, SW_AZ, SW_EL, SW_LOOKY, SW_LOOKP,
       SW_N };

/* Amplitude (cm or deg) and frequency band (Hz) of each signal. */
static const double sway_amp[SW_N] = {1.2, 0.6, 0.8, 0.7, 0.6, 0.6, 0.6, 0.8, 0.8, 0.8, 0.6};
static const double sway_band[SW_N][2] = {
    {0.07, 0.15}, {0.07, 0.15}, {0.07, 0.15}, {0.22, 0.30}, {0.15, 0.40}, {0.15, 0.40},
    {0.15, 0.40}, {0.15, 0.40}, {0.15, 0.40}, {0.10, 0.30}, {0.10, 0.30}};

void pnb_synth_sway_init(pnb_synth_sway *sw, pnb_synth_rng *r)
{
    for (int c = 0; c < SW_N && c < PNB_SYNTH_SWAY_N; c++)
        for (int k = 0; k < 2; k++) {
            sw->freq[c][k] = pnb_synth_uniform(r, sway_band[c][0], sway_band[c][1]);
            sw->phase[c][k] = pnb_synth_uniform(r, 0.0, 2.0 * PI);
        }
}

static double sway_at(const pnb_synth_sway *sw, int c, double t)
{
    return sway_amp[c] * (0.6 * sin(2.0 * PI * sw->freq[c][0] * t + sw->phase[c][0]) +
                          0.4 * sin(2.0 * PI * sw->freq[c][1] * t + sw->phase[c][1]));
}

/* Adds the idle sway, weighted by sway, to the frame: weight shifts (the
 * root's ground point and a side tilt of the hips), breathing in the
 * chest, small drifts of the head and the naginata. */
static void sway_apply(const pnb_synth_sway *sw, double t, double sway, pnb_synth_frame *fr)
{
    double roll[3] = {0, 0, sway * sway_at(sw, SW_ROLL, t)};
    fr->root = pnb_quat_mul(fr->root, pnb_quat_from_euler(PNB_YXZ, roll));
    fr->shift = (pnb_vec3){sway * sway_at(sw, SW_X, t), 0, sway * sway_at(sw, SW_Z, t)};
    double breath[3] = {0, sway * sway_at(sw, SW_BREATH, t) * 0.5, 0};
    for (int k = 2; k < 4; k++)
        fr->spine[k] = pnb_quat_mul(fr->spine[k], pnb_quat_from_euler(PNB_YXZ, breath));
    double look[3] = {sway * sway_at(sw, SW_LOOKY, t), sway * sway_at(sw, SW_LOOKP, t), 0};
    fr->look = pnb_quat_mul(fr->look, pnb_quat_from_euler(PNB_YXZ, look));
    double aim[3] = {sway * sway_at(sw, SW_AZ, t), -sway * sway_at(sw, SW_EL, t), 0};
    fr->dir = pnb_quat_mul(fr->dir, pnb_quat_from_euler(PNB_YXZ, aim));
    fr->grip.x += sway * sway_at(sw, SW_GX, t);
    fr->grip.y += sway * sway_at(sw, SW_GY, t);
    fr->grip.z += sway * sway_at(sw, SW_GZ, t);
}

/* ---- frames ------------------------------------------------------------- */

/* To 0.01, with -0 written as 0. */
static double quantise(double v)
{
    return nearbyint(v * 100.0) / 100.0 + 0.0;
}

/* Writes joint j's channels: Euler angles in its own order, each unwrapped
 * to within 180 deg of the previous frame's so no channel jumps by 360. */
static void write_joint(const pnb_joint *jt, pnb_quat q, pnb_vec3 pos, const float *prev,
                        float *out)
{
    int axes[3], n = 0;
    for (int c = 0; c < jt->nch; c++)
        if (jt->ch[c] >= PNB_CH_XROT && n < 3) axes[n++] = jt->ch[c] - PNB_CH_XROT;
    double deg[3] = {0, 0, 0};
    int order = n == 3 ? pnb_euler_order_from_axes(axes[0], axes[1], axes[2]) : -1;
    if (order >= 0) pnb_quat_to_euler(q, (pnb_euler_order)order, deg);
    for (int c = 0, r = 0; c < jt->nch; c++) {
        float *v = &out[jt->ch_start + c];
        switch (jt->ch[c]) {
        case PNB_CH_XPOS: *v = (float)quantise(pos.x); break;
        case PNB_CH_YPOS: *v = (float)quantise(pos.y); break;
        case PNB_CH_ZPOS: *v = (float)quantise(pos.z); break;
        default: {
            double a = deg[r++];
            if (prev) a += 360.0 * nearbyint(((double)prev[jt->ch_start + c] - a) / 360.0);
            *v = (float)quantise(a);
        }
        }
    }
}

int pnb_synth_render(const pnb_synth_rig *g, const pnb_synth_script *sc, const pnb_synth_sway *sw,
                     double rate, pnb_motion *out, pnb_synth_stats *stats, pnb_err *err)
{
    memset(out, 0, sizeof *out);
    pnb_synth_stats local = {0, 0, 0, 0};
    if (!stats) stats = &local;
    memset(stats, 0, sizeof *stats);
    if (sc->n < 2) return pnb_err_set(err, "synth: a script needs at least two keys");
    double total = sc->keys[sc->n - 1].t;
    long nf = lround(total * rate) + 1;
    const pnb_skeleton *s = &g->skel;
    if (nf < 2 || (long long)nf * s->nchannels > PNB_MAX_VALUES)
        return pnb_err_set(err, "synth: %ld frames is out of range", nf);
    if (pnb_skeleton_copy(&out->skel, s, err) != 0) return -1;
    out->nframes = (int)nf;
    out->rate = rate;
    out->frame_time = 1.0 / rate;
    out->values = malloc((size_t)nf * (size_t)s->nchannels * sizeof *out->values);
    pnb_quat *lq = malloc((size_t)s->njoints * 2 * sizeof *lq);
    pnb_vec3 *gp = malloc((size_t)s->njoints * sizeof *gp);
    if (!out->values || !lq || !gp) {
        free(lq), free(gp);
        pnb_motion_free(out);
        return pnb_err_set(err, "synth: out of memory for %ld frames", nf);
    }
    pnb_quat *gq = lq + s->njoints;
    pnb_synth_arm arms[2];
    memset(arms, 0, sizeof arms);
    for (long f = 0; f < nf; f++) {
        double t = (double)f / rate;
        for (int j = 0; j < s->njoints; j++) lq[j] = pnb_quat_identity();
        pnb_synth_frame fr;
        double sway = tracks_eval(sc, t, &fr);
        sway_apply(sw, t, sway, &fr);
        if (pnb_synth_solve(g, &fr, 1.0 / rate, arms, lq, gp, gq, stats) != 0) {
            free(lq), free(gp);
            pnb_motion_free(out);
            return pnb_err_set(err, "synth: the feet are too far apart for the legs at %.3f s",
                               t);
        }
        float *row = out->values + (size_t)f * (size_t)s->nchannels;
        const float *prev = f ? row - s->nchannels : NULL;
        for (int j = 0; j < s->njoints; j++)
            write_joint(&s->joints[j], lq[j], gp[g->hips], prev, row);
    }
    free(lq), free(gp);
    return 0;
}

/* ---- the public face ------------------------------------------------------ */

/* A stream per clip (FNV-1a of its name mixed into the seed), so that one
 * clip's variation does not depend on which others are made. */
static pnb_synth_rng stream(uint64_t seed, const char *name)
{
    uint64_t h = 1469598103934665603ULL;
    for (const char *c = name; *c; c++) h = (h ^ (uint64_t)(unsigned char)*c) * 1099511628211ULL;
    pnb_synth_rng r = {seed ^ h};
    r.s = pnb_synth_next(&r);
    return r;
}

static int check_rate(double rate, pnb_err *err)
{
    if (!(rate >= 1.0 && rate <= 1000.0))
        return pnb_err_set(err, "synth: rate %g fps is out of range (1 to 1000)", rate);
    return 0;
}

int pnb_synth_clip(int i, uint64_t seed, double rate, pnb_motion *out, pnb_synth_stats *stats,
                   pnb_err *err)
{
    memset(out, 0, sizeof *out);
    const pnb_synth_info *info = pnb_synth_info_at(i);
    if (!info) return pnb_err_set(err, "synth: no clip %d", i);
    if (check_rate(rate, err) != 0) return -1;
    pnb_synth_rig g;
    if (pnb_synth_rig_init(&g, err) != 0) return -1;
    pnb_synth_rng r = stream(seed, info->name);
    pnb_synth_script sc;
    int rc = pnb_synth_kata_clip(i, &r, &sc, err);
    if (rc == 0) {
        pnb_synth_sway sw;
        pnb_synth_sway_init(&sw, &r);
        rc = pnb_synth_render(&g, &sc, &sw, rate, out, stats, err);
        if (rc != 0) pnb_err_prefix(err, "%s", info->name);
    }
    pnb_synth_script_free(&sc);
    pnb_synth_rig_free(&g);
    return rc;
}

int pnb_synth_performance(uint64_t seed, double rate, double seconds, pnb_motion *out,
                          pnb_synth_segment **segs, int *nsegs, pnb_synth_stats *stats,
                          pnb_err *err)
{
    memset(out, 0, sizeof *out);
    *segs = NULL;
    *nsegs = 0;
    if (check_rate(rate, err) != 0) return -1;
    if (!(seconds >= 1.0 && seconds <= 3600.0))
        return pnb_err_set(err, "synth: a performance of %g s is out of range (1 to 3600)",
                           seconds);
    pnb_synth_rig g;
    if (pnb_synth_rig_init(&g, err) != 0) return -1;
    pnb_synth_rng r = stream(seed, "performance");
    pnb_synth_script sc;
    pnb_synth_span *spans = NULL;
    int nspans = 0;
    int rc = pnb_synth_kata_performance(&r, seconds, &sc, &spans, &nspans, err);
    if (rc == 0) {
        pnb_synth_sway sw;
        pnb_synth_sway_init(&sw, &r);
        rc = pnb_synth_render(&g, &sc, &sw, rate, out, stats, err);
    }
    pnb_synth_segment *s = NULL;
    if (rc == 0 && nspans > 0 && !(s = calloc((size_t)nspans, sizeof *s))) {
        pnb_motion_free(out);
        rc = pnb_err_set(err, "synth: out of memory");
    }
    int count[64] = {0};
    for (int k = 0; rc == 0 && k < nspans; k++) {
        int c = spans[k].clip;
        snprintf(s[k].name, sizeof s[k].name, "%s-%d", pnb_synth_info_at(c)->name,
                 ++count[c & 63]);
        s[k].clip = c;
        s[k].start = (int)lround(spans[k].t0 * rate);
        s[k].end = (int)fmin((double)out->nframes, (double)lround(spans[k].t1 * rate) + 1.0);
    }
    if (rc == 0) {
        *segs = s;
        *nsegs = nspans;
    }
    free(spans);
    pnb_synth_script_free(&sc);
    pnb_synth_rig_free(&g);
    return rc;
}
