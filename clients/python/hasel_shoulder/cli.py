"""`hasel-plot` and `hasel-export`: any recorded run as the paper-style figure, or as HDF5.

    hasel-plot RUN [-o OUT.png] [--target HOST:PORT] [--runs-dir DIR]
    hasel-export RUN OUT.h5 [--target HOST:PORT] [--runs-dir DIR]

RUN is a run directory (shoulderd's state.csv + meta.json), a state.csv, a shoulder-sim run file,
or a run id: found under --runs-dir ($HASEL_RUNS_DIR, else ./runs), or with --target downloaded from
shoulderd (token: --token or $HASEL_SHOULDER_TOKEN). Also `/usr/bin/python3 -m hasel_shoulder.cli
plot|export ...` from the source tree. Exit codes: 0 done, 2 a bad argument or a file that is not
a recording (the message names it), 3 shoulderd unreachable.
"""
from __future__ import annotations

import argparse
import os
import sys
from typing import List, Optional

from ._run import RecordingError, load_run


def _parser(prog: str, export: bool) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=prog, description=("Writes a recorded run to HDF5: one dataset per column "
                                                        "under /ticks, meta.json as attributes." if export else
                                                        "Draws a recorded run in the paper's layout (Fig. 8)."))
    p.add_argument("run", help="run directory, state.csv, shoulder-sim run file, or run id")
    if export:
        p.add_argument("out", help="the .h5 file to write")
    else:
        p.add_argument("-o", "--out", help="image to write (.png, .pdf, .svg; default: ./NAME.png in the current "
                                           "directory, NAME the run's id or the run file's name)")
    p.add_argument("--runs-dir", help="where run ids are looked up (default $HASEL_RUNS_DIR, else ./runs)")
    p.add_argument("--target", help="shoulderd's HOST:PORT: download the run id from it")
    p.add_argument("--token", default=None, help="bearer token (default $HASEL_SHOULDER_TOKEN)")
    return p


def _load(a):
    if a.target and not os.path.exists(a.run):
        from ._client import Shoulder, ShoulderError
        try:
            with Shoulder(a.target, token=a.token) as sh:
                return load_run(a.run, shoulder=sh)
        except ShoulderError as e:
            print(f"{os.path.basename(sys.argv[0])}: {a.run} from {a.target}: {e}", file=sys.stderr)
            raise SystemExit(3 if e.code == "UNAVAILABLE" else 2)
    return load_run(a.run, runs_dir=a.runs_dir)


def _default_figure_path(run_arg: str) -> str:
    """./RUN.png in the current directory: never into the runs directory (shoulderd's, which a
    lab user may not own) and never over a file beside the recording."""
    p = os.path.normpath(run_arg)
    if os.path.basename(p) == "state.csv":
        p = os.path.dirname(p) or "."
    name = os.path.splitext(os.path.basename(os.path.abspath(p)))[0]
    return name + ".png"


def _tool(prog: str, export: bool, argv: Optional[List[str]], act) -> int:
    """Parses, loads the run and acts on it; a bad argument or recording is exit 2, by name."""
    a = _parser(prog, export=export).parse_args(argv)
    try:
        run = _load(a)
        done = act(a, run)
    except (RecordingError, OSError, ValueError) as e:
        print(f"{prog}: {e}", file=sys.stderr)
        return 2
    print(done)
    return 0


def plot_main(argv: Optional[List[str]] = None) -> int:
    def plot(a, run):
        from ._plot import plot_run
        return f"{run.n_ticks} ticks of {run.source} drawn to {plot_run(run, a.out or _default_figure_path(a.run))}"
    return _tool("hasel-plot", False, argv, plot)


def export_main(argv: Optional[List[str]] = None) -> int:
    return _tool("hasel-export", True, argv, lambda a, run: f"{run.n_ticks} ticks, {len(run)} columns of "
                                                         f"{run.source} written to {run.to_hdf5(a.out)}")


def main(argv: Optional[List[str]] = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if not argv or argv[0] not in ("plot", "export"):
        print("usage: python3 -m hasel_shoulder.cli plot|export ... (see hasel-plot --help, hasel-export --help)",
              file=sys.stderr)
        return 2
    return plot_main(argv[1:]) if argv[0] == "plot" else export_main(argv[1:])


if __name__ == "__main__":
    sys.exit(main())
