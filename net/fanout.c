/* Downstream fan-out: one listener of the connection layer (net/conn.h)
 * per configured listen entry, frames encoded once per format and shared
 * by every client of that format. */
#include "net/fanout.h"

#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define POOL_CAP 8192   /* packets up to this size are recycled */
#define POOL_MAX 256    /* recycled packets kept at most */
#define SWEEP_MS 250

/* Frames a client may hold before they go out in one writev: the frames
 * published in one turn of the loop (a burst after an upstream hiccup, or
 * the backlog of a bridge that fell behind) go to each client together. */
#define BATCH_MAX 16

typedef struct listener {
    net_listener *l;
    net_fanout *f;
    pnb_listen_kind kind;
    char host[PNB_HOST_MAX];
    int port;
    int open;
} listener;

struct net_fanout {
    net_bridge_stats *stats;
    net_logger log;
    int nlisten;
    listener *ls;
    uv_check_t flush_check; /* writes what this turn of the loop published */
    uv_idle_t flush_idle;   /* keeps the poll from blocking until then */
    int flush_due;
    pnb_axis_encoder enc_text, enc_bin;
    net_fanout_tap tap;     /* the binary bytes of every frame, or NULL */
    void *tap_user;
    net_msg_pool *pool;
    net_ratelog refuse_log; /* one refusal line per NET_FANOUT_LOG_MS */
    int closing;
    int open_handles;       /* the two flush handles and the open listeners */
    net_done done;
};

static listener *listener_of(const net_conn *c)
{
    return net_listener_user(net_conn_listener(c));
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

/* ---- the connection layer's hooks ------------------------------------- */

static const char *kind_name(pnb_listen_kind k)
{
    return k == PNB_LISTEN_TEXT ? "text" : "binary";
}

static void on_open(net_conn *c)
{
    listener *l = listener_of(c);
    net_log(&l->f->log, PNB_LOG_INFO, "client %s connected to %s:%d (%s)", net_conn_peer(c),
            l->host, l->port, kind_name(l->kind));
}

/* A half-close (`nc < /dev/null`) still wants the stream: reading has
 * stopped, sending goes on.  A client that closed for good makes the next
 * write fail, and that closes it. */
static void on_eof(net_conn *c) { (void)c; }

static void on_sent(net_conn *c, net_msg *const *msgs, int n, size_t bytes)
{
    net_bridge_stats *s = listener_of(c)->f->stats;
    uint64_t now = uv_hrtime();
    for (int i = 0; i < n; i++) record_latency(s, now - msgs[i]->stamp_ns);
    s->frames_out += (uint64_t)n;
    s->bytes_out += bytes;
}

static void on_drop(net_conn *c, int n, int first)
{
    (void)first;
    listener_of(c)->f->stats->client_drops += (uint64_t)n;
}

static void on_close(net_conn *c, net_disc_reason why)
{
    listener *l = listener_of(c);
    l->f->stats->disconnects[why]++;
    if (why != NET_DISC_SHUTDOWN)
        net_log(&l->f->log, why == NET_DISC_CLOSED ? PNB_LOG_INFO : PNB_LOG_WARN,
                "client %s on %s:%d closed (%s) after %llu frames, %llu dropped",
                net_conn_peer(c), l->host, l->port, net_disc_reason_name(why),
                (unsigned long long)net_conn_msgs_sent(c),
                (unsigned long long)net_conn_dropped(c));
}

static void on_refuse(net_listener *nl, const char *peer, const char *why)
{
    listener *l = net_listener_user(nl);
    l->f->stats->disconnects[NET_DISC_LIMIT]++;
    /* A flood of connections must not become a flood of log lines. */
    uint64_t n = net_ratelog_hit(&l->f->refuse_log, uv_hrtime(), NET_FANOUT_LOG_MS);
    if (!n) return;
    const char *what = strcmp(why, "max_per_ip") == 0 ? "clients from its address already"
                       : strcmp(why, "fds") == 0      ? "file descriptors kept for control "
                                                        "and HTTP"
                                                      : "clients is the limit";
    net_log(&l->f->log, PNB_LOG_WARN, "refused %s on %s:%d: %d %s (%llu refused in %u s)", peer,
            l->host, l->port, net_listener_count(nl), what, (unsigned long long)n,
            NET_FANOUT_LOG_MS / 1000u);
}

/* Clients have nothing to say to a broadcast: what they send is read and
 * thrown away (no on_read), and one that floods is closed (input). */
static const net_conn_ops fanout_ops = {
    .on_open = on_open,
    .on_eof = on_eof,
    .on_sent = on_sent,
    .on_drop = on_drop,
    .on_close = on_close,
    .on_refuse = on_refuse,
};

/* ---- writing ------------------------------------------------------------ */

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
        if (!f->ls[i].open) continue;
        for (net_conn *c = net_listener_first(f->ls[i].l), *next; c; c = next) {
            next = net_conn_next(c);
            if (!net_conn_writing(c) && net_conn_queued(c) > 0) net_conn_flush(c);
        }
    }
}

static void on_flush_idle(uv_idle_t *h)
{
    (void)h;
}

/* ---- publish ------------------------------------------------------------ */

static net_msg *make_packet(net_fanout *f, const pnb_axis_frame *fr, pnb_listen_kind kind,
                            uint64_t arrival_ns)
{
    net_msg *p;
    if (fr->raw && kind == PNB_LISTEN_TEXT && fr->format == PNB_AXIS_TEXT && !fr->raw_breaks) {
        /* The decoder's raw text ends at "||"; Axis ends lines with CRLF.
         * A frame whose sender split it with NUL or line breaks is
         * re-encoded below instead (same values, IDX, name and decimals),
         * so that a client reading a line per frame gets Axis's shape. */
        if (!(p = net_msg_pool_get(f->pool, fr->raw_len + 2))) return NULL;
        memcpy(p->data, fr->raw, fr->raw_len);
        memcpy(p->data + fr->raw_len, "\r\n", 2);
        p->len = fr->raw_len + 2;
    } else if (fr->raw && kind == PNB_LISTEN_BINARY && fr->format != PNB_AXIS_TEXT) {
        if (!(p = net_msg_pool_get(f->pool, fr->raw_len))) return NULL;
        memcpy(p->data, fr->raw, fr->raw_len);
        p->len = fr->raw_len;
    } else {
        /* Re-encoded: another format, or values the splicer made (raw is
         * NULL); a frame index the source gave is kept. */
        pnb_axis_encoder *e = kind == PNB_LISTEN_TEXT ? &f->enc_text : &f->enc_bin;
        if (fr->has_frame_index) e->frame_index = fr->frame_index;
        size_t bound = pnb_axis_encode_frame_bound(e, fr);
        if (!(p = net_msg_pool_get(f->pool, bound))) return NULL;
        long n = pnb_axis_encode(e, fr, p->data, p->cap);
        if (n < 0) {
            net_msg_unref(p);
            return NULL;
        }
        p->len = (size_t)n;
    }
    p->stamp_ns = arrival_ns;
    return p;
}

void net_fanout_publish(net_fanout *f, const pnb_axis_frame *fr, uint64_t arrival_ns)
{
    if (f->closing) return;
    net_msg *pk[2] = {NULL, NULL};
    for (int i = 0; i < f->nlisten; i++) {
        listener *l = &f->ls[i];
        net_conn *c = net_listener_first(l->l);
        if (!c) continue;
        if (!pk[l->kind] && !(pk[l->kind] = make_packet(f, fr, l->kind, arrival_ns))) continue;
        for (net_conn *next; c; c = next) {
            next = net_conn_next(c); /* a send may close c, never free it */
            net_conn_send(c, pk[l->kind]);
            /* A client that is not writing takes its frames at the end of
             * the loop's turn (flush), all in one write; a full batch goes
             * now. */
            if (!net_conn_writing(c) && net_conn_queued(c) >= BATCH_MAX) net_conn_flush(c);
        }
    }
    if (f->tap && (pk[PNB_LISTEN_BINARY] ||
                   (pk[PNB_LISTEN_BINARY] = make_packet(f, fr, PNB_LISTEN_BINARY, arrival_ns))))
        f->tap(f->tap_user, fr, pk[PNB_LISTEN_BINARY]->data, pk[PNB_LISTEN_BINARY]->len);
    for (int k = 0; k < 2; k++) net_msg_unref(pk[k]);
    if (!f->flush_due) {
        f->flush_due = 1;
        uv_check_start(&f->flush_check, on_flush);
        uv_idle_start(&f->flush_idle, on_flush_idle);
    }
}

void net_fanout_set_tap(net_fanout *f, net_fanout_tap tap, void *user)
{
    f->tap = tap;
    f->tap_user = user;
}

/* ---- start / stop ------------------------------------------------------- */

static void maybe_finish(net_fanout *f)
{
    if (!f->closing || f->open_handles > 0) return;
    net_msg_pool_free(f->pool);
    net_done done = f->done;
    free(f->ls);
    free(f);
    net_done_run(done);
}

static void on_listener_done(void *arg)
{
    listener *l = arg;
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

int net_fanout_start(net_fanout **out, uv_loop_t *loop, const pnb_config *cfg,
                     net_bridge_stats *stats, net_logger log, pnb_err *err)
{
    net_fanout *f = calloc(1, sizeof *f);
    if (!f) return pnb_err_set(err, "out of memory");
    f->ls = calloc((size_t)(cfg->nlisten ? cfg->nlisten : 1), sizeof *f->ls);
    f->pool = net_msg_pool_new(POOL_CAP, POOL_MAX);
    if (!f->ls || !f->pool) {
        net_msg_pool_free(f->pool);
        free(f->ls);
        free(f);
        return pnb_err_set(err, "out of memory");
    }
    f->stats = stats;
    f->log = log;
    pnb_axis_encoder_init(&f->enc_text, PNB_AXIS_TEXT);
    pnb_axis_encoder_init(&f->enc_bin, PNB_AXIS_BINARY);
    uv_check_init(loop, &f->flush_check);
    f->flush_check.data = f;
    uv_idle_init(loop, &f->flush_idle);
    f->flush_idle.data = f;
    f->open_handles = 2;
    *out = f;
    net_listener_opts lo = {
        .dual_stack = 1,
        .lim = {.max_conns = cfg->max_clients,
                .max_per_ip = cfg->max_clients_per_ip,
                .fd_reserve = NET_FANOUT_FD_RESERVE,
                .queue_max = NET_FANOUT_MAX_LAG,
                .overflow = NET_OVERFLOW_SKIP,
                .backlog_bytes = NET_FANOUT_BACKLOG_LIMIT,
                .write_timeout_ms = NET_FANOUT_WRITE_TIMEOUT_MS,
                .input_per_s = NET_FANOUT_INPUT_LIMIT,
                /* A small kernel send buffer keeps a stalled client's backlog
                 * (and so its latency once it reads again) to a fraction of
                 * a second, and lets the write timeout see a client that
                 * stopped reading. */
                .sndbuf = NET_FANOUT_SNDBUF,
                .nodelay = 1,
                .try_write = 1,
                .tick_ms = SWEEP_MS},
        .ops = &fanout_ops,
        .conn_size = sizeof(net_conn),
        .read_buf = 4096,
    };
    for (int i = 0; i < cfg->nlisten; i++) {
        listener *l = &f->ls[i];
        l->f = f;
        l->kind = cfg->listen[i].kind;
        snprintf(l->host, sizeof l->host, "%s", cfg->listen[i].host);
        f->nlisten = i + 1;
        lo.host = l->host;
        lo.port = cfg->listen[i].port;
        lo.user = l;
        if (net_listener_start(&l->l, loop, &lo, err) != 0) {
            net_fanout_close(f, NULL, NULL);
            *out = NULL;
            return -1;
        }
        l->open = 1;
        f->open_handles++;
        l->port = net_listener_port(l->l);
    }
    return 0;
}

void net_fanout_close(net_fanout *f, void (*done)(void *arg), void *arg)
{
    if (!net_close_begin(&f->closing, &f->done, done, arg)) return;
    uv_close((uv_handle_t *)&f->flush_check, on_own_handle_closed);
    uv_close((uv_handle_t *)&f->flush_idle, on_own_handle_closed);
    for (int i = 0; i < f->nlisten; i++)
        if (f->ls[i].open) net_listener_close(f->ls[i].l, NET_DISC_SHUTDOWN, 0, on_listener_done,
                                              &f->ls[i]);
}

/* ---- introspection ------------------------------------------------------ */

int net_fanout_clients(const net_fanout *f, int i)
{
    if (i >= 0) return i < f->nlisten && f->ls[i].open ? net_listener_count(f->ls[i].l) : 0;
    int n = 0;
    for (int k = 0; k < f->nlisten; k++)
        if (f->ls[k].open) n += net_listener_count(f->ls[k].l);
    return n;
}

int net_fanout_port(const net_fanout *f, int i)
{
    return i >= 0 && i < f->nlisten ? f->ls[i].port : -1;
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
        cJSON_AddNumberToObject(o, "clients", net_fanout_clients(f, i));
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
        if (!l->open) continue;
        for (const net_conn *c = net_listener_first(l->l); c; c = net_conn_next(c)) {
            if (net_conn_is_closing(c)) continue;
            cJSON *o = cJSON_CreateObject();
            cJSON_AddStringToObject(o, "kind", kind_name(l->kind));
            cJSON_AddNumberToObject(o, "listen_port", l->port);
            cJSON_AddStringToObject(o, "peer", net_conn_peer(c));
            cJSON_AddNumberToObject(o, "frames", (double)net_conn_msgs_sent(c));
            cJSON_AddNumberToObject(o, "drops", (double)net_conn_dropped(c));
            cJSON_AddNumberToObject(o, "bytes", (double)net_conn_bytes_sent(c));
            cJSON_AddNumberToObject(o, "lag_frames", (double)net_conn_queued(c));
            cJSON_AddNumberToObject(o, "connected_s",
                                    (double)(now - net_conn_connected_ns(c)) * 1e-9);
            cJSON_AddItemToArray(arr, o);
        }
    }
    return arr;
}
