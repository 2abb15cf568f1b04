/* The console's /api/ step, part of targets.c, which #includes this file
 * before its table of targets (as it does targets_ws.c); it uses
 * targets.c's FUZZ_CHECK, the chunker, the control ops and
 * ctl_check_reply.  Not a translation unit of its own.
 *
 * The input is an HTTP request as net/http.c reads it: the head parsed in
 * chunks by pnb_httpreq, the body the Content-Length bytes after it.  A
 * request under /api/ goes through pnb_api_route and pnb_api_command
 * (src/proto/apireq.h), and a line they make through the control
 * channel's framing and session, as net/http.c runs it.
 */
#include "src/proto/apireq.h"

#define API_BODY_MAX 16384 /* net/http.h's NET_HTTP_BODY_MAX */

/* cJSON's compact text of item, for comparing two parses (objects may
 * repeat a key, which cJSON_Compare does not allow for). */
static int api_same_json(const cJSON *a, const cJSON *b)
{
    char *pa = cJSON_PrintUnformatted(a), *pb = cJSON_PrintUnformatted(b);
    FUZZ_CHECK(pa != NULL && pb != NULL);
    int same = strcmp(pa, pb) == 0;
    cJSON_free(pa);
    cJSON_free(pb);
    return same;
}

/* The line is one JSON object: the body's members, in order and the same,
 * then "cmd": name, and no other "cmd". */
static void api_check_line(const char *line, const char *name, const char *body, size_t len)
{
    FUZZ_CHECK(strchr(line, '\n') == NULL && strchr(line, '\r') == NULL);
    cJSON *l = cJSON_Parse(line);
    FUZZ_CHECK(cJSON_IsObject(l));
    cJSON *b = len ? cJSON_ParseWithLength(body, len) : cJSON_CreateObject();
    FUZZ_CHECK(cJSON_IsObject(b));
    const cJSON *li = l->child;
    for (const cJSON *bi = b->child; bi; bi = bi->next, li = li->next) {
        FUZZ_CHECK(li != NULL && li->string && bi->string);
        FUZZ_CHECK(strcmp(li->string, bi->string) == 0 && strcmp(li->string, "cmd") != 0);
        FUZZ_CHECK(api_same_json(li, bi));
    }
    FUZZ_CHECK(li != NULL && li->next == NULL && strcmp(li->string, "cmd") == 0);
    FUZZ_CHECK(cJSON_IsString(li) && strcmp(li->valuestring, name) == 0);
    cJSON_Delete(b);
    cJSON_Delete(l);
}

/* The line through the control channel as net/http.c runs it: framed as
 * one line, then one reply from an authenticated session. */
static void api_run_line(const char *line, int library)
{
    size_t n = strlen(line);
    char *framed = malloc(n + 1);
    FUZZ_CHECK(framed != NULL);
    memcpy(framed, line, n);
    framed[n] = '\n';
    pnb_ctl_lines fl;
    pnb_ctl_lines_init(&fl, 0);
    size_t used = 0, got_len = 0;
    const char *got = NULL;
    FUZZ_CHECK(pnb_ctl_lines_feed(&fl, framed, n + 1, &used, &got, &got_len) == 1);
    FUZZ_CHECK(used == n + 1 && got_len == n && memcmp(got, line, n) == 0);
    int recording = 0;
    pnb_ctl_session sess;
    pnb_ctl_session_init(&sess, library ? &ctl_ops_library : &ctl_ops, &recording, "");
    char *reply = NULL;
    size_t reply_len = 0;
    int r = pnb_ctl_session_line(&sess, got, got_len, &reply, &reply_len);
    FUZZ_CHECK(r == PNB_CTL_KEEP && reply != NULL);
    ctl_check_reply(reply, reply_len, got, got_len);
    free(reply);
    pnb_ctl_lines_free(&fl);
    free(framed);
}

int fuzz_api(const uint8_t *data, size_t size)
{
    if (size < 2) return 0;
    uint8_t o = data[0];
    fuzz_chunker ch = {data[1]};
    const char *s = (const char *)data + 2;
    size_t n = size - 2;

    pnb_httpreq *r = malloc(sizeof *r);
    FUZZ_CHECK(r != NULL);
    pnb_httpreq_init(r, 0);
    pnb_http_result res = PNB_HTTP_NEED_MORE;
    size_t at = 0;
    while (at < n && res == PNB_HTTP_NEED_MORE) {
        size_t used = 0;
        res = pnb_httpreq_feed(r, s + at, fuzz_next_chunk(&ch, n - at), &used);
        at += used;
    }
    if (res != PNB_HTTP_COMPLETE || strncmp(r->path, "/api/", 5) != 0) {
        free(r);
        return 0;
    }
    const char *name = r->path + 5;
    pnb_api_answer a;
    int routed = pnb_api_route(r->method, name, &a);
    FUZZ_CHECK(routed == 0 || routed == -1);
    if (routed != 0) {
        FUZZ_CHECK(a.why != NULL && (a.status == 404 || a.status == 405));
        FUZZ_CHECK((a.status == 404) == (!pnb_api_name_ok(name) || strcmp(name, "auth") == 0));
        FUZZ_CHECK((a.status == 405) == (a.allow != NULL));
        free(r);
        return 0;
    }
    FUZZ_CHECK(a.status == 0 && pnb_api_name_ok(name) && strcmp(name, "auth") != 0);

    /* The body: Content-Length bytes, as far as the input holds them. */
    size_t len = 0;
    const char *cl = pnb_httpreq_header(r, "content-length");
    if (strcmp(r->method, "POST") == 0 && cl && pnb_httpreq_has_body(r) > 0) {
        unsigned long long want = strtoull(cl, NULL, 10);
        if (want > API_BODY_MAX) {
            free(r);
            return 0;
        }
        len = (size_t)want < n - at ? (size_t)want : n - at;
    }
    const char *body = s + at;
    const char *ctype = pnb_httpreq_header(r, "content-type");
    char *line = pnb_api_command(name, ctype, body, len, &a);
    if (!line) {
        FUZZ_CHECK(a.why != NULL && (a.status == 400 || a.status == 415 || a.status == 500));
        FUZZ_CHECK((a.status == 415) == (len && !pnb_api_is_json(ctype)));
    } else {
        FUZZ_CHECK(a.status == 0 && (!len || pnb_api_is_json(ctype)));
        api_check_line(line, name, body, len);
        api_run_line(line, (o & 1u) != 0);
        cJSON_free(line);
    }
    free(r);
    return 0;
}
