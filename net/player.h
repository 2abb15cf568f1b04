/* The engine of `pnbridge play`, an Axis Neuron stand-in: a TCP server that
 * broadcasts one or more BVH files (one avatar each) in real time, or
 * replays a raw capture (net/rawcap.h) with its original timing.
 *
 * The stream runs whether or not anyone is connected, as Axis's does; a
 * client joins the take where it is.  A client that cannot keep up never
 * delays the others: beyond 1 MiB queued its oldest whole ticks are dropped
 * (a raw replay closes it instead, since it cannot cut frames).
 *
 * net_play runs its own loop on the calling thread until the take ends
 * (without loop), SIGINT or SIGTERM.  It prints the serving line and, with
 * verbose, one line per event on stderr.
 */
#ifndef NET_PLAYER_H
#define NET_PLAYER_H

#include "src/axis/axis.h"
#include "src/base/common.h"

#define NET_PLAY_MAX_AVATARS 16

/* How a BVH's channels map onto the wire. */
typedef enum net_play_disp {
    NET_PLAY_DISP_AUTO = 0,  /* the file's channels as they are */
    NET_PLAY_DISP_ON,        /* a position on every bone (its OFFSET when the file has none) */
    NET_PLAY_DISP_OFF        /* positions on the root only */
} net_play_disp;

/* The wakeup clock (net/ticker.h). */
typedef enum net_play_timer {
    NET_PLAY_TIMER_AUTO = 0, /* timerfd where available */
    NET_PLAY_TIMER_TIMERFD,
    NET_PLAY_TIMER_UV
} net_play_timer;

typedef struct net_play_opts {
    const char *host;        /* address to listen on */
    int port;                /* 0: any free port */
    pnb_axis_format format;  /* on the wire */
    int looping;             /* start again at the end, for ever */
    int with_ref;            /* 6 reference values in front of each frame */
    int verbose;             /* one line per event on stderr */
    int decimals;            /* text: decimals per value, with has_decimals; else as
                                many as the files' values need */
    int has_decimals;
    double speed;            /* > 0: play this many times as fast */
    double rate;             /* > 0: this rate instead of the first file's */
    const char *names[NET_PLAY_MAX_AVATARS];  /* avatar names, nnames <= nfiles */
    int nnames;
    long index;              /* avatar index of the first file */
    net_play_disp disp;
    const char *files[NET_PLAY_MAX_AVATARS];  /* BVH files, one avatar each */
    int nfiles;
    const char *raw;         /* a raw capture to replay instead (nfiles 0) */
    net_play_timer timer;
} net_play_opts;

/* Loads what o names, serves it and returns when the stream ends.  Returns
 * 0 after the end of the take or a signal; -1 with err when it could not
 * start (nothing was served) or left handles open at exit; -2 after a
 * failure while serving, which it printed on stderr as it happened.  o and
 * every string in it are only read during the call. */
int net_play(const net_play_opts *o, pnb_err *err);

#endif
