/* The shared names, bounds and the logger of net/types.h. */
#include "net/types.h"

#include <stdarg.h>
#include <stdio.h>

const double net_latency_bounds_s[NET_LAT_NBOUNDS] = {
    10e-6, 25e-6, 50e-6, 100e-6, 250e-6, 500e-6, 1e-3, 2.5e-3, 5e-3, 10e-3, 25e-3, 100e-3};

const char *net_up_state_name(net_up_state s)
{
    static const char *names[] = {"disconnected", "connecting", "receiving", "stalled",
                                   "undecodable"};
    return (unsigned)s < PNB_ARRAY_LEN(names) ? names[s] : "?";
}

const char *net_disc_reason_name(net_disc_reason r)
{
    static const char *names[] = {"closed", "backlog", "timeout", "input",
                                  "error", "limit", "shutdown"};
    return (unsigned)r < PNB_ARRAY_LEN(names) ? names[r] : "?";
}

void net_log(const net_logger *lg, pnb_log_level level, const char *fmt, ...)
{
    if (!lg || !lg->fn) return;
    char msg[1024];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(msg, sizeof msg, fmt, ap);
    va_end(ap);
    lg->fn(lg->user, level, msg);
}

net_logger net_bridge_api_logger(const net_bridge_api *api)
{
    net_logger lg = {api && api->ops ? api->ops->log : NULL, api ? api->ctx : NULL};
    return lg;
}
