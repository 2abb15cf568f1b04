#!/bin/bash
# Who may get in (issue 23, items 3, 8 and 10), against `pnbridge run`
# relaying `pnbridge play --loop` (relay only, --model none), with a text
# client checking every frame against the take all along:
# - lock-out: 40 idle and 20 dripping control connections, from the
#   operator's address and another; the operator authenticates within 1 s
#   each time, and a dripping connection is closed at the deadline;
# - slowloris: 200 sockets sending a request head a byte a second; 60
#   requests made meanwhile are all served;
# - guessing: wrong tokens from 16 parallel connections are slowed to a
#   few a second, the operator gets in meanwhile from another address, and
#   the log has a line with a count instead of one per guess;
# - the token from a file (--control-token-file), so it is not in `ps`; a
#   file others may read is warned about;
# - descriptors: under `ulimit -n 320` the soft limit is what there is,
#   the daemon warns that its caps need more, refuses clients past its
#   budget (counted in /metrics) and still answers control and HTTP.
# Both daemons end with 0 on SIGTERM.
set -u
bin=${PNB_BINARY:?PNB_BINARY not set}
src=${PNB_SOURCE_DIR:-$(cd "$(dirname "$0")/.." && pwd)}
perf=$src/recordings/performance.bvh
tmp=${PNB_TEST_TMP:-/tmp}/admission.$$
. "$(dirname "$0")/lib.sh"
need "python3 not found" command -v python3
need "$perf not found" test -f "$perf"
need "127.0.0.2 cannot be bound" python3 -c \
    'import socket; socket.socket().bind(("127.0.0.2", 0))'

token=adm-$$-$RANDOM$RANDOM
printf '%s\n' "$token" >"$tmp/token"
chmod 600 "$tmp/token"
cp "$tmp/token" "$tmp/token.shared"
chmod 644 "$tmp/token.shared"

"$bin" run --control-token-file "$tmp/token.shared" --print-config \
    >"$tmp/shared.json" 2>"$tmp/shared.err"
check "a token file others may read is warned about" grep -q "readable by others" "$tmp/shared.err"
check "the token file is in the configuration" grep -q '"control_token_file"' "$tmp/shared.json"
check "the token is not" bash -c "! grep -q '$token' '$tmp/shared.json'"
"$bin" run --control-token-file "$tmp/missing" --print-config >/dev/null 2>"$tmp/missing.err"
check "a missing token file is one error line" test "$(grep -c . "$tmp/missing.err")" -ge 1
check "naming the file" grep -q "control_token_file: cannot open $tmp/missing" "$tmp/missing.err"

read -r up down ctl http < <(free_ports 4)
"$bin" play --port "$up" --loop "$perf" 2>"$tmp/play.err" &
pids+=($!)
"$bin" run --upstream "127.0.0.1:$up" --listen "text:127.0.0.1:$down" \
    --control "127.0.0.1:$ctl" --http "127.0.0.1:$http" --control-token-file "$tmp/token" \
    --log-level info --model none 2>"$tmp/run.err" &
run=$!
pids+=($run)
wait_port "$ctl"
check "no warning for a private token file" bash -c "! grep -q 'readable by others' '$tmp/run.err'"
check "the token is not on the command line" bash -c "! tr '\\0' ' ' </proc/$run/cmdline | grep -q '$token'"

python3 "$driver" admission "$down" "$ctl" "$http" "$token" "$perf" "$tmp/run.err" \
    >"$tmp/adm.out" 2>"$tmp/adm.err"
cat "$tmp/adm.err" >&2
check "the admission checks ran" test -s "$tmp/adm.out"
add_counts "$tmp/adm.out"

# The second daemon's ports are picked now, not with the first's: the
# admission checks open hundreds of client sockets, whose ephemeral ports
# could take one of them in between.
read -r up2 down2 ctl2 http2 < <(free_ports 4)
"$bin" play --port "$up2" --loop "$perf" 2>"$tmp/play2.err" &
pids+=($!)
(ulimit -n 320 && exec "$bin" run --upstream "127.0.0.1:$up2" \
    --listen "text:127.0.0.1:$down2" --control "127.0.0.1:$ctl2" --http "127.0.0.1:$http2" \
    --control-token-file "$tmp/token" --log-level info --model none) 2>"$tmp/run2.err" &
run2=$!
pids+=($run2)
wait_port "$ctl2"
check "the daemon warns that its caps need more descriptors" \
    grep -q "file descriptors: the limit is 320" "$tmp/run2.err"
python3 "$driver" fd-limit "$down2" "$ctl2" "$http2" "$token" 400 >"$tmp/fd.out" 2>"$tmp/fd.err"
cat "$tmp/fd.err" >&2
check "the descriptor checks ran" test -s "$tmp/fd.out"
add_counts "$tmp/fd.out"
refusals=$(grep -c "refused .* file descriptors kept" "$tmp/run2.err")
check "refusals are logged with a count, not each ($refusals lines)" test "$refusals" -ge 1 -a "$refusals" -le 3

for p in "$run" "$run2"; do
    kill -TERM "$p" 2>/dev/null
    wait "$p"
    check "daemon $p exits 0 on SIGTERM" test $? -eq 0
done
check "no handle left open" bash -c "! grep -q 'left open' '$tmp/run.err' '$tmp/run2.err'"
report test_bridge_admission "$tmp/run.err"
