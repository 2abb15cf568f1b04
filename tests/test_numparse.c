/* The number reader and writer under the BVH code: pnb_scan_f32/f64
 * against strtof/strtod on over a million random and tricky strings (each
 * parsed as its whole buffer, right before an unreadable page, and followed
 * by more text), and pnb_fmt_f32 for round trips and shortness. */
#include <float.h>
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/mman.h>
#include <unistd.h>

#include "src/base/common.h"
#include "src/base/numparse.h"
#include "tests/support/check.h"

static uint64_t rng_state = 0x2545f4914f6cdd1du;
static uint64_t rng(void)
{
    rng_state ^= rng_state << 13;
    rng_state ^= rng_state >> 7;
    rng_state ^= rng_state << 17;
    return rng_state;
}

static float random_float(void)
{
    for (;;) {
        uint32_t u = (uint32_t)rng();
        float f;
        if (rng() % 3 == 0) u &= 0x80ffffffu; /* subnormal and tiny values */
        memcpy(&f, &u, sizeof f);
        if (isfinite(f)) return f;
    }
}

static long long pow10_ll(int k)
{
    long long p = 1;
    while (k-- > 0) p *= 10;
    return p;
}

/* The start of a page that can not be read, with a readable page before. */
static char *guard_page(void)
{
    size_t page = (size_t)sysconf(_SC_PAGESIZE);
    char *map = mmap(NULL, 2 * page, PROT_READ | PROT_WRITE, MAP_PRIVATE | MAP_ANONYMOUS, -1, 0);
    if (map == MAP_FAILED) {
        fprintf(stderr, "mmap failed\n");
        exit(2);
    }
    mprotect(map + page, page, PROT_NONE);
    return map + page;
}

/* ---- The float parser against the C library -------------------------------- */

static size_t mismatches;

/* Parses s as its whole buffer, and again followed by a separator and more
 * text (the reader looks ahead up to 16 bytes when it may). */
static void compare_one(const char *s)
{
    static const char *const trailers[] = {"", " 12345678901234567890", "\n9", "\r\n", "\t-7"};
    size_t n = strlen(s);
    float want_f = strtof(s, NULL);
    double want_d = strtod(s, NULL);
    static char *page; /* buffers end at an unreadable page: no over-read */
    if (!page) page = guard_page();
    for (size_t i = 0; i < PNB_ARRAY_LEN(trailers); i++) {
        size_t total = n + strlen(trailers[i]);
        char *buf = page - total;
        memcpy(buf, s, n);
        memcpy(buf + n, trailers[i], total - n);
        float f = 0;
        double d = 0;
        size_t kf = pnb_scan_f32(buf, buf + total, &f), kd = pnb_scan_f64(buf, buf + total, &d);
        if (kf != n || kd != n || memcmp(&f, &want_f, sizeof f) != 0 ||
            memcmp(&d, &want_d, sizeof d) != 0) {
            if (mismatches++ < 10)
                CHECK_MSG(0, "'%s' + %zu: f32 %a (want %a, %zu/%zu bytes), f64 %a (want %a)", s,
                          i, (double)f, (double)want_f, kf, n, d, want_d);
        }
    }
}

static void random_decimal(char *s)
{
    int o = 0;
    if (rng() % 2) s[o++] = "-+"[rng() % 4 == 0];
    int nd = 1 + (int)(rng() % 24), dot = (int)(rng() % (uint64_t)(nd + 2)) - 1;
    for (int i = 0; i < nd; i++) {
        if (i == dot) s[o++] = '.';
        s[o++] = (char)('0' + rng() % 10);
    }
    if (rng() % 2) o += sprintf(s + o, "e%d", (int)(rng() % 110) - 60);
    s[o] = '\0';
}

static void test_float_parser(void)
{
    static const char *const tricky[] = {
        "0", "-0", "0.0", "-0.000000", "0e999999", ".5", "5.", "+.5e1", "1", "0.1", "16777217",
        "16777217.0000000001", "16777216.9999999999", "3.4028235e38", "3.40282347e38",
        "3.4028235677973366e38", "3.4028235677973362e38", "3.402823567797336e38",
        "-3.4028236e38", "1e39", "1e-45", "7e-46", "7.0064923216240854e-46",
        "7.006492321624086e-46", "1.4e-45", "1.17549435e-38", "1.1754942e-38", "1e-50",
        "9007199254740993", "9007199254740992e-22", "123456789012345678901234567890",
        "0.000000000000000000000000000000000000000000001401298464324817",
        "2.2250738585072011e-308", "4.9e-324", "1.7976931348623157e308", "1.8e308",
        "1e22", "1e23", "8.589973e9", "0.000000059604644775390625", "1.000000059604644775390625",
        "1.0000000596046448", "1.00000005960464477539062500000001",
        "100000000000000000000000000000000000000e-20"};
    for (size_t i = 0; i < PNB_ARRAY_LEN(tricky); i++) compare_one(tricky[i]);

    /* A long number, beyond the parser's 256-byte stack copy. */
    char big[700];
    memset(big, '0', sizeof big);
    big[0] = '0';
    big[1] = '.';
    big[600] = '7';
    big[601] = '\0';
    compare_one(big);

    char s[128];
    const long rounds = 1000000; /* each string is tried 5 ways, see compare_one */
    for (long i = 0; i < rounds; i++) {
        switch (i % 4) {
        case 0:
        case 1:
            random_decimal(s);
            break;
        case 2: {
            float f = random_float();
            snprintf(s, sizeof s, "%.*g", 1 + (int)(rng() % 9), (double)f);
            break;
        }
        default: {
            /* Near a midpoint between two floats: the hard cases for the
             * double-then-float path. */
            float f = random_float(), g = nextafterf(f, INFINITY);
            if (!isfinite(g)) g = f;
            double mid = ((double)f + (double)g) / 2;
            snprintf(s, sizeof s, "%.*g", 9 + (int)(rng() % 12), mid);
            break;
        }
        }
        compare_one(s);
    }
    CHECK_INT(mismatches, 0);

    /* Not numbers at all, and prefixes that stop early. */
    static const char *const nonnum[] = {"", "-", "+", ".", "-.", "e5", "nan", "inf", "-inf", "x1"};
    for (size_t i = 0; i < PNB_ARRAY_LEN(nonnum); i++) {
        float f;
        const char *t = nonnum[i];
        CHECK_MSG(pnb_scan_f32(t, t + strlen(t), &f) == 0, "'%s' read as a number", t);
    }
    float f;
    CHECK_INT(pnb_scan_f32("1e+", "1e+" + 3, &f), 1);
    CHECK_INT(pnb_scan_f32("0x10", "0x10" + 4, &f), 1);
    CHECK_INT(pnb_scan_f32("12.5e3x", "12.5e3x" + 7, &f), 6);
    CHECK(f == 12500.0f);
    /* The length bound is respected: "12345" cut to 3 bytes reads 123. */
    CHECK_INT(pnb_scan_f32("12345", "12345" + 3, &f), 3);
    CHECK(f == 123.0f);

    /* Shortest output: few digits where few suffice. */
    char b[PNB_FMT_MAX];
    CHECK(pnb_fmt_f32(b, sizeof b, 0.1f) == 3 && strcmp(b, "0.1") == 0);
    CHECK(pnb_fmt_f32(b, sizeof b, 93.019646f) > 0 && strcmp(b, "93.019646") == 0);
    CHECK(pnb_fmt_f32(b, sizeof b, INFINITY) == -1);
    CHECK(pnb_fmt_f64(b, sizeof b, 0.1) == 3 && strcmp(b, "0.1") == 0);
}

/* ---- Shortest output --------------------------------------------------------- */

/* Significant digits of a decimal text: from the first to the last nonzero
 * digit of the mantissa. */
static int sig_digits(const char *s)
{
    int n = 0, first = -1, last = -1;
    for (; *s && *s != 'e' && *s != 'E'; s++) {
        if (*s < '0' || *s > '9') continue;
        if (*s != '0') {
            if (first < 0) first = n;
            last = n;
        }
        n++;
    }
    return first < 0 ? 1 : last - first + 1;
}

static void test_shortest(void)
{
    long bad_trip = 0, longer = 0, more_digits = 0;
    char b[PNB_FMT_MAX], ref[64];
    for (long i = 0; i < 1000000; i++) {
        float f = random_float();
        int n = pnb_fmt_f32(b, sizeof b, f);
        float back = strtof(b, NULL);
        if (n <= 0 || memcmp(&back, &f, sizeof f) != 0) {
            if (bad_trip++ < 5) CHECK_MSG(0, "%a written as '%s' reads %a", (double)f, b, (double)back);
            continue;
        }
        /* never longer than the first %.6g..%.9g that strtof reads back */
        for (int p = 6; p <= 9; p++) {
            snprintf(ref, sizeof ref, "%.*g", p, (double)f);
            float r = strtof(ref, NULL);
            if (memcmp(&r, &f, sizeof f) == 0) break;
        }
        if ((size_t)n > strlen(ref) && longer++ < 5)
            CHECK_MSG(0, "%a: '%s' is longer than '%s'", (double)f, b, ref);
        /* a float made from k <= 6 significant digits is written with at
         * most k of them */
        int k = 1 + (int)(rng() % 6);
        long long mant = (long long)(rng() % 1000000) % (long long)pow10_ll(k);
        if (mant == 0) mant = 1;
        snprintf(ref, sizeof ref, "%llde%d", mant, (int)(rng() % 70) - 40);
        float g = strtof(ref, NULL);
        if (!isfinite(g) || g == 0 || fpclassify(g) == FP_SUBNORMAL) continue;
        pnb_fmt_f32(b, sizeof b, g);
        if (sig_digits(b) > sig_digits(ref) && more_digits++ < 5)
            CHECK_MSG(0, "'%s' is written with more digits: '%s'", ref, b);
    }
    CHECK_INT(bad_trip, 0);
    CHECK_INT(longer, 0);
    CHECK_INT(more_digits, 0);
    static const struct {
        float v;
        const char *text;
    } fixed[] = {{100.0f, "100"}, {1000.0f, "1e3"}, {0.05f, "0.05"}, {0.001f, "1e-3"},
                 {-2.5e-7f, "-2.5e-7"}, {1e-45f, "1e-45"}, {3.4028235e38f, "3.4028235e38"},
                 {123456.0f, "123456"}, {-0.0f, "-0"}, {0.0f, "0"}, {16777216.0f, "16777216"}};
    for (size_t i = 0; i < PNB_ARRAY_LEN(fixed); i++) {
        pnb_fmt_f32(b, sizeof b, fixed[i].v);
        CHECK_STR(b, fixed[i].text);
    }
}

int main(void)
{
    test_float_parser();
    test_shortest();
    return check_summary("test_numparse");
}
