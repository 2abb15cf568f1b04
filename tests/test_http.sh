#!/bin/bash
# The HTTP server end to end, against the real daemon (`pnbridge run`) on
# free loopback ports: /status (JSON) and /metrics (Prometheus text) parse,
# /healthz, /, 404, 405 with Allow, HEAD, 400 for malformed heads, 431 for
# a head over 8 KiB, 505, keep-alive and pipelining, Connection: close, the
# head timeout (slowloris; shortened by PNB_HTTP_HEAD_TIMEOUT_MS), the
# 64-connection limit, and a clean stop.
set -u
bin=${PNB_BINARY:?PNB_BINARY not set}
tmp=${PNB_TEST_TMP:-/tmp}/http.$$
. "$(dirname "$0")/lib.sh"
need "'pnbridge run' is not available in $bin" "$bin" run --help
need "python3 not found" command -v python3

read -r up http < <(free_ports 2)

# No upstream on purpose: the status then reads "disconnected" or
# "connecting", and the server must answer all the same.
token="h77p-$$-secret"
PNB_HTTP_HEAD_TIMEOUT_MS=1500 "$bin" run --upstream "127.0.0.1:$up" --listen off --control off \
    --control-token "$token" --http "127.0.0.1:$http" --http-allow-host a --log-level info \
    2>"$tmp/run.err" &
run_pid=$!
pids+=($run_pid)

python3 "$driver" http "$http" "$token" >"$tmp/py.out"
check "http checks ran" test -s "$tmp/py.out"
add_counts "$tmp/py.out"
check "the refusal is logged" grep -q "http: .* refused" "$tmp/run.err"
check "the timeout is logged" grep -q "request head timed out" "$tmp/run.err"
check "the body's timeout is logged" grep -q "request body timed out" "$tmp/run.err"

kill -TERM "$run_pid"
wait "$run_pid"
check "the daemon exits 0 on SIGTERM" test $? -eq 0
check "no handle left open" bash -c "! grep -q 'left open' '$tmp/run.err'"

report test_http "$tmp/run.err"
