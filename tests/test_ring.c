/* The frame ring: wrap-around, overwritten and future sequence numbers,
 * independent avatars, a full avatar table, oversize frames, the last-n
 * helpers across the wrap point, and no allocation after create. */
#include "src/splice/ring.h"

#include "tests/support/check.h"

#include <stdint.h>

#if defined(__GLIBC__) && (__GLIBC__ > 2 || (__GLIBC__ == 2 && __GLIBC_MINOR__ >= 33))
#include <malloc.h>
#define HAVE_MALLINFO2 1
#endif

#define MAXV 8

/* The content a frame of (avatar a, seq s) carries, so any mix-up shows. */
static int frame_nvalues(int64_t s) { return 1 + (int)(s % MAXV); }
static float frame_value(int a, int64_t s, int i) { return (float)a * 10000.0f + (float)s + 0.25f * (float)i; }

static pnb_ring_frame make_frame(int a, int64_t s, float *buf)
{
    int n = frame_nvalues(s);
    for (int i = 0; i < n; i++) buf[i] = frame_value(a, s, i);
    pnb_ring_frame f = {
        .values = buf,
        .nvalues = n,
        .avatar_index = 40 + a,
        .frame_index = (uint32_t)(s * 3 + a),
        .arrival_ns = (uint64_t)s * 8333333u + (uint64_t)a,
        .flags = (uint8_t)(s * 7 + a),
    };
    return f;
}

static int64_t append(pnb_ring *r, int id, int a, int64_t s)
{
    float buf[MAXV];
    pnb_ring_frame f = make_frame(a, s, buf);
    pnb_err err = {0};
    int64_t got = pnb_ring_append(r, id, &f, &err);
    CHECK_MSG(got == s, "append avatar %d: seq %lld, wanted %lld (%s)", a, (long long)got,
              (long long)s, err.msg);
    return got;
}

/* Checks that an entry holds exactly what make_frame(a, s) appended. */
static int entry_ok(const pnb_ring_entry *e, int a, int64_t s, const char *name)
{
    if (!e || e->seq != s || e->nvalues != frame_nvalues(s) || e->avatar_index != 40 + a ||
        e->frame_index != (uint32_t)(s * 3 + a) ||
        e->arrival_ns != (uint64_t)s * 8333333u + (uint64_t)a ||
        e->flags != (uint8_t)(s * 7 + a) || strcmp(e->avatar_name, name) != 0)
        return 0;
    for (int i = 0; i < e->nvalues; i++)
        if (e->values[i] != frame_value(a, s, i)) return 0;
    return 1;
}

static void test_create_limits(void)
{
    pnb_err err = {0};
    CHECK(pnb_ring_create(0, 10, 10, &err) == NULL);
    CHECK(strstr(err.msg, "avatars") != NULL);
    CHECK(pnb_ring_create(1, 0, 10, &err) == NULL);
    CHECK(strstr(err.msg, "capacity") != NULL);
    CHECK(pnb_ring_create(1, 10, -1, &err) == NULL);
    CHECK(strstr(err.msg, "values") != NULL);
    CHECK(pnb_ring_create(PNB_RING_MAX_AVATARS + 1, 10, 10, &err) == NULL);
    /* Within each limit but absurd together: refused, not attempted. */
    err.msg[0] = 0;
    CHECK(pnb_ring_create(PNB_RING_MAX_AVATARS, PNB_RING_MAX_CAPACITY, PNB_RING_MAX_VALUES,
                          &err) == NULL);
    CHECK(err.msg[0] != 0);
    pnb_ring_free(NULL);

    /* The daemon's default: 10 s at 120 fps, 8 avatars, 360 values. */
    pnb_ring *r = pnb_ring_create(PNB_RING_DEFAULT_AVATARS, PNB_RING_DEFAULT_SECONDS * 120,
                                  PNB_RING_DEFAULT_VALUES, &err);
    CHECK_MSG(r != NULL, "default ring: %s", err.msg);
    if (!r) return;
    CHECK_INT(pnb_ring_capacity(r), 1200);
    CHECK_INT(pnb_ring_max_values(r), 360);
    CHECK_INT(pnb_ring_max_avatars(r), 8);
    CHECK_INT(pnb_ring_avatar_count(r), 0);
    pnb_ring_free(r);
}

static void test_wrap(void)
{
    const int cap = 16;
    const int64_t total = cap * 7 / 2; /* 3.5x capacity: 56 frames */
    pnb_err err = {0};
    pnb_ring *r = pnb_ring_create(2, cap, MAXV, &err);
    CHECK_MSG(r != NULL, "%s", err.msg);
    if (!r) return;
    int id = pnb_ring_avatar(r, "Avatar00", 1, &err);
    CHECK_INT(id, 0);

    /* Empty: nothing retained, seq 0 is the future. */
    CHECK_INT(pnb_ring_count(r, id), 0);
    CHECK_INT(pnb_ring_newest_seq(r, id), -1);
    CHECK_INT(pnb_ring_oldest_seq(r, id), -1);
    CHECK_INT(pnb_ring_next_seq(r, id), 0);
    CHECK_INT(pnb_ring_lookup(r, id, 0, NULL), PNB_RING_FUTURE);
    CHECK(pnb_ring_get(r, id, 0) == NULL);

    const pnb_ring_entry *held = NULL;
    for (int64_t s = 0; s < total; s++) {
        append(r, id, 0, s);
        /* After every append, the newest is readable and the count right. */
        CHECK_INT(pnb_ring_newest_seq(r, id), s);
        CHECK_INT(pnb_ring_count(r, id), s + 1 < cap ? s + 1 : cap);
        if (s == total - cap) held = pnb_ring_get(r, id, s);
    }
    CHECK_INT(pnb_ring_next_seq(r, id), total);
    CHECK_INT(pnb_ring_newest_seq(r, id), total - 1);
    CHECK_INT(pnb_ring_oldest_seq(r, id), total - cap);
    CHECK_INT(pnb_ring_count(r, id), cap);

    int bad_retained = 0, bad_gone = 0, bad_future = 0;
    for (int64_t s = -3; s < total + 20; s++) {
        const pnb_ring_entry *e = (const pnb_ring_entry *)1;
        int st = pnb_ring_lookup(r, id, s, &e);
        if (s >= total) {
            if (st != PNB_RING_FUTURE || e != NULL || pnb_ring_get(r, id, s)) bad_future++;
        } else if (s < total - cap) {
            if (st != PNB_RING_GONE || e != NULL || pnb_ring_get(r, id, s)) bad_gone++;
        } else {
            if (st != PNB_RING_OK || !entry_ok(e, 0, s, "Avatar00") ||
                pnb_ring_get(r, id, s) != e)
                bad_retained++;
        }
    }
    CHECK_INT(bad_retained, 0);
    CHECK_INT(bad_gone, 0);
    CHECK_INT(bad_future, 0);
    CHECK_INT(pnb_ring_lookup(r, id, INT64_MAX, NULL), PNB_RING_FUTURE);
    CHECK_INT(pnb_ring_lookup(r, id, INT64_MIN, NULL), PNB_RING_GONE);

    /* A held pointer stays valid until its slot is reused, and the reuse
     * shows in its seq. */
    CHECK(held != NULL && entry_ok(held, 0, total - cap, "Avatar00"));
    append(r, id, 0, total);
    CHECK(held != NULL && held->seq == total);
    CHECK_INT(pnb_ring_lookup(r, id, total - cap, NULL), PNB_RING_GONE);

    CHECK_INT(pnb_ring_lookup(r, 5, 0, NULL), PNB_RING_NO_AVATAR);
    CHECK_INT(pnb_ring_lookup(r, -1, 0, NULL), PNB_RING_NO_AVATAR);
    CHECK_INT(pnb_ring_count(r, 1), -1);
    CHECK_INT(pnb_ring_next_seq(r, 1), -1);
    CHECK_INT(pnb_ring_newest_seq(r, 1), -1);
    pnb_ring_free(r);
}

static void test_avatars(void)
{
    pnb_err err = {0};
    pnb_ring *r = pnb_ring_create(3, 10, MAXV, &err);
    CHECK_MSG(r != NULL, "%s", err.msg);
    if (!r) return;
    const char *names[3] = {"Avatar00", "Avatar01", "Performer"};
    int ids[3];
    for (int a = 0; a < 3; a++) {
        ids[a] = pnb_ring_avatar(r, names[a], 1, &err);
        CHECK_INT(ids[a], a);
        CHECK_STR(pnb_ring_avatar_name(r, ids[a]), names[a]);
    }
    /* Found again by name, not added twice. */
    CHECK_INT(pnb_ring_avatar(r, "Avatar01", 1, &err), 1);
    CHECK_INT(pnb_ring_avatar(r, "Avatar01", 0, &err), 1);
    CHECK_INT(pnb_ring_avatar_count(r), 3);

    /* Full table: a fourth name is refused, with a message. */
    err.msg[0] = 0;
    CHECK_INT(pnb_ring_avatar(r, "Avatar03", 1, &err), -1);
    CHECK(strstr(err.msg, "full") != NULL);
    CHECK_INT(pnb_ring_avatar_count(r), 3);
    /* Unknown without create, too long, NULL. */
    err.msg[0] = 0;
    CHECK_INT(pnb_ring_avatar(r, "Nobody", 0, &err), -1);
    CHECK(strstr(err.msg, "Nobody") != NULL);
    char longname[PNB_RING_NAME_MAX + 1];
    memset(longname, 'x', sizeof longname - 1);
    longname[PNB_RING_NAME_MAX] = 0;
    CHECK_INT(pnb_ring_avatar(r, longname, 1, &err), -1);
    CHECK_INT(pnb_ring_avatar(r, NULL, 1, &err), -1);
    CHECK(pnb_ring_avatar_name(r, 3) == NULL);

    /* Interleaved appends of different lengths keep separate sequences:
     * 25, 7 and 0 frames. */
    for (int64_t s = 0; s < 25; s++) {
        append(r, ids[0], 0, s);
        if (s < 7) append(r, ids[1], 1, s);
    }
    CHECK_INT(pnb_ring_next_seq(r, ids[0]), 25);
    CHECK_INT(pnb_ring_next_seq(r, ids[1]), 7);
    CHECK_INT(pnb_ring_next_seq(r, ids[2]), 0);
    CHECK_INT(pnb_ring_count(r, ids[0]), 10);
    CHECK_INT(pnb_ring_count(r, ids[1]), 7);
    CHECK_INT(pnb_ring_count(r, ids[2]), 0);
    CHECK_INT(pnb_ring_oldest_seq(r, ids[0]), 15);
    CHECK_INT(pnb_ring_oldest_seq(r, ids[1]), 0);
    for (int64_t s = 15; s < 25; s++)
        CHECK_MSG(entry_ok(pnb_ring_get(r, ids[0], s), 0, s, "Avatar00"), "A0 seq %lld",
                  (long long)s);
    for (int64_t s = 0; s < 7; s++)
        CHECK_MSG(entry_ok(pnb_ring_get(r, ids[1], s), 1, s, "Avatar01"), "A1 seq %lld",
                  (long long)s);
    CHECK_INT(pnb_ring_lookup(r, ids[1], 7, NULL), PNB_RING_FUTURE);
    CHECK_INT(pnb_ring_lookup(r, ids[2], 0, NULL), PNB_RING_FUTURE);
    CHECK_INT(pnb_ring_lookup(r, ids[0], 14, NULL), PNB_RING_GONE);

    /* Released: the name and frames are gone, the id is free, and the next
     * new name takes it with a sequence of its own; the others keep theirs. */
    CHECK_INT(pnb_ring_release(r, ids[1], &err), 0);
    CHECK(pnb_ring_avatar_name(r, ids[1]) == NULL);
    CHECK_INT(pnb_ring_avatar(r, "Avatar01", 0, &err), -1);
    CHECK_INT(pnb_ring_lookup(r, ids[1], 0, NULL), PNB_RING_NO_AVATAR);
    CHECK_INT(pnb_ring_release(r, ids[1], &err), -1);
    CHECK(pnb_ring_append(r, ids[1], &(pnb_ring_frame){NULL, 0, 0, 0, 0, 0}, &err) < 0);
    CHECK_INT(pnb_ring_avatar(r, "Second", 1, &err), ids[1]);
    CHECK_STR(pnb_ring_avatar_name(r, ids[1]), "Second");
    CHECK_INT(pnb_ring_next_seq(r, ids[1]), 0);
    append(r, ids[1], 1, 0);
    CHECK_MSG(entry_ok(pnb_ring_get(r, ids[1], 0), 1, 0, "Second"), "the new avatar's frame");
    CHECK_INT(pnb_ring_next_seq(r, ids[0]), 25);
    CHECK_INT(pnb_ring_avatar_count(r), 3);
    pnb_ring_free(r);
}

static void test_bad_frames(void)
{
    pnb_err err = {0};
    pnb_ring *r = pnb_ring_create(1, 4, MAXV, &err);
    CHECK_MSG(r != NULL, "%s", err.msg);
    if (!r) return;
    int id = pnb_ring_avatar(r, "A", 1, &err);
    float buf[MAXV + 1] = {0};
    pnb_ring_frame f = {.values = buf, .nvalues = MAXV + 1};
    err.msg[0] = 0;
    CHECK_INT(pnb_ring_append(r, id, &f, &err), -1);
    CHECK(strstr(err.msg, "9 values") != NULL);
    f.nvalues = -1;
    CHECK_INT(pnb_ring_append(r, id, &f, &err), -1);
    f.nvalues = 2;
    f.values = NULL;
    CHECK_INT(pnb_ring_append(r, id, &f, &err), -1);
    CHECK_INT(pnb_ring_append(r, id, NULL, &err), -1);
    CHECK_INT(pnb_ring_append(r, id + 1, &f, &err), -1);
    /* Nothing was consumed by the failures. */
    CHECK_INT(pnb_ring_next_seq(r, id), 0);

    /* Exactly max_values, and zero values, are fine. */
    for (int i = 0; i < MAXV; i++) buf[i] = (float)i * 1.5f;
    f.values = buf;
    f.nvalues = MAXV;
    CHECK_INT(pnb_ring_append(r, id, &f, &err), 0);
    f.nvalues = 0;
    f.values = NULL;
    CHECK_INT(pnb_ring_append(r, id, &f, &err), 1);
    const pnb_ring_entry *e = pnb_ring_get(r, id, 0);
    CHECK(e && e->nvalues == MAXV && e->values[MAXV - 1] == (float)(MAXV - 1) * 1.5f);
    e = pnb_ring_get(r, id, 1);
    CHECK(e && e->nvalues == 0);
    pnb_ring_free(r);
}

static void test_last_n(void)
{
    const int cap = 16;
    pnb_err err = {0};
    pnb_ring *r = pnb_ring_create(1, cap, MAXV, &err);
    CHECK_MSG(r != NULL, "%s", err.msg);
    if (!r) return;
    int id = pnb_ring_avatar(r, "Avatar00", 1, &err);
    float dst[2 * 16 * MAXV];
    const pnb_ring_entry *out[32];
    int64_t first = 0;

    CHECK_INT(pnb_ring_copy_last(r, id, 4, dst, 3, &first, &err), 0);
    CHECK_INT(first, -1);
    CHECK_INT(pnb_ring_last(r, id, 4, out), 0);

    /* Fixed-width frames (what the splicer copies): 5 values each. */
    float buf[MAXV];
    for (int64_t s = 0; s < 21; s++) {
        for (int i = 0; i < 5; i++) buf[i] = frame_value(0, s, i);
        pnb_ring_frame f = {.values = buf, .nvalues = 5, .frame_index = (uint32_t)s};
        CHECK_INT(pnb_ring_append(r, id, &f, &err), s);
        if (s == 5) {
            /* Before the wrap: fewer frames than asked gives what there is. */
            CHECK_INT(pnb_ring_copy_last(r, id, 10, dst, 5, &first, &err), 6);
            CHECK_INT(first, 0);
            CHECK(dst[0] == frame_value(0, 0, 0) && dst[5 * 5 + 4] == frame_value(0, 5, 4));
        }
    }
    /* Seqs 16..20 sit in slots 0..4, so the last 8 (13..20) cross the wrap. */
    memset(dst, 0, sizeof dst);
    CHECK_INT(pnb_ring_copy_last(r, id, 8, dst, 5, &first, &err), 8);
    CHECK_INT(first, 13);
    int bad = 0;
    for (int row = 0; row < 8; row++)
        for (int i = 0; i < 5; i++)
            if (dst[row * 5 + i] != frame_value(0, 13 + row, i)) bad++;
    CHECK_INT(bad, 0);
    CHECK(dst[8 * 5] == 0.0f); /* nothing written past k rows */

    CHECK_INT(pnb_ring_last(r, id, 8, out), 8);
    bad = 0;
    for (int i = 0; i < 8; i++)
        if (out[i]->seq != 13 + i || out[i]->frame_index != (uint32_t)(13 + i)) bad++;
    CHECK_INT(bad, 0);

    /* Asking for more than is retained gives the whole ring, oldest first. */
    CHECK_INT(pnb_ring_last(r, id, 32, out), cap);
    CHECK_INT(out[0]->seq, 21 - cap);
    CHECK_INT(out[cap - 1]->seq, 20);
    CHECK_INT(pnb_ring_copy_last(r, id, 32, dst, 5, &first, &err), cap);
    CHECK_INT(first, 21 - cap);
    CHECK(dst[(cap - 1) * 5 + 4] == frame_value(0, 20, 4));
    CHECK_INT(pnb_ring_copy_last(r, id, 0, dst, 5, &first, &err), 0);

    /* A frame of another width among the last n: refused, dst untouched. */
    buf[0] = 99.0f;
    pnb_ring_frame odd = {.values = buf, .nvalues = 3};
    CHECK_INT(pnb_ring_append(r, id, &odd, &err), 21);
    memset(dst, 0, sizeof dst);
    err.msg[0] = 0;
    CHECK_INT(pnb_ring_copy_last(r, id, 4, dst, 5, &first, &err), -1);
    CHECK(strstr(err.msg, "seq 21") != NULL);
    CHECK(dst[0] == 0.0f);
    CHECK_INT(first, -1);
    CHECK_INT(pnb_ring_copy_last(r, id, 1, dst, 3, &first, &err), 1);
    CHECK(dst[0] == 99.0f);
    CHECK_INT(pnb_ring_copy_last(r, id + 1, 1, dst, 3, &first, &err), -1);
    CHECK_INT(pnb_ring_copy_last(r, id, -1, dst, 3, &first, &err), -1);
    CHECK_INT(pnb_ring_last(r, id, -1, out), -1);
    pnb_ring_free(r);
}

/* Appends, lookups and copies at steady state leave the heap as it was. */
static void test_no_allocation(void)
{
#ifdef HAVE_MALLINFO2
    pnb_err err = {0};
    pnb_ring *r = pnb_ring_create(PNB_RING_DEFAULT_AVATARS, 1200, PNB_RING_DEFAULT_VALUES, &err);
    CHECK_MSG(r != NULL, "%s", err.msg);
    if (!r) return;
    static float values[PNB_RING_DEFAULT_VALUES], dst[60 * PNB_RING_DEFAULT_VALUES];
    const pnb_ring_entry *out[60];
    int ids[PNB_RING_DEFAULT_AVATARS];
    char name[32];
    for (int a = 0; a < PNB_RING_DEFAULT_AVATARS; a++) {
        snprintf(name, sizeof name, "Avatar%02d", a);
        ids[a] = pnb_ring_avatar(r, name, 1, &err);
    }
    size_t before = mallinfo2().uordblks;
    int bad = 0;
    for (int64_t s = 0; s < 5000; s++) {
        for (int a = 0; a < PNB_RING_DEFAULT_AVATARS; a++) {
            values[0] = (float)s;
            pnb_ring_frame f = {.values = values, .nvalues = 354, .arrival_ns = (uint64_t)s};
            if (pnb_ring_append(r, ids[a], &f, &err) != s) bad++;
            const pnb_ring_entry *e = pnb_ring_get(r, ids[a], s > 1199 ? s - 1199 : 0);
            if (!e) bad++;
        }
        if (s % 100 == 99) {
            if (pnb_ring_copy_last(r, ids[s % 8], 60, dst, 354, NULL, &err) != 60) bad++;
            if (pnb_ring_last(r, ids[s % 8], 60, out) != 60) bad++;
            if (pnb_ring_avatar(r, "Avatar03", 1, &err) != 3) bad++;
        }
    }
    size_t after = mallinfo2().uordblks;
    CHECK_INT(bad, 0);
    CHECK_INT(after, before);
    pnb_ring_free(r);
#else
    printf("note: mallinfo2 unavailable, allocation check skipped\n");
#endif
}

int main(void)
{
    test_create_limits();
    test_wrap();
    test_avatars();
    test_bad_frames();
    test_last_n();
    test_no_allocation();
    return check_summary("test_ring");
}
