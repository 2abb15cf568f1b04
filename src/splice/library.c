/* The kata library: index.json, its clips and their model positions. */
#include "src/splice/library.h"

#include <cjson/cJSON.h>
#include <errno.h>
#include <limits.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>

#include "src/base/config.h"
#include "src/base/parse.h"
#include "src/bvh/bvh.h"
#include "src/bvh/features.h"

#define INDEX_MAX_BYTES (4u << 20)

static int add_problem(pnb_library *lib, const char *fmt, ...) PNB_PRINTF(2, 3);
static int add_problem(pnb_library *lib, const char *fmt, ...)
{
    char line[PNB_ERR_MAX];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(line, sizeof line, fmt, ap);
    va_end(ap);
    char **np = realloc(lib->problems, (size_t)(lib->nproblems + 1) * sizeof *np);
    if (!np) return -1;
    lib->problems = np;
    if (!(np[lib->nproblems] = strdup(line))) return -1;
    lib->nproblems++;
    return 0;
}

int pnb_library_name_ok(const char *s)
{
    size_t n = strlen(s);
    if (n < 1 || n > 63) return 0;
    for (size_t i = 0; i < n; i++) {
        char c = s[i];
        if (!((c >= 'a' && c <= 'z') || (c >= '0' && c <= '9') || c == '-' || c == '_')) return 0;
    }
    return 1;
}

int pnb_library_file_ok(const char *s)
{
    if (!*s || s[0] == '/' || strlen(s) > 500) return 0;
    /* No ".." component anywhere. */
    for (const char *p = s; *p;) {
        const char *e = strchr(p, '/');
        size_t n = e ? (size_t)(e - p) : strlen(p);
        if (n == 2 && p[0] == '.' && p[1] == '.') return 0;
        if (!e) break;
        p = e + 1;
    }
    return 1;
}

char *pnb_library_read_text(const char *path, size_t *len, pnb_err *err)
{
    FILE *f = fopen(path, "rb");
    if (!f) return pnb_err_set(err, "%s: %s", path, strerror(errno)), NULL;
    /* Sized from the file: a reload reads the index on the loop, and 4 MiB
     * each time cost more than the reading.  One byte more shows a file
     * that grew since (edited in place, not replaced by a rename). */
    struct stat st;
    size_t cap = fstat(fileno(f), &st) == 0 && st.st_size >= 0 &&
                         (unsigned long long)st.st_size < INDEX_MAX_BYTES
                     ? (size_t)st.st_size + 1
                     : INDEX_MAX_BYTES + 1;
    char *buf = malloc(cap + 1);
    if (!buf) {
        fclose(f);
        return pnb_err_code(err, PNB_E_NOMEM, "%s: out of memory", path), NULL;
    }
    size_t n = fread(buf, 1, cap, f);
    int bad = ferror(f);
    fclose(f);
    if (bad || n > INDEX_MAX_BYTES || (n == cap && cap <= INDEX_MAX_BYTES)) {
        free(buf);
        return pnb_err_set(err, "%s: %s", path,
                           bad ? "read error"
                               : n > INDEX_MAX_BYTES ? "larger than 4 MiB"
                                                     : "it grew while it was read"), NULL;
    }
    buf[n] = 0;
    *len = n;
    return buf;
}

cJSON *pnb_library_parse_file(const char *path, pnb_err *err)
{
    size_t len = 0;
    char *text = pnb_library_read_text(path, &len, err);
    if (!text) return NULL;
    cJSON *root = cJSON_ParseWithLength(text, len);
    free(text);
    if (!root) pnb_err_set(err, "%s: not valid JSON", path);
    return root;
}

void pnb_library_find_dir(const char *lib, char *out, size_t cap)
{
    if (!lib || !*lib) lib = PNB_DEFAULT_LIBRARY;
    char idx[PNB_LIBRARY_PATH_MAX + 16], found[PNB_LIBRARY_PATH_MAX];
    snprintf(idx, sizeof idx, "%.1000s/index.json", lib);
    if (pnb_find_shipped(idx, found, sizeof found) == 0) {
        char *slash = strrchr(found, '/');
        if (slash) *slash = 0;
        snprintf(out, cap, "%s", found);
    } else {
        snprintf(out, cap, "%s", lib);
    }
}

/* How clips are found: the map resolver, and the library to copy
 * unchanged clips from (NULL: read every one). */
typedef struct loader {
    pnb_map_resolver resolve;
    void *user;
    const pnb_library *prev;
} loader;

static int stamp_of(const char *path, pnb_library_stamp *st)
{
    struct stat sb;
    if (stat(path, &sb) != 0) return -1;
    st->dev = (long long)sb.st_dev;
    st->ino = (long long)sb.st_ino;
    st->size = (long long)sb.st_size;
    st->mtime_ns = (long long)sb.st_mtim.tv_sec * 1000000000LL + (long long)sb.st_mtim.tv_nsec;
    return 0;
}

/* prev's clip for path when its file is unchanged and its map the same,
 * else NULL. */
static const pnb_library_clip *reusable(const pnb_library *prev, const char *path,
                                        const pnb_library_stamp *st, const char *map_name)
{
    for (int i = 0; prev && i < prev->nclips; i++) {
        const pnb_library_clip *c = &prev->clips[i];
        if (strcmp(c->path, path) == 0 && memcmp(&c->stamp, st, sizeof *st) == 0 &&
            strcmp(c->map_name, map_name) == 0)
            return c;
    }
    return NULL;
}

/* src's clip shared into c: the same data, one reference more. */
static void share_clip(pnb_library_clip *c, const pnb_library_clip *src)
{
    *c = *src;
    atomic_fetch_add(src->refs, 1);
}

static void clip_release(pnb_library_clip *c)
{
    if (c->refs && atomic_fetch_sub(c->refs, 1) > 1) return;
    free(c->refs);
    free(c->pos);
    pnb_motion_free(&c->motion);
}

/* The clip for file (read on first use); its index, or -1 with a reason. */
static int clip_for(pnb_library *lib, const char *file, const char *map_name, const loader *ld,
                    pnb_err *err)
{
    pnb_map_resolver resolve = ld->resolve;
    void *user = ld->user;
    char path[PNB_LIBRARY_PATH_MAX];
    if (strlen(lib->dir) + strlen(file) + 2 > sizeof path)
        return pnb_err_set(err, "%s: path too long", file);
    if (lib->dir[0]) snprintf(path, sizeof path, "%.500s/%.500s", lib->dir, file);
    else snprintf(path, sizeof path, "%.1000s", file);
    for (int i = 0; i < lib->nclips; i++)
        if (strcmp(lib->clips[i].path, path) == 0) return i;
    pnb_library_clip c;
    memset(&c, 0, sizeof c);
    pnb_library_stamp st;
    const pnb_library_clip *old = NULL;
    if (stamp_of(path, &st) == 0) old = reusable(ld->prev, path, &st, map_name ? map_name : "");
    if (old) {
        pnb_library_clip *nc = realloc(lib->clips, (size_t)(lib->nclips + 1) * sizeof *nc);
        if (!nc) return pnb_err_code(err, PNB_E_NOMEM, "%s: out of memory", file);
        lib->clips = nc;
        share_clip(&lib->clips[lib->nclips], old);
        return lib->nclips++;
    }
    snprintf(c.path, sizeof c.path, "%s", path);
    snprintf(c.map_name, sizeof c.map_name, "%s", map_name ? map_name : "");
    /* Stamped before the read: a file changed meanwhile is read again next time. */
    if (stamp_of(path, &c.stamp) != 0) memset(&c.stamp, 0, sizeof c.stamp);
    if (pnb_bvh_read(path, &c.motion, NULL, err) != 0) return -1;
    char mname[PNB_NAME_MAX];
    if (map_name) {
        snprintf(mname, sizeof mname, "%s", map_name);
    } else {
        int b = pnb_skeleton_recognise(&c.motion.skel);
        if (b < 0) {
            pnb_motion_free(&c.motion);
            return pnb_err_set(err, "%s: skeleton not recognised; give its joint map (\"map\")",
                               file);
        }
        snprintf(mname, sizeof mname, "%s", pnb_builtin_name((pnb_builtin)b));
    }
    char mpath[PNB_LIBRARY_PATH_MAX];
    int rc = -1;
    if (!resolve) {
        pnb_err_set(err, "no joint map search for map \"%s\"", mname);
    } else if (resolve(user, mname, mpath, sizeof mpath, err) == 0 &&
               pnb_jointmap_load_bound(mpath, &c.motion.skel, &c.map, err) == 0) {
        if (c.motion.nframes < 2 || !(c.motion.rate > 0)) {
            pnb_err_set(err, "%s: needs at least 2 frames and a frame rate", file);
        } else if (!(c.pos = malloc((size_t)c.motion.nframes * PNB_MODEL_NJOINTS * 3 *
                                    sizeof *c.pos))) {
            pnb_err_code(err, PNB_E_NOMEM, "%s: out of memory", file);
        } else if (pnb_jointmap_apply_motion(&c.map, &c.motion, c.pos, err) == 0) {
            c.leg = pnb_leg_length(c.pos);
            rc = c.leg > 0 ? 0 : pnb_err_set(err, "%s: the legs have no length", file);
        }
    }
    if (rc == 0 && (c.refs = malloc(sizeof *c.refs))) atomic_init(c.refs, 1);
    pnb_library_clip *nc = rc == 0 && c.refs
                               ? realloc(lib->clips, (size_t)(lib->nclips + 1) * sizeof *nc)
                               : NULL;
    if (!nc) {
        if (rc == 0) pnb_err_code(err, PNB_E_NOMEM, "%s: out of memory", file);
        clip_release(&c);
        return -1;
    }
    lib->clips = nc;
    lib->clips[lib->nclips] = c;
    return lib->nclips++;
}

static int int_field(const cJSON *e, const char *key, int *out, int def)
{
    const cJSON *v = cJSON_GetObjectItemCaseSensitive(e, key);
    if (!v) {
        *out = def;
        return 0;
    }
    /* In range before the cast, which is undefined for 1e50. */
    if (!cJSON_IsNumber(v) || !(v->valuedouble >= INT_MIN && v->valuedouble <= INT_MAX) ||
        v->valuedouble != (double)(int)v->valuedouble)
        return -1;
    *out = (int)v->valuedouble;
    return 0;
}

static int parse_segment(pnb_library *lib, const cJSON *e, int k, const loader *ld,
                         pnb_err *err)
{
    static const char *const keys[] = {"name", "file", "start", "end", "tags", "map",
                                       "description"};
    if (!cJSON_IsObject(e)) return pnb_err_set(err, "segment %d: not an object", k);
    for (const cJSON *it = e->child; it; it = it->next) {
        int known = 0;
        for (size_t i = 0; i < PNB_ARRAY_LEN(keys); i++)
            if (strcmp(it->string, keys[i]) == 0) known = 1;
        if (!known) return pnb_err_set(err, "segment %d: unknown key \"%s\"", k, it->string);
    }
    const cJSON *jn = cJSON_GetObjectItemCaseSensitive(e, "name");
    const cJSON *jf = cJSON_GetObjectItemCaseSensitive(e, "file");
    const cJSON *jm = cJSON_GetObjectItemCaseSensitive(e, "map");
    const cJSON *jt = cJSON_GetObjectItemCaseSensitive(e, "tags");
    if (!cJSON_IsString(jn) || !pnb_library_name_ok(jn->valuestring))
        return pnb_err_set(err, "segment %d: \"name\" must be 1-63 of [a-z0-9_-]", k);
    const char *name = jn->valuestring;
    if (pnb_library_find(lib, name) >= 0)
        return pnb_err_set(err, "segment \"%s\": the name is used twice", name);
    if (!cJSON_IsString(jf) || !pnb_library_file_ok(jf->valuestring))
        return pnb_err_set(err, "segment \"%s\": \"file\" must be a relative path inside the "
                           "library", name);
    if (jm && !cJSON_IsString(jm))
        return pnb_err_set(err, "segment \"%s\": \"map\" must be a string", name);
    if (jt && (!cJSON_IsArray(jt) || cJSON_GetArraySize(jt) > PNB_LIBRARY_MAX_TAGS))
        return pnb_err_set(err, "segment \"%s\": \"tags\" must be an array of at most %d "
                           "strings", name, PNB_LIBRARY_MAX_TAGS);
    pnb_library_segment s;
    memset(&s, 0, sizeof s);
    snprintf(s.name, sizeof s.name, "%s", name);
    snprintf(s.file, sizeof s.file, "%s", jf->valuestring);
    for (const cJSON *t = jt ? jt->child : NULL; t; t = t->next) {
        if (!cJSON_IsString(t) || strlen(t->valuestring) >= sizeof s.tags[0])
            return pnb_err_set(err, "segment \"%s\": tags must be strings under 32 bytes", name);
        snprintf(s.tags[s.ntags++], sizeof s.tags[0], "%s", t->valuestring);
    }
    int start, end;
    if (int_field(e, "start", &start, 0) != 0 || int_field(e, "end", &end, -1) != 0)
        return pnb_err_set(err, "segment \"%s\": \"start\" and \"end\" must be whole frame "
                           "numbers", name);
    pnb_err cerr = {0};
    int c = clip_for(lib, s.file, jm ? jm->valuestring : NULL, ld, &cerr);
    if (c < 0) return pnb_err_set(err, "segment \"%s\": %s", name, cerr.msg);
    int n = lib->clips[c].motion.nframes;
    if (end < 0) end = n;
    if (start < 0 || end > n || end - start < 2)
        return pnb_err_set(err, "segment \"%s\": frames [%d, %d) are not a range of at least 2 "
                           "in %s (%d frames)", name, start, end, s.file, n);
    const cJSON *jd = cJSON_GetObjectItemCaseSensitive(e, "description");
    if (cJSON_IsString(jd)) snprintf(s.description, sizeof s.description, "%s", jd->valuestring);
    s.clip = c;
    s.start = start;
    s.end = end;
    lib->segments[lib->nsegments++] = s;
    return 0;
}

int pnb_library_load(pnb_library *lib, const char *dir, pnb_map_resolver resolve, void *user,
                     pnb_err *err)
{
    return pnb_library_load_from(lib, dir, resolve, user, NULL, err);
}

int pnb_library_load_from(pnb_library *lib, const char *dir, pnb_map_resolver resolve,
                          void *user, const pnb_library *prev, pnb_err *err)
{
    const loader ld = {resolve, user, prev};
    memset(lib, 0, sizeof *lib);
    if (!dir || !*dir || strlen(dir) > 500)
        return pnb_err_set(err, "kata library: no folder given");
    snprintf(lib->dir, sizeof lib->dir, "%s", dir);
    char path[PNB_LIBRARY_PATH_MAX];
    snprintf(path, sizeof path, "%.500s/index.json", dir);
    cJSON *root = pnb_library_parse_file(path, err);
    if (!root) return -1;
    int rc = -1;
    const cJSON *ver = cJSON_GetObjectItemCaseSensitive(root, "version");
    const cJSON *segs = cJSON_GetObjectItemCaseSensitive(root, "segments");
    if (!cJSON_IsObject(root)) {
        pnb_err_set(err, "%s: not a JSON object", path);
    } else if (!cJSON_IsNumber(ver) || ver->valuedouble != 1) {
        pnb_err_set(err, "%s: \"version\" must be 1", path);
    } else if (!cJSON_IsArray(segs)) {
        pnb_err_set(err, "%s: \"segments\" must be an array", path);
    } else if (cJSON_GetArraySize(segs) > PNB_LIBRARY_MAX_SEGMENTS) {
        pnb_err_set(err, "%s: more than %d segments", path, PNB_LIBRARY_MAX_SEGMENTS);
    } else if (!(lib->segments = calloc(PNB_LIBRARY_MAX_SEGMENTS, sizeof *lib->segments))) {
        pnb_err_code(err, PNB_E_NOMEM, "%s: out of memory", path);
    } else {
        rc = 0;
        const cJSON *jd = cJSON_GetObjectItemCaseSensitive(root, "description");
        if (cJSON_IsString(jd))
            snprintf(lib->description, sizeof lib->description, "%s", jd->valuestring);
        for (const cJSON *it = root->child; it; it = it->next)
            if (strcmp(it->string, "version") && strcmp(it->string, "segments") &&
                strcmp(it->string, "description"))
                add_problem(lib, "%s: unknown key \"%s\" (ignored)", path, it->string);
        int k = 0;
        for (const cJSON *e = segs->child; e; e = e->next, k++) {
            pnb_err serr = {0};
            if (parse_segment(lib, e, k, &ld, &serr) != 0 &&
                add_problem(lib, "%s: %s", path, serr.msg) != 0) {
                rc = pnb_err_code(err, PNB_E_NOMEM, "%s: out of memory", path);
                break;
            }
        }
    }
    cJSON_Delete(root);
    return rc;
}

void pnb_library_free(pnb_library *lib)
{
    if (!lib) return;
    for (int i = 0; i < lib->nclips; i++) clip_release(&lib->clips[i]);
    free(lib->clips);
    free(lib->segments);
    for (int i = 0; i < lib->nproblems; i++) free(lib->problems[i]);
    free(lib->problems);
    memset(lib, 0, sizeof *lib);
}

int pnb_library_add(pnb_library *lib, const char *path, const char *name, const char *map,
                    pnb_map_resolver resolve, void *user, pnb_err *err)
{
    if (!pnb_library_name_ok(name)) return pnb_err_set(err, "%s: segment name must be 1-63 of [a-z0-9_-]", name);
    if (pnb_library_find(lib, name) >= 0) return pnb_err_set(err, "%s: the name is used twice", name);
    if (strlen(path) > 1000) return pnb_err_set(err, "path too long");
    if (!lib->segments && !(lib->segments = calloc(PNB_LIBRARY_MAX_SEGMENTS, sizeof *lib->segments)))
        return pnb_err_code(err, PNB_E_NOMEM, "out of memory");
    if (lib->nsegments >= PNB_LIBRARY_MAX_SEGMENTS)
        return pnb_err_set(err, "more than %d segments", PNB_LIBRARY_MAX_SEGMENTS);
    const loader ld = {resolve, user, NULL};
    int c = clip_for(lib, path, map, &ld, err);
    if (c < 0) return -1;
    pnb_library_segment *s = &lib->segments[lib->nsegments];
    memset(s, 0, sizeof *s);
    snprintf(s->name, sizeof s->name, "%s", name);
    snprintf(s->file, sizeof s->file, "%s", path);
    s->clip = c;
    s->start = 0;
    s->end = lib->clips[c].motion.nframes;
    return lib->nsegments++;
}

int pnb_library_find(const pnb_library *lib, const char *name)
{
    for (int i = 0; i < lib->nsegments; i++)
        if (strcmp(lib->segments[i].name, name) == 0) return i;
    return -1;
}

const pnb_library_clip *pnb_library_segment_clip(const pnb_library *lib, int seg)
{
    if (seg < 0 || seg >= lib->nsegments) return NULL;
    return &lib->clips[lib->segments[seg].clip];
}

long long pnb_library_unread_bytes(const char *dir, const pnb_library *prev)
{
    char path[PNB_LIBRARY_PATH_MAX];
    if (!dir || strlen(dir) > 500) return -1;
    snprintf(path, sizeof path, "%.500s/index.json", dir);
    pnb_err err = {0};
    cJSON *root = pnb_library_parse_file(path, &err);
    const cJSON *segs = cJSON_GetObjectItemCaseSensitive(root, "segments");
    if (!cJSON_IsArray(segs)) {
        cJSON_Delete(root);
        return -1;
    }
    long long bytes = 0;
    for (const cJSON *e = segs->child; e; e = e->next) {
        const cJSON *f = cJSON_GetObjectItemCaseSensitive(e, "file");
        const cJSON *m = cJSON_GetObjectItemCaseSensitive(e, "map");
        if (!cJSON_IsString(f) || !pnb_library_file_ok(f->valuestring)) continue;
        char cp[PNB_LIBRARY_PATH_MAX];
        snprintf(cp, sizeof cp, "%.500s/%.500s", dir, f->valuestring);
        pnb_library_stamp st;
        if (stamp_of(cp, &st) != 0) continue;
        if (!reusable(prev, cp, &st, cJSON_IsString(m) ? m->valuestring : "")) bytes += st.size;
    }
    cJSON_Delete(root);
    return bytes;
}
