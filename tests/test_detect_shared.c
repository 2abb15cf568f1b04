/* The kata detector on real motion: the Bandai-Namco clips of the shared
 * data (CC BY-NC 4.0), read in place, skipped when absent.
 *
 * Segments (the kata stand-ins).  The fighting clips have distinct,
 * repeated strikes: slash_normal_001, slash_normal_002, kick_normal_001,
 * punch_normal_001 and punch_normal_002.  Each gives one segment of 2 s
 * starting 0.1 s before its first strike: the first frame where the joints
 * move faster than ONSET_LPS leg lengths per second (root-relative, RMS
 * over joints).  Each also gives its mirror image (the strike with the
 * other hand and foot), a different kata: 10 segments armed at once.
 *
 * Background: every clip of the other motions (walk, walk-back, -left,
 * -right, run, dash, bow, bye, byebye, guide, respond, call, dance), never
 * a slash, kick or punch, so nothing near-identical to a segment.
 *
 * The stream is 120 fps (the PN rate; the clips are resampled from 30 fps
 * with Catmull-Rom), and 60 fps for the inserted performances too, with
 * gaussian noise of NOISE_CM on every coordinate.
 * Pieces are joined by pnb_reroot (each starts where and facing how the
 * previous one ended) and a 0.1 s linear crossfade on the background side,
 * so every inserted segment starts intact.
 *
 * 1. Inserted performances: each segment at speed 0.85, 1 and 1.15
 *    (resample), between two pieces of random background (2 s before,
 *    1.5 s after), CONTEXTS times each.  A trial succeeds when the first
 *    trigger comes after the segment starts, names the right segment and
 *    has its phase within PHASE_TOL_S of the truth.  >= 95 % must.
 * 2. Non-segment motion: all background clips, then all again mirrored,
 *    one continuous stream with the 10 segments armed.  At most 1 false
 *    trigger per 10 minutes.
 * 3. Repetitions, reported only: the later strikes of each segment's own
 *    clip, the same kata performed again rather than replayed.
 * The figures are printed for the issue note.  The default threshold and
 * release were chosen from the sweep printed last: the same three runs at
 * other thresholds (release = 1.5 x threshold). */
#include <time.h>

#include "model/dataset.h"
#include "src/splice/detect.h"
#include "src/bvh/features.h"
#include "src/bvh/resample.h"
#include "tests/support/check.h"

#define NV (PNB_MODEL_NJOINTS * 3)
#define CLIP_RATE 30.0
#define NOISE_CM 1.0
#define FADE 12              /* crossfade, stream frames (0.1 s) */
#define SEG_FRAMES 61        /* 2 s at 30 fps */
#define ONSET_LPS 0.5
#define CONTEXTS 6
#define PHASE_TOL_S 0.1
#define MAX_CLIPS 256
#define NSEG_SRC 5
#define NSEG (2 * NSEG_SRC)

static const char *const seg_src[NSEG_SRC] = {
    "slash_normal_001", "slash_normal_002", "kick_normal_001", "punch_normal_001",
    "punch_normal_002"};

typedef struct clip {
    char name[128];    /* e.g. "walk_happy_001" */
    char motion[32];   /* e.g. "walk" */
    float *pos;        /* (T, 63) cm at 30 fps */
    int T;
} clip;

static clip clips[MAX_CLIPS];
static int n_clips;
static const pnb_jointmap *g_map;

/* ---- helpers -------------------------------------------------------------- */

static unsigned long long rng = 0x9e3779b97f4a7c15ULL;

static double uniform(void)
{
    rng = rng * 6364136223846793005ULL + 1442695040888963407ULL;
    return ((double)(rng >> 11) + 0.5) / 9007199254740992.0;
}

static double gauss(void)
{
    double a = uniform(), b = uniform();
    return sqrt(-2 * log(a)) * cos(6.283185307179586 * b);
}

static int cmp_double(const void *a, const void *b)
{
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

/* Quantile q of n values (sorted in place). */
static double quantile(double *v, int n, double q)
{
    if (n == 0) return NAN;
    qsort(v, (size_t)n, sizeof *v, cmp_double);
    int i = (int)ceil(q * n) - 1;
    return v[i < 0 ? 0 : i >= n ? n - 1 : i];
}

static double now_s(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

/* in (T, 63) at rin fps to a new (*Tout, 63) at rout; caller frees. */
static float *resample_new(const float *in, int T, double rin, double rout, int *Tout)
{
    int n = pnb_resample_count(T, rin, rout);
    float *out = malloc((size_t)(n > 0 ? n : 1) * NV * sizeof *out);
    pnb_err err = {0};
    if (!out || pnb_resample(in, T, NV, rin, rout, PNB_INTERP_CUBIC, out, &err) != n) {
        free(out);
        *Tout = 0;
        return NULL;
    }
    *Tout = n;
    return out;
}

/* A growing stream of frames. */
typedef struct buf {
    float *p;
    int n, cap;
} buf;

static float *buf_grow(buf *b, int more)
{
    if (b->n + more > b->cap) {
        int cap = b->cap ? b->cap : 1024;
        while (cap < b->n + more) cap *= 2;
        float *p = realloc(b->p, (size_t)cap * NV * sizeof *p);
        if (!p) return NULL;
        b->p = p;
        b->cap = cap;
    }
    float *at = b->p + (size_t)b->n * NV;
    b->n += more;
    return at;
}

/* Places piece (n frames, modified) so that its first frame stands where
 * and faces how b's last frame does. */
static void reroot_to(const buf *b, const float *last, float *piece, int n)
{
    if (b->n == 0 && !last) return;
    const float *ref = last ? last : b->p + (size_t)(b->n - 1) * NV;
    pnb_reroot(piece, n, 0, (double)ref[0], (double)ref[2], pnb_heading(ref, 0), NULL);
}

/* Appends piece after b.  fade_tail: b's last FADE frames blend into the
 * piece's first frame (the piece stays intact); otherwise the piece's
 * first FADE frames blend out of b's last frame. */
static int append(buf *b, float *piece, int n, int fade_tail)
{
    reroot_to(b, NULL, piece, n);
    if (b->n > 0 && fade_tail) {
        int k = b->n < FADE ? b->n : FADE;
        for (int t = 0; t < k; t++) {
            float *p = b->p + (size_t)(b->n - k + t) * NV;
            double w = (t + 1.0) / (k + 1.0);
            for (int i = 0; i < NV; i++)
                p[i] = (float)((1 - w) * (double)p[i] + w * (double)piece[i]);
        }
    } else if (b->n > 0) {
        const float *last = b->p + (size_t)(b->n - 1) * NV;
        for (int t = 0; t < FADE && t < n; t++) {
            double w = (t + 1.0) / (FADE + 1.0);
            float *p = piece + (size_t)t * NV;
            for (int i = 0; i < NV; i++)
                p[i] = (float)((1 - w) * (double)last[i] + w * (double)p[i]);
        }
    }
    float *at = buf_grow(b, n);
    if (!at) return -1;
    memcpy(at, piece, (size_t)n * NV * sizeof *at);
    return 0;
}

static void add_noise(float *p, size_t n)
{
    for (size_t i = 0; i < n; i++) p[i] += (float)(NOISE_CM * gauss());
}

/* ---- data ----------------------------------------------------------------- */

static int load_clips(const char *shared, pnb_jointmap *map)
{
    char dir[4096], map_path[4096];
    const char *src = getenv("PNB_SOURCE_DIR");
    snprintf(dir, sizeof dir, "%s/bandai-namco-1/data", shared);
    snprintf(map_path, sizeof map_path, "%s/model/maps/bandai-namco.json",
             src && *src ? src : ".");
    pnb_err err = {0};
    if (pnb_jointmap_load(map_path, map, &err) != 0) {
        printf("SKIP: %s\n", err.msg);
        return -1;
    }
    char **files;
    int n;
    const char *paths[1] = {dir};
    if (nn_data_list(paths, 1, &files, &n, &err) != 0) {
        printf("SKIP: %s\n", err.msg);
        return -1;
    }
    for (int i = 0; i < n && n_clips < MAX_CLIPS; i++) {
        clip *c = &clips[n_clips];
        double rate, leg;
        if (nn_clip_read(files[i], map, &c->pos, &c->T, &rate, &leg, &err) != 0) {
            CHECK_MSG(0, "%s", err.msg);
            continue;
        }
        CHECK_NEAR(rate, CLIP_RATE, 1e-9);
        const char *base = strrchr(files[i], '/');
        base = base ? base + 1 : files[i];
        if (strncmp(base, "dataset-1_", 10) == 0) base += 10;
        snprintf(c->name, sizeof c->name, "%s", base);
        char *dot = strrchr(c->name, '.');
        if (dot) *dot = '\0';
        size_t ml = strcspn(c->name, "_");
        if (ml >= sizeof c->motion) ml = sizeof c->motion - 1;
        memcpy(c->motion, c->name, ml);
        c->motion[ml] = '\0';
        n_clips++;
    }
    nn_data_list_free(files, n);
    return n_clips > 0 ? 0 : -1;
}

static int is_segment_motion(const clip *c)
{
    return strcmp(c->motion, "slash") == 0 || strcmp(c->motion, "kick") == 0 ||
           strcmp(c->motion, "punch") == 0;
}

static const clip *find_clip(const char *name)
{
    for (int i = 0; i < n_clips; i++)
        if (strcmp(clips[i].name, name) == 0) return &clips[i];
    return NULL;
}

/* First frame where the joints move faster than ONSET_LPS (root-relative,
 * heading frame, RMS over the 20 joints, mean of 3 frames), or -1. */
static int onset(const clip *c)
{
    float *f = malloc((size_t)c->T * PNB_FEATURES * sizeof *f);
    pnb_err err = {0};
    int at = -1;
    if (f && pnb_features_from_positions(c->pos, c->T, pnb_leg_length(c->pos), f, &err) == 0) {
        for (int t = 3; t < c->T && at < 0; t++) {
            double e = 0;
            for (int u = t - 2; u <= t; u++)
                for (int k = PNB_FEAT_JOINTS; k < PNB_FEATURES; k++) {
                    double dv = (double)(f[u * PNB_FEATURES + k] - f[(u - 1) * PNB_FEATURES + k]);
                    e += dv * dv;
                }
            if (sqrt(e / 3 / 20) * CLIP_RATE > ONSET_LPS) at = t - 2;
        }
    }
    free(f);
    return at;
}

typedef struct segment {
    char name[64];
    const clip *src;
    int start;                  /* frame in src */
    float pos[SEG_FRAMES * NV]; /* 30 fps */
} segment;

static segment segs[NSEG];

static int make_segments(void)
{
    for (int i = 0; i < NSEG_SRC; i++) {
        const clip *c = find_clip(seg_src[i]);
        CHECK_MSG(c != NULL, "clip %s missing", seg_src[i]);
        if (!c) return -1;
        int on = onset(c);
        CHECK_MSG(on >= 0 && on + SEG_FRAMES <= c->T, "%s: onset %d", c->name, on);
        if (on < 0) return -1;
        int start = on >= 3 ? on - 3 : 0;
        if (start + SEG_FRAMES > c->T) start = c->T - SEG_FRAMES;
        for (int m = 0; m < 2; m++) {
            segment *s = &segs[2 * i + m];
            s->src = c;
            s->start = start;
            memcpy(s->pos, c->pos + (size_t)start * NV, sizeof s->pos);
            if (m) pnb_jointmap_mirror(g_map, s->pos, SEG_FRAMES);
            snprintf(s->name, sizeof s->name, "%.40s%s", c->name, m ? "~mirror" : "");
        }
        printf("segment %-16s frames %3d..%3d (%.2f..%.2f s), and its mirror\n", c->name,
               start, start + SEG_FRAMES - 1, start / CLIP_RATE,
               (start + SEG_FRAMES - 1) / CLIP_RATE);
    }
    return 0;
}

static double g_rate = 120.0; /* the stream's */

static pnb_detector *make_detector(double threshold)
{
    pnb_detect_opts o;
    pnb_detect_opts_default(&o, g_rate);
    if (threshold > 0) {
        o.threshold = threshold;
        o.release = 1.5 * threshold;
    }
    pnb_err err = {0};
    pnb_detector *d = pnb_detect_create(&o, NSEG, &err);
    CHECK_MSG(d != NULL, "create: %s", err.msg);
    if (!d) return NULL;
    for (int i = 0; i < NSEG; i++) {
        int id = pnb_detect_arm(d, segs[i].name, segs[i].pos, SEG_FRAMES, CLIP_RATE, &err);
        CHECK_MSG(id == i, "arm %s: %s", segs[i].name, err.msg);
    }
    return d;
}

/* A random background piece of n frames at 30 fps, copied into out. */
static void background_piece(float *out, int n)
{
    for (;;) {
        const clip *c = &clips[(int)(uniform() * n_clips) % n_clips];
        if (is_segment_motion(c) || c->T < n) continue;
        int at = (int)(uniform() * (c->T - n + 1)) % (c->T - n + 1);
        memcpy(out, c->pos + (size_t)at * NV, (size_t)n * NV * sizeof *out);
        if (uniform() < 0.5) pnb_jointmap_mirror(g_map, out, n);
        return;
    }
}

/* ---- 1. inserted performances --------------------------------------------- */

#define MAX_TRIALS (NSEG * 3 * CONTEXTS)

typedef struct trials {
    int n, ok, missed, wrong, early, phase_bad;
    int n_lat;
    double latency[MAX_TRIALS], phase_err[MAX_TRIALS], speed_err[MAX_TRIALS];
    double cost[MAX_TRIALS];
} trials;

static void run_trial(pnb_detector *d, int si, double speed, int verbose, trials *tr)
{
    float a30[61 * NV], b30[46 * NV];
    background_piece(a30, 61);
    background_piece(b30, 46);
    int Ta, Ts, Tb;
    float *a = resample_new(a30, 61, CLIP_RATE, g_rate, &Ta);
    float *s = resample_new(segs[si].pos, SEG_FRAMES, CLIP_RATE * speed, g_rate, &Ts);
    float *b = resample_new(b30, 46, CLIP_RATE, g_rate, &Tb);
    buf st = {0};
    if (!a || !s || !b || append(&st, a, Ta, 0) || append(&st, s, Ts, 1) ||
        append(&st, b, Tb, 0)) {
        CHECK_MSG(0, "out of memory building a trial");
        goto done;
    }
    add_noise(st.p, (size_t)st.n * NV);
    pnb_detect_reset(d);
    int n0 = Ta, at = -1; /* the segment's first frame; the trigger's */
    pnb_detect_hit h;
    for (int f = 0; f < st.n && at < 0; f++)
        if (pnb_detect_push(d, st.p + (size_t)f * NV, &h)) at = f;
    tr->n++;
    if (at < 0) {
        tr->missed++;
        if (verbose) printf("  missed %s at speed %.2f\n", segs[si].name, speed);
        goto done;
    }
    if (at < n0) {
        tr->early++;
        if (verbose)
            printf("  fired %s on the background before %s (speed %.2f)\n", h.name,
                   segs[si].name, speed);
        goto done;
    }
    if (h.id != si) {
        tr->wrong++;
        if (verbose) printf("  %s at speed %.2f fired %s\n", segs[si].name, speed, h.name);
        goto done;
    }
    double truth = (double)(at - n0) * speed; /* segment frames at the stream rate */
    double perr = (h.phase - truth) / g_rate;
    int k = tr->n_lat++;
    tr->phase_err[k] = fabs(perr);
    tr->speed_err[k] = fabs(h.speed - speed);
    tr->cost[k] = h.cost;
    tr->latency[k] = ((double)at - ((double)n0 + pnb_detect_opening_end(d) / speed)) / g_rate;
    if (fabs(perr) > PHASE_TOL_S) {
        tr->phase_bad++;
        if (verbose)
            printf("  %s at speed %.2f: phase off by %.3f s\n", segs[si].name, speed, perr);
        goto done;
    }
    tr->ok++;
done:
    free(a);
    free(s);
    free(b);
    free(st.p);
}

/* Returns the detection rate in %. */
static double run_inserted(pnb_detector *d, int verbose)
{
    static trials tr;
    static const double speeds[3] = {0.85, 1.0, 1.15};
    memset(&tr, 0, sizeof tr);
    rng = 12345;
    for (int si = 0; si < NSEG; si++)
        for (int k = 0; k < 3; k++)
            for (int c = 0; c < CONTEXTS; c++) run_trial(d, si, speeds[k], verbose, &tr);
    double rate = 100.0 * tr.ok / tr.n;
    if (!verbose) return rate;
    int n = tr.n_lat;
    double lat_med = quantile(tr.latency, n, 0.5), lat_p95 = quantile(tr.latency, n, 0.95);
    double ph_med = quantile(tr.phase_err, n, 0.5), ph_p95 = quantile(tr.phase_err, n, 0.95);
    double sp_med = quantile(tr.speed_err, n, 0.5), sp_p95 = quantile(tr.speed_err, n, 0.95);
    double c_med = quantile(tr.cost, n, 0.5), c_max = quantile(tr.cost, n, 1.0);
    printf("inserted at %g fps: %d trials (%d segments x speeds 0.85/1/1.15 x %d contexts), "
           "noise %.1f cm\n", g_rate, tr.n, NSEG, CONTEXTS, NOISE_CM);
    printf("inserted at %g fps: detected %d (%.1f %%); missed %d, wrong segment %d, fired "
           "before the segment %d, phase off by > %.2f s %d\n", g_rate, tr.ok, rate,
           tr.missed, tr.wrong, tr.early, PHASE_TOL_S, tr.phase_bad);
    printf("inserted at %g fps: latency after the opening's end median %.3f s, p95 %.3f s; "
           "|phase error| median %.3f s, p95 %.3f s; |speed error| median %.3f, p95 %.3f; "
           "cost median %.4f, max %.4f\n", g_rate, lat_med, lat_p95, ph_med, ph_p95, sp_med,
           sp_p95, c_med, c_max);
    CHECK_MSG(rate >= 95.0, "detection rate %.1f %% < 95 %%", rate);
    CHECK(n > 0 && lat_p95 < 0.25);
    CHECK(n > 0 && ph_p95 < PHASE_TOL_S);
    return rate;
}

/* ---- 2. non-segment motion ------------------------------------------------ */

/* Returns false triggers per 10 minutes. */
static double run_background(pnb_detector *d, int verbose, int print_time)
{
    rng = 777;
    pnb_detect_reset(d);
    buf st = {0};
    float last[NV];
    int have_last = 0, false_hits = 0;
    long long frames = 0;
    double t_push = 0, low[NSEG];
    for (int i = 0; i < NSEG; i++) low[i] = INFINITY;
    for (int pass = 0; pass < 2; pass++)
        for (int ci = 0; ci < n_clips; ci++) {
            const clip *c = &clips[ci];
            if (is_segment_motion(c)) continue;
            int T;
            float *p = resample_new(c->pos, c->T, CLIP_RATE, g_rate, &T);
            if (!p) {
                CHECK_MSG(0, "out of memory");
                continue;
            }
            if (pass) pnb_jointmap_mirror(g_map, p, T);
            /* Each clip joins where the previous one ended: that frame
             * leads the buffer and is not pushed again. */
            st.n = 0;
            if (have_last) memcpy(buf_grow(&st, 1), last, sizeof last);
            append(&st, p, T, 0);
            int from = have_last ? 1 : 0;
            memcpy(last, st.p + (size_t)(st.n - 1) * NV, sizeof last);
            have_last = 1;
            add_noise(st.p + (size_t)from * NV, (size_t)(st.n - from) * NV);
            double t0 = now_s();
            for (int f = from; f < st.n; f++) {
                pnb_detect_hit h;
                if (pnb_detect_push(d, st.p + (size_t)f * NV, &h)) {
                    false_hits++;
                    if (verbose)
                        printf("  false trigger: %s in %s%s at %.2f s (cost %.4f)\n", h.name,
                               c->name, pass ? " (mirrored)" : "", (f - from) / g_rate,
                               h.cost);
                }
                if (verbose)
                    for (int k = 0; k < NSEG; k++) {
                        double cst = pnb_detect_cost(d, k);
                        if (cst < low[k]) low[k] = cst;
                    }
            }
            t_push += now_s() - t0;
            frames += st.n - from;
            free(p);
        }
    free(st.p);
    double minutes = (double)frames / g_rate / 60.0;
    double per10 = false_hits / minutes * 10.0;
    if (print_time)
        printf("time per push with %d segments armed: %.2f us (mean over %lld pushes at %g "
               "fps, no cost reads)\n", NSEG, 1e6 * t_push / (double)frames, frames, g_rate);
    if (!verbose) return per10;
    printf("background: %.1f min (%lld frames at %g fps: every non-segment clip, then all "
           "mirrored), %d false triggers = %.2f per 10 min\n", minutes, frames, g_rate,
           false_hits, per10);
    printf("background: lowest cost per segment:");
    for (int k = 0; k < NSEG; k++) printf(" %.3f", low[k]);
    printf("\n");
    CHECK(minutes >= 10.0);
    CHECK_MSG(per10 <= 1.0, "%.2f false triggers per 10 min", per10);
    return per10;
}

/* ---- 3. repetitions (reported, not asserted) --------------------------------
 * The fighting clips repeat their strike several times.  The later
 * repetitions are the same kata performed again by a person, not a replay:
 * how the detector does on them says how far the threshold is from real
 * variation.  Returns the triggers of each clip's own segment after the
 * segment's own performance. */
static int run_repetitions(pnb_detector *d, int verbose)
{
    rng = 4242;
    int total = 0;
    for (int i = 0; i < NSEG_SRC; i++) {
        const segment *sg = &segs[2 * i];
        int T;
        float *p = resample_new(sg->src->pos, sg->src->T, CLIP_RATE, g_rate, &T);
        if (!p) continue;
        add_noise(p, (size_t)T * NV);
        pnb_detect_reset(d);
        if (verbose)
            printf("repetitions: %s (segment at %.2f s) fired:", sg->src->name,
                   sg->start / CLIP_RATE);
        double own_end = (sg->start + SEG_FRAMES) / CLIP_RATE;
        for (int f = 0; f < T; f++) {
            pnb_detect_hit h;
            if (!pnb_detect_push(d, p + (size_t)f * NV, &h)) continue;
            if (verbose) printf(" %s at %.2f s (%.3f);", h.name, f / g_rate, h.cost);
            if (h.id == 2 * i && f / g_rate > own_end) total++;
        }
        if (verbose) printf("\n");
        free(p);
    }
    return total;
}

int main(void)
{
    const char *shared = check_shared_data();
    if (!shared) return CHECK_SKIP;
    static pnb_jointmap map;
    if (load_clips(shared, &map) != 0) return CHECK_SKIP;
    g_map = &map;
    double t0 = now_s();
    if (make_segments() != 0) return check_summary("test_detect_shared");
    pnb_detect_opts o;
    pnb_detect_opts_default(&o, g_rate);
    pnb_detector *d = make_detector(0);
    if (!d) return check_summary("test_detect_shared");
    printf("detector: threshold %.3f, release %.3f, opening %.2f s (matched at stream frame "
           "%.0f of the segment at 120 fps), band %.2f, refractory %.1f s\n", o.threshold,
           o.release, o.opening_s, pnb_detect_opening_end(d), o.band, o.refractory_s);
    run_inserted(d, 1);
    run_background(d, 1, 0);
    run_background(d, 0, 1); /* timed without the cost reads */
    int reps = run_repetitions(d, 1);
    printf("repetitions: %d later strikes fired their own segment\n", reps);
    pnb_detect_free(d);

    g_rate = 60.0;
    d = make_detector(0);
    if (d) run_inserted(d, 1);
    pnb_detect_free(d);
    g_rate = 120.0;

    printf("threshold sweep at 120 fps (release 1.5 x threshold): threshold, inserted "
           "detected %%, false triggers per 10 min, repetitions fired\n");
    static const double sweep[] = {0.06, 0.08, 0.10, 0.12, 0.14};
    for (size_t i = 0; i < sizeof sweep / sizeof sweep[0]; i++) {
        d = make_detector(sweep[i]);
        if (!d) break;
        double det = run_inserted(d, 0), fp = run_background(d, 0, 0);
        int r = run_repetitions(d, 0);
        printf("  %.2f  %5.1f %%  %5.2f  %d\n", sweep[i], det, fp, r);
        pnb_detect_free(d);
    }
    for (int i = 0; i < n_clips; i++) free(clips[i].pos);
    printf("detector runs took %.1f s\n", now_s() - t0);
    return check_summary("test_detect_shared");
}
