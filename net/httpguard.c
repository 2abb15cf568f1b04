/* The HTTP server's checks: see net/httpguard.h. */
#include "net/httpguard.h"

#include <ctype.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <strings.h>
#include <unistd.h>

#include <uv.h>

/* Adds name in lower case, IPv6 brackets and a zone ("%eth0") removed;
 * 0, or -1 when the table is full. */
static int add_host(net_http_guard *g, const char *name)
{
    size_t n = strlen(name);
    if (n >= 2 && name[0] == '[' && name[n - 1] == ']') {
        name++;
        n -= 2;
    }
    const char *zone = memchr(name, '%', n);
    if (zone) n = (size_t)(zone - name);
    if (n == 0 || n >= PNB_HOST_MAX) return 0;
    char low[PNB_HOST_MAX];
    for (size_t i = 0; i < n; i++) low[i] = (char)tolower((unsigned char)name[i]);
    low[n] = '\0';
    for (int i = 0; i < g->nhosts; i++)
        if (strcmp(g->hosts[i], low) == 0) return 0;
    if (g->nhosts == NET_HTTP_GUARD_HOSTS) return -1;
    memcpy(g->hosts[g->nhosts++], low, n + 1);
    return 0;
}

static int is_wildcard(const char *host)
{
    return !*host || strcmp(host, "0.0.0.0") == 0 || strcmp(host, "::") == 0 ||
           strcmp(host, "[::]") == 0 || strcmp(host, "*") == 0;
}

int net_http_guard_init(net_http_guard *g, const char *host, int port, const char *const *allow,
                        int nallow)
{
    memset(g, 0, sizeof *g);
    g->port = port;
    int left = 0;
    int wild = is_wildcard(host);
    if (!wild) left -= add_host(g, host);
    if (wild || pnb_host_is_loopback(host)) {
        left -= add_host(g, "localhost");
        left -= add_host(g, "127.0.0.1");
        left -= add_host(g, "::1");
    }
    if (wild) {
        /* Every address a client can reach the server at, and the name the
         * machine gives itself. */
        uv_interface_address_t *ifs = NULL;
        int nifs = 0;
        if (uv_interface_addresses(&ifs, &nifs) == 0) {
            for (int i = 0; i < nifs; i++) {
                char name[64] = "";
                if (ifs[i].address.address4.sin_family == AF_INET)
                    uv_ip4_name(&ifs[i].address.address4, name, sizeof name);
                else
                    uv_ip6_name(&ifs[i].address.address6, name, sizeof name);
                left -= add_host(g, name);
            }
            uv_free_interface_addresses(ifs, nifs);
        }
        char me[256];
        if (gethostname(me, sizeof me) == 0) {
            me[sizeof me - 1] = '\0';
            left -= add_host(g, me);
        }
    }
    g->nown = g->nhosts;
    for (int i = 0; i < nallow; i++) left -= add_host(g, allow[i]);
    return left;
}

int net_http_guard_host_ok(const net_http_guard *g, const char *host)
{
    if (!host) return 1;
    /* "name", "name:port", "[v6]" or "[v6]:port". */
    const char *end, *port = NULL;
    if (host[0] == '[') {
        const char *close = strchr(host, ']');
        if (!close) return 0;
        if (close[1] == ':') port = close + 2;
        else if (close[1]) return 0;
        end = close + 1;
    } else {
        const char *colon = strchr(host, ':');
        if (colon && strchr(colon + 1, ':')) return 0; /* an IPv6 address needs brackets */
        end = colon ? colon : host + strlen(host);
        if (colon) port = colon + 1;
    }
    long p = 80;
    if (port) {
        char *stop = NULL;
        if (!isdigit((unsigned char)*port)) return 0;
        p = strtol(port, &stop, 10);
        if (*stop || p < 1 || p > 65535) return 0;
    }
    char name[PNB_HOST_MAX];
    const char *from = host[0] == '[' ? host + 1 : host;
    size_t n = (size_t)(end - from) - (host[0] == '[');
    if (n == 0 || n >= sizeof name) return 0;
    for (size_t i = 0; i < n; i++) name[i] = (char)tolower((unsigned char)from[i]);
    name[n] = '\0';
    /* A fully qualified name may end in a dot. */
    if (n > 1 && name[n - 1] == '.') name[n - 1] = '\0';
    for (int i = 0; i < g->nhosts; i++)
        if (strcmp(g->hosts[i], name) == 0) return i >= g->nown || !port || p == g->port;
    return 0;
}

int net_http_guard_origin_ok(const char *origin, const char *host)
{
    if (!origin) return 1;
    if (!host || strncmp(origin, "http://", 7) != 0) return 0;
    return strcasecmp(origin + 7, host) == 0;
}

uint64_t net_http_guard_fail(net_http_guard *g, const char *ip, unsigned conn_fails,
                             uint64_t now_ns)
{
    net_http_guard_ip *slot = NULL, *oldest = &g->ips[0];
    for (int i = 0; i < NET_HTTP_GUARD_IPS; i++) {
        net_http_guard_ip *e = &g->ips[i];
        if (e->fails && now_ns - e->last_ns > (uint64_t)NET_HTTP_GUARD_FORGET_S * 1000000000u)
            e->fails = 0;
        if (e->fails && strcmp(e->ip, ip) == 0) slot = e;
        if (!e->fails || (oldest->fails && e->last_ns < oldest->last_ns)) oldest = e;
    }
    if (!slot) {
        /* A full table gives the oldest address's place away: an attacker
         * with many addresses then meets the per-connection delay only. */
        slot = oldest;
        slot->fails = 0;
        snprintf(slot->ip, sizeof slot->ip, "%s", ip);
    }
    slot->fails++;
    slot->last_ns = now_ns;
    unsigned n = conn_fails + 1 > slot->fails ? conn_fails + 1 : slot->fails;
    uint64_t ms = NET_HTTP_GUARD_DELAY0_MS;
    for (unsigned i = 1; i < n && ms < NET_HTTP_GUARD_DELAY_MAX_MS; i++) ms *= 2;
    return ms < NET_HTTP_GUARD_DELAY_MAX_MS ? ms : NET_HTTP_GUARD_DELAY_MAX_MS;
}

int net_http_guard_log_due(net_http_guard_rate *r, uint64_t now_ns, unsigned *left_out)
{
    if (r->last_ns && now_ns - r->last_ns < 1000000000u) {
        r->left_out++;
        return 0;
    }
    r->last_ns = now_ns ? now_ns : 1;
    *left_out = r->left_out;
    r->left_out = 0;
    return 1;
}
