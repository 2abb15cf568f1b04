/* The bridge on NATS (src/base/natsurl.h has the addresses and subjects):
 * a publisher that sends every output frame, the status once a second and
 * each transition, and a subscriber that hands another bridge's published
 * frames to an upstream (net/upstream.h's feed), both on the bridge's own
 * loop through libnats' libuv adapter.
 *
 * Nothing here waits on NATS once started: a frame is dropped and counted
 * when the connection is away or its unsent bytes pass a bound, and the
 * client library reconnects on its own.  The first connection is made in
 * net_nats_start, before the loop runs, when the server takes a TCP
 * connection within 0.25 s; otherwise the server is tried every second
 * from the loop (a name lookup and a TCP connect, neither blocking), and
 * the library connects once one is taken, holding the loop for the
 * handshake only (at most 0.25 s; about 1 ms on loopback).  libnats stays
 * inside net/nats.c. */
#ifndef NET_NATS_H
#define NET_NATS_H

#include <cjson/cJSON.h>
#include <stddef.h>
#include <stdint.h>
#include <uv.h>

#include "net/types.h"
#include "src/axis/axis.h"

typedef struct net_nats net_nats;

typedef struct net_nats_stats {
    uint64_t published;     /* messages handed to the connection */
    uint64_t dropped;       /* messages (frames, events, status) not published:
                               NATS away or too far behind */
    uint64_t received;      /* subscriber: frames taken from NATS */
    int64_t lost;           /* subscriber: messages the library dropped (slow reader) */
    uint64_t reconnects;    /* connections after the first */
    int connected;          /* 1 while connected */
} net_nats_stats;

typedef struct net_nats_cbs {
    void *user;
    /* Publisher: the status JSON to publish each second (freed by the
     * caller of the callback, here), or NULL. */
    cJSON *(*status)(void *user);
    /* Subscriber: one published frame's bytes, valid during the call. */
    void (*on_bytes)(void *user, const char *data, size_t n);
    /* Subscriber: the connection came (1) or went (0). */
    void (*on_link)(void *user, int connected);
} net_nats_cbs;

/* Connects to url (a NATS address; its password, creds_file when not NULL
 * or "", TLS for tls://) and publishes (subscribe 0) or subscribes to
 * PREFIX.*.frames (subscribe 1), now or, when the server does not answer,
 * once it does (above; cbs->on_link says when).  role names it in log lines
 * ("publish", "upstream").  *out is freed by net_nats_close.  Returns 0 or
 * -1 with err (one line naming the address and the reason): a bad address,
 * or a server that answers and refuses (a password, a certificate). */
int net_nats_start(net_nats **out, uv_loop_t *loop, const char *url, const char *creds_file,
                   int subscribe, const char *role, const net_nats_cbs *cbs, net_logger lg,
                   pnb_err *err);

/* Publisher: the n bytes of frame f (a binary client's, from the fan-out's
 * tap: net/fanout.h) on PREFIX.AVATAR.frames. */
void net_nats_frame(net_nats *n, const pnb_axis_frame *f, const void *bytes, size_t len);
/* Publisher: one transition (the splicer's event JSON, which names its
 * avatar) on PREFIX.AVATAR.events. */
void net_nats_event(net_nats *n, const char *json);

const net_nats_stats *net_nats_get_stats(const net_nats *n);
/* The address with its password hidden (src/base/natsurl.h). */
const char *net_nats_address(const net_nats *n);
/* Adds {"address", "connected", counters} as o[key]. */
void net_nats_status_json(const net_nats *n, cJSON *o, const char *key);
/* The Prometheus lines of n (role as the label) into out; returns the
 * length written (truncated to cap - 1). */
size_t net_nats_metrics(const net_nats *n, char *out, size_t cap);

/* Closes the connection; done(arg) runs once n is freed. */
void net_nats_close(net_nats *n, void (*done)(void *arg), void *arg);

#endif
