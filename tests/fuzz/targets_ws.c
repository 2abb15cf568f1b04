/* The WebSocket frame decoder's fuzz target (src/proto/wsproto.h), part of
 * targets.c, which #includes this file before its table of targets (so
 * that tests/test_fuzz_regress.c and tests/fuzz/run.sh, which compile
 * targets.c, get it too); it uses targets.c's FUZZ_CHECK, fuzz_fail, mix
 * and fuzz_chunker.  Not a translation unit of its own.
 *
 * The stream is decoded three times: in chunks from the input's chunk
 * seed, whole, and by an independent whole-buffer parser written from
 * RFC 6455 and the rules in src/proto/wsproto.h; the three lists of events
 * (kind, stream offset, frames so far, close code, content) must be
 * equal.  Every event is checked against the header's promises, every
 * message goes through the server encoder and back, every close payload is
 * rebuilt with pnb_ws_close_payload, and pnb_utf8_valid is compared with a
 * table-driven UTF-8 check on the raw input.
 */
#include <stdlib.h>
#include <string.h>

#include "src/proto/wsproto.h"

/* RFC 3629's table of well-formed sequences, byte range by byte range: a
 * second opinion on pnb_utf8_valid, which decodes code points instead. */
static int ws_utf8_ref(const uint8_t *s, size_t n)
{
    for (size_t i = 0; i < n;) {
        uint8_t c = s[i], lo = 0x80, hi = 0xBF;
        size_t k;
        if (c < 0x80) k = 0;
        else if (c >= 0xC2 && c <= 0xDF) k = 1;
        else if (c >= 0xE0 && c <= 0xEF) k = 2;
        else if (c >= 0xF0 && c <= 0xF4) k = 3;
        else return 0;
        if (c == 0xE0) lo = 0xA0;
        if (c == 0xED) hi = 0x9F;
        if (c == 0xF0) lo = 0x90;
        if (c == 0xF4) hi = 0x8F;
        if (n - i - 1 < k) return 0;
        for (size_t j = 1; j <= k; j++) {
            uint8_t b = s[i + j];
            if (b < (j == 1 ? lo : 0x80) || b > (j == 1 ? hi : 0xBF)) return 0;
        }
        i += k + 1;
    }
    return 1;
}

/* One decoder event: where in the stream it came (bytes consumed so far),
 * the frames counted by then (not for errors: whether the refused frame
 * counts is the decoder's business), its close code and a hash of what it
 * carries.  Decoded in chunks, whole, and by the reference below, the
 * lists must be equal. */
typedef struct ws_ev {
    int ev, code;
    size_t at;
    uint64_t frames, hash;
} ws_ev;

typedef struct ws_evs {
    ws_ev *v;
    size_t n, cap;
} ws_evs;

static void ws_push(ws_evs *l, int ev, size_t at, uint64_t frames, int code, int op,
                    const uint8_t *p, size_t len)
{
    if (l->n == l->cap) {
        l->cap = l->cap ? 2 * l->cap : 16;
        l->v = realloc(l->v, l->cap * sizeof *l->v);
        FUZZ_CHECK(l->v != NULL);
    }
    uint64_t h = mix(1469598103934665603ull, &op, sizeof op);
    ws_ev e = {ev, code, at, ev == PNB_WS_ERROR ? 0 : frames, mix(h, p, len)};
    l->v[l->n++] = e;
}

static int ws_code_ok(int c)
{
    return (c >= 1000 && c <= 1003) || (c >= 1007 && c <= 1011) || (c >= 3000 && c <= 4999);
}

/* A message must survive the server's encoder: its frame, masked as a
 * client would, decodes to the same message. */
static void ws_roundtrip(int op, const uint8_t *msg, size_t n, uint32_t key)
{
    uint8_t *f = malloc(n + PNB_WS_HEADER_MAX + 4), *back = malloc(n ? n : 1);
    FUZZ_CHECK(f != NULL && back != NULL);
    size_t hn = pnb_ws_frame_header(f, op, 1, n);
    FUZZ_CHECK(hn == (n <= 125 ? 2u : n <= 65535 ? 4u : 10u));
    FUZZ_CHECK(pnb_ws_encode(f, n + hn - 1, op, msg, n) == 0);
    FUZZ_CHECK(pnb_ws_encode(f, n + hn, op, msg, n) == n + hn);
    FUZZ_CHECK(n == 0 || memcmp(f + hn, msg, n) == 0);
    f[1] |= 0x80;
    uint8_t mask[4] = {(uint8_t)key, (uint8_t)(key >> 8), (uint8_t)(key >> 16),
                       (uint8_t)(key >> 24)};
    memmove(f + hn + 4, f + hn, n);
    memcpy(f + hn, mask, 4);
    for (size_t i = 0; i < n; i++) f[hn + 4 + i] ^= mask[i & 3];
    pnb_ws_decoder d;
    pnb_ws_decoder_init(&d, back, n);
    size_t used = 0;
    FUZZ_CHECK(pnb_ws_decoder_feed(&d, f, hn + 4 + n, &used) == PNB_WS_MESSAGE);
    FUZZ_CHECK(used == hn + 4 + n && d.opcode == op && d.msg_len == n);
    FUZZ_CHECK(n == 0 || memcmp(d.msg, msg, n) == 0);
    free(f);
    free(back);
}

/* What the header promises about each event, then its record. */
static void ws_event(const pnb_ws_decoder *d, pnb_ws_event ev, const uint8_t *buf, size_t cap,
                     size_t at, ws_evs *out)
{
    switch (ev) {
    case PNB_WS_MESSAGE:
        FUZZ_CHECK(d->opcode == PNB_WS_OP_TEXT || d->opcode == PNB_WS_OP_BINARY);
        FUZZ_CHECK(d->msg == buf && d->msg_len <= cap);
        if (d->opcode == PNB_WS_OP_TEXT) FUZZ_CHECK(ws_utf8_ref(d->msg, d->msg_len));
        ws_roundtrip(d->opcode, d->msg, d->msg_len, (uint32_t)at * 2654435761u);
        ws_push(out, ev, at, d->frames, 0, d->opcode, d->msg, d->msg_len);
        break;
    case PNB_WS_PING:
    case PNB_WS_PONG:
        FUZZ_CHECK(d->ctrl_len <= PNB_WS_CONTROL_MAX && d->ctrl[d->ctrl_len] == 0);
        ws_push(out, ev, at, d->frames, 0, 0, d->ctrl, d->ctrl_len);
        break;
    case PNB_WS_CLOSE: {
        size_t rn = strlen(d->close_reason);
        FUZZ_CHECK(rn <= PNB_WS_CONTROL_MAX - 2);
        FUZZ_CHECK(ws_utf8_ref((const uint8_t *)d->close_reason, rn));
        if (d->close_code == PNB_WS_CLOSE_NO_STATUS) {
            FUZZ_CHECK(rn == 0 && d->ctrl_len == 0);
        } else {
            FUZZ_CHECK(ws_code_ok(d->close_code));
            /* close_reason is a C string: the wire's reason up to a NUL
             * (legal UTF-8, rare).  The encoder builds the same payload
             * from code and reason. */
            FUZZ_CHECK(rn + 2 <= d->ctrl_len && memcmp(d->ctrl + 2, d->close_reason, rn) == 0);
            FUZZ_CHECK(rn + 2 == d->ctrl_len || d->ctrl[rn + 2] == 0);
            uint8_t p[PNB_WS_CONTROL_MAX];
            size_t pn = pnb_ws_close_payload(p, d->close_code, d->close_reason);
            FUZZ_CHECK(pn == rn + 2 && memcmp(p, d->ctrl, pn) == 0);
        }
        ws_push(out, ev, at, d->frames, d->close_code, 0, (const uint8_t *)d->close_reason, rn);
        break;
    }
    case PNB_WS_ERROR:
        FUZZ_CHECK(d->close_code == PNB_WS_CLOSE_PROTOCOL ||
                   d->close_code == PNB_WS_CLOSE_BAD_DATA || d->close_code == PNB_WS_CLOSE_TOO_BIG);
        FUZZ_CHECK(d->error != NULL && d->error[0] != 0);
        ws_push(out, ev, at, 0, d->close_code, 0, NULL, 0);
        break;
    default:
        fuzz_fail(__FILE__, __LINE__, "a known event");
    }
}

/* The decoder over s[0..n), in chunks from ch (NULL: all at once). */
static void ws_decode(const uint8_t *s, size_t n, size_t cap, fuzz_chunker *ch, ws_evs *out)
{
    uint8_t *buf = malloc(cap); /* exactly cap bytes, so ASan sees one more */
    FUZZ_CHECK(buf != NULL || cap == 0);
    pnb_ws_decoder d;
    pnb_ws_decoder_init(&d, buf, cap);
    uint64_t frames = 0;
    for (size_t at = 0;;) {
        size_t k = ch ? fuzz_next_chunk(ch, n - at) : n - at, off = 0, used;
        pnb_ws_event ev = PNB_WS_NEED_MORE;
        do {
            used = (size_t)-1;
            ev = pnb_ws_decoder_feed(&d, s + at + off, k - off, &used);
            FUZZ_CHECK(used <= k - off && d.frames >= frames);
            frames = d.frames;
            if (ev == PNB_WS_NEED_MORE) FUZZ_CHECK(used == k - off);
            else FUZZ_CHECK(used >= 1); /* an event ends on a byte of this call */
            off += used;
            if (ev != PNB_WS_NEED_MORE) ws_event(&d, ev, buf, cap, at + off, out);
        } while (off < k && ev != PNB_WS_CLOSE && ev != PNB_WS_ERROR);
        if (ev == PNB_WS_CLOSE || ev == PNB_WS_ERROR) {
            /* Sticky, and every later byte is taken. */
            FUZZ_CHECK(pnb_ws_decoder_feed(&d, (const uint8_t *)"\x81\x80", 2, &used) == ev);
            FUZZ_CHECK(used == 2);
            break;
        }
        at += k;
        if (at >= n) break;
    }
    free(buf);
}

/* The same stream parsed whole and frame by frame from RFC 6455 §5.2 and
 * the rules in src/proto/wsproto.h, sharing no code with the decoder. */
static void ws_reference(const uint8_t *s, size_t n, size_t cap, ws_evs *out)
{
    uint8_t *msg = malloc(cap + 1), ctrl[PNB_WS_CONTROL_MAX];
    FUZZ_CHECK(msg != NULL);
    size_t p = 0, got = 0;
    int mop = 0;
    uint64_t frames = 0;
    while (n - p >= 2) {
        int fin = s[p] >> 7, op = s[p] & 15, len7 = s[p + 1] & 127, ctl = op >= 8;
        int known = op <= 2 || (op >= 8 && op <= 10);
        if ((s[p] & 0x70) || !(s[p + 1] & 0x80) || !known || (op == 0 && !mop) ||
            ((op == 1 || op == 2) && mop) || (ctl && (!fin || len7 > 125))) {
            ws_push(out, PNB_WS_ERROR, p + 2, 0, PNB_WS_CLOSE_PROTOCOL, 0, NULL, 0);
            break;
        }
        size_t ext = len7 == 126 ? 2 : len7 == 127 ? 8 : 0, h = p + 2 + ext + 4;
        if (n - p - 2 < ext + 4) break;
        uint64_t len = ext ? 0 : (uint64_t)len7;
        for (size_t i = 0; i < ext; i++) len = len << 8 | s[p + 2 + i];
        if (len >> 63) {
            ws_push(out, PNB_WS_ERROR, h, 0, PNB_WS_CLOSE_PROTOCOL, 0, NULL, 0);
            break;
        }
        if (!ctl && len > cap - (op ? 0 : got)) {
            ws_push(out, PNB_WS_ERROR, h, 0, PNB_WS_CLOSE_TOO_BIG, 0, NULL, 0);
            break;
        }
        if (n - h < len) break;
        if (op) got = ctl ? got : 0;
        uint8_t *dst = ctl ? ctrl : msg + got;
        for (size_t i = 0; i < len; i++) dst[i] = s[h + i] ^ s[h - 4 + (i & 3)];
        frames++;
        p = h + (size_t)len;
        if (op == PNB_WS_OP_PING || op == PNB_WS_OP_PONG) {
            ws_push(out, op == PNB_WS_OP_PING ? PNB_WS_PING : PNB_WS_PONG, p, frames, 0, 0, ctrl,
                    (size_t)len);
        } else if (op == PNB_WS_OP_CLOSE) {
            int code = len >= 2 ? ctrl[0] << 8 | ctrl[1] : PNB_WS_CLOSE_NO_STATUS;
            if (len == 1 || (len >= 2 && !ws_code_ok(code)))
                ws_push(out, PNB_WS_ERROR, p, 0, PNB_WS_CLOSE_PROTOCOL, 0, NULL, 0);
            else if (len >= 2 && !ws_utf8_ref(ctrl + 2, (size_t)len - 2))
                ws_push(out, PNB_WS_ERROR, p, 0, PNB_WS_CLOSE_BAD_DATA, 0, NULL, 0);
            else
                ws_push(out, PNB_WS_CLOSE, p, frames, code, 0, ctrl + 2,
                        len ? strnlen((const char *)ctrl + 2, (size_t)len - 2) : 0);
            break;
        } else {
            if (op) mop = op;
            got += (size_t)len;
            if (!fin) continue;
            if (mop == PNB_WS_OP_TEXT && !ws_utf8_ref(msg, got)) {
                ws_push(out, PNB_WS_ERROR, p, 0, PNB_WS_CLOSE_BAD_DATA, 0, NULL, 0);
                break;
            }
            ws_push(out, PNB_WS_MESSAGE, p, frames, 0, mop, msg, got);
            mop = 0;
            got = 0;
        }
    }
    free(msg);
}

static void ws_compare(const ws_evs *a, const ws_evs *b, const char *what)
{
    for (size_t i = 0; i < a->n || i < b->n; i++) {
        const ws_ev *x = i < a->n ? &a->v[i] : NULL, *y = i < b->n ? &b->v[i] : NULL;
        if (x && y && x->ev == y->ev && x->code == y->code && x->at == y->at &&
            x->frames == y->frames && x->hash == y->hash)
            continue;
        fprintf(stderr, "event %zu: chunked %d code %d at %zu frames %llu; %s %d code %d at %zu "
                "frames %llu (hashes %s)\n", i, x ? x->ev : 99, x ? x->code : 0, x ? x->at : 0,
                x ? (unsigned long long)x->frames : 0ull, what, y ? y->ev : 99, y ? y->code : 0,
                y ? y->at : 0, y ? (unsigned long long)y->frames : 0ull,
                x && y && x->hash == y->hash ? "equal" : "differ");
        fuzz_fail(__FILE__, __LINE__, "the same events");
    }
}

int fuzz_ws(const uint8_t *data, size_t size)
{
    if (size < 2) return 0;
    uint8_t o = data[0];
    fuzz_chunker ch = {data[1]};
    const uint8_t *s = data + 2;
    size_t n = size - 2;
    size_t cap = (o & 1u) ? 4096u : (size_t)(o >> 1); /* net/ws.c's 4096, or 0..127 */
    FUZZ_CHECK(pnb_utf8_valid(s, n) == ws_utf8_ref(s, n));
    ws_evs chunked = {NULL, 0, 0}, whole = {NULL, 0, 0}, ref = {NULL, 0, 0};
    ws_decode(s, n, cap, &ch, &chunked);
    ws_decode(s, n, cap, NULL, &whole);
    ws_reference(s, n, cap, &ref);
    ws_compare(&chunked, &whole, "whole");
    ws_compare(&chunked, &ref, "reference");
    free(chunked.v);
    free(whole.v);
    free(ref.v);
    return 0;
}
