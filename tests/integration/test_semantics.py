"""API semantics fixed in issue 11, item 9: partial gains, a lease bound to its token, an e-stop
visible to every later call, the dead-man's clock under --time-scale."""
import threading
import time

import grpc

from conftest import Authed, Heartbeat, Holder, code_of, latest, wait_state


def test_configure_with_one_gain_leaves_the_others_as_they_were(daemon, stubs):
    pb, rpc = stubs
    s = rpc.ShoulderStub(grpc.insecure_channel(daemon.target))
    before = s.GetInfo(pb.GetInfoRequest()).ff_pi_gains
    assert before.ki_kV_per_mm_s > 0 and before.lookahead_s > 0, before
    h = Holder(s, pb)
    try:
        r = s.Configure(pb.ConfigureRequest(lease_id=h.lease, ff_pi_gains=pb.FfPiGains(kp_kV_per_mm=2)))
        assert r.ff_pi_gains.kp_kV_per_mm == 2
        assert r.ff_pi_gains.ki_kV_per_mm_s == before.ki_kV_per_mm_s, r  # before the fix: 0
        assert r.ff_pi_gains.lookahead_s == before.lookahead_s, r
        # An explicit 0 is a value, not "unset".
        r = s.Configure(pb.ConfigureRequest(lease_id=h.lease, ff_pi_gains=pb.FfPiGains(ki_kV_per_mm_s=0)))
        assert r.ff_pi_gains.ki_kV_per_mm_s == 0 and r.ff_pi_gains.kp_kV_per_mm == 2
        # The derivative (issue 13, item 6): on by default, set like the others, bounded.
        assert before.kd_kV_s_per_mm == 0.02, before
        r = s.Configure(pb.ConfigureRequest(lease_id=h.lease, ff_pi_gains=pb.FfPiGains(kd_kV_s_per_mm=0)))
        assert r.ff_pi_gains.kd_kV_s_per_mm == 0 and r.ff_pi_gains.kp_kV_per_mm == 2, r
        code, details = code_of(lambda: s.Configure(pb.ConfigureRequest(lease_id=h.lease, ff_pi_gains=pb.FfPiGains(kd_kV_s_per_mm=2))))
        assert code == grpc.StatusCode.INVALID_ARGUMENT and "ff_pi_gains.kd_kV_s_per_mm = 2" in details, (code, details)
        assert s.GetInfo(pb.GetInfoRequest()).ff_pi_gains.kd_kV_s_per_mm == 0
        # Regression (an outside test): kd 0.3-1 was accepted and every run then latched. The
        # ranges end where the 20 plausible rigs stop holding runs (docs/EXPERIMENTS.md).
        for field, v, hi in (("kp_kV_per_mm", 4.0, "2"), ("ki_kV_per_mm_s", 28.0, "20"), ("kd_kV_s_per_mm", 0.3, "0.15")):
            code, details = code_of(lambda: s.Configure(pb.ConfigureRequest(lease_id=h.lease, ff_pi_gains=pb.FfPiGains(**{field: v}))))
            assert code == grpc.StatusCode.INVALID_ARGUMENT, (field, code, details)
            assert f"ff_pi_gains.{field} = {v:g}" in details and f"must be in [0, {hi}]" in details and "no plausible rig" in details, details
        assert s.GetInfo(pb.GetInfoRequest()).ff_pi_gains.kd_kV_s_per_mm == 0
        # Paper gains per channel the same way.
        paper = s.GetInfo(pb.GetInfoRequest()).paper_gains
        r = s.Configure(pb.ConfigureRequest(lease_id=h.lease, paper_gains=pb.PaperGains(
            channel=[pb.PidGains(kp_V_per_mm=1.5)] * 4)))
        assert [c.kp_V_per_mm for c in r.paper_gains.channel] == [1.5] * 4
        assert [c.kd_V_tick_per_mm for c in r.paper_gains.channel] == [c.kd_V_tick_per_mm for c in paper.channel]
    finally:
        h.close()


TOKENS = {"otto": "operator-token-otto-0123456789", "olaf": "operator-token-olaf-0123456789"}


def test_a_lease_id_works_only_with_the_token_that_acquired_it(start_daemon, stubs, tmp_path):
    pb, rpc = stubs
    f = tmp_path / "tokens.yaml"
    f.write_text("tokens:\n" + "".join(f'  - {{name: {n}, role: operator, token: "{t}"}}\n' for n, t in TOKENS.items()))
    d = start_daemon(args=["--tokens", str(f)])
    ch = grpc.insecure_channel(d.target)
    otto, olaf = Authed(rpc.ShoulderStub(ch), TOKENS["otto"]), Authed(rpc.ShoulderStub(ch), TOKENS["olaf"])
    lease = otto.AcquireLease(pb.AcquireLeaseRequest(client_name="otto's script")).lease_id
    hb = Heartbeat(otto, pb, lease)
    try:
        for name, call in [("Arm", lambda: olaf.Arm(pb.ArmRequest(lease_id=lease))),
                           ("Configure", lambda: olaf.Configure(pb.ConfigureRequest(lease_id=lease))),
                           ("Heartbeat", lambda: olaf.Heartbeat(pb.HeartbeatRequest(lease_id=lease))),
                           ("ReleaseLease", lambda: olaf.ReleaseLease(pb.ReleaseLeaseRequest(lease_id=lease)))]:
            code, details = code_of(call)
            assert code == grpc.StatusCode.PERMISSION_DENIED and "another identity" in details, (name, code, details)
        assert latest(otto, pb).state == pb.SUPERVISOR_STATE_DISARMED  # olaf's Arm did nothing
        otto.Arm(pb.ArmRequest(lease_id=lease))  # the holder's own token works
        assert wait_state(otto, pb, {pb.SUPERVISOR_STATE_ARMED}).state == pb.SUPERVISOR_STATE_ARMED
    finally:
        hb.stop = True


def test_estop_then_reset_from_the_same_client_sees_the_estop(start_daemon, stubs):
    pb, rpc = stubs
    d = start_daemon(time_scale=1.0)  # 5 ms ticks: a reset right after the e-stop lands in the same tick
    s = rpc.ShoulderStub(grpc.insecure_channel(d.target))
    h = Holder(s, pb)
    try:
        for i in range(10):
            r = s.EStop(pb.EStopRequest(reason=f"try {i}"))
            assert r.state == pb.SUPERVISOR_STATE_ESTOPPED
            reset = s.ResetFault(pb.ResetFaultRequest(lease_id=h.lease, reason="checked"))
            assert reset.state == pb.SUPERVISOR_STATE_DISARMED, (i, reset)
    finally:
        h.close()


def test_the_state_read_right_after_a_commands_answer_reflects_the_command(daemon, stubs):
    """Regression (CI on a busy machine, test_qtm): ResetFault answered Disarmed and the
    StreamState opened right after it sent a tick from before the reset (Fault). A stream starts
    after the newest tick published when it was opened (service/include/hasel/service/state_pick.h)."""
    pb, rpc = stubs
    s = rpc.ShoulderStub(grpc.insecure_channel(daemon.target))
    h = Holder(s, pb)
    try:
        for i in range(40):
            assert s.EStop(pb.EStopRequest(reason=f"try {i}")).state == pb.SUPERVISOR_STATE_ESTOPPED
            st = latest(s, pb)
            assert st.state == pb.SUPERVISOR_STATE_ESTOPPED, (i, "after EStop", st.sequence, st.state)
            assert s.ResetFault(pb.ResetFaultRequest(lease_id=h.lease, reason="checked")).state == pb.SUPERVISOR_STATE_DISARMED
            st = latest(s, pb)
            assert st.state == pb.SUPERVISOR_STATE_DISARMED, (i, "after ResetFault", st.sequence, st.state)
    finally:
        h.close()


def test_the_deadman_runs_on_wall_time_under_time_scale(start_daemon, stubs):
    """docs/SERVICE.md: the dead-man measures the client's silence in wall time. At --time-scale 20
    a heartbeat every 0.1 s of wall time is 2 s of rig time, four dead-man periods: a dead-man on
    rig time would expire, this one keeps the lease. When the heartbeats stop, it expires."""
    pb, rpc = stubs
    d = start_daemon(time_scale=20.0)
    s = rpc.ShoulderStub(grpc.insecure_channel(d.target))
    assert s.GetInfo(pb.GetInfoRequest()).deadman_s == 0.5
    lease = s.AcquireLease(pb.AcquireLeaseRequest(client_name="slow")).lease_id
    hb = Heartbeat(s, pb, lease, period_s=0.1)
    s.Arm(pb.ArmRequest(lease_id=lease))
    assert wait_state(s, pb, {pb.SUPERVISOR_STATE_ARMED}).state == pb.SUPERVISOR_STATE_ARMED
    t0 = latest(s, pb).t_s
    while latest(s, pb).t_s - t0 < 20.0:  # 20 s of rig time, about 1 s of wall time
        time.sleep(0.05)
    st = latest(s, pb)
    assert st.state == pb.SUPERVISOR_STATE_ARMED and st.latched_fault in ("", "none"), st
    hb.stop = True
    st = wait_state(s, pb, {pb.SUPERVISOR_STATE_FAULT})
    assert st.latched_fault == "deadman", st


# [P] Table II: Kp per HASEL (phi1, phi2, theta1, theta2) for each run it was tuned on.
TABLE_II_KP = {
    ("lemniscate", "self-sensing"): [0.3, 0.75, 0.95, 0.85],
    ("lemniscate", "mocap"): [0.4, 0.85, 1.05, 0.95],
    ("star", "self-sensing"): [0.45, 0.85, 0.8, 0.90],
    ("star", "mocap"): [0.45, 0.95, 0.9, 0.95],
}


def test_the_paper_controllers_gains_follow_the_feedback_and_the_trajectory(daemon, stubs):
    """Issue 13: Table II's set was fixed at start-up from --feedback (the self-sensing lemniscate
    set), and Configure(feedback) did not change it: a mocap run used the self-sensing gains. The
    set now follows the feedback Configure selects and the shape of each run, until Configure sets
    gains of its own."""
    import json
    pb, rpc = stubs
    s = rpc.ShoulderStub(grpc.insecure_channel(daemon.target))
    h = Holder(s, pb, "table-ii")
    kp = lambda r: [round(c.kp_V_per_mm, 6) for c in r.paper_gains.channel]  # noqa: E731
    query = lambda: s.Configure(pb.ConfigureRequest(lease_id=h.lease))  # noqa: E731  (changes nothing)

    def run_to_end(**trajectory):
        s.RunTrajectory(pb.RunTrajectoryRequest(lease_id=h.lease, repeats=1, **trajectory))
        st = wait_state(s, pb, {pb.SUPERVISOR_STATE_ARMED, pb.SUPERVISOR_STATE_FAULT}, timeout_s=60)
        assert st.state == pb.SUPERVISOR_STATE_ARMED, f"the run ended {st.state}, fault {st.latched_fault}"
        run = s.ListRuns(pb.ListRunsRequest()).runs[-1]
        return json.loads(b"".join(c.data for c in s.DownloadRun(pb.DownloadRunRequest(run_id=run.run_id, file="meta.json"))))

    try:
        r = s.Configure(pb.ConfigureRequest(lease_id=h.lease, controller=pb.CONTROLLER_PAPER, feedback=pb.FEEDBACK_MOCAP))
        assert r.table_ii_gains and kp(r) == TABLE_II_KP["lemniscate", "mocap"], kp(r)  # before: the self-sensing set
        r = s.Configure(pb.ConfigureRequest(lease_id=h.lease, feedback=pb.FEEDBACK_SELF_SENSING))
        assert kp(r) == TABLE_II_KP["lemniscate", "self-sensing"], kp(r)
        r = s.Configure(pb.ConfigureRequest(lease_id=h.lease, feedback=pb.FEEDBACK_MOCAP))
        assert kp(r) == TABLE_II_KP["lemniscate", "mocap"], kp(r)
        h.arm()
        # A star runs on the star's set, and meta.json says which set it was.
        meta = run_to_end(star=pb.Star(period_s=8, outer_radius_mm=10, inner_radius_mm=4))
        assert meta["controller"]["gain_set"] == "table II: star, mocap", meta["controller"]
        assert [round(g["kp_V_per_mm"], 6) for g in meta["controller"]["gains"]] == TABLE_II_KP["star", "mocap"]
        assert kp(query()) == TABLE_II_KP["star", "mocap"]
        info = s.GetInfo(pb.GetInfoRequest())
        assert info.table_ii_gains and info.paper_gain_set == "table II: star, mocap", info.paper_gain_set
        # Anything but a star takes the lemniscate's.
        meta = run_to_end(circle=pb.Circle(period_s=4, radius_mm=5))
        assert meta["controller"]["gain_set"] == "table II: lemniscate, mocap", meta["controller"]
        # Gains of one's own stay, whatever runs.
        r = s.Configure(pb.ConfigureRequest(lease_id=h.lease, paper_gains=pb.PaperGains(channel=[pb.PidGains(kp_V_per_mm=0.5)] * 4)))
        assert not r.table_ii_gains and kp(r) == [0.5] * 4
        meta = run_to_end(star=pb.Star(period_s=8, outer_radius_mm=10, inner_radius_mm=4))
        assert meta["controller"]["gain_set"] == "configured" and kp(query()) == [0.5] * 4
        # Both at once is refused, naming the field; Table II back on its own.
        code, details = code_of(lambda: s.Configure(pb.ConfigureRequest(
            lease_id=h.lease, table_ii_gains=True, paper_gains=pb.PaperGains(channel=[pb.PidGains(kp_V_per_mm=1)] * 4))))
        assert code == grpc.StatusCode.INVALID_ARGUMENT and "table_ii_gains" in details, (code, details)
        r = s.Configure(pb.ConfigureRequest(lease_id=h.lease, table_ii_gains=True))
        assert r.table_ii_gains and kp(r) == TABLE_II_KP["lemniscate", "mocap"], kp(r)
    finally:
        h.close()


def test_a_run_reports_every_named_tracking_figure_from_the_one_definition(daemon, stubs):
    """Issue 13: the service measured every repeat after the lead-in against mocap, shoulder-sim the
    last period against the true tip, both as "RMSE". meta.json, ListRuns and shoulder-sim now
    report the same named figures (control/tracking_metrics.h); on the simulated rig the true tip
    is known too."""
    import json
    pb, rpc = stubs
    s = rpc.ShoulderStub(grpc.insecure_channel(daemon.target))
    h = Holder(s, pb, "metrics")
    try:
        h.arm()
        s.RunTrajectory(pb.RunTrajectoryRequest(lease_id=h.lease, repeats=2, circle=pb.Circle(period_s=4, radius_mm=8)))
        st = wait_state(s, pb, {pb.SUPERVISOR_STATE_ARMED, pb.SUPERVISOR_STATE_FAULT}, timeout_s=60)
        assert st.state == pb.SUPERVISOR_STATE_ARMED, f"the run ended {st.state}, fault {st.latched_fault}"
        run = s.ListRuns(pb.ListRunsRequest()).runs[-1]
        meta = json.loads(b"".join(c.data for c in s.DownloadRun(pb.DownloadRunRequest(run_id=run.run_id, file="meta.json"))))
        m = meta["metrics"]
        names = [f"{w}_{span}_vs_{arm}_mm" for w in ("reference", "estimate") for span in ("run", "last_period")
                 for arm in ("mocap", "truth")]
        assert sorted(m) == sorted(names), sorted(m)
        unknown = [k for k in names if not isinstance(m[k], float)]
        assert not unknown, f"not known on the simulated rig: {unknown}"
        assert all(0 < m[k] < 3.0 for k in names if k.startswith("reference")), m
        # The headline figure is the whole run after the lead-in, against mocap, as before.
        assert m["reference_run_vs_mocap_mm"] == meta["rmse_vs_mocap_mm"] == run.rmse_mm
        assert meta["last_period_from_s"] == meta["measured_from_s"] + 4.0, meta
        for k in names:
            assert getattr(run.metrics, k) == m[k], k
    finally:
        h.close()


def test_a_runs_meta_json_records_the_plant_overrides(start_daemon, stubs, tmp_path):
    """Regression (an outside test): shoulderd applied sim.plant, but nothing in a run's meta.json
    said so, so a run on a perturbed plant read as one on the paper's."""
    import json
    import pathlib
    pb, rpc = stubs
    cfg = tmp_path / "plant.yaml"
    repo = pathlib.Path(__file__).resolve().parents[2]
    cfg.write_text(f"extends: {repo / 'config' / 'sim-rig.yaml'}\n"
                   "sim:\n  plant:\n    mocap_latency_s: 0.006\n    slack_scale: [1, 1, 1.05, 1]\n")
    d = start_daemon(args=["--config", str(cfg)])
    s = rpc.ShoulderStub(grpc.insecure_channel(d.target))
    h = Holder(s, pb, "plant")
    try:
        h.arm()
        s.RunTrajectory(pb.RunTrajectoryRequest(lease_id=h.lease, circle=pb.Circle(period_s=2, radius_mm=5)))
        st = wait_state(s, pb, {pb.SUPERVISOR_STATE_ARMED, pb.SUPERVISOR_STATE_FAULT}, timeout_s=60)
        assert st.state == pb.SUPERVISOR_STATE_ARMED, f"the run ended {st.state}, fault {st.latched_fault}"
        run = s.ListRuns(pb.ListRunsRequest()).runs[-1]
        meta = json.loads(b"".join(c.data for c in s.DownloadRun(pb.DownloadRunRequest(run_id=run.run_id, file="meta.json"))))
        assert meta.get("sim_plant") == {"slack_scale": [1, 1, 1.05, 1], "mocap_latency_s": 0.006}, meta.get("sim_plant")
    finally:
        h.close()
