/* The connection layer: every TCP server of net/ (the downstream fan-out,
 * `pnbridge play`'s broadcast server, the control channel, HTTP and the
 * WebSocket viewers on it) accepts, writes and closes through this file.
 *
 * Invariants (asserted in net/conn.c; a build without NDEBUG checks them):
 * - One write in flight per connection.  A write starts only when none is in
 *   flight (assert(!c->writing) before uv_write, as h2o asserts its
 *   `_cb.write == NULL`); what is sent meanwhile waits in the connection's
 *   queue and goes out together in the next write (one writev, at most
 *   NET_CONN_GATHER messages).
 * - A message (net_msg) is shared, never copied per connection: every queue
 *   and write that holds it holds one reference, and the last unref frees
 *   it.  Its bytes never change after the first send.
 * - The queue's limits apply while a write is in flight: past them a
 *   connection skips to the newest message (its queue is dropped, whole
 *   messages only), drops its oldest messages, or is closed, as its listener
 *   says.  Unsent bytes past backlog_bytes always close it.
 * - A connection closes once: net_conn_close is idempotent, the first reason
 *   is the one counted and handed to on_close, and on_close runs exactly once
 *   per accepted connection, before the handle closes.  Nothing is sent and
 *   no callback but on_free runs after it.
 * - Memory: a connection is freed only in its handle's close callback, after
 *   libuv cancelled the write in flight (whose callback runs first and
 *   releases its messages).  The owner's per-connection state lives in the
 *   same allocation (conn_size, with net_conn as its first member); on_free
 *   releases what it points to.
 * - Counting: the listener counts every accept, refusal and closing by
 *   reason; its connections count toward max_conns from accept until
 *   closing begins.  With max_preauth set, a connection is first
 *   unauthenticated: it counts toward max_preauth instead, and toward
 *   max_conns once net_conn_authed admits it, so connections that never
 *   authenticate cannot take an authenticated peer's place.
 * - Admission: an accept over max_per_ip (its address's connections) or
 *   over max_preauth makes room by closing (NET_DISC_LIMIT) the oldest
 *   unauthenticated connection of that address, or of the address holding
 *   the most unauthenticated ones; only when there is none is the
 *   newcomer refused.  A peer that connects and authenticates at once
 *   therefore always gets in, however many idle connections others hold.
 * - File descriptors: with a budget set (net_conn_fd_budget), an accept
 *   that would leave fewer than its listener's fd_reserve descriptors free
 *   is refused ("fds"), so readers are refused before control and HTTP
 *   find none.  A refused connection gets the listener's refusal bytes
 *   (if the socket takes them at once) and is closed; it never reaches the
 *   owner, only on_refuse.
 * - Deadlines (a write timeout, the owner's deadline, a pre-authentication
 *   deadline, the linger of a graceful close) are checked by one timer per
 *   listener every tick_ms, so they hold to within that tick; the timer
 *   runs only while the listener has connections.
 * - Everything runs on the loop thread; nothing here blocks or allocates per
 *   write beyond the queue's growth.
 */
#ifndef NET_CONN_H
#define NET_CONN_H

#include <stddef.h>
#include <stdint.h>
#include <uv.h>

#include "net/types.h"

#define NET_CONN_GATHER 64        /* messages per writev */
#define NET_CONN_PEER_MAX 64

/* ---- messages ----------------------------------------------------------- */

typedef struct net_msg_pool net_msg_pool;

typedef struct net_msg {
    uint32_t refs;
    uint32_t flags;               /* private */
    size_t len;                   /* bytes to send, from data */
    size_t cap;                   /* room at data when the message owns it */
    uint64_t stamp_ns;            /* the owner's (the fan-out: upstream arrival) */
    char *data;
    net_msg_pool *pool;           /* private */
    struct net_msg *next_free;    /* private */
    char room[];
} net_msg;

/* A message with cap bytes of room at data (len 0: fill and set len).
 * Reference count 1, the caller's.  NULL when out of memory. */
net_msg *net_msg_new(size_t cap);
/* A message of data[0..len), which it takes (freed with free() by the last
 * unref, or at once when this fails).  NULL when out of memory. */
net_msg *net_msg_take(char *data, size_t len);
/* A message of data[0..len), which must outlive every write (static data). */
net_msg *net_msg_static(const void *data, size_t len);
net_msg *net_msg_ref(net_msg *m);
/* Drops one reference; the last frees the message (or returns it to its
 * pool).  NULL is ignored. */
void net_msg_unref(net_msg *m);

/* Recycles messages of up to cap bytes (at most keep of them), for a
 * stream of same-sized frames.  The pool is freed by net_msg_pool_free once
 * every message it gave is back. */
net_msg_pool *net_msg_pool_new(size_t cap, int keep);
/* A message with room for len bytes: recycled when len <= cap. */
net_msg *net_msg_pool_get(net_msg_pool *p, size_t len);
void net_msg_pool_free(net_msg_pool *p);

/* ---- listeners and connections ------------------------------------------ */

typedef enum net_overflow {
    NET_OVERFLOW_DROP_OLDEST = 0, /* drop the oldest whole queued messages */
    NET_OVERFLOW_CLOSE = 1,       /* close the connection (counted as backlog) */
    NET_OVERFLOW_SKIP = 2         /* drop every queued message: skip to the newest */
} net_overflow;

/* The slow-client and admission limits of one listener; 0 is "no limit"
 * everywhere. */
typedef struct net_conn_limits {
    int max_conns;                /* at once; the next is refused */
    int max_per_ip;               /* at once from one peer address */
    size_t queue_max;             /* messages waiting behind the write in flight */
    size_t queue_bytes;           /* bytes waiting behind the write in flight */
    net_overflow overflow;        /* what passing queue_max or queue_bytes does */
    size_t backlog_bytes;         /* unsent bytes (net_conn_unsent) that close */
    uint64_t write_timeout_ms;    /* a write in flight longer closes (timeout) */
    uint64_t input_per_s;         /* bytes a second the peer may send (then on_flood) */
    uint64_t auth_ms;             /* from accept until net_conn_authed, else closed (timeout) */
    int max_preauth;              /* unauthenticated at once (their own pool, see above);
                                     0: every connection is admitted as authenticated */
    int fd_reserve;               /* descriptors left free after an accept (with a budget) */
    int sndbuf;                   /* kernel send buffer, bytes; 0 = the system's */
    int nodelay;                  /* 1: no Nagle delay */
    int try_write;                /* 1: a batch goes to the kernel at once when it takes it,
                                     without a write request (no on_drain for it) */
    unsigned tick_ms;             /* deadline checks; 0 = 250 */
} net_conn_limits;

typedef struct net_listener net_listener;
typedef struct net_conn net_conn;

/* The owner's side.  Every hook may be NULL.  Hooks given a connection may
 * send on it or close it; none may free it. */
typedef struct net_conn_ops {
    /* Accepted and counted; the peer's name is set. */
    void (*on_open)(net_conn *c);
    /* Bytes the peer sent (valid during the call).  NULL: discarded. */
    void (*on_read)(net_conn *c, const char *data, size_t len);
    /* The peer's FIN (reading has stopped).  NULL: closed (closed). */
    void (*on_eof)(net_conn *c);
    /* A write request finished and nothing is queued: the owner may send
     * what it gathered.  Never called from inside a send or a flush. */
    void (*on_drain)(net_conn *c);
    /* The owner's deadline (net_conn_set_deadline) passed.  NULL: closed
     * (timeout). */
    void (*on_deadline)(net_conn *c);
    /* The peer sent more than input_per_s in a second.  NULL: closed
     * (input). */
    void (*on_flood)(net_conn *c);
    /* A batch of n messages (bytes in all) is handed to the kernel. */
    void (*on_sent)(net_conn *c, net_msg *const *msgs, int n, size_t bytes);
    /* n queued messages were dropped for slowness; first: the first drop
     * since the queue last emptied. */
    void (*on_drop)(net_conn *c, int n, int first);
    /* Closing begins, once (why: the first reason; net_conn_error has the
     * libuv error behind an error). */
    void (*on_close)(net_conn *c, net_disc_reason why);
    /* The handle is closed; release what the owner's state points to (the
     * connection itself is freed right after).  It runs for every
     * connection, refused ones too, whose owner state is then all zeroes. */
    void (*on_free)(net_conn *c);
    /* A connection was refused (why: "max_conns", "max_per_ip", "fds",
     * or, peer "?", libuv's name of an accept error such as "EMFILE"). */
    void (*on_refuse)(net_listener *l, const char *peer, const char *why);
} net_conn_ops;

typedef struct net_listener_opts {
    const char *host;             /* an IP literal, or a name when resolve is 1 */
    int port;                     /* 0 picks a free port */
    int resolve;                  /* 1: a name is looked up once, now (blocking) */
    int dual_stack;               /* 1: an IPv6 address also takes IPv4 peers */
    net_conn_limits lim;
    const char *refusal;          /* bytes a refused peer gets; copied; NULL: none */
    size_t refusal_len;
    const net_conn_ops *ops;      /* static, or alive until the listener is done */
    void *user;
    size_t conn_size;             /* >= sizeof(net_conn); the owner's struct, net_conn first */
    size_t read_buf;              /* bytes read at once; 0 = 16384 */
} net_listener_opts;

/* Binds and listens on loop.  On failure err reads "cannot listen on
 * HOST:PORT: why" (code PNB_E_INUSE when the address is taken) and *out
 * is NULL; a handle may still be closing, so run the loop before
 * uv_loop_close.  opts is copied (not what ops points to). */
int net_listener_start(net_listener **out, uv_loop_t *loop, const net_listener_opts *opts,
                       pnb_err *err);

/* Stops accepting and closes every connection: at once (why, usually
 * shutdown) when flush_ms is 0, else each after what is queued for it and a
 * FIN, those not done within flush_ms at once.  done(arg) runs once every
 * handle is closed and l freed. */
void net_listener_close(net_listener *l, net_disc_reason why, unsigned flush_ms,
                        void (*done)(void *arg), void *arg);

void *net_listener_user(const net_listener *l);
uv_loop_t *net_listener_loop(const net_listener *l);
/* "HOST:PORT" bound ("[HOST]:PORT" for IPv6), and the port alone. */
const char *net_listener_address(const net_listener *l);
int net_listener_port(const net_listener *l);
/* Changes the cap per address for the accepts to come (0: none). */
void net_listener_set_max_per_ip(net_listener *l, int n);
/* Connections counted now (accepted, not closing). */
int net_listener_count(const net_listener *l);
/* The listener's connections, closing ones too: the first, then each next. */
net_conn *net_listener_first(const net_listener *l);
net_conn *net_conn_next(const net_conn *c);

typedef struct net_listener_stats {
    uint64_t accepted;
    uint64_t refused;             /* all refusals, those below included */
    uint64_t refused_fds;         /* refused to keep the descriptor reserve */
    uint64_t accept_errors;       /* accepts that failed (EMFILE, ENFILE, ...) */
    uint64_t evicted;             /* unauthenticated connections closed to make room */
    uint64_t closed[NET_DISC_NREASONS];
} net_listener_stats;
const net_listener_stats *net_listener_get_stats(const net_listener *l);

/* The connection.  Its fields are the layer's; owners use the functions. */
struct net_conn {
    uv_tcp_t tcp;                 /* data = the conn */
    uv_write_t wreq;
    uv_shutdown_t sreq;
    net_listener *l;
    net_conn *prev, *next;
    net_msg **q;                  /* ring of queued messages (qcap, a power of 2) */
    size_t qcap, qhead, qlen, qbytes;
    net_msg *fly[NET_CONN_GATHER];/* the write in flight */
    int nfly;
    uint64_t write_start_ns;
    uint64_t deadline_ns, auth_deadline_ns, linger_ns;
    uint64_t in_window_ns, in_window_bytes, input_per_s;
    uint64_t connected_ns, msgs_sent, bytes_sent, dropped;
    int writing, reading, eof, finishing, shut, closing, counted, dropping;
    int preauth;                  /* counted in the unauthenticated pool */
    int fd_counted;               /* counted in the descriptor budget */
    int error;                    /* the libuv error that closed it, or 0 */
    char peer[NET_CONN_PEER_MAX]; /* "HOST:PORT" */
    char ip[NET_CONN_PEER_MAX];   /* "HOST", for per-address caps */
};

net_listener *net_conn_listener(const net_conn *c);
const char *net_conn_peer(const net_conn *c);
int net_conn_error(const net_conn *c);
int net_conn_is_closing(const net_conn *c);
/* 1 once net_conn_finish was called (nothing more is sent or read). */
int net_conn_is_finishing(const net_conn *c);
/* 1 once the peer's FIN came. */
int net_conn_eof(const net_conn *c);
/* 1 while a write request is in flight. */
int net_conn_writing(const net_conn *c);
/* Messages queued behind the write in flight. */
size_t net_conn_queued(const net_conn *c);
/* Bytes not yet taken by the kernel: queued, and what the write in flight
 * has left. */
size_t net_conn_unsent(const net_conn *c);
uint64_t net_conn_connected_ns(const net_conn *c);
/* Messages and bytes handed to the kernel, and messages dropped. */
uint64_t net_conn_msgs_sent(const net_conn *c);
uint64_t net_conn_bytes_sent(const net_conn *c);
uint64_t net_conn_dropped(const net_conn *c);

/* Queues a reference to m (the caller keeps its own) under the queue's
 * limits; may close c.  Nothing is written until net_conn_flush.  Ignored
 * once c is closing or finishing, and for an empty m. */
void net_conn_send(net_conn *c, net_msg *m);
/* Starts a write of the queue when none is in flight. */
void net_conn_flush(net_conn *c);
/* Sends data now if the socket takes all of it at once and nothing is
 * queued or in flight; returns 0, or a negative libuv error (UV_EAGAIN). */
int net_conn_try_send(net_conn *c, const void *data, size_t len);

/* Pauses and resumes reading (a server answering one request at a time). */
void net_conn_read_stop(net_conn *c);
void net_conn_read_start(net_conn *c);
/* The owner's deadline, ms from now (0 clears it): on_deadline then. */
void net_conn_set_deadline(net_conn *c, uint64_t ms);
/* The peer has authenticated: the listener's auth_ms no longer applies
 * and the connection moves to the authenticated pool.  Returns 0, or -1
 * when that pool is full (max_conns): the caller then tells the peer and
 * closes.  A connection already authenticated returns 0. */
int net_conn_authed(net_conn *c);
/* 1 once the connection is in the authenticated pool. */
int net_conn_is_authed(const net_conn *c);
/* Changes this connection's input cap (bytes a second; 0: none). */
void net_conn_set_input_limit(net_conn *c, uint64_t per_s);
/* The kernel's send buffer for this connection. */
void net_conn_set_sndbuf(net_conn *c, int bytes);

/* Closes at once (idempotent): counted under why, on_close, then the
 * handle's close and on_free. */
void net_conn_close(net_conn *c, net_disc_reason why);
/* Closes gracefully: what is queued goes out, then a FIN; input is read and
 * discarded until the peer's FIN, for at most linger_ms (0: close once the
 * FIN is out), so the last reply is not lost to a RST.  Counted as closed. */
void net_conn_finish(net_conn *c, uint64_t linger_ms);

/* The process's descriptor budget, shared by every listener: limit
 * descriptors in all, base of them in use by other things than
 * connections (measured by the caller).  limit 0 turns the check off (the
 * default).  Accepted connections are counted from then on. */
void net_conn_fd_budget(int limit, int base);
/* Connections open now, over every listener. */
int net_conn_fds_open(void);

/* Admission counts over every listener since the start. */
typedef struct net_admission_totals {
    uint64_t refused_max_conns, refused_per_ip, refused_fds;
    uint64_t accept_errors;       /* accepts that failed (EMFILE, ...) */
    uint64_t evicted;             /* unauthenticated connections closed to make room */
} net_admission_totals;
void net_conn_admission_totals(net_admission_totals *t);

/* One log line per period at most, with a count of what it stands for. */
typedef struct net_ratelog {
    uint64_t last_ns;             /* when the last line was written; 0: never */
    uint64_t held;                /* events since then, not yet written */
} net_ratelog;
/* Counts one event at now; returns the count to write (this one and those
 * held back) when a line is due (period_ms since the last), else 0. */
uint64_t net_ratelog_hit(net_ratelog *r, uint64_t now_ns, uint64_t period_ms);
/* The count held back when the period has passed since the last line (for
 * a timer that writes what was held), else 0. */
uint64_t net_ratelog_flush(net_ratelog *r, uint64_t now_ns, uint64_t period_ms);

/* host as a literal address, or else (names) through one blocking lookup
 * of socktype (SOCK_STREAM, SOCK_DGRAM), with port set: for start-up only,
 * before the loop serves anyone.  0, 1 when host is not a literal and names
 * is 0, or a negative libuv error. */
int net_resolve(uv_loop_t *loop, const char *host, int port, int names, int socktype,
                struct sockaddr_storage *ss);

/* "HOST:PORT" of a connected peer ("[HOST]:PORT" for IPv6) into buf, and
 * its address alone into ip (may be NULL); "?" when unknown. */
void net_peer_name(const uv_tcp_t *tcp, char *buf, size_t cap, char *ip, size_t ipcap);

/* A duration in ms from the environment variable name when it holds a whole
 * number in [1, 86400000], else def.  For tests only: they shorten the
 * daemon's timeouts with it. */
uint64_t net_env_ms(const char *name, uint64_t def);

#endif
