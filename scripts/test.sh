#!/usr/bin/env bash
# Installs what is missing, configures, builds and runs every test; prints ctest's summary.
#   scripts/test.sh             Release build in build/, all tests
#   scripts/test.sh --sanitize  ASan+UBSan build in build-asan/ (safety tests), TSan in build-tsan/
#   scripts/test.sh --qtm-fuzz  only the QTM parser's fuzz target (HASEL_QTM_FUZZ=0 leaves it out of
#                               the default run)
#   scripts/test.sh --asan      what CI adds: clang ASan+UBSan build in build-asan/ of the unit and
#                               safety tests (run) and the service's request fuzzer (run for
#                               FUZZ_SECONDS)
# When clang++ is present, the QTM packet parser's libFuzzer target (tests/fuzz) also runs for
# FUZZ_SECONDS (default 20) from its seed corpus; a crash fails the run.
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

qtm_fuzz() {
  if command -v clang++ >/dev/null 2>&1; then
    mkdir -p build-fuzz
    clang++ -std=c++20 -O1 -g -fsanitize=fuzzer,address,undefined -fno-sanitize-recover=undefined \
      -Idrivers/qtm/include -Idrivers/include -Icommon/include -isystem /usr/include/eigen3 \
      drivers/qtm/src/protocol.cpp tests/fuzz/qtm_packet_fuzz.cpp -o build-fuzz/qtm_packet_fuzz
    rm -rf build-fuzz/corpus && cp -r tests/fuzz/corpus build-fuzz/corpus
    build-fuzz/qtm_packet_fuzz -max_total_time="${FUZZ_SECONDS:-20}" -print_final_stats=1 build-fuzz/corpus 2>build-fuzz/fuzz.log \
      || { tail -40 build-fuzz/fuzz.log; echo "fuzz: the QTM packet parser crashed (build-fuzz/fuzz.log)"; exit 1; }
    echo "fuzz: $(grep -E '^stat::number_of_executed_units' build-fuzz/fuzz.log | awk '{print $2}') inputs through the QTM packet parser, no crash"
  else
    echo "fuzz: clang++ not found; the QTM parser's fuzz target was skipped"
  fi
}

if [[ "${1:-}" == "--qtm-fuzz" ]]; then  # only the QTM parser's fuzz target (CI runs it beside the ASan build)
  qtm_fuzz
  exit 0
fi

if [[ "${1:-}" == "--asan" ]]; then
  # clang, so the same instrumented libraries serve the gtest binaries and libFuzzer's target.
  # Warnings as errors stay with the gcc build (clang warns differently).
  # -O1 and line tables only: ASan's usual build, symbolized stack traces with file and line, and
  # much less to compile and link than RelWithDebInfo's full -O2 -g (CI's 20-minute budget).
  CC=clang CXX=clang++ cmake -S . -B build-asan -G Ninja -DHASEL_STRICT=OFF -DPython3_EXECUTABLE=/usr/bin/python3 \
    -DCMAKE_BUILD_TYPE=None "-DCMAKE_CXX_FLAGS=-O1 -gline-tables-only" \
    -DHASEL_SANITIZE=address,undefined -DHASEL_FUZZ=ON -DHASEL_BUILD_BENCH=OFF >/dev/null
  cmake --build build-asan -j "$JOBS" --target unit_tests safety_tests service_unit_tests qtm_unit_tests service_request_fuzz
  export UBSAN_OPTIONS=halt_on_error=1:print_stacktrace=1 ASAN_OPTIONS=detect_leaks=1
  # Each binary in one process (ctest would start one per test, and every safety test's process
  # would calibrate the simulated rig again, which under ASan takes a minute). Two lanes side by
  # side, one per core (CI's 20-minute budget): safety_tests alone takes as long as the rest.
  lane() { for t in "$@"; do build-asan/bin/$t --gtest_brief=1 >build-asan/$t.log 2>&1 || return 1; done; }
  rm -f build-asan/{unit_tests,service_unit_tests,qtm_unit_tests,safety_tests}.log  # no earlier run's PASSED line
  lane safety_tests qtm_unit_tests & lane_a=$!
  lane unit_tests service_unit_tests & lane_b=$!
  rc_a=0; rc_b=0
  wait $lane_a || rc_a=$?
  wait $lane_b || rc_b=$?
  for t in unit_tests service_unit_tests qtm_unit_tests safety_tests; do
    if grep -qE '^\[  PASSED  \]' build-asan/$t.log 2>/dev/null && ! grep -qE '^\[  FAILED  \]' build-asan/$t.log; then
      echo "asan: $(grep -E '^\[  PASSED  \]' build-asan/$t.log) ($t)"
    else
      tail -80 build-asan/$t.log 2>/dev/null; echo "asan: $t failed or did not run (build-asan/$t.log)"; exit 1
    fi
  done
  [[ $rc_a == 0 && $rc_b == 0 ]] || { echo "asan: a lane failed (lanes: $rc_a, $rc_b)"; exit 1; }
  rm -rf build-asan/request_corpus && cp -r tests/fuzz/request_corpus build-asan/request_corpus
  # Leaks are off for the fuzzer: the rig and its server live for the whole process by design.
  ASAN_OPTIONS=detect_leaks=0 build-asan/bin/service_request_fuzz -max_total_time="${FUZZ_SECONDS:-20}" -timeout=10 \
    -print_final_stats=1 build-asan/request_corpus >build-asan/request_fuzz.log 2>&1 \
    || { tail -60 build-asan/request_fuzz.log; echo "fuzz: a request crashed or hung shoulderd's service (build-asan/request_fuzz.log)"; exit 1; }
  echo "fuzz: $(grep -E '^stat::number_of_executed_units' build-asan/request_fuzz.log | awk '{print $2}') requests through the service in process, no crash"
  exit 0
fi

if [[ "${1:-}" == "--sanitize" ]]; then
  configure_build build-asan -DCMAKE_BUILD_TYPE=RelWithDebInfo -DHASEL_SANITIZE=address,undefined -DHASEL_BUILD_BENCH=OFF
  UBSAN_OPTIONS=halt_on_error=1:print_stacktrace=1 ctest --test-dir build-asan -L 'safety|unit' --output-on-failure -j "$JOBS"
  configure_build build-tsan -DCMAKE_BUILD_TYPE=RelWithDebInfo -DHASEL_SANITIZE=thread -DHASEL_BUILD_BENCH=OFF
  ctest --test-dir build-tsan -L 'safety|unit' --output-on-failure -j "$JOBS"
  exit 0
fi

# CI builds no benchmarks: it runs none, and they were 3 % of its build (the 20-minute budget;
# docs/PERFORMANCE.md, "CI"). A developer's scripts/test.sh builds them.
BENCH=ON
[[ "${CI:-}" == "true" ]] && BENCH=OFF
configure_build build -DHASEL_BUILD_BENCH=$BENCH
ctest --test-dir build --output-on-failure -j "$JOBS"


if [[ "${HASEL_QTM_FUZZ:-1}" == 1 ]]; then
  qtm_fuzz
fi
