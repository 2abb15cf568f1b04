/* The kata library on disk (src/splice/libedit.h, src/splice/suggest.h and
 * the reload side of src/splice/library.h): cutting, adding, replacing
 * and removing segments, the index kept whole across a killed writer,
 * the segment checks, copying unchanged clips on a reload, and segment
 * suggestions on the synthetic performance whose timeline is known. */
#include <cjson/cJSON.h>
#include <limits.h>
#include <math.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/resource.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <time.h>
#include <unistd.h>

#include "src/bvh/bvh.h"
#include "src/splice/libedit.h"
#include "src/splice/library.h"
#include "src/splice/suggest.h"
#include "tests/support/check.h"
#include "tests/support/play_client.h"
#include "tests/support/splice_fixture.h"
#include "tests/support/util.h"

static char g_dir[1024];

static const char *in_dir(const char *leaf)
{
    static char p[1200];
    snprintf(p, sizeof p, "%s/%s", g_dir, leaf);
    return p;
}

static int exists(const char *path)
{
    struct stat st;
    return stat(path, &st) == 0;
}

static void test_cut(const pnb_motion *take)
{
    pnb_motion c;
    pnb_err err = {0};
    CHECK_INT(pnb_motion_cut(take, 10, 130, &c, &err), 0);
    CHECK_INT(c.nframes, 120);
    CHECK_NEAR(c.rate, take->rate, 0);
    CHECK_INT(c.skel.nchannels, take->skel.nchannels);
    CHECK(memcmp(c.values, take->values + (size_t)10 * (size_t)take->skel.nchannels,
                 (size_t)120 * (size_t)take->skel.nchannels * sizeof(float)) == 0);
    pnb_motion_free(&c);
    const int bad[][2] = {{-1, 10}, {10, 11}, {20, 10}, {0, take->nframes + 1}};
    for (size_t i = 0; i < PNB_ARRAY_LEN(bad); i++) {
        CHECK_INT(pnb_motion_cut(take, bad[i][0], bad[i][1], &c, &err), -1);
        CHECK_MSG(strstr(err.msg, "not a range") != NULL, "%s", err.msg);
        CHECK(c.values == NULL);
    }
}

static void test_add_remove(const pnb_motion *take)
{
    pnb_err err = {0};
    char file[128];
    const char *tags[] = {"strike", "men"};
    pnb_libadd a = {.name = "men-a", .start = 231, .end = 508, .description = "a cut",
                    .tags = tags, .ntags = 2};
    CHECK_INT(pnb_libedit_add(g_dir, take, &a, file, sizeof file, &err), 0);
    CHECK_STR(file, "men-a.bvh");
    /* The clip is the take's frames, bit for bit, at its rate. */
    pnb_motion clip;
    CHECK_INT(pnb_bvh_read(in_dir("men-a.bvh"), &clip, NULL, &err), 0);
    CHECK_INT(clip.nframes, 277);
    CHECK_NEAR(clip.rate, 120, 0);
    CHECK(memcmp(clip.values, take->values + (size_t)231 * 180, (size_t)277 * 180 * 4) == 0);
    pnb_motion_free(&clip);

    a.name = "kote-a";
    a.start = 702;
    a.end = 943;
    a.ntags = 0;
    a.description = NULL;
    CHECK_INT(pnb_libedit_add(g_dir, take, &a, file, sizeof file, &err), 0);
    pnb_library lib;
    CHECK_INT(pnb_library_load(&lib, g_dir, sf_resolve, NULL, &err), 0);
    CHECK_INT(lib.nsegments, 2);
    CHECK_INT(lib.nproblems, 0);
    CHECK_INT(lib.segments[0].ntags, 2);
    CHECK_STR(lib.segments[1].name, "kote-a");
    CHECK_INT(lib.segments[1].end, 241);
    pnb_library_free(&lib);

    /* A name in use needs force; force writes a new file and deletes the old. */
    a.start = 0;
    a.end = 100;
    CHECK_INT(pnb_libedit_add(g_dir, take, &a, file, sizeof file, &err), -1);
    CHECK_MSG(strstr(err.msg, "--force") != NULL, "%s", err.msg);
    a.force = 1;
    CHECK_INT(pnb_libedit_add(g_dir, take, &a, file, sizeof file, &err), 0);
    CHECK_STR(file, "kote-a-2.bvh");
    CHECK(!exists(in_dir("kote-a.bvh")));
    pnb_libentry *v = NULL;
    int n = 0;
    CHECK_INT(pnb_libedit_entries(g_dir, &v, &n, &err), 0);
    CHECK_INT(n, 2);
    if (n == 2) {
        CHECK_STR(v[0].name, "men-a");
        CHECK_STR(v[0].description, "a cut");
        CHECK_STR(v[0].tags[1], "men");
        CHECK_STR(v[1].file, "kote-a-2.bvh");
        CHECK_INT(v[1].end, 100);
    }
    free(v);

    /* Bad arguments change nothing. */
    const char *long_tag[] = {"abcdefghijabcdefghijabcdefghijab"};
    pnb_libadd bad[] = {
        {.name = "Men", .start = 0, .end = 10},
        {.name = "", .start = 0, .end = 10},
        {.name = "x", .start = 0, .end = 1},
        {.name = "x", .start = 0, .end = 10, .tags = long_tag, .ntags = 1},
        {.name = "x", .start = 0, .end = 10, .ntags = 9, .tags = long_tag},
    };
    for (size_t i = 0; i < PNB_ARRAY_LEN(bad); i++)
        CHECK_INT(pnb_libedit_add(g_dir, take, &bad[i], file, sizeof file, &err), -1);
    CHECK(!exists(in_dir("x.bvh")));

    /* Keys the index has that this code does not know stay. */
    size_t len = 0;
    char *text = tu_slurp(in_dir("index.json"), &len);
    cJSON *root = text ? cJSON_Parse(text) : NULL;
    free(text);
    CHECK(root != NULL);
    cJSON_AddStringToObject(root, "description", "the studio's kata");
    char *out = cJSON_Print(root);
    cJSON_Delete(root);
    FILE *f = fopen(in_dir("index.json"), "w");
    fputs(out, f);
    fclose(f);
    free(out);

    int deleted = 0;
    CHECK_INT(pnb_libedit_remove(g_dir, "men-a", 1, &deleted, &err), 0);
    CHECK_INT(deleted, 0);
    CHECK(exists(in_dir("men-a.bvh")));
    CHECK_INT(pnb_libedit_remove(g_dir, "men-a", 0, &deleted, &err), -1);
    CHECK_MSG(strstr(err.msg, "no segment \"men-a\"") != NULL, "%s", err.msg);
    CHECK_INT(pnb_libedit_remove(g_dir, "kote-a", 0, &deleted, &err), 0);
    CHECK_INT(deleted, 1);
    CHECK(!exists(in_dir("kote-a-2.bvh")));
    text = tu_slurp(in_dir("index.json"), &len);
    CHECK(text && strstr(text, "the studio's kata") && strstr(text, "\"segments\":\t[]"));
    free(text);
    CHECK_INT(pnb_libedit_remove("/nonexistent/lib", "a", 0, &deleted, &err), -1);
}

/* A writer killed at random moments never leaves an index that does not
 * load cleanly: every kill leaves the old index or the new one. */
static void test_killed_writer(const pnb_motion *take)
{
    char dir[1100];
    snprintf(dir, sizeof dir, "%s/killed", g_dir);
    mkdir(dir, 0755);
    pnb_err err = {0};
    pnb_libadd a = {.name = "seed", .start = 0, .end = 240};
    CHECK_INT(pnb_libedit_add(dir, take, &a, NULL, 0, &err), 0);
    int loads = 0, bad = 0;
    srand(7);
    for (int round = 0; round < 12; round++) {
        pid_t pid = fork();
        if (pid == 0) {
            /* Adds and removes for ever, a few segments in turn. */
            for (unsigned k = 0;; k++) {
                char name[16];
                snprintf(name, sizeof name, "seg-%u", k % 5);
                pnb_libadd b = {.name = name, .start = (int)(k % 50), .end = 400, .force = 1};
                pnb_err e = {0};
                pnb_libedit_add(dir, take, &b, NULL, 0, &e);
                if (k % 3 == 2) pnb_libedit_remove(dir, name, 0, NULL, &e);
            }
        }
        pc_sleep_ms(20 + rand() % 60);
        kill(pid, SIGKILL);
        waitpid(pid, NULL, 0);
        pnb_library lib;
        int rc = pnb_library_load(&lib, dir, sf_resolve, NULL, &err);
        loads++;
        if (rc != 0 || lib.nproblems != 0 || pnb_library_find(&lib, "seed") < 0) {
            bad++;
            fprintf(stderr, "after kill %d: %s %s\n", round, rc ? err.msg : "",
                    lib.nproblems ? lib.problems[0] : "");
        }
        pnb_library_free(&lib);
    }
    printf("killed writer: %d kills, %d indexes that did not load cleanly\n", loads, bad);
    CHECK_INT(bad, 0);
}

/* A write that fails half way (here at the file size limit, as on a full
 * disk) leaves the old index, and neither the new clip nor a temporary file. */
static void test_failed_write(const pnb_motion *take)
{
    char dir[1100], path[1300];
    snprintf(dir, sizeof dir, "%s/efbig", g_dir);
    pnb_err err = {0};
    pnb_libadd a = {.name = "seed", .start = 0, .end = 2};
    CHECK_INT(pnb_libedit_add(dir, take, &a, NULL, 0, &err), 0);
    /* An index of some 100 kB: its write passes the limit, the clip's does not. */
    snprintf(path, sizeof path, "%s/index.json", dir);
    FILE *f = fopen(path, "w");
    fputs("{\"version\":1,\"segments\":[", f);
    for (int i = 0; i < 200; i++)
        fprintf(f, "%s{\"name\":\"s%d\",\"file\":\"seed.bvh\",\"description\":\"%0400d\"}",
                i ? "," : "", i, 0);
    fputs("]}", f);
    fclose(f);
    long before = tu_file_size(path);
    pid_t pid = fork();
    if (pid == 0) {
        struct rlimit rl = {50000, 50000};
        signal(SIGXFSZ, SIG_IGN);
        setrlimit(RLIMIT_FSIZE, &rl);
        pnb_libadd b = {.name = "new", .start = 0, .end = 2};
        pnb_err e = {0};
        int rc = pnb_libedit_add(dir, take, &b, NULL, 0, &e);
        if (rc == 0) _exit(3);
        _exit(strstr(e.msg, "index.json") ? 0 : 4);
    }
    int st = 0;
    waitpid(pid, &st, 0);
    CHECK_MSG(WIFEXITED(st) && WEXITSTATUS(st) == 0, "the add under the size limit: %d",
              WIFEXITED(st) ? WEXITSTATUS(st) : -1);
    CHECK_INT(tu_file_size(path), before);
    pnb_library lib;
    CHECK_INT(pnb_library_load(&lib, dir, sf_resolve, NULL, &err), 0);
    CHECK_INT(lib.nsegments, 200);
    CHECK_INT(lib.nproblems, 0);
    pnb_library_free(&lib);
    snprintf(path, sizeof path, "%s/new.bvh", dir);
    CHECK(!exists(path));
    char cmd[1300];
    snprintf(cmd, sizeof cmd, "ls '%s' | grep -q tmp", dir);
    CHECK(system(cmd) != 0);
}

/* A reload shares the clips whose files did not change and reads the
 * others again. */
static void test_reload_copy(const pnb_motion *take)
{
    char dir[1100];
    snprintf(dir, sizeof dir, "%s/reuse", g_dir);
    pnb_err err = {0};
    pnb_libadd a = {.name = "one", .start = 0, .end = 200};
    CHECK_INT(pnb_libedit_add(dir, take, &a, NULL, 0, &err), 0);
    a.name = "two";
    a.start = 300;
    a.end = 400;
    CHECK_INT(pnb_libedit_add(dir, take, &a, NULL, 0, &err), 0);
    pnb_library l1, l2;
    CHECK_INT(pnb_library_load(&l1, dir, sf_resolve, NULL, &err), 0);
    CHECK_INT(pnb_library_unread_bytes(dir, &l1), 0);
    CHECK(pnb_library_unread_bytes(dir, NULL) > 0);
    /* Rewritten with other frames: read again, not shared. */
    a.start = 500;
    a.end = 650;
    a.force = 1;
    char file[128];
    CHECK_INT(pnb_libedit_add(dir, take, &a, file, sizeof file, &err), 0);
    char path[1300];
    snprintf(path, sizeof path, "%s/%s", dir, file);
    CHECK_INT(pnb_library_unread_bytes(dir, &l1), tu_file_size(path));
    CHECK_INT(pnb_library_load_from(&l2, dir, sf_resolve, NULL, &l1, &err), 0);
    CHECK_INT(l2.nsegments, 2);
    int s1 = pnb_library_find(&l2, "one"), s2 = pnb_library_find(&l2, "two");
    const pnb_library_clip *c1 = pnb_library_segment_clip(&l2, s1);
    const pnb_library_clip *o1 = pnb_library_segment_clip(&l1, pnb_library_find(&l1, "one"));
    const pnb_library_clip *c2 = pnb_library_segment_clip(&l2, s2);
    CHECK(c1 && o1 && c2);
    if (c1 && o1 && c2) {
        CHECK_INT(c2->motion.nframes, 150);
        CHECK(memcmp(c2->motion.values, take->values + (size_t)500 * 180, 150 * 180 * 4) == 0);
        CHECK_INT(c1->motion.nframes, 200);
        CHECK(c1->pos == o1->pos && c1->motion.values == o1->motion.values);
        CHECK_INT(atomic_load(c1->refs), 2);
        CHECK(c2->pos != pnb_library_segment_clip(&l1, pnb_library_find(&l1, "two"))->pos);
    }
    /* Shared, not borrowed: the old library can go first. */
    pnb_library_free(&l1);
    CHECK(c1 && atomic_load(c1->refs) == 1);
    CHECK(c1 && pnb_skeleton_find(&c1->motion.skel, "Hips") == 0 &&
          memcmp(c1->motion.values, take->values, 200 * 180 * 4) == 0);
    pnb_library_free(&l2);
}

static void print_line(void *user, const char *line)
{
    int *n = user;
    (*n)++;
    printf("check: %s\n", line);
}

static void test_check(const pnb_motion *take)
{
    char dir[1100];
    snprintf(dir, sizeof dir, "%s/check", g_dir);
    pnb_err err = {0};
    pnb_libadd a = {.name = "fine", .start = 0, .end = 300};
    CHECK_INT(pnb_libedit_add(dir, take, &a, NULL, 0, &err), 0);
    a.name = "short";
    a.end = 30; /* 0.24 s: under the detector's opening and the connector's context */
    CHECK_INT(pnb_libedit_add(dir, take, &a, NULL, 0, &err), 0);
    /* A clip at 2000 fps: its Frame Time rewritten. */
    pnb_motion fast;
    CHECK_INT(pnb_motion_cut(take, 0, 300, &fast, &err), 0);
    fast.frame_time = 0.0005;
    fast.rate = 2000;
    char path[1300];
    snprintf(path, sizeof path, "%s/fast.bvh", dir);
    CHECK_INT(pnb_bvh_write_file(path, &fast, &err), 0);
    pnb_motion_free(&fast);
    FILE *f = fopen(path, "r");
    CHECK(f != NULL);
    if (f) fclose(f);
    /* Its entry by hand, next to the others. */
    size_t len = 0;
    snprintf(path, sizeof path, "%s/index.json", dir);
    char *text = tu_slurp(path, &len);
    cJSON *root = text ? cJSON_Parse(text) : NULL;
    free(text);
    cJSON *e = cJSON_CreateObject();
    cJSON_AddStringToObject(e, "name", "fast");
    cJSON_AddStringToObject(e, "file", "fast.bvh");
    cJSON_AddItemToArray(cJSON_GetObjectItem(root, "segments"), e);
    char *out = cJSON_Print(root);
    f = fopen(path, "w");
    fputs(out, f);
    fclose(f);
    free(out);
    cJSON_Delete(root);

    pnb_library lib;
    CHECK_INT(pnb_library_load(&lib, dir, sf_resolve, NULL, &err), 0);
    CHECK_INT(lib.nsegments, 3);
    pnb_libcheck_limits lim;
    pnb_libcheck_limits_default(&lim);
    lim.connector_s = 0.3;
    int lines = 0;
    int n = pnb_libedit_check(&lib, &lim, print_line, &lines);
    CHECK_INT(n, 3); /* short: the connector and the detector; fast: the rate */
    CHECK_INT(lines, n);
    pnb_library_free(&lib);
}

/* The synthetic performance's strikes (recordings/performance.json) are
 * each found as a movement between two held stances. */
static void test_suggest(const pnb_library *perf)
{
    const pnb_library_clip *c = &perf->clips[0];
    pnb_suggest_result r;
    pnb_err err = {0};
    CHECK_INT(pnb_suggest(c->pos, c->motion.nframes, c->motion.rate, NULL, &r, &err), 0);
    char path[1200];
    snprintf(path, sizeof path, "%s/recordings/performance.json", getenv("PNB_SOURCE_DIR"));
    size_t len = 0;
    char *text = tu_slurp(path, &len);
    cJSON *root = text ? cJSON_Parse(text) : NULL;
    free(text);
    CHECK(root != NULL);
    int strikes = 0, found = 0;
    double worst = 0;
    cJSON *segs = cJSON_GetObjectItem(root, "segments");
    for (cJSON *s = segs ? segs->child : NULL; s; s = s->next) {
        if (!strstr(cJSON_GetObjectItem(s, "name")->valuestring, "uchi") &&
            !strstr(cJSON_GetObjectItem(s, "name")->valuestring, "tsuki"))
            continue;
        strikes++;
        int a = cJSON_GetObjectItem(s, "start")->valueint, b = cJSON_GetObjectItem(s, "end")->valueint;
        double best = 1e9;
        for (int i = 0; i < r.nrows; i++) {
            if (r.rows[i].kind != PNB_SUGGEST_MOVEMENT) continue;
            double d = fmax(fabs((double)(r.rows[i].start - a)), fabs((double)(r.rows[i].end - b))) /
                       c->motion.rate;
            if (d < best) best = d;
        }
        if (best <= 0.1) found++;
        if (best > worst) worst = best;
    }
    cJSON_Delete(root);
    printf("suggest: %d rows, %d of %d strikes found within 0.1 s (worst %.3f s), threshold "
           "%.1f cm/s\n", r.nrows, found, strikes, worst, r.thr_cm_s);
    CHECK_INT(strikes, 5);
    CHECK_INT(found, strikes);
    /* Rows are in time order, inside the take, and start and end still. */
    for (int i = 0; i < r.nrows; i++) {
        CHECK(r.rows[i].start >= 0 && r.rows[i].end <= c->motion.nframes &&
              r.rows[i].end - r.rows[i].start >= 2);
        if (i) CHECK(r.rows[i].start >= r.rows[i - 1].start);
    }
    pnb_suggest_free(&r);

    /* A take held still is one stance; a short take and bad options are refused. */
    int T = 240;
    float *still = tu_falloc((size_t)T * 63);
    for (int t = 0; t < T; t++) memcpy(still + (size_t)t * 63, c->pos, 63 * sizeof(float));
    CHECK_INT(pnb_suggest(still, T, 120, NULL, &r, &err), 0);
    CHECK_INT(r.nrows, 1);
    CHECK_INT(r.nrows ? (int)r.rows[0].kind : -1, PNB_SUGGEST_STANCE);
    pnb_suggest_free(&r);
    CHECK_INT(pnb_suggest(still, 100, 120, NULL, &r, &err), -1);
    CHECK_MSG(strstr(err.msg, "under a second") != NULL, "%s", err.msg);
    pnb_suggest_opts o;
    pnb_suggest_opts_default(&o);
    o.min_hold_s = 0;
    CHECK_INT(pnb_suggest(still, T, 120, &o, &r, &err), -1);
    memset(still, 0, (size_t)T * 63 * sizeof(float));
    CHECK_INT(pnb_suggest(still, T, 120, NULL, &r, &err), -1);
    CHECK_MSG(strstr(err.msg, "no length") != NULL, "%s", err.msg);
    free(still);
}

/* Numbers no int holds, in an index: listed clamped, refused by the loader
 * with a reason (a plain cast of 1e50 is undefined, which UBSan reports). */
static void test_huge_numbers(void)
{
    char dir[1100], path[1200];
    snprintf(dir, sizeof dir, "%s/huge", g_dir);
    CHECK_INT(mkdir(dir, 0755), 0);
    snprintf(path, sizeof path, "%s/a.bvh", dir);
    CHECK_INT(sf_write_take(path, 20, 120, 1, PNB_LAYOUT_NODISP), 0);
    snprintf(path, sizeof path, "%s/index.json", dir);
    FILE *f = fopen(path, "w");
    CHECK(f != NULL);
    if (!f) return;
    fputs("{\"version\": 1, \"segments\": [{\"name\": \"men\", \"file\": \"a.bvh\", "
          "\"start\": -1e50, \"end\": 1e50}]}\n", f);
    CHECK_INT(fclose(f), 0);
    pnb_libentry *v = NULL;
    int n = 0;
    pnb_err err = {0};
    CHECK_INT(pnb_libedit_entries(dir, &v, &n, &err), 0);
    CHECK_INT(n, 1);
    if (n == 1) {
        CHECK_INT(v[0].start, INT_MIN);
        CHECK_INT(v[0].end, INT_MAX);
    }
    free(v);
    pnb_library lib;
    CHECK_INT(pnb_library_load(&lib, dir, sf_resolve, NULL, &err), 0);
    CHECK_INT(lib.nsegments, 0);
    CHECK_INT(lib.nproblems, 1);
    if (lib.nproblems == 1) CHECK_MSG(strstr(lib.problems[0], "men") != NULL, "%s", lib.problems[0]);
    pnb_library_free(&lib);
}

int main(void)
{
    const char *src = getenv("PNB_SOURCE_DIR");
    if (!src) {
        printf("SKIP: PNB_SOURCE_DIR is not set\n");
        return CHECK_SKIP;
    }
    snprintf(g_dir, sizeof g_dir, "%s/libedit", pc_tmpdir());
    char cmd[1200];
    snprintf(cmd, sizeof cmd, "rm -rf '%s'", g_dir);
    CHECK_INT(system(cmd), 0);
    char take_path[1200];
    snprintf(take_path, sizeof take_path, "%s/recordings/performance.bvh", src);
    pnb_library perf;
    memset(&perf, 0, sizeof perf);
    pnb_err err = {0};
    CHECK_MSG(pnb_library_add(&perf, take_path, "take", NULL, sf_resolve, NULL, &err) == 0,
              "%s", err.msg);
    if (perf.nclips != 1) return check_summary("test_libedit");
    const pnb_motion *take = &perf.clips[0].motion;
    test_cut(take);
    test_add_remove(take);
    test_killed_writer(take);
    test_failed_write(take);
    test_reload_copy(take);
    test_check(take);
    test_huge_numbers();
    test_suggest(&perf);
    pnb_library_free(&perf);
    return check_summary("test_libedit");
}
