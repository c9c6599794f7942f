#!/usr/bin/env bash
# Builds and starts the main job on the simulated rig. Until shoulderd exists (issue 4), the main job
# is the paper's whole experiment: `shoulder-sim paper`, which prints the results table and writes
# the run files and figures under runs/.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh
cmake -S . -B build -G Ninja -DPython3_EXECUTABLE=/usr/bin/python3 >/dev/null
cmake --build build -j "$(nproc)" --target shoulder-sim
exec build/bin/shoulder-sim paper --out runs "$@"
