/* The training skeleton's proportions, and the retarget that gives a
 * window of another skeleton those proportions on its way into the
 * network and its own back on the way out (model/infer.h, steps 1b and
 * 3d).
 *
 * The features are in leg lengths (src/bvh/features.h), so a performer's
 * size is already gone from what the network sees, but not its
 * proportions: where the spine, neck, shoulders and hands sit in leg
 * lengths.  On the CMU rig and the PN takes those make the autoencoder's
 * reconstruction error (the gate's novelty, model/gate.h) 4 to 8 against
 * at most 0.41 on Bandai-Namco, so the gate hands them to Hermite before
 * the motion is looked at.  The retarget keeps every bone's direction and
 * the hip's path, and sets each bone's length to the training skeleton's
 * proportion of it times this window's leg length; the network's fill is
 * then given this window's own bone lengths again, bone by bone from the
 * hip, keeping the directions the network chose.
 *
 * The proportions belong to a model: the median over its training clips
 * of each clip's bone lengths over its leg length, measured with the
 * gate's bounds (`pnbridge eval --gate-calibrate`, `pnbridge train`) and
 * kept in the sidecar ("skeleton", model/checkpoint.h). */
#ifndef PNB_MODEL_RETARGET_H
#define PNB_MODEL_RETARGET_H

#include "src/base/common.h"
#include "src/bvh/jointmap.h"

/* Bone j's length over the leg length (src/bvh/features.h): bones[j] is
 * the bone from joint j's parent to joint j, bones[0] (the hip) 0. */
typedef struct nn_skeleton {
    double bones[PNB_MODEL_NJOINTS];
    int clips;                /* the clips it was measured on; 0: unknown */
} nn_skeleton;

/* The skeletons a model learnt from: one per training source, the median
 * of its training clips' proportions (measured with the pooled one, kept
 * in the sidecar as "skeletons"), for the gate's skeleton signal
 * (model/gate.h). */
#define NN_SKELETONS_MAX 8
typedef struct nn_skeleton_set {
    int n;                    /* 0: not measured */
    nn_skeleton s[NN_SKELETONS_MAX];
} nn_skeleton_set;

/* How far the proportions bones (as nn_skeleton_of_pose gives them) lie
 * from the nearest skeleton of set: the Euclidean norm over the 20 bones
 * below the hip, in leg lengths; -1 when set is empty.  Between the
 * sources of ../shared/data it is 0.20 to 0.30, within the Bandai-Namco
 * and CMU sources below 0.005 (model/README.md, "The skeleton signal"). */
double nn_skeleton_distance(const nn_skeleton_set *set, const double bones[PNB_MODEL_NJOINTS]);

/* Why s cannot be used, or NULL when it can: bones[0] 0, every other
 * finite, at least 0 and at most 4 leg lengths, the four leg bones above
 * 0. */
const char *nn_skeleton_check(const nn_skeleton *s);

/* The proportions of one pose (63 floats, cm) into out; -1 when its legs
 * are degenerate. */
int nn_skeleton_of_pose(const float *pose, double out[PNB_MODEL_NJOINTS]);

/* The per-bone median of n clips' proportions per[i] (each as
 * nn_skeleton_of_pose gives them, e.g. of a clip's own median pose) into
 * *out, out->clips = n.  per is reordered.  0, or -1 when n < 1. */
int nn_skeleton_median(double (*per)[PNB_MODEL_NJOINTS], int n, nn_skeleton *out, pnb_err *err);

/* Gives T poses (T, 63) the bone lengths len (cm, len[0] unused), from
 * src into dst (which may be src): the hip stays, and each joint, parents
 * first, is placed along its bone's direction in src at len[j] from its
 * new parent.  A bone of zero length in src keeps its offset. */
void nn_skeleton_apply(const float *src, float *dst, int T, const double len[PNB_MODEL_NJOINTS]);

#endif
