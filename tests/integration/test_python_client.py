"""The hasel_shoulder package against a real shoulderd: the context manager always disarms and
releases, streaming and recording give typed samples with units, errors map to exceptions with
the code and the server's message, tokens and TLS work."""
import os
import pathlib
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

import hasel_shoulder as hs
from test_security import TOKENS, pki, server_args, tokens_file  # noqa: F401 (fixtures)

EXAMPLES = pathlib.Path(__file__).parents[2] / "clients" / "python" / "examples"


def test_info_state_and_typed_stream(daemon):
    with hs.Shoulder(daemon.target) as sh:
        info = sh.info()
        assert info.api_version == "hasel.shoulder.v1" and [c.name for c in info.channels] == list(hs.CHANNELS)
        assert info.loop_rate_Hz == 200.0 and info.role == "operator"
        assert isinstance(info.mocap, hs.Mocap) and (info.mocap.source, info.mocap.rate_Hz) == ("sim", 150.0)
        rt = info.realtime
        assert isinstance(rt, hs.Realtime) and rt.timing_profile == "standard" and rt.ticks > 0, rt
        st = sh.state()
        assert isinstance(st, hs.State) and st.state == "disarmed" and st.commanded_kV == (0.0,) * 4
        seqs = [s.sequence for s in sh.stream(rate_hz=50, max_samples=20)]
        # 50 Hz of a 200 Hz loop: every 4th tick (a starved client may lose one, never get it late)
        assert len(seqs) == 20 and all(b > a and (b - a) % 4 == 0 for a, b in zip(seqs, seqs[1:])), seqs


def test_record_returns_arrays_with_units_in_their_names(daemon):
    with hs.Shoulder(daemon.target) as sh:
        # 50 Hz of rig time: 1000 samples/s at time scale 20, which a loaded CI machine keeps up with
        # (every tick at x20 is 4000/s; a client that falls behind drops, by design).
        d = sh.record(2.0, rate_hz=50)
        assert isinstance(d, hs.Run) and list(d) == hs.COLUMNS, list(d)  # docs/DATA.md's columns
        n = len(d["t_s"])
        # 2 s of rig time at 50 Hz is at most 100 samples (the end is exclusive: record(2.0) at 200 Hz
        # once gave 401, rig time summing to 1.9999999 s on the 400th tick). A client the machine starves may lose some
        # (the fan-out drops for a slow subscriber, by design: a CI run once got 74 of them with two
        # builds beside it), so what is checked is what record() promises: 2 s of rig time, every
        # sample on the 50 Hz grid, in order, the arrays shaped by their units.
        assert 10 <= n <= 100, n
        assert 1.0 < d["t_s"][-1] - d["t_s"][0] < 2.0, (d["t_s"][0], d["t_s"][-1])  # then the next one ended it
        assert d["reference_mm"].shape == (n, 3) and d["commanded_kV"].shape == (n, 4) and d["sensing_V"].shape == (n, 4)
        steps = np.diff(d["sequence"].astype(np.int64))
        assert np.all(steps > 0) and np.all(steps % 4 == 0), steps  # every 4th tick of the 200 Hz loop
        assert np.allclose(np.diff(d["t_s"]), 0.005 * steps)
        # At rest the tip hangs at (0, 0, -l_m).
        assert np.allclose(d["mocap_mm"][:, 2], -100.0, atol=1.0)
        assert np.array_equal(d["mocap_mm"][:, 2], d["mocap_z_mm"])


def test_record_is_one_type_with_or_without_pandas(daemon):
    # Regression (issue 15): record() returned a DataFrame where pandas was importable, and the
    # README's first script then failed with KeyError: 'commanded_kV'. Both ways, in fresh
    # interpreters: one with pandas hidden, one with it (Debian's python3-pandas, scripts/setup.sh).
    script = textwrap.dedent(f"""
        import sys
        if sys.argv[1] == "hidden":
            sys.modules["pandas"] = None  # import pandas raises ImportError
        import hasel_shoulder as hs
        with hs.Shoulder("{daemon.target}") as sh:
            data = sh.record(0.5, rate_hz=50)
            print(type(data).__name__, data["commanded_kV"].shape[1], data["reference_mm"].shape[1])
            if sys.argv[1] == "hidden":
                try:
                    data.to_pandas()
                except ImportError as e:
                    print("no pandas:", "python3-pandas" in str(e))
            else:
                df = sh.record(0.5, rate_hz=50, frame=True)
                print(type(df).__name__, list(df.columns) == hs.COLUMNS, "commanded_phi1_kV" in df)
    """)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in sys.path if p))  # this test's hasel_shoulder
    hidden = subprocess.run([sys.executable, "-c", script, "hidden"], env=env, capture_output=True, text=True, timeout=60)
    assert hidden.returncode == 0, hidden.stderr
    assert hidden.stdout.split("\n")[:2] == ["Run 4 3", "no pandas: True"], hidden.stdout
    present = subprocess.run([sys.executable, "-c", script, "present"], env=env, capture_output=True, text=True, timeout=60)
    assert present.returncode == 0, present.stderr
    assert present.stdout.split("\n")[:2] == ["Run 4 3", "DataFrame True True"], present.stdout


def test_leaving_control_on_an_exception_disarms_and_releases(daemon):
    with hs.Shoulder(daemon.target) as sh:
        with pytest.raises(RuntimeError, match="the script failed"):
            with sh.control("crashy script") as ctl:
                ctl.arm()
                assert sh.info().lease_holder == "crashy script"
                ctl.run(hs.Lemniscate(), wait=False)
                raise RuntimeError("the script failed")
        st = sh.wait_state({"disarmed"}, 20)
        assert st.state == "disarmed" and max(st.commanded_kV) == 0.0
        assert sh.info().lease_holder == ""  # released: another client may take it
        with sh.control("next") as ctl:
            assert ctl.lease_id


def test_leaving_control_waits_out_the_ramp_down_so_the_next_command_finds_the_rig_disarmed(start_daemon):
    """Regression (an outside test): leaving the block returned while the rig was still Stopping,
    and a Configure sent straight after was refused "(state stopping)". Real time: the ramp-down
    of the co-contraction lasts ~0.13 s of wall time."""
    d = start_daemon(time_scale=1.0, args=["--feedback", "mocap"])
    with hs.Shoulder(d.target) as sh:
        with sh.control("first") as ctl:
            ctl.arm()
        assert sh.state().state == "disarmed", sh.state()
        with sh.control("second") as ctl:
            ctl.configure(controller="paper")  # refused while Stopping
            assert sh.info().controller == "paper"


def test_keyboard_interrupt_while_waiting_cancels_the_run_and_disarms(daemon):
    with hs.Shoulder(daemon.target) as sh:
        with pytest.raises(KeyboardInterrupt):
            with sh.control("interrupted") as ctl:
                ctl.arm()
                time.sleep(0.15)  # 3 s of rig time: the arm settles after arming

                def progress(fraction, state):
                    if state.state == "running":
                        raise KeyboardInterrupt  # as Ctrl-C would, inside the wait
                ctl.run(hs.Lemniscate(), wait=True, progress=progress)
        assert sh.wait_state({"disarmed"}, 20).state == "disarmed"
        runs = sh.runs()
        assert runs and runs[-1].status == "cancelled"


def test_run_wait_returns_the_recorded_rmse(daemon):
    with hs.Shoulder(daemon.target) as sh, sh.control("rmse") as ctl:
        ctl.arm()
        seen = []
        r = ctl.run(hs.Circle(period_s=10, radius_mm=15), wait=True, progress=lambda f, s: seen.append(f))
        assert r.status == "completed" and 0 < r.rmse_mm < 1.5 and 0 < r.estimate_rmse_mm < 1.5
        assert r.lead_in_s >= 2.0 and r.duration_s == pytest.approx(r.lead_in_s + 10.0)
        assert seen and seen == sorted(seen)
        assert [x.run_id for x in sh.runs()] == [r.run_id]


def test_errors_carry_the_code_and_the_servers_message(daemon):
    with hs.Shoulder(daemon.target) as sh:
        with sh.control("errors") as ctl:
            with pytest.raises(hs.FailedPrecondition) as e:
                ctl.run(hs.Hold(duration_s=1.0))
            assert e.value.code == "FAILED_PRECONDITION" and "armed" in e.value.details
            with pytest.raises(hs.InvalidArgument) as e:
                ctl.run(hs.Circle(period_s=-1, radius_mm=5))
            assert "circle.period_s" in str(e.value)
            with pytest.raises(ValueError, match="feedback"):
                ctl.set_feedback("telepathy")
            with pytest.raises(TypeError, match="trajectory"):
                ctl.run("a figure eight")
            with pytest.raises(hs.PermissionDenied):
                ctl.set_limits("phi1", 4.0, 50.0)  # needs admin
        with pytest.raises(hs.Unavailable):
            hs.Shoulder("127.0.0.1:1", timeout_s=1.0).info()


def test_tokens_and_tls(start_daemon, pki, tokens_file, monkeypatch):  # noqa: F811
    d = start_daemon(args=server_args("tls", pki, tokens_file))
    tls = hs.Tls(ca=str(pki / "ca.pem"))
    with pytest.raises(hs.Unauthenticated):
        hs.Shoulder(d.target, tls=tls).info()
    assert hs.Shoulder(d.target, token=TOKENS["observer"], tls=tls).info().role == "observer"
    monkeypatch.setenv(hs.TOKEN_ENV, TOKENS["admin"])
    assert hs.Shoulder(d.target, tls=tls).info().role == "admin"
    with pytest.raises(hs.Unavailable):
        hs.Shoulder(d.target, tls=hs.Tls(ca=str(pki / "other-ca.pem")), timeout_s=3).info()


def run_example(name, target, *args):
    env = dict(os.environ)
    return subprocess.run([sys.executable, str(EXAMPLES / name), "--target", target, *args], env=env,
                          capture_output=True, text=True, timeout=300)


def test_interlock_check_example_passes(daemon):
    r = run_example("interlock_check.py", daemon.target)
    print(r.stdout)
    assert r.returncode == 0 and "interlock check: PASS" in r.stdout, r.stdout + r.stderr


def test_live_plot_example_renders(daemon, tmp_path):
    r = run_example("live_plot.py", daemon.target, "--save", str(tmp_path / "live.png"), "--seconds", "2")
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "live.png").stat().st_size > 10000


def test_the_documented_install_command_gives_an_importable_package(request, tmp_path):
    build = pathlib.Path(request.config.getoption("--shoulderd")).parents[1]
    r = subprocess.run(["cmake", "--install", str(build), "--component", "python", "--prefix", str(tmp_path)],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    site = next(tmp_path.glob("lib/python3*/site-packages"))
    r = subprocess.run([sys.executable, "-c", "import hasel_shoulder, hasel.shoulder.v1.shoulder_pb2 as pb; "
                        "print(hasel_shoulder.__file__, pb.DESCRIPTOR.package)"],
                       capture_output=True, text=True, env={"PYTHONPATH": str(site), "PATH": os.environ["PATH"]})
    assert r.returncode == 0, r.stderr
    assert str(site) in r.stdout and "hasel.shoulder.v1" in r.stdout


def test_paper_experiment_example_runs_the_protocol_through_the_service(daemon, tmp_path):
    r = run_example("paper_experiment.py", daemon.target, "--out", str(tmp_path), "--calibration-s", "40")
    print(r.stdout[-900:])
    assert r.returncode == 0, r.stdout + r.stderr
    assert "lemniscate self-sensing" in r.stdout and "star       mocap" in r.stdout
    for name in ("lemniscate-mocap", "star-mocap", "lemniscate-self-sensing", "star-self-sensing"):
        assert (tmp_path / f"{name}.png").stat().st_size > 10000 and (tmp_path / f"{name}.csv").exists()


def test_a_lost_lease_is_reported_loudly_and_commands_then_raise(start_daemon, pki, tokens_file, stubs, caplog):
    """Issue 11 item 13: a client whose lease ends (here stolen by an admin) hears of it at once:
    the on_lease_lost callback, an ERROR log line, and the next command raising PermissionDenied.
    Its heartbeats carry per-call deadlines and it counts the worst gap between answered beats."""
    import logging
    import threading
    import grpc
    pb, rpc = stubs
    d = start_daemon(args=server_args("plaintext", pki, tokens_file))
    lost = threading.Event()
    caplog.set_level(logging.ERROR, logger="hasel_shoulder")
    with hs.Shoulder(d.target, token=TOKENS["operator"]) as sh:
        ctl = sh.control("lab script", on_lease_lost=lambda e: lost.set())
        with ctl:
            time.sleep(0.5)
            assert ctl.beats >= 3, f"{ctl.beats} heartbeats answered in 0.5 s"
            admin = rpc.ShoulderStub(grpc.insecure_channel(d.target))
            admin.StealLease(pb.StealLeaseRequest(reason="test: take over", client_name="admin"),
                             metadata=(("authorization", "Bearer " + TOKENS["admin"]),))
            assert lost.wait(5.0), "the client was not told it lost the lease"
            assert any("lease" in r.getMessage() and "lost" in r.getMessage() for r in caplog.records), caplog.text
            with pytest.raises(hs.PermissionDenied):
                ctl.arm()
            print(f"heartbeats: {ctl.beats}, worst gap between answered beats {1e3 * ctl.worst_gap_s:.0f} ms")
