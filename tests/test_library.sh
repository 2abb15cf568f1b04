#!/bin/bash
# pnbridge library: add, list, remove, check and suggest from the command
# line, their --help and their bad inputs; a library built from the
# synthetic performance, then from an Axis Neuron take (map pn) and a CMU
# clip (map cc-base) out of ../shared/data when it is there.
set -u
bin=${PNB_BINARY:?PNB_BINARY not set}
src=${PNB_SOURCE_DIR:?PNB_SOURCE_DIR not set}
data=${PNB_SHARED_DATA:-$src/../shared/data}
tmp=${PNB_TEST_TMP:-/tmp}/library.$$
. "$(dirname "$0")/lib.sh"
need "python3 is needed to read JSON" python3 -c 1

# One line on stderr holding TEXT.
err_says() { [ "$(wc -l <"$tmp/err")" -eq 1 ] && grep -q -- "$1" "$tmp/err"; }
lib=$tmp/lib
perf=$src/recordings/performance.bvh
L() { "$bin" library "$@" --library "$lib"; }

# --help of each, and usage errors.
expect 0 "library --help" -- "$bin" library --help
check "library --help names every command" grep -q "library suggest" "$tmp/out"
for c in add list remove check suggest; do
    expect 0 "library $c --help" -- "$bin" library "$c" --help
    check "library $c --help is its usage" grep -q "Usage: pnbridge library $c" "$tmp/out"
done
expect 2 "library alone" -- "$bin" library
expect 2 "library frobnicate" -- "$bin" library frobnicate
check "the unknown command is named" grep -q "frobnicate" "$tmp/err"
expect 2 "add without --name" -- L add "$perf" --from 1 --to 2
check "add without --name says so" grep -q "name is required" "$tmp/err"
expect 2 "add without a range" -- L add "$perf" --name a
expect 2 "add with seconds and frames" -- L add "$perf" --name a --from 1 --to 2 --from-frame 3 \
    --to-frame 9
expect 2 "add with --from only" -- L add "$perf" --name a --from 1
expect 2 "add with a bad time" -- L add "$perf" --name a --from x --to 2
expect 2 "add with two takes" -- L add "$perf" "$perf" --name a --from 1 --to 2
expect 2 "add with nine tags" -- L add "$perf" --name a --from 1 --to 2 --tags a,b,c,d,e,f,g,h,i
expect 2 "add with an empty tag" -- L add "$perf" --name a --from 1 --to 2 --tags a,,b
expect 2 "remove without a name" -- L remove
expect 2 "list with a name" -- L list x
expect 2 "suggest without a take" -- "$bin" library suggest
expect 2 "suggest with a bad --pad" -- "$bin" library suggest "$perf" --pad -1

# Failures: one line, exit 1, nothing written.
expect 1 "add a missing take" -- L add "$tmp/none.bvh" --name a --from 1 --to 2
check "a missing take is named" err_says "none.bvh"
expect 1 "add a bad name" -- L add "$perf" --name Men-Uchi --from 1 --to 2
check "a bad name is explained" err_says "a-z0-9_-"
expect 1 "add a range past the take" -- L add "$perf" --name a --from 29 --to 31
check "a range past the take is explained" err_says "not a range"
expect 1 "add an empty range" -- L add "$perf" --name a --from-frame 9 --to-frame 9
expect 1 "add with an unknown map" -- L add "$perf" --name a --from 1 --to 2 --map nosuchmap
check "an unknown map is named" err_says "nosuchmap"
check "nothing was written" test ! -e "$lib/index.json"
expect 1 "list a missing library" -- L list
check "a missing index is named" err_says "index.json"
expect 1 "check a missing library" -- L check
expect 1 "suggest a missing take" -- "$bin" library suggest "$tmp/none.bvh"
check "suggest: one line" err_says "none.bvh"

# A library from the performance's suggestions: each row's options cut it.
expect 0 "suggest on the performance" -- "$bin" library suggest "$perf"
check "suggest prints movements" grep -q "movement" "$tmp/out"
grep -- '--name movement' "$tmp/out" | head -3 | sed 's/.*  --name/--name/' >"$tmp/rows"
check "three movement rows" test "$(wc -l <"$tmp/rows")" -eq 3
while read -r row; do
    # shellcheck disable=SC2086
    expect 0 "add a suggested row: $row" -- L add "$perf" $row --tags kata
done <"$tmp/rows"
expect 0 "add by frames" -- L add "$perf" --name men-b --from-frame 231 --to-frame 508 \
    --description "men-uchi, cut by hand"
expect 1 "add an existing name" -- L add "$perf" --name men-b --from-frame 0 --to-frame 300
check "an existing name needs --force" err_says "force"
expect 0 "list" -- L list
check "list counts 4 segments" grep -q ": 4 segments" "$tmp/out"
check "list shows the description" grep -q "men-uchi, cut by hand" "$tmp/out"
expect 0 "list --json" -- L list --json
check "list --json is JSON with 4 entries" python3 -c '
import json, sys
a = json.load(open(sys.argv[1]))
assert len(a) == 4 and a[3]["name"] == "men-b" and a[3]["end"] == 277, a
assert a[0]["tags"] == ["kata"]' "$tmp/out"
expect 0 "check a good library" -- L check
check "check prints no problem" test ! -s "$tmp/out"
expect 0 "replace with --force" -- L add "$perf" --name men-b --from-frame 0 --to-frame 300 --force
check "the old clip is gone" test ! -e "$lib/men-b.bvh"
check "the new clip is there" test -e "$lib/men-b-2.bvh"
first=$(awk 'NR == 1 {print $2}' "$tmp/rows")
check "the first row is in the library" test -e "$lib/$first.bvh"
expect 0 "remove" -- L remove "$first"
check "remove deletes the clip" test ! -e "$lib/$first.bvh"
expect 1 "remove again" -- L remove "$first"
check "remove again names it" err_says "$first"

# check: one line per problem, exit 1.
expect 0 "a short segment" -- L add "$perf" --name short --from-frame 0 --to-frame 30
printf 'not json' >"$lib/broken.bvh"
python3 - "$lib/index.json" <<'EOF'
import json, sys
p = sys.argv[1]
ix = json.load(open(p))
ix["segments"].append({"name": "broken", "file": "broken.bvh"})
ix["segments"].append({"name": "gone", "file": "gone.bvh"})
json.dump(ix, open(p, "w"))
EOF
expect 1 "check a library with problems" -- L check
check "check: 4 problem lines" test "$(wc -l <"$tmp/out")" -eq 4
check "check names the unreadable clip" grep -q 'segment "broken"' "$tmp/out"
check "check names the missing clip" grep -q 'segment "gone".*gone.bvh' "$tmp/out"
check "check names the connector's context" grep -q 'short.*connector' "$tmp/out"
check "check names the detector's opening" grep -q 'short.*armed' "$tmp/out"
L remove short >/dev/null
L remove broken --keep-clip >/dev/null
L remove gone >/dev/null
expect 0 "check after the removals" -- L check

# Takes of other skeletons: an Axis Neuron take (pn) and a CMU clip (cc-base).
gold=$data/axis-neuron/goldnotch-take-120fps-nodisp.bvh
cmu=$data/cmu/cmu-005_02.bvh
if [ -r "$gold" ] && [ -r "$cmu" ]; then
    expect 0 "suggest on the Axis take" -- "$bin" library suggest "$gold" --map pn
    check "suggest on the Axis take gives rows" grep -q -- "--from" "$tmp/out"
    expect 0 "add the Axis take" -- L add "$gold" --name gold-a --from 2 --to 5 --map pn
    expect 0 "add the CMU clip" -- L add "$cmu" --name cmu-a --from 1 --to 4 --map cc-base
    check "the CMU clip keeps its rate" grep -q "at 60 fps" "$tmp/out"
    check "the CMU clip keeps its skeleton" grep -q "ROOT CC_Base_Hip" "$lib/cmu-a.bvh"
    expect 1 "the CMU clip without its map" -- L add "$cmu" --name cmu-b --from 1 --to 4
    check "a missing map is explained" err_says "joint map"
    expect 0 "check with both" -- L check
else
    echo "note: $data has no goldnotch take or CMU clip; those cases are left out"
fi
report test_library
