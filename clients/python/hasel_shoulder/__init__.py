"""hasel_shoulder: lab scripts for the hasel-shoulder rig (shoulderd, hasel.shoulder.v1).

    from hasel_shoulder import Shoulder, Lemniscate

    with Shoulder("127.0.0.1:50051") as sh, sh.control("my experiment") as ctl:
        ctl.set_feedback("self-sensing")
        ctl.arm()
        result = ctl.run(Lemniscate(), wait=True)
        print(result.rmse_mm, result.run_id)

Leaving `control()` disarms and releases the lease, on an exception or Ctrl-C too. Recorded runs:
`load_run(path_or_id)` (docs/DATA.md's columns, numpy arrays; `.to_pandas()`, `.to_hdf5()`).
Install with `pip install ./clients/python`, or from the source tree
PYTHONPATH=clients/python:build/python (docs/PYTHON.md).
"""
from ._client import (Aborted, Control, FailedPrecondition, InvalidArgument, PermissionDenied, Shoulder,
                      ShoulderError, TOKEN_ENV, Unauthenticated, Unavailable)
from ._run import RecordingError, Run, load_run
from ._schema import CORE as COLUMNS
from ._teleop import Teleop, TeleopFeedback
from ._types import (CHANNELS, CalibrationProgress, Channel, Circle, Event, GoTo, Hold, Info, Lemniscate, Mocap, Realtime,
                     RunResult, RunSummary, Star, State, Tls, Waypoints)

__version__ = "0.15.0"  # the release (git tag v0.15.0; CHANGELOG.md); a literal: the pip backend reads it
__all__ = ["Shoulder", "Control", "ShoulderError", "Unauthenticated", "PermissionDenied", "FailedPrecondition",
           "InvalidArgument", "Unavailable", "Aborted", "TOKEN_ENV", "CHANNELS", "CalibrationProgress", "Channel",
           "Circle", "Event", "GoTo", "Hold", "Info", "Lemniscate", "Mocap", "Realtime", "RunResult", "RunSummary", "Star", "State", "Tls",
           "Teleop", "TeleopFeedback", "Waypoints", "Run", "RecordingError", "load_run", "COLUMNS"]
