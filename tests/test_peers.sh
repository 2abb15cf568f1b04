#!/bin/bash
# What real Axis peers send and expect (issue 22), against the real daemon:
# - an upstream that sends bytes but never a frame is "undecodable" in
#   /status within a second, with one warning that says what was expected
#   and quotes the first bytes;
# - the C text server's frames ("0 Avatarname \0", the motion line,
#   " ||\r\n\0", three writes each) reach a strict line reader as clean
#   Axis lines with the take's exact values;
# - `pnbridge record` against the garbage warns as it runs and names it at the end;
# - a word IDX and NaN values are reported; upstream.fps counts ticks;
# - a client that reads one frame per recv(1480) gets whole frames from
#   play --multi and through the bridge;
# - UDP in, a frame per datagram and in two (1024 bytes and the rest), and
#   UDP out to a text and a binary destination, each datagram one frame.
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

# serve_and_run NAME SERVER ARGS...: on three new ports up, http and text,
# the peers.py server SERVER on up (ARGS after the port), and the bridge
# reading it (run_pid) with a text listener, its log in $tmp/NAME.err.
serve_and_run() {
    local name=$1 server=$2
    shift 2
    read -r up http text < <(free_ports 3)
    python3 "$peers" "$server" "$up" "$@" &
    pids+=($!)
    wait_port "$up"
    "$bin" run --upstream "127.0.0.1:$up" --listen "text:127.0.0.1:$text" --control off \
        --http "127.0.0.1:$http" --model none --log-level info 2>"$tmp/$name.err" &
    run_pid=$!
    pids+=($run_pid)
}

# ---- bytes but no frame
serve_and_run garbage garbage-server 30
state=
for _ in $(seq 100); do
    state=$(status_field "$http" upstream state)
    [ "$state" = undecodable ] && break
    sleep 0.05
done
check "the state is undecodable (was '$state')" test "$state" = undecodable
# From the log's own stamps: connecting (the bytes follow at once) to the
# warning.
ms=$(python3 -c '
import datetime, sys
def at(needle):
    for l in open(sys.argv[1]):
        if needle in l:
            return datetime.datetime.strptime(l.split()[0], "%Y-%m-%dT%H:%M:%S.%fZ")
print(int((at("-> undecodable") - at("-> connecting")).total_seconds() * 1000))' \
    "$tmp/garbage.err" 2>/dev/null)
check "the warning came within a second (${ms:-no stamps} ms)" test "${ms:-9999}" -lt 1000
check "one warning names the state" grep -q "warn upstream .* -> undecodable" "$tmp/garbage.err"
check "it says what was expected" grep -q "expected Axis BVH data" "$tmp/garbage.err"
check "it quotes the first bytes, escaped" \
    grep -qF '"HTTP/1.1 200 OK\r\nServer: x\0\x01\xfe\r\n\x01\x02' "$tmp/garbage.err"
problem=$(status_field "$http" upstream problem)
check "/status says why" grep -qF 'first bytes "HTTP/1.1' <<<"$problem"
kill -TERM "$run_pid"
wait "$run_pid"
check "the daemon exits 0" test $? -eq 0

# The same for record: a warning while it runs, and the reason at the end.
"$bin" record --upstream "127.0.0.1:$up" -o "$tmp/garbage.bvh" 2>"$tmp/record.err" &
rec_pid=$!
pids+=($rec_pid)
sleep 1.5
kill -TERM "$rec_pid"
wait "$rec_pid"
check "record exits 1 without a frame" test $? -eq 1
check "record warns while it runs" \
    bash -c "grep -v 'not written' '$tmp/record.err' | grep -qF 'is undecodable: '"
check "record's last word quotes the bytes" \
    grep -qF 'first bytes "HTTP/1.1 200 OK\r\n' "$tmp/record.err"
check "record no longer says no frames arrived" bash -c "! grep -q 'no frames arrived' '$tmp/record.err'"
check "no file is written" test ! -e "$tmp/garbage.bvh"

# ---- NUL-separated text frames, forwarded clean
serve_and_run nul nul-server 30 "$take"
wait_port "$text"
python3 "$peers" text-client "$text" "$take" 240 >"$tmp/client.out"
add_counts "$tmp/client.out"
check "the upstream is receiving" test "$(status_field "$http" upstream state)" = receiving
kill -TERM "$run_pid"
wait "$run_pid"
check "the daemon exits 0" test $? -eq 0

# ---- a word IDX and NaN values; two avatars from play --multi
serve_and_run mock mock-server 30 "$take"
for _ in $(seq 100); do
    [ "$(status_field "$http" upstream state)" = receiving ] && break
    sleep 0.05
done
sleep 1.2
check "/status gives the word IDX" test "$(status_field "$http" avatars 0 id)" = mock_ID
check "/status counts the NaN frames" test "$(status_field "$http" upstream invalid_frames)" -gt 0
metric=$(python3 -c '
import sys, urllib.request
for l in urllib.request.urlopen("http://127.0.0.1:%s/metrics" % sys.argv[1]).read().decode().splitlines():
    if l.startswith("pnb_invalid_frames_total "): print(int(l.split()[1]))' "$http")
check "/metrics counts them (${metric:-none})" test "${metric:-0}" -gt 0
fps=$(status_field "$http" upstream fps)
check "the mock's rate is 9 in 10 of 120 fps ($fps)" python3 -c "assert 90 <= $fps <= 115"
kill -TERM "$run_pid"
wait "$run_pid"

read -r up http bin_port < <(free_ports 3)
"$bin" play --port "$up" --format binary --loop --avatar A --avatar B --multi "$take" "$take" \
    2>"$tmp/play.err" &
pids+=($!)
wait_port "$up"
# A client that takes each recv(1480) for one frame: two avatars' frames
# of 784 bytes would not fit one, and must not come glued.  A few may under
# a loaded machine (the reader wakes late), hence 90%; the old code glued
# every tick (3% whole).
python3 "$peers" recv-client "$up" 480 0.9 >"$tmp/recv-play.out"
add_counts "$tmp/recv-play.out"
"$bin" run --upstream "127.0.0.1:$up" --listen "binary:127.0.0.1:$bin_port" --control off \
    --http "127.0.0.1:$http" --model none 2>"$tmp/multi.err" &
run_pid=$!
pids+=($run_pid)
wait_port "$bin_port"
python3 "$peers" recv-client "$bin_port" 480 0.9 >"$tmp/recv-run.out"
add_counts "$tmp/recv-run.out"
fps=$(status_field "$http" upstream fps)
check "upstream.fps counts ticks, not frames of both avatars ($fps)" \
    python3 -c "assert 105 <= $fps <= 125"
a=$(status_field "$http" upstream avatar_fps A)
b=$(status_field "$http" upstream avatar_fps B)
check "each avatar's rate is beside it ($a, $b)" \
    python3 -c "assert 105 <= $a <= 125 and 105 <= $b <= 125"
kill -TERM "$run_pid"
wait "$run_pid"

# ---- UDP in (a frame per datagram, and in two) and UDP out
for split in 0 1; do
    read -r up text r1 r2 < <(free_ports 4)
    rm -f "$tmp/r1.ready" "$tmp/r2.ready"
    python3 "$peers" udp-recv "$r1" "$take" text 120 "$tmp/r1.ready" >"$tmp/r1.out" 2>&1 &
    r1_pid=$!
    python3 "$peers" udp-recv "$r2" "$take" binary 120 "$tmp/r2.ready" >"$tmp/r2.out" 2>&1 &
    r2_pid=$!
    pids+=($r1_pid $r2_pid)
    "$bin" run --upstream "udp://127.0.0.1:$up" --listen "text:127.0.0.1:$text" --control off \
        --http off --model none --send "udp:127.0.0.1:$r1" --send "udp:127.0.0.1:$r2:binary" \
        --log-level info 2>"$tmp/udp$split.err" &
    run_pid=$!
    pids+=($run_pid)
    wait_port "$text"
    for _ in $(seq 100); do [ -e "$tmp/r1.ready" ] && [ -e "$tmp/r2.ready" ] && break; sleep 0.05; done
    python3 "$peers" udp-send "$up" "$take" 4 "$split" &
    pids+=($!)
    python3 "$peers" text-client "$text" "$take" 240 >"$tmp/udp-client.out"
    add_counts "$tmp/udp-client.out"
    wait "$r1_pid"
    add_counts "$tmp/r1.out"
    wait "$r2_pid"
    add_counts "$tmp/r2.out"
    kill -TERM "$run_pid"
    wait "$run_pid"
    check "the daemon exits 0 (udp, split $split)" test $? -eq 0
done

report test_peers "$tmp/nul.err"
