/* Opening a recording on a slow disk never holds the stream.  `pnbridge
 * play` (binary, 120 fps) feeds `pnbridge run --model none`, whose recorder
 * takes 600 ms to open a file (PNB_REC_TEST_OPEN_DELAY_MS); a client on the
 * bridge reads every frame all along.  Over the control channel:
 *  - `record start` and `status` in one write: the start's reply comes
 *    after the open (600 ms or more) and first, the status right behind it;
 *    meanwhile the client's frames keep coming (no gap of 250 ms, where
 *    an open on the loop left one of 600), and `status` on another
 *    connection is answered at once;
 *  - a second start while the first opens is refused at once;
 *  - `record stop`, then a start of the same path without force: refused
 *    after the open ("exists"), the error in its reply. */
#include <poll.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

#include "tests/support/bridge_client.h"
#include "tests/support/check.h"
#include "tests/support/play_client.h"
#include "tests/support/splice_fixture.h"

#define RATE 120.0
#define OPEN_MS 600

/* Reads what fd has into buf (NUL-terminated, at most cap - 1 in all). */
static void take(int fd, char *buf, size_t cap, size_t *have)
{
    struct pollfd p = {fd, POLLIN, 0};
    while (*have + 1 < cap && poll(&p, 1, 0) > 0) {
        ssize_t n = read(fd, buf + *have, cap - 1 - *have);
        if (n <= 0) break;
        *have += (size_t)n;
    }
    buf[*have] = 0;
}

static int lines_in(const char *s)
{
    int n = 0;
    for (; *s; s++) n += *s == '\n';
    return n;
}

/* The longest time without a frame of the bridge client's in [a, b),
 * from a on, ms. */
static double worst_gap_ms(const pc_stream *s, uint64_t a, uint64_t b)
{
    uint64_t prev = a, worst = 0;
    for (size_t i = 0; i < s->n; i++) {
        uint64_t t = s->f[i].t_ns;
        if (t < a || t >= b) continue;
        if (t - prev > worst) worst = t - prev;
        prev = t;
    }
    return (double)worst * 1e-6;
}

/* Sends req on fd and pumps the rig until want lines came back (or 5 s);
 * the reply into buf, the time it took into *ms. */
static void ask(splice_rig *r, int fd, const char *req, int want, char *buf, size_t cap,
                double *ms)
{
    size_t have = 0;
    uint64_t t0 = pc_now_ns();
    CHECK(write(fd, req, strlen(req)) == (ssize_t)strlen(req));
    while (lines_in(buf) < want && pc_now_ns() - t0 < 5000000000ull) {
        splice_rig_pump(r, 5);
        take(fd, buf, cap, &have);
    }
    *ms = (double)(pc_now_ns() - t0) * 1e-6;
}

int main(void)
{
    char dir[1024], recdir[1200];
    pc_proc play;
    if (splice_rig_play(&play, "record_slowopen", dir, sizeof dir, 7200, RATE) != 0)
        return check_summary("record_slowopen");
    snprintf(recdir, sizeof recdir, "%s/rec", dir);
    mkdir(recdir, 0755);
    char old[1300];
    snprintf(old, sizeof old, "%s/slow.bvh", recdir);
    unlink(old);
    snprintf(old, sizeof old, "%s/slow.json", recdir);
    unlink(old);
    char ms_text[16];
    snprintf(ms_text, sizeof ms_text, "%d", OPEN_MS);
    setenv("PNB_REC_TEST_OPEN_DELAY_MS", ms_text, 1);
    const char *extra[] = {"--record-dir", recdir, NULL};
    splice_rig r;
    int up = splice_rig_start(&r, play.port, "none", dir, extra);
    unsetenv("PNB_REC_TEST_OPEN_DELAY_MS");
    CHECK_MSG(up == 0, "the bridge did not start");
    if (up != 0) {
        pc_stop(&play, SIGTERM, 3000);
        return check_summary("record_slowopen");
    }
    splice_rig_pump(&r, 1500);

    int fd = pc_connect(r.cport, 0), other = pc_connect(r.cport, 0);
    CHECK(fd >= 0 && other >= 0);
    static char buf[65536], buf2[65536];
    double ms = 0, other_ms = 0;
    uint64_t a = pc_now_ns();
    size_t have = 0;
    uint64_t t0 = pc_now_ns();
    const char *req = "{\"cmd\":\"record\",\"action\":\"start\",\"path\":\"slow.bvh\",\"id\":1}\n"
                      "{\"cmd\":\"status\",\"id\":2}\n";
    CHECK(write(fd, req, strlen(req)) == (ssize_t)strlen(req));
    /* While the file opens: the other connection is answered, and a second
     * start is refused. */
    splice_rig_pump(&r, 100);
    ask(&r, other, "{\"cmd\":\"status\"}\n", 1, buf2, sizeof buf2, &other_ms);
    printf("status on another connection during the open: %.1f ms\n", other_ms);
    CHECK_MSG(other_ms < 300 && strstr(buf2, "\"ok\":true"), "status during the open: %.1f ms %.80s",
              other_ms, buf2);
    buf2[0] = 0;
    ask(&r, other, "{\"cmd\":\"record\",\"action\":\"start\",\"path\":\"two.bvh\"}\n", 1, buf2,
        sizeof buf2, &other_ms);
    printf("second start during the open: %.1f ms: %s", other_ms, buf2);
    CHECK_MSG(strstr(buf2, "being opened") != NULL, "second start: %s", buf2);
    while (lines_in(buf) < 2 && pc_now_ns() - t0 < 5000000000ull) {
        splice_rig_pump(&r, 5);
        take(fd, buf, sizeof buf, &have);
    }
    ms = (double)(pc_now_ns() - t0) * 1e-6;
    uint64_t b = pc_now_ns();
    printf("record start + status: %.1f ms:\n%.200s\n", ms, buf);
    const char *start = strstr(buf, "\"id\":1"), *status = strstr(buf, "\"id\":2");
    CHECK_MSG(start && status && start < status, "replies out of order: %.200s", buf);
    CHECK_MSG(strncmp(buf, "{\"ok\":true", 10) == 0, "record start: %.200s", buf);
    CHECK_MSG(ms >= OPEN_MS, "the reply came in %.1f ms, before the open", ms);
    double gap = worst_gap_ms(&r.sb, a, b);
    printf("worst gap between the client's frames during the open: %.1f ms\n", gap);
    CHECK_MSG(gap < 250, "the client waited %.1f ms for a frame during the open", gap);

    splice_rig_pump(&r, 500);
    buf[0] = 0;
    ask(&r, fd, "{\"cmd\":\"record\",\"action\":\"stop\"}\n", 1, buf, sizeof buf, &ms);
    CHECK_MSG(strstr(buf, "\"ok\":true") != NULL, "record stop: %s", buf);
    buf[0] = 0;
    ask(&r, fd, "{\"cmd\":\"record\",\"action\":\"start\",\"path\":\"slow.bvh\"}\n", 1, buf,
        sizeof buf, &ms);
    printf("start of an existing path: %.1f ms: %s", ms, buf);
    CHECK_MSG(strstr(buf, "exists") != NULL && ms >= OPEN_MS, "start of an existing path: %s",
              buf);
    close(fd);
    close(other);
    splice_rig_stop(&r);
    pc_stop(&play, SIGTERM, 5000);
    splice_rig_free(&r);
    return check_summary("record_slowopen");
}
