#!/bin/bash
# The control channel end to end, against the real daemon (`pnbridge run`)
# on free loopback ports: status, clients, bad JSON (the connection stays),
# an unknown command, the reserved commands, record paths refused, a line
# over 64 KiB (closed), several lines per read and a line cut across reads,
# the idle timeout, the 16-connection limit, a client that never reads its
# replies, the token (required first, wrong closes, right works, never
# echoed), and, with the shared data, a recording checked with `info`.
set -u
bin=${PNB_BINARY:?PNB_BINARY not set}
tmp=${PNB_TEST_TMP:-/tmp}/control.$$
. "$(dirname "$0")/lib.sh"
need "'pnbridge run' is not available in $bin" "$bin" run --help
need "python3 not found" command -v python3
mkdir -p "$tmp/rec"

# Free ports, all held at once so that they differ.
read -r up down ctl ctl2 < <(free_ports 4)


take=${PNB_SHARED_DATA:-../shared/data}/axis-neuron/goldnotch-take-120fps-nodisp.bvh
have_up=0
if [ -f "$take" ]; then
    "$bin" play --port "$up" --loop "$take" 2>"$tmp/play.err" &
    pids+=($!)
    have_up=1
else
    echo "SKIP (part): shared data not found; recording not checked"
fi

# The idle timeout is shortened for the test (PNB_CONTROL_IDLE_MS).
PNB_CONTROL_IDLE_MS=3000 "$bin" run --upstream "127.0.0.1:$up" --listen "text:127.0.0.1:$down" \
    --control "127.0.0.1:$ctl" --http off --record-dir "$tmp/rec" --log-level info \
    --model none 2>"$tmp/run.err" &
run_pid=$!
pids+=($run_pid)
check "the daemon listens on the control port" wait_port "$ctl"


python3 "$driver" control "$ctl" "$have_up" "$tmp/rec" >"$tmp/py1.out"
check "control checks ran" test -s "$tmp/py1.out"
add_counts "$tmp/py1.out"
check "the slow reader is logged" grep -q "does not read its replies" "$tmp/run.err"
check "the refusal is logged" grep -q "refused" "$tmp/run.err"

if [ "$have_up" = 1 ]; then
    check "the recording is a BVH that info reads" "$bin" info --json "$tmp/rec/take1.bvh" \
        >"$tmp/info.json"
    frames=$(python3 "$driver" json "$tmp/info.json" frames 2>/dev/null)
    said=$(cat "$tmp/rec/frames.txt" 2>/dev/null)
    check "the file holds the frames the stop reply gave ($frames vs $said)" \
        test -n "$frames" -a "$frames" = "$said"
fi

# The token: required first, checked in constant time, never echoed.
# This daemon also gets a corrupt model: it must still serve, as a plain
# relay, and say why in /status and once in its log.
token="t0k3n-$$-secret"
head -c 5000 /dev/urandom >"$tmp/bad.pnm"
"$bin" run --upstream "127.0.0.1:$up" --listen off --control "127.0.0.1:$ctl2" --http off \
    --control-token "$token" --record-dir "$tmp/rec" --log-level debug --model "$tmp/bad.pnm" \
    2>"$tmp/run2.err" &
run2=$!
pids+=($run2)
check "the second daemon listens" wait_port "$ctl2"
python3 "$driver" control-token "$ctl2" "$token" >"$tmp/py2.out"
check "token checks ran" test -s "$tmp/py2.out"
add_counts "$tmp/py2.out"
check "the corrupt model is logged once" [ "$(grep -c 'splice off, passthrough only' "$tmp/run2.err")" -eq 1 ]
check "the log never holds the token" bash -c "! grep -q -- '$token' '$tmp/run2.err'"

# A clean stop: SIGTERM, exit 0, nothing left open.
kill -TERM "$run_pid" "$run2"
wait "$run_pid"
check "the daemon exits 0 on SIGTERM" test $? -eq 0
wait "$run2"
check "the token daemon exits 0 on SIGTERM" test $? -eq 0
check "no handle left open" bash -c "! grep -q 'left open' '$tmp/run.err' '$tmp/run2.err'"

report test_control "$tmp/run.err"
