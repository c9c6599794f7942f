"""Live setpoints: `Control.teleop()` (docs/PYTHON.md, "Teleoperation")."""
from __future__ import annotations

import collections
import threading
import time
from dataclasses import dataclass
from typing import List, Optional, Tuple

from . import _types as t
from ._client import grpc  # through _client's guarded import, whose error names the fix


@dataclass(frozen=True)
class TeleopFeedback:
    """The newest feedback of a session: the tick, and what shoulderd made of the setpoints."""
    state: t.State
    started: bool
    run_id: str
    setpoints_accepted: int
    setpoints_refused: int
    setpoints_used: int      # the newest setpoint the loop has acted on, counted like setpoints_accepted
    holding: bool            # the setpoints stalled: the arm stopped and holds its pose
    setpoint_to_tick_s: float


class Teleop:
    """A teleop session: a recorded run that follows the setpoints you send through shoulderd's
    speed-, acceleration- and jerk-limited filter, from where the arm is.

    >>> with sh.control("joystick") as ctl:
    ...     ctl.arm()
    ...     with ctl.teleop() as tp:
    ...         tp.joint(0.0, 0.2)          # or tp.task(x_mm, y_mm, z_mm)
    ...         time.sleep(1.0)
    ...         print(tp.feedback.state.mocap_mm, tp.refusals)

    Leaving the block normally cancels the session (the arm stops and holds, Armed) and then
    closes the stream. Leaving it through an exception closes the stream at once, and shoulderd
    ramps the rig down as the dead-man does (a latched `deadman` fault). With no setpoint for
    `hold_after_s` the arm stops and holds until the next one.
    """

    _MAX_QUEUED = 64  # setpoints waiting to be sent; beyond, the oldest go (the loop follows the newest)

    def __init__(self, ctl, hold_after_s: float = 0.0, state_rate_hz: float = 0.0, start_timeout_s: float = 10.0):
        from ._client import pb  # the generated stubs, imported once by _client
        self._ctl, self._pb = ctl, pb
        self._first = self._pb.TeleopRequest(lease_id=ctl.lease_id, hold_after_s=hold_after_s, state_rate_Hz=state_rate_hz)
        self._start_timeout_s = start_timeout_s
        self._queue: collections.deque = collections.deque(maxlen=self._MAX_QUEUED)
        self._cv = threading.Condition()
        self._closed = False
        self._started = threading.Event()
        self._ended = threading.Event()
        self.feedback: Optional[TeleopFeedback] = None
        self.refusals: List[Tuple[int, str]] = []   # (message index from 1, why), every one reported
        self.error = None                            # how the stream ended, if not OK (a ShoulderError)
        self.sent = 0                                # messages sent, the first included
        self._call = None
        self._reader: Optional[threading.Thread] = None

    # ---- sending ----
    def joint(self, phi_rad: float, theta_rad: float) -> None:
        """A joint-space setpoint (rad)."""
        self._put(self._pb.TeleopRequest(joint=self._pb.JointSetpoint(phi_rad=phi_rad, theta_rad=theta_rad)))

    def task(self, x_mm: float, y_mm: float, z_mm: float) -> None:
        """A task-space setpoint: the tip, on the sphere of radius l_m."""
        self._put(self._pb.TeleopRequest(task=self._pb.TaskSetpoint(x_mm=x_mm, y_mm=y_mm, z_mm=z_mm)))

    def _put(self, m) -> None:
        if self.error is not None:
            raise self.error
        if self._ended.is_set():  # e.g. Cancel from elsewhere, or the session's duration ran out
            raise RuntimeError("the teleop session has ended; setpoints go nowhere (start a new teleop())")
        with self._cv:
            if self._closed:
                raise RuntimeError("the teleop session is closed")
            self._queue.append(m)
            self._cv.notify()

    def _requests(self):
        yield self._first
        self.sent += 1
        while True:
            with self._cv:
                while not self._queue and not self._closed:
                    self._cv.wait(0.5)
                if not self._queue and self._closed:
                    return
                m = self._queue.popleft()
            self.sent += 1
            yield m

    # ---- receiving ----
    def _read(self) -> None:
        from ._client import _error, _state
        try:
            for m in self._call:
                self.refusals.extend((r.index, r.reason) for r in m.refusals)
                self.feedback = TeleopFeedback(_state(m.state), m.started, m.run_id, m.setpoints_accepted,
                                               m.setpoints_refused, m.setpoints_used, m.holding, m.setpoint_to_tick_s)
                if m.started:
                    self._started.set()
        except grpc.RpcError as e:
            if e.code() != grpc.StatusCode.OK:
                self.error = _error(e, "Teleop")
        finally:
            self._ended.set()
            self._started.set()

    @property
    def ended(self) -> bool:
        """The stream has ended (the session is over); `error` says why if not OK."""
        return self._ended.is_set()

    def wait_used(self, timeout_s: float = 5.0) -> TeleopFeedback:
        """Waits until the loop has acted on every setpoint sent so far that was accepted."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            f = self.feedback
            if self.error is not None:
                raise self.error
            with self._cv:
                queued = len(self._queue)
            if f is not None and queued == 0 and f.setpoints_used == f.setpoints_accepted and \
                    f.setpoints_accepted + f.setpoints_refused >= self.sent - 1:
                return f
            if self._ended.is_set():
                raise RuntimeError(f"the teleop session has ended (feedback: {f})")
            time.sleep(0.01)
        raise TimeoutError(f"the loop had not acted on the setpoints within {timeout_s} s (feedback: {self.feedback})")

    # ---- the session ----
    def __enter__(self) -> "Teleop":
        if self._ctl.lost is not None:
            raise self._ctl.lost
        sh = self._ctl.sh
        self._call = sh._stub.Teleop(self._requests(), metadata=sh._md)
        self._reader = threading.Thread(target=self._read, daemon=True, name="hasel-teleop")
        self._reader.start()
        if not self._started.wait(self._start_timeout_s):
            self.close()
            raise TimeoutError(f"the teleop session did not start within {self._start_timeout_s} s")
        if self.error is not None:
            raise self.error
        return self

    def close(self) -> None:
        """Ends the stream. While the session still runs, shoulderd then ramps the rig down."""
        with self._cv:
            self._closed = True
            self._cv.notify_all()
        if self._reader is not None:
            self._reader.join(5.0)
        if self._call is not None and not self._ended.is_set():
            self._call.cancel()

    def __exit__(self, exc_type, *exc) -> None:
        if exc_type is None and not self.ended:
            # A normal end: the arm stops and holds (Armed), then the stream closes with nothing
            # left to ramp down.
            self._ctl._try("Cancel", self._pb.CancelRequest(lease_id=self._ctl.lease_id))
            self._ended.wait(5.0)
        self.close()
