#!/usr/bin/python3
"""The paper's protocol through the service ([P] "Results and Discussion"):
  1. calibrate the live rig (mocap feedback along a covering path) and load the estimator;
  2. run the lemniscate and the star on mocap feedback and on self-sensing;
  3. print the RMSE table next to the paper's figures;
  4. save a paper-style figure (PNG) per run: the path in the plane and the error over time.

    PYTHONPATH=clients/python:build/python /usr/bin/python3 clients/python/examples/paper_experiment.py \\
        --target 127.0.0.1:50051 --out runs/demo

Against shoulderd with --time-scale 20 this takes about half a minute."""
import argparse
import os
import sys

from hasel_shoulder import Lemniscate, Shoulder, Star, load_run

PAPER_RMSE_MM = {("lemniscate", "mocap"): 2.869, ("star", "mocap"): 2.798,
                 ("lemniscate", "self-sensing"): 4.245, ("star", "self-sensing"): 3.407}


def figure(csv_path, png_path, title, lead_in_s):
    """The path in the plane and the error over time, after the lead-in (docs/DATA.md's columns)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    run = load_run(csv_path)
    t = run["t_s"] - run["t_s"][0]
    keep = t >= lead_in_s
    ref, mocap, est = run["reference_mm"][keep], run["mocap_mm"][keep], run["estimate_mm"][keep]
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4))
    a.plot(ref[:, 0], ref[:, 1], "k--", lw=1, label="reference")
    a.plot(mocap[:, 0], mocap[:, 1], lw=1, label="mocap (truth)")
    a.plot(est[:, 0], est[:, 1], lw=0.8, alpha=0.8, label="self-sensing estimate")
    a.set_xlabel("x (mm)"), a.set_ylabel("y (mm)"), a.set_aspect("equal"), a.legend(fontsize=8), a.set_title(title)
    b.plot(t[keep] - lead_in_s, np.linalg.norm(ref - mocap, axis=1), lw=0.8)
    b.set_xlabel("t (s)"), b.set_ylabel("|x_r - x| (mm)"), b.set_title("tracking error")
    fig.tight_layout()
    fig.savefig(png_path, dpi=110)
    plt.close(fig)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--target", default="127.0.0.1:50051")
    ap.add_argument("--token", default=None, help="bearer token (default: $HASEL_SHOULDER_TOKEN)")
    ap.add_argument("--out", default="runs/paper-experiment", help="where the figures and CSVs go")
    ap.add_argument("--controller", default="ff-pi", choices=["ff-pi", "paper"])
    ap.add_argument("--calibration-s", type=float, default=120.0)
    args = ap.parse_args()
    os.makedirs(args.out, exist_ok=True)
    results = []
    with Shoulder(args.target, token=args.token) as sh, sh.control("paper_experiment.py") as ctl:
        ctl.configure(controller=args.controller)
        ctl.arm()
        print(f"calibrating ({args.calibration_s:.0f} s of rig time) ...", flush=True)
        cal = ctl.calibrate(duration_s=args.calibration_s,
                            progress=lambda p: print(f"\r  {p.phase:8s} {100 * p.fraction:5.1f} %  {p.samples} samples",
                                                     end="", flush=True))
        print(f"\n  loaded: held-out RMSE phi {cal.test_rmse_phi_deg:.3f} deg, theta {cal.test_rmse_theta_deg:.3f} deg")
        for feedback in ("mocap", "self-sensing"):
            ctl.disarm()
            ctl.set_feedback(feedback)
            ctl.arm()
            for name, traj in (("lemniscate", Lemniscate()), ("star", Star())):
                r = ctl.run(traj, repeats=2, wait=True)
                csv_path = os.path.join(args.out, f"{name}-{feedback}.csv")
                sh.download_run(r.run_id, csv_path)
                # The last period only, as shoulder-sim measures it: the first is a warm-up.
                period = 25.0 if name == "lemniscate" else 40.0
                png = os.path.join(args.out, f"{name}-{feedback}.png")
                figure(csv_path, png, f"{name}, {feedback}, {args.controller}", r.lead_in_s + period)
                results.append((name, feedback, r))
                print(f"  {name:10s} {feedback:12s} RMSE {r.rmse_mm:.3f} mm ({r.status}; run {r.run_id})", flush=True)
    print()
    print(f"Tracking RMSE, task space (mm), controller {args.controller}; both periods after the lead-in")
    print(f"  {'trajectory':10s} {'feedback':12s} {'service':>8s} {'paper':>8s}")
    for name, feedback, r in results:
        print(f"  {name:10s} {feedback:12s} {r.rmse_mm:8.3f} {PAPER_RMSE_MM[(name, feedback)]:8.3f}")
    print(f"figures: {args.out}/*.png")
    return 0 if all(r.status == "completed" for _, _, r in results) else 1


if __name__ == "__main__":
    sys.exit(main())
