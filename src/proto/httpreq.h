/* An incremental HTTP/1.1 request-head parser over a bounded buffer.
 *
 * Bytes are fed in whatever chunks the socket gives; the parser copies them
 * into its own fixed buffer, checks every byte as it arrives (so garbage is
 * refused at once, not after 8 KiB) and parses each line when its LF comes.
 * The head ends at the first empty line; the bytes after it are not
 * consumed and stay the caller's (a body, a pipelined request, WebSocket
 * frames).
 *
 * Strict where leniency is a risk (RFC 9112): one SP between the parts of
 * the request line, a version "HTTP/1.x", a token before each ':' with no
 * space before it, no obsolete line folding, no control bytes, no bare CR,
 * exactly one Host in HTTP/1.1 and at most one in 1.0.  Lenient where it is
 * harmless: a bare LF ends a line like CRLF does, and up to four empty
 * lines before the request line are skipped.
 *
 * No allocation; a pnb_httpreq is about 9 KiB and may be embedded.
 */
#ifndef PNB_HTTPREQ_H
#define PNB_HTTPREQ_H

#include <stddef.h>

#define PNB_HTTP_HEAD_MAX 8192    /* bytes of head, CRLFs included */
#define PNB_HTTP_LINE_MAX 4096    /* bytes of one line, its CRLF excluded */
#define PNB_HTTP_MAX_HEADERS 48

typedef enum pnb_http_result {
    PNB_HTTP_NEED_MORE = 0,   /* every byte consumed; the head is not complete */
    PNB_HTTP_COMPLETE = 1,    /* the head is complete; *consumed bytes of it were in this chunk */
    PNB_HTTP_MALFORMED = -1,  /* reply 400 (or error_status) and close */
    PNB_HTTP_TOO_LARGE = -2   /* reply error_status (431 or 414) and close */
} pnb_http_result;

typedef struct pnb_http_header {
    const char *name;   /* as sent (compare case-insensitively); NUL-terminated */
    const char *value;  /* leading and trailing spaces and tabs removed */
} pnb_http_header;

typedef struct pnb_httpreq {
    /* The request, valid after PNB_HTTP_COMPLETE until the next init.  Every
     * string is NUL-terminated and points into buf. */
    const char *method;       /* "GET", case-sensitive as RFC 9110 says */
    const char *path;         /* the target without query or fragment: "/status" for
                               * "/status?x=1" or "http://host/status"; "*"; "" for CONNECT */
    const char *query;        /* after '?' ("x=1"), or NULL */
    int version_minor;        /* 0 for HTTP/1.0, 1 for HTTP/1.1 (and any 1.x above) */
    size_t nheaders;
    pnb_http_header headers[PNB_HTTP_MAX_HEADERS];
    size_t head_len;          /* bytes of head consumed in all */
    /* After an error: a short reason (a static string) and the status to
     * answer with: 400, 414 (request line too long), 431, 505. */
    const char *error;
    int error_status;
    /* Private. */
    size_t head_max;
    size_t len;               /* bytes used in buf */
    size_t line_start;        /* where the current line begins in buf */
    int state;
    int cr;                   /* the previous byte was a CR */
    int empty_lines;          /* skipped before the request line */
    char buf[PNB_HTTP_HEAD_MAX];
} pnb_httpreq;

/* Resets r for a new request; head_max bytes of head at most (0 or more
 * than PNB_HTTP_HEAD_MAX means PNB_HTTP_HEAD_MAX). */
void pnb_httpreq_init(pnb_httpreq *r, size_t head_max);

/* Feeds len bytes.  *consumed gets how many of them were taken: all of
 * them for NEED_MORE, the head's share for COMPLETE, the offending byte's
 * index for an error.  After COMPLETE or an error further calls return the
 * same result and consume nothing; init starts over. */
pnb_http_result pnb_httpreq_feed(pnb_httpreq *r, const char *data, size_t len, size_t *consumed);

/* The value of the first header with this name (case-insensitive), or NULL. */
const char *pnb_httpreq_header(const pnb_httpreq *r, const char *name);
/* How many headers have this name. */
size_t pnb_httpreq_header_count(const pnb_httpreq *r, const char *name);

/* 1 when the comma-separated list in value (e.g. a Connection or Upgrade
 * header) holds token, compared case-insensitively; value may be NULL. */
int pnb_http_list_has(const char *value, const char *token);

/* 1 when the client wants the connection kept after this request: HTTP/1.1
 * unless "Connection: close", HTTP/1.0 only with "Connection: keep-alive". */
int pnb_httpreq_keep_alive(const pnb_httpreq *r);

/* 1 when the request announces a body (a Transfer-Encoding, or a
 * Content-Length other than 0); -1 when Content-Length is not a number. */
int pnb_httpreq_has_body(const pnb_httpreq *r);

/* The reason phrase of a status code ("Not Found"), "" when unknown. */
const char *pnb_http_reason(int status);

#endif
