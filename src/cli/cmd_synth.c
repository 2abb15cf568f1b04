/* pnbridge synth: write the synthetic Naginata-Do kata library (and a
 * performance take) as BVH files with their index.json. */
#include <cjson/cJSON.h>
#include <errno.h>
#include <getopt.h>
#include <inttypes.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

#include "src/bvh/bvh.h"
#include "src/cli/cli.h"
#include "src/synth/synth.h"

static const char usage[] =
    "Usage: pnbridge synth -o DIR [--seed N] [--rate FPS] [--force]\n"
    "                      [--performance FILE [--seconds S]]\n"
    "\n"
    "Writes the synthetic Naginata-Do kata library on the built-in PN skeleton:\n"
    "DIR/NAME.bvh for each clip (chudan-, hasso-, waki- and jodan-no-kamae;\n"
    "men-uchi, kote-uchi and tsuki with okuri-ashi; sune-uchi and do-uchi with\n"
    "ayumi-ashi) and DIR/index.json naming them as segments for the kata library.\n"
    "The same seed always gives the same bytes.  With --performance it also\n"
    "writes FILE, a longer take that moves between kamae and strikes with idle\n"
    "sway in between, and beside it FILE's name with .json for .bvh: its\n"
    "timeline, in the index.json format.\n"
    "\n"
    "Options:\n"
    "  -o, --output DIR      folder for the clips and index.json (made if missing)\n"
    "  --seed N              seed of the variation (default 1)\n"
    "  --rate FPS            frame rate, 1 to 1000 (default 120)\n"
    "  --performance FILE    also write the performance take to FILE (.bvh)\n"
    "  --seconds S           its length, 1 to 3600 s (default 30)\n"
    "  --force               overwrite files that exist (refused otherwise)\n"
    "  -h, --help            show this help\n";

#define PATH_CAP 4096

static int exists(const char *path)
{
    struct stat st;
    return stat(path, &st) == 0;
}

/* mkdir -p: makes dir and any missing parents. */
static int make_dirs(const char *dir, pnb_err *err)
{
    char buf[PATH_CAP];
    if (snprintf(buf, sizeof buf, "%s", dir) >= (int)sizeof buf)
        return pnb_err_set(err, "%s: path too long", dir);
    for (char *p = buf + 1;; p++) {
        if (*p != '/' && *p != '\0') continue;
        char c = *p;
        *p = '\0';
        if (mkdir(buf, 0777) != 0 && errno != EEXIST)
            return pnb_err_set(err, "%s: %s", buf, strerror(errno));
        *p = c;
        if (!c) break;
    }
    struct stat st;
    if (stat(dir, &st) != 0 || !S_ISDIR(st.st_mode))
        return pnb_err_set(err, "%s: not a folder", dir);
    return 0;
}

/* Writes through a temporary file renamed into place, so a failure never
 * leaves half a file under the final name. */
static int write_bvh(const char *path, const pnb_motion *m, pnb_err *err)
{
    char tmp[PATH_CAP + 8];
    snprintf(tmp, sizeof tmp, "%s.tmp", path);
    if (pnb_bvh_write_file(tmp, m, err) != 0) {
        remove(tmp);
        return -1;
    }
    if (rename(tmp, path) != 0) {
        int e = errno;
        remove(tmp);
        return pnb_err_set(err, "%s: %s", path, strerror(e));
    }
    return 0;
}

static int write_text(const char *path, const char *text, pnb_err *err)
{
    char tmp[PATH_CAP + 8];
    snprintf(tmp, sizeof tmp, "%s.tmp", path);
    FILE *f = fopen(tmp, "wb");
    if (!f) return pnb_err_set(err, "%s: %s", tmp, strerror(errno));
    int bad = fputs(text, f) < 0 || fputc('\n', f) == EOF;
    if (fclose(f) != 0) bad = 1;
    if (bad || rename(tmp, path) != 0) {
        int e = errno;
        remove(tmp);
        return pnb_err_set(err, "%s: %s", path, strerror(e ? e : EIO));
    }
    return 0;
}

static cJSON *segment_json(const char *name, const char *file, int start, int end,
                           const pnb_synth_info *info)
{
    cJSON *o = cJSON_CreateObject();
    cJSON_AddStringToObject(o, "name", name);
    cJSON_AddStringToObject(o, "file", file);
    cJSON_AddNumberToObject(o, "start", start);
    cJSON_AddNumberToObject(o, "end", end);
    cJSON *tags = cJSON_AddArrayToObject(o, "tags");
    for (int t = 0; info->tags[t]; t++)
        cJSON_AddItemToArray(tags, cJSON_CreateString(info->tags[t]));
    cJSON_AddStringToObject(o, "description", info->description);
    return o;
}

/* The index document around segments (which it takes over); NULL when out
 * of memory.  The caller frees the text. */
static char *index_text(cJSON *segments, const char *what, uint64_t seed, double rate)
{
    char desc[512];
    snprintf(desc, sizeof desc,
             "%s: synthetic Naginata-Do on the built-in PN skeleton, made by pnbridge synth "
             "(seed %" PRIu64 ", %g fps); not captured motion",
             what, seed, rate);
    cJSON *root = cJSON_CreateObject();
    cJSON_AddNumberToObject(root, "version", 1);
    cJSON_AddStringToObject(root, "description", desc);
    cJSON_AddItemToObject(root, "segments", segments);
    char *text = cJSON_Print(root);
    cJSON_Delete(root);
    return text;
}

/* The last path component of path (after the last '/'). */
static const char *base_name(const char *path)
{
    const char *s = strrchr(path, '/');
    return s ? s + 1 : path;
}

/* FILE.bvh -> FILE.json (or FILE.json appended). */
static int timeline_path(const char *bvh, char *out, size_t cap)
{
    size_t n = strlen(bvh);
    if (n > 4 && strcmp(bvh + n - 4, ".bvh") == 0) n -= 4;
    return snprintf(out, cap, "%.*s.json", (int)n, bvh) < (int)cap ? 0 : -1;
}

static int write_library(const char *dir, uint64_t seed, double rate, pnb_err *err)
{
    cJSON *segs = cJSON_CreateArray();
    for (int i = 0; i < pnb_synth_count(); i++) {
        const pnb_synth_info *info = pnb_synth_info_at(i);
        char file[256], path[PATH_CAP];
        snprintf(file, sizeof file, "%s.bvh", info->name);
        snprintf(path, sizeof path, "%s/%s", dir, file);
        pnb_motion m;
        pnb_synth_stats st;
        if (pnb_synth_clip(i, seed, rate, &m, &st, err) != 0 || write_bvh(path, &m, err) != 0) {
            pnb_motion_free(&m);
            cJSON_Delete(segs);
            return -1;
        }
        cJSON_AddItemToArray(segs, segment_json(info->name, file, 0, m.nframes, info));
        printf("%s: %d frames, %.2f s\n", path, m.nframes, m.nframes / rate);
        pnb_motion_free(&m);
    }
    char path[PATH_CAP];
    snprintf(path, sizeof path, "%s/index.json", dir);
    char *text = index_text(segs, "The kata library", seed, rate);
    if (!text) return pnb_err_set(err, "out of memory");
    int rc = write_text(path, text, err);
    free(text);
    if (rc == 0) printf("%s: %d segments\n", path, pnb_synth_count());
    return rc;
}

static int write_performance(const char *file, const char *json, uint64_t seed, double rate,
                             double seconds, pnb_err *err)
{
    pnb_motion m;
    pnb_synth_segment *segs;
    int n;
    pnb_synth_stats st;
    if (pnb_synth_performance(seed, rate, seconds, &m, &segs, &n, &st, err) != 0) return -1;
    int rc = write_bvh(file, &m, err);
    if (rc == 0) {
        cJSON *arr = cJSON_CreateArray();
        for (int k = 0; k < n; k++)
            cJSON_AddItemToArray(arr, segment_json(segs[k].name, base_name(file), segs[k].start,
                                                   segs[k].end, pnb_synth_info_at(segs[k].clip)));
        char *text = index_text(arr, "A performance take", seed, rate);
        rc = text ? write_text(json, text, err) : pnb_err_set(err, "out of memory");
        free(text);
    }
    if (rc == 0) {
        printf("%s: %d frames, %.2f s\n", file, m.nframes, m.nframes / rate);
        printf("%s: %d segments\n", json, n);
    }
    free(segs);
    pnb_motion_free(&m);
    return rc;
}

int pnb_cmd_synth(int argc, char **argv)
{
    static const struct option opts[] = {
        {"output", required_argument, NULL, 'o'},
        {"seed", required_argument, NULL, 's'},
        {"rate", required_argument, NULL, 'r'},
        {"performance", required_argument, NULL, 'p'},
        {"seconds", required_argument, NULL, 'S'},
        {"force", no_argument, NULL, 'f'},
        {"help", no_argument, NULL, 'h'},
        {NULL, 0, NULL, 0},
    };
    const char *dir = NULL, *perf = NULL;
    uint64_t seed = PNB_SYNTH_SEED;
    double rate = PNB_SYNTH_RATE, seconds = PNB_SYNTH_PERFORMANCE_S;
    int force = 0, have_seconds = 0, c;
    while ((c = getopt_long(argc, argv, "ho:", opts, NULL)) != -1) {
        switch (c) {
        case 'o': dir = optarg; break;
        case 's': {
            char *end;
            errno = 0;
            unsigned long long v = strtoull(optarg, &end, 10);
            if (errno || !*optarg || *end || optarg[0] == '-')
                return pnb_cli_usage_error("synth", usage, "--seed takes a whole number, not '%s'",
                                           optarg);
            seed = (uint64_t)v;
            break;
        }
        case 'r':
            if (pnb_parse_double(optarg, 1.0, 1000.0, &rate) != 0)
                return pnb_cli_usage_error("synth", usage, "--rate takes 1 to 1000 fps, not '%s'",
                                           optarg);
            break;
        case 'p': perf = optarg; break;
        case 'S':
            if (pnb_parse_double(optarg, 1.0, 3600.0, &seconds) != 0)
                return pnb_cli_usage_error("synth", usage,
                                           "--seconds takes 1 to 3600, not '%s'", optarg);
            have_seconds = 1;
            break;
        case 'f': force = 1; break;
        case 'h': fputs(usage, stdout); return PNB_EXIT_OK;
        default:
            return pnb_cli_usage_error("synth", usage, "unknown or incomplete option '%s'",
                                       argv[optind - 1]);
        }
    }
    if (optind != argc)
        return pnb_cli_usage_error("synth", usage, "unexpected argument '%s'", argv[optind]);
    if (!dir) return pnb_cli_usage_error("synth", usage, "missing -o DIR");
    if (have_seconds && !perf)
        return pnb_cli_usage_error("synth", usage, "--seconds needs --performance FILE");
    if (strlen(dir) > PATH_CAP - 300 || (perf && strlen(perf) > PATH_CAP - 300))
        return pnb_cli_fail("synth", "path too long");

    /* Refuse before writing anything, so a refusal leaves no mix of old and
     * new files. */
    char json[PATH_CAP], path[PATH_CAP];
    if (perf && timeline_path(perf, json, sizeof json) != 0)
        return pnb_cli_fail("synth", "path too long");
    if (!force) {
        for (int i = 0; i <= pnb_synth_count(); i++) {
            if (i < pnb_synth_count())
                snprintf(path, sizeof path, "%s/%s.bvh", dir, pnb_synth_info_at(i)->name);
            else snprintf(path, sizeof path, "%s/index.json", dir);
            if (exists(path))
                return pnb_cli_fail("synth", "%s exists (use --force to overwrite)", path);
        }
        if (perf && exists(perf))
            return pnb_cli_fail("synth", "%s exists (use --force to overwrite)", perf);
        if (perf && exists(json))
            return pnb_cli_fail("synth", "%s exists (use --force to overwrite)", json);
    }
    pnb_err err = {0};
    if (make_dirs(dir, &err) != 0 || write_library(dir, seed, rate, &err) != 0 ||
        (perf && write_performance(perf, json, seed, rate, seconds, &err) != 0))
        return pnb_cli_fail("synth", "%s", err.msg);
    return PNB_EXIT_OK;
}
