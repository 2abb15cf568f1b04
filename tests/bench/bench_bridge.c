/* Added latency through the bridge, beside ncat --broker and a bare floor
 * relay in the same run, and through two bridges joined by NATS.
 *
 * The bench is the upstream: it sends text frames of 354 values at 120 fps
 * on an absolute schedule, each carrying its sequence number as the first
 * value, and its reader processes (forked, so one clock and one send-stamp
 * table in shared memory) are every downstream client.  For each client
 * count it reports p50, p99 and max of (receive - send), frames lost by
 * clients, and the relay's CPU and RSS.
 *
 * Receive times are the kernel's (SO_TIMESTAMPNS on every client socket),
 * so a reader going through its many sockets one after another does not
 * count as latency.  Both stamps are CLOCK_REALTIME for that reason.
 *
 * The floor relay is the least any relay can do on this kernel: a plain
 * epoll loop that writes each chunk from upstream to every client with one
 * send() each.  What a real relay adds over it is its own cost; the rest is
 * the kernel's loopback TCP path, which on loopback runs inside the
 * writer's send() (the receiver's stamp is taken there).
 *
 * The NATS row is bridge A (--publish, no TCP clients) -> nats-server ->
 * bridge B (--upstream nats://) -> B's clients, all on this machine; beside
 * its latency it gives the CPU each frame costs A (publishing only) and the
 * server.  Its floor is the floor relay with a nats-server between its
 * reading and its writing half (one process speaking NATS's text protocol
 * by hand): what any relay through that server pays.  Both need
 * nats-server on PATH and are left out without it.
 *
 *   bench_bridge [--seconds S] [--counts 1,10,100,1000] [--readers K] [--pin]
 *                [--pnbridge PATH]
 */
#define _GNU_SOURCE 1
#include <arpa/inet.h>
#include <dirent.h>
#include <errno.h>
#include <fcntl.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <signal.h>
#include <spawn.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/epoll.h>
#include <sys/resource.h>
#include <sys/socket.h>
#include <sys/uio.h>
#include <sys/mman.h>
#include <sys/wait.h>
#include <sched.h>
#include <time.h>
#include <unistd.h>

#include "tests/support/play_client.h"

extern char **environ;

#define RATE 120.0
#define NVALUES 354
#define MAX_FRAMES 20000
#define MAX_READERS 16

static uint64_t now_ns(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_REALTIME, &ts);
    return (uint64_t)ts.tv_sec * 1000000000ull + (uint64_t)ts.tv_nsec;
}

static void sleep_ms(int ms)
{
    struct timespec ts = {ms / 1000, (long)(ms % 1000) * 1000000L};
    nanosleep(&ts, NULL);
}

static int connect_to(int port)
{
    int fd = socket(AF_INET, SOCK_STREAM, 0);
    struct sockaddr_in a = {.sin_family = AF_INET, .sin_port = htons((uint16_t)port),
                            .sin_addr.s_addr = htonl(INADDR_LOOPBACK)};
    if (connect(fd, (struct sockaddr *)&a, sizeof a) != 0) {
        close(fd);
        return -1;
    }
    int one = 1;
    setsockopt(fd, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one);
    return fd;
}

static int connect_retry(int port, int ms)
{
    for (int waited = 0; waited < ms; waited += 20) {
        int fd = connect_to(port);
        if (fd >= 0) return fd;
        sleep_ms(20);
    }
    return -1;
}

static pid_t spawn(char *const *argv)
{
    pid_t pid;
    posix_spawn_file_actions_t fa;
    posix_spawn_file_actions_init(&fa);
    posix_spawn_file_actions_addopen(&fa, 1, "/dev/null", O_WRONLY, 0);
    posix_spawn_file_actions_addopen(&fa, 2, "/dev/null", O_WRONLY, 0);
    int rc = posix_spawnp(&pid, argv[0], &fa, NULL, argv, environ);
    posix_spawn_file_actions_destroy(&fa);
    return rc == 0 ? pid : -1;
}

/* CPU seconds (user + system) and RSS (kB) of a process. */
static double cpu_s(pid_t pid)
{
    char path[64], buf[1024];
    snprintf(path, sizeof path, "/proc/%d/stat", (int)pid);
    FILE *f = fopen(path, "r");
    if (!f) return -1;
    size_t n = fread(buf, 1, sizeof buf - 1, f);
    fclose(f);
    buf[n] = 0;
    char *p = strrchr(buf, ')');
    if (!p) return -1;
    unsigned long ut = 0, st = 0;
    /* Fields after the name: state(3) ... utime(14) stime(15). */
    int field = 2;
    char *save = NULL;
    for (char *t = strtok_r(p + 1, " ", &save); t; t = strtok_r(NULL, " ", &save)) {
        field++;
        if (field == 14) ut = strtoul(t, NULL, 10);
        if (field == 15) {
            st = strtoul(t, NULL, 10);
            break;
        }
    }
    return (double)(ut + st) / (double)sysconf(_SC_CLK_TCK);
}

typedef struct client {
    int fd;
    char buf[65536];
    size_t len;
    long first_seq, last_seq, got;
} client;

static int cmp_u64(const void *a, const void *b)
{
    uint64_t x = *(const uint64_t *)a, y = *(const uint64_t *)b;
    return (x > y) - (x < y);
}

typedef struct result {
    double p50_us, p99_us, max_us;
    long lost, frames;
    double cpu_pct;
    long rss_kb;
    double pub_us_per_frame;     /* NATS: bridge A's CPU per frame sent */
    double server_us_per_frame;  /* NATS: nats-server's */
} result;

/* What the sender and the reader processes share (one MAP_SHARED block):
 * the send stamps, a stop flag, and each reader's counts.  Latencies go
 * in a second shared block, one slice per reader. */
typedef struct shared {
    volatile int stop;
    volatile int failed;
    uint64_t sent[MAX_FRAMES];
    struct {
        size_t nlat;
        long lost, got;
    } rd[MAX_READERS];
} shared;

static int make_frame(char *out, size_t cap, long seq)
{
    int n = snprintf(out, cap, "0 Avatar00 %ld", seq);
    for (int i = 1; i < NVALUES; i++)
        n += snprintf(out + n, cap - (size_t)n, " %.2f", (double)((seq * 7 + i * 13) % 36000) / 100.0 - 180.0);
    n += snprintf(out + n, cap - (size_t)n, " ||\r\n");
    return n;
}

/* Parses complete frames in c->buf, stamping latencies. */
static void drain(client *c, const uint64_t *sent, uint64_t now, uint64_t *lat, size_t *nlat,
                  size_t cap)
{
    size_t start = 0;
    for (;;) {
        char *end = memmem(c->buf + start, c->len - start, "||", 2);
        if (!end) break;
        const char *p = c->buf + start;
        while (p < end && *p != ' ') p++;       /* index */
        while (p < end && *p == ' ') p++;
        while (p < end && *p != ' ') p++;       /* name */
        long seq = strtol(p, NULL, 10);
        if (seq >= 0 && seq < MAX_FRAMES && sent[seq]) {
            if (c->first_seq < 0) c->first_seq = seq;
            c->last_seq = seq;
            c->got++;
            if (*nlat < cap) lat[(*nlat)++] = now - sent[seq];
        }
        start = (size_t)(end - c->buf) + 2;
    }
    memmove(c->buf, c->buf + start, c->len - start);
    c->len -= start;
}

static void pin_to(pid_t pid, int cpu)
{
    cpu_set_t set;
    CPU_ZERO(&set);
    CPU_SET(cpu, &set);
    sched_setaffinity(pid, sizeof set, &set);
}

/* Every thread of process pid on cpu: a relay's own threads (libnats' and
 * the Go runtime's in nats-server) would otherwise stay where they were,
 * and the threads they start inherit the mask. */
static void pin_all(pid_t pid, int cpu)
{
    char dir[64];
    snprintf(dir, sizeof dir, "/proc/%d/task", (int)pid);
    DIR *d = opendir(dir);
    if (!d) {
        pin_to(pid, cpu);
        return;
    }
    for (struct dirent *e; (e = readdir(d));)
        if (e->d_name[0] != '.') pin_to((pid_t)atoi(e->d_name), cpu);
    closedir(d);
}

/* A reader process: `count` clients of the relay, read until told to stop;
 * latencies into lat (cap entries), counts into sh->rd[r].  Exits. */
static void reader_main(shared *sh, int r, int port, int count, long frames, uint64_t *lat,
                        size_t cap, int ready_fd)
{
    client *cl = calloc((size_t)count, sizeof *cl);
    int ep = epoll_create1(0);
    for (int i = 0; i < count; i++) {
        cl[i].fd = connect_retry(port, 5000);
        cl[i].first_seq = cl[i].last_seq = -1;
        if (cl[i].fd < 0) {
            sh->failed = 1;
            _exit(1);
        }
        fcntl(cl[i].fd, F_SETFL, O_NONBLOCK);
        pc_stamp_receives(cl[i].fd);
        struct epoll_event ev = {.events = EPOLLIN, .data.u32 = (uint32_t)i};
        epoll_ctl(ep, EPOLL_CTL_ADD, cl[i].fd, &ev);
    }
    if (write(ready_fd, "r", 1) != 1) _exit(1);
    size_t nlat = 0;
    struct epoll_event evs[256];
    while (!sh->stop) {
        int ne = epoll_wait(ep, evs, 256, 20);
        for (int e = 0; e < ne; e++) {
            client *c = &cl[evs[e].data.u32];
            for (;;) {
                uint64_t rx;
                ssize_t rd = pc_recv_stamped(c->fd, c->buf + c->len, sizeof c->buf - c->len, &rx);
                if (rd <= 0) break;
                c->len += (size_t)rd;
                drain(c, sh->sent, rx, lat, &nlat, cap);
            }
        }
    }
    long lost = 0, got = 0;
    for (int i = 0; i < count; i++) {
        /* Frames from the first one it saw to the last sent. */
        long want = cl[i].first_seq < 0 ? frames : frames - cl[i].first_seq + 1;
        lost += want - cl[i].got;
        got += cl[i].got;
        close(cl[i].fd);
    }
    sh->rd[r].nlat = nlat;
    sh->rd[r].lost = lost;
    sh->rd[r].got = got;
    _exit(0);
}

#define FLOOR_CLIENTS 4096

/* A floor relay's new client, when there is room (TCP_NODELAY). */
static void floor_accept(int lfd, int *fds, int *n)
{
    int fd = accept(lfd, NULL, NULL);
    if (fd < 0) return;
    if (*n == FLOOR_CLIENTS) {
        close(fd);
        return;
    }
    int one = 1;
    setsockopt(fd, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one);
    fds[(*n)++] = fd;
}

/* One send() of the chunk to each client; one whose socket is full is
 * closed. */
static void floor_send(int *fds, int n, const char *buf, size_t len)
{
    for (int i = 0; i < n; i++) {
        if (fds[i] < 0) continue;
        if (send(fds[i], buf, len, MSG_DONTWAIT | MSG_NOSIGNAL) != (ssize_t)len) {
            close(fds[i]);
            fds[i] = -1;
        }
    }
}

/* The floor: the least a relay can do.  One process, a plain epoll loop,
 * every chunk read from upstream written to every client with one send()
 * each; a client whose socket is full is closed.  No framing, no
 * libuv. */
static void floor_main(int up_port, int lfd)
{
    int up = connect_retry(up_port, 5000);
    if (up < 0) _exit(1);
    int ep = epoll_create1(0);
    struct epoll_event ev = {.events = EPOLLIN, .data.fd = -1};
    epoll_ctl(ep, EPOLL_CTL_ADD, lfd, &ev);
    ev.data.fd = -2;
    epoll_ctl(ep, EPOLL_CTL_ADD, up, &ev);
    static int fds[FLOOR_CLIENTS];
    static char buf[65536];
    int n = 0;
    for (;;) {
        struct epoll_event evs[16];
        int ne = epoll_wait(ep, evs, 16, -1);
        for (int e = 0; e < ne; e++) {
            if (evs[e].data.fd == -1) {
                floor_accept(lfd, fds, &n);
                continue;
            }
            ssize_t rd = read(up, buf, sizeof buf);
            if (rd <= 0) _exit(0);
            floor_send(fds, n, buf, (size_t)rd);
        }
    }
}

/* The floor through NATS: the floor relay, but each chunk from upstream is
 * published to the nats-server on ns_port and what a subscription of the
 * same process gets back is written to the clients. */
static void nats_floor_main(int up_port, int lfd, int ns_port)
{
    int up = connect_retry(up_port, 5000);
    int pub = connect_retry(ns_port, 5000), sub = connect_retry(ns_port, 5000);
    if (up < 0 || pub < 0 || sub < 0) _exit(1);
    static const char hello[] = "CONNECT {\"verbose\":false}\r\n";
    static const char subscribe[] = "CONNECT {\"verbose\":false}\r\nSUB f 1\r\n";
    if (write(pub, hello, sizeof hello - 1) < 0 || write(sub, subscribe, sizeof subscribe - 1) < 0)
        _exit(1);
    int ep = epoll_create1(0);
    int watch[4] = {lfd, up, sub, pub};
    for (int i = 0; i < 4; i++) {
        struct epoll_event ev = {.events = EPOLLIN, .data.fd = watch[i]};
        epoll_ctl(ep, EPOLL_CTL_ADD, watch[i], &ev);
    }
    static int fds[FLOOR_CLIENTS];
    static char buf[65536], in[1 << 20];
    size_t inlen = 0;
    int n = 0;
    for (;;) {
        struct epoll_event evs[16];
        int ne = epoll_wait(ep, evs, 16, -1);
        for (int e = 0; e < ne; e++) {
            int fd = evs[e].data.fd;
            if (fd == lfd) {
                floor_accept(lfd, fds, &n);
            } else if (fd == up) {
                ssize_t rd = read(up, buf, sizeof buf);
                if (rd <= 0) _exit(0);
                char head[64];
                int hl = snprintf(head, sizeof head, "PUB f %zd\r\n", rd);
                struct iovec iov[3] = {{head, (size_t)hl}, {buf, (size_t)rd}, {"\r\n", 2}};
                if (writev(pub, iov, 3) < 0) _exit(1);
            } else if (fd == pub) {
                /* INFO, and the server's PINGs, which want a PONG. */
                ssize_t rd = read(pub, buf, sizeof buf);
                if (rd <= 0) _exit(1);
                if (memmem(buf, (size_t)rd, "PING", 4) && write(pub, "PONG\r\n", 6) < 0) _exit(1);
            } else {
                ssize_t rd = read(sub, in + inlen, sizeof in - inlen);
                if (rd <= 0) _exit(1);
                inlen += (size_t)rd;
                size_t at = 0;
                for (;;) {
                    char *eol = memmem(in + at, inlen - at, "\r\n", 2);
                    if (!eol) break;
                    size_t hl = (size_t)(eol - (in + at)) + 2;
                    if (strncmp(in + at, "MSG ", 4) != 0) {
                        if (strncmp(in + at, "PING", 4) == 0 && write(sub, "PONG\r\n", 6) < 0)
                            _exit(1);
                        at += hl;
                        continue;
                    }
                    *eol = 0; /* the header line alone holds the length, last */
                    size_t len = strtoul(strrchr(in + at, ' ') + 1, NULL, 10);
                    *eol = '\r';
                    if (inlen - at < hl + len + 2) break;
                    floor_send(fds, n, in + at + hl, len);
                    at += hl + len + 2;
                }
                memmove(in, in + at, inlen - at);
                inlen -= at;
            }
        }
    }
}

/* nats-server on a free loopback port, accepting: its pid (-1). */
static pid_t start_nats_server(int *port)
{
    *port = pc_free_port(NULL);
    pc_release_ports();
    char nsp[16];
    snprintf(nsp, sizeof nsp, "%d", *port);
    char *sv[] = {"nats-server", "-a", "127.0.0.1", "-p", nsp, NULL};
    pid_t pid = spawn(sv);
    int fd = pid > 0 ? connect_retry(*port, 5000) : -1;
    if (fd < 0) return -1;
    close(fd);
    return pid;
}

/* The NATS relay: nats-server, bridge B subscribed to it with its text
 * listener on down_port, then bridge A on the bench's upstream publishing
 * to it.  The pids into *srv, *b; A's is returned (-1). */
static pid_t start_nats_relay(const char *bin, int up_port, int down_port, pid_t *srv, pid_t *b)
{
    int ns_port;
    char url[64], upstream[64], listen_arg[64];
    *b = -1;
    if ((*srv = start_nats_server(&ns_port)) < 0) return -1;
    snprintf(url, sizeof url, "nats://127.0.0.1:%d/bench", ns_port);
    snprintf(upstream, sizeof upstream, "127.0.0.1:%d", up_port);
    snprintf(listen_arg, sizeof listen_arg, "text:127.0.0.1:%d", down_port);
    char *bv[] = {(char *)(uintptr_t)bin, "run", "--upstream", url, "--listen", listen_arg,
                  "--control", "off", "--http", "off", "--max-clients", "2000", "--model", "none",
                  "--hold-ms", "0", NULL};
    char *av[] = {(char *)(uintptr_t)bin, "run", "--upstream", upstream, "--listen", "off",
                  "--control", "off", "--http", "off", "--model", "none", "--publish", url, NULL};
    *b = spawn(bv);
    int fd = *b > 0 ? connect_retry(down_port, 5000) : -1;
    if (fd < 0) return -1;
    close(fd);
    return spawn(av);
}

static int have_nats_server(void)
{
    return system("command -v nats-server >/dev/null 2>&1") == 0;
}

/* One measurement: relay "pnbridge", "ncat", "floor", "nats" or "natsfloor", n clients in
 * `readers` processes, seconds s.  With pin, the relay runs on CPU 0 and
 * the bench (sender and readers) on CPU 1. */
static int measure(const char *relay, const char *bin, int n, int readers, int pin, double s,
                   result *r)
{
    int up_port = pc_free_port(NULL), down_port = pc_free_port(NULL);
    pc_release_ports();
    int lfd = -1, src = -1, dfd = -1;
    pid_t pid, nats_srv = -1, nats_b = -1;
    char upstream[64], listen_arg[64], dport[16];
    snprintf(dport, sizeof dport, "%d", down_port);
    if (strcmp(relay, "ncat") != 0) {
        lfd = socket(AF_INET, SOCK_STREAM, 0);
        int one = 1;
        setsockopt(lfd, SOL_SOCKET, SO_REUSEADDR, &one, sizeof one);
        struct sockaddr_in a = {.sin_family = AF_INET, .sin_port = htons((uint16_t)up_port),
                                .sin_addr.s_addr = htonl(INADDR_LOOPBACK)};
        if (bind(lfd, (struct sockaddr *)&a, sizeof a) != 0 || listen(lfd, 4) != 0) return -1;
    }
    if (strcmp(relay, "pnbridge") == 0) {
        snprintf(upstream, sizeof upstream, "127.0.0.1:%d", up_port);
        snprintf(listen_arg, sizeof listen_arg, "text:127.0.0.1:%d", down_port);
        char *argv[] = {(char *)(uintptr_t)bin, "run", "--upstream", upstream, "--listen", listen_arg,
                              "--control", "off", "--http", "off", "--max-clients", "2000",
                        "--max-clients-per-ip", "0", "--model", "none", NULL};
        pid = spawn(argv);
    } else if (strcmp(relay, "nats") == 0) {
        pid = start_nats_relay(bin, up_port, down_port, &nats_srv, &nats_b);
    } else if (strcmp(relay, "floor") == 0 || strcmp(relay, "natsfloor") == 0) {
        int ns_port = 0;
        if (relay[0] == 'n' && (nats_srv = start_nats_server(&ns_port)) < 0) return -1;
        dfd = socket(AF_INET, SOCK_STREAM, 0);
        int one = 1;
        setsockopt(dfd, SOL_SOCKET, SO_REUSEADDR, &one, sizeof one);
        struct sockaddr_in a = {.sin_family = AF_INET, .sin_port = htons((uint16_t)down_port),
                                .sin_addr.s_addr = htonl(INADDR_LOOPBACK)};
        if (bind(dfd, (struct sockaddr *)&a, sizeof a) != 0 || listen(dfd, 4096) != 0) return -1;
        pid = fork();
        if (pid == 0 && ns_port) nats_floor_main(up_port, dfd, ns_port);
        if (pid == 0) floor_main(up_port, dfd);
        close(dfd);
    } else {
        char *argv[] = {"/usr/bin/ncat", "--broker", "--listen", "127.0.0.1", dport,
                              "--max-conns", "2000", NULL};
        pid = spawn(argv);
        src = connect_retry(down_port, 5000);
    }
    if (pid > 0 && lfd >= 0) {
        src = accept(lfd, NULL, NULL);
        int one2 = 1;
        setsockopt(src, IPPROTO_TCP, TCP_NODELAY, &one2, sizeof one2);
    }
    if (pid < 0 || src < 0) {
        fprintf(stderr, "cannot start %s\n", relay);
        if (pid > 0) kill(pid, SIGKILL);
        if (nats_b > 0) kill(nats_b, SIGKILL);
        if (nats_srv > 0) kill(nats_srv, SIGKILL);
        return -1;
    }
    if (pin) {
        /* The relay is every process between the bench's sender and its
         * readers: for NATS, bridge A, nats-server and bridge B. */
        pin_all(pid, 0);
        if (nats_srv > 0) pin_all(nats_srv, 0);
        if (nats_b > 0) pin_all(nats_b, 0);
        pin_to(0, 1);
    }

    long frames = (long)(s * RATE);
    size_t per_client = (size_t)(RATE * s * 1.1) + 64;
    size_t cap_total = per_client * (size_t)n;
    shared *sh = mmap(NULL, sizeof *sh, PROT_READ | PROT_WRITE, MAP_SHARED | MAP_ANONYMOUS, -1, 0);
    uint64_t *lat = mmap(NULL, cap_total * sizeof *lat, PROT_READ | PROT_WRITE,
                         MAP_SHARED | MAP_ANONYMOUS, -1, 0);
    if (sh == MAP_FAILED || lat == MAP_FAILED) return -1;
    memset(sh, 0, sizeof *sh);
    int ready[2];
    if (pipe(ready) != 0) return -1;
    pid_t rpid[MAX_READERS];
    size_t slice[MAX_READERS];
    int given = 0;
    for (int i = 0; i < readers; i++) {
        int count = n / readers + (i < n % readers);
        slice[i] = (size_t)given * per_client;
        rpid[i] = fork();
        if (rpid[i] == 0)
            reader_main(sh, i, down_port, count, frames, lat + slice[i], (size_t)count * per_client,
                        ready[1]);
        given += count;
    }
    for (int i = 0; i < readers; i++) {
        char b;
        if (read(ready[0], &b, 1) != 1 || sh->failed) {
            fprintf(stderr, "%s: a reader cannot connect its clients\n", relay);
            return -1;
        }
    }
    close(ready[0]);
    close(ready[1]);
    sleep_ms(300);

    static char frame[8192];
    uint64_t period = (uint64_t)(1e9 / RATE), t0 = now_ns() + 10000000ull;
    double cpu0 = cpu_s(pid);
    double cpu_b0 = nats_b > 0 ? cpu_s(nats_b) : 0, cpu_s0 = nats_srv > 0 ? cpu_s(nats_srv) : 0;
    for (long k = 1; k <= frames; k++) {
        uint64_t due = t0 + (uint64_t)k * period;
        int len = make_frame(frame, sizeof frame, k);
        uint64_t now = now_ns();
        if (due > now + 200000) {
            struct timespec ts = {(time_t)((due - now - 100000) / 1000000000ull),
                                  (long)((due - now - 100000) % 1000000000ull)};
            nanosleep(&ts, NULL);
        }
        while (now_ns() < due) {
        }
        sh->sent[k] = now_ns();
        ssize_t w = write(src, frame, (size_t)len);
        if (w != len) fprintf(stderr, "short write to the relay\n");
    }
    sleep_ms(200);
    double cpu1 = cpu_s(pid);
    r->rss_kb = pc_rss_kb(pid);
    r->cpu_pct = 100.0 * (cpu1 - cpu0) / ((double)(now_ns() - t0) * 1e-9);
    r->pub_us_per_frame = r->server_us_per_frame = 0;
    if (nats_srv > 0) r->server_us_per_frame = (cpu_s(nats_srv) - cpu_s0) * 1e6 / (double)frames;
    if (nats_b > 0) {
        /* The row's CPU and RSS are B's, which serves the clients; A's and
         * the server's are per frame. */
        double wall = (double)(now_ns() - t0) * 1e-9;
        r->pub_us_per_frame = (cpu1 - cpu0) * 1e6 / (double)frames;
        r->cpu_pct = 100.0 * (cpu_s(nats_b) - cpu_b0) / wall;
        r->rss_kb = pc_rss_kb(nats_b);
    }
    sh->stop = 1;
    for (int i = 0; i < readers; i++) waitpid(rpid[i], NULL, 0);
    r->lost = 0;
    r->frames = 0;
    size_t nlat = 0;
    for (int i = 0; i < readers; i++) {
        r->lost += sh->rd[i].lost;
        r->frames += sh->rd[i].got;
        memmove(lat + nlat, lat + slice[i], sh->rd[i].nlat * sizeof *lat);
        nlat += sh->rd[i].nlat;
    }
    qsort(lat, nlat, sizeof *lat, cmp_u64);
    r->p50_us = nlat ? (double)lat[nlat / 2] / 1e3 : -1;
    r->p99_us = nlat ? (double)lat[(size_t)((double)nlat * 0.99)] / 1e3 : -1;
    r->max_us = nlat ? (double)lat[nlat - 1] / 1e3 : -1;
    kill(pid, SIGTERM);
    waitpid(pid, NULL, 0);
    for (int i = 0; i < 2; i++) {
        pid_t q = i ? nats_srv : nats_b;
        if (q <= 0) continue;
        kill(q, SIGTERM);
        waitpid(q, NULL, 0);
    }
    close(src);
    if (lfd >= 0) close(lfd);
    munmap(sh, sizeof *sh);
    munmap(lat, cap_total * sizeof *lat);
    if (pin) {
        cpu_set_t all;
        CPU_ZERO(&all);
        for (int c = 0; c < CPU_SETSIZE; c++) CPU_SET(c, &all);
        sched_setaffinity(0, sizeof all, &all);
    }
    return 0;
}

static void usage(void)
{
    fprintf(stderr, "usage: bench_bridge [--seconds S] [--counts 1,10,100,1000] [--readers K] "
                    "[--pin] [--pnbridge PATH]\n"
                    "  --readers K  reader processes for the clients (default: 1, or 2 from 100 "
                    "clients up)\n"
                    "  --pin        the relay (every thread of its processes: for NATS, A, the\n"
                    "               server and B) on CPU 0, the bench on CPU 1\n");
}

int main(int argc, char **argv)
{
    double seconds = 5;
    const char *counts = "1,10,100,1000";
    const char *bin = getenv("PNB_BINARY");
    int readers_opt = 0, pin = 0;
    if (!bin) bin = "build/pnbridge";
    for (int i = 1; i < argc; i++) {
        if (strcmp(argv[i], "--seconds") == 0 && i + 1 < argc) seconds = atof(argv[++i]);
        else if (strcmp(argv[i], "--counts") == 0 && i + 1 < argc) counts = argv[++i];
        else if (strcmp(argv[i], "--readers") == 0 && i + 1 < argc) readers_opt = atoi(argv[++i]);
        else if (strcmp(argv[i], "--pin") == 0) pin = 1;
        else if (strcmp(argv[i], "--pnbridge") == 0 && i + 1 < argc) bin = argv[++i];
        else {
            usage();
            return 2;
        }
    }
    if (seconds <= 0 || seconds * RATE >= MAX_FRAMES || readers_opt < 0 ||
        readers_opt > MAX_READERS) {
        usage();
        return 2;
    }
    if (access("/usr/bin/ncat", X_OK) != 0) {
        fprintf(stderr, "bench_bridge: /usr/bin/ncat not found (apt-get install ncat)\n");
        return 1;
    }
    struct rlimit rl;
    getrlimit(RLIMIT_NOFILE, &rl);
    rl.rlim_cur = rl.rlim_max;
    setrlimit(RLIMIT_NOFILE, &rl);
    signal(SIGPIPE, SIG_IGN);
    printf("added latency, upstream send -> kernel receive at the client, 120 fps, %d values, "
           "text, %.0f s each%s\n",
           NVALUES, seconds, pin ? ", relay pinned to CPU 0 and the bench to CPU 1" : "");
    printf("floor: one epoll loop writing each upstream chunk to every client (no framing, "
           "no libuv)\n");
    int nats = have_nats_server();
    if (nats)
        printf("nats: bridge A --publish -> nats-server -> bridge B --upstream nats:// -> B's "
               "clients; CPU%% and RSS are B's, A and srv are CPU us per frame; nfloor: the "
               "floor with nats-server between its halves; added: p99 over pnbridge's, "
               "nfloor's over floor's\n");
    else
        printf("nats: left out (nats-server is not on PATH)\n");
    printf("%8s %3s | %-8s %7s %7s %7s %7s %5s %7s | %-5s %7s %7s %7s %7s %5s | %-5s %7s %7s "
           "%5s | %-18s",
           "clients", "rd", "relay", "p50 us", "p99 us", "max us", "lost", "CPU%", "RSS kB",
           "peer", "p50 us", "p99 us", "max us", "lost", "CPU%", "floor", "p50 us", "p99 us",
           "lost", "p99 vs ncat, floor");
    if (nats)
        printf(" | %-4s %7s %7s %7s %7s %5s %7s %5s %5s | %-6s %7s %7s %5s | %s", "nats",
               "p50 us", "p99 us", "max us", "lost", "CPU%", "RSS kB", "A us", "srv", "nfloor",
               "p50 us", "p99 us", "lost", "added p99 us");
    printf("\n");
    char list[256];
    snprintf(list, sizeof list, "%s", counts);
    char *save = NULL;
    for (char *t = strtok_r(list, ",", &save); t; t = strtok_r(NULL, ",", &save)) {
        int n = atoi(t);
        if (n < 1) {
            usage();
            return 2;
        }
        int readers = readers_opt ? readers_opt : (n >= 100 ? 2 : 1);
        if (readers > n) readers = n;
        result a, b, c, d, e;
        if (measure("pnbridge", bin, n, readers, pin, seconds, &a) != 0) return 1;
        if (measure("ncat", bin, n, readers, pin, seconds, &b) != 0) return 1;
        if (measure("floor", bin, n, readers, pin, seconds, &c) != 0) return 1;
        if (nats && (measure("nats", bin, n, readers, pin, seconds, &d) != 0 ||
                     measure("natsfloor", bin, n, readers, pin, seconds, &e) != 0))
            return 1;
        char ratio[32];
        snprintf(ratio, sizeof ratio, "%.3f, %.2f", b.p99_us > 0 ? a.p99_us / b.p99_us : 0,
                 c.p99_us > 0 ? a.p99_us / c.p99_us : 0);
        printf("%8d %3d | %-8s %7.0f %7.0f %7.0f %7ld %5.1f %7ld | %-5s %7.0f %7.0f %7.0f %7ld "
               "%5.1f | %-5s %7.0f %7.0f %5ld | %-18s",
               n, readers, "pnbridge", a.p50_us, a.p99_us, a.max_us, a.lost, a.cpu_pct, a.rss_kb,
               "ncat", b.p50_us, b.p99_us, b.max_us, b.lost, b.cpu_pct, "floor", c.p50_us,
               c.p99_us, c.lost, ratio);
        if (nats)
            printf(" | %-4s %7.0f %7.0f %7.0f %7ld %5.1f %7ld %5.1f %5.1f | %-6s %7.0f %7.0f %5ld "
                   "| %.0f, %.0f",
                   "nats", d.p50_us, d.p99_us, d.max_us, d.lost, d.cpu_pct, d.rss_kb,
                   d.pub_us_per_frame, d.server_us_per_frame, "nfloor", e.p50_us, e.p99_us,
                   e.lost, d.p99_us - a.p99_us, e.p99_us - c.p99_us);
        printf("\n");
        fflush(stdout);
    }
    return 0;
}
