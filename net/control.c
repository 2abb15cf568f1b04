/* The control channel (DESIGN §7): newline-delimited JSON over TCP, on the
 * daemon's loop.  The protocol itself (framing, validation, the token, the
 * commands) is src/ctlproto.c; this file is the sockets.
 *
 * Limits, all per connection unless said:
 * - at most CTL_MAX_CONNS connections in all; the next one gets an error
 *   line and is closed;
 * - a request line over PNB_CTL_LINE_MAX bytes gets an error and a close;
 * - each reply is handed to libuv at once (a bounded queue: requests are
 *   read and answered in order); a client whose replies not yet taken by
 *   the kernel pass CTL_BACKLOG_LIMIT (it sends requests but does not
 *   read them) is closed at once.  Counting only what the kernel refused
 *   means a client that pipelines many requests and reads is never hit;
 * - a connection with no request for CTL_IDLE_MS is closed.  The
 *   environment variable PNB_CONTROL_IDLE_MS, read at start, overrides
 *   that for tests.
 * A connection that must close after a reply (auth failed, line too long)
 * sends it, shuts down its side, and reads and discards until the peer
 * closes or CTL_LINGER_MS pass: closing with unread input would send a RST
 * that can destroy the reply before the peer reads it.
 */
#include "net/bridge.h"

#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "net/listen.h"
#include "src/proto/ctlproto.h"

#define CTL_MAX_CONNS 16
#define CTL_IDLE_MS (5u * 60u * 1000u)
#define CTL_LINGER_MS 2000u
#define CTL_BACKLOG_LIMIT (1u << 20)   /* bytes of replies not yet written */
#define CTL_READ_BUF 16384

typedef struct reply {
    uv_write_t req;            /* the reply is freed in its write callback */
    struct conn *conn;
    size_t len;
    char *data;                /* malloc'd by the session */
} reply;

typedef struct conn {
    uv_tcp_t tcp;              /* the conn is freed once both handles are closed */
    uv_timer_t timer;          /* idle, then linger */
    uv_shutdown_t sreq;
    net_control *ctl;
    struct conn *prev, *next;
    pnb_ctl_lines lines;
    pnb_ctl_session session;
    int finishing;             /* the last reply is queued: flush, FIN, linger */
    int shut;                  /* our FIN is on its way */
    int eof;                   /* the peer's FIN came */
    int closing;
    int handles;               /* open handles, 0..2 */
    char peer[64];
    char rbuf[CTL_READ_BUF];
} conn;

struct net_control {
    net_bridge *b;
    uv_loop_t *loop;
    uv_tcp_t listener;
    int listener_open;
    char token[PNB_TOKEN_MAX];
    char addr[96];
    uint64_t idle_ms;
    conn *conns;               /* every conn not yet freed */
    size_t nactive;            /* conns not closing */
    int refusing;              /* refused conns whose handles are still closing */
    int closing;
    void (*done)(void *arg);
    void *done_arg;
};

/* ---- the bridge, as the session sees it -------------------------------- */

static cJSON *op_status(void *u) { return net_bridge_status_json(u); }
static cJSON *op_clients(void *u) { return net_bridge_clients_json(u); }
static int op_record_start(void *u, const char *path, const char *avatar, int force,
                           pnb_err *err)
{
    return net_bridge_record_start(u, path, avatar, force, err);
}
static int op_record_stop(void *u, long long *frames, pnb_err *err)
{
    return net_bridge_record_stop(u, frames, err);
}
static int op_cue(void *u, const char *segment, const char *avatar, char *used, size_t cap,
                  pnb_err *err)
{
    return net_bridge_cue(u, segment, avatar, used, cap, err);
}
static int op_arm(void *u, const char *const *segments, int n, pnb_err *err)
{
    return net_bridge_arm(u, segments, n, err);
}
static cJSON *op_armed(void *u) { return net_bridge_armed_json(u); }
static const pnb_ctl_ops bridge_ops = {op_status, op_clients, op_record_start, op_record_stop,
                                       op_cue,    op_arm,     op_armed};

/* ---- closing ----------------------------------------------------------- */

static void control_check_done(net_control *c)
{
    if (!c->closing || c->listener_open || c->conns || c->refusing) return;
    void (*done)(void *) = c->done;
    void *arg = c->done_arg;
    free(c);
    if (done) done(arg);
}

static void on_listener_closed(uv_handle_t *h)
{
    net_control *c = h->data;
    c->listener_open = 0;
    control_check_done(c);
}

static void on_conn_handle_closed(uv_handle_t *h)
{
    conn *k = h->data;
    if (--k->handles > 0) return;
    net_control *c = k->ctl;
    /* Writes still queued were cancelled, and their callbacks have run. */
    pnb_ctl_lines_free(&k->lines);
    if (k->prev) k->prev->next = k->next;
    else c->conns = k->next;
    if (k->next) k->next->prev = k->prev;
    free(k);
    control_check_done(c);
}

static void conn_close(conn *k, pnb_log_level level, const char *why)
{
    if (k->closing) return;
    k->closing = 1;
    net_control *c = k->ctl;
    c->nactive--;
    if (why)
        net_bridge_log(c->b, level, "control: %s %s (%zu connections)", k->peer, why,
                       c->nactive);
    uv_close((uv_handle_t *)&k->tcp, on_conn_handle_closed);
    uv_close((uv_handle_t *)&k->timer, on_conn_handle_closed);
}

static void on_timer(uv_timer_t *t)
{
    conn *k = t->data;
    conn_close(k, PNB_LOG_INFO, k->finishing ? "closed" : "closed: idle");
}

static void on_shutdown(uv_shutdown_t *req, int status)
{
    conn *k = pnb_container_of(req, conn, sreq);
    if (k->closing) return;
    if (status < 0) conn_close(k, PNB_LOG_DEBUG, "closed: shutdown failed");
    else if (k->eof) conn_close(k, PNB_LOG_DEBUG, "closed");
    /* Else the peer's FIN (on_read) or the linger timer ends it. */
}

/* After the last reply: our FIN (libuv sends it once every queued write is
 * done), then the peer's. */
static void conn_shutdown(conn *k)
{
    if (k->shut || k->closing) return;
    k->shut = 1;
    if (uv_shutdown(&k->sreq, (uv_stream_t *)&k->tcp, on_shutdown) < 0)
        conn_close(k, PNB_LOG_DEBUG, NULL);
}

/* ---- writing ----------------------------------------------------------- */

static void on_write(uv_write_t *req, int status)
{
    reply *r = pnb_container_of(req, reply, req);
    conn *k = r->conn;
    free(r->data);
    free(r);
    if (k->closing || status >= 0) return;
    char why[128];
    snprintf(why, sizeof why, "closed: write failed: %s", uv_strerror(status));
    conn_close(k, PNB_LOG_INFO, why);
}

/* Writes a reply (taking data); may close k. */
static void conn_send(conn *k, char *data, size_t len)
{
    if (k->closing || k->shut) {
        free(data);
        return;
    }
    reply *r = malloc(sizeof *r);
    if (!r) {
        free(data);
        conn_close(k, PNB_LOG_ERROR, "closed: out of memory");
        return;
    }
    r->conn = k;
    r->len = len;
    r->data = data;
    uv_buf_t b = uv_buf_init(data, (unsigned)len);
    int rc = uv_write(&r->req, (uv_stream_t *)&k->tcp, &b, 1, on_write);
    if (rc < 0) {
        free(data);
        free(r);
        char why[128];
        snprintf(why, sizeof why, "closed: write failed: %s", uv_strerror(rc));
        conn_close(k, PNB_LOG_INFO, why);
        return;
    }
    /* What libuv still holds is what the kernel would not take. */
    if (uv_stream_get_write_queue_size((uv_stream_t *)&k->tcp) > CTL_BACKLOG_LIMIT)
        conn_close(k, PNB_LOG_WARN, "closed: it does not read its replies (over 1 MiB unsent)");
}

/* Sends a last reply, then closes gracefully. */
static void conn_finish(conn *k, char *data, size_t len)
{
    if (data) conn_send(k, data, len);
    if (k->closing || k->finishing) return;
    k->finishing = 1;
    /* Flushing and the peer's FIN share one bound. */
    uv_timer_start(&k->timer, on_timer, CTL_LINGER_MS, 0);
    conn_shutdown(k);
}

/* ---- reading ----------------------------------------------------------- */

static void on_alloc(uv_handle_t *h, size_t suggested, uv_buf_t *buf)
{
    conn *k = h->data;
    (void)suggested;
    *buf = uv_buf_init(k->rbuf, sizeof k->rbuf);
}

static void handle_bytes(conn *k, const char *data, size_t len)
{
    size_t off = 0;
    while (off < len && !k->finishing && !k->closing) {
        size_t used = 0, ll = 0;
        const char *line = NULL;
        int rc = pnb_ctl_lines_feed(&k->lines, data + off, len - off, &used, &line, &ll);
        off += used;
        if (rc == 0) break;
        if (rc == PNB_CTL_LINE_TOO_LONG) {
            char msg[96];
            size_t n = 0;
            snprintf(msg, sizeof msg, "request line longer than %d bytes", PNB_CTL_LINE_MAX);
            net_bridge_log(k->ctl->b, PNB_LOG_WARN, "control: %s: %s; closing", k->peer, msg);
            char *e = pnb_ctl_error_line(msg, &n);
            conn_finish(k, e, n);
            break;
        }
        if (rc < 0) {
            conn_close(k, PNB_LOG_ERROR, "closed: out of memory");
            break;
        }
        char *out = NULL;
        size_t n = 0;
        int verdict = pnb_ctl_session_line(&k->session, line, ll, &out, &n);
        if (verdict < 0) {
            conn_close(k, PNB_LOG_ERROR, "closed: out of memory");
            break;
        }
        if (verdict == PNB_CTL_CLOSE) {
            net_bridge_log(k->ctl->b, PNB_LOG_WARN, "control: %s: not authenticated; closing",
                           k->peer);
            conn_finish(k, out, n);
            break;
        }
        if (out) conn_send(k, out, n);
    }
}

static void on_read(uv_stream_t *st, ssize_t nread, const uv_buf_t *buf)
{
    conn *k = st->data;
    if (k->closing) return;
    if (nread < 0) {
        if (nread == UV_EOF) {
            /* The peer is done sending.  Replies still owed are written
             * first: a client may send its requests, then its FIN. */
            k->eof = 1;
            uv_read_stop(st);
            if (k->shut) conn_close(k, PNB_LOG_DEBUG, "closed");
            else conn_finish(k, NULL, 0);
        } else {
            char why[128];
            snprintf(why, sizeof why, "closed: read failed: %s", uv_strerror((int)nread));
            conn_close(k, PNB_LOG_INFO, why);
        }
        return;
    }
    if (nread == 0 || k->finishing) return; /* lingering: discard */
    uv_timer_start(&k->timer, on_timer, k->ctl->idle_ms, 0);
    handle_bytes(k, buf->base, (size_t)nread);
}

/* ---- accepting --------------------------------------------------------- */

typedef struct refused {
    uv_tcp_t tcp;
    net_control *ctl;
} refused;

static void on_refused_closed(uv_handle_t *h)
{
    refused *r = h->data;
    net_control *c = r->ctl;
    free(r);
    c->refusing--;
    control_check_done(c);
}

/* Over the limit: one error line if the socket takes it at once, then close. */
static void refuse(net_control *c, uv_stream_t *server)
{
    refused *r = calloc(1, sizeof *r);
    if (!r) return;
    r->ctl = c;
    if (uv_tcp_init(c->loop, &r->tcp) < 0) {
        free(r);
        return;
    }
    r->tcp.data = r;
    c->refusing++;
    if (uv_accept(server, (uv_stream_t *)&r->tcp) == 0) {
        char peer[64];
        net_peer_name(&r->tcp, peer, sizeof peer);
        net_bridge_log(c->b, PNB_LOG_WARN,
                       "control: %s refused: %d connections already, the most allowed", peer,
                       CTL_MAX_CONNS);
        size_t n = 0;
        char *e = pnb_ctl_error_line("too many control connections", &n);
        if (e) {
            uv_buf_t b = uv_buf_init(e, (unsigned)n);
            (void)uv_try_write((uv_stream_t *)&r->tcp, &b, 1);
            free(e);
        }
    }
    uv_close((uv_handle_t *)&r->tcp, on_refused_closed);
}

static void on_connection(uv_stream_t *server, int status)
{
    net_control *c = server->data;
    if (status < 0) {
        net_bridge_log(c->b, PNB_LOG_WARN, "control: accept failed: %s", uv_strerror(status));
        return;
    }
    if (c->closing) return;
    if (c->nactive >= CTL_MAX_CONNS) {
        refuse(c, server);
        return;
    }
    conn *k = calloc(1, sizeof *k);
    if (!k) {
        net_bridge_log(c->b, PNB_LOG_ERROR, "control: accept failed: out of memory");
        return;
    }
    k->ctl = c;
    if (uv_tcp_init(c->loop, &k->tcp) < 0) {
        free(k);
        return;
    }
    k->tcp.data = k;
    k->timer.data = k;
    uv_timer_init(c->loop, &k->timer);
    k->handles = 2;
    pnb_ctl_lines_init(&k->lines, PNB_CTL_LINE_MAX);
    pnb_ctl_session_init(&k->session, &bridge_ops, c->b, c->token);
    k->next = c->conns;
    if (c->conns) c->conns->prev = k;
    c->conns = k;
    c->nactive++;
    if (uv_accept(server, (uv_stream_t *)&k->tcp) < 0) {
        conn_close(k, PNB_LOG_WARN, "accept failed");
        return;
    }
    net_peer_name(&k->tcp, k->peer, sizeof k->peer);
    uv_tcp_nodelay(&k->tcp, 1);
    net_bridge_log(c->b, PNB_LOG_INFO, "control: %s connected (%zu connections)", k->peer,
                   c->nactive);
    uv_timer_start(&k->timer, on_timer, c->idle_ms, 0);
    int rc = uv_read_start((uv_stream_t *)&k->tcp, on_alloc, on_read);
    if (rc < 0) {
        char why[128];
        snprintf(why, sizeof why, "closed: cannot read: %s", uv_strerror(rc));
        conn_close(k, PNB_LOG_WARN, why);
    }
}

/* ---- start and close --------------------------------------------------- */

static void on_failed_listener_closed(uv_handle_t *h)
{
    free(h->data);
}

int net_control_start(net_control **out, net_bridge *b, const pnb_endpoint *ep,
                      const char *token, pnb_err *err)
{
    *out = NULL;
    if (!ep->enabled) return 0;
    if (token && strlen(token) >= PNB_TOKEN_MAX) return pnb_err_set(err, "control token too long");
    net_control *c = calloc(1, sizeof *c);
    if (!c) return pnb_err_set(err, "out of memory");
    c->b = b;
    c->loop = net_bridge_loop(b);
    snprintf(c->token, sizeof c->token, "%s", token ? token : "");
    c->idle_ms = net_env_ms("PNB_CONTROL_IDLE_MS", CTL_IDLE_MS);
    c->listener.data = c;
    int inited = 0;
    if (net_listen_tcp(c->loop, &c->listener, ep->host, ep->port, on_connection, c->addr,
                       sizeof c->addr, &inited, err) < 0) {
        pnb_err_prefix(err, "control channel");
        if (inited) uv_close((uv_handle_t *)&c->listener, on_failed_listener_closed);
        else free(c);
        return -1;
    }
    c->listener_open = 1;
    net_bridge_log(b, PNB_LOG_INFO, "control: listening on %s%s", c->addr,
                   c->token[0] ? " (token required)" : "");
    *out = c;
    return 0;
}

void net_control_close(net_control *c, void (*done)(void *arg), void *arg)
{
    if (!c) {
        if (done) done(arg);
        return;
    }
    if (c->closing) return;
    c->closing = 1;
    c->done = done;
    c->done_arg = arg;
    uv_close((uv_handle_t *)&c->listener, on_listener_closed);
    for (conn *k = c->conns; k; k = k->next) conn_close(k, PNB_LOG_DEBUG, NULL);
    control_check_done(c);
}
