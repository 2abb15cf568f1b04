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
 *    learnt shows here and in the motion, not in the novelty.
 * The rule that turns them into g_root and g_pose is nn_gate_decide. */
#ifndef PNB_MODEL_GATE_H
#define PNB_MODEL_GATE_H

#include <stddef.h>

typedef struct nn_gate_info {
    double novelty;                /* AE reconstruction error of X1 and X2 */
    double spread_root, spread_pose; /* leg lengths */
    double resid_root, resid_pose;   /* leg lengths */
    double motion_root, motion_pose; /* leg lengths per second */
    double turn;                   /* radians per second */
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

/* The rule, fixed before the acceptance tables were run and fitted on
 * data that is in none of them (model/README.md, "The gate"): the
 * Bandai-Namco 1 training clips, which the shipped model learnt from, and
 * the synthetic Naginata-Do kata of `pnbridge synth` with seeds 2, 3 and
 * 4 on the PN skeleton, which it never saw.  With S(x; lo, hi) the
 * smoothstep from 0 at or below lo to 1 at or above hi:
 *
 *   known  = (1 - S(log novelty; log NOVELTY_LO, log NOVELTY_HI))
 *            (1 - S(turn; TURN_LO, TURN_HI)) (1 - S(motion_pose; FAST_LO, FAST_HI))
 *   moving = S(motion_pose; STILL_LO, STILL_HI)
 *   g_pose = known moving,  g_root = g_pose^2
 *
 * Each upper pair is the 99th percentile and the maximum of that signal
 * over the shipped model's training windows (`pnbridge eval --gate-dump`
 * on the 140 training clips at gaps 5, 10, 15, 20 and 30: 4,915 windows):
 * the network is kept whole where 99 % of what it learnt from lies, and
 * dropped beyond anything it learnt from.  Novelty alone misses a spin:
 * ReLU filters reconstruct a faster copy of a motion about as well as the
 * motion, so the yaw rate and the joints' speed are bounded too.  A
 * window is still when no joint moves faster than 0.05 leg lengths a
 * second (4 cm/s for a leg of 80 cm) and moving from 0.25 (20 cm/s): the
 * stillest 2 % to 11 % of the training windows, where Hermite is
 * already within 0.15 cm and the network no better, while off its data
 * the network's fill of a still performer moves (the kata's stillest
 * quarter at gap 15: 0.02 cm for Hermite, 0.8 for the network).  The root's share falls faster
 * than the pose's: the root is where the network fails first on a
 * performer it never saw (issue 18: on the PN takes 0.78 cm against
 * Hermite's 0.29, the pose 0.42 against 0.28).  The spread over members
 * and views is measured but not used: on the training clips it grows with
 * how hard the window is, for both fills alike, not with where the
 * network loses.  The bounds belong to the shipped model's filters,
 * feature statistics and data; a model trained on other data needs them
 * measured again. */
#define NN_GATE_NOVELTY_LO 0.65
#define NN_GATE_NOVELTY_HI 2.67
#define NN_GATE_TURN_LO 3.98
#define NN_GATE_TURN_HI 7.25
#define NN_GATE_FAST_LO 4.31
#define NN_GATE_FAST_HI 6.62
#define NN_GATE_STILL_LO 0.05
#define NN_GATE_STILL_HI 0.25
void nn_gate_decide(nn_gate_info *info);

/* Writes the gated fill into N (nz, 63) in place, from N and H (formula
 * at the top); with both shares 0, H itself is copied. */
void nn_gate_blend(float *N, const float *H, int nz, double g_root, double g_pose);

#endif
