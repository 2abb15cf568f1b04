/* Shared by the Axis codec tests: a seeded generator, realistic frames,
 * streams built from them (with varied terminators and optional garbage,
 * recording each frame's raw span) and a chunked decode that compares every
 * frame with what was encoded.  Failures inside are counted by
 * tests/support/check.h. */
#ifndef PNB_TESTS_AXIS_FIXTURE_H
#define PNB_TESTS_AXIS_FIXTURE_H

#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "src/axis/axis.h"
#include "tests/support/check.h"

/* A seeded generator (splitmix64): the next value of state *s, and a value
 * in [lo, hi], both ends included. */
uint64_t rng_next(uint64_t *s);
size_t rng_range(uint64_t *s, size_t lo, size_t hi);

/* A value as Axis prints it: cm for positions, degrees for angles, with 2..6
 * decimals. */
float realistic_value(uint64_t *s, int is_pos);

/* ---- expected frames and stream building ------------------------------ */

typedef struct tframe {
    pnb_axis_format fmt;
    uint32_t idx;
    char name[PNB_AXIS_NAME_MAX];
    int disp, ref, n, decimals;
    uint32_t fi;             /* FrameIndex written (current binary) */
    float v[360];            /* what was encoded */
    float expect[360];       /* what decoding must give (text: the printed value) */
    size_t off, len;         /* raw span in the stream */
} tframe;

/* A frame of format fmt for one of three avatars, with realistic values
 * and, for text, the values decoding must give. */
void fill_frame(tframe *t, uint64_t *s, pnb_axis_format fmt, int disp, int ref);

/* The codec's view of t; its values point into t. */
pnb_axis_frame as_frame(const tframe *t);

/* Random garbage with no whitespace or NUL (so every byte counts as
 * skipped).  Before a text frame build_stream ends it with a separator, as
 * an IDX may be any word and garbage would glue onto it. */
size_t make_garbage(uint64_t *s, uint8_t *o, size_t maxlen);

/* Encodes frames into out with varied terminators and optional garbage in
 * between; records each frame's raw span.  Returns the stream length. */
size_t build_stream(tframe *fr, int nf, uint8_t *out, size_t cap, uint64_t *s, int garbage,
                    uint64_t *garbage_bytes);

/* ---- decoding with a chunker and comparing --------------------------- */

typedef struct run_result {
    int frames, mismatches;
    char first_bad[200];
} run_result;

/* Compares decoded frame k with what was encoded (t) and its raw bytes
 * with stream; the first difference is noted in r. */
void compare_frame(run_result *r, const pnb_axis_frame *f, const tframe *t,
                   const uint8_t *stream, int k);

/* chunk == 0: random sizes 1..4000 from seed; else fixed size.  Each chunk
 * is copied into its own allocation of exactly its size, scribbled over and
 * freed once drained, so a decoder that read past a chunk (AddressSanitizer
 * builds) or kept a pointer into an old one would be caught. */
run_result decode_stream(pnb_axis_decoder *d, const uint8_t *stream, size_t n, size_t chunk,
                         uint64_t seed, const tframe *exp, int nexp);

/* A decoder with the default options (a failed CHECK and NULL when it
 * cannot be made); the caller destroys it. */
pnb_axis_decoder *new_decoder(void);

#define CHECK_RUN(r, nexp, label)                                                 \
    do {                                                                          \
        CHECK_MSG((r).frames == (nexp), "%s: %d frames, expected %d", label,      \
                  (r).frames, (int)(nexp));                                       \
        CHECK_MSG((r).mismatches == 0, "%s: %d mismatches, first %s", label,      \
                  (r).mismatches, (r).first_bad);                                 \
    } while (0)

#endif
