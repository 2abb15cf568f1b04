/* Rotations: quaternions, 3x3 matrices and Euler angles.
 *
 * Conventions.  Right-handed axes, column vectors, angles in degrees at the
 * API (BVH's unit).  A quaternion is (w, x, y, z), unit length, and rotates
 * v as q v q*.  A matrix is row-major m[row][col] and rotates v as m * v.
 *
 * Euler angles follow BVH: the order names the axes as the channels list
 * them, and the rotation is the product in that order, R = R_a * R_b * R_c
 * for order "abc" (intrinsic a, then b, then c).  angles[0] is the angle
 * about the first axis of the order, angles[1] the second, angles[2] the
 * third.
 */
#ifndef PNB_ROTATION_H
#define PNB_ROTATION_H

typedef struct pnb_vec3 { double x, y, z; } pnb_vec3;
typedef struct pnb_quat { double w, x, y, z; } pnb_quat;
typedef struct pnb_mat3 { double m[3][3]; } pnb_mat3;

/* The six Tait-Bryan orders; each letter is an axis, 0 = X, 1 = Y, 2 = Z. */
typedef enum pnb_euler_order {
    PNB_XYZ, PNB_XZY, PNB_YXZ, PNB_YZX, PNB_ZXY, PNB_ZYX
} pnb_euler_order;

/* Axis index (0..2) of position i (0..2) in the order. */
int pnb_euler_axis(pnb_euler_order order, int i);
/* The order whose axes are a, b, c (each 0..2, all different); -1 if none. */
int pnb_euler_order_from_axes(int a, int b, int c);
/* "XYZ" ... "ZYX"; never NULL. */
const char *pnb_euler_order_name(pnb_euler_order order);

pnb_quat pnb_quat_identity(void);
pnb_quat pnb_quat_mul(pnb_quat a, pnb_quat b);       /* a then applied after b: a*b */
pnb_quat pnb_quat_conj(pnb_quat q);
pnb_quat pnb_quat_normalize(pnb_quat q);   /* zero or non-finite q gives identity */
pnb_quat pnb_quat_axis_angle(pnb_vec3 axis, double angle_rad); /* axis need not be unit */
pnb_vec3 pnb_quat_rotate(pnb_quat q, pnb_vec3 v);
double pnb_quat_dot(pnb_quat a, pnb_quat b);
/* Shortest-path spherical interpolation, t in [0, 1] (a at 0, b or -b at
 * 1); constant angular speed; linear (then normalised) for inputs less than
 * ~1e-6 rad apart.  Inputs need not be unit; the result is. */
pnb_quat pnb_quat_slerp(pnb_quat a, pnb_quat b, double t);
/* The shortest rotation turning direction a onto direction b (neither need
 * be unit; a zero vector gives the identity).  For opposite directions the
 * axis is some vector perpendicular to a (a 180-degree turn). */
pnb_quat pnb_quat_between(pnb_vec3 a, pnb_vec3 b);
/* Splits q = swing * twist, where twist is the rotation about axis (unit or
 * not) and swing is perpendicular to it.  q is not normalised, and
 * swing = q * conj(twist), so swing * twist == q to rounding (not -q):
 * twist.w has the sign of q.w and swing.w >= 0.  For a 180-degree swing
 * (q.w == 0 and q's vector part perpendicular to the axis) or a zero axis,
 * twist is the identity and swing is q.  Either output may be NULL. */
void pnb_quat_swing_twist(pnb_quat q, pnb_vec3 axis, pnb_quat *swing, pnb_quat *twist);

/* The angle of the rotation taking a to b (conj(a) * b), radians in
 * [0, pi]; q and -q are the same rotation (angle 0).  Inputs need not be
 * unit. */
double pnb_quat_angle(pnb_quat a, pnb_quat b);

/* Matrix of q; a non-unit q is treated as normalised; zero gives I. */
pnb_mat3 pnb_mat3_from_quat(pnb_quat q);
/* Quaternion of a rotation matrix (Shepperd's method), unit, w >= 0. */
pnb_quat pnb_quat_from_mat3(const pnb_mat3 *m);
pnb_mat3 pnb_mat3_identity(void);
pnb_mat3 pnb_mat3_transpose(const pnb_mat3 *m);
pnb_mat3 pnb_mat3_mul(const pnb_mat3 *a, const pnb_mat3 *b);
pnb_vec3 pnb_mat3_apply(const pnb_mat3 *m, pnb_vec3 v);

/* Euler (degrees, in the order's own sequence) to and from rotations.  The
 * inverse returns the first and third angles in [-180, 180] and the middle
 * one in [-90, 90]; at gimbal lock (middle within PNB_EULER_GIMBAL_DEG of
 * +/-90) it puts the whole free rotation on the first axis and returns 0
 * for the third.  Outside the lock band the angles rebuild the rotation to
 * rounding; inside it the error is at most ~1.7e-8 times the dropped
 * third angle (in rad).  Invalid orders give the identity / zero angles. */
#define PNB_EULER_GIMBAL_DEG 1e-6
pnb_quat pnb_quat_from_euler(pnb_euler_order order, const double deg[3]);
void pnb_quat_to_euler(pnb_quat q, pnb_euler_order order, double deg[3]);
pnb_mat3 pnb_mat3_from_euler(pnb_euler_order order, const double deg[3]);
void pnb_mat3_to_euler(const pnb_mat3 *m, pnb_euler_order order, double deg[3]);

pnb_vec3 pnb_vec3_add(pnb_vec3 a, pnb_vec3 b);
pnb_vec3 pnb_vec3_sub(pnb_vec3 a, pnb_vec3 b);
pnb_vec3 pnb_vec3_scale(pnb_vec3 a, double s);
double pnb_vec3_dot(pnb_vec3 a, pnb_vec3 b);
pnb_vec3 pnb_vec3_cross(pnb_vec3 a, pnb_vec3 b);
double pnb_vec3_norm(pnb_vec3 a);
/* a / |a|; a zero (or non-finite) vector gives the zero vector. */
pnb_vec3 pnb_vec3_normalize(pnb_vec3 a);

#endif
