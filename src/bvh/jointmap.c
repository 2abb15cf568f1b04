/* Joint maps: parsing and checking the JSON, binding names to a skeleton,
 * and mapping source positions onto the 21 model joints. */
#include "src/bvh/jointmap.h"

#include <cjson/cJSON.h>
#include <errno.h>
#include <limits.h>
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#define MAP_FILE_MAX (1 << 20) /* bytes; a map is a few hundred */

static const char *const model_names[PNB_MODEL_NJOINTS] = {
    "Hips",
    "RightUpLeg", "RightLeg", "RightFoot",
    "LeftUpLeg", "LeftLeg", "LeftFoot",
    "Spine", "Spine1", "Spine2", "Spine3", "Neck", "Head",
    "RightShoulder", "RightArm", "RightForeArm", "RightHand",
    "LeftShoulder", "LeftArm", "LeftForeArm", "LeftHand",
};

/* The PN hierarchy restricted to the body: shoulders hang from Spine3. */
static const int model_parents[PNB_MODEL_NJOINTS] = {
    -1, 0, 1, 2, 0, 4, 5, 0, 7, 8, 9, 10, 11, 10, 13, 14, 15, 10, 17, 18, 19,
};

const char *pnb_model_joint_name(int i)
{
    return i >= 0 && i < PNB_MODEL_NJOINTS ? model_names[i] : NULL;
}

int pnb_model_joint_find(const char *name)
{
    for (int i = 0; i < PNB_MODEL_NJOINTS; i++)
        if (strcmp(model_names[i], name) == 0) return i;
    return -1;
}

int pnb_model_joint_parent(int i)
{
    return i >= 0 && i < PNB_MODEL_NJOINTS ? model_parents[i] : -1;
}

void pnb_model_bone_lengths(const float *pose, double len[PNB_MODEL_NJOINTS])
{
    len[0] = 0.0;
    for (int j = 1; j < PNB_MODEL_NJOINTS; j++) {
        const float *c = pose + 3 * j, *p = pose + 3 * model_parents[j];
        double dx = (double)c[0] - (double)p[0], dy = (double)c[1] - (double)p[1];
        double dz = (double)c[2] - (double)p[2];
        len[j] = sqrt(dx * dx + dy * dy + dz * dz);
    }
}

void pnb_model_fit_bones(float *pose, const double len[PNB_MODEL_NJOINTS], int passes)
{
    for (int it = 0; it < passes; it++) {
        /* Every bone's correction from the same positions, then applied
         * at once, each joint by the mean of the corrections it gets, so
         * the order of the bones does not matter (a mirrored pose gets the
         * mirrored fit). */
        double acc[PNB_MODEL_NJOINTS][3] = {{0}};
        int cnt[PNB_MODEL_NJOINTS] = {0};
        for (int j = 1; j < PNB_MODEL_NJOINTS; j++) {
            int pj = model_parents[j];
            const float *c = pose + 3 * j, *p = pose + 3 * pj;
            double d[3] = {(double)c[0] - (double)p[0], (double)c[1] - (double)p[1],
                           (double)c[2] - (double)p[2]};
            double l = sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2]);
            if (!(l > 1e-9)) continue;
            /* The child takes the whole error when the parent is the Hips. */
            double share = pj == PNB_MJ_HIPS ? 1.0 : 0.5, k = (l - len[j]) / l;
            for (int q = 0; q < 3; q++) acc[j][q] -= share * k * d[q];
            cnt[j]++;
            if (pj != PNB_MJ_HIPS) {
                for (int q = 0; q < 3; q++) acc[pj][q] += (1.0 - share) * k * d[q];
                cnt[pj]++;
            }
        }
        for (int j = 1; j < PNB_MODEL_NJOINTS; j++)
            for (int q = 0; q < 3 && cnt[j]; q++) pose[3 * j + q] += (float)(acc[j][q] / cnt[j]);
    }
}

/* ---- problem lists ------------------------------------------------------
 *
 * Validation goes on after the first problem so that the user sees them
 * all at once; each category is a comma-separated list. */

enum { PB_MISSING, PB_UNKNOWN_MODEL, PB_UNKNOWN_KEY, PB_BAD, PB_UNKNOWN_SOURCE, PB_COUNT };

static const char *const problem_titles[PB_COUNT] = {
    "missing model joints", "unknown model joints", "unknown keys", "bad values",
    "unknown source joints",
};

typedef struct problems {
    char list[PB_COUNT][PNB_ERR_MAX];
    int any;
} problems;

static void problem_add(problems *p, int kind, const char *fmt, ...) PNB_PRINTF(3, 4);

static void problem_add(problems *p, int kind, const char *fmt, ...)
{
    char item[PNB_ERR_MAX];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(item, sizeof item, fmt, ap);
    va_end(ap);
    char *l = p->list[kind];
    size_t n = strlen(l);
    /* The same unknown name used twice is listed once. */
    const char *s = l;
    size_t ilen = strlen(item);
    while ((s = strstr(s, item)) != NULL) {
        if ((s == l || s[-1] == ' ') && (s[ilen] == ',' || s[ilen] == '\0')) return;
        s += ilen;
    }
    snprintf(l + n, sizeof p->list[kind] - n, "%s%s", n ? ", " : "", item);
    p->any = 1;
}

static int problems_report(const problems *p, const char *origin, pnb_err *err)
{
    char msg[PNB_ERR_MAX];
    size_t n = (size_t)snprintf(msg, sizeof msg, "%s", origin);
    const char *sep = ": ";
    for (int k = 0; k < PB_COUNT; k++) {
        if (!p->list[k][0] || n >= sizeof msg) continue;
        n += (size_t)snprintf(msg + n, sizeof msg - n, "%s%s: %s", sep, problem_titles[k],
                              p->list[k]);
        sep = "; ";
    }
    return pnb_err_set(err, "%s", msg);
}

/* ---- parsing ------------------------------------------------------------ */

static int axis_from_string(const char *s)
{
    if (strcmp(s, "X") == 0 || strcmp(s, "x") == 0) return 0;
    if (strcmp(s, "Y") == 0 || strcmp(s, "y") == 0) return 1;
    if (strcmp(s, "Z") == 0 || strcmp(s, "z") == 0) return 2;
    return -1;
}

static int copy_name(char *dst, const cJSON *item, problems *p, const char *where)
{
    if (!cJSON_IsString(item) || !item->valuestring[0]) {
        problem_add(p, PB_BAD, "%s must be a joint name", where);
        return -1;
    }
    if (strlen(item->valuestring) >= PNB_NAME_MAX) {
        problem_add(p, PB_BAD, "%s is longer than %d characters", where, PNB_NAME_MAX - 1);
        return -1;
    }
    snprintf(dst, PNB_NAME_MAX, "%s", item->valuestring);
    return 0;
}

static void parse_joint(pnb_jointmap_src *src, const cJSON *v, const char *model, problems *p)
{
    char where[PNB_NAME_MAX + 16];
    src->t = 0;
    src->from_idx = src->to_idx = -1;
    if (cJSON_IsString(v)) {
        copy_name(src->from, v, p, model);
        return;
    }
    if (!cJSON_IsObject(v)) {
        problem_add(p, PB_BAD, "%s must be a source joint name or {from, to, t}", model);
        return;
    }
    int have_from = 0, have_to = 0, have_t = 0;
    for (const cJSON *c = v->child; c; c = c->next) {
        snprintf(where, sizeof where, "%s.%s", model, c->string);
        if (strcmp(c->string, "from") == 0) {
            have_from = copy_name(src->from, c, p, where) == 0;
        } else if (strcmp(c->string, "to") == 0) {
            have_to = copy_name(src->to, c, p, where) == 0;
        } else if (strcmp(c->string, "t") == 0) {
            have_t = 1;
            if (!cJSON_IsNumber(c) || !isfinite(c->valuedouble) || c->valuedouble < 0 ||
                c->valuedouble > 1)
                problem_add(p, PB_BAD, "%s must be a number in [0, 1]", where);
            else
                src->t = c->valuedouble;
        } else {
            problem_add(p, PB_UNKNOWN_KEY, "joints.%s", where);
        }
    }
    if (!have_from) problem_add(p, PB_BAD, "%s has no \"from\"", model);
    if (!have_to) problem_add(p, PB_BAD, "%s has no \"to\"", model);
    if (!have_t) problem_add(p, PB_BAD, "%s has no \"t\"", model);
}

static void parse_joints(pnb_jointmap *m, const cJSON *joints, problems *p)
{
    int seen[PNB_MODEL_NJOINTS] = {0};
    if (!cJSON_IsObject(joints)) {
        problem_add(p, PB_BAD, "\"joints\" must be an object");
        return;
    }
    for (const cJSON *c = joints->child; c; c = c->next) {
        int j = pnb_model_joint_find(c->string);
        if (j < 0) {
            problem_add(p, PB_UNKNOWN_MODEL, "%s", c->string);
            continue;
        }
        if (seen[j]++) {
            problem_add(p, PB_BAD, "%s given twice", c->string);
            continue;
        }
        parse_joint(&m->joint[j], c, c->string, p);
    }
    for (int j = 0; j < PNB_MODEL_NJOINTS; j++)
        if (!seen[j]) problem_add(p, PB_MISSING, "%s", model_names[j]);
}

/* Default pairs: RightX <-> LeftX among the model joints. */
static void default_mirror(int *mirror)
{
    for (int j = 0; j < PNB_MODEL_NJOINTS; j++) {
        mirror[j] = j;
        const char *n = model_names[j];
        char other[PNB_NAME_MAX];
        if (strncmp(n, "Right", 5) == 0) snprintf(other, sizeof other, "Left%s", n + 5);
        else if (strncmp(n, "Left", 4) == 0) snprintf(other, sizeof other, "Right%s", n + 4);
        else continue;
        mirror[j] = pnb_model_joint_find(other);
    }
}

static int model_joint_item(const cJSON *item, problems *p, const char *where)
{
    if (!cJSON_IsString(item)) {
        problem_add(p, PB_BAD, "%s must name model joints", where);
        return -1;
    }
    int j = pnb_model_joint_find(item->valuestring);
    if (j < 0) problem_add(p, PB_UNKNOWN_MODEL, "%s", item->valuestring);
    return j;
}

static void parse_pairs(pnb_jointmap *m, const cJSON *pairs, problems *p)
{
    for (int j = 0; j < PNB_MODEL_NJOINTS; j++) m->mirror[j] = j;
    if (!cJSON_IsArray(pairs)) {
        problem_add(p, PB_BAD, "\"pairs\" must be an array of [right, left] arrays");
        return;
    }
    for (const cJSON *c = pairs->child; c; c = c->next) {
        if (!cJSON_IsArray(c) || cJSON_GetArraySize(c) != 2) {
            problem_add(p, PB_BAD, "each of \"pairs\" must be [right, left]");
            continue;
        }
        int a = model_joint_item(cJSON_GetArrayItem(c, 0), p, "pairs");
        int b = model_joint_item(cJSON_GetArrayItem(c, 1), p, "pairs");
        if (a < 0 || b < 0) continue;
        if (a == b || m->mirror[a] != a || m->mirror[b] != b) {
            problem_add(p, PB_BAD, "pairs: %s and %s must be two joints in no other pair",
                        model_names[a], model_names[b]);
            continue;
        }
        m->mirror[a] = b;
        m->mirror[b] = a;
    }
}

static void parse_feet(pnb_jointmap *m, const cJSON *feet, problems *p)
{
    if (!cJSON_IsArray(feet) || cJSON_GetArraySize(feet) != 2) {
        problem_add(p, PB_BAD, "\"feet\" must be [right, left] model joints");
        return;
    }
    for (int i = 0; i < 2; i++) {
        int j = model_joint_item(cJSON_GetArrayItem(feet, i), p, "feet");
        if (j >= 0) m->feet[i] = j;
    }
    if (m->feet[0] == m->feet[1]) problem_add(p, PB_BAD, "\"feet\" must be two joints");
}

static void parse_top(pnb_jointmap *m, const cJSON *root, problems *p)
{
    int have_joints = 0, src_mirror = 0;
    for (const cJSON *c = root->child; c; c = c->next) {
        const char *k = c->string;
        int dup = 0;
        for (const cJSON *d = root->child; d != c; d = d->next) dup |= strcmp(d->string, k) == 0;
        if (dup) {
            problem_add(p, PB_BAD, "\"%s\" given twice", k);
        } else if (strcmp(k, "joints") == 0) {
            have_joints = 1;
            parse_joints(m, c, p);
        } else if (strcmp(k, "name") == 0 || strcmp(k, "description") == 0 ||
                   strcmp(k, "source") == 0) {
            if (!cJSON_IsString(c)) problem_add(p, PB_BAD, "\"%s\" must be a string", k);
            else if (strcmp(k, "name") == 0) snprintf(m->name, sizeof m->name, "%s", c->valuestring);
        } else if (strcmp(k, "version") == 0) {
            if (!cJSON_IsNumber(c) || c->valuedouble != 1.0)
                problem_add(p, PB_BAD, "\"version\" must be 1");
        } else if (strcmp(k, "up") == 0) {
            int a = cJSON_IsString(c) ? axis_from_string(c->valuestring) : -1;
            if (a != 1 && a != 2) problem_add(p, PB_BAD, "\"up\" must be \"Y\" or \"Z\"");
            else m->up_axis = a;
        } else if (strcmp(k, "scale") == 0) {
            if (!cJSON_IsNumber(c) || !isfinite(c->valuedouble) || c->valuedouble <= 0)
                problem_add(p, PB_BAD, "\"scale\" must be a positive number (cm per unit)");
            else m->scale = c->valuedouble;
        } else if (strcmp(k, "mirror_axis") == 0) {
            int a = cJSON_IsString(c) ? axis_from_string(c->valuestring) : -1;
            if (a < 0) problem_add(p, PB_BAD, "\"mirror_axis\" must be \"X\", \"Y\" or \"Z\"");
            else src_mirror = a;
        } else if (strcmp(k, "pairs") == 0) {
            parse_pairs(m, c, p);
        } else if (strcmp(k, "feet") == 0) {
            parse_feet(m, c, p);
        } else {
            problem_add(p, PB_UNKNOWN_KEY, "%s", k);
        }
    }
    if (!have_joints) problem_add(p, PB_BAD, "no \"joints\" object");
    /* The mirror axis is given in source coordinates and must be
     * horizontal; in model coordinates source Y of a Z-up file is -Z. */
    if (src_mirror == m->up_axis) {
        problem_add(p, PB_BAD, "\"mirror_axis\" must be horizontal, not the up axis");
    } else {
        m->mirror_axis = src_mirror;
        if (m->up_axis == 2 && src_mirror == 1) m->mirror_axis = 2;
    }
}

static void stem_of(const char *path, char *out, size_t cap)
{
    const char *b = strrchr(path, '/');
    b = b ? b + 1 : path;
    size_t n = strlen(b);
    if (n > 5 && strcmp(b + n - 5, ".json") == 0) n -= 5;
    snprintf(out, cap, "%.*s", (int)n, b);
}

static int read_file(const char *path, char **data, size_t *len, pnb_err *err)
{
    FILE *f = fopen(path, "rb");
    if (!f) return pnb_err_set(err, "%s: %s", path, strerror(errno));
    char *buf = malloc(MAP_FILE_MAX + 1);
    if (!buf) {
        fclose(f);
        return pnb_err_code(err, PNB_E_NOMEM, "%s: out of memory", path);
    }
    size_t n = fread(buf, 1, MAP_FILE_MAX + 1, f);
    int bad = ferror(f);
    fclose(f);
    if (bad || n > MAP_FILE_MAX) {
        free(buf);
        return pnb_err_set(err, "%s: %s", path,
                           bad ? "read error" : "larger than 1 MiB, not a joint map");
    }
    buf[n] = '\0';
    *data = buf;
    *len = n;
    return 0;
}

/* ---- loading and binding ------------------------------------------------ */

/* Fills indices, listing unknown names in p; returns the number unknown. */
static int resolve(pnb_jointmap *map, const pnb_skeleton *skel, problems *p)
{
    int bad = 0;
    for (int j = 0; j < PNB_MODEL_NJOINTS; j++) {
        pnb_jointmap_src *s = &map->joint[j];
        s->from_idx = pnb_skeleton_find(skel, s->from);
        s->to_idx = s->to[0] ? pnb_skeleton_find(skel, s->to) : s->from_idx;
        /* An empty name was already reported by the parser. */
        if (s->from[0] && s->from_idx < 0) {
            problem_add(p, PB_UNKNOWN_SOURCE, "%s", s->from);
            bad++;
        }
        if (s->to[0] && s->to_idx < 0) {
            problem_add(p, PB_UNKNOWN_SOURCE, "%s", s->to);
            bad++;
        }
    }
    return bad;
}

static int map_from_text(const char *text, size_t len, const char *origin,
                         const pnb_skeleton *skel, pnb_jointmap *out, pnb_err *err)
{
    memset(out, 0, sizeof *out);
    snprintf(out->origin, sizeof out->origin, "%s", origin);
    out->up_axis = 1;
    out->scale = 1.0;
    out->mirror_axis = 0;
    out->feet[0] = PNB_MJ_RIGHT_FOOT;
    out->feet[1] = PNB_MJ_LEFT_FOOT;
    default_mirror(out->mirror);
    for (int j = 0; j < PNB_MODEL_NJOINTS; j++)
        out->joint[j].from_idx = out->joint[j].to_idx = -1;

    const char *end = NULL;
    cJSON *root = cJSON_ParseWithLengthOpts(text, len, &end, 0);
    if (!root) {
        /* cJSON reports where it stopped; turn that into line:column. */
        size_t off = end && end >= text ? (size_t)(end - text) : 0;
        int line = 1, col = 1;
        for (size_t i = 0; i < off && i < len; i++) {
            if (text[i] == '\n') line++, col = 1;
            else col++;
        }
        memset(out, 0, sizeof *out);
        return pnb_err_set(err, "%s:%d:%d: not valid JSON", origin, line, col);
    }
    problems p;
    memset(&p, 0, sizeof p);
    if (!cJSON_IsObject(root)) problem_add(&p, PB_BAD, "the file must hold one JSON object");
    else parse_top(out, root, &p);
    cJSON_Delete(root);
    if (skel) resolve(out, skel, &p);
    if (!out->name[0]) stem_of(origin, out->name, sizeof out->name);
    if (p.any) {
        problems_report(&p, origin, err);
        memset(out, 0, sizeof *out);
        return -1;
    }
    out->src_njoints = skel ? skel->njoints : 0;
    return 0;
}

int pnb_jointmap_parse(const char *text, size_t len, const char *origin, pnb_jointmap *out,
                       pnb_err *err)
{
    return map_from_text(text, len, origin, NULL, out, err);
}

static int load_file(const char *path, const pnb_skeleton *skel, pnb_jointmap *out,
                     pnb_err *err)
{
    char *text = NULL;
    size_t len = 0;
    memset(out, 0, sizeof *out);
    if (read_file(path, &text, &len, err) != 0) return -1;
    int rc = map_from_text(text, len, path, skel, out, err);
    free(text);
    return rc;
}

int pnb_jointmap_load(const char *path, pnb_jointmap *out, pnb_err *err)
{
    return load_file(path, NULL, out, err);
}

int pnb_jointmap_load_bound(const char *path, const pnb_skeleton *skel, pnb_jointmap *out,
                            pnb_err *err)
{
    if (skel->njoints <= 0) {
        memset(out, 0, sizeof *out);
        return pnb_err_set(err, "%s: the source skeleton has no joints", path);
    }
    return load_file(path, skel, out, err);
}

/* ---- binding a loaded map ----------------------------------------------- */

static void unbind(pnb_jointmap *map)
{
    for (int j = 0; j < PNB_MODEL_NJOINTS; j++)
        map->joint[j].from_idx = map->joint[j].to_idx = -1;
    map->src_njoints = 0;
}

int pnb_jointmap_bind(pnb_jointmap *map, const pnb_skeleton *skel, pnb_err *err)
{
    problems p;
    memset(&p, 0, sizeof p);
    if (skel->njoints <= 0) {
        unbind(map);
        return pnb_err_set(err, "%s: the source skeleton has no joints", map->origin);
    }
    for (int j = 0; j < PNB_MODEL_NJOINTS; j++)
        if (!map->joint[j].from[0]) {
            unbind(map);
            return pnb_err_set(err, "%s: no source for %s: the map was not loaded",
                               map->origin[0] ? map->origin : "joint map", model_names[j]);
        }
    if (resolve(map, skel, &p) > 0) {
        unbind(map);
        return problems_report(&p, map->origin, err);
    }
    map->src_njoints = skel->njoints;
    return 0;
}

/* ---- lookup by name ----------------------------------------------------- */

int pnb_jointmap_path(const char *maps_dir, const char *name, char *buf, size_t cap,
                      pnb_err *err)
{
    size_t n = strlen(name);
    if (n == 0) return pnb_err_set(err, "empty joint map name");
    int is_path = strchr(name, '/') != NULL || (n > 5 && strcmp(name + n - 5, ".json") == 0);
    int w;
    if (is_path) {
        w = snprintf(buf, cap, "%s", name);
    } else {
        for (size_t i = 0; i < n; i++) {
            char c = name[i];
            int ok = (c >= 'a' && c <= 'z') || (c >= 'A' && c <= 'Z') ||
                     (c >= '0' && c <= '9') || c == '-' || c == '_';
            if (!ok)
                return pnb_err_set(err, "joint map name '%s': use letters, digits, '-' and '_', "
                                        "or give a path to a .json file", name);
        }
        w = snprintf(buf, cap, "%s/%s.json", maps_dir && *maps_dir ? maps_dir : ".", name);
    }
    if (w < 0 || (size_t)w >= cap) return pnb_err_set(err, "joint map path too long: %s", name);
    return 0;
}

int pnb_jointmap_find(const char *name, char *path, size_t cap, pnb_err *err)
{
    size_t n = strlen(name);
    if (n == 0) return pnb_err_set(err, "empty joint map name");
    if (strchr(name, '/') || (n > 5 && strcmp(name + n - 5, ".json") == 0)) {
        if ((size_t)snprintf(path, cap, "%s", name) >= cap)
            return pnb_err_set(err, "joint map path too long");
        return 0;
    }
    char dirs[4][PATH_MAX];
    int nd = 0;
    const char *env = getenv("PNB_MAPS_DIR");
    if (env && *env) snprintf(dirs[nd++], PATH_MAX, "%s", env);
    snprintf(dirs[nd++], PATH_MAX, "model/maps");
    char self[PATH_MAX] = "";
    ssize_t k = readlink("/proc/self/exe", self, sizeof self - 1);
    if (k > 0) self[k] = '\0';
    char *slash = strrchr(self, '/');
    if (slash) {
        *slash = '\0';
        snprintf(dirs[nd++], PATH_MAX, "%.3000s/model/maps", self);
        snprintf(dirs[nd++], PATH_MAX, "%.3000s/../model/maps", self);
    }
    for (int i = 0; i < nd; i++) {
        if (pnb_jointmap_path(dirs[i], name, path, cap, err) < 0) return -1;
        if (access(path, R_OK) == 0) return 0;
    }
    return pnb_err_set(err, "joint map '%s' not found (looked for %s.json in %s%s%s"
                       "./model/maps and the executable's model/maps; give a path to a "
                       ".json file instead)", name, name, env && *env ? "$PNB_MAPS_DIR=" : "",
                       env && *env ? env : "", env && *env ? ", " : "");
}

int pnb_jointmap_load_named(const char *maps_dir, const char *name, pnb_jointmap *out,
                            pnb_err *err)
{
    char path[4096];
    memset(out, 0, sizeof *out);
    if (pnb_jointmap_path(maps_dir, name, path, sizeof path, err) != 0) return -1;
    return pnb_jointmap_load(path, out, err);
}

/* ---- applying ----------------------------------------------------------- */

void pnb_jointmap_apply(const pnb_jointmap *map, const pnb_vec3 *global_pos, float *out)
{
    for (int j = 0; j < PNB_MODEL_NJOINTS; j++) {
        const pnb_jointmap_src *s = &map->joint[j];
        pnb_vec3 a = global_pos[s->from_idx], b = global_pos[s->to_idx];
        double t = s->t;
        double x = a.x + t * (b.x - a.x), y = a.y + t * (b.y - a.y), z = a.z + t * (b.z - a.z);
        x *= map->scale;
        y *= map->scale;
        z *= map->scale;
        if (map->up_axis == 2) {
            /* Z up to Y up: a -90 degree turn about X keeps handedness. */
            double ny = z, nz = -y;
            y = ny;
            z = nz;
        }
        out[3 * j + 0] = (float)x;
        out[3 * j + 1] = (float)y;
        out[3 * j + 2] = (float)z;
    }
}

int pnb_jointmap_apply_motion(const pnb_jointmap *map, const pnb_motion *m, float *out,
                              pnb_err *err)
{
    int n = m->skel.njoints;
    if (map->src_njoints <= 0) return pnb_err_set(err, "%s: joint map is not bound", map->origin);
    if (map->src_njoints != n)
        return pnb_err_set(err, "%s: bound to a skeleton of %d joints, the clip has %d",
                           map->origin, map->src_njoints, n);
    pnb_vec3 *pos = malloc((size_t)n * sizeof *pos);
    pnb_quat *rot = malloc((size_t)n * sizeof *rot);
    if (!pos || !rot) {
        free(pos);
        free(rot);
        return pnb_err_code(err, PNB_E_NOMEM, "out of memory for forward kinematics");
    }
    for (int f = 0; f < m->nframes; f++) {
        pnb_fk(&m->skel, m->values + (size_t)f * (size_t)m->skel.nchannels, pos, rot);
        pnb_jointmap_apply(map, pos, out + (size_t)f * PNB_MODEL_NJOINTS * 3);
    }
    free(pos);
    free(rot);
    return 0;
}

void pnb_jointmap_mirror(const pnb_jointmap *map, float *pos, int T)
{
    int ax = map->mirror_axis;
    for (int f = 0; f < T; f++) {
        float *p = pos + (size_t)f * PNB_MODEL_NJOINTS * 3;
        for (int j = 0; j < PNB_MODEL_NJOINTS; j++) p[3 * j + ax] = -p[3 * j + ax];
        for (int j = 0; j < PNB_MODEL_NJOINTS; j++) {
            int k = map->mirror[j];
            if (k <= j) continue;
            for (int c = 0; c < 3; c++) {
                float t = p[3 * j + c];
                p[3 * j + c] = p[3 * k + c];
                p[3 * k + c] = t;
            }
        }
    }
}
