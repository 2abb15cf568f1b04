/* The network core: layers over raw float arrays, in the style of llm.c.
 *
 * Every layer is a pair nn_xxx_forward / nn_xxx_backward over plain
 * float pointers and shape integers; there is no tensor object.  Shapes
 * are given in comments on every pointer.  Activations are (B, C, T):
 * batch, channels, time, row-major, so x[(b*C + c)*T + t].  Convolution
 * weights are (OC, C, K): w[(o*C + c)*K + k], the PyTorch Conv1d layout.
 *
 * Conventions shared by every function below:
 * - Backward functions ACCUMULATE into their gradient outputs (+=), so
 *   the caller zeroes gradients once per step (nn_params_zero_grad) and
 *   a tensor used twice (tied weights) simply receives both parts.
 * - Any gradient output may be NULL when it is not wanted; the work for
 *   it is then skipped.
 * - Layer functions never allocate and never fail: the caller passes
 *   correctly sized arrays and, for convolutions, a scratch buffer of
 *   nn_conv1d_work_floats() floats (see nn_workspace).
 * - Results are deterministic: same inputs and same OpenBLAS thread count
 *   give bit-identical outputs.  The C loops here run on one thread in a
 *   fixed order, and OpenBLAS's sgemm splits the output among threads,
 *   never the inner sum.
 */
#ifndef PNB_MODEL_NN_H
#define PNB_MODEL_NN_H

#include <stddef.h>
#include <stdint.h>

#include "src/base/common.h"

/* ---- threads --------------------------------------------------------- */

/* Sets the number of OpenBLAS threads (n >= 1) for all later GEMMs. */
void nn_set_threads(int n);
/* Returns the number of OpenBLAS threads in use. */
int nn_get_threads(void);

/* ---- deterministic random numbers ------------------------------------ */

/* xoshiro128+ state, seeded through splitmix64.  Plain value: copy it to
 * replay a sequence.  Owned by the caller, nothing to free. */
typedef struct nn_rng {
    uint32_t s[4];
} nn_rng;

/* Seeds the generator; every seed (0 included) gives a valid state. */
void nn_rng_seed(nn_rng *rng, uint64_t seed);
/* Next 32 random bits. */
uint32_t nn_rng_u32(nn_rng *rng);
/* Uniform float in [0, 1), 24 bits of resolution. */
float nn_rng_uniform(nn_rng *rng);
/* Standard normal float (Box-Muller over two uniforms). */
float nn_rng_normal(nn_rng *rng);
/* Fills x (n) with uniform values in [-bound, bound). */
void nn_fill_uniform(float *x, size_t n, float bound, nn_rng *rng);

/* ---- convolution ------------------------------------------------------- */

/* 'same' zero padding with dilation d and kernel width K: the total
 * padding is d*(K-1); the left side gets floor(d*(K-1)/2) and the right
 * side the rest, which is what PyTorch's padding='same' does.  So output
 * time t sees input times t - left + k*d for k = 0..K-1; when d*(K-1) is
 * odd (even K, odd d) the window reaches one step further into the future
 * than into the past. */
int nn_conv1d_pad_left(int K, int dilation);

/* Floats of scratch memory the conv functions below need for these shapes
 * (the im2col matrix (C*K, B*T) plus a (OC, B*T) transpose buffer). */
size_t nn_conv1d_work_floats(int B, int C, int T, int OC, int K);

/* out = conv1d(in, w) + bias, stride 1, 'same' padding, cross-correlation
 * like PyTorch.  work: nn_conv1d_work_floats() floats, clobbered. */
void nn_conv1d_forward(float *out,         /* (B, OC, T) */
                       const float *in,    /* (B, C, T) */
                       const float *w,     /* (OC, C, K) */
                       const float *bias,  /* (OC) or NULL */
                       int B, int C, int T, int OC, int K, int dilation,
                       float *work);

/* Gradients of nn_conv1d_forward, accumulated (+=) into din, dw, dbias
 * (each may be NULL).  in and w are the forward's inputs. */
void nn_conv1d_backward(float *din,        /* (B, C, T) or NULL */
                        float *dw,         /* (OC, C, K) or NULL */
                        float *dbias,      /* (OC) or NULL */
                        const float *dout, /* (B, OC, T) */
                        const float *in,   /* (B, C, T) */
                        const float *w,    /* (OC, C, K) */
                        int B, int C, int T, int OC, int K, int dilation,
                        float *work);

/* Transposed convolution with the SAME weight layout as the conv, for a
 * tied decoder: out = conv1d_forward^T(in) + bias, exactly the adjoint of
 * nn_conv1d_forward without bias, so <conv(x), y> = <x, convT(y)>.  It
 * maps OC channels back to C.  Equals PyTorch's conv_transpose1d(in, w,
 * dilation=d) cropped to [left, left + T) with left = nn_conv1d_pad_left.
 * work: nn_conv1d_work_floats(B, C, T, OC, K) floats, clobbered. */
void nn_conv1d_transpose_forward(float *out,        /* (B, C, T) */
                                 const float *in,   /* (B, OC, T) */
                                 const float *w,    /* (OC, C, K) */
                                 const float *bias, /* (C) or NULL */
                                 int B, int C, int T, int OC, int K,
                                 int dilation, float *work);

/* Gradients of nn_conv1d_transpose_forward, accumulated (+=) into din, dw,
 * dbias (each may be NULL).  in and w are the forward's inputs. */
void nn_conv1d_transpose_backward(float *din,        /* (B, OC, T) or NULL */
                                  float *dw,         /* (OC, C, K) or NULL */
                                  float *dbias,      /* (C) or NULL */
                                  const float *dout, /* (B, C, T) */
                                  const float *in,   /* (B, OC, T) */
                                  const float *w,    /* (OC, C, K) */
                                  int B, int C, int T, int OC, int K,
                                  int dilation, float *work);

/* ---- elementwise layers ------------------------------------------------ */

/* out = max(in, 0); out may equal in (in place). */
void nn_relu_forward(float *out, const float *in, size_t n); /* (n), (n) */
/* din += dout where out > 0.  Uses the forward's OUTPUT, so it also works
 * after an in-place forward; the subgradient at 0 is 0. */
void nn_relu_backward(float *din, const float *dout, const float *out,
                      size_t n); /* (n) each */

/* Draws an inverted-dropout mask: each element is 0 with probability p,
 * else 1/(1-p), so the expectation is unchanged.  p in [0, 1). */
void nn_dropout_mask(float *mask, size_t n, float p, nn_rng *rng); /* (n) */
/* out = in * mask; out may equal in. */
void nn_dropout_forward(float *out, const float *in, const float *mask,
                        size_t n); /* (n) each */
/* din += dout * mask. */
void nn_dropout_backward(float *din, const float *dout, const float *mask,
                         size_t n); /* (n) each */

/* L1 penalty alpha * sum |x|, summed in double. */
float nn_l1_forward(const float *x, size_t n, float alpha); /* (n) */
/* dx += alpha * sign(x), with sign(0) = 0. */
void nn_l1_backward(float *dx, const float *x, size_t n, float alpha);

/* Mean squared error sum_i wt_i (pred_i - target_i)^2 / sum_i wt_i, summed
 * in double; wt (n) is an optional per-element weight (NULL = all ones,
 * i.e. the plain mean over n; a 0/1 mask restricts the loss to a gap).
 * Returns 0 when the weights sum to 0. */
float nn_mse_forward(const float *pred, const float *target,
                     const float *wt, size_t n); /* (n) each */
/* dpred += dloss * d(loss)/d(pred): 2 wt_i (pred_i - target_i) / sum wt. */
void nn_mse_backward(float *dpred, const float *pred, const float *target,
                     const float *wt, size_t n, float dloss);

/* ---- optimiser ---------------------------------------------------------- */

typedef struct nn_adam {
    float lr;           /* step size, e.g. 1e-3 */
    float beta1, beta2; /* moment decays, e.g. 0.9, 0.999 */
    float eps;          /* e.g. 1e-8 */
    float weight_decay; /* decoupled (AdamW) decay per step, 0 = plain Adam */
} nn_adam;

/* Default hyper-parameters: lr 1e-3, betas 0.9 / 0.999, eps 1e-8, decay 0. */
nn_adam nn_adam_defaults(void);

/* One Adam step with bias correction over a flat block, t = 1, 2, ...
 * (the step number after this update).  m and v are updated in place;
 * p -= lr * (mhat / (sqrt(vhat) + eps) + weight_decay * p). */
void nn_adam_step(float *p,       /* (n) parameters */
                  const float *g, /* (n) gradients */
                  float *m,       /* (n) first moments */
                  float *v,       /* (n) second moments */
                  size_t n, const nn_adam *cfg, long t);

/* ---- the parameter block ------------------------------------------------ */

#define NN_PARAMS_MAX 64
#define NN_NAME_MAX 48
#define NN_MAX_DIMS 4

typedef struct nn_tensor {
    char name[NN_NAME_MAX];  /* unique within the block */
    int ndim;                /* 1..NN_MAX_DIMS */
    int shape[NN_MAX_DIMS];  /* unused trailing dims are 1 */
    size_t offset;           /* in floats from the start of the block */
    size_t size;             /* product of the shape */
} nn_tensor;

/* All trainable tensors in one contiguous block; grads, m and v are three
 * more blocks with the same layout, so Adam is one loop and zeroing the
 * gradients one memset.  Register every tensor, then allocate once. */
typedef struct nn_params {
    int count;
    nn_tensor t[NN_PARAMS_MAX];
    size_t total;  /* floats per block */
    float *params; /* (total), owned; NULL before nn_params_alloc */
    float *grads;  /* (total), owned; NULL for an inference-only block */
    float *m;      /* (total), owned, Adam first moments; NULL likewise */
    float *v;      /* (total), owned, Adam second moments; NULL likewise */
    long step;     /* Adam steps taken */
} nn_params;

/* Empties p (no memory held). */
void nn_params_init(nn_params *p);
/* Registers a tensor of the given shape; returns its index (>= 0) or -1
 * on a duplicate name, bad shape, full table or an already allocated
 * block. */
int nn_params_add(nn_params *p, const char *name, int ndim, const int *shape,
                  pnb_err *err);
/* Allocates the four blocks (64-byte aligned), all zeroed.  Returns 0 or
 * -1.  Free with nn_params_free. */
int nn_params_alloc(nn_params *p, pnb_err *err);
/* As nn_params_alloc, the parameter block alone (zeroed): grads, m and v
 * stay NULL, so the block can run forward but never train (a quarter of
 * the memory).  Free with nn_params_free. */
int nn_params_alloc_infer(nn_params *p, pnb_err *err);
/* Frees the blocks and empties p; safe on an initialised, unallocated p. */
void nn_params_free(nn_params *p);
/* Index of the tensor named name, or -1. */
int nn_params_find(const nn_params *p, const char *name);
/* Views into the blocks for tensor i; pointers owned by p. */
float *nn_params_get(const nn_params *p, int i);
float *nn_params_grad(const nn_params *p, int i);
/* Zeroes all gradients (one memset). */
void nn_params_zero_grad(nn_params *p);
/* One Adam step over the whole block; increments p->step. */
void nn_params_adam(nn_params *p, const nn_adam *cfg);

/* ---- scratch memory ----------------------------------------------------- */

/* A growable scratch buffer: reserve the largest size once, then reuse it
 * every step with no further allocation.  Owned by the caller; start from
 * a zeroed struct (nn_workspace ws = {0}). */
typedef struct nn_workspace {
    float *buf;   /* (cap), 64-byte aligned, owned */
    size_t cap;   /* floats */
} nn_workspace;

/* Makes ws hold at least n floats and returns the buffer, or NULL on
 * allocation failure (ws unchanged).  Never shrinks; only reallocates when
 * n exceeds the capacity; the contents are not kept across a grow. */
float *nn_workspace_reserve(nn_workspace *ws, size_t n, pnb_err *err);
/* Frees the buffer; ws may be reused after. */
void nn_workspace_free(nn_workspace *ws);

#endif
