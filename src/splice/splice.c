/* The splice state machine: live, transition, clip, inertialized return
 * (see splice.h for the behaviour). */
#include "src/splice/splice.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "src/bvh/features.h"
#include "src/bvh/pose.h"

#define NJ3 (PNB_MODEL_NJOINTS * 3)
#define MAX_VALUES 360
#define H PNB_SPLICE_HISTORY

/* One offset component decaying to zero: (x0 + v0 t) fade(t / t1). */
typedef struct offset1 {
    double x0, v0, t1;
} offset1;
/* A 3-vector offset decays component by component, so its whole
 * velocity, not only the part along the offset, carries through. */
typedef struct decay {
    offset1 c[3];
} decay;

/* A clip set up for playing: which segment, where, and its re-rooting. */
typedef struct clipset {
    int seg;                      /* -1 for none */
    double pos, step;             /* clip frame, and clip frames per output frame */
    double yaw;
    pnb_vec3 from, to;            /* root re-rooting: turn about from, move to to */
    pnb_vec3 mfrom, mto;          /* the same for model positions */
    int direct;                   /* clip copied by joint name, else fitted */
    int *joint;                   /* (live njoints) clip joint per live joint, -1 */
} clipset;

typedef struct avatar {
    int layout;                /* -1 until the first frame; else 0 nodisp, 1 disp */
    int nvalues, ref;          /* values per frame, leading reference floats */
    double rate;
    pnb_splice_state state;
    uint64_t frames;           /* output frames emitted */
    uint64_t inputs;           /* live frames seen */
    float *hvals;              /* (H, MAX_VALUES) output history, ring by frames */
    float *hpos;               /* (H, 63) their model positions */
    float *live[3];            /* last three live inputs, [0] newest */
    float live_pos[NJ3];
    int live_pos_ok;
    float *out;                /* (MAX_VALUES) the frame handed out */
    int held;                  /* the last output was a held pose (no input) */
    /* The clip playing (cur) and the one a job is out for (next). */
    clipset cur, next;
    /* The transition. */
    float *z;                     /* (PNB_SPLICE_MAX_GAP, 63) */
    int gap, k;
    uint64_t cue_frames;          /* frames emitted at the cue */
    pnb_pose A, B;                /* seam poses of cur: last output at the cue, clip's first */
    pnb_pose NA, NB;              /* ... of next */
    pnb_pose P, Q;                /* scratch (live skeleton) */
    /* Inertialization. */
    decay *rot, *tr;              /* (live njoints) each */
    double elapsed, t1;
    int ev;                       /* log slot of the running transition, -1 */
    int ev_out_pending;           /* measure jump_out at the next clip frame */
    /* Lookahead (opts.lookahead_ms > 0): the output runs L inputs behind. */
    float *dly;                   /* (DLY, MAX_VALUES) the last inputs, ring by din */
    uint64_t din;                 /* inputs pushed */
    int L;                        /* delay in frames at the avatar's rate */
    int ctx, max_gap;             /* the connector's needs at the last cue */
    /* A return to live made by the connector (lookahead only). */
    float *rz;                    /* (PNB_SPLICE_MAX_GAP, 63) its Z */
    float rx2[2 * NJ3];           /* the first two live frames after it */
    int rgap;                     /* its length; 0 while none is ready */
    int rissued;                  /* a return job is out or ready for this clip */
    uint64_t rstart;              /* output frame at which it starts */
    uint64_t rlive;               /* input index of its first live frame (X2[0]) */
    double rms;                   /* its connector time */
    int zret;                     /* TRANSITION_OUT is playing rz, not a blend */
    int resume;                   /* live is back after a hold; the blend starts next frame */
    int owed;                     /* frames sent ahead (pnb_splice_advance): as many
                                     inputs are taken in without a frame of their own */
} avatar;

#define DLY 256                   /* inputs the lookahead keeps: 2.1 s at 120 fps */
#define RET_AHEAD 3               /* a return job goes out this many frames before the clip ends */

struct pnb_splicer {
    const pnb_library *lib;
    pnb_splice_opts opts;
    pnb_skeleton skel[2];         /* PN nodisp and disp */
    pnb_jointmap map[2];          /* live map bound to each */
    pnb_pose_work work;
    pnb_pose cpose, cpose2;       /* clip skeleton scratch (PNB_MAX_JOINTS) */
    pnb_pose_work cwork;
    avatar av[PNB_SPLICE_MAX_AVATARS];
    pnb_splice_job job;
    int busy;
    int job_new;                  /* a job the splicer issued itself, not yet taken */
    float *x1, *x2;               /* (H, 63) job inputs */
    pnb_splice_event log[PNB_SPLICE_LOG];
    int nlog;
    uint64_t nevents;
    uint64_t now_ns;
};

const char *pnb_splice_state_name(pnb_splice_state s)
{
    static const char *const n[] = {"live", "transition_in", "clip", "transition_out"};
    return (unsigned)s < 4 ? n[s] : "?";
}

const char *pnb_splice_source_name(pnb_splice_state s)
{
    return s == PNB_SPLICE_CLIP ? "clip" : s == PNB_SPLICE_LIVE ? "live" : "transition";
}

const char *pnb_trigger_name(pnb_trigger t)
{
    static const char *const n[] = {"cue", "detect", "schedule", "return"};
    return (unsigned)t < 4 ? n[t] : "?";
}

void pnb_splice_opts_default(pnb_splice_opts *o)
{
    o->gap_ms = PNB_SPLICE_DEFAULT_GAP_MS;
    o->blend_ms = PNB_SPLICE_DEFAULT_BLEND_MS;
    o->lookahead_ms = 0;
}

/* ---- create / free ------------------------------------------------------- */

static void avatar_free(avatar *a)
{
    free(a->hvals);
    free(a->hpos);
    for (int i = 0; i < 3; i++) free(a->live[i]);
    free(a->out);
    free(a->cur.joint);
    free(a->next.joint);
    free(a->z);
    free(a->rz);
    free(a->dly);
    pnb_pose_free(&a->A);
    pnb_pose_free(&a->B);
    pnb_pose_free(&a->NA);
    pnb_pose_free(&a->NB);
    pnb_pose_free(&a->P);
    pnb_pose_free(&a->Q);
    free(a->rot);
    free(a->tr);
}

static int avatar_alloc(avatar *a, int nj, pnb_err *err)
{
    memset(a, 0, sizeof *a);
    a->layout = -1;
    a->cur.seg = a->next.seg = -1;
    a->ev = -1;
    a->hvals = calloc((size_t)H * MAX_VALUES, sizeof *a->hvals);
    a->hpos = calloc((size_t)H * NJ3, sizeof *a->hpos);
    for (int i = 0; i < 3; i++) a->live[i] = calloc(MAX_VALUES, sizeof *a->live[i]);
    a->out = calloc(MAX_VALUES, sizeof *a->out);
    a->cur.joint = calloc((size_t)nj, sizeof *a->cur.joint);
    a->next.joint = calloc((size_t)nj, sizeof *a->next.joint);
    a->z = calloc((size_t)PNB_SPLICE_MAX_GAP * NJ3, sizeof *a->z);
    a->rz = calloc((size_t)PNB_SPLICE_MAX_GAP * NJ3, sizeof *a->rz);
    a->dly = calloc((size_t)DLY * MAX_VALUES, sizeof *a->dly);
    a->rot = calloc((size_t)nj, sizeof *a->rot);
    a->tr = calloc((size_t)nj, sizeof *a->tr);
    if (!a->hvals || !a->hpos || !a->live[0] || !a->live[1] || !a->live[2] || !a->out ||
        !a->cur.joint || !a->next.joint || !a->z || !a->rz || !a->dly || !a->rot || !a->tr)
        return pnb_err_set(err, "splice: out of memory");
    if (pnb_pose_alloc(&a->A, nj, err) || pnb_pose_alloc(&a->B, nj, err) ||
        pnb_pose_alloc(&a->NA, nj, err) || pnb_pose_alloc(&a->NB, nj, err) ||
        pnb_pose_alloc(&a->P, nj, err) || pnb_pose_alloc(&a->Q, nj, err))
        return -1;
    return 0;
}

pnb_splicer *pnb_splice_create(const pnb_library *lib, const pnb_jointmap *live_map,
                               const pnb_splice_opts *opts, pnb_err *err)
{
    pnb_splicer *sp = calloc(1, sizeof *sp);
    if (!sp) return pnb_err_set(err, "splice: out of memory"), NULL;
    sp->lib = lib;
    if (opts) sp->opts = *opts;
    else pnb_splice_opts_default(&sp->opts);
    if (!(sp->opts.gap_ms > 0 && sp->opts.gap_ms <= 5000) ||
        !(sp->opts.blend_ms > 0 && sp->opts.blend_ms <= 5000) ||
        !(sp->opts.lookahead_ms >= 0 && sp->opts.lookahead_ms <= 2000)) {
        pnb_err_set(err, "splice: gap and blend must be in (0, 5000] ms, lookahead in [0, 2000]");
        goto fail;
    }
    for (int l = 0; l < 2; l++) {
        if (pnb_skeleton_builtin(&sp->skel[l], PNB_SKEL_PN, (pnb_layout)l, err) != 0) goto fail;
        sp->map[l] = *live_map;
        if (pnb_jointmap_bind(&sp->map[l], &sp->skel[l], err) != 0) goto fail;
    }
    int nj = sp->skel[0].njoints;
    if (pnb_pose_work_alloc(&sp->work, nj, err) || pnb_pose_alloc(&sp->cpose, PNB_MAX_JOINTS, err) ||
        pnb_pose_alloc(&sp->cpose2, PNB_MAX_JOINTS, err) ||
        pnb_pose_work_alloc(&sp->cwork, PNB_MAX_JOINTS, err))
        goto fail;
    for (int i = 0; i < PNB_SPLICE_MAX_AVATARS; i++)
        if (avatar_alloc(&sp->av[i], nj, err) != 0) goto fail;
    sp->x1 = calloc((size_t)H * NJ3, sizeof *sp->x1);
    sp->x2 = calloc((size_t)H * NJ3, sizeof *sp->x2);
    if (!sp->x1 || !sp->x2) {
        pnb_err_set(err, "splice: out of memory");
        goto fail;
    }
    return sp;
fail:
    pnb_splice_free(sp);
    return NULL;
}

void pnb_splice_free(pnb_splicer *sp)
{
    if (!sp) return;
    for (int i = 0; i < PNB_SPLICE_MAX_AVATARS; i++) avatar_free(&sp->av[i]);
    for (int l = 0; l < 2; l++) pnb_skeleton_free(&sp->skel[l]);
    pnb_pose_work_free(&sp->work);
    pnb_pose_work_free(&sp->cwork);
    pnb_pose_free(&sp->cpose);
    pnb_pose_free(&sp->cpose2);
    free(sp->x1);
    free(sp->x2);
    free(sp);
}

/* ---- helpers -------------------------------------------------------------- */

static float *hist_vals(avatar *a, uint64_t back)
{
    return a->hvals + (size_t)((a->frames - 1 - back) % H) * MAX_VALUES;
}

static float *hist_pos(avatar *a, uint64_t back)
{
    return a->hpos + (size_t)((a->frames - 1 - back) % H) * NJ3;
}

static int layout_of(int nvalues, int *layout, int *ref)
{
    switch (nvalues) {
    case 180: *layout = 0; *ref = 0; return 0;
    case 186: *layout = 0; *ref = 6; return 0;
    case 354: *layout = 1; *ref = 0; return 0;
    case 360: *layout = 1; *ref = 6; return 0;
    default: return -1;
    }
}

/* Largest joint velocity change at the newest output frame, cm/s. */
static double jump_now(avatar *a)
{
    if (a->frames < 3) return 0;
    const float *p0 = hist_pos(a, 0), *p1 = hist_pos(a, 1), *p2 = hist_pos(a, 2);
    double best = 0;
    for (int j = 0; j < PNB_MODEL_NJOINTS; j++) {
        double s = 0;
        for (int c = 0; c < 3; c++) {
            double d = (double)p0[3 * j + c] - 2.0 * (double)p1[3 * j + c] + (double)p2[3 * j + c];
            s += d * d;
        }
        if (s > best) best = s;
    }
    return sqrt(best) * a->rate;
}

/* Appends a to the history: values and model positions. */
static void emit(pnb_splicer *sp, avatar *a, const float *vals)
{
    a->frames++;
    float *dst = hist_vals(a, 0);
    memcpy(dst, vals, (size_t)a->nvalues * sizeof *dst);
    pnb_pose_read(&sp->skel[a->layout], vals + a->ref, &a->Q);
    pnb_pose_model(&sp->skel[a->layout], &sp->map[a->layout], &a->Q, &sp->work, hist_pos(a, 0));
    if (vals != a->out) memcpy(a->out, vals, (size_t)a->nvalues * sizeof *dst);
}

static pnb_splice_event *log_add(pnb_splicer *sp, int id, const char *segment, pnb_trigger t)
{
    if (sp->nlog == PNB_SPLICE_LOG) {
        memmove(sp->log, sp->log + 1, (PNB_SPLICE_LOG - 1) * sizeof *sp->log);
        sp->nlog--;
        for (int i = 0; i < PNB_SPLICE_MAX_AVATARS; i++)
            if (sp->av[i].ev >= 0) sp->av[i].ev--;
    }
    pnb_splice_event *e = &sp->log[sp->nlog++];
    memset(e, 0, sizeof *e);
    e->seq = ++sp->nevents;
    e->avatar = id;
    snprintf(e->segment, sizeof e->segment, "%s", segment);
    e->trigger = t;
    e->frame = sp->av[id].frames;
    e->t_ns = sp->now_ns;
    return e;
}

static pnb_splice_event *cur_event(pnb_splicer *sp, avatar *a)
{
    return a->ev >= 0 && a->ev < sp->nlog ? &sp->log[a->ev] : NULL;
}

/* Largest velocity change over the last second of output, cm/s. */
static double ref_jump(avatar *a)
{
    double best = 0;
    uint64_t n = (uint64_t)(a->rate + 0.5);
    if (n > H - 3) n = H - 3;
    if (a->frames < 3) return 0;
    if (n > a->frames - 3) n = a->frames - 3;
    for (uint64_t b = 0; b <= n; b++) {
        const float *p0 = hist_pos(a, b), *p1 = hist_pos(a, b + 1), *p2 = hist_pos(a, b + 2);
        for (int j = 0; j < PNB_MODEL_NJOINTS; j++) {
            double s = 0;
            for (int c = 0; c < 3; c++) {
                double d = (double)p0[3 * j + c] - 2.0 * (double)p1[3 * j + c] +
                           (double)p2[3 * j + c];
                s += d * d;
            }
            if (s > best) best = s;
        }
    }
    return sqrt(best) * a->rate;
}

/* ---- clips ------------------------------------------------------------------ */

static const pnb_library_segment *seg_of(const pnb_splicer *sp, int seg)
{
    return &sp->lib->segments[seg];
}

/* Model positions of clip set cs at fractional frame f (clamped to the
 * segment), re-rooted, into out. */
static void clip_positions(const pnb_splicer *sp, const clipset *cs, double f, float *out)
{
    const pnb_library_segment *s = seg_of(sp, cs->seg);
    const pnb_library_clip *c = &sp->lib->clips[s->clip];
    if (f < s->start) f = s->start;
    if (f > s->end - 1) f = s->end - 1;
    int f0 = (int)floor(f), f1 = f0 + 1 < s->end ? f0 + 1 : f0;
    float w = (float)(f - f0);
    const float *p0 = c->pos + (size_t)f0 * NJ3, *p1 = c->pos + (size_t)f1 * NJ3;
    double cy = cos(cs->yaw), sy = sin(cs->yaw);
    for (int j = 0; j < PNB_MODEL_NJOINTS; j++) {
        double v[3];
        for (int k = 0; k < 3; k++)
            v[k] = (double)(p0[3 * j + k] + w * (p1[3 * j + k] - p0[3 * j + k]));
        double dx = v[0] - cs->mfrom.x, dz = v[2] - cs->mfrom.z;
        out[3 * j] = (float)(cy * dx + sy * dz + cs->mto.x);
        out[3 * j + 1] = (float)v[1];
        out[3 * j + 2] = (float)(-sy * dx + cy * dz + cs->mto.z);
    }
}

/* The clip's frame f mapped onto the live skeleton by joint name, before
 * re-rooting; joints the clip lacks keep `rest`'s. */
static void clip_direct_frame(pnb_splicer *sp, const clipset *cs, int f, const pnb_pose *rest,
                              pnb_pose *out)
{
    const pnb_library_clip *c = &sp->lib->clips[seg_of(sp, cs->seg)->clip];
    const pnb_skeleton *sk = &c->motion.skel;
    pnb_pose_read(sk, c->motion.values + (size_t)f * sk->nchannels, &sp->cpose);
    pnb_pose_copy(out, rest);
    for (int j = 0; j < out->njoints; j++) {
        int cj = cs->joint[j];
        if (cj >= 0) out->q[j] = sp->cpose.q[cj];
    }
    out->t[0] = sp->cpose.t[cs->joint[0] >= 0 ? cs->joint[0] : 0];
}

/* The clip at fractional frame f as a live-skeleton pose in out,
 * re-rooted.  start: the rest pose (direct clips: joints the clip lacks)
 * or the pose to fit from (fitted clips). */
static void clip_pose(pnb_splicer *sp, avatar *a, const clipset *cs, double f,
                      const pnb_pose *start, pnb_pose *out)
{
    const pnb_library_segment *s = seg_of(sp, cs->seg);
    if (cs->direct) {
        if (f < s->start) f = s->start;
        if (f > s->end - 1) f = s->end - 1;
        int f0 = (int)floor(f), f1 = f0 + 1 < s->end ? f0 + 1 : f0;
        clip_direct_frame(sp, cs, f0, start, out);
        if (f1 != f0 && f > f0) {
            clip_direct_frame(sp, cs, f1, start, &a->Q);
            pnb_pose_blend(out, &a->Q, f - f0, out);
        }
        pnb_pose_turn(out, cs->yaw, cs->from, cs->to);
    } else {
        float target[NJ3];
        clip_positions(sp, cs, f, target);
        if (out != start) pnb_pose_copy(out, start);
        pnb_pose_fit(&sp->skel[a->layout], &sp->map[a->layout], out, target, &sp->work);
    }
}

/* Name map from the live skeleton to the clip's; 1 when every joint the
 * live map uses is found (the clip can be copied rotation by rotation). */
static int map_clip_joints(pnb_splicer *sp, const avatar *a, clipset *cs)
{
    const pnb_library_clip *c = &sp->lib->clips[seg_of(sp, cs->seg)->clip];
    const pnb_skeleton *ls = &sp->skel[a->layout];
    for (int j = 0; j < ls->njoints; j++)
        cs->joint[j] = pnb_skeleton_find(&c->motion.skel, ls->joints[j].name);
    if (cs->joint[0] < 0) return 0;
    const pnb_jointmap *m = &sp->map[a->layout];
    for (int k = 0; k < PNB_MODEL_NJOINTS; k++) {
        if (cs->joint[m->joint[k].from_idx] < 0) return 0;
        if (m->joint[k].to_idx >= 0 && cs->joint[m->joint[k].to_idx] < 0) return 0;
    }
    /* Same names, but a Z-up or scaled clip cannot be copied as it is. */
    return c->map.up_axis == 1 && c->map.scale == 1.0;
}

/* ---- inertialization --------------------------------------------------------- */

/* Longest a blend may grow to, as a multiple of blend_ms. */
#define BLEND_MAX_STRETCH 3.0
/* Accelerations the blends aim to stay under: cm/s^2 for
 * translations, rad/s^2 for rotations (at a 1 m lever, the same). */
#define BLEND_ACC_CM 1000.0
#define BLEND_ACC_RAD 10.0

/* 1 - smoothstep of degree 5: 1 at 0 and 0 at 1, with zero first and
 * second derivatives at both ends. */
static double fade(double u)
{
    if (u <= 0) return 1;
    if (u >= 1) return 0;
    return 1 - u * u * u * (10 + u * (-15 + 6 * u));
}

static double offset1_init(offset1 *q, double x0, double v, double t1)
{
    q->x0 = x0;
    q->v0 = v;
    q->t1 = t1;
    return fabs(x0) < 1e-12 && fabs(v) < 1e-12 ? 0 : t1;
}

static double offset1_at(const offset1 *q, double t)
{
    return (q->x0 + q->v0 * t) * fade(t / q->t1);
}

/* Sets up d for offset x0 with velocity v0 (per second), decaying over
 * t1 seconds, longer when the offset is big: the fade's largest
 * acceleration is near 5.8 x0 / t1^2, so t1 grows to sqrt(5.8 |x0| / acc),
 * at most BLEND_MAX_STRETCH times t1.  Returns the blend's length. */
static double decay_init(decay *d, pnb_vec3 x0, pnb_vec3 v0, double t1, double acc)
{
    double need = sqrt(5.8 * pnb_vec3_norm(x0) / acc);
    if (need > t1) t1 = need < BLEND_MAX_STRETCH * t1 ? need : BLEND_MAX_STRETCH * t1;
    double l0 = offset1_init(&d->c[0], x0.x, v0.x, t1);
    double l1 = offset1_init(&d->c[1], x0.y, v0.y, t1);
    double l2 = offset1_init(&d->c[2], x0.z, v0.z, t1);
    return l0 > l1 ? (l0 > l2 ? l0 : l2) : (l1 > l2 ? l1 : l2);
}

static pnb_vec3 decay_at(const decay *d, double t)
{
    return (pnb_vec3){offset1_at(&d->c[0], t), offset1_at(&d->c[1], t), offset1_at(&d->c[2], t)};
}

/* Joins z (n frames of 63, at rate) onto its neighbours in position space,
 * so that both joins are C1: `before` and `before2` are the last two
 * frames shown (the newest first) and `after`, `after2` the clip's first
 * two.  At the start, the offset x0 between the last frame shown and z's
 * own backward extension (2 z[0] - z[1]) and the velocity mismatch v0 are
 * added as (x0 + v0 t) fade(t / T) over the whole gap T: the first frame
 * continues the motion shown with its velocity, the correction adds no
 * acceleration at the join (fade's derivatives vanish there) and is gone,
 * with its derivatives, at the clip.  The end is the same backwards in
 * time, onto the clip.  z's own shape in between is kept. */
static void join_c1(float *z, int n, double rate, const float *before, const float *before2,
                    const float *after, const float *after2)
{
    if (n < 2) return;
    double T = (n + 1) / rate;
    for (int c = 0; c < NJ3; c++) {
        double z0 = z[c], z1 = z[NJ3 + c];
        double x0 = (double)before[c] - (2 * z0 - z1);
        double v0 = ((double)before[c] - (double)before2[c] - (z1 - z0)) * rate;
        /* Time reversed: the clip is the old source, its second frame at
         * -1 / rate, and z runs backwards from its last frame at 1 / rate. */
        double e0 = z[(size_t)(n - 1) * NJ3 + c], e1 = z[(size_t)(n - 2) * NJ3 + c];
        double y0 = (double)after[c] - (2 * e0 - e1);
        double w0 = ((double)after[c] - (double)after2[c] - (e1 - e0)) * rate;
        for (int k = 0; k < n; k++) {
            double t = (k + 1) / rate, tau = (n - k) / rate;
            double d = (x0 + v0 * t) * fade(t / T) + (y0 + w0 * tau) * fade(tau / T);
            z[(size_t)k * NJ3 + c] += (float)d;
        }
    }
}

/* Starts the blend from the output history onto live: the offset between
 * the last output and the live frame of the same time, and its velocity. */
static void start_return(pnb_splicer *sp, avatar *a, int resume)
{
    const pnb_skeleton *s = &sp->skel[a->layout];
    int has2 = a->frames >= 2 && !a->held;
    /* P, Q: the last two outputs; A, B: the live frames at their times. */
    pnb_pose_read(s, hist_vals(a, 0) + a->ref, &a->P);
    pnb_pose_read(s, (has2 ? hist_vals(a, 1) : hist_vals(a, 0)) + a->ref, &a->Q);
    int n = a->inputs >= 3 ? 2 : a->inputs >= 2 ? 1 : 0;
    pnb_pose_read(s, a->live[n >= 1 ? 1 : 0] + a->ref, &a->A);
    /* After a hold (upstream was silent) live[2] is from before the
     * silence: B is the newest frame instead, and the offset's velocity is
     * minus live's, so the output leaves the held pose from rest. */
    pnb_pose_read(s, a->live[resume ? 0 : n >= 2 ? 2 : n] + a->ref, &a->B);
    double t1 = sp->opts.blend_ms * 1e-3, longest = t1;
    for (int j = 0; j < s->njoints; j++) {
        pnb_vec3 x0 = pnb_quat_log(pnb_quat_mul(a->P.q[j], pnb_quat_conj(a->A.q[j])));
        pnb_vec3 xm = pnb_quat_log(pnb_quat_mul(a->Q.q[j], pnb_quat_conj(a->B.q[j])));
        /* After a hold, exp(r) live must stand still at the start: r's
         * rate is minus live's turn (left, per frame) through J_r^-1. */
        pnb_vec3 dx = resume ? pnb_so3_jr_inv(x0, pnb_quat_log(pnb_quat_mul(
                                   a->A.q[j], pnb_quat_conj(a->B.q[j]))))
                             : pnb_vec3_sub(x0, xm);
        double l = decay_init(&a->rot[j], x0, pnb_vec3_scale(dx, a->rate), t1, BLEND_ACC_RAD);
        if (l > longest) longest = l;
        pnb_vec3 y0 = pnb_vec3_sub(a->P.t[j], a->A.t[j]);
        pnb_vec3 ym = pnb_vec3_sub(a->Q.t[j], a->B.t[j]);
        pnb_vec3 dy = resume ? pnb_vec3_sub(a->A.t[j], a->B.t[j]) : pnb_vec3_sub(y0, ym);
        l = decay_init(&a->tr[j], y0, pnb_vec3_scale(dy, a->rate), t1, BLEND_ACC_CM);
        if (l > longest) longest = l;
    }
    a->elapsed = 0;
    a->t1 = longest;
    a->state = PNB_SPLICE_TRANSITION_OUT;
}

/* One blended frame: live input + decayed offsets, into a->out. */
static void return_frame(pnb_splicer *sp, avatar *a, const float *in)
{
    const pnb_skeleton *s = &sp->skel[a->layout];
    a->elapsed += 1.0 / a->rate;
    pnb_pose_read(s, in + a->ref, &a->P);
    for (int j = 0; j < s->njoints; j++) {
        pnb_vec3 r = decay_at(&a->rot[j], a->elapsed);
        a->P.q[j] = pnb_quat_normalize(pnb_quat_mul(pnb_quat_exp(r), a->P.q[j]));
        a->P.t[j] = pnb_vec3_add(a->P.t[j], decay_at(&a->tr[j], a->elapsed));
    }
    memcpy(a->out, in, (size_t)a->ref * sizeof *in);
    pnb_pose_write(s, &a->P, a->out + a->ref);
}

/* ---- frames -------------------------------------------------------------------- */

/* The next transition frame (z[k] on the live skeleton, between the seam
 * poses A and B) into a->out. */
static void transition_frame(pnb_splicer *sp, avatar *a, const float *z, const float *ref_src)
{
    const pnb_skeleton *s = &sp->skel[a->layout];
    double t = (double)(a->k + 1) / (double)(a->gap + 1);
    pnb_pose_blend(&a->A, &a->B, t, &a->P);
    pnb_pose_fit(s, &sp->map[a->layout], &a->P, z + (size_t)a->k * NJ3, &sp->work);
    memcpy(a->out, ref_src, (size_t)a->ref * sizeof *ref_src);
    pnb_pose_write(s, &a->P, a->out + a->ref);
    a->k++;
}

static void clip_frame(pnb_splicer *sp, avatar *a, const float *ref_src)
{
    /* Fitted clips start from the previous output, so the parts the model
     * does not cover stay continuous. */
    pnb_pose_read(&sp->skel[a->layout], hist_vals(a, 0) + a->ref, &a->P);
    clip_pose(sp, a, &a->cur, a->cur.pos, a->cur.direct ? &a->A : &a->P, &a->P);
    memcpy(a->out, ref_src, (size_t)a->ref * sizeof *ref_src);
    pnb_pose_write(&sp->skel[a->layout], &a->P, a->out + a->ref);
    a->cur.pos += a->cur.step;
}

static int clip_over(const pnb_splicer *sp, const avatar *a)
{
    return a->cur.pos > seg_of(sp, a->cur.seg)->end - 1 + 1e-9;
}

/* The input frame with index i (inputs counted from 0) from the delay ring. */
static const float *delayed(const avatar *a, uint64_t i)
{
    return a->dly + (size_t)(i % DLY) * MAX_VALUES;
}

static void store_positions(pnb_splicer *sp, avatar *a, const float *frame, float *out63)
{
    pnb_pose_read(&sp->skel[a->layout], frame + a->ref, &a->Q);
    pnb_pose_model(&sp->skel[a->layout], &sp->map[a->layout], &a->Q, &sp->work, out63);
}

/* With lookahead, a return made by the connector: a few frames before the
 * clip ends, X1 is the last ctx output frames as they will be (the history,
 * then the clip's remaining frames) and X2 the live frames that will follow
 * the transition, already received because the output runs L frames late.
 * The transition (at most gap frames) must end no later than the newest
 * input: (r - 1) + gap + ctx <= L, r the clip frames still to show. */
static void maybe_issue_return(pnb_splicer *sp, avatar *a, int id)
{
    const pnb_library_segment *g = seg_of(sp, a->cur.seg);
    int r = (int)floor((g->end - 1 - a->cur.pos) / a->cur.step + 1e-9) + 1;
    if (a->rissued || r > RET_AHEAD + 1 || sp->busy || a->ctx < 2) return;
    int gap = pnb_splice_gap_frames(sp, a->rate, a->max_gap);
    if (gap > a->L - a->ctx - (r - 1)) gap = a->L - a->ctx - (r - 1);
    uint64_t o_now = a->frames, i_now = a->din - 1;
    uint64_t te = o_now + (uint64_t)r - 1;
    int64_t live0 = (int64_t)i_now + r + gap - a->L;
    a->rissued = 1;
    /* Too short a lookahead, or too young a stream: blend instead. */
    if (gap < 4 || live0 < 0 || o_now < (uint64_t)a->ctx) return;
    for (int i = 0; i < a->ctx; i++) {
        uint64_t o = te - (uint64_t)(a->ctx - 1 - i);
        float *dst = sp->x1 + (size_t)i * NJ3;
        if (o < o_now) memcpy(dst, hist_pos(a, o_now - 1 - o), NJ3 * sizeof *dst);
        else clip_positions(sp, &a->cur, a->cur.pos + (double)(o - o_now) * a->cur.step, dst);
    }
    for (int j = 0; j < a->ctx; j++)
        store_positions(sp, a, delayed(a, (uint64_t)live0 + (uint64_t)j), sp->x2 + (size_t)j * NJ3);
    pnb_splice_job *jb = &sp->job;
    memset(jb, 0, sizeof *jb);
    jb->avatar = id;
    jb->segment = -1;
    jb->trigger = PNB_TRIGGER_RETURN;
    jb->rate = a->rate;
    jb->x1 = sp->x1;
    jb->n1 = a->ctx;
    jb->x2 = sp->x2;
    jb->n2 = a->ctx;
    jb->gap = gap;
    jb->z = a->rz;
    a->rstart = te + 1;
    a->rlive = (uint64_t)live0;
    a->rgap = 0;
    sp->busy = 1;
    sp->job_new = 1;
}

/* At the clip's end with a connector return ready: start it. */
static int start_zreturn(pnb_splicer *sp, avatar *a, int id)
{
    if (a->rgap <= 0 || a->frames != a->rstart || a->frames < 2) return 0;
    const pnb_skeleton *s = &sp->skel[a->layout];
    pnb_pose_read(s, hist_vals(a, 0) + a->ref, &a->A);
    pnb_pose_read(s, delayed(a, a->rlive) + a->ref, &a->B);
    a->gap = a->rgap;
    a->k = 0;
    join_c1(a->rz, a->gap, a->rate, hist_pos(a, 0), hist_pos(a, 1), a->rx2, a->rx2 + NJ3);
    pnb_splice_event *e = log_add(sp, id, "", PNB_TRIGGER_RETURN);
    e->ref_jump = ref_jump(a);
    e->connector_ms = a->rms;
    e->gap = a->gap;
    a->ev = sp->nlog - 1;
    a->ev_out_pending = 1;
    a->state = PNB_SPLICE_TRANSITION_OUT;
    a->zret = 1;
    a->rgap = 0;
    return 1;
}

/* Produces the output for this step into a->out; in is the live input or
 * NULL for a tick.  Returns 1 when the output is the input unchanged. */
static int step(pnb_splicer *sp, avatar *a, int id, const float *in)
{
    const float *ref_src = in ? in : hist_vals(a, 0);
    if (a->state == PNB_SPLICE_TRANSITION_IN && a->k >= a->gap) {
        a->state = PNB_SPLICE_CLIP;
        a->ev_out_pending = 1;
    }
    if (a->state == PNB_SPLICE_CLIP && a->L > 0 && in && !clip_over(sp, a))
        maybe_issue_return(sp, a, id);
    if (a->state == PNB_SPLICE_CLIP && clip_over(sp, a)) {
        if (!in) { /* no live frame to return to: hold the clip's last pose */
            memcpy(a->out, hist_vals(a, 0), (size_t)a->nvalues * sizeof *a->out);
            a->held = 1;
            return 0;
        }
        if (a->held || !start_zreturn(sp, a, id)) {
            pnb_splice_event *e = log_add(sp, id, "", PNB_TRIGGER_RETURN);
            e->ref_jump = ref_jump(a);
            a->ev = sp->nlog - 1;
            if (a->held) a->state = PNB_SPLICE_LIVE; /* it ended in a silence: resumed below */
            else start_return(sp, a, 0);
        }
        a->cur.seg = -1;
        a->rissued = 0;
    }
    if (in && a->state == PNB_SPLICE_LIVE && (a->held || a->resume)) {
        /* Live is back after a hold.  The frames before this one are from
         * before the silence, so live's velocity is not known yet: the held
         * pose once more, and the blend starts at the next frame. */
        if (!a->resume) {
            a->resume = 1;
            memcpy(a->out, hist_vals(a, 0), (size_t)a->nvalues * sizeof *a->out);
            return 0;
        }
        a->resume = 0;
        start_return(sp, a, 1);
    }
    if (a->state == PNB_SPLICE_TRANSITION_OUT && a->zret) {
        if (a->k < a->gap) {
            transition_frame(sp, a, a->rz, ref_src);
            return 0;
        }
        a->zret = 0;
        a->state = PNB_SPLICE_LIVE; /* the live frames the connector aimed at */
    }
    switch (a->state) {
    case PNB_SPLICE_TRANSITION_IN: transition_frame(sp, a, a->z, ref_src); return 0;
    case PNB_SPLICE_CLIP: clip_frame(sp, a, ref_src); return 0;
    case PNB_SPLICE_TRANSITION_OUT:
        if (!in) break;
        if (a->elapsed + 1.0 / a->rate < a->t1 - 1e-9) {
            return_frame(sp, a, in);
            return 0;
        }
        a->state = PNB_SPLICE_LIVE; /* the offsets are zero from here */
        memcpy(a->out, in, (size_t)a->nvalues * sizeof *in);
        return 1;
    case PNB_SPLICE_LIVE:
        if (!in) break;
        memcpy(a->out, in, (size_t)a->nvalues * sizeof *in);
        return 1;
    }
    /* A tick while live or returning: hold the last pose. */
    memcpy(a->out, hist_vals(a, 0), (size_t)a->nvalues * sizeof *a->out);
    a->held = 1;
    if (a->state == PNB_SPLICE_TRANSITION_OUT) a->state = PNB_SPLICE_LIVE;
    return 0;
}

static void after_emit(pnb_splicer *sp, avatar *a, pnb_splice_state before)
{
    pnb_splice_event *e = cur_event(sp, a);
    if (!e) return;
    if (a->frames == e->frame + 1) {
        e->jump_in = jump_now(a);
        e->first_ns = sp->now_ns;
    }
    if (a->ev_out_pending && (before == PNB_SPLICE_CLIP || (before == PNB_SPLICE_LIVE && !a->zret))) {
        e->jump_out = jump_now(a);
        a->ev_out_pending = 0;
    }
}

const float *pnb_splice_frame(pnb_splicer *sp, int id, const float *values, int nvalues,
                              double rate, pnb_splice_state *state, int *same)
{
    if (id < 0 || id >= PNB_SPLICE_MAX_AVATARS) return NULL;
    avatar *a = &sp->av[id];
    int layout, ref;
    if (layout_of(nvalues, &layout, &ref) != 0 || !(rate > 0 && rate < 1000)) return NULL;
    if (a->layout != layout || a->nvalues != nvalues) {
        /* First frame, or the layout changed: start over, live. */
        if (sp->busy && sp->job.avatar == id) sp->job.avatar = -1; /* its result is void */
        a->layout = layout;
        a->nvalues = nvalues;
        a->ref = ref;
        a->state = PNB_SPLICE_LIVE;
        a->frames = a->inputs = a->din = 0;
        a->cur.seg = a->next.seg = -1;
        a->held = 0;
        a->zret = a->rissued = a->rgap = 0;
        a->owed = a->resume = 0;
    }
    a->rate = rate;
    a->L = 0;
    if (sp->opts.lookahead_ms > 0) {
        /* The output shows the input of L frames ago (the first frame until
         * there is one that old). */
        long L = lround(sp->opts.lookahead_ms * 1e-3 * rate);
        a->L = (int)(L < 1 ? 1 : L > DLY - 1 ? DLY - 1 : L);
        memcpy(a->dly + (size_t)(a->din % DLY) * MAX_VALUES, values,
               (size_t)nvalues * sizeof *values);
        a->din++;
        values = delayed(a, a->din > (uint64_t)a->L ? a->din - 1 - (uint64_t)a->L : 0);
    }
    float *t = a->live[2];
    a->live[2] = a->live[1];
    a->live[1] = a->live[0];
    a->live[0] = t;
    memcpy(a->live[0], values, (size_t)nvalues * sizeof *values);
    a->inputs++;
    a->live_pos_ok = 0;
    if (a->owed > 0) {
        /* Its frame went out ahead of it: taken in, nothing to send. */
        a->owed--;
        if (state) *state = a->state;
        if (same) *same = 0;
        return a->out;
    }
    int s = step(sp, a, id, values);
    pnb_splice_state before = a->state;
    a->held = 0;
    emit(sp, a, a->out);
    after_emit(sp, a, before);
    if (state) *state = a->state;
    if (same) *same = s && a->L == 0; /* delayed values are not this input's bytes */
    return a->out;
}

const float *pnb_splice_tick(pnb_splicer *sp, int id, pnb_splice_state *state)
{
    if (id < 0 || id >= PNB_SPLICE_MAX_AVATARS) return NULL;
    avatar *a = &sp->av[id];
    if (a->layout < 0 || a->frames == 0) return NULL;
    step(sp, a, id, NULL);
    pnb_splice_state before = a->state;
    int held = a->held;
    emit(sp, a, a->out);
    a->held = held;
    after_emit(sp, a, before);
    if (state) *state = a->state;
    return a->out;
}

const float *pnb_splice_advance(pnb_splicer *sp, int id, pnb_splice_state *state)
{
    const float *out = pnb_splice_tick(sp, id, state);
    if (out) sp->av[id].owed++;
    return out;
}

int pnb_splice_owes(const pnb_splicer *sp, int id)
{
    return id >= 0 && id < PNB_SPLICE_MAX_AVATARS && sp->av[id].owed > 0;
}

int pnb_splice_nvalues(const pnb_splicer *sp, int id)
{
    if (id < 0 || id >= PNB_SPLICE_MAX_AVATARS || sp->av[id].layout < 0) return 0;
    return sp->av[id].nvalues;
}

const float *pnb_splice_live_positions(pnb_splicer *sp, int id)
{
    if (id < 0 || id >= PNB_SPLICE_MAX_AVATARS) return NULL;
    avatar *a = &sp->av[id];
    if (a->layout < 0 || a->inputs == 0) return NULL;
    if (!a->live_pos_ok) {
        pnb_pose_read(&sp->skel[a->layout], a->live[0] + a->ref, &a->Q);
        pnb_pose_model(&sp->skel[a->layout], &sp->map[a->layout], &a->Q, &sp->work, a->live_pos);
        a->live_pos_ok = 1;
    }
    return a->live_pos;
}

/* ---- cue and job ------------------------------------------------------------- */

int pnb_splice_gap_frames(const pnb_splicer *sp, double rate, int max_gap)
{
    int g = (int)lround(sp->opts.gap_ms * 1e-3 * rate);
    if (g > max_gap) g = max_gap;
    if (g > PNB_SPLICE_MAX_GAP) g = PNB_SPLICE_MAX_GAP;
    return g < 1 ? 1 : g;
}

pnb_splice_job *pnb_splice_cue(pnb_splicer *sp, int id, int seg, double phase_frames,
                               pnb_trigger trigger, int ctx, int max_gap, pnb_err *err)
{
    if (id < 0 || id >= PNB_SPLICE_MAX_AVATARS)
        return pnb_err_set(err, "no avatar %d", id), NULL;
    avatar *a = &sp->av[id];
    if (!sp->lib || seg < 0 || seg >= sp->lib->nsegments)
        return pnb_err_set(err, "no such segment"), NULL;
    if (sp->busy) return pnb_err_set(err, "a transition is being computed; try again"), NULL;
    if (a->layout < 0 || a->frames == 0)
        return pnb_err_set(err, "the avatar has no frames yet"), NULL;
    if (ctx < 2 || ctx > H - 4 || (uint64_t)ctx > a->frames)
        return pnb_err_set(err, "not enough history yet (%llu of %d frames)",
                           (unsigned long long)a->frames, ctx), NULL;
    if (max_gap < 1) return pnb_err_set(err, "the model accepts no gap at %g fps", a->rate), NULL;
    if (!(phase_frames >= 0)) phase_frames = 0;
    const pnb_library_segment *s = seg_of(sp, seg);
    const pnb_library_clip *c = &sp->lib->clips[s->clip];
    int gap = pnb_splice_gap_frames(sp, a->rate, max_gap);

    /* X1: the last ctx output frames. */
    for (int i = 0; i < ctx; i++)
        memcpy(sp->x1 + (size_t)i * NJ3, hist_pos(a, (uint64_t)(ctx - 1 - i)),
               NJ3 * sizeof(float));
    /* The new clip set-up, re-rooted: the clip at the phase onto the
     * performer's hips and heading at the cue. */
    clipset *n = &a->next;
    const float *last = hist_pos(a, 0);
    n->seg = seg;
    n->step = c->motion.rate / a->rate;
    n->pos = s->start + phase_frames * n->step;
    if (n->pos > s->end - 1) n->pos = s->end - 1;
    n->yaw = 0;
    n->mfrom = n->mto = (pnb_vec3){0, 0, 0};
    float here[NJ3];
    clip_positions(sp, n, n->pos, here);
    n->yaw = pnb_wrap_angle(pnb_heading(last, 0) - pnb_heading(here, 0));
    n->mfrom = (pnb_vec3){here[0], here[1], here[2]};
    n->mto = (pnb_vec3){last[0], last[1], last[2]};
    /* X2: the clip from the phase on, at the live rate. */
    for (int i = 0; i < ctx; i++)
        clip_positions(sp, n, n->pos + i * n->step, sp->x2 + (size_t)i * NJ3);
    /* The seam poses: NA the last output, NB the clip at the phase. */
    pnb_pose_read(&sp->skel[a->layout], hist_vals(a, 0) + a->ref, &a->NA);
    n->direct = map_clip_joints(sp, a, n);
    if (n->direct) {
        clip_direct_frame(sp, n, (int)floor(n->pos), &a->NA, &a->NB);
        n->from = a->NB.t[0];
        n->to = a->NA.t[0];
    }
    clip_pose(sp, a, n, n->pos, &a->NA, &a->NB);

    pnb_splice_job *j = &sp->job;
    memset(j, 0, sizeof *j);
    j->avatar = id;
    j->segment = seg;
    j->trigger = trigger;
    j->rate = a->rate;
    j->x1 = sp->x1;
    j->n1 = ctx;
    j->x2 = sp->x2;
    j->n2 = ctx;
    j->gap = gap;
    j->z = a->z;
    a->cue_frames = a->frames;
    a->ctx = ctx;
    a->max_gap = max_gap;
    sp->busy = 1;
    return j;
}

static void swap_poses(pnb_pose *x, pnb_pose *y)
{
    pnb_pose t = *x;
    *x = *y;
    *y = t;
}

int pnb_splice_job_done(pnb_splicer *sp, pnb_splice_job *job, pnb_err *err)
{
    if (job != &sp->job || !sp->busy) return pnb_err_set(err, "splice: not the job out");
    sp->busy = 0;
    if (job->avatar < 0) return pnb_err_set(err, "the avatar's stream changed meanwhile");
    avatar *a = &sp->av[job->avatar];
    if (!job->ok)
        return pnb_err_set(err, "%s", job->error[0] ? job->error : "the connector failed");
    if (job->segment < 0) {
        /* A return to live: it starts when the clip ends (unless a cue
         * came first and took the avatar elsewhere). */
        if (a->state != PNB_SPLICE_CLIP || !a->rissued)
            return pnb_err_set(err, "the return is no longer wanted");
        memcpy(a->rx2, job->x2, 2 * NJ3 * sizeof(float));
        a->rgap = job->gap;
        a->rms = job->connector_ms;
        return 0;
    }
    if (a->next.seg != job->segment) return pnb_err_set(err, "splice: the set-up changed");
    a->rissued = 0;
    a->rgap = 0;
    a->zret = 0;
    /* Frames emitted since the cue: the transition is that far along. */
    uint64_t m = a->frames - a->cue_frames;
    clipset t = a->cur;
    a->cur = a->next;
    a->next = t;
    a->next.seg = -1;
    swap_poses(&a->A, &a->NA);
    swap_poses(&a->B, &a->NB);
    a->gap = job->gap;
    a->k = m < (uint64_t)job->gap ? (int)m : job->gap;
    if (a->frames >= 2 && job->n2 >= 2)
        join_c1(a->z + (size_t)a->k * NJ3, a->gap - a->k, a->rate, hist_pos(a, 0), hist_pos(a, 1),
                job->x2, job->x2 + NJ3);
    if (m > (uint64_t)job->gap) a->cur.pos += (double)(m - (uint64_t)job->gap) * a->cur.step;
    a->state = PNB_SPLICE_TRANSITION_IN;
    a->held = 0;
    pnb_splice_event *e = log_add(sp, job->avatar, seg_of(sp, job->segment)->name, job->trigger);
    const pnb_library_segment *s = seg_of(sp, job->segment);
    e->phase_s = (a->cur.pos - s->start) / sp->lib->clips[s->clip].motion.rate;
    e->connector_ms = job->connector_ms;
    e->gap = job->gap;
    e->ref_jump = ref_jump(a);
    e->frame = a->frames;
    a->ev = sp->nlog - 1;
    a->ev_out_pending = 0;
    return 0;
}

int pnb_splice_busy(const pnb_splicer *sp) { return sp->busy; }

pnb_splice_job *pnb_splice_take_job(pnb_splicer *sp)
{
    if (!sp->job_new) return NULL;
    sp->job_new = 0;
    return &sp->job;
}

void pnb_splice_set_time(pnb_splicer *sp, uint64_t now_ns) { sp->now_ns = now_ns; }

pnb_splice_state pnb_splice_state_of(const pnb_splicer *sp, int id, int *segment,
                                     uint64_t *frames)
{
    if (id < 0 || id >= PNB_SPLICE_MAX_AVATARS) {
        if (segment) *segment = -1;
        if (frames) *frames = 0;
        return PNB_SPLICE_LIVE;
    }
    const avatar *a = &sp->av[id];
    if (segment) *segment = a->cur.seg;
    if (frames) *frames = a->frames;
    return a->state;
}

const pnb_splice_event *pnb_splice_events(const pnb_splicer *sp, int *n)
{
    *n = sp->nlog;
    return sp->log;
}
