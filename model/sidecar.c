/* The model file's JSON sidecar (see checkpoint.h): what the weights need
 * around them, and the header's key sizes so that a sidecar that belongs
 * to another model file is caught. */
#include "model/checkpoint.h"

#include <cjson/cJSON.h>
#include <errno.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

#define SIDECAR_FORMAT "pnbridge-model-sidecar"
#define SIDECAR_MAX_BYTES (64L << 20)

void nn_sidecar_init(nn_sidecar *s)
{
    memset(s, 0, sizeof *s);
    for (int c = 0; c < NN_FEAT; c++) s->std[c] = 1.0f;
}

void nn_sidecar_free(nn_sidecar *s)
{
    for (int i = 0; i < s->n_data; i++) free(s->data[i]);
    free(s->data);
    for (int i = 0; i < s->n_members; i++) free(s->member_command[i]);
    free(s->member_command);
    free(s->command);
    nn_sidecar_init(s);
}

static char *dup_str(const char *s)
{
    size_t n = strlen(s) + 1;
    char *d = malloc(n);
    if (d) memcpy(d, s, n);
    return d;
}

/* Appends a copy of entry to the list (*list, *n). */
static int add_string(char ***list, int *n, const char *entry, pnb_err *err)
{
    char **d = realloc(*list, (size_t)(*n + 1) * sizeof *d);
    if (!d) return pnb_err_set(err, "sidecar: out of memory");
    *list = d;
    if (!(d[*n] = dup_str(entry))) return pnb_err_set(err, "sidecar: out of memory");
    (*n)++;
    return 0;
}

int nn_sidecar_add_data(nn_sidecar *s, const char *entry, pnb_err *err)
{
    return add_string(&s->data, &s->n_data, entry, err);
}

int nn_sidecar_add_member(nn_sidecar *s, const char *command, pnb_err *err)
{
    return add_string(&s->member_command, &s->n_members, command, err);
}

/* Characters that need no quoting in a POSIX shell word. */
static int shell_plain(const char *a)
{
    if (!*a) return 0;
    for (; *a; a++)
        if (!strchr("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789_./=:,+-@%",
                    *a))
            return 0;
    return 1;
}

int nn_sidecar_set_command(nn_sidecar *s, int argc, const char *const *argv, pnb_err *err)
{
    size_t n = 1;
    for (int i = 0; i < argc; i++) n += 4 * strlen(argv[i]) + 3;
    char *cmd = malloc(n), *q = cmd;
    if (!cmd) return pnb_err_set(err, "sidecar: out of memory");
    for (int i = 0; i < argc; i++) {
        if (i) *q++ = ' ';
        if (shell_plain(argv[i])) {
            size_t l = strlen(argv[i]);
            memcpy(q, argv[i], l);
            q += l;
            continue;
        }
        /* '...' with every ' written as '\'' */
        *q++ = '\'';
        for (const char *a = argv[i]; *a; a++) {
            if (*a == '\'') {
                memcpy(q, "'\\''", 4);
                q += 4;
            } else {
                *q++ = *a;
            }
        }
        *q++ = '\'';
    }
    *q = '\0';
    free(s->command);
    s->command = cmd;
    return 0;
}

int nn_sidecar_set_metric(nn_sidecar *s, const char *name, double value, pnb_err *err)
{
    if (strlen(name) >= sizeof s->metric[0].name)
        return pnb_err_set(err, "sidecar: metric name '%s' too long", name);
    int i = 0;
    while (i < s->n_metrics && strcmp(s->metric[i].name, name) != 0) i++;
    if (i == s->n_metrics) {
        if (s->n_metrics >= NN_SIDECAR_MAX_METRICS)
            return pnb_err_set(err, "sidecar: more than %d metrics", NN_SIDECAR_MAX_METRICS);
        snprintf(s->metric[i].name, sizeof s->metric[i].name, "%s", name);
        s->n_metrics++;
    }
    s->metric[i].value = value;
    return 0;
}

double nn_sidecar_metric(const nn_sidecar *s, const char *name)
{
    for (int i = 0; i < s->n_metrics; i++)
        if (strcmp(s->metric[i].name, name) == 0) return s->metric[i].value;
    return (double)NAN;
}

int nn_sidecar_path(const char *model_path, char *out, size_t cap)
{
    size_t n = strlen(model_path);
    if (n >= 4 && strcmp(model_path + n - 4, ".pnm") == 0) n -= 4;
    if (n + 6 > cap) return -1;
    memcpy(out, model_path, n);
    memcpy(out + n, ".json", 6);
    return 0;
}

/* ---- the header summary -------------------------------------------------------- */

/* The key sizes a sidecar repeats, as (name, value) pairs, so that writing
 * and checking walk one list. */
typedef struct key_size {
    char name[32];
    double value;
} key_size;

static int key_sizes(const nn_model_header *h, key_size *k)
{
    const nn_conn_config *g = &h->cfg;
    int n = 0;
#define KS(nm, v) (snprintf(k[n].name, sizeof k[n].name, "%s", nm), k[n++].value = (double)(v))
    KS("features", h->feat);
    KS("m", g->m);
    KS("w0", g->w0);
    KS("hidden_layers", g->n_hidden);
    for (int i = 0; i < g->n_hidden && i < NN_CONN_MAX_HIDDEN; i++) {
        char nm[32];
        snprintf(nm, sizeof nm, "hidden%d_width", i + 1);
        KS(nm, g->hidden_width[i]);
        snprintf(nm, sizeof nm, "hidden%d_kernel", i + 1);
        KS(nm, g->hidden_kernel[i]);
        snprintf(nm, sizeof nm, "hidden%d_dilation", i + 1);
        KS(nm, g->hidden_dilation[i]);
    }
    KS("out_kernel", g->out_kernel);
    KS("out_dilation", g->out_dilation);
    KS("rate", g->rate);
    KS("context", g->context);
    KS("min_gap", g->min_gap);
    KS("max_gap", g->max_gap);
    if (g->pin_root) KS("pin_root", 1); /* absent in sidecars from before it */
    if (g->trained_reversed) KS("trained_reversed", 1); /* likewise */
    if (g->root_hint) KS("root_hint", 1);               /* likewise */
    if (h->members > 1) KS("members", h->members); /* absent for one */
    if (h->shared_floats) KS("shared_floats", h->shared_floats); /* version 3 only */
    KS("tensors", h->tensor_count);
    KS("block_bytes", h->block_bytes);
    KS("block_crc32", h->block_crc);
#undef KS
    return n;
}

/* ---- writing ------------------------------------------------------------------------ */

/* The sources array; 0 when out of memory. */
static int add_sources(cJSON *root, const nn_sidecar *sc)
{
    cJSON *arr = cJSON_AddArrayToObject(root, "sources");
    for (int i = 0; arr && i < sc->n_sources; i++) {
        const nn_sidecar_source *s = &sc->source[i];
        cJSON *o = cJSON_CreateObject();
        if (!o) return 0;
        cJSON_AddItemToArray(arr, o);
        cJSON_AddStringToObject(o, "path", s->path);
        cJSON_AddStringToObject(o, "map", s->map);
        cJSON_AddStringToObject(o, "licence", s->licence);
        cJSON_AddNumberToObject(o, "train_files", s->train_files);
        cJSON_AddNumberToObject(o, "val_files", s->val_files);
        cJSON_AddNumberToObject(o, "train_frames", s->train_frames);
        cJSON_AddNumberToObject(o, "share", s->share);
        if (isfinite(s->val_loss)) cJSON_AddNumberToObject(o, "val_loss", s->val_loss);
        if (isfinite(s->val_loss_hermite))
            cJSON_AddNumberToObject(o, "val_loss_hermite", s->val_loss_hermite);
    }
    return arr != NULL;
}

/* The gate's bounds, in the order of their JSON names. */
static const char *const gate_keys[8] = {"novelty_lo", "novelty_hi", "turn_lo",  "turn_hi",
                                         "fast_lo",    "fast_hi",    "still_lo", "still_hi"};

static double *gate_field(nn_gate_bounds *b, int i)
{
    double *f[8] = {&b->novelty_lo, &b->novelty_hi, &b->turn_lo,  &b->turn_hi,
                    &b->fast_lo,    &b->fast_hi,    &b->still_lo, &b->still_hi};
    return f[i];
}

/* The gate object; 0 when out of memory. */
static int add_gate(cJSON *root, const nn_sidecar *sc)
{
    nn_gate_bounds b = sc->gate;
    cJSON *o = cJSON_AddObjectToObject(root, "gate");
    for (int i = 0; o && i < 8; i++)
        if (!cJSON_AddNumberToObject(o, gate_keys[i], *gate_field(&b, i))) return 0;
    return o && cJSON_AddNumberToObject(o, "windows", b.windows) != NULL;
}

/* {"bones": [21], "clips"} of sk into o; 0 when out of memory. */
static int fill_skeleton(cJSON *o, const nn_skeleton *sk)
{
    cJSON *a = o ? cJSON_AddArrayToObject(o, "bones") : NULL;
    for (int j = 0; a && j < PNB_MODEL_NJOINTS; j++) {
        /* %.17g reads back to the same double; cJSON's own printing keeps
         * only what its tolerance compares equal. */
        char num[32];
        snprintf(num, sizeof num, "%.17g", sk->bones[j]);
        cJSON *v = cJSON_CreateRaw(num);
        if (!v) return 0;
        cJSON_AddItemToArray(a, v);
    }
    return a && cJSON_AddNumberToObject(o, "clips", sk->clips) != NULL;
}

/* The skeleton object and the skeletons array; 0 when out of memory. */
static int add_skeleton(cJSON *root, const nn_sidecar *sc)
{
    if (sc->has_skeleton && !fill_skeleton(cJSON_AddObjectToObject(root, "skeleton"), &sc->skeleton))
        return 0;
    if (sc->learnt.n == 0) return 1;
    cJSON *a = cJSON_AddArrayToObject(root, "skeletons");
    for (int k = 0; a && k < sc->learnt.n; k++) {
        cJSON *o = cJSON_CreateObject();
        if (!o) return 0;
        cJSON_AddItemToArray(a, o);
        if (!fill_skeleton(o, &sc->learnt.s[k])) return 0;
    }
    return a != NULL;
}

int nn_sidecar_write(const char *json_path, const nn_model_header *h, const nn_sidecar *sc,
                     pnb_err *err)
{
    for (int c = 0; sc && c < NN_FEAT; c++)
        if (!isfinite(sc->mean[c]) || !isfinite(sc->std[c]) || !(sc->std[c] > 0.0f))
            return pnb_err_set(err, "%s: feature statistics of channel %d are not finite "
                               "with std > 0 (mean %g, std %g)", json_path, c,
                               (double)sc->mean[c], (double)sc->std[c]);
    for (int i = 0; sc && i < sc->n_metrics; i++)
        if (!isfinite(sc->metric[i].value))
            return pnb_err_set(err, "%s: metric %s is not finite", json_path,
                               sc->metric[i].name);
    const char *why = sc && sc->has_gate ? nn_gate_bounds_check(&sc->gate) : NULL;
    if (why) return pnb_err_set(err, "%s: gate bounds: %s", json_path, why);
    why = sc && sc->has_skeleton ? nn_skeleton_check(&sc->skeleton) : NULL;
    if (why) return pnb_err_set(err, "%s: skeleton: %s", json_path, why);
    for (int k = 0; sc && k < sc->learnt.n && !why; k++) why = nn_skeleton_check(&sc->learnt.s[k]);
    if (why) return pnb_err_set(err, "%s: skeletons: %s", json_path, why);
    key_size ks[64];
    int nks = key_sizes(h, ks);
    cJSON *root = cJSON_CreateObject(), *hd = cJSON_CreateObject();
    cJSON *feat = cJSON_CreateObject(), *data = cJSON_CreateArray(), *met = cJSON_CreateObject();
    cJSON *mean = cJSON_CreateArray(), *sd = cJSON_CreateArray();
    cJSON *mem = sc && sc->n_members ? cJSON_CreateArray() : NULL;
    int ok = root && hd && feat && data && met && mean && sd && (mem || !sc || !sc->n_members);
    if (!ok) {
        cJSON_Delete(root);
        cJSON_Delete(hd);
        cJSON_Delete(feat);
        cJSON_Delete(data);
        cJSON_Delete(met);
        cJSON_Delete(mean);
        cJSON_Delete(sd);
        cJSON_Delete(mem);
        return pnb_err_set(err, "%s: out of memory", json_path);
    }
    ok = cJSON_AddStringToObject(root, "format", SIDECAR_FORMAT) != NULL;
    ok = ok && cJSON_AddNumberToObject(root, "version", 1) != NULL;
    ok = ok && cJSON_AddNumberToObject(root, "model_format_version", h->version) != NULL;
    if (ok && sc && sc->model_version[0])
        ok = cJSON_AddStringToObject(root, "model_version", sc->model_version) != NULL;
    if (ok && sc && sc->command) ok = cJSON_AddStringToObject(root, "command", sc->command) != NULL;
    ok = ok && cJSON_AddStringToObject(root, "joint_map", sc ? sc->joint_map : "") != NULL;
    cJSON_AddItemToObject(root, "header", hd);
    cJSON_AddItemToObject(root, "features", feat);
    cJSON_AddItemToObject(feat, "mean", mean);
    cJSON_AddItemToObject(feat, "std", sd);
    cJSON_AddItemToObject(root, "training_data", data);
    cJSON_AddItemToObject(root, "metrics", met);
    if (mem) cJSON_AddItemToObject(root, "member_commands", mem);
    if (ok && sc && sc->n_sources > 0) ok = add_sources(root, sc);
    if (ok && sc && sc->has_gate) ok = add_gate(root, sc);
    if (ok && sc && (sc->has_skeleton || sc->learnt.n)) ok = add_skeleton(root, sc);
    ok = ok && cJSON_AddStringToObject(hd, "kind", "connector") != NULL;
    ok = ok && cJSON_AddStringToObject(hd, "first_layer",
                                       h->cfg.freeze_first ? "frozen" : "fine-tuned") != NULL;
    for (int i = 0; ok && i < nks; i++)
        ok = cJSON_AddNumberToObject(hd, ks[i].name, ks[i].value) != NULL;
    for (int c = 0; ok && c < NN_FEAT; c++) {
        /* %.9g is the shortest width that reads back to the same float
         * for every float; written raw, so it is not widened to 17
         * digits of the double. */
        char a[32], b[32];
        snprintf(a, sizeof a, "%.9g", (double)(sc ? sc->mean[c] : 0.0f));
        snprintf(b, sizeof b, "%.9g", (double)(sc ? sc->std[c] : 1.0f));
        cJSON *ja = cJSON_CreateRaw(a), *jb = cJSON_CreateRaw(b);
        ok = ja && jb;
        if (ja) cJSON_AddItemToArray(mean, ja);
        if (jb) cJSON_AddItemToArray(sd, jb);
    }
    for (int i = 0; ok && sc && i < sc->n_data; i++) {
        cJSON *e = cJSON_CreateString(sc->data[i]);
        ok = e != NULL;
        if (e) cJSON_AddItemToArray(data, e);
    }
    for (int i = 0; ok && sc && i < sc->n_metrics; i++)
        ok = cJSON_AddNumberToObject(met, sc->metric[i].name, sc->metric[i].value) != NULL;
    for (int i = 0; ok && mem && i < sc->n_members; i++) {
        cJSON *e = cJSON_CreateString(sc->member_command[i]);
        ok = e != NULL;
        if (e) cJSON_AddItemToArray(mem, e);
    }
    char *text = ok ? cJSON_Print(root) : NULL;
    cJSON_Delete(root);
    if (!text) return pnb_err_set(err, "%s: out of memory", json_path);

    char tmp[4200];
    snprintf(tmp, sizeof tmp, "%s.tmp%ld", json_path, (long)getpid());
    FILE *f = fopen(tmp, "wb");
    if (!f) {
        cJSON_free(text);
        return pnb_err_set(err, "%s: cannot create: %s", tmp, strerror(errno));
    }
    size_t n = strlen(text);
    ok = fwrite(text, 1, n, f) == n && fputc('\n', f) != EOF;
    ok = fflush(f) == 0 && ok;
    ok = fsync(fileno(f)) == 0 && ok;
    ok = fclose(f) == 0 && ok;
    cJSON_free(text);
    if (!ok || rename(tmp, json_path) != 0) {
        int e = errno;
        remove(tmp);
        return pnb_err_set(err, "%s: write failed: %s", json_path, strerror(e));
    }
    return 0;
}

/* ---- reading ------------------------------------------------------------------------ */

/* The whole file, NUL terminated, or NULL with err set. */
static char *slurp(const char *path, size_t *len, pnb_err *err)
{
    FILE *f = fopen(path, "rb");
    if (!f) {
        pnb_err_set(err, "%s: sidecar missing: %s", path, strerror(errno));
        return NULL;
    }
    struct stat st;
    if (fstat(fileno(f), &st) != 0 || !S_ISREG(st.st_mode) || st.st_size > SIDECAR_MAX_BYTES) {
        fclose(f);
        pnb_err_set(err, "%s: sidecar is not valid JSON: not a regular file under 64 MiB", path);
        return NULL;
    }
    size_t n = (size_t)st.st_size;
    char *buf = malloc(n + 1);
    if (!buf || fread(buf, 1, n, f) != n) {
        free(buf);
        fclose(f);
        pnb_err_set(err, "%s: sidecar missing: read error", path);
        return NULL;
    }
    fclose(f);
    buf[n] = '\0';
    *len = n;
    return buf;
}

/* Reads features.NAME (64 finite numbers) into out. */
static int read_stats(const char *path, const cJSON *feat, const char *name, float *out,
                      int positive, pnb_err *err)
{
    const cJSON *a = cJSON_GetObjectItemCaseSensitive(feat, name);
    if (!a) return pnb_err_set(err, "%s: sidecar has no feature statistics: no %s", path, name);
    if (!cJSON_IsArray(a))
        return pnb_err_set(err, "%s: sidecar feature statistics are bad: %s is not an array",
                           path, name);
    int n = cJSON_GetArraySize(a);
    if (n != NN_FEAT)
        return pnb_err_set(err, "%s: sidecar feature statistics are bad: %s has %d values, "
                           "expected %d", path, name, n, NN_FEAT);
    int i = 0;
    const cJSON *e;
    cJSON_ArrayForEach(e, a)
    {
        double v = cJSON_IsNumber(e) ? e->valuedouble : (double)NAN;
        float f = (float)v;
        if (!isfinite(f))
            return pnb_err_set(err, "%s: sidecar feature statistics are bad: %s[%d] is not a "
                               "finite number", path, name, i);
        if (positive && !(f > 0.0f))
            return pnb_err_set(err, "%s: sidecar feature statistics are bad: %s[%d] = %g is "
                               "not > 0", path, name, i, v);
        out[i++] = f;
    }
    return 0;
}

/* The optional array of strings root.NAME into the list (*list, *n). */
static int read_strings(const char *path, const cJSON *root, const char *name, char ***list,
                        int *n, pnb_err *err)
{
    const cJSON *a = cJSON_GetObjectItemCaseSensitive(root, name), *e;
    if (a && !cJSON_IsArray(a))
        return pnb_err_set(err, "%s: sidecar has a bad field: %s", path, name);
    cJSON_ArrayForEach(e, a)
    {
        if (!cJSON_IsString(e))
            return pnb_err_set(err, "%s: sidecar has a bad field: %s", path, name);
        if (add_string(list, n, e->valuestring, err) < 0) return -1;
    }
    return 0;
}

/* The number at o's key, or dflt when it is missing or not a number. */
static double num_or(const cJSON *o, const char *key, double dflt)
{
    const cJSON *v = cJSON_GetObjectItemCaseSensitive(o, key);
    return cJSON_IsNumber(v) ? v->valuedouble : dflt;
}

/* The optional sources array back into sc. */
static int read_sources(const char *path, const cJSON *root, nn_sidecar *sc, pnb_err *err)
{
    const cJSON *arr = cJSON_GetObjectItemCaseSensitive(root, "sources"), *e;
    if (!arr) return 0;
    if (!cJSON_IsArray(arr) || cJSON_GetArraySize(arr) > NN_SIDECAR_MAX_SOURCES)
        return pnb_err_set(err, "%s: sidecar has a bad field: sources", path);
    cJSON_ArrayForEach(e, arr)
    {
        nn_sidecar_source *s = &sc->source[sc->n_sources++];
        const cJSON *p = cJSON_GetObjectItemCaseSensitive(e, "path");
        const cJSON *m = cJSON_GetObjectItemCaseSensitive(e, "map");
        const cJSON *l = cJSON_GetObjectItemCaseSensitive(e, "licence");
        if (!cJSON_IsString(p) || !cJSON_IsString(m) || !cJSON_IsString(l))
            return pnb_err_set(err, "%s: sidecar has a bad field: sources", path);
        snprintf(s->path, sizeof s->path, "%s", p->valuestring);
        snprintf(s->map, sizeof s->map, "%s", m->valuestring);
        snprintf(s->licence, sizeof s->licence, "%s", l->valuestring);
        s->train_files = (int)num_or(e, "train_files", 0.0);
        s->val_files = (int)num_or(e, "val_files", 0.0);
        s->train_frames = num_or(e, "train_frames", 0.0);
        s->share = num_or(e, "share", 0.0);
        s->val_loss = num_or(e, "val_loss", (double)NAN);
        s->val_loss_hermite = num_or(e, "val_loss_hermite", (double)NAN);
    }
    return 0;
}

/* A count kept beside measured values (windows, clips): 0 when absent, -1
 * when not a count the int holds. */
static int count_of(const cJSON *o, const char *key)
{
    double n = num_or(o, key, 0.0);
    return n >= 0.0 && n < 2e9 ? (int)n : -1;
}

/* The optional gate object back into sc: all eight bounds or none. */
static int read_gate(const char *path, const cJSON *root, nn_sidecar *sc, pnb_err *err)
{
    const cJSON *o = cJSON_GetObjectItemCaseSensitive(root, "gate");
    if (!o) return 0;
    if (!cJSON_IsObject(o))
        return pnb_err_set(err, "%s: sidecar has a bad field: gate is not an object", path);
    nn_gate_bounds b = nn_gate_bounds_default();
    for (int i = 0; i < 8; i++) {
        const cJSON *v = cJSON_GetObjectItemCaseSensitive(o, gate_keys[i]);
        if (!cJSON_IsNumber(v))
            return pnb_err_set(err, "%s: sidecar has a bad field: gate.%s is missing or not a "
                               "number", path, gate_keys[i]);
        *gate_field(&b, i) = v->valuedouble;
    }
    b.windows = count_of(o, "windows");
    const char *why = nn_gate_bounds_check(&b);
    if (why) return pnb_err_set(err, "%s: sidecar has a bad field: gate: %s", path, why);
    sc->gate = b;
    sc->has_gate = 1;
    return 0;
}

/* One {"bones": [21], "clips"} object o (named what in errors) into *sk. */
static int parse_skeleton(const char *path, const char *what, const cJSON *o, nn_skeleton *sk,
                          pnb_err *err)
{
    const cJSON *a = cJSON_IsObject(o) ? cJSON_GetObjectItemCaseSensitive(o, "bones") : NULL;
    if (!cJSON_IsArray(a) || cJSON_GetArraySize(a) != PNB_MODEL_NJOINTS)
        return pnb_err_set(err, "%s: sidecar has a bad field: %s.bones is not an array of "
                           "%d numbers", path, what, PNB_MODEL_NJOINTS);
    memset(sk, 0, sizeof *sk);
    int j = 0;
    for (const cJSON *v = a->child; v; v = v->next, j++) {
        if (!cJSON_IsNumber(v))
            return pnb_err_set(err, "%s: sidecar has a bad field: %s.bones[%d] is not a "
                               "number", path, what, j);
        sk->bones[j] = v->valuedouble;
    }
    sk->clips = count_of(o, "clips");
    const char *why = nn_skeleton_check(sk);
    if (why) return pnb_err_set(err, "%s: sidecar has a bad field: %s: %s", path, what, why);
    return 0;
}

/* The optional skeleton object (21 bone lengths) and skeletons array back
 * into sc. */
static int read_skeleton(const char *path, const cJSON *root, nn_sidecar *sc, pnb_err *err)
{
    const cJSON *o = cJSON_GetObjectItemCaseSensitive(root, "skeleton");
    if (o) {
        if (parse_skeleton(path, "skeleton", o, &sc->skeleton, err) < 0) return -1;
        sc->has_skeleton = 1;
    }
    const cJSON *a = cJSON_GetObjectItemCaseSensitive(root, "skeletons");
    if (!a) return 0;
    if (!cJSON_IsArray(a) || cJSON_GetArraySize(a) < 1 ||
        cJSON_GetArraySize(a) > NN_SKELETONS_MAX)
        return pnb_err_set(err, "%s: sidecar has a bad field: skeletons is not an array of 1 to "
                           "%d skeletons", path, NN_SKELETONS_MAX);
    int k = 0;
    for (const cJSON *e = a->child; e; e = e->next, k++) {
        char what[32];
        snprintf(what, sizeof what, "skeletons[%d]", k);
        if (parse_skeleton(path, what, e, &sc->learnt.s[k], err) < 0) return -1;
    }
    sc->learnt.n = k;
    return 0;
}

static int read_fields(const char *path, const cJSON *root, const nn_model_header *h,
                       nn_sidecar *sc, pnb_err *err)
{
    const cJSON *fmt = cJSON_GetObjectItemCaseSensitive(root, "format");
    if (!cJSON_IsString(fmt) || strcmp(fmt->valuestring, SIDECAR_FORMAT) != 0)
        return pnb_err_set(err, "%s: sidecar is not valid JSON: no \"format\": \"%s\"", path,
                           SIDECAR_FORMAT);
    const cJSON *hd = cJSON_GetObjectItemCaseSensitive(root, "header");
    if (!cJSON_IsObject(hd))
        return pnb_err_set(err, "%s: sidecar does not match its model: no header object", path);
    key_size ks[64];
    int nks = key_sizes(h, ks);
    for (int i = 0; i < nks; i++) {
        const cJSON *v = cJSON_GetObjectItemCaseSensitive(hd, ks[i].name);
        if (!cJSON_IsNumber(v))
            return pnb_err_set(err, "%s: sidecar does not match its model: header.%s missing",
                               path, ks[i].name);
        if (v->valuedouble != ks[i].value)
            return pnb_err_set(err, "%s: sidecar does not match its model: %s is %.17g in the "
                               "sidecar, %.17g in the model", path, ks[i].name, v->valuedouble,
                               ks[i].value);
    }
    const cJSON *feat = cJSON_GetObjectItemCaseSensitive(root, "features");
    if (!cJSON_IsObject(feat))
        return pnb_err_set(err, "%s: sidecar has no feature statistics", path);
    if (read_stats(path, feat, "mean", sc->mean, 0, err) < 0
        || read_stats(path, feat, "std", sc->std, 1, err) < 0)
        return -1;

    /* Both are absent in sidecars written before them. */
    const cJSON *fv = cJSON_GetObjectItemCaseSensitive(root, "model_format_version");
    if (fv && (!cJSON_IsNumber(fv) || fv->valuedouble != (double)h->version))
        return pnb_err_set(err, "%s: sidecar does not match its model: model_format_version is "
                           "not the model's %u", path, h->version);
    const cJSON *mv = cJSON_GetObjectItemCaseSensitive(root, "model_version");
    if (mv) {
        if (!cJSON_IsString(mv) || strlen(mv->valuestring) >= sizeof sc->model_version)
            return pnb_err_set(err, "%s: sidecar has a bad field: model_version", path);
        snprintf(sc->model_version, sizeof sc->model_version, "%s", mv->valuestring);
    }
    const cJSON *jm = cJSON_GetObjectItemCaseSensitive(root, "joint_map");
    if (jm) {
        if (!cJSON_IsString(jm) || strlen(jm->valuestring) >= sizeof sc->joint_map)
            return pnb_err_set(err, "%s: sidecar has a bad field: joint_map", path);
        snprintf(sc->joint_map, sizeof sc->joint_map, "%s", jm->valuestring);
    }
    if (read_strings(path, root, "training_data", &sc->data, &sc->n_data, err) < 0
        || read_strings(path, root, "member_commands", &sc->member_command, &sc->n_members,
                        err) < 0)
        return -1;
    const cJSON *e;
    const cJSON *met = cJSON_GetObjectItemCaseSensitive(root, "metrics");
    if (met && !cJSON_IsObject(met))
        return pnb_err_set(err, "%s: sidecar has a bad field: metrics", path);
    cJSON_ArrayForEach(e, met)
    {
        if (!cJSON_IsNumber(e) || !e->string)
            return pnb_err_set(err, "%s: sidecar has a bad field: metrics", path);
        if (nn_sidecar_set_metric(sc, e->string, e->valuedouble, err) < 0) return -1;
    }
    if (read_sources(path, root, sc, err) < 0 || read_gate(path, root, sc, err) < 0
        || read_skeleton(path, root, sc, err) < 0)
        return -1;
    const cJSON *cmd = cJSON_GetObjectItemCaseSensitive(root, "command");
    if (cmd) {
        if (!cJSON_IsString(cmd))
            return pnb_err_set(err, "%s: sidecar has a bad field: command", path);
        if (!(sc->command = dup_str(cmd->valuestring)))
            return pnb_err_set(err, "%s: out of memory", path);
    }
    return 0;
}

int nn_sidecar_read(const char *json_path, const nn_model_header *h, nn_sidecar *sc,
                    pnb_err *err)
{
    nn_sidecar_init(sc);
    size_t len = 0;
    char *text = slurp(json_path, &len, err);
    if (!text) return -1;
    const char *end = NULL;
    cJSON *root = cJSON_ParseWithLengthOpts(text, len, &end, 0);
    if (!root || !cJSON_IsObject(root)) {
        long at = root ? 0 : (end ? (long)(end - text) : -1);
        cJSON_Delete(root);
        free(text);
        if (at >= 0 && !root)
            return pnb_err_set(err, "%s: sidecar is not valid JSON: parse error at byte %ld",
                               json_path, at);
        return pnb_err_set(err, "%s: sidecar is not valid JSON: not an object", json_path);
    }
    int rc = read_fields(json_path, root, h, sc, err);
    cJSON_Delete(root);
    free(text);
    if (rc < 0) nn_sidecar_free(sc);
    return rc;
}

int nn_sidecar_write_gate(const char *pnm_path, const char *json_out, const nn_gate_bounds *b,
                          pnb_err *err)
{
    return nn_sidecar_write_calibration(pnm_path, json_out, b, NULL, NULL, err);
}

int nn_sidecar_write_calibration(const char *pnm_path, const char *json_out,
                                 const nn_gate_bounds *b, const nn_skeleton *sk,
                                 const nn_skeleton_set *learnt, pnb_err *err)
{
    char json[4096];
    nn_model_header h;
    nn_sidecar sc;
    if (nn_sidecar_path(pnm_path, json, sizeof json) < 0)
        return pnb_err_set(err, "%s: path too long", pnm_path);
    if (nn_model_read_header(pnm_path, &h, err) < 0 || nn_sidecar_read(json, &h, &sc, err) < 0)
        return -1;
    sc.gate = *b;
    sc.has_gate = 1;
    if (sk) {
        sc.skeleton = *sk;
        sc.has_skeleton = 1;
    }
    if (learnt) sc.learnt = *learnt;
    int rc = nn_sidecar_write(json_out ? json_out : json, &h, &sc, err);
    nn_sidecar_free(&sc);
    return rc;
}
