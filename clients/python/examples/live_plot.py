#!/usr/bin/python3
"""The rig's state, live, with matplotlib: reference vs estimate vs mocap in the plane, and the
commanded kV of each channel. An observer is enough (no lease is taken).

    PYTHONPATH=clients/python:build/python /usr/bin/python3 clients/python/examples/live_plot.py --target HOST:PORT
    (--save FILE.png --seconds S renders one window's worth without a display)"""
import argparse
import collections

from hasel_shoulder import CHANNELS, Shoulder


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--target", default="127.0.0.1:50051")
    ap.add_argument("--token", default=None)
    ap.add_argument("--rate-hz", type=float, default=50.0, help="samples per second of rig time")
    ap.add_argument("--window-s", type=float, default=10.0)
    ap.add_argument("--save", default=None, help="render to this PNG after --seconds instead of a window")
    ap.add_argument("--seconds", type=float, default=5.0)
    args = ap.parse_args()
    import matplotlib
    if args.save:
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    n = int(args.window_s * args.rate_hz)
    buf = collections.deque(maxlen=n)
    fig, (xy, kv) = plt.subplots(1, 2, figsize=(10, 4))
    lines = {k: xy.plot([], [], style, lw=1, label=k)[0] for k, style in
             (("reference", "k--"), ("mocap", "-"), ("estimate", "-"))}
    xy.set_xlim(-45, 45), xy.set_ylim(-45, 45), xy.set_aspect("equal"), xy.legend(fontsize=8)
    xy.set_xlabel("x (mm)"), xy.set_ylabel("y (mm)")
    kvl = [kv.plot([], [], lw=1, label=c)[0] for c in CHANNELS]
    kv.set_ylim(0, 5.6), kv.set_xlabel("t (s)"), kv.set_ylabel("commanded (kV)"), kv.legend(fontsize=8)
    title = fig.suptitle("")
    with Shoulder(args.target, token=args.token) as sh:
        t_start = None
        for s in sh.stream(rate_hz=args.rate_hz):
            buf.append(s)
            t_start = t_start if t_start is not None else s.t_s
            if len(buf) % 5 and not (args.save and s.t_s - t_start >= args.seconds):
                continue
            for k, attr in (("reference", "reference_mm"), ("mocap", "mocap_mm"), ("estimate", "estimate_mm")):
                lines[k].set_data([getattr(b, attr)[0] for b in buf], [getattr(b, attr)[1] for b in buf])
            ts = [b.t_s for b in buf]
            for i, l in enumerate(kvl):
                l.set_data(ts, [b.commanded_kV[i] for b in buf])
            kv.set_xlim(ts[0], max(ts[-1], ts[0] + 1e-3))
            title.set_text(f"{s.state}  fault {s.latched_fault}  tick {s.sequence}  compute {1e6 * s.tick_compute_s:.0f} us")
            if args.save:
                if s.t_s - t_start >= args.seconds:
                    fig.savefig(args.save, dpi=100)
                    print(f"saved {args.save} ({len(buf)} samples)")
                    return 0
            else:
                plt.pause(0.001)
                if not plt.fignum_exists(fig.number):
                    return 0
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
