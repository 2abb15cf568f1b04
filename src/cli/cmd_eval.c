/* pnbridge eval: the connector against the standard transition baselines
 * on BVH clips (protocol in model/eval.h): a Markdown table on stdout, and
 * optionally every figure as JSON and SVG plots. */
#include <errno.h>
#include <getopt.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

#include <cjson/cJSON.h>

#include "src/cli/commands.h"
#include "model/checkpoint.h"
#include "model/dataset.h"
#include "model/eval.h"
#include "model/infer.h"
#include "model/nn.h"
#include "src/bvh/jointmap.h"
#include "src/cli/cli.h"

#define CMD "eval"
#define STR(x) #x
#define XSTR(x) STR(x) /* a macro's value as a string literal */

static const char usage[] =
    "Usage: pnbridge eval --model M.pnm --data DIR|FILE [FILE...] [OPTIONS]\n"
    "       pnbridge eval --model M.pnm --data DIR:MAP[:SPLIT] [--data ...] [OPTIONS]\n"
    "\n"
    "Fills gaps of context+gap+context windows cut back to back from BVH clips\n"
    "(at 30 fps, re-centred on the last context frame) with zero-velocity, linear\n"
    "and cubic Hermite interpolation, inertialization, dead blending and the\n"
    "connector (root pinned to the frame after the gap), and prints a Markdown\n"
    "table of MPJPE, L2P, foot skating, jerk, join discontinuity and bone-length\n"
    "spread per method and gap, one table per source.  Windows over a recording\n"
    "glitch (a joint faster than 15 m/s between recorded frames) are skipped.\n"
    "\n"
    "Options:\n"
    "  --model M.pnm       the model (with its .json sidecar); 'none': baselines only\n"
    "  --data PATH         a directory of .bvh files or a .bvh file; repeatable,\n"
    "                      and further arguments are more data files: together\n"
    "                      one source, read with --map\n"
    "  --data PATH:MAP[:SPLIT]  a source of its own with its own joint map and,\n"
    "                      optionally, split (val or all; default --split);\n"
    "                      repeatable (up to " XSTR(NN_SOURCE_MAX) "); one table per source\n"
    "  --map NAME          joint map: pn, axis-studio, bandai-namco, cc-base or a\n"
    "                      .json path (default pn)\n"
    "  --split S           val (every 5th file by name, the default) or all; the\n"
    "                      split is made within each source, and a source of\n"
    "                      fewer than 5 files is cut by time as train cuts it\n"
    "  --gaps LIST         gap lengths in frames, comma-separated (default 5,15,30)\n"
    "  --context N         context frames on each side (default 10)\n"
    "  --stride N          frames from one window's start to the next's (default\n"
    "                      context+gap: back to back); a smaller one gives more,\n"
    "                      overlapping windows of little data\n"
    "  --inertialization K spring (a critically damped spring, the default) or\n"
    "                      quintic (Bollo's quintic decay of the offset)\n"
    "  --halflife-ms X     the spring's half-life (default 100)\n"
    "  --blend-ms X        the quintic's blend time (default 0: the whole gap)\n"
    "  --smooth X          the weight of the connector's smoothing against jerk\n"
    "                      (model/infer.h), 0 (none) to 1e6, at every gap (default:\n"
    "                      the runtime's, " XSTR(NN_RUNTIME_JERK_WEIGHT_SHORT) " up to "
    XSTR(NN_RUNTIME_JERK_KNEE) " frames, rising\n"
    "                      to " XSTR(NN_RUNTIME_JERK_WEIGHT_LONG) " at " XSTR(NN_RUNTIME_JERK_FULL)
    " frames)\n"
    "  --mirror on|off     the connector's mirror averaging: the mean of its fills\n"
    "                      of the window and of the window's mirror image\n"
    "                      (default on, as the runtime runs it)\n"
    "  --reverse on|off    the connector's reverse averaging: also the mean with its\n"
    "                      fills of the window played backwards (default: on for\n"
    "                      a model trained with --reverse, as the runtime runs it)\n"
    "  --bones on|off      the connector's bone fit: its gap poses given the\n"
    "                      context's bone lengths (default on, as the runtime runs it)\n"
    "  --gate on|off       the connector's gate (model/gate.h): the share of the\n"
    "                      network's fill over the Hermite fill kept per window\n"
    "                      (default on, as the runtime runs it)\n"
    "  --gate-dump OUT.csv one row per connector window: the gate's signals and\n"
    "                      the errors of the fill blended with the Hermite fill\n"
    "                      at shares 0, 0.1, ..., 1 (for fitting the gate; run\n"
    "                      with --gate off)\n"
    "  --gate-calibrate OUT.json  instead of the table: measure the gate's bounds\n"
    "                      of the model on the training split of every source\n"
    "                      (not the validation split, whatever --split says), gate\n"
    "                      off, context 10, gaps 5, 10, 15, 20 and 30 (those the\n"
    "                      model fills), with the training skeleton measured on\n"
    "                      the same clips (for --retarget), and write the\n"
    "                      model's sidecar with both\n"
    "                      to OUT.json (the model's own sidecar updates it in\n"
    "                      place; the .pnm is not touched)\n"
    "  --contact on|off    the connector's foot contact step (model/contact.h):\n"
    "                      feet planted at both joins on one spot stay planted\n"
    "                      (default on, as the runtime runs it)\n"
    "  --retarget on|off   the connector's retarget (model/retarget.h): the network\n"
    "                      sees the contexts in its training skeleton's proportions\n"
    "                      (default off; a model without them stays off)\n"
    "  --contact-height CM foot contact: height above the clip's floor (default 5)\n"
    "  --contact-speed CMS foot contact: speed in cm/s (default 30)\n"
    "  --json OUT.json     write every figure and the protocol parameters\n"
    "  --plots DIR         write mpjpe.svg and trajectories_gapN_K.svg\n"
    "  -h, --help          show this help\n";

typedef struct eval_args {
    const char *model, *map, *json, *plots;
    const char **data; /* plain paths: one source with --map */
    int n_data;
    nn_source src[NN_SOURCE_MAX]; /* PATH:MAP[:SPLIT] sources */
    const char *src_paths[NN_SOURCE_MAX]; /* src[k].path, as a list of one */
    int n_src;
    double smooth; /* -1: the runtime's default */
    int mirror;                      /* -1: the runtime's default */
    int reverse;                     /* -1: the runtime's default */
    int bones;                       /* -1: the runtime's default */
    int gate;                        /* -1: the runtime's default */
    int contact;                     /* -1: the runtime's default */
    int retarget;                    /* -1: the runtime's default */
    const char *gate_dump;           /* --gate-dump CSV path */
    const char *gate_cal;            /* --gate-calibrate sidecar path */
    nn_eval_opts o;
} eval_args;


/* Whether the paths a and b name one existing file (so "m.json" and
 * "./m.json" match). */
static int same_file(const char *a, const char *b)
{
    struct stat sa, sb;
    return stat(a, &sa) == 0 && stat(b, &sb) == 0 && sa.st_dev == sb.st_dev
        && sa.st_ino == sb.st_ino;
}

/* out when it names the model file or its sidecar, which an output file
 * would destroy (the sidecar holds the statistics and the gate's bounds),
 * or NULL. */
static const char *model_file_clash(const char *model, const char *out)
{
    char sidecar[4096];
    if (!out || strcmp(model, "none") == 0) return NULL;
    if (same_file(model, out)) return out;
    if (nn_sidecar_path(model, sidecar, sizeof sidecar) == 0
        && (strcmp(sidecar, out) == 0 || same_file(sidecar, out)))
        return out;
    return NULL;
}

static int parse_gaps(const char *s, nn_eval_opts *o)
{
    char buf[256];
    if (strlen(s) >= sizeof buf) return -1;
    snprintf(buf, sizeof buf, "%s", s);
    o->n_gaps = 0;
    for (char *save = NULL, *t = strtok_r(buf, ",", &save); t; t = strtok_r(NULL, ",", &save)) {
        long v;
        if (o->n_gaps == NN_EVAL_MAX_GAPS || pnb_parse_int(t, 1, 1000, &v) != 0) return -1;
        o->gaps[o->n_gaps++] = (int)v;
    }
    return o->n_gaps > 0 ? 0 : -1;
}

/* 1 for "on", 0 for "off", -1 for anything else. */
static int on_off(const char *s)
{
    return strcmp(s, "on") == 0 ? 1 : strcmp(s, "off") == 0 ? 0 : -1;
}

static int parse_args(int argc, char **argv, eval_args *a)
{
    enum { O_MODEL = 256, O_DATA, O_MAP, O_SPLIT, O_GAPS, O_CTX, O_JSON, O_PLOTS, O_HL,
           O_CH, O_CS, O_SMOOTH, O_INERT, O_BLEND, O_MIRROR, O_REVERSE, O_BONES, O_GATE, O_GATE_DUMP, O_GATE_CAL,
           O_CONTACT, O_RETARGET, O_STRIDE };
    static const struct option opts[] = {
        {"model", required_argument, NULL, O_MODEL}, {"data", required_argument, NULL, O_DATA},
        {"map", required_argument, NULL, O_MAP}, {"split", required_argument, NULL, O_SPLIT},
        {"gaps", required_argument, NULL, O_GAPS}, {"context", required_argument, NULL, O_CTX},
        {"stride", required_argument, NULL, O_STRIDE},
        {"json", required_argument, NULL, O_JSON}, {"plots", required_argument, NULL, O_PLOTS},
        {"halflife-ms", required_argument, NULL, O_HL},
        {"contact-height", required_argument, NULL, O_CH},
        {"contact-speed", required_argument, NULL, O_CS},
        {"smooth", required_argument, NULL, O_SMOOTH},
        {"inertialization", required_argument, NULL, O_INERT},
        {"blend-ms", required_argument, NULL, O_BLEND},
        {"mirror", required_argument, NULL, O_MIRROR},
        {"reverse", required_argument, NULL, O_REVERSE},
        {"bones", required_argument, NULL, O_BONES},
        {"gate", required_argument, NULL, O_GATE},
        {"gate-dump", required_argument, NULL, O_GATE_DUMP},
        {"gate-calibrate", required_argument, NULL, O_GATE_CAL},
        {"contact", required_argument, NULL, O_CONTACT},
        {"retarget", required_argument, NULL, O_RETARGET},
        {"help", no_argument, NULL, 'h'}, {NULL, 0, NULL, 0},
    };
    int c;
    long v;
    double x;
    while ((c = getopt_long(argc, argv, "h", opts, NULL)) != -1) {
        const char *bad = NULL;
        switch (c) {
        case O_MODEL: a->model = optarg; break;
        case O_DATA: {
            pnb_err e = {0};
            if (nn_source_add(optarg, 1, a->src, &a->n_src, a->data, &a->n_data, &e) < 0)
                return pnb_cli_usage_error(CMD, usage, "%s", e.msg);
            break;
        }
        case O_MAP: a->map = optarg; break;
        case O_JSON: a->json = optarg; break;
        case O_PLOTS: a->plots = optarg; break;
        case O_SPLIT:
            if (strcmp(optarg, "val") == 0) a->o.all = 0;
            else if (strcmp(optarg, "all") == 0) a->o.all = 1;
            else bad = "--split must be val or all";
            break;
        case O_GAPS:
            if (parse_gaps(optarg, &a->o) < 0) bad = "--gaps must be up to 8 integers in 1..1000";
            break;
        case O_CTX:
            if (pnb_parse_int(optarg, 2, 1000, &v) == 0) a->o.context = (int)v;
            else bad = "--context must be an integer in 2..1000";
            break;
        case O_STRIDE:
            if (pnb_parse_int(optarg, 1, 1000, &v) == 0) a->o.stride = (int)v;
            else bad = "--stride must be an integer in 1..1000";
            break;
        case O_HL:
            if (pnb_parse_double(optarg, 1.0, 10000.0, &x) == 0) a->o.halflife_ms = x;
            else bad = "--halflife-ms must be a number in 1..10000";
            break;
        case O_INERT:
            if (strcmp(optarg, "spring") == 0) a->o.inertial = NN_EVAL_SPRING;
            else if (strcmp(optarg, "quintic") == 0) a->o.inertial = NN_EVAL_QUINTIC;
            else bad = "--inertialization must be spring or quintic";
            break;
        case O_BLEND:
            if (pnb_parse_double(optarg, 0.0, 10000.0, &x) == 0) a->o.blend_ms = x;
            else bad = "--blend-ms must be a number in 0..10000";
            break;
        case O_CH:
            if (pnb_parse_double(optarg, 0.0, 100.0, &x) == 0) a->o.p.contact_height_cm = x;
            else bad = "--contact-height must be a number in 0..100";
            break;
        case O_CS:
            if (pnb_parse_double(optarg, 0.0, 1000.0, &x) == 0) a->o.p.contact_speed_cms = x;
            else bad = "--contact-speed must be a number in 0..1000";
            break;
        case O_SMOOTH:
            if (pnb_parse_double(optarg, 0.0, NN_RUNTIME_MAX_JERK_WEIGHT, &x) == 0)
                a->smooth = x;
            else
                bad = "--smooth must be a number in 0..1e6";
            break;
        case O_MIRROR:
            if ((a->mirror = on_off(optarg)) < 0) bad = "--mirror must be on or off";
            break;
        case O_REVERSE:
            if ((a->reverse = on_off(optarg)) < 0) bad = "--reverse must be on or off";
            break;
        case O_BONES:
            if ((a->bones = on_off(optarg)) < 0) bad = "--bones must be on or off";
            break;
        case O_GATE:
            if ((a->gate = on_off(optarg)) < 0) bad = "--gate must be on or off";
            break;
        case O_GATE_DUMP: a->gate_dump = optarg; break;
        case O_GATE_CAL:
            if (!*optarg) bad = "--gate-calibrate needs a file name";
            a->gate_cal = optarg;
            break;
        case O_CONTACT:
            if ((a->contact = on_off(optarg)) < 0) bad = "--contact must be on or off";
            break;
        case O_RETARGET:
            if ((a->retarget = on_off(optarg)) < 0) bad = "--retarget must be on or off";
            break;
        case 'h': fputs(usage, stdout); return 1;
        default: return pnb_cli_usage_error(CMD, usage, "unknown option '%s'", argv[optind - 1]);
        }
        if (bad) return pnb_cli_usage_error(CMD, usage, "%s", bad);
    }
    for (int i = optind; i < argc; i++) a->data[a->n_data++] = argv[i];
    if (!a->model) return pnb_cli_usage_error(CMD, usage, "--model is required");
    if (a->n_data == 0 && a->n_src == 0)
        return pnb_cli_usage_error(CMD, usage, "--data is required");
    if (a->gate_cal && strcmp(a->model, "none") == 0)
        return pnb_cli_usage_error(CMD, usage, "--gate-calibrate needs a model");
    if (a->gate_cal && (a->gate_dump || a->json || a->plots))
        return pnb_cli_usage_error(CMD, usage, "--gate-calibrate writes no table: drop "
                                   "--gate-dump, --json and --plots");
    const char *clash = model_file_clash(a->model, a->json);
    if (!clash) clash = model_file_clash(a->model, a->gate_dump);
    if (clash)
        return pnb_cli_usage_error(CMD, usage, "%s would overwrite the model's %s",
                                   clash == a->json ? "--json" : "--gate-dump",
                                   same_file(a->model, clash) ? "file" : "sidecar");
    return 0;
}

/* ---- output --------------------------------------------------------------------- */

static void print_table(const nn_eval_result *r)
{
    printf("| method | gap | windows | MPJPE cm | L2P | foot skate cm | jerk m/s^3 | "
           "join cm/frame | bone spread cm | root cm | pose cm |\n"
           "|---|---|---|---|---|---|---|---|---|---|---|\n");
    for (int g = 0; g < r->o.n_gaps; g++)
        for (int m = 0; m < NN_EVAL_NMETHODS; m++) {
            if (m == NN_EVAL_CONNECTOR && !r->has_connector) continue;
            const nn_eval_metrics *e = &r->m[g][m];
            printf("| %s | %d | %d | %.2f | %.3f | %.2f | %.1f | %.3f | %.3f | %.2f | %.2f |\n",
                   nn_eval_method_name(m), r->o.gaps[g], r->windows[g], e->mpjpe_cm, e->l2p,
                   e->skate_cm, e->jerk, e->join_cm, e->bone_cm, e->root_cm, e->pose_cm);
        }
}

/* The protocol, time and rows of one source's run into root (an object).
 * -1 when out of memory. */
static int source_json(cJSON *root, const nn_eval_result *r, const char *model,
                       const char *const *data, int n_data, const char *map)
{
    cJSON *pr = cJSON_CreateObject(), *rows = cJSON_CreateArray();
    if (!pr || !rows) {
        cJSON_Delete(pr);
        cJSON_Delete(rows);
        return -1;
    }
    const nn_eval_opts *o = &r->o;
    cJSON_AddItemToObject(root, "protocol", pr);
    cJSON_AddStringToObject(pr, "model", model);
    cJSON_AddItemToObject(pr, "data", cJSON_CreateStringArray(data, n_data));
    cJSON_AddStringToObject(pr, "map", map);
    cJSON_AddStringToObject(pr, "split", o->all ? "all" : "val");
    cJSON_AddNumberToObject(pr, "rate_fps", o->p.rate);
    cJSON_AddNumberToObject(pr, "context", o->context);
    cJSON_AddStringToObject(pr, "windows", "context+gap+context frames, re-centred on the last "
                            "context frame (hip x,z = 0, facing +Z)");
    if (o->stride > 0) cJSON_AddNumberToObject(pr, "stride", o->stride);
    else cJSON_AddStringToObject(pr, "stride", "context+gap");
    cJSON_AddStringToObject(pr, "inertialization",
                            o->inertial == NN_EVAL_QUINTIC ? "quintic" : "spring");
    if (o->inertial == NN_EVAL_QUINTIC) {
        if (o->blend_ms > 0.0) cJSON_AddNumberToObject(pr, "blend_ms", o->blend_ms);
        else cJSON_AddStringToObject(pr, "blend_ms", "the whole gap");
    } else {
        cJSON_AddNumberToObject(pr, "halflife_ms", o->halflife_ms);
    }
    cJSON_AddNumberToObject(pr, "contact_height_cm", o->p.contact_height_cm);
    cJSON_AddNumberToObject(pr, "contact_speed_cm_s", o->p.contact_speed_cms);
    cJSON_AddStringToObject(pr, "connector_root", "pinned to the first frame after the gap");
    if (r->has_connector) {
        cJSON *sw = cJSON_AddObjectToObject(pr, "smooth_jerk_weight");
        for (int g = 0; sw && g < o->n_gaps; g++) {
            char key[16];
            snprintf(key, sizeof key, "%d", o->gaps[g]);
            cJSON_AddNumberToObject(sw, key, r->smooth_weight[g]);
        }
        cJSON_AddBoolToObject(pr, "mirror_averaging", r->mirror);
        cJSON_AddBoolToObject(pr, "reverse_averaging", r->reverse);
        cJSON_AddBoolToObject(pr, "bone_fit", r->bone_fit);
        cJSON_AddBoolToObject(pr, "gate", r->gate);
        cJSON_AddBoolToObject(pr, "foot_contact", r->contact);
        cJSON_AddBoolToObject(pr, "retarget", r->retarget);
        cJSON_AddNumberToObject(pr, "members", r->members);
    }
    cJSON_AddNumberToObject(pr, "clips", r->n_clips);
    cJSON_AddNumberToObject(pr, "eval_clips", r->n_eval_clips);
    cJSON_AddNumberToObject(pr, "l2p_stats_clips", r->n_train_clips);
    cJSON_AddNumberToObject(pr, "l2p_stats_frames", (double)r->stats_frames);
    cJSON *sk = cJSON_AddObjectToObject(pr, "glitch_windows_skipped");
    for (int g = 0; sk && g < o->n_gaps; g++) {
        char key[16];
        snprintf(key, sizeof key, "%d", o->gaps[g]);
        cJSON_AddNumberToObject(sk, key, r->skipped[g]);
    }
    cJSON_AddItemToObject(pr, "l2p_mean", cJSON_CreateFloatArray(r->l2p_mean, NN_EVAL_D));
    cJSON_AddItemToObject(pr, "l2p_std", cJSON_CreateFloatArray(r->l2p_std, NN_EVAL_D));
    cJSON_AddNumberToObject(root, "seconds", r->seconds);
    cJSON_AddItemToObject(root, "results", rows);
    for (int g = 0; g < o->n_gaps; g++)
        for (int m = 0; m < NN_EVAL_NMETHODS; m++) {
            if (m == NN_EVAL_CONNECTOR && !r->has_connector) continue;
            const nn_eval_metrics *e = &r->m[g][m];
            cJSON *row = cJSON_CreateObject();
            cJSON_AddStringToObject(row, "method", nn_eval_method_name(m));
            cJSON_AddNumberToObject(row, "gap", o->gaps[g]);
            cJSON_AddNumberToObject(row, "windows", r->windows[g]);
            cJSON_AddNumberToObject(row, "mpjpe_cm", e->mpjpe_cm);
            cJSON_AddNumberToObject(row, "l2p", e->l2p);
            cJSON_AddNumberToObject(row, "foot_skate_cm", e->skate_cm);
            cJSON_AddNumberToObject(row, "jerk_m_s3", e->jerk);
            cJSON_AddNumberToObject(row, "join_cm_per_frame", e->join_cm);
            cJSON_AddNumberToObject(row, "bone_spread_cm", e->bone_cm);
            cJSON_AddNumberToObject(row, "root_cm", e->root_cm);
            cJSON_AddNumberToObject(row, "pose_cm", e->pose_cm);
            cJSON_AddItemToArray(rows, row);
        }
    return 0;
}

/* One eval source: where its clips are, its map, and its run. */
typedef struct eval_source {
    const char *const *paths;
    int n_paths;
    const char *map;
    int all;
    nn_eval_result res;
} eval_source;

/* The JSON of n sources: one source as the protocol and rows at the top,
 * several as a "sources" array of those objects. */
static int write_json(const char *path, const eval_source *src, int n, const char *model,
                      pnb_err *err)
{
    cJSON *root = cJSON_CreateObject(), *arr = n > 1 ? cJSON_CreateArray() : NULL;
    int bad = !root || (n > 1 && !arr);
    if (!bad && n > 1) {
        cJSON_AddStringToObject(root, "model", model);
        cJSON_AddItemToObject(root, "sources", arr);
    }
    for (int k = 0; k < n && !bad; k++) {
        cJSON *o = n > 1 ? cJSON_CreateObject() : root;
        if (!o) {
            bad = 1;
            break;
        }
        if (n > 1) cJSON_AddItemToArray(arr, o);
        bad = source_json(o, &src[k].res, model, src[k].paths, src[k].n_paths, src[k].map) < 0;
    }
    char *txt = bad ? NULL : cJSON_Print(root);
    cJSON_Delete(root);
    if (!txt) return pnb_err_set(err, "out of memory");
    FILE *f = fopen(path, "w");
    int rc = 0;
    if (!f || fputs(txt, f) < 0 || fputc('\n', f) < 0) rc = pnb_err_set(err, "%s: %s", path,
                                                                        strerror(errno));
    if (f && fclose(f) != 0 && rc == 0) rc = pnb_err_set(err, "%s: %s", path, strerror(errno));
    free(txt);
    return rc;
}

static const char *const colours[NN_EVAL_NMETHODS] = {
    "#999999", "#1f77b4", "#17becf", "#ff7f0e", "#bcbd22", "#d62728", "#000000",
};

/* Bars of MPJPE, grouped by gap, one colour per method. */
static int write_bars(const char *path, const nn_eval_result *r, pnb_err *err)
{
    FILE *f = fopen(path, "w");
    if (!f) return pnb_err_set(err, "%s: %s", path, strerror(errno));
    double W = 720, H = 360, x0 = 60, y0 = 30, pw = 480, ph = 280, top = 0;
    for (int g = 0; g < r->o.n_gaps; g++)
        for (int m = 0; m < NN_EVAL_TRUTH; m++) top = fmax(top, r->m[g][m].mpjpe_cm);
    top = top > 0 ? top * 1.1 : 1;
    fprintf(f, "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"%.0f\" height=\"%.0f\" "
            "font-family=\"sans-serif\" font-size=\"11\">\n<rect width=\"100%%\" "
            "height=\"100%%\" fill=\"white\"/>\n<text x=\"%.0f\" y=\"18\">MPJPE (cm) per "
            "method and gap</text>\n", W, H, x0);
    for (int t = 0; t <= 4; t++) {
        double v = top * t / 4, y = y0 + ph - ph * t / 4;
        fprintf(f, "<line x1=\"%.0f\" y1=\"%.1f\" x2=\"%.0f\" y2=\"%.1f\" stroke=\"#ddd\"/>"
                "<text x=\"%.0f\" y=\"%.1f\" text-anchor=\"end\">%.1f</text>\n", x0, y,
                x0 + pw, y, x0 - 4, y + 4, v);
    }
    double gw = pw / r->o.n_gaps, bw = gw * 0.8 / NN_EVAL_TRUTH;
    for (int g = 0; g < r->o.n_gaps; g++) {
        for (int m = 0; m < NN_EVAL_TRUTH; m++) {
            if (m == NN_EVAL_CONNECTOR && !r->has_connector) continue;
            double v = r->m[g][m].mpjpe_cm, h = ph * v / top;
            double x = x0 + g * gw + gw * 0.1 + m * bw;
            fprintf(f, "<rect x=\"%.1f\" y=\"%.1f\" width=\"%.1f\" height=\"%.1f\" "
                    "fill=\"%s\"><title>%s gap %d: %.2f cm</title></rect>\n", x,
                    y0 + ph - h, bw * 0.9, h, colours[m], nn_eval_method_name(m),
                    r->o.gaps[g], v);
        }
        fprintf(f, "<text x=\"%.1f\" y=\"%.0f\" text-anchor=\"middle\">gap %d</text>\n",
                x0 + g * gw + gw / 2, y0 + ph + 16, r->o.gaps[g]);
    }
    for (int m = 0; m < NN_EVAL_TRUTH; m++)
        fprintf(f, "<rect x=\"%.0f\" y=\"%d\" width=\"12\" height=\"12\" fill=\"%s\"/>"
                "<text x=\"%.0f\" y=\"%d\">%s</text>\n", x0 + pw + 20, 40 + 20 * m,
                colours[m], x0 + pw + 38, 50 + 20 * m, nn_eval_method_name(m));
    fputs("</svg>\n", f);
    return fclose(f) == 0 ? 0 : pnb_err_set(err, "%s: %s", path, strerror(errno));
}

/* The joints and methods of the trajectory plots (the issue's: head and
 * both hands; truth, linear, inertialization, the connector). */
static const int traj_joints[3] = {PNB_MJ_HEAD, PNB_MJ_RIGHT_HAND, PNB_MJ_LEFT_HAND};
static const int traj_methods[4] = {NN_EVAL_TRUTH, NN_EVAL_LINEAR, NN_EVAL_INERTIAL,
                                    NN_EVAL_CONNECTOR};

/* One panel of a trajectory plot: a joint's height over the frames, or its
 * path seen from above with +Z (the window's facing) up, and so -X to the
 * right. */
typedef struct traj_panel {
    double px, py, pw, ph; /* the panel's box, px */
    int top;               /* 1: top view */
    double lo[2], hi[2];   /* data range of the two axes, cm */
    double scale;          /* top view: px per cm, the same on both axes */
    int Tw;                /* frames of the window */
} traj_panel;

/* Screen coordinates (px) of joint j at frame t of window w in panel P. */
static void traj_xy(const traj_panel *P, const float *w, int j, int t, double *x, double *y)
{
    const float *q = w + (size_t)t * NN_EVAL_D + 3 * (size_t)j;
    if (!P->top) {
        *x = P->px + P->pw * t / (P->Tw - 1);
        *y = P->py + P->ph - P->ph * ((double)q[1] - P->lo[0]) / (P->hi[0] - P->lo[0]);
        return;
    }
    double cx = 0.5 * (P->lo[0] + P->hi[0]), cz = 0.5 * (P->lo[1] + P->hi[1]);
    *x = P->px + 0.5 * P->pw - P->scale * ((double)q[0] - cx);
    *y = P->py + 0.5 * P->ph - P->scale * ((double)q[2] - cz);
}

static void traj_panel_draw(FILE *f, traj_panel *P, const nn_eval_sample *sm, int j, int ctx,
                            int gap)
{
    /* Ranges over every method drawn, so no curve leaves the box. */
    P->lo[0] = P->lo[1] = INFINITY;
    P->hi[0] = P->hi[1] = -INFINITY;
    for (int k = 0; k < 4; k++) {
        const float *w = sm->win[traj_methods[k]];
        for (int t = 0; w && t < P->Tw; t++) {
            const float *q = w + (size_t)t * NN_EVAL_D + 3 * (size_t)j;
            double a = P->top ? (double)q[0] : (double)q[1], b = (double)q[2];
            P->lo[0] = fmin(P->lo[0], a), P->hi[0] = fmax(P->hi[0], a);
            P->lo[1] = fmin(P->lo[1], b), P->hi[1] = fmax(P->hi[1], b);
        }
    }
    for (int d = 0; d < 2; d++)
        if (!(P->hi[d] > P->lo[d] + 1.0)) { /* at least 1 cm across */
            double c = isfinite(P->lo[d]) ? 0.5 * (P->lo[d] + P->hi[d]) : 0.0;
            P->lo[d] = c - 0.5, P->hi[d] = c + 0.5;
        }
    P->scale = fmin(0.9 * P->pw / (P->hi[0] - P->lo[0]), 0.9 * P->ph / (P->hi[1] - P->lo[1]));
    fprintf(f, "<rect x=\"%.1f\" y=\"%.0f\" width=\"%.1f\" height=\"%.0f\" fill=\"none\" "
            "stroke=\"#888\"/>\n", P->px, P->py, P->pw, P->ph);
    if (!P->top) {
        /* The gap (and its two joins) shaded; the height scale. */
        fprintf(f, "<rect x=\"%.1f\" y=\"%.0f\" width=\"%.1f\" height=\"%.0f\" fill=\"#eee\"/>\n"
                "<text x=\"%.1f\" y=\"%.0f\">%s: height (cm) over frames</text>\n"
                "<text x=\"%.1f\" y=\"%.0f\" text-anchor=\"end\">%.0f</text>"
                "<text x=\"%.1f\" y=\"%.0f\" text-anchor=\"end\">%.0f</text>\n",
                P->px + P->pw * (ctx - 1) / (P->Tw - 1), P->py, P->pw * (gap + 1) / (P->Tw - 1),
                P->ph, P->px, P->py - 4, pnb_model_joint_name(j), P->px - 3, P->py + 8,
                P->hi[0], P->px - 3, P->py + P->ph, P->lo[0]);
    } else {
        /* A 10 cm scale bar stands in for axes, which would need the
         * same units on both sides anyway. */
        double bar = 10.0 * P->scale;
        fprintf(f, "<text x=\"%.1f\" y=\"%.0f\">%s: top view (+Z up, -X right)</text>\n"
                "<line x1=\"%.1f\" y1=\"%.1f\" x2=\"%.1f\" y2=\"%.1f\" stroke=\"#000\"/>"
                "<text x=\"%.1f\" y=\"%.1f\">10 cm</text>\n", P->px, P->py - 4,
                pnb_model_joint_name(j), P->px + 6, P->py + P->ph - 8, P->px + 6 + bar,
                P->py + P->ph - 8, P->px + 10 + bar, P->py + P->ph - 4);
    }
    for (int k = 0; k < 4; k++) {
        const float *w = sm->win[traj_methods[k]];
        if (!w) continue;
        fprintf(f, "<polyline fill=\"none\" stroke=\"%s\" stroke-width=\"1.5\" points=\"",
                colours[traj_methods[k]]);
        for (int t = 0; t < P->Tw; t++) {
            double x, y;
            traj_xy(P, w, j, t, &x, &y);
            fprintf(f, "%.1f,%.1f ", x, y);
        }
        fputs("\"/>\n", f);
    }
    /* The joins on the truth: the last frame before the gap (open) and
     * the first after it (filled). */
    const float *tw = sm->win[NN_EVAL_TRUTH];
    if (tw) {
        double x, y;
        traj_xy(P, tw, j, ctx - 1, &x, &y);
        fprintf(f, "<circle cx=\"%.1f\" cy=\"%.1f\" r=\"3\" fill=\"white\" stroke=\"#000\"/>\n",
                x, y);
        traj_xy(P, tw, j, ctx + gap, &x, &y);
        fprintf(f, "<circle cx=\"%.1f\" cy=\"%.1f\" r=\"3\" fill=\"#000\"/>\n", x, y);
    }
}

/* One sample window: head, right hand and left hand, their height over
 * frames (top row) and their path seen from above (bottom row), for
 * truth, linear, inertialization and the connector. */
static int write_traj(const char *path, const nn_eval_result *r, int g, int s, pnb_err *err)
{
    const nn_eval_sample *sm = &r->sample[g][s];
    int ctx = r->o.context, gap = r->o.gaps[g], Tw = 2 * ctx + gap;
    FILE *f = fopen(path, "w");
    if (!f) return pnb_err_set(err, "%s: %s", path, strerror(errno));
    double pw = 260, ph = 200, x0 = 50, y0 = 40, row = ph + 40;
    fprintf(f, "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"%.0f\" height=\"%.0f\" "
            "font-family=\"sans-serif\" font-size=\"11\">\n<rect width=\"100%%\" "
            "height=\"100%%\" fill=\"white\"/>\n<text x=\"%.0f\" y=\"16\">clip %d, frames "
            "%d..%d, gap %d (shaded; circles: the last frame before it and the first "
            "after)</text>\n", 3 * (pw + x0) + 20, y0 + 2 * row + 30, x0, sm->clip, sm->start,
            sm->start + Tw - 1, gap);
    for (int p = 0; p < 3; p++)
        for (int top = 0; top < 2; top++) {
            traj_panel P = {x0 + p * (pw + x0), y0 + top * row, pw, ph, top, {0, 0}, {0, 0},
                            1.0, Tw};
            traj_panel_draw(f, &P, sm, traj_joints[p], ctx, gap);
        }
    for (int k = 0; k < 4; k++) {
        int m = traj_methods[k];
        if (!sm->win[m]) continue; /* the connector with --model none */
        const char *name = m == NN_EVAL_INERTIAL && r->o.inertial == NN_EVAL_QUINTIC
                               ? "inertialization (quintic)" : nn_eval_method_name(m);
        fprintf(f, "<rect x=\"%.0f\" y=\"%.0f\" width=\"12\" height=\"4\" fill=\"%s\"/>"
                "<text x=\"%.0f\" y=\"%.0f\">%s</text>\n", x0 + 130 * k, y0 + 2 * row + 5,
                colours[m], x0 + 130 * k + 16, y0 + 2 * row + 10, name);
    }
    fputs("</svg>\n", f);
    return fclose(f) == 0 ? 0 : pnb_err_set(err, "%s: %s", path, strerror(errno));
}

static int write_plots(const char *dir, const nn_eval_result *r, pnb_err *err)
{
    if (mkdir(dir, 0777) != 0 && errno != EEXIST)
        return pnb_err_set(err, "%s: %s", dir, strerror(errno));
    char path[4096];
    snprintf(path, sizeof path, "%s/mpjpe.svg", dir);
    if (write_bars(path, r, err) < 0) return -1;
    for (int g = 0; g < r->o.n_gaps; g++)
        for (int s = 0; s < r->n_samples[g]; s++) {
            snprintf(path, sizeof path, "%s/trajectories_gap%d_%d.svg", dir, r->o.gaps[g], s);
            if (write_traj(path, r, g, s, err) < 0) return -1;
        }
    return 0;
}

/* ---- the command ---------------------------------------------------------------- */

/* Loads one source's clips with its map, runs the protocol on them with rt
 * and prints its table (under a heading naming it when several run). */
static int run_source(const eval_args *a, nn_runtime *rt, eval_source *s, int heading, int first,
                      pnb_err *err)
{
    char map_path[4096];
    pnb_jointmap map;
    char **files = NULL;
    int n_files = 0, n_clips = 0, rc = -1;
    nn_eval_clip *clips = NULL;
    nn_eval_opts o = a->o;
    o.all = s->all;
    o.gate_tag = s->paths[0];
    if (pnb_jointmap_find(s->map, map_path, sizeof map_path, err) < 0
        || pnb_jointmap_load(map_path, &map, err) < 0
        || nn_data_list(s->paths, s->n_paths, &files, &n_files, err) < 0)
        goto done;
    o.p.feet[0] = map.feet[0];
    o.p.feet[1] = map.feet[1];
    /* The validation split of a source of few files is its pieces', as
     * train cut them (model/dataset.h). */
    if (nn_eval_load_clips((const char *const *)files, n_files, &map, o.p.rate, !o.all, &clips,
                           &n_clips, err) < 0
        || nn_eval_run(rt, clips, n_clips, &o, &s->res, err) < 0)
        goto done;
    if (n_clips != n_files)
        fprintf(stderr, "eval: %s%s: %d file%s cut by time into %d pieces (fewer than %d "
                "files), every %dth the validation split\n", s->paths[0],
                s->n_paths > 1 ? " and more" : "", n_files, n_files == 1 ? "" : "s", n_clips,
                NN_SPLIT_MOD, NN_SPLIT_MOD);
    const nn_eval_result *r = &s->res;
    int skipped = 0;
    for (int g = 0; g < o.n_gaps; g++) skipped += r->skipped[g];
    fprintf(stderr, "eval: %s%s%d clips (%d evaluated, %s split; L2P statistics from %d clips, "
            "%ld frames), %.2f s", heading ? s->paths[0] : "",
            heading ? (s->n_paths > 1 ? " and more: " : ": ") : "", r->n_clips,
            r->n_eval_clips, o.all ? "all" : "val",
            r->n_train_clips ? r->n_train_clips : r->n_clips, r->stats_frames, r->seconds);
    if (skipped) fprintf(stderr, "; %d windows over a recording glitch skipped", skipped);
    if (rt) {
        fprintf(stderr, "; connector smoothing (gap: weight)");
        for (int g = 0; g < o.n_gaps; g++)
            fprintf(stderr, " %d: %g", o.gaps[g], r->smooth_weight[g]);
        fprintf(stderr, ", mirror averaging %s, reverse averaging %s, bone fit %s, gate %s, "
                "foot contact %s, retarget %s, %d member%s", nn_runtime_mirror(rt) ? "on" : "off",
                nn_runtime_reverse(rt) ? "on" : "off", nn_runtime_bone_fit(rt) ? "on" : "off",
                nn_runtime_gate(rt) ? "on" : "off", nn_runtime_contact(rt) ? "on" : "off",
                nn_runtime_retarget(rt) ? "on" : "off",
                nn_runtime_members(rt),
                nn_runtime_members(rt) == 1 ? "" : "s");
    }
    fputc('\n', stderr);
    if (heading)
        printf("%s## %s%s (map %s, %s split)\n\n", first ? "" : "\n", s->paths[0],
               s->n_paths > 1 ? " and more" : "", s->map, o.all ? "all" : "val");
    print_table(r);
    rc = 0;
done:
    nn_eval_clips_free(clips, n_clips);
    nn_data_list_free(files, n_files);
    return rc;
}

/* --gate-calibrate: the model's gate bounds measured on every source's
 * training split, written with its sidecar to a.gate_cal, and printed. */
static int gate_calibrate(const eval_args *a, const eval_source *src, int ns, pnb_err *err)
{
    nn_gate_cal_source cs[NN_SOURCE_MAX + 1];
    for (int k = 0; k < ns; k++)
        cs[k] = (nn_gate_cal_source){src[k].paths, src[k].n_paths, src[k].map};
    /* A place the sidecar cannot go is said before the minutes of
     * measuring, not after. */
    char dir[4096];
    snprintf(dir, sizeof dir, "%s", a->gate_cal);
    char *slash = strrchr(dir, '/');
    if (slash) slash[slash == dir] = '\0';
    if (access(slash ? dir : ".", W_OK) != 0)
        return pnb_err_set(err, "%s: cannot write there: %s", a->gate_cal, strerror(errno));
    nn_gate_bounds b;
    nn_skeleton sk;
    nn_skeleton_set learnt;
    if (nn_eval_calibrate(a->model, cs, ns, 1, &sk, &learnt, &b, err) < 0
        || nn_sidecar_write_calibration(a->model, a->gate_cal, &b, &sk, &learnt, err) < 0)
        return -1;
    printf("gate bounds of %s on %d training windows, written to %s:\n"
           "  novelty %.6g .. %.6g, turn %.6g .. %.6g rad/s, fastest joint %.6g .. %.6g leg/s, "
           "still %.6g .. %.6g leg/s\n", a->model, b.windows, a->gate_cal, b.novelty_lo,
           b.novelty_hi, b.turn_lo, b.turn_hi, b.fast_lo, b.fast_hi, b.still_lo, b.still_hi);
    return 0;
}

int pnb_cmd_eval(int argc, char **argv)
{
    eval_args a;
    memset(&a, 0, sizeof a);
    a.map = "pn";
    a.smooth = -1.0;
    a.mirror = -1;
    a.reverse = -1;
    a.bones = -1;
    a.gate = -1;
    a.contact = -1;
    a.retarget = -1;
    a.o = nn_eval_defaults();
    a.data = calloc((size_t)argc + 1, sizeof *a.data);
    if (!a.data) return pnb_cli_fail(CMD, "out of memory");
    int rc = parse_args(argc, argv, &a);
    if (rc != 0) {
        free(a.data);
        return rc == 1 ? PNB_EXIT_OK : rc;
    }
    pnb_err err = {0};
    eval_source src[NN_SOURCE_MAX + 1];
    int ns = 0;
    memset(src, 0, sizeof src);
    if (a.n_data > 0)
        src[ns++] = (eval_source){.paths = (const char *const *)a.data, .n_paths = a.n_data,
                                  .map = a.map, .all = a.o.all};
    for (int k = 0; k < a.n_src; k++) {
        const char *const *one = (const char *const *)&a.src_paths[k];
        a.src_paths[k] = a.src[k].path;
        src[ns++] = (eval_source){.paths = one, .n_paths = 1, .map = a.src[k].map,
                                  .all = a.src[k].split >= 0 ? a.src[k].split : a.o.all};
    }
    nn_runtime *rt = NULL;
    FILE *dump = NULL;
    rc = PNB_EXIT_FAIL;
    nn_set_threads(1);
    if (a.gate_cal) {
        if (gate_calibrate(&a, src, ns, &err) < 0) goto fail;
        rc = PNB_EXIT_OK;
        goto done;
    }
    if (strcmp(a.model, "none") != 0 && nn_runtime_load(&rt, a.model, &err) < 0) goto fail;
    if (rt && nn_runtime_gate_note(rt))
        fprintf(stderr, "pnbridge eval: note: %s\n", nn_runtime_gate_note(rt));
    if (rt && a.smooth >= 0 && nn_runtime_set_smoothing(rt, a.smooth, &err) < 0)
        goto fail;
    if (rt && a.mirror >= 0) nn_runtime_set_mirror(rt, a.mirror);
    if (rt && a.reverse >= 0) nn_runtime_set_reverse(rt, a.reverse);
    if (rt && a.bones >= 0) nn_runtime_set_bone_fit(rt, a.bones);
    if (rt && a.gate >= 0) nn_runtime_set_gate(rt, a.gate);
    if (rt && a.contact >= 0) nn_runtime_set_contact(rt, a.contact);
    if (rt && a.retarget >= 0) nn_runtime_set_retarget(rt, a.retarget);
    if (a.gate_dump) {
        if (!rt) {
            pnb_err_set(&err, "--gate-dump needs a model");
            goto fail;
        }
        if (!(dump = fopen(a.gate_dump, "w")) || fputs(nn_eval_gate_dump_header(), dump) < 0) {
            pnb_err_set(&err, "%s: %s", a.gate_dump, strerror(errno));
            goto fail;
        }
        a.o.gate_dump = dump;
    }
    for (int k = 0; k < ns; k++) {
        if (run_source(&a, rt, &src[k], ns > 1, k == 0, &err) < 0) goto fail;
        if (a.plots) {
            char dir[3072];
            if (ns > 1) {
                if (mkdir(a.plots, 0777) != 0 && errno != EEXIST) {
                    pnb_err_set(&err, "%s: %s", a.plots, strerror(errno));
                    goto fail;
                }
                snprintf(dir, sizeof dir, "%.3000s/source-%d", a.plots, k + 1);
            } else {
                snprintf(dir, sizeof dir, "%.3000s", a.plots);
            }
            if (write_plots(dir, &src[k].res, &err) < 0) goto fail;
        }
    }
    if (a.json && write_json(a.json, src, ns, a.model, &err) < 0) goto fail;
    if (dump) {
        int bad = fclose(dump) != 0;
        dump = NULL;
        if (bad) {
            pnb_err_set(&err, "%s: %s", a.gate_dump, strerror(errno));
            goto fail;
        }
    }
    rc = PNB_EXIT_OK;
    goto done;
fail:
    pnb_cli_fail(CMD, "%s", err.msg);
done:
    for (int k = 0; k < ns; k++) nn_eval_result_free(&src[k].res);
    if (dump) fclose(dump);
    nn_runtime_free(rt);
    free(a.data);
    return rc;
}
