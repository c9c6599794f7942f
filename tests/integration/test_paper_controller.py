"""The paper's controller through shoulderd (issue 13, item 2): on both feedbacks, the lemniscate
and the star land within 5 % of shoulder-sim's figures for the same seed. On self-sensing it
estimates as the paper did, with the paper's front end (band-pass, RMS, moving average) and the
paper's model, fitted as shoulder-sim fits it. Before: shoulderd closed the paper PID on our
lock-in estimator and every self-sensing run latched `oscillation` within seconds."""
import json
import pathlib
import subprocess

import pytest

import hasel_shoulder as hs

TRAJECTORIES = {"lemniscate": hs.Lemniscate, "star": hs.Star}


@pytest.fixture(scope="module")
def shoulder_sim_paper(request):
    """shoulder-sim's figures for the paper's controller on seed 1: {(trajectory, feedback): mm}."""
    sim = request.config.getoption("--shoulder-sim") or str(
        pathlib.Path(request.config.getoption("--shoulderd")).parent / "shoulder-sim")
    out = subprocess.run([sim, "--seed", "1", "--json", "--no-timing", "--no-plots", "paper"], check=True,
                         capture_output=True, text=True, timeout=300).stdout
    return {(t["trajectory"], t["feedback"]): t["rmse_mm"] for t in json.loads(out)["tracking"]
            if t["controller"] == "paper"}


def _meta(sh, run_id, tmp_path):
    p = tmp_path / f"{run_id}-meta.json"
    sh.download_run(run_id, str(p), file="meta.json")
    return json.loads(p.read_text())


# Runs per figure, their mean compared. A run from rest repeats on mocap to 0.002 mm and the
# self-sensing lemniscate to 0.2 % (five runs: 6.150-6.182 mm). The self-sensing star moves with
# the sensing noise: the paper's controller is marginal there on its own model, and six runs from
# rest measured 3.92-4.27 mm (sd 2.9 %); shoulder-sim's figure is one such draw. Five of those.
RUNS = {("star", "self-sensing"): 5}
# There the paper's controller can also run away from its own model: two star runs of about
# thirty (seed 1) left the estimate far off (19 mm RMSE in one), and the supervisor latched `sensing_model` (the
# channels' V_H no longer what their commands give). A run that latched a fault tracked nothing
# after it, so it counts as a fault, not as a figure (shoulder-sim's sweep counts them so): at
# most one of the five, and only one of the checks that catch a controller running away.
RUNAWAY_FAULTS = {"fault: sensing_model", "fault: oscillation", "fault: saturation", "fault: estimator_range"}


def _wait_at_rest(sh, timeout_s=30.0):
    """Until the hanging arm's tip has stayed within 0.5 mm of rest for 20 reads (bounded)."""
    import time
    deadline, still = time.monotonic() + timeout_s, 0
    while still < 20:
        st = sh.state()
        off = sum((a - b) ** 2 for a, b in zip(st.mocap_mm, (0.0, 0.0, -100.0))) ** 0.5
        still = still + 1 if st.mocap_valid and off < 0.5 else 0
        assert time.monotonic() < deadline, f"the arm did not come to rest: {off:.2f} mm off after {timeout_s} s ({st})"
        time.sleep(0.005)


@pytest.mark.parametrize("feedback", ["mocap", "self-sensing"])
def test_the_paper_controller_tracks_as_in_shoulder_sim(start_daemon, shoulder_sim_paper, tmp_path, feedback):
    # The plant advances one tick per loop tick whatever the wall clock does, so the time scale
    # changes nothing the figures depend on (on a busy host the loop only runs slower).
    d = start_daemon(time_scale=200.0)
    with hs.Shoulder(d.target) as sh, sh.control("paper") as ctl:
        ctl.configure(controller="paper", feedback=feedback)
        for name, make in TRAJECTORIES.items():
            got, faults = [], []
            for _ in range(RUNS.get((name, feedback), 1)):
                # As shoulder-sim runs it: from rest at 0 V, armed, a 3 s lead-in, 2 s held at
                # the start, 4 periods, the 4th measured against the true tip. (shoulderd's
                # default, a 2 s lead-in and no hold, warms the PID 3 s less: the star then
                # measured 2 % worse on mocap, 4 % on self-sensing.)
                _wait_at_rest(sh)
                ctl.arm()
                r = ctl.run(make(), repeats=4, wait=True, lead_in_s=3.0, settle_s=2.0)
                if r.status != "completed" and RUNS.get((name, feedback), 1) > 1 and r.status in RUNAWAY_FAULTS:
                    faults.append(r.status)
                    assert len(faults) <= 1, f"{name}, {feedback}: runs ended {faults}"
                    ctl.reset("the paper's controller ran away (test_paper_controller.py)")
                    continue
                ctl.disarm()
                meta = _meta(sh, r.run_id, tmp_path)
                assert r.status == "completed", (name, feedback, r, meta.get("status"))
                assert meta["controller"]["name"] == "paper", meta["controller"]
                assert meta["controller"]["gain_set"] == f"table II: {name}, {feedback}", meta["controller"]
                in_loop = "paper" if feedback == "self-sensing" else "none (mocap feedback)"
                assert meta["estimator_in_loop"] == in_loop, meta["estimator_in_loop"]
                if feedback == "self-sensing":
                    assert meta["estimator_paper"]["provenance"]["front_end"] == "paper", meta["estimator_paper"]["provenance"]
                assert meta["metrics"]["reference_last_period_vs_truth_mm"] is not None, meta["metrics"]
                got.append(meta["metrics"]["reference_last_period_vs_truth_mm"])
            mean = sum(got) / len(got)
            want = shoulder_sim_paper[(name, feedback)]
            print(f"paper, {feedback}, {name}: shoulderd {mean:.3f} mm (runs {got}; faults {faults}), shoulder-sim {want:.3f} mm")
            assert abs(mean - want) <= 0.05 * want, (
                f"the paper's controller on {feedback}, {name}: shoulderd {mean:.3f} mm (the mean of {got}) against "
                f"shoulder-sim's {want:.3f} mm for the same seed (the issue's bound: 5 %)")


def test_ours_on_self_sensing_still_closes_on_the_lock_in_after_the_paper_ran(start_daemon, tmp_path):
    """Switching back to our controller puts our estimator (lock-in) back in the loop."""
    d = start_daemon(time_scale=50.0)
    with hs.Shoulder(d.target) as sh, sh.control("paper") as ctl:
        ctl.configure(controller="paper", feedback="self-sensing")
        ctl.configure(controller="ff-pi")
        ctl.arm()
        r = ctl.run(hs.Circle(period_s=10.0, radius_mm=20.0), wait=True)
        meta = _meta(sh, r.run_id, tmp_path)
        assert r.status == "completed" and meta["estimator_in_loop"] == "lock-in", (r, meta["estimator_in_loop"])
        assert "estimator_paper" not in meta
        assert meta["metrics"]["reference_run_vs_truth_mm"] < 1.0, meta["metrics"]


def test_a_lead_in_or_settle_out_of_range_is_refused_naming_the_field(start_daemon):
    d = start_daemon()
    with hs.Shoulder(d.target) as sh, sh.control("paper") as ctl:
        ctl.arm()
        before = sh.state()
        for field, v in (("lead_in_s", float("nan")), ("settle_s", -1.0), ("settle_s", 61.0), ("lead_in_s", float("inf"))):
            with pytest.raises(hs.InvalidArgument) as e:
                ctl.run(hs.Lemniscate(), wait=False, **{field: v})
            assert field in str(e.value) and "[0, 60] s" in str(e.value), (field, v, str(e.value))
        after = sh.state()
        assert after.state == "armed" and after.reference_mm == before.reference_mm, (before, after)
        # In range, it runs: the answer's lead-in is the move plus the hold.
        r = ctl.run(hs.Circle(period_s=5.0, radius_mm=10.0), wait=True, lead_in_s=3.0, settle_s=1.5)
        assert r.status == "completed" and abs(r.lead_in_s - 4.5) < 1e-9, r


def test_after_calibrate_the_paper_controller_keeps_the_papers_model_and_tracks(start_daemon, tmp_path):
    """Regression (an outside test): a live Calibrate fitted a paper model on its own path (our
    controller's co-contracted regime), and the paper's PID then ran away on it (`oscillation` on
    the lemniscate and the star, 17 mm). The paper's model is its recipe's and stays across a
    Calibrate. Also: a calibration's meta.json is JSON (it held `inf`)."""
    d = start_daemon(time_scale=50.0)
    with hs.Shoulder(d.target) as sh, sh.control("paper") as ctl:
        ctl.configure(feedback="mocap")
        ctl.arm()
        cal = ctl.calibrate(duration_s=40.0)
        assert cal.phase == "loaded", cal
        runs = sh.runs()
        assert len(runs) == 1, runs  # the calibration's own recording
        meta_cal = _meta(sh, runs[0].run_id, tmp_path)  # json.loads refused its `inf`
        assert meta_cal["last_period_from_s"] is None, meta_cal["last_period_from_s"]
        ctl.disarm()
        _wait_at_rest(sh)
        ctl.configure(controller="paper", feedback="self-sensing")
        ctl.arm()
        r = ctl.run(hs.Lemniscate(), repeats=1, wait=True, lead_in_s=3.0, settle_s=2.0)
        meta = _meta(sh, r.run_id, tmp_path)
        assert meta["estimator_in_loop"] == "paper", meta["estimator_in_loop"]
        prov = meta["estimator_paper"]["provenance"]
        assert prov["front_end"] == "paper" and "mocap-feedback logs" in prov["sequence"], prov
        assert r.status == "completed", (r, meta["status"])
        assert meta["metrics"]["reference_run_vs_truth_mm"] < 15.0, meta["metrics"]


def test_a_calibrations_meta_json_names_the_mocap_feedback_it_ran_on(start_daemon, tmp_path):
    """Regression (an outside test): with self-sensing selected, a Calibrate's meta.json said
    `feedback: self-sensing` and the lock-in estimator in the loop, while the calibration closes
    the loop on mocap, as the paper's did."""
    d = start_daemon(time_scale=50.0)
    with hs.Shoulder(d.target) as sh, sh.control("cal") as ctl:
        ctl.configure(feedback="self-sensing")
        ctl.arm()
        assert ctl.calibrate(duration_s=20.0).phase == "loaded"
        meta = _meta(sh, sh.runs()[0].run_id, tmp_path)
        assert meta["feedback"] == "mocap" and meta["estimator_in_loop"] == "none (mocap feedback)", \
            (meta["feedback"], meta["estimator_in_loop"])
        assert sh.info().feedback == "self-sensing"  # the selection itself is unchanged


def test_a_configure_sent_while_another_waits_for_the_papers_model_is_refused_not_undone(start_daemon):
    """Regression (an outside test): the first Configure(paper, self-sensing) waits ~0.6 s for the
    paper's model; a second one sent meanwhile was answered first and then undone by the first."""
    import threading
    d = start_daemon(time_scale=50.0)
    with hs.Shoulder(d.target) as sh, sh.control("paper") as ctl:
        first = {}
        t = threading.Thread(target=lambda: first.update(ctl.configure(controller="paper", feedback="self-sensing")))
        t.start()
        refused, second = 0, None
        while t.is_alive():
            try:
                second = ctl.configure(ff_pi={"kd_kV_s_per_mm": 0.05})
            except hs.ShoulderError as e:
                assert "another Configure is being prepared" in str(e), str(e)
                refused += 1
                continue
            break
        t.join()
        assert first["controller"] == "paper" and first["feedback"] == "self-sensing", first
        # What was answered is what is in effect: an acknowledged kd is never undone.
        last = ctl.configure()
        assert last["controller"] == "paper" and last["feedback"] == "self-sensing", last
        if second is not None:
            assert second["ff_pi"]["kd_kV_s_per_mm"] == 0.05 and last["ff_pi"]["kd_kV_s_per_mm"] == 0.05, (second, last)
        print(f"{refused} Configures refused while the first was prepared; the second {'answered' if second else 'never sent'}")
