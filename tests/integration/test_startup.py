"""Start-up and ownership of the rig (issue 11, items 9-11): a runs directory that cannot be used
is refused before calibration; a second shoulderd on the same port or the same rig refuses to
start; a recording that fails while running stops the run, ramps the rig down and leaves
shoulderd up; logs go to stderr; loopback is parsed, not matched by prefix."""
import pathlib
import re
import shutil
import subprocess

import grpc
import pytest

from conftest import Holder, code_of, latest, wait_state


def exit_of(d, timeout=90):
    rc = d.proc.wait(timeout=timeout)
    return rc, d.proc.stdout.read(), d.proc.stderr.read()


def test_a_runs_directory_that_cannot_be_created_is_refused_before_calibration(start_daemon, tmp_path):
    parent = tmp_path / "a-file"
    parent.write_text("not a directory\n")
    d = start_daemon(runs_dir=parent / "runs", expect_fail=True)
    rc, out, err = exit_of(d)
    assert rc == 2, (rc, err)  # before the fix: rc 134 (std::terminate) after calibration
    assert "--runs-dir" in err and str(parent / "runs") in err and "cannot be created" in err, err
    assert "calibrating" not in err + out, "the runs directory must be checked before the calibration"


def test_a_second_shoulderd_on_the_same_port_refuses_to_start(start_daemon, tmp_path):
    first = start_daemon()
    port = first.target.rsplit(":", 1)[1]
    second = start_daemon(args=["--listen", f"127.0.0.1:{port}"], runs_dir=tmp_path / "other", expect_fail=True)
    rc, out, err = exit_of(second)
    assert rc == 2 and "cannot listen on 127.0.0.1:" + port in err, (rc, out, err)
    # The first one still answers.
    from hasel.shoulder.v1 import shoulder_pb2 as pb, shoulder_pb2_grpc as rpc
    assert latest(rpc.ShoulderStub(grpc.insecure_channel(first.target)), pb).state == pb.SUPERVISOR_STATE_DISARMED


def test_a_second_shoulderd_on_the_same_rig_refuses_to_start_naming_the_holder(start_daemon, tmp_path):
    runs = tmp_path / "shared-runs"
    first = start_daemon(runs_dir=runs)
    second = start_daemon(runs_dir=runs, expect_fail=True)
    rc, out, err = exit_of(second)
    assert rc == 2, (rc, err)
    assert f"PID {first.proc.pid}" in err and "rig.lock" in err, err
    assert "calibrating" not in err, "the lock must be taken before the calibration"
    # The lock goes with its holder, even after kill -9.
    first.kill()
    third = start_daemon(runs_dir=runs)
    assert third.target


def test_a_named_lock_file_is_shared_across_runs_directories(start_daemon, tmp_path):
    cfg = tmp_path / "rig.yaml"
    lock = tmp_path / "the-rig.lock"
    cfg.write_text(f"rig: {{lock_file: '{lock}'}}\n")
    first = start_daemon(args=["--config", str(cfg)])
    second = start_daemon(args=["--config", str(cfg)], expect_fail=True)
    rc, out, err = exit_of(second)
    assert rc == 2 and f"PID {first.proc.pid}" in err and str(lock) in err, (rc, err)


def test_a_recording_that_fails_while_running_stops_the_run_and_shoulderd_stays_up(start_daemon, stubs, tmp_path):
    pb, rpc = stubs
    runs = tmp_path / "runs"
    d = start_daemon(runs_dir=runs)
    stub = rpc.ShoulderStub(grpc.insecure_channel(d.target))
    h = Holder(stub, pb)
    try:
        h.arm()
        # The runs directory disappears under the running service, and a file takes its place
        # (root ignores permissions; this fails the same way a full or read-only disk does).
        shutil.move(str(runs), str(tmp_path / "runs.moved"))
        runs.write_text("in the way\n")
        code, details = code_of(lambda: stub.RunTrajectory(pb.RunTrajectoryRequest(lease_id=h.lease, hold=pb.Hold(duration_s=5))))
        assert code == grpc.StatusCode.INTERNAL and "recording failed" in details, (code, details)
        st = wait_state(stub, pb, {pb.SUPERVISOR_STATE_DISARMED}, timeout_s=30)
        assert st.state == pb.SUPERVISOR_STATE_DISARMED, f"the rig did not ramp down: {st}"
        assert d.proc.poll() is None, "shoulderd died: " + d.proc.stderr.read()
        # Once the directory is back, the next run records.
        runs.unlink()
        shutil.move(str(tmp_path / "runs.moved"), str(runs))
        h.arm()
        r = stub.RunTrajectory(pb.RunTrajectoryRequest(lease_id=h.lease, hold=pb.Hold(duration_s=1)))
        assert r.run_id and (runs / r.run_id / "state.csv").exists()
    finally:
        h.close()


def test_logs_go_to_stderr_and_stdout_carries_only_the_listening_line(start_daemon):
    d = start_daemon()
    rc = d.stop()
    out, err = d.proc.stdout.read(), d.proc.stderr.read()
    assert rc == 0, err
    assert "calibrating the simulated rig" in err and "serving" in err, err
    # Regression: with --listen 127.0.0.1:0 the log said "serving 127.0.0.1:0"; it names the port.
    assert f"serving {d.target} (" in err, f"the log does not name the bound address {d.target}: {err}"
    assert out.strip() == "", f"stdout after 'listening on' should be empty, got {out!r}"


def test_a_host_name_that_starts_with_127_is_not_loopback(start_daemon):
    d = start_daemon(args=["--listen", "127.0.0.1.example.invalid:0"], expect_fail=True)
    rc, out, err = exit_of(d)
    assert rc == 2 and "a non-loopback address needs TLS" in err, (rc, err)
    # The whole 127/8 block and IPv4-mapped loopback are still local.
    ok = start_daemon(args=["--listen", "127.0.0.2:0"])
    assert ok.target


# Flag and config errors exit 2 with a line naming the flag or key, the value and why; --help and
# --version exit 0 (docs/SERVICE.md, "Command line"; issue 15, item 5). Before the fix CLI11's own
# codes came out: 109 for an unknown flag, 105 for a --config that does not exist or a value out of
# range, and qtm-probe --body "" aborted (134).
BAD_COMMAND_LINES = [
    ("shoulderd", ["--no-such-flag"], ["--no-such-flag", "not expected"]),
    ("shoulderd", ["--config", "/nonexistent/rig.yaml"], ["--config", "/nonexistent/rig.yaml", "does not exist"]),
    ("shoulderd", ["--loop-cpu", "5000"], ["--loop-cpu", "5000", "not in range"]),
    ("shoulderd", ["--time-scale", "fast"], ["--time-scale", "fast"]),
    ("shoulderd", ["--timing-profile", "lax"], ["--timing-profile", "lax"]),
    ("qtm-sim", ["--no-such-flag"], ["--no-such-flag", "not expected"]),
    ("qtm-sim", ["--max-version", "99"], ["--max-version", "99", "not in range"]),
    ("qtm-probe", ["--no-such-flag"], ["--no-such-flag", "not expected"]),
    ("qtm-probe", ["--rate-Hz", "0"], ["--rate-Hz", "'0' must be a finite number in [1, 1000]"]),
    # An outside test of issue 15: a port over 65535 was wrapped (99999 served on 34463), and NaN
    # passed every range check (CLI::Range compares, and every comparison with NaN is false).
    ("shoulderd", ["--listen", "127.0.0.1:99999"], ["--listen", "127.0.0.1:99999", "[0, 65535]"]),
    ("shoulderd", ["--listen", "127.0.0.1:65536"], ["--listen", "127.0.0.1:65536", "[0, 65535]"]),
    ("qtm-sim", ["--radius-mm", "nan"], ["--radius-mm", "'nan' must be a finite number in [0, 1000]"]),
    ("qtm-sim", ["--period-s", "inf"], ["--period-s", "'inf' must be a finite number in [0.01, 3600]"]),
    ("qtm-sim", ["--close-after-s", "-1"], ["--close-after-s", "'-1' must be a finite number"]),
    ("qtm-sim", ["--body", ""], ["--body", "must not be empty"]),
    ("qtm-probe", ["--l-m-mm", "nan"], ["--l-m-mm", "'nan' must be a finite number in [10, 1000]"]),
    ("qtm-probe", ["--seconds", "nan"], ["--seconds", "'nan' must be a finite number"]),
    ("qtm-probe", ["--port", "1", "--body", ""], ["mocap.body", '""', "must name"]),
    ("shoulderctl", ["--no-such-flag", "status"], ["--no-such-flag"]),
]


def _program(request, name):
    return str(pathlib.Path(request.config.getoption("--shoulderd")).parent / name)


@pytest.mark.parametrize("program,args,named", BAD_COMMAND_LINES,
                         ids=[" ".join([p, *a]) for p, a, _ in BAD_COMMAND_LINES])
def test_a_bad_command_line_exits_2_naming_the_flag_and_value(request, program, args, named):
    p = subprocess.run([_program(request, program), *args], capture_output=True, text=True, timeout=30)
    assert p.returncode == 2, (program, args, p.returncode, p.stderr)
    for word in named:
        assert word in p.stderr, f"{program} {args}: {word!r} not in {p.stderr!r}"


def test_a_bad_config_value_exits_2_naming_the_key(start_daemon, tmp_path):
    cfg = tmp_path / "rig.yaml"
    cfg.write_text("service: {motion_limits: {max_points: 2.5}}\n")
    rc, out, err = exit_of(start_daemon(args=["--config", str(cfg)], expect_fail=True))
    assert rc == 2 and "service.motion_limits.max_points = 2.5" in err and "whole number" in err, (rc, err)


@pytest.mark.parametrize("program", ["shoulderd", "shoulderctl", "qtm-sim", "qtm-probe"])
def test_help_and_version_exit_0(request, program):
    v = subprocess.run([_program(request, program), "--version"], capture_output=True, text=True, timeout=30)
    assert v.returncode == 0 and re.fullmatch(rf"{program} \d+\.\d+\.\d+\S*\n", v.stdout), (v.returncode, v.stdout, v.stderr)
    h = subprocess.run([_program(request, program), "--help"], capture_output=True, text=True, timeout=30)
    assert h.returncode == 0 and "--version" in h.stdout, (h.returncode, h.stdout, h.stderr)


def test_getinfo_reports_the_version_that_version_prints(request, start_daemon, stubs):
    pb, rpc = stubs
    version = subprocess.run([request.config.getoption("--shoulderd"), "--version"], capture_output=True, text=True,
                             timeout=30).stdout.split()[1]
    d = start_daemon()
    info = rpc.ShoulderStub(grpc.insecure_channel(d.target)).GetInfo(pb.GetInfoRequest(), timeout=10)
    assert info.software_version == version, (info.software_version, version)
    rc = d.stop()
    assert rc == 0 and f"shoulderd {version}" in d.proc.stderr.read()  # the first line of the journal
