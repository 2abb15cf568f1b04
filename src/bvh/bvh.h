/* BVH files: reading any hierarchy and motion, and writing them back so that
 * a second read gives the same skeleton and bit-identical float32 values.
 *
 * What the reader accepts: one ROOT; JOINT and End Site (or End site)
 * blocks; OFFSET then CHANNELS with 0 to 6 distinct channels in any order
 * (0 is a fixed joint, but a hierarchy with no channel at all is refused);
 * names of one token, at most 63 bytes, unique; then MOTION, Frames: N
 * (leading zeros and padding allowed), Frame Time: T (T >= 0, 0 only for a
 * single frame), and one line of exactly nchannels values per frame.  Tokens
 * are separated by spaces, tabs, CR or LF; blank lines may appear anywhere;
 * keywords are case-sensitive.  Numbers are decimal with an optional
 * exponent; nan, inf, hex and values beyond float range are refused.
 */
#ifndef PNB_BVH_H
#define PNB_BVH_H

#include <stdio.h>

#include "src/base/common.h"
#include "src/base/numparse.h"
#include "src/bvh/skeleton.h"

typedef struct pnb_bvh_opts {
    /* Keep the complete frames present whatever Frames: says (fewer or
     * more), and drop a partial frame on the last line when no LF ends it:
     * what a recorder that was killed leaves behind. */
    int lenient;
    /* When lenient reading kept a different number of frames than Frames:
     * says, or dropped a partial one, a one-line warning lands here
     * (warning[0] == 0 otherwise, and always after a strict read). */
    char warning[PNB_ERR_MAX];
} pnb_bvh_opts;

/* The true rate for a written Frame Time: 1 / r for a standard rate r (24,
 * 25, 30, 50, 60, 90, 100, 120), or 1 / r rounded to 1 to 9
 * significant digits, or cut to 2 to 9 (0.008, 0.0083, 0.00833333 ->
 * 120; 0.017, 0.0167, 0.0166 -> 60; 0.033, 0.0333333 -> 30), gives r; the
 * fewest digits decide, an exact 1 / r first (0.04 is 25, not 24).
 * Anything else gives 1 / frame_time; 0 for frame_time <= 0 or not finite. */
double pnb_true_rate(double frame_time);

/* Parses a whole BVH held in memory: data need not be NUL-terminated and
 * nothing past len is read.  name is used in messages only.  On success out
 * is filled (the caller frees it with pnb_motion_free; values is NULL for 0
 * frames); on failure out is left zeroed and err reads
 * "NAME:LINE:COLUMN: what was expected" (1-based, columns in bytes, a tab
 * counting one).  opts may be NULL (strict). */
int pnb_bvh_parse(const char *data, size_t len, const char *name, pnb_motion *out,
                  pnb_bvh_opts *opts, pnb_err *err);

/* Reads a file (path "-" is stdin, named "<stdin>" in messages) and parses
 * it as pnb_bvh_parse does; out as there. */
int pnb_bvh_read(const char *path, pnb_motion *out, pnb_bvh_opts *opts, pnb_err *err);

/* Writes the HIERARCHY section for s, tab-indented with LF line ends, after
 * checking that the reader would take it back (valid, depth-first, names
 * without spaces, finite offsets, some channels).  Offsets are printed with
 * the shortest of %.15g..%.17g that reads back exactly. */
int pnb_bvh_write_hierarchy(FILE *f, const pnb_skeleton *s, pnb_err *err);

/* Formats one frame of values as text ("v0 v1 ... vN\n", shortest decimal
 * that reads back bit-identical as float32, see pnb_fmt_f32) into buf of
 * size cap; returns the length written (excluding the NUL), or -1 if it did
 * not fit or a value is NaN or inf.  n * (PNB_FMT_MAX + 1) + 2 always fits. */
int pnb_bvh_format_frame(char *buf, size_t cap, const float *values, int n);

/* Writes a whole motion.  Frame Time is 1 / rate with 8 decimals ("%.8f":
 * 120 fps writes 0.00833333, 24 fps 0.04166667), which pnb_true_rate maps
 * back to the same rate; a rate that would not survive that is written as
 * the shortest exact 1 / rate.  Rate 0 writes frame_time as it is. */
int pnb_bvh_write(FILE *f, const pnb_motion *m, pnb_err *err);
/* As pnb_bvh_write into a file created at path ("-" is stdout).  A failed
 * write can leave a partial file behind. */
int pnb_bvh_write_file(const char *path, const pnb_motion *m, pnb_err *err);

#endif
