/* The kata scripts: four kamae, five strikes with their footwork, and the
 * performance that strings them together with idle holds.
 *
 * The performer stands hidari (left foot and left hand forward) except in
 * waki-no-kamae, and always holds the naginata with the left hand nearer
 * the blade: the hands never change places on the pole, so they stay a
 * pole's grip apart.  Positions are cm on the floor from the kata's
 * origin, the grip is cm from the hips joint, angles are degrees (axes as
 * in synth_internal.h).
 */
#include "src/synth/synth_internal.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>

/* ---- PRNG ---------------------------------------------------------------- */

uint64_t pnb_synth_next(pnb_synth_rng *r)
{
    uint64_t z = (r->s += 0x9e3779b97f4a7c15ULL);
    z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ULL;
    z = (z ^ (z >> 27)) * 0x94d049bb133111ebULL;
    return z ^ (z >> 31);
}

double pnb_synth_uniform(pnb_synth_rng *r, double lo, double hi)
{
    return lo + (hi - lo) * (double)(pnb_synth_next(r) >> 11) * (1.0 / 9007199254740992.0);
}

void pnb_synth_script_free(pnb_synth_script *sc)
{
    free(sc->keys);
    memset(sc, 0, sizeof *sc);
}

/* ---- poses ------------------------------------------------------------- */

#define ELBOWS {{-0.7, -1.0, -0.3}, {0.6, -1.0, -0.2}}

static const pnb_synth_pose chudan = {
    .heading = -30, .weight = 0.45, .ext = 0.975, .sway = 1, .spine = {-5, 8, 0},
    .grip = {-2, 2, 25}, .dir = {10, 12}, .spacing = 40, .elbow = ELBOWS};
static const pnb_synth_pose hasso = {
    .heading = -30, .weight = 0.45, .ext = 0.975, .sway = 1, .spine = {-10, 4, 0},
    .grip = {-14, 35, 16}, .dir = {-160, 70}, .spacing = 38,
    .elbow = {{-0.8, -1.0, -0.2}, {0.2, -1.0, 0.2}}};
static const pnb_synth_pose waki = {
    .heading = 30, .weight = 0.55, .ext = 0.975, .sway = 1, .spine = {10, 6, 0},
    .grip = {12, 10, 8}, .dir = {160, -25}, .spacing = 40,
    .elbow = {{-0.4, -1.0, 0.1}, {0.8, -1.0, -0.3}}};
static const pnb_synth_pose jodan = {
    .heading = -25, .weight = 0.45, .ext = 0.975, .sway = 1, .spine = {-5, -2, 0},
    .grip = {0, 78, 10}, .dir = {0, 135}, .spacing = 38,
    .elbow = {{-0.6, -0.2, 0.8}, {0.6, -0.2, 0.8}}};

/* Feet (ankle x, z, yaw) of the hidari stances and of waki (migi). */
static const double feet_hidari[2][3] = {{-10, -20, -40}, {8, 20, 0}};
static const double feet_migi[2][3] = {{-8, 20, 0}, {10, -20, 40}};

/* ---- the script builder ------------------------------------------------ */

typedef struct builder {
    pnb_synth_script *sc;
    pnb_synth_pose cur;   /* the state the next key stores */
    double t;             /* s: time of the last key */
    double origin[2];     /* x, z the feet's places are measured from */
    pnb_synth_rng *r;
    int oom;
} builder;

static double jitter(builder *b, double a)
{
    return pnb_synth_uniform(b->r, -a, a);
}

/* Appends a key dt (+-10 %) after the last one.  A foot keyed here is
 * also keyed at the previous key, so each step runs within one interval. */
static void b_key(builder *b, double dt, unsigned mask)
{
    pnb_synth_script *sc = b->sc;
    if (b->oom) return;
    if (sc->n == sc->cap) {
        int cap = sc->cap ? 2 * sc->cap : 64;
        pnb_synth_key *k = realloc(sc->keys, (size_t)cap * sizeof *k);
        if (!k) {
            b->oom = 1;
            return;
        }
        sc->keys = k;
        sc->cap = cap;
    }
    if (sc->n == 0) mask = PNB_SYNTH_ALL;
    else b->t += dt * (1.0 + jitter(b, 0.1));
    unsigned feet = mask & (PNB_SYNTH_FOOT_R | PNB_SYNTH_FOOT_L);
    if (sc->n > 0) sc->keys[sc->n - 1].mask |= feet;
    sc->keys[sc->n++] = (pnb_synth_key){b->t, mask, b->cur};
    b->cur.lift[0] = b->cur.lift[1] = 0.0;
    memset(b->cur.arc, 0, sizeof b->cur.arc);
}

/* Sets the tracks in which (ROOT, TORSO, WEAPON bits) from pose p, with a
 * few degrees and centimetres of variation. */
static void b_body(builder *b, const pnb_synth_pose *p, unsigned which)
{
    pnb_synth_pose *c = &b->cur;
    if (which & PNB_SYNTH_ROOT) {
        c->heading = p->heading + jitter(b, 2.0);
        c->pitch = p->pitch + jitter(b, 1.0);
        c->roll = p->roll + jitter(b, 1.0);
        c->weight = p->weight + jitter(b, 0.03);
        c->ext = p->ext + jitter(b, 0.004);
        c->sway = p->sway;
    }
    if (which & PNB_SYNTH_TORSO) {
        for (int k = 0; k < 3; k++) c->spine[k] = p->spine[k] + jitter(b, 2.0);
        for (int k = 0; k < 2; k++) c->look[k] = p->look[k] + jitter(b, 1.5);
    }
    if (which & PNB_SYNTH_WEAPON) {
        for (int k = 0; k < 3; k++) c->grip[k] = p->grip[k] + jitter(b, 1.2);
        for (int k = 0; k < 2; k++) c->dir[k] = p->dir[k] + jitter(b, 2.5);
        c->spacing = p->spacing + jitter(b, 1.5);
        memcpy(c->arc, p->arc, sizeof c->arc);
        for (int i = 0; i < 2; i++)
            for (int k = 0; k < 3; k++) c->elbow[i][k] = p->elbow[i][k] + jitter(b, 0.05);
    }
}

/* A step of foot i (0 right, 1 left) to (x, z) from the origin, turned to
 * yaw, lifted lift cm at its height; key it with the foot's bit. */
static void b_step(builder *b, int i, double x, double z, double yaw, double lift)
{
    b->cur.foot[i][0] = b->origin[0] + x + jitter(b, 1.2);
    b->cur.foot[i][1] = b->origin[1] + z + jitter(b, 1.2);
    b->cur.foot[i][2] = yaw + jitter(b, 3.0);
    b->cur.lift[i] = lift * (1.0 + jitter(b, 0.2));
}

#define FOOT(i) ((i) == 0 ? PNB_SYNTH_FOOT_R : PNB_SYNTH_FOOT_L)

/* ---- the kata -------------------------------------------------------------
 *
 * Each script starts with cur in its starting kamae (keyed) and ends with
 * a key in its final kamae.  Times are nominal seconds per interval.
 */

static void hold(builder *b, double seconds)
{
    b_key(b, seconds, PNB_SYNTH_BODY);
}

/* A kamae held with breathing and weight shifts, and a small settle. */
static void kata_kamae(builder *b, const pnb_synth_pose *k)
{
    pnb_synth_pose p = *k;
    p.weight += 0.04;
    b_body(b, &p, PNB_SYNTH_ROOT);
    b_key(b, 1.2, PNB_SYNTH_ROOT);
    b_body(b, k, PNB_SYNTH_ROOT);
    b_key(b, 1.2, PNB_SYNTH_ROOT);
    hold(b, 0.1);
}

/* Okuri-ashi forward: the front (left) foot steps d cm, the back follows. */
static void okuri_forward(builder *b, const pnb_synth_pose *hit, double d, double dt_hit)
{
    b_body(b, hit, PNB_SYNTH_BODY);
    b_step(b, 1, feet_hidari[1][0], feet_hidari[1][1] + d, feet_hidari[1][2], 2.0);
    b_key(b, dt_hit, PNB_SYNTH_BODY | PNB_SYNTH_FOOT_L);
    pnb_synth_pose follow = b->cur;
    follow.weight = 0.5;
    b_body(b, &follow, PNB_SYNTH_ROOT);
    b_step(b, 0, feet_hidari[0][0], feet_hidari[0][1] + d, feet_hidari[0][2], 1.5);
    b_key(b, 0.22, PNB_SYNTH_ROOT | PNB_SYNTH_FOOT_R);
}

/* Hiki okuri-ashi back to the origin's hidari stance, ending in chudan:
 * the back foot steps first, then the front. */
static void okuri_back(builder *b)
{
    pnb_synth_pose mid = chudan;
    mid.weight = 0.4;
    b_body(b, &mid, PNB_SYNTH_BODY);
    b_step(b, 0, feet_hidari[0][0], feet_hidari[0][1], feet_hidari[0][2], 1.5);
    b_key(b, 0.35, PNB_SYNTH_BODY | PNB_SYNTH_FOOT_R);
    b_body(b, &chudan, PNB_SYNTH_BODY);
    b_step(b, 1, feet_hidari[1][0], feet_hidari[1][1], feet_hidari[1][2], 1.5);
    b_key(b, 0.3, PNB_SYNTH_BODY | PNB_SYNTH_FOOT_L);
    hold(b, 0.25);
}

static void kata_men(builder *b)
{
    hold(b, 0.25);
    pnb_synth_pose up = chudan;
    up.sway = 0.3, up.weight = 0.4, up.spine[1] = 0, up.look[1] = -5;
    up.grip[0] = 0, up.grip[1] = 72, up.grip[2] = 14, up.dir[0] = 0, up.dir[1] = 120;
    up.arc[2] = 18;
    up.elbow[0][0] = -1, up.elbow[0][1] = -0.2, up.elbow[1][0] = 1, up.elbow[1][1] = -0.2;
    b_body(b, &up, PNB_SYNTH_BODY);
    b_key(b, 0.4, PNB_SYNTH_BODY);
    pnb_synth_pose hit = up;
    hit.weight = 0.7, hit.ext = 0.965, hit.heading = -20, hit.spine[1] = 10, hit.look[1] = 0;
    hit.grip[0] = 0, hit.grip[1] = 28, hit.grip[2] = 38, hit.dir[0] = 0, hit.dir[1] = 12;
    hit.elbow[0][0] = -0.5, hit.elbow[0][1] = -1, hit.elbow[1][0] = 0.5, hit.elbow[1][1] = -1;
    okuri_forward(b, &hit, 30, 0.25);
    hold(b, 0.3);
    okuri_back(b);
}

static void kata_kote(builder *b)
{
    hold(b, 0.25);
    pnb_synth_pose up = chudan;
    up.sway = 0.3, up.grip[1] = 22, up.grip[2] = 24, up.dir[1] = 50;
    b_body(b, &up, PNB_SYNTH_BODY);
    b_key(b, 0.3, PNB_SYNTH_BODY);
    pnb_synth_pose hit = up;
    hit.weight = 0.65, hit.ext = 0.968, hit.spine[1] = 10;
    hit.grip[1] = 12, hit.grip[2] = 34, hit.dir[0] = 14, hit.dir[1] = -4;
    okuri_forward(b, &hit, 20, 0.2);
    hold(b, 0.25);
    okuri_back(b);
}

static void kata_tsuki(builder *b)
{
    hold(b, 0.25);
    pnb_synth_pose draw = chudan;
    draw.sway = 0.3, draw.weight = 0.4, draw.grip[2] = 14, draw.dir[1] = 10;
    b_body(b, &draw, PNB_SYNTH_BODY);
    b_key(b, 0.3, PNB_SYNTH_BODY);
    pnb_synth_pose hit = draw;
    hit.weight = 0.7, hit.ext = 0.965, hit.spine[1] = 12, hit.heading = -35;
    hit.grip[0] = 0, hit.grip[1] = 10, hit.grip[2] = 34, hit.dir[0] = 5, hit.dir[1] = 8;
    okuri_forward(b, &hit, 25, 0.22);
    hold(b, 0.3);
    okuri_back(b);
}

/* Ayumi-ashi: from hasso the right foot walks past the left as the blade
 * comes round to the side of the torso; the right foot walks back. */
static void kata_do(builder *b)
{
    hold(b, 0.25);
    pnb_synth_pose up = hasso;
    up.sway = 0.3, up.weight = 0.6, up.grip[1] = 45, up.dir[1] = 80;
    b_body(b, &up, PNB_SYNTH_BODY);
    b_key(b, 0.35, PNB_SYNTH_BODY);
    pnb_synth_pose hit = up;
    hit.heading = -10, hit.weight = 0.35, hit.ext = 0.965, hit.spine[0] = -10, hit.spine[1] = 8;
    hit.grip[0] = 0, hit.grip[1] = 14, hit.grip[2] = 22, hit.dir[0] = -15, hit.dir[1] = -3;
    hit.arc[0] = -10, hit.arc[2] = 10;
    hit.elbow[0][0] = -0.8, hit.elbow[0][1] = -1, hit.elbow[1][0] = 0.2;
    b_body(b, &hit, PNB_SYNTH_BODY);
    b_step(b, 0, -8, 45, -10, 3.0);
    b_key(b, 0.4, PNB_SYNTH_BODY | PNB_SYNTH_FOOT_R);
    hold(b, 0.3);
    b_body(b, &chudan, PNB_SYNTH_BODY);
    b_step(b, 0, feet_hidari[0][0], feet_hidari[0][1], feet_hidari[0][2], 3.0);
    b_key(b, 0.45, PNB_SYNTH_BODY | PNB_SYNTH_FOOT_R);
    hold(b, 0.25);
}

/* Ayumi-ashi from waki (right foot forward): the left foot walks past the
 * right as the blade sweeps low to the shin; the body settles in chudan
 * where it stepped, then the right foot takes the hidari stance again. */
static void kata_sune(builder *b)
{
    hold(b, 0.25);
    pnb_synth_pose hit = chudan;
    hit.sway = 0.3, hit.weight = 0.65, hit.ext = 0.955, hit.spine[1] = 20;
    hit.grip[0] = 2, hit.grip[1] = 8, hit.grip[2] = 22, hit.dir[0] = 10, hit.dir[1] = -25;
    hit.arc[0] = 12;
    b_body(b, &hit, PNB_SYNTH_BODY);
    b_step(b, 1, feet_hidari[1][0], feet_hidari[1][1] + 20, feet_hidari[1][2], 3.0);
    b_key(b, 0.45, PNB_SYNTH_BODY | PNB_SYNTH_FOOT_L);
    hold(b, 0.3);
    b_body(b, &chudan, PNB_SYNTH_BODY);
    b_step(b, 0, feet_hidari[0][0], feet_hidari[0][1] + 20, feet_hidari[0][2], 1.5);
    b_key(b, 0.45, PNB_SYNTH_BODY | PNB_SYNTH_FOOT_R);
    hold(b, 0.25);
}

/* ---- the library --------------------------------------------------------- */

typedef struct kata_def {
    pnb_synth_info info;
    const pnb_synth_pose *start, *end;
    void (*script)(builder *b);   /* NULL for a held kamae */
} kata_def;

enum { K_CHUDAN, K_HASSO, K_WAKI, K_JODAN, K_MEN, K_KOTE, K_SUNE, K_DO, K_TSUKI, K_N };

static const kata_def library[K_N] = {
    {{"chudan-no-kamae", {"kamae", "chudan", NULL},
      "middle stance, left foot and hand forward, the blade at the opponent's solar plexus"},
     &chudan, &chudan, NULL},
    {{"hasso-no-kamae", {"kamae", "hasso", NULL},
      "the naginata upright by the right shoulder, blade up"}, &hasso, &hasso, NULL},
    {{"waki-no-kamae", {"kamae", "waki", NULL},
      "right foot forward, the blade hidden low behind the left side"}, &waki, &waki, NULL},
    {{"jodan-no-kamae", {"kamae", "jodan", NULL},
      "the naginata raised above the head, the blade up and back"}, &jodan, &jodan, NULL},
    {{"men-uchi", {"strike", "men", "okuri-ashi", NULL},
      "from chudan: raise overhead, step in and cut to the head, step back to chudan"},
     &chudan, &chudan, kata_men},
    {{"kote-uchi", {"strike", "kote", "okuri-ashi", NULL},
      "from chudan: a small raise and a quick cut to the wrist, back to chudan"},
     &chudan, &chudan, kata_kote},
    {{"sune-uchi", {"strike", "sune", "ayumi-ashi", NULL},
      "from waki: a low sweep to the shin while walking one step, ending in chudan"},
     &waki, &chudan, kata_sune},
    {{"do-uchi", {"strike", "do", "ayumi-ashi", NULL},
      "from hasso: walk one step and cut round to the side of the torso, back to chudan"},
     &hasso, &chudan, kata_do},
    {{"tsuki", {"strike", "tsuki", "okuri-ashi", NULL},
      "from chudan: a thrust to the throat with a step in, back to chudan"},
     &chudan, &chudan, kata_tsuki},
};

int pnb_synth_count(void)
{
    return K_N;
}

const pnb_synth_info *pnb_synth_info_at(int i)
{
    return i >= 0 && i < K_N ? &library[i].info : NULL;
}

int pnb_synth_find(const char *name)
{
    for (int i = 0; i < K_N; i++)
        if (strcmp(library[i].info.name, name) == 0) return i;
    return -1;
}

static const double (*feet_for(const pnb_synth_pose *k))[3]
{
    return k == &waki ? feet_migi : feet_hidari;
}

static void set_feet(builder *b, const double feet[2][3])
{
    for (int i = 0; i < 2; i++) {
        b->cur.foot[i][0] = b->origin[0] + feet[i][0];
        b->cur.foot[i][1] = b->origin[1] + feet[i][1];
        b->cur.foot[i][2] = feet[i][2];
    }
}

static int finish(builder *b, pnb_err *err)
{
    if (!b->oom) return 0;
    pnb_synth_script_free(b->sc);
    return pnb_err_set(err, "synth: out of memory for a script");
}

int pnb_synth_kata_clip(int i, pnb_synth_rng *r, pnb_synth_script *sc, pnb_err *err)
{
    memset(sc, 0, sizeof *sc);
    if (i < 0 || i >= K_N) return pnb_err_set(err, "synth: no clip %d", i);
    const kata_def *k = &library[i];
    builder b = {.sc = sc, .r = r};
    set_feet(&b, feet_for(k->start));
    b_body(&b, k->start, PNB_SYNTH_BODY);
    b_key(&b, 0, PNB_SYNTH_ALL);
    if (k->script) k->script(&b);
    else kata_kamae(&b, k->start);
    return finish(&b, err);
}

/* ---- the performance ----------------------------------------------------- */

/* What the performer does, in order, repeated until the time is up: a
 * kamae is held, a strike is performed (after taking its kamae). */
static const int choreography[] = {K_CHUDAN, K_MEN, K_KOTE, K_HASSO, K_DO, K_TSUKI,
                                   K_JODAN, K_WAKI, K_SUNE};

typedef struct perf {
    builder b;
    const pnb_synth_pose *kamae;   /* the kamae the performer is in */
    pnb_synth_span *spans;
    int n, cap;
} perf;

static void span_add(perf *p, int clip, double t0)
{
    if (p->b.oom) return;
    if (p->n == p->cap) {
        int cap = p->cap ? 2 * p->cap : 16;
        pnb_synth_span *s = realloc(p->spans, (size_t)cap * sizeof *s);
        if (!s) {
            p->b.oom = 1;
            return;
        }
        p->spans = s;
        p->cap = cap;
    }
    p->spans[p->n++] = (pnb_synth_span){clip, t0, p->b.t};
}

/* Takes kamae k from the current one (by way of chudan when neither is
 * chudan); into or out of waki the feet change over with one walking step
 * of the left foot (back, or forward). */
static void take_kamae(perf *p, const pnb_synth_pose *k)
{
    builder *b = &p->b;
    if (k == p->kamae) return;
    if (k != &chudan && p->kamae != &chudan) {
        /* Between two other kamae, by way of chudan. */
        take_kamae(p, &chudan);
        hold(b, 0.15);
    }
    int to_migi = k == &waki, from_migi = p->kamae == &waki;
    b_body(b, k, PNB_SYNTH_BODY);
    if (to_migi != from_migi) {
        /* The right foot stays; the stance is re-based on it. */
        const double (*to)[3] = to_migi ? feet_migi : feet_hidari;
        b->origin[0] = b->cur.foot[0][0] - to[0][0];
        b->origin[1] = b->cur.foot[0][1] - to[0][1];
        b_step(b, 1, to[1][0], to[1][1], to[1][2], 3.0);
        b_key(b, 1.0, PNB_SYNTH_BODY | PNB_SYNTH_FOOT_L);
    } else {
        b_key(b, 0.9, PNB_SYNTH_BODY);
    }
    p->kamae = k;
}

int pnb_synth_kata_performance(pnb_synth_rng *r, double seconds, pnb_synth_script *sc,
                               pnb_synth_span **spans, int *nspans, pnb_err *err)
{
    memset(sc, 0, sizeof *sc);
    *spans = NULL;
    *nspans = 0;
    perf p = {.b = {.sc = sc, .r = r}, .kamae = &chudan};
    builder *b = &p.b;
    set_feet(b, feet_hidari);
    b_body(b, &chudan, PNB_SYNTH_BODY);
    b_key(b, 0, PNB_SYNTH_ALL);
    /* Start items while about the shortest one still fits; the take ends
     * in a held kamae. */
    for (size_t step = 0; !b->oom && b->t < seconds - 3.0; step++) {
        const kata_def *k = &library[choreography[step % PNB_ARRAY_LEN(choreography)]];
        int clip = (int)(k - library);
        if (!k->script) {
            take_kamae(&p, k->start);
            double t0 = b->t;
            hold(b, pnb_synth_uniform(r, 1.6, 2.4));
            span_add(&p, clip, t0);
            continue;
        }
        if (k->start != p.kamae) {
            take_kamae(&p, k->start);
            hold(b, pnb_synth_uniform(r, 0.6, 1.0));
        }
        /* Re-base the kata on where the feet are (steps drift a little). */
        const double (*f)[3] = feet_for(k->start);
        b->origin[0] = 0.5 * (b->cur.foot[0][0] - f[0][0] + b->cur.foot[1][0] - f[1][0]);
        b->origin[1] = 0.5 * (b->cur.foot[0][1] - f[0][1] + b->cur.foot[1][1] - f[1][1]);
        double t0 = b->t;
        k->script(b);
        span_add(&p, clip, t0);
        p.kamae = k->end;
        hold(b, pnb_synth_uniform(r, 0.8, 1.6));
    }
    /* A last hold to the requested length, exactly. */
    double rest = seconds - b->t;
    b_key(b, 0, PNB_SYNTH_BODY);
    if (!b->oom) sc->keys[sc->n - 1].t = b->t = b->t + fmax(rest, 0.5);
    if (finish(b, err) != 0) {
        free(p.spans);
        return -1;
    }
    *spans = p.spans;
    *nspans = p.n;
    return 0;
}
