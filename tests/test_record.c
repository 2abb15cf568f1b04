/* End to end, over loopback: `pnbridge play` streams a take, `pnbridge
 * record` records it, and the recording must equal the take.
 *
 * play broadcasts whether or not anyone listens, so the recorder joins the
 * looping take somewhere: a recording of exactly one loop's length must be
 * every source frame once, in order, from some offset (ru_match_loop).
 *
 * Covered here: round trips in text, binary and binary-old with 180 and 354
 * values (synthetic always; the real Axis takes when the shared data is
 * there), a stream with reference values, avatar selection by name, --raw,
 * --force, a reconnect after play is killed and restarted (the gap in the
 * sidecar), a file size limit (disk full), and the usage errors.  The TCP
 * torture, garbage and SIGKILL tests (also a kill while the rate is still
 * being measured) are in test_record_torture.c.
 */
#include <cjson/cJSON.h>

#include "net/rawcap.h"
#include "src/axis/axis.h"
#include "tests/support/record_util.h"

static char port_s[16];

static const char *upstream_arg(int port)
{
    snprintf(port_s, sizeof port_s, "127.0.0.1:%d", port);
    return port_s;
}

/* play --port PORT --loop [extra...] FILE; returns its pid.  With *port 0
 * play picks a free port, read back from its log into *port (-1 if none). */
static pid_t start_play(int *port, const char *log, const char *file, const char *const *extra)
{
    char ps[16];
    snprintf(ps, sizeof ps, "%d", *port);
    const char *argv[32] = {ru_bin, "play", "--port", ps, "--loop"};
    int n = 5;
    for (; extra && *extra && n < 28; extra++) argv[n++] = *extra;
    argv[n++] = file;
    argv[n] = NULL;
    pid_t pid = ru_spawn(argv, log, 0);
    if (*port == 0) *port = ru_play_port(log, 10);
    return pid;
}

static int stop_play(pid_t pid)
{
    kill(pid, SIGTERM);
    return ru_wait(pid, 10);
}

static int check_frame_time(const char *path, double rate)
{
    char want[64];
    snprintf(want, sizeof want, "\nFrame Time: %.8f\n", 1.0 / rate);
    char *text = tu_slurp(path, NULL);
    int ok = text && strstr(text, want) != NULL;
    free(text);
    return ok;
}

/* Plays src (in format, with play_extra) and records exactly one loop of it
 * (with rec_extra); the recording must be the loop, each value within
 * rel_tol (bit-exact when negative), at the source's true rate. */
static void roundtrip(const char *name, const char *src_path, const char *const *play_extra,
                      const char *const *rec_extra, double rel_tol)
{
    pnb_motion src, rec;
    if (ru_read(src_path, &src, 0) != 0) {
        CHECK_MSG(0, "%s: cannot read the source", name);
        return;
    }
    int port = 0;
    const char *plog = ru_path("%s.play.log", name), *rlog = ru_path("%s.rec.log", name);
    const char *out = ru_path("%s.bvh", name);
    pid_t play = start_play(&port, plog, src_path, play_extra);
    char dur[32];
    snprintf(dur, sizeof dur, "%.9g", src.nframes / src.rate);
    const char *argv[32] = {ru_bin, "record", "--upstream", upstream_arg(port), "-o", out,
                            "--duration", dur};
    int n = 8;
    for (; rec_extra && *rec_extra && n < 30; rec_extra++) argv[n++] = *rec_extra;
    argv[n] = NULL;
    int rc = ru_run(argv, rlog, 30);
    CHECK_MSG(rc == 0, "%s: record exited %d", name, rc);
    CHECK_MSG(stop_play(play) == 0, "%s: play did not stop cleanly", name);
    if (rc != 0 || ru_read(out, &rec, 0) != 0) {
        ru_show_log("record", rlog);
        ru_show_log("play", plog);
        CHECK_MSG(0, "%s: no recording", name);
        pnb_motion_free(&src);
        return;
    }
    CHECK_INT(rec.nframes, src.nframes);
    CHECK_NEAR(rec.rate, src.rate, 0);
    CHECK_MSG(check_frame_time(out, src.rate), "%s: Frame Time is not 1/%g", name, src.rate);
    int off = ru_match_loop(&rec, 0, rec.nframes, &src, rel_tol);
    CHECK_MSG(off >= 0, "%s: the recording is not the source", name);
    printf("%s: %d frames, %g fps, source offset %d\n", name, rec.nframes, rec.rate, off);
    pnb_motion_free(&rec);
    pnb_motion_free(&src);
}

/* A copy of the first `frames` frames of a shared take, in the scratch
 * folder (derived data stays out of the repository). */
static const char *trimmed(const char *src, int frames, const char *name)
{
    pnb_motion m;
    pnb_err err = {0};
    if (ru_read(src, &m, 0) != 0) return NULL;
    if (m.nframes > frames) m.nframes = frames;
    const char *out = ru_path("%s", name);
    int rc = pnb_bvh_write_file(out, &m, &err);
    pnb_motion_free(&m);
    return rc == 0 ? out : NULL;
}

/* Rounds a BVH's values to dec decimals in place, as a take written by
 * Axis holds them: text then goes out at those decimals and reads back
 * bit-identical. */
static int quantize(const char *path, int dec)
{
    pnb_motion m;
    pnb_err err = {0};
    if (ru_read(path, &m, 0) != 0) return -1;
    double scale = pow(10.0, dec);
    size_t n = (size_t)m.nframes * (size_t)m.skel.nchannels;
    for (size_t i = 0; i < n; i++) m.values[i] = (float)(round((double)m.values[i] * scale) / scale);
    int rc = pnb_bvh_write_file(path, &m, &err);
    pnb_motion_free(&m);
    return rc;
}

static void test_roundtrips(void)
{
    const char *syn = ru_path("synthetic180.bvh");
    const char *syn354 = ru_path("synthetic354.bvh");
    CHECK_INT(ru_write_synthetic(syn, PNB_LAYOUT_NODISP, 120, 120, 1), 0);
    CHECK_INT(ru_write_synthetic(syn354, PNB_LAYOUT_DISP, 60, 60, 2), 0);
    CHECK_INT(quantize(syn354, 6), 0);
    const char *bin[] = {"--format", "binary", NULL};
    const char *old[] = {"--format", "binary-old", NULL};
    const char *text[] = {"--format", "text", NULL};
    const char *text6[] = {"--format", "text", NULL}; /* the file's 6 decimals */
    const char *quiet[] = {NULL}; /* logs go to a file, kept when a check fails */
    roundtrip("syn-binary-180", syn, bin, quiet, -1);
    roundtrip("syn-text6-354", syn354, text6, quiet, -1);

    const char *data = check_shared_data();
    if (!data) return;
    char gold[4096], cyx[4096];
    snprintf(gold, sizeof gold, "%s/axis-neuron/goldnotch-take-120fps-nodisp.bvh", data);
    snprintf(cyx, sizeof cyx, "%s/axis-neuron/cyx69-take-60fps-disp.bvh", data);
    const char *gold150 = trimmed(gold, 150, "goldnotch-150.bvh");
    const char *cyx90 = trimmed(cyx, 90, "cyx69-90.bvh");
    CHECK(gold150 && cyx90);
    if (!gold150 || !cyx90) return;
    /* Text at Axis's 6 significant digits: within half a unit of the 6th. */
    const char *with_skel[] = {"--skeleton", gold, NULL};
    roundtrip("gold-text-180", gold150, text, with_skel, 5.01e-6);
    roundtrip("gold-binary-180", gold150, bin, quiet, -1);
    roundtrip("cyx-binary-old-354", cyx, old, quiet, -1);
    roundtrip("cyx-text-354", cyx90, text, quiet, 5.01e-6);

    /* --skeleton FILE: the file's offsets went into the recording. */
    pnb_motion g, r;
    if (ru_read(gold, &g, 0) == 0 && ru_read(ru_path("gold-text-180.bvh"), &r, 0) == 0) {
        CHECK_INT(r.skel.njoints, g.skel.njoints);
        int same = 1;
        for (int i = 0; i < g.skel.njoints && i < r.skel.njoints; i++)
            for (int k = 0; k < 3; k++)
                same &= g.skel.joints[i].offset[k] == r.skel.joints[i].offset[k];
        CHECK_MSG(same, "the recording's offsets are not those of --skeleton FILE");
        pnb_motion_free(&r);
    }
    pnb_motion_free(&g);
}

/* Reference values on the wire are left out of the BVH; --raw keeps every
 * byte received; --force replaces an existing recording. */
static void test_reference_raw_force(void)
{
    const char *syn = ru_path("synthetic-ref.bvh");
    CHECK_INT(ru_write_synthetic(syn, PNB_LAYOUT_NODISP, 60, 60, 3), 0);
    const char *out = ru_path("ref.bvh"), *raw = ru_path("ref.raw");
    FILE *f = fopen(out, "w");
    fputs("old take\n", f);
    fclose(f);
    const char *play_extra[] = {"--format", "binary", "--reference", NULL};
    const char *rec_extra[] = {"--force", "--raw", raw, "--quiet", NULL};
    roundtrip("ref", syn, play_extra, rec_extra, -1);
    char *side = tu_slurp(ru_path("ref.json"), NULL);
    cJSON *j = side ? cJSON_Parse(side) : NULL;
    free(side);
    CHECK_INT(cJSON_GetNumberValue(cJSON_GetObjectItem(j, "wire_values")), 186);
    CHECK(cJSON_IsTrue(cJSON_GetObjectItem(j, "reference_dropped")));
    CHECK(cJSON_IsTrue(cJSON_GetObjectItem(j, "complete")));
    cJSON_Delete(j);

    /* The raw capture decodes to the recorded frames (plus any received
     * after --duration was reached), reference values in front. */
    pnb_motion rec;
    net_rawcap_reader rd;
    pnb_err err = {0};
    pnb_axis_decoder *dec = pnb_axis_decoder_create(NULL, &err);
    if (ru_read(out, &rec, 0) != 0 || net_rawcap_reader_open(&rd, raw, &err) != 0 || !dec) {
        CHECK_MSG(0, "raw capture: %s", err.msg);
        pnb_axis_decoder_destroy(dec);
        return;
    }
    uint64_t t, last_t = 0;
    const uint8_t *data;
    size_t len;
    int k = 0, same = 1, ordered = 1;
    while (net_rawcap_reader_next(&rd, &t, &data, &len, &err) == 1) {
        ordered &= t >= last_t;
        last_t = t;
        pnb_axis_decoder_feed(dec, data, len, &err);
        pnb_axis_frame fr;
        while (pnb_axis_decoder_next(dec, &fr) == 1) {
            if (k < rec.nframes)
                same &= fr.nvalues == 186 &&
                        ru_frame_eq(rec.values + (size_t)k * 180, fr.values + 6, 180, -1);
            k++;
        }
    }
    CHECK(ordered);
    CHECK_MSG(same && k >= rec.nframes, "raw capture: %d frames, recording %d", k, rec.nframes);
    net_rawcap_reader_close(&rd);
    pnb_axis_decoder_destroy(dec);
    pnb_motion_free(&rec);
}

/* --raw on a slow disk (PNB_RAW_TEST_DELAY_MS: each push to the kernel
 * takes 300 ms) never holds the loop that reads the stream: the recording
 * is the take, frame for frame, with no stall listed in its sidecar (each
 * push on the loop was a 300 ms silence), and the capture holds every
 * frame. */
static void test_raw_slow_disk(void)
{
    const char *syn = ru_path("synthetic-rawslow.bvh");
    CHECK_INT(ru_write_synthetic(syn, PNB_LAYOUT_NODISP, 120, 360, 6), 0);
    const char *raw = ru_path("rawslow.raw");
    const char *play_extra[] = {"--format", "binary", NULL};
    const char *rec_extra[] = {"--force", "--raw", raw, "--quiet", NULL};
    setenv("PNB_RAW_TEST_DELAY_MS", "300", 1);
    roundtrip("rawslow", syn, play_extra, rec_extra, -1);
    unsetenv("PNB_RAW_TEST_DELAY_MS");
    char *side = tu_slurp(ru_path("rawslow.json"), NULL);
    cJSON *j = side ? cJSON_Parse(side) : NULL;
    free(side);
    int gaps = cJSON_GetArraySize(cJSON_GetObjectItem(j, "gaps"));
    printf("rawslow: %d gaps in the sidecar\n", gaps);
    CHECK_MSG(j != NULL && gaps == 0, "rawslow: %d gaps in the sidecar (want none)", gaps);
    cJSON_Delete(j);

    net_rawcap_reader rd;
    pnb_err err = {0};
    pnb_axis_decoder *dec = pnb_axis_decoder_create(NULL, &err);
    int frames = 0;
    if (dec && net_rawcap_reader_open(&rd, raw, &err) == 0) {
        uint64_t t;
        const uint8_t *data;
        size_t len;
        while (net_rawcap_reader_next(&rd, &t, &data, &len, &err) == 1) {
            pnb_axis_decoder_feed(dec, data, len, &err);
            pnb_axis_frame fr;
            while (pnb_axis_decoder_next(dec, &fr) == 1) frames++;
        }
        net_rawcap_reader_close(&rd);
    }
    pnb_axis_decoder_destroy(dec);
    CHECK_MSG(frames >= 360, "rawslow: the capture holds %d frames (want 360)", frames);
}

/* Two avatars on one stream: --avatar picks one by name. */
static void test_avatar(void)
{
    const char *a = ru_path("av-a.bvh"), *b = ru_path("av-b.bvh");
    CHECK_INT(ru_write_synthetic(a, PNB_LAYOUT_NODISP, 60, 60, 4), 0);
    CHECK_INT(ru_write_synthetic(b, PNB_LAYOUT_NODISP, 60, 60, 5), 0);
    CHECK_INT(quantize(a, 5), 0);
    CHECK_INT(quantize(b, 5), 0);
    const char *play_extra[] = {"--format", "text", "--avatar", "Bob",
                                "--avatar", "Alice", "--multi", a, NULL};
    const char *rec_extra[] = {"--avatar", "Alice", "--quiet", NULL};
    /* play's main file b is Bob, the --multi file a is Alice. */
    pnb_motion ma;
    int port = 0;
    pid_t play = start_play(&port, ru_path("av.play.log"), b, play_extra);
    const char *out = ru_path("av.bvh");
    const char *argv[] = {ru_bin, "record", "--upstream", upstream_arg(port), "-o", out,
                          "--duration", "1", rec_extra[0], rec_extra[1], rec_extra[2], NULL};
    int rc = ru_run(argv, ru_path("av.rec.log"), 20);
    stop_play(play);
    CHECK_INT(rc, 0);
    pnb_motion rec;
    if (rc == 0 && ru_read(out, &rec, 0) == 0 && ru_read(a, &ma, 0) == 0) {
        pnb_motion mb;
        CHECK_INT(rec.nframes, 60);
        CHECK_MSG(ru_match_loop(&rec, 0, rec.nframes, &ma, -1) >= 0, "not Alice's frames");
        char *side = tu_slurp(ru_path("av.json"), NULL);
        CHECK(side && strstr(side, "\"avatar\":\t\"Alice\""));
        free(side);
        if (ru_read(b, &mb, 0) == 0) {
            fprintf(stderr, "  (expecting no match with Bob:)\n");
            CHECK(ru_match_loop(&rec, 0, 1, &mb, -1) < 0);
            pnb_motion_free(&mb);
        }
        pnb_motion_free(&ma);
        pnb_motion_free(&rec);
    } else {
        ru_show_log("record", ru_path("av.rec.log"));
        ru_show_log("play", ru_path("av.play.log"));
    }
}

/* play is paused (SIGSTOP), then killed and restarted on the same port:
 * the recording goes on in the same file, and the sidecar lists a stall
 * and a disconnect. */
static void test_reconnect(void)
{
    const char *syn = ru_path("syn-reconnect.bvh");
    CHECK_INT(ru_write_synthetic(syn, PNB_LAYOUT_NODISP, 120, 120, 6), 0);
    const char *bin[] = {"--format", "binary", NULL};
    int port = 0;
    const char *out = ru_path("reconnect.bvh"), *rlog = ru_path("reconnect.rec.log");
    pid_t play = start_play(&port, ru_path("reconnect.play1.log"), syn, bin);
    const char *argv[] = {ru_bin, "record", "--upstream", upstream_arg(port), "-o", out, NULL};
    pid_t rec_pid = ru_spawn(argv, rlog, 0);
    CHECK_INT(ru_wait_file(out, 10), 0);
    ru_sleep_ms(300);
    kill(play, SIGSTOP); /* the connection stays up, the frames stop */
    ru_sleep_ms(400);
    kill(play, SIGCONT);
    ru_sleep_ms(300);
    kill(play, SIGKILL);
    ru_wait(play, 5);
    ru_sleep_ms(500);
    play = start_play(&port, ru_path("reconnect.play2.log"), syn, bin);
    ru_sleep_ms(1800); /* the backoff reaches 800 ms; then a second of frames */
    kill(rec_pid, SIGINT);
    int rc = ru_wait(rec_pid, 10);
    stop_play(play);
    CHECK_INT(rc, 0);
    pnb_motion src, rec;
    char *side = tu_slurp(ru_path("reconnect.json"), NULL);
    cJSON *j = side ? cJSON_Parse(side) : NULL;
    free(side);
    if (rc != 0 || !j || ru_read(out, &rec, 0) != 0 || ru_read(syn, &src, 0) != 0) {
        ru_show_log("record", rlog);
        CHECK_MSG(0, "reconnect: no recording or sidecar");
        cJSON_Delete(j);
        return;
    }
    CHECK(cJSON_IsTrue(cJSON_GetObjectItem(j, "complete")));
    CHECK_INT(cJSON_GetNumberValue(cJSON_GetObjectItem(j, "frames")), rec.nframes);
    cJSON *notes = cJSON_GetObjectItem(j, "notes");
    CHECK_INT(cJSON_GetNumberValue(cJSON_GetObjectItem(notes, "connections")), 2);
    cJSON *gaps = cJSON_GetObjectItem(j, "gaps");
    CHECK_INT(cJSON_GetArraySize(gaps), 2);
    static const char *const kinds[2] = {"stall", "disconnect"};
    static const double lo[2] = {0.3, 0.5}, hi[2] = {1.5, 3.5};
    int before[2] = {0, 0};
    for (int i = 0; i < 2 && cJSON_GetArraySize(gaps) == 2; i++) {
        cJSON *g = cJSON_GetArrayItem(gaps, i);
        CHECK_STR(cJSON_GetStringValue(cJSON_GetObjectItem(g, "kind")), kinds[i]);
        double dur = cJSON_GetNumberValue(cJSON_GetObjectItem(g, "duration_s"));
        double wall = cJSON_GetNumberValue(cJSON_GetObjectItem(g, "end_unix_s")) -
                      cJSON_GetNumberValue(cJSON_GetObjectItem(g, "start_unix_s"));
        double mono = cJSON_GetNumberValue(cJSON_GetObjectItem(g, "end_mono_s")) -
                      cJSON_GetNumberValue(cJSON_GetObjectItem(g, "start_mono_s"));
        CHECK_MSG(dur >= lo[i] && dur < hi[i], "%s of %.3f s", kinds[i], dur);
        CHECK_NEAR(wall, dur, 0.05);
        CHECK_NEAR(mono, dur, 1e-6);
        CHECK(cJSON_GetStringValue(cJSON_GetObjectItem(g, "start_wall")) != NULL);
        before[i] = (int)cJSON_GetNumberValue(cJSON_GetObjectItem(g, "frames_before"));
        printf("reconnect: %s of %.3f s after %d frames\n", kinds[i], dur, before[i]);
    }
    /* Three runs of consecutive frames: before the stall (~0.3 s at 120
     * fps: the file appears with the first frame), between stall and kill
     * (~0.3 s), after the restart (~1 s). */
    int cut[4] = {0, before[0], before[1], rec.nframes};
    for (int k = 0; k < 3; k++) {
        CHECK_MSG(cut[k + 1] - cut[k] >= 20, "run %d: frames %d..%d", k, cut[k], cut[k + 1]);
        CHECK_MSG(ru_match_loop(&rec, cut[k], cut[k + 1], &src, -1) >= 0,
                  "run %d: frames %d..%d are not consecutive source frames", k, cut[k],
                  cut[k + 1]);
    }
    printf("reconnect: %d frames in all\n", rec.nframes);
    cJSON_Delete(j);
    pnb_motion_free(&rec);
    pnb_motion_free(&src);
}

/* A file size limit stands in for a full disk: record stops with a clear
 * error, exit 1, and the frames already written stay readable. */
static void test_disk_full(void)
{
    const char *syn = ru_path("syn-full.bvh");
    CHECK_INT(ru_write_synthetic(syn, PNB_LAYOUT_NODISP, 120, 120, 7), 0);
    const char *bin[] = {"--format", "binary", NULL};
    int port = 0;
    const char *out = ru_path("full.bvh"), *rlog = ru_path("full.rec.log");
    pid_t play = start_play(&port, ru_path("full.play.log"), syn, bin);
    const char *argv[] = {ru_bin, "record", "--upstream", upstream_arg(port), "-o", out,
                          "--quiet", NULL};
    pid_t rec_pid = ru_spawn(argv, rlog, 60000);
    int rc = ru_wait(rec_pid, 20);
    stop_play(play);
    CHECK_INT(rc, 1);
    char *log = tu_slurp(rlog, NULL);
    CHECK_MSG(log && strstr(log, "File too large") && strstr(log, "stays readable"),
              "disk full message: %s", log ? log : "(none)");
    free(log);
    pnb_motion src, rec;
    if (ru_read(out, &rec, 0) == 0 && ru_read(syn, &src, 0) == 0) {
        CHECK_MSG(rec.nframes > 10, "only %d frames before the limit", rec.nframes);
        CHECK(ru_match_loop(&rec, 0, rec.nframes, &src, -1) >= 0);
        struct stat st;
        stat(out, &st);
        CHECK(st.st_size <= 60000);
        printf("disk full: %d frames kept in %lld bytes\n", rec.nframes, (long long)st.st_size);
        pnb_motion_free(&rec);
        pnb_motion_free(&src);
    } else {
        CHECK_MSG(0, "the file left by a full disk does not read strictly");
    }
}

/* Each bad option exits 2 naming the problem; an existing output exits 1
 * with one line. */
static void test_usage(void)
{
    const char *out = ru_path("usage.bvh");
    unlink(out);
    struct {
        const char *args[6];
        const char *reason;
    } cases[] = {
        {{"-o", out, "--upstream", "nohostport"}, "bad --upstream"},
        {{"-o", out, "--upstream", "h:70000"}, "bad --upstream"},
        {{"--duration", "1"}, "missing -o"},
        {{"-o", out, "--duration", "-1"}, "bad --duration"},
        {{"-o", out, "--duration", "1x"}, "bad --duration"},
        {{"-o", out, "--rate", "0"}, "bad --rate"},
        {{"-o", out, "--avatar", ""}, "bad --avatar"},
        {{"-o", out, "--skeleton", "nosuch"}, "--skeleton 'nosuch'"},
        {{"-o", out, "--bogus"}, "unknown option '--bogus'"},
        {{"-o", out, "extra"}, "unexpected argument 'extra'"},
        {{"-o"}, "needs a value"},
        {{"-o", out, "--raw", out}, "--raw needs a file"},
    };
    for (size_t i = 0; i < PNB_ARRAY_LEN(cases); i++) {
        const char *argv[10] = {ru_bin, "record"};
        int n = 2;
        for (int k = 0; k < 6 && cases[i].args[k]; k++) argv[n++] = cases[i].args[k];
        argv[n] = NULL;
        const char *log = ru_path("usage%zu.log", i);
        int rc = ru_run(argv, log, 10);
        char *text = tu_slurp(log, NULL);
        CHECK_MSG(rc == 2 && text && strstr(text, cases[i].reason),
                  "case %zu (%s): exit %d, stderr: %.200s", i, cases[i].reason, rc,
                  text ? text : "");
        free(text);
    }
    CHECK(access(out, F_OK) != 0);

    const char *skel59 = ru_path("usage-21.bvh");
    pnb_motion m;
    memset(&m, 0, sizeof m);
    CHECK_INT(ru_write_synthetic(skel59, PNB_LAYOUT_NODISP, 30, 2, 0), 0);
    if (ru_read(skel59, &m, 0) == 0) {
        pnb_err err = {0};
        m.skel.njoints = 21; /* a skeleton the stream cannot fill */
        pnb_skeleton_layout(&m.skel);
        m.nframes = 0;
        pnb_bvh_write_file(skel59, &m, &err);
        m.skel.njoints = 59;
        pnb_motion_free(&m);
        const char *argv[] = {ru_bin, "record", "-o", out, "--skeleton", skel59, NULL};
        const char *log = ru_path("usage-skel.log");
        int rc = ru_run(argv, log, 10);
        char *text = tu_slurp(log, NULL);
        CHECK_MSG(rc == 2 && text && strstr(text, "21 joints"), "21-joint skeleton: %d %s", rc,
                  text ? text : "");
        free(text);
    }

    /* Existing files: one line, exit 1, the file untouched. */
    const char *exists[] = {out, ru_path("usage.json"), ru_path("usage.raw")};
    for (size_t i = 0; i < 3; i++) {
        FILE *f = fopen(exists[i], "w");
        fputs("precious\n", f);
        fclose(f);
        const char *argv[] = {ru_bin, "record", "-o", out, "--raw", ru_path("usage.raw"), NULL};
        const char *log = ru_path("usage-exists.log");
        int rc = ru_run(argv, log, 10);
        char *text = tu_slurp(log, NULL), *content = tu_slurp(exists[i], NULL);
        int lines = 0;
        for (char *p = text; p && *p; p++) lines += *p == '\n';
        CHECK_MSG(rc == 1 && lines == 1 && strstr(text, "exists"), "existing %s: exit %d: %s",
                  exists[i], rc, text ? text : "");
        CHECK(content && strcmp(content, "precious\n") == 0);
        free(text);
        free(content);
        unlink(exists[i]);
    }
}

int main(void)
{
    int rc = ru_init("test_record");
    if (rc) return rc;
    int64_t t0 = ru_now_ns();
    test_usage();
    test_roundtrips();
    test_reference_raw_force();
    test_raw_slow_disk();
    test_avatar();
    test_reconnect();
    test_disk_full();
    printf("test_record: %.1f s\n", (double)(ru_now_ns() - t0) / 1e9);
    ru_cleanup();
    return check_summary("test_record");
}
