#!/bin/bash
# Disk full while recording, through the bridge (issue 9).  A 512 KiB tmpfs
# is the daemon's --record-dir; `pnbridge play` streams the shipped
# recordings/performance.bvh at 120 fps into `pnbridge run --model none`
# (the relay alone), and a recording started over the control channel
# fills the disk in some 7 s.  Checked:
# - the daemon logs exactly one error line for it, naming ENOSPC;
# - the recording ends: /status (HTTP) and the control channel's status
#   show none, and `record stop` says "not recording";
# - a downstream client connected before it all keeps its connection and
#   keeps getting frames at the stream's rate after the disk filled;
# - the partial file reads strictly (src/splice/recorder.h promises truncation to
#   the last complete frame and a patched count on a write error), with
#   the frame count the error line gave, and also with --lenient;
# - a new recording on the full disk is refused with the reason and
#   leaves no file; once space is freed, recording works again;
# - SIGTERM still ends the daemon with 0 and no handle left open.
# Needs root (mount); exits 77 (skipped) when tmpfs cannot be mounted.
set -u
bin=${PNB_BINARY:?PNB_BINARY not set}
src=${PNB_SOURCE_DIR:-$(cd "$(dirname "$0")/.." && pwd)}
perf=$src/recordings/performance.bvh
tmp=${PNB_TEST_TMP:-/tmp}/diskfull.$$
mnt=$tmp/rec
. "$(dirname "$0")/lib.sh"
need "python3 not found" command -v python3
need "$perf not found" test -f "$perf"
mkdir -p "$mnt"
mounted=0
cleanup_extra() {
    if [ "$mounted" = 1 ]; then
        umount "$mnt" 2>/dev/null || umount -l "$mnt" 2>/dev/null ||
            echo "warning: could not unmount $mnt" >&2
    fi
}
if [ "$(id -u)" != 0 ]; then
    echo "SKIP: mounting a tmpfs needs root (uid $(id -u))"
    exit 77
fi
if ! out=$(mount -t tmpfs -o size=512k,mode=0755 tmpfs "$mnt" 2>&1); then
    echo "SKIP: cannot mount a tmpfs on $mnt: $out"
    exit 77
fi
mounted=1


read -r up down ctl http < <(free_ports 4)

"$bin" play --port "$up" --loop "$perf" 2>"$tmp/play.err" &
pids+=($!)
"$bin" run --upstream "127.0.0.1:$up" --listen "text:127.0.0.1:$down" \
    --control "127.0.0.1:$ctl" --http "127.0.0.1:$http" --record-dir "$mnt" \
    --log-level info --model none 2>"$tmp/run.err" &
run_pid=$!
pids+=($run_pid)

python3 "$driver" diskfull "$down" "$ctl" "$http" "$mnt" "$tmp/run.err" >"$tmp/py.out"
check "the disk-full checks ran" test -s "$tmp/py.out"
add_counts "$tmp/py.out"

# The partial file: strictly readable, with the frames the log gave.
said=$(cat "$tmp/frames.txt" 2>/dev/null || echo -1)
check "the partial take reads strictly" "$bin" info --json "$mnt/take.bvh" >"$tmp/info.json"
frames=$(python3 "$driver" json "$tmp/info.json" frames 2>/dev/null)
check "it holds the $said frames the log gave (info: ${frames:-none})" \
    test -n "$frames" -a "$frames" = "$said" -a "$said" -gt 0
check "and reads leniently" "$bin" info --lenient "$mnt/take.bvh" >/dev/null

# Space back: recording works again, in the same daemon.
rm -f "$mnt/take.bvh" "$mnt/take.json"
python3 "$driver" record-again "$ctl" >"$tmp/py2.out"
check "recording works again once space is freed: $(cat "$tmp/py2.out")" \
    test "$(cat "$tmp/py2.out")" = ok
check "the new take reads strictly" "$bin" info "$mnt/take3.bvh" >/dev/null

kill -TERM "$run_pid"
wait "$run_pid"
check "the daemon exits 0 on SIGTERM" test $? -eq 0
check "no handle left open" bash -c "! grep -q 'left open' '$tmp/run.err'"

report test_bridge_diskfull "$tmp/run.err"
