/* The loop side of `pnbridge demo`: the bridge daemon with a timer on its
 * loop that starts the recording of the output once the rate is measured,
 * reports the status now and then, and stops the bridge after the demo's
 * duration.  The command (src/cli/cmd_demo.c) starts the stand-in, builds
 * the configuration and prints; this runs the loop.
 */
#ifndef NET_DEMO_H
#define NET_DEMO_H

#include <cjson/cJSON.h>

#include "src/base/common.h"
#include "src/base/config.h"
#include "src/splice/connector_api.h"

typedef struct net_demo_opts {
    const pnb_config *cfg;                /* the bridge's configuration */
    const pnb_connector_api *connector;   /* the splice's model (NULL: passthrough) */
    const char *output;        /* recorded through the bridge (net_bridge_record_start) */
    int record_after;          /* upstream frames seen before the recording starts */
    double duration_s;         /* > 0: stop after this long; else at SIGINT/SIGTERM */
    unsigned status_every_ms;  /* on_status at the first check, then at most this often */
    void *user;
    /* The bridge listens and connects upstream; the two ports are those of
     * its first two downstream listeners. */
    void (*on_ready)(void *user, int port0, int port1);
    /* The /status document (read only during the call) and the seconds
     * since on_ready. */
    void (*on_status)(void *user, const cJSON *status, double elapsed_s);
} net_demo_opts;

typedef struct net_demo_result {
    cJSON *final;              /* /status at the stop; the caller frees it (NULL when
                                  the bridge never became ready) */
    char record_error[256];    /* why the recording did not start, or "" */
} net_demo_result;

/* Runs the bridge as o says until the duration, a signal or a failure.
 * Returns 0, or -1 with err as net_daemon_run does (the result's final
 * status may then be set too). */
int net_demo_run(const net_demo_opts *o, net_demo_result *res, pnb_err *err);

#endif
