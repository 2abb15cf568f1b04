/* The inference interface of the live splicer (DESIGN §5.3, issue "Motion
 * model in C"): X1 and X2 go in at the stream rate as positions of the 21
 * model joints, Z comes out at the stream rate as positions.  The
 * resampling to and from the model rate, the features, the
 * standardisation and the root pinning all stay inside.
 *
 * Positions are (frames, 21 * 3) floats, frame-major, global, in cm, +Y
 * up, joints in pnb_model_joint order (src/bvh/jointmap.h), as
 * pnb_jointmap_apply gives them.  Stream frame i is at i / rate seconds.
 *
 * One connect, with r the stream rate, R the model rate (30 fps for the
 * shipped model), ctx its context (10 model frames) and t = 0 the time of
 * x1's last frame:
 *  1. X1: ctx model frames at t = -(ctx - 1 - i) / R, i = 0 .. ctx-1,
 *     sampled from x1 by Catmull-Rom (pnb_resample_at); X2 likewise at
 *     i / R after x2[0].  So x1 needs C = nn_runtime_context_frames(rt, r)
 *     frames, ceil((ctx - 1) * r / R) + 1 (37 at 120 fps, 19 at 60, 10 at
 *     30), and x2 the same; only the last C + 2 of x1 and the first C + 2
 *     of x2 are ever read (the two extra give the cubic its neighbours).
 *  1b. With the retarget on (nn_runtime_set_retarget, off by default),
 *     X1 and X2 as the network sees them get the training skeleton's
 *     proportions at X1's last leg length, each bone's direction and the
 *     hip kept (model/retarget.h); steps 3 to 3c run on those.
 *  2. Model gap nz = round(gap * R / r), raised to the model's min_gap (4)
 *     when shorter.  A gap with nz above max_gap (30, one second) is
 *     refused ("gap too long"); nn_runtime_max_gap gives the longest
 *     accepted gap in stream frames.
 *  3. Features of X1 and of X2 (each on its own, so X2's first velocity
 *     is the one of its second frame: the frame before X2 is unknown),
 *     standardised with the sidecar's mean and std, and where X2's first
 *     hip and heading are relative to X1's last (the root target, which a
 *     model trained with the root hint reads, connector.h),
 *     nn_connector_infer_batch, Z unstandardised.
 *  3b. With mirror averaging (nn_runtime_set_mirror, on by default) the
 *     same for the mirror image of X1 and X2, in the same batch; after
 *     step 4 its gap is mirrored back and the two are averaged.  With
 *     reverse averaging (nn_runtime_set_reverse, on by default for a model
 *     trained with `pnbridge train --reverse`) also for the window played
 *     backwards (X2 reversed before the gap, X1 reversed after it) and,
 *     with mirror averaging, its mirror image: up to four views in one
 *     batch, each gap turned back to the motion's side and time before
 *     the mean.  The two directions of time are cross-faded: at gap frame
 *     k the views forwards weigh 1 - u and those backwards u, u = (k + 1)
 *     / (nz + 1), each counting most next to the context it was integrated
 *     from (model/infer.c, view_weight).
 *  3c. A model with several members (an ensemble, model/checkpoint.h)
 *     runs each on all the views, one batch per member, and the mean of
 *     step 4 is over every member's views alike.
 *  3d. (After step 4's mean, with the retarget on.)  The averaged fill
 *     gets the window's own bone lengths again, bone by bone from the
 *     hip, keeping the directions the network chose.
 *  4. [X1 last, Z, X2 first] integrated back to positions from X1's last
 *     hip and heading, with the root pinned to X2's first hip and heading:
 *     the root's drift is corrected in shares that follow a smoothstep
 *     over the gap (zero at both joins, so no velocity jump there), and
 *     the curve meets X2 exactly.
 *  4b. Every gap pose gets the context's bone lengths back (the mean of
 *     X1's last pose's and X2's first's; pnb_model_fit_bones, src/bvh/jointmap.h,
 *     NN_RUNTIME_BONE_PASSES sweeps, the hip left where it is): the
 *     network predicts each joint on its own, so its bones stretch.  Then
 *     the gap is smoothed against jerk (nn_jerk_smooth, model/window.h):
 *     its positions become the curve nearest the averaged fill whose
 *     third differences, across both joins and inside the gap, are small,
 *     with the weight nn_runtime_set_smoothing sets.  The three context
 *     frames on each side are fixed, so the joins fade into the context's
 *     own motion and the net's frame-to-frame wiggle goes.  The bone
 *     lengths are then fitted once more: the smoothing, a linear filter on
 *     positions, shortens bones that turn fast.
 *  4c. The gate (model/gate.h, nn_runtime_set_gate): the cubic Hermite
 *     fill of the joint positions between X1 and X2 at the model rate,
 *     and the share of the network's fill over it to keep, for the root
 *     and for the body relative to it, from the window's novelty to the
 *     autoencoder, the fills' spread, the residual and the contexts'
 *     motion (nn_gate_decide); the gap becomes the Hermite fill plus
 *     those shares of the residual.
 *  4d. Feet planted at both joins on one spot stay planted through the
 *     gap, the knee placed again by two-bone inverse kinematics
 *     (model/contact.h, nn_runtime_set_contact).
 *  5. The joined curve X1, Z, X2 (2 ctx + nz model frames) is sampled by
 *     Catmull-Rom at the gap's stream times: z[k] is the pose at
 *     (k + 1) / r after x1's last frame, k = 0 .. gap-1.  The model gap
 *     spans (nz + 1) / R seconds and the stream gap (gap + 1) / r; when
 *     rounding or the min_gap clamp makes them differ, the model curve is
 *     stretched to the stream gap (z[k] at model frame (k + 1) (nz + 1) /
 *     (gap + 1) after X1's last), so z always ends on x2[0]'s side and
 *     never overshoots it.  The stretch is at most half a model frame
 *     (17 ms) once nz >= 4, i.e. for gaps of 4 / R seconds or more.
 *
 * Memory: nn_runtime_load allocates the connectors (four windows each, for
 * the mirror and reverse averaging) and every buffer for the model's largest gap;
 * nn_runtime_connect never allocates, for any rate.  Not thread-safe: one runtime per thread.  The OpenBLAS
 * thread count is the caller's (nn_set_threads, model/nn.h).
 */
#ifndef PNB_MODEL_INFER_H
#define PNB_MODEL_INFER_H

#include "model/gate.h"
#include "model/retarget.h"
#include "src/base/common.h"

typedef struct nn_runtime nn_runtime;

/* Loads the model at pnm_path and its sidecar (nn_model_load) into a new
 * runtime *out, with all buffers; free with nn_runtime_free.  Returns 0,
 * or -1 with nn_model_load's one-line message (*out = NULL). */
int nn_runtime_load(nn_runtime **out, const char *pnm_path, pnb_err *err);

/* Frees the runtime and everything it holds; NULL is fine. */
void nn_runtime_free(nn_runtime *rt);

/* Minimum n1 and n2 of nn_runtime_connect at this stream rate (fps), or
 * -1 when rate is not positive and finite. */
int nn_runtime_context_frames(const nn_runtime *rt, double rate);

/* Connectors the model holds: 1, or an ensemble's members (step 3c). */
int nn_runtime_members(const nn_runtime *rt);

/* Longest gap in stream frames nn_runtime_connect accepts at this rate
 * (its model gap is at most max_gap), or -1 for a bad rate. */
int nn_runtime_max_gap(const nn_runtime *rt, double rate);

/* The model gap nz a connect of `gap` stream frames at this rate fills
 * (step 2: round(gap * R / rate), raised to min_gap), or -1 for a bad rate
 * or a gap below 1.  nn_runtime_smoothing takes it. */
int nn_runtime_model_gap(const nn_runtime *rt, int gap, double rate);

/* The model's rate (fps), context, min_gap and max_gap (model frames);
 * any pointer may be NULL. */
void nn_runtime_info(const nn_runtime *rt, double *model_rate, int *context, int *min_gap,
                     int *max_gap);

/* Smoothing of step 4b, at the model rate, so the same at every stream
 * rate: the weight lam of nn_jerk_smooth.  By default it follows the
 * model gap nz: NN_RUNTIME_JERK_WEIGHT_SHORT up to NN_RUNTIME_JERK_KNEE
 * frames, rising linearly to NN_RUNTIME_JERK_WEIGHT_LONG at
 * NN_RUNTIME_JERK_FULL frames and beyond.  Short gaps are filled best
 * with little smoothing; over long ones linear interpolation's jerk is
 * low (21 m/s^3 at a second, against 100 at 5 frames) and the fill's
 * error hardly depends on the weight.  Chosen with `pnbridge eval
 * --smooth` on the Bandai-Namco validation clips (the grid is in
 * model/README.md, "Smoothing"): the weight with the lowest MPJPE at gap 15, and at gap
 * 30 the lightest whose jerk stays below linear's by at least 1.5 m/s^3,
 * with four views and with two. */
#define NN_RUNTIME_JERK_WEIGHT_SHORT 20
#define NN_RUNTIME_JERK_WEIGHT_LONG 300
#define NN_RUNTIME_JERK_KNEE 15
#define NN_RUNTIME_JERK_FULL 30
#define NN_RUNTIME_MAX_JERK_WEIGHT 1e6
/* Sweeps of step 4b's bone-length fit (why eight: model/infer.c). */
#define NN_RUNTIME_BONE_PASSES 8

/* Sets the smoothing weight, 0 (the connector's averaged output as it is)
 * to NN_RUNTIME_MAX_JERK_WEIGHT, or NN_RUNTIME_SMOOTH_AUTO for the default
 * above (what nn_runtime_load sets).  Returns 0, or -1 with a message for
 * a value out of range or not finite (unchanged). */
#define NN_RUNTIME_SMOOTH_AUTO (-1.0)
int nn_runtime_set_smoothing(nn_runtime *rt, double lam, pnb_err *err);

/* The smoothing weight a connect with a model gap of nz frames would use
 * now (the default resolved for that gap, or the weight set). */
double nn_runtime_smoothing(const nn_runtime *rt, int nz);

/* Step 4b's bone-length fit: on (the default after nn_runtime_load) or
 * off (the averaged poses as they are, then the smoothing). */
void nn_runtime_set_bone_fit(nn_runtime *rt, int on);
int nn_runtime_bone_fit(const nn_runtime *rt);

/* Mirror averaging (step 3b): with on (the default after nn_runtime_load)
 * the connector also fills the mirror image of the window (x negated,
 * left and right swapped), in the same batch, and the gap is the mean of
 * the two fills, the second mirrored back; off gives the single fill.
 * The model is trained on mirrored copies too, so both fills are its
 * guesses at the same motion; their mean has the lower error (the figures
 * are in model/README.md), and the output of a mirrored window is the
 * mirror image of the output. */
void nn_runtime_set_mirror(nn_runtime *rt, int on);
int nn_runtime_mirror(const nn_runtime *rt);

/* Reverse averaging: with on, the window played backwards (X2 reversed
 * as the context before the gap, X1 reversed as the one after) is filled
 * too, and its mirror image when mirror averaging is on, all in the same
 * batch; the gaps, turned back, are averaged. */
void nn_runtime_set_reverse(nn_runtime *rt, int on);
int nn_runtime_reverse(const nn_runtime *rt);

/* The gate (step 4c, model/gate.h): with on (the default after
 * nn_runtime_load) each connect keeps the share of the network's fill
 * over the Hermite fill that nn_gate_decide gives from the window's
 * signals; off keeps the network's fill whole (the signals are still
 * measured). */
void nn_runtime_set_gate(nn_runtime *rt, int on);
int nn_runtime_gate(const nn_runtime *rt);
/* The gate's bounds (model/gate.h) into *out: the sidecar's "gate" when
 * it has one (returns 1), else the shipped model's NN_GATE_* (returns 0;
 * nn_runtime_gate_note then says so). */
int nn_runtime_gate_bounds(const nn_runtime *rt, nn_gate_bounds *out);
/* One line for the load messages when the model has no gate bounds of its
 * own and the gate falls back to NN_GATE_*; NULL when it has them.  Owned
 * by rt. */
const char *nn_runtime_gate_note(const nn_runtime *rt);
/* Step 4d, the foot contact (model/contact.h): with on (the default after
 * nn_runtime_load), feet planted at both joins on the same spot stay
 * planted through the gap; off leaves the feet of step 4c. */
void nn_runtime_set_contact(nn_runtime *rt, int on);
/* Steps 1b and 3d, the retarget (model/retarget.h): with on, for a model
 * whose sidecar has the training skeleton, X1 and X2 reach the network in
 * the training skeleton's proportions and its fill comes back in the
 * window's own.  Off by default: on the CMU clips at gap 15 and on the PN
 * takes it lets the network through the gate where Hermite is better
 * (model/README.md, "The retarget").  A model without a skeleton stays
 * off. */
void nn_runtime_set_retarget(nn_runtime *rt, int on);
int nn_runtime_retarget(const nn_runtime *rt);
int nn_runtime_contact(const nn_runtime *rt);

/* The signals and shares of the last successful connect (zero before the
 * first). */
void nn_runtime_gate_info(const nn_runtime *rt, nn_gate_info *out);

/* Fills a gap: x1 (n1, 63) the frames before the switch (x1[n1-1] the last
 * known pose), x2 (n2, 63) the frames after it (x2[0] the first frame
 * after the gap), both at `rate` fps, caller owned; writes z (gap, 63),
 * caller owned, at `rate`, z[k] the pose at (k + 1) / rate after x1's last
 * frame (steps at the top).  1 <= gap <= nn_runtime_max_gap, n1 and n2 >=
 * nn_runtime_context_frames.  Returns 0, or -1 with a one-line message for
 * a bad rate, a gap out of range, too few context frames, a non-finite
 * value in the frames read, or a degenerate pose (zero leg length); z is
 * then untouched. */
int nn_runtime_connect(nn_runtime *rt, const float *x1, int n1, const float *x2, int n2,
                       double rate, int gap, float *z, pnb_err *err);

#endif
