/* The demo's timer on the bridge loop (see demo.h). */
#include "net/demo.h"

#include <stdio.h>
#include <string.h>
#include <uv.h>

#include "net/daemon.h"

#define CHECK_MS 50   /* the timer: recording start, status, duration */

typedef struct demo {
    const net_demo_opts *o;
    net_demo_result *res;
    net_bridge *b;
    uv_timer_t timer;
    int timer_open;
    uint64_t t0;
    uint64_t frames;
    uint64_t last_status_ns;
    int recording;
} demo;

static void on_timer(uv_timer_t *t)
{
    demo *d = t->data;
    uint64_t now = uv_hrtime();
    if (!d->recording && d->frames >= (uint64_t)d->o->record_after) {
        pnb_err err = {0};
        d->recording = 1;
        if (net_bridge_record_start(d->b, d->o->output, NULL, 1, &err) != 0)
            snprintf(d->res->record_error, sizeof d->res->record_error, "%.250s", err.msg);
    }
    if (now - d->last_status_ns >= (uint64_t)d->o->status_every_ms * 1000000u) {
        d->last_status_ns = now;
        cJSON *st = d->o->on_status ? net_bridge_status_json(d->b) : NULL;
        if (st) d->o->on_status(d->o->user, st, (double)(now - d->t0) * 1e-9);
        cJSON_Delete(st);
    }
    if (d->o->duration_s > 0 && (double)(now - d->t0) * 1e-9 >= d->o->duration_s)
        net_bridge_stop(d->b);
}

static void on_timer_closed(uv_handle_t *h)
{
    demo *d = h->data;
    d->timer_open = 0;
}

static void on_ready(void *user, net_bridge *b)
{
    demo *d = user;
    d->b = b;
    d->t0 = uv_hrtime();
    if (d->o->on_ready)
        d->o->on_ready(d->o->user, net_bridge_listen_port(b, 0), net_bridge_listen_port(b, 1));
    uv_timer_init(net_bridge_loop(b), &d->timer);
    d->timer.data = d;
    d->timer_open = 1;
    uv_timer_start(&d->timer, on_timer, CHECK_MS, CHECK_MS);
}

static void on_frame(void *user, const pnb_axis_frame *f, uint64_t arrival_ns)
{
    (void)f;
    (void)arrival_ns;
    demo *d = user;
    d->frames++;
}

static void on_stop(void *user)
{
    demo *d = user;
    if (!d->b) return; /* stopped before it was ready (a port in use) */
    if (!d->res->final) d->res->final = net_bridge_status_json(d->b);
    if (d->timer_open && !uv_is_closing((uv_handle_t *)&d->timer)) {
        uv_timer_stop(&d->timer);
        uv_close((uv_handle_t *)&d->timer, on_timer_closed);
    }
}

int net_demo_run(const net_demo_opts *o, net_demo_result *res, pnb_err *err)
{
    demo d;
    memset(&d, 0, sizeof d);
    memset(res, 0, sizeof *res);
    d.o = o;
    d.res = res;
    net_daemon_hooks hooks = {.user = &d, .connector = o->connector, .on_ready = on_ready,
                              .on_frame = on_frame, .on_stop = on_stop};
    return net_daemon_run(o->cfg, &hooks, err);
}
