/* Joint maps: how a source skeleton reaches the model skeleton (DESIGN §4).
 *
 * The model skeleton is 21 body joints of the PN skeleton, in the fixed
 * order of enum pnb_model_joint below.  A joint map (a JSON file, format in
 * model/maps/README.md) says, for each model joint, which source joint it is,
 * or which point between two source joints' global positions it is, e.g.
 * Spine1 = 1/3 of the way from Spine to Chest.  It also gives the source's
 * up axis, its unit (scale to cm), the horizontal axis to mirror across for
 * augmentation, the left/right pairs and the two foot joints.
 *
 * Model positions are always in cm with +Y up: a Z-up source is turned by
 * -90 degrees about X, (x, y, z) -> (x, z, -y), while the map is applied.
 *
 * Life cycle: pnb_jointmap_load (names only, checked against the model
 * skeleton), then pnb_jointmap_bind to a source skeleton (names become
 * indices), then pnb_jointmap_apply per frame.  A pnb_jointmap is a plain
 * value: it owns no memory and needs no free.
 */
#ifndef PNB_JOINTMAP_H
#define PNB_JOINTMAP_H

#include <stddef.h>

#include "src/base/common.h"
#include "src/bvh/skeleton.h"

#define PNB_MODEL_NJOINTS 21

/* The model skeleton, in its fixed order; the index is the joint's row in
 * every (.., 21, 3) position array. */
typedef enum pnb_model_joint {
    PNB_MJ_HIPS = 0,
    PNB_MJ_RIGHT_UP_LEG, PNB_MJ_RIGHT_LEG, PNB_MJ_RIGHT_FOOT,
    PNB_MJ_LEFT_UP_LEG, PNB_MJ_LEFT_LEG, PNB_MJ_LEFT_FOOT,
    PNB_MJ_SPINE, PNB_MJ_SPINE1, PNB_MJ_SPINE2, PNB_MJ_SPINE3,
    PNB_MJ_NECK, PNB_MJ_HEAD,
    PNB_MJ_RIGHT_SHOULDER, PNB_MJ_RIGHT_ARM, PNB_MJ_RIGHT_FORE_ARM, PNB_MJ_RIGHT_HAND,
    PNB_MJ_LEFT_SHOULDER, PNB_MJ_LEFT_ARM, PNB_MJ_LEFT_FORE_ARM, PNB_MJ_LEFT_HAND
} pnb_model_joint;

/* PN name of model joint i ("Hips" ... "LeftHand"); NULL when i is out of
 * range.  Static storage, never freed. */
const char *pnb_model_joint_name(int i);
/* Index of the model joint with this PN name, or -1. */
int pnb_model_joint_find(const char *name);
/* Parent of model joint i in the model skeleton (-1 for Hips). */
int pnb_model_joint_parent(int i);

/* Bone lengths of one pose of the model joints (63 floats, cm): len[j] is
 * the distance of joint j from its parent, len[0] (Hips) 0. */
void pnb_model_bone_lengths(const float *pose, double len[PNB_MODEL_NJOINTS]);

/* Moves the joints of one pose (63 floats, in place) towards the bone
 * lengths len (as pnb_model_bone_lengths gives them), in `passes` sweeps.
 * A sweep asks of each bone that its two ends move apart or together along
 * it by equal halves of its length's error (the Hips' end not at all: the
 * root path stays as it is, the child takes the whole error), all from the
 * same positions, and then moves each joint by the mean of what its bones
 * asked; so the result does not depend on the order of the bones, and the
 * mirror image of a pose gets the mirror image of its fit.  A pose that
 * already has those lengths is kept; a bone of zero length is left alone. */
void pnb_model_fit_bones(float *pose, const double len[PNB_MODEL_NJOINTS], int passes);

/* One model joint's source: the point from + t * (to - from) of two source
 * joints' global positions; a direct joint has to[0] == 0 and t == 0. */
typedef struct pnb_jointmap_src {
    char from[PNB_NAME_MAX];
    char to[PNB_NAME_MAX];    /* "" for a direct joint */
    double t;                 /* in [0, 1] */
    int from_idx, to_idx;     /* source joint indices after bind, else -1 */
} pnb_jointmap_src;

typedef struct pnb_jointmap {
    char origin[256];         /* the file it came from, for messages */
    char name[PNB_NAME_MAX];  /* "name" in the file, else the file's stem */
    pnb_jointmap_src joint[PNB_MODEL_NJOINTS];
    int up_axis;              /* source up axis: 1 (Y) or 2 (Z) */
    double scale;             /* cm per source unit (1 for cm) */
    int mirror_axis;          /* horizontal axis to negate when mirroring,
                                 in model (Y-up) coordinates: 0 (X) or 2 (Z) */
    int mirror[PNB_MODEL_NJOINTS]; /* partner of each model joint (itself when
                                      it has none); an involution */
    int feet[2];              /* model joints touching the ground: right, left */
    int src_njoints;          /* joints of the bound skeleton; 0 when unbound */
} pnb_jointmap;

/* Parses the map in the file at path into out (a value, nothing to free)
 * and checks it against the model skeleton.  Every problem of the file is
 * listed in the one-line message, e.g. "maps/x.json: missing model joints:
 * Neck, Head; unknown model joints: Spine4; unknown keys: colour".  out is
 * unbound on success. */
int pnb_jointmap_load(const char *path, pnb_jointmap *out, pnb_err *err);

/* As pnb_jointmap_load for a JSON text in memory; origin names it in
 * messages. */
int pnb_jointmap_parse(const char *text, size_t len, const char *origin, pnb_jointmap *out,
                       pnb_err *err);

/* Resolves map's source joint names against skel, in place.  On failure the
 * message lists every unknown source joint ("ORIGIN: unknown source joints:
 * Chest2, Toe") and map is left unbound. */
int pnb_jointmap_bind(pnb_jointmap *map, const pnb_skeleton *skel, pnb_err *err);

/* Load and bind in one step; the one-line message then lists the file's
 * problems and its unknown source joints together. */
int pnb_jointmap_load_bound(const char *path, const pnb_skeleton *skel, pnb_jointmap *out,
                            pnb_err *err);

/* Path of the map called name in maps_dir: "MAPS_DIR/NAME.json" for a name
 * of letters, digits, '-' and '_' ("pn", "axis-studio", "bandai-namco");
 * a name containing '/' or ending in ".json" is taken as a path as it is.
 * Writes into buf (cap bytes); returns 0, or -1 for an empty or overlong
 * name. */
int pnb_jointmap_path(const char *maps_dir, const char *name, char *buf, size_t cap,
                      pnb_err *err);

/* Finds the map called name among the ones the project ships: a name with
 * '/' or ending in ".json" is a path as it is; otherwise NAME.json is
 * searched in $PNB_MAPS_DIR, ./model/maps, then model/maps next to or one
 * level above the folder of the running executable.  Writes the first that
 * exists into path (cap bytes); returns 0, or -1 naming the places searched.
 * A file search only: the daemon, the trainer and the tools all use it. */
int pnb_jointmap_find(const char *name, char *path, size_t cap, pnb_err *err);

/* pnb_jointmap_path then pnb_jointmap_load. */
int pnb_jointmap_load_named(const char *maps_dir, const char *name, pnb_jointmap *out,
                            pnb_err *err);

/* One frame: global_pos (map->src_njoints) source positions, as pnb_fk
 * gives them, to out (21, 3) model positions in cm, Y up.  map must be
 * bound to the skeleton that produced global_pos. */
void pnb_jointmap_apply(const pnb_jointmap *map, const pnb_vec3 *global_pos, float *out);

/* Every frame of a clip through FK and the map: out (m->nframes, 21, 3) in
 * cm, caller-allocated.  map must be bound to m->skel (checked by joint
 * count).  Allocates and frees its own scratch; returns 0 or -1. */
int pnb_jointmap_apply_motion(const pnb_jointmap *map, const pnb_motion *m, float *out,
                              pnb_err *err);

/* Mirrors T frames of model positions (T, 21, 3) in place: negates the
 * mirror axis and swaps each left/right pair, so a right-handed slash
 * becomes a left-handed one. */
void pnb_jointmap_mirror(const pnb_jointmap *map, float *pos, int T);

#endif
