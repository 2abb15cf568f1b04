/* The kata detector: recognises, in the live stream, the opening of one of
 * the armed kata segments, and reports the phase of the segment that the
 * current live frame corresponds to, so that the splicer can take over
 * with the library clip at that phase (DESIGN §6, "Triggers").
 *
 * Input.  Model positions, one frame of (21, 3) floats per push: global cm,
 * +Y up, joints in pnb_model_joint order, as pnb_jointmap_apply gives them
 * (src/jointmap.h).  Segments are armed with the same representation.
 *
 * Representation.  The stream is box-averaged down to the comparison rate
 * (about opts.compare_rate, 30 Hz by default: every `step` stream frames,
 * step = round(rate / compare_rate) >= 1, make one comparison frame, a
 * "tick").  Each tick is described by 64 numbers that do not depend on
 * where the performer stands or which way they face, nor on their size:
 * the 20 joints relative to the hip in the hip-heading frame (pnb_heading)
 * in leg lengths, the hip velocity in that frame in leg lengths per second
 * and the yaw rate in radians per second, the last two weighted (detect.c
 * gives the weights and why).  The distance of two ticks is the squared
 * Euclidean distance of those vectors, scaled so that a pure pose
 * difference reads as the mean squared joint distance in leg lengths².
 *
 * Matching.  Each armed segment keeps its opening: the first opening_s
 * seconds (M = round(opening_s * rate / step) + 1 ticks; the first 0.1 s
 * of it compare poses only, since velocities need 0.1 s of past).  At every
 * tick and for every segment, a dynamic time warping of the recent live
 * ticks against the opening is solved with the end pinned (the current tick
 * matches the opening's last tick), the start free within the speed band
 * (the live window lasts between 1 / (1 + band) and 1 / (1 - band) times
 * the opening), and a Sakoe-Chiba style band around that cone.  Symmetric
 * steps (diagonal weight 2), normalised by the path's live plus template
 * length, make costs of different window lengths comparable.  The cost
 * reported is the square root of that normalised distance: an RMS joint
 * distance in leg lengths (0.1 is about 8 cm).
 *
 * Triggering, per segment.  When the cost drops below threshold the
 * segment becomes a candidate; it fires at the first tick where the cost
 * stops falling.  After firing it re-arms only once the cost has risen
 * above release (hysteresis: one trigger per performance), and it never
 * fires twice within refractory_s.  When several segments are due at the
 * same tick the lowest cost fires and the others are dropped until they
 * re-arm (one performance is one kata).
 *
 * Phase.  The cost's minimum can come a little before or after the live
 * frame that truly ends the opening (where the motion is slow, a few ticks
 * of warp cost little).  So at a trigger the same end-pinned DTW is solved
 * for the segment's first j ticks, j within 0.2 s of the opening's end
 * (past it when the segment is that long), and the j of lowest cost,
 * refined by a parabola, gives the phase and the speed.
 *
 * Memory and threads: pnb_detect_create allocates everything; arm, push,
 * disarm and reset never allocate.  Not thread-safe: one thread owns a
 * detector.  No I/O, no libuv.
 */
#ifndef PNB_DETECT_H
#define PNB_DETECT_H

#include "src/base/common.h"

#define PNB_DETECT_NAME_MAX 64    /* segment names, including the NUL */
#define PNB_DETECT_MAX_SEGMENTS 1024

typedef struct pnb_detect_opts {
    double rate;          /* stream rate, fps (the live stream's) */
    double compare_rate;  /* comparison rate, Hz (default 30); the stream is
                             box-averaged by round(rate / compare_rate) frames */
    double opening_s;     /* length of each segment's opening to match, s
                             (default 0.5) */
    double band;          /* speed tolerance: the performer may be up to this
                             fraction faster or slower (default 0.25: +-25 %),
                             also the DTW band's relative width; [0, 0.8] */
    double threshold;     /* a segment becomes a candidate when its cost (RMS
                             leg lengths) drops below this */
    double release;       /* hysteresis: re-arm only after the cost rises
                             above this (>= threshold) */
    double refractory_s;  /* no second trigger of the same segment within
                             this many seconds */
} pnb_detect_opts;

/* One trigger. */
typedef struct pnb_detect_hit {
    int id;                        /* segment id from pnb_detect_arm */
    char name[PNB_DETECT_NAME_MAX];
    double phase;   /* frames into the segment, at the stream rate, that the
                       current live frame corresponds to (about the opening's
                       length plus the detection delay times the speed) */
    double speed;   /* performer's speed relative to the segment's:
                       1.15 = 15 % faster */
    double cost;    /* normalised cost at the match, RMS leg lengths */
    long long frame;  /* index of the live frame that fired, counted from
                         pnb_detect_create (0 = the first frame pushed) */
} pnb_detect_hit;

typedef struct pnb_detector pnb_detector;

/* Fills o with the defaults for a stream at rate fps (compare_rate 30,
 * opening 0.5 s, band 0.25, threshold and release as measured by
 * tests/test_detect_shared.c, refractory 2 s). */
void pnb_detect_opts_default(pnb_detect_opts *o, double rate);

/* A detector for up to max_segments armed segments (1 ..
 * PNB_DETECT_MAX_SEGMENTS), with its options copied.  NULL with err set
 * for bad options.  The caller frees it with pnb_detect_free. */
pnb_detector *pnb_detect_create(const pnb_detect_opts *o, int max_segments, pnb_err *err);

/* Frees d and everything it owns; NULL is a no-op. */
void pnb_detect_free(pnb_detector *d);

/* Arms a segment: pos (T, 63) its frames at seg_rate fps, caller owned and
 * only read during the call; resampled (Catmull-Rom) to the stream rate
 * inside.  Its opening is its first opening_s seconds from where it starts
 * to move (a still start, such as a stance, is left out when enough is
 * left after it; the reported phase still counts from frame 0), so T must cover
 * pnb_detect_min_seconds(d); 0.2 s more let the phase be found past the
 * opening's end.  name (1..63 bytes) is copied.  Costs O(opening) and
 * never allocates.  Returns the
 * segment's id (0, 1, ... in arming order), or -1 with err set for bad
 * arguments, a non-finite value, degenerate legs or a full detector. */
int pnb_detect_arm(pnb_detector *d, const char *name, const float *pos, int T, double seg_rate,
                   pnb_err *err);

/* Forgets every armed segment; ids start again at 0.  The live history is
 * kept. */
void pnb_detect_disarm_all(pnb_detector *d);

/* One live frame pos63 (21 * 3 floats, cm), only read during the call.
 * Returns 1 when a segment fires, filling hit (caller owned); 0 otherwise,
 * hit untouched.  A frame with a non-finite value is skipped (returns 0,
 * counts as a frame). */
int pnb_detect_push(pnb_detector *d, const float *pos63, pnb_detect_hit *hit);

/* Forgets the live history (after a splice or a reconnect): the window,
 * the performer's leg length, candidates and hysteresis.  The refractory
 * clock keeps running, so a segment that just fired stays quiet. */
void pnb_detect_reset(pnb_detector *d);

/* Number of armed segments. */
int pnb_detect_count(const pnb_detector *d);

/* The latest cost of segment id (RMS leg lengths), or INFINITY while the
 * live window is not yet full or id is not armed.  For tuning and logs. */
double pnb_detect_cost(const pnb_detector *d, int id);

/* The segment frame, at the stream rate, that ends the opening: tick
 * M - 1 averages the frames up to it.  The opening spans segment frames
 * [0, this]; a trigger at zero latency reports about this phase. */
double pnb_detect_opening_end(const pnb_detector *d);

/* Seconds of segment that pnb_detect_arm needs at least. */
double pnb_detect_min_seconds(const pnb_detector *d);

#endif
