/* Axis Neuron wire codecs: every format and value count, round trips,
 * chunking, resync, rejection, the buffer cap, terminators, avatars, raw
 * bytes, header details, names, the float parser and formatter, and the
 * absence of allocation while decoding. */
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "src/axis.h"
#include "tests/check.h"

/* Counting allocator: interposes malloc so that a test can prove the decode
 * path allocates nothing.  Not under AddressSanitizer, which owns malloc. */
#if defined(__GLIBC__) && !defined(__SANITIZE_ADDRESS__)
#define HAVE_ALLOC_COUNT 1
extern void *__libc_malloc(size_t n);
extern void *__libc_calloc(size_t a, size_t b);
extern void *__libc_realloc(void *p, size_t n);
static unsigned long alloc_calls;
void *malloc(size_t n) { alloc_calls++; return __libc_malloc(n); }
void *calloc(size_t a, size_t b) { alloc_calls++; return __libc_calloc(a, b); }
void *realloc(void *p, size_t n) { alloc_calls++; return __libc_realloc(p, n); }
#else
#define HAVE_ALLOC_COUNT 0
static unsigned long alloc_calls;
#endif

static uint64_t rng_next(uint64_t *s)
{
    uint64_t z = (*s += 0x9E3779B97F4A7C15ull);
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
    return z ^ (z >> 31);
}
static double rng_unit(uint64_t *s) { return (double)(rng_next(s) >> 11) * 0x1p-53; }
static size_t rng_range(uint64_t *s, size_t lo, size_t hi) /* inclusive */
{
    return lo + (size_t)(rng_next(s) % (hi - lo + 1));
}

/* A value as Axis prints it: cm for positions, degrees for angles, with 2..6
 * decimals. */
static float realistic_value(uint64_t *s, int is_pos)
{
    double span = is_pos ? 300.0 : 180.0;
    int dec = (int)rng_range(s, 2, 6);
    double scale = pow(10.0, dec);
    double v = round((rng_unit(s) * 2 - 1) * span * scale) / scale;
    return (float)v;
}

/* ---- expected frames and stream building ------------------------------ */

typedef struct tframe {
    pnb_axis_format fmt;
    uint32_t idx;
    char name[PNB_AXIS_NAME_MAX];
    int disp, ref, n, digits;
    uint32_t fi;             /* FrameIndex written (current binary) */
    float v[360];            /* what was encoded */
    float expect[360];       /* what decoding must give (text: the printed value) */
    size_t off, len;         /* raw span in the stream */
} tframe;

static const struct { uint32_t idx; const char *name; } avatars[3] = {
    {0, "Avatar00"}, {1, "Performer_B"}, {7, "Third-Suit_with_31_bytes_name_x"},
};

static void fill_frame(tframe *t, uint64_t *s, pnb_axis_format fmt, int disp, int ref)
{
    int a = (int)rng_range(s, 0, 2);
    memset(t, 0, sizeof *t);
    t->fmt = fmt;
    t->idx = avatars[a].idx;
    snprintf(t->name, sizeof t->name, "%s", avatars[a].name);
    t->disp = disp;
    t->ref = ref;
    t->n = pnb_axis_layout_count(disp, ref);
    t->digits = (rng_next(s) & 3) == 0 ? 9 : PNB_AXIS_DEFAULT_DIGITS;
    for (int i = 0; i < t->n; i++) t->v[i] = realistic_value(s, i < 3 || (disp && i % 6 < 3));
    for (int i = 0; i < t->n; i++) {
        if (fmt == PNB_AXIS_TEXT) {
            char tmp[32];
            int l = pnb_axis_format_float(tmp, t->v[i], t->digits);
            tmp[l] = 0;
            t->expect[i] = strtof(tmp, NULL);
        } else {
            t->expect[i] = t->v[i];
        }
    }
}

static pnb_axis_frame as_frame(const tframe *t)
{
    pnb_axis_frame f = {0};
    f.avatar_index = t->idx;
    snprintf(f.avatar_name, sizeof f.avatar_name, "%s", t->name);
    f.with_disp = t->disp;
    f.with_reference = t->ref;
    f.nvalues = t->n;
    f.values = t->v;
    return f;
}

/* Random garbage with no whitespace or NUL (so every byte counts as
 * skipped) whose last byte is not a digit (so it cannot glue onto a
 * following IDX). */
static size_t make_garbage(uint64_t *s, uint8_t *o, size_t maxlen)
{
    size_t n = rng_range(s, 1, maxlen);
    for (size_t i = 0; i < n; i++) {
        uint8_t c;
        do c = (uint8_t)rng_next(s);
        while (c == 0 || c == ' ' || (c >= '\t' && c <= '\r') ||
               (i == n - 1 && c >= '0' && c <= '9'));
        o[i] = c;
    }
    return n;
}

/* Encodes frames into out with varied terminators and optional garbage in
 * between; records each frame's raw span.  Returns the stream length. */
static size_t build_stream(tframe *fr, int nf, uint8_t *out, size_t cap, uint64_t *s,
                           int garbage, uint64_t *garbage_bytes)
{
    pnb_axis_encoder text, bin, old;
    pnb_axis_encoder_init(&text, PNB_AXIS_TEXT);
    pnb_axis_encoder_init(&bin, PNB_AXIS_BINARY);
    pnb_axis_encoder_init(&old, PNB_AXIS_BINARY_OLD);
    bin.frame_index = 1000;
    size_t o = 0;
    *garbage_bytes = 0;
    static const char *const terms[] = {"\r\n", "\n", "\r", "", "\0", " \r\n", "\r\n\0"};
    for (int k = 0; k < nf; k++) {
        if (garbage && (rng_next(s) & 1)) {
            size_t g = make_garbage(s, out + o, 40);
            o += g;
            *garbage_bytes += g;
        }
        tframe *t = &fr[k];
        pnb_axis_frame f = as_frame(t);
        pnb_axis_encoder *e = t->fmt == PNB_AXIS_TEXT ? &text : t->fmt == PNB_AXIS_BINARY ? &bin : &old;
        e->term = PNB_AXIS_TERM_NONE;
        e->digits = t->digits;
        t->fi = t->fmt == PNB_AXIS_BINARY ? bin.frame_index : 0;
        long l = pnb_axis_encode(e, &f, out + o, cap - o);
        if (l < 0) {
            CHECK_FAIL_AT("encode frame %d failed", k);
            return o;
        }
        t->off = o;
        t->len = (size_t)l;
        o += (size_t)l;
        if (t->fmt == PNB_AXIS_TEXT) {
            int ti = (int)rng_range(s, 0, PNB_ARRAY_LEN(terms) - 1);
            size_t tl = ti == 4 ? 1 : ti == 6 ? 3 : strlen(terms[ti]);
            memcpy(out + o, terms[ti], tl);
            o += tl;
        }
    }
    return o;
}

/* ---- decoding with a chunker and comparing --------------------------- */

typedef struct run_result {
    int frames, mismatches;
    char first_bad[200];
} run_result;

static void note_bad(run_result *r, const char *what, int k)
{
    if (r->mismatches++ == 0) snprintf(r->first_bad, sizeof r->first_bad, "frame %d: %s", k, what);
}

static void compare_frame(run_result *r, const pnb_axis_frame *f, const tframe *t,
                          const uint8_t *stream, int k)
{
    if (f->format != t->fmt) note_bad(r, "format", k);
    else if (f->avatar_index != t->idx) note_bad(r, "avatar index", k);
    else if (strcmp(f->avatar_name, t->name)) note_bad(r, "avatar name", k);
    else if (f->nvalues != t->n) note_bad(r, "value count", k);
    else if (f->with_disp != t->disp || f->with_reference != t->ref) note_bad(r, "flags", k);
    else if (f->has_frame_index != (t->fmt == PNB_AXIS_BINARY) || f->frame_index != t->fi)
        note_bad(r, "frame index", k);
    else if (memcmp(f->values, t->expect, (size_t)t->n * sizeof(float)))
        note_bad(r, "values", k);
    else if (f->raw_len != t->len || memcmp(f->raw, stream + t->off, t->len))
        note_bad(r, "raw bytes", k);
}

/* chunk == 0: random sizes 1..4000 from seed; else fixed size.  Each chunk
 * is copied to a scratch buffer that is scribbled over once drained, so a
 * decoder that kept a pointer into an old chunk would be caught. */
static run_result decode_stream(pnb_axis_decoder *d, const uint8_t *stream, size_t n,
                                size_t chunk, uint64_t seed, const tframe *exp, int nexp)
{
    run_result r = {0};
    uint8_t *scratch = malloc(4000);
    size_t pos = 0;
    while (pos < n) {
        size_t c = chunk ? chunk : rng_range(&seed, 1, 4000);
        if (c > n - pos) c = n - pos;
        const uint8_t *src = stream + pos;
        if (c <= 4000) {
            memcpy(scratch, src, c);
            src = scratch;
        }
        pnb_axis_decoder_feed(d, src, c, NULL);
        pnb_axis_frame f;
        while (pnb_axis_decoder_next(d, &f) == 1) {
            if (r.frames < nexp) compare_frame(&r, &f, &exp[r.frames], stream, r.frames);
            r.frames++;
        }
        if (c <= 4000) memset(scratch, 0xEE, c);
        pos += c;
    }
    free(scratch);
    return r;
}

static pnb_axis_decoder *new_decoder(void)
{
    pnb_err err = {{0}};
    pnb_axis_decoder *d = pnb_axis_decoder_create(NULL, &err);
    CHECK_MSG(d != NULL, "create: %s", err.msg);
    return d;
}

#define CHECK_RUN(r, nexp, label)                                                 \
    do {                                                                          \
        CHECK_MSG((r).frames == (nexp), "%s: %d frames, expected %d", label,      \
                  (r).frames, (int)(nexp));                                       \
        CHECK_MSG((r).mismatches == 0, "%s: %d mismatches, first %s", label,      \
                  (r).mismatches, (r).first_bad);                                 \
    } while (0)

/* ---- the tests --------------------------------------------------------- */

static void test_formats_and_counts(void)
{
    uint64_t s = 1;
    static tframe fr[12];
    static uint8_t buf[64 * 1024];
    int k = 0;
    for (int fmt = 0; fmt < 3; fmt++)
        for (int disp = 0; disp <= 1; disp++)
            for (int ref = 0; ref <= 1; ref++) fill_frame(&fr[k++], &s, (pnb_axis_format)fmt, disp, ref);
    uint64_t g;
    size_t n = build_stream(fr, 12, buf, sizeof buf, &s, 0, &g);
    for (int i = 0; i < 12; i++) {
        /* One frame per decoder, whole: every format x count on its own. */
        pnb_axis_decoder *d = new_decoder();
        run_result r = decode_stream(d, buf + fr[i].off, fr[i].len, fr[i].len, 0, NULL, 0);
        CHECK_INT(r.frames, 1);
        pnb_axis_decoder_destroy(d);
    }
    pnb_axis_decoder *d = new_decoder();
    run_result r = decode_stream(d, buf, n, n, 0, fr, 12);
    CHECK_RUN(r, 12, "all formats and counts");
    CHECK_INT(pnb_axis_decoder_stats(d)->skipped_bytes, 0);
    CHECK_INT(pnb_axis_decoder_stats(d)->text_frames, 4);
    CHECK_INT(pnb_axis_decoder_stats(d)->binary_frames, 8);
    pnb_axis_decoder_destroy(d);

    /* Binary is bit-exact, text within the printed precision. */
    for (int i = 0; i < 12; i++) {
        double tol = fr[i].fmt == PNB_AXIS_TEXT ? 0.5 * pow(10.0, 1 - fr[i].digits) : 0;
        int bad = 0;
        for (int j = 0; j < fr[i].n; j++) {
            double a = fr[i].v[j], b = fr[i].expect[j];
            if (fabs(a - b) > tol * fabs(a) * (1 + 1e-9)) bad++;
        }
        CHECK_MSG(bad == 0, "frame %d (%s): %d values off by more than %g relative", i,
                  pnb_axis_format_name(fr[i].fmt), bad, tol);
    }
}

typedef struct push_ctx {
    const tframe *exp;
    const uint8_t *stream;
    int nexp;
    run_result r;
    int stop_after;
} push_ctx;

static int push_cb(void *user, const pnb_axis_frame *f)
{
    push_ctx *c = user;
    if (c->r.frames < c->nexp) compare_frame(&c->r, f, &c->exp[c->r.frames], c->stream, c->r.frames);
    c->r.frames++;
    return c->stop_after >= 0 && c->r.frames >= c->stop_after;
}

static void test_chunking(void)
{
    enum { NF = 240 };
    tframe *fr = malloc(NF * sizeof *fr);
    size_t cap = 2u << 20;
    uint8_t *buf = malloc(cap);
    uint64_t s = 42, g;
    for (int k = 0; k < NF; k++)
        fill_frame(&fr[k], &s, (pnb_axis_format)rng_range(&s, 0, 2), (int)(rng_next(&s) & 1),
                   (int)(rng_next(&s) & 1));
    size_t n = build_stream(fr, NF, buf, cap, &s, 0, &g);
    static const size_t sizes[] = {1, 2, 3, 7, 63, 64, 65, 1500, 4096, 0};
    for (size_t i = 0; i < PNB_ARRAY_LEN(sizes); i++) {
        pnb_axis_decoder *d = new_decoder();
        size_t c = sizes[i] ? sizes[i] : n;
        run_result r = decode_stream(d, buf, n, c, 0, fr, NF);
        char label[64];
        snprintf(label, sizeof label, "chunks of %zu", c);
        CHECK_RUN(r, NF, label);
        CHECK_INT(pnb_axis_decoder_stats(d)->skipped_bytes, 0);
        CHECK_INT(pnb_axis_decoder_buffered(d), 0);
        pnb_axis_decoder_destroy(d);
    }
    for (uint64_t seed = 1; seed <= 8; seed++) {
        pnb_axis_decoder *d = new_decoder();
        run_result r = decode_stream(d, buf, n, 0, seed, fr, NF);
        CHECK_RUN(r, NF, "random chunks 1..4000");
        pnb_axis_decoder_destroy(d);
    }
    /* The callback form gives the same frames, and can stop early. */
    pnb_axis_decoder *d = new_decoder();
    push_ctx pc = {fr, buf, NF, {0}, -1};
    long got = pnb_axis_decoder_push(d, buf, n, push_cb, &pc, NULL);
    CHECK_INT(got, NF);
    CHECK_RUN(pc.r, NF, "push");
    pnb_axis_decoder_destroy(d);
    d = new_decoder();
    push_ctx stop = {fr, buf, NF, {0}, 5};
    CHECK_INT(pnb_axis_decoder_push(d, buf, n, push_cb, &stop, NULL), 5);
    pnb_err err = {{0}};
    CHECK_INT(pnb_axis_decoder_feed(d, buf, n, &err), -1); /* not drained */
    pnb_axis_frame f;
    while (pnb_axis_decoder_next(d, &f) == 1) {
        compare_frame(&stop.r, &f, &fr[stop.r.frames], buf, stop.r.frames);
        stop.r.frames++;
    }
    CHECK_RUN(stop.r, NF, "push stopped, then next");
    CHECK_INT(pnb_axis_decoder_feed(d, buf, 0, &err), 0);
    pnb_axis_decoder_destroy(d);
    free(fr);
    free(buf);
}


static void test_garbage_resync(void)
{
    enum { NF = 200 };
    tframe *fr = malloc(NF * sizeof *fr);
    size_t cap = 2u << 20;
    uint8_t *buf = malloc(cap);
    uint64_t s = 7, garbage;
    for (int k = 0; k < NF; k++)
        fill_frame(&fr[k], &s, (pnb_axis_format)rng_range(&s, 0, 2), (int)(rng_next(&s) & 1),
                   (int)(rng_next(&s) & 1));
    size_t n = build_stream(fr, NF, buf, cap, &s, 1, &garbage);
    CHECK(garbage > 1000);
    for (uint64_t seed = 0; seed <= 4; seed++) {
        pnb_axis_decoder *d = new_decoder();
        run_result r = decode_stream(d, buf, n, seed ? 0 : n, seed, fr, NF);
        CHECK_RUN(r, NF, "garbage between frames");
        CHECK_INT(pnb_axis_decoder_stats(d)->skipped_bytes, garbage);
        CHECK_INT(pnb_axis_decoder_stats(d)->rejected_frames, 0);
        CHECK_INT(pnb_axis_decoder_stats(d)->bytes_in, n);
        pnb_axis_decoder_destroy(d);
    }
    free(fr);
    free(buf);
}

/* A frame cut short (a reconnect, a lost tail) followed by good frames. */
static void test_truncated_frames(void)
{
    static tframe fr[4];
    static uint8_t buf[32 * 1024], in[40 * 1024];
    uint64_t s = 9, g;
    fill_frame(&fr[0], &s, PNB_AXIS_TEXT, 1, 0);
    fill_frame(&fr[1], &s, PNB_AXIS_TEXT, 1, 0);
    fill_frame(&fr[2], &s, PNB_AXIS_BINARY, 1, 0);
    fill_frame(&fr[3], &s, PNB_AXIS_BINARY, 1, 0);
    build_stream(fr, 4, buf, sizeof buf, &s, 0, &g);
    /* text: half of frame 0, CRLF, then frame 1 whole. */
    size_t cut = fr[0].len / 2;
    while (buf[fr[0].off + cut] != ' ') cut++;
    size_t n = 0;
    memcpy(in, buf + fr[0].off, cut);
    n += cut;
    memcpy(in + n, "\r\n", 2);
    n += 2;
    tframe want = fr[1];
    want.off = n;
    memcpy(in + n, buf + fr[1].off, fr[1].len);
    n += fr[1].len;
    uint64_t nonsep = 0;
    for (size_t i = 0; i < cut; i++) nonsep += buf[fr[0].off + i] != ' ';
    for (size_t c = 1; c <= 4096; c = c * 3 + 1) {
        pnb_axis_decoder *d = new_decoder();
        run_result r = decode_stream(d, in, n, c, 0, &want, 1);
        CHECK_RUN(r, 1, "truncated text then a frame");
        CHECK_INT(pnb_axis_decoder_stats(d)->skipped_bytes, nonsep);
        pnb_axis_decoder_destroy(d);
    }
    /* binary: frame 2 loses its tail and frame 3 follows.  The decoder sees
     * frame 3's header inside frame 2's payload and resyncs there. */
    static tframe want2[2];
    n = 500;
    memcpy(in, buf + fr[2].off, n);
    for (int k = 0; k < 2; k++) {
        want2[k] = fr[3];
        want2[k].off = n;
        memcpy(in + n, buf + fr[3].off, fr[3].len);
        n += fr[3].len;
    }
    nonsep = 0;
    for (size_t i = 0; i < 500; i++) nonsep += in[i] != 0 && in[i] != ' ' && (in[i] < 9 || in[i] > 13);
    for (size_t c = 1; c <= 4096; c = c * 4 + 1) {
        pnb_axis_decoder *d = new_decoder();
        run_result r = decode_stream(d, in, n, c, 0, want2, 2);
        CHECK_RUN(r, 2, "truncated binary, then frames");
        CHECK_INT(pnb_axis_decoder_stats(d)->skipped_bytes, nonsep);
        pnb_axis_decoder_destroy(d);
    }
}

static void test_rejects(void)
{
    static tframe fr[3];
    static uint8_t buf[64 * 1024];
    uint64_t s = 11;
    pnb_axis_encoder te, be;
    pnb_axis_encoder_init(&te, PNB_AXIS_TEXT);
    pnb_axis_encoder_init(&be, PNB_AXIS_BINARY);
    fill_frame(&fr[0], &s, PNB_AXIS_TEXT, 0, 0);
    fill_frame(&fr[1], &s, PNB_AXIS_TEXT, 0, 0);
    fill_frame(&fr[2], &s, PNB_AXIS_TEXT, 1, 1);
    size_t n = 0;
    /* 181 text values, 200 binary values, 354 binary values with flags 0/0,
     * each followed by a good frame. */
    pnb_axis_frame f = as_frame(&fr[0]);
    f.nvalues = 181;
    long l = pnb_axis_encode(&te, &f, buf + n, sizeof buf - n);
    size_t rej_bytes = (size_t)l - 2; /* without CRLF */
    n += (size_t)l;
    fr[1].off = n;
    f = as_frame(&fr[1]);
    te.term = PNB_AXIS_TERM_NONE;
    te.digits = fr[1].digits;
    l = pnb_axis_encode(&te, &f, buf + n, sizeof buf - n);
    fr[1].len = (size_t)l;
    n += (size_t)l;
    f = as_frame(&fr[0]);
    f.nvalues = 200;
    l = pnb_axis_encode(&be, &f, buf + n, sizeof buf - n);
    rej_bytes += (size_t)l;
    n += (size_t)l;
    f.nvalues = 354;
    l = pnb_axis_encode(&be, &f, buf + n, sizeof buf - n);
    rej_bytes += (size_t)l;
    n += (size_t)l;
    fr[2].off = n;
    f = as_frame(&fr[2]);
    te.digits = fr[2].digits;
    l = pnb_axis_encode(&te, &f, buf + n, sizeof buf - n);
    fr[2].len = (size_t)l;
    n += (size_t)l;
    static const size_t sizes[] = {1, 5, 64, 100, 1500, 70000};
    for (size_t i = 0; i < PNB_ARRAY_LEN(sizes); i++) {
        pnb_axis_decoder *d = new_decoder();
        run_result r = decode_stream(d, buf, n, sizes[i], 0, &fr[1], 2);
        CHECK_RUN(r, 2, "rejected frames skipped");
        CHECK_INT(pnb_axis_decoder_stats(d)->rejected_frames, 3);
        CHECK_INT(pnb_axis_decoder_stats(d)->rejected_bytes, rej_bytes);
        CHECK_INT(pnb_axis_decoder_stats(d)->skipped_bytes, 0);
        pnb_axis_decoder_destroy(d);
    }
    /* Registering a count makes such frames acceptable. */
    pnb_err err = {{0}};
    pnb_axis_decoder *d = new_decoder();
    CHECK_INT(pnb_axis_decoder_accept(d, 181, 0, 0, &err), 0);
    CHECK_INT(pnb_axis_decoder_accept(d, 200, 0, 0, &err), 0);
    CHECK_INT(pnb_axis_decoder_accept(d, 0, 0, 0, &err), -1);
    CHECK_INT(pnb_axis_decoder_accept(d, 70000, 0, 0, &err), -1);
    run_result r = decode_stream(d, buf, n, 1500, 0, NULL, 0);
    CHECK_INT(r.frames, 4);
    CHECK_INT(pnb_axis_decoder_stats(d)->rejected_frames, 1);
    pnb_axis_decoder_destroy(d);
    /* An empty table rejects everything. */
    pnb_axis_decoder_opts o = {0};
    o.no_default_counts = 1;
    d = pnb_axis_decoder_create(&o, &err);
    r = decode_stream(d, buf, n, 1500, 0, NULL, 0);
    CHECK_INT(r.frames, 0);
    CHECK_INT(pnb_axis_decoder_stats(d)->rejected_frames, 5);
    pnb_axis_decoder_destroy(d);
}

/* A skeleton's own counts: 3 joints, root 6 channels, others 3. */
static void test_accept_skeleton(void)
{
    pnb_joint j[3];
    memset(j, 0, sizeof j);
    j[0].parent = -1;
    j[0].nch = 6;
    for (int c = 0; c < 6; c++) j[0].ch[c] = (uint8_t)c;
    for (int k = 1; k < 3; k++) {
        j[k].parent = k - 1;
        j[k].nch = 3;
        j[k].ch[0] = PNB_CH_ZROT, j[k].ch[1] = PNB_CH_XROT, j[k].ch[2] = PNB_CH_YROT;
    }
    pnb_skeleton sk = {3, 12, j};
    pnb_err err = {{0}};
    pnb_axis_decoder_opts o = {0};
    o.no_default_counts = 1;
    pnb_axis_decoder *d = pnb_axis_decoder_create(&o, &err);
    CHECK_INT(pnb_axis_decoder_accept_skeleton(d, &sk, &err), 0);
    float v[18];
    for (int i = 0; i < 18; i++) v[i] = (float)i * 1.5f;
    pnb_axis_frame f = {0};
    snprintf(f.avatar_name, sizeof f.avatar_name, "Custom");
    f.values = v;
    uint8_t buf[1024];
    pnb_axis_encoder e;
    pnb_axis_encoder_init(&e, PNB_AXIS_TEXT);
    size_t n = 0;
    for (int nv = 12; nv <= 18; nv += 3) {
        f.nvalues = nv;
        n += (size_t)pnb_axis_encode(&e, &f, buf + n, sizeof buf - n);
    }
    pnb_axis_decoder_feed(d, buf, n, NULL);
    pnb_axis_frame g;
    CHECK_INT(pnb_axis_decoder_next(d, &g), 1);
    CHECK_INT(g.nvalues, 12);
    CHECK_INT(g.with_reference, 0);
    CHECK_INT(g.with_disp, 0);
    CHECK_INT(pnb_axis_decoder_next(d, &g), 1);
    CHECK_INT(g.nvalues, 18);
    CHECK_INT(g.with_reference, 1);
    CHECK_NEAR(g.values[17], 25.5, 0);
    CHECK_INT(pnb_axis_decoder_next(d, &g), 0);
    CHECK_INT(pnb_axis_decoder_stats(d)->rejected_frames, 1); /* the 15 */
    pnb_axis_decoder_destroy(d);
}

/* 100 MB of numbers with no "||", fed in 64 KiB chunks generated on the
 * fly: the buffer stays under the cap, nothing is allocated, and a good
 * frame right after it is decoded. */
static void test_huge_line(void)
{
    pnb_axis_decoder *d = new_decoder();
    size_t footprint = pnb_axis_decoder_footprint(d);
    enum { CH = 64 * 1024 };
    static uint8_t chunk[CH];
    static const char tok[] = "12.345 -7.5 0.25 180 ";
    size_t tl = sizeof tok - 1, fill = 0;
    while (fill + tl <= CH) {
        memcpy(chunk + fill, tok, tl);
        fill += tl;
    }
    uint64_t total = 0, nonsep = 0;
    for (size_t i = 0; i < fill; i++) nonsep += chunk[i] != ' ';
    unsigned long allocs = alloc_calls;
    size_t max_buffered = 0;
    int frames = 0;
    pnb_axis_decoder_feed(d, "0 Avatar00 ", 11, NULL);
    pnb_axis_frame f;
    while (pnb_axis_decoder_next(d, &f) == 1) frames++;
    while (total < 100000000ull) {
        pnb_axis_decoder_feed(d, chunk, fill, NULL);
        while (pnb_axis_decoder_next(d, &f) == 1) frames++;
        size_t b = pnb_axis_decoder_buffered(d);
        if (b > max_buffered) max_buffered = b;
        total += fill;
    }
    CHECK_INT(frames, 0);
    CHECK(max_buffered <= PNB_AXIS_DEFAULT_MAX_FRAME);
    CHECK(max_buffered > 0);
    CHECK_INT(pnb_axis_decoder_footprint(d), footprint);
    if (HAVE_ALLOC_COUNT) CHECK_INT(alloc_calls - allocs, 0);
    const pnb_axis_stats *st = pnb_axis_decoder_stats(d);
    CHECK(st->oversize >= 90);
    /* Every non-space byte was skipped, except what is still buffered. */
    uint64_t fed = 9 + (total / fill) * nonsep;
    CHECK_MSG(st->skipped_bytes <= fed && st->skipped_bytes + pnb_axis_decoder_buffered(d) >= fed,
              "skipped %llu of %llu, %zu buffered", (unsigned long long)st->skipped_bytes,
              (unsigned long long)fed, pnb_axis_decoder_buffered(d));
    /* Recovery: terminate the line with a real frame. */
    static tframe fr[2];
    static uint8_t buf[16 * 1024];
    uint64_t s = 5, g;
    fill_frame(&fr[0], &s, PNB_AXIS_TEXT, 1, 0);
    fill_frame(&fr[1], &s, PNB_AXIS_BINARY, 0, 1);
    size_t n = build_stream(fr, 2, buf, sizeof buf, &s, 0, &g);
    run_result r = decode_stream(d, buf, n, 1500, 0, fr, 2);
    CHECK_RUN(r, 2, "frames after the 100 MB line");
    pnb_axis_decoder_destroy(d);
}

static int decode_text_string(const char *text, size_t len, pnb_axis_frame *out, int *count)
{
    static pnb_axis_decoder *d;
    static char copy[8192];
    if (!d) d = new_decoder();
    pnb_axis_decoder_reset(d);
    memcpy(copy, text, len);
    pnb_axis_decoder_feed(d, copy, len, NULL);
    int n = 0;
    pnb_axis_frame f;
    while (pnb_axis_decoder_next(d, &f) == 1) {
        if (n == 0) *out = f;
        n++;
    }
    *count = n;
    return n;
}

/* Terminators and whitespace, on a 180-value text frame built by hand. */
static void test_terminators_whitespace(void)
{
    static const char *const seps[] = {" ", "  ", "\t", " \t ", "\r\n "};
    static const char *const ends[] = {"||\r\n", "||\n", "||\r", "||", "|| ", " ||\0"};
    static const size_t endlen[] = {4, 3, 3, 2, 3, 4};
    for (size_t si = 0; si < PNB_ARRAY_LEN(seps); si++) {
        for (size_t ei = 0; ei < PNB_ARRAY_LEN(ends); ei++) {
            char text[4096];
            size_t n = 0;
            n += (size_t)snprintf(text + n, sizeof text - n, "3%sSuit%s", seps[si], seps[si]);
            for (int i = 0; i < 180; i++)
                n += (size_t)snprintf(text + n, sizeof text - n, "%d.%02d%s", i - 90, i % 100,
                                      seps[si]);
            if (ends[ei][0] == ' ') n--; /* " ||" replaces the last separator */
            memcpy(text + n, ends[ei], endlen[ei]);
            n += endlen[ei];
            /* twice, to see the frame after the terminator too */
            memcpy(text + n, text, n);
            pnb_axis_frame f;
            int count;
            decode_text_string(text, 2 * n, &f, &count);
            CHECK_MSG(count == 2, "sep %zu end %zu: %d frames", si, ei, count);
            if (count < 1) continue;
            CHECK_INT(f.avatar_index, 3);
            CHECK_STR(f.avatar_name, "Suit");
            CHECK_INT(f.nvalues, 180);
            CHECK_NEAR(f.values[179], 89.79f, 0);
            CHECK_NEAR(f.values[0], -90.0f, 0);
        }
    }
    /* "v||" with no space before the bars is a frame end too. */
    char text[4096];
    size_t n = (size_t)snprintf(text, sizeof text, "0 A");
    for (int i = 0; i < 180; i++) n += (size_t)snprintf(text + n, sizeof text - n, " %d", i);
    n += (size_t)snprintf(text + n, sizeof text - n, "||");
    pnb_axis_frame f;
    int count;
    decode_text_string(text, n, &f, &count);
    CHECK_INT(count, 1);
    /* Long names are truncated to 31 bytes; raw keeps the full name. */
    n = (size_t)snprintf(text, sizeof text, "2 %s", "A_name_that_is_much_longer_than_31_bytes");
    for (int i = 0; i < 180; i++) n += (size_t)snprintf(text + n, sizeof text - n, " %d", i);
    n += (size_t)snprintf(text + n, sizeof text - n, " ||");
    decode_text_string(text, n, &f, &count);
    CHECK_INT(count, 1);
    CHECK_STR(f.avatar_name, "A_name_that_is_much_longer_than");
    CHECK_INT(f.raw_len, n);
}


static void fill_simple(pnb_axis_frame *f, float *v, int n, uint32_t idx, const char *name)
{
    memset(f, 0, sizeof *f);
    for (int i = 0; i < n; i++) v[i] = (float)i * 0.25f - 40.0f;
    f->avatar_index = idx;
    snprintf(f->avatar_name, sizeof f->avatar_name, "%s", name);
    f->nvalues = n;
    f->values = v;
}

static int all_zero(const uint8_t *p, size_t n)
{
    for (size_t i = 0; i < n; i++)
        if (p[i]) return 0;
    return 1;
}

static uint32_t le32(const uint8_t *p)
{
    return (uint32_t)p[0] | (uint32_t)p[1] << 8 | (uint32_t)p[2] << 16 | (uint32_t)p[3] << 24;
}

static int decode_one(pnb_axis_decoder *d, const uint8_t *p, size_t n, pnb_axis_frame *out)
{
    pnb_axis_decoder_feed(d, p, n, NULL);
    int k = 0;
    pnb_axis_frame f;
    while (pnb_axis_decoder_next(d, &f) == 1) {
        if (k == 0) *out = f;
        k++;
    }
    return k;
}

static void test_binary_headers(void)
{
    static uint8_t buf[8192];
    static float v[360];
    pnb_axis_frame f, g;
    pnb_axis_encoder e;
    pnb_axis_decoder *d = new_decoder();

    /* Current header, every byte. */
    pnb_axis_encoder_init(&e, PNB_AXIS_BINARY);
    e.frame_index = 41;
    fill_simple(&f, v, 354, 5, "Avatar00");
    f.with_disp = 1;
    memset(buf, 0xAA, sizeof buf);
    long l = pnb_axis_encode(&e, &f, buf, sizeof buf);
    CHECK_INT(l, 64 + 354 * 4);
    CHECK_INT(buf[0], 0xFF); CHECK_INT(buf[1], 0xDD);
    CHECK_INT(buf[2], 0); CHECK_INT(buf[3], 0); CHECK_INT(buf[4], 1); CHECK_INT(buf[5], 1);
    CHECK_INT(buf[6] | buf[7] << 8, 354);
    CHECK_INT(buf[8], 1); CHECK_INT(buf[9], 0);
    CHECK_INT(le32(buf + 10), 5);
    CHECK(memcmp(buf + 14, "Avatar00", 8) == 0);
    CHECK_MSG(all_zero(buf + 22, 24), "name padding is NUL");
    CHECK_INT(le32(buf + 46), 41);
    CHECK_MSG(all_zero(buf + 50, 12), "reserved bytes are zero");
    CHECK_INT(buf[62], 0xFF); CHECK_INT(buf[63], 0xEE);
    float back;
    memcpy(&back, buf + 64 + 4 * 353, 4);
    CHECK_NEAR(back, v[353], 0);
    CHECK_INT(decode_one(d, buf, (size_t)l, &g), 1);
    CHECK_INT(g.format, PNB_AXIS_BINARY);
    CHECK_INT(g.frame_index, 41);
    CHECK_INT(g.has_frame_index, 1);
    CHECK_INT(g.avatar_index, 5);
    CHECK_STR(g.avatar_name, "Avatar00");
    CHECK_INT(g.with_disp, 1);
    CHECK(memcmp(g.values, v, 354 * 4) == 0);
    /* FrameIndex counts up by one per frame, and wraps. */
    for (uint32_t k = 42; k < 46; k++) {
        l = pnb_axis_encode(&e, &f, buf, sizeof buf);
        CHECK_INT(le32(buf + 46), k);
        CHECK_INT(decode_one(d, buf, (size_t)l, &g), 1);
        CHECK_INT(g.frame_index, k);
    }
    CHECK_INT(e.frame_index, 46);
    CHECK_INT(pnb_axis_encode(&e, &f, buf, 100), -1);
    CHECK_INT(e.frame_index, 46); /* a failed write does not count */
    e.frame_index = 0xFFFFFFFFu;
    pnb_axis_encode(&e, &f, buf, sizeof buf);
    CHECK_INT(le32(buf + 46), 0xFFFFFFFFu);
    CHECK_INT(e.frame_index, 0);

    /* Old header, every byte. */
    pnb_axis_encoder_init(&e, PNB_AXIS_BINARY_OLD);
    e.frame_index = 7;
    fill_simple(&f, v, 186, 3, "OldSuit");
    f.with_reference = 1;
    memset(buf, 0xAA, sizeof buf);
    l = pnb_axis_encode(&e, &f, buf, sizeof buf);
    CHECK_INT(l, 64 + 186 * 4);
    CHECK_INT(buf[0], 0xFF); CHECK_INT(buf[1], 0xDD);
    CHECK_INT(le32(buf + 2), 0x01010000u);
    CHECK_INT(le32(buf + 6), 186);
    CHECK_INT(le32(buf + 10), 0);
    CHECK_INT(le32(buf + 14), 1);
    CHECK_INT(le32(buf + 18), 3);
    CHECK(memcmp(buf + 22, "OldSuit", 7) == 0);
    CHECK_MSG(all_zero(buf + 29, 25), "old name padding is NUL");
    CHECK_MSG(all_zero(buf + 54, 8), "old reserved bytes are zero");
    CHECK_INT(buf[62], 0xFF); CHECK_INT(buf[63], 0xEE);
    CHECK_INT(e.frame_index, 7);
    CHECK_INT(decode_one(d, buf, (size_t)l, &g), 1);
    CHECK_INT(g.format, PNB_AXIS_BINARY_OLD);
    CHECK_INT(g.has_frame_index, 0);
    CHECK_INT(g.avatar_index, 3);
    CHECK_STR(g.avatar_name, "OldSuit");
    CHECK_INT(g.with_reference, 1);
    CHECK_INT(g.nvalues, 186);
    CHECK(memcmp(g.values, v, 186 * 4) == 0);

    /* The ambiguous case: 180 values, no flags.  Old reads as old, current
     * (even with index 0 and an empty name) as current. */
    fill_simple(&f, v, 180, 0, "Amb");
    l = pnb_axis_encode(&e, &f, buf, sizeof buf);
    CHECK_INT(decode_one(d, buf, (size_t)l, &g), 1);
    CHECK_INT(g.format, PNB_AXIS_BINARY_OLD);
    CHECK_STR(g.avatar_name, "Amb");
    pnb_axis_encoder_init(&e, PNB_AXIS_BINARY);
    f.avatar_name[0] = 0;
    l = pnb_axis_encode(&e, &f, buf, sizeof buf);
    CHECK_INT(decode_one(d, buf, (size_t)l, &g), 1);
    CHECK_INT(g.format, PNB_AXIS_BINARY);
    CHECK_STR(g.avatar_name, "");
    pnb_axis_decoder_destroy(d);

    /* Header modes: only-old skips current frames with flags, only-current
     * rejects old frames whose count and flags disagree. */
    pnb_err err = {{0}};
    pnb_axis_decoder_opts o = {0};
    o.header = PNB_AXIS_HDR_OLD;
    d = pnb_axis_decoder_create(&o, &err);
    fill_simple(&f, v, 354, 1, "X");
    f.with_disp = 1;
    l = pnb_axis_encode(&e, &f, buf, sizeof buf);
    CHECK_INT(decode_one(d, buf, (size_t)l, &g), 0);
    pnb_axis_decoder_destroy(d);
    o.header = PNB_AXIS_HDR_CURRENT;
    d = pnb_axis_decoder_create(&o, &err);
    pnb_axis_encoder_init(&e, PNB_AXIS_BINARY_OLD);
    l = pnb_axis_encode(&e, &f, buf, sizeof buf);
    CHECK_INT(decode_one(d, buf, (size_t)l, &g), 0);
    CHECK_INT(pnb_axis_decoder_stats(d)->rejected_frames, 1);
    pnb_axis_decoder_destroy(d);
    o.header = (pnb_axis_header_mode)9;
    CHECK(pnb_axis_decoder_create(&o, &err) == NULL);
    o.header = PNB_AXIS_HDR_AUTO;
    o.max_frame_bytes = 100;
    CHECK(pnb_axis_decoder_create(&o, &err) == NULL);
}

/* Names longer than 31 bytes are truncated to 31 when encoding (binary and
 * text) and when decoding a full 32-byte binary field. */
static void test_names(void)
{
    static uint8_t buf[8192];
    static float v[180];
    pnb_axis_frame f, g;
    pnb_axis_encoder e;
    pnb_axis_decoder *d = new_decoder();
    const char *longname = "Performer_with_a_name_longer_than_the_field";
    fill_simple(&f, v, 180, 2, "");
    /* avatar_name holds 31 bytes; longer text names are covered in
     * test_terminators_whitespace, a full 32-byte binary field below. */
    memcpy(f.avatar_name, longname, 31);
    f.avatar_name[31] = 0;
    for (int fmt = 0; fmt < 3; fmt++) {
        pnb_axis_encoder_init(&e, (pnb_axis_format)fmt);
        long l = pnb_axis_encode(&e, &f, buf, sizeof buf);
        CHECK(l > 0);
        CHECK_INT(decode_one(d, buf, (size_t)l, &g), 1);
        CHECK_MSG(strncmp(g.avatar_name, longname, 31) == 0 && strlen(g.avatar_name) == 31,
                  "%s: name \"%s\"", pnb_axis_format_name((pnb_axis_format)fmt), g.avatar_name);
    }
    /* A binary field with 32 non-NUL bytes. */
    pnb_axis_encoder_init(&e, PNB_AXIS_BINARY);
    long l = pnb_axis_encode(&e, &f, buf, sizeof buf);
    memcpy(buf + 14, "ABCDEFGHIJKLMNOPQRSTUVWXYZ012345", 32);
    CHECK_INT(decode_one(d, buf, (size_t)l, &g), 1);
    CHECK_STR(g.avatar_name, "ABCDEFGHIJKLMNOPQRSTUVWXYZ01234");
    /* Text needs a usable name. */
    pnb_axis_encoder_init(&e, PNB_AXIS_TEXT);
    f.avatar_name[0] = 0;
    CHECK_INT(pnb_axis_encode(&e, &f, buf, sizeof buf), -1);
    snprintf(f.avatar_name, sizeof f.avatar_name, "two words");
    CHECK_INT(pnb_axis_encode(&e, &f, buf, sizeof buf), -1);
    snprintf(f.avatar_name, sizeof f.avatar_name, "||x");
    CHECK_INT(pnb_axis_encode(&e, &f, buf, sizeof buf), -1);
    snprintf(f.avatar_name, sizeof f.avatar_name, "Zo\xc3\xab");
    CHECK(pnb_axis_encode(&e, &f, buf, sizeof buf) > 0);
    pnb_axis_decoder_destroy(d);
}

static void test_text_encoding(void)
{
    char buf[4096];
    float v[6] = {1.5f, -2.0f, 0.1f, 123456.789f, -0.0f, 1e-7f};
    pnb_axis_frame f = {0};
    f.avatar_index = 0;
    snprintf(f.avatar_name, sizeof f.avatar_name, "Avatar00");
    f.nvalues = 6;
    f.values = v;
    pnb_axis_encoder e;
    pnb_axis_encoder_init(&e, PNB_AXIS_TEXT);
    long l = pnb_axis_encode(&e, &f, buf, sizeof buf);
    buf[l < 0 ? 0 : l] = 0;
    CHECK_STR(buf, "0 Avatar00 1.5 -2 0.1 123457 -0 1e-07 ||\r\n");
    e.term = PNB_AXIS_TERM_LF;
    e.digits = 2;
    l = pnb_axis_encode(&e, &f, buf, sizeof buf);
    buf[l < 0 ? 0 : l] = 0;
    CHECK_STR(buf, "0 Avatar00 1.5 -2 0.1 1.2e+05 -0 1e-07 ||\n");
    e.term = PNB_AXIS_TERM_NONE;
    l = pnb_axis_encode(&e, &f, buf, sizeof buf);
    CHECK(l > 2 && buf[l - 1] == '|' && buf[l - 2] == '|');
    /* Every cap below the length fails, the exact length fits, no NUL. */
    pnb_axis_encoder_init(&e, PNB_AXIS_TEXT);
    long full = pnb_axis_encode(&e, &f, buf, sizeof buf);
    int fails = 0;
    for (long c = 0; c < full; c++) fails += pnb_axis_encode(&e, &f, buf, (size_t)c) == -1;
    CHECK_INT(fails, full);
    memset(buf, 'x', sizeof buf);
    CHECK_INT(pnb_axis_encode(&e, &f, buf, (size_t)full), full);
    CHECK_INT(buf[full], 'x');
    for (int fmt = 1; fmt < 3; fmt++) {
        pnb_axis_encoder_init(&e, (pnb_axis_format)fmt);
        CHECK_INT(pnb_axis_encode(&e, &f, buf, 64 + 6 * 4 - 1), -1);
        CHECK_INT(pnb_axis_encode(&e, &f, buf, 64 + 6 * 4), 64 + 6 * 4);
    }
    f.nvalues = -1;
    CHECK_INT(pnb_axis_encode(&e, &f, buf, sizeof buf), -1);
    f.nvalues = PNB_AXIS_MAX_VALUES + 1;
    CHECK_INT(pnb_axis_encode(&e, &f, buf, sizeof buf), -1);
    /* The bound holds for the longest values. */
    static float worst[360];
    static char big[16384];
    for (int i = 0; i < 360; i++) worst[i] = -1.17549435e-38f * (1.0f + (float)i / 1000.0f);
    f.values = worst;
    f.nvalues = 360;
    snprintf(f.avatar_name, sizeof f.avatar_name, "%s", "N123456789012345678901234567890");
    f.avatar_index = 4000000000u;
    pnb_axis_encoder_init(&e, PNB_AXIS_TEXT);
    e.digits = 9;
    l = pnb_axis_encode(&e, &f, big, sizeof big);
    CHECK(l > 0 && (size_t)l <= pnb_axis_encode_bound(&e, 360));
    /* NaN and infinities are written and read back. */
    float odd[180];
    for (int i = 0; i < 180; i++) odd[i] = (float)i;
    odd[0] = NAN, odd[1] = INFINITY, odd[2] = -INFINITY;
    f.values = odd;
    f.nvalues = 180;
    l = pnb_axis_encode(&e, &f, big, sizeof big);
    pnb_axis_decoder *d = new_decoder();
    pnb_axis_frame g;
    CHECK_INT(decode_one(d, (uint8_t *)big, (size_t)l, &g), 1);
    CHECK(isnan(g.values[0]) && g.values[1] == INFINITY && g.values[2] == -INFINITY);
    CHECK_NEAR(g.values[179], 179, 0);
    pnb_axis_decoder_destroy(d);
}

/* The parser against strtof itself on tokens of every shape, including
 * exact midpoints between floats where a double would round twice. */
static void test_parse_float(void)
{
    uint64_t s = 3;
    char tok[128];
    long bad = 0, n = 400000;
    for (long i = 0; i < n; i++) {
        int l = 0, kind = (int)(rng_next(&s) % 4);
        if (kind == 0) {
            if (rng_next(&s) & 1) tok[l++] = '-';
            int ni = (int)(rng_next(&s) % 8), nf = (int)(rng_next(&s) % 10);
            for (int k = 0; k < ni; k++) tok[l++] = (char)('0' + rng_next(&s) % 10);
            if (nf || (rng_next(&s) & 1)) {
                tok[l++] = '.';
                for (int k = 0; k < nf; k++) tok[l++] = (char)('0' + rng_next(&s) % 10);
            }
            if (rng_next(&s) % 5 == 0) {
                tok[l++] = 'e';
                if (rng_next(&s) & 1) tok[l++] = '-';
                int ne = (int)(rng_next(&s) % 3);
                for (int k = 0; k < ne; k++) tok[l++] = (char)('0' + rng_next(&s) % 10);
            }
        } else if (kind == 1) {
            int nd = 1 + (int)(rng_next(&s) % 25);
            for (int k = 0; k < nd; k++) tok[l++] = (char)('0' + rng_next(&s) % 10);
            tok[l++] = '.';
            nd = (int)(rng_next(&s) % 25);
            for (int k = 0; k < nd; k++) tok[l++] = (char)('0' + rng_next(&s) % 10);
        } else if (kind == 2) {
            uint32_t u = (uint32_t)rng_next(&s);
            float v;
            memcpy(&v, &u, 4);
            if (!isfinite(v)) v = 1.5f;
            l = snprintf(tok, sizeof tok, "%.*g", 1 + (int)(rng_next(&s) % 12), (double)v);
        } else {
            uint32_t u = 0x3f800000u + (uint32_t)(rng_next(&s) & 0x7fffff) +
                         (uint32_t)(rng_next(&s) % 20 << 23);
            float a;
            memcpy(&a, &u, 4);
            double mid = ((double)a + (double)nextafterf(a, INFINITY)) / 2;
            l = snprintf(tok, sizeof tok, "%.*g", 8 + (int)(rng_next(&s) % 12), mid);
        }
        tok[l] = 0;
        char *end;
        float want = strtof(tok, &end), got = 0;
        int wok = l > 0 && end == tok + l;
        int gok = pnb_axis_parse_float(tok, (size_t)l, &got) == 0;
        if (gok != wok || (gok && memcmp(&got, &want, 4))) {
            if (bad++ < 5) CHECK_FAIL_AT("token \"%s\": got %d %.9g, strtof %d %.9g", tok, gok,
                                         (double)got, wok, (double)want);
        }
    }
    CHECK_INT(bad, 0);
    static const char *const cases[] = {"-0", "0", "1e", ".", "-", "+.5", "1.5.2", "nan", "inf",
                                        "-inf", "1e39", "1e-50", "0x10", "7.", "-.25e+2", "1e400"};
    for (size_t i = 0; i < PNB_ARRAY_LEN(cases); i++) {
        char *end;
        float want = strtof(cases[i], &end), got = 0;
        int wok = *end == 0;
        int gok = pnb_axis_parse_float(cases[i], strlen(cases[i]), &got) == 0;
        CHECK_MSG(gok == wok && (!gok || memcmp(&got, &want, 4) == 0 || (isnan(got) && isnan(want))),
                  "case \"%s\": got %d %g, strtof %d %g", cases[i], gok, (double)got, wok,
                  (double)want);
    }
    float z = 1;
    pnb_axis_parse_float("-0.00", 5, &z);
    CHECK(z == 0 && signbit(z));
}

/* The formatter prints exactly what printf "%.*g" prints, so its decimal
 * is within 0.5 * 10^(1 - digits) relative, and 9 digits round-trip. */
static void test_format_float(void)
{
    uint64_t s = 17;
    long mismatch = 0, far = 0, rt = 0;
    for (int i = 0; i < 150000; i++) {
        uint32_t u = (uint32_t)rng_next(&s);
        float v;
        memcpy(&v, &u, 4);
        if (!isfinite(v)) continue;
        if (i & 1) v = realistic_value(&s, i & 2);
        for (int d = 1; d <= 9; d++) {
            char a[32], b[64];
            int la = pnb_axis_format_float(a, v, d);
            a[la] = 0;
            snprintf(b, sizeof b, "%.*g", d, (double)v);
            if (strcmp(a, b) && mismatch++ < 5)
                CHECK_FAIL_AT("%.9g at %d digits: \"%s\", printf \"%s\"", (double)v, d, a, b);
            double back = strtod(a, NULL);
            if (fabs(back - (double)v) > 0.5 * pow(10.0, 1 - d) * fabs((double)v) * (1 + 1e-12))
                far++;
            if (d == 9) {
                float r = strtof(a, NULL);
                rt += memcmp(&r, &v, 4) != 0;
            }
        }
    }
    CHECK_INT(mismatch, 0);
    CHECK_INT(far, 0);
    CHECK_INT(rt, 0);
}

/* Decoding (every path: in place, buffered, garbage, rejects, strtof
 * fallback) and encoding allocate nothing. */
static void test_no_allocation(void)
{
    if (!HAVE_ALLOC_COUNT) {
        printf("note: allocation counting unavailable (sanitizer build); checked by design only\n");
        return;
    }
    enum { NF = 120 };
    tframe *fr = malloc(NF * sizeof *fr);
    size_t cap = 1u << 20;
    uint8_t *buf = malloc(cap), *scratch = malloc(4000);
    uint64_t s = 23, garbage;
    for (int k = 0; k < NF; k++)
        fill_frame(&fr[k], &s, (pnb_axis_format)rng_range(&s, 0, 2), (int)(rng_next(&s) & 1),
                   (int)(rng_next(&s) & 1));
    size_t n = build_stream(fr, NF, buf, cap, &s, 1, &garbage);
    const char *extra = "0 A nan -inf 1e39 1.00000000000000000000001";
    memcpy(buf + n, extra, strlen(extra));
    n += strlen(extra);
    for (int i = 0; i < 176; i++) n += (size_t)snprintf((char *)buf + n, cap - n, " %d.5", i);
    n += (size_t)snprintf((char *)buf + n, cap - n, " ||\r\n");
    unsigned long before = alloc_calls;
    pnb_axis_decoder *d = new_decoder();
    CHECK_MSG(alloc_calls > before, "the counting malloc is live");
    before = alloc_calls;
    int frames = 0;
    for (int pass = 0; pass < 3; pass++) {
        uint64_t seed = (uint64_t)pass + 100;
        size_t pos = 0;
        while (pos < n) {
            size_t c = pass == 0 ? 1 : pass == 1 ? rng_range(&seed, 1, 4000) : n - pos;
            if (c > n - pos) c = n - pos;
            pnb_axis_decoder_feed(d, buf + pos, c, NULL);
            pnb_axis_frame f;
            while (pnb_axis_decoder_next(d, &f) == 1) frames++;
            pos += c;
        }
    }
    pnb_axis_encoder e;
    pnb_axis_encoder_init(&e, PNB_AXIS_TEXT);
    pnb_axis_frame f = as_frame(&fr[0]);
    for (int fmt = 0; fmt < 3; fmt++) {
        e.format = (pnb_axis_format)fmt;
        CHECK(pnb_axis_encode(&e, &f, scratch, 4000) > 0);
    }
    CHECK_INT(alloc_calls - before, 0);
    CHECK_INT(frames, 3 * (NF + 1));
    pnb_axis_decoder_destroy(d);
    free(fr);
    free(buf);
    free(scratch);
}

int main(void)
{
    test_formats_and_counts();
    test_chunking();
    test_garbage_resync();
    test_truncated_frames();
    test_rejects();
    test_accept_skeleton();
    test_huge_line();
    test_terminators_whitespace();
    test_binary_headers();
    test_names();
    test_text_encoding();
    test_parse_float();
    test_format_float();
    test_no_allocation();
    return check_summary("test_axis");
}
