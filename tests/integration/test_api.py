"""The rest of the API end to end: the bad-input table, configure, waypoints, the live calibration,
events, the waveform, the fault log, runs and downloads, reflection."""
import os
import pathlib
import signal
import time

import grpc
import pytest

from conftest import Holder, code_of, latest, wait_state

L_M = 100.0


def channel(d):
    return grpc.insecure_channel(d.target)


@pytest.fixture
def strict_daemon(start_daemon, tmp_path):
    """A daemon with tight motion limits, so each limit can be hit on its own."""
    cfg = (pathlib.Path(__file__).parents[2] / "config" / "sim-rig.yaml").read_text()
    cfg = cfg.replace("max_accel_mm_per_s2: 1000", "max_accel_mm_per_s2: 20").replace("max_points: 100000", "max_points: 50")
    assert "max_accel_mm_per_s2: 20" in cfg and "max_points: 50" in cfg
    p = tmp_path / "strict.yaml"
    p.write_text(cfg)
    return start_daemon(args=["--config", str(p)])


def test_bad_input_table(strict_daemon, stubs):
    """Each row: the request, the code, what the message must name. Nothing changes."""
    pb, rpc = stubs
    s = rpc.ShoulderStub(channel(strict_daemon))
    # An oversize message (200 000 waypoints, ~5.8 MB) is refused by gRPC before it reaches the
    # service (max receive 4 MB). Built before the lease is taken: building it holds Python's GIL
    # longer than the 250 ms dead-man, and the heartbeat thread would starve.
    big = pb.RunTrajectoryRequest(lease_id="x", waypoints=pb.Waypoints(
        joint=[pb.JointWaypoint(t_s=i, phi_rad=0.1, theta_rad=0.1) for i in range(200000)])).SerializeToString()
    raw = channel(strict_daemon).unary_unary("/hasel.shoulder.v1.Shoulder/RunTrajectory",
                                             request_serializer=lambda b: b, response_deserializer=lambda b: b)
    code, details = code_of(lambda: raw(big))
    assert len(big) > 4 * 1024 * 1024 and code == grpc.StatusCode.RESOURCE_EXHAUSTED, (code, details)
    h = Holder(s, pb, "bad-input")
    try:
        h.arm()
        lease = h.lease
        nan = float("nan")

        def run(**kw):
            return lambda: s.RunTrajectory(pb.RunTrajectoryRequest(lease_id=lease, **kw))

        def joint(*pts):
            return pb.Waypoints(joint=[pb.JointWaypoint(t_s=t, phi_rad=p, theta_rad=q) for t, p, q in pts])

        def task(*pts):
            return pb.Waypoints(task=[pb.TaskWaypoint(t_s=t, x_mm=x, y_mm=y, z_mm=z) for t, x, y, z in pts])

        table = [
            ("non-finite", run(hold=pb.Hold(phi_rad=nan, duration_s=1)), grpc.StatusCode.INVALID_ARGUMENT, ["hold.phi_rad", "finite"]),
            ("non-finite waypoint", run(waypoints=joint((0, 0, 0), (1, nan, 0))), grpc.StatusCode.INVALID_ARGUMENT, ["waypoints.joint[1].phi_rad"]),
            ("off the sphere", run(waypoints=task((0, 0, 0, -L_M), (2, 0, 0, -L_M - 5))), grpc.StatusCode.INVALID_ARGUMENT, ["waypoints.task[1]", "sphere"]),
            ("outside the cone", run(waypoints=task((0, 0, 0, -L_M), (2, 0, L_M * 0.8, -L_M * 0.6))), grpc.StatusCode.INVALID_ARGUMENT, ["waypoints.task[1]", "cone"]),
            ("time not increasing", run(waypoints=joint((0, 0, 0), (1, 0.1, 0), (1, 0.2, 0))), grpc.StatusCode.INVALID_ARGUMENT, ["waypoints.joint[2].t_s", "strictly increasing"]),
            ("too fast", run(waypoints=joint((0, 0, 0), (0.05, 0, 0.5), (1, 0, 0.5))), grpc.StatusCode.INVALID_ARGUMENT, ["trajectory.speed_mm_per_s", "max_speed_mm_per_s"]),
            ("accelerates too hard", run(circle=pb.Circle(period_s=4, radius_mm=20)), grpc.StatusCode.INVALID_ARGUMENT, ["trajectory.accel_mm_per_s2", "max_accel_mm_per_s2"]),
            ("too many points", run(waypoints=joint(*[(i * 0.5, 0, 0) for i in range(51)])), grpc.StatusCode.INVALID_ARGUMENT, ["waypoints.joint", "max_points"]),
            ("both point lists", run(waypoints=pb.Waypoints(joint=[pb.JointWaypoint()], task=[pb.TaskWaypoint()])), grpc.StatusCode.INVALID_ARGUMENT, ["waypoints", "exactly one"]),
            ("no trajectory", run(), grpc.StatusCode.INVALID_ARGUMENT, ["trajectory", "not set"]),
            ("repeats", run(hold=pb.Hold(duration_s=1), repeats=-1), grpc.StatusCode.INVALID_ARGUMENT, ["repeats"]),
            ("cone (parametric)", run(lemniscate=pb.Lemniscate(half_width_mm=500)), grpc.StatusCode.INVALID_ARGUMENT, ["lemniscate.half_width_mm", "cone"]),
            ("unknown feedback enum", lambda: s.Configure(pb.ConfigureRequest(lease_id=lease, feedback=7)), grpc.StatusCode.INVALID_ARGUMENT, ["feedback = 7", "unknown enum"]),
            ("unknown controller enum", lambda: s.Configure(pb.ConfigureRequest(lease_id=lease, controller=9)), grpc.StatusCode.INVALID_ARGUMENT, ["controller = 9"]),
            ("negative gain", lambda: s.Configure(pb.ConfigureRequest(lease_id=lease, ff_pi_gains=pb.FfPiGains(kp_kV_per_mm=-1))), grpc.StatusCode.INVALID_ARGUMENT, ["ff_pi_gains.kp_kV_per_mm = -1"]),
            ("gain too large", lambda: s.Configure(pb.ConfigureRequest(lease_id=lease, ff_pi_gains=pb.FfPiGains(kp_kV_per_mm=1, lookahead_s=3))), grpc.StatusCode.INVALID_ARGUMENT, ["ff_pi_gains.lookahead_s = 3"]),
            ("paper gains count", lambda: s.Configure(pb.ConfigureRequest(lease_id=lease, paper_gains=pb.PaperGains(channel=[pb.PidGains()] * 3))), grpc.StatusCode.INVALID_ARGUMENT, ["paper_gains.channel = 3"]),
            ("calibration duration", lambda: list(s.Calibrate(pb.CalibrateRequest(lease_id=lease, duration_s=5))), grpc.StatusCode.INVALID_ARGUMENT, ["duration_s = 5"]),
            ("limit above the ceiling", lambda: s.SetLimits(pb.SetLimitsRequest(lease_id=lease, channel="phi1", limit_kV=6, slew_kV_per_s=1)), grpc.StatusCode.PERMISSION_DENIED, ["admin"]),
            ("stream rate", lambda: next(iter(s.StreamState(pb.StreamStateRequest(rate_Hz=-1)))), grpc.StatusCode.INVALID_ARGUMENT, ["rate_Hz = -1"]),
            # A tick interval that fits no integer: once accepted, a stream that never sent.
            ("tiny stream rate", lambda: next(iter(s.StreamState(pb.StreamStateRequest(rate_Hz=1e-300), timeout=3.0))),
             grpc.StatusCode.INVALID_ARGUMENT, ["rate_Hz = 1e-300", "0.001 Hz"]),
            ("waveform decimation", lambda: next(iter(s.StreamWaveform(pb.StreamWaveformRequest(decimation=5000)))), grpc.StatusCode.INVALID_ARGUMENT, ["decimation = 5000"]),
            ("fault log size", lambda: s.GetFaultLog(pb.GetFaultLogRequest(max_entries=20000)), grpc.StatusCode.INVALID_ARGUMENT, ["max_entries = 20000"]),
            ("run id", lambda: list(s.DownloadRun(pb.DownloadRunRequest(run_id="../etc", file="state.csv"))), grpc.StatusCode.INVALID_ARGUMENT, ["run_id = ../etc"]),
            ("run file", lambda: list(s.DownloadRun(pb.DownloadRunRequest(run_id="x", file="passwd"))), grpc.StatusCode.INVALID_ARGUMENT, ["file = passwd"]),
            ("no such run", lambda: list(s.DownloadRun(pb.DownloadRunRequest(run_id="nope", file="state.csv"))), grpc.StatusCode.NOT_FOUND, ["run_id"]),
            ("reset without reason", lambda: s.ResetFault(pb.ResetFaultRequest(lease_id=lease)), grpc.StatusCode.INVALID_ARGUMENT, ["reason"]),
            ("steal without reason", lambda: s.StealLease(pb.StealLeaseRequest()), grpc.StatusCode.PERMISSION_DENIED, ["admin"]),
        ]
        before = latest(s, pb)
        for name, call, want, needles in table:
            code, details = code_of(call)
            assert code == want, (name, code, details)
            for n in needles:
                assert n in details, (name, n, details)
        # A rejected request changes nothing: still armed, holding at rest, same settings.
        after = latest(s, pb)
        assert after.state == pb.SUPERVISOR_STATE_ARMED and after.sequence > before.sequence
        assert abs(after.reference.x_mm) < 1e-9 and abs(after.reference.y_mm) < 1e-9
        info = s.GetInfo(pb.GetInfoRequest())
        assert info.feedback_mode == pb.FEEDBACK_SELF_SENSING and info.ff_pi_gains.kp_kV_per_mm == 1.0
        # One DAQ clock on the simulated rig: no alignment to report; the rates are its DAQ's.
        assert info.backend == "sim" and not info.HasField("clock_alignment"), info.backend
        assert info.sensing_rate_Hz == 200000.0 and info.device_recoveries == 0
        # The estimator's calibrated region (issue 13): the boot calibration covers the 45 deg
        # cone (29 deg before); it is measured on mocap, so it may pass the edge by a hair.
        assert 44.0 < info.estimator_covered_cone_deg < 46.0, info.estimator_covered_cone_deg
    finally:
        h.close()


def test_waypoints_in_task_and_joint_space_start_where_the_arm_is(daemon, stubs):
    pb, rpc = stubs
    s = rpc.ShoulderStub(channel(daemon))
    h = Holder(s, pb, "waypoints")
    try:
        h.arm()
        import math
        # Task space: a point 20 deg off along theta, on the sphere.
        a = math.radians(20)
        far = pb.TaskWaypoint(t_s=0, x_mm=-L_M * math.sin(a), y_mm=0, z_mm=-L_M * math.cos(a))
        back = pb.TaskWaypoint(t_s=3, x_mm=0, y_mm=0, z_mm=-L_M)
        time.sleep(0.3)  # 6 s of rig time: the arm settles after arming (a +-4 mm swing, ~1 s)
        stream = s.StreamState(pb.StreamStateRequest())
        here = next(stream).mocap
        s.RunTrajectory(pb.RunTrajectoryRequest(lease_id=h.lease, waypoints=pb.Waypoints(task=[far, back])))
        first = next(st for st in stream if st.state == pb.SUPERVISOR_STATE_RUNNING)
        # The start is 34 mm away: the run begins with a lead-in from where the arm is, not a jump.
        d = ((first.reference.x_mm - here.x_mm) ** 2 + (first.reference.y_mm - here.y_mm) ** 2) ** 0.5
        assert d < 3.0 and first.reference.x_mm > -10.0, (first.reference, here)  # not at the far start (-34 mm)
        peak = -first.reference.x_mm
        for st in stream:
            if st.state != pb.SUPERVISOR_STATE_RUNNING:
                break
            peak = max(peak, -st.reference.x_mm)
        assert peak > 0.9 * L_M * math.sin(a)  # it went there
        stream.cancel()
        assert wait_state(s, pb, {pb.SUPERVISOR_STATE_ARMED}).state == pb.SUPERVISOR_STATE_ARMED
        # Joint space, then cancel mid-way: it holds where it is.
        r = s.RunTrajectory(pb.RunTrajectoryRequest(lease_id=h.lease, waypoints=pb.Waypoints(
            joint=[pb.JointWaypoint(t_s=0, phi_rad=0, theta_rad=0), pb.JointWaypoint(t_s=20, phi_rad=0.2, theta_rad=-0.2)])))
        assert r.state == pb.SUPERVISOR_STATE_RUNNING
        time.sleep(0.3)
        assert s.Cancel(pb.CancelRequest(lease_id=h.lease)).state == pb.SUPERVISOR_STATE_ARMED
        code, details = code_of(lambda: s.Cancel(pb.CancelRequest(lease_id=h.lease)))
        assert code == grpc.StatusCode.FAILED_PRECONDITION and "nothing is running" in details
    finally:
        h.close()


def test_configure_selects_feedback_controller_and_gains_only_while_not_running(daemon, stubs):
    pb, rpc = stubs
    s = rpc.ShoulderStub(channel(daemon))
    h = Holder(s, pb, "configure")
    try:
        r = s.Configure(pb.ConfigureRequest(lease_id=h.lease, feedback=pb.FEEDBACK_MOCAP, controller=pb.CONTROLLER_PAPER))
        assert r.feedback == pb.FEEDBACK_MOCAP and r.controller == pb.CONTROLLER_PAPER
        assert len(r.paper_gains.channel) == 4 and r.paper_gains.channel[0].kp_V_per_mm > 0  # Table II
        info = s.GetInfo(pb.GetInfoRequest())
        assert info.controller == "paper" and info.feedback == "mocap"
        h.arm()
        s.RunTrajectory(pb.RunTrajectoryRequest(lease_id=h.lease, circle=pb.Circle(period_s=10, radius_mm=10)))
        code, details = code_of(lambda: s.Configure(pb.ConfigureRequest(lease_id=h.lease, feedback=pb.FEEDBACK_SELF_SENSING)))
        assert code == grpc.StatusCode.FAILED_PRECONDITION and "running" in details
        assert wait_state(s, pb, {pb.SUPERVISOR_STATE_ARMED}).state == pb.SUPERVISOR_STATE_ARMED
        r = s.Configure(pb.ConfigureRequest(lease_id=h.lease, controller=pb.CONTROLLER_FF_PI,
                                            ff_pi_gains=pb.FfPiGains(kp_kV_per_mm=0.8, ki_kV_per_mm_s=3, lookahead_s=0.03)))
        assert r.controller == pb.CONTROLLER_FF_PI and r.ff_pi_gains.kp_kV_per_mm == 0.8 and r.feedback == pb.FEEDBACK_MOCAP
        assert s.GetInfo(pb.GetInfoRequest()).ff_pi_gains.lookahead_s == 0.03
        s.RunTrajectory(pb.RunTrajectoryRequest(lease_id=h.lease, circle=pb.Circle(period_s=10, radius_mm=10)))
        assert wait_state(s, pb, {pb.SUPERVISOR_STATE_ARMED}).state == pb.SUPERVISOR_STATE_ARMED
        runs = s.ListRuns(pb.ListRunsRequest()).runs
        assert [r.status for r in runs] == ["completed", "completed"]
        import json
        metas = [json.loads(b"".join(c.data for c in s.DownloadRun(pb.DownloadRunRequest(run_id=r.run_id, file="meta.json"))))
                 for r in runs]
        assert metas[0]["controller"]["name"] == "paper" and metas[1]["controller"]["kp_kV_per_mm"] == 0.8
    finally:
        h.close()


def test_calibration_over_the_api_streams_progress_and_loads_the_model(daemon, stubs):
    pb, rpc = stubs
    s = rpc.ShoulderStub(channel(daemon))
    h = Holder(s, pb, "calibrate")
    try:
        # Disarmed: refused, nothing loaded.
        code, details = code_of(lambda: list(s.Calibrate(pb.CalibrateRequest(lease_id=h.lease, duration_s=30))))
        assert code == grpc.StatusCode.FAILED_PRECONDITION and "armed" in details
        h.arm()
        before = s.GetInfo(pb.GetInfoRequest())
        events = s.StreamEvents(pb.StreamEventsRequest())
        progress = list(s.Calibrate(pb.CalibrateRequest(lease_id=h.lease, duration_s=60, seed=3)))
        phases = [p.phase for p in progress]
        print("calibration:", phases[:3], "...", phases[-3:], f"{progress[-1].samples} samples",
              f"test RMSE {progress[-1].test_rmse_phi_deg:.3f}/{progress[-1].test_rmse_theta_deg:.3f} deg")
        assert phases[0] == "moving" and phases[-2:] == ["fitting", "loaded"]
        fr = [p.fraction for p in progress]
        assert fr == sorted(fr) and fr[-1] == 1.0
        assert progress[-1].samples >= 60 / 0.005
        assert 0 < progress[-1].test_rmse_phi_deg < 2.0 and 0 < progress[-1].test_rmse_theta_deg < 2.0
        info = s.GetInfo(pb.GetInfoRequest())
        assert "shoulderd Calibrate" in info.estimator_provenance and "shoulderd Calibrate" not in before.estimator_provenance
        assert info.estimator_test_rmse_phi_deg == pytest.approx(progress[-1].test_rmse_phi_deg)
        assert info.feedback_mode == pb.FEEDBACK_SELF_SENSING  # restored after the mocap-feedback path
        texts = []
        for e in events:
            if e.kind == "calibration":
                texts.append(e.text)
                if e.text.startswith("loaded"):
                    break
        events.cancel()
        assert any("loaded" in t for t in texts)
        # At rest at 0 V the new estimator reads in range: the live calibration ends with the rest
        # phase, as the boot calibration does (issue 11, item 5). Without it, 0 of 100 were.
        s.Disarm(pb.DisarmRequest(lease_id=h.lease))
        assert wait_state(s, pb, {pb.SUPERVISOR_STATE_DISARMED}).state == pb.SUPERVISOR_STATE_DISARMED
        time.sleep(0.5)
        at_rest = []
        for st in s.StreamState(pb.StreamStateRequest()):
            at_rest.append(st.estimate_in_range)
            if len(at_rest) >= 100:
                break
        assert all(at_rest), f"at rest after a live calibration the estimate was in range on {sum(at_rest)} of 100 ticks"
        h.arm()
        # The loaded model closes the loop: a self-sensing lemniscate tracks.
        stream = s.StreamState(pb.StreamStateRequest())
        s.RunTrajectory(pb.RunTrajectoryRequest(lease_id=h.lease, lemniscate=pb.Lemniscate()))
        se, n, t0 = 0.0, 0, None
        for st in stream:
            if st.state == pb.SUPERVISOR_STATE_RUNNING:
                t0 = t0 if t0 is not None else st.t_s
                if st.t_s - t0 > 4.0 and st.mocap_valid:
                    se += (st.reference.x_mm - st.mocap.x_mm) ** 2 + (st.reference.y_mm - st.mocap.y_mm) ** 2 + (st.reference.z_mm - st.mocap.z_mm) ** 2
                    n += 1
            elif t0 is not None:
                break
        stream.cancel()
        rmse = (se / n) ** 0.5
        print(f"self-sensing lemniscate on the live-calibrated model: {rmse:.3f} mm")
        assert rmse < 1.5
        # A cancelled calibration loads nothing.
        prov = s.GetInfo(pb.GetInfoRequest()).estimator_provenance
        cal = s.Calibrate(pb.CalibrateRequest(lease_id=h.lease, duration_s=60, seed=4))
        assert next(cal).phase == "moving"
        s.Cancel(pb.CancelRequest(lease_id=h.lease))
        code, details = code_of(lambda: list(cal))
        assert code == grpc.StatusCode.ABORTED and "nothing was loaded" in details
        assert s.GetInfo(pb.GetInfoRequest()).estimator_provenance == prov
    finally:
        h.close()


def test_events_waveform_fault_log_and_downloads(daemon, stubs):
    pb, rpc = stubs
    s = rpc.ShoulderStub(channel(daemon))
    # The raw waveform, decimated: 4 channels of the 2 kHz excitation.
    w = next(iter(s.StreamWaveform(pb.StreamWaveformRequest(decimation=10))))
    assert w.channels == 4 and w.sample_rate_Hz == 20000.0 and len(w.codes) == 4 * 100
    ch0 = w.codes[0::4]
    assert max(ch0) - min(ch0) > 100  # a sine, not a flat line
    # Events: lease, state changes, the e-stop, its reset, in order.
    events = s.StreamEvents(pb.StreamEventsRequest(replay=True))
    h = Holder(s, pb, "events")
    h.arm()
    t0 = latest(s, pb).t_s
    s.EStop(pb.EStopRequest(reason="event test"))
    t1 = wait_state(s, pb, {pb.SUPERVISOR_STATE_ESTOPPED}).t_s
    # A refused command is in the safety log too (it was not, issue 11): arming while e-stopped.
    code, details = code_of(lambda: s.Arm(pb.ArmRequest(lease_id=h.lease)))
    assert code == grpc.StatusCode.FAILED_PRECONDITION, (code, details)
    s.ResetFault(pb.ResetFaultRequest(lease_id=h.lease, reason="event test done"))
    seen, seqs = [], []
    for e in events:
        seqs.append(e.sequence)
        seen.append((e.kind, e.to))
        if e.kind == "reset":
            break
    events.cancel()
    h.close()
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
    kinds = [k for k, _ in seen]
    assert "lease" in kinds and "estop" in kinds and kinds[-1] == "reset"
    assert ("state", pb.SUPERVISOR_STATE_ARMED) in seen and ("state", pb.SUPERVISOR_STATE_ESTOPPED) in seen
    # The fault log: the same lines as the file, the black box only on request.
    time.sleep(0.05)
    log = s.GetFaultLog(pb.GetFaultLogRequest())
    assert log.total_entries >= 4 and any('"to":"estopped"' in l for l in log.json_lines)
    assert all("black_box" not in l for l in log.json_lines)
    file_lines = [l for l in (daemon.runs_dir / "safety-log.jsonl").read_text().split("\n") if l]
    assert log.total_entries == len(file_lines)
    # A fault's t_s is rig time, the clock of StreamState and state.csv (it was the trajectory's
    # time, which restarts every run); the trajectory's time is beside it.
    import json as _json
    estop = [e for e in map(_json.loads, log.json_lines) if e.get("kind") == "fault" and e.get("code") == "estop"][-1]
    assert t0 - 0.01 <= estop["t_s"] <= t1 + 0.01, (t0, estop, t1)
    assert 0 <= estop["trajectory_t_s"] < estop["t_s"], estop
    refused = [e for e in map(_json.loads, log.json_lines) if e.get("kind") == "refused"]
    assert any(e["text"].startswith("arm: refused") for e in refused), refused


def test_download_streams_a_recording_byte_for_byte(daemon, stubs):
    pb, rpc = stubs
    s = rpc.ShoulderStub(channel(daemon))
    h = Holder(s, pb, "download")
    try:
        h.arm()
        s.RunTrajectory(pb.RunTrajectoryRequest(lease_id=h.lease, lemniscate=pb.Lemniscate()))
        assert wait_state(s, pb, {pb.SUPERVISOR_STATE_ARMED}).state == pb.SUPERVISOR_STATE_ARMED
        time.sleep(0.3)
    finally:
        h.close()
    runs = s.ListRuns(pb.ListRunsRequest()).runs
    assert len(runs) == 1 and runs[0].status == "completed" and "lemniscate" in runs[0].trajectory
    chunks = list(s.DownloadRun(pb.DownloadRunRequest(run_id=runs[0].run_id, file="state.csv")))
    data = b"".join(c.data for c in chunks)
    assert len(chunks) > 1 and chunks[-1].last and [c.offset for c in chunks][1] == len(chunks[0].data)
    on_disk = (daemon.runs_dir / runs[0].run_id / "state.csv").read_bytes()
    assert data == on_disk and runs[0].state_csv_bytes == len(on_disk) == chunks[0].total_bytes


def reflection_services(d):
    """grpc.reflection.v1alpha list_services by hand (Debian ships no grpcio-reflection): field 7 of
    the request; the reply's service names are plain strings in it."""
    call = channel(d).stream_stream("/grpc.reflection.v1alpha.ServerReflection/ServerReflectionInfo",
                                    request_serializer=lambda b: b, response_deserializer=lambda b: b)
    return b"".join(call(iter([b"\x3a\x00"]), timeout=5))


def test_reflection_is_off_by_default_and_on_with_the_flag(daemon, start_daemon):
    code, _ = code_of(lambda: reflection_services(daemon))
    assert code == grpc.StatusCode.UNIMPLEMENTED
    on = start_daemon(args=["--reflection"])
    assert b"hasel.shoulder.v1.Shoulder" in reflection_services(on)


def test_get_info_reports_the_loops_host_and_its_timing_profile(start_daemon, stubs):
    """Issue 11, item 12: what the host granted the loop, and the timing bounds it runs under."""
    pb, rpc = stubs
    d = start_daemon(args=["--loop-cpu", "0"])
    rt = rpc.ShoulderStub(channel(d)).GetInfo(pb.GetInfoRequest()).realtime
    assert rt.pinned and rt.cpu_affinity == "0", rt
    # The default profile is standard: 10 late ticks in a row or 40 in 1 s, a 50 ms freeze bound.
    assert rt.watchdog_stale_s == 0.05 and rt.deadline_misses_to_fault == 10, rt
    assert rt.deadline_misses_in_window == 40 and rt.deadline_window_s == 1.0, rt
    assert rt.timing_profile == "standard" and rt.ticks > 0, rt
    assert rt.compute_max_s > 0 and rt.wake_jitter_max_s >= rt.wake_jitter_p99_s, rt
    # --timing-profile overrides the config's profile.
    rt = rpc.ShoulderStub(channel(start_daemon(args=["--timing-profile", "strict"]))).GetInfo(pb.GetInfoRequest()).realtime
    assert rt.timing_profile == "strict" and rt.watchdog_stale_s == 0.02 and rt.deadline_misses_to_fault == 3, rt
    bad = start_daemon(args=["--timing-profile", "lax"], expect_fail=True)
    assert bad.proc.wait(timeout=30) != 0 and "--timing-profile" in bad.proc.stderr.read()


def test_a_whole_process_stall_with_hv_on_faults_by_its_length(start_daemon, stubs, tmp_path):
    """Issue 11, item 12: a 400 ms SIGSTOP of shoulderd used to reach the supervisor as one late tick,
    which the budget rides out. Its length (80 periods) is what it left HV unsupervised."""
    pb, rpc = stubs
    cfg = tmp_path / "long-deadman.yaml"  # the stall must not look like a lost lease instead
    cfg.write_text(f"extends: {pathlib.Path(__file__).parents[2] / 'config' / 'sim-rig.yaml'}\nservice: {{deadman_s: 5.0}}\n")
    d = start_daemon(time_scale=1.0, args=["--config", str(cfg)])
    s = rpc.ShoulderStub(channel(d))
    h = Holder(s, pb, "stall")
    try:
        h.arm()
        os.kill(d.proc.pid, signal.SIGSTOP)
        time.sleep(0.4)
        os.kill(d.proc.pid, signal.SIGCONT)
        st = wait_state(s, pb, {pb.SUPERVISOR_STATE_FAULT}, timeout_s=10)
        rt = s.GetInfo(pb.GetInfoRequest()).realtime
        assert st.state == pb.SUPERVISOR_STATE_FAULT and st.latched_fault in ("loop_deadline", "watchdog"), \
            f"after a 400 ms stall while armed: state {st.state}, fault '{st.latched_fault}', realtime {rt}"
        assert rt.missed_periods >= 70 and rt.longest_stall_s >= 0.35, rt
    finally:
        h.close()
