/* Axis Neuron stream decoding: every format and value count, round trips,
 * chunking from 1 byte to many frames, garbage and truncated frames, wrong
 * counts, the 100 MB line and the buffer cap, terminators and whitespace,
 * avatars and raw bytes, no allocation while decoding, and the word for
 * each invalid frame (on_invalid).  Header bytes, names, the encoders and
 * the float routines are in test_axis_codec.c. */
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "src/axis/axis.h"
#include "tests/support/check.h"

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

#include "tests/support/axis_fixture.h"

/* ---- the tests --------------------------------------------------------- */

static void test_formats_and_counts(void)
{
    uint64_t s = 1;
    static tframe fr[12];
    static uint8_t buf[64 * 1024];
    int k = 0;
    for (int fmt = 0; fmt < 3; fmt++)
        for (int disp = 0; disp <= 1; disp++)
            for (int ref = 0; ref <= 1; ref++)
                fill_frame(&fr[k++], &s, (pnb_axis_format)fmt, disp, ref);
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
        double tol = fr[i].fmt == PNB_AXIS_TEXT ? 0.5 * pow(10.0, -fr[i].decimals) : 0;
        int bad = 0;
        for (int j = 0; j < fr[i].n; j++) {
            double a = fr[i].v[j], b = fr[i].expect[j];
            if (fabs(a - b) > tol * (1 + 1e-6)) bad++;
        }
        CHECK_MSG(bad == 0, "frame %d (%s): %d values off by more than %g", i,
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
    if (c->r.frames < c->nexp)
        compare_frame(&c->r, f, &c->exp[c->r.frames], c->stream, c->r.frames);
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
    pnb_err err = {0};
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
    for (size_t i = 0; i < 500; i++)
        nonsep += in[i] != 0 && in[i] != ' ' && (in[i] < 9 || in[i] > 13);
    for (size_t c = 1; c <= 4096; c = c * 4 + 1) {
        pnb_axis_decoder *d = new_decoder();
        run_result r = decode_stream(d, in, n, c, 0, want2, 2);
        CHECK_RUN(r, 2, "truncated binary, then frames");
        CHECK_INT(pnb_axis_decoder_stats(d)->skipped_bytes, nonsep);
        pnb_axis_decoder_destroy(d);
    }
}

static int is_sep(uint8_t c) { return c == 0 || c == ' ' || (c >= '\t' && c <= '\r'); }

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
    te.decimals = fr[1].decimals;
    l = pnb_axis_encode(&te, &f, buf + n, sizeof buf - n);
    fr[1].len = (size_t)l;
    n += (size_t)l;
    /* A rejected binary header is dropped alone and its payload scanned
     * as garbage (a bogus count must not hide what follows). */
    uint64_t payload_garbage = 0;
    f = as_frame(&fr[0]);
    f.nvalues = 200;
    l = pnb_axis_encode(&be, &f, buf + n, sizeof buf - n);
    rej_bytes += PNB_AXIS_HEADER_SIZE;
    for (long k = PNB_AXIS_HEADER_SIZE; k < l; k++) payload_garbage += !is_sep(buf[n + (size_t)k]);
    n += (size_t)l;
    f.nvalues = 354;
    l = pnb_axis_encode(&be, &f, buf + n, sizeof buf - n);
    rej_bytes += PNB_AXIS_HEADER_SIZE;
    for (long k = PNB_AXIS_HEADER_SIZE; k < l; k++) payload_garbage += !is_sep(buf[n + (size_t)k]);
    n += (size_t)l;
    /* Garbage before a text frame needs a separator (an IDX may be a word). */
    buf[n++] = '\n';
    fr[2].off = n;
    f = as_frame(&fr[2]);
    te.decimals = fr[2].decimals;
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
        CHECK_INT(pnb_axis_decoder_stats(d)->skipped_bytes, payload_garbage);
        pnb_axis_decoder_destroy(d);
    }
    /* Registering a count makes such frames acceptable. */
    pnb_err err = {0};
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
    pnb_err err = {0};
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
    /* The last frame's nan, -inf and 1e39 make it invalid, every pass. */
    CHECK_INT(frames, 3 * NF);
    CHECK_INT(pnb_axis_decoder_stats(d)->invalid_frames, 3);
    pnb_axis_decoder_destroy(d);
    free(fr);
    free(buf);
    free(scratch);
}

/* The names on_invalid was told, in order. */
typedef struct invalid_log {
    char names[8][PNB_AXIS_NAME_MAX];
    int n;
} invalid_log;

static void log_invalid(void *user, const char *avatar_name)
{
    invalid_log *l = user;
    if (l->n < 8) snprintf(l->names[l->n], sizeof l->names[0], "%s", avatar_name);
    l->n++;
}

static int count_frame(void *user, const pnb_axis_frame *f)
{
    (void)f;
    (*(int *)user)++;
    return 0;
}

/* Text "IDX NAME" and 180 values, one of them bad when bad is not NULL. */
static size_t text_line(char *buf, size_t cap, const char *name, const char *bad)
{
    size_t n = (size_t)snprintf(buf, cap, "0 %s", name);
    for (int i = 0; i < 180 && n < cap; i++)
        n += (size_t)snprintf(buf + n, cap - n, " %s", bad && i == 90 ? bad : "1.5");
    n += (size_t)snprintf(buf + n, cap - n, " ||\r\n");
    return n;
}

/* A name the text encoder refuses (a control byte in it) is not decoded
 * either: the frame is skipped as garbage and the next one read.  Every
 * name the decoder gives is one the encoder writes back. */
static void test_control_byte_names(void)
{
    static const char *const bad[] = {"Su\x01it", "\x7fSuit", "Suit\x1b", "S\x08"};
    pnb_axis_encoder enc;
    pnb_axis_encoder_init(&enc, PNB_AXIS_TEXT);
    for (size_t k = 0; k < PNB_ARRAY_LEN(bad); k++) {
        char text[8192];
        size_t n = text_line(text, sizeof text, bad[k], NULL);
        n += text_line(text + n, sizeof text - n, "Good", NULL);
        pnb_axis_frame f;
        int count;
        decode_text_string(text, n, &f, &count);
        CHECK_MSG(count == 1, "name %zu: %d frames (want only the good one)", k, count);
        if (count == 1) CHECK_STR(f.avatar_name, "Good");

        pnb_axis_frame e = f;
        snprintf(e.avatar_name, sizeof e.avatar_name, "%s", bad[k]);
        uint8_t out[8192];
        CHECK_MSG(pnb_axis_encode(&enc, &e, out, sizeof out) < 0,
                  "name %zu: the encoder wrote it", k);
    }
}

/* on_invalid is told each frame dropped for a non-finite value, text or
 * binary, with its avatar name, and nothing else. */
static void test_invalid_callback(void)
{
    invalid_log log = {0};
    pnb_axis_decoder_opts o = {.on_invalid = log_invalid, .invalid_user = &log};
    pnb_err err = {0};
    pnb_axis_decoder *d = pnb_axis_decoder_create(&o, &err);
    CHECK(d != NULL);
    if (!d) return;
    static char stream[65536];
    size_t n = 0;
    n += text_line(stream + n, sizeof stream - n, "Alice", NULL);
    n += text_line(stream + n, sizeof stream - n, "Bob", "nan");
    n += text_line(stream + n, sizeof stream - n, "Alice", NULL);
    n += text_line(stream + n, sizeof stream - n, "Alice", "-inf");
    /* A binary frame whose payload holds a NaN. */
    float v[180];
    for (int i = 0; i < 180; i++) v[i] = 2.0f;
    pnb_axis_frame f;
    memset(&f, 0, sizeof f);
    f.format = PNB_AXIS_BINARY;
    snprintf(f.avatar_name, sizeof f.avatar_name, "Carol");
    f.nvalues = 180;
    f.values = v;
    pnb_axis_encoder e;
    pnb_axis_encoder_init(&e, PNB_AXIS_BINARY);
    long len = pnb_axis_encode(&e, &f, stream + n, sizeof stream - n);
    CHECK(len > 0);
    if (len > 0) {
        static const uint8_t qnan[4] = {0x00, 0x00, 0xc0, 0x7f};
        memcpy(stream + n + PNB_AXIS_HEADER_SIZE + 7 * 4, qnan, 4);
        n += (size_t)len;
    }
    n += text_line(stream + n, sizeof stream - n, "Dave", NULL);
    int frames = 0;
    CHECK_INT(pnb_axis_decoder_push(d, stream, n, count_frame, &frames, &err), 3);
    CHECK_INT(frames, 3);
    CHECK_INT(log.n, 3);
    CHECK_STR(log.names[0], "Bob");
    CHECK_STR(log.names[1], "Alice");
    CHECK_STR(log.names[2], "Carol");
    CHECK_INT(pnb_axis_decoder_stats(d)->invalid_frames, 3);
    pnb_axis_decoder_destroy(d);
}

int main(void)
{
    test_invalid_callback();
    test_formats_and_counts();
    test_chunking();
    test_garbage_resync();
    test_truncated_frames();
    test_rejects();
    test_accept_skeleton();
    test_huge_line();
    test_terminators_whitespace();
    test_no_allocation();
    test_control_byte_names();
    return check_summary("test_axis");
}
