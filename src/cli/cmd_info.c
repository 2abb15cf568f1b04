/* pnbridge info: describe a BVH file or a built-in skeleton. */
#include <cjson/cJSON.h>
#include <getopt.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "src/bvh/bvh.h"
#include "src/cli/cli.h"
#include "src/bvh/skeleton.h"

static const char usage[] =
    "Usage: pnbridge info [--json] [--lenient] FILE.bvh\n"
    "       pnbridge info [--json] --skeleton pn|axis-studio [--displacement]\n"
    "\n"
    "Describes a BVH file: joints, channels per frame, frames, the written frame\n"
    "time and the true rate, duration, the skeleton recognised (pn, axis-studio or\n"
    "other) and the number of values its frames have on the Axis wire.  With\n"
    "--skeleton, lists a built-in skeleton joint by joint.\n"
    "\n"
    "Options:\n"
    "  --json            print JSON instead of text\n"
    "  --lenient         read a file whose Frames: count is too high (a killed\n"
    "                    recording), keeping the complete frames\n"
    "  --skeleton NAME   describe the built-in skeleton NAME\n"
    "  --displacement    with --skeleton: 6 channels on every bone (354 values)\n"
    "  -h, --help        show this help\n";

static const char *channel_name(int c)
{
    static const char *names[] = {"Xposition", "Yposition", "Zposition",
                                  "Xrotation", "Yrotation", "Zrotation"};
    return c >= 0 && c < 6 ? names[c] : "?";
}

static const char *skeleton_kind(const pnb_skeleton *s)
{
    int k = pnb_skeleton_recognise(s);
    return k < 0 ? "other" : pnb_builtin_name((pnb_builtin)k);
}

static void channels_text(const pnb_joint *j, char *buf, size_t cap)
{
    size_t n = 0;
    buf[0] = '\0';
    for (int c = 0; c < j->nch && n < cap; c++)
        n += (size_t)snprintf(buf + n, cap - n, "%s%s", c ? " " : "", channel_name(j->ch[c]));
}

static int print_skeleton(const pnb_skeleton *s, int json)
{
    if (json) {
        cJSON *root = cJSON_CreateObject();
        cJSON *arr = cJSON_AddArrayToObject(root, "joint_list");
        cJSON_AddStringToObject(root, "skeleton", skeleton_kind(s));
        cJSON_AddNumberToObject(root, "joints", s->njoints);
        cJSON_AddNumberToObject(root, "channels", s->nchannels);
        int wv = pnb_skeleton_wire_values(s, 0);
        if (wv) cJSON_AddNumberToObject(root, "wire_values", wv);
        else cJSON_AddStringToObject(root, "wire_values", "not a PN layout");
        for (int i = 0; i < s->njoints; i++) {
            const pnb_joint *j = &s->joints[i];
            cJSON *o = cJSON_CreateObject();
            cJSON_AddStringToObject(o, "name", j->name);
            cJSON_AddStringToObject(o, "parent", j->parent < 0 ? "" : s->joints[j->parent].name);
            cJSON_AddItemToObject(o, "offset", cJSON_CreateDoubleArray(j->offset, 3));
            cJSON *ch = cJSON_AddArrayToObject(o, "channels");
            for (int c = 0; c < j->nch; c++)
                cJSON_AddItemToArray(ch, cJSON_CreateString(channel_name(j->ch[c])));
            cJSON_AddItemToArray(arr, o);
        }
        char *text = cJSON_Print(root);
        cJSON_Delete(root);
        if (!text) return -1;
        puts(text);
        free(text);
        return 0;
    }
    printf("skeleton: %s, %d joints, %d channels per frame\n", skeleton_kind(s), s->njoints,
           s->nchannels);
    printf("%3s  %-20s %-20s %24s  %s\n", "#", "joint", "parent", "offset (cm)", "channels");
    for (int i = 0; i < s->njoints; i++) {
        const pnb_joint *j = &s->joints[i];
        char ch[128], off[64];
        channels_text(j, ch, sizeof ch);
        snprintf(off, sizeof off, "%7.2f %7.2f %7.2f", j->offset[0], j->offset[1], j->offset[2]);
        printf("%3d  %-20s %-20s %24s  %s\n", i, j->name,
               j->parent < 0 ? "-" : s->joints[j->parent].name, off, ch);
    }
    return 0;
}

static int print_motion(const char *path, const pnb_motion *m, const char *warning, int json)
{
    int wv = pnb_skeleton_wire_values(&m->skel, 0);
    double duration = m->rate > 0 ? m->nframes / m->rate : 0.0;
    if (json) {
        cJSON *root = cJSON_CreateObject();
        cJSON_AddStringToObject(root, "file", path);
        cJSON_AddNumberToObject(root, "joints", m->skel.njoints);
        cJSON_AddNumberToObject(root, "channels", m->skel.nchannels);
        cJSON_AddNumberToObject(root, "frames", m->nframes);
        cJSON_AddNumberToObject(root, "frame_time", m->frame_time);
        cJSON_AddNumberToObject(root, "rate", m->rate);
        cJSON_AddNumberToObject(root, "duration_s", duration);
        cJSON_AddStringToObject(root, "skeleton", skeleton_kind(&m->skel));
        if (wv) cJSON_AddNumberToObject(root, "wire_values", wv);
        else cJSON_AddStringToObject(root, "wire_values", "not a PN layout");
        cJSON *problems = cJSON_AddArrayToObject(root, "problems");
        if (warning && *warning) cJSON_AddItemToArray(problems, cJSON_CreateString(warning));
        char *text = cJSON_Print(root);
        cJSON_Delete(root);
        if (!text) return -1;
        puts(text);
        free(text);
        return 0;
    }
    printf("file:        %s\n", path);
    printf("skeleton:    %s\n", skeleton_kind(&m->skel));
    printf("joints:      %d\n", m->skel.njoints);
    printf("channels:    %d per frame\n", m->skel.nchannels);
    printf("frames:      %d\n", m->nframes);
    printf("frame time:  %.9g s (written)\n", m->frame_time);
    printf("rate:        %.6g fps (true rate)\n", m->rate);
    printf("duration:    %.3f s\n", duration);
    if (wv) printf("wire values: %d (%d with reference)\n", wv, wv + 6);
    else printf("wire values: not a PN layout\n");
    if (warning && *warning) printf("problem:     %s\n", warning);
    return 0;
}

int pnb_cmd_info(int argc, char **argv)
{
    static const struct option opts[] = {
        {"json", no_argument, NULL, 'j'},
        {"lenient", no_argument, NULL, 'l'},
        {"skeleton", required_argument, NULL, 's'},
        {"displacement", no_argument, NULL, 'd'},
        {"help", no_argument, NULL, 'h'},
        {NULL, 0, NULL, 0},
    };
    int json = 0, lenient = 0, disp = 0, c;
    const char *skel_name = NULL;
    while ((c = getopt_long(argc, argv, "h", opts, NULL)) != -1) {
        switch (c) {
        case 'j': json = 1; break;
        case 'l': lenient = 1; break;
        case 's': skel_name = optarg; break;
        case 'd': disp = 1; break;
        case 'h': fputs(usage, stdout); return PNB_EXIT_OK;
        default:
            return pnb_cli_usage_error("info", usage, "unknown or incomplete option '%s'",
                                       argv[optind - 1]);
        }
    }
    pnb_err err = {0};
    if (skel_name) {
        if (optind != argc)
            return pnb_cli_usage_error("info", usage, "--skeleton takes no FILE");
        int which = pnb_builtin_from_name(skel_name);
        if (which < 0)
            return pnb_cli_usage_error("info", usage,
                                       "unknown skeleton '%s' (expected pn or axis-studio)",
                                       skel_name);
        pnb_skeleton s;
        if (pnb_skeleton_builtin(&s, (pnb_builtin)which,
                                 disp ? PNB_LAYOUT_DISP : PNB_LAYOUT_NODISP, &err) != 0)
            return pnb_cli_fail("info", "%s", err.msg);
        int rc = print_skeleton(&s, json);
        pnb_skeleton_free(&s);
        return rc == 0 ? PNB_EXIT_OK : pnb_cli_fail("info", "out of memory");
    }
    if (disp) return pnb_cli_usage_error("info", usage, "--displacement needs --skeleton");
    if (optind + 1 != argc)
        return pnb_cli_usage_error("info", usage, optind == argc ? "missing FILE"
                                                                 : "expected one FILE");
    const char *path = argv[optind];
    pnb_bvh_opts bo = {.lenient = lenient, .warning = {0}};
    pnb_motion m;
    if (pnb_bvh_read(path, &m, &bo, &err) != 0) return pnb_cli_fail("info", "%s", err.msg);
    if (bo.warning[0] && !json) fprintf(stderr, "pnbridge info: warning: %s\n", bo.warning);
    int rc = print_motion(path, &m, bo.warning, json);
    pnb_motion_free(&m);
    return rc == 0 ? PNB_EXIT_OK : pnb_cli_fail("info", "out of memory");
}
