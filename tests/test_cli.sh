#!/bin/bash
# Command-line behaviour common to every command: --help, --version, usage
# errors exit 2 with the usage on stderr, failures exit 1 with one line.
set -u
bin=${PNB_BINARY:?PNB_BINARY not set}
tmp=${PNB_TEST_TMP:-/tmp}/cli.$$
. "$(dirname "$0")/lib.sh"

expect 0 "--help" -- "$bin" --help
check "--help lists info" grep -q "info" "$tmp/out"
expect 0 "--version" -- "$bin" --version
check "--version prints a version" grep -Eq '^pnbridge [0-9]+\.[0-9]+' "$tmp/out"
expect 2 "no command" -- "$bin"
check "no command prints usage on stderr" grep -q "Usage:" "$tmp/err"
expect 2 "unknown command" -- "$bin" frobnicate
check "unknown command names it" grep -q "frobnicate" "$tmp/err"
check "unknown command prints usage" grep -q "Usage:" "$tmp/err"

# Every listed command answers --help on stdout and rejects a bogus option.
commands=$("$bin" --help | awk '/^Commands:/{on=1; next} on && /^  [a-z]/{print $1}')
check "commands are listed" test -n "$commands"
for c in $commands; do
    expect 0 "$c --help" -- "$bin" "$c" --help
    check "$c --help prints its usage" grep -q "Usage: pnbridge $c" "$tmp/out"
    expect 2 "$c bogus option" -- "$bin" "$c" --no-such-option
    check "$c bogus option prints usage on stderr" grep -q "Usage:" "$tmp/err"
done

# info: failures are one line on stderr and exit 1.
expect 1 "info missing file" -- "$bin" info "$tmp/none.bvh"
check "info missing file is one line" test "$(wc -l <"$tmp/err")" -eq 1
check "info missing file names it" grep -q "none.bvh" "$tmp/err"
printf 'HIERARCHY\nROOT Hips\n{\n  OFFSET 0 0\n' >"$tmp/bad.bvh"
expect 1 "info malformed file" -- "$bin" info "$tmp/bad.bvh"
check "malformed file: one FILE:LINE:COLUMN line" grep -Eq "bad.bvh:[0-9]+:[0-9]+: " "$tmp/err"
check "malformed file is one line" test "$(wc -l <"$tmp/err")" -eq 1
expect 2 "info without FILE" -- "$bin" info
expect 2 "info unknown skeleton" -- "$bin" info --skeleton bob
expect 0 "info --skeleton pn" -- "$bin" info --skeleton pn
check "pn has 59 joints" grep -q "59 joints" "$tmp/out"
expect 0 "info --skeleton axis-studio --json" -- "$bin" info --skeleton axis-studio --json
check "axis-studio json" grep -q '"skeleton":[[:space:]]*"axis-studio"' "$tmp/out"

# info on a real take, when the shared data is present.
take=${PNB_SHARED_DATA:-../shared/data}/axis-neuron/goldnotch-take-120fps-nodisp.bvh
if [ -f "$take" ]; then
    expect 0 "info --json on the goldnotch take" -- "$bin" info "$take" --json
    j="$tmp/out"
    check "joints 59" grep -Eq '"joints":[[:space:]]*59,' "$j"
    check "channels 180" grep -Eq '"channels":[[:space:]]*180,' "$j"
    check "frames 2156" grep -Eq '"frames":[[:space:]]*2156,' "$j"
    check "rate 120" grep -Eq '"rate":[[:space:]]*120,' "$j"
    check "frame_time 0.008" grep -Eq '"frame_time":[[:space:]]*0.008,' "$j"
    check "skeleton pn" grep -Eq '"skeleton":[[:space:]]*"pn"' "$j"
    check "wire 180" grep -Eq '"wire_values":[[:space:]]*180' "$j"
else
    echo "SKIP: shared data not found; info on a real take not checked"
fi

# An unknown joint map: one line naming where it looked.
expect 1 "train with an unknown map" -- env -u PNB_MAPS_DIR "$bin" train --data "$tmp" --map nosuch -o "$tmp/m"
check "unknown map: one line" test "$(wc -l < "$tmp/err")" -eq 1
check "unknown map: the places" grep -q "looked for nosuch.json in ./model/maps and" "$tmp/err"

# The connector's training options: a bad value is named on the first line.
for bad in "--hidden 128:4:2" "--hidden 128:5" "--hidden 0:5:1" "--loss cm" "--train-share 0" \
           "--train-share 1.5" "--root-loss-pinned" "--root-weight 2 --loss features"; do
    # shellcheck disable=SC2086
    expect 2 "train $bad" -- "$bin" train --data "$tmp" -o "$tmp/m" $bad
    opt=${bad%% *}
    check "train $bad: the option named first" sh -c "head -1 '$tmp/err' | grep -q -- '$opt'"
done
check "--root-weight with --loss features: needs --loss positions" \
    grep -q "needs --loss positions" "$tmp/err"

# The splicer's averaging switches: run --mirror and --reverse reach the
# settings, and a bad value is one line naming the key.
expect 0 "run --reverse off --mirror off --print-config" -- \
    "$bin" run --reverse off --mirror off --print-config
check "--print-config shows reverse off" grep -q '"reverse":[[:space:]]*"off"' "$tmp/out"
check "--print-config shows mirror off" grep -q '"mirror":[[:space:]]*"off"' "$tmp/out"
expect 0 "run --print-config" -- "$bin" run --print-config
check "reverse is auto by default" grep -q '"reverse":[[:space:]]*"auto"' "$tmp/out"
check "mirror is auto by default" grep -q '"mirror":[[:space:]]*"auto"' "$tmp/out"
expect 2 "run --reverse sideways" -- "$bin" run --reverse sideways
check "run --reverse sideways: one line naming the key" \
    sh -c "head -1 '$tmp/err' | grep -q 'reverse: bad value .sideways. (auto, on or off)'"
expect 0 "run --print-config" -- "$bin" run --print-config
check "the gate is on by default" grep -q '"gate":[[:space:]]*"on"' "$tmp/out"
expect 0 "run --gate off --print-config" -- "$bin" run --gate off --print-config
check "--print-config shows the gate off" grep -q '"gate":[[:space:]]*"off"' "$tmp/out"
expect 2 "run --gate sideways" -- "$bin" run --gate sideways
check "run --gate sideways: one line naming the key" \
    sh -c "head -1 '$tmp/err' | grep -q 'gate: bad value .sideways. (on or off)'"

# ensemble: joins models into one of several members; usage errors exit 2,
# a missing file or a model of other statistics exits 1 with one line.
src=${PNB_SOURCE_DIR:-.}
model=$src/model/default.pnm
expect 2 "ensemble without -o" -- "$bin" ensemble "$model" "$model"
expect 2 "ensemble of no model" -- "$bin" ensemble -o "$tmp/e"
check "ensemble of none: says two or more" sh -c "head -1 '$tmp/err' | grep -q 'two models or more'"
expect 1 "ensemble of a missing file" -- "$bin" ensemble -o "$tmp/e" "$model" "$tmp/none.pnm"
check "ensemble missing file: one line naming it" \
    sh -c "test \$(wc -l <'$tmp/err') -eq 1 && grep -q 'none.pnm: cannot open' '$tmp/err'"
if [ -f "$model" ] && command -v python3 >/dev/null; then
    # The shipped model may be an ensemble itself: m members.
    m=$(python3 "$driver" members "${model%.pnm}.json")
    expect 0 "ensemble of the default model twice" -- "$bin" ensemble -o "$tmp/e2" "$model" "$model"
    check "ensemble says $((2 * m)) members" grep -q "e2.pnm: $((2 * m)) members" "$tmp/out"
    expect 0 "ensemble of that and the model again" -- "$bin" ensemble -o "$tmp/e3" "$tmp/e2.pnm" "$model"
    check "the sidecar has $((3 * m)) members, their commands and losses" \
        python3 "$driver" ensemble-sidecar "$tmp/e3.json" $((3 * m))
    check "the members share one filter bank; the gate and skeleton kept" \
        python3 "$driver" ensemble-blocks "${model%.pnm}.json" "$tmp/e3.json"
    # One ensemble alone is written again in the current format with its
    # own sidecar: the shipped model is in it already, so byte for byte.
    expect 0 "ensemble of the default model alone" -- "$bin" ensemble -o "$tmp/e1" "$model"
    check "the default model written again: the same bytes" cmp "$model" "$tmp/e1.pnm"
    check "the default model written again: the same sidecar" cmp "${model%.pnm}.json" "$tmp/e1.json"
    cp "$model" "$tmp/other.pnm"
    python3 "$driver" other-stats "${model%.pnm}.json" "$tmp/other.json"
    expect 1 "ensemble of models with other statistics" -- "$bin" ensemble -o "$tmp/e" "$model" "$tmp/other.pnm"
    check "other statistics: one line" test "$(wc -l <"$tmp/err")" -eq 1
    check "other statistics: named" grep -q "other.pnm: not a member of the same model as the first: other feature statistics" "$tmp/err"
else
    echo "SKIP: no model/default.pnm or python3; ensemble of real models not checked"
fi

# The layers (no libuv in src/, ...) are test_layers.sh's.

report test_cli
