/* The engine of `pnbridge record` (see recclient.h): the upstream
 * connection on a libuv loop, the rate measurement and the gaps, wired to
 * the crash-safe file of src/splice/recorder.h.
 *
 * Life of a recording:
 * 1. Connect to the upstream, retrying with a backoff of 100 ms doubling to
 *    2 s, for as long as it takes.
 * 2. Decode frames (text, binary or old binary, detected per frame), keep
 *    the chosen avatar's, and take the layout (180/186/354/360 values) from
 *    the first one.
 * 3. The file is created at the first frame, and every frame goes to the
 *    recorder's queue as it arrives; its writer thread has it in the file
 *    within about 50 ms (a 25 ms timer notices the writer's errors): a
 *    kill at any moment, the first second included, loses at most the
 *    last ~100 ms.  A disk that falls behind costs frames of the file
 *    (the sidecar lists them as gaps), never the reading of the stream.
 * 4. The wire carries no rate.  Without --rate the header starts with a
 *    provisional 60 fps, replaced by an early estimate from the arrival
 *    times of the first 2, 4, 8, ... frames when that is a standard rate;
 *    once 0.5 s of stream has arrived, the median inter-arrival time, snapped
 *    to the standard rate it matches (else kept to 8 decimals of Frame
 *    Time), is the rate, and the Frame Time is rewritten in place
 *    (pnb_recorder_set_rate).  --duration counts frames at that final rate.
 * 5. A lost connection is retried; the recording goes on in the same file
 *    and the sidecar OUT.json lists each gap.  The binary FrameIndex is
 *    followed per connection: skipped and repeated indices are counted, and
 *    an index that goes back is a restart of the upstream, listed there too.
 * 6. SIGINT/SIGTERM, --duration or the end of the disk end it: the file is
 *    flushed, its count patched and it is closed.
 */
#include "net/recclient.h"

#include <math.h>
#include <signal.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <uv.h>

#include "net/nats.h"
#include "net/rawcap.h"
#include "net/undecodable.h"
#include "src/axis/axis.h"
#include "src/bvh/bvh.h"
#include "src/splice/recorder.h"

#define ESTIMATE_NS 500000000LL    /* measure the rate over this much stream */
#define ESTIMATE_MAX_FRAMES 4096   /* or over this many frames, if they burst */
#define PROVISIONAL_RATE 60.0      /* header rate before any estimate (a common Axis rate) */
#define TICK_MS 25                 /* recorder poll, status line */
#define BACKOFF_MIN_MS 100
#define BACKOFF_MAX_MS 2000
#define STALL_MIN_NS 250000000LL   /* silence shorter than this is jitter, not a gap */
#define RAW_QUEUE_BYTES (64u << 20) /* --raw: what a slow disk may fall behind by */

typedef struct rec_client {
    uv_loop_t *loop;
    net_rec_opts o;              /* the caller's, strings borrowed for the call */

    /* Upstream connection. */
    uv_tcp_t tcp;
    uv_connect_t connect_req;
    uv_getaddrinfo_t gai_req;
    int tcp_open;                /* tcp initialised and uv_close not called */
    int tcp_closing;             /* uv_close called, close callback pending */
    int resolving, connected;
    uv_timer_t retry_timer, tick_timer;
    uv_signal_t sigint, sigterm;
    unsigned backoff_ms;
    int connections;             /* successful connects */
    char read_buf[65536];
    net_nats *nats;              /* a nats:// upstream instead of tcp, or NULL */

    pnb_axis_decoder *dec;
    net_undec_watch watch;       /* the run's bytes until a frame */
    int undec_warned;            /* the undecodable warning was given */
    net_rawcap_async *raw;       /* the --raw capture's writer thread, or NULL */
    int raw_drop_warned;
    uint64_t raw_t0;

    /* The stream, from its first accepted frame. */
    int have_layout;
    int nvalues, with_disp, with_ref;
    pnb_axis_format format;
    char avatar[PNB_AXIS_NAME_MAX];
    uint32_t avatar_index;
    int have_avatar;
    int last_index_valid;
    uint32_t last_index;

    /* Arrival times of the frames while the rate is measured. */
    int measuring;               /* 1: the header's rate is provisional */
    int64_t *arr_ns;             /* (narr) monotonic ns */
    uint32_t *arr_idx;           /* (narr) their FrameIndex */
    int arr_idx_ok;              /* every one of them had a FrameIndex */
    int narr, arr_cap;

    pnb_skeleton base, skel;
    pnb_recorder *rec;
    double rate;                 /* what the header says now */
    double rate_first;           /* what it said at open */
    long long target_frames;     /* 0 = no --duration */

    /* Gap tracking. */
    int64_t last_frame_mono, last_frame_wall;
    int lost_since_frame;        /* the connection dropped after the last frame */
    int reconnects_in_gap;

    /* Counters for the sidecar and the summary. */
    long long other_avatar, wrong_layout, bad_values;
    long long missing_by_index;  /* frames a FrameIndex jump forward skipped */
    long long repeated_index;    /* frames with the last frame's FrameIndex again */
    long long index_restarts;    /* FrameIndex went back */
    long long dropped_warned;    /* frames the recorder's full queue dropped */
    int status_shown, stopping;
    int failed;                  /* stopped by a failure (logged) */
    uint64_t last_status_ns;
} rec_client;

static void do_connect(rec_client *c);
static void stop(rec_client *c, int failed);

/* ---- Output ----------------------------------------------------------------- */

static int64_t wall_ns(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_REALTIME, &ts);
    return (int64_t)ts.tv_sec * 1000000000LL + ts.tv_nsec;
}

static void clear_status(rec_client *c)
{
    if (c->status_shown) {
        fputs("\r\033[K", stderr);
        c->status_shown = 0;
    }
}

/* One line per event: a UTC timestamp, the level and the message. */
static void logf_(rec_client *c, int error, const char *fmt, ...) PNB_PRINTF(3, 4);
static void logf_(rec_client *c, int error, const char *fmt, ...)
{
    if (c->o.quiet && !error) return;
    char stamp[32];
    int64_t now = wall_ns();
    time_t secs = (time_t)(now / 1000000000LL);
    struct tm tm;
    gmtime_r(&secs, &tm);
    size_t n = strftime(stamp, sizeof stamp, "%H:%M:%S", &tm);
    snprintf(stamp + n, sizeof stamp - n, ".%03d", (int)(now % 1000000000LL / 1000000));
    clear_status(c);
    fprintf(stderr, "%s %s record: ", stamp, error ? "error" : "info");
    va_list ap;
    va_start(ap, fmt);
    vfprintf(stderr, fmt, ap);
    va_end(ap);
    fputc('\n', stderr);
}

static long long frames_recorded(const rec_client *c)
{
    return c->rec ? pnb_recorder_get_stats(c->rec)->frames : 0;
}

static void show_status(rec_client *c, uint64_t now)
{
    if (!c->o.status_line || c->o.quiet || now - c->last_status_ns < 250000000ULL) return;
    c->last_status_ns = now;
    long long n = frames_recorded(c);
    fprintf(stderr, "\r\033[Krecording %s: %lld frames", c->o.out_path, n);
    if (c->rec) fprintf(stderr, ", %.1f s at %g fps", (double)n / c->rate, c->rate);
    if (c->measuring) fputs(", measuring the rate", stderr);
    fputs(c->connected ? "" : ", waiting for upstream", stderr);
    c->status_shown = 1;
}

/* ---- The recording ----------------------------------------------------------- */

/* --duration's frame count at the current rate. */
static void set_target(rec_client *c)
{
    if (!(c->o.duration_s > 0)) return;
    c->target_frames = llround(c->o.duration_s * c->rate);
    if (c->target_frames < 1) c->target_frames = 1;
}

/* Created at the first frame: at --rate, or at a provisional rate that
 * measure() corrects. */
static int open_recording(rec_client *c)
{
    pnb_err err = {0};
    c->measuring = !(c->o.rate > 0);
    c->rate = c->rate_first = c->measuring ? PROVISIONAL_RATE : c->o.rate;
    if (pnb_recorder_skeleton(&c->skel, c->o.base, c->with_disp, &err) != 0) {
        logf_(c, 1, "%s", err.msg);
        return -1;
    }
    pnb_recorder_opts o = {
        .force = c->o.force,
        .rate = c->rate,
        .sync = c->o.sync,
        .info = {
            .format = pnb_axis_format_name(c->format),
            .wire_values = c->nvalues,
            .with_disp = c->with_disp,
            .with_reference = c->with_ref,
            .avatar = c->avatar,
            .avatar_index = (int)c->avatar_index,
            .skeleton = c->o.skeleton,
            .upstream = c->o.upstream,
            .raw_path = c->o.raw_path,
            .rate_estimated = c->measuring,
        },
    };
    if (pnb_recorder_open(&c->rec, c->o.out_path, &c->skel, &o, &err) != 0) {
        logf_(c, 1, "%s", err.msg);
        return -1;
    }
    set_target(c);
    if (c->measuring)
        logf_(c, 0, "recording to %s: %s, %d values, avatar %s; measuring the rate (%g fps "
              "until then)", c->o.out_path, pnb_axis_format_name(c->format), c->nvalues,
              c->avatar, c->rate);
    else
        logf_(c, 0, "recording to %s: %s, %d values, %g fps, avatar %s", c->o.out_path,
              pnb_axis_format_name(c->format), c->nvalues, c->rate, c->avatar);
    return 0;
}

static int is_standard_rate(double r)
{
    /* The rates pnb_recorder_estimate_rate snaps to. */
    static const double rates[] = {24, 25, 30, 50, 60, 90, 100, 120};
    for (size_t i = 0; i < PNB_ARRAY_LEN(rates); i++)
        if (r == rates[i]) return 1;
    return 0;
}

/* The rate to write for an estimate: a standard rate as it is; another
 * becomes 1 / (1 / est rounded to 8 decimals), whose Frame Time text is the
 * 10 characters of the recorder's field (an exact 1 / est would need ~20).
 * That moves it by under 1e-4 relative up to 10000 fps, far less than 0.5 s
 * of arrival times can tell.  0 when no such Frame Time exists. */
static double fit_rate(double est)
{
    /* ticks / 1e8 is the double a reader makes of "0.0xxxxxxx": both are the
     * correctly rounded value of the same decimal. */
    double ticks = nearbyint(1e8 / est);
    return ticks >= 1 ? pnb_true_rate(ticks / 1e8) : 0;
}

/* Makes rate the header's; a refusal or a sidecar error is logged (a write
 * error then also stops the next append). */
static void apply_rate(rec_client *c, double rate)
{
    if (rate == c->rate) return;
    pnb_err err = {0};
    if (pnb_recorder_set_rate(c->rec, rate, &err) != 0) logf_(c, 1, "%s", err.msg);
    c->rate = pnb_recorder_get_stats(c->rec)->rate;
    set_target(c);
}

/* After each frame while the rate is provisional (ending: at the end,
 * without a new frame).  Estimates from the arrival times so far at 2, 4,
 * 8, ... frames, taking only a standard rate (a couple of early intervals
 * can say anything); when --duration's count at the current rate is
 * reached, since the frames must be counted at the true rate before
 * stopping; and when 0.5 s of stream (or ESTIMATE_MAX_FRAMES) is there,
 * which ends the measurement. */
static void measure(rec_client *c, int64_t now, const pnb_axis_frame *f)
{
    int ending = f == NULL;
    int full = ending;
    if (!ending) {
        if (c->narr == c->arr_cap) {
            int ncap = c->arr_cap ? c->arr_cap * 2 : 256;
            int64_t *na = realloc(c->arr_ns, (size_t)ncap * sizeof *na);
            if (na) c->arr_ns = na;
            uint32_t *ni = na ? realloc(c->arr_idx, (size_t)ncap * sizeof *ni) : NULL;
            if (ni) {
                c->arr_idx = ni;
                c->arr_cap = ncap;
            }
        }
        if (c->narr < c->arr_cap) {
            if (c->narr == 0) c->arr_idx_ok = 1;
            c->arr_idx_ok &= f->has_frame_index != 0;
            c->arr_idx[c->narr] = f->frame_index;
            c->arr_ns[c->narr++] = now;
        } else {
            full = 1; /* out of memory: measure with what is there */
        }
    }
    int n = c->narr;
    long long frames = pnb_recorder_get_stats(c->rec)->frames;
    if (n > 0 && (now - c->arr_ns[0] >= ESTIMATE_NS || n >= ESTIMATE_MAX_FRAMES)) full = 1;
    int due = c->target_frames && frames >= c->target_frames;
    int early = n >= 2 && (n & (n - 1)) == 0;
    if (!full && !due && !early) return;
    double measured = 0, est = pnb_recorder_estimate_rate(c->arr_ns, c->arr_idx_ok ? c->arr_idx : NULL, n,
                                                           &measured);
    if (!full && !due) {
        if (is_standard_rate(est)) apply_rate(c, est);
        return;
    }
    if (est > 0) {
        double fit = fit_rate(est);
        pnb_recorder_set_measured(c->rec, measured); /* before the sidecar update */
        if (fit > 0) apply_rate(c, fit);
        else logf_(c, 1, "no Frame Time for a rate of %g fps; writing %g fps", est, c->rate);
    }
    if (!full && frames < c->target_frames) return; /* more frames at the true rate */
    c->measuring = 0;
    if (est > 0)
        logf_(c, 0, "rate: %g fps (measured %.3f over %d frames)%s", c->rate, measured, n,
              c->rate != c->rate_first ? "; Frame Time rewritten" : "");
    else
        logf_(c, 0, "too few frames to measure the rate; writing %g fps", c->rate);
    free(c->arr_ns);
    free(c->arr_idx);
    c->arr_ns = NULL;
    c->arr_idx = NULL;
    c->narr = c->arr_cap = 0;
}

static void note_gap(rec_client *c, int64_t now, int64_t now_wall)
{
    pnb_rec_gap gap = {
        .start_mono_ns = c->last_frame_mono, .end_mono_ns = now,
        .start_wall_ns = c->last_frame_wall, .end_wall_ns = now_wall,
        .disconnected = c->lost_since_frame, .reconnects = c->reconnects_in_gap,
    };
    logf_(c, 0, "%s of %.3f s after %lld frames", gap.disconnected ? "upstream gap" : "stall",
          (double)(now - c->last_frame_mono) / 1e9, frames_recorded(c));
    pnb_err err = {0};
    if (c->rec && pnb_recorder_gap(c->rec, &gap, &err) != 0) logf_(c, 1, "%s", err.msg);
}

/* FrameIndex i after the connection's last one: one more is the stream as
 * it should be (also across the 32-bit wrap); a jump forward counts the
 * frames it skipped; the same index again is a repeat; a lower one is a
 * restart (a looping upstream, Axis starting its playback again), counted
 * and listed in the sidecar.  None of them adds to another's count. */
static void note_index(rec_client *c, uint32_t i)
{
    uint32_t last = c->last_index;
    if (i == last + 1u) return;
    if (i > last) {
        c->missing_by_index += (long long)(i - last - 1u);
        return;
    }
    if (i == last) {
        c->repeated_index++;
        return;
    }
    c->index_restarts++;
    pnb_rec_restart rs = {.from_index = last, .to_index = i, .wall_ns = wall_ns()};
    pnb_err err = {0};
    int rc = c->rec ? pnb_recorder_restart(c->rec, &rs, &err) : 1;
    if (rc < 0) logf_(c, 1, "%s", err.msg);
    else if (rc == 0)
        logf_(c, 0, "FrameIndex went back from %u to %u after %lld frames: the upstream "
              "restarted", (unsigned)last, (unsigned)i, frames_recorded(c));
}

static int on_frame(void *user, const pnb_axis_frame *f)
{
    rec_client *c = user;
    if (c->stopping) return 1;
    c->watch.frames++;
    if (!c->have_avatar) {
        if (c->o.avatar && strcmp(f->avatar_name, c->o.avatar) != 0) {
            c->other_avatar++;
            return 0;
        }
        snprintf(c->avatar, sizeof c->avatar, "%s", f->avatar_name);
        c->avatar_index = f->avatar_index;
        c->have_avatar = 1;
    } else if (strcmp(f->avatar_name, c->avatar) != 0) {
        /* Matched by name: the index may change across reconnects. */
        c->other_avatar++;
        return 0;
    }
    if (!c->have_layout) {
        c->nvalues = f->nvalues;
        c->with_disp = f->with_disp;
        c->with_ref = f->with_reference;
        c->format = f->format;
        c->have_layout = 1;
        logf_(c, 0, "stream: %s, %d values (%s displacement, %s reference), avatar %u %s",
              pnb_axis_format_name(f->format), f->nvalues, f->with_disp ? "with" : "no",
              f->with_reference ? "with" : "no", f->avatar_index, f->avatar_name);
    } else if (f->nvalues != c->nvalues || f->with_reference != c->with_ref) {
        if (c->wrong_layout++ == 0)
            logf_(c, 0, "dropping frames of %d values: the recording has %d", f->nvalues,
                  c->nvalues);
        return 0;
    }
    if (f->has_frame_index) {
        if (c->last_index_valid) note_index(c, f->frame_index);
        c->last_index = f->frame_index;
        c->last_index_valid = 1;
    }

    int64_t now = (int64_t)uv_hrtime(), now_wall = wall_ns();
    if (c->last_frame_mono) {
        int64_t silence = now - c->last_frame_mono;
        int64_t stall = c->rate > 0 ? (int64_t)(5e9 / c->rate) : 0;
        if (stall < STALL_MIN_NS) stall = STALL_MIN_NS;
        if (c->lost_since_frame || silence > stall) note_gap(c, now, now_wall);
    }
    c->last_frame_mono = now;
    c->last_frame_wall = now_wall;
    c->lost_since_frame = 0;
    c->reconnects_in_gap = 0;
    c->backoff_ms = BACKOFF_MIN_MS; /* this connection works */

    const float *v = f->values + (c->with_ref ? 6 : 0);
    if (!c->rec && open_recording(c) != 0) {
        stop(c, 1);
        return 1;
    }
    pnb_err err = {0};
    int rc = pnb_recorder_append(c->rec, v, now, &err);
    if (rc == -2) {
        c->bad_values++;
    } else if (rc == 1) {
        /* The disk is behind: the recorder dropped it and lists the gap. */
        if (c->dropped_warned++ == 0)
            logf_(c, 1, "%s: the disk falls behind; frames are dropped and listed as gaps in "
                  "the sidecar", c->o.out_path);
    } else if (rc != 0) {
        logf_(c, 1, "%s", err.msg);
        stop(c, 1);
        return 1;
    }
    if (c->measuring) measure(c, now, f);
    if (!c->measuring && c->target_frames &&
        pnb_recorder_get_stats(c->rec)->frames >= c->target_frames) {
        stop(c, 0);
        return 1;
    }
    return 0;
}

/* A frame of the recorded avatar that the decoder dropped (NaN, infinity):
 * the recording marks the gap. */
static void on_invalid(void *user, const char *avatar_name)
{
    rec_client *c = user;
    if (c->rec && !c->stopping && strcmp(avatar_name, c->avatar) == 0)
        pnb_recorder_invalid(c->rec, (int64_t)uv_hrtime());
}

/* ---- Upstream ------------------------------------------------------------------ */

static void alloc_cb(uv_handle_t *h, size_t suggested, uv_buf_t *buf)
{
    rec_client *c = h->data;
    (void)suggested;
    *buf = uv_buf_init(c->read_buf, sizeof c->read_buf);
}

/* The handle's memory is reused for the next connection only after this. */
static void tcp_closed(uv_handle_t *h)
{
    rec_client *c = h->data;
    c->tcp_closing = 0;
}

static void retry_cb(uv_timer_t *t)
{
    do_connect(t->data);
}

static void close_tcp(rec_client *c)
{
    if (!c->tcp_open) return;
    c->tcp_open = 0;
    c->tcp_closing = 1;
    uv_close((uv_handle_t *)&c->tcp, tcp_closed);
}

/* Drops the connection and schedules the next attempt after the backoff. */
static void lose_upstream(rec_client *c, const char *why)
{
    if (c->connected) {
        logf_(c, 0, "upstream %s lost (%s) after %lld frames; reconnecting", c->o.upstream, why,
              frames_recorded(c));
        if (c->last_frame_mono) c->lost_since_frame = 1;
    }
    c->connected = 0;
    pnb_axis_decoder_reset(c->dec);
    c->last_index_valid = 0;
    close_tcp(c);
    if (c->stopping) return;
    uv_timer_start(&c->retry_timer, retry_cb, c->backoff_ms, 0);
    c->backoff_ms = c->backoff_ms * 2 > BACKOFF_MAX_MS ? BACKOFF_MAX_MS : c->backoff_ms * 2;
}

static void take_bytes(rec_client *c, const char *data, size_t n);

static void read_cb(uv_stream_t *s, ssize_t n, const uv_buf_t *buf)
{
    rec_client *c = s->data;
    if (n < 0) {
        lose_upstream(c, n == UV_EOF ? "closed by peer" : uv_strerror((int)n));
        return;
    }
    if (n > 0) take_bytes(c, buf->base, (size_t)n);
}

/* Bytes from the connection, or one NATS message (whole frames). */
static void take_bytes(rec_client *c, const char *data, size_t n)
{
    if (c->stopping) return;
    pnb_err err = {0};
    net_undec_bytes(&c->watch, data, n, uv_hrtime());
    if (c->raw) {
        uint64_t t = uv_hrtime() - c->raw_t0;
        int rc = net_rawcap_async_append(c->raw, t, data, n, &err);
        if (rc < 0) {
            logf_(c, 1, "%s: %s", c->o.raw_path, err.msg);
            stop(c, 1);
            return;
        }
        if (rc == 1 && c->raw_drop_warned++ == 0)
            logf_(c, 1, "%s: the disk falls behind; reads are left out of the raw capture "
                  "(it will not replay exactly)", c->o.raw_path);
    }
    if (pnb_axis_decoder_push(c->dec, data, n, on_frame, c, &err) < 0) {
        logf_(c, 1, "%s", err.msg);
        stop(c, 1);
    }
}

/* A nats:// upstream: the library connects and reconnects by itself, and
 * says when its link comes and goes. */
static void nats_bytes(void *user, const char *data, size_t n) { take_bytes(user, data, n); }

static void nats_link(void *user, int up)
{
    rec_client *c = user;
    if (c->stopping) return;
    if (!up) {
        if (c->connected && c->last_frame_mono) c->lost_since_frame = 1;
        c->connected = 0;
        pnb_axis_decoder_reset(c->dec);
        c->last_index_valid = 0;
        return;
    }
    c->connected = 1;
    if (c->connections++ == 0 && c->o.raw_path) c->raw_t0 = uv_hrtime();
    if (c->lost_since_frame) c->reconnects_in_gap++;
}

static void nats_log(void *user, pnb_log_level level, const char *msg)
{
    logf_(user, level == PNB_LOG_ERROR, "%s", msg);
}

static void connect_cb(uv_connect_t *req, int status)
{
    rec_client *c = req->data;
    if (c->stopping) return;
    if (status != 0) {
        if (c->connections == 0 && c->backoff_ms == BACKOFF_MIN_MS)
            logf_(c, 0, "waiting for upstream %s (%s)", c->o.upstream, uv_strerror(status));
        lose_upstream(c, uv_strerror(status));
        return;
    }
    /* Connecting to a loopback port nobody listens on can, rarely, connect
     * the socket to itself (TCP simultaneous open on the same port). */
    struct sockaddr_storage me, peer;
    int ml = sizeof me, pl = sizeof peer;
    if (uv_tcp_getsockname(&c->tcp, (struct sockaddr *)&me, &ml) == 0 &&
        uv_tcp_getpeername(&c->tcp, (struct sockaddr *)&peer, &pl) == 0 && ml == pl &&
        memcmp(&me, &peer, (size_t)ml) == 0) {
        lose_upstream(c, "connected to itself");
        return;
    }
    c->connected = 1;
    if (c->connections++ == 0 && c->o.raw_path) c->raw_t0 = uv_hrtime();
    if (c->lost_since_frame) c->reconnects_in_gap++;
    logf_(c, 0, "connected to %s", c->o.upstream);
    uv_tcp_nodelay(&c->tcp, 1);
    int rc = uv_read_start((uv_stream_t *)&c->tcp, alloc_cb, read_cb);
    if (rc != 0) lose_upstream(c, uv_strerror(rc));
}

static void gai_cb(uv_getaddrinfo_t *req, int status, struct addrinfo *res)
{
    rec_client *c = req->data;
    c->resolving = 0;
    if (c->stopping) {
        uv_freeaddrinfo(res);
        return;
    }
    if (status != 0 || !res) {
        if (c->connections == 0 && c->backoff_ms == BACKOFF_MIN_MS)
            logf_(c, 0, "cannot resolve %s (%s); retrying", c->o.host, uv_strerror(status));
        uv_freeaddrinfo(res);
        lose_upstream(c, uv_strerror(status));
        return;
    }
    uv_tcp_init(c->loop, &c->tcp);
    c->tcp.data = c;
    c->tcp_open = 1;
    c->connect_req.data = c;
    int rc = uv_tcp_connect(&c->connect_req, &c->tcp, res->ai_addr, connect_cb);
    uv_freeaddrinfo(res);
    if (rc != 0) lose_upstream(c, uv_strerror(rc));
}

static void do_connect(rec_client *c)
{
    if (c->stopping || c->tcp_open || c->resolving) return;
    if (c->tcp_closing) {
        uv_timer_start(&c->retry_timer, retry_cb, 10, 0);
        return;
    }
    char port[16];
    snprintf(port, sizeof port, "%d", c->o.port);
    struct addrinfo hints;
    memset(&hints, 0, sizeof hints);
    hints.ai_family = AF_UNSPEC;
    hints.ai_socktype = SOCK_STREAM;
    c->gai_req.data = c;
    c->resolving = 1;
    int rc = uv_getaddrinfo(c->loop, &c->gai_req, gai_cb, c->o.host, port, &hints);
    if (rc != 0) {
        c->resolving = 0;
        lose_upstream(c, uv_strerror(rc));
    }
}

/* ---- Timers, signals, the end ------------------------------------------------------ */

static void tick_cb(uv_timer_t *t)
{
    rec_client *c = t->data;
    if (c->stopping) return;
    uint64_t now = uv_hrtime();
    pnb_err err = {0};
    if (c->rec && pnb_recorder_poll(c->rec, (int64_t)now, &err) != 0) {
        logf_(c, 1, "%s", err.msg);
        stop(c, 1);
        return;
    }
    if (c->raw && net_rawcap_async_poll(c->raw, &err) != 0) {
        logf_(c, 1, "%s: %s", c->o.raw_path, err.msg);
        stop(c, 1);
        return;
    }
    if (!c->undec_warned && net_undec_due(&c->watch, now)) {
        char why[512];
        net_undec_describe(&c->watch, why, sizeof why, pnb_axis_decoder_stats(c->dec));
        logf_(c, 1, "upstream %s is undecodable: %s", c->o.upstream, why);
        c->undec_warned = 1;
    }
    show_status(c, now);
}

static void signal_cb(uv_signal_t *s, int signum)
{
    rec_client *c = s->data;
    logf_(c, 0, "%s: finishing the recording", signum == SIGINT ? "SIGINT" : "SIGTERM");
    stop(c, 0);
}

static void finish(rec_client *c)
{
    pnb_err err = {0};
    /* Stopped within the first 0.5 s: the rate from the frames there are
     * (not after a failure, which may be the recorder's own). */
    if (c->rec && c->measuring && !c->failed) measure(c, 0, NULL);
    if (c->rec) {
        pnb_recorder_note(c->rec, "frames_other_avatars", (double)c->other_avatar, NULL);
        pnb_recorder_note(c->rec, "frames_other_layout", (double)c->wrong_layout, NULL);
        pnb_recorder_note(c->rec, "frames_bad_values", (double)c->bad_values, NULL);
        pnb_recorder_note(c->rec, "frames_missing_by_index", (double)c->missing_by_index, NULL);
        pnb_recorder_note(c->rec, "frames_repeated_index", (double)c->repeated_index, NULL);
        pnb_recorder_note(c->rec, "index_restarts", (double)c->index_restarts, NULL);
        pnb_recorder_note(c->rec, "garbage_bytes_skipped",
                          (double)pnb_axis_decoder_stats(c->dec)->skipped_bytes, NULL);
        pnb_recorder_note(c->rec, "connections", c->connections, NULL);
        /* Flushed first so that the summary counts every frame. */
        int frc = pnb_recorder_flush(c->rec, &err);
        pnb_recorder_stats st = *pnb_recorder_get_stats(c->rec);
        if (pnb_recorder_close(c->rec, &err) != 0 || frc != 0) {
            logf_(c, 1, "%s", err.msg);
            c->failed = 1;
        }
        c->rec = NULL;
        logf_(c, 0, "%s: %lld frames, %.3f s at %g fps (%lld flushes, slowest %.3f ms)",
              c->o.out_path, st.frames_on_disk, (double)st.frames_on_disk / c->rate, c->rate,
              st.flushes, (double)st.flush_ns_max / 1e6);
        if (st.frames_dropped || st.frames_invalid)
            logf_(c, 0, "%s: %lld frames dropped while the disk was behind, %lld left out as "
                  "invalid (gaps in the sidecar)", c->o.out_path, st.frames_dropped,
                  st.frames_invalid);
    } else if (!c->failed && c->watch.bytes > 0 && c->watch.frames == 0) {
        char why[512];
        net_undec_describe(&c->watch, why, sizeof why, pnb_axis_decoder_stats(c->dec));
        logf_(c, 1, "upstream %s is undecodable: %s; %s not written", c->o.upstream, why,
              c->o.out_path);
        c->failed = 1;
    } else if (!c->failed) {
        logf_(c, 1, "no frames arrived from %s; %s not written", c->o.upstream, c->o.out_path);
        c->failed = 1;
    }
    if (c->raw) {
        uint64_t dropped = net_rawcap_async_dropped(c->raw);
        if (dropped)
            logf_(c, 1, "%s: %llu reads left out (the disk was behind)", c->o.raw_path,
                  (unsigned long long)dropped);
        int rc = net_rawcap_async_close(c->raw, &err);
        c->raw = NULL;
        if (rc != 0) {
            logf_(c, 1, "%s: %s", c->o.raw_path, err.msg);
            c->failed = 1;
        }
    }
}

/* Ends the recording; failed: a failure stops it (already logged). */
static void stop(rec_client *c, int failed)
{
    if (c->stopping) return;
    c->stopping = 1;
    c->failed = failed;
    finish(c);
    if (c->resolving) uv_cancel((uv_req_t *)&c->gai_req);
    close_tcp(c);
    net_nats_close(c->nats, NULL, NULL);
    c->nats = NULL;
    uv_close((uv_handle_t *)&c->retry_timer, NULL);
    uv_close((uv_handle_t *)&c->tick_timer, NULL);
    uv_close((uv_handle_t *)&c->sigint, NULL);
    uv_close((uv_handle_t *)&c->sigterm, NULL);
}

/* ---- The run ------------------------------------------------------------------------ */

static void client_free(rec_client *c)
{
    pnb_err ignored = {0};
    net_rawcap_async_close(c->raw, &ignored); /* a run that never got to finish() */
    pnb_axis_decoder_destroy(c->dec);
    pnb_skeleton_free(&c->skel);
    free(c->arr_ns);
    free(c->arr_idx);
    free(c);
}

int net_record(const net_rec_opts *o, pnb_err *err)
{
    rec_client *c = calloc(1, sizeof *c);
    if (!c) return pnb_err_set(err, "out of memory");
    c->o = *o;
    c->backoff_ms = BACKOFF_MIN_MS;
    pnb_axis_decoder_opts dopts = {.on_invalid = on_invalid, .invalid_user = c};
    c->dec = pnb_axis_decoder_create(&dopts, err);
    net_rawcap_writer rw;
    if (!c->dec || (o->raw_path && (net_rawcap_writer_open(&rw, o->raw_path, err) != 0 ||
                                    net_rawcap_async_start(&c->raw, &rw, RAW_QUEUE_BYTES,
                                                           err) != 0))) {
        client_free(c);
        return -1;
    }
    /* A write error must come back as an errno, not kill the process:
     * SIGXFSZ (file size limit) and SIGPIPE are ignored. */
    signal(SIGPIPE, SIG_IGN);
    signal(SIGXFSZ, SIG_IGN);

    uv_loop_t loop;
    uv_loop_init(&loop);
    c->loop = &loop;
    uv_timer_init(&loop, &c->retry_timer);
    uv_timer_init(&loop, &c->tick_timer);
    uv_signal_init(&loop, &c->sigint);
    uv_signal_init(&loop, &c->sigterm);
    c->retry_timer.data = c->tick_timer.data = c;
    c->sigint.data = c->sigterm.data = c;
    uv_signal_start(&c->sigint, signal_cb, SIGINT);
    uv_signal_start(&c->sigterm, signal_cb, SIGTERM);
    uv_timer_start(&c->tick_timer, tick_cb, TICK_MS, TICK_MS);
    if (o->nats_url) {
        net_nats_cbs cbs = {c, NULL, nats_bytes, nats_link};
        if (net_nats_start(&c->nats, &loop, o->nats_url, o->nats_creds, 1, "upstream", &cbs,
                           (net_logger){nats_log, c}, err) != 0) {
            stop(c, 1); /* failed already: nothing more is logged */
            uv_run(&loop, UV_RUN_DEFAULT);
            uv_loop_close(&loop);
            client_free(c);
            return -1;
        }
    } else {
        do_connect(c);
    }
    uv_run(&loop, UV_RUN_DEFAULT);
    clear_status(c);
    int rc = c->failed ? -2 : 0;
    if (uv_loop_close(&loop) != 0) rc = pnb_err_set(err, "internal: handles left open");
    client_free(c);
    return rc;
}
