/* The upstream client: connect, decode, detect stalls, reconnect. */
#include "net/upstream.h"

#include "net/looptime.h"
#include "net/undecodable.h"

#include <stdlib.h>
#include <string.h>

#define BACKOFF_MIN_MS 100
#define BACKOFF_MAX_MS 2000
#define STALL_PERIODS 10
#define CHECK_MS 5           /* how often the stall detector looks */
#define READ_BUF 65536

struct net_upstream {
    uv_loop_t *loop;
    char host[256];
    int port;
    net_upstream_cbs cbs;
    pnb_axis_decoder *dec;
    uint64_t push_ns;          /* arrival of the bytes being decoded */

    uv_tcp_t tcp;
    int tcp_open;            /* tcp is initialised and not yet closed */
    uv_udp_t udp;            /* UDP mode: the bound socket, instead of tcp */
    int udp_mode;
    uv_connect_t connect_req;
    uv_getaddrinfo_t gai_req;
    int gai_busy;
    uv_timer_t retry;
    uv_timer_t check;
    net_looptime lt;         /* what the loop has read, for the stall detector */

    net_up_state state;
    uint64_t backoff_ms;
    uint64_t connections;
    uint64_t last_frame_ns;
    uint64_t frames_this_conn;
    net_undec_watch watch;   /* this connection's bytes until a frame */
    double period_ns;        /* smoothed inter-arrival time */
    pnb_axis_format format;
    uint32_t rng;            /* for the backoff jitter */

    int closing;
    int open_handles;
    void (*done)(void *arg);
    void *done_arg;
    char buf[READ_BUF];
};

static void connect_now(net_upstream *u);

static void set_state(net_upstream *u, net_up_state s)
{
    if (u->state == s) return;
    net_up_state from = u->state;
    u->state = s;
    if (u->cbs.on_state) u->cbs.on_state(u->cbs.user, from, s);
}

static uint32_t next_rand(net_upstream *u)
{
    /* xorshift32: the jitter needs spread, not quality. */
    u->rng ^= u->rng << 13;
    u->rng ^= u->rng >> 17;
    u->rng ^= u->rng << 5;
    return u->rng;
}

static void on_retry(uv_timer_t *t)
{
    net_upstream *u = t->data;
    if (!u->closing) connect_now(u);
}

static void schedule_retry(net_upstream *u)
{
    if (u->closing) return;
    /* Exponential backoff with +-20% jitter, so that several bridges that
     * lost the same Axis do not reconnect in lockstep. */
    uint64_t base = u->backoff_ms;
    uint64_t jitter = base / 5;
    uint64_t delay = base - jitter + (jitter ? next_rand(u) % (2 * jitter + 1) : 0);
    u->backoff_ms = base * 2 > BACKOFF_MAX_MS ? BACKOFF_MAX_MS : base * 2;
    uv_timer_start(&u->retry, on_retry, delay, 0);
}

static void handle_gone(net_upstream *u)
{
    if (--u->open_handles == 0 && u->closing) {
        pnb_axis_decoder_destroy(u->dec);
        void (*done)(void *) = u->done;
        void *arg = u->done_arg;
        free(u);
        if (done) done(arg);
    }
}

static void on_handle_closed(uv_handle_t *h)
{
    net_upstream *u = h->data;
    if (h == (uv_handle_t *)&u->tcp) u->tcp_open = 0;
    handle_gone(u);
}

static void on_looptime_closed(void *arg) { handle_gone(arg); }

static void drop_connection(net_upstream *u)
{
    if (u->tcp_open && !uv_is_closing((uv_handle_t *)&u->tcp))
        uv_close((uv_handle_t *)&u->tcp, on_handle_closed);
    pnb_axis_decoder_reset(u->dec);
    if (u->frames_this_conn > 0) u->backoff_ms = BACKOFF_MIN_MS;
    u->frames_this_conn = 0;
    net_undec_reset(&u->watch);
    set_state(u, NET_UP_DISCONNECTED);
    schedule_retry(u);
}

static void on_alloc(uv_handle_t *h, size_t suggested, uv_buf_t *buf)
{
    (void)suggested;
    net_upstream *u = h->data;
    buf->base = u->buf;
    buf->len = sizeof u->buf;
}

static int on_decoded(void *user, const pnb_axis_frame *f)
{
    void **ctx = user;
    net_upstream *u = ctx[0];
    uint64_t now = *(const uint64_t *)ctx[1];
    if (u->last_frame_ns && u->frames_this_conn > 0) {
        double dt = (double)(now - u->last_frame_ns);
        /* Frames of one read share a stamp; only real gaps move the
         * estimate, and slowly, so that one late packet does not. */
        if (dt > 1e5) u->period_ns = u->period_ns * 0.9 + dt * 0.1;
    }
    u->last_frame_ns = now;
    u->frames_this_conn++;
    u->watch.frames++;
    u->format = f->format;
    if (u->state != NET_UP_RECEIVING) set_state(u, NET_UP_RECEIVING);
    if (u->cbs.on_frame) u->cbs.on_frame(u->cbs.user, f, now);
    return u->closing ? 1 : 0;
}

/* Bytes from the stream, or one datagram: UDP datagrams are decoded as
 * one stream too, so a frame sent in two (a 1024-byte first datagram and
 * the rest, as Axis does with large frames) is read whole. */
static void take_bytes(net_upstream *u, const char *data, size_t n)
{
    uint64_t now = uv_hrtime();
    u->push_ns = now;
    net_undec_bytes(&u->watch, data, n, now);
    void *ctx[2] = {u, &now};
    pnb_err err;
    pnb_axis_decoder_push(u->dec, data, n, on_decoded, ctx, &err);
}

static void on_read(uv_stream_t *s, ssize_t nread, const uv_buf_t *buf)
{
    net_upstream *u = s->data;
    if (nread < 0) {
        drop_connection(u);
        return;
    }
    if (nread > 0) take_bytes(u, buf->base, (size_t)nread);
}

static void on_recv(uv_udp_t *h, ssize_t nread, const uv_buf_t *buf, const struct sockaddr *addr,
                    unsigned flags)
{
    (void)addr;
    net_upstream *u = h->data;
    /* A truncated datagram (over READ_BUF) is dropped, not half decoded. */
    if (nread > 0 && !(flags & UV_UDP_PARTIAL) && !u->closing)
        take_bytes(u, buf->base, (size_t)nread);
}

static void on_connected(uv_connect_t *req, int status)
{
    net_upstream *u = req->data;
    if (u->closing) return;
    if (status < 0) {
        drop_connection(u);
        return;
    }
    u->connections++;
    if (u->cbs.on_connect) u->cbs.on_connect(u->cbs.user, u->connections);
    uv_tcp_nodelay(&u->tcp, 1);
    uv_read_start((uv_stream_t *)&u->tcp, on_alloc, on_read);
}

static void start_tcp(net_upstream *u, const struct sockaddr *addr)
{
    if (uv_tcp_init(u->loop, &u->tcp) != 0) {
        schedule_retry(u);
        return;
    }
    u->tcp.data = u;
    u->tcp_open = 1;
    u->open_handles++;
    u->connect_req.data = u;
    if (uv_tcp_connect(&u->connect_req, &u->tcp, addr, on_connected) != 0) drop_connection(u);
}

static void on_resolved(uv_getaddrinfo_t *req, int status, struct addrinfo *res)
{
    net_upstream *u = req->data;
    u->gai_busy = 0;
    if (u->closing || status < 0 || !res) {
        if (res) uv_freeaddrinfo(res);
        if (!u->closing) {
            set_state(u, NET_UP_DISCONNECTED);
            schedule_retry(u);
        } else if (u->open_handles == 0) {
            /* The close that waited for this request finishes here. */
            u->open_handles++;
            uv_close((uv_handle_t *)&u->retry, on_handle_closed);
            u->open_handles--;
        }
        return;
    }
    start_tcp(u, res->ai_addr);
    uv_freeaddrinfo(res);
}

static void connect_now(net_upstream *u)
{
    struct sockaddr_storage ss;
    set_state(u, NET_UP_CONNECTING);
    if (uv_ip4_addr(u->host, u->port, (struct sockaddr_in *)&ss) == 0 ||
        uv_ip6_addr(u->host, u->port, (struct sockaddr_in6 *)&ss) == 0) {
        start_tcp(u, (const struct sockaddr *)&ss);
        return;
    }
    char port[16];
    snprintf(port, sizeof port, "%d", u->port);
    struct addrinfo hints;
    memset(&hints, 0, sizeof hints);
    hints.ai_family = AF_UNSPEC;
    hints.ai_socktype = SOCK_STREAM;
    u->gai_req.data = u;
    if (uv_getaddrinfo(u->loop, &u->gai_req, on_resolved, u->host, port, &hints) == 0)
        u->gai_busy = 1;
    else
        schedule_retry(u);
}

static void on_check(uv_timer_t *t)
{
    net_upstream *u = t->data;
    uint64_t now = uv_hrtime();
    /* Bytes but no frame for a while: something answers that is not an
     * Axis stream, which deserves its own state rather than "connecting". */
    if (u->state == NET_UP_CONNECTING && net_undec_due(&u->watch, now)) {
        set_state(u, NET_UP_UNDECODABLE);
        return;
    }
    if (u->state != NET_UP_RECEIVING) return;
    /* Silence is counted to the time up to which the loop has read its
     * sockets, not to now: after a long callback (or the process stopped)
     * this timer runs before the frames that waited are read, and they were
     * late, not missing. */
    uint64_t seen = net_looptime_seen(&u->lt);
    if (seen > now) seen = now;
    uint64_t silent = seen > u->last_frame_ns ? seen - u->last_frame_ns : 0;
    if ((double)silent > STALL_PERIODS * u->period_ns) set_state(u, NET_UP_STALLED);
}

/* The decoder's word for an invalid frame, passed on with the arrival
 * time of the bytes that held it. */
static void on_invalid_frame(void *user, const char *avatar_name)
{
    net_upstream *u = user;
    if (u->cbs.on_invalid) u->cbs.on_invalid(u->cbs.user, avatar_name, u->push_ns);
}

static int upstream_new(net_upstream **out, uv_loop_t *loop, const char *host, int port,
                        const net_upstream_cbs *cbs, pnb_err *err)
{
    net_upstream *u = calloc(1, sizeof *u);
    if (!u) return pnb_err_set(err, "out of memory");
    u->loop = loop;
    snprintf(u->host, sizeof u->host, "%s", host);
    u->port = port;
    u->cbs = *cbs;
    u->backoff_ms = BACKOFF_MIN_MS;
    u->period_ns = 1e9 / 60.0;
    u->rng = (uint32_t)(uv_hrtime() | 1u);
    u->state = NET_UP_DISCONNECTED;
    pnb_axis_decoder_opts dopts = {.on_invalid = on_invalid_frame, .invalid_user = u};
    u->dec = pnb_axis_decoder_create(&dopts, err);
    if (!u->dec) {
        free(u);
        return -1;
    }
    uv_timer_init(loop, &u->retry);
    uv_timer_init(loop, &u->check);
    u->retry.data = u->check.data = u;
    u->open_handles = 2;
    int lrc = net_looptime_start(&u->lt, loop);
    u->open_handles += u->lt.open > 0;
    if (lrc != 0) {
        pnb_err_set(err, "upstream: loop watch: %s", uv_strerror(lrc));
        net_upstream_close(u, NULL, NULL);
        return -1;
    }
    uv_timer_start(&u->check, on_check, CHECK_MS, CHECK_MS);
    *out = u;
    return 0;
}

int net_upstream_start(net_upstream **out, uv_loop_t *loop, const char *host, int port,
                       const net_upstream_cbs *cbs, pnb_err *err)
{
    if (upstream_new(out, loop, host, port, cbs, err) != 0) return -1;
    connect_now(*out);
    return 0;
}

int net_upstream_start_udp(net_upstream **out, uv_loop_t *loop, const char *host, int port,
                           const net_upstream_cbs *cbs, pnb_err *err)
{
    struct sockaddr_storage ss;
    if (uv_ip4_addr(host, port, (struct sockaddr_in *)&ss) != 0 &&
        uv_ip6_addr(host, port, (struct sockaddr_in6 *)&ss) != 0)
        return pnb_err_set(err, "udp upstream: '%s' is not an IP address", host);
    if (upstream_new(out, loop, host, port, cbs, err) != 0) return -1;
    net_upstream *u = *out;
    int rc = uv_udp_init(loop, &u->udp);
    if (rc == 0) {
        u->udp_mode = 1;
        u->udp.data = u;
        u->open_handles++;
        rc = uv_udp_bind(&u->udp, (const struct sockaddr *)&ss, UV_UDP_REUSEADDR);
        if (rc == 0) rc = uv_udp_recv_start(&u->udp, on_alloc, on_recv);
    }
    if (rc != 0) {
        pnb_err_set(err, "cannot receive UDP on %s:%d: %s", host, port, uv_strerror(rc));
        net_upstream_close(u, NULL, NULL);
        *out = NULL;
        return -1;
    }
    /* Nothing to connect: waiting for datagrams reads as connecting, and a
     * sender of anything else becomes undecodable as on TCP. */
    u->connections = 1;
    set_state(u, NET_UP_CONNECTING);
    return 0;
}

int net_upstream_start_feed(net_upstream **out, uv_loop_t *loop, const char *host, int port,
                            const net_upstream_cbs *cbs, pnb_err *err)
{
    /* The feeder owns the connection, so nothing here connects or retries. */
    return upstream_new(out, loop, host, port, cbs, err);
}

void net_upstream_feed(net_upstream *u, const char *data, size_t n)
{
    if (!u->closing) take_bytes(u, data, n);
}

void net_upstream_feed_link(net_upstream *u, int up)
{
    if (u->closing) return;
    if (!up) {
        pnb_axis_decoder_reset(u->dec);
        u->frames_this_conn = 0;
        net_undec_reset(&u->watch);
        set_state(u, NET_UP_DISCONNECTED);
        return;
    }
    u->connections++;
    if (u->cbs.on_connect) u->cbs.on_connect(u->cbs.user, u->connections);
    set_state(u, NET_UP_CONNECTING);
}

net_up_state net_upstream_state(const net_upstream *u) { return u->state; }
const pnb_axis_stats *net_upstream_decoder_stats(const net_upstream *u)
{
    return pnb_axis_decoder_stats(u->dec);
}
double net_upstream_period_ns(const net_upstream *u) { return u->period_ns; }
uint64_t net_upstream_last_frame_ns(const net_upstream *u) { return u->last_frame_ns; }
pnb_axis_format net_upstream_format(const net_upstream *u) { return u->format; }

void net_upstream_describe_undecodable(const net_upstream *u, char *out, size_t cap)
{
    net_undec_describe(&u->watch, out, cap, pnb_axis_decoder_stats(u->dec));
}

void net_upstream_close(net_upstream *u, void (*done)(void *arg), void *arg)
{
    if (u->closing) return;
    u->closing = 1;
    u->done = done;
    u->done_arg = arg;
    if (u->gai_busy) uv_cancel((uv_req_t *)&u->gai_req);
    uv_close((uv_handle_t *)&u->retry, on_handle_closed);
    uv_close((uv_handle_t *)&u->check, on_handle_closed);
    if (u->lt.open > 0) net_looptime_close(&u->lt, on_looptime_closed, u);
    if (u->udp_mode && !uv_is_closing((uv_handle_t *)&u->udp))
        uv_close((uv_handle_t *)&u->udp, on_handle_closed);
    if (u->tcp_open && !uv_is_closing((uv_handle_t *)&u->tcp))
        uv_close((uv_handle_t *)&u->tcp, on_handle_closed);
}
