#include "src/base/common.h"

#include <stdarg.h>
#include <stdio.h>
#include <string.h>

int pnb_err_set(pnb_err *err, const char *fmt, ...)
{
    if (err) {
        va_list ap;
        va_start(ap, fmt);
        vsnprintf(err->msg, sizeof err->msg, fmt, ap);
        va_end(ap);
    }
    return -1;
}

int pnb_err_prefix(pnb_err *err, const char *fmt, ...)
{
    if (err) {
        char prefix[PNB_ERR_MAX], old[PNB_ERR_MAX];
        va_list ap;
        va_start(ap, fmt);
        vsnprintf(prefix, sizeof prefix, fmt, ap);
        va_end(ap);
        memcpy(old, err->msg, sizeof old);
        /* A message too long for the buffer is cut, never overrun. */
        if (snprintf(err->msg, sizeof err->msg, "%s: %s", prefix, old) < 0)
            err->msg[0] = '\0';
    }
    return -1;
}
