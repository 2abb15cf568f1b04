/* The evaluation protocol of `pnbridge eval`: baselines, metrics and the
 * loop over windows (model/eval.h). */
#include "model/eval.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "model/dataset.h"
#include "model/train.h"
#include "model/window.h"
#include "src/bvh/features.h"
#include "src/bvh/resample.h"

#define NJ PNB_MODEL_NJOINTS
#define D3 NN_EVAL_D

static const char *const method_names[NN_EVAL_NMETHODS] = {
    "zero-velocity", "linear", "hermite", "inertialization", "dead-blending", "connector",
    "truth",
};

const char *nn_eval_method_name(int m)
{
    return m >= 0 && m < NN_EVAL_NMETHODS ? method_names[m] : "?";
}

/* ---- baselines ------------------------------------------------------------------ */

void nn_fill_zero_velocity(const float *win, int ctx, int gap, int D, float *z)
{
    const float *a = win + (size_t)(ctx - 1) * (size_t)D;
    for (int i = 0; i < gap; i++) memcpy(z + (size_t)i * (size_t)D, a, (size_t)D * sizeof *z);
}

void nn_fill_linear(const float *win, int ctx, int gap, int D, float *z)
{
    const float *a = win + (size_t)(ctx - 1) * (size_t)D, *b = win + (size_t)(ctx + gap) * (size_t)D;
    for (int i = 0; i < gap; i++) {
        double s = (double)(i + 1) / (double)(gap + 1);
        for (int q = 0; q < D; q++)
            z[(size_t)i * (size_t)D + (size_t)q] = (float)((double)a[q] + s * ((double)b[q] - (double)a[q]));
    }
}

void nn_fill_hermite(const float *win, int ctx, int gap, int D, float *z)
{
    nn_hermite_gap(win, win + (size_t)(ctx + gap) * (size_t)D, ctx, gap, D, z);
}

/* The backward-extrapolated target at step k after x1's last frame. */
static double dst_at(const float *win, int ctx, int gap, int D, int q, int k)
{
    const float *b = win + (size_t)(ctx + gap) * (size_t)D;
    double v2 = (double)b[(size_t)D + (size_t)q] - (double)b[q];
    return (double)b[q] - (double)(gap + 1 - k) * v2;
}

void nn_fill_inertialize(const float *win, int ctx, int gap, int D, double halflife_frames,
                         float *z)
{
    const float *a = win + (size_t)(ctx - 1) * (size_t)D, *ap = a - D;
    const float *b = win + (size_t)(ctx + gap) * (size_t)D;
    double y = 2.0 * log(2.0) / (halflife_frames > 1e-6 ? halflife_frames : 1e-6);
    for (int q = 0; q < D; q++) {
        double v1 = (double)a[q] - (double)ap[q], v2 = (double)b[(size_t)D + (size_t)q] - (double)b[q];
        double o = (double)a[q] - dst_at(win, ctx, gap, D, q, 0), ov = v1 - v2, j1 = ov + y * o;
        for (int k = 1; k <= gap; k++) {
            double off = exp(-y * k) * (o + j1 * k);
            z[(size_t)(k - 1) * (size_t)D + (size_t)q] = (float)(dst_at(win, ctx, gap, D, q, k) + off);
        }
    }
}

/* The quintic of one scalar offset: x0 at rest rate v0 (per frame) at
 * step 0, decaying to 0 with zero velocity and acceleration at step T
 * (frames, > 0), evaluated at steps 1 .. gap into out[(k - 1) * D].
 * The sign is first made positive (x0 >= 0; v0 >= 0 when x0 is 0).  An
 * offset closing faster than x0 / (T / 5) would overshoot, so T is then
 * cut to -5 x0 / v0 (the fourth derivative at T, 24 (T v0 + 5 x0) / T^4,
 * stays >= 0).  The start acceleration a0 = (-8 v0 T - 20 x0) / T^2
 * also zeroes the jerk at T, so the offset leaves as (T - t)^4; it is
 * raised to 0 when negative.  The coefficients solve x(T) = x'(T) =
 * x''(T) = 0. */
static void quintic_decay(double x0, double v0, double T, int gap, size_t D, double dst0,
                          double dv, float *out)
{
    double s = x0 < 0.0 || (x0 == 0.0 && v0 < 0.0) ? -1.0 : 1.0;
    x0 *= s;
    v0 *= s;
    if (v0 < 0.0 && -5.0 * x0 / v0 < T) T = -5.0 * x0 / v0;
    double a0 = 0.0, A = 0.0, B = 0.0, C = 0.0;
    if (T > 1e-9) {
        double T2 = T * T, T3 = T2 * T;
        a0 = (-8.0 * v0 * T - 20.0 * x0) / T2;
        a0 = a0 > 0.0 ? a0 : 0.0;
        A = -(a0 * T2 + 6.0 * v0 * T + 12.0 * x0) / (2.0 * T3 * T2);
        B = (3.0 * a0 * T2 + 16.0 * v0 * T + 30.0 * x0) / (2.0 * T2 * T2);
        C = -(3.0 * a0 * T2 + 12.0 * v0 * T + 20.0 * x0) / (2.0 * T3);
    }
    for (int k = 1; k <= gap; k++) {
        double t = (double)k, x = 0.0;
        if (t < T) x = x0 + t * (v0 + t * (0.5 * a0 + t * (C + t * (B + t * A))));
        out[(size_t)(k - 1) * D] = (float)(dst0 + t * dv + s * x);
    }
}

void nn_fill_inertialize_quintic(const float *win, int ctx, int gap, int D, double blend_frames,
                                 float *z)
{
    const float *a = win + (size_t)(ctx - 1) * (size_t)D, *ap = a - D;
    const float *b = win + (size_t)(ctx + gap) * (size_t)D;
    double T = blend_frames > 0.0 ? blend_frames : (double)(gap + 1);
    for (int q = 0; q < D; q++) {
        double v1 = (double)a[q] - (double)ap[q];
        double v2 = (double)b[(size_t)D + (size_t)q] - (double)b[q];
        double d0 = dst_at(win, ctx, gap, D, q, 0);
        quintic_decay((double)a[q] - d0, v1 - v2, T, gap, (size_t)D, d0, v2, z + q);
    }
}

void nn_fill_dead_blend(const float *win, int ctx, int gap, int D, float *z)
{
    const float *a = win + (size_t)(ctx - 1) * (size_t)D, *ap = a - D;
    for (int k = 1; k <= gap; k++) {
        double w = nn_smoothstep((double)k / (double)(gap + 1));
        for (int q = 0; q < D; q++) {
            double src = (double)a[q] + k * ((double)a[q] - (double)ap[q]);
            z[(size_t)(k - 1) * (size_t)D + (size_t)q] =
                (float)((1.0 - w) * src + w * dst_at(win, ctx, gap, D, q, k));
        }
    }
}

/* ---- metrics -------------------------------------------------------------------- */

static double dist3(const float *p, const float *q)
{
    double dx = (double)p[0] - (double)q[0], dy = (double)p[1] - (double)q[1], dz = (double)p[2] - (double)q[2];
    return sqrt(dx * dx + dy * dy + dz * dz);
}

/* Mean over joints of the velocity jump at the start (c) and end (e) joins. */
static double join_jump(const float *w, int c, int e)
{
    double s = 0.0;
    for (int j = 0; j < NJ; j++) {
        double js = 0.0, je = 0.0;
        for (int k = 0; k < 3; k++) {
            size_t q = (size_t)(3 * j + k);
            double ds = ((double)w[(size_t)c * D3 + q] - (double)w[(size_t)(c - 1) * D3 + q])
                        - ((double)w[(size_t)(c - 1) * D3 + q] - (double)w[(size_t)(c - 2) * D3 + q]);
            double de = ((double)w[(size_t)e * D3 + q] - (double)w[(size_t)(e - 1) * D3 + q])
                        - ((double)w[(size_t)(e + 1) * D3 + q] - (double)w[(size_t)e * D3 + q]);
            js += ds * ds;
            je += de * de;
        }
        s += 0.5 * (sqrt(js) + sqrt(je));
    }
    return s / NJ;
}

void nn_eval_window(const float *truth, const float *pred, int ctx, int gap,
                    const float *l2p_std, double floor_y, const nn_eval_params *p,
                    nn_eval_metrics *out)
{
    memset(out, 0, sizeof *out);
    double mp = 0.0, l2 = 0.0, rt = 0.0, po = 0.0;
    for (int f = ctx; f < ctx + gap; f++) {
        const float *a = pred + (size_t)f * D3, *b = truth + (size_t)f * D3;
        double fe = 0.0, sq = 0.0, pe = 0.0;
        for (int j = 0; j < NJ; j++) {
            fe += dist3(a + 3 * j, b + 3 * j);
            double s2 = 0.0;
            for (int c = 0; c < 3; c++) {
                double d = ((double)a[3 * j + c] - (double)a[c]) - ((double)b[3 * j + c] - (double)b[c]);
                s2 += d * d;
            }
            pe += sqrt(s2);
        }
        rt += dist3(a, b);
        po += pe / NJ;
        for (int q = 0; q < D3; q++) {
            double d = ((double)a[q] - (double)b[q]) / (double)l2p_std[q];
            sq += d * d;
        }
        mp += fe / NJ;
        l2 += sqrt(sq);
    }
    out->mpjpe_cm = mp / gap;
    out->l2p = l2 / gap;
    out->root_cm = rt / gap;
    out->pose_cm = po / gap;
    /* Foot skating over the steps f-1 -> f, f = ctx .. ctx + gap. */
    double sk = 0.0;
    for (int f = ctx; f <= ctx + gap; f++)
        for (int k = 0; k < 2; k++) {
            int j = p->feet[k];
            const float *t1 = truth + (size_t)f * D3 + 3 * j, *t0 = t1 - D3;
            int contact = (double)t1[1] - floor_y < p->contact_height_cm
                          && dist3(t1, t0) * p->rate < p->contact_speed_cms;
            if (!contact) continue;
            const float *q1 = pred + (size_t)f * D3 + 3 * j, *q0 = q1 - D3;
            double dx = (double)q1[0] - (double)q0[0], dz = (double)q1[2] - (double)q0[2];
            sk += sqrt(dx * dx + dz * dz);
        }
    out->skate_cm = sk;
    /* Jerk: third differences over frames ctx-2 .. ctx+gap+1. */
    double jk = 0.0;
    int nk = 0;
    for (int f = ctx - 2; f + 3 <= ctx + gap + 1; f++, nk++)
        for (int j = 0; j < NJ; j++) {
            double s2 = 0.0;
            for (int c = 0; c < 3; c++) {
                size_t q = (size_t)(3 * j + c);
                double d = (double)pred[(size_t)(f + 3) * D3 + q] - 3.0 * (double)pred[(size_t)(f + 2) * D3 + q]
                           + 3.0 * (double)pred[(size_t)(f + 1) * D3 + q] - (double)pred[(size_t)f * D3 + q];
                s2 += d * d;
            }
            jk += sqrt(s2);
        }
    out->jerk = nk ? jk / (nk * NJ) * p->rate * p->rate * p->rate / 100.0 : 0.0;
    out->join_cm = join_jump(pred, ctx, ctx + gap) - join_jump(truth, ctx, ctx + gap);
    /* Bone-length spread over the gap frames. */
    double bs = 0.0;
    for (int j = 1; j < NJ; j++) {
        int par = pnb_model_joint_parent(j);
        double lo = INFINITY, hi = -INFINITY;
        for (int f = ctx; f < ctx + gap; f++) {
            double l = dist3(pred + (size_t)f * D3 + 3 * j, pred + (size_t)f * D3 + 3 * par);
            lo = l < lo ? l : lo;
            hi = l > hi ? l : hi;
        }
        bs += hi - lo;
    }
    out->bone_cm = bs / (NJ - 1);
}

/* ---- clips ---------------------------------------------------------------------- */

/* Marks the eval frames (Tn at rate) near a glitch of the recorded pos (T
 * at r fps), NN_EVAL_GLITCH_CMS; returns how many, or -1 when out of
 * memory. */
static int mark_glitches(const float *pos, int T, double r, int Tn, double rate,
                         unsigned char **out)
{
    unsigned char *g = calloc((size_t)(Tn > 0 ? Tn : 1), 1);
    if (!g) return -1;
    double lim = NN_EVAL_GLITCH_CMS / r;
    int n = 0;
    for (int f = 1; f < T; f++) {
        double worst = 0.0;
        for (int j = 0; j < NJ; j++)
            worst = fmax(worst, dist3(pos + (size_t)f * D3 + 3 * j,
                                      pos + (size_t)(f - 1) * D3 + 3 * j));
        if (worst <= lim) continue;
        /* Frames f - 1 and f, and two recorded frames either side: the
         * cubic resampling reads a neighbour on each side. */
        double t0 = (double)(f - 3) / r, t1 = (double)(f + 2) / r;
        for (long t = lround(ceil(t0 * rate)); t <= lround(floor(t1 * rate)); t++)
            if (t >= 0 && t < Tn && !g[t]) g[t] = 1, n++;
    }
    *out = g;
    return n;
}

void nn_eval_clips_free(nn_eval_clip *clips, int n)
{
    if (!clips) return;
    for (int i = 0; i < n; i++) {
        free(clips[i].pos);
        free(clips[i].glitch);
    }
    free(clips);
}

/* The clips of pieces (np) of the file clips c (whole files, at rate). */
static nn_eval_clip *cut_pieces(const nn_eval_clip *c, const nn_piece *pc, int np, double rate,
                                pnb_err *err)
{
    nn_eval_clip *out = calloc((size_t)np, sizeof *out);
    if (!out) {
        pnb_err_set(err, "out of memory for %d pieces", np);
        return NULL;
    }
    for (int j = 0; j < np; j++) {
        const nn_eval_clip *f = &c[pc[j].file];
        int a, b;
        nn_piece_frames(&pc[j], rate, f->T, &a, &b);
        nn_eval_clip *o = &out[j];
        o->T = b - a;
        o->val = nn_data_is_val(j);
        o->floor_y = f->floor_y; /* the recording's floor, not the piece's */
        o->pos = malloc((size_t)(o->T > 0 ? o->T : 1) * D3 * sizeof *o->pos);
        o->glitch = malloc((size_t)(o->T > 0 ? o->T : 1));
        if (!o->pos || !o->glitch) {
            nn_eval_clips_free(out, np);
            pnb_err_set(err, "out of memory for %d pieces", np);
            return NULL;
        }
        memcpy(o->pos, f->pos + (size_t)a * D3, (size_t)o->T * D3 * sizeof *o->pos);
        memcpy(o->glitch, f->glitch + a, (size_t)o->T);
        for (int t = 0; t < o->T; t++) o->n_glitch += o->glitch[t];
    }
    return out;
}

int nn_eval_load_clips(const char *const *files, int n, const pnb_jointmap *map, double rate,
                       int pieces, nn_eval_clip **clips, int *n_clips, pnb_err *err)
{
    *n_clips = 0;
    *clips = calloc((size_t)(n > 0 ? n : 1), sizeof **clips);
    double *secs = calloc((size_t)(n > 0 ? n : 1), sizeof *secs);
    if (!*clips || !secs) {
        free(secs);
        free(*clips);
        *clips = NULL;
        return pnb_err_set(err, "out of memory for %d clips", n);
    }
    nn_eval_clip *c = *clips;
    for (int i = 0; i < n; i++) {
        float *pos;
        int T;
        double r, leg;
        if (nn_clip_read(files[i], map, &pos, &T, &r, &leg, err) < 0) goto fail;
        secs[i] = T / r;
        int Tn = pnb_resample_count(T, r, rate);
        float *p = Tn > 0 ? malloc((size_t)Tn * D3 * sizeof *p) : NULL;
        if (!p || pnb_resample(pos, T, D3, r, rate, PNB_INTERP_CUBIC, p, err) < 0) {
            if (!p) pnb_err_set(err, "%s: out of memory", files[i]);
            free(p);
            free(pos);
            goto fail;
        }
        c[i].n_glitch = mark_glitches(pos, T, r, Tn, rate, &c[i].glitch);
        free(pos);
        c[i].pos = p;
        c[i].T = Tn;
        if (c[i].n_glitch < 0) {
            pnb_err_set(err, "%s: out of memory", files[i]);
            goto fail;
        }
        c[i].val = nn_data_is_val(i);
        double fl = INFINITY;
        for (int f = 0; f < Tn; f++)
            for (int k = 0; k < 2 && !c[i].glitch[f]; k++) {
                int j = k ? map->feet[1] : map->feet[0];
                double y = p[(size_t)f * D3 + 3 * (size_t)j + 1];
                fl = y < fl ? y : fl;
            }
        c[i].floor_y = fl;
    }
    *n_clips = n;
    if (pieces && n < NN_SPLIT_MOD) {
        nn_piece *pc;
        int np;
        if (nn_data_pieces(secs, n, &pc, &np, err) < 0) goto fail;
        nn_eval_clip *cut = cut_pieces(c, pc, np, rate, err);
        free(pc);
        if (!cut) goto fail;
        nn_eval_clips_free(c, n);
        *clips = cut;
        *n_clips = np;
    }
    free(secs);
    return 0;
fail:
    free(secs);
    nn_eval_clips_free(*clips, n);
    *clips = NULL;
    return -1;
}

/* ---- the run -------------------------------------------------------------------- */

nn_eval_opts nn_eval_defaults(void)
{
    nn_eval_opts o;
    memset(&o, 0, sizeof o);
    o.context = 10;
    o.n_gaps = 3;
    o.gaps[0] = 5;
    o.gaps[1] = 15;
    o.gaps[2] = 30;
    o.halflife_ms = 100.0;
    o.p.rate = PNB_MODEL_RATE;
    o.p.contact_height_cm = 5.0;
    o.p.contact_speed_cms = 30.0;
    o.p.feet[0] = PNB_MJ_RIGHT_FOOT;
    o.p.feet[1] = PNB_MJ_LEFT_FOOT;
    return o;
}

void nn_eval_result_free(nn_eval_result *res)
{
    for (int g = 0; g < NN_EVAL_MAX_GAPS; g++)
        for (int s = 0; s < NN_EVAL_SAMPLES; s++)
            for (int m = 0; m < NN_EVAL_NMETHODS; m++) {
                free(res->sample[g][s].win[m]);
                res->sample[g][s].win[m] = NULL;
            }
}

#define GATE_STEPS 10 /* the dump's shares: 0, 0.1, ..., 1 */

const char *nn_eval_gate_dump_header(void)
{
    static char h[1024];
    if (h[0]) return h;
    size_t n = (size_t)snprintf(h, sizeof h, "tag,clip,start,gap,novelty,spread_root,spread_pose,"
                                "resid_root,resid_pose,motion_root,motion_pose,turn,skeleton,g_root,g_pose");
    static const char *const kind[4] = {"mpjpe", "skate", "root", "pose"};
    for (int k = 0; k < 4; k++)
        for (int i = 0; i <= GATE_STEPS; i++)
            n += (size_t)snprintf(h + n, sizeof h - n, ",%s_%d", kind[k], i);
    snprintf(h + n, sizeof h - n, "\n");
    return h;
}

/* One gate dump row: the connector's window pred (its network fill) and
 * the Hermite fill blended at every share, both gates together (MPJPE,
 * foot skate), the root's alone and the pose's alone. */
static void gate_dump_row(nn_runtime *rt, const float *truth, const float *pred, float *tmp,
                          int clip, int st, int ctx, int gap, const float *l2p_std,
                          double floor_y, const nn_eval_opts *o)
{
    size_t wb = (size_t)(2 * ctx + gap) * D3 * sizeof(float);
    float *H = tmp + (size_t)(2 * ctx + gap) * D3;
    nn_fill_hermite(truth, ctx, gap, D3, H);
    nn_gate_info gi;
    nn_runtime_gate_info(rt, &gi);
    /* The shares the rule gives, whether or not the runtime applied them. */
    nn_gate_bounds gb;
    nn_runtime_gate_bounds(rt, &gb);
    nn_gate_decide(&gi, &gb);
    fprintf(o->gate_dump, "%s,%d,%d,%d,%.6g,%.6g,%.6g,%.6g,%.6g,%.6g,%.6g,%.6g,%.6g,%.4g,%.4g",
            o->gate_tag ? o->gate_tag : "", clip, st, gap, gi.novelty, gi.spread_root,
            gi.spread_pose, gi.resid_root, gi.resid_pose, gi.motion_root, gi.motion_pose,
            gi.turn, gi.skeleton, gi.g_root, gi.g_pose);
    double v[4][GATE_STEPS + 1];
    for (int k = 0; k < 3; k++)
        for (int i = 0; i <= GATE_STEPS; i++) {
            double g = (double)i / GATE_STEPS;
            memcpy(tmp, pred, wb);
            nn_gate_blend(tmp + (size_t)ctx * D3, H, gap, k == 2 ? 1.0 : g, k == 1 ? 1.0 : g);
            nn_eval_metrics m;
            nn_eval_window(truth, tmp, ctx, gap, l2p_std, floor_y, &o->p, &m);
            if (k == 0) v[0][i] = m.mpjpe_cm, v[1][i] = m.skate_cm;
            if (k == 1) v[2][i] = m.root_cm;
            if (k == 2) v[3][i] = m.pose_cm;
        }
    for (int k = 0; k < 4; k++)
        for (int i = 0; i <= GATE_STEPS; i++) fprintf(o->gate_dump, ",%.5g", v[k][i]);
    fputc('\n', o->gate_dump);
}

void nn_gate_samples_free(nn_gate_samples *s)
{
    free(s->novelty);
    free(s->turn);
    free(s->fast);
    memset(s, 0, sizeof *s);
}

/* Appends the last connect's signals to s; -1 when out of memory. */
static int gate_sample(nn_runtime *rt, nn_gate_samples *s, pnb_err *err)
{
    if (s->n == s->cap) {
        int cap = s->cap ? 2 * s->cap : 1024;
        double *a = realloc(s->novelty, (size_t)cap * sizeof *a);
        if (a) s->novelty = a;
        double *b = a ? realloc(s->turn, (size_t)cap * sizeof *b) : NULL;
        if (b) s->turn = b;
        double *c = b ? realloc(s->fast, (size_t)cap * sizeof *c) : NULL;
        if (!c) return pnb_err_set(err, "out of memory");
        s->fast = c;
        s->cap = cap;
    }
    nn_gate_info gi;
    nn_runtime_gate_info(rt, &gi);
    s->novelty[s->n] = gi.novelty;
    s->turn[s->n] = gi.turn;
    s->fast[s->n] = gi.motion_pose;
    s->n++;
    return 0;
}

static int touches_glitch(const nn_eval_clip *c, int st, int Tw)
{
    for (int f = st; c->n_glitch > 0 && f < st + Tw; f++)
        if (c->glitch[f]) return 1;
    return 0;
}

/* Per-dimension mean and std of re-centred training windows (none over a
 * glitch). */
static int l2p_stats(const nn_eval_clip *clips, int n, int ctx, int gap, int any,
                     nn_eval_result *res, pnb_err *err)
{
    int Tw = 2 * ctx + gap;
    double *s = calloc(2 * D3, sizeof *s);
    float *w = malloc((size_t)Tw * D3 * sizeof *w);
    if (!s || !w) {
        free(s);
        free(w);
        return pnb_err_set(err, "out of memory");
    }
    long nf = 0;
    for (int i = 0; i < n; i++) {
        if (clips[i].val && !any) continue;
        for (int st = 0; st + Tw <= clips[i].T; st += ctx + gap) {
            if (touches_glitch(&clips[i], st, Tw)) continue;
            memcpy(w, clips[i].pos + (size_t)st * D3, (size_t)Tw * D3 * sizeof *w);
            pnb_reroot(w, Tw, ctx - 1, 0.0, 0.0, 0.0, NULL);
            for (int f = 0; f < Tw; f++)
                for (int q = 0; q < D3; q++) {
                    double v = w[(size_t)f * D3 + (size_t)q];
                    s[q] += v;
                    s[D3 + q] += v * v;
                }
            nf += Tw;
        }
    }
    free(w);
    if (nf == 0) {
        free(s);
        return pnb_err_set(err, "no window of %d frames for the L2P statistics", Tw);
    }
    for (int q = 0; q < D3; q++) {
        double m = s[q] / (double)nf, var = s[D3 + q] / (double)nf - m * m;
        double sd = sqrt(var > 0.0 ? var : 0.0);
        res->l2p_mean[q] = (float)m;
        res->l2p_std[q] = (float)(sd > 1e-3 ? sd : 1e-3);
    }
    res->stats_frames = nf;
    free(s);
    return 0;
}

static void add_metrics(nn_eval_metrics *acc, const nn_eval_metrics *m)
{
    acc->mpjpe_cm += m->mpjpe_cm;
    acc->l2p += m->l2p;
    acc->skate_cm += m->skate_cm;
    acc->jerk += m->jerk;
    acc->join_cm += m->join_cm;
    acc->bone_cm += m->bone_cm;
    acc->root_cm += m->root_cm;
    acc->pose_cm += m->pose_cm;
}

static void scale_metrics(nn_eval_metrics *m, double k)
{
    m->mpjpe_cm *= k;
    m->l2p *= k;
    m->skate_cm *= k;
    m->jerk *= k;
    m->join_cm *= k;
    m->bone_cm *= k;
    m->root_cm *= k;
    m->pose_cm *= k;
}

int nn_eval_run(nn_runtime *rt, const nn_eval_clip *clips, int n, const nn_eval_opts *o,
                nn_eval_result *res, pnb_err *err)
{
    memset(res, 0, sizeof *res);
    res->o = *o;
    res->has_connector = rt != NULL;
    if (rt) {
        for (int g = 0; g < o->n_gaps && g < NN_EVAL_MAX_GAPS; g++)
            res->smooth_weight[g] =
                nn_runtime_smoothing(rt, nn_runtime_model_gap(rt, o->gaps[g], o->p.rate));
        res->mirror = nn_runtime_mirror(rt);
        res->reverse = nn_runtime_reverse(rt);
        res->bone_fit = nn_runtime_bone_fit(rt);
        res->gate = nn_runtime_gate(rt);
        res->contact = nn_runtime_contact(rt);
        res->retarget = nn_runtime_retarget(rt);
        res->members = nn_runtime_members(rt);
    }
    double t0 = nn_now_s();
    int ctx = o->context, maxg = 0;
    if (ctx < 2) return pnb_err_set(err, "context %d: at least 2 frames are needed", ctx);
    if (o->n_gaps < 1 || o->n_gaps > NN_EVAL_MAX_GAPS)
        return pnb_err_set(err, "%d gaps (1..%d)", o->n_gaps, NN_EVAL_MAX_GAPS);
    for (int g = 0; g < o->n_gaps; g++) {
        if (o->gaps[g] < 1) return pnb_err_set(err, "gap %d: at least 1 frame", o->gaps[g]);
        maxg = o->gaps[g] > maxg ? o->gaps[g] : maxg;
    }
    if (rt) {
        int need = nn_runtime_context_frames(rt, o->p.rate), mg = nn_runtime_max_gap(rt, o->p.rate);
        if (ctx < need)
            return pnb_err_set(err, "context %d: the model needs %d frames", ctx, need);
        if (maxg > mg) return pnb_err_set(err, "gap %d: the model's longest is %d", maxg, mg);
    }
    res->n_clips = n;
    int n_train = 0;
    for (int i = 0; i < n; i++) {
        n_train += !clips[i].val;
        res->n_eval_clips += o->all || clips[i].val;
    }
    res->n_train_clips = n_train;
    if (l2p_stats(clips, n, ctx, maxg, n_train == 0, res, err) < 0) return -1;
    int Tmax = 2 * ctx + maxg;
    float *truth = malloc((size_t)Tmax * D3 * sizeof *truth);
    float *pred = malloc((size_t)Tmax * D3 * sizeof *pred);
    float *tmp = malloc(2 * (size_t)Tmax * D3 * sizeof *tmp);
    if (!truth || !pred || !tmp) {
        free(truth);
        free(pred);
        free(tmp);
        return pnb_err_set(err, "out of memory");
    }
    double hl = o->halflife_ms * 1e-3 * o->p.rate, bt = o->blend_ms * 1e-3 * o->p.rate;
    int rc = 0;
    for (int g = 0; g < o->n_gaps && rc == 0; g++) {
        int gap = o->gaps[g], Tw = 2 * ctx + gap, nw = 0;
        size_t wbytes = (size_t)Tw * D3 * sizeof(float);
        nn_eval_metrics acc[NN_EVAL_NMETHODS];
        memset(acc, 0, sizeof acc);
        int every = res->n_eval_clips / NN_EVAL_SAMPLES, ord = -1;
        every = every > 0 ? every : 1;
        for (int i = 0; i < n && rc == 0; i++) {
            if (!o->all && !clips[i].val) continue;
            ord++;
            for (int st = 0; st + Tw <= clips[i].T; st += o->stride > 0 ? o->stride : ctx + gap) {
                if (touches_glitch(&clips[i], st, Tw)) {
                    res->skipped[g]++;
                    continue;
                }
                memcpy(truth, clips[i].pos + (size_t)st * D3, wbytes);
                pnb_reroot(truth, Tw, ctx - 1, 0.0, 0.0, 0.0, NULL);
                float *z = pred + (size_t)ctx * D3;
                int ns = res->n_samples[g];
                /* Samples spread over the evaluated clips: the first
                 * window of every n_eval / NN_EVAL_SAMPLES-th clip. */
                int keep = ns < NN_EVAL_SAMPLES && st == 0 && ord % every == 0;
                for (int m = 0; m < NN_EVAL_NMETHODS; m++) {
                    if (m == NN_EVAL_CONNECTOR && !rt) continue;
                    memcpy(pred, truth, wbytes);
                    switch (m) {
                    case NN_EVAL_ZEROVEL: nn_fill_zero_velocity(truth, ctx, gap, D3, z); break;
                    case NN_EVAL_LINEAR: nn_fill_linear(truth, ctx, gap, D3, z); break;
                    case NN_EVAL_HERMITE: nn_fill_hermite(truth, ctx, gap, D3, z); break;
                    case NN_EVAL_INERTIAL:
                        if (o->inertial == NN_EVAL_QUINTIC)
                            nn_fill_inertialize_quintic(truth, ctx, gap, D3, bt, z);
                        else
                            nn_fill_inertialize(truth, ctx, gap, D3, hl, z);
                        break;
                    case NN_EVAL_DEADBLEND: nn_fill_dead_blend(truth, ctx, gap, D3, z); break;
                    case NN_EVAL_CONNECTOR:
                        if (nn_runtime_connect(rt, truth, ctx, truth + (size_t)(ctx + gap) * D3,
                                               ctx, o->p.rate, gap, z, err) < 0)
                            rc = -1;
                        else if (o->gate_samples && !clips[i].val
                                 && gate_sample(rt, o->gate_samples, err) < 0)
                            rc = -1;
                        else if (o->gate_dump)
                            gate_dump_row(rt, truth, pred, tmp, i, st, ctx, gap, res->l2p_std,
                                          clips[i].floor_y, o);
                        break;
                    default: break;
                    }
                    if (rc < 0) break;
                    nn_eval_metrics wm;
                    nn_eval_window(truth, pred, ctx, gap, res->l2p_std, clips[i].floor_y, &o->p,
                                   &wm);
                    add_metrics(&acc[m], &wm);
                    if (keep) {
                        nn_eval_sample *sm = &res->sample[g][ns];
                        sm->clip = i;
                        sm->start = st;
                        sm->win[m] = malloc(wbytes);
                        if (sm->win[m]) memcpy(sm->win[m], pred, wbytes);
                    }
                }
                if (rc < 0) {
                    pnb_err_prefix(err, "connector, clip %d frame %d", i, st);
                    break;
                }
                if (keep) res->n_samples[g]++;
                nw++;
            }
        }
        if (rc == 0 && nw == 0)
            rc = pnb_err_set(err, "gap %d: no clip has a window of %d frames", gap, Tw);
        if (rc < 0) break;
        res->windows[g] = nw;
        for (int m = 0; m < NN_EVAL_NMETHODS; m++) {
            scale_metrics(&acc[m], 1.0 / nw);
            res->m[g][m] = acc[m];
        }
    }
    free(truth);
    free(pred);
    free(tmp);
    res->seconds = nn_now_s() - t0;
    if (rc < 0) nn_eval_result_free(res);
    return rc;
}

/* One source's training windows into *gs, the runtime's gate off. */
static int calibrate_source(nn_runtime *rt, const nn_gate_cal_source *src, const nn_eval_opts *o0,
                            nn_gate_samples *gs, int verbose, pnb_err *err)
{
    char map_path[4096];
    pnb_jointmap map;
    char **files = NULL;
    int n_files = 0, n_clips = 0, rc = -1, before = gs->n;
    nn_eval_clip *clips = NULL;
    nn_eval_result res;
    memset(&res, 0, sizeof res);
    nn_eval_opts o = *o0;
    if (pnb_jointmap_find(src->map, map_path, sizeof map_path, err) < 0
        || pnb_jointmap_load(map_path, &map, err) < 0
        || nn_data_list(src->paths, src->n_paths, &files, &n_files, err) < 0)
        goto done;
    o.p.feet[0] = map.feet[0];
    o.p.feet[1] = map.feet[1];
    if (nn_eval_load_clips((const char *const *)files, n_files, &map, o.p.rate, 1, &clips,
                           &n_clips, err) < 0
        || nn_eval_run(rt, clips, n_clips, &o, &res, err) < 0)
        goto done;
    if (verbose)
        fprintf(stderr, "gate bounds: %s%s (map %s): %d training windows of %d clips\n",
                src->paths[0], src->n_paths > 1 ? " and more" : "", src->map, gs->n - before,
                res.n_train_clips);
    rc = 0;
done:
    if (rc < 0 && src->n_paths > 0) pnb_err_prefix(err, "gate bounds, %s", src->paths[0]);
    nn_eval_result_free(&res);
    nn_eval_clips_free(clips, n_clips);
    nn_data_list_free(files, n_files);
    return rc;
}

/* Appends the proportions of each training clip of src to *per (n of
 * cap, grown). */
static int skeleton_source(const nn_gate_cal_source *src, double rate,
                           double (**per)[PNB_MODEL_NJOINTS], int *n, int *cap, pnb_err *err)
{
    char map_path[4096];
    pnb_jointmap map;
    char **files = NULL;
    int n_files = 0, n_clips = 0, rc = -1;
    nn_eval_clip *clips = NULL;
    double *col = NULL;
    if (pnb_jointmap_find(src->map, map_path, sizeof map_path, err) < 0
        || pnb_jointmap_load(map_path, &map, err) < 0
        || nn_data_list(src->paths, src->n_paths, &files, &n_files, err) < 0
        || nn_eval_load_clips((const char *const *)files, n_files, &map, rate, 1, &clips,
                              &n_clips, err) < 0)
        goto done;
    for (int i = 0; i < n_clips; i++) {
        if (clips[i].val || clips[i].T < 1) continue;
        int m = (clips[i].T + 9) / 10, got = 0;
        double *c = realloc(col, (size_t)m * PNB_MODEL_NJOINTS * sizeof *c);
        if (!c) {
            pnb_err_set(err, "skeleton: out of memory");
            goto done;
        }
        col = c;
        for (int f = 0; f < clips[i].T; f += 10)
            if (nn_skeleton_of_pose(clips[i].pos + (size_t)f * D3,
                                    col + (size_t)got * PNB_MODEL_NJOINTS) == 0)
                got++;
        if (got == 0) continue;
        if (*n == *cap) {
            int nc = *cap ? 2 * *cap : 256;
            double (*p)[PNB_MODEL_NJOINTS] = realloc(*per, (size_t)nc * sizeof **per);
            if (!p) {
                pnb_err_set(err, "skeleton: out of memory");
                goto done;
            }
            *per = p, *cap = nc;
        }
        /* The clip's median pose, bone by bone, through the same median. */
        nn_skeleton one;
        if (nn_skeleton_median((double (*)[PNB_MODEL_NJOINTS])col, got, &one, err) < 0) goto done;
        memcpy((*per)[(*n)++], one.bones, sizeof one.bones);
    }
    rc = 0;
done:
    if (rc < 0 && src->n_paths > 0) pnb_err_prefix(err, "skeleton, %s", src->paths[0]);
    free(col);
    nn_eval_clips_free(clips, n_clips);
    nn_data_list_free(files, n_files);
    return rc;
}

int nn_eval_calibrate(const char *pnm_path, const nn_gate_cal_source *src, int n_src,
                      int verbose, nn_skeleton *out, nn_skeleton_set *learnt,
                      nn_gate_bounds *bounds, pnb_err *err)
{
    double (*per)[PNB_MODEL_NJOINTS] = NULL, (*one)[PNB_MODEL_NJOINTS] = NULL;
    int n = 0, cap = 0, rc = -1;
    if (n_src < 1) return pnb_err_set(err, "skeleton: no data source");
    if (learnt) learnt->n = 0;
    for (int k = 0; k < n_src; k++) {
        int before = n;
        if (skeleton_source(&src[k], nn_eval_defaults().p.rate, &per, &n, &cap, err) < 0)
            goto done;
        if (!learnt || n == before || learnt->n == NN_SKELETONS_MAX) continue;
        /* The source's own median, on a copy: the pooled one reorders. */
        double (*c)[PNB_MODEL_NJOINTS] = realloc(one, (size_t)(n - before) * sizeof *one);
        if (!c) {
            pnb_err_set(err, "skeleton: out of memory");
            goto done;
        }
        one = c;
        memcpy(one, per + before, (size_t)(n - before) * sizeof *one);
        if (nn_skeleton_median(one, n - before, &learnt->s[learnt->n], err) < 0) goto done;
        learnt->n++;
    }
    if (nn_skeleton_median(per, n, out, err) < 0) goto done;
    const char *why = nn_skeleton_check(out);
    if (why) {
        pnb_err_set(err, "skeleton of %d training clips: %s", n, why);
        goto done;
    }
    if (verbose) fprintf(stderr, "skeleton: the median proportions of %d training clips\n", n);
    if (verbose && learnt)
        for (int k = 0; k < learnt->n; k++)
            fprintf(stderr, "skeleton of source %d: %d clips, %.3f leg lengths from the pooled one\n",
                    k + 1, learnt->s[k].clips, nn_skeleton_distance(&(nn_skeleton_set){1, {*out}},
                                                              learnt->s[k].bones));
    rc = nn_eval_gate_calibrate(pnm_path, src, n_src, verbose, bounds, err);
done:
    free(per);
    free(one);
    return rc;
}

int nn_eval_gate_calibrate(const char *pnm_path, const nn_gate_cal_source *src, int n_src,
                           int verbose, nn_gate_bounds *out, pnb_err *err)
{
    if (n_src < 1) return pnb_err_set(err, "gate bounds: no data source");
    nn_runtime *rt = NULL;
    if (nn_runtime_load(&rt, pnm_path, err) < 0) return -1;
    nn_runtime_set_gate(rt, 0);
    nn_eval_opts o = nn_eval_defaults();
    o.all = 1;
    o.n_gaps = 0;
    const int gaps[NN_GATE_CAL_NGAPS] = NN_GATE_CAL_GAPS;
    int mg = nn_runtime_max_gap(rt, o.p.rate);
    for (int g = 0; g < NN_GATE_CAL_NGAPS; g++)
        if (gaps[g] <= mg) o.gaps[o.n_gaps++] = gaps[g];
    nn_gate_samples gs;
    memset(&gs, 0, sizeof gs);
    o.gate_samples = &gs;
    int rc = -1;
    if (o.n_gaps == 0) {
        pnb_err_set(err, "gate bounds: the model's longest gap, %d frames at %g fps, is below %d",
                    mg, o.p.rate, gaps[0]);
        goto done;
    }
    for (int k = 0; k < n_src; k++)
        if (calibrate_source(rt, &src[k], &o, &gs, verbose, err) < 0) goto done;
    rc = nn_gate_bounds_measure(gs.novelty, gs.turn, gs.fast, gs.n, out, err);
done:
    nn_gate_samples_free(&gs);
    nn_runtime_free(rt);
    return rc;
}
