/* Segment boundaries from held stances: see suggest.h. */
#include "src/splice/suggest.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "src/bvh/features.h"
#include "src/bvh/jointmap.h"

#define NJ PNB_MODEL_NJOINTS
#define SPAN_S 0.05   /* activity is a difference over +-SPAN_S */

void pnb_suggest_opts_default(pnb_suggest_opts *o)
{
    o->min_hold_s = 0.5;
    o->thr_legs = 0.12;
    o->pad_s = 0.25;
    o->min_move_s = 0.3;
    o->stance_s = 1.0;
}

const char *pnb_suggest_kind_name(pnb_suggest_kind k)
{
    return k == PNB_SUGGEST_STANCE ? "stance" : "movement";
}

/* Mean joint speed at each frame, cm/s, over [t - k, t + k] clamped to the take. */
static void activity(const float *pos, int T, double rate, double *act)
{
    int k = (int)lround(SPAN_S * rate);
    if (k < 1) k = 1;
    for (int t = 0; t < T; t++) {
        int a = t - k < 0 ? 0 : t - k, b = t + k > T - 1 ? T - 1 : t + k;
        const float *p = pos + (size_t)a * NJ * 3, *q = pos + (size_t)b * NJ * 3;
        double sum = 0;
        for (int j = 0; j < NJ; j++) {
            double dx = q[3 * j] - p[3 * j], dy = q[3 * j + 1] - p[3 * j + 1];
            double dz = q[3 * j + 2] - p[3 * j + 2];
            sum += sqrt(dx * dx + dy * dy + dz * dz);
        }
        act[t] = b > a ? sum / NJ * rate / (b - a) : 0;
    }
}

static int cmp_double(const void *x, const void *y)
{
    double a = *(const double *)x, b = *(const double *)y;
    return (a > b) - (a < b);
}

/* The median leg length over up to 64 frames spread over the take: one
 * frame could be a glitch. */
static double leg_of(const float *pos, int T)
{
    double v[64];
    int n = T < 64 ? T : 64;
    for (int i = 0; i < n; i++) v[i] = pnb_leg_length(pos + (size_t)((long)i * T / n) * NJ * 3);
    qsort(v, (size_t)n, sizeof *v, cmp_double);
    return v[n / 2];
}

typedef struct hold {
    int start, end;       /* frames [start, end) */
} hold;

static double peak(const double *act, int a, int b)
{
    double m = 0;
    for (int t = a; t < b; t++)
        if (act[t] > m) m = act[t];
    return m;
}

int pnb_suggest(const float *pos, int T, double rate, const pnb_suggest_opts *o,
                pnb_suggest_result *out, pnb_err *err)
{
    memset(out, 0, sizeof *out);
    pnb_suggest_opts def;
    if (!o) {
        pnb_suggest_opts_default(&def);
        o = &def;
    }
    if (!(rate >= 1 && rate <= 1000)) return pnb_err_set(err, "suggest: rate %g fps outside [1, 1000]", rate);
    if (T < rate) return pnb_err_set(err, "suggest: the take lasts under a second (%d frames)", T);
    if (!(o->min_hold_s > 0 && o->min_hold_s <= 10) || !(o->thr_legs > 0 && o->thr_legs <= 10) ||
        !(o->pad_s >= 0 && o->pad_s <= 10) || !(o->min_move_s >= 0 && o->min_move_s <= 60) ||
        !(o->stance_s > 0 && o->stance_s <= 600))
        return pnb_err_set(err, "suggest: options out of range");
    double leg = leg_of(pos, T);
    if (!(leg > 1.0)) return pnb_err_set(err, "suggest: the legs have no length");
    double *act = malloc((size_t)T * sizeof *act);
    hold *h = malloc((size_t)(T / 2 + 1) * sizeof *h);
    /* Each hold gives at most a stance and a movement. */
    out->rows = malloc((size_t)(T + 2) * sizeof *out->rows);
    if (!act || !h || !out->rows) {
        free(act);
        free(h);
        pnb_suggest_free(out);
        return pnb_err_code(err, PNB_E_NOMEM, "suggest: out of memory");
    }
    activity(pos, T, rate, act);
    double thr = o->thr_legs * leg;
    int min_hold = (int)ceil(o->min_hold_s * rate), pad = (int)lround(o->pad_s * rate);
    int nh = 0;
    for (int t = 0; t < T;) {
        if (act[t] >= thr) {
            t++;
            continue;
        }
        int e = t;
        while (e < T && act[e] < thr) e++;
        if (e - t >= min_hold) h[nh++] = (hold){t, e};
        t = e;
    }
    int n = 0;
    for (int i = 0; i < nh; i++) {
        if (h[i].end - h[i].start >= o->stance_s * rate)
            out->rows[n++] = (pnb_suggest_row){PNB_SUGGEST_STANCE, h[i].start, h[i].end,
                                               peak(act, h[i].start, h[i].end)};
        if (i + 1 == nh || h[i + 1].start - h[i].end < o->min_move_s * rate) continue;
        int a = h[i].end - pad < h[i].start ? h[i].start : h[i].end - pad;
        int b = h[i + 1].start + pad > h[i + 1].end ? h[i + 1].end : h[i + 1].start + pad;
        out->rows[n++] = (pnb_suggest_row){PNB_SUGGEST_MOVEMENT, a, b, peak(act, a, b)};
    }
    out->nrows = n;
    out->thr_cm_s = thr;
    out->leg_cm = leg;
    out->nholds = nh;
    free(act);
    free(h);
    return 0;
}

void pnb_suggest_free(pnb_suggest_result *r)
{
    if (!r) return;
    free(r->rows);
    memset(r, 0, sizeof *r);
}
