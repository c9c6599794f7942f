"""Live setpoints through shoulderd (issue 14, item 1; docs/SERVICE.md "Teleoperation"): what a
joystick, a careless script or a dying client can make the rig do with the Teleop stream."""
import math
import random
import signal
import subprocess
import sys
import textwrap
import threading
import time

import grpc
import pytest

import hasel_shoulder as hs
from test_security import TOKENS, tokens_file  # noqa: F401 (a fixture)

L_M = 100.0
DT = 0.005  # the loop's tick (200 Hz)


def _tip(phi, theta):
    """tip_position_mm(rotation_from_euler(phi, theta), l_m) (common/rotation.h)."""
    return (-L_M * math.sin(theta), L_M * math.sin(phi) * math.cos(theta), -L_M * math.cos(phi) * math.cos(theta))


def _angle_deg(p):
    return math.degrees(math.acos(max(-1.0, min(1.0, -p[2] / math.sqrt(sum(c * c for c in p))))))


def _dist(a, b):
    return math.sqrt(sum((x - y) ** 2 for x, y in zip(a, b)))


class Recorder:
    """Every tick of StreamState on a thread of its own, while the test drives the rig."""

    def __init__(self, sh):
        self.states, self._sh = [], sh
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()
        while not self.states:
            time.sleep(0.01)

    def _run(self):
        for s in self._sh.stream(rate_hz=0):
            self.states.append(s)
            if self._stop.is_set():
                return

    def stop(self):
        self._stop.set()
        self._t.join(5)
        return self.states


def _check_the_envelope(states, info, when=("running",)):
    """Speed, acceleration and jerk of the reference the loop followed, tick to tick, and every
    tick's step of commanded kV: within the limits, with failure messages that say what it did."""
    ml = info.motion_limits
    ticks = [s for s in states if s.state in when]
    seqs = [s.sequence for s in ticks]
    assert all(b - a == 1 for a, b in zip(seqs, seqs[1:])), "the state stream had gaps; the differences below need every tick"
    p = [s.reference_mm for s in ticks]
    v = [tuple((b - a) / DT for a, b in zip(p0, p1)) for p0, p1 in zip(p, p[1:])]
    a = [tuple((y - x) / DT for x, y in zip(v0, v1)) for v0, v1 in zip(v, v[1:])]
    j = [tuple((y - x) / DT for x, y in zip(a0, a1)) for a0, a1 in zip(a, a[1:])]
    norm = lambda x: math.sqrt(sum(c * c for c in x))  # noqa: E731
    vmax, amax, jmax = max(map(norm, v)), max(map(norm, a)), max(map(norm, j))
    assert vmax <= ml.max_speed_mm_per_s * 1.001, f"the reference reached {vmax:.1f} mm/s"
    assert amax <= ml.max_accel_mm_per_s2 * 1.001, f"the reference reached {amax:.0f} mm/s^2"
    jlim = info.teleop.max_jerk_mm_per_s3
    assert jlim > 0, info.teleop
    assert jmax <= jlim * 1.001, f"the reference's jerk reached {jmax:.0f} mm/s^3 (service.teleop.max_jerk_mm_per_s3 {jlim:.0f})"
    worst_angle = max(_angle_deg(x) for x in p)
    assert worst_angle <= 45.0 + 1e-6, f"the reference went {worst_angle:.2f} deg from rest"
    slew = max(c.slew_kV_per_s for c in info.channels)
    steps = [max(abs(y - x) for x, y in zip(s0.commanded_kV, s1.commanded_kV)) for s0, s1 in zip(ticks, ticks[1:])]
    assert max(steps) <= slew * DT * 1.001, f"the commanded voltage stepped {max(steps):.3f} kV in one tick"
    return vmax, amax, jmax


def test_a_jumpy_joystick_is_followed_within_speed_acceleration_and_jerk_and_the_voltage_never_steps(start_daemon):
    d = start_daemon(time_scale=5.0)
    with hs.Shoulder(d.target) as sh, sh.control("joystick") as ctl:
        info = sh._call("GetInfo", hs._client.pb.GetInfoRequest())  # the proto's: motion limits, slew
        ctl.arm()
        rec = Recorder(sh)
        rng = random.Random(3)
        with ctl.teleop(hold_after_s=5.0) as tp:
            # Jumps anywhere within 40 deg, each held for 1-10 messages, 200 messages.
            for _ in range(40):
                phi, theta = rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5)
                for _ in range(rng.randint(1, 10)):
                    tp.joint(phi, theta)
                    time.sleep(0.004)
            # Then one last setpoint, held until the arm is there.
            tp.joint(0.1, -0.2)
            tp.wait_used()
            deadline = time.monotonic() + 10
            while _dist(sh.state().mocap_mm, _tip(0.1, -0.2)) > 1.5 and time.monotonic() < deadline:
                time.sleep(0.05)
            end = sh.state()
            assert not tp.refusals, tp.refusals
        states = rec.stop()
        assert end.state == "running" and end.latched_fault == "none", end
        assert _dist(end.mocap_mm, _tip(0.1, -0.2)) <= 1.5, \
            f"the arm ended {_dist(end.mocap_mm, _tip(0.1, -0.2)):.2f} mm from the last setpoint"
        vmax, amax, jmax = _check_the_envelope(states, info)
        assert vmax > 50.0, f"the joystick's jumps should have used the speed limit: {vmax:.1f} mm/s"
        assert sh.state().state == "armed", "leaving teleop() holds (Cancel), it does not ramp down"
        run = [r for r in sh.runs() if r.run_id == tp.feedback.run_id]
        assert run and run[0].status == "cancelled", run


def test_a_bad_setpoint_is_refused_on_the_stream_naming_it_and_never_moves_the_arm(start_daemon):
    d = start_daemon(time_scale=5.0)
    with hs.Shoulder(d.target) as sh, sh.control("careless") as ctl:
        ctl.arm()
        with ctl.teleop(hold_after_s=5.0) as tp:
            before = sh.state()
            tp.joint(float("nan"), 0.0)
            tp.joint(0.0, float("inf"))
            tp.joint(0.0, math.radians(46))          # past the 45 deg cone
            tp.task(0.0, 0.0, -90.0)                 # 10 mm inside the sphere
            tp.task(float("nan"), 0.0, -100.0)
            tp.task(-75.0, 0.0, -66.14378)           # on the sphere, 48.6 deg from rest
            # Turns, not joint angles. Regression (an outside test): cos(phi) cos(theta) repeats
            # every turn, so 1e8 rad passed the cone check, and as a float it was another angle:
            # the arm went to the cone's edge.
            tp.joint(100000004.07, 0.0)
            tp.joint(0.0, 2 * math.pi + 0.1)
            deadline = time.monotonic() + 5
            while len(tp.refusals) < 8 and time.monotonic() < deadline:
                time.sleep(0.01)
            time.sleep(0.2)
            after = sh.state()
            f = tp.feedback
        reasons = dict(tp.refusals)
        assert sorted(reasons) == [2, 3, 4, 5, 6, 7, 8, 9], tp.refusals
        assert "joint.phi_rad = nan: must be finite" in reasons[2], reasons[2]
        assert "joint.theta_rad = inf: must be finite" in reasons[3], reasons[3]
        assert "46.00 deg from rest" in reasons[4] and "workspace cone" in reasons[4], reasons[4]
        assert "10.00 mm off the sphere" in reasons[5], reasons[5]
        assert "task = (nan, 0, -100): must be finite" in reasons[6], reasons[6]
        assert "48.59 deg from rest" in reasons[7], reasons[7]
        assert "joint.phi_rad = 100000004.07: must be within +-pi/2 rad" in reasons[8], reasons[8]
        assert "joint.theta_rad = 6.38" in reasons[9] and "+-pi/2" in reasons[9], reasons[9]
        assert f.setpoints_accepted == 0 and f.setpoints_refused == 8, f
        moved = _dist(before.mocap_mm, after.mocap_mm)
        assert moved < 0.3, f"refused setpoints moved the arm {moved:.2f} mm"
        assert _dist(before.reference_mm, after.reference_mm) < 1e-9, "the reference moved"
        assert after.state == "running" and after.latched_fault == "none", after


def test_a_stalled_stream_stops_the_arm_and_holds_until_the_next_setpoint(start_daemon):
    d = start_daemon(time_scale=2.0)
    with hs.Shoulder(d.target) as sh, sh.control("stall") as ctl:
        ctl.arm()
        with ctl.teleop(hold_after_s=0.3) as tp:
            # Sweep out toward 30 deg, as a joystick held over, then stop sending mid-way.
            for k in range(30):
                tp.joint(0.0, math.radians(30) * k / 29)
                time.sleep(0.005)
            tp.wait_used()
            deadline = time.monotonic() + 5
            while not tp.feedback.holding and time.monotonic() < deadline:
                time.sleep(0.01)
            assert tp.feedback.holding, f"no hold after the stream stalled: {tp.feedback}"
            time.sleep(0.5)  # 1 s of rig time holding
            a, b = sh.state(), None
            time.sleep(0.5)
            b = sh.state()
            assert b.state == "running", b
            drift = _dist(a.reference_mm, b.reference_mm)
            assert drift < 1e-3, f"the held reference moved {drift:.5f} mm"
            # The hold is where the filter could stop, short of a setpoint it no longer trusts,
            # and never past it.
            assert _angle_deg(b.reference_mm) <= 30.0 + 1e-6, b.reference_mm
            # The next setpoint ends the hold.
            tp.joint(0.0, 0.0)
            deadline = time.monotonic() + 5
            while tp.feedback.holding and time.monotonic() < deadline:
                time.sleep(0.01)
            assert not tp.feedback.holding, tp.feedback


def test_the_stream_ending_mid_session_ramps_the_rig_down_as_the_dead_man_does(start_daemon):
    d = start_daemon(time_scale=5.0)
    with hs.Shoulder(d.target) as sh, sh.control("ends") as ctl:
        ctl.arm()
        tp = ctl.teleop(hold_after_s=5.0).__enter__()
        tp.joint(0.0, 0.3)
        tp.wait_used()
        tp.close()  # no Cancel: the stream just ends, mid-session
        s = sh.wait_state({"fault", "disarmed"}, 10)
        assert s.latched_fault == "deadman", s
        deadline = time.monotonic() + 10
        while max(sh.state().commanded_kV) > 1e-9 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert max(sh.state().commanded_kV) <= 1e-9, sh.state().commanded_kV
        assert _teleop_events(sh)[-1].startswith("the teleop stream ended (the client closed it"), _teleop_events(sh)


def _teleop_events(sh):
    """The teleop events in the history (StreamEvents with replay, read until the live ones)."""
    out = []
    call = sh._stub.StreamEvents(hs._client.pb.StreamEventsRequest(replay=True), metadata=sh._md, timeout=2)
    try:
        for e in call:
            if e.kind == "teleop":
                out.append(e.text)
    except grpc.RpcError as e:
        assert e.code() == grpc.StatusCode.DEADLINE_EXCEEDED, e
    return out


CLIENT = textwrap.dedent("""
    import sys, time
    import hasel_shoulder as hs
    sh = hs.Shoulder(sys.argv[1])
    ctl = sh.control("doomed").__enter__()
    ctl.arm()
    tp = ctl.teleop(hold_after_s=5.0).__enter__()
    tp.joint(0.0, 0.3)
    tp.wait_used()
    print("teleoperating", flush=True)
    time.sleep(60)
""")


def test_a_client_killed_mid_session_ramps_the_rig_down(start_daemon, tmp_path):
    d = start_daemon(time_scale=1.0)
    script = tmp_path / "doomed.py"
    script.write_text(CLIENT)
    p = subprocess.Popen([sys.executable, str(script), d.target], stdout=subprocess.PIPE, text=True)
    try:
        assert p.stdout.readline().strip() == "teleoperating"
        with hs.Shoulder(d.target) as sh:
            assert sh.state().state == "running"
            p.send_signal(signal.SIGKILL)
            p.wait(5)
            t0 = time.monotonic()
            s = sh.wait_state({"fault", "disarmed"}, 10)
            assert s.latched_fault == "deadman", s
            assert time.monotonic() - t0 < 5
            # The stream's end was seen (the heartbeat dead-man alone would say "lease expired").
            texts = _teleop_events(sh)
            assert texts and "ramping down" in texts[-1], texts
    finally:
        p.kill()


def test_teleop_needs_the_lease_and_an_armed_rig(start_daemon):
    d = start_daemon(time_scale=5.0)
    with hs.Shoulder(d.target) as sh:
        from hasel.shoulder.v1 import shoulder_pb2 as pb, shoulder_pb2_grpc as rpc
        stub = rpc.ShoulderStub(grpc.insecure_channel(d.target))
        with pytest.raises(grpc.RpcError) as e:
            list(stub.Teleop(iter([pb.TeleopRequest(lease_id="nope")]), timeout=5))
        assert e.value.code() == grpc.StatusCode.PERMISSION_DENIED and "lease_id" in e.value.details(), e.value
        with sh.control("disarmed") as ctl:
            with pytest.raises(hs.FailedPrecondition) as e2:
                with ctl.teleop():
                    pass
            assert "running needs state armed, not disarmed" in e2.value.details, e2.value
            ctl.arm()
            for field, kw in (("hold_after_s", {"hold_after_s": 11.0}), ("state_rate_Hz", {"state_rate_hz": 5000.0})):
                with pytest.raises(hs.InvalidArgument) as e3:
                    with ctl.teleop(**kw):
                        pass
                assert field in e3.value.details, e3.value
            assert sh.state().state == "armed"


def test_task_space_setpoints_on_self_sensing_are_held_to_the_estimators_calibrated_region(start_daemon, tmp_path):
    cfg = tmp_path / "narrow.yaml"
    cfg.write_text("calibration:\n  cone_deg: 25\n")
    d = start_daemon(time_scale=5.0, args=["--config", str(cfg), "--feedback", "self-sensing"])
    with hs.Shoulder(d.target) as sh, sh.control("region") as ctl:
        region = sh.info().estimator_covered_cone_deg + 1.0
        ctl.arm()
        with ctl.teleop(hold_after_s=5.0) as tp:
            inside = math.radians(region - 5.0)
            tp.task(L_M * math.sin(inside), 0.0, -L_M * math.cos(inside))
            beyond = math.radians(region + 2.0)
            tp.task(L_M * math.sin(beyond), 0.0, -L_M * math.cos(beyond))
            tp.wait_used()
            deadline = time.monotonic() + 5
            while not tp.refusals and time.monotonic() < deadline:
                time.sleep(0.01)
        assert len(tp.refusals) == 1 and tp.refusals[0][0] == 3, tp.refusals
        assert "estimator's calibrated region" in tp.refusals[0][1] and "self-sensing" in tp.refusals[0][1], tp.refusals
        assert tp.feedback.setpoints_accepted == 1, tp.feedback


def _steal_mid_session(start_daemon, tokens_file):
    """An operator teleoperating at 0.2 rad; an admin steals the lease and heartbeats it.
    Returns (operator Shoulder, admin Shoulder, the operator's Teleop, the admin's lease, stop)."""
    d = start_daemon(time_scale=2.0, args=["--tokens", str(tokens_file)])
    op = hs.Shoulder(d.target, token=TOKENS["operator"])
    adm = hs.Shoulder(d.target, token=TOKENS["admin"])
    pb = hs._client.pb
    ctl = op.control("operator").__enter__()
    ctl.arm()
    tp = ctl.teleop(hold_after_s=0.2).__enter__()
    tp.joint(0.0, 0.2)
    tp.wait_used()
    lease = adm._call("StealLease", pb.StealLeaseRequest(client_name="admin", reason="test: take over")).lease_id
    stop = threading.Event()

    def beat():  # the new holder's dead-man
        while not stop.wait(0.05):
            adm._call("Heartbeat", pb.HeartbeatRequest(lease_id=lease))
    threading.Thread(target=beat, daemon=True).start()
    return op, adm, tp, lease, stop


def test_after_a_steal_the_old_holders_next_setpoint_ends_its_stream_and_never_moves_the_arm(start_daemon, tokens_file):
    op, adm, tp, lease, stop = _steal_mid_session(start_daemon, tokens_file)
    try:
        time.sleep(0.5)  # the setpoints stopped: the session holds
        held = adm.state()
        tp.joint(0.0, -0.3)  # the old holder's next setpoint
        deadline = time.monotonic() + 5
        while not tp.ended and time.monotonic() < deadline:
            time.sleep(0.01)
        assert tp.ended and tp.error is not None and tp.error.code == "PERMISSION_DENIED", tp.error
        time.sleep(0.5)
        now = adm.state()
        assert now.state == "running" and now.latched_fault == "none", now  # the rig as the steal found it
        assert _dist(now.reference_mm, held.reference_mm) < 1e-3, "the old holder's setpoint moved the reference"
        tp.close()
        time.sleep(0.3)
        assert adm.state().latched_fault == "none", "the old holder's stream ending ramped the rig down"
    finally:
        stop.set()
        op.close()
        adm.close()


def test_cancel_at_full_speed_stops_within_the_jerk_limit_without_coming_back(start_daemon):
    """Regression (an outside test): Cancel swapped in a hold at the pose of that tick, and the
    reference limiter braked at full acceleration in one tick (240 000 mm/s^3 at 91 mm/s), ran
    3.9 mm past it and came back. A session now stops through its own filter."""
    d = start_daemon(time_scale=2.0)
    with hs.Shoulder(d.target) as sh, sh.control("cancel") as ctl:
        info = sh._call("GetInfo", hs._client.pb.GetInfoRequest())
        ctl.arm()
        rec = Recorder(sh)
        with ctl.teleop(hold_after_s=5.0) as tp:
            tp.joint(0.0, math.radians(40))  # far: the filter reaches full speed
            deadline = time.monotonic() + 5
            while time.monotonic() < deadline:
                s = sh.state()
                if _angle_deg(s.reference_mm) > 15.0:
                    break
                time.sleep(0.002)
            ctl.cancel()
            deadline = time.monotonic() + 5
            while not tp.ended and time.monotonic() < deadline:
                time.sleep(0.01)
            assert tp.ended and tp.error is None, tp.error
            time.sleep(0.5)
        states = rec.stop()
        assert sh.state().state == "armed"
        _check_the_envelope(states, info, when=("running", "armed"))
        # Along the direction it moved, the reference only ever went forward: no overshoot and back.
        ticks = [s for s in states if s.state in ("running", "armed") and s.sequence >= states[0].sequence]
        xs = [s.reference_mm[0] for s in ticks]  # theta > 0 moves the tip toward -x
        back = max((b - a for a, b in zip(xs, xs[1:])), default=0.0)
        assert back <= 1e-6, f"the reference came back {back:.4f} mm in one tick after the Cancel"
        assert _angle_deg(ticks[-1].reference_mm) < 40.0, "it should stop short of the setpoint, not go on to it"
        # The session ends (Armed) only once the arm is at rest: the coast is part of the run, and
        # nothing can start while it brakes. Regression (the second outside test): Armed came on
        # the next tick at 91 mm/s, the reference coasted 16 mm unrecorded, and a run sent then
        # braked at 4x the jerk limit.
        last_running = max(i for i, s in enumerate(ticks) if s.state == "running")
        first_armed = last_running + 1
        assert first_armed < len(ticks) and ticks[first_armed].state == "armed", ticks[last_running:last_running + 2]
        v = _dist(ticks[first_armed].reference_mm, ticks[first_armed - 1].reference_mm) / DT
        assert v < 1.0, f"the rig said Armed with the reference moving at {v:.1f} mm/s"
        drift = _dist(ticks[first_armed].reference_mm, ticks[-1].reference_mm)
        assert drift < 0.1, f"the reference moved {drift:.3f} mm after the session ended"


def test_a_robbed_stream_that_just_closes_leaves_the_new_holders_rig_alone(start_daemon, tokens_file):
    """Regression (an outside test): after a steal, the old holder closing its stream (leaving
    teleop(), a half-close, kill -9) latched deadman on the admin's rig."""
    op, adm, tp, lease, stop = _steal_mid_session(start_daemon, tokens_file)
    pb = hs._client.pb
    try:
        tp.close()  # no setpoint after the steal: the stream just ends
        time.sleep(0.5)
        s = adm.state()
        assert s.state == "running" and s.latched_fault == "none", s
        adm._call("Cancel", pb.CancelRequest(lease_id=lease))
        assert adm.wait_state({"armed"}, 5).state == "armed"
    finally:
        stop.set()
        op.close()
        adm.close()


def test_every_refusal_of_a_fast_stream_of_bad_setpoints_is_reported(start_daemon):
    """Regression (an outside test): one reason went out per feedback message, so above ~200 bad
    setpoints a second most reasons were lost (21 % reported at 1000/s)."""
    d = start_daemon(time_scale=1.0)
    with hs.Shoulder(d.target) as sh, sh.control("flood") as ctl:
        ctl.arm()
        with ctl.teleop(hold_after_s=5.0) as tp:
            # Bursts of 50, each as fast as Python sends, each let through before the next: the
            # promise is every refusal up to 64 between two feedback messages, and a busy host
            # may hold a message back for as long as it likes (the suite beside two `yes` loops:
            # 292 of 300 with one 300-setpoint burst).
            t0 = time.monotonic()
            for k in range(300):
                tp.joint(float("nan"), 0.0)
                if k % 50 == 49:
                    until = time.monotonic() + 10
                    while len(tp.refusals) < k + 1 and time.monotonic() < until:
                        time.sleep(0.001)
            rate = 300 / (time.monotonic() - t0)
            deadline = time.monotonic() + 10
            while (tp.feedback.setpoints_refused < 300 or len(tp.refusals) < 300) and time.monotonic() < deadline:
                time.sleep(0.01)
        assert tp.feedback.setpoints_refused == 300, tp.feedback
        assert len(tp.refusals) == 300, f"{len(tp.refusals)} of 300 reasons reported at {rate:.0f} refusals/s"
        assert [i for i, _ in tp.refusals] == list(range(2, 302)), tp.refusals[:3]


def test_a_python_session_that_ended_refuses_further_setpoints_instead_of_queueing_them(start_daemon):
    """Regression (an outside test): after the session ended, joint() queued setpoints that went
    nowhere, and wait_used() timed out instead of saying so."""
    d = start_daemon(time_scale=5.0)
    with hs.Shoulder(d.target) as sh, sh.control("ended") as ctl:
        ctl.arm()
        with ctl.teleop(hold_after_s=5.0) as tp:
            tp.joint(0.0, 0.1)
            tp.wait_used()
            ctl.cancel()  # ended from outside the session's own exit
            deadline = time.monotonic() + 5
            while not tp.ended and time.monotonic() < deadline:
                time.sleep(0.01)
            assert tp.ended and tp.error is None
            with pytest.raises(RuntimeError, match="has ended"):
                tp.joint(0.0, 0.2)
            assert tp.wait_used(1.0).setpoints_used == 1  # every setpoint was used before the end
        assert sh.state().state == "armed"


def test_a_stream_closed_right_after_cancel_does_not_ramp_down_the_braking_session(start_daemon):
    """Regression (the suite on a busy host, jog): Cancel keeps the session running while it
    brakes; a client that closed its stream right after the Cancel's answer latched deadman."""
    d = start_daemon(time_scale=2.0)
    with hs.Shoulder(d.target) as sh, sh.control("cancel-close") as ctl:
        ctl.arm()
        tp = ctl.teleop(hold_after_s=5.0).__enter__()
        tp.joint(0.0, math.radians(40))
        deadline = time.monotonic() + 5
        while _angle_deg(sh.state().reference_mm) < 15.0 and time.monotonic() < deadline:
            time.sleep(0.002)
        ctl.cancel()  # at speed: the session brakes for ~0.6 s of rig time
        tp.close()    # at once, as jog does
        s = sh.wait_state({"armed", "fault"}, 5)
        assert s.state == "armed" and s.latched_fault == "none", s
        runs = sh.runs()
        assert runs[-1].status == "cancelled", runs
