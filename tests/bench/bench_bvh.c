/* BVH reading speed: pnb_bvh_parse against a plain reader that tokenizes
 * the same way but converts every number with strtod, both on the same
 * in-memory file in the same run.  Prints MB/s (10^6 bytes) as the median of
 * the runs, and the ratio.
 *
 *   bench_bvh [FILE.bvh]   (default: the goldnotch take in the shared data)
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "src/bvh.h"

#define RUNS 15

static double now(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + (double)ts.tv_nsec * 1e-9;
}

static int cmp_double(const void *a, const void *b)
{
    double x = *(const double *)a, y = *(const double *)b;
    return x < y ? -1 : x > y;
}

static double median(double *v, int n)
{
    qsort(v, (size_t)n, sizeof *v, cmp_double);
    return n % 2 ? v[n / 2] : (v[n / 2 - 1] + v[n / 2]) / 2;
}

/* ---- The peer: same tokenizing, strtod for numbers ------------------------ */

typedef struct plain {
    const char *p, *end;
    long line;
} plain;

static int is_ws(char c)
{
    return c == ' ' || c == '\t' || c == '\n' || c == '\r' || c == '\v' || c == '\f';
}

static size_t plain_token(plain *r, const char **s)
{
    while (r->p < r->end && is_ws(*r->p)) {
        if (*r->p == '\n') r->line++;
        r->p++;
    }
    *s = r->p;
    while (r->p < r->end && !is_ws(*r->p)) r->p++;
    return (size_t)(r->p - *s);
}

static int plain_is(const char *s, size_t n, const char *kw)
{
    return n == strlen(kw) && memcmp(s, kw, n) == 0;
}

/* strtod at the token; the text is NUL-terminated (the peer's advantage). */
static int plain_number(plain *r, double *v)
{
    const char *s;
    size_t n = plain_token(r, &s);
    char *e;
    if (n == 0) return -1;
    *v = strtod(s, &e);
    return e == s + n && isfinite(*v) ? 0 : -1;
}

/* Returns the number of values read, or -1. */
static long plain_read(const char *text, size_t len, float **out)
{
    plain r = {text, text + len, 1};
    const char *s;
    size_t n;
    int channels = 0, depth = 0;
    double v;
    n = plain_token(&r, &s);
    if (!plain_is(s, n, "HIERARCHY")) return -1;
    for (;;) {
        n = plain_token(&r, &s);
        if (n == 0) return -1;
        if (plain_is(s, n, "ROOT") || plain_is(s, n, "JOINT")) {
            plain_token(&r, &s);
        } else if (plain_is(s, n, "End")) {
            plain_token(&r, &s);
        } else if (plain_is(s, n, "{")) {
            depth++;
        } else if (plain_is(s, n, "}")) {
            if (--depth == 0) break;
        } else if (plain_is(s, n, "OFFSET")) {
            for (int i = 0; i < 3; i++)
                if (plain_number(&r, &v) != 0) return -1;
        } else if (plain_is(s, n, "CHANNELS")) {
            if (plain_number(&r, &v) != 0) return -1;
            channels += (int)v;
            for (int i = 0; i < (int)v; i++) plain_token(&r, &s);
        } else {
            return -1;
        }
    }
    n = plain_token(&r, &s);
    if (!plain_is(s, n, "MOTION")) return -1;
    plain_token(&r, &s);
    if (plain_number(&r, &v) != 0) return -1;
    long frames = (long)v;
    plain_token(&r, &s);
    plain_token(&r, &s);
    if (plain_number(&r, &v) != 0) return -1;
    long want = frames * channels, got = 0;
    float *vals = malloc((size_t)want * sizeof *vals);
    if (!vals) return -1;
    while (got < want && plain_number(&r, &v) == 0) vals[got++] = (float)v;
    *out = vals;
    return got;
}

/* ---- Driver ----------------------------------------------------------------- */

static char *load(const char *path, size_t *len)
{
    FILE *f = fopen(path, "rb");
    if (!f) return NULL;
    fseek(f, 0, SEEK_END);
    long n = ftell(f);
    fseek(f, 0, SEEK_SET);
    char *buf = malloc((size_t)n + 1);
    if (buf && fread(buf, 1, (size_t)n, f) != (size_t)n) {
        free(buf);
        buf = NULL;
    }
    fclose(f);
    if (buf) buf[n] = '\0'; /* for the strtod peer only; pnb_bvh_parse is given len */
    *len = (size_t)n;
    return buf;
}

int main(int argc, char **argv)
{
    char path[4096];
    if (argc > 1) {
        snprintf(path, sizeof path, "%s", argv[1]);
    } else {
        const char *d = getenv("PNB_SHARED_DATA");
        snprintf(path, sizeof path, "%s/axis-neuron/goldnotch-take-120fps-nodisp.bvh",
                 d && *d ? d : "../shared/data");
    }
    size_t len;
    char *text = load(path, &len);
    if (!text) {
        printf("SKIP: %s not found (give a BVH path or set PNB_SHARED_DATA)\n", path);
        return 0;
    }

    /* Each reader runs in its own block, after two untimed reads, so that
     * both are timed with the allocator warm: on this VM a first touch of
     * the 1.5 MB value block costs as much as parsing it.  The cold first
     * reads are printed too. */
    double ours[RUNS], peer[RUNS], cold_ours = 0, cold_peer = 0;
    long values = 0, peer_values = 0, differ = 0;
    float *first = NULL;
    for (int run = -2; run < RUNS; run++) {
        pnb_motion m;
        pnb_err err;
        double t0 = now();
        if (pnb_bvh_parse(text, len, path, &m, NULL, &err) != 0) {
            fprintf(stderr, "bench_bvh: %s\n", err.msg);
            return 1;
        }
        double t = now() - t0;
        if (run == -2) cold_ours = t;
        if (run >= 0) ours[run] = t;
        values = (long)m.nframes * m.skel.nchannels;
        if (run == -2) {
            first = m.values;
            m.values = NULL;
        }
        pnb_motion_free(&m);
    }
    for (int run = -2; run < RUNS; run++) {
        float *pv = NULL;
        double t0 = now();
        peer_values = plain_read(text, len, &pv);
        double t = now() - t0;
        if (run == -2) cold_peer = t;
        if (run >= 0) peer[run] = t;
        if (run == -2 && peer_values == values)
            for (long i = 0; i < values; i++)
                differ += memcmp(&pv[i], &first[i], sizeof(float)) != 0;
        free(pv);
    }
    free(first);
    double a = median(ours, RUNS), b = median(peer, RUNS);
    double mb = (double)len / 1e6;
    printf("BVH read: %s\n%.2f MB, %ld values, median of %d warm runs each, one core\n\n", path, mb,
           values, RUNS);
    printf("%-22s %10s %10s\n", "reader", "MB/s", "ms/read");
    printf("%-22s %10.1f %10.2f\n", "pnbridge", mb / a, a * 1e3);
    printf("%-22s %10.1f %10.2f\n", "strtod (same tokens)", mb / b, b * 1e3);
    printf("%-22s %10.2fx\n", "ratio", b / a);
    printf("\nfirst (cold) read: pnbridge %.2f ms, strtod %.2f ms, ratio %.2fx\n", cold_ours * 1e3,
           cold_peer * 1e3, cold_peer / cold_ours);
    printf("\nvalues differing (strtod then float rounding twice): %ld\n", differ);
    free(text);
    return 0;
}
