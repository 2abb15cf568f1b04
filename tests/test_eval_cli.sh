#!/bin/bash
# pnbridge eval from the command line, on the project's own kata library
# (recordings/kata, --map pn) so that it runs without ../shared: --help,
# usage errors (exit 2: one line naming the problem, then the usage),
# failures (exit 1, one line), baselines only with --model none, the JSON
# with every method and the protocol, the SVG plots, and that --smooth,
# --bones, --mirror, --reverse and --inertialization reach the figures.
set -u
bin=${PNB_BINARY:?PNB_BINARY not set}
src=${PNB_SOURCE_DIR:?PNB_SOURCE_DIR not set}
kata=$src/recordings/kata
model=$src/model/default.pnm
if [ ! -f "$model" ] || [ ! -f "$kata/index.json" ]; then
    echo "SKIP: no model/default.pnm or recordings/kata in $src"
    exit 77
fi
tmp=${PNB_TEST_TMP:-/tmp}/eval_cli.$$
. "$(dirname "$0")/lib.sh"
need "python3 is needed to read the JSON and the SVG" command -v python3

cd "$tmp" || exit 1

# --help: the usage on stdout, exit 0, naming the options of the issue.
"$bin" eval --help >help.txt 2>err.txt
check "--help exits 0" [ $? -eq 0 ]
for opt in --model --data --map --split --gaps --context --json --plots --smooth \
    --inertialization --halflife-ms --blend-ms --mirror --reverse --bones --gate-calibrate; do
    check "--help names $opt" grep -q -- "$opt" help.txt
done
check "--help writes nothing on stderr" [ ! -s err.txt ]

# Usage errors: exit 2, one line "pnbridge eval: ..." and then exactly the
# usage (cli.h), nothing on stdout.
usage_error() { # usage_error WORD ARGS...: WORD must appear in the line
    local word=$1
    shift
    "$bin" eval "$@" >out.txt 2>err.txt
    local rc=$?
    check "eval $* exits 2 (got $rc)" [ "$rc" -eq 2 ]
    check "  ... its first line names the problem ($word)" \
        bash -c 'head -n 1 err.txt | grep -q "^pnbridge eval: .*'"$word"'"'
    check "  ... then the usage, and only it" bash -c 'tail -n +2 err.txt | cmp -s - help.txt'
    check "  ... nothing on stdout" [ ! -s out.txt ]
}
usage_error "unknown option" --model none --data "$kata" --bogus
usage_error "--model is required" --data "$kata"
usage_error "--data is required" --model none
usage_error "--split" --model none --data "$kata" --split test
usage_error "--gaps" --model none --data "$kata" --gaps 5,0
usage_error "--gaps" --model none --data "$kata" --gaps 1,2,3,4,5,6,7,8,9
usage_error "--context" --model none --data "$kata" --context 1
usage_error "--stride" --model none --data "$kata" --stride 0
usage_error "--smooth" --model none --data "$kata" --smooth -1
usage_error "--smooth" --model none --data "$kata" --smooth 2e6
usage_error "--smooth" --model none --data "$kata" --smooth 4,6
usage_error "--inertialization" --model none --data "$kata" --inertialization cubic
usage_error "--halflife-ms" --model none --data "$kata" --halflife-ms 0
usage_error "--blend-ms" --model none --data "$kata" --blend-ms -1
usage_error "--mirror must be on or off" --model none --data "$kata" --mirror maybe
usage_error "--reverse must be on or off" --model none --data "$kata" --reverse both
usage_error "--bones must be on or off" --model none --data "$kata" --bones maybe
usage_error "--gate must be on or off" --model none --data "$kata" --gate half
usage_error "--contact must be on or off" --model none --data "$kata" --contact half
usage_error "--gate-calibrate needs a model" --model none --data "$kata" --gate-calibrate g.json
usage_error "--gate-calibrate needs a file name" --model "$model" --data "$kata" --gate-calibrate ''
usage_error "--gate-calibrate writes no table" --model "$model" --data "$kata" \
    --gate-calibrate g.json --json g2.json
# An output file that names the model's sidecar or the model would destroy
# it (run on a copy, so a failure here cannot harm the source tree's).
cp "$model" own.pnm && cp "${model%.pnm}.json" own.json
usage_error "--json would overwrite the model's sidecar" --model own.pnm --data "$kata" \
    --json own.json
usage_error "--json would overwrite the model's sidecar" --model own.pnm --data "$kata" \
    --json ./own.json
usage_error "--gate-dump would overwrite the model's file" --model own.pnm --data "$kata" \
    --gate-dump own.pnm
check "  ... and the copy's sidecar and model are untouched" \
    cmp -s own.json "${model%.pnm}.json" && cmp -s own.pnm "$model"

# Failures: exit 1 and one line that names the cause.
failure() { # failure WORD ARGS...
    local word=$1
    shift
    "$bin" eval "$@" >out.txt 2>err.txt
    local rc=$?
    check "eval $* exits 1 (got $rc)" [ "$rc" -eq 1 ]
    check "  ... in one line" [ "$(wc -l <err.txt)" -eq 1 ]
    check "  ... naming $word" grep -q -- "$word" err.txt
    check "  ... nothing on stdout" [ ! -s out.txt ]
}
failure nope.pnm --model nope.pnm --data "$kata"
failure /nonexistent/kata --model none --data /nonexistent/kata
failure missing.bvh --model none --data missing.bvh
failure no-such-map --model none --data "$kata" --map no-such-map
# The shipped model reaches 30 model frames; 31 is more.
failure "gap 31" --model "$model" --data "$kata" --gaps 31

failure "cannot write there" --model "$model" --data "$kata" --gate-calibrate /nonexistent/g.json
failure /nonexistent/kata --model "$model" --data /nonexistent/kata --gate-calibrate g.json
check "  ... and writes no sidecar" [ ! -e g.json ]

# --gate-calibrate: the gate's bounds of a copy of the model, measured on
# the kata's training split, in its sidecar; the weights untouched, and the
# copy loads with them (no fallback note), while a sidecar without them
# loads with the note.
cp "$model" cal.pnm
cp "${model%.pnm}.json" cal.json
"$bin" eval --model cal.pnm --data "$kata:pn" --gate-calibrate cal.json >cal.out 2>err.txt
check "--gate-calibrate exits 0" [ $? -eq 0 ]
check "  ... prints the bounds" grep -q "^gate bounds of cal.pnm on [0-9]* training windows" cal.out
check "  ... says how many windows each source gave" grep -q "kata (map pn): [0-9]* training" err.txt
check "  ... leaves the weights as they were" cmp -s cal.pnm "$model"
check "  ... writes the bounds into the sidecar" python3 -c '
import json
g = json.load(open("cal.json"))["gate"]
assert g["windows"] > 10 and 0 < g["novelty_lo"] < g["novelty_hi"], g
assert g["turn_lo"] < g["turn_hi"] and g["fast_lo"] < g["fast_hi"], g
assert (g["still_lo"], g["still_hi"]) == (0.05, 0.25), g'
"$bin" eval --model cal.pnm --data "$kata" --gaps 15 >/dev/null 2>err.txt
check "the calibrated copy evaluates" [ $? -eq 0 ]
check "  ... with no fallback note" bash -c '! grep -q "no gate bounds" err.txt'
python3 -c '
import json
s = json.load(open("cal.json")); del s["gate"]; json.dump(s, open("cal.json", "w"))'
"$bin" eval --model cal.pnm --data "$kata" --gaps 15 >/dev/null 2>err.txt
check "a sidecar without bounds evaluates" [ $? -eq 0 ]
check "  ... with one note that the gate falls back" \
    [ "$(grep -c "note: cal.pnm: no gate bounds in its sidecar" err.txt)" -eq 1 ]

# Baselines only: five methods and the truth per gap, no connector row.
"$bin" eval --model none --data "$kata" --map pn --split all >none.md 2>err.txt
check "--model none exits 0" [ $? -eq 0 ]
check "  ... and says what it evaluated on stderr" grep -q "9 clips (9 evaluated" err.txt
check "  ... no connector row" [ "$(grep -c '^| connector' none.md)" -eq 0 ]
for m in zero-velocity linear hermite inertialization dead-blending truth; do
    check "  ... $m at gaps 5, 15 and 30" [ "$(grep -c "^| $m | \(5\|15\|30\) |" none.md)" -eq 3 ]
done

# --stride: windows every N frames instead of back to back, so more of them
# (each clip of T frames gives floor((T - 2 ctx - gap) / N) + 1).
"$bin" eval --model none --data "$kata" --map pn --split all --gaps 15 --json back.json \
    >/dev/null 2>err.txt
"$bin" eval --model none --data "$kata" --map pn --split all --gaps 15 --stride 5 \
    --json dense.json >/dev/null 2>>err.txt
check "--stride 5 gives up to five times the windows (fewer on short clips)" python3 -c '
import json
b, d = (json.load(open(f)) for f in ("back.json", "dense.json"))
nb, nd = (x["results"][0]["windows"] for x in (b, d))
assert 3 * nb < nd <= 5 * nb, (nb, nd)
assert d["protocol"]["stride"] == 5 and b["protocol"]["stride"] == "context+gap", d["protocol"]'

# A source of fewer than five files is cut by time for its validation
# split (model/dataset.h): one 40 s take gives five pieces of 8 s, the
# fifth evaluated; --split all takes it whole.
"$bin" synth -o synth --performance take.bvh --seconds 40 >/dev/null 2>&1
"$bin" eval --model none --data take.bvh --map pn --gaps 15 --json cut.json >/dev/null 2>err.txt
check "one take's validation split is its fifth piece" [ $? -eq 0 ]
check "  ... and says it cut it" grep -q "1 file cut by time into 5 pieces" err.txt
check "  ... 5 clips, 1 evaluated" grep -q "5 clips (1 evaluated" err.txt
"$bin" eval --model none --data take.bvh --map pn --gaps 15 --split all --json whole.json \
    >/dev/null 2>err.txt
check "--split all takes it whole" grep -q "1 clips (1 evaluated" err.txt
check "  ... with about five times the windows" python3 -c '
import json
c, w = (json.load(open(f))["results"][0]["windows"] for f in ("cut.json", "whole.json"))
assert 4 * c <= w <= 6 * c, (c, w)'
"$bin" synth -o synth2 --performance short.bvh --seconds 10 >/dev/null 2>&1
failure_cut_rc=0
"$bin" eval --model none --data short.bvh --map pn >/dev/null 2>err.txt || failure_cut_rc=$?
check "a 10 s take is too short to cut: exit 1" [ "$failure_cut_rc" -eq 1 ]
check "  ... in one line that says why" \
    bash -c '[ "$(wc -l <err.txt)" -eq 1 ] && grep -q "of 10.0 s in all" err.txt'

# With the model: JSON with every method and the protocol, and the plots.
# The kata are on the PN skeleton, far from the model's training data, so
# the gate (model/gate.h) keeps none of the network there: the option
# checks below turn it off to see the network's fill, and the gate's own
# checks come after them.
"$bin" eval --model "$model" --data "$kata" --map pn --split all --gate off --json all.json \
    --plots plots >all.md 2>err.txt
check "eval with the model exits 0" [ $? -eq 0 ]
check "  ... a connector row per gap" [ "$(grep -c '^| connector' all.md)" -eq 3 ]
check "the JSON parses, has every method at every gap and the protocol" \
    python3 "$driver" eval-json all.json
check "--plots writes mpjpe.svg" [ -s plots/mpjpe.svg ]
check "  ... and trajectory plots for every gap" \
    [ "$(ls plots/trajectories_gap5_*.svg plots/trajectories_gap15_*.svg \
        plots/trajectories_gap30_*.svg 2>/dev/null | wc -l)" -ge 3 ]
check "the SVGs are well-formed, the trajectories with height and top view" \
    python3 "$driver" eval-svg plots

# --smooth reaches the runtime: the connector's row changes, the JSON says so.
"$bin" eval --model "$model" --data "$kata" --map pn --split all --gate off --smooth 0 \
    --inertialization quintic --json raw.json >raw.md 2>err.txt
check "--smooth 0 --inertialization quintic exits 0" [ $? -eq 0 ]
check "  ... the connector rows differ from the default smoothing's" \
    bash -c '! cmp -s <(grep "^| connector" raw.md) <(grep "^| connector" all.md)'
check "  ... the inertialization rows differ from the spring's" \
    bash -c '! cmp -s <(grep "^| inertialization" raw.md) <(grep "^| inertialization" all.md)'
others='^| \(zero-velocity\|linear\|hermite\|dead-blending\|truth\) '
check "  ... the other rows are there" [ "$(grep -c "$others" raw.md)" -eq 15 ]
check "  ... and the same" \
    bash -c "cmp -s <(grep '$others' raw.md) <(grep '$others' all.md)"
check "  ... and the JSON records both" python3 "$driver" eval-raw raw.json

# switch NAME SAYS ARGS...: eval with ARGS (and --json NAME.json) exits 0,
# says SAYS on stderr, and changes the connector rows and no other.
switch() {
    local name=$1 says=$2
    shift 2
    "$bin" eval --model "$model" --data "$kata" --map pn --split all --gate off "$@" \
        --json "$name.json" >"$name.md" 2>err.txt
    check "$* exits 0" [ $? -eq 0 ]
    check "  ... says so on stderr" grep -q "$says" err.txt
    check "  ... the connector rows differ from the default's" \
        bash -c "! cmp -s <(grep '^| connector' $name.md) <(grep '^| connector' all.md)"
    check "  ... the baseline rows are the same" \
        bash -c "cmp -s <(grep '$others' $name.md) <(grep '$others' all.md)"
}

# --reverse flips the runtime's reverse averaging, and the JSON records it;
# the default is what the model was trained for.
default_rev=$(python3 "$driver" json all.json protocol reverse_averaging)
flip=on
[ "$default_rev" = True ] && flip=off
switch rev "reverse averaging $flip" --reverse $flip
check "  ... and the JSON records it" python3 "$driver" eval-reverse rev.json $flip

# --mirror off and --bones off likewise; both are on by default.
switch mirror "mirror averaging off" --mirror off
switch bones "bone fit off" --bones off
check "  ... and the JSON records both, on by default" \
    python3 "$driver" eval-switches mirror.json bones.json all.json

# An ensemble of the model with itself: the JSON records twice the model's
# members, and a second copy of every member fills as the model alone
# (the same figures).
"$bin" ensemble -o pair "$model" "$model" >/dev/null 2>ens.err
check "ensemble of the model twice" [ $? -eq 0 ]
"$bin" eval --model pair.pnm --data "$kata" --map pn --gaps 15 --gate off --json pair-eval.json \
    >/dev/null 2>pair.err
check "eval of the pair exits 0" [ $? -eq 0 ]
"$bin" eval --model "$model" --data "$kata" --map pn --gaps 15 --gate off --json single.json \
    >/dev/null 2>&1
m=$(python3 "$driver" json single.json protocol members)
check "  ... its stderr says $((2 * m)) members" grep -q "$((2 * m)) members" pair.err
check "  ... the JSON records them, and the figures are the model's" \
    python3 "$driver" eval-pair pair-eval.json single.json

# The gate, on by default: on the kata it falls back to the Hermite fill,
# so without the foot contact step the connector's rows are Hermite's
# figures, and the JSON says so.
"$bin" eval --model "$model" --data "$kata" --map pn --split all --contact off --json gate.json \
    >gate.md 2>err.txt
check "eval with the gate (the default) exits 0" [ $? -eq 0 ]
check "  ... says the gate is on" grep -q "gate on" err.txt
check "  ... the connector's rows are the Hermite fill's figures" \
    bash -c "cmp -s <(grep '^| connector' gate.md | cut -d'|' -f3-) \
                    <(grep '^| hermite' gate.md | cut -d'|' -f3-)"
check "  ... and the JSON records the gate, off in all.json" python3 -c '
import json
g, a = (json.load(open(f + ".json"))["protocol"] for f in ("gate", "all"))
assert g["gate"] is True and a["gate"] is False, (g["gate"], a["gate"])'

# The foot contact step, on by default: on the kata's held kamae it keeps
# the planted feet, so the connector skates less than without it.
"$bin" eval --model "$model" --data "$kata" --map pn --split all --json contact.json \
    >contact.md 2>err.txt
check "eval with the foot contact step (the default) exits 0" [ $? -eq 0 ]
check "  ... says so" grep -q "foot contact on" err.txt
check "  ... skates less than without it at some gap, never more" python3 -c '
import json
on, off = ({(r["gap"]): r for r in json.load(open(f + ".json"))["results"]
            if r["method"] == "connector"} for f in ("contact", "gate"))
assert all(on[g]["foot_skate_cm"] <= off[g]["foot_skate_cm"] + 1e-9 for g in on), (on, off)
assert any(on[g]["foot_skate_cm"] < off[g]["foot_skate_cm"] for g in on), (on, off)
assert json.load(open("contact.json"))["protocol"]["foot_contact"] is True'

# Several sources: one table each under a heading, the split per source,
# and a sources array in the JSON whose first entry has the figures of
# the same source run alone.
"$bin" eval --model "$model" --gate off --data "$kata:pn:all" --data "$kata:pn:val" \
    --json multi.json >multi.md 2>err.txt
check "eval with two PATH:MAP:SPLIT sources exits 0" [ $? -eq 0 ]
check "  ... two headed tables" [ "$(grep -c '^## ' multi.md)" -eq 2 ]
check "  ... the first one's rows are the single source's" \
    bash -c "cmp -s <(grep '^| ' multi.md | head -n \$(grep -c '^| ' all.md)) <(grep '^| ' all.md)"
check "  ... the JSON has both, with their splits" python3 -c '
import json
d = json.load(open("multi.json"))
s = d["sources"]
assert len(s) == 2 and "results" not in d, d.keys()
assert [x["protocol"]["split"] for x in s] == ["all", "val"], s
assert [x["protocol"]["map"] for x in s] == ["pn", "pn"], s
assert s[1]["protocol"]["eval_clips"] == 1 and s[0]["protocol"]["eval_clips"] == 9, s'
usage_error "no joint map after the colon" --model none --data "$kata:"
usage_error "no path before the map" --model none --data ":pn"
usage_error "no joint map before the split" --model none --data "missing:all"

report eval_cli
