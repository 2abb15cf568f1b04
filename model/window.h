/* Windows of feature frames, the glue between the feature sequences that
 * training and the runtime hold and the two networks.
 *
 * Layouts.  Feature sequences are frame-major, (T, C) with C = 64: one
 * frame's 64 features are contiguous (src/bvh/features.h).  The networks work
 * channel-major, (B, C, T) (model/nn.h).  nn_pack_window moves a window
 * across; nothing here allocates.
 *
 * A connector window is 2*ctx + nz frames of real motion: X1 (ctx frames),
 * the true middle T (nz frames) and X2 (ctx frames).  Training code cuts
 * them out of standardised sequences by pointer: window b is simply
 * seq + start_b * 64 with length 2*ctx + nz_b.
 *
 * Standardisation.  Every feature channel c is mapped to (x - mean_c) /
 * std_c with statistics over the training set, which the model file's
 * sidecar keeps (model/checkpoint.h).  It is affine per channel, so cubic
 * Hermite interpolation commutes with it: filling a gap before or after
 * standardising gives the same result up to rounding.
 */
#ifndef PNB_MODEL_WINDOW_H
#define PNB_MODEL_WINDOW_H

#include <stddef.h>
#include <stdint.h>

#include "model/nn.h"
#include "src/base/common.h"

#define NN_FEAT 64 /* feature channels, = PNB_FEATURES */

/* Reverses the order of T frames of n floats each, in place: the motion
 * played backwards (the training copies of --reverse, model/dataset.c, and
 * the runtime's backwards views, model/infer.c). */
void nn_reverse_frames(float *p, int T, int n);

/* ---- cubic Hermite gap filling ------------------------------------------ */

/* The smoothstep S(x) = 3 x^2 - 2 x^3 on [0, 1]: 0 and 1 at the ends with
 * zero slope there.  The runtime's root pin hands out its correction by
 * it (model/infer.c), the pinned root drift loss follows that
 * (model/connector.c), and dead blending cross-fades by it (model/eval.c). */
static inline double nn_smoothstep(double x)
{
    return (3.0 - 2.0 * x) * x * x;
}

/* The baseline and the connector's starting point: fills z (nz, C) with the
 * cubic Hermite curve from p0 = x1's last frame to p1 = x2's first frame,
 * per channel, with end tangents the one-frame differences v0 = x1[ctx-1] -
 * x1[ctx-2] and v1 = x2[1] - x2[0] (zero when ctx < 2).  Gap frame i (0 ..
 * nz-1) sits at s = (i + 1) / (nz + 1) of the D = nz + 1 frame steps from
 * p0 to p1, so the tangents are scaled by D:
 *   z_i = h00(s) p0 + h10(s) D v0 + h01(s) p1 + h11(s) D v1.
 * The joined X1, Z, X2 is then C1-continuous at both joins for motion that
 * is locally cubic.  x1 (ctx, C), x2 (ctx, C), z (nz, C): frame-major, all
 * caller owned; z may not overlap x1 or x2.  ctx >= 1, nz >= 0. */
void nn_hermite_gap(const float *x1, const float *x2, int ctx, int nz, int C,
                    float *z);

/* ---- jerk-penalised smoothing of a gap --------------------------------- */

/* Doubles of scratch nn_jerk_smooth needs for n gap frames of C channels. */
#define NN_JERK_SCRATCH(n, C) ((size_t)(n) * (size_t)(n) + (size_t)(n) * (size_t)(C) + (size_t)(n))

/* Smooths the n gap frames z (n, C), frame-major, in place: with y the z
 * given and x = [before, z, after] the joined curve (before: the 3 frames
 * just before the gap, (3, C), the last one next to it; after: the 3 just
 * after, (3, C), the first one next to it), z becomes the minimiser of
 *     sum_i |z_i - y_i|^2 + lam sum_f |D3 x_f|^2
 * where D3 x_f = x_{f+3} - 3 x_{f+2} + 3 x_{f+1} - x_f runs over the n + 3
 * third differences of x that touch a gap frame.  Each channel is solved
 * on its own, all with one Cholesky factor of the n x n matrix I + lam
 * A^T A (symmetric, at least I, so always positive definite).  lam = 0
 * leaves z as given; as lam grows z tends to the gap's least-jerk curve
 * between the two sides (a quadratic through all six context frames, when
 * they lie on one, is kept exactly at any lam).  n >= 1; scratch holds
 * NN_JERK_SCRATCH(n, C) doubles, caller owned; nothing allocates. */
void nn_jerk_smooth(float *z, const float *before, const float *after, int n, int C,
                    double lam, double *scratch);

/* The same fill in place on one whole window win (2*ctx + nz, C),
 * frame-major: overwrites frames [ctx, ctx + nz). */
void nn_hermite_fill(float *win, int ctx, int nz, int C);

/* As nn_hermite_fill for a channel-major window x (C, ld), frames
 * [0, 2*ctx + nz) of each channel row of length ld; used on the
 * connector's canvas. */
void nn_hermite_fill_cm(float *x, int ld, int ctx, int nz, int C);

/* ---- layout --------------------------------------------------------------- */

/* dst (C, Tc) channel-major = src (T, C) frame-major transposed, with
 * frames [T, Tc) of every channel set to 0.  T <= Tc.  Caller owned. */
void nn_pack_window(float *dst, const float *src, int T, int C, int Tc);

/* dst (T, C) frame-major = frames [t0, t0 + T) of src (C, Tc)
 * channel-major, the inverse of nn_pack_window. */
void nn_unpack_window(float *dst, const float *src, int t0, int T, int C, int Tc);

/* ---- sampling windows ------------------------------------------------------ */

/* A uniform integer in [0, n), n >= 1, from one draw of rng. */
uint32_t nn_rng_below(nn_rng *rng, uint32_t n);

/* Picks a window of T frames uniformly among all windows of all sequences:
 * seq[i] (len[i], C) frame-major, caller owned, i < n.  Every start frame
 * of every sequence is equally likely, so long clips give more windows.
 * Returns a pointer to the window's first frame inside seq[], or NULL when
 * no sequence has T frames. */
const float *nn_window_pick(const float *const *seq, const int *len, int n, int C, int T,
                            nn_rng *rng);

/* Fills a connector batch: for b < B, nz[b] uniform in [min_gap, max_gap]
 * and win[b] a window of 2*ctx + nz[b] frames picked by nn_window_pick.
 * The same rng state gives the same batch, so a validation set is a fixed
 * seed.  Returns 0, or -1 when no sequence is long enough. */
int nn_sample_connector_batch(const float *const *seq, const int *len, int n, int ctx,
                              int min_gap, int max_gap, int B, const float **win, int *nz,
                              nn_rng *rng, pnb_err *err);

/* ---- standardisation ------------------------------------------------------ */

/* std below this is raised to it, so a channel that never moves in the
 * training data is not blown up into noise (features are in leg lengths
 * and radians per frame, see src/bvh/features.h). */
#define NN_STD_FLOOR 1e-3f

/* Running per-channel sums over any number of (T, C) sequences, in double.
 * Plain value, nothing to free; zero it (or nn_stats_init) to start. */
typedef struct nn_stats {
    int C;                /* channels, <= NN_FEAT */
    double n;             /* frames seen */
    double sum[NN_FEAT];
    double sumsq[NN_FEAT];
} nn_stats;

/* Empties s for sequences of C channels (1..NN_FEAT). */
void nn_stats_init(nn_stats *s, int C);
/* Adds the T frames of feat (T, s->C). */
void nn_stats_add(nn_stats *s, const float *feat, int T);
/* Writes mean (C) and std (C), the population standard deviation raised to
 * at least std_floor (e.g. NN_STD_FLOOR).  Returns 0, or -1 when no frame
 * was added or a sum is not finite. */
int nn_stats_finish(const nn_stats *s, float std_floor, float *mean, float *std,
                    pnb_err *err);

/* feat (T, C) := (feat - mean) / std, in place; std must be > 0. */
void nn_standardise(float *feat, int T, int C, const float *mean, const float *std);
/* feat (T, C) := feat * std + mean, in place, the inverse. */
void nn_unstandardise(float *feat, int T, int C, const float *mean, const float *std);

#endif
