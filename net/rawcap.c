/* Raw stream captures: see net/rawcap.h for the file format. */
#include "net/rawcap.h"

#include <errno.h>
#include <fcntl.h>
#include <pthread.h>
#include <time.h>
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

/* PNB_RAW_TEST_DELAY_MS, read once: a slow disk for tests. */
static long test_delay_ms(void)
{
    static long ms = -1;
    if (ms < 0) {
        const char *v = getenv("PNB_RAW_TEST_DELAY_MS");
        long x = v ? strtol(v, NULL, 10) : 0;
        ms = x > 0 && x < 60000 ? x : 0;
    }
    return ms;
}

int net_rawcap_writer_flush(net_rawcap_writer *w, pnb_err *err)
{
    long delay = test_delay_ms();
    if (delay) nanosleep(&(struct timespec){delay / 1000, (delay % 1000) * 1000000L}, NULL);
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

/* ---- the writer thread ------------------------------------------------ */

#define ASYNC_FLUSH_MS 50

typedef struct raw_rec {
    struct raw_rec *next;
    uint64_t t_ns;
    size_t len;
    uint8_t data[];
} raw_rec;

struct net_rawcap_async {
    net_rawcap_writer w;          /* the thread's alone once started */
    pthread_t thread;
    pthread_mutex_t mu;
    pthread_cond_t cv;
    raw_rec *head, *tail;         /* the queue, under mu */
    size_t queued, cap;           /* bytes queued (headers included), at most */
    uint64_t dropped;             /* under mu */
    int closing;                  /* under mu */
    int failed;                   /* under mu: err holds the first error */
    pnb_err err;
};

static void free_list(raw_rec *list)
{
    while (list) {
        raw_rec *next = list->next;
        free(list);
        list = next;
    }
}

/* Writes the records of list (oldest first), frees them, and pushes them
 * to the kernel; the first error into *err.  Thread only. */
static int write_list(net_rawcap_async *a, raw_rec *list, pnb_err *err)
{
    int rc = 0;
    for (raw_rec *r = list; r && rc == 0; r = r->next)
        rc = net_rawcap_writer_append(&a->w, r->t_ns, r->data, r->len, err);
    free_list(list);
    if (rc == 0) rc = net_rawcap_writer_flush(&a->w, err);
    return rc;
}

static void *async_main(void *arg)
{
    net_rawcap_async *a = arg;
    pthread_mutex_lock(&a->mu);
    for (;;) {
        if (!a->head && !a->closing) {
            struct timespec ts;
            clock_gettime(CLOCK_MONOTONIC, &ts);
            ts.tv_nsec += ASYNC_FLUSH_MS * 1000000L;
            if (ts.tv_nsec >= 1000000000L) {
                ts.tv_sec++;
                ts.tv_nsec -= 1000000000L;
            }
            pthread_cond_timedwait(&a->cv, &a->mu, &ts);
        }
        raw_rec *list = a->head;
        a->head = a->tail = NULL;
        a->queued = 0;
        int closing = a->closing, failed = a->failed;
        pthread_mutex_unlock(&a->mu);
        pnb_err e = {0};
        /* After an error nothing more is written; the queue is only freed. */
        int rc = 0;
        if (failed) free_list(list);
        else if (list) rc = write_list(a, list, &e);
        pthread_mutex_lock(&a->mu);
        if (rc != 0 && !a->failed) {
            a->failed = 1;
            a->err = e;
        }
        if (closing && !a->head) break;
    }
    pthread_mutex_unlock(&a->mu);
    return NULL;
}

int net_rawcap_async_start(net_rawcap_async **out, net_rawcap_writer *w, size_t queue_bytes,
                           pnb_err *err)
{
    net_rawcap_async *a = calloc(1, sizeof *a);
    pnb_err ignored = {0};
    if (!a) {
        net_rawcap_writer_close(w, &ignored);
        return pnb_err_set(err, "out of memory");
    }
    a->w = *w;
    memset(w, 0, sizeof *w);
    a->cap = queue_bytes;
    pthread_condattr_t ca;
    pthread_condattr_init(&ca);
    pthread_condattr_setclock(&ca, CLOCK_MONOTONIC);
    pthread_mutex_init(&a->mu, NULL);
    pthread_cond_init(&a->cv, &ca);
    pthread_condattr_destroy(&ca);
    if (pthread_create(&a->thread, NULL, async_main, a) != 0) {
        net_rawcap_writer_close(&a->w, &ignored);
        pthread_cond_destroy(&a->cv);
        pthread_mutex_destroy(&a->mu);
        free(a);
        return pnb_err_set(err, "raw capture: cannot start its writer thread");
    }
    *out = a;
    return 0;
}

int net_rawcap_async_append(net_rawcap_async *a, uint64_t t_ns, const void *data, size_t len,
                            pnb_err *err)
{
    if (len == 0 || len > NET_RAWCAP_MAX_RECORD)
        return pnb_err_set(err, "raw capture record of %zu bytes (1 to %u)", len,
                           NET_RAWCAP_MAX_RECORD);
    size_t need = NET_RAWCAP_RECORD_HEADER + len;
    pthread_mutex_lock(&a->mu);
    int rc = 0;
    if (a->failed) {
        *err = a->err;
        rc = -1;
    } else if (a->queued + need > a->cap) {
        a->dropped++;
        rc = 1;
    }
    pthread_mutex_unlock(&a->mu);
    if (rc != 0) return rc;
    /* Copied outside the lock, so the thread is never kept waiting for it. */
    raw_rec *r = malloc(sizeof *r + len);
    if (!r) return pnb_err_set(err, "raw capture: out of memory");
    r->next = NULL;
    r->t_ns = t_ns;
    r->len = len;
    memcpy(r->data, data, len);
    pthread_mutex_lock(&a->mu);
    if (a->tail) a->tail->next = r;
    else a->head = r;
    a->tail = r;
    a->queued += need;
    pthread_mutex_unlock(&a->mu);
    return 0;
}

int net_rawcap_async_poll(net_rawcap_async *a, pnb_err *err)
{
    pthread_mutex_lock(&a->mu);
    int failed = a->failed;
    if (failed) *err = a->err;
    pthread_mutex_unlock(&a->mu);
    return failed ? -1 : 0;
}

uint64_t net_rawcap_async_dropped(net_rawcap_async *a)
{
    pthread_mutex_lock(&a->mu);
    uint64_t n = a->dropped;
    pthread_mutex_unlock(&a->mu);
    return n;
}

int net_rawcap_async_close(net_rawcap_async *a, pnb_err *err)
{
    if (!a) return 0;
    pthread_mutex_lock(&a->mu);
    a->closing = 1;
    pthread_cond_signal(&a->cv);
    pthread_mutex_unlock(&a->mu);
    pthread_join(a->thread, NULL);
    int rc = 0;
    if (a->failed) {
        *err = a->err;
        rc = -1;
    }
    pnb_err ce = {0};
    if (net_rawcap_writer_close(&a->w, &ce) != 0 && rc == 0) {
        *err = ce;
        rc = -1;
    }
    pthread_cond_destroy(&a->cv);
    pthread_mutex_destroy(&a->mu);
    free(a);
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
