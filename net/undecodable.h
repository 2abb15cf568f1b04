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

/* What one connection delivered until its first frame.  Zeroed (or
 * net_undec_reset) for each new connection. */
typedef struct net_undec_watch {
    uint64_t bytes;            /* received on this connection */
    uint64_t frames;           /* decoded on this connection */
    uint64_t first_ns;         /* monotonic time of the first byte */
    uint8_t first[NET_UNDEC_KEEP];
    size_t first_len;
} net_undec_watch;

void net_undec_reset(net_undec_watch *w);
/* Notes n bytes received at now (ns); the first ones are kept. */
void net_undec_bytes(net_undec_watch *w, const void *data, size_t n, uint64_t now);
/* 1 when bytes arrived, no frame yet, and the first byte is at least
 * NET_UNDEC_AFTER_MS old. */
int net_undec_due(const net_undec_watch *w, uint64_t now);
/* net_undecodable_describe for what w kept. */
void net_undec_describe(const net_undec_watch *w, char *out, size_t cap,
                        const pnb_axis_stats *st);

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
