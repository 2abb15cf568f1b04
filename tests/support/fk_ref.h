/* An independent forward kinematics for the tests: 4x4-free, matrix-only,
 * written from the BVH definition without the quaternion code under test.
 * Local transform = translate(offset, with position channels replacing its
 * components) * R(ch1) * R(ch2) * ... in listed order. */
#ifndef PNB_TESTS_FK_REF_H
#define PNB_TESTS_FK_REF_H

#include "src/bvh/skeleton.h"

/* Positions (njoints, 3) in cm and global rotation matrices (njoints) of
 * one frame of s, into arrays the caller owns. */
void ref_fk(const pnb_skeleton *s, const float *frame, double (*pos)[3], double (*gm)[3][3]);

/* Joint j's rotation relative to its parent, from ref_fk's global
 * matrices gm: the parent's transposed times the joint's. */
void ref_local_matrix(const pnb_skeleton *s, double (*gm)[3][3], int j, double out[3][3]);

/* The rotation matrix of the quaternion (w, x, y, z), from its definition;
 * a unit quaternion gives a rotation. */
void ref_quat_matrix(double w, double x, double y, double z, double out[3][3]);

#endif
