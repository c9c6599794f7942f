#!/usr/bin/python3
"""ff-pi's feedback fade-in after a reset (issue 13; control/controller.h, FfPiGains::engage_s).

At 0 V the tendons hang slack. While the first kV take up the slack, the sensing pouches report
their own contraction and the self-sensing estimate swings by tens of mm with the arm at rest. At
full gain from the first tick, ours kicked on that swing and latched `oscillation` on these rigs,
on every self-sensing run. This runs them with the default config (they must track, no fault) and
with `engage_s: 0` (the hazard must still be there, or this check no longer tests anything).
"""
import json
import pathlib
import subprocess
import sys
import tempfile

SEEDS = (15, 19)  # the rigs of `shoulder-sim sweep --seeds 1-20` that latched without the fade-in
failures = []


def check(ok, what):
    print(("ok   " if ok else "FAIL ") + what)
    if not ok:
        failures.append(what)


def track(binary, seed, trajectory, config=None):
    cmd = [binary, "--seed", str(seed), "--no-plots", "--no-timing", "--json"]
    if config:
        cmd += ["--config", str(config)]
    with tempfile.TemporaryDirectory() as tmp:
        r = subprocess.run(cmd + ["--out", tmp, "track", "--trajectory", trajectory, "--feedback", "self-sensing",
                                  "--controller", "ff-pi"], capture_output=True, text=True, timeout=300)
    if r.returncode != 0:
        sys.exit(f"shoulder-sim track failed ({r.returncode}): {r.stderr}")
    return json.loads(r.stdout)["tracking"][0]


def main(binary, source_dir):
    with tempfile.TemporaryDirectory() as tmp:
        no_fade = pathlib.Path(tmp) / "no-fade.yaml"
        no_fade.write_text(f"extends: {source_dir}/config/sim-rig.yaml\ncontroller:\n  ff_pi:\n    engage_s: 0\n")
        latched_without = 0
        for seed in SEEDS:
            for trajectory in ("lemniscate", "star"):
                r = track(binary, seed, trajectory)
                check(r["fault"] == "none" and r["rmse_mm"] < 1.0,
                      f"seed {seed} {trajectory} on self-sensing: fault {r['fault']}, {r['rmse_mm']:.3f} mm")
            r = track(binary, seed, "lemniscate", no_fade)
            print(f"     without the fade-in, seed {seed} lemniscate: fault {r['fault']}, {r['rmse_mm']:.3f} mm")
            latched_without += r["fault"] != "none"
        check(latched_without > 0, f"without the fade-in {latched_without} of {len(SEEDS)} rigs latch "
              "(if none does, these rigs no longer show the hazard: pick rigs that do)")
    if failures:
        sys.exit(f"{len(failures)} check(s) failed")


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
