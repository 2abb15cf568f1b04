/* Replays the fuzz inputs kept in the repository through the fuzz targets
 * (tests/fuzz/targets.c, compiled here as plain C without libFuzzer):
 * every file of tests/fuzz/regress/<target>/ (inputs that once crashed)
 * and tests/fuzz/corpus/<target>/ (the seeds).  A target aborts on a
 * broken invariant, which fails this test; it also fails when a target
 * has no input at all, so the replay can never silently become empty.
 */
#include <dirent.h>

#include "tests/support/check.h"
#include "tests/fuzz/targets.c"

static int read_all(const char *path, size_t size, uint8_t **out)
{
    FILE *f = fopen(path, "rb");
    if (!f) return -1;
    uint8_t *buf = malloc(size ? size : 1);
    size_t got = buf ? fread(buf, 1, size, f) : 0;
    fclose(f);
    if (!buf || got != size) {
        free(buf);
        return -1;
    }
    *out = buf;
    return 0;
}

/* Runs every regular file of dir through fn; returns how many ran, or -1
 * when a file cannot be read.  A missing directory runs none. */
static int replay_dir(const char *dir, fuzz_fn fn)
{
    DIR *d = opendir(dir);
    if (!d) return 0;
    int ran = 0;
    struct dirent *e;
    while ((e = readdir(d)) != NULL) {
        if (e->d_name[0] == '.') continue;
        char path[4096];
        if (snprintf(path, sizeof path, "%s/%s", dir, e->d_name) >= (int)sizeof path) continue;
        struct stat st;
        if (stat(path, &st) != 0 || !S_ISREG(st.st_mode)) continue;
        uint8_t *buf = NULL;
        size_t len = (size_t)st.st_size;
        if (read_all(path, len, &buf) < 0) {
            fprintf(stderr, "cannot read %s\n", path);
            ran = -1;
            break;
        }
        /* Named first, so that an abort shows which input it was. */
        printf("  %s\n", path);
        fflush(stdout);
        fn(buf, len);
        free(buf);
        ran++;
    }
    closedir(d);
    return ran;
}

int main(void)
{
    const char *src = getenv("PNB_SOURCE_DIR");
    if (!src || !src[0]) src = ".";
    for (size_t i = 0; i < fuzz_target_count; i++) {
        char dir[4096];
        int total = 0;
        const char *kinds[] = {"regress", "corpus"};
        for (size_t k = 0; k < PNB_ARRAY_LEN(kinds); k++) {
            snprintf(dir, sizeof dir, "%s/tests/fuzz/%s/%s", src, kinds[k],
                     fuzz_targets[i].name);
            int ran = replay_dir(dir, fuzz_targets[i].fn);
            CHECK_MSG(ran >= 0, "%s: a file could not be read", dir);
            if (ran > 0) total += ran;
            printf("%s/%s: %d inputs\n", kinds[k], fuzz_targets[i].name, ran);
        }
        CHECK_MSG(total > 0, "target %s has no inputs", fuzz_targets[i].name);
    }
    return check_summary("test_fuzz_regress");
}
