/* pnbridge play: an Axis Neuron stand-in.  A TCP server that broadcasts a
 * BVH file (or several, one avatar each), or replays a raw capture, in real
 * time.  The options and the messages are here; the stream is net/player.c.
 */
#include <getopt.h>
#include <stdio.h>
#include <string.h>

#include "net/player.h"
#include "src/axis/axis.h"
#include "src/cli/cli.h"
#include "src/cli/commands.h"

static const char usage[] =
    "Usage: pnbridge play [OPTIONS] FILE.bvh\n"
    "       pnbridge play [OPTIONS] --raw CAPTURE.bin\n"
    "\n"
    "Streams FILE.bvh in real time like Axis Neuron's BVH broadcast: a TCP server\n"
    "that sends every frame to every connected client, whether or not anyone is\n"
    "connected (a client joins the take where it is).  The file must have the\n"
    "Perception Neuron skeleton with a wire layout (180 or 354 values).  It plays\n"
    "at the file's true rate (Frame Time 0.008 is 120 fps) and, without --loop,\n"
    "closes the clients and exits 0 after the last frame.\n"
    "\n"
    "Options:\n"
    "  --bind HOST          address to listen on (default 127.0.0.1)\n"
    "  --port N             TCP port, 0 for any free one (default 7001)\n"
    "  --format F           text, binary or binary-old (default text)\n"
    "  --loop               start again at the end, for ever\n"
    "  --speed X            play X times as fast, 0.01 to 100 (default 1)\n"
    "  --rate FPS           play at FPS instead of the file's rate (needed when\n"
    "                       Frame Time is 0); --speed applies on top\n"
    "  --avatar NAME        avatar name, at most 31 bytes, no spaces; give it once\n"
    "                       per file with --multi (default AvatarNN, NN = index)\n"
    "  --index N            avatar index of the first file (default 0); further\n"
    "                       files get N+1, N+2, ...\n"
    "  --displacement M     auto: send the file's channels as they are;\n"
    "                       on: every bone gets a position (the file's, else its\n"
    "                       OFFSET), 180 values become 354;\n"
    "                       off: only the root keeps its position, 354 become 180\n"
    "  --reference          put 6 reference values in front of each frame: the\n"
    "                       root's position (cm) and rotation (deg), as sent, of\n"
    "                       the file's first frame (WithReference = 1)\n"
    "  --multi FILE2        one more avatar from FILE2 (repeatable, same rate):\n"
    "                       each tick sends one frame per avatar, each in a write\n"
    "                       of its own, spread evenly over the tick; a shorter\n"
    "                       file holds its last frame until the longest one ends\n"
    "  --raw CAPTURE.bin    replay the bytes of a `record --raw` capture with\n"
    "                       their original timing (scaled by --speed) instead of\n"
    "                       a BVH; --loop repeats it\n"
    "  --decimals N         text: decimals per value, 0 to 9 (default: as many as\n"
    "                       the file's values need to read back exactly, at most 9)\n"
    "  --timer T            auto, timerfd or uv: the wakeup clock (default auto)\n"
    "  --verbose            log one line per event to stderr\n"
    "  -h, --help           show this help\n"
    "\n"
    "A client that cannot keep up never delays the others: it has one write in\n"
    "flight and up to 1 MiB queued; beyond that its oldest whole frames are\n"
    "dropped (a raw replay closes it instead, since it cannot cut frames).\n"
    "SIGINT or SIGTERM stops the stream and exits 0.\n";

/* A name every format can carry: text frames split on whitespace and end
 * at "||", so neither may appear, nor may the name start with '|'. */
static int valid_avatar_name(const char *s)
{
    size_t n = strlen(s);
    if (n == 0 || n >= PNB_AXIS_NAME_MAX || s[0] == '|') return 0;
    for (size_t i = 0; i < n; i++)
        if ((unsigned char)s[i] <= ' ' || (unsigned char)s[i] == 127) return 0;
    return 1;
}

/* Parses argv into o; returns -1 when it printed --help (exit 0), 0 on
 * success, or PNB_EXIT_USAGE after printing the usage error. */
static int parse_args(int argc, char **argv, net_play_opts *o)
{
    static const struct option opts[] = {
        {"bind", required_argument, NULL, 'b'},
        {"port", required_argument, NULL, 'p'},
        {"format", required_argument, NULL, 'f'},
        {"loop", no_argument, NULL, 'l'},
        {"speed", required_argument, NULL, 's'},
        {"rate", required_argument, NULL, 'r'},
        {"avatar", required_argument, NULL, 'a'},
        {"index", required_argument, NULL, 'i'},
        {"displacement", required_argument, NULL, 'd'},
        {"reference", no_argument, NULL, 'R'},
        {"multi", required_argument, NULL, 'm'},
        {"raw", required_argument, NULL, 'w'},
        {"decimals", required_argument, NULL, 'g'},
        {"timer", required_argument, NULL, 't'},
        {"verbose", no_argument, NULL, 'v'},
        {"help", no_argument, NULL, 'h'},
        {NULL, 0, NULL, 0},
    };
    int c;
    long v;
    o->files[o->nfiles++] = NULL; /* slot 0: the positional FILE */
    while ((c = getopt_long(argc, argv, "h", opts, NULL)) != -1) {
        switch (c) {
        case 'b': o->host = optarg; break;
        case 'p':
            if (pnb_parse_int(optarg, 0, 65535, &v) != 0)
                return pnb_cli_usage_error("play", usage, "--port must be 0 to 65535, not '%s'",
                                           optarg);
            o->port = (int)v;
            break;
        case 'f':
            v = pnb_axis_format_from_name(optarg);
            if (v < 0)
                return pnb_cli_usage_error("play", usage,
                                           "--format must be text, binary or binary-old, "
                                           "not '%s'", optarg);
            o->format = (pnb_axis_format)v;
            break;
        case 'l': o->looping = 1; break;
        case 's':
            if (pnb_parse_double(optarg, 0.01, 100, &o->speed) != 0)
                return pnb_cli_usage_error("play", usage,
                                           "--speed must be 0.01 to 100, not '%s'", optarg);
            break;
        case 'r':
            if (pnb_parse_double(optarg, 0.1, 10000, &o->rate) != 0)
                return pnb_cli_usage_error("play", usage,
                                           "--rate must be 0.1 to 10000 fps, not '%s'", optarg);
            break;
        case 'a':
            if (!valid_avatar_name(optarg))
                return pnb_cli_usage_error("play", usage,
                                           "--avatar must be 1 to 31 bytes without spaces "
                                           "or a leading '|', not '%s'", optarg);
            if (o->nnames == NET_PLAY_MAX_AVATARS)
                return pnb_cli_usage_error("play", usage, "at most %d --avatar names",
                                           NET_PLAY_MAX_AVATARS);
            o->names[o->nnames++] = optarg;
            break;
        case 'i':
            if (pnb_parse_int(optarg, 0, 1000000, &o->index) != 0)
                return pnb_cli_usage_error("play", usage,
                                           "--index must be 0 to 1000000, not '%s'", optarg);
            break;
        case 'd':
            if (strcmp(optarg, "auto") == 0) o->disp = NET_PLAY_DISP_AUTO;
            else if (strcmp(optarg, "on") == 0) o->disp = NET_PLAY_DISP_ON;
            else if (strcmp(optarg, "off") == 0) o->disp = NET_PLAY_DISP_OFF;
            else return pnb_cli_usage_error("play", usage,
                                            "--displacement must be auto, on or off, not '%s'",
                                            optarg);
            break;
        case 'R': o->with_ref = 1; break;
        case 'm':
            if (o->nfiles == NET_PLAY_MAX_AVATARS)
                return pnb_cli_usage_error("play", usage, "at most %d avatars", NET_PLAY_MAX_AVATARS);
            o->files[o->nfiles++] = optarg;
            break;
        case 'w': o->raw = optarg; break;
        case 'g':
            if (pnb_parse_int(optarg, 0, PNB_AXIS_MAX_DECIMALS, &v) != 0)
                return pnb_cli_usage_error("play", usage, "--decimals must be 0 to %d, not '%s'",
                                           PNB_AXIS_MAX_DECIMALS, optarg);
            o->decimals = (int)v;
            o->has_decimals = 1;
            break;
        case 't':
            if (strcmp(optarg, "auto") == 0) o->timer = NET_PLAY_TIMER_AUTO;
            else if (strcmp(optarg, "timerfd") == 0) o->timer = NET_PLAY_TIMER_TIMERFD;
            else if (strcmp(optarg, "uv") == 0) o->timer = NET_PLAY_TIMER_UV;
            else return pnb_cli_usage_error("play", usage,
                                            "--timer must be auto, timerfd or uv, not '%s'",
                                            optarg);
            break;
        case 'v': o->verbose = 1; break;
        case 'h': fputs(usage, stdout); return -1;
        default:
            return pnb_cli_usage_error("play", usage, "unknown or incomplete option '%s'",
                                       argv[optind - 1]);
        }
    }
    if (o->raw) {
        if (optind != argc)
            return pnb_cli_usage_error("play", usage, "--raw takes no FILE.bvh");
        if (o->nfiles > 1 || o->nnames || o->with_ref || o->disp != NET_PLAY_DISP_AUTO || o->rate > 0 ||
            o->format != PNB_AXIS_TEXT || o->has_decimals || o->index)
            return pnb_cli_usage_error("play", usage,
                                       "--raw replays bytes as they are: it takes no --multi, "
                                       "--avatar, --index, --format, --displacement, "
                                       "--reference, --rate or --decimals");
        o->nfiles = 0;
        return 0;
    }
    if (optind + 1 != argc)
        return pnb_cli_usage_error("play", usage, optind == argc ? "missing FILE.bvh"
                                                                 : "expected one FILE.bvh");
    o->files[0] = argv[optind];
    if (o->nnames > o->nfiles)
        return pnb_cli_usage_error("play", usage, "%d --avatar names for %d files", o->nnames,
                                   o->nfiles);
    for (int i = 0; i < o->nnames; i++)
        for (int j = 0; j < i; j++)
            if (strcmp(o->names[i], o->names[j]) == 0)
                return pnb_cli_usage_error("play", usage, "avatar name '%s' given twice",
                                           o->names[i]);
    return 0;
}

/* Loads the files into p's avatars and sizes the tick buffer. */

int pnb_cmd_play(int argc, char **argv)
{
    net_play_opts o;
    memset(&o, 0, sizeof o);
    o.host = "127.0.0.1";
    o.port = 7001;
    o.speed = 1;
    o.format = PNB_AXIS_TEXT;
    int rc = parse_args(argc, argv, &o);
    if (rc < 0) return PNB_EXIT_OK;
    if (rc != 0) return rc;
    pnb_err err = {0};
    rc = net_play(&o, &err);
    if (rc == -1) return pnb_cli_fail("play", "%s", err.msg);
    return rc == 0 ? PNB_EXIT_OK : PNB_EXIT_FAIL;
}
