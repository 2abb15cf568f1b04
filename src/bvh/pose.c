/* Poses: frames as rotations, blending, re-rooting and the swing fit that
 * maps predicted model positions back onto a skeleton (see pose.h). */
#include "src/bvh/pose.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>

int pnb_pose_alloc(pnb_pose *p, int n, pnb_err *err)
{
    memset(p, 0, sizeof *p);
    if (n < 1 || n > PNB_MAX_JOINTS) return pnb_err_set(err, "pose: %d joints", n);
    p->q = malloc((size_t)n * sizeof *p->q);
    p->t = calloc((size_t)n, sizeof *p->t);
    if (!p->q || !p->t) {
        pnb_pose_free(p);
        return pnb_err_code(err, PNB_E_NOMEM, "pose: out of memory");
    }
    for (int i = 0; i < n; i++) p->q[i] = pnb_quat_identity();
    p->njoints = n;
    return 0;
}

void pnb_pose_free(pnb_pose *p)
{
    if (!p) return;
    free(p->q);
    free(p->t);
    memset(p, 0, sizeof *p);
}

void pnb_pose_copy(pnb_pose *dst, const pnb_pose *src)
{
    if (dst == src) return;
    memcpy(dst->q, src->q, (size_t)src->njoints * sizeof *src->q);
    memcpy(dst->t, src->t, (size_t)src->njoints * sizeof *src->t);
}

/* The rotation of one channel: deg degrees about axis 0, 1 or 2. */
static pnb_quat axis_rot(int axis, double deg)
{
    pnb_vec3 ax = {axis == 0, axis == 1, axis == 2};
    return pnb_quat_axis_angle(ax, deg * (M_PI / 180.0));
}

static double *vec_slot(pnb_vec3 *v, int axis)
{
    return axis == 0 ? &v->x : axis == 1 ? &v->y : &v->z;
}

void pnb_pose_read(const pnb_skeleton *s, const float *frame, pnb_pose *p)
{
    for (int i = 0; i < s->njoints; i++) {
        const pnb_joint *j = &s->joints[i];
        const float *v = frame + j->ch_start;
        pnb_vec3 t = {j->offset[0], j->offset[1], j->offset[2]};
        pnb_quat q = pnb_quat_identity();
        for (int c = 0; c < j->nch; c++) {
            int ch = j->ch[c];
            if (ch <= PNB_CH_ZPOS) *vec_slot(&t, ch) = (double)v[c];
            else q = pnb_quat_mul(q, axis_rot(ch - PNB_CH_XROT, (double)v[c]));
        }
        p->q[i] = pnb_quat_normalize(q);
        p->t[i] = t;
    }
}

/* The Euler order a joint's rotation channels spell; channels missing from
 * a short list are appended in x, y, z order. */
static pnb_euler_order joint_order(const pnb_joint *j, int slot_of_axis[3])
{
    int axes[3], n = 0, used[3] = {0, 0, 0};
    for (int c = 0; c < j->nch && n < 3; c++) {
        int ch = j->ch[c];
        if (ch >= PNB_CH_XROT && !used[ch - PNB_CH_XROT]) {
            slot_of_axis[ch - PNB_CH_XROT] = c;
            used[ch - PNB_CH_XROT] = 1;
            axes[n++] = ch - PNB_CH_XROT;
        }
    }
    for (int a = 0; a < 3 && n < 3; a++)
        if (!used[a]) {
            slot_of_axis[a] = -1;
            axes[n++] = a;
        }
    return (pnb_euler_order)pnb_euler_order_from_axes(axes[0], axes[1], axes[2]);
}

void pnb_pose_write(const pnb_skeleton *s, const pnb_pose *p, float *frame)
{
    for (int i = 0; i < s->njoints; i++) {
        const pnb_joint *j = &s->joints[i];
        float *v = frame + j->ch_start;
        int nrot = 0;
        for (int c = 0; c < j->nch; c++) {
            int ch = j->ch[c];
            if (ch <= PNB_CH_ZPOS) v[c] = (float)*vec_slot(&p->t[i], ch);
            else nrot++;
        }
        if (!nrot) continue;
        int slot[3];
        pnb_euler_order order = joint_order(j, slot);
        double deg[3];
        pnb_quat_to_euler(p->q[i], order, deg);
        for (int k = 0; k < 3; k++) {
            int axis = pnb_euler_axis(order, k);
            if (slot[axis] >= 0) v[slot[axis]] = (float)deg[k];
        }
    }
}

void pnb_pose_fk(const pnb_skeleton *s, const pnb_pose *p, pnb_vec3 *gpos, pnb_quat *grot)
{
    for (int i = 0; i < s->njoints; i++) {
        int par = s->joints[i].parent;
        if (par < 0) {
            gpos[i] = p->t[i];
            grot[i] = p->q[i];
        } else {
            gpos[i] = pnb_vec3_add(gpos[par], pnb_quat_rotate(grot[par], p->t[i]));
            grot[i] = pnb_quat_normalize(pnb_quat_mul(grot[par], p->q[i]));
        }
    }
}

void pnb_pose_blend(const pnb_pose *a, const pnb_pose *b, double t, pnb_pose *out)
{
    for (int i = 0; i < a->njoints; i++) {
        out->q[i] = pnb_quat_slerp(a->q[i], b->q[i], t);
        pnb_vec3 d = pnb_vec3_sub(b->t[i], a->t[i]);
        out->t[i] = pnb_vec3_add(a->t[i], pnb_vec3_scale(d, t));
    }
}

void pnb_pose_turn(pnb_pose *p, double yaw, pnb_vec3 from, pnb_vec3 to)
{
    pnb_quat r = pnb_quat_axis_angle((pnb_vec3){0, 1, 0}, yaw);
    p->q[0] = pnb_quat_normalize(pnb_quat_mul(r, p->q[0]));
    pnb_vec3 d = {p->t[0].x - from.x, 0, p->t[0].z - from.z};
    d = pnb_quat_rotate(r, d);
    p->t[0].x = d.x + to.x;
    p->t[0].z = d.z + to.z;
}

int pnb_pose_work_alloc(pnb_pose_work *w, int njoints, pnb_err *err)
{
    memset(w, 0, sizeof *w);
    if (njoints < 1 || njoints > PNB_MAX_JOINTS) return pnb_err_set(err, "pose: %d joints", njoints);
    w->gpos = malloc((size_t)njoints * sizeof *w->gpos);
    w->grot = malloc((size_t)njoints * sizeof *w->grot);
    if (!w->gpos || !w->grot) {
        pnb_pose_work_free(w);
        return pnb_err_code(err, PNB_E_NOMEM, "pose: out of memory");
    }
    w->njoints = njoints;
    return 0;
}

void pnb_pose_work_free(pnb_pose_work *w)
{
    if (!w) return;
    free(w->gpos);
    free(w->grot);
    memset(w, 0, sizeof *w);
}

/* Model point of map joint m from source globals, in source coordinates
 * (the map's up-axis turn and scale are applied to the target instead). */
static pnb_vec3 map_point(const pnb_jointmap *map, int m, const pnb_vec3 *gpos)
{
    const pnb_jointmap_src *src = &map->joint[m];
    pnb_vec3 a = gpos[src->from_idx];
    if (src->to_idx < 0 || src->t == 0) return a;
    return pnb_vec3_add(a, pnb_vec3_scale(pnb_vec3_sub(gpos[src->to_idx], a), src->t));
}

/* Model coordinates (cm, Y up) to the source's (its unit, its up axis):
 * the inverse of the map's (x, y, z) -> (x, z, -y) turn and its scale. */
static pnb_vec3 to_source(const pnb_jointmap *map, const float *p)
{
    double inv = map->scale > 0 ? 1.0 / map->scale : 1.0;
    pnb_vec3 v = {(double)p[0] * inv, (double)p[1] * inv, (double)p[2] * inv};
    if (map->up_axis == 2) return (pnb_vec3){v.x, -v.z, v.y};
    return v;
}

/* Orthonormal basis (columns) from an across vector and an up vector. */
static int frame_of(pnb_vec3 across, pnb_vec3 up, pnb_mat3 *m)
{
    pnb_vec3 x = pnb_vec3_normalize(across);
    pnb_vec3 u = pnb_vec3_sub(up, pnb_vec3_scale(x, pnb_vec3_dot(up, x)));
    if (pnb_vec3_norm(x) < 0.5 || pnb_vec3_norm(u) < 1e-9) return -1;
    u = pnb_vec3_normalize(u);
    pnb_vec3 z = pnb_vec3_cross(x, u);
    pnb_vec3 cols[3] = {x, u, z};
    for (int c = 0; c < 3; c++) {
        m->m[0][c] = cols[c].x;
        m->m[1][c] = cols[c].y;
        m->m[2][c] = cols[c].z;
    }
    return 0;
}

/* Applies the global rotation r to source joint k: its global rotation
 * becomes r * G_k, everything below it follows at the next FK. */
static void rotate_global(const pnb_skeleton *s, pnb_pose *p, const pnb_quat *grot, int k,
                          pnb_quat r)
{
    int par = s->joints[k].parent;
    pnb_quat g = pnb_quat_mul(r, grot[k]);
    p->q[k] = pnb_quat_normalize(par < 0 ? g : pnb_quat_mul(pnb_quat_conj(grot[par]), g));
}

void pnb_pose_fit(const pnb_skeleton *s, const pnb_jointmap *map, pnb_pose *p,
                  const float *target, pnb_pose_work *w)
{
    pnb_vec3 tgt[PNB_MODEL_NJOINTS];
    for (int m = 0; m < PNB_MODEL_NJOINTS; m++) tgt[m] = to_source(map, target + 3 * m);

    /* Root orientation: across the hips and up the spine. */
    pnb_pose_fk(s, p, w->gpos, w->grot);
    pnb_mat3 fc, ft;
    pnb_vec3 c_across = pnb_vec3_sub(map_point(map, PNB_MJ_LEFT_UP_LEG, w->gpos),
                                     map_point(map, PNB_MJ_RIGHT_UP_LEG, w->gpos));
    pnb_vec3 c_up = pnb_vec3_sub(map_point(map, PNB_MJ_SPINE, w->gpos),
                                 map_point(map, PNB_MJ_HIPS, w->gpos));
    pnb_vec3 t_across = pnb_vec3_sub(tgt[PNB_MJ_LEFT_UP_LEG], tgt[PNB_MJ_RIGHT_UP_LEG]);
    pnb_vec3 t_up = pnb_vec3_sub(tgt[PNB_MJ_SPINE], tgt[PNB_MJ_HIPS]);
    if (frame_of(c_across, c_up, &fc) == 0 && frame_of(t_across, t_up, &ft) == 0) {
        pnb_mat3 fct = pnb_mat3_transpose(&fc);
        pnb_mat3 r = pnb_mat3_mul(&ft, &fct);
        rotate_global(s, p, w->grot, 0, pnb_quat_from_mat3(&r));
        pnb_pose_fk(s, p, w->gpos, w->grot);
    }
    /* Root position: the model hips onto the target's. */
    pnb_vec3 d = pnb_vec3_sub(tgt[PNB_MJ_HIPS], map_point(map, PNB_MJ_HIPS, w->gpos));
    p->t[0] = pnb_vec3_add(p->t[0], d);

    /* Each bone, parents first (the model order lists parents first).  The
     * chest carries three model bones (neck and both shoulders): it is
     * turned like the root, so that up-the-neck and across-the-shoulders
     * both match, rather than swung onto the neck alone. */
    unsigned char done[PNB_MAX_JOINTS];
    memset(done, 0, (size_t)s->njoints);
    done[0] = 1; /* the root was set above */
    for (int m = 1; m < PNB_MODEL_NJOINTS; m++) {
        int pm = pnb_model_joint_parent(m);
        int k = map->joint[pm].from_idx;
        if (k < 0 || k >= s->njoints || done[k]) continue;
        done[k] = 1;
        pnb_pose_fk(s, p, w->gpos, w->grot);
        if (pm == PNB_MJ_SPINE3) {
            pnb_vec3 ca = pnb_vec3_sub(map_point(map, PNB_MJ_LEFT_SHOULDER, w->gpos),
                                       map_point(map, PNB_MJ_RIGHT_SHOULDER, w->gpos));
            pnb_vec3 cu = pnb_vec3_sub(map_point(map, PNB_MJ_NECK, w->gpos),
                                       map_point(map, PNB_MJ_SPINE3, w->gpos));
            pnb_vec3 ta = pnb_vec3_sub(tgt[PNB_MJ_LEFT_SHOULDER], tgt[PNB_MJ_RIGHT_SHOULDER]);
            pnb_vec3 tu = pnb_vec3_sub(tgt[PNB_MJ_NECK], tgt[PNB_MJ_SPINE3]);
            pnb_mat3 c3, t3;
            if (frame_of(ca, cu, &c3) == 0 && frame_of(ta, tu, &t3) == 0) {
                pnb_mat3 c3t = pnb_mat3_transpose(&c3);
                pnb_mat3 r3 = pnb_mat3_mul(&t3, &c3t);
                rotate_global(s, p, w->grot, k, pnb_quat_from_mat3(&r3));
                continue;
            }
        }
        pnb_vec3 cur = pnb_vec3_sub(map_point(map, m, w->gpos), map_point(map, pm, w->gpos));
        pnb_vec3 want = pnb_vec3_sub(tgt[m], tgt[pm]);
        if (pnb_vec3_norm(cur) < 1e-6 || pnb_vec3_norm(want) < 1e-6) continue;
        rotate_global(s, p, w->grot, k, pnb_quat_between(cur, want));
    }
}

void pnb_pose_model(const pnb_skeleton *s, const pnb_jointmap *map, const pnb_pose *p,
                    pnb_pose_work *w, float *out63)
{
    pnb_pose_fk(s, p, w->gpos, w->grot);
    pnb_jointmap_apply(map, w->gpos, out63);
}

pnb_vec3 pnb_quat_log(pnb_quat q)
{
    if (q.w < 0) q = (pnb_quat){-q.w, -q.x, -q.y, -q.z};
    double sn = sqrt(q.x * q.x + q.y * q.y + q.z * q.z);
    if (sn < 1e-12) return (pnb_vec3){2 * q.x, 2 * q.y, 2 * q.z};
    double angle = 2 * atan2(sn, q.w);
    double k = angle / sn;
    return (pnb_vec3){q.x * k, q.y * k, q.z * k};
}

pnb_vec3 pnb_so3_jr_inv(pnb_vec3 phi, pnb_vec3 v)
{
    double t = pnb_vec3_norm(phi);
    /* 1/t^2 - (1 + cos t) / (2 t sin t), 1/12 at 0; exact to 1e-12 below
     * t = 1e-3 by its series. */
    double c = t < 1e-3 ? 1.0 / 12.0 + t * t / 720.0
                        : 1.0 / (t * t) - (1.0 + cos(t)) / (2.0 * t * sin(t));
    pnb_vec3 pv = pnb_vec3_cross(phi, v);
    pnb_vec3 ppv = pnb_vec3_cross(phi, pv);
    return pnb_vec3_add(pnb_vec3_add(v, pnb_vec3_scale(pv, 0.5)), pnb_vec3_scale(ppv, c));
}

pnb_quat pnb_quat_exp(pnb_vec3 v)
{
    double angle = pnb_vec3_norm(v);
    if (angle < 1e-12) return pnb_quat_normalize((pnb_quat){1, v.x / 2, v.y / 2, v.z / 2});
    return pnb_quat_axis_angle(v, angle);
}
