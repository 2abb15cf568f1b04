/* nn_runtime behind the connector table (see runtime_api.h).  Each entry
 * only converts the opaque pointer: the struct pnb_connector is never
 * defined, so a pnb_connector * from load is always an nn_runtime *. */
#include "model/runtime_api.h"

#include "model/infer.h"
#include "model/nn.h"

static nn_runtime *rt(pnb_connector *c) { return (nn_runtime *)(void *)c; }
static const nn_runtime *crt(const pnb_connector *c) { return (const nn_runtime *)(const void *)c; }

static int api_load(pnb_connector **out, const char *path, pnb_err *err)
{
    nn_runtime *r = NULL;
    int rc = nn_runtime_load(&r, path, err);
    *out = (pnb_connector *)(void *)r;
    return rc;
}

static void api_release(pnb_connector *c) { nn_runtime_free(rt(c)); }

static int api_context_frames(const pnb_connector *c, double rate)
{
    return nn_runtime_context_frames(crt(c), rate);
}

static int api_max_gap(const pnb_connector *c, double rate)
{
    return nn_runtime_max_gap(crt(c), rate);
}

static int api_connect(pnb_connector *c, const float *x1, int n1, const float *x2, int n2,
                       double rate, int gap, float *z, pnb_err *err)
{
    return nn_runtime_connect(rt(c), x1, n1, x2, n2, rate, gap, z, err);
}

static void api_set_mirror(pnb_connector *c, int on) { nn_runtime_set_mirror(rt(c), on); }
static int api_mirror(const pnb_connector *c) { return nn_runtime_mirror(crt(c)); }
static void api_set_reverse(pnb_connector *c, int on) { nn_runtime_set_reverse(rt(c), on); }
static int api_reverse(const pnb_connector *c) { return nn_runtime_reverse(crt(c)); }
static void api_set_gate(pnb_connector *c, int on) { nn_runtime_set_gate(rt(c), on); }
static int api_gate(const pnb_connector *c) { return nn_runtime_gate(crt(c)); }

const pnb_connector_api nn_connector_api = {
    .load = api_load,
    .release = api_release,
    .context_frames = api_context_frames,
    .max_gap = api_max_gap,
    .connect = api_connect,
    .set_mirror = api_set_mirror,
    .mirror = api_mirror,
    .set_reverse = api_set_reverse,
    .reverse = api_reverse,
    .set_gate = api_set_gate,
    .gate = api_gate,
    .set_threads = nn_set_threads,
};
