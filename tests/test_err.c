/* pnb_err's codes: set where an error is made, kept through a prefix, and
 * the one callers branch on (a port in use, memory) read from the code,
 * never from the text. */
#include <uv.h>

#include "net/conn.h"
#include "src/base/common.h"
#include "src/splice/splice.h"
#include "tests/support/check.h"

static const net_conn_ops no_ops;

static int listen_on(uv_loop_t *loop, const char *host, int port, net_listener **out, pnb_err *err)
{
    net_listener_opts o;
    memset(&o, 0, sizeof o);
    o.host = host;
    o.port = port;
    o.ops = &no_ops;
    o.conn_size = sizeof(net_conn);
    return net_listener_start(out, loop, &o, err);
}

static void test_codes(void)
{
    pnb_err e = {0};
    CHECK_INT(e.code, PNB_E_NONE);
    CHECK_INT(pnb_err_set(&e, "plain %d", 1), -1);
    CHECK_INT(e.code, PNB_E_GENERIC);
    CHECK_STR(e.msg, "plain 1");
    CHECK_INT(pnb_err_code(&e, PNB_E_NOTFOUND, "no %s", "thing"), -1);
    CHECK_INT(e.code, PNB_E_NOTFOUND);
    CHECK_STR(e.msg, "no thing");
    /* A prefix adds context and keeps the kind. */
    pnb_err_prefix(&e, "library %s", "kata");
    CHECK_INT(e.code, PNB_E_NOTFOUND);
    CHECK_STR(e.msg, "library kata: no thing");
    pnb_err_set(&e, "again");
    CHECK_INT(e.code, PNB_E_GENERIC);
    /* A prefix on an error never set is a generic error. */
    pnb_err f = {0};
    pnb_err_prefix(&f, "context");
    CHECK_INT(f.code, PNB_E_GENERIC);
    CHECK_INT(pnb_err_code(NULL, PNB_E_IO, "nowhere"), -1);
    CHECK_STR(pnb_errcode_name(PNB_E_INUSE), "inuse");
    CHECK_STR(pnb_errcode_name(PNB_E_BUSY), "busy");
    CHECK_STR(pnb_errcode_name((pnb_errcode)99), "?");
}

/* The splicer's refusals carry their kind. */
static void test_splice_codes(void)
{
    pnb_err e = {0};
    pnb_splice_opts o;
    pnb_splice_opts_default(&o);
    o.gap_ms = -1;
    pnb_jointmap map;
    memset(&map, 0, sizeof map);
    CHECK(pnb_splice_create(NULL, &map, &o, &e) == NULL);
    CHECK_INT(e.code, PNB_E_RANGE);
}

/* A second listener on a bound port: PNB_E_INUSE. */
static void test_in_use(void)
{
    uv_loop_t loop;
    uv_loop_init(&loop);
    net_listener *a = NULL, *b = NULL, *c = NULL;
    pnb_err e = {0};
    CHECK_INT(listen_on(&loop, "127.0.0.1", 0, &a, &e), 0);
    int port = a ? net_listener_port(a) : 0;
    CHECK(port > 0);
    CHECK_INT(listen_on(&loop, "127.0.0.1", port, &b, &e), -1);
    CHECK_MSG(e.code == PNB_E_INUSE, "code %s for \"%s\"", pnb_errcode_name(e.code), e.msg);
    /* An address that is not this machine's: not "in use". */
    pnb_err g = {0};
    if (listen_on(&loop, "192.0.2.1", port, &c, &g) != 0)
        CHECK_MSG(g.code == PNB_E_IO, "code %s for \"%s\"", pnb_errcode_name(g.code), g.msg);
    if (a) net_listener_close(a, NET_DISC_SHUTDOWN, 0, NULL, NULL);
    if (b) net_listener_close(b, NET_DISC_SHUTDOWN, 0, NULL, NULL);
    if (c) net_listener_close(c, NET_DISC_SHUTDOWN, 0, NULL, NULL);
    uv_run(&loop, UV_RUN_DEFAULT);
    uv_loop_close(&loop);
}

int main(void)
{
    test_codes();
    test_splice_codes();
    test_in_use();
    return check_summary("err");
}
