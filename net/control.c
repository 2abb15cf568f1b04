/* The control channel's sockets: see net/control.h. */
#include "net/control.h"

#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "net/conn.h"
#include "src/proto/ctlproto.h"

#define CTL_TICK_MS 100u

typedef struct ctl_conn {
    net_conn conn;             /* first: the connection layer allocates the whole */
    pnb_ctl_lines lines;
    pnb_ctl_session session;
    int opened;
    pnb_log_level level;       /* how the closing is logged, when why is set */
    const char *why;
} ctl_conn;

struct net_control {
    net_bridge_api api;
    net_logger log;
    net_listener *l;
    char token[PNB_TOKEN_MAX];
    uint64_t idle_ms;
    int closing;
    net_done done;
};

static net_control *control_of(const net_conn *c)
{
    return net_listener_user(net_conn_listener(c));
}

/* Sets how the coming close is logged (the first reason given wins). */
static void set_why(ctl_conn *k, pnb_log_level level, const char *why)
{
    if (k->why) return;
    k->level = level;
    k->why = why;
}

/* ---- writing ----------------------------------------------------------- */

/* Queues a reply (taking data) and starts a write when none is in flight;
 * may close k. */
static void conn_send(ctl_conn *k, char *data, size_t len)
{
    net_msg *m = net_msg_take(data, len);
    if (!m) {
        set_why(k, PNB_LOG_ERROR, "closed: out of memory");
        net_conn_close(&k->conn, NET_DISC_ERROR);
        return;
    }
    net_conn_send(&k->conn, m);
    net_msg_unref(m);
    net_conn_flush(&k->conn);
}

/* Sends a last reply, then closes gracefully. */
static void conn_finish(ctl_conn *k, char *data, size_t len)
{
    if (data) conn_send(k, data, len);
    net_conn_finish(&k->conn, NET_CONTROL_LINGER_MS);
}

/* ---- reading ----------------------------------------------------------- */

static void on_read(net_conn *c, const char *data, size_t len)
{
    ctl_conn *k = (ctl_conn *)c;
    net_control *ctl = control_of(c);
    net_conn_set_deadline(c, ctl->idle_ms);
    size_t off = 0;
    while (off < len && !net_conn_is_closing(c) && !net_conn_is_finishing(c)) {
        size_t used = 0, ll = 0;
        const char *line = NULL;
        int rc = pnb_ctl_lines_feed(&k->lines, data + off, len - off, &used, &line, &ll);
        off += used;
        if (rc == 0) break;
        if (rc == PNB_CTL_LINE_TOO_LONG) {
            char msg[96];
            size_t n = 0;
            snprintf(msg, sizeof msg, "request line longer than %d bytes", PNB_CTL_LINE_MAX);
            net_log(&ctl->log, PNB_LOG_WARN, "control: %s: %s; closing", net_conn_peer(c), msg);
            char *e = pnb_ctl_error_line(msg, &n);
            conn_finish(k, e, n);
            break;
        }
        if (rc < 0) {
            set_why(k, PNB_LOG_ERROR, "closed: out of memory");
            net_conn_close(c, NET_DISC_ERROR);
            break;
        }
        char *out = NULL;
        size_t n = 0;
        int verdict = pnb_ctl_session_line(&k->session, line, ll, &out, &n);
        if (verdict < 0) {
            set_why(k, PNB_LOG_ERROR, "closed: out of memory");
            net_conn_close(c, NET_DISC_ERROR);
            break;
        }
        if (k->session.authed) net_conn_authed(c);
        if (verdict == PNB_CTL_CLOSE) {
            net_log(&ctl->log, PNB_LOG_WARN, "control: %s: not authenticated; closing",
                    net_conn_peer(c));
            conn_finish(k, out, n);
            break;
        }
        if (out) conn_send(k, out, n);
    }
}

/* The peer is done sending.  Replies still owed are written first: a
 * client may send its requests, then its FIN. */
static void on_eof(net_conn *c)
{
    net_conn_finish(c, NET_CONTROL_LINGER_MS);
}

static void on_deadline(net_conn *c)
{
    set_why((ctl_conn *)c, PNB_LOG_INFO, "closed: idle");
    net_conn_close(c, NET_DISC_TIMEOUT);
}

/* ---- opening and closing ------------------------------------------------- */

static void on_open(net_conn *c)
{
    ctl_conn *k = (ctl_conn *)c;
    net_control *ctl = control_of(c);
    pnb_ctl_lines_init(&k->lines, PNB_CTL_LINE_MAX);
    pnb_ctl_session_init(&k->session, &ctl->api.ops->ctl, ctl->api.ctx, ctl->token);
    k->opened = 1;
    if (k->session.authed) net_conn_authed(c);
    net_conn_set_deadline(c, ctl->idle_ms);
    net_log(&ctl->log, PNB_LOG_INFO, "control: %s connected (%d connections)",
            net_conn_peer(c), net_listener_count(net_conn_listener(c)));
}

static void on_close(net_conn *c, net_disc_reason why)
{
    ctl_conn *k = (ctl_conn *)c;
    net_control *ctl = control_of(c);
    char text[128];
    if (!k->why) {
        int e = net_conn_error(c);
        if (why == NET_DISC_BACKLOG) {
            set_why(k, PNB_LOG_WARN, "closed: it does not read its replies (over 1 MiB unsent)");
        } else if (why == NET_DISC_TIMEOUT) {
            set_why(k, PNB_LOG_INFO, "closed: not authenticated in time");
        } else if (why == NET_DISC_ERROR && e) {
            snprintf(text, sizeof text, "closed: %s", uv_strerror(e));
            set_why(k, PNB_LOG_INFO, text);
        } else if (why == NET_DISC_CLOSED) {
            set_why(k, PNB_LOG_DEBUG, "closed");
        }
    }
    if (k->why)
        net_log(&ctl->log, k->level, "control: %s %s (%d connections)", net_conn_peer(c),
                k->why, net_listener_count(net_conn_listener(c)));
    k->why = NULL; /* it may point at text, gone with this frame */
}

static void on_free(net_conn *c)
{
    ctl_conn *k = (ctl_conn *)c;
    if (k->opened) pnb_ctl_lines_free(&k->lines);
}

static void on_refuse(net_listener *l, const char *peer, const char *why)
{
    net_control *ctl = net_listener_user(l);
    (void)why;
    net_log(&ctl->log, PNB_LOG_WARN,
            "control: %s refused: %d connections already, the most allowed", peer,
            NET_CONTROL_MAX_CONNS);
}

static const net_conn_ops control_ops = {
    .on_open = on_open,
    .on_read = on_read,
    .on_eof = on_eof,
    .on_deadline = on_deadline,
    .on_close = on_close,
    .on_free = on_free,
    .on_refuse = on_refuse,
};

/* ---- start and close --------------------------------------------------- */

int net_control_start(net_control **out, uv_loop_t *loop, const net_bridge_api *api,
                      const pnb_endpoint *ep, const char *token, pnb_err *err)
{
    *out = NULL;
    if (!ep->enabled) return 0;
    if (token && strlen(token) >= PNB_TOKEN_MAX) return pnb_err_set(err, "control token too long");
    net_control *c = calloc(1, sizeof *c);
    if (!c) return pnb_err_set(err, "out of memory");
    c->api = *api;
    c->log = net_bridge_api_logger(api);
    snprintf(c->token, sizeof c->token, "%s", token ? token : "");
    c->idle_ms = net_env_ms("PNB_CONTROL_IDLE_MS", NET_CONTROL_IDLE_MS);
    size_t rn = 0;
    char *refusal = pnb_ctl_error_line("too many control connections", &rn);
    net_listener_opts lo = {
        .host = ep->host,
        .port = ep->port,
        .resolve = 1,
        .lim = {.max_conns = NET_CONTROL_MAX_CONNS,
                .backlog_bytes = NET_CONTROL_BACKLOG,
                .nodelay = 1,
                .tick_ms = CTL_TICK_MS},
        .refusal = refusal,
        .refusal_len = rn,
        .ops = &control_ops,
        .user = c,
        .conn_size = sizeof(ctl_conn),
    };
    int rc = refusal ? net_listener_start(&c->l, loop, &lo, err)
                     : pnb_err_set(err, "out of memory");
    free(refusal);
    if (rc != 0) {
        pnb_err_prefix(err, "control channel");
        free(c);
        return -1;
    }
    net_log(&c->log, PNB_LOG_INFO, "control: listening on %s%s", net_listener_address(c->l),
            c->token[0] ? " (token required)" : "");
    *out = c;
    return 0;
}

int net_control_port(const net_control *c) { return c ? net_listener_port(c->l) : -1; }

static void on_listener_done(void *arg)
{
    net_control *c = arg;
    net_done done = c->done;
    free(c);
    net_done_run(done);
}

void net_control_close(net_control *c, void (*done)(void *arg), void *arg)
{
    if (!net_close_begin(c ? &c->closing : NULL, c ? &c->done : NULL, done, arg)) return;
    net_listener_close(c->l, NET_DISC_SHUTDOWN, 0, on_listener_done, c);
}
