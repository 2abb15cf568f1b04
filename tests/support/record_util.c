#include "tests/support/record_util.h"

#include <math.h>

const char *ru_bin;
char ru_tmp[2048];

int64_t ru_now_ns(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (int64_t)ts.tv_sec * 1000000000LL + ts.tv_nsec;
}

void ru_sleep_ms(int ms)
{
    struct timespec ts = {ms / 1000, (long)(ms % 1000) * 1000000L};
    while (nanosleep(&ts, &ts) != 0 && errno == EINTR) {
    }
}

const char *ru_path(const char *fmt, ...)
{
    static char bufs[64][4096];
    static int k;
    char name[1024];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(name, sizeof name, fmt, ap);
    va_end(ap);
    k = (k + 1) % 64;
    snprintf(bufs[k], sizeof bufs[k], "%s/%s", ru_tmp, name);
    return bufs[k];
}

int ru_init(const char *name)
{
    ru_bin = getenv("PNB_BINARY");
    if (!ru_bin || access(ru_bin, X_OK) != 0) {
        printf("SKIP: PNB_BINARY not set or not executable\n");
        return CHECK_SKIP;
    }
    const char *t = getenv("PNB_TEST_TMP");
    if (!t || !*t) t = "/tmp";
    mkdir(t, 0755);
    snprintf(ru_tmp, sizeof ru_tmp, "%s/%s.%d", t, name, (int)getpid());
    mkdir(ru_tmp, 0755);
    signal(SIGPIPE, SIG_IGN);
    return 0;
}

void ru_cleanup(void)
{
    if (check_fail_count || !ru_tmp[0]) return;
    DIR *d = opendir(ru_tmp);
    if (!d) return;
    struct dirent *e;
    char p[4096 + 256];
    while ((e = readdir(d)) != NULL) {
        if (!strcmp(e->d_name, ".") || !strcmp(e->d_name, "..")) continue;
        snprintf(p, sizeof p, "%s/%s", ru_tmp, e->d_name);
        unlink(p);
    }
    closedir(d);
    rmdir(ru_tmp);
}

int ru_play_port(const char *errlog, double timeout_s)
{
    int64_t end = ru_now_ns() + (int64_t)(timeout_s * 1e9);
    while (ru_now_ns() < end) {
        char *t = tu_slurp(errlog, NULL);
        char *line = t ? strstr(t, "play: serving ") : NULL;
        char *nl = line ? strchr(line, '\n') : NULL;
        if (nl) {
            *nl = '\0';
            char *colon = strrchr(line, ':');
            int port = colon ? atoi(colon + 1) : -1;
            free(t);
            return port > 0 ? port : -1;
        }
        free(t);
        ru_sleep_ms(5);
    }
    return -1;
}

pid_t ru_spawn(const char *const argv[], const char *errlog, long fsize_limit)
{
    pid_t pid = fork();
    if (pid != 0) return pid;
    int e = open(errlog, O_WRONLY | O_CREAT | O_TRUNC, 0644);
    int n = open("/dev/null", O_RDWR);
    if (e >= 0) dup2(e, 2);
    if (n >= 0) {
        dup2(n, 1);
        dup2(n, 0);
    }
    if (fsize_limit > 0) {
        struct rlimit lim;
        getrlimit(RLIMIT_FSIZE, &lim);
        lim.rlim_cur = (rlim_t)fsize_limit;
        setrlimit(RLIMIT_FSIZE, &lim);
    }
    signal(SIGPIPE, SIG_DFL);
    /* execv's prototype predates const; it does not write argv. */
    execv(argv[0], (char *const *)(uintptr_t)argv);
    _exit(127);
}

int ru_wait(pid_t pid, double timeout_s)
{
    int64_t end = ru_now_ns() + (int64_t)(timeout_s * 1e9);
    for (;;) {
        int st;
        pid_t r = waitpid(pid, &st, WNOHANG);
        if (r == pid) return WIFEXITED(st) ? WEXITSTATUS(st) : 128 + WTERMSIG(st);
        if (r < 0) return -1;
        if (ru_now_ns() > end) {
            /* SIGTERM first, so that a stuck recorder still logs its end. */
            kill(pid, SIGTERM);
            for (int i = 0; i < 200 && waitpid(pid, &st, WNOHANG) == 0; i++) ru_sleep_ms(10);
            kill(pid, SIGKILL);
            waitpid(pid, &st, 0);
            fprintf(stderr, "  process %d timed out after %.1f s\n", (int)pid, timeout_s);
            return -1;
        }
        ru_sleep_ms(5);
    }
}

int ru_run(const char *const argv[], const char *errlog, double timeout_s)
{
    pid_t pid = ru_spawn(argv, errlog, 0);
    return pid < 0 ? -1 : ru_wait(pid, timeout_s);
}

void ru_show_log(const char *what, const char *errlog)
{
    char *t = tu_slurp(errlog, NULL);
    fprintf(stderr, "---- %s (%s)\n%s----\n", what, errlog, t ? t : "(none)\n");
    free(t);
}

int ru_wait_file(const char *path, double timeout_s)
{
    int64_t end = ru_now_ns() + (int64_t)(timeout_s * 1e9);
    while (access(path, F_OK) != 0) {
        if (ru_now_ns() > end) return -1;
        ru_sleep_ms(5);
    }
    return 0;
}

int ru_write_synthetic(const char *path, pnb_layout layout, double rate, int frames, int seed)
{
    pnb_motion m;
    pnb_err err = {0};
    memset(&m, 0, sizeof m);
    if (pnb_skeleton_builtin(&m.skel, PNB_SKEL_PN, layout, &err) != 0) return -1;
    m.nframes = frames;
    m.rate = rate;
    m.frame_time = 1.0 / rate;
    m.values = malloc((size_t)frames * (size_t)m.skel.nchannels * sizeof *m.values);
    if (!m.values) return -1;
    for (int k = 0; k < frames; k++)
        for (int c = 0; c < m.skel.nchannels; c++)
            m.values[(size_t)k * (size_t)m.skel.nchannels + (size_t)c] =
                (float)(40.0 * sin(0.05 * k * (1 + c % 5) + 0.3 * c + seed) +
                        (c < 3 ? 90.0 : 0.0) + 1e-3 * c);
    int rc = pnb_bvh_write_file(path, &m, &err);
    if (rc != 0) fprintf(stderr, "  %s\n", err.msg);
    pnb_motion_free(&m);
    return rc;
}

int ru_read(const char *path, pnb_motion *m, int lenient)
{
    pnb_err err = {0};
    pnb_bvh_opts o = {.lenient = lenient, .warning = {0}};
    if (pnb_bvh_read(path, m, &o, &err) != 0) {
        fprintf(stderr, "  read %s: %s\n", path, err.msg);
        return -1;
    }
    return 0;
}

int ru_frame_eq(const float *a, const float *src, int n, double rel_tol)
{
    if (rel_tol < 0) return memcmp(a, src, (size_t)n * sizeof *a) == 0;
    for (int i = 0; i < n; i++)
        if (fabs((double)a[i] - (double)src[i]) > rel_tol * fabs((double)src[i]) + 1e-30)
            return 0;
    return 1;
}

int ru_match_loop(const pnb_motion *rec, int from, int to, const pnb_motion *src,
                  double rel_tol)
{
    const int C = src->skel.nchannels, N = src->nframes;
    if (rec->skel.nchannels != C) {
        fprintf(stderr, "  channels %d vs source %d\n", rec->skel.nchannels, C);
        return -1;
    }
    if (from >= to) return 0;
    int best = -1, best_len = -1;
    for (int off = 0; off < N; off++) {
        int j = from;
        while (j < to && ru_frame_eq(rec->values + (size_t)j * (size_t)C,
                                     src->values + (size_t)((off + j - from) % N) * (size_t)C,
                                     C, rel_tol))
            j++;
        if (j == to) return off;
        if (j - from > best_len) {
            best_len = j - from;
            best = off;
        }
    }
    fprintf(stderr, "  frames %d..%d: best source offset %d matches only %d frames\n", from,
            to, best, best_len);
    return -1;
}
