/* The WebSocket protocol without sockets: see src/wsproto.h. */
#include "src/proto/wsproto.h"

#include <stdio.h>
#include <string.h>

/* ---- SHA-1 (FIPS 180-4 §6.1) ---------------------------------------------- */

static uint32_t rol32(uint32_t x, unsigned n) { return (x << n) | (x >> (32u - n)); }

/* One 64-byte block into the five-word state. */
static void sha1_block(uint32_t h[5], const uint8_t *p)
{
    uint32_t w[80];
    for (int t = 0; t < 16; t++)
        w[t] = (uint32_t)p[4 * t] << 24 | (uint32_t)p[4 * t + 1] << 16 |
               (uint32_t)p[4 * t + 2] << 8 | (uint32_t)p[4 * t + 3];
    for (int t = 16; t < 80; t++) w[t] = rol32(w[t - 3] ^ w[t - 8] ^ w[t - 14] ^ w[t - 16], 1);
    uint32_t a = h[0], b = h[1], c = h[2], d = h[3], e = h[4];
    for (int t = 0; t < 80; t++) {
        uint32_t f, k;
        if (t < 20) {
            f = (b & c) | (~b & d);
            k = 0x5A827999u;
        } else if (t < 40) {
            f = b ^ c ^ d;
            k = 0x6ED9EBA1u;
        } else if (t < 60) {
            f = (b & c) | (b & d) | (c & d);
            k = 0x8F1BBCDCu;
        } else {
            f = b ^ c ^ d;
            k = 0xCA62C1D6u;
        }
        uint32_t tmp = rol32(a, 5) + f + e + k + w[t];
        e = d;
        d = c;
        c = rol32(b, 30);
        b = a;
        a = tmp;
    }
    h[0] += a;
    h[1] += b;
    h[2] += c;
    h[3] += d;
    h[4] += e;
}

void pnb_sha1(const void *data, size_t len, uint8_t out[20])
{
    uint32_t h[5] = {0x67452301u, 0xEFCDAB89u, 0x98BADCFEu, 0x10325476u, 0xC3D2E1F0u};
    const uint8_t *p = data;
    size_t n = len;
    for (; n >= 64; n -= 64, p += 64) sha1_block(h, p);
    /* The tail, a 1 bit, zeros, and the message length in bits (64-bit
     * big-endian) fill one or two last blocks. */
    uint8_t last[128];
    memset(last, 0, sizeof last);
    if (n) memcpy(last, p, n);
    last[n] = 0x80;
    size_t total = n + 1 + 8 <= 64 ? 64 : 128;
    uint64_t bits = (uint64_t)len * 8u;
    for (int i = 0; i < 8; i++) last[total - 1 - (size_t)i] = (uint8_t)(bits >> (8 * i));
    sha1_block(h, last);
    if (total == 128) sha1_block(h, last + 64);
    for (int i = 0; i < 5; i++) {
        out[4 * i] = (uint8_t)(h[i] >> 24);
        out[4 * i + 1] = (uint8_t)(h[i] >> 16);
        out[4 * i + 2] = (uint8_t)(h[i] >> 8);
        out[4 * i + 3] = (uint8_t)h[i];
    }
}

/* ---- base64 (RFC 4648 §4) --------------------------------------------------- */

static const char b64_alphabet[] =
    "ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";

size_t pnb_base64_encode(const uint8_t *in, size_t n, char *out, size_t cap)
{
    size_t need = (n + 2) / 3 * 4;
    if (cap < need + 1) return 0;
    size_t o = 0;
    for (size_t i = 0; i < n; i += 3) {
        uint32_t v = (uint32_t)in[i] << 16;
        if (i + 1 < n) v |= (uint32_t)in[i + 1] << 8;
        if (i + 2 < n) v |= in[i + 2];
        out[o++] = b64_alphabet[(v >> 18) & 63];
        out[o++] = b64_alphabet[(v >> 12) & 63];
        out[o++] = i + 1 < n ? b64_alphabet[(v >> 6) & 63] : '=';
        out[o++] = i + 2 < n ? b64_alphabet[v & 63] : '=';
    }
    out[o] = '\0';
    return o;
}

static int b64_value(char c)
{
    if (c >= 'A' && c <= 'Z') return c - 'A';
    if (c >= 'a' && c <= 'z') return c - 'a' + 26;
    if (c >= '0' && c <= '9') return c - '0' + 52;
    if (c == '+') return 62;
    if (c == '/') return 63;
    return -1;
}

long pnb_base64_decode(const char *text, uint8_t *out, size_t cap)
{
    size_t n = strlen(text);
    if (n % 4 != 0) return -1;
    size_t o = 0;
    for (size_t i = 0; i < n; i += 4) {
        int last = i + 4 == n;
        int pad = 0;
        if (last && text[i + 3] == '=') pad = text[i + 2] == '=' ? 2 : 1;
        uint32_t v = 0;
        for (size_t k = 0; k < 4; k++) {
            int x = k < 4u - (size_t)pad ? b64_value(text[i + k]) : 0;
            if (x < 0) return -1;
            v = v << 6 | (uint32_t)x;
        }
        /* Canonical: the bits under the padding are zero. */
        if ((pad == 1 && (v & 0xFFu)) || (pad == 2 && (v & 0xFFFFu))) return -1;
        size_t bytes = 3u - (size_t)pad;
        if (o + bytes > cap) return -1;
        out[o++] = (uint8_t)(v >> 16);
        if (bytes > 1) out[o++] = (uint8_t)(v >> 8);
        if (bytes > 2) out[o++] = (uint8_t)v;
    }
    return (long)o;
}

/* ---- handshake (RFC 6455 §4.2) ------------------------------------------------ */

void pnb_ws_accept(const char *key, char out[PNB_WS_ACCEPT_LEN + 1])
{
    /* A key longer than this is refused by the handshake long before. */
    char joined[256];
    int n = snprintf(joined, sizeof joined, "%s%s", key, PNB_WS_GUID);
    size_t len = n < 0 ? 0 : (size_t)n < sizeof joined ? (size_t)n : sizeof joined - 1;
    uint8_t digest[20];
    pnb_sha1(joined, len, digest);
    pnb_base64_encode(digest, sizeof digest, out, PNB_WS_ACCEPT_LEN + 1);
}

/* Host of an Origin ("http://h:p" -> "h:p"), compared with the Host header:
 * a page from another site must not read the stream (cross-site WebSocket
 * hijacking).  Clients that send no Origin (not browsers) pass. */
static int origin_matches(const char *origin, const char *host)
{
    if (!origin) return 1;
    const char *p = strstr(origin, "://");
    if (!p || !host) return 0;
    p += 3;
    size_t n = strlen(p);
    if (n && p[n - 1] == '/') n--;
    return n == strlen(host) && strncmp(p, host, n) == 0;
}

/* Why r is not a WebSocket handshake, or NULL when it is one. */
static const char *handshake_problem(const pnb_httpreq *r)
{
    static const char *const once[] = {"upgrade", "sec-websocket-version", "sec-websocket-key"};
    if (!r->method || strcmp(r->method, "GET") != 0) return "a WebSocket handshake must be a GET";
    if (r->version_minor < 1) return "a WebSocket handshake needs HTTP/1.1";
    for (size_t i = 0; i < PNB_ARRAY_LEN(once); i++)
        if (pnb_httpreq_header_count(r, once[i]) > 1) return "a WebSocket header is repeated";
    if (!pnb_http_list_has(pnb_httpreq_header(r, "upgrade"), "websocket"))
        return "no \"Upgrade: websocket\"";
    if (!pnb_http_list_has(pnb_httpreq_header(r, "connection"), "upgrade"))
        return "no \"Connection: Upgrade\"";
    const char *version = pnb_httpreq_header(r, "sec-websocket-version");
    if (!version || strcmp(version, "13") != 0)
        return "unsupported Sec-WebSocket-Version (13 is spoken)";
    const char *key = pnb_httpreq_header(r, "sec-websocket-key");
    uint8_t raw[20];
    if (!key || strlen(key) != 24 || pnb_base64_decode(key, raw, sizeof raw) != 16)
        return "Sec-WebSocket-Key is not 16 bytes in base64";
    if (!origin_matches(pnb_httpreq_header(r, "origin"), pnb_httpreq_header(r, "host")))
        return "Origin does not match Host";
    return NULL;
}

int pnb_ws_handshake(const pnb_httpreq *r, char *out, size_t cap, const char **reason)
{
    const char *why = handshake_problem(r);
    if (why) {
        if (reason) *reason = why;
        return -1;
    }
    const char *key = pnb_httpreq_header(r, "sec-websocket-key");
    char accept[PNB_WS_ACCEPT_LEN + 1];
    pnb_ws_accept(key, accept);
    int n = snprintf(out, cap,
                     "HTTP/1.1 101 Switching Protocols\r\nUpgrade: websocket\r\n"
                     "Connection: Upgrade\r\nSec-WebSocket-Accept: %s\r\n\r\n",
                     accept);
    if (n < 0 || (size_t)n >= cap) {
        if (reason) *reason = "internal: response buffer too small";
        return -1;
    }
    return n;
}

/* ---- encoder (RFC 6455 §5.2) ----------------------------------------------------- */

size_t pnb_ws_frame_header(uint8_t out[PNB_WS_HEADER_MAX], int opcode, int fin, uint64_t len)
{
    out[0] = (uint8_t)((fin ? 0x80 : 0) | (opcode & 0x0F));
    if (len <= 125) {
        out[1] = (uint8_t)len;
        return 2;
    }
    if (len <= 0xFFFF) {
        out[1] = 126;
        out[2] = (uint8_t)(len >> 8);
        out[3] = (uint8_t)len;
        return 4;
    }
    out[1] = 127;
    for (int i = 0; i < 8; i++) out[2 + i] = (uint8_t)(len >> (56 - 8 * i));
    return 10;
}

size_t pnb_ws_encode(uint8_t *out, size_t cap, int opcode, const void *payload, size_t len)
{
    uint8_t hdr[PNB_WS_HEADER_MAX];
    size_t hn = pnb_ws_frame_header(hdr, opcode, 1, len);
    if (cap < hn || cap - hn < len) return 0;
    memcpy(out, hdr, hn);
    if (len) memcpy(out + hn, payload, len);
    return hn + len;
}

size_t pnb_ws_close_payload(uint8_t out[PNB_WS_CONTROL_MAX], int code, const char *reason)
{
    out[0] = (uint8_t)(code >> 8);
    out[1] = (uint8_t)code;
    size_t n = reason ? strlen(reason) : 0;
    if (n > PNB_WS_CONTROL_MAX - 2) {
        n = PNB_WS_CONTROL_MAX - 2;
        /* Do not cut a UTF-8 character: back off over continuation bytes. */
        while (n > 0 && ((unsigned char)reason[n] & 0xC0) == 0x80) n--;
    }
    if (n) memcpy(out + 2, reason, n);
    return 2 + n;
}

/* ---- UTF-8 (RFC 3629) -------------------------------------------------------------- */

int pnb_utf8_valid(const uint8_t *s, size_t n)
{
    size_t i = 0;
    while (i < n) {
        uint8_t c = s[i];
        if (c < 0x80) {
            i++;
            continue;
        }
        size_t k;
        uint32_t cp, min;
        if ((c & 0xE0) == 0xC0) {
            k = 1;
            cp = c & 0x1Fu;
            min = 0x80;
        } else if ((c & 0xF0) == 0xE0) {
            k = 2;
            cp = c & 0x0Fu;
            min = 0x800;
        } else if ((c & 0xF8) == 0xF0) {
            k = 3;
            cp = c & 0x07u;
            min = 0x10000;
        } else {
            return 0;
        }
        if (n - i <= k) return 0;
        for (size_t j = 1; j <= k; j++) {
            if ((s[i + j] & 0xC0) != 0x80) return 0;
            cp = cp << 6 | (s[i + j] & 0x3Fu);
        }
        if (cp < min || cp > 0x10FFFF || (cp >= 0xD800 && cp <= 0xDFFF)) return 0;
        i += k + 1;
    }
    return 1;
}

/* ---- decoder (RFC 6455 §5.2-5.5) ----------------------------------------------------- */

enum { DS_HEADER = 0, DS_PAYLOAD = 1 };

void pnb_ws_decoder_init(pnb_ws_decoder *d, uint8_t *buf, size_t cap)
{
    memset(d, 0, sizeof *d);
    d->buf = buf;
    d->cap = cap;
    d->state = DS_HEADER;
    d->hdr_need = 2;
}

static pnb_ws_event fail(pnb_ws_decoder *d, int code, const char *why)
{
    d->close_code = code;
    d->error = why;
    d->done = PNB_WS_ERROR;
    return PNB_WS_ERROR;
}

static int is_control(int op) { return op >= 0x8; }

/* The first two header bytes are in: everything that can be refused
 * before the length and mask is refused now. */
static pnb_ws_event check_start(pnb_ws_decoder *d)
{
    uint8_t b0 = d->hdr[0], b1 = d->hdr[1];
    d->fin = (b0 & 0x80) != 0;
    d->fop = b0 & 0x0F;
    int len7 = b1 & 0x7F;
    if (b0 & 0x70) return fail(d, PNB_WS_CLOSE_PROTOCOL, "reserved bits set");
    if (!(b1 & 0x80)) return fail(d, PNB_WS_CLOSE_PROTOCOL, "client frame not masked");
    switch (d->fop) {
    case PNB_WS_OP_CONT:
        if (!d->msg_opcode) return fail(d, PNB_WS_CLOSE_PROTOCOL, "continuation of nothing");
        break;
    case PNB_WS_OP_TEXT:
    case PNB_WS_OP_BINARY:
        if (d->msg_opcode)
            return fail(d, PNB_WS_CLOSE_PROTOCOL, "new message inside a fragmented one");
        break;
    case PNB_WS_OP_CLOSE:
    case PNB_WS_OP_PING:
    case PNB_WS_OP_PONG:
        if (!d->fin) return fail(d, PNB_WS_CLOSE_PROTOCOL, "fragmented control frame");
        if (len7 > PNB_WS_CONTROL_MAX)
            return fail(d, PNB_WS_CLOSE_PROTOCOL, "control frame over 125 bytes");
        break;
    default:
        return fail(d, PNB_WS_CLOSE_PROTOCOL, "unknown opcode");
    }
    d->hdr_need = 2 + (len7 == 126 ? 2u : len7 == 127 ? 8u : 0u) + 4u;
    return PNB_WS_NEED_MORE;
}

/* The whole header is in: length and mask. */
static pnb_ws_event check_header(pnb_ws_decoder *d)
{
    int len7 = d->hdr[1] & 0x7F;
    size_t at = 2;
    uint64_t len = (uint64_t)len7;
    if (len7 == 126) {
        len = (uint64_t)d->hdr[2] << 8 | d->hdr[3];
        at = 4;
    } else if (len7 == 127) {
        len = 0;
        for (int i = 0; i < 8; i++) len = len << 8 | d->hdr[2 + i];
        at = 10;
        if (len >> 63) return fail(d, PNB_WS_CLOSE_PROTOCOL, "frame length over 2^63");
    }
    memcpy(d->mask, d->hdr + at, 4);
    d->flen = len;
    d->fgot = 0;
    if (!is_control(d->fop)) {
        if (d->fop != PNB_WS_OP_CONT) {
            d->msg_opcode = d->fop;
            d->len = 0;
        }
        if (len > d->cap - d->len) return fail(d, PNB_WS_CLOSE_TOO_BIG, "message too big");
    }
    d->ctrl_len = 0;
    return PNB_WS_NEED_MORE;
}

static int close_code_allowed(int code)
{
    return (code >= 1000 && code <= 1003) || (code >= 1007 && code <= 1011) ||
           (code >= 3000 && code <= 4999);
}

/* A frame's payload is complete. */
static pnb_ws_event frame_done(pnb_ws_decoder *d)
{
    d->frames++;
    d->state = DS_HEADER;
    d->hdr_len = 0;
    d->hdr_need = 2;
    switch (d->fop) {
    case PNB_WS_OP_PING:
    case PNB_WS_OP_PONG:
        d->ctrl[d->ctrl_len] = 0;
        return d->fop == PNB_WS_OP_PING ? PNB_WS_PING : PNB_WS_PONG;
    case PNB_WS_OP_CLOSE:
        d->ctrl[d->ctrl_len] = 0;
        d->close_reason[0] = '\0';
        if (d->ctrl_len == 0) {
            d->close_code = PNB_WS_CLOSE_NO_STATUS;
        } else if (d->ctrl_len == 1) {
            return fail(d, PNB_WS_CLOSE_PROTOCOL, "close frame of 1 byte");
        } else {
            d->close_code = d->ctrl[0] << 8 | d->ctrl[1];
            if (!close_code_allowed(d->close_code))
                return fail(d, PNB_WS_CLOSE_PROTOCOL, "close code not allowed");
            if (!pnb_utf8_valid(d->ctrl + 2, d->ctrl_len - 2))
                return fail(d, PNB_WS_CLOSE_BAD_DATA, "close reason not UTF-8");
            memcpy(d->close_reason, d->ctrl + 2, d->ctrl_len - 2);
            d->close_reason[d->ctrl_len - 2] = '\0';
        }
        d->done = PNB_WS_CLOSE;
        return PNB_WS_CLOSE;
    default:
        break;
    }
    if (!d->fin) return PNB_WS_NEED_MORE;
    if (d->msg_opcode == PNB_WS_OP_TEXT && !pnb_utf8_valid(d->buf, d->len))
        return fail(d, PNB_WS_CLOSE_BAD_DATA, "text message not UTF-8");
    d->opcode = d->msg_opcode;
    d->msg = d->buf;
    d->msg_len = d->len;
    d->msg_opcode = 0;
    return PNB_WS_MESSAGE;
}

pnb_ws_event pnb_ws_decoder_feed(pnb_ws_decoder *d, const uint8_t *data, size_t len,
                                 size_t *consumed)
{
    *consumed = len;
    if (d->done) return (pnb_ws_event)d->done;
    size_t i = 0;
    for (;;) {
        if (d->state == DS_HEADER) {
            while (i < len && d->hdr_len < d->hdr_need) d->hdr[d->hdr_len++] = data[i++];
            if (d->hdr_len < d->hdr_need) break;
            /* Two bytes: check what they say, then read the length and
             * mask they announce (hdr_need grows to 6..14). */
            pnb_ws_event ev = d->hdr_len == 2 ? check_start(d) : check_header(d);
            if (ev != PNB_WS_NEED_MORE) {
                *consumed = i;
                return ev;
            }
            if (d->hdr_len < d->hdr_need) continue;
            d->state = DS_PAYLOAD;
        }
        /* Payload, unmasked into the message buffer or the control buffer;
         * an empty one completes at once. */
        int ctl = is_control(d->fop);
        uint8_t *dst = ctl ? d->ctrl + d->ctrl_len : d->buf + d->len;
        uint64_t left = d->flen - d->fgot;
        size_t take = (uint64_t)(len - i) < left ? len - i : (size_t)left;
        for (size_t k = 0; k < take; k++) dst[k] = data[i + k] ^ d->mask[(d->fgot + k) & 3];
        d->fgot += take;
        i += take;
        if (ctl) d->ctrl_len += take;
        else d->len += take;
        if (d->fgot < d->flen) break;
        pnb_ws_event ev = frame_done(d);
        if (ev != PNB_WS_NEED_MORE) {
            *consumed = i;
            return ev;
        }
    }
    return PNB_WS_NEED_MORE;
}
