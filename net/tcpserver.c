/* A broadcast TCP server on libuv: see net/tcpserver.h for the policy. */
#include "net/tcpserver.h"

#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define GATHER_MAX 64          /* messages per writev */
#define QUEUE_MAX 65536        /* messages queued per client, whatever their size */

/* A broadcast message, shared by every client queue that holds it. */
typedef struct msg {
    uint32_t refs;
    size_t len;
    uint8_t data[];
} msg;

typedef struct client {
    uv_tcp_t tcp;                /* handle; the client is freed in its close callback */
    uv_write_t wreq;
    uv_shutdown_t sreq;
    net_tcpserver *srv;
    struct client *prev, *next;
    msg **q;                     /* ring of queued messages, (qcap), qcap a power of 2 */
    size_t qcap, qhead, qlen;
    size_t qbytes;               /* bytes queued (not counting the write in flight) */
    msg *fly[GATHER_MAX];        /* the write in flight */
    uv_buf_t bufs[GATHER_MAX];
    size_t nfly;
    int writing, closing, shutting;
    int dropping;                /* inside a drop episode (logged once) */
    uint64_t dropped;
    char peer[64];
} client;

struct net_tcpserver {
    uv_loop_t *loop;
    uv_tcp_t listener;
    uv_timer_t flush_timer;
    net_tcpserver_opts opts;
    char host[64];
    char addr[96];
    int port;
    client *clients;             /* every client not yet freed, closing ones too */
    size_t nactive;              /* clients not closing */
    int closing, timer_closing;
    int open_handles;
    void (*done)(void *arg);
    void *done_arg;
    net_tcpserver_stats stats;
    char scratch[16384];         /* where client input is read and discarded */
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

static void msg_release(msg *m)
{
    if (--m->refs == 0) free(m);
}

/* ---- closing ---------------------------------------------------------- */

static void server_check_done(net_tcpserver *s);

static void on_server_handle_closed(uv_handle_t *h)
{
    net_tcpserver *s = h->data;
    s->open_handles--;
    server_check_done(s);
}

static void server_check_done(net_tcpserver *s)
{
    if (!s->closing) return;
    if (!s->clients && !s->timer_closing) {
        s->timer_closing = 1;
        uv_close((uv_handle_t *)&s->flush_timer, on_server_handle_closed);
    }
    if (s->open_handles == 0) {
        void (*done)(void *) = s->done;
        void *arg = s->done_arg;
        free(s);
        if (done) done(arg);
    }
}

static void on_client_closed(uv_handle_t *h)
{
    client *c = h->data;
    net_tcpserver *s = c->srv;
    /* A write in flight was cancelled (its callback ran before this one),
     * so only the queue is left to release. */
    while (c->qlen) {
        msg_release(c->q[c->qhead]);
        c->qhead = (c->qhead + 1) & (c->qcap - 1);
        c->qlen--;
    }
    if (c->prev) c->prev->next = c->next;
    else s->clients = c->next;
    if (c->next) c->next->prev = c->prev;
    free(c->q);
    free(c);
    s->open_handles--;
    server_check_done(s);
}

static void client_close(client *c, const char *why)
{
    if (c->closing) return;
    c->closing = 1;
    net_tcpserver *s = c->srv;
    s->nactive--;
    s->stats.closed++;
    if (why)
        logf_(s, "client %s %s (%zu clients)", c->peer, why, s->nactive);
    if (c->dropped) logf_(s, "client %s: %llu messages dropped in all", c->peer,
                          (unsigned long long)c->dropped);
    uv_close((uv_handle_t *)&c->tcp, on_client_closed);
}

static void on_shutdown(uv_shutdown_t *req, int status)
{
    client *c = pnb_container_of(req, client, sreq);
    (void)status;
    client_close(c, NULL);
}

static void client_shutdown(client *c)
{
    if (c->shutting || c->closing) return;
    c->shutting = 1;
    if (uv_shutdown(&c->sreq, (uv_stream_t *)&c->tcp, on_shutdown) < 0) client_close(c, NULL);
}

/* ---- writing ---------------------------------------------------------- */

static void client_kick(client *c);

static void on_write(uv_write_t *req, int status)
{
    client *c = pnb_container_of(req, client, wreq);
    net_tcpserver *s = c->srv;
    for (size_t i = 0; i < c->nfly; i++) {
        if (status == 0) s->stats.bytes_sent += c->fly[i]->len;
        msg_release(c->fly[i]);
    }
    c->nfly = 0;
    c->writing = 0;
    if (c->closing) return;
    if (status < 0) {
        char why[128];
        snprintf(why, sizeof why, "closed: write failed: %s", uv_strerror(status));
        client_close(c, why);
        return;
    }
    client_kick(c);
}

/* Starts the next write if none is in flight: everything queued, up to
 * GATHER_MAX messages, in one writev.  A draining client with nothing left
 * gets its FIN. */
static void client_kick(client *c)
{
    if (c->writing || c->closing || c->shutting) return;
    if (c->qlen == 0) {
        c->dropping = 0;
        if (c->srv->closing) client_shutdown(c);
        return;
    }
    size_t n = c->qlen < GATHER_MAX ? c->qlen : GATHER_MAX;
    for (size_t i = 0; i < n; i++) {
        msg *m = c->q[c->qhead];
        c->qhead = (c->qhead + 1) & (c->qcap - 1);
        c->qlen--;
        c->qbytes -= m->len;
        c->fly[i] = m;
        c->bufs[i] = uv_buf_init((char *)m->data, (unsigned)m->len);
    }
    c->nfly = n;
    c->writing = 1;
    int rc = uv_write(&c->wreq, (uv_stream_t *)&c->tcp, c->bufs, (unsigned)n, on_write);
    if (rc < 0) {
        for (size_t i = 0; i < n; i++) msg_release(c->fly[i]);
        c->nfly = 0;
        c->writing = 0;
        char why[128];
        snprintf(why, sizeof why, "closed: write failed: %s", uv_strerror(rc));
        client_close(c, why);
    }
}

static void drop_oldest(client *c)
{
    msg *old = c->q[c->qhead];
    c->qhead = (c->qhead + 1) & (c->qcap - 1);
    c->qlen--;
    c->qbytes -= old->len;
    msg_release(old);
    c->dropped++;
    c->srv->stats.dropped_messages++;
    if (!c->dropping) {
        c->dropping = 1;
        logf_(c->srv, "client %s is slow: dropping its oldest messages", c->peer);
    }
}

/* Queues m for c under the overflow policy; may close c. */
static void client_enqueue(client *c, msg *m)
{
    net_tcpserver *s = c->srv;
    size_t cap = s->opts.pending_cap;
    int over = c->qbytes + m->len > cap || c->qlen >= QUEUE_MAX;
    if (over && c->qlen > 0 && s->opts.overflow == NET_OVERFLOW_CLOSE) {
        s->stats.slow_closed++;
        client_close(c, "closed: too slow (queue over its cap)");
        return;
    }
    /* The newest message always fits an empty queue, even when it alone is
     * over the cap: dropping it would starve the client for good. */
    while (c->qlen > 0 && (c->qbytes + m->len > cap || c->qlen >= QUEUE_MAX)) drop_oldest(c);
    if (c->qlen == c->qcap) {
        size_t ncap = c->qcap ? c->qcap * 2 : 64;
        msg **nq = malloc(ncap * sizeof *nq);
        if (!nq) {
            client_close(c, "closed: out of memory");
            return;
        }
        for (size_t i = 0; i < c->qlen; i++) nq[i] = c->q[(c->qhead + i) & (c->qcap - 1)];
        free(c->q);
        c->q = nq;
        c->qcap = ncap;
        c->qhead = 0;
    }
    c->q[(c->qhead + c->qlen) & (c->qcap - 1)] = m;
    c->qlen++;
    c->qbytes += m->len;
    m->refs++;
    client_kick(c);
}

int net_tcpserver_broadcast(net_tcpserver *s, const void *data, size_t len)
{
    if (s->closing || len == 0) return 0;
    s->stats.messages++;
    if (s->nactive == 0) return 0;
    msg *m = malloc(sizeof *m + len);
    if (!m) return -1;
    m->refs = 1;
    m->len = len;
    memcpy(m->data, data, len);
    for (client *c = s->clients; c; c = c->next)
        if (!c->closing && !c->shutting) client_enqueue(c, m);
    msg_release(m);
    return 0;
}

/* ---- reading and accepting -------------------------------------------- */

static void on_alloc(uv_handle_t *h, size_t suggested, uv_buf_t *buf)
{
    client *c = h->data;
    (void)suggested;
    *buf = uv_buf_init(c->srv->scratch, sizeof c->srv->scratch);
}

static void on_read(uv_stream_t *st, ssize_t nread, const uv_buf_t *buf)
{
    client *c = st->data;
    (void)buf;
    if (nread >= 0) return; /* clients have nothing to say: discard */
    if (nread == UV_EOF) client_close(c, "disconnected");
    else {
        char why[128];
        snprintf(why, sizeof why, "closed: read failed: %s", uv_strerror((int)nread));
        client_close(c, why);
    }
}

static void sockaddr_text(const struct sockaddr_storage *ss, char *buf, size_t cap)
{
    char ip[64] = "?";
    int port = 0;
    if (ss->ss_family == AF_INET) {
        const struct sockaddr_in *a = (const struct sockaddr_in *)(const void *)ss;
        uv_ip4_name(a, ip, sizeof ip);
        port = ntohs(a->sin_port);
        snprintf(buf, cap, "%s:%d", ip, port);
    } else if (ss->ss_family == AF_INET6) {
        const struct sockaddr_in6 *a = (const struct sockaddr_in6 *)(const void *)ss;
        uv_ip6_name(a, ip, sizeof ip);
        port = ntohs(a->sin6_port);
        snprintf(buf, cap, "[%s]:%d", ip, port);
    } else {
        snprintf(buf, cap, "?");
    }
}

static void on_refused_closed(uv_handle_t *h)
{
    client *c = h->data;
    net_tcpserver *s = c->srv;
    free(c);
    s->open_handles--;
    server_check_done(s);
}

static void on_connection(uv_stream_t *server, int status)
{
    net_tcpserver *s = server->data;
    if (status < 0) {
        logf_(s, "accept failed: %s", uv_strerror(status));
        return;
    }
    client *c = calloc(1, sizeof *c);
    if (!c) {
        logf_(s, "accept failed: out of memory");
        return;
    }
    c->srv = s;
    if (uv_tcp_init(s->loop, &c->tcp) < 0) {
        free(c);
        return;
    }
    c->tcp.data = c;
    s->open_handles++;
    if (uv_accept(server, (uv_stream_t *)&c->tcp) < 0 || s->closing ||
        (s->opts.max_clients > 0 && s->nactive >= (size_t)s->opts.max_clients)) {
        s->stats.refused++;
        logf_(s, "connection refused (%zu clients, the most allowed)", s->nactive);
        uv_close((uv_handle_t *)&c->tcp, on_refused_closed);
        return;
    }
    struct sockaddr_storage ss;
    int len = (int)sizeof ss;
    memset(&ss, 0, sizeof ss);
    if (uv_tcp_getpeername(&c->tcp, (struct sockaddr *)&ss, &len) == 0)
        sockaddr_text(&ss, c->peer, sizeof c->peer);
    else snprintf(c->peer, sizeof c->peer, "?");
    /* Frames are small and time-critical: no Nagle delay. */
    uv_tcp_nodelay(&c->tcp, 1);
    c->next = s->clients;
    if (s->clients) s->clients->prev = c;
    s->clients = c;
    s->nactive++;
    s->stats.accepted++;
    logf_(s, "client %s connected (%zu clients)", c->peer, s->nactive);
    int rc = uv_read_start((uv_stream_t *)&c->tcp, on_alloc, on_read);
    if (rc < 0) {
        char why[128];
        snprintf(why, sizeof why, "closed: cannot read: %s", uv_strerror(rc));
        client_close(c, why);
    }
}

/* ---- start and close -------------------------------------------------- */

static void on_failed_closed(uv_handle_t *h)
{
    free(h->data);
}

int net_tcpserver_start(uv_loop_t *loop, const net_tcpserver_opts *opts, net_tcpserver **out,
                        pnb_err *err)
{
    *out = NULL;
    const char *host = opts->host ? opts->host : "127.0.0.1";
    int ipv6 = strchr(host, ':') != NULL;
    struct sockaddr_storage ss;
    memset(&ss, 0, sizeof ss);
    int rc = ipv6 ? uv_ip6_addr(host, opts->port, (struct sockaddr_in6 *)(void *)&ss)
                  : uv_ip4_addr(host, opts->port, (struct sockaddr_in *)(void *)&ss);
    const char *l = ipv6 ? "[" : "", *r = ipv6 ? "]" : "";
    if (rc < 0 || strlen(host) >= sizeof ((net_tcpserver *)0)->host)
        return pnb_err_set(err, "cannot listen on %s%s%s:%d: not an IP address", l, host, r,
                           opts->port);
    net_tcpserver *s = calloc(1, sizeof *s);
    if (!s) return pnb_err_set(err, "out of memory");
    s->loop = loop;
    s->opts = *opts;
    snprintf(s->host, sizeof s->host, "%s", host);
    s->opts.host = s->host;
    if (!s->opts.pending_cap) s->opts.pending_cap = NET_TCPSERVER_DEFAULT_CAP;
    if ((rc = uv_tcp_init(loop, &s->listener)) < 0) {
        free(s);
        return pnb_err_set(err, "cannot listen on %s%s%s:%d: %s", l, host, r, opts->port,
                           uv_strerror(rc));
    }
    s->listener.data = s;
    /* libuv reports most bind errors (EADDRINUSE) at listen time. */
    rc = uv_tcp_bind(&s->listener, (const struct sockaddr *)&ss, ipv6 ? UV_TCP_IPV6ONLY : 0);
    if (rc == 0) rc = uv_listen((uv_stream_t *)&s->listener, 128, on_connection);
    if (rc == 0) rc = uv_timer_init(loop, &s->flush_timer);
    if (rc < 0) {
        pnb_err_set(err, "cannot listen on %s%s%s:%d: %s", l, host, r, opts->port,
                    uv_strerror(rc));
        uv_close((uv_handle_t *)&s->listener, on_failed_closed);
        return -1;
    }
    s->flush_timer.data = s;
    s->open_handles = 2;
    struct sockaddr_storage bound;
    int blen = (int)sizeof bound;
    memset(&bound, 0, sizeof bound);
    s->port = opts->port;
    if (uv_tcp_getsockname(&s->listener, (struct sockaddr *)&bound, &blen) == 0) {
        sockaddr_text(&bound, s->addr, sizeof s->addr);
        s->port = ntohs(bound.ss_family == AF_INET6
                            ? ((struct sockaddr_in6 *)(void *)&bound)->sin6_port
                            : ((struct sockaddr_in *)(void *)&bound)->sin_port);
    } else {
        snprintf(s->addr, sizeof s->addr, "%s%s%s:%d", l, host, r, opts->port);
    }
    *out = s;
    return 0;
}

const char *net_tcpserver_address(const net_tcpserver *s) { return s->addr; }
int net_tcpserver_port(const net_tcpserver *s) { return s->port; }
size_t net_tcpserver_nclients(const net_tcpserver *s) { return s->nactive; }
const net_tcpserver_stats *net_tcpserver_get_stats(const net_tcpserver *s) { return &s->stats; }

static void on_flush_timeout(uv_timer_t *t)
{
    net_tcpserver *s = t->data;
    for (client *c = s->clients; c; c = c->next)
        client_close(c, "closed: flush timed out");
}

void net_tcpserver_close(net_tcpserver *s, unsigned flush_ms, void (*done)(void *arg),
                         void *arg)
{
    if (s->closing) return;
    s->closing = 1;
    s->done = done;
    s->done_arg = arg;
    uv_close((uv_handle_t *)&s->listener, on_server_handle_closed);
    if (flush_ms > 0 && s->clients) uv_timer_start(&s->flush_timer, on_flush_timeout, flush_ms, 0);
    for (client *c = s->clients; c; c = c->next) {
        if (flush_ms == 0) client_close(c, NULL);
        else client_kick(c); /* shuts down at once when nothing is queued */
    }
    server_check_done(s);
}
