/* NATS publisher and subscriber on the bridge's loop. */
#include "net/nats.h"

#include <errno.h>
#include <poll.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <unistd.h>

/* The adapter defines its functions in the header, so it is included in
 * this one file only. */
#include <nats/adapters/libuv.h>
#include <nats/nats.h>

#include "src/base/natsurl.h"

/* Unsent bytes past which a frame is dropped rather than queued: about
 * 0.3 s of one avatar's 1.5 KB binary frames at 120 fps.  Live motion that
 * arrives late is worth less than the next frame on time. */
#define PENDING_MAX (64 * 1024)
#define LINK_MS 50              /* how often the connection's state is looked at */
#define STATUS_MS 1000
#define CONNECT_TIMEOUT_MS 2000
#define RECONNECT_WAIT_MS 250
#define PING_MS 1000            /* a silent server is given up after 3 pings */
#define SUB_MSGS_MAX 4096       /* the subscription's own bound, in messages */
#define SUB_BYTES_MAX (8 * 1024 * 1024)
#define FRAME_MAX 65536
/* Waiting for a first connection: how long the check at start may take
 * (before the loop runs), how often the server is tried after, and how
 * long one try's TCP connect may take. */
#define START_PROBE_MS 250
#define RETRY_MS 1000
#define PROBE_MS 1000
/* The library's connect after the start runs on the loop once the server
 * has taken a TCP connection, and holds the loop for its handshake: at
 * most this long, and a server that accepts and then fails it is tried
 * again at twice the interval each time, up to RETRY_MAX_MS. */
#define LATE_CONNECT_MS 250
#define RETRY_MAX_MS 30000
/* Messages read and handed on, kept to be destroyed together (see
 * release_msgs): at 120 fps the link timer finds about six. */
#define USED_MAX 64

struct net_nats {
    uv_loop_t *loop;
    natsOptions *opts;
    natsConnection *nc;
    natsSubscription *sub;
    natsStatistics *nstats;
    pnb_nats_url url;
    char shown[PNB_NATS_URL_MAX];
    char role[16];
    int subscribe;
    net_nats_cbs cbs;
    net_logger lg;
    net_nats_stats stats;
    natsConnStatus last;         /* the state seen by the link timer */
    uint64_t lib_reconnects;     /* the library's count when last looked at */

    uv_timer_t link, status;
    uv_check_t drain;            /* subscriber: after each poll, the messages read */
    natsMsg *used[USED_MAX];     /* subscriber: handed on, not yet destroyed */
    int nused;

    /* Before the first connection (nc NULL): a timer between tries, each
     * try a name lookup and a TCP connect on the loop, then the library's
     * connect once the server is known to accept. */
    uv_timer_t retry;
    uv_getaddrinfo_t gai;
    uv_tcp_t probe;
    uv_connect_t probe_req;
    int probe_open;              /* probe is initialised and not yet closed */
    int probing;                 /* a TCP connect is in flight */
    char why[192];               /* the last reason logged while waiting */
    int retry_ms;                /* the wait before the next try */

    int open_handles;
    int open_reqs;
    int closing;
    net_done done;
};

static const char *conn_state_name(natsConnStatus s)
{
    switch (s) {
    case NATS_CONN_STATUS_CONNECTED: return "connected";
    case NATS_CONN_STATUS_CONNECTING: return "connecting";
    case NATS_CONN_STATUS_RECONNECTING: return "reconnecting";
    case NATS_CONN_STATUS_CLOSED: return "closed";
    default: return "disconnected";
    }
}

/* The library's reason for the last failure, for one log line. */
static const char *last_error(natsStatus s)
{
    const char *text = nats_GetLastError(NULL);
    /* Its text starts with the library's own source position, "(conn.c:
     * 2088): ", which says nothing to an operator. */
    const char *end = text && text[0] == '(' ? strstr(text, "): ") : NULL;
    if (end) text = end + 3;
    return text && *text ? text : natsStatus_GetText(s);
}

/* natsMsg_Destroy does not free a message: it queues it for the library's
 * collector thread and wakes that thread when it sleeps, a futex call and
 * a thread to schedule for each message.  Destroying the messages of a
 * while at once, off the frame's path (the link timer, or a full list),
 * wakes it once for all of them. */
static void release_msgs(net_nats *n)
{
    for (int i = 0; i < n->nused; i++) natsMsg_Destroy(n->used[i]);
    n->nused = 0;
}

/* ---- state --------------------------------------------------------------- */

static void on_link_timer(uv_timer_t *t)
{
    net_nats *n = t->data;
    release_msgs(n);
    natsConnStatus s = natsConnection_Status(n->nc);
    uint64_t rc = n->lib_reconnects;
    if (natsConnection_GetStats(n->nc, n->nstats) == NATS_OK)
        natsStatistics_GetCounts(n->nstats, NULL, NULL, NULL, NULL, &rc);
    int was = n->last == NATS_CONN_STATUS_CONNECTED;
    int is = s == NATS_CONN_STATUS_CONNECTED;
    /* A reconnect quicker than the timer shows only in the count: it is
     * still a new connection, whose stream starts afresh. */
    int bounced = was && is && rc != n->lib_reconnects;
    n->lib_reconnects = rc;
    n->stats.reconnects = rc;
    if (s == n->last && !bounced) return;
    /* In a cluster the library may have reconnected to another server. */
    char url[PNB_HOST_MAX + 16], now_at[PNB_HOST_MAX + 32] = "";
    if (is && natsConnection_GetConnectedUrl(n->nc, url, sizeof url) == NATS_OK)
        snprintf(now_at, sizeof now_at, " (at %s)", url);
    net_log(&n->lg, is ? PNB_LOG_INFO : PNB_LOG_WARN, "%s %s: %s -> %s%s", n->role, n->shown,
            conn_state_name(bounced ? NATS_CONN_STATUS_DISCONNECTED : n->last),
            conn_state_name(s), now_at);
    n->last = s;
    n->stats.connected = is;
    if (!n->cbs.on_link) return;
    if (bounced || (was && !is)) n->cbs.on_link(n->cbs.user, 0);
    if (is) n->cbs.on_link(n->cbs.user, 1);
}

/* ---- publisher ----------------------------------------------------------- */

/* subject = PREFIX.TOKEN(name).leaf */
static void subject_of(const net_nats *n, const char *name, const char *leaf, char *out,
                       size_t cap)
{
    char tok[PNB_NATS_TOKEN_MAX];
    pnb_nats_token(name, tok, sizeof tok);
    snprintf(out, cap, "%s.%s.%s", n->url.prefix, tok, leaf);
}

/* The adapter's write hook re-arms the socket's poll handle on every call
 * (uv_poll_start: an epoll_ctl at once and another at the next poll), and
 * a publish makes two calls, "want to write" and, once publish() has
 * written, "done".  While publish() runs on the loop thread the calls are
 * only noted here, and the one that matters is passed on after: the poll
 * handle is touched only when it must change, which for a frame the
 * socket took whole is never.  Calls from the library's own threads (its
 * pings, its reconnects) always go through. */
typedef struct write_intent {
    void *ud;                   /* the adapter's state for the connection */
    int asked;                  /* a change was asked for during publish() */
    bool add;                   /* the last one */
} write_intent;

static _Thread_local write_intent *publishing;

static natsStatus write_hook(void *ud, bool add)
{
    write_intent *w = publishing;
    if (!w) return natsLibuv_Write(ud, add);
    w->ud = ud;
    w->asked = 1;
    w->add = add;
    return NATS_OK;
}

/* Publishes len bytes on subject unless the connection is away or behind,
 * then hands what is buffered to the socket at once (it does not block:
 * what the socket cannot take is left for the library's write event). */
static int publish(net_nats *n, const char *subject, const void *data, size_t len)
{
    if (!n->nc || natsConnection_Status(n->nc) != NATS_CONN_STATUS_CONNECTED ||
        natsConnection_Buffered(n->nc) > PENDING_MAX || len > FRAME_MAX) {
        n->stats.dropped++;
        return -1;
    }
    write_intent w = {0};
    publishing = &w;
    natsStatus s = natsConnection_Publish(n->nc, subject, data, (int)len);
    if (s == NATS_OK) natsConnection_ProcessWriteEvent(n->nc);
    publishing = NULL;
    /* A connection that failed meanwhile is the library's to re-arm when
     * it reconnects; otherwise the poll handle wants writes only while
     * bytes are left (the adapter keeps its armed events in its state). */
    if (w.asked && natsConnection_Status(n->nc) == NATS_CONN_STATUS_CONNECTED) {
        const natsLibuvEvents *nle = w.ud;
        if (((nle->events & UV_WRITABLE) != 0) != w.add) natsLibuv_Write(w.ud, w.add);
    }
    if (s != NATS_OK) {
        n->stats.dropped++;
        return -1;
    }
    n->stats.published++;
    return 0;
}

void net_nats_frame(net_nats *n, const pnb_axis_frame *f, const void *bytes, size_t len)
{
    if (n->closing || n->subscribe) return;
    char subject[PNB_NATS_PREFIX_MAX + PNB_NATS_TOKEN_MAX + 16];
    subject_of(n, f->avatar_name, "frames", subject, sizeof subject);
    publish(n, subject, bytes, len);
}

void net_nats_event(net_nats *n, const char *json)
{
    if (n->closing || n->subscribe) return;
    cJSON *ev = cJSON_Parse(json);
    const cJSON *av = cJSON_GetObjectItemCaseSensitive(ev, "avatar");
    char subject[PNB_NATS_PREFIX_MAX + PNB_NATS_TOKEN_MAX + 16];
    subject_of(n, cJSON_IsString(av) ? av->valuestring : "", "events", subject, sizeof subject);
    cJSON_Delete(ev);
    publish(n, subject, json, strlen(json));
}

static void on_status_timer(uv_timer_t *t)
{
    net_nats *n = t->data;
    if (!n->cbs.status) return;
    cJSON *o = n->cbs.status(n->cbs.user);
    char *text = o ? cJSON_PrintUnformatted(o) : NULL;
    cJSON_Delete(o);
    if (!text) return;
    char subject[PNB_NATS_PREFIX_MAX + 16];
    snprintf(subject, sizeof subject, "%s.status", n->url.prefix);
    publish(n, subject, text, strlen(text));
    free(text);
}

/* ---- subscriber ---------------------------------------------------------- */

/* The adapter reads the socket in the poll phase; what it read waits in
 * the synchronous subscription, taken here in the same loop iteration, so
 * no message crosses a thread. */
static void on_drain(uv_check_t *h)
{
    net_nats *n = h->data;
    int msgs = 0;
    natsMsg *m = NULL;
    while (!n->closing && natsSubscription_GetPending(n->sub, &msgs, NULL) == NATS_OK &&
           msgs > 0 && natsSubscription_NextMsg(&m, n->sub, 0) == NATS_OK) {
        n->stats.received++;
        if (n->cbs.on_bytes)
            n->cbs.on_bytes(n->cbs.user, natsMsg_GetData(m), (size_t)natsMsg_GetDataLength(m));
        if (n->nused == USED_MAX) release_msgs(n);
        n->used[n->nused++] = m;
        m = NULL;
    }
    int64_t lost = 0;
    if (natsSubscription_GetDropped(n->sub, &lost) == NATS_OK) n->stats.lost = lost;
}

/* ---- life cycle ---------------------------------------------------------- */

static natsStatus set_options(net_nats *n, const char *creds_file)
{
    char server[PNB_HOST_MAX + 32];
    pnb_nats_url_server(&n->url, server, sizeof server);
    natsStatus s = natsOptions_Create(&n->opts);
    if (s == NATS_OK) s = natsOptions_SetURL(n->opts, server);
    if (s == NATS_OK && n->url.user[0])
        s = natsOptions_SetUserInfo(n->opts, n->url.user, n->url.pass);
    if (s == NATS_OK && n->url.token[0]) s = natsOptions_SetToken(n->opts, n->url.token);
    if (s == NATS_OK && creds_file && *creds_file)
        s = natsOptions_SetUserCredentialsFromFiles(n->opts, creds_file, NULL);
    if (s == NATS_OK && n->url.tls) s = natsOptions_SetSecure(n->opts, true);
    if (s == NATS_OK) s = natsOptions_SetTimeout(n->opts, CONNECT_TIMEOUT_MS);
    if (s == NATS_OK) s = natsOptions_SetMaxReconnect(n->opts, -1);
    if (s == NATS_OK) s = natsOptions_SetReconnectWait(n->opts, RECONNECT_WAIT_MS);
    if (s == NATS_OK) s = natsOptions_SetPingInterval(n->opts, PING_MS);
    if (s == NATS_OK) s = natsOptions_SetMaxPingsOut(n->opts, 3);
    /* While reconnecting the library would keep what is published; frames
     * are dropped before they get there, and this bounds what slips by. */
    if (s == NATS_OK) s = natsOptions_SetReconnectBufSize(n->opts, PENDING_MAX);
    if (s == NATS_OK) s = natsOptions_SetNoEcho(n->opts, true);
    /* A publish writes at once (publish() hands the buffer to the socket)
     * and the library starts no flusher thread: without this, each publish
     * signals that thread, which wakes, waits a millisecond for more and
     * takes the connection's lock, which the loop then waits for (seven
     * futex calls a frame over the threads, measured with strace -f). */
    if (s == NATS_OK) s = natsOptions_SetSendAsap(n->opts, true);
    if (s == NATS_OK)
        s = natsOptions_SetEventLoop(n->opts, n->loop, natsLibuv_Attach, natsLibuv_Read,
                                     write_hook, natsLibuv_Detach);
    return s;
}

/* Whether host:port takes a TCP connection within ms milliseconds, with
 * the reason in why when it does not.  For the check at start only: it
 * blocks (the name lookup too), before loop runs. */
static int reachable_now(uv_loop_t *loop, const pnb_nats_url *u, int ms, char *why, size_t cap)
{
    char port[16];
    snprintf(port, sizeof port, "%d", u->port);
    struct addrinfo hints = {0};
    hints.ai_family = AF_UNSPEC;
    hints.ai_socktype = SOCK_STREAM;
    uv_getaddrinfo_t req; /* no callback: the lookup is made here */
    int rc = uv_getaddrinfo(loop, &req, NULL, u->host, port, &hints);
    if (rc != 0) {
        snprintf(why, cap, "%s", uv_strerror(rc));
        return 0;
    }
    int ok = 0, e = ETIMEDOUT;
    for (const struct addrinfo *ai = req.addrinfo; ai && !ok; ai = ai->ai_next) {
        int fd = socket(ai->ai_family, ai->ai_socktype | SOCK_NONBLOCK | SOCK_CLOEXEC,
                        ai->ai_protocol);
        if (fd < 0) continue;
        if (connect(fd, ai->ai_addr, ai->ai_addrlen) == 0) {
            ok = 1;
        } else if (errno == EINPROGRESS) {
            struct pollfd pf = {fd, POLLOUT, 0};
            int r = poll(&pf, 1, ms);
            socklen_t len = sizeof e;
            if (r == 1 && getsockopt(fd, SOL_SOCKET, SO_ERROR, &e, &len) == 0 && e == 0) ok = 1;
            else if (r == 0) e = ETIMEDOUT;
        } else {
            e = errno;
        }
        close(fd);
    }
    uv_freeaddrinfo(req.addrinfo);
    /* In libuv's words, as the tries on the loop report it. */
    if (!ok) snprintf(why, cap, "%s", uv_strerror(uv_translate_sys_error(e)));
    return ok;
}

/* The library's connect and the subscription.  It blocks for the NATS
 * handshake (and TLS's), so it runs before the loop or once the server has
 * just taken a TCP connection.  Returns 0, or -1 with err and nothing of
 * the connection left. */
static int lib_connect(net_nats *n, pnb_err *err)
{
    natsStatus s = natsConnection_Connect(&n->nc, n->opts);
    if (s != NATS_OK) {
        n->nc = NULL;
        return pnb_err_set(err, "cannot connect to NATS at %s: %s", n->shown, last_error(s));
    }
    if (!n->subscribe) return 0;
    char subject[PNB_NATS_PREFIX_MAX + 16];
    snprintf(subject, sizeof subject, "%s.*.frames", n->url.prefix);
    s = natsConnection_SubscribeSync(&n->sub, n->nc, subject);
    if (s == NATS_OK) s = natsSubscription_SetPendingLimits(n->sub, SUB_MSGS_MAX, SUB_BYTES_MAX);
    if (s == NATS_OK) return 0;
    pnb_err_set(err, "%s: cannot subscribe to %s: %s", n->shown, subject, last_error(s));
    if (n->sub) natsSubscription_Destroy(n->sub);
    natsConnection_Close(n->nc);
    natsConnection_Destroy(n->nc);
    n->sub = NULL;
    n->nc = NULL;
    return -1;
}

/* The connection is up: its timers, the drain, the log line, the link. */
static void went_up(net_nats *n)
{
    if (n->subscribe) uv_check_start(&n->drain, on_drain);
    n->last = NATS_CONN_STATUS_CONNECTED;
    n->stats.connected = 1;
    n->why[0] = '\0';
    uv_timer_start(&n->link, on_link_timer, LINK_MS, LINK_MS);
    if (!n->subscribe) uv_timer_start(&n->status, on_status_timer, STATUS_MS, STATUS_MS);
    net_log(&n->lg, PNB_LOG_INFO, "%s %s: connected", n->role, n->shown);
    if (n->cbs.on_link) n->cbs.on_link(n->cbs.user, 1);
}

static void maybe_free(net_nats *n)
{
    if (n->open_handles > 0 || n->open_reqs > 0) return;
    net_done d = n->done;
    free(n);
    net_done_run(d);
}

static void on_closed(uv_handle_t *h)
{
    net_nats *n = h->data;
    n->open_handles--;
    maybe_free(n);
}

/* One line each time the reason for not being connected changes. */
static void note_waiting(net_nats *n, const char *why)
{
    if (strcmp(n->why, why) == 0) return;
    snprintf(n->why, sizeof n->why, "%s", why);
    net_log(&n->lg, PNB_LOG_WARN, "%s %s: not connected (%s); trying again", n->role, n->shown,
            why);
}

static void on_retry(uv_timer_t *t);

static void on_probe_closed(uv_handle_t *h)
{
    net_nats *n = h->data;
    n->probe_open = 0;
    n->open_handles--;
    if (n->closing) maybe_free(n);
    else if (!n->nc) uv_timer_start(&n->retry, on_retry, (uint64_t)n->retry_ms, 0);
}

/* The probe's TCP connect ended: the server accepts (the library's connect
 * follows at once), or not (the next try in RETRY_MS), or it was given up
 * (on_retry said why). */
static void on_probe(uv_connect_t *req, int status)
{
    net_nats *n = req->data;
    n->open_reqs--;
    n->probing = 0;
    uv_timer_stop(&n->retry);
    if (!uv_is_closing((uv_handle_t *)&n->probe))
        uv_close((uv_handle_t *)&n->probe, on_probe_closed);
    if (n->closing || status == UV_ECANCELED) return;
    if (status != 0) {
        note_waiting(n, uv_strerror(status));
        return;
    }
    pnb_err err = {0};
    uint64_t t0 = uv_hrtime();
    natsOptions_SetTimeout(n->opts, LATE_CONNECT_MS);
    int rc = lib_connect(n, &err);
    double held_ms = (double)(uv_hrtime() - t0) * 1e-6;
    if (rc == 0) {
        net_log(&n->lg, PNB_LOG_INFO, "%s %s: the connect held the loop %.1f ms", n->role,
                n->shown, held_ms);
        went_up(n);
        return;
    }
    note_waiting(n, err.msg);
    n->retry_ms = n->retry_ms * 2 > RETRY_MAX_MS ? RETRY_MAX_MS : n->retry_ms * 2;
}

static void on_resolved(uv_getaddrinfo_t *req, int status, struct addrinfo *res)
{
    net_nats *n = req->data;
    n->open_reqs--;
    if (n->closing || status < 0 || !res) {
        if (res) uv_freeaddrinfo(res);
        if (n->closing) {
            maybe_free(n);
            return;
        }
        note_waiting(n, status < 0 ? uv_strerror(status) : "no address");
        uv_timer_start(&n->retry, on_retry, (uint64_t)n->retry_ms, 0);
        return;
    }
    uv_tcp_init(n->loop, &n->probe);
    n->probe.data = n;
    n->probe_open = 1;
    n->open_handles++;
    n->probe_req.data = n;
    int rc = uv_tcp_connect(&n->probe_req, &n->probe, res->ai_addr, on_probe);
    uv_freeaddrinfo(res);
    if (rc != 0) {
        note_waiting(n, uv_strerror(rc));
        uv_close((uv_handle_t *)&n->probe, on_probe_closed);
        return;
    }
    n->open_reqs++;
    n->probing = 1;
    /* A host that drops the SYN would hold the connect for minutes. */
    uv_timer_start(&n->retry, on_retry, PROBE_MS, 0);
}

/* The retry timer: the next try, or the end of a try that took too long. */
static void on_retry(uv_timer_t *t)
{
    net_nats *n = t->data;
    if (n->closing || n->nc) return;
    if (n->probing) {
        note_waiting(n, uv_strerror(UV_ETIMEDOUT));
        uv_close((uv_handle_t *)&n->probe, on_probe_closed); /* on_probe gets ECANCELED */
        return;
    }
    char port[16];
    snprintf(port, sizeof port, "%d", n->url.port);
    struct addrinfo hints = {0};
    hints.ai_family = AF_UNSPEC;
    hints.ai_socktype = SOCK_STREAM;
    n->gai.data = n;
    int rc = uv_getaddrinfo(n->loop, &n->gai, on_resolved, n->url.host, port, &hints);
    if (rc != 0) {
        note_waiting(n, uv_strerror(rc));
        uv_timer_start(&n->retry, on_retry, (uint64_t)n->retry_ms, 0);
        return;
    }
    n->open_reqs++;
}

int net_nats_start(net_nats **out, uv_loop_t *loop, const char *url, const char *creds_file,
                   int subscribe, const char *role, const net_nats_cbs *cbs, net_logger lg,
                   pnb_err *err)
{
    *out = NULL;
    net_nats *n = calloc(1, sizeof *n);
    if (!n) return pnb_err_set(err, "out of memory");
    if (pnb_nats_url_parse(role, url, &n->url, err) != 0) goto fail_free;
    if (creds_file && *creds_file && access(creds_file, R_OK) != 0) {
        pnb_err_set(err, "%s: cannot read the NATS credentials file '%.200s'", role, creds_file);
        goto fail_free;
    }
    pnb_nats_url_display(&n->url, n->shown, sizeof n->shown);
    snprintf(n->role, sizeof n->role, "%s", role);
    n->loop = loop;
    n->subscribe = subscribe;
    n->cbs = *cbs;
    n->lg = lg;

    natsLibuv_Init();
    natsLibuv_SetThreadLocalLoop(loop);
    natsStatus s = set_options(n, creds_file);
    if (s == NATS_OK) s = natsStatistics_Create(&n->nstats);
    if (s != NATS_OK) {
        pnb_err_set(err, "%s %s: %s", role, n->shown, last_error(s));
        goto fail;
    }
    /* A server that answers is connected to now, and anything wrong with
     * the connection (a password, a certificate) stops the start with one
     * line.  One that does not answer is waited for: the bridge serves its
     * clients meanwhile and drops the frames for NATS, counted. */
    char why[160];
    int up = reachable_now(loop, &n->url, START_PROBE_MS, why, sizeof why);
    if (up && lib_connect(n, err) != 0) {
        pnb_err_prefix(err, "%s", role);
        goto fail;
    }
    uv_timer_init(loop, &n->link);
    uv_timer_init(loop, &n->status);
    uv_timer_init(loop, &n->retry);
    n->link.data = n->status.data = n->retry.data = n;
    n->open_handles += 3;
    if (subscribe) {
        uv_check_init(loop, &n->drain);
        n->drain.data = n;
        n->open_handles++;
    }
    if (up) {
        went_up(n);
    } else {
        note_waiting(n, why);
        n->retry_ms = RETRY_MS;
        uv_timer_start(&n->retry, on_retry, RETRY_MS, 0);
    }
    *out = n;
    return 0;

fail:
    natsStatistics_Destroy(n->nstats);
    natsOptions_Destroy(n->opts);
fail_free:
    free(n);
    return -1;
}

const net_nats_stats *net_nats_get_stats(const net_nats *n) { return &n->stats; }
const char *net_nats_address(const net_nats *n) { return n->shown; }

void net_nats_status_json(const net_nats *n, cJSON *o, const char *key)
{
    cJSON *j = cJSON_AddObjectToObject(o, key);
    cJSON_AddStringToObject(j, "address", n->shown);
    cJSON_AddBoolToObject(j, "connected", n->stats.connected);
    if (n->subscribe) {
        cJSON_AddNumberToObject(j, "received", (double)n->stats.received);
        cJSON_AddNumberToObject(j, "lost", (double)n->stats.lost);
    } else {
        cJSON_AddNumberToObject(j, "published", (double)n->stats.published);
        cJSON_AddNumberToObject(j, "dropped", (double)n->stats.dropped);
    }
    cJSON_AddNumberToObject(j, "reconnects", (double)n->stats.reconnects);
}

/* Appends one metric (its HELP, TYPE and value lines) to out at *len. */
static void metric(char *out, size_t cap, size_t *len, const char *role, const char *name,
                   const char *type, const char *help, long long value)
{
    if (*len + 1 >= cap) return;
    int k = snprintf(out + *len, cap - *len,
                     "# HELP pnb_nats_%s_%s %s\n# TYPE pnb_nats_%s_%s %s\npnb_nats_%s_%s %lld\n",
                     role, name, help, role, name, type, role, name, value);
    if (k > 0) *len += (size_t)k;
    if (*len >= cap) *len = cap - 1;
}

size_t net_nats_metrics(const net_nats *n, char *out, size_t cap)
{
    size_t len = 0;
    if (cap) out[0] = '\0';
    const char *r = n->role;
    if (n->subscribe) {
        metric(out, cap, &len, r, "received_total", "counter", "Frames taken from NATS.",
               (long long)n->stats.received);
        metric(out, cap, &len, r, "lost_total", "counter",
               "Messages the NATS client dropped for a slow reader.", (long long)n->stats.lost);
    } else {
        metric(out, cap, &len, r, "published_total", "counter", "Messages published to NATS.",
               (long long)n->stats.published);
        metric(out, cap, &len, r, "dropped_total", "counter",
               "Messages (frames, events, status) not published: NATS away or behind.",
               (long long)n->stats.dropped);
    }
    metric(out, cap, &len, r, "connected", "gauge", "1 while connected to NATS.",
           n->stats.connected);
    metric(out, cap, &len, r, "reconnects_total", "counter", "NATS connections after the first.",
           (long long)n->stats.reconnects);
    return len;
}

void net_nats_close(net_nats *n, void (*done)(void *arg), void *arg)
{
    if (!n) {
        net_done_run((net_done){done, arg});
        return;
    }
    if (!net_close_begin(&n->closing, &n->done, done, arg)) return;
    /* The connection's own handles (the adapter's) close on the loop after
     * this; nothing of n is reached by the library once it is closed. */
    release_msgs(n);
    if (n->sub) natsSubscription_Destroy(n->sub);
    if (n->nc) {
        natsConnection_Close(n->nc);
        natsConnection_Destroy(n->nc);
    }
    natsStatistics_Destroy(n->nstats);
    natsOptions_Destroy(n->opts);
    n->sub = NULL;
    n->nc = NULL;
    /* A try in flight ends in its callback, which sees closing. */
    if (n->open_reqs > 0 && !n->probing) uv_cancel((uv_req_t *)&n->gai);
    if (n->probe_open && !uv_is_closing((uv_handle_t *)&n->probe))
        uv_close((uv_handle_t *)&n->probe, on_probe_closed);
    uv_close((uv_handle_t *)&n->link, on_closed);
    uv_close((uv_handle_t *)&n->status, on_closed);
    uv_close((uv_handle_t *)&n->retry, on_closed);
    if (n->subscribe) uv_close((uv_handle_t *)&n->drain, on_closed);
}
