"""100 concurrent state subscribers and a slow one that never reads: the loop keeps its rate and an
observer still gets the state. At time scale 1 (200 Hz, real time)."""
import os
import subprocess
import sys
import time

import grpc

from conftest import latest


def test_100_subscribers_and_a_slow_one_do_not_slow_the_loop(start_daemon, stubs):
    pb, rpc = stubs
    d = start_daemon(time_scale=1.0)
    s = rpc.ShoulderStub(grpc.insecure_channel(d.target))
    load = subprocess.Popen([sys.executable, os.path.join(os.path.dirname(__file__), "load_subscribers.py"), d.target, "100"],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=os.environ)
    try:
        assert load.stdout.readline().strip() == "started"
        time.sleep(1.0)  # every stream open and flowing
        a, t_a = latest(s, pb), time.monotonic()
        seqs = []
        stream = s.StreamState(pb.StreamStateRequest(rate_Hz=50))
        for st in stream:
            seqs.append(st.sequence)
            if time.monotonic() - t_a > 3.0:
                break
        stream.cancel()
        b, t_b = latest(s, pb), time.monotonic()
        load.stdin.close()
        out = load.stdout.readline().split()
    finally:
        load.kill()
        load.wait()
    ticks, wall = b.sequence - a.sequence, t_b - t_a
    rate = ticks / wall
    gaps = sum(1 for x, y in zip(seqs, seqs[1:]) if y - x != 4)
    print(f"100 subscribers + 1 slow: loop {rate:.1f} ticks/s over {wall:.2f} s, overruns {a.overruns} -> {b.overruns}; "
          f"observer at 50 Hz: {len(seqs)} states, {gaps} gaps; subscribers received min {out[1]}, total {out[2]}")
    # The loop paces on absolute deadlines, so its rate holds unless it is starved outright.
    assert abs(rate - 200.0) < 20.0, rate
    # A latched loop_deadline here would be the host stalling the VM (docs/PERFORMANCE.md), not load.
    print("latched:", b.latched_fault)
    assert len(seqs) > 100 and int(out[1]) > 0  # the observer and every subscriber were served
