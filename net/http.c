/* The HTTP server on the connection layer: see net/http.h. */
#include "net/http.h"

#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <strings.h>
#include <time.h>

#include "net/conn.h"
#include "net/httpguard.h"
#include "net/viewer.h"
#include "net/ws.h"
#include "src/proto/apireq.h"
#include "src/proto/ctlproto.h"
#include "src/proto/httpreq.h"
#include "src/proto/wsproto.h"

#define HTTP_TICK_MS 100u
#define HTTP_READ_BUF 4096
/* /status and /metrics answered per connection in a second; more get a
 * 429.  A viewer asks once a second; a loop of requests on one connection
 * would otherwise spend the loop on building them (issue 23). */
#define HTTP_HEAVY_PER_S 10

/* A request goes HEAD, then BODY for a POST with a body, then DELAY when
 * its token was wrong, WAIT while the bridge opens a recording it asked
 * for, then WRITE; LINGER after the last response, WS after an upgrade. */
enum { PH_HEAD = 0, PH_WRITE = 1, PH_LINGER = 2, PH_WS = 3, PH_BODY = 4, PH_DELAY = 5,
       PH_WAIT = 6 };

typedef struct hconn {
    net_conn conn;             /* first: the connection layer allocates the whole */
    int phase;
    int keep;                  /* keep the connection after this response */
    int upgrade;               /* the response in flight is a 101 for /ws */
    net_ws_conn *ws;           /* after the upgrade; freed with the connection */
    char *pending;             /* bytes read after a head, for the next request */
    size_t pending_len;
    char *body;                /* a POST's body as it comes, body_need bytes */
    size_t body_len, body_need;
    unsigned bad_tokens;       /* wrong tokens on this connection */
    unsigned long long requests;
    uint64_t heavy_since_ns;   /* the second /status and /metrics are counted in */
    int heavy;
    const char *why;           /* how the coming close is logged, or NULL */
    char out[2048];            /* a response head, and a small body */
    pnb_ctl_session sess;      /* the /api request's, kept while its reply is owed */
    pnb_httpreq req;
} hconn;

struct net_http {
    net_bridge_api api;
    net_logger log;
    net_listener *l;
    uint64_t head_timeout_ms;
    net_ratelog refuse_log;
    int closing;
    net_viewer *viewer;        /* NULL when out of memory at start, or closing */
    int upgrading;             /* 101s in flight: they hold a viewer's place */
    int pending;               /* the listener and the viewer, still closing */
    net_done done;
    net_http_guard guard;
    int loopback;              /* bound to a loopback address: no token asked */
    char token[PNB_TOKEN_MAX];
    net_http_guard_rate rate_host, rate_origin, rate_token;
};

static net_http *server_of(const net_conn *c)
{
    return net_listener_user(net_conn_listener(c));
}

static void respond(hconn *c, int status, const char *ctype, const char *text, char *body,
                    size_t blen, int head_only, const char *extra);
static void feed(hconn *c, const char *data, size_t len);

/* ---- the end of a connection ---------------------------------------------- */

static void close_why(hconn *c, net_disc_reason why, const char *text)
{
    if (!c->why) c->why = text;
    net_conn_close(&c->conn, why);
}

/* After the last response: our FIN, then input discarded until the peer's. */
static void conn_finish(hconn *c)
{
    c->phase = PH_LINGER;
    net_conn_finish(&c->conn, NET_HTTP_LINGER_MS);
}

static void on_close(net_conn *conn, net_disc_reason why)
{
    hconn *c = (hconn *)conn;
    net_http *h = server_of(conn);
    if (c->upgrade) h->upgrading--; /* its 101 never finished */
    c->upgrade = 0;
    if (c->ws) net_ws_conn_closed(c->ws, why);
    else if (!c->why && why == NET_DISC_TIMEOUT) c->why = "closed: write timed out";
    if (c->why) net_log(&h->log, PNB_LOG_DEBUG, "http: %s %s", net_conn_peer(conn), c->why);
}

static void on_free(net_conn *conn)
{
    hconn *c = (hconn *)conn;
    net_ws_conn_free(c->ws);
    free(c->pending);
    free(c->body);
    pnb_ctl_session_abandon(&c->sess);
}

/* ---- WebSocket --------------------------------------------------------- */

/* net/ws.c asks to end the connection: after a close handshake with our FIN
 * and a linger, else at once. */
static void ws_end(void *owner, int graceful)
{
    hconn *c = owner;
    net_ws_conn_detach(c->ws);
    if (graceful) conn_finish(c);
    else net_conn_close(&c->conn, NET_DISC_CLOSED);
}

/* The 101 is out: the connection is a viewer client from now on. */
static void become_ws(hconn *c)
{
    net_http *h = server_of(&c->conn);
    c->upgrade = 0;
    h->upgrading--;
    c->keep = 0;
    c->phase = PH_WS;
    net_conn_set_deadline(&c->conn, 0);
    if (net_conn_eof(&c->conn)) {
        close_why(c, NET_DISC_CLOSED, "closed: gone before the upgrade");
        return;
    }
    c->ws = h->viewer ? net_ws_conn_open(net_viewer_hub(h->viewer), &c->conn, ws_end, c) : NULL;
    if (!c->ws) {
        net_log(&h->log, PNB_LOG_WARN, "http: %s closed: no room for another viewer",
                net_conn_peer(&c->conn));
        net_conn_close(&c->conn, NET_DISC_LIMIT);
        return;
    }
    /* Frames the client sent right behind its handshake. */
    char *p = c->pending;
    size_t n = c->pending_len;
    c->pending = NULL;
    c->pending_len = 0;
    if (n) net_ws_conn_read(c->ws, p, n);
    free(p);
    net_conn_read_start(&c->conn);
}

/* ---- requests ---------------------------------------------------------- */

/* A write finished and nothing waits: the response is out. */
static void on_drain(net_conn *conn)
{
    hconn *c = (hconn *)conn;
    if (c->phase == PH_WS) {
        net_ws_conn_drained(c->ws);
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
    net_conn_set_deadline(conn, server_of(conn)->head_timeout_ms);
    char *p = c->pending;
    size_t n = c->pending_len;
    c->pending = NULL;
    c->pending_len = 0;
    if (n) feed(c, p, n);
    free(p);
    if (!net_conn_is_closing(conn) && (c->phase == PH_HEAD || c->phase == PH_BODY))
        net_conn_read_start(conn);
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

/* Writes c->out[0..n) and then body (NULL: none; the reference is taken).
 * Reading pauses until the write is done: requests are answered one at a
 * time. */
static void write_out(hconn *c, size_t n, net_msg *body)
{
    net_conn_read_stop(&c->conn);
    c->phase = PH_WRITE;
    net_conn_set_deadline(&c->conn, 0);
    net_msg *head = net_msg_new(n);
    if (!head) {
        net_msg_unref(body);
        close_why(c, NET_DISC_ERROR, "closed: out of memory");
        return;
    }
    memcpy(head->data, c->out, n);
    head->len = n;
    net_conn_send(&c->conn, head);
    net_msg_unref(head);
    if (body) {
        net_conn_send(&c->conn, body);
        net_msg_unref(body);
    }
    net_conn_flush(&c->conn);
}

/* Writes one response: a body given as text is copied after the head when
 * it fits there, else written from where it is (it must then be static,
 * like the embedded viewer files); a large one given as body (malloc'd) is
 * taken and freed after the write; head_only leaves the body out (HEAD). */
static void respond(hconn *c, int status, const char *ctype, const char *text, char *body,
                    size_t blen, int head_only, const char *extra)
{
    char date[64];
    imf_date(date, sizeof date);
    int hn = snprintf(c->out, sizeof c->out,
                      "HTTP/1.1 %d %s\r\nServer: pnbridge/%s\r\nDate: %s\r\n"
                      "Content-Type: %s\r\nContent-Length: %zu\r\nCache-Control: no-store\r\n"
                      "X-Content-Type-Options: nosniff\r\nX-Frame-Options: DENY\r\n"
                      "%sConnection: %s\r\n\r\n",
                      status, pnb_http_reason(status), PNB_VERSION, date, ctype, blen,
                      extra ? extra : "", c->keep ? "keep-alive" : "close");
    size_t n = hn > 0 && (size_t)hn < sizeof c->out ? (size_t)hn : 0;
    net_msg *second = NULL;
    if (text && !head_only) {
        if (blen <= sizeof c->out - n) {
            memcpy(c->out + n, text, blen);
            n += blen;
        } else if (!(second = net_msg_static(text, blen))) {
            free(body);
            close_why(c, NET_DISC_ERROR, "closed: out of memory");
            return;
        }
    }
    if (body && !head_only) {
        if (!(second = net_msg_take(body, blen))) {
            close_why(c, NET_DISC_ERROR, "closed: out of memory");
            return;
        }
    } else {
        free(body);
    }
    write_out(c, n, second);
}

static void respond_text(hconn *c, int status, const char *text, const char *extra)
{
    respond(c, status, "text/plain; charset=utf-8", text, NULL, strlen(text),
            c->req.method && strcmp(c->req.method, "HEAD") == 0, extra);
}

/* A control-channel error line ({"ok":false,"error":msg}) as the body. */
static void respond_json_error(hconn *c, int status, const char *msg, const char *extra)
{
    size_t n = 0;
    char *line = pnb_ctl_error_line(msg, &n);
    if (!line) {
        close_why(c, NET_DISC_ERROR, "closed: out of memory");
        return;
    }
    respond(c, status, "application/json", NULL, line, n, strcmp(c->req.method, "HEAD") == 0,
            extra);
}

/* Refuses the request with status and msg (the connection closes after
 * it) and logs why, at most one line a second for each kind of refusal. */
static void refuse(hconn *c, net_http_guard_rate *rate, int status, const char *msg,
                   const char *detail)
{
    net_http *h = server_of(&c->conn);
    unsigned left_out = 0;
    if (net_http_guard_log_due(rate, uv_hrtime(), &left_out))
        net_log(&h->log, PNB_LOG_WARN, "http: %s: %s %s refused (%d): %s%s%.0u%s",
                net_conn_peer(&c->conn), c->req.method, c->req.path, status, detail,
                left_out ? "; " : "", left_out, left_out ? " more refused, not logged" : "");
    c->keep = 0;
    respond_json_error(c, status, msg, NULL);
}

/* ---- the console's commands -------------------------------------------- */

/* Answers /api/NAME with the control channel's reply line out[0..n)
 * (taken): 200 when it says ok, else 400. */
static void answer_command(hconn *c, char *out, size_t n)
{
    net_http *h = server_of(&c->conn);
    const char *name = c->req.path + 5;
    cJSON *reply = cJSON_ParseWithLength(out, n);
    int ok = cJSON_IsTrue(cJSON_GetObjectItemCaseSensitive(reply, "ok"));
    cJSON_Delete(reply);
    net_log(&h->log, PNB_LOG_INFO, "http: %s: /api/%s: %s", net_conn_peer(&c->conn), name,
            ok ? "ok" : "refused by the bridge");
    respond(c, ok ? 200 : 400, "application/json", NULL, out, n,
            strcmp(c->req.method, "HEAD") == 0, NULL);
}

/* A reply the session deferred (record start, once the file is open). */
static void on_later(void *arg, char *out, size_t n)
{
    hconn *c = arg;
    if (net_conn_is_closing(&c->conn) || c->phase != PH_WAIT) {
        free(out);
        return;
    }
    if (!out) {
        respond_json_error(c, 500, "out of memory", NULL);
        return;
    }
    answer_command(c, out, n);
}

/* Runs command name through the control channel's dispatch, as a session
 * that is authenticated already (the HTTP checks stand in for "auth"), and
 * answers with its reply line; a reply the bridge gives later (record
 * start) is waited for with reading stopped. */
static void run_command(hconn *c, const char *name)
{
    net_http *h = server_of(&c->conn);
    pnb_api_answer a;
    char *line = pnb_api_command(name, pnb_httpreq_header(&c->req, "content-type"), c->body,
                                 c->body_len, &a);
    if (!line) {
        respond_json_error(c, a.status, a.why, NULL);
        return;
    }
    pnb_ctl_session_init(&c->sess, &h->api.ops->ctl, h->api.ctx, "");
    pnb_ctl_session_set_later(&c->sess, on_later, c);
    char *out = NULL;
    size_t n = 0;
    int rc = pnb_ctl_session_line(&c->sess, line, strlen(line), &out, &n);
    cJSON_free(line);
    if (rc == PNB_CTL_DEFER) {
        c->phase = PH_WAIT;
        net_conn_set_deadline(&c->conn, 0);
        net_conn_read_stop(&c->conn);
        return;
    }
    if (rc < 0 || !out) {
        free(out);
        respond_json_error(c, 500, "out of memory", NULL);
        return;
    }
    answer_command(c, out, n);
}

/* The peer's address without its port. */
static void peer_ip(const hconn *c, char *ip, size_t cap)
{
    const char *peer = net_conn_peer(&c->conn);
    const char *colon = strrchr(peer, ':');
    size_t n = colon ? (size_t)(colon - peer) : strlen(peer);
    if (n >= 2 && peer[0] == '[' && peer[n - 1] == ']') {
        peer++;
        n -= 2;
    }
    snprintf(ip, cap, "%.*s", (int)n, peer);
}

/* 1 when the request carries the control token as a Bearer credential;
 * 0 for a wrong one; -1 when it has none. */
static int bearer_ok(const net_http *h, const pnb_httpreq *r)
{
    const char *a = pnb_httpreq_header(r, "authorization");
    if (!a || strncasecmp(a, "Bearer ", 7) != 0) return -1;
    const char *tok = a + 7;
    while (*tok == ' ') tok++;
    return pnb_ct_equal(tok, strlen(tok), h->token, strlen(h->token));
}

/* /api/NAME, its Host, Origin and body already admitted (admit). */
static void serve_api(hconn *c)
{
    net_http *h = server_of(&c->conn);
    const pnb_httpreq *r = &c->req;
    const char *name = r->path + 5;
    int post = strcmp(r->method, "POST") == 0;
    pnb_api_answer a;
    if (pnb_api_route(r->method, name, &a) != 0) {
        respond_json_error(c, a.status, a.why, a.allow);
        return;
    }
    if (post && !h->loopback) {
        if (!h->token[0]) {
            refuse(c, &h->rate_token, 403,
                   "commands over HTTP off loopback need a control token (--control-token)",
                   "no control token set");
            return;
        }
        int ok = bearer_ok(h, r);
        if (ok < 0) {
            respond_json_error(c, 401, "authentication required: Authorization: Bearer TOKEN",
                               "WWW-Authenticate: Bearer realm=\"pnbridge\"\r\n");
            return;
        }
        if (!ok) {
            /* The answer waits on the connection's deadline, so the loop
             * goes on; the next request on it waits longer. */
            char ip[NET_CONN_PEER_MAX];
            peer_ip(c, ip, sizeof ip);
            uint64_t now = uv_hrtime();
            uint64_t ms = net_http_guard_fail(&h->guard, ip, c->bad_tokens++, now);
            unsigned left_out = 0;
            if (net_http_guard_log_due(&h->rate_token, now, &left_out))
                net_log(&h->log, PNB_LOG_WARN,
                        "http: %s: wrong token for /api/%s, answered in %llu ms%s%.0u%s",
                        net_conn_peer(&c->conn), name, (unsigned long long)ms,
                        left_out ? "; " : "", left_out,
                        left_out ? " more wrong tokens, not logged" : "");
            c->phase = PH_DELAY;
            net_conn_read_stop(&c->conn);
            net_conn_set_deadline(&c->conn, ms);
            return;
        }
    }
    run_command(c, name);
}

/* GET /ws: 101 and the connection becomes a viewer client (once the 101
 * is written), or 400 with the reason, or 503 when the viewers are full. */
static void serve_upgrade(hconn *c)
{
    net_http *h = server_of(&c->conn);
    const char *peer = net_conn_peer(&c->conn);
    const char *why = NULL;
    int n = pnb_ws_handshake(&c->req, c->out, sizeof c->out, &why);
    if (n < 0) {
        c->keep = 0;
        net_log(&h->log, PNB_LOG_INFO, "http: %s: bad WebSocket handshake: %s", peer, why);
        char text[128];
        snprintf(text, sizeof text, "%s\n", why);
        respond(c, 400, "text/plain; charset=utf-8", text, NULL, strlen(text), 0,
                strstr(why, "Version") ? "Sec-WebSocket-Version: 13\r\n" : NULL);
        return;
    }
    if (!h->viewer || net_ws_full(net_viewer_hub(h->viewer)) ||
        net_ws_count(net_viewer_hub(h->viewer)) + h->upgrading >= NET_WS_MAX_CLIENTS) {
        c->keep = 0;
        net_log(&h->log, PNB_LOG_WARN, "http: %s: viewer refused: %d viewers already", peer,
                NET_WS_MAX_CLIENTS);
        respond_text(c, 503, "too many viewers\n", "Retry-After: 5\r\n");
        return;
    }
    c->upgrade = 1;
    h->upgrading++;
    write_out(c, (size_t)n, NULL);
}

/* 1 when c may have one more heavy reply this second. */
static int heavy_allowed(hconn *c)
{
    uint64_t now = uv_hrtime();
    if (now - c->heavy_since_ns >= 1000000000ull) {
        c->heavy_since_ns = now;
        c->heavy = 0;
    }
    return ++c->heavy <= HTTP_HEAVY_PER_S;
}

static void serve(hconn *c)
{
    net_http *h = server_of(&c->conn);
    const char *peer = net_conn_peer(&c->conn);
    const pnb_httpreq *r = &c->req;
    const net_www_asset *asset;
    c->requests++;
    if (strncmp(r->path, "/api/", 5) == 0) {
        serve_api(c);
        free(c->body);
        c->body = NULL;
        c->body_len = c->body_need = 0;
        return;
    }
    int head = strcmp(r->method, "HEAD") == 0;
    if (!head && strcmp(r->method, "GET") != 0) {
        net_log(&h->log, PNB_LOG_DEBUG, "http: %s: %s %s: 405", peer, r->method, r->path);
        respond_text(c, 405, "method not allowed\n", "Allow: GET, HEAD\r\n");
        return;
    }
    net_log(&h->log, PNB_LOG_DEBUG, "http: %s: %s %s", peer, r->method, r->path);
    int heavy = strcmp(r->path, "/status") == 0 || strcmp(r->path, "/metrics") == 0;
    if (heavy && !heavy_allowed(c)) {
        char text[128];
        snprintf(text, sizeof text, "too many requests: /status and /metrics are answered %d "
                 "times a second per connection\n", HTTP_HEAVY_PER_S);
        respond_text(c, 429, text, "Retry-After: 1\r\n");
    } else if (strcmp(r->path, "/status") == 0) {
        cJSON *o = h->api.ops->ctl.status(h->api.ctx);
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
        char *text = h->api.ops->metrics_text(h->api.ctx);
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
        /* The page runs nothing but its own files, and in no frame. */
        int page = strncmp(asset->content_type, "text/html", 9) == 0;
        respond(c, 200, asset->content_type, (const char *)asset->data, NULL, asset->len, head,
                page ? "Content-Security-Policy: default-src 'self'; frame-ancestors 'none'\r\n"
                     : NULL);
    } else {
        respond_text(c, 404, "not found\n", NULL);
    }
}

/* Takes what of data[0..len) belongs to the body; returns how much. */
static size_t body_take(hconn *c, const char *data, size_t len)
{
    size_t take = c->body_need - c->body_len;
    if (take > len) take = len;
    memcpy(c->body + c->body_len, data, take);
    c->body_len += take;
    return take;
}

/* The checks a request passes before its body is read or it is served:
 * Host always (for /ws too: its handshake then compares Origin with
 * Host, src/proto/wsproto.c), Origin under /api/, and a POST's body's size (its buffer is
 * made here).  0 when the request goes on; -1 when it was answered. */
static int admit(hconn *c)
{
    net_http *h = server_of(&c->conn);
    const pnb_httpreq *r = &c->req;
    const char *host = pnb_httpreq_header(r, "host");
    c->body_len = c->body_need = 0;
    if (!net_http_guard_host_ok(&h->guard, host)) {
        refuse(c, &h->rate_host, 403, "this Host is not served here (see --http-allow-host)",
               "Host not served here");
        return -1;
    }
    int api = strncmp(r->path, "/api/", 5) == 0;
    if (api && !net_http_guard_origin_ok(pnb_httpreq_header(r, "origin"), host)) {
        refuse(c, &h->rate_origin, 403, "cross-origin request refused",
               "Origin is not the console's own");
        return -1;
    }
    int has_body = pnb_httpreq_has_body(r);
    if (!api || strcmp(r->method, "POST") != 0) {
        if (has_body != 0) c->keep = 0; /* not read: the connection ends after this */
        return 0;
    }
    if (pnb_httpreq_header(r, "transfer-encoding")) {
        c->keep = 0;
        respond_json_error(c, 411, "send the body with a Content-Length", NULL);
        return -1;
    }
    if (has_body <= 0) return 0;
    const char *cl = pnb_httpreq_header(r, "content-length");
    unsigned long long n = strtoull(cl, NULL, 10);
    if (n > NET_HTTP_BODY_MAX) {
        c->keep = 0;
        char msg[64];
        snprintf(msg, sizeof msg, "the body is over %d bytes", NET_HTTP_BODY_MAX);
        respond_json_error(c, 413, msg, NULL);
        return -1;
    }
    if (!(c->body = malloc((size_t)n))) {
        close_why(c, NET_DISC_ERROR, "closed: out of memory");
        return -1;
    }
    c->body_need = (size_t)n;
    return 0;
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
        net_log(&server_of(&c->conn)->log, PNB_LOG_INFO, "http: %s: bad request: %s (%d)",
                net_conn_peer(&c->conn), c->req.error, c->req.error_status);
        char text[96];
        snprintf(text, sizeof text, "%s\n", c->req.error);
        respond(c, c->req.error_status, "text/plain; charset=utf-8", text, NULL, strlen(text), 0,
                NULL);
        return;
    }
    /* A whole head moves the connection out of the pool of those that have
     * sent none yet (net/conn.h), if the served pool has room. */
    if (net_conn_authed(&c->conn) != 0) {
        c->keep = 0;
        net_log(&server_of(&c->conn)->log, PNB_LOG_WARN, "http: %s refused: %d connections already",
                net_conn_peer(&c->conn), NET_HTTP_MAX_CONNS);
        respond_text(c, 503, "busy\n", "Retry-After: 1\r\n");
        return;
    }
    c->keep = pnb_httpreq_keep_alive(&c->req) && !net_conn_eof(&c->conn);
    if (admit(c) != 0) return;
    data += used;
    len -= used;
    if (c->body_need) {
        size_t take = body_take(c, data, len);
        data += take;
        len -= take;
    }
    if (c->keep && len) {
        c->pending = malloc(len);
        if (!c->pending) c->keep = 0;
        else {
            memcpy(c->pending, data, len);
            c->pending_len = len;
        }
    }
    if (c->body_len < c->body_need) {
        c->phase = PH_BODY;
        return;
    }
    serve(c);
}

static void on_read(net_conn *conn, const char *data, size_t len)
{
    hconn *c = (hconn *)conn;
    if (c->phase == PH_WS) {
        net_ws_conn_read(c->ws, data, len);
    } else if (c->phase == PH_HEAD) {
        feed(c, data, len);
    } else if (c->phase == PH_BODY) {
        size_t take = body_take(c, data, len);
        if (c->keep && take < len) {
            /* A pipelined request behind the body: kept for after the reply. */
            c->pending = malloc(len - take);
            if (!c->pending) c->keep = 0;
            else {
                memcpy(c->pending, data + take, len - take);
                c->pending_len = len - take;
            }
        }
        if (c->body_len == c->body_need) serve(c);
    }
}

/* EOF before a whole head, or after the last response: done.  A response
 * being written still goes out (keep is off now). */
static void on_eof(net_conn *conn)
{
    hconn *c = (hconn *)conn;
    if (c->phase == PH_WRITE || c->phase == PH_DELAY || c->phase == PH_WAIT) c->keep = 0;
    else net_conn_close(conn, NET_DISC_CLOSED);
}

static void on_deadline(net_conn *conn)
{
    hconn *c = (hconn *)conn;
    if (c->phase == PH_DELAY) {
        /* The wrong token's delay is over. */
        respond_json_error(c, 401, "authentication failed", NULL);
        free(c->body);
        c->body = NULL;
        c->body_len = c->body_need = 0;
        return;
    }
    if ((c->phase == PH_HEAD && c->req.head_len > 0) || c->phase == PH_BODY) {
        /* Part of a request came, the rest did not: tell the client why.
         * The body is under the head's clock (set when the head began), so
         * a POST that trickles its body frees its slot as a slow head does. */
        c->keep = 0;
        net_log(&server_of(conn)->log, PNB_LOG_INFO, "http: %s: request %s timed out",
                net_conn_peer(conn), c->phase == PH_BODY ? "body" : "head");
        respond(c, 408, "text/plain; charset=utf-8", "request timeout\n", NULL, 16, 0, NULL);
        return;
    }
    close_why(c, NET_DISC_TIMEOUT, "closed: idle");
}

/* Viewers send nothing but pongs: one over the WebSocket input cap is
 * closed with a policy close (net/ws.c). */
static void on_flood(net_conn *conn)
{
    hconn *c = (hconn *)conn;
    if (c->ws) net_ws_conn_flood(c->ws);
    else net_conn_close(conn, NET_DISC_INPUT);
}

static void on_open(net_conn *conn)
{
    hconn *c = (hconn *)conn;
    pnb_httpreq_init(&c->req, 0);
    c->phase = PH_HEAD;
    net_conn_set_deadline(conn, server_of(conn)->head_timeout_ms);
}

static void on_refuse(net_listener *l, const char *peer, const char *why)
{
    net_http *h = net_listener_user(l);
    /* One line per period: a flood of connections is not a flood of lines. */
    uint64_t n = net_ratelog_hit(&h->refuse_log, uv_hrtime(), NET_HTTP_LOG_MS);
    if (!n) return;
    net_log(&h->log, PNB_LOG_WARN, "http: %s refused (%s): %d connections already (%llu refused "
            "in %u s)", peer, why, net_listener_count(l), (unsigned long long)n,
            NET_HTTP_LOG_MS / 1000u);
}

static const net_conn_ops http_ops = {
    .on_open = on_open,
    .on_read = on_read,
    .on_eof = on_eof,
    .on_drain = on_drain,
    .on_deadline = on_deadline,
    .on_flood = on_flood,
    .on_close = on_close,
    .on_free = on_free,
    .on_refuse = on_refuse,
};

/* ---- start and close --------------------------------------------------- */

int net_http_start(net_http **out, uv_loop_t *loop, const net_bridge_api *api,
                   const pnb_endpoint *ep, const net_http_opts *opts, pnb_err *err)
{
    static const char busy[] =
        "HTTP/1.1 503 Service Unavailable\r\nContent-Type: text/plain\r\n"
        "Content-Length: 5\r\nConnection: close\r\nRetry-After: 1\r\n\r\nbusy\n";
    *out = NULL;
    if (!ep->enabled) return 0;
    net_http *h = calloc(1, sizeof *h);
    if (!h) return pnb_err_set(err, "out of memory");
    const char *token = opts && opts->token ? opts->token : "";
    if (strlen(token) >= sizeof h->token) {
        free(h);
        return pnb_err_set(err, "HTTP server: control token too long");
    }
    snprintf(h->token, sizeof h->token, "%s", token);
    h->loopback = pnb_host_is_loopback(ep->host);
    h->api = *api;
    h->log = net_bridge_api_logger(api);
    h->head_timeout_ms = net_env_ms("PNB_HTTP_HEAD_TIMEOUT_MS", NET_HTTP_HEAD_TIMEOUT_MS);
    net_listener_opts lo = {
        .host = ep->host,
        .port = ep->port,
        .resolve = 1,
        .lim = {.max_conns = NET_HTTP_MAX_CONNS,
                .max_preauth = NET_HTTP_MAX_PREAUTH,
                .write_timeout_ms = NET_HTTP_WRITE_TIMEOUT_MS,
                .tick_ms = HTTP_TICK_MS},
        .refusal = busy,
        .refusal_len = sizeof busy - 1,
        .ops = &http_ops,
        .user = h,
        .conn_size = sizeof(hconn),
        .read_buf = HTTP_READ_BUF,
    };
    if (net_listener_start(&h->l, loop, &lo, err) != 0) {
        pnb_err_prefix(err, "HTTP server");
        free(h);
        return -1;
    }
    net_log(&h->log, PNB_LOG_INFO, "http: listening on http://%s/", net_listener_address(h->l));
    int left = net_http_guard_init(&h->guard, ep->host, net_listener_port(h->l),
                                   opts ? opts->allow_hosts : NULL, opts ? opts->nallow : 0);
    if (left)
        net_log(&h->log, PNB_LOG_WARN, "http: %d host names left out (at most %d)", left,
                NET_HTTP_GUARD_HOSTS);
    if (!h->loopback)
        net_log(&h->log, PNB_LOG_WARN, "http: not on loopback: %s", h->token[0]
                ? "the console's commands need the control token"
                : "the console's commands are refused (no control token)");
    /* Without it the server still runs; /ws then answers 503. */
    h->viewer = net_viewer_new(loop, h->log);
    if (!h->viewer) net_log(&h->log, PNB_LOG_ERROR, "http: viewer not started: out of memory");
    *out = h;
    return 0;
}

int net_http_port(const net_http *h) { return h ? net_listener_port(h->l) : -1; }

void net_http_set_admission(net_http *h, uint64_t head_ms, int max_per_ip)
{
    if (!h) return;
    if (head_ms) h->head_timeout_ms = net_env_ms("PNB_HTTP_HEAD_TIMEOUT_MS", head_ms);
    net_listener_set_max_per_ip(h->l, max_per_ip);
}

net_viewer *net_http_viewer(const net_http *h) { return h ? h->viewer : NULL; }

static void on_part_closed(void *arg)
{
    net_http *h = arg;
    if (--h->pending > 0) return;
    net_done done = h->done;
    free(h);
    net_done_run(done);
}

void net_http_close(net_http *h, void (*done)(void *arg), void *arg)
{
    if (!net_close_begin(h ? &h->closing : NULL, h ? &h->done : NULL, done, arg)) return;
    h->pending = 2;
    /* The viewers get their close frames before their connections close. */
    net_viewer *v = h->viewer;
    h->viewer = NULL;
    if (v) net_viewer_close(v, on_part_closed, h);
    else h->pending--;
    net_listener_close(h->l, NET_DISC_SHUTDOWN, 0, on_part_closed, h);
}
