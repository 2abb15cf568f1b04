/* An absolute-deadline timer on the libuv loop: see net/ticker.h. */
#include "net/ticker.h"

#include <errno.h>
#include <string.h>
#include <unistd.h>

#if defined(__linux__)
#include <sys/timerfd.h>
#include <time.h>
#define NET_HAVE_TIMERFD 1
#else
#define NET_HAVE_TIMERFD 0
#endif

const char *net_ticker_kind_name(net_ticker_kind kind)
{
    return kind == NET_TICKER_TIMERFD ? "timerfd" : kind == NET_TICKER_UVTIMER ? "uv_timer"
                                                                               : "auto";
}

static void fire_if_due(net_ticker *t)
{
    if (!t->armed) return;
    uint64_t now = uv_hrtime();
    if (now < t->deadline_ns) {
        /* Early (the uv_timer backend counts whole loop milliseconds):
         * wait again for the same absolute deadline. */
        net_ticker_arm(t, t->deadline_ns);
        return;
    }
    t->armed = 0;
    t->cb(t);
#if NET_HAVE_TIMERFD
    /* Like a fired uv_timer, a ticker left unarmed keeps no loop alive. */
    if (!t->armed && t->kind == NET_TICKER_TIMERFD && !uv_is_closing((uv_handle_t *)&t->poll))
        uv_poll_stop(&t->poll);
#endif
}

static void on_uv_timer(uv_timer_t *h)
{
    fire_if_due(pnb_container_of(h, net_ticker, timer));
}

#if NET_HAVE_TIMERFD
static void on_poll(uv_poll_t *h, int status, int events)
{
    net_ticker *t = pnb_container_of(h, net_ticker, poll);
    (void)events;
    uint64_t expirations;
    /* Clears the readable state; EAGAIN means a re-arm already reset it. */
    ssize_t n = read(t->fd, &expirations, sizeof expirations);
    (void)n;
    if (status < 0) return;
    fire_if_due(t);
}
#endif

int net_ticker_init(uv_loop_t *loop, net_ticker *t, net_ticker_kind kind, net_ticker_cb cb,
                    pnb_err *err)
{
    void *data = t->data;
    memset(t, 0, sizeof *t);
    t->data = data;
    t->loop = loop;
    t->cb = cb;
    t->fd = -1;
    int fallback = kind == NET_TICKER_AUTO; /* AUTO takes uv_timer if timerfd fails */
    if (kind == NET_TICKER_AUTO) kind = NET_HAVE_TIMERFD ? NET_TICKER_TIMERFD : NET_TICKER_UVTIMER;
    if (kind == NET_TICKER_TIMERFD) {
#if NET_HAVE_TIMERFD
        t->fd = timerfd_create(CLOCK_MONOTONIC, TFD_NONBLOCK | TFD_CLOEXEC);
        int rc = t->fd < 0 ? -errno : uv_poll_init(loop, &t->poll, t->fd);
        if (rc == 0) {
            t->kind = kind;
            t->open_handles = 1;
            return 0;
        }
        if (t->fd >= 0) close(t->fd);
        t->fd = -1;
        if (!fallback) return pnb_err_set(err, "timerfd: %s", uv_strerror(rc));
#else
        if (!fallback) return pnb_err_set(err, "timerfd is not available on this system");
#endif
        kind = NET_TICKER_UVTIMER;
    }
    t->kind = kind;
    int rc = uv_timer_init(loop, &t->timer);
    if (rc < 0) return pnb_err_set(err, "uv_timer_init: %s", uv_strerror(rc));
    t->open_handles = 1;
    return 0;
}

int net_ticker_arm(net_ticker *t, uint64_t deadline_ns)
{
    t->deadline_ns = deadline_ns;
    t->armed = 1;
#if NET_HAVE_TIMERFD
    if (t->kind == NET_TICKER_TIMERFD) {
        struct itimerspec its;
        memset(&its, 0, sizeof its);
        /* uv_hrtime reads CLOCK_MONOTONIC, the clock of this timerfd.  An
         * all-zero it_value would disarm it, so deadline 0 becomes 1 ns. */
        uint64_t d = deadline_ns ? deadline_ns : 1;
        its.it_value.tv_sec = (time_t)(d / 1000000000u);
        its.it_value.tv_nsec = (long)(d % 1000000000u);
        if (timerfd_settime(t->fd, TFD_TIMER_ABSTIME, &its, NULL) != 0) return -errno;
        return uv_poll_start(&t->poll, UV_READABLE, on_poll);
    }
#endif
    /* Loop time is whole milliseconds (floor of uv_hrtime); the timer fires
     * once loop time reaches now_ms + delay, so rounding the deadline up to
     * a millisecond boundary makes early firing rare (fire_if_due re-arms
     * when it happens anyway). */
    uv_update_time(t->loop);
    uint64_t now_ms = uv_now(t->loop);
    uint64_t due_ms = (deadline_ns + 999999u) / 1000000u;
    uint64_t delay = due_ms > now_ms ? due_ms - now_ms : 0;
    return uv_timer_start(&t->timer, on_uv_timer, delay, 0);
}

void net_ticker_stop(net_ticker *t)
{
    t->armed = 0;
#if NET_HAVE_TIMERFD
    if (t->kind == NET_TICKER_TIMERFD) {
        struct itimerspec its;
        memset(&its, 0, sizeof its);
        timerfd_settime(t->fd, 0, &its, NULL);
        uv_poll_stop(&t->poll);
        return;
    }
#endif
    uv_timer_stop(&t->timer);
}

static void on_handle_closed(uv_handle_t *h)
{
    net_ticker *t = h->data;
    if (--t->open_handles > 0) return;
    if (t->fd >= 0) {
        close(t->fd);
        t->fd = -1;
    }
    if (t->close_cb) t->close_cb(t);
}

void net_ticker_close(net_ticker *t, net_ticker_close_cb cb)
{
    t->armed = 0;
    t->close_cb = cb;
    if (t->open_handles == 0) {
        if (t->fd >= 0) {
            close(t->fd);
            t->fd = -1;
        }
        if (cb) cb(t);
        return;
    }
    uv_handle_t *h = t->kind == NET_TICKER_TIMERFD ? (uv_handle_t *)&t->poll
                                                   : (uv_handle_t *)&t->timer;
    h->data = t;
    uv_close(h, on_handle_closed);
}
