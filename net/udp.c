/* UDP output: a frame per datagram to each destination. */
#include "net/udp.h"

#include <stdlib.h>
#include <string.h>

#include "src/axis/datagram.h"

/* The largest datagram sent: a 360-value binary frame is 1504 bytes and a
 * text one about 4 KB, far below UDP's limit. */
#define DGRAM_MAX PNB_AXIS_DGRAM_MAX

typedef struct dest {
    struct sockaddr_storage addr;
    pnb_axis_format format;
} dest;

struct net_udp_out {
    uv_udp_t sock;
    dest d[PNB_CONFIG_MAX_SEND];
    int n;
    pnb_axis_encoder enc_text, enc_bin;
    net_udp_out_stats stats;
    void (*done)(void *arg);
    void *done_arg;
    uint8_t buf[2][DGRAM_MAX];  /* the frame in text and in binary */
};

int net_udp_out_start(net_udp_out **out, uv_loop_t *loop, const pnb_listen *dests, int n,
                      pnb_err *err)
{
    *out = NULL;
    if (n > PNB_CONFIG_MAX_SEND) return pnb_err_set(err, "send: too many destinations");
    net_udp_out *o = calloc(1, sizeof *o);
    if (!o) return pnb_err_set(err, "out of memory");
    for (int i = 0; i < n; i++) {
        dest *d = &o->d[i];
        if (uv_ip4_addr(dests[i].host, dests[i].port, (struct sockaddr_in *)&d->addr) != 0 &&
            uv_ip6_addr(dests[i].host, dests[i].port, (struct sockaddr_in6 *)&d->addr) != 0) {
            free(o);
            return pnb_err_set(err, "send: '%s' is not an IP address", dests[i].host);
        }
        d->format = dests[i].kind == PNB_LISTEN_TEXT ? PNB_AXIS_TEXT : PNB_AXIS_BINARY;
    }
    o->n = n;
    pnb_axis_encoder_init(&o->enc_text, PNB_AXIS_TEXT);
    pnb_axis_encoder_init(&o->enc_bin, PNB_AXIS_BINARY);
    int rc = uv_udp_init(loop, &o->sock);
    if (rc != 0) {
        free(o);
        return pnb_err_set(err, "send: %s", uv_strerror(rc));
    }
    o->sock.data = o;
    /* An IPv6 destination needs an IPv6 socket; the first one decides. */
    struct sockaddr_storage any;
    if (n > 0 && o->d[0].addr.ss_family == AF_INET6)
        uv_ip6_addr("::", 0, (struct sockaddr_in6 *)&any);
    else
        uv_ip4_addr("0.0.0.0", 0, (struct sockaddr_in *)&any);
    rc = uv_udp_bind(&o->sock, (const struct sockaddr *)&any, 0);
    if (rc == 0) rc = uv_udp_set_broadcast(&o->sock, 1);
    if (rc != 0) {
        pnb_err_set(err, "send: cannot open a UDP socket: %s", uv_strerror(rc));
        net_udp_out_close(o, NULL, NULL);
        return -1;
    }
    *out = o;
    return 0;
}

/* The frame in format fmt, in o->buf[fmt != text] (src/axis/datagram.h).
 * Returns the length, or 0. */
static size_t frame_bytes(net_udp_out *o, const pnb_axis_frame *f, pnb_axis_format fmt)
{
    return pnb_axis_datagram(fmt == PNB_AXIS_TEXT ? &o->enc_text : &o->enc_bin, f, fmt,
                             o->buf[fmt != PNB_AXIS_TEXT], DGRAM_MAX);
}

void net_udp_out_send(net_udp_out *o, const pnb_axis_frame *f)
{
    size_t len[2] = {0, 0};
    int made[2] = {0, 0};
    for (int i = 0; i < o->n; i++) {
        int k = o->d[i].format != PNB_AXIS_TEXT;
        if (!made[k]) {
            len[k] = frame_bytes(o, f, o->d[i].format);
            made[k] = 1;
        }
        uv_buf_t b = uv_buf_init((char *)o->buf[k], (unsigned)len[k]);
        int rc = len[k] ? uv_udp_try_send(&o->sock, &b, 1, (const struct sockaddr *)&o->d[i].addr)
                        : UV_E2BIG;
        if (rc >= 0) o->stats.datagrams++;
        else o->stats.dropped++;
    }
}

const net_udp_out_stats *net_udp_out_get_stats(const net_udp_out *o) { return &o->stats; }

static void on_closed(uv_handle_t *h)
{
    net_udp_out *o = h->data;
    void (*done)(void *) = o->done;
    void *arg = o->done_arg;
    free(o);
    if (done) done(arg);
}

void net_udp_out_close(net_udp_out *o, void (*done)(void *arg), void *arg)
{
    o->done = done;
    o->done_arg = arg;
    uv_close((uv_handle_t *)&o->sock, on_closed);
}
