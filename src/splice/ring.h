/* The frame ring: the last N frames of each avatar, in memory taken once.
 *
 * The daemon keeps the most recent seconds of every avatar's stream (by
 * default 10 s: 1200 frames at 120 fps) so that the splicer can read the
 * last output frames and late readers can catch up.  Each avatar has its
 * own ring and its own 64-bit sequence: the first frame appended to an
 * avatar is seq 0 and every append takes the next number, so seq counts
 * every frame ever appended and the ring holds seqs
 * [next - capacity, next - 1] (fewer at the start).
 *
 * Avatars are found by name, not by the index on the wire: Axis renumbers
 * its avatars across reconnects, and a name keeps its ring (and its
 * sequence) through that.  The avatar table has a fixed size set at create.
 *
 * Memory: pnb_ring_create allocates (and touches) everything; append, get
 * and the copy helpers never allocate and are O(1) (copies O(values)).
 * Not thread-safe: one thread (the loop) owns the ring; work handed to
 * other threads takes copies (pnb_ring_copy_last), not entry pointers.
 */
#ifndef PNB_RING_H
#define PNB_RING_H

#include <stddef.h>
#include <stdint.h>

#include "src/base/common.h"

#define PNB_RING_NAME_MAX 64         /* avatar names, including the NUL */
#define PNB_RING_DEFAULT_SECONDS 10  /* history kept per avatar */
#define PNB_RING_DEFAULT_AVATARS 8
#define PNB_RING_DEFAULT_VALUES 360  /* the largest Axis layout (with reference) */

/* Limits on pnb_ring_create's arguments (larger is rejected as absurd). */
#define PNB_RING_MAX_AVATARS 1024
#define PNB_RING_MAX_CAPACITY (1 << 24)  /* frames per avatar: 38 h at 120 fps */
#define PNB_RING_MAX_VALUES (1 << 20)
/* ... and on their product: the whole ring in bytes (2 GiB; the default
 * ring is 15 MB). */
#define PNB_RING_MAX_BYTES ((size_t)1 << 31)

/* Results of pnb_ring_lookup: why a sequence number has no entry. */
#define PNB_RING_OK 0
#define PNB_RING_GONE (-1)       /* older than the oldest retained (overwritten), or < 0 */
#define PNB_RING_FUTURE (-2)     /* not yet written: seq >= next */
#define PNB_RING_NO_AVATAR (-3)  /* avatar id not in the table */

typedef struct pnb_ring pnb_ring;

/* One frame to append; the ring copies everything, the caller keeps it. */
typedef struct pnb_ring_frame {
    const float *values;   /* (nvalues) channel values, cm and degrees */
    int nvalues;           /* 0 .. the ring's max_values */
    int avatar_index;      /* the index the source gave (may change on reconnect) */
    uint32_t frame_index;  /* the source's frame index */
    uint64_t arrival_ns;   /* monotonic arrival time, ns */
    uint8_t flags;         /* format / flag bits; opaque to the ring */
} pnb_ring_frame;

/* A stored frame.  Entries live inside the ring: a pointer to one stays
 * valid until its slot is overwritten, that is until `capacity` more frames
 * have been appended to the same avatar (or the ring is freed).  A holder
 * can tell by checking that seq is still the number it asked for. */
typedef struct pnb_ring_entry {
    int64_t seq;                       /* per-avatar sequence number; -1 in an unused slot */
    const float *values;               /* (nvalues), inside the ring */
    int nvalues;
    int avatar_index;                  /* as appended */
    uint32_t frame_index;              /* as appended */
    uint64_t arrival_ns;               /* as appended, ns */
    uint8_t flags;                     /* as appended */
    char avatar_name[PNB_RING_NAME_MAX]; /* the ring avatar's name */
} pnb_ring_entry;

/* Allocates a ring for up to max_avatars avatars of capacity_frames frames
 * each, every frame up to max_values floats.  Returns the ring (the caller
 * frees it with pnb_ring_free) or NULL with err filled. */
pnb_ring *pnb_ring_create(int max_avatars, int capacity_frames, int max_values, pnb_err *err);
/* Frees the ring and all its entries; NULL is a no-op. */
void pnb_ring_free(pnb_ring *r);

int pnb_ring_capacity(const pnb_ring *r);     /* frames per avatar */
int pnb_ring_max_values(const pnb_ring *r);
int pnb_ring_max_avatars(const pnb_ring *r);
/* Ids handed out so far (0..count-1); a released id among them is free
 * (pnb_ring_avatar_name gives NULL) until a new name takes it. */
int pnb_ring_avatar_count(const pnb_ring *r);

/* The id (0 .. max_avatars-1) of the avatar called name; with
 * create_if_missing, a new avatar (empty ring, next seq 0) is added when the
 * name is new.  Returns -1 with err filled when the name is unknown (and
 * not to be created), too long (>= PNB_RING_NAME_MAX bytes) or NULL, or the
 * table is full.  An avatar keeps its id until it is released; a new name
 * takes the lowest released id first. */
int pnb_ring_avatar(pnb_ring *r, const char *name, int create_if_missing, pnb_err *err);
/* The avatar's name (owned by the ring), or NULL for an unknown or
 * released id. */
const char *pnb_ring_avatar_name(const pnb_ring *r, int avatar_id);
/* Frees avatar_id's slot: its name and frames are gone, and the id is free
 * for a new name.  0, or -1 for an id not in use. */
int pnb_ring_release(pnb_ring *r, int avatar_id, pnb_err *err);

/* Copies in->values and the metadata into the avatar's next slot,
 * overwriting its oldest frame when full.  Returns the new frame's seq
 * (>= 0), or -1 with err filled (unknown id, NULL in, nvalues < 0 or
 * > max_values, NULL values with nvalues > 0); on failure nothing changes. */
int64_t pnb_ring_append(pnb_ring *r, int avatar_id, const pnb_ring_frame *in, pnb_err *err);

/* The entry with sequence seq (owned by the ring, see pnb_ring_entry for
 * how long it lives), or NULL when it is overwritten, not yet written, or
 * the id is unknown; pnb_ring_lookup says which. */
const pnb_ring_entry *pnb_ring_get(const pnb_ring *r, int avatar_id, int64_t seq);
/* As pnb_ring_get, returning PNB_RING_OK with *out set, or PNB_RING_GONE,
 * PNB_RING_FUTURE or PNB_RING_NO_AVATAR with *out = NULL.  out may be NULL. */
int pnb_ring_lookup(const pnb_ring *r, int avatar_id, int64_t seq, const pnb_ring_entry **out);

/* The seq of the newest / oldest retained frame, -1 when the avatar has
 * none (or the id is unknown). */
int64_t pnb_ring_newest_seq(const pnb_ring *r, int avatar_id);
int64_t pnb_ring_oldest_seq(const pnb_ring *r, int avatar_id);
/* The seq the next append will get, which is the number of frames ever
 * appended to the avatar; -1 for an unknown id. */
int64_t pnb_ring_next_seq(const pnb_ring *r, int avatar_id);
/* Frames retained for the avatar (0 .. capacity); -1 for an unknown id. */
int pnb_ring_count(const pnb_ring *r, int avatar_id);

/* Fills out[0..k-1] (caller-owned, n pointers) with the avatar's newest
 * k = min(n, count) entries, oldest first; returns k, or -1 for an unknown
 * id or n < 0.  The pointers live as pnb_ring_entry says. */
int pnb_ring_last(const pnb_ring *r, int avatar_id, int n, const pnb_ring_entry **out);

/* Copies the values of the avatar's newest k = min(n, count) frames,
 * oldest first, into dst (caller-owned, (n, ncols) row-major floats), row
 * i = seq first + i; *first_seq (if not NULL) gets that first seq (-1 when
 * k == 0).  Returns k, or -1 with err filled for an unknown id, n < 0, or a
 * frame whose nvalues differs from ncols (dst is then left untouched). */
int pnb_ring_copy_last(const pnb_ring *r, int avatar_id, int n, float *dst, int ncols,
                       int64_t *first_seq, pnb_err *err);

#endif
