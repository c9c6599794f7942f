#!/usr/bin/env bash
# Installs what is missing, configures, builds and runs every test; prints ctest's summary.
#   scripts/test.sh             Release build in build/, all tests
#   scripts/test.sh --sanitize  ASan+UBSan build in build-asan/ (safety tests), TSan in build-tsan/
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh

JOBS=${JOBS:-$(nproc)}
STRICT=OFF
[[ "${CI:-}" == "true" ]] && STRICT=ON

configure_build() {  # dir, extra cmake args...
  local dir=$1; shift
  cmake -S . -B "$dir" -G Ninja -DHASEL_STRICT=$STRICT -DPython3_EXECUTABLE=/usr/bin/python3 "$@" >/dev/null
  cmake --build "$dir" -j "$JOBS"
}

if [[ "${1:-}" == "--sanitize" ]]; then
  configure_build build-asan -DCMAKE_BUILD_TYPE=RelWithDebInfo -DHASEL_SANITIZE=address,undefined -DHASEL_BUILD_BENCH=OFF
  UBSAN_OPTIONS=halt_on_error=1:print_stacktrace=1 ctest --test-dir build-asan -L 'safety|unit' --output-on-failure -j "$JOBS"
  configure_build build-tsan -DCMAKE_BUILD_TYPE=RelWithDebInfo -DHASEL_SANITIZE=thread -DHASEL_BUILD_BENCH=OFF
  ctest --test-dir build-tsan -L 'safety|unit' --output-on-failure -j "$JOBS"
  exit 0
fi

configure_build build
ctest --test-dir build --output-on-failure -j "$JOBS"
