/* BVH reader and writer: malformed inputs with their exact positions,
 * random edits, accepted oddities, the rate table, write/read round trips,
 * lenient reading.  The number parser itself is tested in test_numparse.c. */
#include <float.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/mman.h>
#include <sys/stat.h>
#include <unistd.h>

#include "src/bvh/bvh.h"
#include "src/base/numparse.h"
#include "tests/support/check.h"

/* ---- Input buffers with nothing readable after them ----------------------
 * The parser is given len bytes that end right before a PROT_NONE page, so
 * any read past len crashes the test instead of passing unnoticed. */

typedef struct guarded {
    char *data;
    void *map;
    size_t maplen;
} guarded;

static guarded guard(const char *s, size_t n)
{
    size_t page = (size_t)sysconf(_SC_PAGESIZE);
    size_t body = (n + page - 1) / page * page;
    guarded g = {NULL, NULL, body + page};
    if (body == 0) g.maplen = 2 * page, body = page;
    g.map = mmap(NULL, g.maplen, PROT_READ | PROT_WRITE, MAP_PRIVATE | MAP_ANONYMOUS, -1, 0);
    if (g.map == MAP_FAILED) {
        fprintf(stderr, "mmap failed\n");
        exit(2);
    }
    mprotect((char *)g.map + body, page, PROT_NONE);
    g.data = (char *)g.map + body - n;
    memcpy(g.data, s, n);
    return g;
}

static void unguard(guarded *g) { munmap(g->map, g->maplen); }

static int parse_str(const char *s, size_t n, pnb_motion *m, pnb_bvh_opts *o, pnb_err *e)
{
    /* Small inputs share one guarded region (64 KiB before the guard). */
    static guarded shared;
    if (n <= 65536) {
        if (!shared.map) {
            static char zeros[65536];
            shared = guard(zeros, sizeof zeros);
        }
        char *at = shared.data + 65536 - n;
        memcpy(at, s, n);
        return pnb_bvh_parse(at, n, "t.bvh", m, o, e);
    }
    guarded g = guard(s, n);
    int rc = pnb_bvh_parse(g.data, n, "t.bvh", m, o, e);
    unguard(&g);
    return rc;
}

/* ---- Malformed inputs ------------------------------------------------------ */

#define L1_4 "HIERARCHY\nROOT Hips\n{\n\tOFFSET 0 1 2\n"
#define L1_5 L1_4 "\tCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n"
#define SPINE                                                                            \
    "\tJOINT Spine\n\t{\n\t\tOFFSET 0 10 0\n\t\tCHANNELS 3 Zrotation Xrotation Yrotation\n" \
    "\t\tEnd Site\n\t\t{\n\t\t\tOFFSET 0 5 0\n\t\t}\n\t}\n"
#define HIER L1_5 SPINE "}\n" /* lines 1..15 */
#define MOT HIER "MOTION\nFrames: 2\nFrame Time: 0.0333333\n" /* values start on line 19 */
#define FR "1 2 3 4 5 6 7 8 9\n"

typedef struct bad_case {
    const char *text;
    int line, col;
    const char *part;
} bad_case;

static const bad_case bad_cases[] = {
    {"", 1, 1, "expected 'HIERARCHY' at the start of the file, found end of file"},
    {"HIERARCH\n", 1, 1, "found 'HIERARCH'"},
    {"  \n\nHIERARCHY\nJOINT A\n", 4, 1, "expected ROOT, found 'JOINT'"},
    {"HIERARCHY\nROOT", 2, 5, "expected a joint name, found end of file"},
    {"HIERARCHY\nROOT {\n", 2, 6, "expected a joint name, found '{'"},
    {"HIERARCHY\nROOT Hips\nOFFSET 0 0 0\n", 3, 1, "expected '{' after joint name 'Hips'"},
    {"HIERARCHY\nROOT Hips\n{\n\tCHANNELS 0\n", 4, 2, "expected 'OFFSET' in joint 'Hips'"},
    {"HIERARCHY\nROOT Hips\n{\n\tOFFSET 0 x 0\n", 4, 11, "expected a number (OFFSET y), found 'x'"},
    {"HIERARCHY\r\nROOT Hips\r\n{\r\n\tOFFSET 0 x 0\r\n", 4, 11, "(OFFSET y), found 'x'"},
    {"HIERARCHY\nROOT Hips\n{\n\tOFFSET 0 nan 0\n", 4, 11, "expected a number (OFFSET y), found 'nan'"},
    {"HIERARCHY\nROOT Hips\n{\n\tOFFSET 0 0 inf\n", 4, 13, "expected a number (OFFSET z), found 'inf'"},
    {"HIERARCHY\nROOT Hips\n{\n\tOFFSET 1e400 0 0\n", 4, 9, "number '1e400' (OFFSET x) is out of range"},
    {"HIERARCHY\nROOT Hips\n{\n\tOFFSET 0 0\n\tCHANNELS 0\n", 5, 2, "(OFFSET z), found 'CHANNELS'"},
    {"HIERARCHY\nROOT Hips\n{\n\tOFFSET 1.5.3 0 0\n", 4, 9, "found '1.5.3'"},
    {"HIERARCHY\nROOT Hips\n{\n\tOFFSET 0 1", 4, 12, "(OFFSET z), found end of file"},
    {L1_4 "\tCHANNELS 7 Xposition\n", 5, 11, "expected a channel count from 0 to 6, found '7'"},
    {L1_4 "\tCHANNELS -1\n", 5, 11, "channel count from 0 to 6, found '-1'"},
    {L1_4 "\tCHANNELS 3 Xrotation Wrotation Zrotation\n", 5, 23,
     "expected a channel name (Xposition, "},
    {L1_4 "\tCHANNELS 3 Xrotation Xrotation Zrotation\n", 5, 23,
     "channel Xrotation appears twice in joint 'Hips'"},
    {L1_4 "\tCHANNELS 3 Xrotation Yrotation\n\tJOINT A\n", 6, 2, "found 'JOINT'"},
    {L1_4 "\tCHANNELS 1 xrotation\n", 5, 13, "found 'xrotation'"},
    {L1_5 "\tJOINTS Spine\n", 6, 2, "expected JOINT, End Site or '}' in joint 'Hips', found 'JOINTS'"},
    {L1_5 "\tEnd Sight\n", 6, 6, "expected Site after End, found 'Sight'"},
    {L1_5 "\tend Site\n", 6, 2, "expected JOINT, End Site or '}' in joint 'Hips', found 'end'"},
    {L1_5 "\tEnd Site\n\t{\n\t\tOFFSET 0 0 0\n\t}\n\tEnd Site\n", 10, 2,
     "a second End Site in joint 'Hips'"},
    {L1_5 "\tEnd Site\n\tOFFSET 0 0 0\n", 7, 2, "expected '{' after End Site, found 'OFFSET'"},
    {L1_5 "\tEnd Site\n\t{\n\t\tOFFSET 0 0 0\n\t\tCHANNELS 0\n", 9, 3,
     "expected '}' closing the End Site, found 'CHANNELS'"},
    {L1_5 "\tJOINT Hips\n", 6, 8, "duplicate joint name 'Hips'"},
    {L1_5 SPINE, 15, 1, "expected JOINT, End Site or '}' in joint 'Hips', found end of file"},
    {HIER "ROOT Other\n", 16, 1, "a second ROOT"},
    {HIER "MOTON\n", 16, 1, "expected MOTION after the hierarchy, found 'MOTON'"},
    {HIER, 16, 1, "expected MOTION after the hierarchy, found end of file"},
    {HIER "MOTION\nFrames 2\n", 17, 1, "expected 'Frames:' after MOTION, found 'Frames'"},
    {HIER "MOTION\nFrames: -2\n", 17, 9, "expected a frame count, found '-2'"},
    {HIER "MOTION\nFrames: 2x\n", 17, 9, "expected a frame count, found '2x'"},
    {HIER "MOTION\nFrames:   ", 17, 11, "expected a frame count, found end of file"},
    {HIER "MOTION\nFrames: 99999999999\n", 17, 9, "more than 100000000 values"},
    {HIER "MOTION\nFrames: 11111112\n", 17, 9, "'11111112' times 9 channels is more than"},
    {HIER "MOTION\nFrames: 2\nFrame time: 0.03\n", 18, 7, "expected 'Time:' after Frame, found 'time:'"},
    {HIER "MOTION\nFrames: 2\nTime: 0.03\n", 18, 1, "expected 'Frame' (of Frame Time:)"},
    {HIER "MOTION\nFrames: 2\nFrame Time: -0.03\n", 18, 13, "expected a Frame Time of 0 or more"},
    {HIER "MOTION\nFrames: 2\nFrame Time: abc\n", 18, 13, "expected a number (Frame Time), found 'abc'"},
    {HIER "MOTION\nFrames: 2\nFrame Time: 1e999\n", 18, 13, "out of range"},
    {HIER "MOTION\nFrames: 2\nFrame Time: 0\n" FR FR, 18, 13,
     "Frame Time 0 is only allowed for a single frame (2 frames)"},
    {MOT "1 2 3 4 5 6 7 8\n" FR, 19, 16, "expected 9 values in frame 1, found 8"},
    {MOT "1 2 3 4 5 6 7 8 9 10\n" FR, 19, 19,
     "expected end of line after 9 values in frame 1, found '10'"},
    {MOT FR "1 2 x 4 5 6 7 8 9\n", 20, 5, "expected a number (value 3 of frame 2), found 'x'"},
    {MOT FR "1\t2\tx 4 5 6 7 8 9\n", 20, 5, "found 'x'"},
    {MOT "1 2 3 nan 5 6 7 8 9\n" FR, 19, 7, "expected a number (value 4 of frame 1), found 'nan'"},
    {MOT "1 2 3 4 -inf 6 7 8 9\n" FR, 19, 9, "found '-inf'"},
    {MOT "1 2 3 4 5 1e39 7 8 9\n" FR, 19, 11, "number '1e39' overflows float (value 6 of frame 1)"},
    {MOT "1 2 3 4 5 6 -3.5e38 8 9\n" FR, 19, 13, "overflows float"},
    {MOT "1 2 3 4 5e 6 7 8 9\n" FR, 19, 9, "found '5e'"},
    {MOT "0x10 2 3 4 5 6 7 8 9\n" FR, 19, 1, "found '0x10'"},
    {MOT FR, 20, 1, "expected 2 frames (Frames: on line 17), found 1"},
    {MOT FR FR FR, 21, 1, "expected end of file after 2 frames (Frames: on line 17), found '1'"},
    {MOT FR "1 2 3", 20, 6, "expected 9 values in frame 2, found 3"},
    {MOT FR "1 2 3 4 5 6 7 8 9.5e", 20, 17, "found '9.5e'"},
    {"HIERARCHY\nROOT A\n{\n\tOFFSET 0 0 0\n\tCHANNELS 0\n}\nMOTION\nFrames: 1\n", 7, 1,
     "the hierarchy has no channels"},
};

static void check_bad(const char *text, size_t n, int line, int col, const char *part);

/* Cases that need a length: a NUL inside, a BOM before. */
static void test_binary_cases(void)
{
    static const char nul_name[] = "HIERARCHY\nROOT Hi\0ps\n{\n";
    check_bad(nul_name, sizeof nul_name - 1, 2, 6, "holds a NUL byte");
    static const char bom[] = "\xEF\xBB\xBFHIERARCHY\nROOT Hips\n{\n\tOFFSET 0 0 z\n";
    check_bad(bom, sizeof bom - 1, 4, 13, "found 'z'");
    static const char bom2[] = "\xEF\xBB\xBFHIERARCHX\n";
    check_bad(bom2, sizeof bom2 - 1, 1, 1, "found 'HIERARCHX'");
}

static void check_bad(const char *text, size_t n, int line, int col, const char *part)
{
    pnb_motion m;
    pnb_err e = {0};
    pnb_bvh_opts o = {0};
    char prefix[64];
    memset(&m, 0xab, sizeof m);
    int rc = parse_str(text, n, &m, &o, &e);
    snprintf(prefix, sizeof prefix, "t.bvh:%d:%d: ", line, col);
    CHECK_MSG(rc < 0, "accepted: %.60s", text);
    CHECK_MSG(strncmp(e.msg, prefix, strlen(prefix)) == 0, "want %s got \"%s\"", prefix, e.msg);
    CHECK_MSG(strstr(e.msg, part) != NULL, "want \"%s\" in \"%s\"", part, e.msg);
    CHECK_MSG(strchr(e.msg, '\n') == NULL, "message has a newline: %s", e.msg);
    CHECK(m.values == NULL && m.skel.joints == NULL && m.nframes == 0);
}

/* 1024 joints are fine, the 1025th is refused where its JOINT stands. */
static void test_joint_limit(void)
{
    size_t cap = 64 * 1100, n = 0;
    char *s = malloc(cap);
    n += (size_t)sprintf(s + n, "HIERARCHY\nROOT R\n{\nOFFSET 0 0 0\nCHANNELS 1 Xrotation\n");
    for (int k = 0; k < 1023; k++)
        n += (size_t)sprintf(s + n, "JOINT J%d { OFFSET 0 0 0 CHANNELS 0 }\n", k);
    size_t before_last = n;
    n += (size_t)sprintf(s + n, "}\nMOTION\nFrames: 1\nFrame Time: 0.01\n5\n");
    pnb_motion m;
    pnb_err e = {0};
    CHECK_MSG(parse_str(s, n, &m, NULL, &e) == 0, "1024 joints: %s", e.msg);
    CHECK_INT(m.skel.njoints, 1024);
    CHECK_INT(m.skel.joints[1023].parent, 0);
    pnb_motion_free(&m);

    n = before_last;
    n += (size_t)sprintf(s + n, "JOINT J1023 { OFFSET 0 0 0 CHANNELS 0 }\n}\nMOTION\n");
    check_bad(s, n, 6 + 1023, 1, "more than 1024 joints");
    free(s);
}

static void test_name_length(void)
{
    char s[256];
    char name[80];
    memset(name, 'a', 63);
    name[63] = '\0';
    int n = snprintf(s, sizeof s,
                     "HIERARCHY\nROOT %s\n{\nOFFSET 0 0 0\nCHANNELS 1 Xrotation\n}\n"
                     "MOTION\nFrames: 1\nFrame Time: 0.01\n5\n", name);
    pnb_motion m;
    pnb_err e = {0};
    CHECK_MSG(parse_str(s, (size_t)n, &m, NULL, &e) == 0, "63-byte name: %s", e.msg);
    CHECK_INT(strlen(m.skel.joints[0].name), 63);
    pnb_motion_free(&m);
    n = snprintf(s, sizeof s, "HIERARCHY\nROOT %sa\n{\n", name);
    check_bad(s, (size_t)n, 2, 6, "is longer than 63 bytes");
}

/* Every proper prefix of a good file is refused with a message (it is
 * truncated), and never read past its end. */
static void test_truncations(void)
{
    static const char good[] = MOT FR "1 2 3 4 5 6 7 8 9";
    size_t full = sizeof good - 1, refused = 0;
    for (size_t n = 0; n < full; n++) {
        pnb_motion m;
        pnb_err e = {0};
        int rc = parse_str(good, n, &m, NULL, &e);
        if (rc < 0 && strncmp(e.msg, "t.bvh:", 6) == 0) refused++;
        /* Cutting the last value "9" to nothing leaves "... 8 " which is
         * short; cutting inside a number leaves a shorter number. */
        if (rc == 0) pnb_motion_free(&m);
    }
    CHECK_INT(refused, full);
    pnb_motion m;
    pnb_err e = {0};
    CHECK_MSG(parse_str(good, full, &m, NULL, &e) == 0, "%s", e.msg);
    pnb_motion_free(&m);
}

/* Random edits of good files: each read either succeeds with consistent
 * results or fails with one "t.bvh:LINE:COL: " line; never crashes (the
 * guard page catches over-reads). */
static uint64_t rng(void);
static void test_mutations(const char *good, size_t n)
{
    static const char alphabet[] = "0123456789 .-+eE\n\r\t{}:xSJ";
    char *buf = malloc(n + 8);
    long bad_msg = 0, bad_ok = 0;
    for (int it = 0; it < 20000; it++) {
        size_t len = n;
        memcpy(buf, good, n);
        int edits = 1 + (int)(rng() % 3);
        for (int k = 0; k < edits && len > 0; k++) {
            size_t at = (size_t)(rng() % len);
            char c = rng() % 8 ? alphabet[rng() % (sizeof alphabet - 1)] : (char)rng();
            switch (rng() % 4) {
            case 0: buf[at] = c; break;
            case 1: memmove(buf + at, buf + at + 1, len - at - 1); len--; break;
            case 2: memmove(buf + at + 1, buf + at, len - at); buf[at] = c; len++; break;
            default: if (rng() % 4 == 0) len = at; break;
            }
            if (len > n + 4) len = n + 4;
        }
        for (int lenient = 0; lenient < 2; lenient++) {
            pnb_motion m;
            pnb_err e = {0};
            pnb_bvh_opts o = {.lenient = lenient};
            long line = 0, col = 0;
            int used = 0;
            if (parse_str(buf, len, &m, &o, &e) == 0) {
                size_t nv = (size_t)m.nframes * (size_t)m.skel.nchannels;
                int ok = m.skel.njoints > 0 && m.skel.nchannels > 0 && (nv == 0) == (m.values == NULL);
                for (size_t i = 0; ok && i < nv; i++) ok = isfinite(m.values[i]);
                if (!ok) bad_ok++;
                pnb_motion_free(&m);
            } else if (sscanf(e.msg, "t.bvh:%ld:%ld: %n", &line, &col, &used) != 2 || used == 0 ||
                       line < 1 || col < 1 || strchr(e.msg, '\n')) {
                if (bad_msg++ < 5) CHECK_MSG(0, "bad message: %s", e.msg);
            }
        }
    }
    CHECK_INT(bad_msg, 0);
    CHECK_INT(bad_ok, 0);
    free(buf);
}

/* ---- Accepted oddities ----------------------------------------------------- */

static const char odd_file[] =
    "\xEF\xBB\xBFHIERARCHY\r\n"
    "ROOT\tHips\r\n"
    "{\r\n"
    "\tOFFSET\t1.5e1 -2E-1 +3.\r\n"
    "\tCHANNELS 6 Yrotation Zposition Xrotation Xposition Zrotation Yposition\r\n"
    "\r\n\r\n"
    "\tJOINT A\r\n\t{\r\n\t\tOFFSET .5 0 0\r\n\t\tCHANNELS 1 Zrotation   \r\n"
    "\t\tJOINT B { OFFSET 0 0 0 CHANNELS 0 }\r\n"
    "\t\tJOINT C\r\n\t\t{\r\n\t\t\tOFFSET 0 0 0\r\n\t\t\tCHANNELS 2 Xposition Yrotation\r\n"
    "\t\t\tEnd site\r\n\t\t\t{\r\n\t\t\t\tOFFSET 1 2 3\r\n\t\t\t}\r\n\t\t}\r\n"
    "\t}\r\n"
    "\tJOINT D { OFFSET 0 0 0 CHANNELS 4 Zrotation Yrotation Xrotation Xposition "
    "End Site { OFFSET 0 -1e-3 0 } }\n"
    "\tJOINT E\n\t{\n\t\tOFFSET 0 0 0\n"
    "\t\tCHANNELS 5 Zposition Yposition Xposition Yrotation Zrotation\n\t}\n"
    "}\r\n"
    "MOTION\r\n\r\n"
    "Frames:\t0000000002 \r\n"
    "Frame Time:\t8.33333e-3\r\n"
    "\r\n"
    "1 2 3 4 5 6\t7 8 9 10 11 12 13 14 15 16 17 18  \r\n"
    "\r\n"
    "-0 .5 5. +3 1E2 -1.25e-3 1e-40 3.4028234e38 0.1 0 0 0 0 0 0 0 0 7";

static const char *const odd_values[36] = {
    "1", "2", "3", "4", "5", "6", "7", "8", "9", "10", "11", "12",
    "13", "14", "15", "16", "17", "18", "-0", ".5", "5.", "+3", "1E2", "-1.25e-3",
    "1e-40", "3.4028234e38", "0.1", "0", "0", "0", "0", "0", "0", "0", "0", "7"};

static void test_oddities(void)
{
    pnb_motion m;
    pnb_err e = {0};
    pnb_bvh_opts o = {0};
    if (parse_str(odd_file, sizeof odd_file - 1, &m, &o, &e) != 0) {
        CHECK_MSG(0, "odd file refused: %s", e.msg);
        return;
    }
    static const int parents[6] = {-1, 0, 1, 1, 0, 0}, nch[6] = {6, 1, 0, 2, 4, 5};
    static const char *const names[6] = {"Hips", "A", "B", "C", "D", "E"};
    CHECK_INT(m.skel.njoints, 6);
    CHECK_INT(m.skel.nchannels, 18);
    for (int i = 0; i < 6 && i < m.skel.njoints; i++) {
        CHECK_STR(m.skel.joints[i].name, names[i]);
        CHECK_INT(m.skel.joints[i].parent, parents[i]);
        CHECK_INT(m.skel.joints[i].nch, nch[i]);
    }
    const pnb_joint *j = m.skel.joints;
    CHECK(j[0].ch[0] == PNB_CH_YROT && j[0].ch[1] == PNB_CH_ZPOS && j[0].ch[2] == PNB_CH_XROT &&
          j[0].ch[3] == PNB_CH_XPOS && j[0].ch[4] == PNB_CH_ZROT && j[0].ch[5] == PNB_CH_YPOS);
    CHECK(j[4].ch[3] == PNB_CH_XPOS && j[5].ch[0] == PNB_CH_ZPOS && j[5].ch[4] == PNB_CH_ZROT);
    CHECK_INT(j[3].ch_start, 7);
    CHECK_INT(j[5].ch_start, 13);
    CHECK(j[0].offset[0] == 15.0 && j[0].offset[1] == -0.2 && j[0].offset[2] == 3.0);
    CHECK(j[1].offset[0] == 0.5);
    CHECK(!j[0].has_end && !j[1].has_end && !j[2].has_end && j[3].has_end && j[4].has_end &&
          !j[5].has_end);
    CHECK(j[3].end_offset[0] == 1 && j[3].end_offset[1] == 2 && j[3].end_offset[2] == 3);
    CHECK(j[4].end_offset[1] == -1e-3);
    CHECK_INT(m.nframes, 2);
    CHECK(m.frame_time == 8.33333e-3);
    CHECK(m.rate == 120.0);
    CHECK_STR(o.warning, "");
    for (int i = 0; i < 36 && m.nframes == 2; i++) {
        float want = strtof(odd_values[i], NULL);
        CHECK_MSG(memcmp(&want, &m.values[i], sizeof want) == 0, "value %d '%s': %.9g vs %.9g", i,
                  odd_values[i], (double)m.values[i], (double)want);
    }
    pnb_motion_free(&m);

    /* The T-pose form: Frames:<TAB>1 and Frame Time 0 give rate 0. */
    static const char tpose[] = HIER "MOTION\nFrames:\t1\nFrame Time:\t0\n" FR;
    CHECK_MSG(parse_str(tpose, sizeof tpose - 1, &m, NULL, &e) == 0, "%s", e.msg);
    CHECK_INT(m.nframes, 1);
    CHECK(m.frame_time == 0 && m.rate == 0);
    pnb_motion_free(&m);

    /* Space-padded frame count, and zero frames. */
    static const char padded[] = HIER "MOTION\nFrames:       2\nFrame Time: 0.01\n" FR FR;
    CHECK_MSG(parse_str(padded, sizeof padded - 1, &m, NULL, &e) == 0, "%s", e.msg);
    CHECK_INT(m.nframes, 2);
    CHECK(m.rate == 100.0);
    pnb_motion_free(&m);
    static const char empty[] = HIER "MOTION\nFrames: 0\nFrame Time: 0.04\n";
    CHECK_MSG(parse_str(empty, sizeof empty - 1, &m, NULL, &e) == 0, "%s", e.msg);
    CHECK_INT(m.nframes, 0);
    CHECK(m.values == NULL && m.rate == 25.0);
    pnb_motion_free(&m);
}

/* ---- Rates ----------------------------------------------------------------- */

static void test_rates(void)
{
    static const struct {
        double t, rate;
    } table[] = {
        {0.008, 120},     {0.0083, 120},     {0.00833, 120},   {0.00833333, 120},
        {1.0 / 120, 120}, {0.017, 60},       {0.0167, 60},     {0.0166, 60},
        {0.01666667, 60}, {0.033, 30},       {0.0333333, 30},  {0.03, 30},
        {0.0333, 30},     {0.04, 25},        {0.042, 24},      {0.0417, 24},
        {0.041, 24},      {0.04166667, 24},  {0.02, 50},       {0.011, 90},
        {0.0111, 90},     {0.01111111, 90},  {0.01, 100},      {0.05, 20},
        {0.1, 10},        {0.0125, 80},      {0, 0},           {-0.01, 0},
    };
    for (size_t i = 0; i < PNB_ARRAY_LEN(table); i++) {
        double r = pnb_true_rate(table[i].t);
        CHECK_MSG(fabs(r - table[i].rate) < 1e-9, "pnb_true_rate(%.17g) = %.17g, want %g",
                  table[i].t, r, table[i].rate);
    }
}

/* ---- Round trips ----------------------------------------------------------- */

static uint64_t rng_state = 0x9e3779b97f4a7c15u;
static uint64_t rng(void)
{
    rng_state ^= rng_state << 13;
    rng_state ^= rng_state >> 7;
    rng_state ^= rng_state << 17;
    return rng_state;
}

static float random_float(void)
{
    for (;;) {
        uint32_t u = (uint32_t)rng();
        float f;
        /* A third of the draws are subnormal or tiny, to cover that path. */
        if (rng() % 3 == 0) u &= 0x80ffffffu;
        memcpy(&f, &u, sizeof f);
        if (isfinite(f)) return f;
    }
}

static double random_double(void)
{
    for (;;) {
        uint64_t u = rng();
        double d;
        memcpy(&d, &u, sizeof d);
        if (isfinite(d)) return d;
    }
}

/* Writes m to memory and reads it back. */
static int round_trip(const pnb_motion *m, pnb_motion *back, pnb_err *e)
{
    char *buf = NULL;
    size_t len = 0;
    FILE *f = open_memstream(&buf, &len);
    int rc = pnb_bvh_write(f, m, e);
    fclose(f);
    if (rc == 0) rc = parse_str(buf, len, back, NULL, e);
    free(buf);
    return rc;
}

static void check_same_motion(const pnb_motion *a, const pnb_motion *b)
{
    CHECK_INT(a->skel.njoints, b->skel.njoints);
    CHECK_INT(a->skel.nchannels, b->skel.nchannels);
    CHECK_INT(a->nframes, b->nframes);
    if (a->skel.njoints != b->skel.njoints || a->nframes != b->nframes) return;
    CHECK(memcmp(a->skel.joints, b->skel.joints, (size_t)a->skel.njoints * sizeof(pnb_joint)) == 0);
    size_t nv = (size_t)a->nframes * (size_t)a->skel.nchannels;
    size_t bad = 0;
    for (size_t i = 0; i < nv; i++)
        if (memcmp(&a->values[i], &b->values[i], sizeof(float)) != 0) {
            if (bad++ < 5) CHECK_MSG(0, "value %zu: %a vs %a", i, (double)a->values[i],
                                     (double)b->values[i]);
        }
    CHECK_INT(bad, 0);
}

static void test_round_trip(void)
{
    static const char base[] = MOT FR FR;
    pnb_motion m, back;
    pnb_err e = {0};
    if (parse_str(base, sizeof base - 1, &m, NULL, &e) != 0) {
        CHECK_MSG(0, "%s", e.msg);
        return;
    }
    /* joints are zeroed by the reader, so memcmp of whole joints is fair */
    const int nframes = 20000;
    float *vals = malloc((size_t)nframes * 9 * sizeof *vals);
    static const float special[] = {-0.0f, 0.0f, FLT_MIN, -FLT_MIN, FLT_MAX, -FLT_MAX,
                                    FLT_TRUE_MIN, -FLT_TRUE_MIN, 1e-45f, 16777216.0f,
                                    16777218.0f, 0.1f, 1e38f, 1e-38f, 3.0e-39f, 1.0f};
    for (int i = 0; i < nframes * 9; i++)
        vals[i] = i < (int)PNB_ARRAY_LEN(special) ? special[i] : random_float();
    free(m.values);
    m.values = vals;
    m.nframes = nframes;
    for (int j = 0; j < m.skel.njoints; j++)
        for (int k = 0; k < 3; k++) {
            m.skel.joints[j].offset[k] = random_double();
            if (m.skel.joints[j].has_end)
                m.skel.joints[j].end_offset[k] = k == 0 ? -0.0 : random_double();
        }
    if (round_trip(&m, &back, &e) != 0) {
        CHECK_MSG(0, "round trip: %s", e.msg);
    } else {
        check_same_motion(&m, &back);
        CHECK(back.rate == 30.0);
        pnb_motion_free(&back);
    }

    /* Each standard rate survives a write; rate 0 keeps frame_time. */
    static const double rates[] = {24, 25, 30, 50, 60, 90, 100, 120};
    m.nframes = 1;
    for (size_t i = 0; i < PNB_ARRAY_LEN(rates); i++) {
        m.rate = rates[i];
        m.frame_time = 1.0 / rates[i];
        if (round_trip(&m, &back, &e) != 0) {
            CHECK_MSG(0, "%s", e.msg);
            continue;
        }
        CHECK_MSG(back.rate == rates[i], "rate %g came back as %.17g", rates[i], back.rate);
        pnb_motion_free(&back);
    }
    m.rate = 0;
    m.frame_time = 0;
    CHECK(round_trip(&m, &back, &e) == 0 && back.rate == 0 && back.frame_time == 0);
    pnb_motion_free(&back);

    /* The 120 fps Frame Time text, exactly. */
    char *buf = NULL;
    size_t len = 0;
    FILE *f = open_memstream(&buf, &len);
    m.rate = 120;
    m.frame_time = 0.008;
    CHECK(pnb_bvh_write(f, &m, &e) == 0);
    fclose(f);
    CHECK(strstr(buf, "\nFrame Time: 0.00833333\n") != NULL);
    CHECK(strstr(buf, "\r") == NULL);
    CHECK(strstr(buf, "\n\tJOINT Spine\n\t{\n\t\tOFFSET ") != NULL);
    free(buf);

    /* A non-finite value can not be written. */
    m.values[3] = NAN;
    f = open_memstream(&buf, &len);
    CHECK(pnb_bvh_write(f, &m, &e) < 0 && strstr(e.msg, "frame 1") != NULL);
    fclose(f);
    free(buf);
    pnb_motion_free(&m);

    /* format_frame: exact text and the size limit. */
    char line[64];
    const float v[3] = {1.5f, -0.0f, 0.1f};
    CHECK_INT(pnb_bvh_format_frame(line, sizeof line, v, 3), 11);
    CHECK_STR(line, "1.5 -0 0.1\n");
    CHECK_INT(pnb_bvh_format_frame(line, 9, v, 3), -1);
}

/* ---- Lenient mode ---------------------------------------------------------- */

static void test_lenient(void)
{
    static const char partial[] = HIER "MOTION\nFrames: 3\nFrame Time: 0.0333333\n" FR FR "1 2 3 4";
    static const char cut_number[] = HIER "MOTION\nFrames: 3\nFrame Time: 0.0333333\n" FR FR "1 2 3 4.5e";
    static const char placeholder[] = HIER "MOTION\nFrames: 0000000000\nFrame Time: 0.0333333\n" FR FR FR;
    static const char exact[] = MOT FR FR;
    static const char bad_middle[] = HIER "MOTION\nFrames: 3\nFrame Time: 0.0333333\n" FR "1 2 x\n" FR;
    pnb_bvh_opts o = {.lenient = 1};
    pnb_motion m;
    pnb_err e = {0};

    CHECK_MSG(parse_str(partial, sizeof partial - 1, &m, &o, &e) == 0, "%s", e.msg);
    CHECK_INT(m.nframes, 2);
    CHECK(strstr(o.warning, "Frames: says 3, kept the 2 complete frames present") != NULL);
    CHECK(strstr(o.warning, "partial") != NULL && strchr(o.warning, '\n') == NULL);
    CHECK(m.values && m.values[17] == 9.0f);
    pnb_motion_free(&m);

    CHECK_MSG(parse_str(cut_number, sizeof cut_number - 1, &m, &o, &e) == 0, "%s", e.msg);
    CHECK_INT(m.nframes, 2);
    pnb_motion_free(&m);

    CHECK_MSG(parse_str(placeholder, sizeof placeholder - 1, &m, &o, &e) == 0, "%s", e.msg);
    CHECK_INT(m.nframes, 3);
    CHECK(strstr(o.warning, "Frames: says 0, kept the 3") != NULL);
    pnb_motion_free(&m);

    CHECK_MSG(parse_str(exact, sizeof exact - 1, &m, &o, &e) == 0, "%s", e.msg);
    CHECK_STR(o.warning, "");
    pnb_motion_free(&m);

    check_bad(bad_middle, sizeof bad_middle - 1, 20, 5, "found 'x'"); /* strict */
    CHECK(parse_str(bad_middle, sizeof bad_middle - 1, &m, &o, &e) < 0);
    CHECK(strncmp(e.msg, "t.bvh:20:5: ", 12) == 0);

    pnb_bvh_opts strict = {0};
    CHECK(parse_str(partial, sizeof partial - 1, &m, &strict, &e) < 0);
    CHECK(strncmp(e.msg, "t.bvh:21:8: expected 9 values in frame 3, found 4", 50) == 0);
    CHECK(parse_str(placeholder, sizeof placeholder - 1, &m, NULL, &e) < 0);
    CHECK(strncmp(e.msg, "t.bvh:19:1: expected end of file after 0 frames", 47) == 0);
}

/* ---- Files ----------------------------------------------------------------- */

static void test_files(void)
{
    pnb_motion m;
    pnb_err e = {0};
    CHECK(pnb_bvh_read("/nonexistent/dir/x.bvh", &m, NULL, &e) < 0);
    CHECK(strstr(e.msg, "/nonexistent/dir/x.bvh: ") == e.msg && strstr(e.msg, "No such file"));
    CHECK(m.values == NULL && m.skel.joints == NULL);

    const char *tmp = getenv("PNB_TEST_TMP");
    char path[4096];
    if (!tmp || !*tmp) tmp = ".";
    mkdir(tmp, 0777);
    snprintf(path, sizeof path, "%s/test_bvh_bad.bvh", tmp);
    FILE *f = fopen(path, "wb");
    if (!f) {
        CHECK_MSG(0, "cannot create %s", path);
        return;
    }
    fputs(MOT FR "1 2 3\n", f);
    fclose(f);
    CHECK(pnb_bvh_read(path, &m, NULL, &e) < 0);
    char want[4200];
    snprintf(want, sizeof want, "%s:20:6: expected 9 values in frame 2, found 3", path);
    CHECK_STR(e.msg, want);

    /* Lenient, but failing later: no warning is left behind. */
    static const char late[] = HIER "MOTION\nFrames: 1\nFrame Time: 0\n" FR FR;
    pnb_bvh_opts o = {.lenient = 1};
    CHECK(parse_str(late, sizeof late - 1, &m, &o, &e) < 0);
    CHECK_STR(o.warning, "");
    CHECK(strstr(e.msg, "t.bvh:18:13: Frame Time 0") == e.msg);
    remove(path);
}

int main(void)
{
    for (size_t i = 0; i < PNB_ARRAY_LEN(bad_cases); i++)
        check_bad(bad_cases[i].text, strlen(bad_cases[i].text), bad_cases[i].line,
                  bad_cases[i].col, bad_cases[i].part);
    test_joint_limit();
    test_binary_cases();
    test_name_length();
    test_truncations();
    test_oddities();
    test_mutations(odd_file, sizeof odd_file - 1);
    {
        static const char plain[] = MOT FR "1.5 -2e-3 3 4 5 6 7 8 9\n";
        test_mutations(plain, sizeof plain - 1);
    }
    test_rates();
    test_round_trip();
    test_lenient();
    test_files();
    printf("%zu malformed inputs checked\n", PNB_ARRAY_LEN(bad_cases) + 5);
    return check_summary("test_bvh");
}
