/* The model file: CRC-32, the fixed header and tensor table, saving and
 * loading with every check of checkpoint.h.  The sidecar is sidecar.c. */
#include "model/checkpoint.h"

#include <errno.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

/* ---- CRC-32 ------------------------------------------------------------------ */

static uint32_t crc_table[256];
static int crc_ready;

/* The table of the reflected IEEE polynomial, built on first use; the
 * build is idempotent, so two threads racing through it write the same
 * values. */
static void crc_init(void)
{
    for (uint32_t i = 0; i < 256; i++) {
        uint32_t c = i;
        for (int k = 0; k < 8; k++) c = (c & 1u) ? 0xEDB88320u ^ (c >> 1) : c >> 1;
        crc_table[i] = c;
    }
    crc_ready = 1;
}

uint32_t nn_crc32(uint32_t crc, const void *data, size_t n)
{
    if (!crc_ready) crc_init();
    const unsigned char *p = data;
    crc = ~crc;
    for (size_t i = 0; i < n; i++) crc = crc_table[(crc ^ p[i]) & 0xFFu] ^ (crc >> 8);
    return ~crc;
}

/* ---- header fields ------------------------------------------------------------- */

enum {
    OFF_MAGIC = 0, OFF_VERSION = 8, OFF_BOM = 12, OFF_HBYTES = 16, OFF_KIND = 20,
    OFF_FEAT = 24, OFF_M = 28, OFF_W0 = 32, OFF_NHID = 36, OFF_WIDTH = 40,
    OFF_KERNEL = 64, OFF_DIL = 88, OFF_OUTK = 112, OFF_OUTD = 116, OFF_RATE = 120,
    OFF_CTX = 124, OFF_MINGAP = 128, OFF_MAXGAP = 132, OFF_FREEZE = 136,
    OFF_COUNT = 140, OFF_BBYTES = 144, OFF_BCRC = 152, OFF_PIN = 156, OFF_REV = 160,
    OFF_HINT = 164, OFF_MEMBERS = 168, OFF_SHARED = 172,
    OFF_HCRC = 252
};
enum { T_NAME = 0, T_NDIM = 48, T_SHAPE = 52, T_OFFSET = 68, T_SIZE = 76 };

static void put32(unsigned char *b, size_t off, uint32_t v)
{
    memcpy(b + off, &v, 4);
}

static void put64(unsigned char *b, size_t off, uint64_t v)
{
    memcpy(b + off, &v, 8);
}

static uint32_t get32(const unsigned char *b, size_t off)
{
    uint32_t v;
    memcpy(&v, b + off, 4);
    return v;
}

static uint64_t get64(const unsigned char *b, size_t off)
{
    uint64_t v;
    memcpy(&v, b + off, 8);
    return v;
}

static uint32_t header_size(uint32_t count)
{
    uint32_t n = NN_MODEL_FIXED_BYTES + NN_MODEL_TENSOR_BYTES * count;
    return (n + 63u) & ~63u;
}

/* CRC of the fixed part before the header CRC, then the tensor table. */
static uint32_t header_crc(const unsigned char *head, uint32_t count)
{
    uint32_t crc = nn_crc32(0, head, OFF_HCRC);
    return nn_crc32(crc, head + NN_MODEL_FIXED_BYTES, (size_t)NN_MODEL_TENSOR_BYTES * count);
}

/* The floats of the autoencoder's filter bank (ae.w0 and ae.b0, the first
 * two tensors), which the members of a version-3 file store once. */
static size_t shared_floats(const nn_params *p)
{
    return p->t[0].size + p->t[1].size;
}

/* Floats member k stores in a file of the given version: all of its block,
 * or in version 3 all but the shared filter bank for every member after
 * the first. */
static size_t member_floats(const nn_params *p, uint32_t version, int k)
{
    return version == NN_MODEL_VERSION_SHARED && k > 0 ? p->total - shared_floats(p) : p->total;
}

/* Encodes the header and tensor table of n members (n >= 1, all of cs[0]'s
 * shape, checked by the caller) in the given format version (1 when n is
 * 1, else 2 or 3) into head (header_size bytes, zeroed by the caller).
 * One member is written as every file before members were: version 1 and
 * 0 at OFF_MEMBERS, so those files stay byte for byte.  The block's CRC is
 * over the floats as stored. */
static void encode_header(unsigned char *head, const nn_connector *const *cs, int n,
                          uint32_t version)
{
    const nn_connector *c = cs[0];
    const nn_conn_config *g = &c->cfg;
    const nn_params *p = &c->p;
    uint32_t count = (uint32_t)p->count;
    memcpy(head + OFF_MAGIC, NN_MODEL_MAGIC, 8);
    put32(head, OFF_VERSION, version);
    put32(head, OFF_BOM, NN_MODEL_BOM);
    put32(head, OFF_HBYTES, header_size(count));
    put32(head, OFF_KIND, NN_MODEL_KIND_CONNECTOR);
    put32(head, OFF_FEAT, NN_FEAT);
    put32(head, OFF_M, (uint32_t)g->m);
    put32(head, OFF_W0, (uint32_t)g->w0);
    put32(head, OFF_NHID, (uint32_t)g->n_hidden);
    for (int i = 0; i < g->n_hidden; i++) {
        put32(head, OFF_WIDTH + 4 * (size_t)i, (uint32_t)g->hidden_width[i]);
        put32(head, OFF_KERNEL + 4 * (size_t)i, (uint32_t)g->hidden_kernel[i]);
        put32(head, OFF_DIL + 4 * (size_t)i, (uint32_t)g->hidden_dilation[i]);
    }
    put32(head, OFF_OUTK, (uint32_t)g->out_kernel);
    put32(head, OFF_OUTD, (uint32_t)g->out_dilation);
    put32(head, OFF_RATE, (uint32_t)g->rate);
    put32(head, OFF_CTX, (uint32_t)g->context);
    put32(head, OFF_MINGAP, (uint32_t)g->min_gap);
    put32(head, OFF_MAXGAP, (uint32_t)g->max_gap);
    put32(head, OFF_FREEZE, g->freeze_first ? 1u : 0u);
    put32(head, OFF_PIN, g->pin_root ? 1u : 0u); /* 0 in files from before it */
    put32(head, OFF_REV, g->trained_reversed ? 1u : 0u); /* likewise */
    put32(head, OFF_HINT, g->root_hint ? 1u : 0u);       /* likewise */
    put32(head, OFF_MEMBERS, n > 1 ? (uint32_t)n : 0u);
    if (version == NN_MODEL_VERSION_SHARED) put32(head, OFF_SHARED, (uint32_t)shared_floats(p));
    put32(head, OFF_COUNT, count);
    uint64_t floats = 0;
    uint32_t crc = 0;
    for (int k = 0; k < n; k++) {
        size_t nk = member_floats(p, version, k);
        crc = nn_crc32(crc, cs[k]->p.params + (p->total - nk), nk * sizeof(float));
        floats += nk;
    }
    put64(head, OFF_BBYTES, floats * sizeof(float));
    put32(head, OFF_BCRC, crc);
    for (uint32_t i = 0; i < count; i++) {
        unsigned char *e = head + NN_MODEL_FIXED_BYTES + (size_t)NN_MODEL_TENSOR_BYTES * i;
        const nn_tensor *t = &p->t[i];
        memcpy(e + T_NAME, t->name, strlen(t->name));
        put32(e, T_NDIM, (uint32_t)t->ndim);
        for (int d = 0; d < NN_MAX_DIMS; d++) put32(e, T_SHAPE + 4 * (size_t)d, (uint32_t)t->shape[d]);
        put64(e, T_OFFSET, (uint64_t)t->offset);
        put64(e, T_SIZE, (uint64_t)t->size);
    }
    put32(head, OFF_HCRC, header_crc(head, count));
}

/* Decodes the fields of a checked header. */
static void decode_header(const unsigned char *head, nn_model_header *h)
{
    memset(h, 0, sizeof *h);
    h->version = get32(head, OFF_VERSION);
    h->kind = get32(head, OFF_KIND);
    h->feat = get32(head, OFF_FEAT);
    nn_conn_config *g = &h->cfg;
    *g = nn_conn_defaults();
    g->m = (int)get32(head, OFF_M);
    g->w0 = (int)get32(head, OFF_W0);
    g->n_hidden = (int)get32(head, OFF_NHID);
    for (int i = 0; i < NN_CONN_MAX_HIDDEN; i++) {
        g->hidden_width[i] = (int)get32(head, OFF_WIDTH + 4 * (size_t)i);
        g->hidden_kernel[i] = (int)get32(head, OFF_KERNEL + 4 * (size_t)i);
        g->hidden_dilation[i] = (int)get32(head, OFF_DIL + 4 * (size_t)i);
    }
    g->out_kernel = (int)get32(head, OFF_OUTK);
    g->out_dilation = (int)get32(head, OFF_OUTD);
    g->rate = (int)get32(head, OFF_RATE);
    g->context = (int)get32(head, OFF_CTX);
    g->min_gap = (int)get32(head, OFF_MINGAP);
    g->max_gap = (int)get32(head, OFF_MAXGAP);
    g->freeze_first = (int)get32(head, OFF_FREEZE);
    g->pin_root = (int)get32(head, OFF_PIN);
    g->trained_reversed = (int)get32(head, OFF_REV);
    g->root_hint = (int)get32(head, OFF_HINT);
    h->members = h->version >= NN_MODEL_VERSION_MEMBERS ? get32(head, OFF_MEMBERS) : 1u;
    h->shared_floats = h->version == NN_MODEL_VERSION_SHARED ? get32(head, OFF_SHARED) : 0u;
    h->tensor_count = get32(head, OFF_COUNT);
    h->header_bytes = get32(head, OFF_HBYTES);
    h->block_bytes = get64(head, OFF_BBYTES);
    h->block_crc = get32(head, OFF_BCRC);
}

/* ---- reading ---------------------------------------------------------------------- */

/* Opens path, reads and checks the header and table (everything up to
 * "wrong size").  On success *fp is open and positioned at the float block
 * and *head holds header_bytes bytes (caller frees both). */
static int read_head(const char *path, FILE **fp, unsigned char **head, nn_model_header *h,
                     pnb_err *err)
{
    *fp = NULL;
    *head = NULL;
    FILE *f = fopen(path, "rb");
    if (!f) return pnb_err_set(err, "%s: cannot open: %s", path, strerror(errno));
    struct stat st;
    if (fstat(fileno(f), &st) != 0 || !S_ISREG(st.st_mode)) {
        fclose(f);
        return pnb_err_set(err, "%s: cannot open: not a regular file", path);
    }
    uint64_t size = (uint64_t)st.st_size;
    unsigned char fixed[NN_MODEL_FIXED_BYTES];
    size_t want = size < NN_MODEL_FIXED_BYTES ? (size_t)size : NN_MODEL_FIXED_BYTES;
    if (fread(fixed, 1, want, f) != want) {
        fclose(f);
        return pnb_err_set(err, "%s: cannot open: read error", path);
    }
    if (want < 8) {
        fclose(f);
        return pnb_err_set(err, "%s: truncated: %llu bytes, shorter than the %d-byte header",
                           path, (unsigned long long)size, NN_MODEL_FIXED_BYTES);
    }
    if (memcmp(fixed, NN_MODEL_MAGIC, 8) != 0) {
        fclose(f);
        return pnb_err_set(err, "%s: not a pnbridge model (bad magic)", path);
    }
    if (want < 16) {
        fclose(f);
        return pnb_err_set(err, "%s: truncated: %llu bytes, shorter than the %d-byte header",
                           path, (unsigned long long)size, NN_MODEL_FIXED_BYTES);
    }
    uint32_t bom = get32(fixed, OFF_BOM), version = get32(fixed, OFF_VERSION);
    if (bom != NN_MODEL_BOM) {
        fclose(f);
        if (bom == 0x04030201u)
            return pnb_err_set(err, "%s: wrong byte order: written on a machine of the other "
                               "endianness", path);
        return pnb_err_set(err, "%s: wrong byte order: mark 0x%08x, expected 0x%08x", path,
                           bom, NN_MODEL_BOM);
    }
    if (version != NN_MODEL_VERSION && version != NN_MODEL_VERSION_MEMBERS
        && version != NN_MODEL_VERSION_SHARED) {
        fclose(f);
        return pnb_err_set(err, "%s: unsupported format version %u (this build reads %u to %u)",
                           path, version, NN_MODEL_VERSION, NN_MODEL_VERSION_SHARED);
    }
    if (want < NN_MODEL_FIXED_BYTES) {
        fclose(f);
        return pnb_err_set(err, "%s: truncated: %llu bytes, shorter than the %d-byte header",
                           path, (unsigned long long)size, NN_MODEL_FIXED_BYTES);
    }
    uint32_t count = get32(fixed, OFF_COUNT), hbytes = get32(fixed, OFF_HBYTES);
    if (count < 1 || count > NN_PARAMS_MAX || hbytes != header_size(count)) {
        fclose(f);
        return pnb_err_set(err, "%s: bad header: %u tensors in %u header bytes", path, count,
                           hbytes);
    }
    if (size < hbytes) {
        fclose(f);
        return pnb_err_set(err, "%s: truncated: %llu bytes, the header alone has %u", path,
                           (unsigned long long)size, hbytes);
    }
    unsigned char *hd = calloc(hbytes, 1);
    if (!hd) {
        fclose(f);
        return pnb_err_set(err, "%s: out of memory", path);
    }
    memcpy(hd, fixed, NN_MODEL_FIXED_BYTES);
    size_t rest = hbytes - NN_MODEL_FIXED_BYTES;
    if (fread(hd + NN_MODEL_FIXED_BYTES, 1, rest, f) != rest) {
        free(hd);
        fclose(f);
        return pnb_err_set(err, "%s: cannot open: read error", path);
    }
    uint32_t stored = get32(hd, OFF_HCRC), computed = header_crc(hd, count);
    if (stored != computed) {
        free(hd);
        fclose(f);
        return pnb_err_set(err, "%s: header checksum mismatch: stored 0x%08x, computed 0x%08x",
                           path, stored, computed);
    }
    decode_header(hd, h);
    const char *bad = NULL;
    if (h->kind != NN_MODEL_KIND_CONNECTOR) bad = "model kind is not a connector";
    else if (h->feat != NN_FEAT) bad = "feature channel count is not 64";
    else if (h->members < 1 || h->members > NN_MODEL_MAX_MEMBERS
             || (h->version >= NN_MODEL_VERSION_MEMBERS && h->members < 2))
        bad = "member count";
    else if (h->block_bytes == 0 || h->block_bytes % sizeof(float) != 0
             || h->block_bytes > ((uint64_t)1 << 36))
        bad = "float block size";
    else if (h->version == NN_MODEL_VERSION_SHARED && h->shared_floats == 0)
        bad = "no shared filter bank in a version-3 file";
    if (bad) {
        pnb_err_set(err, "%s: bad header: %s (kind %u, %u features, %u members, %llu block "
                    "bytes)", path, bad, h->kind, h->feat, h->members,
                    (unsigned long long)h->block_bytes);
        free(hd);
        fclose(f);
        return -1;
    }
    uint64_t need = (uint64_t)hbytes + h->block_bytes;
    if (size != need) {
        pnb_err_set(err, "%s: %s: %llu bytes, the header says %llu (%u header + %llu block)",
                    path, size < need ? "truncated" : "wrong size", (unsigned long long)size,
                    (unsigned long long)need, hbytes, (unsigned long long)h->block_bytes);
        free(hd);
        fclose(f);
        return -1;
    }
    *fp = f;
    *head = hd;
    return 0;
}

int nn_model_read_header(const char *path, nn_model_header *h, pnb_err *err)
{
    FILE *f;
    unsigned char *head;
    if (read_head(path, &f, &head, h, err) < 0) return -1;
    free(head);
    fclose(f);
    return 0;
}

/* Compares the file's tensor table with the one create registered. */
static int check_table(const char *path, const unsigned char *head, const nn_model_header *h,
                       const nn_connector *c, pnb_err *err)
{
    const nn_params *p = &c->p;
    if ((int)h->tensor_count != p->count)
        return pnb_err_set(err, "%s: tensor table does not match: %u tensors, the architecture "
                           "has %d", path, h->tensor_count, p->count);
    for (int i = 0; i < p->count; i++) {
        const unsigned char *e = head + NN_MODEL_FIXED_BYTES + (size_t)NN_MODEL_TENSOR_BYTES * (size_t)i;
        const nn_tensor *t = &p->t[i];
        char name[NN_NAME_MAX + 1];
        memcpy(name, e + T_NAME, NN_NAME_MAX);
        name[NN_NAME_MAX] = '\0';
        int same = strcmp(name, t->name) == 0 && get32(e, T_NDIM) == (uint32_t)t->ndim
                   && get64(e, T_OFFSET) == (uint64_t)t->offset
                   && get64(e, T_SIZE) == (uint64_t)t->size;
        for (int d = 0; d < NN_MAX_DIMS; d++)
            same = same && get32(e, T_SHAPE + 4 * (size_t)d) == (uint32_t)t->shape[d];
        if (!same)
            return pnb_err_set(err, "%s: tensor table does not match: entry %d is '%s', the "
                               "architecture has '%s' (%d x %d x %d)", path, i, name, t->name,
                               t->shape[0], t->shape[1], t->shape[2]);
    }
    if (h->version == NN_MODEL_VERSION_SHARED && h->shared_floats != shared_floats(p))
        return pnb_err_set(err, "%s: tensor table does not match: %u shared floats, the "
                           "filter bank (ae.w0, ae.b0) has %zu", path, h->shared_floats,
                           shared_floats(p));
    uint64_t floats = 0;
    for (int k = 0; k < (int)h->members; k++) floats += member_floats(p, h->version, k);
    if (h->block_bytes != floats * sizeof(float))
        return pnb_err_set(err, "%s: tensor table does not match: %llu block bytes for %u "
                           "members of %zu floats%s", path, (unsigned long long)h->block_bytes,
                           h->members, p->total,
                           h->version == NN_MODEL_VERSION_SHARED ? " sharing the filter bank"
                                                                 : "");
    return 0;
}

/* Loads member 0 (all 0) or every member (all 1, at most cap of them)
 * into cs, and passes the members not loaded through the block's CRC. */
static int load_members(const char *path, int max_batch, nn_connector *cs, int cap, int all,
                        int *got, nn_sidecar *sc, pnb_err *err)
{
    if (got) *got = 0;
    if (sc) nn_sidecar_init(sc);
    memset(&cs[0], 0, sizeof cs[0]); /* left empty on any failure */
    FILE *f;
    unsigned char *head;
    nn_model_header h;
    if (read_head(path, &f, &head, &h, err) < 0) return -1;
    if (all && h.members > (uint32_t)cap) {
        free(head);
        fclose(f);
        return pnb_err_set(err, "%s: bad header: %u members, at most %d here", path, h.members,
                           cap);
    }
    int want = all ? (int)h.members : 1;
    for (int k = 1; k < want; k++) memset(&cs[k], 0, sizeof cs[k]);
    nn_conn_config cfg = h.cfg;
    cfg.max_batch = max_batch;
    int made = 0;
    uint32_t crc = 0;
    uint64_t done = 0; /* bytes of the float block read */
    for (; made < want; made++) {
        nn_connector *c = &cs[made];
        pnb_err cerr = {0};
        /* A loaded model runs forward only; a trainer that starts from it
         * copies its weights into a connector of its own. */
        if (nn_connector_create_infer(c, &cfg, &cerr) < 0) {
            pnb_err_set(err, "%s: bad header: %s", path, cerr.msg);
            goto fail;
        }
        if (made == 0 && check_table(path, head, &h, c, err) < 0) {
            made++;
            goto fail;
        }
        /* A version-3 member after the first stores all but the filter
         * bank, which is member 0's (a copy: each member owns its block). */
        size_t n = member_floats(&c->p, h.version, made), skip = c->p.total - n;
        if (skip) memcpy(c->p.params, cs[0].p.params, skip * sizeof(float));
        if (fread(c->p.params + skip, sizeof(float), n, f) != n) {
            pnb_err_set(err, "%s: truncated: read error in the float block", path);
            made++;
            goto fail;
        }
        crc = nn_crc32(crc, c->p.params + skip, n * sizeof(float));
        done += n * sizeof(float);
    }
    /* Members not wanted: through the CRC only. */
    for (uint64_t left = h.block_bytes - done; left;) {
        unsigned char buf[1 << 14];
        size_t n = left < sizeof buf ? (size_t)left : sizeof buf;
        if (fread(buf, 1, n, f) != n) {
            pnb_err_set(err, "%s: truncated: read error in the float block", path);
            goto fail;
        }
        crc = nn_crc32(crc, buf, n);
        left -= n;
    }
    if (crc != h.block_crc) {
        pnb_err_set(err, "%s: checksum mismatch: the float block has CRC 0x%08x, the header "
                    "says 0x%08x", path, crc, h.block_crc);
        goto fail;
    }
    free(head);
    fclose(f);
    head = NULL;
    f = NULL;
    if (sc) {
        char json[4096];
        if (nn_sidecar_path(path, json, sizeof json) < 0) {
            pnb_err_set(err, "%s: sidecar missing: path too long", path);
            goto fail;
        }
        if (nn_sidecar_read(json, &h, sc, err) < 0) goto fail;
        for (int k = 0; k < want; k++) nn_connector_set_stats(&cs[k], sc->mean, sc->std);
    }
    if (got) *got = want;
    return 0;

fail:
    free(head);
    if (f) fclose(f);
    for (int k = 0; k < made; k++) nn_connector_free(&cs[k]);
    if (sc) nn_sidecar_free(sc);
    return -1;
}

int nn_model_load(const char *path, int max_batch, nn_connector *c, nn_sidecar *sc,
                  pnb_err *err)
{
    return load_members(path, max_batch, c, 1, 0, NULL, sc, err);
}

int nn_model_load_members(const char *path, int max_batch, nn_connector *cs, int cap, int *n,
                          nn_sidecar *sc, pnb_err *err)
{
    return load_members(path, max_batch, cs, cap, 1, n, sc, err);
}

/* ---- writing ------------------------------------------------------------------------ */

const char *nn_model_member_mismatch(const nn_connector *a, const nn_connector *b)
{
    if (a->p.count != b->p.count || a->p.total != b->p.total) return "another shape";
    uint32_t hbytes = header_size((uint32_t)a->p.count);
    unsigned char *ha = calloc(hbytes, 1), *hb = calloc(hbytes, 1);
    const char *why = NULL;
    if (!ha || !hb) {
        why = "out of memory";
    } else {
        encode_header(ha, &a, 1, NN_MODEL_VERSION);
        encode_header(hb, &b, 1, NN_MODEL_VERSION);
        unsigned char *hs[2] = {ha, hb};
        for (int i = 0; i < 2; i++) {
            memset(hs[i] + OFF_BBYTES, 0, OFF_PIN - OFF_BBYTES); /* block bytes and CRC */
            memset(hs[i] + OFF_FREEZE, 0, 4); /* how l0 trained: member 0's is kept */
            memset(hs[i] + OFF_HCRC, 0, 4);
        }
        if (memcmp(ha, hb, hbytes) != 0) why = "another shape, rate, gap range or canvas";
    }
    free(ha);
    free(hb);
    if (why) return why;
    /* ae.w0 and ae.b0, the first two tensors: the autoencoder's filter
     * bank, which every member's l0 starts from. */
    size_t nf = a->p.t[0].size + a->p.t[1].size;
    if (memcmp(a->p.params, b->p.params, nf * sizeof(float)) != 0)
        return "another autoencoder filter bank";
    return NULL;
}

int nn_model_save(const char *path, const nn_connector *c, const nn_sidecar *sc,
                  pnb_err *err)
{
    return nn_model_save_members(path, &c, 1, sc, err);
}

int nn_model_save_members(const char *path, const nn_connector *const *cs, int n,
                          const nn_sidecar *sc, pnb_err *err)
{
    return nn_model_save_format(path, cs, n, n > 1 ? NN_MODEL_VERSION_SHARED : NN_MODEL_VERSION,
                                sc, err);
}

int nn_model_save_format(const char *path, const nn_connector *const *cs, int n,
                         uint32_t version, const nn_sidecar *sc, pnb_err *err)
{
    char json[4096], tmp[4200];
    if (n < 1 || n > NN_MODEL_MAX_MEMBERS)
        return pnb_err_set(err, "%s: %d members (1..%d)", path, n, NN_MODEL_MAX_MEMBERS);
    if (n == 1 ? version != NN_MODEL_VERSION
               : version != NN_MODEL_VERSION_MEMBERS && version != NN_MODEL_VERSION_SHARED)
        return pnb_err_set(err, "%s: format version %u cannot hold %d member%s", path, version, n,
                           n == 1 ? "" : "s");
    for (int k = 1; k < n; k++) {
        const char *why = nn_model_member_mismatch(cs[0], cs[k]);
        if (why) return pnb_err_set(err, "%s: member %d does not match member 0: %s", path, k, why);
    }
    if (nn_sidecar_path(path, json, sizeof json) < 0)
        return pnb_err_set(err, "%s: path too long", path);
    const nn_connector *c = cs[0];
    uint32_t hbytes = header_size((uint32_t)c->p.count);
    unsigned char *head = calloc(hbytes, 1);
    if (!head) return pnb_err_set(err, "%s: out of memory", path);
    encode_header(head, cs, n, version);
    nn_model_header h;
    decode_header(head, &h);

    /* The sidecar first: its checks (finite statistics) then fail before
     * anything of the model is written. */
    if (nn_sidecar_write(json, &h, sc, err) < 0) {
        free(head);
        return -1;
    }
    snprintf(tmp, sizeof tmp, "%s.tmp%ld", path, (long)getpid());
    FILE *f = fopen(tmp, "wb");
    if (!f) {
        free(head);
        return pnb_err_set(err, "%s: cannot create: %s", tmp, strerror(errno));
    }
    int ok = fwrite(head, 1, hbytes, f) == hbytes;
    for (int k = 0; k < n && ok; k++) {
        size_t nk = member_floats(&c->p, version, k);
        ok = fwrite(cs[k]->p.params + (c->p.total - nk), sizeof(float), nk, f) == nk;
    }
    ok = fflush(f) == 0 && ok;
    ok = fsync(fileno(f)) == 0 && ok;
    ok = fclose(f) == 0 && ok;
    free(head);
    if (!ok) {
        remove(tmp);
        return pnb_err_set(err, "%s: write failed: %s", tmp, strerror(errno));
    }
    if (rename(tmp, path) != 0) {
        int e = errno;
        remove(tmp);
        return pnb_err_set(err, "%s: cannot rename into place: %s", path, strerror(e));
    }
    return 0;
}
