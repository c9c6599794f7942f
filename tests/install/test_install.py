"""`cmake --install build --prefix P` into a temporary prefix (issue 15, item 4; docs/DEPLOY.md):
the programs, the configs, the unit and the docs land where DEPLOY.md says; the unit starts the
installed shoulderd on the installed config and passes `systemd-analyze verify` where systemd's
tools exist; the installed programs print the configured version; the installed shoulderd serves
on the installed config; a re-install keeps the rig's own config. ctest -L install; a few seconds.
Needs shoulderd, shoulderctl, qtm-sim and qtm-probe built (cmake --install copies, never builds)."""
import os
import pathlib
import shlex
import shutil
import signal
import subprocess

import pytest

BUILD = pathlib.Path(os.environ["HASEL_BUILD_DIR"])
VERSION = os.environ["HASEL_VERSION"]  # cmake/HaselVersion.cmake's, at configure time
PROGRAMS = ["shoulderd", "shoulderctl", "qtm-sim", "qtm-probe"]


def install(prefix):
    r = subprocess.run(["cmake", "--install", str(BUILD), "--prefix", str(prefix)], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
    return r.stdout


@pytest.fixture(scope="module")
def prefix(tmp_path_factory):
    p = tmp_path_factory.mktemp("prefix")
    install(p)
    return p


def exec_start(prefix):
    unit = (prefix / "lib/systemd/system/shoulderd.service").read_text()
    lines = [l for l in unit.splitlines() if l.startswith("ExecStart=")]
    assert len(lines) == 1, unit
    return shlex.split(lines[0][len("ExecStart="):])


def test_the_programs_configs_unit_and_docs_are_installed(prefix):
    for p in PROGRAMS:
        assert os.access(prefix / "bin" / p, os.X_OK), p
    config = prefix / "share/hasel-shoulder/config"
    shipped = sorted(f.name for f in (pathlib.Path(__file__).parents[2] / "config").glob("*.yaml"))
    assert shipped and sorted(f.name for f in config.glob("*.yaml")) == shipped
    assert (config / "faults/breakdown.fault").is_file() and not (config / "systemd").exists()
    for f in ["etc/hasel-shoulder/shoulderd.yaml", "lib/systemd/system/shoulderd.service", "lib/sysusers.d/hasel-shoulder.conf",
              "share/doc/hasel-shoulder/LICENSE", "share/doc/hasel-shoulder/CHANGELOG.md", "share/doc/hasel-shoulder/DEPLOY.md"]:
        assert (prefix / f).is_file(), f


def test_the_unit_starts_the_installed_shoulderd_on_the_installed_config(prefix):
    argv = exec_start(prefix)
    assert argv[0] == str(prefix / "bin/shoulderd"), argv
    config = pathlib.Path(argv[argv.index("--config") + 1])
    assert config == prefix / "etc/hasel-shoulder/shoulderd.yaml", argv
    extends = [l.split(":", 1)[1].strip() for l in config.read_text().splitlines() if l.startswith("extends:")]
    assert extends == [str(prefix / "share/hasel-shoulder/config/sim-rig.yaml")], extends
    unit = (prefix / "lib/systemd/system/shoulderd.service").read_text()
    for key in ["Restart=on-failure", "LimitRTPRIO=80", "LimitMEMLOCK=infinity", "CPUAffinity=", "StandardOutput=journal",
                "User=shoulderd", "StateDirectory=hasel-shoulder", f"shoulderd {VERSION})"]:
        assert key in unit, key


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze is not installed on this machine")
def test_the_unit_passes_systemd_analyze_verify(prefix):
    unit = prefix / "lib/systemd/system/shoulderd.service"
    r = subprocess.run(["systemd-analyze", "verify", str(unit)], capture_output=True, text=True, timeout=60)
    # verify also reads the units it names (multi-user.target, ...); any word about ours fails.
    ours = [l for l in (r.stdout + r.stderr).splitlines() if "shoulderd" in l]
    assert r.returncode == 0 and not ours, r.stdout + r.stderr


@pytest.mark.parametrize("program", PROGRAMS)
def test_the_installed_programs_print_the_version(prefix, program):
    r = subprocess.run([str(prefix / "bin" / program), "--version"], capture_output=True, text=True, timeout=30)
    assert r.returncode == 0 and r.stdout == f"{program} {VERSION}\n", (r.returncode, r.stdout, r.stderr, VERSION)


def test_the_installed_shoulderd_serves_on_the_installed_config(prefix, tmp_path):
    argv = exec_start(prefix)
    config = argv[argv.index("--config") + 1]
    d = subprocess.Popen([argv[0], "--config", config, "--listen", "127.0.0.1:0", "--time-scale", "20",
                          "--runs-dir", str(tmp_path / "runs")], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = d.stdout.readline()
        assert line.startswith("listening on 127.0.0.1:"), (line, d.stderr.read() if d.poll() is not None else "")
    finally:
        d.send_signal(signal.SIGTERM)
        rc = d.wait(timeout=30)
    assert rc == 0, d.stderr.read()


def test_a_reinstall_keeps_the_rigs_own_config(prefix):
    site = prefix / "etc/hasel-shoulder/shoulderd.yaml"
    site.write_text(site.read_text() + "# edited on the rig\n")
    out = install(prefix)
    assert site.read_text().endswith("# edited on the rig\n") and "Kept: " in out, out
