/* An incremental HTTP/1.1 request-head parser: see src/httpreq.h. */
#include "src/proto/httpreq.h"

#include <string.h>

enum { ST_START = 0, ST_HEADERS = 1, ST_DONE = 2, ST_ERROR = 3 };

#define MAX_LEADING_EMPTY 4

/* RFC 9110 tchar: the characters of a method or a header name. */
static int is_tchar(unsigned char c)
{
    if ((c >= 'a' && c <= 'z') || (c >= 'A' && c <= 'Z') || (c >= '0' && c <= '9')) return 1;
    return c != '\0' && strchr("!#$%&'*+-.^_`|~", c) != NULL;
}

static unsigned char ascii_lower(unsigned char c)
{
    return (c >= 'A' && c <= 'Z') ? (unsigned char)(c + ('a' - 'A')) : c;
}

/* Locale-independent, unlike strcasecmp: header names are ASCII. */
static int ascii_ieq(const char *a, const char *b, size_t n)
{
    for (size_t i = 0; i < n; i++)
        if (ascii_lower((unsigned char)a[i]) != ascii_lower((unsigned char)b[i])) return 0;
    return 1;
}

static int ascii_ieq_str(const char *a, const char *b)
{
    size_t n = strlen(a);
    return n == strlen(b) && ascii_ieq(a, b, n);
}

void pnb_httpreq_init(pnb_httpreq *r, size_t head_max)
{
    r->method = NULL;
    r->path = NULL;
    r->query = NULL;
    r->version_minor = 0;
    r->nheaders = 0;
    r->head_len = 0;
    r->error = NULL;
    r->error_status = 0;
    r->head_max = (head_max == 0 || head_max > PNB_HTTP_HEAD_MAX) ? PNB_HTTP_HEAD_MAX : head_max;
    r->len = 0;
    r->line_start = 0;
    r->state = ST_START;
    r->cr = 0;
    r->empty_lines = 0;
}

static pnb_http_result fail(pnb_httpreq *r, int status, const char *why)
{
    r->state = ST_ERROR;
    r->error = why;
    r->error_status = status;
    return status == 400 || status == 505 ? PNB_HTTP_MALFORMED : PNB_HTTP_TOO_LARGE;
}

/* Splits the target into path and query in place.  Origin form "/p?q",
 * asterisk form "*", absolute form "http://host/p?q" (servers must accept
 * it, RFC 9112 3.2.2), and the authority form of CONNECT. */
static pnb_http_result parse_target(pnb_httpreq *r, char *t, size_t n)
{
    if (strcmp(r->method, "CONNECT") == 0) {
        r->path = "";
        return PNB_HTTP_NEED_MORE;
    }
    char *p = t;
    if (n == 1 && t[0] == '*') {
        r->path = t;
        return PNB_HTTP_NEED_MORE;
    }
    if (t[0] != '/') {
        size_t skip = 0;
        if (n > 7 && ascii_ieq(t, "http://", 7)) skip = 7;
        else if (n > 8 && ascii_ieq(t, "https://", 8)) skip = 8;
        else return fail(r, 400, "bad request target");
        p = t + skip;
        while (*p && *p != '/' && *p != '?' && *p != '#') p++;
        if (p == t + skip) return fail(r, 400, "bad request target");
        if (*p != '/') {
            /* "http://host?q": the path is "/"; the query still counts. */
            char *q = *p == '?' ? p + 1 : NULL;
            r->path = "/";
            if (q) {
                char *hash = strchr(q, '#');
                if (hash) *hash = '\0';
            }
            r->query = q;
            return PNB_HTTP_NEED_MORE;
        }
    }
    r->path = p;
    char *cut = p + strcspn(p, "?#");
    if (*cut == '?') {
        *cut = '\0';
        r->query = cut + 1;
        char *hash = strchr(r->query, '#');
        if (hash) *hash = '\0';
    } else if (*cut == '#') {
        *cut = '\0';
    }
    return PNB_HTTP_NEED_MORE;
}

/* "METHOD SP target SP HTTP/1.x", single spaces, nothing else. */
static pnb_http_result parse_request_line(pnb_httpreq *r, char *line, size_t n)
{
    char *end = line + n;
    char *sp1 = memchr(line, ' ', n);
    if (!sp1 || sp1 == line) return fail(r, 400, "bad request line");
    for (char *p = line; p < sp1; p++)
        if (!is_tchar((unsigned char)*p)) return fail(r, 400, "bad method");
    char *t = sp1 + 1;
    char *sp2 = memchr(t, ' ', (size_t)(end - t));
    if (!sp2) return fail(r, 400, "no HTTP version");
    if (sp2 == t) return fail(r, 400, "bad request line");
    for (char *p = t; p < sp2; p++) {
        unsigned char c = (unsigned char)*p;
        if (c < 0x21 || c > 0x7e) return fail(r, 400, "bad request target");
    }
    const char *v = sp2 + 1;
    if (end - v != 8 || memcmp(v, "HTTP/", 5) != 0 || v[5] < '0' || v[5] > '9' || v[6] != '.' ||
        v[7] < '0' || v[7] > '9')
        return fail(r, 400, "bad HTTP version");
    if (v[5] != '1') return fail(r, 505, "HTTP version not supported");
    r->version_minor = v[7] == '0' ? 0 : 1;
    *sp1 = '\0';
    *sp2 = '\0';
    r->method = line;
    return parse_target(r, t, (size_t)(sp2 - t));
}

static pnb_http_result parse_header(pnb_httpreq *r, char *line, size_t n)
{
    if (line[0] == ' ' || line[0] == '\t') return fail(r, 400, "obsolete line folding");
    char *colon = memchr(line, ':', n);
    if (!colon || colon == line) return fail(r, 400, "bad header line");
    for (char *p = line; p < colon; p++)
        if (!is_tchar((unsigned char)*p)) return fail(r, 400, "bad header name");
    if (r->nheaders == PNB_HTTP_MAX_HEADERS) return fail(r, 431, "too many headers");
    char *v = colon + 1, *end = line + n;
    while (v < end && (*v == ' ' || *v == '\t')) v++;
    while (end > v && (end[-1] == ' ' || end[-1] == '\t')) end--;
    *end = '\0';
    *colon = '\0';
    r->headers[r->nheaders].name = line;
    r->headers[r->nheaders].value = v;
    r->nheaders++;
    return PNB_HTTP_NEED_MORE;
}

/* The checks that need the whole head (RFC 9112 3.2: Host). */
static pnb_http_result finish(pnb_httpreq *r)
{
    size_t hosts = pnb_httpreq_header_count(r, "host");
    if (hosts > 1) return fail(r, 400, "several Host headers");
    if (hosts == 0 && r->version_minor >= 1) return fail(r, 400, "no Host header");
    if (pnb_httpreq_header_count(r, "content-length") > 1)
        return fail(r, 400, "several Content-Length headers");
    if (pnb_httpreq_has_body(r) < 0) return fail(r, 400, "bad Content-Length");
    r->state = ST_DONE;
    return PNB_HTTP_COMPLETE;
}

static pnb_http_result end_line(pnb_httpreq *r, char *line, size_t n)
{
    if (r->state == ST_START) {
        if (n == 0) {
            /* RFC 9112 2.2: ignore an empty line or two before a request
             * (what a client leaves after a body it miscounted). */
            if (++r->empty_lines > MAX_LEADING_EMPTY) return fail(r, 400, "empty lines");
            r->len = r->line_start;
            return PNB_HTTP_NEED_MORE;
        }
        pnb_http_result res = parse_request_line(r, line, n);
        if (res == PNB_HTTP_NEED_MORE) r->state = ST_HEADERS;
        return res;
    }
    if (n == 0) return finish(r);
    return parse_header(r, line, n);
}

pnb_http_result pnb_httpreq_feed(pnb_httpreq *r, const char *data, size_t len, size_t *consumed)
{
    *consumed = 0;
    if (r->state == ST_DONE) return PNB_HTTP_COMPLETE;
    if (r->state == ST_ERROR)
        return r->error_status == 400 || r->error_status == 505 ? PNB_HTTP_MALFORMED
                                                                 : PNB_HTTP_TOO_LARGE;
    pnb_http_result res = PNB_HTTP_NEED_MORE;
    size_t i;
    for (i = 0; i < len; i++) {
        unsigned char c = (unsigned char)data[i];
        /* The raw count (CRs included) is what the limit bounds; buf holds
         * fewer bytes than that, so it never overflows. */
        if (r->head_len + i + 1 > r->head_max) {
            res = fail(r, r->state == ST_START ? 414 : 431, "request head too large");
            break;
        }
        if (r->cr && c != '\n') {
            res = fail(r, 400, "CR without LF");
            break;
        }
        if (c == '\r') {
            r->cr = 1;
            continue;
        }
        if (c == '\n') {
            r->cr = 0;
            char *line = r->buf + r->line_start;
            size_t n = r->len - r->line_start;
            r->buf[r->len++] = '\0';
            res = end_line(r, line, n);
            if (res != PNB_HTTP_NEED_MORE) {
                if (res == PNB_HTTP_COMPLETE) i++;
                break;
            }
            r->line_start = r->len;
            continue;
        }
        if ((c < 0x20 && c != '\t') || c == 0x7f) {
            res = fail(r, 400, "control byte in request head");
            break;
        }
        if (r->len - r->line_start >= PNB_HTTP_LINE_MAX) {
            res = fail(r, r->state == ST_START ? 414 : 431, "line too long");
            break;
        }
        r->buf[r->len++] = (char)c;
    }
    *consumed = i;
    r->head_len += i;
    return res;
}

const char *pnb_httpreq_header(const pnb_httpreq *r, const char *name)
{
    for (size_t i = 0; i < r->nheaders; i++)
        if (ascii_ieq_str(r->headers[i].name, name)) return r->headers[i].value;
    return NULL;
}

size_t pnb_httpreq_header_count(const pnb_httpreq *r, const char *name)
{
    size_t n = 0;
    for (size_t i = 0; i < r->nheaders; i++)
        if (ascii_ieq_str(r->headers[i].name, name)) n++;
    return n;
}

int pnb_http_list_has(const char *value, const char *token)
{
    if (!value) return 0;
    size_t tn = strlen(token);
    const char *p = value;
    while (*p) {
        while (*p == ' ' || *p == '\t' || *p == ',') p++;
        const char *start = p;
        while (*p && *p != ',' && *p != ';') p++;
        const char *end = p;
        while (end > start && (end[-1] == ' ' || end[-1] == '\t')) end--;
        if ((size_t)(end - start) == tn && tn > 0 && ascii_ieq(start, token, tn)) return 1;
        while (*p && *p != ',') p++; /* skip parameters */
    }
    return 0;
}

int pnb_httpreq_keep_alive(const pnb_httpreq *r)
{
    const char *conn = pnb_httpreq_header(r, "connection");
    if (pnb_http_list_has(conn, "close")) return 0;
    if (r->version_minor >= 1) return 1;
    return pnb_http_list_has(conn, "keep-alive");
}

int pnb_httpreq_has_body(const pnb_httpreq *r)
{
    if (pnb_httpreq_header(r, "transfer-encoding")) return 1;
    const char *cl = pnb_httpreq_header(r, "content-length");
    if (!cl) return 0;
    if (!*cl) return -1;
    int nonzero = 0;
    for (const char *p = cl; *p; p++) {
        if (*p < '0' || *p > '9') return -1;
        if (*p != '0') nonzero = 1;
    }
    return nonzero;
}

const char *pnb_http_reason(int status)
{
    switch (status) {
    case 101: return "Switching Protocols";
    case 200: return "OK";
    case 204: return "No Content";
    case 400: return "Bad Request";
    case 401: return "Unauthorized";
    case 403: return "Forbidden";
    case 404: return "Not Found";
    case 405: return "Method Not Allowed";
    case 408: return "Request Timeout";
    case 411: return "Length Required";
    case 413: return "Content Too Large";
    case 414: return "URI Too Long";
    case 415: return "Unsupported Media Type";
    case 426: return "Upgrade Required";
    case 429: return "Too Many Requests";
    case 431: return "Request Header Fields Too Large";
    case 500: return "Internal Server Error";
    case 501: return "Not Implemented";
    case 503: return "Service Unavailable";
    case 505: return "HTTP Version Not Supported";
    default: return "";
    }
}
