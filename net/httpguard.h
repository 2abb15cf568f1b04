/* What the HTTP server checks before it lets a request reach the bridge
 * (issue 19's console and issue 23's DNS rebinding), without sockets:
 *
 * - Host: a request's Host header must name an address the server is
 *   reached at (its own address; when bound to a wildcard, every interface
 *   address and the machine's name; on loopback or a wildcard, localhost)
 *   with the server's port or none (an HTTP/1.0 client may leave it out;
 *   the name is what a rebinding page cannot fake), or a name given with
 *   --http-allow-host, with any port (a reverse proxy in front may use its
 *   own).  A page on another name that a DNS server rebinds to this
 *   machine sends its own name and is refused.  A request without Host
 *   (HTTP/1.0 only) passes: browsers always send one.
 * - Origin: when present it must be "http://" followed by the request's
 *   own Host: the console's page, and nothing else, may send commands.
 * - Tokens: a wrong token costs a delay that doubles with each failure of
 *   the connection and of its peer address (the larger counts), from
 *   NET_HTTP_GUARD_DELAY0_MS up to NET_HTTP_GUARD_DELAY_MAX_MS; an address
 *   without a failure for NET_HTTP_GUARD_FORGET_S is forgotten.
 * - Log lines about refusals are rate-limited: one a second per kind, the
 *   refusals left out counted into the next.
 *
 * Threads and ownership: a guard is a plain value owned by its server and
 * used on one thread; init allocates nothing.
 */
#ifndef NET_HTTPGUARD_H
#define NET_HTTPGUARD_H

#include <stddef.h>
#include <stdint.h>

#include "src/base/config.h"

#define NET_HTTP_GUARD_HOSTS 64
#define NET_HTTP_GUARD_IPS 64
#define NET_HTTP_GUARD_DELAY0_MS 250u
#define NET_HTTP_GUARD_DELAY_MAX_MS 8000u
#define NET_HTTP_GUARD_FORGET_S 900u

typedef struct net_http_guard_ip {
    char ip[64];
    unsigned fails;
    uint64_t last_ns;
} net_http_guard_ip;

/* Rate-limited logging: see net_http_guard_log_due. */
typedef struct net_http_guard_rate {
    uint64_t last_ns;
    unsigned left_out;
} net_http_guard_rate;

typedef struct net_http_guard {
    int port;
    int nhosts;
    int nown;                 /* hosts[0..nown) are the server's own addresses */
    char hosts[NET_HTTP_GUARD_HOSTS][PNB_HOST_MAX]; /* lower case, IPv6 without brackets */
    net_http_guard_ip ips[NET_HTTP_GUARD_IPS];
} net_http_guard;

/* Sets g up for a server bound to host:port (port the bound one), with
 * the extra names allow[0..nallow).  Names past NET_HTTP_GUARD_HOSTS are
 * left out; returns how many were. */
int net_http_guard_init(net_http_guard *g, const char *host, int port, const char *const *allow,
                        int nallow);

/* 1 when host (a Host header's value, NULL when absent) is one of g's. */
int net_http_guard_host_ok(const net_http_guard *g, const char *host);

/* 1 when origin (NULL when absent) is absent or "http://" + host,
 * compared without regard to case. */
int net_http_guard_origin_ok(const char *origin, const char *host);

/* A wrong token from peer address ip (a connection with conn_fails
 * failures before this one) at now_ns: counts it and returns the delay
 * before the answer, in ms. */
uint64_t net_http_guard_fail(net_http_guard *g, const char *ip, unsigned conn_fails,
                             uint64_t now_ns);

/* 1 when a line about this kind of refusal may be logged now; *left_out
 * gets how many were not logged since the last one (and is reset). */
int net_http_guard_log_due(net_http_guard_rate *r, uint64_t now_ns, unsigned *left_out);

#endif
