#!/usr/bin/python3
"""Checks the docs' countable claims against the code, so that they cannot drift.

- The fault codes: the FaultCode enum (safety/include/hasel/safety/fault.h, without kNone), its
  kNumFaultCodes, to_string's names (safety/src/fault.cpp), docs/SAFETY.md's table of checks (one
  row per code, the same names) and every "N fault codes" in README.md and docs/ agree.
- shoulder-sim: the estimators are written by `calibrate` (README.md says so; the code is
  experiments/src/main.cpp): `paper` must not be said to write them.

Usage: check_claims.py [--source-dir DIR] (ctest: docs.claims, label docs)
"""
import argparse
import pathlib
import re
import sys


def fault_codes(src):
    header = (src / "safety/include/hasel/safety/fault.h").read_text()
    enum = re.search(r"enum class FaultCode\b[^{]*\{(.*?)\};", header, re.S).group(1)
    enum = re.sub(r"//[^\n]*", "", enum)
    members = [m for m in re.findall(r"\b(k\w+)\s*(?:=\s*\d+\s*)?,?", enum)]
    num = int(re.search(r"kNumFaultCodes\s*=\s*(\d+)", header).group(1))
    names = dict(re.findall(r"case FaultCode::(k\w+):\s*return \"(\w+)\";", (src / "safety/src/fault.cpp").read_text()))
    return members, num, names


def safety_table(src):
    """The fault codes named in docs/SAFETY.md's table of checks (the `| fault code |` table)."""
    rows, inside = [], False
    for line in (src / "docs/SAFETY.md").read_text().splitlines():
        if line.startswith("| fault code |"):
            inside = True
            continue
        if inside:
            if not line.startswith("|"):
                break
            m = re.match(r"^\| `(\w+)` \|", line)
            if m:
                rows.append(m.group(1))
    return rows


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--source-dir", type=pathlib.Path, default=pathlib.Path(__file__).resolve().parents[2])
    src = ap.parse_args().source_dir.resolve()
    problems = []

    members, num, names = fault_codes(src)
    codes = [m for m in members if m != "kNone"]
    n = len(codes)
    if num != len(members):
        problems.append(f"fault.h: kNumFaultCodes = {num}, but FaultCode has {len(members)} members (kNone included)")
    missing = [m for m in members if m not in names]
    if missing:
        problems.append(f"fault.cpp: to_string has no name for {', '.join(missing)}")
    table = safety_table(src)
    wanted = {names[m] for m in codes if m in names}
    if sorted(table) != sorted(wanted):
        extra, lacking = sorted(set(table) - wanted), sorted(wanted - set(table))
        dup = sorted({t for t in table if table.count(t) > 1})
        problems.append(f"docs/SAFETY.md's table of checks: {len(table)} rows for {n} codes"
                        + (f"; not codes: {', '.join(extra)}" if extra else "")
                        + (f"; missing: {', '.join(lacking)}" if lacking else "")
                        + (f"; twice: {', '.join(dup)}" if dup else ""))
    said = []
    for doc in [src / "README.md", *sorted((src / "docs").glob("*.md"))]:
        for lineno, line in enumerate(doc.read_text().splitlines(), 1):
            for m in re.finditer(r"\b(\d+) fault codes\b", line):
                said.append((doc.relative_to(src), lineno, int(m.group(1))))
    if not said:
        problems.append("README.md no longer says how many fault codes there are (the count this test keeps true)")
    for doc, lineno, k in said:
        if k != n:
            problems.append(f"{doc}:{lineno}: says {k} fault codes; safety/include/hasel/safety/fault.h has {n}")

    readme = (src / "README.md").read_text()
    main_cpp = (src / "experiments/src/main.cpp").read_text()
    if not re.search(r'cmd == "calibrate"\)\s*\{[^}]*estimator-lock-in\.json', main_cpp, re.S):
        problems.append("experiments/src/main.cpp: the estimators are no longer written by calibrate alone; "
                        "README.md's 'The paper's experiment in virtual time' says they are")
    if re.search(r"shoulder-sim paper[^`]*`[^.]*writes[^.]*estimator", readme, re.S):
        problems.append("README.md says `shoulder-sim paper` writes the estimators; only `calibrate` does")

    for p in problems:
        print("FAIL " + p)
    if not problems:
        print(f"ok   {n} fault codes in fault.h, fault.cpp, docs/SAFETY.md's table and "
              f"{', '.join(f'{d}:{l}' for d, l, _ in said)}; the estimators are calibrate's")
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
