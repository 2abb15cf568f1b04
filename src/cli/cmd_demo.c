/* pnbridge demo: the whole chain in one command.  An Axis Neuron stand-in
 * (`pnbridge play`, a child process) plays the shipped performance, the
 * bridge splices with the shipped model and kata library on a schedule,
 * the viewer is served, and what the clients receive is recorded. */
#include <cjson/cJSON.h>
#include <errno.h>
#include <getopt.h>
#include <math.h>
#include <signal.h>
#include <sys/prctl.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/wait.h>
#include <unistd.h>

#include "src/cli/commands.h"
#include "model/runtime_api.h"
#include "net/demo.h"
#include "src/cli/cli.h"
#include "src/base/config.h"

#define CMD "demo"
#define RECORD_AFTER 64   /* frames seen before the recording starts (rate measured) */

static const char usage[] =
    "Usage: pnbridge demo [--duration S] [-o OUT.bvh] [OPTIONS]\n"
    "\n"
    "Runs the whole chain on this machine: an Axis Neuron stand-in playing\n"
    "recordings/performance.bvh on 127.0.0.1:7001, the bridge with\n"
    "model/default.pnm and the kata library recordings/kata, a schedule that\n"
    "cues a kata every few seconds, and the viewer at http://127.0.0.1:7080/.\n"
    "Engine plugins can connect to 7002 (text) and 7003 (binary) as to Axis\n"
    "Neuron.  What the clients receive is written to demo-out.bvh.  Runs until\n"
    "Ctrl-C or --duration, then prints a summary.\n"
    "\n"
    "Options:\n"
    "  --duration S        stop after S seconds (default: until Ctrl-C)\n"
    "  -o, --output FILE   the recording of the output (default demo-out.bvh)\n"
    "  --every S           seconds between cues (default 5)\n"
    "  --model M.pnm       the connector (default model/default.pnm)\n"
    "  --library DIR       the kata library (default recordings/kata)\n"
    "  --performance FILE  the take the stand-in plays (default\n"
    "                      recordings/performance.bvh)\n"
    "  -h, --help          show this help\n";

static const char *const strikes[] = {"men-uchi", "kote-uchi", "do-uchi", "tsuki", "sune-uchi"};

typedef struct demo {
    pnb_config cfg;
    const char *output;
    double duration;
    int tty;
    net_demo_result res;
} demo;

static double num(const cJSON *o, const char *k)
{
    const cJSON *v = cJSON_GetObjectItemCaseSensitive(o, k);
    return cJSON_IsNumber(v) ? v->valuedouble : 0;
}

static void print_status(void *user, const cJSON *st, double elapsed_s)
{
    demo *d = user;
    const cJSON *up = cJSON_GetObjectItem(st, "upstream");
    char line[512];
    size_t n = (size_t)snprintf(line, sizeof line, "%5.1f s  upstream %s  %3.0f fps  clients %.0f",
                                elapsed_s, cJSON_GetStringValue(cJSON_GetObjectItem(up, "state")),
                                num(up, "fps"), num(st, "clients"));
    const cJSON *av = cJSON_GetObjectItem(st, "avatars");
    for (const cJSON *a = av ? av->child : NULL; a && n < sizeof line; a = a->next) {
        const char *seg = cJSON_GetStringValue(cJSON_GetObjectItem(a, "segment"));
        n += (size_t)snprintf(line + n, sizeof line - n, "  %s: %s%s%s",
                              cJSON_GetStringValue(cJSON_GetObjectItem(a, "name")),
                              cJSON_GetStringValue(cJSON_GetObjectItem(a, "source")),
                              seg ? " " : "", seg ? seg : "");
    }
    const cJSON *tr = cJSON_GetObjectItem(st, "transitions");
    int ntr = cJSON_GetArraySize(tr);
    const cJSON *last = ntr ? cJSON_GetArrayItem(tr, ntr - 1) : NULL;
    if (last && n < sizeof line) {
        const char *seg = cJSON_GetStringValue(cJSON_GetObjectItem(last, "segment"));
        n += (size_t)snprintf(line + n, sizeof line - n, "  last: %s %s (%.1f ms)",
                              cJSON_GetStringValue(cJSON_GetObjectItem(last, "trigger")),
                              seg ? seg : "live", num(last, "connector_ms"));
    }
    if (d->tty) fprintf(stdout, "\r%-150.150s", line);
    else fprintf(stdout, "%s\n", line);
    fflush(stdout);
}

static void on_ready(void *user, int text_port, int binary_port)
{
    demo *d = user;
    printf("pnbridge demo: the viewer is at http://%s:%d/\n", d->cfg.http.host, d->cfg.http.port);
    printf("  Axis Neuron stand-in on %s:%d; engines connect to text %d, binary %d; control "
           "%s:%d\n", d->cfg.upstream.host, d->cfg.upstream.port, text_port, binary_port,
           d->cfg.control.host, d->cfg.control.port);
    printf("  a kata is cued every %.0f s; the output goes to %s%s\n",
           d->cfg.nschedule > 1 ? d->cfg.schedule[1].at_s - d->cfg.schedule[0].at_s : 0,
           d->output, d->duration > 0 ? "" : "; Ctrl-C to stop");
    fflush(stdout);
}

static void summary(const demo *d)
{
    if (d->tty) printf("\n");
    const cJSON *st = d->res.final;
    if (!st) return;
    const cJSON *up = cJSON_GetObjectItem(st, "upstream");
    const cJSON *tr = cJSON_GetObjectItem(st, "transitions");
    int cues = 0, returns = 0;
    for (const cJSON *e = tr ? tr->child : NULL; e; e = e->next)
        if (strcmp(cJSON_GetStringValue(cJSON_GetObjectItem(e, "trigger")), "return") == 0)
            returns++;
        else
            cues++;
    printf("\nsummary: %.0f frames in from upstream, %.0f frames out to clients; %d transitions "
           "into kata, %d returns to live (the last %d listed)\n",
           num(up, "frames"), num(st, "frames_out"), cues, returns, cJSON_GetArraySize(tr));
    printf("| # | trigger | segment | connector ms | jump in cm/s | jump out cm/s | live's own "
           "cm/s |\n|---|---|---|---|---|---|---|\n");
    for (const cJSON *e = tr ? tr->child : NULL; e; e = e->next) {
        const char *seg = cJSON_GetStringValue(cJSON_GetObjectItem(e, "segment"));
        printf("| %.0f | %s | %s | %.2f | %.1f | %.1f | %.1f |\n", num(e, "seq"),
               cJSON_GetStringValue(cJSON_GetObjectItem(e, "trigger")), seg ? seg : "(live)",
               num(e, "connector_ms"), num(e, "jump_in_cm_s"), num(e, "jump_out_cm_s"),
               num(e, "live_jump_cm_s"));
    }
    const cJSON *rec = cJSON_GetObjectItem(st, "recording");
    if (cJSON_IsObject(rec))
        printf("recorded %.0f frames to %s\n", num(rec, "frames"),
               cJSON_GetStringValue(cJSON_GetObjectItem(rec, "path")));
    else if (d->res.record_error[0])
        printf("not recorded: %s\n", d->res.record_error);
}

int pnb_cmd_demo(int argc, char **argv)
{
    enum { O_DUR = 256, O_EVERY, O_MODEL, O_LIB, O_PERF };
    static const struct option opts[] = {
        {"duration", required_argument, NULL, O_DUR}, {"output", required_argument, NULL, 'o'},
        {"every", required_argument, NULL, O_EVERY}, {"model", required_argument, NULL, O_MODEL},
        {"library", required_argument, NULL, O_LIB},
        {"performance", required_argument, NULL, O_PERF},
        {"help", no_argument, NULL, 'h'}, {NULL, 0, NULL, 0},
    };
    static demo d;
    memset(&d, 0, sizeof d);
    d.output = "demo-out.bvh";
    double every = 5;
    const char *model = PNB_DEFAULT_MODEL, *library = PNB_DEFAULT_LIBRARY;
    const char *perf = "recordings/performance.bvh";
    int c;
    while ((c = getopt_long(argc, argv, "ho:", opts, NULL)) != -1) {
        switch (c) {
        case O_DUR:
            if (pnb_parse_double(optarg, 1, 86400, &d.duration) != 0)
                return pnb_cli_usage_error(CMD, usage, "--duration must be 1 to 86400 seconds");
            break;
        case O_EVERY:
            if (pnb_parse_double(optarg, 2, 600, &every) != 0)
                return pnb_cli_usage_error(CMD, usage, "--every must be 2 to 600 seconds");
            break;
        case 'o': d.output = optarg; break;
        case O_MODEL: model = optarg; break;
        case O_LIB: library = optarg; break;
        case O_PERF: perf = optarg; break;
        case 'h': fputs(usage, stdout); return PNB_EXIT_OK;
        default: return pnb_cli_usage_error(CMD, usage, "unknown option '%s'", argv[optind - 1]);
        }
    }
    if (optind != argc)
        return pnb_cli_usage_error(CMD, usage, "unexpected argument '%s'", argv[optind]);
    char model_path[4096], perf_path[4096], lib_index[4096], lib_path[4096];
    if (pnb_find_shipped(model, model_path, sizeof model_path) != 0)
        return pnb_cli_fail(CMD, "no model at %s: run from the source folder or give --model",
                            model);
    if (pnb_find_shipped(perf, perf_path, sizeof perf_path) != 0)
        return pnb_cli_fail(CMD, "no performance at %s: run from the source folder or give "
                                 "--performance", perf);
    snprintf(lib_index, sizeof lib_index, "%.4000s/index.json", library);
    if (pnb_find_shipped(lib_index, lib_path, sizeof lib_path) != 0)
        return pnb_cli_fail(CMD, "no kata library at %s: run from the source folder or give "
                                 "--library", library);
    *strrchr(lib_path, '/') = 0;
    if (strchr(d.output, '/') || !d.output[0] || strcmp(d.output, "..") == 0)
        return pnb_cli_usage_error(CMD, usage, "-o must be a file name in the current folder");

    pnb_config *cfg = &d.cfg;
    pnb_config_defaults(cfg);
    snprintf(cfg->model, sizeof cfg->model, "%s", model_path);
    snprintf(cfg->library, sizeof cfg->library, "%s", lib_path);
    cfg->log_level = PNB_LOG_ERROR;
    /* One cue every `every` seconds through the strikes, for ever. */
    int n = (int)PNB_ARRAY_LEN(strikes);
    for (int i = 0; i < n; i++) {
        cfg->schedule[i].at_s = 3 + i * every;
        snprintf(cfg->schedule[i].segment, sizeof cfg->schedule[i].segment, "%s", strikes[i]);
    }
    cfg->nschedule = n;
    cfg->schedule_repeat_s = n * every;

    /* The stand-in: `pnbridge play` on the upstream port, as a child. */
    char port[16];
    snprintf(port, sizeof port, "%d", cfg->upstream.port);
    const char *pargs[] = {"/proc/self/exe", "play", "--bind", cfg->upstream.host, "--port", port,
                           "--loop", perf_path, NULL};
    char exe[4096];
    ssize_t en = readlink("/proc/self/exe", exe, sizeof exe - 1);
    if (en <= 0) return pnb_cli_fail(CMD, "cannot find the pnbridge executable");
    exe[en] = 0;
    pargs[0] = exe;
    fflush(NULL);
    pid_t child = fork();
    if (child < 0)
        return pnb_cli_fail(CMD, "cannot start the Axis Neuron stand-in: %s", strerror(errno));
    if (child == 0) {
        /* The stand-in goes when the demo goes, however it ends. */
        prctl(PR_SET_PDEATHSIG, SIGTERM);
        if (getppid() == 1) _exit(1);
        execv(exe, (char *const *)(void *)pargs);
        _exit(127);
    }
    /* The stand-in fails at once on a busy port; give it a moment to say so. */
    int status;
    usleep(300000);
    if (waitpid(child, &status, WNOHANG) == child)
        return pnb_cli_fail(CMD, "port %d is in use (Axis Neuron or another pnbridge?): stop it "
                                 "and run the demo again", cfg->upstream.port);
    d.tty = isatty(STDOUT_FILENO);
    net_demo_opts o = {
        .cfg = cfg,
        .connector = &nn_connector_api,
        .output = d.output,
        .record_after = RECORD_AFTER,
        .duration_s = d.duration,
        .status_every_ms = d.tty ? 500 : 5000,
        .user = &d,
        .on_ready = on_ready,
        .on_status = print_status,
    };
    pnb_err err = {0};
    int rc = net_demo_run(&o, &d.res, &err);
    kill(child, SIGTERM);
    waitpid(child, &status, 0);
    if (rc != 0) {
        cJSON_Delete(d.res.final);
        if (err.code == PNB_E_INUSE)
            return pnb_cli_fail(CMD, "%s: stop what uses the port (another pnbridge?) and run "
                                     "the demo again", err.msg);
        return pnb_cli_fail(CMD, "%s", err.msg);
    }
    summary(&d);
    cJSON_Delete(d.res.final);
    return PNB_EXIT_OK;
}
