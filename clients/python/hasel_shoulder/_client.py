"""The client: `Shoulder` (read, stream, record, e-stop) and `Control` (the lease and commands)."""
from __future__ import annotations

import logging
import os
import sys
import threading
import time
from typing import Callable, Dict, Iterator, List, Optional

# The wrong interpreter (a pyenv or conda python, a venv without the system's packages) gave a bare
# "No module named 'grpc'": say which python this is and the ways to fix it (docs/PYTHON.md).
try:
    import grpc
    import google.protobuf  # noqa: F401 (the stubs need it; checked here for the same message)
except ImportError as e:
    raise ImportError(
        f"hasel_shoulder needs grpcio and protobuf, and {sys.executable} cannot import them ({e}). "
        "Either run your script with /usr/bin/python3 (Debian: sudo apt-get install python3-grpcio "
        "python3-protobuf), or use a venv made with the system's packages: "
        "/usr/bin/python3 -m venv --system-site-packages VENV && VENV/bin/pip install ./clients/python, "
        "or, where a package index is reachable, pip install grpcio protobuf (or pip install "
        "./clients/python, which brings them)") from e

from . import _run
from . import _types as t

# The stubs: generated into the package (hasel_shoulder._pb) when it was installed with pip, or
# from the source tree's build/python on PYTHONPATH (hasel.shoulder.v1).
try:
    from ._pb import shoulder_pb2 as pb
    from ._pb import shoulder_pb2_grpc as rpc
except ModuleNotFoundError as e:
    if e.name != __package__ + "._pb":
        raise
    try:
        from hasel.shoulder.v1 import shoulder_pb2 as pb
        from hasel.shoulder.v1 import shoulder_pb2_grpc as rpc
    except ImportError as e:  # pragma: no cover - the message is the point
        raise ImportError(
            "hasel_shoulder needs the generated stubs (hasel.shoulder.v1). Build them with "
            "`cmake --build build --target hasel_proto_python` and put build/python on PYTHONPATH "
            "(PYTHONPATH=clients/python:build/python), or pip install ./clients/python, which "
            "generates them into the package (docs/PYTHON.md)") from e

TOKEN_ENV = "HASEL_SHOULDER_TOKEN"


def _umask() -> int:
    m = os.umask(0)
    os.umask(m)
    return m
log = logging.getLogger("hasel_shoulder")

# Notice a dead connection without waiting for a call to time out: ping every 10 s, give up after
# 5 s (shoulderd permits pings this often, with or without calls in flight).
_CHANNEL_OPTIONS = [("grpc.keepalive_time_ms", 10000), ("grpc.keepalive_timeout_ms", 5000),
                    ("grpc.keepalive_permit_without_calls", 1), ("grpc.http2.max_pings_without_data", 0)]

_STATES = {pb.SUPERVISOR_STATE_DISARMED: "disarmed", pb.SUPERVISOR_STATE_ARMING: "arming",
           pb.SUPERVISOR_STATE_ARMED: "armed", pb.SUPERVISOR_STATE_RUNNING: "running",
           pb.SUPERVISOR_STATE_STOPPING: "stopping", pb.SUPERVISOR_STATE_FAULT: "fault",
           pb.SUPERVISOR_STATE_ESTOPPED: "estopped", pb.SUPERVISOR_STATE_UNSPECIFIED: "unspecified"}
_FEEDBACK = {"mocap": pb.FEEDBACK_MOCAP, "self-sensing": pb.FEEDBACK_SELF_SENSING}
_CONTROLLER = {"paper": pb.CONTROLLER_PAPER, "ff-pi": pb.CONTROLLER_FF_PI}
_ROLES = {pb.ROLE_OBSERVER: "observer", pb.ROLE_OPERATOR: "operator", pb.ROLE_ADMIN: "admin"}


# ---- errors ---------------------------------------------------------------------------------------

class ShoulderError(Exception):
    """A call the rig refused or could not answer. `code` is the gRPC status code name
    (e.g. "INVALID_ARGUMENT"); `details` is the server's message, which names the field."""

    def __init__(self, code: str, details: str, method: str = ""):
        super().__init__(f"{method + ': ' if method else ''}{code}: {details}")
        self.code, self.details, self.method = code, details, method


class Unauthenticated(ShoulderError):
    """No token, or a token the server does not know."""


class PermissionDenied(ShoulderError):
    """The wrong role, or a command without (or with someone else's) lease."""


class FailedPrecondition(ShoulderError):
    """The rig is in the wrong state for this (e.g. running while disarmed)."""


class InvalidArgument(ShoulderError):
    """Bad input; the message names the field, the value and the reason."""


class Unavailable(ShoulderError):
    """The server cannot be reached (or the TLS handshake failed)."""


class Aborted(ShoulderError):
    """The operation stopped before it ended (e.g. a cancelled calibration)."""


_ERRORS = {"UNAUTHENTICATED": Unauthenticated, "PERMISSION_DENIED": PermissionDenied,
           "FAILED_PRECONDITION": FailedPrecondition, "INVALID_ARGUMENT": InvalidArgument,
           "UNAVAILABLE": Unavailable, "ABORTED": Aborted}


def _error(e: grpc.RpcError, method: str) -> ShoulderError:
    code = e.code().name if e.code() is not None else "UNKNOWN"
    return _ERRORS.get(code, ShoulderError)(code, e.details() or "", method)


# ---- conversions ----------------------------------------------------------------------------------

def _v3(v) -> t.Vec3:
    return (v.x_mm, v.y_mm, v.z_mm)


def _state(m) -> t.State:
    return t.State(sequence=m.sequence, t_s=m.t_s, state=_STATES.get(m.state, "unspecified"),
                   reference_mm=_v3(m.reference), estimate_mm=_v3(m.estimate), mocap_mm=_v3(m.mocap),
                   estimate_valid=m.estimate_valid, estimate_in_range=m.estimate_in_range, mocap_valid=m.mocap_valid,
                   q_ref_mm=tuple(m.q_ref_mm), q_est_mm=tuple(m.q_est_mm), commanded_kV=tuple(m.commanded_kV),
                   sensing_V=tuple(m.sensing_V), latched_fault=m.latched_fault,
                   latched_fault_channel=m.latched_fault_channel, tick_compute_s=m.tick_compute_s, overruns=m.overruns)


def _trajectory_request(traj, repeats: int, lease_id: str, lead_in_s: float = 0.0, settle_s: float = 0.0):
    r = pb.RunTrajectoryRequest(lease_id=lease_id, repeats=repeats, lead_in_s=lead_in_s, settle_s=settle_s)
    if isinstance(traj, t.Lemniscate):
        r.lemniscate.CopyFrom(pb.Lemniscate(period_s=traj.period_s, half_width_mm=traj.half_width_mm,
                                            half_height_mm=traj.half_height_mm))
    elif isinstance(traj, t.Star):
        r.star.CopyFrom(pb.Star(period_s=traj.period_s, outer_radius_mm=traj.outer_radius_mm,
                                inner_radius_mm=traj.inner_radius_mm))
    elif isinstance(traj, t.Circle):
        r.circle.CopyFrom(pb.Circle(period_s=traj.period_s, radius_mm=traj.radius_mm))
    elif isinstance(traj, t.Hold):
        r.hold.CopyFrom(pb.Hold(phi_rad=traj.phi_rad, theta_rad=traj.theta_rad, duration_s=traj.duration_s))
    elif isinstance(traj, t.GoTo):
        r.go_to.CopyFrom(pb.GoTo(phi_rad=traj.phi_rad, theta_rad=traj.theta_rad, duration_s=traj.duration_s))
    elif isinstance(traj, t.Waypoints):
        w = pb.Waypoints(joint=[pb.JointWaypoint(t_s=a, phi_rad=b, theta_rad=c) for a, b, c in traj.joint],
                         task=[pb.TaskWaypoint(t_s=a, x_mm=x, y_mm=y, z_mm=z) for a, x, y, z in traj.task])
        r.waypoints.CopyFrom(w)
    else:
        raise TypeError(f"trajectory: expected Lemniscate, Star, Circle, Hold, GoTo or Waypoints, not {type(traj).__name__}")
    return r


# ---- the rig --------------------------------------------------------------------------------------

class Shoulder:
    """A connection to shoulderd.

    >>> with Shoulder("127.0.0.1:50051") as sh:
    ...     print(sh.info().loop_rate_Hz, sh.state().state)

    `token` defaults to the HASEL_SHOULDER_TOKEN environment variable. `tls` is a `Tls` (CA, and
    for mTLS a client certificate and key); without it the channel is plaintext.
    """

    def __init__(self, target: str = "127.0.0.1:50051", token: Optional[str] = None, tls: Optional[t.Tls] = None,
                 timeout_s: float = 10.0):
        self.target, self.timeout_s = target, timeout_s
        token = token if token is not None else os.environ.get(TOKEN_ENV)
        self._md = (("authorization", "Bearer " + token),) if token else ()
        if tls is not None:
            def read(p):
                with open(p, "rb") as f:
                    return f.read()
            creds = grpc.ssl_channel_credentials(root_certificates=read(tls.ca),
                                                 private_key=read(tls.key) if tls.key else None,
                                                 certificate_chain=read(tls.cert) if tls.cert else None)
            self._channel = grpc.secure_channel(target, creds, options=_CHANNEL_OPTIONS)
        else:
            self._channel = grpc.insecure_channel(target, options=_CHANNEL_OPTIONS)
        self._stub = rpc.ShoulderStub(self._channel)

    # context manager
    def __enter__(self) -> "Shoulder":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        self._channel.close()

    def _call(self, name: str, req, timeout_s: Optional[float] = None):
        try:
            return getattr(self._stub, name)(req, metadata=self._md, timeout=timeout_s or self.timeout_s)
        except grpc.RpcError as e:
            raise _error(e, name) from None

    def _stream(self, name: str, req) -> Iterator:
        call = getattr(self._stub, name)(req, metadata=self._md)
        try:
            for m in call:
                yield m
        except grpc.RpcError as e:
            if e.code() == grpc.StatusCode.CANCELLED:
                return
            raise _error(e, name) from None
        finally:
            call.cancel()

    # ---- reading ----
    def info(self) -> t.Info:
        """Versions, channels (gains and limits), geometry, rates, the estimator, feedback and controller."""
        m = self._call("GetInfo", pb.GetInfoRequest())
        return t.Info(software_version=m.software_version, api_version=m.api_version, backend=m.backend,
                      channels=tuple(t.Channel(c.name, c.amplifier, c.amplifier_gain_V_per_V, c.limit_kV, c.slew_kV_per_s)
                                     for c in m.channels),
                      l_m_mm=m.l_m_mm, loop_rate_Hz=m.loop_rate_Hz, sensing_rate_Hz=m.sensing_rate_Hz,
                      time_scale=m.time_scale, feedback=m.feedback, controller=m.controller, deadman_s=m.deadman_s,
                      estimator_test_rmse_deg=(m.estimator_test_rmse_phi_deg, m.estimator_test_rmse_theta_deg),
                      estimator_covered_cone_deg=m.estimator_covered_cone_deg,
                      role=_ROLES.get(m.caller_role, "unknown"), lease_holder=m.lease_holder,
                      mocap=t.Mocap(source=m.mocap.source, rate_Hz=m.mocap.rate_Hz, simulated_qtm=m.mocap.simulated_qtm,
                                    host=m.mocap.host, port=m.mocap.port, body=m.mocap.body,
                                    transport=m.mocap.transport, connected=m.mocap.connected,
                                    qtm_version=m.mocap.qtm_version, frames=m.mocap.frames,
                                    untracked=m.mocap.untracked, gaps=m.mocap.gaps,
                                    protocol_errors=m.mocap.protocol_errors, connects=m.mocap.connects,
                                    last_error=m.mocap.last_error, lockstep_waits=m.mocap.lockstep_waits),
                      realtime=t.Realtime(timing_profile=m.realtime.timing_profile, preempt_rt=m.realtime.preempt_rt,
                                          sched_fifo=m.realtime.sched_fifo, mlockall=m.realtime.mlockall,
                                          cpu_affinity=m.realtime.cpu_affinity,
                                          watchdog_stale_s=m.realtime.watchdog_stale_s,
                                          deadline_misses_to_fault=m.realtime.deadline_misses_to_fault,
                                          ticks=m.realtime.ticks, late_ticks=m.realtime.late_ticks,
                                          missed_periods=m.realtime.missed_periods,
                                          longest_stall_s=m.realtime.longest_stall_s,
                                          watchdog_trips_at_rest=m.realtime.watchdog_trips_at_rest,
                                          wake_jitter_p99_s=m.realtime.wake_jitter_p99_s,
                                          wake_jitter_max_s=m.realtime.wake_jitter_max_s,
                                          compute_p99_s=m.realtime.compute_p99_s, compute_max_s=m.realtime.compute_max_s),
                      teleop_hold_after_s=m.teleop.hold_after_s, teleop_max_jerk_mm_per_s3=m.teleop.max_jerk_mm_per_s3,
                      raw=m)

    def state(self) -> t.State:
        """The newest tick."""
        for m in self._stream("StreamState", pb.StreamStateRequest()):
            return _state(m)
        raise ShoulderError("UNKNOWN", "the state stream ended without a sample", "StreamState")

    def stream(self, rate_hz: float = 0.0, max_samples: Optional[int] = None) -> Iterator[t.State]:
        """Typed samples at `rate_hz` of rig time (0: every tick). A slow reader drops samples; the
        `sequence` numbers show the gaps. Stop iterating (or `break`) to end the stream."""
        for i, m in enumerate(self._stream("StreamState", pb.StreamStateRequest(rate_Hz=rate_hz))):
            if max_samples is not None and i >= max_samples:
                return
            yield _state(m)

    def record(self, seconds: float, rate_hz: float = 0.0, frame: bool = False):
        """`seconds` of rig time as a `Run`: docs/DATA.md's columns as numpy arrays
        (`run["commanded_phi1_kV"]`, N) and their groups (`run["commanded_kV"]`, N x 4;
        `run["reference_mm"]`, N x 3). The same type with or without pandas installed;
        `frame=True` (or `run.to_pandas()`) gives a DataFrame, `run.to_hdf5(path)` a file."""
        rows: List[t.State] = []
        for s in self.stream(rate_hz):
            # Within a microsecond: rig time is a sum of ticks, and 2 s at 200 Hz came to 1.9999999 s
            # on the 400th tick, so record(2.0) gave 401 samples (the README's docs test saw it).
            if rows and s.t_s - rows[0].t_s >= seconds - 1e-6:
                break
            rows.append(s)
        run = _run.from_states(rows, {"rate_Hz": rate_hz, "seconds": seconds})
        return run.to_pandas() if frame else run

    def events(self, replay: bool = False) -> Iterator[t.Event]:
        """State changes, faults, resets, limits, lease changes, e-stops and calibration, as they happen."""
        for e in self._stream("StreamEvents", pb.StreamEventsRequest(replay=replay)):
            yield t.Event(e.sequence, e.wall_time_s, e.kind, e.text, e.fault, e.channel, e.json)

    def fault_log(self, max_entries: int = 100, include_black_box: bool = False) -> List[dict]:
        """The newest entries of the safety log, as dicts."""
        import json
        m = self._call("GetFaultLog", pb.GetFaultLogRequest(max_entries=max_entries, include_black_box=include_black_box))
        return [json.loads(line) for line in m.json_lines]

    def runs(self) -> List[t.RunSummary]:
        """The recorded runs, oldest first."""
        return [t.RunSummary(r.run_id, r.status, r.trajectory, r.state_csv_bytes, r.started_utc, r.rmse_mm,
                             r.estimate_rmse_mm) for r in self._call("ListRuns", pb.ListRunsRequest()).runs]

    def download_run(self, run_id: str, path: str, file: str = "state.csv") -> int:
        """Writes one file of a recorded run to `path`; returns its size in bytes. Into a temporary
        beside `path`, renamed over it once the whole file has arrived: a failed download (an
        unknown run, no server) leaves the file that was there as it was, as `shoulderctl runs
        download` does. Regression (an outside test): it truncated `path` first."""
        import tempfile
        d = os.path.dirname(os.path.abspath(path))
        fd, tmp = tempfile.mkstemp(prefix=os.path.basename(path) + ".partial-", dir=d)
        n = 0
        try:
            with os.fdopen(fd, "wb") as f:
                for c in self._stream("DownloadRun", pb.DownloadRunRequest(run_id=run_id, file=file)):
                    f.write(c.data)
                    n += len(c.data)
            if os.path.exists(path):
                os.chmod(tmp, os.stat(path).st_mode & 0o7777)
            else:
                os.chmod(tmp, 0o666 & ~_umask())
            os.replace(tmp, path)
        except BaseException:
            os.unlink(tmp)
            raise
        return n

    def estop(self, reason: str = "") -> str:
        """E-stop: any authenticated client, lease or not. Returns the new state."""
        return _STATES[self._call("EStop", pb.EStopRequest(reason=reason)).state]

    def control(self, client_name: str = "hasel_shoulder",
                on_lease_lost: Optional[Callable[[ShoulderError], None]] = None) -> "Control":
        """The command lease, as a context manager (see `Control`)."""
        return Control(self, client_name, on_lease_lost)

    def wait_state(self, states, timeout_s: float = 30.0) -> t.State:
        """Blocks until the rig is in one of `states` (names); raises TimeoutError."""
        want = {states} if isinstance(states, str) else set(states)
        deadline = time.monotonic() + timeout_s
        for s in self.stream(rate_hz=50):
            if s.state in want:
                return s
            if time.monotonic() > deadline:
                raise TimeoutError(f"the rig stayed {s.state}; wanted {sorted(want)} within {timeout_s} s")
        raise ShoulderError("UNKNOWN", "the state stream ended", "StreamState")


class Control:
    """The command lease. On entry it takes the lease and heartbeats it on a background thread.
    On exit (normally, through an exception, or on KeyboardInterrupt) it cancels any run,
    disarms (a ramp) and releases the lease, so a script never leaves the rig energized.

    >>> with sh.control("my script") as ctl:
    ...     ctl.arm()
    ...     result = ctl.run(Lemniscate(), wait=True)
    """

    def __init__(self, sh: Shoulder, client_name: str,
                 on_lease_lost: Optional[Callable[[ShoulderError], None]] = None):
        self.sh, self.client_name = sh, client_name
        self.lease_id = ""
        self._stop = threading.Event()
        self._thread: Optional[threading.Thread] = None
        self.lost: Optional[ShoulderError] = None
        self.on_lease_lost = on_lease_lost
        self.beats = 0
        self.worst_gap_s = 0.0  # the longest time between two answered heartbeats

    def __enter__(self) -> "Control":
        lease = self.sh._call("AcquireLease", pb.AcquireLeaseRequest(client_name=self.client_name))
        self.lease_id, self.deadman_s = lease.lease_id, lease.deadman_s
        self._thread = threading.Thread(target=self._beat, daemon=True, name="hasel-heartbeat")
        self._thread.start()
        return self

    def _beat(self) -> None:
        # A beat every fifth of the dead-man time (100 ms of the default 0.5 s), each call with a
        # deadline of a quarter of it, retried at once when it times out or the channel blips: a
        # busy client has four more tries before the lease expires, and a hung call never holds
        # the next beat back.
        period, deadline = max(0.01, self.deadman_s / 5.0), max(0.02, self.deadman_s / 4.0)
        last_ok = time.monotonic()
        while not self._stop.wait(period):
            try:
                self.sh._call("Heartbeat", pb.HeartbeatRequest(lease_id=self.lease_id), timeout_s=deadline)
                now = time.monotonic()
                self.worst_gap_s, last_ok = max(self.worst_gap_s, now - last_ok), now
                self.beats += 1
            except ShoulderError as e:
                if e.code in ("PERMISSION_DENIED", "UNAUTHENTICATED"):
                    self._lose(e)  # the lease ended (dead-man, steal): say so, loudly, once
                    return
                log.warning("heartbeat: %s (%.0f ms since the last answered one; the dead-man is %.0f ms)",
                            e.code, 1e3 * (time.monotonic() - last_ok), 1e3 * self.deadman_s)

    def _lose(self, e: ShoulderError) -> None:
        self.lost = e
        log.error("the command lease of '%s' was lost: %s. The rig ramps down if the dead-man expired (a steal leaves it to "
                  "the new holder); commands on this Control "
                  "raise until a new lease is taken.", self.client_name, e.details)
        if self.on_lease_lost is not None:
            try:
                self.on_lease_lost(e)
            except Exception:  # a callback's error must not kill the report
                log.exception("on_lease_lost raised")

    def __exit__(self, *exc) -> None:
        try:
            st = self.sh.state().state
            if st == "running":
                self._try("Cancel", pb.CancelRequest(lease_id=self.lease_id))
            if st in ("arming", "armed", "running") and self._try("Disarm", pb.DisarmRequest(lease_id=self.lease_id)):
                # Until the ramp-down ends, still heartbeating: a script that goes on (a Configure,
                # another control()) finds the rig Disarmed, not Stopping. Regression (an outside
                # test): a Configure right after the block was refused "(state stopping)".
                self.sh.wait_state({"disarmed", "fault", "estopped"}, 5.0)
        except (ShoulderError, TimeoutError):
            pass
        finally:
            self._stop.set()
            self._try("ReleaseLease", pb.ReleaseLeaseRequest(lease_id=self.lease_id))  # also ramps down

    def _try(self, name, req):
        try:
            return self.sh._call(name, req)
        except ShoulderError:
            return None

    def _cmd(self, name: str, req):
        if self.lost is not None:
            raise self.lost
        return self.sh._call(name, req)

    # ---- commands ----
    def arm(self, wait: bool = True, timeout_s: float = 30.0) -> str:
        """Arms (the supervisor's self test, then Armed). Returns the state."""
        self._cmd("Arm", pb.ArmRequest(lease_id=self.lease_id))
        if wait:
            # A refusal raises from Arm itself, and a failed self test latches a fault. (The
            # stream starts after the Arm was answered, so no sample predates it.)
            s = self.sh.wait_state({"armed", "fault", "estopped"}, timeout_s)
            if s.state != "armed":
                raise FailedPrecondition("FAILED_PRECONDITION", f"arming ended {s.state} (latched {s.latched_fault})", "Arm")
            return s.state
        return self.sh.state().state

    def disarm(self, wait: bool = True, timeout_s: float = 30.0) -> str:
        """Ramps down and disarms."""
        self._cmd("Disarm", pb.DisarmRequest(lease_id=self.lease_id))
        return self.sh.wait_state({"disarmed", "fault", "estopped"}, timeout_s).state if wait else self.sh.state().state

    def cancel(self) -> str:
        """Stops the running trajectory and holds where the arm is."""
        return _STATES[self._cmd("Cancel", pb.CancelRequest(lease_id=self.lease_id)).state]

    def reset(self, reason: str) -> str:
        """Resets a latched fault or e-stop (once its cause has cleared). `reason` is required."""
        return _STATES[self._cmd("ResetFault", pb.ResetFaultRequest(lease_id=self.lease_id, reason=reason)).state]

    def run(self, trajectory, repeats: int = 0, wait: bool = True,
            progress: Optional[Callable[[float, t.State], None]] = None, timeout_s: Optional[float] = None,
            lead_in_s: float = 0.0, settle_s: float = 0.0):
        """Runs a trajectory (led in smoothly from the current pose, over at least `lead_in_s`,
        0: 2 s, then held at its start for `settle_s`). With `wait`, blocks until it ends and
        returns a `RunResult` with the recorded RMSE; `progress(fraction, state)` is called about
        ten times a second. Without `wait`, returns the run id at once. KeyboardInterrupt while
        waiting cancels the run. shoulder-sim's protocol is lead_in_s=3, settle_s=2."""
        r = self._cmd("RunTrajectory", _trajectory_request(trajectory, repeats, self.lease_id, lead_in_s, settle_s))
        if not wait:
            return r.run_id
        scale = self.sh.info().time_scale or 1.0
        deadline = time.monotonic() + (timeout_s or (r.duration_s / scale) * 2 + 30)
        t0, last_cb = None, 0.0
        try:
            for s in self.sh.stream(rate_hz=0):
                if t0 is None:
                    t0 = s.t_s
                if s.state != "running" and s.t_s - t0 > 0.05:
                    break
                if progress and time.monotonic() - last_cb > 0.1:
                    progress(min(1.0, (s.t_s - t0) / r.duration_s if r.duration_s else 1.0), s)
                    last_cb = time.monotonic()
                if time.monotonic() > deadline:
                    raise TimeoutError(f"run {r.run_id} did not end within the timeout")
        except KeyboardInterrupt:
            self._try("Cancel", pb.CancelRequest(lease_id=self.lease_id))
            raise
        return self._result(r.run_id, r.lead_in_s, r.duration_s)

    def _result(self, run_id: str, lead_in_s: float, duration_s: float) -> t.RunResult:
        for _ in range(200):  # the recorder closes the run within ~100 ms
            for s in self.sh.runs():
                if s.run_id == run_id and s.status != "running":
                    return t.RunResult(run_id, s.status, s.rmse_mm, s.estimate_rmse_mm, lead_in_s, duration_s)
            time.sleep(0.02)
        return t.RunResult(run_id, "running", -1.0, -1.0, lead_in_s, duration_s)

    def calibrate(self, duration_s: float = 120.0, seed: int = 1,
                  progress: Optional[Callable[[t.CalibrationProgress], None]] = None) -> t.CalibrationProgress:
        """Calibrates the live rig (armed; mocap feedback during the path), then loads the fitted
        estimator. `progress` gets every update. Returns the final one ("loaded"); raises Aborted
        when cancelled, FailedPrecondition when refused."""
        last = None
        try:
            for m in self.sh._stream("Calibrate", pb.CalibrateRequest(lease_id=self.lease_id, duration_s=duration_s, seed=seed)):
                last = t.CalibrationProgress(m.phase, m.fraction, m.samples, m.test_rmse_phi_deg, m.test_rmse_theta_deg, m.message)
                if progress:
                    progress(last)
        except KeyboardInterrupt:
            self._try("Cancel", pb.CancelRequest(lease_id=self.lease_id))
            raise
        if last is None:
            raise ShoulderError("UNKNOWN", "the calibration stream ended without progress", "Calibrate")
        return last

    def configure(self, feedback: Optional[str] = None, controller: Optional[str] = None,
                  ff_pi: Optional[dict] = None, paper: Optional[List[dict]] = None,
                  table_ii: Optional[bool] = None) -> dict:
        """Feedback ("mocap" | "self-sensing"), controller ("paper" | "ff-pi") and gains, only while
        not running. `ff_pi` = {kp_kV_per_mm, ki_kV_per_mm_s, lookahead_s, kd_kV_s_per_mm}; `paper` = 4 dicts of
        {kp_V_per_mm, ki_V_per_mm_tick, kd_V_tick_per_mm} (then Table II no longer applies);
        `table_ii=True`: the paper controller's gains follow Table II again (the set for the
        feedback and each run's shape; the default). Returns what is in effect."""
        req = pb.ConfigureRequest(lease_id=self.lease_id)
        if table_ii is not None:
            req.table_ii_gains = bool(table_ii)
        if feedback is not None:
            if feedback not in _FEEDBACK:
                raise ValueError(f"feedback = {feedback!r}: expected one of {sorted(_FEEDBACK)}")
            req.feedback = _FEEDBACK[feedback]
        if controller is not None:
            if controller not in _CONTROLLER:
                raise ValueError(f"controller = {controller!r}: expected one of {sorted(_CONTROLLER)}")
            req.controller = _CONTROLLER[controller]
        if ff_pi is not None:
            req.ff_pi_gains.CopyFrom(pb.FfPiGains(**ff_pi))
        if paper is not None:
            req.paper_gains.CopyFrom(pb.PaperGains(channel=[pb.PidGains(**g) for g in paper]))
        r = self._cmd("Configure", req)
        inv_fb = {v: k for k, v in _FEEDBACK.items()}
        inv_ct = {v: k for k, v in _CONTROLLER.items()}
        return {"feedback": inv_fb.get(r.feedback), "controller": inv_ct.get(r.controller),
                "ff_pi": {"kp_kV_per_mm": r.ff_pi_gains.kp_kV_per_mm, "ki_kV_per_mm_s": r.ff_pi_gains.ki_kV_per_mm_s,
                          "lookahead_s": r.ff_pi_gains.lookahead_s, "kd_kV_s_per_mm": r.ff_pi_gains.kd_kV_s_per_mm},
                "paper": [{"kp_V_per_mm": g.kp_V_per_mm, "ki_V_per_mm_tick": g.ki_V_per_mm_tick,
                           "kd_V_tick_per_mm": g.kd_V_tick_per_mm} for g in r.paper_gains.channel],
                "table_ii": r.table_ii_gains}

    def set_feedback(self, feedback: str) -> dict:
        """"mocap" or "self-sensing" (only while not running)."""
        return self.configure(feedback=feedback)

    def set_controller(self, controller: str) -> dict:
        """"paper" or "ff-pi" (only while not running)."""
        return self.configure(controller=controller)

    def inject_fault(self, script: str, clear: bool = False) -> str:
        """Simulated rig only: a fault script (config/faults format; `t SECONDS` counts from now)."""
        return _STATES[self._cmd("InjectFault", pb.InjectFaultRequest(lease_id=self.lease_id, script=script, clear=clear)).state]

    def teleop(self, hold_after_s: float = 0.0, state_rate_hz: float = 0.0):
        """A live-setpoint session (a context manager; `Teleop`): armed, send `joint()` or `task()`
        setpoints and read `feedback`. `hold_after_s`: with no setpoint for this long the arm stops
        and holds (0: the rig config's, 0.25 s); `state_rate_hz`: feedback per second (0: 50)."""
        from ._teleop import Teleop
        if self.lost is not None:
            raise self.lost
        return Teleop(self, hold_after_s=hold_after_s, state_rate_hz=state_rate_hz)

    def set_limits(self, channel: str, limit_kV: float, slew_kV_per_s: float) -> str:
        """Admin: lowers a channel's limit (or restores it up to 5.5 kV), only while disarmed."""
        return _STATES[self._cmd("SetLimits", pb.SetLimitsRequest(lease_id=self.lease_id, channel=channel,
                                                                   limit_kV=limit_kV, slew_kV_per_s=slew_kV_per_s)).state]
