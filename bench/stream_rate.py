#!/usr/bin/python3
"""How fast one Python client takes the state stream: starts shoulderd at a time scale, streams
every tick for a few seconds, prints states/s and sequence gaps.
    PYTHONPATH=build/python /usr/bin/python3 bench/stream_rate.py build/bin/shoulderd 20 3"""
import subprocess
import sys
import tempfile
import time

import grpc
from hasel.shoulder.v1 import shoulder_pb2 as pb, shoulder_pb2_grpc as rpc

binary, scale, seconds = sys.argv[1], sys.argv[2], float(sys.argv[3]) if len(sys.argv) > 3 else 3.0
with tempfile.TemporaryDirectory() as runs:
    p = subprocess.Popen([binary, "--listen", "127.0.0.1:0", "--time-scale", scale, "--runs-dir", runs],
                         stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    target = next(l.split()[-1] for l in p.stdout if l.startswith("listening on "))
    seqs, t0 = [], time.time()
    for st in rpc.ShoulderStub(grpc.insecure_channel(target)).StreamState(pb.StreamStateRequest()):
        seqs.append(st.sequence)
        if time.time() - t0 > seconds:
            break
    gaps = sum(1 for a, b in zip(seqs, seqs[1:]) if b != a + 1)
    print(f"time scale {scale}: {len(seqs) / seconds:.0f} states/s, {gaps} gaps in {len(seqs)}")
    p.terminate()
    p.wait()
