/* pnbridge record: connect to the Axis stream and record it to a BVH file
 * that survives a crash.  The options and the checks before anything is
 * written are here; the recording is net/recclient.c.
 */
#include <getopt.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "net/recclient.h"
#include "src/axis/axis.h"
#include "src/base/natsurl.h"
#include "src/bvh/bvh.h"
#include "src/bvh/skeleton.h"
#include "src/cli/cli.h"
#include "src/cli/commands.h"
#include "src/splice/recorder.h"

static const char usage[] =
    "Usage: pnbridge record [--upstream HOST:PORT] -o OUT.bvh [OPTIONS]\n"
    "\n"
    "Records the Axis Neuron stream to a BVH file that stays readable if the\n"
    "recorder is killed: frames reach the file at most ~100 ms after they\n"
    "arrive.  The format (text or binary) and the layout (180, 186, 354 or\n"
    "360 values) are detected from the data; the 6 reference values of a\n"
    "stream \"with reference\" are left out of the BVH.  The file is created\n"
    "at the first frame, so even a kill in the first second keeps all but\n"
    "the last ~100 ms.  The wire carries no rate: the header starts at 60 fps\n"
    "(or an early estimate), and the rate measured over the first 0.5 s,\n"
    "snapped to the standard rate it matches, is then written in its place.\n"
    "A dropped upstream is reconnected and the recording goes on in the same\n"
    "file; OUT.json beside it lists the gaps, the format, layout, rate and\n"
    "avatar.\n"
    "Ctrl-C (SIGINT) or SIGTERM finishes the file cleanly.\n"
    "\n"
    "Options:\n"
    "  --upstream HOST:PORT  the Axis BVH stream (default 127.0.0.1:7001), or\n"
    "                        nats://[USER:PASS@|TOKEN@]HOST:PORT[/PREFIX]: a bridge's\n"
    "                        --publish (tls:// for TLS)\n"
    "  --nats-creds FILE     NATS credentials for a nats:// upstream\n"
    "  -o, --output OUT.bvh  the recording (required; never replaced without\n"
    "                        --force, nor is OUT.json)\n"
    "  --skeleton NAME|FILE  the hierarchy written: pn (default), axis-studio,\n"
    "                        or a 59-bone FILE.bvh for its offsets and rotation\n"
    "                        order; the channels always follow the stream\n"
    "  --duration S          stop after S seconds of motion (S x rate frames,\n"
    "                        at the measured rate)\n"
    "  --avatar NAME         record only this avatar (default: the first seen)\n"
    "  --rate FPS            the stream's rate, instead of measuring it\n"
    "  --raw OUT.bin         also save the exact bytes received, with arrival\n"
    "                        times (replay with pnbridge play --raw)\n"
    "  --sync                fdatasync after every flush (power-loss safety)\n"
    "  --force               replace existing output files\n"
    "  -q, --quiet           print errors only\n"
    "  -h, --help            show this help\n"
    "\n"
    "Exit status: 0 when the recording was finished cleanly, 1 on failure\n"
    "(also when no frame ever arrived), 2 on a usage error.\n";

/* The options as parsed, and what they name. */
typedef struct rec_args {
    net_rec_opts o;
    char host[256];
    char shown[PNB_NATS_URL_MAX];  /* a nats:// upstream without its password */
    pnb_skeleton base;
} rec_args;

/* The base hierarchy: a built-in name, or a 59-bone BVH file.  Returns 0, or
 * the usage error's exit code after printing it. */
static int load_base(rec_args *c)
{
    pnb_err err = {0};
    int which = pnb_builtin_from_name(c->o.skeleton);
    if (which >= 0) {
        if (pnb_skeleton_builtin(&c->base, (pnb_builtin)which, PNB_LAYOUT_NODISP, &err) != 0)
            return pnb_cli_fail("record", "%s", err.msg);
        return 0;
    }
    pnb_motion m;
    pnb_bvh_opts bo = {.lenient = 1, .warning = {0}};
    if (pnb_bvh_read(c->o.skeleton, &m, &bo, &err) != 0)
        return pnb_cli_usage_error("record", usage,
                                   "--skeleton '%s' is neither pn, axis-studio nor a readable "
                                   "BVH (%s)", c->o.skeleton, err.msg);
    c->base = m.skel;
    memset(&m.skel, 0, sizeof m.skel);
    pnb_motion_free(&m);
    if (c->base.njoints != 59) {
        int n = c->base.njoints;
        pnb_skeleton_free(&c->base);
        return pnb_cli_usage_error("record", usage,
                                   "--skeleton %s has %d joints; the Axis stream carries 59",
                                   c->o.skeleton, n);
    }
    return 0;
}

static int refuse_existing(const char *path, int force)
{
    if (!force && path && access(path, F_OK) == 0)
        return pnb_cli_fail("record", "%s exists (use --force to replace it)", path);
    return 0;
}

static int parse_args(rec_args *c, int argc, char **argv)
{
    static const struct option opts[] = {
        {"upstream", required_argument, NULL, 'U'},
        {"nats-creds", required_argument, NULL, 'N'},
        {"output", required_argument, NULL, 'o'},
        {"skeleton", required_argument, NULL, 's'},
        {"duration", required_argument, NULL, 'd'},
        {"avatar", required_argument, NULL, 'a'},
        {"rate", required_argument, NULL, 'r'},
        {"raw", required_argument, NULL, 'R'},
        {"sync", no_argument, NULL, 'y'},
        {"force", no_argument, NULL, 'f'},
        {"quiet", no_argument, NULL, 'q'},
        {"help", no_argument, NULL, 'h'},
        {NULL, 0, NULL, 0},
    };
    int ch;
    while ((ch = getopt_long(argc, argv, ":o:qh", opts, NULL)) != -1) {
        switch (ch) {
        case 'U': c->o.upstream = optarg; break;
        case 'N': c->o.nats_creds = optarg; break;
        case 'o': c->o.out_path = optarg; break;
        case 's': c->o.skeleton = optarg; break;
        case 'd':
            if (pnb_parse_double(optarg, 1e-3, 1e7, &c->o.duration_s) != 0)
                return pnb_cli_usage_error("record", usage,
                                           "bad --duration '%s' (seconds, 0.001 or more)",
                                           optarg);
            break;
        case 'a':
            if (!*optarg || strlen(optarg) >= PNB_AXIS_NAME_MAX)
                return pnb_cli_usage_error("record", usage,
                                           "bad --avatar '%s' (1 to %d bytes)", optarg,
                                           PNB_AXIS_NAME_MAX - 1);
            c->o.avatar = optarg;
            break;
        case 'r':
            if (pnb_parse_double(optarg, 1, 10000, &c->o.rate) != 0)
                return pnb_cli_usage_error("record", usage, "bad --rate '%s' (1 to 10000 fps)",
                                           optarg);
            break;
        case 'R': c->o.raw_path = optarg; break;
        case 'y': c->o.sync = 1; break;
        case 'f': c->o.force = 1; break;
        case 'q': c->o.quiet = 1; break;
        case 'h': fputs(usage, stdout); return -1;
        case ':':
            return pnb_cli_usage_error("record", usage, "option '%s' needs a value",
                                       argv[optind - 1]);
        default:
            return pnb_cli_usage_error("record", usage, "unknown option '%s'",
                                       argv[optind - 1]);
        }
    }
    if (optind != argc)
        return pnb_cli_usage_error("record", usage, "unexpected argument '%s'", argv[optind]);
    if (pnb_nats_url_is(c->o.upstream)) {
        pnb_nats_url u;
        pnb_err err = {0};
        if (pnb_nats_url_parse("--upstream", c->o.upstream, &u, &err) != 0)
            return pnb_cli_usage_error("record", usage, "%s", err.msg);
        pnb_nats_url_display(&u, c->shown, sizeof c->shown);
        c->o.nats_url = c->o.upstream;
        c->o.upstream = c->shown;
    } else if (pnb_parse_hostport(c->o.upstream, c->host, sizeof c->host, &c->o.port) != 0)
        return pnb_cli_usage_error("record", usage, "bad --upstream '%s' (expected HOST:PORT)",
                                   c->o.upstream);
    if (!c->o.out_path || !*c->o.out_path)
        return pnb_cli_usage_error("record", usage, "missing -o OUT.bvh");
    if (c->o.raw_path && (!*c->o.raw_path || strcmp(c->o.raw_path, c->o.out_path) == 0))
        return pnb_cli_usage_error("record", usage, "--raw needs a file other than the output");
    return 0;
}

/* Refuses to replace a file without --force, before anything is written. */
static int check_outputs(const rec_args *c)
{
    char sidecar[4096];
    if (pnb_recorder_sidecar_for(c->o.out_path, sidecar, sizeof sidecar) != 0)
        return pnb_cli_fail("record", "output path too long");
    if (refuse_existing(c->o.out_path, c->o.force) || refuse_existing(sidecar, c->o.force) ||
        refuse_existing(c->o.raw_path, c->o.force))
        return PNB_EXIT_FAIL;
    return 0;
}

int pnb_cmd_record(int argc, char **argv)
{
    rec_args *c = calloc(1, sizeof *c);
    if (!c) return pnb_cli_fail("record", "out of memory");
    c->o.upstream = "127.0.0.1:7001";
    c->o.skeleton = "pn";
    int rc = parse_args(c, argc, argv);
    if (rc == 0) rc = load_base(c);
    if (rc == 0) rc = check_outputs(c);
    if (rc == 0) {
        pnb_err err = {0};
        c->o.host = c->host;
        c->o.base = &c->base;
        c->o.status_line = isatty(STDERR_FILENO);
        rc = net_record(&c->o, &err);
        rc = rc == -1 ? pnb_cli_fail("record", "%s", err.msg) : rc ? PNB_EXIT_FAIL : PNB_EXIT_OK;
    }
    pnb_skeleton_free(&c->base);
    free(c);
    return rc < 0 ? PNB_EXIT_OK : rc;
}
