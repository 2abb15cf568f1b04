/* pnbridge library: the kata library (index.json and its clips) as a
 * command, on the same folder the bridge reads.  The logic is the core's
 * (src/splice/libedit.h, src/splice/suggest.h); this file parses the
 * command lines and prints. */
#include <cjson/cJSON.h>
#include <getopt.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "model/infer.h"
#include "src/base/config.h"
#include "src/bvh/jointmap.h"
#include "src/cli/cli.h"
#include "src/cli/commands.h"
#include "src/splice/libedit.h"
#include "src/splice/library.h"
#include "src/splice/suggest.h"

#define CMD "library"

static const char usage_top[] =
    "Usage: pnbridge library add TAKE.bvh --name NAME --from T --to T [OPTIONS]\n"
    "       pnbridge library list [--json] [--library DIR]\n"
    "       pnbridge library remove NAME [--keep-clip] [--library DIR]\n"
    "       pnbridge library check [--model M.pnm] [--library DIR]\n"
    "       pnbridge library suggest TAKE.bvh [OPTIONS]\n"
    "\n"
    "The kata library the bridge splices from: DIR/index.json and its clips.\n"
    "DIR is the bridge's default, recordings/kata (found as the bridge finds it:\n"
    "here, else next to the executable), unless --library is given.  Run\n"
    "'pnbridge library COMMAND --help' for one command's options.  A running\n"
    "bridge takes a changed library on {\"cmd\":\"reload\"} or SIGHUP.\n";

static const char usage_add[] =
    "Usage: pnbridge library add TAKE.bvh --name NAME --from T --to T [OPTIONS]\n"
    "       pnbridge library add TAKE.bvh --name NAME --from-frame N --to-frame M [OPTIONS]\n"
    "\n"
    "Cuts the take's frames from T up to T (seconds; frame round(T x rate)), or\n"
    "frames [N, M) (M is the first frame not taken), into a clip of its own\n"
    "(the take's skeleton and rate) and adds it as segment NAME.  The clip is\n"
    "written before the index that names it, each file whole (a crash leaves\n"
    "the old index as it was).\n"
    "\n"
    "Options:\n"
    "  --name NAME          the segment's name: 1-63 of a-z 0-9 - _\n"
    "  --from T, --to T     the segment in seconds from the take's start\n"
    "  --from-frame N, --to-frame M  the segment in frames, [N, M)\n"
    "  --tags a,b           up to 8 tags\n"
    "  --description TEXT   what the segment is\n"
    "  --map NAME           the take's joint map when its skeleton is not PN or Axis\n"
    "                       Studio (pn, axis-studio, bandai-namco, cc-base or a .json)\n"
    "  --library DIR        the library folder (default recordings/kata)\n"
    "  --force              replace a segment of the same name\n"
    "  -h, --help           show this help\n";

static const char usage_list[] =
    "Usage: pnbridge library list [--json] [--library DIR]\n"
    "\n"
    "One line per segment of the index: name, frames, file, map, tags and the\n"
    "description; with --json the entries as a JSON array.  Nothing is loaded:\n"
    "'library check' reads the clips.\n";

static const char usage_remove[] =
    "Usage: pnbridge library remove NAME [--keep-clip] [--library DIR]\n"
    "\n"
    "Removes segment NAME from the index, then deletes its clip file unless\n"
    "--keep-clip is given or another segment uses the file.\n";

static const char usage_check[] =
    "Usage: pnbridge library check [--model M.pnm] [--library DIR]\n"
    "\n"
    "Loads the library as the bridge does and checks every segment: its clip\n"
    "reads, its skeleton has a joint map, its range lies inside the clip, its\n"
    "rate is one the detector takes (1 to 1000 fps), it lasts as long as the\n"
    "connector's context (read from the model, default model/default.pnm) and\n"
    "as the detector's opening (so it can be armed).  One line per problem on\n"
    "stdout; exit status 1 when there is any.\n";

static const char usage_suggest[] =
    "Usage: pnbridge library suggest TAKE.bvh [OPTIONS]\n"
    "\n"
    "Proposes segments from the take's motion: held stances (the mean joint\n"
    "speed under a threshold for at least --min-hold seconds) and each\n"
    "movement between two of them, with --pad seconds of stillness kept on\n"
    "each side.  Each row ends with the 'library add' options that cut it.\n"
    "\n"
    "Options:\n"
    "  --map NAME       the take's joint map (as for add)\n"
    "  --min-hold S     shortest hold (default 0.5)\n"
    "  --threshold X    still means under X leg lengths per second (default 0.12)\n"
    "  --pad S          stillness kept before and after a movement (default 0.25)\n"
    "  --stance S       shortest hold listed as a stance of its own (default 1.0)\n"
    "  -h, --help       show this help\n";

/* ---- shared --------------------------------------------------------------------- */

static int resolve(void *user, const char *name, char *path, size_t cap, pnb_err *err)
{
    (void)user;
    return pnb_jointmap_find(name, path, cap, err);
}

/* The library folder: --library as given, else the bridge's default
 * found as the bridge finds it. */
static void library_dir(const char *given, char *out, size_t cap)
{
    if (given) snprintf(out, cap, "%s", given);
    else pnb_library_find_dir(NULL, out, cap);
}

/* The take at path as a one-segment library: read, its joint map found and
 * its model positions computed (what add and suggest need). */
static int load_take(const char *path, const char *map, pnb_library *take, pnb_err *err)
{
    memset(take, 0, sizeof *take);
    return pnb_library_add(take, path, "take", map, resolve, NULL, err) < 0 ? -1 : 0;
}

/* A seconds option as a frame of a take at rate. */
static int frame_at(double t, double rate)
{
    return (int)lround(t * rate);
}

/* Splits "a,b,c" into tags (pointers into buf, a copy); the count, or -1. */
static int split_tags(const char *s, char *buf, size_t cap, const char **tags)
{
    snprintf(buf, cap, "%s", s);
    int n = 0;
    for (char *p = buf; *p;) {
        char *c = strchr(p, ',');
        if (c) *c = 0;
        if (!*p || n == PNB_LIBRARY_MAX_TAGS) return -1;
        tags[n++] = p;
        if (!c) break;
        p = c + 1;
    }
    return n;
}

/* ---- add ------------------------------------------------------------------------ */

static int cmd_add(int argc, char **argv)
{
    enum { O_NAME = 256, O_FROM, O_TO, O_FROMF, O_TOF, O_TAGS, O_DESC, O_MAP, O_LIB, O_FORCE };
    static const struct option opts[] = {
        {"name", required_argument, NULL, O_NAME}, {"from", required_argument, NULL, O_FROM},
        {"to", required_argument, NULL, O_TO}, {"from-frame", required_argument, NULL, O_FROMF},
        {"to-frame", required_argument, NULL, O_TOF}, {"tags", required_argument, NULL, O_TAGS},
        {"description", required_argument, NULL, O_DESC},
        {"map", required_argument, NULL, O_MAP}, {"library", required_argument, NULL, O_LIB},
        {"force", no_argument, NULL, O_FORCE}, {"help", no_argument, NULL, 'h'},
        {NULL, 0, NULL, 0},
    };
    pnb_libadd a;
    memset(&a, 0, sizeof a);
    const char *lib = NULL, *tags = NULL;
    double from = NAN, to = NAN;
    long from_f = -1, to_f = -1;
    int c;
    while ((c = getopt_long(argc, argv, "h", opts, NULL)) != -1) {
        switch (c) {
        case O_NAME: a.name = optarg; break;
        case O_FROM:
        case O_TO:
            if (pnb_parse_double(optarg, 0, 1e6, c == O_FROM ? &from : &to) != 0)
                return pnb_cli_usage_error(CMD, usage_add, "--%s must be seconds (0 or more)",
                                           c == O_FROM ? "from" : "to");
            break;
        case O_FROMF:
        case O_TOF:
            if (pnb_parse_int(optarg, 0, 100000000, c == O_FROMF ? &from_f : &to_f) != 0)
                return pnb_cli_usage_error(CMD, usage_add, "--%s must be a frame number",
                                           c == O_FROMF ? "from-frame" : "to-frame");
            break;
        case O_TAGS: tags = optarg; break;
        case O_DESC: a.description = optarg; break;
        case O_MAP: a.map = optarg; break;
        case O_LIB: lib = optarg; break;
        case O_FORCE: a.force = 1; break;
        case 'h': fputs(usage_add, stdout); return PNB_EXIT_OK;
        default: return pnb_cli_usage_error(CMD, usage_add, "unknown option '%s'", argv[optind - 1]);
        }
    }
    if (argc - optind != 1) return pnb_cli_usage_error(CMD, usage_add, "give one take, TAKE.bvh");
    if (!a.name) return pnb_cli_usage_error(CMD, usage_add, "--name is required");
    int secs = !isnan(from) || !isnan(to), frames = from_f >= 0 || to_f >= 0;
    if (secs == frames || (secs && (isnan(from) || isnan(to))) ||
        (frames && (from_f < 0 || to_f < 0)))
        return pnb_cli_usage_error(CMD, usage_add, "give --from and --to, or --from-frame and "
                                   "--to-frame");
    char tagbuf[PNB_LIBRARY_MAX_TAGS * 40];
    const char *tagv[PNB_LIBRARY_MAX_TAGS];
    if (tags && (a.ntags = split_tags(tags, tagbuf, sizeof tagbuf, tagv)) < 0)
        return pnb_cli_usage_error(CMD, usage_add, "--tags takes 1 to %d names, a,b,c",
                                   PNB_LIBRARY_MAX_TAGS);
    a.tags = tagv;
    char dir[PNB_LIBRARY_PATH_MAX], file[128];
    library_dir(lib, dir, sizeof dir);
    pnb_err err = {0};
    pnb_library take;
    if (load_take(argv[optind], a.map, &take, &err) != 0) {
        pnb_library_free(&take);
        return pnb_cli_fail(CMD, "%s", err.msg);
    }
    const pnb_motion *m = &take.clips[0].motion;
    a.start = secs ? frame_at(from, m->rate) : (int)from_f;
    a.end = secs ? frame_at(to, m->rate) : (int)to_f;
    int rc = pnb_libedit_add(dir, m, &a, file, sizeof file, &err);
    if (rc == 0)
        printf("%s: segment %s, frames [%d, %d) of %s (%d frames, %.3f s at %g fps) as %s\n",
               dir, a.name, a.start, a.end, argv[optind], a.end - a.start,
               (a.end - a.start) / m->rate, m->rate, file);
    pnb_library_free(&take);
    return rc == 0 ? PNB_EXIT_OK : pnb_cli_fail(CMD, "%s", err.msg);
}

/* ---- list and remove --------------------------------------------------------------- */

/* Parses the options of list, remove and check: --library, and one flag
 * (--json, --keep-clip) and --model where the command has them. */
static int parse_simple(int argc, char **argv, const char *usage, const char *flag,
                        int want_model, const char **lib, int *flag_on, const char **model)
{
    enum { O_LIB = 256, O_FLAG, O_MODEL };
    struct option opts[] = {
        {"library", required_argument, NULL, O_LIB}, {"help", no_argument, NULL, 'h'},
        {flag ? flag : "model", flag ? no_argument : required_argument, NULL,
         flag ? O_FLAG : O_MODEL},
        {NULL, 0, NULL, 0},
    };
    if (!flag && !want_model) opts[2] = (struct option){NULL, 0, NULL, 0};
    int c;
    while ((c = getopt_long(argc, argv, "h", opts, NULL)) != -1) {
        switch (c) {
        case O_LIB: *lib = optarg; break;
        case O_FLAG: *flag_on = 1; break;
        case O_MODEL: *model = optarg; break;
        case 'h': fputs(usage, stdout); return 1;
        default:
            return pnb_cli_usage_error(CMD, usage, "unknown option '%s'", argv[optind - 1]);
        }
    }
    return 0;
}

static cJSON *entry_json(const pnb_libentry *e)
{
    cJSON *o = cJSON_CreateObject();
    if (!o) return NULL;
    cJSON_AddStringToObject(o, "name", e->name);
    cJSON_AddStringToObject(o, "file", e->file);
    cJSON_AddNumberToObject(o, "start", e->start);
    if (e->end >= 0) cJSON_AddNumberToObject(o, "end", e->end);
    else cJSON_AddNullToObject(o, "end");
    cJSON *t = cJSON_AddArrayToObject(o, "tags");
    for (int i = 0; t && i < e->ntags; i++) cJSON_AddItemToArray(t, cJSON_CreateString(e->tags[i]));
    if (e->map[0]) cJSON_AddStringToObject(o, "map", e->map);
    if (e->description[0]) cJSON_AddStringToObject(o, "description", e->description);
    return o;
}

static int cmd_list(int argc, char **argv)
{
    const char *lib = NULL, *model = NULL;
    int json = 0;
    int pr = parse_simple(argc, argv, usage_list, "json", 0, &lib, &json, &model);
    if (pr) return pr == 1 ? PNB_EXIT_OK : pr;
    if (optind != argc) return pnb_cli_usage_error(CMD, usage_list, "list takes no names");
    char dir[PNB_LIBRARY_PATH_MAX];
    library_dir(lib, dir, sizeof dir);
    pnb_err err = {0};
    pnb_libentry *v = NULL;
    int n = 0;
    if (pnb_libedit_entries(dir, &v, &n, &err) != 0) return pnb_cli_fail(CMD, "%s", err.msg);
    if (json) {
        cJSON *a = cJSON_CreateArray();
        for (int i = 0; a && i < n; i++) cJSON_AddItemToArray(a, entry_json(&v[i]));
        char *text = a ? cJSON_PrintUnformatted(a) : NULL;
        cJSON_Delete(a);
        free(v);
        if (!text) return pnb_cli_fail(CMD, "out of memory");
        puts(text);
        free(text);
        return PNB_EXIT_OK;
    }
    printf("%s: %d segments\n", dir, n);
    for (int i = 0; i < n; i++) {
        const pnb_libentry *e = &v[i];
        char range[48], tags[PNB_LIBRARY_MAX_TAGS * 33] = "";
        if (e->end >= 0) snprintf(range, sizeof range, "[%d, %d)", e->start, e->end);
        else snprintf(range, sizeof range, "[%d, end)", e->start);
        for (int k = 0; k < e->ntags; k++) {
            if (k) strcat(tags, ",");
            strcat(tags, e->tags[k]);
        }
        printf("%-24s %-14s %-28s map %-10s tags %-24s %s\n", e->name, range, e->file,
               e->map[0] ? e->map : "-", tags[0] ? tags : "-", e->description);
    }
    free(v);
    return PNB_EXIT_OK;
}

static int cmd_remove(int argc, char **argv)
{
    const char *lib = NULL, *model = NULL;
    int keep = 0, deleted = 0;
    int pr = parse_simple(argc, argv, usage_remove, "keep-clip", 0, &lib, &keep, &model);
    if (pr) return pr == 1 ? PNB_EXIT_OK : pr;
    if (argc - optind != 1) return pnb_cli_usage_error(CMD, usage_remove, "give one NAME");
    char dir[PNB_LIBRARY_PATH_MAX];
    library_dir(lib, dir, sizeof dir);
    pnb_err err = {0};
    if (pnb_libedit_remove(dir, argv[optind], keep, &deleted, &err) != 0)
        return pnb_cli_fail(CMD, "%s", err.msg);
    printf("%s: segment %s removed%s\n", dir, argv[optind],
           deleted ? ", and its clip file" : ", its clip file kept");
    return PNB_EXIT_OK;
}

/* ---- check ---------------------------------------------------------------------------- */

static void print_problem(void *user, const char *line)
{
    printf("%s: %s\n", (const char *)user, line);
}

static int cmd_check(int argc, char **argv)
{
    const char *lib = NULL, *model = NULL;
    int unused = 0;
    int pr = parse_simple(argc, argv, usage_check, NULL, 1, &lib, &unused, &model);
    if (pr) return pr == 1 ? PNB_EXIT_OK : pr;
    if (optind != argc) return pnb_cli_usage_error(CMD, usage_check, "check takes no names");
    char dir[PNB_LIBRARY_PATH_MAX], mpath[PNB_LIBRARY_PATH_MAX];
    library_dir(lib, dir, sizeof dir);
    pnb_err err = {0};
    pnb_libcheck_limits lim;
    pnb_libcheck_limits_default(&lim);
    if (model) snprintf(mpath, sizeof mpath, "%s", model);
    else if (pnb_find_shipped(PNB_DEFAULT_MODEL, mpath, sizeof mpath) != 0)
        return pnb_cli_fail(CMD, "no model: %s is not here nor next to the executable; give "
                                 "--model", PNB_DEFAULT_MODEL);
    nn_runtime *rt = NULL;
    if (nn_runtime_load(&rt, mpath, &err) != 0) return pnb_cli_fail(CMD, "%s", err.msg);
    double R = 0;
    int ctx = 0, gmin = 0, gmax = 0;
    nn_runtime_info(rt, &R, &ctx, &gmin, &gmax);
    nn_runtime_free(rt);
    lim.connector_s = (ctx - 1) / R;
    pnb_library L;
    if (pnb_library_load(&L, dir, resolve, NULL, &err) != 0) {
        pnb_library_free(&L);
        printf("%s\n", err.msg);
        return PNB_EXIT_FAIL;
    }
    for (int i = 0; i < L.nproblems; i++) printf("%s\n", L.problems[i]);
    int n = L.nproblems + pnb_libedit_check(&L, &lim, print_problem, dir);
    if (L.nsegments == 0 && n == 0) {
        printf("%s: no segment\n", dir);
        n = 1;
    }
    fprintf(stderr, "pnbridge library: %s: %d segments, %d problems (connector context %.3f s "
            "from %s, detector 1-1000 fps)\n", dir, L.nsegments, n, lim.connector_s, mpath);
    pnb_library_free(&L);
    return n ? PNB_EXIT_FAIL : PNB_EXIT_OK;
}

/* ---- suggest -------------------------------------------------------------------------- */

static int cmd_suggest(int argc, char **argv)
{
    enum { O_MAP = 256, O_HOLD, O_THR, O_PAD, O_STANCE };
    static const struct option opts[] = {
        {"map", required_argument, NULL, O_MAP}, {"min-hold", required_argument, NULL, O_HOLD},
        {"threshold", required_argument, NULL, O_THR}, {"pad", required_argument, NULL, O_PAD},
        {"stance", required_argument, NULL, O_STANCE}, {"help", no_argument, NULL, 'h'},
        {NULL, 0, NULL, 0},
    };
    pnb_suggest_opts so;
    pnb_suggest_opts_default(&so);
    const char *map = NULL;
    int c;
    while ((c = getopt_long(argc, argv, "h", opts, NULL)) != -1) {
        double *dst = c == O_HOLD ? &so.min_hold_s : c == O_THR ? &so.thr_legs
                    : c == O_PAD ? &so.pad_s : c == O_STANCE ? &so.stance_s : NULL;
        if (dst) {
            if (pnb_parse_double(optarg, c == O_PAD ? 0 : 0.001, 10, dst) != 0)
                return pnb_cli_usage_error(CMD, usage_suggest, "--min-hold, --threshold, --pad "
                                           "and --stance take a number up to 10");
            continue;
        }
        switch (c) {
        case O_MAP: map = optarg; break;
        case 'h': fputs(usage_suggest, stdout); return PNB_EXIT_OK;
        default:
            return pnb_cli_usage_error(CMD, usage_suggest, "unknown option '%s'", argv[optind - 1]);
        }
    }
    if (argc - optind != 1)
        return pnb_cli_usage_error(CMD, usage_suggest, "give one take, TAKE.bvh");
    const char *path = argv[optind];
    pnb_err err = {0};
    pnb_library take;
    pnb_suggest_result r;
    memset(&r, 0, sizeof r);
    if (load_take(path, map, &take, &err) != 0 ||
        pnb_suggest(take.clips[0].pos, take.clips[0].motion.nframes, take.clips[0].motion.rate,
                    &so, &r, &err) != 0) {
        pnb_library_free(&take);
        return pnb_cli_fail(CMD, "%s", err.msg);
    }
    double rate = take.clips[0].motion.rate;
    printf("%s: %d frames at %g fps; leg %.1f cm, still under %.1f cm/s for %.2f s: %d holds, "
           "%d segments\n", path, take.clips[0].motion.nframes, rate, r.leg_cm, r.thr_cm_s,
           so.min_hold_s, r.nholds, r.nrows);
    printf("%-3s %-9s %9s %9s %13s %8s %10s  %s\n", "#", "kind", "from s", "to s", "frames",
           "length s", "peak cm/s", "library add options");
    for (int i = 0; i < r.nrows; i++) {
        const pnb_suggest_row *w = &r.rows[i];
        char fr[32];
        snprintf(fr, sizeof fr, "%d-%d", w->start, w->end);
        /* Seconds to the millisecond give back the same frames at any rate
         * up to 1000 fps (round(t x rate) lands within half a frame). */
        printf("%-3d %-9s %9.3f %9.3f %13s %8.3f %10.1f  --name %s-%d --from %.3f --to %.3f%s%s\n",
               i + 1, pnb_suggest_kind_name(w->kind), w->start / rate, w->end / rate, fr,
               (w->end - w->start) / rate, w->peak_cm_s, pnb_suggest_kind_name(w->kind), i + 1,
               w->start / rate, w->end / rate, map ? " --map " : "", map ? map : "");
    }
    pnb_suggest_free(&r);
    pnb_library_free(&take);
    return PNB_EXIT_OK;
}

/* ---- dispatch ------------------------------------------------------------------------- */

int pnb_cmd_library(int argc, char **argv)
{
    static const struct {
        const char *name;
        int (*fn)(int, char **);
    } subs[] = {{"add", cmd_add}, {"list", cmd_list}, {"remove", cmd_remove},
                {"check", cmd_check}, {"suggest", cmd_suggest}};
    if (argc < 2) return pnb_cli_usage_error(CMD, usage_top, "give a command");
    if (strcmp(argv[1], "--help") == 0 || strcmp(argv[1], "-h") == 0) {
        fputs(usage_top, stdout);
        return PNB_EXIT_OK;
    }
    for (size_t i = 0; i < PNB_ARRAY_LEN(subs); i++) {
        if (strcmp(argv[1], subs[i].name) == 0) {
            optind = 1;
            return subs[i].fn(argc - 1, argv + 1);
        }
    }
    return pnb_cli_usage_error(CMD, usage_top, "unknown command '%s'", argv[1]);
}
