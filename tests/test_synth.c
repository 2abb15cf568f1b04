/* pnbridge synth: determinism, the physical checks on every clip and on
 * the performance (bone lengths, feet on the floor, hands on one pole,
 * smooth motion), index.json, and that recordings/ is what the default
 * seed makes now. */
#include <cjson/cJSON.h>
#include <getopt.h>
#include <stdint.h>
#include <unistd.h>

#include "src/bvh/bvh.h"
#include "src/bvh/skeleton.h"
#include "src/cli/commands.h"
#include "src/synth/synth.h"
#include "tests/support/check.h"
#include "tests/support/util.h"

/* Limits of the checks (cm, cm/s, deg). */
#define BONE_TOL 1e-3
#define FLOOR_TOL 0.5
#define HANDS_MIN 30.0
#define HANDS_MAX 70.0
/* Largest change of any joint's speed from one frame to the next at
 * 120 fps: the kata peak near 150 cm/s (fingertips in a strike); a pop of
 * 1 cm in one frame alone makes 240. */
#define DV_MAX 200.0
#define DEG_STEP_MAX 20.0   /* any rotation channel, one frame */
#define POS_STEP_MAX 4.0    /* the root's position channels, one frame (480 cm/s) */

static char tmp_root[2048];

static int run_synth(int n, char **args)
{
    char *argv[16];
    argv[0] = "synth";
    for (int i = 0; i < n; i++) argv[i + 1] = args[i];
    argv[n + 1] = NULL;
    optind = 0;
    opterr = 0;
    return pnb_cmd_synth(n + 1, argv);
}

/* 1 when both files exist with the same bytes. */
static int same_file(const char *a, const char *b)
{
    size_t la, lb;
    char *x = tu_slurp(a, &la), *y = tu_slurp(b, &lb);
    int same = x && y && la == lb && memcmp(x, y, la) == 0;
    free(x);
    free(y);
    return same;
}

/* Generates the library (and a performance) with seed into tmp/sub. */
static int generate(const char *sub, char *seed, int performance)
{
    char dir[2300], perf[2300];
    snprintf(dir, sizeof dir, "%s/%s/kata", tmp_root, sub);
    snprintf(perf, sizeof perf, "%s/%s/performance.bvh", tmp_root, sub);
    char *args[] = {"-o", dir, "--seed", seed, "--force", "--performance", perf};
    return run_synth(performance ? 7 : 5, args);
}

static void path_of(char *out, size_t cap, const char *sub, const char *file)
{
    snprintf(out, cap, "%s/%s/%s", tmp_root, sub, file);
}

/* ---- the physical checks on one motion -------------------------------- */

static void check_motion(const char *name, const pnb_motion *m)
{
    const pnb_skeleton *s = &m->skel;
    CHECK_MSG(pnb_skeleton_recognise(s) == PNB_SKEL_PN, "%s: not the PN skeleton", name);
    CHECK_MSG(fabs(m->rate - 120.0) < 1e-9, "%s: rate %g", name, m->rate);
    int nj = s->njoints, nc = s->nchannels;
    int feet[2] = {pnb_skeleton_find(s, "RightFoot"), pnb_skeleton_find(s, "LeftFoot")};
    int hands[2] = {pnb_skeleton_find(s, "RightHand"), pnb_skeleton_find(s, "LeftHand")};
    if (feet[0] < 0 || feet[1] < 0 || hands[0] < 0 || hands[1] < 0 || nj > 64) {
        CHECK_MSG(0, "%s: joints missing", name);
        return;
    }
    pnb_vec3 p[64], prev[64], prev2[64], end[64];
    pnb_quat q[64];
    double len0[64] = {0};
    double bone_err = 0, low_min = 1e9, low_max = -1e9, hands_min = 1e9, hands_max = 0;
    double dv_max = 0, deg_step = 0, pos_step = 0;
    int finite = 1, dv_frame = -1;
    for (int f = 0; f < m->nframes; f++) {
        const float *v = m->values + (size_t)f * nc;
        for (int c = 0; c < nc; c++) finite = finite && isfinite(v[c]);
        pnb_fk(s, v, p, q);
        pnb_fk_end_sites(s, p, q, end);
        for (int j = 1; j < nj; j++) {
            double l = pnb_vec3_norm(pnb_vec3_sub(p[j], p[s->joints[j].parent]));
            if (f == 0) len0[j] = l;
            bone_err = fmax(bone_err, fabs(l - len0[j]));
        }
        double low = fmin(end[feet[0]].y, end[feet[1]].y);
        low_min = fmin(low_min, low);
        low_max = fmax(low_max, low);
        double hd = pnb_vec3_norm(pnb_vec3_sub(p[hands[0]], p[hands[1]]));
        hands_min = fmin(hands_min, hd);
        hands_max = fmax(hands_max, hd);
        if (f >= 2)
            for (int j = 0; j < nj; j++) {
                pnb_vec3 a = pnb_vec3_sub(p[j], prev[j]), b = pnb_vec3_sub(prev[j], prev2[j]);
                double dv = pnb_vec3_norm(pnb_vec3_sub(a, b)) * m->rate;
                if (dv > dv_max) dv_max = dv, dv_frame = f;
            }
        if (f >= 1)
            for (int j = 0; j < nj; j++)
                for (int c = 0; c < s->joints[j].nch; c++) {
                    int k = s->joints[j].ch_start + c;
                    double d = fabs((double)v[k] - (double)v[k - nc]);
                    if (s->joints[j].ch[c] >= PNB_CH_XROT) deg_step = fmax(deg_step, d);
                    else pos_step = fmax(pos_step, d);
                }
        memcpy(prev2, prev, sizeof prev);
        memcpy(prev, p, sizeof prev);
    }
    CHECK_MSG(finite, "%s: a value is not finite", name);
    CHECK_MSG(bone_err <= BONE_TOL, "%s: a bone length changes by %g cm", name, bone_err);
    CHECK_MSG(low_min >= -FLOOR_TOL, "%s: the lower toe goes %.3f cm under the floor", name,
              -low_min);
    CHECK_MSG(low_max <= FLOOR_TOL, "%s: both feet off the floor (lower toe at %.3f cm)", name,
              low_max);
    CHECK_MSG(hands_min >= HANDS_MIN && hands_max <= HANDS_MAX,
              "%s: hands %.1f..%.1f cm apart (expected %g..%g)", name, hands_min, hands_max,
              HANDS_MIN, HANDS_MAX);
    CHECK_MSG(dv_max <= DV_MAX, "%s: a joint's speed jumps %.0f cm/s at frame %d (max %g)", name,
              dv_max, dv_frame, DV_MAX);
    CHECK_MSG(deg_step <= DEG_STEP_MAX, "%s: a rotation channel steps %.2f deg", name, deg_step);
    CHECK_MSG(pos_step <= POS_STEP_MAX, "%s: the root steps %.2f cm", name, pos_step);
}

/* ---- index.json ------------------------------------------------------- */

static int good_name(const char *s)
{
    size_t n = strlen(s);
    if (n == 0 || n > 63) return 0;
    for (size_t i = 0; i < n; i++)
        if (!((s[i] >= 'a' && s[i] <= 'z') || (s[i] >= '0' && s[i] <= '9') || s[i] == '-'))
            return 0;
    return 1;
}

static int has_tag(const cJSON *tags, const char *tag)
{
    const cJSON *t;
    cJSON_ArrayForEach(t, tags) {
        if (cJSON_IsString(t) && strcmp(t->valuestring, tag) == 0) return 1;
    }
    return 0;
}

/* Checks an index (dir/json) and each segment's range against its file;
 * the physical checks run on every file it names.  Returns the number of
 * segments. */
static int check_index(const char *dir, const char *json, int library)
{
    char path[4096];
    snprintf(path, sizeof path, "%s/%s", dir, json);
    size_t len;
    char *text = tu_slurp(path, &len);
    CHECK_MSG(text != NULL, "%s missing", path);
    if (!text) return 0;
    cJSON *root = cJSON_ParseWithLength(text, len);
    free(text);
    CHECK_MSG(root != NULL, "%s does not parse", path);
    if (!root) return 0;
    const cJSON *ver = cJSON_GetObjectItemCaseSensitive(root, "version");
    CHECK(cJSON_IsNumber(ver) && ver->valuedouble == 1);
    CHECK(cJSON_IsString(cJSON_GetObjectItemCaseSensitive(root, "description")));
    const cJSON *segs = cJSON_GetObjectItemCaseSensitive(root, "segments"), *e;
    CHECK(cJSON_IsArray(segs));
    int n = 0;
    char names[64][64];
    char checked[16][256];
    int nchecked = 0;
    cJSON_ArrayForEach(e, segs) {
        const cJSON *name = cJSON_GetObjectItemCaseSensitive(e, "name");
        const cJSON *file = cJSON_GetObjectItemCaseSensitive(e, "file");
        const cJSON *start = cJSON_GetObjectItemCaseSensitive(e, "start");
        const cJSON *end = cJSON_GetObjectItemCaseSensitive(e, "end");
        const cJSON *tags = cJSON_GetObjectItemCaseSensitive(e, "tags");
        if (!cJSON_IsString(name) || !cJSON_IsString(file) || !cJSON_IsNumber(start) ||
            !cJSON_IsNumber(end) || !cJSON_IsArray(tags) || n >= 64) {
            CHECK_MSG(0, "%s: segment %d lacks a field", path, n);
            continue;
        }
        CHECK_MSG(good_name(name->valuestring), "bad segment name '%s'", name->valuestring);
        for (int k = 0; k < n; k++)
            CHECK_MSG(strcmp(names[k], name->valuestring) != 0, "duplicate name '%s'",
                      name->valuestring);
        snprintf(names[n++], sizeof names[0], "%s", name->valuestring);
        if (has_tag(tags, "kamae")) {
            CHECK(!has_tag(tags, "strike"));
        } else {
            CHECK_MSG(has_tag(tags, "strike") &&
                          (has_tag(tags, "okuri-ashi") || has_tag(tags, "ayumi-ashi")),
                      "'%s': tags need kamae, or strike and a footwork", name->valuestring);
            CHECK_MSG(cJSON_GetArraySize(tags) >= 3, "'%s': a strike names its target",
                      name->valuestring);
        }
        char bvh[4096];
        snprintf(bvh, sizeof bvh, "%s/%s", dir, file->valuestring);
        pnb_motion m;
        pnb_err err = {0};
        if (pnb_bvh_read(bvh, &m, NULL, &err) != 0) {
            CHECK_MSG(0, "%s", err.msg);
            continue;
        }
        int s0 = (int)start->valuedouble, s1 = (int)end->valuedouble;
        CHECK_MSG(s0 >= 0 && s0 + 1 < s1 && s1 <= m.nframes, "'%s': [%d, %d) outside %d frames",
                  name->valuestring, s0, s1, m.nframes);
        if (library) {
            CHECK_INT(s0, 0);
            CHECK_INT(s1, m.nframes);
            double secs = m.nframes / m.rate;
            CHECK_MSG(cJSON_GetArraySize(tags) < 3 || (secs >= 1.5 && secs <= 3.0),
                      "'%s' lasts %.2f s", name->valuestring, secs);
        }
        int seen = 0;
        for (int k = 0; k < nchecked; k++) seen |= strcmp(checked[k], bvh + strlen(dir)) == 0;
        if (!seen && nchecked < 16) {
            snprintf(checked[nchecked++], sizeof checked[0], "%s", bvh + strlen(dir));
            check_motion(file->valuestring, &m);
        }
        pnb_motion_free(&m);
    }
    cJSON_Delete(root);
    return n;
}

/* ---- the tests ---------------------------------------------------------- */

static void test_cli(void)
{
    char dir[2300];
    snprintf(dir, sizeof dir, "%s/a/kata", tmp_root);
    char *help[] = {"--help"};
    CHECK_INT(run_synth(1, help), 0);
    char *none[] = {"--seed", "3"};
    CHECK_INT(run_synth(2, none), 2);                 /* no -o */
    char *bad[] = {"-o", dir, "--rate", "0"};
    CHECK_INT(run_synth(4, bad), 2);
    char *lone[] = {"-o", dir, "--seconds", "5"};
    CHECK_INT(run_synth(4, lone), 2);                 /* --seconds without --performance */
    /* Existing files are refused without --force, and left as they were. */
    char index[2400], before[2400];
    snprintf(index, sizeof index, "%s/index.json", dir);
    size_t n0, n1;
    char *a = tu_slurp(index, &n0);
    char *again[] = {"-o", dir, "--seed", "9"};
    CHECK_INT(run_synth(4, again), 1);
    char *b = tu_slurp(index, &n1);
    CHECK(a && b && n0 == n1 && memcmp(a, b, n0) == 0);
    free(a);
    free(b);
    snprintf(before, sizeof before, "%s/men-uchi.bvh", dir);
    CHECK_MSG(access(before, F_OK) == 0, "%s missing", before);
}

static void test_determinism(void)
{
    CHECK_INT(generate("a", "1", 1), 0);
    CHECK_INT(generate("b", "1", 1), 0);
    CHECK_INT(generate("c", "2", 0), 0);
    char pa[2400], pb[2400], pc[2400];
    for (int i = 0; i <= pnb_synth_count(); i++) {
        char file[128];
        if (i < pnb_synth_count())
            snprintf(file, sizeof file, "kata/%s.bvh", pnb_synth_info_at(i)->name);
        else snprintf(file, sizeof file, "kata/index.json");
        path_of(pa, sizeof pa, "a", file);
        path_of(pb, sizeof pb, "b", file);
        path_of(pc, sizeof pc, "c", file);
        CHECK_MSG(same_file(pa, pb), "%s differs between two runs with one seed", file);
        CHECK_MSG(!same_file(pa, pc), "%s is the same for seeds 1 and 2", file);
    }
    const char *perf[] = {"performance.bvh", "performance.json"};
    for (int k = 0; k < 2; k++) {
        path_of(pa, sizeof pa, "a", perf[k]);
        path_of(pb, sizeof pb, "b", perf[k]);
        CHECK_MSG(same_file(pa, pb), "%s differs between two runs with one seed", perf[k]);
    }
}

static void test_library(void)
{
    char dir[2300];
    path_of(dir, sizeof dir, "a", "kata");
    CHECK_INT(check_index(dir, "index.json", 1), pnb_synth_count());
    CHECK_INT(pnb_synth_count(), 9);
    /* The generator's own account: no hand ever had to leave the pole. */
    for (int i = 0; i < pnb_synth_count(); i++) {
        pnb_motion m;
        pnb_synth_stats st;
        pnb_err err = {0};
        CHECK_INT(pnb_synth_clip(i, 1, 120, &m, &st, &err), 0);
        CHECK_MSG(st.clamped == 0, "%s: %d frames out of reach", pnb_synth_info_at(i)->name,
                  st.clamped);
        pnb_motion_free(&m);
    }
    CHECK_INT(pnb_synth_find("men-uchi") >= 0, 1);
    CHECK_INT(pnb_synth_find("nope"), -1);
    /* Another rate: the same clip at 60 fps, about half the frames. */
    pnb_motion m60, m120;
    pnb_err err = {0};
    int men = pnb_synth_find("men-uchi");
    CHECK_INT(pnb_synth_clip(men, 1, 60, &m60, NULL, &err), 0);
    CHECK_INT(pnb_synth_clip(men, 1, 120, &m120, NULL, &err), 0);
    CHECK_NEAR(m60.rate, 60, 0);
    CHECK_NEAR(m60.nframes, (m120.nframes - 1) / 2 + 1, 1);
    pnb_motion_free(&m60);
    pnb_motion_free(&m120);
}

static void test_performance(void)
{
    char dir[2300];
    snprintf(dir, sizeof dir, "%s/a", tmp_root);
    int n = check_index(dir, "performance.json", 0);
    CHECK_MSG(n >= pnb_synth_count(), "the performance has %d segments", n);
    char path[2400];
    snprintf(path, sizeof path, "%s/performance.bvh", dir);
    pnb_motion m;
    pnb_err err = {0};
    if (pnb_bvh_read(path, &m, NULL, &err) != 0) {
        CHECK_MSG(0, "%s", err.msg);
        return;
    }
    double secs = m.nframes / m.rate;
    CHECK_MSG(secs >= PNB_SYNTH_PERFORMANCE_S && secs < PNB_SYNTH_PERFORMANCE_S + 3,
              "the performance lasts %.2f s", secs);
    pnb_motion_free(&m);
}

/* recordings/ must be what the default seed makes now. */
static void test_committed(void)
{
    const char *src = getenv("PNB_SOURCE_DIR");
    if (!src || !*src) src = ".";
    char mine[2400], theirs[2400];
    for (int i = 0; i <= pnb_synth_count() + 1; i++) {
        char file[128];
        if (i < pnb_synth_count())
            snprintf(file, sizeof file, "kata/%s.bvh", pnb_synth_info_at(i)->name);
        else if (i == pnb_synth_count()) snprintf(file, sizeof file, "kata/index.json");
        else snprintf(file, sizeof file, "performance.bvh");
        path_of(mine, sizeof mine, "a", file);
        snprintf(theirs, sizeof theirs, "%s/recordings/%s", src, file);
        CHECK_MSG(same_file(mine, theirs),
                  "recordings/%s is not what 'pnbridge synth' makes now; regenerate it (see "
                  "recordings/README.md)", file);
    }
    snprintf(mine, sizeof mine, "%s/a/performance.json", tmp_root);
    snprintf(theirs, sizeof theirs, "%s/recordings/performance.json", src);
    CHECK_MSG(same_file(mine, theirs), "recordings/performance.json is stale");
}

int main(void)
{
    const char *t = getenv("PNB_TEST_TMP");
    snprintf(tmp_root, sizeof tmp_root, "%s/synth", t && *t ? t : "/tmp");
    test_determinism();
    test_cli();
    test_library();
    test_performance();
    test_committed();
    return check_summary("test_synth");
}
