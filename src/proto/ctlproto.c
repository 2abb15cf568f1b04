/* The control channel's protocol: see src/ctlproto.h. */
#include "src/proto/ctlproto.h"

#include <stdio.h>
#include <stdlib.h>
#include <string.h>

/* ---- line framing ------------------------------------------------------ */

void pnb_ctl_lines_init(pnb_ctl_lines *l, size_t max)
{
    l->buf = NULL;
    l->len = 0;
    l->cap = 0;
    l->max = max ? max : PNB_CTL_LINE_MAX;
    l->reset = 0;
}

void pnb_ctl_lines_free(pnb_ctl_lines *l)
{
    free(l->buf);
    pnb_ctl_lines_init(l, l->max);
}

static int lines_append(pnb_ctl_lines *l, const char *data, size_t n)
{
    if (l->len + n > l->cap) {
        size_t cap = l->cap ? l->cap : 256;
        while (cap < l->len + n) cap *= 2;
        if (cap > l->max + 1) cap = l->max + 1;
        char *nb = realloc(l->buf, cap);
        if (!nb) return -1;
        l->buf = nb;
        l->cap = cap;
    }
    memcpy(l->buf + l->len, data, n);
    l->len += n;
    return 0;
}

int pnb_ctl_lines_feed(pnb_ctl_lines *l, const char *data, size_t len, size_t *consumed,
                       const char **line, size_t *line_len)
{
    if (l->reset) {
        l->len = 0;
        l->reset = 0;
    }
    *consumed = 0;
    const char *nl = len ? memchr(data, '\n', len) : NULL;
    size_t take = nl ? (size_t)(nl - data) : len;
    /* The limit counts the bytes before the newline, a CR included. */
    if (l->len + take > l->max) return PNB_CTL_LINE_TOO_LONG;
    if (!nl) {
        if (take && lines_append(l, data, take) < 0) return -1;
        *consumed = len;
        return 0;
    }
    const char *p;
    size_t n;
    if (l->len == 0) {
        /* The whole line is in this read: hand it out in place. */
        p = data;
        n = take;
    } else {
        if (take && lines_append(l, data, take) < 0) return -1;
        p = l->buf;
        n = l->len;
        l->reset = 1;
    }
    if (n && p[n - 1] == '\r') n--;
    *line = p;
    *line_len = n;
    *consumed = take + 1;
    return 1;
}

/* ---- tokens ------------------------------------------------------------ */

int pnb_ct_equal(const void *a, size_t alen, const void *b, size_t blen)
{
    static const unsigned char zero = 0;
    const volatile unsigned char *pa = a;
    /* Whether a token is set at all is public; its length is not. */
    const volatile unsigned char *pb = blen ? b : &zero;
    volatile unsigned acc = 0;
    for (size_t i = 0; i < alen; i++) {
        /* Past b's end, read b[0] and mask it: the same work for every i.
         * The lengths then differ, which the final check catches. */
        size_t inside = (size_t)0 - (size_t)(i < blen);
        unsigned char bb = (unsigned char)(pb[i & inside] & (unsigned char)inside);
        acc = acc | (unsigned)(pa[i] ^ bb);
    }
    size_t diff = (size_t)acc | (alen ^ blen);
    return diff == 0;
}

/* ---- replies ----------------------------------------------------------- */

/* Prints o as one line plus "\n" into a malloc'd buffer; frees o. */
static char *reply_line(cJSON *o, size_t *len)
{
    char *text = o ? cJSON_PrintUnformatted(o) : NULL;
    cJSON_Delete(o);
    if (!text) return NULL;
    size_t n = strlen(text);
    char *out = malloc(n + 2);
    if (out) {
        memcpy(out, text, n);
        out[n] = '\n';
        out[n + 1] = '\0';
        *len = n + 1;
    }
    cJSON_free(text);
    return out;
}

/* Length of the valid UTF-8 sequence at p (1..4), or 0 (RFC 3629: no
 * overlong forms, no surrogates, nothing above U+10FFFF). */
static size_t utf8_seq(const unsigned char *p)
{
    unsigned c = p[0];
    if (c < 0x80) return 1;
    size_t n = c >= 0xc2 && c <= 0xdf ? 2 : c >= 0xe0 && c <= 0xef ? 3
                                          : c >= 0xf0 && c <= 0xf4 ? 4 : 0;
    if (n == 0) return 0;
    for (size_t i = 1; i < n; i++)
        if ((p[i] & 0xc0) != 0x80) return 0;
    if (c == 0xe0 && p[1] < 0xa0) return 0;
    if (c == 0xed && p[1] > 0x9f) return 0;
    if (c == 0xf0 && p[1] < 0x90) return 0;
    if (c == 0xf4 && p[1] > 0x8f) return 0;
    return n;
}

/* Error messages quote what the client sent (a command name, a key, a
 * path), cut to a length that may split a character: every byte that is
 * not valid UTF-8 becomes '?', so that every reply is valid JSON text. */
static void utf8_clean(char *s)
{
    unsigned char *p = (unsigned char *)s;
    while (*p) {
        size_t n = utf8_seq(p);
        if (n == 0) {
            *p++ = '?';
            continue;
        }
        p += n;
    }
}

/* A reply object with "ok" and the request's id, if any. */
static cJSON *reply_new(int ok, const cJSON *id)
{
    cJSON *o = cJSON_CreateObject();
    if (!o) return NULL;
    if (!cJSON_AddBoolToObject(o, "ok", ok)) goto fail;
    if (id) {
        cJSON *copy = cJSON_Duplicate(id, 0);
        if (!copy) goto fail;
        if (cJSON_IsString(copy)) utf8_clean(copy->valuestring);
        cJSON_AddItemToObject(o, "id", copy);
    }
    return o;
fail:
    cJSON_Delete(o);
    return NULL;
}

static char *error_reply(const char *msg, const cJSON *id, size_t *len)
{
    char clean[PNB_ERR_MAX];
    snprintf(clean, sizeof clean, "%s", msg);
    utf8_clean(clean);
    cJSON *o = reply_new(0, id);
    if (o && !cJSON_AddStringToObject(o, "error", clean)) {
        cJSON_Delete(o);
        o = NULL;
    }
    return reply_line(o, len);
}

char *pnb_ctl_error_line(const char *msg, size_t *len)
{
    return error_reply(msg, NULL, len);
}

/* ---- requests ---------------------------------------------------------- */

typedef struct request {
    cJSON *root;
    const cJSON *id;
    const char *cmd;
    char error[256];
} request;

/* Parses and checks the envelope: one JSON object, "cmd" a string, "id" a
 * string or number.  0, or -1 with req->error. */
static int request_parse(request *req, const char *line, size_t len)
{
    memset(req, 0, sizeof *req);
    /* JSON forbids raw control bytes; cJSON would let them into strings. */
    for (size_t i = 0; i < len; i++) {
        unsigned char c = (unsigned char)line[i];
        if (c < 0x20 && c != '\t' && c != '\r') {
            snprintf(req->error, sizeof req->error, "invalid JSON: control byte at column %zu",
                     i + 1);
            return -1;
        }
    }
    const char *end = NULL;
    req->root = cJSON_ParseWithLengthOpts(line, len, &end, 0);
    if (!req->root) {
        size_t col = end && end >= line && end <= line + len ? (size_t)(end - line) + 1 : 1;
        snprintf(req->error, sizeof req->error, "invalid JSON at column %zu", col);
        return -1;
    }
    /* cJSON stops after the first value; anything but spaces after it is
     * a second value glued on, which is as invalid as the rest. */
    for (const char *p = end; p < line + len; p++) {
        if (*p != ' ' && *p != '\t' && *p != '\r') {
            snprintf(req->error, sizeof req->error, "invalid JSON at column %zu",
                     (size_t)(p - line) + 1);
            return -1;
        }
    }
    if (!cJSON_IsObject(req->root)) {
        snprintf(req->error, sizeof req->error, "a request must be a JSON object");
        return -1;
    }
    const cJSON *id = cJSON_GetObjectItemCaseSensitive(req->root, "id");
    if (id) {
        if (!cJSON_IsNumber(id) && !(cJSON_IsString(id) && strlen(id->valuestring) <= 128)) {
            snprintf(req->error, sizeof req->error,
                     "\"id\" must be a number or a string of at most 128 bytes");
            return -1;
        }
        req->id = id;
    }
    const cJSON *cmd = cJSON_GetObjectItemCaseSensitive(req->root, "cmd");
    if (!cmd) {
        snprintf(req->error, sizeof req->error, "missing \"cmd\"");
        return -1;
    }
    if (!cJSON_IsString(cmd)) {
        snprintf(req->error, sizeof req->error, "\"cmd\" must be a string");
        return -1;
    }
    req->cmd = cmd->valuestring;
    return 0;
}

/* Every key must be one the command knows ("cmd" and "id" always are):
 * a misspelt "force" must not silently mean false. */
static int check_keys(request *req, const char *const *allowed)
{
    for (const cJSON *it = req->root->child; it; it = it->next) {
        if (!it->string) continue;
        if (strcmp(it->string, "cmd") == 0 || strcmp(it->string, "id") == 0) continue;
        int ok = 0;
        for (size_t i = 0; allowed[i]; i++)
            if (strcmp(it->string, allowed[i]) == 0) ok = 1;
        if (!ok) {
            snprintf(req->error, sizeof req->error, "unknown key \"%.40s\" for \"%s\"",
                     it->string, req->cmd);
            return -1;
        }
    }
    return 0;
}

/* A string member, or NULL when absent; -1 when present and not a string. */
static int get_string(request *req, const char *key, int required, const char **out)
{
    const cJSON *v = cJSON_GetObjectItemCaseSensitive(req->root, key);
    *out = NULL;
    if (!v) {
        if (!required) return 0;
        snprintf(req->error, sizeof req->error, "missing \"%s\"", key);
        return -1;
    }
    if (!cJSON_IsString(v)) {
        snprintf(req->error, sizeof req->error, "\"%s\" must be a string", key);
        return -1;
    }
    *out = v->valuestring;
    return 0;
}

/* The bridge checks the path against record_dir too; refusing the obvious
 * escapes here as well costs nothing. */
static int path_is_plain(const char *p)
{
    if (!*p || *p == '/' || strlen(p) >= 4096) return 0;
    for (const char *seg = p; *seg;) {
        size_t n = strcspn(seg, "/");
        if (n == 2 && seg[0] == '.' && seg[1] == '.') return 0;
        seg += n;
        if (*seg == '/') seg++;
    }
    return 1;
}

static const char *const no_keys[] = {NULL};

/* {"ok":true,key:obj}; obj may be NULL (out of memory in the bridge). */
static char *ok_with(const request *req, const char *key, cJSON *obj, size_t *len)
{
    if (!obj) return error_reply("out of memory", req->id, len);
    cJSON *o = reply_new(1, req->id);
    if (!o) {
        cJSON_Delete(obj);
        return NULL;
    }
    cJSON_AddItemToObject(o, key, obj);
    return reply_line(o, len);
}

static char *started_reply(const char *path, const cJSON *id, size_t *len)
{
    cJSON *o = reply_new(1, id);
    if (o && !cJSON_AddStringToObject(o, "path", path)) {
        cJSON_Delete(o);
        o = NULL;
    }
    return reply_line(o, len);
}

static void wait_clear(pnb_ctl_session *s)
{
    cJSON_Delete(s->wait_id);
    free(s->wait_path);
    s->wait_id = NULL;
    s->wait_path = NULL;
    s->waiting = 0;
}

/* The opening of a deferred record start ended: its reply, now. */
static void record_done(void *arg, const char *why)
{
    pnb_ctl_session *s = arg;
    if (!s->waiting) return;
    size_t len = 0;
    char *out = why ? error_reply(why, s->wait_id, &len)
                    : started_reply(s->wait_path, s->wait_id, &len);
    wait_clear(s);
    s->later(s->later_arg, out, len);
}

void pnb_ctl_session_set_later(pnb_ctl_session *s, pnb_ctl_later_fn fn, void *arg)
{
    s->later = fn;
    s->later_arg = arg;
}

void pnb_ctl_session_abandon(pnb_ctl_session *s)
{
    if (s->waiting && s->ops->record_forget) s->ops->record_forget(s->user, s);
    wait_clear(s);
}

static char *do_record(pnb_ctl_session *s, request *req, size_t *len)
{
    static const char *const start_keys[] = {"action", "path", "avatar", "force", NULL};
    static const char *const stop_keys[] = {"action", NULL};
    const char *action, *path, *avatar;
    pnb_err err = {0};
    if (get_string(req, "action", 1, &action) < 0) return error_reply(req->error, req->id, len);
    if (strcmp(action, "stop") == 0) {
        if (check_keys(req, stop_keys) < 0) return error_reply(req->error, req->id, len);
        long long frames = 0;
        if (s->ops->record_stop(s->user, &frames, &err) < 0)
            return error_reply(err.msg[0] ? err.msg : "cannot stop the recording", req->id, len);
        cJSON *o = reply_new(1, req->id);
        if (o && !cJSON_AddNumberToObject(o, "frames", (double)frames)) {
            cJSON_Delete(o);
            o = NULL;
        }
        return reply_line(o, len);
    }
    if (strcmp(action, "start") != 0)
        return error_reply("\"action\" must be \"start\" or \"stop\"", req->id, len);
    if (check_keys(req, start_keys) < 0 || get_string(req, "path", 1, &path) < 0 ||
        get_string(req, "avatar", 0, &avatar) < 0)
        return error_reply(req->error, req->id, len);
    const cJSON *force = cJSON_GetObjectItemCaseSensitive(req->root, "force");
    if (force && !cJSON_IsBool(force))
        return error_reply("\"force\" must be true or false", req->id, len);
    if (!path_is_plain(path))
        return error_reply("\"path\" must be a relative path inside record_dir, without \"..\"",
                           req->id, len);
    if (s->later && s->ops->record_start_later) {
        /* The reply waits for the opening: what it needs is kept. */
        cJSON *id = req->id ? cJSON_Duplicate(req->id, 0) : NULL;
        char *p = strdup(path);
        if ((req->id && !id) || !p) {
            cJSON_Delete(id);
            free(p);
            return error_reply("out of memory", req->id, len);
        }
        if (s->ops->record_start_later(s->user, path, avatar, cJSON_IsTrue(force), record_done,
                                       s, &err) < 0) {
            cJSON_Delete(id);
            free(p);
            return error_reply(err.msg[0] ? err.msg : "cannot start the recording", req->id,
                               len);
        }
        s->waiting = 1;
        s->wait_id = id;
        s->wait_path = p;
        return NULL;
    }
    if (s->ops->record_start(s->user, path, avatar, cJSON_IsTrue(force), &err) < 0)
        return error_reply(err.msg[0] ? err.msg : "cannot start the recording", req->id, len);
    return started_reply(path, req->id, len);
}

#define CTL_MAX_ARM 16

static char *do_splice(pnb_ctl_session *s, request *req, size_t *len)
{
    static const char *const cue_keys[] = {"segment", "avatar", NULL};
    static const char *const arm_keys[] = {"segments", NULL};
    pnb_err err = {0};
    cJSON *o;
    if (req->cmd[0] == 'c') {
        const char *seg, *avatar;
        char used[64] = "";
        if (check_keys(req, cue_keys) < 0 || get_string(req, "segment", 1, &seg) < 0 ||
            get_string(req, "avatar", 0, &avatar) < 0)
            return error_reply(req->error, req->id, len);
        if (s->ops->cue(s->user, seg, avatar, used, sizeof used, &err) < 0)
            return error_reply(err.msg[0] ? err.msg : "cannot cue", req->id, len);
        o = reply_new(1, req->id);
        if (o && (!cJSON_AddStringToObject(o, "segment", seg) ||
                  !cJSON_AddStringToObject(o, "avatar", used))) {
            cJSON_Delete(o);
            o = NULL;
        }
        return reply_line(o, len);
    }
    const char *names[CTL_MAX_ARM];
    int n = 0;
    if (strcmp(req->cmd, "arm") == 0) {
        const cJSON *a = cJSON_GetObjectItemCaseSensitive(req->root, "segments");
        if (check_keys(req, arm_keys) < 0) return error_reply(req->error, req->id, len);
        if (!cJSON_IsArray(a)) return error_reply("missing \"segments\" (an array of names)",
                                                  req->id, len);
        for (const cJSON *e = a->child; e; e = e->next) {
            if (!cJSON_IsString(e))
                return error_reply("\"segments\" must hold strings", req->id, len);
            if (n == CTL_MAX_ARM)
                return error_reply("at most 16 segments can be armed", req->id, len);
            names[n++] = e->valuestring;
        }
    } else if (check_keys(req, no_keys) < 0) {
        return error_reply(req->error, req->id, len);
    }
    if (s->ops->arm(s->user, names, n, &err) < 0)
        return error_reply(err.msg[0] ? err.msg : "cannot arm", req->id, len);
    o = reply_new(1, req->id);
    if (o && n > 0) {
        cJSON *list = s->ops->armed(s->user);
        if (!list || !cJSON_AddItemToObject(o, "armed", list)) {
            cJSON_Delete(list);
            cJSON_Delete(o);
            o = NULL;
        }
    }
    return reply_line(o, len);
}

/* The kata library again: the reply says what changed, or why the new
 * library was refused (the old one then stays). */
static char *do_reload(pnb_ctl_session *s, request *req, size_t *len)
{
    if (check_keys(req, no_keys) < 0) return error_reply(req->error, req->id, len);
    if (!s->ops->reload) return error_reply("this bridge cannot reload", req->id, len);
    pnb_err err = {0};
    cJSON *what = s->ops->reload(s->user, &err);
    if (!what) return error_reply(err.msg[0] ? err.msg : "cannot reload", req->id, len);
    return ok_with(req, "reload", what, len);
}

void pnb_ctl_session_init(pnb_ctl_session *s, const pnb_ctl_ops *ops, void *user,
                          const char *token)
{
    s->ops = ops;
    s->user = user;
    s->token = token ? token : "";
    s->token_len = strlen(s->token);
    s->authed = s->token_len == 0;
    s->requests = 0;
    s->later = NULL;
    s->later_arg = NULL;
    s->waiting = 0;
    s->wait_id = NULL;
    s->wait_path = NULL;
}

static int blank(const char *line, size_t len)
{
    for (size_t i = 0; i < len; i++)
        if (line[i] != ' ' && line[i] != '\t' && line[i] != '\r') return 0;
    return 1;
}

int pnb_ctl_session_line(pnb_ctl_session *s, const char *line, size_t len, char **reply,
                         size_t *reply_len)
{
    *reply = NULL;
    *reply_len = 0;
    if (blank(line, len)) return PNB_CTL_KEEP;
    s->requests++;
    request req;
    int rc = PNB_CTL_KEEP;
    char *out = NULL;
    int parsed = request_parse(&req, line, len);
    int is_auth = parsed == 0 && strcmp(req.cmd, "auth") == 0;
    if (!s->authed && !is_auth) {
        /* Nothing is answered before the token, not even a parse error's
         * details beyond the need to authenticate. */
        out = error_reply("authentication required: the first request must be "
                          "{\"cmd\":\"auth\",\"token\":\"...\"}", parsed == 0 ? req.id : NULL,
                          reply_len);
        rc = PNB_CTL_CLOSE;
    } else if (parsed < 0) {
        out = error_reply(req.error, NULL, reply_len);
    } else if (is_auth) {
        static const char *const auth_keys[] = {"token", NULL};
        const char *tok = NULL;
        if (check_keys(&req, auth_keys) < 0 || get_string(&req, "token", 1, &tok) < 0) {
            out = error_reply(req.error, req.id, reply_len);
            if (!s->authed) rc = PNB_CTL_CLOSE;
        } else if (s->token_len == 0 ||
                   pnb_ct_equal(tok, strlen(tok), s->token, s->token_len)) {
            s->authed = 1;
            out = reply_line(reply_new(1, req.id), reply_len);
        } else {
            s->authed = 0;
            out = error_reply("authentication failed", req.id, reply_len);
            rc = PNB_CTL_CLOSE;
        }
    } else if (strcmp(req.cmd, "status") == 0 || strcmp(req.cmd, "clients") == 0 ||
               strcmp(req.cmd, "library") == 0) {
        if (check_keys(&req, no_keys) < 0)
            out = error_reply(req.error, req.id, reply_len);
        else if (req.cmd[0] == 's')
            out = ok_with(&req, "status", s->ops->status(s->user), reply_len);
        else if (req.cmd[0] == 'c')
            out = ok_with(&req, "clients", s->ops->clients(s->user), reply_len);
        else if (!s->ops->library) /* a table from before the library command */
            out = error_reply("no library here", req.id, reply_len);
        else
            out = ok_with(&req, "library", s->ops->library(s->user), reply_len);
    } else if (strcmp(req.cmd, "record") == 0) {
        out = do_record(s, &req, reply_len);
    } else if (strcmp(req.cmd, "cue") == 0 || strcmp(req.cmd, "arm") == 0 ||
               strcmp(req.cmd, "disarm") == 0) {
        out = do_splice(s, &req, reply_len);
    } else if (strcmp(req.cmd, "reload") == 0) {
        out = do_reload(s, &req, reply_len);
    } else {
        char msg[96];
        snprintf(msg, sizeof msg, "unknown command \"%.40s\"", req.cmd);
        out = error_reply(msg, req.id, reply_len);
    }
    cJSON_Delete(req.root);
    if (!out && s->waiting) return PNB_CTL_DEFER;
    if (!out) return -1;
    *reply = out;
    return rc;
}
