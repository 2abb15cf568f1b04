/* The crash-safe BVH recorder: see recorder.h for the file shape, the flush
 * order, the writer thread and what a kill or a full disk leaves behind.
 *
 * Threads.  The caller's thread (the loop) opens the recording, then only
 * queues: append copies a frame into the ring q (qcap slots of nch floats;
 * qlen of them from qtail on are waiting) and the notes change the sidecar
 * contents, all under mu.  The writer thread takes the waiting slots'
 * count under mu, formats those slots without it (the loop writes only
 * free slots), frees them under mu, and writes with mu released, so the
 * loop waits for a mutex held across memory work only, never across a
 * system call on the file.  Everything the sidecar says is read under mu
 * into its text, which is written without it.
 *
 * Bookkeeping (the writer's own).  end_off is the file size after the last
 * good flush (always the end of a complete frame line); on_disk frames lie
 * before it and the Frames: field says on_disk after every flush.  A batch
 * lives in buf, with the end offset of each frame in ends[] so that a short
 * write can be cut back to the last frame that made it whole.  The Frame
 * Time: field is ft_width bytes at ft_off, fixed at open.
 *
 * Gaps the recorder finds itself (frames dropped by a full queue, frames
 * left out as invalid) are kept open by the loop in miss_* until the next
 * frame queued, which closes them into gaps[].
 */
#define _GNU_SOURCE /* O_PATH */
#include "src/splice/recorder.h"

#include <cjson/cJSON.h>
#include <errno.h>
#include <fcntl.h>
#include <math.h>
#include <pthread.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <time.h>
#include <unistd.h>

#include "src/bvh/bvh.h"
#include "src/base/fsbeneath.h"
#include "src/base/numparse.h"

typedef enum gap_kind { GAP_STALL, GAP_DISCONNECT, GAP_DROPPED, GAP_INVALID } gap_kind;

static const char *const gap_kind_names[] = {"stall", "disconnect", "dropped", "invalid"};

typedef struct gap_rec {
    pnb_rec_gap g;
    gap_kind kind;
    long long frames_before;
    long long frames;        /* frames missing (dropped, invalid), else 0 */
} gap_rec;

typedef struct restart_rec {
    pnb_rec_restart rs;
    long long frames_before;
} restart_rec;

typedef struct note_rec {
    char key[64];
    double value;
} note_rec;

struct pnb_recorder {
    /* Fixed at open; read by both threads. */
    int fd;
    char *path, *sidecar;    /* as messages name them (beneath's path joined) */
    int dirfd;               /* the folder that holds both files */
    const char *leaf, *side_leaf; /* their names in it (inside path, sidecar) */
    unsigned how;            /* PNB_FSB_BENEATH for a record folder, else 0 */
    int nch;                 /* values per frame */
    size_t ft_width;         /* bytes of the Frame Time: field */
    off_t ft_off;            /* byte offset of the Frame Time: field */
    off_t count_off;         /* byte offset of the Frames: digits */
    int64_t flush_ns;
    int64_t delay_ns;        /* test knob: sleep before each write of frames */
    int sync;
    int64_t start_wall_ns;
    char *format, *avatar, *skeleton, *upstream, *raw_path;

    pthread_mutex_t mu;
    pthread_cond_t wake;     /* the writer waits on it */
    pthread_cond_t idle;     /* flush and close wait on it */
    pthread_t thread;
    int mu_ok, thread_ok;

    /* Under mu. */
    float *q;                /* (qcap, nch) */
    int qcap, qtail, qlen;
    int stop;                /* finish asked */
    int finished;            /* the writer has ended */
    long long flush_req, flush_done;
    int side_dirty;          /* the sidecar is to be rewritten */
    int rate_dirty;          /* the Frame Time field is to be rewritten */
    int failed;              /* sticky after a write error */
    char fail_msg[PNB_ERR_MAX];
    char close_msg[PNB_ERR_MAX]; /* a failure of the writer's last steps */
    pnb_recorder_stats st;
    double rate;
    char frame_time[PNB_FMT_MAX];
    pnb_rec_info info;       /* numbers only; strings above */
    gap_rec *gaps;
    size_t ngaps;
    restart_rec restarts[PNB_REC_MAX_RESTARTS];  /* the first ones; later ones are not listed */
    size_t nrestarts;
    note_rec *notes;
    size_t nnotes;

    /* The loop's own. */
    pnb_recorder_stats view; /* what get_stats returns */
    int64_t last_mono;       /* arrival of the last frame queued (0: none yet) */
    gap_kind miss_kind;      /* of the open gap, when miss_frames > 0 */
    long long miss_frames, miss_before;
    int64_t miss_start_mono, miss_last_mono;

    /* The writer's own. */
    char *buf;               /* formatted frames not yet written */
    size_t len, cap;
    size_t *ends;            /* (nends) end offset in buf of each buffered frame */
    size_t nends, ends_cap;
    off_t end_off;           /* file size after the last good flush */
};

static int64_t clock_ns(clockid_t id)
{
    struct timespec ts;
    clock_gettime(id, &ts);
    return (int64_t)ts.tv_sec * 1000000000LL + ts.tv_nsec;
}

static char *dup_or_null(const char *s, int *oom)
{
    if (!s) return NULL;
    char *d = strdup(s);
    if (!d) *oom = 1;
    return d;
}

/* Writes all of buf; *done gets the bytes that did reach the file.  Returns
 * 0 or the errno of the failure. */
static int write_all(int fd, const char *buf, size_t len, size_t *done)
{
    size_t o = 0;
    while (o < len) {
        ssize_t n = write(fd, buf + o, len - o);
        if (n < 0) {
            if (errno == EINTR) continue;
            *done = o;
            return errno;
        }
        if (n == 0) {
            *done = o;
            return EIO;
        }
        o += (size_t)n;
    }
    *done = o;
    return 0;
}

/* One pwrite of a header field (a few bytes inside one page, so a kill
 * leaves the old bytes or the new ones).  Returns 0 or an errno. */
static int patch_field(int fd, const char *bytes, size_t len, off_t off)
{
    for (;;) {
        ssize_t n = pwrite(fd, bytes, len, off);
        if (n >= 0 && (size_t)n == len) return 0;
        if (n < 0 && errno == EINTR) continue;
        return n < 0 ? errno : EIO;
    }
}

static int patch_count(pnb_recorder *r)
{
    char digits[PNB_REC_COUNT_DIGITS + 1];
    snprintf(digits, sizeof digits, "%0*lld", PNB_REC_COUNT_DIGITS, r->st.frames_on_disk);
    return patch_field(r->fd, digits, PNB_REC_COUNT_DIGITS, r->count_off);
}

/* The Frame Time text pnb_bvh_write uses: 1/rate with 8 decimals when that
 * reads back as the same true rate, else the shortest exact 1/rate. */
static int format_frame_time(char *buf, size_t cap, double rate)
{
    double t;
    int n = snprintf(buf, cap, "%.8f", 1.0 / rate);
    if (n > 0 && (size_t)n < cap && pnb_scan_f64(buf, buf + n, &t) == (size_t)n &&
        pnb_true_rate(t) == rate)
        return 0;
    return pnb_fmt_f64(buf, cap, 1.0 / rate) < 0 ? -1 : 0;
}

/* ---- Sidecar --------------------------------------------------------------- */

static void add_time(cJSON *o, const char *key, int64_t wall_ns)
{
    char iso[64], name[80];
    time_t secs = (time_t)(wall_ns / 1000000000LL);
    struct tm tm;
    gmtime_r(&secs, &tm);
    size_t n = strftime(iso, sizeof iso, "%Y-%m-%dT%H:%M:%S", &tm);
    snprintf(iso + n, sizeof iso - n, ".%03dZ", (int)(wall_ns % 1000000000LL / 1000000));
    snprintf(name, sizeof name, "%s_wall", key);
    cJSON_AddStringToObject(o, name, iso);
    snprintf(name, sizeof name, "%s_unix_s", key);
    cJSON_AddNumberToObject(o, name, (double)wall_ns / 1e9);
}

static void add_str(cJSON *o, const char *key, const char *v)
{
    if (v) cJSON_AddStringToObject(o, key, v);
}

/* final: the recording has ended (closed).  It is complete when it also
 * ended without an error; either way the final sidecar says when it ended,
 * and after an error, why ("error") and what the file holds ("frames"). */
static cJSON *sidecar_json(const pnb_recorder *r, int final)
{
    int complete = final && !r->failed;
    cJSON *o = cJSON_CreateObject();
    if (!o) return NULL;
    const char *base = strrchr(r->path, '/');
    cJSON_AddStringToObject(o, "file", base ? base + 1 : r->path);
    cJSON_AddBoolToObject(o, "complete", complete);
    add_str(o, "format", r->format);
    if (r->info.wire_values) cJSON_AddNumberToObject(o, "wire_values", r->info.wire_values);
    cJSON_AddBoolToObject(o, "with_displacement", r->info.with_disp);
    cJSON_AddBoolToObject(o, "with_reference", r->info.with_reference);
    /* The wire's reference floats are not skeleton channels: they are left
     * out of the BVH (see recorder.h). */
    cJSON_AddBoolToObject(o, "reference_dropped", r->info.with_reference);
    cJSON_AddNumberToObject(o, "channels", r->nch);
    cJSON_AddNumberToObject(o, "rate", r->rate);
    cJSON_AddStringToObject(o, "frame_time", r->frame_time);
    cJSON_AddBoolToObject(o, "rate_estimated", r->info.rate_estimated);
    if (r->info.rate_measured > 0)
        cJSON_AddNumberToObject(o, "rate_measured", r->info.rate_measured);
    add_str(o, "avatar", r->avatar);
    if (r->avatar) cJSON_AddNumberToObject(o, "avatar_index", r->info.avatar_index);
    add_str(o, "skeleton", r->skeleton);
    add_str(o, "upstream", r->upstream);
    add_str(o, "raw", r->raw_path);
    add_time(o, "started", r->start_wall_ns);
    if (final) add_time(o, "ended", clock_ns(CLOCK_REALTIME));
    cJSON_AddNumberToObject(o, "frames", (double)r->st.frames_on_disk);
    cJSON_AddNumberToObject(o, "duration_s", (double)r->st.frames_on_disk / r->rate);
    cJSON *gaps = cJSON_AddArrayToObject(o, "gaps");
    for (size_t i = 0; gaps && i < r->ngaps; i++) {
        const gap_rec *g = &r->gaps[i];
        cJSON *e = cJSON_CreateObject();
        if (!e) break;
        cJSON_AddStringToObject(e, "kind", gap_kind_names[g->kind]);
        cJSON_AddNumberToObject(e, "frames_before", (double)g->frames_before);
        if (g->kind == GAP_DROPPED || g->kind == GAP_INVALID)
            cJSON_AddNumberToObject(e, "frames", (double)g->frames);
        add_time(e, "start", g->g.start_wall_ns);
        add_time(e, "end", g->g.end_wall_ns);
        cJSON_AddNumberToObject(e, "start_mono_s", (double)g->g.start_mono_ns / 1e9);
        cJSON_AddNumberToObject(e, "end_mono_s", (double)g->g.end_mono_ns / 1e9);
        cJSON_AddNumberToObject(e, "duration_s",
                                (double)(g->g.end_mono_ns - g->g.start_mono_ns) / 1e9);
        cJSON_AddNumberToObject(e, "reconnects", g->g.reconnects);
        cJSON_AddItemToArray(gaps, e);
    }
    cJSON *restarts = cJSON_AddArrayToObject(o, "restarts");
    for (size_t i = 0; restarts && i < r->nrestarts; i++) {
        const restart_rec *x = &r->restarts[i];
        cJSON *e = cJSON_CreateObject();
        if (!e) break;
        cJSON_AddNumberToObject(e, "frames_before", (double)x->frames_before);
        cJSON_AddNumberToObject(e, "from_index", x->rs.from_index);
        cJSON_AddNumberToObject(e, "to_index", x->rs.to_index);
        add_time(e, "at", x->rs.wall_ns);
        cJSON_AddItemToArray(restarts, e);
    }
    cJSON *notes = cJSON_AddObjectToObject(o, "notes");
    for (size_t i = 0; notes && i < r->nnotes; i++)
        cJSON_AddNumberToObject(notes, r->notes[i].key, r->notes[i].value);
    if (r->failed) cJSON_AddStringToObject(o, "error", r->fail_msg);
    return o;
}

/* Replaces the sidecar atomically: a reader (or a crash) sees the old or
 * the new one, never half of either.  The temporary file is opened as the
 * recording is (beneath the record folder, a regular file only), so a
 * symlink or FIFO planted under its name is refused, not written through.
 * The text is made under mu (what it says is shared with the loop), the
 * file written without it. */
static int write_sidecar(pnb_recorder *r, int final, pnb_err *err)
{
    if (!r->sidecar) return 0;
    pthread_mutex_lock(&r->mu);
    cJSON *o = sidecar_json(r, final);
    pthread_mutex_unlock(&r->mu);
    char *text = o ? cJSON_Print(o) : NULL;
    cJSON_Delete(o);
    if (!text) return pnb_err_code(err, PNB_E_NOMEM, "%s: out of memory", r->sidecar);
    size_t tl = strlen(r->side_leaf) + 5;
    char *tmp = malloc(tl);
    if (!tmp) {
        free(text);
        return pnb_err_code(err, PNB_E_NOMEM, "%s: out of memory", r->sidecar);
    }
    snprintf(tmp, tl, "%s.tmp", r->side_leaf);
    pnb_err oe = {0};
    int rc = 0, fd = pnb_fsb_open(r->dirfd, tmp, O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644,
                                  r->how, &oe);
    size_t done, n = strlen(text);
    text[n] = '\n'; /* replaces the NUL: the buffer is not used as a string again */
    int e = fd < 0 ? errno : write_all(fd, text, n + 1, &done);
    if (fd >= 0 && close(fd) != 0 && !e) e = errno;
    if (!e && renameat(r->dirfd, tmp, r->dirfd, r->side_leaf) != 0) e = errno;
    if (fd < 0) /* oe is "TMP: why"; the message names the whole path */
        rc = pnb_err_set(err, "%s.tmp%s", r->sidecar, oe.msg + strlen(tmp));
    else if (e) {
        unlinkat(r->dirfd, tmp, 0);
        rc = pnb_err_set(err, "%s: %s", r->sidecar, strerror(e));
    }
    free(tmp);
    free(text);
    return rc;
}

/* ---- Open, append, flush, close -------------------------------------------- */

int pnb_recorder_sidecar_for(const char *path, char *buf, size_t cap)
{
    size_t n = strlen(path);
    if (n >= 4 && strcmp(path + n - 4, ".bvh") == 0) n -= 4;
    int k = snprintf(buf, cap, "%.*s.json", (int)n, path);
    return k < 0 || (size_t)k >= cap ? -1 : 0;
}

static void recorder_free(pnb_recorder *r)
{
    if (r->dirfd >= 0) close(r->dirfd);
    if (r->mu_ok) {
        pthread_mutex_destroy(&r->mu);
        pthread_cond_destroy(&r->wake);
        pthread_cond_destroy(&r->idle);
    }
    free(r->q);
    free(r->path);
    free(r->sidecar);
    free(r->buf);
    free(r->ends);
    free(r->format);
    free(r->avatar);
    free(r->skeleton);
    free(r->upstream);
    free(r->raw_path);
    free(r->gaps);
    free(r->notes);
    free(r);
}

/* The last component of p (p itself without a slash). */
static const char *leaf_of(const char *p)
{
    const char *s = strrchr(p, '/');
    return s ? s + 1 : p;
}

/* Opens the folder both files go in as r->dirfd, so that every later name
 * is looked up in it and nowhere else: beneath (the record folder, itself
 * the operator's and resolved as given) plus path's folder, no symlink
 * followed; or, without beneath, path's folder as open() resolves it. */
static int open_folder(pnb_recorder *r, const char *beneath, const char *path, pnb_err *err)
{
    r->leaf = leaf_of(r->path);
    r->side_leaf = r->sidecar ? leaf_of(r->sidecar) : "";
    if (!*r->leaf) return pnb_err_set(err, "%s: names a folder, not a file", r->path);
    size_t dlen = (size_t)(leaf_of(path) - path);
    char *dir = malloc(dlen + 2);
    if (!dir) return pnb_err_code(err, PNB_E_NOMEM, "out of memory");
    if (dlen) memcpy(dir, path, dlen);
    else dir[dlen++] = '.';
    dir[dlen] = '\0';
    int dirflags = O_PATH | O_DIRECTORY | O_CLOEXEC;
    if (beneath) {
        r->how = PNB_FSB_BENEATH;
        int root = pnb_fsb_open(AT_FDCWD, beneath, dirflags, 0, 0, err);
        if (root >= 0) {
            r->dirfd = pnb_fsb_open(root, dir, dirflags, 0, r->how, err);
            close(root);
            if (r->dirfd < 0) pnb_err_prefix(err, "%s", beneath);
        }
    } else {
        r->dirfd = pnb_fsb_open(AT_FDCWD, dir, dirflags, 0, 0, err);
    }
    free(dir);
    return r->dirfd < 0 ? -1 : 0;
}

/* Whether name is taken in the recording's folder: by anything, a dangling
 * symlink included, when the folder is a record folder. */
static int exists(const pnb_recorder *r, const char *name)
{
    struct stat st;
    return fstatat(r->dirfd, name, &st, (r->how & PNB_FSB_BENEATH) ? AT_SYMLINK_NOFOLLOW : 0) == 0;
}

/* A test knob of recorder.h from the environment: a positive number, or
 * 0 when unset or anything else. */
static long env_knob(const char *name)
{
    const char *e = getenv(name);
    if (!e || !*e) return 0;
    char *end;
    long v = strtol(e, &end, 10);
    return *end == '\0' && v > 0 && v < 1000000 ? v : 0;
}

static void *writer_main(void *arg);
static void sleep_ns(int64_t ns);

/* The whole header as one block, so that it goes out in one write. */
static char *build_header(const pnb_recorder *r, const pnb_skeleton *skel, size_t *len,
                          off_t *count_off, off_t *ft_off, pnb_err *err)
{
    char *text = NULL;
    size_t n = 0;
    FILE *f = open_memstream(&text, &n);
    if (!f) {
        pnb_err_code(err, PNB_E_NOMEM, "out of memory");
        return NULL;
    }
    if (pnb_bvh_write_hierarchy(f, skel, err) != 0) {
        fclose(f);
        free(text);
        return NULL;
    }
    fputs("MOTION\nFrames: ", f);
    fflush(f);
    *count_off = (off_t)n;
    fprintf(f, "%0*d\nFrame Time: ", PNB_REC_COUNT_DIGITS, 0);
    fflush(f);
    *ft_off = (off_t)n;
    fprintf(f, "%-*s\n", (int)r->ft_width, r->frame_time);
    if (ferror(f) | fclose(f)) {
        free(text);
        pnb_err_code(err, PNB_E_NOMEM, "out of memory");
        return NULL;
    }
    *len = n;
    return text;
}

int pnb_recorder_open(pnb_recorder **out, const char *path, const pnb_skeleton *skel,
                      const pnb_recorder_opts *opts, pnb_err *err)
{
    *out = NULL;
    /* Test knob: an open as slow as a busy disk makes it. */
    long open_delay_ms = env_knob("PNB_REC_TEST_OPEN_DELAY_MS");
    if (open_delay_ms) sleep_ns((int64_t)open_delay_ms * 1000000);
    if (!(opts->rate > 0) || !isfinite(opts->rate))
        return pnb_err_set(err, "%s: bad rate %g", path, opts->rate);
    if (skel->nchannels <= 0) return pnb_err_set(err, "%s: skeleton has no channels", path);
    pnb_recorder *r = calloc(1, sizeof *r);
    if (!r) return pnb_err_code(err, PNB_E_NOMEM, "out of memory");
    r->fd = r->dirfd = -1;
    if (pthread_mutex_init(&r->mu, NULL) != 0) {
        free(r);
        return pnb_err_code(err, PNB_E_NOMEM, "out of memory");
    }
    /* The writer's period is timed on the monotonic clock, which a change
     * of the wall clock does not move. */
    pthread_condattr_t ca;
    int ce = pthread_condattr_init(&ca);
    if (ce == 0) {
        ce = pthread_condattr_setclock(&ca, CLOCK_MONOTONIC);
        if (ce == 0) ce = pthread_cond_init(&r->wake, &ca);
        pthread_condattr_destroy(&ca);
    }
    if (ce != 0) {
        pthread_mutex_destroy(&r->mu);
        free(r);
        return pnb_err_code(err, PNB_E_NOMEM, "out of memory");
    }
    if (pthread_cond_init(&r->idle, NULL) != 0) {
        pthread_cond_destroy(&r->wake);
        pthread_mutex_destroy(&r->mu);
        free(r);
        return pnb_err_code(err, PNB_E_NOMEM, "out of memory");
    }
    r->mu_ok = 1;
    int oom = 0;
    if (opts->beneath) {
        size_t cap = strlen(opts->beneath) + strlen(path) + 2;
        r->path = malloc(cap);
        if (r->path) snprintf(r->path, cap, "%s/%s", opts->beneath, path);
        else oom = 1;
    } else {
        r->path = dup_or_null(path, &oom);
    }
    r->format = dup_or_null(opts->info.format, &oom);
    r->avatar = dup_or_null(opts->info.avatar, &oom);
    r->skeleton = dup_or_null(opts->info.skeleton, &oom);
    r->upstream = dup_or_null(opts->info.upstream, &oom);
    r->raw_path = dup_or_null(opts->info.raw_path, &oom);
    r->info = opts->info;
    r->nch = skel->nchannels;
    r->rate = opts->rate;
    r->flush_ns = opts->flush_ns > 0 ? opts->flush_ns : PNB_REC_DEFAULT_FLUSH_NS;
    r->delay_ns = opts->test_delay_ns > 0 ? opts->test_delay_ns
                                          : env_knob("PNB_REC_TEST_DELAY_MS") * 1000000LL;
    r->qcap = opts->queue_frames > 0 ? opts->queue_frames
                                     : (int)env_knob("PNB_REC_TEST_QUEUE_FRAMES");
    if (r->qcap <= 0) r->qcap = PNB_REC_DEFAULT_QUEUE_FRAMES;
    r->q = malloc((size_t)r->qcap * (size_t)r->nch * sizeof *r->q);
    if (!r->q) oom = 1;
    r->sync = opts->sync;
    r->start_wall_ns = clock_ns(CLOCK_REALTIME);
    if (!opts->no_sidecar && !oom) {
        size_t cap = strlen(r->path) + 8;
        r->sidecar = malloc(cap);
        if (!r->sidecar || pnb_recorder_sidecar_for(r->path, r->sidecar, cap) != 0) oom = 1;
    }
    if (oom) {
        recorder_free(r);
        return pnb_err_code(err, PNB_E_NOMEM, "out of memory");
    }
    if (open_folder(r, opts->beneath, path, err) != 0) {
        recorder_free(r);
        return -1;
    }
    if (format_frame_time(r->frame_time, sizeof r->frame_time, r->rate) != 0) {
        recorder_free(r);
        return pnb_err_set(err, "%s: bad rate %g", path, r->rate);
    }
    r->st.rate = r->rate;
    r->ft_width = strlen(r->frame_time);
    if (r->ft_width < PNB_REC_FRAME_TIME_WIDTH) r->ft_width = PNB_REC_FRAME_TIME_WIDTH;
    if (r->sidecar && !opts->force && exists(r, r->side_leaf)) {
        pnb_err_set(err, "%s exists (use --force to replace it)", r->sidecar);
        recorder_free(r);
        return -1;
    }

    size_t hlen;
    char *header = build_header(r, skel, &hlen, &r->count_off, &r->ft_off, err);
    if (!header) {
        pnb_err_prefix(err, "%s", path);
        recorder_free(r);
        return -1;
    }
    /* Only a file this call created is removed again on failure (with
     * --force the path may be a device or someone's file). */
    int created = !opts->force || !exists(r, r->leaf);
    int flags = O_WRONLY | O_CREAT | O_CLOEXEC | (opts->force ? O_TRUNC : O_EXCL);
    pnb_err oe = {0};
    r->fd = pnb_fsb_open(r->dirfd, r->leaf, flags, 0644, r->how, &oe);
    if (r->fd < 0) {
        if (errno == EEXIST)
            pnb_err_set(err, "%s exists (use --force to replace it)", r->path);
        else /* oe is "LEAF: why"; the message names the whole path */
            pnb_err_set(err, "%s%s", r->path, oe.msg + strlen(r->leaf));
        free(header);
        recorder_free(r);
        return -1;
    }
    size_t done;
    int e = write_all(r->fd, header, hlen, &done);
    free(header);
    if (e) {
        pnb_err_set(err, "%s: writing the header: %s", r->path, strerror(e));
        goto fail;
    }
    r->end_off = (off_t)hlen;
    r->st.bytes = (long long)hlen;
    if (write_sidecar(r, 0, err) != 0) goto fail;
    if (pthread_create(&r->thread, NULL, writer_main, r) != 0) {
        pnb_err_set(err, "%s: cannot start the writer thread", r->path);
        goto fail;
    }
    r->thread_ok = 1;
    *out = r;
    return 0;
fail:
    close(r->fd);
    if (created) unlinkat(r->dirfd, r->leaf, 0);
    recorder_free(r);
    return -1;
}

static int failed_locked(const pnb_recorder *r, pnb_err *err)
{
    return pnb_err_set(err, "%s", r->fail_msg);
}

static int64_t wall_of(int64_t mono_ns)
{
    return clock_ns(CLOCK_REALTIME) - (clock_ns(CLOCK_MONOTONIC) - mono_ns);
}

/* Makes the first write error the recording's (under mu). */
static void fail_locked(pnb_recorder *r, const char *msg)
{
    if (r->failed) return;
    r->failed = 1;
    snprintf(r->fail_msg, sizeof r->fail_msg, "%s", msg);
    r->side_dirty = 1;
}

/* ---- The writer thread ------------------------------------------------------- */

static int reserve(pnb_recorder *r, size_t need_bytes)
{
    if (r->len + need_bytes > r->cap) {
        size_t ncap = r->cap ? r->cap : 1 << 16;
        while (ncap < r->len + need_bytes) ncap *= 2;
        char *nb = realloc(r->buf, ncap);
        if (!nb) return -1;
        r->buf = nb;
        r->cap = ncap;
    }
    if (r->nends == r->ends_cap) {
        size_t ncap = r->ends_cap ? r->ends_cap * 2 : 64;
        size_t *ne = realloc(r->ends, ncap * sizeof *ne);
        if (!ne) return -1;
        r->ends = ne;
        r->ends_cap = ncap;
    }
    return 0;
}

/* Formats n queue slots from first on into buf.  The slots are the
 * writer's until it frees them: the loop writes only free slots.  Returns
 * 0 or -1 when out of memory. */
static int format_slots(pnb_recorder *r, int first, int n)
{
    /* The widest float pnb_fmt_f32 writes, a separator each, the LF and NUL. */
    size_t need = (size_t)r->nch * (PNB_FMT_MAX + 1) + 2;
    for (int k = 0; k < n; k++) {
        const float *v = r->q + (size_t)((first + k) % r->qcap) * (size_t)r->nch;
        if (reserve(r, need) != 0) return -1;
        /* Every value is finite (append checks), so this cannot fail. */
        int m = pnb_bvh_format_frame(r->buf + r->len, r->cap - r->len, v, r->nch);
        if (m < 0) return -1;
        r->len += (size_t)m;
        r->ends[r->nends++] = r->len;
    }
    return 0;
}

/* Writes buf and patches Frames:.  On a write error, keeps the frames that
 * reached the file whole, cuts the rest so that the file ends on a
 * complete line, counts what is left and fails the recording. */
static void write_batch(pnb_recorder *r)
{
    if (r->nends == 0) return;
    int64_t t0 = clock_ns(CLOCK_MONOTONIC);
    size_t done;
    char msg[PNB_ERR_MAX];
    int e = write_all(r->fd, r->buf, r->len, &done);
    if (e) {
        size_t k = 0;
        while (k < r->nends && r->ends[k] <= done) k++;
        off_t keep = r->end_off + (off_t)(k ? r->ends[k - 1] : 0);
        int te = ftruncate(r->fd, keep) == 0 ? 0 : errno;
        pthread_mutex_lock(&r->mu);
        r->st.frames_on_disk += (long long)k;
        r->st.bytes = (long long)keep;
        pthread_mutex_unlock(&r->mu);
        r->end_off = keep;
        int pe = patch_count(r);
        snprintf(msg, sizeof msg, "%s: %s after %lld frames; the file %s", r->path, strerror(e),
                 r->st.frames_on_disk,
                 pe || te ? "holds them but needs a lenient read (info --lenient)"
                          : "holds them and stays readable");
        r->len = r->nends = 0;
        pthread_mutex_lock(&r->mu);
        fail_locked(r, msg);
        pthread_mutex_unlock(&r->mu);
        return;
    }
    long long frames = (long long)r->nends;
    r->end_off += (off_t)r->len;
    r->len = r->nends = 0;
    pthread_mutex_lock(&r->mu);
    r->st.frames_on_disk += frames;
    pthread_mutex_unlock(&r->mu);
    e = patch_count(r);
    if (!e && r->sync && fdatasync(r->fd) != 0) e = errno;
    int64_t dt = clock_ns(CLOCK_MONOTONIC) - t0;
    pthread_mutex_lock(&r->mu);
    if (e) {
        snprintf(msg, sizeof msg,
                 "%s: %s updating the frame count after %lld frames; the file needs a "
                 "lenient read (info --lenient)", r->path, strerror(e), r->st.frames_on_disk);
        fail_locked(r, msg);
    } else {
        r->st.flushes++;
        r->st.flush_ns_total += dt;
        if (dt > r->st.flush_ns_max) r->st.flush_ns_max = dt;
        r->st.bytes = (long long)r->end_off;
    }
    pthread_mutex_unlock(&r->mu);
}

/* Rewrites the Frame Time: field with text (one pwrite). */
static void write_rate(pnb_recorder *r, const char *text)
{
    char field[PNB_FMT_MAX + 1];
    snprintf(field, sizeof field, "%-*s", (int)r->ft_width, text);
    int e = patch_field(r->fd, field, r->ft_width, r->ft_off);
    if (!e && r->sync && fdatasync(r->fd) != 0) e = errno;
    if (!e) return;
    char msg[PNB_ERR_MAX];
    pthread_mutex_lock(&r->mu);
    snprintf(msg, sizeof msg,
             "%s: %s updating the Frame Time to %s after %lld frames; the header may be "
             "damaged", r->path, strerror(e), text, r->st.frames_on_disk);
    fail_locked(r, msg);
    pthread_mutex_unlock(&r->mu);
}

static void sleep_ns(int64_t ns)
{
    struct timespec ts = {(time_t)(ns / 1000000000LL), (long)(ns % 1000000000LL)};
    while (nanosleep(&ts, &ts) != 0 && errno == EINTR) {
    }
}

/* One pass: what is queued, the Frame Time and the sidecar, as asked
 * when the pass began.  Called and returns with mu held. */
static void writer_pass(pnb_recorder *r)
{
    int first = r->qtail, n = r->qlen, was_failed = r->failed;
    long long req = r->flush_req;
    char rate_text[PNB_FMT_MAX] = "";
    if (r->rate_dirty) snprintf(rate_text, sizeof rate_text, "%s", r->frame_time);
    r->rate_dirty = 0;
    pthread_mutex_unlock(&r->mu);

    int oom = !was_failed && format_slots(r, first, n) != 0;
    pthread_mutex_lock(&r->mu);
    r->qtail = (r->qtail + n) % r->qcap;
    r->qlen -= n;
    if (oom) {
        char msg[PNB_ERR_MAX];
        snprintf(msg, sizeof msg, "%s: out of memory formatting frames after %lld frames",
                 r->path, r->st.frames_on_disk);
        fail_locked(r, msg);
    }
    pthread_mutex_unlock(&r->mu);
    if (!was_failed && !oom) {
        /* The rate first: it was set before these frames were queued, so
         * a kill that leaves them in the file leaves it there too. */
        if (rate_text[0]) write_rate(r, rate_text);
        if (n > 0 && r->delay_ns > 0) sleep_ns(r->delay_ns);
        if (!r->failed) write_batch(r);
    }
    r->len = r->nends = 0;

    pthread_mutex_lock(&r->mu);
    int side = r->side_dirty;
    r->side_dirty = 0;
    pthread_mutex_unlock(&r->mu);
    if (side && write_sidecar(r, 0, NULL) != 0) {
        pthread_mutex_lock(&r->mu);
        r->st.sidecar_errors++;
        pthread_mutex_unlock(&r->mu);
    }
    pthread_mutex_lock(&r->mu);
    if (req > r->flush_done) r->flush_done = req;
    pthread_cond_broadcast(&r->idle);
}

/* What wakes the writer before its period is up (under mu): a new rate
 * and a new gap go to the file at once, as they did when the caller wrote
 * them, so that a kill soon after finds them there. */
static int urgent(const pnb_recorder *r)
{
    return r->stop || r->flush_req > r->flush_done || r->qlen * 2 >= r->qcap ||
           r->rate_dirty || r->side_dirty;
}

static void deadline_after(struct timespec *ts, int64_t ns)
{
    int64_t t = clock_ns(CLOCK_MONOTONIC) + ns;
    ts->tv_sec = (time_t)(t / 1000000000LL);
    ts->tv_nsec = (long)(t % 1000000000LL);
}

/* The last steps, after the last frame: sync, close, final sidecar. */
static void writer_end(pnb_recorder *r)
{
    char msg[PNB_ERR_MAX] = "";
    /* One sync at the end is cheap and makes a finished take survive a
     * power cut, not only a crash of this process. */
    if (!r->failed && fdatasync(r->fd) != 0 && errno != EINVAL)
        snprintf(msg, sizeof msg, "%s: %s", r->path, strerror(errno));
    if (close(r->fd) != 0 && !msg[0]) snprintf(msg, sizeof msg, "%s: %s", r->path, strerror(errno));
    r->fd = -1;
    pnb_err side = {0};
    if (write_sidecar(r, 1, &side) != 0 && !msg[0]) snprintf(msg, sizeof msg, "%s", side.msg);
    pthread_mutex_lock(&r->mu);
    snprintf(r->close_msg, sizeof r->close_msg, "%s", msg);
    r->finished = 1;
    pthread_cond_broadcast(&r->idle);
    pthread_mutex_unlock(&r->mu);
}

static void *writer_main(void *arg)
{
    pnb_recorder *r = arg;
    pthread_mutex_lock(&r->mu);
    for (;;) {
        struct timespec due;
        deadline_after(&due, r->flush_ns);
        while (!urgent(r))
            if (pthread_cond_timedwait(&r->wake, &r->mu, &due) == ETIMEDOUT) break;
        int last = r->stop;
        writer_pass(r);
        if (last && r->qlen == 0) break;
    }
    pthread_mutex_unlock(&r->mu);
    writer_end(r);
    return NULL;
}

/* ---- The caller's side ---------------------------------------------------------- */

/* Closes the open gap of dropped or invalid frames at end_mono (under mu). */
static void close_miss_locked(pnb_recorder *r, int64_t end_mono)
{
    if (r->miss_frames == 0) return;
    gap_rec *ng = realloc(r->gaps, (r->ngaps + 1) * sizeof *ng);
    if (ng) {
        r->gaps = ng;
        gap_rec *g = &r->gaps[r->ngaps++];
        memset(g, 0, sizeof *g);
        g->kind = r->miss_kind;
        g->frames_before = r->miss_before;
        g->frames = r->miss_frames;
        g->g.start_mono_ns = r->miss_start_mono;
        g->g.end_mono_ns = end_mono;
        g->g.start_wall_ns = wall_of(r->miss_start_mono);
        g->g.end_wall_ns = wall_of(end_mono);
        r->side_dirty = 1;
    }
    r->miss_frames = 0;
}

/* A frame that is not queued (under mu): part of the open gap of its kind,
 * or of a new one. */
static void miss_locked(pnb_recorder *r, gap_kind kind, int64_t now_ns)
{
    if (r->miss_frames && r->miss_kind != kind) close_miss_locked(r, now_ns);
    if (r->miss_frames == 0) {
        r->miss_kind = kind;
        r->miss_before = r->st.frames;
        r->miss_start_mono = r->last_mono ? r->last_mono : now_ns;
    }
    r->miss_frames++;
    r->miss_last_mono = now_ns;
    if (kind == GAP_DROPPED) r->st.frames_dropped++;
    else r->st.frames_invalid++;
}

void pnb_recorder_invalid(pnb_recorder *r, int64_t now_ns)
{
    pthread_mutex_lock(&r->mu);
    if (!r->stop && !r->failed) miss_locked(r, GAP_INVALID, now_ns);
    pthread_mutex_unlock(&r->mu);
}

int pnb_recorder_append(pnb_recorder *r, const float *values, int64_t now_ns, pnb_err *err)
{
    int finite = 1;
    for (int i = 0; i < r->nch; i++) finite &= isfinite(values[i]) != 0;
    int rc = 0;
    pthread_mutex_lock(&r->mu);
    if (r->failed) {
        rc = failed_locked(r, err);
    } else if (r->stop) {
        rc = pnb_err_set(err, "%s: the recording has ended", r->path);
    } else if (!finite) {
        miss_locked(r, GAP_INVALID, now_ns);
        pnb_err_set(err, "%s: frame %lld has a NaN or infinite value; left out", r->path,
                    r->st.frames + r->st.frames_invalid);
        rc = -2;
    } else if (r->qlen == r->qcap) {
        /* The disk is behind: the frame is dropped rather than waited for. */
        miss_locked(r, GAP_DROPPED, now_ns);
        rc = 1;
    } else {
        float *slot = r->q + (size_t)((r->qtail + r->qlen) % r->qcap) * (size_t)r->nch;
        memcpy(slot, values, (size_t)r->nch * sizeof *slot);
        r->qlen++;
        if (r->qlen > r->st.queue_max) r->st.queue_max = r->qlen;
        close_miss_locked(r, now_ns);
        r->st.frames++;
        r->last_mono = now_ns;
        /* Half full: the writer need not wait for its period. */
        if (r->qlen * 2 == r->qcap || r->side_dirty) pthread_cond_signal(&r->wake);
    }
    pthread_mutex_unlock(&r->mu);
    return rc;
}

int pnb_recorder_poll(pnb_recorder *r, int64_t now_ns, pnb_err *err)
{
    (void)now_ns;
    pthread_mutex_lock(&r->mu);
    int rc = r->failed ? failed_locked(r, err) : 0;
    pthread_mutex_unlock(&r->mu);
    return rc;
}

int pnb_recorder_flush(pnb_recorder *r, pnb_err *err)
{
    pthread_mutex_lock(&r->mu);
    long long req = ++r->flush_req;
    pthread_cond_signal(&r->wake);
    while (r->flush_done < req && !r->finished) pthread_cond_wait(&r->idle, &r->mu);
    int rc = r->failed ? failed_locked(r, err) : 0;
    pthread_mutex_unlock(&r->mu);
    return rc;
}

int pnb_recorder_set_rate(pnb_recorder *r, double rate, pnb_err *err)
{
    char text[PNB_FMT_MAX];
    if (!(rate > 0) || !isfinite(rate) || format_frame_time(text, sizeof text, rate) != 0)
        return pnb_err_set(err, "%s: bad rate %g", r->path, rate);
    size_t n = strlen(text);
    if (n > r->ft_width)
        return pnb_err_set(err, "%s: rate %.17g has the Frame Time %s of %zu characters; "
                           "the file's field has %zu", r->path, rate, text, n, r->ft_width);
    int rc = 0;
    pthread_mutex_lock(&r->mu);
    if (r->failed) {
        rc = failed_locked(r, err);
    } else {
        r->rate = rate;
        r->st.rate = rate;
        memcpy(r->frame_time, text, n + 1);
        r->rate_dirty = r->side_dirty = 1;
        pthread_cond_signal(&r->wake);
    }
    pthread_mutex_unlock(&r->mu);
    return rc;
}

void pnb_recorder_set_measured(pnb_recorder *r, double measured)
{
    pthread_mutex_lock(&r->mu);
    r->info.rate_estimated = 1;
    r->info.rate_measured = measured > 0 && isfinite(measured) ? measured : 0;
    pthread_mutex_unlock(&r->mu);
}

int pnb_recorder_gap(pnb_recorder *r, const pnb_rec_gap *gap, pnb_err *err)
{
    pthread_mutex_lock(&r->mu);
    gap_rec *ng = realloc(r->gaps, (r->ngaps + 1) * sizeof *ng);
    if (!ng) {
        pthread_mutex_unlock(&r->mu);
        return pnb_err_code(err, PNB_E_NOMEM, "out of memory noting a gap");
    }
    r->gaps = ng;
    gap_rec *g = &r->gaps[r->ngaps++];
    memset(g, 0, sizeof *g);
    g->g = *gap;
    g->kind = gap->disconnected ? GAP_DISCONNECT : GAP_STALL;
    g->frames_before = r->st.frames;
    r->side_dirty = 1;
    pthread_cond_signal(&r->wake);
    pthread_mutex_unlock(&r->mu);
    return 0;
}

int pnb_recorder_restart(pnb_recorder *r, const pnb_rec_restart *rs, pnb_err *err)
{
    (void)err;
    pthread_mutex_lock(&r->mu);
    int rc = 1;
    if (r->nrestarts < PNB_REC_MAX_RESTARTS) {
        r->restarts[r->nrestarts].rs = *rs;
        r->restarts[r->nrestarts].frames_before = r->st.frames;
        r->nrestarts++;
        r->side_dirty = 1;
        pthread_cond_signal(&r->wake);
        rc = 0;
    }
    pthread_mutex_unlock(&r->mu);
    return rc;
}

int pnb_recorder_note(pnb_recorder *r, const char *key, double value, pnb_err *err)
{
    int rc = 0;
    pthread_mutex_lock(&r->mu);
    size_t i = 0;
    while (i < r->nnotes && strcmp(r->notes[i].key, key) != 0) i++;
    if (i == r->nnotes) {
        note_rec *nn = realloc(r->notes, (r->nnotes + 1) * sizeof *nn);
        if (nn) {
            r->notes = nn;
            snprintf(nn[i].key, sizeof nn[i].key, "%s", key);
            r->nnotes++;
        } else {
            rc = pnb_err_code(err, PNB_E_NOMEM, "out of memory noting %s", key);
        }
    }
    if (rc == 0) r->notes[i].value = value;
    pthread_mutex_unlock(&r->mu);
    return rc;
}

const pnb_recorder_stats *pnb_recorder_get_stats(pnb_recorder *r)
{
    pthread_mutex_lock(&r->mu);
    r->view = r->st;
    r->view.queued = r->qlen;
    pthread_mutex_unlock(&r->mu);
    return &r->view;
}

const char *pnb_recorder_sidecar_path(const pnb_recorder *r)
{
    return r->sidecar ? r->sidecar : "";
}

void pnb_recorder_finish(pnb_recorder *r)
{
    pthread_mutex_lock(&r->mu);
    if (!r->stop) {
        /* A gap still open at the end ends with the last frame it missed. */
        close_miss_locked(r, r->miss_last_mono);
        r->stop = 1;
        pthread_cond_signal(&r->wake);
    }
    pthread_mutex_unlock(&r->mu);
}

int pnb_recorder_finished(pnb_recorder *r)
{
    pthread_mutex_lock(&r->mu);
    int done = r->finished;
    pthread_mutex_unlock(&r->mu);
    return done;
}

int pnb_recorder_close(pnb_recorder *r, pnb_err *err)
{
    if (!r) return 0;
    pnb_recorder_finish(r);
    pthread_join(r->thread, NULL);
    int rc = 0;
    if (r->failed) rc = pnb_err_set(err, "%s", r->fail_msg);
    else if (r->close_msg[0]) rc = pnb_err_set(err, "%s", r->close_msg);
    recorder_free(r);
    return rc;
}

/* ---- Helpers ---------------------------------------------------------------- */

/* The rotation channels of j in its order, or YXZ when it has not three. */
static void rotation_order(const pnb_joint *j, uint8_t rot[3])
{
    int k = 0;
    for (int c = 0; c < j->nch && k < 3; c++)
        if (j->ch[c] >= PNB_CH_XROT) rot[k++] = j->ch[c];
    if (k != 3 || rot[0] == rot[1] || rot[1] == rot[2] || rot[0] == rot[2]) {
        rot[0] = PNB_CH_YROT;
        rot[1] = PNB_CH_XROT;
        rot[2] = PNB_CH_ZROT;
    }
}

int pnb_recorder_skeleton(pnb_skeleton *out, const pnb_skeleton *base, int with_disp,
                          pnb_err *err)
{
    memset(out, 0, sizeof *out);
    if (base->njoints != 59)
        return pnb_err_set(err, "the skeleton has %d joints; the Axis stream carries 59",
                           base->njoints);
    if (pnb_skeleton_copy(out, base, err) != 0) return -1;
    for (int i = 0; i < out->njoints; i++) {
        pnb_joint *j = &out->joints[i];
        uint8_t rot[3];
        rotation_order(j, rot);
        int n = 0;
        if (with_disp || i == 0) {
            j->ch[n++] = PNB_CH_XPOS;
            j->ch[n++] = PNB_CH_YPOS;
            j->ch[n++] = PNB_CH_ZPOS;
        }
        memcpy(j->ch + n, rot, 3);
        j->nch = n + 3;
    }
    pnb_skeleton_layout(out);
    return 0;
}

/* Arrivals further apart than this are a gap in the stream (the splicer's
 * own threshold): the estimate starts after the last one. */
#define RATE_GAP_NS 100000000LL
/* Arrivals closer than this were read together (one bunch). */
#define RATE_BUNCH_NS 1000000LL
/* How late an "on time" arrival may still be on a loaded machine, which
 * bounds the error of a window: a standard rate is taken only when no
 * other is as near within that error. */
#define RATE_LATE_NS 10000000.0
#define RATE_SNAP 0.03

static const int std_rates[] = {24, 25, 30, 50, 60, 90, 100, 120};

/* 1 when frame_index steps forward by 1 to 8 at each frame of [s, e]: the
 * upstream's own count, which also counts frames it sent that never came. */
static int index_counts(const uint32_t *frame_index, int s, int e)
{
    if (!frame_index) return 0;
    for (int i = s + 1; i <= e; i++) {
        uint32_t step = frame_index[i] - frame_index[i - 1];
        if (step < 1 || step > 8) return 0;
    }
    return 1;
}

double pnb_recorder_snap_rate(double fps)
{
    double best = 0, best_err = RATE_SNAP;
    for (size_t i = 0; i < PNB_ARRAY_LEN(std_rates); i++) {
        double err = fabs(fps / std_rates[i] - 1.0);
        if (err <= best_err) {
            best = std_rates[i];
            best_err = err;
        }
    }
    return best > 0 ? best : fps;
}

/* How many standard rates lie within tol of fps. */
static int rates_near(double fps, double tol)
{
    int n = 0;
    for (size_t i = 0; i < PNB_ARRAY_LEN(std_rates); i++) n += fabs(fps / std_rates[i] - 1.0) <= tol;
    return n;
}

double pnb_recorder_estimate_rate(const int64_t *arrival_ns, const uint32_t *frame_index, int n,
                                  double *measured)
{
    if (measured) *measured = 0;
    if (n < 2) return 0;
    /* Frames counted over elapsed time, from the last gap on.  Bunched
     * arrivals move single intervals anywhere (a median of them can be 0),
     * but a count over a span only by the lateness of its two ends.  The
     * last frame of a bunch is the one that was on time (those before it
     * waited for it), so the span runs from the end of the first bunch to
     * the end of the newest one known whole (one that a later arrival
     * follows), or to the newest frame when there is none. */
    int s = 0;
    for (int i = 1; i < n; i++)
        if (arrival_ns[i] - arrival_ns[i - 1] > RATE_GAP_NS) s = i;
    while (s + 1 < n && arrival_ns[s + 1] - arrival_ns[s] < RATE_BUNCH_NS) s++;
    int e = n - 2;
    while (e > s && arrival_ns[e + 1] - arrival_ns[e] < RATE_BUNCH_NS) e--;
    if (e <= s) e = n - 1;
    double span = (double)(arrival_ns[e] - arrival_ns[s]);
    if (e <= s || !(span > 0)) return 0;
    double frames = index_counts(frame_index, s, e) ? (double)(frame_index[e] - frame_index[s])
                                                    : (double)(e - s);
    double fps = frames * 1e9 / span;
    if (measured) *measured = fps;
    /* The nearest standard rate, only when close, and only when the span
     * tells it from every other one despite the lateness its ends may have
     * (a few early frames could say anything: 24 and 25 are 4 % apart). */
    if (rates_near(fps, RATE_SNAP + RATE_LATE_NS / span) > 1) return fps;
    return pnb_recorder_snap_rate(fps);
}
