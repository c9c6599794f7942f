#!/usr/bin/python3
"""Setpoint received to its first commanded tick (issue 14, item 5): a teleop session at time
scale 1, setpoints at --rate for --seconds, and shoulderd's own measure of each (the loop stamps
the tick that first acts on a setpoint; TeleopFeedback.setpoint_to_tick_s). The default rate,
97/s, is not a divisor of the 200 Hz loop, so the setpoints land at every phase of the tick.
    /usr/bin/python3 bench/teleop_latency.py build/bin/shoulderd [--rate 97] [--seconds 20] [--busy 0]"""
import argparse
import math
import statistics
import time

import benchlib  # noqa: F401 (the import path)
import hasel_shoulder as hs

ap = argparse.ArgumentParser()
ap.add_argument("shoulderd")
ap.add_argument("--rate", type=float, default=97.0, help="setpoints per second")
ap.add_argument("--seconds", type=float, default=20.0)
ap.add_argument("--busy", type=int, default=0, help="CPU-bound processes beside it")
a = ap.parse_args()

p, target = benchlib.start_shoulderd(a.shoulderd)
busy = benchlib.busy_processes(a.busy)
try:
    with hs.Shoulder(target) as sh, sh.control("teleop-latency") as ctl:
        ctl.arm()
        server = {}
        with ctl.teleop(state_rate_hz=200) as tp:
            n = int(a.seconds * a.rate)
            t0 = time.monotonic()
            for k in range(1, n + 1):
                # A slow circle of 10 deg: every setpoint differs from the last.
                ang = 2 * math.pi * k / (a.rate * 10)
                tp.joint(math.radians(10) * math.sin(ang), math.radians(10) * math.cos(ang) - math.radians(10))
                f = tp.feedback  # the newest used setpoint's figure, one sample per setpoint
                if f is not None and f.setpoints_used and f.setpoints_used not in server:
                    server[f.setpoints_used] = f.setpoint_to_tick_s
                time.sleep(max(0.0, t0 + k / a.rate - time.monotonic()))
            tp.wait_used()
    lat = sorted(server.values())
    q = lambda v, x: v[min(len(v) - 1, int(x * (len(v) - 1)))]  # noqa: E731
    print(f"{len(lat)} setpoints sampled of {n} sent at {a.rate:.0f}/s, busy {a.busy}")
    print(f"received -> first commanded tick: p50 {1e3 * q(lat, 0.5):.2f} ms, p99 {1e3 * q(lat, 0.99):.2f} ms, "
          f"max {1e3 * lat[-1]:.2f} ms")
finally:
    for b in busy:
        b.kill()
    p.terminate()
    p.wait()
