"""shoulderd end to end over gRPC on loopback: leases, commands, status codes, e-stop, dead-man,
streaming, tracking, shutdown. Behaviour is asserted; measured times are printed, not asserted."""
import json
import re
import threading
import time

import grpc
import pytest

from conftest import Heartbeat, Holder, code_of, latest, wait_state


def channel(daemon):
    return grpc.insecure_channel(daemon.target)


def test_info_describes_the_rig(daemon, stubs):
    pb, rpc = stubs
    info = rpc.ShoulderStub(channel(daemon)).GetInfo(pb.GetInfoRequest())
    assert info.api_version == "hasel.shoulder.v1"
    assert [c.name for c in info.channels] == ["phi1", "phi2", "theta1", "theta2"]
    assert info.channels[0].amplifier_gain_V_per_V == 2000.0
    assert all(c.limit_kV <= 5.5 for c in info.channels)
    assert info.loop_rate_Hz == 200.0 and info.estimator_loaded


def test_starts_disarmed_at_zero_volts(daemon, stubs):
    pb, rpc = stubs
    st = latest(rpc.ShoulderStub(channel(daemon)), pb)
    assert st.state == pb.SUPERVISOR_STATE_DISARMED
    assert list(st.commanded_kV) == [0.0, 0.0, 0.0, 0.0]


def test_one_lease_holder_and_status_codes(daemon, stubs):
    pb, rpc = stubs
    a, b = rpc.ShoulderStub(channel(daemon)), rpc.ShoulderStub(channel(daemon))
    lease = a.AcquireLease(pb.AcquireLeaseRequest(client_name="a"))
    hb = Heartbeat(a, pb, lease.lease_id)
    try:
        code, details = code_of(lambda: b.AcquireLease(pb.AcquireLeaseRequest(client_name="b")))
        assert code == grpc.StatusCode.FAILED_PRECONDITION and "'a'" in details
        code, details = code_of(lambda: b.Arm(pb.ArmRequest(lease_id="not-a-lease")))
        assert code == grpc.StatusCode.PERMISSION_DENIED and "lease_id" in details
        code, details = code_of(lambda: a.RunTrajectory(pb.RunTrajectoryRequest(lease_id=lease.lease_id, hold=pb.Hold(duration_s=1))))
        assert code == grpc.StatusCode.FAILED_PRECONDITION and "armed" in details  # running while disarmed
        # Bad input: INVALID_ARGUMENT naming the field; nothing changes.
        code, details = code_of(lambda: a.RunTrajectory(pb.RunTrajectoryRequest(lease_id=lease.lease_id, circle=pb.Circle(period_s=-1, radius_mm=10))))
        assert code == grpc.StatusCode.INVALID_ARGUMENT and "circle.period_s" in details
        code, details = code_of(lambda: a.RunTrajectory(pb.RunTrajectoryRequest(lease_id=lease.lease_id, hold=pb.Hold(phi_rad=float("nan"), duration_s=1))))
        assert code == grpc.StatusCode.INVALID_ARGUMENT and "hold.phi_rad" in details
        code, details = code_of(lambda: a.RunTrajectory(pb.RunTrajectoryRequest(lease_id=lease.lease_id, lemniscate=pb.Lemniscate(half_width_mm=500))))
        assert code == grpc.StatusCode.INVALID_ARGUMENT and "workspace cone" in details
        code, details = code_of(lambda: a.RunTrajectory(pb.RunTrajectoryRequest(lease_id=lease.lease_id)))
        assert code == grpc.StatusCode.INVALID_ARGUMENT and "trajectory" in details
        code, details = code_of(lambda: a.ResetFault(pb.ResetFaultRequest(lease_id=lease.lease_id)))
        assert code == grpc.StatusCode.INVALID_ARGUMENT and "reason" in details
        code, details = code_of(lambda: next(iter(a.StreamState(pb.StreamStateRequest(rate_Hz=-5)))))
        assert code == grpc.StatusCode.INVALID_ARGUMENT and "rate_Hz" in details
        assert latest(a, pb).state == pb.SUPERVISOR_STATE_DISARMED
    finally:
        hb.stop = True


def test_estop_from_an_observer_while_another_client_holds_the_lease(daemon, stubs):
    pb, rpc = stubs
    holder, observer = rpc.ShoulderStub(channel(daemon)), rpc.ShoulderStub(channel(daemon))
    lease = holder.AcquireLease(pb.AcquireLeaseRequest(client_name="holder"))
    hb = Heartbeat(holder, pb, lease.lease_id)
    try:
        holder.Arm(pb.ArmRequest(lease_id=lease.lease_id))
        st = wait_state(observer, pb, {pb.SUPERVISOR_STATE_ARMED})
        assert st.state == pb.SUPERVISOR_STATE_ARMED
        time.sleep(0.2)
        assert max(latest(observer, pb).commanded_kV) > 0.5  # holding, co-contracted
        r = observer.EStop(pb.EStopRequest(reason="test"))
        assert r.state == pb.SUPERVISOR_STATE_ESTOPPED
        st = wait_state(observer, pb, {pb.SUPERVISOR_STATE_ESTOPPED})
        assert st.state == pb.SUPERVISOR_STATE_ESTOPPED and list(st.commanded_kV) == [0.0] * 4
        code, _ = code_of(lambda: holder.Arm(pb.ArmRequest(lease_id=lease.lease_id)))
        assert code == grpc.StatusCode.FAILED_PRECONDITION  # latched
        holder.ResetFault(pb.ResetFaultRequest(lease_id=lease.lease_id, reason="e-stop test done"))
        assert wait_state(observer, pb, {pb.SUPERVISOR_STATE_DISARMED}).state == pb.SUPERVISOR_STATE_DISARMED
    finally:
        hb.stop = True


def test_lost_heartbeat_ramps_the_rig_down(daemon, stubs):
    pb, rpc = stubs
    s = rpc.ShoulderStub(channel(daemon))
    lease = s.AcquireLease(pb.AcquireLeaseRequest(client_name="gone"))
    hb = Heartbeat(s, pb, lease.lease_id)
    s.Arm(pb.ArmRequest(lease_id=lease.lease_id))
    assert wait_state(s, pb, {pb.SUPERVISOR_STATE_ARMED}).state == pb.SUPERVISOR_STATE_ARMED
    time.sleep(0.2)
    hb.stop = True  # the holder goes silent
    t0 = time.time()
    st = wait_state(s, pb, {pb.SUPERVISOR_STATE_FAULT})
    print(f"dead-man fault {time.time() - t0:.3f} s after the last heartbeat window began")
    assert st.latched_fault == "deadman"
    st = wait_state(s, pb, set(), timeout_s=1.0)
    assert max(st.commanded_kV) == 0.0  # ramped down
    code, _ = code_of(lambda: s.Heartbeat(pb.HeartbeatRequest(lease_id=lease.lease_id)))
    assert code == grpc.StatusCode.PERMISSION_DENIED  # the lease ended
    # The event log says how long the holder was silent, measured, beside the limit: a reader can
    # tell a client that stopped from one that was late by a hiccup.
    expired = []
    try:
        for e in s.StreamEvents(pb.StreamEventsRequest(replay=True), timeout=2.0):
            if e.kind == "lease" and "expired" in e.text:
                expired.append(e.text)
                break
    except grpc.RpcError:
        pass
    assert expired, "no 'lease expired' event in the history"
    m = re.search(r"no heartbeat for ([0-9.]+) ms \(dead-man ([0-9.]+) ms\)", expired[0])
    assert m, f"the expiry event does not name the measured gap: {expired[0]!r}"
    assert float(m.group(1)) >= float(m.group(2)), expired[0]


def shoulder_sim_rmse(request, feedback):
    """shoulder-sim's RMSE for our controller on the lemniscate (same config, same seed)."""
    import json
    import pathlib
    import subprocess
    sim = request.config.getoption("--shoulder-sim") or str(pathlib.Path(request.config.getoption("--shoulderd")).parent / "shoulder-sim")
    out = subprocess.run([sim, "--json", "--no-timing", "--no-plots", "track", "--trajectory", "lemniscate",
                          "--feedback", feedback, "--controller", "ff-pi"], check=True, capture_output=True, text=True).stdout
    runs = json.loads(out)["tracking"]
    return runs[0]["rmse_mm"]


@pytest.mark.parametrize("feedback", ["self-sensing", "mocap"])
def test_lemniscate_streams_at_the_full_rate_and_tracks_like_shoulder_sim(request, start_daemon, stubs, feedback):
    """A fast client gets every tick (no sequence gap) for a whole run; the recorded RMSE over the
    last period matches shoulder-sim's for the same seed (which measures the last of 4 periods
    against the true tip; here the last of 2 against mocap)."""
    pb, rpc = stubs
    d = start_daemon(time_scale=5)  # 1000 states/s: a Python client keeps up (docs/PERFORMANCE.md)
    s = rpc.ShoulderStub(channel(d))
    h = Holder(s, pb, "track")
    try:
        fb = pb.FEEDBACK_MOCAP if feedback == "mocap" else pb.FEEDBACK_SELF_SENSING
        assert s.Configure(pb.ConfigureRequest(lease_id=h.lease, feedback=fb)).feedback == fb
        h.arm()
        stream = s.StreamState(pb.StreamStateRequest())
        first = next(stream)
        r = s.RunTrajectory(pb.RunTrajectoryRequest(lease_id=h.lease, lemniscate=pb.Lemniscate(), repeats=2))
        assert r.state == pb.SUPERVISOR_STATE_RUNNING
        # Each state with how long after its publication this client got it (the same host's
        # CLOCK_MONOTONIC on both sides).
        seqs, lags, running = [first.sequence], [time.monotonic_ns() - first.published_steady_ns], 0
        for st in stream:
            seqs.append(st.sequence)
            lags.append(time.monotonic_ns() - st.published_steady_ns)
            if st.state == pb.SUPERVISOR_STATE_RUNNING:
                running += 1
            elif running:
                break
        stream.cancel()
        gaps = [(a, b, lag) for a, b, lag in zip(seqs, seqs[1:], lags[1:]) if b != a + 1]
        print(f"{feedback}: {len(seqs)} states streamed, {running} running, gaps {gaps[:5]}, "
              f"client lag p50 {sorted(lags)[len(lags) // 2] / 1e6:.2f} ms, max {max(lags) / 1e6:.1f} ms")
        # The service keeps 32 states per subscriber (StateWriter::kPending; 32 ms of wall time at
        # x5) and drops the oldest only for a client that far behind: the state after a gap is
        # then at least ~31 ticks old. A gap after a fresh state is the service losing ticks for a
        # client that kept up. Regression (a busy-machine run): this asserted no gap at all, which
        # a Python client starved of CPU by two busy loops cannot promise.
        wall_tick_ns = 0.005 / 5 * 1e9
        fresh = [(a, b, lag / 1e6) for a, b, lag in gaps if lag < 0.8 * 32 * wall_tick_ns]
        assert not fresh, f"ticks missed by a client that kept up (before, after, its lag ms): {fresh[:5]}"
        assert running >= (2 + 2 * 25) / 0.005 - 2 - sum(b - a - 1 for a, b, _ in gaps)
    finally:
        h.close()
    time.sleep(0.3)  # the recorder closes the run
    _, rows, meta = read_run(d.runs_dir)
    assert meta["status"] == "completed" and meta["feedback"] == feedback
    t_end = float(rows[-1]["t_s"])
    se, n = 0.0, 0
    for r in rows:
        if float(r["t_s"]) >= t_end - 25.0 and r["mocap_valid"] == "1":
            se += sum((float(r[f"reference_{a}_mm"]) - float(r[f"mocap_{a}_mm"])) ** 2 for a in "xyz")
            n += 1
    rmse = (se / n) ** 0.5
    sim = shoulder_sim_rmse(request, feedback)
    print(f"{feedback}: RMSE over gRPC {rmse:.3f} mm ({n} samples), shoulder-sim {sim:.3f} mm")
    assert n > 4000
    assert abs(rmse - sim) <= max(0.15, 0.35 * sim), "the service's tracking differs from shoulder-sim's"


def test_sigterm_ramps_down_exits_zero_and_a_restart_comes_up_disarmed(request, tmp_path, stubs):
    pb, rpc = stubs
    from conftest import Daemon
    d = Daemon(request.config.getoption("--shoulderd"), tmp_path / "runs")
    s = rpc.ShoulderStub(channel(d))
    lease = s.AcquireLease(pb.AcquireLeaseRequest(client_name="sig"))
    hb = Heartbeat(s, pb, lease.lease_id)
    s.Arm(pb.ArmRequest(lease_id=lease.lease_id))
    assert wait_state(s, pb, {pb.SUPERVISOR_STATE_ARMED}).state == pb.SUPERVISOR_STATE_ARMED
    stream = s.StreamState(pb.StreamStateRequest(rate_Hz=20))
    next(stream)
    hb.stop = True
    assert d.stop() == 0
    # Every stream ends with a status (OK at shutdown): the iteration finishes instead of hanging.
    rest = list(stream)
    assert len(rest) < 2000
    d2 = Daemon(request.config.getoption("--shoulderd"), tmp_path / "runs")
    st = latest(rpc.ShoulderStub(channel(d2)), pb)
    assert st.state == pb.SUPERVISOR_STATE_DISARMED and list(st.commanded_kV) == [0.0] * 4
    assert d2.stop() == 0
    log = (tmp_path / "runs" / "safety-log.jsonl").read_text()
    assert '"to":"stopping"' in log  # the SIGTERM ramp-down is in the safety log


def read_run(runs_dir):
    import csv
    import json
    dirs = sorted(p for p in runs_dir.iterdir() if p.is_dir())
    assert dirs, "no run directory"
    text = (dirs[-1] / "state.csv").read_text()
    lines = text.split("\n")
    header, body = lines[0].split(","), [l for l in lines[1:] if l]
    rows = []
    for i, line in enumerate(body):
        cells = line.split(",")
        if len(cells) != len(header):
            assert i == len(body) - 1 and not text.endswith("\n"), f"row {i} is incomplete and not the last"
            break  # only the very last line may be cut by a kill -9
        rows.append(dict(zip(header, cells)))
    return dirs[-1], rows, json.loads((dirs[-1] / "meta.json").read_text())


def test_a_run_is_recorded_without_losing_a_tick(daemon, stubs, tmp_path):
    pb, rpc = stubs
    s = rpc.ShoulderStub(channel(daemon))
    lease = s.AcquireLease(pb.AcquireLeaseRequest(client_name="rec"))
    hb = Heartbeat(s, pb, lease.lease_id)
    try:
        s.Arm(pb.ArmRequest(lease_id=lease.lease_id))
        assert wait_state(s, pb, {pb.SUPERVISOR_STATE_ARMED}).state == pb.SUPERVISOR_STATE_ARMED
        time.sleep(0.15)  # 3 s of rig time: the arm settles after arming
        # A gentle circle (16 mm/s): the point is the recording, not the tracking.
        s.RunTrajectory(pb.RunTrajectoryRequest(lease_id=lease.lease_id, circle=pb.Circle(period_s=4, radius_mm=10)))
        time.sleep(0.2)
        assert wait_state(s, pb, {pb.SUPERVISOR_STATE_ARMED}).state == pb.SUPERVISOR_STATE_ARMED
        time.sleep(0.3)  # the recorder closes the run
        d, rows, meta = read_run(daemon.runs_dir)
        seqs = [int(r["sequence"]) for r in rows]
        assert seqs == list(range(seqs[0], seqs[0] + len(seqs))), "a tick is missing from the recording"
        assert abs(len(rows) - (2.0 + 4.0) / 0.005) <= 2  # 2 s lead-in + one 4 s circle at 200 Hz
        # Every Running tick, then the tick the run ended, in the state it ended in (issue 15).
        assert all(r["state"] == "running" for r in rows[:-1]) and rows[-1]["state"] == "armed", rows[-1]
        assert meta["status"] == "completed" and meta["dropped_samples"] == 0
        assert "circle" in meta["trajectory"] and meta["estimator"]["format"] == "hasel.polynomial_model/1"
        assert meta["rig"]["channels"][0]["amplifier_gain_V_per_V"] == 2000.0
    finally:
        hb.stop = True


def test_after_kill_9_the_recording_reads_back_whole_but_its_last_100_ms(request, daemon, stubs, tmp_path):
    import signal as sig
    pb, rpc = stubs
    s = rpc.ShoulderStub(channel(daemon))
    lease = s.AcquireLease(pb.AcquireLeaseRequest(client_name="kill"))
    hb = Heartbeat(s, pb, lease.lease_id)
    s.Arm(pb.ArmRequest(lease_id=lease.lease_id))
    assert wait_state(s, pb, {pb.SUPERVISOR_STATE_ARMED}).state == pb.SUPERVISOR_STATE_ARMED
    s.RunTrajectory(pb.RunTrajectoryRequest(lease_id=lease.lease_id, lemniscate=pb.Lemniscate()))
    time.sleep(0.6)
    seq_at_kill = latest(s, pb).sequence
    daemon.proc.send_signal(sig.SIGKILL)
    daemon.proc.wait()
    hb.stop = True
    d, rows, meta = read_run(daemon.runs_dir)
    seqs = [int(r["sequence"]) for r in rows]
    assert len(seqs) > 100 and seqs == list(range(seqs[0], seqs[0] + len(seqs)))
    ticks_per_100ms = 0.1 * 200 * 20  # 200 Hz at time scale 20
    print(f"kill -9: last recorded tick {seqs[-1]}, last streamed tick {seq_at_kill}")
    assert seqs[-1] >= seq_at_kill - ticks_per_100ms
    assert meta["status"] == "running"  # it never got to write a final status
    # A restart after the kill comes up disarmed at 0 V, with the old run still on disk, now
    # marked interrupted (it was listed "running" forever: an outside test), its rows untouched.
    csv_before = (d / "state.csv").read_bytes()
    from conftest import Daemon
    d2 = Daemon(request.config.getoption("--shoulderd"), daemon.runs_dir)
    try:
        st = latest(rpc.ShoulderStub(channel(d2)), pb)
        assert st.state == pb.SUPERVISOR_STATE_DISARMED and list(st.commanded_kV) == [0.0] * 4
        runs = rpc.ShoulderStub(channel(d2)).ListRuns(pb.ListRunsRequest()).runs
        assert [r.run_id for r in runs] == [d.name] and runs[0].status == "interrupted", runs
        assert (d / "state.csv").read_bytes() == csv_before
        assert "killed or crashed" in json.loads((d / "meta.json").read_text())["interrupted_note"]
    finally:
        assert d2.stop() == 0


HOLDER_SCRIPT = """
import sys, time, grpc
from hasel.shoulder.v1 import shoulder_pb2 as pb, shoulder_pb2_grpc as rpc
s = rpc.ShoulderStub(grpc.insecure_channel(sys.argv[1]))
lease = s.AcquireLease(pb.AcquireLeaseRequest(client_name="doomed")).lease_id
s.Arm(pb.ArmRequest(lease_id=lease))
print("armed", flush=True)
while True:
    s.Heartbeat(pb.HeartbeatRequest(lease_id=lease))
    time.sleep(0.05)
"""


def test_killing_the_holders_process_ramps_the_rig_down(daemon, stubs):
    import os
    import signal as sig
    import subprocess
    import sys
    pb, rpc = stubs
    holder = subprocess.Popen([sys.executable, "-c", HOLDER_SCRIPT, daemon.target], stdout=subprocess.PIPE, text=True,
                              env=os.environ)
    try:
        assert holder.stdout.readline().strip() == "armed"
        obs = rpc.ShoulderStub(channel(daemon))
        assert wait_state(obs, pb, {pb.SUPERVISOR_STATE_ARMED}).state == pb.SUPERVISOR_STATE_ARMED
        time.sleep(0.3)
        assert max(latest(obs, pb).commanded_kV) > 0.5
        holder.send_signal(sig.SIGKILL)
        t0 = time.time()
        st = wait_state(obs, pb, {pb.SUPERVISOR_STATE_FAULT})
        print(f"holder killed: deadman latched after {time.time() - t0:.3f} s wall (configured 0.5 s)")
        assert st.latched_fault == "deadman"
        t0 = time.time()
        while max(latest(obs, pb).commanded_kV) > 0.0 and time.time() - t0 < 10:
            time.sleep(0.01)
        assert max(latest(obs, pb).commanded_kV) == 0.0  # ramped down
        # The lease ended: another client may take it.
        assert obs.AcquireLease(pb.AcquireLeaseRequest(client_name="next")).lease_id
    finally:
        holder.kill()
        holder.wait()


def health(daemon, service):
    """grpc.health.v1.Health/Check by hand (Debian ships no grpc_health package): field 1 of the
    request is the service name; field 1 of the reply the status (1 SERVING, 2 NOT_SERVING)."""
    name = service.encode()
    check = channel(daemon).unary_unary("/grpc.health.v1.Health/Check",
                                        request_serializer=lambda b: b, response_deserializer=lambda b: b)
    reply = check(b"\x0a" + bytes([len(name)]) + name)
    assert reply[:1] == b"\x08"
    return {1: "SERVING", 2: "NOT_SERVING"}[reply[1]]


def test_health_knows_the_service_as_soon_as_shoulderd_listens(daemon):
    """Regression (the busy-machine suite): the service name was first registered by the fan-out
    thread's first round; a check before it got NOT_FOUND "service name unknown"."""
    assert health(daemon, "hasel.shoulder.v1.Shoulder") == "SERVING"


def test_health_reports_not_serving_while_a_fault_is_latched(daemon, stubs):
    pb, rpc = stubs
    s = rpc.ShoulderStub(channel(daemon))
    svc = "hasel.shoulder.v1.Shoulder"
    t0 = time.time()
    while health(daemon, svc) != "SERVING" and time.time() - t0 < 5:
        time.sleep(0.01)
    assert health(daemon, svc) == "SERVING"
    s.EStop(pb.EStopRequest(reason="health test"))
    t0 = time.time()
    while health(daemon, svc) != "NOT_SERVING" and time.time() - t0 < 5:
        time.sleep(0.01)
    assert health(daemon, svc) == "NOT_SERVING"
    lease = s.AcquireLease(pb.AcquireLeaseRequest(client_name="health"))
    s.ResetFault(pb.ResetFaultRequest(lease_id=lease.lease_id, reason="health test done"))
    t0 = time.time()
    while health(daemon, svc) != "SERVING" and time.time() - t0 < 5:
        time.sleep(0.01)
    assert health(daemon, svc) == "SERVING"
