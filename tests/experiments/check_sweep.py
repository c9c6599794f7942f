#!/usr/bin/python3
"""`shoulder-sim sweep` (issue 13): the paper protocol over seeds and sim.plant overrides.

Checks that a sweep's runs are the paper protocol's (seed 1's figures equal `shoulder-sim paper
--seed 1`'s), that its summary is computed from its runs (mean, p95, SS/BM, faults), that the JSON
and CSV hold every run, and that a bad --set or --seeds is refused naming it. Every figure the
check uses is printed.
"""
import csv
import json
import math
import pathlib
import subprocess
import sys
import tempfile

failures = []


def check(ok, what):
    print(("ok   " if ok else "FAIL ") + what)
    if not ok:
        failures.append(what)


def main(binary):
    with tempfile.TemporaryDirectory() as tmp:
        out_json, out_csv = pathlib.Path(tmp) / "sweep.json", pathlib.Path(tmp) / "sweep.csv"
        r = subprocess.run([binary, "--json", "sweep", "--seeds", "1-2", "--set", "mocap_latency_s=0.004", "--jobs", "2",
                            "--no-progress", "--json-out", str(out_json), "--csv-out", str(out_csv)],
                           capture_output=True, text=True, timeout=600)
        print(r.stderr.strip())
        if r.returncode != 0:
            sys.exit(f"shoulder-sim sweep failed ({r.returncode}): {r.stderr}")
        summary = json.loads(r.stdout)
        full = json.loads(out_json.read_text())
        rows = list(csv.DictReader(out_csv.open()))
        paper = subprocess.run([binary, "paper", "--json", "--no-timing", "--no-plots", "--seed", "1", "--out", tmp],
                               capture_output=True, text=True, timeout=300)
        if paper.returncode != 0:
            sys.exit(f"shoulder-sim paper failed ({paper.returncode}): {paper.stderr}")
        reference = json.loads(paper.stdout)["tracking"]

    check(len(summary) == 8 and all(s["runs"] == 2 for s in summary),
          f"the summary has the 8 combinations over 2 seeds ({len(summary)} rows)")
    check(len(full["runs"]) == 2 and all(len(x["tracking"]) == 8 for x in full["runs"]), "the JSON holds every run")
    check(len(rows) == 16 and "reference_last_period_vs_truth_mm" in rows[0], f"the CSV has a row per run ({len(rows)})")
    # Seed 1 with its own mocap latency (the default, 4 ms) is the paper protocol, figure for figure.
    seed1 = next(x for x in full["runs"] if x["seed"] == 1)["tracking"]
    for a, b in zip(seed1, reference):
        what = f"{a['trajectory']} {a['feedback']} {a['controller']}"
        check(a["rmse_mm"] == b["rmse_mm"], f"sweep seed 1 {what}: {a['rmse_mm']:.4f} mm = paper --seed 1 {b['rmse_mm']:.4f} mm")
    # The summary from the runs.
    for s in summary:
        mine = [t for x in full["runs"] for t in x["tracking"]
                if (t["trajectory"], t["feedback"], t["controller"]) == (s["trajectory"], s["feedback"], s["controller"])]
        v = sorted(t["rmse_mm"] for t in mine if t["fault"] == "none")  # a faulted run is a fault, not a figure
        check(s["faults"] == len(mine) - len(v) and s["tracked"] == len(v), f"{s['trajectory']} {s['feedback']} "
              f"{s['controller']}: {s['faults']} faults, {s['tracked']} tracked")
        if not v:
            check(s["mean_rmse_mm"] is None and s["ss_over_bm"] is None, "no run tracked: no figure")
            continue
        check(math.isclose(s["mean_rmse_mm"], sum(v) / len(v)) and s["p95_rmse_mm"] == v[-1],
              f"{s['trajectory']} {s['feedback']} {s['controller']}: mean {s['mean_rmse_mm']:.3f}, p95 {s['p95_rmse_mm']:.3f} mm")
        if s["feedback"] == "self-sensing":
            bm = next(m for m in summary if m["feedback"] == "mocap" and m["controller"] == s["controller"]
                      and m["trajectory"] == s["trajectory"])
            if bm["mean_rmse_mm"] is None:
                check(s["ss_over_bm"] is None, "no mocap run tracked: no SS/BM")
                continue
            check(math.isclose(s["ss_over_bm"], s["mean_rmse_mm"] / bm["mean_rmse_mm"]),
                  f"{s['trajectory']} {s['controller']}: SS/BM {s['ss_over_bm']:.2f}")
    ours = [s for s in summary if s["controller"] == "ff-pi"]
    check(all(s["faults"] == 0 for s in ours), "ours: no fault on either seed")

    # Regressions (an outside test): YAML syntax in --set aborted shoulder-sim (exit 134); a seed or
    # a key given twice ran silently; an unwritable output was found only after the whole sweep.
    for args, want in ((["--set", "slak_scale=2"], "slak_scale"), (["--set", "slack_scale=-1"], "slack_scale"),
                       (["--set", "slack_scale"], "--set"), (["--seeds", "5-1"], "--seeds"),
                       (["--set", "slack_scale={"], "slack_scale"), (["--set", "extra_lag_s=[0.01,0"], "extra_lag_s"),
                       (["--seeds", "1-3,2"], "given twice"), (["--set", "slack_scale=1,1"], "given twice"),
                       (["--set", "slack_scale=1", "--set", "slack_scale=2"], "earlier --set"),
                       (["--seeds", "1", "--json-out", "/nonexistent/dir/x.json"], "--json-out")):
        r = subprocess.run([binary, "sweep", "--no-progress", *args], capture_output=True, text=True, timeout=60)
        check(r.returncode == 2 and want in r.stderr, f"sweep {' '.join(args)} is refused naming {want}: {r.stderr.strip()}")
    # Regression (an outside test, issue 13): CLI11's Range let NaN through, and
    # `--calibration-cone-deg nan` ran as the default. Every numeric option wants a finite number.
    for args, want in ((["--calibration-cone-deg", "nan"], "--calibration-cone-deg: nan must be a finite number in [10, 45]"),
                       (["--calibration-cone-deg", "abc"], "'abc' is not a number"),
                       (["--detune", "nan"], "--detune: nan must be a finite number"),
                       (["track", "--extra-lag-ms", "inf"], "--extra-lag-ms: inf must be a finite number")):
        cmd = [binary, *args] + ([] if args[0] == "track" else ["table1"])
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
        check(r.returncode != 0 and want in r.stderr, f"{' '.join(args)} is refused: {r.returncode} {r.stderr.strip()}")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
