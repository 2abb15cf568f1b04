/* The engine of `pnbridge play` (see player.h): the avatars' wire layout,
 * the schedule, the raw replay and the TCP server on one libuv loop.
 *
 * Timing: tick k (one frame per avatar) leaves at t0 + k * period on the
 * monotonic clock, with period = 1 / (rate * speed).  The ticker wakes at
 * that absolute deadline, every due tick is sent and it is re-armed for the
 * next one, so wakeup jitter never accumulates into drift.  If the process
 * falls more than LAG_SKIP_NS behind (it was stopped, the machine froze),
 * it skips to the newest due tick rather than bursting stale frames.
 *
 * FrameIndex (current binary header) counts the ticks emitted since the
 * start, +1 per frame of an avatar.
 */
#include "net/player.h"

#include <signal.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <uv.h>

#include "net/rawcap.h"
#include "net/tcpserver.h"
#include "net/ticker.h"
#include "src/axis/axis.h"
#include "src/bvh/bvh.h"
#include "src/bvh/skeleton.h"

#define LAG_SKIP_NS 250000000ull     /* behind by more: skip to the newest tick */
#define FLUSH_MS 2000u               /* end of take: time to drain client queues */

/* One avatar: a BVH file and how its frames map onto the wire. */
typedef struct avatar {
    const char *path;
    pnb_motion m;
    int nout;                 /* values per frame before the reference ones */
    int nvalues;              /* on the wire: nout (+ 6 with reference) */
    int with_disp, with_ref;
    int *src;                 /* (nout) file channel of each wire value, or -1 */
    float *konst;             /* (nout) the value where src is -1 (an OFFSET) */
    float ref[6];             /* reference values, with_ref only */
    float *scratch;           /* (nvalues) one wire frame */
    uint32_t index;
    char name[PNB_AXIS_NAME_MAX];
} avatar;

typedef struct player {
    uv_loop_t loop;
    net_tcpserver *srv;
    net_ticker ticker;
    uv_signal_t sig_int, sig_term;
    int verbose, looping, stopping;
    int failed;               /* a failure while serving, already printed */
    double speed;
    /* BVH mode */
    avatar av[NET_PLAY_MAX_AVATARS];
    int nav;
    int length;               /* ticks in one pass: the longest file's frames */
    pnb_axis_encoder enc;
    uint8_t *buf;             /* one tick's encoded frames, (buf_cap) */
    size_t buf_cap;
    uint64_t t0, k;           /* schedule origin (ns) and the next tick */
    int sub;                  /* the next avatar to send within tick k */
    uint32_t tick_index;      /* FrameIndex of tick k */
    long double period_ns;
    uint32_t frame_counter;   /* FrameIndex of the next tick */
    uint64_t ticks_sent, ticks_skipped, passes;
    uint64_t late_sum_ns, late_max_ns;
    /* raw mode */
    const char *raw_path;
    net_rawcap_reader raw;
    uint64_t raw_first_ns, raw_span_ns, raw_gap_ns, raw_records;
    uint64_t raw_base_ns;     /* offset of the current pass from t0 */
    int raw_have;             /* a record is read and waiting for its time */
    uint64_t raw_t;
    const uint8_t *raw_data;
    size_t raw_len;
} player;

static void plog(player *p, const char *fmt, ...) PNB_PRINTF(2, 3);
static void plog(player *p, const char *fmt, ...)
{
    if (!p->verbose) return;
    char line[512];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(line, sizeof line, fmt, ap);
    va_end(ap);
    /* "HH:MM:SS.mmm info play: ..." (UTC), as `pnbridge record` logs. */
    struct timespec ts;
    clock_gettime(CLOCK_REALTIME, &ts);
    struct tm tm;
    gmtime_r(&ts.tv_sec, &tm);
    char stamp[32];
    size_t n = strftime(stamp, sizeof stamp, "%H:%M:%S", &tm);
    snprintf(stamp + n, sizeof stamp - n, ".%03d", (int)(ts.tv_nsec / 1000000));
    fprintf(stderr, "%s info play: %s\n", stamp, line);
}

static void server_log(void *user, const char *line)
{
    plog(user, "%s", line);
}

/* ---- avatars: loading and the wire layout ----------------------------- */

/* Builds a's wire mapping under mode; fills err when the result is not a
 * layout the stream carries. */
static int avatar_layout(avatar *a, net_play_disp mode, int with_ref, pnb_err *err)
{
    const pnb_skeleton *s = &a->m.skel;
    pnb_skeleton out;
    if (pnb_skeleton_copy(&out, s, err) != 0) return -1;
    int n = 0, cap = s->njoints * 6;
    a->src = malloc((size_t)cap * sizeof *a->src);
    a->konst = calloc((size_t)cap, sizeof *a->konst);
    if (!a->src || !a->konst) {
        pnb_skeleton_free(&out);
        return pnb_err_set(err, "out of memory");
    }
    for (int i = 0; i < s->njoints; i++) {
        const pnb_joint *j = &s->joints[i];
        pnb_joint *o = &out.joints[i];
        int np = 0;
        for (int c = 0; c < j->nch; c++) np += j->ch[c] <= PNB_CH_ZPOS;
        o->nch = 0;
        if (mode == NET_PLAY_DISP_ON && np == 0) {
            /* A bone without position channels sits at its OFFSET. */
            for (int axis = 0; axis < 3; axis++) {
                o->ch[o->nch++] = (uint8_t)(PNB_CH_XPOS + axis);
                a->src[n] = -1;
                a->konst[n++] = (float)j->offset[axis];
            }
        }
        for (int c = 0; c < j->nch; c++) {
            int is_pos = j->ch[c] <= PNB_CH_ZPOS;
            if (mode == NET_PLAY_DISP_OFF && is_pos && i != 0) continue;
            o->ch[o->nch++] = j->ch[c];
            a->src[n++] = j->ch_start + c;
        }
    }
    pnb_skeleton_layout(&out);
    int wv = pnb_skeleton_wire_values(&out, 0);
    pnb_skeleton_free(&out);
    if (wv == 0 || wv != n)
        return pnb_err_set(err, "%s: its channels do not give an Axis wire layout", a->path);
    a->nout = n;
    a->with_disp = n == pnb_axis_layout_count(1, 0);
    a->with_ref = with_ref;
    a->nvalues = n + (with_ref ? 6 : 0);
    a->scratch = malloc((size_t)a->nvalues * sizeof *a->scratch);
    if (!a->scratch) return pnb_err_set(err, "out of memory");
    if (with_ref) {
        /* The root's six values come first in both layouts. */
        for (int v = 0; v < 6; v++) {
            int sidx = a->src[v];
            a->ref[v] = sidx < 0 ? a->konst[v] : a->m.values[sidx];
        }
    }
    return 0;
}

static int avatar_load(avatar *a, const char *path, pnb_err *err)
{
    a->path = path;
    pnb_bvh_opts bo = {.lenient = 0, .warning = {0}};
    if (pnb_bvh_read(path, &a->m, &bo, err) != 0) return -1;
    if (pnb_skeleton_wire_values(&a->m.skel, 0) == 0)
        return pnb_err_set(err,
                           "%s: not a Perception Neuron wire layout (%d joints, %d channels "
                           "per frame; the stream carries 59 bones with 180 or 354 values)",
                           path, a->m.skel.njoints, a->m.skel.nchannels);
    if (a->m.nframes <= 0) return pnb_err_set(err, "%s: has no frames", path);
    return 0;
}

static void avatar_free(avatar *a)
{
    pnb_motion_free(&a->m);
    free(a->src);
    free(a->konst);
    free(a->scratch);
    memset(a, 0, sizeof *a);
}

/* The wire frame of file frame f: values in a->scratch (valid until the
 * next call), the avatar's name, index and layout flags in *fr. */
static void avatar_frame(avatar *a, int f, pnb_axis_frame *fr)
{
    const float *in = a->m.values + (size_t)f * (size_t)a->m.skel.nchannels;
    float *out = a->scratch;
    if (a->with_ref) {
        memcpy(out, a->ref, sizeof a->ref);
        out += 6;
    }
    for (int v = 0; v < a->nout; v++) out[v] = a->src[v] < 0 ? a->konst[v] : in[a->src[v]];
    memset(fr, 0, sizeof *fr);
    fr->avatar_index = a->index;
    memcpy(fr->avatar_name, a->name, sizeof fr->avatar_name);
    fr->with_disp = a->with_disp;
    fr->with_reference = a->with_ref;
    fr->nvalues = a->nvalues;
    fr->values = a->scratch;
}

/* ---- the schedule ----------------------------------------------------- */

static uint64_t tick_deadline(const player *p, uint64_t k)
{
    return p->t0 + (uint64_t)(p->period_ns * (long double)k + 0.5L);
}

/* Avatar sub of tick k leaves sub / nav of a period after the tick: with
 * --multi the frames of one tick are spread over the period instead of
 * leaving back to back, so a client that reads one frame per recv gets
 * them one at a time even on loopback, where segments written together
 * are read together. */
static uint64_t frame_deadline(const player *p, uint64_t k, int sub)
{
    long double at = (long double)k + (long double)sub / (long double)p->nav;
    return p->t0 + (uint64_t)(p->period_ns * at + 0.5L);
}

static void on_server_closed(void *arg)
{
    player *p = arg;
    p->srv = NULL;
    net_ticker_close(&p->ticker, NULL);
    uv_close((uv_handle_t *)&p->sig_int, NULL);
    uv_close((uv_handle_t *)&p->sig_term, NULL);
}

/* Stops the stream; flush_ms > 0 lets clients receive what is queued. */
static void player_stop(player *p, unsigned flush_ms)
{
    if (p->stopping) return;
    p->stopping = 1;
    if (p->ticks_sent)
        plog(p, "%llu %s sent, %llu skipped; lateness behind schedule mean %.1f us, "
                "max %.1f us", (unsigned long long)p->ticks_sent,
             p->raw_path ? "records" : "ticks", (unsigned long long)p->ticks_skipped,
             (double)p->late_sum_ns / 1e3 / (double)p->ticks_sent,
             (double)p->late_max_ns / 1e3);
    net_ticker_stop(&p->ticker);
    net_tcpserver_close(p->srv, flush_ms, on_server_closed, p);
}

/* Encodes avatar i's frame of tick k and broadcasts it as a message of
 * its own, so that it leaves in a write call of its own; a slow client's
 * drops remove whole frames. */
static void send_frame(player *p, uint64_t k, int i)
{
    if (net_tcpserver_nclients(p->srv) == 0) return; /* nobody to encode for */
    uint64_t pos = p->looping ? k % (uint64_t)p->length : k;
    avatar *a = &p->av[i];
    int f = pos < (uint64_t)a->m.nframes ? (int)pos : a->m.nframes - 1;
    pnb_axis_frame fr;
    avatar_frame(a, f, &fr);
    p->enc.frame_index = p->tick_index;
    long n = pnb_axis_encode(&p->enc, &fr, p->buf, p->buf_cap);
    if (n < 0) { /* cannot happen: buf_cap is the sum of the bounds */
        plog(p, "frame %llu of avatar %s did not encode", (unsigned long long)k, a->name);
        return;
    }
    if (net_tcpserver_broadcast(p->srv, p->buf, (size_t)n) != 0)
        plog(p, "out of memory: frame %llu of avatar %s dropped", (unsigned long long)k, a->name);
}

static void on_tick(net_ticker *t)
{
    player *p = t->data;
    if (p->stopping) return;
    uint64_t now = uv_hrtime();
    uint64_t d = tick_deadline(p, p->k);
    if (now > d + LAG_SKIP_NS) {
        /* Far behind: jump to the newest due tick. */
        uint64_t newest = (uint64_t)((long double)(now - p->t0) / p->period_ns);
        uint64_t end = p->looping ? newest : newest < (uint64_t)p->length - 1
                                                 ? newest : (uint64_t)p->length - 1;
        if (end > p->k) {
            plog(p, "late by %.1f ms: skipping %llu ticks", (double)(now - d) / 1e6,
                 (unsigned long long)(end - p->k));
            p->ticks_skipped += end - p->k;
            p->k = end;
            p->sub = 0;
        }
    }
    while ((d = frame_deadline(p, p->k, p->sub)) <= now) {
        if (p->sub == 0) {
            uint64_t late = now - d;
            p->late_sum_ns += late;
            if (late > p->late_max_ns) p->late_max_ns = late;
            if (p->looping && p->k > 0 && p->k % (uint64_t)p->length == 0) {
                p->passes++;
                plog(p, "looping: pass %llu", (unsigned long long)p->passes + 1);
            }
            p->tick_index = p->frame_counter++;
        }
        send_frame(p, p->k, p->sub);
        if (++p->sub < p->nav) continue;
        p->sub = 0;
        p->k++;
        p->ticks_sent++;
        if (!p->looping && p->k >= (uint64_t)p->length) {
            plog(p, "end of take");
            player_stop(p, FLUSH_MS);
            return;
        }
    }
    int rc = net_ticker_arm(t, d);
    if (rc < 0) {
        fprintf(stderr, "pnbridge play: timer failed: %s\n", uv_strerror(rc));
        p->failed = 1;
        player_stop(p, 0);
    }
}

/* ---- raw replay ------------------------------------------------------- */

/* Reads the next record into p->raw_*; at the end of the file with --loop
 * goes round again.  Returns 1 when a record waits, 0 at the end, -1 on a
 * read error (printed). */
static int raw_advance(player *p)
{
    pnb_err err = {0};
    uint64_t t;
    int rc = net_rawcap_reader_next(&p->raw, &t, &p->raw_data, &p->raw_len, &err);
    if (rc == 0 && p->looping) {
        /* The next pass starts one mean record gap after this one ended. */
        p->raw_base_ns += p->raw_span_ns + p->raw_gap_ns;
        p->passes++;
        plog(p, "looping: pass %llu", (unsigned long long)p->passes + 1);
        if (net_rawcap_reader_rewind(&p->raw, &err) == 0)
            rc = net_rawcap_reader_next(&p->raw, &t, &p->raw_data, &p->raw_len, &err);
        else rc = -1;
    }
    if (rc < 0) {
        fprintf(stderr, "pnbridge play: %s\n", err.msg);
        return -1;
    }
    p->raw_have = rc;
    if (rc) p->raw_t = p->raw_base_ns + (uint64_t)((long double)(t - p->raw_first_ns) /
                                                   (long double)p->speed + 0.5L);
    return rc;
}

static void on_raw_tick(net_ticker *t)
{
    player *p = t->data;
    if (p->stopping) return;
    uint64_t now = uv_hrtime();
    while (p->raw_have && p->t0 + p->raw_t <= now) {
        uint64_t late = now - (p->t0 + p->raw_t);
        p->late_sum_ns += late;
        if (late > p->late_max_ns) p->late_max_ns = late;
        if (net_tcpserver_broadcast(p->srv, p->raw_data, p->raw_len) != 0)
            plog(p, "out of memory: record dropped");
        p->ticks_sent++;
        int rc = raw_advance(p);
        if (rc < 0) {
            p->failed = 1;
            player_stop(p, 0);
            return;
        }
    }
    if (!p->raw_have) {
        plog(p, "end of capture");
        player_stop(p, FLUSH_MS);
        return;
    }
    int rc = net_ticker_arm(t, p->t0 + p->raw_t);
    if (rc < 0) {
        fprintf(stderr, "pnbridge play: timer failed: %s\n", uv_strerror(rc));
        p->failed = 1;
        player_stop(p, 0);
    }
}

/* Checks the whole capture once (so damage is reported before serving) and
 * leaves the reader at its first record. */
static int raw_open(player *p, pnb_err *err)
{
    if (net_rawcap_reader_open(&p->raw, p->raw_path, err) != 0) return -1;
    uint64_t t, first = 0, last = 0, n = 0;
    const uint8_t *data;
    size_t len;
    int rc;
    while ((rc = net_rawcap_reader_next(&p->raw, &t, &data, &len, err)) == 1) {
        if (n == 0) first = t;
        last = t;
        n++;
    }
    if (rc < 0) return -1;
    if (n == 0) return pnb_err_set(err, "%s: the capture has no records", p->raw_path);
    if (p->raw.truncated)
        fprintf(stderr, "pnbridge play: warning: %s: the last record is cut off; "
                        "it is ignored\n", p->raw_path);
    p->raw_first_ns = first;
    p->raw_records = n;
    p->raw_span_ns = (uint64_t)((long double)(last - first) / (long double)p->speed);
    p->raw_gap_ns = n > 1 ? p->raw_span_ns / (n - 1) : 8333333u;
    if (net_rawcap_reader_rewind(&p->raw, err) != 0) return -1;
    return 0;
}

/* ---- signals, setup and the run ------------------------------------------ */

static void on_signal(uv_signal_t *h, int signum)
{
    player *p = h->data;
    plog(p, "%s: stopping", signum == SIGINT ? "SIGINT" : "SIGTERM");
    player_stop(p, 0);
}

static int setup_bvh(player *p, const net_play_opts *o, pnb_err *err)
{
    for (int i = 0; i < o->nfiles; i++) {
        avatar *a = &p->av[i];
        p->nav = i + 1;
        if (avatar_load(a, o->files[i], err) != 0) return -1;
        if (o->rate <= 0 && !(a->m.rate > 0))
            return pnb_err_set(err, "%s: Frame Time is %g, so there is no rate to play at "
                                    "(give --rate FPS)", a->path, a->m.frame_time);
        if (i > 0 && o->rate <= 0 && (a->m.rate - p->av[0].m.rate > 1e-6 * a->m.rate ||
                                      p->av[0].m.rate - a->m.rate > 1e-6 * a->m.rate))
            return pnb_err_set(err, "%s is at %g fps but %s at %g fps: --multi files must "
                                    "have the same rate", a->path, a->m.rate,
                               p->av[0].path, p->av[0].m.rate);
        if (avatar_layout(a, o->disp, o->with_ref, err) != 0) return -1;
        a->index = (uint32_t)(o->index + i);
        if (i < o->nnames) snprintf(a->name, sizeof a->name, "%s", o->names[i]);
        else snprintf(a->name, sizeof a->name, "Avatar%02u", (unsigned)a->index);
        for (int j = 0; j < i; j++)
            if (strcmp(a->name, p->av[j].name) == 0)
                return pnb_err_set(err, "two avatars are named %s: name them with --avatar",
                                   a->name);
        if (a->m.nframes > p->length) p->length = a->m.nframes;
        p->buf_cap += pnb_axis_encode_bound(&p->enc, a->nvalues);
    }
    if (o->has_decimals) {
        p->enc.decimals = o->decimals;
    } else {
        /* The file's own precision: the fewest decimals at which every
         * value it sends reads back as read (a take written at 6 decimals
         * goes out at 6), so nothing is rounded on the way. */
        int dec = 0;
        for (int i = 0; i < p->nav; i++) {
            const avatar *a = &p->av[i];
            size_t nv = (size_t)a->m.nframes * (size_t)a->m.skel.nchannels;
            dec = pnb_axis_decimals_needed(a->m.values, nv, dec);
            dec = pnb_axis_decimals_needed(a->konst, (size_t)a->nout, dec);
            if (a->with_ref) dec = pnb_axis_decimals_needed(a->ref, 6, dec);
        }
        p->enc.decimals = dec;
    }
    p->buf = malloc(p->buf_cap);
    if (!p->buf) return pnb_err_set(err, "out of memory");
    /* Every avatar's first frame must encode, so that nothing can fail
     * silently once the stream runs (the encoder keeps its own rules). */
    pnb_axis_encoder trial = p->enc;
    for (int i = 0; i < p->nav; i++) {
        avatar *a = &p->av[i];
        pnb_axis_frame fr;
        avatar_frame(a, 0, &fr);
        if (pnb_axis_encode(&trial, &fr, p->buf, p->buf_cap) < 0)
            return pnb_err_set(err, "%s: avatar %s cannot be encoded as %s", a->path, a->name,
                               pnb_axis_format_name(p->enc.format));
    }
    double rate = o->rate > 0 ? o->rate : p->av[0].m.rate;
    p->period_ns = 1e9L / ((long double)rate * (long double)o->speed);
    return 0;
}

static void startup_line(player *p, const net_play_opts *o)
{
    char files[1024] = "", values[128] = "", extra[160] = "";
    size_t nf = 0, nv = 0, ne = 0;
    if (p->raw_path) {
        if (o->speed != 1) snprintf(extra, sizeof extra, ", speed %g", o->speed);
        fprintf(stderr, "play: serving %s (%llu records, %.3f s, raw capture%s%s) on %s\n",
                p->raw_path, (unsigned long long)p->raw_records,
                (double)p->raw_span_ns / 1e9, extra, o->looping ? ", loop" : "",
                net_tcpserver_address(p->srv));
        return;
    }
    for (int i = 0; i < p->nav; i++) {
        nf += (size_t)snprintf(files + nf, sizeof files - nf, "%s%s", i ? " + " : "",
                               p->av[i].path);
        if (nf >= sizeof files) nf = sizeof files - 1;
        nv += (size_t)snprintf(values + nv, sizeof values - nv, "%s%d", i ? "+" : "",
                               p->av[i].nvalues);
        if (nv >= sizeof values) nv = sizeof values - 1;
    }
    if (p->nav > 1)
        ne += (size_t)snprintf(extra + ne, sizeof extra - ne, ", %d avatars", p->nav);
    if (o->speed != 1 && ne < sizeof extra)
        ne += (size_t)snprintf(extra + ne, sizeof extra - ne, ", speed %g", o->speed);
    if (o->looping && ne < sizeof extra) snprintf(extra + ne, sizeof extra - ne, ", loop");
    double rate = o->rate > 0 ? o->rate : p->av[0].m.rate;
    fprintf(stderr, "play: serving %s (%d frames, %g fps, %s, %s values%s) on %s\n", files,
            p->length, rate, pnb_axis_format_name(o->format), values, extra,
            net_tcpserver_address(p->srv));
}

static void player_free(player *p)
{
    for (int i = 0; i < p->nav; i++) avatar_free(&p->av[i]);
    net_rawcap_reader_close(&p->raw);
    free(p->buf);
    free(p);
}

static net_ticker_kind ticker_kind(net_play_timer t)
{
    switch (t) {
    case NET_PLAY_TIMER_TIMERFD: return NET_TICKER_TIMERFD;
    case NET_PLAY_TIMER_UV: return NET_TICKER_UVTIMER;
    case NET_PLAY_TIMER_AUTO: break;
    }
    return NET_TICKER_AUTO;
}

int net_play(const net_play_opts *o, pnb_err *err)
{
    player *p = calloc(1, sizeof *p);
    if (!p) return pnb_err_set(err, "out of memory");
    p->verbose = o->verbose;
    p->looping = o->looping;
    p->speed = o->speed;
    p->raw_path = o->raw;
    pnb_axis_encoder_init(&p->enc, o->format);

    int loop_open = 0;
    int rc = p->raw_path ? raw_open(p, err) : setup_bvh(p, o, err);
    if (rc != 0) goto fail;

    /* A client that vanishes must not kill the stream with SIGPIPE. */
    signal(SIGPIPE, SIG_IGN);
    if (uv_loop_init(&p->loop) != 0) {
        pnb_err_set(err, "cannot start the event loop");
        goto fail;
    }
    loop_open = 1;
    net_tcpserver_opts so = {
        .host = o->host,
        .port = o->port,
        .pending_cap = NET_TCPSERVER_DEFAULT_CAP,
        .overflow = p->raw_path ? NET_OVERFLOW_CLOSE : NET_OVERFLOW_DROP_OLDEST,
        .max_clients = 0,
        .log = o->verbose ? server_log : NULL,
        .log_user = p,
    };
    if (net_tcpserver_start(&p->loop, &so, &p->srv, err) != 0) goto fail;
    p->ticker.data = p;
    if (net_ticker_init(&p->loop, &p->ticker, ticker_kind(o->timer),
                        p->raw_path ? on_raw_tick : on_tick, err) != 0) {
        net_tcpserver_close(p->srv, 0, NULL, NULL);
        p->srv = NULL;
        goto fail;
    }
    uv_signal_init(&p->loop, &p->sig_int);
    uv_signal_init(&p->loop, &p->sig_term);
    p->sig_int.data = p->sig_term.data = p;
    uv_signal_start(&p->sig_int, on_signal, SIGINT);
    uv_signal_start(&p->sig_term, on_signal, SIGTERM);

    startup_line(p, o);
    plog(p, "timer: %s", net_ticker_kind_name(p->ticker.kind));
    if (!p->raw_path && p->enc.format == PNB_AXIS_TEXT)
        plog(p, "text values with %d decimals", p->enc.decimals);
    p->t0 = uv_hrtime();
    if (p->raw_path) {
        if (raw_advance(p) <= 0) {
            p->failed = 1;
            player_stop(p, 0);
        } else {
            net_ticker_arm(&p->ticker, p->t0 + p->raw_t);
        }
    } else {
        net_ticker_arm(&p->ticker, p->t0);
    }
    uv_run(&p->loop, UV_RUN_DEFAULT);
    rc = uv_loop_close(&p->loop);
    int failed = p->failed;
    player_free(p);
    if (failed) return -2;
    if (rc != 0) return pnb_err_set(err, "handles left open at exit: %s", uv_strerror(rc));
    return 0;

fail:
    if (loop_open) {
        /* Let handles that failed half-way finish closing. */
        uv_run(&p->loop, UV_RUN_DEFAULT);
        uv_loop_close(&p->loop);
    }
    player_free(p);
    return -1;
}
