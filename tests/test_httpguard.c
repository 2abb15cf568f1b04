/* The HTTP server's checks without sockets (net/httpguard.h): Host against
 * the server's addresses and the allowed names, Origin against Host, the
 * growing delay for wrong tokens, and the refusal log's rate. */
#include "net/httpguard.h"
#include "tests/support/check.h"

static void test_host(void)
{
    net_http_guard g;
    const char *const allow[] = {"Studio.Example"};
    CHECK_INT(net_http_guard_init(&g, "127.0.0.1", 7080, allow, 1), 0);
    const char *ok[] = {NULL, "127.0.0.1:7080", "localhost:7080", "LOCALHOST:7080", "[::1]:7080",
                        "studio.example", "studio.example:8443", "studio.example.:80",
                        "127.0.0.1", "localhost"};
    for (size_t i = 0; i < sizeof ok / sizeof ok[0]; i++)
        CHECK_MSG(net_http_guard_host_ok(&g, ok[i]), "Host %s refused", ok[i] ? ok[i] : "(none)");
    const char *bad[] = {"evil.example:7080", "evil.example", "127.0.0.1:7081", "127.0.0.1:", "",
                         "127.0.0.1:7080x", "::1:7080", "[::1", "[::1]x", "localhost:99999",
                         "127.0.0.1.evil.example:7080", "studio.example.evil:80",
                         "localhost:+7080"};
    for (size_t i = 0; i < sizeof bad / sizeof bad[0]; i++)
        CHECK_MSG(!net_http_guard_host_ok(&g, bad[i]), "Host %s let in", bad[i]);

    /* Port 80 may be left out; a wildcard serves every interface, loopback too. */
    CHECK_INT(net_http_guard_init(&g, "0.0.0.0", 80, NULL, 0), 0);
    CHECK(net_http_guard_host_ok(&g, "127.0.0.1"));
    CHECK(net_http_guard_host_ok(&g, "localhost:80"));
    CHECK(!net_http_guard_host_ok(&g, "rebind.example"));
    /* Bound to one LAN address: only it. */
    CHECK_INT(net_http_guard_init(&g, "192.0.2.7", 7080, NULL, 0), 0);
    CHECK(net_http_guard_host_ok(&g, "192.0.2.7:7080"));
    CHECK(!net_http_guard_host_ok(&g, "localhost:7080"));
}

static void test_origin(void)
{
    CHECK(net_http_guard_origin_ok(NULL, "127.0.0.1:7080"));
    CHECK(net_http_guard_origin_ok("http://127.0.0.1:7080", "127.0.0.1:7080"));
    CHECK(net_http_guard_origin_ok("HTTP://LOCALHOST:7080", "localhost:7080") == 0);
    CHECK(net_http_guard_origin_ok("http://Localhost:7080", "localhost:7080"));
    CHECK(!net_http_guard_origin_ok("null", "127.0.0.1:7080"));
    CHECK(!net_http_guard_origin_ok("https://127.0.0.1:7080", "127.0.0.1:7080"));
    CHECK(!net_http_guard_origin_ok("http://127.0.0.1:7080.evil", "127.0.0.1:7080"));
    CHECK(!net_http_guard_origin_ok("http://127.0.0.1:7080", NULL));
}

static void test_delay(void)
{
    net_http_guard g;
    net_http_guard_init(&g, "127.0.0.1", 7080, NULL, 0);
    uint64_t s = 1000000000u, t = 5 * s;
    /* One connection: 250, 500, 1000 ms ... */
    CHECK_INT((int)net_http_guard_fail(&g, "10.0.0.1", 0, t), 250);
    CHECK_INT((int)net_http_guard_fail(&g, "10.0.0.1", 1, t), 500);
    CHECK_INT((int)net_http_guard_fail(&g, "10.0.0.1", 2, t), 1000);
    /* A new connection from the same address goes on from there. */
    CHECK_INT((int)net_http_guard_fail(&g, "10.0.0.1", 0, t), 2000);
    /* Another address starts afresh, and the growth stops at the cap. */
    CHECK_INT((int)net_http_guard_fail(&g, "10.0.0.2", 0, t), 250);
    CHECK_INT((int)net_http_guard_fail(&g, "10.0.0.2", 40, t), (int)NET_HTTP_GUARD_DELAY_MAX_MS);
    /* An address quiet long enough is forgotten. */
    t += (uint64_t)(NET_HTTP_GUARD_FORGET_S + 1) * s;
    CHECK_INT((int)net_http_guard_fail(&g, "10.0.0.1", 0, t), 250);
    /* A full table gives the oldest place away, and nothing breaks. */
    for (int i = 0; i < 3 * NET_HTTP_GUARD_IPS; i++) {
        char ip[32];
        snprintf(ip, sizeof ip, "10.1.%d.%d", i / 250, i % 250);
        CHECK_INT((int)net_http_guard_fail(&g, ip, 0, t + (uint64_t)i), 250);
    }
}

static void test_rate(void)
{
    net_http_guard_rate r = {0};
    unsigned left = 99;
    uint64_t s = 1000000000u;
    CHECK(net_http_guard_log_due(&r, 10 * s, &left));
    CHECK_INT((int)left, 0);
    for (int i = 0; i < 40; i++)
        CHECK(!net_http_guard_log_due(&r, 10 * s + (uint64_t)i * 1000, &left));
    CHECK(net_http_guard_log_due(&r, 11 * s + 1, &left));
    CHECK_INT((int)left, 40);
}

int main(void)
{
    test_host();
    test_origin();
    test_delay();
    test_rate();
    return check_summary("test_httpguard");
}
