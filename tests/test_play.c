/* `pnbridge play` end to end over loopback: the real binary serves small
 * synthetic PN files written here, and plain socket clients decode what
 * arrives with the src/axis/axis.h decoder.
 *
 * Frames are told apart by their first value (the root's Xposition, which
 * the generator sets to the frame number, exact in any format), so a client
 * that joins mid-take still knows which file frame each one is.
 */
#include "tests/support/play_client.h"

#include "net/rawcap.h"
#include "src/bvh/bvh.h"
#include "src/bvh/skeleton.h"
#include "tests/support/check.h"

#define SALT_B 10000 /* second avatar: root Xposition = frame + SALT_B */

static char path_a[1200], path_b[1200], path_b60[1200], path_c[1200], path_d[1200],
    path_e[1200], path_raw[1200];
static pnb_motion mot_a, mot_b, mot_c, mot_d, mot_e; /* the files as read back */

static float gen_value(int f, int c, int salt)
{
    if (c == 0) return (float)(f + salt);
    /* One decimal, at most 4 digits: exact in 6-digit text. */
    return (float)(((f * 7 + c * 13 + salt * 101) % 3600) - 1800) / 10.0f;
}

static int write_pn(const char *path, pnb_layout layout, int nframes, double rate, int salt,
                    pnb_motion *back)
{
    pnb_err err = {0};
    pnb_motion m;
    memset(&m, 0, sizeof m);
    if (pnb_skeleton_builtin(&m.skel, PNB_SKEL_PN, layout, &err) != 0) goto fail;
    m.nframes = nframes;
    m.rate = rate;
    m.frame_time = 1.0 / rate;
    m.values = malloc((size_t)nframes * (size_t)m.skel.nchannels * sizeof(float));
    if (!m.values) goto fail;
    for (int f = 0; f < nframes; f++)
        for (int c = 0; c < m.skel.nchannels; c++)
            m.values[(size_t)f * (size_t)m.skel.nchannels + (size_t)c] = gen_value(f, c, salt);
    if (pnb_bvh_write_file(path, &m, &err) != 0) goto fail;
    pnb_motion_free(&m);
    if (pnb_bvh_read(path, back, NULL, &err) != 0) goto fail;
    return 0;
fail:
    fprintf(stderr, "cannot make %s: %s\n", path, err.msg);
    pnb_motion_free(&m);
    return -1;
}

static const float *file_frame(const pnb_motion *m, int f)
{
    return m->values + (size_t)f * (size_t)m->skel.nchannels;
}

/* What --displacement on should send for file frame f of a 180-value file:
 * each bone's position (its OFFSET where the file has none) then rotations. */
static void expect_disp_on(const pnb_motion *m, int f, float *out)
{
    const float *in = file_frame(m, f);
    int n = 0;
    for (int j = 0; j < m->skel.njoints; j++) {
        const pnb_joint *jt = &m->skel.joints[j];
        if (jt->nch == 3)
            for (int a = 0; a < 3; a++) out[n++] = (float)jt->offset[a];
        for (int c = 0; c < jt->nch; c++) out[n++] = in[jt->ch_start + c];
    }
}

/* What --displacement off should send for a 354-value file: the root's six,
 * then the rotations (the last three channels) of every other bone. */
static void expect_disp_off(const pnb_motion *m, int f, float *out)
{
    const float *in = file_frame(m, f);
    int n = 0;
    for (int j = 0; j < m->skel.njoints; j++) {
        const pnb_joint *jt = &m->skel.joints[j];
        for (int c = j == 0 ? 0 : jt->nch - 3; c < jt->nch; c++) out[n++] = in[jt->ch_start + c];
    }
}

/* Runs play with args, connects nclients, collects until EOF.  Returns the
 * exit code of play (or -1). */
static int run_play(const char *tag, const char *const *args, pc_stream *streams, int nclients,
                    pc_proc *proc_out)
{
    pc_proc proc;
    if (pc_spawn(&proc, tag, args, 1) != 0) {
        CHECK_MSG(0, "%s: play did not start", tag);
        return -1;
    }
    int fds[4];
    pnb_axis_decoder *dec[4];
    for (int i = 0; i < nclients; i++) {
        fds[i] = pc_connect(proc.port, 0);
        dec[i] = pnb_axis_decoder_create(NULL, NULL);
        memset(&streams[i], 0, sizeof streams[i]);
    }
    for (int i = 0; i < nclients; i++) {
        CHECK_MSG(fds[i] >= 0, "%s: client %d cannot connect", tag, i);
        if (fds[i] >= 0) pc_collect(fds[i], dec[i], &streams[i], 5000);
        const pnb_axis_stats *st = pnb_axis_decoder_stats(dec[i]);
        CHECK_MSG(st->skipped_bytes == 0 && st->rejected_frames == 0,
                  "%s: client %d: %llu bytes skipped, %llu frames rejected", tag, i,
                  (unsigned long long)st->skipped_bytes,
                  (unsigned long long)st->rejected_frames);
        CHECK_MSG(streams[i].eof, "%s: client %d saw no end of stream", tag, i);
        pnb_axis_decoder_destroy(dec[i]);
        if (fds[i] >= 0) close(fds[i]);
    }
    int code = pc_wait(&proc, 10000);
    if (proc_out) *proc_out = proc;
    return code;
}

/* Checks that s holds consecutive frames of m (avatar 0 only when stride 1)
 * ending at its last frame; returns the first frame number or -1. */
static int check_consecutive(const char *tag, const pc_stream *s, const pnb_motion *m, int salt,
                             int value_offset)
{
    CHECK_MSG(s->n >= 20, "%s: only %zu frames arrived", tag, s->n);
    if (s->n == 0) return -1;
    int first = (int)s->f[0].values[value_offset] - salt;
    int bad = 0;
    for (size_t i = 0; i < s->n && !bad; i++) {
        int f = (int)s->f[i].values[value_offset] - salt;
        if (f != first + (int)i) {
            CHECK_MSG(0, "%s: frame %zu is file frame %d, expected %d", tag, i, f,
                      first + (int)i);
            bad = 1;
        }
    }
    CHECK_INT(first + (int)s->n - 1, m->nframes - 1);
    return first;
}

static void test_text_two_clients(void)
{
    const char *args[] = {"play", "--port", "0", "--speed", "4", path_a, NULL};
    pc_stream s[2];
    pc_proc proc;
    int code = run_play("text", args, s, 2, &proc);
    CHECK_INT(code, 0);
    int nch = mot_a.skel.nchannels;
    for (int c = 0; c < 2; c++) {
        int first = check_consecutive("text", &s[c], &mot_a, 0, 0);
        if (first < 0) continue;
        int worst = -1;
        double worst_err = 0;
        for (size_t i = 0; i < s[c].n; i++) {
            const pc_frame *fr = &s[c].f[i];
            CHECK_INT(fr->nvalues, 180);
            CHECK_STR(fr->name, "Avatar00");
            CHECK_INT(fr->avatar_index, 0);
            if (fr->nvalues != nch) break;
            const float *want = file_frame(&mot_a, first + (int)i);
            for (int v = 0; v < nch; v++) {
                double e = fabs((double)fr->values[v] - (double)want[v]);
                double tol = 5e-6 * fabs((double)want[v]) + 1e-30;
                if (e > tol && e > worst_err) {
                    worst_err = e;
                    worst = v;
                }
            }
        }
        CHECK_MSG(worst < 0, "text: value %d off by %g (beyond 6 printed digits)", worst,
                  worst_err);
        CHECK_INT(s[c].nul_bytes, 0);
    }
    /* Both clients saw the same frames where they overlap. */
    if (s[0].n && s[1].n) {
        int f0 = (int)s[0].f[0].values[0], f1 = (int)s[1].f[0].values[0];
        int start = f0 > f1 ? f0 : f1, same = 1;
        for (int f = start; f <= mot_a.nframes - 1; f++) {
            const pc_frame *x = &s[0].f[f - f0], *y = &s[1].f[f - f1];
            if (x->nvalues != y->nvalues ||
                memcmp(x->values, y->values, (size_t)x->nvalues * sizeof(float)) != 0)
                same = 0;
        }
        CHECK_MSG(same, "text: the two clients got different frames");
    }
    /* Quiet by default: the startup line only. */
    char err[8192];
    pc_read_stderr(&proc, err, sizeof err);
    int lines = 0;
    for (const char *p = err; *p; p++) lines += *p == '\n';
    CHECK_MSG(lines == 1 && strncmp(err, "play: serving ", 14) == 0,
              "text: stderr is not just the startup line:\n%s", err);
    char want[1400];
    snprintf(want, sizeof want, "play: serving %s (%d frames, 120 fps, text, 180 values, "
                                "speed 4) on 127.0.0.1:%d\n", path_a, mot_a.nframes, proc.port);
    CHECK_STR(err, want);
    pc_stream_free(&s[0]);
    pc_stream_free(&s[1]);
}

static void check_binary_header(const char *tag, const pc_frame *fr, int count, int disp,
                                int ref, uint32_t index, const char *name)
{
    const uint8_t *h = fr->header;
    CHECK_MSG(h[0] == 0xFF && h[1] == 0xDD && h[62] == 0xFF && h[63] == 0xEE,
              "%s: bad tokens", tag);
    CHECK_MSG(h[2] == 0 && h[3] == 0 && h[4] == 1 && h[5] == 1, "%s: bad version", tag);
    CHECK_INT(h[6] | h[7] << 8, count);
    CHECK_INT(h[8], disp);
    CHECK_INT(h[9], ref);
    CHECK_INT((uint32_t)h[10] | (uint32_t)h[11] << 8 | (uint32_t)h[12] << 16 |
                  (uint32_t)h[13] << 24, index);
    CHECK_STR((const char *)h + 14, name);
    int pad_zero = 1, res_zero = 1;
    for (size_t i = 14 + strlen(name); i < 46; i++) pad_zero &= h[i] == 0;
    for (int i = 50; i < 62; i++) res_zero &= h[i] == 0;
    CHECK_MSG(pad_zero, "%s: name padding is not NUL", tag);
    CHECK_MSG(res_zero, "%s: reserved bytes are not zero", tag);
}

static void test_binary(void)
{
    const char *args[] = {"play", "--port", "0", "--speed", "4", "--format", "binary",
                          path_a, NULL};
    pc_stream s;
    CHECK_INT(run_play("binary", args, &s, 1, NULL), 0);
    int first = check_consecutive("binary", &s, &mot_a, 0, 0);
    int exact = 1, fi_ok = 1;
    for (size_t i = 0; first >= 0 && i < s.n; i++) {
        const pc_frame *fr = &s.f[i];
        if (i < 3 || i == s.n - 1)
            check_binary_header("binary", fr, 180, 0, 0, 0, "Avatar00");
        /* FrameIndex counts ticks from the start of the take. */
        fi_ok &= fr->has_frame_index && fr->frame_index == (uint32_t)(first + (int)i);
        exact &= fr->nvalues == 180 &&
                 memcmp(fr->values, file_frame(&mot_a, first + (int)i), 180 * sizeof(float)) == 0;
    }
    CHECK_MSG(fi_ok, "binary: FrameIndex does not count up by one from the take's start");
    /* --speed 4: 480 frames a second (loosely: a short run on a busy machine;
     * test_play_timing measures the period properly). */
    if (s.n > 100) {
        double per = (double)(s.f[s.n - 1].t_ns - s.f[0].t_ns) / 1e9 / (double)(s.n - 1);
        CHECK_NEAR(per * 480.0, 1.0, 0.1);
    }
    CHECK_MSG(exact, "binary: values are not bit-exact");
    pc_stream_free(&s);
}

static void test_binary_old(void)
{
    const char *args[] = {"play", "--port", "0", "--speed", "4", "--format", "binary-old",
                          path_a, NULL};
    pc_stream s;
    CHECK_INT(run_play("binary-old", args, &s, 1, NULL), 0);
    int first = check_consecutive("binary-old", &s, &mot_a, 0, 0);
    int exact = 1;
    for (size_t i = 0; first >= 0 && i < s.n; i++) {
        const pc_frame *fr = &s.f[i];
        exact &= fr->format == PNB_AXIS_BINARY_OLD && !fr->has_frame_index &&
                 fr->nvalues == 180 &&
                 memcmp(fr->values, file_frame(&mot_a, first + (int)i), 180 * sizeof(float)) == 0;
    }
    CHECK_MSG(exact, "binary-old: wrong header kind or values not bit-exact");
    if (s.n) {
        const uint8_t *h = s.f[0].header;
        CHECK_INT((uint32_t)h[6] | (uint32_t)h[7] << 8 | (uint32_t)h[8] << 16, 180);
        CHECK_STR((const char *)h + 22, "Avatar00");
        int res_zero = 1;
        for (int i = 54; i < 62; i++) res_zero &= h[i] == 0;
        CHECK_MSG(res_zero, "binary-old: reserved bytes are not zero");
    }
    pc_stream_free(&s);
}

static void test_multi(void)
{
    const char *args[] = {"play", "--port", "0", "--speed", "4", "--format", "binary",
                          "--multi", path_b, path_a, NULL};
    pc_stream s;
    CHECK_INT(run_play("multi", args, &s, 1, NULL), 0);
    /* Each frame is a message of its own, so a client may join between the
     * two frames of a tick: the ticks start at the first of avatar 0. */
    size_t start = s.n && s.f[0].avatar_index == 1 ? 1 : 0;
    CHECK_MSG(s.n - start >= 40 && (s.n - start) % 2 == 0, "multi: %zu frames from %zu", s.n,
              start);
    int ok = 1;
    for (size_t i = start; i + 1 < s.n && ok; i += 2) {
        const pc_frame *a = &s.f[i], *b = &s.f[i + 1];
        int fa = (int)a->values[0], fb = (int)b->values[0] - SALT_B;
        /* One frame per avatar per tick; the shorter file holds its last. */
        int want_b = fa < mot_b.nframes ? fa : mot_b.nframes - 1;
        if (a->avatar_index != 0 || b->avatar_index != 1 || strcmp(a->name, "Avatar00") != 0 ||
            strcmp(b->name, "Avatar01") != 0 || a->frame_index != b->frame_index ||
            (uint32_t)fa != a->frame_index || fb != want_b ||
            memcmp(b->values, file_frame(&mot_b, fb), 180 * sizeof(float)) != 0) {
            CHECK_MSG(0, "multi: tick %zu: avatars %u/%u '%s'/'%s', FrameIndex %u/%u, "
                         "frames %d/%d (want %d)", (i - start) / 2, a->avatar_index, b->avatar_index,
                      a->name, b->name, a->frame_index, b->frame_index, fa, fb, want_b);
            ok = 0;
        }
    }
    if (s.n) CHECK_INT((int)s.f[s.n - 2].values[0], mot_a.nframes - 1);
    pc_stream_free(&s);

    /* Files at different rates cannot share one stream. */
    const char *bad[] = {"play", "--port", "0", "--multi", path_b60, path_a, NULL};
    pc_proc proc;
    pc_spawn(&proc, "multi-rate", bad, 0);
    CHECK_INT(pc_wait(&proc, 10000), 1);
    char err[4096];
    pc_read_stderr(&proc, err, sizeof err);
    CHECK_MSG(strstr(err, "same rate") != NULL, "multi-rate: message was: %s", err);
}

static void test_displacement(void)
{
    float want[360];
    /* on: 180 -> 354, positions of non-root bones are their OFFSET. */
    const char *on[] = {"play", "--port", "0", "--speed", "4", "--format", "binary",
                        "--displacement", "on", path_a, NULL};
    pc_stream s;
    CHECK_INT(run_play("disp-on", on, &s, 1, NULL), 0);
    int first = check_consecutive("disp-on", &s, &mot_a, 0, 0);
    int ok = 1;
    for (size_t i = 0; first >= 0 && i < s.n; i++) {
        expect_disp_on(&mot_a, first + (int)i, want);
        ok &= s.f[i].nvalues == 354 && s.f[i].with_disp == 1 &&
              memcmp(s.f[i].values, want, 354 * sizeof(float)) == 0;
    }
    CHECK_MSG(ok, "disp-on: frames are not the 354-value layout with OFFSET positions");
    if (s.n) check_binary_header("disp-on", &s.f[0], 354, 1, 0, 0, "Avatar00");
    pc_stream_free(&s);

    /* off: 354 -> 180, the root keeps its position. */
    const char *off[] = {"play", "--port", "0", "--speed", "4", "--format", "binary",
                         "--displacement", "off", path_c, NULL};
    CHECK_INT(run_play("disp-off", off, &s, 1, NULL), 0);
    first = check_consecutive("disp-off", &s, &mot_c, 0, 0);
    ok = 1;
    for (size_t i = 0; first >= 0 && i < s.n; i++) {
        expect_disp_off(&mot_c, first + (int)i, want);
        ok &= s.f[i].nvalues == 180 && s.f[i].with_disp == 0 &&
              memcmp(s.f[i].values, want, 180 * sizeof(float)) == 0;
    }
    CHECK_MSG(ok, "disp-off: frames are not the file's root and rotations");
    pc_stream_free(&s);

    /* auto: a 354-value file goes out as it is. */
    const char *au[] = {"play", "--port", "0", "--speed", "4", "--format", "binary", path_c,
                        NULL};
    CHECK_INT(run_play("disp-auto", au, &s, 1, NULL), 0);
    first = check_consecutive("disp-auto", &s, &mot_c, 0, 0);
    ok = 1;
    for (size_t i = 0; first >= 0 && i < s.n; i++)
        ok &= s.f[i].nvalues == 354 &&
              memcmp(s.f[i].values, file_frame(&mot_c, first + (int)i), 354 * 4) == 0;
    CHECK_MSG(ok, "disp-auto: a 354-value file was changed");
    pc_stream_free(&s);
}

static void test_reference_and_names(void)
{
    const char *args[] = {"play", "--port", "0", "--speed", "4", "--format", "binary",
                          "--reference", "--avatar", "Kata_01", "--index", "3", path_a, NULL};
    pc_stream s;
    CHECK_INT(run_play("reference", args, &s, 1, NULL), 0);
    int first = check_consecutive("reference", &s, &mot_a, 0, 6);
    int ok = 1;
    for (size_t i = 0; first >= 0 && i < s.n; i++) {
        const pc_frame *fr = &s.f[i];
        /* The reference: the root's six values of the first frame. */
        ok &= fr->nvalues == 186 && fr->with_ref == 1 && fr->avatar_index == 3 &&
              strcmp(fr->name, "Kata_01") == 0 &&
              memcmp(fr->values, file_frame(&mot_a, 0), 6 * sizeof(float)) == 0 &&
              memcmp(fr->values + 6, file_frame(&mot_a, first + (int)i), 180 * 4) == 0;
    }
    CHECK_MSG(ok, "reference: frames are not reference + file values, or name/index wrong");
    if (s.n) check_binary_header("reference", &s.f[0], 186, 0, 1, 3, "Kata_01");
    pc_stream_free(&s);

    const char *text[] = {"play", "--port", "0", "--speed", "4", "--avatar", "Kata_01",
                          "--index", "3", path_a, NULL};
    CHECK_INT(run_play("names-text", text, &s, 1, NULL), 0);
    CHECK_MSG(s.n > 0 && strcmp(s.f[0].name, "Kata_01") == 0 && s.f[0].avatar_index == 3,
              "names-text: name or index wrong");
    pc_stream_free(&s);
}

static void test_loop_and_signals(void)
{
    const char *args[] = {"play", "--port", "0", "--speed", "10", "--format", "binary",
                          "--loop", path_d, NULL};
    pc_proc proc;
    if (pc_spawn(&proc, "loop", args, 1) != 0) {
        CHECK_MSG(0, "loop: play did not start");
        return;
    }
    int fd = pc_connect(proc.port, 0);
    pnb_axis_decoder *d = pnb_axis_decoder_create(NULL, NULL);
    pc_stream s;
    memset(&s, 0, sizeof s);
    s.max_frames = 200;
    if (fd >= 0) pc_collect(fd, d, &s, 3000);
    CHECK_INT(s.n >= 200, 1);
    int ok = 1;
    for (size_t i = 0; i < s.n; i++) {
        const pc_frame *fr = &s.f[i];
        uint32_t fi = fr->frame_index;
        ok &= fi == s.f[0].frame_index + (uint32_t)i &&
              (int)fr->values[0] == (int)(fi % (uint32_t)mot_d.nframes);
    }
    CHECK_MSG(ok, "loop: frames do not wrap round the file with FrameIndex counting on");
    CHECK_INT(pc_stop(&proc, SIGINT, 5000), 0);
    pnb_axis_decoder_destroy(d);
    if (fd >= 0) close(fd);
    pc_stream_free(&s);

    const char *term[] = {"play", "--port", "0", "--loop", path_d, NULL};
    if (pc_spawn(&proc, "sigterm", term, 1) == 0) {
        pc_sleep_ms(100);
        CHECK_INT(pc_stop(&proc, SIGTERM, 5000), 0);
    }
}

/* A stream that fell far behind (here: the process was stopped) skips to
 * the newest frame instead of bursting stale ones; FrameIndex still counts
 * the frames sent one by one. */
static void test_stall_skips(void)
{
    const char *args[] = {"play", "--port", "0", "--format", "binary", "--loop", path_a, NULL};
    pc_proc proc;
    if (pc_spawn(&proc, "stall", args, 1) != 0) {
        CHECK_MSG(0, "stall: play did not start");
        return;
    }
    int fd = pc_connect(proc.port, 0);
    pnb_axis_decoder *d = pnb_axis_decoder_create(NULL, NULL);
    pc_stream s;
    memset(&s, 0, sizeof s);
    s.max_frames = 30;
    if (fd >= 0) pc_collect(fd, d, &s, 3000);
    kill(proc.pid, SIGSTOP);
    pc_sleep_ms(700);
    kill(proc.pid, SIGCONT);
    s.max_frames = 90;
    if (fd >= 0) pc_collect(fd, d, &s, 3000);
    CHECK_INT(s.n >= 90, 1);
    int fi_ok = 1, jumps = 0;
    size_t resume = 0;
    for (size_t i = 1; i < s.n; i++) {
        fi_ok &= s.f[i].frame_index == s.f[i - 1].frame_index + 1;
        int step = ((int)s.f[i].values[0] - (int)s.f[i - 1].values[0] + mot_a.nframes) %
                   mot_a.nframes;
        if (step > 30) {
            jumps++;
            resume = i;
        }
    }
    CHECK_MSG(fi_ok, "stall: FrameIndex skipped");
    CHECK_MSG(jumps == 1, "stall: %d jumps in the file position (want 1)", jumps);
    /* After the jump frames come at the normal pace, not in a burst. */
    int burst = 0;
    for (size_t i = resume; i < s.n && s.f[i].t_ns < s.f[resume].t_ns + 4000000u; i++) burst++;
    CHECK_MSG(resume > 0 && burst <= 2, "stall: %d frames within 4 ms of resuming", burst);
    CHECK_INT(pc_stop(&proc, SIGTERM, 5000), 0);
    pnb_axis_decoder_destroy(d);
    if (fd >= 0) close(fd);
    pc_stream_free(&s);
}

static void test_busy_port(void)
{
    const char *first[] = {"play", "--port", "0", "--loop", path_d, NULL};
    pc_proc a, b;
    if (pc_spawn(&a, "busy-a", first, 1) != 0) {
        CHECK_MSG(0, "busy: first play did not start");
        return;
    }
    char port[16];
    snprintf(port, sizeof port, "%d", a.port);
    const char *second[] = {"play", "--port", port, path_d, NULL};
    pc_spawn(&b, "busy-b", second, 0);
    CHECK_INT(pc_wait(&b, 10000), 1);
    char err[4096], want[256];
    pc_read_stderr(&b, err, sizeof err);
    snprintf(want, sizeof want,
             "pnbridge play: cannot listen on 127.0.0.1:%d: address already in use\n", a.port);
    CHECK_STR(err, want);
    CHECK_INT(pc_stop(&a, SIGTERM, 5000), 0);
}

/* A client that never reads must not delay another: the reader gets every
 * frame, the stalled one gets whole frames with the oldest dropped. */
static void test_slow_client(void)
{
    const char *args[] = {"play", "--port", "0", "--speed", "20", "--verbose", path_e, NULL};
    pc_proc proc;
    if (pc_spawn(&proc, "slow", args, 1) != 0) {
        CHECK_MSG(0, "slow: play did not start");
        return;
    }
    int slow = pc_connect(proc.port, 0);
    int fast = pc_connect(proc.port, 0);
    pnb_axis_decoder *d = pnb_axis_decoder_create(NULL, NULL);
    pc_stream s, t;
    memset(&s, 0, sizeof s);
    memset(&t, 0, sizeof t);
    if (fast >= 0) pc_collect(fast, d, &s, 5000);
    CHECK_MSG(s.eof, "slow: the reading client saw no end of stream");
    pnb_axis_decoder_destroy(d);

    /* Now drain the stalled client: whole frames, with a jump somewhere. */
    d = pnb_axis_decoder_create(NULL, NULL);
    if (slow >= 0) pc_collect(slow, d, &t, 3000);
    CHECK_INT(pnb_axis_decoder_stats(d)->skipped_bytes, 0);
    int gaps = 0, backwards = 0;
    for (size_t i = 1; i < t.n; i++) {
        int step = (int)t.f[i].values[0] - (int)t.f[i - 1].values[0];
        gaps += step > 1;
        backwards += step < 1;
    }
    CHECK_MSG(t.n > 0 && gaps >= 1 && backwards == 0,
              "slow: stalled client got %zu frames, %d gaps, %d out of order", t.n, gaps,
              backwards);
    pnb_axis_decoder_destroy(d);
    CHECK_INT(pc_wait(&proc, 10000), 0);
    char err[16384];
    pc_read_stderr(&proc, err, sizeof err);
    CHECK_MSG(strstr(err, "is slow: dropping") != NULL, "slow: no drop logged:\n%s", err);
    /* A server that was itself descheduled for over 250 ms skips ahead on
     * purpose (test_stall_skips); only then may the reader see a gap. */
    if (strstr(err, "skipping") == NULL) {
        check_consecutive("slow/fast client", &s, &mot_e, 0, 0);
    } else {
        printf("NOTE: the machine stalled play for over 250 ms; gaps allowed:\n%s", err);
        int ordered = s.n > 0;
        for (size_t i = 1; i < s.n; i++) ordered &= s.f[i].values[0] > s.f[i - 1].values[0];
        CHECK_MSG(ordered, "slow/fast client: frames out of order");
    }
    pc_stream_free(&s);
    pc_stream_free(&t);
    if (slow >= 0) close(slow);
    if (fast >= 0) close(fast);
}

/* --raw replays captured bytes with their timing: records every 20 ms,
 * frames cut across record boundaries. */
static void test_raw(void)
{
    pnb_err err = {0};
    net_rawcap_writer w;
    static uint8_t all[1 << 20];
    size_t total = 0;
    pnb_axis_encoder enc;
    pnb_axis_encoder_init(&enc, PNB_AXIS_TEXT);
    for (int f = 0; f < 120; f++) {
        pnb_axis_frame fr;
        memset(&fr, 0, sizeof fr);
        snprintf(fr.avatar_name, sizeof fr.avatar_name, "Avatar00");
        fr.nvalues = 180;
        fr.values = file_frame(&mot_a, f);
        long n = pnb_axis_encode(&enc, &fr, all + total, sizeof all - total);
        if (n > 0) total += (size_t)n;
    }
    enum { NREC = 60 };
    size_t cut[NREC + 1];
    for (int r = 0; r <= NREC; r++) cut[r] = total * (size_t)r / NREC + (r && r < NREC ? 7 : 0);
    CHECK_INT(net_rawcap_writer_open(&w, path_raw, &err), 0);
    for (int r = 0; r < NREC; r++)
        net_rawcap_writer_append(&w, 5000000000ull + (uint64_t)r * 20000000u, all + cut[r],
                                 cut[r + 1] - cut[r], &err);
    CHECK_INT(net_rawcap_writer_close(&w, &err), 0);

    const char *args[] = {"play", "--port", "0", "--raw", path_raw, NULL};
    pc_proc proc;
    if (pc_spawn(&proc, "raw", args, 1) != 0) {
        CHECK_MSG(0, "raw: play did not start");
        return;
    }
    int fd = pc_connect(proc.port, 0);
    static uint8_t got[1 << 20];
    size_t ngot = 0;
    uint64_t t_first = 0, t_last = 0;
    for (;;) {
        struct pollfd pfd = {fd, POLLIN, 0};
        if (fd < 0 || poll(&pfd, 1, 5000) <= 0) break;
        ssize_t r = read(fd, got + ngot, sizeof got - ngot);
        if (r <= 0) break;
        t_last = pc_now_ns();
        if (!ngot) t_first = t_last;
        ngot += (size_t)r;
    }
    CHECK_INT(pc_wait(&proc, 10000), 0);
    /* What arrived is the capture from some record on, byte for byte. */
    int start = -1;
    for (int r = 0; r < NREC; r++)
        if (total - cut[r] == ngot) start = r;
    CHECK_MSG(start >= 0 && start < NREC - 20, "raw: %zu bytes arrived, not a record suffix "
                                               "of enough records", ngot);
    if (start >= 0) {
        CHECK_MSG(memcmp(got, all + cut[start], ngot) == 0, "raw: bytes differ");
        double span = (double)(t_last - t_first) / 1e6;
        double want = (NREC - 1 - start) * 20.0;
        CHECK_MSG(fabs(span - want) < 0.1 * want + 20, "raw: span %.1f ms, capture %.1f ms",
                  span, want);
    }
    if (fd >= 0) close(fd);

    /* Not a capture: one clear line, exit 1. */
    const char *bad[] = {"play", "--port", "0", "--raw", path_a, NULL};
    pc_spawn(&proc, "raw-bad", bad, 0);
    CHECK_INT(pc_wait(&proc, 10000), 1);
    char msg[4096];
    pc_read_stderr(&proc, msg, sizeof msg);
    CHECK_MSG(strstr(msg, "not a raw capture") != NULL, "raw-bad: message was %s", msg);
}

int main(void)
{
    signal(SIGPIPE, SIG_IGN);
    const char *dir = pc_tmpdir();
    snprintf(path_a, sizeof path_a, "%s/play_a.bvh", dir);
    snprintf(path_b, sizeof path_b, "%s/play_b.bvh", dir);
    snprintf(path_b60, sizeof path_b60, "%s/play_b60.bvh", dir);
    snprintf(path_c, sizeof path_c, "%s/play_c.bvh", dir);
    snprintf(path_d, sizeof path_d, "%s/play_d.bvh", dir);
    snprintf(path_e, sizeof path_e, "%s/play_e.bvh", dir);
    snprintf(path_raw, sizeof path_raw, "%s/play_raw.bin", dir);
    pnb_motion tmp;
    if (write_pn(path_a, PNB_LAYOUT_NODISP, 480, 120, 0, &mot_a) != 0 ||
        write_pn(path_b, PNB_LAYOUT_NODISP, 300, 120, SALT_B, &mot_b) != 0 ||
        write_pn(path_b60, PNB_LAYOUT_NODISP, 30, 60, SALT_B, &tmp) != 0 ||
        write_pn(path_c, PNB_LAYOUT_DISP, 480, 120, 0, &mot_c) != 0 ||
        write_pn(path_d, PNB_LAYOUT_NODISP, 24, 120, 0, &mot_d) != 0 ||
        write_pn(path_e, PNB_LAYOUT_DISP, 4800, 120, 0, &mot_e) != 0) {
        CHECK_MSG(0, "cannot write the test files");
        return check_summary("test_play");
    }
    pnb_motion_free(&tmp);
    CHECK_INT(mot_a.rate, 120);

    test_text_two_clients();
    test_binary();
    test_binary_old();
    test_multi();
    test_displacement();
    test_reference_and_names();
    test_loop_and_signals();
    test_stall_skips();
    test_busy_port();
    test_slow_client();
    test_raw();

    pnb_motion_free(&mot_a);
    pnb_motion_free(&mot_b);
    pnb_motion_free(&mot_c);
    pnb_motion_free(&mot_d);
    pnb_motion_free(&mot_e);
    return check_summary("test_play");
}
