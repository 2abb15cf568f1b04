/* The training skeleton's proportions and the retarget (retarget.h). */
#include "model/retarget.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "src/bvh/features.h"

const char *nn_skeleton_check(const nn_skeleton *s)
{
    if (s->bones[0] != 0.0) return "the hip's bone is not 0";
    for (int j = 1; j < PNB_MODEL_NJOINTS; j++)
        if (!isfinite(s->bones[j]) || s->bones[j] < 0.0 || s->bones[j] > 4.0)
            return "a bone is not finite within 0 .. 4 leg lengths";
    static const int leg[4] = {PNB_MJ_RIGHT_LEG, PNB_MJ_RIGHT_FOOT, PNB_MJ_LEFT_LEG,
                               PNB_MJ_LEFT_FOOT};
    for (int i = 0; i < 4; i++)
        if (!(s->bones[leg[i]] > 0.0)) return "a leg bone is 0";
    return NULL;
}

double nn_skeleton_distance(const nn_skeleton_set *set, const double bones[PNB_MODEL_NJOINTS])
{
    double best = -1.0;
    for (int k = 0; k < set->n; k++) {
        double d2 = 0.0;
        for (int j = 1; j < PNB_MODEL_NJOINTS; j++) {
            double d = bones[j] - set->s[k].bones[j];
            d2 += d * d;
        }
        double d = sqrt(d2);
        if (best < 0.0 || d < best) best = d;
    }
    return best;
}

int nn_skeleton_of_pose(const float *pose, double out[PNB_MODEL_NJOINTS])
{
    double leg = pnb_leg_length(pose);
    if (!(leg > 1e-6) || !isfinite(leg)) return -1;
    pnb_model_bone_lengths(pose, out);
    for (int j = 1; j < PNB_MODEL_NJOINTS; j++) out[j] /= leg;
    return 0;
}

static int cmp_double(const void *a, const void *b)
{
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

int nn_skeleton_median(double (*per)[PNB_MODEL_NJOINTS], int n, nn_skeleton *out, pnb_err *err)
{
    if (n < 1) return pnb_err_set(err, "skeleton: no clip to measure");
    double *col = malloc((size_t)n * sizeof *col);
    if (!col) return pnb_err_set(err, "skeleton: out of memory");
    memset(out, 0, sizeof *out);
    for (int j = 1; j < PNB_MODEL_NJOINTS; j++) {
        for (int i = 0; i < n; i++) col[i] = per[i][j];
        qsort(col, (size_t)n, sizeof *col, cmp_double);
        out->bones[j] = n % 2 ? col[n / 2] : 0.5 * (col[n / 2 - 1] + col[n / 2]);
    }
    free(col);
    out->clips = n;
    return 0;
}

void nn_skeleton_apply(const float *src, float *dst, int T, const double len[PNB_MODEL_NJOINTS])
{
    for (int f = 0; f < T; f++) {
        /* A copy of the source pose, so that dst may be src: each bone's
         * direction is read from the pose as it was. */
        float p[PNB_MODEL_NJOINTS * 3];
        memcpy(p, src + (size_t)f * PNB_MODEL_NJOINTS * 3, sizeof p);
        float *q = dst + (size_t)f * PNB_MODEL_NJOINTS * 3;
        q[0] = p[0], q[1] = p[1], q[2] = p[2];
        /* Parents come before their children in the model's joint order. */
        for (int j = 1; j < PNB_MODEL_NJOINTS; j++) {
            int a = pnb_model_joint_parent(j);
            double d[3], n = 0.0;
            for (int c = 0; c < 3; c++) {
                d[c] = (double)p[3 * j + c] - (double)p[3 * a + c];
                n += d[c] * d[c];
            }
            n = sqrt(n);
            double s = n > 1e-9 ? len[j] / n : 1.0;
            for (int c = 0; c < 3; c++) q[3 * j + c] = (float)((double)q[3 * a + c] + s * d[c]);
        }
    }
}
