/* pnbridge run --connector-nice: the connector's pool thread computes a
 * transition at that nice value and reports, in the control channel's
 * status (splice.connector_nice), the value it read back from the kernel
 * for its own thread while it computed.  A bridge on the shipped model is
 * cued with --connector-nice -10, with 0 and with the default (both the
 * bridge's own nice, which it inherits from this test).  Without the
 * privilege to lower a nice value -10 must instead leave the thread at the
 * bridge's own and say why in the log.  A value out of range stops the
 * bridge at start. */
#include "tests/support/bridge_client.h"
#include "tests/support/check.h"
#include "tests/support/splice_fixture.h"

#include <cjson/cJSON.h>
#include <errno.h>
#include <signal.h>
#include <stdio.h>
#include <string.h>
#include <sys/resource.h>
#include <unistd.h>

#define RATE 120.0
#define NO_VALUE (-100)

/* Starts a splicing bridge with extra options on play, cues kata-a, waits
 * for the transition, and returns splice.connector_nice (NO_VALUE when it
 * is missing or null); *refused gets whether the log says the nice value
 * was refused. */
static int nice_reported(int play_port, const char *model, const char *dir,
                         const char *const *extra, int *refused)
{
    splice_rig r;
    *refused = 0;
    if (splice_rig_start(&r, play_port, model, dir, extra) != 0) return NO_VALUE;
    splice_rig_pump(&r, 600); /* the contexts the connector needs */
    static char rep[65536];
    int got = NO_VALUE;
    if (bc_control(r.cport, "{\"cmd\":\"cue\",\"segment\":\"kata-a\"}", rep, sizeof rep) != 0
        || strstr(rep, "\"ok\":true") == NULL)
        fprintf(stderr, "cue: %.300s\n", rep);
    for (int i = 0; i < 50 && got == NO_VALUE; i++) {
        splice_rig_pump(&r, 100);
        if (bc_control(r.cport, "{\"cmd\":\"status\"}", rep, sizeof rep) != 0) continue;
        cJSON *st = cJSON_Parse(rep);
        cJSON *spl = cJSON_GetObjectItem(cJSON_GetObjectItem(st, "status"), "splice");
        cJSON *n = cJSON_GetObjectItem(spl, "connector_nice");
        if (cJSON_IsNumber(n)) got = n->valueint;
        cJSON_Delete(st);
    }
    splice_rig_stop(&r);
    static char log[65536];
    pc_read_stderr(&r.run, log, sizeof log);
    *refused = strstr(log, "nice -10 refused") != NULL;
    splice_rig_free(&r);
    return got;
}

int main(void)
{
    char model[1024], dir[1024];
    if (sf_model_path(model, sizeof model) != 0) return CHECK_SKIP;
    pc_proc play;
    if (splice_rig_play(&play, "run_nice", dir, sizeof dir, 600, RATE) != 0)
        return check_summary("run_nice");
    errno = 0;
    int own = getpriority(PRIO_PROCESS, 0);
    CHECK(errno == 0);
    /* May the bridge lower its nice value to -10?  The kernel's rule: root
     * (or CAP_SYS_NICE), or an RLIMIT_NICE of at least 20 - (-10). */
    struct rlimit rl;
    int can = geteuid() == 0
              || (getrlimit(RLIMIT_NICE, &rl) == 0
                  && (rl.rlim_cur == RLIM_INFINITY || rl.rlim_cur >= 30));
    int refused;
    const char *minus10[] = {"--connector-nice", "-10", NULL};
    int got = nice_reported(play.port, model, dir, minus10, &refused);
    if (own <= -10) {
        printf("this test already runs at nice %d: -10 changes nothing\n", own);
        CHECK_INT(got, own);
    } else if (can) {
        CHECK_INT(got, -10);
        CHECK_INT(refused, 0);
    } else {
        printf("not privileged to lower a nice value: the refusal is checked\n");
        CHECK_INT(got, own);
        CHECK_INT(refused, 1);
    }
    const char *zero[] = {"--connector-nice", "0", NULL};
    CHECK_INT(nice_reported(play.port, model, dir, zero, &refused), own);
    CHECK_INT(refused, 0);
    CHECK_INT(nice_reported(play.port, model, dir, NULL, &refused), own);
    CHECK_INT(refused, 0);
    const char *bad[] = {"--connector-nice", "5", NULL};
    splice_rig r;
    CHECK(splice_rig_start(&r, play.port, model, dir, bad) != 0);
    pc_stop(&play, SIGTERM, 3000);
    return check_summary("run_nice");
}
