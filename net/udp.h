/* UDP output: each output frame of the bridge sent as a datagram to every
 * configured destination (`--send udp:HOST:PORT[:binary|text]`), as Axis
 * Neuron's UDP broadcast does: one frame per datagram, in the
 * destination's format.  Nothing is queued: a datagram the socket cannot
 * take at once is dropped and counted, so a slow network never delays the
 * stream. */
#ifndef NET_UDP_H
#define NET_UDP_H

#include <stdint.h>
#include <uv.h>

#include "src/axis/axis.h"
#include "src/base/config.h"

typedef struct net_udp_out net_udp_out;

typedef struct net_udp_out_stats {
    uint64_t datagrams;        /* sent, summed over destinations */
    uint64_t dropped;          /* not taken by the socket (or too large) */
} net_udp_out_stats;

/* Opens one socket for the n destinations dests[0..n) (IP literals;
 * broadcast addresses allowed).  *out is freed by net_udp_out_close.
 * Returns 0 or -1 with err naming the destination. */
int net_udp_out_start(net_udp_out **out, uv_loop_t *loop, const pnb_listen *dests, int n,
                      pnb_err *err);
/* Sends f to every destination: its raw bytes when the destination's
 * format is the frame's (and a text frame has no inner breaks), else
 * encoded (text at the frame's decimals). */
void net_udp_out_send(net_udp_out *o, const pnb_axis_frame *f);
const net_udp_out_stats *net_udp_out_get_stats(const net_udp_out *o);
/* Closes the socket; done(arg) runs once o is freed. */
void net_udp_out_close(net_udp_out *o, void (*done)(void *arg), void *arg);

#endif
