"""shoulderctl, the real binary against a real shoulderd: outputs, --json, exit codes (docs/CLI.md),
tokens, and Ctrl-C during `run --wait` (cancels the run, disarms, releases the lease). The few
paths a real server reaches only by a race (a refused lease release, a fault during the ramp of
`cancel`, a stream with a known gap on a loop that is not 200 Hz) run against fake_shoulderd."""
import json
import os
import pathlib
import re
import signal
import subprocess
import time

import grpc
import pytest

from fake_shoulderd import FakeServer, pb
from test_security import TOKENS, pki, server_args, tokens_file  # noqa: F401 (fixtures)


@pytest.fixture
def ctl(request):
    binary = str(pathlib.Path(request.config.getoption("--shoulderd")).parent / "shoulderctl")

    def run(daemon, *args, env=None, timeout=120):
        e = dict(os.environ)
        e.pop("HASEL_SHOULDER_TOKEN", None)
        e.update(env or {})
        return subprocess.run([binary, "--target", daemon.target, *args], capture_output=True, text=True, timeout=timeout, env=e)
    run.binary = binary
    return run


@pytest.fixture
def fake():
    s = FakeServer()
    yield s
    s.stop()


def wait_until(what, predicate, timeout_s=30.0):
    """A bounded wait on a condition; the failure says what never happened."""
    t0 = time.time()
    while time.time() - t0 < timeout_s:
        v = predicate()
        if v:
            return v
        time.sleep(0.02)
    raise AssertionError(f"after {timeout_s} s: {what}")


def status(daemon, ctl):
    return json.loads(ctl(daemon, "--json", "status").stdout)


def test_info_status_and_json(daemon, ctl):
    r = ctl(daemon, "info")
    assert r.returncode == 0 and "hasel.shoulder.v1" in r.stdout and "theta2" in r.stdout
    assert "timing: profile standard" in r.stdout and "periods missed" in r.stdout, r.stdout
    # The backend's devices, what paces the loop and whether the estimator was fitted on this rig
    # (GetInfo had them; the text view left them out).
    assert "device " in r.stdout and "pacing: the host clock" in r.stdout and "fitted on this rig" in r.stdout, r.stdout
    assert "teleop: jerk 50000 mm/s^3, hold after 0.25 s" in r.stdout, r.stdout
    j = json.loads(ctl(daemon, "--json", "info").stdout)
    assert j["loop_rate_Hz"] == 200.0 and len(j["channels"]) == 4
    assert j["teleop"] == {"hold_after_s": 0.25, "max_jerk_mm_per_s3": 50000.0}, j.get("teleop")
    r = ctl(daemon, "status")
    assert r.returncode == 0 and r.stdout.startswith("disarmed")
    j = json.loads(ctl(daemon, "--json", "status").stdout)
    assert j["state"] == "disarmed" and [j[f"commanded_{c}_kV"] for c in ("phi1", "phi2", "theta1", "theta2")] == [0.0] * 4
    r = ctl(daemon, "watch", "--count", "3")
    assert r.returncode == 0 and r.stdout.count("reference") == 3 and "kV" in r.stdout


def test_run_wait_reports_rmse_and_recording_then_runs_and_download(daemon, ctl, tmp_path):
    r = ctl(daemon, "run", "circle", "--period-s", "10", "--radius-mm", "10", "--wait")
    assert r.returncode == 0, r.stderr
    assert "completed: RMSE" in r.stdout and "/state.csv" in r.stdout
    runs = json.loads(ctl(daemon, "--json", "runs", "list").stdout)["runs"]
    assert len(runs) == 1 and runs[0]["status"] == "completed" and 0 < runs[0]["rmse_mm"] < 1.5
    (tmp_path / "out").mkdir()
    out = tmp_path / "out" / "s.csv"
    out.write_text("an older download\n")
    out.chmod(0o640)
    r = ctl(daemon, "runs", "download", runs[0]["run_id"], "--out", str(out))
    assert r.returncode == 0 and out.read_bytes() == (daemon.runs_dir / runs[0]["run_id"] / "state.csv").read_bytes()
    assert os.listdir(tmp_path / "out") == ["s.csv"]  # the temporary was renamed, not left beside it
    assert out.stat().st_mode & 0o777 == 0o640  # replaced, with the permissions it had
    # After the run the rig is disarmed and the lease is free: nothing was left energized.
    j = json.loads(ctl(daemon, "--json", "status").stdout)
    assert j["state"] in ("stopping", "disarmed")
    assert json.loads(ctl(daemon, "--json", "info").stdout)["lease_holder"] == ""


def test_waypoints_from_csv_and_bad_csv(daemon, ctl, tmp_path):
    good = tmp_path / "w.csv"
    good.write_text("t_s,phi_rad,theta_rad\n0,0,0\n2,0.1,-0.1\n4,0,0\n")
    r = ctl(daemon, "--json", "run", "waypoints", "--file", str(good))
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["status"] == "completed"
    bad = tmp_path / "b.csv"
    bad.write_text("t_s,phi_rad,theta_rad\n0,0,0\n1,zero,0\n")
    r = ctl(daemon, "run", "waypoints", "--file", str(bad))
    assert r.returncode == 2 and "b.csv:3" in r.stderr and "not a number" in r.stderr
    # strtod took these (issue 11): NaN, infinity, hexadecimal, trailing garbage. Each is refused
    # naming the file, the row and the column; nothing runs.
    for i, cell in enumerate(["nan", "inf", "0x10", "0.1abc", ""]):
        bad = tmp_path / f"b{i}.csv"
        bad.write_text(f"t_s,phi_rad,theta_rad\n0,0,0\n1,{cell},0\n")
        r = ctl(daemon, "run", "waypoints", "--file", str(bad))
        assert r.returncode == 2 and f"b{i}.csv:3: phi_rad = '{cell}'" in r.stderr and "not a number" in r.stderr, (cell, r.stderr)


def test_errors_are_one_line_with_the_code_and_documented_exit_codes(daemon, ctl):
    r = ctl(daemon, "run", "circle", "--period-s", "-1", "--radius-mm", "10")
    assert r.returncode == 6 and r.stderr.strip().count("\n") == 0
    assert "INVALID_ARGUMENT" in r.stderr and "circle.period_s" in r.stderr
    assert json.loads(ctl(daemon, "--json", "status").stdout)["state"] == "disarmed"  # never armed
    r = ctl(daemon, "reset", "--reason", "nothing to reset")
    assert r.returncode == 5 and "FAILED_PRECONDITION" in r.stderr
    r = ctl(daemon, "run", "spiral")
    assert r.returncode == 2
    r = subprocess.run([ctl.binary, "--target", "127.0.0.1:1", "--timeout", "2", "info"], capture_output=True, text=True)
    assert r.returncode == 3 and "UNAVAILABLE" in r.stderr


def test_arm_ends_when_the_rig_leaves_armed_and_says_why(daemon, ctl):
    # Regression: `arm --for` held the lease on through a latched fault or an e-stop for the rest
    # of --for (up to a week), keeping anyone from resetting the rig, and its exit said nothing.
    p = subprocess.Popen([ctl.binary, "--target", daemon.target, "arm", "--for", "600"], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    try:
        wait_until("arm never reported armed", lambda: status(daemon, ctl)["state"] == "armed", 60)
        assert ctl(daemon, "estop", "--reason", "arm must notice").returncode == 0
        out, err = p.communicate(timeout=30)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 1, (p.returncode, out, err)
    assert "the rig left armed: estopped" in err and "releasing the lease" in err, err
    info = json.loads(ctl(daemon, "--json", "info").stdout)
    assert not info.get("lease_holder"), f"arm kept the lease: {info.get('lease_holder')}"
    assert ctl(daemon, "reset", "--reason", "after the arm test").returncode == 0


def test_estop_reset_faults_config_stream_and_inject(daemon, ctl, tmp_path):
    r = ctl(daemon, "arm", "--for", "0.2")
    assert r.returncode == 0 and "armed" in r.stdout
    r = ctl(daemon, "estop", "--reason", "cli test")
    assert r.returncode == 0 and r.stdout.startswith("estopped")
    time.sleep(0.1)
    assert ctl(daemon, "reset", "--reason", "cli test done").returncode == 0
    j = json.loads(ctl(daemon, "--json", "faults", "--max", "50").stdout)
    assert any(e.get("to") == "estopped" for e in j["entries"])
    r = ctl(daemon, "config", "set", "--feedback", "mocap", "--kp", "0.9")
    assert r.returncode == 0 and "mocap" in r.stdout
    j = json.loads(ctl(daemon, "--json", "config", "get").stdout)
    assert j["feedback"] == "mocap" and j["ff_pi"]["kp_kV_per_mm"] == 0.9 and len(j["paper"]) == 4
    r = ctl(daemon, "config", "set", "--feedback", "telepathy")
    assert r.returncode == 2
    out = tmp_path / "stream.csv"
    r = ctl(daemon, "stream", "--csv", str(out), "--duration", "1", "--rate", "50")
    rows = out.read_text().strip().split("\n")
    assert r.returncode == 0 and rows[0].startswith("sequence,t_s,state") and 49 <= len(rows) - 1 <= 51
    r = ctl(daemon, "inject", "--script", "tick 5 - mocap_loss")
    assert r.returncode == 6 and "t SECONDS" in r.stderr


def test_tokens(start_daemon, ctl, pki, tokens_file):  # noqa: F811
    d = start_daemon(args=server_args("plaintext", pki, tokens_file))
    r = ctl(d, "info")
    assert r.returncode == 4 and "UNAUTHENTICATED" in r.stderr
    assert ctl(d, "--token", TOKENS["observer"], "info").returncode == 0
    r = ctl(d, "--token", TOKENS["observer"], "run", "hold", "--duration-s", "1")
    assert r.returncode == 4 and "PERMISSION_DENIED" in r.stderr
    r = ctl(d, "status", env={"HASEL_SHOULDER_TOKEN": TOKENS["operator"]})
    assert r.returncode == 0


def test_tls(start_daemon, ctl, pki, tokens_file):  # noqa: F811
    d = start_daemon(args=server_args("mtls", pki, tokens_file))
    base = ["--tls-ca", str(pki / "ca.pem"), "--token", TOKENS["observer"]]
    r = ctl(d, *base, "--tls-cert", str(pki / "client.pem"), "--tls-key", str(pki / "client.key"), "status")
    assert r.returncode == 0, r.stderr
    r = ctl(d, *base, "--timeout", "3", "status")  # no client certificate
    assert r.returncode == 3


def test_ctrl_c_during_run_wait_cancels_disarms_and_releases(daemon, ctl):
    p = subprocess.Popen([ctl.binary, "--target", daemon.target, "run", "lemniscate", "--wait"], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    line = p.stdout.readline()
    assert line.startswith("running lemniscate"), line + p.stderr.read()
    time.sleep(0.3)
    p.send_signal(signal.SIGINT)
    rc = p.wait(timeout=30)
    out, err = p.stdout.read(), p.stderr.read()
    # On stderr (issue 15, an outside test): with --json, stdout must stay one JSON document or none.
    assert rc == 130 and "interrupted" in err and "interrupted" not in out, (rc, out, err)
    t0 = time.time()
    while time.time() - t0 < 10:
        j = json.loads(ctl(daemon, "--json", "status").stdout)
        if j["state"] == "disarmed":
            break
        time.sleep(0.05)
    assert j["state"] == "disarmed" and [j[f"commanded_{c}_kV"] for c in ("phi1", "phi2", "theta1", "theta2")] == [0.0] * 4
    assert json.loads(ctl(daemon, "--json", "info").stdout)["lease_holder"] == ""
    runs = json.loads(ctl(daemon, "--json", "runs", "list").stdout)["runs"]
    assert runs[-1]["status"] == "cancelled"


def test_calibrate_shows_progress_and_loads(daemon, ctl):
    r = ctl(daemon, "calibrate", "--duration-s", "20")
    assert r.returncode == 0, r.stderr
    assert "moving" in r.stdout and "loaded: held-out RMSE" in r.stdout
    assert "shoulderd Calibrate" in json.loads(ctl(daemon, "--json", "info").stdout)["estimator_provenance"]


# ---- regression tests for the review of the split CLI ---------------------------------------------

def test_failed_download_or_stream_keeps_the_file_the_user_had(daemon, ctl, tmp_path):
    # Both truncated FILE before the RPC (and download deleted it on failure): a typo in the run
    # id, or a server that is down, destroyed data the user already had.
    d = tmp_path / "out"
    d.mkdir()
    mine = d / "mine.csv"
    mine.write_text("recorded yesterday\n")
    r = ctl(daemon, "runs", "download", "no-such-run", "--out", str(mine))
    assert r.returncode == 6 and "NOT_FOUND" in r.stderr, r.stderr
    assert mine.read_text() == "recorded yesterday\n", "a failed download destroyed the file"
    nowhere = [ctl.binary, "--target", "127.0.0.1:1", "--timeout", "2"]
    r = subprocess.run([*nowhere, "runs", "download", "x", "--out", str(mine)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 3 and "UNAVAILABLE" in r.stderr, r.stderr
    assert mine.read_text() == "recorded yesterday\n", "a download from no server destroyed the file"
    r = subprocess.run([*nowhere, "stream", "--csv", str(mine), "--duration", "1"], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 3 and "UNAVAILABLE" in r.stderr, (r.returncode, r.stdout, r.stderr)
    assert mine.read_text() == "recorded yesterday\n", "a stream from no server destroyed the file"
    assert os.listdir(d) == ["mine.csv"], os.listdir(d)  # no temporary left behind


def test_ctrl_c_during_stream_keeps_the_rows_recorded(daemon, ctl, tmp_path):
    d = tmp_path / "out"
    d.mkdir()
    out = d / "live.csv"
    out.write_text("an older recording\n")
    p = subprocess.Popen([ctl.binary, "--target", daemon.target, "stream", "--csv", str(out), "--duration", "3600",
                          "--rate", "0"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        # Rows have reached the disk (where they go meanwhile is the CLI's business: docs/CLI.md).
        wait_until("stream wrote no rows to disk", lambda: any(f.stat().st_size > 4096 for f in d.iterdir()))
        p.send_signal(signal.SIGINT)
        rc = p.wait(timeout=30)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    rows = out.read_text().strip().split("\n")
    assert rc == 130, (rc, p.stderr.read())
    assert rows[0].startswith("sequence,t_s,state") and len(rows) > 10, rows[:3]
    seqs = [int(row.split(",")[0]) for row in rows[1:]]
    assert seqs == sorted(seqs), "rows out of order"
    assert os.listdir(d) == ["live.csv"], os.listdir(d)


def test_timeout_must_be_finite_positive_and_bounded(daemon, ctl):
    # nan went through an undefined float->long cast; a negative value set a deadline in the past;
    # each was an RPC error (exit 3) or, for a huge value, no error at all.
    for value, reason in [("nan", "is not finite"), ("inf", "is not finite"), ("-1", "must be > 0"),
                          ("0", "must be > 0"), ("1e9", "must be at most 3600"), ("soon", "is not a number")]:
        r = ctl(daemon, "--timeout", value, "status")
        assert r.returncode == 2, (value, r.returncode, r.stdout, r.stderr)
        assert f"--timeout: '{value}' {reason}" in r.stderr, (value, r.stderr)
    assert ctl(daemon, "--timeout", "0.5", "status").returncode == 0


def test_config_set_refuses_a_gain_that_is_not_a_number_a_double_holds(daemon, ctl):
    # Regression (an outside test): `--kd ''` and `--kd 1e-400` were sent as kd 0 and accepted.
    before = ctl(daemon, "--json", "config", "get")
    for flag, value, reason in [("--kd", "", "is not a number"), ("--kd", "1e-400", "is not a number"),
                                ("--kp", "1e400", "is not a number"), ("--ki", "nan", "is not finite"),
                                ("--lookahead", "soon", "is not a number")]:
        r = ctl(daemon, "config", "set", flag, value)
        assert r.returncode == 2, (flag, value, r.returncode, r.stdout, r.stderr)
        assert f"{flag}: '{value}' {reason}" in r.stderr, (flag, value, r.stderr)
    assert ctl(daemon, "--json", "config", "get").stdout == before.stdout


def test_run_refuses_a_shape_number_that_is_not_a_number_a_double_holds(daemon, ctl):
    # Regression (an outside test): `--duration-s 1e-400` was sent as 0 (the server then named 0,
    # not the value sent) and `--duration-s 0x10` ran a 16 s hold.
    for args, flag, value in [(["hold", "--duration-s", "0x10"], "--duration-s", "0x10"),
                              (["hold", "--duration-s", "1e-400"], "--duration-s", "1e-400"),
                              (["circle", "--period-s", "10", "--radius-mm", ""], "--radius-mm", ""),
                              (["goto", "--phi-rad", "1,5", "--duration-s", "2"], "--phi-rad", "1,5")]:
        r = ctl(daemon, "run", *args)
        assert r.returncode == 2, (args, r.returncode, r.stdout, r.stderr)
        assert f"{flag}: '{value}' is not a number" in r.stderr, (args, r.stderr)
    assert ctl(daemon, "runs", "list").stdout.count("\n") <= 1  # nothing ran


SEEDED_LOG = [
    # What a reader may meet in an older or hand-edited safety log: keys missing, null where a NaN
    # was written (JSON has none), a wrong type, a line that is not an object, one that is not JSON.
    {"kind": "fault", "wall_time_s": 1.0, "code": "sensing_open"},
    {"kind": "fault", "code": "sensing_non_finite", "channel": "theta1", "value": None, "threshold": 0.0,
     "response": "immediate"},
    {"kind": "limits", "channel": "phi1", "old_limit_kV": 5.5, "new_limit_kV": 4.0, "text": "seeded limits"},
    {"kind": "state"},
    {"kind": "reset", "from": "estopped", "to": "disarmed", "text": "seeded reset"},
    {"kind": "refused", "text": "seeded refusal"},
    {"kind": 7, "from": 1, "to": None, "text": ["x"], "code": 3},
    [1, 2, 3],
]


def test_faults_prints_every_kind_and_lines_with_missing_or_odd_keys(start_daemon, ctl, tmp_path):
    runs = tmp_path / "runs"
    runs.mkdir()
    (runs / "safety-log.jsonl").write_text("".join(json.dumps(e) + "\n" for e in SEEDED_LOG) + "{not json\n")
    d = start_daemon(runs_dir=runs)
    # Real entries of every kind the service writes: state changes, an e-stop, a refused command,
    # a reset, and a fault whose value is NaN (written as null).
    assert ctl(d, "arm", "--for", "0.1").returncode == 0
    assert ctl(d, "estop", "--reason", "faults test").returncode == 0
    assert ctl(d, "arm", "--for", "0.1").returncode == 5  # refused: e-stopped
    assert ctl(d, "reset", "--reason", "faults test done").returncode == 0
    r = ctl(d, "inject", "--script", "t 0 theta1 nan")
    assert r.returncode == 0, r.stderr
    wait_until("no sensing_non_finite fault latched", lambda: status(d, ctl)["latched_fault"] == "sensing_non_finite")
    # The service writes compact JSON, the seeded lines have spaces: this is the real fault's line.
    wait_until("the fault is not in the safety log",
               lambda: '"code":"sensing_non_finite"' in (runs / "safety-log.jsonl").read_text())
    r = ctl(d, "faults", "--max", "100")
    assert r.returncode == 0, r.stderr
    lines = r.stdout.split("\n")
    kinds = {line.split()[0] for line in lines if line.strip() and not line.startswith("(")}
    assert {"fault", "limits", "state", "reset", "refused"} <= kinds, r.stdout
    assert any(re.match(r"fault +sensing_open +- +value - threshold - \(-\)$", line) for line in lines), r.stdout
    assert any(re.match(r"fault +sensing_non_finite +theta1 +value - threshold 0 \(immediate\)$", line)
               for line in lines), r.stdout
    assert sum("sensing_non_finite" in line and "theta1" in line for line in lines) >= 2, r.stdout  # seeded + real
    assert any("seeded refusal" in line for line in lines) and any("estopped -> disarmed seeded reset" in line
                                                                    for line in lines), r.stdout
    shown, total = map(int, re.fullmatch(r"\((\d+) of (\d+) entries\)", lines[-2]).groups())
    assert shown == total > len(SEEDED_LOG) + 1, lines[-2]  # the seeded ones count, shown or not


def test_disarm_exits_nonzero_when_the_rig_ends_estopped_or_faulted(daemon, ctl):
    assert ctl(daemon, "estop", "--reason", "disarm test").returncode == 0
    r = ctl(daemon, "disarm")
    assert r.returncode == 1 and r.stdout.strip() == "estopped", (r.returncode, r.stdout, r.stderr)
    assert "disarm" in r.stderr and "estopped" in r.stderr, r.stderr
    assert ctl(daemon, "reset", "--reason", "disarm test done").returncode == 0
    assert ctl(daemon, "inject", "--script", "t 0 theta1 nan").returncode == 0
    wait_until("no sensing_non_finite fault latched",
               lambda: status(daemon, ctl)["latched_fault"] == "sensing_non_finite")
    r = ctl(daemon, "disarm")
    assert r.returncode == 1 and r.stdout.strip() == "fault", (r.returncode, r.stdout, r.stderr)
    assert "fault" in r.stderr and "sensing_non_finite" in r.stderr and "theta1" in r.stderr, r.stderr


def test_cancel_exits_nonzero_when_a_fault_latches_during_the_ramp(fake, ctl):
    rig = fake.shoulder
    rig.state = pb.SUPERVISOR_STATE_RUNNING
    rig.state_after = {"Cancel": (pb.SUPERVISOR_STATE_ARMED, "none"),
                       "Disarm": (pb.SUPERVISOR_STATE_FAULT, "sensing_open")}
    r = ctl(fake, "cancel")
    assert rig.calls == ["AcquireLease", "Cancel", "Disarm", "ReleaseLease"], rig.calls
    assert r.returncode == 1 and r.stdout.split() == ["armed", "fault"], (r.returncode, r.stdout, r.stderr)
    assert "cancel" in r.stderr and "sensing_open" in r.stderr, r.stderr


def test_arm_reports_a_refused_lease_release(fake, ctl):
    # ~Lease swallowed the ReleaseLease error: "disarming" and exit 0 though the release failed.
    rig = fake.shoulder
    rig.state_after = {"Arm": (pb.SUPERVISOR_STATE_ARMED, "none")}
    rig.release_error = (grpc.StatusCode.PERMISSION_DENIED, "lease_id: not the current lease")
    r = ctl(fake, "arm", "--for", "0.1")
    assert rig.calls[-1] == "ReleaseLease", rig.calls
    assert r.returncode == 4, (r.returncode, r.stdout, r.stderr)
    assert "ReleaseLease: PERMISSION_DENIED: lease_id: not the current lease" in r.stderr, r.stderr
    rig.release_error = None
    r = ctl(fake, "arm", "--for", "0.1")
    assert r.returncode == 0 and r.stderr == "", (r.returncode, r.stderr)


@pytest.mark.parametrize("rate, sequences, dropped", [
    # A 500 Hz loop at 10 Hz: an update every 50 ticks, one lost (150 -> 250). The 200 Hz guess
    # (one every 20) counted every update after the first as a drop.
    ("10", [50, 100, 150, 250, 300], [0, 0, 0, 1, 1]),
    # --rate 0 is every tick: the 200 Hz guess took it for one a second (200 ticks) and saw no gap.
    ("0", [1, 2, 3, 5, 6], [0, 0, 0, 1, 1]),
    # Two updates lost in one gap are two dropped updates (it counted gaps).
    ("10", [50, 100, 250, 300], [0, 0, 2, 2]),
])
def test_watch_counts_dropped_updates_at_the_servers_loop_rate(fake, ctl, rate, sequences, dropped):
    fake.shoulder.loop_rate_hz = 500.0
    fake.shoulder.watch_sequences = sequences
    r = ctl(fake, "watch", "--rate", rate, "--count", str(len(sequences)))
    assert r.returncode == 0, r.stderr
    assert [int(n) for n in re.findall(r"dropped updates (\d+)", r.stdout)] == dropped, r.stdout


# ---- regression tests for the second review ------------------------------------------------------

@pytest.mark.parametrize("command, option, value, reason", [
    # arm --for nan went through an undefined float->long cast; -1 held until Ctrl-C.
    (["arm"], "--for", "nan", "is not finite (seconds in [0, 604800])"),
    (["arm"], "--for", "inf", "is not finite"),
    (["arm"], "--for", "-1", "must be >= 0 seconds"),
    (["arm"], "--for", "1e300", "must be at most 604800 seconds"),
    (["arm"], "--for", "soon", "is not a number of seconds"),
    # watch --rate nan: the dropped-update count rounded NaN to an integer.
    (["watch", "--count", "1"], "--rate", "nan", "is not finite (Hz in [0, 10000])"),
    (["watch", "--count", "1"], "--rate", "-5", "must be >= 0 Hz"),
    # stream --duration nan never ended (no row's time is >= NaN); -1 and 0 wrote no rows.
    (["stream", "--csv", "{csv}"], "--duration", "nan", "is not finite (seconds in (0, 604800])"),
    (["stream", "--csv", "{csv}"], "--duration", "0", "must be > 0 seconds"),
    (["stream", "--csv", "{csv}"], "--duration", "-1", "must be > 0 seconds"),
    (["stream", "--csv", "{csv}", "--duration", "1"], "--rate", "inf", "is not finite (Hz in [0, 10000])"),
])
def test_float_options_must_be_finite_and_in_range(fake, ctl, tmp_path, command, option, value, reason):
    csv = tmp_path / "s.csv"
    args = [a.replace("{csv}", str(csv)) for a in command]
    r = ctl(fake, *args, option, value, timeout=30)
    assert r.returncode == 2, (r.returncode, r.stdout, r.stderr)
    assert f"{option}: '{value}' {reason}" in r.stderr, r.stderr
    assert fake.shoulder.calls == [], fake.shoulder.calls  # refused before anything was sent
    assert not csv.exists() and list(tmp_path.iterdir()) == [], list(tmp_path.iterdir())


def test_float_options_in_range_are_taken(fake, ctl, tmp_path):
    rig = fake.shoulder
    rig.state_after = {"Arm": (pb.SUPERVISOR_STATE_ARMED, "none")}
    r = ctl(fake, "arm", "--for", "0.1", timeout=60)
    assert r.returncode == 0, (r.returncode, r.stderr)
    assert ctl(fake, "watch", "--rate", "+2.5", "--count", "1", timeout=60).returncode == 0
    out = tmp_path / "s.csv"
    r = ctl(fake, "stream", "--csv", str(out), "--duration", "1e-9", "--rate", "0", timeout=60)
    assert r.returncode == 0 and out.read_text().startswith("sequence,"), (r.returncode, r.stderr)


@pytest.mark.parametrize("command, calls", [
    # ~Lease swallowed the refused ReleaseLease: each of these printed its result and exited 0.
    # All end in Lease::release(), the path arm takes (test_arm_reports_a_refused_lease_release).
    (["disarm"], ["AcquireLease", "Disarm", "ReleaseLease"]),
    (["cancel"], ["AcquireLease", "Cancel", "Disarm", "ReleaseLease"]),
    (["reset", "--reason", "release test"], ["AcquireLease", "ResetFault", "ReleaseLease"]),
    (["inject", "--script", "t 0 theta1 open"], ["AcquireLease", "InjectFault", "ReleaseLease"]),
    (["config", "set", "--kp", "0.5"], ["GetInfo", "AcquireLease", "Configure", "ReleaseLease"]),
    (["run", "hold", "--duration-s", "1"], ["AcquireLease", "RunTrajectory", "ListRuns", "ReleaseLease"]),
    (["calibrate", "--duration-s", "20"], ["AcquireLease", "Arm", "Calibrate", "ReleaseLease"]),
])
def test_lease_commands_report_a_refused_lease_release(fake, ctl, command, calls):
    rig = fake.shoulder
    if command == ["cancel"]:
        rig.state = pb.SUPERVISOR_STATE_RUNNING
        rig.state_after = {"Cancel": (pb.SUPERVISOR_STATE_ARMED, "none")}
    rig.state_after.update({"Arm": (pb.SUPERVISOR_STATE_ARMED, "none"),
                            "Disarm": (pb.SUPERVISOR_STATE_DISARMED, "none")})
    rig.release_error = (grpc.StatusCode.PERMISSION_DENIED, "lease_id: not the current lease")
    r = ctl(fake, *command, timeout=60)
    assert rig.calls == calls, rig.calls
    assert r.returncode == 4, (r.returncode, r.stdout, r.stderr)
    assert "ReleaseLease: PERMISSION_DENIED: lease_id: not the current lease" in r.stderr, r.stderr
    rig.release_error = None
    rig.calls = []
    if command == ["cancel"]:
        rig.state = pb.SUPERVISOR_STATE_RUNNING
    elif command[0] == "calibrate":
        rig.state = pb.SUPERVISOR_STATE_DISARMED
    r = ctl(fake, *command, timeout=60)
    assert rig.calls == calls and r.returncode == 0 and r.stderr == "", (rig.calls, r.returncode, r.stderr)


def test_faults_json_skips_a_torn_line(start_daemon, ctl, tmp_path):
    # A kill while writing leaves a torn last line; --json printed it as <discarded>, so the whole
    # output was not JSON.
    runs = tmp_path / "runs"
    runs.mkdir()
    seeded = [{"kind": "refused", "text": "before the kill"}, [1, 2, 3]]
    (runs / "safety-log.jsonl").write_text("".join(json.dumps(e) + "\n" for e in seeded) + '{"kind": "fau\n')
    d = start_daemon(runs_dir=runs)
    assert ctl(d, "estop", "--reason", "after the restart").returncode == 0
    wait_until("the e-stop is not in the safety log", lambda: '"to":"estopped"' in (runs / "safety-log.jsonl").read_text())
    r = ctl(d, "--json", "faults", "--max", "100")
    assert r.returncode == 0, r.stderr
    j = json.loads(r.stdout)  # the whole of stdout, one JSON document
    assert j["entries"][:2] == seeded, j["entries"]
    assert any(isinstance(e, dict) and e.get("to") == "estopped" for e in j["entries"]), j["entries"]
    assert len(j["entries"]) == j["total_entries"] - 1, j  # all but the torn line
    assert "skipped 1 safety-log line that is not JSON" in r.stderr, r.stderr


def test_jog_steps_the_arm_from_the_keys_and_quitting_holds_then_disarms(start_daemon, ctl):
    import math
    import hasel_shoulder as hs
    d = start_daemon(time_scale=1.0)
    p = subprocess.Popen([ctl.binary, "--target", d.target, "jog", "--step-deg", "5"], stdin=subprocess.PIPE,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        assert p.stdout.readline().decode().startswith("jogging"), p.stderr.read()
        with hs.Shoulder(d.target) as sh:
            wait_until("the jog session running", lambda: sh.state().state == "running", 10)
            p.stdin.write(b"\x1b[D\x1b[D\x1b[D\x1b[A")  # left x3: theta +15 deg; up: phi +5 deg
            p.stdin.flush()
            want = (-100 * math.sin(math.radians(15)), 100 * math.sin(math.radians(5)) * math.cos(math.radians(15)),
                    -100 * math.cos(math.radians(5)) * math.cos(math.radians(15)))
            far = lambda: math.dist(sh.state().mocap_mm, want)  # noqa: E731
            wait_until(f"the arm within 1.5 mm of {want} (it is {far():.2f} mm off)", lambda: far() < 1.5, 10)
            p.stdin.write(b"q")
            p.stdin.close()
            assert p.wait(20) == 0, p.stderr.read()
            out = p.stdout.read().decode()
            assert re.search(r"jog ended: run \S+, \d+ setpoints \(0 refused\)", out), out
            runs = sh.runs()
            assert runs[-1].status == "cancelled", runs  # q: the arm stopped and held, then the lease went
            wait_until("the rig disarmed after jog", lambda: sh.state().state == "disarmed", 10)
    finally:
        p.kill()


def test_jog_refuses_a_step_out_of_range_naming_the_option(start_daemon, ctl):
    d = start_daemon(time_scale=5.0)
    r = ctl(d, "jog", "--step-deg", "20")
    assert r.returncode == 2 and "--step-deg" in r.stderr and "20" in r.stderr, r.stderr


def test_jog_in_a_real_terminal_reads_arrow_keys_unechoed_and_restores_the_terminal(start_daemon, ctl):
    """The same through a pseudo-terminal: the character mode (no echo, no line buffering) and
    the terminal's settings put back when jog ends."""
    import math
    import pty
    import termios
    import hasel_shoulder as hs
    d = start_daemon(time_scale=1.0)
    master, slave = pty.openpty()
    before = termios.tcgetattr(slave)
    p = subprocess.Popen([ctl.binary, "--target", d.target, "jog", "--step-deg", "10"], stdin=slave,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        assert p.stdout.readline().decode().startswith("jogging"), p.stderr.read()
        with hs.Shoulder(d.target) as sh:
            wait_until("the jog session running", lambda: sh.state().state == "running", 10)
            wait_until("jog's character mode", lambda: not termios.tcgetattr(slave)[3] & termios.ICANON, 5)
            os.write(master, b"\x1b[B")  # down: phi -10 deg, at once (no Enter)
            want = (0.0, -100 * math.sin(math.radians(10)), -100 * math.cos(math.radians(10)))
            far = lambda: math.dist(sh.state().mocap_mm, want)  # noqa: E731
            wait_until(f"the arm within 1.5 mm of {want} (it is {far():.2f} mm off)", lambda: far() < 1.5, 10)
            os.write(master, b"q")
            assert p.wait(20) == 0, p.stderr.read()
        after = termios.tcgetattr(slave)
        assert after[3] == before[3], "jog left the terminal's local modes changed (echo, canonical)"
        os.set_blocking(master, False)
        try:
            echoed = os.read(master, 4096)
        except BlockingIOError:
            echoed = b""
        assert b"q" not in echoed and b"[B" not in echoed, f"the keys were echoed: {echoed!r}"
    finally:
        p.kill()
        os.close(master)
        os.close(slave)


def test_jog_ended_by_another_clients_estop_exits_1_saying_why(start_daemon, ctl):
    """Regression (an outside test): it exited 5, as for a refused command; CLI.md gives 1 for a
    run that ended other than completed."""
    import hasel_shoulder as hs
    d = start_daemon(time_scale=2.0)
    p = subprocess.Popen([ctl.binary, "--target", d.target, "jog"], stdin=subprocess.PIPE,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        assert p.stdout.readline().decode().startswith("jogging"), p.stderr.read()
        with hs.Shoulder(d.target) as sh:
            wait_until("the jog session running", lambda: sh.state().state == "running", 10)
            sh.estop("test: someone else's e-stop")
            assert p.wait(20) == 1, p.stderr.read()
            assert "estopped" in p.stderr.read().decode()
    finally:
        p.kill()


# ---- issue 15 -------------------------------------------------------------------------------------

def test_run_right_after_a_disarm_waits_out_stopping_then_arms_and_runs(start_daemon, ctl, tmp_path):
    # Regression: right after a Ctrl-C'd `run --wait` (which disarms: a ramp down, Stopping), the
    # next `run` failed with "arming needs state disarmed, not stopping". A slow discharge (0.2 kV/s:
    # some 12 s of rig time from a held pose) makes Stopping long enough to start `run` inside it.
    import hasel_shoulder as hs
    cfg = tmp_path / "slow-discharge.yaml"
    cfg.write_text(f"extends: {pathlib.Path(__file__).parents[2] / 'config' / 'sim-rig.yaml'}\n"
                   "safety: {discharge_rate_kV_per_s: 0.2}\n")
    d = start_daemon(time_scale=5, args=["--config", str(cfg)])
    with hs.Shoulder(d.target) as sh:
        with sh.control("leaves it stopping") as c:
            c.arm()
            c.disarm(wait=False)  # Stopping, for seconds; leaving the block releases the lease
        assert sh.state().state == "stopping"
    r = ctl(d, "--json", "run", "circle", "--period-s", "2", "--radius-mm", "5")
    assert r.returncode == 0, (r.returncode, r.stdout, r.stderr)
    assert json.loads(r.stdout)["status"] == "completed"


def test_jog_with_no_input_at_all_ends_like_q_not_like_a_dead_client(start_daemon, ctl):
    # Regression (an outside test of issue 15): `jog < /dev/null` read the end of input before the
    # session's first feedback and closed the stream without Cancel; shoulderd took it for a dead
    # client and latched `deadman`, and the next `run` was refused. It now ends as `q` does.
    import hasel_shoulder as hs
    d = start_daemon()
    r = subprocess.run([ctl.binary, "--target", d.target, "jog"], stdin=subprocess.DEVNULL, capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 0, (r.stdout, r.stderr)
    assert re.search(r"jog ended: run \S+, \d+ setpoints \(0 refused\)", r.stdout), r.stdout
    with hs.Shoulder(d.target) as sh:
        wait_until("the rig disarmed after jog", lambda: sh.state().state == "disarmed", 10)
        assert sh.state().latched_fault == "none"
        assert sh.runs()[-1].status == "cancelled", sh.runs()
