/* A crash-safe BVH recording: frames go to the file as they arrive, and the
 * file is a valid BVH at every moment a flush has finished.
 *
 * File shape.  HIERARCHY (pnb_bvh_write_hierarchy), then
 *     MOTION
 *     Frames: 0000000042          <- fixed width (10 digits, zero-padded)
 *     Frame Time: 0.00833333      <- 1 / true rate, fixed width (see below)
 *     v0 v1 ... vN                <- one line per frame
 * The Frames: field has a fixed width so that it can be rewritten in place
 * with pwrite while the frames grow behind it.  So has the Frame Time:
 * field, so that pnb_recorder_set_rate can correct the rate once the caller
 * has measured it, with frames already in the file: the field is
 * PNB_REC_FRAME_TIME_WIDTH characters (or the opening rate's text, when
 * that is wider), and a shorter text is padded with trailing spaces, which
 * BVH readers (src/bvh.c's, strict or lenient) skip as whitespace.  "%.8f" of 1 / rate, the text of
 * every rate above 1 fps whose 1 / rate reads back from 8 decimals (all the
 * standard ones), is exactly 10 characters, so those files carry no
 * padding at all.
 *
 * Flush order: the buffered frames are written (write, appending) first and
 * the Frames: field is patched (pwrite) second.  A process killed between
 * the two leaves more frame lines than Frames: says, which a lenient read
 * (pnbridge info --lenient, pnb_bvh_opts.lenient) accepts, keeping every
 * complete frame; a kill inside the write leaves a partial last line, which
 * the lenient reader drops.  Outside that window the file reads strictly.
 * SIGKILL needs the data in the page cache only, so fdatasync is off by
 * default (opts.sync turns it on for power-loss safety at a cost, see
 * tests/bench/bench_recorder.c); close always syncs once.
 *
 * The writer thread.  The caller's thread never writes a frame: append
 * copies the values into a bounded queue (opts.queue_frames frames, a ring
 * under a mutex) and returns; a thread of the recorder's own formats the
 * queued frames, writes them and patches the count at least every
 * flush_ns (default 50 ms, so a frame is in the page cache within about
 * 50 ms plus the write: a kill loses at most the last 100 ms).  Header
 * patches (pnb_recorder_set_rate) and sidecar updates are done by that
 * thread too.  When the disk falls behind and the queue is full, a frame
 * is dropped, not waited for: it is counted (frames_dropped) and the run
 * of dropped frames is listed in the sidecar as a gap of kind "dropped"
 * with its times and frame count.  The opening (the file, its header and
 * the first sidecar) is the one exception: it is done by the caller's call
 * of pnb_recorder_open, so that a refusal (the file exists, a planted link,
 * a full disk) is its answer.  pnb_recorder_close and pnb_recorder_flush wait for the thread;
 * pnb_recorder_finish and pnb_recorder_finished end a recording without
 * waiting.  Every function below is for one caller thread (the loop).
 *
 * Time.  Gap times are the caller's: every call that takes now_ns gets a
 * monotonic clock in nanoseconds (CLOCK_MONOTONIC, uv_hrtime's clock; wall
 * times in the sidecar are derived from it).  The flush period is the
 * writer's own real time.
 *
 * Write errors (ENOSPC, EFBIG, EIO, ...) stop the recording: the file is
 * truncated back to the last complete frame, the count is patched to the
 * frames that made it, the sidecar says so, and the recorder refuses
 * further frames, returning the first error again (append and poll notice
 * it as soon as the writer has met it).
 *
 * The sidecar (OUT.json next to OUT.bvh) describes the recording: format,
 * layout, rate, avatar, gaps, FrameIndex restarts.  It is replaced atomically (write + rename)
 * when the recording starts, on every gap, and at close.
 *
 * No libuv here: the `record` command and the daemon's control channel
 * share this module; the writer is a POSIX thread.
 */
#ifndef PNB_RECORDER_H
#define PNB_RECORDER_H

#include <stdint.h>

#include "src/base/common.h"
#include "src/bvh/skeleton.h"

#define PNB_REC_COUNT_DIGITS 10                  /* width of the Frames: field */
#define PNB_REC_FRAME_TIME_WIDTH 10              /* least width of the Frame Time: field */
#define PNB_REC_DEFAULT_FLUSH_NS 50000000LL      /* 50 ms */
#define PNB_REC_DEFAULT_QUEUE_FRAMES 512         /* 4.3 s at 120 fps */

/* What the sidecar says about the stream; every string is copied at open
 * and may be NULL (left out of the sidecar). */
typedef struct pnb_rec_info {
    const char *format;     /* "text", "binary", "binary-old" */
    int wire_values;        /* 180, 186, 354 or 360: values per frame on the wire */
    int with_disp;          /* 1: 6 channels on every bone */
    int with_reference;     /* 1: the wire's 6 leading reference floats (dropped) */
    const char *avatar;     /* avatar name recorded */
    int avatar_index;       /* its index in the first frame recorded */
    const char *skeleton;   /* "pn", "axis-studio" or the FILE.bvh path */
    const char *upstream;   /* "HOST:PORT" */
    const char *raw_path;   /* the --raw capture, or NULL */
    int rate_estimated;     /* 1: rate measured from arrival times */
    double rate_measured;   /* fps before snapping (0 when not measured) */
} pnb_rec_info;

typedef struct pnb_recorder_opts {
    int force;              /* 1: replace an existing file (and sidecar) */
    const char *beneath;    /* a record folder, or NULL: see pnb_recorder_open */
    double rate;            /* true rate in fps, > 0; Frame Time = 1 / rate */
    int64_t flush_ns;       /* the writer's flush period;
                               0 = PNB_REC_DEFAULT_FLUSH_NS */
    /* Frames the queue holds; 0: the environment's PNB_REC_TEST_QUEUE_FRAMES
     * when set (a test knob, for a process under test), else
     * PNB_REC_DEFAULT_QUEUE_FRAMES. */
    int queue_frames;
    /* Test knob: the writer sleeps this long before each write of frames,
     * as a slow disk would take.  0: the environment's
     * PNB_REC_TEST_DELAY_MS (milliseconds) when set, else none. */
    int64_t test_delay_ns;
    int sync;               /* 1: fdatasync after every flush */
    int no_sidecar;         /* 1: write no OUT.json */
    pnb_rec_info info;      /* for the sidecar */
} pnb_recorder_opts;

/* One gap in the stream: the time between the last frame before it and the
 * first frame after it.  Wall times are nanoseconds since the Unix epoch,
 * monotonic ones on the caller's clock. */
typedef struct pnb_rec_gap {
    int64_t start_mono_ns, end_mono_ns;
    int64_t start_wall_ns, end_wall_ns;
    int disconnected;       /* 1: the connection dropped, 0: a stall */
    int reconnects;         /* connections made during the gap */
} pnb_rec_gap;

/* A restart of the upstream's FrameIndex: it went back (a looping
 * upstream, Axis starting its playback again) from from_index, the last
 * frame's, to to_index, the next frame's, at wall_ns (ns since the Unix
 * epoch). */
typedef struct pnb_rec_restart {
    uint32_t from_index, to_index;
    int64_t wall_ns;
} pnb_rec_restart;

/* Restarts the sidecar lists; later ones are only counted by the caller. */
#define PNB_REC_MAX_RESTARTS 256

typedef struct pnb_recorder_stats {
    long long frames;          /* frames appended (queued for the file) */
    long long frames_dropped;  /* frames the full queue turned away */
    long long frames_invalid;  /* frames left out for a NaN or infinity */
    int queued;                /* frames waiting in the queue now */
    int queue_max;             /* most frames queued at once */
    long long sidecar_errors;  /* sidecar updates that failed (the BVH went on) */
    long long frames_on_disk;  /* frames written and counted in Frames: */
    long long flushes;
    long long bytes;           /* file size after the last flush */
    int64_t flush_ns_max;      /* slowest flush (write + patch [+ sync]) */
    int64_t flush_ns_total;
    double rate;               /* fps the header says now (pnb_recorder_set_rate) */
} pnb_recorder_stats;

/* Opaque recorder. */
typedef struct pnb_recorder pnb_recorder;

/* Creates path (O_EXCL unless opts->force: an existing file is refused with
 * err, and so is an existing sidecar), writes the header for skel (whose
 * nchannels is the value count of every frame) and the first sidecar, and
 * returns the recorder in *out (the caller ends it with pnb_recorder_close).
 * skel and opts are only read during the call.  On failure nothing is left
 * behind (a file this call created is removed).
 *
 * With opts->beneath, path is relative to that folder and every file of
 * the recording (the BVH, the sidecar and its .tmp) is opened beneath it
 * with no symlink followed, at any component (src/base/fsbeneath.h);
 * messages name beneath/path.  Without it path is taken as given.  Either
 * way only regular files are written, and a FIFO or device under one of
 * the names is refused without blocking.  It meets the disk (open, header,
 * sidecar): a caller that must not wait for it runs it on another thread
 * (net/bridge.c does).  Test knob: PNB_REC_TEST_OPEN_DELAY_MS in the
 * environment makes it that much slower. */
int pnb_recorder_open(pnb_recorder **out, const char *path, const pnb_skeleton *skel,
                      const pnb_recorder_opts *opts, pnb_err *err);

/* Queues one frame (nchannels floats, copied) for the writer; never waits
 * for the disk.  Returns 0; 1 when the queue is full (the frame is dropped,
 * counted and part of a "dropped" gap); -2 when the frame holds a NaN or
 * infinity (it is left out as an "invalid" gap, the recording goes on);
 * -1 after a write error (then and on every later call, with the first
 * error's message).  A frame queued after dropped or invalid ones closes
 * their gap at now_ns. */
int pnb_recorder_append(pnb_recorder *r, const float *values, int64_t now_ns, pnb_err *err);

/* Notes a frame of this recording that arrived but could not be kept (the
 * decoder dropped it for a non-finite value): counted in frames_invalid
 * and listed as an "invalid" gap, as append does with such a frame. */
void pnb_recorder_invalid(pnb_recorder *r, int64_t now_ns);

/* Returns -1 (with the message) once the writer has met a write error,
 * else 0; for a timer, since the writer's errors come later than the
 * append that queued the frame. */
int pnb_recorder_poll(pnb_recorder *r, int64_t now_ns, pnb_err *err);

/* Waits until every frame queued so far is written and Frames: patched
 * (blocking: for the end of a run and for tests, never for the loop). */
int pnb_recorder_flush(pnb_recorder *r, pnb_err *err);

/* Notes a gap (frames_before = frames appended so far); the writer rewrites
 * the sidecar (a failure there is counted in sidecar_errors and leaves the
 * BVH recording on).  Returns 0, or -1 when out of memory. */
int pnb_recorder_gap(pnb_recorder *r, const pnb_rec_gap *gap, pnb_err *err);

/* Notes a restart of the FrameIndex before the next frame appended
 * (frames_before = frames appended so far) for the sidecar, as
 * pnb_recorder_gap does; past PNB_REC_MAX_RESTARTS it returns 1 and
 * lists nothing. */
int pnb_recorder_restart(pnb_recorder *r, const pnb_rec_restart *rs, pnb_err *err);

/* Adds key = value to the sidecar's "notes" object (copied); e.g. counts of
 * frames dropped for another layout.  Written at the next sidecar update. */
int pnb_recorder_note(pnb_recorder *r, const char *key, double value, pnb_err *err);

/* Sets the true rate after the fact: makes rate the one of the stats and
 * the sidecar at once, and has the writer rewrite the Frame Time: field in
 * place (one pwrite, so a kill leaves the old text or the new one; fdatasync
 * after it with opts.sync) and the sidecar.  Returns 0; -1 with nothing
 * changed when rate is not positive and finite or its Frame Time text is
 * wider than the field (see the top of this file: any rate above 1 fps
 * whose 1 / rate has 8 exact decimals fits every file), or after a write
 * error.  A failing pwrite stops the recording as a write error does. */
int pnb_recorder_set_rate(pnb_recorder *r, double rate, pnb_err *err);

/* Sets the sidecar's "rate_measured" (fps before snapping, 0 leaves it out)
 * and "rate_estimated": true; written at the next sidecar update. */
void pnb_recorder_set_measured(pnb_recorder *r, double measured);

/* A copy of the counters as of the call; the pointer lives as long as the
 * recorder and is overwritten by the next call. */
const pnb_recorder_stats *pnb_recorder_get_stats(pnb_recorder *r);
/* The sidecar path ("" with no_sidecar); lives as long as the recorder. */
const char *pnb_recorder_sidecar_path(const pnb_recorder *r);

/* Asks the writer to end the recording without waiting for it: write
 * every frame queued, patch, fdatasync, close, final sidecar ("complete":
 * true unless a write failed).  After it, append and the notes do
 * nothing; end with pnb_recorder_close. */
void pnb_recorder_finish(pnb_recorder *r);

/* 1 once the writer has ended (pnb_recorder_close will not wait), else 0. */
int pnb_recorder_finished(pnb_recorder *r);

/* Finishes the file as pnb_recorder_finish says, waits for the writer and
 * frees r (even on error; NULL is a no-op).  Returns 0, or -1 when some
 * step failed (the frames already written stay readable). */
int pnb_recorder_close(pnb_recorder *r, pnb_err *err);

/* ---- helpers for the callers ------------------------------------------- */

/* Builds the hierarchy a stream is recorded under into out (caller frees
 * with pnb_skeleton_free): base's joints and offsets, with the stream's
 * channel layout: with_disp, Xposition Yposition Zposition then the three
 * rotations on every joint; otherwise positions on the root only.  Each
 * joint keeps base's rotation order (YXZ where base has none).  base must
 * have 59 joints (the Axis stream's bone count). */
int pnb_recorder_skeleton(pnb_skeleton *out, const pnb_skeleton *base, int with_disp,
                          pnb_err *err);

/* The true rate of a stream from its frames' arrival times (n nanosecond
 * stamps, not decreasing) and, when frame_index is not NULL, their
 * FrameIndex: the frames counted over the elapsed time, from the newest
 * gap over 100 ms on, the span starting at the end of its first bunch
 * (arrivals under 1 ms apart) and ending at the end of the newest bunch
 * that a later arrival follows (else at the newest frame); counted by
 * FrameIndex where it steps on by 1 to 8 at every frame (frames upstream
 * sent that never came count too), else one per stamp.  Snapped to the
 * nearest standard rate within 3 % (24, 25, 30, 50, 60, 90, 100, 120;
 * the rates pnb_true_rate recognises; a re-chunking link that queues at
 * the start moves the count by 2 %) when no other standard rate is
 * within 3 % plus the error 10 ms of lateness at the span's ends would
 * make (a span of 64 frames at 120 fps snaps, 5 frames at 24 fps do not);
 * else the count as it is.  *measured (may be NULL) gets the count before
 * snapping.  Returns 0 when n < 2 or the span is empty (every frame read
 * at once): the caller then falls back on what it knows. */
double pnb_recorder_estimate_rate(const int64_t *arrival_ns, const uint32_t *frame_index, int n,
                                  double *measured);
/* fps snapped to the nearest standard rate within 3 %, else fps. */
double pnb_recorder_snap_rate(double fps);

/* The sidecar path for a BVH path: "X.bvh" -> "X.json", else path + ".json";
 * into buf of cap bytes.  Returns 0 or -1 when it does not fit. */
int pnb_recorder_sidecar_for(const char *path, char *buf, size_t cap);

#endif
