/* Tests of model/dataset (file lists, the split, the pipeline, the
 * augmentation, statistics, windows) and of the evaluation helpers in
 * model/train_eval.c (root pinning, the MPJPE of an untrained connector)
 * and model/train_report.c, on synthetic PN clips written into
 * PNB_TEST_TMP. */
#include "model/dataset.h"
#include "model/train.h"
#include "src/bvh/features.h"
#include "src/bvh/resample.h"
#include "tests/support/check.h"
#include "tests/support/train_fixture.h"

static char g_dir[2048], g_map[4096];

static void test_split_rule(void)
{
    int val = 0;
    for (int i = 0; i < 174; i++) val += nn_data_is_val(i);
    CHECK_INT(val, 34);
    CHECK(!nn_data_is_val(0) && !nn_data_is_val(3) && nn_data_is_val(4) && nn_data_is_val(9));
    CHECK(!nn_data_is_val(-1));
}

static void test_list(void)
{
    char **f = NULL, p[4096], q[4096];
    int n = 0;
    pnb_err err = {0};
    /* A directory: only its .bvh files, sorted; a stray file is ignored. */
    snprintf(p, sizeof p, "%s/notes.txt", g_dir);
    FILE *fp = fopen(p, "w");
    if (fp) fclose(fp);
    const char *one[1] = {g_dir};
    CHECK_INT(nn_data_list(one, 1, &f, &n, &err), 0);
    CHECK_INT(n, 6);
    for (int i = 1; i < n; i++) CHECK(strcmp(f[i - 1], f[i]) < 0);
    if (n > 0) CHECK(strstr(f[0], "clip_00.bvh") != NULL);
    nn_data_list_free(f, n);
    /* Files in any order come back sorted. */
    snprintf(p, sizeof p, "%s/clip_03.bvh", g_dir);
    snprintf(q, sizeof q, "%s/clip_01.bvh", g_dir);
    const char *two[2] = {p, q};
    CHECK_INT(nn_data_list(two, 2, &f, &n, &err), 0);
    CHECK_INT(n, 2);
    if (n == 2) CHECK(strstr(f[0], "clip_01") && strstr(f[1], "clip_03"));
    nn_data_list_free(f, n);
    /* A file listed twice, a missing path, an empty directory. */
    const char *dup[2] = {p, p};
    CHECK_INT(nn_data_list(dup, 2, &f, &n, &err), -1);
    CHECK_MSG(strstr(err.msg, "listed twice") != NULL, "got '%s'", err.msg);
    snprintf(q, sizeof q, "%s/missing.bvh", g_dir);
    const char *miss[1] = {q};
    CHECK_INT(nn_data_list(miss, 1, &f, &n, &err), -1);
    CHECK_MSG(strstr(err.msg, "missing.bvh") != NULL, "got '%s'", err.msg);
    snprintf(q, sizeof q, "%s/empty", g_dir);
    mkdir(q, 0777);
    const char *empty[1] = {q};
    CHECK_INT(nn_data_list(empty, 1, &f, &n, &err), -1);
    CHECK_MSG(strstr(err.msg, "no .bvh files") != NULL, "got '%s'", err.msg);
    CHECK(f == NULL && n == 0);
}

/* The fixture's files, sorted, and the PN map; -1 after a failed check. */
static int fixture_files(char ***f, int *n, pnb_jointmap *map)
{
    pnb_err err = {0};
    const char *one[1] = {g_dir};
    if (nn_data_list(one, 1, f, n, &err) != 0 || pnb_jointmap_load(g_map, map, &err) != 0) {
        CHECK_MSG(0, "setup: %s", err.msg);
        return -1;
    }
    return 0;
}

static int load(nn_dataset *ds, int n_files, nn_data_opts *o)
{
    char **f;
    int n;
    pnb_err err = {0};
    pnb_jointmap map;
    if (fixture_files(&f, &n, &map) < 0) return -1;
    int rc = nn_dataset_load(ds, (const char *const *)f, n_files < n ? n_files : n, &map, o, &err);
    if (rc != 0) CHECK_MSG(0, "load: %s", err.msg);
    nn_data_list_free(f, n);
    return rc;
}

/* --train-share: an even share of the training files, the validation
 * file kept. */
static void test_train_share(void)
{
    nn_dataset ds;
    nn_data_opts o = nn_data_defaults();
    o.train_share = 0.5;
    if (load(&ds, 6, &o) != 0) return;
    /* 5 training files at k = 0..4: used when floor((k+1)/2) > floor(k/2),
     * k = 1 and 3, i.e. files 1 and 3; file 4 still validates. */
    CHECK_INT(ds.n_train_files, 2);
    CHECK_INT(ds.n_val_files, 1);
    CHECK_INT(ds.val[0].file, 4);
    CHECK_INT(ds.n_train, 12);
    int used[6] = {0};
    for (int i = 0; i < ds.n_train; i++) used[ds.train[i].file] = 1;
    CHECK(!used[0] && used[1] && !used[2] && used[3] && !used[5]);
    nn_dataset_free(&ds);
    o.train_share = 0.0;
    pnb_err err = {0};
    char **f;
    int n;
    const char *one[1] = {g_dir};
    pnb_jointmap map;
    if (nn_data_list(one, 1, &f, &n, &err) == 0 && pnb_jointmap_load(g_map, &map, &err) == 0) {
        CHECK_INT(nn_dataset_load(&ds, (const char *const *)f, n < 6 ? n : 6, &map, &o, &err), -1);
        CHECK(strstr(err.msg, "training share") != NULL);
        nn_data_list_free(f, n);
    }
}

/* --reverse: every speed and mirror copy also played backwards, so the
 * pose of frame t is the original's at T - 1 - t and the yaw rate changes
 * sign; validation stays as recorded. */
static void test_reverse(void)
{
    nn_dataset ds;
    nn_data_opts o = nn_data_defaults();
    o.reverse = 1;
    if (load(&ds, 6, &o) != 0) return;
    CHECK_INT(ds.n_train, 60); /* 5 files x 3 speeds x 2 mirrors x 2 directions */
    CHECK_INT(ds.n_val, 1);
    CHECK(!ds.val[0].reversed);
    const nn_seq *a = &ds.train[0], *m = &ds.train[1], *r = &ds.train[2], *rm = &ds.train[3];
    CHECK(!a->reversed && !a->mirrored && !m->reversed && m->mirrored);
    CHECK(r->reversed && !r->mirrored && rm->reversed && rm->mirrored);
    CHECK(a->speed == r->speed && ds.train[4].speed != a->speed);
    CHECK_INT(r->T, a->T);
    int T = a->T, rh = PNB_FEAT_SLOT(PNB_MJ_RIGHT_HAND, 1), lf = PNB_FEAT_SLOT(PNB_MJ_LEFT_FOOT, 2);
    double worst = 0.0;
    for (int t = 1; t < T; t++) {
        const float *f = a->feat + (size_t)(T - 1 - t) * NN_FEAT, *g = r->feat + (size_t)t * NN_FEAT;
        const float *fn = a->feat + (size_t)(T - t) * NN_FEAT;
        double d[3] = {f[rh] - g[rh], f[lf] - g[lf], fn[3] + g[3]};
        for (int k = 0; k < 3; k++) worst = fmax(worst, fabs(d[k]));
    }
    CHECK_NEAR(worst, 0.0, 1e-5);
    long sum = 0;
    for (int i = 0; i < ds.n_train; i++) sum += ds.train[i].T;
    CHECK_INT(ds.train_frames, sum);
    nn_dataset_free(&ds);
}

static void test_pipeline(void)
{
    nn_dataset ds;
    nn_data_opts o = nn_data_defaults();
    if (load(&ds, 6, &o) != 0) return;
    /* 6 files: index 4 validates, 5 train, each as 3 speeds x 2 mirrors. */
    CHECK_INT(ds.n_files, 6);
    CHECK_INT(ds.n_val_files, 1);
    CHECK_INT(ds.n_train_files, 5);
    CHECK_INT(ds.n_val, 1);
    CHECK_INT(ds.n_train, 30);
    CHECK_INT(ds.val[0].file, 4);
    CHECK(ds.val[0].pos != NULL && ds.val[0].speed == 1.0f && !ds.val[0].mirrored);
    for (int i = 0; i < ds.n_train; i++) CHECK(!nn_data_is_val(ds.train[i].file));
    /* Speeds: 1 keeps the frames (30 fps in, 30 out), 1.1 shortens. */
    const nn_seq *s0 = &ds.train[0], *s1 = &ds.train[1];
    CHECK_INT(s0->T, ds.file_frames[0]);
    CHECK(s0->speed == 1.0f && !s0->mirrored && s1->mirrored);
    int t11 = pnb_resample_count(ds.file_frames[0], 33.0, 30.0);
    CHECK_INT(ds.train[4].T, t11);
    CHECK(ds.train[4].speed == 1.1f);
    CHECK_INT(ds.train[2].T, pnb_resample_count(ds.file_frames[0], 27.0, 30.0));
    long sum = 0;
    for (int i = 0; i < ds.n_train; i++) sum += ds.train[i].T;
    CHECK_INT(ds.train_frames, sum);
    CHECK_INT(ds.val_frames, ds.file_frames[4]);
    /* Mirroring flips the lateral axis: the hip's sideways velocity and the
     * yaw rate change sign, and the right hand's height is the left
     * hand's. */
    int rh = PNB_FEAT_SLOT(PNB_MJ_RIGHT_HAND, 1), lh = PNB_FEAT_SLOT(PNB_MJ_LEFT_HAND, 1);
    int rhx = PNB_FEAT_SLOT(PNB_MJ_RIGHT_HAND, 0), lhx = PNB_FEAT_SLOT(PNB_MJ_LEFT_HAND, 0);
    double worst = 0.0;
    for (int t = 1; t < s0->T; t++) {
        const float *a = s0->feat + (size_t)t * NN_FEAT, *b = s1->feat + (size_t)t * NN_FEAT;
        double d[5] = {a[0] + b[0], a[3] + b[3], a[rh] - b[lh], a[rhx] + b[lhx], a[2] - b[2]};
        for (int k = 0; k < 5; k++)
            if (fabs(d[k]) > worst) worst = fabs(d[k]);
    }
    CHECK_NEAR(worst, 0.0, 1e-4);
    /* Leg length: the PN thigh + shin. */
    CHECK(s0->leg > 50.0 && s0->leg < 150.0);
    /* Statistics over the training sequences only. */
    pnb_err err = {0};
    CHECK_INT(nn_dataset_stats(&ds, &err), 0);
    double m5 = 0.0, n5 = 0.0;
    for (int i = 0; i < ds.n_train; i++)
        for (int t = 0; t < ds.train[i].T; t++) {
            m5 += (double)ds.train[i].feat[(size_t)t * NN_FEAT + 5];
            n5 += 1.0;
        }
    CHECK_NEAR(ds.mean[5], m5 / n5, 1e-5);
    nn_dataset_standardise(&ds, ds.mean, ds.std);
    CHECK(ds.standardised);
    nn_stats st;
    nn_stats_init(&st, NN_FEAT);
    for (int i = 0; i < ds.n_train; i++) nn_stats_add(&st, ds.train[i].feat, ds.train[i].T);
    float mean[NN_FEAT], sd[NN_FEAT];
    CHECK_INT(nn_stats_finish(&st, 0.0f, mean, sd, &err), 0);
    double wm = 0.0, ws = 0.0;
    for (int c = 0; c < NN_FEAT; c++) {
        if (fabs((double)mean[c]) > wm) wm = fabs((double)mean[c]);
        if (ds.std[c] > NN_STD_FLOOR && fabs((double)sd[c] - 1.0) > ws)
            ws = fabs((double)sd[c] - 1.0);
    }
    CHECK_NEAR(wm, 0.0, 1e-3);
    CHECK_NEAR(ws, 0.0, 1e-3);

    /* Windows: a connector batch shares one gap in range, inside a
     * sequence; the same seed gives the same batch. */
    const float *win[8], *win2[8];
    int nz[8], nz2[8];
    nn_rng r1, r2;
    nn_rng_seed(&r1, 5);
    nn_rng_seed(&r2, 5);
    CHECK_INT(nn_data_conn_batch(ds.train_feat, ds.train_len, ds.n_train, 10, 4, 30, 8, win, nz,
                                 &r1, &err), 0);
    CHECK_INT(nn_data_conn_batch(ds.train_feat, ds.train_len, ds.n_train, 10, 4, 30, 8, win2,
                                 nz2, &r2, &err), 0);
    for (int b = 0; b < 8; b++) {
        CHECK_INT(nz[b], nz[0]);
        CHECK(win[b] == win2[b] && nz[b] == nz2[b]);
        int inside = 0;
        for (int i = 0; i < ds.n_train; i++) {
            const float *s = ds.train_feat[i];
            if (win[b] >= s && win[b] + (size_t)(20 + nz[b]) * NN_FEAT
                                   <= s + (size_t)ds.train_len[i] * NN_FEAT)
                inside = 1;
        }
        CHECK(inside);
    }
    CHECK(nz[0] >= 4 && nz[0] <= 30);
    CHECK_INT(nn_data_ae_batch(ds.train_feat, ds.train_len, ds.n_train, 100000, 2, win, &r1,
                               &err), -1);
    /* The fixed list: starts 0, 8, 16, ... with gaps cycling. */
    nn_winlist wl;
    int gaps[2] = {5, 30}, lens[2] = {60, 30};
    CHECK_INT(nn_data_enum_windows(lens, 2, 10, gaps, 2, 8, &wl, &err), 0);
    /* seq 0: s=0 g5 (25 <= 60), s=8 g30 (58 <= 60), s=16 g5 (41), s=24
     * g30 (74 > 60: stop); seq 1: s=0 g30 (50 > 30: none). */
    CHECK_INT(wl.n, 3);
    if (wl.n == 3) CHECK(wl.start[1] == 8 && wl.gap[1] == 30 && wl.gap[2] == 5);
    nn_winlist_free(&wl);
    nn_dataset_free(&ds);
}

static void test_too_few_files(void)
{
    nn_dataset ds;
    nn_data_opts o = nn_data_defaults();
    char **f;
    int n;
    pnb_err err = {0};
    const char *one[1] = {g_dir};
    pnb_jointmap map;
    CHECK_INT(nn_data_list(one, 1, &f, &n, &err), 0);
    CHECK_INT(pnb_jointmap_load(g_map, &map, &err), 0);
    CHECK_INT(nn_dataset_load(&ds, (const char *const *)f, 4, &map, &o, &err), -1);
    CHECK_MSG(strstr(err.msg, "4 data files of 12.5 s in all") && strstr(err.msg, "cut by time"),
              "got '%s'", err.msg);
    nn_data_list_free(f, n);
}

/* The pieces of a source of few files (nn_data_pieces). */
static void test_pieces_rule(void)
{
    nn_piece *p;
    int n;
    pnb_err err = {0};
    /* The PN takes' lengths: a fifth of 21.5 s is 4.3 s, so the long one
     * gives four pieces of 4.5 s and the short one is one, the fifth. */
    const double pn[2] = {18.0, 3.5};
    CHECK_INT(nn_data_pieces(pn, 2, &p, &n, &err), 0);
    CHECK_INT(n, 5);
    if (n == 5) {
        CHECK(p[0].file == 0 && p[0].t0 == 0.0 && fabs(p[0].t1 - 4.5) < 1e-9);
        CHECK(p[3].file == 0 && fabs(p[3].t1 - 18.0) < 1e-9);
        CHECK(p[4].file == 1 && p[4].t0 == 0.0 && p[4].t1 == 3.5 && nn_data_is_val(4));
    }
    free(p);
    /* A long recording: pieces of 30 s at most. */
    const double rec[1] = {600.0};
    CHECK_INT(nn_data_pieces(rec, 1, &p, &n, &err), 0);
    CHECK_INT(n, 20);
    if (n == 20) CHECK(fabs(p[19].t0 - 570.0) < 1e-9 && p[19].t1 == 600.0);
    free(p);
    /* 100 s: five of 20 s. */
    const double mid[1] = {100.0};
    CHECK_INT(nn_data_pieces(mid, 1, &p, &n, &err), 0);
    CHECK(n == 5 && fabs(p[1].t0 - 20.0) < 1e-9);
    free(p);
    /* Too little, or lengths that make no five pieces of 3 s. */
    const double shortrec[1] = {14.0}, four[4] = {5.0, 5.0, 5.0, 5.0};
    CHECK_INT(nn_data_pieces(shortrec, 1, &p, &n, &err), -1);
    CHECK_MSG(strstr(err.msg, "1 data file of 14.0 s") != NULL, "got '%s'", err.msg);
    CHECK_INT(nn_data_pieces(four, 4, &p, &n, &err), -1);
    CHECK(p == NULL && n == 0);
}

/* One recording of 30 s loads as five pieces of 6 s: four train (each
 * with its speed and mirror copies), the fifth validates, every sequence
 * naming the one file. */
static void test_pieces_load(void)
{
    char dir[2200], path[2300];
    snprintf(dir, sizeof dir, "%s/long", g_dir);
    if (fixture_write_one(dir, 900, path, sizeof path) != 0) {
        CHECK_MSG(0, "cannot write %s", dir);
        return;
    }
    const char *one[1] = {path};
    pnb_jointmap map;
    pnb_err err = {0};
    nn_dataset ds;
    nn_data_opts o = nn_data_defaults();
    CHECK_INT(pnb_jointmap_load(g_map, &map, &err), 0);
    if (nn_dataset_load(&ds, one, 1, &map, &o, &err) != 0) {
        CHECK_MSG(0, "one recording of 30 s: %s", err.msg);
        return;
    }
    int per = o.n_speeds * (o.mirror ? 2 : 1) * (o.reverse ? 2 : 1);
    CHECK_INT(ds.src[0].pieces, 5);
    CHECK(fabs(ds.src[0].piece_s - 6.0) < 0.05);
    CHECK_INT(ds.n_val, 1);
    CHECK_INT(ds.n_train_files, 4);
    CHECK_INT(ds.n_train, 4 * per);
    CHECK_INT(ds.n_files, 1);
    CHECK_INT(ds.file_frames[0], 900);
    /* The validation piece is the last 6 s: 180 frames at the model rate. */
    CHECK_MSG(abs(ds.val[0].T - 180) <= 1, "validation piece of %d frames", ds.val[0].T);
    for (int i = 0; i < ds.n_train; i++) CHECK_INT(ds.train[i].file, 0);
    nn_dataset_free(&ds);
    fixture_remove(dir);
}

static void test_pin_and_mpjpe(void)
{
    nn_dataset ds;
    nn_data_opts o = nn_data_defaults();
    if (load(&ds, 6, &o) != 0) return;
    pnb_err err = {0};
    const nn_seq *s = &ds.val[0];
    int T = 50, f0 = 9, f1 = 40;
    /* Pinning: disturb the root channels of the gap, pin, integrate: the
     * first frame after the gap is back where it was recorded. */
    float *feat = malloc((size_t)T * NN_FEAT * sizeof *feat);
    float *pos = malloc((size_t)T * PNB_MODEL_NJOINTS * 3 * sizeof *pos);
    memcpy(feat, s->feat, (size_t)T * NN_FEAT * sizeof *feat);
    for (int t = f0 + 1; t <= f1; t++) {
        feat[(size_t)t * NN_FEAT + 0] += 0.01f;
        feat[(size_t)t * NN_FEAT + 2] -= 0.02f;
        feat[(size_t)t * NN_FEAT + 3] += 0.01f;
    }
    const float *truth = s->pos, *e = s->pos + (size_t)f1 * PNB_MODEL_NJOINTS * 3;
    double hip[3] = {truth[0], truth[1], truth[2]}, ehip[3] = {e[0], e[1], e[2]};
    double h0 = pnb_heading(truth, 0.0), h1 = pnb_heading(e, 0.0);
    nn_pin_root(feat, T, f0, f1, s->leg, hip, h0, ehip, h1);
    CHECK_INT(pnb_features_to_positions(feat, T, s->leg, hip, h0, pos, &err), 0);
    double worst = 0.0;
    for (int q = 0; q < PNB_MODEL_NJOINTS * 3; q++) {
        double d = fabs((double)pos[(size_t)f1 * PNB_MODEL_NJOINTS * 3 + q] - (double)e[q]);
        if (d > worst) worst = d;
    }
    CHECK_NEAR(worst, 0.0, 0.01);
    CHECK(feat[(size_t)f0 * NN_FEAT + 0] == s->feat[(size_t)f0 * NN_FEAT + 0]);
    free(feat);
    free(pos);

    /* An untrained connector is the Hermite fill, so both integrate to the
     * same error; the interpolations are all finite and positive. */
    nn_dataset_stats(&ds, &err);
    nn_dataset_standardise(&ds, ds.mean, ds.std);
    nn_conn_config cc = nn_conn_defaults();
    cc.m = 8;
    cc.w0 = 5;
    cc.hidden_width[0] = cc.hidden_width[1] = 8;
    nn_connector c;
    CHECK_INT(nn_connector_create(&c, &cc, &err), 0);
    nn_connector_init(&c, 3);
    nn_mpjpe r;
    CHECK_INT(nn_eval_mpjpe(&c, &ds, 15, 5, &r, &err), 0);
    CHECK(r.windows > 0);
    CHECK_NEAR(r.connector_cm, r.hermite_cm, 1e-9);
    CHECK_NEAR(r.connector_pinned_cm, r.hermite_pinned_cm, 1e-9);
    CHECK(r.linear_cm > 0.0 && r.hermite_pos_cm > 0.0 && isfinite(r.linear_cm));
    /* Pinning cannot hurt when the free root drifts (a turning walk). */
    CHECK(r.hermite_pinned_cm <= r.hermite_cm + 1e-9);
    CHECK_INT(nn_eval_mpjpe(&c, &ds, 45, 5, &r, &err), -1);
    nn_connector_free(&c);
    nn_dataset_free(&ds);
}

static void test_near_zero(void)
{
    float w[10] = {1.0f, -0.5f, 0.0f, 1e-4f, -2e-4f, 0.002f, 0.3f, 0.0009f, -1.0f, 0.1f};
    /* max 1, threshold 1e-3: 0, 1e-4, -2e-4, 0.0009 are below. */
    CHECK_NEAR(nn_near_zero_share(w, 10, 1e-3), 0.4, 1e-12);
    CHECK_NEAR(nn_near_zero_share(w, 10, 1e-2), 0.5, 1e-12);
}

/* --data PATH:MAP[:SPLIT]: an existing path is plain, whatever its
 * colons; otherwise the map (and split) are cut off at the last colons. */
static void test_source_parse(void)
{
    nn_source s;
    pnb_err err = {0};
    memset(&s, 0, sizeof s);
    CHECK_INT(nn_source_parse(g_dir, 1, &s, &err), 0);
    CHECK_INT(nn_source_parse("no/colon/here", 1, &s, &err), 0);
    CHECK_INT(nn_source_parse("some/dir:bandai-namco", 0, &s, &err), 1);
    CHECK(strcmp(s.path, "some/dir") == 0 && strcmp(s.map, "bandai-namco") == 0 && s.split == -1);
    CHECK_INT(nn_source_parse("a:b/c:maps/x.json:all", 1, &s, &err), 1);
    CHECK(strcmp(s.path, "a:b/c") == 0 && strcmp(s.map, "maps/x.json") == 0 && s.split == 1);
    CHECK_INT(nn_source_parse("d:pn:val", 1, &s, &err), 1);
    CHECK(strcmp(s.path, "d") == 0 && strcmp(s.map, "pn") == 0 && s.split == 0);
    CHECK_INT(nn_source_parse("d:pn:val", 0, &s, &err), -1);
    CHECK_MSG(strstr(err.msg, "eval only") != NULL, "got '%s'", err.msg);
    CHECK_INT(nn_source_parse("d:", 0, &s, &err), -1);
    CHECK_MSG(strstr(err.msg, "no joint map") != NULL, "got '%s'", err.msg);
    CHECK_INT(nn_source_parse(":pn", 0, &s, &err), -1);
    CHECK_MSG(strstr(err.msg, "no path") != NULL, "got '%s'", err.msg);
    CHECK_INT(nn_source_parse("d:all", 1, &s, &err), -1);
    CHECK_MSG(strstr(err.msg, "no joint map before the split") != NULL, "got '%s'", err.msg);
    /* A path with a colon that exists stays a plain path. */
    char q[4096];
    snprintf(q, sizeof q, "%s/odd:name", g_dir);
    CHECK_INT(mkdir(q, 0777), 0);
    CHECK_INT(nn_source_parse(q, 1, &s, &err), 0);
    rmdir(q);
}

/* Two sources: each split on its own, its sequences in its range, and the
 * mixing rule gives each an equal share of the windows however unequal
 * the sources are. */
static void test_sources(void)
{
    char **f;
    int n;
    pnb_err err = {0};
    pnb_jointmap map;
    if (fixture_files(&f, &n, &map) < 0) return;
    /* Source A: all six files; source B: the first five (one validates
     * in each, the sorted index 4 of each). */
    nn_source_files sf[2] = {{"A", "pn", (const char *const *)f, n, &map},
                             {"B", "pn", (const char *const *)f, 5, &map}};
    nn_data_opts o = nn_data_defaults();
    o.n_speeds = 1;
    o.mirror = 0;
    nn_dataset ds;
    CHECK_MSG(nn_dataset_load_sources(&ds, sf, 2, &o, &err) == 0, "%s", err.msg);
    CHECK_INT(ds.n_sources, 2);
    CHECK_INT(ds.src[0].n_train_files, 5);
    CHECK_INT(ds.src[0].n_val_files, 1);
    CHECK_INT(ds.src[1].n_train_files, 4);
    CHECK_INT(ds.src[1].n_val_files, 1);
    CHECK_INT(ds.src[1].first_train, ds.src[0].n_train);
    CHECK_INT(ds.n_train, ds.src[0].n_train + ds.src[1].n_train);
    for (int i = 0; i < ds.n_train; i++)
        CHECK_INT(ds.train[i].source, i < ds.src[0].n_train ? 0 : 1);
    CHECK(strcmp(ds.src[1].name, "B") == 0);
    /* Windows of 20 frames: count where they come from. */
    nn_rng rng;
    nn_rng_seed(&rng, 7);
    const float *win[16];
    int from[2] = {0, 0};
    for (int k = 0; k < 200; k++) {
        CHECK_INT(nn_data_mixed_ae_batch(&ds, 20, 16, win, &rng, &err), 0);
        for (int b = 0; b < 16; b++)
            for (int i = 0; i < ds.n_train; i++)
                if (win[b] >= ds.train[i].feat &&
                    win[b] < ds.train[i].feat + (size_t)ds.train[i].T * NN_FEAT)
                    from[ds.train[i].source]++;
    }
    CHECK_INT(from[0] + from[1], 3200);
    CHECK_MSG(abs(from[0] - from[1]) < 200, "windows per source %d / %d", from[0], from[1]);
    nn_dataset_free(&ds);
    /* A source with too few files to split names itself. */
    sf[1].n = 3;
    CHECK_INT(nn_dataset_load_sources(&ds, sf, 2, &o, &err), -1);
    CHECK_MSG(strstr(err.msg, "B: 3 data files") != NULL, "got '%s'", err.msg);
    nn_data_list_free(f, n);
}

int main(void)
{
    const char *src = getenv("PNB_SOURCE_DIR");
    snprintf(g_map, sizeof g_map, "%s/model/maps/pn.json", src && *src ? src : ".");
    fixture_dir(g_dir, sizeof g_dir, "dataset");
    int frames[3] = {90, 120, 75};
    if (fixture_write_set(g_dir, 6, frames, 3) != 0) {
        CHECK_MSG(0, "could not write the synthetic clips into %s", g_dir);
        return check_summary("test_dataset");
    }
    test_split_rule();
    test_list();
    test_pipeline();
    test_reverse();
    test_train_share();
    test_too_few_files();
    test_pieces_rule();
    test_pieces_load();
    test_pin_and_mpjpe();
    test_near_zero();
    test_source_parse();
    test_sources();
    if (check_fail_count == 0) fixture_remove(g_dir);
    return check_summary("test_dataset");
}
