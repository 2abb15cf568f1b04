/* The WebSocket protocol (RFC 6455) without sockets: the opening handshake,
 * the server's frame encoder and an incremental decoder for client frames.
 * net/ws.c puts them on the HTTP server's connections.
 *
 * Also SHA-1 (FIPS 180-4) and base64 (RFC 4648), which the handshake needs;
 * they are written here so that the core depends on no crypto library.
 * SHA-1 serves the handshake only, where it is not a security measure.
 *
 * The decoder follows a server's duties:
 * - every client frame must be masked, else close 1002;
 * - RSV bits must be 0 (no extension is negotiated), opcodes must be
 *   known, a continuation must continue something, a new data frame must
 *   not interrupt a fragmented message: else 1002;
 * - control frames (close, ping, pong) carry at most 125 bytes and are
 *   never fragmented; they may come between the fragments of a message;
 * - a message (all its fragments) larger than the caller's buffer: 1009;
 * - a text message (and a close reason) must be UTF-8: else 1007;
 * - a close frame of 1 byte, or with a code not allowed on the wire: 1002.
 * No allocation: the caller gives the message buffer.
 */
#ifndef PNB_WSPROTO_H
#define PNB_WSPROTO_H

#include <stddef.h>
#include <stdint.h>

#include "src/base/common.h"
#include "src/proto/httpreq.h"

/* ---- SHA-1 and base64 --------------------------------------------------- */

/* The 20-byte SHA-1 digest of data[0..len) into out. */
void pnb_sha1(const void *data, size_t len, uint8_t out[20]);

/* Base64 (standard alphabet, '=' padding) of in[0..n) into out (cap bytes,
 * NUL-terminated).  Returns the length without the NUL, or 0 when cap is
 * too small (4 * ceil(n / 3) + 1 bytes are needed). */
size_t pnb_base64_encode(const uint8_t *in, size_t n, char *out, size_t cap);

/* Decodes base64 text (padding required, no whitespace) into out (cap
 * bytes).  Returns the decoded length, or -1 for text that is not
 * canonical base64 or does not fit. */
long pnb_base64_decode(const char *text, uint8_t *out, size_t cap);

/* ---- the opening handshake ---------------------------------------------- */

#define PNB_WS_GUID "258EAFA5-E914-47DA-95CA-C5AB0DC85B11"
#define PNB_WS_ACCEPT_LEN 28   /* base64 of a SHA-1 digest */

/* Sec-WebSocket-Accept for a Sec-WebSocket-Key: base64(SHA-1(key + GUID))
 * into out (NUL-terminated). */
void pnb_ws_accept(const char *key, char out[PNB_WS_ACCEPT_LEN + 1]);

/* Checks that a parsed request asks for a WebSocket: GET, HTTP/1.1 or
 * later, "Upgrade: websocket", a Connection list holding "upgrade",
 * "Sec-WebSocket-Version: 13" and a Sec-WebSocket-Key that is the base64
 * of 16 bytes, each header exactly once.  On success writes the whole 101
 * response head into out (cap bytes; 256 are enough) and returns its
 * length; on failure returns -1 with *reason a static one-line reason to
 * answer 400 with (a wrong version also wants "Sec-WebSocket-Version: 13"
 * in that answer). */
int pnb_ws_handshake(const pnb_httpreq *r, char *out, size_t cap, const char **reason);

/* ---- frames ----------------------------------------------------------------- */

enum {
    PNB_WS_OP_CONT = 0x0,
    PNB_WS_OP_TEXT = 0x1,
    PNB_WS_OP_BINARY = 0x2,
    PNB_WS_OP_CLOSE = 0x8,
    PNB_WS_OP_PING = 0x9,
    PNB_WS_OP_PONG = 0xA
};

/* Close status codes used here (RFC 6455 §7.4.1). */
enum {
    PNB_WS_CLOSE_NORMAL = 1000,
    PNB_WS_CLOSE_GOING_AWAY = 1001,
    PNB_WS_CLOSE_PROTOCOL = 1002,
    PNB_WS_CLOSE_NO_STATUS = 1005,   /* never sent: a close frame without a code */
    PNB_WS_CLOSE_BAD_DATA = 1007,
    PNB_WS_CLOSE_POLICY = 1008,
    PNB_WS_CLOSE_TOO_BIG = 1009
};

#define PNB_WS_HEADER_MAX 10     /* a server frame's header: 2, 4 or 10 bytes */
#define PNB_WS_CONTROL_MAX 125   /* payload bytes of a control frame */

/* The header of one unmasked server frame (FIN set when fin) with a
 * payload of len bytes into out; returns its length: 2 for len <= 125,
 * 4 for len <= 65535, else 10. */
size_t pnb_ws_frame_header(uint8_t out[PNB_WS_HEADER_MAX], int opcode, int fin, uint64_t len);

/* A whole unfragmented server frame (header and payload) into out (cap
 * bytes).  Returns its length, or 0 when cap is too small. */
size_t pnb_ws_encode(uint8_t *out, size_t cap, int opcode, const void *payload, size_t len);

/* The payload of a close frame: the code (big-endian) and a reason cut to
 * fit 125 bytes (on a UTF-8 character boundary) into out.  Returns its
 * length. */
size_t pnb_ws_close_payload(uint8_t out[PNB_WS_CONTROL_MAX], int code, const char *reason);

/* ---- the decoder -------------------------------------------------------------- */

typedef enum pnb_ws_event {
    PNB_WS_NEED_MORE = 0,   /* every byte consumed; no event yet */
    PNB_WS_MESSAGE = 1,     /* a whole text or binary message: opcode, msg, msg_len */
    PNB_WS_PING = 2,        /* answer with a pong carrying ctrl[0..ctrl_len) */
    PNB_WS_PONG = 3,        /* ctrl holds its payload */
    PNB_WS_CLOSE = 4,       /* the peer's close: close_code (1005 when none), close_reason;
                             * answer with a close and end the connection */
    PNB_WS_ERROR = -1       /* a protocol error: close_code to send, error says why */
} pnb_ws_event;

typedef struct pnb_ws_decoder {
    /* Results, valid after the event that sets them until the next feed. */
    int opcode;                 /* PNB_WS_OP_TEXT or _BINARY for a message */
    const uint8_t *msg;         /* the message, in the caller's buffer */
    size_t msg_len;
    uint8_t ctrl[PNB_WS_CONTROL_MAX + 1]; /* a control payload (NUL after it) */
    size_t ctrl_len;
    int close_code;
    char close_reason[PNB_WS_CONTROL_MAX]; /* NUL-terminated */
    const char *error;          /* static text after PNB_WS_ERROR */
    uint64_t frames;            /* frames decoded so far */
    /* Private. */
    uint8_t *buf;
    size_t cap;
    size_t len;                 /* message bytes gathered */
    int msg_opcode;             /* opcode of the message being gathered, 0 = none */
    int state;
    uint8_t hdr[14];
    size_t hdr_len, hdr_need;
    int fin, fop;               /* the current frame's FIN and opcode */
    uint64_t flen, fgot;        /* its payload length and bytes read */
    uint8_t mask[4];
    int done;                   /* after a close or an error nothing more is read */
} pnb_ws_decoder;

/* Starts a decoder whose messages are gathered in buf (cap bytes, owned by
 * the caller and alive as long as d); a message over cap bytes is refused
 * with 1009. */
void pnb_ws_decoder_init(pnb_ws_decoder *d, uint8_t *buf, size_t cap);

/* Feeds bytes in whatever chunks the socket gave.  Returns at the first
 * event, with *consumed the bytes taken from data (all of them for
 * NEED_MORE); call again with the rest.  After CLOSE or ERROR every call
 * returns the same event and consumes everything (the bytes are moot). */
pnb_ws_event pnb_ws_decoder_feed(pnb_ws_decoder *d, const uint8_t *data, size_t len,
                                 size_t *consumed);

/* 1 when s[0..n) is well-formed UTF-8 (no overlongs, no surrogates, at
 * most U+10FFFF). */
int pnb_utf8_valid(const uint8_t *s, size_t n);

#endif
