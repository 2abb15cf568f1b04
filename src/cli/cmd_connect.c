/* pnbridge connect: the connector offline.  A, then the transition, then
 * B, in A's skeleton and rate; or every ordered pair of the clips in a
 * folder, the case the connector was designed for.
 *
 * The transition is made exactly as the live bridge makes it: A's frames
 * go through the splice state machine (src/splice.h) as the live stream,
 * B is cued at its first frame when A ends, the connector fills the gap
 * and B plays re-rooted onto A's last position and heading. */
#include <errno.h>
#include <getopt.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <time.h>
#include <unistd.h>

#include "src/cli/commands.h"
#include "model/dataset.h"
#include "model/infer.h"
#include "model/nn.h"
#include "src/bvh/bvh.h"
#include "src/bvh/jointmap.h"
#include "src/cli/cli.h"
#include "src/splice/library.h"
#include "src/splice/splice.h"

#define CMD "connect"

static const char usage[] =
    "Usage: pnbridge connect A.bvh B.bvh -o OUT.bvh [OPTIONS]\n"
    "       pnbridge connect --all DIR -o OUTDIR [OPTIONS]\n"
    "\n"
    "Writes A, then a transition made by the connector, then B (re-rooted onto\n"
    "A's last position and heading), in A's skeleton and rate: what the live\n"
    "bridge sends when a clip is cued at the end of A.  A must be a Perception\n"
    "Neuron take (180 or 354 channels); B any skeleton with a joint map.\n"
    "With --all, every ordered pair of the .bvh files in DIR (n x n) goes to\n"
    "OUTDIR/A__B.bvh, and a table gives the connector's time and the velocity\n"
    "jump at each join.\n"
    "\n"
    "Options:\n"
    "  -o, --output PATH  the output file (a folder with --all)\n"
    "  --gap-ms MS        the transition's length (default 500, 20 to 1000)\n"
    "  --model M.pnm      the connector (default model/default.pnm, also found\n"
    "                     next to the executable)\n"
    "  --map NAME         joint map of B's skeleton when it is not PN or Axis\n"
    "                     Studio (pn, axis-studio, bandai-namco or a .json path)\n"
    "  --force            replace existing output files\n"
    "  -h, --help         show this help\n";

typedef struct conn_args {
    const char *a, *b, *all, *out, *model, *map;
    double gap_ms;
    int force;
} conn_args;

/* What one connection measured. */
typedef struct conn_result {
    int frames_a, gap, frames_b;
    double connector_ms;
    double jump_in, jump_out, ref_jump;   /* cm/s, largest model joint */
} conn_result;

static int resolve(void *user, const char *name, char *path, size_t cap, pnb_err *err)
{
    (void)user;
    return pnb_jointmap_find(name, path, cap, err);
}

static int find_model(const char *given, char *out, size_t cap)
{
    if (given) {
        snprintf(out, cap, "%s", given);
        return 0;
    }
    return pnb_find_shipped("model/default.pnm", out, cap);
}

/* A (a PN motion) then segment seg of lib, through the splicer, into out
 * (A's skeleton, caller frees with pnb_motion_free). */
static int connect_one(nn_runtime *rt, const pnb_jointmap *pn, const pnb_motion *a,
                       const pnb_library *lib, int seg, double gap_ms, pnb_motion *out,
                       conn_result *res, pnb_err *err)
{
    memset(out, 0, sizeof *out);
    memset(res, 0, sizeof *res);
    int nch = a->skel.nchannels;
    if (pnb_skeleton_recognise(&a->skel) != PNB_SKEL_PN || (nch != 180 && nch != 354))
        return pnb_err_set(err, "A must be a Perception Neuron take (180 or 354 channels)");
    double rate = a->rate;
    int ctx = nn_runtime_context_frames(rt, rate), max_gap = nn_runtime_max_gap(rt, rate);
    if (ctx < 0 || max_gap < 1) return pnb_err_set(err, "A's rate %g fps is not usable", rate);
    if (a->nframes < ctx)
        return pnb_err_set(err, "A has %d frames; the connector needs %d", a->nframes, ctx);
    pnb_splice_opts o;
    pnb_splice_opts_default(&o);
    o.gap_ms = gap_ms;
    pnb_splicer *sp = pnb_splice_create(lib, pn, &o, err);
    if (!sp) return -1;
    const pnb_library_segment *g = &lib->segments[seg];
    double step = lib->clips[g->clip].motion.rate / rate;
    int gap = pnb_splice_gap_frames(sp, rate, max_gap);
    int nb = (int)floor((g->end - 1 - g->start) / step + 1e-9) + 1;
    int total = a->nframes + gap + nb;
    int rc = -1;
    if (pnb_skeleton_copy(&out->skel, &a->skel, err) != 0) goto done;
    out->values = malloc((size_t)total * (size_t)nch * sizeof *out->values);
    if (!out->values) {
        pnb_err_set(err, "out of memory for %d frames", total);
        goto done;
    }
    out->rate = rate;
    out->frame_time = a->frame_time;
    out->nframes = 0;
    for (int f = 0; f < a->nframes; f++) {
        const float *v = pnb_splice_frame(sp, 0, a->values + (size_t)f * nch, nch, rate, NULL,
                                          NULL);
        if (!v) {
            pnb_err_set(err, "A's frame %d cannot be spliced", f);
            goto done;
        }
        memcpy(out->values + (size_t)out->nframes++ * nch, v, (size_t)nch * sizeof *v);
    }
    pnb_splice_job *job = pnb_splice_cue(sp, 0, seg, 0, PNB_TRIGGER_CUE, ctx, max_gap, err);
    if (!job) goto done;
    struct timespec t0, t1;
    clock_gettime(CLOCK_MONOTONIC, &t0);
    job->ok = nn_runtime_connect(rt, job->x1, job->n1, job->x2, job->n2, job->rate, job->gap,
                                 job->z, err) == 0;
    clock_gettime(CLOCK_MONOTONIC, &t1);
    job->connector_ms = (double)(t1.tv_sec - t0.tv_sec) * 1e3 +
                        (double)(t1.tv_nsec - t0.tv_nsec) * 1e-6;
    if (!job->ok) {
        snprintf(job->error, sizeof job->error, "%.250s", err->msg);
        pnb_splice_job_done(sp, job, NULL);
        goto done;
    }
    if (pnb_splice_job_done(sp, job, err) != 0) goto done;
    while (out->nframes < total) {
        const float *v = pnb_splice_tick(sp, 0, NULL);
        if (!v) {
            pnb_err_set(err, "the splicer stopped early");
            goto done;
        }
        memcpy(out->values + (size_t)out->nframes++ * nch, v, (size_t)nch * sizeof *v);
    }
    int nev = 0;
    const pnb_splice_event *ev = pnb_splice_events(sp, &nev);
    res->frames_a = a->nframes;
    res->gap = gap;
    res->frames_b = nb;
    res->connector_ms = job->connector_ms;
    if (nev > 0) {
        res->jump_in = ev[nev - 1].jump_in;
        res->jump_out = ev[nev - 1].jump_out;
        res->ref_jump = ev[nev - 1].ref_jump;
    }
    rc = 0;
done:
    pnb_splice_free(sp);
    if (rc != 0) pnb_motion_free(out);
    return rc;
}

static int write_out(const char *path, const pnb_motion *m, int force, pnb_err *err)
{
    if (!force && access(path, F_OK) == 0)
        return pnb_err_set(err, "%s exists (use --force to replace it)", path);
    return pnb_bvh_write_file(path, m, err);
}

/* A file's stem as a segment name: lowercase, other characters to '-'. */
static void stem_name(const char *path, char *out, size_t cap)
{
    const char *b = strrchr(path, '/');
    b = b ? b + 1 : path;
    size_t n = 0;
    for (; *b && *b != '.' && n + 1 < cap && n < 63; b++) {
        char c = *b;
        if (c >= 'A' && c <= 'Z') c = (char)(c - 'A' + 'a');
        out[n++] = (char)(((c >= 'a' && c <= 'z') || (c >= '0' && c <= '9') || c == '_') ? c : '-');
    }
    out[n] = 0;
    if (n == 0) snprintf(out, cap, "clip");
}

static int parse(int argc, char **argv, conn_args *a)
{
    enum { O_GAP = 256, O_MODEL, O_MAP, O_ALL, O_FORCE };
    static const struct option opts[] = {
        {"output", required_argument, NULL, 'o'}, {"gap-ms", required_argument, NULL, O_GAP},
        {"model", required_argument, NULL, O_MODEL}, {"map", required_argument, NULL, O_MAP},
        {"all", required_argument, NULL, O_ALL}, {"force", no_argument, NULL, O_FORCE},
        {"help", no_argument, NULL, 'h'}, {NULL, 0, NULL, 0},
    };
    memset(a, 0, sizeof *a);
    a->gap_ms = 500;
    int c;
    while ((c = getopt_long(argc, argv, "ho:", opts, NULL)) != -1) {
        switch (c) {
        case 'o': a->out = optarg; break;
        case O_GAP:
            if (pnb_parse_double(optarg, 20, 1000, &a->gap_ms) != 0)
                return pnb_cli_usage_error(CMD, usage, "--gap-ms must be a number in 20..1000");
            break;
        case O_MODEL: a->model = optarg; break;
        case O_MAP: a->map = optarg; break;
        case O_ALL: a->all = optarg; break;
        case O_FORCE: a->force = 1; break;
        case 'h': fputs(usage, stdout); return 1;
        default: return pnb_cli_usage_error(CMD, usage, "unknown option '%s'", argv[optind - 1]);
        }
    }
    int rest = argc - optind;
    if (!a->out) return pnb_cli_usage_error(CMD, usage, "-o is required");
    if (a->all && rest != 0)
        return pnb_cli_usage_error(CMD, usage, "--all takes no other files");
    if (!a->all && rest != 2)
        return pnb_cli_usage_error(CMD, usage, "give two files, A.bvh and B.bvh");
    if (!a->all) {
        a->a = argv[optind];
        a->b = argv[optind + 1];
    }
    return 0;
}

static void print_row(const char *from, const char *to, const conn_result *r)
{
    printf("| %s | %s | %d + %d + %d | %.2f | %.1f | %.1f | %.1f |\n", from, to, r->frames_a,
           r->gap, r->frames_b, r->connector_ms, r->jump_in, r->jump_out, r->ref_jump);
}

static const char table_head[] =
    "| from | to | frames (A + gap + B) | connector ms | jump in cm/s | jump out cm/s | "
    "A's own largest jump cm/s |\n|---|---|---|---|---|---|---|\n";

static int cmp_double(const void *x, const void *y)
{
    double a = *(const double *)x, b = *(const double *)y;
    return (a > b) - (a < b);
}

int pnb_cmd_connect(int argc, char **argv)
{
    conn_args a;
    int pr = parse(argc, argv, &a);
    if (pr != 0) return pr == 1 ? PNB_EXIT_OK : pr;
    pnb_err err = {0};
    char model[4096], mp[4096];
    if (find_model(a.model, model, sizeof model) != 0)
        return pnb_cli_fail(CMD, "no model: model/default.pnm is not here nor next to the "
                                 "executable; give --model");
    nn_runtime *rt = NULL;
    if (nn_runtime_load(&rt, model, &err) != 0) return pnb_cli_fail(CMD, "%s", err.msg);
    if (nn_runtime_gate_note(rt))
        fprintf(stderr, "pnbridge connect: note: %s\n", nn_runtime_gate_note(rt));
    nn_set_threads(1);
    pnb_jointmap pn;
    pnb_library lib;
    memset(&lib, 0, sizeof lib);
    char **files = NULL;
    int nfiles = 0, rc = PNB_EXIT_FAIL;
    if (pnb_jointmap_find("pn", mp, sizeof mp, &err) != 0 || pnb_jointmap_load(mp, &pn, &err)) {
        pnb_cli_fail(CMD, "%s", err.msg);
        goto done;
    }
    if (!a.all) {
        pnb_motion ma, out;
        conn_result r;
        if (pnb_bvh_read(a.a, &ma, NULL, &err) != 0) {
            pnb_cli_fail(CMD, "%s", err.msg);
            goto done;
        }
        int seg = pnb_library_add(&lib, a.b, "b", a.map, resolve, NULL, &err);
        int ok = seg >= 0 && connect_one(rt, &pn, &ma, &lib, seg, a.gap_ms, &out, &r, &err) == 0;
        pnb_motion_free(&ma);
        if (!ok || write_out(a.out, &out, a.force, &err) != 0) {
            if (ok) pnb_motion_free(&out);
            pnb_cli_fail(CMD, "%s", err.msg);
            goto done;
        }
        printf("%s: %d frames of A, %d of transition, %d of B at %g fps; connector %.2f ms; "
               "velocity jump %.1f cm/s in, %.1f out (A's own largest %.1f)\n", a.out,
               r.frames_a, r.gap, r.frames_b, out.rate, r.connector_ms, r.jump_in, r.jump_out,
               r.ref_jump);
        pnb_motion_free(&out);
        rc = PNB_EXIT_OK;
        goto done;
    }
    const char *dirs[1] = {a.all};
    if (nn_data_list(dirs, 1, &files, &nfiles, &err) != 0) {
        pnb_cli_fail(CMD, "%s", err.msg);
        goto done;
    }
    if (mkdir(a.out, 0755) != 0 && errno != EEXIST) {
        pnb_cli_fail(CMD, "%s: %s", a.out, strerror(errno));
        goto done;
    }
    for (int i = 0; i < nfiles; i++) {
        char name[64];
        stem_name(files[i], name, sizeof name);
        if (pnb_library_find(&lib, name) >= 0) {
            /* Two stems alike after folding: number the second. */
            char num[16];
            snprintf(num, sizeof num, "-%d", i % 100000);
            name[sizeof name - 1 - strlen(num) < strlen(name) ? sizeof name - 1 - strlen(num)
                                                              : strlen(name)] = 0;
            strcat(name, num);
        }
        if (pnb_library_add(&lib, files[i], name, a.map, resolve, NULL, &err) < 0) {
            pnb_cli_fail(CMD, "%s", err.msg);
            goto done;
        }
    }
    fputs(table_head, stdout);
    double *ms = calloc((size_t)nfiles * (size_t)nfiles + 1, sizeof *ms);
    int nms = 0, failed = 0;
    for (int i = 0; i < lib.nsegments; i++)
        for (int j = 0; j < lib.nsegments; j++) {
            const pnb_motion *ma = &lib.clips[lib.segments[i].clip].motion;
            pnb_motion out;
            conn_result r;
            char path[4096];
            snprintf(path, sizeof path, "%.2000s/%s__%s.bvh", a.out, lib.segments[i].name,
                     lib.segments[j].name);
            if (connect_one(rt, &pn, ma, &lib, j, a.gap_ms, &out, &r, &err) != 0 ||
                write_out(path, &out, a.force, &err) != 0) {
                fprintf(stderr, "pnbridge connect: %s -> %s: %s\n", lib.segments[i].name,
                        lib.segments[j].name, err.msg);
                failed++;
                if (out.values) pnb_motion_free(&out);
                continue;
            }
            pnb_motion_free(&out);
            print_row(lib.segments[i].name, lib.segments[j].name, &r);
            if (ms) ms[nms++] = r.connector_ms;
            fflush(stdout);
        }
    if (ms && nms) {
        qsort(ms, (size_t)nms, sizeof *ms, cmp_double);
        printf("\n%d connections written to %s (%d failed); connector time median %.2f ms, "
               "largest %.2f ms\n", nms, a.out, failed, ms[nms / 2], ms[nms - 1]);
    }
    free(ms);
    rc = failed ? PNB_EXIT_FAIL : PNB_EXIT_OK;
done:
    nn_data_list_free(files, nfiles);
    pnb_library_free(&lib);
    nn_runtime_free(rt);
    return rc;
}
