/* Editing a kata library on disk: see libedit.h. */
#include "src/splice/libedit.h"

#include <cjson/cJSON.h>
#include <errno.h>
#include <fcntl.h>
#include <limits.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

#include "src/bvh/bvh.h"
#include "src/splice/detect.h"

#define DIR_MAX 500

/* ---- cutting ---------------------------------------------------------------- */

int pnb_motion_cut(const pnb_motion *m, int from, int to, pnb_motion *out, pnb_err *err)
{
    memset(out, 0, sizeof *out);
    if (from < 0 || to > m->nframes || to - from < 2)
        return pnb_err_code(err, PNB_E_RANGE, "frames [%d, %d) are not a range of at least 2 "
                            "in a take of %d frames", from, to, m->nframes);
    size_t nch = (size_t)m->skel.nchannels;
    size_t n = (size_t)(to - from) * nch;
    if (!(out->values = malloc(n * sizeof *out->values)))
        return pnb_err_code(err, PNB_E_NOMEM, "out of memory");
    if (pnb_skeleton_copy(&out->skel, &m->skel, err) != 0) {
        free(out->values);
        memset(out, 0, sizeof *out);
        return -1;
    }
    memcpy(out->values, m->values + (size_t)from * nch, n * sizeof *out->values);
    out->nframes = to - from;
    out->frame_time = m->frame_time;
    out->rate = m->rate;
    return 0;
}

/* ---- writing files whole ------------------------------------------------------- */

typedef int (*fill_fn)(FILE *f, const void *what, pnb_err *err);

static int fsync_dir(const char *dir)
{
    int fd = open(dir, O_RDONLY | O_DIRECTORY);
    if (fd < 0) return -1;
    int rc = fsync(fd);
    close(fd);
    return rc;
}

/* Writes dir/leaf through dir/leaf.tmp.PID: filled, flushed to disk,
 * renamed over leaf, and the folder flushed (see libedit.h). */
static int write_whole(const char *dir, const char *leaf, fill_fn fill, const void *what,
                       pnb_err *err)
{
    char path[PNB_LIBRARY_PATH_MAX], tmp[PNB_LIBRARY_PATH_MAX + 32];
    snprintf(path, sizeof path, "%.500s/%.500s", dir, leaf);
    snprintf(tmp, sizeof tmp, "%s.tmp.%ld", path, (long)getpid());
    FILE *f = fopen(tmp, "wb");
    if (!f) return pnb_err_set(err, "%s: %s", tmp, strerror(errno));
    pnb_err e = {0};
    int rc = fill(f, what, &e);
    if (rc == 0 && (fflush(f) != 0 || fsync(fileno(f)) != 0))
        rc = pnb_err_set(&e, "%s: %s", tmp, strerror(errno));
    if (fclose(f) != 0 && rc == 0) rc = pnb_err_set(&e, "%s: %s", tmp, strerror(errno));
    if (rc == 0 && rename(tmp, path) != 0) rc = pnb_err_set(&e, "%s: %s", path, strerror(errno));
    if (rc != 0) {
        remove(tmp);
        return pnb_err_code(err, e.code, "%s", e.msg);
    }
    /* The rename is durable only once the folder is. */
    if (fsync_dir(dir) != 0) return pnb_err_set(err, "%s: %s", dir, strerror(errno));
    return 0;
}

static int fill_bvh(FILE *f, const void *what, pnb_err *err)
{
    return pnb_bvh_write(f, what, err);
}

static int fill_json(FILE *f, const void *what, pnb_err *err)
{
    char *text = cJSON_Print(what);
    if (!text) return pnb_err_code(err, PNB_E_NOMEM, "out of memory");
    int bad = fputs(text, f) < 0 || fputc('\n', f) == EOF;
    free(text);
    return bad ? pnb_err_set(err, "index.json: %s", strerror(errno)) : 0;
}

/* ---- the index as JSON ------------------------------------------------------------ */

static int dir_ok(const char *dir, pnb_err *err)
{
    if (!dir || !*dir || strlen(dir) > DIR_MAX)
        return pnb_err_set(err, "kata library: give a folder (at most %d bytes)", DIR_MAX);
    return 0;
}

/* dir/index.json parsed into *root; a missing file gives a new empty index
 * when create, else an error.  Only the envelope is checked (an object,
 * version 1, "segments" an array): entries are the loader's to judge. */
static int index_read(const char *dir, int create, cJSON **root, pnb_err *err)
{
    *root = NULL;
    if (dir_ok(dir, err) != 0) return -1;
    char path[PNB_LIBRARY_PATH_MAX];
    snprintf(path, sizeof path, "%.500s/index.json", dir);
    struct stat st;
    if (stat(path, &st) != 0 && errno == ENOENT) {
        if (!create) return pnb_err_code(err, PNB_E_NOTFOUND, "%s: no such file", path);
        cJSON *o = cJSON_CreateObject();
        if (!o || !cJSON_AddNumberToObject(o, "version", 1) ||
            !cJSON_AddArrayToObject(o, "segments")) {
            cJSON_Delete(o);
            return pnb_err_code(err, PNB_E_NOMEM, "out of memory");
        }
        *root = o;
        return 0;
    }
    cJSON *o = pnb_library_parse_file(path, err);
    if (!o) return -1;
    const cJSON *ver = cJSON_GetObjectItemCaseSensitive(o, "version");
    const cJSON *segs = cJSON_GetObjectItemCaseSensitive(o, "segments");
    if (!cJSON_IsObject(o) || !cJSON_IsNumber(ver) || ver->valuedouble != 1 ||
        !cJSON_IsArray(segs)) {
        cJSON_Delete(o);
        return pnb_err_set(err, "%s: not a kata library index (version 1, \"segments\" an "
                           "array)", path);
    }
    *root = o;
    return 0;
}

static cJSON *segments_of(cJSON *root)
{
    return cJSON_GetObjectItemCaseSensitive(root, "segments");
}

static const char *str_of(const cJSON *e, const char *key)
{
    const cJSON *v = cJSON_GetObjectItemCaseSensitive(e, key);
    return cJSON_IsString(v) ? v->valuestring : NULL;
}

/* The entry called name, or NULL. */
static cJSON *entry_named(cJSON *root, const char *name)
{
    for (cJSON *e = segments_of(root)->child; e; e = e->next) {
        const char *n = str_of(e, "name");
        if (n && strcmp(n, name) == 0) return e;
    }
    return NULL;
}

/* Entries other than except whose "file" is file. */
static int file_users(cJSON *root, const char *file, const cJSON *except)
{
    int n = 0;
    for (const cJSON *e = segments_of(root)->child; e; e = e->next) {
        const char *f = str_of(e, "file");
        if (e != except && f && strcmp(f, file) == 0) n++;
    }
    return n;
}

/* A clip file name for segment name that neither exists in dir nor is
 * named by any entry: NAME.bvh, else NAME-2.bvh, NAME-3.bvh, ... */
static int fresh_file(const char *dir, cJSON *root, const char *name, char *out, size_t cap,
                      pnb_err *err)
{
    for (int k = 1; k < 1000; k++) {
        char leaf[96], path[PNB_LIBRARY_PATH_MAX];
        if (k == 1) snprintf(leaf, sizeof leaf, "%s.bvh", name);
        else snprintf(leaf, sizeof leaf, "%s-%d.bvh", name, k);
        snprintf(path, sizeof path, "%.500s/%s", dir, leaf);
        struct stat st;
        if (file_users(root, leaf, NULL) == 0 && stat(path, &st) != 0 && errno == ENOENT) {
            snprintf(out, cap, "%s", leaf);
            return 0;
        }
    }
    return pnb_err_set(err, "%s: no free clip file name for \"%s\"", dir, name);
}

static cJSON *entry_new(const pnb_libadd *a, const char *file, int nframes)
{
    cJSON *e = cJSON_CreateObject();
    if (!e || !cJSON_AddStringToObject(e, "name", a->name) ||
        !cJSON_AddStringToObject(e, "file", file) || !cJSON_AddNumberToObject(e, "start", 0) ||
        !cJSON_AddNumberToObject(e, "end", nframes))
        goto fail;
    if (a->ntags > 0) {
        cJSON *t = cJSON_AddArrayToObject(e, "tags");
        if (!t) goto fail;
        for (int i = 0; i < a->ntags; i++) {
            cJSON *s = cJSON_CreateString(a->tags[i]);
            if (!s || !cJSON_AddItemToArray(t, s)) {
                cJSON_Delete(s);
                goto fail;
            }
        }
    }
    if (a->map && !cJSON_AddStringToObject(e, "map", a->map)) goto fail;
    if (a->description && !cJSON_AddStringToObject(e, "description", a->description)) goto fail;
    return e;
fail:
    cJSON_Delete(e);
    return NULL;
}

static int add_args_ok(const pnb_libadd *a, pnb_err *err)
{
    if (!a->name || !pnb_library_name_ok(a->name))
        return pnb_err_set(err, "segment name \"%.64s\" must be 1-63 of [a-z0-9_-]",
                           a->name ? a->name : "");
    if (a->ntags < 0 || a->ntags > PNB_LIBRARY_MAX_TAGS)
        return pnb_err_set(err, "at most %d tags", PNB_LIBRARY_MAX_TAGS);
    for (int i = 0; i < a->ntags; i++)
        if (!a->tags[i][0] || strlen(a->tags[i]) >= 32)
            return pnb_err_set(err, "tag \"%.40s\" must be 1-31 bytes", a->tags[i]);
    if (a->map && (!*a->map || strlen(a->map) >= 64))
        return pnb_err_set(err, "map name must be 1-63 bytes");
    if (a->description && strlen(a->description) >= 512)
        return pnb_err_set(err, "the description must be under 512 bytes");
    return 0;
}

int pnb_libedit_add(const char *dir, const pnb_motion *take, const pnb_libadd *a, char *file,
                    size_t cap, pnb_err *err)
{
    if (add_args_ok(a, err) != 0) return -1;
    cJSON *root = NULL;
    pnb_motion clip;
    memset(&clip, 0, sizeof clip);
    char leaf[96], old[PNB_LIBRARY_PATH_MAX] = "";
    int rc = -1;
    if (index_read(dir, 1, &root, err) != 0) return -1;
    cJSON *prev = entry_named(root, a->name);
    if (prev && !a->force) {
        pnb_err_set(err, "segment \"%s\" exists in %s; give --force to replace it", a->name, dir);
        goto done;
    }
    if (cJSON_GetArraySize(segments_of(root)) >= PNB_LIBRARY_MAX_SEGMENTS && !prev) {
        pnb_err_set(err, "%s: already %d segments, the most", dir, PNB_LIBRARY_MAX_SEGMENTS);
        goto done;
    }
    if (pnb_motion_cut(take, a->start, a->end, &clip, err) != 0) goto done;
    if (mkdir(dir, 0755) != 0 && errno != EEXIST) {
        pnb_err_set(err, "%s: %s", dir, strerror(errno));
        goto done;
    }
    if (fresh_file(dir, root, a->name, leaf, sizeof leaf, err) != 0) goto done;
    cJSON *e = entry_new(a, leaf, clip.nframes);
    if (!e) {
        pnb_err_code(err, PNB_E_NOMEM, "out of memory");
        goto done;
    }
    if (prev) {
        const char *pf = str_of(prev, "file");
        if (pf && pnb_library_file_ok(pf) && file_users(root, pf, prev) == 0)
            snprintf(old, sizeof old, "%.500s/%.500s", dir, pf);
        cJSON_ReplaceItemViaPointer(segments_of(root), prev, e);
    } else {
        cJSON_AddItemToArray(segments_of(root), e);
    }
    /* The clip first: the index never names a file that is not whole. */
    if (write_whole(dir, leaf, fill_bvh, &clip, err) != 0) goto done;
    if (write_whole(dir, "index.json", fill_json, root, err) != 0) {
        char path[PNB_LIBRARY_PATH_MAX];
        snprintf(path, sizeof path, "%.500s/%s", dir, leaf);
        remove(path);
        goto done;
    }
    if (old[0]) remove(old);
    if (file) snprintf(file, cap, "%s", leaf);
    rc = 0;
done:
    pnb_motion_free(&clip);
    cJSON_Delete(root);
    return rc;
}

int pnb_libedit_remove(const char *dir, const char *name, int keep_clip, int *deleted,
                       pnb_err *err)
{
    cJSON *root = NULL;
    if (deleted) *deleted = 0;
    if (index_read(dir, 0, &root, err) != 0) return -1;
    cJSON *e = entry_named(root, name);
    if (!e) {
        cJSON_Delete(root);
        return pnb_err_code(err, PNB_E_NOTFOUND, "no segment \"%.64s\" in %s", name, dir);
    }
    char path[PNB_LIBRARY_PATH_MAX] = "";
    const char *f = str_of(e, "file");
    if (!keep_clip && f && pnb_library_file_ok(f) && file_users(root, f, e) == 0)
        snprintf(path, sizeof path, "%.500s/%.500s", dir, f);
    cJSON_Delete(cJSON_DetachItemViaPointer(segments_of(root), e));
    int rc = write_whole(dir, "index.json", fill_json, root, err);
    cJSON_Delete(root);
    if (rc != 0) return -1;
    /* Only once the index no longer names it. */
    if (path[0] && remove(path) == 0 && deleted) *deleted = 1;
    return 0;
}

/* A number as an int, clamped: the index may hold any number (1e50), and
 * `library check` is what names it as out of range. */
static int int_clamped(const cJSON *v, int def)
{
    if (!cJSON_IsNumber(v)) return def;
    if (!(v->valuedouble > INT_MIN)) return INT_MIN;
    if (!(v->valuedouble < INT_MAX)) return INT_MAX;
    return (int)v->valuedouble;
}

int pnb_libedit_entries(const char *dir, pnb_libentry **out, int *n, pnb_err *err)
{
    *out = NULL;
    *n = 0;
    cJSON *root = NULL;
    if (index_read(dir, 0, &root, err) != 0) return -1;
    int cap = cJSON_GetArraySize(segments_of(root));
    pnb_libentry *v = calloc((size_t)(cap > 0 ? cap : 1), sizeof *v);
    if (!v) {
        cJSON_Delete(root);
        return pnb_err_code(err, PNB_E_NOMEM, "out of memory");
    }
    int k = 0;
    for (const cJSON *e = segments_of(root)->child; e; e = e->next) {
        const char *name = str_of(e, "name");
        if (!cJSON_IsObject(e) || !name) continue;
        pnb_libentry *x = &v[k++];
        const char *file = str_of(e, "file"), *map = str_of(e, "map");
        const char *desc = str_of(e, "description");
        snprintf(x->name, sizeof x->name, "%s", name);
        snprintf(x->file, sizeof x->file, "%s", file ? file : "");
        snprintf(x->map, sizeof x->map, "%s", map ? map : "");
        snprintf(x->description, sizeof x->description, "%s", desc ? desc : "");
        const cJSON *s = cJSON_GetObjectItemCaseSensitive(e, "start");
        const cJSON *en = cJSON_GetObjectItemCaseSensitive(e, "end");
        x->start = int_clamped(s, 0);
        x->end = int_clamped(en, -1);
        const cJSON *t = cJSON_GetObjectItemCaseSensitive(e, "tags");
        for (const cJSON *it = cJSON_IsArray(t) ? t->child : NULL;
             it && x->ntags < PNB_LIBRARY_MAX_TAGS; it = it->next)
            if (cJSON_IsString(it))
                snprintf(x->tags[x->ntags++], sizeof x->tags[0], "%s", it->valuestring);
    }
    cJSON_Delete(root);
    *out = v;
    *n = k;
    return 0;
}

/* ---- checking ---------------------------------------------------------------------- */

void pnb_libcheck_limits_default(pnb_libcheck_limits *lim)
{
    lim->connector_s = 0;
    lim->min_rate = 1.0;
    lim->max_rate = 1000.0;
}

static void report(void (*problem)(void *, const char *), void *user, const char *fmt, ...)
    PNB_PRINTF(3, 4);
static void report(void (*problem)(void *, const char *), void *user, const char *fmt, ...)
{
    char line[PNB_ERR_MAX];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(line, sizeof line, fmt, ap);
    va_end(ap);
    if (problem) problem(user, line);
}

int pnb_libedit_check(const pnb_library *lib, const pnb_libcheck_limits *lim,
                      void (*problem)(void *user, const char *line), void *user)
{
    int n = 0;
    for (int i = 0; i < lib->nsegments; i++) {
        const pnb_library_segment *g = &lib->segments[i];
        const pnb_library_clip *c = &lib->clips[g->clip];
        double rate = c->motion.rate;
        double len_s = (double)(g->end - g->start - 1) / rate;
        if (!(rate >= lim->min_rate && rate <= lim->max_rate)) {
            report(problem, user, "segment \"%s\": %s is at %g fps; the detector takes %g to "
                   "%g fps", g->name, g->file, rate, lim->min_rate, lim->max_rate);
            n++;
            continue;
        }
        if (lim->connector_s > 0 && len_s + 1e-9 < lim->connector_s) {
            report(problem, user, "segment \"%s\": lasts %.3f s; the connector reads %.3f s of "
                   "the clip (its context)", g->name, len_s, lim->connector_s);
            n++;
        }
        /* The opening the detector needs at a stream of the clip's rate. */
        pnb_detect_opts o;
        pnb_detect_opts_default(&o, rate);
        pnb_err e = {0};
        pnb_detector *d = pnb_detect_create(&o, 1, &e);
        if (!d) {
            report(problem, user, "segment \"%s\": %s", g->name, e.msg);
            n++;
            continue;
        }
        double need = pnb_detect_min_seconds(d);
        if (pnb_detect_arm(d, g->name, c->pos + (size_t)g->start * PNB_MODEL_NJOINTS * 3,
                           g->end - g->start, rate, &e) < 0) {
            report(problem, user, "segment \"%s\": cannot be armed (needs %.3f s): %s", g->name,
                   need, e.msg);
            n++;
        }
        pnb_detect_free(d);
    }
    return n;
}
