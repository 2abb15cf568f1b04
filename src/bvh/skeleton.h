/* Skeletons (joint trees with channel layouts), motion clips, the built-in
 * Perception Neuron skeletons, and forward kinematics.
 *
 * Units: centimetres and degrees, as in BVH and on the Axis wire.
 */
#ifndef PNB_SKELETON_H
#define PNB_SKELETON_H

#include <stdint.h>

#include "src/base/common.h"
#include "src/bvh/rotation.h"

#define PNB_NAME_MAX 64        /* joint and avatar names, including the NUL */
#define PNB_MAX_JOINTS 1024    /* more is rejected as absurd */
#define PNB_MAX_VALUES 100000000LL /* frames * channels above this is rejected */

typedef enum pnb_channel {
    PNB_CH_XPOS = 0, PNB_CH_YPOS, PNB_CH_ZPOS,
    PNB_CH_XROT, PNB_CH_YROT, PNB_CH_ZROT
} pnb_channel;

typedef struct pnb_joint {
    char name[PNB_NAME_MAX];
    int parent;            /* index of the parent joint, -1 for the root */
    double offset[3];      /* cm, from the parent, in the parent's frame */
    int nch;               /* 0..6 channels */
    uint8_t ch[6];         /* pnb_channel values, in file order */
    int ch_start;          /* index of this joint's first channel in a frame */
    int has_end;           /* 1 when the joint carries an End Site */
    double end_offset[3];  /* cm, valid when has_end */
} pnb_joint;

/* Joints are stored depth-first, as BVH lists them, so parent < child. */
typedef struct pnb_skeleton {
    int njoints;
    int nchannels;         /* sum of nch: the floats in one frame */
    pnb_joint *joints;     /* owned; (njoints) */
} pnb_skeleton;

/* A clip: a skeleton plus frames of channel values. */
typedef struct pnb_motion {
    pnb_skeleton skel;
    int nframes;
    double frame_time;     /* seconds, exactly as written in the file */
    double rate;           /* true rate in fps (0.008 written -> 120) */
    float *values;         /* owned; (nframes, skel.nchannels) */
} pnb_motion;

/* Frees what the skeleton owns and zeroes it; safe on a zeroed struct. */
void pnb_skeleton_free(pnb_skeleton *s);
void pnb_motion_free(pnb_motion *m);
/* Deep copy; dst is overwritten (not freed first). */
int pnb_skeleton_copy(pnb_skeleton *dst, const pnb_skeleton *src, pnb_err *err);

/* Index of the joint named name, or -1. */
int pnb_skeleton_find(const pnb_skeleton *s, const char *name);
/* Recomputes ch_start and nchannels from the nch fields. */
void pnb_skeleton_layout(pnb_skeleton *s);
/* Checks names (non-empty, unique), parents (parent < child) and channel
 * lists; returns 0 or fills err. */
int pnb_skeleton_validate(const pnb_skeleton *s, pnb_err *err);

/* Built-in skeletons. */
typedef enum pnb_builtin {
    PNB_SKEL_PN = 0,          /* Perception Neuron, 59 bones (DESIGN §3) */
    PNB_SKEL_AXIS_STUDIO = 1  /* Axis Studio, 59 bones, 3 spine + 2 neck */
} pnb_builtin;

/* The Axis stream's channel layouts for a 59-bone skeleton. */
typedef enum pnb_layout {
    PNB_LAYOUT_NODISP = 0,    /* root 6, others 3 rotations: 180 values */
    PNB_LAYOUT_DISP = 1       /* 6 on every bone: 354 values */
} pnb_layout;

/* Builds a built-in skeleton with the given layout into out (owned by the
 * caller; free with pnb_skeleton_free).  Rotations are YXZ, Axis's default. */
int pnb_skeleton_builtin(pnb_skeleton *out, pnb_builtin which, pnb_layout layout,
                         pnb_err *err);
/* Looks up "pn" or "axis-studio"; returns -1 for other names. */
int pnb_builtin_from_name(const char *name);
const char *pnb_builtin_name(pnb_builtin which);

/* Recognises a skeleton by its joint names in order: returns PNB_SKEL_PN,
 * PNB_SKEL_AXIS_STUDIO, or -1 for anything else. */
int pnb_skeleton_recognise(const pnb_skeleton *s);

/* The number of values this skeleton's frames would have on the Axis wire
 * (180, 186, 354 or 360 with reference), or 0 when its channel layout is
 * not one the stream can carry.  with_reference adds the 6 leading floats. */
int pnb_skeleton_wire_values(const pnb_skeleton *s, int with_reference);

/* Forward kinematics of one frame.  Each joint's local rotation is the
 * product of its rotation channels in listed order; position channels
 * replace the matching OFFSET component.  Outputs, caller-owned, njoints
 * entries each: pos, global positions in cm; rot, global rotations. */
void pnb_fk(const pnb_skeleton *s, const float *frame, pnb_vec3 *pos, pnb_quat *rot);

/* Global position of each joint's End Site (njoints entries; joints without
 * one get their own position). rot and pos are pnb_fk's outputs. */
void pnb_fk_end_sites(const pnb_skeleton *s, const pnb_vec3 *pos, const pnb_quat *rot,
                      pnb_vec3 *end_pos);

#endif
