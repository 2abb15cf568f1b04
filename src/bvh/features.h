/* Motion features: the 64 numbers per frame the connector sees (DESIGN §4,
 * paper §III-A), computed from the 21 model-joint global positions, and
 * the inverse that integrates them back to positions.
 *
 * Inputs are model positions (T, 21, 3) in cm, +Y up, joints in
 * pnb_model_joint order (see src/jointmap.h), as pnb_jointmap_apply gives.
 *
 * Heading.  The across vector is the sum of the unit hip line (RightUpLeg
 * -> LeftUpLeg) and the unit shoulder line (RightArm -> LeftArm), projected
 * onto the floor; forward = across x up, so a performer with the right side
 * on -X faces +Z.  The heading angle theta is the rotation about +Y that
 * turns +Z onto forward: forward = (sin theta, 0, cos theta), radians in
 * (-pi, pi].  Ry(theta) below is that rotation, x' = cos x + sin z,
 * z' = -sin x + cos z.
 *
 * Layout of one frame t of features (float, 64 slots), L = leg length:
 *   [0..2]   hip velocity: Ry(-theta_t) (hip_t - hip_{t-1}) / L, in leg
 *            lengths per frame, in the heading frame: +x the performer's
 *            left, +y up, +z forward;
 *   [3]      yaw rate: wrap(theta_t - theta_{t-1}) in (-pi, pi], radians
 *            per frame (positive turns +Z towards +X);
 *   [4 + 3 (j - 1) + c], j = 1..20 (model joints after Hips), c = x, y, z:
 *            Ry(-theta_t) (p_j - hip_t) / L, in leg lengths.
 * Frame 0 has no previous frame: its velocity and yaw rate are copied from
 * frame 1 (zero for a one-frame sequence), and the inverse never reads
 * them.  All 64 are unchanged by a rotation of the whole motion about Y and
 * by any translation.
 *
 * Leg length L: the thigh plus shin (UpLeg -> Leg -> Foot) bone lengths,
 * averaged over both legs.  Bones are rigid, so any one frame gives the
 * same value; compute it once per clip or performer and keep it.
 */
#ifndef PNB_FEATURES_H
#define PNB_FEATURES_H

#include "src/base/common.h"
#include "src/bvh/jointmap.h"

#define PNB_FEATURES 64
#define PNB_FEAT_HIP_VEL 0   /* 3 slots */
#define PNB_FEAT_YAW_RATE 3  /* 1 slot */
#define PNB_FEAT_JOINTS 4    /* 60 slots: joints 1..20, xyz each */

/* Slot of coordinate c (0..2) of model joint j (1..20). */
#define PNB_FEAT_SLOT(j, c) (PNB_FEAT_JOINTS + 3 * ((j) - 1) + (c))

/* Leg length in cm of one frame pos (21, 3); 0 when the legs are
 * degenerate (all joints at one point). */
double pnb_leg_length(const float *pos);

/* Heading angle theta (radians, (-pi, pi], 0 = facing +Z) of one frame pos
 * (21, 3); returns fallback when the across vector is vertical or zero. */
double pnb_heading(const float *pos, double fallback);

/* Wraps an angle in radians to (-pi, pi]. */
double pnb_wrap_angle(double a);

/* Features of T frames: pos (T, 21, 3) cm to feat (T, 64), both caller
 * owned.  leg_length in cm, > 0.  A degenerate frame keeps the previous
 * frame's heading.  Returns 0, or -1 for T < 0 or a bad leg length. */
int pnb_features_from_positions(const float *pos, int T, double leg_length, float *feat,
                                pnb_err *err);

/* The inverse: integrates yaw rate and hip velocity from frame 0's hip
 * position start_hip (cm) and heading start_heading (radians), in double,
 * and places the joints: feat (T, 64) to pos (T, 21, 3) cm, caller owned.
 * With start_hip and start_heading taken from the positions the features
 * came from, it gives them back to float rounding.  Returns 0 or -1. */
int pnb_features_to_positions(const float *feat, int T, double leg_length,
                              const double start_hip[3], double start_heading, float *pos,
                              pnb_err *err);

/* Re-roots T frames pos (T, 21, 3) in place: one rotation about Y and one
 * horizontal translation, chosen so that at frame `frame` the hip is at
 * (x, unchanged height, z) and the heading is `heading` (radians).  The
 * height is never changed.  pnb_reroot(pos, T, f, 0, 0, 0) re-centres the
 * window on frame f, facing +Z.  Returns 0, or -1 for frame outside
 * [0, T). */
int pnb_reroot(float *pos, int T, int frame, double x, double z, double heading,
               pnb_err *err);

#endif
