/* The Axis Neuron "BVH data" wire formats (DESIGN §3): a streaming decoder
 * that turns TCP bytes into frames, and encoders that write frames back.
 *
 * Text frame:   "IDX NAME v0 v1 ... vN ||" then CR, LF, NUL or nothing.
 * Binary frame: a 64-byte little-endian header, then DataCount float32 LE.
 *   current header: 0 u16 0xDDFF | 2 u32 version (bytes 00 00 01 01) |
 *     6 u16 DataCount | 8 u8 WithDisp | 9 u8 WithReference |
 *     10 u32 AvatarIndex | 14 char[32] AvatarName | 46 u32 FrameIndex |
 *     50, 54, 58 u32 reserved | 62 u16 0xEEFF
 *   old header:     0 token | 2 version | 6 u32 DataCount | 10 u32 WithDisp |
 *     14 u32 WithReference | 18 u32 AvatarIndex | 22 char[32] AvatarName |
 *     54, 58 reserved | 62 u16 0xEEFF (no FrameIndex)
 *
 * Values are in cm and degrees, in stream bone order.  Nothing here
 * allocates after pnb_axis_decoder_create, and the encoders never allocate.
 *
 * Avatar names hold at most PNB_AXIS_NAME_MAX - 1 = 31 bytes everywhere
 * (the binary field is 32 bytes and always keeps a terminating NUL).
 * Longer names are truncated to 31 bytes, both when decoded (the raw bytes
 * still carry the full name) and when encoded.
 *
 * What the decoder takes as a text frame: IDX, NAME, values, then "||" (it
 * may follow a value directly).  IDX is any run of printable or non-ASCII
 * bytes but '|' and 0xFF (Axis sends a decimal avatar index; some senders a
 * word such as "mock_ID"); NAME is any bytes but whitespace, NUL and other
 * control bytes (below 0x20, DEL), not starting with '|': the names the text
 * encoder writes.  Values are decimal numbers ([sign] digits [. digits]
 * [e [sign] digits], what strtof reads whole, at most 127 bytes) that are
 * finite as float32.  Tokens are separated by any run of space, tab, CR,
 * LF, VT, FF and NUL (a sender that writes "0 Name \0", the values, then
 * " ||\r\n\0" is read as it meant).  Floats are read in the C locale.
 * Between frames, the same bytes are separators; anything else that cannot
 * begin a frame is garbage, skipped and counted.  A value spelled as NaN,
 * an infinity, a hex float or beyond float range ("nan(1)", "-inf",
 * "0x1p3", "1e39") makes the whole frame invalid: it is dropped and counted
 * apart from garbage (invalid_frames), as is a binary frame holding a NaN
 * or infinity.
 *
 * Resync.  A text attempt that fails restarts at the token before the one
 * that failed (the only place a frame can still begin), so garbage costs
 * linear time.  A binary header needs FF DD at 0 and FF EE at 62.  A header
 * whose count or flags are not accepted is dropped alone (64 bytes), and
 * decoding goes on right after it: its declared payload is not trusted (a
 * bogus DataCount of 65535 must not hide the 262 KB that follow), so the
 * bytes of a real frame of another layout are then skipped as garbage
 * until the next frame begins.  A binary frame cut short (its sender
 * restarted) would swallow the next frame: when a full next-header
 * signature (FF DD 00 00 01 01 ... FF EE) appears inside its payload, the
 * cut frame is skipped and decoding resumes there; only a cut within 63
 * bytes of the expected end goes unseen.  Since IDX may be a word, garbage
 * that runs into a frame's IDX with no separator between becomes part of
 * that IDX (the frame is then decoded with the longer IDX).
 */
#ifndef PNB_AXIS_H
#define PNB_AXIS_H

#include <stddef.h>
#include <stdint.h>

#include "src/base/common.h"
#include "src/bvh/skeleton.h"

#define PNB_AXIS_HEADER_SIZE 64
#define PNB_AXIS_NAME_MAX 32            /* avatar name bytes including the NUL */
#define PNB_AXIS_MAX_VALUES 65535       /* largest DataCount (a u16 in the header) */
#define PNB_AXIS_MAX_COUNTS 32          /* entries in a decoder's accept table */
#define PNB_AXIS_DEFAULT_MAX_FRAME (1u << 20) /* decoder buffer cap, bytes */
#define PNB_AXIS_MIN_MAX_FRAME 4096u    /* smallest cap a decoder accepts */
#define PNB_AXIS_MAX_DECIMALS 9         /* text: most decimals written or reported */
#define PNB_AXIS_DEFAULT_DECIMALS 6     /* text encoder, for frames that carry none */
#define PNB_AXIS_VALUE_MAX 50           /* longest text value: sign, 39 digits, point, 9 */

typedef enum pnb_axis_format {
    PNB_AXIS_TEXT = 0,        /* "IDX NAME v0 ... vN ||" */
    PNB_AXIS_BINARY = 1,      /* current 64-byte header with FrameIndex */
    PNB_AXIS_BINARY_OLD = 2   /* old 64-byte header ("use old header") */
} pnb_axis_format;

/* "text", "binary", "binary-old". */
const char *pnb_axis_format_name(pnb_axis_format f);
/* Inverse of pnb_axis_format_name; also takes "bin" and "old"; -1 if unknown. */
int pnb_axis_format_from_name(const char *name);

/* The value count of the standard 59-bone layouts: 180, 186 (reference),
 * 354 (displacement) or 360 (both). */
int pnb_axis_layout_count(int with_disp, int with_reference);

/* One frame.  The decoder fills it with borrowed pointers; the encoders
 * read avatar_index, avatar_name, with_disp, with_reference, nvalues and
 * values from it (and ignore the rest). */
typedef struct pnb_axis_frame {
    pnb_axis_format format;
    uint32_t avatar_index;    /* text: IDX when it is a decimal below 2^32, else 0 */
    /* Text: the IDX token as received when it is not such a number (e.g.
     * "mock_ID"), NUL-terminated, at most 31 bytes; "" otherwise and for
     * binary.  When set, the text encoder writes it instead of
     * avatar_index, so a re-encoded frame keeps the upstream's index. */
    char avatar_id[PNB_AXIS_NAME_MAX];
    char avatar_name[PNB_AXIS_NAME_MAX]; /* NUL-terminated, at most 31 bytes */
    uint32_t frame_index;     /* current binary header only, else 0 */
    int has_frame_index;      /* 1 for PNB_AXIS_BINARY */
    int with_disp;            /* binary: header flag; text: from the accept table */
    int with_reference;       /* likewise */
    int nvalues;              /* value count, one the decoder accepts */
    const float *values;      /* (nvalues) borrowed, see pnb_axis_decoder_next */
    /* Text: the precision the upstream wrote, the most decimals among the
     * frame's values (a token with an exponent counts its fraction digits
     * minus the exponent: "1e-06" has 6, "2.5e3" 0), at most
     * PNB_AXIS_MAX_DECIMALS; has_decimals is then 1.  Binary frames carry
     * none (has_decimals 0).  The text encoder writes a frame that has
     * decimals at that precision, so values the splicer blends into a
     * copy of a live frame go out as the live ones came. */
    int decimals;
    int has_decimals;
    /* The frame's bytes exactly as received, borrowed.  Binary: header and
     * payload.  Text: from the first byte of IDX through "||"; the
     * terminator (CR/LF/NUL) is not included because it may not have
     * arrived yet, so a forwarder appends its own. */
    const uint8_t *raw;
    size_t raw_len;
    /* Text: 1 when a separator inside raw is a NUL, CR, LF, VT or FF (the
     * sender split its frame with them): forwarding raw then passes those
     * bytes on, which a client reading one frame per line cannot take, so
     * a forwarder that wants Axis's own shape re-encodes such a frame
     * (exact values, same IDX, NAME and decimals).  0 for binary. */
    int raw_breaks;
} pnb_axis_frame;

/* ---- decoder ---------------------------------------------------------- */

typedef enum pnb_axis_header_mode {
    PNB_AXIS_HDR_AUTO = 0,    /* tell current from old header per frame */
    PNB_AXIS_HDR_CURRENT = 1, /* only the current header */
    PNB_AXIS_HDR_OLD = 2      /* only the old header */
} pnb_axis_header_mode;

typedef struct pnb_axis_decoder_opts {
    size_t max_frame_bytes;      /* buffer cap; 0 = PNB_AXIS_DEFAULT_MAX_FRAME */
    pnb_axis_header_mode header; /* binary header kinds to accept */
    int no_default_counts;       /* 1: start without 180/186/354/360 */
    /* Called for each frame dropped as invalid (counted in invalid_frames)
     * with its avatar name, so that a recording of that avatar can mark the
     * frame it misses; NULL: not called.  The name lives during the call. */
    void (*on_invalid)(void *user, const char *avatar_name);
    void *invalid_user;
} pnb_axis_decoder_opts;

/* Counters since create (reset never clears them). */
typedef struct pnb_axis_stats {
    uint64_t bytes_in;         /* every byte fed */
    uint64_t frames;           /* frames emitted */
    uint64_t text_frames;
    uint64_t binary_frames;    /* both headers */
    /* Bytes outside any frame that are not separators.  Whitespace and NUL
     * between frames are separators and never counted, so after garbage is
     * injected between frames (and ended by a separator before a text
     * frame, see Resync) this is exactly the number of injected bytes that
     * are not whitespace/NUL. */
    uint64_t skipped_bytes;
    uint64_t rejected_frames;  /* well-formed frames whose count is not accepted */
    /* Their bytes (not in skipped_bytes): a rejected text frame's through
     * "||", a rejected binary header's 64 (its payload is scanned as
     * garbage, see Resync above), and those of invalid frames. */
    uint64_t rejected_bytes;
    /* Frames dropped for a value that is not a finite decimal: text NaN,
     * inf, hex or out-of-range tokens, binary NaN or infinity.  Not in
     * rejected_frames, so that a bridge can count them on their own. */
    uint64_t invalid_frames;
    uint64_t oversize;         /* times a text frame outgrew the cap and was skipped */
} pnb_axis_stats;

/* Opaque: a streaming decoder for one byte stream. */
typedef struct pnb_axis_decoder pnb_axis_decoder;

/* Creates a decoder (opts may be NULL for defaults).  All its memory (the
 * max_frame_bytes buffer and a PNB_AXIS_MAX_VALUES float array) is
 * allocated here; decoding never allocates.  The caller frees it with
 * pnb_axis_decoder_destroy.  Returns NULL and fills err on failure. */
pnb_axis_decoder *pnb_axis_decoder_create(const pnb_axis_decoder_opts *opts, pnb_err *err);
/* Frees the decoder and everything it owns; NULL is a no-op. */
void pnb_axis_decoder_destroy(pnb_axis_decoder *d);

/* Adds a value count to the accept table, with the layout flags a frame of
 * that count has (binary frames must carry exactly these flags; text frames
 * get them).  A text frame whose count is in no entry is rejected; the
 * first matching entry wins.  Fails (err) when the table is full, nvalues
 * is outside 1..PNB_AXIS_MAX_VALUES, or the binary frame would not fit the
 * buffer cap.  Adding an existing entry again is a no-op. */
int pnb_axis_decoder_accept(pnb_axis_decoder *d, int nvalues, int with_disp,
                            int with_reference, pnb_err *err);
/* Accepts a skeleton's frames: s->nchannels values without reference and
 * nchannels + 6 with; with_disp is 1 when any non-root joint has position
 * channels.  s is only read during the call. */
int pnb_axis_decoder_accept_skeleton(pnb_axis_decoder *d, const pnb_skeleton *s,
                                     pnb_err *err);

/* Hands the decoder the next chunk (any size, 0 included).  The decoder
 * borrows data until pnb_axis_decoder_next returns 0: the caller keeps it
 * alive and unchanged until then.  Returns -1 (with err) if the previous
 * chunk was not drained yet, else 0. */
int pnb_axis_decoder_feed(pnb_axis_decoder *d, const void *data, size_t len, pnb_err *err);

/* Pull-style: decodes the next complete frame into *out and returns 1, or
 * returns 0 when the fed data is used up (a partial frame is then kept in
 * the decoder's buffer for the next chunk).  Garbage is skipped, frames with
 * an unaccepted count are dropped, both counted in the stats.  out's
 * pointers (values, raw) stay valid until the next call of next, feed,
 * reset or destroy; raw may point into the chunk that was fed. */
int pnb_axis_decoder_next(pnb_axis_decoder *d, pnb_axis_frame *out);

/* Callback style, the same as feed + next until 0: calls fn for each frame
 * in data (the frame and its pointers are valid during the call only).
 * fn returns 0 to continue or nonzero to stop early; the rest of data is
 * then still pending, to be drained with pnb_axis_decoder_next.  Returns
 * the number of frames delivered, or -1 (err) as feed does. */
typedef int (*pnb_axis_frame_fn)(void *user, const pnb_axis_frame *f);
long pnb_axis_decoder_push(pnb_axis_decoder *d, const void *data, size_t len,
                           pnb_axis_frame_fn fn, void *user, pnb_err *err);

/* Forgets any partial frame and pending input (e.g. after a reconnect);
 * counters and the accept table are kept. */
void pnb_axis_decoder_reset(pnb_axis_decoder *d);

/* The counters; the pointer lives as long as the decoder. */
const pnb_axis_stats *pnb_axis_decoder_stats(const pnb_axis_decoder *d);
/* Bytes of a partial frame held in the buffer (never above the cap). */
size_t pnb_axis_decoder_buffered(const pnb_axis_decoder *d);
/* Bytes the decoder allocated at create time; constant for its lifetime. */
size_t pnb_axis_decoder_footprint(const pnb_axis_decoder *d);

/* ---- encoders ---------------------------------------------------------- */

typedef enum pnb_axis_term {
    PNB_AXIS_TERM_CRLF = 0,   /* "||\r\n", what Axis Neuron sends */
    PNB_AXIS_TERM_LF = 1,     /* "||\n" */
    PNB_AXIS_TERM_NONE = 2    /* "||" */
} pnb_axis_term;

/* Plain data, no allocation: set it up with pnb_axis_encoder_init, then
 * change fields as wanted. */
typedef struct pnb_axis_encoder {
    pnb_axis_format format;
    /* Text: decimals per value, 0..PNB_AXIS_MAX_DECIMALS, for a frame that
     * carries none (has_decimals 0); a frame that does is written at its
     * own.  Each value is written exactly as printf("%.*f", decimals, v)
     * writes it: fixed point, never an exponent, rounded to nearest (ties
     * to even on the exact binary value), "-" kept on negative values that
     * round to zero.  A value read from a decimal with at most that many
     * decimals reads back bit-identical; it is written as that very
     * decimal (up to trailing zeros) where float32 holds that many
     * decimals at its magnitude (4 below 512, 6 below 8), else as the
     * nearest decimal to the float, which reads back as the same float. */
    int decimals;
    pnb_axis_term term;       /* text: what follows "||" */
    uint32_t frame_index;     /* current binary header: FrameIndex of the next
                                 frame; +1 after each frame written */
} pnb_axis_encoder;

/* Sets *e to format with PNB_AXIS_DEFAULT_DECIMALS, CRLF, frame_index 0. */
void pnb_axis_encoder_init(pnb_axis_encoder *e, pnb_axis_format format);

/* Largest number of bytes pnb_axis_encode can write for any frame of
 * nvalues values (text: each value at PNB_AXIS_VALUE_MAX). */
size_t pnb_axis_encode_bound(const pnb_axis_encoder *e, int nvalues);
/* Largest number of bytes pnb_axis_encode can write for f itself, from its
 * decimals and its largest value: for realistic frames about a third of
 * pnb_axis_encode_bound. */
size_t pnb_axis_encode_frame_bound(const pnb_axis_encoder *e, const pnb_axis_frame *f);

/* Encodes f (avatar_index or avatar_id, avatar_name, with_disp,
 * with_reference, nvalues, values, and decimals when has_decimals) into buf
 * of cap bytes in e->format.  Binary headers have zeroed reserved bytes and
 * a NUL-padded name; the current header takes FrameIndex from
 * e->frame_index, which then counts up by one (only on success).  Text
 * requires a non-empty name without whitespace, NUL or control bytes (and
 * an avatar_id, when set, with no '|' or 0xFF either), and finite values.
 * Returns the length written, or -1 when it does not fit, nvalues is
 * outside 0..PNB_AXIS_MAX_VALUES, or the name, id, decimals or a value is
 * unusable.  Never allocates and writes no NUL after the frame. */
long pnb_axis_encode(pnb_axis_encoder *e, const pnb_axis_frame *f, void *buf, size_t cap);

/* The decoder's value parser on one token s[0..len): returns 0 and *out
 * for a finite decimal, -2 for a number that is not one (NaN, inf, hex,
 * beyond float range: what makes a frame invalid), -1 for anything else.
 * The result always equals strtof's (C locale): the fast paths (8 digits
 * per step; integer mantissa and power of ten, exact when m <= 2^53 and
 * |e| <= 22) prove their rounding or hand the token to strtof, e.g. when
 * the double lands on a float midpoint.  Exported for tests and
 * benchmarks. */
int pnb_axis_parse_float(const char *s, size_t len, float *out);

/* Formats v with decimals (0..PNB_AXIS_MAX_DECIMALS, clamped) digits after
 * the point, identical to printf "%.*f", into buf (at least
 * PNB_AXIS_VALUE_MAX bytes); returns the length, no NUL written, or -1 for
 * NaN and infinities. */
int pnb_axis_format_float(char *buf, float v, int decimals);

/* The fewest decimals, from `from` up to PNB_AXIS_MAX_DECIMALS, at which
 * every value of v[0..n) is written so that it reads back bit-identical:
 * for values read from a file with D decimals, at most D (fewer only when
 * every value ends in zeros).  PNB_AXIS_MAX_DECIMALS when some value needs
 * more (or is not finite). */
int pnb_axis_decimals_needed(const float *v, size_t n, int from);

#endif
