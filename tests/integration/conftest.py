"""Fixtures: a real shoulderd on a free loopback port (simulated rig, time-scaled)."""
import os
import pathlib
import signal
import subprocess
import sys
import time

import pytest


def pytest_addoption(parser):
    parser.addoption("--shoulderd", required=True, help="path to build/bin/shoulderd")


class Daemon:
    def __init__(self, binary, runs_dir, time_scale=20.0):
        self.proc = subprocess.Popen(
            [binary, "--listen", "127.0.0.1:0", "--time-scale", str(time_scale), "--runs-dir", str(runs_dir)],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        deadline = time.time() + 60
        self.target = None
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
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        return self.proc.wait(timeout=timeout)


@pytest.fixture
def daemon(request, tmp_path):
    d = Daemon(request.config.getoption("--shoulderd"), tmp_path / "runs")
    yield d
    if d.proc.poll() is None:
        d.proc.kill()
        d.proc.wait()


@pytest.fixture
def stubs():
    from hasel.shoulder.v1 import shoulder_pb2, shoulder_pb2_grpc
    return shoulder_pb2, shoulder_pb2_grpc
