/* The connector's gate (model/infer.h, step 4c): how much of the
 * network's fill to keep over the classic one it starts from, decided per
 * connect from what is known at run time.
 *
 * The runtime has two fills of a gap at the model rate: N, the network's
 * (all members and views averaged, bone-fitted and smoothed, steps 3-4b),
 * and H, the cubic Hermite fill of the joint positions between X1 and X2
 * (nn_hermite_gap, model/window.h), the best classic fill on motion the
 * network never saw (model/README.md).  The gate writes
 *
 *   hip      H_hip + g_root (N_hip - H_hip)
 *   joint j  hip + (H_j - H_hip) + g_pose ((N_j - N_hip) - (H_j - H_hip))
 *
 * so g_root = g_pose = 1 is the network's fill, 0 the Hermite fill, and the root and the body relative to it are gated apart (the root
 * is where the network fails first on a new performer).
 *
 * The signals (nn_gate_info), all in units that do not depend on the
 * performer's size or the stream rate:
 *  - novelty: the autoencoder's reconstruction error (mean squared, in
 *    standardised feature units) of X1 and X2, with the model's own filter
 *    bank (Kato's filters, ae.w0): motion or a skeleton unlike the
 *    training data reconstructs badly;
 *  - spread: how far the member and view fills disagree (the standard
 *    deviation over the fills, leg lengths), for the hip and for the
 *    joints relative to it;
 *  - residual: how far N departs from H (mean distance, leg lengths), for
 *    the hip and for the joints relative to it;
 *  - motion: how fast the contexts move (leg lengths per second): the
 *    hip's mean speed, and the mean speed relative to the hip of the
 *    joint that moves most (a wave moves one hand, and is not still);
 *  - turn: the contexts' mean yaw rate, |heading change| (radians per
 *    second): the autoencoder's ReLU filters reconstruct a motion scaled up
 *    nearly as well as the motion itself, so a spin faster than anything
 *    learnt shows here and in the motion, not in the novelty;
 *  - skeleton: how far this performer's proportions (the context's bone
 *    lengths over its leg length) lie from the nearest skeleton the model
 *    learnt from (nn_skeleton_distance, model/retarget.h), -1 when the
 *    model's sidecar names none or the retarget is on.
 * The rule that turns them into g_root and g_pose is nn_gate_decide. */
#ifndef PNB_MODEL_GATE_H
#define PNB_MODEL_GATE_H

#include <stddef.h>

#include "src/base/common.h"

typedef struct nn_gate_info {
    double novelty;                /* AE reconstruction error of X1 and X2 */
    double spread_root, spread_pose; /* leg lengths */
    double resid_root, resid_pose;   /* leg lengths */
    double motion_root, motion_pose; /* leg lengths per second */
    double turn;                   /* radians per second */
    double skeleton;               /* leg lengths; -1: not measured */
    double g_root, g_pose;         /* the shares of the residual kept */
} nn_gate_info;

/* Floats of scratch nn_gate_novelty needs for m filters of width K over
 * contexts of ctx frames. */
size_t nn_gate_novelty_floats(int m, int K, int ctx);

/* The autoencoder's mean squared reconstruction error of the two
 * standardised contexts s1 and s2 (ctx, 64) each, frame-major: encoder
 * ReLU(X * w0 + b0), tied decoder (H - b0) *^T w0 (model/autoencoder.h),
 * w0 (m, 64, K) and b0 (m).  work: nn_gate_novelty_floats floats.  No
 * allocation. */
double nn_gate_novelty(const float *w0, const float *b0, int m, int K, const float *s1,
                       const float *s2, int ctx, float *work);

/* Adds one fill (nz, 63) to the spread sums acc1 and acc2 (nz, 63) each,
 * in hip-relative coordinates (the hip as it is, every other joint minus
 * the hip).  Zero both before the first fill. */
void nn_gate_spread_add(float *acc1, float *acc2, const float *fill, int nz);

/* The spread of n fills summed by nn_gate_spread_add, in leg lengths:
 * the root's, sqrt of the hip's variance (summed over x, y, z) averaged
 * over the frames, and the pose's, the same per joint averaged over the
 * 20 joints below the hip. */
void nn_gate_spread(const float *acc1, const float *acc2, int n, int nz, double leg,
                    double *root, double *pose);

/* Mean distance of N from H (nz, 63) each, leg lengths: the hip's, and
 * that of the hip-relative joints. */
void nn_gate_residual(const float *N, const float *H, int nz, double leg, double *root,
                      double *pose);

/* Mean speed over both contexts P1 and P2 (ctx, 63) at rate fps, leg
 * lengths per second: the hip's, and the largest of the hip-relative
 * joints'. */
void nn_gate_motion(const float *P1, const float *P2, int ctx, double rate, double leg,
                    double *root, double *pose);

/* The contexts' mean |yaw rate| in radians per second, from the raw
 * features f1 and f2 (ctx, 64) each (channel 3, radians per model frame
 * at rate fps). */
double nn_gate_turn(const float *f1, const float *f2, int ctx, double rate);

/* The bounds of the rule (nn_gate_decide): each signal's pair, lo where
 * the network's share starts to fall and hi where it is gone.  They
 * belong to a model (its filters, feature statistics and training data):
 * `pnbridge train` measures them on its training windows and the sidecar
 * keeps them ("gate", model/checkpoint.h); `pnbridge eval --gate-calibrate`
 * measures them for an existing model. */
typedef struct nn_gate_bounds {
    double novelty_lo, novelty_hi; /* AE reconstruction error, > 0 */
    double turn_lo, turn_hi;       /* radians per second */
    double fast_lo, fast_hi;       /* motion_pose, leg lengths per second */
    double still_lo, still_hi;     /* motion_pose, leg lengths per second */
    int windows;                   /* training windows measured; 0: not measured */
} nn_gate_bounds;

/* The rule, fixed before the acceptance tables were run and fitted on
 * data that is in none of them (model/README.md, "The gate"): the
 * Bandai-Namco 1 training clips, which the shipped model learnt from, and
 * the synthetic Naginata-Do kata of `pnbridge synth` with seeds 2, 3 and
 * 4 on the PN skeleton, which it never saw.  With S(x; lo, hi) the
 * smoothstep from 0 at or below lo to 1 at or above hi and b the bounds:
 *
 *   known  = (1 - S(log novelty; log b.novelty_lo, log b.novelty_hi))
 *            (1 - S(turn; b.turn_lo, b.turn_hi))
 *            (1 - S(motion_pose; b.fast_lo, b.fast_hi))
 *   moving = S(motion_pose; b.still_lo, b.still_hi)
 *   g_pose = known moving,  g_root = g_pose^2
 *
 * and, when the skeleton signal is measured (a model that names its
 * training sources' skeletons),
 *
 *   known *= 1 - S(skeleton; NN_GATE_SKELETON_LO, NN_GATE_SKELETON_HI)
 *
 * The novelty alone cannot tell a skeleton the model learnt from one it
 * did not once it learnt from two: with the CMU rig among its sources its
 * bounds take in the novelty of the PN takes (4.1 to 8.4 both, with the
 * shipped filters), where such a model is 1.2 to 1.9 times Hermite
 * (model/README.md, "Leave one source out").  The proportions tell them
 * apart at once: 0.20 to 0.30 leg lengths between the sources of
 * ../shared/data, under 0.005 within each rig, 0.06 between the two PN
 * performers; the pair is fixed at 0.05 and 0.10 from those, not tuned.
 *
 * Each upper pair is the 99th percentile and the maximum of that signal
 * over the model's training windows (nn_gate_bounds_measure): the network
 * is kept whole where 99 % of what it learnt from lies, and dropped beyond
 * anything it learnt from.  Novelty alone misses a spin: ReLU filters
 * reconstruct a faster copy of a motion about as well as the motion, so
 * the yaw rate and the joints' speed are bounded too.  A window is still
 * when no joint moves faster than 0.05 leg lengths a second (4 cm/s for a
 * leg of 80 cm) and moving from 0.25 (20 cm/s): on the shipped model's
 * training windows the stillest 2 % to 11 %, where Hermite is already
 * within 0.15 cm and the network no better, while off its data the
 * network's fill of a still performer moves (the kata's stillest quarter
 * at gap 15: 0.02 cm for Hermite, 0.8 for the network); these two are
 * fixed, not measured.  The root's share falls faster than the pose's:
 * the root is where the network fails first on a performer it never saw
 * (issue 18: on the PN takes 0.78 cm against Hermite's 0.29, the pose
 * 0.42 against 0.28).  The spread over members and views is measured but
 * not used: on the training clips it grows with how hard the window is,
 * for both fills alike, not with where the network loses.
 *
 * The NN_GATE_* constants are the shipped model's bounds
 * (`pnbridge eval --gate-dump` on its 140 training clips at gaps 5, 10,
 * 15, 20 and 30: 4,915 windows), the fallback for a model whose sidecar
 * has none (nn_gate_bounds_default). */
#define NN_GATE_NOVELTY_LO 0.65
#define NN_GATE_NOVELTY_HI 2.67
#define NN_GATE_TURN_LO 3.98
#define NN_GATE_TURN_HI 7.25
#define NN_GATE_FAST_LO 4.31
#define NN_GATE_FAST_HI 6.62
#define NN_GATE_STILL_LO 0.05
#define NN_GATE_STILL_HI 0.25
#define NN_GATE_SKELETON_LO 0.05
#define NN_GATE_SKELETON_HI 0.10

/* The NN_GATE_* bounds, windows 0. */
nn_gate_bounds nn_gate_bounds_default(void);

/* Why b cannot be used, or NULL when it can: every value finite, the
 * novelty's above 0, every lo below its hi. */
const char *nn_gate_bounds_check(const nn_gate_bounds *b);

/* Measures the upper three pairs from n windows' signals, novelty[i],
 * turn[i] and fast[i] (motion_pose), each array sorted in place: lo the
 * 99th percentile (the order statistic at rank floor(0.99 (n - 1)),
 * counting from 0), hi the maximum; still_lo and still_hi stay as
 * NN_GATE_STILL_*.  Returns 0, or -1 with err set when n < 2 or a signal
 * is not finite or the bounds fail nn_gate_bounds_check. */
int nn_gate_bounds_measure(double *novelty, double *turn, double *fast, int n,
                           nn_gate_bounds *out, pnb_err *err);

/* Sets info's shares from its signals by the rule above with bounds b. */
void nn_gate_decide(nn_gate_info *info, const nn_gate_bounds *b);

/* Writes the gated fill into N (nz, 63) in place, from N and H (formula
 * at the top); with both shares 0, H itself is copied. */
void nn_gate_blend(float *N, const float *H, int nz, double g_root, double g_pose);

#endif
