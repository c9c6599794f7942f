"""One schema for a recorded tick (issue 15, docs/DATA.md): every writer against one list
(hasel_shoulder._schema, the Python copy of common/tick_schema.h) and the doc's table:
shoulderd's state.csv and meta.json, `shoulderctl stream` and every `--json` tick, shoulder-sim's
run files; then the readers: load_run on both recordings and on schema-1 files, hasel-plot and
hasel-export on both. The web feed's columns are checked in web_gateway_test (TickBatch)."""
import csv
import json
import os
import pathlib
import re
import subprocess
import sys

import numpy as np
import pytest

import hasel_shoulder as hs
from hasel_shoulder import _schema as schema

ROOT = pathlib.Path(__file__).parents[2]
ENV = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in sys.path if p))  # this test's hasel_shoulder


def doc_columns():
    """The column names docs/DATA.md's tables list, in order (rows starting "| `name` |")."""
    text = (ROOT / "docs" / "DATA.md").read_text()
    return re.findall(r"^\| `([A-Za-z0-9_]+)` \|", text, flags=re.M)


def test_the_doc_lists_the_schema_and_its_version():
    assert doc_columns() == schema.CORE + schema.SIMULATION + schema.LIVE
    assert f"schema_version` {schema.VERSION}" in (ROOT / "docs" / "DATA.md").read_text()


def shoulderctl(request, daemon, *args):
    binary = pathlib.Path(request.config.getoption("--shoulderd")).parent / "shoulderctl"
    r = subprocess.run([str(binary), "--target", daemon.target, *args], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, (args, r.stdout, r.stderr)
    return r.stdout


def check_tick_json(j, where):
    assert list(j) == schema.CORE + schema.LIVE, (where, list(j))
    for k, v in j.items():  # numbers as numbers (protobuf's JSON printed 64-bit ones as strings)
        if k in schema.STRINGS:
            assert isinstance(v, str), (where, k, v)
        elif k in schema.BOOLEANS:
            assert isinstance(v, bool), (where, k, v)
        elif k in schema.INTEGERS:
            assert isinstance(v, int) and not isinstance(v, bool), (where, k, v)
        else:
            assert isinstance(v, float), (where, k, v)


def no_integer_as_text(j, where, path="$"):
    """protobuf's JSON printed every 64-bit integer as a string ("ticks": "2018"): none may be."""
    if isinstance(j, dict):
        for k, v in j.items():
            no_integer_as_text(v, where, f"{path}.{k}")
    elif isinstance(j, list):
        for i, v in enumerate(j):
            no_integer_as_text(v, where, f"{path}[{i}]")
    else:
        assert not (isinstance(j, str) and re.fullmatch(r"-?[0-9]+", j)), (where, path, j)


def test_every_writer_of_shoulderd_and_shoulderctl_uses_the_schema(request, daemon, tmp_path):
    for cmd in (["info"], ["config", "get"], ["faults"], ["runs", "list"]):
        j = json.loads(shoulderctl(request, daemon, *cmd, "--json"))
        no_integer_as_text(j, cmd)
    info = json.loads(shoulderctl(request, daemon, "info", "--json"))
    assert isinstance(info["realtime"]["ticks"], int) and info["software_version"], info["realtime"]
    # --json after the command as well as before it (issue 15: `status --json` was refused).
    check_tick_json(json.loads(shoulderctl(request, daemon, "status", "--json")), "status --json")
    check_tick_json(json.loads(shoulderctl(request, daemon, "--json", "status")), "--json status")
    lines = shoulderctl(request, daemon, "watch", "--count", "2", "--json").strip().split("\n")
    assert len(lines) == 2
    for line in lines:
        check_tick_json(json.loads(line), "watch --json")
    out = tmp_path / "s.csv"
    shoulderctl(request, daemon, "stream", "--csv", str(out), "--duration", "0.2")
    with open(out, newline="") as f:
        rows = list(csv.reader(f))
    assert rows[0] == schema.CORE and len(rows) > 5 and all(len(r) == len(schema.CORE) for r in rows), rows[:2]
    # A recorded run: state.csv's header and rows, meta.json's schema_version, and ListRuns naming
    # the trajectory by its parameters (issue 15: `lease_id: "(lease)" lemniscate { }`).
    done = json.loads(shoulderctl(request, daemon, "run", "circle", "--period-s", "2", "--radius-mm", "8", "--json"))
    assert done["status"] == "completed", done
    run_dir = daemon.runs_dir / done["run_id"]
    with open(run_dir / "state.csv", newline="") as f:
        rows = list(csv.reader(f))
    assert rows[0] == schema.CORE and all(len(r) == len(schema.CORE) for r in rows[1:]), rows[:2]
    meta = json.loads((run_dir / "meta.json").read_text())
    assert meta["schema_version"] == schema.VERSION
    assert meta["trajectory"] == "circle period_s=2 radius_mm=8, repeats=1 lead_in_s=2 settle_s=0", meta["trajectory"]
    listed = json.loads(shoulderctl(request, daemon, "runs", "list", "--json"))["runs"]
    assert isinstance(listed[0]["state_csv_bytes"], int) and listed[0]["trajectory"] == meta["trajectory"]
    assert meta["trajectory"] in shoulderctl(request, daemon, "runs", "list")

    # The readers: load_run on the directory and by id, the same columns as record().
    run = hs.load_run(run_dir)
    assert isinstance(run, hs.Run) and list(run) == hs.COLUMNS and run.meta["schema_version"] == schema.VERSION
    assert run["state"][len(rows) // 2 - 1] == "running" and run["commanded_kV"].shape == (len(rows) - 1, 4)
    assert run["sequence"].dtype == np.int64 and run["mocap_valid"].dtype == bool
    by_id = hs.load_run(done["run_id"], runs_dir=str(daemon.runs_dir))
    assert np.array_equal(by_id["t_s"], run["t_s"])
    df = hs.load_run(run_dir, frame=True)
    assert list(df.columns) == hs.COLUMNS and df.attrs["meta"]["schema_version"] == schema.VERSION
    plot_and_export(run_dir, tmp_path / "shoulderd", extra=[])
    # The figure's RMSE is the run's (meta.json, `runs list`): after the lead-in, Running ticks.
    from hasel_shoulder._plot import scored
    m = scored(run) & run["mocap_valid"]
    rmse = float(np.sqrt(np.mean(np.sum((run["reference_mm"][m] - run["mocap_mm"][m]) ** 2, axis=1))))
    # (within 1 %: the CSV rounds t_s to 0.1 ms, so the tick at the lead-in's end may fall either side)
    assert rmse == pytest.approx(meta["rmse_vs_mocap_mm"], rel=0.01), (rmse, meta["rmse_vs_mocap_mm"])
    # And by id, downloaded from shoulderd (--target), leaving no copy behind (an outside test found
    # one per download in /tmp).
    import glob
    import tempfile
    left = lambda: set(glob.glob(os.path.join(tempfile.gettempdir(), "hasel-run-*")))  # noqa: E731
    before = left()
    plot_and_export(done["run_id"], tmp_path / "download", extra=["--target", daemon.target], plot=False)
    with hs.Shoulder(daemon.target) as sh:
        assert hs.load_run(done["run_id"], shoulder=sh).n_ticks == len(rows) - 1
    assert left() == before


def plot_and_export(run_arg, out, extra, plot=True):
    """hasel-plot and hasel-export, as a user runs them (the module behind the console scripts)."""
    out.mkdir()
    png, h5 = out / "fig.png", out / "run.h5"
    for cmd in ([["plot", str(run_arg), "-o", str(png)]] if plot else []) + [["export", str(run_arg), str(h5)]]:
        r = subprocess.run([sys.executable, "-m", "hasel_shoulder.cli", *cmd, *extra], capture_output=True, text=True,
                           timeout=120, cwd=out, env=ENV)
        assert r.returncode == 0, (cmd, r.stdout, r.stderr)
    assert not plot or (png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20000)
    import h5py
    with h5py.File(h5) as f:
        meta = json.loads(f.attrs["meta_json"])
        assert f.attrs["schema_version"] == schema.VERSION and meta["schema_version"] == schema.VERSION
        assert f.attrs["trajectory"] == meta["trajectory"]
        assert schema.CORE[0] in f["ticks"] and all(c in f["ticks"] for c in schema.CORE)
        assert f["ticks/state"].asstr()[0] in ("running", "stopping", "armed")


def test_shoulder_sims_run_file_uses_the_schema_and_plots(request, tmp_path):
    sim = request.config.getoption("--shoulder-sim")
    subprocess.run([sim, "--no-timing", "--no-plots", "track", "--trajectory", "lemniscate", "--feedback", "mocap",
                    "--controller", "ff-pi", "--out", str(tmp_path)], check=True, capture_output=True, timeout=300)
    path = tmp_path / "lemniscate-mocap-ff-pi.csv"
    with open(path, newline="") as f:
        header = next(csv.reader(f))
    assert header == schema.CORE + schema.SIMULATION
    meta = json.loads(path.with_suffix(".json").read_text())
    assert meta["schema_version"] == schema.VERSION and meta["source"] == "shoulder-sim"
    run = hs.load_run(path)
    assert run.meta["rmse_mm"] == meta["rmse_mm"] and run["truth_mm"].shape == (run.n_ticks, 3)
    # The figure's RMSE (the measured period, the reference against the true tip) is shoulder-sim's.
    m = run["measured"]
    rmse = float(np.sqrt(np.mean(np.sum((run["reference_mm"][m] - run["truth_mm"][m]) ** 2, axis=1))))
    assert rmse == pytest.approx(meta["rmse_mm"], rel=0.02), (rmse, meta["rmse_mm"])
    plot_and_export(path, tmp_path / "sim", extra=[])


V1_STATE_CSV = ("sequence,t_s,state,ref_x_mm,ref_y_mm,ref_z_mm,est_x_mm,est_y_mm,est_z_mm,mocap_x_mm,mocap_y_mm,"
                "mocap_z_mm,estimate_in_range,mocap_valid,qr_phi1_mm,qr_phi2_mm,qr_theta1_mm,qr_theta2_mm,qe_phi1_mm,"
                "qe_phi2_mm,qe_theta1_mm,qe_theta2_mm,cmd_phi1_kV,cmd_phi2_kV,cmd_theta1_kV,cmd_theta2_kV,sense_phi1_V,"
                "sense_phi2_V,sense_theta1_V,sense_theta2_V,fault\n"
                "7,0.0350,running,1,2,-99,1.1,2.1,-99,1.2,2.2,-99,1,1,3.7,3.8,3.7,3.8,3.7,3.8,3.7,3.8,2.5,2.4,2.3,2.2,"
                "5.0,5.1,5.2,5.3,none\n")


def test_older_recordings_are_read_and_unknown_ones_refused_by_name(tmp_path):
    old = tmp_path / "old"
    old.mkdir()
    (old / "state.csv").write_text(V1_STATE_CSV)
    (old / "meta.json").write_text('{"trajectory": "lemniscate { }", "status": "completed"}')
    run = hs.load_run(old)  # schema 1: no schema_version in its meta.json
    assert run["reference_x_mm"][0] == 1 and run["commanded_theta2_kV"][0] == 2.2 and run["latched_fault"][0] == "none"
    assert run["q_est_mm"].shape == (1, 4) and "estimate_valid" not in run  # never made up
    sim_v1 = tmp_path / "lemniscate-mocap-paper.csv"
    sim_v1.write_text("t_s,measured,ref_x_mm,ref_y_mm,ref_z_mm,est_x_mm,est_y_mm,est_z_mm,true_x_mm,true_y_mm,true_z_mm,"
                      "qtrue_phi1_mm\n-1,0,0,0,-100,0,0,-100,0.1,0,-100,3.75\n")
    r = hs.load_run(sim_v1)
    assert r["truth_x_mm"][0] == 0.1 and r["q_truth_phi1_mm"][0] == 3.75 and not r["measured"][0]
    newer = tmp_path / "newer"
    newer.mkdir()
    (newer / "state.csv").write_text(V1_STATE_CSV)
    (newer / "meta.json").write_text('{"schema_version": 9}')
    with pytest.raises(hs.RecordingError, match="schema_version 9 .* knows the integers 1 to 2"):
        hs.load_run(newer)
    other = tmp_path / "other.csv"
    other.write_text("a,b\n1,2\n")
    with pytest.raises(hs.RecordingError, match="not a hasel-shoulder recording"):
        hs.load_run(other)
    with pytest.raises(hs.RecordingError, match="no such file or run"):
        hs.load_run("20990101T000000Z-1", runs_dir=str(tmp_path))
    r = subprocess.run([sys.executable, "-m", "hasel_shoulder.cli", "plot", str(other)], capture_output=True, text=True,
                       env=ENV, timeout=60)
    assert r.returncode == 2 and "not a hasel-shoulder recording" in r.stderr, (r.returncode, r.stderr)


# ---- an outside test of issue 15: damaged files are refused by name, nothing is overwritten ------

def _v2_rows(n=5):
    row = ["1", "0.0050", "running"] + ["0.5"] * 9 + ["1", "1", "1"] + ["3.7"] * 16 + ["none", "", "1.0e-05", "0"]
    assert len(row) == len(schema.CORE)
    return [",".join(schema.CORE)] + [",".join([str(i + 1)] + row[1:]) for i in range(n)]


@pytest.mark.parametrize("damage, message", [
    # A short or blank row in the middle dropped every row after it, without a word.
    (lambda r: r[:3] + [r[3][:9]] + r[4:], "line 4 has 3 fields, the header 35"),
    (lambda r: r[:3] + [""] + r[4:], "line 4 has 0 fields"),
    # One bad number made the whole column text, and the plot died on it with a traceback.
    (lambda r: r[:2] + [r[2].replace(",0.5,", ",abc,", 1)] + r[3:], "line 3: reference_x_mm = 'abc' is not a number"),
    (lambda r: r[:2] + [r[2].replace(",1,1,1,", ",2,1,1,", 1)] + r[3:], "estimate_valid = '2' is not 0 or 1"),
    (lambda r: [r[0] + ",t_s"] + [x + ",9" for x in r[1:]], "the header names t_s twice"),
])
def test_a_damaged_recording_is_refused_naming_the_line_and_the_cell(tmp_path, damage, message):
    rows = _v2_rows()
    f = tmp_path / "state.csv"
    f.write_text("\n".join(damage(rows)) + "\n")
    with pytest.raises(hs.RecordingError) as e:
        hs.load_run(f)
    assert message in str(e.value) and str(f) in str(e.value), str(e.value)
    r = subprocess.run([sys.executable, "-m", "hasel_shoulder.cli", "plot", str(f), "-o", str(tmp_path / "p.png")],
                       capture_output=True, text=True, env=ENV, timeout=60)
    assert r.returncode == 2 and message in r.stderr and "Traceback" not in r.stderr, (r.returncode, r.stderr)


def test_only_a_cut_last_row_is_forgiven_and_odd_metadata_is_refused(tmp_path):
    rows = _v2_rows()
    f = tmp_path / "state.csv"
    f.write_text("\n".join(rows[:-1] + [rows[-1][:20]]))  # a writer killed mid-line: its rows stand
    assert hs.load_run(f).n_ticks == len(rows) - 2
    (tmp_path / "meta.json").write_text("[1, 2]")
    with pytest.raises(hs.RecordingError, match="metadata is a JSON list, not an object"):
        hs.load_run(tmp_path)
    (tmp_path / "meta.json").write_text('{"schema_version": "2"}')
    with pytest.raises(hs.RecordingError, match="schema_version '2' .* the integers 1 to 2"):
        hs.load_run(tmp_path)
    b = tmp_path / "binary.csv"
    b.write_bytes(b"\x89PNG\r\n\x1a\n\xff\xfe")
    with pytest.raises(hs.RecordingError, match="binary.csv: not a hasel-shoulder recording: not UTF-8"):
        hs.load_run(b)


def test_export_never_overwrites_what_is_not_hdf5_and_a_failed_download_keeps_the_file(daemon, tmp_path):
    tmp_path = tmp_path / "w"  # beside the daemon's runs directory
    tmp_path.mkdir()
    d = tmp_path / "run"
    d.mkdir()
    (d / "state.csv").write_text("\n".join(_v2_rows()) + "\n")
    before = (d / "state.csv").read_bytes()
    r = subprocess.run([sys.executable, "-m", "hasel_shoulder.cli", "export", str(d), str(d / "state.csv")],
                       capture_output=True, text=True, env=ENV, timeout=60)
    assert r.returncode == 2 and "is not an HDF5 file: not overwritten" in r.stderr, (r.returncode, r.stderr)
    assert (d / "state.csv").read_bytes() == before
    hs.load_run(d).to_hdf5(str(tmp_path / "a.h5"))
    hs.load_run(d).to_hdf5(str(tmp_path / "a.h5"))  # an HDF5 file is replaced
    keep = tmp_path / "keep.csv"
    keep.write_text("precious\n")
    with hs.Shoulder(daemon.target) as sh:
        with pytest.raises(hs.ShoulderError):
            sh.download_run("20990101T000000Z-1", str(keep))
        with pytest.raises(hs.ShoulderError):
            hs.load_run("20990101T000000Z-1", shoulder=sh)
    assert keep.read_text() == "precious\n" and sorted(p.name for p in tmp_path.iterdir()) == ["a.h5", "keep.csv", "run"]
