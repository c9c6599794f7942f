#!/usr/bin/python3
"""The results of one scripts/test.sh step, for its summary (issue 15, "tests that say what failed").
The first line printed is STATUS<tab>WHY, then the details: every failed case by file::name with
its first failure line, from ctest's JUnit report and the per-case reports of the pytest, node
--test and docs runs (build/tests/<ctest name>.junit.xml), or from one gtest binary's XML.

    scripts/test_results.py ctest BUILD_DIR
    scripts/test_results.py gtest NAME XML LOG RC
"""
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
