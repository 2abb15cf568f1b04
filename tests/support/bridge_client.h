/* Driving a `pnbridge run` from a test: the startup line, one
 * control-channel request, and a splicing bridge with two clients.  Part of
 * the pnbtest library (tests/support), on tests/support/play_client.h. */
#ifndef PNB_TESTS_BRIDGE_CLIENT_H
#define PNB_TESTS_BRIDGE_CLIENT_H

#include "tests/support/play_client.h"

/* Waits up to 15 s for the bridge's startup line; returns its first
 * listener port, or -1 (with the bridge's stderr printed). */
int bc_wait_run(pc_proc *p);

/* One control request (a line without its newline) to 127.0.0.1:port; the
 * reply line into buf (NUL-terminated).  Returns 0, or -1 without a reply
 * within 5 s. */
int bc_control(int port, const char *req, char *buf, size_t cap);

/* A splicing bridge on a running `pnbridge play` (port play_port) for
 * end-to-end tests: `run` with the model and kata library, a binary
 * listener and a control port, then one client on the bridge (b) and one
 * straight on play (d), each with its decoder and stream. */
typedef struct splice_rig {
    pc_proc run;
    int cport, bport;
    int fb, fd;
    pnb_axis_decoder *db, *dd;
    pc_stream sb, sd;
} splice_rig;

/* extra: further `run` options (NULL-terminated, or NULL).  Returns 0, or
 * -1 when the bridge did not start (it is stopped then). */
int splice_rig_start(splice_rig *r, int play_port, const char *model, const char *library,
                     const char *const *extra);

/* Reads both clients for ms milliseconds. */
void splice_rig_pump(splice_rig *r, int ms);

/* The upstream for a rig: a looping binary `pnbridge play` of a take of
 * frames frames at rate (sf_write_take, style 0) written as live.bvh into
 * the folder sf_library_dir(tag) makes, whose path goes into dir.  0, or
 * -1 (nothing left running) with the reason printed. */
int splice_rig_play(pc_proc *play, const char *tag, char *dir, size_t cap, int frames,
                    double rate);

/* Closes the clients and stops the bridge; returns pc_stop's result. */
int splice_rig_stop(splice_rig *r);

/* Frees the streams and decoders (after splice_rig_stop). */
void splice_rig_free(splice_rig *r);

#endif
