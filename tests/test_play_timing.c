/* `pnbridge play` timing: a 120 fps stream measured by a client over
 * loopback for PNB_PLAY_TIMING_SECONDS (default 10) seconds, once for each
 * wakeup backend (timerfd and uv_timer, run side by side).
 *
 * Arrival time of frame k is t_k = t0 + k * P + d_k, where d_k >= 0 is the
 * delay added by wakeups, the kernel and the client's own scheduling.  On
 * a loaded 2-core machine d_k has outliers of tens of milliseconds, so the
 * checks use estimators that such outliers cannot move much:
 *   - the mean period from the lower envelope: the least-delayed frame in
 *     the first and in the last second (min of t_k - k P over each window),
 *     within 0.1% of 1/120 s;
 *   - the least-squares slope of t_k against k, within 0.1%;
 *   - no drift: envelope periods of the first and second halves (start,
 *     middle and end windows) agree within 0.1%;
 *   - every frame arrives (FrameIndex never skips).
 * The plain (t_last - t_first) / (k_last - k_first) and the jitter
 * (residuals from the fitted line) are printed, not judged: they carry the
 * machine's load.
 */
#include "tests/support/play_client.h"

#include "src/bvh/bvh.h"
#include "src/bvh/skeleton.h"
#include "tests/support/check.h"

#define RATE 120.0

typedef struct timing {
    double plain_ms;                   /* (t_last - t_first) / (k_last - k_first) */
    double mean_ms, slope_ms, half1_ms, half2_ms;
    double jitter_sd_us, jitter_p99_us, jitter_max_us;
    size_t n, gaps;
} timing;

static int cmp_double(const void *a, const void *b)
{
    double x = *(const double *)a, y = *(const double *)b;
    return x < y ? -1 : x > y;
}

/* The least-delayed frame among f[lo, hi): its k and t_k - k P (ms). */
static void envelope(const pc_frame *f, size_t lo, size_t hi, double p_ms, double *k_out,
                     double *o_out)
{
    double k0 = f[0].frame_index;
    *o_out = 1e300;
    for (size_t i = lo; i < hi; i++) {
        double k = (double)f[i].frame_index - k0;
        double o = (double)(f[i].t_ns - f[0].t_ns) / 1e6 - k * p_ms;
        if (o < *o_out) {
            *o_out = o;
            *k_out = k;
        }
    }
}

static void analyse(const pc_stream *s, double p_ms, timing *out)
{
    memset(out, 0, sizeof *out);
    out->n = s->n;
    if (s->n < 40) return;
    const pc_frame *f = s->f;
    size_t n = s->n, h = n / 2;
    for (size_t i = 1; i < n; i++) out->gaps += f[i].frame_index != f[i - 1].frame_index + 1;
    double k0 = f[0].frame_index;
    out->plain_ms = (double)(f[n - 1].t_ns - f[0].t_ns) / 1e6 /
                    ((double)f[n - 1].frame_index - k0);
    size_t w = (size_t)RATE < n / 8 ? (size_t)RATE : n / 8; /* one second of frames */
    double ka = 0, oa = 0, km = 0, om = 0, kb = 0, ob = 0;
    envelope(f, 0, w, p_ms, &ka, &oa);
    envelope(f, h - w / 2, h + w / 2, p_ms, &km, &om);
    envelope(f, n - w, n, p_ms, &kb, &ob);
    out->mean_ms = p_ms + (ob - oa) / (kb - ka);
    out->half1_ms = p_ms + (om - oa) / (km - ka);
    out->half2_ms = p_ms + (ob - om) / (kb - km);
    /* Least squares t = a + b k, in ms relative to the first frame. */
    double sk = 0, st = 0, skk = 0, skt = 0;
    for (size_t i = 0; i < n; i++) {
        double k = (double)f[i].frame_index - k0, t = (double)(f[i].t_ns - f[0].t_ns) / 1e6;
        sk += k;
        st += t;
        skk += k * k;
        skt += k * t;
    }
    double dn = (double)n;
    double b = (dn * skt - sk * st) / (dn * skk - sk * sk), a = (st - b * sk) / dn;
    out->slope_ms = b;
    double *res = malloc(n * sizeof *res), ss = 0;
    if (!res) return;
    for (size_t i = 0; i < n; i++) {
        double k = (double)f[i].frame_index - k0, t = (double)(f[i].t_ns - f[0].t_ns) / 1e6;
        double r = (t - (a + b * k)) * 1e3;
        ss += r * r;
        res[i] = fabs(r);
    }
    qsort(res, n, sizeof *res, cmp_double);
    out->jitter_sd_us = sqrt(ss / dn);
    out->jitter_p99_us = res[(size_t)(0.99 * (double)(n - 1))];
    out->jitter_max_us = res[n - 1];
    free(res);
}

static int write_file(const char *path)
{
    pnb_err err = {0};
    pnb_motion m;
    memset(&m, 0, sizeof m);
    int rc = -1;
    if (pnb_skeleton_builtin(&m.skel, PNB_SKEL_PN, PNB_LAYOUT_NODISP, &err) != 0) goto done;
    m.nframes = 240;
    m.rate = RATE;
    m.frame_time = 1.0 / RATE;
    m.values = calloc((size_t)m.nframes * (size_t)m.skel.nchannels, sizeof(float));
    if (!m.values) goto done;
    for (int f = 0; f < m.nframes; f++) m.values[(size_t)f * (size_t)m.skel.nchannels] = (float)f;
    rc = pnb_bvh_write_file(path, &m, &err);
done:
    if (rc != 0) fprintf(stderr, "cannot write %s: %s\n", path, err.msg);
    pnb_motion_free(&m);
    return rc;
}

int main(void)
{
    signal(SIGPIPE, SIG_IGN);
    double seconds = 10;
    const char *env = getenv("PNB_PLAY_TIMING_SECONDS");
    if (env && atof(env) >= 2) seconds = atof(env);
    char path[1200];
    snprintf(path, sizeof path, "%s/play_timing.bvh", pc_tmpdir());
    if (write_file(path) != 0) {
        CHECK_MSG(0, "cannot write the test file");
        return check_summary("test_play_timing");
    }
    static const char *timers[2] = {"timerfd", "uv"};
    pc_proc proc[2];
    int fd[2] = {-1, -1};
    pnb_axis_decoder *dec[2];
    pc_stream s[2];
    for (int i = 0; i < 2; i++) {
        const char *args[] = {"play", "--port", "0", "--format", "binary", "--loop",
                              "--timer", timers[i], "--verbose", path, NULL};
        char tag[32];
        snprintf(tag, sizeof tag, "timing-%s", timers[i]);
        memset(&s[i], 0, sizeof s[i]);
        dec[i] = pnb_axis_decoder_create(NULL, NULL);
        if (pc_spawn(&proc[i], tag, args, 1) == 0) fd[i] = pc_connect(proc[i].port, 0);
        CHECK_MSG(fd[i] >= 0, "%s: cannot start or connect", timers[i]);
    }
    /* Collect both streams for the whole run. */
    uint64_t end = pc_now_ns() + (uint64_t)(seconds * 1e9);
    static uint8_t buf[65536];
    pnb_err err = {0};
    while (pc_now_ns() < end) {
        struct pollfd pfd[2] = {{fd[0], POLLIN, 0}, {fd[1], POLLIN, 0}};
        if (poll(pfd, 2, 100) < 0) break;
        for (int i = 0; i < 2; i++) {
            if (fd[i] < 0 || !(pfd[i].revents & (POLLIN | POLLHUP | POLLERR))) continue;
            ssize_t r = read(fd[i], buf, sizeof buf);
            uint64_t t = pc_now_ns();
            if (r <= 0) {
                close(fd[i]);
                fd[i] = -1;
                continue;
            }
            s[i].t_now = t;
            pnb_axis_decoder_push(dec[i], buf, (size_t)r, pc_on_frame, &s[i], &err);
        }
    }
    const double want_ms = 1000.0 / RATE;
    printf("%-8s %6s %5s %11s %11s %11s %11s %11s %8s %8s %8s\n", "timer", "frames", "gaps",
           "plain ms", "mean ms", "slope ms", "half1 ms", "half2 ms", "sd us", "p99 us",
           "max us");
    for (int i = 0; i < 2; i++) {
        if (fd[i] >= 0) close(fd[i]);
        timing t;
        analyse(&s[i], want_ms, &t);
        printf("%-8s %6zu %5zu %11.7f %11.7f %11.7f %11.7f %11.7f %8.1f %8.1f %8.1f\n",
               timers[i], t.n, t.gaps, t.plain_ms, t.mean_ms, t.slope_ms, t.half1_ms,
               t.half2_ms, t.jitter_sd_us, t.jitter_p99_us, t.jitter_max_us);
        printf("%-8s error: plain %+.4f%%, mean %+.4f%%, slope %+.4f%%, half2/half1 %+.4f%%\n",
               timers[i], 100 * (t.plain_ms / want_ms - 1), 100 * (t.mean_ms / want_ms - 1),
               100 * (t.slope_ms / want_ms - 1), 100 * (t.half2_ms / t.half1_ms - 1));
        size_t want_n = (size_t)(seconds * RATE * 0.9);
        CHECK_MSG(t.n >= want_n, "%s: %zu frames in %.0f s", timers[i], t.n, seconds);
        CHECK_INT(t.gaps, 0);
        CHECK_NEAR(t.mean_ms / want_ms, 1.0, 1e-3);
        CHECK_NEAR(t.slope_ms / want_ms, 1.0, 1e-3);
        CHECK_NEAR(t.half2_ms / t.half1_ms, 1.0, 1e-3);
        CHECK_INT(pc_stop(&proc[i], SIGTERM, 5000), 0);
        /* The server's own view: how far behind schedule each tick left. */
        char log[16384];
        pc_read_stderr(&proc[i], log, sizeof log);
        const char *line = strstr(log, "ticks sent");
        while (line && line > log && line[-1] != '\n') line--;
        if (line) printf("%-8s server: %.*s\n", timers[i], (int)strcspn(line, "\n"), line);
        pnb_axis_decoder_destroy(dec[i]);
        pc_stream_free(&s[i]);
    }
    return check_summary("test_play_timing");
}
