/* Axis Neuron wire encoders: text frames with a fixed-point float
 * formatter, and the current and old binary headers.  They write into the caller's
 * buffer and never allocate.
 */
#include "src/axis/axis.h"

#include <math.h>
#include <stdio.h>
#include <string.h>

static void st16(uint8_t *p, uint32_t v) { p[0] = (uint8_t)v; p[1] = (uint8_t)(v >> 8); }
static void st32(uint8_t *p, uint32_t v)
{
    p[0] = (uint8_t)v;
    p[1] = (uint8_t)(v >> 8);
    p[2] = (uint8_t)(v >> 16);
    p[3] = (uint8_t)(v >> 24);
}

#if defined(__BYTE_ORDER__) && __BYTE_ORDER__ == __ORDER_LITTLE_ENDIAN__
#define PNB_AXIS_LE_HOST 1
#else
#define PNB_AXIS_LE_HOST 0
#endif

static void store_f32le(uint8_t *dst, const float *src, size_t n)
{
    if (PNB_AXIS_LE_HOST) {
        memcpy(dst, src, n * 4);
        return;
    }
    for (size_t i = 0; i < n; i++) {
        uint32_t u;
        memcpy(&u, &src[i], 4);
        st32(dst + 4 * i, u);
    }
}

static const double pow10_d[PNB_AXIS_MAX_DECIMALS + 1] = {
    1e0, 1e1, 1e2, 1e3, 1e4, 1e5, 1e6, 1e7, 1e8, 1e9,
};

static const char digit_pairs[201] =
    "00010203040506070809101112131415161718192021222324252627282930313233343536373839"
    "40414243444546474849505152535455565758596061626364656667686970717273747576777879"
    "8081828384858687888990919293949596979899";

/* Writes n in decimal with at least min digits (zero-padded) ending just
 * before end; returns where the digits begin. */
static char *put_digits(char *end, uint64_t n, int min)
{
    char *q = end;
    while (n >= 100) {
        unsigned r = (unsigned)(n % 100);
        n /= 100;
        q -= 2;
        memcpy(q, digit_pairs + 2 * r, 2);
    }
    if (n >= 10) {
        q -= 2;
        memcpy(q, digit_pairs + 2 * n, 2);
    } else {
        *--q = (char)('0' + n);
    }
    while (end - q < min) *--q = '0';
    return q;
}

int pnb_axis_format_float(char *buf, float vf, int decimals)
{
    if (!isfinite(vf)) return -1;
    if (decimals < 0) decimals = 0;
    if (decimals > PNB_AXIS_MAX_DECIMALS) decimals = PNB_AXIS_MAX_DECIMALS;
    char *o = buf;
    double a = fabs((double)vf);
    double p10 = pow10_d[decimals];
    /* s = a * 10^decimals is computed in double; below 2^52 it and its
     * fraction are exact to the double's precision, and the one case its
     * rounding can hide (s landing exactly on a half) is settled with the
     * exact residual that fma gives: above, below or a true tie (then to
     * even, as printf rounds the exact binary value). */
    if (!(a * p10 < 0x1p52)) {
        /* Beyond 4.5e15 / 10^decimals: rare enough for printf itself. */
        char tmp[PNB_AXIS_VALUE_MAX + 8];
        int l = snprintf(tmp, sizeof tmp, "%.*f", decimals, (double)vf);
        if (l < 0 || l > PNB_AXIS_VALUE_MAX) return -1;
        memcpy(buf, tmp, (size_t)l);
        return l;
    }
    if (signbit(vf)) *o++ = '-';
    double s = a * p10;
    uint64_t n = (uint64_t)s;
    double frac = s - (double)n;
    if (frac > 0.5) {
        n++;
    } else if (frac == 0.5) {
        double r = fma(a, p10, -s);
        if (r > 0 || (r == 0 && (n & 1))) n++;
    }
    char tmp[24];
    char *end = tmp + sizeof tmp;
    char *q = put_digits(end, n, decimals + 1);
    size_t nint = (size_t)(end - q) - (size_t)decimals;
    memcpy(o, q, nint);
    o += nint;
    if (decimals) {
        *o++ = '.';
        memcpy(o, q + nint, (size_t)decimals);
        o += decimals;
    }
    return (int)(o - buf);
}

int pnb_axis_decimals_needed(const float *v, size_t n, int from)
{
    int d = from < 0 ? 0 : from;
    for (size_t i = 0; i < n && d < PNB_AXIS_MAX_DECIMALS; i++) {
        for (;;) {
            char tmp[PNB_AXIS_VALUE_MAX];
            float back;
            int l = pnb_axis_format_float(tmp, v[i], d);
            if (l < 0) return PNB_AXIS_MAX_DECIMALS;
            if (pnb_axis_parse_float(tmp, (size_t)l, &back) == 0 &&
                memcmp(&back, &v[i], sizeof back) == 0)
                break;
            if (++d == PNB_AXIS_MAX_DECIMALS) break;
        }
    }
    return d > PNB_AXIS_MAX_DECIMALS ? PNB_AXIS_MAX_DECIMALS : d;
}

void pnb_axis_encoder_init(pnb_axis_encoder *e, pnb_axis_format format)
{
    memset(e, 0, sizeof *e);
    e->format = format;
    e->decimals = PNB_AXIS_DEFAULT_DECIMALS;
    e->term = PNB_AXIS_TERM_CRLF;
}

/* IDX (a u32 or an id), a space, the name, a space; "||" and CRLF. */
#define TEXT_FRAME_FIXED (2 * (PNB_AXIS_NAME_MAX - 1) + 2 + 4)

size_t pnb_axis_encode_bound(const pnb_axis_encoder *e, int nvalues)
{
    if (nvalues < 0) nvalues = 0;
    if (e->format != PNB_AXIS_TEXT) return PNB_AXIS_HEADER_SIZE + 4 * (size_t)nvalues;
    return TEXT_FRAME_FIXED + (size_t)nvalues * (PNB_AXIS_VALUE_MAX + 1);
}

static int frame_decimals(const pnb_axis_encoder *e, const pnb_axis_frame *f)
{
    return f->has_decimals ? f->decimals : e->decimals;
}

size_t pnb_axis_encode_frame_bound(const pnb_axis_encoder *e, const pnb_axis_frame *f)
{
    int n = f->nvalues < 0 ? 0 : f->nvalues;
    if (e->format != PNB_AXIS_TEXT || !f->values) return pnb_axis_encode_bound(e, n);
    float m = 0;
    for (int i = 0; i < n; i++) {
        float a = fabsf(f->values[i]);
        m = a > m ? a : m; /* a NaN leaves m as it is: such a frame fails to encode */
    }
    int dec = frame_decimals(e, f);
    if (dec < 0 || dec > PNB_AXIS_MAX_DECIMALS || !(m < 1e15f))
        return pnb_axis_encode_bound(e, n);
    /* Integer digits of m once rounded up (9.9996 may print as 10.000). */
    int nint = 1;
    for (double lim = 10; (double)m + 1 >= lim; lim *= 10) nint++;
    size_t per = 1 + (size_t)nint + (dec ? 1 + (size_t)dec : 0) + 1;
    return TEXT_FRAME_FIXED + (size_t)n * per;
}

/* A text token the decoder takes back whole: not empty, no whitespace,
 * control bytes or NUL, not starting with '|'; an IDX also without '|' or
 * 0xFF anywhere. */
static int usable_token(const char *t, size_t n, int is_idx)
{
    if (n == 0 || t[0] == '|') return 0;
    for (size_t k = 0; k < n; k++) {
        uint8_t c = (uint8_t)t[k];
        if (c <= ' ' || c == 0x7F || (is_idx && (c == '|' || c == 0xFF))) return 0;
    }
    return 1;
}

static size_t name_len(const char *name)
{
    size_t n = 0;
    while (n < PNB_AXIS_NAME_MAX - 1 && name[n]) n++;
    return n;
}

static long encode_text(const pnb_axis_encoder *e, const pnb_axis_frame *f, uint8_t *buf,
                        size_t cap)
{
    size_t nl = name_len(f->avatar_name), il = name_len(f->avatar_id);
    if (!usable_token(f->avatar_name, nl, 0)) return -1;
    if (il && !usable_token(f->avatar_id, il, 1)) return -1;
    int dec = frame_decimals(e, f);
    if (dec < 0 || dec > PNB_AXIS_MAX_DECIMALS) return -1;
    char head[16];
    int hl = 0;
    if (!il) {
        uint32_t idx = f->avatar_index;
        do {
            head[hl++] = (char)('0' + idx % 10);
            idx /= 10;
        } while (idx);
    }
    size_t idl = il ? il : (size_t)hl;
    if (cap < idl + 1 + nl + 1) return -1;
    uint8_t *o = buf, *end = buf + cap;
    if (il) {
        memcpy(o, f->avatar_id, il);
        o += il;
    }
    while (hl) *o++ = (uint8_t)head[--hl];
    *o++ = ' ';
    memcpy(o, f->avatar_name, nl);
    o += nl;
    *o++ = ' ';
    for (int i = 0; i < f->nvalues; i++) {
        char tmp[PNB_AXIS_VALUE_MAX];
        int l;
        if ((size_t)(end - o) >= PNB_AXIS_VALUE_MAX + 1) {
            l = pnb_axis_format_float((char *)o, f->values[i], dec);
            if (l < 0) return -1;
        } else {
            l = pnb_axis_format_float(tmp, f->values[i], dec);
            if (l < 0 || (size_t)(end - o) < (size_t)l + 1) return -1;
            memcpy(o, tmp, (size_t)l);
        }
        o += l;
        *o++ = ' ';
    }
    static const char *const terms[] = {"||\r\n", "||\n", "||"};
    const char *t = terms[e->term <= PNB_AXIS_TERM_NONE ? e->term : 0];
    size_t tl = strlen(t);
    if ((size_t)(end - o) < tl) return -1;
    memcpy(o, t, tl);
    o += tl;
    return (long)(o - buf);
}

static long encode_binary(pnb_axis_encoder *e, const pnb_axis_frame *f, uint8_t *o, size_t cap)
{
    size_t total = PNB_AXIS_HEADER_SIZE + 4 * (size_t)f->nvalues;
    if (cap < total) return -1;
    memset(o, 0, PNB_AXIS_HEADER_SIZE);
    st16(o, 0xDDFF);
    o[4] = 1; /* version bytes 00 00 01 01 */
    o[5] = 1;
    uint32_t disp = f->with_disp != 0, ref = f->with_reference != 0;
    size_t nl = name_len(f->avatar_name);
    if (e->format == PNB_AXIS_BINARY) {
        st16(o + 6, (uint32_t)f->nvalues);
        o[8] = (uint8_t)disp;
        o[9] = (uint8_t)ref;
        st32(o + 10, f->avatar_index);
        memcpy(o + 14, f->avatar_name, nl);
        st32(o + 46, e->frame_index);
    } else {
        st32(o + 6, (uint32_t)f->nvalues);
        st32(o + 10, disp);
        st32(o + 14, ref);
        st32(o + 18, f->avatar_index);
        memcpy(o + 22, f->avatar_name, nl);
    }
    st16(o + 62, 0xEEFF);
    if (f->nvalues) store_f32le(o + PNB_AXIS_HEADER_SIZE, f->values, (size_t)f->nvalues);
    if (e->format == PNB_AXIS_BINARY) e->frame_index++;
    return (long)total;
}

long pnb_axis_encode(pnb_axis_encoder *e, const pnb_axis_frame *f, void *buf, size_t cap)
{
    if (!e || !f || !buf || f->nvalues < 0 || f->nvalues > PNB_AXIS_MAX_VALUES ||
        (f->nvalues > 0 && !f->values))
        return -1;
    switch (e->format) {
    case PNB_AXIS_TEXT: return encode_text(e, f, buf, cap);
    case PNB_AXIS_BINARY:
    case PNB_AXIS_BINARY_OLD: return encode_binary(e, f, buf, cap);
    }
    return -1;
}
