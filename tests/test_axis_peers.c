/* The Axis decoder against what third-party peers send, byte for byte:
 * a text server that writes "0 Avatarname \0", the BVH motion line and
 * " ||\r\n\0" (split at every offset), an index that is a word
 * ("mock_ID"), fixed decimals kept from input to output, a bogus binary
 * header (DataCount 65535) before valid frames, and NaN, inf and hex
 * values in text and binary frames. */
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "src/axis/axis.h"
#include "tests/support/axis_fixture.h"
#include "tests/support/check.h"

#define NV 180
#define MAXF 16

/* What a decode run saw: frames with copies of their fields. */
typedef struct seen {
    int n;
    uint32_t idx[MAXF];
    char id[MAXF][PNB_AXIS_NAME_MAX], name[MAXF][PNB_AXIS_NAME_MAX];
    int nvalues[MAXF], decimals[MAXF], breaks[MAXF];
    float v[MAXF][NV];
    char raw[MAXF][4096];
    size_t raw_len[MAXF];
} seen;

static void take(seen *s, const pnb_axis_frame *f)
{
    if (s->n < MAXF) {
        int k = s->n;
        s->idx[k] = f->avatar_index;
        snprintf(s->id[k], sizeof s->id[k], "%s", f->avatar_id);
        snprintf(s->name[k], sizeof s->name[k], "%s", f->avatar_name);
        s->nvalues[k] = f->nvalues;
        s->decimals[k] = f->has_decimals ? f->decimals : -1;
        s->breaks[k] = f->raw_breaks;
        memcpy(s->v[k], f->values, (size_t)(f->nvalues < NV ? f->nvalues : NV) * sizeof(float));
        s->raw_len[k] = f->raw_len < sizeof s->raw[k] ? f->raw_len : 0;
        memcpy(s->raw[k], f->raw, s->raw_len[k]);
    }
    s->n++;
}

/* Decodes p[0..n) fed as chunks cut at cuts[0..ncuts) (ascending); each
 * chunk is its own allocation, freed once drained. */
static void decode_cut(pnb_axis_decoder *d, const uint8_t *p, size_t n, const size_t *cuts,
                       int ncuts, seen *s)
{
    size_t pos = 0;
    for (int c = 0; c <= ncuts; c++) {
        size_t end = c < ncuts ? cuts[c] : n;
        size_t len = end - pos;
        uint8_t *copy = malloc(len ? len : 1);
        memcpy(copy, p + pos, len);
        pnb_axis_decoder_feed(d, copy, len, NULL);
        pnb_axis_frame f;
        while (pnb_axis_decoder_next(d, &f) == 1) take(s, &f);
        memset(copy, 0xEE, len);
        free(copy);
        pos = end;
    }
}

/* A BVH motion line of NV values at dec decimals, as a take holds it. */
static size_t motion_line(char *o, size_t cap, float *v, int seed, int dec, const char *eol)
{
    size_t n = 0;
    for (int i = 0; i < NV; i++) {
        double x = 170.0 * sin(0.37 * i + seed) + (i < 3 ? 90 : 0);
        char tok[64];
        snprintf(tok, sizeof tok, "%.*f", dec, x);
        v[i] = strtof(tok, NULL);
        n += (size_t)snprintf(o + n, cap - n, "%s%s", i ? " " : "", tok);
    }
    n += (size_t)snprintf(o + n, cap - n, "%s", eol);
    return n;
}

static int values_equal(const float *a, const float *b, int n)
{
    return memcmp(a, b, (size_t)n * sizeof *a) == 0;
}

/* ---- "0 Avatarname \0", the line, " ||\r\n\0" --------------------------- */

static void test_nul_server(void)
{
    static const char *const eols[] = {"\n", "\r\n", ""};
    static uint8_t stream[3 * 4096];
    static float want[3][NV];
    static seen s;
    for (size_t e = 0; e < 3; e++) {
        size_t n = 0, writes[9];
        int nw = 0;
        for (int k = 0; k < 3; k++) {
            memcpy(stream + n, "0 Avatarname \0", 14);
            n += 14;
            writes[nw++] = n;
            n += motion_line((char *)stream + n, sizeof stream - n, want[k], k, 6, eols[e]);
            writes[nw++] = n;
            memcpy(stream + n, " ||\r\n\0", 6);
            n += 6;
            writes[nw++] = n;
        }
        /* As the server writes it (three writes a frame), then cut in two
         * at every offset. */
        long bad = 0;
        for (size_t cut = 0; cut <= n + 1; cut++) {
            pnb_axis_decoder *d = new_decoder();
            memset(&s, 0, sizeof s);
            if (cut == n + 1) decode_cut(d, stream, n, writes, nw - 1, &s);
            else decode_cut(d, stream, n, &cut, 1, &s);
            const pnb_axis_stats *st = pnb_axis_decoder_stats(d);
            int ok = s.n == 3 && st->skipped_bytes == 0 && st->rejected_frames == 0 &&
                     st->invalid_frames == 0;
            for (int k = 0; ok && k < 3; k++)
                ok = s.idx[k] == 0 && s.id[k][0] == 0 && !strcmp(s.name[k], "Avatarname") &&
                     s.nvalues[k] == NV && values_equal(s.v[k], want[k], NV) &&
                     s.decimals[k] == 6 && s.breaks[k] == 1;
            if (!ok && bad++ < 3)
                CHECK_FAIL_AT("eol %zu, cut at %zu: %d frames, skipped %llu, rejected %llu", e,
                              cut, s.n, (unsigned long long)st->skipped_bytes,
                              (unsigned long long)st->rejected_frames);
            pnb_axis_decoder_destroy(d);
        }
        CHECK_INT(bad, 0);
    }
    /* Byte by byte as well, and the raw bytes are the frame's through "||". */
    pnb_axis_decoder *d = new_decoder();
    memset(&s, 0, sizeof s);
    size_t n = 0;
    memcpy(stream, "0 Avatarname \0", 14);
    n = 14 + motion_line((char *)stream + 14, sizeof stream - 14, want[0], 5, 6, "\n");
    memcpy(stream + n, " ||\r\n\0", 6);
    size_t cuts[4096];
    for (size_t i = 0; i < n + 5; i++) cuts[i] = i + 1;
    decode_cut(d, stream, n + 6, cuts, (int)(n + 5), &s);
    CHECK_INT(s.n, 1);
    CHECK_INT(s.raw_len[0], n + 3);
    CHECK(memcmp(s.raw[0], stream, n + 3) == 0);
    pnb_axis_decoder_destroy(d);
}

/* ---- an index that is a word ------------------------------------------- */

static void test_word_index(void)
{
    static uint8_t stream[3 * 4096];
    static float want[NV];
    static seen s;
    size_t n = 0, start[3];
    const char *ids[3] = {"mock_ID", "0", "4294967296"}; /* the last is above 2^32 - 1 */
    for (int k = 0; k < 3; k++) {
        start[k] = n;
        n += (size_t)snprintf((char *)stream + n, sizeof stream - n, "%s mock_name ", ids[k]);
        n += motion_line((char *)stream + n, sizeof stream - n, want, 1, 2, "");
        n += (size_t)snprintf((char *)stream + n, sizeof stream - n, " ||\n");
    }
    long bad = 0;
    for (size_t cut = 0; cut <= n; cut++) {
        pnb_axis_decoder *d = new_decoder();
        memset(&s, 0, sizeof s);
        decode_cut(d, stream, n, &cut, 1, &s);
        int ok = s.n == 3;
        for (int k = 0; ok && k < 3; k++) {
            size_t len = (k < 2 ? start[k + 1] : n) - start[k] - 1; /* without the LF */
            ok = !strcmp(s.name[k], "mock_name") && values_equal(s.v[k], want, NV) &&
                 s.decimals[k] == 2 && s.breaks[k] == 0 && s.raw_len[k] == len &&
                 memcmp(s.raw[k], stream + start[k], len) == 0;
        }
        ok = ok && !strcmp(s.id[0], "mock_ID") && s.idx[0] == 0 && s.id[1][0] == 0 &&
             s.idx[1] == 0 && !strcmp(s.id[2], "4294967296") && s.idx[2] == 0;
        if (!ok && bad++ < 3) CHECK_FAIL_AT("cut at %zu: %d frames", cut, s.n);
        pnb_axis_decoder_destroy(d);
    }
    CHECK_INT(bad, 0);
    /* Re-encoded, the word stays and the line is the input's again. */
    pnb_axis_decoder *d = new_decoder();
    pnb_axis_decoder_feed(d, stream, start[1], NULL);
    pnb_axis_frame f;
    CHECK_INT(pnb_axis_decoder_next(d, &f), 1);
    pnb_axis_encoder e;
    pnb_axis_encoder_init(&e, PNB_AXIS_TEXT);
    e.term = PNB_AXIS_TERM_LF;
    static char out[8192];
    long l = pnb_axis_encode(&e, &f, out, sizeof out);
    /* The input has " ||", the encoder "v ||" too: identical bytes. */
    CHECK_INT(l, (long)start[1]);
    CHECK(l > 0 && memcmp(out, stream, start[1]) == 0);
    pnb_axis_decoder_destroy(d);
}

/* ---- decimals: what comes in at D decimals goes out at D ---------------- */

/* Decodes one text line and re-encodes it; returns the output length. */
static long reencode(const char *line, char *out, size_t cap, int *decimals)
{
    pnb_axis_decoder *d = new_decoder();
    pnb_axis_decoder_feed(d, line, strlen(line), NULL);
    pnb_axis_frame f;
    long l = -1;
    if (pnb_axis_decoder_next(d, &f) == 1) {
        pnb_axis_encoder e;
        pnb_axis_encoder_init(&e, PNB_AXIS_TEXT);
        *decimals = f.decimals;
        l = pnb_axis_encode(&e, &f, out, cap - 1);
        out[l < 0 ? 0 : l] = 0;
    }
    pnb_axis_decoder_destroy(d);
    return l;
}

static void test_decimals(void)
{
    static char line[8192], out[8192], expect[8192];
    static float v[NV];
    for (int dec = 0; dec <= 6; dec++) {
        int n = snprintf(line, sizeof line, "3 Take ");
        n += (int)motion_line(line + n, sizeof line - (size_t)n, v, dec, dec, " ||\r\n");
        int got = -1;
        long l = reencode(line, out, sizeof out, &got);
        CHECK_INT(got, dec);
        /* Up to 4 decimals float32 holds every value here (|v| < 512):
         * the very bytes.  At 5 and 6 the last digit may move to the
         * float's nearest decimal; the values stay bit-identical. */
        if (dec <= 4)
            CHECK_MSG(l == n && strcmp(out, line) == 0, "%d decimals: not the input's bytes", dec);
        int again = -1;
        static char out2[8192];
        reencode(out, out2, sizeof out2, &again);
        CHECK_INT(again, dec);
        CHECK_STR(out2, out);
        pnb_axis_decoder *d = new_decoder();
        pnb_axis_decoder_feed(d, out, strlen(out), NULL);
        pnb_axis_frame f;
        CHECK_INT(pnb_axis_decoder_next(d, &f), 1);
        CHECK_MSG(f.nvalues == NV && values_equal(f.values, v, NV), "%d decimals: values moved",
                  dec);
        pnb_axis_decoder_destroy(d);
    }
    /* Shortest forms and exponents: the most decimals among them, fixed. */
    snprintf(line, sizeof line, "0 A 0.4 -20 1.75 1e-06 -0 2.5e1");
    size_t n = strlen(line);
    for (int i = 6; i < NV; i++) n += (size_t)snprintf(line + n, sizeof line - n, " %d", i);
    snprintf(line + n, sizeof line - n, " ||\r\n");
    snprintf(expect, sizeof expect, "0 A 0.400000 -20.000000 1.750000 0.000001 -0.000000 25.000000");
    n = strlen(expect);
    for (int i = 6; i < NV; i++) n += (size_t)snprintf(expect + n, sizeof expect - n, " %d.000000", i);
    snprintf(expect + n, sizeof expect - n, " ||\r\n");
    int got = -1;
    reencode(line, out, sizeof out, &got);
    CHECK_INT(got, 6);
    CHECK_STR(out, expect);
    /* A frame made here (no decimals of its own) takes the encoder's, and
     * a small value is never in exponent form. */
    float w[3] = {1e-6f, -123.456f, 1e-5f};
    pnb_axis_frame f = {0};
    snprintf(f.avatar_name, sizeof f.avatar_name, "Avatar00");
    f.nvalues = 3;
    f.values = w;
    pnb_axis_encoder e;
    pnb_axis_encoder_init(&e, PNB_AXIS_TEXT);
    long l = pnb_axis_encode(&e, &f, out, sizeof out - 1);
    out[l < 0 ? 0 : l] = 0;
    CHECK_STR(out, "0 Avatar00 0.000001 -123.456001 0.000010 ||\r\n");
}

/* ---- a bogus binary header --------------------------------------------- */

static size_t binary_frame(uint8_t *o, size_t cap, float *v, int seed, uint32_t fi)
{
    for (int i = 0; i < NV; i++) v[i] = (float)(100.0 * sin(0.1 * i + seed));
    pnb_axis_frame f = {0};
    snprintf(f.avatar_name, sizeof f.avatar_name, "Avatar00");
    f.nvalues = NV;
    f.values = v;
    pnb_axis_encoder e;
    pnb_axis_encoder_init(&e, PNB_AXIS_BINARY);
    e.frame_index = fi;
    long l = pnb_axis_encode(&e, &f, o, cap);
    CHECK(l > 0);
    return l > 0 ? (size_t)l : 0;
}

static size_t bogus_header(uint8_t *o, uint16_t count)
{
    memset(o, 0, 64);
    o[0] = 0xFF, o[1] = 0xDD, o[4] = 1, o[5] = 1;
    o[6] = (uint8_t)count, o[7] = (uint8_t)(count >> 8);
    memcpy(o + 14, "Bogus", 5);
    o[62] = 0xFF, o[63] = 0xEE;
    return 64;
}

static void test_bogus_header(void)
{
    static uint8_t stream[16 * 1024];
    static float want[8][NV];
    static seen s;
    /* A bogus header, 8 valid binary frames; then the same before text. */
    size_t n = bogus_header(stream, 65535);
    for (int k = 0; k < 8; k++) n += binary_frame(stream + n, sizeof stream - n, want[k], k, (uint32_t)k);
    long bad = 0;
    for (size_t cut = 0; cut <= n; cut += (cut < 200 ? 1 : 37)) {
        pnb_axis_decoder *d = new_decoder();
        memset(&s, 0, sizeof s);
        decode_cut(d, stream, n, &cut, 1, &s);
        int ok = s.n == 8 && pnb_axis_decoder_stats(d)->rejected_frames == 1;
        for (int k = 0; ok && k < 8; k++) ok = values_equal(s.v[k], want[k], NV);
        if (!ok && bad++ < 3) CHECK_FAIL_AT("binary, cut at %zu: %d of 8 frames", cut, s.n);
        pnb_axis_decoder_destroy(d);
    }
    CHECK_INT(bad, 0);
    size_t cuts[64];
    int nc = 0;
    for (size_t c = 1500; c < n && nc < 64; c += 1500) cuts[nc++] = c;
    pnb_axis_decoder *d = new_decoder();
    memset(&s, 0, sizeof s);
    decode_cut(d, stream, n, cuts, nc, &s);
    CHECK_INT(s.n, 8);
    CHECK_INT(pnb_axis_decoder_stats(d)->rejected_bytes, 64);
    pnb_axis_decoder_destroy(d);

    n = bogus_header(stream, 65535);
    for (int k = 0; k < 4; k++) {
        n += (size_t)snprintf((char *)stream + n, sizeof stream - n, "0 Avatar00 ");
        n += motion_line((char *)stream + n, sizeof stream - n, want[k], k, 2, " ||\r\n");
    }
    d = new_decoder();
    memset(&s, 0, sizeof s);
    decode_cut(d, stream, n, cuts, 1, &s);
    CHECK_INT(s.n, 4);
    for (int k = 0; k < 4 && k < s.n; k++) CHECK(values_equal(s.v[k], want[k], NV));
    pnb_axis_decoder_destroy(d);
}

/* ---- NaN, inf and hex ---------------------------------------------------- */

static void test_non_finite(void)
{
    static const char *const odd[] = {"nan", "nan(123)", "-inf", "inf", "infinity", "0x1p3",
                                      "-0X1.8P-3", "1e39", "NAN", "-nan"};
    const int nodd = (int)(sizeof odd / sizeof odd[0]);
    static uint8_t stream[64 * 1024];
    static float want[NV];
    static seen s;
    /* Each odd token in a frame of its own between good frames. */
    size_t n = 0;
    for (int k = 0; k < nodd; k++) {
        n += (size_t)snprintf((char *)stream + n, sizeof stream - n, "0 Good ");
        n += motion_line((char *)stream + n, sizeof stream - n, want, 7, 2, " ||\r\n");
        n += (size_t)snprintf((char *)stream + n, sizeof stream - n, "0 Odd %s", odd[k]);
        for (int i = 1; i < NV; i++) n += (size_t)snprintf((char *)stream + n, sizeof stream - n, " %d.5", i);
        n += (size_t)snprintf((char *)stream + n, sizeof stream - n, " ||\r\n");
    }
    static const size_t chunks[] = {1, 7, 1500, 65536};
    for (size_t c = 0; c < 4; c++) {
        size_t cuts[64 * 1024];
        int nc = 0;
        for (size_t p = chunks[c]; p < n; p += chunks[c]) cuts[nc++] = p;
        pnb_axis_decoder *d = new_decoder();
        memset(&s, 0, sizeof s);
        decode_cut(d, stream, n, cuts, nc, &s);
        const pnb_axis_stats *st = pnb_axis_decoder_stats(d);
        CHECK_MSG(s.n == nodd, "chunk %zu: %d frames, expected the %d good ones", chunks[c], s.n,
                  nodd);
        int good = 1;
        for (int k = 0; k < s.n && k < MAXF; k++)
            good &= !strcmp(s.name[k], "Good") && values_equal(s.v[k], want, NV);
        CHECK(good);
        CHECK_INT(st->invalid_frames, nodd);
        CHECK_INT(st->rejected_frames, 0);
        CHECK_INT(st->skipped_bytes, 0);
        pnb_axis_decoder_destroy(d);
    }
    /* Binary: a quiet NaN, a signalling NaN with a payload, +inf, -inf. */
    static const uint32_t bits[] = {0x7FC00000u, 0x7F800123u, 0x7F800000u, 0xFF800000u};
    n = 0;
    for (int k = 0; k < 4; k++) {
        n += binary_frame(stream + n, sizeof stream - n, want, 1, (uint32_t)(2 * k));
        size_t at = n;
        n += binary_frame(stream + n, sizeof stream - n, want, 1, (uint32_t)(2 * k + 1));
        uint8_t *q = stream + at + 64 + 4 * (size_t)(17 * k); /* float32 LE */
        for (int b = 0; b < 4; b++) q[b] = (uint8_t)(bits[k] >> (8 * b));
    }
    pnb_axis_decoder *d = new_decoder();
    memset(&s, 0, sizeof s);
    size_t cut = 1500;
    decode_cut(d, stream, n, &cut, 1, &s);
    CHECK_INT(s.n, 4);
    CHECK_INT(pnb_axis_decoder_stats(d)->invalid_frames, 4);
    CHECK_INT(pnb_axis_decoder_stats(d)->rejected_frames, 0);
    pnb_axis_decoder_destroy(d);
}

int main(void)
{
    test_nul_server();
    test_word_index();
    test_decimals();
    test_bogus_header();
    test_non_finite();
    return check_summary("test_axis_peers");
}
