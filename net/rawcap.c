/* Raw stream captures: see net/rawcap.h for the file format. */
#include "net/rawcap.h"

#include <errno.h>
#include <fcntl.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "src/base/fsbeneath.h"

static void put_u64le(uint8_t *p, uint64_t v)
{
    for (int i = 0; i < 8; i++) p[i] = (uint8_t)(v >> (8 * i));
}

static void put_u32le(uint8_t *p, uint32_t v)
{
    for (int i = 0; i < 4; i++) p[i] = (uint8_t)(v >> (8 * i));
}

static uint64_t get_u64le(const uint8_t *p)
{
    uint64_t v = 0;
    for (int i = 7; i >= 0; i--) v = (v << 8) | p[i];
    return v;
}

static uint32_t get_u32le(const uint8_t *p)
{
    uint32_t v = 0;
    for (int i = 3; i >= 0; i--) v = (v << 8) | p[i];
    return v;
}

/* ---- writer ----------------------------------------------------------- */

int net_rawcap_writer_open(net_rawcap_writer *w, const char *path, pnb_err *err)
{
    memset(w, 0, sizeof *w);
    /* Opened never blocking (a FIFO under the name is refused), and only
     * a regular file is written. */
    pnb_err oe = {0};
    int fd = pnb_fsb_open(AT_FDCWD, path, O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644, 0, &oe);
    if (fd < 0) return pnb_err_set(err, "cannot create %s", oe.msg);
    FILE *f = fdopen(fd, "wb");
    if (!f) {
        int e = errno;
        close(fd);
        return pnb_err_set(err, "%s: cannot create: %s", path, strerror(e));
    }
    if (fwrite(NET_RAWCAP_MAGIC, 1, NET_RAWCAP_MAGIC_LEN, f) != NET_RAWCAP_MAGIC_LEN) {
        int e = errno;
        fclose(f);
        return pnb_err_set(err, "%s: cannot write: %s", path, strerror(e));
    }
    w->f = f;
    return 0;
}

int net_rawcap_writer_append(net_rawcap_writer *w, uint64_t t_ns, const void *data,
                             size_t len, pnb_err *err)
{
    if (!w->f) return pnb_err_set(err, "raw capture is not open");
    if (len == 0 || len > NET_RAWCAP_MAX_RECORD)
        return pnb_err_set(err, "raw capture record of %zu bytes (1 to %u)", len,
                           NET_RAWCAP_MAX_RECORD);
    if (t_ns < w->last_t_ns) t_ns = w->last_t_ns;
    uint8_t hdr[NET_RAWCAP_RECORD_HEADER];
    put_u64le(hdr, t_ns);
    put_u32le(hdr + 8, (uint32_t)len);
    if (fwrite(hdr, 1, sizeof hdr, w->f) != sizeof hdr || fwrite(data, 1, len, w->f) != len)
        return pnb_err_set(err, "raw capture write failed: %s", strerror(errno));
    w->last_t_ns = t_ns;
    w->records++;
    w->bytes += len;
    return 0;
}

int net_rawcap_writer_flush(net_rawcap_writer *w, pnb_err *err)
{
    if (w->f && fflush(w->f) != 0)
        return pnb_err_set(err, "raw capture flush failed: %s", strerror(errno));
    return 0;
}

int net_rawcap_writer_close(net_rawcap_writer *w, pnb_err *err)
{
    int rc = 0;
    if (w->f) {
        if (fflush(w->f) != 0) rc = pnb_err_set(err, "raw capture flush failed: %s",
                                                strerror(errno));
        if (fclose(w->f) != 0 && rc == 0)
            rc = pnb_err_set(err, "raw capture close failed: %s", strerror(errno));
    }
    memset(w, 0, sizeof *w);
    return rc;
}

/* ---- reader ----------------------------------------------------------- */

int net_rawcap_reader_open(net_rawcap_reader *r, const char *path, pnb_err *err)
{
    memset(r, 0, sizeof *r);
    FILE *f = fopen(path, "rb");
    if (!f) return pnb_err_set(err, "%s: cannot open: %s", path, strerror(errno));
    char magic[NET_RAWCAP_MAGIC_LEN];
    size_t got = fread(magic, 1, sizeof magic, f);
    if (got != sizeof magic || memcmp(magic, NET_RAWCAP_MAGIC, sizeof magic) != 0) {
        int failed = ferror(f);
        int e = errno;
        fclose(f);
        if (failed) return pnb_err_set(err, "%s: cannot read: %s", path, strerror(e));
        return pnb_err_set(err, "%s: not a raw capture (no %s magic)", path, "PNBRAW1");
    }
    r->f = f;
    snprintf(r->path, sizeof r->path, "%s", path);
    return 0;
}

int net_rawcap_reader_next(net_rawcap_reader *r, uint64_t *t_ns, const uint8_t **data,
                           size_t *len, pnb_err *err)
{
    if (!r->f) return pnb_err_set(err, "raw capture is not open");
    uint8_t hdr[NET_RAWCAP_RECORD_HEADER];
    size_t got = fread(hdr, 1, sizeof hdr, r->f);
    if (got != sizeof hdr) {
        if (ferror(r->f))
            return pnb_err_set(err, "%s: read failed: %s", r->path, strerror(errno));
        if (got > 0) r->truncated = 1;
        return 0;
    }
    uint64_t t = get_u64le(hdr);
    uint32_t n = get_u32le(hdr + 8);
    if (n == 0 || n > NET_RAWCAP_MAX_RECORD)
        return pnb_err_set(err, "%s: record %llu has a bad length %u (damaged file?)",
                           r->path, (unsigned long long)r->records + 1, n);
    if (t < r->last_t_ns)
        return pnb_err_set(err, "%s: record %llu goes back in time (%llu ns after %llu ns)",
                           r->path, (unsigned long long)r->records + 1,
                           (unsigned long long)t, (unsigned long long)r->last_t_ns);
    if (n > r->buf_cap) {
        uint8_t *nb = realloc(r->buf, n);
        if (!nb) return pnb_err_set(err, "out of memory reading %s", r->path);
        r->buf = nb;
        r->buf_cap = n;
    }
    got = fread(r->buf, 1, n, r->f);
    if (got != n) {
        if (ferror(r->f))
            return pnb_err_set(err, "%s: read failed: %s", r->path, strerror(errno));
        r->truncated = 1;
        return 0;
    }
    r->last_t_ns = t;
    r->records++;
    *t_ns = t;
    *data = r->buf;
    *len = n;
    return 1;
}

int net_rawcap_reader_rewind(net_rawcap_reader *r, pnb_err *err)
{
    if (!r->f) return pnb_err_set(err, "raw capture is not open");
    if (fseek(r->f, NET_RAWCAP_MAGIC_LEN, SEEK_SET) != 0)
        return pnb_err_set(err, "%s: cannot seek: %s", r->path, strerror(errno));
    r->last_t_ns = 0;
    r->records = 0;
    r->truncated = 0;
    return 0;
}

void net_rawcap_reader_close(net_rawcap_reader *r)
{
    if (r->f) fclose(r->f);
    free(r->buf);
    memset(r, 0, sizeof *r);
}
