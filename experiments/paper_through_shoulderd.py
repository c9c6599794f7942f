#!/usr/bin/python3
"""The paper's controller through shoulderd against shoulder-sim, for one seed (issue 13, item 2).

Starts shoulderd on the simulated rig of that seed, runs the lemniscate and the star on mocap and
on self-sensing with shoulder-sim's protocol (lead-in 3 s, 2 s held at the start, 4 periods, the
4th measured against the true tip), and prints each figure next to shoulder-sim's.

    PYTHONPATH=clients/python:build/python /usr/bin/python3 experiments/paper_through_shoulderd.py --seed 1
"""
import argparse
import json
import os
import pathlib
import subprocess
import sys
import tempfile

import hasel_shoulder as hs

ROOT = pathlib.Path(__file__).resolve().parents[1]


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--shoulderd", default=str(ROOT / "build/bin/shoulderd"))
    ap.add_argument("--shoulder-sim", default=str(ROOT / "build/bin/shoulder-sim"))
    ap.add_argument("--time-scale", type=float, default=50.0)
    args = ap.parse_args()
    sim = json.loads(subprocess.run([args.shoulder_sim, "--seed", str(args.seed), "--json", "--no-timing", "--no-plots",
                                     "paper"], check=True, capture_output=True, text=True).stdout)
    want = {(t["trajectory"], t["feedback"]): t["rmse_mm"] for t in sim["tracking"] if t["controller"] == "paper"}
    runs = tempfile.mkdtemp(prefix="paper-through-shoulderd-")
    cfg = os.path.join(runs, "seed.yaml")
    with open(cfg, "w") as f:
        f.write(f"extends: {ROOT / 'config/sim-rig.yaml'}\nsim:\n  seed: {args.seed}\n")
    d = subprocess.Popen([args.shoulderd, "--listen", "127.0.0.1:0", "--time-scale", str(args.time_scale), "--runs-dir",
                          runs, "--config", cfg], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    target = None
    for line in d.stdout:
        if line.startswith("listening on "):
            target = line.split()[-1]
            break
    if target is None:
        sys.exit("shoulderd did not start")
    rows = []
    try:
        with hs.Shoulder(target) as sh, sh.control("paper_through_shoulderd") as ctl:
            for feedback in ("mocap", "self-sensing"):
                ctl.configure(controller="paper", feedback=feedback)
                ctl.arm()
                for name, traj in (("lemniscate", hs.Lemniscate()), ("star", hs.Star())):
                    st = sh.state()
                    if st.state != "armed":
                        sys.exit(f"{feedback}, {name}: the rig is {st.state} ({st.latched_fault}) before the run")
                    r = ctl.run(traj, repeats=4, wait=True, lead_in_s=3.0, settle_s=2.0)
                    meta_path = os.path.join(runs, f"{r.run_id}-meta.json")
                    sh.download_run(r.run_id, meta_path, file="meta.json")
                    got = json.load(open(meta_path))["metrics"]["reference_last_period_vs_truth_mm"]
                    rows.append((name, feedback, r.status, got, want[(name, feedback)]))
                ctl.disarm()
    finally:
        d.terminate()
        d.wait()
    print(f"seed {args.seed}: the paper's controller, last period vs the true tip, mm")
    print(f"  {'trajectory':10s} {'feedback':12s} {'shoulderd':>9s} {'shoulder-sim':>12s} {'difference':>10s}  status")
    for name, feedback, status, got, ref in rows:
        diff = f"{100 * (got - ref) / ref:+.1f} %" if got is not None else "-"
        print(f"  {name:10s} {feedback:12s} {got if got is not None else float('nan'):9.3f} {ref:12.3f} {diff:>10s}  {status}")
    return 0 if all(r[2] == "completed" for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
