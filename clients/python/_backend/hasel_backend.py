"""The PEP 517 build backend of the hasel_shoulder package: standard library only.

Why not setuptools: pip builds in an isolated environment and installs the backend's `requires`
into it from the index. The rig's PC (and CI) reach no index, only Debian's packages, so
`requires = ["setuptools"]` fails there before anything is built. Debian ships setuptools only
as a wheel for ensurepip, and its setuptools 66 wants `wheel` as well, which no wheel cache holds;
`--no-build-isolation` would work but is a flag every user must know. This backend needs nothing
beyond Python itself, `protoc` and `grpc_python_plugin`, so plain `pip install ./clients/python`
works offline.

What build_wheel does:
1. reads [project] from pyproject.toml (tomllib) and `__version__` from hasel_shoulder/__init__.py
   (parsed, not imported: importing needs grpc);
2. generates the gRPC stubs from the repository's proto/ with protoc and grpc_python_plugin into a
   temporary directory, never into the source tree, and puts them in the wheel as
   hasel_shoulder/_pb/ (the grpc module's absolute `from hasel.shoulder.v1 import` becomes
   `from . import`, so it works inside the package);
3. writes a py3-none-any wheel: the package, the stubs, and .dist-info with METADATA, WHEEL,
   entry_points.txt (the console scripts) and RECORD (sha256 of every file).

build_editable (`pip install -e`) is the same but for the package itself: see its comment. There
is no build_sdist: an sdist of clients/python alone would not hold proto/.
"""
from __future__ import annotations

import ast
import base64
import hashlib
import os
import pathlib
import re
import shutil
import subprocess
import sys
import tempfile
import time
import zipfile

HERE = pathlib.Path(__file__).resolve().parent            # clients/python/_backend
PROJECT = HERE.parent                                      # clients/python
PROTO_ROOT = PROJECT.parents[1] / "proto"                  # the repository's proto/
PROTO_PACKAGE = "hasel/shoulder/v1"                        # the .proto files' directory = package
PACKAGE = "hasel_shoulder"
STUBS = PACKAGE + "/_pb"
# Fixed zip timestamps: the same source gives the same wheel (SOURCE_DATE_EPOCH if set).
_EPOCH = max(int(os.environ.get("SOURCE_DATE_EPOCH") or 0), 315532800)  # zip needs >= 1980-01-01
ZIP_DATE = time.gmtime(_EPOCH)[:6]


class BuildError(RuntimeError):
    """A build that cannot go on: the message says what is missing and how to get it."""


# ---- PEP 517 hooks -------------------------------------------------------------------------------

def get_requires_for_build_wheel(config_settings=None):
    return []  # nothing to install into pip's build environment: the offline install rests on it


def build_wheel(wheel_directory, config_settings=None, metadata_directory=None):
    files = {}  # path in the wheel -> bytes
    for src in sorted((PROJECT / PACKAGE).rglob("*")):
        rel = src.relative_to(PROJECT).as_posix()
        if src.is_file() and "__pycache__" not in src.parts and src.suffix != ".pyc" \
                and not rel.startswith(STUBS + "/"):
            files[rel] = src.read_bytes()
    files.update(_generate_stubs(in_package=True))
    return _write_wheel(wheel_directory, files)


get_requires_for_build_editable = get_requires_for_build_wheel


def build_editable(wheel_directory, config_settings=None, metadata_directory=None):
    """`pip install -e`: a .pth puts clients/python itself on sys.path, so edits to hasel_shoulder
    take effect at once. The stubs cannot go into the source tree, so they go in the wheel as
    hasel/shoulder/v1/, the layout of build/python that _client.py falls back to. After a change to
    proto/, install again."""
    files = {f"{PACKAGE}_editable.pth": f"{PROJECT}\n".encode()}
    files.update(_generate_stubs(in_package=False))
    return _write_wheel(wheel_directory, files)


def _write_wheel(wheel_directory, files):
    meta = _metadata()
    dist_info = f"{meta['dist']}-{meta['version']}.dist-info"
    files[f"{dist_info}/METADATA"] = _metadata_file(meta).encode()
    files[f"{dist_info}/WHEEL"] = (
        "Wheel-Version: 1.0\nGenerator: hasel_backend (clients/python/_backend)\n"
        "Root-Is-Purelib: true\nTag: py3-none-any\n").encode()
    if meta["scripts"]:
        files[f"{dist_info}/entry_points.txt"] = (
            "[console_scripts]\n" + "".join(f"{k} = {v}\n" for k, v in meta["scripts"].items())).encode()
    record = "".join(f"{p},sha256={_b64(hashlib.sha256(b).digest())},{len(b)}\n" for p, b in files.items())
    files[f"{dist_info}/RECORD"] = (record + f"{dist_info}/RECORD,,\n").encode()

    name = f"{meta['dist']}-{meta['version']}-py3-none-any.whl"
    with zipfile.ZipFile(pathlib.Path(wheel_directory) / name, "w", zipfile.ZIP_DEFLATED) as zf:
        for path, data in files.items():  # RECORD last, as the spec recommends
            info = zipfile.ZipInfo(path, ZIP_DATE)
            info.external_attr = 0o644 << 16
            info.compress_type = zipfile.ZIP_DEFLATED
            zf.writestr(info, data)
    return name


# ---- metadata ------------------------------------------------------------------------------------

def _metadata():
    try:
        import tomllib  # Python 3.11
    except ModuleNotFoundError:  # pragma: no cover - older Pythons, with tomli around
        try:
            import tomli as tomllib
        except ModuleNotFoundError:
            raise BuildError("hasel_shoulder's build backend needs Python 3.11 or later (tomllib); "
                             f"this is {sys.version.split()[0]}. Use /usr/bin/python3 on Debian 12.") from None
    project = tomllib.loads((PROJECT / "pyproject.toml").read_text())["project"]
    meta = {
        "name": project["name"],
        "dist": re.sub(r"[-_.]+", "_", project["name"]).lower(),  # the wheel's file-name form
        "version": project.get("version") or _package_version(),
        "summary": project.get("description", ""),
        "requires_python": project.get("requires-python", ""),
        "dependencies": project.get("dependencies", []),
        "extras": project.get("optional-dependencies", {}),
        "scripts": project.get("scripts", {}),
    }
    return meta


def _package_version():
    """`__version__ = "..."` from hasel_shoulder/__init__.py, read without importing it."""
    init = PROJECT / PACKAGE / "__init__.py"
    for node in ast.parse(init.read_text()).body:
        if isinstance(node, ast.Assign) and any(getattr(t, "id", None) == "__version__" for t in node.targets):
            return ast.literal_eval(node.value)
    raise BuildError(f"{init} sets no __version__ = \"...\" (the package version is read from it)")


def _metadata_file(meta):
    lines = ["Metadata-Version: 2.1", f"Name: {meta['name']}", f"Version: {meta['version']}"]
    if meta["summary"]:
        lines.append(f"Summary: {meta['summary']}")
    if meta["requires_python"]:
        lines.append(f"Requires-Python: {meta['requires_python']}")
    lines += [f"Requires-Dist: {d}" for d in meta["dependencies"]]
    for extra, deps in meta["extras"].items():
        lines.append(f"Provides-Extra: {extra}")
        lines += [f"Requires-Dist: {d}; extra == \"{extra}\"" for d in deps]
    return "\n".join(lines) + "\n"


# ---- the stubs -----------------------------------------------------------------------------------

def _tool(env, name, package):
    path = os.environ.get(env) or shutil.which(name)
    if not path:
        raise BuildError(f"building hasel_shoulder needs `{name}` to generate the gRPC stubs from proto/, and it "
                         f"is not on PATH. On Debian: sudo apt-get install {package} "
                         f"(or set {env} to its path)")
    return path


def _generate_stubs(in_package):
    """{path in the wheel: bytes}: the messages and the gRPC stubs, as hasel_shoulder/_pb/
    (in_package) or as protoc writes them, hasel/shoulder/v1/ (the editable install)."""
    proto_dir = PROTO_ROOT / PROTO_PACKAGE
    protos = sorted(proto_dir.glob("*.proto"))
    if not protos:
        raise BuildError(f"no .proto files in {proto_dir}: hasel_shoulder is built from a checkout of the "
                         "hasel-shoulder repository (clients/python next to proto/); pip install the "
                         "directory clients/python of that checkout, not a copy of it alone")
    protoc = _tool("PROTOC", "protoc", "protobuf-compiler")
    plugin = _tool("GRPC_PYTHON_PLUGIN", "grpc_python_plugin", "protobuf-compiler-grpc")
    with tempfile.TemporaryDirectory(prefix="hasel-stubs-") as out:
        cmd = [protoc, f"-I{PROTO_ROOT}", f"--python_out={out}", f"--grpc_python_out={out}",
               f"--plugin=protoc-gen-grpc_python={plugin}", *map(str, protos)]
        r = subprocess.run(cmd, capture_output=True, text=True)
        if r.returncode != 0:
            raise BuildError(f"protoc failed ({r.returncode}): {' '.join(cmd)}\n{r.stderr}")
        generated = sorted((pathlib.Path(out) / PROTO_PACKAGE).glob("*.py"))
        if not in_package:
            return {f"{PROTO_PACKAGE}/{f.name}": f.read_bytes() for f in generated}
        stubs = {f"{STUBS}/__init__.py": b'"""Generated at build time from proto/ (hasel.shoulder.v1)."""\n'}
        absolute = "from " + PROTO_PACKAGE.replace("/", ".") + " import "
        for f in generated:
            text = f.read_text()
            # A generator whose output changed: say so rather than ship a broken import.
            if f.name.endswith("_pb2_grpc.py") and absolute not in text:
                raise BuildError(f"{f.name}: expected `{absolute}...` to rewrite into a relative import")
            text = text.replace(absolute, "from . import ")
            # The messages' __module__ (pickling, repr) names where they really live.
            text = text.replace(f"'{PROTO_PACKAGE.replace('/', '.')}.{f.stem}'", "__name__")
            stubs[f"{STUBS}/{f.name}"] = text.encode()
    return stubs


def _b64(digest):
    return base64.urlsafe_b64encode(digest).rstrip(b"=").decode()
