#include "tests/support/play_client.h"

uint64_t pc_now_ns(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (uint64_t)ts.tv_sec * 1000000000u + (uint64_t)ts.tv_nsec;
}

void pc_sleep_ms(int ms)
{
    struct timespec ts = {ms / 1000, (long)(ms % 1000) * 1000000L};
    nanosleep(&ts, NULL);
}

const char *pc_tmpdir(void)
{
    static char dir[1024];
    const char *t = getenv("PNB_TEST_TMP");
    snprintf(dir, sizeof dir, "%s", t && *t ? t : "/tmp");
    mkdir(dir, 0777);
    return dir;
}

long pc_rss_kb(pid_t pid)
{
    char path[64], line[256];
    snprintf(path, sizeof path, "/proc/%d/status", (int)pid);
    FILE *f = fopen(path, "r");
    long kb = -1;
    if (!f) return -1;
    while (fgets(line, sizeof line, f))
        if (strncmp(line, "VmRSS:", 6) == 0) kb = atol(line + 6);
    fclose(f);
    return kb;
}

const char *pc_binary(void)
{
    const char *b = getenv("PNB_BINARY");
    return b && *b ? b : "./pnbridge";
}

size_t pc_read_stderr(const pc_proc *p, char *buf, size_t cap)
{
    FILE *f = fopen(p->errpath, "rb");
    size_t n = 0;
    if (f) {
        n = fread(buf, 1, cap - 1, f);
        fclose(f);
    }
    buf[n] = '\0';
    return n;
}

int pc_spawn_argv(pc_proc *p, const char *tag, const char *const *argv)
{
    memset(p, 0, sizeof *p);
    snprintf(p->errpath, sizeof p->errpath, "%s/%s.err", pc_tmpdir(), tag);
    posix_spawn_file_actions_t fa;
    posix_spawn_file_actions_init(&fa);
    posix_spawn_file_actions_addopen(&fa, 1, "/dev/null", O_WRONLY, 0);
    posix_spawn_file_actions_addopen(&fa, 2, p->errpath, O_WRONLY | O_CREAT | O_TRUNC, 0644);
    /* posix_spawnp's prototype predates const; it does not write argv. */
    int rc = posix_spawnp(&p->pid, argv[0], &fa, NULL, (char *const *)(uintptr_t)argv, environ);
    posix_spawn_file_actions_destroy(&fa);
    if (rc != 0) {
        fprintf(stderr, "cannot spawn %s: %s\n", argv[0], strerror(rc));
        p->pid = 0;
        return -1;
    }
    return 0;
}

int pc_spawn(pc_proc *p, const char *tag, const char *const *args, int wait_port)
{
    const char *argv[64];
    int n = 0;
    argv[n++] = pc_binary();
    for (int i = 0; args[i] && n < 63; i++) argv[n++] = args[i];
    argv[n] = NULL;
    if (pc_spawn_argv(p, tag, argv) != 0) return -1;
    if (!wait_port) return 0;
    if (pc_wait_line(p, "play: serving ", 10000) != 0) return -1;
    char buf[8192];
    pc_read_stderr(p, buf, sizeof buf);
    const char *line = strstr(buf, "play: serving ");
    const char *colon = line ? strchr(line, '\n') : NULL;
    if (!colon) return -1;
    while (colon > line && *colon != ':') colon--;
    p->port = atoi(colon + 1);
    return p->port > 0 ? 0 : -1;
}

int pc_wait_line(pc_proc *p, const char *needle, int timeout_ms)
{
    char buf[8192];
    for (int waited = 0; waited <= timeout_ms; waited += 10) {
        pc_read_stderr(p, buf, sizeof buf);
        const char *at = strstr(buf, needle);
        if (at && strchr(at, '\n')) return 0;
        int st;
        if (waitpid(p->pid, &st, WNOHANG) == p->pid) {
            p->reaped = 1;
            p->status = st;
            fprintf(stderr, "pnbridge exited early; its stderr:\n%s\n", buf);
            return -1;
        }
        pc_sleep_ms(10);
    }
    return -1;
}

int pc_wait(pc_proc *p, int timeout_ms)
{
    if (!p->pid) return -1;
    for (int waited = 0; !p->reaped; waited += 10) {
        if (waitpid(p->pid, &p->status, WNOHANG) == p->pid) {
            p->reaped = 1;
            break;
        }
        if (waited >= timeout_ms) {
            kill(p->pid, SIGKILL);
            waitpid(p->pid, &p->status, 0);
            p->reaped = 1;
            fprintf(stderr, "pnbridge did not exit within %d ms: killed\n", timeout_ms);
            return -1;
        }
        pc_sleep_ms(10);
    }
    return WIFEXITED(p->status) ? WEXITSTATUS(p->status) : -1;
}

int pc_stop(pc_proc *p, int sig, int timeout_ms)
{
    if (p->pid && !p->reaped) kill(p->pid, sig);
    return pc_wait(p, timeout_ms);
}

/* The sockets pc_free_port keeps bound; more than this many are left bound
 * (still distinct ports) until the process ends. */
static int held[16], nheld;

int pc_free_port(int *fd)
{
    int s = socket(AF_INET, SOCK_STREAM, 0);
    if (s < 0) return -1;
    if (fd) {
        int one = 1;
        setsockopt(s, SOL_SOCKET, SO_REUSEADDR, &one, sizeof one);
    }
    struct sockaddr_in a;
    memset(&a, 0, sizeof a);
    a.sin_family = AF_INET;
    a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    socklen_t len = sizeof a;
    if (bind(s, (struct sockaddr *)&a, sizeof a) != 0 ||
        getsockname(s, (struct sockaddr *)&a, &len) != 0) {
        close(s);
        return -1;
    }
    if (fd) *fd = s;
    else if (nheld < (int)PNB_ARRAY_LEN(held)) held[nheld++] = s;
    return ntohs(a.sin_port);
}

void pc_release_ports(void)
{
    while (nheld) close(held[--nheld]);
}

int pc_stamp_receives(int fd)
{
    int on = 1;
    return setsockopt(fd, SOL_SOCKET, SO_TIMESTAMPNS, &on, sizeof on);
}

ssize_t pc_recv_stamped(int fd, void *buf, size_t cap, uint64_t *at)
{
    struct iovec iov = {buf, cap};
    union {
        char b[CMSG_SPACE(sizeof(struct timespec))];
        struct cmsghdr align;
    } ctl;
    struct msghdr msg = {.msg_iov = &iov, .msg_iovlen = 1, .msg_control = ctl.b,
                         .msg_controllen = sizeof ctl.b};
    ssize_t r = recvmsg(fd, &msg, 0);
    struct timespec now;
    clock_gettime(CLOCK_REALTIME, &now);
    *at = (uint64_t)now.tv_sec * 1000000000ull + (uint64_t)now.tv_nsec;
    for (struct cmsghdr *cm = r > 0 ? CMSG_FIRSTHDR(&msg) : NULL; cm; cm = CMSG_NXTHDR(&msg, cm))
        if (cm->cmsg_level == SOL_SOCKET && cm->cmsg_type == SCM_TIMESTAMPNS) {
            struct timespec ts;
            memcpy(&ts, CMSG_DATA(cm), sizeof ts);
            *at = (uint64_t)ts.tv_sec * 1000000000ull + (uint64_t)ts.tv_nsec;
        }
    return r;
}

int pc_connect(int port, int rcvbuf)
{
    int fd = socket(AF_INET, SOCK_STREAM, 0);
    if (fd < 0) return -1;
    if (rcvbuf > 0) setsockopt(fd, SOL_SOCKET, SO_RCVBUF, &rcvbuf, sizeof rcvbuf);
    struct sockaddr_in a;
    memset(&a, 0, sizeof a);
    a.sin_family = AF_INET;
    a.sin_port = htons((uint16_t)port);
    a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    if (connect(fd, (struct sockaddr *)&a, sizeof a) != 0) {
        close(fd);
        return -1;
    }
    return fd;
}

int pc_on_frame(void *user, const pnb_axis_frame *fr)
{
    pc_stream *s = user;
    if (s->n == s->cap) {
        size_t nc = s->cap ? s->cap * 2 : 256;
        pc_frame *nf = realloc(s->f, nc * sizeof *nf);
        if (!nf) return 1;
        s->f = nf;
        s->cap = nc;
    }
    pc_frame *o = &s->f[s->n];
    memset(o, 0, sizeof *o);
    o->t_ns = s->t_now;
    o->format = fr->format;
    o->avatar_index = fr->avatar_index;
    o->frame_index = fr->frame_index;
    o->has_frame_index = fr->has_frame_index;
    o->with_disp = fr->with_disp;
    o->with_ref = fr->with_reference;
    o->nvalues = fr->nvalues;
    memcpy(o->name, fr->avatar_name, sizeof o->name);
    o->values = malloc((size_t)(fr->nvalues ? fr->nvalues : 1) * sizeof(float));
    if (!o->values) return 1;
    memcpy(o->values, fr->values, (size_t)fr->nvalues * sizeof(float));
    if (fr->format != PNB_AXIS_TEXT && fr->raw_len >= PNB_AXIS_HEADER_SIZE)
        memcpy(o->header, fr->raw, PNB_AXIS_HEADER_SIZE);
    s->n++;
    return 0;
}

int pc_collect(int fd, pnb_axis_decoder *d, pc_stream *s, int timeout_ms)
{
    static uint8_t buf[65536];
    pnb_err err = {0};
    for (;;) {
        if (s->max_frames && s->n >= s->max_frames) return 0;
        struct pollfd pfd = {fd, POLLIN, 0};
        int pr = poll(&pfd, 1, timeout_ms);
        if (pr <= 0) return 0;
        ssize_t r = read(fd, buf, sizeof buf);
        if (r <= 0) {
            s->eof = 1;
            return 0;
        }
        s->t_now = pc_now_ns();
        s->bytes += (uint64_t)r;
        for (ssize_t i = 0; i < r; i++) s->nul_bytes += buf[i] == 0;
        if (pnb_axis_decoder_push(d, buf, (size_t)r, pc_on_frame, s, &err) < 0) {
            fprintf(stderr, "decoder: %s\n", err.msg);
            return -1;
        }
    }
}

void pc_pump(int n, const int *fds, pnb_axis_decoder *const *ds, pc_stream *const *ss,
             int timeout_ms)
{
    static uint8_t buf[65536];
    struct pollfd pf[8];
    pnb_err err = {0};
    if (n > 8) n = 8;
    for (int k = 0; k < n; k++) pf[k] = (struct pollfd){fds[k], POLLIN, 0};
    if (poll(pf, (nfds_t)n, timeout_ms) <= 0) return;
    for (int k = 0; k < n; k++) {
        if (!(pf[k].revents & (POLLIN | POLLHUP))) continue;
        ssize_t r = read(fds[k], buf, sizeof buf);
        if (r <= 0) continue;
        ss[k]->t_now = pc_now_ns();
        ss[k]->bytes += (uint64_t)r;
        pnb_axis_decoder_push(ds[k], buf, (size_t)r, pc_on_frame, ss[k], &err);
    }
}

void pc_stream_free(pc_stream *s)
{
    for (size_t i = 0; i < s->n; i++) free(s->f[i].values);
    free(s->f);
    memset(s, 0, sizeof *s);
}
