"""`pip install ./clients/python` (issue 15, item 2): into a fresh venv over Debian's packages, with
no index at all, the stubs generated into the package at build time; an example runs from it
against shoulderd; and importing without grpc says how to fix it.

Every subprocess gets a clean environment (no PYTHONPATH, no PIP_* settings, a HOME of its own),
so what is imported is what pip installed, not the source tree or build/python. The venvs are made
--without-pip and use Debian's pip through the system site packages: the same pip 23.0.1 as the
venv's own copy, without ensurepip's 2.6 s a venv."""
import hashlib
import base64
import importlib.util
import pathlib
import subprocess
import zipfile

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]
PROJECT = ROOT / "clients" / "python"
PYTHON = "/usr/bin/python3"  # Debian's, whose dist-packages hold python3-grpcio (not a pyenv python3 on PATH)


def clean_env(home, **extra):
    return {"PATH": "/usr/bin:/bin", "HOME": str(home), "PIP_DISABLE_PIP_VERSION_CHECK": "1", **extra}


def make_venv(path, system_site_packages=True):
    args = [PYTHON, "-m", "venv", "--without-pip", str(path)]
    subprocess.run(args[:3] + ["--system-site-packages"] + args[3:] if system_site_packages else args, check=True)
    return path / "bin" / "python"


def pip(python, *args, home):
    return subprocess.run([str(python), "-m", "pip", "install", *args], cwd=ROOT, capture_output=True,
                          text=True, env=clean_env(home), timeout=120)


@pytest.fixture(scope="module")
def venv(tmp_path_factory):
    """A --system-site-packages venv with the package installed twice: with --no-index (so nothing
    can come from an index: Debian's grpcio, protobuf and numpy satisfy the dependencies, and the
    build needs nothing), then as the docs say, plainly."""
    root = tmp_path_factory.mktemp("pip")
    python = make_venv(root / "venv")
    runs = [pip(python, "--no-index", "./clients/python", home=root), pip(python, "./clients/python", home=root)]
    return python, runs, root


def test_pip_installs_offline_into_a_system_site_packages_venv(venv):
    python, runs, _ = venv
    for r in runs:
        assert r.returncode == 0, r.stdout + r.stderr
        assert "Successfully installed hasel-shoulder-" in r.stdout, r.stdout
        assert "Downloading" not in r.stdout and "Collecting" not in r.stdout.replace("Collecting hasel", ""), r.stdout
        for dep in ("grpcio", "protobuf", "numpy"):  # Debian's egg-info copies are recognised
            assert f"Requirement already satisfied: {dep}" in r.stdout, r.stdout
    site = next((python.parents[1] / "lib").glob("python3*/site-packages"))
    assert (site / "hasel_shoulder" / "_pb" / "shoulder_pb2_grpc.py").is_file()
    assert not (PROJECT / "hasel_shoulder" / "_pb").exists(), "the build wrote into the source tree"


def test_the_installed_package_uses_its_own_stubs_and_runs_an_example_against_shoulderd(venv, daemon):
    python, _, home = venv
    r = subprocess.run([str(python), "-c", "import hasel_shoulder as hs, hasel_shoulder._client as c; "
                        "print(hs.__file__, c.pb.__name__, c.pb.__file__)"],
                       cwd=home, capture_output=True, text=True, env=clean_env(home))
    assert r.returncode == 0, r.stderr
    pkg, module, stubs = r.stdout.split()
    assert pkg.startswith(str(home)) and module == "hasel_shoulder._pb.shoulder_pb2" and stubs.startswith(str(home))
    r = subprocess.run([str(python), str(PROJECT / "examples" / "interlock_check.py"), "--target", daemon.target],
                       cwd=home, capture_output=True, text=True, env=clean_env(home), timeout=120)
    assert r.returncode == 0 and "interlock check: PASS" in r.stdout, r.stdout + r.stderr


def test_the_console_scripts_are_installed(venv):
    python, _, home = venv
    for script in ("hasel-plot", "hasel-export"):
        assert (python.parent / script).is_file(), script
    # hasel_shoulder/cli.py is being written beside this (issue 15, item 3): until it lands the
    # scripts exist but cannot import their entry point; once it does, --help must work.
    if (PROJECT / "hasel_shoulder" / "cli.py").exists():
        r = subprocess.run([str(python.parent / "hasel-plot"), "--help"], cwd=home, capture_output=True, text=True,
                           env=clean_env(home))
        assert r.returncode == 0 and "usage" in r.stdout.lower(), r.stdout + r.stderr


def test_an_editable_install_imports_the_source_tree_with_generated_stubs(tmp_path):
    python = make_venv(tmp_path / "venv")
    r = pip(python, "--no-index", "-e", "./clients/python", home=tmp_path)
    assert r.returncode == 0, r.stdout + r.stderr
    r = subprocess.run([str(python), "-c", "import hasel_shoulder._client as c; print(c.__file__, c.pb.__file__)"],
                       cwd=tmp_path, capture_output=True, text=True, env=clean_env(tmp_path))
    assert r.returncode == 0, r.stderr
    source, stubs = r.stdout.split()
    assert source == str(PROJECT / "hasel_shoulder" / "_client.py") and stubs.startswith(str(tmp_path)), r.stdout


def test_the_backend_writes_a_wheel_whose_record_matches(tmp_path):
    spec = importlib.util.spec_from_file_location("hasel_backend_under_test", PROJECT / "_backend" / "hasel_backend.py")
    backend = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(backend)
    assert backend.get_requires_for_build_wheel() == []
    name = backend.build_wheel(str(tmp_path))
    assert name.startswith("hasel_shoulder-") and name.endswith("-py3-none-any.whl"), name
    with zipfile.ZipFile(tmp_path / name) as zf:
        names = zf.namelist()
        dist_info = next(n.split("/")[0] for n in names if n.endswith(".dist-info/RECORD"))
        record = zf.read(f"{dist_info}/RECORD").decode().splitlines()
        listed = {}
        for line in record:
            path, digest, size = line.rsplit(",", 2)
            listed[path] = (digest, size)
        assert sorted(listed) == sorted(names)
        for path in names:
            if path.endswith("/RECORD"):
                continue
            data = zf.read(path)
            digest = "sha256=" + base64.urlsafe_b64encode(hashlib.sha256(data).digest()).rstrip(b"=").decode()
            assert listed[path] == (digest, str(len(data))), path
        assert "Tag: py3-none-any" in zf.read(f"{dist_info}/WHEEL").decode()
        metadata = zf.read(f"{dist_info}/METADATA").decode()
        assert "Name: hasel-shoulder" in metadata and "Requires-Dist: grpcio" in metadata
        assert 'Requires-Dist: h5py>=3.7; extra == "hdf5"' in metadata
        assert "hasel-plot = hasel_shoulder.cli:plot_main" in zf.read(f"{dist_info}/entry_points.txt").decode()
        grpc_module = zf.read("hasel_shoulder/_pb/shoulder_pb2_grpc.py").decode()
        assert "from . import shoulder_pb2" in grpc_module and "from hasel.shoulder" not in grpc_module
        assert not any("__pycache__" in n for n in names)


def test_importing_without_grpc_names_the_fix(tmp_path):
    python = make_venv(tmp_path / "bare", system_site_packages=False)  # no python3-grpcio in sight
    r = subprocess.run([str(python), "-c", "import hasel_shoulder"], cwd=tmp_path, capture_output=True, text=True,
                       env=clean_env(tmp_path, PYTHONPATH=str(PROJECT)))
    assert r.returncode != 0
    last = r.stderr.strip().splitlines()[-1]
    assert last.startswith("ImportError: hasel_shoulder needs grpcio and protobuf"), r.stderr
    for fix in (str(python), "No module named 'grpc'", "/usr/bin/python3", "python3-grpcio", "--system-site-packages",
                "pip install grpcio protobuf"):
        assert fix in last, (fix, last)
