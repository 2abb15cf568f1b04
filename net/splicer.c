/* The splice on the loop: model, library, detector, schedule, stall
 * timer and the connector in the thread pool (see splicer.h). */
#include "net/splicer.h"

#include <errno.h>
#include <limits.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/resource.h>
#include <sys/syscall.h>
#include <time.h>
#include <unistd.h>

#include "net/looptime.h"
#include "src/base/parse.h"
#include "src/splice/connector_api.h"
#include "src/splice/detect.h"
#include "src/bvh/jointmap.h"
#include "src/splice/library.h"
#include "src/splice/ring.h"

#define TIMER_MS 2          /* stall and schedule checks */
/* Silence, in frame periods, before ticks begin: long enough that the
 * scheduling jitter of a loaded machine does not insert frames (each tick
 * is one frame more than upstream sent), short enough that a clip does
 * not visibly freeze (50 ms at 120 fps). */
#define STALL_PERIODS 6.0
#define DEFAULT_RATE 60.0   /* until an avatar's own rate is measured */
/* A tick needs the loop to have polled its sockets this recently (or
 * within half a period, when longer): a little over the timer's period,
 * which bounds the poll's wait. */
#define LOOK_NS 3e6
/* The rate is the number of frames that arrived in the last second,
 * once two seconds have passed with no gap over 100 ms; frames that
 * arrive bunched (a loaded machine, a sanitizer build) move across its
 * edge one at a time, so it stays within a frame or two of the truth.
 * Until then, and for two seconds after a gap, it is the median of the last
 * RATE_WINDOW intervals between 1 and 100 ms.  A mean of those intervals
 * was tried first: bunched frames leave one interval that does not count
 * and one two periods long, and under ASan it read 116 fps for 120 about
 * once in 15 s, so a clip played interpolated; the median alone still read
 * 103-114 there with every 5th frame bunched (tests/soak/jitter.py). */
#define RATE_WINDOW 31
#define RATE_RING 1024        /* arrival times kept: a second at up to 1000 fps */
#define RATE_SPAN_NS 1000000000ull
#define RATE_GAP_NS 100000000ull
/* Reloads whose old library may still play a clip: eight in the few
 * seconds a clip lasts is already more than an operator does. */
#define RETIRED_MAX 8
/* Clip bytes a reload reads on the loop itself.  Reading and mapping the
 * shipped library's 1.7 MB of clips takes 26 to 50 ms on a loaded 2-core
 * machine, so 128 KiB (a 1.5 s clip at 120 fps) holds the loop up some 2
 * to 4 ms, under a frame period; more is read in the thread pool, and the
 * reply says the reload is pending (/status tells how it ended). */
#define RELOAD_SYNC_BYTES (128 * 1024)

/* An avatar's upstream input.  After STALL_PERIODS of silence the avatar
 * is held: ticks carry a clip on or hold the last pose, one per period on
 * a clock that starts when the silence is noticed (never a tick for a
 * period already passed, never two closer than half a period).  cfg.hold_ms
 * after its last frame it is lost: nothing more is sent for it until
 * upstream sends it again, and the return is blended as after any hold. */
typedef enum av_input { INPUT_FLOWING = 0, INPUT_HELD, INPUT_LOST } av_input;

typedef struct av_clock {
    char name[PNB_RING_NAME_MAX];
    int seen;
    uint64_t last_ns;         /* the last upstream frame */
    double period_ns;         /* measured inter-arrival time: median of ivl */
    double ivl[RATE_WINDOW];  /* the last intervals that count, ring by nivl */
    int nivl;
    uint64_t arr[RATE_RING];  /* arrival times, ring by narr */
    uint64_t narr, tail;      /* frames pushed; the oldest inside the last second */
    uint64_t gap_end_ns;      /* the first frame after the last gap (or the first) */
    double rate;              /* snapped rate, fps */
    uint64_t next_tick_ns;    /* the next tick's time while the avatar is held */
    av_input input;           /* flowing, held (ticks) or lost (nothing sent) */
    int catching_up;          /* ticks were sent in a silence: upstream's catch-up
                                 frames (back to back) are not sent again */
    uint64_t last_out_ns;     /* when a frame was last sent for the avatar */
    pnb_detector *det;
    int det_armed;            /* the armed set the detector holds (generation) */
    int was_live;             /* the last frame's state was LIVE */
} av_clock;

struct net_splicer {
    net_bridge *b;
    uv_loop_t *loop;
    pnb_config cfg;
    net_splice_publish_fn publish;
    void *user;
    int active;
    char reason[512];
    char model_path[PNB_PATH_MAX];
    char library_path[PNB_PATH_MAX];
    const pnb_connector_api *api;   /* the model behind the connector; NULL: none */
    pnb_connector *rt;
    pnb_library *lib;               /* the library cues use (owned) */
    int lib_loaded;
    /* Libraries replaced by a reload while a clip of theirs still plays
     * (owned): each is freed once the splicer no longer uses it. */
    pnb_library *retired[RETIRED_MAX];
    int nretired;
    uint64_t reloads;
    int reloading;                  /* a reload's library is loading in the pool */
    double reload_ms;               /* the last reload's time, load to swap */
    char reload_error[512];         /* why the last reload was refused, or "" */
    char job_segment[64];           /* the segment of the job out, or "live" */
    pnb_jointmap map;
    pnb_splicer *sp;
    av_clock av[PNB_SPLICE_MAX_AVATARS];
    /* The job in the pool. */
    uv_work_t work;
    pnb_splice_job *job;
    int working;
    int nice_errno;           /* the job's thread could not take cfg.connector_nice */
    int nice_warned;
    int nice_ran, nice_known; /* the nice value the last job ran at, read back */
    /* Armed segments (library indices). */
    int narmed;
    int armed[PNB_CONFIG_MAX_ARM];
    int arm_gen;
    /* Schedule. */
    uint64_t t0_ns;           /* the first upstream frame */
    int sched_next;
    int sched_cycle;
    /* Counters. */
    uint64_t failures;
    uint64_t seen_events;
    double last_ms;
    uv_timer_t timer;
    int timer_open;
    /* What the loop has read up to: silence is counted from it, so a
     * callback that held the loop is not taken for a silent upstream. */
    net_looptime lt;
    int lt_open;
    int closing;
    void (*done)(void *arg);
    void *done_arg;
};

/* ---- finding files --------------------------------------------------------- */

static int resolve_map(void *user, const char *name, char *path, size_t cap, pnb_err *err)
{
    (void)user;
    return pnb_jointmap_find(name, path, cap, err);
}

static double snap_rate(double r)
{
    static const double std_rates[] = {24, 25, 30, 48, 50, 60, 72, 90, 96, 100, 120, 144, 180, 240};
    for (size_t i = 0; i < PNB_ARRAY_LEN(std_rates); i++)
        if (fabs(r - std_rates[i]) <= 0.03 * std_rates[i]) return std_rates[i];
    return r;
}

static int cmp_double(const void *a, const void *b)
{
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

/* The median of v[0..n-1], 1 <= n <= RATE_WINDOW. */
static double median_of(const double *v, int n)
{
    double t[RATE_WINDOW];
    memcpy(t, v, (size_t)n * sizeof *t);
    qsort(t, (size_t)n, sizeof *t, cmp_double);
    return n % 2 ? t[n / 2] : 0.5 * (t[n / 2 - 1] + t[n / 2]);
}

static void passthrough(net_splicer *s, const char *why)
{
    s->active = 0;
    snprintf(s->reason, sizeof s->reason, "%.500s", why);
    net_bridge_log(s->b, PNB_LOG_WARN, "splice off, passthrough only: %s", why);
}

/* ---- start ------------------------------------------------------------------ */

static void on_timer(uv_timer_t *t);

/* One connection on the first clip at load, so that the first cue does not
 * pay for first-touch page faults in the model's buffers. */
static void warm_up(net_splicer *s)
{
    const pnb_library_clip *c = &s->lib->clips[s->lib->segments[0].clip];
    double rate = c->motion.rate;
    int ctx = s->api->context_frames(s->rt, rate), gap = s->api->max_gap(s->rt, rate);
    if (gap > 8) gap = 8;
    if (ctx < 1 || gap < 1 || c->motion.nframes < 2 * ctx) return;
    float *z = malloc((size_t)gap * 63 * sizeof *z);
    pnb_err e = {0};
    if (z && s->api->connect(s->rt, c->pos, ctx, c->pos + (size_t)ctx * 63, ctx, rate, gap, z,
                                &e) != 0)
        net_bridge_log(s->b, PNB_LOG_WARN, "connector warm-up: %s", e.msg);
    free(z);
}

static void noop_work(uv_work_t *w) { (void)w; }
static void noop_after(uv_work_t *w, int status)
{
    (void)status;
    free(w);
}

static int load_all(net_splicer *s, pnb_err *err)
{
    pnb_err e = {0};
    const char *model = s->cfg.model[0] ? s->cfg.model : PNB_DEFAULT_MODEL;
    if (strcmp(model, "none") == 0) {
        s->active = 0;
        snprintf(s->reason, sizeof s->reason, "model is \"none\"");
        return 0;
    }
    if (!s->api) {
        passthrough(s, "no connector implementation was given to the bridge");
        return 0;
    }
    if (pnb_find_shipped(model, s->model_path, sizeof s->model_path) != 0) {
        char m[600];
        snprintf(m, sizeof m, "model %.500s: not found", model);
        passthrough(s, m);
        return 0;
    }
    if (s->api->load(&s->rt, s->model_path, &e) != 0) {
        passthrough(s, e.msg);
        return 0;
    }
    /* Two views by default (src/config.h): the runtime's own default, four
     * for a model trained with --reverse, takes about twice as long, and
     * cue to wire then passes a frame period at p99 (README, "Splicing"). */
    int rev = s->cfg.reverse == PNB_AVG_AUTO ? s->api->reverse(s->rt)
                                             : s->cfg.reverse == PNB_AVG_ON;
    int mir = s->cfg.mirror == PNB_AVG_AUTO ? !rev : s->cfg.mirror == PNB_AVG_ON;
    s->api->set_reverse(s->rt, rev);
    s->api->set_mirror(s->rt, mir);
    s->api->set_gate(s->rt, !s->cfg.gate_off);
    char mp[PNB_PATH_MAX];
    if (pnb_jointmap_find("pn", mp, sizeof mp, &e) != 0 || pnb_jointmap_load(mp, &s->map, &e)) {
        passthrough(s, e.msg);
        return 0;
    }
    pnb_library_find_dir(s->cfg.library, s->library_path, sizeof s->library_path);
    if (!(s->lib = calloc(1, sizeof *s->lib)))
        return pnb_err_code(err, PNB_E_NOMEM, "out of memory");
    s->lib_loaded = 1;
    if (pnb_library_load(s->lib, s->library_path, resolve_map, NULL, &e) != 0) {
        pnb_library_free(s->lib);
        char m[PNB_ERR_MAX + 32];
        snprintf(m, sizeof m, "kata library: %s", e.msg);
        passthrough(s, m);
        return 0;
    }
    for (int i = 0; i < s->lib->nproblems; i++)
        net_bridge_log(s->b, PNB_LOG_WARN, "kata library: %s", s->lib->problems[i]);
    if (s->lib->nsegments == 0) {
        passthrough(s, "kata library: no usable segment");
        return 0;
    }
    pnb_splice_opts o;
    pnb_splice_opts_default(&o);
    o.gap_ms = s->cfg.gap_ms > 0 ? s->cfg.gap_ms : o.gap_ms;
    o.blend_ms = s->cfg.blend_ms > 0 ? s->cfg.blend_ms : o.blend_ms;
    o.lookahead_ms = s->cfg.lookahead_ms;
    if (!(s->sp = pnb_splice_create(s->lib, &s->map, &o, &e))) {
        if (e.code == PNB_E_NOMEM) return pnb_err_code(err, e.code, "%s", e.msg);
        passthrough(s, e.msg);
        return 0;
    }
    s->active = 1;
    s->reason[0] = 0;
    /* The connector runs on one pool thread: OpenBLAS must not start its
     * own threads next to the loop. */
    s->api->set_threads(1);
    warm_up(s);
    net_bridge_log(s->b, PNB_LOG_INFO, "splice on: model %s, library %s (%d segments)",
                   s->model_path, s->library_path, s->lib->nsegments);
    return 0;
}

int net_splicer_start(net_splicer **out, net_bridge *b, uv_loop_t *loop, const pnb_config *cfg,
                      const pnb_connector_api *api, net_splice_publish_fn publish, void *user,
                      pnb_err *err)
{
    net_splicer *s = calloc(1, sizeof *s);
    if (!s) return pnb_err_set(err, "out of memory");
    s->b = b;
    s->api = api;
    s->loop = loop;
    s->cfg = *cfg;
    s->publish = publish;
    s->user = user;
    for (int i = 0; i < PNB_SPLICE_MAX_AVATARS; i++) s->av[i].rate = DEFAULT_RATE;
    if (load_all(s, err) != 0) {
        net_splicer_close(s, NULL, NULL);
        return -1;
    }
    int lrc = net_looptime_start(&s->lt, loop);
    s->lt_open = s->lt.open > 0;
    if (lrc != 0) {
        pnb_err_set(err, "loop watch: %s", uv_strerror(lrc));
        net_splicer_close(s, NULL, NULL);
        return -1;
    }
    if (s->active) {
        pnb_err e = {0};
        const char *names[PNB_CONFIG_MAX_ARM];
        for (int i = 0; i < cfg->narm; i++) names[i] = cfg->arm[i];
        if (cfg->narm && net_splicer_arm(s, names, cfg->narm, &e) != 0)
            net_bridge_log(b, PNB_LOG_WARN, "arm: %s", e.msg);
        for (int i = 0; i < cfg->nschedule; i++)
            if (pnb_library_find(s->lib, cfg->schedule[i].segment) < 0)
                net_bridge_log(b, PNB_LOG_WARN, "schedule: no segment \"%s\" in the library",
                               cfg->schedule[i].segment);
        /* libuv starts its thread pool at the first job: start it now, not
         * at the first cue. */
        uv_work_t *w = malloc(sizeof *w);
        if (w && uv_queue_work(loop, w, noop_work, noop_after) != 0) free(w);
        uv_timer_init(loop, &s->timer);
        s->timer.data = s;
        s->timer_open = 1;
        uv_timer_start(&s->timer, on_timer, TIMER_MS, TIMER_MS);
    }
    *out = s;
    return 0;
}

int net_splicer_active(const net_splicer *s) { return s && s->active; }

/* ---- the job ---------------------------------------------------------------- */

/* The pool thread computes at cfg.connector_nice and is given back its
 * own nice value after (raising it needs no privilege); *saved gets that,
 * or INT_MIN when nothing was changed, and s->nice_errno why not. */
static void nice_enter(net_splicer *s, int *saved)
{
    *saved = INT_MIN;
    s->nice_errno = 0;
    id_t tid = (id_t)syscall(SYS_gettid);
    errno = 0;
    int old = getpriority(PRIO_PROCESS, tid);
    if (errno != 0) {
        s->nice_errno = errno;
        return;
    }
    if (s->cfg.connector_nice != 0 && s->cfg.connector_nice < old) {
        if (setpriority(PRIO_PROCESS, tid, s->cfg.connector_nice) == 0) *saved = old;
        else s->nice_errno = errno;
    }
    errno = 0;
    int now = getpriority(PRIO_PROCESS, tid);
    s->nice_known = errno == 0;
    s->nice_ran = now;
}

static void nice_leave(int saved)
{
    if (saved != INT_MIN) (void)setpriority(PRIO_PROCESS, (id_t)syscall(SYS_gettid), saved);
}

static void work_cb(uv_work_t *w)
{
    net_splicer *s = w->data;
    pnb_splice_job *j = s->job;
    pnb_err e = {0};
    struct timespec a, b;
    int saved;
    /* The cue's latency is this computation's (bench_splice): at a lower
     * nice value other processes on the same cores preempt it less, and it
     * preempts the loop more.  Off by default: on 2 busy cores -10 kept the
     * cue's p50 at 4.7 ms (5.6 at 0) but raised the live forward's p99 to
     * 3.3-3.8 ms (0.5-1.2); docs/performance.md, "Splicing: cue to wire". */
    nice_enter(s, &saved);
    clock_gettime(CLOCK_MONOTONIC, &a);
    int rc = s->api->connect(s->rt, j->x1, j->n1, j->x2, j->n2, j->rate, j->gap, j->z, &e);
    clock_gettime(CLOCK_MONOTONIC, &b);
    nice_leave(saved);
    j->connector_ms = (double)(b.tv_sec - a.tv_sec) * 1e3 + (double)(b.tv_nsec - a.tv_nsec) * 1e-6;
    j->ok = rc == 0;
    if (rc != 0) snprintf(j->error, sizeof j->error, "%.250s", e.msg);
}

static void finish_close(net_splicer *s);

static void after_work_cb(uv_work_t *w, int status)
{
    net_splicer *s = w->data;
    s->working = 0;
    pnb_splice_job *j = s->job;
    s->job = NULL;
    if (s->nice_errno && !s->nice_warned) {
        s->nice_warned = 1;
        net_bridge_log(s->b, PNB_LOG_WARN, "the connector runs at the bridge's own priority: "
                       "nice %d refused (%s; it needs CAP_SYS_NICE or a RLIMIT_NICE of %d)",
                       s->cfg.connector_nice, strerror(s->nice_errno),
                       20 - s->cfg.connector_nice);
    }
    if (status != 0 && j) {
        j->ok = 0;
        snprintf(j->error, sizeof j->error, "cancelled");
    }
    if (j) {
        pnb_err e = {0};
        pnb_splice_set_time(s->sp, uv_hrtime());
        const char *seg = s->job_segment;
        if (pnb_splice_job_done(s->sp, j, &e) != 0) {
            s->failures++;
            net_bridge_log(s->b, PNB_LOG_WARN, "transition into %s failed: %s", seg, e.msg);
        } else {
            s->last_ms = j->connector_ms;
            net_bridge_log(s->b, PNB_LOG_INFO, "transition into %s (%s): %d frames, connector "
                           "%.2f ms", seg, pnb_trigger_name(j->trigger), j->gap, j->connector_ms);
            /* The transition's first frame goes out now rather than with
             * the next input frame, which then sends nothing: the cue is
             * on the wire as soon as Z is, and the count stays one frame
             * per input. */
            if (j->segment >= 0 && !s->cfg.start_on_tick) {
                pnb_splice_state st;
                const float *out = pnb_splice_advance(s->sp, j->avatar, &st);
                if (out)
                    s->publish(s->user, j->avatar, out, pnb_splice_nvalues(s->sp, j->avatar), st,
                               uv_hrtime());
            }
        }
    }
    if (s->closing) finish_close(s);
}

static int queue_job(net_splicer *s, pnb_splice_job *j, pnb_err *err);

/* Hands the transition of avatar id into seg from phase_frames to the pool. */
static int cue_at(net_splicer *s, int seg, int id, double phase_frames, pnb_trigger trigger,
                  pnb_err *err)
{
    if (s->working || s->closing)
        return pnb_err_set(err, "a transition is being computed; try again");
    double rate = s->av[id].rate;
    int ctx = s->api->context_frames(s->rt, rate), max_gap = s->api->max_gap(s->rt, rate);
    if (ctx < 0 || max_gap < 1)
        return pnb_err_set(err, "the stream's rate (%.1f fps) is outside what the connector "
                           "takes", rate);
    pnb_splice_set_time(s->sp, uv_hrtime());
    pnb_splice_job *j = pnb_splice_cue(s->sp, id, seg, phase_frames, trigger, ctx, max_gap, err);
    if (!j) return -1;
    return queue_job(s, j, err);
}

/* Hands job j to the thread pool. */
static int queue_job(net_splicer *s, pnb_splice_job *j, pnb_err *err)
{
    s->job = j;
    /* Named now: a reload may change the library before the job is back. */
    snprintf(s->job_segment, sizeof s->job_segment, "%s",
             j->segment >= 0 ? s->lib->segments[j->segment].name : "live");
    s->work.data = s;
    int rc = uv_queue_work(s->loop, &s->work, work_cb, after_work_cb);
    if (rc != 0) {
        j->ok = 0;
        snprintf(j->error, sizeof j->error, "%s", uv_strerror(rc));
        pnb_splice_job_done(s->sp, j, NULL);
        s->job = NULL;
        return pnb_err_set(err, "cannot start the connector: %s", uv_strerror(rc));
    }
    s->working = 1;
    return 0;
}

static int first_avatar(const net_splicer *s)
{
    for (int i = 0; i < PNB_SPLICE_MAX_AVATARS; i++)
        if (s->av[i].seen) return i;
    return -1;
}

int net_splicer_cue(net_splicer *s, const char *segment, int id, pnb_trigger trigger,
                    char *used, size_t cap, pnb_err *err)
{
    if (!s || !s->active)
        return pnb_err_set(err, "splicing is off: %s", s && s->reason[0] ? s->reason : "no model");
    int seg = pnb_library_find(s->lib, segment);
    if (seg < 0) return pnb_err_set(err, "no segment \"%.64s\" in the kata library", segment);
    if (id < 0) id = first_avatar(s);
    if (id < 0 || id >= PNB_SPLICE_MAX_AVATARS || !s->av[id].seen)
        return pnb_err_set(err, "no avatar is streaming yet");
    if (cue_at(s, seg, id, 0, trigger, err) != 0) return -1;
    if (used) snprintf(used, cap, "%s", s->av[id].name);
    return 0;
}

/* ---- detector ------------------------------------------------------------------ */

static int arm_detector(net_splicer *s, av_clock *c, pnb_err *err)
{
    if (!c->det) {
        pnb_detect_opts o;
        pnb_detect_opts_default(&o, c->rate);
        if (!(c->det = pnb_detect_create(&o, PNB_CONFIG_MAX_ARM, err))) return -1;
    }
    pnb_detect_disarm_all(c->det);
    for (int i = 0; i < s->narmed; i++) {
        const pnb_library_segment *g = &s->lib->segments[s->armed[i]];
        const pnb_library_clip *cl = &s->lib->clips[g->clip];
        if (pnb_detect_arm(c->det, g->name, cl->pos + (size_t)g->start * 63, g->end - g->start,
                           cl->motion.rate, err) < 0)
            return -1;
    }
    c->det_armed = s->arm_gen;
    return 0;
}

int net_splicer_arm(net_splicer *s, const char *const *segments, int n, pnb_err *err)
{
    if (!s || !s->active)
        return pnb_err_set(err, "splicing is off: %s", s && s->reason[0] ? s->reason : "no model");
    if (n > PNB_CONFIG_MAX_ARM) return pnb_err_set(err, "at most %d segments", PNB_CONFIG_MAX_ARM);
    int ids[PNB_CONFIG_MAX_ARM];
    for (int i = 0; i < n; i++)
        if ((ids[i] = pnb_library_find(s->lib, segments[i])) < 0)
            return pnb_err_set(err, "no segment \"%.64s\" in the kata library", segments[i]);
    memcpy(s->armed, ids, (size_t)n * sizeof *ids);
    s->narmed = n;
    s->arm_gen++;
    /* Detectors are (re)armed at their avatar's next frame, at its rate. */
    for (int i = 0; i < PNB_SPLICE_MAX_AVATARS; i++)
        if (s->av[i].det) pnb_detect_reset(s->av[i].det);
    return 0;
}

cJSON *net_splicer_armed_json(const net_splicer *s)
{
    cJSON *a = cJSON_CreateArray();
    for (int i = 0; a && s && i < s->narmed; i++)
        cJSON_AddItemToArray(a, cJSON_CreateString(s->lib->segments[s->armed[i]].name));
    return a;
}

cJSON *net_splicer_library_json(const net_splicer *s)
{
    cJSON *o = cJSON_CreateObject();
    cJSON *segs = o ? cJSON_AddArrayToObject(o, "segments") : NULL;
    cJSON *pr = o ? cJSON_AddArrayToObject(o, "problems") : NULL;
    if (!segs || !pr) goto fail;
    if (s && !s->active && s->reason[0] && !cJSON_AddStringToObject(o, "reason", s->reason))
        goto fail;
    if (!s || !s->lib_loaded) return o;
    if (!cJSON_AddStringToObject(o, "path", s->library_path) ||
        !cJSON_AddStringToObject(o, "description", s->lib->description))
        goto fail;
    for (int i = 0; i < s->lib->nsegments; i++) {
        const pnb_library_segment *g = &s->lib->segments[i];
        const pnb_library_clip *cl = &s->lib->clips[g->clip];
        cJSON *e = cJSON_CreateObject();
        if (!e || !cJSON_AddItemToArray(segs, e)) {
            cJSON_Delete(e);
            goto fail;
        }
        cJSON *tags = cJSON_AddArrayToObject(e, "tags");
        int armed = 0;
        for (int k = 0; k < s->narmed; k++) armed |= s->armed[k] == i;
        for (int t = 0; tags && t < g->ntags; t++)
            if (!cJSON_AddItemToArray(tags, cJSON_CreateString(g->tags[t]))) goto fail;
        if (!cJSON_AddStringToObject(e, "name", g->name) || !tags ||
            !cJSON_AddStringToObject(e, "description", g->description) ||
            !cJSON_AddNumberToObject(e, "seconds", (g->end - g->start) / cl->motion.rate) ||
            !cJSON_AddBoolToObject(e, "armed", armed))
            goto fail;
    }
    for (int i = 0; i < s->lib->nproblems; i++)
        if (!cJSON_AddItemToArray(pr, cJSON_CreateString(s->lib->problems[i]))) goto fail;
    return o;
fail:
    cJSON_Delete(o);
    return NULL;
}

static void detect(net_splicer *s, int id, av_clock *c)
{
    if (s->narmed == 0) return;
    pnb_err e = {0};
    if (c->det_armed != s->arm_gen || !c->det) {
        if (arm_detector(s, c, &e) != 0) {
            net_bridge_log(s->b, PNB_LOG_WARN, "detector: %s", e.msg);
            c->det_armed = s->arm_gen; /* once per arm */
            return;
        }
    }
    const float *pos = pnb_splice_live_positions(s->sp, id);
    pnb_detect_hit hit;
    if (!pos || pnb_detect_push(c->det, pos, &hit) != 1) return;
    int seg = pnb_library_find(s->lib, hit.name);
    if (seg < 0) return;
    /* The clip takes over where the performer will be when the transition
     * ends: the matched phase plus the gap, at the performer's speed. */
    int max_gap = s->api->max_gap(s->rt, c->rate);
    double gap = pnb_splice_gap_frames(s->sp, c->rate, max_gap);
    double phase = hit.phase + gap * (hit.speed > 0 ? hit.speed : 1.0);
    if (cue_at(s, seg, id, phase, PNB_TRIGGER_DETECT, &e) != 0)
        net_bridge_log(s->b, PNB_LOG_INFO, "detected %s, not taken: %s", hit.name, e.msg);
    else
        net_bridge_log(s->b, PNB_LOG_INFO, "detected %s at phase %.0f (speed %.2f, cost %.3f)",
                       hit.name, hit.phase, hit.speed, hit.cost);
}

/* ---- reload ---------------------------------------------------------------------- */

/* Frees the replaced libraries no clip plays from any more. */
static void release_retired(net_splicer *s)
{
    int k = 0;
    for (int i = 0; i < s->nretired; i++) {
        if (pnb_splice_uses_library(s->sp, s->retired[i])) {
            s->retired[k++] = s->retired[i];
        } else {
            pnb_library_free(s->retired[i]);
            free(s->retired[i]);
        }
    }
    s->nretired = k;
}

static void add_name(cJSON *arr, const char *name)
{
    cJSON *v = cJSON_CreateString(name);
    if (!cJSON_AddItemToArray(arr, v)) cJSON_Delete(v);
}

/* What changed from old to new, for the reply; with the armed set moved
 * over to new's indices (names new lacks are disarmed). */
static cJSON *swap_report(net_splicer *s, const pnb_library *old, const pnb_library *nl)
{
    cJSON *o = cJSON_CreateObject();
    if (!o) return NULL;
    cJSON_AddStringToObject(o, "library", s->library_path);
    cJSON *segs = cJSON_AddArrayToObject(o, "segments");
    cJSON *added = cJSON_AddArrayToObject(o, "added");
    cJSON *removed = cJSON_AddArrayToObject(o, "removed");
    cJSON *disarmed = cJSON_AddArrayToObject(o, "disarmed");
    cJSON *playing = cJSON_AddArrayToObject(o, "playing_on");
    for (int i = 0; i < nl->nsegments; i++) {
        add_name(segs, nl->segments[i].name);
        if (pnb_library_find(old, nl->segments[i].name) < 0) add_name(added, nl->segments[i].name);
    }
    for (int i = 0; i < old->nsegments; i++)
        if (pnb_library_find(nl, old->segments[i].name) < 0) add_name(removed, old->segments[i].name);
    int k = 0;
    for (int i = 0; i < s->narmed; i++) {
        const char *name = old->segments[s->armed[i]].name;
        int id = pnb_library_find(nl, name);
        if (id >= 0) s->armed[k++] = id;
        else add_name(disarmed, name);
    }
    s->narmed = k;
    /* A clip that plays goes on to its end from the library it was cued in. */
    for (int id = 0; id < PNB_SPLICE_MAX_AVATARS; id++) {
        const char *name = pnb_splice_segment_name(s->sp, id);
        if (!name) continue;
        cJSON *p = cJSON_CreateObject();
        cJSON_AddStringToObject(p, "avatar", s->av[id].name);
        cJSON_AddStringToObject(p, "segment", name);
        cJSON_AddBoolToObject(p, "in_new_library", pnb_library_find(nl, name) >= 0);
        if (!cJSON_AddItemToArray(playing, p)) cJSON_Delete(p);
    }
    return o;
}

/* A library loaded for a reload: checked, then swapped in on the loop. */
typedef struct reload_job {
    uv_work_t work;
    net_splicer *s;
    pnb_library *nl;
    int rc;
    pnb_err err;
    uint64_t t0;
} reload_job;

/* Loads the library again into j->nl, copying unchanged clips from the
 * current one (only read, here and on the loop, while this runs). */
static void reload_load(reload_job *j)
{
    j->rc = pnb_library_load_from(j->nl, j->s->library_path, resolve_map, NULL, j->s->lib,
                                  &j->err);
    if (j->rc == 0 && j->nl->nproblems > 0)
        j->rc = pnb_err_set(&j->err, "%s%s", j->nl->problems[0],
                            j->nl->nproblems > 1 ? " (and more: pnbridge library check)" : "");
    else if (j->rc == 0 && j->nl->nsegments == 0)
        j->rc = pnb_err_set(&j->err, "%s: no segment", j->s->library_path);
}

/* The outcome of a reload on the loop: the new library swapped in, or
 * refused (the old one stays).  Returns what changed, or NULL with err. */
static cJSON *reload_finish(net_splicer *s, reload_job *j, pnb_err *err)
{
    double load_ms = (double)(uv_hrtime() - j->t0) * 1e-6;
    s->reload_ms = load_ms;
    if (j->rc != 0) {
        pnb_library_free(j->nl);
        free(j->nl);
        snprintf(s->reload_error, sizeof s->reload_error, "%.500s", j->err.msg);
        net_bridge_log(s->b, PNB_LOG_WARN, "kata library reload refused, the old one stays: %s",
                       j->err.msg);
        return pnb_err_set(err, "kata library refused, the old one stays: %s", j->err.msg), NULL;
    }
    pnb_library *old = s->lib, *nl = j->nl;
    cJSON *rep = swap_report(s, old, nl);
    s->lib = nl;
    pnb_splice_set_library(s->sp, nl);
    s->arm_gen++;
    for (int i = 0; i < PNB_SPLICE_MAX_AVATARS; i++)
        if (s->av[i].det) pnb_detect_reset(s->av[i].det);
    if (pnb_splice_uses_library(s->sp, old)) {
        s->retired[s->nretired++] = old;
    } else {
        pnb_library_free(old);
        free(old);
    }
    s->reloads++;
    s->reload_error[0] = 0;
    if (rep) cJSON_AddNumberToObject(rep, "load_ms", load_ms);
    net_bridge_log(s->b, PNB_LOG_INFO, "kata library reloaded from %s: %d segments in %.1f ms",
                   s->library_path, nl->nsegments, load_ms);
    if (!rep) pnb_err_code(err, PNB_E_NOMEM, "reloaded, but out of memory for the reply");
    return rep;
}

static void reload_work_cb(uv_work_t *w) { reload_load(w->data); }

static void reload_after_cb(uv_work_t *w, int status)
{
    reload_job *j = w->data;
    net_splicer *s = j->s;
    s->reloading = 0;
    if (status != 0 && j->rc == 0) j->rc = pnb_err_set(&j->err, "cancelled");
    if (s->closing) {
        pnb_library_free(j->nl);
        free(j->nl);
    } else {
        pnb_err e = {0};
        cJSON_Delete(reload_finish(s, j, &e));
    }
    free(j);
    if (s->closing) finish_close(s);
}

cJSON *net_splicer_reload(net_splicer *s, pnb_err *err)
{
    if (!s) return pnb_err_set(err, "splicing is off"), NULL;
    if (s->sp && s->nretired) release_retired(s);
    if (!s->sp)
        pnb_err_set(err, "splicing is off (%s): only a bridge that splices reloads its kata "
                    "library", s->reason[0] ? s->reason : "no model");
    else if (s->reloading)
        pnb_err_set(err, "a reload is loading already");
    else if (s->nretired == RETIRED_MAX)
        pnb_err_set(err, "%d older libraries still play clips; reload again when they end",
                    RETIRED_MAX);
    if (!s->sp || s->reloading || s->nretired == RETIRED_MAX) {
        net_bridge_log(s->b, PNB_LOG_WARN, "kata library reload: %s", err->msg);
        return NULL;
    }
    reload_job *j = calloc(1, sizeof *j);
    if (!j || !(j->nl = calloc(1, sizeof *j->nl))) {
        free(j);
        return pnb_err_code(err, PNB_E_NOMEM, "out of memory"), NULL;
    }
    j->s = s;
    j->t0 = uv_hrtime();
    long long bytes = pnb_library_unread_bytes(s->library_path, s->lib);
    if (bytes > RELOAD_SYNC_BYTES) {
        /* Too much to read between two frames: in the pool; the outcome
         * is logged and shown in /status. */
        j->work.data = j;
        int rc = uv_queue_work(s->loop, &j->work, reload_work_cb, reload_after_cb);
        if (rc != 0) {
            free(j->nl);
            free(j);
            return pnb_err_set(err, "cannot start loading: %s", uv_strerror(rc)), NULL;
        }
        s->reloading = 1;
        net_bridge_log(s->b, PNB_LOG_INFO, "kata library reload: reading %lld bytes of clips "
                       "beside the loop", bytes);
        cJSON *o = cJSON_CreateObject();
        cJSON_AddStringToObject(o, "library", s->library_path);
        cJSON_AddBoolToObject(o, "pending", 1);
        cJSON_AddNumberToObject(o, "bytes", (double)bytes);
        return o ? o : (pnb_err_code(err, PNB_E_NOMEM, "loading, out of memory"), NULL);
    }
    reload_load(j);
    cJSON *rep = reload_finish(s, j, err);
    free(j);
    return rep;
}

/* ---- frames ---------------------------------------------------------------------- */

const float *net_splicer_frame(net_splicer *s, int id, const char *name,
                               const pnb_axis_frame *f, uint64_t now_ns, int *same,
                               pnb_splice_state *st)
{
    *same = 1;
    *st = PNB_SPLICE_LIVE;
    if (!s || id < 0 || id >= PNB_SPLICE_MAX_AVATARS) return f->values;
    av_clock *c = &s->av[id];
    if (!s->active) {
        /* Passthrough: only when the avatar was last heard of, for /status. */
        c->seen = 1;
        c->last_ns = now_ns;
        return f->values;
    }
    /* Its frame went out early (the transition started when Z was ready). */
    int absorb = pnb_splice_owes(s->sp, id);
    if (!c->seen) {
        c->seen = 1;
        snprintf(c->name, sizeof c->name, "%s", name);
        if (!s->t0_ns) s->t0_ns = now_ns;
        c->gap_end_ns = now_ns;
    } else if (now_ns >= c->last_ns) {
        double d = (double)(now_ns - c->last_ns);
        /* After a silence covered by ticks (upstream itself was silent:
         * a busy loop never starts them, see tick_due), the frames that
         * arrive back to back are upstream catching up on the time the
         * ticks stood for:
         * one that comes less than half a period after the last frame sent
         * (a tick, or the first frame back) goes through the splicer (its
         * history and the detector see it) but not out, so the output
         * never bursts.  A frame at the normal cadence ends the catching
         * up. */
        if (c->catching_up && c->period_ns > 0 && !absorb) {
            if (now_ns >= c->last_out_ns && (double)(now_ns - c->last_out_ns) < 0.5e9 / c->rate)
                absorb = 1;
            else if (d >= 0.5 * c->period_ns && d < 3.0 * c->period_ns)
                c->catching_up = 0;
        }
        /* Frames read together (under 1 ms apart: more than any real
         * rate) and the gap of a stall or reconnect (over 100 ms: under
         * 10 fps) are not frame periods. */
        if (d >= 1e6 && d <= (double)RATE_GAP_NS) {
            c->ivl[c->nivl % RATE_WINDOW] = d;
            c->nivl++;
            c->period_ns = median_of(c->ivl, c->nivl < RATE_WINDOW ? c->nivl : RATE_WINDOW);
        }
        if (d > (double)RATE_GAP_NS) c->gap_end_ns = now_ns;
    }
    c->arr[c->narr % RATE_RING] = now_ns;
    c->narr++;
    while (c->tail < c->narr && (c->narr - c->tail > RATE_RING ||
                                 c->arr[c->tail % RATE_RING] + RATE_SPAN_NS <= now_ns))
        c->tail++;
    /* Two spans after a gap: the burst of frames that a hold-up of this
     * loop leaves right after it is out of the window by then. */
    if (now_ns - c->gap_end_ns >= 2 * RATE_SPAN_NS)
        c->period_ns = (double)RATE_SPAN_NS / (double)(c->narr - c->tail);
    if (c->period_ns > 0) c->rate = snap_rate(1e9 / c->period_ns);
    c->last_ns = now_ns;
    c->next_tick_ns = 0;
    c->input = INPUT_FLOWING;
    pnb_splice_set_time(s->sp, now_ns);
    const float *out = pnb_splice_frame(s->sp, id, f->values, f->nvalues, c->rate, st, same);
    if (!out) {
        *same = 1;
        return f->values;
    }
    /* With lookahead the splicer asks for its returns to live itself. */
    pnb_splice_job *rj = pnb_splice_take_job(s->sp);
    pnb_err e = {0};
    if (rj && queue_job(s, rj, &e) != 0)
        net_bridge_log(s->b, PNB_LOG_WARN, "return to live: %s", e.msg);
    /* The detector watches the live performer only; after a splice its
     * window would straddle the clip, so it starts afresh. */
    if (*st == PNB_SPLICE_LIVE && !c->was_live && c->det) pnb_detect_reset(c->det);
    c->was_live = *st == PNB_SPLICE_LIVE;
    if (*st == PNB_SPLICE_LIVE && !s->working) detect(s, id, c);
    if (absorb) return NULL;
    c->last_out_ns = now_ns;
    return out;
}

void net_splicer_forget(net_splicer *s, int id)
{
    if (!s || id < 0 || id >= PNB_SPLICE_MAX_AVATARS) return;
    av_clock *c = &s->av[id];
    pnb_detector *det = c->det;
    int armed = c->det_armed;
    memset(c, 0, sizeof *c);
    c->rate = DEFAULT_RATE;
    /* The detector's memory is the old performer's: kept, but emptied. */
    c->det = det;
    c->det_armed = armed;
    if (det) pnb_detect_reset(det);
    if (s->sp) pnb_splice_forget(s->sp, id);
}

/* ---- timer: stalls and the schedule ------------------------------------------------- */

static void run_schedule(net_splicer *s, uint64_t now)
{
    const pnb_config *cfg = &s->cfg;
    if (!cfg->nschedule || !s->t0_ns || s->working) return;
    double t = (double)(now - s->t0_ns) * 1e-9 - s->sched_cycle * cfg->schedule_repeat_s;
    if (s->sched_next >= cfg->nschedule) {
        if (cfg->schedule_repeat_s > 0 && t >= cfg->schedule_repeat_s) {
            s->sched_cycle++;
            s->sched_next = 0;
        }
        return;
    }
    const pnb_cue_at *q = &cfg->schedule[s->sched_next];
    if (t < q->at_s) return;
    int id = -1;
    if (q->avatar[0]) {
        for (int i = 0; i < PNB_SPLICE_MAX_AVATARS; i++)
            if (s->av[i].seen && strcmp(s->av[i].name, q->avatar) == 0) id = i;
    } else {
        id = first_avatar(s);
    }
    pnb_err e = {0};
    int seg = pnb_library_find(s->lib, q->segment);
    s->sched_next++;
    if (id < 0 || seg < 0 || cue_at(s, seg, id, 0, PNB_TRIGGER_SCHEDULE, &e) != 0)
        net_bridge_log(s->b, PNB_LOG_WARN, "schedule: cue %s at %.1f s not taken: %s", q->segment,
                       q->at_s, id < 0 ? "no such avatar" : seg < 0 ? "no such segment" : e.msg);
}

/* How long upstream has really been silent for avatar c: from its last
 * frame to the time up to which the loop has read what arrived, never to
 * now, so frames that wait in the socket behind a busy callback count as
 * late, not as missing. */
static uint64_t silence_of(const net_splicer *s, const av_clock *c, uint64_t now)
{
    uint64_t seen = net_looptime_seen(&s->lt);
    if (seen > now) seen = now;
    return seen > c->last_ns ? seen - c->last_ns : 0;
}

/* 1 when the loop has looked at its sockets within the last half period
 * (at least LOOK_NS): a tick now stands for a frame that is not there,
 * rather than for one that waits unread behind a long callback. */
static int loop_looked(const net_splicer *s, double period, uint64_t now)
{
    uint64_t seen = net_looptime_seen(&s->lt);
    double fresh = 0.5 * period > LOOK_NS ? 0.5 * period : LOOK_NS;
    return seen && (seen >= now || (double)(now - seen) <= fresh);
}

/* Moves avatar c's input on from flowing to held to lost as its silence
 * grows; returns 1 when a tick is due now. */
static int tick_due(const net_splicer *s, av_clock *c, uint64_t now)
{
    double period = 1e9 / c->rate;
    uint64_t silent = silence_of(s, c, now);
    if (c->input == INPUT_LOST) return 0;
    if (c->input == INPUT_FLOWING && (double)silent < STALL_PERIODS * period) return 0;
    if ((double)silent >= s->cfg.hold_ms * 1e6) {
        c->input = INPUT_LOST;
        c->next_tick_ns = 0;
        return 0;
    }
    /* The loop was busy just now: its next poll reads the frame or shows
     * it is missing, and the tick waits for that (a timer period). */
    if (!loop_looked(s, period, now)) return 0;
    if (c->input == INPUT_FLOWING) {
        c->input = INPUT_HELD;
        c->next_tick_ns = now; /* the own clock starts now, not where upstream stopped */
    }
    return now >= c->next_tick_ns;
}

static void on_timer(uv_timer_t *t)
{
    net_splicer *s = t->data;
    uint64_t now = uv_hrtime();
    for (int id = 0; id < PNB_SPLICE_MAX_AVATARS; id++) {
        av_clock *c = &s->av[id];
        if (!c->seen || !tick_due(s, c, now)) continue;
        /* Upstream is silent: one frame, at most one per period. */
        pnb_splice_state st;
        uint64_t period = (uint64_t)(1e9 / c->rate);
        pnb_splice_set_time(s->sp, c->next_tick_ns);
        const float *out = pnb_splice_tick(s->sp, id, &st);
        /* On the clock while the timer keeps up; a late timer skips the
         * periods it missed instead of catching up, and never sends two
         * ticks closer than half a period. */
        c->next_tick_ns += period;
        if (c->next_tick_ns < now + period / 2) c->next_tick_ns = now + period / 2;
        if (!out) continue;
        c->catching_up = 1;
        c->last_out_ns = now;
        /* The layout is the avatar's last: the splicer keeps it. */
        s->publish(s->user, id, out, pnb_splice_nvalues(s->sp, id), st, now);
    }
    run_schedule(s, now);
    if (s->nretired) release_retired(s);
}

/* ---- status ---------------------------------------------------------------------------- */

cJSON *net_splicer_status_json(const net_splicer *s, uint64_t started_ns)
{
    cJSON *o = cJSON_CreateObject();
    if (!o) return NULL;
    cJSON_AddStringToObject(o, "mode", s && s->active ? "splicing" : "passthrough");
    if (!s) return o;
    if (s->reason[0]) cJSON_AddStringToObject(o, "reason", s->reason);
    else cJSON_AddNullToObject(o, "reason");
    cJSON_AddStringToObject(o, "model", s->model_path);
    cJSON_AddStringToObject(o, "library", s->library_path);
    cJSON *segs = cJSON_AddArrayToObject(o, "segments");
    for (int i = 0; s->lib_loaded && i < s->lib->nsegments; i++)
        cJSON_AddItemToArray(segs, cJSON_CreateString(s->lib->segments[i].name));
    cJSON *pr = cJSON_AddArrayToObject(o, "library_problems");
    for (int i = 0; s->lib_loaded && i < s->lib->nproblems; i++)
        cJSON_AddItemToArray(pr, cJSON_CreateString(s->lib->problems[i]));
    cJSON *rl = cJSON_AddObjectToObject(o, "reload");
    cJSON_AddNumberToObject(rl, "count", (double)s->reloads);
    cJSON_AddBoolToObject(rl, "loading", s->reloading);
    cJSON_AddNumberToObject(rl, "last_ms", s->reload_ms);
    if (s->reload_error[0]) cJSON_AddStringToObject(rl, "refused", s->reload_error);
    else cJSON_AddNullToObject(rl, "refused");
    cJSON_AddItemToObject(o, "armed", net_splicer_armed_json(s));
    cJSON_AddBoolToObject(o, "computing", s->working);
    /* Written by the pool's job before its completion: read when none is out. */
    if (!s->working && s->nice_known) cJSON_AddNumberToObject(o, "connector_nice", s->nice_ran);
    else cJSON_AddNullToObject(o, "connector_nice");
    cJSON_AddNumberToObject(o, "gap_ms", s->cfg.gap_ms);
    cJSON_AddNumberToObject(o, "blend_ms", s->cfg.blend_ms);
    cJSON_AddNumberToObject(o, "lookahead_ms", s->cfg.lookahead_ms);
    cJSON_AddNumberToObject(o, "hold_ms", s->cfg.hold_ms);
    /* The loop's longest turn tells an operator whether frames went out
     * late (a busy callback) when upstream was not silent. */
    cJSON *lp = cJSON_AddObjectToObject(o, "loop");
    cJSON_AddNumberToObject(lp, "turn_max_ms", (double)s->lt.turn_max_ns * 1e-6);
    cJSON_AddNumberToObject(lp, "turns_over_50ms", (double)s->lt.turns_over_50ms);
    /* Set once at load, never by the pool's job: safe to read here. */
    cJSON_AddBoolToObject(o, "mirror", s->rt && s->api->mirror(s->rt));
    cJSON_AddBoolToObject(o, "reverse", s->rt && s->api->reverse(s->rt));
    cJSON_AddBoolToObject(o, "gate", s->rt && s->api->gate(s->rt));
    cJSON_AddNumberToObject(o, "failures", (double)s->failures);
    cJSON *tr = cJSON_AddArrayToObject(o, "transitions");
    int n = 0;
    const pnb_splice_event *ev = s->sp ? pnb_splice_events(s->sp, &n) : NULL;
    for (int i = 0; i < n; i++) {
        const pnb_splice_event *e = &ev[i];
        cJSON *x = cJSON_CreateObject();
        cJSON_AddNumberToObject(x, "seq", (double)e->seq);
        cJSON_AddStringToObject(x, "avatar", s->av[e->avatar].name);
        if (e->segment[0]) cJSON_AddStringToObject(x, "segment", e->segment);
        else cJSON_AddNullToObject(x, "segment");
        cJSON_AddStringToObject(x, "trigger", pnb_trigger_name(e->trigger));
        cJSON_AddNumberToObject(x, "t_s", e->t_ns > started_ns ? (double)(e->t_ns - started_ns) * 1e-9 : 0);
        cJSON_AddNumberToObject(x, "phase_s", e->phase_s);
        cJSON_AddNumberToObject(x, "connector_ms", e->connector_ms);
        /* From Z ready to the first transition frame sent: at most a period. */
        if (e->first_ns >= e->t_ns && e->first_ns)
            cJSON_AddNumberToObject(x, "ready_to_first_ms", (double)(e->first_ns - e->t_ns) * 1e-6);
        else
            cJSON_AddNullToObject(x, "ready_to_first_ms");
        cJSON_AddNumberToObject(x, "gap_frames", e->gap);
        cJSON_AddNumberToObject(x, "jump_in_cm_s", e->jump_in);
        cJSON_AddNumberToObject(x, "jump_out_cm_s", e->jump_out);
        cJSON_AddNumberToObject(x, "live_jump_cm_s", e->ref_jump);
        cJSON_AddItemToArray(tr, x);
    }
    return o;
}

/* The avatar's input now.  The timer moves it on while splicing; in
 * passthrough nothing is sent in a silence, so a silent avatar is lost. */
static av_input input_of(const net_splicer *s, const av_clock *c, uint64_t now)
{
    if (s->active) return c->input;
    if (!c->seen) return INPUT_FLOWING;
    return (double)silence_of(s, c, now) >= STALL_PERIODS * 1e9 / c->rate ? INPUT_LOST
                                                                          : INPUT_FLOWING;
}

/* The detector's live match of each armed segment, for the console's
 * meters: "match": {"threshold": T, "costs": {segment: cost or null}}, the
 * cost the detector's (RMS leg lengths; it fires below T), null while its
 * window fills or the avatar is not live.  Nothing when nothing is armed. */
static void add_match_json(const net_splicer *s, int id, cJSON *a)
{
    if (!s || !s->active || s->narmed == 0 || id < 0 || id >= PNB_SPLICE_MAX_AVATARS) return;
    const av_clock *c = &s->av[id];
    pnb_detect_opts o;
    pnb_detect_opts_default(&o, c->seen ? c->rate : 60);
    cJSON *m = cJSON_AddObjectToObject(a, "match");
    cJSON *costs = m ? cJSON_AddObjectToObject(m, "costs") : NULL;
    if (!costs) return;
    cJSON_AddNumberToObject(m, "threshold", o.threshold);
    int current = c->det && c->det_armed == s->arm_gen;
    for (int i = 0; i < s->narmed; i++) {
        double cost = current ? pnb_detect_cost(c->det, i) : (double)INFINITY;
        const char *name = s->lib->segments[s->armed[i]].name;
        if (isfinite(cost)) cJSON_AddNumberToObject(costs, name, cost);
        else cJSON_AddNullToObject(costs, name);
    }
}

void net_splicer_avatar_json(const net_splicer *s, int id, cJSON *a)
{
    const char *seg = NULL;
    pnb_splice_state st = PNB_SPLICE_LIVE;
    av_input in = INPUT_FLOWING;
    if (s && id >= 0 && id < PNB_SPLICE_MAX_AVATARS) {
        if (s->active) {
            st = pnb_splice_state_of(s->sp, id, NULL, NULL);
            seg = pnb_splice_segment_name(s->sp, id);
        }
        in = input_of(s, &s->av[id], uv_hrtime());
    }
    /* An avatar without live input is never shown as live: its last pose is
     * held (a clip or transition carries on and shows as such), or nothing
     * is sent for it any more. */
    const char *source = pnb_splice_source_name(st), *state = pnb_splice_state_name(st);
    if (in == INPUT_LOST) source = state = "lost";
    else if (in == INPUT_HELD && (st == PNB_SPLICE_LIVE || st == PNB_SPLICE_TRANSITION_OUT))
        source = state = "held";
    cJSON_AddStringToObject(a, "source", source);
    cJSON_AddStringToObject(a, "state", state);
    if (seg) cJSON_AddStringToObject(a, "segment", seg);
    else cJSON_AddNullToObject(a, "segment");
    if (s && s->active && id >= 0 && id < PNB_SPLICE_MAX_AVATARS && s->av[id].seen)
        cJSON_AddNumberToObject(a, "rate", s->av[id].rate);
    add_match_json(s, id, a);
}

void net_splicer_counters(const net_splicer *s, uint64_t *transitions, uint64_t *failures,
                          double *connector_ms)
{
    int n = 0;
    const pnb_splice_event *ev = s && s->sp ? pnb_splice_events(s->sp, &n) : NULL;
    *transitions = n ? ev[n - 1].seq : 0;
    *failures = s ? s->failures : 0;
    *connector_ms = s ? s->last_ms : 0;
}

int net_splicer_next_event(net_splicer *s, char *buf, size_t cap)
{
    int n = 0;
    const pnb_splice_event *ev = s && s->sp ? pnb_splice_events(s->sp, &n) : NULL;
    for (int i = 0; i < n; i++) {
        const pnb_splice_event *e = &ev[i];
        if (e->seq <= s->seen_events) continue;
        s->seen_events = e->seq;
        snprintf(buf, cap,
                 "{\"avatar\":\"%s\",\"segment\":%s%s%s,\"trigger\":\"%s\",\"phase\":%.3f,"
                 "\"connector_ms\":%.3f,\"seq\":%llu}",
                 s->av[e->avatar].name, e->segment[0] ? "\"" : "", e->segment[0] ? e->segment : "null",
                 e->segment[0] ? "\"" : "", pnb_trigger_name(e->trigger), e->phase_s,
                 e->connector_ms, (unsigned long long)e->seq);
        return 1;
    }
    return 0;
}

/* ---- close ------------------------------------------------------------------------------ */

static void free_all(net_splicer *s)
{
    void (*done)(void *) = s->done;
    void *arg = s->done_arg;
    for (int i = 0; i < PNB_SPLICE_MAX_AVATARS; i++) pnb_detect_free(s->av[i].det);
    pnb_splice_free(s->sp);
    if (s->lib_loaded) pnb_library_free(s->lib);
    free(s->lib);
    for (int i = 0; i < s->nretired; i++) {
        pnb_library_free(s->retired[i]);
        free(s->retired[i]);
    }
    if (s->rt) s->api->release(s->rt);
    free(s);
    if (done) done(arg);
}

static void on_timer_closed(uv_handle_t *h)
{
    net_splicer *s = h->data;
    s->timer_open = 0;
    finish_close(s);
}

static void on_looptime_closed(void *arg)
{
    net_splicer *s = arg;
    s->lt_open = 0;
    finish_close(s);
}

static void finish_close(net_splicer *s)
{
    if (s->working || s->timer_open || s->lt_open || s->reloading) return;
    free_all(s);
}

void net_splicer_close(net_splicer *s, void (*done)(void *arg), void *arg)
{
    if (!s) {
        if (done) done(arg);
        return;
    }
    int first = !s->closing;
    s->closing = 1;
    s->done = done;
    s->done_arg = arg;
    if (first && s->lt_open) net_looptime_close(&s->lt, on_looptime_closed, s);
    if (s->timer_open) {
        if (!uv_is_closing((uv_handle_t *)&s->timer)) {
            uv_timer_stop(&s->timer);
            uv_close((uv_handle_t *)&s->timer, on_timer_closed);
        }
        return;
    }
    finish_close(s);
}
