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
tmp=${PNB_TEST_TMP:-/tmp}/eval_cli.$$
mkdir -p "$tmp"
trap 'rm -rf "$tmp"' EXIT
pass=0 fail=0
if [ ! -f "$model" ] || [ ! -f "$kata/index.json" ]; then
    echo "SKIP: no model/default.pnm or recordings/kata in $src"
    exit 77
fi
if ! command -v python3 >/dev/null; then
    echo "SKIP: python3 is needed to read the JSON and the SVG"
    exit 77
fi

check() { # check DESCRIPTION CONDITION...
    local what=$1
    shift
    if "$@"; then pass=$((pass + 1)); else fail=$((fail + 1)); echo "FAIL: $what" >&2; fi
}
cd "$tmp" || exit 1

# --help: the usage on stdout, exit 0, naming the options of the issue.
"$bin" eval --help >help.txt 2>err.txt
check "--help exits 0" [ $? -eq 0 ]
for opt in --model --data --map --split --gaps --context --json --plots --smooth \
    --inertialization --halflife-ms --blend-ms --mirror --reverse --bones; do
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
usage_error "--smooth" --model none --data "$kata" --smooth -1
usage_error "--smooth" --model none --data "$kata" --smooth 2e6
usage_error "--smooth" --model none --data "$kata" --smooth 4,6
usage_error "--inertialization" --model none --data "$kata" --inertialization cubic
usage_error "--halflife-ms" --model none --data "$kata" --halflife-ms 0
usage_error "--blend-ms" --model none --data "$kata" --blend-ms -1
usage_error "--mirror must be on or off" --model none --data "$kata" --mirror maybe
usage_error "--reverse must be on or off" --model none --data "$kata" --reverse both
usage_error "--bones must be on or off" --model none --data "$kata" --bones maybe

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

# Baselines only: five methods and the truth per gap, no connector row.
"$bin" eval --model none --data "$kata" --map pn --split all >none.md 2>err.txt
check "--model none exits 0" [ $? -eq 0 ]
check "  ... and says what it evaluated on stderr" grep -q "9 clips (9 evaluated" err.txt
check "  ... no connector row" [ "$(grep -c '^| connector' none.md)" -eq 0 ]
for m in zero-velocity linear hermite inertialization dead-blending truth; do
    check "  ... $m at gaps 5, 15 and 30" [ "$(grep -c "^| $m | \(5\|15\|30\) |" none.md)" -eq 3 ]
done

# With the model: JSON with every method and the protocol, and the plots.
"$bin" eval --model "$model" --data "$kata" --map pn --split all --json all.json \
    --plots plots >all.md 2>err.txt
check "eval with the model exits 0" [ $? -eq 0 ]
check "  ... a connector row per gap" [ "$(grep -c '^| connector' all.md)" -eq 3 ]
check "the JSON parses, has every method at every gap and the protocol" python3 - all.json <<'EOF'
import json, math, sys
d = json.load(open(sys.argv[1]))
p = d["protocol"]
methods = {"zero-velocity", "linear", "hermite", "inertialization", "dead-blending",
           "connector", "truth"}
keys = ("windows", "mpjpe_cm", "l2p", "foot_skate_cm", "jerk_m_s3", "join_cm_per_frame",
        "bone_spread_cm", "root_cm", "pose_cm")
by_gap = {}
for r in d["results"]:
    by_gap.setdefault(r["gap"], set()).add(r["method"])
    assert all(isinstance(r[k], (int, float)) and math.isfinite(r[k]) for k in keys), r
    if r["method"] == "truth":
        assert r["mpjpe_cm"] == 0 and r["l2p"] == 0, r
    else:
        assert r["mpjpe_cm"] > 0, r
assert by_gap == {5: methods, 15: methods, 30: methods}, by_gap
assert p["split"] == "all" and p["map"] == "pn" and p["context"] == 10, p
assert p["rate_fps"] == 30 and p["clips"] == 9 and p["eval_clips"] == 9, p
assert p["inertialization"] == "spring" and p["halflife_ms"] == 100, p
w = p["smooth_jerk_weight"]  # the runtime's default follows the gap
assert set(w) == {"5", "15", "30"} and w["5"] == w["15"] < w["30"], w
assert len(p["l2p_std"]) == 63 and min(p["l2p_std"]) > 0, p
EOF
check "--plots writes mpjpe.svg" [ -s plots/mpjpe.svg ]
check "  ... and trajectory plots for every gap" \
    [ "$(ls plots/trajectories_gap5_*.svg plots/trajectories_gap15_*.svg \
        plots/trajectories_gap30_*.svg 2>/dev/null | wc -l)" -ge 3 ]
check "the SVGs are well-formed, the trajectories with height and top view" \
    python3 - plots <<'EOF'
import glob, sys, xml.etree.ElementTree as ET
ns = "{http://www.w3.org/2000/svg}"
svgs = sorted(glob.glob(sys.argv[1] + "/*.svg"))
assert svgs
for path in svgs:
    root = ET.parse(path).getroot()
    text = " ".join(t.text or "" for t in root.iter(ns + "text"))
    if "trajectories" in path:
        lines = root.findall(".//" + ns + "polyline")
        # Truth, linear, inertialization and the connector in each of
        # 3 joints x 2 views.
        assert len(lines) == 4 * 3 * 2, (path, len(lines))
        for j in ("Head", "RightHand", "LeftHand"):
            assert j + ": height" in text and j + ": top view" in text, (path, j)
        for m in ("truth", "linear", "inertialization", "connector"):
            assert m in text, (path, m)
    else:
        assert len(root.findall(".//" + ns + "rect")) > 3 * 6, path
EOF

# --smooth reaches the runtime: the connector's row changes, the JSON says so.
"$bin" eval --model "$model" --data "$kata" --map pn --split all --smooth 0 \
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
check "  ... and the JSON records both" python3 -c '
import json, sys
p = json.load(open("raw.json"))["protocol"]
assert p["smooth_jerk_weight"] == {"5": 0, "15": 0, "30": 0}, p
assert p["inertialization"] == "quintic" and p["blend_ms"] == "the whole gap", p
assert "halflife_ms" not in p, p'

# switch NAME SAYS ARGS...: eval with ARGS (and --json NAME.json) exits 0,
# says SAYS on stderr, and changes the connector rows and no other.
switch() {
    local name=$1 says=$2
    shift 2
    "$bin" eval --model "$model" --data "$kata" --map pn --split all "$@" \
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
default_rev=$(python3 -c 'import json; print(json.load(open("all.json"))["protocol"]["reverse_averaging"])')
flip=on
[ "$default_rev" = True ] && flip=off
switch rev "reverse averaging $flip" --reverse $flip
check "  ... and the JSON records it" python3 -c '
import json, sys
p = json.load(open("rev.json"))["protocol"]
assert p["reverse_averaging"] == (sys.argv[1] == "on"), p' $flip

# --mirror off and --bones off likewise; both are on by default.
switch mirror "mirror averaging off" --mirror off
switch bones "bone fit off" --bones off
check "  ... and the JSON records both, on by default" python3 -c '
import json
p, d = (json.load(open(f + ".json"))["protocol"] for f in ("mirror", "all"))
assert p["mirror_averaging"] is False and d["mirror_averaging"] is True
p = json.load(open("bones.json"))["protocol"]
assert p["bone_fit"] is False and d["bone_fit"] is True'

# An ensemble of the model with itself: the JSON records twice the model's
# members, and a second copy of every member fills as the model alone
# (the same figures).
"$bin" ensemble -o pair "$model" "$model" >/dev/null 2>ens.err
check "ensemble of the model twice" [ $? -eq 0 ]
"$bin" eval --model pair.pnm --data "$kata" --map pn --gaps 15 --json pair.json >/dev/null 2>pair.err
check "eval of the pair exits 0" [ $? -eq 0 ]
"$bin" eval --model "$model" --data "$kata" --map pn --gaps 15 --json single.json >/dev/null 2>&1
m=$(python3 -c 'import json; print(json.load(open("single.json"))["protocol"]["members"])')
check "  ... its stderr says $((2 * m)) members" grep -q "$((2 * m)) members" pair.err
check "  ... the JSON records them, and the figures are the model's" python3 -c '
import json
p, s = (json.load(open(f + ".json")) for f in ("pair", "single"))
assert p["protocol"]["members"] == 2 * s["protocol"]["members"] >= 2, p["protocol"]
c = [[r for r in d["results"] if r["method"] == "connector"][0] for d in (p, s)]
assert abs(c[0]["mpjpe_cm"] - c[1]["mpjpe_cm"]) < 1e-6 * max(1, c[1]["mpjpe_cm"]), c'

echo "eval_cli: $pass passed, $fail failed"
[ "$fail" -eq 0 ]
