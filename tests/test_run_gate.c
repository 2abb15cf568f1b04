/* pnbridge run --gate on|off: the switch reaches the loaded connector.  A
 * bridge on the shipped model, once with the default, once with --gate off
 * and once with "gate": "off" in a configuration file, reports the
 * runtime's own setting in the control channel's status (splice.gate),
 * which the splicer reads back from the model (nn_runtime_gate), not from
 * its configuration. */
#include "tests/support/bridge_client.h"
#include "tests/support/check.h"
#include "tests/support/splice_fixture.h"

#include <cjson/cJSON.h>
#include <signal.h>
#include <stdio.h>
#include <string.h>
#include <sys/stat.h>

#define RATE 60.0

/* Starts a splicing bridge with extra options on play, and returns
 * splice.gate from its status: 1, 0, or -1 when it is missing. */
static int gate_reported(int play_port, const char *model, const char *dir,
                         const char *const *extra)
{
    splice_rig r;
    if (splice_rig_start(&r, play_port, model, dir, extra) != 0) return -1;
    splice_rig_pump(&r, 200);
    static char status[65536];
    int got = -1;
    if (bc_control(r.cport, "{\"cmd\":\"status\"}", status, sizeof status) == 0) {
        cJSON *st = cJSON_Parse(status);
        cJSON *spl = cJSON_GetObjectItem(cJSON_GetObjectItem(st, "status"), "splice");
        cJSON *g = cJSON_GetObjectItem(spl, "gate");
        if (cJSON_IsBool(g)) got = cJSON_IsTrue(g);
        else fprintf(stderr, "no splice.gate in %.300s\n", status);
        cJSON_Delete(st);
    }
    splice_rig_stop(&r);
    splice_rig_free(&r);
    return got;
}

int main(void)
{
    char model[1024], dir[1024], take[1200], conf[1200];
    if (sf_model_path(model, sizeof model) != 0) return CHECK_SKIP;
    snprintf(dir, sizeof dir, "%.900s/run_gate", pc_tmpdir());
    mkdir(dir, 0755);
    CHECK_INT(sf_write_library(dir, ""), 0);
    snprintf(take, sizeof take, "%s/live.bvh", dir);
    CHECK_INT(sf_write_take(take, 600, RATE, 0, PNB_LAYOUT_NODISP), 0);
    snprintf(conf, sizeof conf, "%s/gate-off.json", dir);
    FILE *f = fopen(conf, "w");
    CHECK(f != NULL);
    if (f) {
        fputs("{\"gate\": \"off\"}\n", f);
        fclose(f);
    }

    pc_proc play;
    const char *pargs[] = {"play", "--port", "0", "--format", "binary", "--loop", take, NULL};
    if (pc_spawn(&play, "run_gate_play", pargs, 1) != 0) return check_summary("run_gate");
    const char *off[] = {"--gate", "off", NULL};
    const char *on[] = {"--gate", "on", NULL};
    const char *file[] = {"--config", conf, NULL};
    CHECK_INT(gate_reported(play.port, model, dir, NULL), 1);
    CHECK_INT(gate_reported(play.port, model, dir, off), 0);
    CHECK_INT(gate_reported(play.port, model, dir, on), 1);
    CHECK_INT(gate_reported(play.port, model, dir, file), 0);
    pc_stop(&play, SIGTERM, 3000);
    return check_summary("run_gate");
}
