/* WebSocket connections on the HTTP server (RFC 6455; the protocol itself
 * is src/proto/wsproto.h).  Internal to net/: net/http.c hands a connection
 * over after a valid upgrade on /ws, net/viewer.c broadcasts to them.
 *
 * The HTTP server keeps owning the connection (a net_conn of its listener,
 * net/conn.h); a net_ws_conn reads what that connection receives, sends on
 * it, and asks the owner to end it.  The connection layer keeps the one
 * write in flight and the write timeout (the HTTP listener's, 10 s); this
 * file gathers what goes in the next write.
 *
 * Policy for slow viewers (STYLE.md, after Redis): a browser gets the
 * newest frame, never a backlog.
 * - while a write is in flight, a message sent to a slot (one per avatar)
 *   replaces the one waiting in that slot: a client that cannot keep up
 *   skips frames (each counted);
 * - queued messages (events, rare) wait in order, NET_WS_QUEUE at most,
 *   the oldest dropped beyond;
 * - the kernel's send buffer is small (NET_WS_SNDBUF), so little waits
 *   there either;
 * - a ping every ping period (NET_WS_PING_MS, or PNB_WS_PING_MS in the
 *   environment for tests); no pong by the next one closes the client;
 * - at most NET_WS_MAX_CLIENTS clients; client messages over
 *   NET_WS_MSG_MAX bytes are refused (close 1009), and a client sending
 *   more than NET_WS_INPUT_LIMIT bytes a second is closed (1008): a
 *   viewer sends nothing but pongs.
 * Every closing is one log line (through the hub's logger); nothing here
 * ends the process.  Everything runs on the loop's thread.
 */
#ifndef NET_WS_H
#define NET_WS_H

#include <stddef.h>
#include <stdint.h>
#include <uv.h>

#include "net/conn.h"
#include "net/types.h"

#define NET_WS_MAX_CLIENTS 16
#define NET_WS_SLOTS 8                 /* newest-wins slots per client */
#define NET_WS_QUEUE 32                /* queued messages per client */
#define NET_WS_MSG_MAX 4096            /* bytes of one client message */
#define NET_WS_PING_MS 10000u
#define NET_WS_SNDBUF 16384            /* kernel send buffer per client, bytes */
#define NET_WS_INPUT_LIMIT 65536       /* client bytes per second before closing */

typedef struct net_ws_hub net_ws_hub;
typedef struct net_ws_conn net_ws_conn;

/* ---- messages: one encoded server frame, shared by every client ---------- */

/* A net_msg whose bytes are a WebSocket frame. */
typedef net_msg net_ws_msg;

/* A new unfragmented frame with room for len payload bytes (its header is
 * written); fill them through net_ws_msg_payload.  Reference count 1, the
 * caller's; NULL when out of memory. */
net_ws_msg *net_ws_msg_new(int opcode, size_t len);
uint8_t *net_ws_msg_payload(net_ws_msg *m);
/* Drops one reference; the last frees it.  NULL is ignored. */
void net_ws_msg_unref(net_ws_msg *m);

/* ---- the hub: every WebSocket client of one HTTP server ---------------------- */

typedef struct net_ws_stats {
    uint64_t accepted;         /* upgrades taken */
    uint64_t refused;          /* over NET_WS_MAX_CLIENTS */
    uint64_t closed;           /* clients gone, for any reason */
    uint64_t protocol_errors;  /* clients closed for a bad frame or message */
    uint64_t timeouts;         /* no pong, or a write that did not finish */
    uint64_t messages;         /* messages whose write completed, summed over clients */
    uint64_t replaced;         /* slot messages skipped for slow clients */
    uint64_t queue_drops;      /* queued messages dropped for slow clients */
} net_ws_stats;

/* Called for each new client, so that it can be greeted (net_ws_send). */
typedef void (*net_ws_join_fn)(void *user, net_ws_conn *c);

/* A hub on loop, logging to log; NULL when out of memory. */
net_ws_hub *net_ws_hub_new(uv_loop_t *loop, net_logger log, net_ws_join_fn on_join, void *user);
/* Stops: every client gets a best-effort close 1001 (the owner closes the
 * connections); done(arg) runs once the hub's timer is closed and the hub
 * freed.  Every net_ws_conn must be freed before or right after (their
 * owners' close callbacks). */
void net_ws_hub_close(net_ws_hub *h, void (*done)(void *arg), void *arg);

/* Clients connected now (upgraded, not closing). */
int net_ws_count(const net_ws_hub *h);
/* 1 when another client would be over the limit (answer 503). */
int net_ws_full(const net_ws_hub *h);
const net_ws_stats *net_ws_get_stats(const net_ws_hub *h);

/* Sends m (a reference is taken per client; the caller keeps its own) to
 * every client: into slot (0 .. NET_WS_SLOTS-1), replacing what waits there,
 * or queued when slot < 0. */
void net_ws_broadcast(net_ws_hub *h, net_ws_msg *m, int slot);
/* The same for one client. */
void net_ws_send(net_ws_conn *c, net_ws_msg *m, int slot);

/* ---- a connection, driven by its owner (net/http.c) -------------------------- */

/* The owner ends the connection: graceful after a close handshake (shut
 * down, linger, close), else at once.  The reason is logged here, in the
 * one line a closing gets ("ws: PEER: viewer gone: REASON (N left)"). */
typedef void (*net_ws_end_fn)(void *owner, int graceful);

/* Takes over conn (the 101 response is written) as a client of h, and sets
 * its send buffer and input cap.  NULL when full or out of memory: the owner
 * closes.  The ws conn is freed by net_ws_conn_free. */
net_ws_conn *net_ws_conn_open(net_ws_hub *h, net_conn *conn, net_ws_end_fn end, void *owner);
/* Bytes the owner read from the connection. */
void net_ws_conn_read(net_ws_conn *c, const void *data, size_t len);
/* The connection's write finished with nothing queued (its on_drain). */
void net_ws_conn_drained(net_ws_conn *c);
/* The connection passed its input cap (its on_flood): a policy close. */
void net_ws_conn_flood(net_ws_conn *c);
/* The owner stops using the connection: nothing more is sent and the client
 * leaves the hub.  Safe to call twice. */
void net_ws_conn_detach(net_ws_conn *c);
/* The connection is closing for why (its on_close): detaches, with the
 * reason in the closing's log line. */
void net_ws_conn_closed(net_ws_conn *c, net_disc_reason why);
/* Frees c; call from the connection's on_free.  Detaches first when needed.
 * NULL is ignored. */
void net_ws_conn_free(net_ws_conn *c);

#endif
