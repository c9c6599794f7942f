"""Issue 11, items 1-3 and 8, end to end: what a client's requests can make the rig do. Arming
never moves the arm; the motion limits are checked on what the loop executes, at its rate; one
workspace check covers every way of naming a pose; a huge waypoint list neither starves the lease's
heartbeats nor holds up shutdown."""
import math
import threading
import time

import grpc

from conftest import Holder, code_of, latest, wait_state

L_M = 100.0


def channel(d):
    return grpc.insecure_channel(d.target)


def angle_from_rest_deg(v):
    n = math.sqrt(v.x_mm ** 2 + v.y_mm ** 2 + v.z_mm ** 2)
    return math.degrees(math.acos(max(-1.0, min(1.0, -v.z_mm / n)))) if n > 0 else float("nan")


def follow(s, pb, ticks):
    """The next `ticks` states, every tick."""
    out = []
    stream = s.StreamState(pb.StreamStateRequest())
    for st in stream:
        out.append(st)
        if len(out) >= ticks:
            break
    stream.cancel()
    return out


def test_arming_never_moves_the_arm(daemon, stubs):
    """Item 1: go to 20 deg, disarm (the arm falls back to rest), arm with no run. The reference
    stays at rest and so does the arm; before, the controller servoed to the last run's end."""
    pb, rpc = stubs
    s = rpc.ShoulderStub(channel(daemon))
    h = Holder(s, pb, "arm-twice")
    try:
        assert s.Configure(pb.ConfigureRequest(lease_id=h.lease, feedback=pb.FEEDBACK_MOCAP)).feedback == pb.FEEDBACK_MOCAP
        h.arm()
        s.RunTrajectory(pb.RunTrajectoryRequest(lease_id=h.lease, go_to=pb.GoTo(theta_rad=math.radians(20), duration_s=2)))
        st = wait_state(s, pb, {pb.SUPERVISOR_STATE_ARMED}, timeout_s=30)
        assert st.state == pb.SUPERVISOR_STATE_ARMED, st
        assert angle_from_rest_deg(st.mocap) > 15.0, f"the go-to reached {angle_from_rest_deg(st.mocap):.1f} deg"
        s.Disarm(pb.DisarmRequest(lease_id=h.lease))
        assert wait_state(s, pb, {pb.SUPERVISOR_STATE_DISARMED}).state == pb.SUPERVISOR_STATE_DISARMED
        follow(s, pb, 400)  # 2 s of rig time at 0 V: the arm hangs at rest
        before = latest(s, pb)
        assert angle_from_rest_deg(before.mocap) < 3.0, f"disarmed at {angle_from_rest_deg(before.mocap):.1f} deg"
        s.Arm(pb.ArmRequest(lease_id=h.lease))
        states = follow(s, pb, 600)  # 3 s of rig time after the arm request
        armed = [x for x in states if x.state == pb.SUPERVISOR_STATE_ARMED]
        assert len(armed) > 400, f"armed for {len(armed)} ticks; last state {states[-1].state}, fault '{states[-1].latched_fault}'"
        worst_arm = max(angle_from_rest_deg(x.mocap) for x in armed if x.mocap_valid)
        worst_ref = max(angle_from_rest_deg(x.reference) for x in armed)
        print(f"after arming: the arm at most {worst_arm:.2f} deg from rest, the reference {worst_ref:.2f} deg")
        assert worst_ref < 0.5, f"the reference moved to {worst_ref:.1f} deg on arming"
        assert worst_arm < 3.0, f"the arm moved to {worst_arm:.1f} deg on arming"
        assert states[-1].latched_fault in ("", "none"), states[-1].latched_fault
    finally:
        h.close()


def test_motion_limits_and_the_workspace_are_checked_on_what_the_loop_executes(daemon, stubs):
    """Items 2 and 3 over the API: each is refused, naming what, and nothing moves."""
    pb, rpc = stubs
    s = rpc.ShoulderStub(channel(daemon))
    h = Holder(s, pb, "envelope")
    try:
        h.arm()
        zigzag = pb.Waypoints(joint=[pb.JointWaypoint(t_s=0.005 * k, phi_rad=(0.0 if k % 2 == 0 else (0.78 if k % 4 == 1 else -0.78)))
                                     for k in range(201)])
        rows = [
            ("fast circle", dict(circle=pb.Circle(period_s=0.01, radius_mm=20)), ["speed_mm_per_s"]),
            ("circle at the loop's period", dict(circle=pb.Circle(period_s=0.005, radius_mm=20)), ["speed_mm_per_s"]),
            ("zigzag between ticks", dict(waypoints=zigzag), ["speed_mm_per_s"]),
            ("joint hold outside the cone", dict(hold=pb.Hold(phi_rad=0.78, theta_rad=0.78, duration_s=1)), ["hold", "workspace cone"]),
            ("joint go-to outside the cone", dict(go_to=pb.GoTo(phi_rad=-0.78, theta_rad=0.78, duration_s=5)), ["goto", "workspace cone"]),
            ("joint waypoint outside the cone", dict(waypoints=pb.Waypoints(joint=[pb.JointWaypoint(t_s=0), pb.JointWaypoint(t_s=5, phi_rad=0.7, theta_rad=-0.7)])),
             ["waypoints.joint[1]", "workspace cone"]),
        ]
        for what, kw, names in rows:
            code, details = code_of(lambda: s.RunTrajectory(pb.RunTrajectoryRequest(lease_id=h.lease, **kw)))
            assert code == grpc.StatusCode.INVALID_ARGUMENT, (what, code, details)
            for n in names:
                assert n in details, (what, details)
        st = latest(s, pb)
        assert st.state == pb.SUPERVISOR_STATE_ARMED, "a refused request changed the state"
        # A slow circle at the edge of what is allowed is accepted whatever the lead-in.
        r = s.RunTrajectory(pb.RunTrajectoryRequest(lease_id=h.lease, circle=pb.Circle(period_s=4, radius_mm=10)))
        assert r.state == pb.SUPERVISOR_STATE_RUNNING
    finally:
        h.close()


def big_waypoints(pb, lease, n=100000):
    # 100 000 points over 3 000 s, slowly varying: valid, and the most a request may hold.
    return pb.RunTrajectoryRequest(lease_id=lease, waypoints=pb.Waypoints(joint=[
        pb.JointWaypoint(t_s=0.03 * i, phi_rad=0.2 * math.sin(i * 1e-3), theta_rad=0.2 * math.cos(i * 1e-3) - 0.2)
        for i in range(n)]))


def test_huge_waypoint_lists_validate_off_the_lease_path_and_sigterm_still_exits(start_daemon, stubs):
    """Item 8: three requests of 100 000 waypoints at once. The heartbeats go on (the lease holds),
    each request is answered, and SIGTERM during a validation exits promptly."""
    pb, rpc = stubs
    d = start_daemon()
    s = rpc.ShoulderStub(channel(d))
    reqs = [big_waypoints(pb, "") for _ in range(3)]  # built before the lease: building holds the GIL
    h = Holder(s, pb, "big")
    try:
        h.arm()
        for r in reqs:
            r.lease_id = h.lease
        answers = []

        def send(r):
            t0 = time.time()
            code, details = code_of(lambda: s.RunTrajectory(r, timeout=60))
            answers.append((code, details, time.time() - t0))

        threads = [threading.Thread(target=send, args=(r,)) for r in reqs]
        for t in threads:
            t.start()
        for t in threads:
            t.join(90)
        print("answers:", [(c.name, round(dt, 2)) for c, _, dt in answers])
        assert len(answers) == 3
        codes = sorted(c.name for c, _, _ in answers)
        # One runs; the others find it running (or the validation queue full): every one is answered.
        assert codes.count("OK") == 1, answers
        assert all(c in (grpc.StatusCode.OK, grpc.StatusCode.FAILED_PRECONDITION, grpc.StatusCode.RESOURCE_EXHAUSTED)
                   for c, _, _ in answers), answers
        # The lease survived: a heartbeat with it still works, and no dead-man fault latched.
        s.Heartbeat(pb.HeartbeatRequest(lease_id=h.lease))
        st = latest(s, pb)
        assert st.state == pb.SUPERVISOR_STATE_RUNNING, (st.state, st.latched_fault)
        # SIGTERM while another huge request is being validated.
        threading.Thread(target=lambda: code_of(lambda: s.RunTrajectory(reqs[0], timeout=60)), daemon=True).start()
        time.sleep(0.05)
        t0 = time.time()
        rc = d.stop(timeout=30)
        print(f"SIGTERM to exit: {time.time() - t0:.2f} s")
        assert rc == 0
    finally:
        h.close()
