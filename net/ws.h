/* WebSocket connections on the HTTP server (RFC 6455; the protocol itself
 * is src/wsproto.h).  Internal to net/: net/http.c hands a connection over
 * after a valid upgrade on /ws, net/viewer.c broadcasts to them.
 *
 * The HTTP server keeps owning the socket (its uv_tcp_t lives in the HTTP
 * connection); a net_ws_conn reads what that connection receives, writes on
 * its stream, and asks the owner to end it.
 *
 * Policy for slow viewers (STYLE.md, after Redis): a browser gets the
 * newest frame, never a backlog.
 * - one write in flight per client;
 * - a message sent to a slot (one per avatar) replaces the one waiting in
 *   that slot: a client that cannot keep up skips frames (each counted);
 * - queued messages (events, rare) wait in order, NET_WS_QUEUE at most,
 *   the oldest dropped beyond;
 * - the kernel's send buffer is small (NET_WS_SNDBUF), so little waits
 *   there either;
 * - a write not finished within NET_WS_WRITE_TIMEOUT_MS closes the client;
 * - a ping every ping period (NET_WS_PING_MS, or PNB_WS_PING_MS in the
 *   environment for tests); no pong by the next one closes the client;
 * - at most NET_WS_MAX_CLIENTS clients; client messages over
 *   NET_WS_MSG_MAX bytes are refused (close 1009), and a client sending
 *   more than NET_WS_INPUT_LIMIT bytes a second is closed (1008): a
 *   viewer sends nothing but pongs.
 * Every closing is one log line; nothing here ends the process.
 */
#ifndef NET_WS_H
#define NET_WS_H

#include <stddef.h>
#include <stdint.h>
#include <uv.h>

#include "net/bridge.h"

#define NET_WS_MAX_CLIENTS 16
#define NET_WS_SLOTS 8                 /* newest-wins slots per client */
#define NET_WS_QUEUE 32                /* queued messages per client */
#define NET_WS_MSG_MAX 4096            /* bytes of one client message */
#define NET_WS_PING_MS 10000u
#define NET_WS_WRITE_TIMEOUT_MS 10000u
#define NET_WS_SNDBUF 16384            /* kernel send buffer per client, bytes */
#define NET_WS_INPUT_LIMIT 65536       /* client bytes per second before closing */

typedef struct net_ws_hub net_ws_hub;
typedef struct net_ws_conn net_ws_conn;

/* ---- messages: one encoded server frame, shared by every client ---------- */

typedef struct net_ws_msg net_ws_msg;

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

/* A hub on b's loop (log lines go to b's log); NULL when out of memory. */
net_ws_hub *net_ws_hub_new(net_bridge *b, net_ws_join_fn on_join, void *user);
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

/* Takes over stream (the 101 response is written) as a client of h;
 * peer names it in logs.  NULL when full or out of memory: the owner
 * closes.  The conn is freed by net_ws_conn_free. */
net_ws_conn *net_ws_conn_open(net_ws_hub *h, uv_stream_t *stream, const char *peer,
                              net_ws_end_fn end, void *owner);
/* Bytes the owner read from the socket. */
void net_ws_conn_read(net_ws_conn *c, const void *data, size_t len);
/* The owner is closing the socket (EOF, error, shutdown): nothing more is
 * sent and the client leaves the hub.  Safe to call twice. */
void net_ws_conn_detach(net_ws_conn *c);
/* Frees c; call from the socket's close callback (after libuv cancelled
 * the write in flight).  Detaches first when needed.  NULL is ignored. */
void net_ws_conn_free(net_ws_conn *c);

#endif
