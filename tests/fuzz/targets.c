/* The bodies of the fuzz targets (see targets.h).  Compiled twice: by
 * tests/fuzz/run.sh with clang and libFuzzer, and by CTest through
 * tests/test_fuzz_regress.c, which #includes this file, with gcc and the
 * project's warning flags.  Every check that fails calls fuzz_fail, which
 * prints what broke and aborts: a crash for libFuzzer, a failure for CTest.
 */
#include "tests/fuzz/targets.h"

#include <cjson/cJSON.h>
#include <limits.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

#include "model/checkpoint.h"
#include "src/axis/axis.h"
#include "src/bvh/bvh.h"
#include "src/proto/ctlproto.h"
#include "src/proto/httpreq.h"

#define FUZZ_CHECK(cond)                                                     \
    do {                                                                     \
        if (!(cond)) fuzz_fail(__FILE__, __LINE__, #cond);                   \
    } while (0)

static void fuzz_fail(const char *file, int line, const char *what)
{
    fprintf(stderr, "%s:%d: fuzz invariant broken: %s\n", file, line, what);
    abort();
}

/* ---- chunk sizes ------------------------------------------------------- */

/* Cuts a stream into chunks whose sizes come from one input byte, so that
 * a crashing input reproduces with the same cuts: mostly 0..15 bytes (0 is
 * a legal empty read), sometimes up to 300, sometimes the whole rest. */
typedef struct fuzz_chunker {
    uint32_t state;
} fuzz_chunker;

static size_t fuzz_next_chunk(fuzz_chunker *c, size_t left)
{
    c->state = c->state * 1103515245u + 12345u;
    uint32_t r = c->state >> 16;
    size_t n;
    switch (r & 7u) {
    case 0: n = left; break;
    case 1: case 2: n = (r >> 3) % 301u; break;
    default: n = (r >> 3) & 15u; break;
    }
    return n < left ? n : left;
}

/* ---- BVH --------------------------------------------------------------- */

static void bvh_roundtrip(const pnb_motion *m)
{
    char *buf = NULL;
    size_t len = 0;
    FILE *f = open_memstream(&buf, &len);
    FUZZ_CHECK(f != NULL);
    pnb_err err = {0};
    int rc = pnb_bvh_write(f, m, &err);
    FUZZ_CHECK(fclose(f) == 0);
    /* The writer checks that its output reads back, so a refusal is not a
     * bug; what it does write must read back identically. */
    if (rc == 0) {
        pnb_motion back;
        memset(&back, 0, sizeof back);
        pnb_err err2 = {0};
        if (pnb_bvh_parse(buf, len, "roundtrip", &back, NULL, &err2) != 0) {
            fprintf(stderr, "re-read failed: %s\n", err2.msg);
            fuzz_fail(__FILE__, __LINE__, "written BVH reads back");
        }
        FUZZ_CHECK(back.nframes == m->nframes);
        FUZZ_CHECK(back.skel.njoints == m->skel.njoints);
        FUZZ_CHECK(back.skel.nchannels == m->skel.nchannels);
        for (int j = 0; j < m->skel.njoints; j++) {
            const pnb_joint *a = &m->skel.joints[j], *b = &back.skel.joints[j];
            FUZZ_CHECK(strcmp(a->name, b->name) == 0);
            FUZZ_CHECK(a->parent == b->parent && a->nch == b->nch);
            FUZZ_CHECK(memcmp(a->offset, b->offset, sizeof a->offset) == 0);
        }
        size_t nv = (size_t)m->nframes * (size_t)m->skel.nchannels;
        if (nv) FUZZ_CHECK(memcmp(m->values, back.values, nv * sizeof(float)) == 0);
        if (m->rate > 0) FUZZ_CHECK(back.rate == m->rate);
        pnb_motion_free(&back);
    }
    free(buf);
}

int fuzz_bvh(const uint8_t *data, size_t size)
{
    for (int lenient = 0; lenient <= 1; lenient++) {
        pnb_bvh_opts opts;
        memset(&opts, 0, sizeof opts);
        opts.lenient = lenient;
        pnb_motion m;
        memset(&m, 0, sizeof m);
        pnb_err err = {0};
        if (pnb_bvh_parse((const char *)data, size, "fuzz", &m, &opts, &err) == 0) {
            FUZZ_CHECK(m.skel.njoints >= 1 && m.skel.nchannels >= 1);
            FUZZ_CHECK(m.nframes >= 0);
            FUZZ_CHECK((m.nframes == 0) == (m.values == NULL));
            if (!lenient) FUZZ_CHECK(opts.warning[0] == 0);
            bvh_roundtrip(&m);
            pnb_motion_free(&m);
        } else {
            FUZZ_CHECK(err.msg[0] != 0);
            FUZZ_CHECK(m.values == NULL && m.skel.joints == NULL);
        }
    }
    return 0;
}

/* ---- Axis wire decoder -------------------------------------------------- */

/* What a decoding produced, to compare chunked with whole. */
typedef struct axis_digest {
    uint64_t frames, hash;
} axis_digest;

static uint64_t mix(uint64_t h, const void *p, size_t n)
{
    const uint8_t *b = p;
    for (size_t i = 0; i < n; i++) h = (h ^ b[i]) * 1099511628211ull;
    return h;
}

/* A text frame written back at its own decimals reads back as the same
 * values, IDX and name (when its name can be written at all: the decoder
 * takes control bytes in names, the encoder does not). */
static pnb_axis_decoder *axis_create(uint8_t o);

static void axis_reencode(const pnb_axis_frame *f)
{
    static pnb_axis_decoder *d;
    static uint8_t buf[PNB_AXIS_MAX_VALUES * 12 + 256];
    if (f->decimals == PNB_AXIS_MAX_DECIMALS) return; /* may have been cut to 9 */
    pnb_axis_encoder e;
    pnb_axis_encoder_init(&e, PNB_AXIS_TEXT);
    if (pnb_axis_encode_frame_bound(&e, f) > sizeof buf) return;
    long l = pnb_axis_encode(&e, f, buf, sizeof buf);
    if (l < 0) return;
    pnb_err err = {0};
    if (!d) d = axis_create(0); /* the same counts as every target decoder */
    pnb_axis_decoder_reset(d);
    FUZZ_CHECK(pnb_axis_decoder_feed(d, buf, (size_t)l, &err) == 0);
    pnb_axis_frame g;
    FUZZ_CHECK(pnb_axis_decoder_next(d, &g) == 1);
    FUZZ_CHECK(g.nvalues == f->nvalues && g.decimals <= f->decimals);
    FUZZ_CHECK(memcmp(g.values, f->values, (size_t)f->nvalues * sizeof(float)) == 0);
    FUZZ_CHECK(g.avatar_index == f->avatar_index && !strcmp(g.avatar_id, f->avatar_id) &&
               !strcmp(g.avatar_name, f->avatar_name));
    while (pnb_axis_decoder_next(d, &g) == 1) {
    }
}

static void axis_check_frame(const pnb_axis_decoder *d, const pnb_axis_frame *f,
                             axis_digest *dg)
{
    FUZZ_CHECK(f->nvalues >= 1 && f->nvalues <= PNB_AXIS_MAX_VALUES);
    FUZZ_CHECK(f->values != NULL && f->raw != NULL && f->raw_len > 0);
    FUZZ_CHECK(memchr(f->avatar_name, 0, PNB_AXIS_NAME_MAX) != NULL);
    if (f->format == PNB_AXIS_TEXT) {
        FUZZ_CHECK(f->raw_len >= 2);
        FUZZ_CHECK(f->raw[f->raw_len - 1] == '|' && f->raw[f->raw_len - 2] == '|');
        FUZZ_CHECK(!f->has_frame_index);
    } else {
        FUZZ_CHECK(f->raw_len == PNB_AXIS_HEADER_SIZE + 4u * (size_t)f->nvalues);
        FUZZ_CHECK(f->raw[0] == 0xFF && f->raw[1] == 0xDD);
        FUZZ_CHECK(f->has_frame_index == (f->format == PNB_AXIS_BINARY));
    }
    FUZZ_CHECK(memchr(f->avatar_id, 0, PNB_AXIS_NAME_MAX) != NULL);
    for (int i = 0; i < f->nvalues; i++) FUZZ_CHECK(isfinite(f->values[i]));
    if (f->format == PNB_AXIS_TEXT) {
        FUZZ_CHECK(f->has_decimals && f->decimals >= 0 && f->decimals <= PNB_AXIS_MAX_DECIMALS);
        axis_reencode(f);
    } else {
        FUZZ_CHECK(!f->has_decimals && !f->raw_breaks && !f->avatar_id[0]);
    }
    /* Reads every value and raw byte, so ASan sees a bad pointer. */
    uint64_t h = dg->hash;
    h = mix(h, &f->format, sizeof f->format);
    h = mix(h, &f->avatar_index, sizeof f->avatar_index);
    h = mix(h, f->avatar_id, strlen(f->avatar_id));
    h = mix(h, &f->decimals, sizeof f->decimals);
    h = mix(h, &f->raw_breaks, sizeof f->raw_breaks);
    h = mix(h, f->avatar_name, strlen(f->avatar_name));
    h = mix(h, &f->frame_index, sizeof f->frame_index);
    h = mix(h, &f->nvalues, sizeof f->nvalues);
    h = mix(h, f->values, (size_t)f->nvalues * sizeof(float));
    h = mix(h, f->raw, f->raw_len);
    dg->hash = h;
    dg->frames++;
    (void)d;
}

typedef struct axis_push_ctx {
    const pnb_axis_decoder *d;
    axis_digest *dg;
    unsigned stop_every;
    unsigned calls;
} axis_push_ctx;

static int axis_push_fn(void *user, const pnb_axis_frame *f)
{
    axis_push_ctx *ctx = user;
    axis_check_frame(ctx->d, f, ctx->dg);
    ctx->calls++;
    return ctx->stop_every && ctx->calls % ctx->stop_every == 0;
}

static pnb_axis_decoder *axis_create(uint8_t o)
{
    pnb_axis_decoder_opts opts;
    memset(&opts, 0, sizeof opts);
    opts.header = (pnb_axis_header_mode)(o % 4u % 3u);
    opts.no_default_counts = (o >> 2) & 1;
    opts.max_frame_bytes = (o >> 3) & 1 ? PNB_AXIS_MIN_MAX_FRAME : 0;
    pnb_err err = {0};
    pnb_axis_decoder *d = pnb_axis_decoder_create(&opts, &err);
    FUZZ_CHECK(d != NULL);
    /* Small counts, so that short inputs can hold whole frames. */
    FUZZ_CHECK(pnb_axis_decoder_accept(d, 3, 0, 0, &err) == 0);
    FUZZ_CHECK(pnb_axis_decoder_accept(d, 6, 1, 0, &err) == 0);
    FUZZ_CHECK(pnb_axis_decoder_accept(d, 9, 1, 1, &err) == 0);
    return d;
}

/* Creating a decoder costs two large allocations, which under ASan made
 * every run ~3 ms, so decoders are kept per option set (the low 4 bits of
 * the option byte) and reset between inputs; reset keeps the counters,
 * hence the deltas below.  Left for the process exit to free. */
static pnb_axis_decoder *axis_cache[2][16];

static pnb_axis_decoder *axis_get(uint8_t o, int which)
{
    pnb_axis_decoder **slot = &axis_cache[which][o & 15u];
    if (!*slot) *slot = axis_create(o);
    pnb_axis_decoder_reset(*slot);
    return *slot;
}

static void axis_drain(pnb_axis_decoder *d, axis_digest *dg, size_t cap)
{
    pnb_axis_frame f;
    while (pnb_axis_decoder_next(d, &f) == 1) {
        axis_check_frame(d, &f, dg);
        FUZZ_CHECK(pnb_axis_decoder_buffered(d) <= cap);
    }
    FUZZ_CHECK(pnb_axis_decoder_buffered(d) <= cap);
}

static pnb_axis_stats axis_delta(const pnb_axis_stats *now, const pnb_axis_stats *then)
{
    pnb_axis_stats d;
    d.bytes_in = now->bytes_in - then->bytes_in;
    d.frames = now->frames - then->frames;
    d.text_frames = now->text_frames - then->text_frames;
    d.binary_frames = now->binary_frames - then->binary_frames;
    d.skipped_bytes = now->skipped_bytes - then->skipped_bytes;
    d.rejected_frames = now->rejected_frames - then->rejected_frames;
    d.rejected_bytes = now->rejected_bytes - then->rejected_bytes;
    d.invalid_frames = now->invalid_frames - then->invalid_frames;
    d.oversize = now->oversize - then->oversize;
    return d;
}

int fuzz_axis(const uint8_t *data, size_t size)
{
    if (size < 2) return 0;
    uint8_t o = data[0];
    fuzz_chunker ch = {data[1]};
    const uint8_t *s = data + 2;
    size_t n = size - 2;
    size_t cap = (o >> 3) & 1 ? PNB_AXIS_MIN_MAX_FRAME : PNB_AXIS_DEFAULT_MAX_FRAME;
    int push = (o >> 4) & 1;
    pnb_err err = {0};

    /* Chunked, pull or callback style. */
    pnb_axis_decoder *d = axis_get(o, 0);
    pnb_axis_stats st0 = *pnb_axis_decoder_stats(d);
    size_t footprint = pnb_axis_decoder_footprint(d);
    axis_digest a = {0, 1469598103934665603ull};
    for (size_t at = 0; at < n || at == 0;) {
        size_t k = fuzz_next_chunk(&ch, n - at);
        if (push) {
            axis_push_ctx ctx = {d, &a, (o >> 5) & 3u, 0};
            long got = pnb_axis_decoder_push(d, s + at, k, axis_push_fn, &ctx, &err);
            FUZZ_CHECK(got >= 0 && (unsigned long)got == ctx.calls);
        } else {
            FUZZ_CHECK(pnb_axis_decoder_feed(d, s + at, k, &err) == 0);
            /* A second feed before draining must be refused. */
            if (k && (o & 0x80u)) FUZZ_CHECK(pnb_axis_decoder_feed(d, s, 1, &err) < 0);
        }
        axis_drain(d, &a, cap);
        at += k;
        if (n == 0) break;
    }
    pnb_axis_stats chunked = axis_delta(pnb_axis_decoder_stats(d), &st0);
    FUZZ_CHECK(chunked.bytes_in == n);
    FUZZ_CHECK(chunked.frames == a.frames);
    FUZZ_CHECK(chunked.frames == chunked.text_frames + chunked.binary_frames);
    FUZZ_CHECK(chunked.skipped_bytes + chunked.rejected_bytes <= n);
    FUZZ_CHECK(pnb_axis_decoder_footprint(d) == footprint);

    /* The same stream in one piece must give the same frames. */
    pnb_axis_decoder *w = axis_get(o, 1);
    pnb_axis_stats sw0 = *pnb_axis_decoder_stats(w);
    axis_digest b = {0, 1469598103934665603ull};
    FUZZ_CHECK(pnb_axis_decoder_feed(w, s, n, &err) == 0);
    axis_drain(w, &b, cap);
    pnb_axis_stats whole = axis_delta(pnb_axis_decoder_stats(w), &sw0);
    const pnb_axis_stats *sw = &whole;
    if (a.frames != b.frames || a.hash != b.hash ||
        chunked.skipped_bytes != sw->skipped_bytes ||
        chunked.rejected_frames != sw->rejected_frames ||
        chunked.invalid_frames != sw->invalid_frames) {
        fprintf(stderr,
                "chunked: %llu frames, %llu skipped, %llu rejected; "
                "whole: %llu frames, %llu skipped, %llu rejected\n",
                (unsigned long long)a.frames, (unsigned long long)chunked.skipped_bytes,
                (unsigned long long)chunked.rejected_frames, (unsigned long long)b.frames,
                (unsigned long long)sw->skipped_bytes,
                (unsigned long long)sw->rejected_frames);
        fuzz_fail(__FILE__, __LINE__, "chunked decoding equals whole decoding");
    }
    pnb_axis_decoder_reset(w);
    FUZZ_CHECK(pnb_axis_decoder_buffered(w) == 0);
    return 0;
}

/* ---- control channel ---------------------------------------------------- */

#define CTL_TOKEN "s3cr3t-fuzz-token"

static cJSON *ctl_status(void *user)
{
    (void)user;
    cJSON *o = cJSON_CreateObject();
    if (o) {
        cJSON_AddNumberToObject(o, "frames", 12);
        cJSON_AddStringToObject(o, "source", "fuzz");
    }
    return o;
}

static cJSON *ctl_clients(void *user)
{
    (void)user;
    cJSON *a = cJSON_CreateArray();
    cJSON *c = cJSON_CreateObject();
    if (c) cJSON_AddStringToObject(c, "peer", "127.0.0.1:1");
    if (a && c) cJSON_AddItemToArray(a, c);
    else cJSON_Delete(c);
    return a;
}

static int ctl_record_start(void *user, const char *path, const char *avatar, int force,
                            pnb_err *err)
{
    int *recording = user;
    FUZZ_CHECK(path != NULL);
    (void)avatar;
    if (*recording && !force) return pnb_err_set(err, "already recording");
    if (path[0] == 'x') return pnb_err_set(err, "%s: cannot create", path);
    *recording = 1;
    return 0;
}

static int ctl_record_stop(void *user, long long *frames, pnb_err *err)
{
    int *recording = user;
    if (!*recording) return pnb_err_set(err, "not recording");
    *recording = 0;
    *frames = 42;
    return 0;
}

static int ctl_cue(void *user, const char *segment, const char *avatar, char *used, size_t cap,
                   pnb_err *err)
{
    (void)user;
    FUZZ_CHECK(segment != NULL);
    if (segment[0] != 'm') return pnb_err_set(err, "no segment \"%.40s\"", segment);
    snprintf(used, cap, "%s", avatar ? avatar : "Avatar00");
    return 0;
}

static int ctl_arm(void *user, const char *const *segments, int n, pnb_err *err)
{
    (void)user;
    FUZZ_CHECK(n >= 0 && n <= 16);
    for (int i = 0; i < n; i++)
        if (!segments[i] || segments[i][0] != 'm') return pnb_err_set(err, "no such segment");
    return 0;
}

static cJSON *ctl_armed(void *user)
{
    (void)user;
    return cJSON_CreateArray();
}

static cJSON *ctl_library(void *user)
{
    (void)user;
    cJSON *o = cJSON_CreateObject();
    cJSON *segs = cJSON_AddArrayToObject(o, "segments");
    cJSON *g = cJSON_CreateObject();
    if (g) cJSON_AddStringToObject(g, "name", "men-uchi");
    if (segs && g) cJSON_AddItemToArray(segs, g);
    else cJSON_Delete(g);
    if (o) cJSON_AddStringToObject(o, "path", "recordings/kata");
    return o;
}

/* Refused while recording, so that both replies are reached. */
static cJSON *ctl_reload(void *user, pnb_err *err)
{
    int *recording = user;
    if (*recording) {
        pnb_err_set(err, "index.json: not JSON");
        return NULL;
    }
    cJSON *o = cJSON_CreateObject();
    if (o) cJSON_AddNumberToObject(o, "segments", 1);
    return o;
}

/* A table from before the library commands, and one with them. */
static const pnb_ctl_ops ctl_ops = {ctl_status, ctl_clients, ctl_record_start,
                                    ctl_record_stop, ctl_cue, ctl_arm, ctl_armed, NULL,
                                    NULL, NULL, NULL};
static const pnb_ctl_ops ctl_ops_library = {ctl_status, ctl_clients, ctl_record_start,
                                            ctl_record_stop, ctl_cue, ctl_arm, ctl_armed,
                                            ctl_library, ctl_reload, NULL, NULL};

/* memmem, which is not POSIX. */
static int has_bytes(const char *hay, size_t n, const char *needle)
{
    size_t k = strlen(needle);
    for (size_t i = 0; k <= n && i <= n - k; i++)
        if (memcmp(hay + i, needle, k) == 0) return 1;
    return 0;
}

/* A reply is one JSON object line with a boolean "ok".  When the request
 * line did not hold the token (line NULL: a transport error), the reply
 * must not either: replies may echo what the client sent (an "id", a
 * misspelt key), but never reveal the secret. */
static void ctl_check_reply(const char *reply, size_t len, const char *line,
                            size_t line_len)
{
    FUZZ_CHECK(len >= 2 && strlen(reply) == len && reply[len - 1] == '\n');
    FUZZ_CHECK(memchr(reply, '\n', len - 1) == NULL);
    cJSON *j = cJSON_ParseWithLength(reply, len);
    FUZZ_CHECK(j != NULL && cJSON_IsObject(j));
    FUZZ_CHECK(cJSON_IsBool(cJSON_GetObjectItemCaseSensitive(j, "ok")));
    if (!line || !has_bytes(line, line_len, CTL_TOKEN))
        FUZZ_CHECK(!has_bytes(reply, len, CTL_TOKEN));
    cJSON_Delete(j);
}

int fuzz_ctl(const uint8_t *data, size_t size)
{
    if (size < 2) return 0;
    uint8_t o = data[0];
    fuzz_chunker ch = {data[1]};
    const char *s = (const char *)data + 2;
    size_t n = size - 2;
    size_t max = (o & 1u) ? 0 : 16u + (size_t)(o >> 2) * 4u;

    pnb_ctl_lines l;
    pnb_ctl_lines_init(&l, max);
    int recording = 0;
    pnb_ctl_session sess;
    pnb_ctl_session_init(&sess, (o & 0x80u) ? &ctl_ops_library : &ctl_ops, &recording,
                         (o & 2u) ? CTL_TOKEN : NULL);

    int open = 1;
    for (size_t at = 0; open && at < n;) {
        size_t k = fuzz_next_chunk(&ch, n - at);
        if (k == 0) k = 1;
        /* Like a read callback: frame every line of this chunk. */
        size_t off = 0;
        while (open && off < k) {
            size_t used = 0, line_len = 0;
            const char *line = NULL;
            int rc = pnb_ctl_lines_feed(&l, s + at + off, k - off, &used, &line, &line_len);
            FUZZ_CHECK(used <= k - off);
            if (rc == PNB_CTL_LINE_TOO_LONG) {
                size_t elen = 0;
                char *e = pnb_ctl_error_line("line too long", &elen);
                FUZZ_CHECK(e != NULL);
                ctl_check_reply(e, elen, NULL, 0);
                free(e);
                open = 0;
                break;
            }
            FUZZ_CHECK(rc == 0 || rc == 1);
            if (rc == 0) {
                FUZZ_CHECK(used == k - off);
                off = k;
                break;
            }
            FUZZ_CHECK(used >= 1 && line != NULL);
            FUZZ_CHECK(line_len <= l.max);
            FUZZ_CHECK(memchr(line, '\n', line_len) == NULL);
            off += used;
            char *reply = NULL;
            size_t reply_len = 0;
            int r = pnb_ctl_session_line(&sess, line, line_len, &reply, &reply_len);
            FUZZ_CHECK(r == PNB_CTL_KEEP || r == PNB_CTL_CLOSE);
            if (reply) ctl_check_reply(reply, reply_len, line, line_len);
            free(reply);
            if (r == PNB_CTL_CLOSE) open = 0;
        }
        at += k;
    }
    pnb_ctl_lines_free(&l);
    return 0;
}

/* ---- HTTP request head ---------------------------------------------------- */

static void http_check_complete(const pnb_httpreq *r, size_t cap)
{
    FUZZ_CHECK(r->method != NULL && r->path != NULL);
    FUZZ_CHECK(r->method[0] != 0);
    FUZZ_CHECK(r->version_minor >= 0);
    FUZZ_CHECK(r->nheaders <= PNB_HTTP_MAX_HEADERS);
    FUZZ_CHECK(r->head_len <= cap);
    for (size_t i = 0; i < r->nheaders; i++) {
        const pnb_http_header *h = &r->headers[i];
        FUZZ_CHECK(h->name != NULL && h->value != NULL && h->name[0] != 0);
        FUZZ_CHECK(h->name >= r->buf && h->name < r->buf + sizeof r->buf);
        FUZZ_CHECK(pnb_httpreq_header(r, h->name) != NULL);
        FUZZ_CHECK(pnb_httpreq_header_count(r, h->name) >= 1);
        size_t vl = strlen(h->value);
        if (vl) FUZZ_CHECK(h->value[0] != ' ' && h->value[vl - 1] != ' ' &&
                           h->value[0] != '\t' && h->value[vl - 1] != '\t');
        (void)pnb_http_list_has(h->value, "close");
        (void)pnb_http_list_has(h->value, "websocket");
    }
    if (r->version_minor == 1) FUZZ_CHECK(pnb_httpreq_header_count(r, "Host") == 1);
    int ka = pnb_httpreq_keep_alive(r);
    FUZZ_CHECK(ka == 0 || ka == 1);
    int hb = pnb_httpreq_has_body(r);
    FUZZ_CHECK(hb >= -1 && hb <= 1);
    FUZZ_CHECK(strchr(r->path, '?') == NULL || r->query == NULL);
}

int fuzz_http(const uint8_t *data, size_t size)
{
    if (size < 2) return 0;
    uint8_t o = data[0];
    fuzz_chunker ch = {data[1]};
    const char *s = (const char *)data + 2;
    size_t n = size - 2;
    size_t cap = o < 128 ? PNB_HTTP_HEAD_MAX : 64u + (size_t)(o - 128u) * 16u;

    /* Up to three pipelined requests, each parsed from where the last
     * head ended. */
    size_t at = 0;
    for (int req = 0; req < 3 && at <= n; req++) {
        pnb_httpreq *r = malloc(sizeof *r);
        FUZZ_CHECK(r != NULL);
        pnb_httpreq_init(r, cap);
        pnb_http_result res = PNB_HTTP_NEED_MORE;
        size_t head = 0;
        while (at < n) {
            size_t k = fuzz_next_chunk(&ch, n - at);
            size_t used = (size_t)-1;
            res = pnb_httpreq_feed(r, s + at, k, &used);
            FUZZ_CHECK(used <= k);
            if (res == PNB_HTTP_NEED_MORE) FUZZ_CHECK(used == k);
            at += used;
            head += used;
            if (res != PNB_HTTP_NEED_MORE) break;
        }
        if (res == PNB_HTTP_COMPLETE) {
            FUZZ_CHECK(head == r->head_len);
            http_check_complete(r, cap);
            size_t again = 1;
            FUZZ_CHECK(pnb_httpreq_feed(r, "x", 1, &again) == PNB_HTTP_COMPLETE && again == 0);
        } else if (res != PNB_HTTP_NEED_MORE) {
            FUZZ_CHECK(r->error != NULL);
            FUZZ_CHECK(r->error_status == 400 || r->error_status == 414 ||
                       r->error_status == 431 || r->error_status == 505);
            FUZZ_CHECK(pnb_http_reason(r->error_status)[0] != 0);
            size_t again = 1;
            FUZZ_CHECK(pnb_httpreq_feed(r, "x", 1, &again) == res);
        }
        free(r);
        if (res != PNB_HTTP_COMPLETE || at >= n) break;
    }
    return 0;
}

/* ---- model file ----------------------------------------------------------- */

static char model_dir[PATH_MAX];
static char model_pnm[PATH_MAX + 16];
static char model_json[PATH_MAX + 16];

static void model_cleanup(void)
{
    if (!model_dir[0]) return;
    unlink(model_pnm);
    unlink(model_json);
    rmdir(model_dir);
}

/* A new private folder pnb-fuzz-TAG-XXXXXX under $PNB_TEST_TMP, $TMPDIR or
 * /tmp, into out (PATH_MAX bytes). */
static void fuzz_tmpdir(const char *tag, char *out)
{
    const char *base = getenv("PNB_TEST_TMP");
    if (!base || !base[0]) base = getenv("TMPDIR");
    if (!base || !base[0]) base = "/tmp";
    mkdir(base, 0777); /* may exist already */
    int w = snprintf(out, PATH_MAX, "%s/pnb-fuzz-%s-XXXXXX", base, tag);
    FUZZ_CHECK(w > 0 && w < PATH_MAX);
    FUZZ_CHECK(mkdtemp(out) != NULL);
}

static void model_paths(void)
{
    if (model_dir[0]) return;
    fuzz_tmpdir("model", model_dir);
    snprintf(model_pnm, sizeof model_pnm, "%s/m.pnm", model_dir);
    snprintf(model_json, sizeof model_json, "%s/m.json", model_dir);
    atexit(model_cleanup);
}

static void write_file(const char *path, const uint8_t *p, size_t n)
{
    FILE *f = fopen(path, "wb");
    FUZZ_CHECK(f != NULL);
    FUZZ_CHECK(n == 0 || fwrite(p, 1, n, f) == n);
    FUZZ_CHECK(fclose(f) == 0);
}

static uint32_t get32(const uint8_t *p)
{
    uint32_t v;
    memcpy(&v, p, 4);
    return v;
}

/* Recomputes the block and header CRCs of a .pnm in place where the sizes
 * in it allow (the writer's byte order is this machine's). */
static void fix_crcs(uint8_t *p, size_t n)
{
    if (n < NN_MODEL_FIXED_BYTES) return;
    uint32_t hbytes = get32(p + 16), count = get32(p + 140);
    uint64_t bbytes;
    memcpy(&bbytes, p + 144, 8);
    if (hbytes <= n && bbytes <= n - hbytes) {
        uint32_t c = nn_crc32(0, p + hbytes, (size_t)bbytes);
        memcpy(p + 152, &c, 4);
    }
    size_t table = (size_t)NN_MODEL_TENSOR_BYTES * count;
    if (count <= n / NN_MODEL_TENSOR_BYTES && table <= n - NN_MODEL_FIXED_BYTES) {
        uint32_t c = nn_crc32(0, p, 252);
        c = nn_crc32(c, p + NN_MODEL_FIXED_BYTES, table);
        memcpy(p + 252, &c, 4);
    }
}

int fuzz_model(const uint8_t *data, size_t size)
{
    if (size < 3) return 0;
    size_t jlen = (size_t)data[0] | (size_t)data[1] << 8;
    uint8_t o = data[2];
    const uint8_t *rest = data + 3;
    size_t rn = size - 3;
    if (jlen > rn) jlen = rn;
    model_paths();
    write_file(model_json, rest, jlen);
    size_t pn = rn - jlen;
    uint8_t *pnm = malloc(pn ? pn : 1);
    FUZZ_CHECK(pnm != NULL);
    if (pn) memcpy(pnm, rest + jlen, pn);
    if (o & 1u) fix_crcs(pnm, pn);
    write_file(model_pnm, pnm, pn);
    free(pnm);

    nn_model_header h;
    pnb_err err = {0};
    int hrc = nn_model_read_header(model_pnm, &h, &err);
    FUZZ_CHECK(hrc == 0 || (hrc < 0 && err.msg[0]));

    nn_connector c;
    memset(&c, 0, sizeof c);
    nn_sidecar sc;
    memset(&sc, 0, sizeof sc);
    pnb_err err2 = {0};
    int rc = nn_model_load(model_pnm, 1, &c, (o & 2u) ? NULL : &sc, &err2);
    if (rc == 0) {
        FUZZ_CHECK(hrc == 0);
        FUZZ_CHECK(c.p.params != NULL && c.p.total > 0);
        FUZZ_CHECK(c.cfg.m == h.cfg.m && c.cfg.n_hidden == h.cfg.n_hidden);
        if (!(o & 2u)) {
            for (int i = 0; i < NN_FEAT; i++) FUZZ_CHECK(sc.std[i] > 0.0f);
            nn_sidecar_free(&sc);
        }
        nn_connector_free(&c);
    } else {
        FUZZ_CHECK(err2.msg[0] != 0);
        FUZZ_CHECK(c.p.params == NULL && c.mem == NULL);
    }
    return 0;
}

/* The WebSocket target lives in its own file to keep this one short; it
 * uses FUZZ_CHECK, fuzz_fail, mix and the chunker from above. */
#include "tests/fuzz/targets_ws.c"
#include "tests/fuzz/targets_udp.c"
#include "tests/fuzz/targets_lib.c"
#include "tests/fuzz/targets_api.c"

const fuzz_target fuzz_targets[] = {
    {"bvh", fuzz_bvh}, {"axis", fuzz_axis}, {"ctl", fuzz_ctl},
    {"http", fuzz_http}, {"model", fuzz_model}, {"ws", fuzz_ws},
    {"udp", fuzz_udp},
    {"natsurl", fuzz_natsurl}, {"library", fuzz_library}, {"api", fuzz_api},
};
const size_t fuzz_target_count = PNB_ARRAY_LEN(fuzz_targets);
