#!/bin/bash
# What real Axis peers send and expect (issue 22), against the real daemon:
# - an upstream that sends bytes but never a frame is "undecodable" in
#   /status within a second, with one warning that says what was expected
#   and quotes the first bytes;
# - the C text server's frames ("0 Avatarname \0", the motion line,
#   " ||\r\n\0", three writes each) reach a strict line reader as clean
#   Axis lines with the take's exact values.
set -u
bin=${PNB_BINARY:?PNB_BINARY not set}
tmp=${PNB_TEST_TMP:-/tmp}/peers.$$
. "$(dirname "$0")/lib.sh"
need "'pnbridge run' is not available in $bin" "$bin" run --help
need "python3 not found" command -v python3
peers=$(dirname "$driver")/peers.py
take=$(cd "$(dirname "$0")/.." && pwd)/../shared/data/axis-neuron/goldnotch-take-120fps-nodisp.bvh
need "the shared take $take is missing" test -f "$take"

status_field() { # status_field HTTP_PORT KEY...: a value of /status, or nothing
    python3 -c '
import json, sys, urllib.request
d = json.load(urllib.request.urlopen("http://127.0.0.1:%s/status" % sys.argv[1], timeout=2))
for k in sys.argv[2:]:
    d = d[int(k)] if isinstance(d, list) else d[k]
print(d)' "$@" 2>/dev/null
}

# ---- bytes but no frame
read -r up http text < <(free_ports 3)
python3 "$peers" garbage-server "$up" 30 &
pids+=($!)
wait_port "$up"
t0=$(date +%s%N)
"$bin" run --upstream "127.0.0.1:$up" --listen "text:127.0.0.1:$text" --control off \
    --http "127.0.0.1:$http" --model none --log-level warn 2>"$tmp/garbage.err" &
run_pid=$!
pids+=($run_pid)
state=
for _ in $(seq 100); do
    state=$(status_field "$http" upstream state)
    [ "$state" = undecodable ] && break
    sleep 0.05
done
t1=$(date +%s%N)
check "the state is undecodable (was '$state')" test "$state" = undecodable
check "within a second of starting ($(((t1 - t0) / 1000000)) ms)" test $(((t1 - t0) / 1000000)) -lt 1500
check "one warning names the state" grep -q "warn upstream .* -> undecodable" "$tmp/garbage.err"
check "it says what was expected" grep -q "expected Axis BVH data" "$tmp/garbage.err"
check "it quotes the first bytes, escaped" \
    grep -qF '"HTTP/1.1 200 OK\r\nServer: x\0\x01\xfe\r\n\x01\x02' "$tmp/garbage.err"
problem=$(status_field "$http" upstream problem)
check "/status says why" grep -qF 'first bytes "HTTP/1.1' <<<"$problem"
kill -TERM "$run_pid"
wait "$run_pid"
check "the daemon exits 0" test $? -eq 0

# ---- NUL-separated text frames, forwarded clean
read -r up http text < <(free_ports 3)
python3 "$peers" nul-server "$up" 30 "$take" &
pids+=($!)
wait_port "$up"
"$bin" run --upstream "127.0.0.1:$up" --listen "text:127.0.0.1:$text" --control off \
    --http "127.0.0.1:$http" --model none --log-level info 2>"$tmp/nul.err" &
run_pid=$!
pids+=($run_pid)
wait_port "$text"
python3 "$peers" text-client "$text" "$take" 240 >"$tmp/client.out"
add_counts "$tmp/client.out"
check "the upstream is receiving" test "$(status_field "$http" upstream state)" = receiving
kill -TERM "$run_pid"
wait "$run_pid"
check "the daemon exits 0" test $? -eq 0

report test_peers "$tmp/nul.err"
