/* The loop's own view of time: see net/looptime.h. */
#include "net/looptime.h"

#include <string.h>

#define LONG_TURN_NS 50000000ull

static void on_prepare(uv_prepare_t *h)
{
    net_looptime *w = h->data;
    uint64_t now = uv_hrtime();
    if (w->prep_ns && now > w->prep_ns) {
        uint64_t turn = now - w->prep_ns;
        if (turn > w->turn_max_ns) w->turn_max_ns = turn;
        if (turn > LONG_TURN_NS) w->turns_over_50ms++;
    }
    w->prep_ns = now;
}

/* The poll phase that began at prep_ns is over: whatever was in a socket
 * then has been read. */
static void on_check(uv_check_t *h)
{
    net_looptime *w = h->data;
    if (w->prep_ns) w->seen_ns = w->prep_ns;
}

int net_looptime_start(net_looptime *w, uv_loop_t *loop)
{
    memset(w, 0, sizeof *w);
    int rc = uv_prepare_init(loop, &w->prep);
    if (rc != 0) return rc;
    w->open = 1;
    w->prep.data = w;
    uv_unref((uv_handle_t *)&w->prep);
    if ((rc = uv_check_init(loop, &w->check)) != 0) return rc;
    w->open = 2;
    w->check.data = w;
    uv_unref((uv_handle_t *)&w->check);
    if ((rc = uv_prepare_start(&w->prep, on_prepare)) != 0) return rc;
    return uv_check_start(&w->check, on_check);
}

uint64_t net_looptime_seen(const net_looptime *w) { return w->seen_ns; }

static void on_closed(uv_handle_t *h)
{
    net_looptime *w = h->data;
    if (--w->open == 0 && w->done) w->done(w->done_arg);
}

void net_looptime_close(net_looptime *w, void (*done)(void *arg), void *arg)
{
    w->done = done;
    w->done_arg = arg;
    if (w->open == 0) {
        if (done) done(arg);
        return;
    }
    uv_close((uv_handle_t *)&w->prep, on_closed);
    if (w->open == 2) uv_close((uv_handle_t *)&w->check, on_closed);
}
