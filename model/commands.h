/* Subcommands that live in model/ (they train or evaluate the network).
 * Each takes argv with argv[0] == its own name and returns an exit code
 * (PNB_EXIT_OK, PNB_EXIT_FAIL, PNB_EXIT_USAGE from src/cli.h). */
#ifndef PNB_MODEL_COMMANDS_H
#define PNB_MODEL_COMMANDS_H

/* pnbridge train: train the motion autoencoder and connector. */
int nn_cmd_train(int argc, char **argv);

/* pnbridge eval: the connector against the standard transition baselines. */
int nn_cmd_eval(int argc, char **argv);

/* pnbridge ensemble: connectors trained apart, joined into one model. */
int nn_cmd_ensemble(int argc, char **argv);

/* pnbridge connect: A, the connector's transition, then B, offline. */
int nn_cmd_connect(int argc, char **argv);

#endif
