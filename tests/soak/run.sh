#!/usr/bin/env bash
# The soak of issue 9, by hand (not in CTest): see tests/soak/README.md.
#   tests/soak/run.sh [SECONDS]        (default 600)
# Environment: PNB_BINARY (default <repo>/build/pnbridge), PNB_SOAK_OUT
# (logs and summary.json; default <repo>/build-soak/<date>), PNB_SOAK_CLIENTS
# (churning clients, default 100).  Exits 0 when every acceptance check
# holds, 1 when one fails, 2 when it cannot run.
set -u
secs=${1:-600}
root=$(cd "$(dirname "$0")/../.." && pwd)
bin=${PNB_BINARY:-$root/build/pnbridge}
out=${PNB_SOAK_OUT:-$root/build-soak/$(date -u +%Y%m%dT%H%M%SZ)}
command -v python3 >/dev/null || { echo "soak: python3 not found" >&2; exit 2; }
[ -x "$bin" ] || { echo "soak: no pnbridge at $bin (set PNB_BINARY)" >&2; exit 2; }
[ -f "$root/model/default.pnm" ] || { echo "soak: no shipped model in $root/model" >&2; exit 2; }
mkdir -p "$out"
echo "soak: ${secs} s, $bin, logs in $out"
# The driver needs descriptors for its clients, and the bridge for them too.
ulimit -n 4096 2>/dev/null
exec python3 "$root/tests/soak/soak.py" \
    --bin "$bin" --root "$root" --out "$out" --seconds "$secs" \
    --clients "${PNB_SOAK_CLIENTS:-100}" --progress
