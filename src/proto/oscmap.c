/* The OSC address space: a frame as messages of floats. */
#include "src/proto/oscmap.h"

#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define NAME_CAP 64 /* a sanitised avatar or bone name, with its NUL */

size_t pnb_osc_name(const char *name, char *out, size_t cap)
{
    size_t n = 0;
    for (; name[n] && n + 1 < cap; n++) {
        unsigned char ch = (unsigned char)name[n];
        int bad = ch <= ' ' || ch > 126 || strchr("#*,/?[]{}", ch) != NULL;
        out[n] = bad ? '_' : (char)ch;
    }
    if (n == 0 && cap > 1) out[n++] = '_';
    out[n] = '\0';
    return n;
}

static int has_rotation(const pnb_joint *j)
{
    for (int c = 0; c < j->nch; c++)
        if (j->ch[c] >= PNB_CH_XROT) return 1;
    return 0;
}

void pnb_oscmap_free(pnb_oscmap *m)
{
    free(m->msg);
    free(m->names);
    free(m->gpos);
    free(m->grot);
    pnb_pose_free(&m->pose);
    memset(m, 0, sizeof *m);
}

/* Appends "/pnbridge/AVATAR/PART/LEAF" at *at and returns where it starts. */
static char *put_addr(char **at, const char *avatar, const char *part, const char *leaf)
{
    char *s = *at;
    int n = sprintf(s, PNB_OSC_PREFIX "%s/%s%s%s", avatar, part, leaf[0] ? "/" : "", leaf);
    *at = s + n + 1;
    return s;
}

int pnb_oscmap_init(pnb_oscmap *m, const pnb_skeleton *s, const char *avatar, pnb_osc_rot rot,
                    pnb_err *err)
{
    memset(m, 0, sizeof *m);
    if (s->njoints < 1) return pnb_err_set(err, "osc: the skeleton has no joints");
    m->skel = s;
    m->rot = rot;
    char av[NAME_CAP], bone[NAME_CAP];
    size_t avlen = pnb_osc_name(avatar, av, sizeof av);
    /* One address is at most the prefix, the two names, "/", "/rot" and
     * the NUL; root/pos and frame fit in that too. */
    size_t each = sizeof PNB_OSC_PREFIX + avlen + NAME_CAP + 6;
    size_t nj = (size_t)s->njoints;
    m->msg = calloc(1 + 2 * nj, sizeof *m->msg);
    m->names = malloc(each * (2 + 2 * nj));
    m->gpos = malloc(nj * sizeof *m->gpos);
    m->grot = malloc(nj * sizeof *m->grot);
    if (!m->msg || !m->names || !m->gpos || !m->grot) goto nomem;
    if (pnb_pose_alloc(&m->pose, s->njoints, err) != 0) goto fail;
    char *at = m->names;
    m->frame_addr = put_addr(&at, av, "frame", "");
    pnb_osc_msg *g = m->msg;
    *g++ = (pnb_osc_msg){put_addr(&at, av, "root", "pos"), PNB_OSC_ROOT_POS, 0, 3, {0}};
    for (int i = 0; i < s->njoints; i++) {
        const pnb_joint *j = &s->joints[i];
        pnb_osc_name(j->name, bone, sizeof bone);
        if (has_rotation(j)) {
            int nrot = 0;
            for (int c = 0; c < j->nch; c++) nrot += j->ch[c] >= PNB_CH_XROT;
            /* A BVH joint lists each axis at most once, so nrot <= 3. */
            int n = rot == PNB_OSC_QUAT ? 4 : nrot > 3 ? 3 : nrot;
            *g++ = (pnb_osc_msg){put_addr(&at, av, bone, "rot"), PNB_OSC_BONE_ROT, i, n, {0}};
        }
        *g++ = (pnb_osc_msg){put_addr(&at, av, bone, "pos"), PNB_OSC_BONE_POS, i, 3, {0}};
    }
    m->nmsg = (int)(g - m->msg);
    return 0;
nomem:
    pnb_err_code(err, PNB_E_NOMEM, "osc: out of memory");
fail:
    pnb_oscmap_free(m);
    return -1;
}

void pnb_oscmap_frame(pnb_oscmap *m, const float *frame)
{
    const pnb_skeleton *s = m->skel;
    pnb_pose_read(s, frame, &m->pose);
    pnb_pose_fk(s, &m->pose, m->gpos, m->grot);
    for (int k = 0; k < m->nmsg; k++) {
        pnb_osc_msg *g = &m->msg[k];
        const pnb_joint *j = &s->joints[g->bone];
        if (g->kind != PNB_OSC_BONE_ROT) {
            pnb_vec3 p = g->kind == PNB_OSC_ROOT_POS ? m->pose.t[0] : m->gpos[g->bone];
            g->v[0] = (float)p.x, g->v[1] = (float)p.y, g->v[2] = (float)p.z;
        } else if (m->rot == PNB_OSC_QUAT) {
            pnb_quat q = m->pose.q[g->bone];
            double sg = q.w < 0 ? -1.0 : 1.0;
            g->v[0] = (float)(sg * q.w), g->v[1] = (float)(sg * q.x);
            g->v[2] = (float)(sg * q.y), g->v[3] = (float)(sg * q.z);
        } else {
            int n = 0;
            for (int c = 0; c < j->nch && n < g->n; c++)
                if (j->ch[c] >= PNB_CH_XROT) g->v[n++] = frame[j->ch_start + c];
        }
    }
}
