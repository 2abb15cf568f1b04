/* `pnbridge eval`: the connector against the standard transition
 * baselines, on windows cut from BVH clips (model/cmd_eval.c drives it).
 *
 * Protocol.
 *  - Clips: BVH -> forward kinematics -> joint map (21 model joints, cm,
 *    Y up; nn_clip_read) -> Catmull-Rom resampling to the eval rate
 *    (30 fps).  Clips are sorted by path; nn_data_is_val picks the
 *    validation split (sorted index % 5 == 4), the rest is "training".
 *  - Windows: ctx + gap + ctx frames, starts 0, ctx + gap, 2 (ctx + gap),
 *    ... of every evaluated clip (back to back: the second context of one
 *    window is the first context of the next; nn_eval_opts.stride sets
 *    another step, for more windows of little data); a window that does not fit
 *    is dropped, and so is one that touches a glitch of the recording
 *    (NN_EVAL_GLITCH_CMS, below).  Each window is re-centred on its last
 *    context frame (frame ctx - 1): hip x, z -> 0 and the heading
 *    (pnb_heading, from hips and shoulders) facing +Z (pnb_reroot).
 *  - Methods fill the gap frames [ctx, ctx + gap) from both contexts
 *    (nn_fill_*, below; the connector through nn_runtime_connect, whose
 *    root is pinned to the first frame after the gap, model/infer.h).
 *  - Metrics, per window then averaged over the windows of one gap (every
 *    window of a gap has the same length, so the frame means are equal):
 *    see nn_eval_metrics.
 *  - L2P statistics: per dimension (63) mean and std of the re-centred
 *    positions of every frame of windows of ctx + max gap + ctx frames
 *    cut the same way from the training clips (the non-val split), as the
 *    LaFAN1 benchmark does with its training windows; std floored at 1e-3.
 */
#ifndef PNB_MODEL_EVAL_H
#define PNB_MODEL_EVAL_H

#include <stdio.h>

#include "model/infer.h"
#include "src/base/common.h"
#include "src/bvh/jointmap.h"

#define NN_EVAL_D (PNB_MODEL_NJOINTS * 3)
#define NN_EVAL_MAX_GAPS 8
#define NN_EVAL_SAMPLES 3 /* sample windows kept per gap for the plots */

/* Methods, in table order; NN_EVAL_TRUTH is the recorded gap itself. */
enum {
    NN_EVAL_ZEROVEL = 0, NN_EVAL_LINEAR, NN_EVAL_HERMITE, NN_EVAL_INERTIAL, NN_EVAL_DEADBLEND,
    NN_EVAL_CONNECTOR, NN_EVAL_TRUTH, NN_EVAL_NMETHODS
};

/* Short name of method m ("zero-velocity", ...); static storage. */
const char *nn_eval_method_name(int m);

/* ---- baselines: win (2 ctx + gap, D) frame-major, z (gap, D) out -------- */
/* All caller owned; ctx >= 2 and gap >= 1.  Gap frame i sits at
 * s = (i + 1) / (gap + 1) between x1's last frame (win[ctx - 1]) and x2's
 * first (win[ctx + gap]).  The velocities v1 = win[ctx-1] - win[ctx-2] and
 * v2 = win[ctx+gap+1] - win[ctx+gap] are per frame. */

/* Holds x1's last frame over the whole gap. */
void nn_fill_zero_velocity(const float *win, int ctx, int gap, int D, float *z);
/* p0 + s (p1 - p0). */
void nn_fill_linear(const float *win, int ctx, int gap, int D, float *z);
/* nn_hermite_gap (model/window.h) on the positions. */
void nn_fill_hermite(const float *win, int ctx, int gap, int D, float *z);
/* Inertialization with a critically damped spring (the default): the
 * target is x2 extrapolated backwards at v2,
 * dst(k) = p1 - (gap + 1 - k) v2 at step k = 1..gap after x1's last frame;
 * the offset o = p0 - dst(0) and its rate v1 - v2 decay by a critically
 * damped spring of half-life halflife_frames (> 0):
 * off(k) = exp(-y k) (o + (ov + y o) k), y = 2 ln 2 / halflife_frames, and
 * z = dst + off.  With a half-life short against the gap the offset is
 * gone before x2; with a long one a residue remains at the join (it shows
 * in the join metric). */
void nn_fill_inertialize(const float *win, int ctx, int gap, int D, double halflife_frames,
                         float *z);
/* Inertialization with Bollo's quintic: the same target dst(k) and
 * offset o, rate ov, per dimension; the offset follows the quintic x(k)
 * with x(0) = o, x'(0) = ov, x''(0) = a0 and x = x' = x'' = 0 at step
 * T = blend_frames (<= 0: gap + 1, so the offset is gone exactly at x2's
 * first frame), and 0 after T; z = dst + x.  With o made positive (the
 * sign put back at the end), T is cut to -5 o / ov when the offset closes
 * so fast that it would overshoot, and a0 = max(0, (-8 ov T - 20 o) /
 * T^2), which also zeroes the jerk at T.  A step from p0 to p1 at rest
 * gives z(k) = p0 + (p1 - p0) S5(k / T), the smootherstep S5(u) = 10 u^3
 * - 15 u^4 + 6 u^5. */
void nn_fill_inertialize_quintic(const float *win, int ctx, int gap, int D, double blend_frames,
                                 float *z);
/* Dead blending: the source extrapolated at its last velocity,
 * src(k) = p0 + k v1, cross-faded into the backward-extrapolated target
 * dst(k) above with w = smoothstep(s) = 3 s^2 - 2 s^3. */
void nn_fill_dead_blend(const float *win, int ctx, int gap, int D, float *z);

/* ---- metrics ------------------------------------------------------------ */

typedef struct nn_eval_params {
    double rate;              /* fps of the windows (30) */
    double contact_height_cm; /* foot joint height above the clip's floor (its
                                 lowest foot-joint height) for contact: 5 */
    double contact_speed_cms; /* true foot speed below this for contact: 30 */
    int feet[2];              /* model joints of the feet (the map's) */
} nn_eval_params;

/* Metrics of one window (or their means over windows). */
typedef struct nn_eval_metrics {
    double mpjpe_cm;  /* mean over gap frames and joints of |pred - truth| */
    double l2p;       /* mean over gap frames of the L2 norm over the 63 dims of
                         (pred - truth) / std, the L2P statistics */
    double skate_cm;  /* horizontal travel of both predicted feet over the
                         steps into gap frames and into x2's first frame
                         (gap + 1 steps), summed over the steps at which
                         the TRUE foot is in contact (height and speed
                         below the thresholds) */
    double jerk;      /* mean over joints and samples of |third difference|
                         * rate^3, m/s^3, over frames ctx-2 .. ctx+gap+1 */
    double join_cm;   /* mean over joints and both joins of |velocity jump|
                         (cm/frame) minus the truth's; jump at the start
                         (p[c] - p[c-1]) - (p[c-1] - p[c-2]), c = ctx, and at
                         the end (p[e] - p[e-1]) - (p[e+1] - p[e]), e = ctx+gap */
    double bone_cm;   /* mean over the 20 bones of max - min of the bone
                         length over the gap frames */
    double root_cm;   /* mean over gap frames of |pred hip - truth hip|: the
                         root's share of the error */
    double pose_cm;   /* mean over gap frames and joints of |(pred_j - pred
                         hip) - (truth_j - truth hip)|: the MPJPE once each
                         predicted frame is moved onto the true hip, the
                         body's share (mpjpe_cm <= root_cm + pose_cm) */
} nn_eval_metrics;

/* Metrics of pred against truth, both full windows (2 ctx + gap, 63) cm;
 * l2p_std (63) the L2P standard deviations (the means cancel in the
 * difference); floor_y the clip's floor height (cm). */
void nn_eval_window(const float *truth, const float *pred, int ctx, int gap,
                    const float *l2p_std, double floor_y, const nn_eval_params *p,
                    nn_eval_metrics *out);

/* ---- the whole evaluation ----------------------------------------------- */

/* One clip at the eval rate. */
typedef struct nn_eval_clip {
    float *pos;    /* (T, 63) cm, owned */
    int T;
    int val;       /* 1: validation split */
    double floor_y; /* lowest foot-joint height of the clip, cm */
    unsigned char *glitch; /* (T) 1 where the recording jumps (NN_EVAL_GLITCH_CMS),
                              owned; windows over such frames are skipped */
    int n_glitch;  /* frames marked */
} nn_eval_clip;

/* A joint faster than this between two recorded frames is a glitch of the
 * recording, not motion: 15 m/s, half the speed of the single-frame jumps
 * the CMU conversions carry (30 to 70 cm between 60 fps frames,
 * ../shared/data/cmu/README.md) and above a fist's.  Both frames of such
 * a step and the eval frames within two recorded frames of them are
 * marked, and nn_eval_run skips every window that touches one. */
#define NN_EVAL_GLITCH_CMS 1500.0

/* Inertialization decays, nn_eval_opts.inertial. */
enum { NN_EVAL_SPRING = 0, NN_EVAL_QUINTIC };

struct nn_gate_samples;

typedef struct nn_eval_opts {
    int context;                   /* frames each side: 10 */
    int stride;                    /* frames between window starts; 0 (the
                                      default): context + gap, back to back */
    int n_gaps, gaps[NN_EVAL_MAX_GAPS]; /* 5, 15, 30 */
    int all;                       /* 1: evaluate every clip, 0: val only */
    int inertial;                  /* NN_EVAL_SPRING (the default) or NN_EVAL_QUINTIC */
    double halflife_ms;            /* the spring's half-life: 100 */
    double blend_ms;               /* the quintic's blend time; 0 (the default):
                                      the whole gap, to x2's first frame */
    nn_eval_params p;
    /* A diagnostic for fitting the gate (model/gate.h): when set, one CSV
     * row per connector window (nn_eval_gate_dump_header), tagged
     * gate_tag.  Run with the gate off, so the connector's fill is the
     * network's whole. */
    FILE *gate_dump;
    const char *gate_tag;
    /* When set, the gate's signals of every connector window of a non-val
     * clip are appended here (nn_eval_gate_calibrate). */
    struct nn_gate_samples *gate_samples;
} nn_eval_opts;

/* The gate's signals of many windows, grown by nn_eval_run; free with
 * nn_gate_samples_free. */
typedef struct nn_gate_samples {
    double *novelty, *turn, *fast; /* (n) each, owned */
    int n, cap;
} nn_gate_samples;
void nn_gate_samples_free(nn_gate_samples *s);

/* The gaps, in frames at the eval rate with context 10, at which
 * nn_eval_gate_calibrate measures: those the NN_GATE_* bounds came from. */
#define NN_GATE_CAL_GAPS {5, 10, 15, 20, 30}
#define NN_GATE_CAL_NGAPS 5

/* Measures the gate's bounds of the model at pnm_path (nn_gate_bounds_measure)
 * on the training split (every clip but nn_data_is_val's) of each source
 * (n_src), with the gate off, at the gaps NN_GATE_CAL_GAPS that fit the
 * model (at least one must), context 10.  Logs one line per source to
 * stderr when verbose.  Returns 0 or -1 with one line. */
typedef struct nn_gate_cal_source {
    const char *const *paths; /* files or directories (nn_data_list), n_paths */
    int n_paths;
    const char *map;          /* a map name or .json path (pnb_jointmap_find) */
} nn_gate_cal_source;
int nn_eval_gate_calibrate(const char *pnm_path, const nn_gate_cal_source *src, int n_src,
                           int verbose, nn_gate_bounds *out, pnb_err *err);

/* The training skeleton (model/retarget.h) of the same clips as
 * nn_eval_gate_calibrate (the training split of each source): each clip's
 * proportions are those of its median pose, bone by bone, over every
 * tenth frame; *out their median over the clips, and learnt (when not
 * NULL) each source's own median over its clips, in source order.  Then
 * nn_eval_gate_calibrate's bounds into *bounds, the runtime as it runs by
 * default (the retarget off).  Returns 0 or -1 with one line. */
int nn_eval_calibrate(const char *pnm_path, const nn_gate_cal_source *src, int n_src,
                      int verbose, nn_skeleton *out, nn_skeleton_set *learnt,
                      nn_gate_bounds *bounds, pnb_err *err);

/* The gate dump's CSV header line (with its newline). */
const char *nn_eval_gate_dump_header(void);

/* Defaults above, feet the model's RightFoot and LeftFoot. */
nn_eval_opts nn_eval_defaults(void);

/* A sample window for the trajectory plots: truth and the methods. */
typedef struct nn_eval_sample {
    int clip, start;                 /* clip index, first frame */
    float *win[NN_EVAL_NMETHODS];    /* (2 ctx + gap, 63) each, owned */
} nn_eval_sample;

typedef struct nn_eval_result {
    nn_eval_opts o;
    int has_connector;
    double smooth_weight[NN_EVAL_MAX_GAPS]; /* per gap: the runtime's jerk
                                        smoothing weight (nn_runtime_smoothing
                                        at that model gap), 0 without one */
    int mirror;                      /* nn_runtime_mirror, 0 without one */
    int reverse;                     /* nn_runtime_reverse, 0 without one */
    int bone_fit;                    /* nn_runtime_bone_fit, 0 without one */
    int gate;                        /* nn_runtime_gate, 0 without one */
    int contact;                     /* nn_runtime_contact, 0 without one */
    int retarget;                    /* nn_runtime_retarget, 0 without one */
    int members;                     /* nn_runtime_members, 0 without one */
    int n_clips, n_eval_clips, n_train_clips;
    long stats_frames;               /* frames behind the L2P statistics */
    float l2p_mean[NN_EVAL_D], l2p_std[NN_EVAL_D];
    int windows[NN_EVAL_MAX_GAPS];
    int skipped[NN_EVAL_MAX_GAPS];   /* windows left out over a glitch */
    nn_eval_metrics m[NN_EVAL_MAX_GAPS][NN_EVAL_NMETHODS];
    int n_samples[NN_EVAL_MAX_GAPS];
    nn_eval_sample sample[NN_EVAL_MAX_GAPS][NN_EVAL_SAMPLES];
    double seconds;                  /* wall time of nn_eval_run */
} nn_eval_result;

/* Reads the sorted files (n) through the pipeline with the unbound map to
 * *clips (*n_clips), owned by the caller: free with nn_eval_clips_free.
 * One clip a file; with pieces, a source of fewer than NN_SPLIT_MOD files
 * gives one clip a piece instead (nn_data_pieces, model/dataset.h: the
 * pieces train cuts), each marked val as train splits them. */
int nn_eval_load_clips(const char *const *files, int n, const pnb_jointmap *map, double rate,
                       int pieces, nn_eval_clip **clips, int *n_clips, pnb_err *err);
void nn_eval_clips_free(nn_eval_clip *clips, int n);

/* Runs the protocol on clips (n) with the runtime rt (NULL: no connector
 * row).  The L2P statistics come from the non-val clips (from every clip
 * when none is non-val).  Fills *res; free its samples with
 * nn_eval_result_free.  -1 when a gap gets no window or the connector
 * fails. */
int nn_eval_run(nn_runtime *rt, const nn_eval_clip *clips, int n, const nn_eval_opts *o,
                nn_eval_result *res, pnb_err *err);
void nn_eval_result_free(nn_eval_result *res);

#endif
