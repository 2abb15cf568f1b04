/* BVH reading speed: pnb_bvh_parse against a plain reader that tokenizes
 * the same way but converts every number with strtod, both on the same
 * in-memory file in the same run.  Prints MB/s (10^6 bytes) as the median of
 * the runs, warm (allocator reusing memory) and cold (a fresh process per
 * read), and the ratios.
 *
 *   bench_bvh [FILE.bvh]   (default: the goldnotch take in the shared data)
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <sys/wait.h>
#include <unistd.h>

#include "src/bvh/bvh.h"
#include "tests/support/util.h"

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

/* One read by pnbridge (who 0) or the strtod peer (who 1), result freed;
 * returns the seconds taken, or -1. */
static double time_read(int who, const char *text, size_t len)
{
    double t0 = now();
    if (who == 0) {
        pnb_motion m;
        pnb_err err;
        if (pnb_bvh_parse(text, len, "bench", &m, NULL, &err) != 0) {
            fprintf(stderr, "bench_bvh: %s\n", err.msg);
            return -1;
        }
        double t = now() - t0;
        pnb_motion_free(&m);
        return t;
    }
    float *pv = NULL;
    long n = plain_read(text, len, &pv);
    double t = now() - t0;
    free(pv);
    return n < 0 ? -1 : t;
}

/* time_read in a child process that has never allocated the values. */
static double time_read_cold(int who, const char *text, size_t len)
{
    int fd[2];
    double t = -1;
    if (pipe(fd) != 0) return -1;
    pid_t pid = fork();
    if (pid == 0) {
        t = time_read(who, text, len);
        ssize_t w = write(fd[1], &t, sizeof t);
        _exit(w == (ssize_t)sizeof t ? 0 : 1);
    }
    close(fd[1]);
    if (pid < 0 || read(fd[0], &t, sizeof t) != (ssize_t)sizeof t) t = -1;
    close(fd[0]);
    if (pid > 0) waitpid(pid, NULL, 0);
    return t;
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
    char *text = tu_slurp(path, &len);
    if (!text) {
        printf("SKIP: %s not found (give a BVH path or set PNB_SHARED_DATA)\n", path);
        return 0;
    }

    /* The two readers agree on every value (a check, not timed). */
    pnb_motion m;
    pnb_err err;
    float *pv = NULL;
    if (pnb_bvh_parse(text, len, path, &m, NULL, &err) != 0) {
        fprintf(stderr, "bench_bvh: %s\n", err.msg);
        return 1;
    }
    long values = (long)m.nframes * m.skel.nchannels, differ = 0;
    long peer_values = plain_read(text, len, &pv);
    if (peer_values != values) {
        fprintf(stderr, "bench_bvh: the strtod reader read %ld values, pnbridge %ld\n",
                peer_values, values);
        return 1;
    }
    for (long i = 0; i < values; i++) differ += memcmp(&pv[i], &m.values[i], sizeof(float)) != 0;
    pnb_motion_free(&m);
    free(pv);

    /* Warm: each reader in its own block after two untimed reads, so the
     * allocator hands back memory already touched.  Cold: each read in a
     * fresh child process, so its 1.5 MB of values are first-touch pages;
     * on this VM those page faults cost about as much as the parsing. */
    double warm[2][RUNS], cold[2][RUNS];
    for (int who = 0; who < 2; who++)
        for (int run = -2; run < RUNS; run++) {
            double t = time_read(who, text, len);
            if (t < 0) return 1;
            if (run >= 0) warm[who][run] = t;
        }
    for (int run = 0; run < RUNS; run++)
        for (int who = 0; who < 2; who++)
            if ((cold[who][run] = time_read_cold(who, text, len)) < 0) return 1;

    double mb = (double)len / 1e6;
    double wo = median(warm[0], RUNS), wp = median(warm[1], RUNS);
    double co = median(cold[0], RUNS), cp = median(cold[1], RUNS);
    printf("BVH read: %s\n%.2f MB, %ld values, medians of %d runs, one core\n\n", path, mb, values,
           RUNS);
    printf("%-22s %12s %12s %12s %12s\n", "reader", "warm MB/s", "warm ms", "cold MB/s", "cold ms");
    printf("%-22s %12.1f %12.2f %12.1f %12.2f\n", "pnbridge", mb / wo, wo * 1e3, mb / co, co * 1e3);
    printf("%-22s %12.1f %12.2f %12.1f %12.2f\n", "strtod (same tokens)", mb / wp, wp * 1e3, mb / cp,
           cp * 1e3);
    printf("%-22s %11.2fx %12s %11.2fx\n", "ratio", wp / wo, "", cp / co);
    printf("\nvalues where strtod-then-float differs from correct rounding: %ld\n", differ);
    free(text);
    return 0;
}
