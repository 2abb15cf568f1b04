/* The engine of `pnbridge record`: a client of the Axis stream that records
 * one avatar to a BVH file that survives a crash (src/splice/recorder.h),
 * reconnecting for as long as it takes and listing the gaps in the sidecar.
 *
 * net_record runs its own loop on the calling thread until SIGINT, SIGTERM,
 * the duration or a failure (the disk full, a write error), and logs on
 * stderr as it goes: one line per event ("HH:MM:SS.mmm info record: ..."),
 * and with status_line a status line redrawn in place.
 */
#ifndef NET_RECCLIENT_H
#define NET_RECCLIENT_H

#include "src/base/common.h"
#include "src/bvh/skeleton.h"

typedef struct net_rec_opts {
    const char *host;             /* the upstream */
    int port;
    const char *upstream;         /* "HOST:PORT" as given: messages and the sidecar */
    const char *nats_url;         /* a bridge's --publish address to record from
                                     instead (net/nats.h), or NULL */
    const char *nats_creds;       /* its credentials file, or NULL */
    const char *out_path;         /* the BVH; its sidecar is beside it */
    const pnb_skeleton *base;     /* 59 joints: the offsets and rotation orders written */
    const char *skeleton;         /* base's name for the sidecar */
    const char *avatar;           /* record only this avatar; NULL: the first seen */
    const char *raw_path;         /* also save the bytes received (net/rawcap.h), or NULL */
    double duration_s;            /* > 0: stop after this much motion at the measured rate */
    double rate;                  /* > 0: the stream's rate, instead of measuring it */
    int force;                    /* replace existing files */
    int quiet;                    /* log errors only */
    int sync;                     /* fdatasync after every flush */
    int status_line;              /* redraw a status line on stderr (a terminal) */
} net_rec_opts;

/* Records as o says.  Returns 0 when the recording was finished cleanly;
 * -1 with err when it could not start (nothing written) or left handles
 * open at exit; -2 when it failed or no frame ever arrived, which it
 * logged.  o, its strings and base are only read during the call. */
int net_record(const net_rec_opts *o, pnb_err *err);

#endif
