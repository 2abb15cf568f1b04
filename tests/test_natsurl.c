/* NATS addresses and subject tokens (src/base/natsurl.h): what is taken,
 * what is refused with which message, how an address is shown without its
 * password, and the avatar-name rule; the config keys that carry them. */
#include <string.h>

#include "src/base/config.h"
#include "src/base/natsurl.h"
#include "tests/support/check.h"

static void parses(void)
{
    pnb_nats_url u;
    pnb_err err = {0};
    CHECK_INT(pnb_nats_url_parse("publish", "nats://10.0.0.5:4333/site.a-1", &u, &err), 0);
    CHECK_INT(u.tls, 0);
    CHECK_STR(u.host, "10.0.0.5");
    CHECK_INT(u.port, 4333);
    CHECK_STR(u.prefix, "site.a-1");
    CHECK_STR(u.user, "");

    CHECK_INT(pnb_nats_url_parse("publish", "tls://me:p@ss:w@nats.example.org", &u, &err), 0);
    CHECK_INT(u.tls, 1);
    CHECK_STR(u.user, "me");
    CHECK_STR(u.pass, "p@ss:w");
    CHECK_STR(u.host, "nats.example.org");
    CHECK_INT(u.port, PNB_NATS_DEFAULT_PORT);
    CHECK_STR(u.prefix, PNB_NATS_DEFAULT_PREFIX);
    char out[PNB_NATS_URL_MAX];
    pnb_nats_url_display(&u, out, sizeof out);
    CHECK_STR(out, "tls://me:***@nats.example.org:4222/pnbridge");
    pnb_nats_url_server(&u, out, sizeof out);
    CHECK_STR(out, "tls://nats.example.org:4222");

    CHECK_INT(pnb_nats_url_parse("publish", "nats://s3cr@t@h:1/p", &u, &err), 0);
    CHECK_STR(u.token, "s3cr@t");
    CHECK_STR(u.user, "");
    pnb_nats_url_display(&u, out, sizeof out);
    CHECK_STR(out, "nats://***@h:1/p");
    pnb_nats_url_server(&u, out, sizeof out);
    CHECK_STR(out, "nats://h:1");

    CHECK_INT(pnb_nats_url_parse("upstream", "nats://[::1]:4222/", &u, &err), 0);
    CHECK_STR(u.host, "::1");
    CHECK_STR(u.prefix, PNB_NATS_DEFAULT_PREFIX);
    pnb_nats_url_server(&u, out, sizeof out);
    CHECK_STR(out, "nats://[::1]:4222");
}

static void refuses(void)
{
    static const char *const bad[][2] = {
        {"nats:/h:1", "not a NATS address"}, {"nats://", "no host"},
        {"nats://h:0", "bad host or port"},  {"nats://h:x", "bad host or port"},
        {"nats://a:b:c", "bad host or port"}, {"nats://h/.a", "bad prefix"},
        {"nats://h/a.", "bad prefix"},        {"nats://h/a b", "bad prefix"},
        {"nats://h/a.>", "bad prefix"},       {"nats://:p@h", "USER:PASS@ or TOKEN@"},
        {"nats://@h", "TOKEN@"},
        /* A bracket left in the host would give the client "tls://[:4222". */
        {"tls://[[]", "bad host or port"},    {"nats://[[::1]:4222", "bad host or port"},
        {"nats://a]:1", "bad host or port"},
    };
    for (size_t i = 0; i < sizeof bad / sizeof bad[0]; i++) {
        pnb_nats_url u;
        pnb_err err = {0};
        CHECK_MSG(pnb_nats_url_parse("publish", bad[i][0], &u, &err) == -1 &&
                      strstr(err.msg, bad[i][1]) && strncmp(err.msg, "publish: ", 9) == 0 &&
                      !strchr(err.msg, '\n'),
                  "'%s': wanted an error with '%s', got '%s'", bad[i][0], bad[i][1], err.msg);
    }
}

static void tokens(void)
{
    char t[PNB_NATS_TOKEN_MAX];
    CHECK_INT(pnb_nats_token("Avatar00", t, sizeof t), 8);
    CHECK_STR(t, "Avatar00");
    pnb_nats_token("a.b*c>d e\tf-g_h", t, sizeof t);
    CHECK_STR(t, "a_b_c_d_e_f-g_h");
    pnb_nats_token("", t, sizeof t);
    CHECK_STR(t, "_");
    pnb_nats_token("K\xc3\xa4the", t, sizeof t);
    CHECK_STR(t, "K__the");
    char longname[200];
    memset(longname, 'x', sizeof longname - 1);
    longname[sizeof longname - 1] = 0;
    CHECK_INT(pnb_nats_token(longname, t, sizeof t), PNB_NATS_TOKEN_MAX - 1);
    char small[4];
    CHECK_INT(pnb_nats_token("abcdef", small, sizeof small), 3);
    CHECK_STR(small, "abc");
}

static void config_keys(void)
{
    pnb_config c;
    pnb_err err = {0};
    pnb_config_defaults(&c);
    CHECK_INT(pnb_config_set(&c, "publish", "nats://u:secret@127.0.0.1:4222/a", &err), 0);
    CHECK_INT(pnb_config_set(&c, "upstream", "nats://u:secret@10.1.1.1/b", &err), 0);
    CHECK_INT(c.upstream_nats, 1);
    CHECK_STR(c.upstream.host, "10.1.1.1");
    CHECK_INT(c.upstream.port, 4222);
    CHECK_INT(pnb_config_set(&c, "nats_creds", "/etc/pnb.creds", &err), 0);
    char *js = pnb_config_to_json(&c);
    CHECK(js && !strstr(js, "secret"));
    CHECK(js && strstr(js, "\"nats://u:***@127.0.0.1:4222/a\""));
    CHECK(js && strstr(js, "\"nats://u:***@10.1.1.1:4222/b\""));
    /* What --print-config shows reads back, with *** for the password. */
    pnb_config d;
    pnb_config_defaults(&d);
    CHECK_INT(js ? pnb_config_parse_json(&d, js, strlen(js), "printed", &err) : -1, 0);
    CHECK_STR(d.publish, "nats://u:***@127.0.0.1:4222/a");
    CHECK_STR(d.nats_creds, "/etc/pnb.creds");
    CHECK_INT(d.upstream_nats, 1);
    free(js);
    CHECK_INT(pnb_config_validate(&c, &err), 0);
    /* Publishing under the prefix it reads would feed the bridge itself. */
    CHECK_INT(pnb_config_set(&c, "publish", "nats://other:4222/b", &err), 0);
    CHECK_INT(pnb_config_validate(&c, &err), -1);
    CHECK(strstr(err.msg, "publish: prefix 'b' is the upstream's too") != NULL);
    CHECK_INT(pnb_config_set(&c, "upstream", "127.0.0.1:7001", &err), 0);
    CHECK_INT(pnb_config_validate(&c, &err), 0);
    CHECK_INT(c.upstream_nats, 0);
    CHECK_INT(pnb_config_set(&c, "publish", "off", &err), 0);
    CHECK_STR(c.publish, "");
    CHECK_INT(pnb_config_set(&c, "publish", "nats://h/a..b", &err), -1);
    CHECK(strstr(err.msg, "publish: bad prefix") != NULL);
}

int main(void)
{
    parses();
    refuses();
    tokens();
    config_keys();
    return check_summary("test_natsurl");
}
