/* Raw captures (net/rawcap.h): round trip, exact bytes on disk, a capture
 * cut off by a crash, damage, ordering, and rewind. */
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>

#include "net/rawcap.h"
#include "tests/support/check.h"

static char path[1024];

static void tmp_path(const char *name)
{
    const char *t = getenv("PNB_TEST_TMP");
    const char *dir = t && *t ? t : "/tmp";
    mkdir(dir, 0777);
    snprintf(path, sizeof path, "%s/%s", dir, name);
}

static long file_size(const char *p)
{
    FILE *f = fopen(p, "rb");
    if (!f) return -1;
    fseek(f, 0, SEEK_END);
    long n = ftell(f);
    fclose(f);
    return n;
}

static void truncate_to(const char *p, long n)
{
    FILE *f = fopen(p, "rb");
    static uint8_t buf[1 << 16];
    size_t got = f ? fread(buf, 1, sizeof buf, f) : 0;
    if (f) fclose(f);
    f = fopen(p, "wb");
    if (f) {
        fwrite(buf, 1, (size_t)n < got ? (size_t)n : got, f);
        fclose(f);
    }
}

static void test_round_trip(void)
{
    pnb_err err = {0};
    net_rawcap_writer w;
    tmp_path("rawcap_rt.bin");
    CHECK_INT(net_rawcap_writer_open(&w, path, &err), 0);
    uint8_t data[300];
    for (int i = 0; i < 300; i++) data[i] = (uint8_t)(i * 37 + 5);
    /* Record r: r+1 bytes at 1000 + r * 8333333 ns. */
    for (int r = 0; r < 100; r++)
        CHECK_INT(net_rawcap_writer_append(&w, 1000 + (uint64_t)r * 8333333u, data,
                                           (size_t)r + 1, &err), 0);
    /* A time that goes back is raised to the previous one. */
    CHECK_INT(net_rawcap_writer_append(&w, 5, data, 3, &err), 0);
    CHECK_INT(net_rawcap_writer_append(&w, 0, data, 0, &err), -1);
    CHECK_MSG(strstr(err.msg, "0 bytes") != NULL, "empty record message: %s", err.msg);
    CHECK_INT(w.records, 101);
    CHECK_INT(net_rawcap_writer_close(&w, &err), 0);
    long want = 8 + 101 * 12 + 100 * 101 / 2 + 3;
    CHECK_INT(file_size(path), want);

    /* The bytes on disk are the documented format. */
    FILE *f = fopen(path, "rb");
    uint8_t head[8 + 12 + 1];
    CHECK_INT(f ? fread(head, 1, sizeof head, f) : 0, sizeof head);
    if (f) fclose(f);
    CHECK(memcmp(head, "PNBRAW1\n", 8) == 0);
    CHECK_INT(head[8] | head[9] << 8 | head[10] << 16, 1000); /* u64 LE t_ns */
    CHECK_INT(head[16] | head[17] << 8, 1);                   /* u32 LE len */
    CHECK_INT(head[20], data[0]);

    net_rawcap_reader r;
    CHECK_INT(net_rawcap_reader_open(&r, path, &err), 0);
    for (int pass = 0; pass < 2; pass++) {
        uint64_t t;
        const uint8_t *d;
        size_t n;
        int ok = 1, count = 0, rc;
        uint64_t last = 0;
        while ((rc = net_rawcap_reader_next(&r, &t, &d, &n, &err)) == 1) {
            if (count < 100)
                ok &= t == 1000 + (uint64_t)count * 8333333u && n == (size_t)count + 1 &&
                      memcmp(d, data, n) == 0;
            else ok &= t == last && n == 3; /* the raised record */
            last = t;
            count++;
        }
        CHECK_INT(rc, 0);
        CHECK_INT(count, 101);
        CHECK_MSG(ok, "pass %d: records differ", pass);
        CHECK_INT(r.truncated, 0);
        CHECK_INT(net_rawcap_reader_rewind(&r, &err), 0);
    }
    net_rawcap_reader_close(&r);
}

static void test_truncated_and_damaged(void)
{
    pnb_err err = {0};
    net_rawcap_writer w;
    tmp_path("rawcap_cut.bin");
    CHECK_INT(net_rawcap_writer_open(&w, path, &err), 0);
    uint8_t data[10] = {1, 2, 3, 4, 5, 6, 7, 8, 9, 10};
    for (int r = 0; r < 3; r++) net_rawcap_writer_append(&w, (uint64_t)r, data, 10, &err);
    net_rawcap_writer_close(&w, &err);
    long full = file_size(path);
    CHECK_INT(full, 8 + 3 * 22);

    /* Cut inside the last payload, then inside the last header: the two
     * complete records survive and the cut is reported. */
    long cuts[2] = {full - 4, full - 22 + 5};
    for (int c = 0; c < 2; c++) {
        truncate_to(path, cuts[c]);
        net_rawcap_reader r;
        CHECK_INT(net_rawcap_reader_open(&r, path, &err), 0);
        uint64_t t;
        const uint8_t *d;
        size_t n;
        int count = 0, rc;
        while ((rc = net_rawcap_reader_next(&r, &t, &d, &n, &err)) == 1) count++;
        CHECK_INT(rc, 0);
        CHECK_INT(count, 2);
        CHECK_INT(r.truncated, 1);
        net_rawcap_reader_close(&r);
    }

    /* Not a capture. */
    tmp_path("rawcap_bad.bin");
    FILE *f = fopen(path, "wb");
    if (f) {
        fputs("HIERARCHY\n", f);
        fclose(f);
    }
    net_rawcap_reader r;
    CHECK_INT(net_rawcap_reader_open(&r, path, &err), -1);
    CHECK_MSG(strstr(err.msg, "not a raw capture") != NULL, "message: %s", err.msg);
    CHECK(r.f == NULL);

    /* A zero length and a time that goes backwards are damage. */
    static const uint8_t zero_len[] = {'P', 'N', 'B', 'R', 'A', 'W', '1', '\n',
                                       0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0};
    static const uint8_t backwards[] = {'P', 'N', 'B', 'R', 'A', 'W', '1', '\n',
                                        9, 0, 0, 0, 0, 0, 0, 0, 1, 0, 0, 0, 'a',
                                        8, 0, 0, 0, 0, 0, 0, 0, 1, 0, 0, 0, 'b'};
    const uint8_t *cases[2] = {zero_len, backwards};
    size_t sizes[2] = {sizeof zero_len, sizeof backwards};
    const char *want[2] = {"bad length 0", "goes back in time"};
    for (int c = 0; c < 2; c++) {
        f = fopen(path, "wb");
        if (f) {
            fwrite(cases[c], 1, sizes[c], f);
            fclose(f);
        }
        CHECK_INT(net_rawcap_reader_open(&r, path, &err), 0);
        uint64_t t;
        const uint8_t *d;
        size_t n;
        int rc;
        while ((rc = net_rawcap_reader_next(&r, &t, &d, &n, &err)) == 1) {
        }
        CHECK_INT(rc, -1);
        CHECK_MSG(strstr(err.msg, want[c]) != NULL, "case %d: message: %s", c, err.msg);
        net_rawcap_reader_close(&r);
    }
    CHECK_INT(net_rawcap_writer_open(&w, "/nonexistent-dir/x.bin", &err), -1);
    CHECK_INT(net_rawcap_writer_close(&w, &err), 0); /* zeroed: a no-op */
}

int main(void)
{
    test_round_trip();
    test_truncated_and_damaged();
    return check_summary("test_rawcap");
}
