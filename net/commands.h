/* Subcommands that live in net/ (they run a libuv loop).  Plain C with no
 * libuv types, so that src/main.c can list them without seeing uv.h.  Each
 * takes argv with argv[0] == its own name and returns an exit code
 * (PNB_EXIT_OK, PNB_EXIT_FAIL, PNB_EXIT_USAGE from src/cli.h). */
#ifndef NET_COMMANDS_H
#define NET_COMMANDS_H

/* pnbridge play: stream a BVH file (or a raw capture) like Axis Neuron. */
int net_cmd_play(int argc, char **argv);

/* pnbridge record: record the Axis stream to a crash-safe BVH. */
int net_cmd_record(int argc, char **argv);

/* pnbridge run: the bridge daemon. */
int net_cmd_run(int argc, char **argv);

/* pnbridge demo: stand-in, bridge, schedule, viewer and recording in one. */
int net_cmd_demo(int argc, char **argv);

#endif
