/* Two bridges through a real nats-server: A reads `pnbridge play` and
 * publishes (--publish), B takes A's stream from NATS as its upstream and
 * serves a text client.  Checked:
 *   0 what A publishes, read with NATS's own protocol: each frame is the
 *     bytes A's binary client gets, on PREFIX.AVATAR.frames with the
 *     avatar's name made subject-safe, and the status JSON comes each
 *     second on PREFIX.status;
 *   1 B's client gets A's client's frames: the same avatar, the same values
 *     float for float, in the same order, none missing; B's binary client
 *     gets A's binary client's bytes exactly (FrameIndex included), as a
 *     relay of a binary TCP upstream would;
 *   2 nats-server killed for 3 s and started again: both bridges reconnect
 *     by themselves, B's frames match A's again, A counts the frames it
 *     could not publish and both count the reconnect; meanwhile A's client
 *     is not held up (its delay behind a direct client of play, p99, is
 *     measured and bounded);
 *   3 `record --upstream nats://` records A's stream through the outage:
 *     it finishes cleanly and its sidecar lists the gap;
 *   4 a bridge that splices (the shipped model, a scheduled cue) publishes
 *     each transition's event JSON on PREFIX.AVATAR.events;
 *   5 a bad NATS address is refused with one error line, and so is a
 *     server that answers and refuses the password;
 *   6 a bridge started while its server is down: A serves its client and
 *     counts what it cannot publish, B and `record` wait, and once the
 *     server is started all three connect by themselves, B's frames match
 *     A's and A's client is not held up meanwhile.
 * Skips without nats-server or the shared data. */
/* memmem */
#define _GNU_SOURCE
#include <cjson/cJSON.h>

#include "tests/support/check.h"
#include "tests/support/play_client.h"
#include "tests/support/util.h"

#define OUTAGE_MS 3000
#define DELAY_P99_MAX_MS 25.0  /* A's client behind play's, while NATS is away */

static const char *take_path(char *buf, size_t cap)
{
    const char *d = getenv("PNB_SHARED_DATA");
    snprintf(buf, cap, "%s/axis-neuron/goldnotch-take-120fps-nodisp.bvh", d ? d : "../shared/data");
    return access(buf, R_OK) == 0 ? buf : NULL;
}

static int have_nats_server(void)
{
    return system("command -v nats-server >/dev/null 2>&1") == 0;
}

/* GET path from 127.0.0.1:port (HTTP/1.0: the server closes), parsed as
 * JSON; NULL on any failure. */
static cJSON *get_json(int port, const char *path)
{
    int fd = pc_connect(port, 0);
    if (fd < 0) return NULL;
    char req[256], buf[262144];
    int n = snprintf(req, sizeof req, "GET %s HTTP/1.0\r\nHost: 127.0.0.1\r\n\r\n", path);
    size_t len = 0;
    if (write(fd, req, (size_t)n) == n) {
        struct pollfd p = {fd, POLLIN, 0};
        ssize_t r;
        while (len + 1 < sizeof buf && poll(&p, 1, 3000) > 0 &&
               (r = read(fd, buf + len, sizeof buf - len - 1)) > 0)
            len += (size_t)r;
    }
    close(fd);
    buf[len] = 0;
    const char *body = strstr(buf, "\r\n\r\n");
    return body ? cJSON_Parse(body + 4) : NULL;
}

/* status[obj][key] (status[key] when obj is NULL) as a number, -1 when
 * absent. */
static double status_num(int port, const char *obj, const char *key)
{
    cJSON *s = get_json(port, "/status");
    const cJSON *o = obj ? cJSON_GetObjectItemCaseSensitive(s, obj) : s;
    const cJSON *v = cJSON_GetObjectItemCaseSensitive(o, key);
    double r = cJSON_IsNumber(v) ? v->valuedouble : cJSON_IsBool(v) ? cJSON_IsTrue(v) : -1;
    cJSON_Delete(s);
    return r;
}

/* ---- a NATS subscriber, in the protocol's own text ---------------------- */

typedef struct rawsub {
    int fd;
    char buf[1 << 20];
    size_t len;
    int frames, status, others;
    char *payloads;            /* the frames' bytes, one after the other */
    size_t *lens, plen, nlens, cap;
    char status_json[65536];
} rawsub;

static int rawsub_open(rawsub *r, int port, const char *subject)
{
    r->fd = pc_connect(port, 0);
    if (r->fd < 0) return -1;
    char req[256];
    int n = snprintf(req, sizeof req, "CONNECT {\"verbose\":false}\r\nSUB %s 1\r\n", subject);
    return write(r->fd, req, (size_t)n) == n ? 0 : -1;
}

/* One whole message or line at the start of r->buf: handled and consumed.
 * Returns 1 when one was, 0 when more bytes are needed. */
static int rawsub_one(rawsub *r, const char *frames_subject, const char *status_subject)
{
    char *eol = memmem(r->buf, r->len, "\r\n", 2);
    if (!eol) return 0;
    size_t hl = (size_t)(eol - r->buf) + 2, used = hl;
    if (strncmp(r->buf, "PING", 4) == 0) {
        if (write(r->fd, "PONG\r\n", 6) != 6) return 0;
    } else if (strncmp(r->buf, "MSG ", 4) == 0) {
        char subj[256];
        int sid;
        size_t n;
        *eol = 0;
        if (sscanf(r->buf, "MSG %255s %d %zu", subj, &sid, &n) != 3) return 0;
        *eol = '\r';
        if (r->len < hl + n + 2) return 0;
        const char *data = r->buf + hl;
        used = hl + n + 2;
        if (strcmp(subj, frames_subject) == 0) {
            r->frames++;
            if (r->plen + n > r->cap || r->nlens == r->cap) {
                r->cap = (r->cap + n) * 2;
                r->payloads = realloc(r->payloads, r->cap);
                r->lens = realloc(r->lens, r->cap * sizeof *r->lens);
            }
            memcpy(r->payloads + r->plen, data, n);
            r->plen += n;
            r->lens[r->nlens++] = n;
        } else if (strcmp(subj, status_subject) == 0) {
            r->status++;
            if (n < sizeof r->status_json) {
                memcpy(r->status_json, data, n);
                r->status_json[n] = 0;
            }
        } else {
            r->others++;
            fprintf(stderr, "unexpected subject %s\n", subj);
        }
    }
    memmove(r->buf, r->buf + used, r->len - used);
    r->len -= used;
    return 1;
}

static int same_frame(const pc_frame *a, const pc_frame *b)
{
    return a->nvalues == b->nvalues && strcmp(a->name, b->name) == 0 &&
           memcmp(a->values, b->values, (size_t)a->nvalues * sizeof(float)) == 0;
}

/* B's frames from index from on must be A's, in order; a frame of A that
 * B's client did not get must be one B counted as dropped for a client
 * that lagged (its /status "drops", b_http; a burst of frames from NATS
 * can put a client more than NET_FANOUT_MAX_LAG behind).  Returns how many
 * of B's frames matched (0 when B's first one is not in A). */
static size_t match_run(const pc_stream *a, const pc_stream *b, size_t from, int b_http,
                        const char *what)
{
    if (from >= b->n) {
        CHECK_FAIL_AT("%s: B's client got no frames", what);
        return 0;
    }
    size_t j = 0;
    while (j < a->n && !same_frame(&a->f[j], &b->f[from])) j++;
    if (j == a->n) {
        CHECK_FAIL_AT("%s: B's frame %zu is none of A's %zu frames", what, from, a->n);
        return 0;
    }
    size_t k = from, missing = 0;
    for (; k < b->n && j < a->n; k++, j++) {
        if (same_frame(&a->f[j], &b->f[k])) continue;
        size_t m = j + 1;
        while (m < a->n && !same_frame(&a->f[m], &b->f[k])) m++;
        if (m == a->n) {
            CHECK_FAIL_AT("%s: B's frame %zu is not among A's after A's frame %zu (out of "
                          "order)", what, k, j);
            return k - from;
        }
        missing += m - j;
        j = m;
    }
    if (missing > 0) {
        double drops = status_num(b_http, NULL, "drops");
        printf("%s: %zu of A's frames missing at B's client, B counted %g dropped for lagging "
               "clients (and %g lost from NATS)\n", what, missing, drops,
               status_num(b_http, "nats_upstream", "lost"));
        CHECK_MSG(drops >= (double)missing,
                  "%s: %zu of A's frames missing at B's client, more than B dropped (%g)", what,
                  missing, drops);
    }
    check_pass_count++;
    return k - from;
}

static int cmp_double(const void *x, const void *y)
{
    double a = *(const double *)x, b = *(const double *)y;
    return a < b ? -1 : a > b;
}

/* How late A's client got each frame behind the direct client of play, in
 * ms, for A's frames from index from; the p99 into *p99, the count back. */
static size_t delay_p99(const pc_stream *a, const pc_stream *d, size_t from, double *p99)
{
    double *dl = malloc((a->n + 1) * sizeof *dl);
    size_t n = 0, j = 0;
    for (size_t i = from; i < a->n; i++) {
        /* The direct stream holds every frame of the take in order; the
         * one A forwarded is found searching forward. */
        size_t k = j;
        while (k < d->n && !same_frame(&d->f[k], &a->f[i])) k++;
        if (k >= d->n) continue;
        dl[n++] = ((double)a->f[i].t_ns - (double)d->f[k].t_ns) * 1e-6;
        j = k + 1;
    }
    qsort(dl, n, sizeof *dl, cmp_double);
    *p99 = n ? dl[(size_t)((double)(n - 1) * 0.99)] : -1;
    free(dl);
    return n;
}

/* Reads the NATS subscriber and A's binary client (bytes into *bin) for
 * ms milliseconds. */
static void read_raw(rawsub *r, int bfd, char *bin, size_t bcap, size_t *blen, int ms,
                     const char *frames_subject, const char *status_subject)
{
    uint64_t end = pc_now_ns() + (uint64_t)ms * 1000000ull;
    while (pc_now_ns() < end) {
        struct pollfd p[2] = {{r->fd, POLLIN, 0}, {bfd, POLLIN, 0}};
        if (poll(p, 2, 20) <= 0) continue;
        if (p[0].revents) {
            ssize_t k = read(r->fd, r->buf + r->len, sizeof r->buf - r->len);
            if (k <= 0) break;
            r->len += (size_t)k;
            while (rawsub_one(r, frames_subject, status_subject)) {}
        }
        if (p[1].revents) {
            ssize_t k = read(bfd, bin + *blen, bcap - *blen);
            if (k <= 0) break;
            *blen += (size_t)k;
        }
    }
}

/* 0: what A publishes, frame by frame, against A's binary client. */
static void published_bytes(int np, int abin, const char *prefix, const char *token)
{
    static rawsub r;
    static char bin[8 << 20];
    size_t blen = 0;
    char sub[128], fs[128], ss[128];
    snprintf(sub, sizeof sub, "%s.>", prefix);
    snprintf(fs, sizeof fs, "%s.%s.frames", prefix, token);
    snprintf(ss, sizeof ss, "%s.status", prefix);
    int bfd = pc_connect(abin, 0);
    CHECK(bfd >= 0);
    CHECK_INT(rawsub_open(&r, np, sub), 0);
    read_raw(&r, bfd, bin, sizeof bin, &blen, 2500, fs, ss);
    close(bfd);
    close(r.fd);
    CHECK_MSG(r.frames >= 200, "%d frames published on %s", r.frames, fs);
    CHECK_MSG(r.status >= 1 && r.status <= 4, "%d status messages on %s in 2.5 s", r.status, ss);
    CHECK_INT(r.others, 0);
    cJSON *st = cJSON_Parse(r.status_json);
    CHECK_MSG(cJSON_GetObjectItemCaseSensitive(st, "nats_publish") != NULL,
              "the published status is the bridge's /status: %.200s", r.status_json);
    cJSON_Delete(st);
    /* The published frames are a run of the binary client's bytes: the
     * first found in them (the subscription may start a frame or two
     * before the client is accepted), each next one right after. */
    size_t matched = 0, off = 0, first = 0;
    char *at = NULL;
    for (; first < r.nlens && first < 10 && !at; first++) {
        at = memmem(bin, blen, r.payloads + off, r.lens[first]);
        if (!at) off += r.lens[first];
    }
    if (at) {
        size_t pos = (size_t)(at - bin);
        for (size_t i = first - 1; i < r.nlens && pos + r.lens[i] <= blen; i++) {
            if (memcmp(bin + pos, r.payloads + off, r.lens[i]) != 0) break;
            pos += r.lens[i];
            off += r.lens[i];
            matched++;
        }
    }
    CHECK_MSG(matched >= 150 && matched + 10 >= (size_t)r.frames,
              "%zu of %d published frames are, in order, the binary client's bytes", matched,
              r.frames);
    free(r.payloads);
    free(r.lens);
}

/* 1: B's binary client against A's, read side by side: from B's first
 * frame on, B's bytes are A's, byte for byte. */
static void relayed_bytes(int abin, int bbin)
{
    static char a[8 << 20], b[8 << 20];
    size_t alen = 0, blen = 0;
    int fds[2] = {pc_connect(abin, 0), pc_connect(bbin, 0)};
    CHECK(fds[0] >= 0 && fds[1] >= 0);
    char *bufs[2] = {a, b};
    size_t *lens[2] = {&alen, &blen};
    uint64_t end = pc_now_ns() + 2500000000ull;
    while (fds[0] >= 0 && fds[1] >= 0 && pc_now_ns() < end) {
        struct pollfd p[2] = {{fds[0], POLLIN, 0}, {fds[1], POLLIN, 0}};
        if (poll(p, 2, 20) <= 0) continue;
        for (int i = 0; i < 2; i++) {
            if (!p[i].revents) continue;
            ssize_t k = read(fds[i], bufs[i] + *lens[i], sizeof a - *lens[i]);
            if (k > 0) *lens[i] += (size_t)k;
        }
    }
    for (int i = 0; i < 2; i++)
        if (fds[i] >= 0) close(fds[i]);
    /* Each client joined at a frame's start, B's perhaps on a frame A's
     * had before it joined (one still on its way through NATS): whichever
     * stream starts later has its first 1000 bytes (a header with
     * FrameIndex, and values) once in the other. */
    const char *pa = a, *pb = b;
    char *at = blen >= 1000 ? memmem(a, alen, b, 1000) : NULL;
    if (at) {
        pa = at;
    } else if (alen >= 1000 && (at = memmem(b, blen, a, 1000))) {
        pb = at;
    }
    CHECK_MSG(at != NULL, "the binary clients of A and B share a frame (%zu and %zu bytes read)",
              alen, blen);
    if (!at) return;
    size_t ra = alen - (size_t)(pa - a), rb = blen - (size_t)(pb - b), same = 0;
    size_t overlap = ra < rb ? ra : rb;
    while (same < overlap && pa[same] == pb[same]) same++;
    CHECK_MSG(same == overlap && overlap > 200000,
              "B's binary client's bytes are A's client's: %zu of %zu the same", same, overlap);
}

/* 4: a scheduled cue's transition, published as an event. */
static void published_events(int np, int play_port)
{
    static rawsub r;
    char url[128], up[64];
    snprintf(url, sizeof url, "nats://127.0.0.1:%d/test.ev", np);
    snprintf(up, sizeof up, "127.0.0.1:%d", play_port);
    CHECK_INT(rawsub_open(&r, np, "test.ev.*.events"), 0);
    const char *cargs[] = {"run", "--upstream", up, "--listen", "off", "--http", "off",
                           "--control", "off", "--publish", url, "--schedule", "0.5:men-uchi",
                           NULL};
    pc_proc c;
    int started = pc_spawn(&c, "splicing", cargs, 0) == 0;
    CHECK_MSG(started, "the splicing bridge starts");
    size_t blen = 0;
    char none[1];
    for (int i = 0; started && i < 100 && r.frames == 0; i++)
        read_raw(&r, -1, none, 0, &blen, 100, "test.ev.Kata_1.events", "test.ev.status");
    char ev[4096] = "";
    if (r.nlens) snprintf(ev, sizeof ev, "%.*s", (int)r.lens[0], r.payloads);
    cJSON *j = cJSON_Parse(ev);
    const cJSON *av = cJSON_GetObjectItemCaseSensitive(j, "avatar");
    const cJSON *sg = cJSON_GetObjectItemCaseSensitive(j, "segment");
    CHECK_MSG(r.frames >= 1 && cJSON_IsString(av) && strcmp(av->valuestring, "Kata.1") == 0 &&
                  cJSON_IsString(sg) && strcmp(sg->valuestring, "men-uchi") == 0,
              "an event on test.ev.Kata_1.events names Kata.1 and men-uchi: '%s'", ev);
    cJSON_Delete(j);
    if (started) CHECK_INT(pc_stop(&c, SIGTERM, 10000), 0);
    close(r.fd);
    free(r.payloads);
    free(r.lens);
}

/* Three text clients read side by side: of play (d, every frame of the
 * take), of A (a) and of B (b). */
typedef struct readers {
    int fd[3];
    pnb_axis_decoder *dec[3];
    pc_stream s[3];
    pc_stream *sp[3];
} readers;

static int readers_open(readers *r, int play_port, int a_port, int b_port)
{
    pnb_err err = {0};
    const int ports[3] = {play_port, a_port, b_port};
    memset(r, 0, sizeof *r);
    for (int i = 0; i < 3; i++) {
        r->fd[i] = pc_connect(ports[i], 0);
        r->dec[i] = pnb_axis_decoder_create(NULL, &err);
        r->sp[i] = &r->s[i];
    }
    return r->fd[0] >= 0 && r->fd[1] >= 0 && r->fd[2] >= 0 ? 0 : -1;
}

/* Reads for ms milliseconds, or until b holds b_frames (when > 0). */
static void readers_pump(readers *r, int ms, size_t b_frames)
{
    uint64_t end = pc_now_ns() + (uint64_t)ms * 1000000ull;
    while (pc_now_ns() < end && (b_frames == 0 || r->s[2].n < b_frames))
        pc_pump(3, r->fd, r->dec, r->sp, 20);
}

static void readers_close(readers *r)
{
    for (int i = 0; i < 3; i++) {
        if (r->fd[i] >= 0) close(r->fd[i]);
        pnb_axis_decoder_destroy(r->dec[i]);
        pc_stream_free(&r->s[i]);
    }
}

static int start_nats(pc_proc *p, int port, const char *tag)
{
    char ps[16];
    snprintf(ps, sizeof ps, "%d", port);
    const char *argv[] = {"nats-server", "-a", "127.0.0.1", "-p", ps, NULL};
    if (pc_spawn_argv(p, tag, argv) != 0) return -1;
    for (int i = 0; i < 500; i++) {
        int fd = pc_connect(port, 0);
        if (fd >= 0) {
            close(fd);
            return 0;
        }
        pc_sleep_ms(10);
    }
    return -1;
}

/* `run` with args must fail with exactly one line on stderr naming key. */
static void check_refused(const char *tag, const char *const *args, const char *needle)
{
    pc_proc p;
    if (pc_spawn(&p, tag, args, 0) != 0) {
        CHECK_FAIL_AT("%s: cannot start", tag);
        return;
    }
    int rc = pc_wait(&p, 10000);
    char err[4096];
    pc_read_stderr(&p, err, sizeof err);
    int lines = 0;
    for (const char *c = err; *c; c++) lines += *c == '\n';
    CHECK_MSG(rc != 0 && rc != -1, "%s: exit code %d", tag, rc);
    CHECK_MSG(lines == 1 && strstr(err, needle), "%s: wanted one line with '%s', got:\n%s", tag,
              needle, err);
}

static void bad_addresses(int dead_port)
{
    char dead[64];
    snprintf(dead, sizeof dead, "nats://127.0.0.1:%d/x", dead_port);
    /* An address and what the error says about it for --publish and for
     * --upstream (which takes HOST:PORT too). */
    static const char *const urls[][3] = {
        {"http://127.0.0.1:4222", "not a NATS address", "bad address"},
        {"nats://", "no host", "no host"},
        {"nats://127.0.0.1:99999", "bad host or port", "bad host or port"},
        {"nats://127.0.0.1:4222/a..b", "bad prefix", "bad prefix"},
        {"nats://127.0.0.1:4222/a*", "bad prefix", "bad prefix"},
        {"nats://:pw@127.0.0.1:4222", "USER:PASS@", "USER:PASS@"},
    };
    for (size_t i = 0; i < sizeof urls / sizeof urls[0]; i++) {
        const char *pub[] = {"run", "--publish", urls[i][0], "--http", "off", "--control", "off",
                             "--listen", "off", "--model", "none", NULL};
        check_refused("bad_publish", pub, urls[i][1]);
        const char *up[] = {"run", "--upstream", urls[i][0], "--http", "off", "--control", "off",
                            "--listen", "off", "--model", "none", NULL};
        check_refused("bad_upstream", up, urls[i][2]);
    }
    const char *nocreds[] = {"run", "--publish", dead, "--nats-creds", "/nonexistent.creds",
                             "--http", "off", "--control", "off", "--listen", "off", "--model",
                             "none", NULL};
    check_refused("no_creds", nocreds, "credentials file");
}

/* 5: credentials against a server that asks for them (flags, then the
 * URLs of a refused and an accepted client): a refusal is an error at start,
 * the right ones connect. */
static void credentials(int port, const char *const *flags, const char *wrong, const char *right,
                        const char *shown)
{
    char ps[16], bad[128], good[128];
    snprintf(ps, sizeof ps, "%d", port);
    snprintf(bad, sizeof bad, "nats://%s@127.0.0.1:%d/x", wrong, port);
    snprintf(good, sizeof good, "nats://%s@127.0.0.1:%d/x", right, port);
    const char *argv[12] = {"nats-server", "-a", "127.0.0.1", "-p", ps};
    int k = 5;
    for (int i = 0; flags[i] && k < 11; i++) argv[k++] = flags[i];
    argv[k] = NULL;
    pc_proc ns;
    if (pc_spawn_argv(&ns, "nats_auth", argv) != 0) {
        CHECK_FAIL_AT("nats-server with credentials did not start");
        return;
    }
    int up = 0;
    for (int i = 0; i < 500 && !up; i++) {
        int fd = pc_connect(port, 0);
        if (fd >= 0) close(fd);
        up = fd >= 0;
        if (!up) pc_sleep_ms(10);
    }
    CHECK_MSG(up, "nats-server with %s listens on %d", flags[0], port);
    const char *pub[] = {"run", "--publish", bad, "--http", "off", "--control", "off", "--listen",
                         "off", "--model", "none", NULL};
    check_refused("wrong_credentials", pub, "cannot connect to NATS");
    const char *ok[] = {"run", "--publish", good, "--http", "off", "--control", "off", "--listen",
                        "off", "--model", "none", "--log-level", "info", NULL};
    pc_proc a;
    char want[160];
    snprintf(want, sizeof want, "publish %s: connected", shown);
    int connected = pc_spawn(&a, "right_credentials", ok, 0) == 0 &&
                    pc_wait_line(&a, want, 10000) == 0;
    CHECK_MSG(connected, "%s: the right credentials connect ('%s')", flags[0], want);
    if (a.pid && !a.reaped) CHECK_INT(pc_stop(&a, SIGTERM, 10000), 0);
    char log[8192];
    pc_read_stderr(&a, log, sizeof log);
    CHECK_MSG(!strstr(log, right + (strchr(right, ':') ? strchr(right, ':') - right + 1 : 0)),
              "the secret is not in the log:\n%s", log);
    pc_stop(&ns, SIGTERM, 5000);
}

/* The addresses of the scenarios' processes, as their flags take them: play
 * (the upstream of A), A's text listener and HTTP, B's. */
typedef struct addrs {
    char up[64], al[64], ahs[64], bl[64], bhs[64];
} addrs;

static void addrs_make(addrs *x, int play_port, int at, int ah, int bt, int bh)
{
    snprintf(x->up, sizeof x->up, "127.0.0.1:%d", play_port);
    snprintf(x->al, sizeof x->al, "text:127.0.0.1:%d", at);
    snprintf(x->ahs, sizeof x->ahs, "127.0.0.1:%d", ah);
    snprintf(x->bl, sizeof x->bl, "text:127.0.0.1:%d", bt);
    snprintf(x->bhs, sizeof x->bhs, "127.0.0.1:%d", bh);
}

/* 6: A, B and a recorder started before their server. */
static void late_server(int np, int play_port, int at, int ah, int bt, int bh)
{
    char url[96], rec_path[1400], rec_side[1400];
    addrs x;
    addrs_make(&x, play_port, at, ah, bt, bh);
    snprintf(url, sizeof url, "nats://127.0.0.1:%d/late", np);
    snprintf(rec_path, sizeof rec_path, "%s/nats_late.bvh", pc_tmpdir());
    snprintf(rec_side, sizeof rec_side, "%s/nats_late.json", pc_tmpdir());
    unlink(rec_path);
    unlink(rec_side);
    const char *aargs[] = {"run", "--upstream", x.up, "--listen", x.al, "--http", x.ahs,
                           "--control", "off", "--model", "none", "--publish", url,
                           "--log-level", "info", NULL};
    const char *bargs[] = {"run", "--upstream", url, "--listen", x.bl, "--http", x.bhs, "--control",
                           "off", "--model", "none", "--hold-ms", "0", "--log-level", "info",
                           NULL};
    const char *rargs[] = {"record", "--upstream", url, "-o", rec_path, NULL};
    pc_proc a, b, rec, ns;
    memset(&a, 0, sizeof a);
    memset(&b, 0, sizeof b);
    memset(&rec, 0, sizeof rec);
    memset(&ns, 0, sizeof ns);
    int ok = pc_spawn(&a, "late_a", aargs, 0) == 0 && pc_wait_line(&a, "not connected", 10000) == 0 &&
             pc_spawn(&b, "late_b", bargs, 0) == 0 && pc_wait_line(&b, "not connected", 10000) == 0 &&
             pc_spawn(&rec, "late_rec", rargs, 0) == 0 &&
             pc_wait_line(&rec, "not connected", 10000) == 0;
    CHECK_MSG(ok, "A, B and record start with their NATS server down, each saying so");
    if (!ok) goto out;
    readers rd;
    CHECK_INT(readers_open(&rd, play_port, at, bt), 0);
    pc_stream *sd = &rd.s[0], *sa = &rd.s[1], *sb = &rd.s[2];
    readers_pump(&rd, 1500, 0);
    CHECK_MSG(sa->n >= 100, "A serves its client while NATS is down (%zu frames)", sa->n);
    CHECK_MSG(sb->n == 0, "B has nothing to serve yet (%zu frames)", sb->n);
    CHECK_MSG(status_num(ah, "nats_publish", "connected") == 0, "A is not connected");
    CHECK_MSG(status_num(ah, "nats_publish", "dropped") > 0, "A counts the frames it could not publish");
    CHECK_MSG(start_nats(&ns, np, "nats_late") == 0, "nats-server starts on port %d", np);
    size_t a_at_start = sa->n;
    readers_pump(&rd, 10000, 150);
    readers_pump(&rd, 300, 0);
    CHECK_MSG(sb->n >= 150, "B's client gets frames once the server is up (%zu)", sb->n);
    size_t run = match_run(sa, sb, sb->n > 10 ? 10 : 0, bh, "after a late start");
    CHECK_MSG(run >= 100, "after a late start: %zu frames of B matched A's in order", run);
    double p99;
    size_t nd = delay_p99(sa, sd, a_at_start > 60 ? a_at_start - 60 : 0, &p99);
    printf("late start: A's client behind play's p99 %.2f ms over %zu frames around the connect\n",
           p99, nd);
    CHECK_MSG(nd > 100 && p99 >= 0 && p99 <= DELAY_P99_MAX_MS,
              "A's client delayed %.2f ms at p99 around the connect (bound %.0f ms)", p99,
              DELAY_P99_MAX_MS);
    CHECK_MSG(status_num(ah, "nats_publish", "connected") == 1, "A is connected");
    CHECK_MSG(status_num(bh, "nats_upstream", "connected") == 1, "B is connected");
    readers_close(&rd);
    char log[16384];
    pc_read_stderr(&a, log, sizeof log);
    CHECK_MSG(strstr(log, "held the loop") && strstr(log, ": connected"),
              "A logged its late connection:\n%s", log);
    CHECK_INT(pc_stop(&rec, SIGINT, 10000), 0);
    CHECK_MSG(tu_file_size(rec_path) > 20000, "record waited and then recorded (%ld bytes)",
              tu_file_size(rec_path));
    CHECK_INT(pc_stop(&b, SIGTERM, 10000), 0);
    CHECK_INT(pc_stop(&a, SIGTERM, 10000), 0);
out:
    if (!rec.reaped && rec.pid) pc_stop(&rec, SIGKILL, 5000);
    if (!b.reaped && b.pid) pc_stop(&b, SIGKILL, 5000);
    if (!a.reaped && a.pid) pc_stop(&a, SIGKILL, 5000);
    if (ns.pid) pc_stop(&ns, SIGTERM, 5000);
}

int main(void)
{
    char take[1024];
    if (!have_nats_server()) {
        printf("SKIP: nats-server is not installed (./setup test installs it)\n");
        return CHECK_SKIP;
    }
    if (!take_path(take, sizeof take)) {
        printf("SKIP: the shared data (axis-neuron take) is absent\n");
        return CHECK_SKIP;
    }
    signal(SIGPIPE, SIG_IGN);
    int np = pc_free_port(NULL), pp = pc_free_port(NULL), at = pc_free_port(NULL);
    int ah = pc_free_port(NULL), bt = pc_free_port(NULL), bh = pc_free_port(NULL);
    int dead = pc_free_port(NULL), ab = pc_free_port(NULL), bb = pc_free_port(NULL);
    int lnp = pc_free_port(NULL), lat = pc_free_port(NULL), lah = pc_free_port(NULL);
    int lbt = pc_free_port(NULL), lbh = pc_free_port(NULL), authp = pc_free_port(NULL);
    pc_release_ports();
    char url[128], pps[16], abl[64], bbl[64];
    addrs x;
    addrs_make(&x, pp, at, ah, bt, bh);
    snprintf(abl, sizeof abl, "binary:127.0.0.1:%d", ab);
    snprintf(bbl, sizeof bbl, "binary:127.0.0.1:%d", bb);
    snprintf(url, sizeof url, "nats://127.0.0.1:%d/test.site1", np);
    snprintf(pps, sizeof pps, "%d", pp);

    pc_proc ns, play, a, b, rec;
    memset(&rec, 0, sizeof rec);
    memset(&b, 0, sizeof b);
    memset(&a, 0, sizeof a);
    if (start_nats(&ns, np, "nats1") != 0) {
        fprintf(stderr, "nats-server did not start\n");
        return 1;
    }
    /* The avatar's name has a dot, which a subject must not. */
    const char *pargs[] = {"play", "--port", pps, "--loop", "--avatar", "Kata.1", take, NULL};
    const char *aargs[] = {"run", "--upstream", x.up, "--listen", x.al, "--listen", abl, "--http",
                           x.ahs, "--control",
                           "off", "--model", "none", "--publish", url, "--log-level", "info",
                           NULL};
    const char *bargs[] = {"run", "--upstream", url, "--listen", x.bl, "--listen", bbl,
                           "--http", x.bhs, "--control", "off", "--model", "none", "--hold-ms",
                           "0", "--log-level", "info", NULL};
    int ok = pc_spawn(&play, "play", pargs, 1) == 0 && pc_spawn(&a, "a", aargs, 0) == 0 &&
             pc_wait_line(&a, "run: upstream", 15000) == 0 && pc_spawn(&b, "b", bargs, 0) == 0 &&
             pc_wait_line(&b, "run: upstream", 15000) == 0;
    CHECK_MSG(ok, "play, bridge A and bridge B start");
    if (!ok) goto out;
    char rec_path[1400], sidecar[1400];
    snprintf(rec_path, sizeof rec_path, "%s/nats_rec.bvh", pc_tmpdir());
    snprintf(sidecar, sizeof sidecar, "%s/nats_rec.json", pc_tmpdir());
    unlink(rec_path);
    unlink(sidecar);
    const char *rargs[] = {"record", "--upstream", url, "-o", rec_path, NULL};
    CHECK_INT(pc_spawn(&rec, "rec", rargs, 0), 0);

    published_bytes(np, ab, "test.site1", "Kata_1");
    relayed_bytes(ab, bb);

    readers rd;
    CHECK_INT(readers_open(&rd, pp, at, bt), 0);
    pc_stream *sd = &rd.s[0], *sa = &rd.s[1], *sb = &rd.s[2];

    /* 1: the frames through NATS are A's. */
    readers_pump(&rd, 2000, 0);
    size_t run1 = match_run(sa, sb, sb->n > 10 ? 10 : 0, bh, "before the outage");
    CHECK_MSG(run1 >= 150, "before the outage: %zu frames of B matched A's in order", run1);
    double base_p99;
    size_t nbase = delay_p99(sa, sd, sa->n / 4, &base_p99);

    /* 2: nats-server away for 3 s. */
    size_t a_at_kill = sa->n, b_at_kill = sb->n;
    pc_stop(&ns, SIGKILL, 5000);
    readers_pump(&rd, OUTAGE_MS, 0);
    CHECK_MSG(start_nats(&ns, np, "nats2") == 0, "nats-server starts again on port %d", np);
    size_t b_at_restart = sb->n;
    readers_pump(&rd, 15000, b_at_restart + 120);
    readers_pump(&rd, 500, 0);
    CHECK_MSG(sb->n >= b_at_restart + 120, "B's client gets frames again (%zu after the restart)",
              sb->n - b_at_restart);
    double out_p99;
    size_t nout = delay_p99(sa, sd, a_at_kill, &out_p99);
    printf("A's client behind play's: p99 %.2f ms before (%zu frames), %.2f ms while NATS was "
           "away and back (%zu frames)\n",
           base_p99, nbase, out_p99, nout);
    CHECK_MSG(nout > 300, "A's client kept getting frames (%zu)", nout);
    CHECK_MSG(out_p99 >= 0 && out_p99 <= DELAY_P99_MAX_MS,
              "A's client delayed %.2f ms at p99 (bound %.0f ms)", out_p99, DELAY_P99_MAX_MS);
    /* B's frames after the restart: a run of A's again.  The first few
     * after the gap are skipped so that the run starts on a whole frame. */
    size_t from = b_at_kill + 1;
    while (from < sb->n && from < b_at_restart) from++;
    size_t run2 = match_run(sa, sb, from + 5 < sb->n ? from + 5 : from, bh, "after the outage");
    CHECK_MSG(run2 >= 100, "after the outage: %zu frames of B matched A's in order", run2);
    double dropped = status_num(ah, "nats_publish", "dropped");
    CHECK_MSG(dropped > 0, "A counted the frames NATS missed (%g)", dropped);
    CHECK_MSG(status_num(ah, "nats_publish", "reconnects") >= 1, "A reconnected to NATS");
    CHECK_MSG(status_num(ah, "nats_publish", "connected") == 1, "A is connected to NATS");
    CHECK_MSG(status_num(bh, "nats_upstream", "reconnects") >= 1, "B reconnected to NATS");
    CHECK_MSG(status_num(bh, "upstream", "reconnects") >= 1, "B's upstream counts the reconnect");
    cJSON *st = get_json(bh, "/status");
    const cJSON *us = cJSON_GetObjectItemCaseSensitive(cJSON_GetObjectItemCaseSensitive(st, "upstream"),
                                                       "state");
    CHECK_STR(cJSON_IsString(us) ? us->valuestring : NULL, "receiving");
    cJSON_Delete(st);
    char log[16384];
    pc_read_stderr(&a, log, sizeof log);
    CHECK_MSG(strstr(log, "connected -> reconnecting") && strstr(log, "reconnecting -> connected"),
              "A logged the loss and the return of NATS:\n%s", log);

    readers_close(&rd);
    CHECK_INT(pc_stop(&b, SIGTERM, 10000), 0);
    CHECK_INT(pc_stop(&a, SIGTERM, 10000), 0);

    /* 3: the recording through NATS, with the outage in it. */
    CHECK_INT(pc_stop(&rec, SIGINT, 10000), 0);
    size_t slen = 0;
    char *side = tu_slurp(sidecar, &slen);
    cJSON *sj = side ? cJSON_Parse(side) : NULL;
    const cJSON *gaps = cJSON_GetObjectItemCaseSensitive(sj, "gaps");
    CHECK_MSG(cJSON_GetArraySize(gaps) >= 1, "the recording's sidecar lists the outage:\n%s",
              side ? side : "(none)");
    CHECK_MSG(tu_file_size(rec_path) > 100000, "the recording has the frames (%ld bytes)",
              tu_file_size(rec_path));
    cJSON_Delete(sj);
    free(side);

    published_events(np, pp);

    /* 5: bad addresses, a wrong password. */
    bad_addresses(dead);
    char shown[64];
    snprintf(shown, sizeof shown, "nats://show:***@127.0.0.1:%d/x", authp);
    credentials(authp, (const char *const[]){"--user", "show", "--pass", "right-pw", NULL},
                "show:wrong", "show:right-pw", shown);
    snprintf(shown, sizeof shown, "nats://***@127.0.0.1:%d/x", authp);
    credentials(authp, (const char *const[]){"--auth", "s3cret-token", NULL}, "wrong-token",
                "s3cret-token", shown);
    late_server(lnp, pp, lat, lah, lbt, lbh);
out:
    if (!rec.reaped && rec.pid) pc_stop(&rec, SIGKILL, 5000);
    if (!b.reaped && b.pid) pc_stop(&b, SIGKILL, 5000);
    if (!a.reaped && a.pid) pc_stop(&a, SIGKILL, 5000);
    pc_stop(&play, SIGTERM, 5000);
    pc_stop(&ns, SIGTERM, 5000);
    return check_summary("test_nats");
}
