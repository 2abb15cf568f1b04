#!/bin/bash
# The shell tests' own tools (tests/lib.sh and the small subcommands of
# tests/driver.py): free ports differ, a listening port is seen and waited
# for, json reads a field (from a file and from stdin) and fails on a
# missing one, and add_counts adds a checker's counts or counts a failure.
set -u
tmp=${PNB_TEST_TMP:-/tmp}/driver.$$
. "$(dirname "$0")/lib.sh"
need "python3 not found" command -v python3

read -r -a ports < <(free_ports 5)
check "free_ports 5 gives 5 ports" [ "${#ports[@]}" -eq 5 ]
check "  ... all different" [ "$(printf '%s\n' "${ports[@]}" | sort -u | wc -l)" -eq 5 ]
p=${ports[0]}
check "a free port is not open" bash -c "! python3 '$driver' port-open $p"
python3 "$driver" hold-port "$p" 10 &
pids+=($!)
check "wait_port sees it listen" wait_port "$p"
check "port-open sees it too" python3 "$driver" port-open "$p"

printf '{"frames": 2156, "protocol": {"members": 3, "bone_fit": true}, "l": [4, 5]}\n' >"$tmp/a.json"
check "json reads a field" [ "$(python3 "$driver" json "$tmp/a.json" frames)" = 2156 ]
check "json reads a nested one" [ "$(python3 "$driver" json "$tmp/a.json" protocol members)" = 3 ]
check "json prints booleans as Python does" \
    [ "$(python3 "$driver" json "$tmp/a.json" protocol bone_fit)" = True ]
check "json indexes a list" [ "$(python3 "$driver" json "$tmp/a.json" l 1)" = 5 ]
check "json reads stdin" [ "$(python3 "$driver" json - frames <"$tmp/a.json")" = 2156 ]
python3 "$driver" json "$tmp/a.json" protocol nope >"$tmp/out" 2>"$tmp/err"
check "a missing key exits 1" [ $? -eq 1 ]
check "  ... with one line naming it" grep -q "has no protocol nope" "$tmp/err"
python3 "$driver" no-such-subcommand 2>"$tmp/err"
check "an unknown subcommand exits 2" [ $? -eq 2 ]
check "  ... and lists the subcommands" grep -q "free-ports N" "$tmp/err"

# add_counts, on copies of the counters so that the test's own stay clean.
echo "7 2" >"$tmp/counts"
saved_pass=$pass saved_fail=$fail
pass=0 fail=0
add_counts "$tmp/counts"
got="$pass $fail"
pass=0 fail=0
add_counts "$tmp/none" 2>"$tmp/err"
none="$pass $fail"
pass=$saved_pass fail=$saved_fail
check "add_counts adds a checker's counts ($got)" [ "$got" = "7 2" ]
check "add_counts counts a missing file as a failure ($none)" [ "$none" = "0 1" ]
check "  ... and says so" grep -q "gave no counts" "$tmp/err"

report test_driver
