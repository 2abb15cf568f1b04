/* The motion autoencoder (paper eq. 1-3; Kato, Manabe and Yata, after
 * Holden, Saito and Komura 2016): one temporal convolution and its tied
 * transpose, whose filter bank W0 becomes the connector's first layer and
 * stays in every model file as trained (DESIGN §5.1).
 *
 *   encoder  H = ReLU(X * W0 + b0)          X (B, 64, T), H (B, m, T)
 *   decoder  Y = (H - b0) *^T W0             the transposed convolution
 *                                            with the SAME W0 (tied)
 *   loss     L = mean((X - Y)^2) + alpha * mean(|W0|)
 *
 * Both terms are per-element means: the reconstruction over the B*64*T
 * elements, the L1 over the m*64*w0 filter weights, so alpha keeps its
 * meaning when m, w0, B or T change (a sum-L1 would outweigh the mean
 * error by a factor of m*64*w0 / (B*64*T)).  The penalty covers W0 only,
 * not b0.  Convolutions use 'same' zero padding, stride 1, no pooling.
 * There is no separate decoder bias: X is standardised to zero mean per
 * channel, so the decoder has no offset to learn.  During training the
 * input is passed through inverted dropout (each element zeroed with
 * probability p and the rest scaled by 1/(1-p)) and the clean X is the
 * target, which makes it a denoising autoencoder as in Holden's.
 *
 * Memory: nn_ae_create allocates everything, parameters and all
 * activations and scratch for up to max_batch windows of max_frames
 * frames, in two blocks; training and evaluation then never allocate.
 * An nn_ae is not thread-safe: one thread uses it at a time.
 */
#ifndef PNB_MODEL_AUTOENCODER_H
#define PNB_MODEL_AUTOENCODER_H

#include <stdint.h>

#include "model/nn.h"
#include "model/window.h"

typedef struct nn_ae_config {
    int m;            /* filters (code channels), default 256 */
    int w0;           /* filter width in frames, default 25 (odd: centred) */
    int max_batch;    /* buffer capacity in windows, default 16 */
    int max_frames;   /* buffer capacity in frames per window, default 64 */
    float dropout;    /* input dropout probability in training, default 0.25 */
    float alpha;      /* weight of mean(|W0|) in the loss, default 0.01 */
    nn_adam adam;     /* optimiser, default nn_adam_defaults() */
} nn_ae_config;

/* The defaults above. */
nn_ae_config nn_ae_defaults(void);

typedef struct nn_ae {
    nn_ae_config cfg;
    nn_params p;      /* tensors "ae.w0" (m, 64, w0) and "ae.b0" (m) */
    float *w0, *b0;   /* views into p.params */
    float *gw0, *gb0; /* views into p.grads */
    /* Activations of the last forward, each sized for max_batch x
     * max_frames and used as (B, C, T) for the current B and T. */
    float *x;         /* (B, 64, T) standardised input, the target */
    float *drop;      /* (B, 64, T) dropout mask of the current step */
    float *xd;        /* (B, 64, T) input after dropout */
    float *h;         /* (B, m, T) code, after ReLU */
    float *hb;        /* (B, m, T) h - b0, the decoder's input */
    float *y;         /* (B, 64, T) reconstruction */
    float *dy;        /* (B, 64, T) gradient scratch */
    float *dh;        /* (B, m, T) gradient scratch */
    float *work;      /* conv scratch, nn_conv1d_work_floats(max) floats */
    float *mem;       /* the one block behind all the above, owned */
    nn_rng rng;       /* dropout stream, seeded by nn_ae_init */
    float loss;       /* last forward: loss_rec + loss_l1 */
    float loss_rec;   /* last forward: mean squared reconstruction error */
    float loss_l1;    /* last forward: alpha * mean(|W0|) */
} nn_ae;

/* Checks cfg and allocates ae's parameters, gradients, Adam moments,
 * activations and scratch; weights are zero until nn_ae_init or a load.
 * Returns 0, or -1 (ae left empty, nothing to free).  Free with
 * nn_ae_free. */
int nn_ae_create(nn_ae *ae, const nn_ae_config *cfg, pnb_err *err);
/* Frees everything ae holds; ae may be created again.  Safe on a zeroed or
 * freed nn_ae. */
void nn_ae_free(nn_ae *ae);
/* Number of trainable floats (m*64*w0 + m). */
size_t nn_ae_param_count(const nn_ae_config *cfg);

/* Draws the weights like PyTorch's Conv1d default, uniform in
 * +-1/sqrt(64*w0) for W0 and b0, seeds the dropout stream, and resets
 * Adam (moments and step count). */
void nn_ae_init(nn_ae *ae, uint64_t seed);

/* Copies B windows into ae->x: win[b] points at T frames (T, 64),
 * frame-major and standardised, caller owned (e.g. pointers into
 * sequences).  Returns -1 when B or T is outside [1, max]. */
int nn_ae_set_input(nn_ae *ae, const float *const *win, int B, int T, pnb_err *err);

/* Draws a fresh dropout mask for (B, 64, T) into ae->drop. */
void nn_ae_draw_dropout(nn_ae *ae, int B, int T);

/* Forward over ae->x (B, 64, T); with train != 0 the input is first
 * multiplied by ae->drop.  Fills the activations and the loss fields and
 * returns ae->loss.  B and T must be within the capacity. */
float nn_ae_forward(nn_ae *ae, int B, int T, int train);

/* Backward of the last forward (same B, T and train flag): ACCUMULATES
 * the loss gradient into ae->p.grads (zero them first). */
void nn_ae_backward(nn_ae *ae, int B, int T, int train);

/* One training step on B windows (as nn_ae_set_input): zero gradients,
 * new dropout mask, forward, backward, one Adam step.  No allocation.
 * *loss (may be NULL) gets the step's training loss, before the update. */
int nn_ae_train_step(nn_ae *ae, const float *const *win, int B, int T, float *loss,
                     pnb_err *err);

/* Validation: the reconstruction error mean((X - Y)^2) of B windows with no
 * dropout and no update, into *loss_rec.  Returns 0 or -1 (bad shape). */
int nn_ae_eval(nn_ae *ae, const float *const *win, int B, int T, float *loss_rec,
               pnb_err *err);

/* Encodes one sequence feat (T, 64) (standardised, frame-major) into h
 * (m, T), channel-major, caller owned: H = ReLU(X * W0 + b0), the filter
 * responses the kata detector compares.  T <= max_frames. */
int nn_ae_encode(nn_ae *ae, const float *feat, int T, float *h, pnb_err *err);

#endif
