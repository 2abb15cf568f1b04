/* Tests of model/checkpoint and model/sidecar: CRC-32 against its check
 * value, a save/load round trip (weights bit for bit, architecture,
 * sidecar fields, the same inference), and every way a model file or its
 * sidecar can be damaged or foreign, each with the exact message prefix
 * "PATH: <problem>" of checkpoint.h.  The files live in PNB_TEST_TMP.
 */
#include "model/checkpoint.h"
#include "tests/support/check.h"
#include "tests/support/util.h"

#include <cjson/cJSON.h>
#include <errno.h>
#include <stdint.h>
#include <sys/stat.h>

static char g_dir[1024];

static void path_of(char *out, size_t cap, const char *name)
{
    snprintf(out, cap, "%s/%s", g_dir, name);
}

static unsigned char *read_all(const char *path, long *n)
{
    size_t len = 0;
    unsigned char *b = (unsigned char *)tu_slurp(path, &len);
    *n = b ? (long)len : -1;
    return b;
}

static int write_all(const char *path, const void *b, long n)
{
    FILE *f = fopen(path, "wb");
    if (!f) return -1;
    int ok = fwrite(b, 1, (size_t)n, f) == (size_t)n;
    return fclose(f) == 0 && ok ? 0 : -1;
}

/* The number at key of the sidecar of model path, or -1. */
static int json_number(const char *model_path, const char *key)
{
    char json[1200];
    long n;
    if (nn_sidecar_path(model_path, json, sizeof json) < 0) return -1;
    unsigned char *b = read_all(json, &n);
    cJSON *root = b ? cJSON_ParseWithLength((const char *)b, (size_t)n) : NULL;
    const cJSON *v = cJSON_GetObjectItemCaseSensitive(root, key);
    int r = cJSON_IsNumber(v) ? v->valueint : -1;
    cJSON_Delete(root);
    free(b);
    return r;
}

/* A small connector with random weights and a filled-in sidecar. */
static void make_model_hint(nn_connector *c, nn_sidecar *sc, uint64_t seed, int root_hint)
{
    nn_conn_config cfg = nn_conn_defaults();
    cfg.root_hint = root_hint;
    cfg.m = 8;
    cfg.w0 = 5;
    cfg.hidden_width[0] = 6;
    cfg.hidden_width[1] = 4;
    cfg.max_gap = 12;
    cfg.max_batch = 2;
    cfg.freeze_first = 1;
    pnb_err err = {0};
    if (nn_connector_create(c, &cfg, &err) < 0) {
        fprintf(stderr, "create: %s\n", err.msg);
        exit(2);
    }
    nn_rng rng;
    nn_rng_seed(&rng, seed);
    nn_fill_uniform(c->p.params, c->p.total, 0.5f, &rng);
    nn_sidecar_init(sc);
    snprintf(sc->joint_map, sizeof sc->joint_map, "bandai-namco");
    snprintf(sc->model_version, sizeof sc->model_version, "1.0");
    for (int i = 0; i < NN_FEAT; i++) {
        sc->mean[i] = 0.1f * (float)i - 1.3f;
        sc->std[i] = 0.01f + 0.37f * (float)i;
    }
    nn_sidecar_add_data(sc, "../shared/data/bandai-namco-1/dataset-1_walk_normal_001.bvh", &err);
    nn_sidecar_add_data(sc, "synthetic: 40 kata", &err);
    nn_sidecar_set_metric(sc, "ae_val_mse", 0.0123, &err);
    nn_sidecar_set_metric(sc, "connector_val_mse", 1.0 / 3.0, &err);
    const char *argv[] = {"pnbridge", "train", "--out", "model/x y.pnm", "--note=it's"};
    nn_sidecar_set_command(sc, 5, argv, &err);
}

static void make_model(nn_connector *c, nn_sidecar *sc, uint64_t seed)
{
    make_model_hint(c, sc, seed, 0);
}

/* ---- ensembles ------------------------------------------------------------------------- */

/* Weights bit for bit, from the layer after ae.* on. */
static int same_weights(const nn_connector *a, const nn_connector *b)
{
    return a->p.total == b->p.total
           && memcmp(a->p.params, b->p.params, a->p.total * sizeof(float)) == 0;
}

/* Members: three connectors on one filter bank round-trip as one file
 * (version 3, a members count, the CRC over all), nn_model_load takes
 * member 0, one member is written as before, and a member of another
 * shape or filter bank, a damaged member or a sidecar of another member
 * count is refused. */
static void test_members(void)
{
    nn_connector c[3], d[NN_MODEL_MAX_MEMBERS], e, odd;
    nn_sidecar sc, sd, tmp;
    pnb_err err = {0};
    for (int k = 0; k < 3; k++) {
        make_model(&c[k], k ? &tmp : &sc, 10 + (uint64_t)k);
        if (k) nn_sidecar_free(&tmp);
        /* the filter bank of member 0 */
        size_t nf = c[0].p.t[0].size + c[0].p.t[1].size;
        memcpy(c[k].p.params, c[0].p.params, nf * sizeof(float));
    }
    CHECK(nn_sidecar_add_member(&sc, "pnbridge train --seed 10", &err) == 0);
    CHECK(nn_sidecar_add_member(&sc, "pnbridge train --seed 11", &err) == 0);
    CHECK(nn_sidecar_add_member(&sc, "pnbridge train --seed 12", &err) == 0);
    const nn_connector *cs[3] = {&c[0], &c[1], &c[2]};
    char path[1200], one[1200];
    path_of(path, sizeof path, "members.pnm");
    path_of(one, sizeof one, "one.pnm");
    CHECK_MSG(nn_model_save_members(path, cs, 3, &sc, &err) == 0, "%s", err.msg);
    nn_model_header h;
    CHECK(nn_model_read_header(path, &h, &err) == 0);
    CHECK_INT(h.version, NN_MODEL_VERSION_SHARED);
    CHECK_INT(h.members, 3);
    size_t bank = c[0].p.t[0].size + c[0].p.t[1].size;
    CHECK(h.block_bytes == (3 * (uint64_t)c[0].p.total - 2 * bank) * sizeof(float));
    CHECK(tu_file_size(path) == (long)(h.header_bytes + h.block_bytes));

    int n = 0;
    CHECK_MSG(nn_model_load_members(path, 2, d, NN_MODEL_MAX_MEMBERS, &n, &sd, &err) == 0, "%s",
              err.msg);
    CHECK_INT(n, 3);
    for (int k = 0; k < n && k < 3; k++) {
        CHECK_MSG(same_weights(&c[k], &d[k]), "member %d not bit for bit", k);
        CHECK_INT(d[k].cfg.max_batch, 2);
        CHECK(memcmp(d[k].rmean, sd.mean, sizeof d[k].rmean) == 0);
        nn_connector_free(&d[k]);
    }
    CHECK_INT(sd.n_members, 3);
    if (sd.n_members == 3) CHECK_STR(sd.member_command[2], "pnbridge train --seed 12");
    CHECK_INT(json_number(path, "model_format_version"), NN_MODEL_VERSION_SHARED);
    nn_sidecar_free(&sd);
    CHECK(nn_model_load_members(path, 2, d, 2, &n, NULL, &err) < 0);
    CHECK(strstr(err.msg, "3 members, at most 2") != NULL);
    CHECK_MSG(nn_model_load(path, 1, &e, NULL, &err) == 0, "%s", err.msg);
    CHECK(same_weights(&c[0], &e));
    nn_connector_free(&e);

    /* One member: version 1, byte for byte what nn_model_save writes. */
    CHECK(nn_model_save_members(one, cs, 1, &sc, &err) == 0);
    long n1, n2;
    unsigned char *b1 = read_all(one, &n1);
    CHECK(nn_model_save(one, &c[0], &sc, &err) == 0);
    unsigned char *b2 = read_all(one, &n2);
    CHECK(b1 && b2 && n1 == n2 && memcmp(b1, b2, (size_t)n1) == 0);
    CHECK(b1 && b1[8] == 1 && b1[168] == 0);
    free(b1);
    free(b2);
    CHECK(nn_model_read_header(one, &h, &err) == 0 && h.members == 1 && h.version == 1);

    /* Refused members: another filter bank, another shape. */
    c[1].p.params[0] += 1.0f;
    CHECK(nn_model_save_members(path, cs, 3, &sc, &err) < 0);
    CHECK(strstr(err.msg, "member 1 does not match member 0: another autoencoder filter bank")
          != NULL);
    c[1].p.params[0] -= 1.0f;
    make_model_hint(&odd, &tmp, 13, 1);
    nn_sidecar_free(&tmp);
    const nn_connector *cs2[2] = {&c[0], &odd};
    CHECK(nn_model_save_members(path, cs2, 2, &sc, &err) < 0);
    CHECK(strstr(err.msg, "member 1 does not match member 0: another shape") != NULL);
    nn_connector_free(&odd);
    CHECK(nn_model_save_members(path, cs, 0, &sc, &err) < 0);

    /* A damaged last member fails the block's CRC, also for member 0 alone. */
    CHECK(nn_model_save_members(path, cs, 3, &sc, &err) == 0);
    long nb;
    unsigned char *b = read_all(path, &nb);
    if (b) {
        b[nb - 3] ^= 0x40;
        write_all(path, b, nb);
        CHECK(nn_model_load(path, 1, &e, NULL, &err) < 0);
        CHECK(strstr(err.msg, "checksum mismatch") != NULL);
        /* a member count changed after writing fails the header CRC */
        b[nb - 3] ^= 0x40;
        memcpy(b + 168, &(uint32_t){1}, 4);
        write_all(path, b, nb);
        CHECK(nn_model_read_header(path, &h, &err) < 0);
        CHECK(strstr(err.msg, "header checksum mismatch") != NULL);
        free(b);
    }
    /* The sidecar of the three-member file beside a one-member model. */
    CHECK(nn_model_save_members(path, cs, 3, &sc, &err) == 0);
    char json3[1200], json1[1200];
    path_of(json3, sizeof json3, "members.json");
    path_of(json1, sizeof json1, "one.json");
    long nj;
    unsigned char *j = read_all(json3, &nj);
    if (j) write_all(json1, j, nj);
    free(j);
    CHECK(nn_model_load(one, 1, &e, &sd, &err) < 0);
    CHECK(strstr(err.msg, "sidecar does not match its model") != NULL);
    for (int k = 0; k < 3; k++) nn_connector_free(&c[k]);
    nn_sidecar_free(&sc);
}

/* Sets the u32 at off of a model file's bytes and its header CRC again,
 * so the loader's later checks, not the CRC, meet the change. */
static void set_header_u32(unsigned char *b, size_t off, uint32_t v)
{
    uint32_t count, crc;
    memcpy(b + off, &v, 4);
    memcpy(&count, b + 140, 4);
    crc = nn_crc32(0, b, 252);
    crc = nn_crc32(crc, b + NN_MODEL_FIXED_BYTES, (size_t)NN_MODEL_TENSOR_BYTES * count);
    memcpy(b + 252, &crc, 4);
}

/* The filter bank stored once (version 3): the same members as version 2
 * in a file smaller by the bank's floats per member after the first, every
 * member's ae.w0 and ae.b0 member 0's; version 2 files still load; the
 * shared count must be the bank's; a truncated file is refused. */
static void test_shared_bank(void)
{
    nn_connector c[2], d[NN_MODEL_MAX_MEMBERS];
    nn_sidecar sc, tmp, sd;
    pnb_err err = {0};
    make_model(&c[0], &sc, 20);
    make_model(&c[1], &tmp, 21);
    nn_sidecar_free(&tmp);
    size_t bank = c[0].p.t[0].size + c[0].p.t[1].size;
    memcpy(c[1].p.params, c[0].p.params, bank * sizeof(float));
    const nn_connector *cs[2] = {&c[0], &c[1]};
    char v2[1200], v3[1200];
    path_of(v2, sizeof v2, "shared-v2.pnm");
    path_of(v3, sizeof v3, "shared-v3.pnm");
    CHECK_MSG(nn_model_save_format(v2, cs, 2, NN_MODEL_VERSION_MEMBERS, &sc, &err) == 0, "%s",
              err.msg);
    CHECK_MSG(nn_model_save_members(v3, cs, 2, &sc, &err) == 0, "%s", err.msg);
    CHECK(tu_file_size(v2) - tu_file_size(v3) == (long)(bank * sizeof(float)));
    nn_model_header h2, h3;
    CHECK(nn_model_read_header(v2, &h2, &err) == 0 && h2.version == NN_MODEL_VERSION_MEMBERS
          && h2.shared_floats == 0);
    CHECK(nn_model_read_header(v3, &h3, &err) == 0 && h3.version == NN_MODEL_VERSION_SHARED
          && h3.shared_floats == bank && h3.members == 2);
    const char *paths[2] = {v2, v3};
    for (int i = 0; i < 2; i++) {
        int n = 0;
        CHECK_MSG(nn_model_load_members(paths[i], 1, d, NN_MODEL_MAX_MEMBERS, &n, &sd, &err) == 0,
                  "%s: %s", paths[i], err.msg);
        CHECK_INT(n, 2);
        for (int k = 0; k < n && k < 2; k++) {
            CHECK_MSG(same_weights(&c[k], &d[k]), "%s: member %d not bit for bit", paths[i], k);
            nn_connector_free(&d[k]);
        }
        CHECK_INT(json_number(paths[i], "model_format_version"), (int)(i ? 3 : 2));
        nn_sidecar_free(&sd);
    }
    /* The bank once written, each loaded member owns its copy of it. */
    int n = 0;
    CHECK(nn_model_load_members(v3, 1, d, NN_MODEL_MAX_MEMBERS, &n, NULL, &err) == 0 && n == 2);
    if (n == 2) {
        CHECK(d[0].p.params != d[1].p.params);
        CHECK(memcmp(d[1].p.params, c[0].p.params, bank * sizeof(float)) == 0);
        for (int k = 0; k < n; k++) nn_connector_free(&d[k]);
    }
    /* Formats that cannot hold the members. */
    CHECK(nn_model_save_format(v3, cs, 1, NN_MODEL_VERSION_SHARED, &sc, &err) < 0);
    CHECK(strstr(err.msg, "format version 3 cannot hold 1 member") != NULL);
    CHECK(nn_model_save_format(v3, cs, 2, NN_MODEL_VERSION, &sc, &err) < 0);
    CHECK(nn_model_save_format(v3, cs, 2, 4u, &sc, &err) < 0);

    /* The shared count must be the bank's, and present. */
    CHECK(nn_model_save_members(v3, cs, 2, &sc, &err) == 0);
    long nb;
    unsigned char *b = read_all(v3, &nb);
    if (b) {
        set_header_u32(b, 172, (uint32_t)bank - 1);
        write_all(v3, b, nb);
        nn_connector e;
        CHECK(nn_model_load(v3, 1, &e, NULL, &err) < 0);
        CHECK_MSG(strstr(err.msg, "tensor table does not match") != NULL
                  && strstr(err.msg, "shared floats") != NULL, "%s", err.msg);
        set_header_u32(b, 172, 0);
        write_all(v3, b, nb);
        CHECK(nn_model_read_header(v3, &h3, &err) < 0);
        CHECK_MSG(strstr(err.msg, "bad header: no shared filter bank") != NULL, "%s", err.msg);
        /* Cut by one float: the header says more. */
        set_header_u32(b, 172, (uint32_t)bank);
        write_all(v3, b, nb - 4);
        CHECK(nn_model_read_header(v3, &h3, &err) < 0);
        CHECK_MSG(strstr(err.msg, "truncated") != NULL, "%s", err.msg);
        free(b);
    }
    for (int k = 0; k < 2; k++) nn_connector_free(&c[k]);
    nn_sidecar_free(&sc);
}

/* ---- CRC-32, paths ----------------------------------------------------------------- */

static void test_crc_and_paths(void)
{
    CHECK_INT(nn_crc32(0, "123456789", 9), 0xCBF43926u);
    CHECK_INT(nn_crc32(0, "", 0), 0);
    uint32_t part = nn_crc32(0, "1234", 4);
    CHECK_INT(nn_crc32(part, "56789", 5), 0xCBF43926u);
    char p[64];
    CHECK(nn_sidecar_path("model/default.pnm", p, sizeof p) == 0);
    CHECK_STR(p, "model/default.json");
    CHECK(nn_sidecar_path("odd.bin", p, sizeof p) == 0);
    CHECK_STR(p, "odd.bin.json");
    CHECK(nn_sidecar_path("abcdefgh.pnm", p, 13) < 0);
    CHECK(nn_sidecar_path("abcdefgh.pnm", p, 14) == 0);

    nn_sidecar s;
    pnb_err err = {0};
    nn_sidecar_init(&s);
    const char *argv[] = {"pnbridge", "train", "a b", "it's", "--x=1"};
    CHECK(nn_sidecar_set_command(&s, 5, argv, &err) == 0);
    CHECK_STR(s.command, "pnbridge train 'a b' 'it'\\''s' --x=1");
    CHECK(nn_sidecar_set_metric(&s, "loss", 1.0, &err) == 0);
    CHECK(nn_sidecar_set_metric(&s, "loss", 2.0, &err) == 0);
    CHECK_INT(s.n_metrics, 1);
    CHECK_NEAR(nn_sidecar_metric(&s, "loss"), 2.0, 0);
    CHECK(isnan(nn_sidecar_metric(&s, "none")));
    nn_sidecar_free(&s);
    CHECK(s.command == NULL && s.n_metrics == 0);
}

/* ---- round trip ------------------------------------------------------------------------ */

static void test_round_trip(void)
{
    nn_connector c, d;
    nn_sidecar sc, sd;
    pnb_err err = {0};
    make_model(&c, &sc, 1);
    char path[1200];
    path_of(path, sizeof path, "good.pnm");
    CHECK_MSG(nn_model_save(path, &c, &sc, &err) == 0, "%s", err.msg);
    CHECK_MSG(nn_model_load(path, 1, &d, &sd, &err) == 0, "%s", err.msg);
    if (!d.mem) return;
    CHECK_INT(d.p.total, c.p.total);
    CHECK(memcmp(d.p.params, c.p.params, c.p.total * sizeof(float)) == 0);
    CHECK_INT(d.cfg.m, 8);
    CHECK_INT(d.cfg.w0, 5);
    CHECK_INT(d.cfg.n_hidden, 2);
    CHECK_INT(d.cfg.hidden_width[1], 4);
    CHECK_INT(d.cfg.hidden_dilation[1], 4);
    CHECK_INT(d.cfg.max_gap, 12);
    CHECK_INT(d.cfg.context, 10);
    CHECK_INT(d.cfg.rate, 30);
    CHECK_INT(d.cfg.freeze_first, 1);
    CHECK_INT(d.cfg.max_batch, 1);
    CHECK_STR(sd.joint_map, "bandai-namco");
    CHECK_STR(sd.model_version, "1.0");
    CHECK_INT(json_number(path, "model_format_version"), NN_MODEL_VERSION);
    CHECK(memcmp(sd.mean, sc.mean, sizeof sc.mean) == 0);
    CHECK(memcmp(sd.std, sc.std, sizeof sc.std) == 0);
    CHECK_INT(sd.n_data, 2);
    if (sd.n_data == 2) CHECK_STR(sd.data[1], "synthetic: 40 kata");
    CHECK_STR(sd.command, sc.command);
    CHECK(nn_sidecar_metric(&sd, "connector_val_mse") == 1.0 / 3.0);
    CHECK_INT(sd.has_skeleton, 0); /* none written */

    /* The training skeleton round-trips bit for bit; a bad one is not
     * written. */
    nn_sidecar sk;
    nn_sidecar_init(&sk);
    for (int j = 1; j < PNB_MODEL_NJOINTS; j++) sk.skeleton.bones[j] = 0.1 + 1.0 / (3.0 + j);
    sk.skeleton.clips = 140;
    sk.has_skeleton = 1;
    char skp[1200];
    path_of(skp, sizeof skp, "skeleton.pnm");
    CHECK_MSG(nn_model_save(skp, &c, &sk, &err) == 0, "%s", err.msg);
    nn_connector ek;
    nn_sidecar se;
    CHECK_MSG(nn_model_load(skp, 1, &ek, &se, &err) == 0, "%s", err.msg);
    CHECK_INT(se.has_skeleton, 1);
    CHECK(memcmp(se.skeleton.bones, sk.skeleton.bones, sizeof sk.skeleton.bones) == 0);
    CHECK_INT(se.skeleton.clips, 140);
    nn_sidecar_free(&se);
    nn_connector_free(&ek);
    sk.skeleton.bones[PNB_MJ_RIGHT_LEG] = NAN;
    CHECK(nn_model_save(skp, &c, &sk, &err) < 0);
    CHECK_MSG(strstr(err.msg, "skeleton: a bone is not finite") != NULL, "%s", err.msg);
    nn_sidecar_free(&sk);

    /* the loaded model connects exactly as the saved one */
    float x1[10 * NN_FEAT], x2[10 * NN_FEAT], z1[12 * NN_FEAT], z2[12 * NN_FEAT];
    nn_rng rng;
    nn_rng_seed(&rng, 3);
    nn_fill_uniform(x1, PNB_ARRAY_LEN(x1), 1.0f, &rng);
    nn_fill_uniform(x2, PNB_ARRAY_LEN(x2), 1.0f, &rng);
    nn_connector_infer(&c, x1, x2, 12, z1, &err);
    nn_connector_infer(&d, x1, x2, 12, z2, &err);
    CHECK(memcmp(z1, z2, sizeof z1) == 0);

    /* the filter bank for the detector */
    nn_ae ae;
    CHECK(nn_ae_from_connector(&ae, &d, 40, &err) == 0);
    CHECK(memcmp(ae.w0, nn_params_get(&d.p, 0), (size_t)8 * NN_FEAT * 5 * sizeof(float)) == 0);
    nn_ae_free(&ae);

    nn_model_header h;
    CHECK(nn_model_read_header(path, &h, &err) == 0);
    CHECK_INT(h.tensor_count, (uint32_t)c.p.count);
    CHECK_INT(h.block_bytes, c.p.total * sizeof(float));
    CHECK_INT(tu_file_size(path), (long)h.header_bytes + (long)h.block_bytes);
    CHECK_INT(h.header_bytes % 64, 0);

    /* Non-finite statistics are refused before anything is written. */
    char nanp[1200], nanj[1200];
    path_of(nanp, sizeof nanp, "nan.pnm");
    path_of(nanj, sizeof nanj, "nan.json");
    remove(nanp);
    remove(nanj);
    sc.std[9] = NAN;
    CHECK(nn_model_save(nanp, &c, &sc, &err) < 0);
    CHECK(strstr(err.msg, "channel 9") != NULL);
    sc.std[9] = 1.0f;
    nn_sidecar_set_metric(&sc, "bad", (double)INFINITY, &err);
    CHECK(nn_model_save(nanp, &c, &sc, &err) < 0);
    CHECK(strstr(err.msg, "metric bad") != NULL);
    CHECK(tu_file_size(nanp) < 0 && tu_file_size(nanj) < 0);

    /* weights alone, without a sidecar */
    nn_connector e;
    CHECK(nn_model_load(path, 1, &e, NULL, &err) == 0);
    nn_connector_free(&e);

    /* A pinning connector keeps its flag, and loads with its statistics. */
    CHECK_INT(d.cfg.pin_root, 0);
    CHECK_INT(d.cfg.trained_reversed, 0);
    c.cfg.pin_root = 1;
    c.cfg.trained_reversed = 1;
    char pin[1200];
    path_of(pin, sizeof pin, "pin.pnm");
    nn_sidecar_set_metric(&sc, "bad", 0.0, &err);
    CHECK_MSG(nn_model_save(pin, &c, &sc, &err) == 0, "%s", err.msg);
    nn_sidecar sp;
    CHECK_MSG(nn_model_load(pin, 1, &e, &sp, &err) == 0, "%s", err.msg);
    if (e.mem) {
        CHECK_INT(e.cfg.pin_root, 1);
        CHECK_INT(e.cfg.trained_reversed, 1);
        CHECK(e.stats_set && e.rmean[2] == sc.mean[2] && e.rstd[3] == sc.std[3]);
        const float root[4] = {0.2f, 0.0f, 1.5f, 0.3f};
        CHECK(nn_connector_infer_pinned(&e, x1, x2, 12, root, z2, &err) == 0);
        nn_connector_free(&e);
        nn_sidecar_free(&sp);
    }
    nn_connector_free(&c);
    nn_connector_free(&d);
    nn_sidecar_free(&sc);

    /* A root-hint connector keeps its flag and its wider mask filters, and
     * connects as saved, given its target. */
    make_model_hint(&c, &sc, 4, 1);
    CHECK_INT(c.p.t[c.iwm].shape[1], 1 + NN_CONN_HINTS);
    char hint[1200];
    path_of(hint, sizeof hint, "hint.pnm");
    CHECK_MSG(nn_model_save(hint, &c, &sc, &err) == 0, "%s", err.msg);
    nn_sidecar sh;
    CHECK_MSG(nn_model_load(hint, 1, &d, &sh, &err) == 0, "%s", err.msg);
    if (d.mem) {
        CHECK_INT(d.cfg.root_hint, 1);
        CHECK_INT(d.cfg.pin_root, 0);
        CHECK_INT(d.p.t[d.iwm].shape[1], 1 + NN_CONN_HINTS);
        CHECK(memcmp(d.p.params, c.p.params, c.p.total * sizeof(float)) == 0);
        nn_connector_set_stats(&c, sc.mean, sc.std);
        const float root[4] = {0.2f, 0.0f, 1.5f, 0.3f};
        CHECK(nn_connector_infer_pinned(&c, x1, x2, 12, root, z1, &err) == 0);
        CHECK(nn_connector_infer_pinned(&d, x1, x2, 12, root, z2, &err) == 0);
        CHECK(memcmp(z1, z2, sizeof z1) == 0);
        CHECK(nn_connector_infer(&d, x1, x2, 12, z2, &err) < 0);
        CHECK(strstr(err.msg, "root target") != NULL);
        nn_connector_free(&d);
        nn_sidecar_free(&sh);
    }
    nn_connector_free(&c);
    nn_sidecar_free(&sc);
    nn_sidecar_free(&sd);
}

/* ---- damaged and foreign files ---------------------------------------------------------- */

static unsigned char *g_pnm, *g_json;
static long g_pnm_n, g_json_n;
static char g_bad[1200], g_bad_json[1200];

/* Loads g_bad and checks the failure message starts with "WHERE: what". */
static void expect_fail_at(int line, const char *where, const char *what)
{
    nn_connector c;
    nn_sidecar sc;
    pnb_err err = {0};
    int rc = nn_model_load(g_bad, 1, &c, &sc, &err);
    char want[1400];
    snprintf(want, sizeof want, "%s: %s", where, what);
    if (rc == 0 || strncmp(err.msg, want, strlen(want)) != 0) {
        check_fail_count++;
        fprintf(stderr, "%s:%d: FAIL: expected \"%s...\", got rc %d \"%s\"\n", __FILE__, line,
                want, rc, err.msg);
    } else {
        check_pass_count++;
    }
    /* one line, and nothing left allocated */
    CHECK(strchr(err.msg, '\n') == NULL);
    CHECK(c.mem == NULL && c.p.params == NULL && sc.command == NULL && sc.data == NULL);
    if (rc == 0) {
        nn_connector_free(&c);
        nn_sidecar_free(&sc);
    }
}
#define EXPECT_PNM(what) expect_fail_at(__LINE__, g_bad, what)
#define EXPECT_JSON(what) expect_fail_at(__LINE__, g_bad_json, what)

/* Writes g_bad as the good file with n bytes (a copy edited by the caller). */
static void put_pnm(const unsigned char *b, long n)
{
    write_all(g_bad, b, n);
    write_all(g_bad_json, g_json, g_json_n);
}

static void restore(unsigned char *b)
{
    memcpy(b, g_pnm, (size_t)g_pnm_n);
}

static void set_u32(unsigned char *b, size_t off, uint32_t v)
{
    memcpy(b + off, &v, 4);
}

/* Re-seals the header CRC after an edit, so that a later check fires. */
static void reseal(unsigned char *b)
{
    uint32_t count;
    memcpy(&count, b + 140, 4);
    uint32_t crc = nn_crc32(0, b, 252);
    crc = nn_crc32(crc, b + 256, (size_t)NN_MODEL_TENSOR_BYTES * count);
    set_u32(b, 252, crc);
}

static void test_damaged_model(void)
{
    long n = g_pnm_n;
    unsigned char *b = malloc((size_t)n + 64);
    restore(b);

    remove(g_bad);
    EXPECT_PNM("cannot open");
    put_pnm(b, 0);
    EXPECT_PNM("truncated");
    put_pnm(b, 100);
    EXPECT_PNM("truncated");
    put_pnm(b, n - 10);
    EXPECT_PNM("truncated");
    put_pnm(b, 300); /* inside the tensor table */
    EXPECT_PNM("truncated");
    memset(b + n, 0, 4);
    put_pnm(b, n + 4);
    EXPECT_PNM("wrong size");

    b[0] = 'Q';
    put_pnm(b, n);
    EXPECT_PNM("not a pnbridge model (bad magic)");
    put_pnm((const unsigned char *)"{\"json\": true}\n", 15);
    EXPECT_PNM("not a pnbridge model (bad magic)");
    restore(b);
    set_u32(b, 8, 4);
    put_pnm(b, n);
    EXPECT_PNM("unsupported format version 4");
    restore(b);
    set_u32(b, 12, 0x04030201u);
    put_pnm(b, n);
    EXPECT_PNM("wrong byte order");

    /* A damaged header field: the header CRC catches it. */
    restore(b);
    set_u32(b, 28, 9); /* m */
    put_pnm(b, n);
    EXPECT_PNM("header checksum mismatch");
    /* The same edit re-sealed, a consistent but foreign header: the
     * architecture then has other tensor shapes. */
    reseal(b);
    put_pnm(b, n);
    EXPECT_PNM("tensor table does not match");
    restore(b);
    set_u32(b, 140, 0); /* tensor count */
    put_pnm(b, n);
    EXPECT_PNM("bad header");
    restore(b);
    set_u32(b, 20, 1); /* kind */
    reseal(b);
    put_pnm(b, n);
    EXPECT_PNM("bad header");
    restore(b);
    set_u32(b, 132, 0); /* max gap below min gap: the architecture refuses it */
    reseal(b);
    put_pnm(b, n);
    EXPECT_PNM("bad header");
    restore(b);
    b[256 + 1] ^= 0x20; /* a tensor name, re-sealed */
    reseal(b);
    put_pnm(b, n);
    EXPECT_PNM("tensor table does not match");

    /* One flipped bit in the weights. */
    restore(b);
    b[n - 5] ^= 0x01;
    put_pnm(b, n);
    EXPECT_PNM("checksum mismatch");
    free(b);
}

/* Writes g_bad (the good weights) and a sidecar edited by fn. */
static void put_json(void (*fn)(cJSON *root))
{
    write_all(g_bad, g_pnm, g_pnm_n);
    cJSON *root = cJSON_ParseWithLength((const char *)g_json, (size_t)g_json_n);
    fn(root);
    char *t = cJSON_Print(root);
    write_all(g_bad_json, t, (long)strlen(t));
    cJSON_free(t);
    cJSON_Delete(root);
}

static cJSON *feat_array(cJSON *root, const char *name)
{
    return cJSON_GetObjectItem(cJSON_GetObjectItem(root, "features"), name);
}

static void ed_m(cJSON *r)
{
    cJSON_SetNumberValue(cJSON_GetObjectItem(cJSON_GetObjectItem(r, "header"), "m"), 16);
}
static void ed_crc(cJSON *r)
{
    cJSON *c = cJSON_GetObjectItem(cJSON_GetObjectItem(r, "header"), "block_crc32");
    cJSON_SetNumberValue(c, c->valuedouble + 1);
}
static void ed_no_header(cJSON *r)
{
    cJSON_DeleteItemFromObject(r, "header");
}
static void ed_no_feat(cJSON *r)
{
    cJSON_DeleteItemFromObject(r, "features");
}
static void ed_no_std(cJSON *r)
{
    cJSON_DeleteItemFromObject(cJSON_GetObjectItem(r, "features"), "std");
}
static void ed_short_mean(cJSON *r)
{
    cJSON_DeleteItemFromArray(feat_array(r, "mean"), 63);
}
static void ed_long_std(cJSON *r)
{
    cJSON_AddItemToArray(feat_array(r, "std"), cJSON_CreateNumber(1.0));
}
static void ed_null_mean(cJSON *r)
{
    cJSON_ReplaceItemInArray(feat_array(r, "mean"), 7, cJSON_CreateNull());
}
static void ed_zero_std(cJSON *r)
{
    cJSON_ReplaceItemInArray(feat_array(r, "std"), 3, cJSON_CreateNumber(0.0));
}
static void ed_huge_std(cJSON *r)
{
    /* finite as a double, infinite as the float the model uses */
    cJSON_ReplaceItemInArray(feat_array(r, "std"), 5, cJSON_CreateNumber(1e300));
}
static void ed_format(cJSON *r)
{
    cJSON_ReplaceItemInObject(r, "format", cJSON_CreateString("something-else"));
}
static void ed_bad_data(cJSON *r)
{
    cJSON_ReplaceItemInObject(r, "training_data", cJSON_CreateNumber(3));
}
static void ed_format_version(cJSON *r)
{
    cJSON_ReplaceItemInObject(r, "model_format_version", cJSON_CreateNumber(2));
}
static void ed_model_version(cJSON *r)
{
    cJSON_ReplaceItemInObject(r, "model_version", cJSON_CreateNumber(1));
}

/* A skeleton of two bones, and one whose leg bone is 0. */
static void ed_short_skeleton(cJSON *r)
{
    const double b[2] = {0, 0.5};
    cJSON *o = cJSON_AddObjectToObject(r, "skeleton");
    cJSON_AddItemToObject(o, "bones", cJSON_CreateDoubleArray(b, 2));
}

static void ed_zero_leg(cJSON *r)
{
    double b[PNB_MODEL_NJOINTS];
    for (int j = 0; j < PNB_MODEL_NJOINTS; j++) b[j] = j ? 0.25 : 0.0;
    b[PNB_MJ_LEFT_FOOT] = 0.0;
    cJSON *o = cJSON_AddObjectToObject(r, "skeleton");
    cJSON_AddItemToObject(o, "bones", cJSON_CreateDoubleArray(b, PNB_MODEL_NJOINTS));
}

static void test_damaged_sidecar(void)
{
    write_all(g_bad, g_pnm, g_pnm_n);
    remove(g_bad_json);
    EXPECT_JSON("sidecar missing");
    write_all(g_bad_json, "{\"format\": ", 11);
    EXPECT_JSON("sidecar is not valid JSON");
    write_all(g_bad_json, "[1, 2]", 6);
    EXPECT_JSON("sidecar is not valid JSON");
    put_json(ed_format);
    EXPECT_JSON("sidecar is not valid JSON");
    put_json(ed_m);
    EXPECT_JSON("sidecar does not match its model: m is 16 in the sidecar, 8 in the model");
    put_json(ed_crc);
    EXPECT_JSON("sidecar does not match its model: block_crc32");
    put_json(ed_no_header);
    EXPECT_JSON("sidecar does not match its model");
    put_json(ed_no_feat);
    EXPECT_JSON("sidecar has no feature statistics");
    put_json(ed_no_std);
    EXPECT_JSON("sidecar has no feature statistics");
    put_json(ed_short_mean);
    EXPECT_JSON("sidecar feature statistics are bad: mean has 63 values");
    put_json(ed_long_std);
    EXPECT_JSON("sidecar feature statistics are bad: std has 65 values");
    put_json(ed_null_mean);
    EXPECT_JSON("sidecar feature statistics are bad: mean[7] is not a finite number");
    put_json(ed_zero_std);
    EXPECT_JSON("sidecar feature statistics are bad: std[3] = 0 is not > 0");
    put_json(ed_huge_std);
    EXPECT_JSON("sidecar feature statistics are bad: std[5] is not a finite number");
    put_json(ed_bad_data);
    EXPECT_JSON("sidecar has a bad field: training_data");
    put_json(ed_format_version);
    EXPECT_JSON("sidecar does not match its model: model_format_version");
    put_json(ed_model_version);
    EXPECT_JSON("sidecar has a bad field: model_version");
    put_json(ed_short_skeleton);
    EXPECT_JSON("sidecar has a bad field: skeleton.bones is not an array of 21 numbers");
    put_json(ed_zero_leg);
    EXPECT_JSON("sidecar has a bad field: skeleton: a leg bone is 0");

    /* The sidecar of another model (same architecture, other weights). */
    nn_connector c;
    nn_sidecar sc;
    pnb_err err = {0};
    make_model(&c, &sc, 2);
    char other[1200], other_json[1200];
    path_of(other, sizeof other, "other.pnm");
    path_of(other_json, sizeof other_json, "other.json");
    CHECK(nn_model_save(other, &c, &sc, &err) == 0);
    long n;
    unsigned char *oj = read_all(other_json, &n);
    write_all(g_bad, g_pnm, g_pnm_n);
    write_all(g_bad_json, oj, n);
    EXPECT_JSON("sidecar does not match its model: block_crc32");
    free(oj);
    nn_connector_free(&c);
    nn_sidecar_free(&sc);
}

int main(void)
{
    const char *tmp = getenv("PNB_TEST_TMP");
    snprintf(g_dir, sizeof g_dir, "%s/test_checkpoint", tmp && *tmp ? tmp : "/tmp");
    if (tmp && *tmp) mkdir(tmp, 0777);
    if (mkdir(g_dir, 0777) != 0 && errno != EEXIST) {
        fprintf(stderr, "cannot create %s\n", g_dir);
        return 1;
    }
    path_of(g_bad, sizeof g_bad, "bad.pnm");
    path_of(g_bad_json, sizeof g_bad_json, "bad.json");

    test_crc_and_paths();
    test_round_trip();
    test_members();
    test_shared_bank();
    char good[1200], good_json[1200];
    path_of(good, sizeof good, "good.pnm");
    path_of(good_json, sizeof good_json, "good.json");
    g_pnm = read_all(good, &g_pnm_n);
    g_json = read_all(good_json, &g_json_n);
    CHECK(g_pnm != NULL && g_json != NULL);
    if (g_pnm && g_json) {
        test_damaged_model();
        test_damaged_sidecar();
    }
    free(g_pnm);
    free(g_json);
    return check_summary("test_checkpoint");
}
