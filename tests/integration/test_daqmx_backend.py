"""shoulderd on backend daqmx, end to end against the fake NI-DAQmx library (issue 12; ctest label
`hardware`, test hardware.shoulderd_daqmx). The fake (build/lib/libfake_nidaqmx.so) has the
simulated rig behind the DAQmx C functions and serves the rig's cameras as a Qualisys QTM on
loopback (FAKE_NIDAQMX_QTM_PORT), so shoulderd runs the paper's rig config with a real QTM client
(mocap.source qtm), as it would in the lab. Real time (time scale 1): a hardware backend runs in
real time only.

- GetInfo: backend daqmx, the two myDAQs, the paper's four amplifiers and gains;
- InjectFault is FAILED_PRECONDITION; arming on self-sensing is refused until a live Calibrate;
- on mocap feedback it arms and a short run completes;
- the interlock opening latches interlock_open and the fake's HV enable line drops in the tick
  whose block saw it (the fake's line record against the safety log); reset is refused while open;
- each DAQmx error switch (timeout, overflow, a removed device, invalid tasks) latches its fault at
  0 V with HV enable off, and a reset restarts the devices (refused, naming why, while a device is
  still gone);
- Calibrate fits the estimator on this rig, and a self-sensing lemniscate then tracks within 10 %
  of the simulated backend's (both figures printed; docs/PERFORMANCE.md).
"""
import json
import math
import pathlib
import socket
import subprocess
import threading
import time

import grpc
import pytest

from conftest import Authed, Holder, code_of, latest, wait_state

ROOT = pathlib.Path(__file__).resolve().parents[2]
RIG = pathlib.Path(__file__).resolve().parent / "fake-daqmx-rig.yaml"
BLOCK = 1000  # samples per tick: 200 kS/s / 200 Hz (config/paper-rig-daqmx.yaml)
# The live calibration's path, rig seconds (Calibrate allows 20 to 1200). 90 s since issue 13: the
# path covers the whole 45 deg cone, and 25 s of it trained the estimator 1.04 mm off on the
# lemniscate (docs/EXPERIMENTS.md, "Calibrating the live rig").
CAL_S = 90.0


def fake_library(request):
    p = request.config.getoption("--fake-nidaqmx")
    if not p:
        p = str(pathlib.Path(request.config.getoption("--shoulderd")).parents[1] / "lib" / "libfake_nidaqmx.so")
    if not pathlib.Path(p).exists():
        pytest.skip(f"the fake NI-DAQmx library is not built ({p})")
    return p


def free_base_port():
    """A base port whose +1 and +2 are free now (the QTM server binds both)."""
    for _ in range(50):
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            base = s.getsockname()[1] - 1
        ok = base + 2 < 65536
        for p in (base + 1, base + 2):
            with socket.socket() as t:
                try:
                    t.bind(("127.0.0.1", p))
                except OSError:
                    ok = False
        if ok:
            return base
    raise RuntimeError("no free port pair")


class FakeRig:
    """The fake's environment: its control file (switches), its status file (line states) and the
    QTM port its cameras serve on; and a rig config pointing shoulderd at all of it."""

    def __init__(self, request, tmp_path, monkeypatch):
        self.control = tmp_path / "fake.ctl"
        self.status = tmp_path / "fake.status"
        self.control.write_text("")
        self.base = free_base_port()
        monkeypatch.setenv("FAKE_NIDAQMX_CONTROL", str(self.control))
        monkeypatch.setenv("FAKE_NIDAQMX_STATUS", str(self.status))
        monkeypatch.setenv("FAKE_NIDAQMX_QTM_PORT", str(self.base))
        monkeypatch.delenv("FAKE_NIDAQMX_FREE_RUN", raising=False)
        self.config = tmp_path / "rig.yaml"
        self.config.write_text(f"extends: {RIG}\n"
                               f"daqmx: {{library: {fake_library(request)}}}\n"
                               f"mocap: {{qtm: {{base_port: {self.base}}}}}\n")

    def switches(self, text):
        self.control.write_text(text)

    def lines(self):
        """The fake's record: the HV enable line, the interlock as last read, and the first
        device's AI read position (samples) at each one's last edge."""
        out = {}
        for line in self.status.read_text().splitlines():
            k, v = line.split()
            out[k] = v if k == "interlock" else float(v)
        return out


@pytest.fixture
def fake_rig(request, tmp_path, monkeypatch):
    return FakeRig(request, tmp_path, monkeypatch)


def safety_log_fault(runs_dir, code):
    path = runs_dir / "safety-log.jsonl"
    if not path.exists():
        return None
    text = path.read_text()
    complete = text[:text.rfind("\n") + 1]  # the log thread may be writing the last line (a long black box)
    entries = [json.loads(x) for x in complete.splitlines() if x.strip()]
    return next((e for e in entries if e.get("kind") == "fault" and e.get("code") == code), None)


def stub_of(d, stubs):
    pb, rpc = stubs
    return rpc.ShoulderStub(grpc.insecure_channel(d.target))


def wait_for(f, timeout_s=20.0, period_s=0.02):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        v = f()
        if v:
            return v
        time.sleep(period_s)
    return f()


def wait_mocap(s, pb, frames=50):
    m = wait_for(lambda: (lambda i: i.mocap if i.mocap.connected and i.mocap.frames > frames else None)(
        s.GetInfo(pb.GetInfoRequest())))
    assert m, f"shoulderd's QTM client has no frames from the fake's cameras: {s.GetInfo(pb.GetInfoRequest()).mocap}"
    return m


def run_and_measure(s, pb, h, request_kw):
    """Runs a trajectory to its end, streaming every tick; the RMSE of reference vs mocap over the
    run after its lead-in (StreamState), the run's own figure (the recorder's) and the end state."""
    stream = s.StreamState(pb.StreamStateRequest())
    next(stream)
    r = s.RunTrajectory(pb.RunTrajectoryRequest(lease_id=h.lease, **request_kw))
    assert r.state == pb.SUPERVISOR_STATE_RUNNING, r
    se, n, t0, last, running = 0.0, 0, None, None, False
    deadline = time.monotonic() + r.duration_s + 30
    for st in stream:
        last = st
        if st.state == pb.SUPERVISOR_STATE_RUNNING:
            running = True
            t0 = st.t_s if t0 is None else t0
            if st.t_s - t0 >= r.lead_in_s and st.mocap_valid:
                se += sum((getattr(st.reference, a + "_mm") - getattr(st.mocap, a + "_mm")) ** 2 for a in "xyz")
                n += 1
        elif running:
            break
        assert time.monotonic() < deadline, f"run {r.run_id} did not end: state {st.state}, fault {st.latched_fault}"
    stream.cancel()
    summary = None
    for _ in range(200):  # the recorder closes the run within ~100 ms
        summary = next((x for x in s.ListRuns(pb.ListRunsRequest()).runs if x.run_id == r.run_id), None)
        if summary is not None and summary.status != "running":
            break
        time.sleep(0.02)
    rmse = math.sqrt(se / n) if n else float("nan")
    return rmse, n, r, summary, last


def on_mocap(fake_rig, start_daemon, stubs, tmp_path, name):
    """shoulderd on the fake rig in real time, its QTM streaming, a lease taken and mocap feedback
    configured: (pb, stub, daemon, holder)."""
    pb, _ = stubs
    d = start_daemon(time_scale=1.0, args=["--config", str(fake_rig.config)], runs_dir=tmp_path / "runs")
    s = stub_of(d, stubs)
    wait_mocap(s, pb)
    h = Holder(s, pb, name)
    assert s.Configure(pb.ConfigureRequest(lease_id=h.lease, feedback=pb.FEEDBACK_MOCAP)).feedback == pb.FEEDBACK_MOCAP
    return pb, s, d, h


def test_shoulderd_on_the_fake_daqmx_rig_arms_on_mocap_and_the_interlock_drops_hv_enable_in_the_tick(
        fake_rig, start_daemon, stubs, tmp_path, request):
    pb, _ = stubs
    d = start_daemon(time_scale=1.0, args=["--config", str(fake_rig.config)], runs_dir=tmp_path / "runs")
    s = stub_of(d, stubs)
    info = s.GetInfo(pb.GetInfoRequest())
    assert info.backend == "daqmx" and info.daq_paced, (info.backend, info.daq_paced)
    assert [x.name for x in info.devices] == ["myDAQ1", "myDAQ2"], info.devices
    assert all("myDAQ (fake)" in x.description for x in info.devices), info.devices
    assert "HV enable" in info.devices[0].role and "interlock" in info.devices[0].role, info.devices[0].role
    amps = [(c.name, c.amplifier, c.amplifier_gain_V_per_V) for c in info.channels]
    assert amps == [("phi1", "Trek 20/20C", 2000.0), ("phi2", "Trek 610E", 1000.0),
                    ("theta1", "PolyK PK-HVA10005", 1000.0), ("theta2", "PolyK PK-HVA10005", 1000.0)], amps
    assert not info.estimator_fitted  # the boot calibration fitted the simulator, not this rig
    assert info.sensing_rate_Hz == 200000.0 and info.waveform_sample_rate_Hz == 200000.0, info.sensing_rate_Hz
    # Two myDAQs, two sample clocks: how their blocks are kept aligned (docs/HARDWARE.md).
    assert info.HasField("clock_alignment"), "GetInfo has no clock_alignment on backend daqmx"
    assert info.clock_alignment.skew_samples >= 0 and info.device_recoveries == 0, info
    # shoulderctl info shows the same (its text view left the devices and clocks out).
    ctl = pathlib.Path(request.config.getoption("--shoulderd")).with_name("shoulderctl")
    r = subprocess.run([str(ctl), "--target", d.target, "info"], capture_output=True, text=True, timeout=30)
    assert r.returncode == 0, r.stderr
    for want in ("device myDAQ1", "device myDAQ2", "pacing: the DAQ's sample clock", "clocks: skew",
                 "0 device restarts", "fault injection not available", "NOT fitted on this rig"):
        assert want in r.stdout, f"shoulderctl info lacks {want!r}:\n{r.stdout}"
    m = wait_mocap(s, pb)
    assert (m.source, m.simulated_qtm, m.port, m.body) == ("qtm", False, fake_rig.base + 1, "shoulder"), m
    assert fake_rig.lines()["hv_enable"] == 0

    h = Holder(s, pb, "daqmx")
    try:
        code, details = code_of(lambda: s.InjectFault(pb.InjectFaultRequest(lease_id=h.lease, script="t 0 - mocap_loss")))
        assert code == grpc.StatusCode.FAILED_PRECONDITION, (code, details)
        code, details = code_of(lambda: s.Arm(pb.ArmRequest(lease_id=h.lease)))  # self-sensing, the default
        assert code == grpc.StatusCode.FAILED_PRECONDITION and "Calibrate" in details, (code, details)
        assert latest(s, pb).state == pb.SUPERVISOR_STATE_DISARMED

        assert s.Configure(pb.ConfigureRequest(lease_id=h.lease, feedback=pb.FEEDBACK_MOCAP)).feedback == pb.FEEDBACK_MOCAP
        # Back to self-sensing before a Calibrate: refused as Arm is (regression, an outside test:
        # Configure accepted it while Disarmed, though the docs said it refuses).
        code, details = code_of(lambda: s.Configure(pb.ConfigureRequest(lease_id=h.lease, feedback=pb.FEEDBACK_SELF_SENSING)))
        assert code == grpc.StatusCode.FAILED_PRECONDITION and "Calibrate" in details, (code, details)
        assert s.GetInfo(pb.GetInfoRequest()).feedback == "mocap"
        h.arm()
        assert fake_rig.lines()["hv_enable"] == 1, "Armed but the fake's HV enable line is off"
        rmse, n, r, summary, last = run_and_measure(s, pb, h, {"circle": pb.Circle(period_s=5, radius_mm=10)})
        print(f"daqmx, mocap feedback: circle 10 mm / 5 s: RMSE {rmse:.3f} mm over {n} ticks "
              f"(recorded {summary.rmse_mm:.3f} mm)")
        assert summary.status == "completed" and last.state == pb.SUPERVISOR_STATE_ARMED, (summary, last.latched_fault)
        assert n > 0.9 * 5 / 0.005 and 0 < rmse < 2.0, (rmse, n)

        # The interlock opens while Armed: interlock_open latches and HV enable drops.
        assert wait_state(s, pb, {pb.SUPERVISOR_STATE_ARMED}).state == pb.SUPERVISOR_STATE_ARMED
        fake_rig.switches("interlock open\n")
        st = wait_state(s, pb, {pb.SUPERVISOR_STATE_FAULT}, timeout_s=5)
        assert st.state == pb.SUPERVISOR_STATE_FAULT and st.latched_fault == "interlock_open", st
        lines = wait_for(lambda: (lambda x: x if x["hv_enable"] == 0 else None)(fake_rig.lines()), 2.0)
        assert lines and lines["interlock"] == "open", fake_rig.lines()
        # The same tick: no AI block was read between the fake first answering "open" and the HV
        # enable line's write, and that block is the tick the safety log latched the fault in.
        assert lines["hv_off_at_read"] == lines["interlock_open_at_read"], lines
        fault = wait_for(lambda: safety_log_fault(tmp_path / "runs", "interlock_open"), 5.0)
        assert fault, "no interlock_open in the safety log"
        read_after = lines["interlock_open_at_read"]
        print(f"interlock: first read open after sample {read_after:.0f} (block {read_after / BLOCK - 1:.2f}), "
              f"HV enable off after sample {lines['hv_off_at_read']:.0f}; safety log: tick {fault['tick']}, t_s {fault['t_s']}")
        assert 0 <= read_after - (fault["tick"] + 1) * BLOCK < BLOCK, (fault, lines)
        assert wait_for(lambda: max(latest(s, pb).commanded_kV) == 0.0, 5.0)

        code, details = code_of(lambda: s.ResetFault(pb.ResetFaultRequest(lease_id=h.lease, reason="still open")))
        assert code == grpc.StatusCode.FAILED_PRECONDITION and "interlock" in details, (code, details)
        assert latest(s, pb).latched_fault == "interlock_open"
        fake_rig.switches("")
        assert wait_for(lambda: fake_rig.lines()["interlock"] == "closed", 2.0)
        s.ResetFault(pb.ResetFaultRequest(lease_id=h.lease, reason="interlock closed"))
        st = wait_state(s, pb, {pb.SUPERVISOR_STATE_DISARMED})
        assert st.state == pb.SUPERVISOR_STATE_DISARMED and st.latched_fault == "none", st
        assert fake_rig.lines()["hv_enable"] == 0
        h.arm()  # and it arms again
        assert fake_rig.lines()["hv_enable"] == 1
    finally:
        h.close()


# The fake's error switches, each with the fault it latches (docs/HARDWARE.md, "Switches").
DRIVER_ERRORS = [("timeout", "daq_timeout"), ("overflow", "daq_error"), ("remove myDAQ2", "driver_write"),
                 ("invalidate", "driver_write")]


def test_each_driver_error_latches_at_zero_volts_with_hv_off_and_a_reset_restarts_the_devices(
        fake_rig, start_daemon, stubs, tmp_path):
    """Issue 12: every DAQmx error latches its fault with the outputs at 0 V and HV enable off;
    recovery restarts the tasks, and only on an explicit reset. Before the reset path restarted
    the tasks, a reset after an overflow or an invalid task was refused ("cause still present")
    for as long as shoulderd ran: the stopped tasks failed every read."""
    pb, s, d, h = on_mocap(fake_rig, start_daemon, stubs, tmp_path, "recover")
    try:
        for switch, fault in DRIVER_ERRORS:
            h.arm()
            assert fake_rig.lines()["hv_enable"] == 1, f"{switch}: Armed but the fake's HV enable line is off"
            fake_rig.switches(f"{switch}\n")
            st = wait_state(s, pb, {pb.SUPERVISOR_STATE_FAULT}, timeout_s=10)
            assert st.state == pb.SUPERVISOR_STATE_FAULT and st.latched_fault == fault, \
                f"{switch}: state {st.state}, fault {st.latched_fault!r}, wanted {fault}"
            assert wait_for(lambda: fake_rig.lines()["hv_enable"] == 0, 2.0), f"{switch}: HV enable still on"
            kV = wait_for(lambda: (lambda x: x if max(x.commanded_kV) == 0.0 else None)(latest(s, pb)), 5.0)
            assert kV, f"{switch}: the outputs did not reach 0 V: {list(latest(s, pb).commanded_kV)}"
            # Latched with the cause still there, every read fails. Regression: a read that fails
            # at once left the DAQ-paced loop nothing to wait in, and it spun at 50k-100k ticks/s
            # until the reset. It keeps the DAQ's rate, 200 ticks/s (a busy host only slows it).
            i0 = s.GetInfo(pb.GetInfoRequest())
            t0, n0 = time.monotonic(), i0.realtime.ticks
            time.sleep(1.0)
            i1 = s.GetInfo(pb.GetInfoRequest())
            t1, n1 = time.monotonic(), i1.realtime.ticks
            rate = (n1 - n0) / (t1 - t0)
            assert rate < 400, f"{switch}: latched, the loop ran {rate:.0f} ticks/s (the DAQ's rate is 200/s)"
            # The arm and the cameras do not stop with the DAQ. Regression (an outside test): the
            # fake's plant moved only as reads took its samples, so while they failed its QTM
            # stream stood still and the link timed out and reconnected over and over.
            frames = i1.mocap.frames - i0.mocap.frames
            assert frames >= 30 and i1.mocap.connects == i0.mocap.connects, \
                (f"{switch}: latched, the QTM stream gave {frames} frames in {t1 - t0:.1f} s (150/s) and "
                 f"reconnected {i1.mocap.connects - i0.mocap.connects} times; last error {i1.mocap.last_error!r}")
            # And StreamState's mocap pose is a measurement, not the last frame frozen before the
            # error (regression: the age stopped with the DAQ's blocks).
            assert latest(s, pb).mocap_valid, f"{switch}: latched, StreamState says mocap is not valid"
            if switch.startswith("remove"):
                # Still unplugged: the restart fails; the reset is refused, says why, and the
                # fault stays latched with HV off. Nothing is left half-started.
                code, details = code_of(lambda: s.ResetFault(pb.ResetFaultRequest(lease_id=h.lease, reason="still unplugged")))
                assert code == grpc.StatusCode.FAILED_PRECONDITION and "did not restart" in details and \
                    "myDAQ2" in details, (code, details)
                assert latest(s, pb).latched_fault == fault
                assert fake_rig.lines()["hv_enable"] == 0
            # The restart's task clears take 100 ms each (a slow USB restart), and a read of an
            # overflowed task 20 ms to fail: the loop must leave the devices alone meanwhile. Regression: the tick that executed the reset went on to
            # read and write them while the recovery thread cleared their tasks (a segfault in
            # DaqmxAmplifiers::write under load).
            fake_rig.switches("clear_delay_ms 100\nfail_delay_ms 20\n")
            # Every tick's state through the reset (rate 0: all of them).
            seen, stream = [], s.StreamState(pb.StreamStateRequest(rate_Hz=0))
            def watch():
                try:
                    for x in stream:
                        seen.append((x.state, x.latched_fault))
                except grpc.RpcError:
                    pass  # cancelled below
            watcher = threading.Thread(target=watch, daemon=True)
            watcher.start()
            r = s.ResetFault(pb.ResetFaultRequest(lease_id=h.lease, reason=f"{switch}: cleared on the fake"))
            assert fake_rig.lines()["calls_during_restart"] == 0, \
                f"{switch}: {fake_rig.lines()['calls_during_restart']:.0f} DAQmx calls from other threads while the devices restarted"
            st = wait_state(s, pb, {pb.SUPERVISOR_STATE_DISARMED})
            assert st.state == pb.SUPERVISOR_STATE_DISARMED and st.latched_fault == "none", \
                f"{switch}: after the reset ({r}): state {st.state}, fault {st.latched_fault}"
            stream.cancel()
            watcher.join(timeout=5)
            # Regression (an outside test): the reset was judged after the tick, so one published
            # state said Fault with nothing latched.
            odd = [x for x in seen if x[0] in (pb.SUPERVISOR_STATE_FAULT, pb.SUPERVISOR_STATE_ESTOPPED) and x[1] == "none"]
            assert seen and not odd, f"{switch}: {len(odd)} of {len(seen)} states latched with no fault: {odd[:3]}"
            assert fake_rig.lines()["hv_enable"] == 0
            print(f"{switch}: latched {fault}, HV enable off, 0 V; reset restarted the devices")
        # And the restarted rig runs: armed, a short circle to its end.
        h.arm()
        rmse, n, r, summary, last = run_and_measure(s, pb, h, {"circle": pb.Circle(period_s=2, radius_mm=8)})
        assert summary.status == "completed" and last.state == pb.SUPERVISOR_STATE_ARMED, (summary, last.latched_fault)
        events, faults = [], []
        try:
            for e in s.StreamEvents(pb.StreamEventsRequest(replay=True), timeout=2.0):
                if e.kind == "recovery":
                    events.append(e.text)
                if e.kind == "fault":
                    faults.append(e.text)
        except grpc.RpcError:
            pass
        # Each fault names its driver error where the operator reads it (regression: only a
        # reset's recovery event did).
        assert len(faults) >= len(DRIVER_ERRORS), faults
        unnamed = [t for t in faults if "driver: " not in t or "DAQmx" not in t]
        assert not unnamed, "fault events without their DAQmx error:\n" + "\n".join(unnamed)
        assert sum("restarted" in t for t in events) == len(DRIVER_ERRORS), events
        assert sum("did not restart" in t for t in events) == 1, events
        # Each names the driver error that made the restart necessary (regression: they did not).
        unnamed = [t for t in events if not ("(after: " in t and "DAQmx" in t)]
        assert not unnamed, "recovery events that do not name their DAQmx error:\n" + "\n".join(unnamed)
        assert s.GetInfo(pb.GetInfoRequest()).device_recoveries == len(DRIVER_ERRORS)
    finally:
        h.close()


def what_the_loop_did(s, pb, runs_dir):
    """The loop's timing since start and the latched fault's entry in the safety log: what a
    failure message needs to say about a fault the test did not cause."""
    rt = s.GetInfo(pb.GetInfoRequest()).realtime
    st = latest(s, pb)
    entry = safety_log_fault(runs_dir, st.latched_fault) if st.latched_fault != "none" else None
    fault = (f"{entry['code']} at t {entry['t_s']:.3f} s in {entry['state']} (value {entry['value']}, "
             f"threshold {entry['threshold']})" if entry else f"fault {st.latched_fault}")
    return (f"state {st.state}, {fault}; loop: {rt.ticks} ticks, {rt.late_ticks} late ({rt.missed_periods} periods "
            f"missed, longest stall {rt.longest_stall_s * 1e3:.1f} ms, {rt.late_ticks_held} told to the supervisor), "
            f"compute p99 {rt.compute_p99_s * 1e3:.2f} ms max {rt.compute_max_s * 1e3:.2f} ms, "
            f"watchdog trips at rest {rt.watchdog_trips_at_rest}")


class AttemptFaulted(Exception):
    """An attempt ended in a latched fault; the message says what the loop did."""


def test_an_estop_during_a_resets_device_restart_stays_latched(fake_rig, start_daemon, stubs, tmp_path):
    """Regression (an outside test): a ResetFault after a DAQmx error restarts the devices first
    (tens of ms on the fake, longer on USB), and an e-stop pressed meanwhile was cleared by that
    reset, which the operator had asked for the earlier fault. The e-stop now stays latched, the
    reset is refused saying why, and a second reset clears it."""
    pb, s, d, h = on_mocap(fake_rig, start_daemon, stubs, tmp_path, "estop-during-restart")
    try:
        h.arm()
        fake_rig.switches("overflow\n")
        st = wait_state(s, pb, {pb.SUPERVISOR_STATE_FAULT}, timeout_s=10)
        assert st.latched_fault == "daq_error", st.latched_fault
        # The cause is gone, but the restart's first StartTask takes 2 s (the fake's start_delay):
        # a window for the e-stop that does not depend on the host's speed.
        fake_rig.switches("start_delay myDAQ1 400000\n")
        answer = {}
        t = threading.Thread(target=lambda: answer.update(r=code_of(lambda: s.ResetFault(
            pb.ResetFaultRequest(lease_id=h.lease, reason="overflow cleared")))))
        t.start()
        # GetInfo says when the recovery thread owns the devices (no state is published then).
        if not wait_for(lambda: s.GetInfo(pb.GetInfoRequest()).devices_restarting, 5.0):
            t.join(timeout=10)
            pytest.fail(f"the reset's device restart never started (the loop kept publishing states); the reset "
                        f"answered {answer.get('r')}; {what_the_loop_did(s, pb, tmp_path / 'runs')}")
        e = s.EStop(pb.EStopRequest(reason="the door opened during the restart"))
        # On a very busy host the e-stop can land after the 2 s window (two `yes` loops beside the
        # suite: none of its writes fell inside it); then there is nothing to count inside it.
        inside = s.GetInfo(pb.GetInfoRequest()).devices_restarting
        t.join(timeout=30)
        assert not t.is_alive(), "ResetFault did not answer"
        code, details = answer["r"]
        assert code == grpc.StatusCode.FAILED_PRECONDITION and "estopped" in details and "restarted" in details, \
            (code, details, e)
        st = latest(s, pb)
        assert st.state == pb.SUPERVISOR_STATE_ESTOPPED, f"the reset cleared the e-stop: state {st.state}, {st.latched_fault}"
        assert fake_rig.lines()["hv_enable"] == 0
        # The e-stop's emergency path wrote the safe state from its own thread, inside the restart
        # (it never waits); nothing else touched the devices meanwhile (an outside test counted
        # the e-stop's writes as the loop's, 4 per e-stop).
        lines = fake_rig.lines()
        assert lines["calls_during_restart"] == 0 and (lines["safe_writes_during_restart"] > 0 or not inside), \
            ({k: lines[k] for k in ("calls_during_restart", "safe_writes_during_restart")}, f"e-stop inside the restart: {inside}")
        fake_rig.switches("")
        s.ResetFault(pb.ResetFaultRequest(lease_id=h.lease, reason="door closed, e-stop checked"))
        st = wait_state(s, pb, {pb.SUPERVISOR_STATE_DISARMED})
        assert st.state == pb.SUPERVISOR_STATE_DISARMED, (st.state, st.latched_fault)
    finally:
        h.close()


def test_set_limits_refuses_what_the_channels_amplifier_cannot_do(fake_rig, start_daemon, stubs, tmp_path):
    """Regression (an outside test): SetLimits accepted a limit the channel's AO range cannot
    reach and a slew above its amplifier's own, which the same values in the config are refused
    for at start. GetInfo then showed a 5.5 kV limit on a channel that stopped at 4 kV."""
    pb, _ = stubs
    cfg = tmp_path / "phi2-4V.yaml"
    cfg.write_text(f"extends: {fake_rig.config}\n"
                   "safety:\n  channels:\n    phi2: {limit_kV: 4, slew_kV_per_s: 100}\n"
                   "daqmx:\n  channels:\n    phi2: {limit_kV: 4, ao_range_V: 4}\n")
    tokens = tmp_path / "tokens.yaml"
    tokens.write_text('tokens:\n  - {name: admin-user, role: admin, token: "admin-token-0123456789"}\n')
    d = start_daemon(time_scale=1.0, args=["--config", str(cfg), "--tokens", str(tokens)], runs_dir=tmp_path / "runs")
    s = Authed(stub_of(d, stubs), "admin-token-0123456789")
    h = Holder(s, pb, "limits")
    try:
        code, details = code_of(lambda: s.SetLimits(pb.SetLimitsRequest(lease_id=h.lease, channel="phi2", limit_kV=5.5,
                                                                        slew_kV_per_s=100)))
        assert code == grpc.StatusCode.INVALID_ARGUMENT and "limit_kV = 5.5" in details and "Trek 610E" in details and \
            "reaches: 4" in details, (code, details)
        code, details = code_of(lambda: s.SetLimits(pb.SetLimitsRequest(lease_id=h.lease, channel="phi2", limit_kV=4,
                                                                        slew_kV_per_s=500)))
        assert code == grpc.StatusCode.INVALID_ARGUMENT and "slew_kV_per_s = 500" in details and "300" in details, \
            (code, details)
        assert s.GetInfo(pb.GetInfoRequest()).channels[1].limit_kV == 4.0
        # Within the amplifier's reach and slew: accepted.
        s.SetLimits(pb.SetLimitsRequest(lease_id=h.lease, channel="phi2", limit_kV=3.5, slew_kV_per_s=250))
        assert s.GetInfo(pb.GetInfoRequest()).channels[1].limit_kV == 3.5
    finally:
        h.close()


def calibrate(s, pb, h, runs_dir):
    """A live Calibrate to its end; its last progress message."""
    progress = []
    try:
        for p in s.Calibrate(pb.CalibrateRequest(lease_id=h.lease, duration_s=CAL_S, seed=1)):
            progress.append(p)
    except grpc.RpcError as e:
        raise AttemptFaulted(f"Calibrate ended {e.code().name}: {e.details()}; after {len(progress)} updates "
                             f"({progress[-1].phase if progress else 'none'}); {what_the_loop_did(s, pb, runs_dir)}")
    assert progress, "Calibrate streamed nothing"
    return progress[-1]


def host_stalled(before_info, after_info, fault):
    """Whether the loop's own counters show a host stall that the fault answered as it must: the
    timing budget's missed periods (loop_deadline) or a stall past the watchdog's bound
    (watchdog). Real time on a shared machine (a VM's stolen CPU, 40-65 ms with the loop thread
    on-CPU, seen with perf sched) stalls now and then; a supervisor that faults then is right.
    mocap_lost too, when the QTM client counted a gap in the frames and the cameras lost nothing:
    the fake's QTM server, a thread of this host, went without CPU for 100 ms (the busy-machine
    suite, a 90 s Calibrate)."""
    before, after = before_info.realtime, after_info.realtime
    if fault == "mocap_lost":
        return (after_info.mocap.gaps > before_info.mocap.gaps and
                after_info.mocap.untracked == before_info.mocap.untracked)
    missed = after.missed_periods - before.missed_periods
    if fault == "loop_deadline":
        return missed >= min(after.deadline_misses_to_fault, after.deadline_misses_in_window)
    if fault == "watchdog":
        return after.longest_stall_s >= 0.9 * after.watchdog_stale_s or missed * 0.005 >= 0.9 * after.watchdog_stale_s
    return False


def ride_out_host_stalls(s, pb, h, attempt, what, runs_dir, prepare=lambda: None, attempts=3):
    """Runs attempt() (which returns its result or raises AttemptFaulted); when it faulted on the
    loop's timing and the loop measured the host stall behind it, resets, prepare()s and tries
    again, up to `attempts` in all. Any other fault, or a timing fault the loop did not measure,
    fails at once and says what the loop did."""
    tries = []
    for k in range(attempts):
        before_info = s.GetInfo(pb.GetInfoRequest())
        before = before_info.realtime
        try:
            return attempt()
        except AttemptFaulted as e:
            after_info = s.GetInfo(pb.GetInfoRequest())
            after = after_info.realtime
            fault = latest(s, pb).latched_fault
            tries.append(str(e))
            if not host_stalled(before_info, after_info, fault):
                pytest.fail(f"{what}: {e}")
            print(f"{what}, attempt {k + 1}: the host stalled the loop and the supervisor latched {fault}, as it must "
                  f"({after.missed_periods - before.missed_periods} periods missed, longest stall "
                  f"{after.longest_stall_s * 1e3:.1f} ms, {after_info.mocap.gaps - before_info.mocap.gaps} mocap gaps): "
                  "reset and again")
            s.ResetFault(pb.ResetFaultRequest(lease_id=h.lease, reason="a host stall in the test, not the rig"))
            st = wait_state(s, pb, {pb.SUPERVISOR_STATE_DISARMED})
            assert st.state == pb.SUPERVISOR_STATE_DISARMED, f"{what}: no reset after a host stall: {st.state}"
            prepare()
    pytest.fail(f"{what}: the host stalled every one of {attempts} attempts: " + " | ".join(tries))


def lemniscate_self_sensing(s, pb, h, runs_dir):
    def attempt():
        assert s.Configure(pb.ConfigureRequest(lease_id=h.lease, feedback=pb.FEEDBACK_SELF_SENSING)).feedback == \
            pb.FEEDBACK_SELF_SENSING
        if latest(s, pb).state != pb.SUPERVISOR_STATE_ARMED:  # a Calibrate ends armed
            h.arm()
        out = run_and_measure(s, pb, h, {"lemniscate": pb.Lemniscate()})
        if out[3].status != "completed":
            raise AttemptFaulted(f"the lemniscate ended {out[3].status}; {what_the_loop_did(s, pb, runs_dir)}")
        return out
    return ride_out_host_stalls(s, pb, h, attempt, "self-sensing lemniscate", runs_dir)


def test_after_a_live_calibrate_a_self_sensing_lemniscate_tracks_within_10_percent_of_the_simulated_backend(
        fake_rig, start_daemon, stubs, tmp_path):
    pb, _ = stubs
    d = start_daemon(time_scale=1.0, args=["--config", str(fake_rig.config)], runs_dir=tmp_path / "daqmx")
    s = stub_of(d, stubs)
    wait_mocap(s, pb)
    h = Holder(s, pb, "calibrate")
    try:
        def ready():
            s.Configure(pb.ConfigureRequest(lease_id=h.lease, feedback=pb.FEEDBACK_MOCAP))
            h.arm()
        ready()
        last = ride_out_host_stalls(s, pb, h, lambda: calibrate(s, pb, h, tmp_path / "daqmx"), "Calibrate",
                                    tmp_path / "daqmx", prepare=ready)
        print(f"daqmx: Calibrate {CAL_S} s: {last.samples} samples, test RMSE {last.test_rmse_phi_deg:.3f} / "
              f"{last.test_rmse_theta_deg:.3f} deg")
        assert last.phase == "loaded", (last.phase, last.message)
        assert s.GetInfo(pb.GetInfoRequest()).estimator_fitted
        rmse_hw, n_hw, r, summary, end = lemniscate_self_sensing(s, pb, h, tmp_path / "daqmx")
    finally:
        h.close()
    d.stop()

    # The simulated backend as it comes up (its estimator fitted at boot, in virtual time): the
    # figure issue 12 compares with.
    sim = start_daemon(time_scale=1.0, runs_dir=tmp_path / "sim")
    s = stub_of(sim, stubs)
    h = Holder(s, pb, "sim")
    try:
        rmse_sim, n_sim, _, summary_sim, end = lemniscate_self_sensing(s, pb, h, tmp_path / "sim")
    finally:
        h.close()
    # The real rig's true tip is unknown: no figure claims it; the simulated rig's is known.
    assert not summary.metrics.HasField("reference_run_vs_truth_mm"), summary.metrics
    assert summary.metrics.HasField("reference_run_vs_mocap_mm") and summary_sim.metrics.HasField("reference_run_vs_truth_mm")
    print(f"self-sensing lemniscate (25 s, after the lead-in), reference vs mocap from StreamState: "
          f"daqmx on the fake after Calibrate {CAL_S:.0f} s {rmse_hw:.3f} mm ({n_hw} ticks; recorded {summary.rmse_mm:.3f} mm, "
          f"estimate vs mocap {summary.estimate_rmse_mm:.3f} mm); simulated backend {rmse_sim:.3f} mm ({n_sim} ticks; "
          f"recorded {summary_sim.rmse_mm:.3f} mm, estimate {summary_sim.estimate_rmse_mm:.3f} mm); "
          f"daqmx / sim {rmse_hw / rmse_sim:.3f}")
    assert n_hw > 0.9 * 25 / 0.005 and n_sim > 0.9 * 25 / 0.005, (n_hw, n_sim)
    # Issue 12: within 10 % of the simulated backend's figure (no worse than it by more).
    assert rmse_hw <= 1.10 * rmse_sim, f"daqmx {rmse_hw:.3f} mm vs the simulated backend's {rmse_sim:.3f} mm"
