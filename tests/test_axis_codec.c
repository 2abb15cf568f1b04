/* Axis Neuron codecs, byte by byte: both binary headers (tokens, version,
 * reserved bytes, NUL padding, FrameIndex counting), header auto-detection
 * and modes, avatar names, text encoding (exact output, terminators, caps,
 * bounds, NaN), the float parser against strtof and the formatter against
 * printf. */
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "src/axis/axis.h"
#include "tests/support/check.h"
#include "tests/support/axis_fixture.h"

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
    pnb_err err = {0};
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
    /* Fixed decimals, 6 by default, never an exponent; 123456.789f is
     * 123456.7890625, a true tie at 6 decimals, which goes to even. */
    CHECK_STR(buf, "0 Avatar00 1.500000 -2.000000 0.100000 123456.789062 -0.000000 0.000000 ||\r\n");
    e.term = PNB_AXIS_TERM_LF;
    e.decimals = 2;
    l = pnb_axis_encode(&e, &f, buf, sizeof buf);
    buf[l < 0 ? 0 : l] = 0;
    CHECK_STR(buf, "0 Avatar00 1.50 -2.00 0.10 123456.79 -0.00 0.00 ||\n");
    /* A frame's own decimals win over the encoder's. */
    f.decimals = 0;
    f.has_decimals = 1;
    l = pnb_axis_encode(&e, &f, buf, sizeof buf);
    buf[l < 0 ? 0 : l] = 0;
    CHECK_STR(buf, "0 Avatar00 2 -2 0 123457 -0 0 ||\n");
    f.decimals = PNB_AXIS_MAX_DECIMALS + 1;
    CHECK_INT(pnb_axis_encode(&e, &f, buf, sizeof buf), -1);
    f.has_decimals = 0;
    /* An IDX word is written in place of the number. */
    snprintf(f.avatar_id, sizeof f.avatar_id, "mock_ID");
    l = pnb_axis_encode(&e, &f, buf, sizeof buf);
    buf[l < 0 ? 0 : l] = 0;
    CHECK_STR(buf, "mock_ID Avatar00 1.50 -2.00 0.10 123456.79 -0.00 0.00 ||\n");
    snprintf(f.avatar_id, sizeof f.avatar_id, "a|b");
    CHECK_INT(pnb_axis_encode(&e, &f, buf, sizeof buf), -1);
    f.avatar_id[0] = 0;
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
    e.decimals = PNB_AXIS_MAX_DECIMALS;
    l = pnb_axis_encode(&e, &f, big, sizeof big);
    CHECK(l > 0 && (size_t)l <= pnb_axis_encode_frame_bound(&e, &f));
    for (int i = 0; i < 360; i++) worst[i] = (i & 1 ? -3.4028235e38f : 9.999999e14f) / (float)(1 + i % 3);
    static char huge[32768];
    l = pnb_axis_encode(&e, &f, huge, sizeof huge);
    CHECK(l > 0 && (size_t)l <= pnb_axis_encode_bound(&e, 360));
    CHECK(l > 0 && (size_t)l <= pnb_axis_encode_frame_bound(&e, &f));
    CHECK(pnb_axis_encode_bound(&e, 360) >= pnb_axis_encode_frame_bound(&e, &f));
    /* Realistic frames get a far tighter bound, one the fan-out's 8 KB
     * packets hold. */
    for (int i = 0; i < 360; i++) worst[i] = -179.999999f + (float)i;
    CHECK(pnb_axis_encode_frame_bound(&e, &f) < 8192);
    l = pnb_axis_encode(&e, &f, huge, sizeof huge);
    CHECK(l > 0 && (size_t)l <= pnb_axis_encode_frame_bound(&e, &f));
    /* NaN and infinities cannot be written as text (no decoder takes them). */
    float odd[180];
    for (int i = 0; i < 180; i++) odd[i] = (float)i;
    f.values = odd;
    f.nvalues = 180;
    CHECK(pnb_axis_encode(&e, &f, big, sizeof big) > 0);
    odd[7] = NAN;
    CHECK_INT(pnb_axis_encode(&e, &f, big, sizeof big), -1);
    odd[7] = -INFINITY;
    CHECK_INT(pnb_axis_encode(&e, &f, big, sizeof big), -1);
}

/* An exact midpoint between two floats of [2^17, 2^20), written with all
 * its 5..7 fraction digits: m * 10^-nf misses these by a double ulp, so the
 * fast paths must notice and divide exactly. */
static int midpoint_token(uint64_t *s, char *tok, size_t cap)
{
    int k = (int)rng_range(s, 17, 19), nf = 24 - k;
    double odd = (double)(2 * rng_range(s, 0, (1u << 23) - 1) + 1);
    double mid = ldexp(1.0, k) + odd * ldexp(1.0, k - 24);
    return snprintf(tok, cap, "%s%.*f", (rng_next(s) & 1) ? "-" : "", nf, mid);
}

/* The parser against strtof itself on tokens of every shape, including
 * exact midpoints between floats where a double would round twice. */
static void test_parse_float(void)
{
    uint64_t s = 3;
    char tok[128];
    long bad = 0, n = 400000;
    for (long i = 0; i < n; i++) {
        int l = 0, kind = (int)(rng_next(&s) % 6);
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
        } else if (kind == 5) {
            l = midpoint_token(&s, tok, sizeof tok);
        } else if (kind == 3) {
            /* Exact midpoints with few digits, where the 8-byte path runs:
             * x.5 between floats 1 apart, x.25 / x.75 between floats 0.5
             * apart, and numbers just off them. */
            uint32_t base = (uint32_t)rng_range(&s, 4194304, 9999999);
            static const char *const tails[] = {".5", ".25", ".75", ".5000001", ".4999999", ".125"};
            l = snprintf(tok, sizeof tok, "%s%u%s", (rng_next(&s) & 1) ? "-" : "", base,
                         tails[rng_next(&s) % 6]);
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
        int wok = l > 0 && end == tok + l && isfinite(want); /* overflow is refused */
        int gok = pnb_axis_parse_float(tok, (size_t)l, &got) == 0;
        if (gok != wok || (gok && memcmp(&got, &want, 4))) {
            if (bad++ < 5) CHECK_FAIL_AT("token \"%s\": got %d %.9g, strtof %d %.9g", tok, gok,
                                         (double)got, wok, (double)want);
        }
    }
    CHECK_INT(bad, 0);
    static const char *const cases[] = {"-0", "0", "1e", ".", "-", "+.5", "1.5.2", "nan", "inf",
                                        "-inf", "1e39", "1e-50", "0x10", "7.", "-.25e+2", "1e400",
                                        "nan(123)", "0x1p3", "-0X1.8P-3", "infinity", "INF",
                                        "8388608.5", "8388609.5", "16777217", "0.1", "-179.99"};
    for (size_t i = 0; i < PNB_ARRAY_LEN(cases); i++) {
        char *end;
        float want = strtof(cases[i], &end), got = 0;
        int wok = *end == 0;
        /* strtof's own NaN, infinities, hex and overflow are numbers the
         * decoder refuses (-2): they make a frame invalid. */
        int odd = wok && (!isfinite(want) || strpbrk(cases[i], "xXnNiI") != NULL);
        int rc = pnb_axis_parse_float(cases[i], strlen(cases[i]), &got);
        int same = rc != 0 || memcmp(&got, &want, 4) == 0;
        CHECK_MSG(rc == (odd ? -2 : wok ? 0 : -1) && same,
                  "case \"%s\": got %d %g, strtof %d %g", cases[i], rc, (double)got, wok,
                  (double)want);
    }
    /* The same shapes inside frames, separated by tabs rather than spaces,
     * which sends the decoder down its other 8-byte path. */
    pnb_axis_decoder *d = new_decoder();
    static char text[8192];
    static char toks[180][32];
    long frame_bad = 0;
    for (int fr = 0; fr < 400; fr++) {
        size_t tn = (size_t)snprintf(text, sizeof text, "0\tTabbed");
        for (int k = 0; k < 180; k++) {
            uint32_t base = (uint32_t)rng_range(&s, 1, 9999999);
            static const char *const tails[] = {".5", ".25", ".75", ".125", "", ".0625", ".3"};
            if (k % 3 == 0)
                midpoint_token(&s, toks[k], sizeof toks[k]);
            else
                snprintf(toks[k], sizeof toks[k], "%s%u%s", (rng_next(&s) & 1) ? "-" : "",
                         base, tails[rng_next(&s) % 7]);
            tn += (size_t)snprintf(text + tn, sizeof text - tn, "\t%s", toks[k]);
        }
        tn += (size_t)snprintf(text + tn, sizeof text - tn, "\t||\n");
        pnb_axis_frame f;
        if (decode_one(d, (const uint8_t *)text, tn, &f) != 1) {
            frame_bad++;
            continue;
        }
        for (int k = 0; k < 180; k++) {
            float want = strtof(toks[k], NULL);
            if (memcmp(&want, &f.values[k], 4) && frame_bad++ < 5)
                CHECK_FAIL_AT("tab-separated \"%s\": %.9g, strtof %.9g", toks[k],
                              (double)f.values[k], (double)want);
        }
    }
    CHECK_INT(frame_bad, 0);
    pnb_axis_decoder_destroy(d);
    float z = 1;
    pnb_axis_parse_float("-0.00", 5, &z);
    CHECK(z == 0 && signbit(z));
}

/* The formatter prints exactly what printf "%.*f" prints, for floats of
 * every magnitude, and a value read from a decimal with at most d decimals
 * comes back from d decimals bit-identical. */
static void test_format_float(void)
{
    uint64_t s = 17;
    long mismatch = 0, rt = 0;
    for (int i = 0; i < 150000; i++) {
        uint32_t u = (uint32_t)rng_next(&s);
        float v;
        memcpy(&v, &u, 4);
        if (!isfinite(v)) continue;
        if (i & 1) v = realistic_value(&s, i & 2);
        if (i % 7 == 0) v = (float)((double)rng_range(&s, 0, 2000000) / 8.0 - 125000.0);
        for (int d = 0; d <= PNB_AXIS_MAX_DECIMALS; d++) {
            char a[PNB_AXIS_VALUE_MAX + 1], b[128];
            int la = pnb_axis_format_float(a, v, d);
            a[la < 0 ? 0 : la] = 0;
            snprintf(b, sizeof b, "%.*f", d, (double)v);
            if (strcmp(a, b) && mismatch++ < 5)
                CHECK_FAIL_AT("%.9g at %d decimals: \"%s\", printf \"%s\"", (double)v, d, a, b);
        }
        /* Decimals as written: "%.*f" at k, read back, printed at d >= k. */
        int k = (int)rng_range(&s, 0, 6);
        char src[64], out[PNB_AXIS_VALUE_MAX + 1];
        snprintf(src, sizeof src, "%.*f", k, (double)realistic_value(&s, i & 4));
        float x = strtof(src, NULL), back;
        for (int d = k; d <= PNB_AXIS_MAX_DECIMALS; d++) {
            int l = pnb_axis_format_float(out, x, d);
            rt += pnb_axis_parse_float(out, (size_t)l, &back) != 0 || memcmp(&back, &x, 4) != 0;
        }
        CHECK(pnb_axis_decimals_needed(&x, 1, 0) <= k);
    }
    CHECK_INT(mismatch, 0);
    CHECK_INT(rt, 0);
    char a[PNB_AXIS_VALUE_MAX];
    CHECK_INT(pnb_axis_format_float(a, NAN, 2), -1);
    CHECK_INT(pnb_axis_format_float(a, -INFINITY, 2), -1);
    CHECK_INT(pnb_axis_format_float(a, -3.4028235e38f, 9), 50);
}

int main(void)
{
    test_binary_headers();
    test_names();
    test_text_encoding();
    test_parse_float();
    test_format_float();
    return check_summary("test_axis_codec");
}
