/* Internal to src/axis.c: byte classes and the float parsers of the text
 * decoder.  They are static inline so that the per-value path is inlined
 * into the token loop; no other file includes this header.
 */
#ifndef PNB_AXIS_FLOAT_H
#define PNB_AXIS_FLOAT_H

#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#if defined(__SSE2__)
#include <emmintrin.h>
#define PNB_AXIS_SSE2 1
#else
#define PNB_AXIS_SSE2 0
#endif

/* ---- byte classes -------------------------------------------------------- */

/* C_WS: a separator (space, tab, CR, LF, VT, FF, NUL); C_BRK: one that
 * splits lines (all but space and tab); C_ID: a byte an IDX may hold
 * (printable or non-ASCII, but not '|' or 0xFF). */
enum { C_WS = 1, C_NUL = 2, C_DIG = 4, C_FF = 8, C_PIPE = 16, C_ID = 32, C_BRK = 64 };

#define Z (C_WS | C_NUL | C_BRK)
#define S C_WS
#define B (C_WS | C_BRK)
#define F C_FF
#define P C_PIPE
#define D (C_DIG | C_ID)
#define I C_ID
#define _ 0
static const uint8_t cls[256] = {
    Z, _, _, _, _, _, _, _, _, S, B, B, B, B, _, _, /* 00 */
    _, _, _, _, _, _, _, _, _, _, _, _, _, _, _, _, /* 10 */
    S, I, I, I, I, I, I, I, I, I, I, I, I, I, I, I, /* 20 */
    D, D, D, D, D, D, D, D, D, D, I, I, I, I, I, I, /* 30 */
    I, I, I, I, I, I, I, I, I, I, I, I, I, I, I, I, /* 40 */
    I, I, I, I, I, I, I, I, I, I, I, I, I, I, I, I, /* 50 */
    I, I, I, I, I, I, I, I, I, I, I, I, I, I, I, I, /* 60 */
    I, I, I, I, I, I, I, I, I, I, I, I, P, I, I, _, /* 70 */
    I, I, I, I, I, I, I, I, I, I, I, I, I, I, I, I, /* 80 */
    I, I, I, I, I, I, I, I, I, I, I, I, I, I, I, I, /* 90 */
    I, I, I, I, I, I, I, I, I, I, I, I, I, I, I, I, /* A0 */
    I, I, I, I, I, I, I, I, I, I, I, I, I, I, I, I, /* B0 */
    I, I, I, I, I, I, I, I, I, I, I, I, I, I, I, I, /* C0 */
    I, I, I, I, I, I, I, I, I, I, I, I, I, I, I, I, /* D0 */
    I, I, I, I, I, I, I, I, I, I, I, I, I, I, I, I, /* E0 */
    I, I, I, I, I, I, I, I, I, I, I, I, I, I, I, F, /* F0 */
};
#undef Z
#undef S
#undef B
#undef F
#undef P
#undef D
#undef I
#undef _

/* The per-value path must be inlined into the token loop. */
#if defined(__GNUC__)
#define HOT_INLINE static inline __attribute__((always_inline))
#else
#define HOT_INLINE static inline
#endif

#if defined(__BYTE_ORDER__) && __BYTE_ORDER__ == __ORDER_LITTLE_ENDIAN__
#define PNB_AXIS_LE_HOST 1
#else
#define PNB_AXIS_LE_HOST 0
#endif

/* ---- float parsing ----------------------------------------------------- */

static const double pow10_exact[23] = {
    1e0, 1e1, 1e2, 1e3, 1e4, 1e5, 1e6, 1e7, 1e8, 1e9, 1e10, 1e11,
    1e12, 1e13, 1e14, 1e15, 1e16, 1e17, 1e18, 1e19, 1e20, 1e21, 1e22,
};

/* The fast path: [sign] digits [. digits] [e [sign] digits] with at most 19
 * significant digits gathered into an integer m and a power of ten e.  When
 * m <= 2^53 and |e| <= 22, m and 10^|e| are exact doubles, so one multiply
 * or divide gives the correctly rounded double (Clinger).  Rounding that
 * double to float is only wrong when it lands exactly on a midpoint between
 * two floats while the decimal was not; those (about 1 in 2^29) go to
 * strtof, as does everything else the fast path does not cover.  The results
 * never leave the normal float range (1e-22 .. 9e37).  Sets *end to the
 * first byte not read; returns 1 with *out and *dec (the decimals the token
 * is written with) set, 0 for "ask strtof". */
static inline int fast_float(const uint8_t *p, const uint8_t *lim, float *out,
                             const uint8_t **end, int *dec)
{
    int neg = 0;
    if (p < lim && (*p == '-' || *p == '+')) {
        neg = *p == '-';
        p++;
    }
    uint64_t m = 0;
    const uint8_t *ds = p;
    while (p < lim && (unsigned)(*p - '0') < 10) m = m * 10 + (unsigned)(*p++ - '0');
    long nd = p - ds, nfrac = 0;
    if (p < lim && *p == '.') {
        const uint8_t *fs = ++p;
        while (p < lim && (unsigned)(*p - '0') < 10) m = m * 10 + (unsigned)(*p++ - '0');
        nfrac = p - fs;
        nd += nfrac;
    }
    *end = p;
    if (nd == 0 || nd > 19) return 0;
    long e = -nfrac;
    if (p < lim && (*p | 0x20) == 'e') {
        p++;
        int eneg = 0;
        if (p < lim && (*p == '-' || *p == '+')) eneg = *p++ == '-';
        const uint8_t *es = p;
        long x = 0;
        while (p < lim && (unsigned)(*p - '0') < 10 && p - es < 6) x = x * 10 + (*p++ - '0');
        *end = p;
        if (p == es || (p < lim && (unsigned)(*p - '0') < 10)) return 0;
        e += eneg ? -x : x;
    }
    *dec = e < 0 ? (int)-e : 0;
    if (m == 0) {
        *out = neg ? -0.0f : 0.0f;
        return 1;
    }
    if (m > (1ull << 53) || e < -22 || e > 22) return 0;
    double d = (double)m;
    d = e < 0 ? d / pow10_exact[-e] : d * pow10_exact[e];
    uint64_t bits;
    memcpy(&bits, &d, sizeof bits);
    if ((bits & 0x1FFFFFFFu) == 0x10000000u) return 0; /* a float midpoint */
    float f = (float)d;
    *out = neg ? -f : f;
    return 1;
}

#if PNB_AXIS_LE_HOST && defined(__GNUC__)
#define PNB_AXIS_SWAR 1

HOT_INLINE uint64_t ld64le(const uint8_t *p)
{
    uint64_t w;
    memcpy(&w, p, 8);
    return w;
}

/* Number of leading decimal digits in the 8 bytes of w (first byte lowest).
 * t = byte ^ '0' is 0..9 for a digit; adding 0x76 to its low 7 bits sets
 * bit 7 exactly when they are >= 10, without carrying into the next byte. */
HOT_INLINE int digit_run8(uint64_t w, uint64_t *t)
{
    *t = w ^ 0x3030303030303030ull;
    uint64_t nd = (((*t & 0x7F7F7F7F7F7F7F7Full) + 0x7676767676767676ull) | *t) &
                  0x8080808080808080ull;
    return nd ? __builtin_ctzll(nd) >> 3 : 8;
}

/* Pairs bytes (10a + b), then combines the four pairs with two multiplies:
 * the value of 8 digit bytes, first byte most significant. */
HOT_INLINE uint32_t digits8_value(uint64_t v)
{
    v = v * 10 + (v >> 8);
    v = ((v & 0x000000FF000000FFull) * (100 + (1000000ull << 32)) +
         ((v >> 16) & 0x000000FF000000FFull) * (1 + (10000ull << 32))) >> 32;
    return (uint32_t)v;
}

/* The value of k (0..7) digit bytes: shifted to the top, the empty low
 * bytes act as leading zeros. */
HOT_INLINE uint32_t digits_value(uint64_t t, int k)
{
    uint64_t v = (t << (63 - 8 * k)) << 1; /* k = 0 gives 0 */
    v = v * 10 + (v >> 8);
    v = ((v & 0x000000FF000000FFull) * (100 + (1000000ull << 32)) +
         ((v >> 16) & 0x000000FF000000FFull) * (1 + (10000ull << 32))) >> 32;
    return (uint32_t)v;
}

static const uint32_t pow10_u32[8] = {1, 10, 100, 1000, 10000, 100000, 1000000, 10000000};

static const double inv_pow10[8] = {1, 1e-1, 1e-2, 1e-3, 1e-4, 1e-5, 1e-6, 1e-7};

/* m / 10^nf as the float nearest to it, negated when neg: one multiply by
 * the double nearest 10^-nf, and the exact division only when that product
 * lies so close to a float's rounding boundary that its error could matter. */
HOT_INLINE float scaled_float(uint64_t m, int nf, unsigned neg)
{
    double d = (double)(int64_t)m * inv_pow10[nf];
    uint64_t bits;
    memcpy(&bits, &d, sizeof bits);
    if (((bits & 0x1FFFFFFFu) - 0x0FFFFFFCu) <= 8u) d = (double)(int64_t)m / pow10_exact[nf];
    float f = (float)d;
    return neg ? -f : f;
}

/* The common token "[-]ddd[.ddd]" with under 8 digits on each side, read
 * 8 bytes at a time with no bounds checks (the caller guarantees 24 bytes).
 * The value x = m / 10^nf is taken as d = m * 10^-nf, which lies within 2
 * double ulps (4.4e-16 relative) of x.  A decimal with nf <= 7 that is not
 * itself a float midpoint K / 2^j (K < 2^25) is at least 1 / (10^nf K) >=
 * 3e-15 relative away from every midpoint, so d rounds to the same float as
 * x unless x is a midpoint; then d's low 29 bits are within 2 of the
 * midpoint pattern, and the exact divide (giving x itself, which (float)
 * rounds half to even as strtof does) is used.  Returns 1 with *out, *end
 * and *dec set, or -1 when the token has another shape (use fast_float). */
HOT_INLINE int swar_float(const uint8_t *p, float *out, const uint8_t **end, int *dec)
{
    int neg = *p == '-';
    p += neg | (*p == '+');
    uint64_t t;
    int ni = digit_run8(ld64le(p), &t);
    if (ni == 8) return -1;
    uint64_t m = ni ? digits_value(t, ni) : 0;
    p += ni;
    int nf = 0;
    if (*p == '.') {
        p++;
        nf = digit_run8(ld64le(p), &t);
        if (nf == 8) return -1;
        if (nf) m = m * pow10_u32[nf] + digits_value(t, nf);
        p += nf;
    }
    if (ni + nf == 0 || (*p | 0x20) == 'e') return -1;
    *end = p;
    *dec = nf;
    *out = scaled_float(m, nf, neg);
    return 1;
}
#if PNB_AXIS_SSE2
/* The usual token, "[-]ddd[.ddd]" of tl bytes (1..15) followed by a space,
 * given the 16 bytes x at p (24 readable).  Sign, point and digits come
 * from parallel byte compares rather than one scan after another, so the
 * work on consecutive tokens overlaps.  Same rounding argument as
 * swar_float.  Returns 1 with *out and *dec, or -1 for any other shape. */
HOT_INLINE int sse_float(__m128i x, const uint8_t *p, unsigned tl, float *out, int *dec)
{
    unsigned in = (1u << tl) - 1;
    unsigned dig = (unsigned)_mm_movemask_epi8(_mm_and_si128(
                       _mm_cmpgt_epi8(x, _mm_set1_epi8('0' - 1)),
                       _mm_cmplt_epi8(x, _mm_set1_epi8('9' + 1)))) & in;
    unsigned dot = (unsigned)_mm_movemask_epi8(_mm_cmpeq_epi8(x, _mm_set1_epi8('.'))) & in;
    unsigned neg = p[0] == '-';
    if ((dig | dot | neg) != in || (dot & (dot - 1)) || !dig) return -1;
    unsigned dp = dot ? (unsigned)__builtin_ctz(dot) : tl;
    int ni = (int)(dp - neg), nf = dot ? (int)(tl - dp - 1) : 0;
    if (ni > 7 || nf > 7) return -1;
    *dec = nf;
    uint64_t m, t = ld64le(p + neg) ^ 0x3030303030303030ull;
    if (ni + nf <= 8) {
        /* One conversion: close the gap of the point by moving the
         * fraction's bytes down onto it, digits to the top. */
        uint64_t lo = ni ? t << (64 - 8 * ni) >> (64 - 8 * ni) : 0;
        uint64_t frac = ld64le(p + dp + 1) ^ 0x3030303030303030ull;
        uint64_t all = lo | (ni ? frac << (8 * ni) : frac);
        int k = ni + nf;
        m = digits8_value(k == 8 ? all : all << (64 - 8 * k));
    } else {
        m = (uint64_t)digits_value(t, ni) * pow10_u32[nf] +
            digits_value(ld64le(p + dp + 1) ^ 0x3030303030303030ull, nf);
    }
    *out = scaled_float(m, nf, neg);
    return 1;
}
#endif
#else
#define PNB_AXIS_SWAR 0
#endif

/* The decimals a decimal token is written with: its fraction digits
 * minus its exponent, 0 when that is negative (saturates well above any
 * precision a frame reports). */
static int token_decimals(const uint8_t *s, size_t len)
{
    size_t k = 0;
    long nf = 0, x = 0;
    while (k < len && *s != '.' && (*s | 0x20) != 'e') s++, k++;
    if (k < len && *s == '.')
        for (s++, k++; k < len && (unsigned)(*s - '0') < 10; s++, k++) nf++;
    if (k < len && (*s | 0x20) == 'e') {
        int neg = 0;
        s++, k++;
        if (k < len && (*s == '-' || *s == '+')) neg = *s == '-', s++, k++;
        for (; k < len && (unsigned)(*s - '0') < 10; s++, k++)
            if (x < 100000) x = x * 10 + (*s - '0');
        if (neg) x = -x;
    }
    long d = nf - x;
    return d < 0 ? 0 : d > 100000 ? 100000 : (int)d;
}

/* strtof on a NUL-terminated copy of the token: 0 for a finite decimal
 * read whole, -2 for a number strtof reads whole that is not one (NaN,
 * infinities, hex, or beyond float range: letters other than e), -1
 * otherwise. */
static int slow_float(const uint8_t *s, size_t len, float *out)
{
    char tmp[128];
    if (len == 0 || len >= sizeof tmp) return -1;
    memcpy(tmp, s, len);
    tmp[len] = 0;
    char *end;
    float f = strtof(tmp, &end);
    if (end != tmp + len) return -1;
    for (size_t k = 0; k < len; k++)
        if ((unsigned)((tmp[k] | 0x20) - 'a') < 26 && (tmp[k] | 0x20) != 'e') return -2;
    if (!(f - f == 0)) return -2; /* inf (NaN has letters) */
    *out = f;
    return 0;
}

/* One value token at p[i], with lim the end of the data and fast_lim the
 * limit below which swar_float may run.  Returns 1 with *v, *dec (its
 * decimals) and *te (the token's end, a separator or '|' byte before lim),
 * 2 likewise when p[*te] is known to be a space; 0 when the token may
 * continue past lim; -2 (with *te) when it is a number that is not a finite
 * decimal (NaN, inf, hex, out of range); -1 when it is not a number strtof
 * reads whole.  v and e stay in registers: only copies reach the
 * out-of-line fallbacks. */
HOT_INLINE int parse_value(const uint8_t *p, size_t i, size_t lim, size_t fast_lim,
                           float *v, int *dec, size_t *te)
{
    const uint8_t *e = p;
    float f = 0;
    int ok = -1, nd = 0;
#if PNB_AXIS_SWAR
#if PNB_AXIS_SSE2
    if (i < fast_lim) {
        __m128i x = _mm_loadu_si128((const __m128i *)(const void *)(p + i));
        unsigned sp = (unsigned)_mm_movemask_epi8(_mm_cmpeq_epi8(x, _mm_set1_epi8(' ')));
        if (sp && sse_float(x, p + i, (unsigned)__builtin_ctz(sp), &f, &nd) == 1) {
            *v = f;
            *dec = nd;
            *te = i + (size_t)__builtin_ctz(sp);
            return 2; /* and p[*te] is a space */
        }
    }
#endif
    if (i < fast_lim) ok = swar_float(p + i, &f, &e, &nd);
#else
    (void)fast_lim;
#endif
    if (ok < 0) {
        const uint8_t *e2;
        float f2 = 0;
        int nd2 = 0;
        ok = fast_float(p + i, p + lim, &f2, &e2, &nd2);
        f = f2;
        e = e2;
        nd = nd2;
    }
    if (ok && e < p + lim && (cls[*e] & (C_WS | C_PIPE))) {
        *v = f;
        *dec = nd;
        *te = (size_t)(e - p);
        return 1;
    }
    size_t k = i;
    while (k < lim && !(cls[p[k]] & (C_WS | C_PIPE))) k++;
    if (k >= lim) return 0;
    float f3;
    int r = slow_float(p + i, k - i, &f3);
    *te = k;
    if (r < 0) return r;
    *v = f3;
    *dec = token_decimals(p + i, k - i);
    return 1;
}

#endif
