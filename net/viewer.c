/* The live browser viewer: frame and event messages, the 60 fps throttle,
 * the cached PN skeletons for the bridge's FK, the embedded page.  See
 * net/viewer.h for the wire format. */
#include "net/viewer.h"

#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "net/ws.h"
#include "src/proto/wsproto.h"

#define FRAME_KIND 1
#define FRAME_FIXED 13          /* bytes before the name */
#define NAME_MAX_BYTES 31
/* A frame closer than this to the previous one sent is held back, and sent
 * when the gap is over unless a newer one replaced it: never more than 60
 * a second, and a frame that came a little early is late by at most the
 * timer's 1 ms, not dropped. */
#define MIN_GAP_NS (1000000000ull / NET_VIEWER_MAX_FPS)

typedef struct vavatar {
    char name[NAME_MAX_BYTES + 1];
    int used;
    uint64_t last_ns;           /* when its last frame went to the hub */
    net_ws_msg *held;           /* the newest frame held back by the throttle */
} vavatar;

typedef struct fk_cache {
    int ready;
    pnb_skeleton skel;
    int *parents;
} fk_cache;

struct net_viewer {
    net_logger log;
    uv_loop_t *loop;
    net_ws_hub *hub;
    uv_timer_t flush;           /* sends held frames when no newer one came */
    vavatar av[NET_WS_SLOTS];
    int overflow_logged;
    net_ws_msg *events[NET_VIEWER_EVENTS]; /* the last transitions, a ring */
    int ev_head, ev_len;
    fk_cache fk[2];             /* by with_disp */
    pnb_vec3 *fk_pos;
    pnb_quat *fk_rot;
    int fk_cap;
    uint64_t frames_sent, frames_skipped, events_sent;
    int pending;                /* handles and modules still closing */
    net_done done;
};

/* ---- the embedded page ------------------------------------------------------ */

const net_www_asset *net_viewer_asset(const char *path)
{
    if (!path) return NULL;
    if (strcmp(path, "/") == 0) path = "/index.html";
    for (size_t i = 0; i < net_www_nassets; i++)
        if (strcmp(net_www_assets[i].path, path) == 0) return &net_www_assets[i];
    return NULL;
}

/* ---- encoding ------------------------------------------------------------------ */

static void put_u16(uint8_t *p, uint16_t v)
{
    p[0] = (uint8_t)v;
    p[1] = (uint8_t)(v >> 8);
}

static void put_u32(uint8_t *p, uint32_t v)
{
    for (int i = 0; i < 4; i++) p[i] = (uint8_t)(v >> (8 * i));
}

static void put_f32(uint8_t *p, float f)
{
    uint32_t u;
    memcpy(&u, &f, sizeof u);
    put_u32(p, u);
}

static void put_f64(uint8_t *p, double d)
{
    uint64_t u;
    memcpy(&u, &d, sizeof u);
    for (int i = 0; i < 8; i++) p[i] = (uint8_t)(u >> (8 * i));
}

static uint8_t source_code(const char *s)
{
    if (!s) return 255;
    if (strcmp(s, "live") == 0) return 0;
    if (strcmp(s, "transition") == 0) return 1;
    if (strcmp(s, "clip") == 0) return 2;
    return 255;
}

static net_ws_msg *encode_frame(const char *avatar, const pnb_vec3 *pos, const int *parents,
                                int njoints, const char *source, uint64_t t_ns)
{
    size_t nl = strlen(avatar);
    if (nl > NAME_MAX_BYTES) nl = NAME_MAX_BYTES;
    size_t j = (size_t)njoints;
    size_t len = FRAME_FIXED + nl + 2 * j + 12 * j;
    net_ws_msg *m = net_ws_msg_new(PNB_WS_OP_BINARY, len);
    if (!m) return NULL;
    uint8_t *p = net_ws_msg_payload(m);
    p[0] = FRAME_KIND;
    p[1] = source_code(source);
    put_u16(p + 2, (uint16_t)njoints);
    put_f64(p + 4, (double)t_ns * 1e-9);
    p[12] = (uint8_t)nl;
    memcpy(p + FRAME_FIXED, avatar, nl);
    uint8_t *q = p + FRAME_FIXED + nl;
    for (size_t i = 0; i < j; i++) {
        int par = parents[i] >= 0 && parents[i] < njoints ? parents[i] : -1;
        put_u16(q + 2 * i, (uint16_t)(int16_t)par);
    }
    q += 2 * j;
    for (size_t i = 0; i < j; i++) {
        put_f32(q + 12 * i, (float)pos[i].x);
        put_f32(q + 12 * i + 4, (float)pos[i].y);
        put_f32(q + 12 * i + 8, (float)pos[i].z);
    }
    return m;
}

static net_ws_msg *text_msg(const char *text)
{
    size_t n = strlen(text);
    net_ws_msg *m = net_ws_msg_new(PNB_WS_OP_TEXT, n);
    if (m) memcpy(net_ws_msg_payload(m), text, n);
    return m;
}

/* ---- frames and the throttle ------------------------------------------------------ */

static int avatar_slot(net_viewer *v, const char *name)
{
    for (int i = 0; i < NET_WS_SLOTS; i++)
        if (v->av[i].used && strncmp(v->av[i].name, name, NAME_MAX_BYTES) == 0) return i;
    for (int i = 0; i < NET_WS_SLOTS; i++) {
        if (v->av[i].used) continue;
        v->av[i].used = 1;
        snprintf(v->av[i].name, sizeof v->av[i].name, "%s", name);
        return i;
    }
    if (!v->overflow_logged) {
        v->overflow_logged = 1;
        net_log(&v->log, PNB_LOG_WARN, "viewer: more than %d avatars; '%s' is not shown",
                NET_WS_SLOTS, name);
    }
    return -1;
}

static void send_now(net_viewer *v, int i, net_ws_msg *m, uint64_t now)
{
    net_ws_broadcast(v->hub, m, i);
    net_ws_msg_unref(m);
    v->av[i].last_ns = now;
    v->frames_sent++;
}

static void on_flush(uv_timer_t *t)
{
    net_viewer *v = t->data;
    uint64_t now = uv_hrtime(), wait_ns = 0;
    for (int i = 0; i < NET_WS_SLOTS; i++) {
        vavatar *a = &v->av[i];
        if (!a->held) continue;
        uint64_t due = a->last_ns + MIN_GAP_NS;
        if (now >= due) {
            net_ws_msg *m = a->held;
            a->held = NULL;
            send_now(v, i, m, now);
        } else if (!wait_ns || due - now < wait_ns) {
            wait_ns = due - now;
        }
    }
    if (wait_ns) uv_timer_start(&v->flush, on_flush, (wait_ns + 999999u) / 1000000u, 0);
}

void net_viewer_frame(net_http *h, const char *avatar, const pnb_vec3 *pos, const int *parents,
                      int njoints, const char *source, uint64_t t_ns)
{
    net_viewer *v = net_http_viewer(h);
    if (!v || !net_ws_count(v->hub) || !avatar || !pos || !parents) return;
    if (njoints <= 0 || njoints > PNB_MAX_JOINTS) return;
    int i = avatar_slot(v, avatar);
    if (i < 0) return;
    vavatar *a = &v->av[i];
    uint64_t now = uv_hrtime();
    net_ws_msg *m = encode_frame(avatar, pos, parents, njoints, source, t_ns);
    if (!m) return;
    if (a->held) {
        net_ws_msg_unref(a->held); /* newest wins */
        a->held = NULL;
        v->frames_skipped++;
    }
    if (now - a->last_ns >= MIN_GAP_NS) {
        send_now(v, i, m, now);
        return;
    }
    a->held = m;
    if (!uv_is_active((uv_handle_t *)&v->flush)) {
        uint64_t wait = a->last_ns + MIN_GAP_NS - now;
        uv_timer_start(&v->flush, on_flush, (wait + 999999u) / 1000000u, 0);
    }
}

/* ---- events -------------------------------------------------------------------------- */

void net_viewer_event(net_http *h, const char *json)
{
    net_viewer *v = net_http_viewer(h);
    if (!v || !json) return;
    cJSON *o = cJSON_Parse(json);
    int ok = cJSON_IsObject(o);
    cJSON_Delete(o);
    if (!ok) {
        net_log(&v->log, PNB_LOG_WARN, "viewer: event is not a JSON object: %.80s", json);
        return;
    }
    size_t n = strlen(json) + 40;
    char *text = malloc(n);
    if (!text) return;
    snprintf(text, n, "{\"type\":\"transition\",\"data\":%s}", json);
    net_ws_msg *m = text_msg(text);
    free(text);
    if (!m) return;
    net_ws_broadcast(v->hub, m, -1);
    v->events_sent++;
    /* Kept for browsers that connect later. */
    if (v->ev_len == NET_VIEWER_EVENTS) {
        net_ws_msg_unref(v->events[v->ev_head]);
        v->ev_head = (v->ev_head + 1) % NET_VIEWER_EVENTS;
        v->ev_len--;
    }
    v->events[(v->ev_head + v->ev_len) % NET_VIEWER_EVENTS] = m;
    v->ev_len++;
}

static void on_join(void *user, net_ws_conn *c)
{
    net_viewer *v = user;
    char hello[160];
    snprintf(hello, sizeof hello,
             "{\"type\":\"hello\",\"version\":\"%s\",\"max_fps\":%d,\"frame_format\":%d}",
             PNB_VERSION, NET_VIEWER_MAX_FPS, FRAME_KIND);
    net_ws_msg *m = text_msg(hello);
    net_ws_send(c, m, -1);
    net_ws_msg_unref(m);
    for (int i = 0; i < v->ev_len; i++)
        net_ws_send(c, v->events[(v->ev_head + i) % NET_VIEWER_EVENTS], -1);
}

/* ---- status and FK ------------------------------------------------------------------- */

int net_viewer_wanted(const net_http *h)
{
    net_viewer *v = net_http_viewer(h);
    return v && net_ws_count(v->hub) > 0;
}

cJSON *net_viewer_status_json(const net_http *h)
{
    net_viewer *v = net_http_viewer(h);
    if (!v) return NULL;
    const net_ws_stats *s = net_ws_get_stats(v->hub);
    cJSON *o = cJSON_CreateObject();
    if (!o) return NULL;
    cJSON_AddNumberToObject(o, "clients", net_ws_count(v->hub));
    cJSON_AddNumberToObject(o, "accepted", (double)s->accepted);
    cJSON_AddNumberToObject(o, "refused", (double)s->refused);
    cJSON_AddNumberToObject(o, "protocol_errors", (double)s->protocol_errors);
    cJSON_AddNumberToObject(o, "timeouts", (double)s->timeouts);
    cJSON_AddNumberToObject(o, "frames_sent", (double)v->frames_sent);
    cJSON_AddNumberToObject(o, "frames_throttled", (double)v->frames_skipped);
    cJSON_AddNumberToObject(o, "frames_skipped_slow", (double)s->replaced);
    cJSON_AddNumberToObject(o, "events_sent", (double)v->events_sent);
    return o;
}

int net_viewer_pn_fk(net_http *h, int with_disp, net_viewer_fk *out)
{
    net_viewer *v = net_http_viewer(h);
    if (!v) return -1;
    fk_cache *c = &v->fk[with_disp ? 1 : 0];
    if (!c->ready) {
        pnb_err err = {0};
        if (pnb_skeleton_builtin(&c->skel, PNB_SKEL_PN,
                                 with_disp ? PNB_LAYOUT_DISP : PNB_LAYOUT_NODISP, &err) != 0)
            return -1;
        c->parents = malloc(sizeof *c->parents * (size_t)c->skel.njoints);
        if (c->skel.njoints > v->fk_cap) {
            pnb_vec3 *p = realloc(v->fk_pos, sizeof *p * (size_t)c->skel.njoints);
            if (p) v->fk_pos = p;
            pnb_quat *q = realloc(v->fk_rot, sizeof *q * (size_t)c->skel.njoints);
            if (q) v->fk_rot = q;
            if (p && q) v->fk_cap = c->skel.njoints;
        }
        if (!c->parents || v->fk_cap < c->skel.njoints) {
            free(c->parents);
            c->parents = NULL;
            pnb_skeleton_free(&c->skel);
            return -1;
        }
        for (int j = 0; j < c->skel.njoints; j++) c->parents[j] = c->skel.joints[j].parent;
        c->ready = 1;
    }
    out->skel = &c->skel;
    out->parents = c->parents;
    out->pos = v->fk_pos;
    out->rot = v->fk_rot;
    return 0;
}

/* ---- life cycle ------------------------------------------------------------------------ */

net_viewer *net_viewer_new(uv_loop_t *loop, net_logger log)
{
    net_viewer *v = calloc(1, sizeof *v);
    if (!v) return NULL;
    v->log = log;
    v->loop = loop;
    v->hub = net_ws_hub_new(loop, log, on_join, v);
    if (!v->hub) {
        free(v);
        return NULL;
    }
    uv_timer_init(v->loop, &v->flush);
    v->flush.data = v;
    return v;
}

net_ws_hub *net_viewer_hub(net_viewer *v) { return v->hub; }

static void viewer_check_done(net_viewer *v)
{
    if (--v->pending > 0) return;
    for (int i = 0; i < NET_WS_SLOTS; i++) net_ws_msg_unref(v->av[i].held);
    for (int i = 0; i < v->ev_len; i++)
        net_ws_msg_unref(v->events[(v->ev_head + i) % NET_VIEWER_EVENTS]);
    for (int i = 0; i < 2; i++) {
        free(v->fk[i].parents);
        pnb_skeleton_free(&v->fk[i].skel);
    }
    free(v->fk_pos);
    free(v->fk_rot);
    net_done done = v->done;
    free(v);
    net_done_run(done);
}

static void on_hub_closed(void *arg) { viewer_check_done(arg); }

static void on_flush_closed(uv_handle_t *hd) { viewer_check_done(hd->data); }

void net_viewer_close(net_viewer *v, void (*done)(void *arg), void *arg)
{
    if (!v) {
        net_done_run((net_done){done, arg});
        return;
    }
    v->done = (net_done){done, arg};
    v->pending = 2;
    uv_timer_stop(&v->flush);
    uv_close((uv_handle_t *)&v->flush, on_flush_closed);
    net_ws_hub_close(v->hub, on_hub_closed, v);
}
