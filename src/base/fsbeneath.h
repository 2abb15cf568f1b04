/* Opening files where a hostile neighbour may have planted symlinks, FIFOs
 * or devices: the record directory, whose names come over the network.
 *
 * pnb_fsb_open opens one path relative to a directory descriptor and
 * guarantees two things the plain open() does not:
 *
 * - It never blocks.  The file is opened O_NONBLOCK (a FIFO without a
 *   reader then fails with ENXIO instead of waiting for one), checked with
 *   fstat, and only then is O_NONBLOCK cleared.  Anything but a regular
 *   file (a directory when O_DIRECTORY is asked) is refused, so nothing
 *   written later can block either.  O_TRUNC is applied only after that
 *   check (by ftruncate) and only to a regular file.
 *
 * - With PNB_FSB_BENEATH, the path cannot leave the directory: it must be
 *   relative, no component may be "..", and no symlink is followed, at
 *   any component, the last included.  The kernel's openat2 with
 *   RESOLVE_BENEATH | RESOLVE_NO_SYMLINKS does this where it exists
 *   (Linux 5.6); elsewhere each component is opened in turn with
 *   O_NOFOLLOW, which gives the same answer.
 *
 * Without PNB_FSB_BENEATH the path is resolved as open() would (symlinks
 * followed, absolute paths allowed), and a character or block device is
 * accepted as well as a regular file (still never a FIFO or socket): for a
 * path the user typed, such as /dev/null.
 *
 * No libuv here: the recorder (src/splice/recorder.c) and the raw capture
 * writer share it.
 */
#ifndef PNB_FSBENEATH_H
#define PNB_FSBENEATH_H

#include <sys/types.h>

#include "src/base/common.h"

#define PNB_FSB_BENEATH 1u /* stay beneath dirfd, follow no symlink */
#define PNB_FSB_WALK 2u    /* with BENEATH: the component walk even where
                              openat2 exists (so tests cover both) */

/* Opens path relative to dirfd (AT_FDCWD: the working directory) with
 * flags and mode as openat takes them.  O_PATH | O_DIRECTORY opens a
 * directory to use as the dirfd of later calls.  Returns the descriptor
 * (the caller closes it), or -1 with err set to "PATH: why" and errno
 * kept from the failing step (EEXIST for O_EXCL on an existing name,
 * ELOOP for a symlink, EXDEV for a path that leaves dirfd, EINVAL for a
 * file that is not regular). */
int pnb_fsb_open(int dirfd, const char *path, int flags, mode_t mode, unsigned how,
                 pnb_err *err);

#endif
