/* What to say about a connection that delivers bytes but no frame: the
 * upstream is up, something answers, and nothing it sends is an Axis BVH
 * frame (another protocol on the port, a sender pnbridge cannot read, a
 * layout the decoder does not accept).  Both `pnbridge run` (the upstream's
 * `undecodable` state) and `pnbridge record` log the same line. */
#ifndef NET_UNDECODABLE_H
#define NET_UNDECODABLE_H

#include <stddef.h>
#include <stdint.h>

#include "src/axis/axis.h"

/* How many of a connection's first bytes are kept to be quoted. */
#define NET_UNDEC_KEEP 48
/* A connection that has delivered bytes for this long without one frame is
 * undecodable, so the warning comes within a second of the first byte. */
#define NET_UNDEC_AFTER_MS 500

/* Writes into out (cap bytes, always NUL-terminated) one sentence: what
 * was expected, how many bytes arrived (total) and the first n of them
 * quoted with anything unprintable escaped (\0, \r, \n, \t, \\, \", \xHH),
 * then what the decoder made of them when st is not NULL (frames with a
 * value count it does not accept, invalid values, garbage).  Never fails;
 * a message longer than cap is cut. */
void net_undecodable_describe(char *out, size_t cap, const uint8_t *first, size_t n,
                              uint64_t total, const pnb_axis_stats *st);

/* Just the quoting: first[0..n) as a C-style string literal with quotes,
 * into out (always NUL-terminated, cut at cap). */
void net_undecodable_quote(char *out, size_t cap, const uint8_t *first, size_t n);

#endif
