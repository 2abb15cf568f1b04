/* Shared conventions of the core: errors, small helpers.
 *
 * Every fallible core function returns 0 on success or a negative value on
 * failure, and fills a caller-owned pnb_err with one line of context (for
 * parse errors "FILE:LINE:COLUMN: what was expected").  Core code never
 * exits the process and never prints: the CLI turns errors into output.
 */
#ifndef PNB_COMMON_H
#define PNB_COMMON_H

#include <stddef.h>
#include <stdint.h>

#define PNB_ERR_MAX 512

typedef struct pnb_err {
    char msg[PNB_ERR_MAX]; /* one line, no trailing newline; "" when unset */
} pnb_err;

#if defined(__GNUC__)
#define PNB_PRINTF(f, a) __attribute__((format(printf, f, a)))
#else
#define PNB_PRINTF(f, a)
#endif

/* Sets err (if not NULL) from a printf format; always returns -1 so that
 * callers can write `return pnb_err_set(err, ...);`. */
int pnb_err_set(pnb_err *err, const char *fmt, ...) PNB_PRINTF(2, 3);

/* Prefixes an existing message with "prefix: "; returns -1. */
int pnb_err_prefix(pnb_err *err, const char *fmt, ...) PNB_PRINTF(2, 3);

#define PNB_ARRAY_LEN(a) (sizeof(a) / sizeof((a)[0]))

#define pnb_container_of(ptr, type, member) \
    ((type *)(void *)((char *)(ptr) - offsetof(type, member)))

#endif
