/* Joint maps: the shipped maps load and bind to their skeletons, bad maps
 * list every problem in one line, and chain points land where the
 * definition puts them. */
#include <stdint.h>

#include "src/bvh/bvh.h"
#include "src/bvh/jointmap.h"
#include "src/bvh/skeleton.h"
#include "tests/support/check.h"

static char maps_dir[2048];

static uint64_t rng_state = 0x2545f4914f6cdd1dULL;
static double rnd(double lo, double hi)
{
    rng_state ^= rng_state << 13;
    rng_state ^= rng_state >> 7;
    rng_state ^= rng_state << 17;
    return lo + (hi - lo) * (double)(rng_state >> 11) / 9007199254740992.0;
}

static double vcomp(pnb_vec3 v, int c)
{
    return c == 0 ? v.x : c == 1 ? v.y : v.z;
}

/* Rest pose global positions straight from the offsets (no rotations), an
 * FK independent of pnb_fk; the root sits at its offset. */
static void rest_positions(const pnb_skeleton *s, pnb_vec3 *pos)
{
    for (int i = 0; i < s->njoints; i++) {
        const pnb_joint *j = &s->joints[i];
        pnb_vec3 o = {j->offset[0], j->offset[1], j->offset[2]};
        pos[i] = j->parent < 0 ? o : pnb_vec3_add(pos[j->parent], o);
    }
}

static void test_model_skeleton(void)
{
    CHECK_STR(pnb_model_joint_name(0), "Hips");
    CHECK_STR(pnb_model_joint_name(PNB_MJ_SPINE3), "Spine3");
    CHECK_STR(pnb_model_joint_name(20), "LeftHand");
    CHECK(pnb_model_joint_name(21) == NULL);
    CHECK_INT(pnb_model_joint_find("RightForeArm"), PNB_MJ_RIGHT_FORE_ARM);
    CHECK_INT(pnb_model_joint_find("RightHandThumb1"), -1);
    /* Parents follow the PN skeleton's body. */
    pnb_skeleton pn;
    pnb_err err = {0};
    CHECK_INT(pnb_skeleton_builtin(&pn, PNB_SKEL_PN, PNB_LAYOUT_NODISP, &err), 0);
    for (int j = 1; j < PNB_MODEL_NJOINTS; j++) {
        int si = pnb_skeleton_find(&pn, pnb_model_joint_name(j));
        int sp = pn.joints[si].parent;
        CHECK_STR(pnb_model_joint_name(pnb_model_joint_parent(j)), pn.joints[sp].name);
        /* Model order is PN's stream order with the fingers left out. */
        CHECK(pnb_skeleton_find(&pn, pnb_model_joint_name(j - 1)) < si);
    }
    CHECK_INT(pnb_model_joint_parent(0), -1);
    pnb_skeleton_free(&pn);
}

static void test_paths(void)
{
    char buf[256];
    pnb_err err = {0};
    CHECK_INT(pnb_jointmap_path("/m", "pn", buf, sizeof buf, &err), 0);
    CHECK_STR(buf, "/m/pn.json");
    CHECK_INT(pnb_jointmap_path("/m", "axis-studio", buf, sizeof buf, &err), 0);
    CHECK_STR(buf, "/m/axis-studio.json");
    CHECK_INT(pnb_jointmap_path("/m", "my/rig.json", buf, sizeof buf, &err), 0);
    CHECK_STR(buf, "my/rig.json");
    CHECK_INT(pnb_jointmap_path("/m", "rig.json", buf, sizeof buf, &err), 0);
    CHECK_STR(buf, "rig.json");
    CHECK_INT(pnb_jointmap_path("/m", "bad name", buf, sizeof buf, &err), -1);
    CHECK(strstr(err.msg, "bad name") != NULL);
    CHECK_INT(pnb_jointmap_path("/m", "", buf, sizeof buf, &err), -1);
    CHECK_INT(pnb_jointmap_path("/a/very/long/folder", "pn", buf, 8, &err), -1);
    pnb_jointmap m;
    CHECK_INT(pnb_jointmap_load_named(maps_dir, "no-such-map", &m, &err), -1);
    CHECK(strstr(err.msg, "no-such-map.json") != NULL);
}

/* Maps a built-in skeleton's rest pose and a random pose, and checks every
 * model joint against the map's definition computed here. */
static void check_builtin(const char *map_name, pnb_builtin which)
{
    pnb_err err = {0};
    pnb_skeleton s;
    pnb_jointmap m;
    CHECK_INT(pnb_skeleton_builtin(&s, which, PNB_LAYOUT_NODISP, &err), 0);
    int rc = pnb_jointmap_load_named(maps_dir, map_name, &m, &err);
    CHECK_MSG(rc == 0, "load %s: %s", map_name, err.msg);
    if (rc != 0) {
        pnb_skeleton_free(&s);
        return;
    }
    CHECK_STR(m.name, map_name);
    CHECK_INT(m.src_njoints, 0);
    rc = pnb_jointmap_bind(&m, &s, &err);
    CHECK_MSG(rc == 0, "bind %s: %s", map_name, err.msg);
    CHECK_INT(m.src_njoints, 59);
    CHECK_INT(m.up_axis, 1);
    CHECK_INT(m.mirror_axis, 0);
    CHECK_INT(m.feet[0], PNB_MJ_RIGHT_FOOT);
    CHECK_INT(m.feet[1], PNB_MJ_LEFT_FOOT);
    CHECK_INT(m.mirror[PNB_MJ_RIGHT_HAND], PNB_MJ_LEFT_HAND);
    CHECK_INT(m.mirror[PNB_MJ_LEFT_UP_LEG], PNB_MJ_RIGHT_UP_LEG);
    CHECK_INT(m.mirror[PNB_MJ_SPINE2], PNB_MJ_SPINE2);

    pnb_vec3 rest[59], pos[59];
    pnb_quat rot[59];
    float out[PNB_MODEL_NJOINTS * 3];
    rest_positions(&s, rest);
    pnb_jointmap_apply(&m, rest, out);
    /* Direct joints keep the model joint's own name on these skeletons,
     * except Axis Studio's chest, Spine2, which plays PN's Spine3. */
    int direct = 0;
    for (int j = 0; j < PNB_MODEL_NJOINTS; j++) {
        const pnb_jointmap_src *src = &m.joint[j];
        if (src->to[0]) continue;
        direct++;
        const char *want = pnb_model_joint_name(j);
        if (which == PNB_SKEL_AXIS_STUDIO && j == PNB_MJ_SPINE3) want = "Spine2";
        int si = pnb_skeleton_find(&s, want);
        CHECK_INT(src->from_idx, si);
        CHECK_INT(src->to_idx, si);
        for (int c = 0; c < 3; c++) CHECK_NEAR(out[3 * j + c], vcomp(rest[si], c), 1e-4);
    }
    CHECK_INT(direct, which == PNB_SKEL_PN ? 21 : 19);
    if (which == PNB_SKEL_PN) {
        CHECK_NEAR(out[3 * PNB_MJ_SPINE1 + 1], 95.0 + 13.0 + 10.0, 1e-4);
    } else {
        /* Axis Studio: Spine at 108 cm, Spine1 121.5, Spine2 135: PN's
         * Spine1 and Spine2 at thirds of the 27 cm chain, 117 and 126. */
        CHECK_NEAR(out[3 * PNB_MJ_SPINE + 1], 108.0, 1e-4);
        CHECK_NEAR(out[3 * PNB_MJ_SPINE1 + 1], 117.0, 0.01);
        CHECK_NEAR(out[3 * PNB_MJ_SPINE2 + 1], 126.0, 0.01);
        CHECK_NEAR(out[3 * PNB_MJ_SPINE3 + 1], 135.0, 1e-4);
        CHECK_NEAR(out[3 * PNB_MJ_NECK + 1], 147.0, 1e-4);
        CHECK_NEAR(out[3 * PNB_MJ_HEAD + 1], 157.0, 1e-4);
    }

    /* A random pose through pnb_fk: chain points are from + t (to - from). */
    float frame[180];
    for (int c = 0; c < s.nchannels; c++) frame[c] = (float)rnd(-40, 40);
    pnb_fk(&s, frame, pos, rot);
    pnb_jointmap_apply(&m, pos, out);
    for (int j = 0; j < PNB_MODEL_NJOINTS; j++) {
        const pnb_jointmap_src *src = &m.joint[j];
        pnb_vec3 a = pos[src->from_idx], b = pos[src->to_idx];
        pnb_vec3 e = pnb_vec3_add(a, pnb_vec3_scale(pnb_vec3_sub(b, a), src->t));
        CHECK_NEAR(out[3 * j + 0], e.x, 1e-4);
        CHECK_NEAR(out[3 * j + 1], e.y, 1e-4);
        CHECK_NEAR(out[3 * j + 2], e.z, 1e-4);
    }

    /* Mirroring: the built-ins are symmetric, so the mirrored rest pose is
     * the rest pose; twice mirrored is the original exactly. */
    float mir[PNB_MODEL_NJOINTS * 3], orig[PNB_MODEL_NJOINTS * 3];
    pnb_jointmap_apply(&m, rest, mir);
    memcpy(orig, mir, sizeof orig);
    pnb_jointmap_mirror(&m, mir, 1);
    for (int i = 0; i < PNB_MODEL_NJOINTS * 3; i++) CHECK_NEAR(mir[i], orig[i], 1e-4);
    pnb_jointmap_apply(&m, pos, orig);
    memcpy(mir, orig, sizeof mir);
    pnb_jointmap_mirror(&m, mir, 1);
    CHECK_NEAR(mir[3 * PNB_MJ_LEFT_HAND + 0], -orig[3 * PNB_MJ_RIGHT_HAND + 0], 0);
    CHECK_NEAR(mir[3 * PNB_MJ_LEFT_HAND + 1], orig[3 * PNB_MJ_RIGHT_HAND + 1], 0);
    CHECK_NEAR(mir[3 * PNB_MJ_HEAD + 0], -orig[3 * PNB_MJ_HEAD + 0], 0);
    pnb_jointmap_mirror(&m, mir, 1);
    CHECK(memcmp(mir, orig, sizeof mir) == 0);
    pnb_skeleton_free(&s);
}

static void test_bandai_namco(void)
{
    const char *shared = check_shared_data();
    if (!shared) {
        printf("SKIP: Bandai-Namco map against real clips (shared data absent)\n");
        return;
    }
    char path[4096];
    snprintf(path, sizeof path, "%s/bandai-namco-1/data/dataset-1_walk_normal_001.bvh", shared);
    pnb_motion mo;
    pnb_err err = {0};
    if (pnb_bvh_read(path, &mo, NULL, &err) != 0) {
        CHECK_MSG(0, "read %s: %s", path, err.msg);
        return;
    }
    pnb_jointmap m;
    char mpath[4096];
    snprintf(mpath, sizeof mpath, "%s/bandai-namco.json", maps_dir);
    int rc = pnb_jointmap_load_bound(mpath, &mo.skel, &m, &err);
    CHECK_MSG(rc == 0, "bandai-namco map: %s", err.msg);
    if (rc == 0) {
        CHECK_INT(m.src_njoints, 22);
        CHECK_INT(m.joint[PNB_MJ_RIGHT_UP_LEG].from_idx, pnb_skeleton_find(&mo.skel, "UpperLeg_R"));
        float *out = malloc((size_t)mo.nframes * PNB_MODEL_NJOINTS * 3 * sizeof *out);
        CHECK_INT(pnb_jointmap_apply_motion(&m, &mo, out, &err), 0);
        /* The performer walks along +Z with the right side on -X: the
         * right hip is left (-X) of the left hip in every frame, the head is
         * above the hips, and the chain points sit on the Spine-Chest line. */
        int right_on_minus_x = 1, head_up = 1;
        for (int f = 0; f < mo.nframes; f++) {
            const float *p = out + (size_t)f * PNB_MODEL_NJOINTS * 3;
            right_on_minus_x &= p[3 * PNB_MJ_RIGHT_UP_LEG] < p[3 * PNB_MJ_LEFT_UP_LEG];
            head_up &= p[3 * PNB_MJ_HEAD + 1] > p[3 * PNB_MJ_HIPS + 1] + 30.0f;
        }
        CHECK(right_on_minus_x);
        CHECK(head_up);
        const float *last = out + (size_t)(mo.nframes - 1) * PNB_MODEL_NJOINTS * 3;
        CHECK(last[2] - out[2] > 500.0f);
        const float *p = out;
        for (int c = 0; c < 3; c++) {
            double sp = p[3 * PNB_MJ_SPINE + c], ch = p[3 * PNB_MJ_SPINE3 + c];
            CHECK_NEAR(p[3 * PNB_MJ_SPINE1 + c], sp + 0.3333 * (ch - sp), 1e-3);
            CHECK_NEAR(p[3 * PNB_MJ_SPINE2 + c], sp + 0.6667 * (ch - sp), 1e-3);
        }
        free(out);
        /* The wrong map for this skeleton names every unknown joint. */
        pnb_jointmap pn;
        snprintf(mpath, sizeof mpath, "%s/pn.json", maps_dir);
        CHECK_INT(pnb_jointmap_load_bound(mpath, &mo.skel, &pn, &err), -1);
        CHECK(strstr(err.msg, "unknown source joints: RightUpLeg, RightLeg, RightFoot, "
                              "LeftUpLeg") != NULL);
        CHECK(strstr(err.msg, "Spine1, Spine2, Spine3") != NULL);
        CHECK(strstr(err.msg, "missing") == NULL);
    }
    pnb_motion_free(&mo);
}

static const char good_joints[] =
    "\"Hips\":\"Hips\",\"RightUpLeg\":\"RightUpLeg\",\"RightLeg\":\"RightLeg\","
    "\"RightFoot\":\"RightFoot\",\"LeftUpLeg\":\"LeftUpLeg\",\"LeftLeg\":\"LeftLeg\","
    "\"LeftFoot\":\"LeftFoot\",\"Spine\":\"Spine\",\"Spine1\":\"Spine1\",\"Spine2\":\"Spine2\","
    "\"Spine3\":\"Spine3\",\"RightShoulder\":\"RightShoulder\",\"RightArm\":\"RightArm\","
    "\"RightForeArm\":\"RightForeArm\",\"RightHand\":\"RightHand\","
    "\"LeftShoulder\":\"LeftShoulder\",\"LeftArm\":\"LeftArm\",\"LeftForeArm\":\"LeftForeArm\","
    "\"LeftHand\":\"LeftHand\"";

static int parse(const char *text, pnb_jointmap *m, pnb_err *err)
{
    return pnb_jointmap_parse(text, strlen(text), "x.json", m, err);
}

static void test_bad_maps(void)
{
    pnb_err err = {0};
    pnb_jointmap m;
    char text[4096];

    /* good_joints lacks Neck and Head: listed together, in model order,
     * with an unknown model joint, unknown keys and a bad t. */
    snprintf(text, sizeof text,
             "{\"colour\":1,\"joints\":{%s,\"Spine4\":\"X\","
             "\"Spine2\":{\"from\":\"Spine\",\"to\":\"Spine3\",\"t\":1.5,\"w\":2}},\"size\":3}",
             good_joints);
    /* Spine2 is given twice here; make the second the only one. */
    char *dup = strstr(text, "\"Spine2\":\"Spine2\",");
    memmove(dup, dup + 18, strlen(dup + 18) + 1);
    CHECK_INT(parse(text, &m, &err), -1);
    CHECK_STR(err.msg, "x.json: missing model joints: Neck, Head; unknown model joints: Spine4; "
                       "unknown keys: colour, joints.Spine2.w, size; bad values: Spine2.t must "
                       "be a number in [0, 1]");
    CHECK_INT(m.src_njoints, 0);

    /* t below 0, t missing, a duplicate, a non-string joint. */
    snprintf(text, sizeof text,
             "{\"joints\":{%s,\"Neck\":{\"from\":\"Neck\",\"to\":\"Head\",\"t\":-0.1},"
             "\"Head\":{\"from\":\"Neck\",\"to\":\"Head\"},\"Hips\":\"Hips\"}}",
             good_joints);
    CHECK_INT(parse(text, &m, &err), -1);
    CHECK_STR(err.msg, "x.json: bad values: Neck.t must be a number in [0, 1], Head has no "
                       "\"t\", Hips given twice");

    /* Bad axes, scale, pairs and feet. */
    snprintf(text, sizeof text,
             "{\"up\":\"W\",\"scale\":0,\"mirror_axis\":\"Y\",\"pairs\":[[\"RightArm\","
             "\"RightArm\"]],\"feet\":[\"RightToe\",\"LeftFoot\"],\"version\":2,"
             "\"joints\":{%s,\"Neck\":\"Neck\",\"Head\":\"Head\"}}",
             good_joints);
    CHECK_INT(parse(text, &m, &err), -1);
    CHECK(strstr(err.msg, "unknown model joints: RightToe") != NULL);
    CHECK(strstr(err.msg, "\"up\" must be") != NULL);
    CHECK(strstr(err.msg, "\"scale\" must be") != NULL);
    CHECK(strstr(err.msg, "\"mirror_axis\" must be horizontal") != NULL);
    CHECK(strstr(err.msg, "pairs: RightArm and RightArm") != NULL);
    CHECK(strstr(err.msg, "\"version\" must be 1") != NULL);

    /* Not JSON: line and column. */
    CHECK_INT(parse("{\n  \"joints\": {\n    \"Hips\" \"Hips\"\n", &m, &err), -1);
    CHECK(strncmp(err.msg, "x.json:3:", 9) == 0);
    CHECK(strstr(err.msg, "not valid JSON") != NULL);
    CHECK_INT(parse("[1, 2]", &m, &err), -1);
    CHECK(strstr(err.msg, "one JSON object") != NULL);
    CHECK_INT(parse("{}", &m, &err), -1);
    CHECK(strstr(err.msg, "missing model joints") == NULL);
    CHECK(strstr(err.msg, "no \"joints\"") != NULL);

    /* A good map from text, Z up in metres, with its own pairs and feet. */
    snprintf(text, sizeof text,
             "{\"up\":\"Z\",\"scale\":100,\"mirror_axis\":\"Y\",\"pairs\":[[\"RightHand\","
             "\"LeftHand\"]],\"feet\":[\"LeftFoot\",\"RightFoot\"],"
             "\"joints\":{%s,\"Neck\":\"Neck\",\"Head\":{\"from\":\"Neck\",\"to\":\"Head\","
             "\"t\":0.5}}}",
             good_joints);
    CHECK_INT(parse(text, &m, &err), 0);
    CHECK_STR(m.name, "x");
    CHECK_INT(m.up_axis, 2);
    CHECK_INT(m.mirror_axis, 2); /* source Y of a Z-up file is model Z */
    CHECK_INT(m.mirror[PNB_MJ_RIGHT_HAND], PNB_MJ_LEFT_HAND);
    CHECK_INT(m.mirror[PNB_MJ_RIGHT_ARM], PNB_MJ_RIGHT_ARM);
    CHECK_INT(m.feet[0], PNB_MJ_LEFT_FOOT);
    pnb_skeleton pn;
    CHECK_INT(pnb_skeleton_builtin(&pn, PNB_SKEL_PN, PNB_LAYOUT_NODISP, &err), 0);
    CHECK_INT(pnb_jointmap_bind(&m, &pn, &err), 0);
    pnb_vec3 pos[59];
    for (int i = 0; i < 59; i++) pos[i] = (pnb_vec3){0.01 * i, 0.02 * i, 0.03 * i};
    float out[PNB_MODEL_NJOINTS * 3];
    pnb_jointmap_apply(&m, pos, out);
    int hips = pnb_skeleton_find(&pn, "Hips"), neck = pnb_skeleton_find(&pn, "Neck");
    int head = pnb_skeleton_find(&pn, "Head");
    /* (x, y, z) m, Z up -> (100x, 100z, -100y) cm, Y up. */
    CHECK_NEAR(out[3 * PNB_MJ_HIPS + 0], 100 * pos[hips].x, 1e-4);
    int lh = pnb_skeleton_find(&pn, "LeftHand");
    CHECK_NEAR(out[3 * PNB_MJ_LEFT_HAND + 1], 100 * pos[lh].z, 1e-4);
    CHECK_NEAR(out[3 * PNB_MJ_LEFT_HAND + 2], -100 * pos[lh].y, 1e-4);
    CHECK_NEAR(out[3 * PNB_MJ_HEAD + 1], 50 * (pos[neck].z + pos[head].z), 1e-4);

    /* Binding to a skeleton that lacks names lists each once, and leaves
     * the map unbound. */
    pnb_skeleton as;
    CHECK_INT(pnb_skeleton_builtin(&as, PNB_SKEL_AXIS_STUDIO, PNB_LAYOUT_NODISP, &err), 0);
    CHECK_INT(pnb_jointmap_bind(&m, &as, &err), -1);
    CHECK_STR(err.msg, "x.json: unknown source joints: Spine3");
    CHECK_INT(m.src_njoints, 0);
    CHECK_INT(m.joint[0].from_idx, -1);
    /* A map that failed to load cannot be bound by mistake. */
    CHECK_INT(parse("{}", &m, &err), -1);
    CHECK_INT(pnb_jointmap_bind(&m, &pn, &err), -1);
    CHECK(strstr(err.msg, "not loaded") != NULL);
    pnb_skeleton_free(&as);
    pnb_skeleton_free(&pn);
}

/* A file with structural problems and unknown source joints: one message
 * has them all, as the user would see it. */
static void test_load_bound_file(void)
{
    const char *tmp = getenv("PNB_TEST_TMP");
    char path[4096], cmd[4200];
    snprintf(path, sizeof path, "%s/test_jointmap_bad.json", tmp && *tmp ? tmp : "/tmp");
    snprintf(cmd, sizeof cmd, "mkdir -p '%s'", tmp && *tmp ? tmp : "/tmp");
    if (system(cmd) != 0) {
        CHECK_MSG(0, "cannot create %s", tmp);
        return;
    }
    FILE *f = fopen(path, "w");
    if (!f) {
        CHECK_MSG(0, "cannot write %s", path);
        return;
    }
    char text[4096];
    snprintf(text, sizeof text, "{\"joints\":{%s}}", good_joints);
    char *sp3 = strstr(text, "\"Spine3\":\"Spine3\"");
    memcpy(sp3, "\"Spine3\":\"Chest2\"", 17);
    fputs(text, f);
    fclose(f);
    pnb_skeleton pn;
    pnb_err err = {0};
    pnb_jointmap m;
    CHECK_INT(pnb_skeleton_builtin(&pn, PNB_SKEL_PN, PNB_LAYOUT_NODISP, &err), 0);
    CHECK_INT(pnb_jointmap_load_bound(path, &pn, &m, &err), -1);
    size_t n = strlen(path);
    CHECK(strncmp(err.msg, path, n) == 0);
    CHECK_STR(err.msg + n, ": missing model joints: Neck, Head; unknown source joints: Chest2");
    /* pnb_jointmap_load alone sees only the file's own problems. */
    CHECK_INT(pnb_jointmap_load(path, &m, &err), -1);
    CHECK(strncmp(err.msg, path, n) == 0);
    CHECK_STR(err.msg + n, ": missing model joints: Neck, Head");
    remove(path);
    pnb_skeleton_free(&pn);
}

/* Bone lengths and the bone fit on a pose of the model joints. */
static void test_fit_bones(void)
{
    float pose[PNB_MODEL_NJOINTS * 3], keep[PNB_MODEL_NJOINTS * 3];
    /* A pose with every bone along its own direction: joint j at its
     * parent plus (j, 10 + j, -j) / 10 cm, so bone j's length is known. */
    double want[PNB_MODEL_NJOINTS], len[PNB_MODEL_NJOINTS];
    pose[0] = 1.0f, pose[1] = 90.0f, pose[2] = -3.0f;
    for (int j = 1; j < PNB_MODEL_NJOINTS; j++) {
        int p = pnb_model_joint_parent(j);
        double d[3] = {j / 10.0, (10 + j) / 10.0, -j / 10.0};
        for (int q = 0; q < 3; q++) pose[3 * j + q] = pose[3 * p + q] + (float)(5.0 * d[q]);
        want[j] = 5.0 * sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2]);
    }
    pnb_model_bone_lengths(pose, len);
    CHECK_NEAR(len[0], 0.0, 0.0);
    for (int j = 1; j < PNB_MODEL_NJOINTS; j++) CHECK_NEAR(len[j], want[j], 1e-4);
    /* Its own lengths: kept. */
    memcpy(keep, pose, sizeof pose);
    pnb_model_fit_bones(pose, len, 4);
    for (int i = 0; i < PNB_MODEL_NJOINTS * 3; i++) CHECK_NEAR(pose[i], keep[i], 1e-4);
    /* Every joint moved by up to 0.5 cm (the network's error in bone
     * length is about that): eight sweeps, as the runtime runs, take the
     * length error down by more than five times; the hip does not move. */
    uint32_t rng = 12345;
    for (int i = 3; i < PNB_MODEL_NJOINTS * 3; i++) {
        rng = rng * 1664525u + 1013904223u;
        pose[i] = keep[i] + (float)((double)(rng >> 8) / 16777216.0 - 0.5);
    }
    double got[PNB_MODEL_NJOINTS], e0 = 0.0, e1 = 0.0;
    pnb_model_bone_lengths(pose, got);
    for (int j = 1; j < PNB_MODEL_NJOINTS; j++) e0 += fabs(got[j] - want[j]);
    pnb_model_fit_bones(pose, len, 8);
    pnb_model_bone_lengths(pose, got);
    for (int j = 1; j < PNB_MODEL_NJOINTS; j++) e1 += fabs(got[j] - want[j]);
    CHECK_MSG(e1 < 0.2 * e0, "length error %.4f cm before, %.4f after", e0, e1);
    for (int q = 0; q < 3; q++) CHECK_NEAR(pose[q], keep[q], 0.0);
    /* A bone of zero length is left alone, without a NaN. */
    for (int q = 0; q < 3; q++) pose[3 * PNB_MJ_HEAD + q] = pose[3 * PNB_MJ_NECK + q];
    pnb_model_fit_bones(pose, len, 2);
    for (int i = 0; i < PNB_MODEL_NJOINTS * 3; i++) CHECK(isfinite(pose[i]));
}

int main(void)
{
    const char *src = getenv("PNB_SOURCE_DIR");
    snprintf(maps_dir, sizeof maps_dir, "%s/model/maps", src && *src ? src : ".");
    test_model_skeleton();
    test_fit_bones();
    test_paths();
    check_builtin("pn", PNB_SKEL_PN);
    check_builtin("axis-studio", PNB_SKEL_AXIS_STUDIO);
    test_bad_maps();
    test_load_bound_file();
    test_bandai_namco();
    return check_summary("test_jointmap");
}
