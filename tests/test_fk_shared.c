/* Forward kinematics on the shared real takes: against the independent
 * matrix FK, bone lengths constant over a take, feet near the floor; and
 * every Bandai-Namco clip reads with constant bone lengths. */
#include <dirent.h>
#include <stdlib.h>

#include "src/bvh/bvh.h"
#include "src/bvh/skeleton.h"
#include "tests/support/check.h"
#include "tests/support/fk_ref.h"

typedef struct take_stats {
    double max_fk_diff;     /* cm, ours against the reference */
    double max_len_spread;  /* cm, max over bones of (max - min) length */
    double min_foot_y;      /* cm, lowest foot end site over the take */
    double median_foot_y;   /* cm, median over frames of the lower foot */
} take_stats;

static int cmp_double(const void *a, const void *b)
{
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

static double dist(pnb_vec3 a, pnb_vec3 b)
{
    return pnb_vec3_norm(pnb_vec3_sub(a, b));
}

/* Foot joints: those whose name contains "Foot" and that carry an End Site
 * (PN), else the joints named Foot_L/Foot_R-like (Bandai-Namco's toes). */
static int is_foot(const pnb_joint *j)
{
    return strstr(j->name, "Foot") != NULL || strstr(j->name, "Toes") != NULL;
}

/* skip_root_children: leave out the bones from the root, for skeletons
 * whose root is a ground marker and whose hips carry the world position
 * (Bandai-Namco's joint_Root). */
static void analyse(const pnb_motion *m, int with_ref, int skip_root_children, take_stats *st)
{
    int n = m->skel.njoints;
    pnb_vec3 *pos = calloc((size_t)n, sizeof *pos), *ends = calloc((size_t)n, sizeof *ends);
    pnb_quat *rot = calloc((size_t)n, sizeof *rot);
    double (*rpos)[3] = calloc((size_t)n, sizeof *rpos);
    double (*rgm)[3][3] = calloc((size_t)n, sizeof *rgm);
    double *lmin = malloc((size_t)n * sizeof *lmin), *lmax = malloc((size_t)n * sizeof *lmax);
    double *foot = malloc((size_t)m->nframes * sizeof *foot);
    for (int i = 0; i < n; i++) { lmin[i] = 1e30; lmax[i] = -1e30; }
    memset(st, 0, sizeof *st);
    st->min_foot_y = 1e30;
    for (int f = 0; f < m->nframes; f++) {
        const float *v = m->values + (size_t)f * (size_t)m->skel.nchannels;
        pnb_fk(&m->skel, v, pos, rot);
        pnb_fk_end_sites(&m->skel, pos, rot, ends);
        if (with_ref && (f % 7 == 0 || f == m->nframes - 1)) {
            ref_fk(&m->skel, v, rpos, rgm);
            for (int i = 0; i < n; i++) {
                double d = fabs(pos[i].x - rpos[i][0]) + fabs(pos[i].y - rpos[i][1]) +
                           fabs(pos[i].z - rpos[i][2]);
                if (d > st->max_fk_diff) st->max_fk_diff = d;
            }
        }
        double low = 1e30;
        for (int i = 1; i < n; i++) {
            double l = dist(pos[i], pos[m->skel.joints[i].parent]);
            if (l < lmin[i]) lmin[i] = l;
            if (l > lmax[i]) lmax[i] = l;
            if (is_foot(&m->skel.joints[i])) {
                double y = ends[i].y < pos[i].y ? ends[i].y : pos[i].y;
                if (y < low) low = y;
            }
        }
        if (low < st->min_foot_y) st->min_foot_y = low;
        foot[f] = low;
    }
    for (int i = 1; i < n; i++)
        if (!(skip_root_children && m->skel.joints[i].parent == 0) &&
            lmax[i] - lmin[i] > st->max_len_spread) st->max_len_spread = lmax[i] - lmin[i];
    qsort(foot, (size_t)m->nframes, sizeof *foot, cmp_double);
    st->median_foot_y = foot[m->nframes / 2];
    free(pos); free(ends); free(rot); free(rpos); free(rgm); free(lmin); free(lmax); free(foot);
}

static void test_axis_takes(const char *dir)
{
    char path[4096];
    pnb_err err = {0};
    pnb_motion m;
    take_stats st;

    snprintf(path, sizeof path, "%s/axis-neuron/goldnotch-take-120fps-nodisp.bvh", dir);
    CHECK_MSG(pnb_bvh_read(path, &m, NULL, &err) == 0, "%s", err.msg);
    if (m.nframes) {
        CHECK_INT(pnb_skeleton_recognise(&m.skel), PNB_SKEL_PN);
        analyse(&m, 1, 0, &st);
        printf("goldnotch: fk diff %.3g cm, bone spread %.3g cm, foot min %.2f median %.2f cm\n",
               st.max_fk_diff, st.max_len_spread, st.min_foot_y, st.median_foot_y);
        CHECK_NEAR(st.max_fk_diff, 0.0, 1e-6);
        /* Without displacement the bones are the offsets: exactly rigid. */
        CHECK_NEAR(st.max_len_spread, 0.0, 1e-6);
        /* Feet near the floor: the lower foot sits within 10 cm of y = 0 for
         * most of the take, and never sinks far below it. */
        CHECK_NEAR(st.median_foot_y, 0.0, 10.0);
        CHECK(st.min_foot_y > -15.0);
    }
    pnb_motion_free(&m);

    snprintf(path, sizeof path, "%s/axis-neuron/cyx69-take-60fps-disp.bvh", dir);
    CHECK_MSG(pnb_bvh_read(path, &m, NULL, &err) == 0, "%s", err.msg);
    if (m.nframes) {
        analyse(&m, 1, 0, &st);
        printf("cyx69 take: fk diff %.3g cm, bone spread %.3g cm, foot min %.2f median %.2f cm\n",
               st.max_fk_diff, st.max_len_spread, st.min_foot_y, st.median_foot_y);
        CHECK_NEAR(st.max_fk_diff, 0.0, 1e-6);
        /* With displacement the stream carries per-bone translations, and in
         * this take they vary (the legs by up to 13 cm), so lengths are not
         * constant; FK must still place each child exactly at its parent
         * plus the streamed translation, which is |translation| away. */
        double worst = 0;
        pnb_vec3 pos[64];
        pnb_quat rot[64];
        for (int f = 0; f < m.nframes; f++) {
            const float *v = m.values + (size_t)f * (size_t)m.skel.nchannels;
            pnb_fk(&m.skel, v, pos, rot);
            for (int i = 1; i < m.skel.njoints; i++) {
                const float *t = v + m.skel.joints[i].ch_start;
                double t0 = (double)t[0], t1 = (double)t[1], t2 = (double)t[2];
                double want = sqrt(t0 * t0 + t1 * t1 + t2 * t2);
                double got = dist(pos[i], pos[m.skel.joints[i].parent]);
                if (fabs(got - want) > worst) worst = fabs(got - want);
            }
        }
        CHECK_NEAR(worst, 0.0, 1e-6);
        CHECK(st.min_foot_y > -15.0);
    }
    pnb_motion_free(&m);

    /* The T-pose: one frame of zeros.  With displacement, zero translation
     * channels replace the offsets (the BVH rule), so FK must agree with
     * the reference exactly, and the root sits at the origin. */
    snprintf(path, sizeof path, "%s/axis-neuron/cyx69-tpose-disp.bvh", dir);
    CHECK_MSG(pnb_bvh_read(path, &m, NULL, &err) == 0, "%s", err.msg);
    if (m.nframes) {
        CHECK_INT(m.nframes, 1);
        analyse(&m, 1, 0, &st);
        CHECK_NEAR(st.max_fk_diff, 0.0, 1e-9);
        /* Zero rotations with the offsets restored give the T-pose: arms
         * level, at the height of the shoulders. */
        float *f = calloc((size_t)m.skel.nchannels, sizeof *f);
        for (int i = 1; i < m.skel.njoints; i++)
            for (int k = 0; k < 3; k++)
                f[m.skel.joints[i].ch_start + k] = (float)m.skel.joints[i].offset[k];
        pnb_vec3 pos[64];
        pnb_quat rot[64];
        pnb_fk(&m.skel, f, pos, rot);
        int ra = pnb_skeleton_find(&m.skel, "RightArm"), rh = pnb_skeleton_find(&m.skel, "RightHand");
        CHECK(ra > 0 && rh > 0);
        if (ra > 0 && rh > 0) {
            CHECK_NEAR(pos[ra].y, pos[rh].y, 0.5);
            CHECK(pos[rh].x < pos[ra].x - 40.0); /* the right hand is out along -X */
        }
        free(f);
    }
    pnb_motion_free(&m);
}

static void test_bandai(const char *dir)
{
    char folder[4096], path[8192];
    snprintf(folder, sizeof folder, "%s/bandai-namco-1/data", dir);
    DIR *d = opendir(folder);
    CHECK_MSG(d != NULL, "cannot open %s", folder);
    if (!d) return;
    int count = 0;
    double worst = 0, worst_fk = 0;
    char worst_name[256] = "";
    struct dirent *e;
    while ((e = readdir(d)) != NULL) {
        size_t len = strlen(e->d_name);
        if (len < 5 || strcmp(e->d_name + len - 4, ".bvh") != 0) continue;
        snprintf(path, sizeof path, "%s/%s", folder, e->d_name);
        pnb_motion m;
        pnb_err err = {0};
        int rc = pnb_bvh_read(path, &m, NULL, &err);
        CHECK_MSG(rc == 0, "%s", err.msg);
        if (rc != 0) continue;
        CHECK_NEAR(m.rate, 30.0, 1e-9);
        take_stats st;
        analyse(&m, count % 10 == 0, 1, &st);
        if (st.max_len_spread > worst) {
            worst = st.max_len_spread;
            snprintf(worst_name, sizeof worst_name, "%s", e->d_name);
        }
        if (st.max_fk_diff > worst_fk) worst_fk = st.max_fk_diff;
        count++;
        pnb_motion_free(&m);
    }
    closedir(d);
    printf("bandai-namco: %d clips, worst bone-length spread %.3g cm (%s), fk diff %.3g cm\n",
           count, worst, worst_name, worst_fk);
    CHECK_INT(count, 174);
    CHECK(worst < 1e-3);
    CHECK_NEAR(worst_fk, 0.0, 1e-6);
}

int main(void)
{
    const char *dir = check_shared_data();
    if (!dir) return CHECK_SKIP;
    test_axis_takes(dir);
    test_bandai(dir);
    return check_summary("test_fk_shared");
}
