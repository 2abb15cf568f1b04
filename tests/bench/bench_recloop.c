/* What recording costs the caller's thread (the loop) per frame: a 120 fps
 * stream of 180 values paced in real time, each frame appended as the
 * bridge does, with the recorder polled every 25 ms as the bridge's timer
 * does.  The time inside append and poll is summed and divided by the
 * frames; one line per run, then the median of the runs.  It uses only
 * calls every version of src/splice/recorder.h has, so that the same file
 * measures a recorder that writes on the caller's thread and one with a
 * writer thread.
 * Usage: bench_recloop [DIR] [RUNS] [FRAMES]   (default . 5 600) */
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include <unistd.h>

#include "src/splice/recorder.h"
#include "src/bvh/skeleton.h"

static int64_t now_ns(void)
{
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (int64_t)t.tv_sec * 1000000000LL + t.tv_nsec;
}

static void sleep_until(int64_t t)
{
    struct timespec ts = {(time_t)(t / 1000000000LL), (long)(t % 1000000000LL)};
    clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &ts, NULL);
}

static int cmp_d(const void *a, const void *b)
{
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

int main(int argc, char **argv)
{
    const char *dir = argc > 1 ? argv[1] : ".";
    int runs = argc > 2 ? atoi(argv[2]) : 5;
    int frames = argc > 3 ? atoi(argv[3]) : 600;
    if (runs < 1 || runs > 100 || frames < 10) {
        fprintf(stderr, "usage: bench_recloop [DIR] [RUNS 1..100] [FRAMES >= 10]\n");
        return 2;
    }
    pnb_err err = {0};
    pnb_skeleton pn, skel;
    if (pnb_skeleton_builtin(&pn, PNB_SKEL_PN, PNB_LAYOUT_NODISP, &err) != 0 ||
        pnb_recorder_skeleton(&skel, &pn, 0, &err) != 0) {
        fprintf(stderr, "%s\n", err.msg);
        return 1;
    }
    char path[4096];
    snprintf(path, sizeof path, "%s/bench-recloop.bvh", dir);
    float v[180];
    uint32_t s = 1;
    for (int i = 0; i < 180; i++) {
        s = s * 1103515245u + 12345u;
        v[i] = (float)((double)(s >> 8) / 16777216.0 * 360.0 - 180.0);
    }
    double per[100];
    const int64_t period = 8333333, poll_every = 25000000;
    for (int k = 0; k < runs; k++) {
        pnb_recorder *r;
        pnb_recorder_opts o = {.force = 1, .rate = 120, .no_sidecar = 1};
        if (pnb_recorder_open(&r, path, &skel, &o, &err) != 0) {
            fprintf(stderr, "%s\n", err.msg);
            return 1;
        }
        int64_t spent = 0, next_poll = now_ns() + poll_every, t = now_ns();
        for (int f = 0; f < frames; f++) {
            t += period;
            sleep_until(t);
            v[f % 180] += 0.125f;
            int64_t a = now_ns();
            int rc = pnb_recorder_append(r, v, a, &err);
            if (a >= next_poll) {
                if (rc == 0) rc = pnb_recorder_poll(r, a, &err);
                next_poll += poll_every;
            }
            spent += now_ns() - a;
            if (rc < 0) {
                fprintf(stderr, "%s\n", err.msg);
                return 1;
            }
        }
        pnb_recorder_close(r, &err);
        per[k] = (double)spent / frames / 1e3;
        printf("run %d: %.2f us per frame in the caller (%d frames)\n", k + 1, per[k], frames);
    }
    qsort(per, (size_t)runs, sizeof per[0], cmp_d);
    printf("median of %d runs: %.2f us per frame\n", runs, per[runs / 2]);
    unlink(path);
    pnb_skeleton_free(&pn);
    pnb_skeleton_free(&skel);
    return 0;
}
