#!/usr/bin/env bash
# Installs what is missing, configures, builds and runs every test, then prints one summary.
#   scripts/test.sh             Release build in build/, all tests (ctest), then the QTM fuzz step
#   scripts/test.sh --sanitize  ASan+UBSan build in build-asan/ (safety tests), TSan in build-tsan/
#   scripts/test.sh --qtm-fuzz  only the QTM parser's fuzz target (HASEL_QTM_FUZZ=0 leaves it out of
#                               the default run)
#   scripts/test.sh --asan      what CI adds: clang ASan+UBSan build in build-asan/ of the unit and
#                               safety tests (run) and the service's request fuzzer (run for
#                               FUZZ_SECONDS)
# When clang++ is present, the QTM packet parser's libFuzzer target (tests/fuzz) also runs for
# FUZZ_SECONDS (default 20) from its seed corpus; a crash fails the run.
#
# Every step that can run runs: a failed ctest does not skip the fuzz step, a failed ASan binary
# does not skip the next one. The end is one summary, a line per step (passed, FAILED or skipped,
# and why), with every failed test case by name: ctest's own tests, and inside the ctest tests
# that run a whole pytest or node --test file, each case from its JUnit report
# (build/tests/<ctest name>.junit.xml, tests/CMakeLists.txt). The exit status is 1 if any step
# failed. HASEL_SUMMARY_FILE=F also writes the summary to F (.ci/run gathers its runs' summaries).
set -uo pipefail  # no -e: a failing step is recorded and the next one still runs
cd "$(dirname "$0")/.."
trap 'echo; echo "scripts/test.sh: interrupted"; exit 130' INT TERM

JOBS=${JOBS:-$(nproc)}
STRICT=OFF
[[ "${CI:-}" == "true" ]] && STRICT=ON

# ---- the summary ------------------------------------------------------------------------------
step_names=() step_status=() step_why=()
# record NAME passed|FAILED|skipped WHY [DETAIL LINES...]: the detail lines print indented below.
record() {
  local name=$1 status=$2 why=$3; shift 3
  step_names+=("$name") step_status+=("$status")
  local detail=$why line
  for line in "$@"; do detail+=$'\n'"$line"; done
  step_why+=("$detail")
}
# record_from NAME RC < results' output: the status, tab, why on its first line, details below.
# If it could not be read (the summary's own error is on stderr), the step's exit status decides.
record_from() {
  local name=$1 out first status why
  out=$(cat)
  first=${out%%$'\n'*}
  status=${first%%$'\t'*} why=${first#*$'\t'}
  if [[ "$status" != passed && "$status" != FAILED && "$status" != skipped ]]; then
    [[ "$2" == 0 ]] && status=passed || status=FAILED
    why="exit status $2 (its results could not be read for the summary)" out=""
  fi
  local rest=()
  [[ "$out" == *$'\n'* ]] && mapfile -t rest <<<"${out#*$'\n'}"
  record "$name" "$status" "$why" "${rest[@]}"
}
print_summary() {  # title
  local i failed=() text width=0 pad line
  for i in "${!step_names[@]}"; do (( ${#step_names[$i]} > width )) && width=${#step_names[$i]}; done
  printf -v pad '%*s' $((width + 4)) ''
  text="== $1: summary =="$'\n'
  for i in "${!step_names[@]}"; do
    local why=${step_why[$i]} first rest=""
    first=${why%%$'\n'*}
    [[ "$why" == *$'\n'* ]] && rest=${why#*$'\n'}
    printf -v line '  %-*s  %s%s' "$width" "${step_names[$i]}" "${step_status[$i]}" "${first:+ — $first}"
    text+=$line$'\n'
    if [[ -n "$rest" ]]; then
      while IFS= read -r line; do text+="$pad$line"$'\n'; done <<<"$rest"
    fi
    [[ "${step_status[$i]}" == FAILED ]] && failed+=("${step_names[$i]}")
  done
  local skipped=0
  for i in "${!step_status[@]}"; do [[ "${step_status[$i]}" == skipped ]] && skipped=$((skipped + 1)); done
  if (( ${#failed[@]} )); then text+="== FAILED: ${failed[*]} =="
  elif (( skipped )); then text+="== passed ($skipped skipped: why is above) =="
  else text+="== passed =="; fi
  printf '\n%s\n' "$text"
  [[ -n "${HASEL_SUMMARY_FILE:-}" ]] && printf '%s\n' "$text" >"$HASEL_SUMMARY_FILE"
  (( ${#failed[@]} == 0 ))
}

# The results of a step, read for the summary: its first line is STATUS<tab>WHY, then the details.
#   results ctest BUILD_DIR          ctest's log, its JUnit report and the per-case reports
#   results gtest NAME XML LOG RC    one gtest binary run whole (the ASan lanes)
results() {
  /usr/bin/python3 scripts/test_results.py "$@"
}

# ---- the steps --------------------------------------------------------------------------------
build_error() {  # build.log: the first failed edge's first error line, and the log's name
  local edge err
  edge=$(grep -m1 -E '^FAILED: ' "$1" | cut -d' ' -f2)
  # ninja prints FAILED: TARGET, then the command, then its output.
  err=$(awk '/^FAILED: /{f=1; getline; next} f && /(error|Error)[: ]|undefined reference/{print; exit}' "$1" | cut -c1-160)
  echo "${edge:-?}: ${err:-see above} ($1)"
}
configure_build() {  # dir, extra cmake args...: the build's output also goes to DIR/build.log
  local dir=$1; shift
  cmake -S . -B "$dir" -G Ninja -DHASEL_STRICT=$STRICT -DPython3_EXECUTABLE=/usr/bin/python3 "$@" >/dev/null \
    || { build_why="cmake could not configure $dir/ (its error is above)"; return 1; }
  cmake --build "$dir" -j "$JOBS" 2>&1 | tee "$dir/build.log"
  (( PIPESTATUS[0] == 0 )) && return 0
  build_why="the build of $dir/ failed: $(build_error "$dir/build.log")"
  return 1
}
build_step() {  # step name, dir, cmake args...: records the step; its status is the build's
  local name=$1 dir=$2; shift 2
  build_why=""
  if configure_build "$dir" "$@"; then record "$name" passed "$dir/"; else record "$name" FAILED "$build_why"; return 1; fi
}
ctest_step() {  # step name, dir, ctest args...
  local name=$1 dir=$2; shift 2
  rm -f "$dir"/tests/*.junit.xml "$dir/ctest-junit.xml"  # no earlier run's reports
  # --output-junit: every test's output, for the summary's first failure line of a gtest case.
  ctest --test-dir "$dir" --output-on-failure -j "$JOBS" --output-junit ctest-junit.xml "$@" 2>&1 | tee "$dir/ctest.log"
  local rc=${PIPESTATUS[0]}
  record_from "$name" "$rc" < <(results ctest "$dir")
  # Whatever the reports say, ctest's exit status decides.
  if (( rc != 0 )) && [[ "${step_status[-1]}" != FAILED ]]; then step_status[-1]=FAILED; step_why[-1]="ctest exited $rc; ${step_why[-1]}"; fi
}

qtm_fuzz() {
  if [[ "${HASEL_QTM_FUZZ:-1}" != 1 ]]; then
    record fuzz skipped "HASEL_QTM_FUZZ=${HASEL_QTM_FUZZ} (CI runs it beside the ASan build: scripts/test.sh --qtm-fuzz)"
    return
  fi
  if ! command -v clang++ >/dev/null 2>&1; then
    record fuzz skipped "clang++ not found; the QTM parser's fuzz target needs it (scripts/setup.sh installs clang)"
    return
  fi
  mkdir -p build-fuzz
  if ! clang++ -std=c++20 -O1 -g -fsanitize=fuzzer,address,undefined -fno-sanitize-recover=undefined \
      -Idrivers/qtm/include -Idrivers/include -Icommon/include -isystem /usr/include/eigen3 \
      drivers/qtm/src/protocol.cpp tests/fuzz/qtm_packet_fuzz.cpp -o build-fuzz/qtm_packet_fuzz; then
    record fuzz FAILED "clang++ could not build the QTM parser's fuzz target (its errors are above)"
    return
  fi
  rm -rf build-fuzz/corpus && cp -r tests/fuzz/corpus build-fuzz/corpus
  if build-fuzz/qtm_packet_fuzz -max_total_time="${FUZZ_SECONDS:-20}" -print_final_stats=1 build-fuzz/corpus 2>build-fuzz/fuzz.log; then
    record fuzz passed "$(grep -E '^stat::number_of_executed_units' build-fuzz/fuzz.log | awk '{print $2}') inputs through the QTM packet parser, no crash"
  else
    tail -40 build-fuzz/fuzz.log
    record fuzz FAILED "the QTM packet parser crashed: $(grep -m1 -E 'ERROR: |runtime error:|deadly signal' build-fuzz/fuzz.log | cut -c1-140) (build-fuzz/fuzz.log, the crashing input beside it)"
  fi
}

asan() {
  # clang, so the same instrumented libraries serve the gtest binaries and libFuzzer's target.
  # Warnings as errors stay with the gcc build (clang warns differently).
  # -O1 and line tables only: ASan's usual build, symbolized stack traces with file and line, and
  # much less to compile and link than RelWithDebInfo's full -O2 -g (CI's 20-minute budget).
  local bins=(unit_tests service_unit_tests qtm_unit_tests safety_tests) t
  mkdir -p build-asan
  build_why=""
  if ! CC=clang CXX=clang++ cmake -S . -B build-asan -G Ninja -DHASEL_STRICT=OFF -DPython3_EXECUTABLE=/usr/bin/python3 \
      -DCMAKE_BUILD_TYPE=None "-DCMAKE_CXX_FLAGS=-O1 -gline-tables-only" \
      -DHASEL_SANITIZE=address,undefined -DHASEL_FUZZ=ON -DHASEL_BUILD_BENCH=OFF >/dev/null; then
    record asan-build FAILED "cmake could not configure build-asan/ (its error is above)"
  else
    cmake --build build-asan -j "$JOBS" --target "${bins[@]}" service_request_fuzz 2>&1 | tee build-asan/build.log
    if (( PIPESTATUS[0] == 0 )); then record asan-build passed "build-asan/ (clang, ASan+UBSan)"
    else record asan-build FAILED "the build failed: $(build_error build-asan/build.log)"; fi
  fi
  if [[ "${step_status[-1]}" != passed ]]; then
    for t in "${bins[@]}"; do record "asan:$t" skipped "the ASan build failed"; done
    record request-fuzz skipped "the ASan build failed"
    return
  fi
  export UBSAN_OPTIONS=halt_on_error=1:print_stacktrace=1 ASAN_OPTIONS=detect_leaks=1
  # Each binary in one process (ctest would start one per test, and every safety test's process
  # would calibrate the simulated rig again, which under ASan takes a minute). Two lanes side by
  # side, one per core (CI's 20-minute budget): safety_tests alone takes as long as the rest.
  # A lane runs its next binary after a failed one; each leaves its log, XML report and status.
  lane() {
    for t in "$@"; do
      build-asan/bin/$t --gtest_brief=1 --gtest_output=xml:build-asan/$t.gtest.xml >build-asan/$t.log 2>&1
      echo $? >build-asan/$t.rc
    done
  }
  for t in "${bins[@]}"; do rm -f build-asan/$t.{log,rc,gtest.xml}; done  # no earlier run's results
  lane safety_tests qtm_unit_tests & local lane_a=$!
  lane unit_tests service_unit_tests & local lane_b=$!
  wait $lane_a; wait $lane_b
  for t in "${bins[@]}"; do
    local rc=""; [[ -f build-asan/$t.rc ]] && rc=$(<build-asan/$t.rc)
    [[ "$rc" == 0 ]] || tail -80 build-asan/$t.log 2>/dev/null
    record_from "asan:$t" "${rc:-?}" < <(results gtest "$t" build-asan/$t.gtest.xml build-asan/$t.log "$rc")
  done
  rm -rf build-asan/request_corpus && cp -r tests/fuzz/request_corpus build-asan/request_corpus
  # Leaks are off for the fuzzer: the rig and its server live for the whole process by design.
  if ASAN_OPTIONS=detect_leaks=0 build-asan/bin/service_request_fuzz -max_total_time="${FUZZ_SECONDS:-20}" -timeout=10 \
      -print_final_stats=1 build-asan/request_corpus >build-asan/request_fuzz.log 2>&1; then
    record request-fuzz passed "$(grep -E '^stat::number_of_executed_units' build-asan/request_fuzz.log | awk '{print $2}') requests through the service in process, no crash"
  else
    tail -60 build-asan/request_fuzz.log
    record request-fuzz FAILED "a request crashed or hung shoulderd's service: $(grep -m1 -E 'ERROR: |runtime error:|deadly signal|timeout after' build-asan/request_fuzz.log | cut -c1-140) (build-asan/request_fuzz.log)"
  fi
}

# ---- what runs --------------------------------------------------------------------------------
mode=${1:-}
case "$mode" in
  ""|--qtm-fuzz|--asan|--sanitize) ;;
  *) echo "scripts/test.sh: unknown option '$mode' (--sanitize, --qtm-fuzz, --asan or none)" >&2; exit 2 ;;
esac
if scripts/setup.sh; then record setup passed ""; else record setup FAILED "scripts/setup.sh failed (above); the steps below still ran"; fi

case "$mode" in
  --qtm-fuzz)  # only the QTM parser's fuzz target (CI runs it beside the ASan build)
    HASEL_QTM_FUZZ=1 qtm_fuzz
    print_summary "scripts/test.sh --qtm-fuzz"; exit ;;
  --asan)
    asan
    print_summary "scripts/test.sh --asan"; exit ;;
  --sanitize)
    for v in asan:address,undefined tsan:thread; do
      if build_step "${v%%:*}-build" "build-${v%%:*}" -DCMAKE_BUILD_TYPE=RelWithDebInfo -DHASEL_SANITIZE=${v#*:} -DHASEL_BUILD_BENCH=OFF; then
        UBSAN_OPTIONS=halt_on_error=1:print_stacktrace=1 ctest_step "${v%%:*}-ctest" "build-${v%%:*}" -L 'safety|unit'
      else
        record "${v%%:*}-ctest" skipped "its build failed"
      fi
    done
    print_summary "scripts/test.sh --sanitize"; exit ;;
esac

# CI builds no benchmarks: it runs none, and they were 3 % of its build (the 20-minute budget;
# docs/PERFORMANCE.md, "CI"). A developer's scripts/test.sh builds them.
BENCH=ON
[[ "${CI:-}" == "true" ]] && BENCH=OFF
if build_step build build -DHASEL_BUILD_BENCH=$BENCH; then
  ctest_step ctest build
else
  record ctest skipped "the build failed: no test ran on a partial build"
fi
qtm_fuzz
print_summary "scripts/test.sh"
