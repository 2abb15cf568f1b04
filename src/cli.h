/* The command line: one executable, one function per subcommand.
 *
 * Exit codes everywhere: 0 success, 1 failure (one line on stderr), 2 usage
 * error (the message, then the command's usage, on stderr).
 */
#ifndef PNB_CLI_H
#define PNB_CLI_H

#include "src/common.h"

#define PNB_EXIT_OK 0
#define PNB_EXIT_FAIL 1
#define PNB_EXIT_USAGE 2

/* A subcommand gets argv with argv[0] == its own name, and optind reset. */
typedef int (*pnb_command_fn)(int argc, char **argv);

/* Prints "pnbridge CMD: message" and then usage to stderr; returns 2. */
int pnb_cli_usage_error(const char *cmd, const char *usage, const char *fmt, ...)
    PNB_PRINTF(3, 4);
/* Prints "pnbridge CMD: message" to stderr; returns 1. */
int pnb_cli_fail(const char *cmd, const char *fmt, ...) PNB_PRINTF(2, 3);

/* Strict number parsing for option values: the whole string must be a
 * number within [lo, hi].  Return 0 or -1. */
int pnb_parse_double(const char *s, double lo, double hi, double *out);
int pnb_parse_int(const char *s, long lo, long hi, long *out);
/* Splits "HOST:PORT" (IPv4, [IPv6] or a name) into host (cap bytes) and
 * port 1..65535.  Return 0 or -1. */
int pnb_parse_hostport(const char *s, char *host, size_t cap, int *port);

/* A file shipped with the project (model/default.pnm, recordings/...):
 * path as given when it can be read, else, for a relative path, next to
 * the executable (its folder, then the folder above: build/../model/...).
 * Writes the path found into out (cap bytes); returns 0, or -1. */
int pnb_find_shipped(const char *path, char *out, size_t cap);

/* Subcommands of the core (src/). */
int pnb_cmd_info(int argc, char **argv);

#endif
