/* `pnbridge record` behind a hostile proxy, over loopback:
 *   play -> proxy (this process) -> record
 * The proxy decodes what play sends, logs every frame with the time its
 * last byte went out, and forwards it re-chunked into random sizes from 1 to
 * 4000 bytes, optionally with garbage between frames.  The recording must
 * hold every frame the proxy sent, bit for bit, in order.  Then record is
 * killed with SIGKILL mid-take: the file must read (leniently if need be)
 * and hold every frame sent more than 100 ms before the kill, with the
 * take's rate in the header; also 0.25 s after the first frame, while the
 * rate is still being measured.
 */
#include <cjson/cJSON.h>
#include <netinet/tcp.h>
#include <poll.h>
#include <pthread.h>

#include "src/axis/axis.h"
#include "tests/support/record_util.h"

typedef struct proxy {
    int listen_fd, port, up_port;
    int rechunk, garbage;
    uint32_t seed;
    volatile int stop;
    pthread_t th;
    pthread_mutex_t mu;
    /* The frames forwarded, guarded by mu. */
    int nvalues;
    float *vals;          /* (n, nvalues) */
    int64_t *t_ns;        /* (n) monotonic time the frame's last byte was sent */
    long long *end_pos;   /* (n) stream offset just past the frame's bytes */
    int n, cap;
    long long garbage_bytes, chunks, small_chunks, big_chunks;
} proxy;

static uint32_t rnd(uint32_t *s)
{
    *s ^= *s << 13;
    *s ^= *s >> 17;
    *s ^= *s << 5;
    return *s;
}

/* 1 to 4000 bytes; half the draws below 64, so that frames are cut into
 * many small pieces as well as merged into big ones. */
static size_t chunk_size(uint32_t *s)
{
    uint32_t r = rnd(s);
    return 1 + rnd(s) % (r & 1 ? 4000u : 64u);
}

static int send_all(int fd, const uint8_t *p, size_t n)
{
    while (n) {
        ssize_t k = send(fd, p, n, MSG_NOSIGNAL);
        if (k < 0 && errno == EINTR) continue;
        if (k <= 0) return -1;
        p += k;
        n -= (size_t)k;
    }
    return 0;
}

/* Garbage that cannot be taken for part of the next frame: for text it ends
 * in a separator (bytes glued to the next frame's index would change the
 * index), for binary it is any bytes at all. */
static size_t make_garbage(uint8_t *out, uint32_t *s, int text)
{
    static const char junk[] = "0123456789 .-|abcXYZ\r\n\t\xff\xdd\xee";
    size_t n = 1 + rnd(s) % 300;
    for (size_t i = 0; i < n; i++)
        out[i] = text ? (uint8_t)junk[rnd(s) % (sizeof junk - 1)] : (uint8_t)rnd(s);
    if (text) out[n++] = '\n';
    return n;
}

static void log_frame(proxy *p, const pnb_axis_frame *f, long long end_pos)
{
    pthread_mutex_lock(&p->mu);
    if (p->n == p->cap) {
        int ncap = p->cap ? p->cap * 2 : 1024;
        float *nv = realloc(p->vals, (size_t)ncap * (size_t)f->nvalues * sizeof *nv);
        int64_t *nt = realloc(p->t_ns, (size_t)ncap * sizeof *nt);
        long long *ne = realloc(p->end_pos, (size_t)ncap * sizeof *ne);
        if (nv) p->vals = nv;
        if (nt) p->t_ns = nt;
        if (ne) p->end_pos = ne;
        if (nv && nt && ne) p->cap = ncap;
    }
    if (p->n < p->cap) {
        p->nvalues = f->nvalues;
        memcpy(p->vals + (size_t)p->n * (size_t)f->nvalues, f->values,
               (size_t)f->nvalues * sizeof *f->values);
        p->end_pos[p->n] = end_pos;
        p->t_ns[p->n++] = INT64_MAX; /* stamped when its bytes are out */
    }
    pthread_mutex_unlock(&p->mu);
}

static void *proxy_main(void *arg)
{
    proxy *p = arg;
    pnb_err err = {0};
    int cfd = -1, ufd = -1;
    pnb_axis_decoder *dec = pnb_axis_decoder_create(NULL, &err);
    static uint8_t in[65536];
    size_t out_cap = 1 << 20;
    uint8_t *out = malloc(out_cap);
    struct pollfd pf = {p->listen_fd, POLLIN, 0};
    while (!p->stop && cfd < 0)
        if (poll(&pf, 1, 20) == 1) cfd = accept(p->listen_fd, NULL, NULL);
    for (int tries = 0; cfd >= 0 && !p->stop && ufd < 0 && tries < 500; tries++) {
        struct sockaddr_in a = {.sin_family = AF_INET, .sin_port = htons((uint16_t)p->up_port)};
        a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
        ufd = socket(AF_INET, SOCK_STREAM, 0);
        if (connect(ufd, (struct sockaddr *)&a, sizeof a) != 0) {
            close(ufd);
            ufd = -1;
            ru_sleep_ms(10);
        }
    }
    if (cfd >= 0) {
        int one = 1;
        setsockopt(cfd, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one);
    }
    /* out[0..o) waits to be sent; sent_total and the frames' end_pos are
     * offsets in the whole forwarded stream, so a frame is stamped when the
     * chunk holding its last byte has gone out. */
    size_t o = 0, want = chunk_size(&p->seed);
    long long sent_total = 0, queued_total = 0;
    int stamped = 0, failed = 0;
    while (!p->stop && cfd >= 0 && ufd >= 0 && dec && out && !failed) {
        struct pollfd u = {ufd, POLLIN, 0};
        int ready = poll(&u, 1, 40); /* longer than a frame period: a pause is the end */
        if (ready == 1) {
            ssize_t got = read(ufd, in, sizeof in);
            if (got <= 0) break;
            pnb_axis_decoder_feed(dec, in, (size_t)got, &err);
            pnb_axis_frame f;
            while (pnb_axis_decoder_next(dec, &f) == 1) {
                if (o + f.raw_len + 400 > out_cap) break; /* cannot happen at 64 KiB reads */
                size_t o0 = o;
                if (p->garbage && rnd(&p->seed) % 3 == 0) {
                    size_t g = make_garbage(out + o, &p->seed, f.format == PNB_AXIS_TEXT);
                    o += g;
                    p->garbage_bytes += (long long)g;
                }
                memcpy(out + o, f.raw, f.raw_len);
                o += f.raw_len;
                if (f.format == PNB_AXIS_TEXT) {
                    memcpy(out + o, "\r\n", 2);
                    o += 2;
                }
                queued_total += (long long)(o - o0);
                log_frame(p, &f, queued_total);
            }
        }
        /* Without re-chunking everything goes at once; with it, chunks of the
         * drawn size go when that much is waiting, and the rest when the
         * upstream pauses. */
        size_t s = 0;
        while (s < o && !failed) {
            size_t k = p->rechunk ? want : o - s;
            if (k > o - s) {
                if (ready == 1) break;
                k = o - s;
            }
            failed = send_all(cfd, out + s, k) != 0;
            s += k;
            sent_total += (long long)k;
            p->chunks++;
            p->small_chunks += k < 100;
            p->big_chunks += k > 2000;
            want = chunk_size(&p->seed);
            /* Let the receiver read this chunk on its own. */
            if (p->rechunk) ru_sleep_ms((int)(rnd(&p->seed) % 2));
        }
        memmove(out, out + s, o - s);
        o -= s;
        int64_t now = ru_now_ns();
        pthread_mutex_lock(&p->mu);
        while (stamped < p->n && p->end_pos[stamped] <= sent_total)
            p->t_ns[stamped++] = failed ? INT64_MAX : now;
        pthread_mutex_unlock(&p->mu);
    }
    if (cfd >= 0) close(cfd);
    if (ufd >= 0) close(ufd);
    free(out);
    pnb_axis_decoder_destroy(dec);
    return NULL;
}

static int proxy_start(proxy *p, int up_port, int rechunk, int garbage, uint32_t seed)
{
    memset(p, 0, sizeof *p);
    p->up_port = up_port;
    p->rechunk = rechunk;
    p->garbage = garbage;
    p->seed = seed;
    pthread_mutex_init(&p->mu, NULL);
    p->listen_fd = socket(AF_INET, SOCK_STREAM, 0);
    struct sockaddr_in a = {.sin_family = AF_INET};
    a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    socklen_t al = sizeof a;
    if (bind(p->listen_fd, (struct sockaddr *)&a, sizeof a) != 0 ||
        listen(p->listen_fd, 4) != 0 ||
        getsockname(p->listen_fd, (struct sockaddr *)&a, &al) != 0)
        return -1;
    p->port = ntohs(a.sin_port);
    return pthread_create(&p->th, NULL, proxy_main, p);
}

static void proxy_stop(proxy *p)
{
    p->stop = 1;
    pthread_join(p->th, NULL);
    close(p->listen_fd);
    pthread_mutex_destroy(&p->mu);
}

static void proxy_free(proxy *p)
{
    free(p->vals);
    free(p->t_ns);
    free(p->end_pos);
}

typedef struct run {
    pid_t play, rec;
    proxy px;
    const char *out, *rlog, *plog;
} run;

static int run_start(run *r, const char *name, const char *src, const char *format,
                     int rechunk, int garbage, const char *duration, uint32_t seed)
{
    char up[32];
    r->plog = ru_path("%s.play.log", name);
    r->rlog = ru_path("%s.rec.log", name);
    r->out = ru_path("%s.bvh", name);
    const char *pargv[] = {ru_bin, "play", "--port", "0", "--loop", "--format", format,
                           "--decimals", "9", src, NULL};
    r->play = ru_spawn(pargv, r->plog, 0);
    int port = ru_play_port(r->plog, 10);
    if (port < 0) return -1;
    if (proxy_start(&r->px, port, rechunk, garbage, seed) != 0)
        return -1;
    snprintf(up, sizeof up, "127.0.0.1:%d", r->px.port);
    const char *rargv[] = {ru_bin, "record", "--upstream", up, "-o", r->out,
                           duration ? "--duration" : NULL, duration, NULL};
    r->rec = ru_spawn(rargv, r->rlog, 0);
    return 0;
}

static void run_end(run *r)
{
    proxy_stop(&r->px);
    kill(r->play, SIGTERM);
    ru_wait(r->play, 10);
}

/* The recording's frames are the first frames the proxy forwarded. */
static int check_prefix(const char *name, const pnb_motion *rec, proxy *px)
{
    int skip = px->nvalues - rec->skel.nchannels; /* reference values */
    if (px->n < rec->nframes || skip < 0) {
        CHECK_MSG(0, "%s: %d frames recorded, %d forwarded", name, rec->nframes, px->n);
        return -1;
    }
    for (int k = 0; k < rec->nframes; k++)
        if (!ru_frame_eq(rec->values + (size_t)k * (size_t)rec->skel.nchannels,
                         px->vals + (size_t)k * (size_t)px->nvalues + skip,
                         rec->skel.nchannels, -1)) {
            CHECK_MSG(0, "%s: frame %d differs from the one forwarded", name, k);
            return -1;
        }
    return 0;
}

/* Re-chunked (and garbled) streams come through whole. */
static void test_torture(const char *name, const char *src, const char *format, int garbage,
                         uint32_t seed)
{
    run r;
    if (run_start(&r, name, src, format, 1, garbage, garbage ? NULL : "1.5", seed) != 0) {
        CHECK_MSG(0, "%s: cannot start the proxy", name);
        return;
    }
    int rc;
    int64_t t_term = 0;
    if (garbage) {
        /* Ended by SIGTERM: it must finish the file and exit 0. */
        CHECK_INT(ru_wait_file(r.out, 10), 0);
        ru_sleep_ms(1000);
        t_term = ru_now_ns();
        kill(r.rec, SIGTERM);
    }
    rc = ru_wait(r.rec, 20);
    run_end(&r);
    CHECK_MSG(rc == 0, "%s: record exited %d", name, rc);
    pnb_motion rec;
    if (rc != 0 || ru_read(r.out, &rec, 0) != 0) {
        ru_show_log("record", r.rlog);
        ru_show_log("play", r.plog);
        proxy_free(&r.px);
        return;
    }
    if (!garbage) CHECK_INT(rec.nframes, 180);
    int sent_before = 0;
    for (int i = 0; i < r.px.n; i++) sent_before += r.px.t_ns[i] < t_term - 100000000LL;
    if (garbage)
        CHECK_MSG(rec.nframes >= sent_before, "%s: %d frames recorded, %d sent before SIGTERM",
                  name, rec.nframes, sent_before);
    check_prefix(name, &rec, &r.px);
    CHECK_MSG(r.px.small_chunks > 0 && r.px.big_chunks > 0, "%s: chunks were not mixed", name);
    printf("%s: %d frames recorded, %lld chunks (%lld < 100 B, %lld > 2000 B), "
           "%lld garbage bytes\n", name, rec.nframes, r.px.chunks, r.px.small_chunks,
           r.px.big_chunks, r.px.garbage_bytes);
    if (garbage) {
        char *side = tu_slurp(ru_path("%s.json", name), NULL);
        cJSON *j = side ? cJSON_Parse(side) : NULL;
        cJSON *notes = cJSON_GetObjectItem(j, "notes");
        CHECK(cJSON_IsTrue(cJSON_GetObjectItem(j, "complete")));
        CHECK(cJSON_GetNumberValue(cJSON_GetObjectItem(notes, "garbage_bytes_skipped")) > 0);
        cJSON_Delete(j);
        free(side);
    }
    pnb_motion_free(&rec);
    proxy_free(&r.px);
}

/* SIGKILL mid-take: every frame sent 100 ms before the kill is in the file.
 * The file appears with the first frame, so after_ms counts from about
 * then; measuring: the kill must come before record has measured the rate
 * (0.5 s), which its log shows. */
static void test_kill(const char *name, const char *src, const char *format, int after_ms,
                      int measuring)
{
    run r;
    if (run_start(&r, name, src, format, 0, 0, NULL, 1) != 0) {
        CHECK_MSG(0, "%s: cannot start the proxy", name);
        return;
    }
    CHECK_INT(ru_wait_file(r.out, 10), 0);
    ru_sleep_ms(after_ms);
    int64_t t_kill = ru_now_ns();
    kill(r.rec, SIGKILL);
    int rc = ru_wait(r.rec, 10);
    run_end(&r);
    CHECK_INT(rc, 128 + SIGKILL);
    char *log = tu_slurp(r.rlog, NULL);
    int measured = log && strstr(log, "record: rate: ") != NULL;
    free(log);
    CHECK_MSG(measured == !measuring, "%s: killed %s the rate was measured", name,
              measured ? "after" : "before");
    pnb_motion rec;
    pnb_err err = {0};
    pnb_bvh_opts o = {.lenient = 1, .warning = {0}};
    if (pnb_bvh_read(r.out, &rec, &o, &err) != 0) {
        CHECK_MSG(0, "%s: the killed recording does not read: %s", name, err.msg);
        proxy_free(&r.px);
        return;
    }
    int old = 0, sent = 0;
    for (int i = 0; i < r.px.n; i++) {
        old += r.px.t_ns[i] <= t_kill - 100000000LL;
        sent += r.px.t_ns[i] <= t_kill;
    }
    CHECK_MSG(rec.nframes >= old, "%s: %d frames in the file, %d sent 100 ms before the kill",
              name, rec.nframes, old);
    check_prefix(name, &rec, &r.px);
    /* The early estimate (a standard rate from the first 2, 4, 8, 16
     * frames) or the measured rate is in the header, not the provisional
     * 60 fps. */
    CHECK_MSG(rec.rate == 120, "%s: the killed recording says %g fps, the take 120", name,
              rec.rate);
    printf("%s: killed after %d frames sent; file holds %d (%d were >100 ms old) at %g fps%s%s\n",
           name, sent, rec.nframes, old, rec.rate, o.warning[0] ? "; lenient: " : "", o.warning);
    pnb_motion_free(&rec);
    proxy_free(&r.px);
}

int main(void)
{
    int rc = ru_init("test_record_torture");
    if (rc) return rc;
    int64_t t0 = ru_now_ns();
    const char *s180 = ru_path("torture180.bvh"), *s354 = ru_path("torture354.bvh");
    CHECK_INT(ru_write_synthetic(s180, PNB_LAYOUT_NODISP, 120, 240, 11), 0);
    CHECK_INT(ru_write_synthetic(s354, PNB_LAYOUT_DISP, 120, 240, 12), 0);
    test_torture("chunks-text", s180, "text", 0, 0x9e3779b9u);
    test_torture("chunks-binary", s354, "binary", 0, 0x85ebca6bu);
    test_torture("garbage-text", s354, "text", 1, 0xc2b2ae35u);
    test_torture("garbage-binary", s180, "binary-old", 1, 0x27d4eb2fu);
    test_kill("kill-early-binary", s180, "binary", 250, 1);
    test_kill("kill-early-text", s354, "text", 250, 1);
    test_kill("kill-binary", s354, "binary", 700, 0);
    test_kill("kill-text", s180, "text", 1013, 0);
    test_kill("kill-binary-old", s180, "binary-old", 1257, 0);
    printf("test_record_torture: %.1f s\n", (double)(ru_now_ns() - t0) / 1e9);
    ru_cleanup();
    return check_summary("test_record_torture");
}
