/* A minimal test harness.  Every CHECK prints both sides on failure and
 * counts it; a test's main ends with `return check_summary("name");`,
 * which prints "N passed, N failed" and exits non-zero on any failure.
 * A test that cannot run (missing shared data) returns CHECK_SKIP (77),
 * which CTest reports as skipped.  The counters are the process's own (one
 * test is one executable), defined in tests/support/check.c.
 */
#ifndef PNB_TESTS_CHECK_H
#define PNB_TESTS_CHECK_H

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define CHECK_SKIP 77

extern int check_pass_count, check_fail_count;

#define CHECK_FAIL_AT(...)                                                   \
    do {                                                                     \
        check_fail_count++;                                                  \
        fprintf(stderr, "%s:%d: FAIL: ", __FILE__, __LINE__);                \
        fprintf(stderr, __VA_ARGS__);                                        \
        fputc('\n', stderr);                                                 \
    } while (0)

#define CHECK(cond)                                                          \
    do {                                                                     \
        if (cond) check_pass_count++;                                        \
        else CHECK_FAIL_AT("%s", #cond);                                     \
    } while (0)

#define CHECK_MSG(cond, ...)                                                 \
    do {                                                                     \
        if (cond) check_pass_count++;                                        \
        else CHECK_FAIL_AT(__VA_ARGS__);                                     \
    } while (0)

#define CHECK_INT(a, b)                                                      \
    do {                                                                     \
        long long check_a_ = (long long)(a), check_b_ = (long long)(b);      \
        if (check_a_ == check_b_) check_pass_count++;                        \
        else CHECK_FAIL_AT("%s == %s: %lld != %lld", #a, #b, check_a_, check_b_); \
    } while (0)

#define CHECK_NEAR(a, b, tol)                                                \
    do {                                                                     \
        double check_a_ = (double)(a), check_b_ = (double)(b);               \
        if (fabs(check_a_ - check_b_) <= (double)(tol)) check_pass_count++;  \
        else CHECK_FAIL_AT("%s ~= %s: %.9g vs %.9g (tol %g)", #a, #b,        \
                           check_a_, check_b_, (double)(tol));               \
    } while (0)

#define CHECK_STR(a, b)                                                      \
    do {                                                                     \
        const char *check_a_ = (a), *check_b_ = (b);                         \
        if (check_a_ && check_b_ && strcmp(check_a_, check_b_) == 0)         \
            check_pass_count++;                                              \
        else CHECK_FAIL_AT("%s == %s: \"%s\" != \"%s\"", #a, #b,             \
                           check_a_ ? check_a_ : "(null)",                   \
                           check_b_ ? check_b_ : "(null)");                  \
    } while (0)

/* Prints "name: N passed, N failed"; returns 1 on any failure, else 0. */
int check_summary(const char *name);

/* The shared data folder ($PNB_SHARED_DATA, else ../shared/data), or NULL
 * (with a skip message printed) when it is absent.  The string is static. */
const char *check_shared_data(void);

#endif
