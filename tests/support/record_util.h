/* What the end-to-end tests of `pnbridge record` share (test_record.c,
 * test_record_torture.c): child processes, free loopback ports, synthetic
 * takes, and comparing a recording with the take that was played.  Part of
 * the pnbtest library (tests/support). */
#ifndef PNB_TESTS_RECORD_UTIL_H
#define PNB_TESTS_RECORD_UTIL_H

#include <arpa/inet.h>
#include <dirent.h>
#include <errno.h>
#include <fcntl.h>
#include <netinet/in.h>
#include <signal.h>
#include <stdarg.h>
#include <stdint.h>
#include <sys/resource.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <time.h>
#include <unistd.h>

#include "src/bvh/bvh.h"
#include "src/bvh/skeleton.h"
#include "tests/support/check.h"
#include "tests/support/util.h"

extern const char *ru_bin;     /* the pnbridge executable (ru_init) */
extern char ru_tmp[2048];      /* this test's scratch folder (ru_init) */

/* CLOCK_MONOTONIC in ns, and a sleep of ms milliseconds (resumed when a
 * signal cuts it short). */
int64_t ru_now_ns(void);
void ru_sleep_ms(int ms);

/* A path in the scratch folder, in one of 64 rotating static buffers. */
const char *ru_path(const char *fmt, ...) PNB_PRINTF(1, 2);

/* Sets up ru_bin and ru_tmp; returns 0, or CHECK_SKIP without a binary. */
int ru_init(const char *name);

/* Removes the scratch folder when every check passed (kept otherwise, with
 * the children's logs, to see what went wrong). */
void ru_cleanup(void);

/* The port `pnbridge play --port 0` bound, from its "serving ... on
 * HOST:PORT" line in errlog; -1 when it does not appear within timeout_s.
 * (Letting play pick the port avoids the race of choosing a free port for
 * it while other tests run.) */
int ru_play_port(const char *errlog, double timeout_s);

/* Runs argv (NULL-terminated; argv[0] a path) with stderr into errlog and
 * stdout into /dev/null; fsize_limit > 0 sets RLIMIT_FSIZE in the child. */
pid_t ru_spawn(const char *const argv[], const char *errlog, long fsize_limit);

/* Waits for pid: its exit code, 128 + signal, or -1 after timeout_s (the
 * child is then killed). */
int ru_wait(pid_t pid, double timeout_s);

/* Runs argv to the end: its exit code (see ru_wait). */
int ru_run(const char *const argv[], const char *errlog, double timeout_s);

/* Prints a child's log after a failure, to see why. */
void ru_show_log(const char *what, const char *errlog);

/* Until path exists: 0, or -1 after timeout_s. */
int ru_wait_file(const char *path, double timeout_s);

/* A synthetic take on the built-in PN skeleton: smooth values different in
 * every frame and channel, in a range where float32 text matters. */
int ru_write_synthetic(const char *path, pnb_layout layout, double rate, int frames, int seed);

/* Reads a BVH (lenient when asked); -1 with the message printed. */
int ru_read(const char *path, pnb_motion *m, int lenient);

/* Equality of one frame: bit for bit (rel_tol < 0), or within rel_tol of the
 * source value's magnitude (text at N digits). */
int ru_frame_eq(const float *a, const float *src, int n, double rel_tol);

/* The recording's frames [from, to) are consecutive frames of the looping
 * source: rec[from + j] == src[(off + j) % N] for one offset off.  Returns
 * the offset, or -1 (printing the first mismatch). */
int ru_match_loop(const pnb_motion *rec, int from, int to, const pnb_motion *src,
                  double rel_tol);

#endif
