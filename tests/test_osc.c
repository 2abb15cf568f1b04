/* OSC out end to end: `pnbridge play` upstream, `pnbridge run --osc` and a
 * real OSC receiver, liblo's `oscdump`, whose printed messages are checked
 * against the BVH files: the addresses and type tags in order, each
 * bundle within --osc-datagram and filled as far as it goes, Euler
 * rotations equal to the file's values, global positions equal to the
 * tests' own FK (tests/support/fk_ref.h), quaternions equal to the local
 * rotations of that FK, the rate caps per destination, the counters in
 * /metrics (pnb_osc_*) beside /status's osc_out, and bad options refused
 * with one line.  Skips without oscdump or the shared data. */
#include <cjson/cJSON.h>
#include <math.h>

#include "src/bvh/bvh.h"
#include "src/bvh/skeleton.h"
#include "tests/support/bridge_client.h"
#include "tests/support/check.h"
#include "tests/support/fk_ref.h"

#define MAX_MSG 256  /* per bundle */
#define AVATAR "Dancer"

/* One printed message: "TIMETAG ADDRESS TYPES ARG...". */
typedef struct osc_line {
    char addr[96];
    char types[8];
    int nargs;
    double v[4];
} osc_line;

/* One bundle: its /frame message's numbers and the messages after it. */
typedef struct bundle {
    long number, part, parts;
    int n;
    osc_line m[MAX_MSG];
} bundle;

typedef struct dump {
    bundle *b;
    int n, cap;
    int stray;               /* lines outside any bundle or unreadable */
} dump;

/* Reads oscdump's output at path into d; 0, or -1 when it cannot. */
static int read_dump(const char *path, dump *d)
{
    memset(d, 0, sizeof *d);
    FILE *f = fopen(path, "r");
    if (!f) return -1;
    char line[1024];
    while (fgets(line, sizeof line, f)) {
        osc_line m;
        memset(&m, 0, sizeof m);
        char tt[32];
        int used = 0;
        if (sscanf(line, "%31s %95s %7s%n", tt, m.addr, m.types, &used) != 3) {
            d->stray++;
            continue;
        }
        char *p = line + used, *end;
        for (; m.nargs < 4; m.nargs++) {
            double x = strtod(p, &end);
            if (end == p) break;
            m.v[m.nargs] = x;
            p = end;
        }
        size_t al = strlen(m.addr);
        if (al > 6 && strcmp(m.addr + al - 6, "/frame") == 0) {
            if (d->n == d->cap) {
                int cap = d->cap ? 2 * d->cap : 256;
                bundle *nb = realloc(d->b, sizeof *nb * (size_t)cap);
                if (!nb) break;
                d->b = nb;
                d->cap = cap;
            }
            bundle *b = &d->b[d->n++];
            b->number = (long)m.v[0], b->part = (long)m.v[1], b->parts = (long)m.v[2];
            b->n = 0;
            if (strcmp(m.types, "iii") != 0 || m.nargs != 3) d->stray++;
        } else if (d->n > 0 && d->b[d->n - 1].n < MAX_MSG) {
            d->b[d->n - 1].m[d->b[d->n - 1].n++] = m;
        } else {
            d->stray++;
        }
    }
    fclose(f);
    return 0;
}

/* A frame's messages in order, from its parts; 0 when the dump holds
 * every part of it at once, in order (UDP may lose one under load). */
static int frame_at(const dump *d, int i, osc_line *out, int cap, int *n)
{
    const bundle *b = &d->b[i];
    if (b->part != 0 || b->parts < 1 || i + b->parts > d->n) return -1;
    *n = 0;
    for (int p = 0; p < b->parts; p++) {
        const bundle *q = &d->b[i + p];
        if (q->number != b->number || q->part != p || q->parts != b->parts) return -1;
        for (int k = 0; k < q->n && *n < cap; k++) out[(*n)++] = q->m[k];
    }
    return 0;
}

static size_t pad4(size_t n) { return (n + 3) & ~(size_t)3; }

/* The serialised size of a message: address, ",TYPES", 4 bytes an argument. */
static size_t msg_size(const osc_line *m)
{
    return pad4(strlen(m->addr) + 1) + pad4(strlen(m->types) + 2) + 4 * strlen(m->types);
}

static size_t frame_msg_size(void)
{
    osc_line f = {"/pnbridge/" AVATAR "/frame", "iii", 3, {0}};
    return msg_size(&f);
}

/* Addresses and types in order, and every bundle within limit and as full
 * as the next bone allows.  Returns the number of whole frames checked. */
static int check_layout(const dump *d, const pnb_skeleton *s, const char *rot_types,
                        size_t limit, const char *what)
{
    static osc_line fm[2 * MAX_MSG * 8];
    int whole = 0, bad_addr = 0, bad_size = 0, not_full = 0;
    for (int i = 0; i < d->n; i++) {
        int n;
        if (frame_at(d, i, fm, (int)PNB_ARRAY_LEN(fm), &n) != 0) continue;
        whole++;
        char want[128];
        int ok = n == 1 + 2 * s->njoints && strcmp(fm[0].addr, "/pnbridge/" AVATAR "/root/pos") == 0
                 && strcmp(fm[0].types, "fff") == 0;
        for (int j = 0; ok && j < s->njoints; j++) {
            snprintf(want, sizeof want, "/pnbridge/" AVATAR "/%s/rot", s->joints[j].name);
            const osc_line *r = &fm[1 + 2 * j], *p = &fm[2 + 2 * j];
            ok = strcmp(r->addr, want) == 0 && strcmp(r->types, rot_types) == 0;
            snprintf(want, sizeof want, "/pnbridge/" AVATAR "/%s/pos", s->joints[j].name);
            ok = ok && strcmp(p->addr, want) == 0 && strcmp(p->types, "fff") == 0;
        }
        if (!ok && bad_addr++ == 0)
            fprintf(stderr, "%s: frame %ld: %d messages, first %s %s\n", what, d->b[i].number, n,
                    n ? fm[0].addr : "-", n ? fm[0].types : "-");
        for (int p = 0; p < d->b[i].parts; p++) {
            const bundle *q = &d->b[i + p];
            size_t size = 16 + 4 + frame_msg_size();
            for (int k = 0; k < q->n; k++) size += 4 + msg_size(&q->m[k]);
            if (size > limit) bad_size++;
            /* The next part's first unit (root/pos alone, else a bone's
             * rot and pos) did not fit in this one. */
            if (p + 1 < d->b[i].parts) {
                const bundle *r = &d->b[i + p + 1];
                size_t unit = 4 + msg_size(&r->m[0]);
                if (r->n > 1 && strstr(r->m[0].addr, "/root/") == NULL)
                    unit += 4 + msg_size(&r->m[1]);
                if (size + unit <= limit) not_full++;
            }
        }
    }
    printf("%s: %d bundles, %d whole frames, %d stray lines\n", what, d->n, whole, d->stray);
    CHECK_MSG(bad_addr == 0, "%s: %d frames with wrong addresses or types", what, bad_addr);
    CHECK_MSG(bad_size == 0, "%s: %d bundles over %zu bytes", what, bad_size, limit);
    CHECK_MSG(not_full == 0, "%s: %d bundles that had room for the next bone", what, not_full);
    CHECK_INT(d->stray, 0);
    return whole;
}

/* Euler mode on a file without displacement: the frame rebuilt from the
 * messages (root position and every rotation channel) is one of the
 * file's frames, and each global position is ref_fk's on the built-in PN
 * skeleton, whose bone lengths the bridge takes for such a stream. */
static void check_euler_values(const dump *d, const pnb_motion *mo, const pnb_skeleton *pn)
{
    static osc_line fm[2 * MAX_MSG * 8];
    int nc = pn->nchannels, checked = 0, unmatched = 0, prev = 0;
    float *frame = malloc(sizeof *frame * (size_t)nc);
    double (*pos)[3] = malloc(sizeof *pos * (size_t)pn->njoints);
    double (*gm)[3][3] = malloc(sizeof *gm * (size_t)pn->njoints);
    double worst_rot = 0, worst_pos = 0;
    for (int i = 0; i < d->n; i++) {
        int n;
        if (frame_at(d, i, fm, (int)PNB_ARRAY_LEN(fm), &n) != 0 || n != 1 + 2 * pn->njoints)
            continue;
        double got[1024];
        for (int c = 0; c < 3; c++) got[c] = fm[0].v[c];
        for (int j = 0; j < pn->njoints; j++) {
            const pnb_joint *jt = &pn->joints[j];
            for (int c = 0; c < 3; c++) got[jt->ch_start + jt->nch - 3 + c] = fm[1 + 2 * j].v[c];
        }
        /* The file's frame with these values: the one after the last match
         * first, then any. */
        int best = -1;
        double best_err = 1e30;
        for (int t = 0; t < mo->nframes && best_err > 1e-6; t++) {
            int f = (prev + t) % mo->nframes;
            const float *v = mo->values + (size_t)f * (size_t)nc;
            double e = 0;
            for (int c = 0; c < nc && e <= best_err; c++) e = fmax(e, fabs(got[c] - (double)v[c]));
            if (e < best_err) best_err = e, best = f;
        }
        if (best_err > 1e-6) {
            if (unmatched++ == 0)
                fprintf(stderr, "euler: frame %ld matches no file frame (best %d, %.3g off)\n",
                        d->b[i].number, best, best_err);
            continue;
        }
        prev = best;
        worst_rot = fmax(worst_rot, best_err);
        memcpy(frame, mo->values + (size_t)best * (size_t)nc, sizeof *frame * (size_t)nc);
        ref_fk(pn, frame, pos, gm);
        for (int j = 0; j < pn->njoints; j++)
            for (int c = 0; c < 3; c++)
                worst_pos = fmax(worst_pos, fabs(fm[2 + 2 * j].v[c] - pos[j][c]));
        checked++;
    }
    printf("euler: %d frames against the file: rotations within %.3g deg, positions %.3g cm\n",
           checked, worst_rot, worst_pos);
    CHECK_MSG(checked >= 60, "euler: only %d whole frames checked", checked);
    CHECK_INT(unmatched, 0);
    CHECK_NEAR(worst_pos, 0, 1e-4);
    free(frame);
    free(pos);
    free(gm);
}

/* Quaternion mode on a file with displacement: every position comes from
 * the frame's channels, so ref_fk on the file's own skeleton gives them;
 * the matching frame found by them, each quaternion is that frame's local
 * rotation, unit, w >= 0. */
static void check_quat_values(const dump *d, const pnb_motion *mo)
{
    static osc_line fm[2 * MAX_MSG * 8];
    const pnb_skeleton *s = &mo->skel;
    int nj = s->njoints, checked = 0, unmatched = 0, negative_w = 0;
    double (*pos)[3] = malloc(sizeof *pos * (size_t)nj * (size_t)mo->nframes);
    double (*gm)[3][3] = malloc(sizeof *gm * (size_t)nj * (size_t)mo->nframes);
    for (int f = 0; f < mo->nframes; f++)
        ref_fk(s, mo->values + (size_t)f * (size_t)s->nchannels, pos + (size_t)f * (size_t)nj,
               gm + (size_t)f * (size_t)nj);
    double worst_pos = 0, worst_q = 0, worst_norm = 0;
    for (int i = 0; i < d->n; i++) {
        int n;
        if (frame_at(d, i, fm, (int)PNB_ARRAY_LEN(fm), &n) != 0 || n != 1 + 2 * nj) continue;
        int best = -1;
        double best_err = 1e30;
        for (int f = 0; f < mo->nframes; f++) {
            double e = 0;
            const double (*fp)[3] = pos + (size_t)f * (size_t)nj;
            for (int j = 0; j < nj && e < best_err; j++)
                for (int c = 0; c < 3; c++) e = fmax(e, fabs(fm[2 + 2 * j].v[c] - fp[j][c]));
            if (e < best_err) best_err = e, best = f;
        }
        if (best_err > 1e-4) {
            if (unmatched++ == 0)
                fprintf(stderr, "quat: frame %ld matches no file frame (%.3g cm off)\n",
                        d->b[i].number, best_err);
            continue;
        }
        worst_pos = fmax(worst_pos, best_err);
        for (int j = 0; j < nj; j++) {
            const double *q = fm[1 + 2 * j].v;
            double m[3][3], want[3][3];
            ref_quat_matrix(q[0], q[1], q[2], q[3], m);
            ref_local_matrix(s, gm + (size_t)best * (size_t)nj, j, want);
            for (int r = 0; r < 3; r++)
                for (int c = 0; c < 3; c++) worst_q = fmax(worst_q, fabs(m[r][c] - want[r][c]));
            double norm = sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]);
            worst_norm = fmax(worst_norm, fabs(norm - 1));
            negative_w += q[0] < 0;
        }
        checked++;
    }
    printf("quat: %d frames against the file: positions within %.3g cm, rotation matrices %.3g, "
           "|q| - 1 %.3g\n", checked, worst_pos, worst_q, worst_norm);
    CHECK_MSG(checked >= 30, "quat: only %d whole frames checked", checked);
    CHECK_INT(unmatched, 0);
    CHECK_NEAR(worst_q, 0, 1e-5);
    CHECK_NEAR(worst_norm, 0, 1e-5);
    CHECK_INT(negative_w, 0);
    free(pos);
    free(gm);
}

/* The rate cap: frame numbers count the 120 fps output, so the span of
 * the numbers received is the time they cover. */
static void check_rate(const dump *d, double fps, double cap, const char *what)
{
    long first = -1, last = -1, count = 0, prev = -1;
    for (int i = 0; i < d->n; i++) {
        if (d->b[i].part != 0 || d->b[i].number == prev) continue;
        prev = d->b[i].number;
        if (first < 0) first = prev;
        last = prev;
        count++;
    }
    double seconds = (double)(last - first) / fps;
    double want = seconds * cap;
    printf("%s: %ld frames over %.2f s of the stream: %.1f a second (cap %.0f)\n", what, count,
           seconds, seconds > 0 ? (double)(count - 1) / seconds : 0.0, cap);
    CHECK_MSG(seconds > 1.0, "%s: only %.2f s of frames", what, seconds);
    CHECK_MSG((double)count <= want * 1.05 + 1, "%s: %ld frames, the cap allows %.0f", what, count,
              want);
    CHECK_MSG((double)count >= want * 0.5, "%s: %ld frames, far below the cap's %.0f", what, count,
              want);
}

static int spawn_dump(pc_proc *p, const char *tag, int port, char *path, size_t cap)
{
    char cmd[1600];
    snprintf(path, cap, "%s/%s.txt", pc_tmpdir(), tag);
    snprintf(cmd, sizeof cmd, "exec oscdump -L %d > '%s'", port, path);
    const char *argv[] = {"sh", "-c", cmd, NULL};
    return pc_spawn_argv(p, tag, argv);
}

/* `pnbridge run ARGS` exits 2 with one line naming what is wrong. */
static void check_refused(const char *opt, const char *value, const char *needle)
{
    pc_proc p;
    const char *args[] = {"run", opt, value, "--control", "off", "--http", "off", NULL};
    CHECK_INT(pc_spawn(&p, "osc-bad", args, 0), 0);
    CHECK_INT(pc_wait(&p, 5000), 2);
    char err[4096];
    pc_read_stderr(&p, err, sizeof err);
    int lines = 0;
    for (const char *c = err; *c; c++) lines += *c == '\n';
    CHECK_MSG(strstr(err, needle) && lines == 1, "%s %s: \"%s\", wanted one line with \"%s\"", opt,
              value, err, needle);
}

/* GET path from 127.0.0.1:port into buf (HTTP/1.0: the server closes);
 * the body, or NULL. */
static const char *http_get(int port, const char *path, char *buf, size_t cap)
{
    int fd = pc_connect(port, 0);
    if (fd < 0) return NULL;
    char req[128];
    int n = snprintf(req, sizeof req, "GET %s HTTP/1.0\r\nHost: 127.0.0.1\r\n\r\n", path);
    size_t len = 0;
    if (write(fd, req, (size_t)n) == n) {
        struct pollfd p = {fd, POLLIN, 0};
        ssize_t r;
        while (len + 1 < cap && poll(&p, 1, 3000) > 0 && (r = read(fd, buf + len, cap - len - 1)) > 0)
            len += (size_t)r;
    }
    close(fd);
    buf[len] = 0;
    const char *body = strstr(buf, "\r\n\r\n");
    return body ? body + 4 : NULL;
}

/* The value of metric name (a line "name VALUE") in text, -1 when absent. */
static double metric_value(const char *text, const char *name)
{
    size_t n = strlen(name);
    for (const char *l = text; l && *l; l = strchr(l, '\n') ? strchr(l, '\n') + 1 : NULL)
        if (strncmp(l, name, n) == 0 && l[n] == ' ') return atof(l + n + 1);
    return -1;
}

/* The rate bridge's /metrics has the counters of its /status osc_out: two
 * destinations, frames and bundles sent, frames its caps left out. */
static void check_metrics(int http_port)
{
    static char buf[65536], sbuf[262144];
    const char *m = http_get(http_port, "/metrics", buf, sizeof buf);
    CHECK_MSG(m != NULL, "GET /metrics answers");
    if (!m) return;
    const char *st = http_get(http_port, "/status", sbuf, sizeof sbuf);
    cJSON *sj = st ? cJSON_Parse(st) : NULL;
    const cJSON *oo = cJSON_GetObjectItemCaseSensitive(sj, "osc_out");
    CHECK_MSG(oo != NULL, "/status has osc_out");
    CHECK_MSG(metric_value(m, "pnb_osc_destinations") == 2, "pnb_osc_destinations 2:\n%s", m);
    static const char *const keys[] = {"frames", "datagrams", "dropped_rate", "dropped_send",
                                       "skipped"};
    for (size_t i = 0; i < sizeof keys / sizeof keys[0]; i++) {
        char name[64];
        snprintf(name, sizeof name, "pnb_osc_%s_total", keys[i]);
        double v = metric_value(m, name);
        const cJSON *sv = cJSON_GetObjectItemCaseSensitive(oo, keys[i]);
        double later = cJSON_IsNumber(sv) ? sv->valuedouble : -1;
        /* /status is read after /metrics: its counts are as large or larger. */
        CHECK_MSG(v >= 0 && later >= v && (i > 2 || v > 0),
                  "%s %g, /status osc_out.%s %g just after", name, v, keys[i], later);
    }
    cJSON_Delete(sj);
}

int main(void)
{
    const char *data = check_shared_data();
    if (!data) return CHECK_SKIP;
    if (system("command -v oscdump >/dev/null 2>&1") != 0) {
        printf("SKIP: oscdump (liblo-tools) is not installed\n");
        return CHECK_SKIP;
    }
    char nodisp[1200], disp[1200];
    snprintf(nodisp, sizeof nodisp, "%s/axis-neuron/goldnotch-take-120fps-nodisp.bvh", data);
    snprintf(disp, sizeof disp, "%s/axis-neuron/cyx69-take-60fps-disp.bvh", data);
    pnb_err err = {0};
    pnb_motion mo_nodisp, mo_disp;
    pnb_skeleton pn_nodisp, pn_disp;
    memset(&mo_nodisp, 0, sizeof mo_nodisp);
    memset(&mo_disp, 0, sizeof mo_disp);
    if (pnb_bvh_read(nodisp, &mo_nodisp, NULL, &err) != 0 ||
        pnb_bvh_read(disp, &mo_disp, NULL, &err) != 0 ||
        pnb_skeleton_builtin(&pn_nodisp, PNB_SKEL_PN, PNB_LAYOUT_NODISP, &err) != 0 ||
        pnb_skeleton_builtin(&pn_disp, PNB_SKEL_PN, PNB_LAYOUT_DISP, &err) != 0) {
        CHECK_FAIL_AT("%s", err.msg);
        return check_summary("test_osc");
    }
    CHECK_INT(mo_nodisp.skel.nchannels, pn_nodisp.nchannels);
    CHECK_INT(mo_disp.skel.nchannels, pn_disp.nchannels);

    /* Bad options: one clear line, exit 2. */
    check_refused("--osc", "nohost", "osc: bad address 'nohost'");
    check_refused("--osc", "127.0.0.1:70000", "osc: bad address");
    check_refused("--osc", "127.0.0.1:9000@-1", "osc: bad rate");
    check_refused("--osc-rate", "-5", "osc_rate: bad value '-5'");
    check_refused("--osc-rate", "fast", "osc_rate: bad value 'fast'");
    check_refused("--osc-format", "matrix", "osc_format: bad value 'matrix'");
    check_refused("--osc-datagram", "100", "osc_datagram: bad value '100'");

    /* Two takes upstream; three bridges: Euler at the default datagram
     * size, quaternions in one bundle a frame, and two destinations, one
     * capped at 30 Hz by its own @30, one at --osc-rate's 60 Hz. */
    pc_proc play1, play2, dump_e, dump_q, dump_r1, dump_r2, run_e, run_q, run_r;
    const char *p1[] = {"play", "--port", "0", "--format", "binary", "--loop", "--avatar", AVATAR,
                        nodisp, NULL};
    const char *p2[] = {"play", "--port", "0", "--format", "binary", "--loop", "--avatar", AVATAR,
                        disp, NULL};
    if (pc_spawn(&play1, "osc-play1", p1, 1) != 0 || pc_spawn(&play2, "osc-play2", p2, 1) != 0) {
        CHECK_FAIL_AT("play did not start");
        return check_summary("test_osc");
    }
    int port[5];
    for (int i = 0; i < 5; i++) port[i] = pc_free_port(NULL);
    pc_release_ports();
    char path_e[1300], path_q[1300], path_r1[1300], path_r2[1300];
    CHECK_INT(spawn_dump(&dump_e, "osc-dump-euler", port[0], path_e, sizeof path_e), 0);
    CHECK_INT(spawn_dump(&dump_q, "osc-dump-quat", port[1], path_q, sizeof path_q), 0);
    CHECK_INT(spawn_dump(&dump_r1, "osc-dump-rate1", port[2], path_r1, sizeof path_r1), 0);
    CHECK_INT(spawn_dump(&dump_r2, "osc-dump-rate2", port[3], path_r2, sizeof path_r2), 0);
    pc_sleep_ms(300); /* the receivers bind */
    char up1[64], up2[64], d[4][64];
    snprintf(up1, sizeof up1, "127.0.0.1:%d", play1.port);
    snprintf(up2, sizeof up2, "127.0.0.1:%d", play2.port);
    for (int i = 0; i < 4; i++) snprintf(d[i], sizeof d[i], "127.0.0.1:%d", port[i]);
#define RUN_COMMON "run", "--listen", "off", "--control", "off", "--http", "off", "--model", "none"
    const char *ae[] = {RUN_COMMON, "--upstream", up1, "--osc", d[0], NULL};
    const char *aq[] = {RUN_COMMON, "--upstream", up2, "--osc", d[1], "--osc-format", "quat",
                        "--osc-datagram", "65507", NULL};
    char d30[80];
    snprintf(d30, sizeof d30, "%s@30", d[2]);
    char http[64];
    snprintf(http, sizeof http, "127.0.0.1:%d", port[4]);
    const char *ar[] = {"run", "--listen", "off", "--control", "off", "--http", http, "--model",
                        "none", "--upstream", up1, "--osc", d30, "--osc", d[3], "--osc-rate",
                        "60", "--osc-datagram", "65507", NULL};
    CHECK_INT(pc_spawn(&run_e, "osc-run-euler", ae, 0), 0);
    CHECK_INT(pc_spawn(&run_q, "osc-run-quat", aq, 0), 0);
    CHECK_INT(pc_spawn(&run_r, "osc-run-rate", ar, 0), 0);
    CHECK(pc_wait_line(&run_e, "run: upstream", 10000) == 0);
    CHECK(pc_wait_line(&run_q, "run: upstream", 10000) == 0);
    CHECK(pc_wait_line(&run_r, "run: upstream", 10000) == 0);
    pc_sleep_ms(2500);
    check_metrics(port[4]);
    CHECK_INT(pc_stop(&run_e, SIGTERM, 5000), 0);
    CHECK_INT(pc_stop(&run_q, SIGTERM, 5000), 0);
    CHECK_INT(pc_stop(&run_r, SIGTERM, 5000), 0);
    pc_sleep_ms(200); /* the last datagrams printed */
    pc_stop(&dump_e, SIGTERM, 2000);
    pc_stop(&dump_q, SIGTERM, 2000);
    pc_stop(&dump_r1, SIGTERM, 2000);
    pc_stop(&dump_r2, SIGTERM, 2000);
    pc_stop(&play1, SIGTERM, 2000);
    pc_stop(&play2, SIGTERM, 2000);

    dump de, dq, dr1, dr2;
    CHECK_INT(read_dump(path_e, &de), 0);
    CHECK_INT(read_dump(path_q, &dq), 0);
    CHECK_INT(read_dump(path_r1, &dr1), 0);
    CHECK_INT(read_dump(path_r2, &dr2), 0);

    int whole = check_layout(&de, &pn_nodisp, "fff", 1472, "euler");
    CHECK_MSG(whole >= 60, "euler: %d whole frames", whole);
    /* 59 bones do not fit in 1472 bytes: the frame is split. */
    CHECK(de.n > 0 && de.b[0].parts > 1);
    check_euler_values(&de, &mo_nodisp, &pn_nodisp);
    /* Without a cap nothing is left out: the frame numbers run on. */
    check_rate(&de, 120, 120, "euler, no cap");

    whole = check_layout(&dq, &pn_disp, "ffff", 65507, "quat");
    CHECK_MSG(whole >= 30, "quat: %d whole frames", whole);
    int single = 1;
    for (int i = 0; i < dq.n; i++) single &= dq.b[i].parts == 1;
    CHECK_MSG(single, "quat: a frame that fits in one datagram was split");
    check_quat_values(&dq, &mo_disp);

    check_layout(&dr1, &pn_nodisp, "fff", 65507, "rate 30");
    check_rate(&dr1, 120, 30, "@30");
    check_rate(&dr2, 120, 60, "--osc-rate 60");

    free(de.b);
    free(dq.b);
    free(dr1.b);
    free(dr2.b);
    pnb_motion_free(&mo_nodisp);
    pnb_motion_free(&mo_disp);
    pnb_skeleton_free(&pn_nodisp);
    pnb_skeleton_free(&pn_disp);
    return check_summary("test_osc");
}
