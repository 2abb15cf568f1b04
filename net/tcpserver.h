/* A broadcast TCP server: every message handed to it goes to every client
 * connected at that moment, as Axis Neuron's BVH port does.  It is what
 * `pnbridge play` serves with; it knows nothing of frames (a message is any
 * byte string), so other servers that broadcast can reuse it.  (The
 * daemon's downstream listeners, with per-listener formats and the
 * bridge's counters, are net/fanout.h.)
 *
 * Built on net/conn.h, whose invariants hold here.  Policy for slow clients
 * (after h2o and Redis, STYLE.md):
 * - each message is handed to the kernel in a write call of its own while
 *   the socket takes it (with TCP_NODELAY it leaves in its own segment);
 *   when the socket is full, one write is in flight per client, messages
 *   that arrive meanwhile wait in that client's queue, and the next write
 *   gathers all of them (writev);
 * - a message is a unit (a frame): it is queued, sent and dropped whole,
 *   never cut;
 * - when a client's queue would exceed pending_cap bytes, either the
 *   oldest queued messages are dropped until the newest fits (a live
 *   viewer skips to the newest frames), or the client is closed;
 * - messages are reference-counted, so N clients cost one copy;
 * - a slow client never delays the others: nothing here blocks;
 * - bytes clients send are read and discarded, so their socket never
 *   fills; a client that hangs up is closed.
 */
#ifndef NET_TCPSERVER_H
#define NET_TCPSERVER_H

#include <stddef.h>
#include <stdint.h>
#include <uv.h>

#include "net/conn.h"
#include "src/base/common.h"

#define NET_TCPSERVER_DEFAULT_CAP (1u << 20) /* bytes queued per client */

/* Receives one log line (no newline) per event: connections, drops,
 * closes.  NULL means quiet. */
typedef void (*net_tcpserver_log_fn)(void *user, const char *line);

typedef struct net_tcpserver_opts {
    const char *host;       /* IPv4 or IPv6 literal to bind */
    int port;               /* 0..65535; 0 picks a free port */
    size_t pending_cap;     /* per client; 0 = NET_TCPSERVER_DEFAULT_CAP */
    net_overflow overflow;  /* NET_OVERFLOW_DROP_OLDEST or NET_OVERFLOW_CLOSE */
    int max_clients;        /* further connections are refused; 0 = no limit */
    net_tcpserver_log_fn log;         /* may be NULL */
    void *log_user;
} net_tcpserver_opts;

typedef struct net_tcpserver_stats {
    uint64_t accepted;          /* connections taken */
    uint64_t refused;           /* over max_clients */
    uint64_t closed;            /* clients gone, for any reason */
    uint64_t slow_closed;       /* closed by NET_OVERFLOW_CLOSE */
    uint64_t messages;          /* broadcasts made */
    uint64_t dropped_messages;  /* (client, message) pairs dropped for slowness */
    uint64_t bytes_sent;        /* bytes handed to the kernel */
} net_tcpserver_stats;

typedef struct net_tcpserver net_tcpserver;

/* Binds and listens on loop (one thread: every call here is on the loop's).  On success *out is the server (freed by
 * net_tcpserver_close).  On failure err reads e.g. "cannot listen on
 * 127.0.0.1:7001: address already in use", *out is NULL, and a handle may
 * still be closing: run the loop (uv_run) before uv_loop_close so that it
 * is freed.  opts and its strings are copied. */
int net_tcpserver_start(uv_loop_t *loop, const net_tcpserver_opts *opts, net_tcpserver **out,
                        pnb_err *err);

/* "HOST:PORT" actually bound ([HOST]:PORT for IPv6), and the port alone. */
const char *net_tcpserver_address(const net_tcpserver *s);
int net_tcpserver_port(const net_tcpserver *s);

/* Queues a copy of data[0..len) for every connected client (no copy at all
 * when none is).  Returns 0, or -1 when out of memory (nothing was sent).
 * Ignored once closing. */
int net_tcpserver_broadcast(net_tcpserver *s, const void *data, size_t len);

/* Clients connected now (accepted and not yet closing). */
size_t net_tcpserver_nclients(const net_tcpserver *s);
/* Counters since start; the pointer lives as long as the server. */
const net_tcpserver_stats *net_tcpserver_get_stats(const net_tcpserver *s);

/* Stops listening and closes every client.  With flush_ms > 0 each client
 * first gets what is queued for it and a clean shutdown (FIN), waiting at
 * most flush_ms in all; with 0 clients are closed at once.  done(arg) runs
 * when every handle is closed, after which s has been freed. */
void net_tcpserver_close(net_tcpserver *s, unsigned flush_ms, void (*done)(void *arg),
                         void *arg);

#endif
