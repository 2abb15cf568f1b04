/* A busy loop is not a silent upstream.  `pnbridge play` (binary, 120 fps)
 * feeds a splicing `pnbridge run`; a client on the bridge and one straight
 * on play compare every frame, by FrameIndex, against the take:
 *  - the bridge itself is stopped (SIGSTOP) for 300 ms, twice: its timer
 *    wakes first on SIGCONT, with 36 frames waiting in its socket;
 *  - 4,000 `status` lines in one go on the control channel, replies read;
 *  - 63 keep-alive HTTP connections, each asking /status again as soon as
 *    its answer is in (answered 10 times a second each, then 429).
 * Through each, every frame the bridge sends is the take's own, bit for
 * bit (none held, none blended), and FrameIndex runs on by one (none lost,
 * none repeated): the frames are late, never replaced.  That a real
 * upstream silence is still held is test_splice_stall's. */
#include <errno.h>
#include <fcntl.h>
#include <poll.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/wait.h>
#include <unistd.h>

#include "tests/support/bridge_client.h"
#include "tests/support/check.h"
#include "tests/support/play_client.h"
#include "tests/support/splice_fixture.h"

#define RATE 120.0
#define FLOOD_LINES 4000
#define HTTP_CONNS 63
#define HTTP_SECONDS 2.5

typedef struct verdict {
    size_t frames, invented, altered, lost, repeated;
} verdict;

/* Every bridge frame that arrived in [a, b) against the direct stream's
 * frame of the same FrameIndex. */
static verdict judge(const pc_stream *sb, const pc_stream *sd, uint64_t a, uint64_t b)
{
    verdict v = {0};
    size_t j = 0;
    int have_prev = 0;
    uint32_t prev = 0;
    for (size_t i = 0; i < sb->n; i++) {
        const pc_frame *f = &sb->f[i];
        if (f->t_ns < a || f->t_ns >= b) continue;
        v.frames++;
        if (have_prev && f->frame_index != prev + 1) {
            if (f->frame_index <= prev) v.repeated++;
            else v.lost += f->frame_index - prev - 1;
        }
        have_prev = 1;
        prev = f->frame_index;
        /* The direct stream's indices rise: search on from the last match,
         * and from the start when it is behind. */
        size_t k = j < sd->n && sd->f[j].frame_index <= f->frame_index ? j : 0;
        while (k < sd->n && sd->f[k].frame_index != f->frame_index) k++;
        if (k == sd->n) {
            v.invented++;
            continue;
        }
        j = k;
        const pc_frame *d = &sd->f[k];
        if (d->nvalues != f->nvalues ||
            memcmp(d->values, f->values, (size_t)f->nvalues * sizeof *f->values) != 0)
            v.altered++;
    }
    return v;
}

static void report(const char *what, verdict v, size_t want)
{
    printf("%s: %zu frames (want about %zu), %zu invented, %zu altered, %zu lost, %zu repeated\n",
           what, v.frames, want, v.invented, v.altered, v.lost, v.repeated);
    CHECK_MSG(v.frames >= want * 8 / 10, "%s: %zu frames", what, v.frames);
    CHECK_INT((int)v.invented, 0);
    CHECK_INT((int)v.altered, 0);
    CHECK_INT((int)v.lost, 0);
    CHECK_INT((int)v.repeated, 0);
}

static int connect_nb(int port)
{
    int fd = pc_connect(port, 0);
    if (fd >= 0) fcntl(fd, F_SETFL, fcntl(fd, F_GETFL) | O_NONBLOCK);
    return fd;
}

/* The control flood, in a child: all lines written as fast as the socket
 * takes them, the replies read and counted.  Exits 0 once every line was
 * answered. */
static int control_flood(int port)
{
    int fd = connect_nb(port);
    if (fd < 0) return 2;
    static const char line[] = "{\"cmd\":\"status\"}\n";
    size_t len = sizeof line - 1, total = len * FLOOD_LINES, sent = 0;
    char *out = malloc(total);
    if (!out) return 2;
    for (int i = 0; i < FLOOD_LINES; i++) memcpy(out + (size_t)i * len, line, len);
    int replies = 0;
    uint64_t end = pc_now_ns() + 30000000000ull;
    char buf[65536];
    while (replies < FLOOD_LINES && pc_now_ns() < end) {
        struct pollfd p = {fd, (short)(POLLIN | (sent < total ? POLLOUT : 0)), 0};
        if (poll(&p, 1, 100) < 0 && errno != EINTR) break;
        if (p.revents & POLLOUT) {
            ssize_t n = write(fd, out + sent, total - sent);
            if (n > 0) sent += (size_t)n;
        }
        if (p.revents & (POLLIN | POLLHUP)) {
            ssize_t n = read(fd, buf, sizeof buf);
            if (n <= 0) break;
            for (ssize_t i = 0; i < n; i++) replies += buf[i] == '\n';
        }
    }
    free(out);
    close(fd);
    fprintf(stderr, "control flood: %d of %d answered\n", replies, FLOOD_LINES);
    return replies == FLOOD_LINES ? 0 : 1;
}

/* One keep-alive HTTP client of the loop: its reply so far. */
typedef struct hclient {
    int fd;
    char buf[1 << 16];
    size_t have;
} hclient;

static int ask_status(hclient *h, int port)
{
    char req[128];
    int n = snprintf(req, sizeof req, "GET /status HTTP/1.1\r\nHost: 127.0.0.1:%d\r\n\r\n", port);
    h->have = 0;
    return write(h->fd, req, (size_t)n) == n ? 0 : -1;
}

/* The first s in p[0..n), or NULL. */
static const char *find(const char *p, size_t n, const char *s)
{
    size_t k = strlen(s);
    for (size_t i = 0; i + k <= n; i++)
        if (memcmp(p + i, s, k) == 0) return p + i;
    return NULL;
}

/* 1 when h holds a whole response (head and Content-Length bytes). */
static int response_done(const hclient *h)
{
    const char *end = find(h->buf, h->have, "\r\n\r\n");
    if (!end) return 0;
    size_t head = (size_t)(end - h->buf) + 4;
    const char *cl = find(h->buf, head, "Content-Length:");
    size_t body = cl ? strtoul(cl + 15, NULL, 10) : 0;
    return h->have >= head + body;
}

/* The HTTP loops, in a child, for HTTP_SECONDS; exits 0 when every
 * connection got answers throughout. */
static int http_loops(int port)
{
    static hclient hc[HTTP_CONNS];
    struct pollfd p[HTTP_CONNS];
    unsigned long answers = 0, failed = 0, limited = 0;
    /* Opened one after another, each once its first answer is in: opened
     * at once, more than NET_HTTP_MAX_PREAUTH of them would wait with no
     * head read, and the newest would close the oldest (net/http.h). */
    for (int i = 0; i < HTTP_CONNS; i++) {
        hclient *h = &hc[i];
        if ((h->fd = connect_nb(port)) < 0 || ask_status(h, port) != 0) return 2;
        uint64_t give_up = pc_now_ns() + 5000000000ull;
        while (!response_done(h)) {
            struct pollfd q = {h->fd, POLLIN, 0};
            if (pc_now_ns() > give_up || (poll(&q, 1, 100) < 0 && errno != EINTR)) return 2;
            if (!(q.revents & (POLLIN | POLLHUP))) continue;
            ssize_t n = read(h->fd, h->buf + h->have, sizeof h->buf - h->have);
            if (n <= 0) return 2;
            h->have += (size_t)n;
            if (h->have == sizeof h->buf) h->have = 0;
        }
        answers++;
        limited += strncmp(h->buf, "HTTP/1.1 429", 12) == 0;
        if (ask_status(h, port) != 0) return 2;
        p[i].fd = h->fd;
        p[i].events = POLLIN;
    }
    uint64_t end = pc_now_ns() + (uint64_t)(HTTP_SECONDS * 1e9);
    while (pc_now_ns() < end) {
        if (poll(p, HTTP_CONNS, 100) < 0 && errno != EINTR) break;
        for (int i = 0; i < HTTP_CONNS; i++) {
            if (!(p[i].revents & (POLLIN | POLLHUP))) continue;
            hclient *h = &hc[i];
            ssize_t n = read(h->fd, h->buf + h->have, sizeof h->buf - h->have);
            if (n <= 0) {
                failed++;
                p[i].fd = -1;
                continue;
            }
            h->have += (size_t)n;
            if (h->have == sizeof h->buf) h->have = 0; /* a body larger than kept: skip it */
            if (response_done(h)) {
                answers++;
                limited += strncmp(h->buf, "HTTP/1.1 429", 12) == 0;
                if (ask_status(h, port) != 0) failed++;
            }
        }
    }
    /* Each connection's full answers: 10 in each second it started. */
    unsigned long full = answers - limited, most = HTTP_CONNS * 10 * (unsigned long)(HTTP_SECONDS + 1);
    fprintf(stderr, "http loops: %lu answers, %lu of them 429, %lu connections lost\n", answers,
            limited, failed);
    return failed == 0 && full >= HTTP_CONNS && full <= most && limited > 0 ? 0 : 1;
}

/* Runs fn(port) in a child while the rig is read; returns its exit code. */
static int while_pumping(splice_rig *r, int (*fn)(int), int port, int min_ms)
{
    pid_t pid = fork();
    if (pid == 0) _exit(fn(port));
    if (pid < 0) return -1;
    uint64_t start = pc_now_ns();
    int status = 0;
    for (;;) {
        splice_rig_pump(r, 50);
        if (pc_now_ns() - start > (uint64_t)min_ms * 1000000ull &&
            waitpid(pid, &status, WNOHANG) == pid)
            break;
        if (pc_now_ns() - start > 40000000000ull) {
            kill(pid, SIGKILL);
            waitpid(pid, &status, 0);
            return -1;
        }
    }
    return WIFEXITED(status) ? WEXITSTATUS(status) : -1;
}

static size_t want_frames(uint64_t a, uint64_t b) { return (size_t)((double)(b - a) * 1e-9 * RATE); }

int main(void)
{
    char model[1024], dir[1024];
    if (sf_model_path(model, sizeof model) != 0) return CHECK_SKIP;
    /* 60 s: the whole test runs inside one pass of the loop, so FrameIndex
     * never jumps back. */
    pc_proc play;
    if (splice_rig_play(&play, "splice_busy", dir, sizeof dir, 7200, RATE) != 0)
        return check_summary("splice_busy");
    int hport = pc_free_port(NULL);
    char http[64];
    snprintf(http, sizeof http, "127.0.0.1:%d", hport);
    /* The HTTP loops come from one address, more of them than the cap per
     * address (http_max_per_ip): lifted, so that all are served. */
    char cfg[1200];
    snprintf(cfg, sizeof cfg, "%s/busy.json", dir);
    FILE *f = fopen(cfg, "w");
    CHECK_MSG(f != NULL, "cannot write %s", cfg);
    if (f) {
        fputs("{\"http_max_per_ip\": 0}\n", f);
        fclose(f);
    }
    const char *extra[] = {"--http", http, "--config", cfg, NULL};
    splice_rig r;
    int up = splice_rig_start(&r, play.port, model, dir, extra);
    CHECK_MSG(up == 0, "the bridge did not start");
    if (up != 0) {
        pc_stop(&play, SIGTERM, 3000);
        return check_summary("splice_busy");
    }
    splice_rig_pump(&r, 1500);

    /* The loop stopped from outside: the timer runs first when it is back. */
    uint64_t a1 = pc_now_ns();
    for (int k = 0; k < 2; k++) {
        kill(r.run.pid, SIGSTOP);
        splice_rig_pump(&r, 300);
        kill(r.run.pid, SIGCONT);
        splice_rig_pump(&r, 700);
    }
    uint64_t b1 = pc_now_ns();

    uint64_t a2 = pc_now_ns();
    CHECK_INT(while_pumping(&r, control_flood, r.cport, 500), 0);
    splice_rig_pump(&r, 500);
    uint64_t b2 = pc_now_ns();

    uint64_t a3 = pc_now_ns();
    CHECK_INT(while_pumping(&r, http_loops, hport, 500), 0);
    splice_rig_pump(&r, 500);
    uint64_t b3 = pc_now_ns();

    char rep[16384];
    CHECK_INT(bc_control(r.cport, "{\"cmd\":\"status\"}", rep, sizeof rep), 0);
    const char *lp = strstr(rep, "\"loop\"");
    printf("status: %.120s\n", lp ? lp : "(no loop object)");
    splice_rig_stop(&r);
    pc_stop(&play, SIGTERM, 5000);

    printf("bridge %zu frames, direct %zu\n", r.sb.n, r.sd.n);
    report("bridge stopped twice", judge(&r.sb, &r.sd, a1, b1), want_frames(a1, b1));
    report("control flood", judge(&r.sb, &r.sd, a2, b2), want_frames(a2, b2));
    report("HTTP /status loops", judge(&r.sb, &r.sd, a3, b3), want_frames(a3, b3));
    splice_rig_free(&r);
    return check_summary("splice_busy");
}
