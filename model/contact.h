/* Foot contact through a gap (model/infer.h, step 4d): a foot planted at
 * the end of X1 and at the start of X2, on the same spot, stays planted.
 *
 * A foot is planted at a context's join when, over the last two frames of
 * X1 (the first two of X2), it moves slower than NN_CONTACT_SPEED leg
 * lengths a second and is within NN_CONTACT_HEIGHT leg lengths of the
 * floor, the lowest foot height of both contexts.  When it is planted at
 * both joins and the two spots are within NN_CONTACT_SPOT leg lengths, the
 * gap's foot follows the straight line between them (smoothstep in time),
 * and the knee is placed again by two-bone inverse kinematics from the
 * thigh's root, keeping both leg bones' lengths and the knee's side (a
 * spot out of the leg's reach stretches them: the foot stays put). */
#ifndef PNB_MODEL_CONTACT_H
#define PNB_MODEL_CONTACT_H

#define NN_CONTACT_SPEED 0.25
#define NN_CONTACT_HEIGHT 0.06
#define NN_CONTACT_SPOT 0.06

/* Pins the planted feet of the nz gap poses Pz (nz, 63) between the
 * contexts P1 and P2 (ctx, 63) each at rate fps, leg the leg length (cm).
 * Returns a bit per foot pinned (1 right, 2 left). */
int nn_contact_pin(const float *P1, const float *P2, int ctx, double rate, double leg, float *Pz,
                   int nz);

#endif
