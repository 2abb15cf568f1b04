/* Downstream fan-out: listeners, clients, one write in flight each. */
#include "net/fanout.h"

#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define POOL_CAP 8192   /* packets up to this size are recycled */
#define POOL_MAX 256    /* recycled packets kept at most */
#define SWEEP_MS 250
#define LISTEN_BACKLOG 128

/* One encoded frame, shared by every client of a format; freed (or
 * recycled) when the last client's write is done with it. */
typedef struct packet {
    int refs;
    size_t len, cap;
    uint64_t arrival_ns;
    struct packet *next_free;
    char data[];
} packet;

typedef struct listener listener;

/* Frames a client may hold before they go out in one writev: the frames
 * published in one turn of the loop (a burst after an upstream hiccup, or
 * the backlog of a bridge that fell behind) go to each client together. */
#define BATCH_MAX 16

typedef struct client {
    uv_tcp_t tcp;
    uv_write_t wreq;
    listener *l;
    struct client *prev, *next;
    packet *inflight[BATCH_MAX];
    int ninflight;
    size_t inflight_bytes;
    packet *pending[BATCH_MAX];
    int npending;
    size_t pending_bytes;
    int writing;
    uint64_t write_start_ns;
    uint64_t connected_ns;
    uint64_t frames, drops, bytes;
    uint64_t in_window_start_ns, in_window_bytes;
    int closing;
    int counted;            /* 1 when it counts in l->nclients */
    char peer[64];
} client;

struct listener {
    uv_tcp_t tcp;
    net_fanout *f;
    int index;
    pnb_listen_kind kind;
    char host[PNB_HOST_MAX];
    int port;
    int nclients;
    int open;
    client *head;
};

struct net_fanout {
    uv_loop_t *loop;
    net_bridge_stats *stats;
    net_log_fn log;
    void *log_user;
    int nlisten;
    listener *ls;
    int max_clients;
    uv_timer_t sweep;
    uv_check_t flush_check; /* writes what this turn of the loop published */
    uv_idle_t flush_idle;   /* keeps the poll from blocking until then */
    int flush_due;
    pnb_axis_encoder enc_text, enc_bin;
    packet *free_list;
    int nfree;
    int closing;
    int open_handles;
    void (*done)(void *arg);
    void *done_arg;
    char inbuf[4096];
};

static void logf_(net_fanout *f, pnb_log_level level, const char *fmt, ...) PNB_PRINTF(3, 4);

static void logf_(net_fanout *f, pnb_log_level level, const char *fmt, ...)
{
    if (!f->log) return;
    char msg[512];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(msg, sizeof msg, fmt, ap);
    va_end(ap);
    f->log(f->log_user, level, msg);
}

/* ---- packets ------------------------------------------------------------ */

static packet *packet_new(net_fanout *f, size_t len)
{
    packet *p;
    if (len <= POOL_CAP && f->free_list) {
        p = f->free_list;
        f->free_list = p->next_free;
        f->nfree--;
    } else {
        size_t cap = len <= POOL_CAP ? POOL_CAP : len;
        p = malloc(sizeof *p + cap);
        if (!p) return NULL;
        p->cap = cap;
    }
    p->refs = 1;
    p->len = 0;
    p->next_free = NULL;
    return p;
}

static void packet_unref(net_fanout *f, packet *p)
{
    if (--p->refs > 0) return;
    if (p->cap == POOL_CAP && f->nfree < POOL_MAX && !f->closing) {
        p->next_free = f->free_list;
        f->free_list = p;
        f->nfree++;
    } else {
        free(p);
    }
}

/* ---- latency ------------------------------------------------------------ */

static void record_latency(net_bridge_stats *s, uint64_t ns)
{
    double sec = (double)ns * 1e-9;
    int b = 0;
    while (b < NET_LAT_NBOUNDS && sec > net_latency_bounds_s[b]) b++;
    s->latency_buckets[b]++;
    s->latency_count++;
    s->latency_sum_s += sec;
}

/* ---- clients ------------------------------------------------------------ */

static void maybe_finish(net_fanout *f)
{
    if (!f->closing || f->open_handles > 0) return;
    while (f->free_list) {
        packet *p = f->free_list;
        f->free_list = p->next_free;
        free(p);
    }
    void (*done)(void *) = f->done;
    void *arg = f->done_arg;
    free(f->ls);
    free(f);
    if (done) done(arg);
}

static void on_client_closed(uv_handle_t *h)
{
    client *c = h->data;
    listener *l = c->l;
    net_fanout *f = l->f;
    if (c->prev) c->prev->next = c->next;
    else if (l->head == c) l->head = c->next;
    if (c->next) c->next->prev = c->prev;
    if (c->counted) l->nclients--;
    free(c);
    f->open_handles--;
    maybe_finish(f);
}

static void close_client(client *c, net_disc_reason why)
{
    if (c->closing) return;
    net_fanout *f = c->l->f;
    c->closing = 1;
    f->stats->disconnects[why]++;
    for (int i = 0; i < c->npending; i++) packet_unref(f, c->pending[i]);
    c->npending = 0;
    c->pending_bytes = 0;
    if (why != NET_DISC_SHUTDOWN)
        logf_(f, why == NET_DISC_CLOSED ? PNB_LOG_INFO : PNB_LOG_WARN,
              "client %s on %s:%d closed (%s) after %llu frames, %llu dropped", c->peer,
              c->l->host, c->l->port, net_disc_reason_name(why),
              (unsigned long long)c->frames, (unsigned long long)c->drops);
    /* Any write still in flight is cancelled; its callback (which releases
     * the packets) runs before the close callback frees c. */
    uv_close((uv_handle_t *)&c->tcp, on_client_closed);
}

static void on_write(uv_write_t *req, int status);

static void start_write(client *c)
{
    net_fanout *f = c->l->f;
    uv_buf_t bufs[BATCH_MAX];
    uint64_t now = uv_hrtime();
    int n = c->npending;
    size_t total = c->pending_bytes;
    for (int i = 0; i < n; i++) {
        packet *p = c->pending[i];
        bufs[i] = uv_buf_init(p->data, (unsigned)p->len);
        record_latency(f->stats, now - p->arrival_ns);
    }
    c->frames += (uint64_t)n;
    c->bytes += total;
    f->stats->frames_out += (uint64_t)n;
    f->stats->bytes_out += total;

    /* Try the kernel first: a client that keeps up takes the whole batch
     * now, so frames that arrive together (a burst after an upstream
     * hiccup) do not count as lag.  Only what the socket cannot take goes
     * into a write request that stays in flight. */
    int rc = uv_try_write((uv_stream_t *)&c->tcp, bufs, (unsigned)n);
    size_t done = rc > 0 ? (size_t)rc : 0;
    if (rc < 0 && rc != UV_EAGAIN) {
        for (int i = 0; i < n; i++) packet_unref(f, c->pending[i]);
        c->npending = 0;
        c->pending_bytes = 0;
        close_client(c, rc == UV_EPIPE || rc == UV_ECONNRESET ? NET_DISC_CLOSED : NET_DISC_ERROR);
        return;
    }
    int first = 0;
    while (first < n && done >= bufs[first].len) {
        done -= bufs[first].len;
        packet_unref(f, c->pending[first]);
        first++;
    }
    if (first == n) {
        c->npending = 0;
        c->pending_bytes = 0;
        return;
    }
    bufs[first].base += done;
    bufs[first].len -= done;
    c->ninflight = 0;
    c->inflight_bytes = 0;
    for (int i = first; i < n; i++) {
        c->inflight[c->ninflight++] = c->pending[i];
        c->inflight_bytes += bufs[i].len;
    }
    c->npending = 0;
    c->pending_bytes = 0;
    c->writing = 1;
    c->write_start_ns = now;
    rc = uv_write(&c->wreq, (uv_stream_t *)&c->tcp, bufs + first, (unsigned)(n - first), on_write);
    if (rc != 0) {
        /* No callback will come: release here. */
        for (int i = 0; i < c->ninflight; i++) packet_unref(f, c->inflight[i]);
        c->ninflight = 0;
        c->inflight_bytes = 0;
        c->writing = 0;
        close_client(c, NET_DISC_ERROR);
    }
}

static void on_write(uv_write_t *req, int status)
{
    client *c = pnb_container_of(req, client, wreq);
    net_fanout *f = c->l->f;
    for (int i = 0; i < c->ninflight; i++) packet_unref(f, c->inflight[i]);
    c->ninflight = 0;
    c->inflight_bytes = 0;
    c->writing = 0;
    if (c->closing) return;
    if (status < 0) {
        close_client(c, status == UV_EPIPE || status == UV_ECONNRESET ? NET_DISC_CLOSED
                                                                       : NET_DISC_ERROR);
        return;
    }
    if (c->npending > 0) start_write(c);
}

/* After the loop's I/O callbacks: every client with frames and no write
 * in flight writes them, one syscall each however many frames the turn
 * published.  In steady state that is one frame; when the bridge falls
 * behind (a thousand clients cost more than a frame period) the frames
 * read together go together, so it catches up instead of queueing. */
static void on_flush(uv_check_t *h)
{
    net_fanout *f = h->data;
    f->flush_due = 0;
    uv_check_stop(&f->flush_check);
    uv_idle_stop(&f->flush_idle);
    for (int i = 0; i < f->nlisten; i++) {
        client *c = f->ls[i].head;
        while (c) {
            client *next = c->next;
            if (!c->closing && !c->writing && c->npending > 0) start_write(c);
            c = next;
        }
    }
}

static void on_flush_idle(uv_idle_t *h)
{
    (void)h;
}

static size_t unsent_bytes(const client *c)
{
    return c->inflight_bytes + c->pending_bytes +
           uv_stream_get_write_queue_size((const uv_stream_t *)&c->tcp);
}

static void enqueue(client *c, packet *p)
{
    if (c->closing) return;
    net_fanout *f = c->l->f;
    if (c->writing && c->npending >= NET_FANOUT_MAX_LAG) {
        /* More than NET_FANOUT_MAX_LAG frames behind its write in flight:
         * a live viewer wants the newest pose, not a backlog, so skip to
         * it. */
        for (int i = 0; i < c->npending; i++) packet_unref(f, c->pending[i]);
        c->drops += (uint64_t)c->npending;
        f->stats->client_drops += (uint64_t)c->npending;
        c->npending = 0;
        c->pending_bytes = 0;
    }
    p->refs++;
    c->pending[c->npending++] = p;
    c->pending_bytes += p->len;
    if (unsent_bytes(c) > NET_FANOUT_BACKLOG_LIMIT) {
        close_client(c, NET_DISC_BACKLOG);
        return;
    }
    /* A client that is not writing takes its frames at the end of the
     * loop's turn (flush), all in one write; a full batch goes now. */
    if (!c->writing && c->npending == BATCH_MAX) start_write(c);
}

static void on_client_alloc(uv_handle_t *h, size_t suggested, uv_buf_t *buf)
{
    (void)suggested;
    client *c = h->data;
    buf->base = c->l->f->inbuf;
    buf->len = sizeof c->l->f->inbuf;
}

static void on_client_read(uv_stream_t *s, ssize_t nread, const uv_buf_t *buf)
{
    (void)buf;
    client *c = s->data;
    if (nread == 0) return;
    if (nread == UV_EOF) {
        /* A half-close (`nc < /dev/null`) still wants the stream: stop
         * reading and keep sending.  A client that closed for good makes
         * the next write fail, and that closes it. */
        uv_read_stop(s);
        return;
    }
    if (nread < 0) {
        close_client(c, nread == UV_ECONNRESET ? NET_DISC_CLOSED : NET_DISC_ERROR);
        return;
    }
    /* Clients have nothing to say to a broadcast: what they send is read
     * and thrown away, and one that sends a flood is closed. */
    uint64_t now = uv_hrtime();
    if (now - c->in_window_start_ns > 1000000000ull) {
        c->in_window_start_ns = now;
        c->in_window_bytes = 0;
    }
    c->in_window_bytes += (uint64_t)nread;
    if (c->in_window_bytes > NET_FANOUT_INPUT_LIMIT) close_client(c, NET_DISC_INPUT);
}

static void peer_name(uv_tcp_t *t, char *buf, size_t cap)
{
    struct sockaddr_storage ss;
    int len = sizeof ss;
    char ip[64] = "?";
    int port = 0;
    if (uv_tcp_getpeername(t, (struct sockaddr *)&ss, &len) == 0) {
        if (ss.ss_family == AF_INET) {
            uv_ip4_name((struct sockaddr_in *)&ss, ip, sizeof ip);
            port = ntohs(((struct sockaddr_in *)&ss)->sin_port);
        } else if (ss.ss_family == AF_INET6) {
            uv_ip6_name((struct sockaddr_in6 *)&ss, ip, sizeof ip);
            port = ntohs(((struct sockaddr_in6 *)&ss)->sin6_port);
        }
    }
    snprintf(buf, cap, ss.ss_family == AF_INET6 ? "[%s]:%d" : "%s:%d", ip, port);
}

static void on_connection(uv_stream_t *server, int status)
{
    listener *l = server->data;
    net_fanout *f = l->f;
    if (status < 0 || f->closing) return;
    client *c = calloc(1, sizeof *c);
    if (!c) return;
    if (uv_tcp_init(f->loop, &c->tcp) != 0) {
        free(c);
        return;
    }
    c->tcp.data = c;
    c->l = l;
    f->open_handles++;
    c->next = l->head;
    if (l->head) l->head->prev = c;
    l->head = c;
    if (uv_accept(server, (uv_stream_t *)&c->tcp) != 0) {
        close_client(c, NET_DISC_ERROR);
        return;
    }
    peer_name(&c->tcp, c->peer, sizeof c->peer);
    if (l->nclients >= f->max_clients) {
        logf_(f, PNB_LOG_WARN, "refused %s on %s:%d: %d clients is the limit", c->peer, l->host,
              l->port, f->max_clients);
        close_client(c, NET_DISC_LIMIT);
        return;
    }
    c->counted = 1;
    l->nclients++;
    c->connected_ns = c->in_window_start_ns = uv_hrtime();
    uv_tcp_nodelay(&c->tcp, 1);
    /* A small kernel send buffer keeps a stalled client's backlog (and so
     * its latency once it reads again) to a fraction of a second, and lets
     * the write timeout see a client that stopped reading. */
    int sndbuf = NET_FANOUT_SNDBUF;
    uv_send_buffer_size((uv_handle_t *)&c->tcp, &sndbuf);
    uv_read_start((uv_stream_t *)&c->tcp, on_client_alloc, on_client_read);
    logf_(f, PNB_LOG_INFO, "client %s connected to %s:%d (%s)", c->peer, l->host, l->port,
          l->kind == PNB_LISTEN_TEXT ? "text" : "binary");
}

/* ---- sweep: write timeouts ----------------------------------------------- */

static void on_sweep(uv_timer_t *t)
{
    net_fanout *f = t->data;
    uint64_t now = uv_hrtime();
    for (int i = 0; i < f->nlisten; i++) {
        client *c = f->ls[i].head;
        while (c) {
            client *next = c->next;
            if (!c->closing) {
                if (c->writing &&
                    now - c->write_start_ns > (uint64_t)NET_FANOUT_WRITE_TIMEOUT_MS * 1000000ull)
                    close_client(c, NET_DISC_TIMEOUT);
                else if (unsent_bytes(c) > NET_FANOUT_BACKLOG_LIMIT)
                    close_client(c, NET_DISC_BACKLOG);
            }
            c = next;
        }
    }
}

/* ---- publish ------------------------------------------------------------ */

static packet *make_packet(net_fanout *f, const pnb_axis_frame *fr, pnb_listen_kind kind,
                           uint64_t arrival_ns)
{
    packet *p;
    if (fr->raw && kind == PNB_LISTEN_TEXT && fr->format == PNB_AXIS_TEXT) {
        /* The decoder's raw text ends at "||"; Axis ends lines with CRLF. */
        if (!(p = packet_new(f, fr->raw_len + 2))) return NULL;
        memcpy(p->data, fr->raw, fr->raw_len);
        memcpy(p->data + fr->raw_len, "\r\n", 2);
        p->len = fr->raw_len + 2;
    } else if (fr->raw && kind == PNB_LISTEN_BINARY && fr->format != PNB_AXIS_TEXT) {
        if (!(p = packet_new(f, fr->raw_len))) return NULL;
        memcpy(p->data, fr->raw, fr->raw_len);
        p->len = fr->raw_len;
    } else {
        /* Re-encoded: another format, or values the splicer made (raw is
         * NULL); a frame index the source gave is kept. */
        pnb_axis_encoder *e = kind == PNB_LISTEN_TEXT ? &f->enc_text : &f->enc_bin;
        if (fr->has_frame_index) e->frame_index = fr->frame_index;
        size_t bound = pnb_axis_encode_frame_bound(e, fr);
        if (!(p = packet_new(f, bound))) return NULL;
        long n = pnb_axis_encode(e, fr, p->data, p->cap);
        if (n < 0) {
            packet_unref(f, p);
            return NULL;
        }
        p->len = (size_t)n;
    }
    p->arrival_ns = arrival_ns;
    return p;
}

void net_fanout_publish(net_fanout *f, const pnb_axis_frame *fr, uint64_t arrival_ns)
{
    if (f->closing) return;
    packet *pk[2] = {NULL, NULL};
    for (int i = 0; i < f->nlisten; i++) {
        listener *l = &f->ls[i];
        if (!l->head) continue;
        if (!pk[l->kind] && !(pk[l->kind] = make_packet(f, fr, l->kind, arrival_ns))) continue;
        client *c = l->head;
        while (c) {
            client *next = c->next; /* enqueue may close c */
            enqueue(c, pk[l->kind]);
            c = next;
        }
    }
    for (int k = 0; k < 2; k++)
        if (pk[k]) packet_unref(f, pk[k]);
    if (!f->flush_due) {
        f->flush_due = 1;
        uv_check_start(&f->flush_check, on_flush);
        uv_idle_start(&f->flush_idle, on_flush_idle);
    }
}

/* ---- start / stop ------------------------------------------------------- */

static void on_listener_closed(uv_handle_t *h)
{
    listener *l = h->data;
    net_fanout *f = l->f;
    l->open = 0;
    f->open_handles--;
    maybe_finish(f);
}

static void on_own_handle_closed(uv_handle_t *h)
{
    net_fanout *f = h->data;
    f->open_handles--;
    maybe_finish(f);
}

static int open_listener(net_fanout *f, listener *l, pnb_err *err)
{
    struct sockaddr_storage ss;
    int rc;
    if (uv_ip4_addr(l->host, l->port, (struct sockaddr_in *)&ss) != 0 &&
        uv_ip6_addr(l->host, l->port, (struct sockaddr_in6 *)&ss) != 0)
        return pnb_err_set(err, "cannot listen on %s:%d: not a numeric address", l->host,
                           l->port);
    if ((rc = uv_tcp_init(f->loop, &l->tcp)) != 0)
        return pnb_err_set(err, "cannot listen on %s:%d: %s", l->host, l->port, uv_strerror(rc));
    l->tcp.data = l;
    l->open = 1;
    f->open_handles++;
    if ((rc = uv_tcp_bind(&l->tcp, (const struct sockaddr *)&ss, 0)) != 0 ||
        (rc = uv_listen((uv_stream_t *)&l->tcp, LISTEN_BACKLOG, on_connection)) != 0)
        return pnb_err_set(err, "cannot listen on %s:%d: %s", l->host, l->port, uv_strerror(rc));
    struct sockaddr_storage bound;
    int len = sizeof bound;
    if (uv_tcp_getsockname(&l->tcp, (struct sockaddr *)&bound, &len) == 0)
        l->port = ntohs(bound.ss_family == AF_INET6
                            ? ((struct sockaddr_in6 *)&bound)->sin6_port
                            : ((struct sockaddr_in *)&bound)->sin_port);
    return 0;
}

int net_fanout_start(net_fanout **out, uv_loop_t *loop, const pnb_config *cfg,
                     net_bridge_stats *stats, net_log_fn log, void *log_user, pnb_err *err)
{
    net_fanout *f = calloc(1, sizeof *f);
    if (!f) return pnb_err_set(err, "out of memory");
    f->ls = calloc((size_t)(cfg->nlisten ? cfg->nlisten : 1), sizeof *f->ls);
    if (!f->ls) {
        free(f);
        return pnb_err_set(err, "out of memory");
    }
    f->loop = loop;
    f->stats = stats;
    f->log = log;
    f->log_user = log_user;
    f->max_clients = cfg->max_clients;
    pnb_axis_encoder_init(&f->enc_text, PNB_AXIS_TEXT);
    pnb_axis_encoder_init(&f->enc_bin, PNB_AXIS_BINARY);
    uv_timer_init(loop, &f->sweep);
    f->sweep.data = f;
    uv_check_init(loop, &f->flush_check);
    f->flush_check.data = f;
    uv_idle_init(loop, &f->flush_idle);
    f->flush_idle.data = f;
    f->open_handles = 3;
    uv_timer_start(&f->sweep, on_sweep, SWEEP_MS, SWEEP_MS);
    *out = f;
    for (int i = 0; i < cfg->nlisten; i++) {
        listener *l = &f->ls[i];
        l->f = f;
        l->index = i;
        l->kind = cfg->listen[i].kind;
        snprintf(l->host, sizeof l->host, "%s", cfg->listen[i].host);
        l->port = cfg->listen[i].port;
        f->nlisten = i + 1;
        if (open_listener(f, l, err) != 0) {
            net_fanout_close(f, NULL, NULL);
            *out = NULL;
            return -1;
        }
    }
    return 0;
}

void net_fanout_close(net_fanout *f, void (*done)(void *arg), void *arg)
{
    if (f->closing) return;
    f->closing = 1;
    f->done = done;
    f->done_arg = arg;
    uv_close((uv_handle_t *)&f->sweep, on_own_handle_closed);
    uv_close((uv_handle_t *)&f->flush_check, on_own_handle_closed);
    uv_close((uv_handle_t *)&f->flush_idle, on_own_handle_closed);
    for (int i = 0; i < f->nlisten; i++) {
        listener *l = &f->ls[i];
        for (client *c = l->head; c; c = c->next) close_client(c, NET_DISC_SHUTDOWN);
        if (l->open && !uv_is_closing((uv_handle_t *)&l->tcp))
            uv_close((uv_handle_t *)&l->tcp, on_listener_closed);
    }
}

/* ---- introspection ------------------------------------------------------ */

int net_fanout_clients(const net_fanout *f, int i)
{
    if (i >= 0) return i < f->nlisten ? f->ls[i].nclients : 0;
    int n = 0;
    for (int k = 0; k < f->nlisten; k++) n += f->ls[k].nclients;
    return n;
}

int net_fanout_port(const net_fanout *f, int i)
{
    return i >= 0 && i < f->nlisten ? f->ls[i].port : -1;
}

static const char *kind_name(pnb_listen_kind k)
{
    return k == PNB_LISTEN_TEXT ? "text" : "binary";
}

cJSON *net_fanout_listeners_json(const net_fanout *f)
{
    cJSON *arr = cJSON_CreateArray();
    for (int i = 0; arr && i < f->nlisten; i++) {
        const listener *l = &f->ls[i];
        cJSON *o = cJSON_CreateObject();
        cJSON_AddStringToObject(o, "kind", kind_name(l->kind));
        cJSON_AddStringToObject(o, "host", l->host);
        cJSON_AddNumberToObject(o, "port", l->port);
        cJSON_AddNumberToObject(o, "clients", l->nclients);
        cJSON_AddItemToArray(arr, o);
    }
    return arr;
}

cJSON *net_fanout_clients_json(const net_fanout *f)
{
    cJSON *arr = cJSON_CreateArray();
    uint64_t now = uv_hrtime();
    for (int i = 0; arr && i < f->nlisten; i++) {
        const listener *l = &f->ls[i];
        for (const client *c = l->head; c; c = c->next) {
            if (!c->counted || c->closing) continue;
            cJSON *o = cJSON_CreateObject();
            cJSON_AddStringToObject(o, "kind", kind_name(l->kind));
            cJSON_AddNumberToObject(o, "listen_port", l->port);
            cJSON_AddStringToObject(o, "peer", c->peer);
            cJSON_AddNumberToObject(o, "frames", (double)c->frames);
            cJSON_AddNumberToObject(o, "drops", (double)c->drops);
            cJSON_AddNumberToObject(o, "bytes", (double)c->bytes);
            cJSON_AddNumberToObject(o, "lag_frames", c->npending);
            cJSON_AddNumberToObject(o, "connected_s", (double)(now - c->connected_ns) * 1e-9);
            cJSON_AddItemToArray(arr, o);
        }
    }
    return arr;
}
