/* An absolute-deadline timer on the libuv loop.
 *
 * libuv's own timers count whole milliseconds of loop time, so a stream
 * timed with them either drifts (relative re-arming) or jitters by up to
 * 2 ms.  A ticker is armed at an absolute time on uv_hrtime()'s clock
 * (CLOCK_MONOTONIC, ns) and calls back once, never before that time.
 *
 * Backends: on Linux a timerfd armed with TFD_TIMER_ABSTIME and watched with
 * a uv_poll_t (wakes within tens of microseconds); elsewhere, or when asked,
 * a uv_timer_t rounded up to the next loop millisecond that re-arms itself
 * when it fires early.  Either way a caller that schedules frame k at
 * t0 + k * period keeps an exact mean period, whatever the wakeup jitter.
 */
#ifndef NET_TICKER_H
#define NET_TICKER_H

#include <stdint.h>
#include <uv.h>

#include "src/base/common.h"

typedef enum net_ticker_kind {
    NET_TICKER_AUTO = 0,     /* timerfd where available, else uv_timer */
    NET_TICKER_TIMERFD = 1,
    NET_TICKER_UVTIMER = 2
} net_ticker_kind;

typedef struct net_ticker net_ticker;
typedef void (*net_ticker_cb)(net_ticker *t);
typedef void (*net_ticker_close_cb)(net_ticker *t);

/* Embed it in your own struct (get back with pnb_container_of) or set data.
 * The fields are private to net/ticker.c except data. */
struct net_ticker {
    void *data;                  /* the caller's */
    uv_loop_t *loop;
    net_ticker_kind kind;        /* the backend in use, never AUTO after init */
    net_ticker_cb cb;
    net_ticker_close_cb close_cb;
    uint64_t deadline_ns;
    int armed;
    int open_handles;
    uv_timer_t timer;
    uv_poll_t poll;
    int fd;                      /* timerfd, or -1 */
};

/* Sets up t on loop with the given backend; cb runs at each deadline.
 * Returns 0, or -1 with err (e.g. timerfd asked for and unavailable).  The
 * caller owns t's memory and must keep it until net_ticker_close's callback. */
int net_ticker_init(uv_loop_t *loop, net_ticker *t, net_ticker_kind kind, net_ticker_cb cb,
                    pnb_err *err);
/* Arms the ticker for deadline_ns (uv_hrtime clock); a deadline already past
 * fires on the next loop iteration.  Re-arming replaces the previous one.
 * Returns 0 or a negative libuv error. */
int net_ticker_arm(net_ticker *t, uint64_t deadline_ns);
/* Disarms it; no callback until armed again. */
void net_ticker_stop(net_ticker *t);
/* Closes the handles; cb (may be NULL) runs when t's memory may be freed. */
void net_ticker_close(net_ticker *t, net_ticker_close_cb cb);
/* "timerfd" or "uv_timer". */
const char *net_ticker_kind_name(net_ticker_kind kind);

#endif
