/* The WebSocket protocol core (src/proto/wsproto.c): SHA-1 and base64 vectors,
 * the RFC 6455 handshake example and refused handshakes, the encoder's
 * three length classes, and the client-frame decoder: masking, fragments,
 * control frames between fragments, ping, close codes, size caps, UTF-8,
 * and any split of the byte stream. */
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "src/proto/wsproto.h"
#include "tests/support/check.h"

static void hex(const uint8_t *d, size_t n, char *out)
{
    for (size_t i = 0; i < n; i++) snprintf(out + 2 * i, 3, "%02x", d[i]);
}

static void check_sha1(const void *data, size_t n, const char *want)
{
    uint8_t dg[20];
    char h[41];
    pnb_sha1(data, n, dg);
    hex(dg, 20, h);
    CHECK_STR(h, want);
}

static void test_sha1(void)
{
    /* FIPS 180 examples: one block, empty, two blocks, a million 'a'. */
    check_sha1("abc", 3, "a9993e364706816aba3e25717850c26c9cd0d89d");
    check_sha1("", 0, "da39a3ee5e6b4b0d3255bfef95601890afd80709");
    const char *m448 = "abcdbcdecdefdefgefghfghighijhijkijkljklmklmnlmnomnopnopq";
    check_sha1(m448, strlen(m448), "84983e441c3bd26ebaae4aa1f95129e5e54670f1");
    char *mil = malloc(1000000);
    memset(mil, 'a', 1000000);
    check_sha1(mil, 1000000, "34aa973cd4c4daa4f61eeb2bdbad27316534016f");
    free(mil);
    /* Lengths around the padding boundaries (55/56 bytes fit one block or
     * not); digests from Python's hashlib over the same bytes. */
    static const struct { size_t n; const char *want; } edge[] = {
        {55, "ddf57317ef34bfee3b6df83d359098930eb278bc"},
        {56, "a0d492bb0fc889d0eca3bc137066ab6f4f74f369"},
        {63, "c55856749bef509bdfe6bfebfc7bf4e793e82132"},
        {64, "bede92be29c3874e1b54ddc77988d606fc857a8e"},
        {65, "b05a80522b053d6dc7e0a517d0e70212c7dad11f"},
        {119, "504e27376a6e0f0dba8295b85cb25dc4dfa17d23"},
        {120, "82134b02fb3f702491be9bed581eeab59334acb2"}};
    uint8_t buf[128];
    for (size_t i = 0; i < sizeof buf; i++) buf[i] = (uint8_t)((i * 7 + 3) & 255);
    for (size_t i = 0; i < PNB_ARRAY_LEN(edge); i++) check_sha1(buf, edge[i].n, edge[i].want);
}

static void test_base64(void)
{
    /* RFC 4648 §10. */
    static const char *plain[] = {"", "f", "fo", "foo", "foob", "fooba", "foobar"};
    static const char *coded[] = {"", "Zg==", "Zm8=", "Zm9v", "Zm9vYg==", "Zm9vYmE=", "Zm9vYmFy"};
    for (size_t i = 0; i < PNB_ARRAY_LEN(plain); i++) {
        char out[16];
        size_t n = pnb_base64_encode((const uint8_t *)plain[i], strlen(plain[i]), out, sizeof out);
        CHECK_INT(n, strlen(coded[i]));
        CHECK_STR(out, coded[i]);
        uint8_t back[16];
        long m = pnb_base64_decode(coded[i], back, sizeof back);
        CHECK_INT(m, (long)strlen(plain[i]));
        CHECK(m >= 0 && memcmp(back, plain[i], (size_t)m) == 0);
    }
    char small[4];
    CHECK_INT(pnb_base64_encode((const uint8_t *)"foo", 3, small, sizeof small), 0);
    uint8_t b[32];
    static const char *bad[] = {"Zg=", "Z===", "Zh==", "Zm9=Zm9v", "Zm 9", "Zm9v\n", "@@@@"};
    for (size_t i = 0; i < PNB_ARRAY_LEN(bad); i++)
        CHECK_MSG(pnb_base64_decode(bad[i], b, sizeof b) == -1, "\"%s\" refused", bad[i]);
    CHECK_INT(pnb_base64_decode("Zm9vYmFy", b, 5), -1); /* does not fit */
}

/* Parses a request head; the request lives in *r. */
static int parse(pnb_httpreq *r, const char *head)
{
    pnb_httpreq_init(r, 0);
    size_t used = 0;
    return pnb_httpreq_feed(r, head, strlen(head), &used) == PNB_HTTP_COMPLETE;
}

#define GOOD_HEAD(extra)                                                         \
    "GET /ws HTTP/1.1\r\nHost: 127.0.0.1:7080\r\nUpgrade: websocket\r\n"        \
    "Connection: keep-alive, Upgrade\r\nSec-WebSocket-Version: 13\r\n" extra    \
    "\r\n"

static void test_handshake(void)
{
    char key[PNB_WS_ACCEPT_LEN + 1];
    pnb_ws_accept("dGhlIHNhbXBsZSBub25jZQ==", key);
    CHECK_STR(key, "s3pPLMBiTxaQ9kYGzzhZRbK+xOo=");

    static pnb_httpreq r;
    char out[256];
    const char *why = NULL;
    CHECK(parse(&r, GOOD_HEAD("Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n"
                              "Origin: http://127.0.0.1:7080\r\n")));
    int n = pnb_ws_handshake(&r, out, sizeof out, &why);
    CHECK(n > 0);
    CHECK_INT(n, (int)strlen(out));
    CHECK(strncmp(out, "HTTP/1.1 101 Switching Protocols\r\n", 34) == 0);
    CHECK(strstr(out, "\r\nSec-WebSocket-Accept: s3pPLMBiTxaQ9kYGzzhZRbK+xOo=\r\n") != NULL);
    CHECK(strstr(out, "\r\nUpgrade: websocket\r\n") != NULL);
    CHECK(n >= 4 && strcmp(out + n - 4, "\r\n\r\n") == 0);
    CHECK_INT(pnb_ws_handshake(&r, out, 40, &why), -1); /* too small a buffer */

    /* Each refusal names its reason. */
    static const struct { const char *head, *reason; } bad[] = {
        {"POST /ws HTTP/1.1\r\nHost: a\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
         "Sec-WebSocket-Version: 13\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n\r\n",
         "GET"},
        {"GET /ws HTTP/1.0\r\nHost: a\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
         "Sec-WebSocket-Version: 13\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n\r\n",
         "HTTP/1.1"},
        {"GET /ws HTTP/1.1\r\nHost: a\r\nConnection: Upgrade\r\n"
         "Sec-WebSocket-Version: 13\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n\r\n",
         "Upgrade: websocket"},
        {"GET /ws HTTP/1.1\r\nHost: a\r\nUpgrade: h2c\r\nConnection: Upgrade\r\n"
         "Sec-WebSocket-Version: 13\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n\r\n",
         "Upgrade: websocket"},
        {"GET /ws HTTP/1.1\r\nHost: a\r\nUpgrade: websocket\r\nConnection: keep-alive\r\n"
         "Sec-WebSocket-Version: 13\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n\r\n",
         "Connection: Upgrade"},
        {"GET /ws HTTP/1.1\r\nHost: a\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
         "Sec-WebSocket-Version: 8\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n\r\n",
         "Version"},
        {"GET /ws HTTP/1.1\r\nHost: a\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
         "Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n\r\n",
         "Version"},
        {GOOD_HEAD(""), "Key"},
        {GOOD_HEAD("Sec-WebSocket-Key: c2hvcnQ=\r\n"), "Key"},           /* 5 bytes */
        {GOOD_HEAD("Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ=!\r\n"), "Key"},
        {GOOD_HEAD("Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n"
                   "Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n"), "repeated"},
        {GOOD_HEAD("Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n"
                   "Origin: http://evil.example\r\n"), "Origin"},
    };
    for (size_t i = 0; i < PNB_ARRAY_LEN(bad); i++) {
        why = NULL;
        CHECK_MSG(parse(&r, bad[i].head), "bad head %zu parses as HTTP", i);
        CHECK_INT(pnb_ws_handshake(&r, out, sizeof out, &why), -1);
        CHECK_MSG(why && strstr(why, bad[i].reason), "bad head %zu: reason \"%s\" lacks \"%s\"",
                  i, why ? why : "(null)", bad[i].reason);
    }
}

/* A masked client frame, as a browser sends it, into out; returns its size. */
static size_t client_frame(uint8_t *out, int fin, int op, const uint8_t *p, size_t n,
                           uint32_t seed)
{
    size_t at = 0;
    out[at++] = (uint8_t)((fin ? 0x80 : 0) | op);
    if (n <= 125) {
        out[at++] = (uint8_t)(0x80 | n);
    } else if (n <= 0xFFFF) {
        out[at++] = 0x80 | 126;
        out[at++] = (uint8_t)(n >> 8);
        out[at++] = (uint8_t)n;
    } else {
        out[at++] = 0x80 | 127;
        for (int i = 0; i < 8; i++) out[at++] = (uint8_t)((uint64_t)n >> (56 - 8 * i));
    }
    uint8_t mask[4] = {(uint8_t)(seed >> 24), (uint8_t)(seed >> 16), (uint8_t)(seed >> 8),
                       (uint8_t)seed};
    memcpy(out + at, mask, 4);
    at += 4;
    for (size_t i = 0; i < n; i++) out[at + i] = p[i] ^ mask[i & 3];
    return at + n;
}

/* Feeds everything; returns the first event (or NEED_MORE), *used bytes. */
static pnb_ws_event feed_all(pnb_ws_decoder *d, const uint8_t *b, size_t n, size_t *used)
{
    return pnb_ws_decoder_feed(d, b, n, used);
}

static void test_lengths(void)
{
    static const size_t lens[] = {0, 1, 125, 126, 127, 65535, 65536, 70001};
    static const size_t hdr[] = {2, 2, 2, 4, 4, 4, 10, 10};
    size_t cap = 70001 + 16;
    uint8_t *payload = malloc(cap), *frame = malloc(cap), *msgbuf = malloc(cap);
    for (size_t i = 0; i < cap; i++) payload[i] = (uint8_t)(i * 31 + 7);
    for (size_t k = 0; k < PNB_ARRAY_LEN(lens); k++) {
        size_t n = lens[k];
        /* The server's encoder: header class and bytes. */
        size_t fl = pnb_ws_encode(frame, cap, PNB_WS_OP_BINARY, payload, n);
        CHECK_INT(fl, n + hdr[k]);
        CHECK_INT(frame[0], 0x82);
        CHECK_INT(frame[1] & 0x80, 0); /* server frames are not masked */
        uint64_t got = frame[1] & 0x7F;
        if (got == 126) got = (uint64_t)frame[2] << 8 | frame[3];
        else if (got == 127) {
            got = 0;
            for (int i = 0; i < 8; i++) got = got << 8 | frame[2 + i];
        }
        CHECK_INT(got, n);
        CHECK(memcmp(frame + hdr[k], payload, n) == 0);
        CHECK_INT(pnb_ws_encode(frame, n + hdr[k] - 1, PNB_WS_OP_BINARY, payload, n), 0);
        /* The decoder, given the same length from a client. */
        size_t cl = client_frame(frame, 1, PNB_WS_OP_BINARY, payload, n, 0x11223344u + (uint32_t)k);
        CHECK_INT(cl, n + hdr[k] + 4);
        pnb_ws_decoder d;
        pnb_ws_decoder_init(&d, msgbuf, cap);
        size_t used = 0;
        CHECK_INT(feed_all(&d, frame, cl, &used), PNB_WS_MESSAGE);
        CHECK_INT(used, cl);
        CHECK_INT(d.opcode, PNB_WS_OP_BINARY);
        CHECK_INT(d.msg_len, n);
        CHECK(n == 0 || memcmp(d.msg, payload, n) == 0);
    }
    uint8_t h[PNB_WS_HEADER_MAX];
    CHECK_INT(pnb_ws_frame_header(h, PNB_WS_OP_TEXT, 0, 5), 2);
    CHECK_INT(h[0], 0x01); /* not FIN: a first fragment */
    free(payload);
    free(frame);
    free(msgbuf);
}

static void test_decoder(void)
{
    uint8_t buf[1024];
    pnb_ws_decoder d;
    size_t used;
    /* RFC 6455 §5.7: a masked "Hello", and the unmasked one refused. */
    static const uint8_t masked[] = {0x81, 0x85, 0x37, 0xfa, 0x21, 0x3d, 0x7f, 0x9f, 0x4d, 0x51, 0x58};
    static const uint8_t plain[] = {0x81, 0x05, 0x48, 0x65, 0x6c, 0x6c, 0x6f};
    pnb_ws_decoder_init(&d, buf, sizeof buf);
    CHECK_INT(feed_all(&d, masked, sizeof masked, &used), PNB_WS_MESSAGE);
    CHECK_INT(d.opcode, PNB_WS_OP_TEXT);
    CHECK(d.msg_len == 5 && memcmp(d.msg, "Hello", 5) == 0);
    pnb_ws_decoder_init(&d, buf, sizeof buf);
    CHECK_INT(feed_all(&d, plain, sizeof plain, &used), PNB_WS_ERROR);
    CHECK_INT(d.close_code, 1002);
    CHECK(d.error && strstr(d.error, "masked"));
    CHECK_INT(feed_all(&d, masked, sizeof masked, &used), PNB_WS_ERROR); /* stays failed */

    /* A fragmented text message with a ping between its fragments, fed one
     * byte at a time and then all at once. */
    uint8_t s[512];
    size_t n = 0;
    n += client_frame(s + n, 0, PNB_WS_OP_TEXT, (const uint8_t *)"Hel", 3, 1);
    n += client_frame(s + n, 1, PNB_WS_OP_PING, (const uint8_t *)"p1", 2, 2);
    n += client_frame(s + n, 0, PNB_WS_OP_CONT, (const uint8_t *)"", 0, 3);
    n += client_frame(s + n, 1, PNB_WS_OP_CONT, (const uint8_t *)"lo \xc3\xa9", 5, 4);
    n += client_frame(s + n, 1, PNB_WS_OP_PONG, (const uint8_t *)"", 0, 5);
    n += client_frame(s + n, 1, PNB_WS_OP_CLOSE, (const uint8_t *)"\x03\xe8" "bye", 5, 6);
    for (int mode = 0; mode < 2; mode++) {
        pnb_ws_decoder_init(&d, buf, sizeof buf);
        int events[8], nev = 0;
        char text[32] = "", ping[PNB_WS_CONTROL_MAX + 1] = "";
        size_t at = 0;
        while (at < n && nev < 8) {
            size_t chunk = mode == 0 ? 1 : n - at;
            pnb_ws_event ev = pnb_ws_decoder_feed(&d, s + at, chunk, &used);
            at += used;
            if (ev == PNB_WS_NEED_MORE) continue;
            events[nev++] = ev;
            if (ev == PNB_WS_MESSAGE) snprintf(text, sizeof text, "%.*s", (int)d.msg_len, d.msg);
            if (ev == PNB_WS_PING) snprintf(ping, sizeof ping, "%s", (const char *)d.ctrl);
            if (ev == PNB_WS_CLOSE || ev == PNB_WS_ERROR) break;
        }
        CHECK_INT(nev, 4);
        CHECK_INT(events[0], PNB_WS_PING);
        CHECK_STR(ping, "p1");
        CHECK_INT(events[1], PNB_WS_MESSAGE);
        CHECK_STR(text, "Hello \xc3\xa9");
        CHECK_INT(events[2], PNB_WS_PONG);
        CHECK_INT(events[3], PNB_WS_CLOSE);
        CHECK_INT(d.close_code, 1000);
        CHECK_STR(d.close_reason, "bye");
        CHECK_INT(at, n);
        CHECK_INT(d.frames, 6);
    }
    /* A close without a code is 1005; later bytes are ignored. */
    pnb_ws_decoder_init(&d, buf, sizeof buf);
    n = client_frame(s, 1, PNB_WS_OP_CLOSE, NULL, 0, 9);
    CHECK_INT(feed_all(&d, s, n, &used), PNB_WS_CLOSE);
    CHECK_INT(d.close_code, 1005);
    CHECK_INT(feed_all(&d, masked, sizeof masked, &used), PNB_WS_CLOSE);
    CHECK_INT(used, sizeof masked);
}

/* One frame (or a sequence) that must be refused with code and reason. */
static void refuse(const uint8_t *b, size_t n, size_t cap, int code, const char *reason)
{
    static uint8_t buf[4096];
    pnb_ws_decoder d;
    size_t used;
    pnb_ws_decoder_init(&d, buf, cap);
    pnb_ws_event ev = PNB_WS_NEED_MORE;
    size_t at = 0;
    while (at < n) {
        ev = pnb_ws_decoder_feed(&d, b + at, n - at, &used);
        at += used;
        if (ev == PNB_WS_ERROR || ev == PNB_WS_CLOSE) break;
    }
    CHECK_MSG(ev == PNB_WS_ERROR, "wanted an error (%s), got event %d", reason, (int)ev);
    CHECK_INT(d.close_code, code);
    CHECK_MSG(d.error && strstr(d.error, reason), "reason \"%s\" lacks \"%s\"",
              d.error ? d.error : "(null)", reason);
}

static void test_refusals(void)
{
    uint8_t s[4096], big[2000];
    size_t n;
    memset(big, 'x', sizeof big);
    n = client_frame(s, 1, PNB_WS_OP_TEXT, (const uint8_t *)"a", 1, 7);
    s[0] |= 0x40; /* RSV1 without an extension */
    refuse(s, n, 1024, 1002, "reserved");
    n = client_frame(s, 1, 0x3, (const uint8_t *)"a", 1, 7);
    refuse(s, n, 1024, 1002, "opcode");
    n = client_frame(s, 1, 0xB, (const uint8_t *)"a", 1, 7);
    refuse(s, n, 1024, 1002, "opcode");
    n = client_frame(s, 1, PNB_WS_OP_CONT, (const uint8_t *)"a", 1, 7);
    refuse(s, n, 1024, 1002, "continuation");
    n = client_frame(s, 0, PNB_WS_OP_TEXT, (const uint8_t *)"a", 1, 7);
    n += client_frame(s + n, 1, PNB_WS_OP_TEXT, (const uint8_t *)"b", 1, 8);
    refuse(s, n, 1024, 1002, "inside");
    n = client_frame(s, 0, PNB_WS_OP_PING, (const uint8_t *)"a", 1, 7);
    refuse(s, n, 1024, 1002, "fragmented control");
    n = client_frame(s, 1, PNB_WS_OP_PING, big, 126, 7);
    refuse(s, n, 1024, 1002, "125");
    n = client_frame(s, 1, PNB_WS_OP_CLOSE, (const uint8_t *)"\x03", 1, 7);
    refuse(s, n, 1024, 1002, "1 byte");
    n = client_frame(s, 1, PNB_WS_OP_CLOSE, (const uint8_t *)"\x03\xed", 2, 7); /* 1005 */
    refuse(s, n, 1024, 1002, "code");
    n = client_frame(s, 1, PNB_WS_OP_CLOSE, (const uint8_t *)"\x03\xe7", 2, 7); /* 999 */
    refuse(s, n, 1024, 1002, "code");
    n = client_frame(s, 1, PNB_WS_OP_CLOSE, (const uint8_t *)"\x03\xe8\xff", 3, 7);
    refuse(s, n, 1024, 1007, "UTF-8");
    n = client_frame(s, 1, PNB_WS_OP_TEXT, (const uint8_t *)"\xc0\xaf", 2, 7); /* overlong */
    refuse(s, n, 1024, 1007, "UTF-8");
    n = client_frame(s, 1, PNB_WS_OP_TEXT, (const uint8_t *)"\xed\xa0\x80", 3, 7); /* surrogate */
    refuse(s, n, 1024, 1007, "UTF-8");
    /* Over the cap: refused from the header alone, before the payload. */
    n = client_frame(s, 1, PNB_WS_OP_BINARY, big, sizeof big, 7);
    refuse(s, 14, 1024, 1009, "too big");
    refuse(s, n, 1024, 1009, "too big");
    /* Fragments that add up past the cap. */
    n = client_frame(s, 0, PNB_WS_OP_BINARY, big, 600, 7);
    n += client_frame(s + n, 1, PNB_WS_OP_CONT, big, 600, 8);
    refuse(s, n, 1024, 1009, "too big");
    /* A 64-bit length with its top bit set. */
    static const uint8_t huge[] = {0x82, 0xFF, 0x80, 0, 0, 0, 0, 0, 0, 0, 1, 2, 3, 4};
    refuse(huge, sizeof huge, 1024, 1002, "2^63");
    /* Binary data need not be UTF-8. */
    static uint8_t buf[64];
    pnb_ws_decoder d;
    size_t used;
    pnb_ws_decoder_init(&d, buf, sizeof buf);
    n = client_frame(s, 1, PNB_WS_OP_BINARY, (const uint8_t *)"\xff\xfe", 2, 7);
    CHECK_INT(pnb_ws_decoder_feed(&d, s, n, &used), PNB_WS_MESSAGE);
    /* Exactly the cap is fine. */
    pnb_ws_decoder_init(&d, buf, sizeof buf);
    n = client_frame(s, 1, PNB_WS_OP_BINARY, big, sizeof buf, 7);
    CHECK_INT(pnb_ws_decoder_feed(&d, s, n, &used), PNB_WS_MESSAGE);
    CHECK_INT(d.msg_len, sizeof buf);
}

static void test_utf8_and_close(void)
{
    CHECK(pnb_utf8_valid((const uint8_t *)"", 0));
    CHECK(pnb_utf8_valid((const uint8_t *)"men-uchi \xe9\x9d\xa2 \xf0\x9f\xa5\x8b", 17));
    CHECK(!pnb_utf8_valid((const uint8_t *)"\xe9\x9d", 2));          /* cut short */
    CHECK(!pnb_utf8_valid((const uint8_t *)"\xf4\x90\x80\x80", 4));  /* over U+10FFFF */
    CHECK(!pnb_utf8_valid((const uint8_t *)"\x80", 1));
    uint8_t p[PNB_WS_CONTROL_MAX];
    CHECK_INT(pnb_ws_close_payload(p, 1001, "going away"), 12);
    CHECK(p[0] == 0x03 && p[1] == 0xe9 && memcmp(p + 2, "going away", 10) == 0);
    CHECK_INT(pnb_ws_close_payload(p, 1000, NULL), 2);
    /* A long reason is cut to 123 bytes, never inside a character: 61
     * two-byte characters fill 122 bytes; the 62nd would straddle. */
    char lng[256] = "";
    for (int i = 0; i < 70; i++) strcat(lng, "\xc3\xa9");
    size_t n = pnb_ws_close_payload(p, 1000, lng);
    CHECK_INT(n, 2 + 122);
    CHECK(pnb_utf8_valid(p + 2, n - 2));
}

/* A deterministic generator for the random tests. */
static uint32_t rnd_state = 6455u;
static uint32_t rnd(void)
{
    rnd_state = rnd_state * 1664525u + 1013904223u;
    return rnd_state >> 8;
}

/* Random valid streams (messages cut in fragments, pings between them),
 * fed in random chunks, decode to exactly what was sent; random garbage
 * never makes the decoder read or write out of bounds (ASan watches) and
 * always ends in NEED_MORE or one error. */
static void test_random(void)
{
    static uint8_t stream[1 << 16], buf[2048], sent[64][600];
    static size_t sent_len[64];
    static int sent_op[64];
    for (int round = 0; round < 200; round++) {
        size_t n = 0;
        int nmsg = 0, npings = 0;
        while (nmsg < 20 && n < sizeof stream - 4000) {
            int op = rnd() % 2 ? PNB_WS_OP_TEXT : PNB_WS_OP_BINARY;
            size_t len = rnd() % 600, done = 0;
            for (size_t i = 0; i < len; i++)
                sent[nmsg][i] = op == PNB_WS_OP_TEXT ? (uint8_t)(' ' + rnd() % 90) : (uint8_t)rnd();
            sent_len[nmsg] = len;
            sent_op[nmsg] = op;
            int first = 1;
            do {
                size_t part = len - done ? 1 + rnd() % (len - done) : 0;
                int fin = done + part == len;
                n += client_frame(stream + n, fin, first ? op : PNB_WS_OP_CONT, sent[nmsg] + done,
                                  part, rnd());
                done += part;
                first = 0;
                if (!fin && rnd() % 3 == 0) {
                    n += client_frame(stream + n, 1, PNB_WS_OP_PING, (const uint8_t *)"x", 1, rnd());
                    npings++;
                }
            } while (done < len);
            nmsg++;
        }
        pnb_ws_decoder d;
        pnb_ws_decoder_init(&d, buf, sizeof buf);
        int got = 0, pings = 0, same = 1, errors = 0;
        size_t at = 0;
        while (at < n) {
            size_t chunk = 1 + rnd() % 700, used = 0;
            if (chunk > n - at) chunk = n - at;
            size_t cat = 0;
            while (cat < chunk) {
                pnb_ws_event ev = pnb_ws_decoder_feed(&d, stream + at + cat, chunk - cat, &used);
                if (used > chunk - cat) same = 0;
                cat += used;
                if (ev == PNB_WS_MESSAGE) {
                    if (got >= nmsg || d.opcode != sent_op[got] || d.msg_len != sent_len[got] ||
                        memcmp(d.msg, sent[got], d.msg_len) != 0)
                        same = 0;
                    got++;
                } else if (ev == PNB_WS_PING) {
                    pings++;
                } else if (ev != PNB_WS_NEED_MORE) {
                    errors++;
                    break;
                }
            }
            at += chunk;
            if (errors) break;
        }
        CHECK_MSG(same && got == nmsg && pings == npings && errors == 0,
                  "round %d: %d/%d messages, %d/%d pings, %d errors", round, got, nmsg, pings,
                  npings, errors);
    }
    int stuck = -1;
    for (int round = 0; round < 2000 && stuck < 0; round++) {
        size_t n = 1 + rnd() % 300;
        for (size_t i = 0; i < n; i++) stream[i] = (uint8_t)rnd();
        if (round % 2) stream[1] |= 0x80; /* masked, so it gets past the first check */
        pnb_ws_decoder d;
        pnb_ws_decoder_init(&d, buf, 64 + rnd() % 256);
        size_t at = 0;
        int guard = 0;
        while (at < n && guard++ < 1000) {
            size_t used = 0, chunk = 1 + rnd() % 40;
            if (chunk > n - at) chunk = n - at;
            pnb_ws_event ev = pnb_ws_decoder_feed(&d, stream + at, chunk, &used);
            if (used > chunk || (used == 0 && ev == PNB_WS_NEED_MORE)) stuck = round;
            at += used;
            if (ev == PNB_WS_ERROR || ev == PNB_WS_CLOSE) break;
        }
        if (guard >= 1000) stuck = round;
    }
    CHECK_MSG(stuck < 0, "garbage round %d: the decoder made no progress", stuck);
}

int main(void)
{
    test_sha1();
    test_base64();
    test_handshake();
    test_lengths();
    test_decoder();
    test_refusals();
    test_utf8_and_close();
    test_random();
    return check_summary("test_wsproto");
}
