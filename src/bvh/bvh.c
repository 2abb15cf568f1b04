/* BVH reading and writing.
 *
 * The reader is a hand-written tokenizer over a buffer that is not
 * NUL-terminated: tokens are runs of bytes other than space, tab, CR, LF,
 * VT and FF, and only LF ends a line (so CRLF files count lines right).  The
 * hierarchy goes token by token; the motion section has its own tight loop,
 * because it is nearly all of the file and all of the time.  Each frame is
 * one line of exactly nchannels values; blank lines are skipped anywhere.
 *
 * Choices where BVH files vary: CHANNELS 0 is allowed on a joint (a fixed
 * joint), but a hierarchy without any channel is refused; names are one
 * token; a file without a MOTION section is refused as truncated.
 */
#include "src/bvh/bvh.h"

#include <assert.h>
#include <errno.h>
#include <math.h>
#include <stdarg.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>

#include "src/base/numparse.h"

typedef struct lexer {
    const char *p, *end;
    const char *line_start; /* first byte of the current line */
    long line;              /* 1-based */
    const char *name;       /* for messages */
    pnb_err *err;
} lexer;

typedef struct token {
    const char *s;
    size_t n; /* 0 at end of file */
    long line, col;
} token;

static int is_space(char c)
{
    return c == ' ' || c == '\t' || c == '\n' || c == '\r' || c == '\v' || c == '\f';
}

/* Whitespace that does not end a line. */
static int is_blank(char c)
{
    return c == ' ' || c == '\t' || c == '\r' || c == '\v' || c == '\f';
}

static void lex_next(lexer *L, token *t)
{
    const char *p = L->p, *end = L->end;
    while (p < end && is_space(*p)) {
        if (*p == '\n') {
            L->line++;
            L->line_start = p + 1;
        }
        p++;
    }
    t->s = p;
    t->line = L->line;
    t->col = (long)(p - L->line_start) + 1;
    while (p < end && !is_space(*p)) p++;
    t->n = (size_t)(p - t->s);
    L->p = p;
}

static int tok_is(const token *t, const char *kw)
{
    size_t n = strlen(kw);
    return t->n == n && memcmp(t->s, kw, n) == 0;
}

/* "'TOKEN'" for messages, cut at 40 bytes, control and non-ASCII bytes as
 * '?', or "end of file". */
static const char *tok_desc(const token *t, char *buf, size_t cap)
{
    if (t->n == 0) return "end of file";
    size_t n = t->n < 40 ? t->n : 40, o = 0;
    buf[o++] = '\'';
    for (size_t i = 0; i < n && o + 6 < cap; i++) {
        unsigned char c = (unsigned char)t->s[i];
        buf[o++] = c >= 0x20 && c < 0x7f ? (char)c : '?';
    }
    if (n < t->n) {
        memcpy(buf + o, "...", 3);
        o += 3;
    }
    buf[o++] = '\'';
    buf[o] = '\0';
    return buf;
}

static int fail_at(const lexer *L, long line, long col, const char *fmt, ...) PNB_PRINTF(4, 5);
static int fail_at(const lexer *L, long line, long col, const char *fmt, ...)
{
    if (L->err) {
        char what[PNB_ERR_MAX];
        va_list ap;
        va_start(ap, fmt);
        vsnprintf(what, sizeof what, fmt, ap);
        va_end(ap);
        pnb_err_set(L->err, "%s:%ld:%ld: %s", L->name, line, col, what);
    }
    return -1;
}

/* Reads the next token and fails unless it is kw; ctx names the place. */
static int expect(lexer *L, const char *kw, const char *ctx)
{
    token t;
    char d[64];
    lex_next(L, &t);
    if (tok_is(&t, kw)) return 0;
    return fail_at(L, t.line, t.col, "expected '%s'%s, found %s", kw, ctx,
                   tok_desc(&t, d, sizeof d));
}

static int expect_f64(lexer *L, double *out, const char *what, token *tp)
{
    token t;
    char d[64];
    lex_next(L, &t);
    if (tp) *tp = t;
    if (t.n == 0 || pnb_scan_f64(t.s, t.s + t.n, out) != t.n)
        return fail_at(L, t.line, t.col, "expected a number (%s), found %s", what,
                       tok_desc(&t, d, sizeof d));
    if (!isfinite(*out))
        return fail_at(L, t.line, t.col, "number %s (%s) is out of range",
                       tok_desc(&t, d, sizeof d), what);
    return 0;
}

static int read_offset(lexer *L, double off[3], const char *where)
{
    static const char *const what[3] = {"OFFSET x", "OFFSET y", "OFFSET z"};
    char ctx[PNB_NAME_MAX + 32];
    snprintf(ctx, sizeof ctx, " in %s", where);
    if (expect(L, "OFFSET", ctx) != 0) return -1;
    for (int i = 0; i < 3; i++)
        if (expect_f64(L, &off[i], what[i], NULL) != 0) return -1;
    return 0;
}

static const char *const channel_names[6] = {
    "Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation"};

static int read_channels(lexer *L, pnb_joint *j)
{
    token t;
    char d[64], ctx[PNB_NAME_MAX + 32];
    snprintf(ctx, sizeof ctx, " in joint '%s'", j->name);
    if (expect(L, "CHANNELS", ctx) != 0) return -1;
    lex_next(L, &t);
    if (t.n != 1 || t.s[0] < '0' || t.s[0] > '6')
        return fail_at(L, t.line, t.col, "expected a channel count from 0 to 6, found %s",
                       tok_desc(&t, d, sizeof d));
    j->nch = t.s[0] - '0';
    unsigned seen = 0;
    for (int c = 0; c < j->nch; c++) {
        lex_next(L, &t);
        int k = 0;
        while (k < 6 && !tok_is(&t, channel_names[k])) k++;
        if (k == 6)
            return fail_at(L, t.line, t.col,
                           "expected a channel name (Xposition, Yposition, Zposition, "
                           "Xrotation, Yrotation or Zrotation), found %s",
                           tok_desc(&t, d, sizeof d));
        if (seen & (1u << k))
            return fail_at(L, t.line, t.col, "channel %s appears twice in joint '%s'",
                           channel_names[k], j->name);
        seen |= 1u << k;
        j->ch[c] = (uint8_t)k;
    }
    return 0;
}

/* Reads "NAME { OFFSET x y z CHANNELS n ..." after ROOT or JOINT (kw) and
 * appends the joint; returns its index or -1. */
static int open_joint(lexer *L, pnb_skeleton *s, int *cap, int parent, const token *kw)
{
    token t;
    char d[64];
    if (s->njoints >= PNB_MAX_JOINTS)
        return fail_at(L, kw->line, kw->col, "more than %d joints", PNB_MAX_JOINTS);
    lex_next(L, &t);
    if (t.n == 0 || tok_is(&t, "{") || tok_is(&t, "}"))
        return fail_at(L, t.line, t.col, "expected a joint name, found %s",
                       tok_desc(&t, d, sizeof d));
    if (t.n >= PNB_NAME_MAX)
        return fail_at(L, t.line, t.col, "joint name %s is longer than %d bytes",
                       tok_desc(&t, d, sizeof d), PNB_NAME_MAX - 1);
    if (memchr(t.s, '\0', t.n))
        return fail_at(L, t.line, t.col, "joint name %s holds a NUL byte",
                       tok_desc(&t, d, sizeof d));
    for (int i = 0; i < s->njoints; i++)
        if (tok_is(&t, s->joints[i].name))
            return fail_at(L, t.line, t.col, "duplicate joint name %s",
                           tok_desc(&t, d, sizeof d));
    if (s->njoints == *cap) {
        int ncap = *cap ? *cap * 2 : 64;
        pnb_joint *nj = realloc(s->joints, (size_t)ncap * sizeof *nj);
        if (!nj) return fail_at(L, t.line, t.col, "out of memory");
        s->joints = nj;
        *cap = ncap;
    }
    int idx = s->njoints++;
    pnb_joint *j = &s->joints[idx];
    memset(j, 0, sizeof *j);
    memcpy(j->name, t.s, t.n);
    j->parent = parent;
    char ctx[PNB_NAME_MAX + 32];
    snprintf(ctx, sizeof ctx, " after joint name '%s'", j->name);
    if (expect(L, "{", ctx) != 0) return -1;
    snprintf(ctx, sizeof ctx, "joint '%s'", j->name);
    if (read_offset(L, j->offset, ctx) != 0) return -1;
    if (read_channels(L, &s->joints[idx]) != 0) return -1;
    return idx;
}

static int read_end_site(lexer *L, pnb_joint *j, const token *end_tok)
{
    token t;
    char d[64], ctx[PNB_NAME_MAX + 32];
    lex_next(L, &t);
    if (!tok_is(&t, "Site") && !tok_is(&t, "site"))
        return fail_at(L, t.line, t.col, "expected Site after End, found %s",
                       tok_desc(&t, d, sizeof d));
    if (j->has_end)
        return fail_at(L, end_tok->line, end_tok->col, "a second End Site in joint '%s'",
                       j->name);
    if (expect(L, "{", " after End Site") != 0) return -1;
    snprintf(ctx, sizeof ctx, "the End Site of '%s'", j->name);
    if (read_offset(L, j->end_offset, ctx) != 0) return -1;
    if (expect(L, "}", " closing the End Site") != 0) return -1;
    j->has_end = 1;
    return 0;
}

static int parse_hierarchy(lexer *L, pnb_skeleton *s)
{
    token t;
    char d[64];
    int cap = 0;
    if (expect(L, "HIERARCHY", " at the start of the file") != 0) return -1;
    lex_next(L, &t);
    if (!tok_is(&t, "ROOT"))
        return fail_at(L, t.line, t.col, "expected ROOT, found %s", tok_desc(&t, d, sizeof d));
    int cur = open_joint(L, s, &cap, -1, &t);
    while (cur >= 0) {
        lex_next(L, &t);
        if (tok_is(&t, "JOINT")) {
            cur = open_joint(L, s, &cap, cur, &t);
        } else if (tok_is(&t, "End")) {
            if (read_end_site(L, &s->joints[cur], &t) != 0) return -1;
        } else if (tok_is(&t, "}")) {
            cur = s->joints[cur].parent;
            if (cur < 0) return 0;
        } else {
            return fail_at(L, t.line, t.col, "expected JOINT, End Site or '}' in joint '%s', found %s",
                           s->joints[cur].name, tok_desc(&t, d, sizeof d));
        }
    }
    return -1;
}

/* Reads "Frames: N"; N may be zero-padded (recorders reserve a fixed-width
 * field and rewrite it at the end). */
static int read_frame_count(lexer *L, long long *n, token *t)
{
    char d[64];
    if (expect(L, "Frames:", " after MOTION") != 0) return -1;
    lex_next(L, t);
    long long v = 0;
    for (size_t i = 0; i < t->n; i++) {
        if (t->s[i] < '0' || t->s[i] > '9') {
            v = -1;
            break;
        }
        if (v <= PNB_MAX_VALUES) v = v * 10 + (t->s[i] - '0');
    }
    if (t->n == 0 || v < 0)
        return fail_at(L, t->line, t->col, "expected a frame count, found %s",
                       tok_desc(t, d, sizeof d));
    *n = v;
    return 0;
}

/* Position and text of the token starting at p (for motion errors). */
static token tok_at(const char *p, const char *end, const char *line_start, long line)
{
    token t = {p, 0, line, (long)(p - line_start) + 1};
    while (p + t.n < end && !is_space(p[t.n])) t.n++;
    return t;
}

typedef struct frames_ctx {
    long long declared;  /* Frames: */
    long frames_line;    /* where Frames: was, for messages */
    int lenient;
    char *warning;       /* PNB_ERR_MAX bytes, or NULL */
} frames_ctx;

/* The motion values.  A partial frame on the last line (no LF after it) is
 * dropped in lenient mode: a killed recorder leaves exactly that. */
static int parse_frames(lexer *L, pnb_motion *m, const frames_ctx *fc)
{
    const char *p = L->p, *end = L->end, *ls = L->line_start;
    long line = L->line;
    const size_t C = (size_t)m->skel.nchannels;
    long long frames = 0;
    int dropped = 0;
    char d[64];
    token t;

    /* Allocate what Frames: says, but never more than the bytes left could
     * hold (each value takes at least two bytes), so a lying count costs
     * nothing; lenient reading grows the block if more frames appear. */
    size_t bound = (size_t)(end - p) / 2 + 1;
    size_t want = (size_t)fc->declared * C;
    size_t cap = want < bound ? want : bound, nv = 0;
    float *vals = cap ? malloc(cap * sizeof *vals) : NULL;
    if (cap && !vals) return fail_at(L, line, (long)(p - ls) + 1, "out of memory");

    for (;;) {
        while (p < end && is_blank(*p)) p++;
        if (p == end) break;
        if (*p == '\n') {
            line++;
            ls = ++p;
            continue;
        }
        if (!fc->lenient && frames == fc->declared) {
            t = tok_at(p, end, ls, line);
            fail_at(L, t.line, t.col, "expected end of file after %lld frames (Frames: on line %ld), found %s",
                    frames, fc->frames_line, tok_desc(&t, d, sizeof d));
            goto fail;
        }
        if (nv + C > cap) {
            if ((long long)(nv + C) > PNB_MAX_VALUES) {
                fail_at(L, line, (long)(p - ls) + 1, "more than %lld values in the motion",
                        (long long)PNB_MAX_VALUES);
                goto fail;
            }
            size_t ncap = cap * 2 > nv + C * 256 ? cap * 2 : nv + C * 256;
            if ((long long)ncap > PNB_MAX_VALUES) ncap = (size_t)PNB_MAX_VALUES;
            float *nvals = realloc(vals, ncap * sizeof *nvals);
            if (!nvals) {
                fail_at(L, line, (long)(p - ls) + 1, "out of memory");
                goto fail;
            }
            vals = nvals;
            cap = ncap;
        }
        float *dst = vals + nv;
        size_t k = 0;
        for (;;) {
            size_t n = pnb_scan_f32(p, end, &dst[k]);
            if (n == 0 || (p + n < end && !is_space(p[n])) || !isfinite(dst[k])) {
                if (fc->lenient && !memchr(p, '\n', (size_t)(end - p))) {
                    dropped = 1;
                    goto done;
                }
                t = tok_at(p, end, ls, line);
                if (n == 0 || t.n != n)
                    fail_at(L, t.line, t.col, "expected a number (value %zu of frame %lld), found %s",
                            k + 1, frames + 1, tok_desc(&t, d, sizeof d));
                else
                    fail_at(L, t.line, t.col, "number %s overflows float (value %zu of frame %lld)",
                            tok_desc(&t, d, sizeof d), k + 1, frames + 1);
                goto fail;
            }
            p += n;
            k++;
            while (p < end && is_blank(*p)) p++;
            if (p == end || *p == '\n') break;
            if (k == C) {
                t = tok_at(p, end, ls, line);
                fail_at(L, t.line, t.col, "expected end of line after %zu values in frame %lld, found %s",
                        C, frames + 1, tok_desc(&t, d, sizeof d));
                goto fail;
            }
        }
        if (k < C) {
            if (fc->lenient && p == end) {
                dropped = 1;
                break;
            }
            fail_at(L, line, (long)(p - ls) + 1, "expected %zu values in frame %lld, found %zu",
                    C, frames + 1, k);
            goto fail;
        }
        nv += C;
        frames++;
    }
done:
    if (frames != fc->declared && !fc->lenient) {
        fail_at(L, line, (long)(p - ls) + 1, "expected %lld frames (Frames: on line %ld), found %lld",
                fc->declared, fc->frames_line, frames);
        goto fail;
    }
    if ((frames != fc->declared || dropped) && fc->warning)
        snprintf(fc->warning, PNB_ERR_MAX, "%s: Frames: says %lld, kept the %lld complete frames present%s",
                 L->name, fc->declared, frames, dropped ? " (dropped a partial last frame)" : "");
    if (nv == 0) {
        free(vals);
        vals = NULL;
    } else if (nv < cap) {
        float *shrunk = realloc(vals, nv * sizeof *vals);
        if (shrunk) vals = shrunk;
    }
    m->values = vals;
    m->nframes = (int)frames;
    L->p = p;
    L->line = line;
    L->line_start = ls;
    return 0;
fail:
    free(vals);
    return -1;
}

int pnb_bvh_parse(const char *data, size_t len, const char *name, pnb_motion *out,
                  pnb_bvh_opts *opts, pnb_err *err)
{
    lexer L = {data, data + len, data, 1, name ? name : "<input>", err};
    token t, count_tok, time_tok;
    char d[64];
    memset(out, 0, sizeof *out);
    if (opts) opts->warning[0] = '\0';
    if (!data) L.p = L.end = L.line_start = "";
    if (L.end - L.p >= 3 && memcmp(L.p, "\xEF\xBB\xBF", 3) == 0) /* UTF-8 BOM */
        L.p = L.line_start = L.p + 3;

    pnb_motion m;
    memset(&m, 0, sizeof m);
    if (parse_hierarchy(&L, &m.skel) != 0) goto fail;
    pnb_skeleton_layout(&m.skel);

    lex_next(&L, &t);
    if (tok_is(&t, "ROOT")) {
        fail_at(&L, t.line, t.col, "a second ROOT: files with several skeletons are not supported");
        goto fail;
    }
    if (!tok_is(&t, "MOTION")) {
        fail_at(&L, t.line, t.col, "expected MOTION after the hierarchy, found %s",
                tok_desc(&t, d, sizeof d));
        goto fail;
    }
    if (m.skel.nchannels == 0) {
        fail_at(&L, t.line, t.col, "the hierarchy has no channels, so frames can not hold values");
        goto fail;
    }
    long long declared = 0;
    if (read_frame_count(&L, &declared, &count_tok) != 0) goto fail;
    if (declared > PNB_MAX_VALUES / m.skel.nchannels) {
        fail_at(&L, count_tok.line, count_tok.col,
                "Frames: %s times %d channels is more than %lld values",
                tok_desc(&count_tok, d, sizeof d), m.skel.nchannels, (long long)PNB_MAX_VALUES);
        goto fail;
    }
    if (expect(&L, "Frame", " (of Frame Time:) after the frame count") != 0) goto fail;
    if (expect(&L, "Time:", " after Frame") != 0) goto fail;
    if (expect_f64(&L, &m.frame_time, "Frame Time", &time_tok) != 0) goto fail;
    if (m.frame_time < 0) {
        fail_at(&L, time_tok.line, time_tok.col, "expected a Frame Time of 0 or more, found %s",
                tok_desc(&time_tok, d, sizeof d));
        goto fail;
    }
    frames_ctx fc = {declared, count_tok.line, opts ? opts->lenient : 0,
                     opts ? opts->warning : NULL};
    if (parse_frames(&L, &m, &fc) != 0) goto fail;
    if (m.frame_time == 0 && m.nframes > 1) {
        fail_at(&L, time_tok.line, time_tok.col, "Frame Time 0 is only allowed for a single frame (%d frames)",
                m.nframes);
        goto fail;
    }
    m.rate = pnb_true_rate(m.frame_time);
    if (pnb_skeleton_validate(&m.skel, err) != 0) {
        pnb_err_prefix(err, "%s", L.name);
        goto fail;
    }
    *out = m;
    return 0;
fail:
    pnb_motion_free(&m);
    if (opts) opts->warning[0] = '\0';
    return -1;
}

/* ---- Frame rates ---------------------------------------------------------- */

static const int standard_rates[] = {24, 25, 30, 50, 60, 90, 100, 120};

/* 1/rate rounded (or, when truncate, cut) to digits significant digits. */
static double rounded_period(int rate, int digits, int truncate)
{
    char buf[64];
    double v;
    if (!truncate) {
        snprintf(buf, sizeof buf, "%.*e", digits - 1, 1.0 / rate);
    } else {
        /* "d.ddddd...e-XX": keep digits mantissa digits, then the exponent. */
        snprintf(buf, sizeof buf, "%.20e", 1.0 / rate);
        char *e = strchr(buf, 'e');
        size_t keep = digits == 1 ? 1 : (size_t)digits + 1;
        memmove(buf + keep, e, strlen(e) + 1);
    }
    if (pnb_scan_f64(buf, buf + strlen(buf), &v) == 0) return -1;
    return v;
}

double pnb_true_rate(double frame_time)
{
    if (!(frame_time > 0) || !isfinite(frame_time)) return 0;
    for (size_t i = 0; i < PNB_ARRAY_LEN(standard_rates); i++)
        if (fabs(frame_time * standard_rates[i] - 1.0) < 1e-9) return standard_rates[i];
    /* Fewest digits first, so that no longer rounding can claim a value a
     * shorter one explains; truncation from 2 digits on (0.0166 for 60 fps),
     * since truncating to 1 digit would make 0.01 mean 60 fps. */
    for (int digits = 1; digits <= 9; digits++)
        for (size_t i = 0; i < PNB_ARRAY_LEN(standard_rates); i++) {
            int r = standard_rates[i];
            if (frame_time == rounded_period(r, digits, 0)) return r;
            if (digits >= 2 && frame_time == rounded_period(r, digits, 1)) return r;
        }
    return 1.0 / frame_time;
}

/* ---- Reading files -------------------------------------------------------- */

static int read_all(FILE *f, char **data, size_t *len)
{
    struct stat st;
    size_t cap = 1 << 16, n = 0;
    if (fstat(fileno(f), &st) == 0 && S_ISREG(st.st_mode) && st.st_size > 0)
        cap = (size_t)st.st_size + 1;
    char *buf = malloc(cap);
    if (!buf) return -1;
    for (;;) {
        if (n == cap) {
            char *nb = realloc(buf, cap * 2);
            if (!nb) {
                free(buf);
                errno = ENOMEM;
                return -1;
            }
            buf = nb;
            cap *= 2;
        }
        size_t got = fread(buf + n, 1, cap - n, f);
        n += got;
        if (got == 0) break;
    }
    if (ferror(f)) {
        free(buf);
        return -1;
    }
    *data = buf;
    *len = n;
    return 0;
}

int pnb_bvh_read(const char *path, pnb_motion *out, pnb_bvh_opts *opts, pnb_err *err)
{
    int is_stdin = strcmp(path, "-") == 0;
    memset(out, 0, sizeof *out);
    FILE *f = is_stdin ? stdin : fopen(path, "rb");
    if (!f) return pnb_err_set(err, "%s: %s", path, strerror(errno));
    char *data = NULL;
    size_t len = 0;
    int rc = read_all(f, &data, &len);
    int saved = errno;
    if (!is_stdin) fclose(f);
    if (rc != 0) return pnb_err_set(err, "%s: %s", path, strerror(saved ? saved : EIO));
    rc = pnb_bvh_parse(data, len, is_stdin ? "<stdin>" : path, out, opts, err);
    free(data);
    return rc;
}

/* ---- Writing -------------------------------------------------------------- */

static void indent(FILE *f, int depth)
{
    for (int i = 0; i < depth; i++) fputc('\t', f);
}

static void write_offset(FILE *f, int depth, const double off[3])
{
    char a[PNB_FMT_MAX], b[PNB_FMT_MAX], c[PNB_FMT_MAX];
    pnb_fmt_f64(a, sizeof a, off[0]);
    pnb_fmt_f64(b, sizeof b, off[1]);
    pnb_fmt_f64(c, sizeof c, off[2]);
    indent(f, depth);
    fprintf(f, "OFFSET %s %s %s\n", a, b, c);
}

static void close_joint(FILE *f, const pnb_joint *j, int depth)
{
    if (j->has_end) {
        indent(f, depth + 1);
        fputs("End Site\n", f);
        indent(f, depth + 1);
        fputs("{\n", f);
        write_offset(f, depth + 2, j->end_offset);
        indent(f, depth + 1);
        fputs("}\n", f);
    }
    indent(f, depth);
    fputs("}\n", f);
}

/* What the reader would refuse, checked before anything is written. */
static int check_writable(const pnb_skeleton *s, pnb_err *err)
{
    if (pnb_skeleton_validate(s, err) != 0) return pnb_err_prefix(err, "cannot write BVH");
    for (int i = 0; i < s->njoints; i++) {
        const pnb_joint *j = &s->joints[i];
        for (const char *c = j->name; *c; c++)
            if (is_space(*c))
                return pnb_err_set(err, "cannot write BVH: joint name '%s' has a space", j->name);
        if (!strcmp(j->name, "{") || !strcmp(j->name, "}"))
            return pnb_err_set(err, "cannot write BVH: joint name '%s'", j->name);
        for (int k = 0; k < 3; k++)
            if (!isfinite(j->offset[k]) || (j->has_end && !isfinite(j->end_offset[k])))
                return pnb_err_set(err, "cannot write BVH: joint '%s' has a non-finite offset",
                                   j->name);
    }
    if (s->nchannels <= 0) return pnb_err_set(err, "cannot write BVH: no channels");
    return 0;
}

int pnb_bvh_write_hierarchy(FILE *f, const pnb_skeleton *s, pnb_err *err)
{
    /* The joints on the path from the root to the joint being written. */
    static_assert(PNB_MAX_JOINTS <= 1024, "the open-joint stack lives on the stack");
    int open[PNB_MAX_JOINTS], depth = 0;
    if (check_writable(s, err) != 0) return -1;
    fputs("HIERARCHY\n", f);
    for (int i = 0; i < s->njoints; i++) {
        const pnb_joint *j = &s->joints[i];
        while (depth > 0 && open[depth - 1] != j->parent) {
            depth--;
            close_joint(f, &s->joints[open[depth]], depth);
        }
        if (i > 0 && depth == 0)
            return pnb_err_set(err, "cannot write BVH: joint '%s' is not in depth-first order",
                               j->name);
        indent(f, depth);
        fprintf(f, "%s %s\n", i == 0 ? "ROOT" : "JOINT", j->name);
        indent(f, depth);
        fputs("{\n", f);
        write_offset(f, depth + 1, j->offset);
        indent(f, depth + 1);
        fprintf(f, "CHANNELS %d", j->nch);
        for (int c = 0; c < j->nch; c++) fprintf(f, " %s", channel_names[j->ch[c]]);
        fputc('\n', f);
        open[depth++] = i;
    }
    while (depth > 0) {
        depth--;
        close_joint(f, &s->joints[open[depth]], depth);
    }
    if (ferror(f)) return pnb_err_set(err, "writing BVH: %s", strerror(errno));
    return 0;
}

int pnb_bvh_format_frame(char *buf, size_t cap, const float *values, int n)
{
    size_t o = 0;
    for (int i = 0; i < n; i++) {
        char tmp[PNB_FMT_MAX];
        int k = pnb_fmt_f32(tmp, sizeof tmp, values[i]);
        if (k < 0 || o + (size_t)k + 2 > cap) return -1;
        if (i) buf[o++] = ' ';
        memcpy(buf + o, tmp, (size_t)k);
        o += (size_t)k;
    }
    if (o + 2 > cap) return -1;
    buf[o++] = '\n';
    buf[o] = '\0';
    return (int)o;
}

/* Frame Time text: 1/rate with 8 decimals when that reads back as the same
 * rate (always, for the standard rates); otherwise the shortest exact
 * 1/rate; rate 0 writes frame_time itself. */
static int format_frame_time(char *buf, size_t cap, const pnb_motion *m)
{
    if (m->rate > 0 && isfinite(m->rate)) {
        double t;
        int n = snprintf(buf, cap, "%.8f", 1.0 / m->rate);
        if (pnb_scan_f64(buf, buf + n, &t) == (size_t)n && pnb_true_rate(t) == m->rate) return 0;
        return pnb_fmt_f64(buf, cap, 1.0 / m->rate) < 0 ? -1 : 0;
    }
    if (!(m->frame_time >= 0) || (m->frame_time == 0 && m->nframes > 1)) return -1;
    return pnb_fmt_f64(buf, cap, m->frame_time) < 0 ? -1 : 0;
}

int pnb_bvh_write(FILE *f, const pnb_motion *m, pnb_err *err)
{
    char ft[PNB_FMT_MAX];
    const int C = m->skel.nchannels;
    if (m->nframes < 0 || (m->nframes > 0 && !m->values))
        return pnb_err_set(err, "cannot write BVH: %d frames without values", m->nframes);
    if (format_frame_time(ft, sizeof ft, m) != 0)
        return pnb_err_set(err, "cannot write BVH: bad rate %g / Frame Time %g", m->rate,
                           m->frame_time);
    if (pnb_bvh_write_hierarchy(f, &m->skel, err) != 0) return -1;
    fprintf(f, "MOTION\nFrames: %d\nFrame Time: %s\n", m->nframes, ft);
    size_t cap = (size_t)C * (PNB_FMT_MAX + 1) + 2;
    char *line = malloc(cap);
    if (!line) return pnb_err_set(err, "out of memory writing BVH");
    for (int i = 0; i < m->nframes; i++) {
        const float *v = m->values + (size_t)i * (size_t)C;
        int n = pnb_bvh_format_frame(line, cap, v, C);
        if (n < 0) {
            free(line);
            return pnb_err_set(err, "cannot write BVH: frame %d has a NaN or infinite value",
                               i + 1);
        }
        fwrite(line, 1, (size_t)n, f);
    }
    free(line);
    if (ferror(f)) return pnb_err_set(err, "writing BVH: %s", strerror(errno));
    return 0;
}

int pnb_bvh_write_file(const char *path, const pnb_motion *m, pnb_err *err)
{
    int is_stdout = strcmp(path, "-") == 0;
    FILE *f = is_stdout ? stdout : fopen(path, "wb");
    if (!f) return pnb_err_set(err, "%s: %s", path, strerror(errno));
    int rc = pnb_bvh_write(f, m, err);
    if (rc != 0) pnb_err_prefix(err, "%s", path);
    if (is_stdout ? fflush(f) != 0 : fclose(f) != 0) {
        if (rc == 0) rc = pnb_err_set(err, "%s: %s", path, strerror(errno));
    }
    return rc;
}
