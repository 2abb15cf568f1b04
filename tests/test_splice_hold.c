/* Pauses and a lost upstream, end to end: `pnbridge play` (binary, 120 fps)
 * under `pnbridge run --hold-ms 1500`, read by a strict client that takes
 * each recv() as exactly one frame, as simple Axis clients do.
 *  - Pauses of 70 ms and 1 s (play stopped with SIGSTOP): the bridge's own
 *    clock starts when it notices the silence, so every recv of the strict
 *    client is one whole frame, no two frames leave closer than a quarter
 *    period, and the pause carries at most one frame per period.
 *  - A disconnect (play killed): the held pose until 1.5 s after the last
 *    frame, then nothing; /status says "held", then "lost", never "live".
 *  - play back on the same port, with another take: the return is blended
 *    (no step of the output larger than a quarter of the cut from the held
 *    pose to the new live one), and the output is live again, bit for bit,
 *    with /status "live".
 *  - Then a cue (into a clip and back): every recv of the strict client
 *    holds whole frames, no more than were due since the one before, and
 *    the output's FrameIndex runs on by one throughout (one frame out per
 *    frame in, the made frames numbered on from the live index).
 * Every recv from a stall to play's catch-up after it is checked; live
 * frames later on are play's own, which a loaded machine may deliver two
 * at a time, and are only counted. */
#include <math.h>
#include <pthread.h>
#include <sched.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>

#include "src/axis/axis.h"
#include "tests/support/bridge_client.h"
#include "tests/support/check.h"
#include "tests/support/play_client.h"
#include "tests/support/splice_fixture.h"

#define RATE 120.0
#define NV 180
#define FRAME_BYTES (PNB_AXIS_HEADER_SIZE + NV * 4)
#define HOLD_MS 1500
#define MS 1000000ull

/* The strict client: one recv, one frame.  Its thread records each recv. */
typedef struct strict {
    int fd;
    pthread_t th;
    volatile int stop;
    pnb_axis_decoder *dec;
    size_t n, cap;
    uint64_t *t;           /* each recv's return time */
    uint8_t *whole;        /* each recv: its whole frames (at most 255), 0 when it held
                            * anything but whole frames */
    size_t decoded;        /* frames the decoder made of the last recv */
    uint64_t t0;           /* when it started */
} strict;

static int strict_on_frame(void *user, const pnb_axis_frame *f)
{
    strict *s = user;
    s->decoded += f->nvalues == NV;
    return 0;
}

static void *strict_main(void *arg)
{
    strict *s = arg;
    /* A reader late to wake finds two frames however they were sent: it
     * runs at real-time priority where the system allows (it sleeps in
     * poll and recv, and takes little else). */
    struct sched_param sp = {.sched_priority = 1};
    if (pthread_setschedparam(pthread_self(), SCHED_FIFO, &sp) != 0)
        printf("(the strict client runs at normal priority)\n");
    static uint8_t buf[65536];
    pnb_err err = {0};
    while (!s->stop) {
        struct pollfd p = {s->fd, POLLIN, 0};
        if (poll(&p, 1, 20) <= 0) continue;
        ssize_t r = recv(s->fd, buf, sizeof buf, 0);
        if (r <= 0) break;
        uint64_t now = pc_now_ns();
        s->decoded = 0;
        pnb_axis_decoder_push(s->dec, buf, (size_t)r, strict_on_frame, s, &err);
        if (s->n == s->cap) {
            size_t nc = s->cap ? 2 * s->cap : 4096;
            uint64_t *nt = realloc(s->t, nc * sizeof *nt);
            if (nt) s->t = nt;
            uint8_t *nw = realloc(s->whole, nc);
            if (nw) s->whole = nw;
            if (!nt || !nw) break;
            s->cap = nc;
        }
        int whole = s->decoded > 0 && (size_t)r == (size_t)s->decoded * FRAME_BYTES;
        s->whole[s->n] = (uint8_t)(whole ? (s->decoded < 255 ? s->decoded : 255) : 0);
        s->t[s->n++] = now;
    }
    return NULL;
}

static size_t first_after(const uint64_t *t, size_t n, uint64_t at)
{
    size_t i = 0;
    while (i < n && t[i] < at) i++;
    return i;
}

/* Frames upstream's clock allows in the recvs after j up to i: 1 + the
 * periods between the two recvs. */
static int due_between(const strict *s, size_t j, size_t i)
{
    return 1 + (int)((double)(s->t[i] - s->t[j]) * 1e-9 * RATE);
}

/* Checks the recvs from a to b (times).  strict: every one was one whole
 * frame (frames the splicer sends on its own clock).  Otherwise (frames
 * driven by upstream's, which a loaded machine may send late and then
 * several together) each held whole frames only, and no more frames came
 * than were due: in the recvs after one of the 8 before up to this one, no
 * more than 1 + the periods between.  A late burst of three may reach the
 * client as one frame, then two 0.2 ms later; a frame sent twice, or a
 * burst the bridge made, exceeds every such window. */
static void check_recvs(const strict *s, uint64_t a, uint64_t b, int strict_one,
                        const char *what)
{
    size_t i0 = first_after(s->t, s->n, a), i1 = first_after(s->t, s->n, b), bad = 0;
    for (size_t i = i0; i < i1; i++) {
        if (s->whole[i] == 1) continue;
        int ok = 0, got = s->whole[i];
        for (size_t j = i; !strict_one && got > 0 && !ok && j > 0 && j + 8 >= i;) {
            j--;
            ok = got <= due_between(s, j, i);
            if (!s->whole[j]) break;
            got += s->whole[j];
        }
        if (ok) continue;
        if (!bad++)
            printf("%s: a recv at %.3f s (%.2f ms after the one before, %.2f ms after the one "
                   "before that) held %d whole frames (0: not whole frames only)\n", what,
                   (double)(s->t[i] - s->t0) * 1e-9,
                   i ? (double)(s->t[i] - s->t[i - 1]) * 1e-6 : 0.0,
                   i > 1 ? (double)(s->t[i - 1] - s->t[i - 2]) * 1e-6 : 0.0, s->whole[i]);
    }
    CHECK_MSG(bad == 0, "%s: %zu of %zu recvs were not %s", what, bad, i1 - i0,
              strict_one ? "one whole frame" : "whole frames no faster than due");
}

static void check_whole(const strict *s, uint64_t a, uint64_t b, const char *what)
{
    check_recvs(s, a, b, 1, what);
}

/* "source" of the first avatar in the bridge's status, into out. */
static void avatar_source(int cport, char *out, size_t cap)
{
    static char rep[1 << 17];
    snprintf(out, cap, "?");
    if (bc_control(cport, "{\"cmd\":\"status\"}", rep, sizeof rep) != 0) return;
    const char *a = strstr(rep, "\"avatars\"");
    const char *s = a ? strstr(a, "\"source\":\"") : NULL;
    if (!s) return;
    s += strlen("\"source\":\"");
    size_t n = strcspn(s, "\"");
    snprintf(out, cap, "%.*s", (int)(n < cap ? n : cap - 1), s);
}

/* Largest change of any rotation channel between frames a and b, degrees. */
static double step_deg(const float *a, const float *b)
{
    double worst = 0;
    for (int k = 3; k < NV; k++) { /* 0..2: the root's position */
        double d = fabs(remainder((double)a[k] - (double)b[k], 360.0));
        if (d > worst) worst = d;
    }
    return worst;
}

/* Stops play for ms, reading meanwhile; checks the frames the bridge sent
 * from the stop to 100 ms after play went on. */
static void pause_play(splice_rig *r, pc_proc *play, strict *st, int ms, const char *what)
{
    uint64_t stop = pc_now_ns();
    printf("%s pause at %.3f s\n", what, (double)(stop - st->t0) * 1e-9);
    kill(play->pid, SIGSTOP);
    splice_rig_pump(r, ms);
    uint64_t cont = pc_now_ns();
    kill(play->pid, SIGCONT);
    splice_rig_pump(r, 600);
    size_t a = first_after(st->t, st->n, stop + 5 * MS), b = first_after(st->t, st->n, cont);
    /* The spacing of the bridge's own frames: from just before it takes
     * over (6 periods, 50 ms) to the first frames back; play's frames
     * before and after are as a loaded machine delivers them. */
    double closest = 1e9;
    size_t t0 = first_after(st->t, st->n, stop + 40 * MS);
    for (size_t i = t0 + 1; i < first_after(st->t, st->n, cont + 20 * MS); i++) {
        double g = (double)(st->t[i] - st->t[i - 1]) * 1e-6;
        if (g < closest) closest = g;
    }
    double periods = (double)(cont - stop) * 1e-9 * RATE;
    printf("%s pause: %zu frames sent in %.1f periods, closest two %.2f ms apart\n", what, b - a,
           periods, closest);
    /* Through the stall and play's catch-up as it goes on; later frames
     * are play's own, as a loaded machine delivers them. */
    check_whole(st, stop, cont + 50 * MS, what);
    CHECK_MSG(closest > 0.25e3 / RATE, "%s pause: two frames %.2f ms apart", what, closest);
    CHECK((double)(b - a) <= periods + 1);
}

int main(void)
{
    char model[1024], dir[1024], take[1200], take2[1200];
    if (sf_model_path(model, sizeof model) != 0) return CHECK_SKIP;
    snprintf(dir, sizeof dir, "%.900s/splice_hold", pc_tmpdir());
    mkdir(dir, 0755);
    CHECK_INT(sf_write_library(dir, ""), 0);
    snprintf(take, sizeof take, "%s/live.bvh", dir);
    CHECK_INT(sf_write_take(take, 1200, RATE, 0, PNB_LAYOUT_NODISP), 0);
    /* Another motion for play's return, so that there is a cut to blend. */
    snprintf(take2, sizeof take2, "%s/back.bvh", dir);
    CHECK_INT(sf_write_take(take2, 1200, RATE, 2, PNB_LAYOUT_NODISP), 0);

    pc_proc play;
    const char *pargs[] = {"play", "--port", "0", "--format", "binary", "--loop", take, NULL};
    if (pc_spawn(&play, "hold_play", pargs, 1) != 0) return check_summary("splice_hold");
    char port[16];
    snprintf(port, sizeof port, "%d", play.port);
    splice_rig r;
    const char *extra[] = {"--hold-ms", "1500", NULL};
    int up = splice_rig_start(&r, play.port, model, dir, extra);
    CHECK_MSG(up == 0, "the bridge did not start");
    strict st;
    memset(&st, 0, sizeof st);
    pnb_err err = {0};
    st.fd = up == 0 ? pc_connect(r.bport, 0) : -1;
    st.dec = pnb_axis_decoder_create(NULL, &err);
    st.t0 = pc_now_ns();
    if (up != 0 || st.fd < 0 || !st.dec || pthread_create(&st.th, NULL, strict_main, &st) != 0) {
        CHECK_MSG(0, "the strict client did not start");
        pc_stop(&play, SIGTERM, 3000);
        if (up == 0) splice_rig_stop(&r);
        return check_summary("splice_hold");
    }
    splice_rig_pump(&r, 1500);
    char source[32];
    avatar_source(r.cport, source, sizeof source);
    CHECK_STR(source, "live");

    pause_play(&r, &play, &st, 70, "70 ms");
    pause_play(&r, &play, &st, 1000, "1 s");

    /* Lost: play goes away. */
    splice_rig_pump(&r, 1000);
    close(r.fd); /* the direct client of the old play */
    r.fd = -1;
    pc_stop(&play, SIGKILL, 3000);
    uint64_t gone = pc_now_ns();
    printf("disconnect at %.3f s\n", (double)(gone - st.t0) * 1e-9);
    splice_rig_pump(&r, 500);
    char during[32];
    avatar_source(r.cport, during, sizeof during);
    splice_rig_pump(&r, HOLD_MS - 500 + 1000);
    char lost[32];
    avatar_source(r.cport, lost, sizeof lost);
    size_t g0 = first_after(st.t, st.n, gone);
    uint64_t last_sent = st.n ? st.t[st.n - 1] : 0;
    double held_ms = last_sent > gone ? (double)(last_sent - gone) * 1e-6 : 0;
    printf("disconnect: %zu frames held over %.0f ms (hold %d ms), then nothing for %.0f ms; "
           "status \"%s\" while held, \"%s\" after\n", st.n - g0, held_ms, HOLD_MS,
           (double)(pc_now_ns() - last_sent) * 1e-6, during, lost);
    CHECK_STR(during, "held");
    CHECK_STR(lost, "lost");
    CHECK(held_ms > HOLD_MS - 100 && held_ms < HOLD_MS + 60);
    CHECK((double)(st.n - g0) <= held_ms * 1e-3 * RATE + 1);
    CHECK(pc_now_ns() - last_sent > 800 * MS);
    check_whole(&st, gone, pc_now_ns(), "disconnect");

    /* Back: play again on the same port; the bridge reconnects and blends. */
    size_t back0 = st.n;
    float held_pose[NV];
    memcpy(held_pose, r.sb.f[r.sb.n - 1].values, sizeof held_pose);
    size_t sb0 = r.sb.n;
    const char *pargs2[] = {"play", "--port", port, "--format", "binary", "--loop", take2, NULL};
    CHECK_INT(pc_spawn(&play, "hold_play2", pargs2, 1), 0);
    r.fd = pc_connect(play.port, 0);
    size_t sd0 = r.sd.n;
    splice_rig_pump(&r, 4500);
    char again[32];
    avatar_source(r.cport, again, sizeof again);
    /* A cue: the transition's first frame goes out when the connector is
     * done, and the input frame it stood for sends nothing, so the strict
     * client still reads whole frames no faster than due. */
    size_t sb_cue = r.sb.n, st_cue = st.n;
    char rep[1024];
    int cued = bc_control(r.cport, "{\"cmd\":\"cue\",\"segment\":\"kata-a\"}", rep,
                          sizeof rep) == 0 && strstr(rep, "\"ok\":true") != NULL;
    splice_rig_pump(&r, 4500); /* 0.5 s into the 2 s clip, the clip, 0.5 s blending back */
    st.stop = 1;
    pthread_join(st.th, NULL);
    splice_rig_stop(&r);
    pc_stop(&play, SIGTERM, 5000);

    double cut = r.sd.n > sd0 ? step_deg(held_pose, r.sd.f[sd0].values) : 0, worst = 0;
    for (size_t i = sb0; i + 1 < sb_cue; i++) {
        double d = step_deg(r.sb.f[i].values, r.sb.f[i + 1].values);
        if (d > worst) worst = d;
    }
    const float *last = sb_cue > sb0 ? r.sb.f[sb_cue - 1].values : held_pose;
    int live_again = 0;
    for (size_t i = sd0; i < r.sd.n && !live_again; i++)
        live_again = memcmp(r.sd.f[i].values, last, NV * sizeof(float)) == 0;
    printf("back: %zu frames; cut from the held pose to play's %.1f deg, largest step of the "
           "output %.2f deg; live again: %s; status \"%s\"\n", st.n - back0, cut, worst,
           live_again ? "yes" : "no", again);
    CHECK(st.n - back0 > 200);
    CHECK(cut > 10);
    CHECK(worst < 0.25 * cut);
    CHECK(live_again);
    CHECK_STR(again, "live");
    /* The first frames back: the held pose once more, then the blend, on
     * upstream's clock. */
    if (st.n > back0) check_recvs(&st, st.t[back0], st.t[back0] + 500 * MS, 0, "back");
    /* Through the cue: into the clip, the clip, and back to live. */
    /* One frame out per frame in: what the splicer made is numbered on
     * from the live index, and live takes over at exactly the next index. */
    size_t steps = 0;
    for (size_t i = sb_cue + 1; i < r.sb.n; i++)
        steps += r.sb.f[i].frame_index != r.sb.f[i - 1].frame_index + 1;
    printf("cue: %zu recvs in the 4.5 s after it, %zu FrameIndex steps other than +1; %s",
           st.n - st_cue, steps, rep);
    CHECK(cued);
    CHECK_INT((int)steps, 0);
    CHECK(st.n - st_cue > 450);
    if (st.n > st_cue) check_recvs(&st, st.t[st_cue], st.t[st.n - 1], 0, "cue");
    size_t late = 0;
    for (size_t i = 0; i < st.n; i++) late += st.whole[i] != 1;
    printf("recvs not one whole frame over the whole run (live frames included, which a loaded "
           "machine may deliver together): %zu of %zu\n", late, st.n);

    close(st.fd);
    free(st.t);
    free(st.whole);
    pnb_axis_decoder_destroy(st.dec);
    splice_rig_free(&r);
    return check_summary("splice_hold");
}
