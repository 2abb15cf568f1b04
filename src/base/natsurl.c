/* NATS addresses and subject tokens. */
#include "src/base/natsurl.h"

#include <stdio.h>
#include <string.h>

#include "src/base/parse.h"

static int token_char(char c)
{
    return (c >= 'a' && c <= 'z') || (c >= 'A' && c <= 'Z') || (c >= '0' && c <= '9') ||
           c == '_' || c == '-';
}

int pnb_nats_url_is(const char *s)
{
    return strncmp(s, "nats://", 7) == 0 || strncmp(s, "tls://", 6) == 0;
}

/* A prefix is tokens of token_char joined by single dots. */
static int prefix_ok(const char *p)
{
    size_t run = 0;
    for (; *p; p++) {
        if (*p == '.') {
            if (run == 0) return 0;
            run = 0;
        } else if (token_char(*p)) {
            run++;
        } else {
            return 0;
        }
    }
    return run > 0;
}

int pnb_nats_url_parse(const char *key, const char *s, pnb_nats_url *u, pnb_err *err)
{
    memset(u, 0, sizeof *u);
    const char *rest;
    if (strncmp(s, "nats://", 7) == 0) {
        rest = s + 7;
    } else if (strncmp(s, "tls://", 6) == 0) {
        rest = s + 6;
        u->tls = 1;
    } else {
        return pnb_err_set(err, "%s: '%.200s' is not a NATS address (expected "
                                "nats://[USER:PASS@|TOKEN@]HOST[:PORT][/PREFIX] or tls://...)",
                           key, s);
    }
    const char *slash = strchr(rest, '/');
    size_t alen = slash ? (size_t)(slash - rest) : strlen(rest);
    char auth[PNB_HOST_MAX + 2 * PNB_NATS_CRED_MAX + 16];
    if (alen == 0) return pnb_err_set(err, "%s: '%.200s' has no host", key, s);
    if (alen >= sizeof auth) return pnb_err_set(err, "%s: address too long", key);
    memcpy(auth, rest, alen);
    auth[alen] = '\0';
    /* The credentials end at the last '@', so a password may hold one. */
    char *at = strrchr(auth, '@');
    char *hp = auth;
    if (at) {
        *at = '\0';
        char *colon = strchr(auth, ':');
        if (colon == auth || auth[0] == '\0')
            return pnb_err_set(err, "%s: credentials must be USER:PASS@ or TOKEN@ in '%.200s'",
                               key, s);
        if (colon) *colon = '\0';
        const char *secret = colon ? colon + 1 : auth;
        if (strlen(auth) >= sizeof u->user || strlen(secret) >= sizeof u->pass)
            return pnb_err_set(err, "%s: user, password or token longer than %d bytes", key,
                               PNB_NATS_CRED_MAX - 1);
        if (colon) {
            snprintf(u->user, sizeof u->user, "%s", auth);
            snprintf(u->pass, sizeof u->pass, "%s", secret);
        } else {
            snprintf(u->token, sizeof u->token, "%s", auth);
        }
        hp = at + 1;
    }
    /* HOST alone (no port) is given the default port. */
    char withport[sizeof auth + 8];
    const char *last_colon = strrchr(hp, ':');
    const char *bracket = strrchr(hp, ']');
    int has_port = last_colon && (hp[0] != '[' || (bracket && last_colon > bracket));
    if (hp[0] != '[' && last_colon && memchr(hp, ':', (size_t)(last_colon - hp)))
        has_port = 1; /* two colons without brackets: refused below */
    if (strlen(hp) + 8 >= sizeof withport) return pnb_err_set(err, "%s: host too long", key);
    if (has_port) snprintf(withport, sizeof withport, "%s", hp);
    else snprintf(withport, sizeof withport, "%s:%d", hp, PNB_NATS_DEFAULT_PORT);
    /* A bracket inside the host ("[[]") would be printed back as an
     * address that means something else, or nothing. */
    if (pnb_parse_hostport(withport, u->host, sizeof u->host, &u->port) != 0 ||
        strpbrk(u->host, "[]"))
        return pnb_err_set(err, "%s: bad host or port in '%.200s' (expected HOST:PORT, "
                                "[IPv6]:PORT, port 1 to 65535)",
                           key, s);
    const char *prefix = slash && slash[1] ? slash + 1 : PNB_NATS_DEFAULT_PREFIX;
    if (strlen(prefix) >= sizeof u->prefix)
        return pnb_err_set(err, "%s: prefix longer than %d bytes", key, PNB_NATS_PREFIX_MAX - 1);
    if (!prefix_ok(prefix))
        return pnb_err_set(err, "%s: bad prefix '%.100s' (tokens of letters, digits, '_' and "
                                "'-' joined by single dots)",
                           key, prefix);
    snprintf(u->prefix, sizeof u->prefix, "%s", prefix);
    return 0;
}

static void host_port(const pnb_nats_url *u, char *out, size_t cap)
{
    snprintf(out, cap, strchr(u->host, ':') ? "[%s]:%d" : "%s:%d", u->host, u->port);
}

void pnb_nats_url_server(const pnb_nats_url *u, char *out, size_t cap)
{
    char hp[PNB_HOST_MAX + 16];
    host_port(u, hp, sizeof hp);
    snprintf(out, cap, "%s://%s", u->tls ? "tls" : "nats", hp);
}

void pnb_nats_url_display(const pnb_nats_url *u, char *out, size_t cap)
{
    char hp[PNB_HOST_MAX + 16];
    host_port(u, hp, sizeof hp);
    snprintf(out, cap, "%s://%s%s%s/%s", u->tls ? "tls" : "nats", u->user,
             u->user[0] ? ":***@" : u->token[0] ? "***@" : "", hp, u->prefix);
}

size_t pnb_nats_token(const char *name, char *out, size_t cap)
{
    size_t n = 0;
    size_t max = cap < PNB_NATS_TOKEN_MAX ? cap : PNB_NATS_TOKEN_MAX;
    for (; name[n] && n + 1 < max; n++) out[n] = token_char(name[n]) ? name[n] : '_';
    if (n == 0) out[n++] = '_';
    out[n] = '\0';
    return n;
}
