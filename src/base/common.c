#include "src/base/common.h"

#include <stdarg.h>
#include <stdio.h>
#include <string.h>

static void err_vset(pnb_err *err, pnb_errcode code, const char *fmt, va_list ap)
{
    vsnprintf(err->msg, sizeof err->msg, fmt, ap);
    err->code = code;
}

int pnb_err_set(pnb_err *err, const char *fmt, ...)
{
    if (err) {
        va_list ap;
        va_start(ap, fmt);
        err_vset(err, PNB_E_GENERIC, fmt, ap);
        va_end(ap);
    }
    return -1;
}

int pnb_err_code(pnb_err *err, pnb_errcode code, const char *fmt, ...)
{
    if (err) {
        va_list ap;
        va_start(ap, fmt);
        err_vset(err, code, fmt, ap);
        va_end(ap);
    }
    return -1;
}

const char *pnb_errcode_name(pnb_errcode code)
{
    static const char *const n[] = {"none",   "generic", "nomem",    "io",  "inuse",
                                    "format", "range",   "notfound", "busy"};
    return (unsigned)code < PNB_ARRAY_LEN(n) ? n[code] : "?";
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
        if (err->code == PNB_E_NONE) err->code = PNB_E_GENERIC;
    }
    return -1;
}
