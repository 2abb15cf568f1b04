/* /api/NAME into a control request: see src/proto/apireq.h. */
#include "src/proto/apireq.h"

#include <cjson/cJSON.h>
#include <string.h>
#include <strings.h>

static int fail(pnb_api_answer *a, int status, const char *why, const char *allow)
{
    a->status = status;
    a->why = why;
    a->allow = allow;
    return -1;
}

int pnb_api_name_ok(const char *name)
{
    size_t n = strspn(name, "abcdefghijklmnopqrstuvwxyz_");
    return n > 0 && n < 32 && name[n] == '\0';
}

int pnb_api_is_json(const char *ctype)
{
    if (!ctype || strncasecmp(ctype, "application/json", 16) != 0) return 0;
    return ctype[16] == '\0' || ctype[16] == ';' || ctype[16] == ' ';
}

int pnb_api_route(const char *method, const char *name, pnb_api_answer *a)
{
    *a = (pnb_api_answer){0};
    if (!pnb_api_name_ok(name) || strcmp(name, "auth") == 0)
        return fail(a, 404, "no such command", NULL);
    int post = strcmp(method, "POST") == 0;
    int get = strcmp(method, "GET") == 0 || strcmp(method, "HEAD") == 0;
    int readable = strcmp(name, "library") == 0;
    if (!post && !(get && readable))
        return readable ? fail(a, 405, "use GET or POST", "Allow: GET, HEAD, POST\r\n")
                        : fail(a, 405, "use POST", "Allow: POST\r\n");
    return 0;
}

char *pnb_api_command(const char *name, const char *ctype, const char *body, size_t len,
                      pnb_api_answer *a)
{
    *a = (pnb_api_answer){0};
    if (len && !pnb_api_is_json(ctype)) {
        fail(a, 415, "the body must be application/json", NULL);
        return NULL;
    }
    cJSON *o = NULL;
    const char *end = NULL;
    if (len == 0) o = cJSON_CreateObject();
    else o = cJSON_ParseWithLengthOpts(body, len, &end, 0);
    /* Only whitespace may follow the object. */
    for (const char *p = end; o && p && p < body + len; p++) {
        if (*p != ' ' && *p != '\t' && *p != '\r' && *p != '\n') {
            cJSON_Delete(o);
            o = NULL;
        }
    }
    if (!cJSON_IsObject(o)) {
        cJSON_Delete(o);
        fail(a, 400, "the body must be one JSON object", NULL);
        return NULL;
    }
    if (cJSON_GetObjectItemCaseSensitive(o, "cmd")) {
        cJSON_Delete(o);
        fail(a, 400, "\"cmd\" is the path's: /api/NAME", NULL);
        return NULL;
    }
    char *line = cJSON_AddStringToObject(o, "cmd", name) ? cJSON_PrintUnformatted(o) : NULL;
    cJSON_Delete(o);
    if (!line) fail(a, 500, "out of memory", NULL);
    return line;
}
