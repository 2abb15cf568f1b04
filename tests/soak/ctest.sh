#!/bin/bash
# Runs one of the soak scripts as a CTest test: tests/soak/ctest.sh SCRIPT.py
# [ARGS...], with the binary and source folder CTest sets; skips (77) when
# the shipped model is not there.
set -u
bin=${PNB_BINARY:?PNB_BINARY not set}
src=${PNB_SOURCE_DIR:?PNB_SOURCE_DIR not set}
if [ ! -f "$src/model/default.pnm" ]; then
    echo "SKIP: no model/default.pnm in $src"
    exit 77
fi
script=$1
shift
exec python3 "$src/tests/soak/$script" --bin "$bin" "$@"
