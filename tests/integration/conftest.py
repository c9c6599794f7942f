"""Fixtures: a real shoulderd on a free loopback port (simulated rig, time-scaled), and helpers
shared by the integration tests."""
import pathlib
import signal
import subprocess
import threading
import time

import grpc
import pytest


def pytest_addoption(parser):
    parser.addoption("--shoulderd", required=True, help="path to build/bin/shoulderd")
    parser.addoption("--shoulder-sim", default=None, help="path to build/bin/shoulder-sim")
    parser.addoption("--fake-nidaqmx", default=None,
                     help="path to build/lib/libfake_nidaqmx.so (test_daqmx_backend.py; default: next to shoulderd's bin/)")


class Daemon:
    def __init__(self, binary, runs_dir, time_scale=20.0, args=(), expect_fail=False):
        self.runs_dir = pathlib.Path(runs_dir)
        listen = [] if "--listen" in args else ["--listen", "127.0.0.1:0"]
        self.proc = subprocess.Popen(
            [binary, *listen, "--time-scale", str(time_scale), "--runs-dir", str(runs_dir), *args],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.target = None
        if expect_fail:
            return
        deadline = time.time() + 90
        while time.time() < deadline:
            line = self.proc.stdout.readline()
            if not line:
                raise RuntimeError("shoulderd exited: " + self.proc.stderr.read())
            if line.startswith("listening on "):
                self.target = line.split()[-1]
                break
        if self.target is None:
            raise RuntimeError("shoulderd did not print 'listening on'")

    def stop(self, sig=signal.SIGTERM, timeout=20):
        self.stopped = True
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        return self.proc.wait(timeout=timeout)

    def kill(self):
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()


@pytest.fixture
def start_daemon(request, tmp_path):
    """start_daemon(time_scale=20, args=[...]) -> Daemon; every one is killed at the end."""
    started = []

    def start(time_scale=20.0, args=(), runs_dir=None, expect_fail=False):
        d = Daemon(request.config.getoption("--shoulderd"), runs_dir or tmp_path / f"runs{len(started)}", time_scale,
                   args, expect_fail)
        started.append(d)
        return d

    yield start
    for d in started:
        # A daemon that died on its own (a crash, an abort) says so, with its last words: a test
        # that failed on "Connection reset by peer" otherwise tells nothing of why.
        rc = d.proc.poll()
        if rc is not None and rc != 0 and not getattr(d, "stopped", False):
            tail = d.proc.stderr.read()[-4000:] if d.proc.stderr else ""
            print(f"shoulderd exited by itself with {rc} (a negative value is the signal); the end of its log:\n{tail}")
        d.kill()


@pytest.fixture
def daemon(start_daemon):
    return start_daemon()


@pytest.fixture
def stubs():
    from hasel.shoulder.v1 import shoulder_pb2, shoulder_pb2_grpc
    return shoulder_pb2, shoulder_pb2_grpc


# ---- helpers ----------------------------------------------------------------------------------

class Authed:
    """A stub whose every call carries `authorization: Bearer <token>`."""

    def __init__(self, stub, token):
        self._stub, self._md = stub, (("authorization", "Bearer " + token),) if token else ()

    def __getattr__(self, name):
        f = getattr(self._stub, name)
        return lambda req, **kw: f(req, metadata=self._md, **kw)


def code_of(f):
    try:
        f()
    except grpc.RpcError as e:
        return e.code(), e.details()
    return grpc.StatusCode.OK, ""


def latest(stub, pb):
    return next(iter(stub.StreamState(pb.StreamStateRequest())))


def wait_state(stub, pb, states, timeout_s=15.0):
    t0 = time.time()
    st = latest(stub, pb)
    while time.time() - t0 < timeout_s:
        st = latest(stub, pb)
        if st.state in states:
            return st
        time.sleep(0.01)
    return st


class Heartbeat:
    def __init__(self, stub, pb, lease_id, period_s=0.05):
        self.stop = False
        self.error = None
        self.t = threading.Thread(target=self.run, args=(stub, pb, lease_id, period_s), daemon=True)
        self.t.start()

    def run(self, stub, pb, lease_id, period_s):
        # As the Python client does: a deadline per call and a retry at once on a timeout, so a
        # busy test machine delays a beat but does not lose the lease; a refusal ends it, and is kept.
        while not self.stop:
            try:
                stub.Heartbeat(pb.HeartbeatRequest(lease_id=lease_id), timeout=0.06)
            except grpc.RpcError as e:
                if e.code() in (grpc.StatusCode.DEADLINE_EXCEEDED, grpc.StatusCode.UNAVAILABLE):
                    continue
                self.error = f"{e.code().name}: {e.details()}"
                return
            time.sleep(period_s)


class Holder:
    """Takes the lease and heartbeats until closed."""

    def __init__(self, stub, pb, name="test"):
        self.stub, self.pb = stub, pb
        self.lease = stub.AcquireLease(pb.AcquireLeaseRequest(client_name=name)).lease_id
        self.hb = Heartbeat(stub, pb, self.lease)

    def arm(self):
        self.stub.Arm(self.pb.ArmRequest(lease_id=self.lease))
        st = wait_state(self.stub, self.pb, {self.pb.SUPERVISOR_STATE_ARMED})
        assert st.state == self.pb.SUPERVISOR_STATE_ARMED, \
            f"not armed: state {st.state}, fault '{st.latched_fault}', heartbeat: {self.hb.error or 'ok'}"
        return st

    def close(self):
        self.hb.stop = True
