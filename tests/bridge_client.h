/* Driving a `pnbridge run` from a test: free ports, the startup line, one
 * control-channel request.  Header-only, after tests/play_client.h. */
#ifndef PNB_TESTS_BRIDGE_CLIENT_H
#define PNB_TESTS_BRIDGE_CLIENT_H

#include "tests/play_client.h"

/* Waits for the bridge's startup line; returns its first listener port. */
static inline int wait_run(pc_proc *p)
{
    char buf[8192];
    for (int i = 0; i < 1500; i++) {
        pc_read_stderr(p, buf, sizeof buf);
        const char *s = strstr(buf, "binary on 127.0.0.1:");
        if (s) return atoi(s + strlen("binary on 127.0.0.1:"));
        pc_sleep_ms(10);
    }
    fprintf(stderr, "run did not start:\n%s\n", buf);
    return -1;
}

/* A free port; the socket stays bound (closed later) so that two calls
 * give two different ports. */
static int held[4], nheld;
static inline int free_port(void)
{
    int fd = socket(AF_INET, SOCK_STREAM, 0);
    if (nheld < 4) held[nheld++] = fd;
    struct sockaddr_in a;
    memset(&a, 0, sizeof a);
    a.sin_family = AF_INET;
    a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    socklen_t l = sizeof a;
    if (bind(fd, (struct sockaddr *)&a, sizeof a) != 0 ||
        getsockname(fd, (struct sockaddr *)&a, &l) != 0)
        return -1;
    return ntohs(a.sin_port);
}

/* One control request; the reply line into buf. */
static inline int control(int port, const char *req, char *buf, size_t cap)
{
    int fd = pc_connect(port, 0);
    if (fd < 0) return -1;
    size_t n = strlen(req);
    if (write(fd, req, n) != (ssize_t)n || write(fd, "\n", 1) != 1) {
        close(fd);
        return -1;
    }
    size_t got = 0;
    while (got + 1 < cap) {
        struct pollfd p = {fd, POLLIN, 0};
        if (poll(&p, 1, 5000) <= 0) break;
        ssize_t r = read(fd, buf + got, cap - 1 - got);
        if (r <= 0) break;
        got += (size_t)r;
        if (memchr(buf, '\n', got)) break;
    }
    buf[got] = 0;
    close(fd);
    return got ? 0 : -1;
}

/* Closes the sockets free_port kept bound, before the ports are used. */
static inline void free_ports_release(void)
{
    while (nheld) close(held[--nheld]);
}

/* A splicing bridge on a running `pnbridge play` (port play_port) for
 * end-to-end tests: `run` with the model and kata library, a binary
 * listener and a control port, then one client on the bridge (b) and one
 * straight on play (d), each with its decoder and stream. */
typedef struct splice_rig {
    pc_proc run;
    int cport, bport;
    int fb, fd;
    pnb_axis_decoder *db, *dd;
    pc_stream sb, sd;
} splice_rig;

/* extra: further `run` options (NULL-terminated, or NULL).  Returns 0, or
 * -1 when the bridge did not start (it is stopped then). */
static inline int splice_rig_start(splice_rig *r, int play_port, const char *model,
                                   const char *library, const char *const *extra)
{
    memset(r, 0, sizeof *r);
    r->fb = r->fd = -1;
    char up[64], ctl[64], lst[64];
    snprintf(up, sizeof up, "127.0.0.1:%d", play_port);
    r->cport = free_port();
    snprintf(ctl, sizeof ctl, "127.0.0.1:%d", r->cport);
    snprintf(lst, sizeof lst, "binary:127.0.0.1:%d", free_port());
    const char *args[32] = {"run", "--upstream", up, "--listen", lst, "--control", ctl,
                            "--http", "off", "--model", model, "--library", library};
    int n = 13;
    for (int i = 0; extra && extra[i] && n < 31; i++) args[n++] = extra[i];
    args[n] = NULL;
    free_ports_release();
    pc_spawn(&r->run, "splice_run", args, 0);
    r->bport = wait_run(&r->run);
    if (r->bport <= 0) {
        pc_stop(&r->run, SIGTERM, 3000);
        return -1;
    }
    pc_sleep_ms(300);
    r->fb = pc_connect(r->bport, 0);
    r->fd = pc_connect(play_port, 0);
    pnb_err err = {{0}};
    r->db = pnb_axis_decoder_create(NULL, &err);
    r->dd = pnb_axis_decoder_create(NULL, &err);
    return r->fb >= 0 && r->fd >= 0 && r->db && r->dd ? 0 : -1;
}

/* Reads both clients for ms milliseconds. */
static inline void splice_rig_pump(splice_rig *r, int ms)
{
    uint64_t end = pc_now_ns() + (uint64_t)ms * 1000000ull;
    while (pc_now_ns() < end)
        pc_pump(2, (int[]){r->fb, r->fd}, (pnb_axis_decoder *[]){r->db, r->dd},
                (pc_stream *[]){&r->sb, &r->sd}, 5);
}

/* Closes the clients and stops the bridge; returns pc_stop's result. */
static inline int splice_rig_stop(splice_rig *r)
{
    if (r->fb >= 0) close(r->fb);
    if (r->fd >= 0) close(r->fd);
    r->fb = r->fd = -1;
    return pc_stop(&r->run, SIGTERM, 10000);
}

/* Frees the streams and decoders. */
static inline void splice_rig_free(splice_rig *r)
{
    pc_stream_free(&r->sb);
    pc_stream_free(&r->sd);
    if (r->db) pnb_axis_decoder_destroy(r->db);
    if (r->dd) pnb_axis_decoder_destroy(r->dd);
    r->db = r->dd = NULL;
}

#endif
