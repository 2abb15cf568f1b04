/* Feet planted in both contexts kept planted through the gap
 * (model/contact.h). */
#include "model/contact.h"

#include <math.h>

#include "src/bvh/jointmap.h"

#define NJ3 (PNB_MODEL_NJOINTS * 3)

static double dist3(const float *a, const float *b)
{
    double x = (double)a[0] - (double)b[0], y = (double)a[1] - (double)b[1];
    double z = (double)a[2] - (double)b[2];
    return sqrt(x * x + y * y + z * z);
}

/* 1 when joint j is planted over frames f0 - 1 and f0 of P. */
static int planted(const float *P, int f0, int j, double rate, double leg, double floor_y)
{
    const float *a = P + (size_t)f0 * NJ3 + 3 * j, *b = a - NJ3;
    return dist3(a, b) * rate < NN_CONTACT_SPEED * leg
           && (double)a[1] - floor_y < NN_CONTACT_HEIGHT * leg;
}

/* Moves the foot F of the leg A (thigh root) - K (knee) - F to T and
 * places the knee again, keeping |A K| and |K F| and the side K was on.
 * A target out of the leg's reach still gets the foot (the knee then on
 * the line A T, the bones stretched in proportion): the foot on its spot
 * is the point of the step. */
static void two_bone(const float *A, float *K, float *F, const double T[3])
{
    double l1 = dist3(A, K), l2 = dist3(K, F), d[3], k[3];
    for (int c = 0; c < 3; c++) d[c] = T[c] - (double)A[c], k[c] = (double)K[c] - (double)A[c];
    double r = sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2]);
    for (int c = 0; c < 3; c++) F[c] = (float)T[c];
    if (!(r > 1e-6) || !(l1 > 1e-6) || !(l2 > 1e-6)) return;
    double u[3] = {d[0] / r, d[1] / r, d[2] / r};
    /* The knee's side: its offset from the line A T, perpendicular. */
    double dk = k[0] * u[0] + k[1] * u[1] + k[2] * u[2], p[3];
    for (int c = 0; c < 3; c++) p[c] = k[c] - dk * u[c];
    double pn = sqrt(p[0] * p[0] + p[1] * p[1] + p[2] * p[2]), x, h = 0.0;
    if (r >= l1 + l2 || !(pn > 1e-9)) {
        x = r * l1 / (l1 + l2);
    } else {
        double rc = fmax(r, fabs(l1 - l2) + 1e-6);
        x = (l1 * l1 - l2 * l2 + rc * rc) / (2.0 * rc);
        h = l1 * l1 > x * x ? sqrt(l1 * l1 - x * x) : 0.0;
    }
    for (int c = 0; c < 3; c++)
        K[c] = (float)((double)A[c] + x * u[c] + (h > 0.0 ? h * p[c] / pn : 0.0));
}

int nn_contact_pin(const float *P1, const float *P2, int ctx, double rate, double leg, float *Pz,
                   int nz)
{
    static const int leg_joints[2][3] = {
        {PNB_MJ_RIGHT_UP_LEG, PNB_MJ_RIGHT_LEG, PNB_MJ_RIGHT_FOOT},
        {PNB_MJ_LEFT_UP_LEG, PNB_MJ_LEFT_LEG, PNB_MJ_LEFT_FOOT},
    };
    double floor_y = INFINITY;
    for (int f = 0; f < ctx; f++)
        for (int s = 0; s < 2; s++) {
            int j = leg_joints[s][2];
            floor_y = fmin(floor_y, (double)P1[(size_t)f * NJ3 + 3 * j + 1]);
            floor_y = fmin(floor_y, (double)P2[(size_t)f * NJ3 + 3 * j + 1]);
        }
    int pinned = 0;
    for (int s = 0; s < 2; s++) {
        int j = leg_joints[s][2];
        const float *a = P1 + (size_t)(ctx - 1) * NJ3 + 3 * j, *b = P2 + 3 * j;
        if (!planted(P1, ctx - 1, j, rate, leg, floor_y) || !planted(P2, 1, j, rate, leg, floor_y)
            || dist3(a, b) > NN_CONTACT_SPOT * leg)
            continue;
        for (int f = 0; f < nz; f++) {
            double t = (double)(f + 1) / (double)(nz + 1), w = t * t * (3.0 - 2.0 * t), T[3];
            for (int c = 0; c < 3; c++) T[c] = (double)a[c] + w * ((double)b[c] - (double)a[c]);
            float *P = Pz + (size_t)f * NJ3;
            two_bone(P + 3 * leg_joints[s][0], P + 3 * leg_joints[s][1], P + 3 * j, T);
        }
        pinned |= 1 << s;
    }
    return pinned;
}
