/* What the end-to-end tests that run the pnbridge binary share: start it
 * with its stderr in a file, find the port it listens on from its startup
 * line, pick free loopback ports, connect plain blocking sockets, and
 * collect decoded frames with their arrival times.  Part of the pnbtest
 * library (tests/support); not thread-safe (pc_collect, pc_pump and
 * pc_free_port keep static state).
 */
#ifndef PNB_TESTS_PLAY_CLIENT_H
#define PNB_TESTS_PLAY_CLIENT_H

#include <arpa/inet.h>
#include <errno.h>
#include <fcntl.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <poll.h>
#include <signal.h>
#include <spawn.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <time.h>
#include <unistd.h>

#include "src/axis/axis.h"

extern char **environ;

/* CLOCK_MONOTONIC in ns, and a sleep of ms milliseconds. */
uint64_t pc_now_ns(void);
void pc_sleep_ms(int ms);

/* The scratch folder for this test (created), from PNB_TEST_TMP. */
const char *pc_tmpdir(void);

/* The resident set of a process in kB (VmRSS), or -1. */
long pc_rss_kb(pid_t pid);

/* The binary under test: $PNB_BINARY, else ./pnbridge. */
const char *pc_binary(void);

typedef struct pc_proc {
    pid_t pid;
    char errpath[1200];   /* the child's stderr */
    int port;             /* from the startup line, or 0 */
    int status;           /* wait status once reaped */
    int reaped;
} pc_proc;

/* Reads the child's stderr file into buf (NUL-terminated). */
size_t pc_read_stderr(const pc_proc *p, char *buf, size_t cap);

/* Starts argv (NULL-terminated; argv[0] looked up on PATH unless it holds
 * a slash) with stdout on /dev/null and stderr in TMP/tag.err; 0, or -1
 * with the reason printed. */
int pc_spawn_argv(pc_proc *p, const char *tag, const char *const *argv);

/* Starts `pnbridge ARGS...` (args NULL-terminated, without the binary) with
 * stderr in TMP/tag.err.  With wait_port, waits up to 10 s for the
 * "play: serving ... on HOST:PORT" line and parses the port; returns 0 when
 * it came (or when not waiting), -1 otherwise. */
int pc_spawn(pc_proc *p, const char *tag, const char *const *args, int wait_port);

/* Waits up to timeout_ms for a whole line holding needle on the child's
 * stderr: 0 when it came, -1 when the child exited first (its stderr is
 * printed then) or the time ran out. */
int pc_wait_line(pc_proc *p, const char *needle, int timeout_ms);

/* Waits up to timeout_ms for the child to exit; returns its exit code, or
 * -1 if it is still running (then it is killed) or died by a signal. */
int pc_wait(pc_proc *p, int timeout_ms);

/* Sends sig (when the child still runs), then pc_wait. */
int pc_stop(pc_proc *p, int sig, int timeout_ms);

/* A free loopback port, or -1.  With fd NULL the probing socket stays
 * bound, so that the next calls give other ports, until pc_release_ports
 * (call it before the ports are handed to a process).  With fd, the bound
 * socket (SO_REUSEADDR) is the caller's, to listen on and close. */
int pc_free_port(int *fd);

/* Closes the sockets pc_free_port kept bound. */
void pc_release_ports(void);

/* Asks the kernel to stamp each received chunk on fd (SO_TIMESTAMPNS), for
 * pc_recv_stamped.  Returns 0 or -1. */
int pc_stamp_receives(int fd);

/* recv() into buf (cap bytes); *at gets the kernel's receive time of the
 * chunk in ns (CLOCK_REALTIME) when fd stamps receives, else the time of
 * the call's return.  A reader that is itself late to read then still
 * sees when the bytes arrived.  Returns recv's result. */
ssize_t pc_recv_stamped(int fd, void *buf, size_t cap, uint64_t *at);

/* A blocking TCP connection to 127.0.0.1:port, or -1.  rcvbuf > 0 shrinks
 * the receive buffer (a slow client).  The caller closes it. */
int pc_connect(int port, int rcvbuf);

/* One received frame, copied out of the decoder. */
typedef struct pc_frame {
    uint64_t t_ns;            /* arrival of the read that completed it */
    pnb_axis_format format;
    uint32_t avatar_index, frame_index;
    int has_frame_index, with_disp, with_ref, nvalues;
    char name[PNB_AXIS_NAME_MAX];
    float *values;            /* (nvalues) owned */
    uint8_t header[PNB_AXIS_HEADER_SIZE]; /* binary frames: the raw header */
} pc_frame;

/* The frames of one connection, in arrival order; pc_stream_free frees
 * them.  Zero-initialise before use. */
typedef struct pc_stream {
    pc_frame *f;
    size_t n, cap;
    uint64_t bytes;
    uint64_t t_now;           /* arrival time of the chunk being decoded */
    uint64_t nul_bytes;       /* NUL bytes seen anywhere in text streams */
    int eof;                  /* the server closed the connection */
    size_t max_frames;        /* stop after this many (0: no limit) */
} pc_stream;

/* A pnb_axis_frame_cb that appends fr to the pc_stream user, stamped with
 * its t_now; 1 (stop) when memory runs out. */
int pc_on_frame(void *user, const pnb_axis_frame *fr);

/* Reads from fd into s until EOF, until max_frames frames, or until
 * timeout_ms passes without data.  Returns 0, or -1 on a decoder error. */
int pc_collect(int fd, pnb_axis_decoder *d, pc_stream *s, int timeout_ms);

/* One poll over n sockets (up to 8): whatever each has is read and decoded
 * into its stream, stamped with the read's time.  Waits at most
 * timeout_ms for the first data. */
void pc_pump(int n, const int *fds, pnb_axis_decoder *const *ds, pc_stream *const *ss,
             int timeout_ms);

/* Frees the frames of s and zeroes it. */
void pc_stream_free(pc_stream *s);

#endif
