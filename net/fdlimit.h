/* The process's file-descriptor limit, set up once at the daemon's start:
 * the soft limit raised to the hard one, the descriptors already open
 * counted, and the budget handed to the connection layer (net/conn.h), so
 * that client accepts are refused while control and HTTP still have their
 * reserve, instead of every accept failing with EMFILE. */
#ifndef NET_FDLIMIT_H
#define NET_FDLIMIT_H

#include <stddef.h>

typedef struct net_fd_report {
    long before;               /* the soft limit found */
    long limit;                /* the soft limit now */
    long hard;                 /* the hard limit (-1: unlimited) */
    int base;                  /* descriptors open at the time */
    long need;                 /* what the caps need: base + conns */
} net_fd_report;

/* Raises the soft limit (as far as the hard limit and the kernel's
 * nr_open allow), counts the open descriptors and sets the budget.
 * conns: the connections the configured caps allow in all.  Fills r; 1
 * when the limit is below r->need (the caller warns), else 0. */
int net_fd_setup(long conns, net_fd_report *r);

/* The /metrics lines of the admission counts (net_conn_admission_totals)
 * and the descriptors, into buf (cap bytes, NUL-terminated, cut when
 * short).  Returns buf. */
char *net_admission_metrics(char *buf, size_t cap);

#endif
