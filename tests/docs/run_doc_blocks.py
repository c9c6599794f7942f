#!/usr/bin/python3
"""Runs every command block of the docs that is marked runnable, and checks its output's shape.

The marking (README.md, "Docs that are tested"): HTML comments on the lines right above a fenced
block, which Markdown renders as nothing:

    <!-- runnable -->                 run this block (sh, bash, python, or a `$ ` transcript)
    <!-- runnable: shoulderd -->      ... against a shoulderd on the simulated rig (see below)
    <!-- expect: REGEX -->            its stdout+stderr must match REGEX (Python re, MULTILINE,
                                      searched anywhere); as many as needed
    <!-- expect-file: PATH -->        after it, PATH exists (relative to where it ran)
    ```sh
    ...
    ```

- A ```sh or ```bash block runs as one bash script (`set -e`; its `#` comments stay comments).
  A block whose lines start with `$ ` is a transcript: the `$ ` lines run, the rest is the shown
  output and is not compared (the expect lines say what must hold). A ```python block runs as a
  file with /usr/bin/python3.
- Each block runs in a fresh directory that looks like the source tree: `build` is the build
  directory and every other top-level directory links to the source's, so the docs' own paths
  (`build/bin/shoulder-sim`, `config/faults/...`) work and what a block writes (`runs/`) goes
  nowhere near the checkout. PATH starts with the build's bin/ (bare `shoulderctl`), PYTHONPATH
  is clients/python and build/python, as README's first script exports.
- `shoulderd`: one shoulderd for the whole run, on the simulated rig at --time-scale 20 on a free
  loopback port (as tests/integration/conftest.py starts it); it is started first and the blocks
  without it run while it calibrates. In such a block `127.0.0.1:50051` and `127.0.0.1:PORT` are
  its address, `shoulderctl` gets `--target` it, and a line that starts shoulderd itself
  (`build/bin/shoulderd ...`) is not run: this shoulderd stands for it.
- Options after `runnable:` are space-separated: `shoulderd`, `timeout=S` (default 30 s), `exit=N`
  (the expected exit status, default 0).
- Mark only blocks that run in CI in seconds: not ones that need hardware, a browser or a
  terminal, or that run for minutes (scripts/run.sh, scripts/test.sh, `shoulder-sim paper`).

Usage: run_doc_blocks.py --build-dir build [--junitxml R.xml] FILE.md... (ctest: docs.blocks,
label docs; the report, a case per block, is what scripts/test.sh's summary names a failed one by)
"""
import argparse
import os
import pathlib
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import xml.etree.ElementTree as ET

FENCE = re.compile(r"^```(\w*)\s*$")
COMMENT = re.compile(r"^<!--\s*(runnable|expect|expect-file)\s*(?::\s*(.*?))?\s*-->\s*$")
RUNNABLE_LANGS = {"sh", "bash", "console", "", "python"}


class Block:
    def __init__(self, path, line, lang, body, options, expects, files):
        self.path, self.line, self.lang, self.body = path, line, lang, body
        self.options, self.expects, self.files = options, expects, files
        self.needs_shoulderd = "shoulderd" in options
        self.timeout_s = float(options.get("timeout", 30))
        self.exit = int(options.get("exit", 0))

    def where(self):
        return f"{self.path}:{self.line}"


def blocks_of(path, rel):
    """Every fenced block of PATH with a runnable marker right above it; a marker that is not
    right above a runnable block is an error (it would silently test nothing)."""
    lines = path.read_text().splitlines()
    found, errors, i = [], [], 0
    while i < len(lines):
        m = FENCE.match(lines[i])
        if not m:
            i += 1
            continue
        start, lang = i, m.group(1)
        j = i + 1
        while j < len(lines) and not lines[j].startswith("```"):
            j += 1
        body = lines[start + 1:j]
        k, marks = start - 1, []
        while k >= 0 and COMMENT.match(lines[k]):
            marks.insert(0, COMMENT.match(lines[k]).groups())
            k -= 1
        if marks:
            kinds = [kind for kind, _ in marks]
            if "runnable" not in kinds:
                errors.append(f"{rel}:{start + 1}: expect lines without <!-- runnable --> above the block")
            elif lang not in RUNNABLE_LANGS:
                errors.append(f"{rel}:{start + 1}: a runnable block must be sh, bash, python or a transcript, not {lang}")
            else:
                options = {}
                for kind, arg in marks:
                    if kind == "runnable" and arg:
                        for word in arg.split():
                            key, _, value = word.partition("=")
                            options[key] = value or True
                expects = [arg for kind, arg in marks if kind == "expect"]
                files = [arg for kind, arg in marks if kind == "expect-file"]
                for e in expects:
                    try:
                        re.compile(e)
                    except re.error as err:
                        errors.append(f"{rel}:{start + 1}: expect /{e}/ is not a regex: {err}")
                found.append(Block(rel, start + 1, lang, body, options, expects, files))
        i = j + 1
    # A marker followed by something other than a fence tests nothing: say so.
    for n, line in enumerate(lines):
        if COMMENT.match(line) and n + 1 < len(lines) and not (COMMENT.match(lines[n + 1]) or FENCE.match(lines[n + 1])):
            errors.append(f"{rel}:{n + 1}: a marker that is not right above a fenced block")
    return found, errors


def script_of(block, target):
    """The block as the file to run, and the interpreter."""
    body = block.body
    if block.lang == "python":
        text = "\n".join(body)
        if target:
            text = text.replace("127.0.0.1:50051", target).replace("127.0.0.1:PORT", target)
        return text + "\n", ["/usr/bin/python3"]
    if any(l.startswith("$ ") for l in body):  # a transcript: the prompt lines are the commands
        body = [l[2:] for l in body if l.startswith("$ ")]
    out = ["set -e"]
    for l in body:
        if target:
            if re.match(r"^\s*(build/bin/)?shoulderd\b", l):
                out.append(f"# (the runner's shoulderd at {target} stands for:) {l}")
                continue
            l = l.replace("127.0.0.1:50051", target).replace("127.0.0.1:PORT", target)
            if "--target" not in l:
                l = re.sub(r"(^|[\s;&|(])((?:build/bin/)?shoulderctl)(?=\s|$)", rf"\1\2 --target {target}", l)
        out.append(l)
    return "\n".join(out) + "\n", ["/bin/bash"]


def workdir(root, source, build, n):
    d = root / f"block{n}"
    d.mkdir()
    # Directories only: a file a user left at the top (README's first.py writes lemniscate.csv)
    # must not be what a block finds, or writes through.
    for entry in source.iterdir():
        if not entry.is_dir() or entry.name in (".git", "runs") or entry.name.startswith("build"):
            continue
        (d / entry.name).symlink_to(entry)
    (d / "build").symlink_to(build)
    return d


class Shoulderd:
    def __init__(self, binary, runs_dir):
        self.proc = subprocess.Popen([str(binary), "--listen", "127.0.0.1:0", "--time-scale", "20",
                                      "--runs-dir", str(runs_dir)],
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.target = None

    def wait_listening(self, timeout_s=60):
        deadline = time.time() + timeout_s
        while self.target is None and time.time() < deadline:
            line = self.proc.stdout.readline()
            if not line:
                raise RuntimeError("shoulderd exited: " + self.proc.stderr.read()[-2000:])
            if line.startswith("listening on "):
                self.target = line.split()[-1]
        if self.target is None:
            raise RuntimeError("shoulderd did not print 'listening on'")
        return self.target

    def stop(self):
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


def run_block(block, cwd, env, target):
    script, interpreter = script_of(block, target)
    f = cwd / (".block.py" if block.lang == "python" else ".block.sh")
    f.write_text(script)
    t0 = time.monotonic()
    # Its own session, so that a timeout ends whatever the block started, not only its shell.
    p = subprocess.Popen([*interpreter, str(f)], cwd=cwd, env=env, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                         stderr=subprocess.STDOUT, text=True, start_new_session=True)
    try:
        out, _ = p.communicate(timeout=block.timeout_s)
        rc = p.returncode
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGKILL)
        out, _ = p.communicate()
        return [f"did not finish in {block.timeout_s:g} s"], out, time.monotonic() - t0
    problems = []
    if rc != block.exit:
        problems.append(f"exit status {rc}, expected {block.exit}")
    for e in block.expects:
        if not re.search(e, out, re.M):
            problems.append(f"output does not match /{e}/")
    for name in block.files:
        if not (cwd / name).exists():
            problems.append(f"{name} was not written")
    return problems, out, time.monotonic() - t0


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--build-dir", required=True, type=pathlib.Path)
    ap.add_argument("--source-dir", type=pathlib.Path, default=pathlib.Path(__file__).resolve().parents[2])
    ap.add_argument("--junitxml", type=pathlib.Path, help="also write a JUnit report, a case per block")
    ap.add_argument("files", nargs="+", help="Markdown files, relative to the source dir")
    a = ap.parse_args()
    source, build = a.source_dir.resolve(), a.build_dir.resolve()
    t_start = time.monotonic()

    blocks, errors = [], []
    for name in a.files:
        b, e = blocks_of(source / name, name)
        blocks += b
        errors += e
    if errors:
        print("\n".join(errors))
        return 1
    if not blocks:
        print("no runnable blocks in " + ", ".join(a.files) + ": a marker was lost?")
        return 1

    env = dict(os.environ)
    env["PATH"] = f"{build / 'bin'}:{env.get('PATH', '/usr/bin:/bin')}"
    env["PYTHONPATH"] = f"{source / 'clients' / 'python'}:{build / 'python'}"
    env["MPLBACKEND"] = "Agg"
    env.pop("HASEL_SHOULDER_TOKEN", None)

    root = pathlib.Path(tempfile.mkdtemp(prefix="hasel-docs-"))
    daemon = Shoulderd(build / "bin" / "shoulderd", root / "shoulderd-runs") \
        if any(b.needs_shoulderd for b in blocks) else None
    failed = 0
    suite = ET.Element("testsuite", name="docs")
    try:
        # The blocks without shoulderd first, while it calibrates; then the ones with it.
        order = [b for b in blocks if not b.needs_shoulderd] + [b for b in blocks if b.needs_shoulderd]
        for n, block in enumerate(order):
            target = daemon.wait_listening() if block.needs_shoulderd else None
            problems, out, took = run_block(block, workdir(root, source, build, n), env, target)
            print(f"{'ok  ' if not problems else 'FAIL'} {block.where()} ({block.lang or 'transcript'}, {took:.1f} s)")
            case = ET.SubElement(suite, "testcase", classname="", file=block.path, line=str(block.line),
                                 name=f"line {block.line} ({block.lang or 'transcript'})", time=f"{took:.3f}")
            if problems:
                ET.SubElement(case, "failure", message="; ".join(problems)).text = out[-4000:]
                failed += 1
                for p in problems:
                    print(f"     {p}")
                print("     its output:\n" + "\n".join("       | " + l for l in out.splitlines()[-40:]))
    finally:
        if daemon:
            daemon.stop()
        shutil.rmtree(root, ignore_errors=True)
        if a.junitxml:
            suite.set("tests", str(len(suite)))
            suite.set("failures", str(failed))
            top = ET.Element("testsuites")
            top.append(suite)
            ET.ElementTree(top).write(a.junitxml, encoding="utf-8", xml_declaration=True)
    print(f"{len(blocks) - failed} of {len(blocks)} runnable blocks passed in {time.monotonic() - t_start:.1f} s")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
