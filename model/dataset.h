/* Training and evaluation data: BVH clips turned into the feature sequences
 * the two networks learn from (DESIGN §4-5).
 *
 * Pipeline, per file: BVH (pnb_bvh_read) -> forward kinematics and the
 * joint map (pnb_jointmap_apply_motion: 21 model joints, cm, Y up) ->
 * resampling to the model rate (pnb_resample, Catmull-Rom) -> features
 * (pnb_features_from_positions: 64 per frame, lengths in leg lengths).
 * The leg length is measured once per file, on its first frame.
 *
 * Split.  The files are sorted by path (byte order); the file at sorted
 * index i is held out for validation when i % 5 == 4, every other file
 * trains.  So 174 files give 140 training and 34 validation files, and the
 * split depends on the set of files only, never on the order they were
 * given in or on the seed.
 *
 * Augmentation, training files only (validation files are used as
 * recorded, so validation measures real motion):
 * - speed: each file is also resampled as if played s times as fast, for
 *   every factor s in opts.speeds (input rate r*s -> model rate), so a
 *   factor 1.1 gives a 10% faster, shorter clip;
 * - mirror: every speed variant is also mirrored left/right
 *   (pnb_jointmap_mirror on the positions, before the features), so a
 *   right-handed slash also trains as a left-handed one.
 * With speeds {1, 0.9, 1.1} and mirroring each training file gives 6
 * sequences.
 *
 * Standardisation statistics (nn_stats, model/window.h) come from the
 * training sequences only, augmented ones included.
 *
 * Windows.  The autoencoder trains on random windows of a fixed length
 * (64 frames by default) anywhere in the training sequences; the connector
 * on random windows of ctx + nz + ctx frames with one gap length nz per
 * batch, uniform in [min_gap, max_gap] (4..30 at 30 fps, ctx 10).
 * Sequences shorter than a window are never picked.  Validation uses
 * fixed windows enumerated at a stride (nn_data_enum_windows), so its
 * losses are comparable from epoch to epoch and from run to run.
 */
#ifndef PNB_MODEL_DATASET_H
#define PNB_MODEL_DATASET_H

#include <stdint.h>

#include "model/nn.h"
#include "model/window.h"
#include "src/base/common.h"
#include "src/bvh/jointmap.h"

#define NN_SPLIT_MOD 5 /* file i (sorted) is validation when i % 5 == 4 */
#define NN_SPLIT_VAL 4
#define NN_DATA_MAX_SPEEDS 8

/* 1 when the file at sorted index i belongs to the validation split. */
int nn_data_is_val(int i);

/* A source of fewer than NN_SPLIT_MOD files (a studio's few long takes,
 * or one `pnbridge record` recording) is split by time instead: each file
 * is cut into a whole number of equal pieces of at least L seconds (one
 * piece when it is shorter), where L is a fifth of the files' total
 * length but at most NN_PIECE_MAX_S (so a long recording gives many
 * pieces), made smaller by tenths while the pieces number fewer than
 * five; piece i, counting through the files in order, validates when
 * nn_data_is_val(i).  L may not fall below NN_PIECE_MIN_S (a connector
 * window at 30 fps is 1.7 s).  train and eval's validation split cut the
 * same pieces; eval --split all takes the files whole. */
#define NN_PIECE_MAX_S 30.0
#define NN_PIECE_MIN_S 3.0

typedef struct nn_piece {
    int file;          /* index into the source's files */
    double t0, t1;     /* seconds from the file's first frame */
} nn_piece;

/* The pieces of n files of seconds[i] each, by the rule above, into *out
 * (*n_out of them, malloc'd, the caller's to free).  0, or -1 with one
 * line when the files make no five pieces of NN_PIECE_MIN_S. */
int nn_data_pieces(const double *seconds, int n, nn_piece **out, int *n_out, pnb_err *err);

/* Frames [*a, *b) of a recording at rate fps (T frames) that piece p covers. */
void nn_piece_frames(const nn_piece *p, double rate, int T, int *a, int *b);

/* ---- file lists ------------------------------------------------------------- */

/* Expands n paths (directories to every "*.bvh" file directly inside them,
 * other paths taken as files, which must exist) into one list sorted by
 * path.  A file listed twice, an empty directory or a missing path fails
 * with one line naming it.  *files (n_files) and its strings are owned by
 * the caller: free with nn_data_list_free. */
int nn_data_list(const char *const *paths, int n, char ***files, int *n_files, pnb_err *err);
/* Frees a list from nn_data_list. */
void nn_data_list_free(char **files, int n_files);

/* ---- sources ------------------------------------------------------------------ */

/* One source of clips: a directory or file with its own joint map, as
 * `--data PATH:MAP[:SPLIT]` gives it (pnbridge train and eval). */
#define NN_SOURCE_MAX 8
typedef struct nn_source {
    char path[4096];
    char map[256];  /* a map name or .json path (pnb_jointmap_find) */
    int split;      /* -1: the command's own, 0: validation split, 1: all */
} nn_source;

/* Parses one --data argument.  An argument that names an existing file or
 * directory is a plain path: returns 0 and leaves *src untouched (the
 * caller groups plain paths into one source with its --map).  Otherwise
 * PATH:MAP, or PATH:MAP:val / PATH:MAP:all when allow_split, split at the
 * last colons: returns 1 with *src filled (PATH need not exist yet; the
 * listing reports it).  An argument with no colon is returned as a plain
 * path (0).  -1 with one line for an empty PATH or MAP, a map name too
 * long, or a split suffix where none is allowed. */
int nn_source_parse(const char *arg, int allow_split, nn_source *src, pnb_err *err);

/* One --data argument of a command: a PATH:MAP source into src[*n_src]
 * (at most NN_SOURCE_MAX), or a plain path into plain[*n_plain] (the
 * caller sizes plain for every argument).  0, or -1 with one line. */
int nn_source_add(const char *arg, int allow_split, nn_source *src, int *n_src,
                  const char **plain, int *n_plain, pnb_err *err);

/* ---- clips ---------------------------------------------------------------- */

/* Reads one BVH file and maps it to model positions at its own rate:
 * *pos (T, 21, 3) cm, Y up, malloc'd and owned by the caller; *T frames,
 * *rate the file's true rate, *leg its leg length in cm (> 0).  map is
 * bound to the file's skeleton inside (a copy; map itself is unchanged). */
int nn_clip_read(const char *path, const pnb_jointmap *map, float **pos, int *T,
                 double *rate, double *leg, pnb_err *err);

/* One sequence of the dataset at the model rate. */
typedef struct nn_seq {
    int file;       /* index into nn_dataset.files */
    int source;     /* index into nn_dataset.src */
    int mirrored;   /* 1: mirrored left/right */
    int reversed;   /* 1: played backwards */
    float speed;    /* playback speed factor; 1 = as recorded */
    int T;          /* frames at the model rate */
    double leg;     /* leg length, cm */
    float *feat;    /* (T, 64), owned; raw until nn_dataset_standardise */
    float *pos;     /* (T, 21, 3) cm, owned; validation sequences with
                       keep_positions only, else NULL */
} nn_seq;

typedef struct nn_data_opts {
    double rate;                      /* model rate, fps (PNB_MODEL_RATE) */
    int mirror;                       /* 1: add mirrored training copies */
    int reverse;                      /* 1: add copies played backwards (of
                                         every speed and mirror copy) */
    int n_speeds;                     /* 1..NN_DATA_MAX_SPEEDS */
    float speeds[NN_DATA_MAX_SPEEDS]; /* speed factors in (0.25, 4) */
    int keep_positions;               /* 1: keep validation positions */
    double train_share;               /* (0, 1]: the share of the training files
                                         used, spread evenly over them in sorted
                                         order (the k-th is used when
                                         floor((k + 1) share) > floor(k share));
                                         the split is unchanged.  Default 1 */
    /* Called after each file (may be NULL): done of total files. */
    void (*progress)(void *ud, int done, int total, const char *path);
    void *progress_ud;
} nn_data_opts;

/* Defaults: 30 fps, mirroring on, speeds {1, 0.9, 1.1}, positions kept. */
nn_data_opts nn_data_defaults(void);

/* One source of a dataset: its files are ds->files[first_file ..
 * first_file + n_files), its sequences ds->train[first_train ..
 * first_train + n_train) and ds->val[first_val .. first_val + n_val). */
typedef struct nn_data_source {
    char name[4096];    /* the path it was given as */
    char map[256];      /* its joint map's name or path */
    int first_file, n_files;
    int first_train, n_train, first_val, n_val;
    int n_train_files, n_val_files; /* with pieces: the pieces */
    long train_frames, val_frames;
    int pieces;         /* the pieces it was split into; 0: split by files */
    double piece_s;     /* their mean length, seconds */
} nn_data_source;

/* A source to load: a sorted file list (nn_data_list) and its map. */
typedef struct nn_source_files {
    const char *name, *map_name;
    const char *const *files;
    int n;
    const pnb_jointmap *map;    /* unbound */
} nn_source_files;

typedef struct nn_dataset {
    int n_sources;
    nn_data_source src[NN_SOURCE_MAX + 1];
    int n_files, cap_files; /* files loaded so far, and of all sources */
    char **files;       /* sorted paths, owned */
    int *file_frames;   /* (n_files) frames as recorded */
    int n_train, n_val; /* sequences */
    nn_seq *train;      /* (n_train), owned */
    nn_seq *val;        /* (n_val), owned: one per validation file */
    int n_train_files, n_val_files;
    long train_frames, val_frames; /* frames at the model rate */
    /* Views for window sampling (model/window.h), owned: */
    const float **train_feat; int *train_len; /* (n_train) */
    const float **val_feat;   int *val_len;   /* (n_val) */
    int standardised;   /* 1 after nn_dataset_standardise */
    float mean[NN_FEAT], std[NN_FEAT];
} nn_dataset;

/* Loads every file of the sorted list files (n, from nn_data_list; copied)
 * through the pipeline with the unbound map, splits and augments it as
 * above.  Fails on the first bad file with its one-line message, or when
 * either split ends up empty.  On success free with nn_dataset_free; on
 * failure ds is left empty. */
int nn_dataset_load(nn_dataset *ds, const char *const *files, int n, const pnb_jointmap *map,
                    const nn_data_opts *opts, pnb_err *err);
/* The same for several sources, each split on its own (file i of a
 * source validates when nn_data_is_val(i)), their sequences one after the
 * other in source order.  Every source needs a training and a validation
 * file.  With several sources, training windows are drawn by
 * nn_data_mixed_conn_batch and nn_data_mixed_ae_batch. */
int nn_dataset_load_sources(nn_dataset *ds, const nn_source_files *src, int n_src,
                            const nn_data_opts *opts, pnb_err *err);
/* Frees everything ds owns; safe on a zeroed dataset. */
void nn_dataset_free(nn_dataset *ds);

/* Computes ds->mean and ds->std over the training sequences (std floored
 * at NN_STD_FLOOR). */
int nn_dataset_stats(nn_dataset *ds, pnb_err *err);
/* Standardises every sequence in place with mean and std (each (64));
 * they are copied into ds.  Once only. */
void nn_dataset_standardise(nn_dataset *ds, const float *mean, const float *std);

/* ---- windows ---------------------------------------------------------------- */

/* B autoencoder windows of T frames, uniform over all start frames of the
 * sequences (seq, len, n): win[b] points into seq.  -1 when none is long
 * enough. */
int nn_data_ae_batch(const float *const *seq, const int *len, int n, int T, int B,
                     const float **win, nn_rng *rng, pnb_err *err);

/* B connector windows sharing one gap length: *nz uniform in
 * [min_gap, max_gap], then win[b] a window of 2*ctx + *nz frames as above,
 * and nzs[b] = *nz for b < B.  -1 when no sequence is long enough. */
int nn_data_conn_batch(const float *const *seq, const int *len, int n, int ctx, int min_gap,
                       int max_gap, int B, const float **win, int *nzs, nn_rng *rng,
                       pnb_err *err);

/* The rule that mixes sources: each window of a batch draws its source
 * uniformly among the sources (so each gets an equal share of the
 * training windows, whatever its size), then its start uniformly over the
 * training frames of that source, as nn_data_conn_batch does over all.  A
 * source with no sequence long enough is redrawn.  With one source these
 * are nn_data_conn_batch and nn_data_ae_batch on the whole training set,
 * window for window. */
int nn_data_mixed_conn_batch(const nn_dataset *ds, int ctx, int min_gap, int max_gap, int B,
                             const float **win, int *nzs, nn_rng *rng, pnb_err *err);
int nn_data_mixed_ae_batch(const nn_dataset *ds, int T, int B, const float **win, nn_rng *rng,
                           pnb_err *err);

/* A fixed window list: window k starts at frame start[k] of sequence
 * seq[k] and has gap[k] (0 for autoencoder windows). */
typedef struct nn_winlist {
    int n;
    int *seq, *start, *gap; /* (n) each, owned */
} nn_winlist;

/* Enumerates windows over n sequences of lengths len: starts 0, stride,
 * 2*stride, ... of every sequence, each window ctx + gap + ctx frames long,
 * with the gap cycling through gaps[0..n_gaps) from one window to the next;
 * a window that does not fit its sequence is skipped.  For autoencoder
 * windows of T frames pass ctx 0 and gaps {T}.  Free with nn_winlist_free.
 * -1 on allocation failure or when no window fits. */
int nn_data_enum_windows(const int *len, int n, int ctx, const int *gaps, int n_gaps,
                         int stride, nn_winlist *out, pnb_err *err);
void nn_winlist_free(nn_winlist *w);

#endif
