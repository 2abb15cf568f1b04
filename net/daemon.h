/* Running the bridge daemon, for `pnbridge run` and `pnbridge demo`. */
#ifndef NET_DAEMON_H
#define NET_DAEMON_H

#include <stdint.h>

#include "net/bridge.h"
#include "src/axis/axis.h"
#include "src/base/config.h"
#include "src/splice/connector_api.h"

/* What the application plugs into the daemon (all may be NULL). */
typedef struct net_daemon_hooks {
    void *user;
    /* The connector the splice runs (model/runtime_api.h's table); NULL
     * leaves the bridge in passthrough, saying so in /status. */
    const pnb_connector_api *connector;
    /* The bridge is listening and connecting upstream. */
    void (*on_ready)(void *user, net_bridge *b);
    /* After each upstream frame has been fanned out. */
    void (*on_frame)(void *user, const pnb_axis_frame *f, uint64_t arrival_ns);
    /* The bridge is about to stop (signal or net_bridge_stop): called
     * before anything is closed, so the status can still be read. */
    void (*on_stop)(void *user);
} net_daemon_hooks;

/* Runs the bridge with cfg until SIGINT/SIGTERM or net_bridge_stop; every
 * handle is closed and the loop closed before it returns.  Returns 0, or -1
 * with err (a listener that cannot open, ...). */
int net_daemon_run(const pnb_config *cfg, const net_daemon_hooks *hooks, pnb_err *err);

/* Begins a graceful stop: stop accepting, finish the recording, close
 * clients and modules.  Safe to call more than once. */
void net_bridge_stop(net_bridge *b);

/* The bound port of downstream listener i (for listeners on port 0). */
uint16_t net_bridge_listen_port(const net_bridge *b, int i);

#endif
