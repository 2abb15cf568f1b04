/* The kata library and the splice state machine, without sockets or the
 * model: a synthetic library and live stream on the PN skeleton, and a
 * stand-in connector (the straight line between the seams) so that the
 * state machine's own guarantees are what is checked: live passes
 * through bit for bit, the transition starts where the job says, clip
 * frames appear as they are after re-rooting, bone lengths stay exact,
 * the return to live is blended, stalls carry on or hold, and a second
 * avatar is untouched. */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>

#include "src/bvh/bvh.h"
#include "src/splice/library.h"
#include "src/splice/splice.h"
#include "tests/support/check.h"
#include "tests/support/splice_fixture.h"

#define RATE 120.0
#define CTX 37
#define NV 180

static pnb_skeleton g_skel;

/* The stand-in connector: z on the straight line from x1's last to x2's first. */
static void fake_connect(pnb_splice_job *j)
{
    const float *a = j->x1 + (size_t)(j->n1 - 1) * 63, *b = j->x2;
    for (int k = 0; k < j->gap; k++) {
        float t = (float)(k + 1) / (float)(j->gap + 1);
        for (int c = 0; c < 63; c++) j->z[(size_t)k * 63 + (size_t)c] = a[c] + t * (b[c] - a[c]);
    }
    j->ok = 1;
    j->connector_ms = 0.01;
}

/* Largest bone-length error of a frame on the PN skeleton, cm. */
static double bone_error(const float *v) { return sf_bone_error(&g_skel, v); }

static double angle_diff(double a, double b)
{
    double d = fmod(a - b + 540.0, 360.0) - 180.0;
    return fabs(d);
}

static void test_library(const char *dir)
{
    pnb_library lib;
    pnb_err err = {0};
    CHECK_INT(pnb_library_load(&lib, dir, sf_resolve, NULL, &err), 0);
    CHECK_INT(lib.nsegments, 3);
    CHECK_INT(lib.nclips, 2); /* a.bvh is read once for two segments */
    CHECK_INT(lib.nproblems, 6);
    for (int i = 0; i < lib.nproblems; i++) printf("  problem: %s\n", lib.problems[i]);
    int s = pnb_library_find(&lib, "kata-a-part");
    CHECK(s >= 0);
    if (s >= 0) {
        CHECK_INT(lib.segments[s].start, 30);
        CHECK_INT(lib.segments[s].end, 200);
    }
    CHECK_INT(pnb_library_find(&lib, "kata-a") >= 0 ? lib.segments[0].ntags : -1, 1);
    CHECK_INT(pnb_library_find(&lib, "nope"), -1);
    pnb_library_free(&lib);

    char empty[1024];
    snprintf(empty, sizeof empty, "%.900s/none", dir);
    mkdir(empty, 0755);
    CHECK_INT(pnb_library_load(&lib, empty, sf_resolve, NULL, &err), -1);
    CHECK(strstr(err.msg, "index.json") != NULL);
    pnb_library_free(&lib);
}

typedef struct run {
    pnb_splicer *sp;
    pnb_motion live;     /* the live take */
    int f;               /* next live frame */
} run;

static const float *feed(run *r, int id, pnb_splice_state *st, int *same)
{
    const float *in = r->live.values + (size_t)(r->f++ % r->live.nframes) * NV;
    return pnb_splice_frame(r->sp, id, in, NV, RATE, st, same);
}

static void test_splice(const pnb_library *lib, const pnb_jointmap *pn, const char *dir)
{
    pnb_err err = {0};
    run r;
    memset(&r, 0, sizeof r);
    char p[1024];
    snprintf(p, sizeof p, "%.900s/live.bvh", dir);
    CHECK_INT(sf_write_take(p, 2400, RATE, 0, PNB_LAYOUT_NODISP), 0);
    CHECK_INT(pnb_bvh_read(p, &r.live, NULL, &err), 0);
    r.sp = pnb_splice_create(lib, pn, NULL, &err);
    CHECK_MSG(r.sp != NULL, "%s", err.msg);
    if (!r.sp) return;
    pnb_splice_state st;
    int same, all_same = 1;

    /* Live passes through bit for bit. */
    CHECK(pnb_splice_cue(r.sp, 0, 0, 0, PNB_TRIGGER_CUE, CTX, 60, &err) == NULL);
    for (int i = 0; i < 100; i++) {
        const float *in = r.live.values + (size_t)r.f * NV;
        const float *o = feed(&r, 0, &st, &same);
        all_same &= same && st == PNB_SPLICE_LIVE && memcmp(o, in, NV * sizeof *o) == 0;
        pnb_splice_frame(r.sp, 1, in, NV, RATE, NULL, NULL); /* avatar 1 too */
    }
    CHECK(all_same);

    /* Errors. */
    CHECK(pnb_splice_cue(r.sp, 0, 99, 0, PNB_TRIGGER_CUE, CTX, 60, &err) == NULL);
    CHECK(pnb_splice_cue(r.sp, 0, 0, 0, PNB_TRIGGER_CUE, 200, 60, &err) == NULL);
    CHECK(pnb_splice_cue(r.sp, 5, 0, 0, PNB_TRIGGER_CUE, CTX, 60, &err) == NULL);

    /* Cue kata-a; two live frames pass while the job is out. */
    int seg = pnb_library_find(lib, "kata-a");
    pnb_splice_job *job = pnb_splice_cue(r.sp, 0, seg, 0, PNB_TRIGGER_CUE, CTX, 120, &err);
    CHECK_MSG(job != NULL, "%s", err.msg);
    if (!job) return;
    CHECK_INT(job->gap, 60); /* 500 ms at 120 fps */
    CHECK(pnb_splice_cue(r.sp, 0, seg, 0, PNB_TRIGGER_CUE, CTX, 120, &err) == NULL);
    CHECK(strstr(err.msg, "being computed") != NULL);
    for (int i = 0; i < 2; i++) {
        feed(&r, 0, &st, &same);
        CHECK(same && st == PNB_SPLICE_LIVE);
    }
    fake_connect(job);
    CHECK_INT(pnb_splice_job_done(r.sp, job, &err), 0);

    /* 58 transition frames (Z[2] on), then the clip's 240 frames. */
    const pnb_motion *clip = &lib->clips[lib->segments[seg].clip].motion;
    int ntrans = 0, nclip = 0, nret = 0;
    double worst_bone = 0, worst_rot = 0, worst_h = 0, worst_step = 0;
    float prev_root[3] = {0, 0, 0};
    int untouched = 1;
    while (ntrans + nclip < 400) {
        const float *in1 = r.live.values + (size_t)r.f * NV;
        const float *o = feed(&r, 0, &st, &same);
        const float *o1 = pnb_splice_frame(r.sp, 1, in1, NV, RATE, NULL, &same);
        untouched &= same && memcmp(o1, in1, NV * sizeof *o1) == 0;
        double be = bone_error(o);
        if (be > worst_bone) worst_bone = be;
        if (st == PNB_SPLICE_TRANSITION_IN) {
            ntrans++;
        } else if (st == PNB_SPLICE_CLIP) {
            const float *cv = clip->values + (size_t)nclip * NV;
            for (int c = 6; c < NV; c++) {
                double d = angle_diff(o[c], cv[c]);
                if (d > worst_rot) worst_rot = d;
            }
            if (fabs(o[1] - cv[1]) > worst_h) worst_h = fabs(o[1] - cv[1]);
            if (nclip > 0) {
                const float *cp = cv - NV;
                double dc = hypot(cv[0] - cp[0], cv[2] - cp[2]);
                double dout = hypot(o[0] - prev_root[0], o[2] - prev_root[2]);
                if (fabs(dc - dout) > worst_step) worst_step = fabs(dc - dout);
            }
            memcpy(prev_root, o, sizeof prev_root);
            nclip++;
        } else {
            nret++;
            break;
        }
    }
    printf("  transition %d frames, clip %d frames; worst bone %.2e cm, rotation %.2e deg, "
           "height %.2e cm, root step %.2e cm\n", ntrans, nclip, worst_bone, worst_rot, worst_h,
           worst_step);
    CHECK_INT(ntrans, 58);
    CHECK_INT(nclip, clip->nframes);
    CHECK(worst_bone < 1e-3);
    CHECK(worst_rot < 2e-3);
    CHECK(worst_h < 1e-4);
    CHECK(worst_step < 1e-3);
    CHECK(untouched);
    CHECK_INT(st, PNB_SPLICE_TRANSITION_OUT);

    /* The return: at least 59 blended frames (500 ms; longer for a large
     * offset, at most 3 times), then live bit for bit. */
    for (int i = 0; i < 250; i++) {
        const float *in = r.live.values + (size_t)r.f * NV;
        const float *o = feed(&r, 0, &st, &same);
        if (st == PNB_SPLICE_TRANSITION_OUT) nret++;
        else CHECK(same && memcmp(o, in, NV * sizeof *o) == 0);
        if (bone_error(o) > worst_bone) worst_bone = bone_error(o);
    }
    printf("  return blend: %d frames\n", nret);
    CHECK(nret >= 59 && nret <= 180); /* t = 1/120 .. 59/120 s and more; then live is exact */
    CHECK(worst_bone < 1e-3);
    int nev = 0;
    const pnb_splice_event *ev = pnb_splice_events(r.sp, &nev);
    CHECK_INT(nev, 2);
    if (nev == 2) {
        printf("  cue: jump in %.1f cm/s, out %.1f cm/s, live reference %.1f cm/s\n",
               ev[0].jump_in, ev[0].jump_out, ev[0].ref_jump);
        printf("  return: jump %.1f cm/s, reference %.1f cm/s\n", ev[1].jump_in, ev[1].ref_jump);
        CHECK_STR(ev[0].segment, "kata-a");
        CHECK_INT(ev[0].trigger, PNB_TRIGGER_CUE);
        CHECK_INT(ev[1].trigger, PNB_TRIGGER_RETURN);
        CHECK_NEAR(ev[0].phase_s, 0, 1e-9); /* the two frames came out of Z, not the clip */
        /* Inertialization keeps the velocity through the switch. */
        CHECK(ev[1].jump_in < 1.5 * ev[1].ref_jump);
    }

    /* A stall while live holds the pose; live comes back blended. */
    const float *last = pnb_splice_frame(r.sp, 0, r.live.values + (size_t)r.f++ * NV, NV, RATE,
                                         &st, &same);
    float held[NV];
    memcpy(held, last, sizeof held);
    for (int i = 0; i < 5; i++) {
        const float *o = pnb_splice_tick(r.sp, 0, &st);
        CHECK(o && memcmp(o, held, sizeof held) == 0);
    }
    r.f += 5; /* the performer moved on meanwhile */
    /* The first live frame back shows the held pose once more (live's
     * velocity needs two frames), then the blend leaves it from rest. */
    const float *o1 = feed(&r, 0, &st, &same);
    CHECK(st == PNB_SPLICE_LIVE && !same && memcmp(o1, held, sizeof held) == 0);
    const float *o2 = feed(&r, 0, &st, &same);
    CHECK_INT(st, PNB_SPLICE_TRANSITION_OUT);
    CHECK(!same);
    double first_step = 0;
    for (int k = 0; k < NV; k++) {
        double d = fabs(angle_diff(o2[k], held[k]));
        if (d > first_step) first_step = d;
    }
    printf("  resume after a stall: first blended frame within %.2e deg of the held pose\n",
           first_step);
    CHECK(first_step < 0.05);
    for (int i = 0; i < 200; i++) feed(&r, 0, &st, &same);
    CHECK(st == PNB_SPLICE_LIVE && same);

    /* A stall during a clip: the clip carries on, frame by frame. */
    seg = pnb_library_find(lib, "kata-a-part");
    job = pnb_splice_cue(r.sp, 0, seg, 10, PNB_TRIGGER_SCHEDULE, CTX, 120, &err);
    CHECK(job != NULL);
    if (!job) return;
    fake_connect(job);
    CHECK_INT(pnb_splice_job_done(r.sp, job, &err), 0);
    for (int i = 0; i < 65; i++) feed(&r, 0, &st, &same);
    CHECK_INT(st, PNB_SPLICE_CLIP);
    int ok = 1;
    for (int i = 0; i < 10; i++) {
        const float *o = pnb_splice_tick(r.sp, 0, &st);
        const float *cv = clip->values + (size_t)(30 + 10 + 5 + i) * NV;
        for (int c = 6; c < NV; c++) ok &= angle_diff(o[c], cv[c]) < 2e-3;
    }
    CHECK_MSG(ok, "ticks during a clip play the clip's next frames");
    /* A cue during the clip goes straight into the new clip. */
    job = pnb_splice_cue(r.sp, 0, pnb_library_find(lib, "kata-b"), 0, PNB_TRIGGER_CUE, CTX, 120,
                         &err);
    CHECK(job != NULL);
    if (job) {
        feed(&r, 0, &st, &same);
        CHECK_INT(st, PNB_SPLICE_CLIP); /* the old clip plays until Z is ready */
        job->ok = 0;
        snprintf(job->error, sizeof job->error, "gap too long");
        CHECK_INT(pnb_splice_job_done(r.sp, job, &err), -1);
        CHECK_STR(err.msg, "gap too long");
        job = pnb_splice_cue(r.sp, 0, pnb_library_find(lib, "kata-b"), 0, PNB_TRIGGER_CUE, CTX,
                             120, &err);
        fake_connect(job);
        CHECK_INT(pnb_splice_job_done(r.sp, job, &err), 0);
        feed(&r, 0, &st, &same);
        CHECK_INT(st, PNB_SPLICE_TRANSITION_IN);
        CHECK(bone_error(pnb_splice_tick(r.sp, 0, &st)) < 1e-3);
    }
    pnb_splice_free(r.sp);
    pnb_motion_free(&r.live);
}

/* With lookahead the output runs L frames late and the return to live is
 * the connector's, aimed at the real live frames: after it the output is
 * the delayed live stream bit for bit. */
static void test_lookahead(const pnb_library *lib, const pnb_jointmap *pn, const char *dir)
{
    pnb_err err = {0};
    pnb_motion live;
    char p[1024];
    snprintf(p, sizeof p, "%.900s/live.bvh", dir);
    CHECK_INT(pnb_bvh_read(p, &live, NULL, &err), 0);
    pnb_splice_opts o;
    pnb_splice_opts_default(&o);
    o.lookahead_ms = 900; /* 108 frames at 120 fps: gap 60 + context 37 + 3 fit */
    pnb_splicer *sp = pnb_splice_create(lib, pn, &o, &err);
    CHECK_MSG(sp != NULL, "%s", err.msg);
    if (!sp) return;
    const int L = 108;
    int f = 0, delayed_ok = 1, same_any = 0;
    pnb_splice_state st;
    int same;
    for (; f < 300; f++) {
        const float *o1 = pnb_splice_frame(sp, 0, live.values + (size_t)f * NV, NV, RATE, &st, &same);
        const float *want = live.values + (size_t)(f >= L ? f - L : 0) * NV;
        delayed_ok &= memcmp(o1, want, NV * sizeof *o1) == 0;
        same_any |= same;
    }
    CHECK_MSG(delayed_ok, "live output is the input of %d frames ago", L);
    CHECK_MSG(!same_any, "delayed frames are never the input's own bytes");
    int seg = pnb_library_find(lib, "kata-b");
    pnb_splice_job *job = pnb_splice_cue(sp, 0, seg, 0, PNB_TRIGGER_CUE, CTX, 120, &err);
    CHECK(job != NULL);
    if (!job) return;
    fake_connect(job);
    CHECK_INT(pnb_splice_job_done(sp, job, &err), 0);
    int n[4] = {0, 0, 0, 0}, returns_taken = 0, live_after = 0, live_ok = 1;
    double worst_bone = 0;
    for (int i = 0; i < 600; i++, f++) {
        const float *o1 = pnb_splice_frame(sp, 0, live.values + (size_t)(f % live.nframes) * NV,
                                           NV, RATE, &st, &same);
        pnb_splice_job *rj = pnb_splice_take_job(sp);
        if (rj) {
            returns_taken++;
            CHECK_INT(rj->segment, -1);
            CHECK_INT(rj->trigger, PNB_TRIGGER_RETURN);
            fake_connect(rj);
            CHECK_INT(pnb_splice_job_done(sp, rj, &err), 0);
        }
        n[st]++;
        if (bone_error(o1) > worst_bone) worst_bone = bone_error(o1);
        if (st == PNB_SPLICE_LIVE && n[PNB_SPLICE_CLIP] > 0) {
            live_after++;
            live_ok &= memcmp(o1, live.values + (size_t)((f - L) % live.nframes) * NV,
                              NV * sizeof *o1) == 0;
        }
    }
    printf("  lookahead: %d transition, %d clip, %d return frames, then %d live\n",
           n[PNB_SPLICE_TRANSITION_IN], n[PNB_SPLICE_CLIP], n[PNB_SPLICE_TRANSITION_OUT],
           live_after);
    CHECK_INT(returns_taken, 1);
    CHECK_INT(n[PNB_SPLICE_TRANSITION_IN], 60);
    CHECK_INT(n[PNB_SPLICE_CLIP], 180);
    CHECK_INT(n[PNB_SPLICE_TRANSITION_OUT], 60); /* the connector's gap, not a blend */
    CHECK(live_after > 200);
    CHECK_MSG(live_ok, "after the return the output is the delayed live stream bit for bit");
    CHECK(worst_bone < 1e-3);
    int nev = 0;
    const pnb_splice_event *ev = pnb_splice_events(sp, &nev);
    CHECK_INT(nev, 2);
    if (nev == 2) {
        CHECK_INT(ev[1].trigger, PNB_TRIGGER_RETURN);
        CHECK_INT(ev[1].gap, 60);
        CHECK(ev[1].connector_ms > 0);
        printf("  lookahead return: jump in %.1f cm/s, out %.1f cm/s, reference %.1f cm/s\n",
               ev[1].jump_in, ev[1].jump_out, ev[1].ref_jump);
        CHECK(ev[1].jump_in < 1.5 * ev[1].ref_jump);
    }
    pnb_splice_free(sp);
    pnb_motion_free(&live);
}

/* Starting at Z-ready (pnb_splice_advance) sends the same frames as
 * starting on the next input, in the same order and number: one goes out
 * early and the input it stood for sends nothing. */
static void test_advance(const pnb_library *lib, const pnb_jointmap *pn, const char *dir)
{
    pnb_err err = {0};
    char p[1024];
    snprintf(p, sizeof p, "%.900s/live.bvh", dir);
    pnb_motion live;
    CHECK_INT(pnb_bvh_read(p, &live, NULL, &err), 0);
    pnb_splicer *tick = pnb_splice_create(lib, pn, NULL, &err);
    pnb_splicer *early = pnb_splice_create(lib, pn, NULL, &err);
    CHECK(tick && early);
    if (!tick || !early) return;
    enum { N = 700 };
    static float sent_tick[N + 8][NV], sent_early[N + 8][NV];
    int nt = 0, ne = 0, owed_seen = 0, cues = 0;
    int seg[2] = {pnb_library_find(lib, "kata-a-part"), pnb_library_find(lib, "kata-b")};
    for (int i = 0; i < N; i++) {
        const float *in = live.values + (size_t)(i % live.nframes) * NV;
        int owed = pnb_splice_owes(early, 0);
        owed_seen += owed;
        pnb_splice_state st;
        const float *a = pnb_splice_frame(tick, 0, in, NV, RATE, &st, NULL);
        const float *b = pnb_splice_frame(early, 0, in, NV, RATE, &st, NULL);
        if (a) memcpy(sent_tick[nt++], a, sizeof sent_tick[0]);
        if (b && !owed) memcpy(sent_early[ne++], b, sizeof sent_early[0]);
        if (i == 100 || i == 400) {
            /* The same cue on both; one input passes while the job is out. */
            int s = seg[i == 400];
            pnb_splice_job *ja = pnb_splice_cue(tick, 0, s, 0, PNB_TRIGGER_CUE, CTX, 120, &err);
            pnb_splice_job *jb = pnb_splice_cue(early, 0, s, 0, PNB_TRIGGER_CUE, CTX, 120, &err);
            CHECK_MSG(ja && jb, "%s", err.msg);
            if (!ja || !jb) break;
            const float *in2 = live.values + (size_t)(++i % live.nframes) * NV;
            a = pnb_splice_frame(tick, 0, in2, NV, RATE, &st, NULL);
            b = pnb_splice_frame(early, 0, in2, NV, RATE, &st, NULL);
            memcpy(sent_tick[nt++], a, sizeof sent_tick[0]);
            memcpy(sent_early[ne++], b, sizeof sent_early[0]);
            fake_connect(ja);
            fake_connect(jb);
            CHECK_INT(pnb_splice_job_done(tick, ja, &err), 0);
            CHECK_INT(pnb_splice_job_done(early, jb, &err), 0);
            b = pnb_splice_advance(early, 0, &st);
            CHECK(b != NULL && st == PNB_SPLICE_TRANSITION_IN);
            if (b) memcpy(sent_early[ne++], b, sizeof sent_early[0]);
            cues++;
        }
    }
    CHECK_INT(cues, 2);
    CHECK_INT(owed_seen, 2);
    /* Up to the last input both sent one frame per input. */
    CHECK_INT(ne, nt);
    int differ = 0;
    for (int k = 0; k < nt && k < ne; k++)
        differ += memcmp(sent_tick[k], sent_early[k], sizeof sent_tick[0]) != 0;
    CHECK_INT(differ, 0);
    CHECK(pnb_splice_advance(early, 3, NULL) == NULL); /* no output yet */
    pnb_splice_free(tick);
    pnb_splice_free(early);
    pnb_motion_free(&live);
}

int main(void)
{
    const char *tmp = getenv("PNB_TEST_TMP");
    char dir[1024];
    snprintf(dir, sizeof dir, "%.900s/splice", tmp ? tmp : "/tmp");
    mkdir(tmp ? tmp : "/tmp", 0755);
    mkdir(dir, 0755);
    pnb_err err = {0};
    CHECK_INT(pnb_skeleton_builtin(&g_skel, PNB_SKEL_PN, PNB_LAYOUT_NODISP, &err), 0);
    const char *bad = ",\n {\"name\": \"Bad Name\", \"file\": \"a.bvh\"},\n"
                      " {\"name\": \"up\", \"file\": \"../a.bvh\"},\n"
                      " {\"name\": \"gone\", \"file\": \"missing.bvh\"},\n"
                      " {\"name\": \"back\", \"file\": \"a.bvh\", \"start\": 100, \"end\": 50},\n"
                      " {\"name\": \"odd\", \"file\": \"a.bvh\", \"colour\": 1},\n"
                      " {\"name\": \"kata-b\", \"file\": \"b.bvh\"}";
    CHECK_INT(sf_write_library(dir, bad), 0);
    test_library(dir);

    pnb_library lib;
    CHECK_INT(pnb_library_load(&lib, dir, sf_resolve, NULL, &err), 0);
    char mp[1024];
    sf_resolve(NULL, "pn", mp, sizeof mp, &err);
    pnb_jointmap pn;
    CHECK_INT(pnb_jointmap_load(mp, &pn, &err), 0);
    test_splice(&lib, &pn, dir);
    test_lookahead(&lib, &pn, dir);
    test_advance(&lib, &pn, dir);
    pnb_library_free(&lib);
    pnb_skeleton_free(&g_skel);
    return check_summary("splice");
}
