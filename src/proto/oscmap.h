/* The OSC address space of the bridge's output (README "OSC"), without an
 * OSC library: for one avatar on one skeleton, the messages a frame
 * becomes, with their addresses and float values.  net/osc.c packs them
 * into bundles and sends them.
 *
 * The messages, in this order:
 *   /pnbridge/AVATAR/root/pos   3 floats, the root joint's translation (cm)
 *   then for every joint, in the skeleton's (BVH) order:
 *   /pnbridge/AVATAR/BONE/rot   Euler mode: the values of the joint's rotation
 *                               channels exactly as the frame has them, in the
 *                               channels' order (degrees; YXZ on Axis's
 *                               skeletons); quaternion mode: its local rotation
 *                               (relative to the parent) as w, x, y, z, unit,
 *                               w >= 0.  A joint without rotation channels has
 *                               no rot message.
 *   /pnbridge/AVATAR/BONE/pos   3 floats, its global position (cm), by pnb_pose_fk
 * AVATAR and BONE are the names with every character OSC reserves in an
 * address (space, # * , / ? [ ] { }), each control character and each byte
 * above 126 replaced by '_'.  Axes are the BVH's: right-handed, +Y up.
 *
 * Not thread-safe on one map.
 */
#ifndef PNB_OSCMAP_H
#define PNB_OSCMAP_H

#include <stddef.h>

#include "src/base/common.h"
#include "src/bvh/pose.h"
#include "src/bvh/skeleton.h"

#define PNB_OSC_PREFIX "/pnbridge/"

typedef enum pnb_osc_rot { PNB_OSC_EULER = 0, PNB_OSC_QUAT = 1 } pnb_osc_rot;

typedef enum pnb_osc_kind { PNB_OSC_ROOT_POS = 0, PNB_OSC_BONE_ROT, PNB_OSC_BONE_POS } pnb_osc_kind;

typedef struct pnb_osc_msg {
    const char *addr;          /* NUL-terminated, in the map's storage */
    pnb_osc_kind kind;
    int bone;                  /* joint index (0 for root/pos) */
    int n;                     /* floats used in v, 1 to 4 */
    float v[4];
} pnb_osc_msg;

typedef struct pnb_oscmap {
    const pnb_skeleton *skel;  /* borrowed: must outlive the map */
    pnb_osc_rot rot;
    int nmsg;
    pnb_osc_msg *msg;          /* (nmsg), owned; values set by pnb_oscmap_frame */
    char *frame_addr;          /* "/pnbridge/AVATAR/frame", owned: the address
                                  net/osc.c gives its per-bundle message */
    char *names;               /* owned storage of every address */
    pnb_pose pose;             /* scratch, (njoints) */
    pnb_vec3 *gpos;            /* scratch, (njoints) */
    pnb_quat *grot;            /* scratch, (njoints) */
} pnb_oscmap;

/* Builds the messages of avatar's frames on skeleton s (borrowed), values
 * zero.  Free with pnb_oscmap_free, also after a failure.  Returns 0, or -1
 * with err set (out of memory, or no joints). */
int pnb_oscmap_init(pnb_oscmap *m, const pnb_skeleton *s, const char *avatar, pnb_osc_rot rot,
                    pnb_err *err);
/* Frees what the map owns and zeroes it; safe on a zeroed map. */
void pnb_oscmap_free(pnb_oscmap *m);

/* Sets every message's values from frame (s->nchannels floats, without
 * Axis's reference values). */
void pnb_oscmap_frame(pnb_oscmap *m, const float *frame);

/* The OSC-safe form of name into out (cap > 0 bytes, truncated to fit);
 * an empty name gives "_".  Returns the length written. */
size_t pnb_osc_name(const char *name, char *out, size_t cap);

#endif
