/* The NATS address and kata library targets (see targets.h).  Part of
 * targets.c, which #includes this file before its table of targets (so
 * FUZZ_CHECK, fuzz_fail, fuzz_tmpdir and write_file come from there). */
#include <limits.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

#include "src/base/natsurl.h"
#include "src/bvh/jointmap.h"
#include "src/splice/libedit.h"
#include "src/splice/library.h"

/* ---- NATS addresses ------------------------------------------------------- */

static int nats_token_char(char c)
{
    return (c >= 'a' && c <= 'z') || (c >= 'A' && c <= 'Z') || (c >= '0' && c <= '9') ||
           c == '_' || c == '-';
}

int fuzz_natsurl(const uint8_t *data, size_t size)
{
    if (size < 1) return 0;
    size_t cap = 2u + data[0] % 80u;
    char *s = malloc(size);
    FUZZ_CHECK(s != NULL);
    memcpy(s, data + 1, size - 1);
    s[size - 1] = '\0';

    /* The subject token: the header's rule, whatever the name. */
    char tok[82];
    memset(tok, 'X', sizeof tok);
    size_t n = pnb_nats_token(s, tok, cap);
    FUZZ_CHECK(n >= 1 && n < cap && n <= PNB_NATS_TOKEN_MAX - 1);
    FUZZ_CHECK(strlen(tok) == n);
    for (size_t i = 0; i < n; i++) FUZZ_CHECK(nats_token_char(tok[i]));

    pnb_nats_url u;
    pnb_err err = {0};
    if (pnb_nats_url_parse("--publish", s, &u, &err) != 0) {
        FUZZ_CHECK(err.msg[0] != '\0');
        free(s);
        return 0;
    }
    FUZZ_CHECK(pnb_nats_url_is(s));
    FUZZ_CHECK(u.port >= 1 && u.port <= 65535 && u.host[0] != '\0');
    FUZZ_CHECK(u.prefix[0] != '\0' && u.prefix[0] != '.');
    for (const char *p = u.prefix; *p; p++)
        FUZZ_CHECK(*p == '.' ? p[1] != '.' && p[1] != '\0' : nats_token_char(*p));

    /* The display must not depend on the password at all: a search for the
     * password in it would be defeated by one that is also a piece of the
     * rest ("e:@cret@cret" shows "e:***@cret:4222"). */
    char shown[PNB_NATS_URL_MAX], other[PNB_NATS_URL_MAX];
    pnb_nats_url_display(&u, shown, sizeof shown);
    pnb_nats_url v = u;
    snprintf(v.pass, sizeof v.pass, "%s", u.pass[0] == 'q' ? "z" : "q");
    pnb_nats_url_display(&v, other, sizeof other);
    FUZZ_CHECK(strcmp(shown, other) == 0);

    /* The server alone reads back as the same server, with no credentials. */
    char server[PNB_NATS_URL_MAX];
    pnb_nats_url_server(&u, server, sizeof server);
    pnb_nats_url w;
    if (pnb_nats_url_parse("--publish", server, &w, &err) != 0) {
        fprintf(stderr, "server '%s' of '%s' does not parse: %s\n", server, s, err.msg);
        fuzz_fail(__FILE__, __LINE__, "the server reads back");
    }
    FUZZ_CHECK(w.tls == u.tls && w.port == u.port && strcmp(w.host, u.host) == 0);
    FUZZ_CHECK(w.user[0] == '\0' && w.pass[0] == '\0');
    free(s);
    return 0;
}

/* ---- kata library ----------------------------------------------------------- */

static char lib_dir[PATH_MAX];
static pnb_motion lib_take;

static void lib_path(char *out, size_t cap, const char *leaf)
{
    int w = snprintf(out, cap, "%s/%s", lib_dir, leaf);
    FUZZ_CHECK(w > 0 && (size_t)w < cap);
}

static void lib_cleanup(void)
{
    static const char *const leaves[] = {"index.json", "a.bvh", "b.bvh", "zzfuzz.bvh"};
    char p[PATH_MAX + 32];
    for (size_t i = 0; i < PNB_ARRAY_LEN(leaves); i++) {
        lib_path(p, sizeof p, leaves[i]);
        unlink(p);
    }
    rmdir(lib_dir);
    pnb_motion_free(&lib_take);
}

/* A private folder with two tiny clips of the built-in PN skeleton (4 and 6
 * frames, still), which the index under test may name as a.bvh and b.bvh. */
static void lib_setup(void)
{
    if (lib_dir[0]) return;
    fuzz_tmpdir("lib", lib_dir);
    atexit(lib_cleanup);
    static const struct { const char *leaf; int frames; double rate; } clips[] = {
        {"a.bvh", 4, 120}, {"b.bvh", 6, 60}};
    char p[PATH_MAX + 32];
    for (size_t i = 0; i < PNB_ARRAY_LEN(clips); i++) {
        pnb_motion m;
        memset(&m, 0, sizeof m);
        FUZZ_CHECK(pnb_skeleton_builtin(&m.skel, PNB_SKEL_PN, PNB_LAYOUT_NODISP, NULL) == 0);
        m.nframes = clips[i].frames;
        m.rate = clips[i].rate;
        m.frame_time = 1.0 / m.rate;
        m.values = calloc((size_t)m.nframes * (size_t)m.skel.nchannels, sizeof(float));
        FUZZ_CHECK(m.values != NULL);
        for (int k = 0; k < m.nframes; k++) m.values[(size_t)k * (size_t)m.skel.nchannels + 1] = (float)k;
        lib_path(p, sizeof p, clips[i].leaf);
        pnb_err err = {0};
        FUZZ_CHECK(pnb_bvh_write_file(p, &m, &err) == 0);
        if (i == 0) lib_take = m;
        else pnb_motion_free(&m);
    }
}

/* The joint maps of the source tree: $PNB_SOURCE_DIR/model/maps under CTest,
 * else where pnb_jointmap_find looks (build-fuzz/../model/maps for run.sh). */
static int lib_resolve(void *user, const char *name, char *path, size_t cap, pnb_err *err)
{
    (void)user;
    const char *src = getenv("PNB_SOURCE_DIR");
    if (src && src[0] && pnb_library_name_ok(name)) {
        int w = snprintf(path, cap, "%s/model/maps/%s.json", src, name);
        if (w > 0 && (size_t)w < cap && access(path, R_OK) == 0) return 0;
    }
    return pnb_jointmap_find(name, path, cap, err);
}

static void lib_check_same_segment(const pnb_library_segment *a, const pnb_library_segment *b)
{
    FUZZ_CHECK(strcmp(a->name, b->name) == 0 && strcmp(a->file, b->file) == 0);
    FUZZ_CHECK(a->start == b->start && a->end == b->end && a->ntags == b->ntags);
    for (int t = 0; t < a->ntags; t++) FUZZ_CHECK(strcmp(a->tags[t], b->tags[t]) == 0);
    FUZZ_CHECK(strcmp(a->description, b->description) == 0);
}

int fuzz_library(const uint8_t *data, size_t size)
{
    lib_setup();
    char index[PATH_MAX + 32];
    lib_path(index, sizeof index, "index.json");
    write_file(index, data, size);

    pnb_library lib;
    pnb_err err = {0};
    if (pnb_library_load(&lib, lib_dir, lib_resolve, NULL, &err) != 0) {
        FUZZ_CHECK(err.msg[0] != '\0');
        pnb_library_free(&lib);
        return 0;
    }
    FUZZ_CHECK(lib.nsegments >= 0 && lib.nsegments <= PNB_LIBRARY_MAX_SEGMENTS);
    for (int i = 0; i < lib.nsegments; i++) {
        const pnb_library_segment *g = &lib.segments[i];
        FUZZ_CHECK(pnb_library_name_ok(g->name) && pnb_library_find(&lib, g->name) == i);
        const pnb_library_clip *c = pnb_library_segment_clip(&lib, i);
        FUZZ_CHECK(c != NULL);
        FUZZ_CHECK(g->start >= 0 && g->end - g->start >= 2 && g->end <= c->motion.nframes);
    }
    pnb_libentry *ents = NULL;
    int nents = 0;
    if (pnb_libedit_entries(lib_dir, &ents, &nents, &err) == 0)
        FUZZ_CHECK(nents >= lib.nsegments);
    free(ents);
    pnb_libcheck_limits lim;
    pnb_libcheck_limits_default(&lim);
    (void)pnb_libedit_check(&lib, &lim, NULL, NULL);

    /* The writer's round trip: an accepted library with one segment added
     * through libedit loads again with every segment it had, unchanged,
     * and the new one last. */
    const char *tags[] = {"fuzz"};
    pnb_libadd a = {"zzfuzz", 1, 4, NULL, "added", tags, 1, 0};
    char leaf[96];
    if (pnb_libedit_add(lib_dir, &lib_take, &a, leaf, sizeof leaf, &err) == 0) {
        pnb_library back;
        if (pnb_library_load(&back, lib_dir, lib_resolve, NULL, &err) != 0) {
            fprintf(stderr, "the index libedit wrote does not load: %s\n", err.msg);
            fuzz_fail(__FILE__, __LINE__, "the written library loads");
        }
        FUZZ_CHECK(strcmp(back.description, lib.description) == 0);
        /* An add refuses an index that holds the most segments already,
         * so there is room for the new one. */
        FUZZ_CHECK(back.nsegments == lib.nsegments + 1);
        for (int i = 0; i < lib.nsegments; i++)
            lib_check_same_segment(&lib.segments[i], &back.segments[i]);
        const pnb_library_segment *g = &back.segments[lib.nsegments];
        FUZZ_CHECK(strcmp(g->name, "zzfuzz") == 0 && strcmp(g->file, leaf) == 0);
        FUZZ_CHECK(g->start == 0 && g->end == 3 && g->ntags == 1);
        pnb_library_free(&back);
        char p[PATH_MAX + 128];
        int w = snprintf(p, sizeof p, "%s/%s", lib_dir, leaf);
        FUZZ_CHECK(w > 0 && (size_t)w < sizeof p);
        unlink(p);
    }
    pnb_library_free(&lib);
    return 0;
}
