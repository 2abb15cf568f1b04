/* One frame as one UDP datagram, as Axis Neuron's UDP broadcast sends it
 * and `pnbridge run --send udp:` does (net/udp.c): the pure part of that
 * path, so that it can be tested and fuzzed without sockets.  The
 * receiving side needs no function of its own: datagrams are pushed into
 * one pnb_axis_decoder as a stream (net/upstream.c), so a frame split
 * over two datagrams is read whole. */
#ifndef PNB_AXIS_DATAGRAM_H
#define PNB_AXIS_DATAGRAM_H

#include <stddef.h>
#include <stdint.h>

#include "src/axis/axis.h"

#define PNB_AXIS_DGRAM_MAX 65507  /* the largest UDP payload over IPv4 */

/* Writes f in format fmt into buf[0..cap): its raw bytes when they are
 * already that format (a text frame without inner breaks, with "\r\n"
 * after it), else encoded with e (the encoder of fmt; its frame index set
 * from a binary frame's own).  Returns the length, or 0 when it does not
 * fit cap or cannot be encoded. */
size_t pnb_axis_datagram(pnb_axis_encoder *e, const pnb_axis_frame *f, pnb_axis_format fmt,
                         uint8_t *buf, size_t cap);

#endif
