#!/bin/bash
# pnbridge play: option errors exit 2 naming their reason, with the usage on
# stderr; files that cannot be played exit 1 with one line.  The streaming
# itself is checked by test_play (C clients over loopback).
set -u
bin=${PNB_BINARY:?PNB_BINARY not set}
tmp=${PNB_TEST_TMP:-/tmp}/play_sh.$$
. "$(dirname "$0")/lib.sh"

expect() { # expect CODE DESCRIPTION PATTERN -- command...
    local want=$1 what=$2 pattern=$3
    shift 4
    timeout 20 "$@" >"$tmp/out" 2>"$tmp/err" </dev/null
    local got=$?
    if [ "$got" -ne "$want" ]; then
        fail=$((fail + 1))
        echo "FAIL: $what: exit $got, expected $want: $*" >&2
        head -5 "$tmp/err" >&2
        return
    fi
    if [ -n "$pattern" ] && ! grep -q -- "$pattern" "$tmp/err"; then
        fail=$((fail + 1))
        echo "FAIL: $what: stderr lacks '$pattern':" >&2
        head -5 "$tmp/err" >&2
        return
    fi
    if [ "$want" -eq 2 ] && ! grep -q "^Usage: pnbridge play" "$tmp/err"; then
        fail=$((fail + 1))
        echo "FAIL: $what: no usage on stderr" >&2
        return
    fi
    if [ "$want" -eq 1 ] && [ "$(wc -l <"$tmp/err")" -ne 1 ]; then
        fail=$((fail + 1))
        echo "FAIL: $what: failure is not one line:" >&2
        cat "$tmp/err" >&2
        return
    fi
    pass=$((pass + 1))
}

good="$tmp/none.bvh" # options are checked before the file is read

expect 0 "--help" "" -- "$bin" play --help
grep -q "^Usage: pnbridge play" "$tmp/out" && pass=$((pass + 1)) || {
    fail=$((fail + 1)); echo "FAIL: --help not on stdout" >&2; }
expect 2 "unknown option" "unknown or incomplete option '--bogus'" -- "$bin" play --bogus "$good"
expect 2 "missing argument" "unknown or incomplete option '--port'" -- "$bin" play "$good" --port
expect 2 "--format bogus" "--format must be text, binary or binary-old, not 'bogus'" -- \
    "$bin" play --format bogus "$good"
expect 2 "--speed 0" "--speed must be 0.01 to 100, not '0'" -- "$bin" play --speed 0 "$good"
expect 2 "--speed 101" "--speed must be 0.01 to 100" -- "$bin" play --speed 101 "$good"
expect 2 "--speed x" "--speed must be 0.01 to 100, not '2x'" -- "$bin" play --speed 2x "$good"
expect 2 "--port 70000" "--port must be 0 to 65535, not '70000'" -- \
    "$bin" play --port 70000 "$good"
expect 2 "--port -1" "--port must be 0 to 65535" -- "$bin" play --port -1 "$good"
expect 2 "--displacement maybe" "--displacement must be auto, on or off, not 'maybe'" -- \
    "$bin" play --displacement maybe "$good"
expect 2 "--index -1" "--index must be" -- "$bin" play --index -1 "$good"
expect 2 "--avatar with a space" "--avatar must be 1 to 31 bytes" -- \
    "$bin" play --avatar "Avatar 00" "$good"
expect 2 "--avatar too long" "--avatar must be 1 to 31 bytes" -- \
    "$bin" play --avatar "$(printf 'A%.0s' $(seq 32))" "$good"
expect 2 "--avatar with a leading |" "--avatar must be 1 to 31 bytes" -- \
    "$bin" play --avatar "|x" "$good"
expect 2 "--decimals 10" "--decimals must be 0 to 9" -- "$bin" play --decimals 10 "$good"
expect 2 "--timer bogus" "--timer must be auto, timerfd or uv" -- \
    "$bin" play --timer bogus "$good"
expect 2 "--rate 0" "--rate must be" -- "$bin" play --rate 0 "$good"
expect 2 "no FILE" "missing FILE.bvh" -- "$bin" play
expect 2 "two FILEs" "expected one FILE.bvh" -- "$bin" play "$good" "$good"
expect 2 "more names than files" "2 --avatar names for 1 files" -- \
    "$bin" play --avatar A --avatar B "$good"
expect 2 "--raw with a FILE" "--raw takes no FILE.bvh" -- "$bin" play --raw x.bin "$good"
expect 2 "--raw with --format" "--raw replays bytes as they are" -- \
    "$bin" play --raw x.bin --format binary

# Files that cannot be played: exit 1, one line naming the problem.
expect 1 "missing file" "none.bvh" -- "$bin" play --port 0 "$tmp/none.bvh"
cat >"$tmp/twojoint.bvh" <<'EOF'
HIERARCHY
ROOT Hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT Chest
  {
    OFFSET 0 10 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    End Site
    {
      OFFSET 0 10 0
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.0083333
0 90 0 0 0 0 0 0 0
0 90 0 0 0 0 0 0 0
EOF
expect 1 "non-PN file" "not a Perception Neuron wire layout" -- \
    "$bin" play --port 0 "$tmp/twojoint.bvh"
expect 1 "--multi non-PN file" "not a Perception Neuron wire layout" -- \
    "$bin" play --port 0 --multi "$tmp/twojoint.bvh" "$tmp/twojoint.bvh"
printf 'garbage' >"$tmp/bad.bin"
expect 1 "--raw not a capture" "not a raw capture" -- "$bin" play --port 0 --raw "$tmp/bad.bin"
expect 1 "--raw missing" "none.bin" -- "$bin" play --port 0 --raw "$tmp/none.bin"

data=${PNB_SHARED_DATA:-../shared/data}/axis-neuron
if [ -d "$data" ]; then
    expect 1 "--multi at different rates" "must have the same rate" -- "$bin" play --port 0 \
        --multi "$data/cyx69-take-60fps-disp.bvh" "$data/goldnotch-take-120fps-nodisp.bvh"
    expect 1 "Frame Time 0" "no rate to play at (give --rate FPS)" -- \
        "$bin" play --port 0 "$data/cyx69-tpose-disp.bvh"
    # The startup line, on the real takes played fast to their end.
    expect 0 "goldnotch take" "" -- "$bin" play --port 0 --speed 100 \
        "$data/goldnotch-take-120fps-nodisp.bvh"
    grep -Eq "^play: serving .*goldnotch-take-120fps-nodisp.bvh \(2156 frames, 120 fps, text, 180 values, speed 100\) on 127\.0\.0\.1:[0-9]+$" \
        "$tmp/err" && pass=$((pass + 1)) || { fail=$((fail + 1));
        echo "FAIL: goldnotch startup line:" >&2; cat "$tmp/err" >&2; }
    expect 0 "cyx69 take, displacement off" "" -- "$bin" play --port 0 --speed 100 \
        --displacement off --format binary "$data/cyx69-take-60fps-disp.bvh"
    grep -Eq "\(209 frames, 60 fps, binary, 180 values, speed 100\)" "$tmp/err" &&
        pass=$((pass + 1)) || { fail=$((fail + 1)); echo "FAIL: cyx69 line:" >&2;
        cat "$tmp/err" >&2; }
    expect 1 "--bind not an address" "cannot listen on 999.1.1.1:0: not an IP address" -- \
        "$bin" play --bind 999.1.1.1 --port 0 "$data/goldnotch-take-120fps-nodisp.bvh"
    expect 0 "T-pose with --rate" "(1 frames, 30 fps, text, 360 values)" -- \
        "$bin" play --port 0 --rate 30 --reference "$data/cyx69-tpose-disp.bvh"
else
    echo "SKIP: shared data not found; real takes not checked"
fi

report test_play_cli
