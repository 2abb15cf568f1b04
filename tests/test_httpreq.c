/* The HTTP request-head parser: a table of good and bad heads, each good
 * one also fed in two chunks at every split point and byte by byte, early
 * refusal of garbage, the size limits, and the header helpers. */
#include <stdlib.h>

#include "src/base/common.h"
#include "src/proto/httpreq.h"
#include "tests/support/check.h"

typedef struct good_case {
    const char *text;     /* the head, maybe followed by bytes that are not part of it */
    size_t head_len;      /* bytes of head; 0 means all of text */
    const char *method, *path, *query;
    int minor;
    const char *hname, *hvalue; /* one header to look up, or NULL */
    size_t nheaders;
} good_case;

static const good_case good[] = {
    {"GET /status HTTP/1.1\r\nHost: localhost:7080\r\n\r\n", 0, "GET", "/status", NULL, 1,
     "host", "localhost:7080", 1},
    {"GET /metrics?a=1&b=2 HTTP/1.1\r\nHost: h\r\nAccept: */*\r\n\r\n", 0, "GET", "/metrics",
     "a=1&b=2", 1, "ACCEPT", "*/*", 2},
    {"GET / HTTP/1.0\n\n", 0, "GET", "/", NULL, 0, NULL, NULL, 0},
    {"HEAD /healthz HTTP/1.1\nHost: a\r\nX-Mixed: 1\n\r\n", 0, "HEAD", "/healthz", NULL, 1,
     "x-mixed", "1", 2},
    {"GET /ws HTTP/1.1\r\nHost: a\r\nUpgrade: websocket\r\nConnection: keep-alive, Upgrade\r\n"
     "Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n\r\n",
     0, "GET", "/ws", NULL, 1, "sec-websocket-key", "dGhlIHNhbXBsZSBub25jZQ==", 5},
    {"GET http://example.com:7080/status?x HTTP/1.1\r\nHost: example.com\r\n\r\n", 0, "GET",
     "/status", "x", 1, "host", "example.com", 1},
    {"GET http://example.com?q=1 HTTP/1.1\r\nHost: example.com\r\n\r\n", 0, "GET", "/", "q=1",
     1, NULL, NULL, 1},
    {"\r\n\nGET / HTTP/1.1\r\nHost: a\r\n\r\n", 0, "GET", "/", NULL, 1, "host", "a", 1},
    {"GET / HTTP/1.1\r\nHost:   a \t \r\nX-Empty:\r\n\r\n", 0, "GET", "/", NULL, 1, "x-empty",
     "", 2},
    {"GET / HTTP/1.1\r\nHost: a\r\n\r\nBODY OR NEXT REQUEST", 27, "GET", "/", NULL, 1, "host",
     "a", 1},
    {"OPTIONS * HTTP/1.1\r\nHost: a\r\n\r\n", 0, "OPTIONS", "*", NULL, 1, NULL, NULL, 1},
    {"GET /a#frag HTTP/1.9\r\nHost: a\r\n\r\n", 0, "GET", "/a", NULL, 1, NULL, NULL, 1},
    {"GET /q?k=v#f HTTP/1.1\r\nHost: a\r\n\r\n", 0, "GET", "/q", "k=v", 1, NULL, NULL, 1},
    {"GET / HTTP/1.1\r\nHost: a\r\nUser-Agent: caf\xc3\xa9\t1\r\n\r\n", 0, "GET", "/", NULL, 1,
     "user-agent", "caf\xc3\xa9\t1", 2},
    {"CONNECT example.com:443 HTTP/1.1\r\nHost: example.com:443\r\n\r\n", 0, "CONNECT", "",
     NULL, 1, NULL, NULL, 1},
    {"POST /x HTTP/1.1\r\nHost: a\r\nContent-Length: 5\r\n\r\nhello", 48, "POST", "/x", NULL, 1,
     "content-length", "5", 2},
};

typedef struct bad_case {
    const char *text;
    int status;
    size_t len; /* 0: strlen (one case holds a NUL) */
} bad_case;

static const bad_case bad[] = {
    {"GET /\r\n\r\n", 400, 0},                                 /* no version (HTTP/0.9) */
    {"GET\r\n\r\n", 400, 0},
    {"GET  / HTTP/1.1\r\nHost: a\r\n\r\n", 400, 0},            /* two spaces */
    {"GET / HTTP/1.1 \r\nHost: a\r\n\r\n", 400, 0},            /* trailing space */
    {" GET / HTTP/1.1\r\nHost: a\r\n\r\n", 400, 0},
    {"GET / http/1.1\r\nHost: a\r\n\r\n", 400, 0},
    {"GET / HTTP/1.10\r\nHost: a\r\n\r\n", 400, 0},
    {"GET / HTTP/11\r\nHost: a\r\n\r\n", 400, 0},
    {"GET / HTTP/2.0\r\nHost: a\r\n\r\n", 505, 0},
    {"GET / HTTP/0.9\r\nHost: a\r\n\r\n", 505, 0},
    {"G\"T / HTTP/1.1\r\nHost: a\r\n\r\n", 400, 0},            /* not a token */
    {"GET status HTTP/1.1\r\nHost: a\r\n\r\n", 400, 0},        /* not a target */
    {"GET http:/// HTTP/1.1\r\nHost: a\r\n\r\n", 400, 0},
    {"GET /caf\xc3\xa9 HTTP/1.1\r\nHost: a\r\n\r\n", 400, 0},  /* raw UTF-8 in the target */
    {"GET /\t HTTP/1.1\r\nHost: a\r\n\r\n", 400, 0},
    {"GET /\x01 HTTP/1.1\r\nHost: a\r\n\r\n", 400, 0},
    {"GET / HTTP/1.1\r\nHost: a\x7f\r\n\r\n", 400, 0},
    {"GET / HTTP/1.1\r\nHost: a\r\nX: a\0b\r\n\r\n", 400, 35},
    {"GET / HTTP/1.1\rHost: a\r\n\r\n", 400, 0},               /* bare CR */
    {"GET / HTTP/1.1\r\nHost: a\r\r\n\r\n", 400, 0},
    {"GET / HTTP/1.1\r\nHost: a\r\nBad Header: x\r\n\r\n", 400, 0},
    {"GET / HTTP/1.1\r\nHost : a\r\n\r\n", 400, 0},            /* space before ':' */
    {"GET / HTTP/1.1\r\nHost: a\r\n: x\r\n\r\n", 400, 0},
    {"GET / HTTP/1.1\r\nHost: a\r\nNoColon\r\n\r\n", 400, 0},
    {"GET / HTTP/1.1\r\nHost: a\r\n  folded\r\n\r\n", 400, 0}, /* obsolete folding */
    {"GET / HTTP/1.1\r\n\r\n", 400, 0},                        /* 1.1 without Host */
    {"GET / HTTP/1.1\r\nHost: a\r\nHost: b\r\n\r\n", 400, 0},
    {"GET / HTTP/1.0\r\nHost: a\r\nhost: b\r\n\r\n", 400, 0},
    {"GET / HTTP/1.1\r\nHost: a\r\nContent-Length: 1x\r\n\r\n", 400, 0},
    {"GET / HTTP/1.1\r\nHost: a\r\nContent-Length: 1\r\nContent-Length: 1\r\n\r\n", 400, 0},
    {"\r\n\r\n\r\n\r\n\r\nGET / HTTP/1.1\r\nHost: a\r\n\r\n", 400, 0},
};

/* Feeds the text in pieces (cut at a, then every step bytes); returns the
 * final result and the total consumed. */
static pnb_http_result feed_split(pnb_httpreq *r, const char *t, size_t n, size_t a,
                                  size_t step, size_t *total)
{
    pnb_httpreq_init(r, 0);
    *total = 0;
    size_t pos = 0;
    pnb_http_result res = PNB_HTTP_NEED_MORE;
    while (pos < n) {
        size_t len = pos == 0 ? a : step;
        if (len == 0 || len > n - pos) len = n - pos;
        size_t used = 0;
        res = pnb_httpreq_feed(r, t + pos, len, &used);
        *total += used;
        if (res != PNB_HTTP_NEED_MORE) break;
        if (used != len) return (pnb_http_result)99; /* NEED_MORE must take all */
        pos += len;
    }
    return res;
}

static void check_good(const pnb_httpreq *r, const good_case *g, const char *how, size_t at)
{
    CHECK_MSG(r->method && strcmp(r->method, g->method) == 0, "%s %zu: method %s for %s", how,
              at, r->method ? r->method : "(null)", g->text);
    CHECK_MSG(r->path && strcmp(r->path, g->path) == 0, "%s %zu: path %s for %s", how, at,
              r->path ? r->path : "(null)", g->text);
    if (g->query) CHECK_MSG(r->query && strcmp(r->query, g->query) == 0, "%s: query", g->text);
    else CHECK_MSG(r->query == NULL, "%s: query %s", g->text, r->query);
    CHECK_INT(r->version_minor, g->minor);
    CHECK_INT(r->nheaders, g->nheaders);
    if (g->hname) {
        const char *v = pnb_httpreq_header(r, g->hname);
        CHECK_MSG(v && strcmp(v, g->hvalue) == 0, "%s: header %s = \"%s\", wanted \"%s\"",
                  g->text, g->hname, v ? v : "(null)", g->hvalue);
    }
}

static void test_good(void)
{
    pnb_httpreq *r = malloc(sizeof *r);
    for (size_t k = 0; k < PNB_ARRAY_LEN(good); k++) {
        const good_case *g = &good[k];
        size_t n = strlen(g->text), head = g->head_len ? g->head_len : n, total = 0;
        /* Whole, then every split point into two chunks, then byte by byte. */
        for (size_t a = 0; a <= n; a++) {
            pnb_http_result res = feed_split(r, g->text, n, a, n, &total);
            CHECK_MSG(res == PNB_HTTP_COMPLETE, "split %zu of \"%s\": result %d (%s)", a,
                      g->text, (int)res, r->error ? r->error : "");
            CHECK_MSG(total == head, "split %zu: consumed %zu, head %zu", a, total, head);
            CHECK_INT(r->head_len, head);
            if (res == PNB_HTTP_COMPLETE) check_good(r, g, "split", a);
        }
        pnb_http_result res = feed_split(r, g->text, n, 1, 1, &total);
        CHECK_INT(res, PNB_HTTP_COMPLETE);
        CHECK_INT(total, head);
        check_good(r, g, "bytewise", 0);
        /* Once complete, it stays complete and takes nothing more. */
        size_t used = 7;
        CHECK_INT(pnb_httpreq_feed(r, "GET", 3, &used), PNB_HTTP_COMPLETE);
        CHECK_INT(used, 0);
    }
    free(r);
}

static void test_bad(void)
{
    pnb_httpreq *r = malloc(sizeof *r);
    for (size_t k = 0; k < PNB_ARRAY_LEN(bad); k++) {
        const bad_case *b = &bad[k];
        size_t n = b->len ? b->len : strlen(b->text), total = 0;
        for (size_t a = 0; a <= n; a++) {
            pnb_http_result res = feed_split(r, b->text, n, a, n, &total);
            CHECK_MSG(res == PNB_HTTP_MALFORMED, "split %zu of bad #%zu \"%s\": result %d", a,
                      k, b->text, (int)res);
            CHECK_MSG(r->error_status == b->status, "bad #%zu: status %d, wanted %d", k,
                      r->error_status, b->status);
            CHECK(r->error != NULL);
        }
        size_t used = 9;
        CHECK_INT(pnb_httpreq_feed(r, "x", 1, &used), PNB_HTTP_MALFORMED);
        CHECK_INT(used, 0);
    }
    free(r);
}

/* Garbage is refused at the first bad byte, without waiting for a line. */
static void test_early_refusal(void)
{
    pnb_httpreq *r = malloc(sizeof *r);
    size_t used = 0;
    const char tls[] = "\x16\x03\x01\x02\x00\x01\x00\x01\xfc\x03\x03";
    pnb_httpreq_init(r, 0);
    CHECK_INT(pnb_httpreq_feed(r, tls, sizeof tls - 1, &used), PNB_HTTP_MALFORMED);
    CHECK_INT(used, 0);
    CHECK_INT(r->error_status, 400);

    /* A line with no LF at all: refused once it passes the line limit. */
    size_t big = 20000;
    char *junk = malloc(big);
    memset(junk, 'A', big);
    pnb_httpreq_init(r, 0);
    CHECK_INT(pnb_httpreq_feed(r, junk, big, &used), PNB_HTTP_TOO_LARGE);
    CHECK_INT(used, PNB_HTTP_LINE_MAX);
    CHECK_INT(r->error_status, 414);

    /* A header line over the limit: 431. */
    char *req = malloc(big + 64);
    int off = snprintf(req, 64, "GET / HTTP/1.1\r\nX-Long: ");
    memset(req + off, 'b', 5000);
    memcpy(req + off + 5000, "\r\n\r\n", 5);
    pnb_httpreq_init(r, 0);
    CHECK_INT(pnb_httpreq_feed(r, req, strlen(req), &used), PNB_HTTP_TOO_LARGE);
    CHECK_INT(r->error_status, 431);

    /* A line of exactly the limit passes. */
    pnb_httpreq_init(r, 0);
    off = snprintf(req, 64, "GET / HTTP/1.1\r\nHost: a\r\n");
    memcpy(req + off, "X: ", 3);
    memset(req + off + 3, 'c', PNB_HTTP_LINE_MAX - 3);
    memcpy(req + off + PNB_HTTP_LINE_MAX, "\r\n\r\n", 5);
    CHECK_INT(pnb_httpreq_feed(r, req, strlen(req), &used), PNB_HTTP_COMPLETE);
    CHECK_INT(strlen(pnb_httpreq_header(r, "x")), PNB_HTTP_LINE_MAX - 3);

    /* Many short headers: the whole-head limit, 431. */
    size_t pos = (size_t)snprintf(req, 64, "GET / HTTP/1.1\r\nHost: a\r\n");
    for (int i = 0; i < 40; i++) {
        memcpy(req + pos, "X-Filler: ", 10);
        memset(req + pos + 10, 'd', 300);
        memcpy(req + pos + 310, "\r\n", 2);
        pos += 312;
    }
    memcpy(req + pos, "\r\n", 3);
    pnb_httpreq_init(r, 0);
    CHECK_INT(pnb_httpreq_feed(r, req, strlen(req), &used), PNB_HTTP_TOO_LARGE);
    CHECK_INT(r->error_status, 431);
    CHECK_INT(used, PNB_HTTP_HEAD_MAX);

    /* A smaller limit of the caller's, counted with the CRs. */
    const char *small = "GET / HTTP/1.1\r\nHost: a\r\n\r\n"; /* 27 bytes */
    pnb_httpreq_init(r, 27);
    CHECK_INT(pnb_httpreq_feed(r, small, strlen(small), &used), PNB_HTTP_COMPLETE);
    pnb_httpreq_init(r, 26);
    CHECK_INT(pnb_httpreq_feed(r, small, strlen(small), &used), PNB_HTTP_TOO_LARGE);
    CHECK_INT(used, 26);

    /* Too many headers. */
    pos = (size_t)snprintf(req, 64, "GET / HTTP/1.1\r\nHost: a\r\n");
    for (int i = 0; i < PNB_HTTP_MAX_HEADERS; i++) pos += (size_t)sprintf(req + pos, "X%d: y\r\n", i);
    memcpy(req + pos, "\r\n", 3);
    pnb_httpreq_init(r, 0);
    CHECK_INT(pnb_httpreq_feed(r, req, strlen(req), &used), PNB_HTTP_TOO_LARGE);
    CHECK_INT(r->error_status, 431);
    free(req);
    free(junk);
    free(r);
}

static void test_helpers(void)
{
    CHECK_INT(pnb_http_list_has("keep-alive, Upgrade", "upgrade"), 1);
    CHECK_INT(pnb_http_list_has("keep-alive,Upgrade ", "keep-alive"), 1);
    CHECK_INT(pnb_http_list_has("Upgrade", "upgrad"), 0);
    CHECK_INT(pnb_http_list_has("xclose", "close"), 0);
    CHECK_INT(pnb_http_list_has("close;x=1, foo", "close"), 1);
    CHECK_INT(pnb_http_list_has("a;close, foo", "close"), 0);
    CHECK_INT(pnb_http_list_has(", ,", "close"), 0);
    CHECK_INT(pnb_http_list_has(NULL, "close"), 0);

    pnb_httpreq *r = malloc(sizeof *r);
    size_t used;
    struct {
        const char *text;
        int keep, body;
    } cases[] = {
        {"GET / HTTP/1.1\r\nHost: a\r\n\r\n", 1, 0},
        {"GET / HTTP/1.1\r\nHost: a\r\nConnection: Close\r\n\r\n", 0, 0},
        {"GET / HTTP/1.0\r\n\r\n", 0, 0},
        {"GET / HTTP/1.0\r\nConnection: keep-alive\r\n\r\n", 1, 0},
        {"GET / HTTP/1.1\r\nHost: a\r\nContent-Length: 000\r\n\r\n", 1, 0},
        {"GET / HTTP/1.1\r\nHost: a\r\nContent-Length: 10\r\n\r\n", 1, 1},
        {"GET / HTTP/1.1\r\nHost: a\r\nTransfer-Encoding: chunked\r\n\r\n", 1, 1},
    };
    for (size_t i = 0; i < PNB_ARRAY_LEN(cases); i++) {
        pnb_httpreq_init(r, 0);
        CHECK_INT(pnb_httpreq_feed(r, cases[i].text, strlen(cases[i].text), &used),
                  PNB_HTTP_COMPLETE);
        CHECK_MSG(pnb_httpreq_keep_alive(r) == cases[i].keep, "keep-alive of %s", cases[i].text);
        CHECK_MSG(pnb_httpreq_has_body(r) == cases[i].body, "body of %s", cases[i].text);
    }
    /* Reuse after init: nothing of the last request is left. */
    pnb_httpreq_init(r, 0);
    CHECK_INT(pnb_httpreq_feed(r, "GET /b HTTP/1.0\r\n\r\n", 19, &used), PNB_HTTP_COMPLETE);
    CHECK_INT(r->nheaders, 0);
    CHECK(pnb_httpreq_header(r, "host") == NULL);
    CHECK_STR(r->path, "/b");
    free(r);

    CHECK_STR(pnb_http_reason(404), "Not Found");
    CHECK_STR(pnb_http_reason(431), "Request Header Fields Too Large");
    CHECK_STR(pnb_http_reason(799), "");
}

int main(void)
{
    test_good();
    test_bad();
    test_early_refusal();
    test_helpers();
    return check_summary("test_httpreq");
}
