"""A scripted stand-in for shoulderd, for the CLI paths a real server reaches only by a race: a
ReleaseLease refused while the heartbeats still pass (a steal between the last beat and the
release) after each command that holds the lease, a fault that latches between Cancel and the end of the ramp, a loop that is not 200 Hz
with an exact, known gap in the state stream. Each test sets the few answers it needs; every
other RPC answers UNIMPLEMENTED, so a CLI that calls something unexpected fails loudly."""
from concurrent import futures
import threading

import grpc

from hasel.shoulder.v1 import shoulder_pb2 as pb, shoulder_pb2_grpc as pb_grpc


class FakeShoulder(pb_grpc.ShoulderServicer):
    def __init__(self):
        self.mu = threading.Lock()
        self.state = pb.SUPERVISOR_STATE_DISARMED
        self.latched_fault = "none"
        self.loop_rate_hz = 200.0
        self.watch_sequences = []       # when set, StreamState streams these sequences, then ends
        self.release_error = None       # (grpc.StatusCode, details) for ReleaseLease
        self.state_after = {}           # RPC name -> the state it leaves the rig in
        self.calls = []                 # names of the RPCs received, in order
        self.tick = 0                   # the state stream's sequence: one tick further each call

    def _did(self, name):
        with self.mu:
            self.calls.append(name)
            if name in self.state_after:
                self.state, self.latched_fault = self.state_after[name]
            return pb.CommandResponse(state=self.state)

    def _rig_state(self, sequence=1):
        with self.mu:
            return pb.RigState(sequence=sequence, t_s=sequence / self.loop_rate_hz, state=self.state,
                               latched_fault=self.latched_fault, commanded_kV=[0.0] * 4, sensing_V=[0.0] * 4)

    def GetInfo(self, request, context):
        self._did("GetInfo")
        return pb.RigInfo(api_version="hasel.shoulder.v1", loop_rate_Hz=self.loop_rate_hz)

    def StreamState(self, request, context):
        if self.watch_sequences:
            for s in self.watch_sequences:
                yield self._rig_state(s)
            return
        with self.mu:
            self.tick += 1
            tick = self.tick
        yield self._rig_state(tick)

    def AcquireLease(self, request, context):
        self._did("AcquireLease")
        return pb.Lease(lease_id="fake-lease", deadman_s=0.5)

    def Heartbeat(self, request, context):
        return pb.Lease(lease_id="fake-lease", deadman_s=0.5)

    def ReleaseLease(self, request, context):
        self._did("ReleaseLease")
        if self.release_error is not None:
            context.abort(*self.release_error)
        return pb.ReleaseLeaseResponse()

    def Arm(self, request, context):
        return self._did("Arm")

    def Disarm(self, request, context):
        return self._did("Disarm")

    def Cancel(self, request, context):
        return self._did("Cancel")

    def ResetFault(self, request, context):
        return self._did("ResetFault")

    def InjectFault(self, request, context):
        return self._did("InjectFault")

    def Configure(self, request, context):
        self._did("Configure")
        return pb.ConfigureResponse(feedback=pb.FEEDBACK_MOCAP, controller=pb.CONTROLLER_FF_PI)

    def RunTrajectory(self, request, context):
        r = self._did("RunTrajectory")
        r.run_id, r.duration_s = "fake-run", 1.0
        return r

    def ListRuns(self, request, context):
        self._did("ListRuns")
        return pb.ListRunsResponse(runs=[pb.RunSummary(run_id="fake-run", status="completed")])

    def Calibrate(self, request, context):
        self._did("Calibrate")
        yield pb.CalibrationProgress(phase="loaded", fraction=1.0)


class FakeServer:
    """FakeShoulder on a free loopback port; .target is what --target takes."""

    def __init__(self):
        self.shoulder = FakeShoulder()
        self.server = grpc.server(futures.ThreadPoolExecutor(max_workers=8))
        pb_grpc.add_ShoulderServicer_to_server(self.shoulder, self.server)
        port = self.server.add_insecure_port("127.0.0.1:0")
        self.target = f"127.0.0.1:{port}"
        self.server.start()

    def stop(self):
        self.server.stop(None)
