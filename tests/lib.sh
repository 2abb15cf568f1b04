# Shared by the shell tests that drive the daemon: sourced after `set -u`
# with $tmp set to the test's scratch folder (created here).
#   pids+=($!)            processes to kill at exit
#   cleanup_extra()       defined by the test for more to undo at exit
#   check WHAT CMD...     counts a pass or a fail
#   free_ports N          N free loopback ports, held at once so they differ
#   wait_port PORT        until PORT accepts, at most 10 s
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
free_ports() {
    python3 - "$1" <<'PY'
import socket, sys
s = [socket.socket() for _ in range(int(sys.argv[1]))]
for x in s: x.bind(("127.0.0.1", 0))
print(*[x.getsockname()[1] for x in s])
PY
}
wait_port() {
    python3 - "$1" <<'PY'
import socket, sys, time
end = time.time() + 10
while time.time() < end:
    try:
        socket.create_connection(("127.0.0.1", int(sys.argv[1])), 0.5).close()
        sys.exit(0)
    except OSError:
        time.sleep(0.05)
sys.exit(1)
PY
}
