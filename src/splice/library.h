/* The kata library (DESIGN §10.3): a folder of BVH clips and an index.json
 * naming the segments the splicer can switch to.
 *
 * index.json:
 *   {"version": 1, "description": "...",
 *    "segments": [{"name": "men-uchi", "file": "men-uchi.bvh",
 *                  "start": 0, "end": 300, "tags": ["strike", "men"],
 *                  "map": "pn", "description": "..."}]}
 *  - name: unique, [a-z0-9_-], 1..63 characters;
 *  - file: relative to the index's folder, no "..", no absolute path;
 *  - start, end: the frame range [start, end) in the file (defaults: the
 *    whole file); at least 2 frames;
 *  - tags: strings (optional); map: the joint map's name (optional: a PN
 *    or Axis Studio skeleton is recognised, any other needs one).
 *
 * Loading validates everything.  A bad entry (unknown key, bad name, a
 * file that does not read, a range outside the file, a skeleton with no
 * joint map) is listed with its reason and left out; the others still
 * load.  Only an index that is missing or not JSON fails the whole load.
 * Each file is read once however many segments use it, and its 21 model
 * joint positions are computed once for all its frames.
 */
#ifndef PNB_LIBRARY_H
#define PNB_LIBRARY_H

#include <stdatomic.h>

#include "src/base/common.h"
#include "src/bvh/jointmap.h"
#include "src/bvh/skeleton.h"

#define PNB_LIBRARY_DEFAULT_DIR "recordings/kata"
#define PNB_LIBRARY_MAX_SEGMENTS 256
#define PNB_LIBRARY_MAX_TAGS 8
#define PNB_LIBRARY_PATH_MAX 1024  /* library folder and clip paths */

/* What a clip file was when it was read: a reload copies a clip whose
 * file still matches instead of reading it again. */
typedef struct pnb_library_stamp {
    long long dev, ino, size, mtime_ns;
} pnb_library_stamp;

typedef struct pnb_library_clip {
    char path[PNB_LIBRARY_PATH_MAX];
    pnb_library_stamp stamp;
    char map_name[64];         /* the joint map it was read with */
    /* motion and pos never change once loaded, so the libraries a reload
     * makes share them with the one they were copied from: refs counts
     * the clips that do (atomically: a reload may copy in the thread pool
     * while the loop frees an older library), and the last one frees. */
    pnb_motion motion;
    pnb_jointmap map;          /* bound to motion.skel */
    float *pos;                /* (motion.nframes, 63) model positions */
    double leg;                /* leg length, cm */
    atomic_int *refs;
} pnb_library_clip;

typedef struct pnb_library_segment {
    char name[64];
    char file[PNB_LIBRARY_PATH_MAX];   /* as written in the index */
    int clip;                  /* index into clips */
    int start, end;            /* frames [start, end) of the clip */
    int ntags;
    char tags[PNB_LIBRARY_MAX_TAGS][32];
    char description[256];     /* "" when the index has none; longer ones are cut */
} pnb_library_segment;

/* Resolves a joint map name to a file path (the daemon and the tools pass
 * pnb_jointmap_find, src/bvh/jointmap.h); returns 0 or -1 with err. */
typedef int (*pnb_map_resolver)(void *user, const char *name, char *path, size_t cap,
                                pnb_err *err);

typedef struct pnb_library {
    char dir[PNB_LIBRARY_PATH_MAX];
    char description[256];            /* the index's, "" when none; cut like a segment's */
    int nclips, nsegments;
    pnb_library_clip *clips;          /* (nclips), owned */
    pnb_library_segment *segments;    /* (nsegments), owned */
    int nproblems;
    char **problems;                  /* (nproblems) one line each, owned */
} pnb_library;

/* Loads dir/index.json into lib (zeroed first; free with
 * pnb_library_free, also after a failure).  Returns 0, with any bad
 * entries in lib->problems, or -1 when the index itself cannot be used. */
int pnb_library_load(pnb_library *lib, const char *dir, pnb_map_resolver resolve, void *user,
                     pnb_err *err);
void pnb_library_free(pnb_library *lib);

/* As pnb_library_load, but a clip of prev (a library loaded before from
 * the same folder, or NULL) whose file has not changed since (device,
 * inode, size and modification time) and that uses the same joint map is
 * shared with prev instead of read and mapped again: a reload after one
 * clip was added reads that one clip.  prev is not changed (but for the
 * reference counts) and may be freed before or after lib. */
int pnb_library_load_from(pnb_library *lib, const char *dir, pnb_map_resolver resolve,
                          void *user, const pnb_library *prev, pnb_err *err);

/* Bytes of clip files a pnb_library_load_from(dir, prev) would read (those
 * it cannot copy from prev), or -1 when the index cannot be read: what a
 * reload costs before it starts. */
long long pnb_library_unread_bytes(const char *dir, const pnb_library *prev);

/* Adds the whole file at path (as given; lib->dir is not prefixed when it
 * is "") as segment `name` to lib (zeroed or loaded), with joint map `map`
 * (NULL: recognised).  For `pnbridge connect`.  Returns the segment's
 * index, or -1 with err. */
int pnb_library_add(pnb_library *lib, const char *path, const char *name, const char *map,
                    pnb_map_resolver resolve, void *user, pnb_err *err);

/* Index of the segment called name, or -1. */
int pnb_library_find(const pnb_library *lib, const char *name);

/* 1 when s is a good segment name (1-63 of [a-z0-9_-]), else 0. */
int pnb_library_name_ok(const char *s);
/* 1 when s is a good "file": relative, no ".." component, under 500 bytes. */
int pnb_library_file_ok(const char *s);
/* The file at path, NUL-terminated, in a buffer the caller frees; NULL
 * with err when it cannot be read or is over 4 MiB. */
char *pnb_library_read_text(const char *path, size_t *len, pnb_err *err);
/* The file at path parsed as JSON (any value), for the caller to free
 * with cJSON_Delete; NULL with err when it cannot be read or is not JSON. */
struct cJSON *pnb_library_parse_file(const char *path, pnb_err *err);

/* The library folder the bridge reads: lib (NULL or "": the default,
 * recordings/kata) where it has an index.json as given, else next to the
 * executable (pnb_find_shipped), else lib as given. */
void pnb_library_find_dir(const char *lib, char *out, size_t cap);

/* The segment's clip. */
const pnb_library_clip *pnb_library_segment_clip(const pnb_library *lib, int seg);

#endif
