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
    pnb_log_level level;       /* how the closing is logged, when why is set */
    const char *why;
    char *rest;                /* read, not yet taken: reading is stopped meanwhile */
    size_t rest_len, rest_off;
    int delayed;               /* rest waits for the address's delay (the deadline) */
} ctl_conn;

/* What one address's wrong tokens cost it. */
typedef struct penalty {
    char ip[NET_CONN_PEER_MAX];  /* "" when the slot is free */
    unsigned fails;
    uint64_t last_ns;            /* the last failure */
    uint64_t next_ns;            /* no request before authentication is handled before */
} penalty;

struct net_control {
    net_bridge_api api;
    net_logger log;
    net_listener *l;
    uv_timer_t logtick;          /* writes the counts the rate limits held back */
    uv_idle_t turn;              /* runs while a connection has input for a turn */
    char token[PNB_TOKEN_MAX];
    uint64_t idle_ms;
    int closing, pending;
    net_done done;
    net_ratelog fail_log, refuse_log;
    char last_fail[NET_CONN_PEER_MAX], last_refused[NET_CONN_PEER_MAX];
    penalty pen[NET_CONTROL_PENALTY_SLOTS];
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

/* ---- wrong tokens -------------------------------------------------------- */

static penalty *penalty_find(net_control *ctl, const char *ip, int make)
{
    penalty *free_slot = NULL, *oldest = NULL;
    for (size_t i = 0; i < NET_CONTROL_PENALTY_SLOTS; i++) {
        penalty *p = &ctl->pen[i];
        if (p->ip[0] && strcmp(p->ip, ip) == 0) return p;
        if (!p->ip[0]) {
            if (!free_slot) free_slot = p;
        } else if (!oldest || p->last_ns < oldest->last_ns) {
            oldest = p;
        }
    }
    if (!make) return NULL;
    /* A full table forgets the address that failed longest ago. */
    penalty *p = free_slot ? free_slot : oldest;
    memset(p, 0, sizeof *p);
    snprintf(p->ip, sizeof p->ip, "%s", ip);
    return p;
}

/* How long a request of ip must wait before it is handled (0: none). */
static uint64_t penalty_wait_ms(net_control *ctl, const char *ip, uint64_t now)
{
    penalty *p = penalty_find(ctl, ip, 0);
    if (!p || now >= p->next_ns) return 0;
    return (p->next_ns - now + 999999u) / 1000000u;
}

/* A failure delays the address's next attempt by a time that doubles with
 * each failure; the delays add up, so parallel connections from one
 * address are handled one after another. */
static void penalty_fail(net_control *ctl, const char *ip, uint64_t now)
{
    penalty *p = penalty_find(ctl, ip, 1);
    if (p->fails && now - p->last_ns > NET_CONTROL_FORGET_MS * 1000000ull) p->fails = 0;
    p->fails++;
    p->last_ns = now;
    uint64_t d = NET_CONTROL_DELAY_MS;
    for (unsigned i = 1; i < p->fails && d < NET_CONTROL_DELAY_MAX_MS; i++) d *= 2;
    if (d > NET_CONTROL_DELAY_MAX_MS) d = NET_CONTROL_DELAY_MAX_MS;
    p->next_ns = (p->next_ns > now ? p->next_ns : now) + d * 1000000ull;
}

static void penalty_clear(net_control *ctl, const char *ip)
{
    penalty *p = penalty_find(ctl, ip, 0);
    if (p) memset(p, 0, sizeof *p);
}

/* Writes what the rate limits held back once their period has passed. */
static void on_logtick(uv_timer_t *t)
{
    net_control *ctl = t->data;
    uint64_t now = uv_hrtime();
    uint64_t n = net_ratelog_flush(&ctl->fail_log, now, NET_CONTROL_LOG_MS);
    if (n)
        net_log(&ctl->log, PNB_LOG_WARN,
                "control: %llu more connections not authenticated (wrong or no token), the "
                "last from %s", (unsigned long long)n, ctl->last_fail);
    n = net_ratelog_flush(&ctl->refuse_log, now, NET_CONTROL_LOG_MS);
    if (n)
        net_log(&ctl->log, PNB_LOG_WARN, "control: %llu more connections refused, the last from %s",
                (unsigned long long)n, ctl->last_refused);
    if (!ctl->fail_log.held && !ctl->refuse_log.held) uv_timer_stop(t);
}

/* Counts one event under r; returns the count to log now (0: held back,
 * and the timer will write it). */
static uint64_t rate_hit(net_control *ctl, net_ratelog *r)
{
    uint64_t n = net_ratelog_hit(r, uv_hrtime(), NET_CONTROL_LOG_MS);
    if (!n && !ctl->closing && !uv_is_active((uv_handle_t *)&ctl->logtick))
        uv_timer_start(&ctl->logtick, on_logtick, 1000, 1000);
    return n;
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

/* Input read and not yet taken waits in k->rest while reading is stopped.
 * Two things make it wait, and each resumes it: the turn's line budget or
 * replies the kernel has not taken (the idle handle, on_turn, and on_drain
 * for the latter), and the wrong-token delay of the connection's address
 * (the connection's deadline, on_deadline; k->delayed is set meanwhile). */

static void on_turn(uv_idle_t *h);

/* The session said yes to the token: the connection moves to the
 * authenticated pool, or is told there is no room.  0 when it may go on. */
static int admit_authed(ctl_conn *k, char **out)
{
    net_control *ctl = control_of(&k->conn);
    penalty_clear(ctl, k->conn.ip);
    if (net_conn_authed(&k->conn) == 0) return 0;
    free(*out);
    *out = NULL;
    size_t n = 0;
    char *e = pnb_ctl_error_line("too many control connections", &n);
    if (rate_hit(ctl, &ctl->refuse_log))
        net_log(&ctl->log, PNB_LOG_WARN,
                "control: %s refused: %d authenticated connections already, the most allowed",
                net_conn_peer(&k->conn), NET_CONTROL_MAX_CONNS);
    snprintf(ctl->last_refused, sizeof ctl->last_refused, "%s", net_conn_peer(&k->conn));
    conn_finish(k, e, n);
    return -1;
}

static void on_failed(ctl_conn *k)
{
    net_control *ctl = control_of(&k->conn);
    uint64_t now = uv_hrtime();
    penalty_fail(ctl, k->conn.ip, now);
    snprintf(ctl->last_fail, sizeof ctl->last_fail, "%s", net_conn_peer(&k->conn));
    uint64_t n = rate_hit(ctl, &ctl->fail_log);
    if (n == 1)
        net_log(&ctl->log, PNB_LOG_WARN, "control: %s: not authenticated; closing",
                net_conn_peer(&k->conn));
    else if (n > 1)
        net_log(&ctl->log, PNB_LOG_WARN,
                "control: %s: not authenticated; closing (%llu such connections in the last "
                "%u s)", net_conn_peer(&k->conn), (unsigned long long)n,
                NET_CONTROL_LOG_MS / 1000u);
}

static int conn_live(const net_conn *c)
{
    return !net_conn_is_closing(c) && !net_conn_is_finishing(c);
}

/* Answers the lines of data[0..len), at most CTL_LINES_PER_TURN and only
 * while the replies not yet sent stay under CTL_UNSENT_PAUSE; before
 * authentication, not while the address's delay runs (k->delayed is set
 * and the deadline moved to its end).  Returns the bytes taken; may close
 * c. */
static size_t take_lines(ctl_conn *k, const char *data, size_t len)
{
    net_conn *c = &k->conn;
    net_control *ctl = control_of(c);
    size_t off = 0;
    int lines = 0;
    while (off < len && conn_live(c) && lines < CTL_LINES_PER_TURN && !k->session.waiting &&
           net_conn_unsent(c) < CTL_UNSENT_PAUSE) {
        if (!k->session.authed) {
            /* Checked before the bytes reach the line assembler, so that
             * what waits is only ever input not yet fed. */
            uint64_t wait = penalty_wait_ms(ctl, c->ip, uv_hrtime());
            if (wait) {
                k->delayed = 1;
                net_conn_set_deadline(c, wait);
                break;
            }
        }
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
        int was_authed = k->session.authed;
        char *out = NULL;
        size_t n = 0;
        int verdict = pnb_ctl_session_line(&k->session, line, ll, &out, &n);
        if (verdict < 0) {
            set_why(k, PNB_LOG_ERROR, "closed: out of memory");
            net_conn_close(c, NET_DISC_ERROR);
            break;
        }
        if (verdict == PNB_CTL_CLOSE) {
            on_failed(k);
            conn_finish(k, out, n);
            break;
        }
        /* The reply comes once the bridge has opened the recording
         * (on_later); the lines after it wait for it, in order. */
        if (verdict == PNB_CTL_DEFER) break;
        if (k->session.authed && (!was_authed || !net_conn_is_authed(c)) &&
            admit_authed(k, &out) != 0)
            break;
        if (out) conn_send(k, out, n);
    }
    return off;
}

/* Starts the turn unless k's input waits for its delay, for a deferred
 * reply or for the kernel. */
static void turn_want(ctl_conn *k)
{
    net_control *ctl = control_of(&k->conn);
    if (k->rest && !k->delayed && !k->session.waiting &&
        net_conn_unsent(&k->conn) < CTL_UNSENT_PAUSE &&
        !uv_is_active((uv_handle_t *)&ctl->turn))
        uv_idle_start(&ctl->turn, on_turn);
}

/* Keeps data[0..len) as k's pending input and stops reading until it is
 * taken; may close c (out of memory). */
static void keep_rest(ctl_conn *k, const char *data, size_t len)
{
    if (!(k->rest = malloc(len))) {
        set_why(k, PNB_LOG_ERROR, "closed: out of memory");
        net_conn_close(&k->conn, NET_DISC_ERROR);
        return;
    }
    memcpy(k->rest, data, len);
    k->rest_len = len;
    k->rest_off = 0;
    net_conn_read_stop(&k->conn);
    turn_want(k);
}

/* Takes what it may of k's pending input; once none is left, reads again
 * (or finishes, when the peer's FIN came meanwhile).  Returns 1 when input
 * is left for the next turn. */
static int rest_take(ctl_conn *k)
{
    net_conn *c = &k->conn;
    if (conn_live(c)) k->rest_off += take_lines(k, k->rest + k->rest_off, k->rest_len - k->rest_off);
    if (k->rest_off < k->rest_len && conn_live(c))
        return !k->delayed && !k->session.waiting && net_conn_unsent(c) < CTL_UNSENT_PAUSE;
    free(k->rest);
    k->rest = NULL;
    if (!conn_live(c)) return 0;
    if (net_conn_eof(c)) net_conn_finish(c, NET_CONTROL_LINGER_MS);
    else net_conn_read_start(c);
    return 0;
}

static void on_read(net_conn *c, const char *data, size_t len)
{
    ctl_conn *k = (ctl_conn *)c;
    net_conn_set_deadline(c, control_of(c)->idle_ms);
    size_t used = take_lines(k, data, len);
    if (used < len && conn_live(c)) keep_rest(k, data + used, len - used);
}

/* A turn of the loop: each connection with input left over answers its
 * next few lines (not one whose replies wait for the kernel, nor one
 * waiting out its delay).  The idle handle stops when none is left. */
static void on_turn(uv_idle_t *h)
{
    net_control *ctl = h->data;
    int left = 0;
    for (net_conn *c = net_listener_first(ctl->l); c; c = net_conn_next(c)) {
        ctl_conn *k = (ctl_conn *)c;
        if (!k->rest || k->delayed || k->session.waiting || net_conn_is_closing(c)) continue;
        left += rest_take(k);
    }
    if (!left) uv_idle_stop(h);
}

/* Replies were taken: input held back for them goes on next turn. */
static void on_drain(net_conn *c) { turn_want((ctl_conn *)c); }

/* The peer is done sending.  Replies still owed are written first: a
 * client may send its requests, then its FIN.  Input still pending is
 * answered first: rest_take finishes once it is taken. */
static void on_eof(net_conn *c)
{
    ctl_conn *k = (ctl_conn *)c;
    if (!k->rest && !k->session.waiting) net_conn_finish(c, NET_CONTROL_LINGER_MS);
}

/* A deferred reply (record start, once its file is open): sent, then the
 * input that waited for it goes on. */
static void on_later(void *arg, char *reply, size_t len)
{
    ctl_conn *k = arg;
    net_conn *c = &k->conn;
    if (!conn_live(c)) {
        free(reply);
        return;
    }
    if (!reply) {
        set_why(k, PNB_LOG_ERROR, "closed: out of memory");
        net_conn_close(c, NET_DISC_ERROR);
        return;
    }
    conn_send(k, reply, len);
    if (!conn_live(c)) return;
    if (k->rest) turn_want(k);
    else if (net_conn_eof(c)) net_conn_finish(c, NET_CONTROL_LINGER_MS);
}

static void on_deadline(net_conn *c)
{
    ctl_conn *k = (ctl_conn *)c;
    if (k->delayed) {
        /* The address's delay has passed: its input goes on. */
        k->delayed = 0;
        net_conn_set_deadline(c, control_of(c)->idle_ms);
        if (rest_take(k)) turn_want(k);
        return;
    }
    set_why(k, PNB_LOG_INFO, "closed: idle");
    net_conn_close(c, NET_DISC_TIMEOUT);
}

/* ---- opening and closing ------------------------------------------------- */

static void on_open(net_conn *c)
{
    ctl_conn *k = (ctl_conn *)c;
    net_control *ctl = control_of(c);
    pnb_ctl_lines_init(&k->lines, PNB_CTL_LINE_MAX);
    pnb_ctl_session_init(&k->session, &ctl->api.ops->ctl, ctl->api.ctx, ctl->token);
    pnb_ctl_session_set_later(&k->session, on_later, k);
    k->opened = 1;
    /* Without a token there is no pool of unauthenticated connections:
     * this returns 0. */
    if (k->session.authed) (void)net_conn_authed(c);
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
        } else if (why == NET_DISC_LIMIT) {
            /* Debug: a connection flood makes one of these per accept. */
            set_why(k, PNB_LOG_DEBUG,
                    "closed: not authenticated, its place given to a newer connection");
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
    if (k->opened) {
        pnb_ctl_lines_free(&k->lines);
        pnb_ctl_session_abandon(&k->session);
    }
    free(k->rest);
    k->rest = NULL;
}

static void on_refuse(net_listener *l, const char *peer, const char *why)
{
    net_control *ctl = net_listener_user(l);
    snprintf(ctl->last_refused, sizeof ctl->last_refused, "%s", peer);
    uint64_t n = rate_hit(ctl, &ctl->refuse_log);
    if (!n) return;
    const char *what = strcmp(why, "max_conns") == 0    ? "connections already, the most allowed"
                       : strcmp(why, "max_per_ip") == 0 ? "from its address already"
                       : strcmp(why, "fds") == 0        ? "file descriptors left in reserve"
                                                        : NULL;
    char more[64] = "";
    if (n > 1) snprintf(more, sizeof more, " (%llu refusals in the last %u s)",
                        (unsigned long long)n, NET_CONTROL_LOG_MS / 1000u);
    if (what)
        net_log(&ctl->log, PNB_LOG_WARN, "control: %s refused: %s%s", peer, what, more);
    else
        net_log(&ctl->log, PNB_LOG_WARN, "control: a connection could not be accepted: %s%s",
                why, more);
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
                      const pnb_endpoint *ep, const net_control_opts *opts, pnb_err *err)
{
    *out = NULL;
    if (!ep->enabled) return 0;
    const char *token = opts->token ? opts->token : "";
    if (strlen(token) >= PNB_TOKEN_MAX) return pnb_err_set(err, "control token too long");
    net_control *c = calloc(1, sizeof *c);
    if (!c) return pnb_err_set(err, "out of memory");
    c->api = *api;
    c->log = net_bridge_api_logger(api);
    snprintf(c->token, sizeof c->token, "%s", token);
    c->idle_ms = net_env_ms("PNB_CONTROL_IDLE_MS", NET_CONTROL_IDLE_MS);
    size_t rn = 0;
    char *refusal = pnb_ctl_error_line("too many control connections", &rn);
    int authed_at_once = c->token[0] == '\0';
    net_listener_opts lo = {
        .host = ep->host,
        .port = ep->port,
        .resolve = 1,
        .lim = {.max_conns = NET_CONTROL_MAX_CONNS,
                .max_per_ip = opts->max_per_ip,
                .max_preauth = authed_at_once ? 0 : NET_CONTROL_MAX_PREAUTH,
                .auth_ms = authed_at_once ? 0 : opts->auth_ms,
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
    uv_timer_init(loop, &c->logtick);
    c->logtick.data = c;
    uv_idle_init(loop, &c->turn);
    c->turn.data = c;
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

static void on_handle_closed(uv_handle_t *h) { on_part_done(h->data); }

static void on_listener_done(void *arg)
{
    net_control *c = arg;
    /* The turn walks the listener's connections: it ends with them. */
    uv_close((uv_handle_t *)&c->turn, on_handle_closed);
    on_part_done(c);
}

void net_control_close(net_control *c, void (*done)(void *arg), void *arg)
{
    if (!net_close_begin(c ? &c->closing : NULL, c ? &c->done : NULL, done, arg)) return;
    c->pending = 3;
    uv_close((uv_handle_t *)&c->logtick, on_handle_closed);
    net_listener_close(c->l, NET_DISC_SHUTDOWN, 0, on_listener_done, c);
}
