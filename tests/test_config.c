/* The daemon's settings: defaults, overrides, JSON files, errors that name
 * the key, and printing that round-trips. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

#include "src/base/config.h"
#include "tests/support/check.h"

static int parse(pnb_config *c, const char *json, pnb_err *err)
{
    return pnb_config_parse_json(c, json, strlen(json), "cfg.json", err);
}

static void expect_error(const char *json, const char *needle)
{
    pnb_config c;
    pnb_err err = {0};
    pnb_config_defaults(&c);
    int rc = parse(&c, json, &err);
    CHECK_MSG(rc != 0, "accepted: %s", json);
    CHECK_MSG(strstr(err.msg, needle) != NULL, "error for %s is \"%s\", wanted \"%s\"", json,
              err.msg, needle);
}

int main(void)
{
    pnb_config c;
    pnb_err err = {0};
    pnb_config_defaults(&c);
    CHECK_STR(c.upstream.host, "127.0.0.1");
    CHECK_INT(c.upstream.port, 7001);
    CHECK_INT(c.nlisten, 2);
    CHECK_INT(c.listen[0].kind, PNB_LISTEN_TEXT);
    CHECK_INT(c.listen[0].port, 7002);
    CHECK_INT(c.listen[1].kind, PNB_LISTEN_BINARY);
    CHECK_INT(c.listen[1].port, 7003);
    CHECK_INT(c.control.port, 7010);
    CHECK_INT(c.http.port, 7080);
    CHECK_NEAR(c.ring_seconds, 10.0, 0);
    CHECK_INT(c.max_clients, 1024);
    CHECK_INT(pnb_config_validate(&c, &err), 0);

    /* A file, then the command line on top of it. */
    CHECK_INT(parse(&c, "{\"upstream\":\"10.1.2.3:7001\",\"listen\":[\"binary:[::1]:9000\"],"
                        "\"http\":\"off\",\"ring_seconds\":2.5,\"log_level\":\"debug\","
                        "\"max_clients\":8}", &err), 0);
    CHECK_STR(c.upstream.host, "10.1.2.3");
    CHECK_INT(c.nlisten, 1);
    CHECK_STR(c.listen[0].host, "::1");
    CHECK_INT(c.listen[0].port, 9000);
    CHECK_INT(c.http.enabled, 0);
    CHECK_NEAR(c.ring_seconds, 2.5, 0);
    CHECK_INT(c.log_level, PNB_LOG_DEBUG);
    CHECK_INT(c.max_clients, 8);
    CHECK_INT(pnb_config_set(&c, "upstream", "axis.local:7001", &err), 0);
    CHECK_STR(c.upstream.host, "axis.local");
    CHECK_INT(pnb_config_set(&c, "listen", "text:0.0.0.0:7102", &err), 0);
    CHECK_INT(c.nlisten, 2); /* the file set the list, the option appends */
    CHECK_INT(pnb_config_set(&c, "listen", "off", &err), 0);
    CHECK_INT(c.nlisten, 0);

    /* Printing round-trips through the parser. */
    pnb_config d;
    pnb_config_defaults(&d);
    CHECK_INT(pnb_config_set(&d, "control_token", "s3cret", &err), 0);
    char *json = pnb_config_to_json(&d);
    CHECK(json != NULL);
    CHECK(strstr(json, "s3cret") == NULL); /* never print the secret */
    pnb_config e;
    pnb_config_defaults(&e);
    CHECK_MSG(parse(&e, json, &err) == 0, "%s", err.msg);
    char *again = pnb_config_to_json(&e);
    CHECK(again != NULL);
    /* The token itself is not printed, so e has none: only that differs. */
    CHECK(strstr(again, "\"control_token_set\":\tfalse") != NULL);
    free(json);
    free(again);

    /* UDP: the upstream's scheme and the send destinations round-trip. */
    pnb_config u;
    pnb_config_defaults(&u);
    CHECK_INT(parse(&u, "{\"upstream\":\"udp://0.0.0.0:7001\",\"send\":[\"udp:10.0.0.255:7001\","
                        "\"udp:[::1]:9001:binary\"]}", &err), 0);
    CHECK_INT(u.upstream_udp, 1);
    CHECK_STR(u.upstream.host, "0.0.0.0");
    CHECK_INT(u.nsend, 2);
    CHECK_INT(u.send[0].kind, PNB_LISTEN_TEXT);
    CHECK_STR(u.send[1].host, "::1");
    CHECK_INT(u.send[1].kind, PNB_LISTEN_BINARY);
    char *uj = pnb_config_to_json(&u);
    CHECK(uj && strstr(uj, "\"udp://0.0.0.0:7001\"") && strstr(uj, "\"udp:[::1]:9001:binary\""));
    pnb_config u2;
    pnb_config_defaults(&u2);
    CHECK_MSG(uj && parse(&u2, uj, &err) == 0, "%s", err.msg);
    CHECK_INT(u2.nsend, 2);
    CHECK_INT(u2.upstream_udp, 1);
    free(uj);
    /* The names HTTP's Host may give besides the served addresses. */
    pnb_config h;
    pnb_config_defaults(&h);
    CHECK_INT(parse(&h, "{\"http_allow_host\":[\"studio.lan\",\"10.0.0.5\"]}", &err), 0);
    CHECK_INT(h.nallow_host, 2);
    CHECK_STR(h.allow_host[1], "10.0.0.5");
    char *hj = pnb_config_to_json(&h);
    CHECK(hj && strstr(hj, "\"http_allow_host\"") && strstr(hj, "\"studio.lan\""));
    pnb_config h2;
    pnb_config_defaults(&h2);
    CHECK_MSG(hj && parse(&h2, hj, &err) == 0, "%s", err.msg);
    CHECK_INT(h2.nallow_host, 2);
    free(hj);
    expect_error("{\"http_allow_host\":\"studio.lan\"}", "http_allow_host: expected an array");
    expect_error("{\"http_allow_host\":[\"a/b\"]}", "http_allow_host: bad host name");
    expect_error("{\"send\":[\"tcp:1.2.3.4:1\"]}", "send: bad destination");
    expect_error("{\"send\":[\"udp:1.2.3.4\"]}", "send: bad address");
    expect_error("{\"send\":\"udp:1.2.3.4:1\"}", "send: expected an array");

    /* OSC: destinations, rate, format and datagram size round-trip. */
    pnb_config o;
    pnb_config_defaults(&o);
    CHECK_INT(o.nosc, 0);
    CHECK_INT(o.osc_datagram, 1472);
    CHECK_INT(parse(&o, "{\"osc\":[\"127.0.0.1:9000\",\"[::1]:9001\"],\"osc_rate\":30,"
                        "\"osc_format\":\"quat\",\"osc_datagram\":8192}", &err), 0);
    CHECK_INT(o.nosc, 2);
    CHECK_STR(o.osc[1].host, "::1");
    CHECK_INT(o.osc[1].port, 9001);
    CHECK_NEAR(o.osc_rate, 30, 0);
    CHECK_INT(o.osc_quat, 1);
    CHECK_INT(o.osc_datagram, 8192);
    char *oj = pnb_config_to_json(&o);
    CHECK(oj && strstr(oj, "\"[::1]:9001\"") && strstr(oj, "\"quat\""));
    pnb_config o2;
    pnb_config_defaults(&o2);
    CHECK_MSG(oj && parse(&o2, oj, &err) == 0, "%s", err.msg);
    CHECK_INT(o2.nosc, 2);
    CHECK_INT(o2.osc_datagram, 8192);
    CHECK_INT(o2.osc_quat, 1);
    free(oj);
    CHECK_INT(pnb_config_set(&o2, "osc", "10.0.0.9:9002@12.5", &err), 0);
    CHECK_INT(o2.nosc, 3);
    CHECK_NEAR(o2.osc_dest_rate[0], -1, 0);
    CHECK_NEAR(o2.osc_dest_rate[2], 12.5, 0);
    CHECK_STR(o2.osc[2].host, "10.0.0.9");
    oj = pnb_config_to_json(&o2);
    CHECK(oj && strstr(oj, "\"10.0.0.9:9002@12.5\""));
    free(oj);
    expect_error("{\"osc\":[\"1.2.3.4:5@fast\"]}", "osc: bad rate in '1.2.3.4:5@fast'");
    expect_error("{\"osc\":[\"1.2.3.4\"]}", "osc: bad address");
    expect_error("{\"osc\":\"1.2.3.4:1\"}", "osc: expected an array");
    expect_error("{\"osc_rate\":-1}", "osc_rate: bad value");
    expect_error("{\"osc_format\":\"matrix\"}", "osc_format: bad value");
    expect_error("{\"osc_datagram\":100}", "osc_datagram: bad value");
    expect_error("{\"osc_datagram\":1000.5}", "osc_datagram: expected a whole number");

    /* Errors name the key. */
    expect_error("{\"upstrem\":\"1.2.3.4:1\"}", "unknown key 'upstrem'");
    expect_error("{\"upstream\":7001}", "upstream: expected a string");
    expect_error("{\"upstream\":\"nohost\"}", "upstream: bad address");
    expect_error("{\"upstream\":\"1.2.3.4:70000\"}", "upstream: bad address");
    expect_error("{\"upstream\":\"300.1.2.3:7001\"}", "upstream: bad address");
    expect_error("{\"upstream\":\"off\"}", "upstream: bad address");
    expect_error("{\"control\":\"1.2.3.4\"}", "control: bad address");
    expect_error("{\"listen\":\"text:0.0.0.0:1\"}", "listen: expected an array");
    expect_error("{\"listen\":[\"udp:0.0.0.0:1\"]}", "listen: bad value");
    expect_error("{\"listen\":[7002]}", "listen: expected strings");
    expect_error("{\"ring_seconds\":\"10\"}", "ring_seconds: expected a number");
    expect_error("{\"ring_seconds\":0}", "ring_seconds: bad value");
    expect_error("{\"max_clients\":1.5}", "max_clients: expected a whole number");
    expect_error("{\"log_level\":\"loud\"}", "log_level: bad value");
    expect_error("[1,2]", "must be a JSON object");
    expect_error("{\"upstream\":", "invalid JSON");

    /* A control channel off loopback needs a token. */
    pnb_config_defaults(&c);
    CHECK_INT(pnb_config_set(&c, "control", "0.0.0.0:7010", &err), 0);
    CHECK(pnb_config_validate(&c, &err) != 0);
    CHECK(strstr(err.msg, "control_token") != NULL);
    CHECK_INT(pnb_config_set(&c, "control_token", "t", &err), 0);
    CHECK_INT(pnb_config_validate(&c, &err), 0);
    CHECK(pnb_host_is_loopback("127.0.0.1"));
    CHECK(pnb_host_is_loopback("127.9.9.9"));
    CHECK(pnb_host_is_loopback("::1"));
    CHECK(pnb_host_is_loopback("localhost"));
    CHECK(!pnb_host_is_loopback("0.0.0.0"));
    CHECK(!pnb_host_is_loopback("10.0.0.1"));

    /* Splicing settings: defaults, options, the file, errors, printing. */
    pnb_config_defaults(&c);
    CHECK_NEAR(c.gap_ms, 500, 0);
    CHECK_NEAR(c.blend_ms, 500, 0);
    CHECK_NEAR(c.lookahead_ms, 0, 0);
    CHECK_NEAR(c.hold_ms, 1000, 0);
    CHECK_INT(c.narm + c.nschedule, 0);
    CHECK_INT(pnb_config_set(&c, "schedule", "2.5:men-uchi", &err), 0);
    CHECK_INT(pnb_config_set(&c, "schedule", "7:tsuki@Avatar01", &err), 0);
    CHECK_INT(c.nschedule, 2);
    CHECK_NEAR(c.schedule[0].at_s, 2.5, 0);
    CHECK_STR(c.schedule[0].segment, "men-uchi");
    CHECK_STR(c.schedule[0].avatar, "");
    CHECK_STR(c.schedule[1].avatar, "Avatar01");
    CHECK(pnb_config_set(&c, "schedule", "men-uchi", &err) != 0);
    CHECK(strstr(err.msg, "SECONDS:SEGMENT") != NULL);
    CHECK(pnb_config_set(&c, "schedule", "3:Men Uchi", &err) != 0);
    CHECK(pnb_config_set(&c, "schedule", "-1:men-uchi", &err) != 0);
    CHECK_INT(pnb_config_set(&c, "arm", "do-uchi", &err), 0);
    CHECK(pnb_config_set(&c, "arm", "../x", &err) != 0);
    CHECK(pnb_config_set(&c, "gap_ms", "5", &err) != 0);
    CHECK(strstr(err.msg, "gap_ms") != NULL);
    CHECK_INT(pnb_config_set(&c, "lookahead_ms", "900", &err), 0);
    CHECK(pnb_config_set(&c, "lookahead_ms", "5000", &err) != 0);
    CHECK_INT(pnb_config_set(&c, "hold_ms", "250", &err), 0);
    CHECK(pnb_config_set(&c, "hold_ms", "70000", &err) != 0);
    CHECK_INT(err.code, PNB_E_RANGE);
    CHECK(strstr(err.msg, "hold_ms") != NULL);
    CHECK_NEAR(c.avatar_expire_ms, 5000, 0);
    CHECK_INT(c.avatar_new_per_s, 8);
    CHECK_INT(pnb_config_set(&c, "avatar_expire_ms", "1500", &err), 0);
    CHECK(pnb_config_set(&c, "avatar_expire_ms", "-1", &err) != 0);
    CHECK(strstr(err.msg, "avatar_expire_ms") != NULL);
    CHECK_INT(pnb_config_set(&c, "avatar_new_per_s", "3", &err), 0);
    CHECK(pnb_config_set(&c, "avatar_new_per_s", "2.5", &err) != 0);
    CHECK(strstr(err.msg, "avatar_new_per_s") != NULL);
    CHECK_INT(c.connector_nice, 0);
    CHECK_INT(pnb_config_set(&c, "connector_nice", "-4", &err), 0);
    CHECK(pnb_config_set(&c, "connector_nice", "5", &err) != 0);
    CHECK(strstr(err.msg, "connector_nice") != NULL);
    CHECK(pnb_config_set(&c, "connector_nice", "-2.5", &err) != 0);
    CHECK_INT(c.start_on_tick, 0);
    CHECK_INT(pnb_config_set(&c, "transition_start", "tick", &err), 0);
    CHECK_INT(c.start_on_tick, 1);
    CHECK(pnb_config_set(&c, "transition_start", "soon", &err) != 0);
    CHECK(strstr(err.msg, "transition_start") != NULL);
    CHECK_INT(pnb_config_set(&c, "transition_start", "tick", &err), 0);
    /* The connector's two averaging switches, auto by default; each ends
     * off for the round trip below. */
    const char *avg_key[2] = {"mirror", "reverse"};
    int *avg_field[2] = {&c.mirror, &c.reverse};
    for (int k = 0; k < 2; k++) {
        static const char *val[3] = {"on", "auto", "off"};
        static const int want[3] = {PNB_AVG_ON, PNB_AVG_AUTO, PNB_AVG_OFF};
        CHECK_INT(*avg_field[k], PNB_AVG_AUTO);
        for (int v = 0; v < 3; v++) {
            CHECK_INT(pnb_config_set(&c, avg_key[k], val[v], &err), 0);
            CHECK_INT(*avg_field[k], want[v]);
        }
        CHECK(pnb_config_set(&c, avg_key[k], "both", &err) != 0);
        char msg[64];
        snprintf(msg, sizeof msg, "%s: bad value 'both' (auto, on or off)", avg_key[k]);
        CHECK_MSG(strstr(err.msg, msg) != NULL, "%s", err.msg);
        CHECK_INT(*avg_field[k], PNB_AVG_OFF);
    }
    /* The gate, on by default; it ends off for the round trip. */
    CHECK_INT(c.gate_off, 0);
    CHECK_INT(pnb_config_set(&c, "gate", "off", &err), 0);
    CHECK_INT(c.gate_off, 1);
    CHECK_INT(pnb_config_set(&c, "gate", "on", &err), 0);
    CHECK_INT(c.gate_off, 0);
    CHECK(pnb_config_set(&c, "gate", "auto", &err) != 0);
    CHECK_MSG(strstr(err.msg, "gate: bad value 'auto' (on or off)") != NULL, "%s", err.msg);
    CHECK_INT(pnb_config_set(&c, "gate", "off", &err), 0);
    CHECK_INT(pnb_config_set(&c, "model", "none", &err), 0);
    /* Printing and reading back gives the same settings. */
    char *txt = pnb_config_to_json(&c);
    CHECK(txt != NULL);
    pnb_config back;
    pnb_config_defaults(&back);
    CHECK_MSG(txt && parse(&back, txt, &err) == 0, "%s", err.msg);
    CHECK_INT(back.nschedule, 2);
    CHECK_STR(back.schedule[1].segment, "tsuki");
    CHECK_STR(back.schedule[1].avatar, "Avatar01");
    CHECK_INT(back.narm, 1);
    CHECK_STR(back.arm[0], "do-uchi");
    CHECK_NEAR(back.lookahead_ms, 900, 0);
    CHECK_NEAR(back.hold_ms, 250, 0);
    CHECK_NEAR(back.avatar_expire_ms, 1500, 0);
    CHECK_INT(back.avatar_new_per_s, 3);
    CHECK_INT(back.connector_nice, -4);
    CHECK_INT(back.start_on_tick, 1);
    CHECK_INT(back.mirror, PNB_AVG_OFF);
    CHECK_INT(back.reverse, PNB_AVG_OFF);
    CHECK_INT(back.gate_off, 1);
    CHECK_STR(back.model, "none");
    free(txt);
    expect_error("{\"schedule\":[{\"at\":1}]}", "schedule: expected objects");
    expect_error("{\"schedule\":{\"at\":1}}", "schedule: expected an array");
    expect_error("{\"arm\":[3]}", "arm: expected an array of segment names");
    expect_error("{\"gap_ms\":\"500\"}", "gap_ms: expected a number");
    /* Admission: the defaults, a range, 0 for no cap, and a round trip. */
    pnb_config a;
    pnb_config_defaults(&a);
    CHECK_INT(a.control_auth_ms, 3000);
    CHECK_INT(a.control_max_per_ip, 16);
    CHECK_INT(a.http_head_ms, 5000);
    CHECK_INT(a.http_max_per_ip, 32);
    CHECK_INT(a.max_clients_per_ip, 256);
    CHECK_INT(pnb_config_set(&a, "control_auth_ms", "1500", &err), 0);
    CHECK_INT(pnb_config_set(&a, "max_clients_per_ip", "0", &err), 0);
    CHECK(pnb_config_set(&a, "http_max_per_ip", "-1", &err) != 0);
    CHECK_MSG(strstr(err.msg, "http_max_per_ip") != NULL, "%s", err.msg);
    CHECK(pnb_config_set(&a, "http_head_ms", "1e3", &err) != 0);
    CHECK_INT(parse(&a, "{\"http_max_per_ip\": 8, \"control_max_per_ip\": 4}", &err), 0);
    char *aj = pnb_config_to_json(&a);
    pnb_config ab;
    pnb_config_defaults(&ab);
    CHECK_MSG(aj && parse(&ab, aj, &err) == 0, "%s", err.msg);
    CHECK_INT(ab.control_auth_ms, 1500);
    CHECK_INT(ab.max_clients_per_ip, 0);
    CHECK_INT(ab.http_max_per_ip, 8);
    CHECK_INT(ab.control_max_per_ip, 4);
    free(aj);

    /* The token from a file: its first line, blanks cut; a shared file is
     * flagged; an empty or missing one is an error naming the key. */
    char path[512];
    const char *tmpdir = getenv("PNB_TEST_TMP");
    if (!tmpdir || !*tmpdir) tmpdir = "/tmp";
    mkdir(tmpdir, 0777); /* may exist already */
    snprintf(path, sizeof path, "%s/pnb_token_%d", tmpdir, (int)getpid());
    FILE *tf = fopen(path, "w");
    CHECK(tf != NULL);
    if (tf) {
        fputs("t0ken-from-file  \nsecond line\n", tf);
        fclose(tf);
    }
    chmod(path, 0600);
    pnb_config t;
    pnb_config_defaults(&t);
    CHECK_MSG(pnb_config_set(&t, "control_token_file", path, &err) == 0, "%s", err.msg);
    CHECK_STR(t.control_token, "t0ken-from-file");
    CHECK_INT(t.control_token_file_shared, 0);
    char *tj = pnb_config_to_json(&t);
    CHECK(tj && strstr(tj, "t0ken") == NULL && strstr(tj, path) != NULL);
    pnb_config tb;
    pnb_config_defaults(&tb);
    CHECK_MSG(tj && parse(&tb, tj, &err) == 0, "%s", err.msg);
    CHECK_STR(tb.control_token, "t0ken-from-file"); /* read again from the file */
    free(tj);
    chmod(path, 0644);
    CHECK_INT(pnb_config_set(&t, "control_token_file", path, &err), 0);
    CHECK_INT(t.control_token_file_shared, 1);
    tf = fopen(path, "w");
    if (tf) fclose(tf);
    CHECK(pnb_config_set(&t, "control_token_file", path, &err) != 0);
    CHECK_MSG(strstr(err.msg, "holds no token") != NULL, "%s", err.msg);
    unlink(path);
    CHECK(pnb_config_set(&t, "control_token_file", path, &err) != 0);
    CHECK_MSG(strstr(err.msg, "control_token_file: cannot open") != NULL, "%s", err.msg);

    return check_summary("test_config");
}
