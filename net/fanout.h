/* Downstream fan-out: listeners that engine plugins connect to exactly as
 * they would to Axis Neuron, each serving every frame in its own format.
 *
 * Writing.  Frames published during one turn of the loop go to each client
 * at the end of that turn (a uv_check handle), in one writev: one frame in
 * steady state, several after an upstream hiccup or when the bridge fell
 * behind, so the syscalls per client never exceed one per turn.
 *
 * Each listener is one net_listener of the connection layer (net/conn.h),
 * whose invariants hold here: one write in flight per client, a frame
 * encoded once per format and shared by reference, every closing counted
 * (in net_bridge_stats.disconnects) by reason.  The limits below are the
 * listeners' net_conn_limits.
 *
 * Slow clients.  A batch goes to the kernel at once when the client's
 * socket takes it (uv_try_write); what it cannot take becomes the client's
 * one write in flight, and frames that arrive meanwhile are gathered and go
 * out together in the next write.  A client more than 2 frames behind its
 * write in flight skips to the newest frame (its drops are counted).  A
 * client whose unsent data passes 1 MB, or whose write has not finished
 * within 5 s, is closed; every closing is counted by reason.
 *
 * Ownership: the daemon (net/bridge.c) owns the fan-out and calls it on the
 * loop thread only; stats is the daemon's and must outlive the fan-out.
 */
#ifndef NET_FANOUT_H
#define NET_FANOUT_H

#include <cjson/cJSON.h>
#include <stdint.h>
#include <uv.h>

#include "net/conn.h"
#include "net/types.h"
#include "src/axis/axis.h"
#include "src/base/config.h"

#define NET_FANOUT_MAX_LAG 2                 /* frames a client may fall behind */
#define NET_FANOUT_BACKLOG_LIMIT (1u << 20)  /* unsent bytes that close a client */
#define NET_FANOUT_WRITE_TIMEOUT_MS 5000
#define NET_FANOUT_INPUT_LIMIT 65536         /* client bytes per second before closing */
#define NET_FANOUT_SNDBUF 65536              /* kernel send buffer per client, bytes */
#define NET_FANOUT_LOG_MS 10000u             /* one refusal line per this, with a count */
/* Descriptors a client accept leaves free (with a budget, net/conn.h):
 * control's two pools (16 + 16), HTTP's (64 + 32), and 32 for the upstream,
 * recordings, UDP and the log. */
#define NET_FANOUT_FD_RESERVE 160

typedef struct net_fanout net_fanout;

/* Opens every listener of cfg (its listen list and max_clients) on loop.
 * Counters go to stats (owned by the caller, alive until close is done);
 * log lines go to log.
 * Returns 0, or -1 with err naming the listener that failed ("cannot listen
 * on 0.0.0.0:7002: address already in use"); nothing is left open then. */
int net_fanout_start(net_fanout **out, uv_loop_t *loop, const pnb_config *cfg,
                     net_bridge_stats *stats, net_logger log, pnb_err *err);

/* Sends one frame to every client.  A frame whose format matches a
 * listener's is forwarded byte for byte (text gets CRLF after "||");
 * otherwise it is encoded once per format.  arrival_ns is the frame's
 * upstream arrival time, for the latency histogram. */
void net_fanout_publish(net_fanout *f, const pnb_axis_frame *frame, uint64_t arrival_ns);

/* Another reader of every frame's binary bytes (the NATS publisher): with
 * a tap set, the binary packet is made for every frame, clients or not,
 * and handed to tap during net_fanout_publish, so that the tap gets what a
 * binary client gets, FrameIndex included.  The bytes are valid during the
 * call.  NULL removes the tap. */
typedef void (*net_fanout_tap)(void *user, const pnb_axis_frame *f, const void *bytes, size_t n);
void net_fanout_set_tap(net_fanout *f, net_fanout_tap tap, void *user);

/* Clients connected to listener i (0 .. nlisten-1), or in all when i < 0. */
int net_fanout_clients(const net_fanout *f, int i);
/* The actual port of listener i (useful when it was configured as 0). */
int net_fanout_port(const net_fanout *f, int i);
/* Listeners and their clients, for /status and the control channel; the
 * caller owns the results. */
cJSON *net_fanout_listeners_json(const net_fanout *f);
cJSON *net_fanout_clients_json(const net_fanout *f);

/* Stops accepting, closes every client (counted as shutdown) and every
 * listener; done(arg) runs when all handles are closed and f is freed. */
void net_fanout_close(net_fanout *f, void (*done)(void *arg), void *arg);

#endif
