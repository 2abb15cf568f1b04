#!/bin/bash
# What a hostile neighbour on the bridge's machine can do to `pnbridge run`
# without network access to it (issue 23, items 2 and 4).  `pnbridge play`
# streams recordings/performance.bvh at 120 fps into two daemons (relay
# only, --model none), each with a text client read all along:
# - signals: SIGHUP, SIGUSR1 and SIGUSR2 leave the daemon running, its
#   client receiving and its recording going; each is logged (SIGUSR1 as a
#   status line) and the take finishes with its frames;
# - a record folder with planted names: a link to a folder outside, a link
#   under the sidecar's temporary name, a linked .bvh with force, and a FIFO
#   under the temporary name.  Each is refused, nothing outside is written,
#   and the FIFO stalls neither the stream nor the control channel;
# - a file-size limit (ulimit -f, the second daemon): the recording that
#   meets it ends with an error (EFBIG, SIGXFSZ ignored), its sidecar says
#   so, and the daemon and its client go on.
# Both daemons end with 0 on SIGTERM.
set -u
bin=${PNB_BINARY:?PNB_BINARY not set}
src=${PNB_SOURCE_DIR:-$(cd "$(dirname "$0")/.." && pwd)}
perf=$src/recordings/performance.bvh
tmp=${PNB_TEST_TMP:-/tmp}/hostile.$$
. "$(dirname "$0")/lib.sh"
need "python3 not found" command -v python3
need "$perf not found" test -f "$perf"
rec=$tmp/rec out=$tmp/outside rec2=$tmp/rec2
mkdir -p "$rec" "$out" "$rec2"
echo keep >"$out/target"
ln -s "$out" "$rec/linkdir"
ln -s "$out/target" "$rec/link.bvh"
ln -s "$out/target2" "$rec/x.json.tmp"
mkfifo "$rec/f.json.tmp"

read -r up1 down1 ctl1 http1 up2 down2 ctl2 http2 < <(free_ports 8)
"$bin" play --port "$up1" --loop "$perf" 2>"$tmp/play1.err" &
pids+=($!)
"$bin" play --port "$up2" --loop "$perf" 2>"$tmp/play2.err" &
pids+=($!)
"$bin" run --upstream "127.0.0.1:$up1" --listen "text:127.0.0.1:$down1" \
    --control "127.0.0.1:$ctl1" --http "127.0.0.1:$http1" --record-dir "$rec" \
    --log-level info --model none \
    2>"$tmp/run1.err" &
run1=$!
pids+=($run1)
# 400 KiB: a recording of some 650 bytes a frame at 120 fps meets it in ~5 s.
(ulimit -f 400 && exec "$bin" run --upstream "127.0.0.1:$up2" \
    --listen "text:127.0.0.1:$down2" --control "127.0.0.1:$ctl2" \
    --http "127.0.0.1:$http2" --record-dir "$rec2" \
    --log-level info --model none) 2>"$tmp/run2.err" &
run2=$!
pids+=($run2)

python3 "$driver" filesize "$down2" "$ctl2" "$run2" "$rec2" "$tmp/run2.err" >"$tmp/fs.out" &
fs=$!
python3 "$driver" signals "$down1" "$ctl1" "$run1" "$rec" "$tmp/run1.err" >"$tmp/sig.out"
check "the signal checks ran" test -s "$tmp/sig.out"
add_counts "$tmp/sig.out"
python3 "$driver" recdir "$down1" "$ctl1" "$rec" "$out" >"$tmp/recdir.out"
check "the record-folder checks ran" test -s "$tmp/recdir.out"
add_counts "$tmp/recdir.out"
wait "$fs"
check "the file-size checks ran" test -s "$tmp/fs.out"
add_counts "$tmp/fs.out"

for p in "$run1" "$run2"; do
    kill -TERM "$p" 2>/dev/null
    wait "$p"
    check "daemon $p exits 0 on SIGTERM" test $? -eq 0
done
check "no handle left open" bash -c "! grep -q 'left open' '$tmp/run1.err' '$tmp/run2.err'"
report test_bridge_hostile "$tmp/run1.err"
