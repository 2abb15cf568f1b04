/* A frame as a datagram: see src/axis/datagram.h. */
#include "src/axis/datagram.h"

#include <string.h>

size_t pnb_axis_datagram(pnb_axis_encoder *e, const pnb_axis_frame *f, pnb_axis_format fmt,
                         uint8_t *buf, size_t cap)
{
    if (f->raw && fmt == PNB_AXIS_TEXT && f->format == PNB_AXIS_TEXT && !f->raw_breaks &&
        f->raw_len + 2 <= cap) {
        memcpy(buf, f->raw, f->raw_len);
        memcpy(buf + f->raw_len, "\r\n", 2);
        return f->raw_len + 2;
    }
    if (f->raw && fmt != PNB_AXIS_TEXT && f->format != PNB_AXIS_TEXT && f->raw_len <= cap) {
        memcpy(buf, f->raw, f->raw_len);
        return f->raw_len;
    }
    if (f->has_frame_index) e->frame_index = f->frame_index;
    long n = pnb_axis_encode(e, f, buf, cap);
    return n > 0 ? (size_t)n : 0;
}
