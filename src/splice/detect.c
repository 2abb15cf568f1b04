/* The kata detector (detect.h): a front end that turns model positions into
 * pose-and-velocity ticks at the comparison rate, and per armed segment an
 * end-pinned, banded DTW of the recent ticks against the segment's opening,
 * updated once per tick; at a trigger, the same DTW against the segment's
 * first j ticks for j around the opening's end finds the phase. */
#include "src/splice/detect.h"

#include <limits.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "src/bvh/features.h"
#include "src/bvh/jointmap.h"
#include "src/bvh/resample.h"

#define NJ PNB_MODEL_NJOINTS
#define NV (NJ * 3)   /* values per model frame */
#define FD 64         /* values per tick: 60 pose, 3 hip velocity, 1 yaw rate */
#define FD_VEL 60
#define FD_YAW 63

/* Weights of the tick vector, chosen so that the squared distance of two
 * ticks reads in leg lengths squared:
 * - pose: 1 / sqrt(20) per coordinate, so that pose alone gives the mean
 *   squared distance of the 20 joints;
 * - hip velocity (leg lengths per second): 0.1 s, so that a difference of
 *   1 L/s (standing against an ordinary walk) counts like every joint being
 *   0.1 L (8 cm) off.  Velocity is the noisiest term (a difference of two
 *   noisy hips), which is why it does not weigh more;
 * - yaw rate (rad/s): 0.05 L s, so that turning at 1 rad/s counts like a
 *   0.05 L joint error: turns matter, but less than what the limbs do. */
#define W_POSE 0.22360679774997896964 /* 1 / sqrt(20) */
#define W_VEL 0.1
#define W_YAW 0.05

/* The live leg length is a running mean of the ticks' leg lengths, which
 * turns into an exponential mean after this many ticks (bones are rigid;
 * the mean only averages out marker noise). */
#define LEG_TICKS 256
#define LEG_MIN_CM 1.0  /* below this the legs are degenerate */

/* Local slack of the DTW band, in ticks, around the cone of allowed speeds
 * (the cone already gives the global speed range). */
#define BAND_SLACK 1

/* Hip velocity and yaw rate are differences over VEL_S seconds (3 ticks at
 * 30 Hz), not over one tick: a one-tick difference of noisy hips and
 * headings is mostly noise (1 cm of marker noise at 30 Hz is 0.5 L/s of
 * velocity and 1 rad/s of yaw rate), while body motion changes little in
 * 0.1 s. */
#define VEL_S 0.1
#define VEL_MAX 16

/* At a trigger the phase is searched within PHASE_S seconds either side of
 * the opening's end (the cost's minimum can come a few ticks early or late
 * where the motion is slow). */
#define PHASE_S 0.2

/* The largest detector create will take (1 GiB); the default one with 10
 * segments takes 80 kB. */
#define POOL_MAX_FLOATS ((size_t)1 << 28)

enum seg_state { SEG_READY = 0, SEG_PENDING, SEG_DUE, SEG_FIRED };

/* The front end: box sum of `step` frames, then one tick. */
typedef struct frontend {
    int step;
    double rc;           /* ticks per second */
    int vt;              /* velocity baseline, ticks (1 .. VEL_MAX) */
    double acc[NV];
    int n;               /* frames in acc */
    int n_hist, head;    /* previous ticks' hips and headings, a ring */
    double hist_hip[VEL_MAX][3], hist_theta[VEL_MAX];
    double leg, leg_n;   /* running leg length (cm) and its weight */
    int leg_fixed;       /* 1: leg is given (a segment's), not estimated */
} frontend;

typedef struct segment {
    char name[PNB_DETECT_NAME_MAX];
    float *tmpl;         /* (Mx, FD): the opening's M ticks, then up to E more */
    int nt;              /* ticks in tmpl, M .. Mx (short segments have fewer) */
    float *dist;         /* (W, M) ring: row = live tick % W, col = opening tick */
    int state;
    double cost;         /* latest cost, INFINITY when none */
    double best_cost;    /* lowest cost while a candidate */
    long long last_fire; /* live frame of the last trigger, or LLONG_MIN */
    double skip;         /* stream frames of still start left out of the opening */
} segment;

struct pnb_detector {
    pnb_detect_opts o;
    int step;            /* stream frames per tick */
    int M;               /* ticks of the opening */
    int E;               /* ticks searched either side of the opening's end */
    int Mx;              /* M + E: template ticks kept per segment */
    int W;               /* live ticks kept: the longest window for Mx ticks */
    double band_a, band_b; /* live over template length: 1 / (1 + band) .. 1 / (1 - band) */
    int *lo, *hi;        /* (Mx) band of live offsets per template offset */
    double f_end;        /* segment frame (stream rate) of the opening's last tick */
    double refr_frames;
    int max_seg, n_seg;
    segment *seg;
    frontend fe;
    float *live;         /* (W, FD) ring of live ticks */
    long long ticks;     /* valid live ticks since reset */
    long long frame;     /* frames pushed since create */
    double *row_a, *row_b; /* (W) DTW rows */
    double *endc;        /* (W) normalised costs per start */
    double *phc;         /* (2 E + 1) costs per phase candidate */
    float *pool;         /* one block for every float array above */
};

/* ---- front end ---------------------------------------------------------- */

static void fe_reset(frontend *fe)
{
    memset(fe->acc, 0, sizeof fe->acc);
    fe->n = 0;
    fe->n_hist = fe->head = 0;
    if (!fe->leg_fixed) fe->leg = fe->leg_n = 0;
}

/* Adds one frame; on every step-th frame forms a tick into out (FD).
 * Returns 0 when no tick was due (or its pose was degenerate), 1 for a
 * tick without velocity (fewer than vt ticks before it: slots FD_VEL..
 * are 0), 2 for a complete tick. */
static int fe_push(frontend *fe, const float *pos, float *out)
{
    for (int i = 0; i < NV; i++) fe->acc[i] += (double)pos[i];
    if (++fe->n < fe->step) return 0;
    float p[NV];
    double inv_n = 1.0 / fe->n;
    for (int i = 0; i < NV; i++) {
        p[i] = (float)(fe->acc[i] * inv_n);
        fe->acc[i] = 0;
    }
    fe->n = 0;
    double L = pnb_leg_length(p);
    if (!(L > LEG_MIN_CM)) {
        fe->n_hist = 0; /* a broken pose breaks the velocity chain too */
        return 0;
    }
    if (!fe->leg_fixed) {
        if (fe->leg_n < LEG_TICKS) fe->leg_n += 1;
        fe->leg += (L - fe->leg) / fe->leg_n;
    }
    int last = (fe->head + VEL_MAX - 1) % VEL_MAX;
    double theta = pnb_heading(p, fe->n_hist ? fe->hist_theta[last] : 0.0);
    double c = cos(theta), s = sin(theta), inv = 1.0 / fe->leg;
    double hx = (double)p[0], hy = (double)p[1], hz = (double)p[2];
    for (int j = 1; j < NJ; j++) {
        double rx = (double)p[3 * j] - hx, ry = (double)p[3 * j + 1] - hy;
        double rz = (double)p[3 * j + 2] - hz;
        float *o = out + 3 * (j - 1);
        o[0] = (float)((c * rx - s * rz) * inv * W_POSE);
        o[1] = (float)(ry * inv * W_POSE);
        o[2] = (float)((s * rx + c * rz) * inv * W_POSE);
    }
    int ok = fe->n_hist >= fe->vt;
    if (ok) {
        int b = (fe->head + VEL_MAX - fe->vt) % VEL_MAX; /* vt ticks back */
        double dx = hx - fe->hist_hip[b][0], dy = hy - fe->hist_hip[b][1];
        double dz = hz - fe->hist_hip[b][2];
        double per_s = fe->rc / fe->vt, k = inv * per_s * W_VEL;
        out[FD_VEL] = (float)((c * dx - s * dz) * k);
        out[FD_VEL + 1] = (float)(dy * k);
        out[FD_VEL + 2] = (float)((s * dx + c * dz) * k);
        out[FD_YAW] = (float)(pnb_wrap_angle(theta - fe->hist_theta[b]) * per_s * W_YAW);
    } else {
        out[FD_VEL] = out[FD_VEL + 1] = out[FD_VEL + 2] = out[FD_YAW] = 0;
    }
    fe->hist_hip[fe->head][0] = hx;
    fe->hist_hip[fe->head][1] = hy;
    fe->hist_hip[fe->head][2] = hz;
    fe->hist_theta[fe->head] = theta;
    fe->head = (fe->head + 1) % VEL_MAX;
    if (fe->n_hist < VEL_MAX) fe->n_hist++;
    return ok ? 2 : 1;
}

/* ---- options ------------------------------------------------------------ */

void pnb_detect_opts_default(pnb_detect_opts *o, double rate)
{
    o->rate = rate;
    o->compare_rate = PNB_MODEL_RATE;
    o->opening_s = 0.5;
    o->band = 0.25;
    /* Chosen on real data by tests/test_detect_shared.c (its threshold
     * sweep): inserted openings with 1 cm of noise cost at most 0.05 at
     * 120 fps and 0.092 at 60 fps, the strikes of a clip performed again
     * up to about 0.1, and 33 minutes of other motion never less than 0.139
     * against any segment.  Above about 0.12 the cost dips under the
     * threshold early enough to fire before the opening is done. */
    o->threshold = 0.10;
    o->release = 0.15;
    o->refractory_s = 2.0;
}

static int finite_in(double v, double lo, double hi)
{
    return isfinite(v) && v >= lo && v <= hi;
}

static int check_opts(const pnb_detect_opts *o, int max_segments, pnb_err *err)
{
    if (!o) return pnb_err_set(err, "detect: no options");
    if (!finite_in(o->rate, 1.0, 1000.0))
        return pnb_err_set(err, "detect: stream rate %g fps outside [1, 1000]", o->rate);
    if (!finite_in(o->compare_rate, 1.0, 1000.0))
        return pnb_err_set(err, "detect: comparison rate %g Hz outside [1, 1000]",
                           o->compare_rate);
    if (!finite_in(o->opening_s, 1e-6, 10.0))
        return pnb_err_set(err, "detect: opening of %g s outside (0, 10]", o->opening_s);
    if (!finite_in(o->band, 0.0, 0.8))
        return pnb_err_set(err, "detect: speed band %g outside [0, 0.8]", o->band);
    if (!(isfinite(o->threshold) && o->threshold > 0))
        return pnb_err_set(err, "detect: threshold %g must be a positive cost", o->threshold);
    if (!(isfinite(o->release) && o->release >= o->threshold))
        return pnb_err_set(err, "detect: release %g must be finite and >= threshold %g",
                           o->release, o->threshold);
    if (!finite_in(o->refractory_s, 0.0, 1e6))
        return pnb_err_set(err, "detect: refractory time %g s must be >= 0", o->refractory_s);
    if (max_segments < 1 || max_segments > PNB_DETECT_MAX_SEGMENTS)
        return pnb_err_set(err, "detect: %d segments outside [1, %d]", max_segments,
                           PNB_DETECT_MAX_SEGMENTS);
    return 0;
}

/* ---- life cycle --------------------------------------------------------- */

pnb_detector *pnb_detect_create(const pnb_detect_opts *o, int max_segments, pnb_err *err)
{
    if (check_opts(o, max_segments, err) < 0) return NULL;
    int step = (int)lround(o->rate / o->compare_rate);
    if (step < 1) step = 1;
    double rc = o->rate / step;
    long span = lround(o->opening_s * rc); /* template intervals, M - 1 */
    if (span < 2)
        return pnb_err_set(err, "detect: an opening of %g s is under 3 comparison frames at "
                           "%g Hz", o->opening_s, rc), NULL;
    if (span > 1000)
        return pnb_err_set(err, "detect: an opening of %g s is over 1000 comparison frames "
                           "at %g Hz", o->opening_s, rc), NULL;
    int M = (int)span + 1;
    int E = (int)lround(PHASE_S * rc);
    if (E < 1) E = 1;
    int Mx = M + E;
    double a = 1.0 / (1.0 + o->band), b = 1.0 / (1.0 - o->band);
    int W = (int)ceil((Mx - 1) * b - 1e-9) + BAND_SLACK + 1;
    size_t per_seg = (size_t)Mx * FD + (size_t)W * M;
    size_t nf = per_seg * (size_t)max_segments + (size_t)W * FD;
    if (nf > POOL_MAX_FLOATS)
        return pnb_err_set(err, "detect: %d segments with a %g s opening at %g Hz and band "
                           "%g would take %zu MB", max_segments, o->opening_s, rc, o->band,
                           nf * sizeof(float) >> 20), NULL;

    pnb_detector *d = calloc(1, sizeof *d);
    if (!d) return pnb_err_code(err, PNB_E_NOMEM, "detect: out of memory"), NULL;
    d->o = *o;
    d->step = step;
    d->M = M;
    d->E = E;
    d->Mx = Mx;
    d->W = W;
    d->band_a = a;
    d->band_b = b;
    d->max_seg = max_segments;
    /* Tick j of a segment averages its frames [j step, (j + 1) step). */
    d->f_end = (double)(M * step - 1);
    d->refr_frames = o->refractory_s * o->rate;
    d->fe.step = step;
    d->fe.rc = rc;
    int vt = (int)lround(VEL_S * rc);
    d->fe.vt = vt < 1 ? 1 : vt > VEL_MAX - 1 ? VEL_MAX - 1 : vt;
    if (d->fe.vt >= M) d->fe.vt = M - 1;
    d->pool = calloc(nf, sizeof *d->pool);
    d->seg = calloc((size_t)max_segments, sizeof *d->seg);
    d->lo = calloc((size_t)Mx, sizeof *d->lo);
    d->hi = calloc((size_t)Mx, sizeof *d->hi);
    d->row_a = calloc((size_t)W, sizeof *d->row_a);
    d->row_b = calloc((size_t)W, sizeof *d->row_b);
    d->endc = calloc((size_t)W, sizeof *d->endc);
    d->phc = calloc((size_t)(2 * E + 1), sizeof *d->phc);
    if (!d->pool || !d->seg || !d->lo || !d->hi || !d->row_a || !d->row_b || !d->endc ||
        !d->phc) {
        pnb_detect_free(d);
        return pnb_err_code(err, PNB_E_NOMEM, "detect: out of memory for %d segments",
                            max_segments), NULL;
    }
    for (int i = 0; i < max_segments; i++) {
        d->seg[i].tmpl = d->pool + per_seg * (size_t)i;
        d->seg[i].dist = d->seg[i].tmpl + (size_t)Mx * FD;
    }
    d->live = d->pool + per_seg * (size_t)max_segments;
    /* The cone from the pinned end: m template intervals back take between
     * m * a and m * b live intervals, plus the local slack. */
    for (int m = 0; m < Mx; m++) {
        int lo = (int)floor(m * a + 1e-9) - BAND_SLACK, hi = (int)ceil(m * b - 1e-9) + BAND_SLACK;
        d->lo[m] = lo < 0 ? 0 : lo;
        d->hi[m] = hi > W - 1 ? W - 1 : hi;
    }
    pnb_detect_reset(d);
    return d;
}

void pnb_detect_free(pnb_detector *d)
{
    if (!d) return;
    free(d->pool);
    free(d->seg);
    free(d->lo);
    free(d->hi);
    free(d->row_a);
    free(d->row_b);
    free(d->endc);
    free(d->phc);
    free(d);
}

void pnb_detect_reset(pnb_detector *d)
{
    fe_reset(&d->fe);
    d->ticks = 0;
    for (int i = 0; i < d->n_seg; i++) {
        d->seg[i].state = SEG_READY;
        d->seg[i].cost = INFINITY;
    }
}

int pnb_detect_count(const pnb_detector *d)
{
    return d->n_seg;
}

double pnb_detect_cost(const pnb_detector *d, int id)
{
    if (id < 0 || id >= d->n_seg) return INFINITY;
    return d->seg[id].cost;
}

double pnb_detect_opening_end(const pnb_detector *d)
{
    return d->f_end;
}

double pnb_detect_min_seconds(const pnb_detector *d)
{
    return d->f_end / d->o.rate;
}

void pnb_detect_disarm_all(pnb_detector *d)
{
    d->n_seg = 0;
}

/* ---- matching ----------------------------------------------------------- */

/* Squared distance over the first n values of two ticks. */
static float tick_dist(const float *x, const float *y, int n)
{
    float s = 0;
    for (int i = 0; i < n; i++) {
        float e = x[i] - y[i];
        s += e * e;
    }
    return s;
}

/* Where the minimum of a parabola through (-1, cm), (0, c0), (1, cp) lies,
 * clamped to [-0.5, 0.5]; 0 when the three do not curve upwards. */
static double parabola_offset(double cm, double c0, double cp)
{
    double curv = cm - 2.0 * c0 + cp;
    if (!(curv > 0)) return 0;
    double off = 0.5 * (cm - cp) / curv;
    return off > 0.5 ? 0.5 : off < -0.5 ? -0.5 : off;
}

/* Ring row of the live tick k ticks back from the newest. */
static int ring_row(const pnb_detector *d, int k)
{
    return (int)((d->ticks - 1 - k) % d->W);
}

/* Distances of the live tick in ring row r to every tick of s's opening.
 * The opening's first vt ticks have no velocity (nothing came before them
 * in the segment), so they compare poses only. */
static void seg_dist_row(const pnb_detector *d, segment *s, int r)
{
    const float *x = d->live + (size_t)r * FD;
    float *out = s->dist + (size_t)r * d->M;
    for (int j = 0; j < d->M; j++)
        out[j] = tick_dist(x, s->tmpl + (size_t)j * FD, j < d->fe.vt ? FD_VEL : FD);
}

/* The end-pinned DTW of the newest live ticks against ticks 0 .. jend of
 * s's template: the newest live tick matches tick jend, the window's start
 * (matching tick 0) is free within the speed band.  Returns the normalised
 * cost (a mean squared distance) of the best start, and in *speed the
 * template's length over the window's; INFINITY when the live window is
 * too short yet.  cached: read the distances kept for the opening (jend
 * must be M - 1), else compute them from the live ring. */
static double dtw_pinned(pnb_detector *d, const segment *s, int jend, int cached, double *speed)
{
    const int M = d->M, W = d->W, vt = d->fe.vt;
    int avail = (int)(d->ticks < W ? d->ticks : W);
    int kmin = (int)floor(jend * d->band_a + 1e-9), kmax = (int)ceil(jend * d->band_b - 1e-9);
    if (kmax > avail - 1) kmax = avail - 1;
    if (kmax < kmin) return INFINITY;
    double *prev = d->row_a, *cur = d->row_b;
    int width = d->hi[jend] + 2 < W ? d->hi[jend] + 2 : W; /* rows never reach past it */
    for (int k = 0; k < width; k++) prev[k] = INFINITY;
    for (int m = 0; m <= jend; m++) {
        int lo = d->lo[m], hi = d->hi[m] < avail - 1 ? d->hi[m] : avail - 1;
        for (int k = 0; k < width; k++) cur[k] = INFINITY;
        const int j = jend - m;
        const float *tj = s->tmpl + (size_t)j * FD;
        for (int k = lo; k <= hi; k++) {
            int r = ring_row(d, k);
            double dd = cached ? (double)s->dist[(size_t)r * M + j]
                               : (double)tick_dist(d->live + (size_t)r * FD, tj,
                                                   j < vt ? FD_VEL : FD);
            double v;
            if (m == 0 && k == 0) {
                v = 2.0 * dd;
            } else {
                v = INFINITY;
                if (k > 0 && m > 0 && prev[k - 1] + 2.0 * dd < v) v = prev[k - 1] + 2.0 * dd;
                if (k > 0 && cur[k - 1] + dd < v) v = cur[k - 1] + dd;
                if (m > 0 && prev[k] + dd < v) v = prev[k] + dd;
            }
            cur[k] = v;
        }
        double *t = prev;
        prev = cur;
        cur = t;
    }
    /* prev now holds template tick 0: the path's free start. */
    int kb = -1;
    double best = INFINITY;
    double *endc = d->endc;
    for (int k = kmin - 1; k <= kmax + 1; k++)
        if (k >= 0 && k < W) endc[k] = INFINITY;
    for (int k = kmin; k <= kmax; k++) {
        endc[k] = prev[k] / (double)(k + 1 + jend + 1);
        if (endc[k] < best) {
            best = endc[k];
            kb = k;
        }
    }
    if (kb < 0) return INFINITY;
    /* A parabola through the best start and its neighbours gives the
     * window's length, hence the speed, to a fraction of a tick. */
    double kf = kb;
    if (kb > 0 && kb + 1 < W && isfinite(endc[kb - 1]) && isfinite(endc[kb + 1]))
        kf += parabola_offset(endc[kb - 1], best, endc[kb + 1]);
    *speed = kf > 0 ? (double)jend / kf : 1.0;
    return best;
}

/* The phase (segment frame at the stream rate) that the newest live tick
 * matches: the template end j, within E ticks of the opening's end, whose
 * end-pinned DTW costs least; *speed from that alignment. */
static double seg_phase(pnb_detector *d, const segment *s, double *speed)
{
    int j0 = d->M - 1 - d->E, j1 = s->nt - 1;
    if (j0 < 2) j0 = 2;
    int jb = -1;
    double best = INFINITY, sp_best = 1.0;
    double *c = d->phc;
    int n = 0;
    for (int j = j0; j <= j1; j++, n++) {
        double sp = 1.0;
        c[n] = dtw_pinned(d, s, j, 0, &sp);
        if (c[n] < best) {
            best = c[n];
            jb = j;
            sp_best = sp;
        }
    }
    if (jb < 0) {
        *speed = 1.0;
        return d->f_end;
    }
    double jf = jb;
    int i = jb - j0;
    if (i > 0 && i + 1 < n && isfinite(c[i - 1]) && isfinite(c[i + 1]))
        jf += parabola_offset(c[i - 1], c[i], c[i + 1]);
    *speed = sp_best;
    return (jf + 1.0) * d->step - 1.0;
}

/* One tick of segment s's trigger state machine, cost c (RMS). */
static void seg_step(pnb_detector *d, segment *s, double c, long long frame)
{
    s->cost = c;
    switch (s->state) {
    case SEG_READY:
        if (c < d->o.threshold) {
            if (s->last_fire != LLONG_MIN && (double)(frame - s->last_fire) < d->refr_frames) {
                s->state = SEG_FIRED; /* too soon: wait for the release */
                break;
            }
            s->state = SEG_PENDING;
            s->best_cost = c;
        }
        break;
    case SEG_PENDING:
        if (c < s->best_cost) s->best_cost = c;
        else s->state = SEG_DUE; /* the cost stopped falling */
        break;
    case SEG_FIRED:
        if (c > d->o.release) s->state = SEG_READY;
        break;
    default:
        break;
    }
}

/* Fires the due segment of lowest cost into hit and drops the other due
 * ones; returns 1 when one fired.  Runs on the push of a tick, so the
 * newest live tick is the current frame. */
static int fire_due(pnb_detector *d, long long frame, pnb_detect_hit *hit)
{
    segment *w = NULL;
    int wi = -1;
    for (int i = 0; i < d->n_seg; i++) {
        segment *s = &d->seg[i];
        if (s->state != SEG_DUE) continue;
        if (!w || s->best_cost < w->best_cost) {
            w = s;
            wi = i;
        }
        s->state = SEG_FIRED;
    }
    if (!w) return 0;
    w->last_fire = frame;
    if (hit) {
        double speed = 1.0;
        hit->phase = w->skip + seg_phase(d, w, &speed);
        hit->id = wi;
        memcpy(hit->name, w->name, sizeof hit->name);
        hit->speed = speed;
        hit->cost = w->best_cost;
        hit->frame = frame;
    }
    return 1;
}

int pnb_detect_push(pnb_detector *d, const float *pos63, pnb_detect_hit *hit)
{
    long long frame = d->frame++;
    for (int i = 0; i < NV; i++)
        if (!isfinite(pos63[i])) return 0;
    int r = (int)(d->ticks % d->W);
    /* Ticks before the velocity baseline is filled are not kept. */
    if (fe_push(&d->fe, pos63, d->live + (size_t)r * FD) != 2) return 0;
    d->ticks++;
    for (int i = 0; i < d->n_seg; i++) {
        segment *s = &d->seg[i];
        seg_dist_row(d, s, r);
        double speed;
        double c = dtw_pinned(d, s, d->M - 1, 1, &speed);
        seg_step(d, s, isfinite(c) ? sqrt(c) : (double)INFINITY, frame);
    }
    return fire_due(d, frame, hit);
}

/* ---- arming ------------------------------------------------------------- */

/* Where a segment starts to move, in its frames: the first frame at which
 * some joint moves faster than a quarter of the segment's top speed, less
 * 0.1 s.  A kata clip begins standing in a stance, and an opening of
 * standing still would match anyone standing still. */
static int motion_onset(const float *pos, int T, double rate)
{
    double top = 0;
    for (int pass = 0; pass < 2; pass++)
        for (int f = 1; f < T; f++) {
            const float *a = pos + (size_t)(f - 1) * NV, *b = a + NV;
            double v = 0;
            for (int j = 0; j < NV / 3; j++) {
                double dx = b[3 * j] - a[3 * j], dy = b[3 * j + 1] - a[3 * j + 1],
                       dz = b[3 * j + 2] - a[3 * j + 2];
                double sp = sqrt(dx * dx + dy * dy + dz * dz) * rate;
                if (sp > v) v = sp;
            }
            if (pass == 0 && v > top) top = v;
            if (pass == 1 && v > 0.25 * top) {
                int back = (int)(0.1 * rate);
                return f > back ? f - back : 0;
            }
        }
    return 0;
}

int pnb_detect_arm(pnb_detector *d, const char *name, const float *pos, int T, double seg_rate,
                   pnb_err *err)
{
    if (!name || !*name) return pnb_err_set(err, "detect: a segment needs a name");
    size_t nl = strlen(name);
    if (nl >= PNB_DETECT_NAME_MAX)
        return pnb_err_set(err, "detect: segment name of %zu bytes (at most %d)", nl,
                           PNB_DETECT_NAME_MAX - 1);
    if (d->n_seg >= d->max_seg)
        return pnb_err_set(err, "detect: %s: already %d segments armed (the most)", name,
                           d->max_seg);
    if (!pos || T < 1) return pnb_err_set(err, "detect: %s: no frames", name);
    if (!(isfinite(seg_rate) && seg_rate > 0))
        return pnb_err_set(err, "detect: %s: segment rate %g fps must be positive", name,
                           seg_rate);
    /* The opening is stream frames 0 .. f_end of the segment, input time
     * f_end / rate; up to E ticks after it are used when the segment has
     * them. */
    double need = d->f_end / d->o.rate;
    double have = (double)(T - 1) / seg_rate;
    /* The opening starts where the segment starts to move, when enough of
     * it is left after that. */
    int onset = pos && T > 1 ? motion_onset(pos, T, seg_rate) : 0;
    if ((double)(T - 1 - onset) / seg_rate + 1e-9 < need) onset = 0;
    if (onset > 0) {
        pos += (size_t)onset * NV;
        T -= onset;
        have = (double)(T - 1) / seg_rate;
    }
    if (have + 1e-9 < need)
        return pnb_err_set(err, "detect: %s: %d frames at %g fps last %.3f s; the opening "
                           "needs %.3f s", name, T, seg_rate, have, need);
    int frames = d->Mx * d->step; /* stream frames of Mx ticks */
    int avail = (int)floor(have * d->o.rate + 1e-9) + 1;
    if (frames > avail) frames = avail;
    int last = (int)ceil((frames - 1) / d->o.rate * seg_rate - 1e-9) + 1; /* cubic reads one more */
    if (last > T - 1) last = T - 1;
    double leg = 0;
    for (int t = 0; t <= last; t++) {
        const float *p = pos + (size_t)t * NV;
        for (int i = 0; i < NV; i++)
            if (!isfinite(p[i]))
                return pnb_err_set(err, "detect: %s: frame %d value %d is not finite", name,
                                   t, i);
        leg += pnb_leg_length(p);
    }
    leg /= (double)(last + 1);
    if (!(leg > LEG_MIN_CM))
        return pnb_err_set(err, "detect: %s: the legs have no length (%g cm)", name, leg);

    segment *s = &d->seg[d->n_seg];
    frontend fe;
    memset(&fe, 0, sizeof fe);
    fe.step = d->step;
    fe.rc = d->fe.rc;
    fe.vt = d->fe.vt;
    fe.leg = leg;
    fe.leg_fixed = 1;
    int got = 0;
    float p[NV], tick[FD];
    for (int k = 0; k < frames; k++) {
        pnb_resample_at(pos, T, NV, (double)k * seg_rate / d->o.rate, PNB_INTERP_CUBIC, p);
        if (fe_push(&fe, p, tick) > 0 && got < d->Mx)
            memcpy(s->tmpl + (size_t)got++ * FD, tick, sizeof tick);
    }
    if (got < d->M)
        return pnb_err_set(err, "detect: %s: the opening gave %d of %d comparison frames "
                           "(degenerate poses?)", name, got, d->M);
    snprintf(s->name, sizeof s->name, "%s", name);
    s->nt = got;
    s->skip = onset * d->o.rate / seg_rate;
    s->state = SEG_READY;
    s->cost = INFINITY;
    s->last_fire = LLONG_MIN;
    /* Ticks already in the live window count at once. */
    long long avail_t = d->ticks < d->W ? d->ticks : d->W;
    for (int k = 0; k < (int)avail_t; k++) seg_dist_row(d, s, ring_row(d, k));
    return d->n_seg++;
}
