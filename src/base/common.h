/* Shared conventions of the core: errors, small helpers.
 *
 * Every fallible core function returns 0 on success or a negative value on
 * failure, and fills a caller-owned pnb_err with one line of context (for
 * parse errors "FILE:LINE:COLUMN: what was expected") and a code that says
 * what kind of failure it was.  Callers that act on the kind of failure
 * read the code, never the text.  Core code never exits the process and
 * never prints: the CLI turns errors into output.
 */
#ifndef PNB_COMMON_H
#define PNB_COMMON_H

#include <stddef.h>
#include <stdint.h>

#define PNB_ERR_MAX 512

/* What kind of failure an error is.  Set where the error is made; an error
 * set without a code is PNB_E_GENERIC. */
typedef enum pnb_errcode {
    PNB_E_NONE = 0,    /* no error set */
    PNB_E_GENERIC,     /* none of the kinds below */
    PNB_E_NOMEM,       /* an allocation failed */
    PNB_E_IO,          /* a file or socket operation failed */
    PNB_E_INUSE,       /* an address or port is taken by someone else */
    PNB_E_FORMAT,      /* input is not in the format expected */
    PNB_E_RANGE,       /* a value is outside what is accepted */
    PNB_E_NOTFOUND,    /* a named file, segment, joint, ... does not exist */
    PNB_E_BUSY         /* the resource is taken for now; try again later */
} pnb_errcode;

/* Initialized as `pnb_err e = {0};`. */
typedef struct pnb_err {
    char msg[PNB_ERR_MAX]; /* one line, no trailing newline; "" when unset */
    pnb_errcode code;      /* PNB_E_NONE when unset */
} pnb_err;

#if defined(__GNUC__)
#define PNB_PRINTF(f, a) __attribute__((format(printf, f, a)))
#else
#define PNB_PRINTF(f, a)
#endif

/* Sets err (if not NULL) from a printf format, with code PNB_E_GENERIC;
 * always returns -1 so that callers can write `return pnb_err_set(err, ...);`. */
int pnb_err_set(pnb_err *err, const char *fmt, ...) PNB_PRINTF(2, 3);

/* The same with a code: `return pnb_err_code(err, PNB_E_NOMEM, "...");`. */
int pnb_err_code(pnb_err *err, pnb_errcode code, const char *fmt, ...) PNB_PRINTF(3, 4);

/* "nomem", "inuse", ...: the code's name, for logs and tests. */
const char *pnb_errcode_name(pnb_errcode code);

/* Prefixes an existing message with "prefix: " and keeps its code;
 * returns -1. */
int pnb_err_prefix(pnb_err *err, const char *fmt, ...) PNB_PRINTF(2, 3);

#define PNB_ARRAY_LEN(a) (sizeof(a) / sizeof((a)[0]))

#define pnb_container_of(ptr, type, member) \
    ((type *)(void *)((char *)(ptr) - offsetof(type, member)))

#endif
