/* The control channel's sockets: see net/control.h. */
#include "net/control.h"

#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "net/conn.h"
#include "src/proto/ctlproto.h"

#define CTL_TICK_MS 100u
/* Lines answered per connection per turn of the loop: a status takes about
 * 0.2 ms, so sixteen connections at this bound hold the loop for a few ms
 * at most, and upstream's frames are read between their turns. */
#define CTL_LINES_PER_TURN 4
/* Replies not yet taken by the kernel past which no more lines are read
 * until it takes them: a client that pipelines and reads is slowed to its
 * own pace instead of being closed at NET_CONTROL_BACKLOG.  One that does
 * not read at all is closed when a reply has waited CTL_WRITE_TIMEOUT_MS
 * for the kernel. */
#define CTL_UNSENT_PAUSE (64u * 1024u)
#define CTL_WRITE_TIMEOUT_MS 2000u

typedef struct ctl_conn {
    net_conn conn;             /* first: the connection layer allocates the whole */
    pnb_ctl_lines lines;
    pnb_ctl_session session;
    int opened;
    char *rest;                /* read, not yet taken: reading is stopped meanwhile */
    size_t rest_len, rest_off;
    pnb_log_level level;       /* how the closing is logged, when why is set */
    const char *why;
} ctl_conn;

struct net_control {
    net_bridge_api api;
    net_logger log;
    net_listener *l;
    char token[PNB_TOKEN_MAX];
    uint64_t idle_ms;
    uv_idle_t turn;            /* runs while a connection has lines left over */
    int turn_open;
    int pending;               /* the listener and turn, still closing */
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

static void on_turn(uv_idle_t *h);

/* Answers the lines of data[0..len), at most CTL_LINES_PER_TURN and only
 * while the replies not yet sent stay under CTL_UNSENT_PAUSE; returns the
 * bytes taken.  May close c. */
static size_t take_lines(ctl_conn *k, const char *data, size_t len)
{
    net_conn *c = &k->conn;
    net_control *ctl = control_of(c);
    size_t off = 0;
    int lines = 0;
    while (off < len && !net_conn_is_closing(c) && !net_conn_is_finishing(c) &&
           lines < CTL_LINES_PER_TURN && net_conn_unsent(c) < CTL_UNSENT_PAUSE) {
        size_t used = 0, ll = 0;
        const char *line = NULL;
        int rc = pnb_ctl_lines_feed(&k->lines, data + off, len - off, &used, &line, &ll);
        off += used;
        if (rc == 0) break;
        lines++;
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
    return off;
}

/* Keeps data[0..len) for a later turn and stops reading until it is
 * taken; 0, or -1 when out of memory (c is closed). */
static int keep_rest(ctl_conn *k, const char *data, size_t len)
{
    net_control *ctl = control_of(&k->conn);
    if (!(k->rest = malloc(len))) {
        set_why(k, PNB_LOG_ERROR, "closed: out of memory");
        net_conn_close(&k->conn, NET_DISC_ERROR);
        return -1;
    }
    memcpy(k->rest, data, len);
    k->rest_len = len;
    k->rest_off = 0;
    net_conn_read_stop(&k->conn);
    if (!uv_is_active((uv_handle_t *)&ctl->turn)) uv_idle_start(&ctl->turn, on_turn);
    return 0;
}

static void on_read(net_conn *c, const char *data, size_t len)
{
    ctl_conn *k = (ctl_conn *)c;
    net_control *ctl = control_of(c);
    net_conn_set_deadline(c, ctl->idle_ms);
    size_t used = take_lines(k, data, len);
    if (used < len && !net_conn_is_closing(c) && !net_conn_is_finishing(c))
        keep_rest(k, data + used, len - used);
}

/* A turn of the loop: each connection with lines left over answers its
 * next few (not one whose replies wait for the kernel), and reads again
 * once none is left.  The idle handle stops when no connection has any. */
static void on_turn(uv_idle_t *h)
{
    net_control *ctl = h->data;
    int left = 0;
    for (net_conn *c = net_listener_first(ctl->l); c; c = net_conn_next(c)) {
        ctl_conn *k = (ctl_conn *)c;
        if (!k->rest || net_conn_is_closing(c)) continue;
        if (!net_conn_is_finishing(c))
            k->rest_off += take_lines(k, k->rest + k->rest_off, k->rest_len - k->rest_off);
        if (k->rest_off < k->rest_len && !net_conn_is_closing(c) && !net_conn_is_finishing(c)) {
            /* One waiting for the kernel goes on from on_drain instead. */
            if (net_conn_unsent(c) < CTL_UNSENT_PAUSE) left++;
            continue;
        }
        free(k->rest);
        k->rest = NULL;
        if (!net_conn_is_closing(c) && !net_conn_is_finishing(c)) net_conn_read_start(c);
    }
    if (!left) uv_idle_stop(h);
}

/* The peer is done sending.  Replies still owed are written first: a
 * client may send its requests, then its FIN. */
static void on_drain(net_conn *c)
{
    /* Replies were taken: lines held back for them go on next turn. */
    net_control *ctl = control_of(c);
    if (((ctl_conn *)c)->rest && !uv_is_active((uv_handle_t *)&ctl->turn))
        uv_idle_start(&ctl->turn, on_turn);
}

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
        } else if (why == NET_DISC_TIMEOUT && net_conn_writing(c)) {
            snprintf(text, sizeof text, "closed: it does not read its replies (one waited %u ms)",
                     CTL_WRITE_TIMEOUT_MS);
            set_why(k, PNB_LOG_WARN, text);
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
    free(k->rest);
    k->rest = NULL;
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
    .on_drain = on_drain,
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
                .write_timeout_ms = CTL_WRITE_TIMEOUT_MS,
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
    uv_idle_init(loop, &c->turn);
    c->turn.data = c;
    c->turn_open = 1;
    net_log(&c->log, PNB_LOG_INFO, "control: listening on %s%s", net_listener_address(c->l),
            c->token[0] ? " (token required)" : "");
    *out = c;
    return 0;
}

int net_control_port(const net_control *c) { return c ? net_listener_port(c->l) : -1; }

static void on_part_done(net_control *c)
{
    if (--c->pending > 0) return;
    net_done done = c->done;
    free(c);
    net_done_run(done);
}

static void on_turn_closed(uv_handle_t *h) { on_part_done(h->data); }

static void on_listener_done(void *arg)
{
    net_control *c = arg;
    /* The turn walks the listener's connections: it ends with them. */
    if (c->turn_open) {
        c->turn_open = 0;
        uv_close((uv_handle_t *)&c->turn, on_turn_closed);
        return;
    }
    on_part_done(c);
}

void net_control_close(net_control *c, void (*done)(void *arg), void *arg)
{
    if (!net_close_begin(c ? &c->closing : NULL, c ? &c->done : NULL, done, arg)) return;
    c->pending = 1;
    net_listener_close(c->l, NET_DISC_SHUTDOWN, 0, on_listener_done, c);
}
