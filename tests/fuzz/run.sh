#!/usr/bin/env bash
# Builds every fuzz target with clang, libFuzzer, ASan and UBSan, and runs
# each for SECONDS (default 60) on a copy of its seed corpus.  Exits
# non-zero when a target crashes (the crashing input is left in
# BUILD/crashes/<target>/) or does not build.
#   tests/fuzz/run.sh [SECONDS] [TARGET...]
# Environment: PNB_FUZZ_BUILD (default <repo>/build-fuzz), CC (clang),
# PNB_FUZZ_JOBS (parallel targets, default 1).
set -u
secs=${1:-60}
[ $# -gt 0 ] && shift
root=$(cd "$(dirname "$0")/../.." && pwd)
out=${PNB_FUZZ_BUILD:-$root/build-fuzz}
cc=${CC:-clang}
targets=("$@")
[ ${#targets[@]} -eq 0 ] && targets=(bvh axis ctl http model ws)

srcs=(src/base/common.c src/base/parse.c src/base/numparse.c src/bvh/skeleton.c src/bvh/rotation.c src/bvh/bvh.c
      src/axis/axis.c src/axis/axis_encode.c src/proto/ctlproto.c src/proto/httpreq.c src/proto/wsproto.c
      model/nn.c model/autoencoder.c model/window.c model/connector.c
      model/checkpoint.c model/sidecar.c tests/fuzz/targets.c)
flags=(-g -O1 -fno-omit-frame-pointer -fsanitize=fuzzer,address,undefined
       -fno-sanitize-recover=undefined -I"$root" -D_POSIX_C_SOURCE=200809L
       -D_DEFAULT_SOURCE -DPNB_VERSION=\"fuzz\")
mkdir -p "$out/obj" "$out/crashes" "$out/logs"

# The library sources once, as objects with coverage but without a main
# (-fsanitize=fuzzer-no-link), then one link per target.  An object is
# rebuilt when its source, this script, a header or a file targets.c
# includes (tests/fuzz/targets_ws.c) is newer.
stale() { # stale OBJECT SOURCE
  [ ! -e "$1" ] || [ "$2" -nt "$1" ] || [ "$0" -nt "$1" ] ||
    [ -n "$(find "$root/src" "$root/model" "$root/tests/fuzz" -maxdepth 1 \
              \( -name '*.h' -o -name 'targets_ws.c' \) -newer "$1" -print -quit)" ]
}
objs=()
for s in "${srcs[@]}"; do
  o="$out/obj/$(echo "$s" | tr / _).o"
  if stale "$o" "$root/$s"; then
    "$cc" "${flags[@]/-fsanitize=fuzzer,/-fsanitize=fuzzer-no-link,}" -c "$root/$s" -o "$o" ||
      { echo "run.sh: $s does not build" >&2; exit 2; }
  fi
  objs+=("$o")
done

if [ "$secs" = "--seeds" ]; then
  mkdir -p "$root/tests/fuzz/corpus" "$out/seedtmp"
  "$cc" -g -O1 -I"$root" -D_POSIX_C_SOURCE=200809L -D_DEFAULT_SOURCE -DPNB_VERSION=\"fuzz\" \
    "$root/tests/fuzz/make_seeds.c" "${srcs[@]/#/$root/}" -lcjson -lopenblas -lm \
    -o "$out/make_seeds" && "$out/make_seeds" "$root" "$out/seedtmp"
  exit $?
fi

status=0
for t in "${targets[@]}"; do
  bin="$out/fuzz_$t"
  "$cc" "${flags[@]}" -DFUZZ_TARGET="fuzz_$t" "$root/tests/fuzz/fuzz_main.c" "${objs[@]}" \
    -lcjson -lopenblas -lm -o "$bin" || { echo "run.sh: fuzz_$t does not link" >&2; exit 2; }
  # Fuzz on a working copy so that the tracked seed corpus stays small.
  work="$out/corpus/$t"
  mkdir -p "$work" "$out/crashes/$t"
  cp -n "$root/tests/fuzz/corpus/$t/"* "$work/" 2>/dev/null || true
  [ -d "$root/tests/fuzz/regress/$t" ] && cp -n "$root/tests/fuzz/regress/$t/"* "$work/" 2>/dev/null
  log="$out/logs/$t.log"
  echo "== fuzz_$t for ${secs}s (log $log)"
  OPENBLAS_NUM_THREADS=1 TMPDIR="$out" \
    UBSAN_OPTIONS=print_stacktrace=1:halt_on_error=1 \
    "$bin" -max_total_time="$secs" -max_len=65536 -rss_limit_mb=2048 -timeout=10 \
      -print_final_stats=1 -artifact_prefix="$out/crashes/$t/" "$work" >"$log" 2>&1
  rc=$?
  grep -E '^#[0-9]+[[:space:]]+DONE' "$log" | tail -1
  grep -E 'stat::(number_of_executed_units|average_exec_per_sec)' "$log"
  if [ $rc -ne 0 ]; then
    echo "fuzz_$t FAILED (exit $rc); inputs in $out/crashes/$t/:" >&2
    ls "$out/crashes/$t/" >&2
    grep -m5 -E 'ERROR|runtime error|invariant' "$log" >&2
    status=1
  fi
done
exit $status
