/* The splice state machine (DESIGN §6), per avatar, with no sockets and no
 * model: the daemon feeds it every live frame and gets back the frame the
 * clients receive; the connector's work is handed out as a job and handed
 * back when done.
 *
 * States: LIVE -> TRANSITION_IN -> CLIP -> TRANSITION_OUT -> LIVE.
 *  - A cue (pnb_splice_cue) for segment S at phase p takes X1, the model
 *    positions of the last n1 output frames (from the splicer's own output
 *    history), and X2, the clip's positions from frame p on, re-rooted so
 *    the clip's hips and heading at p are the performer's at the cue; it
 *    returns a job.  Until the job comes back (pnb_splice_job_done) live
 *    frames keep flowing.  Z[k] is the pose k + 1 frames after the cue, so
 *    when m frames were emitted meanwhile, the transition starts at Z[m].
 *  - TRANSITION_IN: each Z frame goes onto the live skeleton: the pose
 *    blended between the boundary frames (the last output at the cue and
 *    the clip's first) by slerp, then the swing fit to Z (src/pose.h).
 *  - CLIP: the clip's frames, re-rooted, at the live rate (a clip at
 *    another rate is interpolated), until the segment ends.  A clip on the
 *    live skeleton (every model joint found by name) is copied rotation by
 *    rotation, so its frames appear as they are; another skeleton is
 *    fitted from its model positions.  A cue during a clip goes straight
 *    into the new clip.
 *  - With lookahead_ms > 0 the output runs that far behind live (one
 *    frame per input still); a few frames before a clip ends the splicer
 *    issues a job itself (pnb_splice_take_job) whose X2 is the live frames
 *    that will follow, and the return to live is the connector's, ending
 *    exactly on the delayed live stream.  Without it, or when the job is
 *    not back in time or the lookahead is shorter than the context plus
 *    4 frames:
 *  - TRANSITION_OUT: back to live by inertialization: the offset between
 *    the last output and live (per joint rotation and translation), and
 *    its velocity, decay to zero as (x0 + v0 t) times a quintic fade over
 *    blend_ms (longer for a large offset, up to 3 times), so live takes
 *    over with no jump in position or velocity and no added latency.
 *  - Both joins of a transition are made C1 the same way in position
 *    space before the fit (the net's Z need not continue the motion
 *    shown exactly).
 *  - Stalls: pnb_splice_tick makes a frame with no input (the daemon calls
 *    it from a timer at the nominal rate while upstream is silent): a clip
 *    or transition carries on, live holds its last pose; the next live
 *    frame blends back by the same inertialization.
 * Output: one frame per input (or tick), same layout, avatar and count as
 * the input; bone lengths are those of the live skeleton exactly.
 *
 * Threads: everything runs on one thread (the loop) except the job's
 * computation, which may run anywhere; a job's buffers belong to the
 * splicer and must not be touched between the hand-out and job_done.
 * Memory: create allocates everything; frame, tick, cue and job_done do
 * not allocate.
 */
#ifndef PNB_SPLICE_H
#define PNB_SPLICE_H

#include <stdint.h>

#include "src/base/common.h"
#include "src/bvh/jointmap.h"
#include "src/splice/library.h"

typedef enum pnb_splice_state {
    PNB_SPLICE_LIVE = 0,
    PNB_SPLICE_TRANSITION_IN = 1,
    PNB_SPLICE_CLIP = 2,
    PNB_SPLICE_TRANSITION_OUT = 3
} pnb_splice_state;

/* "live", "transition_in", "clip", "transition_out". */
const char *pnb_splice_state_name(pnb_splice_state s);
/* What the clients see: "live", "transition" or "clip". */
const char *pnb_splice_source_name(pnb_splice_state s);

typedef enum pnb_trigger {
    PNB_TRIGGER_CUE = 0,       /* the control channel */
    PNB_TRIGGER_DETECT = 1,    /* an armed segment recognised live */
    PNB_TRIGGER_SCHEDULE = 2,  /* the config's schedule */
    PNB_TRIGGER_RETURN = 3     /* the end of a clip, back to live */
} pnb_trigger;
const char *pnb_trigger_name(pnb_trigger t);

#define PNB_SPLICE_MAX_AVATARS 8
#define PNB_SPLICE_HISTORY 128      /* output frames kept per avatar */
#define PNB_SPLICE_MAX_GAP 512      /* transition frames, any rate */
#define PNB_SPLICE_LOG 20           /* transitions kept for /status */
#define PNB_SPLICE_DEFAULT_GAP_MS 500.0
#define PNB_SPLICE_DEFAULT_BLEND_MS 500.0

typedef struct pnb_splice_opts {
    double gap_ms;     /* transition into a clip (default 500 ms) */
    double blend_ms;   /* inertialization back to live (default 500 ms) */
    double lookahead_ms; /* 0 (default): the output is live; > 0: the output runs this
                            much behind live, and returns to live are made by the
                            connector with the real live frames as X2 (0 .. 2000) */
} pnb_splice_opts;
void pnb_splice_opts_default(pnb_splice_opts *o);

/* The connector's work for one transition.  The daemon computes z from
 * x1 and x2 (nn_runtime_connect) and hands the job back. */
typedef struct pnb_splice_job {
    int avatar;
    int segment;
    pnb_trigger trigger;
    double rate;           /* stream rate, fps */
    const float *x1;       /* (n1, 63) */
    int n1;
    const float *x2;       /* (n2, 63) */
    int n2;
    int gap;               /* frames of z */
    float *z;              /* (gap, 63), filled by the computation */
    /* Filled by the computation: */
    int ok;                /* 1 when z is good */
    char error[256];
    double connector_ms;   /* wall time of the computation */
} pnb_splice_job;

/* One line of the transition log. */
typedef struct pnb_splice_event {
    uint64_t seq;              /* counts from 1 */
    int avatar;
    char segment[64];          /* "" for a return to live */
    pnb_trigger trigger;
    double phase_s;            /* where in the segment the clip took over */
    double connector_ms;       /* 0 for a return */
    int gap;                   /* transition frames (0 for a return: blend) */
    uint64_t frame;            /* output frame count at the start */
    uint64_t t_ns;             /* the splicer's clock at the start (pnb_splice_set_time):
                                  for a cue, when its job came back (Z was ready) */
    uint64_t first_ns;         /* ... at the first frame of the transition */
    double jump_in;            /* velocity jump at the first join, cm/s (largest joint) */
    double jump_out;           /* ... at the second join (transition -> clip) */
    double ref_jump;           /* largest frame-to-frame jump in the live motion
                                  just before, cm/s: the scale to judge by */
} pnb_splice_event;

typedef struct pnb_splicer pnb_splicer;

/* A splicer over lib (borrowed, outlives it) for live skeletons of the
 * built-in PN layouts, mapped by live_map (an unbound PN map: it is bound
 * to each live layout).  Returns NULL with err. */
pnb_splicer *pnb_splice_create(const pnb_library *lib, const pnb_jointmap *live_map,
                               const pnb_splice_opts *opts, pnb_err *err);
void pnb_splice_free(pnb_splicer *sp);

/* One live frame of avatar id (0 .. PNB_SPLICE_MAX_AVATARS-1): values
 * (nvalues: 180, 186, 354 or 360, the Axis layouts) at `rate` fps.
 * Returns the output frame (nvalues floats, inside the splicer, valid
 * until the next call for this avatar) and *state; NULL when the layout
 * cannot be spliced (the caller passes the frame through).  *same is set
 * to 1 when the output equals the input bit for bit (so the raw bytes can
 * be forwarded). */
const float *pnb_splice_frame(pnb_splicer *sp, int id, const float *values, int nvalues,
                              double rate, pnb_splice_state *state, int *same);

/* A frame with no input (upstream silent): see the top.  NULL when the
 * avatar has no output yet. */
const float *pnb_splice_tick(pnb_splicer *sp, int id, pnb_splice_state *state);

/* The avatar's next frame now, ahead of the input it belongs to: the
 * daemon calls it when a transition's Z is ready, so that the transition
 * starts at once instead of at the next input frame.  The next input is
 * then taken in (history, lookahead, detector) without stepping:
 * pnb_splice_frame returns the last output again and pnb_splice_owes was
 * 1 just before, so the caller sends nothing for it.  Frame count and
 * content are those of the on-tick schedule; only the first transition
 * frame goes out early.  NULL when the avatar has no output yet. */
const float *pnb_splice_advance(pnb_splicer *sp, int id, pnb_splice_state *state);
/* 1 when the avatar's next input owes its frame to an advance. */
int pnb_splice_owes(const pnb_splicer *sp, int id);
/* Forgets avatar id (its slot was freed): a job in flight for it is void,
 * and the next frame for id starts over as a first frame. */
void pnb_splice_forget(pnb_splicer *sp, int id);

/* Starts a transition of avatar id into segment seg from phase_frames
 * (frames into the segment at the live rate).  ctx: frames of X1 and X2
 * the connector needs (nn_runtime_context_frames), max_gap its longest gap
 * at the live rate.  Returns the job to compute, or NULL with err (no such
 * segment, no output yet, not enough history, a job in flight). */
pnb_splice_job *pnb_splice_cue(pnb_splicer *sp, int id, int seg, double phase_frames,
                               pnb_trigger trigger, int ctx, int max_gap, pnb_err *err);

/* The job is back (ok or not).  Returns 0 when the transition starts at
 * the next frame, -1 with err when it failed (the avatar stays where it
 * was). */
int pnb_splice_job_done(pnb_splicer *sp, pnb_splice_job *job, pnb_err *err);

/* The time events are stamped with (the caller's clock, ns). */
void pnb_splice_set_time(pnb_splicer *sp, uint64_t now_ns);

/* A job the splicer issued by itself during pnb_splice_frame (with
 * lookahead: the return to live), to be computed and handed back with
 * pnb_splice_job_done like a cue's; NULL when there is none.  Each is
 * handed out once. */
pnb_splice_job *pnb_splice_take_job(pnb_splicer *sp);

/* 1 while a job is out. */
int pnb_splice_busy(const pnb_splicer *sp);

/* The current state, the segment playing (-1 for none), frames emitted. */
pnb_splice_state pnb_splice_state_of(const pnb_splicer *sp, int id, int *segment,
                                     uint64_t *frames);

/* Makes lib the library later cues index (the daemon's reload).  A clip
 * that plays, and a cue whose job is out, keep the library they were cued
 * in to their end: the caller keeps it alive while
 * pnb_splice_uses_library says so, and segment numbers from
 * pnb_splice_state_of index that library, not lib. */
void pnb_splice_set_library(pnb_splicer *sp, const pnb_library *lib);
/* 1 while a clip of lib plays or is cued on some avatar. */
int pnb_splice_uses_library(const pnb_splicer *sp, const pnb_library *lib);
/* The name of the segment the avatar plays, NULL when none. */
const char *pnb_splice_segment_name(const pnb_splicer *sp, int id);

/* Values per frame of the avatar's layout (0 before its first frame). */
int pnb_splice_nvalues(const pnb_splicer *sp, int id);

/* The model positions (63) of the avatar's last live input, for the
 * detector; NULL before the first frame. */
const float *pnb_splice_live_positions(pnb_splicer *sp, int id);

/* Transition frames for the configured gap at this rate, within
 * [1, max_gap]: the daemon adds it to a detected phase, because the clip
 * takes over where the performer will be when the transition ends. */
int pnb_splice_gap_frames(const pnb_splicer *sp, double rate, int max_gap);

/* The transition log, oldest first: up to PNB_SPLICE_LOG events, their
 * count in *n; valid until the next frame. */
const pnb_splice_event *pnb_splice_events(const pnb_splicer *sp, int *n);

#endif
