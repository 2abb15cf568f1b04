/* Synthetic Naginata-Do kata on the built-in PN skeleton (issue 8): the
 * project's own motion for recordings/, made without any outside data.
 *
 * A kata is a script of keyframes on five tracks (root, torso, weapon and
 * each foot), eased with minimum-jerk curves (10u^3 - 15u^4 + 6u^5) and
 * slerped where they are rotations.  Arms and legs are not keyed as
 * angles: every frame, each hand is solved (two-bone IK) onto its grip
 * point of a 2 m naginata whose pose is keyed, and each leg onto its foot,
 * so that the hands hold one pole and a standing foot never slides or
 * sinks; each elbow's swing and each hand's roll about the pole carry on
 * from frame to frame towards the least strain.  The hip height follows
 * from the built-in leg lengths (measured with FK) and the feet.  Seeded
 * variation (timing +-10 %, angles up to 2.5 degrees, positions up to
 * 1.2 cm) comes from a splitmix64 PRNG, so one seed always gives the same
 * values.  Every channel is quantised to 0.01 (cm or deg).
 *
 * Pure: nothing here reads or writes files (pnb_cmd_synth does that).
 */
#ifndef PNB_SYNTH_H
#define PNB_SYNTH_H

#include <stdint.h>

#include "src/base/common.h"
#include "src/bvh/skeleton.h"

#define PNB_SYNTH_SEED 1            /* the seed recordings/ is made with */
#define PNB_SYNTH_RATE 120.0        /* fps */
#define PNB_SYNTH_PERFORMANCE_S 30.0
#define PNB_SYNTH_MAX_TAGS 4

/* One clip of the library: its name is also its file stem and segment
 * name ([a-z0-9-]); tags is NULL-terminated ("kamae" for stances; "strike",
 * the target and the footwork for strikes). */
typedef struct pnb_synth_info {
    const char *name;
    const char *tags[PNB_SYNTH_MAX_TAGS + 1];
    const char *description;
} pnb_synth_info;

/* How hard the solved limbs had to reach.  reach: the largest
 * joint-to-target distance over the chain length seen on any frame;
 * clamped: frames where a target was out of reach (so a hand left the
 * pole or a foot its mark).  A good take has clamped == 0.  twist: the
 * largest turn (deg) of a hand about its forearm's axis, which the forearm
 * and wrist share. */
typedef struct pnb_synth_stats {
    double arm_reach, leg_reach, twist;
    int clamped;
} pnb_synth_stats;

/* A stretch of the performance: a kata (or a held kamae) by name, with the
 * library clip it performs and its frames [start, end). */
typedef struct pnb_synth_segment {
    char name[64];     /* "men-uchi-2": the clip's name and a running count */
    int clip;          /* index for pnb_synth_info_at */
    int start, end;
} pnb_synth_segment;

/* Number of library clips (9), and their descriptions (static storage;
 * NULL for i out of range). */
int pnb_synth_count(void);
const pnb_synth_info *pnb_synth_info_at(int i);
/* Index of the clip called name, or -1. */
int pnb_synth_find(const char *name);

/* Makes clip i with the given seed at rate fps (1 to 1000) into out, which
 * the caller frees with pnb_motion_free (also zeroed on failure).  stats
 * may be NULL.  Returns 0 or -1 with err. */
int pnb_synth_clip(int i, uint64_t seed, double rate, pnb_motion *out,
                   pnb_synth_stats *stats, pnb_err *err);

/* Makes a performance of at least seconds (1 to 3600): held kamae with idle
 * sway (breathing, weight shifts) between the library's kata, in a fixed
 * order with seeded variation.  out as for pnb_synth_clip; *segs (caller
 * frees with free()) lists *nsegs stretches in time order.  stats may be
 * NULL. */
int pnb_synth_performance(uint64_t seed, double rate, double seconds, pnb_motion *out,
                          pnb_synth_segment **segs, int *nsegs, pnb_synth_stats *stats,
                          pnb_err *err);

#endif
