/* The bridge daemon (`pnbridge run`): one upstream, a ring buffer, the
 * downstream fan-out, and the control and HTTP surfaces, all on one libuv
 * loop (DESIGN §6-7).
 *
 * This header is what the pieces share.  The daemon (net/bridge.c) owns the
 * loop and every module; the control channel (net/control.c) and the HTTP
 * server (net/http.c) read the bridge's state through the functions below
 * and never touch its internals.  Every function here runs on the loop
 * thread only.
 */
#ifndef NET_BRIDGE_H
#define NET_BRIDGE_H

#include <cjson/cJSON.h>
#include <stdint.h>
#include <uv.h>

#include "src/base/common.h"
#include "src/base/config.h"

typedef enum net_up_state {
    NET_UP_DISCONNECTED = 0,
    NET_UP_CONNECTING = 1,
    NET_UP_RECEIVING = 2,
    NET_UP_STALLED = 3      /* connected, but no frame for 10 frame periods */
} net_up_state;

/* "disconnected", "connecting", "receiving", "stalled". */
const char *net_up_state_name(net_up_state s);

/* Why a downstream client went away; each is counted. */
typedef enum net_disc_reason {
    NET_DISC_CLOSED = 0,    /* the client closed the connection */
    NET_DISC_BACKLOG = 1,   /* unsent data passed the 1 MB limit */
    NET_DISC_TIMEOUT = 2,   /* a write did not finish within 5 s */
    NET_DISC_INPUT = 3,     /* the client sent more than the input cap */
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
    uint64_t latency_buckets[NET_LAT_NBOUNDS + 1]; /* non-cumulative counts */
    uint64_t latency_count;
    double latency_sum_s;
} net_bridge_stats;

typedef struct net_bridge net_bridge;

uv_loop_t *net_bridge_loop(net_bridge *b);
const pnb_config *net_bridge_config(const net_bridge *b);
const net_bridge_stats *net_bridge_get_stats(net_bridge *b);

/* The /status document: upstream state, fps over the last second, age of
 * the last frame, avatars, clients per listener, drops, disconnects, the
 * recording, and the effective configuration (never the token).  The
 * caller owns the result (cJSON_Delete).  NULL on out of memory. */
cJSON *net_bridge_status_json(net_bridge *b);
/* The splice commands of the control channel (net/splicer.h): cue a
 * segment on the avatar called avatar (NULL: the first), arm segments
 * for the detector (n = 0 disarms), and the armed list. */
int net_bridge_cue(net_bridge *b, const char *segment, const char *avatar, char *used,
                   size_t cap, pnb_err *err);
int net_bridge_arm(net_bridge *b, const char *const *segments, int n, pnb_err *err);
cJSON *net_bridge_armed_json(net_bridge *b);

/* Every downstream client: listener, peer address, frames, drops, lag.
 * The caller owns the result. */
cJSON *net_bridge_clients_json(net_bridge *b);
/* The /metrics page in Prometheus text format; the caller frees it. */
char *net_bridge_metrics_text(net_bridge *b);

/* Starts recording the stream (as `pnbridge record` writes it) to path,
 * which must be a plain relative path inside the configured record_dir (no
 * "..", no absolute path).  avatar NULL records the first avatar.  One
 * recording at a time. */
int net_bridge_record_start(net_bridge *b, const char *path, const char *avatar, int force,
                            pnb_err *err);
/* Finishes the recording; *frames (may be NULL) gets its frame count. */
int net_bridge_record_stop(net_bridge *b, long long *frames, pnb_err *err);

/* One log line on stderr with a timestamp and level, when the configured
 * level lets it through. */
void net_bridge_log(net_bridge *b, pnb_log_level level, const char *fmt, ...)
    PNB_PRINTF(3, 4);

/* ---- the control channel and the HTTP server (net/control.c, net/http.c)
 *
 * Both are started by the daemon after its listeners and closed on
 * shutdown; close calls done(arg) once every handle is closed. */
typedef struct net_control net_control;
int net_control_start(net_control **out, net_bridge *b, const pnb_endpoint *ep,
                      const char *token, pnb_err *err);
void net_control_close(net_control *c, void (*done)(void *arg), void *arg);

typedef struct net_http net_http;
int net_http_start(net_http **out, net_bridge *b, const pnb_endpoint *ep, pnb_err *err);
void net_http_close(net_http *h, void (*done)(void *arg), void *arg);

#endif
