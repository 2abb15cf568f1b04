/* Opening beneath a folder (src/base/fsbeneath.c) and the recorder's use of
 * it: a symlinked folder, a symlinked file, a symlink or FIFO under the
 * sidecar's temporary name, each planted in the record folder, must leave
 * everything outside it as it was, and nothing may block, not even for
 * `pnbridge record`'s own paths (the recorder and the raw capture).  Both resolvers
 * are run: the kernel's openat2 and the component walk.  An alarm turns a
 * blocked open into a failed test instead of a hung one. */
#define _GNU_SOURCE /* O_PATH */
#include <errno.h>
#include <fcntl.h>
#include <signal.h>
#include <stdio.h>
#include <sys/stat.h>
#include <unistd.h>

#include "net/rawcap.h"
#include "src/base/fsbeneath.h"
#include "src/splice/recorder.h"
#include "src/bvh/skeleton.h"
#include "tests/support/check.h"
#include "tests/support/util.h"

static char top[2048], root[2100], outside[2100];

static const char *at(const char *dir, const char *name)
{
    static char buf[4][4300];
    static int k;
    k = (k + 1) % 4;
    snprintf(buf[k], sizeof buf[k], "%s/%s", dir, name);
    return buf[k];
}

static void put(const char *path, const char *text)
{
    FILE *f = fopen(path, "w");
    if (f) {
        fputs(text, f);
        fclose(f);
    }
}

/* The files outside the record folder hold what they held, and no other
 * file appeared there. */
static void check_outside(const char *what)
{
    char *t = tu_slurp(at(outside, "target"), NULL);
    CHECK_MSG(t && strcmp(t, "keep\n") == 0, "%s: outside/target is \"%s\"", what,
              t ? t : "(gone)");
    free(t);
    CHECK_MSG(tu_file_size(at(outside, "evil.bvh")) < 0, "%s: outside/evil.bvh written", what);
    CHECK_MSG(tu_file_size(at(outside, "evil.json")) < 0, "%s: outside/evil.json written", what);
}

static void setup(void)
{
    mkdir(root, 0755);
    mkdir(outside, 0755);
    mkdir(at(root, "sub"), 0755);
    put(at(outside, "target"), "keep\n");
    put(at(root, "sub/old.bvh"), "old\n");
    unlink(at(root, "linkdir"));
    CHECK(symlink(outside, at(root, "linkdir")) == 0);
    unlink(at(root, "link.bvh"));
    CHECK(symlink(at(outside, "target"), at(root, "link.bvh")) == 0);
    unlink(at(root, "fifo"));
    CHECK(mkfifo(at(root, "fifo"), 0644) == 0);
}

static void test_open(unsigned how, const char *name)
{
    pnb_err err = {0};
    int dir = open(root, O_PATH | O_DIRECTORY | O_CLOEXEC);
    CHECK(dir >= 0);
    unlink(at(root, "sub/new.bvh"));

    /* A plain file beneath: created, blocking, truncated only when asked. */
    int fd = pnb_fsb_open(dir, "sub/new.bvh", O_WRONLY | O_CREAT | O_EXCL, 0644, how, &err);
    CHECK_MSG(fd >= 0, "%s: sub/new.bvh: %s", name, err.msg);
    if (fd >= 0) {
        CHECK((fcntl(fd, F_GETFL) & O_NONBLOCK) == 0);
        close(fd);
    }
    fd = pnb_fsb_open(dir, "sub//old.bvh", O_WRONLY | O_TRUNC, 0, how, &err);
    CHECK_MSG(fd >= 0, "%s: sub//old.bvh: %s", name, err.msg);
    if (fd >= 0) close(fd);
    CHECK_INT(tu_file_size(at(root, "sub/old.bvh")), 0);
    fd = pnb_fsb_open(dir, "sub", O_PATH | O_DIRECTORY, 0, how, &err);
    CHECK_MSG(fd >= 0, "%s: sub as a folder: %s", name, err.msg);
    if (fd >= 0) close(fd);

    /* A linked folder, a linked file (created, truncated, read), a way out. */
    fd = pnb_fsb_open(dir, "linkdir/evil.bvh", O_WRONLY | O_CREAT | O_EXCL, 0644, how, &err);
    CHECK_MSG(fd < 0 && errno == ELOOP, "%s: linkdir/evil.bvh: fd %d, %s", name, fd, err.msg);
    CHECK(strstr(err.msg, "symbolic link") != NULL);
    fd = pnb_fsb_open(dir, "link.bvh", O_WRONLY | O_CREAT | O_TRUNC, 0644, how, &err);
    CHECK_MSG(fd < 0 && errno == ELOOP, "%s: link.bvh truncated: fd %d, %s", name, fd, err.msg);
    fd = pnb_fsb_open(dir, "link.bvh", O_WRONLY | O_CREAT | O_EXCL, 0644, how, &err);
    CHECK_MSG(fd < 0 && errno == EEXIST, "%s: link.bvh excl: fd %d, %s", name, fd, err.msg);
    fd = pnb_fsb_open(dir, "link.bvh", O_RDONLY, 0, how, &err);
    CHECK_MSG(fd < 0 && errno == ELOOP, "%s: link.bvh read: fd %d", name, fd);
    fd = pnb_fsb_open(dir, "linkdir", O_PATH | O_DIRECTORY, 0, how, &err);
    CHECK_MSG(fd < 0, "%s: linkdir as a folder: fd %d", name, fd);
    fd = pnb_fsb_open(dir, "sub/../../outside/target", O_WRONLY | O_TRUNC, 0, how, &err);
    CHECK_MSG(fd < 0 && errno == EXDEV, "%s: '..' out: fd %d, %s", name, fd, err.msg);
    fd = pnb_fsb_open(dir, at(outside, "target"), O_WRONLY | O_TRUNC, 0, how, &err);
    CHECK_MSG(fd < 0 && errno == EXDEV, "%s: absolute: fd %d, %s", name, fd, err.msg);
    check_outside(name);

    /* A FIFO: refused at once, with no reader and with one. */
    fd = pnb_fsb_open(dir, "fifo", O_WRONLY | O_CREAT | O_TRUNC, 0644, how, &err);
    CHECK_MSG(fd < 0 && strstr(err.msg, "not a regular file"), "%s: fifo: fd %d, %s", name, fd,
              err.msg);
    int reader = open(at(root, "fifo"), O_RDONLY | O_NONBLOCK);
    fd = pnb_fsb_open(dir, "fifo", O_WRONLY | O_CREAT, 0644, how, &err);
    CHECK_MSG(fd < 0 && errno == EINVAL, "%s: fifo with a reader: fd %d, %s", name, fd, err.msg);
    if (reader >= 0) close(reader);
    fd = pnb_fsb_open(dir, "fifo", O_RDONLY, 0, how, &err);
    CHECK_MSG(fd < 0, "%s: fifo read: fd %d", name, fd);
    fd = pnb_fsb_open(dir, "sub", O_RDONLY, 0, how, &err);
    CHECK_MSG(fd < 0 && errno == EINVAL, "%s: a folder as a file: fd %d", name, fd);
    close(dir);
}

/* Without PNB_FSB_BENEATH: links followed and devices taken, as open()
 * would, but still never a FIFO. */
static void test_plain(void)
{
    pnb_err err = {0};
    int fd = pnb_fsb_open(AT_FDCWD, "/dev/null", O_WRONLY | O_TRUNC, 0, 0, &err);
    CHECK_MSG(fd >= 0, "/dev/null: %s", err.msg);
    if (fd >= 0) close(fd);
    fd = pnb_fsb_open(AT_FDCWD, at(root, "link.bvh"), O_RDONLY, 0, 0, &err);
    CHECK_MSG(fd >= 0, "a link followed: %s", err.msg);
    if (fd >= 0) close(fd);
    fd = pnb_fsb_open(AT_FDCWD, at(root, "fifo"), O_WRONLY | O_CREAT | O_TRUNC, 0644, 0, &err);
    CHECK_MSG(fd < 0, "a FIFO by its full path: fd %d", fd);
}

/* The recorder with a record folder: each planted name is refused, the
 * outside untouched; a plain take beneath still works. */
static void test_recorder(void)
{
    pnb_err err = {0};
    pnb_skeleton pn, skel;
    pnb_skeleton_builtin(&pn, PNB_SKEL_PN, PNB_LAYOUT_NODISP, &err);
    CHECK(pnb_recorder_skeleton(&skel, &pn, 0, &err) == 0);
    pnb_recorder_opts o = {.rate = 60, .beneath = root};
    pnb_recorder *r = NULL;

    CHECK_INT(pnb_recorder_open(&r, "linkdir/evil.bvh", &skel, &o, &err), -1);
    CHECK(strstr(err.msg, "symbolic link") != NULL);
    check_outside("recorder: linked folder");

    o.force = 1;
    CHECK_INT(pnb_recorder_open(&r, "link.bvh", &skel, &o, &err), -1);
    CHECK(strstr(err.msg, "symbolic link") != NULL);
    check_outside("recorder: linked .bvh with force");
    o.force = 0;

    /* The sidecar's temporary name as a link out: the take is refused and
     * leaves nothing (its .bvh removed again). */
    unlink(at(root, "a.json.tmp"));
    CHECK(symlink(at(outside, "target"), at(root, "a.json.tmp")) == 0);
    CHECK_INT(pnb_recorder_open(&r, "a.bvh", &skel, &o, &err), -1);
    CHECK_MSG(strstr(err.msg, "a.json.tmp") && strstr(err.msg, "symbolic link"), "%s", err.msg);
    CHECK(tu_file_size(at(root, "a.bvh")) < 0);
    check_outside("recorder: linked a.json.tmp");

    /* The same name as a FIFO: refused at once (the alarm catches a block). */
    unlink(at(root, "b.json.tmp"));
    CHECK(mkfifo(at(root, "b.json.tmp"), 0644) == 0);
    CHECK_INT(pnb_recorder_open(&r, "b.bvh", &skel, &o, &err), -1);
    CHECK_MSG(strstr(err.msg, "not a regular file") != NULL, "%s", err.msg);
    CHECK(tu_file_size(at(root, "b.bvh")) < 0);

    /* A take in a real subfolder: written, sidecar final. */
    unlink(at(root, "sub/take.bvh"));
    unlink(at(root, "sub/take.json"));
    CHECK_MSG(pnb_recorder_open(&r, "sub/take.bvh", &skel, &o, &err) == 0, "%s", err.msg);
    if (r) {
        CHECK_STR(pnb_recorder_sidecar_path(r), at(root, "sub/take.json"));
        float *v = tu_falloc((size_t)skel.nchannels);
        for (int i = 0; i < 10; i++) CHECK_INT(pnb_recorder_append(r, v, i, &err), 0);
        free(v);
        CHECK_INT(pnb_recorder_close(r, &err), 0);
        char *side = tu_slurp(at(root, "sub/take.json"), NULL);
        CHECK(side && strstr(side, "\"complete\":\ttrue") && strstr(side, "\"frames\":\t10"));
        free(side);
    }

    /* `pnbridge record` names its own paths (no record folder): a FIFO
     * there is refused at once too, for the take and the raw capture. */
    pnb_recorder_opts plain = {.rate = 60, .force = 1};
    CHECK_INT(pnb_recorder_open(&r, at(root, "fifo"), &skel, &plain, &err), -1);
    CHECK_MSG(strstr(err.msg, "not a regular file") != NULL, "%s", err.msg);
    net_rawcap_writer w;
    CHECK_INT(net_rawcap_writer_open(&w, at(root, "fifo"), &err), -1);
    CHECK_MSG(strstr(err.msg, "not a regular file") != NULL, "%s", err.msg);
    pnb_skeleton_free(&skel);
    pnb_skeleton_free(&pn);
}

int main(void)
{
    const char *t = getenv("PNB_TEST_TMP");
    snprintf(top, sizeof top, "%s/fsbeneath.%d", t && *t ? t : "/tmp", (int)getpid());
    if (t && *t) mkdir(t, 0755);
    mkdir(top, 0755);
    snprintf(root, sizeof root, "%s/rec", top);
    snprintf(outside, sizeof outside, "%s/outside", top);
    alarm(20);
    setup();
    test_open(PNB_FSB_BENEATH, "openat2");
    test_open(PNB_FSB_BENEATH | PNB_FSB_WALK, "walk");
    test_plain();
    test_recorder();
    char cmd[4400];
    snprintf(cmd, sizeof cmd, "rm -rf '%s'", top);
    if (system(cmd) != 0) fprintf(stderr, "could not remove %s\n", top);
    return check_summary("test_fsbeneath");
}
