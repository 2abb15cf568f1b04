/* Skeletons, the built-in Perception Neuron skeletons, and forward
 * kinematics. */
#include "src/bvh/skeleton.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

void pnb_skeleton_free(pnb_skeleton *s)
{
    if (!s) return;
    free(s->joints);
    memset(s, 0, sizeof *s);
}

void pnb_motion_free(pnb_motion *m)
{
    if (!m) return;
    pnb_skeleton_free(&m->skel);
    free(m->values);
    memset(m, 0, sizeof *m);
}

int pnb_skeleton_copy(pnb_skeleton *dst, const pnb_skeleton *src, pnb_err *err)
{
    memset(dst, 0, sizeof *dst);
    if (src->njoints <= 0) return 0;
    dst->joints = malloc((size_t)src->njoints * sizeof *dst->joints);
    if (!dst->joints) return pnb_err_code(err, PNB_E_NOMEM, "out of memory copying a skeleton");
    memcpy(dst->joints, src->joints, (size_t)src->njoints * sizeof *dst->joints);
    dst->njoints = src->njoints;
    dst->nchannels = src->nchannels;
    return 0;
}

int pnb_skeleton_find(const pnb_skeleton *s, const char *name)
{
    for (int i = 0; i < s->njoints; i++)
        if (strcmp(s->joints[i].name, name) == 0) return i;
    return -1;
}

void pnb_skeleton_layout(pnb_skeleton *s)
{
    int n = 0;
    for (int i = 0; i < s->njoints; i++) {
        s->joints[i].ch_start = n;
        n += s->joints[i].nch;
    }
    s->nchannels = n;
}

int pnb_skeleton_validate(const pnb_skeleton *s, pnb_err *err)
{
    if (s->njoints <= 0) return pnb_err_set(err, "skeleton has no joints");
    if (s->njoints > PNB_MAX_JOINTS)
        return pnb_err_set(err, "skeleton has %d joints (at most %d)", s->njoints,
                           PNB_MAX_JOINTS);
    for (int i = 0; i < s->njoints; i++) {
        const pnb_joint *j = &s->joints[i];
        if (!j->name[0]) return pnb_err_set(err, "joint %d has no name", i);
        if (memchr(j->name, '\0', sizeof j->name) == NULL)
            return pnb_err_set(err, "joint %d has an unterminated name", i);
        if ((i == 0) != (j->parent < 0) || j->parent >= i)
            return pnb_err_set(err, "joint '%s' has a bad parent %d", j->name, j->parent);
        if (j->nch < 0 || j->nch > 6)
            return pnb_err_set(err, "joint '%s' has %d channels (0 to 6)", j->name, j->nch);
        for (int c = 0; c < j->nch; c++)
            if (j->ch[c] > PNB_CH_ZROT)
                return pnb_err_set(err, "joint '%s' has an unknown channel", j->name);
        for (int k = 0; k < i; k++)
            if (strcmp(s->joints[k].name, j->name) == 0)
                return pnb_err_set(err, "duplicate joint name '%s'", j->name);
    }
    return 0;
}

/* ---- Built-in skeletons ------------------------------------------------
 *
 * Both face +Z with Y up and the performer's right on -X, as Axis exports.
 * The offsets are the project's own neutral proportions for a performer of
 * about 175 cm; a real performer's lengths come from --skeleton FILE.bvh.
 */

typedef struct bone_def {
    const char *name;
    const char *parent;   /* NULL for the root */
    double off[3];        /* cm, for the right side; left mirrors x */
    double end[3];        /* End Site offset, all zero for none */
    int has_end;
} bone_def;

static const bone_def hand_right[] = {
    {"RightHandThumb1", "RightHand", {-2.4, -0.6, 3.0}, {0, 0, 0}, 0},
    {"RightHandThumb2", "RightHandThumb1", {-3.0, 0, 0.6}, {0, 0, 0}, 0},
    {"RightHandThumb3", "RightHandThumb2", {-2.5, 0, 0.3}, {-2.1, 0, 0.2}, 1},
    {"RightInHandIndex", "RightHand", {-3.1, 0.3, 2.1}, {0, 0, 0}, 0},
    {"RightHandIndex1", "RightInHandIndex", {-5.8, 0, 0.5}, {0, 0, 0}, 0},
    {"RightHandIndex2", "RightHandIndex1", {-3.6, 0, 0}, {0, 0, 0}, 0},
    {"RightHandIndex3", "RightHandIndex2", {-2.2, 0, 0}, {-1.9, 0, 0}, 1},
    {"RightInHandMiddle", "RightHand", {-3.3, 0.3, 0.6}, {0, 0, 0}, 0},
    {"RightHandMiddle1", "RightInHandMiddle", {-6.0, 0, 0.1}, {0, 0, 0}, 0},
    {"RightHandMiddle2", "RightHandMiddle1", {-4.0, 0, 0}, {0, 0, 0}, 0},
    {"RightHandMiddle3", "RightHandMiddle2", {-2.5, 0, 0}, {-2.0, 0, 0}, 1},
    {"RightInHandRing", "RightHand", {-3.1, 0.2, -0.8}, {0, 0, 0}, 0},
    {"RightHandRing1", "RightInHandRing", {-5.5, 0, -0.4}, {0, 0, 0}, 0},
    {"RightHandRing2", "RightHandRing1", {-3.6, 0, 0}, {0, 0, 0}, 0},
    {"RightHandRing3", "RightHandRing2", {-2.3, 0, 0}, {-1.9, 0, 0}, 1},
    {"RightInHandPinky", "RightHand", {-2.8, 0, -2.1}, {0, 0, 0}, 0},
    {"RightHandPinky1", "RightInHandPinky", {-5.0, 0, -0.6}, {0, 0, 0}, 0},
    {"RightHandPinky2", "RightHandPinky1", {-2.8, 0, 0}, {0, 0, 0}, 0},
    {"RightHandPinky3", "RightHandPinky2", {-1.9, 0, 0}, {-1.6, 0, 0}, 1},
};

static const bone_def legs_right[] = {
    {"RightUpLeg", "Hips", {-9.2, -2.0, 0}, {0, 0, 0}, 0},
    {"RightLeg", "RightUpLeg", {0, -43.0, 0}, {0, 0, 0}, 0},
    {"RightFoot", "RightLeg", {0, -42.0, 0}, {0, -8.0, 16.5}, 1},
};

static const bone_def arm_right[] = {
    {"RightShoulder", NULL /* set per skeleton */, {-3.6, 7.5, 0}, {0, 0, 0}, 0},
    {"RightArm", "RightShoulder", {-13.5, 0, 0}, {0, 0, 0}, 0},
    {"RightForeArm", "RightArm", {-28.0, 0, 0}, {0, 0, 0}, 0},
    {"RightHand", "RightForeArm", {-25.5, 0, 0}, {0, 0, 0}, 0},
};

static const bone_def torso_pn[] = {
    {"Spine", "Hips", {0, 13.0, 0}, {0, 0, 0}, 0},
    {"Spine1", "Spine", {0, 10.0, 0}, {0, 0, 0}, 0},
    {"Spine2", "Spine1", {0, 10.0, 0}, {0, 0, 0}, 0},
    {"Spine3", "Spine2", {0, 10.0, 0}, {0, 0, 0}, 0},
    {"Neck", "Spine3", {0, 12.0, 0}, {0, 0, 0}, 0},
    {"Head", "Neck", {0, 10.0, 0}, {0, 17.0, 0}, 1},
};

static const bone_def torso_as[] = {
    {"Spine", "Hips", {0, 13.0, 0}, {0, 0, 0}, 0},
    {"Spine1", "Spine", {0, 13.5, 0}, {0, 0, 0}, 0},
    {"Spine2", "Spine1", {0, 13.5, 0}, {0, 0, 0}, 0},
    {"Neck", "Spine2", {0, 12.0, 0}, {0, 0, 0}, 0},
    {"Neck1", "Neck", {0, 5.0, 0}, {0, 0, 0}, 0},
    {"Head", "Neck1", {0, 5.0, 0}, {0, 17.0, 0}, 1},
};

/* Replaces the first occurrence of "Right" with "Left" into out. */
static void mirror_name(const char *in, char *out, size_t cap)
{
    const char *r = strstr(in, "Right");
    if (!r) {
        snprintf(out, cap, "%s", in);
        return;
    }
    snprintf(out, cap, "%.*sLeft%s", (int)(r - in), in, r + 5);
}

typedef struct builder {
    pnb_skeleton *s;
    pnb_layout layout;
} builder;

static void add_bone(builder *b, const char *name, const char *parent, const double off[3],
                     double mirror, const double end[3], int has_end)
{
    pnb_joint *j = &b->s->joints[b->s->njoints];
    memset(j, 0, sizeof *j);
    snprintf(j->name, sizeof j->name, "%s", name);
    j->parent = parent ? pnb_skeleton_find(b->s, parent) : -1;
    j->offset[0] = off[0] * mirror;
    j->offset[1] = off[1];
    j->offset[2] = off[2];
    j->has_end = has_end;
    if (has_end) {
        j->end_offset[0] = end[0] * mirror;
        j->end_offset[1] = end[1];
        j->end_offset[2] = end[2];
    }
    int n = 0;
    if (j->parent < 0 || b->layout == PNB_LAYOUT_DISP) {
        j->ch[n++] = PNB_CH_XPOS;
        j->ch[n++] = PNB_CH_YPOS;
        j->ch[n++] = PNB_CH_ZPOS;
    }
    j->ch[n++] = PNB_CH_YROT;
    j->ch[n++] = PNB_CH_XROT;
    j->ch[n++] = PNB_CH_ZROT;
    j->nch = n;
    b->s->njoints++;
}

static void add_group(builder *b, const bone_def *defs, size_t n, int left,
                      const char *first_parent)
{
    for (size_t i = 0; i < n; i++) {
        char name[PNB_NAME_MAX], parent[PNB_NAME_MAX];
        const char *p = defs[i].parent ? defs[i].parent : first_parent;
        if (left) {
            mirror_name(defs[i].name, name, sizeof name);
            mirror_name(p, parent, sizeof parent);
        } else {
            snprintf(name, sizeof name, "%s", defs[i].name);
            snprintf(parent, sizeof parent, "%s", p);
        }
        add_bone(b, name, parent, defs[i].off, left ? -1.0 : 1.0, defs[i].end,
                 defs[i].has_end);
    }
}

static void add_side_arm(builder *b, int left, const char *chest)
{
    add_group(b, arm_right, PNB_ARRAY_LEN(arm_right), left, chest);
    add_group(b, hand_right, PNB_ARRAY_LEN(hand_right), left, NULL);
}

int pnb_skeleton_builtin(pnb_skeleton *out, pnb_builtin which, pnb_layout layout,
                         pnb_err *err)
{
    static const double hips[3] = {0, 95.0, 0}, zero[3] = {0, 0, 0};
    memset(out, 0, sizeof *out);
    if (which != PNB_SKEL_PN && which != PNB_SKEL_AXIS_STUDIO)
        return pnb_err_set(err, "unknown built-in skeleton %d", (int)which);
    out->joints = calloc(59, sizeof *out->joints);
    if (!out->joints) return pnb_err_code(err, PNB_E_NOMEM, "out of memory building a skeleton");
    builder b = {out, layout};
    const bone_def *torso = which == PNB_SKEL_PN ? torso_pn : torso_as;
    const char *chest = which == PNB_SKEL_PN ? "Spine3" : "Spine2";

    add_bone(&b, "Hips", NULL, hips, 1.0, zero, 0);
    add_group(&b, legs_right, PNB_ARRAY_LEN(legs_right), 0, NULL);
    add_group(&b, legs_right, PNB_ARRAY_LEN(legs_right), 1, NULL);
    add_group(&b, torso, 6, 0, NULL);
    add_side_arm(&b, 0, chest);
    add_side_arm(&b, 1, chest);
    pnb_skeleton_layout(out);
    return pnb_skeleton_validate(out, err);
}

int pnb_builtin_from_name(const char *name)
{
    if (strcmp(name, "pn") == 0) return PNB_SKEL_PN;
    if (strcmp(name, "axis-studio") == 0) return PNB_SKEL_AXIS_STUDIO;
    return -1;
}

const char *pnb_builtin_name(pnb_builtin which)
{
    return which == PNB_SKEL_AXIS_STUDIO ? "axis-studio" : "pn";
}

int pnb_skeleton_recognise(const pnb_skeleton *s)
{
    for (int which = PNB_SKEL_PN; which <= PNB_SKEL_AXIS_STUDIO; which++) {
        pnb_skeleton ref;
        if (pnb_skeleton_builtin(&ref, (pnb_builtin)which, PNB_LAYOUT_NODISP, NULL) != 0)
            continue;
        int same = ref.njoints == s->njoints;
        for (int i = 0; same && i < s->njoints; i++)
            same = strcmp(ref.joints[i].name, s->joints[i].name) == 0 &&
                   ref.joints[i].parent == s->joints[i].parent;
        pnb_skeleton_free(&ref);
        if (same) return which;
    }
    return -1;
}

/* Counts (positions, rotations) in a joint's channel list. */
static void count_channels(const pnb_joint *j, int *npos, int *nrot)
{
    *npos = *nrot = 0;
    for (int c = 0; c < j->nch; c++) {
        if (j->ch[c] <= PNB_CH_ZPOS) (*npos)++;
        else (*nrot)++;
    }
}

int pnb_skeleton_wire_values(const pnb_skeleton *s, int with_reference)
{
    /* Axis streams 59 bones: 6 values for every bone with displacement,
     * otherwise 6 for the root and 3 rotations for every other bone. */
    if (s->njoints != 59) return 0;
    int all6 = 1, nodisp = 1;
    for (int i = 0; i < s->njoints; i++) {
        int np, nr;
        count_channels(&s->joints[i], &np, &nr);
        if (nr != 3 || (np != 0 && np != 3)) return 0;
        if (np != 3) all6 = 0;
        if ((i == 0) != (np == 3)) nodisp = 0;
    }
    int n = all6 ? 354 : nodisp ? 180 : 0;
    if (n && with_reference) n += 6;
    return n;
}

/* ---- Forward kinematics ----------------------------------------------- */

static pnb_quat axis_quat(int axis, double deg)
{
    double h = deg * (M_PI / 360.0); /* half angle in radians */
    pnb_quat q = {cos(h), 0, 0, 0};
    double s = sin(h);
    if (axis == 0) q.x = s;
    else if (axis == 1) q.y = s;
    else q.z = s;
    return q;
}

void pnb_fk(const pnb_skeleton *s, const float *frame, pnb_vec3 *pos, pnb_quat *rot)
{
    for (int i = 0; i < s->njoints; i++) {
        const pnb_joint *j = &s->joints[i];
        const float *v = frame + j->ch_start;
        pnb_vec3 t = {j->offset[0], j->offset[1], j->offset[2]};
        pnb_quat q = pnb_quat_identity();
        for (int c = 0; c < j->nch; c++) {
            double val = (double)v[c];
            switch (j->ch[c]) {
            case PNB_CH_XPOS: t.x = val; break;
            case PNB_CH_YPOS: t.y = val; break;
            case PNB_CH_ZPOS: t.z = val; break;
            default: q = pnb_quat_mul(q, axis_quat(j->ch[c] - PNB_CH_XROT, val)); break;
            }
        }
        if (j->parent < 0) {
            pos[i] = t;
            rot[i] = q;
        } else {
            pnb_quat pq = rot[j->parent];
            pos[i] = pnb_vec3_add(pos[j->parent], pnb_quat_rotate(pq, t));
            rot[i] = pnb_quat_normalize(pnb_quat_mul(pq, q));
        }
    }
}

void pnb_fk_end_sites(const pnb_skeleton *s, const pnb_vec3 *pos, const pnb_quat *rot,
                      pnb_vec3 *end_pos)
{
    for (int i = 0; i < s->njoints; i++) {
        const pnb_joint *j = &s->joints[i];
        if (!j->has_end) {
            end_pos[i] = pos[i];
            continue;
        }
        pnb_vec3 e = {j->end_offset[0], j->end_offset[1], j->end_offset[2]};
        end_pos[i] = pnb_vec3_add(pos[i], pnb_quat_rotate(rot[i], e));
    }
}
