/* Writes the seed corpora of tests/fuzz/corpus/<target>/ with the
 * project's own encoders and model writer (nothing from the shared data).
 * Each seed carries the option bytes its target expects (targets.h).
 *   tests/fuzz/run.sh --seeds     (builds and runs this, then exits)
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>

#include "model/checkpoint.h"
#include "src/axis/axis.h"

static const char *root;

static void put(const char *target, const char *name, const void *pre, size_t npre,
                const void *data, size_t n)
{
    char path[4096];
    snprintf(path, sizeof path, "%s/tests/fuzz/corpus/%s", root, target);
    mkdir(path, 0777);
    snprintf(path, sizeof path, "%s/tests/fuzz/corpus/%s/%s", root, target, name);
    FILE *f = fopen(path, "wb");
    if (!f || fwrite(pre, 1, npre, f) != npre || fwrite(data, 1, n, f) != n || fclose(f)) {
        fprintf(stderr, "cannot write %s\n", path);
        exit(1);
    }
}

static void put_str(const char *target, const char *name, const char *pre, size_t npre,
                    const char *s)
{
    put(target, name, pre, npre, s, strlen(s));
}

static const char tiny_bvh[] =
    "HIERARCHY\n"
    "ROOT Hips\n{\n\tOFFSET 0 90 0\n"
    "\tCHANNELS 6 Xposition Yposition Zposition Yrotation Xrotation Zrotation\n"
    "\tJOINT Spine\n\t{\n\t\tOFFSET 0 10.5 -0.25\n\t\tCHANNELS 3 Zrotation Xrotation Yrotation\n"
    "\t\tEnd Site\n\t\t{\n\t\t\tOFFSET 0 5 0\n\t\t}\n\t}\n"
    "\tJOINT Fixed\n\t{\n\t\tOFFSET 1 0 0\n\t\tCHANNELS 0\n"
    "\t\tEnd site\n\t\t{\n\t\t\tOFFSET 1e1 0 0\n\t\t}\n\t}\n}\n"
    "MOTION\nFrames: 2\nFrame Time: 0.0083333\n"
    "0 90 0 0 0 0 1.5 -2 3\n"
    "0.25 90.5 -1e-3 10 20 30 4 5 6\n";

static void bvh_seeds(void)
{
    put_str("bvh", "tiny.bvh", "", 0, tiny_bvh);
    put_str("bvh", "lenient_cut.bvh", "", 0,
            "HIERARCHY\r\nROOT A\r\n{\r\nOFFSET 0 0 0\r\nCHANNELS 3 Xrotation Yrotation Zrotation\r\n"
            "End Site\r\n{\r\nOFFSET 0 1 0\r\n}\r\n}\r\nMOTION\r\nFrames: 003\r\n"
            "Frame Time: 0.04\r\n1 2 3\r\n4 5 6\r\n7 8");
}

static void axis_seeds(void)
{
    float v[9];
    for (int i = 0; i < 9; i++) v[i] = (float)i * 1.25f - 3.0f;
    pnb_axis_frame f;
    memset(&f, 0, sizeof f);
    f.avatar_index = 0;
    snprintf(f.avatar_name, sizeof f.avatar_name, "Avatar00");
    f.values = v;
    unsigned char buf[4096];
    static const struct {
        pnb_axis_format fmt;
        int n, disp, ref;
        const char *name;
        unsigned char opt;
    } kinds[] = {
        {PNB_AXIS_TEXT, 3, 0, 0, "text3", 0x00},
        {PNB_AXIS_BINARY, 6, 1, 0, "bin6", 0x10},
        {PNB_AXIS_BINARY_OLD, 9, 1, 1, "old9", 0x02},
    };
    unsigned char all[8192];
    size_t alln = 0;
    for (size_t k = 0; k < sizeof kinds / sizeof kinds[0]; k++) {
        pnb_axis_encoder e;
        pnb_axis_encoder_init(&e, kinds[k].fmt);
        f.nvalues = kinds[k].n;
        f.with_disp = kinds[k].disp;
        f.with_reference = kinds[k].ref;
        size_t n = 0;
        for (int rep = 0; rep < 2; rep++) {
            long w = pnb_axis_encode(&e, &f, buf + n, sizeof buf - n);
            if (w < 0) exit(1);
            n += (size_t)w;
        }
        unsigned char pre[2] = {kinds[k].opt, (unsigned char)(17 * k + 3)};
        put("axis", kinds[k].name, pre, 2, buf, n);
        /* The UDP target takes the same layout: options, then the seed
         * that cuts the stream into datagrams. */
        put("udp", kinds[k].name, pre, 2, buf, n);
        memcpy(all + alln, buf, n);
        alln += n;
        all[alln++] = 'x'; /* garbage between frames */
    }
    unsigned char pre[2] = {0x08, 0x5a};
    put("axis", "mixed", pre, 2, all, alln);
    put("udp", "mixed", pre, 2, all, alln);
    unsigned char small[2] = {0x80, 0x5a};
    put("udp", "mixed-small", small, 2, all, alln);
}

static void ctl_seeds(void)
{
    put_str("ctl", "open", "\x01\x07", 2,
            "{\"cmd\":\"status\",\"id\":1}\n{\"cmd\":\"clients\"}\r\n\n"
            "{\"cmd\":\"record\",\"action\":\"start\",\"path\":\"take1.bvh\",\"avatar\":\"Avatar00\"}\n"
            "{\"cmd\":\"record\",\"action\":\"stop\",\"id\":\"a\"}\n{\"cmd\":\"cue\"}\n");
    put_str("ctl", "auth", "\x03\x21", 2,
            "{\"cmd\":\"auth\",\"token\":\"s3cr3t-fuzz-token\"}\n"
            "{\"cmd\":\"record\",\"action\":\"start\",\"path\":\"x.bvh\",\"force\":true}\n"
            "{\"cmd\":\"status\"}\n");
    put_str("ctl", "badauth", "\x02\x44", 2, "{\"cmd\":\"auth\",\"token\":\"nope\"}\n");
    put_str("ctl", "toolong", "\x08\x10", 2,
            "{\"cmd\":\"status\"}\n{\"cmd\":\"status\",\"id\":\"aaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaa\"}\n");
}

static void http_seeds(void)
{
    put_str("http", "get", "\x00\x09", 2,
            "GET /status?x=1 HTTP/1.1\r\nHost: localhost:8080\r\nUser-Agent: fuzz\r\n"
            "Accept: */*\r\n\r\n");
    put_str("http", "ws", "\x00\x33", 2,
            "GET /stream HTTP/1.1\r\nHost: h\r\nConnection: keep-alive, Upgrade\r\n"
            "Upgrade: websocket\r\nSec-WebSocket-Version: 13\r\n"
            "Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n\r\n\x81\x05hello");
    put_str("http", "pipelined", "\x90\x05", 2,
            "\r\nGET http://host/a HTTP/1.0\nConnection: keep-alive\n\n"
            "POST /b HTTP/1.1\r\nHost: x\r\nContent-Length: 3\r\n\r\nabc"
            "OPTIONS * HTTP/1.1\r\nHost: x\r\nTransfer-Encoding: chunked\r\n\r\n");
}

/* One client frame (masked with key, big-endian length in the shortest
 * class) appended at out + n; returns the new length. */
static size_t ws_frame(unsigned char *out, size_t n, int fin, int op, unsigned key,
                       const void *payload, size_t len)
{
    const unsigned char *p = payload;
    out[n++] = (unsigned char)((fin ? 0x80 : 0) | op);
    if (len <= 125) {
        out[n++] = (unsigned char)(0x80 | len);
    } else {
        out[n++] = 0x80 | 126;
        out[n++] = (unsigned char)(len >> 8);
        out[n++] = (unsigned char)len;
    }
    unsigned char mask[4] = {(unsigned char)(key >> 24), (unsigned char)(key >> 16),
                             (unsigned char)(key >> 8), (unsigned char)key};
    memcpy(out + n, mask, 4);
    n += 4;
    for (size_t i = 0; i < len; i++) out[n + i] = p[i] ^ mask[i & 3];
    return n + len;
}

/* Byte 0 picks the message buffer (bit 0: 4096 bytes, else byte 0 >> 1),
 * byte 1 seeds the chunks.  Most frames use the mask 0, which leaves the
 * payload readable to the fuzzer's mutations (dictionary words, UTF-8). */
static void ws_seeds(void)
{
    unsigned char b[1024], big[200];
    size_t n = 0;
    for (size_t i = 0; i < sizeof big; i++) big[i] = (unsigned char)(i * 7);
    n = ws_frame(b, n, 1, 0x1, 0x37fa213d, "Hello", 5);
    n = ws_frame(b, n, 1, 0x2, 0, big, sizeof big);
    n = ws_frame(b, n, 1, 0x9, 0, "ping", 4);
    n = ws_frame(b, n, 1, 0xA, 0x01020304, "", 0);
    n = ws_frame(b, n, 1, 0x8, 0, "\x03\xe8" "bye", 5);
    put("ws", "messages", "\x01\x05", 2, b, n);
    /* A text message in three fragments, its characters cut between them,
     * a ping in the middle, then a close without a code. */
    n = 0;
    n = ws_frame(b, n, 0, 0x1, 0, "caf\xc3", 4);
    n = ws_frame(b, n, 1, 0x9, 0, "", 0);
    n = ws_frame(b, n, 0, 0x0, 0, "\xa9 \xe2\x82", 4);
    n = ws_frame(b, n, 1, 0x0, 0, "\xac \xf0\x9d\x84\x9e", 6);
    n = ws_frame(b, n, 1, 0x8, 0, "", 0);
    put("ws", "fragments", "\x01\x2b", 2, b, n);
    /* A 16-byte buffer: an 8-byte binary message fits, the 20 that follow
     * in two fragments do not (1009). */
    n = 0;
    n = ws_frame(b, n, 1, 0x2, 0, "12345678", 8);
    n = ws_frame(b, n, 0, 0x2, 0, "0123456789", 10);
    n = ws_frame(b, n, 1, 0x0, 0, "0123456789", 10);
    put("ws", "toobig", "\x20\x61", 2, b, n);
    /* Refusals: a text message that is not UTF-8 (an overlong '/'). */
    n = ws_frame(b, 0, 1, 0x1, 0, "a\xc0\xafz", 4);
    put("ws", "badutf8", "\x01\x00", 2, b, n);
}

static unsigned char *slurp(const char *path, size_t *n)
{
    FILE *f = fopen(path, "rb");
    if (!f) exit(1);
    unsigned char *b = malloc(1 << 20);
    *n = fread(b, 1, 1 << 20, f);
    fclose(f);
    return b;
}

static void model_seeds(const char *tmp)
{
    nn_conn_config cfg = nn_conn_defaults();
    cfg.m = 2;
    cfg.w0 = 1;
    cfg.n_hidden = 1;
    cfg.hidden_width[0] = 2;
    cfg.hidden_kernel[0] = 1;
    cfg.hidden_dilation[0] = 1;
    cfg.out_kernel = 1;
    cfg.context = 2;
    cfg.min_gap = 1;
    cfg.max_gap = 4;
    cfg.max_batch = 1;
    nn_connector c;
    pnb_err err = {0};
    if (nn_connector_create(&c, &cfg, &err) < 0) {
        fprintf(stderr, "create: %s\n", err.msg);
        exit(1);
    }
    nn_connector_init(&c, 7);
    nn_sidecar sc;
    nn_sidecar_init(&sc);
    snprintf(sc.joint_map, sizeof sc.joint_map, "fuzz");
    for (int i = 0; i < NN_FEAT; i++) {
        sc.mean[i] = 0.5f * (float)i;
        sc.std[i] = 1.0f + 0.25f * (float)i;
    }
    char pnm[4096], json[4096];
    snprintf(pnm, sizeof pnm, "%s/seed.pnm", tmp);
    snprintf(json, sizeof json, "%s/seed.json", tmp);
    if (nn_model_save(pnm, &c, &sc, &err) < 0) {
        fprintf(stderr, "save: %s\n", err.msg);
        exit(1);
    }
    nn_connector_free(&c);
    size_t pn, jn;
    unsigned char *p = slurp(pnm, &pn), *j = slurp(json, &jn);
    printf("tiny model: %zu bytes + %zu bytes sidecar\n", pn, jn);
    unsigned char *all = malloc(3 + jn + pn);
    all[0] = (unsigned char)(jn & 255);
    all[1] = (unsigned char)(jn >> 8);
    all[2] = 0;
    memcpy(all + 3, j, jn);
    memcpy(all + 3 + jn, p, pn);
    put("model", "tiny", "", 0, all, 3 + jn + pn);
    all[2] = 1; /* recompute checksums */
    put("model", "tiny_fixcrc", "", 0, all, 3 + jn + pn);
    all[2] = 3; /* and no sidecar */
    put("model", "tiny_nosidecar", "", 0, all + 0, 3 + jn + pn);
    free(all);
    free(p);
    free(j);
    remove(pnm);
    remove(json);
}

int main(int argc, char **argv)
{
    if (argc != 3) {
        fprintf(stderr, "usage: make_seeds REPO TMPDIR\n");
        return 2;
    }
    root = argv[1];
    bvh_seeds();
    axis_seeds();
    ctl_seeds();
    http_seeds();
    ws_seeds();
    model_seeds(argv[2]);
    return 0;
}
