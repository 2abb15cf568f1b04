#include "tests/support/check.h"

int check_pass_count, check_fail_count;

int check_summary(const char *name)
{
    printf("%s: %d passed, %d failed\n", name, check_pass_count, check_fail_count);
    return check_fail_count ? 1 : 0;
}

const char *check_shared_data(void)
{
    const char *d = getenv("PNB_SHARED_DATA");
    static char buf[4096];
    if (!d || !*d) d = "../shared/data";
    snprintf(buf, sizeof buf, "%s/README.md", d);
    FILE *f = fopen(buf, "r");
    if (!f) {
        printf("SKIP: shared data not found at %s\n", d);
        return NULL;
    }
    fclose(f);
    return d;
}
