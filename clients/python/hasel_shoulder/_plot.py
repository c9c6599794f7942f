"""The paper-style figure of any recorded run (shoulderd's or shoulder-sim's): [P] Fig. 8's layout.

Left: the task-space path (reference, estimate, mocap; the true tip where the rig was simulated).
Centre: the tracking error over time, and the tendon lengths per muscle. Right: the four commanded
kV and the four sensing voltages. Needs matplotlib (Debian's python3-matplotlib).
"""
from __future__ import annotations

import textwrap

import numpy as np

from . import _schema as schema
from ._run import Run


def _valid(run: Run, name: str) -> np.ndarray:
    return run[name] if name in run else np.ones(run.n_ticks, dtype=bool)


def _group(run: Run, name: str):
    """A group, or None where the run lacks it (an older shoulder-sim file has no mocap columns)."""
    return run[name] if all(c in run for c in schema.GROUPS[name]) else None


def scored(run: Run) -> np.ndarray:
    """The ticks the run's own figure was measured over (its title's RMSE): shoulder-sim marks its
    measured period; shoulderd's meta.json says where its RMSE starts (measured_from_s, the
    lead-in's end, in time since the first row) and counts Running ticks. An outside test found the
    title's RMSE over the whole recording, lead-in included, unlike `runs list`'s."""
    if "measured" in run:
        m = run["measured"].copy()
    else:
        t = run["t_s"] - run["t_s"][0] if run.n_ticks else run["t_s"]
        m = np.ones(run.n_ticks, dtype=bool)
        if isinstance(run.meta.get("measured_from_s"), (int, float)):
            m &= t >= run.meta["measured_from_s"] - 1e-9
        if "state" in run:
            m &= run["state"] == "running"
    return m if m.any() else np.ones(run.n_ticks, dtype=bool)


def plot_run(run: Run, out_path: str, title: str = "") -> str:
    """Draws `run` into `out_path` (PNG, PDF or SVG by its extension). Returns the path."""
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as e:
        raise ImportError("plotting needs matplotlib: apt-get install python3-matplotlib (Debian)") from e
    if run.n_ticks == 0:
        raise ValueError(f"{run.source}: no ticks to plot")
    t = run["t_s"] - run["t_s"][0]
    m = scored(run)
    ref, est, mocap, truth = run["reference_mm"], run["estimate_mm"], _group(run, "mocap_mm"), _group(run, "truth_mm")
    est_ok = _valid(run, "estimate_valid")
    mocap_ok = _valid(run, "mocap_valid") if mocap is not None else np.zeros(run.n_ticks, dtype=bool)
    if truth is None and mocap is None:
        raise ValueError(f"{run.source}: neither mocap nor true-tip columns: nothing to measure the reference against")

    meta = run.meta
    name = title or " ".join(str(x) for x in (meta.get("trajectory", ""), meta.get("feedback", "")) if x) or run.source
    name = textwrap.fill(name, 48)  # shoulderd's trajectory names its parameters: wrapped, not cut off
    status = meta.get("status")
    if status and status not in ("completed", "running"):
        name += f"\nended: {status}"
    fig = plt.figure(figsize=(15, 8), constrained_layout=True)
    gs = fig.add_gridspec(10, 3, width_ratios=[1.2, 1.4, 1.2])

    ax = fig.add_subplot(gs[:, 0])
    ax.plot(ref[m, 0], ref[m, 1], "k--", lw=1.2, label="reference")
    sel = m & est_ok
    ax.plot(est[sel, 0], est[sel, 1], color="tab:orange", lw=0.8, label="estimate")
    if mocap is not None:
        sel = m & mocap_ok
        ax.plot(mocap[sel, 0], mocap[sel, 1], color="tab:green", lw=0.8, label="mocap")
    if truth is not None:
        ax.plot(truth[m, 0], truth[m, 1], color="tab:blue", lw=1.0, label="true tip")
    ax.set_aspect("equal")
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    # The error the paper reports: the reference against the arm (the true tip where known, else mocap).
    arm, arm_ok, arm_name = (truth, m, "true tip") if truth is not None else (mocap, m & mocap_ok, "mocap")
    err = np.linalg.norm(ref - arm, axis=1)
    rmse = float(np.sqrt(np.mean(err[arm_ok] ** 2))) if arm_ok.any() else float("nan")
    ax.set_title(f"{name}\nRMSE reference vs {arm_name} {rmse:.3f} mm")
    ax.legend(loc="upper right", fontsize=8)

    a = fig.add_subplot(gs[0:2, 1])
    a.plot(t[arm_ok], err[arm_ok], lw=0.8, label=f"reference vs {arm_name}")
    if (arm_ok & est_ok).any():
        e2 = np.linalg.norm(est - arm, axis=1)
        a.plot(t[arm_ok & est_ok], e2[arm_ok & est_ok], lw=0.8, alpha=0.8, label=f"estimate vs {arm_name}")
    a.set_ylabel("error (mm)")
    a.legend(fontsize=7, loc="upper right")
    q_ref, q_est = run["q_ref_mm"], run["q_est_mm"]
    q_true = _group(run, "q_truth_mm")
    for i, ch in enumerate(schema.CHANNELS):
        a = fig.add_subplot(gs[2 + 2 * i:4 + 2 * i, 1])
        a.plot(t, q_ref[:, i], "k--", lw=1.0, label="q_ref")
        a.plot(t, q_est[:, i], color="tab:orange", lw=0.8, label="q_est")
        if q_true is not None:
            a.plot(t, q_true[:, i], color="tab:blue", lw=0.8, label="q (true)")
        a.set_ylabel(f"q {ch} (mm)")
        if i == 0:
            a.legend(fontsize=7, ncol=3, loc="upper right")
    a.set_xlabel("t (s)")

    a = fig.add_subplot(gs[0:5, 2])
    kV = run["commanded_kV"]
    for i, ch in enumerate(schema.CHANNELS):
        a.plot(t, kV[:, i], lw=0.8, label=ch)
    a.set_ylabel("commanded (kV)")
    a.legend(fontsize=7, ncol=4)
    a = fig.add_subplot(gs[5:10, 2])
    v = run["sensing_V"]
    for i, ch in enumerate(schema.CHANNELS):
        a.plot(t, v[:, i], lw=0.8, label=ch)
    a.set_ylabel("sensing (V)")
    a.set_xlabel("t (s)")
    fig.savefig(out_path, dpi=90)
    plt.close(fig)
    return out_path
