/* Shared by the training tests: small synthetic PN clips written as BVH
 * files, with smooth motion (a walk along a curve, joints swinging), so
 * the whole pipeline BVH -> FK -> map -> features runs on files the
 * project makes itself.  Part of the pnbtest library (tests/support). */
#ifndef PNB_TESTS_TRAIN_FIXTURE_H
#define PNB_TESTS_TRAIN_FIXTURE_H

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

#include "src/bvh/bvh.h"
#include "src/bvh/skeleton.h"

/* Makes dir (and its parent, PNB_TEST_TMP) and writes n clips
 * dir/clip_00.bvh ... of frames[i % nf] frames at 30 fps; 0, or -1 with
 * the reason printed. */
int fixture_write_set(const char *dir, int n, const int *frames, int nf);

/* One recording of frames frames at 30 fps, dir/clip_00.bvh, its path in
 * path; 0, or -1 with the reason printed. */
int fixture_write_one(const char *dir, int frames, char *path, size_t cap);

/* The test's scratch folder: $PNB_TEST_TMP/name.pid (or /tmp/...). */
void fixture_dir(char *out, size_t cap, const char *name);

/* Removes the scratch folder (best effort). */
void fixture_remove(const char *dir);

#endif
