/* Poses: frame <-> pose round trips, FK agreement with pnb_fk, blending,
 * turning the root, and the swing fit onto model positions. */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "src/bvh/jointmap.h"
#include "src/bvh/pose.h"
#include "tests/support/check.h"
#include "tests/support/splice_fixture.h"

static double angle_diff(double a, double b)
{
    return fabs(fmod(a - b + 540.0, 360.0) - 180.0);
}

/* Largest angle (degrees) between matching model bones of two position sets. */
static double bone_dir_error(const float *a, const float *b)
{
    double worst = 0;
    for (int m = 1; m < PNB_MODEL_NJOINTS; m++) {
        int p = pnb_model_joint_parent(m);
        pnb_vec3 u = {a[3 * m] - a[3 * p], a[3 * m + 1] - a[3 * p + 1], a[3 * m + 2] - a[3 * p + 2]};
        pnb_vec3 v = {b[3 * m] - b[3 * p], b[3 * m + 1] - b[3 * p + 1], b[3 * m + 2] - b[3 * p + 2]};
        double c = pnb_vec3_dot(pnb_vec3_normalize(u), pnb_vec3_normalize(v));
        double d = acos(c > 1 ? 1 : c < -1 ? -1 : c) * 180 / M_PI;
        if (d > worst) worst = d;
    }
    return worst;
}

int main(void)
{
    pnb_err err = {0};
    char mp[1024];
    CHECK_INT(sf_resolve(NULL, "pn", mp, sizeof mp, &err), 0);
    for (int layout = 0; layout < 2; layout++) {
        pnb_skeleton s;
        CHECK_INT(pnb_skeleton_builtin(&s, PNB_SKEL_PN, (pnb_layout)layout, &err), 0);
        pnb_jointmap map;
        CHECK_INT(pnb_jointmap_load_bound(mp, &s, &map, &err), 0);
        pnb_pose p, q, r;
        pnb_pose_work w;
        CHECK_INT(pnb_pose_alloc(&p, s.njoints, &err), 0);
        CHECK_INT(pnb_pose_alloc(&q, s.njoints, &err), 0);
        CHECK_INT(pnb_pose_alloc(&r, s.njoints, &err), 0);
        CHECK_INT(pnb_pose_work_alloc(&w, s.njoints, &err), 0);
        float *a = calloc((size_t)s.nchannels, sizeof *a), *b = calloc((size_t)s.nchannels, sizeof *b);
        pnb_vec3 g1[64], g2[64];
        pnb_quat r1[64], r2[64];
        double worst_rt = 0, worst_fk = 0, worst_dir = 0, worst_self = 0;
        for (int f = 0; f < 200; f++) {
            sf_frame(&s, f * 7, 120, f % 5, a);
            pnb_pose_read(&s, a, &p);
            pnb_pose_write(&s, &p, b);
            for (int c = 0; c < s.nchannels; c++) {
                double d = s.joints[0].nch > 0 && c < 3 ? fabs(a[c] - b[c]) : angle_diff(a[c], b[c]);
                if (d > worst_rt) worst_rt = d;
            }
            pnb_fk(&s, a, g1, r1);
            pnb_pose_fk(&s, &p, g2, r2);
            for (int j = 0; j < s.njoints; j++) {
                double d = pnb_vec3_norm(pnb_vec3_sub(g1[j], g2[j]));
                if (d > worst_fk) worst_fk = d;
            }
            /* Fitting a pose to its own positions changes nothing that matters. */
            float own[63], fitted[63], target[63];
            pnb_pose_model(&s, &map, &p, &w, own);
            pnb_pose_copy(&q, &p);
            pnb_pose_fit(&s, &map, &q, own, &w);
            pnb_pose_model(&s, &map, &q, &w, fitted);
            for (int k = 0; k < 63; k++)
                if (fabs(own[k] - fitted[k]) > worst_self) worst_self = fabs(own[k] - fitted[k]);
            /* Fitting another style's pose onto these positions points every
             * model bone the same way. */
            sf_frame(&s, f * 3 + 11, 120, (f + 2) % 5, b);
            pnb_pose_read(&s, b, &r);
            pnb_pose_model(&s, &map, &p, &w, target);
            pnb_pose_fit(&s, &map, &r, target, &w);
            pnb_pose_model(&s, &map, &r, &w, fitted);
            double dd = bone_dir_error(target, fitted);
            if (dd > worst_dir) worst_dir = dd;
            CHECK(sf_bone_error(&s, b) < 1e-3 || layout == 1);
        }
        printf("layout %d: round trip %.1e, FK %.1e cm, self-fit %.1e cm, bone directions %.2e deg\n",
               layout, worst_rt, worst_fk, worst_self, worst_dir);
        CHECK(worst_rt < 2e-3);
        CHECK(worst_fk < 1e-3);
        CHECK(worst_self < 1e-2);
        CHECK(worst_dir < 0.5);
        /* Blend: the ends are the poses; turn: a quarter turn about +Y. */
        sf_frame(&s, 10, 120, 1, a);
        sf_frame(&s, 90, 120, 3, b);
        pnb_pose_read(&s, a, &p);
        pnb_pose_read(&s, b, &q);
        pnb_pose_blend(&p, &q, 0, &r);
        CHECK(pnb_quat_angle(r.q[5], p.q[5]) < 1e-9);
        pnb_pose_blend(&p, &q, 1, &r);
        CHECK(pnb_quat_angle(r.q[5], q.q[5]) < 1e-9);
        CHECK_NEAR(r.t[0].y, q.t[0].y, 1e-9);
        pnb_pose_copy(&r, &p);
        pnb_vec3 from = p.t[0], to = {100, 0, -50};
        pnb_pose_turn(&r, M_PI / 2, from, to);
        CHECK_NEAR(r.t[0].x, 100, 1e-9);
        CHECK_NEAR(r.t[0].z, -50, 1e-9);
        CHECK_NEAR(r.t[0].y, p.t[0].y, 1e-12);
        pnb_pose_fk(&s, &p, g1, r1);
        pnb_pose_fk(&s, &r, g2, r2);
        /* A joint's offset from the root turns by 90 degrees about Y. */
        pnb_vec3 d1 = pnb_vec3_sub(g1[10], g1[0]), d2 = pnb_vec3_sub(g2[10], g2[0]);
        CHECK_NEAR(d2.x, d1.z, 1e-6);
        CHECK_NEAR(d2.z, -d1.x, 1e-6);
        CHECK_NEAR(d2.y, d1.y, 1e-6);
        /* Rotation vectors. */
        pnb_quat qq = pnb_quat_axis_angle((pnb_vec3){1, 2, 3}, 1.3);
        CHECK(pnb_quat_angle(pnb_quat_exp(pnb_quat_log(qq)), qq) < 1e-12);
        CHECK_NEAR(pnb_vec3_norm(pnb_quat_log(qq)), 1.3, 1e-12);
        free(a);
        free(b);
        pnb_pose_free(&p);
        pnb_pose_free(&q);
        pnb_pose_free(&r);
        pnb_pose_work_free(&w);
        pnb_skeleton_free(&s);
    }
    CHECK(pnb_pose_alloc(&(pnb_pose){0}, 0, &err) != 0);
    return check_summary("pose");
}
