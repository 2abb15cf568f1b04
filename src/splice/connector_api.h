/* The connector as the live splice sees it: a const table of functions and
 * an opaque runtime, so that the layer that runs the splice on the loop
 * (net/splicer.c) never includes the model, and the model never includes
 * the loop.  model/ implements it (nn_connector_api, model/runtime_api.h);
 * the application hands that table to the bridge (net_daemon_hooks), and a
 * bridge without one forwards live frames only.
 *
 * The contract of each entry is the one of the model function it stands
 * for (model/infer.h); the table only fixes the types.  Positions are
 * (frames, 21 * 3) floats in cm, as pnb_jointmap_apply gives them.  One
 * runtime per thread: the splicer loads it on the loop thread and calls
 * connect from one pool thread, one job at a time.
 */
#ifndef PNB_CONNECTOR_API_H
#define PNB_CONNECTOR_API_H

#include "src/base/common.h"

/* A loaded model and its buffers; only the implementation knows its shape. */
typedef struct pnb_connector pnb_connector;

typedef struct pnb_connector_api {
    /* Loads the model file at path into *out (freed with release); 0, or
     * -1 with a one-line message and *out = NULL. */
    int (*load)(pnb_connector **out, const char *path, pnb_err *err);
    /* Frees it; NULL is fine. */
    void (*release)(pnb_connector *c);
    /* Context frames connect needs on each side at this stream rate, or -1
     * for a rate it cannot take. */
    int (*context_frames)(const pnb_connector *c, double rate);
    /* The longest gap in stream frames it fills at this rate, or -1. */
    int (*max_gap)(const pnb_connector *c, double rate);
    /* Fills z (gap, 63) between x1 (n1, 63) and x2 (n2, 63), all at rate;
     * 0, or -1 with a one-line message (z untouched).  Never allocates. */
    int (*connect)(pnb_connector *c, const float *x1, int n1, const float *x2, int n2,
                   double rate, int gap, float *z, pnb_err *err);
    /* Mirror and reverse averaging: on or off, and what is set.  reverse
     * right after load is the model's own default. */
    void (*set_mirror)(pnb_connector *c, int on);
    int (*mirror)(const pnb_connector *c);
    void (*set_reverse)(pnb_connector *c, int on);
    int (*reverse)(const pnb_connector *c);
    /* The gate over the network's fill (model/gate.h): on (the default
     * after load) or off, and what is set. */
    void (*set_gate)(pnb_connector *c, int on);
    int (*gate)(const pnb_connector *c);
    /* Threads the implementation may start for one connect (process-wide);
     * the splicer asks for 1, since connect already runs beside the loop. */
    void (*set_threads)(int n);
} pnb_connector_api;

#endif
