#!/bin/bash
# The operator's console (issue 19): the /api/ endpoints against the control
# channel's own replies, the HTTP guards (Host against DNS rebinding, Origin,
# bodies, the token off loopback with its growing delay on a wrong one,
# rate-limited refusal lines), then headless Chromium at 1024x768: a cue
# button and a hotkey each start a transition seen in /status and on a TCP
# client's stream within 100 ms of the click (both times on the wall clock:
# the page's performance.timeOrigin + the event's timeStamp, the client's
# time.time() at recv), the meter of an armed segment moving while Beta
# plays that kata, Space disarming and R recording.  The screenshot is left
# in $PNB_CONSOLE_SHOT when that is set (docs/console.png is one).
set -u
bin=${PNB_BINARY:?PNB_BINARY not set}
tmp=${PNB_TEST_TMP:-/tmp}/console.$$
. "$(dirname "$0")/lib.sh"
console=$(dirname "$driver")/console.py
src=${PNB_SOURCE_DIR:-$(dirname "$0")/..}
need "python3 not found" command -v python3
take=${PNB_SHARED_DATA:-../shared/data}/axis-neuron/goldnotch-take-120fps-nodisp.bvh
need "shared data not found ($take)" test -f "$take"
kata=$src/recordings/kata/men-uchi.bvh
need "the kata library not found ($kata)" test -f "$kata"

read -r up text ctl http off notok < <(free_ports 6)
token="console-$$-token"
mkdir -p "$tmp/rec"

# Alpha is a real take; Beta plays the men-uchi kata over and over.
"$bin" play --port "$up" --loop --avatar Alpha "$take" --multi "$kata" --avatar Beta \
    2>"$tmp/play.err" &
pids+=($!)
(cd "$src" && exec "$bin" run --upstream "127.0.0.1:$up" --listen "text:127.0.0.1:$text" \
    --control "127.0.0.1:$ctl" --http "127.0.0.1:$http" --http-allow-host studio.example \
    --record-dir "$tmp/rec" --log-level info 2>"$tmp/run.err") &
pids+=($!)
# Off loopback (every address), with and without a token.
(cd "$src" && exec "$bin" run --upstream "127.0.0.1:$up" --listen off --control off \
    --control-token "$token" --http "0.0.0.0:$off" --log-level info 2>"$tmp/off.err") &
pids+=($!)
(cd "$src" && exec "$bin" run --upstream "127.0.0.1:$up" --listen off --control off \
    --http "0.0.0.0:$notok" --log-level info 2>"$tmp/notok.err") &
pids+=($!)
for p in "$http" "$off" "$notok" "$text"; do check "port $p open" wait_port "$p"; done
check "off loopback is said at start" grep -q "not on loopback: the console's commands need" "$tmp/off.err"

python3 "$console" api "$http" "$ctl" "$off" "$token" "$notok" "$tmp/run.err" "$tmp/off.err" \
    >"$tmp/api.out"
add_counts "$tmp/api.out"

chrome=""
for c in chromium chromium-browser google-chrome; do
    if command -v "$c" >/dev/null; then chrome=$c; break; fi
done
if [ -z "$chrome" ]; then
    report test_console "$tmp/run.err" || exit 1
    echo "SKIP: chromium not found; the API checks passed"
    exit 77
fi
"$chrome" --headless --no-sandbox --disable-gpu --hide-scrollbars --no-first-run \
    --user-data-dir="$tmp/chrome" --window-size=1024,768 --remote-debugging-port=0 \
    "http://127.0.0.1:$http/" >"$tmp/chrome.log" 2>&1 &
chrome_pid=$!
pids+=($chrome_pid)
python3 "$console" browser "$tmp/chrome" "$http" "$text" "$up" "$tmp" >"$tmp/browser.out"
add_counts "$tmp/browser.out"
kill "$chrome_pid"
wait "$chrome_pid" 2>/dev/null
if [ "$(cat "$tmp/recorded" 2>/dev/null)" = 1 ]; then
    check "the recording is in record_dir" test -s "$tmp/rec/console-take.bvh"
fi
if [ -n "${PNB_CONSOLE_SHOT:-}" ] && [ -f "$tmp/console.png" ]; then
    cp "$tmp/console.png" "$PNB_CONSOLE_SHOT"
fi
check "no crash, no sanitizer report" bash -c "! grep -qE 'AddressSanitizer|runtime error|Segmentation' '$tmp/run.err' '$tmp/off.err'"
report test_console "$tmp/run.err"
