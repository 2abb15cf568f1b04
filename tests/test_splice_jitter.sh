#!/bin/bash
# Bunched upstream frames (every 5th held back and sent with the next) do
# not move the splicer's measured rate off 120 fps; tests/soak/jitter.py.
exec bash "$(dirname "$0")/soak/ctest.sh" jitter.py
