/* The connection layer: see net/conn.h for the invariants. */
#include "net/conn.h"

#include <assert.h>
#include <stdatomic.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define LISTEN_BACKLOG 128
#define TICK_DEFAULT_MS 250u
#define QUEUE_INITIAL 8

enum { MSG_INLINE = 0, MSG_OWNED = 1, MSG_STATIC = 2 };

struct net_listener {
    uv_tcp_t tcp;
    uv_timer_t tick;              /* deadlines; the flush bound while closing */
    uv_loop_t *loop;
    net_listener_opts o;
    net_listener_stats stats;
    net_conn *conns;              /* every connection not yet freed, closing ones too */
    int nactive;                  /* counted: accepted and not closing */
    int npre;                     /* of those, unauthenticated (max_preauth) */
    int handles;                  /* open handles: listener, timer, connections */
    int closing, tick_open;
    int timed;                    /* the limits need the tick while connections exist */
    net_disc_reason close_why;
    net_done done;
    char *refusal;
    char addr[96];
    int port;
    char *rbuf;
};

/* ---- the descriptor budget ---------------------------------------------------- */

/* Shared by every listener of the process.  Listeners normally live on one
 * loop thread, but tests run several loops at once, so the count is
 * atomic. */
static atomic_int fd_limit, fd_base, fd_open;
static atomic_ullong tot_max_conns, tot_per_ip, tot_fds, tot_accept_errors, tot_evicted;

void net_conn_admission_totals(net_admission_totals *t)
{
    t->refused_max_conns = atomic_load(&tot_max_conns);
    t->refused_per_ip = atomic_load(&tot_per_ip);
    t->refused_fds = atomic_load(&tot_fds);
    t->accept_errors = atomic_load(&tot_accept_errors);
    t->evicted = atomic_load(&tot_evicted);
}

void net_conn_fd_budget(int limit, int base)
{
    atomic_store(&fd_base, base);
    atomic_store(&fd_limit, limit);
}

int net_conn_fds_open(void) { return atomic_load(&fd_open); }

/* 1 when one more accepted descriptor leaves fewer than reserve free. */
static int fds_short(int reserve)
{
    int limit = atomic_load(&fd_limit);
    return limit > 0 && atomic_load(&fd_base) + atomic_load(&fd_open) + reserve > limit;
}

/* ---- rate-limited logging ------------------------------------------------------ */

uint64_t net_ratelog_hit(net_ratelog *r, uint64_t now_ns, uint64_t period_ms)
{
    r->held++;
    if (r->last_ns && now_ns - r->last_ns < period_ms * 1000000ull) return 0;
    uint64_t n = r->held;
    r->held = 0;
    r->last_ns = now_ns;
    return n;
}

uint64_t net_ratelog_flush(net_ratelog *r, uint64_t now_ns, uint64_t period_ms)
{
    if (!r->held || now_ns - r->last_ns < period_ms * 1000000ull) return 0;
    uint64_t n = r->held;
    r->held = 0;
    r->last_ns = now_ns;
    return n;
}

/* ---- the environment -------------------------------------------------------- */

uint64_t net_env_ms(const char *name, uint64_t def)
{
    const char *v = getenv(name);
    if (!v || !*v) return def;
    char *end = NULL;
    unsigned long long n = strtoull(v, &end, 10);
    if (*end || v[0] == '-' || n < 1 || n > 86400000ull) return def;
    return (uint64_t)n;
}

/* ---- messages ------------------------------------------------------------- */

struct net_msg_pool {
    size_t cap;
    int keep, nfree, out, closing;
    net_msg *free_list;
};

static void msg_destroy(net_msg *m)
{
    if (m->flags == MSG_OWNED) free(m->data);
    free(m);
}

net_msg *net_msg_new(size_t cap)
{
    if (cap > SIZE_MAX - sizeof(net_msg)) return NULL;
    net_msg *m = malloc(sizeof *m + cap);
    if (!m) return NULL;
    memset(m, 0, sizeof *m);
    m->refs = 1;
    m->flags = MSG_INLINE;
    m->cap = cap;
    m->data = m->room;
    return m;
}

static net_msg *msg_outside(char *data, size_t len, uint32_t flags)
{
    net_msg *m = malloc(sizeof *m);
    if (!m) return NULL;
    memset(m, 0, sizeof *m);
    m->refs = 1;
    m->flags = flags;
    m->len = m->cap = len;
    m->data = data;
    return m;
}

net_msg *net_msg_take(char *data, size_t len)
{
    net_msg *m = msg_outside(data, len, MSG_OWNED);
    if (!m) free(data);
    return m;
}

net_msg *net_msg_static(const void *data, size_t len)
{
    /* The bytes are only read (writes take char *; the cast drops the const). */
    return msg_outside((char *)(uintptr_t)data, len, MSG_STATIC);
}

net_msg *net_msg_ref(net_msg *m)
{
    assert(m->refs > 0);
    m->refs++;
    return m;
}

static void pool_release(net_msg_pool *p)
{
    while (p->free_list) {
        net_msg *m = p->free_list;
        p->free_list = m->next_free;
        free(m);
    }
    free(p);
}

void net_msg_unref(net_msg *m)
{
    if (!m) return;
    assert(m->refs > 0);
    if (--m->refs > 0) return;
    net_msg_pool *p = m->pool;
    if (!p) {
        msg_destroy(m);
        return;
    }
    p->out--;
    if (m->cap == p->cap && p->nfree < p->keep && !p->closing) {
        m->next_free = p->free_list;
        p->free_list = m;
        p->nfree++;
        return;
    }
    free(m);
    if (p->closing && p->out == 0) pool_release(p);
}

net_msg_pool *net_msg_pool_new(size_t cap, int keep)
{
    net_msg_pool *p = calloc(1, sizeof *p);
    if (!p) return NULL;
    p->cap = cap;
    p->keep = keep;
    return p;
}

net_msg *net_msg_pool_get(net_msg_pool *p, size_t len)
{
    net_msg *m;
    if (len <= p->cap && p->free_list) {
        m = p->free_list;
        p->free_list = m->next_free;
        p->nfree--;
    } else {
        m = net_msg_new(len <= p->cap ? p->cap : len);
        if (!m) return NULL;
    }
    m->refs = 1;
    m->len = 0;
    m->stamp_ns = 0;
    m->next_free = NULL;
    m->pool = p;
    p->out++;
    return m;
}

void net_msg_pool_free(net_msg_pool *p)
{
    if (!p) return;
    p->closing = 1;
    if (p->out == 0) pool_release(p);
}

/* ---- names ------------------------------------------------------------------ */

static void sockaddr_text(const struct sockaddr_storage *ss, char *buf, size_t cap, char *ip,
                          size_t ipcap)
{
    char host[64] = "?";
    int port = 0;
    if (ss->ss_family == AF_INET) {
        const struct sockaddr_in *a = (const struct sockaddr_in *)(const void *)ss;
        uv_ip4_name(a, host, sizeof host);
        port = ntohs(a->sin_port);
        snprintf(buf, cap, "%s:%d", host, port);
    } else if (ss->ss_family == AF_INET6) {
        const struct sockaddr_in6 *a = (const struct sockaddr_in6 *)(const void *)ss;
        uv_ip6_name(a, host, sizeof host);
        port = ntohs(a->sin6_port);
        snprintf(buf, cap, "[%s]:%d", host, port);
    } else {
        snprintf(buf, cap, "?");
    }
    if (ip) snprintf(ip, ipcap, "%s", host);
}

void net_peer_name(const uv_tcp_t *tcp, char *buf, size_t cap, char *ip, size_t ipcap)
{
    struct sockaddr_storage ss;
    int len = (int)sizeof ss;
    memset(&ss, 0, sizeof ss);
    if (uv_tcp_getpeername(tcp, (struct sockaddr *)&ss, &len) != 0) ss.ss_family = AF_UNSPEC;
    sockaddr_text(&ss, buf, cap, ip, ipcap);
}

/* ---- closing ------------------------------------------------------------------ */

static void listener_check_done(net_listener *l)
{
    if (!l->closing || l->handles > 0) return;
    assert(l->conns == NULL && l->nactive == 0);
    net_done done = l->done;
    free(l->refusal);
    free(l->rbuf);
    free(l);
    net_done_run(done);
}

static void on_listener_handle_closed(uv_handle_t *h)
{
    net_listener *l = h->data;
    l->handles--;
    listener_check_done(l);
}

static void queue_clear(net_conn *c)
{
    while (c->qlen) {
        net_msg_unref(c->q[c->qhead]);
        c->qhead = (c->qhead + 1) & (c->qcap - 1);
        c->qlen--;
    }
    c->qhead = 0;
    c->qbytes = 0;
}

static void close_tick(net_listener *l)
{
    if (!l->tick_open) return;
    l->tick_open = 0;
    uv_close((uv_handle_t *)&l->tick, on_listener_handle_closed);
}

static void on_conn_closed(uv_handle_t *h)
{
    net_conn *c = h->data;
    net_listener *l = c->l;
    /* libuv ran the cancelled write's callback before this one. */
    assert(c->closing && !c->writing && c->nfly == 0);
    if (l->o.ops->on_free) l->o.ops->on_free(c);
    if (c->fd_counted) atomic_fetch_sub(&fd_open, 1);
    if (c->prev) c->prev->next = c->next;
    else l->conns = c->next;
    if (c->next) c->next->prev = c->prev;
    free(c->q);
    free(c);
    l->handles--;
    if (l->closing && !l->conns) close_tick(l);
    else if (!l->closing && !l->conns) uv_timer_stop(&l->tick);
    listener_check_done(l);
}

void net_conn_close(net_conn *c, net_disc_reason why)
{
    if (c->closing) return;
    net_listener *l = c->l;
    c->closing = 1;
    queue_clear(c);
    if (c->counted) {
        c->counted = 0;
        l->nactive--;
        if (c->preauth) l->npre--;
        c->preauth = 0;
        assert(l->nactive >= 0 && l->npre >= 0);
        l->stats.closed[why]++;
        if (l->o.ops->on_close) l->o.ops->on_close(c, why);
    }
    /* A write in flight is cancelled; its callback releases its messages. */
    uv_close((uv_handle_t *)&c->tcp, on_conn_closed);
}

static net_disc_reason reason_of(int uverr)
{
    return uverr == UV_EPIPE || uverr == UV_ECONNRESET || uverr == UV_EOF ? NET_DISC_CLOSED
                                                                          : NET_DISC_ERROR;
}

static void close_error(net_conn *c, int uverr)
{
    if (!c->error) c->error = uverr;
    net_conn_close(c, reason_of(uverr));
}

static void on_shutdown(uv_shutdown_t *req, int status)
{
    net_conn *c = pnb_container_of(req, net_conn, sreq);
    if (c->closing) return;
    if (status < 0) close_error(c, status);
    else if (c->eof || c->linger_ns == 0) net_conn_close(c, NET_DISC_CLOSED);
    /* Else the peer's FIN or the linger deadline ends it. */
}

static void start_shutdown(net_conn *c)
{
    assert(c->finishing && !c->writing && c->qlen == 0);
    if (c->shut || c->closing) return;
    c->shut = 1;
    int rc = uv_shutdown(&c->sreq, (uv_stream_t *)&c->tcp, on_shutdown);
    if (rc < 0) close_error(c, rc);
}

/* ---- writing ---------------------------------------------------------------------- */

size_t net_conn_unsent(const net_conn *c)
{
    /* libuv's count is what the write in flight has not written yet. */
    return c->qbytes + uv_stream_get_write_queue_size((const uv_stream_t *)&c->tcp);
}

static void release_fly(net_conn *c)
{
    for (int i = 0; i < c->nfly; i++) net_msg_unref(c->fly[i]);
    c->nfly = 0;
}

static void on_write(uv_write_t *req, int status)
{
    net_conn *c = pnb_container_of(req, net_conn, wreq);
    assert(c->writing);
    release_fly(c);
    c->writing = 0;
    if (c->closing) return;
    if (status < 0) {
        close_error(c, status);
        return;
    }
    if (c->qlen > 0) {
        net_conn_flush(c);
        return;
    }
    if (c->finishing) {
        start_shutdown(c);
        return;
    }
    if (c->l->o.ops->on_drain) c->l->o.ops->on_drain(c);
}

void net_conn_flush(net_conn *c)
{
    if (c->closing || c->writing) return;
    net_listener *l = c->l;
    if (c->qlen == 0) {
        c->dropping = 0;
        if (c->finishing) start_shutdown(c);
        return;
    }
    /* One write in flight per connection: the h2o invariant. */
    assert(!c->writing && c->nfly == 0);
    uv_buf_t bufs[NET_CONN_GATHER];
    int n = 0;
    size_t total = 0;
    while (c->qlen > 0 && n < NET_CONN_GATHER) {
        net_msg *m = c->q[c->qhead];
        c->qhead = (c->qhead + 1) & (c->qcap - 1);
        c->qlen--;
        c->qbytes -= m->len;
        c->fly[n] = m;
        bufs[n] = uv_buf_init(m->data, (unsigned)m->len);
        total += m->len;
        n++;
    }
    assert(c->qlen > 0 || c->qbytes == 0);
    c->nfly = n;
    c->msgs_sent += (uint64_t)n;
    c->bytes_sent += total;
    if (l->o.ops->on_sent) l->o.ops->on_sent(c, c->fly, n, total);

    int first = 0;
    if (l->o.lim.try_write) {
        /* A peer that keeps up takes the whole batch now, so messages that
         * come together (a burst) do not count as lag.  Only what the
         * socket cannot take becomes a write request.  One message per
         * write call: with TCP_NODELAY each then leaves in its own segment,
         * so a client that reads one frame per recv (as some Axis clients
         * do) does not get two glued together on a LAN. */
        size_t done = 0;
        int rc = 0;
        for (int i = 0; i < n; i++) {
            rc = uv_try_write((uv_stream_t *)&c->tcp, &bufs[i], 1);
            if (rc < 0) break;
            done += (size_t)rc;
            if ((size_t)rc < bufs[i].len) {
                rc = UV_EAGAIN;
                break;
            }
        }
        if (rc < 0 && rc != UV_EAGAIN) {
            release_fly(c);
            close_error(c, rc);
            return;
        }
        while (first < n && done >= bufs[first].len) {
            done -= bufs[first].len;
            first++;
        }
        if (first == n) {
            release_fly(c);
            if (c->qlen > 0) net_conn_flush(c);
            else if (c->finishing) start_shutdown(c);
            else c->dropping = 0;
            return;
        }
        bufs[first].base += done;
        bufs[first].len -= done;
    }
    c->writing = 1;
    c->write_start_ns = uv_hrtime();
    int rc = uv_write(&c->wreq, (uv_stream_t *)&c->tcp, bufs + first, (unsigned)(n - first),
                      on_write);
    if (rc < 0) {
        /* No callback will come: release here. */
        c->writing = 0;
        release_fly(c);
        close_error(c, rc);
    }
}

static void drop_oldest(net_conn *c)
{
    net_msg *m = c->q[c->qhead];
    c->qhead = (c->qhead + 1) & (c->qcap - 1);
    c->qlen--;
    c->qbytes -= m->len;
    net_msg_unref(m);
}

static int queue_grow(net_conn *c)
{
    size_t ncap = c->qcap ? c->qcap * 2 : QUEUE_INITIAL;
    net_msg **nq = malloc(ncap * sizeof *nq);
    if (!nq) return -1;
    for (size_t i = 0; i < c->qlen; i++) nq[i] = c->q[(c->qhead + i) & (c->qcap - 1)];
    free(c->q);
    c->q = nq;
    c->qcap = ncap;
    c->qhead = 0;
    return 0;
}

static int over_queue(const net_conn *c, const net_conn_limits *lim, size_t add)
{
    return (lim->queue_max && c->qlen >= lim->queue_max) ||
           (lim->queue_bytes && c->qbytes + add > lim->queue_bytes);
}

void net_conn_send(net_conn *c, net_msg *m)
{
    if (!m || m->len == 0 || c->closing || c->finishing) return;
    net_listener *l = c->l;
    const net_conn_limits *lim = &l->o.lim;
    if (c->writing && c->qlen > 0 && over_queue(c, lim, m->len)) {
        if (lim->overflow == NET_OVERFLOW_CLOSE) {
            net_conn_close(c, NET_DISC_BACKLOG);
            return;
        }
        /* A live peer wants the newest data, not a backlog.  The newest
         * message always fits an empty queue, even when it alone is over
         * the cap: dropping it would starve the peer for good. */
        size_t before = c->qlen;
        if (lim->overflow == NET_OVERFLOW_SKIP) queue_clear(c);
        else
            while (c->qlen > 0 && over_queue(c, lim, m->len)) drop_oldest(c);
        int n = (int)(before - c->qlen);
        c->dropped += (uint64_t)n;
        int first = !c->dropping;
        c->dropping = 1;
        if (l->o.ops->on_drop) l->o.ops->on_drop(c, n, first);
    }
    if (c->qlen == c->qcap && queue_grow(c) != 0) {
        net_conn_close(c, NET_DISC_ERROR);
        return;
    }
    c->q[(c->qhead + c->qlen) & (c->qcap - 1)] = net_msg_ref(m);
    c->qlen++;
    c->qbytes += m->len;
    if (lim->backlog_bytes && net_conn_unsent(c) > lim->backlog_bytes)
        net_conn_close(c, NET_DISC_BACKLOG);
}

int net_conn_try_send(net_conn *c, const void *data, size_t len)
{
    if (c->closing) return UV_ECANCELED;
    if (c->qlen > 0 || c->writing) return UV_EAGAIN;
    uv_buf_t b = uv_buf_init((char *)(uintptr_t)data, (unsigned)len);
    int rc = uv_try_write((uv_stream_t *)&c->tcp, &b, 1);
    if (rc < 0) return rc;
    return (size_t)rc == len ? 0 : UV_EAGAIN;
}

void net_conn_finish(net_conn *c, uint64_t linger_ms)
{
    if (c->closing || c->finishing) return;
    c->finishing = 1;
    /* Flushing and the peer's FIN share one bound. */
    c->linger_ns = linger_ms ? uv_hrtime() + linger_ms * 1000000ull : 0;
    c->deadline_ns = 0;
    c->auth_deadline_ns = 0;
    if (!c->writing && c->qlen == 0) start_shutdown(c);
    else if (!c->writing) net_conn_flush(c);
    /* Lingering means reading (and discarding) until the peer's FIN. */
    if (!c->closing && linger_ms) net_conn_read_start(c);
}

/* ---- reading ---------------------------------------------------------------------------- */

static void on_alloc(uv_handle_t *h, size_t suggested, uv_buf_t *buf)
{
    net_conn *c = h->data;
    (void)suggested;
    *buf = uv_buf_init(c->l->rbuf, (unsigned)c->l->o.read_buf);
}

static void on_read(uv_stream_t *st, ssize_t nread, const uv_buf_t *buf)
{
    net_conn *c = st->data;
    net_listener *l = c->l;
    if (c->closing) return;
    if (nread < 0) {
        if (nread != UV_EOF) {
            close_error(c, (int)nread);
            return;
        }
        c->eof = 1;
        net_conn_read_stop(c);
        if (c->finishing) {
            if (c->shut) net_conn_close(c, NET_DISC_CLOSED);
            return; /* the shutdown's callback ends it */
        }
        if (l->o.ops->on_eof) l->o.ops->on_eof(c);
        else net_conn_close(c, NET_DISC_CLOSED);
        return;
    }
    if (nread == 0 || c->finishing) return; /* lingering: discard */
    if (c->input_per_s) {
        uint64_t now = uv_hrtime();
        if (now - c->in_window_ns >= 1000000000ull) {
            c->in_window_ns = now;
            c->in_window_bytes = 0;
        }
        c->in_window_bytes += (uint64_t)nread;
        if (c->in_window_bytes > c->input_per_s) {
            if (l->o.ops->on_flood) l->o.ops->on_flood(c);
            else net_conn_close(c, NET_DISC_INPUT);
            return;
        }
    }
    if (l->o.ops->on_read) l->o.ops->on_read(c, buf->base, (size_t)nread);
}

void net_conn_read_stop(net_conn *c)
{
    if (!c->reading) return;
    uv_read_stop((uv_stream_t *)&c->tcp);
    c->reading = 0;
}

void net_conn_read_start(net_conn *c)
{
    if (c->reading || c->eof || c->closing) return;
    int rc = uv_read_start((uv_stream_t *)&c->tcp, on_alloc, on_read);
    if (rc < 0) close_error(c, rc);
    else c->reading = 1;
}

/* ---- deadlines ------------------------------------------------------------------------- */

void net_conn_set_deadline(net_conn *c, uint64_t ms)
{
    c->deadline_ns = ms ? uv_hrtime() + ms * 1000000ull : 0;
}

int net_conn_authed(net_conn *c)
{
    net_listener *l = c->l;
    if (!c->preauth) {
        c->auth_deadline_ns = 0;
        return 0;
    }
    if (l->o.lim.max_conns > 0 && l->nactive - l->npre >= l->o.lim.max_conns) return -1;
    c->preauth = 0;
    l->npre--;
    c->auth_deadline_ns = 0;
    return 0;
}

int net_conn_is_authed(const net_conn *c) { return c->counted && !c->preauth; }

void net_conn_set_input_limit(net_conn *c, uint64_t per_s) { c->input_per_s = per_s; }

void net_conn_set_sndbuf(net_conn *c, int bytes)
{
    int v = bytes;
    (void)uv_send_buffer_size((uv_handle_t *)&c->tcp, &v);
}

static void check_conn(net_conn *c, uint64_t now)
{
    const net_conn_limits *lim = &c->l->o.lim;
    if (c->writing && lim->write_timeout_ms &&
        now - c->write_start_ns > lim->write_timeout_ms * 1000000ull) {
        net_conn_close(c, NET_DISC_TIMEOUT);
    } else if (lim->backlog_bytes && net_conn_unsent(c) > lim->backlog_bytes) {
        net_conn_close(c, NET_DISC_BACKLOG);
    } else if (c->finishing) {
        if (c->linger_ns && now >= c->linger_ns) net_conn_close(c, NET_DISC_CLOSED);
    } else if (c->auth_deadline_ns && now >= c->auth_deadline_ns) {
        net_conn_close(c, NET_DISC_TIMEOUT);
    } else if (c->deadline_ns && now >= c->deadline_ns) {
        c->deadline_ns = 0;
        if (c->l->o.ops->on_deadline) c->l->o.ops->on_deadline(c);
        else net_conn_close(c, NET_DISC_TIMEOUT);
    }
}

static void on_tick(uv_timer_t *t)
{
    net_listener *l = t->data;
    if (l->closing) {
        /* The flush bound of a graceful close has passed. */
        for (net_conn *c = l->conns; c; c = c->next) net_conn_close(c, l->close_why);
        close_tick(l);
        return;
    }
    uint64_t now = uv_hrtime();
    for (net_conn *c = l->conns, *next; c; c = next) {
        next = c->next;
        if (!c->closing) check_conn(c, now);
    }
}

/* ---- accepting ------------------------------------------------------------------------- */

static int count_ip(const net_listener *l, const char *ip)
{
    int n = 0;
    for (const net_conn *c = l->conns; c; c = c->next)
        if (c->counted && strcmp(c->ip, ip) == 0) n++;
    return n;
}

/* The connection to close to make room: the oldest unauthenticated one of
 * ip, or (ip NULL) of the address holding the most of them, so that the
 * newest, whose request may not have been read yet, goes last.  NULL when
 * there is none.  The list runs newest first, and the pool is small
 * (max_preauth), so the quadratic count is cheap. */
static net_conn *preauth_victim(const net_listener *l, const char *ip)
{
    net_conn *best = NULL;
    int best_n = 0;
    for (net_conn *c = l->conns; c; c = c->next) {
        if (!c->counted || !c->preauth) continue;
        if (ip) {
            if (strcmp(c->ip, ip) == 0) best = c;
            continue;
        }
        int n = 0;
        for (const net_conn *d = l->conns; d; d = d->next)
            if (d->counted && d->preauth && strcmp(d->ip, c->ip) == 0) n++;
        if (n >= best_n) {
            best = c;
            best_n = n;
        }
    }
    return best;
}

static void evict(net_listener *l, net_conn *victim)
{
    l->stats.evicted++;
    atomic_fetch_add(&tot_evicted, 1);
    net_conn_close(victim, NET_DISC_LIMIT);
}

/* Makes room for a connection from ip, or says why there is none. */
static const char *admit(net_listener *l, const char *ip)
{
    const net_conn_limits *lim = &l->o.lim;
    if (fds_short(lim->fd_reserve)) {
        l->stats.refused_fds++;
        atomic_fetch_add(&tot_fds, 1);
        return "fds";
    }
    if (lim->max_per_ip > 0 && count_ip(l, ip) >= lim->max_per_ip) {
        net_conn *v = preauth_victim(l, ip);
        if (!v) {
            atomic_fetch_add(&tot_per_ip, 1);
            return "max_per_ip";
        }
        evict(l, v);
    }
    if (lim->max_preauth > 0) {
        if (l->npre < lim->max_preauth) return NULL;
        net_conn *v = preauth_victim(l, NULL);
        if (!v) {
            atomic_fetch_add(&tot_max_conns, 1);
            return "max_conns";
        }
        evict(l, v);
        return NULL;
    }
    if (lim->max_conns > 0 && l->nactive >= lim->max_conns) {
        atomic_fetch_add(&tot_max_conns, 1);
        return "max_conns";
    }
    return NULL;
}

static void on_connection(uv_stream_t *server, int status)
{
    net_listener *l = server->data;
    if (l->closing) return;
    if (status < 0) {
        /* libuv closes what it cannot accept for want of descriptors; this
         * is what reaches us when even that failed. */
        l->stats.accept_errors++;
        atomic_fetch_add(&tot_accept_errors, 1);
        if (l->o.ops->on_refuse) l->o.ops->on_refuse(l, "?", uv_err_name(status));
        return;
    }
    net_conn *c = calloc(1, l->o.conn_size);
    if (!c) return;
    if (uv_tcp_init(l->loop, &c->tcp) != 0) {
        free(c);
        return;
    }
    c->tcp.data = c;
    c->l = l;
    l->handles++;
    c->next = l->conns;
    if (l->conns) l->conns->prev = c;
    l->conns = c;
    if (uv_accept(server, (uv_stream_t *)&c->tcp) != 0) {
        net_conn_close(c, NET_DISC_ERROR);
        return;
    }
    c->fd_counted = 1;
    atomic_fetch_add(&fd_open, 1);
    net_peer_name(&c->tcp, c->peer, sizeof c->peer, c->ip, sizeof c->ip);
    const net_conn_limits *lim = &l->o.lim;
    const char *full = admit(l, c->ip);
    if (full) {
        l->stats.refused++;
        if (l->refusal) {
            uv_buf_t b = uv_buf_init(l->refusal, (unsigned)l->o.refusal_len);
            (void)uv_try_write((uv_stream_t *)&c->tcp, &b, 1);
        }
        if (l->o.ops->on_refuse) l->o.ops->on_refuse(l, c->peer, full);
        net_conn_close(c, NET_DISC_LIMIT);
        return;
    }
    if (l->timed && !uv_is_active((uv_handle_t *)&l->tick))
        uv_timer_start(&l->tick, on_tick, lim->tick_ms, lim->tick_ms);
    c->counted = 1;
    l->nactive++;
    if (lim->max_preauth > 0) {
        c->preauth = 1;
        l->npre++;
    }
    l->stats.accepted++;
    c->connected_ns = c->in_window_ns = uv_hrtime();
    c->input_per_s = lim->input_per_s;
    if (lim->auth_ms) c->auth_deadline_ns = c->connected_ns + lim->auth_ms * 1000000ull;
    if (lim->nodelay) uv_tcp_nodelay(&c->tcp, 1);
    if (lim->sndbuf > 0) net_conn_set_sndbuf(c, lim->sndbuf);
    net_conn_read_start(c);
    if (!c->closing && l->o.ops->on_open) l->o.ops->on_open(c);
}

/* ---- the listener ------------------------------------------------------------------------ */

int net_resolve(uv_loop_t *loop, const char *host, int port, int names, int socktype,
                struct sockaddr_storage *ss)
{
    memset(ss, 0, sizeof *ss);
    if (uv_ip4_addr(host, port, (struct sockaddr_in *)(void *)ss) == 0) return 0;
    if (uv_ip6_addr(host, port, (struct sockaddr_in6 *)(void *)ss) == 0) return 0;
    if (!names) return 1;
    struct addrinfo hints;
    memset(&hints, 0, sizeof hints);
    hints.ai_family = AF_UNSPEC;
    hints.ai_socktype = socktype;
    hints.ai_flags = AI_PASSIVE;
    uv_getaddrinfo_t req;
    int rc = uv_getaddrinfo(loop, &req, NULL, host, NULL, &hints);
    if (rc < 0) return rc;
    rc = UV_EAI_NONAME;
    for (struct addrinfo *ai = req.addrinfo; ai; ai = ai->ai_next) {
        if (ai->ai_family != AF_INET && ai->ai_family != AF_INET6) continue;
        memcpy(ss, ai->ai_addr, ai->ai_addrlen);
        if (ai->ai_family == AF_INET)
            ((struct sockaddr_in *)(void *)ss)->sin_port = htons((uint16_t)port);
        else
            ((struct sockaddr_in6 *)(void *)ss)->sin6_port = htons((uint16_t)port);
        rc = 0;
        break;
    }
    uv_freeaddrinfo(req.addrinfo);
    return rc;
}

static void on_failed_closed(uv_handle_t *h)
{
    net_listener *l = h->data;
    free(l->refusal);
    free(l->rbuf);
    free(l);
}

int net_listener_start(net_listener **out, uv_loop_t *loop, const net_listener_opts *opts,
                       pnb_err *err)
{
    *out = NULL;
    assert(opts->ops && opts->conn_size >= sizeof(net_conn));
    const char *host = opts->host ? opts->host : "127.0.0.1";
    const char *lb = strchr(host, ':') ? "[" : "", *rb = *lb ? "]" : "";
    struct sockaddr_storage ss;
    int rc = net_resolve(loop, host, opts->port, opts->resolve, SOCK_STREAM, &ss);
    if (rc > 0)
        return pnb_err_set(err, "cannot listen on %s%s%s:%d: not an IP address", lb, host, rb,
                           opts->port);
    if (rc < 0)
        return pnb_err_set(err, "cannot listen on %s%s%s:%d: %s", lb, host, rb, opts->port,
                           uv_strerror(rc));
    net_listener *l = calloc(1, sizeof *l);
    if (!l) return pnb_err_set(err, "out of memory");
    l->loop = loop;
    l->o = *opts;
    l->o.host = NULL;
    if (!l->o.read_buf) l->o.read_buf = 16384;
    if (!l->o.lim.tick_ms) l->o.lim.tick_ms = TICK_DEFAULT_MS;
    l->rbuf = malloc(l->o.read_buf);
    if (opts->refusal) {
        l->refusal = malloc(opts->refusal_len ? opts->refusal_len : 1);
        if (l->refusal) memcpy(l->refusal, opts->refusal, opts->refusal_len);
    }
    if (!l->rbuf || (opts->refusal && !l->refusal)) {
        free(l->rbuf);
        free(l->refusal);
        free(l);
        return pnb_err_set(err, "out of memory");
    }
    if ((rc = uv_tcp_init(loop, &l->tcp)) < 0) {
        free(l->rbuf);
        free(l->refusal);
        free(l);
        return pnb_err_set(err, "cannot listen on %s%s%s:%d: %s", lb, host, rb, opts->port,
                           uv_strerror(rc));
    }
    l->tcp.data = l;
    /* libuv reports most bind errors (EADDRINUSE) at listen time. */
    unsigned flags = ss.ss_family == AF_INET6 && !opts->dual_stack ? UV_TCP_IPV6ONLY : 0;
    rc = uv_tcp_bind(&l->tcp, (const struct sockaddr *)&ss, flags);
    if (rc == 0) rc = uv_listen((uv_stream_t *)&l->tcp, LISTEN_BACKLOG, on_connection);
    if (rc == 0) rc = uv_timer_init(loop, &l->tick);
    if (rc < 0) {
        pnb_err_code(err, rc == UV_EADDRINUSE ? PNB_E_INUSE : PNB_E_IO,
                     "cannot listen on %s%s%s:%d: %s", lb, host, rb, opts->port, uv_strerror(rc));
        uv_close((uv_handle_t *)&l->tcp, on_failed_closed);
        return -1;
    }
    l->tick.data = l;
    l->tick_open = 1;
    l->handles = 2;
    l->port = opts->port;
    struct sockaddr_storage bound;
    int blen = (int)sizeof bound;
    memset(&bound, 0, sizeof bound);
    if (uv_tcp_getsockname(&l->tcp, (struct sockaddr *)&bound, &blen) == 0) {
        sockaddr_text(&bound, l->addr, sizeof l->addr, NULL, 0);
        l->port = ntohs(bound.ss_family == AF_INET6
                            ? ((struct sockaddr_in6 *)(void *)&bound)->sin6_port
                            : ((struct sockaddr_in *)(void *)&bound)->sin_port);
    } else {
        snprintf(l->addr, sizeof l->addr, "%s%s%s:%d", lb, host, rb, opts->port);
    }
    /* Only a listener with something to time needs the tick, and only
     * while it has connections (an idle listener does not wake the loop). */
    const net_conn_limits *lim = &l->o.lim;
    l->timed = lim->write_timeout_ms || lim->auth_ms || lim->backlog_bytes ||
               opts->ops->on_deadline;
    *out = l;
    return 0;
}

void net_listener_close(net_listener *l, net_disc_reason why, unsigned flush_ms,
                        void (*done)(void *arg), void *arg)
{
    if (!net_close_begin(&l->closing, &l->done, done, arg)) return;
    l->close_why = why;
    uv_close((uv_handle_t *)&l->tcp, on_listener_handle_closed);
    uv_timer_stop(&l->tick);
    for (net_conn *c = l->conns, *next; c; c = next) {
        next = c->next;
        if (flush_ms == 0) net_conn_close(c, why);
        else net_conn_finish(c, 0);
    }
    /* The tick bounds a graceful close; it closes with the last connection. */
    if (flush_ms > 0 && l->conns) uv_timer_start(&l->tick, on_tick, flush_ms, 0);
    else close_tick(l);
    listener_check_done(l);
}

void net_listener_set_max_per_ip(net_listener *l, int n) { l->o.lim.max_per_ip = n; }
void *net_listener_user(const net_listener *l) { return l->o.user; }
uv_loop_t *net_listener_loop(const net_listener *l) { return l->loop; }
const char *net_listener_address(const net_listener *l) { return l->addr; }
int net_listener_port(const net_listener *l) { return l->port; }
int net_listener_count(const net_listener *l) { return l->nactive; }
net_conn *net_listener_first(const net_listener *l) { return l->conns; }
net_conn *net_conn_next(const net_conn *c) { return c->next; }
const net_listener_stats *net_listener_get_stats(const net_listener *l) { return &l->stats; }

net_listener *net_conn_listener(const net_conn *c) { return c->l; }
const char *net_conn_peer(const net_conn *c) { return c->peer; }
int net_conn_error(const net_conn *c) { return c->error; }
int net_conn_is_closing(const net_conn *c) { return c->closing; }
int net_conn_is_finishing(const net_conn *c) { return c->finishing; }
int net_conn_eof(const net_conn *c) { return c->eof; }
int net_conn_writing(const net_conn *c) { return c->writing; }
size_t net_conn_queued(const net_conn *c) { return c->qlen; }
uint64_t net_conn_connected_ns(const net_conn *c) { return c->connected_ns; }
uint64_t net_conn_msgs_sent(const net_conn *c) { return c->msgs_sent; }
uint64_t net_conn_bytes_sent(const net_conn *c) { return c->bytes_sent; }
uint64_t net_conn_dropped(const net_conn *c) { return c->dropped; }
