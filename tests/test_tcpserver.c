/* The broadcast TCP server (net/tcpserver.h), in process over loopback: a
 * reading client gets every message while a stalled one is skipped to the
 * newest whole messages (or closed, under the close policy); listen errors
 * read as one clear line; everything closes and uv_loop_close succeeds. */
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <uv.h>

#include "net/tcpserver.h"
#include "tests/support/check.h"

#define MSG_LEN 1000
#define NMSG 12000     /* 12 MB in all, far beyond the kernel buffers plus the cap */
#define PER_TICK 50

typedef struct tclient {
    uv_tcp_t tcp;
    uv_connect_t creq;
    uint8_t *data;
    size_t len, cap;
    int connected, eof, closed;
} tclient;

typedef struct fixture {
    uv_loop_t loop;
    uv_timer_t driver;
    net_tcpserver *srv;
    net_overflow policy;
    tclient a, b;       /* a reads at once; b stalls until phase 2 */
    int phase, sent, done;
    net_tcpserver_stats stats;  /* copied just before the server closes */
    uint64_t phase_start;
    char log[8192];
    size_t loglen;
} fixture;

static void on_log(void *user, const char *line)
{
    fixture *fx = user;
    int n = snprintf(fx->log + fx->loglen, sizeof fx->log - fx->loglen, "%s\n", line);
    if (n > 0 && fx->loglen + (size_t)n < sizeof fx->log) fx->loglen += (size_t)n;
}

static void make_msg(uint8_t *m, uint32_t seq)
{
    memcpy(m, &seq, 4);
    for (int i = 4; i < MSG_LEN; i++) m[i] = (uint8_t)(seq * 31u + (uint32_t)i);
}

/* Splits a received stream into messages: returns the count, or -1 when a
 * message is damaged or cut (the stream must be whole messages only, except
 * that with cut_tail the last one may be incomplete: a client closed with a
 * write in flight gets that write's first bytes). */
static long parse_msgs(const tclient *c, uint32_t *seqs, size_t max, int cut_tail)
{
    if (c->len % MSG_LEN && !cut_tail) return -1;
    size_t n = c->len / MSG_LEN;
    uint8_t want[MSG_LEN];
    for (size_t i = 0; i < n && i < max; i++) {
        uint32_t seq;
        memcpy(&seq, c->data + i * MSG_LEN, 4);
        make_msg(want, seq);
        if (memcmp(want, c->data + i * MSG_LEN, MSG_LEN) != 0) return -1;
        seqs[i] = seq;
    }
    return (long)n;
}

static void on_alloc(uv_handle_t *h, size_t suggested, uv_buf_t *buf)
{
    tclient *c = h->data;
    (void)suggested;
    if (c->cap - c->len < 65536) {
        size_t nc = c->cap ? c->cap * 2 : 1 << 20;
        uint8_t *nd = realloc(c->data, nc);
        if (nd) {
            c->data = nd;
            c->cap = nc;
        }
    }
    *buf = uv_buf_init((char *)c->data + c->len, (unsigned)(c->cap - c->len));
}

static void on_client_closed(uv_handle_t *h)
{
    tclient *c = h->data;
    c->closed = 1;
}

static void on_read(uv_stream_t *s, ssize_t n, const uv_buf_t *buf)
{
    tclient *c = s->data;
    (void)buf;
    if (n > 0) c->len += (size_t)n;
    else if (n < 0) {
        c->eof = 1;
        uv_close((uv_handle_t *)&c->tcp, on_client_closed);
    }
}

static void on_connect(uv_connect_t *req, int status)
{
    tclient *c = req->data;
    CHECK_INT(status, 0);
    c->connected = status == 0;
}

static void client_start(fixture *fx, tclient *c, int read_now)
{
    struct sockaddr_in addr;
    uv_ip4_addr("127.0.0.1", net_tcpserver_port(fx->srv), &addr);
    uv_tcp_init(&fx->loop, &c->tcp);
    c->tcp.data = c;
    c->creq.data = c;
    /* The stalled client is simply not read from.  (Shrinking its receive
     * buffer would not help: below the loopback MSS the sender waits for
     * window probes and the flush at the end would crawl.) */
    (void)read_now;
    uv_tcp_connect(&c->creq, &c->tcp, (const struct sockaddr *)&addr, on_connect);
}

static void on_server_done(void *arg)
{
    fixture *fx = arg;
    fx->done = 1;
    fx->srv = NULL;
}

static void on_drive(uv_timer_t *t)
{
    fixture *fx = t->data;
    uint64_t now = uv_now(&fx->loop);
    if (now - fx->phase_start > 10000) {
        CHECK_MSG(0, "phase %d timed out (done %d, a.eof %d, b.eof %d, a %zu, b %zu bytes)", fx->phase, fx->done, fx->a.eof, fx->b.eof, fx->a.len, fx->b.len);
        if (fx->srv) net_tcpserver_close(fx->srv, 0, on_server_done, fx);
        fx->phase = 4;
    }
    switch (fx->phase) {
    case 0: /* both connected and accepted */
        if (fx->a.connected && fx->b.connected && net_tcpserver_nclients(fx->srv) == 2) {
            uv_read_start((uv_stream_t *)&fx->a.tcp, on_alloc, on_read);
            fx->phase = 1;
            fx->phase_start = now;
        }
        break;
    case 1: { /* broadcast */
        uint8_t m[MSG_LEN];
        for (int i = 0; i < PER_TICK && fx->sent < NMSG; i++) {
            make_msg(m, (uint32_t)fx->sent++);
            CHECK_INT(net_tcpserver_broadcast(fx->srv, m, sizeof m), 0);
        }
        if (fx->sent == NMSG) {
            fx->phase = 2;
            fx->phase_start = now;
        }
        break;
    }
    case 2: /* a gets everything while b is still stalled */
        if (fx->a.len >= (size_t)NMSG * MSG_LEN) {
            fx->stats = *net_tcpserver_get_stats(fx->srv);
            if (!fx->b.closed && !uv_is_closing((uv_handle_t *)&fx->b.tcp))
                uv_read_start((uv_stream_t *)&fx->b.tcp, on_alloc, on_read);
            net_tcpserver_close(fx->srv, 3000, on_server_done, fx);
            fx->phase = 3;
            fx->phase_start = now;
        }
        break;
    case 3:
        if (fx->done && fx->a.eof && fx->b.eof) fx->phase = 4;
        break;
    default: break;
    }
    if (fx->phase == 4) {
        uv_timer_stop(t);
        uv_close((uv_handle_t *)t, NULL);
        if (!uv_is_closing((uv_handle_t *)&fx->a.tcp))
            uv_close((uv_handle_t *)&fx->a.tcp, on_client_closed);
        if (!uv_is_closing((uv_handle_t *)&fx->b.tcp))
            uv_close((uv_handle_t *)&fx->b.tcp, on_client_closed);
    }
}

static net_tcpserver_stats run(fixture *fx, net_overflow policy)
{
    memset(fx, 0, sizeof *fx);
    fx->policy = policy;
    uv_loop_init(&fx->loop);
    net_tcpserver_opts o = {.host = "127.0.0.1", .port = 0, .pending_cap = 64 * 1024,
                            .overflow = policy, .log = on_log, .log_user = fx};
    pnb_err err = {0};
    CHECK_INT(net_tcpserver_start(&fx->loop, &o, &fx->srv, &err), 0);
    if (!fx->srv) return fx->stats;
    CHECK(net_tcpserver_port(fx->srv) > 0);
    /* Broadcasting to nobody is counted and costs nothing. */
    CHECK_INT(net_tcpserver_broadcast(fx->srv, "x", 1), 0);
    client_start(fx, &fx->a, 1);
    client_start(fx, &fx->b, 0);
    uv_timer_init(&fx->loop, &fx->driver);
    fx->driver.data = fx;
    fx->phase_start = uv_now(&fx->loop);
    uv_timer_start(&fx->driver, on_drive, 1, 1);
    uv_run(&fx->loop, UV_RUN_DEFAULT);
    CHECK_INT(uv_loop_close(&fx->loop), 0);
    CHECK_INT(fx->done, 1);
    return fx->stats;
}

static void test_drop_oldest(void)
{
    fixture *fx = calloc(1, sizeof *fx);
    net_tcpserver_stats st = run(fx, NET_OVERFLOW_DROP_OLDEST);
    uint32_t *seqs = malloc(NMSG * sizeof *seqs);
    long na = parse_msgs(&fx->a, seqs, NMSG, 0);
    CHECK_INT(na, NMSG);
    int in_order = 1;
    for (long i = 0; i < na; i++) in_order &= seqs[i] == (uint32_t)i;
    CHECK_MSG(in_order, "the reading client did not get every message in order");
    long nb = parse_msgs(&fx->b, seqs, NMSG, 0);
    CHECK_MSG(nb > 0 && nb < NMSG, "stalled client: %ld whole messages (of %d)", nb, NMSG);
    int increasing = 1, gaps = 0;
    for (long i = 1; i < nb; i++) {
        increasing &= seqs[i] > seqs[i - 1];
        gaps += seqs[i] > seqs[i - 1] + 1;
    }
    CHECK_MSG(increasing && gaps >= 1, "stalled client: order %d, %d gaps", increasing, gaps);
    /* Skipping keeps the newest: the last message always arrives. */
    if (nb > 0) CHECK_INT(seqs[nb - 1], NMSG - 1);
    CHECK_INT(st.accepted, 2);
    CHECK_INT(st.messages, NMSG + 1);
    CHECK(st.dropped_messages > 0);
    CHECK_INT(st.slow_closed, 0);
    CHECK_MSG(strstr(fx->log, "is slow: dropping") != NULL, "log:\n%s", fx->log);
    printf("drop-oldest: stalled client got %ld of %d messages, %llu dropped\n", nb, NMSG,
           (unsigned long long)st.dropped_messages);
    free(seqs);
    free(fx->a.data);
    free(fx->b.data);
    free(fx);
}

static void test_close_policy(void)
{
    fixture *fx = calloc(1, sizeof *fx);
    net_tcpserver_stats st = run(fx, NET_OVERFLOW_CLOSE);
    uint32_t *seqs = malloc(NMSG * sizeof *seqs);
    CHECK_INT(parse_msgs(&fx->a, seqs, NMSG, 0), NMSG);
    long nb = parse_msgs(&fx->b, seqs, NMSG, 1);
    CHECK_MSG(nb >= 0 && nb < NMSG, "closed client: %ld messages", nb);
    int in_order = 1;
    for (long i = 0; i < nb; i++) in_order &= seqs[i] == (uint32_t)i;
    CHECK_MSG(in_order, "closed client: what it got before closing is not a prefix");
    CHECK_INT(st.slow_closed, 1);
    CHECK_MSG(strstr(fx->log, "too slow") != NULL, "log:\n%s", fx->log);
    free(seqs);
    free(fx->a.data);
    free(fx->b.data);
    free(fx);
}

static void test_listen_errors(void)
{
    uv_loop_t loop;
    uv_loop_init(&loop);
    pnb_err err = {0};
    net_tcpserver *a = NULL, *b = NULL;
    net_tcpserver_opts o = {.host = "127.0.0.1", .port = 0};
    CHECK_INT(net_tcpserver_start(&loop, &o, &a, &err), 0);
    if (a) {
        o.port = net_tcpserver_port(a);
        CHECK_INT(net_tcpserver_start(&loop, &o, &b, &err), -1);
        CHECK(b == NULL);
        char want[128];
        snprintf(want, sizeof want, "cannot listen on 127.0.0.1:%d: address already in use",
                 o.port);
        CHECK_STR(err.msg, want);
        char addr[64];
        snprintf(addr, sizeof addr, "127.0.0.1:%d", o.port);
        CHECK_STR(net_tcpserver_address(a), addr);
        net_tcpserver_close(a, 0, NULL, NULL);
    }
    o.host = "localhost";
    o.port = 7001;
    CHECK_INT(net_tcpserver_start(&loop, &o, &b, &err), -1);
    CHECK_STR(err.msg, "cannot listen on localhost:7001: not an IP address");
    o.host = "::1";
    o.port = 0;
    if (net_tcpserver_start(&loop, &o, &b, &err) == 0) {
        CHECK(strncmp(net_tcpserver_address(b), "[::1]:", 6) == 0);
        net_tcpserver_close(b, 0, NULL, NULL);
    } else {
        printf("SKIP: no IPv6 loopback (%s)\n", err.msg);
    }
    uv_run(&loop, UV_RUN_DEFAULT);
    CHECK_INT(uv_loop_close(&loop), 0);
}

int main(void)
{
    test_listen_errors();
    test_drop_oldest();
    test_close_policy();
    return check_summary("test_tcpserver");
}
