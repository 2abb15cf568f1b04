#define _GNU_SOURCE 1 /* memmem */
/* End to end over loopback: `play` into `run`, with text and binary
 * clients.  Passthrough is byte-identical, an upstream restart is survived,
 * a client that never reads is closed without hurting a reading one, and
 * churn leaks no descriptors. */
#include <dirent.h>

#include "src/bvh/bvh.h"
#include "src/bvh/skeleton.h"
#include "tests/support/check.h"
#include "tests/support/play_client.h"

#define RATE 120.0

/* With PNB_VALGRIND set, the bridge runs under valgrind memcheck (errors
 * and definite leaks make it exit 99), and the checks that measure time
 * are relaxed or left out: valgrind runs the bridge tens of times slower. */
static int vg;

/* A smooth synthetic PN take at 120 fps. */
static int write_take(const char *path, int frames)
{
    pnb_motion m;
    memset(&m, 0, sizeof m);
    if (pnb_skeleton_builtin(&m.skel, PNB_SKEL_PN, PNB_LAYOUT_NODISP, NULL) != 0) return -1;
    m.nframes = frames;
    m.rate = RATE;
    m.frame_time = 1.0 / RATE;
    m.values = calloc((size_t)frames * (size_t)m.skel.nchannels, sizeof(float));
    for (int f = 0; f < frames; f++) {
        float *v = m.values + (size_t)f * (size_t)m.skel.nchannels;
        double t = f / RATE;
        v[0] = (float)(10 * sin(t));
        v[1] = (float)(95 + 2 * sin(3 * t));
        v[2] = (float)(20 * cos(0.5 * t));
        for (int c = 3; c < m.skel.nchannels; c++) v[c] = (float)(30 * sin(t * (1 + c % 7) + c));
    }
    pnb_err err;
    int rc = pnb_bvh_write_file(path, &m, &err);
    if (rc) fprintf(stderr, "%s\n", err.msg);
    pnb_motion_free(&m);
    return rc;
}

/* Raw bytes of one connection. */
typedef struct rawbuf {
    uint8_t *p;
    size_t n, cap;
    uint64_t *t;   /* arrival time of each byte's read chunk, per frame end */
} rawbuf;

static void raw_append(rawbuf *r, const uint8_t *d, size_t n)
{
    if (r->n + n > r->cap) {
        r->cap = (r->n + n) * 2;
        r->p = realloc(r->p, r->cap);
    }
    memcpy(r->p + r->n, d, n);
    r->n += n;
}

/* Reads all the fds for ms milliseconds into their rawbufs. */
static void pump(const int *fds, rawbuf *bufs, int n, int ms)
{
    uint64_t end = pc_now_ns() + (uint64_t)ms * 1000000ull;
    uint8_t tmp[65536];
    while (pc_now_ns() < end) {
        struct pollfd p[16];
        for (int i = 0; i < n; i++) p[i] = (struct pollfd){fds[i], POLLIN, 0};
        if (poll(p, (nfds_t)n, 20) <= 0) continue;
        for (int i = 0; i < n; i++)
            if (p[i].revents & (POLLIN | POLLHUP)) {
                ssize_t r = read(fds[i], tmp, sizeof tmp);
                if (r > 0) raw_append(&bufs[i], tmp, (size_t)r);
            }
    }
}

static int count_text_frames(const rawbuf *r)
{
    int n = 0;
    for (size_t i = 0; i + 1 < r->n; i++)
        if (r->p[i] == '|' && r->p[i + 1] == '|') n++, i++;
    return n;
}

/* Cuts a bridge client's text stream back to whole frames: it starts at a
 * frame (checked) and ends at a CRLF. */
static void whole_frames(const rawbuf *r, size_t *from, size_t *to)
{
    size_t a = 0, b = r->n;
    /* Leave out the last two frames: the direct connection's last read may
     * have stopped inside a frame that the bridge had already forwarded. */
    for (int k = 0; k < 3; k++) {
        if (b > 0) b--;
        while (b > 0 && r->p[b - 1] != '\n') b--;
    }
    *from = a;
    *to = b;
}

static int contains(const rawbuf *hay, const uint8_t *needle, size_t n)
{
    if (n == 0) return 1;
    return memmem(hay->p, hay->n, needle, n) != NULL;
}

static int fd_count(pid_t pid)
{
    char path[64];
    snprintf(path, sizeof path, "/proc/%d/fd", (int)pid);
    DIR *d = opendir(path);
    if (!d) return -1;
    int n = 0;
    while (readdir(d)) n++;
    closedir(d);
    return n - 2;
}

static double load_average(void)
{
    double l = 0;
    FILE *f = fopen("/proc/loadavg", "r");
    if (f) {
        if (fscanf(f, "%lf", &l) != 1) l = 0;
        fclose(f);
    }
    return l;
}

/* One measurement of section 3, for 8 s: a reading client's frames matched
 * to the same bytes straight from play, with the kernel's receive stamps.
 * With lazy non-NULL, a client that never reads (tiny receive buffer, left
 * in *lazy for the caller to close) sits beside it the whole time, so its
 * write is stuck past the 5 s limit.  Fills the frames matched, those
 * skipped, and the added latency's p50, p90, p99 and max in ms (all 0
 * when no frame matched). */
typedef struct stall_lat {
    int nl, skipped;
    double p50, p90, p99, max;
} stall_lat;

static void measure_reader(int tport, int up_port, int *lazy, stall_lat *out)
{
    memset(out, 0, sizeof *out);
    if (lazy) {
        *lazy = pc_connect(tport, 4096);
        CHECK(*lazy >= 0);
    }
    int direct2 = pc_connect(up_port, 0);
    int reader = pc_connect(tport, 0);
    int rfds[2] = {direct2, reader};
    /* Kernel receive stamps: the test's own wake-ups do not count. */
    for (int i = 0; i < 2; i++) CHECK_INT(pc_stamp_receives(rfds[i]), 0);
    rawbuf rb[2];
    memset(rb, 0, sizeof rb);
    /* Read the reader in lockstep with the direct client, stamping each
     * frame's arrival on both, to measure the bridge's added latency. */
    uint64_t *t_direct = calloc(20000, sizeof *t_direct), *t_reader = calloc(20000, sizeof *t_reader);
    int nd = 0, nr = 0;
    size_t scan[2] = {0, 0};
    uint64_t t_end = pc_now_ns() + 8000000000ull;
    uint8_t tmp[65536];
    while (pc_now_ns() < t_end) {
        struct pollfd p[2] = {{direct2, POLLIN, 0}, {reader, POLLIN, 0}};
        if (poll(p, 2, 20) <= 0) continue;
        for (int i = 0; i < 2; i++) {
            if (!(p[i].revents & POLLIN)) continue;
            uint64_t now;
            ssize_t r = pc_recv_stamped(rfds[i], tmp, sizeof tmp, &now);
            if (r <= 0) continue;
            raw_append(&rb[i], tmp, (size_t)r);
            for (; scan[i] + 1 < rb[i].n; scan[i]++)
                if (rb[i].p[scan[i]] == '|' && rb[i].p[scan[i] + 1] == '|') {
                    if (i == 0 && nd < 20000) t_direct[nd++] = now;
                    if (i == 1 && nr < 20000) t_reader[nr++] = now;
                    scan[i]++;
                }
        }
    }
    /* Match each of the reader's frames to the same bytes in play's stream
     * (in order, so a skipped frame is seen as such) and take the added
     * latency as the difference of the two arrival times. */
    size_t *off_d = calloc((size_t)nd + 1, sizeof *off_d), *off_r = calloc((size_t)nr + 1, sizeof *off_r);
    int kd = 0, kr = 0;
    for (size_t i = 0; i + 1 < rb[0].n && kd < nd; i++)
        if (rb[0].p[i] == '\r' && rb[0].p[i + 1] == '\n') off_d[++kd] = i + 2;
    for (size_t i = 0; i + 1 < rb[1].n && kr < nr; i++)
        if (rb[1].p[i] == '\r' && rb[1].p[i + 1] == '\n') off_r[++kr] = i + 2;
    double *lat = calloc((size_t)nr + 1, sizeof *lat);
    int nl = 0, skipped = 0, j = 0, started = 0;
    for (int k = 0; k < kr; k++) {
        size_t len = off_r[k + 1] - off_r[k];
        int found = -1;
        for (int q = j; q < kd; q++)
            if (off_d[q + 1] - off_d[q] == len &&
                memcmp(rb[0].p + off_d[q], rb[1].p + off_r[k], len) == 0) {
                found = q;
                break;
            }
        if (found < 0) continue;
        if (started) skipped += found - j;
        started = 1;
        lat[nl++] = (double)((int64_t)t_reader[k] - (int64_t)t_direct[found]) * 1e-6;
        j = found + 1;
    }
    for (int i = 1; i < nl; i++)
        for (int q = i; q > 0 && lat[q] < lat[q - 1]; q--) {
            double t = lat[q]; lat[q] = lat[q - 1]; lat[q - 1] = t;
        }
    out->nl = nl;
    out->skipped = skipped;
    if (nl > 0) {
        out->p50 = lat[nl / 2];
        out->p90 = lat[(int)(nl * 0.90)];
        out->p99 = lat[(int)(nl * 0.99)];
        out->max = lat[nl - 1];
    }
    free(off_d);
    free(off_r);
    free(lat);
    free(t_direct);
    free(t_reader);
    free(rb[0].p);
    free(rb[1].p);
    close(direct2);
    close(reader);
}


static uint64_t prng = 88172645463325252ull;
static unsigned rnd(unsigned n)
{
    prng ^= prng << 13;
    prng ^= prng >> 7;
    prng ^= prng << 17;
    return (unsigned)(prng % n);
}

/* Starts `pnbridge run ARGS` under valgrind, its stderr in TMP/tag.err and
 * valgrind's report in TMP/tag.valgrind. */
static int spawn_valgrind(pc_proc *p, const char *tag, const char *const *args)
{
    static char logopt[1400];
    snprintf(logopt, sizeof logopt, "--log-file=%s/%s.valgrind", pc_tmpdir(), tag);
    const char *argv[64] = {"valgrind", "--quiet", "--error-exitcode=99", "--leak-check=full",
                            "--errors-for-leak-kinds=definite", logopt, pc_binary()};
    int n = 7;
    for (int i = 0; args[i] && n < 63; i++) argv[n++] = args[i];
    argv[n] = NULL;
    return pc_spawn_argv(p, tag, argv);
}

int main(void)
{
    const char *vgenv = getenv("PNB_VALGRIND");
    vg = vgenv && *vgenv;
    if (vg) printf("valgrind mode: the bridge runs under memcheck; timing is not judged\n");
    char take[1200], ports[3][16], upstream[64], ltext[64], lbin[64];
    snprintf(take, sizeof take, "%s/bridge-take.bvh", pc_tmpdir());
    if (write_take(take, 1200) != 0) return 1;
    signal(SIGPIPE, SIG_IGN);

    /* 1. play (text) and a direct client that sees what play sends. */
    pc_proc play, run;
    const char *pargs[] = {"play", take, "--port", "0", "--loop", NULL};
    if (pc_spawn(&play, "bridge-play", pargs, 1) != 0) return 1;
    int up_port = play.port;
    int direct = pc_connect(up_port, 0);
    CHECK(direct >= 0);

    int tport = pc_free_port(NULL), bport = pc_free_port(NULL);
    pc_release_ports();
    snprintf(upstream, sizeof upstream, "127.0.0.1:%d", up_port);
    snprintf(ltext, sizeof ltext, "text:127.0.0.1:%d", tport);
    snprintf(lbin, sizeof lbin, "binary:127.0.0.1:%d", bport);
    (void)ports;
    const char *rargs[] = {"run", "--upstream", upstream, "--listen", ltext, "--listen", lbin,
                           "--control", "off", "--http", "off", "--log-level", "info",
                           /* the relay alone: the splice has tests of its own */
                           "--model", "none", NULL};
    int spawned = vg ? spawn_valgrind(&run, "bridge-run-vg", rargs)
                     : pc_spawn(&run, "bridge-run", rargs, 0);
    if (spawned != 0 || pc_wait_line(&run, "run: upstream", vg ? 60000 : 5000) != 0) {
        pc_stop(&play, SIGTERM, 2000);
        return 1;
    }
    int fds[4] = {direct, pc_connect(tport, 0), pc_connect(tport, 0), pc_connect(bport, 0)};
    CHECK(fds[1] >= 0 && fds[2] >= 0 && fds[3] >= 0);
    /* The second text client half-closes at once, as `nc < /dev/null`
     * does: it must still get the stream. */
    shutdown(fds[2], SHUT_WR);
    rawbuf bufs[4];
    memset(bufs, 0, sizeof bufs);
    pump(fds, bufs, 4, 2500);

    /* Passthrough: each text client's whole frames are, byte for byte, a
     * contiguous run of what play sent. */
    for (int i = 1; i <= 2; i++) {
        size_t a, b;
        whole_frames(&bufs[i], &a, &b);
        int frames = count_text_frames(&bufs[i]);
        printf("text client %d: %zu bytes, %d frames\n", i, bufs[i].n, frames);
        CHECK_MSG(frames > (vg ? 20 : 200), "text client %d got %d frames in 2.5 s", i, frames);
        CHECK_MSG(bufs[i].n > 0 && bufs[i].p[0] >= '0' && bufs[i].p[0] <= '9',
                  "text client %d does not start at a frame", i);
        int ok = contains(&bufs[0], bufs[i].p + a, b - a);
        CHECK_MSG(ok, "text client %d's bytes are not a run of play's stream", i);
        if (!ok) {
            /* Say where it breaks, frame by frame. */
            size_t pos = a;
            int k = 0;
            while (pos < b) {
                const uint8_t *e = memmem(bufs[i].p + pos, b - pos, "\r\n", 2);
                size_t len = (size_t)(e - (bufs[i].p + pos)) + 2;
                if (!contains(&bufs[0], bufs[i].p + pos, len)) {
                    fprintf(stderr, "frame %d (byte %zu, %zu bytes) not in play's stream: %.40s\n",
                            k, pos, len, (const char *)bufs[i].p + pos);
                    break;
                }
                pos += len;
                k++;
            }
        }
    }
    /* The binary client: every frame re-encoded from the text frames, in
     * order, FrameIndex counting up by one, values bit-equal to decoding
     * play's text. */
    {
        pnb_axis_decoder *dt = pnb_axis_decoder_create(NULL, NULL);
        pnb_axis_decoder *db = pnb_axis_decoder_create(NULL, NULL);
        pc_stream st = {0}, sb = {0};
        pnb_axis_decoder_push(dt, bufs[0].p, bufs[0].n, pc_on_frame, &st, NULL);
        pnb_axis_decoder_push(db, bufs[3].p, bufs[3].n, pc_on_frame, &sb, NULL);
        printf("binary client: %zu frames; direct text: %zu frames\n", sb.n, st.n);
        CHECK(sb.n > (vg ? 20u : 200u));
        size_t start = 0;
        while (start < st.n && sb.n &&
               memcmp(st.f[start].values, sb.f[0].values, (size_t)sb.f[0].nvalues * 4) != 0)
            start++;
        CHECK_MSG(start < st.n, "binary client's first frame is not in play's stream");
        int mismatched = 0, badindex = 0;
        for (size_t k = 0; k < sb.n && start + k < st.n; k++) {
            if (sb.f[k].format != PNB_AXIS_BINARY || sb.f[k].nvalues != st.f[start + k].nvalues ||
                memcmp(sb.f[k].values, st.f[start + k].values, (size_t)sb.f[k].nvalues * 4) != 0)
                mismatched++;
            if (k > 0 && sb.f[k].frame_index != sb.f[k - 1].frame_index + 1) badindex++;
        }
        CHECK_INT(mismatched, 0);
        CHECK_INT(badindex, 0);
        pc_stream_free(&st);
        pc_stream_free(&sb);
        pnb_axis_decoder_destroy(dt);
        pnb_axis_decoder_destroy(db);
    }

    /* 2. Upstream restart: kill play, start it again on the same port; the
     * clients stay connected and frames flow again within a second. */
    close(direct);
    pc_stop(&play, SIGKILL, 2000);
    pc_sleep_ms(300);
    char portstr[16];
    snprintf(portstr, sizeof portstr, "%d", up_port);
    const char *pargs2[] = {"play", take, "--port", portstr, "--loop", NULL};
    CHECK(pc_spawn(&play, "bridge-play2", pargs2, 1) == 0);
    uint64_t restarted = pc_now_ns();
    for (int i = 1; i <= 3; i++) bufs[i].n = 0;
    uint64_t first_again = 0;
    while (pc_now_ns() - restarted < (vg ? 20000000000ull : 3000000000ull) && !first_again) {
        pump(fds + 1, bufs + 1, 3, 20);
        if (bufs[1].n > 0 && bufs[3].n > 0) first_again = pc_now_ns();
    }
    double gap_s = first_again ? (double)(first_again - restarted) * 1e-9 : -1;
    printf("upstream restart: frames again after %.3f s\n", gap_s);
    CHECK_MSG(first_again && gap_s < (vg ? 20.0 : 1.0), "no frames within %s of the restart (%.3f s)",
              vg ? "20 s" : "1 s", gap_s);
    if (vg) goto churn;

    /* 3. A client that never reads (tiny receive buffer) is closed at the
     * limit; a reading client meanwhile gets every frame promptly.  The
     * peer, in the same run: the same reader with no stalled client.
     * Judged: every frame arrives, none skipped, and p50 under 0.5 ms and
     * p90 under 1 ms beside the stalled client; a bridge that the stalled
     * client held up would delay every frame.  The p99 is printed but not
     * judged: on this VM the reader alone, with no stalled client, measured
     * p99 from 0.4 to 3.1 ms in six 8 s windows, a wake-up latency of the
     * machine that a window catches or not (issue 4's closing note has the
     * floor it sets). */
    stall_lat base, sl;
    int lazy = -1;
    measure_reader(tport, up_port, NULL, &base);
    measure_reader(tport, up_port, &lazy, &sl);
    const stall_lat *ms[2] = {&base, &sl};
    for (int k = 0; k < 2; k++) {
        printf("reading client %s: %d frames, %d skipped, added latency p50 %.3f ms, p90 "
               "%.3f ms, p99 %.3f ms, max %.3f ms\n", k ? "next to a stalled one" : "alone (peer)",
               ms[k]->nl, ms[k]->skipped, ms[k]->p50, ms[k]->p90, ms[k]->p99, ms[k]->max);
        CHECK(ms[k]->nl > 500);
        CHECK_INT(ms[k]->skipped, 0);
    }
    if (sl.nl > 0) {
        /* Timing is only judged on a machine that is not overloaded: with
         * more runnable processes than cores, the test's own reads wait for
         * a core and the figure measures the queue. */
        double load = load_average();
        long cores = sysconf(_SC_NPROCESSORS_ONLN);
        if ((sl.p50 >= 0.5 || sl.p90 >= 1.0) && load > 1.5 * (double)cores) {
            printf("latency not judged: load average %.2f on %ld cores\n", load, cores);
        } else {
            CHECK_MSG(sl.p50 < 0.5, "added latency p50 %.3f ms (limit 0.5 ms)", sl.p50);
            CHECK_MSG(sl.p90 < 1.0, "added latency p90 %.3f ms (limit 1 ms)", sl.p90);
        }
    }
    /* By now (8 s) the lazy client's write has been stuck past 5 s. */
    {
        char ebuf[16384];
        pc_read_stderr(&run, ebuf, sizeof ebuf);
        CHECK_MSG(strstr(ebuf, "(timeout)") || strstr(ebuf, "(backlog)"),
                  "the client that never reads was not closed at a limit");
    }
    close(lazy);

    /* 4. Churn: 200 clients connect and disconnect at random; no crash, no
     * descriptor leak, memory flat. */
churn:
    pc_sleep_ms(vg ? 2000 : 300);
    int fd_before = fd_count(run.pid);
    long rss_before = pc_rss_kb(run.pid);
    int live[200];
    for (int i = 0; i < 200; i++) live[i] = -1;
    /* 20 s, as the issue asks (3 s under valgrind). */
    uint64_t churn_end = pc_now_ns() + (vg ? 3000000000ull : 20000000000ull);
    long connects = 0;
    while (pc_now_ns() < churn_end) {
        int i = (int)rnd(200);
        if (live[i] < 0) {
            live[i] = pc_connect(rnd(2) ? tport : bport, 0);
            connects++;
        } else {
            if (rnd(4) == 0) { /* read a little first, sometimes */
                uint8_t b[4096];
                (void)recv(live[i], b, sizeof b, MSG_DONTWAIT);
            }
            close(live[i]);
            live[i] = -1;
        }
        if (rnd(50) == 0) pc_sleep_ms(1);
    }
    for (int i = 0; i < 200; i++)
        if (live[i] >= 0) close(live[i]);
    /* The bridge closes its side as it reads each EOF: give it a moment. */
    int fd_after = fd_count(run.pid);
    for (int i = 0; i < (vg ? 400 : 40) && fd_after > fd_before; i++) {
        pc_sleep_ms(50);
        fd_after = fd_count(run.pid);
    }
    long rss_after = pc_rss_kb(run.pid);
    printf("churn: %ld connects; bridge fds %d -> %d, RSS %ld -> %ld kB\n", connects, fd_before,
           fd_after, rss_before, rss_after);
    CHECK(connects > (vg ? 50 : 1000));
    CHECK_MSG(fd_after <= fd_before, "bridge fds %d before churn, %d after", fd_before, fd_after);
#if defined(__SANITIZE_ADDRESS__)
    /* AddressSanitizer keeps freed memory in quarantine: RSS says nothing. */
    printf("RSS not judged under AddressSanitizer\n");
#else
    if (vg) printf("RSS not judged under valgrind\n");
    else CHECK_MSG(rss_after - rss_before < 4096, "RSS grew by %ld kB", rss_after - rss_before);
#endif

    /* 5. Graceful stop. */
    for (int i = 1; i <= 3; i++) close(fds[i]);
    int code = pc_stop(&run, SIGTERM, vg ? 60000 : 5000);
    CHECK_INT(code, 0);
    if (vg && code != 0) {
        char path[1400], report[16384];
        snprintf(path, sizeof path, "%s/bridge-run-vg.valgrind", pc_tmpdir());
        FILE *f = fopen(path, "r");
        size_t n = f ? fread(report, 1, sizeof report - 1, f) : 0;
        if (f) fclose(f);
        report[n] = 0;
        fprintf(stderr, "valgrind report (%s):\n%s\n", path, report);
    }
    pc_stop(&play, SIGTERM, 5000);
    for (int i = 0; i < 4; i++) free(bufs[i].p);
    return check_summary("test_bridge");
}
