/* The frame ring (see ring.h).
 *
 * Layout: one block of entries (max_avatars, capacity) and one block of
 * floats (max_avatars, capacity, max_values), both taken and touched at
 * create so that no append ever allocates or page-faults on first use.
 * Avatar a's frame seq lives in slot seq % capacity of its own stripe, so
 * append and get are O(1) with no search.
 */
#include "src/splice/ring.h"

#include <stdlib.h>
#include <string.h>

typedef struct ring_avatar {
    char name[PNB_RING_NAME_MAX];
    int in_use;              /* 0 once released, until a new name takes the id */
    int64_t next_seq;        /* frames ever appended = seq of the next one */
    pnb_ring_entry *entries; /* (capacity), a stripe of pnb_ring.entries */
    float *values;           /* (capacity, max_values), a stripe of pnb_ring.values */
} ring_avatar;

struct pnb_ring {
    int max_avatars, capacity, max_values;
    int navatars;            /* avatars[0 .. navatars-1] were handed out (some released) */
    ring_avatar *avatars;    /* (max_avatars) */
    pnb_ring_entry *entries; /* (max_avatars, capacity) */
    float *values;           /* (max_avatars, capacity, max_values) */
};

/* a * b * c * size without overflowing size_t, or 0 when it would. */
static size_t checked_size(size_t a, size_t b, size_t c, size_t size)
{
    size_t n = a;
    if (b && n > SIZE_MAX / b) return 0;
    n *= b;
    if (c && n > SIZE_MAX / c) return 0;
    n *= c;
    if (size && n > SIZE_MAX / size) return 0;
    return n * size;
}

/* One volatile store per 4 KiB page (the smallest page Linux uses). */
static void touch_pages(void *p, size_t n)
{
    volatile unsigned char *b = p;
    for (size_t i = 0; i < n; i += 4096) b[i] = 0;
}

pnb_ring *pnb_ring_create(int max_avatars, int capacity_frames, int max_values, pnb_err *err)
{
    if (max_avatars < 1 || max_avatars > PNB_RING_MAX_AVATARS) {
        pnb_err_set(err, "ring: max avatars %d outside 1..%d", max_avatars, PNB_RING_MAX_AVATARS);
        return NULL;
    }
    if (capacity_frames < 1 || capacity_frames > PNB_RING_MAX_CAPACITY) {
        pnb_err_set(err, "ring: capacity %d frames outside 1..%d", capacity_frames,
                    PNB_RING_MAX_CAPACITY);
        return NULL;
    }
    if (max_values < 1 || max_values > PNB_RING_MAX_VALUES) {
        pnb_err_set(err, "ring: max values %d outside 1..%d", max_values, PNB_RING_MAX_VALUES);
        return NULL;
    }
    size_t na = (size_t)max_avatars, cap = (size_t)capacity_frames, nv = (size_t)max_values;
    size_t entry_bytes = checked_size(na, cap, 1, sizeof(pnb_ring_entry));
    size_t value_bytes = checked_size(na, cap, nv, sizeof(float));
    if (!entry_bytes || !value_bytes || entry_bytes > PNB_RING_MAX_BYTES ||
        value_bytes > PNB_RING_MAX_BYTES - entry_bytes) {
        pnb_err_set(err, "ring: %d avatars x %d frames x %d values needs more than the "
                    "%llu MiB allowed", max_avatars, capacity_frames, max_values,
                    (unsigned long long)(PNB_RING_MAX_BYTES >> 20));
        return NULL;
    }

    pnb_ring *r = calloc(1, sizeof *r);
    if (!r) goto fail;
    r->max_avatars = max_avatars;
    r->capacity = capacity_frames;
    r->max_values = max_values;
    r->avatars = calloc(na, sizeof *r->avatars);
    r->entries = malloc(entry_bytes);
    r->values = malloc(value_bytes);
    if (!r->avatars || !r->entries || !r->values) goto fail;
    /* Writing every page now maps the pages now, not during a live show.
     * The stores are volatile: a plain malloc + memset(0) is folded into a
     * calloc by the compiler, which leaves the pages unmapped. */
    memset(r->values, 0, value_bytes);
    memset(r->entries, 0, entry_bytes);
    touch_pages(r->values, value_bytes);
    touch_pages(r->entries, entry_bytes);
    for (size_t a = 0; a < na; a++) {
        ring_avatar *av = &r->avatars[a];
        av->entries = r->entries + a * cap;
        av->values = r->values + a * cap * nv;
        for (size_t s = 0; s < cap; s++) {
            av->entries[s].seq = -1;
            av->entries[s].values = av->values + s * nv;
        }
    }
    return r;

fail:
    pnb_ring_free(r);
    pnb_err_code(err, PNB_E_NOMEM,
                 "ring: out of memory for %d avatars x %d frames x %d values (%zu bytes)",
                 max_avatars, capacity_frames, max_values, value_bytes + entry_bytes);
    return NULL;
}

void pnb_ring_free(pnb_ring *r)
{
    if (!r) return;
    free(r->values);
    free(r->entries);
    free(r->avatars);
    free(r);
}

int pnb_ring_capacity(const pnb_ring *r) { return r->capacity; }
int pnb_ring_max_values(const pnb_ring *r) { return r->max_values; }
int pnb_ring_max_avatars(const pnb_ring *r) { return r->max_avatars; }
int pnb_ring_avatar_count(const pnb_ring *r) { return r->navatars; }

static const ring_avatar *avatar_at(const pnb_ring *r, int id)
{
    if (!r || id < 0 || id >= r->navatars || !r->avatars[id].in_use) return NULL;
    return &r->avatars[id];
}

int pnb_ring_avatar(pnb_ring *r, const char *name, int create_if_missing, pnb_err *err)
{
    if (!name) return pnb_err_set(err, "ring: avatar name is NULL");
    size_t len = strlen(name);
    if (len >= PNB_RING_NAME_MAX)
        return pnb_err_set(err, "ring: avatar name of %zu bytes is longer than %d", len,
                           PNB_RING_NAME_MAX - 1);
    /* A linear scan: the table is small (8 by default) and this runs once
     * per frame at most, far below the cost of parsing that frame. */
    int free_id = -1;
    for (int i = 0; i < r->navatars; i++) {
        if (!r->avatars[i].in_use) {
            if (free_id < 0) free_id = i;
        } else if (strcmp(r->avatars[i].name, name) == 0) {
            return i;
        }
    }
    if (!create_if_missing) return pnb_err_set(err, "ring: no avatar named \"%s\"", name);
    if (free_id < 0 && r->navatars >= r->max_avatars)
        return pnb_err_set(err, "ring: avatar table full (%d avatars), cannot add \"%s\"",
                           r->max_avatars, name);
    int id = free_id >= 0 ? free_id : r->navatars++;
    ring_avatar *av = &r->avatars[id];
    memcpy(av->name, name, len + 1);
    av->next_seq = 0;
    av->in_use = 1;
    return id;
}

int pnb_ring_release(pnb_ring *r, int avatar_id, pnb_err *err)
{
    if (!avatar_at(r, avatar_id))
        return pnb_err_set(err, "ring: release of unknown avatar id %d", avatar_id);
    ring_avatar *av = &r->avatars[avatar_id];
    av->in_use = 0;
    av->name[0] = 0;
    av->next_seq = 0;
    return 0;
}

const char *pnb_ring_avatar_name(const pnb_ring *r, int avatar_id)
{
    const ring_avatar *av = avatar_at(r, avatar_id);
    return av ? av->name : NULL;
}

int64_t pnb_ring_append(pnb_ring *r, int avatar_id, const pnb_ring_frame *in, pnb_err *err)
{
    if (!avatar_at(r, avatar_id))
        return pnb_err_set(err, "ring: append to unknown avatar id %d", avatar_id);
    if (!in) return pnb_err_set(err, "ring: append of a NULL frame");
    if (in->nvalues < 0 || in->nvalues > r->max_values)
        return pnb_err_set(err, "ring: frame of %d values, the ring holds 0..%d", in->nvalues,
                           r->max_values);
    if (in->nvalues > 0 && !in->values)
        return pnb_err_set(err, "ring: frame of %d values has no values", in->nvalues);

    ring_avatar *av = &r->avatars[avatar_id];
    int64_t seq = av->next_seq;
    size_t slot = (size_t)(seq % r->capacity);
    pnb_ring_entry *e = &av->entries[slot];
    float *dst = av->values + slot * (size_t)r->max_values;
    if (in->nvalues > 0) memcpy(dst, in->values, (size_t)in->nvalues * sizeof(float));
    e->seq = seq;
    e->nvalues = in->nvalues;
    e->avatar_index = in->avatar_index;
    e->frame_index = in->frame_index;
    e->arrival_ns = in->arrival_ns;
    e->flags = in->flags;
    memcpy(e->avatar_name, av->name, sizeof e->avatar_name);
    av->next_seq = seq + 1;
    return seq;
}

int pnb_ring_lookup(const pnb_ring *r, int avatar_id, int64_t seq, const pnb_ring_entry **out)
{
    if (out) *out = NULL;
    const ring_avatar *av = avatar_at(r, avatar_id);
    if (!av) return PNB_RING_NO_AVATAR;
    if (seq >= av->next_seq) return PNB_RING_FUTURE;
    if (seq < 0 || seq < av->next_seq - r->capacity) return PNB_RING_GONE;
    if (out) *out = &av->entries[seq % r->capacity];
    return PNB_RING_OK;
}

const pnb_ring_entry *pnb_ring_get(const pnb_ring *r, int avatar_id, int64_t seq)
{
    const pnb_ring_entry *e;
    return pnb_ring_lookup(r, avatar_id, seq, &e) == PNB_RING_OK ? e : NULL;
}

int64_t pnb_ring_next_seq(const pnb_ring *r, int avatar_id)
{
    const ring_avatar *av = avatar_at(r, avatar_id);
    return av ? av->next_seq : -1;
}

int pnb_ring_count(const pnb_ring *r, int avatar_id)
{
    const ring_avatar *av = avatar_at(r, avatar_id);
    if (!av) return -1;
    return av->next_seq < r->capacity ? (int)av->next_seq : r->capacity;
}

int64_t pnb_ring_newest_seq(const pnb_ring *r, int avatar_id)
{
    const ring_avatar *av = avatar_at(r, avatar_id);
    return av && av->next_seq > 0 ? av->next_seq - 1 : -1;
}

int64_t pnb_ring_oldest_seq(const pnb_ring *r, int avatar_id)
{
    const ring_avatar *av = avatar_at(r, avatar_id);
    if (!av || av->next_seq == 0) return -1;
    return av->next_seq - pnb_ring_count(r, avatar_id);
}

int pnb_ring_last(const pnb_ring *r, int avatar_id, int n, const pnb_ring_entry **out)
{
    const ring_avatar *av = avatar_at(r, avatar_id);
    if (!av || n < 0) return -1;
    int count = pnb_ring_count(r, avatar_id);
    int k = n < count ? n : count;
    int64_t first = av->next_seq - k;
    for (int i = 0; i < k; i++) out[i] = &av->entries[(first + i) % r->capacity];
    return k;
}

int pnb_ring_copy_last(const pnb_ring *r, int avatar_id, int n, float *dst, int ncols,
                       int64_t *first_seq, pnb_err *err)
{
    if (first_seq) *first_seq = -1;
    const ring_avatar *av = avatar_at(r, avatar_id);
    if (!av) return pnb_err_set(err, "ring: copy from unknown avatar id %d", avatar_id);
    if (n < 0) return pnb_err_set(err, "ring: copy of %d frames", n);
    int count = pnb_ring_count(r, avatar_id);
    int k = n < count ? n : count;
    int64_t first = av->next_seq - k;
    /* Check every row before writing any, so a failure leaves dst as it was. */
    for (int i = 0; i < k; i++) {
        const pnb_ring_entry *e = &av->entries[(first + i) % r->capacity];
        if (e->nvalues != ncols)
            return pnb_err_set(err, "ring: avatar \"%s\" frame seq %lld has %d values, not %d",
                               av->name, (long long)e->seq, e->nvalues, ncols);
    }
    for (int i = 0; i < k; i++) {
        const pnb_ring_entry *e = &av->entries[(first + i) % r->capacity];
        if (ncols > 0)
            memcpy(dst + (size_t)i * (size_t)ncols, e->values, (size_t)ncols * sizeof(float));
    }
    if (first_seq && k > 0) *first_seq = first;
    return k;
}
