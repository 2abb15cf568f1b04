/* End-to-end tests of `pnbridge train` on a tiny synthetic dataset (PN
 * clips written into PNB_TEST_TMP): two runs with the same seed and
 * thread count write byte-identical model files, another seed does not;
 * every output file exists and the checkpoint loads with its sidecar;
 * the stages run alone; --ema keeps the training and validates the
 * running average; bad options exit 2 and bad data exits 1 with one
 * line on stderr. */
#include "model/checkpoint.h"
#include "model/eval.h"
#include "tests/support/check.h"
#include "tests/support/train_fixture.h"
#include "tests/support/util.h"

#include <fcntl.h>
#include <math.h>
#include <string.h>
#include <sys/wait.h>

static char g_dir[2048], g_data[2100], g_err[2100];
static const char *g_bin;

/* Runs the binary with args (NULL-terminated, without argv[0]); stdout to
 * /dev/null, stderr to g_err.  Returns the exit code, or -1. */
static int run(const char *const *args)
{
    char *argv[64];
    int n = 0;
    argv[n++] = strdup(g_bin);
    for (int i = 0; args[i] && n < 63; i++) argv[n++] = strdup(args[i]);
    argv[n] = NULL;
    fflush(NULL);
    pid_t pid = fork();
    if (pid < 0) return -1;
    if (pid == 0) {
        int e = open(g_err, O_WRONLY | O_CREAT | O_TRUNC, 0644);
        int o = open("/dev/null", O_WRONLY);
        if (e < 0 || o < 0) _exit(127);
        dup2(o, 1);
        dup2(e, 2);
        execv(g_bin, argv);
        _exit(127);
    }
    for (int i = 0; i < n; i++) free(argv[i]);
    int st;
    if (waitpid(pid, &st, 0) != pid) return -1;
    return WIFEXITED(st) ? WEXITSTATUS(st) : -1;
}

static unsigned char *slurp(const char *path, long *n)
{
    size_t len = 0;
    unsigned char *b = (unsigned char *)tu_slurp(path, &len);
    *n = b ? (long)len : -1;
    return b;
}

static int err_lines(void)
{
    long n;
    unsigned char *b = slurp(g_err, &n);
    int lines = 0;
    for (long i = 0; b && i < n; i++) lines += b[i] == '\n';
    free(b);
    return lines;
}

static int err_has(const char *s)
{
    long n;
    unsigned char *b = slurp(g_err, &n);
    int has = b && strstr((const char *)b, s) != NULL;
    free(b);
    return has;
}

static void out_path(char *buf, size_t cap, const char *name, const char *ext)
{
    snprintf(buf, cap, "%s/%s%s", g_dir, name, ext);
}

/* The small architecture every run here uses, so each takes a second. */
#define SMALL "--filters", "8", "--filter-width", "5", "--steps", "3", "--batch", "4", "-q"

static void test_determinism_and_outputs(void)
{
    char o1[2200], o2[2200], o3[2200];
    out_path(o1, sizeof o1, "m1", "");
    out_path(o2, sizeof o2, "m2", "");
    out_path(o3, sizeof o3, "m3", "");
    const char *a1[] = {"train", "--data", g_data, "--map", "pn", "-o", o1, "--epochs", "2",
                        "--seed", "7", "--threads", "1", SMALL, NULL};
    const char *a2[] = {"train", "--data", g_data, "--map", "pn", "-o", o2, "--epochs", "2",
                        "--seed", "7", "--threads", "1", SMALL, NULL};
    const char *a3[] = {"train", "--data", g_data, "--map", "pn", "-o", o3, "--epochs", "2",
                        "--seed", "8", "--threads", "1", SMALL, NULL};
    int rc = run(a1);
    CHECK_INT(rc, 0);
    if (rc != 0) return;
    CHECK_INT(run(a2), 0);
    CHECK_INT(run(a3), 0);
    char p1[2300], p2[2300], p3[2300];
    out_path(p1, sizeof p1, "m1", ".pnm");
    out_path(p2, sizeof p2, "m2", ".pnm");
    out_path(p3, sizeof p3, "m3", ".pnm");
    long n1, n2, n3;
    unsigned char *b1 = slurp(p1, &n1), *b2 = slurp(p2, &n2), *b3 = slurp(p3, &n3);
    CHECK(b1 && b2 && b3);
    if (b1 && b2 && b3) {
        CHECK_INT(n1, n2);
        CHECK_MSG(n1 == n2 && memcmp(b1, b2, (size_t)n1) == 0,
                  "same seed and threads gave different weights");
        CHECK_MSG(n1 != n3 || memcmp(b1, b3, (size_t)n1) != 0,
                  "another seed gave the same weights");
    }
    free(b1);
    free(b2);
    free(b3);
    /* Two OpenBLAS threads: deterministic too, run to run. */
    char o4[2200], o5[2200];
    out_path(o4, sizeof o4, "m4", "");
    out_path(o5, sizeof o5, "m5", "");
    const char *a4[] = {"train", "--data", g_data, "--map", "pn", "-o", o4, "--epochs", "2",
                        "--seed", "7", "--threads", "2", SMALL, NULL};
    const char *a5[] = {"train", "--data", g_data, "--map", "pn", "-o", o5, "--epochs", "2",
                        "--seed", "7", "--threads", "2", SMALL, NULL};
    CHECK_INT(run(a4), 0);
    CHECK_INT(run(a5), 0);
    char p4[2300], p5[2300];
    out_path(p4, sizeof p4, "m4", ".pnm");
    out_path(p5, sizeof p5, "m5", ".pnm");
    long n4, n5;
    unsigned char *b4 = slurp(p4, &n4), *b5 = slurp(p5, &n5);
    CHECK_MSG(b4 && b5 && n4 == n5 && memcmp(b4, b5, (size_t)n4) == 0,
              "same seed with 2 threads gave different weights");
    free(b4);
    free(b5);

    /* Every output exists and is not empty. */
    const char *exts[] = {".pnm", ".json", ".train.csv", ".loss.svg", ".filters.svg"};
    for (size_t i = 0; i < PNB_ARRAY_LEN(exts); i++) {
        char p[2300];
        out_path(p, sizeof p, "m1", exts[i]);
        CHECK_MSG(tu_file_size(p) > 0, "%s missing or empty", p);
    }
    /* The CSV: header, 2 autoencoder epochs, connector epochs 0..2. */
    char pc[2300];
    out_path(pc, sizeof pc, "m1", ".train.csv");
    long nc;
    unsigned char *csv = slurp(pc, &nc);
    if (csv) {
        CHECK(strncmp((const char *)csv, "epoch,stage,train_loss,val_loss,time_s\n", 39) == 0);
        int lines = 0;
        for (long i = 0; i < nc; i++) lines += csv[i] == '\n';
        CHECK_INT(lines, 1 + 2 + 3);
        CHECK(strstr((const char *)csv, "\n1,ae,") && strstr((const char *)csv, "\n0,connector,,"));
    }
    free(csv);
    char ps[2300];
    out_path(ps, sizeof ps, "m1", ".filters.svg");
    long ns;
    unsigned char *svg = slurp(ps, &ns);
    CHECK(svg && strstr((const char *)svg, "<svg") && strstr((const char *)svg, "Near-zero"));
    CHECK(svg && strstr((const char *)svg, "</svg>"));
    free(svg);

    /* The checkpoint loads, with the sidecar this run wrote. */
    nn_connector c;
    nn_sidecar sc;
    pnb_err err = {0};
    rc = nn_model_load(p1, 4, &c, &sc, &err);
    CHECK_MSG(rc == 0, "load: %s", err.msg);
    if (rc == 0) {
        CHECK_INT(c.cfg.m, 8);
        CHECK_INT(c.cfg.w0, 5);
        CHECK_INT(c.cfg.context, 10);
        /* The default canvas: the root hint, not the pinned fill. */
        CHECK_INT(c.cfg.root_hint, 1);
        CHECK_INT(c.cfg.pin_root, 0);
        CHECK_STR(sc.joint_map, "pn");
        CHECK_INT(sc.n_data, 5); /* 6 files, the 5th held out */
        for (int i = 0; i < sc.n_data; i++) CHECK(strstr(sc.data[i], "clip_04") == NULL);
        CHECK(sc.command && strstr(sc.command, "pnbridge train") && strstr(sc.command, "--seed 7"));
        CHECK(isfinite(nn_sidecar_metric(&sc, "ae_val_loss")));
        CHECK(isfinite(nn_sidecar_metric(&sc, "connector_val_loss")));
        CHECK(nn_sidecar_metric(&sc, "connector_val_loss")
              <= nn_sidecar_metric(&sc, "connector_val_loss_hermite"));
        CHECK(isfinite(nn_sidecar_metric(&sc, "val_mpjpe_gap15_cm")));
        CHECK_INT(nn_sidecar_metric(&sc, "val_files"), 1);
        /* The gate's bounds, measured on the training clips' windows:
         * the same figures as measuring the saved model again. */
        CHECK(sc.has_gate && sc.gate.windows > 0 && nn_gate_bounds_check(&sc.gate) == NULL);
        const char *paths[1] = {g_data};
        nn_gate_cal_source cs = {paths, 1, "pn"};
        nn_gate_bounds again;
        CHECK_MSG(nn_eval_gate_calibrate(p1, &cs, 1, 0, &again, &err) == 0, "%s", err.msg);
        CHECK(again.windows == sc.gate.windows && again.novelty_lo == sc.gate.novelty_lo
              && again.novelty_hi == sc.gate.novelty_hi && again.turn_hi == sc.gate.turn_hi
              && again.fast_hi == sc.gate.fast_hi);
        printf("train: gate bounds on %d training windows, novelty %.3g .. %.3g\n",
               sc.gate.windows, sc.gate.novelty_lo, sc.gate.novelty_hi);
        /* The training skeleton, measured on the same clips: the median
         * of the training clips' proportions, each clip's its median pose. */
        nn_skeleton sk;
        nn_gate_bounds bk;
        CHECK(sc.has_skeleton && nn_skeleton_check(&sc.skeleton) == NULL);
        CHECK_MSG(nn_eval_calibrate(p1, &cs, 1, 0, &sk, NULL, &bk, &err) == 0, "%s", err.msg);
        CHECK(memcmp(sk.bones, sc.skeleton.bones, sizeof sk.bones) == 0
              && sk.clips == sc.skeleton.clips && sk.clips > 0);
        CHECK(bk.novelty_hi == sc.gate.novelty_hi);
        /* One source: its own skeleton is the pooled one. */
        CHECK_INT(sc.learnt.n, 1);
        CHECK(memcmp(sc.learnt.s[0].bones, sk.bones, sizeof sk.bones) == 0
              && sc.learnt.s[0].clips == sk.clips);
        nn_connector_free(&c);
        nn_sidecar_free(&sc);
    }
}

static void test_stages(void)
{
    char oa[2200], oc[2200], init[2300];
    out_path(oa, sizeof oa, "ae_only", "");
    out_path(oc, sizeof oc, "conn_only", "");
    out_path(init, sizeof init, "ae_only", ".pnm");
    const char *a[] = {"train", "--data", g_data, "--map", "pn", "-o", oa, "--stage", "ae",
                       "--epochs", "1", SMALL, NULL};
    CHECK_INT(run(a), 0);
    const char *b[] = {"train", "--data", g_data, "--map", "pn", "-o", oc, "--stage",
                       "connector", "--init", init, "--epochs", "1", SMALL, NULL};
    CHECK_INT(run(b), 0);
    /* The connector stage kept the autoencoder's filter bank. */
    nn_connector ca, cb;
    pnb_err err = {0};
    char pc[2300];
    out_path(pc, sizeof pc, "conn_only", ".pnm");
    if (nn_model_load(init, 4, &ca, NULL, &err) == 0) {
        if (nn_model_load(pc, 4, &cb, NULL, &err) == 0) {
            CHECK(memcmp(nn_params_get(&ca.p, 0), nn_params_get(&cb.p, 0),
                         ca.p.t[0].size * sizeof(float)) == 0);
            nn_connector_free(&cb);
        } else {
            CHECK_MSG(0, "load: %s", err.msg);
        }
        nn_connector_free(&ca);
    } else {
        CHECK_MSG(0, "load: %s", err.msg);
    }

}

/* Reads the train_loss and val_loss columns of NAME.train.csv's connector
 * rows 1..n into tr and va; returns the rows read. */
static int conn_losses(const char *name, double *tr, double *va, int n)
{
    char p[2300];
    out_path(p, sizeof p, name, ".train.csv");
    FILE *f = fopen(p, "r");
    if (!f) return 0;
    char line[512];
    int k = 0, ep;
    double t, v;
    while (k < n && fgets(line, sizeof line, f))
        if (sscanf(line, "%d,connector,%lf,%lf", &ep, &t, &v) == 3 && ep == k + 1)
            tr[k] = t, va[k] = v, k++;
    fclose(f);
    return k;
}

/* --l0-lr: the first layer trains, from the filters, while the filter
 * bank (ae.*) stays bit for bit; the header and the sidecar say so.
 * Without it (the ae_only init's own connector) l0 is the filter bank.  On
 * the kata recordings, where a trained epoch is kept (see test_ema). */
static void test_l0_lr(void)
{
    char init[2300], of[2200], pf[2300], kata[2200];
    out_path(init, sizeof init, "ae_only", ".pnm");
    out_path(of, sizeof of, "conn_l0", "");
    out_path(pf, sizeof pf, "conn_l0", ".pnm");
    const char *src = getenv("PNB_SOURCE_DIR");
    snprintf(kata, sizeof kata, "%s/recordings/kata", src && *src ? src : ".");
    const char *f[] = {"train", "--data", kata, "--map", "pn", "-o", of, "--stage", "connector",
                       "--init", init, "--epochs", "1", "--patience", "0", "--seed", "7",
                       "--l0-lr", "0.1", SMALL, "--steps", "80", NULL};
    CHECK_INT(run(f), 0);
    nn_connector ci, cf;
    nn_sidecar sf;
    pnb_err err = {0};
    if (nn_model_load(init, 4, &ci, NULL, &err) != 0) {
        CHECK_MSG(0, "load: %s", err.msg);
        return;
    }
    if (nn_model_load(pf, 4, &cf, &sf, &err) == 0) {
        size_t nw = ci.p.t[0].size * sizeof(float);
        CHECK_INT(ci.cfg.freeze_first, 1);
        CHECK_INT(cf.cfg.freeze_first, 0);
        CHECK(memcmp(nn_params_get(&ci.p, ci.L[0].iw), nn_params_get(&ci.p, 0), nw) == 0);
        CHECK(memcmp(nn_params_get(&cf.p, 0), nn_params_get(&ci.p, 0), nw) == 0);
        CHECK(memcmp(nn_params_get(&cf.p, 1), nn_params_get(&ci.p, 1),
                     ci.p.t[1].size * sizeof(float)) == 0);
        CHECK_MSG(nn_sidecar_metric(&sf, "connector_best_epoch") >= 1, "kept epoch %g",
                  nn_sidecar_metric(&sf, "connector_best_epoch"));
        CHECK_MSG(memcmp(nn_params_get(&cf.p, cf.L[0].iw), nn_params_get(&cf.p, 0), nw) != 0,
                  "--l0-lr: l0.w did not train");
        CHECK_NEAR(nn_sidecar_metric(&sf, "connector_l0_lr"), 0.1, 1e-6);
        nn_connector_free(&cf);
        nn_sidecar_free(&sf);
    } else {
        CHECK_MSG(0, "load: %s", err.msg);
    }
    nn_connector_free(&ci);
    const char *bad[] = {"train", "--data", kata, "-o", of, "--l0-lr", "-1", NULL};
    CHECK_INT(run(bad), 2);
}

/* --ema: the stage validates and keeps a running average of the weights.
 * Training itself is the same (the same train loss, epoch by epoch); what
 * is validated and kept is not; the sidecar records the decay. */
static void test_ema(void)
{
    char init[2300], oa[2200], ob[2200];
    out_path(init, sizeof init, "ae_only", ".pnm");
    out_path(oa, sizeof oa, "plain", "");
    out_path(ob, sizeof ob, "ema", "");
    /* On the project's kata recordings, where the connector beats the
     * Hermite fill within a few steps (on the synthetic clips it never
     * does, so the stage would keep epoch 0); SMALL's --steps 3 is
     * overridden for the same reason. */
    const char *src = getenv("PNB_SOURCE_DIR");
    char kata[2200];
    snprintf(kata, sizeof kata, "%s/recordings/kata", src && *src ? src : ".");
    const char *a[] = {"train", "--data", kata, "--map", "pn", "-o", oa, "--stage", "connector",
                       "--init", init, "--epochs", "3", "--patience", "0", "--seed", "7",
                       SMALL, "--steps", "80", NULL};
    const char *b[] = {"train", "--data", kata, "--map", "pn", "-o", ob, "--stage", "connector",
                       "--init", init, "--epochs", "3", "--patience", "0", "--seed", "7",
                       "--ema", "0.9", SMALL, "--steps", "80", NULL};
    CHECK_INT(run(a), 0);
    CHECK_INT(run(b), 0);
    double ta[3], va[3], tb[3], vb[3];
    CHECK_INT(conn_losses("plain", ta, va, 3), 3);
    CHECK_INT(conn_losses("ema", tb, vb, 3), 3);
    int same_val = 1;
    for (int i = 0; i < 3; i++) {
        CHECK_MSG(ta[i] == tb[i], "epoch %d: train loss %.9g without --ema, %.9g with", i + 1,
                  ta[i], tb[i]);
        same_val &= va[i] == vb[i];
    }
    CHECK_MSG(!same_val, "--ema validated the same weights");
    nn_connector c;
    nn_sidecar sc;
    pnb_err err = {0};
    char pb[2300];
    out_path(pb, sizeof pb, "ema", ".pnm");
    nn_connector ci;
    if (nn_model_load(pb, 4, &c, &sc, &err) == 0) {
        CHECK_NEAR(nn_sidecar_metric(&sc, "connector_ema_decay"), 0.9, 1e-6);
        /* It kept a trained average, not epoch 0's network. */
        CHECK_MSG(nn_sidecar_metric(&sc, "connector_best_epoch") >= 1, "kept epoch %g",
                  nn_sidecar_metric(&sc, "connector_best_epoch"));
        /* What never trains, the autoencoder's filter bank (ae.w0, ae.b0,
         * the detector's) and the frozen first layer (l0.w, l0.b), is the
         * same bit for bit in the average as in the init model. */
        if (nn_model_load(init, 4, &ci, NULL, &err) == 0) {
            for (int t = 0; t < 4; t++)
                CHECK_MSG(memcmp(nn_params_get(&c.p, t), nn_params_get(&ci.p, t),
                                 c.p.t[t].size * sizeof(float)) == 0,
                          "tensor %s moved under --ema", c.p.t[t].name);
            nn_connector_free(&ci);
        } else {
            CHECK_MSG(0, "load: %s", err.msg);
        }
        nn_connector_free(&c);
        nn_sidecar_free(&sc);
    } else {
        CHECK_MSG(0, "load: %s", err.msg);
    }
}

/* Loads pnm with its sidecar: 0, or -1 with the failure counted. */
static int load_model(const char *pnm, nn_connector *c, nn_sidecar *sc)
{
    pnb_err err = {0};
    int rc = nn_model_load(pnm, 4, c, sc, &err);
    CHECK_MSG(rc == 0, "load %s: %s", pnm, err.msg);
    return rc == 0 ? 0 : -1;
}

/* Two sources: the sidecar's training files are each source's own
 * training split (B's sorted files 0 to 3, not its fifth), whatever the
 * files' places in the list of both. */
static void test_two_sources(void)
{
    char bdir[2200], o[2100], pnm[2200], sa[2200], sb[2300];
    snprintf(bdir, sizeof bdir, "%s/b", g_dir);
    mkdir(bdir, 0777);
    for (int i = 0; i < 5; i++) {
        char from[2200], to[2300];
        snprintf(from, sizeof from, "%s/clip_%02d.bvh", g_data, i);
        snprintf(to, sizeof to, "%s/b_clip_%02d.bvh", bdir, i);
        unlink(to);
        CHECK_INT(symlink(from, to), 0);
    }
    out_path(o, sizeof o, "two", "");
    out_path(pnm, sizeof pnm, "two", ".pnm");
    snprintf(sa, sizeof sa, "%s:pn", g_data);
    snprintf(sb, sizeof sb, "%s:pn", bdir);
    const char *a[] = {"train", "--data", sa, "--data", sb, "-o", o, "--epochs", "1", "--seed", "3",
                       SMALL, NULL};
    CHECK_INT(run(a), 0);
    nn_connector c;
    nn_sidecar sc;
    if (load_model(pnm, &c, &sc) != 0) return;
    CHECK_INT(sc.n_data, 9); /* A's 6 less clip_04, B's 5 less b_clip_04 */
    int b03 = 0;
    for (int i = 0; i < sc.n_data; i++) {
        CHECK_MSG(strstr(sc.data[i], "clip_04") == NULL, "a validation file listed: %s",
                  sc.data[i]);
        b03 += strstr(sc.data[i], "b_clip_03") != NULL;
    }
    CHECK_INT(b03, 1);
    nn_connector_free(&c);
    nn_sidecar_free(&sc);
}

/* One long recording trains: cut by time into five pieces, the fifth
 * validating (model/dataset.h), and the sidecar names the file once. */
static void test_one_recording(void)
{
    char dir[2200], file[2300], o[2100], pnm[2200];
    snprintf(dir, sizeof dir, "%s/long", g_dir);
    if (fixture_write_one(dir, 900, file, sizeof file) != 0) {
        CHECK_MSG(0, "cannot write %s", dir);
        return;
    }
    out_path(o, sizeof o, "one", "");
    out_path(pnm, sizeof pnm, "one", ".pnm");
    const char *a[] = {"train", "--data", file, "-o", o, "--epochs", "1", "--filters", "8",
                       "--filter-width", "5", "--steps", "3", "--batch", "4", NULL};
    CHECK_INT(run(a), 0);
    CHECK_MSG(err_has("1 file cut by time into 5 pieces of 6.0 s"), "no line on the pieces");
    nn_connector c;
    nn_sidecar sc;
    if (load_model(pnm, &c, &sc) != 0) return;
    CHECK_INT(sc.n_data, 1);
    CHECK_INT(nn_sidecar_metric(&sc, "val_files"), 1);
    CHECK_INT(nn_sidecar_metric(&sc, "train_files"), 4);
    nn_connector_free(&c);
    nn_sidecar_free(&sc);
}

static void test_errors(void)
{
    char o[2200], miss[2200], empty[2200], few[2200];
    out_path(o, sizeof o, "bad", "");
    /* Usage errors: exit 2 with the usage. */
    const char *bad[][12] = {
        {"train", "--data", g_data, "-o", o, "--epochs", "0", NULL},
        {"train", "--data", g_data, "-o", o, "--epochs", "abc", NULL},
        {"train", "--data", g_data, "-o", o, "--stage", "decoder", NULL},
        {"train", "--data", g_data, "-o", o, "--batch", "0", NULL},
        {"train", "--data", g_data, "-o", o, "--lr", "-1", NULL},
        {"train", "--data", g_data, "-o", o, "--filter-width", "4", NULL},
        {"train", "--data", g_data, "-o", o, "--speeds", "1,x", NULL},
        {"train", "--data", g_data, "-o", o, "--init", "x.pnm", NULL},
        {"train", "--data", g_data, "-o", o, "--frobnicate", NULL},
        {"train", "--data", g_data, "-o", o, "--ema", "1", NULL},
        {"train", "--data", g_data, "-o", o, "--ema", "fast", NULL},
        {"train", "--data", g_data, "-o", o, "--canvas", "free", NULL},
        {"train", "-o", o, NULL},
        {"train", "--data", g_data, NULL},
        {"train", "--data", NULL},
    };
    for (size_t i = 0; i < PNB_ARRAY_LEN(bad); i++) {
        int rc = run(bad[i]);
        CHECK_MSG(rc == 2, "case %zu (%s %s): exit %d, expected 2", i, bad[i][3] ? bad[i][3] : "",
                  bad[i][5] ? bad[i][5] : "", rc);
        CHECK_MSG(err_has("Usage: pnbridge train"), "case %zu: no usage on stderr", i);
    }
    /* Failures: exit 1 with one line naming the problem. */
    out_path(miss, sizeof miss, "no-such-dir", "");
    const char *m[] = {"train", "--data", miss, "-o", o, NULL};
    CHECK_INT(run(m), 1);
    CHECK_INT(err_lines(), 1);
    CHECK(err_has("no-such-dir"));
    out_path(empty, sizeof empty, "empty", "");
    mkdir(empty, 0777);
    const char *e[] = {"train", "--data", empty, "-o", o, NULL};
    CHECK_INT(run(e), 1);
    CHECK_INT(err_lines(), 1);
    CHECK(err_has("no .bvh files"));
    snprintf(few, sizeof few, "%s/clip_00.bvh", g_data);
    const char *f[] = {"train", "--data", few, "-o", o, "-q", NULL};
    CHECK_INT(run(f), 1);
    CHECK_INT(err_lines(), 1);
    CHECK(err_has("cut by time") && err_has("clip_00.bvh"));
    const char *mp[] = {"train", "--data", g_data, "--map", "no-such-map", "-o", o, NULL};
    CHECK_INT(run(mp), 1);
    CHECK_INT(err_lines(), 1);
    CHECK(err_has("no-such-map"));
    const char *od[] = {"train", "--data", g_data, "-o", "/no/such/dir/x", NULL};
    CHECK_INT(run(od), 1);
    CHECK_INT(err_lines(), 1);
    /* A skeleton the map does not fit: the clip and the joints. */
    const char *wm[] = {"train", "--data", g_data, "--map", "bandai-namco", "-o", o, "-q", NULL};
    CHECK_INT(run(wm), 1);
    CHECK_INT(err_lines(), 1);
    CHECK(err_has("clip_00.bvh") && err_has("unknown source joints"));
    const char *h[] = {"train", "--help", NULL};
    CHECK_INT(run(h), 0);
}

/* The largest absolute difference between tensor i of a and of b. */
static double max_diff(const nn_connector *a, const nn_connector *b, int i)
{
    const float *x = nn_params_get(&a->p, i), *y = nn_params_get(&b->p, i);
    double d = 0.0;
    for (size_t k = 0; k < a->p.t[i].size; k++)
        if (fabs((double)x[k] - (double)y[k]) > d) d = fabs((double)x[k] - (double)y[k]);
    return d;
}

/* --init fine-tunes the member's own weights: at a learning rate too small
 * to move them, every hidden and output weight stays the init's, while
 * --init-filters starts those layers afresh from its seed.  A loaded model
 * holds no training memory and refuses a training step. */
static void test_finetune(void)
{
    char init[2300], oa[2200], ob[2200], pa[2300], pb[2300];
    out_path(init, sizeof init, "conn_l0", ".pnm");
    out_path(oa, sizeof oa, "ft_weights", "");
    out_path(ob, sizeof ob, "ft_filters", "");
    out_path(pa, sizeof pa, "ft_weights", ".pnm");
    out_path(pb, sizeof pb, "ft_filters", ".pnm");
    const char *a[] = {"train", "--data", g_data, "--map", "pn", "-o", oa, "--stage",
                       "connector", "--init", init, "--epochs", "1", "--seed", "9", "--lr",
                       "1e-7", SMALL, NULL};
    const char *b[] = {"train", "--data", g_data, "--map", "pn", "-o", ob, "--stage",
                       "connector", "--init", init, "--init-filters", "--epochs", "1",
                       "--seed", "9", "--lr", "1e-7", SMALL, NULL};
    const char *c[] = {"train", "--data", g_data, "--map", "pn", "-o", ob, "--stage",
                       "connector", "--init", init, "--init-member", "1", "--epochs", "1",
                       SMALL, NULL};
    CHECK_INT(run(a), 0);
    CHECK_INT(run(b), 0);
    CHECK_INT(run(c), 1); /* the init has one member */
    nn_connector ci, ca, cb;
    pnb_err err = {0};
    memset(&ca, 0, sizeof ca);
    memset(&cb, 0, sizeof cb);
    int ok = nn_model_load(init, 4, &ci, NULL, &err) == 0
             && nn_model_load(pa, 4, &ca, NULL, &err) == 0
             && nn_model_load(pb, 4, &cb, NULL, &err) == 0;
    CHECK_MSG(ok, "load: %s", err.msg);
    if (ok) {
        int l1 = ci.L[1].iw, out = ci.L[ci.n_layers - 1].iw;
        CHECK_MSG(max_diff(&ca, &ci, l1) < 1e-4 && max_diff(&ca, &ci, out) < 1e-4,
                  "fine-tuned: l1 moved %g, out %g from the init", max_diff(&ca, &ci, l1),
                  max_diff(&ca, &ci, out));
        CHECK_MSG(max_diff(&cb, &ci, l1) > 1e-2, "--init-filters: l1 within %g of the init's",
                  max_diff(&cb, &ci, l1));
        CHECK(ci.p.grads == NULL && ci.p.m == NULL && ci.p.v == NULL);
        const float *win[1] = {nn_params_get(&ci.p, 0)};
        int nz[1] = {4};
        CHECK(nn_connector_train_step(&ci, win, nz, 1, NULL, &err) < 0);
        CHECK(strstr(err.msg, "inference only") != NULL);
    }
    /* Each is empty or loaded: nn_connector_free is safe on both. */
    nn_connector_free(&ci);
    nn_connector_free(&ca);
    nn_connector_free(&cb);
}

int main(void)
{
    g_bin = getenv("PNB_BINARY");
    const char *src = getenv("PNB_SOURCE_DIR");
    if (!g_bin || !*g_bin) {
        printf("SKIP: PNB_BINARY not set\n");
        return CHECK_SKIP;
    }
    char maps[4096];
    snprintf(maps, sizeof maps, "%s/model/maps", src && *src ? src : ".");
    setenv("PNB_MAPS_DIR", maps, 1);
    fixture_dir(g_dir, sizeof g_dir, "train");
    snprintf(g_data, sizeof g_data, "%s/data", g_dir);
    snprintf(g_err, sizeof g_err, "%s/stderr.txt", g_dir);
    int frames[3] = {90, 120, 75};
    const char *tmp = getenv("PNB_TEST_TMP");
    if (tmp && *tmp) mkdir(tmp, 0777);
    mkdir(g_dir, 0777);
    if (fixture_write_set(g_data, 6, frames, 3) != 0) {
        CHECK_MSG(0, "could not write the synthetic clips into %s", g_data);
        return check_summary("test_train");
    }
    test_determinism_and_outputs();
    test_stages();
    test_ema();
    test_l0_lr();
    test_finetune();
    test_two_sources();
    test_one_recording();
    test_errors();
    if (check_fail_count == 0) fixture_remove(g_dir);
    return check_summary("test_train");
}
