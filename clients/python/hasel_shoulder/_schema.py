"""One recorded tick's columns (docs/DATA.md): the Python copy of common/tick_schema.h.

tests/integration/test_schema.py checks that this list, the C++ writers (shoulderd's state.csv,
`shoulderctl stream` and `--json`, shoulder-sim's run files, the web console's feed) and
docs/DATA.md all agree.
"""
from __future__ import annotations

from typing import Dict, List

VERSION = 2  # meta.json's schema_version; 1: the names before issue 15 (see RENAMED_FROM_V1)
CHANNELS = ("phi1", "phi2", "theta1", "theta2")
AXES = ("x", "y", "z")


def _vec(group: str) -> List[str]:
    return [f"{group}_{a}_mm" for a in AXES]


def _per_channel(group: str, unit: str) -> List[str]:
    return [f"{group}_{c}_{unit}" for c in CHANNELS]


# Every source's columns, in state.csv's order.
CORE: List[str] = (["sequence", "t_s", "state"] + _vec("reference") + _vec("estimate") + _vec("mocap")
                   + ["estimate_valid", "estimate_in_range", "mocap_valid"]
                   + _per_channel("q_ref", "mm") + _per_channel("q_est", "mm") + _per_channel("commanded", "kV")
                   + _per_channel("sensing", "V")
                   + ["latched_fault", "latched_fault_channel", "tick_compute_s", "overruns"])
# What only a simulated run knows (shoulder-sim's files, after CORE).
SIMULATION: List[str] = _vec("truth") + _per_channel("q_truth", "mm") + ["measured"]
# Live only (StreamState, `shoulderctl --json`, the web feed): not in a recording.
LIVE: List[str] = ["published_steady_ns"]

STRINGS = frozenset({"state", "latched_fault", "latched_fault_channel"})
INTEGERS = frozenset({"sequence", "overruns", "published_steady_ns"})
BOOLEANS = frozenset({"estimate_valid", "estimate_in_range", "mocap_valid", "measured"})

# The grouped views a Run offers beside its columns: name -> its columns (N x 3 or N x 4).
GROUPS: Dict[str, List[str]] = {
    "reference_mm": _vec("reference"), "estimate_mm": _vec("estimate"), "mocap_mm": _vec("mocap"),
    "truth_mm": _vec("truth"), "q_ref_mm": _per_channel("q_ref", "mm"), "q_est_mm": _per_channel("q_est", "mm"),
    "q_truth_mm": _per_channel("q_truth", "mm"), "commanded_kV": _per_channel("commanded", "kV"),
    "sensing_V": _per_channel("sensing", "V"),
}

# Schema 1 (before issue 15): shoulderd's state.csv and `shoulderctl stream` wrote ref_x_mm,
# est_x_mm, qr_phi1_mm, qe_phi1_mm, cmd_phi1_kV, sense_phi1_V and fault; shoulder-sim's files
# true_x_mm and qtrue_phi1_mm (and its qe_ was the feedback's tendon lengths: the estimate's on
# self-sensing, the mocap's on mocap).
_V1_PREFIXES = (("ref_", "reference_"), ("est_", "estimate_"), ("true_", "truth_"), ("qr_", "q_ref_"),
                ("qe_", "q_est_"), ("qtrue_", "q_truth_"), ("cmd_", "commanded_"), ("sense_", "sensing_"))
RENAMED_FROM_V1: Dict[str, str] = {"fault": "latched_fault"}


def v2_name(v1: str) -> str:
    """A schema-1 column's name in schema 2 (unchanged names map to themselves)."""
    if v1 in RENAMED_FROM_V1:
        return RENAMED_FROM_V1[v1]
    for old, new in _V1_PREFIXES:
        if v1.startswith(old):
            return new + v1[len(old):]
    return v1
