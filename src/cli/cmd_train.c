/* pnbridge train: the data pipeline, both training stages, the model file
 * and its reports (model/dataset.h, model/train.h, model/checkpoint.h). */
#include <dirent.h>
#include <errno.h>
#include <getopt.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <strings.h>
#include <sys/stat.h>
#include <unistd.h>

#include "model/checkpoint.h"
#include "src/cli/commands.h"
#include "model/dataset.h"
#include "model/eval.h"
#include "model/train.h"
#include "src/cli/cli.h"
#include "src/bvh/jointmap.h"
#include "src/bvh/resample.h"

static const char usage[] =
    "Usage: pnbridge train --data DIR|FILE [FILE...] -o NAME [OPTIONS]\n"
    "       pnbridge train --data DIR:MAP [--data DIR:MAP ...] -o NAME [OPTIONS]\n"
    "\n"
    "Trains the motion autoencoder on BVH clips, then the connector on its\n"
    "filters, and writes NAME.pnm (the model), NAME.json (its sidecar: joint map,\n"
    "feature statistics, training files, final losses, this command, and the\n"
    "gate's bounds: the 99th percentile and maximum of the autoencoder's novelty,\n"
    "the yaw rate and the fastest joint's speed over the model's training windows\n"
    "at gaps 5, 10, 15, 20 and 30, as `pnbridge eval --gate-calibrate` measures\n"
    "them), NAME.train.csv (one row per epoch), NAME.loss.svg (the loss curves)\n"
    "and NAME.filters.svg (the learned filters).\n"
    "\n"
    "Data: every .bvh in a directory, or the files given.  They are sorted by\n"
    "path, and every 5th (sorted index % 5 == 4) is held out for validation;\n"
    "a source of fewer than 5 files (one long recording) is cut by time into\n"
    "pieces of at least a fifth of its length (3 to 30 s) and every 5th piece\n"
    "is held out.  Training files are augmented: resampled at each --speeds\n"
    "factor and mirrored left/right.  Each stage keeps the weights of its best\n"
    "validation epoch, and stops after --patience epochs without a 0.1%\n"
    "improvement.\n"
    "\n"
    "Options:\n"
    "  --data PATH         a directory of .bvh files or a .bvh file; repeatable,\n"
    "                      and further arguments are more data files: together\n"
    "                      one source, read with --map\n"
    "  --data PATH:MAP     a source of its own with its own joint map; repeatable.\n"
    "                      Each source is split on its own, and each window of a\n"
    "                      batch draws its source uniformly (an equal share of\n"
    "                      the training windows per source, whatever its size);\n"
    "                      the sidecar records every source, its map, licence,\n"
    "                      share and validation loss\n"
    "  --map NAME          joint map: pn, axis-studio, bandai-namco, cc-base or a\n"
    "                      .json path (default pn)\n"
    "  -o, --output NAME   output path without extension, e.g. model/default\n"
    "  --stage STAGE       ae, connector or all (default all)\n"
    "  --epochs N          most epochs per stage (default 30)\n"
    "  --ae-epochs N       most epochs of the autoencoder stage (default --epochs)\n"
    "  --connector-epochs N  most epochs of the connector stage (default --epochs)\n"
    "  --patience N        epochs without improvement before a stage stops\n"
    "                      (default 6; 0: never early); the learning rate is\n"
    "                      halved after every 3 such epochs\n"
    "  --batch N           windows per step, 1..256 (default 16)\n"
    "  --lr X              Adam learning rate (default 0.001)\n"
    "  --seed N            random seed (default 1)\n"
    "  --threads N         OpenBLAS threads (default 1); the same seed, data and\n"
    "                      thread count give bit-identical weights\n"
    "  --steps N           steps per epoch (default: one pass over the frames)\n"
    "  --filters N         autoencoder filters m (default 256)\n"
    "  --filter-width N    filter width w0 in frames, odd (default 25)\n"
    "  --alpha X           weight of the L1 penalty on the filters (default 0.01)\n"
    "  --speeds LIST       speed factors, comma-separated (default 1,0.9,1.1)\n"
    "  --no-mirror         no mirrored copies\n"
    "  --reverse           also train on every copy played backwards\n"
    "  --train-share X     use this share (0..1] of the training files, spread\n"
    "                      evenly over them; the validation files stay the same\n"
    "                      (default 1: all of them)\n"
    "  --canvas KIND       the connector's input: hint (the default: the Hermite\n"
    "                      fill, and four more channels with the root's mean\n"
    "                      velocity from X1's last frame to X2's first), hermite\n"
    "                      (the Hermite fill alone, as models before 0.5) or\n"
    "                      pinned (the Hermite fill with its root corrected to\n"
    "                      reach X2's hip and heading); see model/README.md\n"
    "  --root-loss X       weight of a root drift term in the connector's loss\n"
    "                      (default 0: the gap mse alone; see model/README.md)\n"
    "  --rel-loss EPS      weigh each training window's loss by 1 / (h + EPS), h\n"
    "                      its Hermite fill's loss: errors relative to the\n"
    "                      baseline, so slow windows count as much as fast\n"
    "                      ones (default: off; see model/README.md)\n"
    "  --loss KIND         the connector's loss: positions (default; the joint\n"
    "                      channels weighted by their variance, so the mse is in\n"
    "                      leg lengths) or features (the mse of the standardised\n"
    "                      features, as before)\n"
    "  --root-loss-pinned  take the root drift term after the runtime's pin to\n"
    "                      X2's root, so only the path between the ends counts\n"
    "  --root-weight X     with --loss positions: the weight of the four root\n"
    "                      channels (hip velocity, yaw rate; default 1)\n"
    "  --hidden LIST       the connector's hidden layers, comma-separated\n"
    "                      WIDTH:KERNEL:DILATION (default 128:5:2,128:5:4)\n"
    "  --l0-lr X           fine-tune the connector's first layer (the autoencoder's\n"
    "                      filters, which it starts from) at X times the learning\n"
    "                      rate (default 0: kept fixed); the model file keeps\n"
    "                      the filters as trained too (ae.w0)\n"
    "  --ema D             connector: validate and keep a running average of the\n"
    "                      weights, updated by D after every step (e.g. 0.999;\n"
    "                      default 0: the weights as trained)\n"
    "  --init MODEL.pnm    with --stage connector: fine-tune one of this model's\n"
    "                      connectors (its architecture, weights, filters and\n"
    "                      feature statistics; else from random filters)\n"
    "  --init-member K     which member of --init to fine-tune (default 0)\n"
    "  --init-filters      with --init: take only its filters and statistics and\n"
    "                      start the rest of the connector afresh from --seed\n"
    "  -q, --quiet         no progress on stderr\n"
    "  -h, --help          show this help\n";

#define CMD "train"

typedef struct train_args {
    const char **data; /* plain paths: one source with --map */
    int n_data;
    nn_source src[NN_SOURCE_MAX]; /* PATH:MAP sources */
    const char *src_paths[NN_SOURCE_MAX]; /* src[k].path, as a list of one */
    int n_src;
    const char *map;
    const char *out;
    const char *init;
    int init_member;  /* the member of init fine-tuned */
    int init_filters; /* 1: only init's filters and statistics, as models 1.0 and before */
    int stage_ae, stage_conn;
    int threads, m, w0, mirror, quiet, pin_root, root_hint, loss_pos;
    int n_hidden; /* -1: the default shape */
    int root_loss_pinned;
    int hidden[NN_CONN_MAX_HIDDEN][3];
    int ae_epochs, conn_epochs; /* 0: opts.epochs */
    float alpha, root_loss, root_weight, rel_eps;
    float l0_lr; /* 0: l0 frozen (the default); > 0: fine-tuned at this share */
    nn_train_opts t;
    nn_data_opts d;
} train_args;

/* ---- progress ----------------------------------------------------------------- */

typedef struct progress_state {
    int tty, quiet;
    double last_draw;
} progress_state;

static void fmt_time(double s, char *buf, size_t cap)
{
    if (!isfinite(s) || s < 0) {
        snprintf(buf, cap, "--:--");
        return;
    }
    long t = lround(s);
    if (t >= 3600) snprintf(buf, cap, "%ld:%02ld:%02ld", t / 3600, t / 60 % 60, t % 60);
    else snprintf(buf, cap, "%ld:%02ld", t / 60, t % 60);
}

static void on_progress(void *ud, const nn_train_progress *p)
{
    progress_state *ps = ud;
    if (ps->quiet) return;
    const char *st = p->stage == NN_STAGE_AE ? "ae" : "connector";
    char eta[32], val[32];
    fmt_time(p->eta_s, eta, sizeof eta);
    if (isfinite(p->val_loss)) snprintf(val, sizeof val, "%.5f", p->val_loss);
    else snprintf(val, sizeof val, "-");
    if (p->end_of_epoch) {
        char el[32];
        fmt_time(p->elapsed_s, el, sizeof el);
        fprintf(stderr, "%s%s epoch %d/%d: loss %.5f, val %s%s, %s elapsed, %.0f frames/s, "
                "ETA %s\n", ps->tty ? "\r\033[K" : "", st, p->epoch, p->epochs, p->loss, val,
                p->improved ? " (best)" : "", el, p->frames_per_s, eta);
        ps->last_draw = 0.0;
        return;
    }
    if (!ps->tty) return;
    double now = nn_now_s();
    if (now - ps->last_draw < 0.25 && p->step != p->steps) return;
    ps->last_draw = now;
    fprintf(stderr, "\r\033[K%s epoch %d/%d step %d/%d: loss %.5f, val %s, ETA %s, "
            "%.0f frames/s", st, p->epoch, p->epochs, p->step, p->steps, p->loss, val, eta,
            p->frames_per_s);
    fflush(stderr);
}

static void on_load(void *ud, int done, int total, const char *path)
{
    (void)path;
    progress_state *ps = ud;
    if (ps->quiet || !ps->tty) return;
    fprintf(stderr, "\r\033[Kloading %d/%d files", done, total);
    fflush(stderr);
}

/* ---- options -------------------------------------------------------------------- */

/* Calls fn on each item of the comma-separated list s; returns the number
 * of items, or -1 when the list is too long or fn refuses an item. */
static int each_item(const char *s, int (*fn)(const char *item, void *ud), void *ud)
{
    char buf[256];
    if (strlen(s) >= sizeof buf) return -1;
    snprintf(buf, sizeof buf, "%s", s);
    int n = 0;
    for (char *save = NULL, *tok = strtok_r(buf, ",", &save); tok;
         tok = strtok_r(NULL, ",", &save), n++)
        if (fn(tok, ud) != 0) return -1;
    return n;
}

static int add_speed(const char *item, void *ud)
{
    nn_data_opts *d = ud;
    double v;
    if (d->n_speeds == NN_DATA_MAX_SPEEDS || pnb_parse_double(item, 0.5, 2.0, &v) != 0)
        return -1;
    d->speeds[d->n_speeds++] = (float)v;
    return 0;
}

static int parse_speeds(const char *s, nn_data_opts *d)
{
    d->n_speeds = 0;
    return each_item(s, add_speed, d) > 0 ? 0 : -1;
}

/* "W:K:D": width 1..4096, odd kernel 1..255, dilation 1..64. */
static int add_hidden(const char *item, void *ud)
{
    train_args *a = ud;
    int w, k, d, used = 0;
    if (a->n_hidden == NN_CONN_MAX_HIDDEN
        || sscanf(item, "%d:%d:%d%n", &w, &k, &d, &used) != 3 || item[used] != '\0'
        || w < 1 || w > 4096 || k < 1 || k > 255 || k % 2 == 0 || d < 1 || d > 64)
        return -1;
    a->hidden[a->n_hidden][0] = w;
    a->hidden[a->n_hidden][1] = k;
    a->hidden[a->n_hidden][2] = d;
    a->n_hidden++;
    return 0;
}

static int parse_hidden(const char *s, train_args *a)
{
    a->n_hidden = 0;
    return each_item(s, add_hidden, a) > 0 ? 0 : -1;
}

static int parse_args(int argc, char **argv, train_args *a)
{
    enum { O_DATA = 256, O_MAP, O_STAGE, O_EPOCHS, O_PATIENCE, O_BATCH, O_LR, O_SEED,
           O_THREADS, O_STEPS, O_FILTERS, O_WIDTH, O_ALPHA, O_SPEEDS, O_NOMIRROR, O_INIT, O_AE_EPOCHS, O_CONN_EPOCHS, O_CANVAS, O_ROOT_LOSS, O_REL_LOSS,
           O_LOSS, O_HIDDEN, O_SHARE, O_ROOT_W,
           O_ROOT_PIN, O_REVERSE, O_EMA, O_L0_LR, O_INIT_MEMBER, O_INIT_FILTERS };
    static const struct option opts[] = {
        {"data", required_argument, NULL, O_DATA},
        {"map", required_argument, NULL, O_MAP},
        {"output", required_argument, NULL, 'o'},
        {"stage", required_argument, NULL, O_STAGE},
        {"epochs", required_argument, NULL, O_EPOCHS},
        {"ae-epochs", required_argument, NULL, O_AE_EPOCHS},
        {"connector-epochs", required_argument, NULL, O_CONN_EPOCHS},
        {"patience", required_argument, NULL, O_PATIENCE},
        {"batch", required_argument, NULL, O_BATCH},
        {"lr", required_argument, NULL, O_LR},
        {"seed", required_argument, NULL, O_SEED},
        {"threads", required_argument, NULL, O_THREADS},
        {"steps", required_argument, NULL, O_STEPS},
        {"filters", required_argument, NULL, O_FILTERS},
        {"filter-width", required_argument, NULL, O_WIDTH},
        {"alpha", required_argument, NULL, O_ALPHA},
        {"speeds", required_argument, NULL, O_SPEEDS},
        {"no-mirror", no_argument, NULL, O_NOMIRROR},
        {"reverse", no_argument, NULL, O_REVERSE},
        {"init", required_argument, NULL, O_INIT},
        {"init-member", required_argument, NULL, O_INIT_MEMBER},
        {"init-filters", no_argument, NULL, O_INIT_FILTERS},
        {"canvas", required_argument, NULL, O_CANVAS},
        {"root-loss", required_argument, NULL, O_ROOT_LOSS},
        {"rel-loss", required_argument, NULL, O_REL_LOSS},
        {"loss", required_argument, NULL, O_LOSS},
        {"hidden", required_argument, NULL, O_HIDDEN},
        {"train-share", required_argument, NULL, O_SHARE},
        {"root-weight", required_argument, NULL, O_ROOT_W},
        {"l0-lr", required_argument, NULL, O_L0_LR},
        {"root-loss-pinned", no_argument, NULL, O_ROOT_PIN},
        {"ema", required_argument, NULL, O_EMA},
        {"quiet", no_argument, NULL, 'q'},
        {"help", no_argument, NULL, 'h'},
        {NULL, 0, NULL, 0},
    };
    int c;
    long v;
    double x;
    while ((c = getopt_long(argc, argv, "o:qh", opts, NULL)) != -1) {
        const char *bad = NULL;
        switch (c) {
        case O_DATA: {
            pnb_err e = {0};
            if (nn_source_add(optarg, 0, a->src, &a->n_src, a->data, &a->n_data, &e) < 0)
                return pnb_cli_usage_error(CMD, usage, "%s", e.msg);
            break;
        }
        case O_MAP: a->map = optarg; break;
        case 'o': a->out = optarg; break;
        case O_STAGE:
            if (strcmp(optarg, "ae") == 0) a->stage_ae = 1, a->stage_conn = 0;
            else if (strcmp(optarg, "connector") == 0) a->stage_ae = 0, a->stage_conn = 1;
            else if (strcmp(optarg, "all") == 0) a->stage_ae = 1, a->stage_conn = 1;
            else bad = "--stage must be ae, connector or all";
            break;
        case O_EPOCHS:
            if (pnb_parse_int(optarg, 1, 100000, &v) == 0) a->t.epochs = (int)v;
            else bad = "--epochs must be an integer in 1..100000";
            break;
        case O_AE_EPOCHS:
            if (pnb_parse_int(optarg, 1, 100000, &v) == 0) a->ae_epochs = (int)v;
            else bad = "--ae-epochs must be an integer in 1..100000";
            break;
        case O_CONN_EPOCHS:
            if (pnb_parse_int(optarg, 1, 100000, &v) == 0) a->conn_epochs = (int)v;
            else bad = "--connector-epochs must be an integer in 1..100000";
            break;
        case O_PATIENCE:
            if (pnb_parse_int(optarg, 0, 100000, &v) == 0) a->t.patience = (int)v;
            else bad = "--patience must be an integer in 0..100000";
            break;
        case O_BATCH:
            if (pnb_parse_int(optarg, 1, NN_CONN_MAX_BATCH, &v) == 0) a->t.batch = (int)v;
            else bad = "--batch must be an integer in 1..256";
            break;
        case O_LR:
            if (pnb_parse_double(optarg, 1e-7, 1.0, &x) == 0) a->t.lr = (float)x;
            else bad = "--lr must be a number in [1e-7, 1]";
            break;
        case O_SEED:
            if (pnb_parse_int(optarg, 0, 0x7fffffffffffffffL, &v) == 0) a->t.seed = (uint64_t)v;
            else bad = "--seed must be a non-negative integer";
            break;
        case O_THREADS:
            if (pnb_parse_int(optarg, 1, 64, &v) == 0) a->threads = (int)v;
            else bad = "--threads must be an integer in 1..64";
            break;
        case O_STEPS:
            if (pnb_parse_int(optarg, 1, 10000000, &v) == 0) a->t.steps_per_epoch = (int)v;
            else bad = "--steps must be a positive integer";
            break;
        case O_FILTERS:
            if (pnb_parse_int(optarg, 1, 4096, &v) == 0) a->m = (int)v;
            else bad = "--filters must be an integer in 1..4096";
            break;
        case O_WIDTH:
            if (pnb_parse_int(optarg, 1, 255, &v) == 0 && v % 2 == 1) a->w0 = (int)v;
            else bad = "--filter-width must be an odd integer in 1..255";
            break;
        case O_ALPHA:
            if (pnb_parse_double(optarg, 0.0, 1e3, &x) == 0) a->alpha = (float)x;
            else bad = "--alpha must be a number in [0, 1000]";
            break;
        case O_SPEEDS:
            if (parse_speeds(optarg, &a->d) != 0)
                bad = "--speeds must be 1 to 8 comma-separated factors in [0.5, 2]";
            break;
        case O_NOMIRROR: a->d.mirror = 0; break;
        case O_REVERSE: a->d.reverse = 1; break;
        case O_SHARE:
            if (pnb_parse_double(optarg, 1e-6, 1.0, &x) == 0) a->d.train_share = x;
            else bad = "--train-share must be a number in (0, 1]";
            break;
        case O_INIT: a->init = optarg; break;
        case O_INIT_MEMBER:
            if (pnb_parse_int(optarg, 0, NN_MODEL_MAX_MEMBERS - 1, &v) == 0)
                a->init_member = (int)v;
            else bad = "--init-member must be an integer in 0..7";
            break;
        case O_INIT_FILTERS: a->init_filters = 1; break;
        case O_ROOT_LOSS:
            if (pnb_parse_double(optarg, 0.0, 1e3, &x) == 0) a->root_loss = (float)x;
            else bad = "--root-loss must be a number in [0, 1000]";
            break;
        case O_REL_LOSS:
            if (pnb_parse_double(optarg, 1e-6, 1e3, &x) == 0) a->rel_eps = (float)x;
            else bad = "--rel-loss must be a number in [1e-6, 1000]";
            break;
        case O_CANVAS:
            a->pin_root = strcmp(optarg, "pinned") == 0;
            a->root_hint = strcmp(optarg, "hint") == 0;
            if (!a->pin_root && !a->root_hint && strcmp(optarg, "hermite") != 0)
                bad = "--canvas must be hermite, pinned or hint";
            break;
        case O_LOSS:
            if (strcmp(optarg, "positions") == 0) a->loss_pos = 1;
            else if (strcmp(optarg, "features") == 0) a->loss_pos = 0;
            else bad = "--loss must be features or positions";
            break;
        case O_ROOT_PIN: a->root_loss_pinned = 1; break;
        case O_EMA:
            if (pnb_parse_double(optarg, 0.0, 0.99999, &x) == 0) a->t.ema_decay = (float)x;
            else bad = "--ema must be a number in [0, 0.99999]";
            break;
        case O_ROOT_W:
            if (pnb_parse_double(optarg, 0.0, 1e3, &x) == 0) a->root_weight = (float)x;
            else bad = "--root-weight must be a number in [0, 1000]";
            break;
        case O_L0_LR:
            if (pnb_parse_double(optarg, 0.0, 10.0, &x) == 0) a->l0_lr = (float)x;
            else bad = "--l0-lr must be a number in [0, 10]";
            break;
        case O_HIDDEN:
            if (parse_hidden(optarg, a) != 0)
                bad = "--hidden must be 1 to 6 comma-separated WIDTH:KERNEL:DILATION, "
                      "widths 1..4096, odd kernels 1..255, dilations 1..64";
            break;
        case 'q': a->quiet = 1; break;
        case 'h': fputs(usage, stdout); return 1;
        default:
            return pnb_cli_usage_error(CMD, usage, "unknown or incomplete option '%s'",
                                       argv[optind - 1]);
        }
        if (bad) return pnb_cli_usage_error(CMD, usage, "%s (got '%s')", bad, optarg);
    }
    for (int i = optind; i < argc; i++) a->data[a->n_data++] = argv[i];
    if (a->n_data == 0 && a->n_src == 0) return pnb_cli_usage_error(CMD, usage, "missing --data");
    if (!a->out || !*a->out) return pnb_cli_usage_error(CMD, usage, "missing -o NAME");
    if (a->root_loss_pinned && !(a->root_loss > 0.0f))
        return pnb_cli_usage_error(CMD, usage, "--root-loss-pinned needs --root-loss X > 0");
    if (a->root_weight != 1.0f && !a->loss_pos)
        return pnb_cli_usage_error(CMD, usage, "--root-weight needs --loss positions");
    if (a->init && (a->stage_ae || !a->stage_conn))
        return pnb_cli_usage_error(CMD, usage, "--init needs --stage connector");
    if (!a->init && (a->init_filters || a->init_member))
        return pnb_cli_usage_error(CMD, usage, "--init-member and --init-filters need --init");
    if (a->init_filters && a->init_member)
        return pnb_cli_usage_error(CMD, usage, "--init-filters takes member 0's filters, "
                                   "which every member shares: no --init-member");
    return 0;
}

/* ---- outputs ---------------------------------------------------------------------- */

typedef struct out_paths {
    char base[4096], pnm[4200], json[4200], csv[4200], loss[4200], filters[4200];
} out_paths;

static int make_paths(const char *out, out_paths *p, pnb_err *err)
{
    size_t n = strlen(out);
    if (n >= sizeof p->base) return pnb_err_set(err, "output name too long");
    snprintf(p->base, sizeof p->base, "%s", out);
    if (n > 4 && strcmp(p->base + n - 4, ".pnm") == 0) p->base[n - 4] = '\0';
    snprintf(p->pnm, sizeof p->pnm, "%s.pnm", p->base);
    snprintf(p->csv, sizeof p->csv, "%s.train.csv", p->base);
    snprintf(p->loss, sizeof p->loss, "%s.loss.svg", p->base);
    snprintf(p->filters, sizeof p->filters, "%s.filters.svg", p->base);
    if (nn_sidecar_path(p->pnm, p->json, sizeof p->json) < 0)
        return pnb_err_set(err, "output name too long");
    /* Fail before training, not after, when the folder is not there. */
    char dir[4096];
    snprintf(dir, sizeof dir, "%s", p->base);
    char *slash = strrchr(dir, '/');
    if (slash) {
        if (slash == dir) slash[1] = '\0';
        else *slash = '\0';
    } else {
        snprintf(dir, sizeof dir, ".");
    }
    struct stat st;
    if (stat(dir, &st) != 0) return pnb_err_set(err, "%s: %s", dir, strerror(errno));
    if (!S_ISDIR(st.st_mode)) return pnb_err_set(err, "%s: not a directory", dir);
    if (access(dir, W_OK) != 0) return pnb_err_set(err, "%s: %s", dir, strerror(errno));
    return 0;
}

/* One training source: its paths and map as given, and its file list. */
typedef struct train_source {
    const char *name, *map;
    const char **paths;
    int n_paths;
    char **files;
    int n_files;
    pnb_jointmap jm;
} train_source;

/* Lists every source's files, loads its map and the whole dataset. */
static int load_sources(nn_dataset *ds, train_source *ts, int n, const nn_data_opts *d,
                        pnb_err *err)
{
    nn_source_files sf[NN_SOURCE_MAX + 1];
    for (int k = 0; k < n; k++) {
        char map_path[4096];
        if (pnb_jointmap_find(ts[k].map, map_path, sizeof map_path, err) < 0
            || pnb_jointmap_load(map_path, &ts[k].jm, err) < 0
            || nn_data_list(ts[k].paths, ts[k].n_paths, &ts[k].files, &ts[k].n_files, err) < 0)
            return -1;
        sf[k] = (nn_source_files){ts[k].name, ts[k].map, (const char *const *)ts[k].files,
                                  ts[k].n_files, &ts[k].jm};
    }
    return nn_dataset_load_sources(ds, sf, n, d, err);
}

/* The licence of a source: the first LICENSE* or README.md file (sorted
 * by name) in the folder of its path or the folder above, or a note. */
static void find_licence(const char *path, char *out, size_t cap)
{
    char dir[2][1024];
    struct stat st;
    snprintf(dir[0], sizeof dir[0], "%s", path);
    if (stat(path, &st) == 0 && !S_ISDIR(st.st_mode)) {
        char *sl = strrchr(dir[0], '/');
        if (sl) *sl = '\0';
        else snprintf(dir[0], sizeof dir[0], ".");
    }
    snprintf(dir[1], sizeof dir[1], "%.1000s/..", dir[0]);
    for (int d = 0; d < 2; d++) {
        char best[256] = "";
        DIR *dh = opendir(dir[d]);
        struct dirent *e;
        while (dh && (e = readdir(dh)) != NULL) {
            int lic = strncasecmp(e->d_name, "LICENSE", 7) == 0 || strcmp(e->d_name, "README.md") == 0;
            if (lic && (!best[0] || strcmp(e->d_name, best) < 0))
                snprintf(best, sizeof best, "%s", e->d_name);
        }
        if (dh) closedir(dh);
        if (best[0]) {
            snprintf(out, cap, "%.700s/%.250s", dir[d], best);
            return;
        }
    }
    snprintf(out, cap, "no LICENSE or README.md beside the data");
}

/* The sources into the sidecar, with their validation loss (c trained on
 * ds; a source with no window long enough gets a note and none), and a
 * line for each on stdout. */
static void fill_sources(nn_sidecar *sc, nn_connector *c, const nn_dataset *ds,
                         const nn_train_opts *t, int trained)
{
    for (int k = 0; k < ds->n_sources && k < NN_SIDECAR_MAX_SOURCES; k++) {
        const nn_data_source *s = &ds->src[k];
        nn_sidecar_source *o = &sc->source[sc->n_sources++];
        snprintf(o->path, sizeof o->path, "%s", s->name[0] ? s->name : ds->files[s->first_file]);
        snprintf(o->map, sizeof o->map, "%s", s->map);
        find_licence(o->path, o->licence, sizeof o->licence);
        o->train_files = s->n_train_files;
        o->val_files = s->n_val_files;
        o->train_frames = (double)s->train_frames;
        o->share = 1.0 / ds->n_sources; /* nn_data_mixed_conn_batch's rule */
        o->val_loss = o->val_loss_hermite = NAN;
        pnb_err e2 = {0};
        if (trained && nn_connector_source_val(c, ds, k, t, &o->val_loss, &o->val_loss_hermite,
                                               &e2) < 0)
            fprintf(stderr, "pnbridge train: note: %s\n", e2.msg);
        printf("source %d: %s (map %s): %d train / %d validation %s, %.0f training frames, "
               "share %.3f; connector validation loss %.5f (Hermite %.5f); licence %s\n", k + 1,
               o->path, o->map, o->train_files, o->val_files, s->pieces ? "pieces" : "files",
               o->train_frames, o->share, o->val_loss, o->val_loss_hermite, o->licence);
    }
}

/* Fills the sidecar: map, statistics, training files, metrics, command. */
static int fill_sidecar(nn_sidecar *sc, const train_args *a, const nn_dataset *ds,
                        const nn_train_log *log, const nn_mpjpe *mp, int n_mp, double near_zero,
                        int argc, char **argv, pnb_err *err)
{
    /* The first source's map (every source's is in "sources"). */
    snprintf(sc->joint_map, sizeof sc->joint_map, "%s", ds->src[0].map);
    memcpy(sc->mean, ds->mean, sizeof sc->mean);
    memcpy(sc->std, ds->std, sizeof sc->std);
    /* The files it learnt from: those that gave a training sequence (the
     * split is each source's own, and --train-share leaves some out). */
    unsigned char *learnt = calloc((size_t)(ds->n_files > 0 ? ds->n_files : 1), 1);
    if (!learnt) return pnb_err_set(err, "out of memory");
    for (int i = 0; i < ds->n_train; i++) learnt[ds->train[i].file] = 1;
    int bad = 0;
    for (int i = 0; i < ds->n_files && !bad; i++)
        bad = learnt[i] && nn_sidecar_add_data(sc, ds->files[i], err) < 0;
    free(learnt);
    if (bad) return -1;
    const char **cmd = malloc((size_t)(argc + 1) * sizeof *cmd);
    if (!cmd) return pnb_err_set(err, "out of memory");
    cmd[0] = "pnbridge";
    for (int i = 0; i < argc; i++) cmd[i + 1] = argv[i];
    int rc = nn_sidecar_set_command(sc, argc + 1, cmd, err);
    free(cmd);
    if (rc < 0) return -1;
    struct {
        const char *name;
        double v;
    } m[32];
    int n = 0;
    const nn_stage_summary *ae = &log->st[NN_STAGE_AE], *cn = &log->st[NN_STAGE_CONNECTOR];
    if (ae->ran) {
        m[n].name = "ae_train_loss", m[n++].v = ae->final_train;
        m[n].name = "ae_val_loss", m[n++].v = ae->best_val;
        m[n].name = "ae_epochs", m[n++].v = ae->epochs_run;
        m[n].name = "ae_best_epoch", m[n++].v = ae->best_epoch;
    }
    if (cn->ran) {
        if (isfinite(cn->final_train)) m[n].name = "connector_train_loss", m[n++].v = cn->final_train;
        m[n].name = "connector_val_loss", m[n++].v = cn->best_val;
        m[n].name = "connector_val_loss_hermite", m[n++].v = log->hermite_val;
        m[n].name = "connector_epochs", m[n++].v = cn->epochs_run;
        m[n].name = "connector_best_epoch", m[n++].v = cn->best_epoch;
        /* The loss the connector was trained with (--loss: 1 positions, 0
         * features), which the command line leaves implicit by default. */
        m[n].name = "connector_loss_positions", m[n++].v = a->loss_pos;
        if (a->loss_pos) m[n].name = "connector_root_weight", m[n++].v = a->root_weight;
        /* The weight average the stage validated and kept (--ema; 0: none). */
        m[n].name = "connector_ema_decay", m[n++].v = a->t.ema_decay;
        /* A fine-tuned first layer's share of the rate (--l0-lr; the
         * header's first_layer says frozen or not). */
        if (a->l0_lr > 0.0f) m[n].name = "connector_l0_lr", m[n++].v = a->l0_lr;
    }
    char names[2][7][48]; /* nn_sidecar_set_metric copies the names */
    for (int i = 0; i < n_mp && i < 2; i++) {
        const char *suffix[7] = {"cm", "pinned_cm", "hermite_cm", "hermite_pinned_cm",
                                 "hermite_pos_cm", "linear_cm", "windows"};
        double vals[7] = {mp[i].connector_cm, mp[i].connector_pinned_cm, mp[i].hermite_cm,
                          mp[i].hermite_pinned_cm, mp[i].hermite_pos_cm, mp[i].linear_cm,
                          mp[i].windows};
        for (int k = 0; k < 7 && n < 28; k++) {
            snprintf(names[i][k], sizeof names[i][k], "val_mpjpe_gap%d_%s", mp[i].gap, suffix[k]);
            m[n].name = names[i][k], m[n++].v = vals[k];
        }
    }
    double train_s = log->n ? log->row[log->n - 1].elapsed_s : 0.0;
    if (n < 32) m[n].name = "filters_near_zero_share", m[n++].v = near_zero;
    if (n < 32) m[n].name = "train_files", m[n++].v = ds->n_train_files;
    if (n < 32) m[n].name = "val_files", m[n++].v = ds->n_val_files;
    if (n < 32) m[n].name = "train_seconds", m[n++].v = train_s;
    for (int i = 0; i < n; i++)
        if (isfinite(m[i].v) && nn_sidecar_set_metric(sc, m[i].name, m[i].v, err) < 0) return -1;
    return 0;
}

/* ---- the command ------------------------------------------------------------------- */

static void summary(const train_args *a, const out_paths *p, const nn_connector *c,
                    const nn_dataset *ds, const nn_train_log *log, const nn_mpjpe *mp, int n_mp,
                    double near_zero)
{
    const nn_stage_summary *ae = &log->st[NN_STAGE_AE], *cn = &log->st[NN_STAGE_CONNECTOR];
    printf("model: %s (%zu parameters, %.2f MB), sidecar %s\n", p->pnm,
           nn_connector_param_count(c), (double)nn_connector_param_count(c) * 4.0 / 1e6, p->json);
    printf("data: %d files, %d train / %d validation; %ld / %ld frames at %g fps\n",
           ds->n_files, ds->n_train_files, ds->n_val_files, ds->train_frames, ds->val_frames,
           a->d.rate);
    if (ae->ran)
        printf("autoencoder: %d epoch(s), best %d: train %.5f, val %.5f; %.1f s\n",
               ae->epochs_run, ae->best_epoch, ae->final_train, ae->best_val, ae->seconds);
    if (cn->ran && cn->best_epoch > 0)
        printf("connector: %d epoch(s), best %d: train %.5f, val %.5f (Hermite %.5f); %.1f s\n",
               cn->epochs_run, cn->best_epoch, cn->final_train, cn->best_val, log->hermite_val,
               cn->seconds);
    else if (cn->ran)
        printf("connector: %d epoch(s), none beat the untrained connector (the Hermite fill, "
               "val %.5f), which is kept; %.1f s\n", cn->epochs_run, cn->best_val, cn->seconds);
    if (n_mp > 0) {
        printf("validation MPJPE (cm)   connector       Hermite on features   Hermite   linear\n"
               "  gap  windows       free  pinned          free  pinned   positions positions\n");
        for (int i = 0; i < n_mp; i++)
            printf("  %3d  %7d  %9.2f  %6.2f  %12.2f  %6.2f  %10.2f  %8.2f\n", mp[i].gap,
                   mp[i].windows, mp[i].connector_cm, mp[i].connector_pinned_cm,
                   mp[i].hermite_cm, mp[i].hermite_pinned_cm, mp[i].hermite_pos_cm,
                   mp[i].linear_cm);
        printf("  (free: root integrated from the window's first frame; pinned: root pinned\n"
               "   to the first frame after the gap, as the position baselines are)\n");
    }
    printf("filters: %.1f%% of W0 near zero (|w| < 1e-3 max|w|)\n", 100.0 * near_zero);
    printf("time: %.1f s\n", log->n ? log->row[log->n - 1].elapsed_s : 0.0);
}

/* The gate's bounds (model/gate.h) measured on the saved model's training
 * windows and written into its sidecar.  A model the measurement cannot
 * serve (no gap of 5 frames or more, too few windows) keeps the fallback
 * bounds, with a note. */
/* Loads every member of a.init (for their architecture and weights only,
 * so without training memory) and points *init at the one to start from. */
static int load_init(const train_args *a, nn_connector *ms, int *n, nn_connector *init,
                     nn_sidecar *sc, pnb_err *err)
{
    if (nn_model_load_members(a->init, a->t.batch, ms, NN_MODEL_MAX_MEMBERS, n, sc, err) < 0)
        return -1;
    if (a->init_member >= *n)
        return pnb_err_set(err, "%s: --init-member %d, the model has %d member%s", a->init,
                           a->init_member, *n, *n == 1 ? "" : "s");
    *init = ms[a->init_member];
    return 0;
}

/* The configuration of a connector fine-tuned from init: init's shape and
 * canvas (the weights fit nothing else), this command's batch, rate share
 * of l0 and losses.  An explicit --hidden or --canvas that differs is an
 * error rather than silently dropped. */
static int finetune_config(const train_args *a, const nn_connector *init, nn_conn_config *cc,
                           pnb_err *err)
{
    const nn_conn_config *ic = &init->cfg;
    if (a->n_hidden > 0) {
        int same = a->n_hidden == ic->n_hidden;
        for (int i = 0; same && i < a->n_hidden; i++)
            same = a->hidden[i][0] == ic->hidden_width[i] && a->hidden[i][1] == ic->hidden_kernel[i]
                   && a->hidden[i][2] == ic->hidden_dilation[i];
        if (!same)
            return pnb_err_set(err, "%s: --hidden differs from the model's hidden layers; "
                               "fine-tuning keeps them (or use --init-filters)", a->init);
    }
    if (a->pin_root != ic->pin_root || a->root_hint != ic->root_hint)
        return pnb_err_set(err, "%s: --canvas differs from the model's (%s); fine-tuning keeps "
                           "it (or use --init-filters)", a->init,
                           ic->root_hint ? "hint" : ic->pin_root ? "pinned" : "hermite");
    if (cc->rate != ic->rate)
        return pnb_err_set(err, "%s: the model runs at %d fps, the data is resampled to %d",
                           a->init, ic->rate, cc->rate);
    nn_conn_config c = *ic;
    c.max_batch = cc->max_batch;
    c.trained_reversed = cc->trained_reversed || ic->trained_reversed;
    c.root_loss = cc->root_loss;
    c.root_loss_pinned = cc->root_loss_pinned;
    c.rel_eps = cc->rel_eps;
    /* Without --l0-lr a member's first layer keeps training as it did. */
    if (a->l0_lr > 0.0f) {
        c.freeze_first = 0;
        c.first_lr_scale = a->l0_lr;
    }
    *cc = c;
    return 0;
}

static int measure_gate(const train_args *a, const out_paths *p, const train_source *ts, int n,
                        pnb_err *err)
{
    nn_gate_cal_source cs[NN_SOURCE_MAX + 1];
    for (int k = 0; k < n; k++)
        cs[k] = (nn_gate_cal_source){ts[k].paths, ts[k].n_paths, ts[k].map};
    nn_gate_bounds b;
    nn_skeleton sk;
    nn_skeleton_set learnt;
    pnb_err e2 = {0};
    if (nn_eval_calibrate(p->pnm, cs, n, !a->quiet, &sk, &learnt, &b, &e2) < 0) {
        if (!a->quiet)
            fprintf(stderr, "pnbridge train: note: the gate's bounds are not measured, the "
                    "runtime uses the shipped model's: %s\n", e2.msg);
        return 0;
    }
    if (!a->quiet)
        fprintf(stderr, "gate bounds on %d training windows: novelty %.3g .. %.3g, turn %.3g .. "
                "%.3g rad/s, fastest joint %.3g .. %.3g leg/s\n", b.windows, b.novelty_lo,
                b.novelty_hi, b.turn_lo, b.turn_hi, b.fast_lo, b.fast_hi);
    return nn_sidecar_write_calibration(p->pnm, NULL, &b, &sk, &learnt, err);
}

int pnb_cmd_train(int argc, char **argv)
{
    train_args a;
    memset(&a, 0, sizeof a);
    a.data = calloc((size_t)argc + 1, sizeof *a.data);
    if (!a.data) return pnb_cli_fail(CMD, "out of memory");
    a.map = "pn";
    a.stage_ae = a.stage_conn = 1;
    a.threads = 1;
    a.m = 256;
    a.w0 = 25;
    a.pin_root = 0;
    a.root_hint = 1;
    a.root_loss = 0.0f;
    a.n_hidden = -1;
    a.loss_pos = 1;
    a.root_weight = 1.0f;
    a.alpha = nn_ae_defaults().alpha;
    a.t = nn_train_defaults();
    a.d = nn_data_defaults();
    int rc = parse_args(argc, argv, &a);
    if (rc != 0) {
        free(a.data);
        return rc == 1 ? PNB_EXIT_OK : rc;
    }
    progress_state ps = {isatty(fileno(stderr)), a.quiet, 0.0};
    a.t.progress = on_progress;
    a.t.progress_ud = &ps;
    a.d.progress = on_load;
    a.d.progress_ud = &ps;
    nn_set_threads(a.threads);

    pnb_err err = {0};
    out_paths paths;
    train_source ts[NN_SOURCE_MAX + 1];
    int nts = 0;
    memset(ts, 0, sizeof ts);
    nn_dataset ds;
    nn_ae ae;
    nn_connector conn, init, members[NN_MODEL_MAX_MEMBERS];
    int n_members = 0;
    nn_sidecar sc, init_sc;
    nn_train_log log;
    memset(&ds, 0, sizeof ds);
    memset(&ae, 0, sizeof ae);
    memset(&conn, 0, sizeof conn);
    memset(&init, 0, sizeof init);
    nn_sidecar_init(&sc);
    nn_sidecar_init(&init_sc);
    nn_train_log_init(&log);
    rc = PNB_EXIT_FAIL;
    nn_mpjpe mp[2];
    int n_mp = 0;
    double near_zero = NAN;

    if (make_paths(a.out, &paths, &err) < 0) goto fail;
    if (a.n_data > 0) ts[nts++] = (train_source){.name = a.data[0], .map = a.map,
                                                 .paths = a.data, .n_paths = a.n_data};
    for (int k = 0; k < a.n_src; k++) {
        a.src_paths[k] = a.src[k].path;
        ts[nts++] = (train_source){.name = a.src[k].path, .map = a.src[k].map,
                                   .paths = &a.src_paths[k], .n_paths = 1};
    }
    if (load_sources(&ds, ts, nts, &a.d, &err) < 0) goto fail;
    if (a.init && load_init(&a, members, &n_members, &init, &init_sc, &err) < 0) goto fail;
    if (!a.quiet)
        fprintf(stderr, "%sdata: %d files (%d train, %d validation), %ld training frames "
                "at %g fps after augmentation (%d speeds%s%s), %ld validation frames\n",
                ps.tty ? "\r\033[K" : "", ds.n_files, ds.n_train_files, ds.n_val_files,
                ds.train_frames, a.d.rate, a.d.n_speeds, a.d.mirror ? ", mirrored" : "",
                a.d.reverse ? ", reversed" : "", ds.val_frames);
    for (int k = 0; k < ds.n_sources && !a.quiet; k++)
        if (ds.src[k].pieces > 0)
            fprintf(stderr, "data: %s: %d file%s cut by time into %d pieces of %.1f s (fewer "
                    "than %d files): %d train, %d validation\n",
                    ds.src[k].name[0] ? ds.src[k].name : ds.files[ds.src[k].first_file],
                    ds.src[k].n_files, ds.src[k].n_files == 1 ? "" : "s", ds.src[k].pieces,
                    ds.src[k].piece_s, NN_SPLIT_MOD, ds.src[k].n_train_files,
                    ds.src[k].n_val_files);
    if (a.init) {
        nn_dataset_standardise(&ds, init_sc.mean, init_sc.std);
    } else {
        if (nn_dataset_stats(&ds, &err) < 0) goto fail;
        nn_dataset_standardise(&ds, ds.mean, ds.std);
    }

    nn_ae_config ac = nn_ae_defaults();
    ac.m = a.init ? init.cfg.m : a.m;
    ac.w0 = a.init ? init.cfg.w0 : a.w0;
    ac.alpha = a.alpha;
    ac.max_batch = a.t.batch;
    ac.max_frames = a.t.ae_frames;
    if (nn_ae_create(&ae, &ac, &err) < 0) goto fail;
    nn_train_opts to = a.t;
    if (a.ae_epochs) to.epochs = a.ae_epochs;
    if (a.stage_ae && nn_train_ae(&ae, &ds, &to, &log, &err) < 0) goto fail;
    if (a.init) {
        nn_ae_free(&ae);
        if (nn_ae_from_connector(&ae, &init, a.t.ae_frames, &err) < 0) goto fail;
    }

    nn_conn_config cc = nn_conn_defaults();
    cc.m = ac.m;
    cc.w0 = ac.w0;
    cc.rate = (int)lround(a.d.rate);
    cc.max_batch = a.t.batch;
    cc.pin_root = a.pin_root;
    cc.root_hint = a.root_hint;
    cc.trained_reversed = a.d.reverse;
    cc.root_loss = a.root_loss;
    cc.freeze_first = !(a.l0_lr > 0.0f);
    cc.first_lr_scale = a.l0_lr > 0.0f ? a.l0_lr : 1.0f;
    cc.root_loss_pinned = a.root_loss_pinned;
    cc.rel_eps = a.rel_eps;
    if (a.n_hidden > 0) {
        cc.n_hidden = a.n_hidden;
        for (int i = 0; i < a.n_hidden; i++) {
            cc.hidden_width[i] = a.hidden[i][0];
            cc.hidden_kernel[i] = a.hidden[i][1];
            cc.hidden_dilation[i] = a.hidden[i][2];
        }
    }
    if (a.init && !a.init_filters && finetune_config(&a, &init, &cc, &err) < 0) goto fail;
    if (nn_connector_create(&conn, &cc, &err) < 0) goto fail;
    const float *st_std = a.init ? init_sc.std : ds.std;
    nn_connector_set_stats(&conn, a.init ? init_sc.mean : ds.mean, st_std);
    if (a.loss_pos) {
        float w[NN_FEAT];
        nn_connector_position_weights(st_std, w);
        for (int ch = 0; ch < 4; ch++) w[ch] *= a.root_weight;
        nn_connector_set_loss_weights(&conn, w);
    }
    if (a.init && !a.init_filters) {
        /* Fine-tuning: every weight from the member, so epoch 0 (what the
         * stage keeps when nothing beats it) is that member as shipped. */
        memcpy(conn.p.params, init.p.params, conn.p.total * sizeof(float));
    } else if (a.stage_ae || a.init) {
        if (nn_connector_from_ae(&conn, &ae, a.t.seed + 1, &err) < 0) goto fail;
    } else {
        nn_connector_init(&conn, a.t.seed + 1);
    }
    to = a.t;
    if (a.conn_epochs) to.epochs = a.conn_epochs;
    if (a.stage_conn && nn_train_connector(&conn, &ds, &to, &log, &err) < 0) goto fail;

    static const int eval_gaps[2] = {15, 30};
    for (int i = 0; i < 2; i++) {
        if (eval_gaps[i] > conn.cfg.max_gap) continue;
        pnb_err e2 = {0};
        if (nn_eval_mpjpe(&conn, &ds, eval_gaps[i], 5, &mp[n_mp], &e2) == 0) n_mp++;
        else if (!a.quiet) fprintf(stderr, "pnbridge train: note: %s\n", e2.msg);
    }
    const float *w0 = nn_params_get(&conn.p, 0);
    near_zero = nn_near_zero_share(w0, conn.p.t[0].size, 1e-3);
    fill_sources(&sc, &conn, &ds, &a.t, a.stage_conn);
    if (fill_sidecar(&sc, &a, &ds, &log, mp, n_mp, near_zero, argc, argv, &err) < 0
        || nn_model_save(paths.pnm, &conn, &sc, &err) < 0
        || nn_write_train_csv(paths.csv, &log, &err) < 0
        || nn_write_loss_svg(paths.loss, &log, &err) < 0
        || nn_write_filters_svg(paths.filters, w0, conn.cfg.m, NN_FEAT, conn.cfg.w0, 16, 1e-3,
                                NULL, &err) < 0)
        goto fail;
    if (measure_gate(&a, &paths, ts, nts, &err) < 0) goto fail;
    summary(&a, &paths, &conn, &ds, &log, mp, n_mp, near_zero);
    rc = PNB_EXIT_OK;
    goto done;
fail:
    if (ps.tty && !a.quiet) fputs("\r\033[K", stderr);
    pnb_cli_fail(CMD, "%s", err.msg);
done:
    nn_train_log_free(&log);
    nn_sidecar_free(&sc);
    nn_sidecar_free(&init_sc);
    nn_connector_free(&conn);
    /* init is one of members (loaded inference-only), not a copy. */
    for (int k = 0; k < n_members; k++) nn_connector_free(&members[k]);
    nn_ae_free(&ae);
    nn_dataset_free(&ds);
    for (int k = 0; k < nts; k++) nn_data_list_free(ts[k].files, ts[k].n_files);
    free(a.data);
    return rc;
}
