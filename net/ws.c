/* WebSocket clients of the HTTP server: see net/ws.h. */
#include "net/ws.h"

#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "src/proto/wsproto.h"

#define TICK_MIN_MS 50u
#define TICK_MAX_MS 1000u

struct net_ws_conn {
    net_ws_hub *hub;
    net_ws_conn *prev, *next;
    net_conn *conn;              /* the owner's */
    net_ws_end_fn end;
    void *owner;
    int writing;                 /* a batch is with the connection, not yet drained */
    int inflight_data;           /* data messages in that batch */
    int inflight_close;          /* the close frame is in that batch */
    net_ws_msg *slot[NET_WS_SLOTS];
    net_ws_msg *queue[NET_WS_QUEUE];
    int qhead, qlen;
    net_ws_msg *pong, *ping, *close_msg;
    int closing;                 /* a close is queued or sent: no more data, no more input */
    int ended;                   /* the owner has been told to end */
    int detached;
    int awaiting_pong;
    uint64_t ping_ns;
    char peer[NET_CONN_PEER_MAX];
    char why[128];               /* why it ends, for its one log line */
    pnb_ws_decoder dec;
    uint8_t msgbuf[NET_WS_MSG_MAX];
};

struct net_ws_hub {
    net_logger log;
    uv_loop_t *loop;
    uv_timer_t tick;
    net_ws_conn *conns;
    int nconns;
    uint64_t ping_ns;
    net_ws_stats stats;
    net_ws_join_fn on_join;
    void *join_user;
    int closing;
    net_done done;
};

/* ---- messages ------------------------------------------------------------- */

net_ws_msg *net_ws_msg_new(int opcode, size_t len)
{
    uint8_t hdr[PNB_WS_HEADER_MAX];
    size_t hn = pnb_ws_frame_header(hdr, opcode, 1, len);
    if (len > SIZE_MAX - sizeof(net_msg) - hn) return NULL;
    net_msg *m = net_msg_new(hn + len);
    if (!m) return NULL;
    m->len = hn + len;
    memcpy(m->data, hdr, hn);
    return m;
}

/* A server frame is unmasked: its header is 2, 4 or 10 bytes, by the
 * length code in its second byte. */
uint8_t *net_ws_msg_payload(net_ws_msg *m)
{
    unsigned code = (unsigned char)m->data[1] & 0x7fu;
    size_t hn = code == 127 ? 10 : code == 126 ? 4 : 2;
    return (uint8_t *)m->data + hn;
}

void net_ws_msg_unref(net_ws_msg *m) { net_msg_unref(m); }

static net_ws_msg *msg_ref(net_ws_msg *m) { return net_msg_ref(m); }

static net_ws_msg *control_msg(int opcode, const uint8_t *payload, size_t len)
{
    net_ws_msg *m = net_ws_msg_new(opcode, len);
    if (m && len) memcpy(net_ws_msg_payload(m), payload, len);
    return m;
}

/* ---- sending ----------------------------------------------------------------- */

static void set_why(net_ws_conn *c, const char *fmt, ...) PNB_PRINTF(2, 3);
static void set_why(net_ws_conn *c, const char *fmt, ...)
{
    if (c->why[0]) return; /* the first reason is the real one */
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(c->why, sizeof c->why, fmt, ap);
    va_end(ap);
}

static void conn_end(net_ws_conn *c, int graceful, const char *why)
{
    if (c->ended || c->detached) return;
    if (why) set_why(c, "%s", why);
    c->ended = 1;
    c->end(c->owner, graceful);
}

static void drop_pending(net_ws_conn *c)
{
    for (int i = 0; i < NET_WS_SLOTS; i++) {
        net_ws_msg_unref(c->slot[i]);
        c->slot[i] = NULL;
    }
    for (int i = 0; i < c->qlen; i++) net_ws_msg_unref(c->queue[(c->qhead + i) % NET_WS_QUEUE]);
    c->qhead = c->qlen = 0;
    net_ws_msg_unref(c->pong);
    net_ws_msg_unref(c->ping);
    c->pong = c->ping = NULL;
}

static void conn_flush(net_ws_conn *c);

void net_ws_conn_drained(net_ws_conn *c)
{
    int data = c->inflight_data, was_close = c->inflight_close;
    c->writing = 0;
    c->inflight_data = c->inflight_close = 0;
    if (c->detached) return;
    c->hub->stats.messages += (uint64_t)data;
    if (was_close) {
        conn_end(c, 1, NULL);
        return;
    }
    conn_flush(c);
}

static void take(net_ws_conn *c, net_ws_msg **from, int *n, int is_data)
{
    net_ws_msg *m = *from;
    if (!m) return;
    *from = NULL;
    net_conn_send(c->conn, m);
    net_msg_unref(m);
    (*n)++;
    c->inflight_data += is_data;
}

/* Everything waiting goes to the connection in one batch (one write):
 * control frames first, then the queue in order, then the newest frame of
 * each slot, a close last.  The next batch gathers until it drains. */
static void conn_flush(net_ws_conn *c)
{
    if (c->writing || c->detached || c->ended) return;
    int n = 0;
    take(c, &c->pong, &n, 0);
    take(c, &c->ping, &n, 0);
    for (; c->qlen > 0; c->qlen--, c->qhead = (c->qhead + 1) % NET_WS_QUEUE)
        take(c, &c->queue[c->qhead], &n, 1);
    c->qhead = 0;
    for (int i = 0; i < NET_WS_SLOTS; i++) take(c, &c->slot[i], &n, 1);
    if (c->close_msg) {
        take(c, &c->close_msg, &n, 0);
        c->inflight_close = 1;
    }
    if (n == 0) return;
    c->writing = 1;
    /* A failing write closes the connection, whose on_close detaches c. */
    net_conn_flush(c->conn);
}

void net_ws_send(net_ws_conn *c, net_ws_msg *m, int slot)
{
    if (!m || c->detached || c->closing) return;
    net_ws_hub *h = c->hub;
    if (slot >= 0 && slot < NET_WS_SLOTS) {
        if (c->slot[slot]) {
            net_ws_msg_unref(c->slot[slot]);
            h->stats.replaced++;
        }
        c->slot[slot] = msg_ref(m);
    } else {
        if (c->qlen == NET_WS_QUEUE) {
            net_ws_msg_unref(c->queue[c->qhead]);
            c->qhead = (c->qhead + 1) % NET_WS_QUEUE;
            c->qlen--;
            h->stats.queue_drops++;
        }
        c->queue[(c->qhead + c->qlen) % NET_WS_QUEUE] = msg_ref(m);
        c->qlen++;
    }
    conn_flush(c);
}

void net_ws_broadcast(net_ws_hub *h, net_ws_msg *m, int slot)
{
    if (!h || !m || h->closing) return;
    for (net_ws_conn *c = h->conns, *next; c; c = next) {
        next = c->next;
        net_ws_send(c, m, slot);
    }
}

/* Our close: what waits is dropped, the close frame goes out next, and the
 * owner ends the connection once it is written. */
static void start_close(net_ws_conn *c, int code, const char *reason)
{
    if (c->closing) return;
    c->closing = 1;
    drop_pending(c);
    uint8_t p[PNB_WS_CONTROL_MAX];
    size_t n = pnb_ws_close_payload(p, code, reason);
    c->close_msg = control_msg(PNB_WS_OP_CLOSE, p, n);
    if (!c->close_msg) {
        conn_end(c, 0, "out of memory");
        return;
    }
    conn_flush(c);
}

/* ---- reading ------------------------------------------------------------------ */

static void on_pong_needed(net_ws_conn *c)
{
    /* Only the latest ping needs an answer (RFC 6455 §5.5.3). */
    net_ws_msg *m = control_msg(PNB_WS_OP_PONG, c->dec.ctrl, c->dec.ctrl_len);
    if (!m) return;
    net_ws_msg_unref(c->pong);
    c->pong = m;
    conn_flush(c);
}

void net_ws_conn_read(net_ws_conn *c, const void *data, size_t len)
{
    const uint8_t *p = data;
    net_ws_hub *h = c->hub;
    if (c->detached || c->closing) return;
    while (len > 0 && !c->detached && !c->closing) {
        size_t used = 0;
        pnb_ws_event ev = pnb_ws_decoder_feed(&c->dec, p, len, &used);
        p += used;
        len -= used;
        switch (ev) {
        case PNB_WS_NEED_MORE:
            break;
        case PNB_WS_MESSAGE:
            /* The viewer protocol has no client messages yet: read, ignored. */
            net_log(&h->log, PNB_LOG_DEBUG, "ws: %s: %zu-byte message ignored", c->peer,
                    c->dec.msg_len);
            break;
        case PNB_WS_PING:
            on_pong_needed(c);
            break;
        case PNB_WS_PONG:
            c->awaiting_pong = 0;
            break;
        case PNB_WS_CLOSE:
            set_why(c, "closed by the viewer (%d)", c->dec.close_code);
            /* Echo the code (RFC 6455 §5.5.1); a close without one gets 1000. */
            start_close(c, c->dec.close_code == PNB_WS_CLOSE_NO_STATUS ? PNB_WS_CLOSE_NORMAL
                                                                       : c->dec.close_code,
                        NULL);
            return;
        case PNB_WS_ERROR:
            h->stats.protocol_errors++;
            set_why(c, "protocol error: %s (%d)", c->dec.error, c->dec.close_code);
            start_close(c, c->dec.close_code, c->dec.error);
            return;
        }
    }
}

void net_ws_conn_flood(net_ws_conn *c)
{
    if (c->detached || c->closing) return;
    c->hub->stats.protocol_errors++;
    set_why(c, "input over %d bytes/s (%d)", NET_WS_INPUT_LIMIT, PNB_WS_CLOSE_POLICY);
    start_close(c, PNB_WS_CLOSE_POLICY, "input over the limit");
}

/* ---- life cycle ---------------------------------------------------------------- */

net_ws_conn *net_ws_conn_open(net_ws_hub *h, net_conn *conn, net_ws_end_fn end, void *owner)
{
    if (h->closing || net_ws_full(h)) {
        h->stats.refused++;
        return NULL;
    }
    net_ws_conn *c = calloc(1, sizeof *c);
    if (!c) return NULL;
    c->hub = h;
    c->conn = conn;
    c->end = end;
    c->owner = owner;
    c->ping_ns = uv_hrtime();
    snprintf(c->peer, sizeof c->peer, "%s", net_conn_peer(conn));
    /* A small kernel buffer keeps a slow browser's backlog short (the
     * kernel doubles it): what it cannot take waits in the slots, where a
     * newer frame replaces it. */
    net_conn_set_sndbuf(conn, NET_WS_SNDBUF);
    net_conn_set_input_limit(conn, NET_WS_INPUT_LIMIT);
    pnb_ws_decoder_init(&c->dec, c->msgbuf, sizeof c->msgbuf);
    c->next = h->conns;
    if (h->conns) h->conns->prev = c;
    h->conns = c;
    h->nconns++;
    h->stats.accepted++;
    net_log(&h->log, PNB_LOG_INFO, "ws: %s: viewer connected (%d now)", c->peer, h->nconns);
    if (h->on_join) h->on_join(h->join_user, c);
    return c;
}

void net_ws_conn_detach(net_ws_conn *c)
{
    if (!c || c->detached) return;
    net_ws_hub *h = c->hub;
    c->detached = 1;
    drop_pending(c);
    net_ws_msg_unref(c->close_msg);
    c->close_msg = NULL;
    if (c->prev) c->prev->next = c->next;
    else h->conns = c->next;
    if (c->next) c->next->prev = c->prev;
    c->prev = c->next = NULL;
    h->nconns--;
    h->stats.closed++;
    net_log(&h->log, PNB_LOG_INFO, "ws: %s: viewer gone: %s (%d left)", c->peer,
            c->why[0] ? c->why : "connection lost", h->nconns);
}

void net_ws_conn_closed(net_ws_conn *c, net_disc_reason why)
{
    if (!c || c->detached) return;
    if (why == NET_DISC_TIMEOUT) {
        c->hub->stats.timeouts++;
        set_why(c, "write timed out");
    } else if (why == NET_DISC_ERROR) {
        set_why(c, "socket error");
    }
    net_ws_conn_detach(c);
}

void net_ws_conn_free(net_ws_conn *c)
{
    if (!c) return;
    net_ws_conn_detach(c);
    free(c);
}

static void on_tick(uv_timer_t *t)
{
    net_ws_hub *h = t->data;
    uint64_t now = uv_hrtime();
    net_ws_msg *ping = NULL;
    for (net_ws_conn *c = h->conns, *next; c; c = next) {
        next = c->next;
        if (c->ended) continue;
        if (c->closing || now - c->ping_ns < h->ping_ns) continue;
        if (c->awaiting_pong) {
            h->stats.timeouts++;
            conn_end(c, 0, "no pong to the last ping");
            continue;
        }
        if (!ping) ping = control_msg(PNB_WS_OP_PING, (const uint8_t *)"pnb", 3);
        if (!ping) break;
        net_ws_msg_unref(c->ping);
        c->ping = msg_ref(ping);
        c->awaiting_pong = 1;
        c->ping_ns = now;
        conn_flush(c);
    }
    net_ws_msg_unref(ping);
}

net_ws_hub *net_ws_hub_new(uv_loop_t *loop, net_logger log, net_ws_join_fn on_join, void *user)
{
    net_ws_hub *h = calloc(1, sizeof *h);
    if (!h) return NULL;
    h->log = log;
    h->loop = loop;
    h->on_join = on_join;
    h->join_user = user;
    uint64_t ping_ms = net_env_ms("PNB_WS_PING_MS", NET_WS_PING_MS);
    h->ping_ns = ping_ms * 1000000ull;
    uint64_t tick = ping_ms / 4;
    if (tick < TICK_MIN_MS) tick = TICK_MIN_MS;
    if (tick > TICK_MAX_MS) tick = TICK_MAX_MS;
    uv_timer_init(h->loop, &h->tick);
    h->tick.data = h;
    uv_timer_start(&h->tick, on_tick, tick, tick);
    return h;
}

int net_ws_count(const net_ws_hub *h) { return h ? h->nconns : 0; }
int net_ws_full(const net_ws_hub *h) { return h->nconns >= NET_WS_MAX_CLIENTS; }
const net_ws_stats *net_ws_get_stats(const net_ws_hub *h) { return &h->stats; }

static void on_hub_closed(uv_handle_t *hd)
{
    net_ws_hub *h = hd->data;
    /* Owners detach their conns as they close them; any still here must
     * not point at a freed hub. */
    while (h->conns) net_ws_conn_detach(h->conns);
    net_done done = h->done;
    free(h);
    net_done_run(done);
}

void net_ws_hub_close(net_ws_hub *h, void (*done)(void *arg), void *arg)
{
    if (!net_close_begin(h ? &h->closing : NULL, h ? &h->done : NULL, done, arg)) return;
    /* A parting close frame, where the socket takes it now; the owner
     * closes the connection right after, so nothing waits for it.  With a
     * write in flight or queued it is not sent at all, so a frame is never
     * cut by it. */
    uint8_t frame[PNB_WS_HEADER_MAX + PNB_WS_CONTROL_MAX], p[PNB_WS_CONTROL_MAX];
    size_t pn = pnb_ws_close_payload(p, PNB_WS_CLOSE_GOING_AWAY, "bridge stopping");
    size_t fn = pnb_ws_encode(frame, sizeof frame, PNB_WS_OP_CLOSE, p, pn);
    for (net_ws_conn *c = h->conns; c; c = c->next) {
        set_why(c, "bridge stopping");
        if (c->closing) continue;
        c->closing = 1;
        (void)net_conn_try_send(c->conn, frame, fn);
    }
    uv_timer_stop(&h->tick);
    uv_close((uv_handle_t *)&h->tick, on_hub_closed);
}
