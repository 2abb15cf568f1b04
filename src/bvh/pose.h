/* Poses: a skeleton's frame as local rotations and translations, and the
 * operations the splicer needs on them (DESIGN §6): reading and writing a
 * frame in the skeleton's own channel layout, blending two poses, turning
 * and moving the root, and fitting the body to the 21 model joint
 * positions the connector predicts.
 *
 * A pose never changes a bone length: translations come from the OFFSETs
 * or the frame's position channels and are only ever interpolated between
 * two poses of the same skeleton (the root's, which is not a bone, is
 * free).  Fitting changes rotations only.
 *
 * No function here allocates except pnb_pose_alloc.  Not thread-safe on
 * one pose; different poses may be used from different threads.
 */
#ifndef PNB_POSE_H
#define PNB_POSE_H

#include "src/base/common.h"
#include "src/bvh/jointmap.h"
#include "src/bvh/rotation.h"
#include "src/bvh/skeleton.h"

typedef struct pnb_pose {
    int njoints;
    pnb_quat *q;   /* (njoints) local rotations, the product of the rotation channels */
    pnb_vec3 *t;   /* (njoints) local translations: OFFSET, position channels applied */
} pnb_pose;

/* Allocates a pose for n joints (1 .. PNB_MAX_JOINTS), identity rotations
 * and zero translations; free with pnb_pose_free.  Returns 0 or -1. */
int pnb_pose_alloc(pnb_pose *p, int n, pnb_err *err);
void pnb_pose_free(pnb_pose *p);
/* Copies a pose of the same joint count. */
void pnb_pose_copy(pnb_pose *dst, const pnb_pose *src);

/* Frame (s->nchannels floats) to pose, and back.  Writing gives each
 * joint's rotation as Euler angles in its own channel order (any order;
 * a joint with fewer than 3 rotation channels gets the angles of the
 * order that starts with its channels, the others dropped) and its
 * translation in its position channels; the values round-trip to float
 * rounding away from gimbal lock. */
void pnb_pose_read(const pnb_skeleton *s, const float *frame, pnb_pose *p);
void pnb_pose_write(const pnb_skeleton *s, const pnb_pose *p, float *frame);

/* Global positions (cm) and rotations of every joint; caller-owned arrays
 * of s->njoints.  Equal to pnb_fk on the frame the pose was read from. */
void pnb_pose_fk(const pnb_skeleton *s, const pnb_pose *p, pnb_vec3 *gpos, pnb_quat *grot);

/* out = a blended towards b by t in [0, 1]: slerp of every rotation, lerp of
 * every translation.  out may be a or b. */
void pnb_pose_blend(const pnb_pose *a, const pnb_pose *b, double t, pnb_pose *out);

/* Turns the root (joint 0) by yaw radians about +Y around the floor point
 * from, then moves it so that from lands on to (x and z only; the height
 * is kept): rotation R_y(yaw) * q, translation R_y(yaw) (t - from) + to. */
void pnb_pose_turn(pnb_pose *p, double yaw, pnb_vec3 from, pnb_vec3 to);

/* Scratch for pnb_pose_fit: 2 * njoints vectors and quaternions. */
typedef struct pnb_pose_work {
    pnb_vec3 *gpos;
    pnb_quat *grot;
    int njoints;
} pnb_pose_work;
int pnb_pose_work_alloc(pnb_pose_work *w, int njoints, pnb_err *err);
void pnb_pose_work_free(pnb_pose_work *w);

/* Fits the body of pose p (on skeleton s, map bound to s) to target, the
 * 21 model joint positions (63 floats, model coordinates: cm, +Y up):
 *  - the root is moved so the model hips land on the target's;
 *  - the root is turned so its across-the-hips and up-the-spine directions
 *    match the target's;
 *  - then, parents first, each source joint that carries a model bone gets
 *    the smallest global rotation (the swing) that points that bone along
 *    the target's; the chest (Spine3, three model bones) is turned so that
 *    up-the-neck and across-the-shoulders both match.
 * Twist about each bone, the fingers and every joint outside the model
 * keep p's rotations.  Bone lengths are untouched.  Joints whose map point
 * lies between two source joints are fitted through its `from` joint. */
void pnb_pose_fit(const pnb_skeleton *s, const pnb_jointmap *map, pnb_pose *p,
                  const float *target, pnb_pose_work *w);

/* The 21 model joint positions (63 floats) of pose p: FK then the map. */
void pnb_pose_model(const pnb_skeleton *s, const pnb_jointmap *map, const pnb_pose *p,
                    pnb_pose_work *w, float *out63);

/* Rotation vector (axis times angle, radians) of unit q, and back. */
pnb_vec3 pnb_quat_log(pnb_quat q);
pnb_quat pnb_quat_exp(pnb_vec3 v);
/* The inverse of SO(3)'s right Jacobian at phi, applied to v: the rate of
 * the rotation vector r that makes exp(r) turn at body rate v when r is
 * phi, as in  d/dt exp(r) = exp(r) [J_r(r) dr/dt]. */
pnb_vec3 pnb_so3_jr_inv(pnb_vec3 phi, pnb_vec3 v);

#endif
