#!/bin/bash
# The bridge held up (SIGSTOP) while upstream streams: afterwards it still
# measures 120 fps, sends 120 frames a second and takes a cue.  The soak
# found the rate estimate stuck after such a pause (tests/soak/README.md);
# this replays that case in CTest with tests/soak/pause.py.
exec bash "$(dirname "$0")/soak/ctest.sh" pause.py
