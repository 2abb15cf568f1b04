/* Benchmark of the Axis wire decoders, on one core: frames per second for
 * binary and text frames of 354 values, decoded from 1500-byte chunks (one
 * Ethernet MTU), beside two simple peers measured in the same run:
 *   - text:   a line buffer split on "||" and tokenised with strtof;
 *   - binary: a byte buffer reassembled by header and memcpy.
 * Each figure is the median of RUNS runs (thread CPU time); ours and the
 * peer alternate within each run.  Also times the encoders.
 * Usage: bench_axis [runs]   (default 11, at least 9) */
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "src/axis/axis.h"

#define NVAL 354
#define CHUNK 1500

/* CPU time of this thread: the machine is shared (2 cores, builds running),
 * and time spent descheduled is not the decoder's. */
static double now_s(void)
{
    struct timespec t;
    clock_gettime(CLOCK_THREAD_CPUTIME_ID, &t);
    return (double)t.tv_sec + (double)t.tv_nsec * 1e-9;
}

static uint64_t rng_state = 12345;
static uint64_t rng_next(void)
{
    uint64_t z = (rng_state += 0x9E3779B97F4A7C15ull);
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
    return z ^ (z >> 31);
}

/* Positions in cm (first 3 of each bone) within +-300, angles within
 * +-180 degrees, each with 2..6 decimals, as Axis prints them. */
static void realistic_frame(float *v)
{
    for (int i = 0; i < NVAL; i++) {
        double span = i % 6 < 3 ? 300.0 : 180.0;
        int dec = 2 + (int)(rng_next() % 5);
        double scale = 1;
        for (int k = 0; k < dec; k++) scale *= 10;
        double u = (double)(rng_next() >> 11) * 0x1p-53 * 2 - 1;
        long q = (long)(u * span * scale);
        v[i] = (float)((double)q / scale);
    }
}

static int cmp_double(const void *a, const void *b)
{
    double x = *(const double *)a, y = *(const double *)b;
    return x < y ? -1 : x > y;
}

static double median(double *x, int n)
{
    qsort(x, (size_t)n, sizeof *x, cmp_double);
    return n % 2 ? x[n / 2] : (x[n / 2 - 1] + x[n / 2]) / 2;
}

/* ---- ours --------------------------------------------------------------- */

static long decode_ours(pnb_axis_decoder *d, const uint8_t *s, size_t n, double *sum)
{
    long frames = 0;
    double acc = 0;
    for (size_t pos = 0; pos < n; pos += CHUNK) {
        size_t c = n - pos < CHUNK ? n - pos : CHUNK;
        pnb_axis_decoder_feed(d, s + pos, c, NULL);
        pnb_axis_frame f;
        while (pnb_axis_decoder_next(d, &f) == 1) {
            acc += (double)f.values[0] + (double)f.values[f.nvalues - 1];
            frames++;
        }
    }
    *sum = acc;
    return frames;
}

/* ---- peers: the simple way to write each decoder ------------------------ */

typedef struct peer {
    char *buf;   /* (cap + 1) */
    size_t cap, len, scanned;
    float vals[NVAL + 16];
} peer;

static long decode_strtof(peer *p, const uint8_t *s, size_t n, double *sum)
{
    long frames = 0;
    double acc = 0;
    p->len = p->scanned = 0;
    for (size_t pos = 0; pos < n; pos += CHUNK) {
        size_t c = n - pos < CHUNK ? n - pos : CHUNK;
        memcpy(p->buf + p->len, s + pos, c);
        p->len += c;
        p->buf[p->len] = 0;
        char *end;
        while ((end = strstr(p->buf + p->scanned, "||")) != NULL) {
            *end = 0;
            char *q = p->buf, *e;
            strtoul(q, &e, 10); /* avatar index */
            q = e;
            while (*q == ' ') q++;
            while (*q && *q != ' ') q++; /* name */
            int nv = 0;
            for (;;) {
                float v = strtof(q, &e);
                if (e == q) break;
                if (nv < NVAL + 16) p->vals[nv] = v;
                nv++;
                q = e;
            }
            if (nv == NVAL) {
                acc += (double)p->vals[0] + (double)p->vals[NVAL - 1];
                frames++;
            }
            size_t used = (size_t)(end + 2 - p->buf);
            while (used < p->len && (p->buf[used] == '\r' || p->buf[used] == '\n')) used++;
            memmove(p->buf, p->buf + used, p->len - used + 1);
            p->len -= used;
            p->scanned = 0;
        }
        p->scanned = p->len > 0 ? p->len - 1 : 0;
    }
    *sum = acc;
    return frames;
}

static long decode_memcpy(peer *p, const uint8_t *s, size_t n, double *sum)
{
    long frames = 0;
    double acc = 0;
    uint8_t *b = (uint8_t *)p->buf;
    p->len = 0;
    for (size_t pos = 0; pos < n; pos += CHUNK) {
        size_t c = n - pos < CHUNK ? n - pos : CHUNK;
        memcpy(b + p->len, s + pos, c);
        p->len += c;
        size_t off = 0;
        while (p->len - off >= 64) {
            uint16_t tok, count;
            memcpy(&tok, b + off, 2);
            if (tok != 0xDDFF) {
                off++;
                continue;
            }
            memcpy(&count, b + off + 6, 2);
            size_t total = 64 + 4 * (size_t)count;
            if (p->len - off < total) break;
            if (count <= NVAL + 16) {
                memcpy(p->vals, b + off + 64, 4 * (size_t)count);
                acc += (double)p->vals[0] + (double)p->vals[count - 1];
                frames++;
            }
            off += total;
        }
        memmove(b, b + off, p->len - off);
        p->len -= off;
    }
    *sum = acc;
    return frames;
}

/* ---- driver -------------------------------------------------------------- */

typedef long (*peer_fn)(peer *, const uint8_t *, size_t, double *);

static void compare(const char *fmt, const uint8_t *s, size_t n, long nframes, int runs,
                    pnb_axis_decoder *d, peer *p, peer_fn pf, const char *peer_name,
                    double *ours_fps, double *peer_fps)
{
    double *t_ours = malloc((size_t)runs * sizeof *t_ours);
    double *t_peer = malloc((size_t)runs * sizeof *t_peer);
    double sum_ours = 0, sum_peer = 0;
    long f_ours = 0, f_peer = 0;
    for (int r = 0; r < runs; r++) {
        double t0 = now_s();
        f_ours = decode_ours(d, s, n, &sum_ours);
        double t1 = now_s();
        f_peer = pf(p, s, n, &sum_peer);
        double t2 = now_s();
        t_ours[r] = t1 - t0;
        t_peer[r] = t2 - t1;
    }
    if (f_ours != nframes || f_peer != nframes || sum_ours != sum_peer)
        printf("WARNING: %s decoders disagree: %ld/%ld frames, sums %.17g / %.17g\n", fmt,
               f_ours, f_peer, sum_ours, sum_peer);
    double mo = median(t_ours, runs), mp = median(t_peer, runs);
    *ours_fps = (double)nframes / mo;
    *peer_fps = (double)nframes / mp;
    printf("%-7s %-16s %12.0f %9.1f %7.2f\n", fmt, "pnb_axis", *ours_fps, (double)n / mo / 1e6,
           mp / mo);
    printf("%-7s %-16s %12.0f %9.1f %7.2f\n", fmt, peer_name, *peer_fps, (double)n / mp / 1e6, 1.0);
    free(t_ours);
    free(t_peer);
}

static double time_encode(pnb_axis_format fmt, const float *vals, long nframes, uint8_t *out,
                          size_t cap, int runs, size_t *len)
{
    double *t = malloc((size_t)runs * sizeof *t);
    for (int r = 0; r < runs; r++) {
        pnb_axis_encoder e;
        pnb_axis_encoder_init(&e, fmt);
        pnb_axis_frame f = {0};
        snprintf(f.avatar_name, sizeof f.avatar_name, "Avatar00");
        f.with_disp = 1;
        f.nvalues = NVAL;
        size_t o = 0;
        double t0 = now_s();
        for (long k = 0; k < nframes; k++) {
            f.values = vals + (size_t)k * NVAL;
            long l = pnb_axis_encode(&e, &f, out + o, cap - o);
            if (l < 0) {
                fprintf(stderr, "encode failed at frame %ld\n", k);
                exit(1);
            }
            o += (size_t)l;
        }
        t[r] = now_s() - t0;
        *len = o;
    }
    double m = median(t, runs);
    free(t);
    return (double)nframes / m;
}

int main(int argc, char **argv)
{
    int runs = argc > 1 ? atoi(argv[1]) : 11;
    if (runs < 9) runs = 9;
    const long NB = 20000, NT = 4000; /* binary and text frames per run */
    float *vals = malloc((size_t)NB * NVAL * sizeof *vals);
    for (long k = 0; k < NB; k++) realistic_frame(vals + (size_t)k * NVAL);
    size_t bcap = (size_t)NB * (64 + 4 * NVAL), tcap = (size_t)NT * 6000;
    uint8_t *bin = malloc(bcap), *txt = malloc(tcap);
    size_t bn, tn;
    double enc_bin = time_encode(PNB_AXIS_BINARY, vals, NB, bin, bcap, runs, &bn);
    double enc_txt = time_encode(PNB_AXIS_TEXT, vals, NT, txt, tcap, runs, &tn);

    pnb_err err = {0};
    pnb_axis_decoder *d = pnb_axis_decoder_create(NULL, &err);
    peer p = {0};
    p.cap = 1u << 20;
    p.buf = malloc(p.cap + 1);
    if (!d || !p.buf) {
        fprintf(stderr, "setup failed: %s\n", err.msg);
        return 1;
    }
    printf("Axis decode, %d values/frame, %d-byte chunks, median of %d runs, one core\n", NVAL,
           CHUNK, runs);
    printf("binary stream %ld frames (%.1f MB), text stream %ld frames (%.1f MB, %.0f B/frame)\n",
           NB, (double)bn / 1e6, NT, (double)tn / 1e6, (double)tn / (double)NT);
    printf("%-7s %-16s %12s %9s %7s\n", "format", "decoder", "frames/s", "MB/s", "speedup");
    double bo, bp, to, tp;
    compare("binary", bin, bn, NB, runs, d, &p, decode_memcpy, "memcpy simple", &bo, &bp);
    compare("text", txt, tn, NT, runs, d, &p, decode_strtof, "strtof simple", &to, &tp);
    printf("encode: binary %.0f frames/s, text %.0f frames/s (%d decimals)\n", enc_bin,
           enc_txt, PNB_AXIS_DEFAULT_DECIMALS);
    printf("targets: binary >= 1000000 f/s: %s; text >= 150000 f/s: %s; text >= 2x strtof: %s "
           "(%.2fx)\n",
           bo >= 1e6 ? "met" : "MISSED", to >= 150000 ? "met" : "MISSED",
           to >= 2 * tp ? "met" : "MISSED", to / tp);
    pnb_axis_decoder_destroy(d);
    free(p.buf);
    free(vals);
    free(bin);
    free(txt);
    return 0;
}
