/* Driving a `pnbridge run` from a test: free ports, the startup line, one
 * control-channel request.  Header-only, after tests/play_client.h. */
#ifndef PNB_TESTS_BRIDGE_CLIENT_H
#define PNB_TESTS_BRIDGE_CLIENT_H

#include "tests/play_client.h"

/* Waits for the bridge's startup line; returns its first listener port. */
static inline int wait_run(pc_proc *p)
{
    char buf[8192];
    for (int i = 0; i < 1500; i++) {
        pc_read_stderr(p, buf, sizeof buf);
        const char *s = strstr(buf, "binary on 127.0.0.1:");
        if (s) return atoi(s + strlen("binary on 127.0.0.1:"));
        pc_sleep_ms(10);
    }
    fprintf(stderr, "run did not start:\n%s\n", buf);
    return -1;
}

/* A free port; the socket stays bound (closed later) so that two calls
 * give two different ports. */
static int held[4], nheld;
static inline int free_port(void)
{
    int fd = socket(AF_INET, SOCK_STREAM, 0);
    if (nheld < 4) held[nheld++] = fd;
    struct sockaddr_in a;
    memset(&a, 0, sizeof a);
    a.sin_family = AF_INET;
    a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    socklen_t l = sizeof a;
    if (bind(fd, (struct sockaddr *)&a, sizeof a) != 0 ||
        getsockname(fd, (struct sockaddr *)&a, &l) != 0)
        return -1;
    return ntohs(a.sin_port);
}

/* One control request; the reply line into buf. */
static inline int control(int port, const char *req, char *buf, size_t cap)
{
    int fd = pc_connect(port, 0);
    if (fd < 0) return -1;
    size_t n = strlen(req);
    if (write(fd, req, n) != (ssize_t)n || write(fd, "\n", 1) != 1) {
        close(fd);
        return -1;
    }
    size_t got = 0;
    while (got + 1 < cap) {
        struct pollfd p = {fd, POLLIN, 0};
        if (poll(&p, 1, 5000) <= 0) break;
        ssize_t r = read(fd, buf + got, cap - 1 - got);
        if (r <= 0) break;
        got += (size_t)r;
        if (memchr(buf, '\n', got)) break;
    }
    buf[got] = 0;
    close(fd);
    return got ? 0 : -1;
}

/* Closes the sockets free_port kept bound, before the ports are used. */
static inline void free_ports_release(void)
{
    while (nheld) close(held[--nheld]);
}

#endif
