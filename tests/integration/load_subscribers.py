"""Load for test_load: N full-rate state subscribers on threads of their own process, plus one that
subscribes and never reads. Prints one line per subscriber count when asked to stop (stdin EOF)."""
import sys
import threading

import grpc
from hasel.shoulder.v1 import shoulder_pb2 as pb, shoulder_pb2_grpc as rpc

target, n = sys.argv[1], int(sys.argv[2])
received = [0] * n
stop = threading.Event()


def subscribe(i):
    stub = rpc.ShoulderStub(grpc.insecure_channel(target))  # one connection each, like separate clients
    stream = stub.StreamState(pb.StreamStateRequest())
    try:
        for _ in stream:
            received[i] += 1
            if stop.is_set():
                break
    except grpc.RpcError:
        pass
    stream.cancel()


threads = [threading.Thread(target=subscribe, args=(i,), daemon=True) for i in range(n)]
for t in threads:
    t.start()
slow = rpc.ShoulderStub(grpc.insecure_channel(target)).StreamState(pb.StreamStateRequest())  # never read
print("started", flush=True)
sys.stdin.read()
stop.set()
print("received", min(received), sum(received), flush=True)
slow.cancel()
