/* Benchmark: conv1d forward and backward (dinput + dweight + dbias) at the
 * autoencoder's encoder shape, B=16, C=64 -> OC=256, T=64, K=25, on one
 * thread, against PyTorch's Conv1d timed in the same run (through
 * /usr/bin/python3 with torch.set_num_threads(1)).  Prints the median of
 * the runs in ms and GFLOP/s, and the ratio torch / ours (> 1: we are
 * faster).
 *
 * Usage: bench_nn [runs]     (default 21 runs after 3 warm-up runs)
 */
#include "model/nn.h"

#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

enum { B = 16, C = 64, OC = 256, T = 64, K = 25, DIL = 1, WARMUP = 3 };

static double now_ms(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec * 1e3 + (double)ts.tv_nsec * 1e-6;
}

static int cmp_double(const void *a, const void *b)
{
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

static double median(double *v, int n)
{
    qsort(v, (size_t)n, sizeof *v, cmp_double);
    return n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
}

/* The peer: the same layer in PyTorch, same shapes, same run count, medians
 * printed as "fwd_ms bwd_ms". */
#define PEER_SCRIPT \
    "import time, statistics, torch\n" \
    "torch.set_num_threads(1)\n" \
    "B, C, OC, T, K, R, W = %d, %d, %d, %d, %d, %d, %d\n" \
    "conv = torch.nn.Conv1d(C, OC, K, padding=\"same\")\n" \
    "x = torch.randn(B, C, T, requires_grad=True)\n" \
    "g = torch.randn(B, OC, T)\n" \
    "f, b = [], []\n" \
    "for i in range(W + R):\n" \
    "    x.grad = None\n" \
    "    conv.zero_grad()\n" \
    "    t0 = time.perf_counter(); y = conv(x); t1 = time.perf_counter()\n" \
    "    y.backward(g); t2 = time.perf_counter()\n" \
    "    if i >= W: f.append(t1 - t0); b.append(t2 - t1)\n" \
    "print(statistics.median(f) * 1e3, statistics.median(b) * 1e3)\n"

/* Runs the peer; returns 0 and its medians, or -1 when torch is absent. */
static int run_peer(int runs, double *fwd_ms, double *bwd_ms)
{
    char script[2048], cmd[4096];
    snprintf(script, sizeof script, PEER_SCRIPT, B, C, OC, T, K, runs, WARMUP);
    /* The script has no single quotes, so it fits in one shell argument. */
    if (strchr(script, '\'')) return -1;
    snprintf(cmd, sizeof cmd, "/usr/bin/python3 -c '%s' 2>/dev/null", script);
    FILE *p = popen(cmd, "r");
    if (!p) return -1;
    int got = fscanf(p, "%lf %lf", fwd_ms, bwd_ms);
    int rc = pclose(p);
    return got == 2 && rc == 0 ? 0 : -1;
}

int main(int argc, char **argv)
{
    int runs = argc > 1 ? atoi(argv[1]) : 21;
    if (runs < 1) runs = 1;
    nn_set_threads(1);

    size_t nx = (size_t)B * C * T, ny = (size_t)B * OC * T, nw = (size_t)OC * C * K;
    float *x = calloc(nx, sizeof *x), *y = calloc(ny, sizeof *y);
    float *w = calloc(nw, sizeof *w), *bias = calloc(OC, sizeof *bias);
    float *g = calloc(ny, sizeof *g), *dx = calloc(nx, sizeof *dx);
    float *dw = calloc(nw, sizeof *dw), *db = calloc(OC, sizeof *db);
    double *tf = calloc((size_t)runs, sizeof *tf), *tb = calloc((size_t)runs, sizeof *tb);
    nn_workspace ws = {0};
    pnb_err err = {0};
    float *work = nn_workspace_reserve(&ws, nn_conv1d_work_floats(B, C, T, OC, K), &err);
    if (!x || !y || !w || !bias || !g || !dx || !dw || !db || !tf || !tb || !work) {
        fprintf(stderr, "bench_nn: out of memory %s\n", err.msg);
        return 1;
    }
    nn_rng rng;
    nn_rng_seed(&rng, 1);
    nn_fill_uniform(x, nx, 1.0f, &rng);
    nn_fill_uniform(w, nw, 0.04f, &rng); /* ~1/sqrt(C*K), like PyTorch's init */
    nn_fill_uniform(bias, OC, 0.04f, &rng);
    nn_fill_uniform(g, ny, 1.0f, &rng);

    for (int i = 0; i < WARMUP + runs; i++) {
        memset(dx, 0, nx * sizeof *dx);
        memset(dw, 0, nw * sizeof *dw);
        memset(db, 0, OC * sizeof *db);
        double t0 = now_ms();
        nn_conv1d_forward(y, x, w, bias, B, C, T, OC, K, DIL, work);
        double t1 = now_ms();
        nn_conv1d_backward(dx, dw, db, g, x, w, B, C, T, OC, K, DIL, work);
        double t2 = now_ms();
        if (i >= WARMUP) {
            tf[i - WARMUP] = t1 - t0;
            tb[i - WARMUP] = t2 - t1;
        }
    }
    double f_ms = median(tf, runs), b_ms = median(tb, runs);
    /* One multiply-add is 2 FLOP; backward is two GEMMs of the forward's size. */
    double flop = 2.0 * B * OC * T * (double)C * K;
    double pf_ms = 0.0, pb_ms = 0.0;
    int peer = run_peer(runs, &pf_ms, &pb_ms);

    printf("conv1d B=%d C=%d OC=%d T=%d K=%d, 1 thread, median of %d runs\n", B, C, OC,
           T, K, runs);
    printf("%-10s %12s %10s %12s %10s %8s\n", "pass", "nn ms", "nn GF/s", "torch ms",
           "torch GF/s", "ratio");
    const char *names[3] = {"forward", "backward", "total"};
    double ours[3] = {f_ms, b_ms, f_ms + b_ms}, theirs[3] = {pf_ms, pb_ms, pf_ms + pb_ms};
    double flops[3] = {flop, 2.0 * flop, 3.0 * flop};
    for (int i = 0; i < 3; i++) {
        if (peer == 0)
            printf("%-10s %12.2f %10.1f %12.2f %10.1f %8.2f\n", names[i], ours[i],
                   flops[i] / (ours[i] * 1e6), theirs[i], flops[i] / (theirs[i] * 1e6),
                   theirs[i] / ours[i]);
        else
            printf("%-10s %12.2f %10.1f %12s %10s %8s\n", names[i], ours[i],
                   flops[i] / (ours[i] * 1e6), "n/a", "n/a", "n/a");
    }
    if (peer != 0) printf("(peer unavailable: /usr/bin/python3 with torch not found)\n");
    printf("ratio = torch time / nn time (> 1: nn is faster)\n");

    nn_workspace_free(&ws);
    free(x); free(y); free(w); free(bias); free(g); free(dx); free(dw); free(db);
    free(tf); free(tb);
    return 0;
}
