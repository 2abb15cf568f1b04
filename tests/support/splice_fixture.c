#include "tests/support/splice_fixture.h"
#include "tests/support/play_client.h"
#include "src/axis/axis.h"

#include <sys/stat.h>
#include <unistd.h>

void sf_frame(const pnb_skeleton *s, int f, double rate, int style, float *v)
{
    double t = f / rate, k = 1.0 + 0.37 * style;
    memset(v, 0, (size_t)s->nchannels * sizeof *v);
    for (int j = 0; j < s->njoints; j++) {
        const pnb_joint *jt = &s->joints[j];
        for (int c = 0; c < jt->nch; c++) {
            float *x = v + jt->ch_start + c;
            int ch = jt->ch[c];
            if (ch == PNB_CH_XPOS) *x = (float)(jt->parent < 0 ? 8 * sin(0.7 * k * t) + 3 * style
                                                               : jt->offset[0]);
            else if (ch == PNB_CH_YPOS) *x = (float)(jt->parent < 0 ? 94 + 1.5 * sin(2 * k * t)
                                                                    : jt->offset[1]);
            else if (ch == PNB_CH_ZPOS) *x = (float)(jt->parent < 0 ? 12 * t * (style % 2 ? -1 : 1)
                                                                    : jt->offset[2]);
            else
                *x = (float)(18 * sin(k * t * (1 + (j + c) % 5) + j + style) +
                             (ch == PNB_CH_YROT && jt->parent < 0 ? 40 * style : 0));
        }
    }
}

int sf_write_take(const char *path, int frames, double rate, int style, pnb_layout layout)
{
    pnb_motion m;
    memset(&m, 0, sizeof m);
    if (pnb_skeleton_builtin(&m.skel, PNB_SKEL_PN, layout, NULL) != 0) return -1;
    m.nframes = frames;
    m.rate = rate;
    m.frame_time = 1.0 / rate;
    m.values = calloc((size_t)frames * (size_t)m.skel.nchannels, sizeof(float));
    if (!m.values) return -1;
    for (int f = 0; f < frames; f++)
        sf_frame(&m.skel, f, rate, style, m.values + (size_t)f * (size_t)m.skel.nchannels);
    pnb_err err;
    int rc = pnb_bvh_write_file(path, &m, &err);
    if (rc) fprintf(stderr, "%s\n", err.msg);
    pnb_motion_free(&m);
    return rc;
}

int sf_write_library(const char *dir, const char *extra)
{
    char p[1024];
    snprintf(p, sizeof p, "%.900s/a.bvh", dir);
    if (sf_write_take(p, 240, 120, 1, PNB_LAYOUT_NODISP)) return -1;
    snprintf(p, sizeof p, "%.900s/b.bvh", dir);
    if (sf_write_take(p, 180, 120, 2, PNB_LAYOUT_NODISP)) return -1;
    snprintf(p, sizeof p, "%.900s/index.json", dir);
    FILE *f = fopen(p, "w");
    if (!f) return -1;
    fprintf(f, "{\"version\": 1, \"segments\": [\n"
               " {\"name\": \"kata-a\", \"file\": \"a.bvh\", \"tags\": [\"strike\"]},\n"
               " {\"name\": \"kata-b\", \"file\": \"b.bvh\"},\n"
               " {\"name\": \"kata-a-part\", \"file\": \"a.bvh\", \"start\": 30, \"end\": 200}%s\n"
               "]}\n", extra);
    return fclose(f) == 0 ? 0 : -1;
}

double sf_bone_error(const pnb_skeleton *s, const float *v)
{
    pnb_vec3 pos[PNB_MAX_JOINTS];
    pnb_quat rot[PNB_MAX_JOINTS];
    pnb_fk(s, v, pos, rot);
    double worst = 0;
    for (int j = 1; j < s->njoints; j++) {
        const double *o = s->joints[j].offset;
        double want = sqrt(o[0] * o[0] + o[1] * o[1] + o[2] * o[2]);
        double got = pnb_vec3_norm(pnb_vec3_sub(pos[j], pos[s->joints[j].parent]));
        if (fabs(got - want) > worst) worst = fabs(got - want);
    }
    return worst;
}

int sf_resolve(void *user, const char *name, char *path, size_t cap, pnb_err *err)
{
    (void)user;
    const char *src = getenv("PNB_SOURCE_DIR");
    snprintf(path, cap, "%s/model/maps/%s.json", src ? src : ".", name);
    FILE *f = fopen(path, "r");
    if (!f) return pnb_err_set(err, "no joint map %s", path);
    fclose(f);
    return 0;
}

int sf_model_path(char *path, size_t cap)
{
    const char *src = getenv("PNB_SOURCE_DIR");
    snprintf(path, cap, "%s/model/default.pnm", src ? src : ".");
    if (access(path, R_OK) == 0) return 0;
    printf("SKIP: no model at %s\n", path);
    return -1;
}

int sf_pn_map(pnb_skeleton *skel, pnb_jointmap *map, pnb_err *err)
{
    char mp[1024];
    if (pnb_skeleton_builtin(skel, PNB_SKEL_PN, PNB_LAYOUT_NODISP, err) != 0 ||
        sf_resolve(NULL, "pn", mp, sizeof mp, err) != 0)
        return -1;
    return pnb_jointmap_load_bound(mp, skel, map, err);
}

int sf_library_dir(const char *tag, char *dir, size_t cap)
{
    if (snprintf(dir, cap, "%s/%s", pc_tmpdir(), tag) >= (int)cap) return -1;
    mkdir(dir, 0755);
    return sf_write_library(dir, "");
}

long sf_encode_binary(const pnb_skeleton *s, const char *name, int k, int style,
                      uint32_t index, uint8_t *buf, size_t cap)
{
    float v[360]; /* the largest Axis layout */
    if (s->nchannels > (int)PNB_ARRAY_LEN(v)) return -1;
    sf_frame(s, k, 120.0, style, v);
    pnb_axis_encoder enc;
    pnb_axis_encoder_init(&enc, PNB_AXIS_BINARY);
    enc.frame_index = index;
    pnb_axis_frame f;
    memset(&f, 0, sizeof f);
    snprintf(f.avatar_name, sizeof f.avatar_name, "%s", name);
    f.nvalues = s->nchannels;
    f.values = v;
    return pnb_axis_encode(&enc, &f, buf, cap);
}
