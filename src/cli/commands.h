/* Every subcommand of the one executable.  Each takes argv with argv[0] ==
 * its own name and returns an exit code (PNB_EXIT_OK, PNB_EXIT_FAIL,
 * PNB_EXIT_USAGE from src/cli/cli.h).  The application layer: a command may
 * use every layer below it (src/, net/, model/); nothing below includes this.
 */
#ifndef PNB_CLI_COMMANDS_H
#define PNB_CLI_COMMANDS_H

/* pnbridge demo: stand-in, bridge, schedule, viewer and recording in one. */
int pnb_cmd_demo(int argc, char **argv);
/* pnbridge info: describe a BVH file or a built-in skeleton. */
int pnb_cmd_info(int argc, char **argv);
/* pnbridge play: stream a BVH file (or a raw capture) like Axis Neuron. */
int pnb_cmd_play(int argc, char **argv);
/* pnbridge record: record the Axis stream to a crash-safe BVH. */
int pnb_cmd_record(int argc, char **argv);
/* pnbridge run: the bridge daemon. */
int pnb_cmd_run(int argc, char **argv);
/* pnbridge train: train the motion autoencoder and connector. */
int pnb_cmd_train(int argc, char **argv);
/* pnbridge eval: the connector against the standard transition baselines. */
int pnb_cmd_eval(int argc, char **argv);
/* pnbridge ensemble: connectors trained apart, joined into one model. */
int pnb_cmd_ensemble(int argc, char **argv);
/* pnbridge synth: make the synthetic kata library (recordings/). */
int pnb_cmd_synth(int argc, char **argv);
/* pnbridge connect: A, the connector's transition, then B, offline. */
int pnb_cmd_connect(int argc, char **argv);
/* pnbridge library: add, list, remove, check and suggest kata segments. */
int pnb_cmd_library(int argc, char **argv);

#endif
