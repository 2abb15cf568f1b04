/* The bridge daemon: wires upstream, ring, fan-out, recorder, control and
 * HTTP onto one libuv loop, and answers the status questions. */
#include "net/bridge.h"

#include <errno.h>
#include <signal.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <time.h>

#include "net/control.h"
#include "net/daemon.h"
#include "net/fanout.h"
#include "net/fdlimit.h"
#include "net/http.h"
#include "net/osc.h"
#include "net/nats.h"
#include "net/splicer.h"
#include "net/udp.h"
#include "net/upstream.h"
#include "net/viewer.h"
#include "src/splice/recorder.h"
#include "src/splice/ring.h"
#include "src/bvh/skeleton.h"

#define MAX_AVATARS 8
#define RING_MAX_RATE 120.0   /* the ring is sized for the fastest Axis rate */
#define POLL_MS 25            /* how soon a recorder's write error or end is seen */
#define MAX_CLOSING 4         /* recordings whose writer may still be finishing */
#define RATE_WINDOW_NS 2000000000ull /* a recording's rate: the last 2 s of arrivals */
#define RATE_WINDOW_FRAMES 256

typedef struct avatar_info {
    int index;                /* the last index the wire gave */
    char id[PNB_AXIS_NAME_MAX]; /* its word IDX (text "mock_ID"), or "" */
    int nvalues;
    int with_disp, with_reference;
    pnb_axis_format format;
    uint64_t frames;
    uint64_t last_ns;         /* its last upstream frame: it expires after a silence */
    /* The output stream (after the splicer). */
    pnb_axis_frame last;      /* the last frame published: name, index, flags */
    uint32_t next_index;      /* FrameIndex of the next output frame */
    int published;            /* 1 once a frame went out */
} avatar_info;

typedef struct recording {
    pnb_recorder *rec;
    char path[PNB_PATH_MAX];
    char avatar[PNB_RING_NAME_MAX];
    int nvalues;              /* wire values expected per frame */
    int skip;                 /* leading reference floats dropped */
    long long dropped_layout; /* frames of another layout, left out */
    long long dropping;       /* frames the full queue dropped in a row */
} recording;

/* A recording that has ended for the loop while its writer thread still
 * writes what was queued (a slow disk must not hold the loop at stop). */
typedef struct closing_rec {
    pnb_recorder *rec;
    char path[PNB_PATH_MAX];
    const char *why;          /* static */
    int failed;               /* its write error was logged already */
} closing_rec;

struct net_bridge {
    uv_loop_t loop;
    pnb_config cfg;
    net_bridge_stats stats;
    net_upstream *up;
    net_fanout *fan;
    net_udp_out *udp;         /* --send destinations, or NULL */
    net_osc *osc;             /* --osc destinations, or NULL */
    net_nats *pub;            /* --publish, or NULL */
    net_nats *nsub;           /* a nats:// upstream's subscription, or NULL */
    net_control *ctl;
    net_http *http;
    net_splicer *splice;
    pnb_ring *ring;
    avatar_info avatars[MAX_AVATARS];
    recording recs;           /* recs.rec != NULL while recording */
    struct rec_open *opening; /* a recording being opened on the thread pool, or NULL */
    closing_rec closing[MAX_CLOSING];
    int nclosing;
    uv_signal_t sigint, sigterm;
    uv_signal_t keep[3];      /* SIGHUP, SIGUSR1, SIGUSR2: handled, not fatal */
    uv_timer_t poll;
    /* Avatars: forgotten after cfg.avatar_expire_ms of silence; at most
     * cfg.avatar_new_per_s new names a second. */
    uint64_t avatars_expired, avatars_refused;
    uint64_t new_since_ns, refused_logged_ns;
    int new_in_second;
    uint64_t started_ns;
    int stopping;
    int pending;              /* modules still closing */
    int signals_open;
    net_daemon_hooks hooks;
};

/* ---- logging -------------------------------------------------------------- */

static void vlog(const pnb_config *cfg, pnb_log_level level, const char *fmt, va_list ap)
    PNB_PRINTF(3, 0);
static void vlog(const pnb_config *cfg, pnb_log_level level, const char *fmt, va_list ap)
{
    if (level > cfg->log_level) return;
    static const char *tags[] = {"error", "warn", "info", "debug"};
    struct timespec ts;
    struct tm tm;
    char when[32];
    clock_gettime(CLOCK_REALTIME, &ts);
    gmtime_r(&ts.tv_sec, &tm);
    strftime(when, sizeof when, "%Y-%m-%dT%H:%M:%S", &tm);
    char msg[1024];
    vsnprintf(msg, sizeof msg, fmt, ap);
    fprintf(stderr, "%s.%03ldZ %s %s\n", when, ts.tv_nsec / 1000000L, tags[level], msg);
}

void net_bridge_log(net_bridge *b, pnb_log_level level, const char *fmt, ...)
{
    va_list ap;
    va_start(ap, fmt);
    vlog(&b->cfg, level, fmt, ap);
    va_end(ap);
}

/* The logger handed to the modules that do not know the bridge. */
static void bridge_log_line(void *user, pnb_log_level level, const char *msg)
{
    net_bridge_log(user, level, "%s", msg);
}

/* ---- accessors ------------------------------------------------------------ */

uv_loop_t *net_bridge_loop(net_bridge *b) { return &b->loop; }
const pnb_config *net_bridge_config(const net_bridge *b) { return &b->cfg; }

static void sync_decoder_stats(net_bridge *b)
{
    if (!b->up) return;
    const pnb_axis_stats *d = net_upstream_decoder_stats(b->up);
    b->stats.decode_errors = d->rejected_frames + d->oversize;
    b->stats.skipped_bytes = d->skipped_bytes;
    b->stats.invalid_frames = d->invalid_frames;
}

const net_bridge_stats *net_bridge_get_stats(net_bridge *b)
{
    sync_decoder_stats(b);
    return &b->stats;
}

/* ---- recording ------------------------------------------------------------ */

/* Frees a recording whose writer has ended, with its last log line. */
static void record_reap(net_bridge *b, closing_rec *c)
{
    pnb_err err = {0};
    long long frames = pnb_recorder_get_stats(c->rec)->frames_on_disk;
    int rc = pnb_recorder_close(c->rec, &err);
    c->rec = NULL;
    if (rc != 0 && !c->failed)
        net_bridge_log(b, PNB_LOG_ERROR, "recording %s: %s", c->path, err.msg);
    else if (rc == 0)
        net_bridge_log(b, PNB_LOG_INFO, "recording %s finished (%s): %lld frames", c->path,
                       c->why, frames);
}

/* Reaps the recordings whose writers are done; all of them, waiting for
 * each, when wait is set (the bridge is stopping). */
static void record_reap_done(net_bridge *b, int wait)
{
    int k = 0;
    for (int i = 0; i < b->nclosing; i++) {
        if (wait || pnb_recorder_finished(b->closing[i].rec))
            record_reap(b, &b->closing[i]);
        else
            b->closing[k++] = b->closing[i];
    }
    b->nclosing = k;
}

/* Ends the recording for the loop: its writer finishes the file on its own
 * thread and the poll timer reaps it.  failure: the write error that
 * stopped it (logged here, once), or NULL. */
static void record_end(net_bridge *b, const char *why, const char *failure)
{
    if (!b->recs.rec) return;
    if (b->recs.dropped_layout)
        pnb_recorder_note(b->recs.rec, "frames_dropped_other_layout",
                          (double)b->recs.dropped_layout, NULL);
    if (failure)
        net_bridge_log(b, PNB_LOG_ERROR, "recording %s stopped: %s", b->recs.path, failure);
    pnb_recorder_finish(b->recs.rec);
    if (b->nclosing == MAX_CLOSING) record_reap(b, &b->closing[--b->nclosing]);
    closing_rec *c = &b->closing[b->nclosing++];
    c->rec = b->recs.rec;
    c->why = why;
    c->failed = failure != NULL;
    snprintf(c->path, sizeof c->path, "%s", b->recs.path);
    b->recs.rec = NULL;
    if (b->stopping) record_reap_done(b, 1);
}

static void record_finish(net_bridge *b, const char *why) { record_end(b, why, NULL); }

static void record_frame(net_bridge *b, const char *name, const pnb_axis_frame *f,
                         uint64_t now)
{
    recording *r = &b->recs;
    if (!r->rec || strcmp(r->avatar, name) != 0) return;
    if (f->nvalues != r->nvalues) {
        r->dropped_layout++;
        return;
    }
    pnb_err err = {0};
    int rc = pnb_recorder_append(r->rec, f->values + r->skip, (int64_t)now, &err);
    if (rc == -1) {
        record_end(b, "write error", err.msg);
        return;
    }
    /* One line when the disk falls behind and one when it catches up; the
     * sidecar lists each gap. */
    if (rc == 1 && r->dropping++ == 0)
        net_bridge_log(b, PNB_LOG_WARN, "recording %s: the disk falls behind; dropping frames "
                                        "(listed as gaps in the sidecar)", r->path);
    if (rc == 0 && r->dropping) {
        net_bridge_log(b, PNB_LOG_WARN, "recording %s: the disk caught up after %lld frames "
                                        "dropped", r->path, r->dropping);
        r->dropping = 0;
    }
}

/* A frame upstream sent for the recorded avatar that the decoder dropped
 * (NaN, infinity): the recording marks the gap. */
static void on_invalid(void *user, const char *avatar_name, uint64_t now)
{
    net_bridge *b = user;
    if (b->recs.rec && strcmp(b->recs.avatar, avatar_name) == 0)
        pnb_recorder_invalid(b->recs.rec, (int64_t)now);
}

/* A control-channel path must stay inside record_dir: relative, no "..". */
static int path_is_safe(const char *p)
{
    if (!p[0] || p[0] == '/') return 0;
    const char *s = p;
    while (*s) {
        const char *e = strchr(s, '/');
        size_t n = e ? (size_t)(e - s) : strlen(s);
        if (n == 0 || (n == 2 && s[0] == '.' && s[1] == '.')) return 0;
        s += n;
        if (*s == '/') s++;
    }
    for (const char *c = p; *c; c++)
        if ((unsigned char)*c < 0x20 || *c == '\\') return 0;
    return 1;
}

/* The rate of avatar id for a recording that starts now: its frames of the
 * last RATE_WINDOW_NS in the ring, counted over their span (FrameIndex
 * counting where the format has one; src/splice/recorder.h).  When they
 * cannot tell (every frame read at once, on a loaded machine), the
 * upstream's smoothed frame period stands in, so that a recording is never
 * refused for it; *measured is then 0 (the sidecar says so). */
static double record_rate(net_bridge *b, int id, const avatar_info *ai, double *measured)
{
    const pnb_ring_entry *last[RATE_WINDOW_FRAMES];
    int64_t stamps[RATE_WINDOW_FRAMES];
    uint32_t index[RATE_WINDOW_FRAMES];
    int n = pnb_ring_last(b->ring, id, RATE_WINDOW_FRAMES, last);
    int k = 0;
    if (n > 0) {
        uint64_t newest = last[n - 1]->arrival_ns;
        for (int i = 0; i < n; i++) {
            if (newest - last[i]->arrival_ns > RATE_WINDOW_NS) continue;
            stamps[k] = (int64_t)last[i]->arrival_ns;
            index[k++] = last[i]->frame_index;
        }
    }
    int indexed = ai->format == PNB_AXIS_BINARY;
    double rate = pnb_recorder_estimate_rate(stamps, indexed ? index : NULL, k, measured);
    if (rate > 0) return rate;
    double period = b->up ? net_upstream_period_ns(b->up) : 0;
    double fps = period > 0 ? 1e9 / period : 60;
    rate = pnb_recorder_snap_rate(fps);
    net_bridge_log(b, PNB_LOG_WARN, "recording: %d frames in the last %.1f s cannot tell the "
                   "stream's rate; using %g fps from the upstream's frame period", k,
                   (double)RATE_WINDOW_NS * 1e-9, rate);
    *measured = 0;
    return rate;
}

/* A recording being opened: what the open needs, by value, so that it can
 * run on the thread pool while the loop goes on. */
typedef struct rec_open {
    uv_work_t req;
    net_bridge *b;
    recording r;              /* installed as b->recs once open */
    char rel[PNB_PATH_MAX];   /* the path beneath record_dir */
    char up[PNB_HOST_MAX + 16];
    pnb_skeleton skel;
    pnb_recorder_opts o;      /* its strings point into this struct or are static */
    double rate;
    pnb_err err;
    int rc;
    pnb_ctl_record_done done; /* NULL: nobody waits (forgotten) */
    void *done_arg;
} rec_open;

/* Checks a request to record and measures the rate; a rec_open ready for
 * pnb_recorder_open (freed with rec_open_free), or NULL with err. */
static rec_open *record_prepare(net_bridge *b, const char *path, const char *avatar, int force,
                                pnb_err *err)
{
    if (b->recs.rec) {
        pnb_err_set(err, "already recording to %s", b->recs.path);
        return NULL;
    }
    if (b->opening) {
        pnb_err_set(err, "a recording is being opened (%s)", b->opening->r.path);
        return NULL;
    }
    record_reap_done(b, 0);
    if (b->nclosing == MAX_CLOSING) {
        pnb_err_set(err, "%d recordings are still being written (a slow disk); try again later",
                    b->nclosing);
        return NULL;
    }
    if (!path || !path_is_safe(path)) {
        pnb_err_set(err, "path must be relative to the recording folder, without '..'");
        return NULL;
    }
    int id = -1;
    if (avatar) {
        id = pnb_ring_avatar(b->ring, avatar, 0, NULL);
        if (id < 0) {
            pnb_err_set(err, "no frames from avatar '%s' yet", avatar);
            return NULL;
        }
    } else {
        for (int i = pnb_ring_avatar_count(b->ring) - 1; i >= 0; i--)
            if (pnb_ring_avatar_name(b->ring, i)) id = i;
        if (id < 0) {
            pnb_err_set(err, "no frames from upstream yet");
            return NULL;
        }
    }
    const avatar_info *ai = &b->avatars[id];
    rec_open *w = calloc(1, sizeof *w);
    if (!w) {
        pnb_err_set(err, "out of memory");
        return NULL;
    }
    w->b = b;
    recording *r = &w->r;
    if (snprintf(r->path, sizeof r->path, "%s/%s", b->cfg.record_dir, path) >=
            (int)sizeof r->path ||
        snprintf(w->rel, sizeof w->rel, "%s", path) >= (int)sizeof w->rel) {
        free(w);
        pnb_err_set(err, "path too long");
        return NULL;
    }
    snprintf(r->avatar, sizeof r->avatar, "%s", pnb_ring_avatar_name(b->ring, id));
    r->nvalues = ai->nvalues;
    r->skip = ai->with_reference ? 6 : 0;
    pnb_skeleton base;
    if (pnb_skeleton_builtin(&base, PNB_SKEL_PN, PNB_LAYOUT_NODISP, err) != 0) {
        free(w);
        return NULL;
    }
    int rc = pnb_recorder_skeleton(&w->skel, &base, ai->with_disp, err);
    pnb_skeleton_free(&base);
    if (rc != 0) {
        free(w);
        return NULL;
    }
    if (w->skel.nchannels + r->skip != r->nvalues) {
        pnb_err_set(err, "avatar '%s' streams %d values, not a PN layout", r->avatar,
                    r->nvalues);
        pnb_skeleton_free(&w->skel);
        free(w);
        return NULL;
    }
    double measured = 0;
    w->rate = record_rate(b, id, ai, &measured);
    snprintf(w->up, sizeof w->up, "%s:%d", b->cfg.upstream.host, b->cfg.upstream.port);
    pnb_recorder_opts *o = &w->o;
    o->force = force;
    o->rate = w->rate;
    o->info.format = pnb_axis_format_name(ai->format);
    o->info.wire_values = ai->nvalues;
    o->info.with_disp = ai->with_disp;
    o->info.with_reference = ai->with_reference;
    o->info.avatar = r->avatar;
    o->info.avatar_index = ai->index;
    o->info.skeleton = "pn";
    o->info.upstream = w->up;
    o->info.rate_estimated = 1;
    o->info.rate_measured = measured;
    /* Every file of it beneath record_dir, no symlink followed: a name
     * planted there by anyone (a link out, a FIFO) is refused, not used. */
    o->beneath = b->cfg.record_dir;
    return w;
}

static void rec_open_free(rec_open *w)
{
    pnb_skeleton_free(&w->skel);
    free(w);
}

/* The opened recording becomes the bridge's (w->rc == 0); -1 with err
 * otherwise.  Frees w. */
static int record_install(net_bridge *b, rec_open *w, pnb_err *err)
{
    int rc = w->rc;
    if (rc != 0) {
        *err = w->err;
    } else {
        b->recs = w->r;
        net_bridge_log(b, PNB_LOG_INFO, "recording %s to %s at %g fps", b->recs.avatar,
                       b->recs.path, w->rate);
        /* A bridge that began stopping while the file was opened ends it
         * at once, as its stop ended the others. */
        if (b->stopping) {
            record_finish(b, "shutdown");
            record_reap_done(b, 1);
        }
    }
    rec_open_free(w);
    return rc;
}

static void record_open_now(rec_open *w)
{
    w->rc = pnb_recorder_open(&w->r.rec, w->rel, &w->skel, &w->o, &w->err);
    if (w->rc != 0) w->r.rec = NULL;
}

int net_bridge_record_start(net_bridge *b, const char *path, const char *avatar, int force,
                            pnb_err *err)
{
    rec_open *w = record_prepare(b, path, avatar, force, err);
    if (!w) return -1;
    record_open_now(w);
    return record_install(b, w, err);
}

static void on_open_work(uv_work_t *req) { record_open_now(req->data); }

static void on_open_done(uv_work_t *req, int status)
{
    rec_open *w = req->data;
    net_bridge *b = w->b;
    (void)status; /* never cancelled: the work is not queued behind others' */
    b->opening = NULL;
    pnb_ctl_record_done done = w->done;
    void *arg = w->done_arg;
    pnb_err err = {0};
    int rc = record_install(b, w, &err);
    if (done) done(arg, rc == 0 ? NULL : err.msg[0] ? err.msg : "cannot start the recording");
}

int net_bridge_record_start_later(net_bridge *b, const char *path, const char *avatar,
                                  int force, pnb_ctl_record_done done, void *done_arg,
                                  pnb_err *err)
{
    rec_open *w = record_prepare(b, path, avatar, force, err);
    if (!w) return -1;
    w->done = done;
    w->done_arg = done_arg;
    w->req.data = w;
    /* The open, the header and the first sidecar meet the disk: on the
     * thread pool, so a slow one never holds the frames. */
    int rc = uv_queue_work(&b->loop, &w->req, on_open_work, on_open_done);
    if (rc != 0) {
        rec_open_free(w);
        return pnb_err_set(err, "cannot open the recording off the loop: %s", uv_strerror(rc));
    }
    b->opening = w;
    return 0;
}

void net_bridge_record_forget(net_bridge *b, void *done_arg)
{
    if (b->opening && b->opening->done_arg == done_arg) b->opening->done = NULL;
}

int net_bridge_record_stop(net_bridge *b, long long *frames, pnb_err *err)
{
    if (!b->recs.rec && b->opening)
        return pnb_err_set(err, "the recording is still being opened; try again");
    if (!b->recs.rec) return pnb_err_set(err, "not recording");
    long long n = pnb_recorder_get_stats(b->recs.rec)->frames;
    record_finish(b, "stopped");
    if (frames) *frames = n;
    return 0;
}

/* ---- upstream callbacks --------------------------------------------------- */

/* One output frame to the browser viewers (net/viewer.h), only when one is
 * connected: FK on the built-in PN skeleton of the frame's layout (cached
 * by the viewer), reference floats skipped.  Frames of another layout than
 * the PN skeleton's are not shown. */
static void viewer_publish(net_bridge *b, const pnb_axis_frame *f, const char *source,
                           uint64_t t_ns)
{
    if (!net_viewer_wanted(b->http)) return;
    net_viewer_fk fk;
    if (net_viewer_pn_fk(b->http, f->with_disp, &fk) != 0) return;
    int skip = f->with_reference ? 6 : 0;
    if (f->nvalues - skip != fk.skel->nchannels) return;
    pnb_fk(fk.skel, f->values + skip, fk.pos, fk.rot);
    net_viewer_frame(b->http, f->avatar_name, fk.pos, fk.parents, fk.skel->njoints, source,
                     t_ns);
}

/* Publishes one output frame of avatar id.  A relay: upstream's own frame
 * goes out in its own bytes with its own FrameIndex, whatever that index
 * does (a loop back to 0, a repeat, a skip).  A frame the splicer made or
 * changed is re-encoded with the index after the last one sent for the
 * avatar, so what the splicer makes continues from the live index. */
static void publish_out(net_bridge *b, int id, const pnb_axis_frame *f, const float *values,
                        int same, pnb_splice_state st, uint64_t now)
{
    pnb_axis_frame o = *f;
    avatar_info *ai = id >= 0 && id < MAX_AVATARS ? &b->avatars[id] : NULL;
    if (!same) {
        o.values = values;
        o.raw = NULL;
        o.raw_len = 0;
        if (ai && ai->published) o.frame_index = ai->next_index;
    }
    if (ai) {
        ai->next_index = o.frame_index + 1;
        ai->published = 1;
        ai->last = o;
        ai->last.values = NULL;
        ai->last.raw = NULL;
        ai->last.raw_len = 0;
    }
    record_frame(b, o.avatar_name, &o, now);
    net_fanout_publish(b->fan, &o, now);
    if (b->udp) net_udp_out_send(b->udp, &o);
    if (b->osc) net_osc_send(b->osc, &o, now);
    viewer_publish(b, &o, pnb_splice_source_name(st), now);
    char ev[512];
    while (net_splicer_next_event(b->splice, ev, sizeof ev)) {
        net_viewer_event(b->http, ev);
        if (b->pub) net_nats_event(b->pub, ev);
    }
}

/* A frame the splicer made without input (upstream silent). */
static void on_tick_frame(void *user, int id, const float *values, int nvalues,
                          pnb_splice_state st, uint64_t now)
{
    net_bridge *b = user;
    if (id < 0 || id >= MAX_AVATARS || !b->avatars[id].published || b->stopping) return;
    pnb_axis_frame o = b->avatars[id].last;
    o.values = values;
    o.nvalues = nvalues;
    publish_out(b, id, &o, values, 0, st, now);
}

/* A slot for a name not yet in the table, under the cap on new names a
 * second: the id, -1 when the table is full (the frame goes out without
 * splicing, as before), or -2 when the cap refuses it (dropped, counted,
 * logged at most once a second). */
static int admit_avatar(net_bridge *b, const char *name, uint64_t now)
{
    int cap = b->cfg.avatar_new_per_s;
    if (now - b->new_since_ns >= 1000000000ull) {
        b->new_since_ns = now;
        b->new_in_second = 0;
    }
    if (cap > 0 && b->new_in_second >= cap) {
        b->avatars_refused++;
        if (!b->refused_logged_ns || now - b->refused_logged_ns >= 1000000000ull) {
            b->refused_logged_ns = now;
            net_bridge_log(b, PNB_LOG_WARN, "avatar '%.63s' dropped: more than %d new avatars "
                           "in a second (%llu dropped frames so far)", name, cap,
                           (unsigned long long)b->avatars_refused);
        }
        return -2;
    }
    int id = pnb_ring_avatar(b->ring, name, 1, NULL);
    if (id >= 0) b->new_in_second++;
    return id;
}

/* Forgets every avatar silent for cfg.avatar_expire_ms: its ring slot, its
 * line in /status and the splicer's state, so that its place is free for
 * a new performer.  Its output had stopped hold_ms after its last frame. */
static void expire_avatars(net_bridge *b, uint64_t now)
{
    if (b->cfg.avatar_expire_ms <= 0) return;
    for (int i = 0; i < pnb_ring_avatar_count(b->ring) && i < MAX_AVATARS; i++) {
        avatar_info *ai = &b->avatars[i];
        const char *name = pnb_ring_avatar_name(b->ring, i);
        if (!name || !ai->last_ns || now < ai->last_ns ||
            (double)(now - ai->last_ns) < b->cfg.avatar_expire_ms * 1e6)
            continue;
        net_bridge_log(b, PNB_LOG_INFO, "avatar '%s' expired: silent for %.0f ms", name,
                       (double)(now - ai->last_ns) * 1e-6);
        net_splicer_forget(b->splice, i);
        pnb_ring_release(b->ring, i, NULL);
        memset(ai, 0, sizeof *ai);
        b->avatars_expired++;
    }
}

static void on_frame(void *user, const pnb_axis_frame *f, uint64_t now)
{
    net_bridge *b = user;
    b->stats.frames_in++;
    int id = pnb_ring_avatar(b->ring, f->avatar_name, 0, NULL);
    if (id < 0 && (id = admit_avatar(b, f->avatar_name, now)) == -2) return;
    const float *out = f->values;
    int same = 1;
    pnb_splice_state st = PNB_SPLICE_LIVE;
    if (id >= 0 && id < MAX_AVATARS) {
        avatar_info *ai = &b->avatars[id];
        ai->index = (int)f->avatar_index;
        memcpy(ai->id, f->avatar_id, sizeof ai->id);
        ai->nvalues = f->nvalues;
        ai->with_disp = f->with_disp;
        ai->with_reference = f->with_reference;
        ai->format = f->format;
        ai->frames++;
        ai->last_ns = now;
        pnb_ring_frame rf = {f->values, f->nvalues, (int)f->avatar_index, f->frame_index, now,
                             (uint8_t)f->format};
        pnb_ring_append(b->ring, id, &rf, NULL);
        out = net_splicer_frame(b->splice, id, pnb_ring_avatar_name(b->ring, id), f, now, &same,
                                &st);
    }
    if (out) publish_out(b, id, f, out, same, st, now);
    if (b->hooks.on_frame) b->hooks.on_frame(b->hooks.user, f, now);
}

static void on_state(void *user, net_up_state from, net_up_state to)
{
    net_bridge *b = user;
    if (to == NET_UP_UNDECODABLE) {
        char why[512];
        net_upstream_describe_undecodable(b->up, why, sizeof why);
        net_bridge_log(b, PNB_LOG_WARN, "upstream %s:%d: %s -> %s: %s", b->cfg.upstream.host,
                       b->cfg.upstream.port, net_up_state_name(from), net_up_state_name(to), why);
        return;
    }
    net_bridge_log(b, to == NET_UP_STALLED ? PNB_LOG_WARN : PNB_LOG_INFO,
                   "upstream %s:%d: %s -> %s", b->cfg.upstream.host, b->cfg.upstream.port,
                   net_up_state_name(from), net_up_state_name(to));
}

static void on_connect(void *user, uint64_t n)
{
    net_bridge *b = user;
    if (n > 1) b->stats.upstream_reconnects++;
}

/* A nats:// upstream's subscription feeds the upstream's decoder. */
static void nats_bytes(void *user, const char *data, size_t n)
{
    net_bridge *b = user;
    net_upstream_feed(b->up, data, n);
}

static void nats_link(void *user, int up)
{
    net_bridge *b = user;
    net_upstream_feed_link(b->up, up);
}

static cJSON *nats_status(void *user) { return net_bridge_status_json(user); }

static void nats_frame(void *user, const pnb_axis_frame *f, const void *bytes, size_t n)
{
    net_bridge *b = user;
    if (b->pub) net_nats_frame(b->pub, f, bytes, n);
}

/* ---- status ---------------------------------------------------------------- */

static double avatar_fps(net_bridge *b, int id, uint64_t now)
{
    /* Frames that arrived in the last second, counted back from the newest. */
    int64_t seq = pnb_ring_newest_seq(b->ring, id), oldest = pnb_ring_oldest_seq(b->ring, id);
    int n = 0;
    for (; seq >= 0 && seq >= oldest; seq--) {
        const pnb_ring_entry *e = pnb_ring_get(b->ring, id, seq);
        if (!e || now - e->arrival_ns > 1000000000ull) break;
        n++;
    }
    return n;
}

static void add_endpoint_str(cJSON *o, const char *key, const char *host, int port)
{
    char buf[PNB_HOST_MAX + 16];
    snprintf(buf, sizeof buf, strchr(host, ':') ? "[%s]:%d" : "%s:%d", host, port);
    cJSON_AddStringToObject(o, key, buf);
}

cJSON *net_bridge_status_json(net_bridge *b)
{
    uint64_t now = uv_hrtime();
    sync_decoder_stats(b);
    cJSON *o = cJSON_CreateObject();
    if (!o) return NULL;
    cJSON_AddStringToObject(o, "version", PNB_VERSION);
    cJSON_AddNumberToObject(o, "uptime_s", (double)(now - b->started_ns) * 1e-9);

    cJSON *up = cJSON_AddObjectToObject(o, "upstream");
    if (b->nsub) cJSON_AddStringToObject(up, "address", net_nats_address(b->nsub));
    else add_endpoint_str(up, "address", b->cfg.upstream.host, b->cfg.upstream.port);
    net_up_state st = b->up ? net_upstream_state(b->up) : NET_UP_DISCONNECTED;
    cJSON_AddStringToObject(up, "state", net_up_state_name(st));
    if (st == NET_UP_UNDECODABLE) {
        char why[512];
        net_upstream_describe_undecodable(b->up, why, sizeof why);
        cJSON_AddStringToObject(up, "problem", why);
    }
    uint64_t last = b->up ? net_upstream_last_frame_ns(b->up) : 0;
    /* Ticks per second: each tick carries one frame per avatar, so the
     * stream's rate is its fastest avatar's, not the sum (240 for two
     * avatars at 120).  Each avatar's own rate is beside it. */
    double fps = 0;
    cJSON *afps = cJSON_CreateObject();
    for (int i = 0; i < pnb_ring_avatar_count(b->ring) && i < MAX_AVATARS; i++) {
        if (!pnb_ring_avatar_name(b->ring, i)) continue; /* expired */
        double r = avatar_fps(b, i, now);
        if (r > fps) fps = r;
        cJSON_AddNumberToObject(afps, pnb_ring_avatar_name(b->ring, i), r);
    }
    cJSON_AddNumberToObject(up, "fps", fps);
    cJSON_AddItemToObject(up, "avatar_fps", afps);
    if (last) cJSON_AddNumberToObject(up, "last_frame_age_ms", (double)(now - last) * 1e-6);
    else cJSON_AddNullToObject(up, "last_frame_age_ms");
    cJSON_AddStringToObject(up, "format", pnb_axis_format_name(net_upstream_format(b->up)));
    cJSON_AddNumberToObject(up, "frames", (double)b->stats.frames_in);
    cJSON_AddNumberToObject(up, "reconnects", (double)b->stats.upstream_reconnects);
    cJSON_AddNumberToObject(up, "decode_errors", (double)b->stats.decode_errors);
    cJSON_AddNumberToObject(up, "invalid_frames", (double)b->stats.invalid_frames);
    cJSON_AddNumberToObject(up, "skipped_bytes", (double)b->stats.skipped_bytes);
    cJSON_AddNumberToObject(up, "avatars_expired", (double)b->avatars_expired);
    cJSON_AddNumberToObject(up, "avatar_frames_refused", (double)b->avatars_refused);

    cJSON *av = cJSON_AddArrayToObject(o, "avatars");
    for (int i = 0; i < pnb_ring_avatar_count(b->ring) && i < MAX_AVATARS; i++) {
        const avatar_info *ai = &b->avatars[i];
        if (!pnb_ring_avatar_name(b->ring, i)) continue;
        cJSON *a = cJSON_CreateObject();
        cJSON_AddStringToObject(a, "name", pnb_ring_avatar_name(b->ring, i));
        cJSON_AddNumberToObject(a, "index", ai->index);
        if (ai->id[0]) cJSON_AddStringToObject(a, "id", ai->id);
        cJSON_AddNumberToObject(a, "values", ai->nvalues);
        cJSON_AddNumberToObject(a, "frames", (double)ai->frames);
        cJSON_AddNumberToObject(a, "fps", avatar_fps(b, i, now));
        net_splicer_avatar_json(b->splice, i, a);
        cJSON_AddItemToArray(av, a);
    }
    cJSON *vw = net_viewer_status_json(b->http);
    if (vw) cJSON_AddItemToObject(o, "viewer", vw);
    cJSON *sp = net_splicer_status_json(b->splice, b->started_ns);
    if (sp) {
        /* The last transitions also at the top, where the viewer reads them. */
        cJSON *tr = cJSON_GetObjectItemCaseSensitive(sp, "transitions");
        cJSON_AddItemToObject(o, "transitions", tr ? cJSON_Duplicate(tr, 1)
                                                   : cJSON_CreateArray());
        cJSON_AddItemToObject(o, "splice", sp);
    }

    cJSON_AddItemToObject(o, "listeners", net_fanout_listeners_json(b->fan));
    cJSON_AddNumberToObject(o, "clients", net_fanout_clients(b->fan, -1));
    cJSON_AddNumberToObject(o, "frames_out", (double)b->stats.frames_out);
    if (b->udp) {
        const net_udp_out_stats *us = net_udp_out_get_stats(b->udp);
        cJSON *u = cJSON_AddObjectToObject(o, "udp_out");
        cJSON_AddNumberToObject(u, "destinations", b->cfg.nsend);
        cJSON_AddNumberToObject(u, "datagrams", (double)us->datagrams);
        cJSON_AddNumberToObject(u, "dropped", (double)us->dropped);
    }
    if (b->osc) {
        const net_osc_stats *os = net_osc_get_stats(b->osc);
        cJSON *u = cJSON_AddObjectToObject(o, "osc_out");
        cJSON_AddNumberToObject(u, "destinations", b->cfg.nosc);
        cJSON_AddNumberToObject(u, "frames", (double)os->frames);
        cJSON_AddNumberToObject(u, "datagrams", (double)os->datagrams);
        cJSON_AddNumberToObject(u, "dropped_rate", (double)os->dropped_rate);
        cJSON_AddNumberToObject(u, "dropped_send", (double)os->dropped_send);
        cJSON_AddNumberToObject(u, "skipped", (double)os->skipped);
    }
    if (b->pub) net_nats_status_json(b->pub, o, "nats_publish");
    if (b->nsub) net_nats_status_json(b->nsub, o, "nats_upstream");
    cJSON_AddNumberToObject(o, "drops", (double)b->stats.client_drops);
    cJSON *d = cJSON_AddObjectToObject(o, "disconnects");
    for (int r = 0; r < NET_DISC_NREASONS; r++)
        cJSON_AddNumberToObject(d, net_disc_reason_name((net_disc_reason)r),
                                (double)b->stats.disconnects[r]);
    if (b->recs.rec) {
        cJSON *r = cJSON_AddObjectToObject(o, "recording");
        cJSON_AddStringToObject(r, "path", b->recs.path);
        cJSON_AddStringToObject(r, "avatar", b->recs.avatar);
        const pnb_recorder_stats *rs = pnb_recorder_get_stats(b->recs.rec);
        cJSON_AddNumberToObject(r, "frames", (double)rs->frames);
        cJSON_AddNumberToObject(r, "frames_dropped", (double)rs->frames_dropped);
        cJSON_AddNumberToObject(r, "frames_invalid", (double)rs->frames_invalid);
    } else {
        cJSON_AddNullToObject(o, "recording");
    }
    char *cfg = pnb_config_to_json(&b->cfg);
    if (cfg) {
        cJSON *c = cJSON_Parse(cfg);
        if (c) cJSON_AddItemToObject(o, "config", c);
        free(cfg);
    }
    return o;
}

cJSON *net_bridge_clients_json(net_bridge *b) { return net_fanout_clients_json(b->fan); }

/* A growing text buffer for /metrics. */
typedef struct sbuf {
    char *p;
    size_t len, cap;
    int oom;
} sbuf;

static void sb_printf(sbuf *s, const char *fmt, ...) PNB_PRINTF(2, 3);
static void sb_printf(sbuf *s, const char *fmt, ...)
{
    if (s->oom) return;
    for (;;) {
        va_list ap;
        va_start(ap, fmt);
        int n = vsnprintf(s->p ? s->p + s->len : NULL, s->p ? s->cap - s->len : 0, fmt, ap);
        va_end(ap);
        if (n < 0) {
            s->oom = 1;
            return;
        }
        if (s->p && s->len + (size_t)n < s->cap) {
            s->len += (size_t)n;
            return;
        }
        size_t ncap = (s->cap ? s->cap * 2 : 4096) + (size_t)n;
        char *np = realloc(s->p, ncap);
        if (!np) {
            s->oom = 1;
            return;
        }
        s->p = np;
        s->cap = ncap;
    }
}

char *net_bridge_metrics_text(net_bridge *b)
{
    sync_decoder_stats(b);
    const net_bridge_stats *s = &b->stats;
    sbuf sb = {0};
    sb_printf(&sb, "# HELP pnb_frames_in_total Frames decoded from upstream.\n"
                   "# TYPE pnb_frames_in_total counter\npnb_frames_in_total %llu\n",
              (unsigned long long)s->frames_in);
    sb_printf(&sb, "# HELP pnb_frames_out_total Frames written to clients, summed.\n"
                   "# TYPE pnb_frames_out_total counter\npnb_frames_out_total %llu\n",
              (unsigned long long)s->frames_out);
    sb_printf(&sb, "# HELP pnb_clients Downstream clients connected.\n"
                   "# TYPE pnb_clients gauge\npnb_clients %d\n",
              net_fanout_clients(b->fan, -1));
    sb_printf(&sb, "# HELP pnb_client_drops_total Frames skipped for lagging clients.\n"
                   "# TYPE pnb_client_drops_total counter\npnb_client_drops_total %llu\n",
              (unsigned long long)s->client_drops);
    sb_printf(&sb, "# HELP pnb_client_disconnects_total Client closings by reason.\n"
                   "# TYPE pnb_client_disconnects_total counter\n");
    for (int r = 0; r < NET_DISC_NREASONS; r++)
        sb_printf(&sb, "pnb_client_disconnects_total{reason=\"%s\"} %llu\n",
                  net_disc_reason_name((net_disc_reason)r),
                  (unsigned long long)s->disconnects[r]);
    sb_printf(&sb, "# HELP pnb_upstream_state 0 disconnected, 1 connecting, 2 receiving, "
                   "3 stalled, 4 undecodable.\n# TYPE pnb_upstream_state gauge\n"
                   "pnb_upstream_state %d\n",
              (int)(b->up ? net_upstream_state(b->up) : NET_UP_DISCONNECTED));
    sb_printf(&sb, "# HELP pnb_upstream_reconnects_total Upstream connections after the "
                   "first.\n# TYPE pnb_upstream_reconnects_total counter\n"
                   "pnb_upstream_reconnects_total %llu\n",
              (unsigned long long)s->upstream_reconnects);
    sb_printf(&sb, "# HELP pnb_decode_errors_total Upstream frames rejected or skipped.\n"
                   "# TYPE pnb_decode_errors_total counter\npnb_decode_errors_total %llu\n",
              (unsigned long long)s->decode_errors);
    sb_printf(&sb, "# HELP pnb_invalid_frames_total Upstream frames dropped for a NaN, "
                   "infinite, hex or out-of-range value.\n"
                   "# TYPE pnb_invalid_frames_total counter\npnb_invalid_frames_total %llu\n",
              (unsigned long long)s->invalid_frames);
    sb_printf(&sb, "# HELP pnb_forward_latency_seconds Upstream arrival to client write.\n"
                   "# TYPE pnb_forward_latency_seconds histogram\n");
    uint64_t cum = 0;
    for (int i = 0; i < NET_LAT_NBOUNDS; i++) {
        cum += s->latency_buckets[i];
        sb_printf(&sb, "pnb_forward_latency_seconds_bucket{le=\"%g\"} %llu\n",
                  net_latency_bounds_s[i], (unsigned long long)cum);
    }
    cum += s->latency_buckets[NET_LAT_NBOUNDS];
    sb_printf(&sb, "pnb_forward_latency_seconds_bucket{le=\"+Inf\"} %llu\n",
              (unsigned long long)cum);
    sb_printf(&sb, "pnb_forward_latency_seconds_sum %.9g\n", s->latency_sum_s);
    sb_printf(&sb, "pnb_forward_latency_seconds_count %llu\n",
              (unsigned long long)s->latency_count);
    if (b->osc) {
        /* The counters of /status's osc_out, each as a Prometheus counter. */
        const net_osc_stats *os = net_osc_get_stats(b->osc);
        const struct {
            const char *name, *help;
            uint64_t v;
        } oc[] = {
            {"frames", "Frames sent to at least one OSC destination.", os->frames},
            {"datagrams", "OSC bundles sent, summed over destinations.", os->datagrams},
            {"dropped_rate", "Frames left out for a destination by its rate cap.",
             os->dropped_rate},
            {"dropped_send", "OSC datagrams the socket did not take, or not built.",
             os->dropped_send},
            {"skipped", "Frames of no Perception Neuron layout, or of one avatar too many.",
             os->skipped},
        };
        sb_printf(&sb, "# HELP pnb_osc_destinations OSC destinations.\n"
                       "# TYPE pnb_osc_destinations gauge\npnb_osc_destinations %d\n",
                  b->cfg.nosc);
        for (size_t i = 0; i < sizeof oc / sizeof oc[0]; i++)
            sb_printf(&sb, "# HELP pnb_osc_%s_total %s\n# TYPE pnb_osc_%s_total counter\n"
                           "pnb_osc_%s_total %llu\n",
                      oc[i].name, oc[i].help, oc[i].name, oc[i].name,
                      (unsigned long long)oc[i].v);
    }
    char nm[2048];
    if (b->pub && net_nats_metrics(b->pub, nm, sizeof nm)) sb_printf(&sb, "%s", nm);
    if (b->nsub && net_nats_metrics(b->nsub, nm, sizeof nm)) sb_printf(&sb, "%s", nm);
    char adm[1536];
    sb_printf(&sb, "%s", net_admission_metrics(adm, sizeof adm));
    if (sb.oom) {
        free(sb.p);
        return NULL;
    }
    return sb.p;
}

/* ---- life cycle ------------------------------------------------------------- */

static void on_module_closed(void *arg)
{
    net_bridge *b = arg;
    b->pending--;
}

static void on_handle_closed(uv_handle_t *h)
{
    net_bridge *b = h->data;
    b->pending--;
}

void net_bridge_stop(net_bridge *b)
{
    if (b->stopping) return;
    b->stopping = 1;
    net_bridge_log(b, PNB_LOG_INFO, "stopping");
    /* First, while everything can still be asked (the demo's summary). */
    if (b->hooks.on_stop) b->hooks.on_stop(b->hooks.user);
    /* Stop accepting and close clients first, then finish the recording,
     * then the rest, so no client sees a half-closed bridge. */
    if (b->fan) {
        b->pending++;
        net_fanout_close(b->fan, on_module_closed, b);
    }
    record_finish(b, "shutdown");
    record_reap_done(b, 1);
    if (b->udp) {
        b->pending++;
        net_udp_out_close(b->udp, on_module_closed, b);
        b->udp = NULL;
    }
    if (b->osc) {
        b->pending++;
        net_osc_close(b->osc, on_module_closed, b);
        b->osc = NULL;
    }
    net_nats **nats[2] = {&b->pub, &b->nsub};
    for (int i = 0; i < 2; i++) {
        if (!*nats[i]) continue;
        b->pending++;
        net_nats_close(*nats[i], on_module_closed, b);
        *nats[i] = NULL;
    }
    if (b->splice) {
        b->pending++;
        net_splicer_close(b->splice, on_module_closed, b);
        b->splice = NULL;
    }
    if (b->ctl) {
        b->pending++;
        net_control_close(b->ctl, on_module_closed, b);
    }
    if (b->http) {
        b->pending++;
        net_http_close(b->http, on_module_closed, b);
    }
    if (b->up) {
        b->pending++;
        net_upstream_close(b->up, on_module_closed, b);
    }
    uv_timer_stop(&b->poll);
    b->pending++;
    uv_close((uv_handle_t *)&b->poll, on_handle_closed);
    if (b->signals_open) {
        b->pending += 2;
        uv_close((uv_handle_t *)&b->sigint, on_handle_closed);
        uv_close((uv_handle_t *)&b->sigterm, on_handle_closed);
        for (size_t i = 0; i < PNB_ARRAY_LEN(b->keep); i++) {
            b->pending++;
            uv_close((uv_handle_t *)&b->keep[i], on_handle_closed);
        }
        b->signals_open = 0;
    }
}

static void on_signal(uv_signal_t *s, int signum)
{
    net_bridge *b = s->data;
    net_bridge_log(b, PNB_LOG_INFO, "signal %d", signum);
    net_bridge_stop(b);
}

static const int keep_signals[] = {SIGHUP, SIGUSR1, SIGUSR2};

/* One line of what an operator asks first: the upstream, the rate, the
 * clients and the recording. */
static void log_status_line(net_bridge *b)
{
    uint64_t now = uv_hrtime();
    double fps = 0;
    for (int i = 0; i < pnb_ring_avatar_count(b->ring) && i < MAX_AVATARS; i++)
        fps += avatar_fps(b, i, now);
    net_up_state st = b->up ? net_upstream_state(b->up) : NET_UP_DISCONNECTED;
    char rec[PNB_PATH_MAX + 64] = "not recording";
    if (b->recs.rec)
        snprintf(rec, sizeof rec, "recording %s (%lld frames)", b->recs.path,
                 pnb_recorder_get_stats(b->recs.rec)->frames);
    int clients = b->fan ? net_fanout_clients(b->fan, -1) : 0;
    net_bridge_log(b, PNB_LOG_INFO,
                   "status: upstream %s:%d %s, %g fps, %llu frames in, %d clients, %s",
                   b->cfg.upstream.host, b->cfg.upstream.port, net_up_state_name(st), fps,
                   (unsigned long long)b->stats.frames_in, clients, rec);
}

/* The signals a terminal, logrotate or an operator send that must not end
 * the show.  The log is stderr, so SIGHUP has no file to reopen: it
 * reloads the kata library, as the control channel's reload does (the
 * outcome is logged there). */
static void reload_on_signal(net_bridge *b)
{
    pnb_err err = {0};
    net_bridge_log(b, PNB_LOG_INFO, "SIGHUP: reloading the kata library");
    cJSON_Delete(net_splicer_reload(b->splice, &err));
}

static void on_keep_signal(uv_signal_t *s, int signum)
{
    net_bridge *b = s->data;
    if (signum == SIGUSR1)
        log_status_line(b);
    else if (signum == SIGHUP)
        reload_on_signal(b);
    else
        net_bridge_log(b, PNB_LOG_INFO, "signal %d ignored; running on", signum);
}

static void on_poll(uv_timer_t *t)
{
    net_bridge *b = t->data;
    if (b->nclosing) record_reap_done(b, 0);
    expire_avatars(b, uv_hrtime());
    if (!b->recs.rec) return;
    pnb_err err = {0};
    if (pnb_recorder_poll(b->recs.rec, (int64_t)uv_hrtime(), &err) == -1)
        record_end(b, "write error", err.msg);
}

static void close_leftover(uv_handle_t *h, void *arg)
{
    (void)arg;
    if (!uv_is_closing(h)) uv_close(h, NULL);
}

int net_daemon_run(const pnb_config *cfg, const net_daemon_hooks *hooks, pnb_err *err)
{
    net_bridge *b = calloc(1, sizeof *b);
    if (!b) return pnb_err_set(err, "out of memory");
    int rc = -1;
    b->cfg = *cfg;
    if (hooks) b->hooks = *hooks;
    b->started_ns = uv_hrtime();
    signal(SIGPIPE, SIG_IGN);
    /* A file-size limit makes the recording's write fail with EFBIG, which
     * ends that recording with an error; the signal would end everything. */
    signal(SIGXFSZ, SIG_IGN);
    if (uv_loop_init(&b->loop) != 0) {
        free(b);
        return pnb_err_set(err, "cannot start the event loop");
    }
    int capacity = (int)(cfg->ring_seconds * RING_MAX_RATE + 0.5);
    b->ring = pnb_ring_create(MAX_AVATARS, capacity, PNB_RING_DEFAULT_VALUES, err);
    if (!b->ring) goto out_loop;

    uv_timer_init(&b->loop, &b->poll);
    b->poll.data = b;
    uv_timer_start(&b->poll, on_poll, POLL_MS, POLL_MS);
    uv_signal_init(&b->loop, &b->sigint);
    uv_signal_init(&b->loop, &b->sigterm);
    b->sigint.data = b->sigterm.data = b;
    b->signals_open = 1;
    uv_signal_start(&b->sigint, on_signal, SIGINT);
    uv_signal_start(&b->sigterm, on_signal, SIGTERM);
    for (size_t i = 0; i < PNB_ARRAY_LEN(b->keep); i++) {
        uv_signal_init(&b->loop, &b->keep[i]);
        b->keep[i].data = b;
        uv_signal_start(&b->keep[i], on_keep_signal, keep_signals[i]);
    }

    net_logger lg = {bridge_log_line, b};
    net_bridge_api api = net_bridge_api_of(b);
    if (net_fanout_start(&b->fan, &b->loop, &b->cfg, &b->stats, lg, err) != 0) goto fail;
    if (net_splicer_start(&b->splice, b, &b->loop, &b->cfg, b->hooks.connector, on_tick_frame,
                          b, err) != 0) {
        b->splice = NULL;
        goto fail;
    }
    net_control_opts copts = {.token = b->cfg.control_token,
                              .auth_ms = (uint64_t)b->cfg.control_auth_ms,
                              .max_per_ip = b->cfg.control_max_per_ip};
    if (b->cfg.control.enabled &&
        net_control_start(&b->ctl, &b->loop, &api, &b->cfg.control, &copts, err) != 0) {
        b->ctl = NULL;
        goto fail;
    }
    const char *allow[PNB_CONFIG_MAX_ALLOW_HOST];
    for (int i = 0; i < b->cfg.nallow_host; i++) allow[i] = b->cfg.allow_host[i];
    net_http_opts ho = {b->cfg.control_token, allow, b->cfg.nallow_host};
    if (b->cfg.http.enabled &&
        net_http_start(&b->http, &b->loop, &api, &b->cfg.http, &ho, err) != 0) {
        b->http = NULL;
        goto fail;
    }
    net_http_set_admission(b->http, (uint64_t)b->cfg.http_head_ms, b->cfg.http_max_per_ip);
    if (b->cfg.nsend > 0 &&
        net_udp_out_start(&b->udp, &b->loop, b->cfg.send, b->cfg.nsend, err) != 0) {
        b->udp = NULL;
        goto fail;
    }
    if (b->cfg.nosc > 0 && net_osc_start(&b->osc, &b->loop, &b->cfg, err) != 0) {
        b->osc = NULL;
        goto fail;
    }
    if (b->cfg.publish[0] && net_nats_start(&b->pub, &b->loop, b->cfg.publish, b->cfg.nats_creds,
                                            0, "publish", &(net_nats_cbs){b, nats_status, NULL,
                                                                          NULL},
                                            lg, err) != 0)
        goto fail;
    if (b->pub) net_fanout_set_tap(b->fan, nats_frame, b);
    net_upstream_cbs cbs = {b, on_frame, on_state, on_connect, on_invalid};
    if ((b->cfg.upstream_nats  ? net_upstream_start_feed
         : b->cfg.upstream_udp ? net_upstream_start_udp
                               : net_upstream_start)(&b->up, &b->loop, b->cfg.upstream.host,
                                                     b->cfg.upstream.port, &cbs, err) != 0) {
        b->up = NULL;
        goto fail;
    }
    if (b->cfg.upstream_nats &&
        net_nats_start(&b->nsub, &b->loop, b->cfg.upstream_url, b->cfg.nats_creds, 1, "upstream",
                       &(net_nats_cbs){b, NULL, nats_bytes, nats_link}, lg, err) != 0)
        goto fail;
    /* Every listener is open: what is open now is the base of the budget. */
    net_fd_report fdr;
    int fd_short =
        net_fd_setup((long)b->cfg.nlisten * b->cfg.max_clients + NET_FANOUT_FD_RESERVE, &fdr);
    if (fdr.limit != fdr.before)
        net_log(&lg, PNB_LOG_INFO, "file descriptors: limit raised from %ld to %ld", fdr.before,
                fdr.limit);
    if (fd_short)
        net_log(&lg, PNB_LOG_WARN,
                "file descriptors: the limit is %ld (hard %ld), below the %ld the caps need "
                "(%d listeners of %d clients, %d for control and HTTP, %d open); clients are "
                "refused first, so control and HTTP keep theirs",
                fdr.limit, fdr.hard, fdr.need, b->cfg.nlisten, b->cfg.max_clients,
                NET_FANOUT_FD_RESERVE, fdr.base);
    if (b->hooks.on_ready) b->hooks.on_ready(b->hooks.user, b);
    rc = 0;
    goto run;

fail:
    net_bridge_stop(b);
run:
    uv_run(&b->loop, UV_RUN_DEFAULT);
    if (uv_loop_close(&b->loop) != 0) {
        /* A handle left open is a bug; close it rather than leak the loop. */
        uv_walk(&b->loop, close_leftover, NULL);
        uv_run(&b->loop, UV_RUN_DEFAULT);
        uv_loop_close(&b->loop);
        if (rc == 0) rc = pnb_err_set(err, "internal: handles left open at exit");
    }
    pnb_ring_free(b->ring);
    free(b);
    return rc;
out_loop:
    uv_loop_close(&b->loop);
    free(b);
    return -1;
}

int net_bridge_cue(net_bridge *b, const char *segment, const char *avatar, char *used,
                   size_t cap, pnb_err *err)
{
    int id = -1;
    if (avatar) {
        id = pnb_ring_avatar(b->ring, avatar, 0, NULL);
        if (id < 0) return pnb_err_set(err, "no avatar \"%.64s\" in the stream", avatar);
    }
    return net_splicer_cue(b->splice, segment, id, PNB_TRIGGER_CUE, used, cap, err);
}

int net_bridge_arm(net_bridge *b, const char *const *segments, int n, pnb_err *err)
{
    return net_splicer_arm(b->splice, segments, n, err);
}

cJSON *net_bridge_armed_json(net_bridge *b) { return net_splicer_armed_json(b->splice); }

uint16_t net_bridge_listen_port(const net_bridge *b, int i)
{
    return (uint16_t)net_fanout_port(b->fan, i);
}

/* ---- the table control and HTTP reach the bridge through ------------------- */

static cJSON *op_status(void *u) { return net_bridge_status_json(u); }
static cJSON *op_clients(void *u) { return net_bridge_clients_json(u); }
static int op_record_start(void *u, const char *path, const char *avatar, int force,
                           pnb_err *err)
{
    return net_bridge_record_start(u, path, avatar, force, err);
}
static int op_record_start_later(void *u, const char *path, const char *avatar, int force,
                                 pnb_ctl_record_done done, void *done_arg, pnb_err *err)
{
    return net_bridge_record_start_later(u, path, avatar, force, done, done_arg, err);
}
static void op_record_forget(void *u, void *done_arg) { net_bridge_record_forget(u, done_arg); }
static int op_record_stop(void *u, long long *frames, pnb_err *err)
{
    return net_bridge_record_stop(u, frames, err);
}
static int op_cue(void *u, const char *segment, const char *avatar, char *used, size_t cap,
                  pnb_err *err)
{
    return net_bridge_cue(u, segment, avatar, used, cap, err);
}
static int op_arm(void *u, const char *const *segments, int n, pnb_err *err)
{
    return net_bridge_arm(u, segments, n, err);
}
static cJSON *op_armed(void *u) { return net_bridge_armed_json(u); }
static cJSON *op_library(void *u) { return net_splicer_library_json(((net_bridge *)u)->splice); }
static cJSON *op_reload(void *u, pnb_err *err)
{
    return net_splicer_reload(((net_bridge *)u)->splice, err);
}
static char *op_metrics(void *u) { return net_bridge_metrics_text(u); }

static const net_bridge_ops bridge_ops = {
    {op_status, op_clients, op_record_start, op_record_stop, op_cue, op_arm, op_armed,
     .library = op_library, .reload = op_reload, .record_start_later = op_record_start_later,
     .record_forget = op_record_forget},
    op_metrics,
    bridge_log_line,
};

net_bridge_api net_bridge_api_of(net_bridge *b)
{
    net_bridge_api api = {&bridge_ops, b};
    return api;
}
