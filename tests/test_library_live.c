/* The kata library on a running bridge: `pnbridge play` streams the
 * synthetic performance (binary, 120 fps), `pnbridge run` splices from a
 * library in the test's folder, and 100 clients read the bridge all along.
 * Checked:
 *  - clips added with `pnbridge library add` (an Axis Neuron take with map
 *    pn and a CMU clip with map cc-base from ../shared/data when it is
 *    there, and a cut of the performance) pass `library check`, are taken
 *    in by {"cmd":"reload"} and spliced live, their joins as smooth as the
 *    shipped clips' (the velocity jumps /status reports);
 *  - a reload that removes the segment playing lets the clip play to its
 *    end and says so; an armed segment that is removed is disarmed;
 *  - a broken library is refused with the reason and the old one stays;
 *  - SIGHUP reloads; a large new clip is read beside the loop (pending);
 *  - through all the reloads, no client is dropped and none misses a frame:
 *    every client's FrameIndex goes up by one, frame after frame. */
#include <cjson/cJSON.h>
#include <math.h>
#include <poll.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>

#include "src/axis/axis.h"
#include "tests/support/bridge_client.h"
#include "tests/support/check.h"
#include "tests/support/play_client.h"
#include "tests/support/splice_fixture.h"

#define NCLIENTS 100
#define RATE 120.0

/* One client of the bridge: only what continuity needs. */
typedef struct client {
    int fd;
    pnb_axis_decoder *dec;
    uint64_t frames, gaps, bad_avatar;
    uint32_t last;
    int have, eof;
    uint64_t last_ns;
    double max_wait_ms;       /* the longest time between two frames */
} client;

static client g_cl[NCLIENTS];
static client g_up; /* the rig's client straight on play: what upstream sent */
static char g_lib[1100];
static splice_rig g_rig;

static int on_frame(void *user, const pnb_axis_frame *f)
{
    client *c = user;
    uint64_t now = pc_now_ns();
    if (!f->has_frame_index) c->bad_avatar++;
    if (c->have && f->frame_index != c->last + 1) c->gaps++;
    if (c->have) {
        double w = (double)(now - c->last_ns) * 1e-6;
        if (w > c->max_wait_ms) c->max_wait_ms = w;
    }
    c->last = f->frame_index;
    c->have = 1;
    c->last_ns = now;
    c->frames++;
    return 0;
}

/* Reads every client, and the rig's two, for ms milliseconds. */
static void pump(int ms)
{
    static uint8_t buf[65536];
    struct pollfd pf[NCLIENTS + 2];
    uint64_t end = pc_now_ns() + (uint64_t)ms * 1000000ull;
    do {
        for (int i = 0; i < NCLIENTS; i++) pf[i] = (struct pollfd){g_cl[i].fd, POLLIN, 0};
        pf[NCLIENTS] = (struct pollfd){g_rig.fb, POLLIN, 0};
        pf[NCLIENTS + 1] = (struct pollfd){g_rig.fd, POLLIN, 0};
        if (poll(pf, NCLIENTS + 2, 5) <= 0) continue;
        for (int i = 0; i < NCLIENTS + 2; i++) {
            if (!(pf[i].revents & (POLLIN | POLLHUP | POLLERR))) continue;
            ssize_t r = read(pf[i].fd, buf, sizeof buf);
            if (i == NCLIENTS) continue; /* the rig's bridge client: drained */
            client *c = i < NCLIENTS ? &g_cl[i] : &g_up;
            if (r <= 0) {
                c->eof = 1;
                if (i < NCLIENTS) c->fd = -1;
                continue;
            }
            pnb_err err = {0};
            pnb_axis_decoder_push(c->dec, buf, (size_t)r, on_frame, c, &err);
        }
    } while (pc_now_ns() < end);
}

/* A control request while the clients keep being read; the reply parsed. */
static cJSON *ctl(const char *req)
{
    static char rep[1 << 18];
    pump(1);
    if (bc_control(g_rig.cport, req, rep, sizeof rep) != 0) return NULL;
    return cJSON_Parse(rep);
}

static int ok_of(const cJSON *r)
{
    return r && cJSON_IsTrue(cJSON_GetObjectItem(r, "ok"));
}

/* `pnbridge library ARGS... --library LIB`, the clients read meanwhile; its exit code. */
static int library_cmd(const char *const *args)
{
    const char *argv[24] = {pc_binary(), "library"};
    int n = 2;
    for (int i = 0; args[i] && n < 21; i++) argv[n++] = args[i];
    argv[n++] = "--library";
    argv[n++] = g_lib;
    argv[n] = NULL;
    pc_proc p;
    if (pc_spawn_argv(&p, "library_cmd", argv) != 0) return -1;
    for (int i = 0; i < 3000; i++) {
        pump(10);
        pid_t w = waitpid(p.pid, &p.status, WNOHANG);
        if (w == p.pid) {
            p.reaped = 1;
            if (!WIFEXITED(p.status) || WEXITSTATUS(p.status) != 0) {
                char e[4096];
                pc_read_stderr(&p, e, sizeof e);
                printf("library %s: %s", args[0], e);
            }
            return WIFEXITED(p.status) ? WEXITSTATUS(p.status) : -1;
        }
    }
    return pc_stop(&p, SIGKILL, 1000);
}

/* The transition log of /status: the latest cue into segment, or NULL. */
static const cJSON *transition_of(const cJSON *status, const char *segment)
{
    const cJSON *tr = cJSON_GetObjectItem(cJSON_GetObjectItem(status, "status"), "transitions");
    const cJSON *found = NULL;
    for (const cJSON *t = tr ? tr->child : NULL; t; t = t->next) {
        const cJSON *s = cJSON_GetObjectItem(t, "segment");
        if (cJSON_IsString(s) && strcmp(s->valuestring, segment) == 0) found = t;
    }
    return found;
}

/* Cues segment, waits for its transition and its clip to end (the avatar
 * back to live); the join's largest velocity jump over the live motion's
 * own largest frame-to-frame jump just before (both as /status reports
 * them), or -1. */
static double cue_and_measure(const char *segment)
{
    char req[256];
    snprintf(req, sizeof req, "{\"cmd\":\"cue\",\"segment\":\"%s\",\"avatar\":\"Avatar00\"}",
             segment);
    cJSON *r = NULL;
    /* A transition being computed answers "try again". */
    for (int k = 0; k < 50; k++) {
        cJSON_Delete(r);
        r = ctl(req);
        if (ok_of(r)) break;
        pump(100);
    }
    CHECK_MSG(ok_of(r), "cue %s refused", segment);
    cJSON_Delete(r);
    double jump = -1;
    for (int k = 0; k < 100; k++) {
        pump(100);
        cJSON *st = ctl("{\"cmd\":\"status\"}");
        const cJSON *t = transition_of(st, segment);
        const cJSON *av = cJSON_GetArrayItem(
            cJSON_GetObjectItem(cJSON_GetObjectItem(st, "status"), "avatars"), 0);
        const cJSON *src = cJSON_GetObjectItem(av, "source");
        int is_live = cJSON_IsString(src) && strcmp(src->valuestring, "live") == 0;
        if (t && is_live) {
            double in = cJSON_GetObjectItem(t, "jump_in_cm_s")->valuedouble;
            double out = cJSON_GetObjectItem(t, "jump_out_cm_s")->valuedouble;
            double live = cJSON_GetObjectItem(t, "live_jump_cm_s")->valuedouble;
            jump = fmax(in, out) / fmax(live, 1.0);
            printf("  %-16s jump in %6.1f, out %6.1f cm/s; live motion's own %6.1f cm/s\n",
                   segment, in, out, live);
            cJSON_Delete(st);
            break;
        }
        cJSON_Delete(st);
    }
    CHECK_MSG(jump >= 0, "%s: no transition in /status", segment);
    return jump;
}

/* The splice object of /status, with *reloads and *loading from it; the
 * caller frees the whole status (*st). */
static const cJSON *splice_status(cJSON **st, double *reloads, int *loading)
{
    *st = ctl("{\"cmd\":\"status\"}");
    const cJSON *sp = cJSON_GetObjectItem(cJSON_GetObjectItem(*st, "status"), "splice");
    const cJSON *rs = cJSON_GetObjectItem(sp, "reload");
    *reloads = cJSON_GetNumberValue(cJSON_GetObjectItem(rs, "count"));
    *loading = cJSON_IsTrue(cJSON_GetObjectItem(rs, "loading"));
    return sp;
}

/* 1 when the library in use has every one of names[0..n). */
static int has_segments(const char *const *names, int n)
{
    cJSON *st;
    double reloads;
    int loading, found = 0;
    const cJSON *segs = cJSON_GetObjectItem(splice_status(&st, &reloads, &loading), "segments");
    for (int i = 0; i < n; i++)
        for (const cJSON *s = segs ? segs->child : NULL; s; s = s->next)
            if (strcmp(s->valuestring, names[i]) == 0) found++;
    cJSON_Delete(st);
    return found == n;
}

/* A reload, waited for when it loads beside the loop; its time to the
 * swap (ms) into *ms.  1 when it was taken in. */
static int reload_wait(double *ms)
{
    cJSON *st;
    double before, after;
    int loading;
    splice_status(&st, &before, &loading);
    cJSON_Delete(st);
    cJSON *r = ctl("{\"cmd\":\"reload\"}");
    const cJSON *rl = cJSON_GetObjectItem(r, "reload");
    int ok = ok_of(r), pending = cJSON_IsTrue(cJSON_GetObjectItem(rl, "pending"));
    *ms = cJSON_GetNumberValue(cJSON_GetObjectItem(rl, "load_ms"));
    cJSON_Delete(r);
    for (int k = 0; ok && pending && k < 100; k++) {
        pump(50);
        const cJSON *sp = splice_status(&st, &after, &loading);
        *ms = cJSON_GetNumberValue(cJSON_GetObjectItem(cJSON_GetObjectItem(sp, "reload"),
                                                       "last_ms"));
        cJSON_Delete(st);
        if (!loading) return after > before;
    }
    return ok && !pending;
}

static int copy_file(const char *from, const char *to)
{
    size_t len = 0;
    FILE *in = fopen(from, "rb");
    FILE *out = fopen(to, "wb");
    char buf[65536];
    int rc = in && out ? 0 : -1;
    while (rc == 0 && (len = fread(buf, 1, sizeof buf, in)) > 0)
        if (fwrite(buf, 1, len, out) != len) rc = -1;
    if (in) fclose(in);
    if (out && fclose(out) != 0) rc = -1;
    return rc;
}

int main(void)
{
    char model[1024];
    if (sf_model_path(model, sizeof model) != 0) return CHECK_SKIP;
    const char *src = getenv("PNB_SOURCE_DIR");
    const char *data = getenv("PNB_SHARED_DATA");
    char perf[1200], gold[1200], cmu[1200], path[1300], from[1300];
    snprintf(perf, sizeof perf, "%s/recordings/performance.bvh", src);
    snprintf(gold, sizeof gold, "%s/axis-neuron/goldnotch-take-120fps-nodisp.bvh",
             data ? data : "");
    snprintf(cmu, sizeof cmu, "%s/cmu/cmu-005_02.bvh", data ? data : "");
    int shared = data && access(gold, R_OK) == 0 && access(cmu, R_OK) == 0;
    if (!shared) printf("note: no goldnotch take or CMU clip under ../shared/data: left out\n");

    /* The library: the shipped clips, copied. */
    snprintf(g_lib, sizeof g_lib, "%s/library_live", pc_tmpdir());
    char cmd[2400];
    snprintf(cmd, sizeof cmd, "rm -rf '%s' && mkdir -p '%s'", g_lib, g_lib);
    CHECK_INT(system(cmd), 0);
    static const char *const shipped[] = {"index.json", "men-uchi.bvh", "kote-uchi.bvh",
                                          "tsuki.bvh", "do-uchi.bvh", "sune-uchi.bvh",
                                          "chudan-no-kamae.bvh", "hasso-no-kamae.bvh",
                                          "waki-no-kamae.bvh", "jodan-no-kamae.bvh"};
    for (size_t i = 0; i < PNB_ARRAY_LEN(shipped); i++) {
        snprintf(from, sizeof from, "%s/recordings/kata/%s", src, shipped[i]);
        snprintf(path, sizeof path, "%s/%s", g_lib, shipped[i]);
        CHECK_INT(copy_file(from, path), 0);
    }

    pc_proc play;
    const char *pargs[] = {"play", "--port", "0", "--format", "binary", "--loop",
                           "--avatar", "Avatar00", perf, NULL};
    if (pc_spawn(&play, "library_play", pargs, 1) != 0) return check_summary("library_live");
    const char *extra[] = {"--log-level", "info", NULL};
    if (splice_rig_start(&g_rig, play.port, model, g_lib, extra) != 0) {
        CHECK_MSG(0, "the bridge did not start");
        pc_stop(&play, SIGTERM, 3000);
        return check_summary("library_live");
    }
    pnb_err err = {0};
    for (int i = 0; i < NCLIENTS; i++) {
        g_cl[i].fd = pc_connect(g_rig.bport, 0);
        g_cl[i].dec = pnb_axis_decoder_create(NULL, &err);
        CHECK(g_cl[i].fd >= 0 && g_cl[i].dec);
    }
    g_up.dec = pnb_axis_decoder_create(NULL, &err);
    pump(2000); /* the splicer's rate settles */
    /* Counted from here, in the same read loop: upstream's frames and each client's. */
    g_up.frames = 0;
    for (int i = 0; i < NCLIENTS; i++) g_cl[i].frames = 0;
    uint64_t t0 = pc_now_ns();

    /* The shipped clips, for the scale of a good join. */
    double shipped_worst = 0, j;
    printf("joins (largest model joint):\n");
    const char *ship_cues[] = {"men-uchi", "kote-uchi", "tsuki"};
    for (int i = 0; i < 3; i++)
        if ((j = cue_and_measure(ship_cues[i])) > shipped_worst) shipped_worst = j;

    /* New clips, added and checked with the command line, then reloaded. */
    const char *add_men[] = {"add", perf, "--name", "men-a", "--from-frame", "231",
                             "--to-frame", "508", NULL};
    CHECK_INT(library_cmd(add_men), 0);
    if (shared) {
        const char *add_gold[] = {"add", gold, "--name", "gold-a", "--from", "2", "--to", "5",
                                  "--map", "pn", NULL};
        const char *add_cmu[] = {"add", cmu, "--name", "cmu-a", "--from", "1", "--to", "4",
                                 "--map", "cc-base", NULL};
        CHECK_INT(library_cmd(add_gold), 0);
        CHECK_INT(library_cmd(add_cmu), 0);
    }
    const char *check_args[] = {"check", NULL};
    CHECK_INT(library_cmd(check_args), 0);
    double load_ms = 0;
    CHECK_MSG(reload_wait(&load_ms), "reload refused");
    const char *new_cues[] = {"men-a", "gold-a", "cmu-a"};
    CHECK_MSG(has_segments(new_cues, shared ? 3 : 1), "the new clips are not in the library");
    printf("reload with %d new clips: %.1f ms to the swap\n", shared ? 3 : 1, load_ms);
    double new_worst = 0;
    cJSON *r;
    const cJSON *rl;
    for (int i = 0; i < (shared ? 3 : 1); i++)
        if ((j = cue_and_measure(new_cues[i])) > new_worst) new_worst = j;
    /* The bound test_splice_live holds the shipped clips to: no join jumps
     * by more than half again the live motion's own largest jump. */
    printf("largest join jump over the live motion's own: shipped clips %.3f, new clips %.3f\n",
           shipped_worst, new_worst);
    CHECK_MSG(shipped_worst <= 1.5, "a shipped clip's join jumps %.2f times the live motion's",
              shipped_worst);
    CHECK_MSG(new_worst <= 1.5, "a new clip's join jumps %.2f times the live motion's", new_worst);

    /* The playing clip's segment removed: it plays on to its end. */
    r = ctl("{\"cmd\":\"arm\",\"segments\":[\"men-a\",\"tsuki\"]}");
    CHECK(ok_of(r));
    cJSON_Delete(r);
    r = ctl("{\"cmd\":\"cue\",\"segment\":\"men-a\",\"avatar\":\"Avatar00\"}");
    CHECK(ok_of(r));
    cJSON_Delete(r);
    pump(700); /* past the transition, into the clip */
    const char *rm_men[] = {"remove", "men-a", NULL};
    CHECK_INT(library_cmd(rm_men), 0);
    r = ctl("{\"cmd\":\"reload\"}");
    CHECK_MSG(ok_of(r), "reload after remove refused");
    rl = cJSON_GetObjectItem(r, "reload");
    const cJSON *po = cJSON_GetArrayItem(cJSON_GetObjectItem(rl, "playing_on"), 0);
    CHECK_MSG(po && strcmp(cJSON_GetObjectItem(po, "segment")->valuestring, "men-a") == 0 &&
              cJSON_IsFalse(cJSON_GetObjectItem(po, "in_new_library")),
              "the reply does not say men-a plays on");
    const cJSON *dis = cJSON_GetObjectItem(rl, "disarmed");
    CHECK_MSG(cJSON_GetArraySize(dis) == 1 &&
              strcmp(cJSON_GetArrayItem(dis, 0)->valuestring, "men-a") == 0, "men-a not disarmed");
    cJSON_Delete(r);
    int seen_clip = 0, back_live = 0;
    for (int k = 0; k < 60 && !back_live; k++) {
        pump(100);
        cJSON *st = ctl("{\"cmd\":\"status\"}");
        const cJSON *av = cJSON_GetArrayItem(
            cJSON_GetObjectItem(cJSON_GetObjectItem(st, "status"), "avatars"), 0);
        const cJSON *seg = cJSON_GetObjectItem(av, "segment");
        if (cJSON_IsString(seg) && strcmp(seg->valuestring, "men-a") == 0) seen_clip = 1;
        const cJSON *src2 = cJSON_GetObjectItem(av, "source");
        if (seen_clip && cJSON_IsString(src2) && strcmp(src2->valuestring, "live") == 0)
            back_live = 1;
        cJSON_Delete(st);
    }
    CHECK_MSG(seen_clip && back_live, "the removed segment's clip did not play to its end");
    r = ctl("{\"cmd\":\"cue\",\"segment\":\"men-a\"}");
    CHECK_MSG(!ok_of(r), "a removed segment can still be cued");
    cJSON_Delete(r);

    /* A reload while a cue's transition is being computed: the job was
     * set up in the old library, and its clip plays from it. */
    for (int k = 0; k < 50; k++) {
        r = ctl("{\"cmd\":\"cue\",\"segment\":\"tsuki\",\"avatar\":\"Avatar00\"}");
        int ok = ok_of(r);
        cJSON_Delete(r);
        if (ok) break;
        pump(100);
    }
    r = ctl("{\"cmd\":\"reload\"}");
    CHECK_MSG(ok_of(r), "a reload during a cue was refused");
    cJSON_Delete(r);
    int tsuki_played = 0;
    for (int k = 0; k < 40 && !tsuki_played; k++) {
        pump(100);
        cJSON *st = ctl("{\"cmd\":\"status\"}");
        const cJSON *av = cJSON_GetArrayItem(
            cJSON_GetObjectItem(cJSON_GetObjectItem(st, "status"), "avatars"), 0);
        const cJSON *seg = cJSON_GetObjectItem(av, "segment");
        tsuki_played = cJSON_IsString(seg) && strcmp(seg->valuestring, "tsuki") == 0;
        cJSON_Delete(st);
    }
    CHECK_MSG(tsuki_played, "the clip cued before the reload did not play");
    pump(3500); /* to its end */

    /* A broken library is refused and the old one stays. */
    snprintf(path, sizeof path, "%s/index.json", g_lib);
    snprintf(from, sizeof from, "%s/index.json.good", g_lib);
    CHECK_INT(copy_file(path, from), 0);
    FILE *f = fopen(path, "w");
    fputs("{\"version\":1,\"segments\":[{\"name\":\"x\",\"file\":\"nope.bvh\"}]}", f);
    fclose(f);
    r = ctl("{\"cmd\":\"reload\"}");
    const cJSON *e = cJSON_GetObjectItem(r, "error");
    CHECK_MSG(!ok_of(r) && cJSON_IsString(e) && strstr(e->valuestring, "nope.bvh") &&
              strstr(e->valuestring, "old one stays"), "a broken library was not refused");
    cJSON_Delete(r);
    r = ctl("{\"cmd\":\"cue\",\"segment\":\"kote-uchi\"}");
    CHECK_MSG(ok_of(r), "the old library is not in use after a refused reload");
    cJSON_Delete(r);
    CHECK_INT(rename(from, path), 0);

    /* Reloads in a row, SIGHUP, and a large clip read beside the loop. */
    int reloads_ok = 0;
    double worst_ms = 0;
    for (int k = 0; k < 10; k++) {
        pump(150);
        double ms = 0;
        r = ctl("{\"cmd\":\"reload\"}");
        if (ok_of(r)) reloads_ok++;
        ms = cJSON_GetNumberValue(cJSON_GetObjectItem(cJSON_GetObjectItem(r, "reload"),
                                                      "load_ms"));
        if (ms > worst_ms) worst_ms = ms;
        cJSON_Delete(r);
    }
    CHECK_INT(reloads_ok, 10);
    printf("10 reloads of an unchanged library: the longest %.2f ms on the loop\n", worst_ms);
    kill(g_rig.run.pid, SIGHUP);
    const char *add_big[] = {"add", perf, "--name", "whole", "--from-frame", "0", "--to-frame",
                             "3600", NULL};
    CHECK_INT(library_cmd(add_big), 0);
    pump(300);
    r = ctl("{\"cmd\":\"reload\"}");
    CHECK_MSG(ok_of(r) && cJSON_IsTrue(cJSON_GetObjectItem(cJSON_GetObjectItem(r, "reload"),
                                                           "pending")),
              "a large reload was not read beside the loop");
    cJSON_Delete(r);
    int whole = 0, loading = 1;
    double reloads = 0, big_ms = 0;
    const char *big[] = {"whole"};
    for (int k = 0; k < 50 && loading; k++) {
        pump(100);
        cJSON *st;
        const cJSON *sp = splice_status(&st, &reloads, &loading);
        big_ms = cJSON_GetNumberValue(cJSON_GetObjectItem(cJSON_GetObjectItem(sp, "reload"),
                                                          "last_ms"));
        cJSON_Delete(st);
    }
    whole = has_segments(big, 1);
    CHECK_MSG(whole, "the large clip never came into the library");
    /* 1 + 1 + 10 + SIGHUP + the large one. */
    CHECK_MSG(reloads >= 14, "%g reloads counted, 14 expected", reloads);
    printf("a reload reading 2.5 MB beside the loop: %.1f ms to the swap\n", big_ms);
    pump(1000);

    /* Every client, all along: one frame after another, none dropped. */
    double secs = (double)(pc_now_ns() - t0) * 1e-9;
    uint64_t least = UINT64_MAX, most = 0, gaps = 0, eofs = 0;
    double wait = 0;
    for (int i = 0; i < NCLIENTS; i++) {
        if (g_cl[i].frames < least) least = g_cl[i].frames;
        if (g_cl[i].frames > most) most = g_cl[i].frames;
        gaps += g_cl[i].gaps;
        eofs += (uint64_t)g_cl[i].eof;
        if (g_cl[i].max_wait_ms > wait) wait = g_cl[i].max_wait_ms;
    }
    printf("%d clients over %.1f s at %.0f fps: %llu to %llu frames each, upstream sent %llu; "
           "%llu FrameIndex gaps, %llu dropped; the longest wait between two frames %.1f ms\n",
           NCLIENTS, secs, RATE, (unsigned long long)least, (unsigned long long)most,
           (unsigned long long)g_up.frames, (unsigned long long)gaps, (unsigned long long)eofs,
           wait);
    CHECK_INT(eofs, 0);
    CHECK_INT(gaps, 0);
    /* One frame out per frame in; a frame or two may be on the way either side. */
    CHECK_MSG(least + 3 >= g_up.frames && most <= g_up.frames + 3,
              "clients got %llu to %llu frames while upstream sent %llu",
              (unsigned long long)least, (unsigned long long)most,
              (unsigned long long)g_up.frames);
    /* The whole log: at info level, 100 clients' lines come before it. */
    static char log[1 << 22];
    pc_read_stderr(&g_rig.run, log, sizeof log);
    CHECK_MSG(strstr(log, "SIGHUP: reloading the kata library") != NULL, "no SIGHUP line");
    for (int i = 0; i < NCLIENTS; i++) {
        if (g_cl[i].fd >= 0) close(g_cl[i].fd);
        pnb_axis_decoder_destroy(g_cl[i].dec);
    }
    pnb_axis_decoder_destroy(g_up.dec);
    CHECK_INT(splice_rig_stop(&g_rig), 0);
    splice_rig_free(&g_rig);
    CHECK_INT(pc_stop(&play, SIGTERM, 5000), 0);
    return check_summary("library_live");
}
