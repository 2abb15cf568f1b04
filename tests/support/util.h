/* Small things several tests need: a whole file in memory (or parsed as
 * JSON), a file's size, zeroed floats that end the test when memory runs
 * out, and a median.
 * Part of the pnbtest library (tests/support). */
#ifndef PNB_TESTS_UTIL_H
#define PNB_TESTS_UTIL_H

#include <cjson/cJSON.h>
#include <stddef.h>

/* The whole file at path, NUL-terminated (the NUL not counted in *len), or
 * NULL when it cannot be read.  len may be NULL.  The caller frees it. */
char *tu_slurp(const char *path, size_t *len);

/* The JSON document in the file at path, or NULL when it cannot be read
 * or parsed.  The caller frees it with cJSON_Delete. */
cJSON *tu_read_json(const char *path);

/* The size of path in bytes, or -1 when it does not exist. */
long tu_file_size(const char *path);

/* n zeroed floats (at least one); exits with 2 when memory runs out, so a
 * test need not check.  The caller frees them. */
float *tu_falloc(size_t n);

/* The median of v[0..n) (n >= 1), which it sorts in place. */
double tu_median(double *v, int n);

#endif
