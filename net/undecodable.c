/* The warning for a connection that delivers bytes but no frame. */
#include "net/undecodable.h"

#include <stdio.h>
#include <string.h>

void net_undecodable_quote(char *out, size_t cap, const uint8_t *first, size_t n)
{
    if (cap == 0) return;
    size_t o = 0;
    /* Each byte takes at most 4 characters, plus the closing quote and NUL. */
    out[o++] = '"';
    for (size_t i = 0; i < n && o + 6 < cap; i++) {
        uint8_t c = first[i];
        const char *esc = NULL;
        switch (c) {
        case 0: esc = "\\0"; break;
        case '\r': esc = "\\r"; break;
        case '\n': esc = "\\n"; break;
        case '\t': esc = "\\t"; break;
        case '\\': esc = "\\\\"; break;
        case '"': esc = "\\\""; break;
        default: break;
        }
        if (esc) {
            memcpy(out + o, esc, 2);
            o += 2;
        } else if (c >= 0x20 && c < 0x7f) {
            out[o++] = (char)c;
        } else {
            o += (size_t)snprintf(out + o, cap - o, "\\x%02x", c);
        }
    }
    if (o + 1 < cap) out[o++] = '"';
    out[o < cap ? o : cap - 1] = '\0';
}

void net_undecodable_describe(char *out, size_t cap, const uint8_t *first, size_t n,
                              uint64_t total, const pnb_axis_stats *st)
{
    if (cap == 0) return;
    char q[NET_UNDEC_KEEP * 4 + 8];
    net_undecodable_quote(q, sizeof q, first, n);
    int w = snprintf(out, cap,
                     "%llu bytes but no frame: expected Axis BVH data, text \"IDX NAME v0 ... vN "
                     "||\" or 64-byte binary headers (FF DD ... FF EE), with 180, 186, 354 or "
                     "360 values; first bytes %s%s",
                     (unsigned long long)total, q, total > n ? " ..." : "");
    if (!st || w < 0 || (size_t)w >= cap) return;
    size_t o = (size_t)w;
    if (st->rejected_frames)
        o += (size_t)snprintf(out + o, cap - o, "; %llu frames with a value count not accepted",
                              (unsigned long long)st->rejected_frames);
    if (o < cap && st->invalid_frames)
        o += (size_t)snprintf(out + o, cap - o, "; %llu frames with NaN, inf or hex values",
                              (unsigned long long)st->invalid_frames);
    if (o < cap && st->skipped_bytes)
        snprintf(out + o, cap - o, "; %llu bytes skipped as garbage",
                 (unsigned long long)st->skipped_bytes);
}

void net_undec_reset(net_undec_watch *w) { memset(w, 0, sizeof *w); }

void net_undec_bytes(net_undec_watch *w, const void *data, size_t n, uint64_t now)
{
    if (w->bytes == 0) w->first_ns = now;
    w->bytes += n;
    size_t keep = sizeof w->first - w->first_len;
    if (keep > n) keep = n;
    memcpy(w->first + w->first_len, data, keep);
    w->first_len += keep;
}

int net_undec_due(const net_undec_watch *w, uint64_t now)
{
    return w->bytes > 0 && w->frames == 0 &&
           now - w->first_ns >= (uint64_t)NET_UNDEC_AFTER_MS * 1000000u;
}

void net_undec_describe(const net_undec_watch *w, char *out, size_t cap,
                        const pnb_axis_stats *st)
{
    net_undecodable_describe(out, cap, w->first, w->first_len, w->bytes, st);
}
