/* Axis Neuron wire encoders: text frames with a compact float formatter,
 * and the current and old binary headers.  They write into the caller's
 * buffer and never allocate.
 */
#include "src/axis/axis.h"

#include <math.h>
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

/* 10^k for k in -45..54, the range formatting a float32 needs.  Literals
 * are correctly rounded; those beyond 1e22 carry under an ulp of error,
 * far below the 9 digits printed. */
static const double pow10_tab[100] = {
    1e-45, 1e-44, 1e-43, 1e-42, 1e-41, 1e-40, 1e-39, 1e-38, 1e-37, 1e-36,
    1e-35, 1e-34, 1e-33, 1e-32, 1e-31, 1e-30, 1e-29, 1e-28, 1e-27, 1e-26,
    1e-25, 1e-24, 1e-23, 1e-22, 1e-21, 1e-20, 1e-19, 1e-18, 1e-17, 1e-16,
    1e-15, 1e-14, 1e-13, 1e-12, 1e-11, 1e-10, 1e-9, 1e-8, 1e-7, 1e-6,
    1e-5, 1e-4, 1e-3, 1e-2, 1e-1, 1e0, 1e1, 1e2, 1e3, 1e4,
    1e5, 1e6, 1e7, 1e8, 1e9, 1e10, 1e11, 1e12, 1e13, 1e14,
    1e15, 1e16, 1e17, 1e18, 1e19, 1e20, 1e21, 1e22, 1e23, 1e24,
    1e25, 1e26, 1e27, 1e28, 1e29, 1e30, 1e31, 1e32, 1e33, 1e34,
    1e35, 1e36, 1e37, 1e38, 1e39, 1e40, 1e41, 1e42, 1e43, 1e44,
    1e45, 1e46, 1e47, 1e48, 1e49, 1e50, 1e51, 1e52, 1e53, 1e54,
};
#define POW10(k) pow10_tab[(k) + 45]

static const uint32_t pow10_u32[10] = {
    1u, 10u, 100u, 1000u, 10000u, 100000u, 1000000u, 10000000u, 100000000u, 1000000000u,
};

int pnb_axis_format_float(char *buf, float vf, int digits)
{
    char *o = buf;
    double v = (double)vf;
    if (digits < 1) digits = 1;
    if (digits > 9) digits = 9;
    if (isnan(v)) {
        memcpy(o, "nan", 3);
        return 3;
    }
    if (signbit(v)) {
        *o++ = '-';
        v = -v;
    }
    if (isinf(v)) {
        memcpy(o, "inf", 3);
        return (int)(o - buf) + 3;
    }
    if (v == 0) {
        *o++ = '0';
        return (int)(o - buf);
    }
    /* e10 = floor(log10 v), from the binary exponent and one comparison;
     * the estimate is low by at most one. */
    int e2;
    frexp(v, &e2);
    int e10 = (int)floor((e2 - 1) * 0.30102999566398120);
    if (e10 + 1 <= 54 && v >= POW10(e10 + 1)) e10++;
    uint32_t n = 0;
    for (int tries = 0; tries < 3; tries++) {
        int sh = digits - 1 - e10;
        if (sh < -54 || sh > 54) break; /* unreachable for finite floats */
        double p10 = POW10(sh < 0 ? -sh : sh);
        double s = sh < 0 ? v / p10 : v * p10;
        n = (uint32_t)s;
        double frac = s - (double)n;
        if (frac > 0.5) {
            n++;
        } else if (frac == 0.5) {
            /* A tie in double.  Round half to even, as printf does, when it
             * is a true tie (s exact); otherwise the true value lies on one
             * side we cannot see, and rounding up is within the bound. */
            int exact = (sh < 0 ? -sh : sh) <= 22 &&
                        (sh < 0 ? fma(s, p10, -v) : fma(v, p10, -s)) == 0;
            if (!exact || (n & 1)) n++;
        }
        if (n >= pow10_u32[digits - 1] * (uint64_t)10) e10++;
        else if (n < pow10_u32[digits - 1]) e10--;
        else break;
    }
    if (n >= pow10_u32[digits - 1] * (uint64_t)10) { /* rounding carried over */
        n = pow10_u32[digits - 1];
        e10++;
    }
    int nd = digits;
    while (nd > 1 && n % 10 == 0) {
        n /= 10;
        nd--;
    }
    char ds[10];
    for (int k = nd - 1; k >= 0; k--) {
        ds[k] = (char)('0' + n % 10);
        n /= 10;
    }
    if (e10 < -4 || e10 >= digits) {
        *o++ = ds[0];
        if (nd > 1) {
            *o++ = '.';
            memcpy(o, ds + 1, (size_t)nd - 1);
            o += nd - 1;
        }
        *o++ = 'e';
        *o++ = e10 < 0 ? '-' : '+';
        int ae = e10 < 0 ? -e10 : e10;
        *o++ = (char)('0' + ae / 10);
        *o++ = (char)('0' + ae % 10);
    } else if (e10 >= 0) {
        for (int k = 0; k <= e10; k++) *o++ = k < nd ? ds[k] : '0';
        if (nd > e10 + 1) {
            *o++ = '.';
            memcpy(o, ds + e10 + 1, (size_t)(nd - e10 - 1));
            o += nd - e10 - 1;
        }
    } else {
        *o++ = '0';
        *o++ = '.';
        for (int k = 0; k < -e10 - 1; k++) *o++ = '0';
        memcpy(o, ds, (size_t)nd);
        o += nd;
    }
    return (int)(o - buf);
}

void pnb_axis_encoder_init(pnb_axis_encoder *e, pnb_axis_format format)
{
    memset(e, 0, sizeof *e);
    e->format = format;
    e->digits = PNB_AXIS_DEFAULT_DIGITS;
    e->term = PNB_AXIS_TERM_CRLF;
}

#define TEXT_VALUE_MAX 16 /* pnb_axis_format_float's longest output */

size_t pnb_axis_encode_bound(const pnb_axis_encoder *e, int nvalues)
{
    if (nvalues < 0) nvalues = 0;
    if (e->format != PNB_AXIS_TEXT) return PNB_AXIS_HEADER_SIZE + 4 * (size_t)nvalues;
    /* IDX, space, name, space, values with a space each, "||", CRLF. */
    return 10 + 1 + (PNB_AXIS_NAME_MAX - 1) + 1 + (size_t)nvalues * (TEXT_VALUE_MAX + 1) + 2 + 2;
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
    size_t nl = name_len(f->avatar_name);
    if (nl == 0 || f->avatar_name[0] == '|') return -1;
    for (size_t k = 0; k < nl; k++) {
        uint8_t c = (uint8_t)f->avatar_name[k];
        if (c <= ' ' || c == 0x7F) return -1;
    }
    int digits = e->digits ? e->digits : PNB_AXIS_DEFAULT_DIGITS;
    if (digits < 1 || digits > 9) return -1;
    char head[16];
    int hl = 0;
    uint32_t idx = f->avatar_index;
    do {
        head[hl++] = (char)('0' + idx % 10);
        idx /= 10;
    } while (idx);
    if (cap < (size_t)hl + 1 + nl + 1) return -1;
    uint8_t *o = buf, *end = buf + cap;
    while (hl) *o++ = (uint8_t)head[--hl];
    *o++ = ' ';
    memcpy(o, f->avatar_name, nl);
    o += nl;
    *o++ = ' ';
    for (int i = 0; i < f->nvalues; i++) {
        char tmp[TEXT_VALUE_MAX];
        if ((size_t)(end - o) >= TEXT_VALUE_MAX + 1) {
            o += pnb_axis_format_float((char *)o, f->values[i], digits);
        } else {
            int l = pnb_axis_format_float(tmp, f->values[i], digits);
            if ((size_t)(end - o) < (size_t)l + 1) return -1;
            memcpy(o, tmp, (size_t)l);
            o += l;
        }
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
