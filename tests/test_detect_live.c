/* The detector in the daemon: a take with an armed segment performed in it
 * (kata-b of the synthetic library, between stretches of other motion) is
 * streamed by `pnbridge play`; `pnbridge run` with the shipped model is
 * armed over the control channel and must splice the clip in with trigger
 * "detect"; a segment not armed never fires; after disarm nothing fires. */
#include <cjson/cJSON.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>

#include "src/bvh/bvh.h"
#include "tests/support/check.h"
#include "tests/support/play_client.h"
#include "tests/support/bridge_client.h"
#include "tests/support/splice_fixture.h"

#define RATE 120.0

/* 4 s of style-0 motion, kata-b's frames, 3 s more of style 0. */
static int write_take(const char *path, const char *kata_b)
{
    pnb_motion b, m;
    pnb_err err;
    if (pnb_bvh_read(kata_b, &b, NULL, &err) != 0) return -1;
    memset(&m, 0, sizeof m);
    pnb_skeleton_copy(&m.skel, &b.skel, &err);
    int n1 = 480, n2 = 360, nc = m.skel.nchannels;
    m.nframes = n1 + b.nframes + n2;
    m.rate = RATE;
    m.frame_time = 1.0 / RATE;
    m.values = calloc((size_t)m.nframes * (size_t)nc, sizeof(float));
    for (int f = 0; f < n1; f++) sf_frame(&m.skel, f, RATE, 0, m.values + (size_t)f * nc);
    memcpy(m.values + (size_t)n1 * nc, b.values, (size_t)b.nframes * nc * sizeof(float));
    for (int f = 0; f < n2; f++)
        sf_frame(&m.skel, n1 + f, RATE, 0, m.values + (size_t)(n1 + b.nframes + f) * nc);
    int rc = pnb_bvh_write_file(path, &m, &err);
    pnb_motion_free(&m);
    pnb_motion_free(&b);
    return rc;
}

/* Transitions in /status with this trigger (and segment, if not NULL). */
static int count(int cport, const char *trigger, const char *segment)
{
    char st[65536];
    if (bc_control(cport, "{\"cmd\":\"status\"}", st, sizeof st) != 0) return -1;
    cJSON *j = cJSON_Parse(st);
    cJSON *tr = cJSON_GetObjectItem(cJSON_GetObjectItem(j, "status"), "transitions");
    int n = 0;
    for (cJSON *e = tr ? tr->child : NULL; e; e = e->next) {
        const char *t = cJSON_GetStringValue(cJSON_GetObjectItem(e, "trigger"));
        const char *s = cJSON_GetStringValue(cJSON_GetObjectItem(e, "segment"));
        if (t && strcmp(t, trigger) == 0 && (!segment || (s && strcmp(s, segment) == 0))) n++;
    }
    cJSON_Delete(j);
    return n;
}

int main(void)
{
    char model[1024], dir[1024], take[1200], kb[1200];
    if (sf_model_path(model, sizeof model) != 0) return CHECK_SKIP;
    snprintf(dir, sizeof dir, "%.900s/detect_live", pc_tmpdir());
    mkdir(dir, 0755);
    CHECK_INT(sf_write_library(dir, ""), 0);
    snprintf(kb, sizeof kb, "%s/b.bvh", dir);
    snprintf(take, sizeof take, "%s/take.bvh", dir);
    CHECK_INT(write_take(take, kb), 0);
    double cycle = (480 + 180 + 360) / RATE;

    pc_proc play, run;
    const char *pargs[] = {"play", "--port", "0", "--loop", take, NULL};
    if (pc_spawn(&play, "detect_play", pargs, 1) != 0) return check_summary("detect_live");
    char up[64], ctl[64], lst[64];
    snprintf(up, sizeof up, "127.0.0.1:%d", play.port);
    int cport = pc_free_port(NULL);
    snprintf(ctl, sizeof ctl, "127.0.0.1:%d", cport);
    snprintf(lst, sizeof lst, "binary:127.0.0.1:%d", pc_free_port(NULL));
    pc_release_ports();
    const char *rargs[] = {"run", "--upstream", up, "--listen", lst, "--control", ctl, "--http",
                           "off", "--model", model, "--library", dir, "--log-level", "info",
                           NULL};
    pc_spawn(&run, "detect_run", rargs, 0);
    CHECK(bc_wait_run(&run) > 0);
    pc_sleep_ms(500);
    char rep[4096];
    CHECK_INT(bc_control(cport, "{\"cmd\":\"arm\",\"segments\":[\"kata-b\",\"nope\"]}", rep,
                      sizeof rep), 0);
    CHECK_MSG(strstr(rep, "no segment") != NULL, "arming an unknown segment: %s", rep);
    CHECK_INT(bc_control(cport, "{\"cmd\":\"arm\",\"segments\":[\"kata-b\"]}", rep, sizeof rep), 0);
    CHECK_MSG(strstr(rep, "\"armed\":[\"kata-b\"]") != NULL, "arm: %s", rep);
    /* Two passes of the take: kata-b is performed twice. */
    pc_sleep_ms((int)(2 * cycle * 1000) + 500);
    int hits = count(cport, "detect", "kata-b");
    printf("kata-b detected %d times in two passes of the take\n", hits);
    CHECK(hits >= 1 && hits <= 2);
    CHECK_INT(count(cport, "detect", "kata-a"), 0);
    CHECK_INT(bc_control(cport, "{\"cmd\":\"disarm\"}", rep, sizeof rep), 0);
    CHECK_MSG(strstr(rep, "\"ok\":true") != NULL, "disarm: %s", rep);
    int before = count(cport, "detect", NULL);
    pc_sleep_ms((int)(cycle * 1000) + 500);
    CHECK_INT(count(cport, "detect", NULL), before);
    CHECK_INT(pc_stop(&run, SIGTERM, 10000), 0);
    CHECK_INT(pc_stop(&play, SIGTERM, 5000), 0);
    char log[65536];
    pc_read_stderr(&run, log, sizeof log);
    const char *d = strstr(log, "detected kata-b");
    if (d) printf("%.*s\n", (int)strcspn(d, "\n"), d);
    return check_summary("detect_live");
}
