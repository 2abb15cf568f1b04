/* Correctly rounded decimal reading without strtof on the common path.
 *
 * The fast path is Clinger's: when the digits fit an integer m < 2^53 and
 * the power of ten k has |k| <= 22, both m and 10^|k| are exact doubles, so
 * one IEEE multiply or divide gives the correctly rounded double of the
 * decimal.  For float a second rounding (double to float) follows; it can
 * differ from rounding the decimal directly only when the double sits
 * exactly on a midpoint between two floats (the decimal was near, but not
 * on, that midpoint), so that case and everything outside the fast path go
 * to strtof/strtod on a NUL-terminated copy of the already validated text.
 */
#include "src/base/numparse.h"

#include <float.h>
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

static const double pow10_exact[23] = {
    1e0,  1e1,  1e2,  1e3,  1e4,  1e5,  1e6,  1e7,  1e8,  1e9,  1e10, 1e11,
    1e12, 1e13, 1e14, 1e15, 1e16, 1e17, 1e18, 1e19, 1e20, 1e21, 1e22};

static const uint64_t pow10_int[10] = {1,      10,      100,      1000,      10000,
                                       100000, 1000000, 10000000, 100000000, 1000000000};

/* The digits of a number: value = (neg ? -1 : 1) * m * 10^exp10 when
 * exact; exact is 0 when nonzero digits beyond the 19th were dropped. */
typedef struct decimal {
    uint64_t m;
    int exp10;
    int exact;
    int neg;
} decimal;

/* Bounds the exponent bookkeeping so that absurdly long digit strings can
 * not overflow an int; anything this far out leaves the fast path anyway. */
#define EXP_CLAMP 1000000

#if defined(__GNUC__)
#define NP_INLINE static inline __attribute__((always_inline))
#else
#define NP_INLINE static inline
#endif

/* Parses "e[+-]digits" at s if it is there; returns the new position. */
NP_INLINE const char *scan_exponent(const char *s, const char *end, int *e)
{
    if (s < end && (*s == 'e' || *s == 'E')) {
        const char *t = s + 1;
        int eneg = 0, x = 0;
        if (t < end && (*t == '+' || *t == '-')) {
            eneg = *t == '-';
            t++;
        }
        if (t < end && (unsigned)(*t - '0') < 10u) {
            while (t < end && (unsigned)(*t - '0') < 10u) {
                if (x < EXP_CLAMP) x = x * 10 + (*t - '0');
                t++;
            }
            *e += eneg ? -x : x;
            return t;
        }
    }
    return s;
}

/* The general digit loop: any number of digits, any position. */
static size_t scan_decimal_slow(const char *p, const char *s, const char *end, decimal *d)
{
    uint64_t m = 0;
    int nd = 0, e = 0, any = 0;
    unsigned dropped = 0;

    while (s < end && (unsigned)(*s - '0') < 10u) {
        unsigned dg = (unsigned)(*s - '0');
        any = 1;
        if (nd < 19) {
            m = m * 10u + dg;
            if (m) nd++;
        } else {
            if (e < EXP_CLAMP) e++;
            dropped |= dg;
        }
        s++;
    }
    if (s < end && *s == '.') {
        s++;
        while (s < end && (unsigned)(*s - '0') < 10u) {
            unsigned dg = (unsigned)(*s - '0');
            any = 1;
            if (nd < 19) {
                m = m * 10u + dg;
                if (m) nd++;
                if (e > -EXP_CLAMP) e--;
            } else {
                dropped |= dg;
            }
            s++;
        }
    }
    if (!any) return 0;
    s = scan_exponent(s, end, &e);
    d->m = m;
    d->exp10 = e;
    d->exact = dropped == 0;
    return (size_t)(s - p);
}

#if defined(__BYTE_ORDER__) && __BYTE_ORDER__ == __ORDER_LITTLE_ENDIAN__
#define NP_SWAR 1

/* Eight bytes at a time (SWAR), little-endian: the first byte of the text is
 * the lowest byte of the word and the most significant digit. */

/* The number of leading bytes of w that are ASCII digits (0..8); *x gets w
 * with '0' taken away from every byte. */
NP_INLINE unsigned swar_digit_count(uint64_t w, uint64_t *x)
{
    const uint64_t ones = UINT64_C(0x0101010101010101);
    uint64_t v = w ^ (ones * 0x30);
    /* A byte is a digit when it is at most 9: adding 0x76 to its low 7
     * bits sets bit 7 from 10 up, without carrying into the next byte. */
    uint64_t bad = (((v & (ones * 0x7f)) + ones * 0x76) | v) & (ones * 0x80);
    *x = v;
    return bad ? (unsigned)__builtin_ctzll(bad) >> 3 : 8u;
}

/* The value of the first n (0..8) digit bytes of x (as swar_digit_count
 * left them). */
NP_INLINE uint64_t swar_digits_value(uint64_t x, unsigned n)
{
    if (n == 0) return 0;
    x <<= 8 * (8 - n); /* the digits move up; leading zero digits fill in */
    x = x * 10 + (x >> 8); /* even bytes: two-digit pairs */
    x = (((x & UINT64_C(0x000000ff000000ff)) * (100 + (UINT64_C(1000000) << 32))) +
         (((x >> 16) & UINT64_C(0x000000ff000000ff)) * (1 + (UINT64_C(10000) << 32)))) >> 32;
    return x;
}

#endif

NP_INLINE size_t scan_decimal(const char *p, const char *end, decimal *d)
{
    const char *s = p;
    d->neg = 0;
    if (s < end && (*s == '-' || *s == '+')) {
        d->neg = *s == '-';
        s++;
    }
#ifdef NP_SWAR
    /* Up to 7 integer and 7 fraction digits, the shape of nearly every BVH
     * value, without a branch per digit.  Needs 16 readable bytes. */
    if (end - s >= 16) {
        uint64_t w, x;
        memcpy(&w, s, 8);
        unsigned ni = swar_digit_count(w, &x);
        if (ni < 8) {
            uint64_t m = swar_digits_value(x, ni);
            unsigned nf = 0;
            const char *t = s + ni;
            if (*t == '.') {
                t++;
                memcpy(&w, t, 8);
                nf = swar_digit_count(w, &x);
                if (nf == 8) return scan_decimal_slow(p, s, end, d);
                m = m * pow10_int[nf] + swar_digits_value(x, nf);
                t += nf;
            }
            if (ni + nf == 0) return 0;
            int e = -(int)nf;
            t = scan_exponent(t, end, &e);
            d->m = m;
            d->exp10 = e;
            d->exact = 1;
            return (size_t)(t - p);
        }
    }
#endif
    return scan_decimal_slow(p, s, end, d);
}

/* Fills *out when the fast path applies; returns 0 when it does not. */
NP_INLINE int fast_double(const decimal *d, double *out)
{
    if (!d->exact || d->m > (UINT64_C(1) << 53) || d->exp10 < -22 || d->exp10 > 22)
        return 0;
    double x = (double)d->m;
    x = d->exp10 < 0 ? x / pow10_exact[-d->exp10] : x * pow10_exact[d->exp10];
    *out = d->neg ? -x : x;
    return 1;
}

/* Copies [p, p+n) to a NUL-terminated buffer for strtof/strtod; returns
 * NULL only when a long copy could not be allocated. */
static char *nul_copy(const char *p, size_t n, char *small, size_t small_cap)
{
    char *b = n < small_cap ? small : malloc(n + 1);
    if (!b) return NULL;
    memcpy(b, p, n);
    b[n] = '\0';
    return b;
}

size_t pnb_scan_f32(const char *p, const char *end, float *out)
{
    decimal d;
    size_t n = scan_decimal(p, end, &d);
    if (n == 0) return 0;
    if (d.m == 0) {
        /* All digits zero: +-0 whatever the exponent, as strtof gives. */
        *out = d.neg ? -0.0f : 0.0f;
        return n;
    }
    double x;
    if (fast_double(&d, &x)) {
        uint64_t u;
        memcpy(&u, &x, sizeof u);
        unsigned be = (unsigned)(u >> 52) & 0x7ffu;
        /* Float-normal range, and not on a float midpoint: the 29 low bits
         * of the double's mantissa are what float rounding drops. */
        if (be >= 1023u - 126u && be <= 1023u + 127u &&
            (u & UINT64_C(0x1fffffff)) != UINT64_C(0x10000000)) {
            *out = (float)x;
            return n;
        }
    }
    char small[256];
    char *b = nul_copy(p, n, small, sizeof small);
    if (!b) return 0;
    *out = strtof(b, NULL);
    if (b != small) free(b);
    return n;
}

size_t pnb_scan_f64(const char *p, const char *end, double *out)
{
    decimal d;
    size_t n = scan_decimal(p, end, &d);
    if (n == 0) return 0;
    if (d.m == 0) {
        *out = d.neg ? -0.0 : 0.0;
        return n;
    }
    if (fast_double(&d, out)) return n;
    char small[256];
    char *b = nul_copy(p, n, small, sizeof small);
    if (!b) return 0;
    *out = strtod(b, NULL);
    if (b != small) free(b);
    return n;
}

/* ---- Writing ---------------------------------------------------------------
 *
 * Floats: for p = 6..9 significant digits, round |v| * 10^(p-1-E) to an
 * integer in double arithmetic, print those digits in the shorter of fixed
 * and exponent notation, and keep the first text that reads back as the
 * same bits.  The scaling is not exact, so the digits may rarely differ
 * from a correctly rounded %.*g in the last place; the read-back check keeps
 * the output right regardless, and %.9g via snprintf is the last resort.
 * Starting at 6 digits loses nothing for shorter normal values: their
 * trailing zeros are stripped. */

/* x * 10^k in a few roundings; the result is checked by reading it back,
 * so an ulp here does not matter.  Floats need -38 <= k <= 53. */
static double scale_pow10(double x, int k)
{
    for (; k > 22; k -= 22) x *= pow10_exact[22];
    for (; k < -22; k += 22) x /= pow10_exact[22];
    return k >= 0 ? x * pow10_exact[k] : x / pow10_exact[-k];
}

/* Writes digits (nd of them, no trailing zeros) times 10^(X - nd + 1). */
static int put_decimal(char *buf, int neg, const char *dg, int nd, int X)
{
    char *o = buf;
    if (neg) *o++ = '-';
    /* Fixed notation is as long as the digits, the zeros X puts before or
     * after them, and a point; exponent notation is the digits, a point
     * when nd > 1, 'e', the sign and the exponent's digits. */
    int fixed = X >= 0 ? (nd > X + 1 ? nd + 1 : X + 1) : nd + 1 - X;
    int ax = X < 0 ? -X : X;
    int expo = nd + (nd > 1) + 1 + (X < 0) + (ax >= 10 ? 2 : 1);
    if (fixed <= expo) {
        if (X >= 0) {
            for (int i = 0; i <= X; i++) *o++ = i < nd ? dg[i] : '0';
            if (nd > X + 1) {
                *o++ = '.';
                for (int i = X + 1; i < nd; i++) *o++ = dg[i];
            }
        } else {
            *o++ = '0';
            *o++ = '.';
            for (int i = 0; i < -X - 1; i++) *o++ = '0';
            for (int i = 0; i < nd; i++) *o++ = dg[i];
        }
    } else {
        *o++ = dg[0];
        if (nd > 1) {
            *o++ = '.';
            for (int i = 1; i < nd; i++) *o++ = dg[i];
        }
        *o++ = 'e';
        if (X < 0) *o++ = '-';
        if (ax >= 10) *o++ = (char)('0' + ax / 10);
        *o++ = (char)('0' + ax % 10);
    }
    *o = '\0';
    return (int)(o - buf);
}

int pnb_fmt_f32(char *buf, size_t cap, float v)
{
    if (!isfinite(v) || cap < PNB_FMT_MAX) return -1;
    int neg = signbit(v) != 0;
    double x = fabs((double)v);
    if (x == 0) return put_decimal(buf, neg, "0", 1, 0);
    /* E = floor(log10 x): an estimate from the binary exponent, one low at
     * worst, then checked on the unrounded mantissa.  No float lies within
     * the scaling's error of a power of ten unless it is one exactly. */
    int e2;
    frexp(x, &e2);
    int E = (int)floor((e2 - 1) * 0.30102999566398120);
    double lead = scale_pow10(x, -E);
    if (lead >= 10) E++;
    else if (lead < 1) E--;
    /* Subnormals carry fewer digits (1e-45 is the smallest), so they try
     * every length. */
    for (int p = x < (double)FLT_MIN ? 1 : 6; p <= 9; p++) {
        int X = E;
        uint64_t d = (uint64_t)(scale_pow10(x, p - 1 - E) + 0.5);
        if (d >= pow10_int[p]) { /* 9.99..96 rounded up to 10.0..0 */
            d /= 10;
            X++;
        }
        if (d < pow10_int[p - 1] || d >= pow10_int[p]) break;
        char dg[10];
        int nd = p;
        for (int i = p - 1; i >= 0; i--) {
            dg[i] = (char)('0' + d % 10);
            d /= 10;
        }
        while (nd > 1 && dg[nd - 1] == '0') nd--;
        int n = put_decimal(buf, neg, dg, nd, X);
        float back;
        if (pnb_scan_f32(buf, buf + n, &back) == (size_t)n && memcmp(&back, &v, sizeof v) == 0)
            return n;
    }
    return snprintf(buf, cap, "%.9g", (double)v); /* 9 digits identify every float */
}

int pnb_fmt_f64(char *buf, size_t cap, double v)
{
    if (!isfinite(v) || cap < PNB_FMT_MAX) return -1;
    int n = 0;
    for (int prec = 15; prec <= 17; prec++) {
        n = snprintf(buf, cap, "%.*g", prec, v);
        double back;
        if (pnb_scan_f64(buf, buf + n, &back) == (size_t)n &&
            memcmp(&back, &v, sizeof v) == 0)
            return n;
    }
    return n;
}
