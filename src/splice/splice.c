/* The splice state machine: live, transition, clip, inertialized return
 * (see splice.h for the behaviour).
 *
 * Per avatar: the output history, the live input, the clip playing, the
 * cue whose job is out, the transition playing, the blend or connector
 * return back to live, the lookahead's delay line and the stall flags,
 * each a struct of its own.  step() runs one function per state; a state
 * function makes the frame or changes the state (always through enter(),
 * which asserts that the edge is allowed) and has the new state's run on
 * the same input.  The invariants the comments state are asserted (the
 * CI's sanitizer build keeps assert on). */
#include "src/splice/splice.h"

#include <assert.h>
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
    const pnb_library *lib;       /* the library seg indexes: the splicer's at the cue,
                                     kept while the clip plays (pnb_splice_set_library) */
    double pos, step;             /* clip frame, and clip frames per output frame */
    double yaw;
    pnb_vec3 from, to;            /* root re-rooting: turn about from, move to to */
    pnb_vec3 mfrom, mto;          /* the same for model positions */
    int direct;                   /* clip copied by joint name, else fitted */
    int *joint;                   /* (live njoints) clip joint per live joint, -1 */
} clipset;

/* The frames shown, a ring indexed by the avatar's frame count. */
typedef struct history {
    float *vals;                  /* (H, MAX_VALUES) */
    float *pos;                   /* (H, 63) their model positions */
} history;

/* The live input as it arrives (after the lookahead's delay). */
typedef struct live_input {
    float *frame[3];              /* the last three, [0] newest */
    float pos[NJ3];               /* model positions of frame[0], once pos_ok */
    int pos_ok;
} live_input;

/* A cue whose job is out: the clip it leads into, its seam poses and the
 * buffer the job fills.  job_done swaps them into clip and trans. */
typedef struct pending_cue {
    clipset clip;                 /* seg -1 when no cue is pending */
    float *z;                     /* (PNB_SPLICE_MAX_GAP, 63), the job's */
    pnb_pose from, to;            /* the last output at the cue, the clip at its phase */
    uint64_t frames;              /* frames emitted at the cue */
} pending_cue;

/* The transition playing: Z frames fitted between two seam poses, either
 * into a clip (TRANSITION_IN, z) or back to live by the connector
 * (TRANSITION_OUT with ret.playing, ret.z).  0 <= k <= gap. */
typedef struct transition {
    float *z;                     /* (PNB_SPLICE_MAX_GAP, 63) the Z of the cue taken */
    int gap, k;                   /* its frames, and those shown */
    pnb_pose from, to;            /* seam poses: where it leaves, where it arrives */
} transition;

/* The return to live by inertialization (TRANSITION_OUT, not playing). */
typedef struct blend {
    decay *rot, *move;            /* (live njoints) each: rotation, translation */
    double elapsed, t1;           /* seconds into it, and its length */
} blend;

/* A return to live made by the connector (lookahead only). */
typedef struct conn_return {
    float *z;                     /* (PNB_SPLICE_MAX_GAP, 63) its Z */
    float x2[2 * NJ3];            /* the first two live frames after it */
    int gap;                      /* its length; 0 while none is ready */
    int issued;                   /* a return job is out or ready for this clip */
    int playing;                  /* TRANSITION_OUT is playing z through trans */
    uint64_t start;               /* output frame at which it starts */
    uint64_t live0;               /* input index of its first live frame (X2[0]) */
    double ms;                    /* its connector time */
    int ctx, max_gap;             /* the connector's needs at the last cue */
} conn_return;

/* Lookahead (opts.lookahead_ms > 0): the output runs `delay` inputs behind. */
typedef struct lookahead {
    float *dly;                   /* (DLY, MAX_VALUES) the last inputs, ring by din */
    uint64_t din;                 /* inputs pushed */
    int delay;                    /* in frames at the avatar's rate; 0 without lookahead */
} lookahead;

/* Frames without an input of their own. */
typedef struct stall {
    int held;                     /* the last output was a held pose (no input) */
    int resume;                   /* live is back after a hold; the blend starts next frame */
    int owed;                     /* frames sent ahead (pnb_splice_advance): as many
                                     inputs are taken in without a frame of their own */
} stall;

/* The log line of the running transition. */
typedef struct event_ref {
    int slot;                     /* index in the log, -1 for none */
    int out_pending;              /* measure jump_out at the next clip frame */
} event_ref;

typedef struct avatar {
    int layout;                /* -1 until the first frame; else 0 nodisp, 1 disp */
    int nvalues, ref;          /* values per frame, leading reference floats */
    double rate;
    pnb_splice_state state;    /* changed by enter() only */
    uint64_t frames;           /* output frames emitted */
    uint64_t inputs;           /* live frames seen */
    float *out;                /* (MAX_VALUES) the frame handed out */
    history hist;
    live_input live;
    clipset clip;              /* the clip playing (TRANSITION_IN and CLIP) */
    pending_cue cue;
    transition trans;
    blend blend;
    conn_return ret;
    lookahead look;
    stall stall;
    event_ref ev;
    pnb_pose pose, tmp;        /* scratch (live skeleton): the pose being made, and another */
    pnb_pose live_pose[2];     /* scratch for the blend's start: live at the last two outputs */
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
    free(a->hist.vals);
    free(a->hist.pos);
    for (int i = 0; i < 3; i++) free(a->live.frame[i]);
    free(a->out);
    free(a->clip.joint);
    free(a->cue.clip.joint);
    free(a->cue.z);
    free(a->trans.z);
    free(a->ret.z);
    free(a->look.dly);
    free(a->blend.rot);
    free(a->blend.move);
    pnb_pose *poses[] = {&a->cue.from, &a->cue.to, &a->trans.from, &a->trans.to,
                         &a->pose, &a->tmp, &a->live_pose[0], &a->live_pose[1]};
    for (size_t i = 0; i < PNB_ARRAY_LEN(poses); i++) pnb_pose_free(poses[i]);
}

static int avatar_alloc(avatar *a, int nj, pnb_err *err)
{
    memset(a, 0, sizeof *a);
    a->layout = -1;
    a->clip.seg = a->cue.clip.seg = -1;
    a->ev.slot = -1;
    a->hist.vals = calloc((size_t)H * MAX_VALUES, sizeof *a->hist.vals);
    a->hist.pos = calloc((size_t)H * NJ3, sizeof *a->hist.pos);
    for (int i = 0; i < 3; i++) a->live.frame[i] = calloc(MAX_VALUES, sizeof *a->live.frame[i]);
    a->out = calloc(MAX_VALUES, sizeof *a->out);
    a->clip.joint = calloc((size_t)nj, sizeof *a->clip.joint);
    a->cue.clip.joint = calloc((size_t)nj, sizeof *a->cue.clip.joint);
    /* Two Z buffers: a cue's job may fill one while a transition plays the other. */
    a->cue.z = calloc((size_t)PNB_SPLICE_MAX_GAP * NJ3, sizeof *a->cue.z);
    a->trans.z = calloc((size_t)PNB_SPLICE_MAX_GAP * NJ3, sizeof *a->trans.z);
    a->ret.z = calloc((size_t)PNB_SPLICE_MAX_GAP * NJ3, sizeof *a->ret.z);
    a->look.dly = calloc((size_t)DLY * MAX_VALUES, sizeof *a->look.dly);
    a->blend.rot = calloc((size_t)nj, sizeof *a->blend.rot);
    a->blend.move = calloc((size_t)nj, sizeof *a->blend.move);
    if (!a->hist.vals || !a->hist.pos || !a->live.frame[0] || !a->live.frame[1] ||
        !a->live.frame[2] || !a->out || !a->clip.joint || !a->cue.clip.joint || !a->cue.z ||
        !a->trans.z || !a->ret.z || !a->look.dly || !a->blend.rot || !a->blend.move)
        return pnb_err_code(err, PNB_E_NOMEM, "splice: out of memory");
    pnb_pose *poses[] = {&a->cue.from, &a->cue.to, &a->trans.from, &a->trans.to,
                         &a->pose, &a->tmp, &a->live_pose[0], &a->live_pose[1]};
    for (size_t i = 0; i < PNB_ARRAY_LEN(poses); i++)
        if (pnb_pose_alloc(poses[i], nj, err) != 0) return -1;
    return 0;
}

pnb_splicer *pnb_splice_create(const pnb_library *lib, const pnb_jointmap *live_map,
                               const pnb_splice_opts *opts, pnb_err *err)
{
    pnb_splicer *sp = calloc(1, sizeof *sp);
    if (!sp) return pnb_err_code(err, PNB_E_NOMEM, "splice: out of memory"), NULL;
    sp->lib = lib;
    if (opts) sp->opts = *opts;
    else pnb_splice_opts_default(&sp->opts);
    if (!(sp->opts.gap_ms > 0 && sp->opts.gap_ms <= 5000) ||
        !(sp->opts.blend_ms > 0 && sp->opts.blend_ms <= 5000) ||
        !(sp->opts.lookahead_ms >= 0 && sp->opts.lookahead_ms <= 2000)) {
        pnb_err_code(err, PNB_E_RANGE,
                     "splice: gap and blend must be in (0, 5000] ms, lookahead in [0, 2000]");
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
        pnb_err_code(err, PNB_E_NOMEM, "splice: out of memory");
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

/* The output back frames before the newest (0: the newest). */
static float *hist_vals(avatar *a, uint64_t back)
{
    assert(back < a->frames && back < H);
    return a->hist.vals + (size_t)((a->frames - 1 - back) % H) * MAX_VALUES;
}

static float *hist_pos(avatar *a, uint64_t back)
{
    assert(back < a->frames && back < H);
    return a->hist.pos + (size_t)((a->frames - 1 - back) % H) * NJ3;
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

/* Every change of state goes through here.  The edges allowed:
 *   LIVE           -> TRANSITION_IN (a cue's job is back), TRANSITION_OUT (live
 *                     is back after a hold: the blend)
 *   TRANSITION_IN  -> CLIP (Z shown), TRANSITION_IN (another cue)
 *   CLIP           -> TRANSITION_OUT (the clip ended), LIVE (it ended in a
 *                     silence: the resume blends), TRANSITION_IN (another cue)
 *   TRANSITION_OUT -> LIVE (the offsets are zero, or a silence), TRANSITION_IN
 * and, for a new stream (no frame shown yet), anything -> LIVE.  A clip is
 * set up exactly in TRANSITION_IN and CLIP, the connector's return plays
 * only in TRANSITION_OUT. */
static void enter(avatar *a, pnb_splice_state to)
{
    static const unsigned char allowed[4][4] = {
        /* to:                       LIVE IN CLIP OUT */
        [PNB_SPLICE_LIVE] =           {0,  1,  0,  1},
        [PNB_SPLICE_TRANSITION_IN] =  {0,  1,  1,  0},
        [PNB_SPLICE_CLIP] =           {1,  1,  0,  1},
        [PNB_SPLICE_TRANSITION_OUT] = {1,  1,  0,  0},
    };
    assert((unsigned)a->state < 4 && (unsigned)to < 4);
    assert(allowed[a->state][to] || (a->frames == 0 && to == PNB_SPLICE_LIVE));
    assert((to == PNB_SPLICE_TRANSITION_IN || to == PNB_SPLICE_CLIP) == (a->clip.seg >= 0));
    assert(!a->ret.playing || to == PNB_SPLICE_TRANSITION_OUT);
    assert(to != PNB_SPLICE_TRANSITION_IN ||
           (a->trans.gap >= 1 && a->trans.gap <= PNB_SPLICE_MAX_GAP && a->trans.k <= a->trans.gap));
    (void)allowed;
    a->state = to;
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
    pnb_pose_read(&sp->skel[a->layout], vals + a->ref, &a->tmp);
    pnb_pose_model(&sp->skel[a->layout], &sp->map[a->layout], &a->tmp, &sp->work, hist_pos(a, 0));
    if (vals != a->out) memcpy(a->out, vals, (size_t)a->nvalues * sizeof *dst);
}

static pnb_splice_event *log_add(pnb_splicer *sp, int id, const char *segment, pnb_trigger t)
{
    if (sp->nlog == PNB_SPLICE_LOG) {
        memmove(sp->log, sp->log + 1, (PNB_SPLICE_LOG - 1) * sizeof *sp->log);
        sp->nlog--;
        for (int i = 0; i < PNB_SPLICE_MAX_AVATARS; i++)
            if (sp->av[i].ev.slot >= 0) sp->av[i].ev.slot--;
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
    return a->ev.slot >= 0 && a->ev.slot < sp->nlog ? &sp->log[a->ev.slot] : NULL;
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

static const pnb_library_segment *seg_of(const clipset *cs)
{
    return &cs->lib->segments[cs->seg];
}

static const pnb_library_clip *clip_of(const clipset *cs)
{
    return &cs->lib->clips[seg_of(cs)->clip];
}

/* Model positions of clip set cs at fractional frame f (clamped to the
 * segment), re-rooted, into out. */
static void clip_positions(const clipset *cs, double f, float *out)
{
    const pnb_library_segment *s = seg_of(cs);
    const pnb_library_clip *c = clip_of(cs);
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
    const pnb_library_clip *c = clip_of(cs);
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
    const pnb_library_segment *s = seg_of(cs);
    if (cs->direct) {
        if (f < s->start) f = s->start;
        if (f > s->end - 1) f = s->end - 1;
        int f0 = (int)floor(f), f1 = f0 + 1 < s->end ? f0 + 1 : f0;
        clip_direct_frame(sp, cs, f0, start, out);
        if (f1 != f0 && f > f0) {
            clip_direct_frame(sp, cs, f1, start, &a->tmp);
            pnb_pose_blend(out, &a->tmp, f - f0, out);
        }
        pnb_pose_turn(out, cs->yaw, cs->from, cs->to);
    } else {
        float target[NJ3];
        clip_positions(cs, f, target);
        if (out != start) pnb_pose_copy(out, start);
        pnb_pose_fit(&sp->skel[a->layout], &sp->map[a->layout], out, target, &sp->work);
    }
}

/* Name map from the live skeleton to the clip's; 1 when every joint the
 * live map uses is found (the clip can be copied rotation by rotation). */
static int map_clip_joints(pnb_splicer *sp, const avatar *a, clipset *cs)
{
    const pnb_library_clip *c = clip_of(cs);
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
    int has2 = a->frames >= 2 && !a->stall.held;
    /* out0, out1: the last two outputs; live0, live1: the live frames at their times. */
    pnb_pose *out0 = &a->pose, *out1 = &a->tmp;
    pnb_pose *live0 = &a->live_pose[0], *live1 = &a->live_pose[1];
    pnb_pose_read(s, hist_vals(a, 0) + a->ref, out0);
    pnb_pose_read(s, (has2 ? hist_vals(a, 1) : hist_vals(a, 0)) + a->ref, out1);
    int n = a->inputs >= 3 ? 2 : a->inputs >= 2 ? 1 : 0;
    pnb_pose_read(s, a->live.frame[n >= 1 ? 1 : 0] + a->ref, live0);
    /* After a hold (upstream was silent) frame[2] is from before the
     * silence: live1 is the newest frame instead, and the offset's velocity
     * is minus live's, so the output leaves the held pose from rest. */
    pnb_pose_read(s, a->live.frame[resume ? 0 : n >= 2 ? 2 : n] + a->ref, live1);
    double t1 = sp->opts.blend_ms * 1e-3, longest = t1;
    for (int j = 0; j < s->njoints; j++) {
        pnb_vec3 x0 = pnb_quat_log(pnb_quat_mul(out0->q[j], pnb_quat_conj(live0->q[j])));
        pnb_vec3 xm = pnb_quat_log(pnb_quat_mul(out1->q[j], pnb_quat_conj(live1->q[j])));
        /* After a hold, exp(r) live must stand still at the start: r's
         * rate is minus live's turn (left, per frame) through J_r^-1. */
        pnb_vec3 dx = resume ? pnb_so3_jr_inv(x0, pnb_quat_log(pnb_quat_mul(
                                   live0->q[j], pnb_quat_conj(live1->q[j]))))
                             : pnb_vec3_sub(x0, xm);
        double l = decay_init(&a->blend.rot[j], x0, pnb_vec3_scale(dx, a->rate), t1,
                              BLEND_ACC_RAD);
        if (l > longest) longest = l;
        pnb_vec3 y0 = pnb_vec3_sub(out0->t[j], live0->t[j]);
        pnb_vec3 ym = pnb_vec3_sub(out1->t[j], live1->t[j]);
        pnb_vec3 dy = resume ? pnb_vec3_sub(live0->t[j], live1->t[j]) : pnb_vec3_sub(y0, ym);
        l = decay_init(&a->blend.move[j], y0, pnb_vec3_scale(dy, a->rate), t1, BLEND_ACC_CM);
        if (l > longest) longest = l;
    }
    a->blend.elapsed = 0;
    a->blend.t1 = longest;
    enter(a, PNB_SPLICE_TRANSITION_OUT);
}

/* One blended frame: live input + decayed offsets, into a->out. */
static void return_frame(pnb_splicer *sp, avatar *a, const float *in)
{
    const pnb_skeleton *s = &sp->skel[a->layout];
    a->blend.elapsed += 1.0 / a->rate;
    pnb_pose_read(s, in + a->ref, &a->pose);
    for (int j = 0; j < s->njoints; j++) {
        pnb_vec3 r = decay_at(&a->blend.rot[j], a->blend.elapsed);
        a->pose.q[j] = pnb_quat_normalize(pnb_quat_mul(pnb_quat_exp(r), a->pose.q[j]));
        a->pose.t[j] = pnb_vec3_add(a->pose.t[j], decay_at(&a->blend.move[j], a->blend.elapsed));
    }
    memcpy(a->out, in, (size_t)a->ref * sizeof *in);
    pnb_pose_write(s, &a->pose, a->out + a->ref);
}

/* ---- frames -------------------------------------------------------------------- */

/* The next transition frame (z[k] on the live skeleton, between the seam
 * poses trans.from and trans.to) into a->out. */
static void transition_frame(pnb_splicer *sp, avatar *a, const float *z, const float *ref_src)
{
    assert(a->trans.k >= 0 && a->trans.k < a->trans.gap && a->trans.gap <= PNB_SPLICE_MAX_GAP);
    const pnb_skeleton *s = &sp->skel[a->layout];
    double t = (double)(a->trans.k + 1) / (double)(a->trans.gap + 1);
    pnb_pose_blend(&a->trans.from, &a->trans.to, t, &a->pose);
    pnb_pose_fit(s, &sp->map[a->layout], &a->pose, z + (size_t)a->trans.k * NJ3, &sp->work);
    memcpy(a->out, ref_src, (size_t)a->ref * sizeof *ref_src);
    pnb_pose_write(s, &a->pose, a->out + a->ref);
    a->trans.k++;
}

static void clip_frame(pnb_splicer *sp, avatar *a, const float *ref_src)
{
    /* Fitted clips start from the previous output, so the parts the model
     * does not cover stay continuous. */
    pnb_pose_read(&sp->skel[a->layout], hist_vals(a, 0) + a->ref, &a->pose);
    clip_pose(sp, a, &a->clip, a->clip.pos, a->clip.direct ? &a->trans.from : &a->pose, &a->pose);
    memcpy(a->out, ref_src, (size_t)a->ref * sizeof *ref_src);
    pnb_pose_write(&sp->skel[a->layout], &a->pose, a->out + a->ref);
    a->clip.pos += a->clip.step;
}

static int clip_over(const avatar *a)
{
    return a->clip.pos > seg_of(&a->clip)->end - 1 + 1e-9;
}

/* The input frame with index i (inputs counted from 0) from the delay ring. */
static const float *delayed(const avatar *a, uint64_t i)
{
    assert(i < a->look.din && a->look.din - i <= DLY); /* still in the ring */
    return a->look.dly + (size_t)(i % DLY) * MAX_VALUES;
}

static void store_positions(pnb_splicer *sp, avatar *a, const float *frame, float *out63)
{
    pnb_pose_read(&sp->skel[a->layout], frame + a->ref, &a->tmp);
    pnb_pose_model(&sp->skel[a->layout], &sp->map[a->layout], &a->tmp, &sp->work, out63);
}

/* With lookahead, a return made by the connector: a few frames before the
 * clip ends, X1 is the last ctx output frames as they will be (the history,
 * then the clip's remaining frames) and X2 the live frames that will follow
 * the transition, already received because the output runs look.delay
 * frames late.  The transition (at most gap frames) must end no later than
 * the newest input: (r - 1) + gap + ctx <= delay, r the clip frames still
 * to show. */
static void maybe_issue_return(pnb_splicer *sp, avatar *a, int id)
{
    const pnb_library_segment *g = seg_of(&a->clip);
    int r = (int)floor((g->end - 1 - a->clip.pos) / a->clip.step + 1e-9) + 1;
    if (a->ret.issued || r > RET_AHEAD + 1 || sp->busy || a->ret.ctx < 2) return;
    int gap = pnb_splice_gap_frames(sp, a->rate, a->ret.max_gap);
    if (gap > a->look.delay - a->ret.ctx - (r - 1)) gap = a->look.delay - a->ret.ctx - (r - 1);
    uint64_t o_now = a->frames, i_now = a->look.din - 1;
    uint64_t te = o_now + (uint64_t)r - 1;
    int64_t live0 = (int64_t)i_now + r + gap - a->look.delay;
    a->ret.issued = 1;
    /* Too short a lookahead, or too young a stream: blend instead. */
    if (gap < 4 || live0 < 0 || o_now < (uint64_t)a->ret.ctx) return;
    for (int i = 0; i < a->ret.ctx; i++) {
        uint64_t o = te - (uint64_t)(a->ret.ctx - 1 - i);
        float *dst = sp->x1 + (size_t)i * NJ3;
        if (o < o_now) memcpy(dst, hist_pos(a, o_now - 1 - o), NJ3 * sizeof *dst);
        else clip_positions(&a->clip, a->clip.pos + (double)(o - o_now) * a->clip.step, dst);
    }
    for (int j = 0; j < a->ret.ctx; j++)
        store_positions(sp, a, delayed(a, (uint64_t)live0 + (uint64_t)j), sp->x2 + (size_t)j * NJ3);
    pnb_splice_job *jb = &sp->job;
    memset(jb, 0, sizeof *jb);
    jb->avatar = id;
    jb->segment = -1;
    jb->trigger = PNB_TRIGGER_RETURN;
    jb->rate = a->rate;
    jb->x1 = sp->x1;
    jb->n1 = a->ret.ctx;
    jb->x2 = sp->x2;
    jb->n2 = a->ret.ctx;
    jb->gap = gap;
    jb->z = a->ret.z;
    a->ret.start = te + 1;
    a->ret.live0 = (uint64_t)live0;
    a->ret.gap = 0;
    /* The transition ends no later than the newest input. */
    assert(gap <= PNB_SPLICE_MAX_GAP && (r - 1) + gap + a->ret.ctx <= a->look.delay);
    assert(!sp->busy && !sp->job_new); /* one job in flight */
    sp->busy = 1;
    sp->job_new = 1;
}

/* At the clip's end with a connector return ready: start it. */
static int start_zreturn(pnb_splicer *sp, avatar *a, int id)
{
    if (a->ret.gap <= 0 || a->frames != a->ret.start || a->frames < 2) return 0;
    assert(a->ret.gap <= PNB_SPLICE_MAX_GAP);
    const pnb_skeleton *s = &sp->skel[a->layout];
    pnb_pose_read(s, hist_vals(a, 0) + a->ref, &a->trans.from);
    pnb_pose_read(s, delayed(a, a->ret.live0) + a->ref, &a->trans.to);
    a->trans.gap = a->ret.gap;
    a->trans.k = 0;
    join_c1(a->ret.z, a->trans.gap, a->rate, hist_pos(a, 0), hist_pos(a, 1), a->ret.x2,
            a->ret.x2 + NJ3);
    pnb_splice_event *e = log_add(sp, id, "", PNB_TRIGGER_RETURN);
    e->ref_jump = ref_jump(a);
    e->connector_ms = a->ret.ms;
    e->gap = a->trans.gap;
    a->ev.slot = sp->nlog - 1;
    a->ev.out_pending = 1;
    a->ret.playing = 1;
    a->ret.gap = 0;
    enter(a, PNB_SPLICE_TRANSITION_OUT);
    return 1;
}

/* What a state's step did: made a frame (MADE), passed the input through
 * (SAME), or changed the state so that the new state's step must run on
 * the same input (AGAIN). */
enum { MADE = 0, SAME = 1, AGAIN = 2 };

/* The last output again: a stall (no input) or the first frame back. */
static int hold(avatar *a, int held)
{
    memcpy(a->out, hist_vals(a, 0), (size_t)a->nvalues * sizeof *a->out);
    if (held) a->stall.held = 1;
    return MADE;
}

static int pass(avatar *a, const float *in)
{
    memcpy(a->out, in, (size_t)a->nvalues * sizeof *in);
    return SAME;
}

static int step_live(pnb_splicer *sp, avatar *a, const float *in)
{
    if (!in) return hold(a, 1);
    if (a->stall.held || a->stall.resume) {
        /* Live is back after a hold.  The frames before this one are from
         * before the silence, so live's velocity is not known yet: the held
         * pose once more, and the blend starts at the next frame. */
        if (!a->stall.resume) {
            a->stall.resume = 1;
            return hold(a, 0);
        }
        a->stall.resume = 0;
        start_return(sp, a, 1);
        return AGAIN;
    }
    return pass(a, in);
}

static int step_transition_in(pnb_splicer *sp, avatar *a, const float *in)
{
    if (a->trans.k < a->trans.gap) {
        transition_frame(sp, a, a->trans.z, in ? in : hist_vals(a, 0));
        return MADE;
    }
    a->ev.out_pending = 1;
    enter(a, PNB_SPLICE_CLIP);
    return AGAIN;
}

static int step_clip(pnb_splicer *sp, avatar *a, int id, const float *in)
{
    if (!clip_over(a)) {
        if (a->look.delay > 0 && in) maybe_issue_return(sp, a, id);
        clip_frame(sp, a, in ? in : hist_vals(a, 0));
        return MADE;
    }
    /* No live frame to return to: hold the clip's last pose. */
    if (!in) return hold(a, 1);
    a->clip.seg = -1;
    a->ret.issued = 0;
    if (a->stall.held || !start_zreturn(sp, a, id)) {
        pnb_splice_event *e = log_add(sp, id, "", PNB_TRIGGER_RETURN);
        e->ref_jump = ref_jump(a);
        a->ev.slot = sp->nlog - 1;
        if (a->stall.held) enter(a, PNB_SPLICE_LIVE); /* it ended in a silence: live resumes */
        else start_return(sp, a, 0);
    }
    return AGAIN;
}

static int step_transition_out(pnb_splicer *sp, avatar *a, const float *in)
{
    if (a->ret.playing) {
        if (a->trans.k < a->trans.gap) {
            transition_frame(sp, a, a->ret.z, in ? in : hist_vals(a, 0));
            return MADE;
        }
        a->ret.playing = 0;
        enter(a, PNB_SPLICE_LIVE); /* the live frames the connector aimed at */
        return AGAIN;
    }
    if (!in) {
        /* A tick while returning: hold the last pose; live resumes from it. */
        enter(a, PNB_SPLICE_LIVE);
        return hold(a, 1);
    }
    if (a->blend.elapsed + 1.0 / a->rate < a->blend.t1 - 1e-9) {
        return_frame(sp, a, in);
        return MADE;
    }
    enter(a, PNB_SPLICE_LIVE); /* the offsets are zero from here */
    return pass(a, in);
}

/* Produces the output for this step into a->out; in is the live input or
 * NULL for a tick.  Returns 1 when the output is the input unchanged. */
static int step(pnb_splicer *sp, avatar *a, int id, const float *in)
{
    for (int n = 0;; n++) {
        /* A frame passes through four states at the most: TRANSITION_IN ->
         * CLIP -> TRANSITION_OUT -> LIVE (a blend shorter than a frame). */
        assert(n < 4);
        int r = AGAIN;
        switch (a->state) {
        case PNB_SPLICE_LIVE: r = step_live(sp, a, in); break;
        case PNB_SPLICE_TRANSITION_IN: r = step_transition_in(sp, a, in); break;
        case PNB_SPLICE_CLIP: r = step_clip(sp, a, id, in); break;
        case PNB_SPLICE_TRANSITION_OUT: r = step_transition_out(sp, a, in); break;
        }
        if (r != AGAIN) return r;
    }
}

static void after_emit(pnb_splicer *sp, avatar *a, pnb_splice_state before)
{
    pnb_splice_event *e = cur_event(sp, a);
    if (!e) return;
    if (a->frames == e->frame + 1) {
        e->jump_in = jump_now(a);
        e->first_ns = sp->now_ns;
    }
    if (a->ev.out_pending &&
        (before == PNB_SPLICE_CLIP || (before == PNB_SPLICE_LIVE && !a->ret.playing))) {
        e->jump_out = jump_now(a);
        a->ev.out_pending = 0;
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
        a->frames = a->inputs = a->look.din = 0;
        a->clip.seg = a->cue.clip.seg = -1;
        a->ret.playing = a->ret.issued = a->ret.gap = 0;
        memset(&a->stall, 0, sizeof a->stall);
        enter(a, PNB_SPLICE_LIVE);
    }
    assert(a->stall.owed >= 0 && nvalues <= MAX_VALUES);
    a->rate = rate;
    a->look.delay = 0;
    if (sp->opts.lookahead_ms > 0) {
        /* The output shows the input of `delay` frames ago (the first frame
         * until there is one that old). */
        long d = lround(sp->opts.lookahead_ms * 1e-3 * rate);
        a->look.delay = (int)(d < 1 ? 1 : d > DLY - 1 ? DLY - 1 : d);
        memcpy(a->look.dly + (size_t)(a->look.din % DLY) * MAX_VALUES, values,
               (size_t)nvalues * sizeof *values);
        a->look.din++;
        uint64_t shown = a->look.din > (uint64_t)a->look.delay
                             ? a->look.din - 1 - (uint64_t)a->look.delay : 0;
        values = delayed(a, shown);
    }
    float *t = a->live.frame[2];
    a->live.frame[2] = a->live.frame[1];
    a->live.frame[1] = a->live.frame[0];
    a->live.frame[0] = t;
    memcpy(a->live.frame[0], values, (size_t)nvalues * sizeof *values);
    a->inputs++;
    a->live.pos_ok = 0;
    if (a->stall.owed > 0) {
        /* Its frame went out ahead of it: taken in, nothing to send. */
        a->stall.owed--;
        if (state) *state = a->state;
        if (same) *same = 0;
        return a->out;
    }
    int s = step(sp, a, id, values);
    pnb_splice_state before = a->state;
    a->stall.held = 0;
    emit(sp, a, a->out);
    after_emit(sp, a, before);
    if (state) *state = a->state;
    if (same) *same = s && a->look.delay == 0; /* delayed values are not this input's bytes */
    return a->out;
}

const float *pnb_splice_tick(pnb_splicer *sp, int id, pnb_splice_state *state)
{
    if (id < 0 || id >= PNB_SPLICE_MAX_AVATARS) return NULL;
    avatar *a = &sp->av[id];
    if (a->layout < 0 || a->frames == 0) return NULL;
    step(sp, a, id, NULL);
    pnb_splice_state before = a->state;
    int held = a->stall.held;
    emit(sp, a, a->out);
    a->stall.held = held;
    after_emit(sp, a, before);
    if (state) *state = a->state;
    return a->out;
}

const float *pnb_splice_advance(pnb_splicer *sp, int id, pnb_splice_state *state)
{
    const float *out = pnb_splice_tick(sp, id, state);
    if (out) sp->av[id].stall.owed++;
    return out;
}

void pnb_splice_forget(pnb_splicer *sp, int id)
{
    if (id < 0 || id >= PNB_SPLICE_MAX_AVATARS) return;
    avatar *a = &sp->av[id];
    /* A job in flight for it is void, as when its layout changes; the next
     * frame in this slot, of whichever avatar, starts over, live. */
    if (sp->busy && sp->job.avatar == id) sp->job.avatar = -1;
    a->layout = -1;
    a->nvalues = 0;
    a->frames = a->inputs = 0;
    memset(&a->stall, 0, sizeof a->stall);
    enter(a, PNB_SPLICE_LIVE);
}

int pnb_splice_owes(const pnb_splicer *sp, int id)
{
    return id >= 0 && id < PNB_SPLICE_MAX_AVATARS && sp->av[id].stall.owed > 0;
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
    if (!a->live.pos_ok) {
        pnb_pose_read(&sp->skel[a->layout], a->live.frame[0] + a->ref, &a->tmp);
        pnb_pose_model(&sp->skel[a->layout], &sp->map[a->layout], &a->tmp, &sp->work, a->live.pos);
        a->live.pos_ok = 1;
    }
    return a->live.pos;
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
        return pnb_err_code(err, PNB_E_NOTFOUND, "no such segment"), NULL;
    if (sp->busy)
        return pnb_err_code(err, PNB_E_BUSY, "a transition is being computed; try again"), NULL;
    if (a->layout < 0 || a->frames == 0)
        return pnb_err_set(err, "the avatar has no frames yet"), NULL;
    if (ctx < 2 || ctx > H - 4 || (uint64_t)ctx > a->frames)
        return pnb_err_set(err, "not enough history yet (%llu of %d frames)",
                           (unsigned long long)a->frames, ctx), NULL;
    if (max_gap < 1) return pnb_err_set(err, "the model accepts no gap at %g fps", a->rate), NULL;
    if (!(phase_frames >= 0)) phase_frames = 0;
    const pnb_library_segment *s = &sp->lib->segments[seg];
    const pnb_library_clip *c = &sp->lib->clips[s->clip];
    int gap = pnb_splice_gap_frames(sp, a->rate, max_gap);

    /* X1: the last ctx output frames. */
    for (int i = 0; i < ctx; i++)
        memcpy(sp->x1 + (size_t)i * NJ3, hist_pos(a, (uint64_t)(ctx - 1 - i)),
               NJ3 * sizeof(float));
    /* The new clip set-up, re-rooted: the clip at the phase onto the
     * performer's hips and heading at the cue. */
    clipset *n = &a->cue.clip;
    const float *last = hist_pos(a, 0);
    n->seg = seg;
    n->lib = sp->lib;
    n->step = c->motion.rate / a->rate;
    n->pos = s->start + phase_frames * n->step;
    if (n->pos > s->end - 1) n->pos = s->end - 1;
    n->yaw = 0;
    n->mfrom = n->mto = (pnb_vec3){0, 0, 0};
    float here[NJ3];
    clip_positions(n, n->pos, here);
    n->yaw = pnb_wrap_angle(pnb_heading(last, 0) - pnb_heading(here, 0));
    n->mfrom = (pnb_vec3){here[0], here[1], here[2]};
    n->mto = (pnb_vec3){last[0], last[1], last[2]};
    /* X2: the clip from the phase on, at the live rate. */
    for (int i = 0; i < ctx; i++)
        clip_positions(n, n->pos + i * n->step, sp->x2 + (size_t)i * NJ3);
    /* The seam poses: from the last output, to the clip at the phase. */
    pnb_pose_read(&sp->skel[a->layout], hist_vals(a, 0) + a->ref, &a->cue.from);
    n->direct = map_clip_joints(sp, a, n);
    if (n->direct) {
        clip_direct_frame(sp, n, (int)floor(n->pos), &a->cue.from, &a->cue.to);
        n->from = a->cue.to.t[0];
        n->to = a->cue.from.t[0];
    }
    clip_pose(sp, a, n, n->pos, &a->cue.from, &a->cue.to);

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
    j->z = a->cue.z;
    a->cue.frames = a->frames;
    a->ret.ctx = ctx;
    a->ret.max_gap = max_gap;
    assert(!sp->busy && !sp->job_new); /* one job in flight */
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
    sp->job_new = 0; /* a job handed back untaken (a failed queue) is not to be taken */
    if (job->avatar < 0) return pnb_err_set(err, "the avatar's stream changed meanwhile");
    avatar *a = &sp->av[job->avatar];
    if (!job->ok)
        return pnb_err_set(err, "%s", job->error[0] ? job->error : "the connector failed");
    if (job->segment < 0) {
        /* A return to live: it starts when the clip ends (unless a cue
         * came first and took the avatar elsewhere). */
        if (a->state != PNB_SPLICE_CLIP || !a->ret.issued)
            return pnb_err_set(err, "the return is no longer wanted");
        assert(job->gap >= 1 && job->gap <= PNB_SPLICE_MAX_GAP && job->z == a->ret.z);
        memcpy(a->ret.x2, job->x2, 2 * NJ3 * sizeof(float));
        a->ret.gap = job->gap;
        a->ret.ms = job->connector_ms;
        return 0;
    }
    if (a->cue.clip.seg != job->segment) return pnb_err_set(err, "splice: the set-up changed");
    assert(job->gap >= 1 && job->gap <= PNB_SPLICE_MAX_GAP && job->z == a->cue.z);
    assert(a->frames >= a->cue.frames);
    a->ret.issued = 0;
    a->ret.gap = 0;
    a->ret.playing = 0;
    /* Frames emitted since the cue: the transition is that far along. */
    uint64_t m = a->frames - a->cue.frames;
    clipset t = a->clip;
    a->clip = a->cue.clip;
    a->cue.clip = t;
    a->cue.clip.seg = -1;
    swap_poses(&a->trans.from, &a->cue.from);
    swap_poses(&a->trans.to, &a->cue.to);
    float *z = a->trans.z;
    a->trans.z = a->cue.z;
    a->cue.z = z;
    a->trans.gap = job->gap;
    a->trans.k = m < (uint64_t)job->gap ? (int)m : job->gap;
    if (a->frames >= 2 && job->n2 >= 2)
        join_c1(a->trans.z + (size_t)a->trans.k * NJ3, a->trans.gap - a->trans.k, a->rate,
                hist_pos(a, 0), hist_pos(a, 1), job->x2, job->x2 + NJ3);
    if (m > (uint64_t)job->gap) a->clip.pos += (double)(m - (uint64_t)job->gap) * a->clip.step;
    enter(a, PNB_SPLICE_TRANSITION_IN);
    a->stall.held = 0;
    const pnb_library_segment *s = seg_of(&a->clip);
    pnb_splice_event *e = log_add(sp, job->avatar, s->name, job->trigger);
    e->phase_s = (a->clip.pos - s->start) / clip_of(&a->clip)->motion.rate;
    e->connector_ms = job->connector_ms;
    e->gap = job->gap;
    e->ref_jump = ref_jump(a);
    e->frame = a->frames;
    a->ev.slot = sp->nlog - 1;
    a->ev.out_pending = 0;
    return 0;
}

int pnb_splice_busy(const pnb_splicer *sp) { return sp->busy; }

pnb_splice_job *pnb_splice_take_job(pnb_splicer *sp)
{
    if (!sp->job_new) return NULL;
    assert(sp->busy);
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
    if (segment) *segment = a->clip.seg;
    if (frames) *frames = a->frames;
    return a->state;
}

const pnb_splice_event *pnb_splice_events(const pnb_splicer *sp, int *n)
{
    *n = sp->nlog;
    return sp->log;
}

void pnb_splice_set_library(pnb_splicer *sp, const pnb_library *lib) { sp->lib = lib; }

int pnb_splice_uses_library(const pnb_splicer *sp, const pnb_library *lib)
{
    for (int i = 0; i < PNB_SPLICE_MAX_AVATARS; i++) {
        const avatar *a = &sp->av[i];
        if ((a->clip.seg >= 0 && a->clip.lib == lib) ||
            (a->cue.clip.seg >= 0 && a->cue.clip.lib == lib))
            return 1;
    }
    return 0;
}

const char *pnb_splice_segment_name(const pnb_splicer *sp, int id)
{
    if (id < 0 || id >= PNB_SPLICE_MAX_AVATARS || sp->av[id].clip.seg < 0) return NULL;
    return seg_of(&sp->av[id].clip)->name;
}
