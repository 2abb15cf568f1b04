/* The absolute-deadline ticker (net/ticker.h): with each backend it never
 * calls back before its deadline, re-arming from the callback keeps an
 * absolute schedule, a past deadline fires at once, stop means no callback,
 * and closing leaves uv_loop_close clean. */
#include <stdint.h>
#include <stdio.h>
#include <string.h>
#include <uv.h>

#include "net/ticker.h"
#include "tests/support/check.h"

#define NTICKS 120
#define PERIOD_NS 3333333ull /* 300 Hz: not a whole number of milliseconds */

typedef struct run {
    net_ticker t;
    uint64_t t0;
    int k;
    int early;              /* callbacks before their deadline */
    uint64_t late_max, late_sum;
    int closed;
} run;

static void on_closed(net_ticker *t)
{
    run *r = t->data;
    r->closed = 1;
}

static void on_tick(net_ticker *t)
{
    run *r = t->data;
    uint64_t now = uv_hrtime();
    uint64_t d = r->t0 + (uint64_t)r->k * PERIOD_NS;
    if (now < d) r->early++;
    else {
        r->late_sum += now - d;
        if (now - d > r->late_max) r->late_max = now - d;
    }
    if (++r->k == NTICKS) {
        net_ticker_close(t, on_closed);
        return;
    }
    CHECK_INT(net_ticker_arm(t, r->t0 + (uint64_t)r->k * PERIOD_NS), 0);
}

static void never(net_ticker *t)
{
    run *r = t->data;
    r->early = 1000; /* a stopped ticker must not call back */
}

static void on_wait(uv_timer_t *h)
{
    (void)h;
}

static void test_kind(net_ticker_kind kind)
{
    uv_loop_t loop;
    uv_loop_init(&loop);
    run r;
    memset(&r, 0, sizeof r);
    r.t.data = &r;
    pnb_err err = {0};
    CHECK_INT(net_ticker_init(&loop, &r.t, kind, on_tick, &err), 0);
    CHECK_INT(r.t.kind, kind);
    /* Tick 0's deadline is already past: it fires on the next iteration.
     * Then one tick every PERIOD_NS from start. */
    uint64_t start = uv_hrtime();
    r.t0 = start;
    CHECK_INT(net_ticker_arm(&r.t, start - 1000000), 0);
    uv_run(&loop, UV_RUN_DEFAULT);
    uint64_t elapsed = uv_hrtime() - start;
    CHECK_INT(r.k, NTICKS);
    CHECK_INT(r.early, 0);
    CHECK_INT(r.closed, 1);
    /* The last tick is due at (NTICKS - 1) periods: the schedule is absolute,
     * so the run lasts that long plus one wakeup, never NTICKS wakeups. */
    double want = (double)(NTICKS - 1) * (double)PERIOD_NS;
    CHECK_MSG((double)elapsed >= want && (double)elapsed < want + 50e6,
              "%s: %d ticks took %.3f ms, schedule %.3f ms", net_ticker_kind_name(kind), NTICKS,
              (double)elapsed / 1e6, want / 1e6);
    printf("%-8s lateness mean %7.1f us, max %7.1f us over %d ticks\n",
           net_ticker_kind_name(kind), (double)r.late_sum / 1e3 / NTICKS,
           (double)r.late_max / 1e3, NTICKS);
    CHECK_INT(uv_loop_close(&loop), 0);

    /* Stopped before its deadline: no callback, and closing is clean. */
    uv_loop_init(&loop);
    memset(&r, 0, sizeof r);
    r.t.data = &r;
    CHECK_INT(net_ticker_init(&loop, &r.t, kind, never, &err), 0);
    net_ticker_arm(&r.t, uv_hrtime() + 2000000);
    net_ticker_stop(&r.t);
    uv_timer_t wait;
    uv_timer_init(&loop, &wait);
    uv_timer_start(&wait, on_wait, 10, 0);
    uv_run(&loop, UV_RUN_DEFAULT);
    CHECK_INT(r.early, 0);
    net_ticker_close(&r.t, on_closed);
    uv_close((uv_handle_t *)&wait, NULL);
    uv_run(&loop, UV_RUN_DEFAULT);
    CHECK_INT(r.closed, 1);
    CHECK_INT(uv_loop_close(&loop), 0);
}

int main(void)
{
#if defined(__linux__)
    test_kind(NET_TICKER_TIMERFD);
#endif
    test_kind(NET_TICKER_UVTIMER);
    uv_loop_t loop;
    uv_loop_init(&loop);
    net_ticker t;
    memset(&t, 0, sizeof t);
    pnb_err err = {0};
    CHECK_INT(net_ticker_init(&loop, &t, NET_TICKER_AUTO, never, &err), 0);
    CHECK(t.kind != NET_TICKER_AUTO);
    net_ticker_close(&t, NULL);
    uv_run(&loop, UV_RUN_DEFAULT);
    CHECK_INT(uv_loop_close(&loop), 0);
    return check_summary("test_ticker");
}
