#!/usr/bin/env bash
# Builds every fuzz target with clang, libFuzzer, ASan and UBSan, and runs
# each for SECONDS (default 60) on a copy of its seed corpus.  Exits
# non-zero when a target crashes (the crashing input is left in
# BUILD/crashes/<target>/) or does not build.
#   tests/fuzz/run.sh [SECONDS] [TARGET...]
# Environment: PNB_FUZZ_BUILD (default <repo>/build-fuzz), CC (clang).
set -u
secs=${1:-60}
[ $# -gt 0 ] && shift
root=$(cd "$(dirname "$0")/../.." && pwd)
out=${PNB_FUZZ_BUILD:-$root/build-fuzz}
cc=${CC:-clang}
targets=("$@")

# The targets are built by CMake from the project's own libraries
# (tests/fuzz/CMakeLists.txt), with clang, libFuzzer, ASan and UBSan.
mkdir -p "$out"
command -v "$cc" >/dev/null 2>&1 || { echo "run.sh: no $cc (apt-get install clang libclang-rt-14-dev)" >&2; exit 2; }
CC="$cc" cmake -S "$root" -B "$out" -DPNB_FUZZ=ON -DCMAKE_BUILD_TYPE=RelWithDebInfo \
  -DCMAKE_C_FLAGS_RELWITHDEBINFO="-O1 -g" >"$out/cmake.log" 2>&1 ||
  { cat "$out/cmake.log" >&2; echo "run.sh: the fuzz build does not configure" >&2; exit 2; }
[ ${#targets[@]} -eq 0 ] && read -r -a targets < <(tr ';' ' ' < "$out/fuzz_targets.txt")
bins=()
for t in "${targets[@]}"; do bins+=("fuzz_$t"); done
[ "$secs" = "--seeds" ] && bins=(fuzz_make_seeds)
cmake --build "$out" -j"$(nproc)" --target "${bins[@]}" >"$out/build.log" 2>&1 ||
  { tail -30 "$out/build.log" >&2; echo "run.sh: the fuzz targets do not build" >&2; exit 2; }
mkdir -p "$out/crashes" "$out/logs"

if [ "$secs" = "--seeds" ]; then
  mkdir -p "$root/tests/fuzz/corpus" "$out/seedtmp"
  "$out/fuzz_make_seeds" "$root" "$out/seedtmp"
  exit $?
fi

# One target: fuzz it on a working copy (so that the tracked seed corpus
# stays small); its exit code goes to logs/TARGET.rc.
fuzz_one() {
  local t=$1 bin="$out/fuzz_$1" work="$out/corpus/$1" log="$out/logs/$1.log"
  mkdir -p "$work" "$out/crashes/$t"
  cp -n "$root/tests/fuzz/corpus/$t/"* "$work/" 2>/dev/null || true
  [ -d "$root/tests/fuzz/regress/$t" ] && cp -n "$root/tests/fuzz/regress/$t/"* "$work/" 2>/dev/null
  OPENBLAS_NUM_THREADS=1 TMPDIR="$out" \
    UBSAN_OPTIONS=print_stacktrace=1:halt_on_error=1 \
    "$bin" -max_total_time="$secs" -max_len=65536 -rss_limit_mb=2048 -timeout=10 \
      -print_final_stats=1 -artifact_prefix="$out/crashes/$t/" "$work" >"$log" 2>&1
  echo $? >"$out/logs/$t.rc"
}

# As many targets at a time as there are cores (each is one process), then
# each one's report in order.
jobs=$(nproc 2>/dev/null || echo 1)
running=0
for t in "${targets[@]}"; do
  echo "== fuzz_$t for ${secs}s (log $out/logs/$t.log)"
  rm -f "$out/logs/$t.rc"
  fuzz_one "$t" &
  running=$((running + 1))
  if [ "$running" -ge "$jobs" ]; then wait -n; running=$((running - 1)); fi
done
wait

status=0
for t in "${targets[@]}"; do
  log="$out/logs/$t.log"
  rc=$(cat "$out/logs/$t.rc" 2>/dev/null || echo 1)
  echo "== fuzz_$t"
  grep -E '^#[0-9]+[[:space:]]+DONE' "$log" | tail -1
  grep -E 'stat::(number_of_executed_units|average_exec_per_sec)' "$log"
  if [ "$rc" -ne 0 ]; then
    echo "fuzz_$t FAILED (exit $rc); inputs in $out/crashes/$t/:" >&2
    ls "$out/crashes/$t/" >&2
    grep -m5 -E 'ERROR|runtime error|invariant' "$log" >&2
    status=1
  fi
done
exit $status
