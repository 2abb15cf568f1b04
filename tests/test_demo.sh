#!/bin/bash
# pnbridge demo, as the README's first command runs it (shorter): exits 0,
# writes a BVH that pnbridge info reads, reports at least one transition;
# a busy port and a missing model each give one line saying what to do.
set -u
bin=${PNB_BINARY:?PNB_BINARY not set}
src=${PNB_SOURCE_DIR:?PNB_SOURCE_DIR not set}
tmp=${PNB_TEST_TMP:-/tmp}/demo.$$
. "$(dirname "$0")/lib.sh"
busy() { python3 "$driver" port-open "$1"; }
for p in 7001 7002 7003 7010 7080; do
    if busy $p; then echo "SKIP: port $p is in use; the demo needs the default ports"; exit 77; fi
done

cd "$src" || exit 1
# The model and library are found next to the executable from any folder.
(cd "$tmp" && "$bin" demo --duration 10 >out.txt 2>err.txt)
check "demo --duration 10 exits 0" [ $? -eq 0 ]
cat "$tmp/out.txt"
check "it prints the viewer's URL" grep -q "http://127.0.0.1:7080/" "$tmp/out.txt"
check "it prints the engine ports" grep -q "text 7002, binary 7003" "$tmp/out.txt"
check "demo-out.bvh is written in the current folder" [ -s "$tmp/demo-out.bvh" ]
"$bin" info --json "$tmp/demo-out.bvh" >"$tmp/info.json" 2>&1
check "pnbridge info reads it" [ $? -eq 0 ]
frames=$(python3 "$driver" json "$tmp/info.json" frames)
check "about 10 s at 120 fps ($frames frames)" [ "$frames" -gt 900 ]
check "at least one transition into a kata" grep -q '| schedule | ' "$tmp/out.txt"

# A busy port: one line saying what to do.
python3 "$driver" hold-port 7002 8 &
holder=$!
for i in $(seq 100); do busy 7002 && break; sleep 0.1; done
(cd "$tmp" && "$bin" demo --duration 3 >out2.txt 2>err2.txt)
code=$?
kill $holder 2>/dev/null
wait $holder 2>/dev/null
check "a busy port fails with 1 (got $code)" [ $code -eq 1 ]
check "  ... with one line naming the port" grep -q "7002" "$tmp/err2.txt"
check "  ... that says what to do" grep -q "stop" "$tmp/err2.txt"
(cd "$tmp" && "$bin" demo --model nope.pnm --duration 3 >/dev/null 2>err3.txt)
check "a missing model fails with 1" [ $? -eq 1 ]
check "  ... in one line" [ "$(wc -l <"$tmp/err3.txt")" -eq 1 ]

report demo
