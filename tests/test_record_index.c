/* `pnbridge record` against an upstream whose FrameIndex does not simply
 * count up: it repeats a frame, jumps forward, loops back to 0 (as a
 * looping Axis stand-in or Axis restarting its playback does) and, on a
 * second connection, wraps at 2^32.  This process is the upstream: it
 * accepts the recorder, writes binary frames with the indices below, and
 * the sidecar's counters and its list of restarts must be exactly what the
 * sequence holds.  (A FrameIndex that went back once made
 * frames_missing_by_index add about 2^32.)
 */
#include <cjson/cJSON.h>
#include <poll.h>

#include "src/axis/axis.h"
#include "tests/support/record_util.h"

#define NVALUES 180

static int listen_loopback(int *port)
{
    int fd = socket(AF_INET, SOCK_STREAM, 0);
    struct sockaddr_in a = {.sin_family = AF_INET, .sin_port = 0};
    a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    socklen_t len = sizeof a;
    if (fd < 0 || bind(fd, (struct sockaddr *)&a, sizeof a) != 0 || listen(fd, 4) != 0 ||
        getsockname(fd, (struct sockaddr *)&a, &len) != 0) {
        if (fd >= 0) close(fd);
        return -1;
    }
    *port = ntohs(a.sin_port);
    return fd;
}

/* The recorder's next connection, or -1 after timeout_ms. */
static int accept_within(int lfd, int timeout_ms)
{
    struct pollfd pf = {lfd, POLLIN, 0};
    return poll(&pf, 1, timeout_ms) == 1 ? accept(lfd, NULL, NULL) : -1;
}

/* Writes one binary frame with FrameIndex index, 4 ms after the last. */
static int send_frame(int fd, uint32_t index, int k)
{
    static float values[NVALUES];
    for (int v = 0; v < NVALUES; v++) values[v] = (float)((k * 7 + v) % 360) - 180.0f;
    pnb_axis_encoder enc;
    pnb_axis_encoder_init(&enc, PNB_AXIS_BINARY);
    enc.frame_index = index;
    pnb_axis_frame f;
    memset(&f, 0, sizeof f);
    snprintf(f.avatar_name, sizeof f.avatar_name, "Looper");
    f.nvalues = NVALUES;
    f.values = values;
    uint8_t buf[4096];
    long n = pnb_axis_encode(&enc, &f, buf, sizeof buf);
    ru_sleep_ms(4);
    return n > 0 && send(fd, buf, (size_t)n, MSG_NOSIGNAL) == n ? 0 : -1;
}

static double num(const cJSON *o, const char *key)
{
    return cJSON_GetNumberValue(cJSON_GetObjectItemCaseSensitive(o, key));
}

int main(void)
{
    int rc = ru_init("test_record_index");
    if (rc) return rc;
    int port = 0, lfd = listen_loopback(&port);
    CHECK(lfd >= 0);
    if (lfd < 0) return check_summary("test_record_index");
    char up[32];
    snprintf(up, sizeof up, "127.0.0.1:%d", port);
    const char *out = ru_path("loop.bvh"), *log = ru_path("loop.log");
    const char *argv[] = {ru_bin, "record", "--upstream", up, "-o", out, "--rate", "120", NULL};
    pid_t rec = ru_spawn(argv, log, 0);

    /* The first connection: 0..29, 29 again, 33..59 (3 skipped), then
     * 0..59 twice (two restarts from 59 to 0), 60 and 60 again. */
    int k = 0, ok = 1, fd = accept_within(lfd, 10000);
    CHECK(fd >= 0);
    for (uint32_t i = 0; fd >= 0 && ok && i < 30; i++) ok = send_frame(fd, i, k++) == 0;
    ok = ok && fd >= 0 && send_frame(fd, 29, k++) == 0;
    for (uint32_t i = 33; fd >= 0 && ok && i < 60; i++) ok = send_frame(fd, i, k++) == 0;
    for (int pass = 0; pass < 2; pass++)
        for (uint32_t i = 0; fd >= 0 && ok && i < 60; i++) ok = send_frame(fd, i, k++) == 0;
    ok = ok && fd >= 0 && send_frame(fd, 60, k++) == 0 && send_frame(fd, 60, k++) == 0;
    CHECK_MSG(ok, "the first connection took every frame");
    int first = k;
    ru_sleep_ms(200);
    if (fd >= 0) close(fd);

    /* The second: the index wraps at 2^32, which is one frame more. */
    fd = accept_within(lfd, 10000);
    CHECK(fd >= 0);
    uint32_t wrap[] = {4294967294u, 4294967295u, 0, 1};
    for (int i = 0; fd >= 0 && ok && i < 4; i++) ok = send_frame(fd, wrap[i], k++) == 0;
    CHECK_MSG(ok, "the second connection took every frame");
    ru_sleep_ms(300);
    kill(rec, SIGTERM);
    CHECK_INT(ru_wait(rec, 10), 0);
    if (fd >= 0) close(fd);
    close(lfd);

    char *text = tu_slurp(ru_path("loop.json"), NULL);
    cJSON *j = text ? cJSON_Parse(text) : NULL;
    CHECK_MSG(j != NULL, "the sidecar reads");
    if (!j) ru_show_log("record", log);
    const cJSON *notes = cJSON_GetObjectItemCaseSensitive(j, "notes");
    CHECK_INT((int)num(j, "frames"), k);
    CHECK_MSG(num(notes, "frames_missing_by_index") == 3, "frames_missing_by_index: %.0f, not 3", num(notes, "frames_missing_by_index"));
    CHECK_MSG(num(notes, "frames_repeated_index") == 2, "frames_repeated_index: %.0f, not 2", num(notes, "frames_repeated_index"));
    CHECK_MSG(num(notes, "index_restarts") == 2, "index_restarts: %.0f, not 2", num(notes, "index_restarts"));
    CHECK_MSG(num(notes, "connections") == 2, "connections: %.0f, not 2", num(notes, "connections"));
    const cJSON *rs = cJSON_GetObjectItemCaseSensitive(j, "restarts");
    CHECK_INT(cJSON_GetArraySize(rs), 2);
    /* Before the first restart: 30 + 1 + 27 frames; before the second, 60 more. */
    static const int before[] = {58, 118};
    for (int i = 0; i < 2 && i < cJSON_GetArraySize(rs); i++) {
        const cJSON *e = cJSON_GetArrayItem(rs, i);
        CHECK_INT((int)num(e, "from_index"), 59);
        CHECK_INT((int)num(e, "to_index"), 0);
        CHECK_INT((int)num(e, "frames_before"), before[i]);
    }
    const cJSON *gaps = cJSON_GetObjectItemCaseSensitive(j, "gaps");
    CHECK_INT(cJSON_GetArraySize(gaps), 1);
    CHECK_INT((int)num(cJSON_GetArrayItem(gaps, 0), "frames_before"), first);
    char *l = tu_slurp(log, NULL);
    CHECK_MSG(l && strstr(l, "FrameIndex went back from 59 to 0 after 58 frames"),
              "the restart is logged: %s", l ? l : "(no log)");
    free(l);
    cJSON_Delete(j);
    free(text);
    ru_cleanup();
    return check_summary("test_record_index");
}
