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
