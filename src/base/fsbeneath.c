/* Opening beneath a directory, never blocking: see fsbeneath.h. */
#define _GNU_SOURCE /* O_PATH, openat2 */
#include "src/base/fsbeneath.h"

#include <errno.h>
#include <fcntl.h>
#include <limits.h>
#include <stdint.h>
#include <string.h>
#include <sys/stat.h>
#include <sys/syscall.h>
#include <unistd.h>

#if defined(__linux__)
#include <linux/openat2.h>
#endif

#ifndef O_PATH
#define O_PATH 0 /* without it, directories are opened for reading */
#endif

static int fail(pnb_err *err, const char *path, int e, const char *why)
{
    pnb_err_set(err, "%s: %s", path, why ? why : strerror(e));
    errno = e;
    return -1;
}

static const char *why_of(int e)
{
    switch (e) {
    case ELOOP: return "is a symbolic link, which is not followed here";
    case EXDEV: return "leaves the folder (absolute, or with '..')";
    case ENXIO: return "is not a regular file";  /* a FIFO without a reader, a socket */
    default: return NULL;
    }
}

/* Whether path may be resolved beneath a directory at all: relative, and
 * no ".." component (openat2 would let one through that stays beneath;
 * the walk would not, so both refuse it alike). */
static int stays_beneath(const char *path)
{
    if (path[0] == '/') return 0;
    for (const char *s = path; *s;) {
        size_t n = strcspn(s, "/");
        if (n == 2 && s[0] == '.' && s[1] == '.') return 0;
        s += n;
        s += strspn(s, "/");
    }
    return 1;
}

/* The kernel's own resolver.  Returns the descriptor, -1 with errno, or -2
 * when the kernel (or the headers) have no openat2. */
static int open_kernel(int dirfd, const char *path, int flags, mode_t mode)
{
#if defined(SYS_openat2) && defined(RESOLVE_BENEATH)
    struct open_how how;
    memset(&how, 0, sizeof how);
    how.flags = (uint64_t)(unsigned)flags;
    how.mode = (flags & O_CREAT) ? mode : 0; /* openat2 refuses a mode otherwise */
    how.resolve = RESOLVE_BENEATH | RESOLVE_NO_SYMLINKS;
    long fd = syscall(SYS_openat2, dirfd, path, &how, sizeof how);
    if (fd >= 0) return (int)fd;
    return errno == ENOSYS ? -2 : -1;
#else
    (void)dirfd, (void)path, (void)flags, (void)mode;
    return -2;
#endif
}

/* The portable resolver: one component at a time, each directory opened
 * with O_NOFOLLOW and checked to be one, the last component opened with
 * O_NOFOLLOW too.  Returns the descriptor or -1 with errno. */
static int open_walk(int dirfd, const char *path, int flags, mode_t mode)
{
    int cur = dirfd, owned = 0;
    const char *s = path + strspn(path, "/");
    if (!*s) {
        errno = ENOENT;
        return -1;
    }
    for (;;) {
        size_t n = strcspn(s, "/");
        const char *next = s + n + strspn(s + n, "/");
        int last = *next == '\0';
        char name[NAME_MAX + 1];
        if (n > NAME_MAX) {
            if (owned) close(cur);
            errno = ENAMETOOLONG;
            return -1;
        }
        memcpy(name, s, n);
        name[n] = '\0';
        int fd;
        if (last) {
            fd = openat(cur, name, flags | O_NOFOLLOW, mode);
        } else {
            /* Without O_DIRECTORY, so that a symlink opens as itself and
             * is told apart from a file (ELOOP, not ENOTDIR). */
            fd = openat(cur, name, O_PATH | O_NOFOLLOW | O_CLOEXEC);
            struct stat st;
            st.st_mode = 0;
            if (fd >= 0 && (fstat(fd, &st) != 0 || !S_ISDIR(st.st_mode))) {
                int e = S_ISLNK(st.st_mode) ? ELOOP : ENOTDIR;
                close(fd);
                fd = -1;
                errno = e;
            }
        }
        int e = errno;
        if (owned) close(cur);
        if (fd < 0) {
            errno = e;
            return -1;
        }
        if (last) return fd;
        cur = fd;
        owned = 1;
        s = next;
    }
}

int pnb_fsb_open(int dirfd, const char *path, int flags, mode_t mode, unsigned how,
                 pnb_err *err)
{
    int trunc = flags & O_TRUNC, want_dir = flags & O_DIRECTORY;
    int only_path = O_PATH != 0 && (flags & O_PATH) == O_PATH;
    /* openat2 takes nothing else with O_PATH (open() would drop the rest). */
    int f = only_path ? (flags & (O_PATH | O_DIRECTORY | O_NOFOLLOW)) | O_CLOEXEC
                      : (flags & ~O_TRUNC) | O_NONBLOCK | O_NOCTTY | O_CLOEXEC;
    int fd;
    if (how & PNB_FSB_BENEATH) {
        if (!stays_beneath(path)) return fail(err, path, EXDEV, why_of(EXDEV));
        fd = (how & PNB_FSB_WALK) ? -2 : open_kernel(dirfd, path, f, mode);
        if (fd == -2) fd = open_walk(dirfd, path, f, mode);
    } else {
        fd = openat(dirfd, path, f, mode);
    }
    if (fd < 0) return fail(err, path, errno, why_of(errno));

    struct stat st;
    if (fstat(fd, &st) != 0) {
        int e = errno;
        close(fd);
        return fail(err, path, e, NULL);
    }
    /* A path the user typed may name a device (/dev/null, /dev/full) as
     * before; never a FIFO or socket, whose reads and writes can block. */
    int dev_ok = !(how & PNB_FSB_BENEATH) && (S_ISCHR(st.st_mode) || S_ISBLK(st.st_mode));
    if (want_dir ? !S_ISDIR(st.st_mode) : !S_ISREG(st.st_mode) && !dev_ok) {
        close(fd);
        if (S_ISLNK(st.st_mode)) return fail(err, path, ELOOP, why_of(ELOOP));
        return fail(err, path, EINVAL,
                    want_dir ? "is not a directory" : "is not a regular file");
    }
    /* A regular file never blocks, so the flag may go; an O_PATH
     * descriptor does no I/O and takes no F_SETFL. */
    if (!only_path) {
        int fl = fcntl(fd, F_GETFL);
        if (fl == -1 || fcntl(fd, F_SETFL, fl & ~O_NONBLOCK) == -1) {
            int e = errno;
            close(fd);
            return fail(err, path, e, NULL);
        }
    }
    if (trunc && S_ISREG(st.st_mode) && ftruncate(fd, 0) != 0) {
        int e = errno;
        close(fd);
        return fail(err, path, e, NULL);
    }
    return fd;
}
