/* The test library itself (tests/support): pc_free_port gives different
 * ports while it holds them and frees them on release, a port handed over
 * can be listened on, tu_slurp and tu_file_size read what a file holds,
 * and pc_wait_line sees a whole line and a child that exits first. */
#include "tests/support/check.h"
#include "tests/support/play_client.h"
#include "tests/support/util.h"

/* Whether a loopback socket can bind port now. */
static int can_bind(int port)
{
    int fd = socket(AF_INET, SOCK_STREAM, 0);
    struct sockaddr_in a;
    memset(&a, 0, sizeof a);
    a.sin_family = AF_INET;
    a.sin_port = htons((uint16_t)port);
    a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    int ok = fd >= 0 && bind(fd, (struct sockaddr *)&a, sizeof a) == 0;
    if (fd >= 0) close(fd);
    return ok;
}

static void test_ports(void)
{
    int p[6];
    for (int i = 0; i < 6; i++) p[i] = pc_free_port(NULL);
    for (int i = 0; i < 6; i++) {
        CHECK(p[i] > 0);
        for (int j = 0; j < i; j++) CHECK_MSG(p[i] != p[j], "ports %d and %d are both %d", j, i, p[i]);
    }
    CHECK_MSG(!can_bind(p[0]), "port %d is held until the release", p[0]);
    pc_release_ports();
    for (int i = 0; i < 6; i++) CHECK_MSG(can_bind(p[i]), "port %d is free after the release", p[i]);

    int fd = -1, port = pc_free_port(&fd);
    CHECK(port > 0 && fd >= 0);
    CHECK_INT(listen(fd, 1), 0);
    int c = pc_connect(port, 0);
    CHECK_MSG(c >= 0, "a connection to the handed-over port %d", port);
    if (c >= 0) close(c);
    close(fd);
}

static void test_files(void)
{
    char path[1100];
    snprintf(path, sizeof path, "%s/support.%d.txt", pc_tmpdir(), (int)getpid());
    FILE *f = fopen(path, "wb");
    CHECK(f != NULL);
    if (!f) return;
    fwrite("two\nlines\0x", 1, 11, f);
    fclose(f);
    size_t len = 0;
    char *t = tu_slurp(path, &len);
    CHECK(t != NULL);
    CHECK_INT(len, 11);
    CHECK(t && memcmp(t, "two\nlines\0x", 11) == 0 && t[11] == '\0');
    free(t);
    CHECK_INT(tu_file_size(path), 11);
    unlink(path);
    CHECK(tu_slurp(path, &len) == NULL);
    CHECK_INT(tu_file_size(path), -1);
    float *z = tu_falloc(0);
    CHECK(z != NULL && z[0] == 0.0f);
    free(z);
}

static void test_wait_line(void)
{
    /* `pnbridge --version` prints on stdout, which pc_spawn sends to
     * /dev/null; an unknown command prints its usage on stderr and exits. */
    pc_proc p;
    const char *bad[] = {"no-such-command", NULL};
    if (pc_spawn(&p, "support_usage", bad, 0) != 0) {
        CHECK_MSG(0, "cannot start %s", pc_binary());
        return;
    }
    CHECK_INT(pc_wait_line(&p, "Usage:", 5000), 0);
    CHECK_INT(pc_wait(&p, 5000), 2);
    CHECK_INT(pc_spawn(&p, "support_gone", bad, 0), 0);
    CHECK_INT(pc_wait_line(&p, "a line that never comes", 5000), -1);
    CHECK_MSG(p.reaped, "the child that exited first is reaped");
}

int main(void)
{
    signal(SIGPIPE, SIG_IGN);
    test_ports();
    test_files();
    test_wait_line();
    return check_summary("test_support");
}
