/* Benchmark of the crash-safe recorder's flush: what one flush of 50 ms of
 * a 120 fps stream (6 frames of 180 values) costs in wall time, for
 *   - peer:   a plain recorder: stdio fwrite of the frame lines + fflush
 *             (no count in the file, so a kill leaves an unreadable BVH);
 *   - ours:   write of the frames + pwrite of the Frames: field;
 *   - ours+sync: the same + fdatasync (power-loss safety, --sync).
 * The three alternate flush by flush in one run, on files in DIR, so they
 * see the same disk and load.  Reports the median, 90th percentile and
 * maximum over FLUSHES flushes each; also the cost of formatting a frame.
 * Usage: bench_recorder [DIR] [FLUSHES]   (default . and 300) */
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <unistd.h>

#include "src/bvh/bvh.h"
#include "src/splice/recorder.h"
#include "src/bvh/skeleton.h"

#define FRAMES_PER_FLUSH 6
#define NVAL 180

static int64_t now_ns(void)
{
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (int64_t)t.tv_sec * 1000000000LL + t.tv_nsec;
}

static int cmp_i64(const void *a, const void *b)
{
    int64_t x = *(const int64_t *)a, y = *(const int64_t *)b;
    return (x > y) - (x < y);
}

static void report(const char *name, int64_t *t, int n)
{
    qsort(t, (size_t)n, sizeof *t, cmp_i64);
    printf("%-12s %10.1f %10.1f %10.1f\n", name, (double)t[n / 2] / 1e3,
           (double)t[n * 9 / 10] / 1e3, (double)t[n - 1] / 1e3);
}

int main(int argc, char **argv)
{
    const char *dir = argc > 1 ? argv[1] : ".";
    int flushes = argc > 2 ? atoi(argv[2]) : 300;
    if (flushes < 10) flushes = 10;
    pnb_err err = {0};
    pnb_skeleton pn, skel;
    if (pnb_skeleton_builtin(&pn, PNB_SKEL_PN, PNB_LAYOUT_NODISP, &err) != 0 ||
        pnb_recorder_skeleton(&skel, &pn, 0, &err) != 0) {
        fprintf(stderr, "%s\n", err.msg);
        return 1;
    }
    char p_ours[4096], p_sync[4096], p_peer[4096];
    snprintf(p_ours, sizeof p_ours, "%s/bench-rec-ours.bvh", dir);
    snprintf(p_sync, sizeof p_sync, "%s/bench-rec-sync.bvh", dir);
    snprintf(p_peer, sizeof p_peer, "%s/bench-rec-peer.bvh", dir);
    pnb_recorder *ours, *sync;
    pnb_recorder_opts o = {.force = 1, .rate = 120, .no_sidecar = 1};
    if (pnb_recorder_open(&ours, p_ours, &skel, &o, &err) != 0) {
        fprintf(stderr, "%s\n", err.msg);
        return 1;
    }
    o.sync = 1;
    if (pnb_recorder_open(&sync, p_sync, &skel, &o, &err) != 0) {
        fprintf(stderr, "%s\n", err.msg);
        return 1;
    }
    FILE *peer = fopen(p_peer, "wb");
    if (!peer) {
        perror(p_peer);
        return 1;
    }
    float v[NVAL];
    uint32_t s = 1;
    for (int i = 0; i < NVAL; i++) {
        s = s * 1103515245u + 12345u;
        v[i] = (float)((double)(s >> 8) / 16777216.0 * 360.0 - 180.0);
    }
    char line[NVAL * 40];
    int64_t *t_ours = malloc((size_t)flushes * sizeof *t_ours);
    int64_t *t_sync = malloc((size_t)flushes * sizeof *t_sync);
    int64_t *t_peer = malloc((size_t)flushes * sizeof *t_peer);
    int64_t fmt_total = 0;
    for (int k = 0; k < flushes; k++) {
        for (int f = 0; f < FRAMES_PER_FLUSH; f++) {
            v[f % NVAL] += 0.125f;
            /* now_ns 0: the age trigger never fires, flush is explicit. */
            pnb_recorder_append(ours, v, 0, &err);
            pnb_recorder_append(sync, v, 0, &err);
            int64_t a = now_ns();
            int n = pnb_bvh_format_frame(line, sizeof line, v, NVAL);
            fmt_total += now_ns() - a;
            fwrite(line, 1, (size_t)n, peer);
        }
        int64_t a = now_ns();
        fflush(peer);
        int64_t b = now_ns();
        if (pnb_recorder_flush(ours, &err) != 0) break;
        int64_t c = now_ns();
        if (pnb_recorder_flush(sync, &err) != 0) break;
        int64_t d = now_ns();
        t_peer[k] = b - a;
        t_ours[k] = c - b;
        t_sync[k] = d - c;
    }
    if (err.msg[0]) {
        fprintf(stderr, "%s\n", err.msg);
        return 1;
    }
    printf("flush of %d frames x %d values (50 ms at 120 fps), %d flushes, in %s\n",
           FRAMES_PER_FLUSH, NVAL, flushes, dir);
    printf("%-12s %10s %10s %10s\n", "", "median us", "p90 us", "max us");
    report("peer fflush", t_peer, flushes);
    report("ours", t_ours, flushes);
    report("ours+sync", t_sync, flushes);
    printf("formatting one frame: %.1f us (mean)\n",
           (double)fmt_total / 1e3 / (flushes * FRAMES_PER_FLUSH));
    pnb_recorder_close(ours, &err);
    pnb_recorder_close(sync, &err);
    fclose(peer);
    unlink(p_ours);
    unlink(p_sync);
    unlink(p_peer);
    free(t_ours);
    free(t_sync);
    free(t_peer);
    pnb_skeleton_free(&pn);
    pnb_skeleton_free(&skel);
    return 0;
}
