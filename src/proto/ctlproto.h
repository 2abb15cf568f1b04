/* The control channel's protocol, without sockets (DESIGN §7): newline-
 * delimited JSON requests, one JSON reply line each.
 *
 * Three pieces, so that all of it can be tested and fuzzed without a loop:
 * - pnb_ctl_lines cuts a byte stream into lines, at most max bytes each;
 * - pnb_ctl_session handles one line at a time: validation, the token
 *   check, and the commands, which reach the bridge through pnb_ctl_ops;
 * - pnb_ct_equal compares a token in constant time.
 *
 * Requests (any may carry "id", a string or number copied into the reply):
 *   {"cmd":"auth","token":"..."}                       -> {"ok":true}
 *   {"cmd":"status"}                                   -> {"ok":true,"status":{...}}
 *   {"cmd":"clients"}                                  -> {"ok":true,"clients":[...]}
 *   {"cmd":"record","action":"start","path":"take1.bvh"[,"avatar":"Avatar00"][,"force":true]}
 *                                                      -> {"ok":true,"path":"take1.bvh"}
 *   {"cmd":"record","action":"stop"}                   -> {"ok":true,"frames":N}
 *   {"cmd":"cue","segment":"men-uchi"[,"avatar":"Avatar00"]}
 *                                                      -> {"ok":true,"segment":...,"avatar":...}
 *   {"cmd":"arm","segments":["men-uchi",...]}          -> {"ok":true,"armed":[...]}
 *   {"cmd":"disarm"}                                   -> {"ok":true}
 *   {"cmd":"library"}                                  -> {"ok":true,"library":{...}}
 *   {"cmd":"reload"}                                   -> {"ok":true,"reload":{...}}
 * A cue is accepted when its transition is handed to the connector; it
 * takes effect within a frame of the connector's result.
 * Errors are {"ok":false,"error":"..."}.  A reply never holds the token.
 */
#ifndef PNB_CTLPROTO_H
#define PNB_CTLPROTO_H

#include <cjson/cJSON.h>
#include <stddef.h>

#include "src/base/common.h"

#define PNB_CTL_LINE_MAX 65536   /* bytes of one request, its newline excluded */

/* ---- line framing ------------------------------------------------------ */

#define PNB_CTL_LINE_TOO_LONG (-2)

typedef struct pnb_ctl_lines {
    char *buf;          /* the start of a line cut by a read; grows to max */
    size_t len, cap, max;
    int reset;          /* the line handed out last lives in buf: drop it on the next call */
} pnb_ctl_lines;

/* Sets up l for lines of at most max bytes (0: PNB_CTL_LINE_MAX); no
 * allocation until a line is cut across reads. */
void pnb_ctl_lines_init(pnb_ctl_lines *l, size_t max);
/* Frees the buffer; l may be initialised again. */
void pnb_ctl_lines_free(pnb_ctl_lines *l);

/* Takes bytes of data[0..len) up to and including the first '\n'.
 * Returns 1 when a line is complete: *line and *line_len give it without
 * its "\n" or "\r\n" (not NUL-terminated; it points into data or into l,
 * valid until the next call), and *consumed says how many bytes were
 * taken.  Returns 0 when all len bytes were taken and no line ended,
 * PNB_CTL_LINE_TOO_LONG when the line passed max bytes (nothing more can
 * be framed: close), -1 when out of memory. */
int pnb_ctl_lines_feed(pnb_ctl_lines *l, const char *data, size_t len, size_t *consumed,
                       const char **line, size_t *line_len);

/* ---- the session ------------------------------------------------------- */

/* The bridge's word that a recording's opening ended: why NULL when it
 * runs, else why it failed. */
typedef void (*pnb_ctl_record_done)(void *arg, const char *why);

/* How the session reaches the bridge; user is passed back.  Objects
 * returned by status and clients become the session's (it frees them). */
typedef struct pnb_ctl_ops {
    cJSON *(*status)(void *user);
    cJSON *(*clients)(void *user);
    int (*record_start)(void *user, const char *path, const char *avatar, int force,
                        pnb_err *err);
    int (*record_stop)(void *user, long long *frames, pnb_err *err);
    /* avatar may be NULL (the first avatar); *used gets the avatar's name. */
    int (*cue)(void *user, const char *segment, const char *avatar, char *used, size_t cap,
               pnb_err *err);
    /* Replaces the armed set with segments[0..n) (n may be 0); the reply
     * lists armed() afterwards. */
    int (*arm)(void *user, const char *const *segments, int n, pnb_err *err);
    cJSON *(*armed)(void *user);
    /* The kata library: {"path":..., "segments":[{"name", "tags", ...}]};
     * NULL when out of memory.  The session frees it. */
    cJSON *(*library)(void *user);
    /* Loads the kata library again and swaps it in: what changed (the
     * session frees it), or NULL with err when it was refused.  NULL: the
     * bridge cannot reload. */
    cJSON *(*reload)(void *user, pnb_err *err);
    /* record start with the opening off the caller's thread: 0 when it
     * began (done(done_arg, ...) comes later, never during this call, on
     * the caller's thread), -1 with
     * err when refused at once.  Used instead of record_start by a session
     * with a transport for later replies (pnb_ctl_session_set_later); NULL:
     * record_start always. */
    int (*record_start_later)(void *user, const char *path, const char *avatar, int force,
                              pnb_ctl_record_done done, void *done_arg, pnb_err *err);
    /* done_arg's session is gone before its done came: not to be called. */
    void (*record_forget)(void *user, void *done_arg);
} pnb_ctl_ops;

/* A reply that comes after pnb_ctl_session_line returned PNB_CTL_DEFER:
 * the transport sends reply (malloc'd, freed by the callee; NULL when out
 * of memory: close), then goes on with the connection's next request. */
typedef void (*pnb_ctl_later_fn)(void *arg, char *reply, size_t len);

typedef struct pnb_ctl_session {
    const pnb_ctl_ops *ops;
    void *user;
    const char *token;     /* borrowed: must outlive the session; "" or NULL for none */
    size_t token_len;
    int authed;            /* 1 once the token was given, or when none is needed */
    unsigned long long requests;
    pnb_ctl_later_fn later; /* NULL: every reply at once */
    void *later_arg;
    int waiting;           /* 1 while a deferred reply is owed */
    cJSON *wait_id;        /* that request's "id" (a copy), or NULL */
    char *wait_path;       /* its path (malloc'd) */
} pnb_ctl_session;

#define PNB_CTL_KEEP 0     /* send the reply, keep the connection */
#define PNB_CTL_CLOSE 1    /* send the reply, then close */
#define PNB_CTL_DEFER 2    /* no reply yet: it comes through the session's later
                              callback; take no further line until then */

/* Starts a session for one connection. */
void pnb_ctl_session_init(pnb_ctl_session *s, const pnb_ctl_ops *ops, void *user,
                          const char *token);

/* Lets the session defer a reply (record start, whose opening meets the
 * disk) through fn(arg, ...). */
void pnb_ctl_session_set_later(pnb_ctl_session *s, pnb_ctl_later_fn fn, void *arg);

/* Ends the session: a deferred reply still owed is forgotten (the ops'
 * record_forget) and never comes. */
void pnb_ctl_session_abandon(pnb_ctl_session *s);

/* Handles one request line (len bytes, no newline).  *reply gets a JSON
 * line ending in "\n" that the caller frees with free(), or NULL for a
 * blank line, which is ignored; *reply_len its length.  Returns
 * PNB_CTL_KEEP, PNB_CTL_CLOSE (the first line was not a good auth),
 * PNB_CTL_DEFER (*reply NULL; only with set_later), or -1 when out of
 * memory (*reply NULL: close).  Not to be called while a reply is owed. */
int pnb_ctl_session_line(pnb_ctl_session *s, const char *line, size_t len, char **reply,
                         size_t *reply_len);

/* {"ok":false,"error":msg} plus "\n", for the transport's own errors (a
 * line too long, too many connections).  The caller frees it; NULL when
 * out of memory. */
char *pnb_ctl_error_line(const char *msg, size_t *len);

/* ---- tokens ------------------------------------------------------------ */

/* 1 when a[0..alen) equals b[0..blen), else 0.  b is the secret: the time
 * taken depends on alen only, never on b's bytes or length, nor on where
 * the first difference lies. */
int pnb_ct_equal(const void *a, size_t alen, const void *b, size_t blen);

#endif
