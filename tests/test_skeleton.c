/* Built-in skeletons, layouts, recognition, and FK against an independent
 * matrix implementation. */
#include <stdint.h>

#include "src/bvh/skeleton.h"
#include "tests/support/check.h"
#include "tests/support/fk_ref.h"

static const char *pn_order[59] = {
    "Hips", "RightUpLeg", "RightLeg", "RightFoot", "LeftUpLeg", "LeftLeg", "LeftFoot",
    "Spine", "Spine1", "Spine2", "Spine3", "Neck", "Head",
    "RightShoulder", "RightArm", "RightForeArm", "RightHand",
    "RightHandThumb1", "RightHandThumb2", "RightHandThumb3",
    "RightInHandIndex", "RightHandIndex1", "RightHandIndex2", "RightHandIndex3",
    "RightInHandMiddle", "RightHandMiddle1", "RightHandMiddle2", "RightHandMiddle3",
    "RightInHandRing", "RightHandRing1", "RightHandRing2", "RightHandRing3",
    "RightInHandPinky", "RightHandPinky1", "RightHandPinky2", "RightHandPinky3",
    "LeftShoulder", "LeftArm", "LeftForeArm", "LeftHand",
    "LeftHandThumb1", "LeftHandThumb2", "LeftHandThumb3",
    "LeftInHandIndex", "LeftHandIndex1", "LeftHandIndex2", "LeftHandIndex3",
    "LeftInHandMiddle", "LeftHandMiddle1", "LeftHandMiddle2", "LeftHandMiddle3",
    "LeftInHandRing", "LeftHandRing1", "LeftHandRing2", "LeftHandRing3",
    "LeftInHandPinky", "LeftHandPinky1", "LeftHandPinky2", "LeftHandPinky3",
};

static uint64_t rng_state = 0x9e3779b97f4a7c15ULL;
static double rnd(double lo, double hi)
{
    rng_state ^= rng_state << 13;
    rng_state ^= rng_state >> 7;
    rng_state ^= rng_state << 17;
    return lo + (hi - lo) * (double)(rng_state >> 11) / 9007199254740992.0;
}

static void test_builtins(void)
{
    pnb_err err = {0};
    pnb_skeleton pn, pnd, as;
    CHECK_INT(pnb_skeleton_builtin(&pn, PNB_SKEL_PN, PNB_LAYOUT_NODISP, &err), 0);
    CHECK_INT(pnb_skeleton_builtin(&pnd, PNB_SKEL_PN, PNB_LAYOUT_DISP, &err), 0);
    CHECK_INT(pnb_skeleton_builtin(&as, PNB_SKEL_AXIS_STUDIO, PNB_LAYOUT_NODISP, &err), 0);
    CHECK_INT(pn.njoints, 59);
    CHECK_INT(as.njoints, 59);
    for (int i = 0; i < 59; i++) CHECK_STR(pn.joints[i].name, pn_order[i]);
    CHECK_INT(pn.nchannels, 180);
    CHECK_INT(pnd.nchannels, 354);
    CHECK_INT(pnb_skeleton_wire_values(&pn, 0), 180);
    CHECK_INT(pnb_skeleton_wire_values(&pn, 1), 186);
    CHECK_INT(pnb_skeleton_wire_values(&pnd, 0), 354);
    CHECK_INT(pnb_skeleton_wire_values(&pnd, 1), 360);
    CHECK_INT(pnb_skeleton_recognise(&pn), PNB_SKEL_PN);
    CHECK_INT(pnb_skeleton_recognise(&pnd), PNB_SKEL_PN);
    CHECK_INT(pnb_skeleton_recognise(&as), PNB_SKEL_AXIS_STUDIO);
    /* Axis Studio: 3 spine joints and 2 neck joints. */
    CHECK(pnb_skeleton_find(&as, "Spine3") < 0);
    CHECK(pnb_skeleton_find(&as, "Neck1") > 0);
    CHECK_INT(as.joints[pnb_skeleton_find(&as, "RightShoulder")].parent,
              pnb_skeleton_find(&as, "Spine2"));
    /* The left side mirrors the right. */
    int r = pnb_skeleton_find(&pn, "RightHandIndex1"), l = pnb_skeleton_find(&pn, "LeftHandIndex1");
    CHECK_NEAR(pn.joints[r].offset[0], -pn.joints[l].offset[0], 0);
    CHECK_STR(pn.joints[pn.joints[l].parent].name, "LeftInHandIndex");
    CHECK_INT(pnb_skeleton_validate(&pn, &err), 0);
    /* Channel layout: root 6, others YXZ. */
    CHECK_INT(pn.joints[0].nch, 6);
    CHECK_INT(pn.joints[1].nch, 3);
    CHECK_INT(pn.joints[1].ch[0], PNB_CH_YROT);
    CHECK_INT(pn.joints[1].ch_start, 6);
    /* A changed layout is not a wire layout. */
    pn.joints[5].nch = 2;
    pnb_skeleton_layout(&pn);
    CHECK_INT(pnb_skeleton_wire_values(&pn, 0), 0);
    CHECK_INT(pnb_skeleton_recognise(&pn), PNB_SKEL_PN);
    /* A duplicate name fails validation. */
    snprintf(pnd.joints[3].name, sizeof pnd.joints[3].name, "%s", "Hips");
    CHECK(pnb_skeleton_validate(&pnd, &err) != 0);
    CHECK(strstr(err.msg, "duplicate") != NULL);
    CHECK_INT(pnb_builtin_from_name("pn"), PNB_SKEL_PN);
    CHECK_INT(pnb_builtin_from_name("axis-studio"), PNB_SKEL_AXIS_STUDIO);
    CHECK_INT(pnb_builtin_from_name("bob"), -1);
    pnb_skeleton_free(&pn);
    pnb_skeleton_free(&pnd);
    pnb_skeleton_free(&as);
}

static void test_fk_zero_pose(void)
{
    pnb_skeleton s;
    pnb_skeleton_builtin(&s, PNB_SKEL_PN, PNB_LAYOUT_NODISP, NULL);
    float frame[180] = {0};
    frame[1] = 95.0f;
    pnb_vec3 pos[59];
    pnb_quat rot[59];
    pnb_fk(&s, frame, pos, rot);
    /* In the zero pose every global position is the sum of offsets. */
    for (int i = 1; i < s.njoints; i++) {
        int p = s.joints[i].parent;
        CHECK_NEAR(pos[i].x, pos[p].x + s.joints[i].offset[0], 1e-9);
        CHECK_NEAR(pos[i].y, pos[p].y + s.joints[i].offset[1], 1e-9);
        CHECK_NEAR(pos[i].z, pos[p].z + s.joints[i].offset[2], 1e-9);
    }
    /* Feet end sites near the floor: the built-in legs reach y = 0. */
    pnb_vec3 ends[59];
    pnb_fk_end_sites(&s, pos, rot, ends);
    int rf = pnb_skeleton_find(&s, "RightFoot");
    CHECK_NEAR(ends[rf].y, 0.0, 1.0);
    pnb_skeleton_free(&s);
}

static void test_fk_against_reference(void)
{
    /* Random poses on skeletons with every rotation order and position
     * channels on some joints. */
    static const uint8_t orders[6][3] = {
        {PNB_CH_XROT, PNB_CH_YROT, PNB_CH_ZROT}, {PNB_CH_XROT, PNB_CH_ZROT, PNB_CH_YROT},
        {PNB_CH_YROT, PNB_CH_XROT, PNB_CH_ZROT}, {PNB_CH_YROT, PNB_CH_ZROT, PNB_CH_XROT},
        {PNB_CH_ZROT, PNB_CH_XROT, PNB_CH_YROT}, {PNB_CH_ZROT, PNB_CH_YROT, PNB_CH_XROT},
    };
    pnb_skeleton s;
    pnb_skeleton_builtin(&s, PNB_SKEL_PN, PNB_LAYOUT_DISP, NULL);
    for (int i = 0; i < s.njoints; i++) {
        pnb_joint *j = &s.joints[i];
        const uint8_t *o = orders[i % 6];
        int n = 0;
        if (i % 4 == 0) { j->ch[n++] = PNB_CH_ZPOS; j->ch[n++] = PNB_CH_XPOS; }
        if (i % 7 == 3) { j->ch[n++] = o[1]; }            /* a single axis */
        else for (int k = 0; k < 3; k++) j->ch[n++] = o[k];
        if (i % 5 == 1) j->ch[n++] = PNB_CH_YPOS;           /* position after rotation */
        j->nch = n;
    }
    pnb_skeleton_layout(&s);
    float *frame = calloc((size_t)s.nchannels, sizeof *frame);
    pnb_vec3 pos[59];
    pnb_quat rot[59];
    double rpos[59][3], rgm[59][3][3];
    double worst = 0, worst_rot = 0;
    for (int trial = 0; trial < 200; trial++) {
        for (int i = 0; i < s.njoints; i++) {
            const pnb_joint *j = &s.joints[i];
            for (int c = 0; c < j->nch; c++)
                frame[j->ch_start + c] =
                    (float)(j->ch[c] <= PNB_CH_ZPOS ? rnd(-50, 50) : rnd(-180, 180));
        }
        pnb_fk(&s, frame, pos, rot);
        ref_fk(&s, frame, rpos, rgm);
        for (int i = 0; i < s.njoints; i++) {
            double d = fabs(pos[i].x - rpos[i][0]) + fabs(pos[i].y - rpos[i][1]) +
                       fabs(pos[i].z - rpos[i][2]);
            if (d > worst) worst = d;
            pnb_mat3 m = pnb_mat3_from_quat(rot[i]);
            for (int a = 0; a < 3; a++)
                for (int b = 0; b < 3; b++) {
                    double e = fabs(m.m[a][b] - rgm[i][a][b]);
                    if (e > worst_rot) worst_rot = e;
                }
        }
    }
    CHECK_NEAR(worst, 0.0, 1e-8);
    CHECK_NEAR(worst_rot, 0.0, 1e-10);
    free(frame);
    pnb_skeleton_free(&s);
}

int main(void)
{
    test_builtins();
    test_fk_zero_pose();
    test_fk_against_reference();
    return check_summary("test_skeleton");
}
