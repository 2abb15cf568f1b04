/* The descriptor limit: see net/fdlimit.h. */
#include "net/fdlimit.h"

#include <dirent.h>
#include <fcntl.h>
#include <stdio.h>
#include <sys/resource.h>
#include <unistd.h>

#include "net/conn.h"

/* Descriptors open now: /proc/self/fd where there is one (its own
 * descriptor not counted), else every number below the limit probed. */
static int count_open(long limit)
{
    DIR *d = opendir("/proc/self/fd");
    if (d) {
        int n = 0;
        struct dirent *e;
        while ((e = readdir(d)) != NULL)
            if (e->d_name[0] != '.') n++;
        closedir(d);
        return n > 0 ? n - 1 : 0;
    }
    int n = 0;
    for (long fd = 0; fd < limit && fd < 65536; fd++)
        if (fcntl((int)fd, F_GETFD) != -1) n++;
    return n;
}

/* The kernel's ceiling for RLIMIT_NOFILE when the hard limit is
 * unlimited. */
static long nr_open(void)
{
    long n = 1048576;
    FILE *f = fopen("/proc/sys/fs/nr_open", "r");
    if (f) {
        if (fscanf(f, "%ld", &n) != 1) n = 1048576;
        fclose(f);
    }
    return n;
}

int net_fd_setup(long conns, net_fd_report *r)
{
    struct rlimit rl;
    r->before = r->limit = r->hard = -1;
    if (getrlimit(RLIMIT_NOFILE, &rl) == 0) {
        r->before = rl.rlim_cur == RLIM_INFINITY ? -1 : (long)rl.rlim_cur;
        r->hard = rl.rlim_max == RLIM_INFINITY ? -1 : (long)rl.rlim_max;
        if (rl.rlim_cur != rl.rlim_max) {
            struct rlimit up = rl;
            up.rlim_cur = rl.rlim_max == RLIM_INFINITY ? (rlim_t)nr_open() : rl.rlim_max;
            if (setrlimit(RLIMIT_NOFILE, &up) == 0) rl = up;
        }
        r->limit = rl.rlim_cur == RLIM_INFINITY ? nr_open() : (long)rl.rlim_cur;
    }
    if (r->limit < 0) r->limit = 1024;
    r->base = count_open(r->limit);
    r->need = r->base + conns;
    net_conn_fd_budget(r->limit > 0x7fffffffL ? 0x7fffffff : (int)r->limit, r->base);
    return r->limit < r->need;
}

char *net_admission_metrics(char *buf, size_t cap)
{
    net_admission_totals t;
    net_conn_admission_totals(&t);
    snprintf(buf, cap,
             "# HELP pnb_accept_refused_total Connections refused at accept, by reason "
             "(fds: to keep the descriptors control and HTTP need).\n"
             "# TYPE pnb_accept_refused_total counter\n"
             "pnb_accept_refused_total{reason=\"max_conns\"} %llu\n"
             "pnb_accept_refused_total{reason=\"max_per_ip\"} %llu\n"
             "pnb_accept_refused_total{reason=\"fds\"} %llu\n"
             "# HELP pnb_accept_errors_total Accepts that failed (EMFILE, ENFILE, ...).\n"
             "# TYPE pnb_accept_errors_total counter\npnb_accept_errors_total %llu\n"
             "# HELP pnb_unauthenticated_evicted_total Connections that had not "
             "authenticated (control) or sent a request head (HTTP), closed to make room "
             "for a newer one.\n"
             "# TYPE pnb_unauthenticated_evicted_total counter\n"
             "pnb_unauthenticated_evicted_total %llu\n"
             "# HELP pnb_connections_open Accepted connections open, over every listener.\n"
             "# TYPE pnb_connections_open gauge\npnb_connections_open %d\n",
             (unsigned long long)t.refused_max_conns, (unsigned long long)t.refused_per_ip,
             (unsigned long long)t.refused_fds, (unsigned long long)t.accept_errors,
             (unsigned long long)t.evicted, net_conn_fds_open());
    return buf;
}
