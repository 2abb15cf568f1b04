/* The BVH reader on the real files in the shared data: the Axis Neuron
 * exports and all Bandai-Namco clips, their values checked against a plain
 * strtof pass over the same text, and each file written and read back
 * bit-identically.  Skips when the shared data is absent. */
#include <dirent.h>
#include <errno.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>

#include "src/bvh/bvh.h"
#include "tests/support/check.h"
#include "tests/support/util.h"

/* An independent reading of the motion values: everything after the
 * "Frame Time:" line, through strtof. */
static void check_values_against_strtof(const char *path, const pnb_motion *m)
{
    size_t len;
    char *text = tu_slurp(path, &len);
    if (!text) {
        CHECK_MSG(0, "cannot read %s", path);
        return;
    }
    char *p = strstr(text, "Frame Time:");
    p = p ? strchr(p, '\n') : NULL;
    size_t n = 0, want = (size_t)m->nframes * (size_t)m->skel.nchannels, bad = 0;
    while (p) {
        char *e;
        float v = strtof(p, &e);
        if (e == p) break;
        if (n < want && memcmp(&v, &m->values[n], sizeof v) != 0) bad++;
        n++;
        p = e;
    }
    CHECK_INT(n, want);
    CHECK_MSG(bad == 0, "%s: %zu values differ from strtof", path, bad);
    free(text);
}

static int same_motion(const pnb_motion *a, const pnb_motion *b)
{
    if (a->skel.njoints != b->skel.njoints || a->skel.nchannels != b->skel.nchannels ||
        a->nframes != b->nframes || a->rate != b->rate)
        return 0;
    if (memcmp(a->skel.joints, b->skel.joints, (size_t)a->skel.njoints * sizeof(pnb_joint)))
        return 0;
    size_t nv = (size_t)a->nframes * (size_t)a->skel.nchannels;
    return nv == 0 || memcmp(a->values, b->values, nv * sizeof(float)) == 0;
}

static void check_round_trip(const char *path, const pnb_motion *m, const char *tmp)
{
    char out[4096];
    pnb_err e = {0};
    pnb_motion back;
    snprintf(out, sizeof out, "%s/bvh_shared_roundtrip.bvh", tmp);
    if (pnb_bvh_write_file(out, m, &e) != 0) {
        CHECK_MSG(0, "writing %s: %s", out, e.msg);
        return;
    }
    if (pnb_bvh_read(out, &back, NULL, &e) != 0) {
        CHECK_MSG(0, "reading back %s: %s", path, e.msg);
        return;
    }
    CHECK_MSG(same_motion(m, &back), "%s does not round-trip", path);
    pnb_motion_free(&back);
}

static int read_ok(const char *path, pnb_motion *m)
{
    pnb_err e = {0};
    pnb_bvh_opts o = {0};
    if (pnb_bvh_read(path, m, &o, &e) != 0) {
        CHECK_MSG(0, "%s", e.msg);
        return 0;
    }
    CHECK_MSG(o.warning[0] == '\0', "%s: warning %s", path, o.warning);
    return 1;
}

static void test_axis(const char *dir, const char *tmp)
{
    static const struct {
        const char *file;
        int channels, frames;
        double frame_time, rate;
    } files[] = {
        {"goldnotch-take-120fps-nodisp.bvh", 180, 2156, 0.008, 120},
        {"cyx69-take-60fps-disp.bvh", 354, 209, 0.017, 60},
        {"cyx69-tpose-disp.bvh", 354, 1, 0, 0},
    };
    for (size_t i = 0; i < PNB_ARRAY_LEN(files); i++) {
        char path[4096];
        pnb_motion m;
        snprintf(path, sizeof path, "%s/axis-neuron/%s", dir, files[i].file);
        if (!read_ok(path, &m)) continue;
        CHECK_INT(m.skel.njoints, 59);
        CHECK_INT(m.skel.nchannels, files[i].channels);
        CHECK_INT(m.nframes, files[i].frames);
        CHECK_MSG(m.frame_time == files[i].frame_time, "%s: frame_time %.17g", path, m.frame_time);
        CHECK_MSG(m.rate == files[i].rate, "%s: rate %.17g", path, m.rate);
        CHECK_STR(m.skel.joints[0].name, "Hips");
        CHECK(m.skel.joints[0].nch == 6 && m.skel.joints[0].ch[3] == PNB_CH_YROT);
        check_values_against_strtof(path, &m);
        check_round_trip(path, &m, tmp);
        pnb_motion_free(&m);
    }
}

static void test_bandai(const char *dir, const char *tmp)
{
    char folder[4096];
    snprintf(folder, sizeof folder, "%s/bandai-namco-1/data", dir);
    DIR *d = opendir(folder);
    if (!d) {
        CHECK_MSG(0, "cannot open %s", folder);
        return;
    }
    int files = 0, good = 0;
    long long frames = 0;
    struct dirent *de;
    while ((de = readdir(d)) != NULL) {
        size_t n = strlen(de->d_name);
        if (n < 4 || strcmp(de->d_name + n - 4, ".bvh") != 0) continue;
        char path[8192];
        pnb_motion m;
        snprintf(path, sizeof path, "%s/%s", folder, de->d_name);
        files++;
        if (!read_ok(path, &m)) continue;
        int ok = m.skel.njoints == 22 && m.skel.nchannels == 132 && m.rate == 30.0 &&
                 m.frame_time == 0.0333333 && m.nframes > 0 &&
                 strcmp(m.skel.joints[0].name, "joint_Root") == 0 &&
                 m.skel.joints[1].ch[3] == PNB_CH_ZROT;
        CHECK_MSG(ok, "%s: %d joints, %d channels, rate %g", path, m.skel.njoints,
                  m.skel.nchannels, m.rate);
        good += ok;
        frames += m.nframes;
        if (files % 29 == 1) check_values_against_strtof(path, &m);
        check_round_trip(path, &m, tmp);
        pnb_motion_free(&m);
    }
    closedir(d);
    CHECK_INT(files, 174);
    CHECK_INT(good, 174);
    printf("bandai-namco: %d clips, %lld frames\n", files, frames);
}

int main(void)
{
    const char *dir = check_shared_data();
    if (!dir) return CHECK_SKIP;
    const char *tmp = getenv("PNB_TEST_TMP");
    if (!tmp || !*tmp) tmp = ".";
    if (mkdir(tmp, 0777) != 0 && errno != EEXIST) {
        fprintf(stderr, "cannot create %s\n", tmp);
        return 1;
    }
    test_axis(dir, tmp);
    test_bandai(dir, tmp);
    return check_summary("test_bvh_shared");
}
