#include "tests/support/bridge_client.h"

#include "tests/support/splice_fixture.h"

int bc_wait_run(pc_proc *p)
{
    char buf[8192];
    for (int i = 0; i < 1500; i++) {
        pc_read_stderr(p, buf, sizeof buf);
        const char *s = strstr(buf, "binary on 127.0.0.1:");
        if (s) return atoi(s + strlen("binary on 127.0.0.1:"));
        pc_sleep_ms(10);
    }
    fprintf(stderr, "run did not start:\n%s\n", buf);
    return -1;
}

int bc_control(int port, const char *req, char *buf, size_t cap)
{
    int fd = pc_connect(port, 0);
    if (fd < 0) return -1;
    size_t n = strlen(req);
    if (write(fd, req, n) != (ssize_t)n || write(fd, "\n", 1) != 1) {
        close(fd);
        return -1;
    }
    size_t got = 0;
    while (got + 1 < cap) {
        struct pollfd p = {fd, POLLIN, 0};
        if (poll(&p, 1, 5000) <= 0) break;
        ssize_t r = read(fd, buf + got, cap - 1 - got);
        if (r <= 0) break;
        got += (size_t)r;
        if (memchr(buf, '\n', got)) break;
    }
    buf[got] = 0;
    close(fd);
    return got ? 0 : -1;
}

int splice_rig_start(splice_rig *r, int play_port, const char *model, const char *library,
                     const char *const *extra)
{
    memset(r, 0, sizeof *r);
    r->fb = r->fd = -1;
    char up[64], ctl[64], lst[64];
    snprintf(up, sizeof up, "127.0.0.1:%d", play_port);
    r->cport = pc_free_port(NULL);
    snprintf(ctl, sizeof ctl, "127.0.0.1:%d", r->cport);
    snprintf(lst, sizeof lst, "binary:127.0.0.1:%d", pc_free_port(NULL));
    const char *args[32] = {"run", "--upstream", up, "--listen", lst, "--control", ctl,
                            "--http", "off", "--model", model, "--library", library};
    int n = 13;
    for (int i = 0; extra && extra[i] && n < 31; i++) args[n++] = extra[i];
    args[n] = NULL;
    pc_release_ports();
    pc_spawn(&r->run, "splice_run", args, 0);
    r->bport = bc_wait_run(&r->run);
    if (r->bport <= 0) {
        pc_stop(&r->run, SIGTERM, 3000);
        return -1;
    }
    pc_sleep_ms(300);
    r->fb = pc_connect(r->bport, 0);
    r->fd = pc_connect(play_port, 0);
    pnb_err err = {0};
    r->db = pnb_axis_decoder_create(NULL, &err);
    r->dd = pnb_axis_decoder_create(NULL, &err);
    return r->fb >= 0 && r->fd >= 0 && r->db && r->dd ? 0 : -1;
}

int splice_rig_play(pc_proc *play, const char *tag, char *dir, size_t cap, int frames,
                    double rate)
{
    char take[1200], ptag[256];
    if (sf_library_dir(tag, dir, cap) != 0 ||
        snprintf(take, sizeof take, "%s/live.bvh", dir) >= (int)sizeof take ||
        sf_write_take(take, frames, rate, 0, PNB_LAYOUT_NODISP) != 0) {
        fprintf(stderr, "%s: cannot write the take in %s\n", tag, dir);
        return -1;
    }
    snprintf(ptag, sizeof ptag, "%s_play", tag);
    const char *args[] = {"play", "--port", "0", "--format", "binary", "--loop", take, NULL};
    return pc_spawn(play, ptag, args, 1);
}

void splice_rig_pump(splice_rig *r, int ms)
{
    uint64_t end = pc_now_ns() + (uint64_t)ms * 1000000ull;
    while (pc_now_ns() < end)
        pc_pump(2, (int[]){r->fb, r->fd}, (pnb_axis_decoder *[]){r->db, r->dd},
                (pc_stream *[]){&r->sb, &r->sd}, 5);
}

int splice_rig_stop(splice_rig *r)
{
    if (r->fb >= 0) close(r->fb);
    if (r->fd >= 0) close(r->fd);
    r->fb = r->fd = -1;
    return pc_stop(&r->run, SIGTERM, 10000);
}

void splice_rig_free(splice_rig *r)
{
    pc_stream_free(&r->sb);
    pc_stream_free(&r->sd);
    if (r->db) pnb_axis_decoder_destroy(r->db);
    if (r->dd) pnb_axis_decoder_destroy(r->dd);
    r->db = r->dd = NULL;
}
