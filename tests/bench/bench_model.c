/* Benchmark of the two networks on one thread, each beside PyTorch CPU
 * running the identical architecture and shapes in the same run (a
 * /usr/bin/python3 child with torch.set_num_threads(1)):
 *   (a) inference: one connector pass for a 30-frame gap (canvas of 50
 *       frames at 30 fps), batch 1; ours includes laying out the canvas and
 *       the Hermite fill, the peer's is the network alone; and the same
 *       for two windows in one pass (batch 2), what the runtime runs with
 *       mirror averaging, and four (batch 4), with mirror and reverse
 *       averaging (model/infer.h);
 *   (b) one autoencoder training step (dropout, forward, backward, Adam)
 *       at batch 16 with 64-frame windows;
 *   (c) one connector training step at batch 16, 30-frame gaps.
 * The machine is shared, so the two sides are interleaved: ROUNDS rounds,
 * each running a block of ours and then the same block of the peer's, and
 * the medians are over all samples (1000 inference passes, by default 30
 * training steps per side).  A load that comes and goes then hits both.
 * Prints ms, GFLOP/s (multiply-adds x 2 of the convolution GEMMs) and the
 * ratio torch / ours (> 1: ours is faster), for two peers: PyTorch as it
 * comes, whose oneDNN convolutions use the widest vector unit (AVX-512
 * where there is one), and the same process held to AVX2
 * (DNNL_MAX_CPU_ISA=AVX2), the widest vector unit OpenBLAS uses on an
 * AVX2 machine or one whose environment sets OPENBLAS_CORETYPE=Haswell.
 * The first line printed names the OpenBLAS kernel family in use.
 *
 * Usage: bench_model [training steps [frozen|fine-tuned]]
 *   (default 30 steps per side, and the default first layer)
 */
#define _GNU_SOURCE 1
#include "model/connector.h"

#include <cblas.h>
#include <fcntl.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/wait.h>
#include <time.h>
#include <unistd.h>

enum { INFER_RUNS = 1000, ROUNDS = 10, GAP = 30, B = 16, AE_T = 64, MAX_SAMPLES = 4096 };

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
    if (n < 1) return 0.0;
    qsort(v, (size_t)n, sizeof *v, cmp_double);
    return n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
}

/* FLOPs of one connector training step: the forward, every weight
 * gradient (the same size as its layer's forward; l0's feature part only
 * when it is fine-tuned) and every input gradient but l0's. */
static double conn_train_flops(const nn_conn_config *cfg, int nb, int T)
{
    double fwd = nn_connector_flops(cfg, nb, T);
    double l0 = 2.0 * (double)cfg->m * (NN_FEAT + 1) * cfg->w0 * nb * T;
    double l0x = 2.0 * (double)cfg->m * NN_FEAT * cfg->w0 * nb * T;
    return 3.0 * fwd - l0 - (cfg->freeze_first ? l0x : 0.0);
}

/* ---- the peer ------------------------------------------------------------------ */

/* The peer's script for this configuration.  It reads "KIND N" lines
 * (KIND infer, ae or conn), runs N timed passes and answers with one line
 * of N times in ms; a first block of each kind is the warm-up. */
static int write_peer(FILE *f, const nn_conn_config *c, const nn_ae_config *a)
{
    fprintf(f,
            "import sys, time, torch\n"
            "torch.set_num_threads(1)\n"
            "F = torch.nn.functional\n"
            "m, w0, ctx, gap, B, AT = %d, %d, %d, %d, %d, %d\n"
            "hid = [",
            c->m, c->w0, c->context, GAP, B, AE_T);
    for (int i = 0; i < c->n_hidden; i++)
        fprintf(f, "(%d, %d, %d), ", c->hidden_width[i], c->hidden_kernel[i],
                c->hidden_dilation[i]);
    fprintf(f,
            "]\n"
            "outk, outd, frozen, p, alpha = %d, %d, %d, %.9g, %.9g\n"
            "class Conn(torch.nn.Module):\n"
            "    def __init__(s):\n"
            "        super().__init__()\n"
            "        s.l0 = torch.nn.Conv1d(64, m, w0, padding='same')\n"
            "        s.l0m = torch.nn.Conv1d(1, m, w0, padding='same', bias=False)\n"
            "        layers, cin = [], m\n"
            "        for (w, k, d) in hid:\n"
            "            layers.append(torch.nn.Conv1d(cin, w, k, dilation=d, padding='same'))\n"
            "            cin = w\n"
            "        s.hid = torch.nn.ModuleList(layers)\n"
            "        s.out = torch.nn.Conv1d(cin, 64, outk, dilation=outd, padding='same')\n"
            "    def forward(s, x, mk):\n"
            "        a = F.relu(s.l0(x) + s.l0m(mk))\n"
            "        for l in s.hid: a = F.relu(l(a))\n"
            "        return x + mk * s.out(a)\n"
            "T = 2 * ctx + gap\n"
            "net = Conn()\n"
            "if frozen:\n"
            "    net.l0.weight.requires_grad_(False); net.l0.bias.requires_grad_(False)\n"
            "x = torch.randn(1, 64, T); mk = torch.zeros(1, 1, T); mk[:, :, ctx:ctx + gap] = 1\n"
            "def infer():\n"
            "    with torch.no_grad(): net(x, mk)\n"
            "x2 = torch.randn(2, 64, T); mk2 = mk.expand(2, 1, T).contiguous()\n"
            "def infer2():\n"
            "    with torch.no_grad(): net(x2, mk2)\n"
            "x4 = torch.randn(4, 64, T); mk4 = mk.expand(4, 1, T).contiguous()\n"
            "def infer4():\n"
            "    with torch.no_grad(): net(x4, mk4)\n"
            "xb = torch.randn(B, 64, T); mkb = torch.zeros(B, 1, T); mkb[:, :, ctx:ctx + gap] = 1\n"
            "tg = torch.randn(B, 64, T); wt = mkb.expand(B, 64, T)\n"
            "opt = torch.optim.Adam([q for q in net.parameters() if q.requires_grad], lr=1e-3)\n"
            "def conn():\n"
            "    opt.zero_grad()\n"
            "    z = net(xb, mkb)\n"
            "    loss = ((z - tg) ** 2 * wt).sum() / wt.sum()\n"
            "    loss.backward(); opt.step()\n"
            "W = ((torch.rand(m, 64, w0) - 0.5) * 0.05).requires_grad_()\n"
            "b = torch.zeros(m, requires_grad=True)\n"
            "xa = torch.randn(B, 64, AT)\n"
            "opt2 = torch.optim.Adam([W, b], lr=1e-3)\n"
            "pad = (w0 - 1) // 2\n"
            "def ae():\n"
            "    opt2.zero_grad()\n"
            "    xd = F.dropout(xa, p, True)\n"
            "    h = F.relu(F.conv1d(xd, W, b, padding=pad))\n"
            "    y = F.conv_transpose1d(h - b[None, :, None], W, padding=pad)\n"
            "    loss = ((y - xa) ** 2).mean() + alpha * W.abs().mean()\n"
            "    loss.backward(); opt2.step()\n"
            "fns = {'infer': infer, 'infer2': infer2, 'infer4': infer4, 'ae': ae, 'conn': conn}\n"
            "print('ready', flush=True)\n"
            "for line in sys.stdin:\n"
            "    kind, n = line.split()\n"
            "    fn, ts = fns[kind], []\n"
            "    for i in range(int(n)):\n"
            "        t0 = time.perf_counter(); fn(); ts.append((time.perf_counter() - t0) * 1e3)\n"
            "    print(' '.join('%%.6f' %% t for t in ts), flush=True)\n",
            c->out_kernel, c->out_dilation, c->freeze_first ? 1 : 0, (double)a->dropout,
            (double)a->alpha);
    return ferror(f) ? -1 : 0;
}

typedef struct peer {
    pid_t pid;
    FILE *in, *out; /* the child's stdin and stdout */
    char script[64];
} peer;

/* Starts the peer; returns 0, or -1 when python3 or torch is missing.
 * isa: NULL, or the widest instruction set oneDNN may use (its
 * DNNL_MAX_CPU_ISA, e.g. "AVX2"). */
static int peer_start(peer *p, const nn_conn_config *c, const nn_ae_config *a, const char *isa)
{
    memset(p, 0, sizeof *p);
    snprintf(p->script, sizeof p->script, "/tmp/bench_model_peer_XXXXXX");
    int fd = mkstemp(p->script);
    if (fd < 0) return -1;
    FILE *f = fdopen(fd, "w");
    int rc = f ? write_peer(f, c, a) : -1;
    if (!f || fclose(f) != 0) rc = -1;
    int to[2], from[2];
    if (rc < 0 || access("/usr/bin/python3", X_OK) != 0 || pipe2(to, O_CLOEXEC) != 0) {
        unlink(p->script);
        return -1;
    }
    if (pipe2(from, O_CLOEXEC) != 0) {
        close(to[0]);
        close(to[1]);
        unlink(p->script);
        return -1;
    }
    p->pid = fork();
    if (p->pid == 0) {
        dup2(to[0], 0);
        dup2(from[1], 1);
        close(to[1]);
        close(from[0]);
        FILE *null = freopen("/dev/null", "w", stderr);
        (void)null;
        if (isa) setenv("DNNL_MAX_CPU_ISA", isa, 1);
        execl("/usr/bin/python3", "python3", p->script, (char *)NULL);
        _exit(127);
    }
    close(to[0]);
    close(from[1]);
    p->in = fdopen(to[1], "w");
    p->out = fdopen(from[0], "r");
    char line[64];
    if (p->pid < 0 || !p->in || !p->out || !fgets(line, sizeof line, p->out)
        || strncmp(line, "ready", 5) != 0) {
        if (p->in) fclose(p->in);
        if (p->out) fclose(p->out);
        if (p->pid > 0) waitpid(p->pid, NULL, 0);
        unlink(p->script);
        p->pid = 0;
        return -1;
    }
    return 0;
}

/* Runs n passes of kind in the peer; appends the times to t. */
static int peer_run(peer *p, const char *kind, int n, double *t, int *nt)
{
    fprintf(p->in, "%s %d\n", kind, n);
    fflush(p->in);
    for (int i = 0; i < n; i++) {
        double v;
        if (fscanf(p->out, "%lf", &v) != 1) return -1;
        if (t && *nt < MAX_SAMPLES) t[(*nt)++] = v;
    }
    return 0;
}

static void peer_stop(peer *p)
{
    if (!p->pid) return;
    fclose(p->in);
    fclose(p->out);
    waitpid(p->pid, NULL, 0);
    unlink(p->script);
}

/* ---- our side ---------------------------------------------------------------------- */

typedef struct ours {
    nn_connector ic, cc, ic4; /* ic4 holds up to four windows */
    nn_ae ae;
    float x1[10 * NN_FEAT * 4], x2[10 * NN_FEAT * 4], z[4][GAP * NN_FEAT];
    const float *awin[B], *cwin[B];
    int nz[B];
    float *buf;
} ours;

static double run_ours(ours *o, const char *kind)
{
    pnb_err err = {0};
    double t0 = now_ms();
    if (strcmp(kind, "infer2") == 0 || strcmp(kind, "infer4") == 0) {
        const float *x1s[4] = {o->x1, o->x2, o->x1, o->x2}, *x2s[4] = {o->x2, o->x1, o->x2, o->x1};
        float *zs[4] = {o->z[0], o->z[1], o->z[2], o->z[3]};
        nn_connector_infer_batch(&o->ic4, kind[5] - '0', x1s, x2s, GAP, NULL, zs, &err);
    } else if (kind[0] == 'i')
        nn_connector_infer(&o->ic, o->x1, o->x2, GAP, o->z[0], &err);
    else if (kind[0] == 'a')
        nn_ae_train_step(&o->ae, o->awin, B, AE_T, NULL, &err);
    else
        nn_connector_train_step(&o->cc, o->cwin, o->nz, B, NULL, &err);
    return now_ms() - t0;
}

static void row(const char *name, double us, double flop, double them, double them2,
                int have_peer)
{
    if (have_peer)
        printf("%-32s %9.3f %7.1f | %10.3f %7.1f %7.2f | %10.3f %7.1f %7.2f\n", name, us,
               flop / (us * 1e6), them, flop / (them * 1e6), them / us, them2,
               flop / (them2 * 1e6), them2 / us);
    else
        printf("%-32s %9.3f %7.1f | %10s\n", name, us, flop / (us * 1e6), "n/a");
}

int main(int argc, char **argv)
{
    int steps = argc > 1 ? atoi(argv[1]) : 30;
    if (steps < ROUNDS) steps = ROUNDS;
    int freeze = nn_conn_defaults().freeze_first;
    if (argc > 2) freeze = strcmp(argv[2], "fine-tuned") != 0;
    signal(SIGPIPE, SIG_IGN);
    nn_set_threads(1);
    pnb_err err = {0};
    nn_rng rng;
    nn_rng_seed(&rng, 1);

    static ours o;
    nn_conn_config icfg = nn_conn_defaults(), ccfg, icfg4;
    icfg.max_batch = 1; /* a runtime-sized connector for inference */
    icfg.freeze_first = freeze;
    ccfg = icfg;
    ccfg.max_batch = B;
    icfg4 = icfg;
    icfg4.max_batch = 4; /* the runtime's, with mirror and reverse averaging */
    nn_ae_config acfg = nn_ae_defaults();
    acfg.max_batch = B;
    acfg.max_frames = AE_T;
    int ctx = icfg.context, T = 2 * ctx + GAP;
    o.buf = malloc(sizeof(float) * B * (size_t)(AE_T > T ? AE_T : T) * NN_FEAT);
    double *tu = malloc(sizeof(double) * MAX_SAMPLES), *tp = malloc(sizeof(double) * MAX_SAMPLES);
    double *tp2 = malloc(sizeof(double) * MAX_SAMPLES);
    if (!o.buf || !tu || !tp || !tp2 || nn_connector_create(&o.ic, &icfg, &err) < 0
        || nn_connector_create(&o.cc, &ccfg, &err) < 0 || nn_ae_create(&o.ae, &acfg, &err) < 0
        || nn_connector_create(&o.ic4, &icfg4, &err) < 0) {
        fprintf(stderr, "bench_model: %s\n", err.msg[0] ? err.msg : "out of memory");
        return 1;
    }
    nn_connector_init(&o.ic, 1);
    /* non-zero everywhere, so that no layer is trivially zero */
    nn_fill_uniform(o.ic.p.params, o.ic.p.total, 0.05f, &rng);
    memcpy(o.ic4.p.params, o.ic.p.params, o.ic.p.total * sizeof(float));
    nn_connector_init(&o.cc, 1);
    nn_ae_init(&o.ae, 1);
    nn_fill_uniform(o.x1, (size_t)ctx * NN_FEAT, 1.0f, &rng);
    nn_fill_uniform(o.x2, (size_t)ctx * NN_FEAT, 1.0f, &rng);
    nn_fill_uniform(o.buf, (size_t)B * (size_t)(AE_T > T ? AE_T : T) * NN_FEAT, 1.0f, &rng);
    for (int b = 0; b < B; b++) {
        o.awin[b] = o.buf + (size_t)b * AE_T * NN_FEAT;
        o.cwin[b] = o.buf + (size_t)b * (size_t)T * NN_FEAT;
        o.nz[b] = GAP;
    }

    /* Two peers: PyTorch as it comes (oneDNN picks the widest vector
     * unit), and PyTorch held to AVX2, the width of the kernels OpenBLAS
     * runs on an AVX2 machine or under OPENBLAS_CORETYPE=Haswell (which
     * the project leaves alone where it is set). */
    peer pr, pr2;
    int have_peer = peer_start(&pr, &icfg, &acfg, NULL) == 0;
    if (have_peer && peer_start(&pr2, &icfg, &acfg, "AVX2") != 0) {
        peer_stop(&pr);
        have_peer = 0;
    }
    enum { NK = 5 };
    const char *kinds[NK] = {"infer", "infer2", "infer4", "ae", "conn"};
    int per_round[NK] = {INFER_RUNS / ROUNDS, INFER_RUNS / ROUNDS, INFER_RUNS / ROUNDS,
                         steps / ROUNDS, steps / ROUNDS};
    int warm[NK] = {100, 100, 100, 3, 3};
    double med_us[NK], med_them[NK], med_them2[NK];
    for (int k = 0; k < NK; k++) {
        int nu = 0, np = 0, np2 = 0;
        for (int i = 0; i < warm[k]; i++) run_ours(&o, kinds[k]);
        if (have_peer && (peer_run(&pr, kinds[k], warm[k], NULL, &np) < 0 ||
                          peer_run(&pr2, kinds[k], warm[k], NULL, &np2) < 0))
            have_peer = 0;
        for (int r = 0; r < ROUNDS; r++) {
            for (int i = 0; i < per_round[k]; i++) tu[nu++] = run_ours(&o, kinds[k]);
            if (have_peer && (peer_run(&pr, kinds[k], per_round[k], tp, &np) < 0 ||
                              peer_run(&pr2, kinds[k], per_round[k], tp2, &np2) < 0))
                have_peer = 0;
        }
        med_us[k] = median(tu, nu);
        med_them[k] = have_peer ? median(tp, np) : 0.0;
        med_them2[k] = have_peer ? median(tp2, np2) : 0.0;
    }
    if (have_peer) {
        peer_stop(&pr);
        peer_stop(&pr2);
    }

    double load = -1.0;
    FILE *la = fopen("/proc/loadavg", "r");
    if (la) {
        if (fscanf(la, "%lf", &load) != 1) load = -1.0;
        fclose(la);
    }
    /* The GEMM kernel family OpenBLAS chose for this CPU: it bounds every
     * figure below. */
    printf("pnbridge model benchmark, 1 thread, OpenBLAS %s kernels, load average %.2f\n",
           openblas_get_corename(), load);
    printf("connector: m %d, w0 %d, hidden", icfg.m, icfg.w0);
    for (int i = 0; i < icfg.n_hidden; i++)
        printf(" %dxK%d/d%d", icfg.hidden_width[i], icfg.hidden_kernel[i],
               icfg.hidden_dilation[i]);
    printf(", out K%d; context %d, gap %d (T %d); first layer %s\n", icfg.out_kernel,
           icfg.context, GAP, T, freeze ? "frozen" : "fine-tuned");
    printf("%-32s %9s %7s | %10s %7s %7s | %10s %7s %7s\n", "pass", "ours ms", "GF/s",
           "torch ms", "GF/s", "ratio", "AVX2 ms", "GF/s", "ratio");
    double ae_flop = 5.0 * 2.0 * B * AE_T * (double)acfg.m * NN_FEAT * acfg.w0;
    char name[64];
    snprintf(name, sizeof name, "connector inference, gap %d", GAP);
    row(name, med_us[0], nn_connector_flops(&icfg, 1, T), med_them[0], med_them2[0], have_peer);
    snprintf(name, sizeof name, "  two windows at once (mirror)");
    row(name, med_us[1], nn_connector_flops(&icfg, 2, T), med_them[1], med_them2[1], have_peer);
    snprintf(name, sizeof name, "  four at once (mirror, reverse)");
    row(name, med_us[2], nn_connector_flops(&icfg, 4, T), med_them[2], med_them2[2], have_peer);
    snprintf(name, sizeof name, "autoencoder step B=%d T=%d", B, AE_T);
    row(name, med_us[3], ae_flop, med_them[3], med_them2[3], have_peer);
    snprintf(name, sizeof name, "connector step B=%d T=%d", B, T);
    row(name, med_us[4], conn_train_flops(&ccfg, B, T), med_them[4], med_them2[4], have_peer);
    if (!have_peer) printf("(peer unavailable: /usr/bin/python3 with torch not found)\n");
    printf("medians over %d rounds: %d inference passes and %d training steps per side; "
           "ratio = torch ms / ours (> 1: ours is faster); torch: PyTorch as it comes "
           "(oneDNN on the widest vector unit), AVX2: the same held to AVX2 "
           "(DNNL_MAX_CPU_ISA), the kernels OpenBLAS runs here\n", ROUNDS, INFER_RUNS,
           per_round[3] * ROUNDS);

    nn_connector_free(&o.ic);
    nn_connector_free(&o.cc);
    nn_connector_free(&o.ic4);
    nn_ae_free(&o.ae);
    free(o.buf);
    free(tu);
    free(tp);
    free(tp2);
    return 0;
}
