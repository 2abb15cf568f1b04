/* Upstream stalls, end to end: `pnbridge play` (binary, 120 fps) is
 * stopped with SIGSTOP for half a second, twice, while `pnbridge run`
 * splices with the shipped model and a synthetic kata library.
 *  - Stalled while live: the bridge's own timer sends the held pose at the
 *    nominal rate, frame for frame the last live one, and when play comes
 *    back (it skips ahead to the present, so the live pose jumps) the
 *    output leaves the held pose from rest (at the join no joint's
 *    velocity jumps by more than 1.5 times the live motion's largest) and
 *    blends onto live (the largest jump over the blend is under 5 % of
 *    the cut straight from play), then is live bit for bit again.
 *  - Stalled during a clip: the clip carries on at the nominal rate, a new
 *    pose every frame.
 *  - Throughout: no silence longer than the 6 frame periods the bridge
 *    waits before it takes over, 120 frames a second after each stall, and
 *    bone lengths exact. */
#include <math.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>

#include "src/axis/axis.h"
#include "src/bvh/bvh.h"
#include "src/bvh/jointmap.h"
#include "tests/support/check.h"
#include "tests/support/play_client.h"
#include "tests/support/bridge_client.h"
#include "tests/support/splice_fixture.h"

#define RATE 120.0
#define NV 180
#define STALL_MS 500

static pnb_skeleton g_skel;
static pnb_jointmap g_map;

/* Model positions (63) of every frame of s from index a to b. */
static float *positions(const pc_stream *s, size_t a, size_t b)
{
    float *P = calloc((b - a) * 63 + 1, sizeof *P);
    for (size_t i = a; P && i < b; i++) {
        pnb_vec3 pos[64];
        pnb_quat rot[64];
        pnb_fk(&g_skel, s->f[i].values, pos, rot);
        pnb_jointmap_apply(&g_map, pos, P + (i - a) * 63);
    }
    return P;
}

/* Largest velocity change of any model joint (cm/s) over frames a..b-1 of
 * s (each against the two before it). */
static double worst_jump(const pc_stream *s, size_t a, size_t b)
{
    if (a < 2 || b <= a) return 0;
    float *P = positions(s, a - 2, b);
    double worst = 0;
    for (size_t i = 2; P && i < b - a + 2; i++)
        for (int j = 0; j < 21; j++) {
            double q = 0;
            for (int c = 0; c < 3; c++) {
                size_t k = (size_t)(3 * j + c);
                double d = (double)P[i * 63 + k] - 2.0 * (double)P[(i - 1) * 63 + k] +
                           (double)P[(i - 2) * 63 + k];
                q += d * d;
            }
            if (q > worst) worst = q;
        }
    free(P);
    return sqrt(worst) * RATE;
}

/* First frame of s that arrived at or after t. */
static size_t first_after(const pc_stream *s, uint64_t t)
{
    size_t i = 0;
    while (i < s->n && s->f[i].t_ns < t) i++;
    return i;
}

static size_t count_between(const pc_stream *s, uint64_t a, uint64_t b)
{
    return first_after(s, b) - first_after(s, a);
}

int main(void)
{
    char model[1024], dir[1024], take[1200];
    if (sf_model_path(model, sizeof model) != 0) return CHECK_SKIP;
    snprintf(dir, sizeof dir, "%.900s/splice_stall", pc_tmpdir());
    mkdir(dir, 0755);
    pnb_err err = {0};
    CHECK_MSG(sf_pn_map(&g_skel, &g_map, &err) == 0, "pn map: %s", err.msg);
    CHECK_INT(sf_write_library(dir, ""), 0);
    snprintf(take, sizeof take, "%s/live.bvh", dir);
    CHECK_INT(sf_write_take(take, 1200, RATE, 0, PNB_LAYOUT_NODISP), 0);

    pc_proc play;
    const char *pargs[] = {"play", "--port", "0", "--format", "binary", "--loop", take, NULL};
    if (pc_spawn(&play, "stall_play", pargs, 1) != 0) return check_summary("splice_stall");
    splice_rig r;
    int up = splice_rig_start(&r, play.port, model, dir, NULL);
    CHECK_MSG(up == 0, "the bridge did not start");
    if (up != 0) {
        pc_stop(&play, SIGTERM, 3000);
        return check_summary("splice_stall");
    }

    /* 1.5 s live, then play stops while the avatar is live. */
    splice_rig_pump(&r, 1500);
    uint64_t stop1 = pc_now_ns();
    kill(play.pid, SIGSTOP);
    splice_rig_pump(&r, STALL_MS);
    uint64_t cont1 = pc_now_ns();
    kill(play.pid, SIGCONT);
    splice_rig_pump(&r, 2200); /* the blend takes up to 3 x 500 ms */
    uint64_t cue_at = pc_now_ns();

    /* A cue; 0.9 s on (past the 0.5 s transition, inside the 2 s clip)
     * play stops again. */
    char rep[1024];
    CHECK_INT(bc_control(r.cport, "{\"cmd\":\"cue\",\"segment\":\"kata-a\"}", rep, sizeof rep), 0);
    CHECK_MSG(strstr(rep, "\"ok\":true") != NULL, "cue: %s", rep);
    splice_rig_pump(&r, 900);
    uint64_t stop2 = pc_now_ns();
    kill(play.pid, SIGSTOP);
    splice_rig_pump(&r, STALL_MS);
    uint64_t cont2 = pc_now_ns();
    kill(play.pid, SIGCONT);
    splice_rig_pump(&r, 2500);
    splice_rig_stop(&r);
    pc_stop(&play, SIGTERM, 5000);
    const pc_stream sb = r.sb, sd = r.sd; /* read only from here; freed with r */

    printf("bridge %zu frames, direct %zu\n", sb.n, sd.n);
    CHECK(sb.n > 800 && sd.n > 600);
    uint64_t ms = 1000000ull, wait_ns = (uint64_t)(6.0 / RATE * 1e9);

    /* Stalled while live: the held pose at the nominal rate. */
    size_t a1 = first_after(&sb, stop1 + wait_ns + 20 * ms), b1 = first_after(&sb, cont1);
    size_t nhold = b1 - a1, same = 0;
    for (size_t i = a1 + 1; i < b1; i++)
        same += memcmp(sb.f[i].values, sb.f[a1].values, NV * sizeof(float)) == 0;
    double want = (double)(cont1 - stop1 - wait_ns - 20 * ms) * 1e-9 * RATE;
    printf("stall while live: %zu frames sent by the bridge (%.0f expected), %zu of them the "
           "held pose; %zu from play\n", nhold, want, same + (nhold > 0),
           count_between(&sd, stop1 + 10 * ms, cont1));
    CHECK(nhold >= (size_t)(0.85 * want) && nhold <= (size_t)(1.15 * want) + 1);
    CHECK_INT((int)same, (int)nhold - 1);
    CHECK_INT((int)count_between(&sd, stop1 + 10 * ms, cont1), 0);

    /* Back: the direct stream cuts, the bridge blends. */
    size_t r0 = first_after(&sb, cont1), d0 = first_after(&sd, cont1);
    size_t ref_a = first_after(&sd, stop1 - 1000 * ms), ref_b = first_after(&sd, stop1);
    double ref = worst_jump(&sd, ref_a, ref_b);
    double cut = worst_jump(&sd, d0, d0 + 3 < sd.n ? d0 + 3 : sd.n);
    double join = worst_jump(&sb, r0, r0 + 3);
    double blend = worst_jump(&sb, r0, first_after(&sb, cue_at));
    /* The blend is over before the cue: the output is live again. */
    const pc_frame *last = &sb.f[first_after(&sb, cue_at) - 1];
    int live_again = 0;
    for (size_t i = first_after(&sd, cue_at - 100 * ms); i < sd.n && !live_again; i++)
        live_again = memcmp(sd.f[i].values, last->values, NV * sizeof(float)) == 0;
    printf("return after the stall: live motion's largest velocity jump %.1f cm/s; at the resume "
           "%.1f cm/s straight from play, through the bridge %.1f cm/s at the join and %.1f cm/s "
           "at most over the blend; live again before the cue: %s\n", ref, cut, join, blend,
           live_again ? "yes" : "no");
    CHECK(cut > 20 * ref);   /* play skipped ahead: there is a cut to smooth */
    CHECK(join <= 1.5 * ref);
    CHECK(blend <= 0.05 * cut);
    CHECK(live_again);

    /* Stalled during the clip: a new pose every frame. */
    size_t a2 = first_after(&sb, stop2 + wait_ns + 20 * ms), b2 = first_after(&sb, cont2);
    size_t moving = 0;
    for (size_t i = a2 + 1; i < b2; i++)
        moving += memcmp(sb.f[i].values, sb.f[i - 1].values, NV * sizeof(float)) != 0;
    want = (double)(cont2 - stop2 - wait_ns - 20 * ms) * 1e-9 * RATE;
    printf("stall during the clip: %zu frames (%.0f expected), %zu of them a new pose\n", b2 - a2,
           want, moving + (b2 > a2));
    CHECK(b2 - a2 >= (size_t)(0.85 * want) && b2 - a2 <= (size_t)(1.15 * want) + 1);
    CHECK_INT((int)moving, (int)(b2 - a2) - 1);

    /* Throughout: silences, rates after each stall, bones. */
    double gap = 0, worst_bone = 0;
    for (size_t i = 1; i < sb.n; i++) {
        double g = (double)(sb.f[i].t_ns - sb.f[i - 1].t_ns) * 1e-6;
        if (g > gap) gap = g;
    }
    for (size_t i = 0; i < sb.n; i++) {
        double e = sf_bone_error(&g_skel, sb.f[i].values);
        if (e > worst_bone) worst_bone = e;
    }
    size_t after1 = count_between(&sb, cont1 + 300 * ms, cont1 + 1300 * ms);
    size_t after2 = count_between(&sb, cont2 + 300 * ms, cont2 + 1300 * ms);
    printf("longest silence %.1f ms; frames in the second after each stall %zu, %zu; worst bone "
           "error %.2e cm\n", gap, after1, after2, worst_bone);
    CHECK(gap < 6.0 / RATE * 1e3 + 40.0);
    CHECK(after1 >= 110 && after1 <= 130);
    CHECK(after2 >= 110 && after2 <= 130);
    CHECK(worst_bone < 1e-3);

    splice_rig_free(&r);
    pnb_skeleton_free(&g_skel);
    return check_summary("splice_stall");
}
