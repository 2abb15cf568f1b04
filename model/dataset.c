/* Training data: file lists, the BVH -> features pipeline, the split, the
 * augmentation and window sampling.  See dataset.h. */
#include "model/dataset.h"

#include <dirent.h>
#include <errno.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include <strings.h>
#include <sys/stat.h>

#include "model/window.h"
#include "src/bvh/bvh.h"
#include "src/bvh/features.h"
#include "src/bvh/resample.h"

#define NJ3 (PNB_MODEL_NJOINTS * 3)

int nn_data_is_val(int i)
{
    return i >= 0 && i % NN_SPLIT_MOD == NN_SPLIT_VAL;
}

/* How many pieces of at least len seconds a file of sec seconds is cut
 * into (one when it is shorter). */
static int pieces_of(double sec, double len)
{
    double k = floor(sec / len);
    return k < 1.0 ? 1 : k > 1e6 ? 1000000 : (int)k;
}

int nn_data_pieces(const double *seconds, int n, nn_piece **out, int *n_out, pnb_err *err)
{
    *out = NULL;
    *n_out = 0;
    double total = 0.0;
    for (int i = 0; i < n; i++) total += seconds[i] > 0.0 ? seconds[i] : 0.0;
    double len = fmin(total / NN_SPLIT_MOD, NN_PIECE_MAX_S);
    long k = 0;
    for (;;) {
        k = 0;
        for (int i = 0; i < n; i++) k += pieces_of(seconds[i], len);
        if (k >= NN_SPLIT_MOD || len < NN_PIECE_MIN_S) break;
        len *= 0.9;
    }
    if (len < NN_PIECE_MIN_S || k < NN_SPLIT_MOD || k > 1000000)
        return pnb_err_set(err, "%d data file%s of %.1f s in all: fewer than %d files are cut by "
                           "time into at least %d pieces of %.0f s or more (every %dth "
                           "validates), and these make none",
                           n, n == 1 ? "" : "s", total, NN_SPLIT_MOD, NN_SPLIT_MOD,
                           NN_PIECE_MIN_S, NN_SPLIT_MOD);
    nn_piece *p = malloc((size_t)k * sizeof *p);
    if (!p) return pnb_err_set(err, "out of memory for %ld pieces", k);
    int m = 0;
    for (int i = 0; i < n; i++) {
        int ki = pieces_of(seconds[i], len);
        for (int j = 0; j < ki; j++) {
            p[m].file = i;
            p[m].t0 = seconds[i] * j / ki;
            p[m].t1 = seconds[i] * (j + 1) / ki;
            m++;
        }
    }
    *out = p;
    *n_out = m;
    return 0;
}

void nn_piece_frames(const nn_piece *p, double rate, int T, int *a, int *b)
{
    long x = lround(p->t0 * rate), y = lround(p->t1 * rate);
    *a = x < 0 ? 0 : x > T ? T : (int)x;
    *b = y < *a ? *a : y > T ? T : (int)y;
}

/* ---- file lists ------------------------------------------------------------- */

typedef struct strvec {
    char **v;
    int n, cap;
} strvec;

static int strvec_push(strvec *s, const char *a, const char *b, pnb_err *err)
{
    if (s->n == s->cap) {
        int cap = s->cap ? 2 * s->cap : 64;
        char **v = realloc(s->v, (size_t)cap * sizeof *v);
        if (!v) return pnb_err_set(err, "out of memory listing files");
        s->v = v;
        s->cap = cap;
    }
    size_t la = strlen(a), lb = b ? strlen(b) : 0;
    int slash = b && la > 0 && a[la - 1] != '/';
    char *p = malloc(la + lb + 2);
    if (!p) return pnb_err_set(err, "out of memory listing files");
    memcpy(p, a, la);
    if (slash) p[la++] = '/';
    if (b) memcpy(p + la, b, lb);
    p[la + lb] = '\0';
    s->v[s->n++] = p;
    return 0;
}

static int cmp_str(const void *a, const void *b)
{
    return strcmp(*(const char *const *)a, *(const char *const *)b);
}

static int has_bvh_suffix(const char *name)
{
    size_t n = strlen(name);
    return n > 4 && strcasecmp(name + n - 4, ".bvh") == 0;
}

static int list_dir(const char *dir, strvec *out, pnb_err *err)
{
    DIR *d = opendir(dir);
    if (!d) return pnb_err_set(err, "%s: %s", dir, strerror(errno));
    int found = 0, rc = 0;
    struct dirent *e;
    while ((e = readdir(d)) != NULL) {
        if (e->d_name[0] == '.' || !has_bvh_suffix(e->d_name)) continue;
        if (strvec_push(out, dir, e->d_name, err) < 0) {
            rc = -1;
            break;
        }
        /* Only regular files (or links to them) count. */
        struct stat st;
        if (stat(out->v[out->n - 1], &st) != 0 || !S_ISREG(st.st_mode)) {
            free(out->v[--out->n]);
            continue;
        }
        found++;
    }
    closedir(d);
    if (rc == 0 && found == 0) return pnb_err_set(err, "%s: no .bvh files in this directory", dir);
    return rc;
}

void nn_data_list_free(char **files, int n_files)
{
    for (int i = 0; i < n_files; i++) free(files[i]);
    free(files);
}

int nn_data_list(const char *const *paths, int n, char ***files, int *n_files, pnb_err *err)
{
    strvec s = {0};
    *files = NULL;
    *n_files = 0;
    if (n <= 0) return pnb_err_set(err, "no data given");
    for (int i = 0; i < n; i++) {
        struct stat st;
        if (stat(paths[i], &st) != 0) {
            pnb_err_set(err, "%s: %s", paths[i], strerror(errno));
            goto fail;
        }
        if (S_ISDIR(st.st_mode)) {
            if (list_dir(paths[i], &s, err) < 0) goto fail;
        } else if (S_ISREG(st.st_mode)) {
            if (strvec_push(&s, paths[i], NULL, err) < 0) goto fail;
        } else {
            pnb_err_set(err, "%s: not a file or directory", paths[i]);
            goto fail;
        }
    }
    qsort(s.v, (size_t)s.n, sizeof *s.v, cmp_str);
    for (int i = 1; i < s.n; i++)
        if (strcmp(s.v[i - 1], s.v[i]) == 0) {
            pnb_err_set(err, "%s: listed twice", s.v[i]);
            goto fail;
        }
    *files = s.v;
    *n_files = s.n;
    return 0;
fail:
    nn_data_list_free(s.v, s.n);
    return -1;
}

/* ---- sources ------------------------------------------------------------------ */

int nn_source_parse(const char *arg, int allow_split, nn_source *src, pnb_err *err)
{
    struct stat st;
    const char *c2 = strrchr(arg, ':');
    if (!c2 || stat(arg, &st) == 0) return 0;
    size_t n = strlen(arg);
    if (n >= sizeof src->path) return pnb_err_set(err, "--data %.40s...: too long", arg);
    char buf[sizeof src->path];
    memcpy(buf, arg, n + 1);
    int split = -1;
    char *c = strrchr(buf, ':');
    if (strcmp(c + 1, "val") == 0 || strcmp(c + 1, "all") == 0) {
        if (!allow_split)
            return pnb_err_set(err, "--data %s: a split (:%s) is for pnbridge eval only", arg,
                               c + 1);
        split = strcmp(c + 1, "all") == 0;
        *c = '\0';
        if (!(c = strrchr(buf, ':')))
            return pnb_err_set(err, "--data %s: no joint map before the split (PATH:MAP:%s)",
                               arg, split ? "all" : "val");
    }
    *c = '\0';
    if (buf[0] == '\0') return pnb_err_set(err, "--data %s: no path before the map", arg);
    if (c[1] == '\0') return pnb_err_set(err, "--data %s: no joint map after the colon", arg);
    if (strlen(c + 1) >= sizeof src->map)
        return pnb_err_set(err, "--data %s: joint map name too long", arg);
    snprintf(src->path, sizeof src->path, "%s", buf);
    snprintf(src->map, sizeof src->map, "%s", c + 1);
    src->split = split;
    return 1;
}

int nn_source_add(const char *arg, int allow_split, nn_source *src, int *n_src,
                  const char **plain, int *n_plain, pnb_err *err)
{
    nn_source one;
    int k = nn_source_parse(arg, allow_split, &one, err);
    if (k < 0) return -1;
    if (k == 0) {
        plain[(*n_plain)++] = arg;
        return 0;
    }
    if (*n_src == NN_SOURCE_MAX)
        return pnb_err_set(err, "--data %s: at most %d PATH:MAP sources", arg, NN_SOURCE_MAX);
    src[(*n_src)++] = one;
    return 0;
}

/* ---- clips ------------------------------------------------------------------- */

int nn_clip_read(const char *path, const pnb_jointmap *map, float **pos, int *T, double *rate,
                 double *leg, pnb_err *err)
{
    *pos = NULL;
    *T = 0;
    pnb_motion m;
    if (pnb_bvh_read(path, &m, NULL, err) != 0) return -1;
    pnb_jointmap b = *map;
    int rc = -1;
    float *p = NULL;
    if (pnb_jointmap_bind(&b, &m.skel, err) != 0) {
        pnb_err_prefix(err, "%s", path);
        goto done;
    }
    if (m.nframes < 1) {
        pnb_err_set(err, "%s: no frames", path);
        goto done;
    }
    if (!(m.rate > 0.0)) {
        pnb_err_set(err, "%s: frame time %g gives no frame rate", path, m.frame_time);
        goto done;
    }
    p = malloc((size_t)m.nframes * NJ3 * sizeof *p);
    if (!p) {
        pnb_err_set(err, "%s: out of memory for %d frames", path, m.nframes);
        goto done;
    }
    if (pnb_jointmap_apply_motion(&b, &m, p, err) != 0) {
        pnb_err_prefix(err, "%s", path);
        goto done;
    }
    double L = pnb_leg_length(p);
    if (!(L > 0.0)) {
        pnb_err_set(err, "%s: the legs of the first frame have no length", path);
        goto done;
    }
    *pos = p;
    p = NULL;
    *T = m.nframes;
    *rate = m.rate;
    *leg = L;
    rc = 0;
done:
    free(p);
    pnb_motion_free(&m);
    return rc;
}

/* One sequence from a file's positions (T, 21, 3) at rate: resampled as
 * played speed times as fast, mirrored and played backwards when asked,
 * then features. */
static int make_seq(const float *pos, int T, double rate, double leg, float speed, int mirror,
                    int reversed, const pnb_jointmap *map, const nn_data_opts *o, int keep,
                    nn_seq *s, pnb_err *err)
{
    double rin = rate * (double)speed;
    int Tn = pnb_resample_count(T, rin, o->rate);
    if (Tn < 1) return pnb_err_set(err, "resampling %d frames from %g to %g fps", T, rin, o->rate);
    float *p = malloc((size_t)Tn * NJ3 * sizeof *p);
    float *f = malloc((size_t)Tn * NN_FEAT * sizeof *f);
    if (!p || !f) {
        free(p);
        free(f);
        return pnb_err_set(err, "out of memory for %d frames", Tn);
    }
    if (pnb_resample(pos, T, NJ3, rin, o->rate, PNB_INTERP_CUBIC, p, err) < 0) {
        free(p);
        free(f);
        return -1;
    }
    if (mirror) pnb_jointmap_mirror(map, p, Tn);
    if (reversed) nn_reverse_frames(p, Tn, NJ3);
    if (pnb_features_from_positions(p, Tn, leg, f, err) < 0) {
        free(p);
        free(f);
        return -1;
    }
    s->mirrored = mirror;
    s->reversed = reversed;
    s->speed = speed;
    s->T = Tn;
    s->leg = leg;
    s->feat = f;
    if (keep) {
        s->pos = p;
    } else {
        s->pos = NULL;
        free(p);
    }
    return 0;
}

nn_data_opts nn_data_defaults(void)
{
    nn_data_opts o;
    memset(&o, 0, sizeof o);
    o.rate = PNB_MODEL_RATE;
    o.mirror = 1;
    o.n_speeds = 3;
    o.speeds[0] = 1.0f;
    o.speeds[1] = 0.9f;
    o.speeds[2] = 1.1f;
    o.keep_positions = 1;
    o.train_share = 1.0;
    return o;
}

static void free_seqs(nn_seq *s, int n)
{
    for (int i = 0; i < n; i++) {
        free(s[i].feat);
        free(s[i].pos);
    }
    free(s);
}

void nn_dataset_free(nn_dataset *ds)
{
    nn_data_list_free(ds->files, ds->n_files);
    free(ds->file_frames);
    free_seqs(ds->train, ds->n_train);
    free_seqs(ds->val, ds->n_val);
    free(ds->train_feat);
    free(ds->train_len);
    free(ds->val_feat);
    free(ds->val_len);
    memset(ds, 0, sizeof *ds);
}

static int check_opts(const nn_data_opts *o, pnb_err *err)
{
    if (!(o->rate > 0.0 && o->rate <= 1000.0))
        return pnb_err_set(err, "model rate %g fps out of range", o->rate);
    if (o->n_speeds < 1 || o->n_speeds > NN_DATA_MAX_SPEEDS)
        return pnb_err_set(err, "%d speed factors (1..%d)", o->n_speeds, NN_DATA_MAX_SPEEDS);
    if (!(o->train_share > 0.0 && o->train_share <= 1.0))
        return pnb_err_set(err, "training share %g out of range (0, 1]", o->train_share);
    for (int i = 0; i < o->n_speeds; i++)
        if (!(o->speeds[i] > 0.25f && o->speeds[i] < 4.0f))
            return pnb_err_set(err, "speed factor %g out of range (0.25, 4)",
                               (double)o->speeds[i]);
    return 0;
}

/* Fills the pointer/length views of a sequence array. */
static int make_views(const nn_seq *s, int n, const float ***feat, int **len, pnb_err *err)
{
    *feat = malloc((size_t)(n > 0 ? n : 1) * sizeof **feat);
    *len = malloc((size_t)(n > 0 ? n : 1) * sizeof **len);
    if (!*feat || !*len) return pnb_err_set(err, "out of memory");
    for (int i = 0; i < n; i++) {
        (*feat)[i] = s[i].feat;
        (*len)[i] = s[i].T;
    }
    return 0;
}

int nn_dataset_load(nn_dataset *ds, const char *const *files, int n, const pnb_jointmap *map,
                    const nn_data_opts *o, pnb_err *err)
{
    nn_source_files one = {"", map->name, files, n, map};
    return nn_dataset_load_sources(ds, &one, 1, o, err);
}

/* One unit of a source (a file, or a piece of one) into ds: a validation
 * sequence, or a training sequence per speed, direction and mirror. */
static int add_unit(nn_dataset *ds, int k, int fi, const float *pos, int T, double rate,
                    double leg, int val, const pnb_jointmap *map, const nn_data_opts *o,
                    pnb_err *err)
{
    nn_data_source *src = &ds->src[k];
    int rc = 0;
    if (val) {
        nn_seq *s = &ds->val[ds->n_val];
        rc = make_seq(pos, T, rate, leg, 1.0f, 0, 0, map, o, o->keep_positions, s, err);
        if (rc == 0) {
            s->file = fi;
            s->source = k;
            ds->n_val++;
            ds->n_val_files++;
            src->n_val_files++;
            ds->val_frames += s->T;
            src->val_frames += s->T;
        }
        return rc;
    }
    for (int sp = 0; sp < o->n_speeds && rc == 0; sp++)
        for (int rev = 0; rev <= (o->reverse ? 1 : 0) && rc == 0; rev++)
        for (int mi = 0; mi <= (o->mirror ? 1 : 0) && rc == 0; mi++) {
            nn_seq *s = &ds->train[ds->n_train];
            rc = make_seq(pos, T, rate, leg, o->speeds[sp], mi, rev, map, o, 0, s, err);
            if (rc == 0) {
                s->file = fi;
                s->source = k;
                ds->n_train++;
                ds->train_frames += s->T;
                src->train_frames += s->T;
            }
        }
    ds->n_train_files++;
    src->n_train_files++;
    return rc;
}

/* A source of few files, read whole before it is split (nn_data_pieces). */
typedef struct read_clips {
    float **pos;
    int *T;
    double *rate, *leg;
    int n;
    nn_piece *pieces;
    int n_pieces;
} read_clips;

static void read_clips_free(read_clips *r)
{
    for (int i = 0; i < r->n && r->pos; i++) free(r->pos[i]);
    free(r->pos);
    free(r->T);
    free(r->rate);
    free(r->leg);
    free(r->pieces);
    memset(r, 0, sizeof *r);
}

static int read_clips_load(read_clips *r, const nn_source_files *sf, pnb_err *err)
{
    memset(r, 0, sizeof *r);
    int n = sf->n;
    r->pos = calloc((size_t)n, sizeof *r->pos);
    r->T = calloc((size_t)n, sizeof *r->T);
    r->rate = calloc((size_t)n, sizeof *r->rate);
    r->leg = calloc((size_t)n, sizeof *r->leg);
    double *sec = calloc((size_t)n, sizeof *sec);
    r->n = n;
    int rc = -1;
    if (!r->pos || !r->T || !r->rate || !r->leg || !sec) {
        pnb_err_set(err, "out of memory");
        goto done;
    }
    for (int i = 0; i < n; i++) {
        if (nn_clip_read(sf->files[i], sf->map, &r->pos[i], &r->T[i], &r->rate[i], &r->leg[i],
                         err) < 0)
            goto done;
        sec[i] = r->T[i] / r->rate[i];
    }
    if (nn_data_pieces(sec, n, &r->pieces, &r->n_pieces, err) < 0) {
        if (sf->name && *sf->name) pnb_err_prefix(err, "%s", sf->name);
        goto done;
    }
    rc = 0;
done:
    free(sec);
    if (rc < 0) read_clips_free(r);
    return rc;
}

/* Loads source k's files (its sorted list) into ds, after what is there:
 * split by files, or by the pieces of rcl when it has them. */
static int load_source(nn_dataset *ds, int k, const nn_source_files *sf, const nn_data_opts *o,
                       const read_clips *rcl, pnb_err *err)
{
    nn_data_source *src = &ds->src[k];
    snprintf(src->name, sizeof src->name, "%s", sf->name ? sf->name : "");
    snprintf(src->map, sizeof src->map, "%s", sf->map_name ? sf->map_name : "");
    src->first_file = ds->n_files;
    src->first_train = ds->n_train;
    src->first_val = ds->n_val;
    const int n = sf->n, pieced = rcl && rcl->pieces;
    /* The units: the files, or the pieces; kt counts the training ones
     * for --train-share. */
    int units = pieced ? rcl->n_pieces : n;
    int base = ds->n_files;
    for (int i = 0; i < n; i++) {
        if (!(ds->files[ds->n_files] = strdup(sf->files[i])))
            return pnb_err_set(err, "out of memory");
        if (pieced) ds->file_frames[ds->n_files] = rcl->T[i];
        ds->n_files++;
    }
    for (int u = 0, kt = 0; u < units; u++) {
        int f = pieced ? rcl->pieces[u].file : u, fi = base + f, val = nn_data_is_val(u);
        const char *file = sf->files[f];
        int last_of_file = !pieced || u + 1 == units || rcl->pieces[u + 1].file != f;
        if (!val) {
            double sh = o->train_share;
            int use = floor((double)(kt + 1) * sh) > floor((double)kt * sh);
            kt++;
            if (!use) {
                if (o->progress && last_of_file)
                    o->progress(o->progress_ud, fi + 1, ds->cap_files, file);
                continue;
            }
        }
        int rc;
        if (pieced) {
            int a, b;
            nn_piece_frames(&rcl->pieces[u], rcl->rate[f], rcl->T[f], &a, &b);
            rc = b - a < 2 ? 0
                           : add_unit(ds, k, fi, rcl->pos[f] + (size_t)a * NJ3, b - a,
                                      rcl->rate[f], rcl->leg[f], val, sf->map, o, err);
        } else {
            float *pos;
            int T;
            double rate, leg;
            if (nn_clip_read(file, sf->map, &pos, &T, &rate, &leg, err) < 0) return -1;
            ds->file_frames[fi] = T;
            rc = add_unit(ds, k, fi, pos, T, rate, leg, val, sf->map, o, err);
            free(pos);
        }
        if (rc < 0) return pnb_err_prefix(err, "%s", file);
        if (o->progress && last_of_file) o->progress(o->progress_ud, fi + 1, ds->cap_files, file);
    }
    src->n_files = ds->n_files - src->first_file;
    src->n_train = ds->n_train - src->first_train;
    src->n_val = ds->n_val - src->first_val;
    if (pieced) {
        double sum = 0.0;
        for (int u = 0; u < units; u++) sum += rcl->pieces[u].t1 - rcl->pieces[u].t0;
        src->pieces = units;
        src->piece_s = sum / units;
    }
    if (src->n_train == 0) return pnb_err_set(err, "%s: no training files", src->name);
    return 0;
}

int nn_dataset_load_sources(nn_dataset *ds, const nn_source_files *src, int n_src,
                            const nn_data_opts *o, pnb_err *err)
{
    memset(ds, 0, sizeof *ds);
    if (check_opts(o, err) < 0) return -1;
    if (n_src < 1 || n_src > NN_SOURCE_MAX + 1)
        return pnb_err_set(err, "%d sources (1..%d)", n_src, NN_SOURCE_MAX + 1);
    int per_train = o->n_speeds * (o->mirror ? 2 : 1) * (o->reverse ? 2 : 1);
    int n = 0, n_units = 0, n_val = 0;
    /* A source of few files is read whole first, to be cut by time. */
    read_clips few[NN_SOURCE_MAX + 1];
    memset(few, 0, sizeof few);
    for (int k = 0; k < n_src; k++) {
        if (src[k].n < 1) {
            pnb_err_set(err, "%s: no data files", src[k].name);
            goto fail;
        }
        int units = src[k].n;
        if (src[k].n < NN_SPLIT_MOD) {
            if (read_clips_load(&few[k], &src[k], err) < 0) goto fail;
            units = few[k].n_pieces;
        }
        for (int i = 0; i < units; i++) n_val += nn_data_is_val(i);
        n += src[k].n;
        n_units += units;
    }
    ds->files = calloc((size_t)n, sizeof *ds->files);
    ds->file_frames = calloc((size_t)n, sizeof *ds->file_frames);
    ds->train = calloc((size_t)(n_units - n_val) * (size_t)per_train, sizeof *ds->train);
    ds->val = calloc((size_t)n_val, sizeof *ds->val);
    if (!ds->files || !ds->file_frames || !ds->train || !ds->val) {
        pnb_err_set(err, "out of memory for %d files", n);
        goto fail;
    }
    ds->cap_files = n;
    ds->n_sources = n_src;
    for (int k = 0; k < n_src; k++) {
        int rc = load_source(ds, k, &src[k], o, few[k].pieces ? &few[k] : NULL, err);
        read_clips_free(&few[k]);
        if (rc < 0) goto fail;
    }
    if (make_views(ds->train, ds->n_train, &ds->train_feat, &ds->train_len, err) < 0
        || make_views(ds->val, ds->n_val, &ds->val_feat, &ds->val_len, err) < 0)
        goto fail;
    for (int c = 0; c < NN_FEAT; c++) ds->std[c] = 1.0f;
    return 0;
fail:
    for (int k = 0; k < n_src && k <= NN_SOURCE_MAX; k++) read_clips_free(&few[k]);
    nn_dataset_free(ds);
    return -1;
}

int nn_dataset_stats(nn_dataset *ds, pnb_err *err)
{
    nn_stats st;
    nn_stats_init(&st, NN_FEAT);
    for (int i = 0; i < ds->n_train; i++) nn_stats_add(&st, ds->train[i].feat, ds->train[i].T);
    return nn_stats_finish(&st, NN_STD_FLOOR, ds->mean, ds->std, err);
}

void nn_dataset_standardise(nn_dataset *ds, const float *mean, const float *std)
{
    if (ds->standardised) return;
    if (mean != ds->mean) memcpy(ds->mean, mean, sizeof ds->mean);
    if (std != ds->std) memcpy(ds->std, std, sizeof ds->std);
    for (int i = 0; i < ds->n_train; i++)
        nn_standardise(ds->train[i].feat, ds->train[i].T, NN_FEAT, ds->mean, ds->std);
    for (int i = 0; i < ds->n_val; i++)
        nn_standardise(ds->val[i].feat, ds->val[i].T, NN_FEAT, ds->mean, ds->std);
    ds->standardised = 1;
}

/* ---- windows ------------------------------------------------------------------- */

int nn_data_ae_batch(const float *const *seq, const int *len, int n, int T, int B,
                     const float **win, nn_rng *rng, pnb_err *err)
{
    for (int b = 0; b < B; b++) {
        win[b] = nn_window_pick(seq, len, n, NN_FEAT, T, rng);
        if (!win[b]) return pnb_err_set(err, "no training sequence has %d frames", T);
    }
    return 0;
}

int nn_data_conn_batch(const float *const *seq, const int *len, int n, int ctx, int min_gap,
                       int max_gap, int B, const float **win, int *nzs, nn_rng *rng,
                       pnb_err *err)
{
    if (min_gap < 1 || max_gap < min_gap)
        return pnb_err_set(err, "gap range %d..%d frames", min_gap, max_gap);
    int nz = min_gap + (int)nn_rng_below(rng, (uint32_t)(max_gap - min_gap + 1));
    for (int b = 0; b < B; b++) {
        nzs[b] = nz;
        win[b] = nn_window_pick(seq, len, n, NN_FEAT, 2 * ctx + nz, rng);
        if (!win[b])
            return pnb_err_set(err, "no training sequence has %d frames (context %d, gap %d)",
                               2 * ctx + nz, ctx, nz);
    }
    return 0;
}

/* A window of T frames from a source drawn uniformly, redrawn while the
 * drawn one has no sequence that long; NULL when none has. */
static const float *mixed_pick(const nn_dataset *ds, int T, nn_rng *rng)
{
    int left = ds->n_sources, tried[NN_SOURCE_MAX + 1] = {0};
    while (left > 0) {
        int k = (int)nn_rng_below(rng, (uint32_t)ds->n_sources);
        if (tried[k]) continue;
        const nn_data_source *s = &ds->src[k];
        const float *w = nn_window_pick(ds->train_feat + s->first_train,
                                        ds->train_len + s->first_train, s->n_train, NN_FEAT, T,
                                        rng);
        if (w) return w;
        tried[k] = 1;
        left--;
    }
    return NULL;
}

int nn_data_mixed_conn_batch(const nn_dataset *ds, int ctx, int min_gap, int max_gap, int B,
                             const float **win, int *nzs, nn_rng *rng, pnb_err *err)
{
    if (ds->n_sources <= 1)
        return nn_data_conn_batch(ds->train_feat, ds->train_len, ds->n_train, ctx, min_gap,
                                  max_gap, B, win, nzs, rng, err);
    if (min_gap < 1 || max_gap < min_gap)
        return pnb_err_set(err, "gap range %d..%d frames", min_gap, max_gap);
    int nz = min_gap + (int)nn_rng_below(rng, (uint32_t)(max_gap - min_gap + 1));
    for (int b = 0; b < B; b++) {
        nzs[b] = nz;
        if (!(win[b] = mixed_pick(ds, 2 * ctx + nz, rng)))
            return pnb_err_set(err, "no training sequence has %d frames (context %d, gap %d)",
                               2 * ctx + nz, ctx, nz);
    }
    return 0;
}

int nn_data_mixed_ae_batch(const nn_dataset *ds, int T, int B, const float **win, nn_rng *rng,
                           pnb_err *err)
{
    if (ds->n_sources <= 1)
        return nn_data_ae_batch(ds->train_feat, ds->train_len, ds->n_train, T, B, win, rng, err);
    for (int b = 0; b < B; b++)
        if (!(win[b] = mixed_pick(ds, T, rng)))
            return pnb_err_set(err, "no training sequence has %d frames", T);
    return 0;
}

void nn_winlist_free(nn_winlist *w)
{
    free(w->seq);
    free(w->start);
    free(w->gap);
    memset(w, 0, sizeof *w);
}

int nn_data_enum_windows(const int *len, int n, int ctx, const int *gaps, int n_gaps,
                         int stride, nn_winlist *out, pnb_err *err)
{
    memset(out, 0, sizeof *out);
    if (n_gaps < 1 || stride < 1) return pnb_err_set(err, "window list: no gaps or stride 0");
    /* Two passes: count, then fill, with the same gap cycle. */
    for (int pass = 0; pass < 2; pass++) {
        int k = 0, cyc = 0;
        for (int i = 0; i < n; i++)
            for (int s = 0; s < len[i]; s += stride) {
                int g = gaps[cyc % n_gaps];
                if (s + 2 * ctx + g > len[i]) break;
                cyc++;
                if (pass == 1) {
                    out->seq[k] = i;
                    out->start[k] = s;
                    out->gap[k] = g;
                }
                k++;
            }
        if (pass == 0) {
            if (k == 0) return pnb_err_set(err, "no sequence is long enough for a window "
                                           "of %d frames", 2 * ctx + gaps[0]);
            out->seq = malloc((size_t)k * sizeof *out->seq);
            out->start = malloc((size_t)k * sizeof *out->start);
            out->gap = malloc((size_t)k * sizeof *out->gap);
            if (!out->seq || !out->start || !out->gap) {
                nn_winlist_free(out);
                return pnb_err_set(err, "out of memory for %d windows", k);
            }
        }
        out->n = k;
    }
    return 0;
}
