/* The control protocol without sockets: line framing across reads, the
 * 64 KiB limit, the constant-time token comparison, and every request of
 * the session (auth, status, clients, record, the reserved commands, bad
 * JSON) against a fake bridge. */
#include <stdint.h>

#include "src/proto/ctlproto.h"
#include "tests/support/check.h"

/* ---- framing ----------------------------------------------------------- */

/* Feeds text in chunks of the given sizes (cycled) and joins the lines
 * found with '|'; returns the framing result of the last call. */
static int frame(const char *text, size_t n, const size_t *sizes, size_t nsizes, size_t max,
                 char *out, size_t cap)
{
    pnb_ctl_lines l;
    pnb_ctl_lines_init(&l, max);
    size_t pos = 0, k = 0, o = 0;
    int rc = 0;
    out[0] = '\0';
    while (pos < n) {
        size_t chunk = sizes[k++ % nsizes];
        if (chunk > n - pos) chunk = n - pos;
        size_t off = 0;
        while (off < chunk) {
            size_t used = 0, ll = 0;
            const char *line = NULL;
            rc = pnb_ctl_lines_feed(&l, text + pos + off, chunk - off, &used, &line, &ll);
            if (rc < 0) goto done;
            if (rc == 1) {
                if (o + ll + 2 < cap) {
                    memcpy(out + o, line, ll);
                    o += ll;
                    out[o++] = '|';
                    out[o] = '\0';
                }
            }
            off += used;
        }
        pos += chunk;
    }
done:
    pnb_ctl_lines_free(&l);
    return rc;
}

static void test_framing(void)
{
    char out[4096];
    const char *text = "{\"cmd\":\"status\"}\nsecond\r\n\n  third line\nunfinished";
    size_t n = strlen(text);
    size_t whole[] = {4096};
    frame(text, n, whole, 1, 0, out, sizeof out);
    CHECK_STR(out, "{\"cmd\":\"status\"}|second||  third line|");
    /* Every chunking gives the same lines. */
    for (size_t a = 1; a <= n; a++) {
        size_t sizes[] = {a, 1, 3};
        frame(text, n, sizes, 3, 0, out, sizeof out);
        CHECK_MSG(strcmp(out, "{\"cmd\":\"status\"}|second||  third line|") == 0,
                  "chunks of %zu: %s", a, out);
    }
    /* A deterministic pseudo-random chunking of many lines. */
    char big[8192];
    size_t bl = 0;
    for (int i = 0; i < 300; i++) bl += (size_t)sprintf(big + bl, "line %d\n", i);
    uint32_t seed = 12345;
    size_t sizes[64];
    for (size_t i = 0; i < 64; i++) {
        seed = seed * 1103515245u + 12345u;
        sizes[i] = 1 + (seed >> 16) % 37;
    }
    static char joined[8192];
    frame(big, bl, sizes, 64, 0, joined, sizeof joined);
    int good = 1;
    const char *p = joined;
    for (int i = 0; i < 300 && good; i++) {
        char want[32];
        int wl = sprintf(want, "line %d|", i);
        if (strncmp(p, want, (size_t)wl) != 0) good = 0;
        p += wl;
    }
    CHECK_MSG(good && *p == '\0', "random chunking lost lines: %.60s", joined);

    /* The limit: a line of max bytes passes, max + 1 does not, whether it
     * arrives whole or cut, and whether its newline has come or not. */
    size_t max = 100;
    char line[256];
    memset(line, 'x', sizeof line);
    line[max] = '\n';
    size_t one[] = {1}, seven[] = {7};
    CHECK_INT(frame(line, max + 1, whole, 1, max, out, sizeof out), 1);
    CHECK_INT(strlen(out), max + 1);
    CHECK_INT(frame(line, max + 1, one, 1, max, out, sizeof out), 1);
    memset(line, 'x', sizeof line);
    line[max + 1] = '\n';
    CHECK_INT(frame(line, max + 2, whole, 1, max, out, sizeof out), PNB_CTL_LINE_TOO_LONG);
    CHECK_INT(frame(line, max + 2, seven, 1, max, out, sizeof out), PNB_CTL_LINE_TOO_LONG);
    CHECK_INT(frame(line, 200, one, 1, max, out, sizeof out), PNB_CTL_LINE_TOO_LONG);
    CHECK_INT(frame(line, max, one, 1, max, out, sizeof out), 0); /* not too long yet */

    /* The default limit is 64 KiB. */
    size_t dn = PNB_CTL_LINE_MAX + 2;
    char *d = malloc(dn);
    memset(d, 'y', dn);
    d[PNB_CTL_LINE_MAX] = '\n';
    size_t k4[] = {4096};
    CHECK_INT(frame(d, PNB_CTL_LINE_MAX + 1, k4, 1, 0, out, sizeof out), 1);
    d[PNB_CTL_LINE_MAX] = 'y';
    CHECK_INT(frame(d, dn, k4, 1, 0, out, sizeof out), PNB_CTL_LINE_TOO_LONG);
    free(d);
}

/* ---- tokens ------------------------------------------------------------ */

static void test_ct_equal(void)
{
    CHECK_INT(pnb_ct_equal("secret", 6, "secret", 6), 1);
    CHECK_INT(pnb_ct_equal("secreT", 6, "secret", 6), 0);
    CHECK_INT(pnb_ct_equal("Secret", 6, "secret", 6), 0);
    CHECK_INT(pnb_ct_equal("secre", 5, "secret", 6), 0);
    CHECK_INT(pnb_ct_equal("secrets", 7, "secret", 6), 0);
    CHECK_INT(pnb_ct_equal("", 0, "secret", 6), 0);
    CHECK_INT(pnb_ct_equal("x", 1, "", 0), 0);
    CHECK_INT(pnb_ct_equal("", 0, "", 0), 1);
    CHECK_INT(pnb_ct_equal("", 0, NULL, 0), 1);
    /* A candidate that is the secret repeated must not match by wrapping. */
    CHECK_INT(pnb_ct_equal("abab", 4, "ab", 2), 0);
    CHECK_INT(pnb_ct_equal("ab\0\0", 4, "ab", 2), 0);
    /* Every single-bit change anywhere is caught. */
    char a[64], b[64];
    for (size_t i = 0; i < sizeof a; i++) a[i] = b[i] = (char)('A' + i % 26);
    int all = 1;
    for (size_t i = 0; i < sizeof a; i++)
        for (int bit = 0; bit < 8; bit++) {
            a[i] = (char)(a[i] ^ (1 << bit));
            if (pnb_ct_equal(a, sizeof a, b, sizeof b)) all = 0;
            a[i] = (char)(a[i] ^ (1 << bit));
        }
    CHECK(all);
    CHECK_INT(pnb_ct_equal(a, sizeof a, b, sizeof b), 1);
}

/* ---- the session against a fake bridge --------------------------------- */

typedef struct fake {
    int starts, stops;
    char path[256], avatar[64];
    int force;
    int fail_start;
    int armed;
    int reloads;
    int fail_reload;
} fake;

static cJSON *fake_status(void *u)
{
    (void)u;
    cJSON *o = cJSON_CreateObject();
    cJSON_AddStringToObject(o, "upstream", "receiving");
    return o;
}

static cJSON *fake_clients(void *u)
{
    (void)u;
    cJSON *a = cJSON_CreateArray();
    cJSON *c = cJSON_CreateObject();
    cJSON_AddStringToObject(c, "peer", "127.0.0.1:5555");
    cJSON_AddItemToArray(a, c);
    return a;
}

static int fake_start(void *u, const char *path, const char *avatar, int force, pnb_err *err)
{
    fake *f = u;
    f->starts++;
    snprintf(f->path, sizeof f->path, "%s", path);
    snprintf(f->avatar, sizeof f->avatar, "%s", avatar ? avatar : "(none)");
    f->force = force;
    if (f->fail_start) return pnb_err_set(err, "%s exists (force to overwrite)", path);
    return 0;
}

static int fake_stop(void *u, long long *frames, pnb_err *err)
{
    fake *f = u;
    f->stops++;
    if (f->starts == 0) return pnb_err_set(err, "not recording");
    *frames = 1234;
    return 0;
}

static int fake_cue(void *u, const char *segment, const char *avatar, char *used, size_t cap,
                    pnb_err *err)
{
    (void)u;
    if (strcmp(segment, "men-uchi") != 0) return pnb_err_set(err, "no segment \"%s\"", segment);
    snprintf(used, cap, "%s", avatar ? avatar : "Avatar00");
    return 0;
}

static int fake_arm(void *u, const char *const *segments, int n, pnb_err *err)
{
    fake *f = u;
    for (int i = 0; i < n; i++)
        if (strcmp(segments[i], "men-uchi") != 0 && strcmp(segments[i], "tsuki") != 0)
            return pnb_err_set(err, "no segment \"%s\"", segments[i]);
    f->armed = n;
    return 0;
}

static cJSON *fake_armed(void *u)
{
    fake *f = u;
    cJSON *a = cJSON_CreateArray();
    for (int i = 0; i < f->armed; i++) cJSON_AddItemToArray(a, cJSON_CreateString("men-uchi"));
    return a;
}

static cJSON *fake_library(void *u)
{
    (void)u;
    cJSON *o = cJSON_CreateObject();
    cJSON *segs = cJSON_AddArrayToObject(o, "segments");
    cJSON *e = cJSON_CreateObject();
    cJSON_AddStringToObject(e, "name", "men-uchi");
    cJSON_AddItemToArray(segs, e);
    return o;
}


static cJSON *fake_reload(void *u, pnb_err *err)
{
    fake *f = u;
    f->reloads++;
    if (f->fail_reload) return pnb_err_set(err, "segment \"x\": no joint map"), NULL;
    cJSON *o = cJSON_CreateObject();
    cJSON_AddNumberToObject(o, "segments", 9);
    return o;
}

static const pnb_ctl_ops fake_ops = {fake_status, fake_clients, fake_start,   fake_stop,
                                     fake_cue,    fake_arm,     fake_armed,   fake_library,
                                     fake_reload, NULL, NULL};
static const pnb_ctl_ops no_reload_ops = {fake_status, fake_clients, fake_start,   fake_stop,
                                          fake_cue,    fake_arm,     fake_armed,   fake_library,
                                          NULL, NULL, NULL};

static char last[8192];

/* Sends one line; returns the session's verdict and keeps the reply in
 * last.  Every reply must be one line of JSON with a boolean "ok". */
static int say(pnb_ctl_session *s, const char *line)
{
    char *reply = NULL;
    size_t len = 0;
    int rc = pnb_ctl_session_line(s, line, strlen(line), &reply, &len);
    last[0] = '\0';
    if (reply) {
        snprintf(last, sizeof last, "%s", reply);
        CHECK_INT(len, strlen(reply));
        CHECK_MSG(len > 0 && reply[len - 1] == '\n' && memchr(reply, '\n', len - 1) == NULL,
                  "reply is not one line: %s", reply);
        cJSON *j = cJSON_Parse(reply);
        CHECK_MSG(j && cJSON_IsBool(cJSON_GetObjectItem(j, "ok")), "reply not JSON: %s", reply);
        cJSON_Delete(j);
        free(reply);
    }
    return rc;
}

#define HAS(needle) CHECK_MSG(strstr(last, needle) != NULL, "reply %s lacks %s", last, needle)

static void test_session_open(void)
{
    fake f = {0};
    pnb_ctl_session s;
    pnb_ctl_session_init(&s, &fake_ops, &f, "");
    CHECK_INT(say(&s, "{\"cmd\":\"status\"}"), PNB_CTL_KEEP);
    HAS("{\"ok\":true,\"status\":{\"upstream\":\"receiving\"}}");
    CHECK_INT(say(&s, " {\"cmd\" : \"clients\", \"id\": 7} \r"), PNB_CTL_KEEP);
    HAS("\"clients\":[{\"peer\":\"127.0.0.1:5555\"}]");
    HAS("\"id\":7");
    CHECK_INT(say(&s, "   "), PNB_CTL_KEEP);
    CHECK_STR(last, "");

    /* The splice commands reach the bridge. */
    CHECK_INT(say(&s, "{\"cmd\":\"cue\",\"segment\":\"men-uchi\"}"), PNB_CTL_KEEP);
    HAS("{\"ok\":true,\"segment\":\"men-uchi\",\"avatar\":\"Avatar00\"}");
    CHECK_INT(say(&s, "{\"cmd\":\"cue\",\"segment\":\"men-uchi\",\"avatar\":\"B\",\"id\":2}"),
              PNB_CTL_KEEP);
    HAS("\"avatar\":\"B\"");
    HAS("\"id\":2");
    CHECK_INT(say(&s, "{\"cmd\":\"arm\",\"segments\":[\"men-uchi\",\"tsuki\"]}"), PNB_CTL_KEEP);
    HAS("\"armed\":[\"men-uchi\",\"men-uchi\"]");
    CHECK_INT(f.armed, 2);
    CHECK_INT(say(&s, "{\"cmd\":\"disarm\"}"), PNB_CTL_KEEP);
    HAS("{\"ok\":true}");
    CHECK_INT(f.armed, 0);
    CHECK_INT(say(&s, "{\"cmd\":\"library\",\"id\":\"l\"}"), PNB_CTL_KEEP);
    HAS("{\"ok\":true,\"id\":\"l\",\"library\":{\"segments\":[{\"name\":\"men-uchi\"}]}}");

    /* Bad requests get an error and the connection stays. */
    const char *bad[][2] = {
        {"{\"cmd\":\"status\"", "invalid JSON"},
        {"not json", "invalid JSON at column 1"},
        {"{\"cmd\":\"status\"} {\"cmd\":\"status\"}", "invalid JSON at column 18"},
        {"{\"cmd\":\"st\x01\"}", "control byte"},
        {"[1,2]", "must be a JSON object"},
        {"{}", "missing \\\"cmd\\\""},
        {"{\"cmd\":5}", "\\\"cmd\\\" must be a string"},
        {"{\"cmd\":\"status\",\"id\":[1]}", "\\\"id\\\" must be"},
        {"{\"cmd\":\"status\",\"verbose\":true}", "unknown key \\\"verbose\\\""},
        {"{\"cmd\":\"frobnicate\"}", "unknown command \\\"frobnicate\\\""},
        {"{\"cmd\":\"\xff\xfe\"}", "unknown command \\\"??\\\""},
        {"{\"cmd\":\"cue\",\"segment\":\"kote\"}", "no segment \\\"kote\\\""},
        {"{\"cmd\":\"cue\"}", "missing \\\"segment\\\""},
        {"{\"cmd\":\"cue\",\"segment\":3}", "\\\"segment\\\" must be a string"},
        {"{\"cmd\":\"cue\",\"segment\":\"men-uchi\",\"at\":3}", "unknown key \\\"at\\\""},
        {"{\"cmd\":\"arm\"}", "missing \\\"segments\\\""},
        {"{\"cmd\":\"arm\",\"segments\":[1]}", "must hold strings"},
        {"{\"cmd\":\"arm\",\"segments\":[\"men-uchi\",\"x\"]}", "no segment \\\"x\\\""},
        {"{\"cmd\":\"disarm\",\"segments\":[]}", "unknown key"},
        {"{\"cmd\":\"library\",\"segment\":\"x\"}", "unknown key"},
        {"{\"cmd\":\"record\"}", "missing \\\"action\\\""},
        {"{\"cmd\":\"record\",\"action\":\"pause\"}", "\\\"start\\\" or \\\"stop\\\""},
        {"{\"cmd\":\"record\",\"action\":\"start\"}", "missing \\\"path\\\""},
        {"{\"cmd\":\"record\",\"action\":\"start\",\"path\":7}", "\\\"path\\\" must be a string"},
        {"{\"cmd\":\"record\",\"action\":\"start\",\"path\":\"a.bvh\",\"force\":1}",
         "\\\"force\\\" must be"},
        {"{\"cmd\":\"record\",\"action\":\"start\",\"path\":\"a.bvh\",\"forse\":true}",
         "unknown key \\\"forse\\\""},
        {"{\"cmd\":\"record\",\"action\":\"start\",\"path\":\"../x.bvh\"}", "without \\\"..\\\""},
        {"{\"cmd\":\"record\",\"action\":\"start\",\"path\":\"a/../../x.bvh\"}", "without"},
        {"{\"cmd\":\"record\",\"action\":\"start\",\"path\":\"/etc/x.bvh\"}", "relative path"},
        {"{\"cmd\":\"record\",\"action\":\"start\",\"path\":\"\"}", "relative path"},
        {"{\"cmd\":\"record\",\"action\":\"stop\",\"path\":\"a.bvh\"}", "unknown key"},
    };
    for (size_t i = 0; i < PNB_ARRAY_LEN(bad); i++) {
        CHECK_INT(say(&s, bad[i][0]), PNB_CTL_KEEP);
        CHECK_MSG(strncmp(last, "{\"ok\":false,\"error\":", 20) == 0, "%s: %s", bad[i][0], last);
        CHECK_MSG(strstr(last, bad[i][1]) != NULL, "%s: reply %s lacks %s", bad[i][0], last,
                  bad[i][1]);
    }
    CHECK_INT(f.starts, 0); /* nothing refused above reached the bridge */

    /* Recording: the bridge's answer, good or bad, is the reply. */
    CHECK_INT(say(&s, "{\"cmd\":\"record\",\"action\":\"stop\"}"), PNB_CTL_KEEP);
    HAS("\"error\":\"not recording\"");
    CHECK_INT(say(&s, "{\"cmd\":\"record\",\"action\":\"start\",\"path\":\"take1.bvh\","
                      "\"avatar\":\"Avatar00\",\"force\":true,\"id\":\"r1\"}"), PNB_CTL_KEEP);
    CHECK_STR(last, "{\"ok\":true,\"id\":\"r1\",\"path\":\"take1.bvh\"}\n");
    CHECK_STR(f.path, "take1.bvh");
    CHECK_STR(f.avatar, "Avatar00");
    CHECK_INT(f.force, 1);
    CHECK_INT(say(&s, "{\"cmd\":\"record\",\"action\":\"start\",\"path\":\"sub/t..2.bvh\"}"),
              PNB_CTL_KEEP);
    CHECK_STR(f.path, "sub/t..2.bvh"); /* ".." inside a name is no escape */
    CHECK_STR(f.avatar, "(none)");
    CHECK_INT(f.force, 0);
    f.fail_start = 1;
    CHECK_INT(say(&s, "{\"cmd\":\"record\",\"action\":\"start\",\"path\":\"take1.bvh\"}"),
              PNB_CTL_KEEP);
    HAS("\"error\":\"take1.bvh exists (force to overwrite)\"");
    CHECK_INT(say(&s, "{\"cmd\":\"record\",\"action\":\"stop\"}"), PNB_CTL_KEEP);
    CHECK_STR(last, "{\"ok\":true,\"frames\":1234}\n");

    /* Reload: what the bridge says changed, or why it refused. */
    CHECK_INT(say(&s, "{\"cmd\":\"reload\",\"id\":3}"), PNB_CTL_KEEP);
    CHECK_STR(last, "{\"ok\":true,\"id\":3,\"reload\":{\"segments\":9}}\n");
    f.fail_reload = 1;
    CHECK_INT(say(&s, "{\"cmd\":\"reload\"}"), PNB_CTL_KEEP);
    CHECK_STR(last, "{\"ok\":false,\"error\":\"segment \\\"x\\\": no joint map\"}\n");
    CHECK_INT(say(&s, "{\"cmd\":\"reload\",\"path\":\"x\"}"), PNB_CTL_KEEP);
    HAS("unknown key \\\"path\\\"");
    CHECK_INT(f.reloads, 2); /* the bad key never reached the bridge */
    pnb_ctl_session s2;
    pnb_ctl_session_init(&s2, &no_reload_ops, &f, "");
    CHECK_INT(say(&s2, "{\"cmd\":\"reload\"}"), PNB_CTL_KEEP);
    HAS("cannot reload");

    /* Without a token, auth is accepted whatever it says. */
    CHECK_INT(say(&s, "{\"cmd\":\"auth\",\"token\":\"anything\"}"), PNB_CTL_KEEP);
    CHECK_STR(last, "{\"ok\":true}\n");
}

static void test_session_token(void)
{
    fake f = {0};
    pnb_ctl_session s;
    const char *tok = "s3cr3t-t0ken";

    /* Anything but auth first: an error, and close. */
    const char *first[] = {"{\"cmd\":\"status\"}", "garbage", "{\"cmd\":\"record\","
                           "\"action\":\"start\",\"path\":\"x.bvh\"}"};
    for (size_t i = 0; i < PNB_ARRAY_LEN(first); i++) {
        pnb_ctl_session_init(&s, &fake_ops, &f, tok);
        CHECK_INT(say(&s, first[i]), PNB_CTL_CLOSE);
        HAS("authentication required");
        CHECK(strstr(last, tok) == NULL);
    }
    CHECK_INT(f.starts, 0);

    /* A wrong token, a missing one, a prefix, a longer one: failed, close,
     * and neither the right token nor the wrong one comes back. */
    const char *wrong[] = {"{\"cmd\":\"auth\",\"token\":\"s3cr3t-t0kem\"}",
                           "{\"cmd\":\"auth\",\"token\":\"s3cr3t\"}",
                           "{\"cmd\":\"auth\",\"token\":\"s3cr3t-t0ken-\"}",
                           "{\"cmd\":\"auth\",\"token\":\"\"}",
                           "{\"cmd\":\"auth\"}",
                           "{\"cmd\":\"auth\",\"token\":42}"};
    for (size_t i = 0; i < PNB_ARRAY_LEN(wrong); i++) {
        pnb_ctl_session_init(&s, &fake_ops, &f, tok);
        CHECK_MSG(say(&s, wrong[i]) == PNB_CTL_CLOSE, "%s was not closed", wrong[i]);
        CHECK(strncmp(last, "{\"ok\":false", 11) == 0);
        CHECK(strstr(last, "s3cr3t") == NULL);
    }

    /* The right token, then requests work. */
    pnb_ctl_session_init(&s, &fake_ops, &f, tok);
    CHECK_INT(say(&s, ""), PNB_CTL_KEEP); /* a blank line is not a first request */
    CHECK_INT(say(&s, "{\"cmd\":\"auth\",\"token\":\"s3cr3t-t0ken\",\"id\":1}"), PNB_CTL_KEEP);
    CHECK_STR(last, "{\"ok\":true,\"id\":1}\n");
    CHECK_INT(say(&s, "{\"cmd\":\"status\"}"), PNB_CTL_KEEP);
    HAS("\"ok\":true");
    CHECK_INT(say(&s, "nonsense"), PNB_CTL_KEEP); /* after auth, bad JSON keeps it open */
    HAS("invalid JSON");
    /* A second auth with a wrong token ends the session. */
    CHECK_INT(say(&s, "{\"cmd\":\"auth\",\"token\":\"nope\"}"), PNB_CTL_CLOSE);
    CHECK_INT(s.authed, 0);
}

/* record start with its opening deferred: the session says DEFER and
 * answers nothing; the bridge's done gives the reply, with the request's
 * id, through the transport's later callback; abandoning a session that
 * waits tells the bridge to forget it. */
typedef struct later_rig {
    pnb_ctl_record_done done;
    void *done_arg;
    int starts, forgets, replies;
    char reply[512];
} later_rig;

static int later_start(void *u, const char *path, const char *avatar, int force,
                       pnb_ctl_record_done done, void *done_arg, pnb_err *err)
{
    (void)avatar;
    (void)force;
    later_rig *g = u;
    g->starts++;
    if (strcmp(path, "refused.bvh") == 0) return pnb_err_set(err, "refused at once");
    g->done = done;
    g->done_arg = done_arg;
    return 0;
}

static void later_forget(void *u, void *done_arg)
{
    later_rig *g = u;
    if (g->done_arg == done_arg) g->done = NULL;
    g->forgets++;
}

static void later_reply(void *arg, char *reply, size_t len)
{
    later_rig *g = arg;
    g->replies++;
    snprintf(g->reply, sizeof g->reply, "%.*s", (int)len, reply ? reply : "");
    free(reply);
}

static void test_session_later(void)
{
    pnb_ctl_ops ops = fake_ops;
    ops.record_start_later = later_start;
    ops.record_forget = later_forget;
    later_rig g = {0};
    pnb_ctl_session s;
    pnb_ctl_session_init(&s, &ops, &g, NULL);
    pnb_ctl_session_set_later(&s, later_reply, &g);
    const char *start = "{\"cmd\":\"record\",\"action\":\"start\",\"path\":\"a.bvh\",\"id\":\"x\"}";
    char *reply = NULL;
    size_t len = 0;
    CHECK_INT(pnb_ctl_session_line(&s, start, strlen(start), &reply, &len), PNB_CTL_DEFER);
    CHECK(reply == NULL && s.waiting && g.starts == 1 && g.done);
    g.done(g.done_arg, NULL);
    CHECK_INT(g.replies, 1);
    CHECK_STR(g.reply, "{\"ok\":true,\"id\":\"x\",\"path\":\"a.bvh\"}\n");
    CHECK(!s.waiting);
    /* A failed opening: its reason, with the id. */
    CHECK_INT(pnb_ctl_session_line(&s, start, strlen(start), &reply, &len), PNB_CTL_DEFER);
    g.done(g.done_arg, "a.json exists");
    CHECK_STR(g.reply, "{\"ok\":false,\"id\":\"x\",\"error\":\"a.json exists\"}\n");
    /* Refused at once: an ordinary reply. */
    const char *refused = "{\"cmd\":\"record\",\"action\":\"start\",\"path\":\"refused.bvh\"}";
    CHECK_INT(pnb_ctl_session_line(&s, refused, strlen(refused), &reply, &len), PNB_CTL_KEEP);
    CHECK(reply && strstr(reply, "refused at once") && !s.waiting);
    free(reply);
    /* Gone while waiting: forgotten, and no reply ever. */
    CHECK_INT(pnb_ctl_session_line(&s, start, strlen(start), &reply, &len), PNB_CTL_DEFER);
    pnb_ctl_session_abandon(&s);
    CHECK(g.forgets == 1 && g.done == NULL && !s.waiting);
    CHECK_INT(g.replies, 2);
}

int main(void)
{
    test_framing();
    test_session_later();
    test_ct_equal();
    test_session_open();
    test_session_token();
    size_t n = 0;
    char *e = pnb_ctl_error_line("too many control connections", &n);
    CHECK_STR(e, "{\"ok\":false,\"error\":\"too many control connections\"}\n");
    CHECK_INT(n, strlen(e));
    free(e);
    return check_summary("test_ctlproto");
}
