/* The control channel and the HTTP server (net/control.h, net/http.h) on a
 * loop of their own with a FAKE bridge: no upstream, no splicer, no ring,
 * only a net_bridge_api table whose functions record what they were asked.
 * Clients on the test thread drive them over real loopback sockets:
 * authentication (before it, a wrong token, the right one), a status
 * request answered from the fake, a cue routed to the fake with its
 * segment and avatar (and the fake's error passed back), /status and
 * /metrics over HTTP, and the refusals when full (the 17th control
 * connection gets an error line, the 65th HTTP one a 503), both counted in
 * the fake's log.  Then every handle closes and uv_loop_close succeeds.
 *
 * Then the connection layer alone (net/conn.h): a listener whose client
 * stops reading skips to the newest message, and one past its backlog is
 * closed and counted; a per-address cap refuses a second connection, and
 * an authentication deadline closes the one that never authenticates. */
#include <arpa/inet.h>
#include <netinet/in.h>
#include <poll.h>
#include <pthread.h>
#include <stdatomic.h>
#include <sys/socket.h>
#include <time.h>
#include <unistd.h>
#include <uv.h>

#include "net/conn.h"
#include "net/control.h"
#include "net/http.h"
#include "tests/support/check.h"
#include "tests/support/play_client.h"

#define TOKEN "s3cret"

/* ---- the fake bridge ---------------------------------------------------------- */

typedef struct fake {
    pthread_mutex_t mu;       /* the loop thread writes, the test thread reads */
    int status_calls, cue_calls, metrics_calls;
    char cue_segment[64], cue_avatar[64];
    int refused_lines, log_lines;
} fake;

static cJSON *fake_status(void *ctx)
{
    fake *f = ctx;
    pthread_mutex_lock(&f->mu);
    int n = ++f->status_calls;
    pthread_mutex_unlock(&f->mu);
    cJSON *o = cJSON_CreateObject();
    cJSON_AddStringToObject(o, "bridge", "fake");
    cJSON_AddNumberToObject(o, "calls", n);
    return o;
}

static cJSON *fake_clients(void *ctx)
{
    (void)ctx;
    return cJSON_CreateArray();
}

static int fake_record_start(void *ctx, const char *path, const char *avatar, int force,
                             pnb_err *err)
{
    (void)ctx;
    (void)avatar;
    (void)force;
    return pnb_err_set(err, "fake bridge does not record %s", path);
}

static int fake_record_stop(void *ctx, long long *frames, pnb_err *err)
{
    (void)ctx;
    (void)frames;
    return pnb_err_set(err, "not recording");
}

static int fake_cue(void *ctx, const char *segment, const char *avatar, char *used, size_t cap,
                    pnb_err *err)
{
    fake *f = ctx;
    pthread_mutex_lock(&f->mu);
    f->cue_calls++;
    snprintf(f->cue_segment, sizeof f->cue_segment, "%s", segment);
    snprintf(f->cue_avatar, sizeof f->cue_avatar, "%s", avatar ? avatar : "(first)");
    pthread_mutex_unlock(&f->mu);
    if (strcmp(segment, "nope") == 0) return pnb_err_set(err, "fake: no segment nope");
    snprintf(used, cap, "%s", avatar ? avatar : "FakeAvatar");
    return 0;
}

static int fake_arm(void *ctx, const char *const *segments, int n, pnb_err *err)
{
    (void)ctx;
    (void)segments;
    (void)n;
    (void)err;
    return 0;
}

static cJSON *fake_armed(void *ctx)
{
    (void)ctx;
    return cJSON_CreateArray();
}

static char *fake_metrics(void *ctx)
{
    fake *f = ctx;
    pthread_mutex_lock(&f->mu);
    f->metrics_calls++;
    pthread_mutex_unlock(&f->mu);
    const char *text = "fake_metric 42\n";
    char *p = malloc(strlen(text) + 1);
    if (p) memcpy(p, text, strlen(text) + 1);
    return p;
}

static void fake_log(void *ctx, pnb_log_level level, const char *msg)
{
    fake *f = ctx;
    (void)level;
    pthread_mutex_lock(&f->mu);
    f->log_lines++;
    if (strstr(msg, "refused")) f->refused_lines++;
    pthread_mutex_unlock(&f->mu);
}

static const net_bridge_ops fake_ops = {
    {fake_status, fake_clients, fake_record_start, fake_record_stop, fake_cue, fake_arm,
     fake_armed, NULL, NULL, NULL, NULL},
    fake_metrics,
    fake_log,
};

/* ---- the loop thread ------------------------------------------------------------- */

typedef struct app {
    uv_loop_t loop;
    uv_async_t stop;
    net_control *ctl;
    net_http *http;
    int closed;               /* modules whose close is done */
    pthread_t thread;
} app;

static void on_module_closed(void *arg)
{
    app *a = arg;
    a->closed++;
}

static void on_stop(uv_async_t *h)
{
    app *a = h->data;
    net_control_close(a->ctl, on_module_closed, a);
    net_http_close(a->http, on_module_closed, a);
    uv_close((uv_handle_t *)&a->stop, NULL);
}

static void *loop_main(void *arg)
{
    app *a = arg;
    uv_run(&a->loop, UV_RUN_DEFAULT);
    return NULL;
}

/* ---- blocking clients on the test thread -------------------------------------------- */

static void send_all(int fd, const char *s)
{
    size_t n = strlen(s), off = 0;
    while (off < n) {
        ssize_t w = send(fd, s + off, n - off, MSG_NOSIGNAL);
        if (w <= 0) return;
        off += (size_t)w;
    }
}

/* Reads into buf until stop appears (NULL: until EOF) or timeout_ms pass.
 * Returns the bytes read; *eof is 1 when the peer closed (FIN or RST). */
static size_t read_until(int fd, char *buf, size_t cap, const char *stop, int timeout_ms,
                         int *eof)
{
    size_t len = 0;
    *eof = 0;
    buf[0] = '\0';
    struct timespec t0, t;
    clock_gettime(CLOCK_MONOTONIC, &t0);
    for (;;) {
        if (stop && strstr(buf, stop)) return len;
        clock_gettime(CLOCK_MONOTONIC, &t);
        long left = timeout_ms - ((t.tv_sec - t0.tv_sec) * 1000 + (t.tv_nsec - t0.tv_nsec) / 1000000);
        if (left <= 0) return len;
        struct pollfd p = {fd, POLLIN, 0};
        if (poll(&p, 1, (int)left) <= 0) continue;
        ssize_t r = recv(fd, buf + len, cap - 1 - len, 0);
        if (r <= 0) {
            *eof = 1;
            return len;
        }
        len += (size_t)r;
        buf[len] = '\0';
        if (len == cap - 1) return len;
    }
}

/* One request line and its reply line (in buf). */
static int ctl_req(int fd, const char *line, char *buf, size_t cap)
{
    int eof = 0;
    send_all(fd, line);
    read_until(fd, buf, cap, "\n", 3000, &eof);
    return strchr(buf, '\n') != NULL;
}

static int closed_soon(int fd, int timeout_ms)
{
    char buf[4096];
    int eof = 0;
    read_until(fd, buf, sizeof buf, NULL, timeout_ms, &eof);
    return eof;
}

/* ---- control and HTTP on the fake ----------------------------------------------------- */

static void test_control(int port, fake *f)
{
    char buf[8192];
    /* A request before auth: refused, then closed. */
    int fd = pc_connect(port, 0);
    CHECK(fd >= 0);
    CHECK(ctl_req(fd, "{\"cmd\":\"status\"}\n", buf, sizeof buf));
    CHECK_MSG(strstr(buf, "\"ok\":false") != NULL, "before auth: %s", buf);
    CHECK(closed_soon(fd, 3000));
    close(fd);
    /* A wrong token: the same. */
    fd = pc_connect(port, 0);
    CHECK(ctl_req(fd, "{\"cmd\":\"auth\",\"token\":\"wrong\"}\n", buf, sizeof buf));
    CHECK_MSG(strstr(buf, "\"ok\":false") != NULL, "wrong token: %s", buf);
    CHECK(closed_soon(fd, 3000));
    close(fd);
    pthread_mutex_lock(&f->mu);
    CHECK_INT(f->status_calls, 0); /* nothing reached the bridge */
    pthread_mutex_unlock(&f->mu);

    /* The right token, then a status answered from the fake, then cues. */
    fd = pc_connect(port, 0);
    CHECK(ctl_req(fd, "{\"cmd\":\"auth\",\"token\":\"" TOKEN "\"}\n", buf, sizeof buf));
    CHECK_MSG(strstr(buf, "\"ok\":true") != NULL, "auth: %s", buf);
    CHECK(ctl_req(fd, "{\"cmd\":\"status\",\"id\":7}\n", buf, sizeof buf));
    CHECK_MSG(strstr(buf, "\"bridge\":\"fake\"") && strstr(buf, "\"calls\":1"), "status: %s",
              buf);
    CHECK(ctl_req(fd, "{\"cmd\":\"cue\",\"segment\":\"men-uchi\",\"avatar\":\"A1\"}\n", buf,
                  sizeof buf));
    CHECK_MSG(strstr(buf, "\"ok\":true") && strstr(buf, "men-uchi") && strstr(buf, "A1"),
              "cue: %s", buf);
    pthread_mutex_lock(&f->mu);
    CHECK_INT(f->cue_calls, 1);
    CHECK_STR(f->cue_segment, "men-uchi");
    CHECK_STR(f->cue_avatar, "A1");
    pthread_mutex_unlock(&f->mu);
    CHECK(ctl_req(fd, "{\"cmd\":\"cue\",\"segment\":\"nope\"}\n", buf, sizeof buf));
    CHECK_MSG(strstr(buf, "\"ok\":false") && strstr(buf, "fake: no segment nope"),
              "the fake's error: %s", buf);
    pthread_mutex_lock(&f->mu);
    CHECK_INT(f->cue_calls, 2);
    CHECK_STR(f->cue_avatar, "(first)");
    pthread_mutex_unlock(&f->mu);

    /* Full: with 16 open (this one and 15 more), the 17th is told and closed. */
    int more[NET_CONTROL_MAX_CONNS];
    for (int i = 0; i < NET_CONTROL_MAX_CONNS - 1; i++) {
        more[i] = pc_connect(port, 0);
        CHECK(ctl_req(more[i], "{\"cmd\":\"auth\",\"token\":\"" TOKEN "\"}\n", buf, sizeof buf));
    }
    /* The 17th is let in unauthenticated (a pool of its own), and told
     * when its token would make it the 17th authenticated one. */
    int extra = pc_connect(port, 0);
    CHECK(ctl_req(extra, "{\"cmd\":\"auth\",\"token\":\"" TOKEN "\"}\n", buf, sizeof buf));
    CHECK_MSG(strstr(buf, "too many control connections") != NULL, "17th: %s", buf);
    CHECK(closed_soon(extra, 3000));
    close(extra);
    pthread_mutex_lock(&f->mu);
    CHECK_INT(f->refused_lines, 1);
    pthread_mutex_unlock(&f->mu);
    /* Idle unauthenticated connections never keep a newcomer out: the
     * oldest makes room.  The pool's 16 and 4 more are opened, then one
     * authenticates at once while all of them are still connected. */
    int idle[NET_CONTROL_MAX_PREAUTH + 4];
    for (int i = 0; i < NET_CONTROL_MAX_PREAUTH + 4; i++) idle[i] = pc_connect(port, 0);
    CHECK(closed_soon(idle[0], 3000)); /* the oldest made room for the 17th */
    CHECK(!closed_soon(idle[NET_CONTROL_MAX_PREAUTH + 3], 200));
    /* A slot frees when one leaves (its FIN, then ours). */
    shutdown(more[0], SHUT_WR);
    CHECK(closed_soon(more[0], 3000));
    close(more[0]);
    int again = pc_connect(port, 0);
    CHECK(ctl_req(again, "{\"cmd\":\"auth\",\"token\":\"" TOKEN "\"}\n", buf, sizeof buf));
    CHECK_MSG(strstr(buf, "\"ok\":true") != NULL, "a freed slot: %s", buf);
    close(again);
    for (int i = 1; i < NET_CONTROL_MAX_CONNS - 1; i++) close(more[i]);
    for (int i = 0; i < NET_CONTROL_MAX_PREAUTH + 4; i++) close(idle[i]);
    close(fd);
}

static void test_http(int port, fake *f)
{
    char buf[8192];
    int eof = 0;
    int fd = pc_connect(port, 0);
    send_all(fd, "GET /status HTTP/1.1\r\nHost: a\r\n\r\n");
    read_until(fd, buf, sizeof buf, "}\n", 3000, &eof);
    CHECK_MSG(strncmp(buf, "HTTP/1.1 200", 12) == 0 && strstr(buf, "\"bridge\":\t\"fake\""),
              "/status: %.200s", buf);
    /* Keep-alive: the next request on the same connection. */
    send_all(fd, "GET /metrics HTTP/1.1\r\nHost: a\r\nConnection: close\r\n\r\n");
    read_until(fd, buf, sizeof buf, NULL, 3000, &eof);
    CHECK_MSG(strstr(buf, "HTTP/1.1 200") && strstr(buf, "fake_metric 42\n") && eof,
              "/metrics: %.200s", buf);
    close(fd);
    pthread_mutex_lock(&f->mu);
    CHECK_INT(f->metrics_calls, 1);
    int refused_before = f->refused_lines;
    pthread_mutex_unlock(&f->mu);

    /* Connections that send no request never keep one that does out: with
     * twice the pool's worth idle, a request on a new one is served. */
    int idle[2 * NET_HTTP_MAX_PREAUTH];
    for (int i = 0; i < 2 * NET_HTTP_MAX_PREAUTH; i++) idle[i] = pc_connect(port, 0);
    int one = pc_connect(port, 0);
    send_all(one, "GET /healthz HTTP/1.1\r\nHost: a\r\n\r\n");
    read_until(one, buf, sizeof buf, "ok\n", 3000, &eof);
    CHECK_MSG(strstr(buf, "200 OK") != NULL, "a request among idle connections: %.80s", buf);
    close(one);
    CHECK(closed_soon(idle[0], 3000)); /* the oldest idle one made room */
    for (int i = 0; i < 2 * NET_HTTP_MAX_PREAUTH; i++) close(idle[i]);
    /* Full: 64 kept-alive connections, each served once; the 65th request
     * gets 503 and a close. */
    int conns[NET_HTTP_MAX_CONNS];
    for (int i = 0; i < NET_HTTP_MAX_CONNS; i++) {
        conns[i] = pc_connect(port, 0);
        send_all(conns[i], "GET /healthz HTTP/1.1\r\nHost: a\r\n\r\n");
        read_until(conns[i], buf, sizeof buf, "ok\n", 3000, &eof);
    }
    CHECK_MSG(strstr(buf, "200 OK") != NULL, "the 64th: %.80s", buf);
    int extra = pc_connect(port, 0);
    send_all(extra, "GET /healthz HTTP/1.1\r\nHost: a\r\n\r\n");
    read_until(extra, buf, sizeof buf, NULL, 3000, &eof);
    CHECK_MSG(strncmp(buf, "HTTP/1.1 503", 12) == 0 && eof, "the 65th: %.80s", buf);
    close(extra);
    for (int i = 0; i < NET_HTTP_MAX_CONNS; i++) close(conns[i]);
    pthread_mutex_lock(&f->mu);
    CHECK_INT(f->refused_lines, refused_before + 1);
    pthread_mutex_unlock(&f->mu);
}

static void test_fake_bridge(void)
{
    fake f;
    memset(&f, 0, sizeof f);
    pthread_mutex_init(&f.mu, NULL);
    app a;
    memset(&a, 0, sizeof a);
    CHECK_INT(uv_loop_init(&a.loop), 0);
    net_bridge_api api = {&fake_ops, &f};
    pnb_endpoint ep;
    memset(&ep, 0, sizeof ep);
    ep.enabled = 1;
    snprintf(ep.host, sizeof ep.host, "127.0.0.1");
    ep.port = 0;
    pnb_err err = {0};
    net_control_opts copts = {.token = TOKEN, .auth_ms = 3000, .max_per_ip = 0};
    CHECK_INT(net_control_start(&a.ctl, &a.loop, &api, &ep, &copts, &err), 0);
    /* The requests below name the host "a". */
    const char *const allow[] = {"a"};
    net_http_opts ho = {NULL, allow, 1};
    CHECK_INT(net_http_start(&a.http, &a.loop, &api, &ep, &ho, &err), 0);
    if (!a.ctl || !a.http) {
        fprintf(stderr, "start: %s\n", err.msg);
        return;
    }
    int cport = net_control_port(a.ctl), hport = net_http_port(a.http);
    CHECK(cport > 0 && hport > 0 && cport != hport);
    uv_async_init(&a.loop, &a.stop, on_stop);
    a.stop.data = &a;
    pthread_create(&a.thread, NULL, loop_main, &a);

    test_control(cport, &f);
    test_http(hport, &f);

    uv_async_send(&a.stop);
    pthread_join(a.thread, NULL);
    CHECK_INT(a.closed, 2);
    CHECK_INT(uv_loop_close(&a.loop), 0);
    pthread_mutex_destroy(&f.mu);
}

/* ---- the connection layer alone ---------------------------------------------------------- */

typedef struct lfix {
    uv_loop_t loop;
    uv_timer_t timer;
    net_listener *l;
    net_conn *conn;           /* the one accepted */
    int closes[NET_DISC_NREASONS];
    int drops, drop_events, ticks, done;
    size_t queued_max;
} lfix;

static void lf_open(net_conn *c)
{
    lfix *x = net_listener_user(net_conn_listener(c));
    x->conn = c;
}

static void lf_drop(net_conn *c, int n, int first)
{
    lfix *x = net_listener_user(net_conn_listener(c));
    (void)first;
    x->drops += n;
    x->drop_events++;
}

static void lf_close(net_conn *c, net_disc_reason why)
{
    lfix *x = net_listener_user(net_conn_listener(c));
    x->closes[why]++;
    if (x->conn == c) x->conn = NULL;
}

static const net_conn_ops lf_ops = {
    .on_open = lf_open, .on_drop = lf_drop, .on_close = lf_close};

static void lf_done(void *arg)
{
    lfix *x = arg;
    x->done = 1;
}

/* Every ms, a 4 KB message to the client, which never reads. */
static void lf_tick(uv_timer_t *t)
{
    lfix *x = t->data;
    if (x->conn) {
        net_msg *m = net_msg_new(4096);
        memset(m->data, 'x', 4096);
        m->len = 4096;
        net_conn_send(x->conn, m);
        net_msg_unref(m);
        if (x->conn) {
            if (net_conn_queued(x->conn) > x->queued_max) x->queued_max = net_conn_queued(x->conn);
            net_conn_flush(x->conn);
        }
    }
    if (++x->ticks == 3000 || (x->ticks > 10 && !x->conn && x->closes[NET_DISC_BACKLOG])) {
        uv_timer_stop(t);
        uv_close((uv_handle_t *)t, NULL);
        net_listener_close(x->l, NET_DISC_SHUTDOWN, 0, lf_done, x);
    }
}

static void run_listener(lfix *x, size_t queue_max, net_overflow policy, size_t backlog)
{
    memset(x, 0, sizeof *x);
    CHECK_INT(uv_loop_init(&x->loop), 0);
    net_listener_opts o = {.host = "127.0.0.1",
                           .lim = {.queue_max = queue_max, .overflow = policy, .backlog_bytes = backlog,
                                   .sndbuf = 4096},
                           .ops = &lf_ops,
                           .user = x,
                           .conn_size = sizeof(net_conn)};
    pnb_err err = {0};
    CHECK_INT(net_listener_start(&x->l, &x->loop, &o, &err), 0);
    if (!x->l) return;
    int fd = pc_connect(net_listener_port(x->l), 4096);
    CHECK(fd >= 0);
    uv_timer_init(&x->loop, &x->timer);
    x->timer.data = x;
    uv_timer_start(&x->timer, lf_tick, 5, 1);
    uv_run(&x->loop, UV_RUN_DEFAULT);
    close(fd);
    CHECK_INT(x->done, 1);
    CHECK_INT(uv_loop_close(&x->loop), 0);
}

static void test_layer(void)
{
    lfix *x = calloc(1, sizeof *x);
    /* Skip to the newest: the queue never holds more than its 2 behind the
     * write in flight, the rest is dropped, and the client stays. */
    run_listener(x, 2, NET_OVERFLOW_SKIP, 0);
    CHECK_MSG(x->drops > 100, "skipped: %d", x->drops);
    /* Skipping drops the whole queue at once: both messages behind the
     * write in flight, each time (dropping the oldest would drop one). */
    CHECK_INT(x->drops, 2 * x->drop_events);
    CHECK_MSG(x->queued_max <= 2, "queued at most %zu", x->queued_max);
    CHECK_INT(x->closes[NET_DISC_BACKLOG], 0);
    CHECK_INT(x->closes[NET_DISC_SHUTDOWN], 1);
    /* Close on backlog: past 256 KB unsent the client is closed, counted. */
    run_listener(x, 0, NET_OVERFLOW_DROP_OLDEST, 256 * 1024);
    CHECK_MSG(x->closes[NET_DISC_BACKLOG] == 1, "backlog closes: %d (drops %d)",
              x->closes[NET_DISC_BACKLOG], x->drops);
    CHECK_INT(x->drops, 0);
    CHECK_MSG(x->queued_max * 4096 > 200 * 1024, "queued at most %zu", x->queued_max);
    CHECK_INT(x->closes[NET_DISC_SHUTDOWN], 0);
    free(x);
}

/* Admission: one connection per address, and 200 ms to authenticate. */
typedef struct afix {
    uv_loop_t loop;
    uv_timer_t timer;
    net_listener *l;
    int opened, refused_ip, timeouts, authed_alive, ticks, done;
    int auth_next;            /* the next connection authenticates at once */
    int fd;                   /* the test's side of that connection */
} afix;

static void af_open(net_conn *c)
{
    afix *x = net_listener_user(net_conn_listener(c));
    x->opened++;
    if (x->auth_next) net_conn_authed(c);
}

static void af_close(net_conn *c, net_disc_reason why)
{
    afix *x = net_listener_user(net_conn_listener(c));
    (void)c;
    if (why == NET_DISC_TIMEOUT) x->timeouts++;
}

static void af_refuse(net_listener *l, const char *peer, const char *why)
{
    afix *x = net_listener_user(l);
    (void)peer;
    if (strcmp(why, "max_per_ip") == 0) x->refused_ip++;
}

static void af_done(void *arg) { ((afix *)arg)->done = 1; }

static const net_conn_ops af_ops = {
    .on_open = af_open, .on_close = af_close, .on_refuse = af_refuse};

static void af_tick(uv_timer_t *t)
{
    afix *x = t->data;
    x->ticks++;
    if (x->ticks == 300) {
        /* The first is gone (its deadline passed): an authenticated one. */
        x->auth_next = 1;
        x->fd = pc_connect(net_listener_port(x->l), 0);
    }
    if (x->ticks == 700) {
        x->authed_alive = net_listener_count(x->l);
        uv_timer_stop(t);
        uv_close((uv_handle_t *)t, NULL);
        net_listener_close(x->l, NET_DISC_SHUTDOWN, 0, af_done, x);
    }
}

static void test_admission(void)
{
    afix *x = calloc(1, sizeof *x);
    CHECK_INT(uv_loop_init(&x->loop), 0);
    net_listener_opts o = {.host = "127.0.0.1",
                           .lim = {.max_per_ip = 1, .auth_ms = 200, .tick_ms = 20},
                           .ops = &af_ops,
                           .user = x,
                           .conn_size = sizeof(net_conn)};
    pnb_err err = {0};
    CHECK_INT(net_listener_start(&x->l, &x->loop, &o, &err), 0);
    if (!x->l) return;
    int a = pc_connect(net_listener_port(x->l), 0), b = pc_connect(net_listener_port(x->l), 0);
    uv_timer_init(&x->loop, &x->timer);
    x->timer.data = x;
    uv_timer_start(&x->timer, af_tick, 1, 1);
    uv_run(&x->loop, UV_RUN_DEFAULT);
    CHECK_INT(x->opened, 2);       /* the first, then the authenticated one */
    CHECK_INT(x->refused_ip, 1);   /* the second from the same address */
    CHECK_INT(x->timeouts, 1);     /* the first never authenticated */
    CHECK_INT(x->authed_alive, 1); /* the authenticated one outlived 200 ms */
    CHECK_INT(x->done, 1);
    CHECK_INT(uv_loop_close(&x->loop), 0);
    close(a);
    close(b);
    close(x->fd);
    free(x);
}

int main(void)
{
    test_fake_bridge();
    test_layer();
    test_admission();
    return check_summary("test_conn");
}
