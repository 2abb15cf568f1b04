/* Benchmark of the kata detector: time per pushed frame of a 120 fps
 * stream with 10 segments armed (the case the issue asks about), beside
 * its peer measured in the same run: the same detector comparing at the
 * stream rate (compare_rate = 120 Hz: no subsampling, 4x the ticks and
 * 4x longer openings).  Also 1 and 50 segments, and a 60 fps stream.
 *
 * The motion is synthetic (every joint on its own sum of sines around a
 * standing pose, the hip on a circle), so the benchmark needs no shared
 * data; the detector's work per frame does not depend on what is shown.
 * Each figure is the median over RUNS runs of the mean time per push
 * (thread CPU time: the machine is shared); p99 and max are over the single
 * pushes of one more run, timed one by one on the monotonic clock (whose
 * reads cost far less than the thread clock's, but which counts time
 * descheduled, so the max is an upper bound).
 * Usage: bench_detect [runs]   (default 9) */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "src/splice/detect.h"
#include "src/bvh/jointmap.h"

#define NV (PNB_MODEL_NJOINTS * 3)
#define STREAM_S 60.0
#define SEG_S 2.0

static double clock_s(clockid_t id)
{
    struct timespec t;
    clock_gettime(id, &t);
    return (double)t.tv_sec + (double)t.tv_nsec * 1e-9;
}

static int cmp_double(const void *a, const void *b)
{
    double x = *(const double *)a, y = *(const double *)b;
    return x < y ? -1 : x > y;
}

static double quantile(double *x, int n, double q)
{
    qsort(x, (size_t)n, sizeof *x, cmp_double);
    int i = (int)ceil(q * n) - 1;
    return x[i < 0 ? 0 : i >= n ? n - 1 : i];
}

/* A standing pose (cm, Y up, facing +Z) with legs of 82 cm. */
static const float rest[NV] = {
    0, 95, 0,  -9, 90, 0,  -9, 48, 0,  -9, 8, 0,  9, 90, 0,  9, 48, 0,  9, 8, 0,
    0, 105, 0,  0, 115, 0,  0, 125, 0,  0, 135, 0,  0, 150, 0,  0, 160, 0,
    -5, 143, 0,  -18, 143, 0,  -18, 115, 0,  -18, 90, 0,
    5, 143, 0,  18, 143, 0,  18, 115, 0,  18, 90, 0};

/* Frame at time t (s) of the motion with this seed. */
static void motion_at(unsigned seed, double t, float *p)
{
    double yaw = 0.2 * t + seed, c = cos(yaw), s = sin(yaw);
    double hx = 150 * sin(0.2 * t), hz = 150 * cos(0.2 * t);
    for (int j = 0; j < PNB_MODEL_NJOINTS; j++)
        for (int k = 0; k < 3; k++) {
            double v = (double)rest[3 * j + k];
            if (j > 0)
                for (int h = 1; h <= 3; h++) {
                    double f = 0.3 + 0.17 * ((seed * 7 + (unsigned)j * 3 + (unsigned)k + (unsigned)h) % 11);
                    v += (6.0 / h) * sin(2 * 3.14159265358979 * f * t + j + 2 * k + seed);
                }
            p[3 * j + k] = (float)v;
        }
    for (int j = 0; j < PNB_MODEL_NJOINTS; j++) {
        double x = (double)p[3 * j], z = (double)p[3 * j + 2];
        p[3 * j] = (float)(c * x + s * z + hx);
        p[3 * j + 2] = (float)(-s * x + c * z + hz);
    }
}

typedef struct result {
    double mean_us, p99_us, max_us;
    int hits;
} result;

static int bench(double rate, double compare_rate, int nseg, int runs, result *r)
{
    int T = (int)(STREAM_S * rate), Ts = (int)(SEG_S * 30) + 1;
    float *stream = malloc((size_t)T * NV * sizeof *stream);
    float *seg = malloc((size_t)Ts * NV * sizeof *seg);
    double *one = malloc((size_t)T * sizeof *one);
    double *means = malloc((size_t)runs * sizeof *means);
    pnb_detect_opts o;
    pnb_detect_opts_default(&o, rate);
    o.compare_rate = compare_rate;
    pnb_err err = {0};
    pnb_detector *d = pnb_detect_create(&o, nseg, &err);
    if (!stream || !seg || !one || !means || !d) {
        fprintf(stderr, "bench_detect: %s\n", d ? "out of memory" : err.msg);
        free(stream), free(seg), free(one), free(means), pnb_detect_free(d);
        return -1;
    }
    for (int f = 0; f < T; f++) motion_at(1, f / rate, stream + (size_t)f * NV);
    for (int i = 0; i < nseg; i++) {
        for (int f = 0; f < Ts; f++) motion_at(2 + (unsigned)i, f / 30.0, seg + (size_t)f * NV);
        char name[32];
        snprintf(name, sizeof name, "seg%d", i);
        if (pnb_detect_arm(d, name, seg, Ts, 30.0, &err) < 0) {
            fprintf(stderr, "bench_detect: %s\n", err.msg);
            return -1;
        }
    }
    r->hits = 0;
    pnb_detect_hit h;
    for (int k = 0; k < runs; k++) {
        pnb_detect_reset(d);
        double t0 = clock_s(CLOCK_THREAD_CPUTIME_ID);
        for (int f = 0; f < T; f++) r->hits += pnb_detect_push(d, stream + (size_t)f * NV, &h);
        means[k] = (clock_s(CLOCK_THREAD_CPUTIME_ID) - t0) / T;
    }
    pnb_detect_reset(d);
    for (int f = 0; f < T; f++) {
        double a = clock_s(CLOCK_MONOTONIC);
        pnb_detect_push(d, stream + (size_t)f * NV, &h);
        one[f] = clock_s(CLOCK_MONOTONIC) - a;
    }
    r->mean_us = 1e6 * quantile(means, runs, 0.5);
    r->p99_us = 1e6 * quantile(one, T, 0.99);
    r->max_us = 1e6 * quantile(one, T, 1.0);
    free(stream), free(seg), free(one), free(means);
    pnb_detect_free(d);
    return 0;
}

int main(int argc, char **argv)
{
    int runs = argc > 1 ? atoi(argv[1]) : 9;
    if (runs < 1) runs = 1;
    struct {
        const char *what;
        double rate, compare;
        int nseg;
    } rows[] = {
        {"ours: 120 fps, 10 segments, compared at 30 Hz", 120, 30, 10},
        {"peer: 120 fps, 10 segments, compared at 120 Hz", 120, 120, 10},
        {"ours: 120 fps, 1 segment", 120, 30, 1},
        {"ours: 120 fps, 50 segments", 120, 30, 50},
        {"ours: 60 fps, 10 segments", 60, 30, 10},
    };
    printf("kata detector, %g s of stream per run, median of %d runs (thread CPU time)\n",
           STREAM_S, runs);
    printf("%-50s %10s %10s %10s %12s\n", "case", "us/push", "p99 us", "max us",
           "x ours(10)");
    double ours = 0;
    for (size_t i = 0; i < sizeof rows / sizeof rows[0]; i++) {
        result r;
        if (bench(rows[i].rate, rows[i].compare, rows[i].nseg, runs, &r) != 0) return 1;
        if (i == 0) ours = r.mean_us;
        printf("%-50s %10.2f %10.2f %10.2f %12.2f\n", rows[i].what, r.mean_us, r.p99_us,
               r.max_us, r.mean_us / ours);
    }
    printf("frame period at 120 fps: 8333 us; 10 segments at 30 Hz use %.3f %% of one core\n",
           100.0 * ours / 8333.3);
    return 0;
}
