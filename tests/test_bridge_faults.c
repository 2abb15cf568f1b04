/* Upstream faults against `pnbridge run`: the test itself is the upstream
 * (a listening socket the bridge connects to) and writes crafted bytes,
 * while a text and a binary client read.  For each fault the bridge must
 * keep serving (frames after the fault arrive, intact, clients stay
 * connected), keep its memory bounded (VmRSS), and count the fault in
 * /metrics or /status:
 *   1 garbage between frames        2 a pause in the middle of a frame
 *   3 a close in the middle of one  4 a flood at 10x the rate for 2 s
 *   5 100 MB with no frame end      6 layout and format change mid-stream
 *   7 avatar indices swapped on reconnect
 * Every frame carries its sequence number in value 0 and values derived
 * from it that print exactly in 6 digits, so any frame a client gets is
 * checked value for value against what was sent. */
#include <cjson/cJSON.h>

#include "tests/support/check.h"
#include "tests/support/play_client.h"

#define RATE_HZ 120
#define MAXSEQ 16384
#define RSS_SLACK_KB 6144   /* "a few MB" of growth allowed over the baseline */

static const char *const names[2] = {"Avatar00", "Avatar01"};

/* What was sent under each sequence number. */
static int sent_nv[MAXSEQ], sent_name[MAXSEQ], sent_idx[MAXSEQ], sent_ok[MAXSEQ];
static int next_seq = 1;

static int up_listen_fd = -1, up_fd = -1;
static pnb_axis_encoder enc_text, enc_bin;

/* A reading client and what it got, frame by frame, per seq. */
typedef struct client {
    int fd;
    int active;               /* read by service() */
    pnb_axis_decoder *d;
    pc_stream s;
    pnb_axis_format want;
    size_t checked;           /* frames of s already verified */
    int bad;                  /* frames that did not match what was sent */
    unsigned char got[MAXSEQ];
    const char *tag;
} client;

#define NCL 3
static client cl[NCL];        /* 0 text, 1 binary, 2 a lagging text client */

static float gen(int seq, int k, int nv)
{
    if (k == 0) return (float)seq;
    if (k == 1) return (float)nv;
    /* Quarter steps in [-250, 250): exact in float and in %.6g. */
    return (float)((seq * 31 + k * 7) % 2000) * 0.25f - 250.0f;
}

/* ---- clients ----------------------------------------------------------- */

static void client_read(client *c)
{
    uint8_t buf[65536];
    ssize_t r = read(c->fd, buf, sizeof buf);
    if (r == 0 || (r < 0 && errno != EAGAIN && errno != EINTR)) {
        c->s.eof = 1;
        c->active = 0;
        return;
    }
    if (r < 0) return;
    c->s.t_now = pc_now_ns();
    c->s.bytes += (uint64_t)r;
    pnb_axis_decoder_push(c->d, buf, (size_t)r, pc_on_frame, &c->s, NULL);
}

/* Waits up to timeout_ms for client data (read and decoded) or, with
 * want_out, for the upstream socket to take bytes; returns 1 when it
 * can. */
static int service(int timeout_ms, int want_out)
{
    struct pollfd p[NCL + 1];
    int n = 0, map[NCL];
    for (int i = 0; i < NCL; i++)
        if (cl[i].active) {
            map[n] = i;
            p[n++] = (struct pollfd){cl[i].fd, POLLIN, 0};
        }
    int up = -1;
    if (want_out) {
        up = n;
        p[n++] = (struct pollfd){up_fd, POLLOUT, 0};
    }
    if (poll(p, (nfds_t)n, timeout_ms) <= 0) return 0;
    for (int k = 0; k < n; k++)
        if (k != up && (p[k].revents & (POLLIN | POLLHUP | POLLERR))) client_read(&cl[map[k]]);
    return up >= 0 && (p[up].revents & (POLLOUT | POLLERR | POLLHUP)) != 0;
}

static void drain(int ms)
{
    uint64_t end = pc_now_ns() + (uint64_t)ms * 1000000ull;
    for (uint64_t now = pc_now_ns(); now < end; now = pc_now_ns()) {
        uint64_t left = (end - now) / 1000000ull;
        service(left > 10 ? 10 : (int)left + 1, 0);
    }
}

/* Checks the frames a client got since the last call against what was
 * sent under their seq. */
static void verify(client *c)
{
    for (; c->checked < c->s.n; c->checked++) {
        const pc_frame *f = &c->s.f[c->checked];
        int seq = f->nvalues > 0 ? (int)f->values[0] : -1;
        const char *why = NULL;
        if (seq < 1 || seq >= next_seq || (float)seq != f->values[0]) why = "unknown seq";
        else if (!sent_ok[seq]) why = "a frame that was never sent whole";
        else if (f->format != c->want) why = "wrong format";
        else if (f->nvalues != sent_nv[seq]) why = "wrong value count";
        else if (strcmp(f->name, names[sent_name[seq]]) != 0) why = "wrong name";
        else if ((int)f->avatar_index != sent_idx[seq]) why = "wrong index";
        else {
            for (int k = 0; k < f->nvalues && !why; k++)
                if (f->values[k] != gen(seq, k, f->nvalues)) why = "wrong value";
        }
        if (!why && c->got[seq]++) why = "duplicate";
        if (why) {
            if (c->bad < 5)
                fprintf(stderr, "%s client: frame %zu (seq %d, %d values, %s %u): %s\n", c->tag,
                        c->checked, seq, f->nvalues, f->name, f->avatar_index, why);
            c->bad++;
        }
    }
}

/* Seqs in [a, b) with sent_ok that the client did not get. */
static int missing(const client *c, int a, int b)
{
    int n = 0;
    for (int s = a; s < b; s++) n += sent_ok[s] && !c->got[s];
    return n;
}

static void client_open(client *c, int port, int rcvbuf, pnb_axis_format want, const char *tag)
{
    memset(c, 0, sizeof *c);
    c->fd = pc_connect(port, rcvbuf);
    c->d = pnb_axis_decoder_create(NULL, NULL);
    c->want = want;
    c->tag = tag;
    c->active = c->fd >= 0;
    if (c->fd >= 0) fcntl(c->fd, F_SETFL, fcntl(c->fd, F_GETFL) | O_NONBLOCK);
}

/* ---- upstream ---------------------------------------------------------- */

static int up_accept(int timeout_ms)
{
    struct pollfd p = {up_listen_fd, POLLIN, 0};
    uint64_t end = pc_now_ns() + (uint64_t)timeout_ms * 1000000ull;
    while (pc_now_ns() < end) {
        service(0, 0);
        if (poll(&p, 1, 10) == 1) {
            up_fd = accept(up_listen_fd, NULL, NULL);
            if (up_fd < 0) return -1;
            fcntl(up_fd, F_SETFL, fcntl(up_fd, F_GETFL) | O_NONBLOCK);
            int one = 1;
            setsockopt(up_fd, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one);
            return 0;
        }
    }
    return -1;
}

/* Writes all of buf to the bridge, reading the clients while it waits. */
static int up_send(const void *buf, size_t n)
{
    const uint8_t *p = buf;
    uint64_t end = pc_now_ns() + 20000000000ull;
    while (n > 0) {
        ssize_t w = write(up_fd, p, n);
        if (w > 0) {
            p += w;
            n -= (size_t)w;
            continue;
        }
        if (w < 0 && errno != EAGAIN && errno != EINTR) return -1;
        if (pc_now_ns() > end) return -1;
        service(10, 1);
    }
    return 0;
}

/* Encodes the next frame into buf; returns its length (seq in *seq_out)
 * and records what it holds.  The frame counts as sent whole only once
 * mark_sent is called. */
static long make_frame(pnb_axis_format fmt, int name, int idx, int nv, uint8_t *buf,
                       size_t cap, int *seq_out)
{
    static float vals[PNB_AXIS_MAX_VALUES];
    int seq = next_seq++;
    if (seq >= MAXSEQ) return -1;
    for (int k = 0; k < nv; k++) vals[k] = gen(seq, k, nv);
    pnb_axis_frame f;
    memset(&f, 0, sizeof f);
    f.format = fmt;
    f.avatar_index = (uint32_t)idx;
    snprintf(f.avatar_name, sizeof f.avatar_name, "%s", names[name]);
    f.with_disp = nv == 354 || nv == 360;
    f.with_reference = nv == 186 || nv == 360;
    f.nvalues = nv;
    f.values = vals;
    sent_nv[seq] = nv;
    sent_name[seq] = name;
    sent_idx[seq] = idx;
    *seq_out = seq;
    return pnb_axis_encode(fmt == PNB_AXIS_TEXT ? &enc_text : &enc_bin, &f, buf, cap);
}

static int send_frame(pnb_axis_format fmt, int name, int idx, int nv)
{
    uint8_t buf[8192];
    int seq;
    long len = make_frame(fmt, name, idx, nv, buf, sizeof buf, &seq);
    if (len < 0 || up_send(buf, (size_t)len) != 0) return -1;
    sent_ok[seq] = 1;
    return seq;
}

/* n frames at hz (reading the clients between them); with two avatars
 * they alternate, indices idx0 / idx1.  Returns the first seq, -1 on a
 * send failure. */
static int send_paced(int n, double hz, pnb_axis_format fmt, int nv, int avatars, int idx0,
                      int idx1)
{
    uint64_t t0 = pc_now_ns(), period = (uint64_t)(1e9 / hz);
    int first = next_seq;
    for (int i = 0; i < n; i++) {
        uint64_t target = t0 + (uint64_t)i * period;
        for (uint64_t now = pc_now_ns(); now < target; now = pc_now_ns()) {
            uint64_t left = (target - now) / 1000000ull;
            service(left > 5 ? 5 : (int)left, 0);
        }
        int name = avatars == 2 ? i % 2 : 0;
        if (send_frame(fmt, name, name ? idx1 : idx0, nv) < 0) return -1;
    }
    return first;
}

/* ---- HTTP -------------------------------------------------------------- */

static int http_port;

/* GET path over HTTP/1.0 (the server closes after the response); returns
 * the body (caller frees) or NULL. */
static char *http_get(const char *path)
{
    int fd = pc_connect(http_port, 0);
    if (fd < 0) return NULL;
    char req[256];
    int n = snprintf(req, sizeof req, "GET %s HTTP/1.0\r\nHost: 127.0.0.1\r\n\r\n", path);
    if (write(fd, req, (size_t)n) != n) {
        close(fd);
        return NULL;
    }
    size_t len = 0, cap = 65536;
    char *buf = malloc(cap);
    for (;;) {
        struct pollfd p = {fd, POLLIN, 0};
        if (poll(&p, 1, 3000) <= 0) break;
        if (len + 4096 > cap) buf = realloc(buf, cap *= 2);
        ssize_t r = read(fd, buf + len, cap - len - 1);
        if (r <= 0) break;
        len += (size_t)r;
    }
    close(fd);
    buf[len] = 0;
    char *body = strstr(buf, "\r\n\r\n");
    if (!body || strncmp(buf, "HTTP/1.", 7) != 0 || strncmp(buf + 9, "200", 3) != 0) {
        fprintf(stderr, "GET %s failed: %.200s\n", path, buf);
        free(buf);
        return NULL;
    }
    memmove(buf, body + 4, strlen(body + 4) + 1);
    return buf;
}

/* A metric's value from /metrics, -1 when absent. */
static double metric(const char *name)
{
    char *t = http_get("/metrics");
    double v = -1;
    if (t) {
        char key[128];
        snprintf(key, sizeof key, "\n%s ", name);
        const char *p = strstr(t, key);
        if (p) v = atof(p + strlen(key));
        free(t);
    }
    return v;
}

static cJSON *status(void)
{
    char *t = http_get("/status");
    cJSON *o = t ? cJSON_Parse(t) : NULL;
    free(t);
    return o;
}

static double status_up_num(const char *key)
{
    cJSON *o = status();
    cJSON *v = cJSON_GetObjectItem(cJSON_GetObjectItem(o, "upstream"), key);
    double d = cJSON_IsNumber(v) ? v->valuedouble : -1;
    cJSON_Delete(o);
    return d;
}

static void status_up_state(char *out, size_t cap)
{
    cJSON *o = status();
    cJSON *v = cJSON_GetObjectItem(cJSON_GetObjectItem(o, "upstream"), "state");
    snprintf(out, cap, "%s", cJSON_IsString(v) ? v->valuestring : "?");
    cJSON_Delete(o);
}

/* The upstream state asked right after a good frame, so that the stall
 * detector (10 periods, 83 ms at 120 Hz) cannot have fired; a few tries,
 * in case this loaded machine delays the request past that. */
static void flowing_state(char *out, size_t cap)
{
    for (int i = 0; i < 5; i++) {
        if (send_paced(1, RATE_HZ, PNB_AXIS_TEXT, 180, 1, 0, 0) < 0) break;
        drain(5);
        status_up_state(out, cap);
        if (strcmp(out, "receiving") == 0) return;
    }
}

static int status_clients(void)
{
    cJSON *o = status();
    cJSON *v = cJSON_GetObjectItem(o, "clients");
    int n = cJSON_IsNumber(v) ? v->valueint : -1;
    cJSON_Delete(o);
    return n;
}

/* The avatar entry called name in /status: frames and index (-1 if none);
 * returns the number of avatars listed. */
static int status_avatar(const char *name, double *frames, int *index)
{
    cJSON *o = status();
    cJSON *arr = cJSON_GetObjectItem(o, "avatars");
    int n = cJSON_GetArraySize(arr);
    *frames = -1;
    *index = -1;
    for (int i = 0; i < n; i++) {
        cJSON *a = cJSON_GetArrayItem(arr, i);
        cJSON *nm = cJSON_GetObjectItem(a, "name");
        if (cJSON_IsString(nm) && strcmp(nm->valuestring, name) == 0) {
            *frames = cJSON_GetObjectItem(a, "frames")->valuedouble;
            *index = cJSON_GetObjectItem(a, "index")->valueint;
        }
    }
    cJSON_Delete(o);
    return n;
}

/* ---- checks shared by every fault -------------------------------------- */

static pc_proc run;
static long rss_base;

/* After a fault: the clients are connected, nothing bad arrived, every
 * whole frame from seq `from` on reached both clients, RSS is bounded. */
static void after_fault_lossy(const char *what, int from, int allow_missing)
{
    drain(150);
    for (int i = 0; i < 2; i++) {
        verify(&cl[i]);
        CHECK_MSG(!cl[i].s.eof && cl[i].active, "%s: %s client disconnected", what, cl[i].tag);
        CHECK_MSG(cl[i].bad == 0, "%s: %s client got %d bad frames", what, cl[i].tag, cl[i].bad);
        cl[i].bad = 0; /* each fault reports its own */
        int miss = missing(&cl[i], from, next_seq);
        CHECK_MSG(miss <= allow_missing, "%s: %s client missed %d of the frames after the fault",
                  what, cl[i].tag, miss);
    }
    long rss = pc_rss_kb(run.pid);
    printf("%s: clients ok, bridge RSS %ld kB (%+ld kB)\n", what, rss, rss - rss_base);
    CHECK_MSG(rss > 0 && rss - rss_base < RSS_SLACK_KB, "%s: RSS grew from %ld to %ld kB", what,
              rss_base, rss);
}

static void after_fault(const char *what, int from) { after_fault_lossy(what, from, 0); }

int main(void)
{
    signal(SIGPIPE, SIG_IGN);
    pnb_axis_encoder_init(&enc_text, PNB_AXIS_TEXT);
    pnb_axis_encoder_init(&enc_bin, PNB_AXIS_BINARY);

    int up_port = pc_free_port(&up_listen_fd);
    if (up_port <= 0 || listen(up_listen_fd, 4) != 0) return 1;
    int tport = pc_free_port(NULL), bport = pc_free_port(NULL);
    http_port = pc_free_port(NULL);
    pc_release_ports();
    char upstream[64], ltext[64], lbin[64], http[64];
    snprintf(upstream, sizeof upstream, "127.0.0.1:%d", up_port);
    snprintf(ltext, sizeof ltext, "text:127.0.0.1:%d", tport);
    snprintf(lbin, sizeof lbin, "binary:127.0.0.1:%d", bport);
    snprintf(http, sizeof http, "127.0.0.1:%d", http_port);
    const char *rargs[] = {"run", "--upstream", upstream, "--listen", ltext, "--listen", lbin,
                           "--control", "off", "--http", http, "--log-level", "info",
                           /* the relay alone: with a model, stalls are bridged by
                              held frames (tests/test_splice.c) */
                           "--model", "none", NULL};
    if (pc_spawn(&run, "bridge-faults", rargs, 0) != 0 || pc_wait_line(&run, "run: upstream", 5000) != 0) return 1;
    CHECK(up_accept(5000) == 0);
    client_open(&cl[0], tport, 0, PNB_AXIS_TEXT, "text");
    client_open(&cl[1], bport, 0, PNB_AXIS_BINARY, "binary");
    CHECK(cl[0].fd >= 0 && cl[1].fd >= 0);
    for (int i = 0; i < 200 && status_clients() != 2; i++) pc_sleep_ms(10);
    CHECK_INT(status_clients(), 2);
    if (check_fail_count) goto out;

    /* Warm-up: a second of good frames; the RSS after it is the baseline. */
    int from = send_paced(RATE_HZ, RATE_HZ, PNB_AXIS_TEXT, 180, 1, 0, 0);
    CHECK(from > 0);
    drain(200);
    rss_base = pc_rss_kb(run.pid);
    after_fault("warm-up", from);
    CHECK_INT(metric("pnb_decode_errors_total"), 0);
    CHECK_INT(status_up_num("skipped_bytes"), 0);

    /* 1. Garbage between frames: every injected non-whitespace byte is
     * counted as skipped, and every frame still arrives. */
    {
        static const char junk[] = "#$%&garbage!*@ \t~~~~>>>>\r\n";
        long junk_counted = 0;
        for (const char *p = junk; *p; p++) junk_counted += !(*p == ' ' || *p == '\t' ||
                                                              *p == '\r' || *p == '\n');
        double skipped0 = status_up_num("skipped_bytes");
        from = next_seq;
        for (int i = 0; i < 40; i++) {
            CHECK(up_send(junk, sizeof junk - 1) == 0);
            CHECK(send_paced(1, RATE_HZ, PNB_AXIS_TEXT, 180, 1, 0, 0) > 0);
            drain(1000 / RATE_HZ);
        }
        after_fault("1 garbage", from);
        double skipped = status_up_num("skipped_bytes") - skipped0;
        printf("1 garbage: %ld bytes injected (non-blank), skipped_bytes +%.0f\n",
               40 * junk_counted, skipped);
        CHECK_INT((long long)skipped, 40 * junk_counted);
    }

    /* 2. A pause in the middle of a frame: the frame completes when the
     * rest comes, and the frames after it flow. */
    {
        uint8_t buf[8192];
        int seq;
        from = next_seq;
        long len = make_frame(PNB_AXIS_TEXT, 0, 0, 180, buf, sizeof buf, &seq);
        CHECK(len > 0 && up_send(buf, (size_t)len / 2) == 0);
        drain(300);
        CHECK(up_send(buf + len / 2, (size_t)(len - len / 2)) == 0);
        sent_ok[seq] = 1;
        /* The same with a binary frame cut inside its header. */
        int bseq;
        long blen = make_frame(PNB_AXIS_BINARY, 0, 0, 180, buf, sizeof buf, &bseq);
        CHECK(blen > 0 && up_send(buf, 30) == 0);
        drain(300);
        CHECK(up_send(buf + 30, (size_t)blen - 30) == 0);
        sent_ok[bseq] = 1;
        CHECK(send_paced(30, RATE_HZ, PNB_AXIS_TEXT, 180, 1, 0, 0) > 0);
        char st[32];
        flowing_state(st, sizeof st);
        CHECK_STR(st, "receiving");
        after_fault("2 pause mid-frame", from);
        CHECK_MSG(cl[0].got[seq] && cl[1].got[seq], "2: the text frame cut by a pause was lost");
        CHECK_MSG(cl[0].got[bseq] && cl[1].got[bseq],
                  "2: the binary frame cut by a pause was lost");
    }

    /* 3. A close in the middle of a frame (text, then on the next
     * connection binary): the bridge reconnects, the cut frames reach no
     * client, the good frames after them do. */
    {
        uint8_t buf[8192];
        int seq, bseq;
        from = next_seq;
        long len = make_frame(PNB_AXIS_TEXT, 0, 0, 180, buf, sizeof buf, &seq);
        CHECK(len > 0 && up_send(buf, (size_t)len / 2) == 0);
        close(up_fd);
        CHECK(up_accept(5000) == 0);
        CHECK(send_paced(20, RATE_HZ, PNB_AXIS_TEXT, 180, 1, 0, 0) > 0);
        /* The binary frame is cut 40 bytes before its end: too close for
         * the decoder's in-payload header search to notice, so only the
         * bridge forgetting the partial frame on reconnect keeps the next
         * frame's header from completing it. */
        long blen = make_frame(PNB_AXIS_BINARY, 0, 0, 180, buf, sizeof buf, &bseq);
        CHECK(blen > 40 && up_send(buf, (size_t)blen - 40) == 0);
        close(up_fd);
        CHECK(up_accept(5000) == 0);
        CHECK(send_paced(20, RATE_HZ, PNB_AXIS_BINARY, 180, 1, 0, 0) > 0);
        CHECK(send_paced(20, RATE_HZ, PNB_AXIS_TEXT, 180, 1, 0, 0) > 0);
        char st[32];
        flowing_state(st, sizeof st);
        CHECK_STR(st, "receiving");
        /* /metrics agrees: 2 receiving, or 3 (stalled) if the request came
         * late; 0/1 would mean the reconnect was lost. */
        double ust = metric("pnb_upstream_state");
        CHECK_MSG(ust == 2 || ust == 3, "3: pnb_upstream_state %.0f", ust);
        after_fault("3 close mid-frame", from);
        CHECK(!cl[0].got[seq] && !cl[1].got[seq] && !cl[0].got[bseq] && !cl[1].got[bseq]);
        CHECK_INT(metric("pnb_upstream_reconnects_total"), 2);
    }

    /* 4. A flood at 10x the rate for 2 s, with a third client that does
     * not read: the reading clients get every frame (so no drops are
     * theirs), the lagging one drops, and RSS stays bounded. */
    {
        client_open(&cl[2], tport, 4096, PNB_AXIS_TEXT, "lagging");
        cl[2].active = 0;
        for (int i = 0; i < 200 && status_clients() != 3; i++) pc_sleep_ms(10);
        double drops0 = metric("pnb_client_drops_total");
        from = next_seq;
        long rss_max = 0;
        for (int k = 0; k < 4; k++) {
            CHECK(send_paced(10 * RATE_HZ / 2, 10 * RATE_HZ, PNB_AXIS_TEXT, 180, 1, 0, 0) > 0);
            long r = pc_rss_kb(run.pid);
            if (r > rss_max) rss_max = r;
        }
        int last = next_seq - 1, nflood = last + 1 - from;
        /* A reading client is only behind when this loaded 2-core machine
         * deschedules the test for ~100 ms (the socket buffers hold ~150
         * flood frames): it may then miss a few, but never a tenth. */
        after_fault_lossy("4 flood", from, nflood / 10);
        double drops = metric("pnb_client_drops_total") - drops0;
        /* Now read what the lagging client was sent. */
        cl[2].active = 1;
        drain(300);
        verify(&cl[2]);
        int miss[3];
        for (int i = 0; i < 3; i++) miss[i] = missing(&cl[i], from, last + 1);
        printf("4 flood: %d frames in 2 s; drops +%.0f; missed: text %d, binary %d, "
               "lagging %d; RSS max %+ld kB\n",
               nflood, drops, miss[0], miss[1], miss[2], rss_max - rss_base);
        CHECK_MSG(cl[0].got[last] && cl[1].got[last], "4: the newest frame did not arrive");
        CHECK_MSG(miss[2] > nflood / 2, "4: the client that does not read missed only %d",
                  miss[2]);
        /* Drops are counted per client that lagged, each exactly the frames
         * it missed: a client that kept up adds none. */
        CHECK_INT((long long)drops, miss[0] + miss[1] + miss[2]);
        CHECK_INT(cl[2].bad, 0);
        CHECK_MSG(rss_max - rss_base < RSS_SLACK_KB, "4: RSS peaked at %+ld kB",
                  rss_max - rss_base);
        close(cl[2].fd);
        cl[2].active = 0;
    }

    /* 5. 100 MB that never ends a frame: a text frame start, then values
     * without "||".  The decoder skips it cap by cap (oversize), RSS stays
     * bounded, and the good frames after it flow. */
    {
        double err0 = metric("pnb_decode_errors_total");
        double skipped0 = status_up_num("skipped_bytes");
        static char chunk[65536];
        for (size_t i = 0; i < sizeof chunk; i += 4) memcpy(chunk + i, "1.5 ", 4);
        const size_t total = (size_t)100 << 20;
        uint64_t t0 = pc_now_ns();
        long rss_max = 0;
        CHECK(up_send("7 Avatar00 ", 11) == 0);
        for (size_t sent = 0; sent < total; sent += sizeof chunk) {
            if (up_send(chunk, sizeof chunk) != 0) {
                CHECK_MSG(0, "5: the bridge stopped reading after %zu bytes", sent);
                break;
            }
            if ((sent & ((8u << 20) - 1)) == 0) {
                long r = pc_rss_kb(run.pid);
                if (r > rss_max) rss_max = r;
            }
        }
        double secs = (double)(pc_now_ns() - t0) * 1e-9;
        from = next_seq;
        CHECK(send_paced(30, RATE_HZ, PNB_AXIS_TEXT, 180, 1, 0, 0) > 0);
        after_fault("5 100 MB without a frame end", from);
        double errs = metric("pnb_decode_errors_total") - err0;
        double skipped = status_up_num("skipped_bytes") - skipped0;
        printf("5: 100 MB in %.2f s; decode_errors +%.0f, skipped_bytes +%.0f; RSS max %+ld kB\n",
               secs, errs, skipped, rss_max - rss_base);
        /* One oversize per 1 MB decoder cap; every non-blank byte of the
         * run is outside any frame: 9 of "7 Avatar00 ", 3 of each "1.5 ". */
        CHECK_MSG(errs >= 90 && errs <= 101, "5: decode_errors moved by %.0f", errs);
        CHECK_INT((long long)skipped, 9 + (long long)(total / 4 * 3));
        CHECK_MSG(rss_max - rss_base < RSS_SLACK_KB, "5: RSS peaked at %+ld kB",
                  rss_max - rss_base);
    }

    /* 6. Layout 180 -> 354 values and format text -> binary mid-stream:
     * both listeners keep getting every frame, in their own format. */
    {
        from = next_seq;
        CHECK(send_paced(30, RATE_HZ, PNB_AXIS_TEXT, 180, 1, 0, 0) > 0);
        CHECK(send_paced(30, RATE_HZ, PNB_AXIS_TEXT, 354, 1, 0, 0) > 0);
        CHECK(send_paced(30, RATE_HZ, PNB_AXIS_BINARY, 354, 1, 0, 0) > 0);
        CHECK(send_paced(30, RATE_HZ, PNB_AXIS_BINARY, 180, 1, 0, 0) > 0);
        after_fault("6 layout and format change", from);
        cJSON *o = status();
        cJSON *a0 = cJSON_GetArrayItem(cJSON_GetObjectItem(o, "avatars"), 0);
        cJSON *fmt = cJSON_GetObjectItem(cJSON_GetObjectItem(o, "upstream"), "format");
        CHECK_STR(cJSON_IsString(fmt) ? fmt->valuestring : NULL, "binary");
        CHECK_INT(cJSON_GetObjectItem(a0, "values") ? cJSON_GetObjectItem(a0, "values")->valueint
                                                    : -1, 180);
        cJSON_Delete(o);
    }

    /* 7. Two avatars; the upstream reconnects with their indices swapped.
     * The ring is keyed by name: /status lists both once, their frame
     * counts go on, and the clients get the new indices. */
    {
        from = next_seq;
        CHECK(send_paced(40, RATE_HZ, PNB_AXIS_TEXT, 180, 2, 0, 1) > 0);
        drain(100);
        double f0, f1;
        int i0, i1;
        status_avatar(names[0], &f0, &i0);
        int navatars = status_avatar(names[1], &f1, &i1);
        CHECK_INT(navatars, 2);
        CHECK_INT(i0, 0);
        CHECK_INT(i1, 1);
        close(up_fd);
        CHECK(up_accept(5000) == 0);
        int swapped = next_seq;
        CHECK(send_paced(40, RATE_HZ, PNB_AXIS_TEXT, 180, 2, 1, 0) > 0);
        after_fault("7 indices swapped", from);
        double g0, g1;
        int j0, j1;
        status_avatar(names[0], &g0, &j0);
        navatars = status_avatar(names[1], &g1, &j1);
        printf("7: Avatar00 frames %.0f -> %.0f (index %d -> %d), Avatar01 %.0f -> %.0f "
               "(index %d -> %d)\n", f0, g0, i0, j0, f1, g1, i1, j1);
        CHECK_INT(navatars, 2);
        CHECK_INT(g0 - f0, 20);
        CHECK_INT(g1 - f1, 20);
        CHECK_INT(j0, 1);
        CHECK_INT(j1, 0);
        /* verify() already compared each frame's index with what was sent;
         * make sure frames after the swap were indeed among them. */
        int swapped_seen = 0;
        for (size_t k = 0; k < cl[1].s.n; k++)
            if ((int)cl[1].s.f[k].values[0] >= swapped &&
                cl[1].s.f[k].avatar_index == (strcmp(cl[1].s.f[k].name, names[0]) == 0 ? 1u : 0u))
                swapped_seen++;
        CHECK_INT(swapped_seen, 40);
        CHECK_INT(metric("pnb_upstream_reconnects_total"), 3);
    }

    CHECK_INT(status_clients(), 2);

out:
    for (int i = 0; i < 2; i++) {
        if (cl[i].fd >= 0) close(cl[i].fd);
        pc_stream_free(&cl[i].s);
        pnb_axis_decoder_destroy(cl[i].d);
    }
    pc_stream_free(&cl[2].s);
    pnb_axis_decoder_destroy(cl[2].d);
    if (up_fd >= 0) close(up_fd);
    close(up_listen_fd);
    int rc = pc_stop(&run, SIGTERM, 5000);
    CHECK_INT(rc, 0);
    if (check_fail_count) {
        char buf[8192];
        pc_read_stderr(&run, buf, sizeof buf);
        fprintf(stderr, "bridge stderr (start):\n%s\n", buf);
    }
    return check_summary("test_bridge_faults");
}
