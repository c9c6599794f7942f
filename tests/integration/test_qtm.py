"""shoulderd with motion capture over the Qualisys RT protocol (issue 6, docs/MOCAP.md).

- config/sim-rig-qtm.yaml: shoulderd serves the simulated rig's cameras as a QTM on loopback and
  reads them back with its QTM client, so mocap feedback crosses real TCP and the real packet layer.
- An external qtm-sim stands in for a lab's QTM: shoulderd connects to it as it would to a real one,
  notices when it goes away, and reconnects when it comes back.
"""
import pathlib
import socket
import subprocess
import time

import pytest

import hasel_shoulder as hs

ROOT = pathlib.Path(__file__).resolve().parents[2]
QTM_PROFILE = str(ROOT / "config" / "sim-rig-qtm.yaml")


def wait_for(f, timeout_s=20.0, period_s=0.05):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        v = f()
        if v:
            return v
        time.sleep(period_s)
    return f()


def test_mocap_feedback_over_the_simulated_qtm_tracks_and_a_mocap_loss_latches(start_daemon):
    d = start_daemon(args=["--config", QTM_PROFILE, "--feedback", "mocap"])
    with hs.Shoulder(d.target) as sh:
        m = wait_for(lambda: (lambda i: i.mocap if i.mocap.connected and i.mocap.frames > 0 else None)(sh.info()))
        assert m, sh.info().mocap
        assert (m.source, m.simulated_qtm, m.body, m.transport) == ("qtm", True, "shoulder", "tcp")
        assert m.qtm_version.startswith("QTM Version is") and m.protocol_errors == 0 and m.port > 0
        assert any(e.kind == "mocap" and "QTM connected" in e.text for e in
                   _events_until(sh, lambda e: e.kind == "mocap"))
        with sh.control("qtm") as ctl:
            ctl.arm()
            time.sleep(0.15)  # 3 s of rig time: the arm settles after arming
            r = ctl.run(hs.Circle(period_s=10, radius_mm=15), wait=True)
            # The same circle on the in-process mocap records ~0.3 mm (docs/PERFORMANCE.md); the
            # bound is the interlock suite's runaway margin divided by 20, not a tuned figure.
            assert r.status == "completed" and 0 < r.rmse_mm < 2.0, r
            st = sh.state()
            assert st.mocap_valid
            # Under --time-scale the simulated rig waits for frames in flight (docs/MOCAP.md): the
            # run saw every camera frame but the lost ones, and paused for some.
            m = sh.info().mocap
            assert m.frames > 150 * 10 * 0.99 and m.gaps < m.frames * 0.01, m
            # The cameras lose the body: the simulated QTM sends it as NaN, the client marks the
            # frames untracked, and after 100 ms of rig time the supervisor latches mocap_lost.
            ctl.run(hs.Hold(duration_s=60.0), wait=False)
            assert sh.wait_state({"running"}, 10).state == "running"
            before = sh.info().mocap.untracked
            ctl.inject_fault("t 0 - mocap_loss")
            st = sh.wait_state({"fault"}, 20)
            assert st.state == "fault" and st.latched_fault == "mocap_lost", st
            assert wait_for(lambda: sh.info().mocap.untracked > before)
            assert wait_for(lambda: max(sh.state().commanded_kV) == 0.0)  # ramped down at the discharge rate
            ctl.inject_fault("", clear=True)
            assert wait_for(lambda: sh.state().mocap_valid), sh.state()
            assert ctl.reset("the body is back in view") == "disarmed"
            assert sh.state().state == "disarmed"  # the next state read sees the reset (test_semantics)


def _events_until(sh, pred, timeout_s=10.0):
    seen = []
    end = time.monotonic() + timeout_s
    for e in sh.events(replay=True):
        seen.append(e)
        if pred(e) or time.monotonic() > end:
            break
    return seen


def _free_base_port():
    """A base port whose +1 and +2 are free now (qtm-sim binds both)."""
    for _ in range(50):
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            base = s.getsockname()[1] - 1
        ok = True
        for p in (base + 1, base + 2):
            with socket.socket() as t:
                try:
                    t.bind(("127.0.0.1", p))
                except OSError:
                    ok = False
        if ok and base + 2 < 65536:
            return base
    raise RuntimeError("no free port pair")


def _qtm_sim(request, base):
    binary = pathlib.Path(request.config.getoption("--shoulderd")).parent / "qtm-sim"
    p = subprocess.Popen([str(binary), "--port", str(base)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    line = p.stdout.readline()
    assert line.startswith("listening on 127.0.0.1:"), line + p.stderr.read()
    return p


def test_shoulderd_follows_an_external_qtm_going_away_and_coming_back(request, start_daemon, tmp_path):
    base = _free_base_port()
    qtm = _qtm_sim(request, base)
    try:
        cfg = tmp_path / "lab-qtm.yaml"
        cfg.write_text(f"extends: {ROOT / 'config' / 'sim-rig.yaml'}\n"
                       f"mocap:\n  source: qtm\n  qtm: {{host: 127.0.0.1, base_port: {base}, body: shoulder}}\n")
        d = start_daemon(args=["--config", str(cfg)])  # self-sensing: the scripted motion is not the arm's
        with hs.Shoulder(d.target) as sh:
            m = wait_for(lambda: (lambda i: i.mocap if i.mocap.connected and i.mocap.frames > 5 else None)(sh.info()))
            assert m and (m.source, m.simulated_qtm, m.port) == ("qtm", False, base + 1), sh.info().mocap
            assert m.connects == 1 and m.gaps == 0
            qtm.kill()
            qtm.wait()
            m = wait_for(lambda: (lambda i: i.mocap if not i.mocap.connected else None)(sh.info()))
            assert m and m.protocol_errors >= 1 and m.last_error, m
            assert any("QTM link lost" in e.text for e in _events_until(sh, lambda e: "QTM link lost" in e.text))
            assert not sh.state().mocap_valid or wait_for(lambda: not sh.state().mocap_valid)
            qtm = _qtm_sim(request, base)  # the lab restarts QTM: the client reconnects with backoff
            m = wait_for(lambda: (lambda i: i.mocap if i.mocap.connected and i.mocap.connects >= 2 else None)(sh.info()))
            assert m, sh.info().mocap
            frames = m.frames
            assert wait_for(lambda: sh.info().mocap.frames > frames + 5)
    finally:
        qtm.kill()
        qtm.wait()


def test_arming_on_mocap_feedback_without_a_qtm_is_refused(start_daemon, tmp_path):
    base = _free_base_port()  # nobody listens there
    cfg = tmp_path / "no-qtm.yaml"
    cfg.write_text(f"extends: {ROOT / 'config' / 'sim-rig.yaml'}\n"
                   f"mocap:\n  source: qtm\n  qtm: {{host: 127.0.0.1, base_port: {base}}}\n")
    d = start_daemon(args=["--config", str(cfg), "--feedback", "mocap"])
    with hs.Shoulder(d.target) as sh:
        m = sh.info().mocap
        assert not m.connected and m.frames == 0 and "refused" in m.last_error.lower(), m
        with sh.control("no-qtm") as ctl:
            with pytest.raises(hs.FailedPrecondition) as e:
                ctl.arm(timeout_s=10)
            state = e.value.details
            # The self test needs fresh frames on mocap feedback: it latches mocap_lost, and its
            # 0.1 kV test level ramps down to 0 at the discharge rate.
            assert "mocap_lost" in state, state
            st = sh.state()
            assert (st.state, st.latched_fault) == ("fault", "mocap_lost") and max(st.commanded_kV) <= 0.1 + 1e-9, st
            assert wait_for(lambda: max(sh.state().commanded_kV) == 0.0)


def test_a_bad_mocap_section_is_refused_at_start_naming_the_key(start_daemon, tmp_path):
    cfg = tmp_path / "bad.yaml"
    cfg.write_text("mocap: {source: qtm, qtm: {transport: serial}}\n")
    d = start_daemon(args=["--config", str(cfg)], expect_fail=True)
    assert d.proc.wait(timeout=30) == 2
    assert "mocap.qtm.transport = serial" in d.proc.stderr.read()


def test_qtm_probe_calibrates_the_transform_from_the_rest_pose(request, start_daemon):
    # shoulderd's simulated QTM reports the arm in a lab frame; at 0 V the arm hangs at rest, and
    # qtm-probe --rest-pose must recover the profile's own transform from what it streams.
    import json
    d = start_daemon(time_scale=1.0, args=["--config", QTM_PROFILE])
    with hs.Shoulder(d.target) as sh:
        m = wait_for(lambda: (lambda i: i.mocap if i.mocap.connected else None)(sh.info()))
        assert m
        probe = pathlib.Path(request.config.getoption("--shoulderd")).parent / "qtm-probe"
        out = subprocess.run([str(probe), "--port", str(m.port - 1), "--seconds", "1", "--rest-pose", "--json"],
                             capture_output=True, text=True, timeout=60)
        assert out.returncode == 0, out.stderr
        j = json.loads(out.stdout)
        assert j["connected"] and j["body_index"] == 0 and j["frames"] > 50 and j["untracked"] == 0
        want_R = [[0, 1, 0], [-1, 0, 0], [0, 0, 1]]  # config/sim-rig-qtm.yaml, mocap.qtm.R_RM
        want_p = [250, 400, -1200]                   # and p_RM_mm
        assert all(abs(j["R_RM"][r][c] - want_R[r][c]) < 2e-3 for r in range(3) for c in range(3)), j["R_RM"]
        assert all(abs(a - b) < 1.0 for a, b in zip(j["p_RM_mm"], want_p)), j["p_RM_mm"]
    bad = subprocess.run([str(probe), "--port", "0"], capture_output=True, text=True, timeout=30)
    assert bad.returncode == 2 and "--port = 0" in bad.stderr
