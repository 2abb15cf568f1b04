/* The splice end to end, with the shipped model: `pnbridge play` streams two
 * avatars (binary, 120 fps), `pnbridge run` splices with model/default.pnm
 * and a synthetic kata library, the test cues segments on the control
 * channel and reads what a client receives next to the stream straight
 * from play.  Checked over 60 s (PNB_SPLICE_SECONDS to change it):
 *  - the output rate equals the input rate (frame counts), FrameIndex +1;
 *  - Avatar01, never cued, is the upstream's frames bit for bit;
 *  - every Avatar00 frame is the live frame, a transition frame or the
 *    clip's own frame (rotations as in the file, re-rooted);
 *  - each cued clip plays whole, from its first frame to its last;
 *  - at both joins of each transition no model joint's velocity jumps by
 *    more than 1.5 times the largest jump of the motion around it;
 *  - bone lengths are exact on every frame;
 *  - each transition starts within one frame period of the connector's
 *    result (cue to first transition frame, minus the connector's time). */
#include <cjson/cJSON.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>

#include "src/axis/axis.h"
#include "src/bvh/bvh.h"
#include "src/bvh/jointmap.h"
#include "src/splice/library.h"
#include "tests/support/check.h"
#include "tests/support/play_client.h"
#include "tests/support/bridge_client.h"
#include "tests/support/splice_fixture.h"

#define RATE 120.0
#define NV 180
#define MAX_CUES 8

static pnb_skeleton g_skel;
static pnb_jointmap g_map;

/* Index of the take's frame equal to v bit for bit, trying after `hint`
 * first; -1 when none is. */
static int find_frame(const pnb_motion *m, const float *v, int hint)
{
    int n = m->nframes;
    for (int k = 0; k < n; k++) {
        int f = (hint + 1 + k) % n;
        if (f < 0) f += n;
        if (memcmp(m->values + (size_t)f * NV, v, NV * sizeof(float)) == 0) return f;
    }
    return -1;
}

/* Frames of one avatar out of a stream. */
static int frames_of(const pc_stream *s, const char *name, const pc_frame **out, int cap)
{
    int n = 0;
    for (size_t i = 0; i < s->n && n < cap; i++)
        if (strcmp(s->f[i].name, name) == 0) out[n++] = &s->f[i];
    return n;
}

static void model_pos(const float *v, float *p63)
{
    pnb_vec3 pos[64];
    pnb_quat rot[64];
    pnb_fk(&g_skel, v, pos, rot);
    pnb_jointmap_apply(&g_map, pos, p63);
}

/* Largest joint velocity change at frame i (cm/s), from positions P. */
static int g_worst_joint;
static double jump_at(const float *P, int i)
{
    double best = 0;
    g_worst_joint = -1;
    for (int j = 0; j < 21; j++) {
        double s = 0;
        for (int c = 0; c < 3; c++) {
            size_t k = (size_t)(3 * j + c);
            double d = (double)P[(size_t)i * 63 + k] - 2.0 * (double)P[(size_t)(i - 1) * 63 + k] +
                       (double)P[(size_t)(i - 2) * 63 + k];
            s += d * d;
        }
        if (s > best) {
            best = s;
            g_worst_joint = j;
        }
    }
    return sqrt(best) * RATE;
}

static double bone_error(const float *v) { return sf_bone_error(&g_skel, v); }

/* 1 when v's rotations (all but the root position) equal clip frame c's. */
static int is_clip_frame(const float *v, const float *c)
{
    for (int k = 3; k < NV; k++) {
        if (k < 6) continue; /* the root's rotation is turned by the re-rooting */
        double d = fmod((double)v[k] - (double)c[k] + 540.0, 360.0) - 180.0;
        if (fabs(d) > 2e-3) return 0;
    }
    return 1;
}

typedef struct cue {
    const char *segment;
    double at_s;
    uint64_t sent_ns;
    double first_ms;   /* cue sent to the first transition frame received */
} cue;

int main(void)
{
    char model[1024], dir[1024], p[1200], pb[1200];
    if (sf_model_path(model, sizeof model) != 0) return CHECK_SKIP;
    const char *env_s = getenv("PNB_SPLICE_SECONDS");
    double seconds = env_s ? atof(env_s) : 60.0;
    if (seconds < 20) seconds = 20;
    snprintf(dir, sizeof dir, "%.900s/splice_live", pc_tmpdir());
    mkdir(dir, 0755);
    pnb_err err = {0};
    CHECK_MSG(sf_pn_map(&g_skel, &g_map, &err) == 0, "pn map: %s", err.msg);
    CHECK_INT(sf_write_library(dir, ""), 0);
    pnb_library lib;
    CHECK_INT(pnb_library_load(&lib, dir, sf_resolve, NULL, &err), 0);
    snprintf(p, sizeof p, "%s/live.bvh", dir);
    snprintf(pb, sizeof pb, "%s/other.bvh", dir);
    CHECK_INT(sf_write_take(p, 1200, RATE, 0, PNB_LAYOUT_NODISP), 0);
    CHECK_INT(sf_write_take(pb, 1200, RATE, 4, PNB_LAYOUT_NODISP), 0);

    pc_proc play;
    const char *pargs[] = {"play", "--port", "0", "--format", "binary", "--loop", "--avatar",
                           "Avatar00", "--multi", pb, "--avatar", "Avatar01", p, NULL};
    if (pc_spawn(&play, "splice_play", pargs, 1) != 0) return check_summary("splice_live");
    splice_rig r;
    const char *extra[] = {"--log-level", "info", NULL};
    int up = splice_rig_start(&r, play.port, model, dir, extra);
    CHECK_MSG(up == 0, "the bridge did not start");
    if (up != 0) {
        pc_stop(&play, SIGTERM, 3000);
        return check_summary("splice_live");
    }

    /* Each cue needs about 4 s: 0.5 s of transition, the clip, the blend. */
    cue cues[] = {{"kata-a", 4, 0, 0}, {"kata-b", 4 + (seconds - 4) / 3, 0, 0},
                  {"kata-a-part", 4 + 2 * (seconds - 4) / 3, 0, 0}};
    int ncues = 3, next = 0;
    uint64_t t0 = pc_now_ns(), end = t0 + (uint64_t)(seconds * 1e9);
    while (pc_now_ns() < end) {
        double t = (double)(pc_now_ns() - t0) * 1e-9;
        if (next < ncues && t >= cues[next].at_s) {
            char req[256], rep[1024];
            snprintf(req, sizeof req, "{\"cmd\":\"cue\",\"segment\":\"%s\",\"avatar\":\"Avatar00\"}",
                     cues[next].segment);
            cues[next].sent_ns = pc_now_ns();
            CHECK_INT(bc_control(r.cport, req, rep, sizeof rep), 0);
            CHECK_MSG(strstr(rep, "\"ok\":true") != NULL, "cue %s: %s", cues[next].segment, rep);
            next++;
        }
        splice_rig_pump(&r, 5);
    }
    char status[65536];
    CHECK_INT(bc_control(r.cport, "{\"cmd\":\"status\"}", status, sizeof status), 0);
    CHECK_INT(splice_rig_stop(&r), 0);
    CHECK_INT(pc_stop(&play, SIGTERM, 5000), 0);
    const pc_stream sb = r.sb, sd = r.sd; /* read only from here; freed with r */

    /* Split per avatar. */
    int cap = (int)(seconds * RATE * 1.2) + 1000;
    const pc_frame **b0 = calloc((size_t)cap, sizeof *b0), **b1 = calloc((size_t)cap, sizeof *b1);
    const pc_frame **d0 = calloc((size_t)cap, sizeof *d0), **d1 = calloc((size_t)cap, sizeof *d1);
    int nb0 = frames_of(&sb, "Avatar00", b0, cap), nb1 = frames_of(&sb, "Avatar01", b1, cap);
    int nd0 = frames_of(&sd, "Avatar00", d0, cap), nd1 = frames_of(&sd, "Avatar01", d1, cap);
    printf("received: bridge %d + %d frames, direct %d + %d frames over %.0f s\n", nb0, nb1, nd0,
           nd1, seconds);
    /* One output per input: both avatars' counts agree and match the rate. */
    CHECK(abs(nb0 - nb1) <= 1);
    CHECK_MSG(fabs(nb0 - seconds * RATE) < 0.01 * seconds * RATE, "%d frames in %.0f s", nb0,
              seconds);
    int idx_ok = 1;
    for (int i = 1; i < nb0; i++) idx_ok &= b0[i]->frame_index == b0[i - 1]->frame_index + 1;
    CHECK_MSG(idx_ok, "FrameIndex counts up by one on the spliced avatar");

    /* Each output frame is looked up in the take it came from (binary
     * floats are the file's, bit for bit): a live frame is one of the
     * take's; a held frame (upstream silent for a moment: the daemon holds
     * the pose) repeats the one before; anything else the splice made. */
    pnb_motion take0, take1;
    CHECK_INT(pnb_bvh_read(p, &take0, NULL, &err), 0);
    CHECK_INT(pnb_bvh_read(pb, &take1, NULL, &err), 0);
    /* Avatar01: the take's frames in order (cyclic), holds allowed only
     * as the rare stall makes them. */
    int prev = -1, bad1 = 0, holds1 = 0;
    for (int k = 0; k < nb1; k++) {
        int at = find_frame(&take1, b1[k]->values, prev);
        if (at >= 0 && (prev < 0 || at == (prev + 1) % take1.nframes)) prev = at;
        else if (k > 0 && memcmp(b1[k]->values, b1[k - 1]->values, NV * sizeof(float)) == 0) holds1++;
        else bad1++;
    }
    printf("Avatar01: %d frames, %d held, %d altered\n", nb1, holds1, bad1);
    CHECK_MSG(bad1 == 0, "Avatar01 passes through untouched: %d frames altered", bad1);
    CHECK_MSG(holds1 <= nb1 / 100, "Avatar01: %d held frames", holds1);
    int n = nb0;
    char *kind = calloc((size_t)(n > 0 ? n : 1), 1);
    float *P = calloc((size_t)(n > 0 ? n : 1) * 63, sizeof *P);
    double worst_bone = 0;
    for (int i = 0; i < n; i++) {
        if (find_frame(&take0, b0[i]->values, -1) >= 0) kind[i] = 'L';
        else if (i > 0 && memcmp(b0[i]->values, b0[i - 1]->values, NV * sizeof(float)) == 0 &&
                 kind[i - 1] != 'T')
            kind[i] = 'L'; /* a held live pose */
        else kind[i] = 'T';
        model_pos(b0[i]->values, P + (size_t)i * 63);
        double be = bone_error(b0[i]->values);
        if (be > worst_bone) worst_bone = be;
    }
    printf("worst bone length error %.2e cm\n", worst_bone);
    CHECK(worst_bone < 1e-3);

    /* Each transition: L...L T...T C...C (blend) L. */
    int ci = 0, i = 1;
    while (i < n && ci < ncues) {
        while (i < n && kind[i] == 'L') i++;
        if (i >= n) break;
        int i0 = i;
        const pnb_library_segment *g = &lib.segments[pnb_library_find(&lib, cues[ci].segment)];
        const pnb_motion *cm = &lib.clips[g->clip].motion;
        /* The clip's first frame after the transition. */
        int i1 = -1;
        for (int k = i0; k < n && k < i0 + 200 && i1 < 0; k++)
            if (is_clip_frame(b0[k]->values, cm->values + (size_t)g->start * NV)) i1 = k;
        CHECK_MSG(i1 > i0, "cue %s: the clip starts after a transition", cues[ci].segment);
        if (i1 <= i0) break;
        int whole = 1, len = g->end - g->start;
        for (int k = 0; k < len && i1 + k < n; k++) {
            whole &= is_clip_frame(b0[i1 + k]->values, cm->values + (size_t)(g->start + k) * NV);
            kind[i1 + k] = 'C';
        }
        CHECK_MSG(whole, "cue %s: the clip's %d frames appear as they are", cues[ci].segment, len);
        /* The cue took effect within a frame of the connector's result. */
        double lat_ms = (double)(b0[i0]->t_ns - cues[ci].sent_ns) * 1e-6;
        cues[ci].first_ms = lat_ms;
        /* Jumps at the joins against the motion around them. */
        double ref = 0;
        for (int k = i0 - (int)RATE; k < i0; k++)
            if (k >= 2 && jump_at(P, k) > ref) ref = jump_at(P, k);
        for (int k = i1 + 2; k < i1 + len && k < n; k++)
            if (jump_at(P, k) > ref) ref = jump_at(P, k);
        double j_in = fmax(jump_at(P, i0), jump_at(P, i0 + 1));
        double j_out = fmax(jump_at(P, i1), jump_at(P, i1 + 1));
        printf("cue %-12s transition %d frames, first frame %.1f ms after the cue; jumps: in "
               "%.0f, out %.0f, around %.0f cm/s\n", cues[ci].segment, i1 - i0, lat_ms, j_in,
               j_out, ref);
        CHECK_MSG(j_in <= 1.5 * ref, "cue %s: jump in %.0f > 1.5 x %.0f", cues[ci].segment, j_in,
                  ref);
        CHECK_MSG(j_out <= 1.5 * ref, "cue %s: jump out %.0f > 1.5 x %.0f", cues[ci].segment,
                  j_out, ref);
        CHECK_MSG(lat_ms < 100, "cue %s: %.1f ms to the first transition frame", cues[ci].segment,
                  lat_ms);
        i = i1 + len;
        /* The blend back, then live again. */
        int r0 = i;
        while (i < n && kind[i] != 'L') i++;
        if (r0 < n) {
            double j_ret = fmax(jump_at(P, r0), jump_at(P, r0 + 1));
            printf("  return: %d blended frames, jump %.0f cm/s\n", i - r0, j_ret);
            CHECK_MSG(j_ret <= 1.5 * ref, "return: jump %.0f > 1.5 x %.0f", j_ret, ref);
        }
        ci++;
    }
    CHECK_INT(ci, ncues);

    /* /status: the transitions with their figures. */
    cJSON *st = cJSON_Parse(status);
    cJSON *tr = st ? cJSON_GetObjectItem(cJSON_GetObjectItem(st, "status"), "transitions") : NULL;
    CHECK(cJSON_IsArray(tr));
    /* The splicer's default views for the shipped model (trained with
     * --reverse): the window and the window played backwards, no mirror. */
    cJSON *spl = st ? cJSON_GetObjectItem(cJSON_GetObjectItem(st, "status"), "splice") : NULL;
    CHECK(cJSON_IsFalse(cJSON_GetObjectItem(spl, "mirror")));
    CHECK(cJSON_IsTrue(cJSON_GetObjectItem(spl, "reverse")));
    int ncue_ev = 0;
    for (cJSON *e = tr ? tr->child : NULL; e; e = e->next) {
        cJSON *ms = cJSON_GetObjectItem(e, "connector_ms");
        if (strcmp(cJSON_GetStringValue(cJSON_GetObjectItem(e, "trigger")), "cue") != 0 ||
            ncue_ev >= ncues)
            continue;
        CHECK(ms && ms->valuedouble > 0 && ms->valuedouble < 50);
        CHECK_STR(cJSON_GetStringValue(cJSON_GetObjectItem(e, "segment")), cues[ncue_ev].segment);
        /* The bridge's own clock: from the connector's result being back on
         * the loop to the first transition frame going out, at most one
         * frame period (it goes with the next upstream frame). */
        cJSON *rf = cJSON_GetObjectItem(e, "ready_to_first_ms");
        double wait = cJSON_IsNumber(rf) ? rf->valuedouble : 1e9;
        printf("  %s: connector %.2f ms, first transition frame %.2f ms after Z was ready; "
               "%.2f ms after the cue was sent\n", cues[ncue_ev].segment,
               ms ? ms->valuedouble : 0, wait, cues[ncue_ev].first_ms);
        CHECK_MSG(wait <= 1000.0 / RATE + 0.5, "%s: %.2f ms after Z was ready",
                  cues[ncue_ev].segment, wait);
        ncue_ev++;
    }
    CHECK_INT(ncue_ev, ncues);
    cJSON_Delete(st);

    free(kind);
    free(P);
    pnb_motion_free(&take0);
    pnb_motion_free(&take1);
    free(b0);
    free(b1);
    free(d0);
    free(d1);
    splice_rig_free(&r);
    pnb_library_free(&lib);
    pnb_skeleton_free(&g_skel);
    return check_summary("splice_live");
}
