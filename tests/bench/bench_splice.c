/* Cue to first transition frame on the wire (issue "Live kata splicing"):
 * `pnbridge play` streams the shipped performance (binary, 120 fps),
 * `pnbridge run` splices with model/default.pnm and recordings/kata, 100
 * clients are connected, and a measuring client times each cue from the
 * control request to the first frame that is not a live frame (live frames
 * are recognised bit for bit against the file).  The same run times the
 * plain forward of live frames (play -> bridge -> client against play ->
 * client) as the peer, and reads the connector's own time from /status.
 *
 *   build/bench/bench_splice [CUES [ready|tick [MIRROR [REVERSE [NICE]]]]]
 *     CUES: default 40, one every 1.5 s; ready (default) or tick: the
 *     bridge's --transition-start (tick waits for the next upstream frame);
 *     MIRROR and REVERSE auto (default), on or off: its --mirror and
 *     --reverse (the connector's mirror and reverse averaging); NICE its
 *     --connector-nice (default 0, the bridge's own default)
 * Run from the source folder (it reads model/ and recordings/). */
#include <cjson/cJSON.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "src/axis/axis.h"
#include "src/bvh/bvh.h"
#include "tests/support/play_client.h"
#include "tests/support/bridge_client.h"

#define NCLIENTS 100

static uint64_t hash_frame(const float *v, int n)
{
    uint64_t h = 1469598103934665603ull;
    const unsigned char *b = (const unsigned char *)v;
    for (size_t i = 0; i < (size_t)n * sizeof(float); i++) h = (h ^ b[i]) * 1099511628211ull;
    return h;
}

static int cmp_u64(const void *a, const void *b)
{
    uint64_t x = *(const uint64_t *)a, y = *(const uint64_t *)b;
    return (x > y) - (x < y);
}

static int cmp_d(const void *a, const void *b)
{
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

static double pct(double *v, int n, double p)
{
    if (n == 0) return NAN;
    qsort(v, (size_t)n, sizeof *v, cmp_d);
    int i = (int)ceil(p * n) - 1;
    return v[i < 0 ? 0 : i >= n ? n - 1 : i];
}

/* Reads whatever is there on fd into the stream (non-blocking poll). */
static void drain(int fd, pnb_axis_decoder *d, pc_stream *s, int ms)
{
    static uint8_t buf[65536];
    pnb_err err = {0};
    struct pollfd p = {fd, POLLIN, 0};
    while (poll(&p, 1, ms) > 0) {
        ssize_t r = read(fd, buf, sizeof buf);
        if (r <= 0) return;
        s->t_now = pc_now_ns();
        pnb_axis_decoder_push(d, buf, (size_t)r, pc_on_frame, s, &err);
        ms = 0;
    }
}

static int avg_ok(const char *v)
{
    return strcmp(v, "auto") == 0 || strcmp(v, "on") == 0 || strcmp(v, "off") == 0;
}

int main(int argc, char **argv)
{
    int ncues = argc > 1 ? atoi(argv[1]) : 40;
    const char *start = argc > 2 ? argv[2] : "ready";
    const char *mirror = argc > 3 ? argv[3] : "auto";
    const char *reverse = argc > 4 ? argv[4] : "auto";
    const char *nice = argc > 5 ? argv[5] : "0"; /* the bridge's default */
    if (ncues < 1 || (strcmp(start, "ready") != 0 && strcmp(start, "tick") != 0)
        || !avg_ok(mirror) || !avg_ok(reverse)) {
        fprintf(stderr, "usage: bench_splice [CUES [ready|tick [auto|on|off [auto|on|off "
                        "[CONNECTOR_NICE]]]]]\n");
        return 2;
    }
    const char *take = "recordings/performance.bvh";
    pnb_motion m;
    pnb_err err = {0};
    if (pnb_bvh_read(take, &m, NULL, &err) != 0) {
        fprintf(stderr, "bench_splice: %s (run from the source folder)\n", err.msg);
        return 1;
    }
    uint64_t *live = malloc((size_t)m.nframes * sizeof *live);
    for (int f = 0; f < m.nframes; f++)
        live[f] = hash_frame(m.values + (size_t)f * m.skel.nchannels, m.skel.nchannels);
    qsort(live, (size_t)m.nframes, sizeof *live, cmp_u64);

    pc_proc play, run;
    const char *pargs[] = {"play", "--port", "0", "--format", "binary", "--loop", take, NULL};
    if (pc_spawn(&play, "bench_splice_play", pargs, 1) != 0) return 1;
    char up[64], ctl[64], lst[64];
    snprintf(up, sizeof up, "127.0.0.1:%d", play.port);
    int cport = pc_free_port(NULL), bport = pc_free_port(NULL);
    snprintf(ctl, sizeof ctl, "127.0.0.1:%d", cport);
    snprintf(lst, sizeof lst, "binary:127.0.0.1:%d", bport);
    pc_release_ports();
    const char *rargs[] = {"run", "--upstream", up, "--listen", lst, "--control", ctl, "--http",
                           "off", "--model", "model/default.pnm", "--library",
                           "recordings/kata", "--transition-start", start, "--mirror",
                           mirror, "--reverse", reverse, "--connector-nice", nice, NULL};
    pc_spawn(&run, "bench_splice_run", rargs, 0);
    int fb = -1;
    for (int i = 0; i < 500 && fb < 0; i++) {
        pc_sleep_ms(10);
        fb = pc_connect(bport, 0);
    }
    int others[NCLIENTS];
    for (int i = 0; i < NCLIENTS; i++) others[i] = pc_connect(bport, 0);
    int fd = pc_connect(play.port, 0);
    pnb_axis_decoder *db = pnb_axis_decoder_create(NULL, &err);
    pnb_axis_decoder *dd = pnb_axis_decoder_create(NULL, &err);
    pc_stream sb, sd;
    memset(&sb, 0, sizeof sb);
    memset(&sd, 0, sizeof sd);
    static uint8_t sink[65536];
    const char *segs[] = {"men-uchi", "kote-uchi", "do-uchi", "tsuki", "sune-uchi"};
    double *lat = calloc((size_t)ncues, sizeof *lat);
    int nlat = 0, misses = 0;
    uint64_t t_next = pc_now_ns() + 2000000000ull;
    uint64_t rng = 1;
    for (int c = 0; c < ncues;) {
        /* Keep the 100 other clients drained so they stay connected. */
        for (int i = 0; i < NCLIENTS; i++)
            if (others[i] >= 0)
                while (recv(others[i], sink, sizeof sink, MSG_DONTWAIT) > 0) {
                }
        drain(fb, db, &sb, 1);
        drain(fd, dd, &sd, 0);
        if (pc_now_ns() < t_next) continue;
        char req[128], rep[512];
        snprintf(req, sizeof req, "{\"cmd\":\"cue\",\"segment\":\"%s\"}", segs[c % 5]);
        size_t from = sb.n;
        uint64_t sent = pc_now_ns();
        if (bc_control(cport, req, rep, sizeof rep) != 0 || !strstr(rep, "\"ok\":true")) {
            t_next = pc_now_ns() + 100000000ull; /* busy: try again shortly */
            continue;
        }
        /* The first frame that is not a live one. */
        int found = 0;
        for (uint64_t deadline = sent + 200000000ull; !found && pc_now_ns() < deadline;) {
            drain(fb, db, &sb, 1);
            for (size_t i = from; i < sb.n && !found; i++) {
                uint64_t h = hash_frame(sb.f[i].values, sb.f[i].nvalues);
                if (!bsearch(&h, live, (size_t)m.nframes, sizeof h, cmp_u64)) {
                    if (sb.f[i].t_ns >= sent) lat[nlat++] = (double)(sb.f[i].t_ns - sent) * 1e-6;
                    found = 1;
                }
            }
            from = sb.n;
        }
        if (!found) misses++;
        c++;
        /* 1.5 s on, at a random phase of the upstream's frame period, so
         * the wait for the next upstream frame is not always the same. */
        rng = rng * 6364136223846793005ull + 1442695040888963407ull;
        t_next = pc_now_ns() + 1500000000ull + (rng >> 33) % 8333333ull;
    }
    char status[1 << 16];
    bc_control(cport, "{\"cmd\":\"status\"}", status, sizeof status);
    /* The peer: live frames forwarded, matched by content with the direct stream. */
    double *fwd = calloc(sd.n + 1, sizeof *fwd);
    int nfwd = 0;
    size_t j = 0;
    for (size_t i = 0; i < sd.n && nfwd < 20000; i++) {
        uint64_t h = hash_frame(sd.f[i].values, sd.f[i].nvalues);
        for (size_t k = j; k < sb.n && k < j + 64; k++)
            if (hash_frame(sb.f[k].values, sb.f[k].nvalues) == h) {
                fwd[nfwd++] = ((double)sb.f[k].t_ns - (double)sd.f[i].t_ns) * 1e-6;
                j = k + 1;
                break;
            }
    }
    double conn[64], rtf[64];
    int nconn = 0, nrtf = 0;
    cJSON *st = cJSON_Parse(status);
    cJSON *tr = cJSON_GetObjectItem(cJSON_GetObjectItem(st, "status"), "transitions");
    for (cJSON *e = tr ? tr->child : NULL; e && nconn < 64; e = e->next)
        if (strcmp(cJSON_GetStringValue(cJSON_GetObjectItem(e, "trigger")), "cue") == 0) {
            conn[nconn++] = cJSON_GetObjectItem(e, "connector_ms")->valuedouble;
            cJSON *r = cJSON_GetObjectItem(e, "ready_to_first_ms");
            if (cJSON_IsNumber(r)) rtf[nrtf++] = r->valuedouble;
        }
    cJSON_Delete(st);
    int open_clients = 0;
    for (int i = 0; i < NCLIENTS; i++)
        if (others[i] >= 0 && recv(others[i], sink, 1, MSG_DONTWAIT | MSG_PEEK) != 0) open_clients++;
    printf("bench_splice: %d cues with %d clients connected (%d still open), %d missed, "
           "--transition-start %s, --mirror %s, --reverse %s\n", nlat + misses, NCLIENTS + 1,
           open_clients, misses, start, mirror, reverse);
    printf("  cue -> first transition frame on the wire: p50 %.2f ms, p99 %.2f ms, max %.2f ms "
           "(target p99 <= 8.33 ms)\n", pct(lat, nlat, 0.5), pct(lat, nlat, 0.99),
           pct(lat, nlat, 1.0));
    printf("  connector in the pool (last %d, from /status): p50 %.2f ms, max %.2f ms\n", nconn,
           pct(conn, nconn, 0.5), pct(conn, nconn, 1.0));
    printf("  in the bridge, Z ready -> first transition frame sent (last %d): p50 %.2f ms, "
           "max %.2f ms%s\n", nrtf, pct(rtf, nrtf, 0.5),
           pct(rtf, nrtf, 1.0), start[0] == 't' ? " (the wait for the next upstream frame)" : "");
    printf("  peer, live frame forward (bridge - direct), %d frames: p50 %.3f ms, p99 %.3f ms\n",
           nfwd, pct(fwd, nfwd, 0.5), pct(fwd, nfwd, 0.99));
    pc_stop(&run, SIGTERM, 10000);
    pc_stop(&play, SIGTERM, 5000);
    return 0;
}
