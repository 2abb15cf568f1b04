/* Segment boundaries proposed from the motion of a take (`pnbridge library
 * suggest`): a kata is performed from a held stance, through the movement,
 * into a held stance, so the take is cut where the performer holds still.
 *
 * Activity: at each frame, the mean speed of the 21 model joints (world
 * positions, so walking counts), measured over +-50 ms to stay above the
 * capture's jitter.  A hold is a run of frames whose activity stays under
 * the threshold for at least min_hold_s.  Each movement between two holds
 * is proposed from pad_s before the first hold ends to pad_s after the
 * second begins (a segment that starts and ends still, as the connector
 * and the detector like it; neither pad reaches past its hold), and every
 * hold of at least stance_s is proposed as a stance of its own.  Motion
 * before the first hold or after the last is not a kata between stances
 * and is left out.
 *
 * The threshold scales with the performer: thr_legs leg lengths per
 * second (0.12: about 11 cm/s for a 90 cm leg), so takes in other units
 * or of other sizes need no tuning.
 */
#ifndef PNB_SUGGEST_H
#define PNB_SUGGEST_H

#include "src/base/common.h"

typedef struct pnb_suggest_opts {
    double min_hold_s;    /* shortest hold (default 0.5 s: a kata's pause at the cut is shorter) */
    double thr_legs;      /* activity threshold, leg lengths per second (default 0.12) */
    double pad_s;         /* stillness kept on each side of a movement (default 0.25 s) */
    double min_move_s;    /* shortest movement between holds (default 0.3 s) */
    double stance_s;      /* shortest hold proposed as a stance (default 1.0 s) */
} pnb_suggest_opts;

void pnb_suggest_opts_default(pnb_suggest_opts *o);

typedef enum pnb_suggest_kind { PNB_SUGGEST_MOVEMENT = 0, PNB_SUGGEST_STANCE = 1 } pnb_suggest_kind;

typedef struct pnb_suggest_row {
    pnb_suggest_kind kind;
    int start, end;       /* frames [start, end) of the take */
    double peak_cm_s;     /* the highest activity inside, cm/s */
} pnb_suggest_row;

typedef struct pnb_suggest_result {
    pnb_suggest_row *rows;   /* (nrows) in time order, owned: pnb_suggest_free */
    int nrows;
    double thr_cm_s;         /* the threshold used */
    double leg_cm;           /* the performer's leg length */
    int nholds;
} pnb_suggest_result;

/* Proposes segments of a take given as model positions pos (T, 63), cm,
 * at rate fps.  Returns 0 (possibly with no rows), or -1 with err for a
 * take under a second, a bad rate, bad options or legs of no length. */
int pnb_suggest(const float *pos, int T, double rate, const pnb_suggest_opts *o,
                pnb_suggest_result *out, pnb_err *err);
void pnb_suggest_free(pnb_suggest_result *r);

/* "movement" or "stance". */
const char *pnb_suggest_kind_name(pnb_suggest_kind k);

#endif
