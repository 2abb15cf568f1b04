/* The upstream client: one TCP connection to Axis Neuron (or anything that
 * speaks its stream), reconnecting with exponential backoff, decoding with
 * the streaming decoder of src/axis.h, and tracking the stream's state. */
#ifndef NET_UPSTREAM_H
#define NET_UPSTREAM_H

#include <stdint.h>
#include <uv.h>

#include "net/types.h"
#include "src/axis/axis.h"

typedef struct net_upstream net_upstream;

typedef struct net_upstream_cbs {
    void *user;
    /* Each decoded frame with its monotonic arrival time (uv_hrtime, ns).
     * The frame and its pointers are valid during the call only. */
    void (*on_frame)(void *user, const pnb_axis_frame *f, uint64_t arrival_ns);
    /* Each change of state, once. */
    void (*on_state)(void *user, net_up_state from, net_up_state to);
    /* A new connection was made (count includes the first). */
    void (*on_connect)(void *user, uint64_t connections);
    /* A frame the decoder dropped for a non-finite value, with its avatar
     * name and arrival time; may be NULL. */
    void (*on_invalid)(void *user, const char *avatar_name, uint64_t arrival_ns);
} net_upstream_cbs;

/* Starts connecting to host:port on loop.  The decoder accepts the
 * standard layouts (180/186/354/360 values).  *out is freed by
 * net_upstream_close.  Returns 0 or -1 with err. */
int net_upstream_start(net_upstream **out, uv_loop_t *loop, const char *host, int port,
                       const net_upstream_cbs *cbs, pnb_err *err);

/* The same for Axis's UDP broadcast: binds host:port (an IP literal; the
 * port is shared with other receivers) and decodes what arrives there.
 * Frames are taken from any sender. */
int net_upstream_start_udp(net_upstream **out, uv_loop_t *loop, const char *host, int port,
                           const net_upstream_cbs *cbs, pnb_err *err);

/* The same for bytes another module receives (net/nats.h): nothing is
 * opened; host:port names the source in messages.  The feeder hands each
 * message to net_upstream_feed and says when its link comes and goes. */
int net_upstream_start_feed(net_upstream **out, uv_loop_t *loop, const char *host, int port,
                            const net_upstream_cbs *cbs, pnb_err *err);
/* Decodes n bytes, as if read from a connection (a message holds whole
 * frames; several messages are one stream, as UDP datagrams are). */
void net_upstream_feed(net_upstream *u, const char *data, size_t n);
/* The feeder's link came (1: a new connection, counted) or went (0: the
 * decoder starts afresh, the state is disconnected). */
void net_upstream_feed_link(net_upstream *u, int up);

net_up_state net_upstream_state(const net_upstream *u);
/* The decoder's counters (skipped bytes, rejected frames, ...). */
const pnb_axis_stats *net_upstream_decoder_stats(const net_upstream *u);
/* The frame period the stall detector uses, from the stream's own
 * inter-arrival times (ns; 1/60 s until measured). */
double net_upstream_period_ns(const net_upstream *u);
uint64_t net_upstream_last_frame_ns(const net_upstream *u);
/* The format of the last frame decoded (PNB_AXIS_TEXT before any). */
pnb_axis_format net_upstream_format(const net_upstream *u);
/* In state NET_UP_UNDECODABLE: one sentence saying what was expected and
 * quoting the connection's first bytes (net/undecodable.h), into out. */
void net_upstream_describe_undecodable(const net_upstream *u, char *out, size_t cap);

/* Stops and closes everything; done(arg) runs once u is freed. */
void net_upstream_close(net_upstream *u, void (*done)(void *arg), void *arg);

#endif
