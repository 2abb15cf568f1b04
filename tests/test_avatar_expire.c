/* Ghost avatars expire.  A binary upstream of the test's own sends a
 * performer, Alpha, at 120 fps; 0.3 s in, one frame each of seven new
 * names (the eight-slot table is then full); from 6.5 s a second
 * performer, Beta.  Through a splicing `pnbridge run` with the defaults
 * (hold 1000 ms, expiry 5000 ms):
 *  - the ghosts are held (their last pose re-sent), then lost (nothing
 *    sent), then expired: gone from /status, counted in avatars_expired;
 *  - the client's rate is Alpha's 120 a second once they are lost, and
 *    Alpha's and Beta's 240 once Beta streams;
 *  - Beta, who would have found the table full, can be cued and recorded.
 * A second, passthrough run with avatar_new_per_s 3 in its configuration
 * takes Alpha and two ghosts and drops the other five ghosts' frames. */
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <sys/wait.h>
#include <time.h>
#include <unistd.h>

#include <cjson/cJSON.h>

#include "src/axis/axis.h"
#include "tests/support/bridge_client.h"
#include "tests/support/check.h"
#include "tests/support/play_client.h"
#include "tests/support/splice_fixture.h"

#define RATE 120.0
#define NV 180
#define GHOSTS 7
#define GHOST_TICK 36       /* 0.3 s */
#define BETA_TICK 780       /* 6.5 s */
#define END_TICK 1080       /* 9 s */

static pnb_skeleton g_skel;

static int send_frame(int fd, const char *name, int k, int style)
{
    uint8_t buf[4096];
    long n = sf_encode_binary(&g_skel, name, k, style, (uint32_t)k, buf, sizeof buf);
    return n > 0 && send(fd, buf, (size_t)n, MSG_NOSIGNAL) == n ? 0 : -1;
}

/* The upstream, in a child: accepts, waits for a byte on go, then sends
 * the script on a 120 fps clock until tick end. */
static int upstream(int lfd, int go, int end)
{
    int fd = accept(lfd, NULL, NULL), one = 1;
    char c;
    if (fd < 0 || read(go, &c, 1) != 1) return 2;
    /* Each frame leaves when written, as Axis's do: Nagle would bunch the
     * second performer's frames, and the recorder could not measure its
     * rate from their arrival times. */
    setsockopt(fd, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one);
    uint64_t t = pc_now_ns(), period = (uint64_t)(1e9 / RATE);
    for (int k = 0; k < end; k++) {
        struct timespec ts = {(time_t)(t / 1000000000u), (long)(t % 1000000000u)};
        while (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &ts, NULL) != 0) {}
        t += period;
        if (send_frame(fd, "Alpha", k, 0) != 0) return 1;
        for (int g = 0; k == GHOST_TICK && g < GHOSTS; g++) {
            char name[16];
            snprintf(name, sizeof name, "Ghost%d", g + 1);
            if (send_frame(fd, name, k, 2) != 0) return 1;
        }
        if (k >= BETA_TICK && send_frame(fd, "Beta", k, 1) != 0) return 1;
    }
    close(fd);
    return 0;
}

typedef struct rig {
    pid_t up;
    int go;
    pc_proc run;
    int cport, fd;
    pnb_axis_decoder *d;
    pc_stream s;
    uint64_t t0;
} rig;

static int rig_start(rig *r, int end, const char *const *opts)
{
    memset(r, 0, sizeof *r);
    int lfd = -1, go[2];
    int port = pc_free_port(&lfd);
    if (port < 0 || listen(lfd, 4) != 0 || pipe(go) != 0) return -1;
    if ((r->up = fork()) == 0) {
        close(go[1]);
        _exit(upstream(lfd, go[0], end));
    }
    close(go[0]);
    close(lfd);
    r->go = go[1];
    char up[64], lst[64], ctl[64];
    snprintf(up, sizeof up, "127.0.0.1:%d", port);
    snprintf(lst, sizeof lst, "binary:127.0.0.1:%d", pc_free_port(NULL));
    r->cport = pc_free_port(NULL);
    snprintf(ctl, sizeof ctl, "127.0.0.1:%d", r->cport);
    const char *args[32] = {"run", "--upstream", up, "--listen", lst, "--control", ctl,
                            "--http", "off", "--log-level", "info"};
    int n = 11;
    for (int i = 0; opts[i] && n < 31; i++) args[n++] = opts[i];
    args[n] = NULL;
    pc_release_ports();
    pc_spawn(&r->run, "expire_run", args, 0);
    int bport = bc_wait_run(&r->run);
    r->fd = bport > 0 ? pc_connect(bport, 0) : -1;
    pnb_err err = {0};
    r->d = pnb_axis_decoder_create(NULL, &err);
    pc_sleep_ms(200);
    r->t0 = pc_now_ns();
    if (r->fd < 0 || !r->d || write(r->go, "g", 1) != 1) return -1;
    return 0;
}

/* Reads the client until t_s seconds after the upstream began. */
static void pump_until(rig *r, double t_s)
{
    uint64_t end = r->t0 + (uint64_t)(t_s * 1e9);
    pc_stream *sp = &r->s;
    while (pc_now_ns() < end) pc_pump(1, &r->fd, &r->d, &sp, 5);
}

static void rig_stop(rig *r)
{
    close(r->go);
    int st;
    kill(r->up, SIGKILL);
    waitpid(r->up, &st, 0);
    if (r->fd >= 0) close(r->fd);
    pnb_axis_decoder_destroy(r->d);
    pc_stop(&r->run, SIGTERM, 5000);
}

/* The bridge's /status (the control channel's reply's "status"), or NULL. */
static cJSON *status(rig *r)
{
    static char rep[1 << 16];
    if (bc_control(r->cport, "{\"cmd\":\"status\"}", rep, sizeof rep) != 0) return NULL;
    cJSON *o = cJSON_Parse(rep);
    cJSON *st = cJSON_DetachItemFromObject(o, "status");
    cJSON_Delete(o);
    return st;
}

/* Avatars in /status whose name starts with prefix and, when state is not
 * NULL, whose state is state. */
static int count_avatars(const cJSON *st, const char *prefix, const char *state)
{
    int n = 0;
    const cJSON *a;
    cJSON_ArrayForEach(a, cJSON_GetObjectItemCaseSensitive(st, "avatars"))
    {
        const char *name = cJSON_GetStringValue(cJSON_GetObjectItemCaseSensitive(a, "name"));
        const char *s = cJSON_GetStringValue(cJSON_GetObjectItemCaseSensitive(a, "state"));
        if (name && strncmp(name, prefix, strlen(prefix)) == 0 &&
            (!state || (s && strcmp(s, state) == 0)))
            n++;
    }
    return n;
}

static double upstream_num(const cJSON *st, const char *key)
{
    return cJSON_GetNumberValue(
        cJSON_GetObjectItemCaseSensitive(cJSON_GetObjectItemCaseSensitive(st, "upstream"), key));
}

/* Frames a second the client got between a and b seconds. */
static double rate_between(const rig *r, double a, double b)
{
    size_t n = 0;
    for (size_t i = 0; i < r->s.n; i++) {
        double t = (double)(r->s.f[i].t_ns - r->t0) * 1e-9;
        n += t >= a && t < b;
    }
    return (double)n / (b - a);
}

static void splice_run(const char *model, const char *dir)
{
    const char *opts[] = {"--model", model, "--library", dir, "--record-dir", dir, NULL};
    rig r;
    int up = rig_start(&r, END_TICK, opts);
    CHECK_MSG(up == 0, "the bridge did not start");
    if (up != 0) {
        rig_stop(&r);
        return;
    }
    pump_until(&r, 1.0);
    cJSON *st = status(&r);
    int held = count_avatars(st, "Ghost", "held");
    cJSON_Delete(st);
    pump_until(&r, 2.5);
    st = status(&r);
    int lost = count_avatars(st, "Ghost", "lost");
    cJSON_Delete(st);
    pump_until(&r, 6.2);
    st = status(&r);
    int left = count_avatars(st, "Ghost", NULL), alpha = count_avatars(st, "Alpha", NULL);
    double expired = upstream_num(st, "avatars_expired");
    cJSON_Delete(st);
    pump_until(&r, 7.5);
    char rep[4096];
    int cue = bc_control(r.cport, "{\"cmd\":\"cue\",\"segment\":\"kata-a\",\"avatar\":\"Beta\"}",
                         rep, sizeof rep) == 0 && strstr(rep, "\"ok\":true");
    printf("cue Beta: %s\n", rep);
    int rec = bc_control(r.cport, "{\"cmd\":\"record\",\"action\":\"start\",\"path\":"
                         "\"beta.bvh\",\"avatar\":\"Beta\",\"force\":true}", rep, sizeof rep) == 0 &&
              strstr(rep, "\"ok\":true");
    printf("record Beta: %s\n", rep);
    pump_until(&r, 8.5);
    int stop = bc_control(r.cport, "{\"cmd\":\"record\",\"action\":\"stop\"}", rep, sizeof rep) == 0 &&
               strstr(rep, "\"ok\":true");
    printf("record stop: %s\n", rep);
    pump_until(&r, 8.8);
    double r_held = rate_between(&r, 0.5, 1.2), r_alone = rate_between(&r, 2.5, 6.0),
           r_two = rate_between(&r, 7.0, 8.5);
    rig_stop(&r);
    printf("ghosts held at 1.0 s: %d, lost at 2.5 s: %d, left at 6.2 s: %d (expired %g); "
           "frames a second: %.0f while held, %.0f once lost, %.0f with Beta\n",
           held, lost, left, expired, r_held, r_alone, r_two);
    CHECK_INT(held, GHOSTS);
    CHECK_INT(lost, GHOSTS);
    CHECK_INT(left, 0);
    CHECK_INT(alpha, 1);
    CHECK_NEAR(expired, GHOSTS, 0);
    CHECK(r_held > 400);            /* Alpha's 120 and the ghosts' held poses */
    CHECK_NEAR(r_alone, 120, 6);
    CHECK_NEAR(r_two, 240, 12);
    CHECK(cue);
    CHECK(rec);
    CHECK(stop);
    pc_stream_free(&r.s);
}

static void cap_run(const char *dir)
{
    char cfg[1200];
    snprintf(cfg, sizeof cfg, "%s/cap.json", dir);
    FILE *f = fopen(cfg, "w");
    if (f) {
        fputs("{\"avatar_new_per_s\": 3}\n", f);
        fclose(f);
    }
    const char *opts[] = {"--model", "none", "--config", cfg, NULL};
    rig r;
    int up = rig_start(&r, 120, opts);
    CHECK_MSG(up == 0, "the bridge did not start");
    if (up == 0) {
        pump_until(&r, 0.8);
        cJSON *st = status(&r);
        int ghosts = count_avatars(st, "Ghost", NULL);
        double refused = upstream_num(st, "avatar_frames_refused");
        cJSON_Delete(st);
        size_t ghost_frames = 0;
        for (size_t i = 0; i < r.s.n; i++) ghost_frames += strncmp(r.s.f[i].name, "Ghost", 5) == 0;
        printf("cap 3 a second: %d ghosts taken, %g frames refused, %zu ghost frames sent\n",
               ghosts, refused, ghost_frames);
        CHECK_INT(ghosts, 2);
        CHECK_NEAR(refused, GHOSTS - 2, 0);
        CHECK_INT((int)ghost_frames, 2);
        char log[1 << 16];
        pc_read_stderr(&r.run, log, sizeof log);
        CHECK_MSG(strstr(log, "more than 3 new avatars in a second") != NULL, "no warning");
    }
    rig_stop(&r);
    pc_stream_free(&r.s);
}

int main(void)
{
    char model[1024], dir[1024];
    pnb_err err = {0};
    if (sf_model_path(model, sizeof model) != 0) return CHECK_SKIP;
    CHECK_INT(sf_library_dir("avatar_expire", dir, sizeof dir), 0);
    CHECK_MSG(pnb_skeleton_builtin(&g_skel, PNB_SKEL_PN, PNB_LAYOUT_NODISP, &err) == 0, "%s",
              err.msg);
    cap_run(dir);
    splice_run(model, dir);
    return check_summary("avatar_expire");
}
