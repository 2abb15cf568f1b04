/* Listener helpers for the control channel and the HTTP server: see
 * net/listen.h. */
#include "net/listen.h"

#include <stdio.h>
#include <stdlib.h>
#include <string.h>

static void sockaddr_text(const struct sockaddr_storage *ss, char *buf, size_t cap)
{
    char ip[64] = "?";
    if (ss->ss_family == AF_INET) {
        const struct sockaddr_in *a = (const struct sockaddr_in *)(const void *)ss;
        uv_ip4_name(a, ip, sizeof ip);
        snprintf(buf, cap, "%s:%d", ip, ntohs(a->sin_port));
    } else if (ss->ss_family == AF_INET6) {
        const struct sockaddr_in6 *a = (const struct sockaddr_in6 *)(const void *)ss;
        uv_ip6_name(a, ip, sizeof ip);
        snprintf(buf, cap, "[%s]:%d", ip, ntohs(a->sin6_port));
    } else {
        snprintf(buf, cap, "?");
    }
}

/* A literal, or else one blocking lookup: this runs once at start-up,
 * before the loop serves anyone. */
static int resolve(uv_loop_t *loop, const char *host, int port, struct sockaddr_storage *ss)
{
    memset(ss, 0, sizeof *ss);
    if (uv_ip4_addr(host, port, (struct sockaddr_in *)(void *)ss) == 0) return 0;
    if (uv_ip6_addr(host, port, (struct sockaddr_in6 *)(void *)ss) == 0) return 0;
    struct addrinfo hints;
    memset(&hints, 0, sizeof hints);
    hints.ai_family = AF_UNSPEC;
    hints.ai_socktype = SOCK_STREAM;
    hints.ai_flags = AI_PASSIVE;
    uv_getaddrinfo_t req;
    int rc = uv_getaddrinfo(loop, &req, NULL, host, NULL, &hints);
    if (rc < 0) return rc;
    rc = UV_EAI_NONAME;
    for (struct addrinfo *ai = req.addrinfo; ai; ai = ai->ai_next) {
        if (ai->ai_family != AF_INET && ai->ai_family != AF_INET6) continue;
        memcpy(ss, ai->ai_addr, ai->ai_addrlen);
        if (ai->ai_family == AF_INET)
            ((struct sockaddr_in *)(void *)ss)->sin_port = htons((uint16_t)port);
        else
            ((struct sockaddr_in6 *)(void *)ss)->sin6_port = htons((uint16_t)port);
        rc = 0;
        break;
    }
    uv_freeaddrinfo(req.addrinfo);
    return rc;
}

int net_listen_tcp(uv_loop_t *loop, uv_tcp_t *tcp, const char *host, int port,
                   uv_connection_cb cb, char *addr, size_t cap, int *inited, pnb_err *err)
{
    *inited = 0;
    const char *l = strchr(host, ':') ? "[" : "", *r = *l ? "]" : "";
    struct sockaddr_storage ss;
    int rc = resolve(loop, host, port, &ss);
    if (rc < 0)
        return pnb_err_set(err, "cannot listen on %s%s%s:%d: %s", l, host, r, port,
                           uv_strerror(rc));
    if ((rc = uv_tcp_init(loop, tcp)) < 0)
        return pnb_err_set(err, "cannot listen on %s%s%s:%d: %s", l, host, r, port,
                           uv_strerror(rc));
    *inited = 1;
    /* libuv reports most bind errors (EADDRINUSE) at listen time. */
    rc = uv_tcp_bind(tcp, (const struct sockaddr *)&ss,
                     ss.ss_family == AF_INET6 ? UV_TCP_IPV6ONLY : 0);
    if (rc == 0) rc = uv_listen((uv_stream_t *)tcp, 128, cb);
    if (rc < 0)
        return pnb_err_set(err, "cannot listen on %s%s%s:%d: %s", l, host, r, port,
                           uv_strerror(rc));
    struct sockaddr_storage bound;
    int blen = (int)sizeof bound;
    memset(&bound, 0, sizeof bound);
    if (uv_tcp_getsockname(tcp, (struct sockaddr *)&bound, &blen) == 0)
        sockaddr_text(&bound, addr, cap);
    else
        snprintf(addr, cap, "%s%s%s:%d", l, host, r, port);
    return 0;
}

void net_peer_name(const uv_tcp_t *tcp, char *buf, size_t cap)
{
    struct sockaddr_storage ss;
    int len = (int)sizeof ss;
    memset(&ss, 0, sizeof ss);
    if (uv_tcp_getpeername(tcp, (struct sockaddr *)&ss, &len) == 0) sockaddr_text(&ss, buf, cap);
    else snprintf(buf, cap, "?");
}

uint64_t net_env_ms(const char *name, uint64_t def)
{
    const char *v = getenv(name);
    if (!v || !*v) return def;
    char *end = NULL;
    unsigned long long n = strtoull(v, &end, 10);
    if (*end || v[0] == '-' || n < 1 || n > 86400000ull) return def;
    return (uint64_t)n;
}
