#!/bin/bash
# The layers, checked by what the sources say as well as by the include
# roots of CMakeLists.txt (which already make an include against the grain
# fail to compile; this also catches what reaches a layer through another
# header, such as a uv_ call in src/ through a net/ header):
#   core    src/{base,bvh,axis,proto,splice,synth}: no libuv, no BLAS, and
#           no net/, model/ or src/cli/ header
#   src/    every folder, the application included: no libuv, no BLAS
#   net/    libuv, never a model/ header or BLAS
#   model/  BLAS, never a net/ header or libuv
#   liblo   (OSC) net/ alone: its headers sit on the system include path,
#           so only this check keeps them out of src/ and model/
#   libnats (NATS) net/nats.c alone, for the same reason
# Each rule prints the offending lines when it fails.
set -u
src=${PNB_SOURCE_DIR:?PNB_SOURCE_DIR not set}
bin=${PNB_BINARY:?PNB_BINARY not set}
build=$(dirname "$bin")
pass=0 fail=0

# none WHAT PATTERN DIR...: no line of a .c or .h file under DIR matches.
none() {
    local what=$1 pattern=$2
    shift 2
    local hits
    hits=$(cd "$src" && grep -rnE --include='*.[ch]' "$pattern" "$@" 2>/dev/null)
    if [ -z "$hits" ]; then
        pass=$((pass + 1))
    else
        fail=$((fail + 1))
        echo "FAIL: $what:" >&2
        echo "$hits" | head -20 >&2
    fi
}

uv_inc='#[[:space:]]*include[[:space:]]*[<"]uv\.h[>"]'
uv_use='\buv_[a-z_]+[[:space:]]*\(|\buv_[a-z_]+_t\b'
blas_inc='#[[:space:]]*include[[:space:]]*[<"](cblas|openblas[^>"]*)\.h[>"]'
blas_use='\bcblas_[a-z_]+[[:space:]]*\(|\bopenblas_[a-z_]+[[:space:]]*\('
lo_inc='#[[:space:]]*include[[:space:]]*[<"]lo/'
lo_use='\blo_(message|bundle|address|server|send|timetag)[a-z_]*[[:space:]]*\('
nats_inc='#[[:space:]]*include[[:space:]]*[<"]nats(/|\.h)'
nats_use='\bnats(Connection|Options|Subscription|Msg|Statistics|Libuv|Status)_[A-Za-z]+[[:space:]]*\('
inc() { echo "#[[:space:]]*include[[:space:]]*\"$1/"; }

core="src/base src/bvh src/axis src/proto src/splice src/synth"
# shellcheck disable=SC2086
none "src/ includes libuv" "$uv_inc" src
none "src/ uses libuv" "$uv_use" src
none "src/ includes BLAS" "$blas_inc" src
none "src/ uses BLAS" "$blas_use" src
# shellcheck disable=SC2086
none "the core includes net/" "$(inc net)" $core
# shellcheck disable=SC2086
none "the core includes model/" "$(inc model)" $core
# shellcheck disable=SC2086
none "the core includes src/cli/" "$(inc src/cli)" $core
none "net/ includes model/" "$(inc model)" net
none "net/ includes BLAS" "$blas_inc" net
none "net/ uses BLAS" "$blas_use" net
none "net/ includes src/cli/" "$(inc src/cli)" net
none "model/ includes net/" "$(inc net)" model
none "model/ includes libuv" "$uv_inc" model
none "model/ uses libuv" "$uv_use" model
none "model/ includes src/cli/" "$(inc src/cli)" model
none "src/ or model/ includes liblo" "$lo_inc" src model
none "src/ or model/ uses liblo" "$lo_use" src model
none "src/ or model/ includes libnats" "$nats_inc" src model
none "src/ or model/ uses libnats" "$nats_use" src model
# Within net/, the NATS client is net/nats.c's alone.
nats_elsewhere=$(cd "$src" && grep -lE "$nats_inc|$nats_use" net/*.[ch] | grep -v '^net/nats\.c$')
if [ -z "$nats_elsewhere" ]; then
    pass=$((pass + 1))
else
    fail=$((fail + 1))
    echo "FAIL: libnats outside net/nats.c: $nats_elsewhere" >&2
fi

# The include roots the build made: net's and model's see each other not.
roots="$build/layers"
check_root() { # check_root LAYER FOLDER: LAYER's root has no FOLDER
    if [ -d "$roots/$1" ] && [ ! -e "$roots/$1/$2" ]; then
        pass=$((pass + 1))
    else
        fail=$((fail + 1))
        echo "FAIL: the include root of $1 ($roots/$1) holds $2, or is missing" >&2
    fi
}
for f in net model src/cli tests; do check_root core "$f"; done
for f in model src/cli tests; do check_root net "$f"; done
for f in net src/cli tests; do check_root model "$f"; done

echo "test_layers: $pass passed, $fail failed"
[ "$fail" -eq 0 ]
