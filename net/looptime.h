/* What the loop itself has seen: the time up to which every byte that
 * reached a socket has been read.
 *
 * A silence of the upstream is told from a stall of the loop by it.  A
 * frame that waited in the kernel while a callback kept the loop busy was
 * not missing; it simply had not been read.  The loop has looked at every
 * socket once a poll phase is over, and what had arrived before that
 * phase began has then been handed to its read callback.  So the instant
 * a poll phase began, recorded by a prepare handle and confirmed by the
 * check handle that runs after the phase, is the time up to which an
 * upstream that sent nothing was really silent.  The lag behind the
 * clock is the poll's wait, bounded by the loop's nearest timer.
 *
 * The watch also keeps the longest turn of the loop (from the start of one
 * poll phase to the start of the next: the wait, and everything the
 * callbacks did) for /status.  Both handles are unref'd:
 * they never keep the loop alive.  Loop thread only.
 */
#ifndef NET_LOOPTIME_H
#define NET_LOOPTIME_H

#include <stdint.h>
#include <uv.h>

typedef struct net_looptime {
    uv_prepare_t prep;
    uv_check_t check;
    uint64_t prep_ns;         /* the poll phase in progress began */
    uint64_t seen_ns;         /* every byte that arrived before this was read */
    uint64_t turn_max_ns;     /* the longest turn */
    uint64_t turns_over_50ms; /* turns longer than 50 ms */
    int open;                 /* handles to close */
    void (*done)(void *arg);
    void *done_arg;
} net_looptime;

/* Starts both handles on loop; w must stay put until closed.  Returns 0 or
 * a negative libuv error. */
int net_looptime_start(net_looptime *w, uv_loop_t *loop);

/* The time (uv_hrtime) up to which the loop has read whatever arrived;
 * 0 before the first poll phase ended. */
uint64_t net_looptime_seen(const net_looptime *w);

/* Closes the handles; done(arg) once both are closed (at once when none
 * was started). */
void net_looptime_close(net_looptime *w, void (*done)(void *arg), void *arg);

#endif
