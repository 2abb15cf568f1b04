/* The HTTP server (DESIGN §7): GET and HEAD of /status, /metrics, /healthz,
 * the viewer and console page (/ and its files, embedded from net/www/),
 * the viewer's WebSocket at /ws, and the console's commands at /api/, on
 * one libuv loop.  Request heads are parsed by
 * src/proto/httpreq.c, WebSocket handshakes checked by src/proto/wsproto.c;
 * the sockets are the connection layer's (net/conn.h); the bridge is reached
 * only through the net_bridge_api given at start.
 *
 * Behaviour:
 * - HTTP/1.1 keep-alive (and HTTP/1.0 with "Connection: keep-alive"); the
 *   response says "Connection: close" and the server closes after it when
 *   the client asked so, the request was bad, or it carried a body that is
 *   not read (only a POST's is);
 * - pipelined requests are answered in order, one at a time: reading
 *   stops while a response is written;
 * - another method gets 405 with "Allow: GET, HEAD" (POST too under /api/);
 *   an unknown path 404;
 *   a malformed head 400 (505 for another HTTP version); a head over
 *   PNB_HTTP_HEAD_MAX bytes 431 (414 for the request line), then a close;
 * - at most NET_HTTP_MAX_CONNS connections that have sent a whole request
 *   head; one more gets 503 and a close.  Those that have not yet are a
 *   pool of their own (NET_HTTP_MAX_PREAUTH), where a newcomer makes room
 *   by closing the oldest of the address holding the most (net/conn.h):
 *   slow senders never hold the places of clients that send a request at
 *   once.  net_http_set_admission sets a cap per address;
 * - a head not complete within NET_HTTP_HEAD_TIMEOUT_MS of the connection
 *   (or of the previous response) gets 408 and a close, so slow senders
 *   (slowloris) cannot hold connections; a write not finished within
 *   NET_HTTP_WRITE_TIMEOUT_MS closes the connection (viewers too).
 *   PNB_HTTP_HEAD_TIMEOUT_MS in the environment, read at start, overrides
 *   the first, for tests.
 * Closing after a response shuts down the sending side and discards input
 * until the peer closes (at most NET_HTTP_LINGER_MS), so the response is not
 * lost to a RST caused by unread input.
 *
 * /api/NAME: the control channel's command NAME, through the control
 * channel's own dispatch (src/proto/ctlproto.c) on the same net_bridge_api:
 * POST with a JSON object as body (Content-Type application/json, at most
 * NET_HTTP_BODY_MAX bytes, none for {}), which is the control request
 * without "cmd"; GET and HEAD for /api/library only.  The reply is the
 * control channel's JSON line: 200 when "ok" is true, else 400.
 * /api/record's start is answered once the file is open, as on the control
 * channel (net/control.h); the connection reads nothing meanwhile.
 *
 * Security (net/httpguard.h says how each check works):
 * - every request's Host must be an address this server is reached at, or
 *   one of opts->allow_hosts: else 403 (DNS rebinding), also for /ws;
 * - /api/ requests with an Origin that is not the page's own get 403 (a
 *   WebSocket's handshake compares its Origin with the checked Host: 400);
 * - off loopback, every POST needs "Authorization: Bearer TOKEN" with the
 *   control token: without one 401 at once, a wrong one 401 after a delay
 *   that grows per connection and per peer address (the connection waits
 *   on its deadline: the loop never does); with no token set, POSTs are
 *   refused (403).  GETs stay open.  On loopback no token is asked;
 * - a body over NET_HTTP_BODY_MAX gets 413 and a close; a POST without
 *   Content-Length 411;
 * - refusals are logged at most one line a second per kind.
 *
 * /ws: a valid upgrade gets 101 and the connection leaves HTTP: its bytes
 * go to net/ws.c from then on (the connection stays this file's); a bad
 * handshake gets 400 with the reason, a full viewer list 503.
 *
 * Threads and ownership: everything runs on the loop's thread.  The caller
 * owns the net_http until close's done runs; api is copied, what it points
 * to is read until then.
 */
#ifndef NET_HTTP_H
#define NET_HTTP_H

#include <stdint.h>
#include <uv.h>

#include "net/types.h"
#include "src/base/config.h"

#define NET_HTTP_MAX_CONNS 64
#define NET_HTTP_MAX_PREAUTH 32
#define NET_HTTP_LOG_MS 10000u       /* one refusal line per this, with a count */
#define NET_HTTP_HEAD_TIMEOUT_MS 10000u
#define NET_HTTP_WRITE_TIMEOUT_MS 10000u
#define NET_HTTP_LINGER_MS 2000u
#define NET_HTTP_BODY_MAX 16384

typedef struct net_http net_http;

/* How the console's commands are guarded; everything is copied at start. */
typedef struct net_http_opts {
    const char *token;              /* the control token; NULL or "": none */
    const char *const *allow_hosts; /* more names the Host header may give */
    int nallow;
} net_http_opts;

/* Listens on ep (nothing when ep->enabled is 0: *out stays NULL, returns 0)
 * and starts the viewer; opts NULL is no token and no extra names.
 * Returns 0, or -1 with err ("HTTP server: cannot listen on HOST:PORT: why"). */
int net_http_start(net_http **out, uv_loop_t *loop, const net_bridge_api *api,
                   const pnb_endpoint *ep, const net_http_opts *opts, pnb_err *err);
/* The bound port (for ep->port 0). */
int net_http_port(const net_http *h);
/* The head deadline (ms; 0 keeps the default; PNB_HTTP_HEAD_TIMEOUT_MS in
 * the environment still wins) and the cap on connections from one address
 * (0: none).  Nothing when h is NULL. */
void net_http_set_admission(net_http *h, uint64_t head_ms, int max_per_ip);
/* Closes the viewers (each gets a close frame), stops listening and closes
 * every connection; done(arg) runs once every handle is closed and h is
 * freed (at once when h is NULL). */
void net_http_close(net_http *h, void (*done)(void *arg), void *arg);

#endif
