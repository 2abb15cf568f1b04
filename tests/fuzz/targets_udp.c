/* The UDP frame path's fuzz target, part of targets.c, which #includes
 * this file before its table of targets (as it does targets_ws.c); it
 * uses targets.c's FUZZ_CHECK, the chunker and axis_create.  Not a
 * translation unit of its own.
 *
 * The input is cut into datagrams by the chunk seed and pushed into one
 * decoder, as net/upstream.c does with what a UDP socket receives.  Every
 * frame that comes out is then made into a datagram in text and in binary
 * (src/axis/datagram.h, what `--send udp:` sends), and each datagram,
 * decoded alone by a decoder that accepts the same counts, must give
 * back exactly that frame: its name and count, its values bit for bit in
 * binary, to the precision written in text.  A binary frame goes out as
 * its own bytes, and a header both layouts can read is read as a decoder
 * is told (--header), so those bytes are read back with the input's header
 * layout; everything encoded afresh is in the current layout, read back as
 * a decoder does by default.
 */
#include <math.h>
#include <string.h>

#include "src/axis/datagram.h"

typedef struct udp_ctx {
    pnb_axis_decoder *back;       /* decodes each datagram alone */
    pnb_axis_decoder *back_raw;   /* the same, in the input's header layout */
    pnb_axis_encoder enc[2];      /* text, binary */
    size_t cap;                   /* the datagram's room */
    uint8_t *buf;
    unsigned frames;
} udp_ctx;

static void udp_check_back(udp_ctx *u, const pnb_axis_frame *f, pnb_axis_format fmt, size_t n)
{
    pnb_err err = {0};
    int own = fmt != PNB_AXIS_TEXT && f->format != PNB_AXIS_TEXT && f->raw && f->raw_len == n;
    pnb_axis_decoder *dec = own ? u->back_raw : u->back;
    pnb_axis_decoder_reset(dec);
    FUZZ_CHECK(pnb_axis_decoder_feed(dec, u->buf, n, &err) == 0);
    pnb_axis_frame g;
    FUZZ_CHECK(pnb_axis_decoder_next(dec, &g) == 1);
    FUZZ_CHECK(g.nvalues == f->nvalues);
    FUZZ_CHECK(strcmp(g.avatar_name, f->avatar_name) == 0);
    FUZZ_CHECK(fmt == PNB_AXIS_TEXT ? g.format == PNB_AXIS_TEXT : g.format != PNB_AXIS_TEXT);
    for (int i = 0; i < f->nvalues; i++) {
        float a = f->values[i], b = g.values[i];
        if (fmt != PNB_AXIS_TEXT) {
            FUZZ_CHECK(memcmp(&a, &b, sizeof a) == 0);
        } else {
            /* Text keeps the frame's decimals (6 for a binary frame, at
             * most 9): the value back is within half its last digit. */
            FUZZ_CHECK(fabs((double)a - (double)b) <= 1e-6 + 1e-6 * fabs((double)a));
        }
    }
    FUZZ_CHECK(pnb_axis_decoder_next(dec, &g) == 0);
}

static int udp_frame_fn(void *user, const pnb_axis_frame *f)
{
    udp_ctx *u = user;
    u->frames++;
    static const pnb_axis_format fmts[2] = {PNB_AXIS_TEXT, PNB_AXIS_BINARY};
    for (int k = 0; k < 2; k++) {
        size_t n = pnb_axis_datagram(&u->enc[k], f, fmts[k], u->buf, u->cap);
        FUZZ_CHECK(n <= u->cap);
        /* A frame of up to 9 values always fits the large datagram: in
         * binary, and in text when its own bytes go out.  A re-encoded
         * text frame may not: a name that is no text token (a binary
         * frame's, or a text name with a control byte, which the decoder
         * takes) is refused by the encoder. */
        if (u->cap == PNB_AXIS_DGRAM_MAX && f->nvalues <= 9 &&
            (fmts[k] != PNB_AXIS_TEXT ||
             (f->format == PNB_AXIS_TEXT && f->raw && !f->raw_breaks)))
            FUZZ_CHECK(n > 0);
        if (n) udp_check_back(u, f, fmts[k], n);
    }
    return 0;
}

int fuzz_udp(const uint8_t *data, size_t size)
{
    if (size < 2) return 0;
    uint8_t o = data[0];
    fuzz_chunker ch = {data[1]};
    const uint8_t *s = data + 2;
    size_t n = size - 2;
    static pnb_axis_decoder *in[16], *back, *back_raw[3];
    static uint8_t buf[PNB_AXIS_DGRAM_MAX];
    /* The decoders are kept between inputs (see axis_cache in targets.c). */
    if (!in[o & 15u]) in[o & 15u] = axis_create(o & 15u);
    if (!back) back = axis_create(0);
    if (!back_raw[o % 4u % 3u]) back_raw[o % 4u % 3u] = axis_create(o % 4u % 3u);
    pnb_axis_decoder *d = in[o & 15u];
    pnb_axis_decoder_reset(d);
    udp_ctx u;
    memset(&u, 0, sizeof u);
    u.back = back;
    u.back_raw = back_raw[o % 4u % 3u];
    u.buf = buf;
    /* Bit 7: a small datagram, so that frames that do not fit are met. */
    u.cap = (o & 0x80u) ? 96 : PNB_AXIS_DGRAM_MAX;
    pnb_axis_encoder_init(&u.enc[0], PNB_AXIS_TEXT);
    pnb_axis_encoder_init(&u.enc[1], PNB_AXIS_BINARY);
    pnb_err err = {0};
    unsigned long total = 0;
    for (size_t at = 0; at < n;) {
        size_t k = fuzz_next_chunk(&ch, n - at);
        if (k == 0) k = 1; /* a datagram has at least a byte here */
        long got = pnb_axis_decoder_push(d, s + at, k, udp_frame_fn, &u, &err);
        FUZZ_CHECK(got >= 0);
        total += (unsigned long)got;
        at += k;
    }
    FUZZ_CHECK(total == u.frames);
    return 0;
}
