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
  /usr/bin/python3 - "$@" <<'PY'
import os, re, sys
import xml.etree.ElementTree as ET

SRC = os.getcwd()  # test.sh runs from the source tree
MAX_LISTED = 12    # failed cases listed per ctest test; the rest are counted


def short(text, n=180):
    text = " ".join((text or "").split())
    return text if len(text) <= n else text[:n - 1] + "…"


def dash(why):
    return f" — {why}" if why else ""


def rel(path):
    return path[len(SRC) + 1:] if path.startswith(SRC + "/") else path


def parse(path):
    try:
        return ET.parse(path).getroot()
    except (OSError, ET.ParseError):
        return None


def first_line(text):
    for line in (text or "").splitlines():
        if line.strip():
            return line.strip()
    return ""


def pytest_cases(root):
    """(file::name, outcome, why) for every case of a pytest --junitxml (xunit1) report."""
    for tc in root.iter("testcase"):
        classname = tc.get("classname") or ""
        f = tc.get("file") or classname.split(".")[0] + ".py"  # pytest xunit1: always a file
        module = f[:-3].replace("/", ".") if f.endswith(".py") else ""
        cls = [c for c in (classname[len(module):] if classname.startswith(module) else classname).split(".") if c]
        name = "::".join([f, *cls, tc.get("name") or "?"])
        bad = tc.find("failure") if tc.find("failure") is not None else tc.find("error")
        if bad is not None:
            where = "error" if bad.tag == "error" else "failed"
            yield name, where, short(first_line(bad.get("message")) or first_line(bad.text))
        elif tc.find("skipped") is not None:
            yield name, "skipped", short(tc.find("skipped").get("message"))
        else:
            yield name, "passed", ""


def node_cases(root, fallback):
    """The same for node --test's junit reporter: suites nest, a case's file is in its stack."""
    def walk(el, path):
        for child in el:
            if child.tag == "testsuite":
                yield from walk(child, path + [child.get("name") or "?"])
            elif child.tag == "testcase":
                name = " > ".join(path + [child.get("name") or "?"])
                bad = child.find("failure")
                if bad is not None:
                    text = bad.text or ""
                    m = (re.search(r"file://(?:[^\s:)]*/)?(tests/[^\s:)]+\.test\.m?js):(\d+)", text)
                         or re.search(r"file://(?:[^\s:)]*/)?(tests/[^\s:)]+\.m?js):(\d+)", text))
                    f = m.group(1) if m else fallback
                    msg = re.sub(r"^\[?(\w*Error) \[ERR_TEST_FAILURE\]: ", "", first_line(text))
                    where = f":{m.group(2)}" if m else ""
                    yield f"{f}::{name}", "failed", short(f"{msg or bad.get('message')}{' (' + f + where + ')' if m else ''}")
                elif child.find("skipped") is not None:
                    yield f"{fallback}::{name}", "skipped", short(child.find("skipped").get("message"))
                else:
                    yield f"{fallback}::{name}", "passed", ""
    yield from walk(root, [])


def gtest_cases(root):
    for tc in root.iter("testcase"):
        name = f"{tc.get('classname')}.{tc.get('name')}"
        bad = tc.find("failure")
        if bad is not None:
            msg = bad.get("message") or ""
            lines = [l for l in msg.splitlines() if l.strip()]
            yield name, "failed", short(rel(lines[0]) + (": " + " | ".join(l.strip() for l in lines[1:4]) if len(lines) > 1 else ""))
        elif tc.get("result") == "skipped" or tc.find("skipped") is not None:
            yield name, "skipped", ""
        else:
            yield name, "passed", ""


def why_from_output(out):
    """The first line that says what failed, from a test's output (gtest, a sanitizer, Python)."""
    lines = out.splitlines()
    for i, l in enumerate(lines):
        if re.search(r"^(.*?):(\d+): Failure$", l):
            rest = [x.strip() for x in lines[i + 1:i + 4] if x.strip()]
            return short(rel(l[:-len(": Failure")]) + ": " + " | ".join(rest))
    for l in lines:
        if re.search(r"ERROR: (Address|Leak|Thread|UndefinedBehavior)Sanitizer|runtime error:", l):
            return short(rel(l.strip()))
    if any(l.startswith("Traceback") for l in lines):
        for l in reversed(lines):
            if re.match(r"^[\w.]+(Error|Exception|Exit|Interrupt)\b", l):
                return short(l)
    for l in lines:
        if re.search(r"\bFAIL|\bfailed\b|\berror\b|Error\b", l):
            return short(l)
    return short(next((l for l in reversed(lines) if l.strip()), ""))


def cases_of(report, name):
    root = parse(report)
    if root is None:
        return None
    if root.find(".//testcase[@result]") is not None:  # gtest's --gtest_output=xml
        return list(gtest_cases(root))
    if root.find(".//testcase[@file]") is not None:  # pytest's xunit1, tests/docs' runner
        return list(pytest_cases(root))
    return list(node_cases(root, name))


_tests = None


def writes_report(build, name):
    """Whether ctest's test NAME writes a per-case report (its command asks pytest or node for one)."""
    import json, subprocess
    global _tests
    if _tests is None:
        try:
            _tests = json.loads(subprocess.run(["ctest", "--test-dir", build, "--show-only=json-v1"],
                                               capture_output=True, text=True, timeout=60).stdout)["tests"]
        except Exception:
            _tests = []
    tests = _tests
    return any(t.get("name") == name and any("--junitxml" in a or "--test-reporter=junit" in a
                                             for a in t.get("command", [])) for t in tests)


def case_lines(cases, indent):
    out = []
    bad = [c for c in cases if c[1] in ("failed", "error")]
    for name, outcome, why in bad[:MAX_LISTED]:
        out.append(f"{indent}{name}{' (error in setup or teardown)' if outcome == 'error' else ''} — {why}")
    if len(bad) > MAX_LISTED:
        out.append(f"{indent}... and {len(bad) - MAX_LISTED} more failed cases (the report has them all)")
    return out


def ctest(build):
    """Reads ctest's own output (build/ctest.log), its JUnit report (build/ctest-junit.xml) and
    the per-case reports (build/tests/*.junit.xml); prints the status, then the details."""
    try:
        log = open(os.path.join(build, "ctest.log"), errors="replace").read()
    except OSError:
        log = ""
    outputs = {}
    root = parse(os.path.join(build, "ctest-junit.xml"))
    if root is not None:
        for tc in root.iter("testcase"):
            so = tc.find("system-out")
            outputs[tc.get("name")] = so.text if so is not None and so.text else ""
    failed = re.findall(r"^\s+\d+ - (.+?) \(([^)]*)\)\s*$", log.split("The following tests FAILED:")[1], re.M) \
        if "The following tests FAILED:" in log else []
    notrun = re.findall(r"^\s+\d+ - (.+?) \(([^)]*)\)\s*$",
                        log.split("The following tests did not run:")[1].split("The following tests FAILED:")[0], re.M) \
        if "The following tests did not run:" in log else []
    m = re.search(r"tests passed, (\d+) tests? failed out of (\d+)", log)
    total = int(m.group(2)) if m else len(outputs)
    reports = {}
    tests_dir = os.path.join(build, "tests")
    for f in sorted(os.listdir(tests_dir)) if os.path.isdir(tests_dir) else []:
        if f.endswith(".junit.xml"):
            c = cases_of(os.path.join(tests_dir, f), f[:-len(".junit.xml")])
            if c is not None:
                reports[f[:-len(".junit.xml")]] = c
    n_cases = sum(len(c) for c in reports.values())
    n_bad_cases = sum(1 for c in reports.values() for x in c if x[1] in ("failed", "error"))
    skipped_cases = [(t, x) for t, c in reports.items() for x in c if x[1] == "skipped"]
    within = f"; {n_cases} cases inside their pytest, node --test and docs runs" if n_cases else ""
    details = []
    if "No tests were found" in log:
        print(f"FAILED\tno test was found in {build}/ (a label or a regex that matches nothing?)")
        return
    if not m:
        print(f"FAILED\tctest did not finish (no summary in {build}/ctest.log){dash(why_from_output(log[-4000:]))}")
        return
    for name, reason in failed:
        if name in reports:
            bad = [x for x in reports[name] if x[1] in ("failed", "error")]
            if bad:
                details.append(f"  {name} ({reason}): {len(bad)} of {len(reports[name])} cases failed")
                details += case_lines(reports[name], "    ")
            else:
                details.append(f"  {name} ({reason}): its report has no failed case "
                               f"({len(reports[name])} cases passed); why is in its output above")
        elif writes_report(build, name):
            details.append(f"  {name} ({reason}): no per-case report (killed or crashed before writing "
                           f"{build}/tests/{name}.junit.xml){dash(why_from_output(outputs.get(name, '')))}")
        else:
            details.append(f"  {name} ({reason}){dash(why_from_output(outputs.get(name, '')))}")
    for name, reason in notrun:
        details.append(f"  {name}: did not run ({reason})")
    for t, (name, _, why) in skipped_cases[:MAX_LISTED]:
        details.append(f"  skipped in {t}: {name}{dash(why)}")
    if len(skipped_cases) > MAX_LISTED:
        details.append(f"  ... and {len(skipped_cases) - MAX_LISTED} more skipped cases")
    if failed:
        cases = f" ({n_bad_cases} of the {n_cases} cases inside their pytest, node --test and docs runs)" if n_cases else ""
        print(f"FAILED\t{len(failed)} of {total} ctest tests failed{cases}; the failed cases by name:")
    else:
        skipped = f", {len(notrun)} did not run" if notrun else ""
        skipped += f", {len(skipped_cases)} cases skipped" if skipped_cases else ""
        print(f"passed\t{total} ctest tests, all passed{within}{skipped}")
    for d in details:
        print(d)


def gtest(name, report, log, rc):
    """One gtest binary run whole (the ASan lanes): its XML report, else its log."""
    cases = cases_of(report, name) if os.path.exists(report) else None
    try:
        out = open(log, errors="replace").read()
    except OSError:
        out = ""
    if rc == "0" and cases is not None and not any(c[1] == "failed" for c in cases):
        print(f"passed\t{len(cases)} tests")
        return
    if rc == "":
        print(f"FAILED\tdid not run ({rel(log)})")
        return
    if cases is None:
        print(f"FAILED\texit {rc} before its report was written ({rel(log)}){dash(why_from_output(out))}")
        return
    bad = [c for c in cases if c[1] == "failed"]
    print(f"FAILED\texit {rc}: {len(bad)} of {len(cases)} tests failed ({rel(log)})")
    for d in case_lines(cases, "  "):
        print(d)


if __name__ == "__main__":
    {"ctest": ctest, "gtest": gtest}[sys.argv[1]](*sys.argv[2:])
PY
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
