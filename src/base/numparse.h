/* Decimal numbers in text: a fast, correctly rounded reader (the same bits
 * as strtof/strtod) over buffers that are not NUL-terminated, and the
 * shortest writer whose output this reader turns back into the same bits.
 *
 * Accepted syntax: [+-]? digits [. digits?] ([eE] [+-]? digits)?, or
 * [+-]? . digits (exponent as before).  No hex, no "nan", no "inf", no
 * leading whitespace.  An 'e' that is not followed by exponent digits is not
 * consumed.  strtof/strtod are called only on text that matched this syntax,
 * in the "C" locale's decimal point convention (the process must not have
 * called setlocale with a locale whose decimal point is not '.').
 */
#ifndef PNB_NUMPARSE_H
#define PNB_NUMPARSE_H

#include <stddef.h>

/* Longest number at the start of [p, end): returns the bytes consumed (0 when
 * no number starts at p, or, improbably, when a number of more than 256
 * characters could not get a buffer).  *out is what strtof would give: a
 * value beyond FLT_MAX becomes +-inf (the caller decides), an underflow a
 * subnormal or +-0. */
size_t pnb_scan_f32(const char *p, const char *end, float *out);

/* As pnb_scan_f32 for double (what strtod would give). */
size_t pnb_scan_f64(const char *p, const char *end, double *out);

/* The shortest decimal that pnb_scan_f32 reads back as the same bits: the
 * fewest significant digits (6 to 9 for normal floats, trailing zeros
 * dropped; from 1 for subnormals), in fixed or exponent notation, whichever
 * is shorter ("100", "1e3", "0.05", "-2.5e-7"); -0.0 gives "-0".  Written
 * NUL-terminated into buf, whose cap must be at least PNB_FMT_MAX.  Returns
 * the length, or -1 for NaN or inf (which the reader refuses). */
#define PNB_FMT_MAX 32
int pnb_fmt_f32(char *buf, size_t cap, float v);

/* As pnb_fmt_f32 for double, through snprintf: the first of %.15g, %.16g
 * and %.17g that pnb_scan_f64 reads back as the same bits. */
int pnb_fmt_f64(char *buf, size_t cap, double v);

#endif
