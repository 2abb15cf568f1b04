/* The kata detector on synthetic motion (no shared data): a stick figure of
 * the 21 model joints driven by smooth, sine-like joint angles.  The armed
 * "kata" is a two-handed overhead strike with a step and a lean; the
 * unrelated motion is walking in an arc, standing, waving and raising both
 * arms sideways, and the kata's mirror image.  Streams are pieces of these
 * motions joined by 0.15 s crossfades, placed at an arbitrary position and
 * facing, with seeded gaussian noise on every coordinate.
 *
 * Checked: the kata fires once at speeds 0.85, 1 and 1.15 with the right
 * phase and speed; not on unrelated motion (nor on its mirror image when
 * both are armed, which fires the mirror instead); hysteresis (one trigger
 * per performance although the cost stays low for several ticks);
 * refractory; disarm; reset; 60 and 30 fps streams; bad arguments; and
 * that pushing never changes the heap in use (push allocates nothing by
 * design: every buffer is taken in pnb_detect_create). */
#include <malloc.h>

#include "src/splice/detect.h"
#include "src/bvh/jointmap.h"
#include "tests/support/check.h"

#define NV (PNB_MODEL_NJOINTS * 3)
#define PI 3.14159265358979323846

enum style { IDLE, WALK, WAVE, SIDE_RAISE, BOW, KATA, KATA_MIRROR };

static double clamp01(double x)
{
    return x < 0 ? 0 : x > 1 ? 1 : x;
}

static double sm(double x)
{
    x = clamp01(x);
    return x * x * (3 - 2 * x);
}

/* Joint angles of one body pose, radians; lengths in cm. */
typedef struct angles {
    double arm_fwd[2], arm_side[2], elbow[2]; /* [0] right, [1] left */
    double leg_fwd[2], knee[2];
    double lean, hip_h;
} angles;

static void set3(float *p, int j, double x, double y, double z)
{
    p[3 * j] = (float)x;
    p[3 * j + 1] = (float)y;
    p[3 * j + 2] = (float)z;
}

/* Body frame: x the performer's left, y up, z forward, hip at (0, h, 0). */
static void body_pose(const angles *a, float *p)
{
    set3(p, PNB_MJ_HIPS, 0, a->hip_h, 0);
    static const int upleg[2] = {PNB_MJ_RIGHT_UP_LEG, PNB_MJ_LEFT_UP_LEG};
    static const int arm[2] = {PNB_MJ_RIGHT_ARM, PNB_MJ_LEFT_ARM};
    for (int s = 0; s < 2; s++) {
        double side = s == 0 ? -1 : 1, x = 9 * side, y = a->hip_h - 5;
        double al = a->leg_fwd[s], ak = al - a->knee[s];
        double kx = x, ky = y - 42 * cos(al), kz = 42 * sin(al);
        set3(p, upleg[s], x, y, 0);
        set3(p, upleg[s] + 1, kx, ky, kz);
        set3(p, upleg[s] + 2, kx, ky - 40 * cos(ak), kz + 40 * sin(ak));
    }
    double cl = cos(a->lean), sl = sin(a->lean);
    static const double spine_d[6] = {10, 20, 30, 40, 55, 65};
    for (int i = 0; i < 6; i++)
        set3(p, PNB_MJ_SPINE + i, 0, a->hip_h + spine_d[i] * cl, spine_d[i] * sl);
    double sx = 0, sy = a->hip_h + 48 * cl, sz = 48 * sl; /* shoulder line */
    for (int s = 0; s < 2; s++) {
        double side = s == 0 ? -1 : 1;
        set3(p, arm[s] - 1, sx + 5 * side, sy, sz);
        double ax = sx + 18 * side, ay = sy, az = sz;
        set3(p, arm[s], ax, ay, az);
        double f = a->arm_fwd[s], b = a->arm_side[s];
        double ex = ax + 28 * side * sin(b), ey = ay - 28 * cos(b) * cos(f);
        double ez = az + 28 * cos(b) * sin(f);
        set3(p, arm[s] + 1, ex, ey, ez);
        double f2 = f + a->elbow[s];
        set3(p, arm[s] + 2, ex + 26 * side * sin(b), ey - 26 * cos(b) * cos(f2),
             ez + 26 * cos(b) * sin(f2));
    }
}

static void mirror_pose(float *p)
{
    for (int j = 0; j < PNB_MODEL_NJOINTS; j++) p[3 * j] = -p[3 * j];
    static const int pairs[7][2] = {{1, 4}, {2, 5}, {3, 6}, {13, 17}, {14, 18}, {15, 19},
                                    {16, 20}};
    for (int i = 0; i < 7; i++)
        for (int c = 0; c < 3; c++) {
            float t = p[3 * pairs[i][0] + c];
            p[3 * pairs[i][0] + c] = p[3 * pairs[i][1] + c];
            p[3 * pairs[i][1] + c] = t;
        }
}

/* A style at its own time u (s): body pose p, and the root's local
 * displacement (x, z, cm) and yaw (rad) from the piece's start. */
static void style_at(int style, double u, float *p, double *x, double *z, double *yaw)
{
    angles a;
    memset(&a, 0, sizeof a);
    a.hip_h = 95;
    a.arm_side[0] = a.arm_side[1] = 0.1;
    a.elbow[0] = a.elbow[1] = 0.1;
    *x = *z = *yaw = 0;
    double ph;
    switch (style) {
    case WALK:
        ph = 2 * PI * 0.9 * u;
        a.leg_fwd[0] = 0.45 * sin(ph);
        a.leg_fwd[1] = -a.leg_fwd[0];
        a.knee[0] = 0.3 * fmax(0, -sin(ph));
        a.knee[1] = 0.3 * fmax(0, sin(ph));
        a.arm_fwd[0] = -0.35 * sin(ph);
        a.arm_fwd[1] = 0.35 * sin(ph);
        a.elbow[0] = a.elbow[1] = 0.3;
        a.lean = 0.05;
        a.hip_h = 95 + 1.5 * cos(2 * ph);
        *yaw = 0.25 * u; /* an arc at 110 cm/s */
        *x = 440 * (1 - cos(*yaw));
        *z = 440 * sin(*yaw);
        break;
    case IDLE:
        a.arm_fwd[0] = 0.05 * sin(2 * PI * 0.25 * u);
        a.arm_fwd[1] = -a.arm_fwd[0];
        a.lean = 0.02 * sin(2 * PI * 0.2 * u);
        break;
    case WAVE:
        a.arm_side[0] = 2.3 * sm(u / 0.4);
        a.elbow[0] = 0.5 + 0.4 * sin(2 * PI * 1.6 * u);
        break;
    case SIDE_RAISE:
        a.arm_side[0] = a.arm_side[1] = 0.1 + 1.6 * sin(PI * clamp01(fmod(u, 2.0) / 1.6));
        break;
    case BOW:
        a.lean = 0.9 * sin(PI * clamp01(fmod(u, 3.0) / 1.5));
        break;
    case KATA:
    case KATA_MIRROR:
        for (int s = 0; s < 2; s++) {
            double v = u - 0.1 * s, k = s == 0 ? 1 : 0.8;
            a.arm_fwd[s] = k * (2.6 * sm(v / 0.7) - 1.4 * sm((v - 0.7) / 0.4) -
                                1.2 * sm((v - 1.3) / 0.7));
            a.arm_side[s] = 0.15;
            a.elbow[s] = 0.5 * sin(PI * clamp01(u / 2));
        }
        a.leg_fwd[0] = 0.35 * sm(u / 0.6) - 0.35 * sm((u - 1.4) / 0.6);
        a.leg_fwd[1] = -0.2 * sm(u / 0.6) + 0.2 * sm((u - 1.4) / 0.6);
        a.lean = 0.25 * sin(PI * clamp01(u / 1.6));
        a.hip_h = 95 - 6 * sin(PI * clamp01(u / 1.6));
        *z = 25 * sm(u / 0.6) - 25 * sm((u - 1.4) / 0.6);
        break;
    }
    body_pose(&a, p);
    if (style == KATA_MIRROR) mirror_pose(p);
}

/* Places a body pose: yaw about the hip's vertical, then the root. */
static void place(float *p, double yaw, double x, double z)
{
    double c = cos(yaw), s = sin(yaw);
    for (int j = 0; j < PNB_MODEL_NJOINTS; j++) {
        double px = (double)p[3 * j], pz = (double)p[3 * j + 2];
        p[3 * j] = (float)(c * px + s * pz + x);
        p[3 * j + 2] = (float)(-s * px + c * pz + z);
    }
}

/* The pose of a piece of style at time u, from a root (x0, z0, yaw0). */
static void piece_pose(int style, double u, double x0, double z0, double yaw0, float *p)
{
    double x, z, yaw;
    style_at(style, u, p, &x, &z, &yaw);
    place(p, yaw, 0, 0);
    double c = cos(yaw0), s = sin(yaw0);
    place(p, yaw0, x0 + c * x + s * z, z0 - s * x + c * z);
}

typedef struct piece {
    int style;
    double dur, speed; /* seconds in the stream; the style's clock runs speed times as fast */
} piece;

#define MAX_PIECES 64
#define FADE_S 0.15

typedef struct stream {
    float *pos;                  /* (T, 63) */
    int T;
    double rate;
    long long start[MAX_PIECES]; /* first frame of each piece */
} stream;

static unsigned long long rng_state;

static double gauss(void)
{
    double u[2];
    for (int i = 0; i < 2; i++) {
        rng_state = rng_state * 6364136223846793005ULL + 1442695040888963407ULL;
        u[i] = ((double)(rng_state >> 11) + 0.5) / 9007199254740992.0;
    }
    return sqrt(-2 * log(u[0])) * cos(2 * PI * u[1]);
}

/* Pieces back to back from root (x, z, yaw); the last FADE_S of a piece
 * blends into the next piece's first pose, so every piece starts intact at
 * its start frame.  Noise sigma cm on every coordinate. */
static void make_stream(const piece *pc, int n, double rate, double yaw, double sigma,
                        unsigned seed, stream *st)
{
    double rx[MAX_PIECES + 1], rz[MAX_PIECES + 1], ry[MAX_PIECES + 1], t0[MAX_PIECES + 1];
    rx[0] = 300;
    rz[0] = -150;
    ry[0] = yaw;
    t0[0] = 0;
    float tmp[NV];
    for (int i = 0; i < n; i++) {
        double x, z, dy, ue = pc[i].dur * pc[i].speed;
        style_at(pc[i].style, ue, tmp, &x, &z, &dy);
        double c = cos(ry[i]), s = sin(ry[i]);
        rx[i + 1] = rx[i] + c * x + s * z;
        rz[i + 1] = rz[i] - s * x + c * z;
        ry[i + 1] = ry[i] + dy;
        t0[i + 1] = t0[i] + pc[i].dur;
    }
    st->rate = rate;
    st->T = (int)floor(t0[n] * rate);
    st->pos = malloc((size_t)st->T * NV * sizeof *st->pos);
    int cur = 0;
    for (int i = 0; i < n; i++) st->start[i] = (long long)ceil(t0[i] * rate - 1e-9);
    rng_state = seed;
    for (int f = 0; f < st->T; f++) {
        double t = f / rate;
        while (cur + 1 < n && t >= t0[cur + 1] - 1e-12) cur++;
        float *p = st->pos + (size_t)f * NV;
        piece_pose(pc[cur].style, (t - t0[cur]) * pc[cur].speed, rx[cur], rz[cur], ry[cur], p);
        double fade_start = t0[cur + 1] - FADE_S;
        if (cur + 1 < n && t > fade_start) {
            double w = (t - fade_start) / FADE_S;
            piece_pose(pc[cur + 1].style, 0, rx[cur + 1], rz[cur + 1], ry[cur + 1], tmp);
            for (int k = 0; k < NV; k++)
                p[k] = (float)((1 - w) * (double)p[k] + w * (double)tmp[k]);
        }
        for (int k = 0; k < NV; k++) p[k] += (float)(sigma * gauss());
    }
}

/* The armed segment: 2 s of a style at 30 fps, at the origin facing +Z. */
static float seg_buf[61 * NV];
static const float *segment_of(int style)
{
    for (int f = 0; f < 61; f++) piece_pose(style, f / 30.0, 0, 0, 0, seg_buf + (size_t)f * NV);
    return seg_buf;
}

#define MAX_HITS 32
typedef struct run_result {
    int n;
    pnb_detect_hit hit[MAX_HITS];
    double min_cost;   /* over the whole run, segment 0 */
    int low_ticks;     /* pushes with segment 0's cost below threshold */
} run_result;

static void run(pnb_detector *d, const stream *st, int from, int to, run_result *r)
{
    memset(r, 0, sizeof *r);
    r->min_cost = INFINITY;
    pnb_detect_opts o;
    pnb_detect_opts_default(&o, st->rate);
    double last = INFINITY;
    for (int f = from; f < to; f++) {
        pnb_detect_hit h;
        if (pnb_detect_push(d, st->pos + (size_t)f * NV, &h) == 1 && r->n < MAX_HITS)
            r->hit[r->n++] = h;
        double c = pnb_detect_cost(d, 0);
        if (c < r->min_cost) r->min_cost = c;
        if (c != last && c < o.threshold) r->low_ticks++;
        last = c;
    }
}

static pnb_detector *make_detector(double rate, double refractory, int max_seg)
{
    pnb_detect_opts o;
    pnb_detect_opts_default(&o, rate);
    o.refractory_s = refractory;
    pnb_err err = {0};
    pnb_detector *d = pnb_detect_create(&o, max_seg, &err);
    CHECK_MSG(d != NULL, "create: %s", err.msg);
    return d;
}

static int arm(pnb_detector *d, const char *name, int style)
{
    pnb_err err = {0};
    int id = pnb_detect_arm(d, name, segment_of(style), 61, 30.0, &err);
    CHECK_MSG(id >= 0, "arm %s: %s", name, err.msg);
    return id;
}

/* Walk, the kata at speed s, walk: one trigger, right phase and speed. */
static void test_speeds(double rate)
{
    static const double speeds[3] = {0.85, 1.0, 1.15};
    for (int i = 0; i < 3; i++) {
        double s = speeds[i];
        if (rate != 120 && s != 1.0) continue;
        pnb_detector *d = make_detector(rate, 0, 4);
        if (!d) return;
        CHECK_INT(arm(d, "kata", KATA), 0);
        CHECK_INT(arm(d, "wave", WAVE), 1);
        piece pc[3] = {{WALK, 3, 1}, {KATA, 2 / s, s}, {WALK, 3, 1}};
        stream st;
        make_stream(pc, 3, rate, 0.7 + i, 0.5, 11u + (unsigned)i, &st);
        run_result r;
        run(d, &st, 0, st.T, &r);
        CHECK_MSG(r.n == 1, "rate %g speed %.2f: %d triggers", rate, s, r.n);
        if (r.n >= 1) {
            const pnb_detect_hit *h = &r.hit[0];
            double truth = s * (double)(h->frame - st.start[1]);
            double open_end = (double)st.start[1] + pnb_detect_opening_end(d) / s;
            printf("rate %g speed %.2f: phase %.1f (true %.1f) frames, speed %.3f, cost %.4f, "
                   "latency %.3f s\n", rate, s, h->phase, truth, h->speed, h->cost,
                   ((double)h->frame - open_end) / rate);
            CHECK_INT(h->id, 0);
            CHECK_STR(h->name, "kata");
            CHECK_NEAR(h->phase / rate, truth / rate, 0.05);
            CHECK_NEAR(h->speed, s, 0.08);
            CHECK(((double)h->frame - open_end) / rate > -0.1);
            CHECK(((double)h->frame - open_end) / rate < 0.2);
            pnb_detect_opts o;
            pnb_detect_opts_default(&o, rate);
            CHECK(h->cost < 0.5 * o.threshold);
        }
        /* Hysteresis: the cost stayed low over several ticks, yet one
         * trigger came out. */
        CHECK_MSG(r.low_ticks >= 2, "low-cost ticks %d", r.low_ticks);
        free(st.pos);
        pnb_detect_free(d);
    }
}

/* A minute of unrelated motion, the kata's mirror image included. */
static void test_unrelated(void)
{
    pnb_detector *d = make_detector(120, 0, 4);
    if (!d) return;
    arm(d, "kata", KATA);
    piece pc[12] = {{IDLE, 4, 1}, {WALK, 8, 1}, {WAVE, 5, 1}, {SIDE_RAISE, 6, 1},
                    {BOW, 6, 1}, {WALK, 6, 1.2}, {KATA_MIRROR, 3, 1}, {IDLE, 3, 1},
                    {SIDE_RAISE, 6, 0.8}, {WAVE, 4, 1.3}, {KATA_MIRROR, 3, 1.15}, {WALK, 6, 1}};
    stream st;
    make_stream(pc, 12, 120, -2.0, 0.5, 99u, &st);
    run_result r;
    run(d, &st, 0, st.T, &r);
    printf("unrelated %.0f s: %d triggers, lowest kata cost %.4f\n", st.T / 120.0, r.n,
           r.min_cost);
    CHECK_INT(r.n, 0);
    pnb_detect_opts o;
    pnb_detect_opts_default(&o, 120);
    CHECK(r.min_cost > 1.25 * o.threshold);
    /* With the mirror armed too, its performances fire it, not the kata. */
    pnb_detect_reset(d);
    CHECK_INT(arm(d, "kata-mirror", KATA_MIRROR), 1);
    run(d, &st, 0, st.T, &r);
    CHECK_INT(r.n, 2);
    for (int i = 0; i < r.n; i++) CHECK_INT(r.hit[i].id, 1);
    free(st.pos);
    pnb_detect_free(d);
}

/* Two openings 1.2 s apart: two triggers without refractory, one with. */
static void test_refractory(void)
{
    piece pc[4] = {{WALK, 3, 1}, {KATA, 1.2, 1}, {KATA, 2, 1}, {WALK, 2, 1}};
    stream st;
    make_stream(pc, 4, 120, 0.3, 0.5, 5u, &st);
    for (int k = 0; k < 2; k++) {
        pnb_detector *d = make_detector(120, k == 0 ? 0 : 3.0, 2);
        if (!d) break;
        arm(d, "kata", KATA);
        run_result r;
        run(d, &st, 0, st.T, &r);
        CHECK_MSG(r.n == (k == 0 ? 2 : 1), "refractory %s: %d triggers", k ? "3 s" : "0",
                  r.n);
        pnb_detect_free(d);
    }
    free(st.pos);
}

/* Disarm stops it; arming again mid-stream brings it back. */
static void test_disarm(void)
{
    piece pc[4] = {{WALK, 3, 1}, {KATA, 2, 1}, {WALK, 3, 1}, {KATA, 2, 1}};
    stream st;
    make_stream(pc, 4, 120, 1.0, 0.5, 7u, &st);
    pnb_detector *d = make_detector(120, 0, 2);
    if (!d) return;
    arm(d, "kata", KATA);
    pnb_detect_disarm_all(d);
    CHECK_INT(pnb_detect_count(d), 0);
    CHECK(isinf(pnb_detect_cost(d, 0)));
    run_result r;
    int mid = (int)st.start[2];
    run(d, &st, 0, mid, &r);
    CHECK_INT(r.n, 0);
    CHECK_INT(arm(d, "kata", KATA), 0); /* ids start again at 0 */
    CHECK_INT(pnb_detect_count(d), 1);
    run(d, &st, mid, st.T, &r);
    CHECK_INT(r.n, 1);
    free(st.pos);
    pnb_detect_free(d);
}

/* A reset in the middle of an opening forgets its first part. */
static void test_reset(void)
{
    piece pc[4] = {{WALK, 3, 1}, {KATA, 2, 1}, {WALK, 3, 1}, {KATA, 2, 1}};
    stream st;
    make_stream(pc, 4, 120, -0.4, 0.5, 8u, &st);
    pnb_detector *d = make_detector(120, 0, 2);
    if (!d) return;
    arm(d, "kata", KATA);
    int cut = (int)st.start[1] + 36; /* 0.3 s into the opening */
    run_result r;
    run(d, &st, 0, cut, &r);
    CHECK_INT(r.n, 0);
    pnb_detect_reset(d);
    CHECK(isinf(pnb_detect_cost(d, 0)));
    run(d, &st, cut, (int)st.start[3], &r);
    CHECK_INT(r.n, 0);
    run(d, &st, (int)st.start[3], st.T, &r);
    CHECK_INT(r.n, 1);
    free(st.pos);
    pnb_detect_free(d);
}

/* Pushing never changes the heap in use. */
static void test_no_alloc(void)
{
    piece pc[2] = {{WALK, 4, 1}, {KATA, 2, 1}};
    stream st;
    make_stream(pc, 2, 120, 0, 0.5, 3u, &st);
    pnb_detector *d = make_detector(120, 0, 10);
    if (!d) return;
    for (int i = 0; i < 10; i++) arm(d, i % 2 ? "wave" : "kata", i % 2 ? WAVE : KATA);
    struct mallinfo2 before = mallinfo2();
    int hits = 0;
    pnb_detect_hit h;
    for (int f = 0; f < st.T; f++) hits += pnb_detect_push(d, st.pos + (size_t)f * NV, &h);
    pnb_detect_reset(d);
    struct mallinfo2 after = mallinfo2();
    CHECK_INT(after.uordblks, before.uordblks);
    CHECK(hits >= 1);
    free(st.pos);
    pnb_detect_free(d);
}

static void check_err(const pnb_err *err, const char *word)
{
    CHECK_MSG(strstr(err->msg, word) != NULL, "message \"%s\" lacks \"%s\"", err->msg, word);
}

static void test_bad_args(void)
{
    pnb_err err = {0};
    pnb_detect_opts o;
    CHECK(pnb_detect_create(NULL, 4, &err) == NULL);
    check_err(&err, "options");
    struct { const char *word; int field; double v; } bad[] = {
        {"stream rate", 0, 0}, {"stream rate", 0, NAN}, {"comparison rate", 1, -1},
        {"opening", 2, 0}, {"opening", 2, 0.02}, {"band", 3, 0.9}, {"threshold", 4, 0},
        {"release", 5, 0.01}, {"refractory", 6, -1}};
    for (size_t i = 0; i < sizeof bad / sizeof bad[0]; i++) {
        pnb_detect_opts_default(&o, 120);
        double *f[7] = {&o.rate, &o.compare_rate, &o.opening_s, &o.band, &o.threshold,
                        &o.release, &o.refractory_s};
        *f[bad[i].field] = bad[i].v;
        err.msg[0] = '\0';
        CHECK(pnb_detect_create(&o, 4, &err) == NULL);
        check_err(&err, bad[i].word);
    }
    pnb_detect_opts_default(&o, 120);
    CHECK(pnb_detect_create(&o, 0, &err) == NULL);
    check_err(&err, "segments");
    o.rate = 1000;
    o.compare_rate = 100;
    o.opening_s = 10;
    o.band = 0.8;
    CHECK(pnb_detect_create(&o, PNB_DETECT_MAX_SEGMENTS, &err) == NULL);
    check_err(&err, "would take");
    pnb_detect_opts_default(&o, 120);
    pnb_detector *d = pnb_detect_create(&o, 1, &err);
    CHECK(d != NULL);
    if (!d) return;
    const float *seg = segment_of(KATA);
    CHECK_INT(pnb_detect_arm(d, NULL, seg, 61, 30, &err), -1);
    check_err(&err, "name");
    CHECK_INT(pnb_detect_arm(d, "", seg, 61, 30, &err), -1);
    check_err(&err, "name");
    char longname[100];
    memset(longname, 'a', sizeof longname - 1);
    longname[99] = '\0';
    CHECK_INT(pnb_detect_arm(d, longname, seg, 61, 30, &err), -1);
    check_err(&err, "name");
    CHECK_INT(pnb_detect_arm(d, "k", seg, 12, 30, &err), -1); /* 0.37 s < the opening */
    check_err(&err, "needs");
    CHECK(pnb_detect_min_seconds(d) > 0.5 && pnb_detect_min_seconds(d) < 0.6);
    CHECK_INT(pnb_detect_arm(d, "k", seg, 61, 0, &err), -1);
    check_err(&err, "rate");
    CHECK_INT(pnb_detect_arm(d, "k", NULL, 61, 30, &err), -1);
    check_err(&err, "no frames");
    float nanseg[61 * NV];
    memcpy(nanseg, seg, sizeof nanseg);
    nanseg[5 * NV + 7] = NAN;
    CHECK_INT(pnb_detect_arm(d, "k", nanseg, 61, 30, &err), -1);
    check_err(&err, "not finite");
    float flat[61 * NV];
    memset(flat, 0, sizeof flat);
    CHECK_INT(pnb_detect_arm(d, "k", flat, 61, 30, &err), -1);
    check_err(&err, "legs");
    CHECK_INT(pnb_detect_count(d), 0);
    CHECK_INT(pnb_detect_arm(d, "k", seg, 61, 30, &err), 0);
    CHECK_INT(pnb_detect_arm(d, "k2", seg, 61, 30, &err), -1);
    check_err(&err, "already 1");
    /* A non-finite live frame is skipped, not fatal. */
    float bad_frame[NV];
    memcpy(bad_frame, seg, sizeof bad_frame);
    bad_frame[0] = INFINITY;
    pnb_detect_hit h;
    CHECK_INT(pnb_detect_push(d, bad_frame, &h), 0);
    CHECK(isinf(pnb_detect_cost(d, 0)));
    CHECK(isinf(pnb_detect_cost(d, 5)));
    pnb_detect_free(d);
    pnb_detect_free(NULL);
}

int main(void)
{
    test_speeds(120);
    test_speeds(60);
    test_speeds(30);
    test_unrelated();
    test_refractory();
    test_disarm();
    test_reset();
    test_no_alloc();
    test_bad_args();
    return check_summary("test_detect");
}
