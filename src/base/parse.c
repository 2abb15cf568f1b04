#include "src/base/parse.h"

#include <errno.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

int pnb_parse_double(const char *s, double lo, double hi, double *out)
{
    char *end;
    if (!s || !*s) return -1;
    errno = 0;
    double v = strtod(s, &end);
    if (errno || *end || !isfinite(v) || v < lo || v > hi) return -1;
    *out = v;
    return 0;
}

int pnb_parse_int(const char *s, long lo, long hi, long *out)
{
    char *end;
    if (!s || !*s) return -1;
    errno = 0;
    long v = strtol(s, &end, 10);
    if (errno || *end || v < lo || v > hi) return -1;
    *out = v;
    return 0;
}

int pnb_parse_hostport(const char *s, char *host, size_t cap, int *port)
{
    const char *colon;
    size_t hlen;
    long p;
    if (!s || !*s) return -1;
    if (s[0] == '[') {
        const char *close = strchr(s, ']');
        if (!close || close[1] != ':') return -1;
        hlen = (size_t)(close - s - 1);
        colon = close + 1;
        s++;
    } else {
        colon = strrchr(s, ':');
        if (!colon || memchr(s, ':', (size_t)(colon - s))) return -1;
        hlen = (size_t)(colon - s);
    }
    if (hlen == 0 || hlen >= cap) return -1;
    if (pnb_parse_int(colon + 1, 1, 65535, &p) != 0) return -1;
    memcpy(host, s, hlen);
    host[hlen] = '\0';
    *port = (int)p;
    return 0;
}

int pnb_find_shipped(const char *path, char *out, size_t cap)
{
    if (access(path, R_OK) == 0) {
        snprintf(out, cap, "%s", path);
        return 0;
    }
    if (path[0] == '/') return -1;
    char self[4096];
    ssize_t n = readlink("/proc/self/exe", self, sizeof self - 1);
    if (n <= 0) return -1;
    self[n] = 0;
    char *slash = strrchr(self, '/');
    if (!slash) return -1;
    *slash = 0;
    for (int up = 0; up < 2; up++) {
        snprintf(out, cap, "%.3000s/%s%.1000s", self, up ? "../" : "", path);
        if (access(out, R_OK) == 0) return 0;
    }
    return -1;
}
