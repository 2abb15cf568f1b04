/* A recording started over the control channel while upstream's frames
 * arrive bunched, as a loaded machine reads them: a fake upstream sends
 * 120 fps (binary, FrameIndex counting) in threes, one write every 25 ms,
 * so the bridge reads each three at one instant (the median interval is
 * 0).  Then, with text frames (no FrameIndex), in pairs every 16.7 ms after
 * a lone frame, whose median interval is 16.7 ms (it read as 60 fps).
 * Each time `record start` must be accepted (it was refused with "cannot
 * measure the stream's rate") and the take written at 120 fps: its Frame
 * Time 0.00833333, its sidecar's rate_measured within 2 % of 120. */
#include <cjson/cJSON.h>
#include <netinet/tcp.h>
#include <signal.h>
#include <stdio.h>
#include <string.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <unistd.h>

#include "tests/support/bridge_client.h"
#include "tests/support/check.h"
#include "tests/support/play_client.h"
#include "tests/support/splice_fixture.h"
#include "tests/support/util.h"

#define RATE 120.0
#define SEND_S 5.0

static pnb_skeleton g_skel;

/* Frame k as text ("0 Bunched v0 ... ||"), values from sf_frame. */
static long encode_text(int k, uint8_t *buf, size_t cap)
{
    float v[PNB_AXIS_MAX_VALUES];
    sf_frame(&g_skel, k, RATE, 0, v);
    pnb_axis_frame f;
    memset(&f, 0, sizeof f);
    snprintf(f.avatar_name, sizeof f.avatar_name, "Bunched");
    f.nvalues = g_skel.nchannels;
    f.values = v;
    pnb_axis_encoder e;
    pnb_axis_encoder_init(&e, PNB_AXIS_TEXT);
    e.decimals = 4;
    return pnb_axis_encode(&e, &f, buf, cap);
}

/* The upstream, in a child: accepts, then sends SEND_S seconds of 120 fps,
 * each bunch in one write when its last frame is due.  text 0: binary in
 * threes; text 1: text, a lone frame, then pairs. */
static int upstream(int lfd, int text)
{
    int fd = accept(lfd, NULL, NULL), one = 1;
    if (fd < 0) return 2;
    setsockopt(fd, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one);
    uint64_t t0 = pc_now_ns(), period = (uint64_t)(1e9 / RATE);
    int total = (int)(SEND_S * RATE);
    static uint8_t buf[65536];
    for (int k = 0; k < total;) {
        int bunch = text ? (k == 0 ? 1 : 2) : 3;
        uint64_t due = t0 + (uint64_t)(k + bunch - 1) * period;
        while (pc_now_ns() < due) pc_sleep_ms(1);
        size_t n = 0;
        for (int j = 0; j < bunch; j++, k++) {
            long m = text ? encode_text(k, buf + n, sizeof buf - n)
                          : sf_encode_binary(&g_skel, "Bunched", k, 0, (uint32_t)k, buf + n,
                                             sizeof buf - n);
            if (m <= 0) return 3;
            n += (size_t)m;
        }
        if (send(fd, buf, n, MSG_NOSIGNAL) != (ssize_t)n) return 4;
    }
    close(fd);
    return 0;
}

static void one_take(const char *recdir, int text)
{
    const char *what = text ? "text in pairs" : "binary in threes";
    char side[1200], bvh[1200];
    snprintf(side, sizeof side, "%s/%s.json", recdir, text ? "pairs" : "threes");
    snprintf(bvh, sizeof bvh, "%s/%s.bvh", recdir, text ? "pairs" : "threes");
    unlink(side); /* a take of an earlier run must not pass for this one */
    unlink(bvh);
    int lfd = -1;
    int up = pc_free_port(&lfd);
    CHECK_MSG(up > 0 && listen(lfd, 4) == 0, "%s: no upstream port", what);
    if (up <= 0) return;
    char upa[64], ctl[64], lst[64];
    snprintf(upa, sizeof upa, "127.0.0.1:%d", up);
    int cport = pc_free_port(NULL);
    snprintf(ctl, sizeof ctl, "127.0.0.1:%d", cport);
    snprintf(lst, sizeof lst, "binary:127.0.0.1:%d", pc_free_port(NULL));
    pc_release_ports();
    pid_t child = fork();
    if (child == 0) _exit(upstream(lfd, text));
    close(lfd);
    const char *args[] = {"run", "--upstream", upa, "--listen", lst, "--control", ctl,
                          "--http", "off", "--model", "none", "--record-dir", recdir, NULL};
    pc_proc run;
    pc_spawn(&run, text ? "bunched_text" : "bunched_bin", args, 0);
    int ok = bc_wait_run(&run) > 0;
    CHECK_MSG(ok, "%s: the bridge did not start", what);
    char reply[4096], req[256];
    if (ok) {
        pc_sleep_ms(1500);
        snprintf(req, sizeof req, "{\"cmd\":\"record\",\"action\":\"start\",\"path\":\"%s.bvh\"}",
                 text ? "pairs" : "threes");
        CHECK_INT(bc_control(cport, req, reply, sizeof reply), 0);
        printf("%s: record start: %s", what, reply);
        CHECK_MSG(strstr(reply, "\"ok\":true") != NULL, "%s: record start: %s", what, reply);
        pc_sleep_ms(1500);
        CHECK_INT(bc_control(cport, "{\"cmd\":\"record\",\"action\":\"stop\"}", reply,
                             sizeof reply), 0);
    }
    int status = 0;
    waitpid(child, &status, 0);
    CHECK_MSG(WIFEXITED(status) && WEXITSTATUS(status) == 0, "%s: the upstream failed", what);
    pc_stop(&run, SIGTERM, 5000);
    if (!ok) return;

    char *b = tu_slurp(bvh, NULL);
    CHECK_MSG(b && strstr(b, "\nFrame Time: 0.00833333") != NULL, "%s: Frame Time: %.40s", what,
              b && strstr(b, "Frame Time") ? strstr(b, "Frame Time") : "(none)");
    free(b);
    cJSON *j = tu_read_json(side);
    double m = cJSON_GetNumberValue(cJSON_GetObjectItem(j, "rate_measured"));
    printf("%s: rate_measured %.3f\n", what, m);
    CHECK_MSG(m > RATE * 0.98 && m < RATE * 1.02, "%s: rate_measured %g", what, m);
    cJSON_Delete(j);
}

int main(void)
{
    pnb_err err = {0};
    pnb_jointmap map;
    CHECK_MSG(sf_pn_map(&g_skel, &map, &err) == 0, "pn map: %s", err.msg);
    char recdir[1200];
    snprintf(recdir, sizeof recdir, "%s/record_bunched", pc_tmpdir());
    mkdir(recdir, 0755);
    one_take(recdir, 0);
    one_take(recdir, 1);
    return check_summary("test_record_bunched");
}
