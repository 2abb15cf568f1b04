/* pnbridge record: connect to the Axis stream and record it to a BVH file
 * that survives a crash (src/recorder.h does the file; this is the wiring).
 *
 * Life of a recording:
 * 1. Connect to the upstream, retrying with a backoff of 100 ms doubling to
 *    2 s, for as long as it takes.
 * 2. Decode frames (text, binary or old binary, detected per frame), keep
 *    the chosen avatar's, and take the layout (180/186/354/360 values) from
 *    the first one.
 * 3. The file is created at the first frame, and every frame goes to the
 *    recorder as it arrives, which flushes at most 50 ms after a frame
 *    arrived (a 25 ms timer polls it when frames stop): a kill at any
 *    moment, the first second included, loses at most the last ~100 ms.
 * 4. The wire carries no rate.  Without --rate the header starts with a
 *    provisional 60 fps, replaced by an early estimate from the arrival
 *    times of the first 2, 4, 8, ... frames when that is a standard rate;
 *    once 0.5 s of stream has arrived, the median inter-arrival time, snapped
 *    to the standard rate it matches (else kept to 8 decimals of Frame
 *    Time), is the rate, and the Frame Time is rewritten in place
 *    (pnb_recorder_set_rate).  --duration counts frames at that final rate.
 * 5. A lost connection is retried; the recording goes on in the same file
 *    and the sidecar OUT.json lists each gap.
 * 6. SIGINT/SIGTERM, --duration or the end of the disk end it: the file is
 *    flushed, its count patched and it is closed.
 */
#include <errno.h>
#include <getopt.h>
#include <math.h>
#include <signal.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <unistd.h>
#include <uv.h>

#include "src/cli/commands.h"
#include "net/rawcap.h"
#include "src/axis/axis.h"
#include "src/bvh/bvh.h"
#include "src/cli/cli.h"
#include "src/splice/recorder.h"
#include "src/bvh/skeleton.h"

#define ESTIMATE_NS 500000000LL    /* measure the rate over this much stream */
#define ESTIMATE_MAX_FRAMES 4096   /* or over this many frames, if they burst */
#define PROVISIONAL_RATE 60.0      /* header rate before any estimate (a common Axis rate) */
#define TICK_MS 25                 /* recorder poll, status line */
#define BACKOFF_MIN_MS 100
#define BACKOFF_MAX_MS 2000
#define STALL_MIN_NS 250000000LL   /* silence shorter than this is jitter, not a gap */

static const char usage[] =
    "Usage: pnbridge record [--upstream HOST:PORT] -o OUT.bvh [OPTIONS]\n"
    "\n"
    "Records the Axis Neuron stream to a BVH file that stays readable if the\n"
    "recorder is killed: frames reach the file at most ~100 ms after they\n"
    "arrive.  The format (text or binary) and the layout (180, 186, 354 or\n"
    "360 values) are detected from the data; the 6 reference values of a\n"
    "stream \"with reference\" are left out of the BVH.  The file is created\n"
    "at the first frame, so even a kill in the first second keeps all but\n"
    "the last ~100 ms.  The wire carries no rate: the header starts at 60 fps\n"
    "(or an early estimate), and the rate measured over the first 0.5 s,\n"
    "snapped to the standard rate it matches, is then written in its place.\n"
    "A dropped upstream is reconnected and the recording goes on in the same\n"
    "file; OUT.json beside it lists the gaps, the format, layout, rate and\n"
    "avatar.\n"
    "Ctrl-C (SIGINT) or SIGTERM finishes the file cleanly.\n"
    "\n"
    "Options:\n"
    "  --upstream HOST:PORT  the Axis BVH stream (default 127.0.0.1:7001)\n"
    "  -o, --output OUT.bvh  the recording (required; never replaced without\n"
    "                        --force, nor is OUT.json)\n"
    "  --skeleton NAME|FILE  the hierarchy written: pn (default), axis-studio,\n"
    "                        or a 59-bone FILE.bvh for its offsets and rotation\n"
    "                        order; the channels always follow the stream\n"
    "  --duration S          stop after S seconds of motion (S x rate frames,\n"
    "                        at the measured rate)\n"
    "  --avatar NAME         record only this avatar (default: the first seen)\n"
    "  --rate FPS            the stream's rate, instead of measuring it\n"
    "  --raw OUT.bin         also save the exact bytes received, with arrival\n"
    "                        times (replay with pnbridge play --raw)\n"
    "  --sync                fdatasync after every flush (power-loss safety)\n"
    "  --force               replace existing output files\n"
    "  -q, --quiet           print errors only\n"
    "  -h, --help            show this help\n"
    "\n"
    "Exit status: 0 when the recording was finished cleanly, 1 on failure\n"
    "(also when no frame ever arrived), 2 on a usage error.\n";

typedef struct rec_cmd {
    uv_loop_t *loop;
    /* Options. */
    char host[256];
    int port;
    const char *upstream;
    const char *out_path, *skel_arg, *avatar_want, *raw_path;
    double duration, rate_opt;
    int force, quiet, sync;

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

    pnb_axis_decoder *dec;
    net_rawcap_writer raw;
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
    long long other_avatar, wrong_layout, bad_values, missing_by_index;
    int tty, status_shown, stopping, exit_code;
    uint64_t last_status_ns;
} rec_cmd;

static void do_connect(rec_cmd *c);
static void stop(rec_cmd *c, int code);

/* ---- Output ----------------------------------------------------------------- */

static int64_t wall_ns(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_REALTIME, &ts);
    return (int64_t)ts.tv_sec * 1000000000LL + ts.tv_nsec;
}

static void clear_status(rec_cmd *c)
{
    if (c->status_shown) {
        fputs("\r\033[K", stderr);
        c->status_shown = 0;
    }
}

/* One line per event: a UTC timestamp, the level and the message. */
static void logf_(rec_cmd *c, int error, const char *fmt, ...) PNB_PRINTF(3, 4);
static void logf_(rec_cmd *c, int error, const char *fmt, ...)
{
    if (c->quiet && !error) return;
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

static long long frames_recorded(const rec_cmd *c)
{
    return c->rec ? pnb_recorder_get_stats(c->rec)->frames : 0;
}

static void show_status(rec_cmd *c, uint64_t now)
{
    if (!c->tty || c->quiet || now - c->last_status_ns < 250000000ULL) return;
    c->last_status_ns = now;
    long long n = frames_recorded(c);
    fprintf(stderr, "\r\033[Krecording %s: %lld frames", c->out_path, n);
    if (c->rec) fprintf(stderr, ", %.1f s at %g fps", (double)n / c->rate, c->rate);
    if (c->measuring) fputs(", measuring the rate", stderr);
    fputs(c->connected ? "" : ", waiting for upstream", stderr);
    c->status_shown = 1;
}

/* ---- The recording ----------------------------------------------------------- */

/* --duration's frame count at the current rate. */
static void set_target(rec_cmd *c)
{
    if (!(c->duration > 0)) return;
    c->target_frames = llround(c->duration * c->rate);
    if (c->target_frames < 1) c->target_frames = 1;
}

/* Created at the first frame: at --rate, or at a provisional rate that
 * measure() corrects. */
static int open_recording(rec_cmd *c)
{
    pnb_err err = {{0}};
    c->measuring = !(c->rate_opt > 0);
    c->rate = c->rate_first = c->measuring ? PROVISIONAL_RATE : c->rate_opt;
    if (pnb_recorder_skeleton(&c->skel, &c->base, c->with_disp, &err) != 0) {
        logf_(c, 1, "%s", err.msg);
        return -1;
    }
    pnb_recorder_opts o = {
        .force = c->force,
        .rate = c->rate,
        .sync = c->sync,
        .info = {
            .format = pnb_axis_format_name(c->format),
            .wire_values = c->nvalues,
            .with_disp = c->with_disp,
            .with_reference = c->with_ref,
            .avatar = c->avatar,
            .avatar_index = (int)c->avatar_index,
            .skeleton = c->skel_arg,
            .upstream = c->upstream,
            .raw_path = c->raw_path,
            .rate_estimated = c->measuring,
        },
    };
    if (pnb_recorder_open(&c->rec, c->out_path, &c->skel, &o, &err) != 0) {
        logf_(c, 1, "%s", err.msg);
        return -1;
    }
    set_target(c);
    if (c->measuring)
        logf_(c, 0, "recording to %s: %s, %d values, avatar %s; measuring the rate (%g fps "
              "until then)", c->out_path, pnb_axis_format_name(c->format), c->nvalues,
              c->avatar, c->rate);
    else
        logf_(c, 0, "recording to %s: %s, %d values, %g fps, avatar %s", c->out_path,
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
static void apply_rate(rec_cmd *c, double rate)
{
    if (rate == c->rate) return;
    pnb_err err = {{0}};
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
static void measure(rec_cmd *c, int64_t now, int ending)
{
    int full = ending;
    if (!ending) {
        if (c->narr == c->arr_cap) {
            int ncap = c->arr_cap ? c->arr_cap * 2 : 256;
            int64_t *na = realloc(c->arr_ns, (size_t)ncap * sizeof *na);
            if (na) {
                c->arr_ns = na;
                c->arr_cap = ncap;
            }
        }
        if (c->narr < c->arr_cap) c->arr_ns[c->narr++] = now;
        else full = 1; /* out of memory: measure with what is there */
    }
    int n = c->narr;
    long long frames = pnb_recorder_get_stats(c->rec)->frames;
    if (n > 0 && (now - c->arr_ns[0] >= ESTIMATE_NS || n >= ESTIMATE_MAX_FRAMES)) full = 1;
    int due = c->target_frames && frames >= c->target_frames;
    int early = n >= 2 && (n & (n - 1)) == 0;
    if (!full && !due && !early) return;
    double measured = 0, est = pnb_recorder_estimate_rate(c->arr_ns, n, &measured);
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
    c->arr_ns = NULL;
    c->narr = c->arr_cap = 0;
}

static void note_gap(rec_cmd *c, int64_t now, int64_t now_wall)
{
    pnb_rec_gap gap = {
        .start_mono_ns = c->last_frame_mono, .end_mono_ns = now,
        .start_wall_ns = c->last_frame_wall, .end_wall_ns = now_wall,
        .disconnected = c->lost_since_frame, .reconnects = c->reconnects_in_gap,
    };
    logf_(c, 0, "%s of %.3f s after %lld frames", gap.disconnected ? "upstream gap" : "stall",
          (double)(now - c->last_frame_mono) / 1e9, frames_recorded(c));
    pnb_err err = {{0}};
    if (c->rec && pnb_recorder_gap(c->rec, &gap, &err) != 0) logf_(c, 1, "%s", err.msg);
}

static int on_frame(void *user, const pnb_axis_frame *f)
{
    rec_cmd *c = user;
    if (c->stopping) return 1;
    if (!c->have_avatar) {
        if (c->avatar_want && strcmp(f->avatar_name, c->avatar_want) != 0) {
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
        if (c->last_index_valid && f->frame_index != c->last_index + 1)
            c->missing_by_index += (long long)(uint32_t)(f->frame_index - c->last_index - 1);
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
        stop(c, PNB_EXIT_FAIL);
        return 1;
    }
    pnb_err err = {{0}};
    int rc = pnb_recorder_append(c->rec, v, now, &err);
    if (rc == -2) {
        c->bad_values++;
    } else if (rc != 0) {
        logf_(c, 1, "%s", err.msg);
        stop(c, PNB_EXIT_FAIL);
        return 1;
    }
    if (c->measuring) measure(c, now, 0);
    if (!c->measuring && c->target_frames &&
        pnb_recorder_get_stats(c->rec)->frames >= c->target_frames) {
        stop(c, PNB_EXIT_OK);
        return 1;
    }
    return 0;
}

/* ---- Upstream ------------------------------------------------------------------ */

static void alloc_cb(uv_handle_t *h, size_t suggested, uv_buf_t *buf)
{
    rec_cmd *c = h->data;
    (void)suggested;
    *buf = uv_buf_init(c->read_buf, sizeof c->read_buf);
}

/* The handle's memory is reused for the next connection only after this. */
static void tcp_closed(uv_handle_t *h)
{
    rec_cmd *c = h->data;
    c->tcp_closing = 0;
}

static void retry_cb(uv_timer_t *t)
{
    do_connect(t->data);
}

static void close_tcp(rec_cmd *c)
{
    if (!c->tcp_open) return;
    c->tcp_open = 0;
    c->tcp_closing = 1;
    uv_close((uv_handle_t *)&c->tcp, tcp_closed);
}

/* Drops the connection and schedules the next attempt after the backoff. */
static void lose_upstream(rec_cmd *c, const char *why)
{
    if (c->connected) {
        logf_(c, 0, "upstream %s lost (%s) after %lld frames; reconnecting", c->upstream, why,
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

static void read_cb(uv_stream_t *s, ssize_t n, const uv_buf_t *buf)
{
    rec_cmd *c = s->data;
    if (n < 0) {
        lose_upstream(c, n == UV_EOF ? "closed by peer" : uv_strerror((int)n));
        return;
    }
    if (n == 0 || c->stopping) return;
    pnb_err err = {{0}};
    if (c->raw.f) {
        uint64_t t = uv_hrtime() - c->raw_t0;
        if (net_rawcap_writer_append(&c->raw, t, buf->base, (size_t)n, &err) != 0) {
            logf_(c, 1, "%s: %s", c->raw_path, err.msg);
            stop(c, PNB_EXIT_FAIL);
            return;
        }
    }
    if (pnb_axis_decoder_push(c->dec, buf->base, (size_t)n, on_frame, c, &err) < 0) {
        logf_(c, 1, "%s", err.msg);
        stop(c, PNB_EXIT_FAIL);
    }
}

static void connect_cb(uv_connect_t *req, int status)
{
    rec_cmd *c = req->data;
    if (c->stopping) return;
    if (status != 0) {
        if (c->connections == 0 && c->backoff_ms == BACKOFF_MIN_MS)
            logf_(c, 0, "waiting for upstream %s (%s)", c->upstream, uv_strerror(status));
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
    if (c->connections++ == 0 && c->raw_path) c->raw_t0 = uv_hrtime();
    if (c->lost_since_frame) c->reconnects_in_gap++;
    logf_(c, 0, "connected to %s", c->upstream);
    uv_tcp_nodelay(&c->tcp, 1);
    int rc = uv_read_start((uv_stream_t *)&c->tcp, alloc_cb, read_cb);
    if (rc != 0) lose_upstream(c, uv_strerror(rc));
}

static void gai_cb(uv_getaddrinfo_t *req, int status, struct addrinfo *res)
{
    rec_cmd *c = req->data;
    c->resolving = 0;
    if (c->stopping) {
        uv_freeaddrinfo(res);
        return;
    }
    if (status != 0 || !res) {
        if (c->connections == 0 && c->backoff_ms == BACKOFF_MIN_MS)
            logf_(c, 0, "cannot resolve %s (%s); retrying", c->host, uv_strerror(status));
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

static void do_connect(rec_cmd *c)
{
    if (c->stopping || c->tcp_open || c->resolving) return;
    if (c->tcp_closing) {
        uv_timer_start(&c->retry_timer, retry_cb, 10, 0);
        return;
    }
    char port[16];
    snprintf(port, sizeof port, "%d", c->port);
    struct addrinfo hints;
    memset(&hints, 0, sizeof hints);
    hints.ai_family = AF_UNSPEC;
    hints.ai_socktype = SOCK_STREAM;
    c->gai_req.data = c;
    c->resolving = 1;
    int rc = uv_getaddrinfo(c->loop, &c->gai_req, gai_cb, c->host, port, &hints);
    if (rc != 0) {
        c->resolving = 0;
        lose_upstream(c, uv_strerror(rc));
    }
}

/* ---- Timers, signals, the end ------------------------------------------------------ */

static void tick_cb(uv_timer_t *t)
{
    rec_cmd *c = t->data;
    if (c->stopping) return;
    uint64_t now = uv_hrtime();
    pnb_err err = {{0}};
    if (c->rec && pnb_recorder_poll(c->rec, (int64_t)now, &err) != 0) {
        logf_(c, 1, "%s", err.msg);
        stop(c, PNB_EXIT_FAIL);
        return;
    }
    if (c->raw.f && net_rawcap_writer_flush(&c->raw, &err) != 0) {
        logf_(c, 1, "%s: %s", c->raw_path, err.msg);
        stop(c, PNB_EXIT_FAIL);
        return;
    }
    show_status(c, now);
}

static void signal_cb(uv_signal_t *s, int signum)
{
    rec_cmd *c = s->data;
    logf_(c, 0, "%s: finishing the recording", signum == SIGINT ? "SIGINT" : "SIGTERM");
    stop(c, PNB_EXIT_OK);
}

static void finish(rec_cmd *c)
{
    pnb_err err = {{0}};
    /* Stopped within the first 0.5 s: the rate from the frames there are
     * (not after a failure, which may be the recorder's own). */
    if (c->rec && c->measuring && c->exit_code == PNB_EXIT_OK) measure(c, 0, 1);
    if (c->rec) {
        pnb_recorder_note(c->rec, "frames_other_avatars", (double)c->other_avatar, NULL);
        pnb_recorder_note(c->rec, "frames_other_layout", (double)c->wrong_layout, NULL);
        pnb_recorder_note(c->rec, "frames_bad_values", (double)c->bad_values, NULL);
        pnb_recorder_note(c->rec, "frames_missing_by_index", (double)c->missing_by_index, NULL);
        pnb_recorder_note(c->rec, "garbage_bytes_skipped",
                          (double)pnb_axis_decoder_stats(c->dec)->skipped_bytes, NULL);
        pnb_recorder_note(c->rec, "connections", c->connections, NULL);
        /* Flushed first so that the summary counts every frame. */
        int frc = pnb_recorder_flush(c->rec, &err);
        pnb_recorder_stats st = *pnb_recorder_get_stats(c->rec);
        if (pnb_recorder_close(c->rec, &err) != 0 || frc != 0) {
            logf_(c, 1, "%s", err.msg);
            c->exit_code = PNB_EXIT_FAIL;
        }
        c->rec = NULL;
        logf_(c, 0, "%s: %lld frames, %.3f s at %g fps (%lld flushes, slowest %.3f ms)",
              c->out_path, st.frames_on_disk, (double)st.frames_on_disk / c->rate, c->rate,
              st.flushes, (double)st.flush_ns_max / 1e6);
    } else if (c->exit_code == PNB_EXIT_OK) {
        logf_(c, 1, "no frames arrived from %s; %s not written", c->upstream, c->out_path);
        c->exit_code = PNB_EXIT_FAIL;
    }
    if (c->raw.f && net_rawcap_writer_close(&c->raw, &err) != 0) {
        logf_(c, 1, "%s: %s", c->raw_path, err.msg);
        c->exit_code = PNB_EXIT_FAIL;
    }
}

static void stop(rec_cmd *c, int code)
{
    if (c->stopping) return;
    c->stopping = 1;
    c->exit_code = code;
    finish(c);
    if (c->resolving) uv_cancel((uv_req_t *)&c->gai_req);
    close_tcp(c);
    uv_close((uv_handle_t *)&c->retry_timer, NULL);
    uv_close((uv_handle_t *)&c->tick_timer, NULL);
    uv_close((uv_handle_t *)&c->sigint, NULL);
    uv_close((uv_handle_t *)&c->sigterm, NULL);
}

/* ---- The command -------------------------------------------------------------------- */

/* The base hierarchy: a built-in name, or a 59-bone BVH file.  Returns 0, or
 * the usage error's exit code after printing it. */
static int load_base(rec_cmd *c)
{
    pnb_err err = {{0}};
    int which = pnb_builtin_from_name(c->skel_arg);
    if (which >= 0) {
        if (pnb_skeleton_builtin(&c->base, (pnb_builtin)which, PNB_LAYOUT_NODISP, &err) != 0)
            return pnb_cli_fail("record", "%s", err.msg);
        return 0;
    }
    pnb_motion m;
    pnb_bvh_opts bo = {.lenient = 1, .warning = {0}};
    if (pnb_bvh_read(c->skel_arg, &m, &bo, &err) != 0)
        return pnb_cli_usage_error("record", usage,
                                   "--skeleton '%s' is neither pn, axis-studio nor a readable "
                                   "BVH (%s)", c->skel_arg, err.msg);
    c->base = m.skel;
    memset(&m.skel, 0, sizeof m.skel);
    pnb_motion_free(&m);
    if (c->base.njoints != 59) {
        int n = c->base.njoints;
        pnb_skeleton_free(&c->base);
        return pnb_cli_usage_error("record", usage,
                                   "--skeleton %s has %d joints; the Axis stream carries 59",
                                   c->skel_arg, n);
    }
    return 0;
}

static int refuse_existing(const char *path, int force)
{
    if (!force && path && access(path, F_OK) == 0)
        return pnb_cli_fail("record", "%s exists (use --force to replace it)", path);
    return 0;
}

static int parse_args(rec_cmd *c, int argc, char **argv)
{
    static const struct option opts[] = {
        {"upstream", required_argument, NULL, 'U'},
        {"output", required_argument, NULL, 'o'},
        {"skeleton", required_argument, NULL, 's'},
        {"duration", required_argument, NULL, 'd'},
        {"avatar", required_argument, NULL, 'a'},
        {"rate", required_argument, NULL, 'r'},
        {"raw", required_argument, NULL, 'R'},
        {"sync", no_argument, NULL, 'y'},
        {"force", no_argument, NULL, 'f'},
        {"quiet", no_argument, NULL, 'q'},
        {"help", no_argument, NULL, 'h'},
        {NULL, 0, NULL, 0},
    };
    int ch;
    while ((ch = getopt_long(argc, argv, ":o:qh", opts, NULL)) != -1) {
        switch (ch) {
        case 'U': c->upstream = optarg; break;
        case 'o': c->out_path = optarg; break;
        case 's': c->skel_arg = optarg; break;
        case 'd':
            if (pnb_parse_double(optarg, 1e-3, 1e7, &c->duration) != 0)
                return pnb_cli_usage_error("record", usage,
                                           "bad --duration '%s' (seconds, 0.001 or more)",
                                           optarg);
            break;
        case 'a':
            if (!*optarg || strlen(optarg) >= PNB_AXIS_NAME_MAX)
                return pnb_cli_usage_error("record", usage,
                                           "bad --avatar '%s' (1 to %d bytes)", optarg,
                                           PNB_AXIS_NAME_MAX - 1);
            c->avatar_want = optarg;
            break;
        case 'r':
            if (pnb_parse_double(optarg, 1, 10000, &c->rate_opt) != 0)
                return pnb_cli_usage_error("record", usage, "bad --rate '%s' (1 to 10000 fps)",
                                           optarg);
            break;
        case 'R': c->raw_path = optarg; break;
        case 'y': c->sync = 1; break;
        case 'f': c->force = 1; break;
        case 'q': c->quiet = 1; break;
        case 'h': fputs(usage, stdout); return -1;
        case ':':
            return pnb_cli_usage_error("record", usage, "option '%s' needs a value",
                                       argv[optind - 1]);
        default:
            return pnb_cli_usage_error("record", usage, "unknown option '%s'",
                                       argv[optind - 1]);
        }
    }
    if (optind != argc)
        return pnb_cli_usage_error("record", usage, "unexpected argument '%s'", argv[optind]);
    if (pnb_parse_hostport(c->upstream, c->host, sizeof c->host, &c->port) != 0)
        return pnb_cli_usage_error("record", usage, "bad --upstream '%s' (expected HOST:PORT)",
                                   c->upstream);
    if (!c->out_path || !*c->out_path)
        return pnb_cli_usage_error("record", usage, "missing -o OUT.bvh");
    if (c->raw_path && (!*c->raw_path || strcmp(c->raw_path, c->out_path) == 0))
        return pnb_cli_usage_error("record", usage, "--raw needs a file other than the output");
    return 0;
}

static int setup(rec_cmd *c)
{
    pnb_err err = {{0}};
    char sidecar[4096];
    if (pnb_recorder_sidecar_for(c->out_path, sidecar, sizeof sidecar) != 0)
        return pnb_cli_fail("record", "output path too long");
    if (refuse_existing(c->out_path, c->force) || refuse_existing(sidecar, c->force) ||
        refuse_existing(c->raw_path, c->force))
        return PNB_EXIT_FAIL;
    c->dec = pnb_axis_decoder_create(NULL, &err);
    if (!c->dec) return pnb_cli_fail("record", "%s", err.msg);
    if (c->raw_path && net_rawcap_writer_open(&c->raw, c->raw_path, &err) != 0)
        return pnb_cli_fail("record", "%s", err.msg);
    return 0;
}

int pnb_cmd_record(int argc, char **argv)
{
    rec_cmd *c = calloc(1, sizeof *c);
    if (!c) return pnb_cli_fail("record", "out of memory");
    c->upstream = "127.0.0.1:7001";
    c->skel_arg = "pn";
    c->backoff_ms = BACKOFF_MIN_MS;
    int rc = parse_args(c, argc, argv);
    if (rc == 0) rc = load_base(c);
    if (rc == 0) rc = setup(c);
    if (rc != 0) {
        pnb_skeleton_free(&c->base);
        pnb_axis_decoder_destroy(c->dec);
        free(c);
        return rc < 0 ? PNB_EXIT_OK : rc;
    }
    /* A write error must come back as an errno, not kill the process:
     * SIGXFSZ (file size limit) and SIGPIPE are ignored. */
    signal(SIGPIPE, SIG_IGN);
    signal(SIGXFSZ, SIG_IGN);
    c->tty = isatty(STDERR_FILENO);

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
    do_connect(c);
    uv_run(&loop, UV_RUN_DEFAULT);
    clear_status(c);
    rc = c->exit_code;
    if (uv_loop_close(&loop) != 0) rc = pnb_cli_fail("record", "internal: handles left open");
    pnb_axis_decoder_destroy(c->dec);
    pnb_skeleton_free(&c->base);
    pnb_skeleton_free(&c->skel);
    free(c->arr_ns);
    free(c);
    return rc;
}
