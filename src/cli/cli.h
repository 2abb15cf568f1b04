/* The command line: one executable, one function per subcommand.
 *
 * Exit codes everywhere: 0 success, 1 failure (one line on stderr), 2 usage
 * error (the message, then the command's usage, on stderr).
 */
#ifndef PNB_CLI_H
#define PNB_CLI_H

#include "src/base/common.h"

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

#include "src/base/parse.h"
#include "src/cli/commands.h"

#endif
