"""Typed values of the hasel_shoulder API: trajectories, samples, results. Units are in the names."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional, Sequence, Tuple

CHANNELS = ("phi1", "phi2", "theta1", "theta2")

Vec3 = Tuple[float, float, float]
PerChannel = Tuple[float, float, float, float]


# ---- trajectories ---------------------------------------------------------------------------------

@dataclass(frozen=True)
class Lemniscate:
    """The paper's figure eight. Zeros take the paper's defaults (25 s, 35 x 15 mm)."""
    period_s: float = 0.0
    half_width_mm: float = 0.0
    half_height_mm: float = 0.0


@dataclass(frozen=True)
class Star:
    """The paper's five-pointed star. Zeros take the defaults (40 s, 30 / 12 mm)."""
    period_s: float = 0.0
    outer_radius_mm: float = 0.0
    inner_radius_mm: float = 0.0


@dataclass(frozen=True)
class Circle:
    period_s: float
    radius_mm: float


@dataclass(frozen=True)
class Hold:
    """Hold a joint-space pose for `duration_s`."""
    duration_s: float
    phi_rad: float = 0.0
    theta_rad: float = 0.0


@dataclass(frozen=True)
class GoTo:
    """A minimum-jerk move in joint space to a pose, over `duration_s`."""
    phi_rad: float
    theta_rad: float
    duration_s: float


@dataclass(frozen=True)
class Waypoints:
    """Timed waypoints: `joint` rows are (t_s, phi_rad, theta_rad); `task` rows (t_s, x_mm, y_mm,
    z_mm) on the sphere of radius l_m. Give exactly one."""
    joint: Sequence[Tuple[float, float, float]] = ()
    task: Sequence[Tuple[float, float, float, float]] = ()

    @staticmethod
    def from_csv(path: str) -> "Waypoints":
        """A CSV with a header of either `t_s,phi_rad,theta_rad` or `t_s,x_mm,y_mm,z_mm`."""
        import csv
        with open(path, newline="") as f:
            rows = list(csv.DictReader(f))
        if not rows:
            raise ValueError(f"{path}: no rows")
        keys = set(rows[0])
        if {"t_s", "phi_rad", "theta_rad"} <= keys:
            return Waypoints(joint=[(float(r["t_s"]), float(r["phi_rad"]), float(r["theta_rad"])) for r in rows])
        if {"t_s", "x_mm", "y_mm", "z_mm"} <= keys:
            return Waypoints(task=[(float(r["t_s"]), float(r["x_mm"]), float(r["y_mm"]), float(r["z_mm"])) for r in rows])
        raise ValueError(f"{path}: header must be t_s,phi_rad,theta_rad or t_s,x_mm,y_mm,z_mm (got {sorted(keys)})")


Trajectory = object  # any of the above


# ---- what the rig says ----------------------------------------------------------------------------

@dataclass(frozen=True)
class Channel:
    name: str
    amplifier: str
    amplifier_gain_V_per_V: float
    limit_kV: float
    slew_kV_per_s: float


@dataclass(frozen=True)
class Mocap:
    """Where mocap frames come from: "sim" (the simulated rig's cameras) or "qtm" (a Qualisys Track
    Manager over its RT protocol, docs/MOCAP.md), and for a QTM what its client has seen."""
    source: str
    rate_Hz: float
    simulated_qtm: bool = False
    host: str = ""
    port: int = 0
    body: str = ""
    transport: str = ""
    connected: bool = False
    qtm_version: str = ""
    frames: int = 0
    untracked: int = 0
    gaps: int = 0
    protocol_errors: int = 0
    connects: int = 0
    last_error: str = ""
    lockstep_waits: int = 0  # simulated QTM under a time scale: tick slots paused for frames in flight


@dataclass(frozen=True)
class Realtime:
    """The loop's host, its timing profile and its timing since start (docs/SERVICE.md, "Timing on
    an ordinary host"). A late tick held its outputs; missed_periods counts how long the stalls were."""
    timing_profile: str
    preempt_rt: bool
    sched_fifo: bool
    mlockall: bool
    cpu_affinity: str
    watchdog_stale_s: float
    deadline_misses_to_fault: int
    ticks: int = 0
    late_ticks: int = 0
    missed_periods: int = 0
    longest_stall_s: float = 0.0
    watchdog_trips_at_rest: int = 0
    wake_jitter_p99_s: float = 0.0
    wake_jitter_max_s: float = 0.0
    compute_p99_s: float = 0.0
    compute_max_s: float = 0.0


@dataclass(frozen=True)
class Info:
    software_version: str
    api_version: str
    backend: str
    channels: Tuple[Channel, ...]
    l_m_mm: float
    loop_rate_Hz: float
    sensing_rate_Hz: float
    time_scale: float
    feedback: str
    controller: str
    deadman_s: float
    estimator_test_rmse_deg: Tuple[float, float]
    role: str
    lease_holder: str
    mocap: Optional[Mocap] = None
    # The estimator's calibrated region: the angle from rest 99 % of its training poses lie
    # within. A self-sensing run more than 1 deg beyond it is refused.
    estimator_covered_cone_deg: float = 0.0
    realtime: Optional[Realtime] = None
    # Teleop (docs/SERVICE.md, "Teleoperation"): the default stall hold, rig s, and the filter's jerk limit.
    teleop_hold_after_s: float = 0.0
    teleop_max_jerk_mm_per_s3: float = 0.0
    raw: object = field(repr=False, compare=False, default=None)


@dataclass(frozen=True)
class State:
    """One tick of the rig. Positions are task-space, mm, in the rig frame."""
    sequence: int
    t_s: float
    state: str                  # disarmed | arming | armed | running | stopping | fault | estopped
    reference_mm: Vec3
    estimate_mm: Vec3
    mocap_mm: Vec3
    estimate_valid: bool
    estimate_in_range: bool
    mocap_valid: bool
    q_ref_mm: PerChannel
    q_est_mm: PerChannel
    commanded_kV: PerChannel
    sensing_V: PerChannel
    latched_fault: str          # "none" when none
    latched_fault_channel: str
    tick_compute_s: float
    overruns: int


@dataclass(frozen=True)
class RunResult:
    """What a finished run measured (from the server's recording)."""
    run_id: str
    status: str                 # completed | stopped | fault: <code> | estopped | ...
    rmse_mm: float              # reference vs mocap after the lead-in
    estimate_rmse_mm: float     # self-sensing estimate vs mocap, same span
    lead_in_s: float
    duration_s: float


@dataclass(frozen=True)
class CalibrationProgress:
    phase: str                  # moving | fitting | loaded | cancelled | failed
    fraction: float
    samples: int
    test_rmse_phi_deg: float
    test_rmse_theta_deg: float
    message: str


@dataclass(frozen=True)
class RunSummary:
    run_id: str
    status: str
    trajectory: str
    state_csv_bytes: int
    started_utc: str
    rmse_mm: float
    estimate_rmse_mm: float


@dataclass(frozen=True)
class Event:
    sequence: int
    wall_time_s: float
    kind: str
    text: str
    fault: str
    channel: str
    json: str


@dataclass(frozen=True)
class Tls:
    """TLS settings: the CA that signed the server's certificate, and for mTLS a client
    certificate and key (all PEM file paths)."""
    ca: str
    cert: Optional[str] = None
    key: Optional[str] = None
