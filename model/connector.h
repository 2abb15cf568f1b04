/* The connector (paper eq. 4-5, DESIGN §5.2 "Default shape"): a fully
 * convolutional network that fills the gap between X1 (the last ctx frames
 * before a switch) and X2 (the first ctx frames after it).
 *
 * Canvas.  One window is laid out on T = 2*ctx + nz frames: X1, a gap of nz
 * frames, X2.  The 64 feature channels hold X1 and X2 with the gap filled
 * by cubic Hermite interpolation (nn_hermite_fill, model/window.h); a 65th
 * channel, the mask, is 1 in the gap and 0 on the context.
 *
 * Network, on (B, C, T) activations:
 *   l0   A0 = ReLU(X * W0 + M * Wm + b0)   X (B, 64, T), M (B, 1, T) (or
 *                                          (B, 5, T) with the root hint),
 *        W0 (m, 64, w0) and b0 (m) are the autoencoder's encoder (kept
 *        fixed by default, see freeze_first), Wm (m, 1 or 5, w0) starts at 0,
 *        so l0 starts as the autoencoder's H;
 *   l1.. Ai = ReLU(A(i-1) * Wi + bi)       hidden widths, kernels and
 *                                          dilations from the config;
 *   out  R  = A(last) * Wo + bo            linear, to 64 channels;
 *   Z    = X + M .* R                      the residual over the Hermite
 *                                          fill, in the gap only; the
 *                                          context frames pass through.
 * Loss: sum over every gap frame of the batch of w_ch (Z - T)^2, divided by
 * sum_ch w_ch * sum_b nz_b: the mean squared error per gap element, in
 * standardised units (nn_mse with the mask times w_ch as weight), with
 * channel weights w from nn_connector_set_loss_weights (all 1 unless set;
 * the train command's default, --loss positions, weighs the joint channels
 * by their variance, nn_connector_position_weights).  Context frames carry
 * no loss.
 * The output layer starts at zero, so an untrained connector returns the
 * Hermite curve exactly and training starts from the baseline.
 *
 * Batches may mix gap lengths.  Window b occupies canvas frames [0, T_b)
 * with T_b = 2*ctx + nz_b; the batch canvas is T = max T_b long and every
 * activation is zeroed on frames [T_b, T) after each ReLU.  That is what
 * 'same' zero padding would see at the window's own end, so each window's
 * output equals a run on its own canvas, and the padded frames carry zero
 * loss weight.
 *
 * Why this shape.  The receptive field of out is +-(12 + 4 + 8 + 1) = 25
 * frames, so the middle of a 30-frame gap sees both contexts.  l0 costs
 * 60% of the FLOPs (m*65*w0 per frame); two 128-wide hidden layers keep
 * one 30-frame-gap inference near 1 ms on one thread, well inside the 2 ms
 * budget, where 256-wide ones measured 1.9 ms.  Frozen or fine-tuned l0,
 * measured on the Bandai-Namco clips (123 train / 32 validation clips,
 * 256 fixed validation windows with gaps 4..30, an autoencoder of 2000
 * steps, 5000 connector steps at batch 16, Adam 1e-3, one seed), gap mse
 * in standardised units: Hermite 0.514, fine-tuned 0.195, frozen 0.156;
 * after 1500 steps a randomly initialised fine-tuned l0 reached 0.277
 * against 0.233 (fine-tuned) and 0.195 (frozen) from the autoencoder.  So
 * the filter bank helps, and keeping it fixed helps more (Adam at the full
 * rate drifts the 410k filter weights), and a frozen step skips l0's
 * weight gradient (about 30% of a step).  Frozen is the default.  At a
 * tenth of the rate (first_lr_scale, pnbridge train --l0-lr 0.1) and a
 * full run, fine-tuning wins on the validation loss (the root hint, seed
 * 4, EMA: 0.0669 against 0.0758 frozen, model 0.5), and in `pnbridge
 * eval` at gap 30 (3.33 against 3.50 cm), not at gap 15 (1.55 against
 * 1.54); model/README.md has the figures and where the shipped model
 * uses it.
 *
 * The parameter block also carries the autoencoder's filter bank as
 * trained, "ae.w0" and "ae.b0", which the connector never changes: the
 * model file gives the autoencoder back (nn_ae_from_connector, DESIGN §5.1).
 * Adam runs over the block from l0 on (or from l0.wm on when the first
 * layer is frozen), so frozen tensors stay bit-identical.
 *
 * Use, for the train command (all functions below and in window.h,
 * autoencoder.h, checkpoint.h):
 *   nn_stats_add over the training sequences, nn_stats_finish, then
 *   nn_standardise every sequence (train and validation);
 *   nn_ae_create / nn_ae_init; per step B x nn_window_pick (T frames) and
 *   nn_ae_train_step; nn_ae_eval on fixed validation windows;
 *   nn_connector_create / nn_connector_from_ae; per step
 *   nn_sample_connector_batch and nn_connector_train_step;
 *   nn_connector_eval on validation batches drawn once from a fixed seed
 *   (it also returns the Hermite baseline's loss);
 *   nn_sidecar_* (stats, joint map, data, metrics, argv) and
 *   nn_model_save.
 * and at run time: nn_model_load(path, 1, ...), nn_standardise copies of
 * X1 and X2 with the sidecar's mean and std, nn_connector_infer (or, when
 * nn_connector_needs_root, nn_connector_infer_pinned or _batch with the
 * root target), nn_unstandardise Z.
 *
 * Root pinning (cfg.pin_root).  The features are body-relative: X1 and X2
 * alone do not say how far the performer travels or turns over the gap,
 * and a root integrated from the net's velocities drifts.  With pin_root,
 * the Hermite fill's hip velocities and yaw rates in the gap (channels
 * 0..3) are corrected by equal shares per frame, in raw units, so that
 * integrating them from X1's last frame reaches X2's first hip and heading
 * (nn_pin_root's rule, on the gap frames only: X2's own frames are kept).
 * The net then sees the trajectory it must join and learns a residual over
 * it.  The target is where X2's first frame is relative to X1's last, in
 * X1's heading frame and leg lengths, and the heading change: in training
 * it comes from the true gap (nn_connector_root_target), at run time from
 * the positions (model/infer.c).  It needs the standardisation of those
 * channels (nn_connector_set_stats).
 *
 * Root hint (cfg.root_hint).  The same target, given to the net instead of
 * folded into the canvas: the plain Hermite canvas, and four more input
 * channels beside the mask, on the gap frames only, holding the root's
 * mean velocity from X1's last frame to X2's first, target / (nz + 1) (x,
 * y, z in X1's heading frame, the heading wrapped to +-pi), standardised
 * as the root channels are.  l0's mask filters Wm grow to (m, 5, w0),
 * starting at 0, so a new hint connector starts as the Hermite fill too.
 * Without it, the runtime's pin (model/infer.h, step 4) moves each view's
 * hip by 8 cm on average at the end of a 15-frame gap and 20 cm at 30
 * (model 0.4, which has no hint, on the Bandai-Namco validation clips):
 * the net guesses how far the performer goes, and the pin bends its guess.
 * (A first form held the miss of the Hermite canvas's own root instead;
 * its heavy tail, up to 14 standard deviations where the feature cubic
 * overshoots, slowed training.)
 *
 * Root drift loss (cfg.root_loss = lambda > 0, training only).  An error
 * in the root channels (hip velocity, yaw rate) accumulates over the gap
 * when they are integrated, and the mse sees it frame by frame, at 4 / 64
 * of its weight.  The extra term is, per window and root channel c, the
 * running sum E_k of (Z - T) over the gap frames up to k, standardised:
 *   lambda * sum_b sum_c<4 sum_k E_bck^2 / (4 sum_b nz_b^2),
 * so a steady bias d per frame costs about lambda nz d^2 / 3 against the
 * mse's d^2 / 16.  Its gradient for gap frame t is the sum of E_k over
 * k >= t.  The validation loss stays the mse, comparable with Hermite's.
 * With cfg.root_loss_pinned the running sum is taken as the runtime leaves
 * it after pinning: E'_k = E_k - S_k D, D the whole gap's sum and S_k =
 * S((k + 1) / (nz + 1)) the smoothstep share the pin has handed out by
 * then, so a drift the pin removes costs nothing and only the path's
 * shape between the ends is penalised; the gradient for frame t is then
 * sum_{k >= t} E'_k - sum_k S_k E'_k.
 *
 * Memory: nn_connector_create allocates all parameters, activations and
 * scratch for max_batch windows of 2*ctx + max_gap frames; training,
 * evaluation and inference never allocate after it.  Not thread-safe: one
 * thread at a time (the daemon keeps one per worker).
 */
#ifndef PNB_MODEL_CONNECTOR_H
#define PNB_MODEL_CONNECTOR_H

#include <stdint.h>

#include "model/autoencoder.h"
#include "model/nn.h"
#include "model/window.h"

#define NN_CONN_MAX_HIDDEN 6
/* Input channels of the root hint (cfg.root_hint): x, y, z, heading. */
#define NN_CONN_HINTS 4
#define NN_CONN_MAX_BATCH 256
/* l0, the hidden layers and out */
#define NN_CONN_MAX_LAYERS (NN_CONN_MAX_HIDDEN + 2)

typedef struct nn_conn_config {
    int m, w0;            /* first layer, the autoencoder's: 256, 25 */
    int n_hidden;         /* ReLU conv layers after l0: 2 */
    int hidden_width[NN_CONN_MAX_HIDDEN];    /* 128, 128 */
    int hidden_kernel[NN_CONN_MAX_HIDDEN];   /* 5, 5 */
    int hidden_dilation[NN_CONN_MAX_HIDDEN]; /* 2, 4 */
    int out_kernel, out_dilation;            /* 3, 1 */
    int context;          /* n/2, frames of X1 and of X2: 10 */
    int min_gap, max_gap; /* trained gap range in frames: 4, 30 */
    int rate;             /* model frames per second: 30 */
    int max_batch;        /* buffer capacity in windows: 16 */
    int freeze_first;     /* 1 (default): W0, b0 of l0 stay as initialised
                             (Wm still trains); 0: fine-tuned with the
                             same Adam settings (at first_lr_scale times
                             the rate).  Frozen measured better at the full
                             rate on real motion (see the comment at the
                             top) */
    float first_lr_scale; /* training only, with freeze_first 0: W0 and b0
                             train at this times Adam's rate (1 by default) */
    float root_loss;      /* training only: weight of the root drift term (see
                             "Root drift loss" above); 0: the mse alone */
    int root_loss_pinned; /* training only: 1: the drift term is taken after
                             the runtime's smoothstep pin (see above) */
    float rel_eps;        /* training only: > 0 weighs each window's loss by
                             1 / (h + rel_eps), h its Hermite fill's loss,
                             so the mean is of errors relative to the
                             baseline and slow windows count as much as
                             fast ones (pnbridge train --rel-loss); 0: off */
    int pin_root;         /* 1: the canvas's gap carries where the root must go
                             (see "Root pinning" above); 0 (the default here,
                             and every model from before it): plain Hermite */
    int root_hint;        /* 1: four more input channels tell the net where the
                             root must go (see "Root hint" above); 0 here and
                             in every model from before it, 1 by default in
                             pnbridge train (model 0.5 was the first) */
    int trained_reversed; /* 1: the training data held every copy played
                             backwards too (pnbridge train --reverse), so the
                             runtime averages over the reversed window as
                             well (nn_runtime_set_reverse); 0 in every model
                             from before it.  The network does not use it */
    nn_adam adam;         /* default nn_adam_defaults() */
} nn_conn_config;

/* The defaults in the comments above. */
nn_conn_config nn_conn_defaults(void);
/* Channels of l0's mask input: the mask, and the hints with root_hint. */
int nn_conn_mask_channels(const nn_conn_config *cfg);

/* One convolution of the stack, index 0 = l0, n_hidden + 1 = out. */
typedef struct nn_conn_layer {
    int cin, cout, K, dil;
    int iw, ib;           /* tensor indices of weight (cout, cin, K) and bias */
    float *a;             /* (B, cout, T) output; for ReLU layers after it */
} nn_conn_layer;

typedef struct nn_connector {
    nn_conn_config cfg;
    nn_params p;          /* "ae.w0", "ae.b0", "l0.w", "l0.b", "l0.wm",
                             "l1.w", "l1.b", ..., "out.w", "out.b" */
    int n_layers;         /* n_hidden + 2 */
    nn_conn_layer L[NN_CONN_MAX_LAYERS];
    int iwm;              /* tensor index of l0.wm (m, 1, w0) */
    size_t adam_from;     /* first float of the block Adam updates */
    int max_frames;       /* 2*context + max_gap */
    /* The current batch, set by nn_connector_set_batch. */
    int B, T;             /* windows, canvas frames */
    int len[NN_CONN_MAX_BATCH]; /* per window: T_b = 2*ctx + nz_b */
    int gap[NN_CONN_MAX_BATCH]; /* per window: nz_b */
    float *x;             /* (B, 64, T) canvas: context + Hermite gap */
    float *mk;            /* (B, 1, T) gap mask; (B, 5, T) with the root
                             hint, rows 1..4 the hint channels */
    float *tgt;           /* (B, 64, T) true frames */
    float *wt;            /* (B, 64, T) loss weight: the mask per channel */
    float *pred;          /* (B, 64, T) Z = x + mk .* out */
    float *tmp;           /* (B, m, T) mask conv output */
    float *d0, *d1;       /* (B, max width, T) gradient ping-pong; the
                             backward starts with dZ in d0 */
    float *work;          /* conv scratch */
    float *pin;           /* (4, max_frames) root pinning scratch */
    float *mem;           /* the one block behind the buffers, owned */
    float loss;           /* last forward: mse over the gap */
    float drift;          /* last forward: the root drift term (0 when off) */
    /* Root pinning: the standardisation of the four root channels. */
    float rmean[4], rstd[4];
    int stats_set;
    /* Training only: the loss weight of each feature channel (all 1 after
     * create; nn_connector_set_loss_weights). */
    float chw[NN_FEAT];
} nn_connector;

/* Checks cfg and allocates everything; weights are zero until
 * nn_connector_init / nn_connector_from_ae or a checkpoint load.  Returns
 * 0, or -1 (c left empty).  Free with nn_connector_free. */
int nn_connector_create(nn_connector *c, const nn_conn_config *cfg, pnb_err *err);
/* As nn_connector_create without the gradients and Adam's moments (three
 * parameter blocks less): the connector runs forward, infers and
 * evaluates, and nn_connector_train_step refuses it.  What the model
 * loaders make. */
int nn_connector_create_infer(nn_connector *c, const nn_conn_config *cfg, pnb_err *err);
/* Frees everything c holds; safe on a zeroed or freed connector. */
void nn_connector_free(nn_connector *c);
/* Floats in the parameter block (all tensors, ae.* included). */
size_t nn_connector_param_count(const nn_connector *c);
/* Multiply-adds x 2 of one forward over B canvases of T frames (the
 * benchmark's FLOP count; backward is about twice that). */
double nn_connector_flops(const nn_conn_config *cfg, int B, int T);

/* Seeded init of every layer: l0 like nn_ae_init (and ae.* = l0), hidden
 * layers He-uniform +-sqrt(6 / fan_in) with zero bias, l0.wm and out at 0.
 * Resets Adam. */
void nn_connector_init(nn_connector *c, uint64_t seed);
/* As nn_connector_init, then W0 and b0 from a trained autoencoder (into
 * both ae.* and l0); ae's m and w0 must match.  Returns 0 or -1. */
int nn_connector_from_ae(nn_connector *c, const nn_ae *ae, uint64_t seed, pnb_err *err);

/* Creates *ae (free with nn_ae_free) holding the connector's "ae.w0" and
 * "ae.b0", the autoencoder as trained, with buffers for one window of up
 * to max_frames frames: the kata detector's encoder from a model file.
 * Returns 0 or -1. */
int nn_ae_from_connector(nn_ae *ae, const nn_connector *c, int max_frames, pnb_err *err);

/* Lays out a batch: win[b] points at 2*ctx + nz[b] real frames (T_b, 64),
 * frame-major, standardised, caller owned; the middle nz[b] frames are the
 * target.  1 <= nz[b] <= max_gap, 1 <= B <= max_batch. */
int nn_connector_set_batch(nn_connector *c, const float *const *win, const int *nz,
                           int B, pnb_err *err);
/* Forward over the current batch; fills pred and returns the gap loss. */
float nn_connector_forward(nn_connector *c);
/* Backward of the last forward: ACCUMULATES into c->p.grads. */
void nn_connector_backward(nn_connector *c);
/* One step: set_batch, zero grads, forward, backward, Adam.  *loss (may be
 * NULL) gets the loss before the update.  No allocation. */
int nn_connector_train_step(nn_connector *c, const float *const *win, const int *nz,
                            int B, float *loss, pnb_err *err);
/* Validation on a batch, no update: *loss the connector's gap mse, and
 * *hermite_loss (may be NULL) that of the plain Hermite fill. */
int nn_connector_eval(nn_connector *c, const float *const *win, const int *nz, int B,
                      float *loss, float *hermite_loss, pnb_err *err);

/* Inference on one window: x1 (ctx, 64) and x2 (ctx, 64) standardised,
 * frame-major; writes z (nz, 64), caller owned.  1 <= nz <= max_gap.
 * Runs on the OpenBLAS thread count of nn_set_threads (one thread: about
 * 1 ms for a 30-frame gap with the default shape, tests/bench). */
int nn_connector_infer(nn_connector *c, const float *x1, const float *x2, int nz,
                       float *z, pnb_err *err);
/* The same with the root target of a pinning connector: root = (x, y, z,
 * heading) of X2's first frame relative to X1's last, x/z in X1's heading
 * frame, in leg lengths, heading in radians.  NULL only when pin_root is
 * off. */
int nn_connector_infer_pinned(nn_connector *c, const float *x1, const float *x2, int nz,
                              const float root[4], float *z, pnb_err *err);

/* n windows at once (1 <= n <= max_batch), all with a gap of nz frames:
 * window b from x1[b] and x2[b] into z[b], as nn_connector_infer_pinned
 * (root may be NULL when pin_root is off, else root[b] each).  The
 * runtime's mirror averaging runs two windows this way; one pass over two
 * costs 1.8 times one window with the default shape (bench_model). */
int nn_connector_infer_batch(nn_connector *c, int n, const float *const *x1,
                             const float *const *x2, int nz, const float *const *root,
                             float *const *z, pnb_err *err);

/* 1 when the canvas needs the root target (pin_root or root_hint): then
 * set_batch computes it from the truth, and inference must be given it. */
int nn_connector_needs_root(const nn_connector *c);

/* The feature statistics (64 each, as nn_standardise takes them) a
 * connector that needs the root target (pin_root, root_hint) needs; only
 * the root's four are kept. */
void nn_connector_set_stats(nn_connector *c, const float *mean, const float *std);

/* Loss weights per feature channel (64, each >= 0, not all 0), for
 * training and validation: the gap mse weighs channel ch's squared error
 * by w[ch] (and still divides by the sum of the weights).  All 1 after
 * nn_connector_create; not stored in the model file. */
void nn_connector_set_loss_weights(nn_connector *c, const float *w);

/* Weights that make the gap mse that of the raw features, in leg lengths:
 * std[ch]^2 over the mean of std^2 of the 60 joint channels (4..63), for
 * the joint channels, and 1 for the four root channels, whose errors the
 * runtime's pinning mostly absorbs.  w (64) caller owned. */
void nn_connector_position_weights(const float *std, float *w);

/* The root target of a standardised window win (2 ctx + nz frames,
 * frame-major): its gap and X2's first frame integrated from X1's last.
 * Needs the statistics. */
void nn_connector_root_target(const nn_connector *c, const float *win, int nz, float root[4]);

#endif
