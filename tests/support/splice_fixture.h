/* Synthetic PN motion and kata libraries for the splice tests: smooth
 * sinusoidal takes on the built-in PN skeleton, written as BVH, and an
 * index.json over them.  Part of the pnbtest library (tests/support). */
#ifndef PNB_TESTS_SPLICE_FIXTURE_H
#define PNB_TESTS_SPLICE_FIXTURE_H

#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "src/bvh/bvh.h"
#include "src/bvh/jointmap.h"
#include "src/bvh/skeleton.h"

/* Fills frame f of a take with style `style` (different styles move
 * differently): small rotations on every joint, a walk of the hips. */
void sf_frame(const pnb_skeleton *s, int f, double rate, int style, float *v);

/* Writes a take of `frames` frames at `rate` to path; 0 or -1. */
int sf_write_take(const char *path, int frames, double rate, int style, pnb_layout layout);

/* A library in dir: clips "kata-a" (240 frames, style 1) and "kata-b"
 * (180 frames, style 2) at 120 fps, segment kata-a-part = frames [30, 200)
 * of kata-a, plus whatever extra JSON entries `extra` holds (may be "",
 * else starts with a comma). */
int sf_write_library(const char *dir, const char *extra);

/* Frame k of style `style` on s (sf_frame at 120 fps) as upstream sends
 * it: a current-header binary frame of avatar name with FrameIndex index,
 * into buf.  Its length, or -1 when cap is too small. */
long sf_encode_binary(const pnb_skeleton *s, const char *name, int k, int style,
                      uint32_t index, uint8_t *buf, size_t cap);

/* The folder pc_tmpdir()/tag, made, into dir, with the library above
 * written into it; 0 or -1. */
int sf_library_dir(const char *tag, char *dir, size_t cap);

/* Largest bone-length error of a frame on skeleton s (no position
 * channels below the root), cm. */
double sf_bone_error(const pnb_skeleton *s, const float *v);

/* Resolver for pnb_library_load: NAME -> $PNB_SOURCE_DIR/model/maps/NAME.json. */
int sf_resolve(void *user, const char *name, char *path, size_t cap, pnb_err *err);

/* The shipped model, $PNB_SOURCE_DIR/model/default.pnm, into path: 0, or
 * -1 with a SKIP line printed when it cannot be read (the test then skips). */
int sf_model_path(char *path, size_t cap);

/* The built-in PN skeleton (no displacement) and the pn joint map bound to
 * it; 0, or -1 with the reason in err. */
int sf_pn_map(pnb_skeleton *skel, pnb_jointmap *map, pnb_err *err);

#endif
