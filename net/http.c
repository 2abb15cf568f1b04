/* The HTTP server (DESIGN §7): GET and HEAD of /status, /metrics, /healthz,
 * the viewer page (/ and its files, embedded from net/www/), and the
 * viewer's WebSocket at /ws, on the daemon's loop.  Request heads are parsed
 * by src/httpreq.c, WebSocket handshakes checked by src/wsproto.c.
 *
 * Behaviour:
 * - HTTP/1.1 keep-alive (and HTTP/1.0 with "Connection: keep-alive"); the
 *   response says "Connection: close" and the server closes after it when
 *   the client asked so, the request was bad, or it carried a body (bodies
 *   are not read: GET needs none);
 * - pipelined requests are answered in order, one at a time: reading
 *   stops while a response is written;
 * - another method gets 405 with "Allow: GET, HEAD"; an unknown path 404;
 *   a malformed head 400 (505 for another HTTP version); a head over
 *   PNB_HTTP_HEAD_MAX bytes 431 (414 for the request line), then a close;
 * - at most HTTP_MAX_CONNS connections; the next gets 503 and a close;
 * - a head not complete within HTTP_HEAD_TIMEOUT_MS of the connection (or
 *   of the previous response) gets 408 and a close, so slow senders
 *   (slowloris) cannot hold connections; a response not written within
 *   HTTP_WRITE_TIMEOUT_MS closes the connection.  PNB_HTTP_HEAD_TIMEOUT_MS
 *   in the environment, read at start, overrides the first, for tests.
 * Closing after a response shuts down the sending side and discards input
 * until the peer closes (at most HTTP_LINGER_MS), so the response is not
 * lost to a RST caused by unread input.
 *
 * /ws: a valid upgrade gets 101 and the connection leaves HTTP: its bytes
 * go to net/ws.c from then on (the socket stays this file's); a bad
 * handshake gets 400 with the reason, a full viewer list 503.
 */
#include "net/bridge.h"

#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "net/listen.h"
#include "net/viewer.h"
#include "net/ws.h"
#include "src/proto/httpreq.h"
#include "src/proto/wsproto.h"

#define HTTP_MAX_CONNS 64
#define HTTP_HEAD_TIMEOUT_MS 10000u
#define HTTP_WRITE_TIMEOUT_MS 10000u
#define HTTP_LINGER_MS 2000u
#define HTTP_READ_BUF 4096

enum { PH_HEAD = 0, PH_WRITE = 1, PH_LINGER = 2, PH_WS = 3 };

typedef struct hconn {
    uv_tcp_t tcp;              /* freed once both handles are closed */
    uv_timer_t timer;          /* the deadline of the current phase */
    uv_write_t wreq;
    uv_shutdown_t sreq;
    net_http *srv;
    struct hconn *prev, *next;
    int phase;
    int keep;                  /* keep the connection after this response */
    int closing, shut, eof, reading;
    int handles;
    int upgrade;               /* the response in flight is a 101 for /ws */
    net_ws_conn *ws;           /* after the upgrade; freed with the connection */
    char *body;                /* a large response body in flight (malloc'd), or NULL */
    char *pending;             /* bytes read after a head, for the next request */
    size_t pending_len;
    unsigned long long requests;
    char peer[64];
    char out[2048];            /* the response head in flight, and a small body */
    char rbuf[HTTP_READ_BUF];
    pnb_httpreq req;
} hconn;

struct net_http {
    net_bridge *b;
    uv_loop_t *loop;
    uv_tcp_t listener;
    int listener_open;
    char addr[96];
    uint64_t head_timeout_ms;
    hconn *conns;
    size_t nactive;
    int refusing;
    int closing;
    net_viewer *viewer;        /* NULL when out of memory at start, or closing */
    int upgrading;             /* 101s in flight: they hold a viewer's place */
    int viewer_open;           /* the viewer is still closing */
    void (*done)(void *arg);
    void *done_arg;
};

/* ---- closing ----------------------------------------------------------- */

static void http_check_done(net_http *h)
{
    if (!h->closing || h->listener_open || h->conns || h->refusing || h->viewer_open) return;
    void (*done)(void *) = h->done;
    void *arg = h->done_arg;
    free(h);
    if (done) done(arg);
}

static void on_listener_closed(uv_handle_t *hd)
{
    net_http *h = hd->data;
    h->listener_open = 0;
    http_check_done(h);
}

static void on_conn_handle_closed(uv_handle_t *hd)
{
    hconn *c = hd->data;
    if (--c->handles > 0) return;
    net_http *h = c->srv;
    net_ws_conn_free(c->ws);
    free(c->body);
    free(c->pending);
    if (c->prev) c->prev->next = c->next;
    else h->conns = c->next;
    if (c->next) c->next->prev = c->prev;
    free(c);
    http_check_done(h);
}

static void conn_close(hconn *c, pnb_log_level level, const char *why)
{
    if (c->closing) return;
    c->closing = 1;
    net_http *h = c->srv;
    h->nactive--;
    if (c->upgrade) h->upgrading--; /* its 101 never finished */
    c->upgrade = 0;
    net_ws_conn_detach(c->ws);
    if (why) net_bridge_log(h->b, level, "http: %s %s", c->peer, why);
    uv_close((uv_handle_t *)&c->tcp, on_conn_handle_closed);
    uv_close((uv_handle_t *)&c->timer, on_conn_handle_closed);
}

static void respond(hconn *c, int status, const char *ctype, const char *text, char *body,
                    size_t blen, int head_only, const char *extra);
static void start_reading(hconn *c);
static void become_ws(hconn *c);
static void write_out(hconn *c, size_t n, const char *body, size_t blen);
static void feed(hconn *c, const char *data, size_t len);

static void on_timer(uv_timer_t *t)
{
    hconn *c = t->data;
    if (c->phase == PH_HEAD && c->req.head_len > 0) {
        /* Part of a head came, the rest did not: tell the client why. */
        c->keep = 0;
        net_bridge_log(c->srv->b, PNB_LOG_INFO, "http: %s: request head timed out", c->peer);
        respond(c, 408, "text/plain; charset=utf-8", "request timeout\n", NULL, 16, 0, NULL);
        return;
    }
    conn_close(c, PNB_LOG_DEBUG,
               c->phase == PH_WRITE ? "closed: write timed out" : "closed");
}

static void on_shutdown(uv_shutdown_t *req, int status)
{
    hconn *c = pnb_container_of(req, hconn, sreq);
    if (c->closing) return;
    if (status < 0 || c->eof) conn_close(c, PNB_LOG_DEBUG, NULL);
}

/* After the last response: our FIN, then input discarded until the peer's. */
static void conn_finish(hconn *c)
{
    if (c->shut || c->closing) return;
    c->shut = 1;
    c->phase = PH_LINGER;
    uv_timer_start(&c->timer, on_timer, HTTP_LINGER_MS, 0);
    if (uv_shutdown(&c->sreq, (uv_stream_t *)&c->tcp, on_shutdown) < 0) {
        conn_close(c, PNB_LOG_DEBUG, NULL);
        return;
    }
    start_reading(c);
}

/* ---- WebSocket --------------------------------------------------------- */

/* net/ws.c asks to end the connection: after a close handshake with our FIN
 * and a linger, else at once. */
static void ws_end(void *owner, int graceful)
{
    hconn *c = owner;
    net_ws_conn_detach(c->ws);
    if (graceful) conn_finish(c);
    else conn_close(c, PNB_LOG_DEBUG, NULL);
}

/* The 101 is out: the connection is a viewer client from now on. */
static void become_ws(hconn *c)
{
    net_http *h = c->srv;
    c->upgrade = 0;
    h->upgrading--;
    c->keep = 0;
    c->phase = PH_WS;
    uv_timer_stop(&c->timer);
    if (c->eof) {
        conn_close(c, PNB_LOG_DEBUG, "closed: gone before the upgrade");
        return;
    }
    c->ws = h->viewer ? net_ws_conn_open(net_viewer_hub(h->viewer), (uv_stream_t *)&c->tcp,
                                         c->peer, ws_end, c)
                      : NULL;
    if (!c->ws) {
        conn_close(c, PNB_LOG_WARN, "closed: no room for another viewer");
        return;
    }
    /* Frames the client sent right behind its handshake. */
    char *p = c->pending;
    size_t n = c->pending_len;
    c->pending = NULL;
    c->pending_len = 0;
    if (n) net_ws_conn_read(c->ws, p, n);
    free(p);
    if (!c->closing) start_reading(c);
}

/* ---- requests ---------------------------------------------------------- */

static void on_write(uv_write_t *req, int status)
{
    hconn *c = pnb_container_of(req, hconn, wreq);
    free(c->body);
    c->body = NULL;
    if (c->closing) return;
    if (status < 0) {
        conn_close(c, PNB_LOG_DEBUG, "closed: write failed");
        return;
    }
    if (c->upgrade) {
        become_ws(c);
        return;
    }
    if (!c->keep) {
        conn_finish(c);
        return;
    }
    /* Ready for the next request, from what was read already, then from
     * the socket. */
    pnb_httpreq_init(&c->req, 0);
    c->phase = PH_HEAD;
    uv_timer_start(&c->timer, on_timer, c->srv->head_timeout_ms, 0);
    char *p = c->pending;
    size_t n = c->pending_len;
    c->pending = NULL;
    c->pending_len = 0;
    if (n) feed(c, p, n);
    free(p);
    if (!c->closing && c->phase == PH_HEAD) start_reading(c);
}

static void imf_date(char *buf, size_t cap)
{
    static const char *days[] = {"Sun", "Mon", "Tue", "Wed", "Thu", "Fri", "Sat"};
    static const char *months[] = {"Jan", "Feb", "Mar", "Apr", "May", "Jun",
                                   "Jul", "Aug", "Sep", "Oct", "Nov", "Dec"};
    time_t now = time(NULL);
    struct tm tm;
    gmtime_r(&now, &tm);
    snprintf(buf, cap, "%s, %02d %s %04d %02d:%02d:%02d GMT", days[tm.tm_wday % 7], tm.tm_mday,
             months[tm.tm_mon % 12], tm.tm_year + 1900, tm.tm_hour, tm.tm_min, tm.tm_sec);
}

/* Writes one response: a body given as text is copied after the head when
 * it fits there, else written from where it is (it must then be static,
 * like the embedded viewer files); a large one given as body (malloc'd) is
 * taken and freed after the write; head_only leaves the body out (HEAD).
 * Reading pauses until the write is done: requests are answered one at a
 * time. */
static void respond(hconn *c, int status, const char *ctype, const char *text, char *body,
                    size_t blen, int head_only, const char *extra)
{
    char date[64];
    imf_date(date, sizeof date);
    int hn = snprintf(c->out, sizeof c->out,
                      "HTTP/1.1 %d %s\r\nServer: pnbridge/%s\r\nDate: %s\r\n"
                      "Content-Type: %s\r\nContent-Length: %zu\r\nCache-Control: no-store\r\n"
                      "X-Content-Type-Options: nosniff\r\n%sConnection: %s\r\n\r\n",
                      status, pnb_http_reason(status), PNB_VERSION, date, ctype, blen,
                      extra ? extra : "", c->keep ? "keep-alive" : "close");
    size_t n = hn > 0 && (size_t)hn < sizeof c->out ? (size_t)hn : 0;
    const char *second = NULL;
    if (text && !head_only) {
        if (blen <= sizeof c->out - n) {
            memcpy(c->out + n, text, blen);
            n += blen;
        } else {
            second = text;
        }
    }
    c->body = body;
    if (body && !head_only) second = body;
    write_out(c, n, second, blen);
}

/* Writes c->out[0..n) and then body[0..blen) when body is not NULL. */
static void write_out(hconn *c, size_t n, const char *body, size_t blen)
{
    if (c->reading) {
        uv_read_stop((uv_stream_t *)&c->tcp);
        c->reading = 0;
    }
    c->phase = PH_WRITE;
    uv_timer_start(&c->timer, on_timer, HTTP_WRITE_TIMEOUT_MS, 0);
    /* libuv only reads a write's buffers; uv_buf_t just lacks the const. */
    uv_buf_t bufs[2] = {uv_buf_init(c->out, (unsigned)n),
                        uv_buf_init((char *)(uintptr_t)body, (unsigned)blen)};
    unsigned nb = body && blen ? 2 : 1;
    int rc = uv_write(&c->wreq, (uv_stream_t *)&c->tcp, bufs, nb, on_write);
    if (rc < 0) {
        free(c->body);
        c->body = NULL;
        conn_close(c, PNB_LOG_DEBUG, "closed: write failed");
    }
}

static void respond_text(hconn *c, int status, const char *text, const char *extra)
{
    respond(c, status, "text/plain; charset=utf-8", text, NULL, strlen(text),
            c->req.method && strcmp(c->req.method, "HEAD") == 0, extra);
}

/* GET /ws: 101 and the connection becomes a viewer client (once the 101
 * is written), or 400 with the reason, or 503 when the viewers are full. */
static void serve_upgrade(hconn *c)
{
    net_http *h = c->srv;
    const char *why = NULL;
    int n = pnb_ws_handshake(&c->req, c->out, sizeof c->out, &why);
    if (n < 0) {
        c->keep = 0;
        net_bridge_log(h->b, PNB_LOG_INFO, "http: %s: bad WebSocket handshake: %s", c->peer,
                       why);
        char text[128];
        snprintf(text, sizeof text, "%s\n", why);
        respond(c, 400, "text/plain; charset=utf-8", text, NULL, strlen(text), 0,
                strstr(why, "Version") ? "Sec-WebSocket-Version: 13\r\n" : NULL);
        return;
    }
    if (!h->viewer || net_ws_full(net_viewer_hub(h->viewer)) ||
        net_ws_count(net_viewer_hub(h->viewer)) + h->upgrading >= NET_WS_MAX_CLIENTS) {
        c->keep = 0;
        net_bridge_log(h->b, PNB_LOG_WARN, "http: %s: viewer refused: %d viewers already",
                       c->peer, NET_WS_MAX_CLIENTS);
        respond_text(c, 503, "too many viewers\n", "Retry-After: 5\r\n");
        return;
    }
    c->upgrade = 1;
    h->upgrading++;
    write_out(c, (size_t)n, NULL, 0);
}

static void serve(hconn *c)
{
    net_http *h = c->srv;
    const pnb_httpreq *r = &c->req;
    const net_www_asset *asset;
    c->requests++;
    int head = strcmp(r->method, "HEAD") == 0;
    if (!head && strcmp(r->method, "GET") != 0) {
        net_bridge_log(h->b, PNB_LOG_DEBUG, "http: %s: %s %s: 405", c->peer, r->method, r->path);
        respond_text(c, 405, "method not allowed\n", "Allow: GET, HEAD\r\n");
        return;
    }
    net_bridge_log(h->b, PNB_LOG_DEBUG, "http: %s: %s %s", c->peer, r->method, r->path);
    if (strcmp(r->path, "/status") == 0) {
        cJSON *o = net_bridge_status_json(h->b);
        char *text = o ? cJSON_Print(o) : NULL;
        cJSON_Delete(o);
        size_t n = text ? strlen(text) : 0;
        char *body = text ? malloc(n + 2) : NULL;
        if (!body) {
            cJSON_free(text);
            respond_text(c, 500, "out of memory\n", NULL);
            return;
        }
        memcpy(body, text, n);
        body[n] = '\n';
        body[n + 1] = '\0';
        cJSON_free(text);
        respond(c, 200, "application/json", NULL, body, n + 1, head, NULL);
    } else if (strcmp(r->path, "/metrics") == 0) {
        char *text = net_bridge_metrics_text(h->b);
        if (!text) {
            respond_text(c, 500, "out of memory\n", NULL);
            return;
        }
        respond(c, 200, "text/plain; version=0.0.4; charset=utf-8", NULL, text, strlen(text),
                head, NULL);
    } else if (strcmp(r->path, "/healthz") == 0) {
        respond_text(c, 200, "ok\n", NULL);
    } else if (strcmp(r->path, "/ws") == 0) {
        serve_upgrade(c);
    } else if ((asset = net_viewer_asset(r->path)) != NULL) {
        respond(c, 200, asset->content_type, (const char *)asset->data, NULL, asset->len, head,
                NULL);
    } else {
        respond_text(c, 404, "not found\n", NULL);
    }
}

/* Parses what came; answers a complete or a bad head.  Bytes after a head
 * are kept for the next request; reading pauses while a response is out. */
static void feed(hconn *c, const char *data, size_t len)
{
    size_t used = 0;
    pnb_http_result res = pnb_httpreq_feed(&c->req, data, len, &used);
    if (res == PNB_HTTP_NEED_MORE) return;
    if (res != PNB_HTTP_COMPLETE) {
        c->keep = 0;
        net_bridge_log(c->srv->b, PNB_LOG_INFO, "http: %s: bad request: %s (%d)", c->peer,
                       c->req.error, c->req.error_status);
        char text[96];
        snprintf(text, sizeof text, "%s\n", c->req.error);
        respond(c, c->req.error_status, "text/plain; charset=utf-8", text, NULL, strlen(text), 0,
                NULL);
        return;
    }
    c->keep = pnb_httpreq_keep_alive(&c->req) && pnb_httpreq_has_body(&c->req) == 0 && !c->eof;
    if (c->keep && used < len) {
        c->pending = malloc(len - used);
        if (!c->pending) c->keep = 0;
        else {
            memcpy(c->pending, data + used, len - used);
            c->pending_len = len - used;
        }
    }
    serve(c);
}

static void on_alloc(uv_handle_t *hd, size_t suggested, uv_buf_t *buf)
{
    hconn *c = hd->data;
    (void)suggested;
    *buf = uv_buf_init(c->rbuf, sizeof c->rbuf);
}

static void on_read(uv_stream_t *st, ssize_t nread, const uv_buf_t *buf)
{
    hconn *c = st->data;
    if (c->closing) return;
    if (nread < 0) {
        c->eof = 1;
        uv_read_stop(st);
        c->reading = 0;
        if (c->phase == PH_WS) {
            conn_close(c, PNB_LOG_DEBUG, nread == UV_EOF ? NULL : "closed: read failed");
            return;
        }
        /* EOF before a whole head, or after the last response: done.  A
         * response being written still goes out (keep is off now). */
        if (c->phase == PH_WRITE) c->keep = 0;
        else conn_close(c, PNB_LOG_DEBUG, nread == UV_EOF ? NULL : "closed: read failed");
        return;
    }
    if (nread == 0 || c->phase == PH_LINGER) return; /* lingering: discard */
    if (c->phase == PH_WS) net_ws_conn_read(c->ws, buf->base, (size_t)nread);
    else feed(c, buf->base, (size_t)nread);
}

static void start_reading(hconn *c)
{
    if (c->reading || c->eof || c->closing) return;
    int rc = uv_read_start((uv_stream_t *)&c->tcp, on_alloc, on_read);
    if (rc < 0) conn_close(c, PNB_LOG_DEBUG, "closed: cannot read");
    else c->reading = 1;
}

/* ---- accepting --------------------------------------------------------- */

typedef struct refused {
    uv_tcp_t tcp;
    net_http *srv;
} refused;

static void on_refused_closed(uv_handle_t *hd)
{
    refused *r = hd->data;
    net_http *h = r->srv;
    free(r);
    h->refusing--;
    http_check_done(h);
}

static void refuse(net_http *h, uv_stream_t *server)
{
    static char busy[] = "HTTP/1.1 503 Service Unavailable\r\nContent-Type: text/plain\r\n"
                         "Content-Length: 5\r\nConnection: close\r\nRetry-After: 1\r\n\r\nbusy\n";
    refused *r = calloc(1, sizeof *r);
    if (!r) return;
    r->srv = h;
    if (uv_tcp_init(h->loop, &r->tcp) < 0) {
        free(r);
        return;
    }
    r->tcp.data = r;
    h->refusing++;
    if (uv_accept(server, (uv_stream_t *)&r->tcp) == 0) {
        char peer[64];
        net_peer_name(&r->tcp, peer, sizeof peer);
        net_bridge_log(h->b, PNB_LOG_WARN, "http: %s refused: %d connections already", peer,
                       HTTP_MAX_CONNS);
        uv_buf_t b = uv_buf_init(busy, sizeof busy - 1);
        (void)uv_try_write((uv_stream_t *)&r->tcp, &b, 1);
    }
    uv_close((uv_handle_t *)&r->tcp, on_refused_closed);
}

static void on_connection(uv_stream_t *server, int status)
{
    net_http *h = server->data;
    if (status < 0) {
        net_bridge_log(h->b, PNB_LOG_WARN, "http: accept failed: %s", uv_strerror(status));
        return;
    }
    if (h->closing) return;
    if (h->nactive >= HTTP_MAX_CONNS) {
        refuse(h, server);
        return;
    }
    hconn *c = calloc(1, sizeof *c);
    if (!c) {
        net_bridge_log(h->b, PNB_LOG_ERROR, "http: accept failed: out of memory");
        return;
    }
    c->srv = h;
    if (uv_tcp_init(h->loop, &c->tcp) < 0) {
        free(c);
        return;
    }
    c->tcp.data = c;
    c->timer.data = c;
    uv_timer_init(h->loop, &c->timer);
    c->handles = 2;
    c->next = h->conns;
    if (h->conns) h->conns->prev = c;
    h->conns = c;
    h->nactive++;
    if (uv_accept(server, (uv_stream_t *)&c->tcp) < 0) {
        conn_close(c, PNB_LOG_WARN, "accept failed");
        return;
    }
    net_peer_name(&c->tcp, c->peer, sizeof c->peer);
    pnb_httpreq_init(&c->req, 0);
    c->phase = PH_HEAD;
    uv_timer_start(&c->timer, on_timer, h->head_timeout_ms, 0);
    start_reading(c);
}

/* ---- start and close --------------------------------------------------- */

static void on_failed_listener_closed(uv_handle_t *hd)
{
    free(hd->data);
}

int net_http_start(net_http **out, net_bridge *b, const pnb_endpoint *ep, pnb_err *err)
{
    *out = NULL;
    if (!ep->enabled) return 0;
    net_http *h = calloc(1, sizeof *h);
    if (!h) return pnb_err_set(err, "out of memory");
    h->b = b;
    h->loop = net_bridge_loop(b);
    h->head_timeout_ms = net_env_ms("PNB_HTTP_HEAD_TIMEOUT_MS", HTTP_HEAD_TIMEOUT_MS);
    h->listener.data = h;
    int inited = 0;
    if (net_listen_tcp(h->loop, &h->listener, ep->host, ep->port, on_connection, h->addr,
                       sizeof h->addr, &inited, err) < 0) {
        pnb_err_prefix(err, "HTTP server");
        if (inited) uv_close((uv_handle_t *)&h->listener, on_failed_listener_closed);
        else free(h);
        return -1;
    }
    h->listener_open = 1;
    net_bridge_log(b, PNB_LOG_INFO, "http: listening on http://%s/", h->addr);
    /* Without it the server still runs; /ws then answers 503. */
    h->viewer = net_viewer_new(b);
    if (!h->viewer) net_bridge_log(b, PNB_LOG_ERROR, "http: viewer not started: out of memory");
    *out = h;
    return 0;
}

static void on_viewer_closed(void *arg)
{
    net_http *h = arg;
    h->viewer_open = 0;
    http_check_done(h);
}

net_viewer *net_http_viewer(const net_http *h) { return h ? h->viewer : NULL; }

void net_http_close(net_http *h, void (*done)(void *arg), void *arg)
{
    if (!h) {
        if (done) done(arg);
        return;
    }
    if (h->closing) return;
    h->closing = 1;
    h->done = done;
    h->done_arg = arg;
    /* The viewers get their close frames before their connections close. */
    net_viewer *v = h->viewer;
    h->viewer = NULL;
    if (v) {
        h->viewer_open = 1;
        net_viewer_close(v, on_viewer_closed, h);
    }
    uv_close((uv_handle_t *)&h->listener, on_listener_closed);
    for (hconn *c = h->conns; c; c = c->next) conn_close(c, PNB_LOG_DEBUG, NULL);
    http_check_done(h);
}
