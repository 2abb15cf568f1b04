/* The console's /api/NAME requests made into control-channel requests,
 * without sockets, so that the step can be tested and fuzzed alone
 * (net/http.c does the transport, the token and the Host and Origin
 * checks around it).
 *
 * Two steps, in the order net/http.c answers:
 * - pnb_api_route: is NAME a command /api/ offers, by this method?  404
 *   for a name that is not [a-z_]{1,31} or is "auth" (the HTTP checks
 *   stand in for it); 405 with an Allow header for a method it does not
 *   take (POST for every command; GET and HEAD for "library" as well);
 * - pnb_api_command: the body (a JSON object, or nothing for {}) with
 *   "cmd" set to NAME, as one control request line: 415 when a body's
 *   media type is not application/json, 400 when the body is not one JSON
 *   object (whitespace around it allowed) or names "cmd" itself.
 * The line holds no newline (cJSON escapes them), so the control
 * channel's framing takes it as one request.
 */
#ifndef PNB_APIREQ_H
#define PNB_APIREQ_H

#include <stddef.h>

typedef struct pnb_api_answer {
    int status;         /* 0: go on; else the HTTP status to answer with */
    const char *why;    /* the error's text (static) when status != 0 */
    const char *allow;  /* an "Allow: ...\r\n" header line for 405, or NULL */
} pnb_api_answer;

/* 1 when name can be a control command: 1 to 31 of [a-z_]. */
int pnb_api_name_ok(const char *name);

/* 1 when ctype is application/json (parameters such as a charset allowed,
 * case-insensitive).  Asking for it means a cross-site page cannot send a
 * command without a CORS preflight, which the server never grants. */
int pnb_api_is_json(const char *ctype);

/* NAME (the path after "/api/") by method: returns 0 (a->status 0) or -1
 * with a filled. */
int pnb_api_route(const char *method, const char *name, pnb_api_answer *a);

/* The control request line for NAME from body[0..len) (len 0: {}), whose
 * Content-Type is ctype (may be NULL when len is 0).  Returns the line,
 * NUL-terminated, which the caller frees with cJSON_free; or NULL with a
 * filled (500 when out of memory). */
char *pnb_api_command(const char *name, const char *ctype, const char *body, size_t len,
                      pnb_api_answer *a);

#endif
