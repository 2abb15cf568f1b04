/* pnbridge: one executable, many subcommands. */
#include <getopt.h>
#include <stdio.h>
#include <string.h>

#include "src/cli/cli.h"
#include "src/synth/synth.h"
#include "src/cli/commands.h"
#include "src/cli/commands.h"

typedef struct command {
    const char *name;
    pnb_command_fn fn;
    const char *summary;
} command;

/* One line per subcommand; the order is the order --help lists them in. */
static const command commands[] = {
    {"demo", pnb_cmd_demo, "the whole chain on this machine, with the viewer"},
    {"info", pnb_cmd_info, "describe a BVH file or a built-in skeleton"},
    {"play", pnb_cmd_play, "stream a BVH file like Axis Neuron (a TCP server)"},
    {"record", pnb_cmd_record, "record the Axis stream to a crash-safe BVH"},
    {"run", pnb_cmd_run, "the bridge: re-serve the Axis stream to many clients"},
    {"train", pnb_cmd_train, "train the motion autoencoder and connector"},
    {"eval", pnb_cmd_eval, "the connector against the standard transition baselines"},
    {"ensemble", pnb_cmd_ensemble, "join connectors trained apart into one model"},
    {"synth", pnb_cmd_synth, "make the synthetic kata library (recordings/)"},
    {"connect", pnb_cmd_connect, "join two clips (or every pair in a folder) with the connector"},
    {"library", pnb_cmd_library, "the kata library: add, list, remove, check, suggest segments"},
};

static void usage(FILE *f)
{
    fputs("Usage: pnbridge COMMAND [OPTIONS]\n"
          "       pnbridge --help | --version\n"
          "\n"
          "A live motion-capture bridge for Perception Neuron suits: it takes the\n"
          "Axis Neuron BVH stream, re-serves it to many clients, and splices kata\n"
          "clips in with a learned motion connector.\n"
          "\n"
          "Commands:\n", f);
    for (size_t i = 0; i < PNB_ARRAY_LEN(commands); i++)
        fprintf(f, "  %-10s %s\n", commands[i].name, commands[i].summary);
    fputs("\nRun 'pnbridge COMMAND --help' for the options of one command.\n", f);
}

int main(int argc, char **argv)
{
    if (argc < 2) {
        usage(stderr);
        return PNB_EXIT_USAGE;
    }
    const char *name = argv[1];
    if (strcmp(name, "--help") == 0 || strcmp(name, "-h") == 0 ||
        strcmp(name, "help") == 0) {
        usage(stdout);
        return PNB_EXIT_OK;
    }
    if (strcmp(name, "--version") == 0 || strcmp(name, "-V") == 0) {
        printf("pnbridge %s\n", PNB_VERSION);
        return PNB_EXIT_OK;
    }
    for (size_t i = 0; i < PNB_ARRAY_LEN(commands); i++) {
        if (strcmp(name, commands[i].name) == 0) {
            optind = 1;
            opterr = 0;
            return commands[i].fn(argc - 1, argv + 1);
        }
    }
    fprintf(stderr, "pnbridge: unknown command '%s'\n", name);
    usage(stderr);
    return PNB_EXIT_USAGE;
}
