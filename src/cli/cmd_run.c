/* pnbridge run: the bridge daemon's command line. */
#include <getopt.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "src/cli/commands.h"
#include "model/runtime_api.h"
#include "net/daemon.h"
#include "src/cli/cli.h"
#include "src/base/config.h"

static const char usage[] =
    "Usage: pnbridge run [OPTIONS]\n"
    "\n"
    "Connects to Axis Neuron's BVH broadcast, keeps the last seconds in a ring\n"
    "buffer, and serves the stream to any number of clients, which connect to\n"
    "pnbridge exactly as they would to Axis Neuron.\n"
    "\n"
    "Options (the command line wins over --config):\n"
    "  --upstream HOST:PORT     Axis Neuron's BVH port (default 127.0.0.1:7001);\n"
    "                           udp://HOST:PORT takes its UDP broadcast there;\n"
    "                           nats://HOST:PORT[/PREFIX] another bridge's --publish\n"
    "  --listen KIND:HOST:PORT  a downstream listener, KIND text or binary;\n"
    "                           repeatable; 'off' for none (default\n"
    "                           text:0.0.0.0:7002 and binary:0.0.0.0:7003)\n"
    "  --send udp:HOST:PORT[:binary|text]\n"
    "                           also send each output frame as a UDP datagram\n"
    "                           there (default text); repeatable\n"
    "  --osc HOST:PORT[@HZ]     also send each output frame as OSC bundles over\n"
    "                           UDP there (README \"OSC out\"); repeatable; @HZ\n"
    "                           caps this destination's rate\n"
    "  --osc-rate HZ            at most HZ frames a second per avatar to each OSC\n"
    "                           destination without @HZ, the others dropped\n"
    "                           (default 0: all)\n"
    "  --osc-format euler|quat  bone rotations as the frame's Euler angles in its\n"
    "                           channel order (default) or as w, x, y, z\n"
    "  --osc-datagram BYTES     the largest OSC datagram; a frame is split into\n"
    "                           more bundles beyond it (512 to 65507, default 1472)\n"
    "  --publish nats://[USER:PASS@|TOKEN@]HOST:PORT[/PREFIX]\n"
    "                           publish to NATS: frames on PREFIX.AVATAR.frames,\n"
    "                           events on PREFIX.AVATAR.events, status on\n"
    "                           PREFIX.status (prefix pnbridge; tls:// for TLS)\n"
    "  --nats-creds FILE        NATS credentials (a .creds file) for --publish and\n"
    "                           a nats:// upstream\n"
    "  --control HOST:PORT|off  the JSON control channel (default 127.0.0.1:7010)\n"
    "  --control-token TOKEN    require {\"cmd\":\"auth\",\"token\":...} first; needed\n"
    "                           for a control channel off loopback\n"
    "  --control-token-file FILE  the token from FILE's first line, so that it is\n"
    "                           not on the command line (keep FILE mode 600)\n"
    "  --http HOST:PORT|off     /status, /metrics and the viewer (default\n"
    "                           127.0.0.1:7080)\n"
    "  --http-allow-host NAME   also serve HTTP to this Host name (say the\n"
    "                           machine's DNS name); repeatable.  Others are\n"
    "                           refused, against DNS rebinding\n"
    "  --ring-seconds S         history kept per avatar (default 10)\n"
    "  --max-clients N          connections per listener (default 1024)\n"
    "  --max-clients-per-ip N   of those from one address (default 256, 0: no cap)\n"
    "  --record-dir DIR         where control-channel recordings go (default .)\n"
    "  --log-level LEVEL        error, warn (default), info or debug\n"
    "\n"
    "Splicing (DESIGN.md section 6):\n"
    "  --model M.pnm|none       the connector (default model/default.pnm, also\n"
    "                           found next to the executable); none: passthrough\n"
    "  --library DIR            the kata library with its index.json (default\n"
    "                           recordings/kata)\n"
    "  --gap-ms MS              transition into a clip (default 500, 20 to 1000)\n"
    "  --blend-ms MS            blend back to live (default 500)\n"
    "  --lookahead-ms MS        delay the output by MS (0 to 2000, default 0) so that\n"
    "                           returns to live are made by the connector too\n"
    "  --hold-ms MS             while upstream is silent, send the last pose (or the\n"
    "                           clip playing) until MS after the avatar's last frame,\n"
    "                           then nothing until it is back (0 to 60000, default 1000)\n"
    "  --avatar-expire-ms MS    forget an avatar silent this long, freeing its place\n"
    "                           for a new one (default 5000; 0 never)\n"
    "  --connector-nice N       the nice value the connector computes a transition at,\n"
    "                           -20 to 0 (default 0: the bridge's own); below 0 it\n"
    "                           needs CAP_SYS_NICE or a RLIMIT_NICE that allows it,\n"
    "                           else it runs at the bridge's own and the log says so\n"
    "  --transition-start ready|tick\n"
    "                           ready (default): a transition's first frame goes\n"
    "                           out as soon as the connector is done, and the next\n"
    "                           input frame sends nothing in its place; tick: it\n"
    "                           waits for the next input frame\n"
    "  --reverse auto|on|off    the connector also fills the window played\n"
    "                           backwards and averages (auto, the default: when\n"
    "                           the model was trained with --reverse, as the\n"
    "                           shipped one is)\n"
    "  --mirror auto|on|off     the connector also fills the mirror image of the\n"
    "                           window and averages (auto, the default: when\n"
    "                           reverse averaging is off); both on: four views,\n"
    "                           better transitions, twice the connector's time\n"
    "  --gate on|off            on (the default): keep the network's fill only\n"
    "                           as far as the motion is like its training data,\n"
    "                           cubic Hermite beyond (model/README.md, \"The\n"
    "                           gate\"); off: the network's fill whole\n"
    "  --arm SEGMENT            detect this segment live; repeatable\n"
    "  --schedule SECONDS:SEGMENT[@AVATAR]\n"
    "                           cue at a time after the first frame; repeatable\n"
    "  --schedule-repeat S      start the schedule over every S seconds\n"
    "  --config FILE.json       settings from a JSON file (same keys, with _)\n"
    "  --print-config           print the effective settings as JSON and exit\n"
    "  -h, --help               show this help\n";

enum {
    OPT_CONFIG = 256, OPT_PRINT, OPT_MODEL, OPT_LIBRARY, OPT_GAP, OPT_BLEND, OPT_LOOKAHEAD,
    OPT_HOLD, OPT_NICE, OPT_START, OPT_ARM, OPT_SCHEDULE, OPT_REPEAT, OPT_MIRROR, OPT_REVERSE, OPT_SEND,
    OPT_OSC, OPT_OSC_RATE, OPT_OSC_FORMAT, OPT_OSC_DATAGRAM, OPT_GATE, OPT_ALLOW_HOST,
    OPT_EXPIRE, OPT_PUBLISH, OPT_CREDS, OPT_TOKEN_FILE, OPT_PER_IP
};

static const struct option opts[] = {
    {"upstream", required_argument, NULL, 'u'},
    {"listen", required_argument, NULL, 'l'},
    {"send", required_argument, NULL, OPT_SEND},
    {"osc", required_argument, NULL, OPT_OSC},
    {"osc-rate", required_argument, NULL, OPT_OSC_RATE},
    {"osc-format", required_argument, NULL, OPT_OSC_FORMAT},
    {"osc-datagram", required_argument, NULL, OPT_OSC_DATAGRAM},
    {"publish", required_argument, NULL, OPT_PUBLISH},
    {"nats-creds", required_argument, NULL, OPT_CREDS},
    {"control", required_argument, NULL, 'c'},
    {"control-token", required_argument, NULL, 't'},
    {"control-token-file", required_argument, NULL, OPT_TOKEN_FILE},
    {"max-clients-per-ip", required_argument, NULL, OPT_PER_IP},
    {"http", required_argument, NULL, 'H'},
    {"http-allow-host", required_argument, NULL, OPT_ALLOW_HOST},
    {"ring-seconds", required_argument, NULL, 'r'},
    {"max-clients", required_argument, NULL, 'm'},
    {"record-dir", required_argument, NULL, 'd'},
    {"log-level", required_argument, NULL, 'L'},
    {"config", required_argument, NULL, OPT_CONFIG},
    {"print-config", no_argument, NULL, OPT_PRINT},
    {"model", required_argument, NULL, OPT_MODEL},
    {"library", required_argument, NULL, OPT_LIBRARY},
    {"gap-ms", required_argument, NULL, OPT_GAP},
    {"blend-ms", required_argument, NULL, OPT_BLEND},
    {"lookahead-ms", required_argument, NULL, OPT_LOOKAHEAD},
    {"hold-ms", required_argument, NULL, OPT_HOLD},
    {"avatar-expire-ms", required_argument, NULL, OPT_EXPIRE},
    {"connector-nice", required_argument, NULL, OPT_NICE},
    {"transition-start", required_argument, NULL, OPT_START},
    {"mirror", required_argument, NULL, OPT_MIRROR},
    {"reverse", required_argument, NULL, OPT_REVERSE},
    {"gate", required_argument, NULL, OPT_GATE},
    {"arm", required_argument, NULL, OPT_ARM},
    {"schedule", required_argument, NULL, OPT_SCHEDULE},
    {"schedule-repeat", required_argument, NULL, OPT_REPEAT},
    {"help", no_argument, NULL, 'h'},
    {NULL, 0, NULL, 0},
};

static const char *key_for(int c)
{
    switch (c) {
    case 'u': return "upstream";
    case 'l': return "listen";
    case OPT_SEND: return "send";
    case OPT_OSC: return "osc";
    case OPT_OSC_RATE: return "osc_rate";
    case OPT_OSC_FORMAT: return "osc_format";
    case OPT_OSC_DATAGRAM: return "osc_datagram";
    case OPT_PUBLISH: return "publish";
    case OPT_CREDS: return "nats_creds";
    case 'c': return "control";
    case 't': return "control_token";
    case OPT_TOKEN_FILE: return "control_token_file";
    case OPT_PER_IP: return "max_clients_per_ip";
    case 'H': return "http";
    case OPT_ALLOW_HOST: return "http_allow_host";
    case 'r': return "ring_seconds";
    case 'm': return "max_clients";
    case 'd': return "record_dir";
    case 'L': return "log_level";
    case OPT_MODEL: return "model";
    case OPT_LIBRARY: return "library";
    case OPT_GAP: return "gap_ms";
    case OPT_BLEND: return "blend_ms";
    case OPT_LOOKAHEAD: return "lookahead_ms";
    case OPT_HOLD: return "hold_ms";
    case OPT_EXPIRE: return "avatar_expire_ms";
    case OPT_NICE: return "connector_nice";
    case OPT_START: return "transition_start";
    case OPT_MIRROR: return "mirror";
    case OPT_REVERSE: return "reverse";
    case OPT_GATE: return "gate";
    case OPT_ARM: return "arm";
    case OPT_SCHEDULE: return "schedule";
    case OPT_REPEAT: return "schedule_repeat";
    default: return NULL;
    }
}

/* One startup line on stderr, whatever the log level, naming every port
 * (the bound ones, so that a listener on port 0 can be found). */
static void on_ready(void *user, net_bridge *b)
{
    const pnb_config *cfg = user;
    char line[2048];
    size_t n = 0;
    n += (size_t)snprintf(line + n, sizeof line - n, "run: upstream %s:%d;", cfg->upstream.host,
                          cfg->upstream.port);
    for (int i = 0; i < cfg->nlisten && n < sizeof line; i++)
        n += (size_t)snprintf(line + n, sizeof line - n, " %s on %s:%u;",
                              cfg->listen[i].kind == PNB_LISTEN_TEXT ? "text" : "binary",
                              cfg->listen[i].host, (unsigned)net_bridge_listen_port(b, i));
    if (n < sizeof line)
        n += (size_t)snprintf(line + n, sizeof line - n, " control %s%s%.0d; http %s%s%.0d",
                              cfg->control.enabled ? cfg->control.host : "off",
                              cfg->control.enabled ? ":" : "",
                              cfg->control.enabled ? cfg->control.port : 0,
                              cfg->http.enabled ? cfg->http.host : "off",
                              cfg->http.enabled ? ":" : "", cfg->http.enabled ? cfg->http.port : 0);
    fprintf(stderr, "%s\n", line);
}

int pnb_cmd_run(int argc, char **argv)
{
    pnb_config cfg;
    pnb_err err = {0};
    const char *config_path = NULL;
    int print = 0, c;
    pnb_config_defaults(&cfg);

    /* First pass: --help, --config and the option syntax. */
    while ((c = getopt_long(argc, argv, "h", opts, NULL)) != -1) {
        if (c == 'h') {
            fputs(usage, stdout);
            return PNB_EXIT_OK;
        }
        if (c == OPT_CONFIG) config_path = optarg;
        else if (c == OPT_PRINT) print = 1;
        else if (c == '?' || c == ':')
            return pnb_cli_usage_error("run", usage, "unknown or incomplete option '%s'",
                                       argv[optind - 1]);
    }
    if (optind != argc)
        return pnb_cli_usage_error("run", usage, "unexpected argument '%s'", argv[optind]);
    if (config_path && pnb_config_load_file(&cfg, config_path, &err) != 0)
        return pnb_cli_usage_error("run", NULL, "%s", err.msg);

    /* Second pass: the options, over the file. */
    optind = 1;
    while ((c = getopt_long(argc, argv, "h", opts, NULL)) != -1) {
        const char *key = key_for(c);
        if (key && pnb_config_set(&cfg, key, optarg, &err) != 0)
            return pnb_cli_usage_error("run", NULL, "%s", err.msg);
    }
    if (pnb_config_validate(&cfg, &err) != 0)
        return pnb_cli_usage_error("run", NULL, "%s", err.msg);
    if (cfg.control_token_file[0] && cfg.control_token_file_shared)
        fprintf(stderr,
                "pnbridge run: warning: %s, which holds the control token, is readable by "
                "others (chmod 600 it)\n",
                cfg.control_token_file);
    if (print) {
        char *json = pnb_config_to_json(&cfg);
        if (!json) return pnb_cli_fail("run", "out of memory");
        puts(json);
        free(json);
        return PNB_EXIT_OK;
    }
    net_daemon_hooks hooks = {.user = &cfg, .connector = &nn_connector_api, .on_ready = on_ready};
    if (net_daemon_run(&cfg, &hooks, &err) != 0) return pnb_cli_fail("run", "%s", err.msg);
    return PNB_EXIT_OK;
}
