/* Resampling: the frame count rule, identity at equal rates, sines at 120,
 * 60 and 30 fps against their analytic values, exactness for linear
 * motion, and 120 -> 30 -> 120 on smooth and real motion. */
#include "src/bvh/bvh.h"
#include "src/bvh/jointmap.h"
#include "src/bvh/resample.h"
#include "tests/support/check.h"

#define PI 3.14159265358979323846
#define D 3

/* Three channels at time t (s): two sines of body-motion frequencies and a
 * straight line. */
static void signal_at(double t, double out[D])
{
    out[0] = 20.0 * sin(2 * PI * 1.3 * t + 0.4);
    out[1] = 10.0 * cos(2 * PI * 0.7 * t);
    out[2] = 5.0 + 2.0 * t;
}

static float *sample(int T, double rate)
{
    float *x = malloc((size_t)T * D * sizeof *x);
    for (int i = 0; i < T; i++) {
        double v[D];
        signal_at(i / rate, v);
        for (int d = 0; d < D; d++) x[i * D + d] = (float)v[d];
    }
    return x;
}

/* Max error of out (T, D) at rate against the analytic signal, per
 * channel. */
static void error_vs_signal(const float *out, int T, double rate, double err[D])
{
    for (int d = 0; d < D; d++) err[d] = 0;
    for (int k = 0; k < T; k++) {
        double v[D];
        signal_at(k / rate, v);
        for (int d = 0; d < D; d++) {
            double e = fabs((double)out[k * D + d] - v[d]);
            if (e > err[d]) err[d] = e;
        }
    }
}

static void test_counts(void)
{
    CHECK_INT(pnb_resample_count(121, 120, 30), 31);
    CHECK_INT(pnb_resample_count(120, 120, 30), 30);
    CHECK_INT(pnb_resample_count(31, 30, 120), 121);
    CHECK_INT(pnb_resample_count(61, 60, 30), 31);
    CHECK_INT(pnb_resample_count(100, 30, 30), 100);
    CHECK_INT(pnb_resample_count(1, 120, 30), 1);
    CHECK_INT(pnb_resample_count(0, 120, 30), 0);
    CHECK_INT(pnb_resample_count(241, 120, 50), 101);
    CHECK_INT(pnb_resample_count(10, 0, 30), -1);
    CHECK_INT(pnb_resample_count(10, 30, -1), -1);
    CHECK_INT(pnb_resample_count(10, NAN, 30), -1);
    CHECK_INT(pnb_resample_count(10, 30, INFINITY), -1);
    CHECK_INT(pnb_resample_count(-1, 30, 30), -1);
    CHECK_INT(pnb_resample_count(2000000000, 1, 1000), -1);
    /* The last output time never passes the last input time. */
    int rates[] = {24, 25, 30, 50, 60, 90, 100, 120};
    for (int a = 0; a < 8; a++)
        for (int b = 0; b < 8; b++)
            for (int T = 1; T < 300; T += 37) {
                int n = pnb_resample_count(T, rates[a], rates[b]);
                CHECK((n - 1) / (double)rates[b] <= (T - 1) / (double)rates[a] + 1e-9);
                CHECK(n / (double)rates[b] > (T - 1) / (double)rates[a]);
            }

    float x[6] = {1, 2, 3, 4, 5, 6}, y[6];
    pnb_err err = {0};
    CHECK_INT(pnb_resample(x, 2, 0, 30, 30, PNB_INTERP_CUBIC, y, &err), -1);
    CHECK_INT(pnb_resample(x, 2, 3, 30, 0, PNB_INTERP_CUBIC, y, &err), -1);
    CHECK(strstr(err.msg, "resample") != NULL);
    CHECK_INT(pnb_resample(x, 2, 3, 30, 30, (pnb_interp)7, y, &err), -1);
    /* Sampling outside the input clamps to its ends. */
    pnb_resample_at(x, 2, 3, -1.0, PNB_INTERP_CUBIC, y);
    CHECK_NEAR(y[0], 1, 0);
    pnb_resample_at(x, 2, 3, 9.0, PNB_INTERP_CUBIC, y);
    CHECK_NEAR(y[2], 6, 0);
    pnb_resample_at(x, 2, 3, 0.5, PNB_INTERP_LINEAR, y);
    CHECK_NEAR(y[1], 3.5, 1e-6);
}

static void test_identity(void)
{
    int T = 97;
    float *x = sample(T, 30), *y = malloc((size_t)T * D * sizeof *y);
    pnb_err err = {0};
    for (int m = 0; m < 2; m++) {
        memset(y, 0, (size_t)T * D * sizeof *y);
        CHECK_INT(pnb_resample(x, T, D, 30, 30, (pnb_interp)m, y, &err), T);
        CHECK(memcmp(x, y, (size_t)T * D * sizeof *y) == 0);
    }
    free(x);
    free(y);
}

/* Downsampling by a whole factor lands on input frames: bit-identical
 * copies, and so the analytic values to float rounding. */
static void check_decimate(double r_in, int factor)
{
    int T = (int)(2 * r_in) + 1; /* 2 s */
    float *x = sample(T, r_in);
    int n = pnb_resample_count(T, r_in, 30);
    float *y = malloc((size_t)n * D * sizeof *y);
    pnb_err err = {0};
    CHECK_INT(pnb_resample(x, T, D, r_in, 30, PNB_INTERP_CUBIC, y, &err), 61);
    int same = 1;
    for (int k = 0; k < n; k++) same &= memcmp(y + k * D, x + k * factor * D, D * sizeof *y) == 0;
    CHECK_MSG(same, "%g -> 30 fps: output frames are not the input frames", r_in);
    double e[D];
    error_vs_signal(y, n, 30, e);
    for (int d = 0; d < D; d++) CHECK_NEAR(e[d], 0, 1e-5);
    free(x);
    free(y);
}

/* Catmull-Rom's worst error on a sine of amplitude A and w h radians per
 * input frame.  It is a cubic Hermite whose tangents are differences:
 * central ones inside, off by A (w h)^3 / 6, and second-order one-sided
 * ones at the ends, off by A (w h)^3 / 3.  A tangent error e moves the
 * curve by at most e / 4 (the tangent basis functions sum to u (1 - u) in
 * size), and exact tangents would leave A (w h)^4 / 384. */
static double cubic_bound(double A, double wh)
{
    return A * wh * wh * wh / 12 + A * wh * wh * wh * wh / 384;
}

/* Linear's worst error on the same sine: A (1 - cos(w h / 2)). */
static double linear_bound(double A, double wh)
{
    return A * (1 - cos(wh / 2));
}

/* Upsampling 30 -> 120 and a non-whole ratio 120 -> 50, against the
 * analytic signal. */
static void test_interpolate(void)
{
    pnb_err err = {0};
    int T = 61; /* 2 s at 30 fps */
    float *x = sample(T, 30);
    int n = pnb_resample_count(T, 30, 120);
    CHECK_INT(n, 241);
    float *yc = malloc((size_t)n * D * sizeof *yc), *yl = malloc((size_t)n * D * sizeof *yl);
    CHECK_INT(pnb_resample(x, T, D, 30, 120, PNB_INTERP_CUBIC, yc, &err), n);
    CHECK_INT(pnb_resample(x, T, D, 30, 120, PNB_INTERP_LINEAR, yl, &err), n);
    double ec[D], el[D];
    error_vs_signal(yc, n, 120, ec);
    error_vs_signal(yl, n, 120, el);
    double wh = 2 * PI * 1.3 / 30; /* 0.27 rad per frame */
    printf("30 -> 120 fps, 1.3 Hz sine of amplitude 20: cubic max error %.4g, linear %.4g "
           "(bounds %.4g, %.4g)\n",
           ec[0], el[0], cubic_bound(20, wh), linear_bound(20, wh));
    CHECK(ec[0] < cubic_bound(20, wh));
    CHECK(el[0] < linear_bound(20, wh) + 1e-5);
    CHECK(ec[1] < cubic_bound(10, 2 * PI * 0.7 / 30));
    CHECK(ec[0] < 0.5 * el[0]);
    CHECK(ec[1] < 0.5 * el[1]);
    /* A straight line is exact with both, ends included. */
    CHECK_NEAR(ec[2], 0, 1e-5);
    CHECK_NEAR(el[2], 0, 1e-5);
    free(x);
    free(yc);
    free(yl);

    T = 241; /* 2 s at 120 fps */
    x = sample(T, 120);
    n = pnb_resample_count(T, 120, 50);
    CHECK_INT(n, 101);
    yc = malloc((size_t)n * D * sizeof *yc);
    CHECK_INT(pnb_resample(x, T, D, 120, 50, PNB_INTERP_CUBIC, yc, &err), n);
    error_vs_signal(yc, n, 50, ec);
    wh = 2 * PI * 1.3 / 120;
    CHECK(ec[0] < cubic_bound(20, wh) + 1e-5);
    CHECK_NEAR(ec[2], 0, 1e-5);
    free(x);
    free(yc);
}

/* 120 -> 30 -> 120: the 120 fps frames that fall on 30 fps frames come
 * back exactly, the others within the cubic's error at 30 fps. */
static void test_round_trip(void)
{
    pnb_err err = {0};
    int T = 241;
    float *x = sample(T, 120);
    int n = pnb_resample_count(T, 120, 30);
    float *y = malloc((size_t)n * D * sizeof *y);
    CHECK_INT(pnb_resample(x, T, D, 120, 30, PNB_INTERP_CUBIC, y, &err), 61);
    int m = pnb_resample_count(n, 30, 120);
    CHECK_INT(m, T);
    float *z = malloc((size_t)m * D * sizeof *z);
    CHECK_INT(pnb_resample(y, n, D, 30, 120, PNB_INTERP_CUBIC, z, &err), T);
    double e = 0;
    for (int i = 0; i < T * D; i++)
        if (fabs((double)x[i] - (double)z[i]) > e) e = fabs((double)x[i] - (double)z[i]);
    double wh = 2 * PI * 1.3 / 30;
    printf("120 -> 30 -> 120 fps, 1.3 Hz sine of amplitude 20: max error %.4g\n", e);
    CHECK(e < cubic_bound(20, wh));
    for (int i = 0; i < T; i += 4) CHECK(memcmp(x + i * D, z + i * D, D * sizeof *z) == 0);
    free(x);
    free(y);
    free(z);
}

/* A real Axis Neuron take at 120 fps: body positions down to 30 fps and
 * back.  Body motion sits well below 15 Hz, so little is lost. */
static void test_real_120(void)
{
    const char *shared = check_shared_data();
    if (!shared) {
        printf("SKIP: real 120 fps take (shared data absent)\n");
        return;
    }
    char path[4096], mpath[4096];
    snprintf(path, sizeof path, "%s/axis-neuron/goldnotch-take-120fps-nodisp.bvh", shared);
    const char *src = getenv("PNB_SOURCE_DIR");
    snprintf(mpath, sizeof mpath, "%s/model/maps/pn.json", src && *src ? src : ".");
    pnb_motion mo;
    pnb_jointmap map;
    pnb_err err = {0};
    if (pnb_bvh_read(path, &mo, NULL, &err) != 0) {
        CHECK_MSG(0, "%s", err.msg);
        return;
    }
    CHECK_NEAR(mo.rate, 120, 1e-9);
    if (pnb_jointmap_load_bound(mpath, &mo.skel, &map, &err) != 0) {
        CHECK_MSG(0, "%s", err.msg);
        pnb_motion_free(&mo);
        return;
    }
    int T = mo.nframes, W = PNB_MODEL_NJOINTS * 3;
    float *pos = malloc((size_t)T * W * sizeof *pos);
    CHECK_INT(pnb_jointmap_apply_motion(&map, &mo, pos, &err), 0);
    int n = pnb_resample_count(T, 120, 30);
    float *low = malloc((size_t)n * W * sizeof *low);
    CHECK_INT(pnb_resample(pos, T, W, 120, 30, PNB_INTERP_CUBIC, low, &err), n);
    int m = pnb_resample_count(n, 30, 120);
    float *back = malloc((size_t)m * W * sizeof *back);
    CHECK_INT(pnb_resample(low, n, W, 30, 120, PNB_INTERP_CUBIC, back, &err), m);
    CHECK(m <= T && m > T - 4);
    double worst = 0, sum = 0;
    for (int f = 0; f < m; f++)
        for (int j = 0; j < PNB_MODEL_NJOINTS; j++) {
            const float *a = pos + (size_t)f * W + 3 * j, *b = back + (size_t)f * W + 3 * j;
            double dx = (double)a[0] - (double)b[0], dy = (double)a[1] - (double)b[1];
            double dz = (double)a[2] - (double)b[2];
            double d2 = dx * dx + dy * dy + dz * dz;
            sum += d2;
            if (d2 > worst) worst = d2;
        }
    double rms = sqrt(sum / ((double)m * PNB_MODEL_NJOINTS));
    printf("real take, %d frames at 120 fps -> %d at 30 -> %d at 120: joint error RMS %.4g cm, "
           "max %.4g cm\n",
           T, n, m, rms, sqrt(worst));
    CHECK(rms < 0.1);
    CHECK(sqrt(worst) < 3.0);
    free(pos);
    free(low);
    free(back);
    pnb_motion_free(&mo);
}

int main(void)
{
    test_counts();
    test_identity();
    check_decimate(120, 4);
    check_decimate(60, 2);
    check_decimate(30, 1);
    test_interpolate();
    test_round_trip();
    test_real_120();
    return check_summary("test_resample");
}
