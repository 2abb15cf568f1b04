/* The daemon's side of the splice (DESIGN §6): the kata library, the
 * connector model and the detector wired onto the loop.
 *
 * net/bridge.c owns one net_splicer.  It hands every upstream frame to
 * net_splicer_frame and publishes what comes back.  The connector runs in
 * libuv's thread pool (uv_queue_work), one job at a time; the live stream
 * keeps flowing until its result is back.  A timer carries a clip on, or
 * holds the last pose, while upstream is silent (one frame per period on a
 * clock of its own that starts when the silence is noticed, never a burst,
 * and for at most cfg.hold_ms after the avatar's last frame), runs the
 * schedule, and is the only other source of frames (through the publish
 * callback).  Silence is what the loop saw (net/looptime.h): counted to
 * the last poll of the sockets, never to now, so frames that waited behind
 * a busy callback go out late, as they came, and are never held in for.
 * Only after ticks, that is after upstream itself was silent, are its
 * catch-up frames (less than half a period after the last frame sent)
 * taken in without being sent again.
 *
 * Passthrough: with model "none", or when the model or the library cannot
 * be loaded (each reason logged once and shown in /status), the bridge
 * forwards live frames untouched and cue/arm answer why they cannot.
 * Everything here runs on the loop thread except the job's computation.
 */
#ifndef NET_SPLICER_H
#define NET_SPLICER_H

#include <cjson/cJSON.h>
#include <stdint.h>
#include <uv.h>

#include "net/bridge.h"
#include "src/axis/axis.h"
#include "src/base/config.h"
#include "src/splice/connector_api.h"
#include "src/splice/splice.h"

typedef struct net_splicer net_splicer;

/* A frame made without input (a tick): the bridge publishes it for avatar
 * id like a spliced frame. */
typedef void (*net_splice_publish_fn)(void *user, int id, const float *values, int nvalues,
                                      pnb_splice_state st, uint64_t now_ns);

/* Loads the model named by cfg through api (the connector's table, kept
 * for the splicer's life; NULL: passthrough), the joint map and the library
 * (falling back to passthrough with the reason when one cannot be loaded)
 * and starts the timer.  Returns 0, or -1 only when out of memory. */
int net_splicer_start(net_splicer **out, net_bridge *b, uv_loop_t *loop, const pnb_config *cfg,
                      const pnb_connector_api *api, net_splice_publish_fn publish, void *user,
                      pnb_err *err);

/* 1 when splicing is on (model and library loaded). */
int net_splicer_active(const net_splicer *s);

/* One upstream frame of ring avatar id (name as the ring knows it).
 * Returns the values to publish, with *same = 1 when they are f's own
 * (forward the raw bytes), and the state; f->values when passthrough;
 * NULL when the frame is one a tick already stood for (it arrived in the
 * burst after a silence): publish nothing. */
const float *net_splicer_frame(net_splicer *s, int id, const char *name,
                               const pnb_axis_frame *f, uint64_t now_ns, int *same,
                               pnb_splice_state *st);

/* Cues segment on avatar id (-1: the first avatar with frames).  *used
 * gets the avatar's name.  0 when the job is handed to the pool. */
int net_splicer_cue(net_splicer *s, const char *segment, int id, pnb_trigger trigger,
                    char *used, size_t cap, pnb_err *err);

/* Replaces the armed set (n = 0 disarms). */
int net_splicer_arm(net_splicer *s, const char *const *segments, int n, pnb_err *err);
cJSON *net_splicer_armed_json(const net_splicer *s);
/* The library for the console (GET /api/library): {"path", "description",
 * "segments":[{"name", "tags", "description", "seconds", "armed"}], "problems"};
 * the caller owns it, NULL when out of memory.  Without splicing the list is
 * empty and "reason" says why. */
cJSON *net_splicer_library_json(const net_splicer *s);

/* Loads the kata library again from its folder (the control channel's
 * reload and SIGHUP) on the loop thread, checks it and swaps it in; the
 * frames and clients go on meanwhile.  A library that does not load
 * cleanly (its index, any entry, no segment) is refused with the reason
 * and the old one stays.  Cues from then on use the new library; a clip
 * that plays (or a transition being computed) goes on to its end from the
 * old one, which is freed after; armed segments the new library lacks are
 * disarmed.  Returns what changed (library, segments, added, removed,
 * disarmed, playing_on, load_ms; the caller frees it), or NULL with err. */
cJSON *net_splicer_reload(net_splicer *s, pnb_err *err);

/* The "splice" object of /status: mode, reason, model, library, armed,
 * and the last transitions. */
cJSON *net_splicer_status_json(const net_splicer *s, uint64_t started_ns);
/* Adds "source", "state" and "segment" to avatar id's /status object;
 * source and state are "held" while a silent avatar's last pose is held,
 * "lost" once nothing is sent for it (hold_ms after its last frame). */
void net_splicer_avatar_json(const net_splicer *s, int id, cJSON *avatar);
/* Forgets avatar id, whose slot the bridge freed (it expired): its clock,
 * its splice state and a job in flight for it; a new avatar may take id. */
void net_splicer_forget(net_splicer *s, int id);
/* Counters for /metrics: transitions, failures, last connector ms. */
void net_splicer_counters(const net_splicer *s, uint64_t *transitions, uint64_t *failures,
                          double *connector_ms);

/* The next transition not yet taken, as a small JSON object for the
 * viewer's markers, into buf; 1 when there was one, else 0. */
int net_splicer_next_event(net_splicer *s, char *buf, size_t cap);

/* Stops the timer and waits for a job in flight; done(arg) once freed. */
void net_splicer_close(net_splicer *s, void (*done)(void *arg), void *arg);

#endif
