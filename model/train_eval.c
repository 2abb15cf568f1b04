/* Validation MPJPE of the connector against plain interpolation, in cm, on
 * the validation clips (train.h).
 *
 * Every window is ctx + gap + ctx frames of a validation sequence.  The
 * connector's gap (and the Hermite fill of the features) is turned back
 * into positions the way the runtime will: the window's features, context
 * frames as recorded and gap frames predicted, are unstandardised and
 * integrated by pnb_features_to_positions from the hip position and
 * heading of the window's first frame.  The position baselines interpolate
 * the recorded joint positions directly between the last frame of X1 and
 * the first of X2, so they meet X2 exactly; the "pinned" figures give
 * the feature methods the same knowledge: their root is pinned to X2's
 * first frame by nn_pin_root before integrating.  The error of a gap frame is
 * the mean over the 21 joints of the distance to the recorded position;
 * the figure is the mean over all gap frames of all windows.
 */
#include "model/train.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "src/bvh/features.h"

#define NJ PNB_MODEL_NJOINTS
#define NJ3 (PNB_MODEL_NJOINTS * 3)

/* Sum over frames [f0, f0 + n) of the per-frame mean joint error. */
static double frame_errors(const float *a, const float *b, int n)
{
    double s = 0.0;
    for (int f = 0; f < n; f++) {
        double fe = 0.0;
        for (int j = 0; j < NJ; j++) {
            const float *p = a + (size_t)f * NJ3 + 3 * j, *q = b + (size_t)f * NJ3 + 3 * j;
            double dx = (double)p[0] - (double)q[0], dy = (double)p[1] - (double)q[1],
                   dz = (double)p[2] - (double)q[2];
            fe += sqrt(dx * dx + dy * dy + dz * dz);
        }
        s += fe / NJ;
    }
    return s;
}

void nn_pin_root(float *feat, int T, int f0, int f1, double leg, const double start_hip[3],
                 double start_heading, const double end_hip[3], double end_heading)
{
    if (f0 < 0 || f1 <= f0 || f1 >= T || !(leg > 0.0)) return;
    double n = (double)(f1 - f0);
    /* Yaw first: the heading at f1 is the sum of the yaw rates. */
    double th = start_heading;
    for (int t = 1; t <= f1; t++) th = pnb_wrap_angle(th + (double)feat[(size_t)t * NN_FEAT + 3]);
    double dth = pnb_wrap_angle(end_heading - th) / n;
    for (int t = f0 + 1; t <= f1; t++) feat[(size_t)t * NN_FEAT + 3] += (float)dth;
    /* Then the hip, integrated as pnb_features_to_positions does. */
    double h[3] = {start_hip[0], start_hip[1], start_hip[2]};
    th = start_heading;
    for (int t = 1; t <= f1; t++) {
        const float *f = feat + (size_t)t * NN_FEAT;
        th = pnb_wrap_angle(th + (double)f[3]);
        double c = cos(th), s = sin(th);
        h[0] += (c * (double)f[0] + s * (double)f[2]) * leg;
        h[1] += (double)f[1] * leg;
        h[2] += (-s * (double)f[0] + c * (double)f[2]) * leg;
    }
    double d[3] = {(end_hip[0] - h[0]) / n, (end_hip[1] - h[1]) / n, (end_hip[2] - h[2]) / n};
    th = start_heading;
    for (int t = 1; t <= f1; t++) {
        float *f = feat + (size_t)t * NN_FEAT;
        th = pnb_wrap_angle(th + (double)f[3]);
        if (t <= f0) continue;
        double c = cos(th), s = sin(th);
        f[0] += (float)((c * d[0] - s * d[2]) / leg);
        f[1] += (float)(d[1] / leg);
        f[2] += (float)((s * d[0] + c * d[2]) / leg);
    }
}

/* A window's features feat (Tw, 64), standardised, to positions (Tw, 21,
 * 3) from the start pose of the true positions truth (frame 0); with pin,
 * the root is first pinned to the truth's frame ctx + gap. */
static int integrate(const nn_dataset *ds, float *feat, int Tw, int ctx, int gap, double leg,
                     const float *truth, int pin, float *pos, pnb_err *err)
{
    nn_unstandardise(feat, Tw, NN_FEAT, ds->mean, ds->std);
    double hip[3] = {truth[0], truth[1], truth[2]};
    double heading = pnb_heading(truth, 0.0);
    if (pin) {
        const float *e = truth + (size_t)(ctx + gap) * NJ3;
        double ehip[3] = {e[0], e[1], e[2]};
        nn_pin_root(feat, Tw, ctx - 1, ctx + gap, leg, hip, heading, ehip, pnb_heading(e, 0.0));
    }
    return pnb_features_to_positions(feat, Tw, leg, hip, heading, pos, err);
}

int nn_eval_mpjpe(nn_connector *c, const nn_dataset *ds, int gap, int stride, nn_mpjpe *out,
                  pnb_err *err)
{
    memset(out, 0, sizeof *out);
    out->gap = gap;
    int ctx = c->cfg.context, Tw = 2 * ctx + gap;
    if (!ds->standardised) return pnb_err_set(err, "MPJPE: dataset is not standardised");
    if (gap < 1 || gap > c->cfg.max_gap)
        return pnb_err_set(err, "MPJPE: gap %d outside the model's 1..%d", gap, c->cfg.max_gap);
    for (int i = 0; i < ds->n_val; i++)
        if (!ds->val[i].pos) return pnb_err_set(err, "MPJPE: validation positions not kept");
    nn_winlist wl;
    int gaps[1] = {gap};
    if (nn_data_enum_windows(ds->val_len, ds->n_val, ctx, gaps, 1, stride, &wl, err) < 0)
        return pnb_err_prefix(err, "MPJPE at gap %d", gap);
    size_t nf = (size_t)Tw * NN_FEAT, np = (size_t)Tw * NJ3;
    float *feat = malloc(nf * sizeof *feat), *pos = malloc(np * sizeof *pos);
    float *z = malloc((size_t)gap * NN_FEAT * sizeof *z);
    float *zp = malloc((size_t)gap * NJ3 * sizeof *zp);
    int rc = 0;
    if (!feat || !pos || !z || !zp) {
        rc = pnb_err_set(err, "MPJPE: out of memory");
        goto done;
    }
    double sum[4] = {0, 0, 0, 0}, shp = 0.0, sl = 0.0;
    for (int k = 0; k < wl.n; k++) {
        const nn_seq *s = &ds->val[wl.seq[k]];
        const float *win = s->feat + (size_t)wl.start[k] * NN_FEAT;
        const float *truth = s->pos + (size_t)wl.start[k] * NJ3;
        const float *tgap = truth + (size_t)ctx * NJ3;
        /* The connector, then Hermite on the features; each integrated
         * from the start pose, free and pinned. */
        float root[4];
        int need = nn_connector_needs_root(c);
        if (need) nn_connector_root_target(c, win, gap, root);
        if (nn_connector_infer_pinned(c, win, win + (size_t)(ctx + gap) * NN_FEAT, gap,
                                      need ? root : NULL, z, err) < 0) {
            rc = -1;
            goto done;
        }
        for (int v = 0; v < 4; v++) {
            memcpy(feat, win, nf * sizeof *feat);
            if (v < 2) memcpy(feat + (size_t)ctx * NN_FEAT, z, (size_t)gap * NN_FEAT * sizeof *feat);
            else nn_hermite_fill(feat, ctx, gap, NN_FEAT);
            if (integrate(ds, feat, Tw, ctx, gap, s->leg, truth, v % 2, pos, err) < 0) {
                rc = -1;
                goto done;
            }
            sum[v] += frame_errors(pos + (size_t)ctx * NJ3, tgap, gap);
        }
        /* Hermite and linear on the recorded positions. */
        nn_hermite_gap(truth, truth + (size_t)(ctx + gap) * NJ3, ctx, gap, NJ3, zp);
        shp += frame_errors(zp, tgap, gap);
        const float *a = truth + (size_t)(ctx - 1) * NJ3, *b = truth + (size_t)(ctx + gap) * NJ3;
        for (int f = 0; f < gap; f++) {
            float t = (float)(f + 1) / (float)(gap + 1);
            for (int q = 0; q < NJ3; q++) zp[(size_t)f * NJ3 + q] = a[q] + t * (b[q] - a[q]);
        }
        sl += frame_errors(zp, tgap, gap);
    }
    double n = (double)wl.n * gap;
    out->windows = wl.n;
    out->connector_cm = sum[0] / n;
    out->connector_pinned_cm = sum[1] / n;
    out->hermite_cm = sum[2] / n;
    out->hermite_pinned_cm = sum[3] / n;
    out->hermite_pos_cm = shp / n;
    out->linear_cm = sl / n;
done:
    free(feat);
    free(pos);
    free(z);
    free(zp);
    nn_winlist_free(&wl);
    return rc;
}
