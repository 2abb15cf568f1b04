/* The bridge daemon's settings (`pnbridge run`): defaults, a JSON config
 * file, command-line overrides, validation, and printing as JSON.
 *
 * The command line wins over the file: the CLI loads the file first, then
 * applies each option with pnb_config_set.  Every error names the key.
 */
#ifndef PNB_CONFIG_H
#define PNB_CONFIG_H

#include "src/base/common.h"

#define PNB_CONFIG_MAX_LISTEN 16
#define PNB_CONFIG_MAX_SEND 16
#define PNB_CONFIG_MAX_OSC 16
#define PNB_OSC_DATAGRAM_DEFAULT 1472 /* a 1500-byte Ethernet MTU less IP and UDP */
#define PNB_CONFIG_MAX_ALLOW_HOST 16
#define PNB_HOST_MAX 256
#define PNB_TOKEN_MAX 256
#define PNB_PATH_MAX 4096
#define PNB_CONFIG_URL_MAX 1024  /* a NATS address (src/base/natsurl.h) */

typedef enum pnb_listen_kind { PNB_LISTEN_TEXT = 0, PNB_LISTEN_BINARY = 1 } pnb_listen_kind;

/* pnb_config.mirror and .reverse. */
enum { PNB_AVG_AUTO = 0, PNB_AVG_ON = 1, PNB_AVG_OFF = 2 };

typedef struct pnb_endpoint {
    int enabled;               /* 0 when the setting is "off" */
    char host[PNB_HOST_MAX];
    int port;
} pnb_endpoint;

typedef struct pnb_listen {
    pnb_listen_kind kind;
    char host[PNB_HOST_MAX];
    int port;
} pnb_listen;

typedef enum pnb_log_level {
    PNB_LOG_ERROR = 0, PNB_LOG_WARN = 1, PNB_LOG_INFO = 2, PNB_LOG_DEBUG = 3
} pnb_log_level;

#define PNB_DEFAULT_MODEL "model/default.pnm"
#define PNB_DEFAULT_LIBRARY "recordings/kata"
#define PNB_CONFIG_MAX_ARM 16
#define PNB_CONFIG_MAX_SCHEDULE 64
#define PNB_SEGMENT_NAME_MAX 64

/* One scheduled cue: segment at `at_s` seconds after the first upstream
 * frame, on avatar (or the first avatar when ""). */
typedef struct pnb_cue_at {
    double at_s;
    char segment[PNB_SEGMENT_NAME_MAX];
    char avatar[PNB_SEGMENT_NAME_MAX];
} pnb_cue_at;

typedef struct pnb_config {
    pnb_endpoint upstream;     /* default 127.0.0.1:7001, never "off" */
    int upstream_udp;          /* 1: "udp://HOST:PORT", datagrams received there */
    int upstream_nats;         /* 1: "nats://..." or "tls://...": a bridge's published
                                  stream, read from NATS (upstream holds its server) */
    char upstream_url[PNB_CONFIG_URL_MAX]; /* that address as given */
    char publish[PNB_CONFIG_URL_MAX]; /* "publish": NATS address to publish to, "" none */
    char nats_creds[PNB_PATH_MAX]; /* "nats_creds": NATS credentials file, "" none */
    int nsend;                 /* UDP destinations ("send" "udp:HOST:PORT[:KIND]") */
    pnb_listen send[PNB_CONFIG_MAX_SEND];
    int nosc;                  /* OSC destinations ("osc" "HOST:PORT[@HZ]"), net/osc.h */
    pnb_endpoint osc[PNB_CONFIG_MAX_OSC];
    double osc_dest_rate[PNB_CONFIG_MAX_OSC]; /* a destination's own cap ("HOST:PORT@HZ"),
                                  or -1 for osc_rate */
    double osc_rate;           /* > 0: at most this many frames a second per avatar and
                                  destination, the rest dropped; 0 (default) all */
    int osc_quat;              /* "osc_format": 0 euler (default), 1 quat */
    int osc_datagram;          /* the largest OSC datagram in bytes (512 to 65507) */
    int nlisten;               /* 0 turns every downstream listener off */
    pnb_listen listen[PNB_CONFIG_MAX_LISTEN];
    int listen_set;            /* 1 once a file or option set the list */
    pnb_endpoint control;      /* default 127.0.0.1:7010 */
    char control_token[PNB_TOKEN_MAX]; /* "" for none */
    char control_token_file[PNB_PATH_MAX]; /* the file control_token was read from, or "" */
    int control_token_file_shared; /* 1: that file is readable by group or others */
    /* Admission (net/conn.h): caps per peer address and deadlines; 0 turns
     * one off. */
    int control_auth_ms;       /* with a token: authenticate within this; default 3000 */
    int control_max_per_ip;    /* control connections from one address; default 16 */
    int http_head_ms;          /* a whole request head within this; default 5000 */
    int http_max_per_ip;       /* HTTP connections from one address; default 32 */
    int max_clients_per_ip;    /* per listener, from one address; default 256 */
    pnb_endpoint http;         /* default 127.0.0.1:7080 */
    int nallow_host;           /* more names HTTP's Host header may give ("http_allow_host") */
    char allow_host[PNB_CONFIG_MAX_ALLOW_HOST][PNB_HOST_MAX];
    double ring_seconds;       /* default 10 */
    pnb_log_level log_level;   /* default warn: quiet */
    int max_clients;           /* per listener, default 1024 */
    char record_dir[PNB_PATH_MAX]; /* where control `record` may write; default "." */
    /* Splicing (DESIGN §6). */
    char model[PNB_PATH_MAX];  /* connector model; "" the shipped one; "none" no splicing */
    char library[PNB_PATH_MAX]; /* kata library folder; "" recordings/kata */
    double gap_ms;             /* transition into a clip, default 500 */
    double blend_ms;           /* inertialization back to live, default 500 */
    double lookahead_ms;       /* output delay for connector-made returns; default 0 */
    double hold_ms;            /* a silent avatar's last pose is sent (ticks) until this
                                  long after its last frame, then nothing until it is
                                  back; default 1000, 0 to 60000 */
    double avatar_expire_ms;   /* an avatar silent this long is forgotten: its slot is
                                  free for a new name; default 5000, 0 never */
    int avatar_new_per_s;      /* new avatar names taken in a second; the frames of
                                  more are dropped; default 8, 0 no cap */
    int connector_nice;        /* the nice value the connector's thread computes a
                                  transition at, -20 to 0; default 0: the bridge's own
                                  (net/splicer.c; the trade-off is in
                                  docs/performance.md, "Splicing: cue to wire") */
    int start_on_tick;         /* 1: a transition's first frame waits for the next input
                                  frame; 0 (default): it goes out when Z is ready, and
                                  the input frame it stood in for sends nothing */
    /* The connector's views (model/infer.h).  By default (both auto) the
     * splicer fills two: the window and the window played backwards for a
     * model trained with --reverse, else the window and its mirror image.
     * on for both gives four, twice the connector's time. */
    int reverse;               /* reverse averaging: PNB_AVG_AUTO (0, the default: on
                                  when the model was trained with --reverse),
                                  PNB_AVG_ON or PNB_AVG_OFF */
    int mirror;                /* mirror averaging: PNB_AVG_AUTO (0, the default: on
                                  when reverse averaging is off), PNB_AVG_ON or
                                  PNB_AVG_OFF */
    int gate_off;              /* 1: the connector's gate is off (model/gate.h), so
                                  the network's fill is kept whole however far the
                                  motion is from its training data; 0 (the
                                  default): "gate": "on" */
    int narm;                  /* segments armed for the detector at start */
    char arm[PNB_CONFIG_MAX_ARM][PNB_SEGMENT_NAME_MAX];
    int nschedule;             /* cues at set times */
    pnb_cue_at schedule[PNB_CONFIG_MAX_SCHEDULE];
    double schedule_repeat_s;  /* > 0: the schedule starts over every so many seconds */
} pnb_config;

/* Fills c with the defaults of DESIGN §7: text on 0.0.0.0:7002, binary on
 * 0.0.0.0:7003, control 127.0.0.1:7010, HTTP 127.0.0.1:7080. */
void pnb_config_defaults(pnb_config *c);

/* Sets one key from its string form, as the command line gives it
 * ("upstream" "HOST:PORT", "listen" "text:HOST:PORT", "control" "off", ...).
 * "listen" appends (the first explicit listen replaces the defaults);
 * "listen" "off" clears the list.  Errors name the key. */
int pnb_config_set(pnb_config *c, const char *key, const char *value, pnb_err *err);

/* Applies a JSON object held in text (len bytes; name for messages).  An
 * unknown key, a wrong type or a bad value is an error naming the key. */
int pnb_config_parse_json(pnb_config *c, const char *text, size_t len, const char *name,
                          pnb_err *err);
/* Reads a file and applies it with pnb_config_parse_json. */
int pnb_config_load_file(pnb_config *c, const char *path, pnb_err *err);

/* Cross-field checks: a control channel on a non-loopback address needs a
 * token; ports of enabled listeners differ; a NATS upstream and --publish
 * use different prefixes. */
int pnb_config_validate(const pnb_config *c, pnb_err *err);

/* The effective settings as a JSON text (the token shown only as set or
 * not).  The caller frees the string with free(). NULL on out of memory. */
char *pnb_config_to_json(const pnb_config *c);

/* 1 when host is a loopback address (127.0.0.0/8, ::1, localhost). */
int pnb_host_is_loopback(const char *host);

const char *pnb_log_level_name(pnb_log_level l);

#endif
