/* Editing a kata library on disk (the folder src/splice/library.h reads):
 * cutting a segment out of a take into a clip of its own, adding and
 * removing index entries, and checking a loaded library against what the
 * splice accepts.  `pnbridge library` is built on it.
 *
 * Crash safety.  Every file is written to a temporary name in the same
 * folder, flushed to disk (fsync), renamed over its final name, and the
 * folder flushed, so a crash at any point leaves either the old file or
 * the new one, whole.  An add writes its clip under a name no index entry
 * uses before the index that names it, and a replaced or removed clip is
 * deleted only after the new index is in place: the index on disk always
 * names clips that exist.  At worst a crash leaves an unused clip or a
 * temporary file ("NAME.tmp.PID") behind.
 *
 * The index is edited as JSON, so keys this code does not know (and the
 * library's own "description") are kept as they were.
 */
#ifndef PNB_LIBEDIT_H
#define PNB_LIBEDIT_H

#include "src/base/common.h"
#include "src/bvh/skeleton.h"
#include "src/splice/library.h"

/* What `library add` puts in: the take's frames [start, end) become a clip
 * of their own, segment `name`. */
typedef struct pnb_libadd {
    const char *name;          /* 1-63 of [a-z0-9_-] */
    int start, end;            /* frames of the take, [start, end), at least 2 */
    const char *map;           /* joint map name, or NULL (recognised skeleton) */
    const char *description;   /* or NULL */
    const char *const *tags;   /* ntags strings under 32 bytes each */
    int ntags;                 /* 0 .. PNB_LIBRARY_MAX_TAGS */
    int force;                 /* replace a segment of the same name */
} pnb_libadd;

/* Frames [from, to) of m into out (skeleton copied, same rate and frame
 * time).  out is the caller's to free with pnb_motion_free.  0, or -1 with
 * err for a range that is not at least 2 frames inside m. */
int pnb_motion_cut(const pnb_motion *m, int from, int to, pnb_motion *out, pnb_err *err);

/* Adds segment a->name, cut from take, to the library in dir (created,
 * with a new index, when it has none).  The clip is written as
 * dir/NAME.bvh (NAME-2.bvh and on when that file exists).  *file gets the
 * clip's file name (cap bytes).  Returns 0, or -1 with err (a name in use
 * without force, a bad range, an unreadable index, a write that failed:
 * the library is then as it was). */
int pnb_libedit_add(const char *dir, const pnb_motion *take, const pnb_libadd *a, char *file,
                    size_t cap, pnb_err *err);

/* Removes segment name from dir's index; its clip file is deleted too
 * unless keep_clip or another segment uses it.  *deleted is set to 1 when
 * the file was deleted.  0, or -1 with err. */
int pnb_libedit_remove(const char *dir, const char *name, int keep_clip, int *deleted,
                       pnb_err *err);

/* One segment of an index as written (for `library list`), in order. */
typedef struct pnb_libentry {
    char name[64];
    char file[PNB_LIBRARY_PATH_MAX];
    char map[64];               /* "" when none is given */
    char description[512];
    int start, end;             /* end -1: the whole file */
    int ntags;
    char tags[PNB_LIBRARY_MAX_TAGS][32];
} pnb_libentry;

/* The index's entries as written, without loading any clip: *out (free())
 * and *n.  Entries that are not objects or have no string "name" are left
 * out (library check names them).  0, or -1 with err. */
int pnb_libedit_entries(const char *dir, pnb_libentry **out, int *n, pnb_err *err);

/* What a segment must be for the splice to use it.  The connector (model/
 * infer.c) takes a clip at any positive rate below 1e6 fps, interpolated
 * to the stream's rate, but reads `connector_s` seconds of it after the
 * phase where it takes over (its context: (context - 1) / model rate) and
 * pads past the end with the last frame; the detector (src/splice/detect.c)
 * takes stream rates in [1, 1000] fps and arms only a segment that lasts
 * pnb_detect_min_seconds (its opening).  Both lengths are checked at the
 * clip's own rate. */
typedef struct pnb_libcheck_limits {
    double connector_s;        /* 0: not checked (no model) */
    double min_rate, max_rate; /* fps */
} pnb_libcheck_limits;

/* The detector's bounds with connector_s = 0. */
void pnb_libcheck_limits_default(pnb_libcheck_limits *lim);

/* Checks every loaded segment of lib against lim; calls problem(user,
 * line) once per problem (each line names the segment).  Returns the
 * number of problems found here (lib->problems are the loader's, not
 * counted). */
int pnb_libedit_check(const pnb_library *lib, const pnb_libcheck_limits *lim,
                      void (*problem)(void *user, const char *line), void *user);

#endif
