/* The daemon's settings: defaults, JSON file, overrides, validation. */
#include "src/base/config.h"

#include <arpa/inet.h>
#include <cjson/cJSON.h>
#include <ctype.h>
#include <errno.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>

#include "src/base/natsurl.h"
#include "src/base/parse.h"

static void set_endpoint(pnb_endpoint *e, const char *host, int port)
{
    e->enabled = 1;
    snprintf(e->host, sizeof e->host, "%s", host);
    e->port = port;
}

void pnb_config_defaults(pnb_config *c)
{
    memset(c, 0, sizeof *c);
    set_endpoint(&c->upstream, "127.0.0.1", 7001);
    c->nlisten = 2;
    c->listen[0] = (pnb_listen){PNB_LISTEN_TEXT, "0.0.0.0", 7002};
    c->listen[1] = (pnb_listen){PNB_LISTEN_BINARY, "0.0.0.0", 7003};
    set_endpoint(&c->control, "127.0.0.1", 7010);
    set_endpoint(&c->http, "127.0.0.1", 7080);
    c->ring_seconds = 10.0;
    c->log_level = PNB_LOG_WARN;
    c->max_clients = 1024;
    c->control_auth_ms = 3000;
    c->control_max_per_ip = 16;
    c->http_head_ms = 5000;
    c->http_max_per_ip = 32;
    c->max_clients_per_ip = 256;
    snprintf(c->record_dir, sizeof c->record_dir, ".");
    c->gap_ms = 500.0;
    c->blend_ms = 500.0;
    c->hold_ms = 1000.0;
    c->osc_datagram = PNB_OSC_DATAGRAM_DEFAULT;
    c->avatar_expire_ms = 5000.0;
    c->avatar_new_per_s = 8;
    c->connector_nice = 0;
}

static int segment_name_ok(const char *s)
{
    size_t n = strlen(s);
    if (n < 1 || n >= PNB_SEGMENT_NAME_MAX) return 0;
    for (size_t i = 0; i < n; i++)
        if (!(islower((unsigned char)s[i]) || isdigit((unsigned char)s[i]) || s[i] == '-' ||
              s[i] == '_'))
            return 0;
    return 1;
}

/* "AT:SEGMENT" or "AT:SEGMENT@AVATAR", AT in seconds. */
static int parse_cue_at(pnb_config *c, const char *v, pnb_err *err)
{
    if (c->nschedule >= PNB_CONFIG_MAX_SCHEDULE)
        return pnb_err_set(err, "schedule: at most %d cues", PNB_CONFIG_MAX_SCHEDULE);
    const char *colon = strchr(v, ':');
    char num[64], seg[PNB_SEGMENT_NAME_MAX + 1] = "", av[PNB_SEGMENT_NAME_MAX + 1] = "";
    double at;
    if (!colon || (size_t)(colon - v) >= sizeof num) goto bad;
    memcpy(num, v, (size_t)(colon - v));
    num[colon - v] = 0;
    if (pnb_parse_double(num, 0.0, 86400.0, &at) != 0) goto bad;
    const char *atsign = strchr(colon + 1, '@');
    size_t sl = atsign ? (size_t)(atsign - colon - 1) : strlen(colon + 1);
    if (sl >= sizeof seg) goto bad;
    memcpy(seg, colon + 1, sl);
    seg[sl] = 0;
    if (!segment_name_ok(seg)) goto bad;
    if (atsign) {
        if (strlen(atsign + 1) < 1 || strlen(atsign + 1) >= PNB_SEGMENT_NAME_MAX) goto bad;
        snprintf(av, sizeof av, "%s", atsign + 1);
    }
    pnb_cue_at *q = &c->schedule[c->nschedule++];
    q->at_s = at;
    snprintf(q->segment, sizeof q->segment, "%s", seg);
    snprintf(q->avatar, sizeof q->avatar, "%s", av);
    return 0;
bad:
    return pnb_err_set(err, "schedule: bad cue '%s' (expected SECONDS:SEGMENT or "
                            "SECONDS:SEGMENT@AVATAR)", v);
}

/* A host is an IPv4 or IPv6 literal or a DNS name. */
static int host_ok(const char *h)
{
    unsigned char buf[16];
    if (inet_pton(AF_INET, h, buf) == 1 || inet_pton(AF_INET6, h, buf) == 1) return 1;
    size_t n = strlen(h);
    if (n == 0 || n > 253 || h[0] == '-' || h[0] == '.') return 0;
    int all_digits_dots = 1;
    for (size_t i = 0; i < n; i++) {
        unsigned char ch = (unsigned char)h[i];
        if (!(isalnum(ch) || ch == '-' || ch == '.')) return 0;
        if (!(isdigit(ch) || ch == '.')) all_digits_dots = 0;
    }
    /* "300.1.2.3" looks like an address but is not one. */
    return !all_digits_dots;
}

int pnb_host_is_loopback(const char *host)
{
    unsigned char a[16];
    if (strcmp(host, "localhost") == 0) return 1;
    if (inet_pton(AF_INET, host, a) == 1) return a[0] == 127;
    if (inet_pton(AF_INET6, host, a) == 1) {
        static const unsigned char lo[16] = {0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 1};
        return memcmp(a, lo, 16) == 0;
    }
    return 0;
}

static int parse_endpoint(const char *key, const char *v, int allow_off, pnb_endpoint *out,
                          pnb_err *err)
{
    if (allow_off && strcmp(v, "off") == 0) {
        out->enabled = 0;
        return 0;
    }
    char host[PNB_HOST_MAX];
    int port;
    if (pnb_parse_hostport(v, host, sizeof host, &port) != 0 || !host_ok(host))
        return pnb_err_set(err, "%s: bad address '%s' (expected HOST:PORT%s)", key, v,
                           allow_off ? " or off" : "");
    set_endpoint(out, host, port);
    return 0;
}

static int parse_listen(pnb_config *c, const char *v, pnb_err *err)
{
    if (strcmp(v, "off") == 0) {
        c->nlisten = 0;
        c->listen_set = 1;
        return 0;
    }
    pnb_listen_kind kind;
    const char *rest;
    if (strncmp(v, "text:", 5) == 0) {
        kind = PNB_LISTEN_TEXT;
        rest = v + 5;
    } else if (strncmp(v, "binary:", 7) == 0) {
        kind = PNB_LISTEN_BINARY;
        rest = v + 7;
    } else {
        return pnb_err_set(err, "listen: bad value '%s' (expected text:HOST:PORT, "
                                "binary:HOST:PORT or off)", v);
    }
    pnb_endpoint e;
    if (parse_endpoint("listen", rest, 0, &e, err) != 0) return -1;
    if (!c->listen_set) {
        c->nlisten = 0;
        c->listen_set = 1;
    }
    if (c->nlisten >= PNB_CONFIG_MAX_LISTEN)
        return pnb_err_set(err, "listen: at most %d listeners", PNB_CONFIG_MAX_LISTEN);
    pnb_listen *l = &c->listen[c->nlisten++];
    l->kind = kind;
    snprintf(l->host, sizeof l->host, "%s", e.host);
    l->port = e.port;
    return 0;
}

/* "udp:HOST:PORT[:binary|text]", text when no kind is given. */
static int parse_send(pnb_config *c, const char *v, pnb_err *err)
{
    if (strncmp(v, "udp:", 4) != 0)
        return pnb_err_set(err, "send: bad destination '%s' (expected udp:HOST:PORT[:binary|text])",
                           v);
    char hp[PNB_HOST_MAX + 16];
    snprintf(hp, sizeof hp, "%s", v + 4);
    pnb_listen_kind kind = PNB_LISTEN_TEXT;
    size_t n = strlen(hp);
    if (n > 7 && strcmp(hp + n - 7, ":binary") == 0) {
        kind = PNB_LISTEN_BINARY;
        hp[n - 7] = '\0';
    } else if (n > 5 && strcmp(hp + n - 5, ":text") == 0) {
        hp[n - 5] = '\0';
    }
    pnb_endpoint e;
    if (parse_endpoint("send", hp, 0, &e, err) != 0) return -1;
    if (c->nsend >= PNB_CONFIG_MAX_SEND)
        return pnb_err_set(err, "send: at most %d destinations", PNB_CONFIG_MAX_SEND);
    pnb_listen *d = &c->send[c->nsend++];
    d->kind = kind;
    snprintf(d->host, sizeof d->host, "%s", e.host);
    d->port = e.port;
    return 0;
}

/* The OSC keys: "osc" appends a destination, the others set its options. */
static int set_osc(pnb_config *c, const char *key, const char *v, pnb_err *err)
{
    double hz = -1;
    if (strcmp(key, "osc") == 0) {
        if (c->nosc >= PNB_CONFIG_MAX_OSC)
            return pnb_err_set(err, "osc: at most %d destinations", PNB_CONFIG_MAX_OSC);
        char hp[PNB_HOST_MAX + 32];
        snprintf(hp, sizeof hp, "%s", v);
        char *at = strrchr(hp, '@');
        if (at) {
            *at = '\0';
            if (pnb_parse_double(at + 1, 0.0, 1000.0, &hz) != 0)
                return pnb_err_set(err, "osc: bad rate in '%s' (HOST:PORT@HZ, 0 to 1000 Hz)", v);
        }
        if (parse_endpoint(key, hp, 0, &c->osc[c->nosc], err) != 0) return -1;
        c->osc_dest_rate[c->nosc++] = hz;
        return 0;
    }
    if (strcmp(key, "osc_rate") == 0) {
        if (pnb_parse_double(v, 0.0, 1000.0, &hz) != 0)
            return pnb_err_set(err, "osc_rate: bad value '%s' (0 to 1000 Hz, 0 for no cap)", v);
        c->osc_rate = hz;
        return 0;
    }
    if (strcmp(key, "osc_format") == 0) {
        if (strcmp(v, "euler") == 0) c->osc_quat = 0;
        else if (strcmp(v, "quat") == 0) c->osc_quat = 1;
        else return pnb_err_set(err, "osc_format: bad value '%s' (euler or quat)", v);
        return 0;
    }
    long n;
    if (pnb_parse_int(v, 512, 65507, &n) != 0)
        return pnb_err_set(err, "osc_datagram: bad value '%s' (512 to 65507 bytes)", v);
    c->osc_datagram = (int)n;
    return 0;
}

/* The admission keys: whole numbers in a range, 0 turning each off. */
static int *admission_key(pnb_config *c, const char *key, long *hi)
{
    static const struct {
        const char *key;
        size_t off;
        long hi;
    } keys[] = {
        {"control_auth_ms", offsetof(pnb_config, control_auth_ms), 600000},
        {"control_max_per_ip", offsetof(pnb_config, control_max_per_ip), 100000},
        {"http_head_ms", offsetof(pnb_config, http_head_ms), 600000},
        {"http_max_per_ip", offsetof(pnb_config, http_max_per_ip), 100000},
        {"max_clients_per_ip", offsetof(pnb_config, max_clients_per_ip), 100000},
    };
    for (size_t i = 0; i < PNB_ARRAY_LEN(keys); i++)
        if (strcmp(key, keys[i].key) == 0) {
            *hi = keys[i].hi;
            return (int *)(void *)((char *)c + keys[i].off);
        }
    return NULL;
}

/* The token from a file (its first line, trailing blanks and line break
 * cut), so that it is never on a command line.  The file's permissions are
 * kept for the caller's warning. */
static int read_token_file(pnb_config *c, const char *path, pnb_err *err)
{
    FILE *f = fopen(path, "r");
    if (!f)
        return pnb_err_code(err, PNB_E_IO, "control_token_file: cannot open %s: %s", path,
                            strerror(errno));
    struct stat st;
    int shared = fstat(fileno(f), &st) == 0 && (st.st_mode & (S_IRGRP | S_IROTH)) != 0;
    char buf[PNB_TOKEN_MAX + 2];
    size_t n = fread(buf, 1, sizeof buf - 1, f);
    int bad = ferror(f);
    fclose(f);
    if (bad) return pnb_err_code(err, PNB_E_IO, "control_token_file: cannot read %s", path);
    buf[n] = '\0';
    buf[strcspn(buf, "\r\n")] = '\0';
    n = strlen(buf);
    while (n > 0 && (buf[n - 1] == ' ' || buf[n - 1] == '\t')) buf[--n] = '\0';
    if (n == 0) return pnb_err_set(err, "control_token_file: %s holds no token", path);
    if (n >= sizeof c->control_token)
        return pnb_err_set(err, "control_token_file: the token in %s is longer than %d bytes",
                           path, PNB_TOKEN_MAX - 1);
    if (strlen(path) >= sizeof c->control_token_file)
        return pnb_err_set(err, "control_token_file: path too long");
    memcpy(c->control_token, buf, n + 1);
    snprintf(c->control_token_file, sizeof c->control_token_file, "%s", path);
    c->control_token_file_shared = shared;
    return 0;
}

static const char *level_names[] = {"error", "warn", "info", "debug"};

const char *pnb_log_level_name(pnb_log_level l)
{
    return (unsigned)l < PNB_ARRAY_LEN(level_names) ? level_names[l] : "?";
}

/* "upstream" "nats://...": the server goes into upstream (for messages and
 * /status), the whole address into upstream_url. */
static int set_nats_upstream(pnb_config *c, const char *v, pnb_err *err)
{
    pnb_nats_url u;
    if (strlen(v) >= sizeof c->upstream_url) return pnb_err_set(err, "upstream: address too long");
    if (pnb_nats_url_parse("upstream", v, &u, err) != 0) return -1;
    c->upstream_udp = 0;
    c->upstream_nats = 1;
    snprintf(c->upstream_url, sizeof c->upstream_url, "%s", v);
    set_endpoint(&c->upstream, u.host, u.port);
    return 0;
}

/* "publish" (a NATS address, or "off") and "nats_creds" (a file). */
static int set_nats_key(pnb_config *c, const char *key, const char *v, pnb_err *err)
{
    int publish = strcmp(key, "publish") == 0;
    char *dst = publish ? c->publish : c->nats_creds;
    size_t cap = publish ? sizeof c->publish : sizeof c->nats_creds;
    if (strcmp(v, "off") == 0 || !*v) {
        dst[0] = '\0';
        return 0;
    }
    if (strlen(v) >= cap) return pnb_err_set(err, "%s: too long", key);
    pnb_nats_url u;
    if (publish && pnb_nats_url_parse(key, v, &u, err) != 0) return -1;
    snprintf(dst, cap, "%s", v);
    return 0;
}

int pnb_config_set(pnb_config *c, const char *key, const char *v, pnb_err *err)
{
    if (strcmp(key, "upstream") == 0 && pnb_nats_url_is(v)) return set_nats_upstream(c, v, err);
    if (strcmp(key, "publish") == 0 || strcmp(key, "nats_creds") == 0)
        return set_nats_key(c, key, v, err);
    if (strcmp(key, "upstream") == 0) {
        c->upstream_nats = 0;
        c->upstream_url[0] = '\0';
        c->upstream_udp = strncmp(v, "udp://", 6) == 0;
        return parse_endpoint(key, c->upstream_udp ? v + 6 : v, 0, &c->upstream, err);
    }
    if (strcmp(key, "send") == 0) return parse_send(c, v, err);
    if (strcmp(key, "osc") == 0 || strcmp(key, "osc_rate") == 0 ||
        strcmp(key, "osc_format") == 0 || strcmp(key, "osc_datagram") == 0)
        return set_osc(c, key, v, err);
    if (strcmp(key, "control") == 0) return parse_endpoint(key, v, 1, &c->control, err);
    if (strcmp(key, "http") == 0) return parse_endpoint(key, v, 1, &c->http, err);
    if (strcmp(key, "listen") == 0) return parse_listen(c, v, err);
    if (strcmp(key, "http_allow_host") == 0) {
        if (!host_ok(v) || strchr(v, '/'))
            return pnb_err_set(err, "http_allow_host: bad host name '%s'", v);
        if (c->nallow_host >= PNB_CONFIG_MAX_ALLOW_HOST)
            return pnb_err_set(err, "http_allow_host: at most %d names", PNB_CONFIG_MAX_ALLOW_HOST);
        snprintf(c->allow_host[c->nallow_host++], sizeof c->allow_host[0], "%s", v);
        return 0;
    }
    if (strcmp(key, "control_token") == 0) {
        size_t n = strlen(v);
        if (n >= sizeof c->control_token)
            return pnb_err_set(err, "control_token: longer than %d bytes", PNB_TOKEN_MAX - 1);
        memcpy(c->control_token, v, n + 1);
        c->control_token_file[0] = '\0';
        return 0;
    }
    if (strcmp(key, "control_token_file") == 0) return read_token_file(c, v, err);
    long top = 0;
    int *adm = admission_key(c, key, &top);
    if (adm) {
        long n;
        if (pnb_parse_int(v, 0, top, &n) != 0)
            return pnb_err_code(err, PNB_E_RANGE, "%s: bad value '%s' (0 to %ld; 0 is no limit)",
                                key, v, top);
        *adm = (int)n;
        return 0;
    }
    if (strcmp(key, "ring_seconds") == 0) {
        double s;
        if (pnb_parse_double(v, 0.5, 600.0, &s) != 0)
            return pnb_err_set(err, "ring_seconds: bad value '%s' (0.5 to 600)", v);
        c->ring_seconds = s;
        return 0;
    }
    if (strcmp(key, "max_clients") == 0) {
        long n;
        if (pnb_parse_int(v, 1, 100000, &n) != 0)
            return pnb_err_set(err, "max_clients: bad value '%s' (1 to 100000)", v);
        c->max_clients = (int)n;
        return 0;
    }
    if (strcmp(key, "log_level") == 0) {
        for (size_t i = 0; i < PNB_ARRAY_LEN(level_names); i++)
            if (strcmp(v, level_names[i]) == 0) {
                c->log_level = (pnb_log_level)i;
                return 0;
            }
        return pnb_err_set(err, "log_level: bad value '%s' (error, warn, info or debug)", v);
    }
    if (strcmp(key, "record_dir") == 0) {
        size_t n = strlen(v);
        if (n == 0 || n >= sizeof c->record_dir)
            return pnb_err_set(err, "record_dir: bad path");
        memcpy(c->record_dir, v, n + 1);
        return 0;
    }
    if (strcmp(key, "model") == 0 || strcmp(key, "library") == 0) {
        char *dst = key[0] == 'm' ? c->model : c->library;
        size_t n = strlen(v);
        if (n == 0 || n >= PNB_PATH_MAX) return pnb_err_set(err, "%s: bad path", key);
        memcpy(dst, v, n + 1);
        return 0;
    }
    if (strcmp(key, "gap_ms") == 0 || strcmp(key, "blend_ms") == 0) {
        double ms;
        double hi = key[0] == 'g' ? 1000.0 : 2000.0;
        if (pnb_parse_double(v, 20.0, hi, &ms) != 0)
            return pnb_err_set(err, "%s: bad value '%s' (20 to %.0f)", key, v, hi);
        *(key[0] == 'g' ? &c->gap_ms : &c->blend_ms) = ms;
        return 0;
    }
    if (strcmp(key, "lookahead_ms") == 0) {
        double ms;
        if (pnb_parse_double(v, 0.0, 2000.0, &ms) != 0)
            return pnb_err_set(err, "lookahead_ms: bad value '%s' (0 to 2000)", v);
        c->lookahead_ms = ms;
        return 0;
    }
    if (strcmp(key, "hold_ms") == 0) {
        double ms;
        if (pnb_parse_double(v, 0.0, 60000.0, &ms) != 0)
            return pnb_err_code(err, PNB_E_RANGE, "hold_ms: bad value '%s' (0 to 60000)", v);
        c->hold_ms = ms;
        return 0;
    }
    if (strcmp(key, "avatar_expire_ms") == 0) {
        double ms;
        if (pnb_parse_double(v, 0.0, 3600000.0, &ms) != 0)
            return pnb_err_code(err, PNB_E_RANGE,
                                "avatar_expire_ms: bad value '%s' (0 to 3600000, 0 never)", v);
        c->avatar_expire_ms = ms;
        return 0;
    }
    if (strcmp(key, "avatar_new_per_s") == 0) {
        double n;
        if (pnb_parse_double(v, 0.0, 1000.0, &n) != 0 || n != (double)(int)n)
            return pnb_err_code(err, PNB_E_RANGE,
                                "avatar_new_per_s: bad value '%s' (0 to 1000, 0 no cap)", v);
        c->avatar_new_per_s = (int)n;
        return 0;
    }
    if (strcmp(key, "connector_nice") == 0) {
        double n;
        if (pnb_parse_double(v, -20.0, 0.0, &n) != 0 || n != (double)(int)n)
            return pnb_err_code(err, PNB_E_RANGE,
                                "connector_nice: bad value '%s' (an integer, -20 to 0)", v);
        c->connector_nice = (int)n;
        return 0;
    }
    if (strcmp(key, "transition_start") == 0) {
        if (strcmp(v, "ready") == 0) c->start_on_tick = 0;
        else if (strcmp(v, "tick") == 0) c->start_on_tick = 1;
        else return pnb_err_set(err, "transition_start: bad value '%s' (ready or tick)", v);
        return 0;
    }
    if (strcmp(key, "mirror") == 0 || strcmp(key, "reverse") == 0) {
        int *m = strcmp(key, "mirror") == 0 ? &c->mirror : &c->reverse;
        if (strcmp(v, "auto") == 0) *m = PNB_AVG_AUTO;
        else if (strcmp(v, "on") == 0) *m = PNB_AVG_ON;
        else if (strcmp(v, "off") == 0) *m = PNB_AVG_OFF;
        else return pnb_err_set(err, "%s: bad value '%s' (auto, on or off)", key, v);
        return 0;
    }
    if (strcmp(key, "gate") == 0) {
        if (strcmp(v, "on") == 0) c->gate_off = 0;
        else if (strcmp(v, "off") == 0) c->gate_off = 1;
        else return pnb_err_set(err, "gate: bad value '%s' (on or off)", v);
        return 0;
    }
    if (strcmp(key, "arm") == 0) {
        if (!segment_name_ok(v)) return pnb_err_set(err, "arm: bad segment name '%s'", v);
        if (c->narm >= PNB_CONFIG_MAX_ARM)
            return pnb_err_set(err, "arm: at most %d segments", PNB_CONFIG_MAX_ARM);
        snprintf(c->arm[c->narm++], PNB_SEGMENT_NAME_MAX, "%s", v);
        return 0;
    }
    if (strcmp(key, "schedule") == 0) return parse_cue_at(c, v, err);
    if (strcmp(key, "schedule_repeat") == 0) {
        double s;
        if (pnb_parse_double(v, 0.0, 86400.0, &s) != 0)
            return pnb_err_set(err, "schedule_repeat: bad value '%s' (0 to 86400 seconds)", v);
        c->schedule_repeat_s = s;
        return 0;
    }
    return pnb_err_set(err, "unknown setting '%s'", key);
}

/* Keys whose JSON value is a number; the rest are strings (listen is an
 * array of strings or "off"). */
static int is_number_key(const char *k)
{
    return strcmp(k, "ring_seconds") == 0 || strcmp(k, "max_clients") == 0 ||
           strcmp(k, "gap_ms") == 0 || strcmp(k, "blend_ms") == 0 ||
           strcmp(k, "lookahead_ms") == 0 || strcmp(k, "hold_ms") == 0 ||
           strcmp(k, "avatar_expire_ms") == 0 || strcmp(k, "avatar_new_per_s") == 0 ||
           strcmp(k, "connector_nice") == 0 ||
           strcmp(k, "schedule_repeat") == 0 || strcmp(k, "osc_rate") == 0 ||
           strcmp(k, "osc_datagram") == 0 || strcmp(k, "control_auth_ms") == 0 ||
           strcmp(k, "control_max_per_ip") == 0 || strcmp(k, "http_head_ms") == 0 ||
           strcmp(k, "http_max_per_ip") == 0 || strcmp(k, "max_clients_per_ip") == 0;
}

static int is_known_key(const char *k)
{
    static const char *keys[] = {"upstream", "listen", "control", "control_token", "http",
                                 "ring_seconds", "log_level", "max_clients", "record_dir",
                                 "control_token_set", "model", "library", "gap_ms",
                                 "blend_ms", "lookahead_ms", "hold_ms", "avatar_expire_ms",
                                 "avatar_new_per_s", "connector_nice", "transition_start", "mirror", "reverse",
                                 "gate", "arm", "send", "schedule", "schedule_repeat", "osc",
                                 "osc_rate", "osc_format", "osc_datagram", "http_allow_host",
                                 "publish", "nats_creds", "control_token_file", "control_auth_ms",
                                 "control_max_per_ip", "http_head_ms", "http_max_per_ip",
                                 "max_clients_per_ip"};
    for (size_t i = 0; i < PNB_ARRAY_LEN(keys); i++)
        if (strcmp(k, keys[i]) == 0) return 1;
    return 0;
}

int pnb_config_parse_json(pnb_config *c, const char *text, size_t len, const char *name,
                          pnb_err *err)
{
    cJSON *root = cJSON_ParseWithLength(text, len);
    if (!root) {
        const char *at = cJSON_GetErrorPtr();
        long off = at && at >= text && at <= text + len ? (long)(at - text) : -1;
        return pnb_err_set(err, "%s: invalid JSON%s%ld", name, off >= 0 ? " near byte " : "",
                           off >= 0 ? off : 0L);
    }
    int rc = 0;
    if (!cJSON_IsObject(root)) {
        rc = pnb_err_set(err, "%s: the configuration must be a JSON object", name);
        goto done;
    }
    for (const cJSON *it = root->child; it; it = it->next) {
        const char *k = it->string;
        char buf[64];
        if (!is_known_key(k)) {
            rc = pnb_err_set(err, "%s: unknown key '%s'", name, k);
            goto done;
        }
        if (strcmp(k, "control_token_set") == 0) {
            /* Printed by --print-config in place of the secret; a file made
             * from that output carries it, and it sets nothing. */
            if (!cJSON_IsBool(it)) {
                rc = pnb_err_set(err, "%s: control_token_set: expected true or false", name);
                goto done;
            }
            continue;
        }
        if (strcmp(k, "arm") == 0 || strcmp(k, "schedule") == 0) {
            if (!cJSON_IsArray(it)) {
                rc = pnb_err_set(err, "%s: %s: expected an array", name, k);
                goto done;
            }
            if (k[0] == 'a') c->narm = 0;
            else c->nschedule = 0;
            for (const cJSON *e = it->child; e && rc == 0; e = e->next) {
                char cue[256];
                const cJSON *at = cJSON_GetObjectItemCaseSensitive(e, "at");
                const cJSON *sg = cJSON_GetObjectItemCaseSensitive(e, "segment");
                const cJSON *av = cJSON_GetObjectItemCaseSensitive(e, "avatar");
                if (k[0] == 'a' && cJSON_IsString(e)) {
                    rc = pnb_config_set(c, k, e->valuestring, err);
                } else if (k[0] == 's' && cJSON_IsObject(e) && cJSON_IsNumber(at) &&
                           cJSON_IsString(sg) && (!av || cJSON_IsString(av)) &&
                           cJSON_GetArraySize(e) == 2 + (av != NULL)) {
                    snprintf(cue, sizeof cue, "%.17g:%.64s%s%.64s", at->valuedouble,
                             sg->valuestring, av ? "@" : "", av ? av->valuestring : "");
                    rc = pnb_config_set(c, k, cue, err);
                } else {
                    rc = pnb_err_set(err, "%s: %s", k,
                                     k[0] == 'a' ? "expected an array of segment names"
                                                 : "expected objects {\"at\": SECONDS, "
                                                   "\"segment\": NAME, \"avatar\": NAME}");
                }
            }
        } else if (strcmp(k, "send") == 0 || strcmp(k, "osc") == 0 ||
                   strcmp(k, "http_allow_host") == 0) {
            if (!cJSON_IsArray(it)) {
                rc = pnb_err_set(err, "%s: %s: expected an array of strings", name, k);
                goto done;
            }
            if (k[0] == 's') c->nsend = 0;
            else if (k[0] == 'o') c->nosc = 0;
            else c->nallow_host = 0;
            for (const cJSON *e = it->child; e && rc == 0; e = e->next)
                rc = cJSON_IsString(e) ? pnb_config_set(c, k, e->valuestring, err)
                                       : pnb_err_set(err, "%s: %s: expected strings", name, k);
        } else if (strcmp(k, "listen") == 0) {
            if (cJSON_IsString(it)) {
                if (strcmp(it->valuestring, "off") != 0) {
                    rc = pnb_err_set(err, "%s: listen: expected an array of strings or \"off\"",
                                     name);
                    goto done;
                }
                rc = pnb_config_set(c, k, "off", err);
            } else if (cJSON_IsArray(it)) {
                c->nlisten = 0;
                c->listen_set = 1;
                for (const cJSON *e = it->child; e && rc == 0; e = e->next) {
                    if (!cJSON_IsString(e)) {
                        rc = pnb_err_set(err, "%s: listen: expected strings in the array", name);
                        goto done;
                    }
                    rc = pnb_config_set(c, k, e->valuestring, err);
                }
            } else {
                rc = pnb_err_set(err, "%s: listen: expected an array of strings or \"off\"",
                                 name);
                goto done;
            }
        } else if (is_number_key(k)) {
            if (!cJSON_IsNumber(it)) {
                rc = pnb_err_set(err, "%s: %s: expected a number", name, k);
                goto done;
            }
            int whole = strcmp(k, "max_clients") == 0 || strcmp(k, "osc_datagram") == 0;
            snprintf(buf, sizeof buf, whole ? "%.0f" : "%.17g", it->valuedouble);
            if (whole && it->valuedouble != (double)(long)it->valuedouble) {
                rc = pnb_err_set(err, "%s: %s: expected a whole number", name, k);
                goto done;
            }
            rc = pnb_config_set(c, k, buf, err);
        } else {
            if (!cJSON_IsString(it)) {
                rc = pnb_err_set(err, "%s: %s: expected a string", name, k);
                goto done;
            }
            rc = pnb_config_set(c, k, it->valuestring, err);
        }
        if (rc != 0) {
            pnb_err_prefix(err, "%s", name);
            goto done;
        }
    }
done:
    cJSON_Delete(root);
    return rc;
}

int pnb_config_load_file(pnb_config *c, const char *path, pnb_err *err)
{
    FILE *f = fopen(path, "rb");
    if (!f) return pnb_err_set(err, "%s: %s", path, strerror(errno));
    char *buf = NULL;
    size_t len = 0, cap = 0;
    int rc = 0;
    for (;;) {
        if (len + 4096 > cap) {
            if (cap > (1u << 24)) {
                rc = pnb_err_set(err, "%s: larger than 16 MiB", path);
                break;
            }
            size_t ncap = cap ? cap * 2 : 8192;
            char *nb = realloc(buf, ncap);
            if (!nb) {
                rc = pnb_err_code(err, PNB_E_NOMEM, "%s: out of memory", path);
                break;
            }
            buf = nb;
            cap = ncap;
        }
        size_t n = fread(buf + len, 1, cap - len, f);
        len += n;
        if (n == 0) {
            if (ferror(f)) rc = pnb_err_set(err, "%s: read error", path);
            break;
        }
    }
    fclose(f);
    if (rc == 0) rc = pnb_config_parse_json(c, buf, len, path, err);
    free(buf);
    return rc;
}

int pnb_config_validate(const pnb_config *c, pnb_err *err)
{
    if (c->control.enabled && !c->control_token[0] && !pnb_host_is_loopback(c->control.host))
        return pnb_err_set(err, "control: binding to %s (not loopback) needs control_token",
                           c->control.host);
    for (int i = 0; i < c->nlisten; i++)
        for (int j = i + 1; j < c->nlisten; j++)
            if (c->listen[i].port == c->listen[j].port &&
                strcmp(c->listen[i].host, c->listen[j].host) == 0)
                return pnb_err_set(err, "listen: %s:%d is given twice", c->listen[i].host,
                                   c->listen[i].port);
    /* A bridge that publishes under the prefix it subscribes to would get
     * its own frames back, and send them again, for ever. */
    pnb_nats_url pu, uu;
    if (c->upstream_nats && c->publish[0] &&
        pnb_nats_url_parse("publish", c->publish, &pu, NULL) == 0 &&
        pnb_nats_url_parse("upstream", c->upstream_url, &uu, NULL) == 0 &&
        strcmp(pu.prefix, uu.prefix) == 0)
        return pnb_err_set(err, "publish: prefix '%s' is the upstream's too; the bridge would "
                                "receive its own frames (give it another prefix)",
                           pu.prefix);
    return 0;
}

/* "HOST:PORT" ("[HOST]:PORT" for IPv6) or "off", into buf (PNB_HOST_MAX + 16). */
static const char *endpoint_text(const pnb_endpoint *e, char *buf)
{
    if (!e->enabled) return "off";
    if (strchr(e->host, ':')) snprintf(buf, PNB_HOST_MAX + 16, "[%s]:%d", e->host, e->port);
    else snprintf(buf, PNB_HOST_MAX + 16, "%s:%d", e->host, e->port);
    return buf;
}

static void add_endpoint(cJSON *o, const char *key, const pnb_endpoint *e)
{
    char buf[PNB_HOST_MAX + 16];
    cJSON_AddStringToObject(o, key, endpoint_text(e, buf));
}

static const char *avg_name(int mode)
{
    return mode == PNB_AVG_ON ? "on" : mode == PNB_AVG_OFF ? "off" : "auto";
}

/* "KIND:HOST:PORT" for a listener, "udp:HOST:PORT:KIND" for a UDP
 * destination, into buf (PNB_HOST_MAX + 32 bytes). */
static const char *listen_text(const pnb_listen *x, int udp, char *buf)
{
    const char *kind = x->kind == PNB_LISTEN_TEXT ? "text" : "binary";
    const char *l = strchr(x->host, ':') ? "[" : "", *r = *l ? "]" : "";
    if (udp) snprintf(buf, PNB_HOST_MAX + 32, "udp:%s%s%s:%d:%s", l, x->host, r, x->port, kind);
    else snprintf(buf, PNB_HOST_MAX + 32, "%s:%s%s%s:%d", kind, l, x->host, r, x->port);
    return buf;
}

char *pnb_config_to_json(const pnb_config *c)
{
    cJSON *o = cJSON_CreateObject();
    if (!o) return NULL;
    add_endpoint(o, "upstream", &c->upstream);
    if (c->upstream_udp) {
        cJSON *u = cJSON_GetObjectItemCaseSensitive(o, "upstream");
        char buf[PNB_HOST_MAX + 24];
        snprintf(buf, sizeof buf, "udp://%s", u->valuestring);
        cJSON_SetValuestring(u, buf);
    }
    /* NATS addresses with the password hidden: /status shows this. */
    pnb_nats_url nu;
    char shown[PNB_CONFIG_URL_MAX];
    if (c->upstream_nats && pnb_nats_url_parse("upstream", c->upstream_url, &nu, NULL) == 0) {
        pnb_nats_url_display(&nu, shown, sizeof shown);
        cJSON_SetValuestring(cJSON_GetObjectItemCaseSensitive(o, "upstream"), shown);
    }
    shown[0] = '\0';
    if (c->publish[0] && pnb_nats_url_parse("publish", c->publish, &nu, NULL) == 0)
        pnb_nats_url_display(&nu, shown, sizeof shown);
    cJSON_AddStringToObject(o, "publish", shown[0] ? shown : "off");
    cJSON_AddStringToObject(o, "nats_creds", c->nats_creds);
    char lt[PNB_HOST_MAX + 32];
    cJSON *l = cJSON_AddArrayToObject(o, "listen");
    for (int i = 0; i < c->nlisten; i++)
        cJSON_AddItemToArray(l, cJSON_CreateString(listen_text(&c->listen[i], 0, lt)));
    cJSON *sd = cJSON_AddArrayToObject(o, "send");
    for (int i = 0; i < c->nsend; i++)
        cJSON_AddItemToArray(sd, cJSON_CreateString(listen_text(&c->send[i], 1, lt)));
    cJSON *osc = cJSON_AddArrayToObject(o, "osc");
    for (int i = 0; i < c->nosc; i++) {
        endpoint_text(&c->osc[i], lt);
        if (c->osc_dest_rate[i] >= 0)
            snprintf(lt + strlen(lt), sizeof lt - strlen(lt), "@%.17g", c->osc_dest_rate[i]);
        cJSON_AddItemToArray(osc, cJSON_CreateString(lt));
    }
    cJSON_AddNumberToObject(o, "osc_rate", c->osc_rate);
    cJSON_AddStringToObject(o, "osc_format", c->osc_quat ? "quat" : "euler");
    cJSON_AddNumberToObject(o, "osc_datagram", c->osc_datagram);
    add_endpoint(o, "control", &c->control);
    /* The token itself is a secret: show only whether one is set. */
    cJSON_AddBoolToObject(o, "control_token_set", c->control_token[0] != '\0');
    if (c->control_token_file[0])
        cJSON_AddStringToObject(o, "control_token_file", c->control_token_file);
    cJSON_AddNumberToObject(o, "control_auth_ms", c->control_auth_ms);
    cJSON_AddNumberToObject(o, "control_max_per_ip", c->control_max_per_ip);
    cJSON_AddNumberToObject(o, "http_head_ms", c->http_head_ms);
    cJSON_AddNumberToObject(o, "http_max_per_ip", c->http_max_per_ip);
    cJSON_AddNumberToObject(o, "max_clients_per_ip", c->max_clients_per_ip);
    add_endpoint(o, "http", &c->http);
    cJSON *ah = cJSON_AddArrayToObject(o, "http_allow_host");
    for (int i = 0; i < c->nallow_host; i++)
        cJSON_AddItemToArray(ah, cJSON_CreateString(c->allow_host[i]));
    cJSON_AddNumberToObject(o, "ring_seconds", c->ring_seconds);
    cJSON_AddStringToObject(o, "log_level", pnb_log_level_name(c->log_level));
    cJSON_AddNumberToObject(o, "max_clients", c->max_clients);
    cJSON_AddStringToObject(o, "record_dir", c->record_dir);
    cJSON_AddStringToObject(o, "model", c->model[0] ? c->model : PNB_DEFAULT_MODEL);
    cJSON_AddStringToObject(o, "library", c->library[0] ? c->library : PNB_DEFAULT_LIBRARY);
    cJSON_AddNumberToObject(o, "gap_ms", c->gap_ms);
    cJSON_AddNumberToObject(o, "blend_ms", c->blend_ms);
    cJSON_AddNumberToObject(o, "lookahead_ms", c->lookahead_ms);
    cJSON_AddNumberToObject(o, "hold_ms", c->hold_ms);
    cJSON_AddNumberToObject(o, "avatar_expire_ms", c->avatar_expire_ms);
    cJSON_AddNumberToObject(o, "avatar_new_per_s", c->avatar_new_per_s);
    cJSON_AddNumberToObject(o, "connector_nice", c->connector_nice);
    cJSON_AddStringToObject(o, "transition_start", c->start_on_tick ? "tick" : "ready");
    cJSON_AddStringToObject(o, "mirror", avg_name(c->mirror));
    cJSON_AddStringToObject(o, "reverse", avg_name(c->reverse));
    cJSON_AddStringToObject(o, "gate", c->gate_off ? "off" : "on");
    cJSON *arm = cJSON_AddArrayToObject(o, "arm");
    for (int i = 0; i < c->narm; i++) cJSON_AddItemToArray(arm, cJSON_CreateString(c->arm[i]));
    cJSON *sch = cJSON_AddArrayToObject(o, "schedule");
    for (int i = 0; i < c->nschedule; i++) {
        cJSON *q = cJSON_CreateObject();
        cJSON_AddNumberToObject(q, "at", c->schedule[i].at_s);
        cJSON_AddStringToObject(q, "segment", c->schedule[i].segment);
        if (c->schedule[i].avatar[0]) cJSON_AddStringToObject(q, "avatar", c->schedule[i].avatar);
        cJSON_AddItemToArray(sch, q);
    }
    cJSON_AddNumberToObject(o, "schedule_repeat", c->schedule_repeat_s);
    char *s = cJSON_Print(o);
    cJSON_Delete(o);
    return s;
}
