#!/bin/bash
# pnbridge connect on the project's own kata library (recordings/kata): A,
# the transition, then B in a file `pnbridge info` reads with the expected
# frame count; --all writes n x n files and its table; bad input gets one
# line and the right exit code.
set -u
bin=${PNB_BINARY:?PNB_BINARY not set}
src=${PNB_SOURCE_DIR:?PNB_SOURCE_DIR not set}
kata=$src/recordings/kata
tmp=${PNB_TEST_TMP:-/tmp}/connect.$$
. "$(dirname "$0")/lib.sh"
if [ ! -f "$src/model/default.pnm" ] || [ ! -f "$kata/index.json" ]; then
    echo "SKIP: no model/default.pnm or recordings/kata in $src"
    exit 77
fi

frames_of() { "$bin" info --json "$1" | python3 "$driver" json - frames; }
rate_of() { "$bin" info --json "$1" | python3 "$driver" json - rate; }

a=$kata/men-uchi.bvh b=$kata/chudan-no-kamae.bvh
cd "$tmp" || exit 1
"$bin" connect "$a" "$b" -o ab.bvh --model "$src/model/default.pnm" >out.txt 2>err.txt
check "connect exits 0" [ $? -eq 0 ]
cat out.txt
na=$(frames_of "$a") nb=$(frames_of "$b") nab=$(frames_of ab.bvh)
# 500 ms at 120 fps is 60 transition frames.
check "A + 60 + B frames ($na + 60 + $nb = $nab)" [ "$nab" -eq $((na + 60 + nb)) ]
check "A's rate" [ "$(rate_of ab.bvh)" = "$(rate_of "$a")" ]
"$bin" connect "$a" "$b" -o ab.bvh --gap-ms 250 >/dev/null 2>err.txt
check "an existing output is not replaced" [ $? -eq 1 ]
check "  ... and it says so in one line" [ "$(wc -l <err.txt)" -eq 1 ]
"$bin" connect "$a" "$b" -o ab.bvh --gap-ms 250 --force >/dev/null 2>&1
check "--gap-ms 250: 30 transition frames" [ "$(frames_of ab.bvh)" -eq $((na + 30 + nb)) ]

"$bin" connect "$a" missing.bvh -o x.bvh >/dev/null 2>err.txt
check "a missing B fails with 1" [ $? -eq 1 ]
check "  ... naming it" grep -q missing.bvh err.txt
"$bin" connect "$a" -o x.bvh >/dev/null 2>err.txt
check "one file is a usage error" [ $? -eq 2 ]
"$bin" connect "$a" "$b" -o x.bvh --gap-ms 5000 >/dev/null 2>err.txt
check "a gap out of range is a usage error" [ $? -eq 2 ]
"$bin" connect "$a" "$b" -o x.bvh --model nope.pnm >/dev/null 2>err.txt
check "a missing model fails with 1" [ $? -eq 1 ]
check "  ... in one line" [ "$(wc -l <err.txt)" -eq 1 ]
printf 'HIERARCHY\nROOT Hips\n{\n OFFSET 0 0 0\n CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n End Site\n {\n  OFFSET 0 1 0\n }\n}\nMOTION\nFrames: 40\nFrame Time: 0.0083333\n' >odd.bvh
for i in $(seq 40); do echo "0 90 0 0 0 0" >>odd.bvh; done
"$bin" connect odd.bvh "$b" -o x.bvh >/dev/null 2>err.txt
check "A that is not a PN take fails with 1" [ $? -eq 1 ]
check "  ... saying why" grep -q "Perception Neuron" err.txt

# Every ordered pair of three clips.
mkdir three
cp "$a" "$b" "$kata/tsuki.bvh" three/
"$bin" connect --all three -o all >table.txt 2>err.txt
check "--all exits 0" [ $? -eq 0 ]
cat table.txt
check "--all writes 9 files" [ "$(ls all/*.bvh | wc -l)" -eq 9 ]
check "--all prints 9 rows" [ "$(grep -c '^| [a-z]' table.txt)" -eq 10 ]
check "--all prints the summary" grep -q "9 connections written" table.txt
nt=$(frames_of all/tsuki__men-uchi.bvh)
check "tsuki -> men-uchi has the expected frames" [ "$nt" -eq $(($(frames_of three/tsuki.bvh) + 60 + na)) ]

report connect
