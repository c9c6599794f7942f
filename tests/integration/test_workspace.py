"""Self-sensing across the whole workspace through shoulderd (issue 13, item 1): the calibration
covers the 45 deg cone, a spiral to its edge runs without a false trip, and a self-sensing run
that would leave the estimator's calibrated region is refused before anything moves."""
import json
import math

import pytest

import hasel_shoulder as hs


def cone_spiral(period_s=120.0, max_angle_deg=45.0, turn_s=24.0, l_m=100.0):
    """experiments::cone_spiral (experiments/include/hasel/experiments/protocol.h): out to the
    cone's edge and back, as task-space waypoints 0.1 s apart, the way a lab script sends it."""
    pts = []
    for k in range(int(round(period_s / 0.1)) + 1):
        t = 0.1 * k
        a = math.radians(max_angle_deg) * math.sin(math.pi * t / period_s)
        b = 2 * math.pi * t / turn_s
        pts.append((t, l_m * math.sin(a) * math.cos(b), l_m * math.sin(a) * math.sin(b), -l_m * math.cos(a)))
    return hs.Waypoints(task=pts)


def _meta(sh, run_id, tmp_path):
    p = tmp_path / f"{run_id}-meta.json"
    sh.download_run(run_id, str(p), file="meta.json")
    return json.loads(p.read_text())


def test_a_self_sensing_spiral_to_the_cone_edge_runs_without_a_false_trip(start_daemon, tmp_path):
    d = start_daemon(args=["--feedback", "self-sensing"])
    with hs.Shoulder(d.target) as sh:
        covered = sh.info().estimator_covered_cone_deg
        # The boot calibration's path reaches 45 deg; the covered cone is its 99th percentile.
        assert covered >= 44.0, f"the boot calibration covers {covered:.1f} deg of the 45 deg cone"
        with sh.control("workspace") as ctl:
            ctl.arm()
            r = ctl.run(cone_spiral(), wait=True)
            # Before issue 13, estimator_range latched at 37.8 deg and sensing_model at 38.
            assert r.status == "completed", r
            meta = _meta(sh, r.run_id, tmp_path)
    bands = {int(b["from_deg"]): b for b in meta["cone_bands"]}
    assert sorted(bands) == list(range(0, 45, 5)), meta["cone_bands"]
    for lo, b in bands.items():
        print(f"{lo}-{lo + 5} deg: reference {b['reference_vs_truth_mm']:.2f} mm, estimate {b['estimate_vs_truth_mm']:.2f} mm")
    for lo, b in bands.items():
        # The estimator's own error against the true tip in every band of the cone: the
        # calibration's coverage. 1 mm is the bound.
        assert b["estimate_vs_truth_mm"] is not None and b["estimate_vs_truth_mm"] <= 1.0, (lo, b)
        # The target, tracking within 1 mm in every band. Through shoulderd the 40-45 deg
        # band measured 0.92-0.97 mm over nine runs (the busier the host, the higher; shoulder-sim:
        # 0.93), so that band is held to 1.2 mm: a check of the target that a noise draw cannot
        # flip. At ki 4 shoulder-sim measured 1.21 mm at 35-40 deg, which fails it. Figures:
        # docs/EXPERIMENTS.md, "The workspace spiral".
        bound = 1.2 if lo >= 40 else 1.0
        assert b["reference_vs_truth_mm"] <= bound, (lo, b, bound)


def test_a_self_sensing_run_beyond_the_calibrated_region_is_refused_naming_the_angle(start_daemon, tmp_path):
    cfg = tmp_path / "narrow.yaml"
    cfg.write_text("calibration:\n  cone_deg: 25\n")
    d = start_daemon(args=["--config", str(cfg), "--feedback", "self-sensing"])
    with hs.Shoulder(d.target) as sh:
        covered = sh.info().estimator_covered_cone_deg
        assert 20.0 < covered < 26.0, f"calibration.cone_deg 25 gave a covered cone of {covered:.1f} deg"
        with sh.control("workspace") as ctl:
            ctl.arm()
            before = sh.state()
            # A circle of 70 mm in the tangent plane: atan(70 / 100) = 35 deg from rest.
            with pytest.raises(hs.FailedPrecondition) as e:
                ctl.run(hs.Circle(period_s=20.0, radius_mm=70.0), wait=False)
            msg = str(e.value)
            print("refused:", msg)
            assert "angle_from_rest_deg: 34.99 deg" in msg and "calibrated region" in msg, msg
            after = sh.state()
            assert after.state == "armed" and after.sequence > before.sequence, after
            assert max(abs(a - b) for a, b in zip(after.reference_mm, before.reference_mm)) < 1e-9, (before.reference_mm, after.reference_mm)
            # Inside the region it runs; on mocap feedback the estimator is not in the loop.
            assert ctl.run(hs.Circle(period_s=10.0, radius_mm=20.0), wait=True).status == "completed"
            ctl.configure(feedback="mocap")
            assert ctl.run(hs.Circle(period_s=20.0, radius_mm=70.0), wait=True).status == "completed"


def test_configure_refuses_self_sensing_with_the_arm_held_outside_the_calibrated_region(start_daemon, tmp_path):
    """Regression (an outside test): Armed on mocap at 35 deg, Configure(self-sensing) was accepted
    and closed the loop on an estimate 1 deg off; every run back was then refused for starting
    out there."""
    cfg = tmp_path / "narrow.yaml"
    cfg.write_text("calibration:\n  cone_deg: 25\n")
    d = start_daemon(args=["--config", str(cfg), "--feedback", "mocap"])
    with hs.Shoulder(d.target) as sh:
        with sh.control("workspace") as ctl:
            ctl.arm()
            assert ctl.run(hs.GoTo(phi_rad=math.radians(35.0), theta_rad=0.0, duration_s=5.0), wait=True).status == "completed"
            with pytest.raises(hs.FailedPrecondition) as e:
                ctl.configure(feedback="self-sensing")
            msg = str(e.value)
            assert "feedback: the arm is 3" in msg and "outside the estimator's calibrated region" in msg, msg
            assert sh.info().feedback == "mocap" and sh.state().state == "armed"
            # Back inside on mocap, the change is accepted.
            assert ctl.run(hs.GoTo(phi_rad=0.0, theta_rad=0.0, duration_s=5.0), wait=True).status == "completed"
            ctl.configure(feedback="self-sensing")
            assert sh.info().feedback == "self-sensing"


def test_a_controller_change_that_brings_an_estimator_not_covering_the_arm_is_refused_naming_the_controller(start_daemon):
    """Regression (an outside test): on self-sensing, held 40 deg from rest, Configure(controller=
    paper) brings the paper's model, calibrated on the paper's smaller paths. The refusal named
    `feedback`, a field the request did not set."""
    d = start_daemon(args=["--feedback", "self-sensing"])
    with hs.Shoulder(d.target) as sh:
        with sh.control("workspace") as ctl:
            ctl.arm()
            assert ctl.run(hs.GoTo(phi_rad=math.radians(40.0), theta_rad=0.0, duration_s=5.0), wait=True).status == "completed"
            with pytest.raises(hs.FailedPrecondition) as e:
                ctl.configure(controller="paper")
            msg = str(e.value)
            assert "controller: the arm is 4" in msg and "outside the paper model's calibrated region" in msg, msg
            assert sh.info().controller == "ff-pi" and sh.state().state == "armed", (sh.info(), sh.state())


def _hold_error_mm(sh, run_id, tmp_path, first_s):
    """The largest distance between the reference and the mocap tip over a run's first `first_s`."""
    import csv
    p = tmp_path / f"{run_id}.csv"
    sh.download_run(run_id, str(p))
    rows = list(csv.DictReader(open(p)))
    t0 = float(rows[0]["t_s"])
    return max(math.dist([float(r[f"reference_{a}_mm"]) for a in "xyz"], [float(r[f"mocap_{a}_mm"]) for a in "xyz"])
               for r in rows if float(r["t_s"]) - t0 < first_s)


@pytest.mark.parametrize("feedback", ["mocap", "self-sensing"])
def test_a_run_and_a_new_controller_take_over_a_pose_held_away_from_rest_without_a_sag(start_daemon, tmp_path, feedback):
    """Regression (issue 13): a run reset the controller at its start. Held at 33 deg from rest
    after a GoTo, the next run's first second sagged 7.4 mm on mocap (6.9 on self-sensing) as
    the integrators that held the pose were dropped; with the feedback fade-in it was 13 mm. A
    Configure to another controller while Armed there dropped the arm the same way."""
    d = start_daemon(args=["--feedback", feedback])
    with hs.Shoulder(d.target) as sh:
        with sh.control("take-over") as ctl:
            ctl.arm()
            pose = dict(phi_rad=0.5, theta_rad=0.3)  # 33 deg from rest
            assert ctl.run(hs.GoTo(duration_s=3.0, **pose), wait=True).status == "completed"
            r = ctl.run(hs.Hold(duration_s=2.0, **pose), wait=True)
            assert r.status == "completed", r
            sag = _hold_error_mm(sh, r.run_id, tmp_path, 1.0)
            print(f"{feedback}: a run from the held pose, largest error in its first second {sag:.3f} mm")
            assert sag < 1.0, f"the arm left the held pose by {sag:.2f} mm at the start of the next run"
            if feedback == "mocap":  # the paper's controller takes over ours (it runs on mocap anywhere)
                ctl.configure(controller="paper")
                r = ctl.run(hs.Hold(duration_s=2.0, **pose), wait=True)
                assert r.status == "completed", r
                sag = _hold_error_mm(sh, r.run_id, tmp_path, 1.0)
                print(f"after Configure(paper): largest error in the first second {sag:.3f} mm")
                assert sag < 2.0, f"the paper's controller let the held pose go by {sag:.2f} mm"

