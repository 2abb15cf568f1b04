/* The crash-safe BVH recorder (src/splice/recorder.c): file shape, flush timing,
 * what a reader sees mid-recording and after a kill, write errors, the
 * sidecar, patching the rate, the rate estimate and the recording
 * skeleton. */
#include <cjson/cJSON.h>
#include <errno.h>
#include <signal.h>
#include <stdint.h>
#include <sys/resource.h>
#include <sys/stat.h>
#include <time.h>
#include <unistd.h>

#include "src/bvh/bvh.h"
#include "src/splice/recorder.h"
#include "src/bvh/skeleton.h"
#include "tests/support/check.h"
#include "tests/support/util.h"

#define MS 1000000LL

static char tmpdir[2048];

static const char *tmp_path(const char *name)
{
    static char buf[4][4096];
    static int k;
    k = (k + 1) % 4;
    snprintf(buf[k], sizeof buf[k], "%s/%s", tmpdir, name);
    return buf[k];
}

static void remove_outputs(const char *path)
{
    char side[4096];
    unlink(path);
    if (pnb_recorder_sidecar_for(path, side, sizeof side) == 0) unlink(side);
}

/* Deterministic frame values: a spread of magnitudes, signs and digits. */
static void make_frame(float *v, int n, int k)
{
    uint32_t s = 2463534242u ^ (uint32_t)(k * 2654435761u);
    for (int i = 0; i < n; i++) {
        s ^= s << 13;
        s ^= s >> 17;
        s ^= s << 5;
        v[i] = (float)((double)(s % 2000001u) / 1000.0 - 1000.0) / (float)(1 + i % 7);
    }
}

/* Frames that a strict read of path finds (-1 when it does not read). */
static int strict_frames(const char *path)
{
    pnb_motion m;
    pnb_err err = {0};
    if (pnb_bvh_read(path, &m, NULL, &err) != 0) {
        fprintf(stderr, "  strict read: %s\n", err.msg);
        return -1;
    }
    int n = m.nframes;
    pnb_motion_free(&m);
    return n;
}

static void test_roundtrip(void)
{
    pnb_err err = {0};
    pnb_skeleton pn, skel;
    CHECK_INT(pnb_skeleton_builtin(&pn, PNB_SKEL_PN, PNB_LAYOUT_NODISP, &err), 0);
    CHECK_INT(pnb_recorder_skeleton(&skel, &pn, 0, &err), 0);
    CHECK_INT(skel.nchannels, 180);
    const char *path = tmp_path("rt.bvh");
    remove_outputs(path);
    pnb_recorder *r;
    pnb_recorder_opts o = {.rate = 120, .info = {.format = "text", .wire_values = 180}};
    CHECK_INT(pnb_recorder_open(&r, path, &skel, &o, &err), 0);
    if (!r) {
        fprintf(stderr, "%s\n", err.msg);
        return;
    }
    enum { N = 250 };
    static float vals[N][180];
    int64_t t = 1000 * MS;
    for (int k = 0; k < N; k++) {
        make_frame(vals[k], 180, k);
        CHECK_INT(pnb_recorder_append(r, vals[k], t, &err), 0);
        t += 8333333;
    }
    CHECK_INT(pnb_recorder_close(r, &err), 0);

    /* Fixed-width count, exact Frame Time text. */
    size_t len;
    char *text = tu_slurp(path, &len);
    CHECK(text && strstr(text, "MOTION\nFrames: 0000000250\nFrame Time: 0.00833333\n"));
    free(text);

    pnb_motion m;
    CHECK_INT(pnb_bvh_read(path, &m, NULL, &err), 0);
    CHECK_INT(m.nframes, N);
    CHECK_INT(m.skel.nchannels, 180);
    CHECK_NEAR(m.rate, 120, 0);
    CHECK_INT(pnb_skeleton_recognise(&m.skel), PNB_SKEL_PN);
    CHECK(m.values && memcmp(m.values, vals, sizeof vals) == 0);
    pnb_motion_free(&m);

    /* A finished sidecar. */
    char side[4096];
    pnb_recorder_sidecar_for(path, side, sizeof side);
    text = tu_slurp(side, &len);
    cJSON *j = text ? cJSON_Parse(text) : NULL;
    CHECK(j != NULL);
    CHECK(cJSON_IsTrue(cJSON_GetObjectItem(j, "complete")));
    CHECK_INT(cJSON_GetNumberValue(cJSON_GetObjectItem(j, "frames")), N);
    CHECK_NEAR(cJSON_GetNumberValue(cJSON_GetObjectItem(j, "rate")), 120, 0);
    CHECK_STR(cJSON_GetStringValue(cJSON_GetObjectItem(j, "format")), "text");
    CHECK_STR(cJSON_GetStringValue(cJSON_GetObjectItem(j, "frame_time")), "0.00833333");
    cJSON_Delete(j);
    free(text);

    /* Never replaced without force, neither the BVH nor the sidecar. */
    CHECK_INT(pnb_recorder_open(&r, path, &skel, &o, &err), -1);
    CHECK(strstr(err.msg, "exists") != NULL);
    unlink(path);
    CHECK_INT(pnb_recorder_open(&r, path, &skel, &o, &err), -1);
    CHECK(strstr(err.msg, ".json exists") != NULL);
    CHECK(access(path, F_OK) != 0); /* the refused open left nothing behind */
    o.force = 1;
    CHECK_INT(pnb_recorder_open(&r, path, &skel, &o, &err), 0);
    CHECK_INT(pnb_recorder_close(r, &err), 0);
    CHECK_INT(strict_frames(path), 0);
    remove_outputs(path);
    pnb_skeleton_free(&pn);
    pnb_skeleton_free(&skel);
}

/* The sidecar of the recording at path, parsed (NULL when absent or not
 * JSON); the caller deletes it. */
static cJSON *read_sidecar(const char *path)
{
    char side[4096];
    size_t len;
    if (pnb_recorder_sidecar_for(path, side, sizeof side) != 0) return NULL;
    char *text = tu_slurp(side, &len);
    cJSON *j = text ? cJSON_Parse(text) : NULL;
    free(text);
    return j;
}

/* path reads strictly and holds exactly the n frames of vals (180 values
 * each). */
static void check_frames(const char *path, const float (*vals)[180], long long n)
{
    pnb_motion m;
    pnb_err err = {0};
    CHECK_MSG(pnb_bvh_read(path, &m, NULL, &err) == 0, "%s", err.msg);
    CHECK_INT(m.nframes, n);
    CHECK(m.values && m.nframes == n &&
          memcmp(m.values, vals, (size_t)n * sizeof vals[0]) == 0);
    pnb_motion_free(&m);
}

static int64_t now_ns(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (int64_t)ts.tv_sec * 1000000000LL + ts.tv_nsec;
}

/* Waits up to ms for r's frames on disk to reach n; returns the ms it
 * took, or -1. */
static int wait_on_disk(pnb_recorder *r, long long n, int ms)
{
    int64_t t0 = now_ns();
    while (pnb_recorder_get_stats(r)->frames_on_disk < n) {
        if (now_ns() - t0 > (int64_t)ms * MS) return -1;
        usleep(1000);
    }
    return (int)((now_ns() - t0) / MS);
}

/* The file is a strict BVH after every flush, the writer thread has every
 * frame in it within 100 ms of the append with nobody asking (its 50 ms
 * period plus the write), sooner when its queue is half full, and the
 * worst kill (frames written, count not yet patched; or a partial last
 * line) reads leniently. */
static void test_flush_and_kill_shapes(void)
{
    pnb_err err = {0};
    pnb_skeleton pn, skel;
    pnb_skeleton_builtin(&pn, PNB_SKEL_PN, PNB_LAYOUT_DISP, &err);
    CHECK_INT(pnb_recorder_skeleton(&skel, &pn, 1, &err), 0);
    CHECK_INT(skel.nchannels, 354);
    const char *path = tmp_path("flush.bvh");
    remove_outputs(path);
    pnb_recorder *r;
    pnb_recorder_opts o = {.rate = 60, .no_sidecar = 1};
    CHECK_INT(pnb_recorder_open(&r, path, &skel, &o, &err), 0);
    if (!r) return;
    CHECK_INT(strict_frames(path), 0); /* valid before the first frame */
    float v[354];
    int64_t t0 = 5000 * MS;
    make_frame(v, 354, 1);
    CHECK_INT(pnb_recorder_append(r, v, t0, &err), 0);
    CHECK_INT(pnb_recorder_append(r, v, t0 + 17 * MS, &err), 0);
    int took = wait_on_disk(r, 2, 1000);
    CHECK_MSG(took >= 0 && took <= 100, "2 frames on disk after %d ms", took);
    CHECK_INT(strict_frames(path), 2); /* mid-recording, the file reads */
    /* After a silence, the next frames go the same way. */
    usleep(200000);
    CHECK_INT(pnb_recorder_append(r, v, t0 + 1000 * MS, &err), 0);
    CHECK_INT(pnb_recorder_append(r, v, t0 + 1050 * MS, &err), 0);
    took = wait_on_disk(r, 4, 1000);
    CHECK_MSG(took >= 0 && took <= 100, "4 frames on disk after %d ms", took);
    CHECK_INT(strict_frames(path), 4);
    CHECK_INT(pnb_recorder_flush(r, &err), 0);
    CHECK_INT(pnb_recorder_get_stats(r)->frames_on_disk, 4);

    /* A snapshot of the file as a kill would leave it: two more frame
     * lines than Frames: says, then a partial line. */
    size_t len;
    char *text = tu_slurp(path, &len);
    char line[354 * 40];
    int n = pnb_bvh_format_frame(line, sizeof line, v, 354);
    const char *copy = tmp_path("killed.bvh");
    FILE *f = fopen(copy, "wb");
    fwrite(text, 1, len, f);
    fwrite(line, 1, (size_t)n, f);
    fwrite(line, 1, (size_t)n, f);
    fwrite(line, 1, (size_t)n / 3, f);
    fclose(f);
    free(text);
    CHECK_INT(strict_frames(copy), -1);
    pnb_motion m;
    pnb_bvh_opts bo = {.lenient = 1, .warning = {0}};
    CHECK_INT(pnb_bvh_read(copy, &m, &bo, &err), 0);
    CHECK_INT(m.nframes, 6);
    CHECK(bo.warning[0] != 0);
    pnb_motion_free(&m);
    unlink(copy);

    CHECK_INT(pnb_recorder_append(r, v, t0 + 2000 * MS, &err), 0);
    v[3] = NAN;
    CHECK_INT(pnb_recorder_append(r, v, t0 + 2001 * MS, &err), -2); /* left out */
    CHECK(strstr(err.msg, "NaN") != NULL);
    CHECK_INT(pnb_recorder_close(r, &err), 0);
    CHECK_INT(strict_frames(path), 5);
    unlink(path);
    pnb_skeleton_free(&pn);
    pnb_skeleton_free(&skel);
}

/* A file size limit (RLIMIT_FSIZE gives EFBIG, as a full disk gives
 * ENOSPC): the recording stops with a clear error, and the file is cut back
 * to its last complete frame and counted, so it still reads strictly. */
static void test_write_error(void)
{
    pnb_err err = {0};
    pnb_skeleton pn, skel;
    pnb_skeleton_builtin(&pn, PNB_SKEL_PN, PNB_LAYOUT_NODISP, &err);
    pnb_recorder_skeleton(&skel, &pn, 0, &err);
    const char *path = tmp_path("full.bvh");
    remove_outputs(path);
    pnb_recorder *r;
    pnb_recorder_opts o = {.rate = 120};
    CHECK_INT(pnb_recorder_open(&r, path, &skel, &o, &err), 0);
    if (!r) return;
    struct stat st;
    stat(path, &st);
    struct rlimit old, lim;
    getrlimit(RLIMIT_FSIZE, &old);
    lim = old;
    lim.rlim_cur = (rlim_t)st.st_size + 20000; /* room for ~12 frames */
    void (*prev)(int) = signal(SIGXFSZ, SIG_IGN);
    CHECK_INT(setrlimit(RLIMIT_FSIZE, &lim), 0);
    static float vals[200][180];
    int k, rc = 0;
    for (k = 0; k < 200 && rc == 0; k++) {
        make_frame(vals[k], 180, k + 7);
        rc = pnb_recorder_append(r, vals[k], (int64_t)k * 8333333, &err);
        /* The writer meets the error; flush waits for it to say so. */
        if (rc == 0) rc = pnb_recorder_flush(r, &err);
    }
    setrlimit(RLIMIT_FSIZE, &old);
    signal(SIGXFSZ, prev);
    CHECK_INT(rc, -1);
    CHECK(strstr(err.msg, "File too large") != NULL);
    CHECK(strstr(err.msg, "stays readable") != NULL);
    long long kept = pnb_recorder_get_stats(r)->frames_on_disk;
    CHECK(kept > 0 && kept < k);
    /* Sticky: the same error again, nothing appended. */
    pnb_err again = {0};
    CHECK_INT(pnb_recorder_append(r, vals[0], 0, &again), -1);
    CHECK_STR(again.msg, err.msg);
    CHECK_INT(pnb_recorder_set_rate(r, 60, &again), -1); /* and no new rate */
    CHECK_STR(again.msg, err.msg);
    CHECK_INT(pnb_recorder_close(r, &err), -1);

    check_frames(path, (const float(*)[180])vals, kept);
    cJSON *j = read_sidecar(path);
    CHECK(cJSON_IsFalse(cJSON_GetObjectItem(j, "complete")));
    CHECK(cJSON_GetStringValue(cJSON_GetObjectItem(j, "error")) != NULL);
    cJSON_Delete(j);
    remove_outputs(path);

    /* A device that is always full: the header write fails, and the
     * device is not removed (force opened an existing path). */
    if (access("/dev/full", W_OK) == 0) {
        pnb_recorder_opts of = {.rate = 60, .force = 1, .no_sidecar = 1};
        CHECK_INT(pnb_recorder_open(&r, "/dev/full", &skel, &of, &err), -1);
        CHECK(strstr(err.msg, "No space left") != NULL);
        CHECK(access("/dev/full", F_OK) == 0);
    }
    pnb_skeleton_free(&pn);
    pnb_skeleton_free(&skel);
}

/* The sidecar's gap of kind and frame count at i, checked; frames_before
 * too. */
static void check_gap(cJSON *gaps, int i, const char *kind, long long before, long long frames)
{
    cJSON *g = cJSON_GetArrayItem(gaps, i);
    CHECK_MSG(g != NULL, "gap %d missing", i);
    if (!g) return;
    CHECK_STR(cJSON_GetStringValue(cJSON_GetObjectItem(g, "kind")), kind);
    CHECK_INT(cJSON_GetNumberValue(cJSON_GetObjectItem(g, "frames_before")), before);
    CHECK_INT(cJSON_GetNumberValue(cJSON_GetObjectItem(g, "frames")), frames);
    CHECK(cJSON_GetNumberValue(cJSON_GetObjectItem(g, "duration_s")) >= 0);
    CHECK(cJSON_GetObjectItem(g, "start_wall") && cJSON_GetObjectItem(g, "end_wall"));
}

/* A slow disk (the writer's test delay of 300 ms a write) behind a queue
 * of 8 frames: the caller is never held up, a frame that finds the queue
 * full is dropped and counted, and the run of them is one "dropped" gap
 * with its frame count; frames left out as invalid (from the decoder, or
 * NaN values) are "invalid" gaps.  The file holds exactly the frames
 * queued, in order. */
static void test_slow_disk_gaps(void)
{
    pnb_err err = {0};
    pnb_skeleton pn, skel;
    pnb_skeleton_builtin(&pn, PNB_SKEL_PN, PNB_LAYOUT_NODISP, &err);
    pnb_recorder_skeleton(&skel, &pn, 0, &err);
    const char *path = tmp_path("slow.bvh");
    remove_outputs(path);
    pnb_recorder *r;
    pnb_recorder_opts o = {.rate = 120, .queue_frames = 8, .test_delay_ns = 300 * MS};
    CHECK_INT(pnb_recorder_open(&r, path, &skel, &o, &err), 0);
    if (!r) return;
    static float vals[40][180], kept[40][180];
    int nkept = 0, k = 0;
    int64_t t = 1000 * MS, worst = 0;
    for (k = 0; k < 40; k++) make_frame(vals[k], 180, k + 900);
#define APPEND(want)                                                            \
    do {                                                                        \
        int64_t a_ = now_ns();                                                  \
        int rc_ = pnb_recorder_append(r, vals[k], t, &err);                     \
        if (now_ns() - a_ > worst) worst = now_ns() - a_;                       \
        CHECK_MSG(rc_ == (want), "frame %d: append %d, not %d", k, rc_, want);  \
        if (rc_ == 0) memcpy(kept[nkept++], vals[k], sizeof vals[k]);           \
        k++;                                                                    \
        t += 8333333;                                                           \
    } while (0)
    k = 0;
    /* Half the queue wakes the writer, which takes the 4 and sleeps. */
    for (int i = 0; i < 4; i++) APPEND(0);
    int64_t t0 = now_ns();
    while (pnb_recorder_get_stats(r)->queued > 0 && now_ns() - t0 < 1000 * MS) usleep(1000);
    CHECK_INT(pnb_recorder_get_stats(r)->queued, 0);
    for (int i = 0; i < 8; i++) APPEND(0);  /* the queue is full */
    for (int i = 0; i < 5; i++) APPEND(1);  /* dropped: frames 12..16 */
    CHECK_INT(pnb_recorder_get_stats(r)->frames_dropped, 5);
    CHECK_MSG(worst < 20 * MS, "an append took %.3f ms while the disk was slow",
              (double)worst / 1e6);
    CHECK_INT(pnb_recorder_flush(r, &err), 0);
    APPEND(0);                              /* closes the dropped gap */
    APPEND(0);
    for (int i = 0; i < 3; i++) pnb_recorder_invalid(r, t + i * MS);
    APPEND(0);                              /* closes the invalid gap */
    vals[k][7] = NAN;
    APPEND(-2);                             /* an invalid gap open at the end */
#undef APPEND
    const pnb_recorder_stats *st = pnb_recorder_get_stats(r);
    CHECK_INT(st->frames, 15);
    CHECK_INT(st->frames_invalid, 4);
    CHECK_INT(st->queue_max, 8);
    CHECK_INT(pnb_recorder_close(r, &err), 0);

    check_frames(path, (const float(*)[180])kept, nkept);
    cJSON *j = read_sidecar(path);
    cJSON *gaps = cJSON_GetObjectItem(j, "gaps");
    CHECK_INT(cJSON_GetArraySize(gaps), 3);
    check_gap(gaps, 0, "dropped", 12, 5);
    check_gap(gaps, 1, "invalid", 14, 3);
    check_gap(gaps, 2, "invalid", 15, 1);
    CHECK(cJSON_IsTrue(cJSON_GetObjectItem(j, "complete")));
    CHECK_INT(cJSON_GetNumberValue(cJSON_GetObjectItem(j, "frames")), 15);
    cJSON_Delete(j);
    remove_outputs(path);
    pnb_skeleton_free(&pn);
    pnb_skeleton_free(&skel);
}

static void test_gaps_sidecar(void)
{
    pnb_err err = {0};
    pnb_skeleton pn, skel;
    pnb_skeleton_builtin(&pn, PNB_SKEL_AXIS_STUDIO, PNB_LAYOUT_NODISP, &err);
    pnb_recorder_skeleton(&skel, &pn, 0, &err);
    const char *path = tmp_path("gaps.bvh");
    remove_outputs(path);
    pnb_recorder *r;
    pnb_recorder_opts o = {.rate = 60, .info = {.format = "binary", .wire_values = 186,
                                                .with_reference = 1, .avatar = "Chad",
                                                .avatar_index = 3, .upstream = "h:1"}};
    CHECK_INT(pnb_recorder_open(&r, path, &skel, &o, &err), 0);
    if (!r) return;
    float v[180];
    make_frame(v, 180, 3);
    for (int k = 0; k < 10; k++) pnb_recorder_append(r, v, k * 16 * MS, &err);
    pnb_rec_gap g = {.start_mono_ns = 144 * MS, .end_mono_ns = 1144 * MS,
                     .start_wall_ns = 1700000000000000000LL,
                     .end_wall_ns = 1700000001000000000LL, .disconnected = 1,
                     .reconnects = 1};
    CHECK_INT(pnb_recorder_gap(r, &g, &err), 0);
    CHECK_INT(pnb_recorder_note(r, "frames_other_avatars", 7, &err), 0);
    /* The sidecar is current before close, once the writer has been
     * (flush waits for it): a kill keeps the gap list. */
    CHECK_INT(pnb_recorder_flush(r, &err), 0);
    char side[4096];
    size_t len;
    pnb_recorder_sidecar_for(path, side, sizeof side);
    CHECK_STR(pnb_recorder_sidecar_path(r), side);
    char *text = tu_slurp(side, &len);
    cJSON *j = text ? cJSON_Parse(text) : NULL;
    free(text);
    CHECK(cJSON_IsFalse(cJSON_GetObjectItem(j, "complete")));
    cJSON *gaps = cJSON_GetObjectItem(j, "gaps");
    CHECK_INT(cJSON_GetArraySize(gaps), 1);
    cJSON *g0 = cJSON_GetArrayItem(gaps, 0);
    CHECK_STR(cJSON_GetStringValue(cJSON_GetObjectItem(g0, "kind")), "disconnect");
    CHECK_INT(cJSON_GetNumberValue(cJSON_GetObjectItem(g0, "frames_before")), 10);
    CHECK_NEAR(cJSON_GetNumberValue(cJSON_GetObjectItem(g0, "duration_s")), 1.0, 1e-9);
    CHECK_STR(cJSON_GetStringValue(cJSON_GetObjectItem(g0, "start_wall")),
              "2023-11-14T22:13:20.000Z");
    CHECK_NEAR(cJSON_GetNumberValue(cJSON_GetObjectItem(g0, "end_mono_s")), 1.144, 1e-9);
    cJSON_Delete(j);
    /* FrameIndex restarts: listed at once, up to the cap, then only refused. */
    pnb_rec_restart rs = {.from_index = 9, .to_index = 0, .wall_ns = 1700000002000000000LL};
    CHECK_INT(pnb_recorder_restart(r, &rs, &err), 0);
    CHECK_INT(pnb_recorder_flush(r, &err), 0);
    text = tu_slurp(side, &len);
    j = text ? cJSON_Parse(text) : NULL;
    free(text);
    cJSON *rl = cJSON_GetObjectItem(j, "restarts");
    CHECK_INT(cJSON_GetArraySize(rl), 1);
    cJSON *r0 = cJSON_GetArrayItem(rl, 0);
    CHECK_INT(cJSON_GetNumberValue(cJSON_GetObjectItem(r0, "from_index")), 9);
    CHECK_INT(cJSON_GetNumberValue(cJSON_GetObjectItem(r0, "to_index")), 0);
    CHECK_INT(cJSON_GetNumberValue(cJSON_GetObjectItem(r0, "frames_before")), 10);
    CHECK_STR(cJSON_GetStringValue(cJSON_GetObjectItem(r0, "at_wall")),
              "2023-11-14T22:13:22.000Z");
    cJSON_Delete(j);
    int listed = 1;
    while (listed < PNB_REC_MAX_RESTARTS && pnb_recorder_restart(r, &rs, &err) == 0) listed++;
    CHECK_INT(listed, PNB_REC_MAX_RESTARTS);
    CHECK_INT(pnb_recorder_restart(r, &rs, &err), 1);
    for (int k = 0; k < 5; k++) pnb_recorder_append(r, v, 1200 * MS + k * 16 * MS, &err);
    CHECK_INT(pnb_recorder_close(r, &err), 0);
    text = tu_slurp(side, &len);
    j = text ? cJSON_Parse(text) : NULL;
    free(text);
    CHECK(cJSON_IsTrue(cJSON_GetObjectItem(j, "complete")));
    CHECK_INT(cJSON_GetNumberValue(cJSON_GetObjectItem(j, "frames")), 15);
    CHECK_INT(cJSON_GetNumberValue(cJSON_GetObjectItem(j, "wire_values")), 186);
    CHECK(cJSON_IsTrue(cJSON_GetObjectItem(j, "reference_dropped")));
    CHECK_STR(cJSON_GetStringValue(cJSON_GetObjectItem(j, "avatar")), "Chad");
    CHECK_STR(cJSON_GetStringValue(cJSON_GetObjectItem(j, "frame_time")), "0.01666667");
    cJSON *notes = cJSON_GetObjectItem(j, "notes");
    CHECK_INT(cJSON_GetNumberValue(cJSON_GetObjectItem(notes, "frames_other_avatars")), 7);
    CHECK(cJSON_GetObjectItem(j, "ended_wall") != NULL);
    CHECK_INT(cJSON_GetArraySize(cJSON_GetObjectItem(j, "restarts")), PNB_REC_MAX_RESTARTS);
    cJSON_Delete(j);
    CHECK_INT(strict_frames(path), 15);
    remove_outputs(path);
    pnb_skeleton_free(&pn);
    pnb_skeleton_free(&skel);
}

/* The header's rate and frame count of path, read strictly (-1 frames when
 * it does not read); the values go to vals (caller frees) when not NULL. */
static int strict_rate(const char *path, double *rate, float **vals)
{
    pnb_motion m;
    pnb_err err = {0};
    if (pnb_bvh_read(path, &m, NULL, &err) != 0) {
        fprintf(stderr, "  strict read: %s\n", err.msg);
        return -1;
    }
    int n = m.nframes;
    *rate = m.rate;
    if (vals) {
        *vals = m.values;
        m.values = NULL;
    }
    pnb_motion_free(&m);
    return n;
}

/* pnb_recorder_set_rate: the Frame Time is rewritten in place with frames
 * already in the file, which reads strictly before and after and keeps
 * every frame bit for bit; a shorter text is padded, a wider one refused. */
static void test_set_rate(void)
{
    pnb_err err = {0};
    pnb_skeleton pn, skel;
    pnb_skeleton_builtin(&pn, PNB_SKEL_PN, PNB_LAYOUT_NODISP, &err);
    pnb_recorder_skeleton(&skel, &pn, 0, &err);
    const char *path = tmp_path("setrate.bvh");
    remove_outputs(path);
    pnb_recorder *r;
    pnb_recorder_opts o = {.rate = 60, .sync = 1, .info = {.rate_estimated = 1}};
    CHECK_INT(pnb_recorder_open(&r, path, &skel, &o, &err), 0);
    if (!r) return;
    enum { N = 90 };
    static float vals[N][180];
    int64_t t = 100 * MS;
    for (int k = 0; k < 40; k++, t += 8333333) {
        make_frame(vals[k], 180, k + 100);
        CHECK_INT(pnb_recorder_append(r, vals[k], t, &err), 0);
    }
    CHECK_INT(pnb_recorder_flush(r, &err), 0);
    size_t len0, len1;
    char *before = tu_slurp(path, &len0);
    double rate = 0;
    CHECK_INT(strict_rate(path, &rate, NULL), 40);
    CHECK_NEAR(rate, 60, 0);
    CHECK_NEAR(pnb_recorder_get_stats(r)->rate, 60, 0);

    /* The patch: same size, only the Frame Time bytes differ, no padding
     * for a standard rate, and the sidecar follows at once. */
    CHECK_INT(pnb_recorder_set_rate(r, 120, &err), 0);
    CHECK_INT(pnb_recorder_flush(r, &err), 0); /* the writer's patch done */
    char *after = tu_slurp(path, &len1);
    CHECK_INT(len1, len0);
    int diff = 0;
    for (size_t i = 0; before && after && i < len0 && i < len1; i++) diff += before[i] != after[i];
    CHECK_MSG(diff > 0 && diff <= 10, "%d bytes changed", diff);
    CHECK(after && strstr(after, "\nFrame Time: 0.00833333\n") != NULL);
    free(before);
    free(after);
    float *got = NULL;
    CHECK_INT(strict_rate(path, &rate, &got), 40);
    CHECK_NEAR(rate, 120, 0);
    CHECK(got && memcmp(got, vals, 40 * sizeof vals[0]) == 0);
    free(got);
    CHECK_NEAR(pnb_recorder_get_stats(r)->rate, 120, 0);
    char side[4096];
    size_t len;
    pnb_recorder_sidecar_for(path, side, sizeof side);
    char *text = tu_slurp(side, &len);
    cJSON *j = text ? cJSON_Parse(text) : NULL;
    free(text);
    CHECK_NEAR(cJSON_GetNumberValue(cJSON_GetObjectItem(j, "rate")), 120, 0);
    CHECK_STR(cJSON_GetStringValue(cJSON_GetObjectItem(j, "frame_time")), "0.00833333");
    CHECK(cJSON_IsFalse(cJSON_GetObjectItem(j, "complete")));
    cJSON_Delete(j);

    /* Refused, with nothing changed: a text wider than the 10-character
     * field (an exact 1/47.3 needs 20, 1/0.05 s is "20.00000000"), and
     * rates that are no rate.  The recording goes on. */
    CHECK_INT(pnb_recorder_set_rate(r, 47.3, &err), -1);
    CHECK_MSG(strstr(err.msg, "field has 10") != NULL, "%s", err.msg);
    CHECK_INT(pnb_recorder_set_rate(r, 0.05, &err), -1);
    CHECK_INT(pnb_recorder_set_rate(r, 0, &err), -1);
    CHECK_INT(pnb_recorder_set_rate(r, -30, &err), -1);
    CHECK_INT(pnb_recorder_set_rate(r, NAN, &err), -1);
    CHECK_INT(pnb_recorder_set_rate(r, INFINITY, &err), -1);
    CHECK_NEAR(pnb_recorder_get_stats(r)->rate, 120, 0);
    CHECK_INT(strict_rate(path, &rate, NULL), 40);
    CHECK_NEAR(rate, 120, 0);
    /* A non-standard rate whose 1 / rate has 8 exact decimals fits. */
    double odd = 1.0 / 0.02114165;
    CHECK_INT(pnb_recorder_set_rate(r, odd, &err), 0);
    CHECK_INT(pnb_recorder_flush(r, &err), 0);
    CHECK_INT(strict_rate(path, &rate, NULL), 40);
    CHECK_NEAR(rate, odd, 0);

    /* Frames buffered across a patch land after it unchanged. */
    for (int k = 40; k < N; k++, t += 8333333) {
        make_frame(vals[k], 180, k + 100);
        CHECK_INT(pnb_recorder_append(r, vals[k], t, &err), 0);
        if (k == 60) CHECK_INT(pnb_recorder_set_rate(r, 24, &err), 0);
    }
    CHECK_INT(pnb_recorder_set_rate(r, 120, &err), 0);
    pnb_recorder_set_measured(r, 119.97);
    CHECK_INT(pnb_recorder_close(r, &err), 0);
    got = NULL;
    CHECK_INT(strict_rate(path, &rate, &got), N);
    CHECK_NEAR(rate, 120, 0);
    CHECK(got && memcmp(got, vals, sizeof vals) == 0);
    free(got);
    text = tu_slurp(side, &len);
    j = text ? cJSON_Parse(text) : NULL;
    free(text);
    CHECK(cJSON_IsTrue(cJSON_GetObjectItem(j, "complete")));
    CHECK_NEAR(cJSON_GetNumberValue(cJSON_GetObjectItem(j, "rate")), 120, 0);
    CHECK_NEAR(cJSON_GetNumberValue(cJSON_GetObjectItem(j, "rate_measured")), 119.97, 1e-9);
    CHECK(cJSON_IsTrue(cJSON_GetObjectItem(j, "rate_estimated")));
    CHECK_NEAR(cJSON_GetNumberValue(cJSON_GetObjectItem(j, "duration_s")), N / 120.0, 1e-9);
    cJSON_Delete(j);
    remove_outputs(path);

    /* A file opened at a rate with a wider text keeps that width: a shorter
     * text is padded with spaces, which the reader skips, and the wide one
     * fits again.  Empty and with frames. */
    o.sync = 0;
    o.no_sidecar = 1;
    o.rate = 47.3;
    CHECK_INT(pnb_recorder_open(&r, path, &skel, &o, &err), 0);
    if (!r) return;
    CHECK_INT(pnb_recorder_set_rate(r, 120, &err), 0);
    CHECK_INT(pnb_recorder_flush(r, &err), 0);
    text = tu_slurp(path, &len);
    CHECK(text && strstr(text, "\nFrame Time: 0.00833333          \n") != NULL);
    free(text);
    CHECK_INT(strict_rate(path, &rate, NULL), 0);
    CHECK_NEAR(rate, 120, 0);
    for (int k = 0; k < 10; k++) CHECK_INT(pnb_recorder_append(r, vals[k], t, &err), 0);
    CHECK_INT(pnb_recorder_flush(r, &err), 0);
    got = NULL;
    CHECK_INT(strict_rate(path, &rate, &got), 10);
    CHECK(got && memcmp(got, vals, 10 * sizeof vals[0]) == 0);
    free(got);
    CHECK_INT(pnb_recorder_set_rate(r, 47.3, &err), 0);
    CHECK_INT(pnb_recorder_flush(r, &err), 0);
    CHECK_INT(strict_rate(path, &rate, NULL), 10);
    CHECK_NEAR(rate, 47.3, 1e-9);
    CHECK_INT(pnb_recorder_set_rate(r, 0.5, &err), 0); /* "2.00000000" */
    CHECK_INT(pnb_recorder_flush(r, &err), 0);
    CHECK_INT(strict_rate(path, &rate, NULL), 10);
    CHECK_NEAR(rate, 0.5, 0);
    CHECK_INT(pnb_recorder_close(r, &err), 0);
    remove_outputs(path);
    pnb_skeleton_free(&pn);
    pnb_skeleton_free(&skel);
}

static void test_rate_estimate(void)
{
    static const int rates[] = {24, 25, 30, 50, 60, 90, 100, 120};
    int64_t t[200];
    uint32_t s = 12345;
    for (size_t i = 0; i < PNB_ARRAY_LEN(rates); i++) {
        /* The estimator's table is pnb_true_rate's. */
        CHECK_NEAR(pnb_true_rate(1.0 / rates[i]), rates[i], 0);
        /* Jitter of +-1.5 ms on each arrival, and a few frames in bursts. */
        int64_t period = (int64_t)llround(1e9 / rates[i]);
        for (int k = 0; k < 200; k++) {
            s = s * 1103515245u + 12345u;
            t[k] = k * period + (int64_t)(s >> 8) % 3000000 - 1500000;
            if (k % 17 == 5) t[k] = t[k - 1] + 1000;
        }
        for (int k = 1; k < 200; k++)
            if (t[k] <= t[k - 1]) t[k] = t[k - 1] + 1;
        double measured;
        CHECK_NEAR(pnb_recorder_estimate_rate(t, NULL, 200, &measured), rates[i], 0);
        CHECK_NEAR(measured, rates[i], rates[i] * 0.05);
    }
    for (int k = 0; k < 50; k++) t[k] = k * (int64_t)(1e9 / 47.0);
    CHECK_NEAR(pnb_recorder_estimate_rate(t, NULL, 50, NULL), 47.0, 1e-4);
    CHECK_NEAR(pnb_recorder_estimate_rate(t, NULL, 1, NULL), 0, 0);
    /* A long gap among the intervals does not move the median. */
    for (int k = 0; k < 60; k++) t[k] = k * 8333333LL + (k >= 30 ? 2000000000LL : 0);
    CHECK_NEAR(pnb_recorder_estimate_rate(t, NULL, 60, NULL), 120, 0);

    /* Bunched arrivals, as a loaded loop reads them, each bunch when its
     * last frame was sent: 120 fps in threes with one stamp each (the
     * median interval was 0: no rate), and in pairs 50 us apart after a
     * lone first frame (the median was 16.7 ms: 60).  The newest bunch is
     * cut short, as a window may end inside one. */
    const int64_t p120 = 8333333;
    for (int k = 0; k < 64; k++) t[k] = ((k / 3) * 3 + 2) * p120;
    CHECK_NEAR(pnb_recorder_estimate_rate(t, NULL, 64, NULL), 120, 0);
    for (int k = 0; k < 64; k++) t[k] = (k + 1) / 2 * 2 * p120 + (k % 2 == 0) * 50000;
    CHECK_NEAR(pnb_recorder_estimate_rate(t, NULL, 64, NULL), 120, 0);
    /* Every 5th frame held back and sent with the next (tests/soak/jitter.py). */
    for (int k = 0; k < 64; k++) t[k] = k % 5 == 4 ? (k + 1) * p120 : k * p120 + (k % 5 == 0) * 1000;
    CHECK_NEAR(pnb_recorder_estimate_rate(t, NULL, 64, NULL), 120, 0);
    /* Every frame read at once: nothing to tell, 0. */
    for (int k = 0; k < 64; k++) t[k] = 5000;
    CHECK_NEAR(pnb_recorder_estimate_rate(t, NULL, 64, NULL), 0, 0);

    /* FrameIndex counts what upstream sent: 100 fps with every 4th frame
     * lost on the way reads 75 by arrivals, 100 by index. */
    uint32_t idx[64];
    for (int k = 0, f = 0; k < 64; k++, f++) {
        if (f % 4 == 3) f++;
        idx[k] = 4000000000u + (uint32_t)f; /* wraps past 2^32 on the way */
        t[k] = f * 10000000LL;
    }
    double m = 0;
    CHECK_NEAR(pnb_recorder_estimate_rate(t, idx, 64, &m), 100, 0);
    CHECK_NEAR(m, 100, 1e-6);
    CHECK_NEAR(pnb_recorder_estimate_rate(t, NULL, 64, &m), 75, 1.0);
    /* An index that jumps back (a loop of the take) is not a count. */
    idx[30] = 7;
    CHECK_NEAR(pnb_recorder_estimate_rate(t, idx, 64, NULL), 75, 1.0);

    /* A few early frames are not snapped: 24 fps with the 5th frame read
     * 8 ms early (25.2 by the span) would be 25. */
    for (int k = 0; k < 5; k++) t[k] = k * 41666667LL - (k == 4) * 8000000LL;
    double early = pnb_recorder_estimate_rate(t, NULL, 5, &m);
    CHECK_MSG(early != 25 && early == m, "5 early frames of 24 fps: %g (measured %g)", early, m);
    /* Snapping only when close: 115 fps over 1.7 s stays 115. */
    for (int k = 0; k < 200; k++) t[k] = k * (int64_t)(1e9 / 115.0);
    CHECK_NEAR(pnb_recorder_estimate_rate(t, NULL, 200, NULL), 115, 1e-3);
    CHECK_NEAR(pnb_recorder_snap_rate(117.0), 120, 0);
    CHECK_NEAR(pnb_recorder_snap_rate(116.0), 116, 0);
}

static void test_skeleton_layouts(void)
{
    pnb_err err = {0};
    pnb_skeleton pn, out;
    pnb_skeleton_builtin(&pn, PNB_SKEL_PN, PNB_LAYOUT_NODISP, &err);
    /* A base with another rotation order on one joint keeps it. */
    pn.joints[5].nch = 3;
    pn.joints[5].ch[0] = PNB_CH_ZROT;
    pn.joints[5].ch[1] = PNB_CH_XROT;
    pn.joints[5].ch[2] = PNB_CH_YROT;
    pn.joints[7].nch = 0; /* a fixed joint in the base gets YXZ */
    pnb_skeleton_layout(&pn);
    CHECK_INT(pnb_recorder_skeleton(&out, &pn, 1, &err), 0);
    CHECK_INT(out.nchannels, 354);
    CHECK_INT(pnb_skeleton_wire_values(&out, 0), 354);
    CHECK_INT(out.joints[5].ch[3], PNB_CH_ZROT);
    CHECK_INT(out.joints[5].ch[5], PNB_CH_YROT);
    CHECK_INT(out.joints[7].ch[3], PNB_CH_YROT);
    CHECK_INT(out.joints[7].ch[4], PNB_CH_XROT);
    CHECK_NEAR(out.joints[5].offset[1], pn.joints[5].offset[1], 0);
    pnb_skeleton_free(&out);
    CHECK_INT(pnb_recorder_skeleton(&out, &pn, 0, &err), 0);
    CHECK_INT(out.nchannels, 180);
    CHECK_INT(pnb_skeleton_wire_values(&out, 1), 186);
    CHECK_INT(out.joints[0].ch[0], PNB_CH_XPOS);
    CHECK_INT(out.joints[1].nch, 3);
    pnb_skeleton_free(&out);
    pn.njoints = 21;
    CHECK_INT(pnb_recorder_skeleton(&out, &pn, 0, &err), -1);
    CHECK(strstr(err.msg, "59") != NULL);
    pn.njoints = 59;
    pnb_skeleton_free(&pn);

    char buf[64];
    CHECK_INT(pnb_recorder_sidecar_for("a/take.bvh", buf, sizeof buf), 0);
    CHECK_STR(buf, "a/take.json");
    CHECK_INT(pnb_recorder_sidecar_for("take", buf, sizeof buf), 0);
    CHECK_STR(buf, "take.json");
    CHECK_INT(pnb_recorder_sidecar_for("take.bvh", buf, 6), -1);
}

int main(void)
{
    const char *t = getenv("PNB_TEST_TMP");
    snprintf(tmpdir, sizeof tmpdir, "%s/recorder", t && *t ? t : "/tmp");
    if (t && *t) mkdir(t, 0755);
    mkdir(tmpdir, 0755);
    test_roundtrip();
    test_flush_and_kill_shapes();
    test_slow_disk_gaps();
    test_write_error();
    test_gaps_sidecar();
    test_set_rate();
    test_rate_estimate();
    test_skeleton_layouts();
    return check_summary("test_recorder");
}
