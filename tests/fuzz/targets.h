/* Fuzz entry points, shared by the libFuzzer mains (tests/fuzz/run.sh) and
 * the CTest regression test (tests/test_fuzz_regress.c), which runs every
 * file of tests/fuzz/regress/<target>/ and tests/fuzz/corpus/<target>/
 * through the same function.
 *
 * Each fuzz_<target> takes any bytes, never fails on bad input (parsers
 * are expected to refuse it with an error), and abort()s when an
 * invariant the header of the code under test promises is broken, so that
 * both libFuzzer and CTest see it.  Returns 0.
 */
#ifndef PNB_TESTS_FUZZ_TARGETS_H
#define PNB_TESTS_FUZZ_TARGETS_H

#include <stddef.h>
#include <stdint.h>

/* pnb_bvh_parse, strict and lenient; a parsed motion is written back and
 * must read back identically. */
int fuzz_bvh(const uint8_t *data, size_t size);
/* The Axis wire decoder.  Byte 0: options (header mode, default counts,
 * buffer cap, pull or callback style); byte 1: seed of the chunk sizes;
 * the rest is the stream, fed in chunks of 0..~300 bytes. */
int fuzz_axis(const uint8_t *data, size_t size);
/* pnb_ctl_lines + pnb_ctl_session_line with fake ops.  Byte 0: options
 * (token or none, line cap, bit 7 an ops table with library and reload);
 * byte 1: chunk seed; the rest the stream. */
int fuzz_ctl(const uint8_t *data, size_t size);
/* pnb_httpreq_feed.  Byte 0: head cap; byte 1: chunk seed; the rest the
 * request.  After COMPLETE the rest is parsed again as a pipelined request. */
int fuzz_http(const uint8_t *data, size_t size);
/* nn_model_load.  Bytes 0-1: length L of the sidecar JSON (LE u16); byte
 * 2: bit 0 recomputes the .pnm checksums (so the fuzzer gets past them),
 * bit 1 loads without the sidecar; then L bytes of JSON, then the .pnm.
 * Both are written to files in a private temporary directory (under
 * $PNB_TEST_TMP, $TMPDIR or /tmp), removed at exit. */
int fuzz_model(const uint8_t *data, size_t size);
/* pnb_ws_decoder_feed (src/proto/wsproto.h).  Byte 0: bit 0 set, a 4096-byte
 * message buffer (net/ws.c's), else one of byte 0 >> 1 (0..127) bytes;
 * byte 1: chunk seed; the rest is the client's byte stream.  Chunked,
 * whole and an independent reference parse must give the same events. */
int fuzz_ws(const uint8_t *data, size_t size);
/* pnb_nats_url_parse, _display, _server and pnb_nats_token.  Byte 0: the
 * token buffer's size (2..81); the rest, cut at its first NUL, is both the
 * address and the avatar name.  The token is [A-Za-z0-9_-], 1..63 bytes;
 * a parsed address's display does not depend on its password, and its
 * server reads back as the same server. */
int fuzz_natsurl(const uint8_t *data, size_t size);
/* pnb_library_load of the input as index.json, in a private temporary
 * folder that holds two tiny clips (a.bvh, 4 frames at 120 fps, and b.bvh,
 * 6 frames at 60 fps); an accepted library gets a segment added by
 * pnb_libedit_add and must load again with its segments unchanged. */
int fuzz_library(const uint8_t *data, size_t size);

/* The UDP frame path: datagrams (cut by the chunk seed of byte 1) pushed
 * into one decoder; each frame made into a text and a binary datagram
 * (src/axis/datagram.h) must decode alone to the same frame.  Byte 0:
 * decoder options as fuzz_axis's low 4 bits; bit 7 a 96-byte datagram. */
int fuzz_udp(const uint8_t *data, size_t size);

/* The console's /api/ step (src/proto/apireq.h).  Byte 0: bit 0 a control
 * ops table with library and reload; byte 1: chunk seed of the head; the
 * rest an HTTP request, its body the Content-Length bytes after the head.
 * A line made for /api/NAME is one JSON object, the body's members then
 * "cmd": NAME, framed by the control channel as one line and answered. */
int fuzz_api(const uint8_t *data, size_t size);

/* The table of targets, for the regression test and the mains. */
typedef int (*fuzz_fn)(const uint8_t *data, size_t size);
typedef struct fuzz_target {
    const char *name;
    fuzz_fn fn;
} fuzz_target;
extern const fuzz_target fuzz_targets[];
extern const size_t fuzz_target_count;

#endif
