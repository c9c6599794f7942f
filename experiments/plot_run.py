#!/usr/bin/python3
"""Plots one shoulder-sim run in the layout of the paper's results figure (Fig. 8).

Left: the task-space path (reference, estimate, truth). Centre: tendon space per muscle (reference,
feedback, truth). Right: the four HV commands and the four sensing voltages.

    /usr/bin/python3 experiments/plot_run.py RUN.csv OUT.png
"""
import csv
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

CHANNELS = ["phi1", "phi2", "theta1", "theta2"]


def load(path):
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        raise SystemExit(f"{path}: no rows")
    return {k: np.array([float(r[k]) for r in rows]) for k in rows[0]}


def main(argv):
    if len(argv) != 3:
        raise SystemExit(__doc__)
    d = load(argv[1])
    m = d["measured"] > 0.5
    t = d["t_s"][m]
    title = argv[1].rsplit("/", 1)[-1].removesuffix(".csv")
    rmse = np.sqrt(np.mean((d["ref_x_mm"][m] - d["true_x_mm"][m]) ** 2 + (d["ref_y_mm"][m] - d["true_y_mm"][m]) ** 2
                           + (d["ref_z_mm"][m] - d["true_z_mm"][m]) ** 2))

    fig = plt.figure(figsize=(15, 7), constrained_layout=True)
    gs = fig.add_gridspec(4, 3, width_ratios=[1.2, 1.4, 1.2])
    ax = fig.add_subplot(gs[:, 0])
    ax.plot(d["ref_x_mm"][m], d["ref_y_mm"][m], "k--", lw=1.2, label="reference")
    if "self-sensing" in title:
        ax.plot(d["est_x_mm"][m], d["est_y_mm"][m], color="tab:orange", lw=0.8, label="estimate")
    ax.plot(d["true_x_mm"][m], d["true_y_mm"][m], color="tab:blue", lw=1.0, label="true")
    ax.set_aspect("equal")
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_title(f"{title}\ntask-space RMSE {rmse:.3f} mm")
    ax.legend(loc="upper right", fontsize=8)

    for i, ch in enumerate(CHANNELS):
        a = fig.add_subplot(gs[i, 1])
        a.plot(t, d[f"qr_{ch}_mm"][m], "k--", lw=1.0, label="q_r")
        a.plot(t, d[f"qe_{ch}_mm"][m], color="tab:orange", lw=0.8, label="q_e (feedback)")
        a.plot(t, d[f"qtrue_{ch}_mm"][m], color="tab:blue", lw=0.8, label="q (true)")
        a.set_ylabel(f"q {ch} (mm)")
        if i == 0:
            a.legend(fontsize=7, ncol=3, loc="upper right")
        if i == 3:
            a.set_xlabel("t (s)")

    a = fig.add_subplot(gs[0:2, 2])
    for ch in CHANNELS:
        a.plot(t, d[f"cmd_{ch}_kV"][m], lw=0.8, label=ch)
    a.set_ylabel("command (kV)")
    a.legend(fontsize=7, ncol=4)
    a = fig.add_subplot(gs[2:4, 2])
    for ch in CHANNELS:
        a.plot(t, d[f"sense_{ch}_V"][m], lw=0.8, label=ch)
    a.set_ylabel("sensing V_H (V rms)")
    a.set_xlabel("t (s)")
    fig.savefig(argv[2], dpi=90)


if __name__ == "__main__":
    main(sys.argv)
