/* The upstream's own stall detector tells a stopped loop from a silent
 * upstream.  `pnbridge play` (binary, 120 fps) feeds `pnbridge run --model
 * none`:
 *  - the bridge is stopped (SIGSTOP) for 300 ms, three times: on SIGCONT
 *    its timers run before the 36 frames that wait in its socket are read,
 *    and the upstream must not be called stalled;
 *  - play is stopped for 300 ms, twice: that upstream really was silent,
 *    and each silence is one "receiving -> stalled" line, then back to
 *    receiving.
 * The log lines are counted in the bridge's stderr after each phase. */
#include <signal.h>
#include <stdio.h>
#include <string.h>

#include "tests/support/bridge_client.h"
#include "tests/support/check.h"
#include "tests/support/play_client.h"
#include "tests/support/splice_fixture.h"

#define RATE 120.0
#define STALLED "receiving -> stalled"

static int count_stalls(const pc_proc *run)
{
    static char buf[1 << 20];
    pc_read_stderr(run, buf, sizeof buf);
    int n = 0;
    for (const char *p = buf; (p = strstr(p, STALLED)) != NULL; p += strlen(STALLED)) n++;
    return n;
}

/* Stops pid for 300 ms, `times` times, reading the rig's clients all along
 * and giving the stream 700 ms after each stop to settle. */
static void stop_and_go(splice_rig *r, pid_t pid, int times)
{
    for (int k = 0; k < times; k++) {
        kill(pid, SIGSTOP);
        splice_rig_pump(r, 300);
        kill(pid, SIGCONT);
        splice_rig_pump(r, 700);
    }
}

int main(void)
{
    char dir[1024];
    pc_proc play;
    if (splice_rig_play(&play, "upstream_stall", dir, sizeof dir, 7200, RATE) != 0)
        return check_summary("upstream_stall");
    splice_rig r;
    int up = splice_rig_start(&r, play.port, "none", dir, NULL);
    CHECK_MSG(up == 0, "the bridge did not start");
    if (up != 0) {
        pc_stop(&play, SIGTERM, 3000);
        return check_summary("upstream_stall");
    }
    splice_rig_pump(&r, 1500);
    int before = count_stalls(&r.run);

    stop_and_go(&r, r.run.pid, 3);
    int busy = count_stalls(&r.run) - before;
    printf("bridge stopped 3 times: %d stall lines (want 0)\n", busy);
    CHECK_INT(busy, 0);

    stop_and_go(&r, play.pid, 2);
    int silent = count_stalls(&r.run) - before - busy;
    printf("upstream stopped 2 times: %d stall lines (want 2)\n", silent);
    CHECK_INT(silent, 2);

    char rep[16384];
    CHECK_INT(bc_control(r.cport, "{\"cmd\":\"status\"}", rep, sizeof rep), 0);
    CHECK_MSG(strstr(rep, "\"state\":\"receiving\"") != NULL, "status after the stops: %.300s",
              rep);
    splice_rig_stop(&r);
    pc_stop(&play, SIGTERM, 5000);
    printf("bridge %zu frames, direct %zu\n", r.sb.n, r.sd.n);
    splice_rig_free(&r);
    return check_summary("upstream_stall");
}
