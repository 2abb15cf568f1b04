/* Raw stream captures: the bytes a TCP client received, with their arrival
 * times, so that `pnbridge play --raw` can replay them exactly.
 *
 * File format (all integers little-endian, no padding):
 *
 *   magic    8 bytes  "PNBRAW1\n"
 *   then any number of records, each:
 *     t_ns   u64      arrival time in nanoseconds on a monotonic clock,
 *                     counted from the start of the capture (the moment the
 *                     recorder connected); never decreases from one record
 *                     to the next
 *     len    u32      number of payload bytes, 1..NET_RAWCAP_MAX_RECORD
 *     data   len bytes, exactly as one read() returned them
 *
 * There is no footer and no record count, so a capture that was cut off by
 * a crash is still readable: a truncated last record is reported (the
 * reader sets `truncated`) and ignored, every complete record before it is
 * kept.  One record is one read from the socket; its bytes may hold part of
 * a frame, one frame or several, exactly as TCP delivered them.
 *
 * Pure stdio and POSIX threads, no libuv: `pnbridge record --raw` writes
 * through net_rawcap_async (below), whose thread does the stdio, so the
 * loop never waits for the disk.
 */
#ifndef NET_RAWCAP_H
#define NET_RAWCAP_H

#include <stdint.h>
#include <stdio.h>

#include "src/base/common.h"

#define NET_RAWCAP_MAGIC "PNBRAW1\n"
#define NET_RAWCAP_MAGIC_LEN 8
#define NET_RAWCAP_RECORD_HEADER 12        /* u64 t_ns + u32 len */
#define NET_RAWCAP_MAX_RECORD (16u << 20)  /* larger records are rejected as damage */

typedef struct net_rawcap_writer {
    FILE *f;              /* owned */
    uint64_t last_t_ns;   /* to keep times non-decreasing */
    uint64_t records;     /* records written */
    uint64_t bytes;       /* payload bytes written */
} net_rawcap_writer;

/* Creates (truncates) path and writes the magic.  On success w owns the
 * file until net_rawcap_writer_close; on failure w is zeroed and err set. */
int net_rawcap_writer_open(net_rawcap_writer *w, const char *path, pnb_err *err);
/* Appends one record of len (1..NET_RAWCAP_MAX_RECORD) bytes at t_ns since
 * the capture's start; a t_ns earlier than the previous record's is raised
 * to it so the file stays ordered.  data is only read during the call. */
int net_rawcap_writer_append(net_rawcap_writer *w, uint64_t t_ns, const void *data,
                             size_t len, pnb_err *err);
/* Pushes buffered records to the kernel (fflush). */
int net_rawcap_writer_flush(net_rawcap_writer *w, pnb_err *err);
/* Flushes and closes the file; w is zeroed.  Safe on a zeroed writer.
 * Returns -1 (err) if the final flush or close failed. */
int net_rawcap_writer_close(net_rawcap_writer *w, pnb_err *err);

/* The writer on a thread of its own, so that a slow disk never stalls the
 * loop that reads the stream: append copies the record into a queue of at
 * most queue_bytes (header included) and returns; the thread writes what
 * is queued and pushes it to the kernel (fflush) at least every 50 ms.
 * When the disk falls behind and the queue is full, a record is dropped,
 * not waited for, and counted (the capture then no longer replays
 * exactly; the caller says so).  Test knob: PNB_RAW_TEST_DELAY_MS in the
 * environment makes each fflush that long, as a slow disk would.  One
 * caller thread (the loop); the thread is the writer's only other user. */
typedef struct net_rawcap_async net_rawcap_async;

/* Takes the open writer w (zeroed here; the thread owns the file from now
 * on) and starts the thread.  On failure w is closed and err set. */
int net_rawcap_async_start(net_rawcap_async **out, net_rawcap_writer *w, size_t queue_bytes,
                           pnb_err *err);
/* Queues one record, as net_rawcap_writer_append takes it (data copied).
 * Returns 0; 1 when the queue is full (dropped and counted); -1 with err
 * for a bad length, or once the thread met a write error (its message). */
int net_rawcap_async_append(net_rawcap_async *a, uint64_t t_ns, const void *data, size_t len,
                            pnb_err *err);
/* -1 with the first write error once the thread met one, else 0. */
int net_rawcap_async_poll(net_rawcap_async *a, pnb_err *err);
/* Records dropped so far for a full queue. */
uint64_t net_rawcap_async_dropped(net_rawcap_async *a);
/* Writes what is queued, closes the file, joins the thread and frees a
 * (NULL: nothing).  Blocks for the disk: for the end of a run.  Returns 0,
 * or -1 with the first error. */
int net_rawcap_async_close(net_rawcap_async *a, pnb_err *err);

typedef struct net_rawcap_reader {
    FILE *f;              /* owned */
    char path[256];       /* for messages */
    uint8_t *buf;         /* owned; holds the current record's payload */
    size_t buf_cap;
    uint64_t last_t_ns;
    uint64_t records;     /* complete records returned since open or rewind */
    int truncated;        /* 1 once a cut-off last record was met */
} net_rawcap_reader;

/* Opens path and checks the magic.  On success r owns the file until
 * net_rawcap_reader_close; on failure r is zeroed and err set ("not a raw
 * capture" when the magic differs). */
int net_rawcap_reader_open(net_rawcap_reader *r, const char *path, pnb_err *err);
/* Reads the next record: returns 1 and sets *t_ns, *data (borrowed from r,
 * valid until the next call, rewind or close) and *len; returns 0 at the end
 * of the file (also after a truncated last record, with r->truncated = 1);
 * returns -1 with err on a read error, a zero or oversized length, or a time
 * that goes backwards. */
int net_rawcap_reader_next(net_rawcap_reader *r, uint64_t *t_ns, const uint8_t **data,
                           size_t *len, pnb_err *err);
/* Goes back to the first record (for looping). */
int net_rawcap_reader_rewind(net_rawcap_reader *r, pnb_err *err);
/* Closes the file and frees the buffer; r is zeroed.  Safe on a zeroed reader. */
void net_rawcap_reader_close(net_rawcap_reader *r);

#endif
