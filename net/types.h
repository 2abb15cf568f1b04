/* What the modules of net/ share, and nothing else: the upstream's state,
 * why a connection closed, the bridge's counters, the logger, and the
 * narrow interface through which the control channel and the HTTP server
 * reach the bridge (net_bridge_api).
 *
 * Nothing here depends on a module: a module that includes this header can
 * be built and tested without the bridge (tests/test_conn.c hands control
 * and HTTP a fake bridge).  Everything declared here is used on the loop
 * thread only.
 */
#ifndef NET_TYPES_H
#define NET_TYPES_H

#include <cjson/cJSON.h>
#include <stddef.h>
#include <stdint.h>

#include "src/base/common.h"
#include "src/base/config.h"
#include "src/proto/ctlproto.h"

typedef enum net_up_state {
    NET_UP_DISCONNECTED = 0,
    NET_UP_CONNECTING = 1,
    NET_UP_RECEIVING = 2,
    NET_UP_STALLED = 3,     /* connected, but no frame for 10 frame periods */
    NET_UP_UNDECODABLE = 4  /* connected, bytes arrive, but never a frame */
} net_up_state;

/* "disconnected", "connecting", "receiving", "stalled", "undecodable". */
const char *net_up_state_name(net_up_state s);

/* Why a connection went away; net/conn.c hands one to every closing, and
 * the downstream listeners count them in net_bridge_stats. */
typedef enum net_disc_reason {
    NET_DISC_CLOSED = 0,    /* the peer closed, or a graceful close ended */
    NET_DISC_BACKLOG = 1,   /* unsent data passed the listener's limit */
    NET_DISC_TIMEOUT = 2,   /* a write or a deadline did not finish in time */
    NET_DISC_INPUT = 3,     /* the peer sent more than the input cap */
    NET_DISC_ERROR = 4,     /* a socket error */
    NET_DISC_LIMIT = 5,     /* refused: the listener was full */
    NET_DISC_SHUTDOWN = 6,  /* the bridge was stopping */
    NET_DISC_NREASONS = 7
} net_disc_reason;

/* "closed", "backlog", "timeout", "input", "error", "limit", "shutdown". */
const char *net_disc_reason_name(net_disc_reason r);

/* The forward-latency histogram: from a frame's arrival on the upstream
 * socket to its write being handed to the kernel for a client.  Upper
 * bounds in seconds; a final +Inf bucket follows. */
#define NET_LAT_NBOUNDS 12
extern const double net_latency_bounds_s[NET_LAT_NBOUNDS];

typedef struct net_bridge_stats {
    uint64_t frames_in;            /* frames decoded from upstream */
    uint64_t frames_out;           /* frames written, summed over clients */
    uint64_t bytes_out;
    uint64_t client_drops;         /* frames skipped for lagging clients */
    uint64_t disconnects[NET_DISC_NREASONS];
    uint64_t upstream_reconnects;  /* connections made after the first */
    uint64_t decode_errors;        /* frames rejected + garbage runs skipped */
    uint64_t skipped_bytes;        /* garbage bytes the decoder skipped */
    uint64_t invalid_frames;       /* frames with a NaN, inf or hex value */
    uint64_t latency_buckets[NET_LAT_NBOUNDS + 1]; /* non-cumulative counts */
    uint64_t latency_count;
    double latency_sum_s;
} net_bridge_stats;

/* ---- completions -----------------------------------------------------------
 *
 * Every module closes asynchronously (its handles close on the loop):
 * close(x, done, arg) runs done(arg) once, after x is freed. */
typedef struct net_done {
    void (*fn)(void *arg);          /* NULL: nothing to run */
    void *arg;
} net_done;

static inline void net_done_run(net_done d)
{
    if (d.fn) d.fn(d.arg);
}

/* The start of a module's close: 1 when the caller goes on closing (the
 * flag is set and done kept in slot); 0 when closing is NULL (no module:
 * done runs now) or the module is closing already. */
static inline int net_close_begin(int *closing, net_done *slot, void (*fn)(void *arg),
                                  void *arg)
{
    if (!closing) {
        net_done_run((net_done){fn, arg});
        return 0;
    }
    if (*closing) return 0;
    *closing = 1;
    *slot = (net_done){fn, arg};
    return 1;
}

/* ---- logging -------------------------------------------------------------
 *
 * A module logs through the logger it was given: one line (no newline) at a
 * level; the receiver decides what gets through and adds the time. */
typedef void (*net_log_fn)(void *user, pnb_log_level level, const char *msg);

typedef struct net_logger {
    net_log_fn fn;          /* NULL: quiet */
    void *user;
} net_logger;

/* Formats one line and hands it to lg (nothing when lg or lg->fn is NULL). */
void net_log(const net_logger *lg, pnb_log_level level, const char *fmt, ...) PNB_PRINTF(3, 4);

/* ---- the bridge, as control and HTTP see it ------------------------------
 *
 * The functions the control channel and the HTTP server may call, each with
 * the api's ctx as first argument.  ctl holds what a control session asks
 * (src/proto/ctlproto.h: status, clients, record start/stop, cue, arm,
 * armed), so the control channel hands it to its sessions as it is.  The
 * JSON and text results belong to the caller.  The daemon's table is
 * net_bridge_api_of (net/bridge.h); a test can pass its own. */
typedef struct net_bridge_ops {
    pnb_ctl_ops ctl;
    char *(*metrics_text)(void *ctx);   /* /metrics; the caller frees it */
    net_log_fn log;                     /* the daemon's log */
} net_bridge_ops;

typedef struct net_bridge_api {
    const net_bridge_ops *ops;          /* static, or alive until close is done */
    void *ctx;
} net_bridge_api;

/* The api's logger ({ops->log, ctx}). */
net_logger net_bridge_api_logger(const net_bridge_api *api);

#endif
