/* Helpers for the end-to-end tests of `pnbridge play`: start the binary
 * with its stderr in a file, find the port it listens on from its startup
 * line, connect plain blocking sockets, and collect decoded frames with
 * their arrival times.  Everything is static: each test includes it once.
 */
#ifndef PNB_TESTS_PLAY_CLIENT_H
#define PNB_TESTS_PLAY_CLIENT_H

#include <arpa/inet.h>
#include <errno.h>
#include <fcntl.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <poll.h>
#include <signal.h>
#include <spawn.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <time.h>
#include <unistd.h>

#include "src/axis/axis.h"

extern char **environ;

static inline uint64_t pc_now_ns(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (uint64_t)ts.tv_sec * 1000000000u + (uint64_t)ts.tv_nsec;
}

static inline void pc_sleep_ms(int ms)
{
    struct timespec ts = {ms / 1000, (long)(ms % 1000) * 1000000L};
    nanosleep(&ts, NULL);
}

/* The scratch folder for this test (created), from PNB_TEST_TMP. */
static inline const char *pc_tmpdir(void)
{
    static char dir[1024];
    const char *t = getenv("PNB_TEST_TMP");
    snprintf(dir, sizeof dir, "%s", t && *t ? t : "/tmp");
    mkdir(dir, 0777);
    return dir;
}

/* The resident set of a process in kB (VmRSS), or -1. */
static inline long pc_rss_kb(pid_t pid)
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

static inline const char *pc_binary(void)
{
    const char *b = getenv("PNB_BINARY");
    return b && *b ? b : "./pnbridge";
}

typedef struct pc_proc {
    pid_t pid;
    char errpath[1200];   /* the child's stderr */
    int port;             /* from the startup line, or 0 */
    int status;           /* wait status once reaped */
    int reaped;
} pc_proc;

/* Reads the child's stderr file into buf (NUL-terminated). */
static inline size_t pc_read_stderr(const pc_proc *p, char *buf, size_t cap)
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

/* Starts `pnbridge ARGS...` (args NULL-terminated, without the binary) with
 * stderr in TMP/tag.err.  With wait_port, waits up to 10 s for the
 * "play: serving ... on HOST:PORT" line and parses the port; returns 0 when
 * it came (or when not waiting), -1 otherwise. */
static inline int pc_spawn(pc_proc *p, const char *tag, const char *const *args, int wait_port)
{
    memset(p, 0, sizeof *p);
    snprintf(p->errpath, sizeof p->errpath, "%s/%s.err", pc_tmpdir(), tag);
    const char *argv[64];
    int n = 0;
    argv[n++] = pc_binary();
    for (int i = 0; args[i] && n < 63; i++) argv[n++] = args[i];
    argv[n] = NULL;
    posix_spawn_file_actions_t fa;
    posix_spawn_file_actions_init(&fa);
    posix_spawn_file_actions_addopen(&fa, 1, "/dev/null", O_WRONLY, 0);
    posix_spawn_file_actions_addopen(&fa, 2, p->errpath, O_WRONLY | O_CREAT | O_TRUNC, 0644);
    int rc = posix_spawn(&p->pid, argv[0], &fa, NULL, (char *const *)(void *)argv, environ);
    posix_spawn_file_actions_destroy(&fa);
    if (rc != 0) {
        fprintf(stderr, "cannot spawn %s: %s\n", argv[0], strerror(rc));
        p->pid = 0;
        return -1;
    }
    if (!wait_port) return 0;
    char buf[8192];
    for (int tries = 0; tries < 1000; tries++) {
        pc_read_stderr(p, buf, sizeof buf);
        const char *line = strstr(buf, "play: serving ");
        const char *nl = line ? strchr(line, '\n') : NULL;
        if (nl) {
            const char *colon = nl;
            while (colon > line && *colon != ':') colon--;
            p->port = atoi(colon + 1);
            return p->port > 0 ? 0 : -1;
        }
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

/* Waits up to timeout_ms for the child to exit; returns its exit code, or
 * -1 if it is still running (then it is killed) or died by a signal. */
static inline int pc_wait(pc_proc *p, int timeout_ms)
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

static inline int pc_stop(pc_proc *p, int sig, int timeout_ms)
{
    if (p->pid && !p->reaped) kill(p->pid, sig);
    return pc_wait(p, timeout_ms);
}

/* A blocking TCP connection to 127.0.0.1:port, or -1.  rcvbuf > 0 shrinks
 * the receive buffer (a slow client). */
/* Asks the kernel to stamp each received chunk on fd (SO_TIMESTAMPNS), for
 * pc_recv_stamped.  Returns 0 or -1. */
static inline int pc_stamp_receives(int fd)
{
    int on = 1;
    return setsockopt(fd, SOL_SOCKET, SO_TIMESTAMPNS, &on, sizeof on);
}

/* recv() into buf (cap bytes); *at gets the kernel's receive time of the
 * chunk in ns (CLOCK_REALTIME) when fd stamps receives, else the time of
 * the call's return.  A reader that is itself late to read then still
 * sees when the bytes arrived.  Returns recv's result. */
static inline ssize_t pc_recv_stamped(int fd, void *buf, size_t cap, uint64_t *at)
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

static inline int pc_connect(int port, int rcvbuf)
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

/* One received frame, copied out of the decoder. */
typedef struct pc_frame {
    uint64_t t_ns;            /* arrival of the read that completed it */
    pnb_axis_format format;
    uint32_t avatar_index, frame_index;
    int has_frame_index, with_disp, with_ref, nvalues;
    char name[PNB_AXIS_NAME_MAX];
    float *values;            /* (nvalues) owned */
    uint8_t header[PNB_AXIS_HEADER_SIZE]; /* binary frames: the raw header */
} pc_frame;

typedef struct pc_stream {
    pc_frame *f;
    size_t n, cap;
    uint64_t bytes;
    uint64_t t_now;           /* arrival time of the chunk being decoded */
    uint64_t nul_bytes;       /* NUL bytes seen anywhere in text streams */
    int eof;                  /* the server closed the connection */
    size_t max_frames;        /* stop after this many (0: no limit) */
} pc_stream;

static inline int pc_on_frame(void *user, const pnb_axis_frame *fr)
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

/* Reads from fd into s until EOF, until max_frames frames, or until
 * timeout_ms passes without data.  Returns 0, or -1 on a decoder error. */
static inline int pc_collect(int fd, pnb_axis_decoder *d, pc_stream *s, int timeout_ms)
{
    static uint8_t buf[65536];
    pnb_err err = {{0}};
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

/* One poll over n sockets (up to 8): whatever each has is read and decoded
 * into its stream, stamped with the read's time.  Waits at most
 * timeout_ms for the first data. */
static inline void pc_pump(int n, const int *fds, pnb_axis_decoder *const *ds, pc_stream *const *ss,
                           int timeout_ms)
{
    static uint8_t buf[65536];
    struct pollfd pf[8];
    pnb_err err = {{0}};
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

static inline void pc_stream_free(pc_stream *s)
{
    for (size_t i = 0; i < s->n; i++) free(s->f[i].values);
    free(s->f);
    memset(s, 0, sizeof *s);
}

#endif
