#!/bin/bash
# The live browser viewer end to end: `pnbridge play` streams a real Axis
# Neuron take as two avatars, `pnbridge run --http` serves the page and the
# WebSocket.  Checked: the page and its files, 404, bad upgrades (400 with
# the reason), a real WebSocket client (python3 stdlib: handshake, frames
# with 59 joints whose bone lengths stay fixed, at most 60 frames a second
# per avatar, ping/pong, the close handshake), an unmasked frame (1002),
# an oversize message (1009), garbage, abrupt disconnects, the 16-viewer
# limit (503), a slow reader that gets the newest frame instead of a
# backlog, a viewer that never answers pings (closed), the displacement +
# reference layout, and headless Chromium: a skeleton drawn on the canvas
# and the panel showing "receiving" and the stream's fps.
set -u
bin=${PNB_BINARY:?PNB_BINARY not set}
tmp=${PNB_TEST_TMP:-/tmp}/viewer.$$
. "$(dirname "$0")/lib.sh"
need "python3 not found" command -v python3
take=${PNB_SHARED_DATA:-../shared/data}/axis-neuron/goldnotch-take-120fps-nodisp.bvh
need "shared data not found ($take)" test -f "$take"

read -r up http http2 < <(free_ports 3)


"$bin" play --port "$up" --loop --avatar Alpha "$take" --multi "$take" --avatar Beta \
    2>"$tmp/play.err" &
play_pid=$!
pids+=($play_pid)
"$bin" run --upstream "127.0.0.1:$up" --listen off --control off --http "127.0.0.1:$http" \
    --log-level info 2>"$tmp/run.err" &
run_pid=$!
pids+=($run_pid)
# A second daemon with a short ping period, for the ping timeout alone.
PNB_WS_PING_MS=300 "$bin" run --upstream "127.0.0.1:$up" --listen off --control off \
    --http "127.0.0.1:$http2" --log-level info 2>"$tmp/run2.err" &
run2_pid=$!
pids+=($run2_pid)
check "the daemon serves HTTP" wait_port "$http"
check "the second daemon serves HTTP" wait_port "$http2"


# ---- 1. pages, errors, a real client, limits, slow readers -------------------
python3 "$driver" viewer "$http" >"$tmp/py1.out"
add_counts "$tmp/py1.out"

# ---- 2. a viewer that never answers pings is closed; one that does stays -----
python3 "$driver" viewer-ping "$http2" >"$tmp/py2.out"
add_counts "$tmp/py2.out"
check "the ping timeout is logged" grep -q "ws: .*no pong" "$tmp/run2.err"

# ---- 3. headless Chromium draws the skeleton and fills the panel -------------
chrome=""
for c in chromium chromium-browser google-chrome; do
    if command -v "$c" >/dev/null; then chrome=$c; break; fi
done
if [ -z "$chrome" ]; then
    echo "SKIP (part): chromium not found; the browser checks did not run"
    skipped_browser=1
else
    skipped_browser=0
    # One browser, driven over the DevTools protocol in real time: the
    # page is read until it has shown frames (at most 20 s), then captured.
    # (--virtual-time-budget ran the page's clock ahead of the WebSocket,
    # so a dump could come before the first frame did.)
    "$chrome" --headless --no-sandbox --disable-gpu --hide-scrollbars --no-first-run \
        --user-data-dir="$tmp/chrome" --window-size=1100,700 --remote-debugging-port=0 \
        "http://127.0.0.1:$http/" >"$tmp/chrome.log" 2>&1 &
    chrome_pid=$!
    pids+=($chrome_pid)
    python3 "$driver" viewer-browser "$tmp/chrome" "$http" "$tmp" >"$tmp/py3.out"
    add_counts "$tmp/py3.out"
    kill "$chrome_pid"
    wait "$chrome_pid" 2>/dev/null
fi

# ---- 4. the displacement + reference layout (354 + 6 values) -----------------
kill "$play_pid"
wait "$play_pid" 2>/dev/null
"$bin" play --port "$up" --loop --displacement on --reference --format binary "$take" \
    2>"$tmp/play2.err" &
pids+=($!)
python3 "$driver" viewer-layout "$http" >"$tmp/py4.out"
add_counts "$tmp/py4.out"

check "an unmasked frame is one log line" grep -q "ws: .*client frame not masked (1002)" "$tmp/run.err"
check "an oversize message is one log line" grep -q "ws: .*message too big (1009)" "$tmp/run.err"
check "an input flood is one log line" grep -q "ws: .*input over 65536 bytes/s (1008)" "$tmp/run.err"
check "the 17th viewer is logged" grep -q "viewer refused" "$tmp/run.err"
check "no crash, no sanitizer report" bash -c "! grep -qE 'AddressSanitizer|runtime error|Segmentation' '$tmp/run.err' '$tmp/run2.err'"

# A viewer connected when the bridge stops gets close 1001.
python3 "$driver" viewer-shutdown "$http" "$tmp/ws-ready" >"$tmp/py5.out" &
py5=$!
for _ in $(seq 100); do [ -e "$tmp/ws-ready" ] && break; sleep 0.05; done
for p in "$run_pid" "$run2_pid"; do
    kill -TERM "$p"
    wait "$p"
    check "daemon $p exits 0 on SIGTERM" test $? -eq 0
done
wait "$py5"
add_counts "$tmp/py5.out"
check "no handle left open" bash -c "! grep -q 'left open' '$tmp/run.err' '$tmp/run2.err'"

report test_viewer "$tmp/run.err" || exit 1
if [ "$skipped_browser" -eq 1 ]; then
    echo "SKIP: chromium not found; everything else passed"
    exit 77
fi
exit 0
