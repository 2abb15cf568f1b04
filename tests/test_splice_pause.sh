#!/bin/bash
# The bridge held up (SIGSTOP) while upstream streams: afterwards it still
# measures 120 fps, sends 120 frames a second and takes a cue.  The soak
# found the rate estimate stuck after such a pause (tests/soak/README.md);
# this replays that case in CTest with tests/soak/pause.py.
set -u
bin=${PNB_BINARY:?PNB_BINARY not set}
src=${PNB_SOURCE_DIR:?PNB_SOURCE_DIR not set}
if [ ! -f "$src/model/default.pnm" ]; then
    echo "SKIP: no model/default.pnm in $src"
    exit 77
fi
exec python3 "$src/tests/soak/pause.py" --bin "$bin"
