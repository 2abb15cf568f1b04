/* The OSC address space (src/proto/oscmap): addresses and their order,
 * Euler values as the frame's own, global positions against the tests'
 * independent FK, quaternions against the matrices of that FK, and the
 * name sanitiser. */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "src/proto/oscmap.h"
#include "tests/support/check.h"
#include "tests/support/fk_ref.h"
#include "tests/support/splice_fixture.h"

/* The largest entry of |A - B| for 3x3 matrices. */
static double mat_diff(const double a[3][3], const double b[3][3])
{
    double worst = 0;
    for (int r = 0; r < 3; r++)
        for (int c = 0; c < 3; c++)
            if (fabs(a[r][c] - b[r][c]) > worst) worst = fabs(a[r][c] - b[r][c]);
    return worst;
}

static void check_layout(pnb_layout layout)
{
    pnb_err err = {0};
    pnb_skeleton s;
    CHECK_INT(pnb_skeleton_builtin(&s, PNB_SKEL_PN, layout, &err), 0);
    pnb_oscmap eu, qu;
    CHECK_INT(pnb_oscmap_init(&eu, &s, "Avatar00", PNB_OSC_EULER, &err), 0);
    CHECK_INT(pnb_oscmap_init(&qu, &s, "Avatar00", PNB_OSC_QUAT, &err), 0);
    CHECK_INT(eu.nmsg, 1 + 2 * s.njoints);
    CHECK_INT(qu.nmsg, eu.nmsg);
    CHECK_STR(eu.frame_addr, "/pnbridge/Avatar00/frame");
    CHECK_STR(eu.msg[0].addr, "/pnbridge/Avatar00/root/pos");
    CHECK_STR(eu.msg[1].addr, "/pnbridge/Avatar00/Hips/rot");
    CHECK_STR(eu.msg[2].addr, "/pnbridge/Avatar00/Hips/pos");
    char want[128];
    int last = s.njoints - 1;
    snprintf(want, sizeof want, "/pnbridge/Avatar00/%s/pos", s.joints[last].name);
    CHECK_STR(eu.msg[eu.nmsg - 1].addr, want);
    for (int k = 1; k < eu.nmsg; k++) {
        CHECK_INT(eu.msg[k].bone, (k - 1) / 2);
        CHECK_INT(eu.msg[k].kind, k % 2 ? PNB_OSC_BONE_ROT : PNB_OSC_BONE_POS);
        CHECK_INT(eu.msg[k].n, 3);
        CHECK_INT(qu.msg[k].n, k % 2 ? 4 : 3);
    }

    float *frame = calloc((size_t)s.nchannels, sizeof *frame);
    double (*pos)[3] = malloc(sizeof *pos * (size_t)s.njoints);
    double (*gm)[3][3] = malloc(sizeof *gm * (size_t)s.njoints);
    double worst_rot = 0, worst_pos = 0, worst_q = 0, worst_norm = 0, worst_root = 0;
    int negative_w = 0;
    for (int f = 0; f < 100; f++) {
        sf_frame(&s, f * 11, 120, f % 5, frame);
        pnb_oscmap_frame(&eu, frame);
        pnb_oscmap_frame(&qu, frame);
        ref_fk(&s, frame, pos, gm);
        for (int c = 0; c < 3; c++)
            worst_root = fmax(worst_root, fabs(eu.msg[0].v[c] - frame[c]));
        for (int k = 1; k < eu.nmsg; k++) {
            const pnb_osc_msg *e = &eu.msg[k], *q = &qu.msg[k];
            const pnb_joint *j = &s.joints[e->bone];
            if (e->kind == PNB_OSC_BONE_POS) {
                for (int c = 0; c < 3; c++) {
                    worst_pos = fmax(worst_pos, fabs((double)e->v[c] - pos[e->bone][c]));
                    worst_pos = fmax(worst_pos, fabs((double)q->v[c] - pos[e->bone][c]));
                }
                continue;
            }
            /* The rotation channels are the last three of each joint. */
            for (int c = 0; c < 3; c++)
                worst_rot = fmax(worst_rot, fabs(e->v[c] - frame[j->ch_start + j->nch - 3 + c]));
            double local[3][3], qm[3][3];
            ref_local_matrix(&s, gm, e->bone, local);
            ref_quat_matrix(q->v[0], q->v[1], q->v[2], q->v[3], qm);
            worst_q = fmax(worst_q, mat_diff(local, qm));
            double norm = sqrt(q->v[0] * q->v[0] + q->v[1] * q->v[1] + q->v[2] * q->v[2] +
                               q->v[3] * q->v[3]);
            worst_norm = fmax(worst_norm, fabs(norm - 1));
            negative_w += q->v[0] < 0;
        }
    }
    printf("layout %d: rot %.3g deg, pos %.3g cm, quat %.3g, |q|-1 %.3g\n", (int)layout,
           worst_rot, worst_pos, worst_q, worst_norm);
    CHECK_NEAR(worst_root, 0, 0);
    CHECK_NEAR(worst_rot, 0, 0); /* the frame's own floats, copied */
    CHECK_NEAR(worst_pos, 0, 1e-4);
    CHECK_NEAR(worst_q, 0, 1e-6);
    CHECK_NEAR(worst_norm, 0, 1e-6);
    CHECK_INT(negative_w, 0);
    free(frame);
    free(pos);
    free(gm);
    pnb_oscmap_free(&eu);
    pnb_oscmap_free(&qu);
    pnb_skeleton_free(&s);
}

int main(void)
{
    check_layout(PNB_LAYOUT_NODISP);
    check_layout(PNB_LAYOUT_DISP);

    char out[64];
    CHECK_INT(pnb_osc_name("a b/c*d#e,f?g[h]i{j}", out, sizeof out), 20);
    CHECK_STR(out, "a_b_c_d_e_f_g_h_i_j_");
    CHECK_INT(pnb_osc_name("", out, sizeof out), 1);
    CHECK_STR(out, "_");
    CHECK_INT(pnb_osc_name("caf\xc3\xa9\t", out, sizeof out), 6);
    CHECK_STR(out, "caf___");
    CHECK_INT(pnb_osc_name("Avatar00", out, 4), 3);
    CHECK_STR(out, "Ava");

    /* A sanitised avatar name reaches every address. */
    pnb_err err = {0};
    pnb_skeleton s;
    pnb_oscmap m;
    CHECK_INT(pnb_skeleton_builtin(&s, PNB_SKEL_PN, PNB_LAYOUT_NODISP, &err), 0);
    CHECK_INT(pnb_oscmap_init(&m, &s, "my suit", PNB_OSC_EULER, &err), 0);
    CHECK_STR(m.msg[0].addr, "/pnbridge/my_suit/root/pos");
    CHECK_STR(m.frame_addr, "/pnbridge/my_suit/frame");
    pnb_oscmap_free(&m);
    pnb_oscmap_free(&m); /* safe on a zeroed map */
    pnb_skeleton_free(&s);
    return check_summary("test_oscmap");
}
