/* NATS addresses as the bridge takes them (`--publish`, `--upstream`):
 * nats://[USER:PASS@]HOST[:PORT][/PREFIX], or tls:// for the same over TLS,
 * and the rule that turns an avatar's name into one subject token.
 *
 * Pure string work, so that the configuration can check an address
 * without the NATS client library (which only net/nats.c links).
 *
 * Subjects: PREFIX.AVATAR.frames, PREFIX.AVATAR.events, PREFIX.status.
 * PREFIX is one or more tokens of [A-Za-z0-9_-] joined by single dots
 * ("pnbridge" when the URL has none).  An avatar's token is its name with
 * every byte outside [A-Za-z0-9_-] replaced by '_' (so '.', '*', '>' and
 * spaces, which NATS gives a meaning, never reach a subject), cut to
 * PNB_NATS_TOKEN_MAX - 1 bytes; an empty name is "_".
 */
#ifndef PNB_NATSURL_H
#define PNB_NATSURL_H

#include <stddef.h>

#include "src/base/common.h"
#include "src/base/config.h"

#define PNB_NATS_DEFAULT_PORT 4222
#define PNB_NATS_DEFAULT_PREFIX "pnbridge"
#define PNB_NATS_PREFIX_MAX 128
#define PNB_NATS_CRED_MAX 128
#define PNB_NATS_TOKEN_MAX 64
#define PNB_NATS_URL_MAX (PNB_HOST_MAX + 2 * PNB_NATS_CRED_MAX + PNB_NATS_PREFIX_MAX + 32)

typedef struct pnb_nats_url {
    int tls;                          /* 1 for tls:// */
    char user[PNB_NATS_CRED_MAX];     /* "" when the URL has none */
    char pass[PNB_NATS_CRED_MAX];
    char token[PNB_NATS_CRED_MAX];    /* nats://TOKEN@HOST: "" when none */
    char host[PNB_HOST_MAX];          /* an IPv6 address without its brackets */
    int port;                         /* PNB_NATS_DEFAULT_PORT when not given */
    char prefix[PNB_NATS_PREFIX_MAX];
} pnb_nats_url;

/* 1 when s starts with nats:// or tls://. */
int pnb_nats_url_is(const char *s);

/* Parses s into u.  Returns 0, or -1 with err saying what is wrong with
 * the address (key names the option for the message). */
int pnb_nats_url_parse(const char *key, const char *s, pnb_nats_url *u, pnb_err *err);

/* The server alone, as the client library takes it: "nats://HOST:PORT"
 * (or tls://), without credentials or prefix. */
void pnb_nats_url_server(const pnb_nats_url *u, char *out, size_t cap);

/* The address to show in logs and /status: the password replaced by ***
 * ("nats://USER:***@HOST:PORT/PREFIX"). */
void pnb_nats_url_display(const pnb_nats_url *u, char *out, size_t cap);

/* Writes name's subject token (the rule above) into out (cap >= 2 bytes,
 * always terminated).  Returns the token's length. */
size_t pnb_nats_token(const char *name, char *out, size_t cap);

#endif
