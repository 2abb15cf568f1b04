#define _GNU_SOURCE 1 /* memmem */
/* The viewer's bridge-facing API (net/viewer.h) in one process: a daemon's
 * loop with a second HTTP server of our own, fed synthetic frames of nine
 * avatars at 500 Hz and transition events, read by WebSocket clients on a
 * thread.  Checked: the hello, the 60 fps throttle per avatar, eight
 * avatars shown and the ninth not, the source byte, events in order, the
 * last 20 events replayed to a late viewer, events that are not JSON
 * objects refused, the cached PN skeletons for FK, the embedded files, the
 * counters, and that NULL (HTTP off) is harmless. */
#include <arpa/inet.h>
#include <netinet/in.h>
#include <poll.h>
#include <pthread.h>
#include <stdatomic.h>
#include <sys/socket.h>
#include <time.h>
#include <unistd.h>

#include "model/runtime_api.h"
#include "net/bridge.h"
#include "net/daemon.h"
#include "net/http.h"
#include "net/viewer.h"
#include "src/proto/wsproto.h"
#include "tests/support/check.h"
#include "tests/support/play_client.h"

#define NAV 9                /* one more than the viewer shows */
#define GEN_MS 2             /* a frame of every avatar each 2 ms: 500 Hz */
#define EVENT_EVERY 25       /* ticks between events: 20 a second */

typedef struct app {
    net_bridge *b;
    net_http *h;             /* our own server, with its viewer */
    int port;
    uv_timer_t gen;
    uv_async_t stop;
    int handles;
    long ticks;
    int seq;                 /* events sent */
    atomic_int ready;        /* the server listens */
    atomic_int events_made;
    cJSON *final_status;     /* the viewer's counters at the stop */
} app;

/* ---- the loop side ----------------------------------------------------------- */

static void on_gen(uv_timer_t *t)
{
    app *a = t->data;
    a->ticks++;
    if (net_viewer_wanted(a->h)) {
        net_viewer_fk fk;
        if (net_viewer_pn_fk(a->h, 0, &fk) == 0) {
            /* A rest pose, the root moved per avatar so they stand apart. */
            float frame[180] = {0};
            for (int i = 0; i < NAV; i++) {
                frame[0] = (float)(100 * i);
                frame[1] = 95;
                frame[4] = (float)(a->ticks % 360); /* yaw, so frames differ */
                pnb_fk(fk.skel, frame, fk.pos, fk.rot);
                char name[16];
                snprintf(name, sizeof name, "Av%d", i);
                static const char *src[] = {"live", "clip", "transition"};
                net_viewer_frame(a->h, name, fk.pos, fk.parents, fk.skel->njoints, src[i % 3],
                                 uv_hrtime());
            }
        }
    }
    if (a->ticks % EVENT_EVERY == 0) {
        char ev[160];
        a->seq++;
        snprintf(ev, sizeof ev,
                 "{\"avatar\":\"Av0\",\"segment\":\"men-uchi\",\"trigger\":\"cue\","
                 "\"phase\":0,\"connector_ms\":1.5,\"seq\":%d}", a->seq);
        net_viewer_event(a->h, ev);
        /* Not objects: refused with a log line, never sent (the client
         * would see a gap in seq). */
        if (a->seq <= 2) {
            net_viewer_event(a->h, "not json");
            net_viewer_event(a->h, "[1,2]");
        }
        atomic_store(&a->events_made, a->seq);
    }
}

static void on_handle_closed(uv_handle_t *hd)
{
    app *a = hd->data;
    a->handles--;
}

static void on_stop_async(uv_async_t *as)
{
    app *a = as->data;
    net_bridge_stop(a->b);
}

static void on_ready(void *user, net_bridge *b)
{
    app *a = user;
    a->b = b;
    /* The client thread stops the loop through this. */
    uv_async_init(net_bridge_loop(b), &a->stop, on_stop_async);
    a->stop.data = a;
    a->handles++;
    pnb_endpoint ep;
    memset(&ep, 0, sizeof ep);
    ep.enabled = 1;
    snprintf(ep.host, sizeof ep.host, "127.0.0.1");
    ep.port = a->port;
    pnb_err err = {0};
    net_bridge_api api = net_bridge_api_of(b);
    if (net_http_start(&a->h, net_bridge_loop(b), &api, &ep, NULL, &err) != 0) {
        fprintf(stderr, "cannot start the HTTP server: %s\n", err.msg);
        net_bridge_stop(b);
        return;
    }
    uv_timer_init(net_bridge_loop(b), &a->gen);
    a->gen.data = a;
    uv_timer_start(&a->gen, on_gen, GEN_MS, GEN_MS);
    a->handles++;
    atomic_store(&a->ready, 1);
}

static void on_stop(void *user)
{
    app *a = user;
    if (a->handles > 0 && !uv_is_closing((uv_handle_t *)&a->stop))
        uv_close((uv_handle_t *)&a->stop, on_handle_closed);
    if (!a->h) return;
    a->final_status = net_viewer_status_json(a->h);
    uv_close((uv_handle_t *)&a->gen, on_handle_closed);
    net_http_close(a->h, NULL, NULL);
    a->h = NULL;
}

/* ---- a blocking WebSocket client, on the test thread ----------------------------- */

typedef struct wsc {
    int fd;
    size_t len;
    uint8_t buf[1 << 18];
} wsc;

static int wsc_fill(wsc *c, int timeout_ms)
{
    struct pollfd p = {c->fd, POLLIN, 0};
    if (poll(&p, 1, timeout_ms) <= 0) return -1;
    if (c->len == sizeof c->buf) return -1;
    ssize_t n = recv(c->fd, c->buf + c->len, sizeof c->buf - c->len, 0);
    if (n <= 0) return -1;
    c->len += (size_t)n;
    return 0;
}

static int wsc_open(wsc *c, int port)
{
    memset(c, 0, sizeof *c);
    c->fd = socket(AF_INET, SOCK_STREAM, 0);
    struct sockaddr_in a;
    memset(&a, 0, sizeof a);
    a.sin_family = AF_INET;
    a.sin_port = htons((uint16_t)port);
    a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    if (connect(c->fd, (struct sockaddr *)&a, sizeof a) != 0) return -1;
    char req[256];
    int n = snprintf(req, sizeof req,
                     "GET /ws HTTP/1.1\r\nHost: 127.0.0.1:%d\r\nUpgrade: websocket\r\n"
                     "Connection: Upgrade\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n"
                     "Sec-WebSocket-Version: 13\r\n\r\n", port);
    if (send(c->fd, req, (size_t)n, 0) != n) return -1;
    for (;;) {
        uint8_t *end = memmem(c->buf, c->len, "\r\n\r\n", 4);
        if (end) {
            size_t head = (size_t)(end - c->buf) + 4;
            int ok = strncmp((char *)c->buf, "HTTP/1.1 101 ", 13) == 0 &&
                     memmem(c->buf, head, "s3pPLMBiTxaQ9kYGzzhZRbK+xOo=", 28) != NULL;
            memmove(c->buf, c->buf + head, c->len - head);
            c->len -= head;
            return ok ? 0 : -1;
        }
        if (wsc_fill(c, 5000) != 0) return -1;
    }
}

/* The next server frame: opcode, payload copied to out (cap bytes).
 * Returns the payload length, or -1 on timeout or close. */
static long wsc_next(wsc *c, int *op, uint8_t *out, size_t cap, int timeout_ms)
{
    for (;;) {
        if (c->len >= 2) {
            size_t n = c->buf[1] & 0x7F, at = 2;
            if (n == 126 && c->len >= 4) {
                n = (size_t)c->buf[2] << 8 | c->buf[3];
                at = 4;
            } else if (n == 126) {
                at = 0;
            }
            if (n == 127) return -1; /* nothing here is that large */
            if (at && c->len >= at + n) {
                *op = c->buf[0] & 0x0F;
                size_t k = n < cap ? n : cap;
                memcpy(out, c->buf + at, k);
                memmove(c->buf, c->buf + at + n, c->len - at - n);
                c->len -= at + n;
                return (long)k;
            }
        }
        if (wsc_fill(c, timeout_ms) != 0) return -1;
    }
}

static double now_s(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + (double)ts.tv_nsec * 1e-9;
}

static int event_seq(const uint8_t *p, long n)
{
    char text[512];
    snprintf(text, sizeof text, "%.*s", (int)n, (const char *)p);
    cJSON *o = cJSON_Parse(text);
    cJSON *d = cJSON_GetObjectItemCaseSensitive(o, "data");
    cJSON *t = cJSON_GetObjectItemCaseSensitive(o, "type");
    cJSON *s = cJSON_GetObjectItemCaseSensitive(d, "seq");
    int seq = cJSON_IsString(t) && strcmp(t->valuestring, "transition") == 0 && cJSON_IsNumber(s)
                  ? s->valueint : -1;
    cJSON_Delete(o);
    return seq;
}

static void *client_main(void *arg)
{
    app *a = arg;
    for (int i = 0; i < 500 && !atomic_load(&a->ready); i++) usleep(10000);
    if (!atomic_load(&a->ready)) {
        CHECK_MSG(0, "the server never started");
        return NULL; /* the daemon stops by itself then */
    }
    static wsc c1, c2;
    static uint8_t p[1 << 16];
    int op = 0;
    CHECK(wsc_open(&c1, a->port) == 0);
    long n = wsc_next(&c1, &op, p, sizeof p, 5000);
    CHECK_INT(op, PNB_WS_OP_TEXT);
    CHECK_MSG(n > 0 && memmem(p, (size_t)n, "\"type\":\"hello\"", 14), "hello first");

    /* Two seconds of frames and events. */
    long frames[NAV + 1] = {0};
    int src_ok = 1, bad = 0, last_seq = -1, seq_gaps = 0, nevents = 0;
    double t0 = now_s(), first[NAV] = {0}, last[NAV] = {0};
    while (now_s() - t0 < 2.0) {
        n = wsc_next(&c1, &op, p, sizeof p, 2000);
        if (n < 0) break;
        if (op == PNB_WS_OP_TEXT) {
            int s = event_seq(p, n);
            if (s < 0) bad++;
            if (last_seq >= 0 && s != last_seq + 1) seq_gaps++;
            last_seq = s;
            nevents++;
            continue;
        }
        if (op != PNB_WS_OP_BINARY) continue;
        if (n < 13 || p[0] != 1) {
            bad++;
            continue;
        }
        int nl = p[12], av = -1;
        if (nl == 3 && p[13] == 'A' && p[14] == 'v') av = p[15] - '0';
        int nj = p[2] | p[3] << 8;
        if (av < 0 || av > NAV || nj != 59 || n != 13 + nl + 14 * nj) {
            bad++;
            continue;
        }
        if (p[1] != (uint8_t)(av % 3 == 0 ? 0 : av % 3 == 1 ? 2 : 1)) src_ok = 0;
        if (!frames[av]) first[av] = now_s();
        last[av] = now_s();
        frames[av]++;
    }
    CHECK_INT(bad, 0);
    CHECK_MSG(src_ok, "the source byte follows the source given");
    for (int i = 0; i < NAV - 1; i++) {
        double span = last[i] - first[i];
        double rate = frames[i] > 1 && span > 0 ? (double)(frames[i] - 1) / span : 0;
        /* 500 Hz in, at most 60 out, and not starved. */
        CHECK_MSG(rate >= 50 && rate <= 61, "Av%d: %.1f frames/s (%ld)", i, rate, frames[i]);
    }
    CHECK_MSG(frames[NAV - 1] == 0, "the ninth avatar is not shown (%ld frames)", frames[NAV - 1]);
    CHECK_MSG(nevents >= 30, "events arrive: %d in 2 s", nevents);
    CHECK_INT(seq_gaps, 0);

    /* A late viewer gets the last 20 events after its hello, in order. */
    CHECK(wsc_open(&c2, a->port) == 0);
    n = wsc_next(&c2, &op, p, sizeof p, 5000);
    CHECK_MSG(n > 0 && memmem(p, (size_t)n, "\"type\":\"hello\"", 14), "late viewer: hello");
    int made = atomic_load(&a->events_made), replay = 0, prev = -1, in_order = 1;
    while (replay < 20) {
        n = wsc_next(&c2, &op, p, sizeof p, 2000);
        if (n < 0 || op != PNB_WS_OP_TEXT) break;
        int s = event_seq(p, n);
        if (prev >= 0 && s != prev + 1) in_order = 0;
        prev = s;
        replay++;
    }
    CHECK_INT(replay, 20);
    CHECK_MSG(in_order, "replayed events in order");
    CHECK_MSG(prev >= made - 1, "the replay ends at the newest (%d, %d made)", prev, made);
    close(c2.fd);
    close(c1.fd);
    usleep(100000);
    uv_async_send(&a->stop);
    return NULL;
}

/* ---- without the loop ---------------------------------------------------------------- */

static void test_static(void)
{
    /* HTTP off: every call is harmless. */
    CHECK_INT(net_viewer_wanted(NULL), 0);
    net_viewer_fk fk;
    CHECK_INT(net_viewer_pn_fk(NULL, 0, &fk), -1);
    pnb_vec3 pos[1] = {{0, 0, 0}};
    int par[1] = {-1};
    net_viewer_frame(NULL, "A", pos, par, 1, "live", 0);
    net_viewer_event(NULL, "{}");
    CHECK(net_viewer_status_json(NULL) == NULL);

    /* The embedded files. */
    const net_www_asset *idx = net_viewer_asset("/");
    CHECK(idx && strcmp(idx->path, "/index.html") == 0);
    CHECK(idx && strncmp(idx->content_type, "text/html", 9) == 0);
    CHECK(idx && idx->len > 100 && memmem(idx->data, idx->len, "id=\"up-state\"", 13));
    const net_www_asset *js = net_viewer_asset("/viewer.js");
    CHECK(js && strncmp(js->content_type, "text/javascript", 15) == 0);
    CHECK(js && js->data[js->len] == 0); /* the generator's trailing NUL, outside len */
    CHECK(net_viewer_asset("/viewer.css") != NULL);
    CHECK(net_viewer_asset("/nope") == NULL);
    CHECK(net_viewer_asset("index.html") == NULL);
    CHECK(net_viewer_asset(NULL) == NULL);
}

int main(void)
{
    test_static();
    static app a;
    a.port = pc_free_port(NULL);
    int up_port = pc_free_port(NULL);
    pc_release_ports();
    CHECK(a.port > 0);
    pnb_config cfg;
    pnb_config_defaults(&cfg);
    pnb_err err = {0};
    char up[32];
    snprintf(up, sizeof up, "127.0.0.1:%d", up_port);
    /* No upstream on purpose: the frames come from the test's timer. */
    CHECK(pnb_config_set(&cfg, "upstream", up, &err) == 0);
    CHECK(pnb_config_set(&cfg, "listen", "off", &err) == 0);
    CHECK(pnb_config_set(&cfg, "control", "off", &err) == 0);
    CHECK(pnb_config_set(&cfg, "http", "off", &err) == 0);
    if (err.msg[0]) fprintf(stderr, "config: %s\n", err.msg);

    net_daemon_hooks hooks;
    memset(&hooks, 0, sizeof hooks);
    hooks.user = &a;
    hooks.connector = &nn_connector_api;
    hooks.on_ready = on_ready;
    hooks.on_stop = on_stop;
    pthread_t th;
    int started = pthread_create(&th, NULL, client_main, &a) == 0;
    CHECK(started);
    int rc2 = net_daemon_run(&cfg, &hooks, &err);
    CHECK_MSG(rc2 == 0, "the daemon ran: %s", err.msg);
    if (started) pthread_join(th, NULL);

    cJSON *st = a.final_status;
    CHECK(st != NULL);
    double sent = cJSON_GetNumberValue(cJSON_GetObjectItemCaseSensitive(st, "frames_sent"));
    double thr = cJSON_GetNumberValue(cJSON_GetObjectItemCaseSensitive(st, "frames_throttled"));
    double acc = cJSON_GetNumberValue(cJSON_GetObjectItemCaseSensitive(st, "accepted"));
    CHECK_MSG(sent > 500 && thr > 3 * sent, "frames sent %g, throttled %g", sent, thr);
    CHECK_MSG(acc == 2, "viewers accepted: %g", acc);
    cJSON_Delete(st);
    return check_summary("test_viewer_api");
}
