#!/usr/bin/python3
"""An interlock test from a script, on the simulated rig: arm, inject a fault, check that the
supervisor latches the right fault and the outputs reach 0 V, reset, and check it re-arms.

    PYTHONPATH=clients/python:build/python /usr/bin/python3 clients/python/examples/interlock_check.py \\
        --target HOST:PORT --fault "t 0.2 theta1 open" --expect sensing_open --channel theta1
Exit status 0 when every check passed, 1 otherwise."""
import argparse
import sys
import time

from hasel_shoulder import Shoulder


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--target", default="127.0.0.1:50051")
    ap.add_argument("--token", default=None)
    ap.add_argument("--fault", default="t 0.2 theta1 open", help="a fault-script line (times from now, rig seconds)")
    ap.add_argument("--expect", default="sensing_open", help="the fault code the supervisor must latch")
    ap.add_argument("--channel", default="theta1", help="the channel it must name ('' for rig-wide)")
    ap.add_argument("--timeout-s", type=float, default=20.0)
    args = ap.parse_args()
    checks = []

    def check(name, ok, detail=""):
        checks.append(ok)
        print(f"  [{'pass' if ok else 'FAIL'}] {name}{': ' + detail if detail else ''}", flush=True)

    with Shoulder(args.target, token=args.token) as sh, sh.control("interlock_check.py") as ctl:
        print(f"interlock check: inject '{args.fault}', expect {args.expect} on '{args.channel}'")
        ctl.arm()
        time.sleep(0.1)
        check("armed and holding with HV on", max(sh.state().commanded_kV) > 0.5, f"{max(sh.state().commanded_kV):.2f} kV")
        ctl.inject_fault(args.fault, clear=True)
        s = sh.wait_state({"fault", "estopped"}, args.timeout_s)
        check("the fault latched", s.latched_fault == args.expect, f"{s.latched_fault} on '{s.latched_fault_channel}'")
        check("it names the channel", s.latched_fault_channel == args.channel, repr(s.latched_fault_channel))
        deadline = time.monotonic() + args.timeout_s
        while max(sh.state().commanded_kV) > 0.0 and time.monotonic() < deadline:
            time.sleep(0.01)
        check("every channel commands 0 V", max(sh.state().commanded_kV) == 0.0, str(sh.state().commanded_kV))
        ctl.inject_fault("", clear=True)  # the cause goes away
        time.sleep(0.2)
        for _ in range(50):  # the reset is refused while the cause is still seen
            try:
                ctl.reset(f"interlock_check: {args.expect} verified")
                break
            except Exception:
                time.sleep(0.1)
        check("reset to disarmed", sh.wait_state({"disarmed"}, args.timeout_s).state == "disarmed")
        ctl.arm()
        check("re-arms after the reset", sh.state().state == "armed")
    ok = all(checks)
    print("interlock check:", "PASS" if ok else "FAIL")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
