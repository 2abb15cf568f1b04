#include "tests/support/train_fixture.h"

/* Writes clip k (seeds the frequencies and phases) of frames frames at
 * rate fps with the PN skeleton (no displacement) to path.  Returns 0. */
static int fixture_write_clip(const char *path, int k, int frames, double rate)
{
    pnb_motion m;
    memset(&m, 0, sizeof m);
    pnb_err err = {0};
    if (pnb_skeleton_builtin(&m.skel, PNB_SKEL_PN, PNB_LAYOUT_NODISP, &err) != 0) {
        fprintf(stderr, "fixture: %s\n", err.msg);
        return -1;
    }
    m.nframes = frames;
    m.rate = rate;
    m.frame_time = 1.0 / rate;
    m.values = calloc((size_t)frames * (size_t)m.skel.nchannels, sizeof(float));
    if (!m.values) {
        pnb_motion_free(&m);
        return -1;
    }
    double w = 1.5 + 0.37 * k, turn = 0.2 * (k % 3 - 1);
    for (int f = 0; f < frames; f++) {
        float *v = m.values + (size_t)f * (size_t)m.skel.nchannels;
        double t = f / rate;
        for (int j = 0; j < m.skel.njoints; j++) {
            const pnb_joint *jt = &m.skel.joints[j];
            for (int c = 0; c < jt->nch; c++) {
                double x;
                switch (jt->ch[c]) {
                case PNB_CH_XPOS: x = 40.0 * sin(0.3 * t + k); break;
                case PNB_CH_YPOS: x = 95.0 + 2.0 * sin(2.0 * w * t); break;
                case PNB_CH_ZPOS: x = 60.0 * t; break;
                case PNB_CH_YROT:
                    x = j == 0 ? 57.29578 * turn * t : 15.0 * sin(w * t + 0.5 * j + k);
                    break;
                default: x = 20.0 * sin(w * t * (1.0 + 0.1 * (j % 5)) + 0.7 * j + c + k); break;
                }
                v[jt->ch_start + c] = (float)x;
            }
        }
    }
    int rc = pnb_bvh_write_file(path, &m, &err);
    if (rc) fprintf(stderr, "fixture: %s\n", err.msg);
    pnb_motion_free(&m);
    return rc;
}

int fixture_write_set(const char *dir, int n, const int *frames, int nf)
{
    char path[4096];
    const char *tmp = getenv("PNB_TEST_TMP");
    if (tmp && *tmp) mkdir(tmp, 0777);
    mkdir(dir, 0777);
    for (int i = 0; i < n; i++) {
        snprintf(path, sizeof path, "%s/clip_%02d.bvh", dir, i);
        if (fixture_write_clip(path, i, frames[i % nf], 30.0) != 0) return -1;
    }
    return 0;
}

int fixture_write_one(const char *dir, int frames, char *path, size_t cap)
{
    if (fixture_write_set(dir, 1, &frames, 1) != 0) return -1;
    snprintf(path, cap, "%s/clip_00.bvh", dir);
    return 0;
}

void fixture_dir(char *out, size_t cap, const char *name)
{
    const char *tmp = getenv("PNB_TEST_TMP");
    snprintf(out, cap, "%s/%s.%ld", tmp && *tmp ? tmp : "/tmp", name, (long)getpid());
}

void fixture_remove(const char *dir)
{
    char cmd[4200];
    if (strchr(dir, '\'')) return;
    snprintf(cmd, sizeof cmd, "rm -rf '%s'", dir);
    if (system(cmd) != 0) fprintf(stderr, "note: could not remove %s\n", dir);
}
