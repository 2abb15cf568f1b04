/* What OSC output costs, two ways, each beside a peer in the same run.
 *
 * 1. In the bridge: `pnbridge play` streams the Axis Neuron take at 120 fps
 *    to two bridges started together, one with `--osc` to a UDP sink in
 *    this process and one without; every round the CPU time of each (its
 *    threads' run time from /proc/PID/task/TID/schedstat, in ns) is
 *    divided by the frames of the round.  The difference is what OSC adds
 *    to a frame; the median over the rounds is reported.
 * 2. In this process: net_osc_send on the take's frames, thread CPU time per
 *    frame for each format and datagram size, beside net_udp_out_send (the
 *    `--send udp:...:binary` output) on the same frames.
 *
 *   PNB_BINARY=build/pnbridge build/bench/bench_osc [--rounds N] [--seconds S]
 */
#include <dirent.h>
#include <uv.h>

#include "net/osc.h"
#include "net/udp.h"
#include "src/bvh/bvh.h"
#include "tests/support/check.h"
#include "tests/support/play_client.h"
#include "tests/support/util.h"

#define FPS 120.0
#define MAX_ROUNDS 64

/* CPU time in ns of every thread of pid so far, or 0. */
static uint64_t proc_cpu_ns(pid_t pid)
{
    char path[64];
    snprintf(path, sizeof path, "/proc/%d/task", (int)pid);
    DIR *d = opendir(path);
    if (!d) return 0;
    uint64_t sum = 0;
    struct dirent *e;
    while ((e = readdir(d))) {
        if (e->d_name[0] == '.') continue;
        char p[320];
        snprintf(p, sizeof p, "/proc/%d/task/%s/schedstat", (int)pid, e->d_name);
        FILE *f = fopen(p, "r");
        unsigned long long run = 0;
        if (f) {
            if (fscanf(f, "%llu", &run) == 1) sum += run;
            fclose(f);
        }
    }
    closedir(d);
    return sum;
}

static uint64_t thread_cpu_ns(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
    return (uint64_t)ts.tv_sec * 1000000000ull + (uint64_t)ts.tv_nsec;
}

/* A bound, non-blocking UDP socket on loopback; its port in *port. */
static int udp_sink(int *port)
{
    int fd = socket(AF_INET, SOCK_DGRAM | SOCK_NONBLOCK, 0);
    struct sockaddr_in a = {.sin_family = AF_INET, .sin_addr.s_addr = htonl(INADDR_LOOPBACK)};
    socklen_t len = sizeof a;
    int big = 4 << 20;
    setsockopt(fd, SOL_SOCKET, SO_RCVBUF, &big, sizeof big);
    if (fd < 0 || bind(fd, (struct sockaddr *)&a, sizeof a) != 0 ||
        getsockname(fd, (struct sockaddr *)&a, &len) != 0)
        return -1;
    *port = ntohs(a.sin_port);
    return fd;
}

/* Reads whatever the sink holds; returns the datagrams read. */
static long drain(int fd)
{
    static char buf[65536];
    long n = 0;
    while (recv(fd, buf, sizeof buf, 0) >= 0) n++;
    return n;
}

static void in_bridge(const char *take, int rounds, double seconds)
{
    int sport, sink = udp_sink(&sport);
    if (sink < 0) {
        fprintf(stderr, "bench_osc: no UDP sink\n");
        return;
    }
    pc_proc play, with, without;
    const char *pargs[] = {"play", "--port", "0", "--format", "binary", "--loop", take, NULL};
    if (pc_spawn(&play, "bench-osc-play", pargs, 1) != 0) return;
    char up[64], dest[64];
    snprintf(up, sizeof up, "127.0.0.1:%d", play.port);
    snprintf(dest, sizeof dest, "127.0.0.1:%d", sport);
#define COMMON "run", "--upstream", up, "--listen", "off", "--control", "off", "--http", "off", \
               "--model", "none"
    const char *wargs[] = {COMMON, "--osc", dest, NULL};
    const char *oargs[] = {COMMON, NULL};
    if (pc_spawn(&with, "bench-osc-with", wargs, 0) != 0 ||
        pc_spawn(&without, "bench-osc-without", oargs, 0) != 0 ||
        pc_wait_line(&with, "run: upstream", 10000) != 0 ||
        pc_wait_line(&without, "run: upstream", 10000) != 0) {
        fprintf(stderr, "bench_osc: the bridges did not start\n");
        goto done;
    }
    /* Warm up: both connected and streaming. */
    uint64_t t_end = pc_now_ns() + 1000000000ull;
    while (pc_now_ns() < t_end) {
        drain(sink);
        pc_sleep_ms(5);
    }
    double w[MAX_ROUNDS], wo[MAX_ROUNDS], diff[MAX_ROUNDS];
    long dgrams = 0;
    printf("in the bridge: %d rounds of %.1f s, the take at %.0f fps, one OSC destination "
           "(euler, 1472-byte datagrams)\n", rounds, seconds, FPS);
    printf("| round | with --osc µs/frame | without | OSC's share |\n|---|---|---|---|\n");
    for (int r = 0; r < rounds; r++) {
        uint64_t t0 = pc_now_ns(), a0 = proc_cpu_ns(with.pid), b0 = proc_cpu_ns(without.pid);
        long got = 0;
        while (pc_now_ns() - t0 < (uint64_t)(seconds * 1e9)) {
            got += drain(sink);
            pc_sleep_ms(5);
        }
        uint64_t t1 = pc_now_ns(), a1 = proc_cpu_ns(with.pid), b1 = proc_cpu_ns(without.pid);
        double frames = (double)(t1 - t0) * 1e-9 * FPS;
        w[r] = (double)(a1 - a0) / 1e3 / frames;
        wo[r] = (double)(b1 - b0) / 1e3 / frames;
        diff[r] = w[r] - wo[r];
        dgrams += got;
        printf("| %d | %.1f | %.1f | %.1f |\n", r + 1, w[r], wo[r], diff[r]);
    }
    double mw = tu_median(w, rounds), mwo = tu_median(wo, rounds), md = tu_median(diff, rounds);
    printf("| median | %.1f | %.1f | %.1f |\n", mw, mwo, md);
    printf("%.1f datagrams a frame reached the sink\n",
           (double)dgrams / ((double)rounds * seconds * FPS));
done:
    pc_stop(&with, SIGTERM, 3000);
    pc_stop(&without, SIGTERM, 3000);
    pc_stop(&play, SIGTERM, 3000);
    close(sink);
}

static void on_closed(void *arg) { (void)arg; }

/* Thread CPU µs a frame of send(f) over the take's frames, repeated. */
typedef struct sender {
    net_osc *osc;
    net_udp_out *udp;
} sender;

static double time_sender(const sender *s, const pnb_motion *m, int sink, int nframes)
{
    pnb_axis_frame f;
    memset(&f, 0, sizeof f);
    f.format = PNB_AXIS_BINARY;
    snprintf(f.avatar_name, sizeof f.avatar_name, "Avatar00");
    f.has_frame_index = 1;
    f.nvalues = m->skel.nchannels;
    uint64_t spent = 0;
    for (int i = 0; i < nframes; i++) {
        f.frame_index = (uint32_t)i;
        f.values = m->values + (size_t)(i % m->nframes) * (size_t)m->skel.nchannels;
        uint64_t t0 = thread_cpu_ns();
        if (s->osc) net_osc_send(s->osc, &f, (uint64_t)i * 8333333ull);
        else net_udp_out_send(s->udp, &f);
        spent += thread_cpu_ns() - t0;
        if (i % 16 == 0) drain(sink); /* outside the timing */
    }
    return (double)spent / 1e3 / nframes;
}

static void in_process(const pnb_motion *m, int rounds)
{
    int sport, sink = udp_sink(&sport);
    uv_loop_t loop;
    uv_loop_init(&loop);
    pnb_err err = {0};
    static const struct { const char *name; int quat, datagram; } cases[] = {
        {"OSC euler, 1472-byte datagrams", 0, 1472},
        {"OSC euler, one datagram a frame", 0, 65507},
        {"OSC quat, 1472-byte datagrams", 1, 1472},
    };
    enum { NCASES = 3 };
    sender s[NCASES + 1];
    memset(s, 0, sizeof s);
    pnb_config cfg;
    for (int c = 0; c < NCASES; c++) {
        pnb_config_defaults(&cfg);
        char d[64];
        snprintf(d, sizeof d, "127.0.0.1:%d", sport);
        pnb_config_set(&cfg, "osc", d, &err);
        cfg.osc_quat = cases[c].quat;
        cfg.osc_datagram = cases[c].datagram;
        if (net_osc_start(&s[c].osc, &loop, &cfg, &err) != 0) {
            fprintf(stderr, "bench_osc: %s\n", err.msg);
            return;
        }
    }
    pnb_listen dest = {PNB_LISTEN_BINARY, "127.0.0.1", sport};
    if (net_udp_out_start(&s[NCASES].udp, &loop, &dest, 1, &err) != 0) {
        fprintf(stderr, "bench_osc: %s\n", err.msg);
        return;
    }
    double t[NCASES + 1][MAX_ROUNDS];
    int nframes = 2 * m->nframes;
    for (int r = 0; r < rounds; r++) /* interleaved, so load hits every case alike */
        for (int c = 0; c <= NCASES; c++) t[c][r] = time_sender(&s[c], m, sink, nframes);
    printf("\nin this process: thread CPU per frame, %d frames a round, medians of %d rounds\n",
           nframes, rounds);
    printf("| output | µs per frame | datagrams a frame |\n|---|---|---|\n");
    for (int c = 0; c <= NCASES; c++) {
        double per = c < NCASES ? (double)net_osc_get_stats(s[c].osc)->datagrams /
                                      (double)net_osc_get_stats(s[c].osc)->frames
                                : 1.0;
        printf("| %s | %.1f | %.0f |\n", c < NCASES ? cases[c].name : "peer: --send udp binary",
               tu_median(t[c], rounds), per);
    }
    for (int c = 0; c < NCASES; c++) net_osc_close(s[c].osc, on_closed, NULL);
    net_udp_out_close(s[NCASES].udp, on_closed, NULL);
    uv_run(&loop, UV_RUN_DEFAULT);
    uv_loop_close(&loop);
    close(sink);
}

int main(int argc, char **argv)
{
    int rounds = 7;
    double seconds = 3.0;
    for (int i = 1; i + 1 < argc; i += 2) {
        if (strcmp(argv[i], "--rounds") == 0) rounds = atoi(argv[i + 1]);
        else if (strcmp(argv[i], "--seconds") == 0) seconds = atof(argv[i + 1]);
    }
    if (rounds < 1 || rounds > MAX_ROUNDS || seconds <= 0) {
        fprintf(stderr, "usage: bench_osc [--rounds 1..%d] [--seconds S]\n", MAX_ROUNDS);
        return 2;
    }
    const char *data = check_shared_data();
    if (!data) return 0;
    char take[1200];
    snprintf(take, sizeof take, "%s/axis-neuron/goldnotch-take-120fps-nodisp.bvh", data);
    pnb_motion m;
    pnb_err err = {0};
    if (pnb_bvh_read(take, &m, NULL, &err) != 0) {
        fprintf(stderr, "bench_osc: %s\n", err.msg);
        return 1;
    }
    FILE *la = fopen("/proc/loadavg", "r");
    char load[64] = "?";
    if (la) {
        if (!fgets(load, sizeof load, la)) load[0] = 0;
        fclose(la);
    }
    printf("load average at start: %s", load);
    in_process(&m, rounds);
    printf("\n");
    in_bridge(take, rounds, seconds);
    pnb_motion_free(&m);
    return 0;
}
