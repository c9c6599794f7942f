"""Arming and a run's start (issue 13, outside tests): an Arm waits for the arm to hang still and
for a ramp-down to end; a run or a new controller takes the held voltages over only when they are a
pose it can carry on."""
import math
import pathlib
import tempfile

import pytest

import hasel_shoulder as hs
from test_workspace import _hold_error_mm


def _real_time(args):
    """shoulderd's flags for a test that must run at time scale 1 but is not about the loop's timing
    bounds: the most tolerant deadline and watchdog thresholds. The suite shares 2 cores with the
    other half, the fake-DAQmx rig, pip and matplotlib; a tick starved for 50 ms there (shoulderd
    gets no SCHED_FIFO in CI) latched `loop_deadline` mid-GoTo, twice in one session's runs, and
    the test failed on what it does not test. The bounds have their own tests (TimingBudget.*,
    test_api.py's timing profiles)."""
    cfg = pathlib.Path(tempfile.mkdtemp(prefix="hasel-arming-")) / "real-time.yaml"
    cfg.write_text(f"extends: {pathlib.Path(__file__).parents[2] / 'config' / 'sim-rig.yaml'}\n"
                   "safety: {thresholds: {deadline_misses_to_fault: 100, deadline_misses_in_window: 200, "
                   "watchdog_stale_s: 1.0}}\n")
    return ["--config", str(cfg), *args]


def _disarm_from_32_deg(sh, ctl, goto_s):
    """Arms, goes 32 deg from rest and disarms: the arm then swings back to rest for ~1 s of rig
    time. Returns the first Disarmed state."""
    ctl.arm()
    assert ctl.run(hs.GoTo(phi_rad=math.radians(30.0), theta_rad=0.2, duration_s=goto_s), wait=True).status == "completed"
    ctl.disarm()
    return sh.wait_state(["disarmed"])


@pytest.mark.parametrize("feedback", ["mocap", "self-sensing"])
def test_a_run_sent_right_after_arm_engages_from_rest_instead_of_taking_over_its_first_volts(start_daemon, feedback):
    """Regression (issue 13): arm() and at once run() started the run while ff-pi's feedback still
    faded in after arming from 0 V. The run took over the amplifiers' first volts as a pose held:
    the integrators cancelled the feedforward's co-contraction, the error wound up on slack
    tendons, and a 2 s GoTo to 32 deg on self-sensing latched `oscillation` when the run came
    within 2 ms of the Arm, and ended 10.8 mm and 7.0 mm RMSE 5 and 10 ms after it (1.1 mm from
    20 ms on). In real time (time scale 1) the run comes a round trip after the Arm: inside that
    window unless the host stalls, when the test passes without testing (it cannot fail falsely).
    The CI's daqmx test met it too: its self-sensing lemniscate right after a live Calibrate
    tracked 2.49 mm against 0.34."""
    d = start_daemon(time_scale=1.0, args=_real_time(["--feedback", feedback]))
    with hs.Shoulder(d.target) as sh:
        with sh.control("arm-then-run") as ctl:
            ctl.arm()
            r = ctl.run(hs.GoTo(phi_rad=math.radians(30.0), theta_rad=0.2, duration_s=2.0), wait=True)
            print(f"{feedback}: arm() then run() at once: {r}")
            assert r.status == "completed", r
            assert r.rmse_mm < 3.0, f"a GoTo sent right after arm() tracked {r.rmse_mm:.2f} mm RMSE ({r})"


def test_an_arm_right_after_a_disarm_waits_for_the_arm_to_hang_still(start_daemon, tmp_path):
    """Regression (an outside test): an Arm sent as the ramp-down from 32 deg ended was accepted
    while the arm swung back to rest (> 1 mm from it for ~0.9 s of rig time, at up to 290 mm/s),
    and a run sent at once started 12-17 mm off its reference. The Arm now waits, bounded, until
    mocap shows the arm still (rig/rest_monitor.h)."""
    d = start_daemon(args=["--feedback", "mocap"])
    with hs.Shoulder(d.target) as sh:
        with sh.control("arm-after-disarm") as ctl:
            ended = _disarm_from_32_deg(sh, ctl, 3.0)
            off_then = math.dist(ended.mocap_mm, (0.0, 0.0, -100.0))
            ctl.arm()
            armed = sh.state()
            print(f"disarmed with the tip {off_then:.1f} mm from rest; Armed {armed.t_s - ended.t_s:.2f} s of rig time later")
            assert off_then > 2.0, f"the test needs the arm still swinging when Disarmed is reached ({off_then:.2f} mm)"
            assert armed.t_s - ended.t_s > 0.3, "the Arm did not wait for the arm to hang still"
            r = ctl.run(hs.Circle(period_s=10.0, radius_mm=20.0), wait=True)
            assert r.status == "completed", r
            start_err = _hold_error_mm(sh, r.run_id, tmp_path, 0.5)
            print(f"a run sent at once: largest error in its first 0.5 s {start_err:.2f} mm")
            assert start_err < 2.0, f"the run started {start_err:.2f} mm off its reference (12-17 mm before the fix)"


def test_an_arm_given_up_on_while_it_waits_for_the_arm_to_hang_still_never_arms(start_daemon):
    """An Arm whose client gave up (its deadline) while the swinging arm settled is answered
    CANCELLED and never reaches the loop: nobody would be there to run or disarm it. Real time,
    so the wait (~1 s of swing) outlasts the 50 ms deadline."""
    import time
    pb = hs._client.pb
    d = start_daemon(time_scale=1.0, args=_real_time(["--feedback", "mocap"]))
    with hs.Shoulder(d.target) as sh:
        with sh.control("gives-up") as ctl:
            _disarm_from_32_deg(sh, ctl, 2.0)
            with pytest.raises(hs.ShoulderError) as e:
                sh._call("Arm", pb.ArmRequest(lease_id=ctl.lease_id), timeout_s=0.05)
            assert e.value.code == "DEADLINE_EXCEEDED", e.value
            t_end = time.monotonic() + 3.0  # three times the swing-out
            while time.monotonic() < t_end:
                st = sh.state()
                assert st.state == "disarmed", f"an Arm its client had given up on armed the rig: {st.state}"
                time.sleep(0.02)
            ctl.arm()  # the lease holder can still arm, once the arm hangs still
            assert sh.wait_state(["armed"]).state == "armed"


def test_an_arm_sent_during_the_ramp_down_waits_for_it_to_end_and_arms(start_daemon):
    """Regression (an outside test): an Arm sent while Stopping was refused "not stopping" when the
    arm hung still, and accepted after a wait when it swung: the same request, answered by timing.
    It now waits for the ramp-down to end as for the arm to hang still."""
    d = start_daemon(time_scale=1.0, args=_real_time(["--feedback", "mocap"]))  # a ramp-down of ~0.3 s of wall time
    with hs.Shoulder(d.target) as sh:
        with sh.control("arm-while-stopping") as ctl:
            ctl.arm()
            sh.wait_state(["armed"])
            ctl.disarm(wait=False)  # from rest: the arm hangs still all along
            during = sh.state().state
            if during != "stopping":
                pytest.skip(f"the host was too slow to send the Arm during the ramp-down (state {during})")
            ctl.arm()
            st = sh.wait_state(["armed"])
            print(f"Arm sent in state {during}: armed")
            assert st.state == "armed", st


def test_a_disarm_sent_while_an_arm_waits_wins(start_daemon):
    """Regression (an outside test): a Disarm sent while an Arm waited for the swinging arm to hang
    still was answered, and the rig then armed anyway (2.4-2.6 kV on every muscle). The operator's
    later word wins: the waiting Arm is answered ABORTED and the rig stays at 0 V."""
    import threading
    import time
    d = start_daemon(time_scale=1.0, args=_real_time(["--feedback", "mocap"]))
    with hs.Shoulder(d.target) as sh:
        with sh.control("disarm-wins") as ctl:
            _disarm_from_32_deg(sh, ctl, 2.0)
            answer = {}

            def arm():
                try:
                    ctl.arm()
                    answer["arm"] = "ok"
                except hs.ShoulderError as e:
                    answer["arm"] = e
            t = threading.Thread(target=arm)
            t.start()
            # The Arm waits ~1.1 s for the swing to die out; the Disarm comes half way, time enough
            # for the Arm to have reached the server on a busy host.
            time.sleep(0.5)
            if not t.is_alive():
                pytest.skip(f"the Arm was answered before the Disarm could be sent: {answer}")
            ctl.disarm()
            t.join(10.0)
            e = answer.get("arm")
            assert isinstance(e, hs.ShoulderError) and e.code == "ABORTED" and "Disarm" in str(e), e
            t_end = time.monotonic() + 2.0
            while time.monotonic() < t_end:
                st = sh.state()
                assert st.state == "disarmed" and max(st.commanded_kV) == 0.0, (
                    f"the rig armed after the Disarm that followed the Arm: {st.state}, {st.commanded_kV} kV")
                time.sleep(0.02)


@pytest.mark.parametrize("feedback", ["mocap", "self-sensing"])
def test_ours_after_the_papers_controller_held_the_arm_co_contracts_and_tracks(start_daemon, feedback):
    """Regression (an outside test): Armed on the paper's controller (it holds rest near 0 V),
    Configure(ff-pi) took those ~0 V over as the pose held; ff-pi's integrators cancelled its
    feedforward for good, and a self-sensing circle latched `oscillation` (lemniscate 21.9 mm,
    against 0.3 mm armed on ff-pi; mocap 2.6 mm against 0.23)."""
    d = start_daemon(args=["--feedback", feedback])
    with hs.Shoulder(d.target) as sh:
        with sh.control("paper-then-ours") as ctl:
            ctl.configure(controller="paper")
            ctl.arm()
            sh.wait_state(["armed"])
            ctl.configure(controller="ff-pi")
            r = ctl.run(hs.Circle(period_s=10.0, radius_mm=10.0), wait=True)
            held_kV = sh.state().commanded_kV
            print(f"{feedback}: Armed on paper, then ff-pi: {r}; holding {held_kV} kV")
            assert r.status == "completed", r
            assert r.rmse_mm < 1.0, f"ours tracked {r.rmse_mm:.2f} mm after taking over from the paper's controller ({r})"
            assert min(held_kV) > 1.0, f"ours holds without its co-contraction: {held_kV} kV"
