/* Resampling a (T, D) float sequence in time (rules in resample.h). */
#include "src/bvh/resample.h"

#include <limits.h>
#include <math.h>
#include <string.h>

#define FRAME_EPS 1e-9 /* input frames; below this a time is on a frame */

static int rate_ok(double r)
{
    return isfinite(r) && r > 0;
}

int pnb_resample_count(int T_in, double r_in, double r_out)
{
    if (T_in < 0 || !rate_ok(r_in) || !rate_ok(r_out)) return -1;
    if (T_in == 0) return 0;
    double last = floor((double)(T_in - 1) * r_out / r_in + FRAME_EPS);
    if (!(last < (double)INT_MAX)) return -1;
    return (int)last + 1;
}

void pnb_resample_at(const float *in, int T_in, int D, double s, pnb_interp method,
                     float *out)
{
    double last = (double)(T_in - 1);
    if (!(s > 0)) s = 0; /* also catches NaN */
    if (s > last) s = last;
    double fl = floor(s);
    int i = (int)fl;
    double u = s - fl;
    /* On a frame (or a hair past it, or a hair before the next): copy. */
    if (u < FRAME_EPS || i >= T_in - 1) {
        memcpy(out, in + (size_t)i * (size_t)D, (size_t)D * sizeof *out);
        return;
    }
    if (u > 1.0 - FRAME_EPS) {
        memcpy(out, in + (size_t)(i + 1) * (size_t)D, (size_t)D * sizeof *out);
        return;
    }
    const float *p1 = in + (size_t)i * (size_t)D;
    const float *p2 = p1 + D;
    if (method == PNB_INTERP_LINEAR) {
        for (int d = 0; d < D; d++)
            out[d] = (float)((double)p1[d] + u * ((double)p2[d] - (double)p1[d]));
        return;
    }
    /* Neighbours: the real ones, or past an end a point extrapolated
     * through the last three frames (the last two when there are only
     * two), which makes the end tangent a second-order one-sided
     * difference and keeps linear and quadratic motion exact. */
    const float *p0 = i > 0 ? p1 - D : NULL;
    const float *p3 = i + 2 < T_in ? p2 + D : NULL;
    const float *q0 = !p0 && T_in > 2 ? p2 + D : NULL; /* in[2] */
    const float *q3 = !p3 && T_in > 2 ? p1 - D : NULL; /* in[T_in - 3] */
    double u2 = u * u, u3 = u2 * u;
    for (int d = 0; d < D; d++) {
        double b = (double)p1[d], c = (double)p2[d];
        double a = p0 ? (double)p0[d]
                   : q0 ? 3.0 * b - 3.0 * c + (double)q0[d] : 2.0 * b - c;
        double e = p3 ? (double)p3[d]
                   : q3 ? 3.0 * c - 3.0 * b + (double)q3[d] : 2.0 * c - b;
        /* Catmull-Rom with tension 1/2, in its polynomial form. */
        double v = 0.5 * (2.0 * b + (c - a) * u + (2.0 * a - 5.0 * b + 4.0 * c - e) * u2 +
                          (3.0 * (b - c) + e - a) * u3);
        out[d] = (float)v;
    }
}

int pnb_resample(const float *in, int T_in, int D, double r_in, double r_out,
                 pnb_interp method, float *out, pnb_err *err)
{
    if (D <= 0) return pnb_err_set(err, "resample: %d values per frame", D);
    if (method != PNB_INTERP_LINEAR && method != PNB_INTERP_CUBIC)
        return pnb_err_set(err, "resample: unknown interpolation %d", (int)method);
    int n = pnb_resample_count(T_in, r_in, r_out);
    if (n < 0)
        return pnb_err_set(err, "resample: bad arguments (%d frames, %g fps to %g fps)", T_in,
                           r_in, r_out);
    double step = r_in / r_out; /* input frames per output frame */
    for (int k = 0; k < n; k++)
        pnb_resample_at(in, T_in, D, (double)k * step, method, out + (size_t)k * (size_t)D);
    return n;
}
