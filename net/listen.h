/* Small helpers shared by the control channel and the HTTP server: binding
 * a listener to a configured endpoint, naming a peer, and the test-only
 * timing overrides read from the environment. */
#ifndef NET_LISTEN_H
#define NET_LISTEN_H

#include <stdint.h>
#include <uv.h>

#include "src/base/common.h"
#include "src/base/config.h"

/* Initialises tcp on loop, binds it to host:port (an IPv4 or IPv6 literal,
 * or a name resolved once, now) and listens with backlog 128.  addr (cap
 * bytes) gets the bound "HOST:PORT" ("[HOST]:PORT" for IPv6), the real
 * port when port was 0.  On failure err reads "cannot listen on
 * HOST:PORT: why" and, when *inited is 1, tcp was initialised and must be
 * closed with uv_close (its memory kept until the close callback). */
int net_listen_tcp(uv_loop_t *loop, uv_tcp_t *tcp, const char *host, int port,
                   uv_connection_cb cb, char *addr, size_t cap, int *inited, pnb_err *err);

/* "HOST:PORT" of a connected peer into buf (cap bytes), "?" when unknown. */
void net_peer_name(const uv_tcp_t *tcp, char *buf, size_t cap);

/* A duration in ms from the environment variable name when it holds a
 * whole number in [1, 86400000], else def.  For tests only: they shorten
 * the daemon's timeouts with it. */
uint64_t net_env_ms(const char *name, uint64_t def);

#endif
