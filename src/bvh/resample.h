/* Resampling motion between a stream's rate and the model's (30 fps by
 * default, DESIGN §4): a (T, D) sequence of floats, typically positions
 * (T, 21 * 3) in cm, from rate r_in to rate r_out.
 *
 * Time: input frame i is at i / r_in seconds and output frame k at
 * k / r_out, so both start at the first input frame.  Output frame count
 * rule: every output time inside the input's span [0, (T_in - 1) / r_in]
 * is produced, and nothing is extrapolated:
 *     T_out = floor((T_in - 1) * r_out / r_in + 1e-9) + 1   (T_in >= 1),
 *     T_out = 0                                              (T_in == 0).
 * So 121 frames at 120 fps give 31 at 30 fps, and those 31 give back 121;
 * 120 frames at 120 fps give 30 (the last 3 input frames fall after the
 * last output time 29/30 s).  The 1e-9 absorbs rounding when the span is an
 * exact number of output frames.
 *
 * Interpolation, per value independently, in double:
 * - PNB_INTERP_LINEAR: between the two neighbouring input frames;
 * - PNB_INTERP_CUBIC: uniform Catmull-Rom through the four neighbours,
 *   C1-continuous, exact at input frames and for motion that is linear or
 *   quadratic in time.  Past either end the missing neighbour is
 *   extrapolated through the last three frames (p[-1] = 3 p[0] - 3 p[1] +
 *   p[2]; through two when there are only two), so the end intervals are as
 *   accurate as the inner ones.
 * An output time that falls on an input frame (up to 1e-9 frames) copies it
 * bit for bit, so r_out == r_in is the identity.  There is no anti-alias
 * filter: body motion lies well below 15 Hz, the Nyquist rate of 30 fps.
 */
#ifndef PNB_RESAMPLE_H
#define PNB_RESAMPLE_H

#include "src/base/common.h"

typedef enum pnb_interp {
    PNB_INTERP_LINEAR = 0,
    PNB_INTERP_CUBIC = 1   /* Catmull-Rom; the default for motion */
} pnb_interp;

#define PNB_MODEL_RATE 30.0 /* fps, the model's default rate */

/* Output frame count for T_in input frames (rule above), or -1 for
 * T_in < 0, rates that are not positive and finite, or a count past
 * INT_MAX. */
int pnb_resample_count(int T_in, double r_in, double r_out);

/* Resamples in (T_in, D) at r_in fps to out (pnb_resample_count(...), D)
 * at r_out fps; both caller owned and not overlapping.  Returns the output
 * frame count, or -1 with err set for bad arguments. */
int pnb_resample(const float *in, int T_in, int D, double r_in, double r_out,
                 pnb_interp method, float *out, pnb_err *err);

/* One frame at fractional input frame s (clamped to [0, T_in - 1]) into
 * out (D), caller owned; T_in >= 1.  This is what pnb_resample does for
 * each output frame, for callers that sample at their own times (a live
 * stream, a clip played at a matched phase). */
void pnb_resample_at(const float *in, int T_in, int D, double s, pnb_interp method,
                     float *out);

#endif
