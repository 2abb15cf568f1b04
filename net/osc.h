/* OSC output (`--osc HOST:PORT`): each output frame of a Perception Neuron
 * avatar as OSC bundles over UDP, in the address space of
 * src/proto/oscmap.h, serialised with liblo and sent from the bridge's own
 * non-blocking uv_udp sockets, one per destination.
 *
 * A frame is one bundle (time tag "immediately") when it fits in
 * osc_datagram bytes, else several: root/pos, then whole bones (a bone's
 * rot and pos stay together) in skeleton order, each bundle filled as far
 * as the limit allows.  Every bundle starts with /pnbridge/AVATAR/frame
 * and three int32s: the frame's number, the bundle's part (0 up) and the
 * frame's number of parts.  The number is the output FrameIndex a binary
 * client reads when the frame has one, else a count of the avatar's frames.
 *
 * Nothing is queued: a datagram the socket cannot take at once is dropped
 * and counted, and a frame that comes sooner than a destination's rate
 * cap allows (its own from "HOST:PORT@HZ", else osc_rate; per avatar) is
 * not built for it.
 * The skeleton is the built-in PN one of the frame's layout (180 or 354
 * values, plus 6 reference values or not), as the recorder and the viewer
 * take it; frames of any other length are skipped and counted.
 */
#ifndef NET_OSC_H
#define NET_OSC_H

#include <stdint.h>
#include <uv.h>

#include "src/axis/axis.h"
#include "src/base/config.h"

typedef struct net_osc net_osc;

typedef struct net_osc_stats {
    uint64_t frames;           /* frames sent to at least one destination */
    uint64_t datagrams;        /* bundles sent, summed over destinations */
    uint64_t dropped_rate;     /* frames left out for a destination by its rate cap */
    uint64_t dropped_send;     /* datagrams the socket did not take, or not built */
    uint64_t skipped;          /* frames of no PN layout, or of one avatar too many */
} net_osc_stats;

/* Opens a socket for each of cfg's nosc destinations (names resolved now,
 * once) with cfg's rate, format and datagram size.  *out is freed by
 * net_osc_close.  Returns 0 or -1 with err naming the destination. */
int net_osc_start(net_osc **out, uv_loop_t *loop, const pnb_config *cfg, pnb_err *err);
/* Sends f (its values borrowed for the call) to every destination due at
 * now_ns (the loop's clock, ns). */
void net_osc_send(net_osc *o, const pnb_axis_frame *f, uint64_t now_ns);
const net_osc_stats *net_osc_get_stats(const net_osc *o);
/* Closes the sockets; done(arg) runs once o is freed. */
void net_osc_close(net_osc *o, void (*done)(void *arg), void *arg);

#endif
