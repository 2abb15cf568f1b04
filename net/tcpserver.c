/* A broadcast TCP server on the connection layer: see net/tcpserver.h for
 * the policy, net/conn.h for how a client is written and closed. */
#include "net/tcpserver.h"

#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define QUEUE_MAX 65536        /* messages queued per client, whatever their size */

struct net_tcpserver {
    net_listener *l;
    net_tcpserver_opts opts;
    char host[64];
    int closing, flushing;
    net_done done;
    net_tcpserver_stats stats;
};

static void logf_(net_tcpserver *s, const char *fmt, ...) PNB_PRINTF(2, 3);
static void logf_(net_tcpserver *s, const char *fmt, ...)
{
    if (!s->opts.log) return;
    char line[512];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(line, sizeof line, fmt, ap);
    va_end(ap);
    s->opts.log(s->opts.log_user, line);
}

static net_tcpserver *server_of(const net_conn *c)
{
    return net_listener_user(net_conn_listener(c));
}

/* ---- the connection layer's hooks ---------------------------------------- */

static void on_open(net_conn *c)
{
    net_tcpserver *s = server_of(c);
    s->stats.accepted++;
    logf_(s, "client %s connected (%d clients)", net_conn_peer(c),
          net_listener_count(s->l));
}

static void on_sent(net_conn *c, net_msg *const *msgs, int n, size_t bytes)
{
    (void)msgs;
    (void)n;
    server_of(c)->stats.bytes_sent += bytes;
}

static void on_drop(net_conn *c, int n, int first)
{
    net_tcpserver *s = server_of(c);
    s->stats.dropped_messages += (uint64_t)n;
    if (first) logf_(s, "client %s is slow: dropping its oldest messages", net_conn_peer(c));
}

static void on_close(net_conn *c, net_disc_reason why)
{
    net_tcpserver *s = server_of(c);
    s->stats.closed++;
    const char *peer = net_conn_peer(c);
    int left = net_listener_count(s->l);
    int e = net_conn_error(c);
    if (why == NET_DISC_BACKLOG) {
        s->stats.slow_closed++;
        logf_(s, "client %s closed: too slow (queue over its cap) (%d clients)", peer, left);
    } else if (why == NET_DISC_SHUTDOWN) {
        /* Closed by net_tcpserver_close: at once, or when the flush timed out. */
        if (s->flushing) logf_(s, "client %s closed: flush timed out (%d clients)", peer, left);
    } else if (s->closing) {
        /* Flushed and shut down: nothing to say. */
    } else if (e && e != UV_EOF && why == NET_DISC_ERROR) {
        logf_(s, "client %s closed: %s (%d clients)", peer, uv_strerror(e), left);
    } else {
        logf_(s, "client %s disconnected (%d clients)", peer, left);
    }
    if (net_conn_dropped(c))
        logf_(s, "client %s: %llu messages dropped in all", peer,
              (unsigned long long)net_conn_dropped(c));
}

static void on_refuse(net_listener *l, const char *peer, const char *why)
{
    net_tcpserver *s = net_listener_user(l);
    (void)peer;
    (void)why;
    s->stats.refused++;
    logf_(s, "connection refused (%d clients, the most allowed)", net_listener_count(l));
}

/* Clients have nothing to say: what they send is read and discarded (no
 * on_read), so their socket never fills. */
static const net_conn_ops tcpserver_ops = {
    .on_open = on_open,
    .on_sent = on_sent,
    .on_drop = on_drop,
    .on_close = on_close,
    .on_refuse = on_refuse,
};

/* ---- the server ----------------------------------------------------------- */

int net_tcpserver_start(uv_loop_t *loop, const net_tcpserver_opts *opts, net_tcpserver **out,
                        pnb_err *err)
{
    *out = NULL;
    const char *host = opts->host ? opts->host : "127.0.0.1";
    net_tcpserver *s = calloc(1, sizeof *s);
    if (!s) return pnb_err_set(err, "out of memory");
    s->opts = *opts;
    snprintf(s->host, sizeof s->host, "%s", host);
    s->opts.host = s->host;
    if (!s->opts.pending_cap) s->opts.pending_cap = NET_TCPSERVER_DEFAULT_CAP;
    net_listener_opts lo = {
        .host = host,
        .port = opts->port,
        .lim = {.max_conns = opts->max_clients,
                .queue_max = QUEUE_MAX,
                .queue_bytes = s->opts.pending_cap,
                .overflow = opts->overflow == NET_OVERFLOW_CLOSE ? NET_OVERFLOW_CLOSE
                                                                 : NET_OVERFLOW_DROP_OLDEST,
                /* Frames are small and time-critical: no Nagle delay, and
                 * each message to the kernel in a write call of its own
                 * while the socket takes it (net/conn.c). */
                .nodelay = 1,
                .try_write = 1},
        .ops = &tcpserver_ops,
        .user = s,
        .conn_size = sizeof(net_conn),
    };
    if (strlen(host) >= sizeof s->host) {
        free(s);
        return pnb_err_set(err, "cannot listen on %s:%d: not an IP address", host, opts->port);
    }
    if (net_listener_start(&s->l, loop, &lo, err) != 0) {
        free(s);
        return -1;
    }
    *out = s;
    return 0;
}

const char *net_tcpserver_address(const net_tcpserver *s) { return net_listener_address(s->l); }
int net_tcpserver_port(const net_tcpserver *s) { return net_listener_port(s->l); }
size_t net_tcpserver_nclients(const net_tcpserver *s)
{
    return (size_t)net_listener_count(s->l);
}
const net_tcpserver_stats *net_tcpserver_get_stats(const net_tcpserver *s) { return &s->stats; }

int net_tcpserver_broadcast(net_tcpserver *s, const void *data, size_t len)
{
    if (s->closing || len == 0) return 0;
    s->stats.messages++;
    if (net_listener_count(s->l) == 0) return 0;
    net_msg *m = net_msg_new(len);
    if (!m) return -1;
    memcpy(m->data, data, len);
    m->len = len;
    for (net_conn *c = net_listener_first(s->l), *next; c; c = next) {
        next = net_conn_next(c); /* a send may close c, never free it */
        net_conn_send(c, m);
        net_conn_flush(c);
    }
    net_msg_unref(m);
    return 0;
}

static void on_listener_done(void *arg)
{
    net_tcpserver *s = arg;
    net_done done = s->done;
    free(s);
    net_done_run(done);
}

void net_tcpserver_close(net_tcpserver *s, unsigned flush_ms, void (*done)(void *arg),
                         void *arg)
{
    if (!net_close_begin(&s->closing, &s->done, done, arg)) return;
    s->flushing = flush_ms > 0;
    net_listener_close(s->l, NET_DISC_SHUTDOWN, flush_ms, on_listener_done, s);
}
