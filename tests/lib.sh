# Shared by the shell tests that drive the daemon: sourced after `set -u`
# with $tmp set to the test's scratch folder (created here).
#   pids+=($!)            processes to kill at exit
#   cleanup_extra()       defined by the test for more to undo at exit
#   check WHAT CMD...     counts a pass or a fail
#   expect CODE WHAT -- CMD...  runs CMD, stdout in $tmp/out and stderr in $tmp/err;
#                         a pass when it exits CODE
#   free_ports N          N free loopback ports, held at once so they differ
#   wait_port PORT        until PORT accepts, at most 10 s
#   need WHY CMD...       skips the test (exit 77, "SKIP: WHY") unless CMD succeeds
#   add_counts FILE       adds the counts a check of tests/driver.py wrote
#   report NAME [LOG]     prints the counts (and LOG's tail on a failure);
#                         its status is the test's: 0 when nothing failed
#   $driver               tests/driver.py, run as: python3 "$driver" SUBCOMMAND ...
driver=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)/driver.py
mkdir -p "$tmp"
pids=()
pass=0 fail=0
cleanup() {
    for p in "${pids[@]}"; do kill "$p" 2>/dev/null; done
    for p in "${pids[@]}"; do wait "$p" 2>/dev/null; done
    if declare -F cleanup_extra >/dev/null; then cleanup_extra; fi
    [ -n "${PNB_KEEP_TMP:-}" ] || rm -rf "$tmp"
}
trap cleanup EXIT
check() { # check DESCRIPTION CONDITION...
    local what=$1
    shift
    if "$@"; then pass=$((pass + 1)); else fail=$((fail + 1)); echo "FAIL: $what" >&2; fi
}
expect() {
    local want=$1 what=$2
    shift 3
    "$@" >"$tmp/out" 2>"$tmp/err"
    local got=$?
    if [ "$got" -eq "$want" ]; then
        pass=$((pass + 1))
    else
        fail=$((fail + 1))
        echo "FAIL: $what: exit $got, expected $want: $*" >&2
        head -5 "$tmp/err" >&2
    fi
}
free_ports() { python3 "$driver" free-ports "$1"; }
wait_port() { python3 "$driver" wait-port "$1"; }
need() {
    local why=$1
    shift
    "$@" >/dev/null 2>&1 || { echo "SKIP: $why"; exit 77; }
}
add_counts() {
    local p f
    if read -r p f <"$1" 2>/dev/null; then
        pass=$((pass + p)) fail=$((fail + f))
    else
        fail=$((fail + 1))
        echo "FAIL: $1 gave no counts" >&2
    fi
}
report() {
    echo "$1: $pass passed, $fail failed"
    if [ "$fail" -ne 0 ] && [ -n "${2:-}" ]; then
        echo "--- daemon log (tail)" >&2
        tail -20 "$2" >&2
    fi
    [ "$fail" -eq 0 ]
}
