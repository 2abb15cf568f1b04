/* pnbridge ensemble: connectors trained apart on one filter bank, joined
 * into one model file whose runtime averages their fills (the members of
 * model/checkpoint.h; model/infer.h, step 3c). */
#include <getopt.h>
#include <math.h>
#include <stdio.h>
#include <string.h>

#include "model/checkpoint.h"
#include "src/cli/commands.h"
#include "src/cli/cli.h"

#define CMD "ensemble"

static const char usage[] =
    "Usage: pnbridge ensemble -o NAME MODEL.pnm MODEL.pnm [MODEL.pnm...]\n"
    "       pnbridge ensemble -o NAME ENSEMBLE.pnm\n"
    "\n"
    "Joins connectors trained apart (pnbridge train --stage connector --init\n"
    "with one model and other seeds) into one model, NAME.pnm and NAME.json.\n"
    "The runtime runs every member on every view of a gap and averages the\n"
    "fills, at the cost of one connector per member.  The members must share\n"
    "the shape, rate, gap range and canvas, the autoencoder's filters and the\n"
    "feature statistics; a model that is an ensemble already adds its members.\n"
    "The sidecar keeps the first member's joint map, statistics, training\n"
    "files and sources, its gate bounds and training skeleton, the command\n"
    "that trained each member, and each one's validation loss.\n"
    "\n"
    "Given one model that is an ensemble, it writes that model again in the\n"
    "current format (its members' filter bank stored once), weights bit for\n"
    "bit and its sidecar kept but for the file's format, size and checksum.\n"
    "\n"
    "Options:\n"
    "  -o, --output NAME  output path without extension, e.g. model/default\n"
    "  -h, --help         show this help\n";

typedef struct ens_state {
    nn_connector c[NN_MODEL_MAX_MEMBERS];
    const nn_connector *cs[NN_MODEL_MAX_MEMBERS];
    int n;
    nn_sidecar first, out;
} ens_state;

/* Adds the members of path (one, or an ensemble's) to s; each must fit
 * beside the first model's (nn_model_member_mismatch), and its sidecar
 * agree with the first's on the joint map and the statistics. */
static int add_model(ens_state *s, const char *path, pnb_err *err)
{
    nn_model_header h;
    if (nn_model_read_header(path, &h, err) < 0) return -1;
    if (s->n + (int)h.members > NN_MODEL_MAX_MEMBERS)
        return pnb_err_set(err, "%s: too many members: %d with this one's %u (at most %d)", path,
                           s->n, h.members, NN_MODEL_MAX_MEMBERS);
    nn_sidecar sc;
    int got = 0;
    if (nn_model_load_members(path, 1, s->c + s->n, NN_MODEL_MAX_MEMBERS - s->n, &got, &sc,
                              err) < 0)
        return -1;
    int first = s->n == 0;
    s->n += got;
    const char *why = NULL;
    for (int k = s->n - got; k < s->n && !first && !why; k++)
        why = nn_model_member_mismatch(&s->c[0], &s->c[k]);
    if (!why && !first && strcmp(sc.joint_map, s->first.joint_map) != 0)
        why = "another joint map";
    else if (!first && (memcmp(sc.mean, s->first.mean, sizeof sc.mean) != 0
                        || memcmp(sc.std, s->first.std, sizeof sc.std) != 0))
        why = "other feature statistics (train it with --init on the same model)";
    if (why) {
        nn_sidecar_free(&sc);
        return pnb_err_set(err, "%s: not a member of the same model as the first: %s", path, why);
    }
    /* Who trained each member, and how well it validated alone. */
    int k0 = s->n - got, rc = 0;
    for (int k = 0; k < got && rc == 0; k++) {
        const char *cmd = sc.n_members == got ? sc.member_command[k]
                          : sc.command              ? sc.command
                                                    : "(unknown)";
        char own[48], name[48];
        snprintf(own, sizeof own, "member%d_connector_val_loss", k);
        snprintf(name, sizeof name, "member%d_connector_val_loss", k0 + k);
        double v = nn_sidecar_metric(&sc, got == 1 ? "connector_val_loss" : own);
        rc = nn_sidecar_add_member(&s->out, cmd, err);
        if (rc == 0 && !isnan(v)) rc = nn_sidecar_set_metric(&s->out, name, v, err);
    }
    if (first && rc == 0) {
        s->first = sc;
        return 0;
    }
    nn_sidecar_free(&sc);
    return rc;
}

/* Writes the ensemble at in again to NAME.pnm in the current format, with
 * its own sidecar (nn_model_save_members rewrites only the header's keys). */
static int rewrite(const char *in, const char *out)
{
    static nn_connector c[NN_MODEL_MAX_MEMBERS];
    const nn_connector *cs[NN_MODEL_MAX_MEMBERS];
    nn_sidecar sc;
    pnb_err err = {0};
    int n = 0, rc = PNB_EXIT_FAIL;
    char path[4200];
    if (nn_model_load_members(in, 1, c, NN_MODEL_MAX_MEMBERS, &n, &sc, &err) < 0) {
        pnb_cli_fail(CMD, "%s", err.msg);
        return PNB_EXIT_FAIL;
    }
    if (n < 2) {
        pnb_err_set(&err, "%s: one connector, not an ensemble: name two models or more", in);
        goto done;
    }
    snprintf(path, sizeof path, "%s.pnm", out);
    for (int k = 0; k < n; k++) cs[k] = &c[k];
    if (nn_model_save_members(path, cs, n, &sc, &err) < 0) goto done;
    printf("%s: %d members, format version %u\n", path, n, NN_MODEL_VERSION_SHARED);
    rc = PNB_EXIT_OK;
done:
    if (rc != PNB_EXIT_OK) pnb_cli_fail(CMD, "%s", err.msg);
    for (int k = 0; k < n; k++) nn_connector_free(&c[k]);
    nn_sidecar_free(&sc);
    return rc;
}

int pnb_cmd_ensemble(int argc, char **argv)
{
    static const struct option opts[] = {
        {"output", required_argument, NULL, 'o'},
        {"help", no_argument, NULL, 'h'},
        {NULL, 0, NULL, 0},
    };
    const char *out = NULL;
    int ch;
    optind = 1;
    opterr = 0;
    while ((ch = getopt_long(argc, argv, "o:h", opts, NULL)) != -1) {
        switch (ch) {
        case 'o': out = optarg; break;
        case 'h': fputs(usage, stdout); return PNB_EXIT_OK;
        default:
            return pnb_cli_usage_error(CMD, usage, "unknown or incomplete option '%s'",
                                       argv[optind - 1]);
        }
    }
    if (!out || !*out) return pnb_cli_usage_error(CMD, usage, "missing -o NAME");
    if (argc - optind < 1)
        return pnb_cli_usage_error(CMD, usage, "needs two models or more, or one ensemble");
    if (argc - optind == 1) return rewrite(argv[optind], out);

    static ens_state s; /* eight connectors' worth of structs: not on the stack */
    memset(&s, 0, sizeof s);
    nn_sidecar_init(&s.first);
    nn_sidecar_init(&s.out);
    pnb_err err = {0};
    int rc = PNB_EXIT_FAIL;
    for (int i = optind; i < argc; i++)
        if (add_model(&s, argv[i], &err) < 0) goto done;

    /* The sidecar: the first member's map, statistics and data; this
     * command; the members' commands and losses. */
    snprintf(s.out.joint_map, sizeof s.out.joint_map, "%s", s.first.joint_map);
    memcpy(s.out.mean, s.first.mean, sizeof s.out.mean);
    memcpy(s.out.std, s.first.std, sizeof s.out.std);
    for (int i = 0; i < s.first.n_data; i++)
        if (nn_sidecar_add_data(&s.out, s.first.data[i], &err) < 0) goto done;
    /* The gate's bounds and the training skeleton depend on the filters,
     * the statistics and the training data, which every member shares
     * with the first, so the first's hold for the ensemble; so do its
     * sources. */
    s.out.has_gate = s.first.has_gate;
    s.out.gate = s.first.gate;
    s.out.has_skeleton = s.first.has_skeleton;
    s.out.skeleton = s.first.skeleton;
    s.out.learnt = s.first.learnt;
    s.out.n_sources = s.first.n_sources;
    memcpy(s.out.source, s.first.source, sizeof s.out.source);
    const char *cmd[2 + NN_MODEL_MAX_MEMBERS * 2 + 8];
    if (argc + 1 > (int)PNB_ARRAY_LEN(cmd)) {
        pnb_err_set(&err, "too many arguments");
        goto done;
    }
    cmd[0] = "pnbridge";
    for (int i = 0; i < argc; i++) cmd[i + 1] = argv[i];
    if (nn_sidecar_set_command(&s.out, argc + 1, cmd, &err) < 0) goto done;
    char path[4200];
    snprintf(path, sizeof path, "%s.pnm", out);
    for (int k = 0; k < s.n; k++) s.cs[k] = &s.c[k];
    if (nn_model_save_members(path, s.cs, s.n, &s.out, &err) < 0) goto done;
    printf("%s: %d members\n", path, s.n);
    rc = PNB_EXIT_OK;
done:
    if (rc != PNB_EXIT_OK) pnb_cli_fail(CMD, "%s", err.msg);
    for (int k = 0; k < s.n; k++) nn_connector_free(&s.c[k]);
    nn_sidecar_free(&s.first);
    nn_sidecar_free(&s.out);
    return rc;
}
