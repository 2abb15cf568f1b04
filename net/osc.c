/* OSC output: a frame as bundles, built with liblo, sent with uv_udp. */
#include "net/osc.h"

#include "net/conn.h"

#include <lo/lo.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "src/bvh/skeleton.h"
#include "src/proto/oscmap.h"

#define MAX_AVATARS 16
#define DGRAM_MAX 65507
#define BUNDLE_HEAD 16  /* "#bundle", its NUL and the time tag */
#define ELEMENT_HEAD 4  /* the size in front of each message in a bundle */

typedef struct dest {
    uv_udp_t sock;
    struct sockaddr_storage addr;
    uint64_t period_ns;       /* its rate cap's period; 0 for none */
    int open;                 /* 1 once sock is initialised */
} dest;

/* One avatar in one layout: its addresses and its rate schedule. */
typedef struct avatar {
    char name[PNB_AXIS_NAME_MAX];
    int layout;
    uint32_t count;           /* frames seen, the number when a frame has none */
    size_t frame_len;         /* the serialised /frame message, whatever its values */
    pnb_oscmap map;
    uint64_t next_due[PNB_CONFIG_MAX_OSC]; /* ns; 0 before the first frame */
} avatar;

struct net_osc {
    dest d[PNB_CONFIG_MAX_OSC];
    int n;
    int closing;              /* sockets still to close */
    pnb_osc_rot rot;
    size_t datagram;
    pnb_skeleton skel[2];     /* PN, without and with displacement */
    avatar av[MAX_AVATARS];
    int nav;
    lo_message *msg;          /* (maxmsg) the messages of the frame being sent */
    size_t *len;              /* (maxmsg) their serialised sizes */
    int maxmsg;
    net_osc_stats stats;
    void (*done)(void *arg);
    void *done_arg;
    uint8_t buf[DGRAM_MAX];
};

static void free_osc(net_osc *o)
{
    for (int i = 0; i < o->nav; i++) pnb_oscmap_free(&o->av[i].map);
    pnb_skeleton_free(&o->skel[0]);
    pnb_skeleton_free(&o->skel[1]);
    free(o->msg);
    free(o->len);
    void (*done)(void *) = o->done;
    void *arg = o->done_arg;
    free(o);
    if (done) done(arg);
}

static void on_closed(uv_handle_t *h)
{
    net_osc *o = h->data;
    if (--o->closing == 0) free_osc(o);
}

void net_osc_close(net_osc *o, void (*done)(void *arg), void *arg)
{
    o->done = done;
    o->done_arg = arg;
    for (int i = 0; i < o->n; i++)
        if (o->d[i].open) o->closing++;
    if (o->closing == 0) {
        free_osc(o);
        return;
    }
    for (int i = 0; i < o->n; i++)
        if (o->d[i].open) uv_close((uv_handle_t *)&o->d[i].sock, on_closed);
}

/* Resolves e (an address or a name, at start-up, so a blocking lookup is
 * acceptable) and opens a socket of its family for it. */
static int open_dest(net_osc *o, uv_loop_t *loop, dest *d, const pnb_endpoint *e, pnb_err *err)
{
    int rc = net_resolve(loop, e->host, e->port, 1, SOCK_DGRAM, &d->addr);
    if (rc != 0) return pnb_err_set(err, "osc: cannot resolve '%s': %s", e->host, uv_strerror(rc));
    rc = uv_udp_init(loop, &d->sock);
    if (rc != 0) return pnb_err_set(err, "osc: %s", uv_strerror(rc));
    d->sock.data = o;
    d->open = 1;
    struct sockaddr_storage any;
    if (d->addr.ss_family == AF_INET6) uv_ip6_addr("::", 0, (struct sockaddr_in6 *)&any);
    else uv_ip4_addr("0.0.0.0", 0, (struct sockaddr_in *)&any);
    rc = uv_udp_bind(&d->sock, (const struct sockaddr *)&any, 0);
    /* OSC on a LAN is often sent to its broadcast address. */
    if (rc == 0) rc = uv_udp_set_broadcast(&d->sock, 1);
    if (rc != 0)
        return pnb_err_set(err, "osc: cannot open a UDP socket for %s:%d: %s", e->host, e->port,
                           uv_strerror(rc));
    return 0;
}

int net_osc_start(net_osc **out, uv_loop_t *loop, const pnb_config *cfg, pnb_err *err)
{
    *out = NULL;
    if (cfg->nosc > PNB_CONFIG_MAX_OSC) return pnb_err_set(err, "osc: too many destinations");
    net_osc *o = calloc(1, sizeof *o);
    if (!o) return pnb_err_code(err, PNB_E_NOMEM, "osc: out of memory");
    o->rot = cfg->osc_quat ? PNB_OSC_QUAT : PNB_OSC_EULER;
    o->datagram = cfg->osc_datagram > DGRAM_MAX ? DGRAM_MAX : (size_t)cfg->osc_datagram;
    if (pnb_skeleton_builtin(&o->skel[0], PNB_SKEL_PN, PNB_LAYOUT_NODISP, err) != 0 ||
        pnb_skeleton_builtin(&o->skel[1], PNB_SKEL_PN, PNB_LAYOUT_DISP, err) != 0)
        goto fail;
    o->maxmsg = 1 + 2 * o->skel[1].njoints;
    o->msg = calloc((size_t)o->maxmsg, sizeof *o->msg);
    o->len = calloc((size_t)o->maxmsg, sizeof *o->len);
    if (!o->msg || !o->len) {
        pnb_err_code(err, PNB_E_NOMEM, "osc: out of memory");
        goto fail;
    }
    for (o->n = 0; o->n < cfg->nosc; o->n++) {
        double hz = cfg->osc_dest_rate[o->n] >= 0 ? cfg->osc_dest_rate[o->n] : cfg->osc_rate;
        o->d[o->n].period_ns = hz > 0 ? (uint64_t)(1e9 / hz) : 0;
        if (open_dest(o, loop, &o->d[o->n], &cfg->osc[o->n], err) != 0) {
            o->n++; /* its socket, if open, is closed with the others */
            goto fail;
        }
    }
    *out = o;
    return 0;
fail:
    net_osc_close(o, NULL, NULL);
    return -1;
}

const net_osc_stats *net_osc_get_stats(const net_osc *o) { return &o->stats; }

/* The avatar's entry for this layout, made on its first frame; NULL when
 * the table is full or memory is short. */
static avatar *find_avatar(net_osc *o, const char *name, int layout)
{
    for (int i = 0; i < o->nav; i++)
        if (o->av[i].layout == layout && strcmp(o->av[i].name, name) == 0) return &o->av[i];
    if (o->nav >= MAX_AVATARS) return NULL;
    avatar *a = &o->av[o->nav];
    memset(a, 0, sizeof *a);
    pnb_err err = {0};
    if (pnb_oscmap_init(&a->map, &o->skel[layout], name, o->rot, &err) != 0) return NULL;
    lo_message fm = lo_message_new();
    if (!fm || lo_message_add_int32(fm, 0) < 0 || lo_message_add_int32(fm, 0) < 0 ||
        lo_message_add_int32(fm, 0) < 0) {
        if (fm) lo_message_free(fm);
        pnb_oscmap_free(&a->map);
        return NULL;
    }
    a->frame_len = lo_message_length(fm, a->map.frame_addr);
    lo_message_free(fm);
    snprintf(a->name, sizeof a->name, "%s", name);
    a->layout = layout;
    o->nav++;
    return a;
}

/* 1 when a frame at now may go to the destination whose schedule is
 * *next.  A frame up to an eighth of a period early passes, so that
 * frames on a jittery clock at a multiple of the cap are not dropped in
 * turn; after a pause the schedule starts again from now, never with a
 * burst. */
static int rate_allows(uint64_t period, uint64_t *next, uint64_t now)
{
    if (period == 0) return 1;
    if (*next != 0 && now + period / 8 < *next) return 0;
    if (*next == 0 || now > *next + period) *next = now + period;
    else *next += period;
    return 1;
}

static void send_datagram(net_osc *o, size_t size, const int *due, int ndue)
{
    uv_buf_t b = uv_buf_init((char *)o->buf, (unsigned)size);
    for (int k = 0; k < ndue; k++) {
        dest *d = &o->d[due[k]];
        int rc = uv_udp_try_send(&d->sock, &b, 1, (const struct sockaddr *)&d->addr);
        if (rc >= 0) o->stats.datagrams++;
        else o->stats.dropped_send++;
    }
}

/* The messages from first on that fill one bundle: the root's position
 * alone, then whole bones, at least one unit.  Returns the end. */
static int part_end(const net_osc *o, const avatar *a, int first)
{
    const pnb_oscmap *m = &a->map;
    size_t budget = o->datagram - BUNDLE_HEAD - ELEMENT_HEAD - a->frame_len, used = 0;
    int k = first;
    while (k < m->nmsg) {
        int end = k + 1;
        while (m->msg[k].kind != PNB_OSC_ROOT_POS && end < m->nmsg &&
               m->msg[end].kind != PNB_OSC_ROOT_POS && m->msg[end].bone == m->msg[k].bone)
            end++;
        size_t unit = 0;
        for (int i = k; i < end; i++) unit += ELEMENT_HEAD + o->len[i];
        if (used > 0 && used + unit > budget) break;
        used += unit;
        k = end;
    }
    return k;
}

/* Builds and sends the frame's bundles; every message made is freed.
 * Returns 0, or -1 when memory ran out (nothing more is sent). */
static int send_bundles(net_osc *o, avatar *a, uint32_t number, const int *due, int ndue)
{
    const pnb_oscmap *m = &a->map;
    int made = 0, handed = 0;
    for (; made < m->nmsg; made++) {
        lo_message g = lo_message_new();
        if (!g) goto nomem;
        o->msg[made] = g;
        for (int v = 0; v < m->msg[made].n; v++)
            if (lo_message_add_float(g, m->msg[made].v[v]) < 0) {
                made++;
                goto nomem;
            }
        o->len[made] = lo_message_length(g, m->msg[made].addr);
    }
    int parts = 0;
    for (int k = 0; k < m->nmsg; k = part_end(o, a, k)) parts++;
    for (int part = 0; handed < m->nmsg; part++) {
        int end = part_end(o, a, handed);
        lo_bundle b = lo_bundle_new(LO_TT_IMMEDIATE);
        lo_message fm = lo_message_new();
        if (!b || !fm || lo_message_add_int32(fm, (int32_t)number) < 0 ||
            lo_message_add_int32(fm, part) < 0 || lo_message_add_int32(fm, parts) < 0 ||
            lo_bundle_add_message(b, m->frame_addr, fm) < 0) {
            if (fm) lo_message_free(fm);
            if (b) lo_bundle_free_recursive(b);
            goto nomem;
        }
        /* From here the bundle owns each message it took. */
        for (; handed < end; handed++)
            if (lo_bundle_add_message(b, m->msg[handed].addr, o->msg[handed]) < 0) break;
        size_t size = lo_bundle_length(b);
        if (handed == end && size <= sizeof o->buf && lo_bundle_serialise(b, o->buf, &size))
            send_datagram(o, size, due, ndue);
        else
            o->stats.dropped_send += (uint64_t)ndue;
        lo_bundle_free_recursive(b);
        if (handed < end) goto nomem;
    }
    return 0;
nomem:
    o->stats.dropped_send += (uint64_t)ndue;
    for (int k = handed; k < made; k++) lo_message_free(o->msg[k]);
    return -1;
}

void net_osc_send(net_osc *o, const pnb_axis_frame *f, uint64_t now_ns)
{
    int skip = f->with_reference ? 6 : 0, n = f->nvalues - skip;
    int layout = n == o->skel[0].nchannels ? 0 : n == o->skel[1].nchannels ? 1 : -1;
    avatar *a = layout >= 0 && o->n > 0 ? find_avatar(o, f->avatar_name, layout) : NULL;
    if (!a) {
        o->stats.skipped++;
        return;
    }
    uint32_t number = f->has_frame_index ? f->frame_index : a->count;
    a->count++;
    int due[PNB_CONFIG_MAX_OSC], ndue = 0;
    for (int i = 0; i < o->n; i++) {
        if (rate_allows(o->d[i].period_ns, &a->next_due[i], now_ns)) due[ndue++] = i;
        else o->stats.dropped_rate++;
    }
    if (ndue == 0) return;
    pnb_oscmap_frame(&a->map, f->values + skip);
    if (send_bundles(o, a, number, due, ndue) == 0) o->stats.frames++;
}
