#!/bin/bash
# Bunched upstream frames (every 5th held back and sent with the next) do
# not move the splicer's measured rate off 120 fps; tests/soak/jitter.py.
set -u
bin=${PNB_BINARY:?PNB_BINARY not set}
src=${PNB_SOURCE_DIR:?PNB_SOURCE_DIR not set}
if [ ! -f "$src/model/default.pnm" ]; then
    echo "SKIP: no model/default.pnm in $src"
    exit 77
fi
exec python3 "$src/tests/soak/jitter.py" --bin "$bin"
