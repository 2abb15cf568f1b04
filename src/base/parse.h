/* Parsing of option and config values, and finding the files the project
 * ships.  Used by the commands and by the core's config reader. */
#ifndef PNB_PARSE_H
#define PNB_PARSE_H

#include <stddef.h>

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

#endif
