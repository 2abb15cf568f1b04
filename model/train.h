/* Training the two networks on a dataset (model/dataset.h), the reports
 * `pnbridge train` writes, and the validation MPJPE against interpolation.
 *
 * Epochs.  Windows are drawn at random (dataset.h), so an epoch is a fixed
 * number of steps: enough windows to cover as many frames as the
 * (augmented) training set holds, ceil(train_frames / (B * window
 * frames)), with the connector's mean window 2*ctx + (min_gap + max_gap)/2.
 * After every epoch the validation loss is computed on the fixed
 * validation windows.
 *
 * Early stopping.  An epoch improves when its validation loss is below
 * best * (1 - min_delta).  After patience epochs in a row without an
 * improvement the stage stops, and in every case the weights of the best
 * epoch are restored at the end of the stage, so the saved model is the
 * one with the lowest validation loss.  The learning rate is halved after
 * every lr_patience epochs in a row without an improvement (0: never).
 *
 * Losses (all on standardised features):
 *   autoencoder  train: the step objective, mean squared reconstruction
 *                error of the dropped-out input plus alpha * mean|W0|;
 *                val: the reconstruction error alone, no dropout;
 *   connector    train and val: mean squared error over the gap frames
 *                (val windows weighted by their gap length), so epoch 0's
 *                val loss is that of the plain Hermite fill.
 *
 * Determinism: the weights depend on the data, the options and the
 * OpenBLAS thread count only (every random draw comes from generators
 * seeded by opts.seed); wall-clock time is only reported.
 */
#ifndef PNB_MODEL_TRAIN_H
#define PNB_MODEL_TRAIN_H

#include <stdint.h>

#include "model/autoencoder.h"
#include "model/connector.h"
#include "model/dataset.h"

enum { NN_STAGE_AE = 0, NN_STAGE_CONNECTOR = 1 };

/* What a progress callback sees; every field is a plain value. */
typedef struct nn_train_progress {
    int stage;           /* NN_STAGE_AE or NN_STAGE_CONNECTOR */
    int epoch, epochs;   /* current (1-based) and most epochs */
    int step, steps;     /* step in the epoch (1-based) and steps per epoch */
    double loss;         /* mean training loss of the epoch so far */
    double val_loss;     /* latest validation loss, NAN before the first */
    double elapsed_s;    /* since the log started */
    double frames_per_s; /* window frames per second of training, this stage */
    double eta_s;        /* to the end of the stage, at the most epochs */
    int end_of_epoch;    /* 1: the epoch is done and val_loss is its own */
    int improved;        /* with end_of_epoch: 1 when it is the best so far */
} nn_train_progress;

typedef struct nn_train_opts {
    int epochs;          /* most epochs per stage, >= 1 */
    int batch;           /* windows per step, <= the networks' max_batch */
    float lr;            /* Adam step size */
    uint64_t seed;
    int patience;        /* epochs without improvement before stopping; 0 off */
    int lr_patience;     /* epochs without improvement per halving; 0 off */
    float min_delta;     /* relative val improvement that counts */
    int ae_frames;       /* autoencoder window, frames */
    int steps_per_epoch; /* 0: derived from the data as above */
    int val_stride;      /* stride of the validation windows, frames */
    /* Connector stage: with ema_decay in (0, 1), a running average of the
     * weights, avg += (1 - d) (w - avg) after every step (so a weight that
     * does not train, like the frozen first layer, stays bit for bit), is
     * what each epoch validates and what the stage keeps; 0 validates the
     * weights as they are. */
    float ema_decay;
    /* Called after every step and at the end of every epoch; may be NULL. */
    void (*progress)(void *ud, const nn_train_progress *p);
    void *progress_ud;
} nn_train_opts;

/* Defaults: 30 epochs, batch 16, lr 1e-3, seed 1, patience 6, lr halving
 * after 3, min_delta 1e-3, 64-frame AE windows, steps from the data,
 * validation stride 8. */
nn_train_opts nn_train_defaults(void);

typedef struct nn_epoch_row {
    int stage, epoch;    /* epoch 0 of the connector: before training */
    double train_loss;   /* NAN for epoch 0 */
    double val_loss;
    double elapsed_s;    /* at the end of the epoch, since the log started */
    float lr;            /* used in the epoch */
} nn_epoch_row;

typedef struct nn_stage_summary {
    int ran;             /* 1 when the stage was trained */
    int epochs_run, best_epoch, stopped_early;
    long steps;
    double best_val;     /* the restored weights' validation loss */
    double final_train;  /* training loss of the best epoch */
    double seconds;      /* wall time of the stage */
} nn_stage_summary;

/* The history of one run; zero it (or nn_train_log_init) to start. */
typedef struct nn_train_log {
    nn_epoch_row *row;   /* (n), owned */
    int n, cap;
    double t0;           /* monotonic start, seconds */
    nn_stage_summary st[2];
    double hermite_val;  /* connector val loss of the Hermite fill (NAN) */
} nn_train_log;

/* Empties log and starts its clock. */
void nn_train_log_init(nn_train_log *log);
/* Frees the rows. */
void nn_train_log_free(nn_train_log *log);
/* Seconds on the monotonic clock. */
double nn_now_s(void);

/* Trains ae (created by the caller with max_batch >= batch and max_frames
 * >= ae_frames; weights initialised here from opts.seed) on ds, which
 * must be standardised.  Appends one row per epoch to log. */
int nn_train_ae(nn_ae *ae, const nn_dataset *ds, const nn_train_opts *o, nn_train_log *log,
                pnb_err *err);

/* Trains connector c (created and initialised by the caller, e.g. with
 * nn_connector_from_ae) on ds, standardised; its Adam settings get
 * opts.lr.  Appends epoch 0 (the untrained connector) and one row per
 * epoch to log. */
int nn_train_connector(nn_connector *c, const nn_dataset *ds, const nn_train_opts *o,
                       nn_train_log *log, pnb_err *err);

/* The connector's validation loss (and the Hermite fill's) over source k
 * of ds alone, on the same kind of fixed windows as the stage's
 * validation (every gap, o->val_stride apart).  -1 when no window fits. */
int nn_connector_source_val(nn_connector *c, const nn_dataset *ds, int k, const nn_train_opts *o,
                            double *val, double *hermite, pnb_err *err);

/* ---- validation MPJPE (train_eval.c) ---------------------------------------- */

typedef struct nn_mpjpe {
    int gap, windows;
    double connector_cm;   /* the connector's gap, features integrated from
                              the window's first frame (hip, heading) */
    double connector_pinned_cm; /* the same, root pinned to X2 (nn_pin_root) */
    double hermite_cm;     /* the Hermite fill of the features, integrated */
    double hermite_pinned_cm;   /* the same, root pinned to X2 */
    double hermite_pos_cm; /* cubic Hermite on the joint positions */
    double linear_cm;      /* linear interpolation of the joint positions */
} nn_mpjpe;

/* Mean per-joint position error in cm over the gap frames of validation
 * windows of ctx + gap + ctx frames (starts every stride frames), for the
 * connector and the interpolations above.  ds must be standardised and
 * keep its validation positions.  -1 when no window fits. */
int nn_eval_mpjpe(nn_connector *c, const nn_dataset *ds, int gap, int stride, nn_mpjpe *out,
                  pnb_err *err);

/* Pins the root of a window: changes the yaw rates and hip velocities of
 * frames (f0, f1] of feat (T, 64), raw (not standardised) features, by
 * equal shares per frame, so that pnb_features_to_positions from
 * (start_hip, start_heading) at frame 0 reaches exactly end_hip (cm) and
 * end_heading (radians) at frame f1, with frames up to f0 and the
 * body-relative channels untouched.  The fix for the drift of an
 * integrated root when the pose after the gap is known (f0 = the last
 * frame of X1, f1 = the first of X2).  0 <= f0 < f1 < T. */
void nn_pin_root(float *feat, int T, int f0, int f1, double leg, const double start_hip[3],
                 double start_heading, const double end_hip[3], double end_heading);

/* ---- reports (train_report.c) ------------------------------------------------ */

/* NAME.train.csv: "epoch,stage,train_loss,val_loss,time_s" with stage
 * "ae" or "connector", one row per log row (empty train_loss for the
 * connector's epoch 0), time since the start of training. */
int nn_write_train_csv(const char *path, const nn_train_log *log, pnb_err *err);

/* NAME.loss.svg: one panel per stage trained, train and validation loss
 * against the epoch on a log scale, the connector's Hermite baseline
 * dashed, the restored best epoch marked. */
int nn_write_loss_svg(const char *path, const nn_train_log *log, pnb_err *err);

/* NAME.filters.svg: heat maps of the n_show filters of w0 (m, C, K) with
 * the largest L2 norm, each K frames across by C feature channels down,
 * on one colour scale symmetric about 0, with the share of near-zero
 * weights, |w| < rel_threshold * max|w|, printed under them (and into
 * *near_zero, may be NULL). */
int nn_write_filters_svg(const char *path, const float *w0, int m, int C, int K, int n_show,
                         double rel_threshold, double *near_zero, pnb_err *err);

/* Share of the n weights with |w| < rel_threshold * max|w|. */
double nn_near_zero_share(const float *w, size_t n, double rel_threshold);

#endif
