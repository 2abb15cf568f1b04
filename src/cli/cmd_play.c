/* pnbridge play: an Axis Neuron stand-in.  A TCP server that broadcasts a
 * BVH file (or several, one avatar each), or replays a raw capture, in real
 * time.
 *
 * Timing: tick k (one frame per avatar) leaves at t0 + k * period on the
 * monotonic clock, with period = 1 / (rate * speed).  The ticker wakes at
 * that absolute deadline, every due tick is sent and it is re-armed for the
 * next one, so wakeup jitter never accumulates into drift.  If the process
 * falls more than LAG_SKIP_NS behind (it was stopped, the machine froze),
 * it skips to the newest due tick rather than bursting stale frames.
 *
 * The stream runs whether or not anyone is connected, as Axis's does; a
 * client joins the take where it is.  FrameIndex (current binary header)
 * counts the ticks emitted since the start, +1 per frame of an avatar.
 */
#include <getopt.h>
#include <signal.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <uv.h>

#include "src/cli/commands.h"
#include "net/rawcap.h"
#include "net/tcpserver.h"
#include "net/ticker.h"
#include "src/axis/axis.h"
#include "src/bvh/bvh.h"
#include "src/cli/cli.h"
#include "src/bvh/skeleton.h"

#define MAX_AVATARS 16
#define LAG_SKIP_NS 250000000ull     /* behind by more: skip to the newest tick */
#define FLUSH_MS 2000u               /* end of take: time to drain client queues */

static const char usage[] =
    "Usage: pnbridge play [OPTIONS] FILE.bvh\n"
    "       pnbridge play [OPTIONS] --raw CAPTURE.bin\n"
    "\n"
    "Streams FILE.bvh in real time like Axis Neuron's BVH broadcast: a TCP server\n"
    "that sends every frame to every connected client, whether or not anyone is\n"
    "connected (a client joins the take where it is).  The file must have the\n"
    "Perception Neuron skeleton with a wire layout (180 or 354 values).  It plays\n"
    "at the file's true rate (Frame Time 0.008 is 120 fps) and, without --loop,\n"
    "closes the clients and exits 0 after the last frame.\n"
    "\n"
    "Options:\n"
    "  --bind HOST          address to listen on (default 127.0.0.1)\n"
    "  --port N             TCP port, 0 for any free one (default 7001)\n"
    "  --format F           text, binary or binary-old (default text)\n"
    "  --loop               start again at the end, for ever\n"
    "  --speed X            play X times as fast, 0.01 to 100 (default 1)\n"
    "  --rate FPS           play at FPS instead of the file's rate (needed when\n"
    "                       Frame Time is 0); --speed applies on top\n"
    "  --avatar NAME        avatar name, at most 31 bytes, no spaces; give it once\n"
    "                       per file with --multi (default AvatarNN, NN = index)\n"
    "  --index N            avatar index of the first file (default 0); further\n"
    "                       files get N+1, N+2, ...\n"
    "  --displacement M     auto: send the file's channels as they are;\n"
    "                       on: every bone gets a position (the file's, else its\n"
    "                       OFFSET), 180 values become 354;\n"
    "                       off: only the root keeps its position, 354 become 180\n"
    "  --reference          put 6 reference values in front of each frame: the\n"
    "                       root's position (cm) and rotation (deg), as sent, of\n"
    "                       the file's first frame (WithReference = 1)\n"
    "  --multi FILE2        one more avatar from FILE2 (repeatable, same rate):\n"
    "                       each tick sends one frame per avatar; a shorter file\n"
    "                       holds its last frame until the longest one ends\n"
    "  --raw CAPTURE.bin    replay the bytes of a `record --raw` capture with\n"
    "                       their original timing (scaled by --speed) instead of\n"
    "                       a BVH; --loop repeats it\n"
    "  --decimals N         text: decimals per value, 0 to 9 (default: as many as\n"
    "                       the file's values need to read back exactly, at most 9)\n"
    "  --timer T            auto, timerfd or uv: the wakeup clock (default auto)\n"
    "  --verbose            log one line per event to stderr\n"
    "  -h, --help           show this help\n"
    "\n"
    "A client that cannot keep up never delays the others: it has one write in\n"
    "flight and up to 1 MiB queued; beyond that its oldest whole frames are\n"
    "dropped (a raw replay closes it instead, since it cannot cut frames).\n"
    "SIGINT or SIGTERM stops the stream and exits 0.\n";

typedef enum disp_mode { DISP_AUTO = 0, DISP_ON, DISP_OFF } disp_mode;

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
    int verbose, looping, stopping, exit_code;
    double speed;
    /* BVH mode */
    avatar av[MAX_AVATARS];
    int nav;
    int length;               /* ticks in one pass: the longest file's frames */
    pnb_axis_encoder enc;
    uint8_t *buf;             /* one tick's encoded frames, (buf_cap) */
    size_t buf_cap;
    uint64_t t0, k;           /* schedule origin (ns) and the next tick */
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
static int avatar_layout(avatar *a, disp_mode mode, int with_ref, pnb_err *err)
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
        if (mode == DISP_ON && np == 0) {
            /* A bone without position channels sits at its OFFSET. */
            for (int axis = 0; axis < 3; axis++) {
                o->ch[o->nch++] = (uint8_t)(PNB_CH_XPOS + axis);
                a->src[n] = -1;
                a->konst[n++] = (float)j->offset[axis];
            }
        }
        for (int c = 0; c < j->nch; c++) {
            int is_pos = j->ch[c] <= PNB_CH_ZPOS;
            if (mode == DISP_OFF && is_pos && i != 0) continue;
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

/* Encodes tick k (one frame per avatar) and broadcasts it as one message,
 * so that a slow client's drops always remove whole ticks. */
static void send_tick(player *p, uint64_t k)
{
    uint32_t fi = p->frame_counter++;
    if (net_tcpserver_nclients(p->srv) == 0) return; /* nobody to encode for */
    uint64_t pos = p->looping ? k % (uint64_t)p->length : k;
    size_t len = 0;
    for (int i = 0; i < p->nav; i++) {
        avatar *a = &p->av[i];
        int f = pos < (uint64_t)a->m.nframes ? (int)pos : a->m.nframes - 1;
        pnb_axis_frame fr;
        avatar_frame(a, f, &fr);
        p->enc.frame_index = fi;
        long n = pnb_axis_encode(&p->enc, &fr, p->buf + len, p->buf_cap - len);
        if (n < 0) { /* cannot happen: buf_cap is the sum of the bounds */
            plog(p, "frame %llu of avatar %s did not encode", (unsigned long long)k, a->name);
            return;
        }
        len += (size_t)n;
    }
    if (net_tcpserver_broadcast(p->srv, p->buf, len) != 0) plog(p, "out of memory: tick dropped");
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
        }
    }
    while ((d = tick_deadline(p, p->k)) <= now) {
        uint64_t late = now - d;
        p->late_sum_ns += late;
        if (late > p->late_max_ns) p->late_max_ns = late;
        if (p->looping && p->k > 0 && p->k % (uint64_t)p->length == 0) {
            p->passes++;
            plog(p, "looping: pass %llu", (unsigned long long)p->passes + 1);
        }
        send_tick(p, p->k);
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
        p->exit_code = PNB_EXIT_FAIL;
        player_stop(p, 0);
    }
}

/* ---- raw replay ------------------------------------------------------- */

/* Reads the next record into p->raw_*; at the end of the file with --loop
 * goes round again.  Returns 1 when a record waits, 0 at the end, -1 on a
 * read error (printed). */
static int raw_advance(player *p)
{
    pnb_err err = {{0}};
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
            p->exit_code = PNB_EXIT_FAIL;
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
        p->exit_code = PNB_EXIT_FAIL;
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

/* ---- signals and the command ------------------------------------------ */

static void on_signal(uv_signal_t *h, int signum)
{
    player *p = h->data;
    plog(p, "%s: stopping", signum == SIGINT ? "SIGINT" : "SIGTERM");
    player_stop(p, 0);
}

/* A name every format can carry: text frames split on whitespace and end
 * at "||", so neither may appear, nor may the name start with '|'. */
static int valid_avatar_name(const char *s)
{
    size_t n = strlen(s);
    if (n == 0 || n >= PNB_AXIS_NAME_MAX || s[0] == '|') return 0;
    for (size_t i = 0; i < n; i++)
        if ((unsigned char)s[i] <= ' ' || (unsigned char)s[i] == 127) return 0;
    return 1;
}

typedef struct play_opts {
    const char *host;
    long port;
    int format, looping, with_ref, verbose, decimals, has_decimals;
    double speed, rate;
    const char *names[MAX_AVATARS];
    int nnames;
    long index;
    disp_mode disp;
    const char *files[MAX_AVATARS];
    int nfiles;
    const char *raw;
    net_ticker_kind timer;
} play_opts;

/* Parses argv into o; returns -1 when it printed --help (exit 0), 0 on
 * success, or PNB_EXIT_USAGE after printing the usage error. */
static int parse_args(int argc, char **argv, play_opts *o)
{
    static const struct option opts[] = {
        {"bind", required_argument, NULL, 'b'},
        {"port", required_argument, NULL, 'p'},
        {"format", required_argument, NULL, 'f'},
        {"loop", no_argument, NULL, 'l'},
        {"speed", required_argument, NULL, 's'},
        {"rate", required_argument, NULL, 'r'},
        {"avatar", required_argument, NULL, 'a'},
        {"index", required_argument, NULL, 'i'},
        {"displacement", required_argument, NULL, 'd'},
        {"reference", no_argument, NULL, 'R'},
        {"multi", required_argument, NULL, 'm'},
        {"raw", required_argument, NULL, 'w'},
        {"decimals", required_argument, NULL, 'g'},
        {"timer", required_argument, NULL, 't'},
        {"verbose", no_argument, NULL, 'v'},
        {"help", no_argument, NULL, 'h'},
        {NULL, 0, NULL, 0},
    };
    int c;
    long v;
    o->files[o->nfiles++] = NULL; /* slot 0: the positional FILE */
    while ((c = getopt_long(argc, argv, "h", opts, NULL)) != -1) {
        switch (c) {
        case 'b': o->host = optarg; break;
        case 'p':
            if (pnb_parse_int(optarg, 0, 65535, &o->port) != 0)
                return pnb_cli_usage_error("play", usage, "--port must be 0 to 65535, not '%s'",
                                           optarg);
            break;
        case 'f':
            o->format = pnb_axis_format_from_name(optarg);
            if (o->format < 0)
                return pnb_cli_usage_error("play", usage,
                                           "--format must be text, binary or binary-old, "
                                           "not '%s'", optarg);
            break;
        case 'l': o->looping = 1; break;
        case 's':
            if (pnb_parse_double(optarg, 0.01, 100, &o->speed) != 0)
                return pnb_cli_usage_error("play", usage,
                                           "--speed must be 0.01 to 100, not '%s'", optarg);
            break;
        case 'r':
            if (pnb_parse_double(optarg, 0.1, 10000, &o->rate) != 0)
                return pnb_cli_usage_error("play", usage,
                                           "--rate must be 0.1 to 10000 fps, not '%s'", optarg);
            break;
        case 'a':
            if (!valid_avatar_name(optarg))
                return pnb_cli_usage_error("play", usage,
                                           "--avatar must be 1 to 31 bytes without spaces "
                                           "or a leading '|', not '%s'", optarg);
            if (o->nnames == MAX_AVATARS)
                return pnb_cli_usage_error("play", usage, "at most %d --avatar names",
                                           MAX_AVATARS);
            o->names[o->nnames++] = optarg;
            break;
        case 'i':
            if (pnb_parse_int(optarg, 0, 1000000, &o->index) != 0)
                return pnb_cli_usage_error("play", usage,
                                           "--index must be 0 to 1000000, not '%s'", optarg);
            break;
        case 'd':
            if (strcmp(optarg, "auto") == 0) o->disp = DISP_AUTO;
            else if (strcmp(optarg, "on") == 0) o->disp = DISP_ON;
            else if (strcmp(optarg, "off") == 0) o->disp = DISP_OFF;
            else return pnb_cli_usage_error("play", usage,
                                            "--displacement must be auto, on or off, not '%s'",
                                            optarg);
            break;
        case 'R': o->with_ref = 1; break;
        case 'm':
            if (o->nfiles == MAX_AVATARS)
                return pnb_cli_usage_error("play", usage, "at most %d avatars", MAX_AVATARS);
            o->files[o->nfiles++] = optarg;
            break;
        case 'w': o->raw = optarg; break;
        case 'g':
            if (pnb_parse_int(optarg, 0, PNB_AXIS_MAX_DECIMALS, &v) != 0)
                return pnb_cli_usage_error("play", usage, "--decimals must be 0 to %d, not '%s'",
                                           PNB_AXIS_MAX_DECIMALS, optarg);
            o->decimals = (int)v;
            o->has_decimals = 1;
            break;
        case 't':
            if (strcmp(optarg, "auto") == 0) o->timer = NET_TICKER_AUTO;
            else if (strcmp(optarg, "timerfd") == 0) o->timer = NET_TICKER_TIMERFD;
            else if (strcmp(optarg, "uv") == 0) o->timer = NET_TICKER_UVTIMER;
            else return pnb_cli_usage_error("play", usage,
                                            "--timer must be auto, timerfd or uv, not '%s'",
                                            optarg);
            break;
        case 'v': o->verbose = 1; break;
        case 'h': fputs(usage, stdout); return -1;
        default:
            return pnb_cli_usage_error("play", usage, "unknown or incomplete option '%s'",
                                       argv[optind - 1]);
        }
    }
    if (o->raw) {
        if (optind != argc)
            return pnb_cli_usage_error("play", usage, "--raw takes no FILE.bvh");
        if (o->nfiles > 1 || o->nnames || o->with_ref || o->disp != DISP_AUTO || o->rate > 0 ||
            o->format != PNB_AXIS_TEXT || o->has_decimals || o->index)
            return pnb_cli_usage_error("play", usage,
                                       "--raw replays bytes as they are: it takes no --multi, "
                                       "--avatar, --index, --format, --displacement, "
                                       "--reference, --rate or --decimals");
        o->nfiles = 0;
        return 0;
    }
    if (optind + 1 != argc)
        return pnb_cli_usage_error("play", usage, optind == argc ? "missing FILE.bvh"
                                                                 : "expected one FILE.bvh");
    o->files[0] = argv[optind];
    if (o->nnames > o->nfiles)
        return pnb_cli_usage_error("play", usage, "%d --avatar names for %d files", o->nnames,
                                   o->nfiles);
    for (int i = 0; i < o->nnames; i++)
        for (int j = 0; j < i; j++)
            if (strcmp(o->names[i], o->names[j]) == 0)
                return pnb_cli_usage_error("play", usage, "avatar name '%s' given twice",
                                           o->names[i]);
    return 0;
}

/* Loads the files into p's avatars and sizes the tick buffer. */
static int setup_bvh(player *p, const play_opts *o, pnb_err *err)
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

static void startup_line(player *p, const play_opts *o)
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
            p->length, rate, pnb_axis_format_name((pnb_axis_format)o->format), values, extra,
            net_tcpserver_address(p->srv));
}

int pnb_cmd_play(int argc, char **argv)
{
    play_opts o;
    memset(&o, 0, sizeof o);
    o.host = "127.0.0.1";
    o.port = 7001;
    o.speed = 1;
    o.format = PNB_AXIS_TEXT;
    int rc = parse_args(argc, argv, &o);
    if (rc < 0) return PNB_EXIT_OK;
    if (rc != 0) return rc;

    player *p = calloc(1, sizeof *p);
    if (!p) return pnb_cli_fail("play", "out of memory");
    p->verbose = o.verbose;
    p->looping = o.looping;
    p->speed = o.speed;
    p->raw_path = o.raw;
    pnb_axis_encoder_init(&p->enc, (pnb_axis_format)o.format);

    pnb_err err = {{0}};
    int loop_open = 0;
    rc = p->raw_path ? raw_open(p, &err) : setup_bvh(p, &o, &err);
    if (rc != 0) goto fail;

    /* A client that vanishes must not kill the stream with SIGPIPE. */
    signal(SIGPIPE, SIG_IGN);
    if (uv_loop_init(&p->loop) != 0) {
        pnb_err_set(&err, "cannot start the event loop");
        goto fail;
    }
    loop_open = 1;
    net_tcpserver_opts so = {
        .host = o.host,
        .port = (int)o.port,
        .pending_cap = NET_TCPSERVER_DEFAULT_CAP,
        .overflow = p->raw_path ? NET_OVERFLOW_CLOSE : NET_OVERFLOW_DROP_OLDEST,
        .max_clients = 0,
        .log = o.verbose ? server_log : NULL,
        .log_user = p,
    };
    if (net_tcpserver_start(&p->loop, &so, &p->srv, &err) != 0) goto fail;
    p->ticker.data = p;
    if (net_ticker_init(&p->loop, &p->ticker, o.timer,
                        p->raw_path ? on_raw_tick : on_tick, &err) != 0) {
        net_tcpserver_close(p->srv, 0, NULL, NULL);
        p->srv = NULL;
        goto fail;
    }
    uv_signal_init(&p->loop, &p->sig_int);
    uv_signal_init(&p->loop, &p->sig_term);
    p->sig_int.data = p->sig_term.data = p;
    uv_signal_start(&p->sig_int, on_signal, SIGINT);
    uv_signal_start(&p->sig_term, on_signal, SIGTERM);

    startup_line(p, &o);
    plog(p, "timer: %s", net_ticker_kind_name(p->ticker.kind));
    if (!p->raw_path && p->enc.format == PNB_AXIS_TEXT)
        plog(p, "text values with %d decimals", p->enc.decimals);
    p->t0 = uv_hrtime();
    if (p->raw_path) {
        if (raw_advance(p) <= 0) {
            p->exit_code = PNB_EXIT_FAIL;
            player_stop(p, 0);
        } else {
            net_ticker_arm(&p->ticker, p->t0 + p->raw_t);
        }
    } else {
        net_ticker_arm(&p->ticker, p->t0);
    }
    uv_run(&p->loop, UV_RUN_DEFAULT);
    rc = uv_loop_close(&p->loop);
    loop_open = 0;
    int code = p->exit_code;
    if (rc != 0 && code == PNB_EXIT_OK)
        code = pnb_cli_fail("play", "handles left open at exit: %s", uv_strerror(rc));
    for (int i = 0; i < p->nav; i++) avatar_free(&p->av[i]);
    net_rawcap_reader_close(&p->raw);
    free(p->buf);
    free(p);
    return code;

fail:
    if (loop_open) {
        /* Let handles that failed half-way finish closing. */
        uv_run(&p->loop, UV_RUN_DEFAULT);
        uv_loop_close(&p->loop);
    }
    for (int i = 0; i < p->nav; i++) avatar_free(&p->av[i]);
    net_rawcap_reader_close(&p->raw);
    free(p->buf);
    free(p);
    return pnb_cli_fail("play", "%s", err.msg);
}
