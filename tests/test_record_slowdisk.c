/* The bridge's recording on a slow disk, and killed (issue 23).
 *
 * Slow disk.  `pnbridge play` streams recordings/performance.bvh (binary,
 * with FrameIndex) into `pnbridge run --model none`; a client on the
 * bridge's binary listener checks every frame.  A recording started over
 * the control channel has a writer that sleeps 1 s before each write (the
 * recorder's test knob PNB_REC_TEST_DELAY_MS) behind a queue of 64 frames
 * (PNB_REC_TEST_QUEUE_FRAMES), so the queue overflows every second.
 * Checked:
 * - the client gets every frame (FrameIndex never skips) on time: the
 *   inter-frame p99 within 3 periods and no pause near a writer's sleep;
 * - `record stop` answers at once and the sidecar becomes complete later;
 * - the recording lists its gaps exactly: walking the file and the
 *   client's frames together, each file frame equals the client's, and
 *   the client frames between are exactly the "dropped" gaps' counts at
 *   their frames_before.
 *
 * SIGKILL.  Without the delay, the bridge is killed mid-recording: the
 * file reads (leniently) and holds every frame the client received more
 * than 100 ms before the kill.
 *
 * Invalid frames.  The test is the upstream: text frames numbered in their
 * first value, a few with a NaN, which the decoder drops; the recording's
 * sidecar lists them as "invalid" gaps at the right place with the right
 * counts, and the file holds every other frame. */
#include <cjson/cJSON.h>
#include <math.h>

#include "src/bvh/bvh.h"
#include "tests/support/bridge_client.h"
#include "tests/support/check.h"
#include "tests/support/util.h"

#define PERIOD_NS 8333333ULL /* performance.bvh plays at 120 fps */

typedef struct rig {
    pc_proc play, run;
    int play_port, ctl_port, bin_port;
    int fd;
    pnb_axis_decoder *dec;
    pc_stream s;
    char recdir[1100];
} rig;

static int rig_start(rig *g, const char *tag)
{
    memset(g, 0, sizeof *g);
    g->fd = -1;
    const char *src = getenv("PNB_SOURCE_DIR");
    char perf[1200], up[64], ctl[64];
    snprintf(perf, sizeof perf, "%s/recordings/performance.bvh", src ? src : ".");
    snprintf(g->recdir, sizeof g->recdir, "%s/%s", pc_tmpdir(), tag);
    mkdir(g->recdir, 0755);
    static const char *const names[] = {"slow.bvh", "slow.json", "kill.bvh", "kill.json"};
    for (size_t k = 0; k < 4; k++) { /* a previous run's takes */
        char old[1200];
        snprintf(old, sizeof old, "%s/%s", g->recdir, names[k]);
        unlink(old);
    }
    g->play_port = pc_free_port(NULL);
    g->ctl_port = pc_free_port(NULL);
    int lport = pc_free_port(NULL);
    pc_release_ports();
    char pport[16], listen[64];
    snprintf(listen, sizeof listen, "binary:127.0.0.1:%d", lport);
    snprintf(pport, sizeof pport, "%d", g->play_port);
    const char *pargs[] = {"play", "--port", pport, "--format", "binary", "--loop", perf, NULL};
    if (pc_spawn(&g->play, "slowdisk-play", pargs, 1) != 0) return -1;
    snprintf(up, sizeof up, "127.0.0.1:%d", g->play_port);
    snprintf(ctl, sizeof ctl, "127.0.0.1:%d", g->ctl_port);
    const char *rargs[] = {"run", "--upstream", up, "--listen", listen,
                           "--control", ctl, "--http", "off", "--record-dir", g->recdir,
                           "--model", "none", "--log-level", "info", NULL};
    if (pc_spawn(&g->run, tag, rargs, 0) != 0) return -1;
    g->bin_port = bc_wait_run(&g->run);
    if (g->bin_port <= 0) return -1;
    g->fd = pc_connect(g->bin_port, 0);
    g->dec = pnb_axis_decoder_create(NULL, NULL);
    return g->fd >= 0 && g->dec ? 0 : -1;
}

static void pump(rig *g, int ms)
{
    uint64_t until = pc_now_ns() + (uint64_t)ms * 1000000ULL;
    pc_stream *ss[1] = {&g->s};
    while (pc_now_ns() < until) pc_pump(1, &g->fd, &g->dec, ss, 20);
}

static void rig_end(rig *g)
{
    if (g->fd >= 0) close(g->fd);
    if (!g->run.reaped) CHECK_INT(pc_stop(&g->run, SIGTERM, 10000), 0);
    pc_stop(&g->play, SIGTERM, 5000);
    pnb_axis_decoder_destroy(g->dec);
    pc_stream_free(&g->s);
}

/* Starts a take of path (in the record folder) once the client has had
 * 0.8 s of frames; *first gets the client's frame count at the start.
 * Returns 0, or -1 (checked) when the bridge did not start or refused. */
static int start_take(rig *g, int up, const char *path, size_t *first)
{
    if (up != 0) {
        CHECK_MSG(0, "the bridge did not start");
        rig_end(g);
        return -1;
    }
    pump(g, 800);
    char req[256], reply[4096] = "";
    snprintf(req, sizeof req, "{\"cmd\":\"record\",\"action\":\"start\",\"path\":\"%s\"}",
             path);
    *first = g->s.n;
    int rc = bc_control(g->ctl_port, req, reply, sizeof reply);
    CHECK_MSG(rc == 0 && strstr(reply, "\"ok\":true") != NULL, "record start: %s", reply);
    return 0;
}

/* The first client frame at or after from whose values are file frame 0;
 * -1 when none. */
static long find_start(const pc_stream *s, size_t from, const float *v0, int nch)
{
    for (size_t i = from; i < s->n; i++)
        if (s->f[i].nvalues == nch && memcmp(s->f[i].values, v0, (size_t)nch * 4) == 0)
            return (long)i;
    return -1;
}

static int cmp_u64(const void *a, const void *b)
{
    uint64_t x = *(const uint64_t *)a, y = *(const uint64_t *)b;
    return (x > y) - (x < y);
}

/* Every frame the client got in [from, to): FrameIndex by one, and the
 * inter-arrival p99 and maximum into *p99, *max (ns). */
static void check_stream(const pc_stream *s, size_t from, size_t to, uint64_t *p99,
                         uint64_t *max)
{
    size_t n = to > from + 1 ? to - from - 1 : 0;
    uint64_t *d = malloc((n + 1) * sizeof *d);
    long skips = 0;
    for (size_t i = 0; i < n; i++) {
        const pc_frame *a = &s->f[from + i], *b = &s->f[from + i + 1];
        if (b->frame_index != a->frame_index + 1u) skips++;
        d[i] = b->t_ns - a->t_ns;
    }
    CHECK_MSG(skips == 0, "%ld FrameIndex skips in %zu frames the client got", skips, n + 1);
    qsort(d, n, sizeof *d, cmp_u64);
    *p99 = n ? d[n * 99 / 100] : 0;
    *max = n ? d[n - 1] : 0;
    free(d);
}

static void test_slow_disk(void)
{
    setenv("PNB_REC_TEST_DELAY_MS", "1000", 1);
    setenv("PNB_REC_TEST_QUEUE_FRAMES", "64", 1);
    rig g;
    int up = rig_start(&g, "slowdisk");
    unsetenv("PNB_REC_TEST_DELAY_MS");
    unsetenv("PNB_REC_TEST_QUEUE_FRAMES");
    size_t first;
    if (start_take(&g, up, "slow.bvh", &first) != 0) return;
    char reply[4096];
    pump(&g, 4500);
    uint64_t t0 = pc_now_ns();
    CHECK_INT(bc_control(g.ctl_port, "{\"cmd\":\"record\",\"action\":\"stop\"}", reply,
                         sizeof reply), 0);
    double stop_ms = (double)(pc_now_ns() - t0) / 1e6;
    CHECK_MSG(strstr(reply, "\"ok\":true") != NULL, "record stop: %s", reply);
    CHECK_MSG(stop_ms < 200, "record stop answered in %.1f ms", stop_ms);
    /* The writer still sleeps over its last batch: the sidecar completes
     * later, while the client goes on being served. */
    char side[1200], bvh[1200];
    snprintf(side, sizeof side, "%s/slow.json", g.recdir);
    snprintf(bvh, sizeof bvh, "%s/slow.bvh", g.recdir);
    cJSON *j = NULL;
    for (int k = 0; k < 50; k++) {
        pump(&g, 100);
        cJSON_Delete(j);
        j = tu_read_json(side);
        if (cJSON_IsTrue(cJSON_GetObjectItem(j, "complete"))) break;
    }
    CHECK_MSG(cJSON_IsTrue(cJSON_GetObjectItem(j, "complete")), "the sidecar never completed");
    pump(&g, 300);

    uint64_t p99 = 0, max = 0;
    check_stream(&g.s, first, g.s.n, &p99, &max);
    CHECK_MSG(p99 <= 3 * PERIOD_NS, "inter-frame p99 %.1f ms (period 8.3 ms)", (double)p99 / 1e6);
    CHECK_MSG(max < 500000000ULL, "the longest pause between frames: %.1f ms (the writer "
              "sleeps 1000 ms a write)", (double)max / 1e6);

    pnb_motion m;
    pnb_err err = {0};
    if (pnb_bvh_read(bvh, &m, NULL, &err) != 0) {
        CHECK_MSG(0, "%s", err.msg);
        cJSON_Delete(j);
        rig_end(&g);
        return;
    }
    CHECK_INT(cJSON_GetNumberValue(cJSON_GetObjectItem(j, "frames")), m.nframes);
    int nch = m.skel.nchannels;
    long i = m.nframes > 0 ? find_start(&g.s, first, m.values, nch) : -1;
    CHECK_MSG(i >= 0, "the recording's first frame is not among the client's");
    cJSON *gaps = cJSON_GetObjectItem(j, "gaps");
    int ngaps = cJSON_GetArraySize(gaps), gi = 0, mismatch = 0;
    long long dropped = 0;
    for (int f = 0; i >= 0 && f < m.nframes; f++, i++) {
        /* The client frames a gap before this file frame stands for. */
        while (gi < ngaps) {
            cJSON *gp = cJSON_GetArrayItem(gaps, gi);
            if (cJSON_GetNumberValue(cJSON_GetObjectItem(gp, "frames_before")) != f) break;
            CHECK_STR(cJSON_GetStringValue(cJSON_GetObjectItem(gp, "kind")), "dropped");
            long long n = (long long)cJSON_GetNumberValue(cJSON_GetObjectItem(gp, "frames"));
            dropped += n;
            i += (long)n;
            gi++;
        }
        if (i >= (long)g.s.n ||
            memcmp(g.s.f[i].values, m.values + (size_t)f * (size_t)nch, (size_t)nch * 4) != 0) {
            if (mismatch++ == 0) CHECK_MSG(0, "file frame %d is not the client's frame %ld", f, i);
        }
    }
    CHECK_INT(mismatch, 0);
    CHECK_INT(gi, ngaps); /* every gap was met at its place */
    CHECK_MSG(ngaps >= 2 && dropped > 0, "%d gaps, %lld frames dropped", ngaps, dropped);
    printf("slow disk: %d frames in the file, %d gaps of %lld dropped frames; client: %zu "
           "frames, no skip, inter-frame p99 %.1f ms, max %.1f ms; stop answered in %.1f ms\n",
           m.nframes, ngaps, dropped, g.s.n - first, (double)p99 / 1e6, (double)max / 1e6,
           stop_ms);
    char log[65536];
    pc_read_stderr(&g.run, log, sizeof log);
    CHECK_MSG(strstr(log, "the disk falls behind") != NULL, "no warning in the log");
    pnb_motion_free(&m);
    cJSON_Delete(j);
    rig_end(&g);
}

static void test_kill(void)
{
    rig g;
    size_t first;
    if (start_take(&g, rig_start(&g, "slowdisk-kill"), "kill.bvh", &first) != 0) return;
    pump(&g, 2000);
    uint64_t t_kill = pc_now_ns();
    kill(g.run.pid, SIGKILL);
    CHECK(pc_wait(&g.run, 5000) == -1 && WIFSIGNALED(g.run.status));
    char bvh[1200];
    snprintf(bvh, sizeof bvh, "%s/kill.bvh", g.recdir);
    pnb_motion m;
    pnb_err err = {0};
    pnb_bvh_opts o = {.lenient = 1, .warning = {0}};
    if (pnb_bvh_read(bvh, &m, &o, &err) != 0) {
        CHECK_MSG(0, "the killed recording does not read: %s", err.msg);
        rig_end(&g);
        return;
    }
    long i = m.nframes > 0 ? find_start(&g.s, first, m.values, m.skel.nchannels) : -1;
    CHECK_MSG(i >= 0, "the recording's first frame is not among the client's");
    long old = 0, sent = 0;
    for (size_t k = (size_t)(i >= 0 ? i : 0); i >= 0 && k < g.s.n; k++) {
        old += g.s.f[k].t_ns <= t_kill - 100000000ULL;
        sent += g.s.f[k].t_ns <= t_kill;
    }
    CHECK_MSG(m.nframes >= old, "%d frames in the file, the client got %ld more than 100 ms "
              "before the kill", m.nframes, old);
    printf("kill: the client got %ld frames of the recording before the SIGKILL; the file holds "
           "%d (%ld were >100 ms old), %.0f ms lost%s%s\n", sent, m.nframes, old,
           (double)(sent - m.nframes) * 1000.0 / 120.0, o.warning[0] ? "; lenient: " : "", o.warning);
    pnb_motion_free(&m);
    rig_end(&g);
}

/* Text frame k of 180 values (the first is k) into buf; with a NaN when
 * bad.  Returns the length. */
static size_t text_frame(char *buf, size_t cap, int k, int bad)
{
    size_t n = (size_t)snprintf(buf, cap, "0 Avatar00 %d", k);
    for (int i = 1; i < 180 && n < cap; i++)
        n += (size_t)snprintf(buf + n, cap - n, bad && i == 5 ? " nan" : " %d.%d", i % 90,
                              ((k + i) % 10 + 10) % 10);
    n += (size_t)snprintf(buf + n, cap - n, " ||\r\n");
    return n;
}

/* Sends frames [from, to) at 120 fps on fd; k is bad when is_bad(k). */
static int send_frames(int fd, int from, int to, const int *bad, int nbad)
{
    static char buf[8192];
    uint64_t t = pc_now_ns();
    for (int k = from; k < to; k++) {
        int b = 0;
        for (int i = 0; i < nbad; i++) b |= bad[i] == k;
        size_t n = text_frame(buf, sizeof buf, k, b);
        if (write(fd, buf, n) != (ssize_t)n) return -1;
        t += PERIOD_NS;
        while (pc_now_ns() < t) pc_sleep_ms(1);
    }
    return 0;
}

static void test_invalid(void)
{
    int lfd = -1, port = pc_free_port(&lfd), ctl = pc_free_port(NULL);
    pc_release_ports();
    char recdir[1100], up[64], cs[64];
    snprintf(recdir, sizeof recdir, "%s/slowdisk-invalid", pc_tmpdir());
    mkdir(recdir, 0755);
    char bvh[1200], side[1200];
    snprintf(bvh, sizeof bvh, "%s/inv.bvh", recdir);
    snprintf(side, sizeof side, "%s/inv.json", recdir);
    unlink(bvh);
    unlink(side);
    snprintf(up, sizeof up, "127.0.0.1:%d", port);
    snprintf(cs, sizeof cs, "127.0.0.1:%d", ctl);
    if (port < 0 || listen(lfd, 1) != 0) {
        CHECK_MSG(0, "cannot listen");
        return;
    }
    const char *rargs[] = {"run", "--upstream", up, "--listen", "off", "--control", cs,
                           "--http", "off", "--record-dir", recdir, "--model", "none",
                           "--log-level", "info", NULL};
    pc_proc run;
    if (pc_spawn(&run, "slowdisk-invalid", rargs, 0) != 0) {
        close(lfd);
        return;
    }
    struct pollfd p = {lfd, POLLIN, 0};
    int fd = poll(&p, 1, 10000) == 1 ? accept(lfd, NULL, NULL) : -1;
    CHECK_MSG(fd >= 0, "the bridge did not connect");
    int one = 1; /* one frame a segment, as Axis sends them */
    if (fd >= 0) setsockopt(fd, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one);
    char reply[4096] = "";
    const int bad[] = {60, 61, 62, 150};
    if (fd >= 0) {
        CHECK_INT(send_frames(fd, -120, 0, NULL, 0), 0); /* warm-up, first value negative */
        CHECK_INT(bc_control(ctl, "{\"cmd\":\"record\",\"action\":\"start\",\"path\":"
                             "\"inv.bvh\"}", reply, sizeof reply), 0);
        CHECK_MSG(strstr(reply, "\"ok\":true") != NULL, "record start: %s", reply);
        CHECK_INT(send_frames(fd, 0, 240, bad, 4), 0);
        pc_sleep_ms(100);
        CHECK_INT(bc_control(ctl, "{\"cmd\":\"record\",\"action\":\"stop\"}", reply,
                             sizeof reply), 0);
    }
    cJSON *j = NULL;
    for (int k = 0; k < 50 && !cJSON_IsTrue(cJSON_GetObjectItem(j, "complete")); k++) {
        pc_sleep_ms(100);
        cJSON_Delete(j);
        j = tu_read_json(side);
    }
    pnb_motion m;
    pnb_err err = {0};
    int w = 0, next = 0, order = 1;
    long long kept = 0;
    if (pnb_bvh_read(bvh, &m, NULL, &err) == 0) {
        /* Warm-up frames that were on their way at the start, then 0..239
         * without the bad ones, in order. */
        for (int f = 0; f < m.nframes; f++) {
            int k = (int)m.values[(size_t)f * (size_t)m.skel.nchannels];
            if (k < 0) {
                w += next == 0;
                continue;
            }
            while (next == bad[0] || next == bad[1] || next == bad[2] || next == bad[3]) next++;
            order &= k == next;
            next = k + 1;
            kept++;
        }
        pnb_motion_free(&m);
    } else {
        CHECK_MSG(0, "%s", err.msg);
    }
    CHECK_MSG(order && kept == 236, "the file holds %lld of the 236 good frames, in order: %d",
              kept, order);
    cJSON *gaps = cJSON_GetObjectItem(j, "gaps");
    CHECK_INT(cJSON_GetArraySize(gaps), 2);
    cJSON *g0 = cJSON_GetArrayItem(gaps, 0), *g1 = cJSON_GetArrayItem(gaps, 1);
    CHECK_STR(cJSON_GetStringValue(cJSON_GetObjectItem(g0, "kind")), "invalid");
    CHECK_INT(cJSON_GetNumberValue(cJSON_GetObjectItem(g0, "frames_before")), w + 60);
    CHECK_INT(cJSON_GetNumberValue(cJSON_GetObjectItem(g0, "frames")), 3);
    CHECK_STR(cJSON_GetStringValue(cJSON_GetObjectItem(g1, "kind")), "invalid");
    CHECK_INT(cJSON_GetNumberValue(cJSON_GetObjectItem(g1, "frames_before")), w + 147);
    CHECK_INT(cJSON_GetNumberValue(cJSON_GetObjectItem(g1, "frames")), 1);
    printf("invalid: %lld frames kept, gaps at %g (%g frames) and %g (%g)\n", kept,
           cJSON_GetNumberValue(cJSON_GetObjectItem(g0, "frames_before")),
           cJSON_GetNumberValue(cJSON_GetObjectItem(g0, "frames")),
           cJSON_GetNumberValue(cJSON_GetObjectItem(g1, "frames_before")),
           cJSON_GetNumberValue(cJSON_GetObjectItem(g1, "frames")));
    cJSON_Delete(j);
    if (fd >= 0) close(fd);
    close(lfd);
    CHECK_INT(pc_stop(&run, SIGTERM, 10000), 0);
}

int main(void)
{
    test_invalid();
    test_slow_disk();
    test_kill();
    return check_summary("test_record_slowdisk");
}
