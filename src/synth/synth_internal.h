/* Internal to the kata generator, shared by its three files: synth.c
 * (tracks, easing, sway, channels, the public functions), synth_body.c
 * (the rig and the per-frame body solver) and synth_kata.c (the kata
 * scripts).  Not for use elsewhere; the public face is synth.h.
 *
 * Axes and units as in synth.c: +Y up, +Z forward, performer's left +X;
 * cm and degrees; per-side arrays are [right, left].
 */
#ifndef PNB_SYNTH_INTERNAL_H
#define PNB_SYNTH_INTERNAL_H

#include <stdint.h>

#include "src/base/common.h"
#include "src/bvh/skeleton.h"
#include "src/synth/synth.h"

#define PNB_SYNTH_JOINTS 59        /* the built-in PN skeleton */
/* IK targets farther than this share of a limb's length are clamped to it
 * (and counted in pnb_synth_stats.clamped): a straight elbow or knee would
 * be singular. */
#define PNB_SYNTH_REACH_MAX 0.995
#define PNB_SYNTH_SWAY_N 11

/* Tracks, as bits of a key's mask. */
enum {
    PNB_SYNTH_ROOT = 1,      /* hips rotation, weight, leg extension, sway */
    PNB_SYNTH_TORSO = 2,     /* spine, where the head looks */
    PNB_SYNTH_WEAPON = 4,    /* the naginata and the elbow poles */
    PNB_SYNTH_FOOT_R = 8,
    PNB_SYNTH_FOOT_L = 16,
    PNB_SYNTH_BODY = 7,
    PNB_SYNTH_ALL = 31
};

/* A deterministic PRNG (splitmix64). */
typedef struct pnb_synth_rng {
    uint64_t s;
} pnb_synth_rng;

uint64_t pnb_synth_next(pnb_synth_rng *r);
/* Uniform in [lo, hi). */
double pnb_synth_uniform(pnb_synth_rng *r, double lo, double hi);

/* The full keyed state (a key stores all of it; its mask says which
 * tracks it is a key of). */
typedef struct pnb_synth_pose {
    double heading, pitch, roll;  /* deg: hips yaw from +Z, forward lean, side tilt */
    double weight;      /* share of the body over the left foot, 0..1 */
    double ext;         /* hip-to-ankle distance of the farther leg / leg length */
    double sway;        /* weight of the idle sway, 0..1 */
    double spine[3];    /* deg: yaw, pitch (+ forward), roll summed over Spine..Spine3 */
    double look[2];     /* deg: head yaw from +Z, pitch (+ down) */
    double grip[3];     /* cm: middle of the two grips, from the hips joint */
    double dir[2];      /* deg: the pole towards the blade, azimuth (+ to +X), elevation */
    double spacing;     /* cm between the two grip points on the pole */
    double arc[3];      /* cm: how far the grip's path bulges out at the middle of
                         * the move that arrives at this key (0: straight) */
    double elbow[2][3]; /* where each elbow points (any length) */
    double foot[2][3];  /* ankle x, z (cm) and foot yaw (deg) */
    double lift[2];     /* cm: height of the step that arrives at this key */
} pnb_synth_pose;

typedef struct pnb_synth_key {
    double t;           /* s from the script's start, increasing */
    unsigned mask;      /* PNB_SYNTH_* tracks keyed here */
    pnb_synth_pose s;
} pnb_synth_key;

/* A script: keys in time order, the first carrying every track.  A track
 * moves from one key carrying it to the next, eased by minimum jerk. */
typedef struct pnb_synth_script {
    pnb_synth_key *keys;   /* owned */
    int n, cap;
} pnb_synth_script;

void pnb_synth_script_free(pnb_synth_script *sc);

/* Seeded frequencies and phases of the idle sway signals. */
typedef struct pnb_synth_sway {
    double freq[PNB_SYNTH_SWAY_N][2], phase[PNB_SYNTH_SWAY_N][2];
} pnb_synth_sway;

void pnb_synth_sway_init(pnb_synth_sway *sw, pnb_synth_rng *r);

/* The skeleton and what the solver measures on it once. */
typedef struct pnb_synth_rig {
    pnb_skeleton skel;           /* owned: built-in PN, no displacement */
    int hips, spine[4], neck, head;
    int upleg[2], leg[2], foot[2];
    int clav[2], arm[2], forearm[2], hand[2];
    double thigh[2], shin[2];    /* cm */
    double upper[2], lower[2];   /* cm: shoulder-elbow, elbow-wrist */
    double ankle_h;              /* cm: ankle above the toe End Site, foot flat */
    unsigned char finger[PNB_SYNTH_JOINTS];  /* 1 below a hand */
    pnb_quat fixed[PNB_SYNTH_JOINTS];        /* the fingers' grip curl */
} pnb_synth_rig;

/* Builds the rig (free with pnb_synth_rig_free); 0 or -1 with err. */
int pnb_synth_rig_init(pnb_synth_rig *g, pnb_err *err);
void pnb_synth_rig_free(pnb_synth_rig *g);

/* What an arm keeps from one frame to the next: the side its elbow
 * points to and the direction of its fingers (unit vectors), and how
 * fast each turns (rad/s). */
typedef struct pnb_synth_arm {
    int init;
    pnb_vec3 side, fing;
    double w[2];
} pnb_synth_arm;

/* Everything the tracks (and the idle sway) say about one frame: what the
 * body solver needs.  World axes; rotations global unless said. */
typedef struct pnb_synth_frame {
    pnb_quat root;        /* the hips */
    pnb_vec3 shift;       /* cm: the root's ground point off its place between the feet */
    double weight, ext;   /* as in pnb_synth_pose */
    pnb_quat spine[4];    /* local rotations of Spine..Spine3 */
    pnb_quat look;        /* the head */
    pnb_vec3 grip;        /* cm: grip centre from the hips joint */
    pnb_quat dir;         /* the pole: +Z turned towards the blade */
    double spacing;       /* cm */
    pnb_vec3 elbow[2];    /* where each elbow should point (a hint) */
    pnb_vec3 foot[2];     /* cm: ankle x, z, and in y its lift off the floor */
    pnb_quat foot_q[2];   /* each foot's yaw */
} pnb_synth_frame;

/* Solves the whole body for one frame into local rotations lq, global
 * positions gp and rotations gq (njoints each, caller-owned); the root's
 * position is gp[0].  arms (2) carries the arms' state from the frame dt
 * s before (zeroed for the first).  Adds to stats.  Returns 0, or -1 when
 * the feet are too far apart for the legs (a fault of the script). */
int pnb_synth_solve(const pnb_synth_rig *g, const pnb_synth_frame *fr, double dt,
                    pnb_synth_arm *arms, pnb_quat *lq, pnb_vec3 *gp, pnb_quat *gq,
                    pnb_synth_stats *stats);

/* Samples the script at rate fps from 0 to its last key into out (the
 * caller frees it with pnb_motion_free); stats is filled (may be NULL).
 * Returns 0 or -1 with err (out zeroed). */
int pnb_synth_render(const pnb_synth_rig *g, const pnb_synth_script *sc,
                     const pnb_synth_sway *sw, double rate, pnb_motion *out,
                     pnb_synth_stats *stats, pnb_err *err);

/* A stretch of a script, in seconds (the kata scripts' view of
 * pnb_synth_segment). */
typedef struct pnb_synth_span {
    int clip;
    double t0, t1;
} pnb_synth_span;

/* Writes the script of library clip i with variation from r into sc
 * (zeroed first; free with pnb_synth_script_free).  0 or -1 with err. */
int pnb_synth_kata_clip(int i, pnb_synth_rng *r, pnb_synth_script *sc, pnb_err *err);
/* Writes a performance of at least seconds into sc, and its stretches into
 * *spans (caller frees with free()), *nspans of them.  0 or -1 with err. */
int pnb_synth_kata_performance(pnb_synth_rng *r, double seconds, pnb_synth_script *sc,
                               pnb_synth_span **spans, int *nspans, pnb_err *err);

#endif
