/* The training loops of the autoencoder and the connector: epochs of
 * random windows, fixed validation windows, early stopping with the best
 * weights restored, learning-rate halving on a plateau.  See train.h. */
#include "model/train.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

/* Seeds of the separate random streams, all derived from opts.seed, so
 * that e.g. the connector's windows do not depend on how many the
 * autoencoder drew. */
#define SEED_AE_WINDOWS 0xA5A5000000000001ull
#define SEED_CONN_WINDOWS 0xA5A5000000000002ull

nn_train_opts nn_train_defaults(void)
{
    nn_train_opts o;
    memset(&o, 0, sizeof o);
    o.epochs = 30;
    o.batch = 16;
    o.lr = 1e-3f;
    o.seed = 1;
    o.patience = 6;
    o.lr_patience = 3;
    o.min_delta = 1e-3f;
    o.ae_frames = 64;
    o.steps_per_epoch = 0;
    o.val_stride = 8;
    return o;
}

double nn_now_s(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + (double)ts.tv_nsec * 1e-9;
}

void nn_train_log_init(nn_train_log *log)
{
    memset(log, 0, sizeof *log);
    log->t0 = nn_now_s();
    log->hermite_val = NAN;
}

void nn_train_log_free(nn_train_log *log)
{
    free(log->row);
    log->row = NULL;
    log->n = log->cap = 0;
}

static int log_add(nn_train_log *log, int stage, int epoch, double train, double val, float lr,
                   pnb_err *err)
{
    if (log->n == log->cap) {
        int cap = log->cap ? 2 * log->cap : 64;
        nn_epoch_row *r = realloc(log->row, (size_t)cap * sizeof *r);
        if (!r) return pnb_err_set(err, "out of memory for the training log");
        log->row = r;
        log->cap = cap;
    }
    nn_epoch_row *r = &log->row[log->n++];
    r->stage = stage;
    r->epoch = epoch;
    r->train_loss = train;
    r->val_loss = val;
    r->elapsed_s = nn_now_s() - log->t0;
    r->lr = lr;
    return 0;
}

static int check_opts(const nn_train_opts *o, int max_batch, pnb_err *err)
{
    if (o->epochs < 1) return pnb_err_set(err, "training: %d epochs", o->epochs);
    if (o->batch < 1 || o->batch > max_batch)
        return pnb_err_set(err, "training: batch %d (1..%d)", o->batch, max_batch);
    if (!(o->lr > 0.0f) || !isfinite(o->lr))
        return pnb_err_set(err, "training: learning rate %g", (double)o->lr);
    if (o->val_stride < 1) return pnb_err_set(err, "training: validation stride %d", o->val_stride);
    return 0;
}

/* The early-stopping state of one stage. */
typedef struct plateau {
    double best;
    int best_epoch, bad;
    float *best_params; /* copy of the parameter block at the best epoch */
    size_t n;
} plateau;

static int plateau_init(plateau *pl, const nn_params *p, double initial, pnb_err *err)
{
    pl->best = initial;
    pl->best_epoch = 0;
    pl->bad = 0;
    pl->n = p->total;
    pl->best_params = malloc(p->total * sizeof(float));
    if (!pl->best_params) return pnb_err_set(err, "out of memory for the best weights");
    memcpy(pl->best_params, p->params, p->total * sizeof(float));
    return 0;
}

/* Records epoch's val loss; returns 1 when it improved. */
static int plateau_update(plateau *pl, const nn_params *p, int epoch, double val, float min_delta)
{
    if (isfinite(val) && (!isfinite(pl->best) || val < pl->best * (1.0 - (double)min_delta))) {
        pl->best = val;
        pl->best_epoch = epoch;
        pl->bad = 0;
        memcpy(pl->best_params, p->params, pl->n * sizeof(float));
        return 1;
    }
    pl->bad++;
    return 0;
}

static void plateau_restore(plateau *pl, nn_params *p)
{
    memcpy(p->params, pl->best_params, pl->n * sizeof(float));
    free(pl->best_params);
    pl->best_params = NULL;
}

/* Reports progress; the callback throttles its own output. */
static void report(const nn_train_opts *o, nn_train_progress *pr, const nn_train_log *log,
                   double t_stage, double frames, long steps_done, long steps_total)
{
    if (!o->progress) return;
    double now = nn_now_s(), dt = now - t_stage;
    pr->elapsed_s = now - log->t0;
    pr->frames_per_s = dt > 0.0 ? frames / dt : 0.0;
    pr->eta_s = steps_done > 0 ? dt / (double)steps_done * (double)(steps_total - steps_done)
                               : (double)NAN;
    o->progress(o->progress_ud, pr);
}

/* ---- autoencoder ------------------------------------------------------------- */

static int ae_validate(nn_ae *ae, const nn_dataset *ds, const nn_winlist *wl, int T, int B,
                       double *val, pnb_err *err)
{
    const float *win[NN_CONN_MAX_BATCH];
    double sum = 0.0;
    for (int k0 = 0; k0 < wl->n; k0 += B) {
        int nb = wl->n - k0 < B ? wl->n - k0 : B;
        for (int b = 0; b < nb; b++)
            win[b] = ds->val_feat[wl->seq[k0 + b]] + (size_t)wl->start[k0 + b] * NN_FEAT;
        float l;
        if (nn_ae_eval(ae, win, nb, T, &l, err) < 0) return -1;
        sum += (double)l * nb;
    }
    *val = sum / wl->n;
    return 0;
}

int nn_train_ae(nn_ae *ae, const nn_dataset *ds, const nn_train_opts *o, nn_train_log *log,
                pnb_err *err)
{
    int B = o->batch, T = o->ae_frames;
    if (check_opts(o, ae->cfg.max_batch < NN_CONN_MAX_BATCH ? ae->cfg.max_batch
                                                            : NN_CONN_MAX_BATCH, err) < 0)
        return -1;
    if (T < 1 || T > ae->cfg.max_frames)
        return pnb_err_set(err, "training: autoencoder window %d frames (1..%d)", T,
                           ae->cfg.max_frames);
    nn_winlist wl;
    int gaps[1] = {T};
    if (nn_data_enum_windows(ds->val_len, ds->n_val, 0, gaps, 1, T, &wl, err) < 0)
        return pnb_err_prefix(err, "autoencoder validation");
    nn_ae_init(ae, o->seed);
    ae->cfg.adam.lr = o->lr;
    nn_rng rng;
    nn_rng_seed(&rng, o->seed ^ SEED_AE_WINDOWS);
    int steps = o->steps_per_epoch > 0
                    ? o->steps_per_epoch
                    : (int)((ds->train_frames + (long)B * T - 1) / ((long)B * T));
    if (steps < 1) steps = 1;
    plateau pl;
    if (plateau_init(&pl, &ae->p, INFINITY, err) < 0) {
        nn_winlist_free(&wl);
        return -1;
    }
    nn_stage_summary *st = &log->st[NN_STAGE_AE];
    memset(st, 0, sizeof *st);
    st->ran = 1;
    double t_stage = nn_now_s(), frames = 0.0, last_val = NAN, train_at_best = NAN;
    long total_steps = (long)steps * o->epochs, done = 0;
    const float *win[NN_CONN_MAX_BATCH];
    int rc = 0;
    for (int ep = 1; ep <= o->epochs && rc == 0; ep++) {
        double sum = 0.0;
        for (int s = 1; s <= steps; s++) {
            float l;
            if (nn_data_mixed_ae_batch(ds, T, B, win, &rng, err) < 0
                || nn_ae_train_step(ae, win, B, T, &l, err) < 0) {
                rc = -1;
                break;
            }
            if (!isfinite(l)) {
                rc = pnb_err_set(err, "autoencoder: the loss diverged at epoch %d, step %d "
                                 "(try a lower --lr)", ep, s);
                break;
            }
            sum += (double)l;
            frames += (double)B * T;
            done++;
            nn_train_progress pr = {.stage = NN_STAGE_AE, .epoch = ep, .epochs = o->epochs,
                                    .step = s, .steps = steps, .loss = sum / s,
                                    .val_loss = last_val};
            report(o, &pr, log, t_stage, frames, done, total_steps);
        }
        if (rc < 0) break;
        double val;
        if (ae_validate(ae, ds, &wl, T, B, &val, err) < 0) {
            rc = -1;
            break;
        }
        last_val = val;
        double train = sum / steps;
        int imp = plateau_update(&pl, &ae->p, ep, val, o->min_delta);
        if (imp) train_at_best = train;
        if (log_add(log, NN_STAGE_AE, ep, train, val, ae->cfg.adam.lr, err) < 0) rc = -1;
        st->epochs_run = ep;
        st->steps = done;
        nn_train_progress pr = {.stage = NN_STAGE_AE, .epoch = ep, .epochs = o->epochs,
                                .step = steps, .steps = steps, .loss = train,
                                .val_loss = val, .end_of_epoch = 1, .improved = imp};
        report(o, &pr, log, t_stage, frames, done, total_steps);
        if (o->patience > 0 && pl.bad >= o->patience) {
            st->stopped_early = ep < o->epochs;
            break;
        }
        if (o->lr_patience > 0 && pl.bad > 0 && pl.bad % o->lr_patience == 0)
            ae->cfg.adam.lr *= 0.5f;
    }
    plateau_restore(&pl, &ae->p);
    nn_winlist_free(&wl);
    st->best_epoch = pl.best_epoch;
    st->best_val = pl.best;
    st->final_train = train_at_best;
    st->seconds = nn_now_s() - t_stage;
    if (rc == 0 && pl.best_epoch == 0)
        return pnb_err_set(err, "autoencoder: no epoch gave a finite validation loss");
    return rc;
}

/* ---- connector ------------------------------------------------------------------- */

static int conn_validate(nn_connector *c, const nn_dataset *ds, int first, const nn_winlist *wl,
                         int B, double *val, double *hermite, pnb_err *err)
{
    const float *win[NN_CONN_MAX_BATCH];
    int nz[NN_CONN_MAX_BATCH];
    double sum = 0.0, sumh = 0.0, wsum = 0.0;
    for (int k0 = 0; k0 < wl->n; k0 += B) {
        int nb = wl->n - k0 < B ? wl->n - k0 : B, gsum = 0;
        for (int b = 0; b < nb; b++) {
            win[b] = ds->val_feat[first + wl->seq[k0 + b]] + (size_t)wl->start[k0 + b] * NN_FEAT;
            nz[b] = wl->gap[k0 + b];
            gsum += nz[b];
        }
        float l, lh;
        if (nn_connector_eval(c, win, nz, nb, &l, &lh, err) < 0) return -1;
        /* The batch loss is a mean over its gap frames; weight it back. */
        sum += (double)l * gsum;
        sumh += (double)lh * gsum;
        wsum += gsum;
    }
    *val = sum / wsum;
    if (hermite) *hermite = sumh / wsum;
    return 0;
}

int nn_train_connector(nn_connector *c, const nn_dataset *ds, const nn_train_opts *o,
                       nn_train_log *log, pnb_err *err)
{
    const nn_conn_config *cf = &c->cfg;
    int B = o->batch, ctx = cf->context;
    if (check_opts(o, cf->max_batch, err) < 0) return -1;
    int longest = 0;
    for (int i = 0; i < ds->n_train; i++)
        if (ds->train_len[i] > longest) longest = ds->train_len[i];
    if (longest < 2 * ctx + cf->max_gap)
        return pnb_err_set(err, "connector: the longest training clip has %d frames at the "
                           "model rate, a window needs %d", longest, 2 * ctx + cf->max_gap);
    int gaps[64], ng = 0;
    for (int g = cf->min_gap; g <= cf->max_gap && ng < 64; g++) gaps[ng++] = g;
    nn_winlist wl;
    if (nn_data_enum_windows(ds->val_len, ds->n_val, ctx, gaps, ng, o->val_stride, &wl, err) < 0)
        return pnb_err_prefix(err, "connector validation");
    c->cfg.adam.lr = o->lr;
    nn_rng rng;
    nn_rng_seed(&rng, o->seed ^ SEED_CONN_WINDOWS);
    double mean_win = 2.0 * ctx + 0.5 * (cf->min_gap + cf->max_gap);
    int steps = o->steps_per_epoch > 0
                    ? o->steps_per_epoch
                    : (int)ceil((double)ds->train_frames / ((double)B * mean_win));
    if (steps < 1) steps = 1;
    nn_stage_summary *st = &log->st[NN_STAGE_CONNECTOR];
    memset(st, 0, sizeof *st);
    st->ran = 1;
    double t_stage = nn_now_s(), v0, h0;
    if (conn_validate(c, ds, 0, &wl, B, &v0, &h0, err) < 0) {
        nn_winlist_free(&wl);
        return -1;
    }
    log->hermite_val = h0;
    plateau pl;
    if (plateau_init(&pl, &c->p, v0, err) < 0
        || log_add(log, NN_STAGE_CONNECTOR, 0, NAN, v0, c->cfg.adam.lr, err) < 0) {
        free(pl.best_params);
        nn_winlist_free(&wl);
        return -1;
    }
    /* The weight average (opts.ema_decay), and room to park the live
     * weights while it is validated. */
    float *ema = NULL, *live = NULL;
    size_t np = c->p.total;
    if (o->ema_decay > 0.0f) {
        ema = malloc(np * sizeof *ema);
        live = malloc(np * sizeof *live);
        if (!ema || !live) {
            free(ema);
            free(live);
            free(pl.best_params);
            nn_winlist_free(&wl);
            return pnb_err_set(err, "out of memory for the weight average");
        }
        memcpy(ema, c->p.params, np * sizeof *ema);
    }
    double frames = 0.0, last_val = v0, train_at_best = NAN;
    long total_steps = (long)steps * o->epochs, done = 0;
    const float *win[NN_CONN_MAX_BATCH];
    int nz[NN_CONN_MAX_BATCH], rc = 0;
    for (int ep = 1; ep <= o->epochs && rc == 0; ep++) {
        double sum = 0.0;
        for (int s = 1; s <= steps; s++) {
            float l;
            if (nn_data_mixed_conn_batch(ds, ctx, cf->min_gap, cf->max_gap, B, win, nz, &rng,
                                         err) < 0
                || nn_connector_train_step(c, win, nz, B, &l, err) < 0) {
                rc = -1;
                break;
            }
            if (!isfinite(l)) {
                rc = pnb_err_set(err, "connector: the loss diverged at epoch %d, step %d "
                                 "(try a lower --lr)", ep, s);
                break;
            }
            if (ema) { /* as a step towards the weights: exact for frozen ones */
                const float e = 1.0f - o->ema_decay;
                for (size_t q = 0; q < np; q++) ema[q] += e * (c->p.params[q] - ema[q]);
            }
            sum += (double)l;
            frames += (double)B * (2 * ctx + nz[0]);
            done++;
            nn_train_progress pr = {.stage = NN_STAGE_CONNECTOR, .epoch = ep,
                                    .epochs = o->epochs, .step = s, .steps = steps,
                                    .loss = sum / s, .val_loss = last_val};
            report(o, &pr, log, t_stage, frames, done, total_steps);
        }
        if (rc < 0) break;
        double val;
        if (ema) { /* validate (and keep, if best) the average */
            memcpy(live, c->p.params, np * sizeof *live);
            memcpy(c->p.params, ema, np * sizeof *ema);
        }
        int vrc = conn_validate(c, ds, 0, &wl, B, &val, NULL, err);
        int imp = vrc < 0 ? 0 : plateau_update(&pl, &c->p, ep, val, o->min_delta);
        if (ema) memcpy(c->p.params, live, np * sizeof *live);
        if (vrc < 0) {
            rc = -1;
            break;
        }
        last_val = val;
        double train = sum / steps;
        if (imp) train_at_best = train;
        if (log_add(log, NN_STAGE_CONNECTOR, ep, train, val, c->cfg.adam.lr, err) < 0) rc = -1;
        st->epochs_run = ep;
        st->steps = done;
        nn_train_progress pr = {.stage = NN_STAGE_CONNECTOR, .epoch = ep,
                                .epochs = o->epochs, .step = steps, .steps = steps,
                                .loss = train, .val_loss = val, .end_of_epoch = 1,
                                .improved = imp};
        report(o, &pr, log, t_stage, frames, done, total_steps);
        if (o->patience > 0 && pl.bad >= o->patience) {
            st->stopped_early = ep < o->epochs;
            break;
        }
        if (o->lr_patience > 0 && pl.bad > 0 && pl.bad % o->lr_patience == 0)
            c->cfg.adam.lr *= 0.5f;
    }
    plateau_restore(&pl, &c->p);
    free(ema);
    free(live);
    nn_winlist_free(&wl);
    st->best_epoch = pl.best_epoch;
    st->best_val = pl.best;
    st->final_train = train_at_best;
    st->seconds = nn_now_s() - t_stage;
    return rc;
}

int nn_connector_source_val(nn_connector *c, const nn_dataset *ds, int k, const nn_train_opts *o,
                            double *val, double *hermite, pnb_err *err)
{
    const nn_conn_config *cf = &c->cfg;
    const nn_data_source *src = &ds->src[k];
    int gaps[64], ng = 0;
    for (int g = cf->min_gap; g <= cf->max_gap && ng < 64; g++) gaps[ng++] = g;
    nn_winlist wl;
    if (nn_data_enum_windows(ds->val_len + src->first_val, src->n_val, cf->context, gaps, ng,
                             o->val_stride, &wl, err) < 0)
        return pnb_err_prefix(err, "%s: validation", src->name);
    int rc = conn_validate(c, ds, src->first_val, &wl, o->batch, val, hermite, err);
    nn_winlist_free(&wl);
    return rc;
}
