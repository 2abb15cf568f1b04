/* The model file (DESIGN §10.1-10.2): NAME.pnm, a fixed header, a tensor table
 * and one contiguous float32 block (the connector's nn_params block, read
 * in one go, or several such blocks back to back: the members of an
 * ensemble, below), plus the JSON sidecar NAME.json with what the weights need
 * around them: the joint map, the feature standardisation, the training
 * data, the final losses and the exact command that made the model.
 *
 * NAME.pnm, every field in the writer's byte order (the byte-order mark
 * tells a reader of the other order to stop):
 *   off  size
 *     0     8  magic "PNBMODEL"
 *     8     4  u32 format version (NN_MODEL_VERSION: one connector;
 *              NN_MODEL_VERSION_MEMBERS: an ensemble, each member whole;
 *              NN_MODEL_VERSION_SHARED: an ensemble whose members store
 *              the autoencoder's filter bank once, below)
 *    12     4  u32 byte-order mark 0x01020304
 *    16     4  u32 header bytes = offset of the float block (fixed part,
 *              tensor table, zero padding to a multiple of 64)
 *    20     4  u32 kind, 2 = connector
 *    24     4  u32 feature channels (64)
 *    28     8  u32 m, u32 w0
 *    36     4  u32 hidden layer count n
 *    40    72  u32 widths[6], kernels[6], dilations[6] (unused slots 0)
 *   112     8  u32 output kernel, output dilation
 *   120    16  u32 rate (fps), context n/2, min gap, max gap (frames)
 *   136     4  u32 first layer frozen during training (0 / 1; member 0's)
 *   140     4  u32 tensor count
 *   144     8  u64 block bytes (4 x floats, all members, as stored)
 *   152     4  u32 CRC-32 of the float block (all members, as stored)
 *   156     4  u32 the canvas's root pinned (0 / 1; cfg.pin_root)
 *   160     4  u32 trained on reversed copies too (0 / 1;
 *              cfg.trained_reversed)
 *   164     4  u32 root hint channels (0 / 1; cfg.root_hint)
 *   168     4  u32 members: 2..NN_MODEL_MAX_MEMBERS in versions 2 and 3,
 *              0 in version 1 (one)
 *   172     4  u32 shared floats: in version 3 the floats of ae.w0 and
 *              ae.b0 (the first two tensors), stored once; 0 before
 *   176    76  zero
 *   252     4  u32 CRC-32 of bytes [0, 252) and the tensor table
 *   256  96xN  tensor table: char name[48] (NUL padded), u32 ndim,
 *              u32 shape[4], u64 offset and u64 size in floats, 12 zero
 *   ...        zero padding, then the float block
 * Members.  An ensemble is K connectors of one shape, canvas and rate on
 * one autoencoder filter bank and one feature standardisation (so one
 * sidecar), trained apart (other seeds); the runtime averages their fills
 * (model/infer.h).  The tensor table describes one member, with offsets
 * inside its block; member k's block starts k x (block bytes / K) into
 * the float block (version 2).  The members' ae.w0 and ae.b0 are the same
 * bit for bit (the writer checks), so version 3, what an ensemble is
 * written as now, stores them once: member 0's whole block, then for each
 * further member its block without those first two tensors (total minus
 * shared floats), which the loader copies from member 0.  The shipped
 * model's two members take 7.3 MB so, not 9.0.  A file of one connector is
 * written as version 1, so files from before ensembles are read and
 * written byte for byte; versions 1 and 2 are still read; an older build
 * refuses a newer version as unsupported.
 * The CRC is CRC-32/IEEE (reflected polynomial 0xEDB88320, the one of zip
 * and PNG).  Adam's moments are not saved: a file holds an inference
 * model, and training from it restarts Adam.
 *
 * Loading checks, in this order, and stops at the first problem with one
 * line "PATH: <problem>: <details>", where <problem> is one of
 *   "cannot open", "truncated", "not a pnbridge model (bad magic)",
 *   "wrong byte order", "unsupported format version",
 *   "header checksum mismatch", "bad header", "wrong size",
 *   "tensor table does not match", "checksum mismatch";
 * and for the sidecar "JSONPATH: <problem>", one of
 *   "sidecar missing", "sidecar is not valid JSON",
 *   "sidecar does not match its model", "sidecar has no feature
 *   statistics", "sidecar feature statistics are bad", "sidecar has a bad
 *   field".
 * The sidecar (cJSON, written by nn_sidecar_write) is an object:
 *   "format": "pnbridge-model-sidecar", "version": 1,
 *   "model_format_version": the .pnm header's format version,
 *   "model_version": "1.0" (only when set: a released model's name),
 *   "header": {"kind", "first_layer", and the key sizes "features", "m",
 *              "w0", "hidden_layers", "hiddenN_width/_kernel/_dilation",
 *              "out_kernel", "out_dilation", "rate", "context", "min_gap",
 *              "max_gap", "tensors", "block_bytes", "block_crc32"},
 *   "joint_map": "...", "features": {"mean": [64], "std": [64]},
 *   "training_data": ["..."], "metrics": {"name": number},
 *   "command": "...", and for an ensemble "member_commands": ["..."] (the
 *   command that trained each member) and header.members, and optionally
 *   "gate": {"novelty_lo", "novelty_hi", "turn_lo", "turn_hi", "fast_lo",
 *   "fast_hi", "still_lo", "still_hi", "windows"} (the gate's bounds,
 *   model/gate.h; without it the runtime uses NN_GATE_*), and optionally
 *   "skeleton": {"bones": [21], "clips"} (the training skeleton's bone
 *   lengths in leg lengths, bones[0] 0, model/gate.h; without it the
 *   runtime does not retarget), and optionally "skeletons": [{"bones":
 *   [21], "clips"}, ...] (one per training source, its own median: the
 *   gate's skeleton signal, model/gate.h; without it that signal is off)
 * Every key size must equal the .pnm header's, the block CRC included, so
 * a sidecar is tied to one exact weight file.
 * Sizes come from fstat before any read, so a damaged file is never read
 * past its end.
 */
#ifndef PNB_MODEL_CHECKPOINT_H
#define PNB_MODEL_CHECKPOINT_H

#include <stddef.h>
#include <stdint.h>

#include "model/connector.h"
#include "model/gate.h"
#include "model/retarget.h"

#define NN_MODEL_MAGIC "PNBMODEL"
#define NN_MODEL_VERSION 1u
#define NN_MODEL_VERSION_MEMBERS 2u
#define NN_MODEL_VERSION_SHARED 3u
#define NN_MODEL_MAX_MEMBERS 8
#define NN_MODEL_BOM 0x01020304u
#define NN_MODEL_KIND_CONNECTOR 2u
#define NN_MODEL_FIXED_BYTES 256
#define NN_MODEL_TENSOR_BYTES 96

/* CRC-32/IEEE of n bytes, continuing from crc (start with 0):
 * nn_crc32(0, "123456789", 9) == 0xCBF43926. */
uint32_t nn_crc32(uint32_t crc, const void *data, size_t n);

#define NN_SIDECAR_MAX_METRICS 32

typedef struct nn_metric {
    char name[48];
    double value;
} nn_metric;

/* One source of the training data (pnbridge train --data PATH:MAP): where
 * it is, its joint map, its licence, its share of the training windows
 * and the trained connector's validation loss on it alone. */
#define NN_SIDECAR_MAX_SOURCES 9
typedef struct nn_sidecar_source {
    char path[1024], map[256];
    char licence[1024];   /* the licence file found beside the data, or a note */
    int train_files, val_files;
    double train_frames;  /* at the model rate, after augmentation */
    double share;         /* of the training windows, by the mixing rule */
    double val_loss, val_loss_hermite; /* NAN when not measured */
} nn_sidecar_source;

/* What the sidecar holds beside the header's sizes. */
typedef struct nn_sidecar {
    nn_sidecar_source source[NN_SIDECAR_MAX_SOURCES]; /* "sources", when trained so */
    int n_sources;
    char joint_map[256];      /* map name or path, e.g. "bandai-namco" */
    char model_version[32];   /* the name a released model goes by, e.g.
                                 "1.0"; "" (not written) for the others */
    float mean[NN_FEAT];      /* feature standardisation, see window.h */
    float std[NN_FEAT];       /* all > 0 */
    char **data;              /* training data list (n_data), owned */
    int n_data;
    char *command;            /* the exact command line, owned; may be NULL */
    char **member_command;    /* an ensemble's: the command that trained each
                                 member (n_members), owned */
    int n_members;
    int n_metrics;
    nn_metric metric[NN_SIDECAR_MAX_METRICS]; /* e.g. final losses */
    int has_gate;             /* 1: "gate" holds the model's own bounds */
    nn_gate_bounds gate;      /* the gate's bounds (model/gate.h), when has_gate */
    int has_skeleton;         /* 1: "skeleton" holds the training proportions */
    nn_skeleton skeleton;     /* the training skeleton's bone lengths in leg
                                 lengths (model/gate.h), when has_skeleton */
    nn_skeleton_set learnt;   /* each training source's skeleton ("skeletons") */
} nn_sidecar;

/* Empties s: no data, no command, no metrics, mean 0 and std 1. */
void nn_sidecar_init(nn_sidecar *s);
/* Frees what s owns and empties it. */
void nn_sidecar_free(nn_sidecar *s);
/* Appends a copy of one training data entry (a path or a description). */
int nn_sidecar_add_data(nn_sidecar *s, const char *entry, pnb_err *err);
/* Appends a copy of the command that trained one member of an ensemble. */
int nn_sidecar_add_member(nn_sidecar *s, const char *command, pnb_err *err);
/* Sets the command from argv, quoting arguments with shell-special
 * characters so the line can be pasted back; copies. */
int nn_sidecar_set_command(nn_sidecar *s, int argc, const char *const *argv, pnb_err *err);
/* Sets (or replaces) a named metric; -1 when the table is full. */
int nn_sidecar_set_metric(nn_sidecar *s, const char *name, double value, pnb_err *err);
/* The metric's value, or NAN when absent. */
double nn_sidecar_metric(const nn_sidecar *s, const char *name);

/* The sidecar path of a model path: "dir/NAME.pnm" -> "dir/NAME.json"
 * (a path without ".pnm" gets ".json" appended).  Returns 0 or -1 when it
 * does not fit in cap bytes. */
int nn_sidecar_path(const char *model_path, char *out, size_t cap);

/* The decoded fixed header of a model file. */
typedef struct nn_model_header {
    uint32_t version, kind, feat;
    nn_conn_config cfg;       /* architecture, rate, context, gaps, freeze;
                                 max_batch and adam are defaults */
    uint32_t members;         /* connectors in the file, 1 .. NN_MODEL_MAX_MEMBERS */
    uint32_t shared_floats;   /* version 3: floats of the filter bank stored once */
    uint32_t tensor_count;    /* of one member */
    uint32_t header_bytes;    /* offset of the float block */
    uint64_t block_bytes;
    uint32_t block_crc;
} nn_model_header;

/* Reads and checks the header and tensor table of path (every check above
 * up to "wrong size"), without reading the weights.  For `pnbridge info`. */
int nn_model_read_header(const char *path, nn_model_header *h, pnb_err *err);

/* Writes the sidecar of the model whose header is h to json_path (through
 * a temporary file).  The sidecar repeats h's key sizes and checksum. */
int nn_sidecar_write(const char *json_path, const nn_model_header *h, const nn_sidecar *sc,
                     pnb_err *err);
/* Reads json_path into *sc (free with nn_sidecar_free; left empty on
 * failure) and checks it against h: sizes, statistics present, 64 finite
 * values each, std > 0. */
int nn_sidecar_read(const char *json_path, const nn_model_header *h, nn_sidecar *sc,
                    pnb_err *err);

/* Reads the sidecar of the model at pnm_path, sets its gate bounds to *b
 * and writes it to json_out (NULL: the model's own sidecar, in place);
 * the weights are not touched.  0, or -1 with one line. */
int nn_sidecar_write_gate(const char *pnm_path, const char *json_out, const nn_gate_bounds *b,
                          pnb_err *err);
/* As nn_sidecar_write_gate, with the training skeleton sk and each
 * source's, learnt, as well (NULL: the sidecar's own kept). */
int nn_sidecar_write_calibration(const char *pnm_path, const char *json_out,
                                 const nn_gate_bounds *b, const nn_skeleton *sk,
                                 const nn_skeleton_set *learnt, pnb_err *err);

/* Writes the sidecar (first) and the connector's weights to path, each
 * through a temporary file renamed into place, so a crash never leaves a
 * half-written file under the real name.  Statistics must be finite with
 * std > 0 and metrics finite, else nothing is written.  sc may be NULL
 * (mean 0, std 1, nothing else).  Returns 0 or -1. */
int nn_model_save(const char *path, const nn_connector *c, const nn_sidecar *sc,
                  pnb_err *err);

/* Why b cannot be a member of a model beside a, or NULL when it can: a
 * member needs a's header and tensor table but for the block's size and
 * CRCs and whether l0 was fine-tuned (so the same shape, rate, gaps and
 * canvas), and a's autoencoder filter bank (ae.w0, ae.b0) bit for bit. */
const char *nn_model_member_mismatch(const nn_connector *a, const nn_connector *b);

/* As nn_model_save, for n members (1..NN_MODEL_MAX_MEMBERS) of one model:
 * each must have cs[0]'s header but for how l0 trained, and its ae.w0 and
 * ae.b0 bit for bit, else nothing is written and the message names the
 * member and what differs (nn_model_member_mismatch).  Several members are
 * written as version 3 (the filter bank once); one member writes what
 * nn_model_save does. */
int nn_model_save_members(const char *path, const nn_connector *const *cs, int n,
                          const nn_sidecar *sc, pnb_err *err);

/* As nn_model_save_members in a chosen format version: NN_MODEL_VERSION
 * for one member, NN_MODEL_VERSION_MEMBERS or NN_MODEL_VERSION_SHARED for
 * several; any other pairing is refused.  For tests of the older
 * formats' reader. */
int nn_model_save_format(const char *path, const nn_connector *const *cs, int n,
                         uint32_t version, const nn_sidecar *sc, pnb_err *err);

/* Loads path and its sidecar: creates *c (free with nn_connector_free)
 * with the file's architecture and buffers for max_batch windows, reads
 * the weights, and fills *sc (free with nn_sidecar_free).  On any problem
 * returns -1 with the one-line message above, and c and sc are left empty.
 * sc may be NULL to load the weights alone (no sidecar checks).  Of an
 * ensemble it loads member 0 (the whole block is still checked). */
int nn_model_load(const char *path, int max_batch, nn_connector *c, nn_sidecar *sc,
                  pnb_err *err);

/* As nn_model_load, every member: cs[0 .. *n), *n the file's member count
 * (a file of more than cap members is refused).  Free each with
 * nn_connector_free. */
int nn_model_load_members(const char *path, int max_batch, nn_connector *cs, int cap, int *n,
                          nn_sidecar *sc, pnb_err *err);

#endif
