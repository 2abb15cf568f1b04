/* FrameIndex through the bridge is a relay's.  A binary upstream of the
 * test's own sends 296 frames at 120 fps whose FrameIndex runs 2100..2155,
 * loops to 0 (as the SFML stand-in does at 2155), runs on to 119, stops for
 * 400 ms and runs on 120..239.  A binary client of `pnbridge run`:
 *  - with --model none, gets every frame exactly as sent: the 64-byte
 *    header and every value's bits, the jump 2155 -> 0 included;
 *  - splicing, gets every frame upstream sent before the silence exactly as
 *    sent (the jump too); during the silence the held pose, numbered on
 *    from the last live index by one; after it, the blend back numbered on
 *    the same way, then upstream's own frames again, exactly as sent, and
 *    once upstream has ended the held pose, numbered on again. */
#include <netinet/in.h>
#include <poll.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <sys/wait.h>
#include <time.h>
#include <unistd.h>

#include "src/axis/axis.h"
#include "tests/support/bridge_client.h"
#include "tests/support/check.h"
#include "tests/support/play_client.h"
#include "tests/support/splice_fixture.h"

#define RATE 120.0
#define NFRAMES 296
#define PAUSE_AFTER 176     /* frames sent before the silence */
#define PAUSE_MS 400
#define NV 180

static pnb_skeleton g_skel;

/* The FrameIndex upstream gives its k-th frame. */
static uint32_t index_of(int k) { return k < 56 ? (uint32_t)(2100 + k) : (uint32_t)(k - 56); }

/* The k-th frame's bytes as upstream writes them, into buf; its length. */
static long encode_sent(int k, uint8_t *buf, size_t cap)
{
    return sf_encode_binary(&g_skel, "Looper", k, 0, index_of(k), buf, cap);
}

static void sleep_until(uint64_t t)
{
    struct timespec ts = {(time_t)(t / 1000000000u), (long)(t % 1000000000u)};
    while (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &ts, NULL) != 0) {}
}

/* The upstream, in a child: accepts the bridge, waits for a byte on go,
 * then sends the frames on the clock and closes. */
static int upstream(int lfd, int go)
{
    int fd = accept(lfd, NULL, NULL);
    char c;
    if (fd < 0 || read(go, &c, 1) != 1) return 2;
    uint64_t t = pc_now_ns(), period = (uint64_t)(1e9 / RATE);
    for (int k = 0; k < NFRAMES; k++) {
        if (k == PAUSE_AFTER) t += (uint64_t)PAUSE_MS * 1000000u;
        sleep_until(t);
        t += period;
        uint8_t buf[4096];
        long n = encode_sent(k, buf, sizeof buf);
        if (n <= 0 || send(fd, buf, (size_t)n, MSG_NOSIGNAL) != n) return 1;
    }
    pc_sleep_ms(300);
    close(fd);
    return 0;
}

/* 1 when received frame f is upstream's k-th, byte for byte. */
static int is_sent(const pc_frame *f, int k)
{
    uint8_t buf[4096];
    long n = encode_sent(k, buf, sizeof buf);
    return n == PNB_AXIS_HEADER_SIZE + NV * 4 && f->nvalues == NV &&
           memcmp(f->header, buf, PNB_AXIS_HEADER_SIZE) == 0 &&
           memcmp(f->values, buf + PNB_AXIS_HEADER_SIZE, NV * 4) == 0;
}

/* Runs the upstream and a bridge with model, reads its binary client. */
static int run_once(const char *model, const char *library, pc_stream *s)
{
    int lfd = -1, go[2];
    int port = pc_free_port(&lfd);
    if (port < 0 || listen(lfd, 4) != 0 || pipe(go) != 0) return -1;
    pid_t pid = fork();
    if (pid == 0) {
        close(go[1]);
        _exit(upstream(lfd, go[0]));
    }
    close(go[0]);
    close(lfd);
    char up[64], lst[64];
    snprintf(up, sizeof up, "127.0.0.1:%d", port);
    snprintf(lst, sizeof lst, "binary:127.0.0.1:%d", pc_free_port(NULL));
    const char *args[] = {"run", "--upstream", up, "--listen", lst, "--control", "off",
                          "--http", "off", "--model", model, "--library", library, NULL};
    pc_release_ports();
    pc_proc run;
    pc_spawn(&run, "relay_run", args, 0);
    int bport = bc_wait_run(&run);
    int fd = bport > 0 ? pc_connect(bport, 0) : -1;
    pnb_err err = {0};
    pnb_axis_decoder *d = pnb_axis_decoder_create(NULL, &err);
    pc_sleep_ms(200);
    if (write(go[1], "g", 1) != 1) fd = -1;
    close(go[1]);
    uint64_t end = pc_now_ns() + 8000000000ull;
    int status = -1, done = 0;
    while (fd >= 0 && d && pc_now_ns() < end && !done) {
        pc_pump(1, &fd, &d, &s, 50);
        done = waitpid(pid, &status, WNOHANG) == pid;
    }
    if (!done) {
        kill(pid, SIGKILL);
        waitpid(pid, &status, 0);
    }
    pc_pump(1, &fd, &d, &s, 100);
    if (fd >= 0) close(fd);
    pnb_axis_decoder_destroy(d);
    pc_stop(&run, SIGTERM, 5000);
    return fd >= 0 && WIFEXITED(status) && WEXITSTATUS(status) == 0 ? 0 : -1;
}

/* Passthrough: the whole take, as sent. */
static void check_none(const char *library)
{
    pc_stream s = {0};
    CHECK_INT(run_once("none", library, &s), 0);
    int exact = 0, k = 0;
    for (size_t i = 0; i < s.n; i++) {
        while (k < NFRAMES && !is_sent(&s.f[i], k)) k++;
        if (k == NFRAMES) break;
        exact++;
        k++;
    }
    printf("model none: %zu frames, %d exactly as sent, in order\n", s.n, exact);
    CHECK_INT((int)s.n, NFRAMES);
    CHECK_INT(exact, NFRAMES);
    pc_stream_free(&s);
}

/* Splicing: upstream's frames as sent, the made ones numbered on. */
static void check_splice(const char *model, const char *library)
{
    pc_stream s = {0};
    CHECK_INT(run_once(model, library, &s), 0);
    int before = 0, after = 0, made = 0, made_ok = 1, k = 0, back = -1;
    size_t i = 0;
    /* Up to the silence, upstream's frames only. */
    for (; i < s.n && k < PAUSE_AFTER && is_sent(&s.f[i], k); i++, k++) before++;
    /* Then the made frames (the held pose, the blend back), each numbered
     * one on from the frame before it, until upstream's own again. */
    for (; i < s.n; i++) {
        int j = PAUSE_AFTER;
        while (j < NFRAMES && !is_sent(&s.f[i], j)) j++;
        if (j < NFRAMES) {
            back = j;
            break;
        }
        made++;
        made_ok &= i > 0 && s.f[i].frame_index == s.f[i - 1].frame_index + 1;
    }
    /* Then upstream's own, in order, to the end. */
    for (k = back; back >= 0 && i < s.n && k < NFRAMES && is_sent(&s.f[i], k); i++, k++) after++;
    /* Then the last pose held once upstream has ended, numbered on. */
    int tail = 0;
    for (; i < s.n && after > 0 && s.f[i].frame_index == s.f[i - 1].frame_index + 1; i++) tail++;
    printf("splicing: %zu frames: %d as sent before the silence, %d made (numbered on: %s), "
           "%d as sent from upstream's frame %d to the end, %d held after it, numbered on\n",
           s.n, before, made, made_ok ? "yes" : "no", after, back, tail);
    CHECK_INT(before, PAUSE_AFTER);
    /* 400 ms silent: about 42 held frames after the 50 ms wait, and the
     * blend back. */
    CHECK(made >= 30);
    CHECK(made_ok);
    CHECK(back > PAUSE_AFTER);
    CHECK_INT(back + after, NFRAMES);
    CHECK_INT((int)i, (int)s.n);
    pc_stream_free(&s);
}

int main(void)
{
    char model[1024], dir[1024];
    pnb_err err = {0};
    if (sf_model_path(model, sizeof model) != 0) return CHECK_SKIP;
    CHECK_MSG(pnb_skeleton_builtin(&g_skel, PNB_SKEL_PN, PNB_LAYOUT_NODISP, &err) == 0, "%s",
              err.msg);
    CHECK_INT(sf_library_dir("relay_index", dir, sizeof dir), 0);
    check_none(dir);
    check_splice(model, dir);
    return check_summary("relay_index");
}
