/* Axis Neuron wire codecs: the streaming decoder and the encoders.
 *
 * Decoder model.  The decoder looks at a "window" of bytes that begins at
 * the start of the frame being assembled (the attempt).  When it has no
 * partial frame the window is the caller's chunk itself, so a frame that
 * lies wholly inside one chunk is parsed in place and its raw pointer points
 * into the chunk.  A frame cut by the chunk's end is copied into the
 * decoder's buffer, and the next chunk is appended to it only as far as
 * that frame needs (binary: its exact size; text: through the next "||").
 * Whatever of that append turns out not to belong to the frame is given
 * back to the chunk, so parsing returns to in-place mode right away.
 *
 * The text parser is incremental: it keeps how many tokens and values it
 * has read, and resumes at the last incomplete token, so a frame split over
 * many tiny chunks still costs one pass.  A failed text attempt restarts at
 * the latest token where a frame could still begin (see text_fail), which
 * keeps resync linear in the input.
 */
#include "src/axis/axis.h"

#include <stdlib.h>
#include <string.h>

#include "src/axis/axis_float.h"

static uint32_t ld16(const uint8_t *p) { return (uint32_t)p[0] | (uint32_t)p[1] << 8; }
static uint32_t ld32(const uint8_t *p)
{
    return (uint32_t)p[0] | (uint32_t)p[1] << 8 | (uint32_t)p[2] << 16 | (uint32_t)p[3] << 24;
}

/* Copies n float32 LE from src to dst and returns 1 when none is a NaN or
 * an infinity.  An exponent of all ones is the only one that carries into
 * bit 31 when its lowest bit is added: the test is branch-free, and with
 * SSE2 it runs over the copy (in L1 by then) 16 values a step, in four
 * accumulators so that the ORs do not wait on each other. */
static int load_f32le(float *dst, const uint8_t *src, size_t n)
{
    uint32_t acc = 0;
    size_t i = 0;
    if (PNB_AXIS_LE_HOST) {
        memcpy(dst, src, n * 4);
#if PNB_AXIS_SSE2
        const __m128i em = _mm_set1_epi32(0x7F800000), lo = _mm_set1_epi32(0x00800000);
        __m128i a0 = _mm_setzero_si128(), a1 = a0, a2 = a0, a3 = a0;
        for (; i + 16 <= n; i += 16) {
            const __m128i *q = (const __m128i *)(const void *)(dst + i);
            a0 = _mm_or_si128(a0, _mm_add_epi32(_mm_and_si128(_mm_loadu_si128(q), em), lo));
            a1 = _mm_or_si128(a1, _mm_add_epi32(_mm_and_si128(_mm_loadu_si128(q + 1), em), lo));
            a2 = _mm_or_si128(a2, _mm_add_epi32(_mm_and_si128(_mm_loadu_si128(q + 2), em), lo));
            a3 = _mm_or_si128(a3, _mm_add_epi32(_mm_and_si128(_mm_loadu_si128(q + 3), em), lo));
        }
        __m128i all = _mm_or_si128(_mm_or_si128(a0, a1), _mm_or_si128(a2, a3));
        acc = _mm_movemask_ps(_mm_castsi128_ps(all)) ? 0x80000000u : 0;
#endif
    }
    for (; i < n; i++) {
        uint32_t u = ld32(src + 4 * i);
        memcpy(&dst[i], &u, 4);
        acc |= (u & 0x7F800000u) + 0x00800000u;
    }
    return !(acc & 0x80000000u);
}

/* ---- names and layouts ------------------------------------------------- */

const char *pnb_axis_format_name(pnb_axis_format f)
{
    switch (f) {
    case PNB_AXIS_TEXT: return "text";
    case PNB_AXIS_BINARY: return "binary";
    case PNB_AXIS_BINARY_OLD: return "binary-old";
    }
    return "?";
}

int pnb_axis_format_from_name(const char *name)
{
    if (!name) return -1;
    if (!strcmp(name, "text")) return PNB_AXIS_TEXT;
    if (!strcmp(name, "binary") || !strcmp(name, "bin")) return PNB_AXIS_BINARY;
    if (!strcmp(name, "binary-old") || !strcmp(name, "old")) return PNB_AXIS_BINARY_OLD;
    return -1;
}

int pnb_axis_layout_count(int with_disp, int with_reference)
{
    return (with_disp ? 354 : 180) + (with_reference ? 6 : 0);
}

/* The decoder's own token parser on a padded copy, so that tests reach
 * every path the decoder takes. */
int pnb_axis_parse_float(const char *s, size_t len, float *out)
{
    uint8_t tmp[160];
    if (len == 0 || len > sizeof tmp - 32) return -1;
    memcpy(tmp, s, len);
    memset(tmp + len, ' ', sizeof tmp - len);
    for (size_t k = 0; k < len; k++)
        if (cls[tmp[k]] & (C_WS | C_NUL | C_PIPE)) return -1;
    size_t te = 0;
    float v = 0;
    int dec, r = parse_value(tmp, 0, sizeof tmp, sizeof tmp - 24, &v, &dec, &te);
    if (te != len) return -1;
    if (r < 1) return r == -2 ? -2 : -1;
    *out = v;
    return 0;
}

/* ---- decoder ----------------------------------------------------------- */

enum { K_NONE, K_TEXT, K_BIN };
enum { R_MORE, R_FRAME, R_SKIP, R_REJECT };

typedef struct count_entry {
    int n;
    uint8_t disp, ref;
} count_entry;

struct pnb_axis_decoder {
    uint8_t *buf;          /* (cap) the partial frame, starting at buf[0] */
    size_t cap, len;
    size_t appended;       /* buf's last `appended` bytes are in[in_pos - appended, in_pos) */
    size_t drop;           /* an emitted frame at buf's front, removed on the next call */
    int fresh;             /* 1: step buf again before appending more */
    const uint8_t *in;     /* the chunk being decoded (borrowed) */
    size_t in_len, in_pos;
    float *vals;           /* (PNB_AXIS_MAX_VALUES) decoded values */
    count_entry counts[PNB_AXIS_MAX_COUNTS];
    int ncounts;
    pnb_axis_header_mode hdr;
    /* The attempt; offsets are from the window's start. */
    int kind;
    size_t tpos;           /* text: where tokenising resumes */
    size_t tprev;          /* text: start of the last complete token */
    int ntok, nv;          /* text: tokens and values read */
    int maxdec;            /* text: most decimals among the values read */
    int invalid;           /* text: a value was NaN, inf, hex or out of range */
    int brk;               /* text: C_BRK when a line-splitting separator was seen */
    size_t bin_total;      /* binary: frame size once the header is known */
    pnb_axis_frame fr;     /* the frame being filled */
    pnb_axis_stats st;
    void (*on_invalid)(void *user, const char *avatar_name);
    void *invalid_user;
};

/* A frame dropped for a non-finite value: counted, and told. */
static void count_invalid(pnb_axis_decoder *d)
{
    d->st.invalid_frames++;
    if (d->on_invalid) d->on_invalid(d->invalid_user, d->fr.avatar_name);
}

static void attempt_reset(pnb_axis_decoder *d)
{
    d->kind = K_NONE;
    d->tpos = d->tprev = 0;
    d->ntok = d->nv = 0;
    d->maxdec = d->invalid = d->brk = 0;
    d->bin_total = 0;
}

/* Garbage in p[0..n): the bytes that are not separators. */
static uint64_t count_garbage(const uint8_t *p, size_t n)
{
    uint64_t c = 0;
    for (size_t i = 0; i < n; i++) c += !(cls[p[i]] & C_WS);
    return c;
}

static const count_entry *lookup_count(const pnb_axis_decoder *d, int n)
{
    for (int i = 0; i < d->ncounts; i++)
        if (d->counts[i].n == n) return &d->counts[i];
    return NULL;
}

static int accepts_binary(const pnb_axis_decoder *d, uint32_t n, uint32_t disp, uint32_t ref)
{
    for (int i = 0; i < d->ncounts; i++)
        if ((uint32_t)d->counts[i].n == n && d->counts[i].disp == disp && d->counts[i].ref == ref)
            return 1;
    return 0;
}

/* A text attempt failed at token ntok (which starts at ts).  A frame can
 * begin inside this attempt only where its IDX, NAME and values fit the
 * tokens already read.  The failing token is neither a value nor "||", so a
 * frame that begins earlier than the token before it would have to take the
 * failing token as a value: the only candidate left is the previous token
 * (as IDX, with the failing token as NAME).  Everything before it is
 * garbage.  An IDX fails only at a byte it may not hold (restart there:
 * that byte is garbage or a binary header); a NAME only when it starts with
 * '|' or holds a control byte (restart at the NAME). */
static int text_fail(pnb_axis_decoder *d, const uint8_t *p, size_t ts, size_t *adv)
{
    size_t restart = d->ntok < 2 ? ts : d->tprev;
    d->st.skipped_bytes += count_garbage(p, restart);
    attempt_reset(d);
    *adv = restart;
    return R_SKIP;
}

/* IDX as a number: decimal digits only, below 2^32; else 0 and id = the
 * token (cut to the name size). */
static void set_index(pnb_axis_frame *f, const uint8_t *s, size_t len)
{
    uint64_t idx = 0;
    size_t k = 0;
    while (k < len && k < 11 && (cls[s[k]] & C_DIG)) idx = idx * 10 + (uint64_t)(s[k++] - '0');
    if (k == len && idx <= UINT32_MAX) {
        f->avatar_index = (uint32_t)idx;
        f->avatar_id[0] = 0;
        return;
    }
    size_t n = len < PNB_AXIS_NAME_MAX - 1 ? len : PNB_AXIS_NAME_MAX - 1;
    f->avatar_index = 0;
    memcpy(f->avatar_id, s, n);
    f->avatar_id[n] = 0;
}

/* 1 when s[0..n) holds a control byte (below 0x20, or DEL). */
static int has_control(const uint8_t *s, size_t n)
{
    for (size_t k = 0; k < n; k++)
        if (s[k] < 0x20 || s[k] == 0x7F) return 1;
    return 0;
}

static int step_text(pnb_axis_decoder *d, const uint8_t *p, size_t n, size_t *adv)
{
    size_t lim = n < d->cap ? n : d->cap;
    size_t i = d->tpos, ts = 0;
    int brk = d->brk;
    /* IDX and NAME. */
    while (d->ntok < 2) {
        while (i < lim && (cls[p[i]] & C_WS)) brk |= cls[p[i++]];
        if (i >= lim) goto more;
        ts = i;
        size_t te = i;
        if (d->ntok == 0) {
            /* IDX: a run of C_ID bytes that a separator ends. */
            while (te < lim && (cls[p[te]] & C_ID)) te++;
            if (te >= lim) goto more;
            if (!(cls[p[te]] & C_WS)) return text_fail(d, p, te > i ? te : i + 1, adv);
            set_index(&d->fr, p + i, te - i);
        } else {
            /* NAME: any run of non-space, non-NUL bytes not starting "|"
             * and without control bytes, so that every name taken is one
             * the text encoder writes back. */
            while (te < lim && !(cls[p[te]] & C_WS)) te++;
            if (te >= lim) goto more;
            if (p[i] == '|' || has_control(p + i, te - i)) return text_fail(d, p, ts, adv);
            size_t nl = te - i < PNB_AXIS_NAME_MAX - 1 ? te - i : PNB_AXIS_NAME_MAX - 1;
            memcpy(d->fr.avatar_name, p + i, nl);
            d->fr.avatar_name[nl] = 0;
        }
        d->tprev = ts;
        d->ntok++;
        i = te;
    }

    /* Values until "||": the hot loop, with its state in locals. */
    float *vals = d->vals;
    int nv = d->nv, maxdec = d->maxdec, invalid = d->invalid;
    size_t tprev = d->tprev;
    /* Below fast_lim the SWAR parser may read its 17 bytes unchecked. */
    size_t fast_lim = lim > 24 ? lim - 24 : 0;
    enum { T_MORE, T_END, T_FAIL } why = T_MORE;
    for (;;) {
        while (i < lim && (cls[p[i]] & C_WS)) brk |= cls[p[i++]];
        if (i >= lim) break;
        ts = i;
        if (p[i] == '|') {
            if (i + 1 < lim) why = p[i + 1] == '|' ? T_END : T_FAIL;
            break;
        }
        float v = 0;
        int dec = 0;
        size_t te = i;
        int r = parse_value(p, i, lim, fast_lim, &v, &dec, &te);
        if (r == 0) break;
        if (r == -1) {
            why = T_FAIL;
            break;
        }
        if (r == -2) {
            /* A number, but not one a pose can hold: the frame still runs
             * to its "||" (so resync is not needed), then is dropped. */
            invalid = 1;
            dec = 0;
        }
        if (nv < PNB_AXIS_MAX_VALUES) vals[nv] = v;
        if (dec > maxdec) maxdec = dec;
        nv++;
        tprev = ts;
        i = te + (r == 2); /* step over a known space */
    }
    d->nv = nv;
    d->ntok = nv + 2;
    d->tprev = tprev;
    d->maxdec = maxdec;
    d->invalid = invalid;
    d->brk = brk;
    if (why == T_FAIL) return text_fail(d, p, ts, adv);
    if (why == T_MORE) goto more;

    /* "||" at ts ends the frame. */
    size_t end = ts + 2;
    const count_entry *ce = lookup_count(d, nv);
    if (!ce || invalid) {
        if (ce) count_invalid(d);
        else d->st.rejected_frames++;
        d->st.rejected_bytes += end;
        attempt_reset(d);
        *adv = end;
        return R_REJECT;
    }
    d->fr.format = PNB_AXIS_TEXT;
    d->fr.frame_index = 0;
    d->fr.has_frame_index = 0;
    d->fr.with_disp = ce->disp;
    d->fr.with_reference = ce->ref;
    d->fr.nvalues = nv;
    d->fr.values = vals;
    d->fr.decimals = maxdec < PNB_AXIS_MAX_DECIMALS ? maxdec : PNB_AXIS_MAX_DECIMALS;
    d->fr.has_decimals = 1;
    d->fr.raw = p;
    d->fr.raw_len = end;
    d->fr.raw_breaks = (brk & C_BRK) != 0;
    d->st.frames++;
    d->st.text_frames++;
    attempt_reset(d);
    *adv = end;
    return R_FRAME;

more:
    d->brk = brk;
    if (n >= d->cap) {
        /* No "||" within the cap: the frame cannot be kept.  Skipping the
         * whole window bounds memory; a real frame that began inside it
         * would also have needed a "||" inside it to be recoverable. */
        d->st.oversize++;
        d->st.skipped_bytes += count_garbage(p, lim);
        attempt_reset(d);
        *adv = lim;
        return R_SKIP;
    }
    d->tpos = i < lim ? ts : lim;
    return R_MORE;
}

typedef struct bin_header {
    pnb_axis_format format;
    uint32_t count, disp, ref, idx, frame_index;
    const uint8_t *name; /* the 32-byte field */
} bin_header;

/* Reads the two layouts; 0 when the fields cannot be that header. */
static int header_current(const uint8_t *p, bin_header *h)
{
    if (p[8] > 1 || p[9] > 1) return 0;
    h->format = PNB_AXIS_BINARY;
    h->count = ld16(p + 6);
    h->disp = p[8];
    h->ref = p[9];
    h->idx = ld32(p + 10);
    h->name = p + 14;
    h->frame_index = ld32(p + 46);
    return 1;
}

static int header_old(const uint8_t *p, bin_header *h)
{
    h->format = PNB_AXIS_BINARY_OLD;
    h->count = ld32(p + 6);
    h->disp = ld32(p + 10);
    h->ref = ld32(p + 14);
    h->idx = ld32(p + 18);
    h->name = p + 22;
    h->frame_index = 0;
    return h->disp <= 1 && h->ref <= 1 && h->count <= PNB_AXIS_MAX_VALUES;
}

/* Picks the header layout.  Returns 1 (accepted), 0 (a header whose count
 * is not accepted: reject the frame) or -1 (not a header).  In auto mode an
 * old header with 180 values and no flags also reads as a valid current
 * header; the current one would then have an empty name (byte 14 is the old
 * WithReference = 0) with stray bytes after its NUL where the old name
 * lies, which a current header, NUL padded, never has. */
static int pick_header(const pnb_axis_decoder *d, const uint8_t *p, bin_header *h)
{
    bin_header hc = {0}, ho = {0};
    int cv = d->hdr != PNB_AXIS_HDR_OLD && header_current(p, &hc);
    int ov = d->hdr != PNB_AXIS_HDR_CURRENT && header_old(p, &ho);
    int ca = cv && accepts_binary(d, hc.count, hc.disp, hc.ref);
    int oa = ov && accepts_binary(d, ho.count, ho.disp, ho.ref);
    if (ca && oa) {
        *h = (p[14] == 0 && p[22] != 0) ? ho : hc;
        return 1;
    }
    if (ca || oa) {
        *h = ca ? hc : ho;
        return 1;
    }
    if (cv || ov) {
        *h = cv ? hc : ho;
        return 0;
    }
    return -1;
}

/* A frame cut short (a sender restarting mid-frame) would take the start
 * of the next frame as its payload.  Payload floats may hold any bytes, so
 * a next header is only believed with its full signature: FF DD, version
 * 00 00 01 01 and FF EE at +62 (a chance of 2^-64 per position).  Returns
 * the offset of such a header inside p[64..total), or 0.  Headers that
 * begin in the last 63 bytes cannot be checked yet and are not seen. */
static int is_signature(const uint8_t *s)
{
    return s[0] == 0xFF && s[1] == 0xDD && s[2] == 0 && s[3] == 0 && s[4] == 1 && s[5] == 1 &&
           s[62] == 0xFF && s[63] == 0xEE;
}

static size_t embedded_header(const uint8_t *p, size_t total)
{
    /* Candidate starts s in [p + 64, e): the whole header must be there. */
    const uint8_t *s = p + PNB_AXIS_HEADER_SIZE, *e = p + total - (PNB_AXIS_HEADER_SIZE - 1);
#if PNB_AXIS_SSE2
    /* 64 starts per step: most 64-byte blocks of float payload hold no
     * 0xFF at all, and those that do are checked byte by byte. */
    const __m128i ff = _mm_set1_epi8((char)0xFF);
    for (; s + 64 <= e; s += 64) {
        __m128i a0 = _mm_cmpeq_epi8(_mm_loadu_si128((const __m128i *)(const void *)s), ff);
        __m128i a1 = _mm_cmpeq_epi8(_mm_loadu_si128((const __m128i *)(const void *)(s + 16)), ff);
        __m128i a2 = _mm_cmpeq_epi8(_mm_loadu_si128((const __m128i *)(const void *)(s + 32)), ff);
        __m128i a3 = _mm_cmpeq_epi8(_mm_loadu_si128((const __m128i *)(const void *)(s + 48)), ff);
        if (!_mm_movemask_epi8(_mm_or_si128(_mm_or_si128(a0, a1), _mm_or_si128(a2, a3))))
            continue;
        uint64_t m = (uint64_t)(unsigned)_mm_movemask_epi8(a0) |
                     (uint64_t)(unsigned)_mm_movemask_epi8(a1) << 16 |
                     (uint64_t)(unsigned)_mm_movemask_epi8(a2) << 32 |
                     (uint64_t)(unsigned)_mm_movemask_epi8(a3) << 48;
        for (; m; m &= m - 1) {
            const uint8_t *c = s + __builtin_ctzll(m);
            if (c[1] == 0xDD && is_signature(c)) return (size_t)(c - p);
        }
    }
#endif
    for (; s < e; s++)
        if (is_signature(s)) return (size_t)(s - p);
    return 0;
}

static int step_bin(pnb_axis_decoder *d, const uint8_t *p, size_t n, size_t *adv)
{
    if (n < 2) return R_MORE;
    if (p[1] != 0xDD) goto not_header;
    if (n < PNB_AXIS_HEADER_SIZE) return R_MORE;
    if (p[62] != 0xFF || p[63] != 0xEE) goto not_header;
    bin_header h;
    int ok = pick_header(d, p, &h);
    if (ok < 0) goto not_header;
    size_t total = PNB_AXIS_HEADER_SIZE + 4 * (size_t)h.count;
    if (!ok) {
        /* Both tokens are there, but the count is not one we take.  Its
         * payload is not trusted: a bogus count would hide whatever
         * follows, so only the header is dropped and decoding resumes after
         * it (a real frame of another layout then passes as garbage). */
        d->st.rejected_frames++;
        d->st.rejected_bytes += PNB_AXIS_HEADER_SIZE;
        attempt_reset(d);
        *adv = PNB_AXIS_HEADER_SIZE;
        return R_REJECT;
    }
    if (n < total) {
        d->bin_total = total;
        return R_MORE;
    }
    size_t cut = embedded_header(p, total);
    if (cut) {
        d->st.skipped_bytes += count_garbage(p, cut);
        attempt_reset(d);
        *adv = cut;
        return R_SKIP;
    }
    pnb_axis_frame *f = &d->fr;
    f->format = h.format;
    f->avatar_index = h.idx;
    f->avatar_id[0] = 0;
    size_t k = 0;
    while (k < PNB_AXIS_NAME_MAX - 1 && h.name[k]) {
        f->avatar_name[k] = (char)h.name[k];
        k++;
    }
    f->avatar_name[k] = 0;
    f->frame_index = h.frame_index;
    f->has_frame_index = h.format == PNB_AXIS_BINARY;
    f->with_disp = (int)h.disp;
    f->with_reference = (int)h.ref;
    f->nvalues = (int)h.count;
    if (!load_f32le(d->vals, p + PNB_AXIS_HEADER_SIZE, h.count)) {
        count_invalid(d);
        d->st.rejected_bytes += total;
        attempt_reset(d);
        *adv = total;
        return R_REJECT;
    }
    f->values = d->vals;
    f->decimals = 0;
    f->has_decimals = 0;
    f->raw = p;
    f->raw_len = total;
    f->raw_breaks = 0;
    d->st.frames++;
    d->st.binary_frames++;
    attempt_reset(d);
    *adv = total;
    return R_FRAME;

not_header:
    d->st.skipped_bytes++; /* the 0xFF */
    attempt_reset(d);
    *adv = 1;
    return R_SKIP;
}

/* One decision on the window p[0..n), n > 0: a frame, a rejected frame or
 * skipped bytes (*adv bytes consumed), or R_MORE (all n bytes belong to an
 * attempt that needs more; then n < cap). */
static int step(pnb_axis_decoder *d, const uint8_t *p, size_t n, size_t *adv)
{
    if (d->kind == K_NONE) {
        /* A frame begins at a byte an IDX may hold or at 0xFF. */
        size_t i = 0;
        while (i < n && !(cls[p[i]] & (C_ID | C_FF))) i++;
        if (i > 0) {
            d->st.skipped_bytes += count_garbage(p, i);
            *adv = i;
            return R_SKIP;
        }
        d->kind = (cls[p[0]] & C_FF) ? K_BIN : K_TEXT;
    }
    return d->kind == K_TEXT ? step_text(d, p, n, adv) : step_bin(d, p, n, adv);
}

pnb_axis_decoder *pnb_axis_decoder_create(const pnb_axis_decoder_opts *opts, pnb_err *err)
{
    pnb_axis_decoder_opts o = {0};
    if (opts) o = *opts;
    if (o.max_frame_bytes == 0) o.max_frame_bytes = PNB_AXIS_DEFAULT_MAX_FRAME;
    if (o.max_frame_bytes < PNB_AXIS_MIN_MAX_FRAME) {
        pnb_err_set(err, "axis decoder: max_frame_bytes %zu is below the minimum %u",
                    o.max_frame_bytes, PNB_AXIS_MIN_MAX_FRAME);
        return NULL;
    }
    if (o.header != PNB_AXIS_HDR_AUTO && o.header != PNB_AXIS_HDR_CURRENT &&
        o.header != PNB_AXIS_HDR_OLD) {
        pnb_err_set(err, "axis decoder: unknown header mode %d", (int)o.header);
        return NULL;
    }
    pnb_axis_decoder *d = calloc(1, sizeof *d);
    if (!d) goto fail;
    d->cap = o.max_frame_bytes;
    d->hdr = o.header;
    d->on_invalid = o.on_invalid;
    d->invalid_user = o.invalid_user;
    d->buf = malloc(d->cap);
    d->vals = malloc(PNB_AXIS_MAX_VALUES * sizeof *d->vals);
    if (!d->buf || !d->vals) goto fail;
    attempt_reset(d);
    if (!o.no_default_counts) {
        for (int disp = 0; disp <= 1; disp++)
            for (int ref = 0; ref <= 1; ref++)
                if (pnb_axis_decoder_accept(d, pnb_axis_layout_count(disp, ref), disp, ref,
                                            err) < 0)
                    goto fail_quiet;
    }
    return d;
fail:
    pnb_err_set(err, "axis decoder: out of memory (%zu byte buffer)", o.max_frame_bytes);
fail_quiet:
    pnb_axis_decoder_destroy(d);
    return NULL;
}

void pnb_axis_decoder_destroy(pnb_axis_decoder *d)
{
    if (!d) return;
    free(d->buf);
    free(d->vals);
    free(d);
}

int pnb_axis_decoder_accept(pnb_axis_decoder *d, int nvalues, int with_disp,
                            int with_reference, pnb_err *err)
{
    if (nvalues < 1 || nvalues > PNB_AXIS_MAX_VALUES)
        return pnb_err_set(err, "axis decoder: value count %d is outside 1..%d", nvalues,
                           PNB_AXIS_MAX_VALUES);
    if (PNB_AXIS_HEADER_SIZE + 4 * (size_t)nvalues > d->cap)
        return pnb_err_set(err, "axis decoder: %d values do not fit the %zu byte buffer",
                           nvalues, d->cap);
    uint8_t disp = with_disp != 0, ref = with_reference != 0;
    for (int i = 0; i < d->ncounts; i++)
        if (d->counts[i].n == nvalues && d->counts[i].disp == disp && d->counts[i].ref == ref)
            return 0;
    if (d->ncounts == PNB_AXIS_MAX_COUNTS)
        return pnb_err_set(err, "axis decoder: more than %d value counts", PNB_AXIS_MAX_COUNTS);
    d->counts[d->ncounts++] = (count_entry){nvalues, disp, ref};
    return 0;
}

int pnb_axis_decoder_accept_skeleton(pnb_axis_decoder *d, const pnb_skeleton *s, pnb_err *err)
{
    int disp = 0;
    for (int j = 0; j < s->njoints; j++) {
        if (s->joints[j].parent < 0) continue;
        for (int c = 0; c < s->joints[j].nch; c++)
            if (s->joints[j].ch[c] <= PNB_CH_ZPOS) disp = 1;
    }
    if (pnb_axis_decoder_accept(d, s->nchannels, disp, 0, err) < 0) return -1;
    return pnb_axis_decoder_accept(d, s->nchannels + 6, disp, 1, err);
}

int pnb_axis_decoder_feed(pnb_axis_decoder *d, const void *data, size_t len, pnb_err *err)
{
    if (d->in_pos < d->in_len)
        return pnb_err_set(err, "axis decoder: fed before the previous chunk was drained "
                                "(%zu bytes left)", d->in_len - d->in_pos);
    d->in = data;
    d->in_len = data ? len : 0;
    d->in_pos = 0;
    d->appended = 0; /* the buffer's tail no longer mirrors a live chunk */
    d->st.bytes_in += d->in_len;
    return 0;
}

/* How much of the chunk to append to the partial frame in buf. */
static size_t wanted(const pnb_axis_decoder *d, size_t avail)
{
    const uint8_t *q = d->in + d->in_pos;
    size_t need;
    if (d->kind == K_BIN) {
        need = d->len < PNB_AXIS_HEADER_SIZE ? PNB_AXIS_HEADER_SIZE - d->len
                                             : d->bin_total - d->len;
    } else if (d->buf[d->len - 1] == '|' && q[0] == '|') {
        need = 1;
    } else {
        need = avail;
        const uint8_t *s = q, *e = q + avail;
        while ((s = memchr(s, '|', (size_t)(e - s))) != NULL && s + 1 < e) {
            if (s[1] == '|') {
                need = (size_t)(s - q) + 2;
                break;
            }
            s += 2;
        }
        if (need > d->cap - d->len) need = d->cap - d->len;
    }
    return need < avail ? need : avail;
}

static int drained(pnb_axis_decoder *d)
{
    d->in = NULL;
    d->in_len = d->in_pos = 0;
    d->appended = 0;
    return 0;
}

int pnb_axis_decoder_next(pnb_axis_decoder *d, pnb_axis_frame *out)
{
    if (d->drop) {
        d->len -= d->drop;
        memmove(d->buf, d->buf + d->drop, d->len);
        d->drop = 0;
        if (d->appended > d->len) d->appended = d->len;
    }
    for (;;) {
        size_t avail = d->in_len - d->in_pos, adv = 0;
        int r;
        if (d->len == 0) {
            /* In place, on the caller's chunk. */
            if (avail == 0) return drained(d);
            const uint8_t *p = d->in + d->in_pos;
            r = step(d, p, avail, &adv);
            if (r == R_MORE) {
                memcpy(d->buf, p, avail);
                d->len = avail;
                d->fresh = 0;
                d->in_pos = d->in_len;
                return drained(d);
            }
            d->in_pos += adv;
            if (r == R_FRAME) {
                *out = d->fr;
                return 1;
            }
            continue;
        }
        /* A partial frame in buf. */
        if (!d->fresh) {
            if (avail == 0) return drained(d);
            size_t w = wanted(d, avail);
            memcpy(d->buf + d->len, d->in + d->in_pos, w);
            d->len += w;
            d->in_pos += w;
            d->appended += w;
        }
        r = step(d, d->buf, d->len, &adv);
        if (r == R_MORE) {
            d->fresh = 0;
            continue;
        }
        size_t rest = d->len - adv;
        if (rest <= d->appended) {
            /* The rest came from the chunk: give it back and go in place. */
            d->in_pos -= rest;
            d->appended = 0;
            d->len = r == R_FRAME ? adv : 0;
            d->drop = r == R_FRAME ? adv : 0;
        } else if (r == R_FRAME) {
            d->drop = adv;
            d->fresh = 1;
        } else {
            memmove(d->buf, d->buf + adv, rest);
            d->len = rest;
            d->fresh = 1;
        }
        if (r == R_FRAME) {
            *out = d->fr;
            return 1;
        }
    }
}

long pnb_axis_decoder_push(pnb_axis_decoder *d, const void *data, size_t len,
                           pnb_axis_frame_fn fn, void *user, pnb_err *err)
{
    if (pnb_axis_decoder_feed(d, data, len, err) < 0) return -1;
    long n = 0;
    pnb_axis_frame f;
    while (pnb_axis_decoder_next(d, &f) == 1) {
        n++;
        if (fn(user, &f)) break;
    }
    return n;
}

void pnb_axis_decoder_reset(pnb_axis_decoder *d)
{
    attempt_reset(d);
    d->len = d->drop = 0;
    d->fresh = 0;
    drained(d);
}

const pnb_axis_stats *pnb_axis_decoder_stats(const pnb_axis_decoder *d) { return &d->st; }

size_t pnb_axis_decoder_buffered(const pnb_axis_decoder *d) { return d->len - d->drop; }

size_t pnb_axis_decoder_footprint(const pnb_axis_decoder *d)
{
    return sizeof *d + d->cap + PNB_AXIS_MAX_VALUES * sizeof *d->vals;
}
