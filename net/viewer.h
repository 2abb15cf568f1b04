/* The live browser viewer (DESIGN §7): the page at / draws every avatar's
 * skeleton from a WebSocket at /ws and marks the transitions.  The bridge
 * calls the functions below on the loop thread for each output frame and
 * each transition; net/http.c serves the page and hands /ws over to
 * net/ws.c.
 *
 * Wire messages, server to browser (the browser sends none; pings and
 * pongs are the protocol's):
 *
 * - text {"type":"hello","version":"0.1.0","max_fps":60,"frame_format":1}
 *   first, on every connection; then the last transitions, oldest first.
 * - binary, one output frame of one avatar, little-endian:
 *       off  size        field
 *       0    u8          kind: 1 = frame (anything else: ignore the message)
 *       1    u8          source: 0 live, 1 transition, 2 clip, 255 other
 *       2    u16         njoints, J
 *       4    f64         t, seconds on the bridge's monotonic clock
 *       12   u8          L, bytes of the avatar name
 *       13   L bytes     avatar name (UTF-8, no NUL)
 *       13+L i16[J]      parent of each joint, -1 for the root
 *       ..   f32[J][3]   global joint positions x, y, z in cm, +Y up
 *   (the PN skeleton: 847 bytes for "Avatar00").  At most 60 frames a
 *   second per avatar reach a browser, the newest winning; a slow browser
 *   skips frames rather than queueing them (net/ws.h).
 * - text {"type":"transition","data":{...}}: a transition marker, data as
 *   given to net_viewer_event (avatar, segment, trigger, phase,
 *   connector_ms).
 *
 * Every function takes the HTTP server the daemon started, or NULL when
 * HTTP is off (then they do nothing).
 */
#ifndef NET_VIEWER_H
#define NET_VIEWER_H

#include <cjson/cJSON.h>
#include <stddef.h>
#include <stdint.h>

#include <uv.h>

#include "net/http.h"
#include "net/types.h"
#include "src/bvh/rotation.h"
#include "src/bvh/skeleton.h"

#define NET_VIEWER_MAX_FPS 60
#define NET_VIEWER_EVENTS 20   /* transitions replayed to a new browser */

/* 1 when at least one viewer is connected (the bridge skips the FK otherwise). */
int net_viewer_wanted(const net_http *h);

/* One output frame of one avatar: global joint positions in cm (+Y up), njoints entries,
   parents[j] the parent joint index (-1 root); source is "live", "transition" or "clip".
   Nothing is kept: the frame is encoded (or dropped by the 60 fps throttle) at once. */
void net_viewer_frame(net_http *h, const char *avatar, const pnb_vec3 *pos, const int *parents,
                      int njoints, const char *source, uint64_t t_ns);

/* A transition marker: a small JSON object text, e.g.
   {"avatar":"Avatar00","segment":"men-uchi","trigger":"cue","phase":0,"connector_ms":1.2}
   json is copied; text that is not a JSON object is refused with a log line. */
void net_viewer_event(net_http *h, const char *json);

/* The built-in PN skeleton for an Axis layout (with_disp 0 or 1), built on
 * first use and kept by the viewer until the server closes, with its parent
 * indices and FK scratch space (pos, rot: njoints entries, the viewer's,
 * overwritten by the next call).  For the bridge's FK: no allocation per
 * frame.  Returns 0, or -1 when h is NULL or out of memory. */
typedef struct net_viewer_fk {
    const pnb_skeleton *skel;
    const int *parents;
    pnb_vec3 *pos;
    pnb_quat *rot;
} net_viewer_fk;
int net_viewer_pn_fk(net_http *h, int with_disp, net_viewer_fk *out);

/* {"clients":N,"accepted":...,"frames_sent":...,"frames_skipped":...} for
 * /status; the caller owns it.  NULL when h is NULL or out of memory. */
cJSON *net_viewer_status_json(const net_http *h);

/* ---- internal to net/: the HTTP server's side ----------------------------- */

typedef struct net_viewer net_viewer;
typedef struct net_ws_hub net_ws_hub;

/* The viewer of an HTTP server (net/http.c); NULL when it has none. */
net_viewer *net_http_viewer(const net_http *h);

/* A viewer with its WebSocket hub on loop, logging to log; NULL when out of
 * memory.  The HTTP server owns it (net_viewer_close). */
net_viewer *net_viewer_new(uv_loop_t *loop, net_logger log);
/* The hub that /ws upgrades join. */
net_ws_hub *net_viewer_hub(net_viewer *v);
/* Closes the hub and the viewer's timer; done(arg) runs once v is freed. */
void net_viewer_close(net_viewer *v, void (*done)(void *arg), void *arg);

/* The page's files, embedded at build time from net/www/ (the generated
 * www_assets.c): path "/index.html", "/viewer.js", ... */
typedef struct net_www_asset {
    const char *path;
    const char *content_type;
    const unsigned char *data;
    size_t len;
} net_www_asset;
extern const net_www_asset net_www_assets[];
extern const size_t net_www_nassets;

/* The asset served at an HTTP path ("/" is "/index.html"), or NULL. */
const net_www_asset *net_viewer_asset(const char *path);

#endif
