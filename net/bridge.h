/* The bridge daemon (`pnbridge run`): one upstream, a ring buffer, the
 * downstream fan-out, and the control and HTTP surfaces, all on one libuv
 * loop (DESIGN §8).
 *
 * This header is the daemon's face: the functions below answer what the
 * commands (src/cli) and the splicer ask of the bridge.  The types the
 * modules share are net/types.h.  The daemon (net/bridge.c) owns the loop
 * and every module; the control channel (net/control.h) and the HTTP server
 * (net/http.h) do not include this header: they reach the bridge through
 * the table net_bridge_api_of returns.  Every function here runs on the
 * loop thread only.
 */
#ifndef NET_BRIDGE_H
#define NET_BRIDGE_H

#include <cjson/cJSON.h>
#include <stdint.h>
#include <uv.h>

#include "net/types.h"
#include "src/base/common.h"
#include "src/base/config.h"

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
/* The same with the opening (the file, its header, the first sidecar) on
 * libuv's thread pool, so that a slow disk never holds the loop: 0 when it
 * began, and done(done_arg, NULL) on the loop once the recording runs, or
 * done(done_arg, why) when the open failed; -1 with err when refused at
 * once.  Another start, or a stop, meanwhile is refused (one recording at a
 * time).  net_bridge_record_forget(b, done_arg) drops the callback (its
 * waiter is gone); the recording still starts. */
int net_bridge_record_start_later(net_bridge *b, const char *path, const char *avatar,
                                  int force, pnb_ctl_record_done done, void *done_arg,
                                  pnb_err *err);
void net_bridge_record_forget(net_bridge *b, void *done_arg);
/* Finishes the recording; *frames (may be NULL) gets its frame count. */
int net_bridge_record_stop(net_bridge *b, long long *frames, pnb_err *err);

/* One log line on stderr with a timestamp and level, when the configured
 * level lets it through. */
void net_bridge_log(net_bridge *b, pnb_log_level level, const char *fmt, ...)
    PNB_PRINTF(3, 4);

/* The table through which control and HTTP reach b: the functions above,
 * with b as their context.  The table is static; b must outlive its users. */
net_bridge_api net_bridge_api_of(net_bridge *b);

#endif
