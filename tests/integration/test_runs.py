"""Issue 11 item 6: every run ends with its own final status, and no state.csv ever holds two
runs, even when a run faults on its first ticks (before the service has looked at it)."""
import csv
import json
import time

import grpc

from conftest import Holder, code_of, latest, wait_state


def channel(d):
    return grpc.insecure_channel(d.target)


def run_files(runs_dir, run_id):
    d = runs_dir / run_id
    for _ in range(100):  # the recorder writes meta.json's final status within 50 ms of the end
        meta = json.loads((d / "meta.json").read_text())
        if meta["status"] != "running":
            break
        time.sleep(0.05)
    with open(d / "state.csv") as f:
        rows = list(csv.DictReader(f))
    return meta, rows


def test_a_run_that_faults_at_once_is_closed_with_its_fault_and_keeps_its_own_rows(daemon, stubs):
    pb, rpc = stubs
    s = rpc.ShoulderStub(channel(daemon))
    h = Holder(s, pb, "runs")
    faulted = []
    try:
        for attempt in range(8):
            st = latest(s, pb)
            if st.state in (pb.SUPERVISOR_STATE_FAULT, pb.SUPERVISOR_STATE_ESTOPPED):
                s.InjectFault(pb.InjectFaultRequest(lease_id=h.lease, clear=True, script=""))
                s.ResetFault(pb.ResetFaultRequest(lease_id=h.lease, reason="test: injected fault cleared"))
            if latest(s, pb).state != pb.SUPERVISOR_STATE_ARMED:
                h.arm()
            # The run, and straight behind it a fault one tick later: the run ends on its first ticks.
            run = s.RunTrajectory.future(pb.RunTrajectoryRequest(lease_id=h.lease, circle=pb.Circle(period_s=4, radius_mm=10)))
            inject = s.InjectFault.future(pb.InjectFaultRequest(lease_id=h.lease, script="t 0.005 phi1 amp_fault"))
            inject.result()
            try:
                r = run.result()
            except grpc.RpcError as e:
                print(f"attempt {attempt}: run refused ({e.details()}); again")
                wait_state(s, pb, {pb.SUPERVISOR_STATE_FAULT})  # the injected fault fires in any case
                continue  # the fault came first: the run was refused; try again
            st = wait_state(s, pb, {pb.SUPERVISOR_STATE_FAULT})
            assert st.state == pb.SUPERVISOR_STATE_FAULT, st
            faulted.append(r.run_id)
            s.InjectFault(pb.InjectFaultRequest(lease_id=h.lease, clear=True, script=""))
            s.ResetFault(pb.ResetFaultRequest(lease_id=h.lease, reason="test: injected fault cleared"))
            # The next run, to its end.
            h.arm()
            nxt = s.RunTrajectory(pb.RunTrajectoryRequest(lease_id=h.lease, circle=pb.Circle(period_s=2, radius_mm=5)))
            st = wait_state(s, pb, {pb.SUPERVISOR_STATE_ARMED, pb.SUPERVISOR_STATE_FAULT}, timeout_s=30)
            time.sleep(0.3)
            assert st.state == pb.SUPERVISOR_STATE_ARMED, (st.state, st.latched_fault)
            m1, rows1 = run_files(daemon.runs_dir, r.run_id)
            m2, rows2 = run_files(daemon.runs_dir, nxt.run_id)
            print(f"attempt {attempt}: run {r.run_id} '{m1['status']}' {len(rows1)} rows; "
                  f"run {nxt.run_id} '{m2['status']}' {len(rows2)} rows")
            assert m1["status"] == "fault: amplifier_fault", m1["status"]
            assert m2["status"] == "completed", m2["status"]
            assert len(rows1) < 100, "the faulted run holds rows of another run"
            assert rows2 and all(int(a["sequence"]) < int(rows2[0]["sequence"]) for a in rows1)
            seqs = [int(x["sequence"]) for x in rows2]
            assert seqs == list(range(seqs[0], seqs[0] + len(seqs))), "the second run lost a tick"
            assert abs(len(rows2) - (2.0 + 2.0) / 0.005) <= 2
            if len(faulted) == 3:
                break
        assert faulted, "no attempt got a run started before its fault"
    finally:
        h.close()


def test_a_disarm_mid_run_ends_stopped_and_a_shutdown_mid_run_ends_interrupted(start_daemon, stubs, tmp_path):
    """Issue 11: a SIGTERM mid-run ended the run "stopped", the status of a client's Disarm, so a
    recording could not tell a shutdown from an operator's stop."""
    pb, rpc = stubs
    runs = tmp_path / "runs"
    d = start_daemon(runs_dir=runs)
    s = rpc.ShoulderStub(channel(d))
    h = Holder(s, pb, "ends")
    try:
        h.arm()
        r = s.RunTrajectory(pb.RunTrajectoryRequest(lease_id=h.lease, circle=pb.Circle(period_s=20, radius_mm=10)))
        assert wait_state(s, pb, {pb.SUPERVISOR_STATE_RUNNING}).state == pb.SUPERVISOR_STATE_RUNNING
        s.Disarm(pb.DisarmRequest(lease_id=h.lease))
        meta, rows = run_files(runs, r.run_id)
        assert meta["status"] == "stopped" and rows, meta
        # The run ends as the ramp-down starts; arming waits for its end (Disarmed).
        st = wait_state(s, pb, {pb.SUPERVISOR_STATE_DISARMED})
        assert st.state == pb.SUPERVISOR_STATE_DISARMED, f"the Disarm's ramp-down did not end: state {st.state}, fault '{st.latched_fault}'"
        h.arm()
        r = s.RunTrajectory(pb.RunTrajectoryRequest(lease_id=h.lease, circle=pb.Circle(period_s=20, radius_mm=10)))
        assert wait_state(s, pb, {pb.SUPERVISOR_STATE_RUNNING}).state == pb.SUPERVISOR_STATE_RUNNING
        assert d.stop() == 0  # SIGTERM, the lease still held: the shutdown is what ends the run
    finally:
        h.close()
    meta, rows = run_files(runs, r.run_id)
    assert meta["status"] == "interrupted" and rows, meta


def test_a_run_seen_ending_is_listed_and_downloaded_final_whatever_the_recorders_cadence(start_daemon, stubs, tmp_path):
    # service.recording_flush_s (issue 15): with the recorder writing only every 10 s, a run a
    # client has seen end is still listed and downloaded final: the fan-out thread writes an ended
    # run out before it hands on the state that follows, and ListRuns and DownloadRun write out
    # what is queued first.
    import pathlib
    pb, rpc = stubs
    cfg = tmp_path / "slow-recorder.yaml"
    cfg.write_text(f"extends: {pathlib.Path(__file__).parents[2] / 'config' / 'sim-rig.yaml'}\n"
                   "service: {recording_flush_s: 10}\n")
    d = start_daemon(args=["--config", str(cfg)])
    s = rpc.ShoulderStub(channel(d))
    h = Holder(s, pb, "cadence")
    try:
        h.arm()
        stream = s.StreamState(pb.StreamStateRequest())
        s.RunTrajectory(pb.RunTrajectoryRequest(lease_id=h.lease, circle=pb.Circle(period_s=1, radius_mm=5)))
        seen_running = False
        for st in stream:  # every tick, in order: the first one after the run's end
            seen_running = seen_running or st.state == pb.SUPERVISOR_STATE_RUNNING
            if seen_running and st.state != pb.SUPERVISOR_STATE_RUNNING:
                break
        stream.cancel()
        assert st.state == pb.SUPERVISOR_STATE_ARMED, st.latched_fault
        run = s.ListRuns(pb.ListRunsRequest()).runs[-1]
        assert run.status == "completed" and run.rmse_mm > 0, run
        meta = json.loads(b"".join(c.data for c in s.DownloadRun(pb.DownloadRunRequest(run_id=run.run_id, file="meta.json"))))
        assert meta["status"] == "completed" and meta["metrics"]["reference_run_vs_mocap_mm"] > 0, meta.get("status")
        rows = b"".join(c.data for c in s.DownloadRun(pb.DownloadRunRequest(run_id=run.run_id, file="state.csv")))
        assert rows.count(b"\n") > 200, "the run's rows were still queued"  # 3 s of rig time at 200 Hz
    finally:
        h.close()
