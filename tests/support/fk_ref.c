#include "tests/support/fk_ref.h"

#include <math.h>
#include <string.h>

static void ref_axis_matrix(int axis, double deg, double m[3][3])
{
    double a = deg * 3.14159265358979323846 / 180.0, c = cos(a), s = sin(a);
    memset(m, 0, 9 * sizeof(double));
    if (axis == 0) {
        m[0][0] = 1; m[1][1] = c; m[1][2] = -s; m[2][1] = s; m[2][2] = c;
    } else if (axis == 1) {
        m[1][1] = 1; m[0][0] = c; m[0][2] = s; m[2][0] = -s; m[2][2] = c;
    } else {
        m[2][2] = 1; m[0][0] = c; m[0][1] = -s; m[1][0] = s; m[1][1] = c;
    }
}

static void ref_matmul(const double a[3][3], const double b[3][3], double out[3][3])
{
    double t[3][3];
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++)
            t[i][j] = a[i][0] * b[0][j] + a[i][1] * b[1][j] + a[i][2] * b[2][j];
    memcpy(out, t, sizeof t);
}

void ref_fk(const pnb_skeleton *s, const float *frame, double (*pos)[3],
                   double (*gm)[3][3])
{
    for (int i = 0; i < s->njoints; i++) {
        const pnb_joint *j = &s->joints[i];
        double t[3] = {j->offset[0], j->offset[1], j->offset[2]};
        double r[3][3] = {{1, 0, 0}, {0, 1, 0}, {0, 0, 1}};
        for (int c = 0; c < j->nch; c++) {
            int ch = j->ch[c];
            double v = (double)frame[j->ch_start + c];
            if (ch <= PNB_CH_ZPOS) {
                t[ch] = v;
            } else {
                double a[3][3];
                ref_axis_matrix(ch - PNB_CH_XROT, v, a);
                ref_matmul(r, a, r);
            }
        }
        if (j->parent < 0) {
            memcpy(pos[i], t, sizeof t);
            memcpy(gm[i], r, sizeof r);
        } else {
            const double(*p)[3] = gm[j->parent];
            for (int k = 0; k < 3; k++)
                pos[i][k] = pos[j->parent][k] + p[k][0] * t[0] + p[k][1] * t[1] + p[k][2] * t[2];
            ref_matmul(gm[j->parent], r, gm[i]);
        }
    }
}

void ref_local_matrix(const pnb_skeleton *s, double (*gm)[3][3], int j, double out[3][3])
{
    int par = s->joints[j].parent;
    for (int r = 0; r < 3; r++)
        for (int c = 0; c < 3; c++) {
            double sum = 0;
            for (int i = 0; i < 3; i++)
                sum += par < 0 ? (r == i) * gm[j][i][c] : gm[par][i][r] * gm[j][i][c];
            out[r][c] = sum;
        }
}

void ref_quat_matrix(double w, double x, double y, double z, double m[3][3])
{
    m[0][0] = 1 - 2 * (y * y + z * z);
    m[0][1] = 2 * (x * y - w * z);
    m[0][2] = 2 * (x * z + w * y);
    m[1][0] = 2 * (x * y + w * z);
    m[1][1] = 1 - 2 * (x * x + z * z);
    m[1][2] = 2 * (y * z - w * x);
    m[2][0] = 2 * (x * z - w * y);
    m[2][1] = 2 * (y * z + w * x);
    m[2][2] = 1 - 2 * (x * x + y * y);
}
