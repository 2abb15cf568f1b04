/* model/nn against PyTorch: reads tests/golden/nn_golden.bin (written by
 * tests/golden/make_golden.py, whose docstring gives the format) and
 * compares every output and gradient.  The references were computed in
 * float64 from the same float32 inputs, so any difference is our float32
 * rounding or a real bug.
 *
 * A value passes when |ours - ref| <= GOLD_RTOL * max(|ours|, |ref|, floor)
 * with floor = GOLD_FLOOR_FRAC * (largest |ref| in that tensor): an entry
 * that is nearly zero by cancellation is judged against the tensor's scale,
 * not against its own tiny magnitude.
 */
#include "model/nn.h"
#include "tests/support/check.h"

#include <stdint.h>

#define GOLD_RTOL 1e-4
#define GOLD_FLOOR_FRAC 1e-2
#define GOLD_MAX_RECORDS 256

typedef struct record {
    char name[64];
    int ndim;
    int dims[8];
    size_t n;
    float *data; /* (n), host floats, malloc'd */
} record;

static record recs[GOLD_MAX_RECORDS];
static int nrecs;
static unsigned char *filebuf;

static uint32_t rd_u32(const unsigned char *p)
{
    return (uint32_t)p[0] | (uint32_t)p[1] << 8 | (uint32_t)p[2] << 16
           | (uint32_t)p[3] << 24;
}

/* Loads and indexes the file; every length is checked against the file
 * size before it is used.  Returns 0 or -1 with a message printed. */
static int load(const char *path)
{
    FILE *f = fopen(path, "rb");
    if (!f) {
        fprintf(stderr, "%s: cannot open\n", path);
        return -1;
    }
    fseek(f, 0, SEEK_END);
    long len = ftell(f);
    fseek(f, 0, SEEK_SET);
    if (len < 16) {
        fclose(f);
        fprintf(stderr, "%s: too short (%ld bytes)\n", path, len);
        return -1;
    }
    size_t size = (size_t)len;
    filebuf = malloc(size);
    if (!filebuf || fread(filebuf, 1, size, f) != size) {
        fclose(f);
        fprintf(stderr, "%s: read failed\n", path);
        return -1;
    }
    fclose(f);
    if (memcmp(filebuf, "PNBGOLD\0", 8) != 0 || rd_u32(filebuf + 8) != 1) {
        fprintf(stderr, "%s: bad magic or version\n", path);
        return -1;
    }
    uint32_t count = rd_u32(filebuf + 12);
    size_t pos = 16;
    for (uint32_t r = 0; r < count; r++) {
        if (nrecs >= GOLD_MAX_RECORDS) goto corrupt;
        record *rec = &recs[nrecs];
        if (pos + 4 > size) goto corrupt;
        uint32_t nl = rd_u32(filebuf + pos);
        pos += 4;
        if (nl == 0 || nl >= sizeof rec->name || pos + nl + 4 > size) goto corrupt;
        memcpy(rec->name, filebuf + pos, nl);
        rec->name[nl] = '\0';
        pos += nl;
        uint32_t nd = rd_u32(filebuf + pos);
        pos += 4;
        if (nd > 8 || pos + 4 * (size_t)nd > size) goto corrupt;
        rec->ndim = (int)nd;
        rec->n = 1;
        for (uint32_t i = 0; i < nd; i++) {
            uint32_t d = rd_u32(filebuf + pos);
            pos += 4;
            if (d > (1u << 24)) goto corrupt;
            rec->dims[i] = (int)d;
            rec->n *= d;
        }
        if (rec->n > (size - pos) / 4) goto corrupt;
        /* Decode little-endian bytes to host floats: the data need not be
         * 4-byte aligned in the file, and the host need not be little-endian. */
        rec->data = malloc(rec->n * sizeof(float));
        if (!rec->data) goto corrupt;
        for (size_t i = 0; i < rec->n; i++) {
            uint32_t u = rd_u32(filebuf + pos + 4 * i);
            memcpy(&rec->data[i], &u, sizeof u);
        }
        pos += 4 * rec->n;
        nrecs++;
    }
    if (pos != size) goto corrupt;
    return 0;
corrupt:
    fprintf(stderr, "%s: corrupt at byte %zu\n", path, pos);
    return -1;
}

static const record *get(const char *cs, const char *t)
{
    char name[96];
    snprintf(name, sizeof name, "%s.%s", cs, t);
    for (int i = 0; i < nrecs; i++)
        if (strcmp(recs[i].name, name) == 0) return &recs[i];
    fprintf(stderr, "golden record %s missing\n", name);
    exit(1);
}

static double worst_seen;

/* Compares n values of ours with the record ref. */
static void compare(const char *cs, const char *t, const float *ours,
                    const record *ref)
{
    double maxref = 0.0, worst = 0.0;
    size_t at = 0;
    for (size_t i = 0; i < ref->n; i++) maxref = fmax(maxref, fabs((double)ref->data[i]));
    double floor_ = GOLD_FLOOR_FRAC * maxref;
    int bad = 0;
    for (size_t i = 0; i < ref->n; i++) {
        double a = (double)ours[i], b = (double)ref->data[i];
        double m = fmax(fmax(fabs(a), fabs(b)), floor_);
        double r = m > 0.0 ? fabs(a - b) / m : 0.0;
        if (!(r <= GOLD_RTOL)) bad++; /* NaN counts as a mismatch */
        if (!(r <= worst)) {
            worst = r;
            at = i;
        }
    }
    if (worst > worst_seen) worst_seen = worst;
    CHECK_MSG(bad == 0, "%s.%s: %d of %zu differ; worst rel %.3g at %zu: %.9g vs torch %.9g",
              cs, t, bad, ref->n, worst, at, (double)ours[at], (double)ref->data[at]);
}

static float *zeros(size_t n)
{
    float *p = calloc(n ? n : 1, sizeof *p);
    if (!p) exit(2);
    return p;
}

static void conv_case(const char *cs, int transpose)
{
    const record *x = get(cs, "x"), *w = get(cs, "w"), *b = get(cs, "b");
    const record *g = get(cs, "g");
    int B = x->dims[0], T = x->dims[2];
    int OC = w->dims[0], C = w->dims[1], K = w->dims[2];
    int d = (int)get(cs, "dil")->data[0];
    size_t ny = get(cs, "y")->n;
    float *y = zeros(ny), *dx = zeros(x->n), *dw = zeros(w->n), *db = zeros(b->n);
    float *work = zeros(nn_conv1d_work_floats(B, C, T, OC, K));
    if (transpose) {
        nn_conv1d_transpose_forward(y, x->data, w->data, b->data, B, C, T, OC, K, d,
                                    work);
        nn_conv1d_transpose_backward(dx, dw, db, g->data, x->data, w->data, B, C, T,
                                     OC, K, d, work);
    } else {
        nn_conv1d_forward(y, x->data, w->data, b->data, B, C, T, OC, K, d, work);
        nn_conv1d_backward(dx, dw, db, g->data, x->data, w->data, B, C, T, OC, K, d,
                           work);
    }
    compare(cs, "y", y, get(cs, "y"));
    compare(cs, "dx", dx, get(cs, "dx"));
    compare(cs, "dw", dw, get(cs, "dw"));
    compare(cs, "db", db, get(cs, "db"));
    free(y); free(dx); free(dw); free(db); free(work);
}

static void relu_case(void)
{
    const record *x = get("relu", "x"), *g = get("relu", "g");
    float *y = zeros(x->n), *dx = zeros(x->n);
    nn_relu_forward(y, x->data, x->n);
    nn_relu_backward(dx, g->data, y, x->n);
    compare("relu", "y", y, get("relu", "y"));
    compare("relu", "dx", dx, get("relu", "dx"));
    free(y); free(dx);
}

static void mse_case(void)
{
    const record *p = get("mse", "pred"), *t = get("mse", "target");
    float loss = nn_mse_forward(p->data, t->data, NULL, p->n);
    float *dp = zeros(p->n);
    nn_mse_backward(dp, p->data, t->data, NULL, p->n, 1.0f);
    compare("mse", "loss", &loss, get("mse", "loss"));
    compare("mse", "dpred", dp, get("mse", "dpred"));
    free(dp);
}

static void adam_case(void)
{
    const record *cfgr = get("adam", "cfg"), *p0 = get("adam", "p0");
    const record *gr = get("adam", "grads");
    nn_adam cfg = {cfgr->data[0], cfgr->data[1], cfgr->data[2], cfgr->data[3], 0.0f};
    size_t n = p0->n;
    int steps = gr->dims[0];
    float *p = zeros(n), *m = zeros(n), *v = zeros(n);
    memcpy(p, p0->data, n * sizeof *p);
    for (int s = 0; s < steps; s++)
        nn_adam_step(p, gr->data + (size_t)s * n, m, v, n, &cfg, s + 1);
    compare("adam", "p", p, get("adam", "p"));
    free(p); free(m); free(v);
}

int main(void)
{
    const char *src = getenv("PNB_SOURCE_DIR");
    char path[4096];
    snprintf(path, sizeof path, "%s/tests/golden/nn_golden.bin", src && *src ? src : ".");
    /* The file is committed with the tests, so its absence is a failure. */
    CHECK_MSG(load(path) == 0, "cannot load %s", path);
    if (nrecs == 0) return check_summary("test_nn_golden");
    nn_set_threads(1);
    conv_case("conv_k5_d2", 0);
    conv_case("conv_k4_d1", 0);
    conv_case("conv_k4_d3", 0);
    conv_case("conv_k25_d1", 0);
    conv_case("convT_k5_d2", 1);
    conv_case("convT_k4_d1", 1);
    relu_case();
    mse_case();
    adam_case();
    printf("worst relative difference to torch: %.3g (tolerance %g)\n", worst_seen,
           GOLD_RTOL);
    for (int i = 0; i < nrecs; i++) free(recs[i].data);
    free(filebuf);
    return check_summary("test_nn_golden");
}
