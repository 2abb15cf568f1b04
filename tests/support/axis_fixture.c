#include "tests/support/axis_fixture.h"

#include <math.h>

uint64_t rng_next(uint64_t *s)
{
    uint64_t z = (*s += 0x9E3779B97F4A7C15ull);
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
    return z ^ (z >> 31);
}

static double rng_unit(uint64_t *s)
{
    return (double)(rng_next(s) >> 11) * 0x1p-53;
}

size_t rng_range(uint64_t *s, size_t lo, size_t hi)
{
    return lo + (size_t)(rng_next(s) % (hi - lo + 1));
}

float realistic_value(uint64_t *s, int is_pos)
{
    double span = is_pos ? 300.0 : 180.0;
    int dec = (int)rng_range(s, 2, 6);
    double scale = pow(10.0, dec);
    double v = round((rng_unit(s) * 2 - 1) * span * scale) / scale;
    return (float)v;
}

void fill_frame(tframe *t, uint64_t *s, pnb_axis_format fmt, int disp, int ref)
{
    static const struct { uint32_t idx; const char *name; } avatars[3] = {
        {0, "Avatar00"}, {1, "Performer_B"}, {7, "Third-Suit_with_31_bytes_name_x"},
    };
    int a = (int)rng_range(s, 0, 2);
    memset(t, 0, sizeof *t);
    t->fmt = fmt;
    t->idx = avatars[a].idx;
    snprintf(t->name, sizeof t->name, "%s", avatars[a].name);
    t->disp = disp;
    t->ref = ref;
    t->n = pnb_axis_layout_count(disp, ref);
    t->decimals = (rng_next(s) & 3) == 0 ? 9 : PNB_AXIS_DEFAULT_DECIMALS;
    for (int i = 0; i < t->n; i++) t->v[i] = realistic_value(s, i < 3 || (disp && i % 6 < 3));
    for (int i = 0; i < t->n; i++) {
        if (fmt == PNB_AXIS_TEXT) {
            char tmp[PNB_AXIS_VALUE_MAX + 1];
            int l = pnb_axis_format_float(tmp, t->v[i], t->decimals);
            tmp[l] = 0;
            t->expect[i] = strtof(tmp, NULL);
        } else {
            t->expect[i] = t->v[i];
        }
    }
}

pnb_axis_frame as_frame(const tframe *t)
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

size_t make_garbage(uint64_t *s, uint8_t *o, size_t maxlen)
{
    size_t n = rng_range(s, 1, maxlen);
    for (size_t i = 0; i < n; i++) {
        uint8_t c;
        do c = (uint8_t)rng_next(s);
        while (c == 0 || c == ' ' || (c >= '\t' && c <= '\r'));
        o[i] = c;
    }
    return n;
}

size_t build_stream(tframe *fr, int nf, uint8_t *out, size_t cap, uint64_t *s, int garbage,
                    uint64_t *garbage_bytes)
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
            if (fr[k].fmt == PNB_AXIS_TEXT) out[o++] = (rng_next(s) & 1) ? '\n' : '\0';
        }
        tframe *t = &fr[k];
        pnb_axis_frame f = as_frame(t);
        pnb_axis_encoder *e = t->fmt == PNB_AXIS_TEXT     ? &text
                              : t->fmt == PNB_AXIS_BINARY ? &bin
                                                          : &old;
        e->term = PNB_AXIS_TERM_NONE;
        e->decimals = t->decimals;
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

static void note_bad(run_result *r, const char *what, int k)
{
    if (r->mismatches++ == 0) snprintf(r->first_bad, sizeof r->first_bad, "frame %d: %s", k, what);
}

void compare_frame(run_result *r, const pnb_axis_frame *f, const tframe *t,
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

run_result decode_stream(pnb_axis_decoder *d, const uint8_t *stream, size_t n, size_t chunk,
                         uint64_t seed, const tframe *exp, int nexp)
{
    run_result r = {0};
    size_t pos = 0;
    while (pos < n) {
        size_t c = chunk ? chunk : rng_range(&seed, 1, 4000);
        if (c > n - pos) c = n - pos;
        uint8_t *copy = malloc(c);
        memcpy(copy, stream + pos, c);
        pnb_axis_decoder_feed(d, copy, c, NULL);
        pnb_axis_frame f;
        while (pnb_axis_decoder_next(d, &f) == 1) {
            if (r.frames < nexp) compare_frame(&r, &f, &exp[r.frames], stream, r.frames);
            r.frames++;
        }
        memset(copy, 0xEE, c);
        free(copy);
        pos += c;
    }
    return r;
}

pnb_axis_decoder *new_decoder(void)
{
    pnb_err err = {0};
    pnb_axis_decoder *d = pnb_axis_decoder_create(NULL, &err);
    CHECK_MSG(d != NULL, "create: %s", err.msg);
    return d;
}
