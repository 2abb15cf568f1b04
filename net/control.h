/* The control channel (DESIGN §7): newline-delimited JSON over TCP, on one
 * libuv loop.  The protocol (framing, validation, the token, the commands)
 * is src/proto/ctlproto.c; the sockets are the connection layer's
 * (net/conn.h); the bridge is reached only through the net_bridge_api
 * given at start, so a test can hand it a fake.
 *
 * Limits, all per connection unless said (the listener's net_conn_limits):
 * - at most NET_CONTROL_MAX_CONNS authenticated connections; one more that
 *   authenticates gets an error line ("too many control connections") and
 *   is closed.  Without a token every connection is authenticated at once,
 *   so the limit applies at accept;
 * - with a token, connections not yet authenticated are a pool of their
 *   own (NET_CONTROL_MAX_PREAUTH) with a deadline (opts.auth_ms): idle
 *   connections never take an operator's slot, and a newcomer makes room
 *   by closing the oldest unauthenticated connection of the address that
 *   holds the most (net/conn.h), so an operator who connects and
 *   authenticates at once always gets in;
 * - at most opts.max_per_ip connections from one address;
 * - a wrong token closes the connection, and the next request of a
 *   connection from that address that is not authenticated waits (reading
 *   stops; a timer, never the loop) NET_CONTROL_DELAY_MS, doubled with
 *   each failure up to NET_CONTROL_DELAY_MAX_MS, so guesses from one
 *   address are serialised and slowed; an address is forgotten after
 *   NET_CONTROL_FORGET_MS without a failure, or at a success.  Failures and
 *   refusals are logged at most once per NET_CONTROL_LOG_MS, with a count;
 * - a connection's lines are answered a few per turn of the loop, and none
 *   while 64 KiB of its replies wait for the kernel; what was read past
 *   that, or while its address's delay runs, is kept (reading stopped) and
 *   taken on a later turn, or when the delay ends (net/control.c);
 * - `record start` is answered once the bridge has opened the file on its
 *   thread pool (net_bridge_record_start_later), so a slow disk holds only
 *   that connection: its later lines wait for the reply, in order, and
 *   every other connection and the stream go on;
 * - a request line over PNB_CTL_LINE_MAX bytes gets an error and a close;
 * - replies go out in order, one write in flight, the replies made
 *   meanwhile gathered into the next; a client whose replies not yet taken
 *   by the kernel pass NET_CONTROL_BACKLOG (it sends requests but does not
 *   read them) is closed at once.  Counting only what the kernel refused
 *   means a client that pipelines many requests and reads is never hit;
 * - a connection with no request for NET_CONTROL_IDLE_MS is closed.  The
 *   environment variable PNB_CONTROL_IDLE_MS, read at start, overrides that
 *   for tests.
 * A connection that must close after a reply (auth failed, line too long)
 * sends it, shuts down its side, and reads and discards until the peer
 * closes or NET_CONTROL_LINGER_MS pass: closing with unread input would send
 * a RST that can destroy the reply before the peer reads it.
 *
 * Threads and ownership: everything runs on the loop's thread.  The caller
 * owns the net_control until close's done runs; api (and what it points
 * to) is read until then; opts and the token are copied.
 */
#ifndef NET_CONTROL_H
#define NET_CONTROL_H

#include <stdint.h>
#include <uv.h>

#include "net/types.h"
#include "src/base/config.h"

#define NET_CONTROL_MAX_CONNS 16
#define NET_CONTROL_MAX_PREAUTH 16
#define NET_CONTROL_DELAY_MS 100u
#define NET_CONTROL_DELAY_MAX_MS 2000u   /* below the default auth deadline (3 s) */
#define NET_CONTROL_FORGET_MS 60000u
#define NET_CONTROL_LOG_MS 10000u
#define NET_CONTROL_PENALTY_SLOTS 256   /* addresses remembered at once */
#define NET_CONTROL_IDLE_MS (5u * 60u * 1000u)
#define NET_CONTROL_LINGER_MS 2000u
#define NET_CONTROL_BACKLOG (1u << 20)   /* bytes of replies not yet written */

typedef struct net_control net_control;

typedef struct net_control_opts {
    const char *token;         /* "" or NULL: no auth */
    uint64_t auth_ms;          /* with a token, authenticate within this; 0: no deadline */
    int max_per_ip;            /* connections from one address; 0: no cap */
} net_control_opts;

/* Listens on ep (nothing when ep->enabled is 0: *out stays NULL, returns 0).
 * Returns 0, or -1 with err ("control channel: cannot listen on HOST:PORT:
 * why"). */
int net_control_start(net_control **out, uv_loop_t *loop, const net_bridge_api *api,
                      const pnb_endpoint *ep, const net_control_opts *opts, pnb_err *err);
/* The bound port (for ep->port 0). */
int net_control_port(const net_control *c);
/* Stops listening and closes every connection; done(arg) runs once every
 * handle is closed and c is freed (at once when c is NULL). */
void net_control_close(net_control *c, void (*done)(void *arg), void *arg);

#endif
