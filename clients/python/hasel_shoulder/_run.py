"""A run's ticks as one type (`Run`): what `Shoulder.record()` returns and `load_run()` reads.

Columns are docs/DATA.md's (hasel_shoulder._schema), as numpy arrays; `meta` is the run's
meta.json. pandas and h5py are explicit choices: `to_pandas()` and `to_hdf5()` import them only
when called, so a script behaves the same with or without them installed (issue 15: `record()`
returned a DataFrame on machines with pandas and a dict elsewhere).
"""
from __future__ import annotations

import csv
import json
import os
from typing import Dict, Iterable, Iterator, List, Mapping, Optional, Union

import numpy as np

from . import _schema as schema


class RecordingError(ValueError):
    """A file that is not a hasel-shoulder recording, or one of a schema this reader does not know."""


class Run(Mapping):
    """One run's ticks: `run["commanded_phi1_kV"]` is a column (N), `run["commanded_kV"]` a group
    (N x 4; see `_schema.GROUPS`). `keys()` are the columns, in the file's order. `meta` is the
    run's meta.json (empty for a live `record()`), `source` where it came from."""

    def __init__(self, columns: Dict[str, np.ndarray], meta: Optional[dict] = None, source: str = ""):
        self._columns = columns
        self.meta: dict = meta or {}
        self.source = source

    def __getitem__(self, name: str) -> np.ndarray:
        if name in self._columns:
            return self._columns[name]
        cols = schema.GROUPS.get(name)
        if cols is not None and all(c in self._columns for c in cols):
            return np.column_stack([self._columns[c] for c in cols]) if len(self) else np.zeros((0, len(cols)))
        known = ", ".join(list(self._columns)[:6])
        raise KeyError(f"{name!r}: not a column of this run (columns: {known}, ...; groups: "
                       f"{', '.join(g for g in schema.GROUPS if all(c in self._columns for c in schema.GROUPS[g]))})")

    def __iter__(self) -> Iterator[str]:
        return iter(self._columns)

    def __len__(self) -> int:
        """The number of columns (a Mapping); `n_ticks` is the number of rows."""
        return len(self._columns)

    @property
    def n_ticks(self) -> int:
        first = next(iter(self._columns.values()), None)
        return 0 if first is None else len(first)

    def __repr__(self) -> str:
        return f"Run({self.source or 'recorded'}: {self.n_ticks} ticks, {len(self._columns)} columns)"

    def to_pandas(self):
        """A DataFrame, one column per tick column; `df.attrs["meta"]` is the meta.json."""
        try:
            import pandas as pd
        except ImportError as e:
            raise ImportError("Run.to_pandas() needs pandas: apt-get install python3-pandas (Debian), or "
                              "pip install pandas in a venv") from e
        df = pd.DataFrame(dict(self._columns))
        df.attrs["meta"] = self.meta
        return df

    def to_hdf5(self, path: str) -> str:
        """Writes the run to HDF5: one dataset per column under /ticks (strings as UTF-8), and the
        meta.json as attributes of the root (nested values as JSON text; the whole file as
        `meta_json`). Returns the path."""
        try:
            import h5py
        except ImportError as e:
            raise ImportError("Run.to_hdf5() needs h5py: apt-get install python3-h5py (Debian), or "
                              "pip install h5py in a venv") from e
        with h5py.File(path, "w") as f:
            f.attrs["schema_version"] = int(self.meta.get("schema_version", schema.VERSION))
            f.attrs["meta_json"] = json.dumps(self.meta)
            f.attrs["source"] = self.source
            for k, v in self.meta.items():
                if k == "schema_version":
                    continue
                f.attrs[k] = v if isinstance(v, (int, float, str, bool)) else json.dumps(v)
            g = f.create_group("ticks")
            for name, col in self._columns.items():
                if col.dtype.kind in "OU":
                    g.create_dataset(name, data=np.array(col, dtype=object), dtype=h5py.string_dtype())
                else:
                    g.create_dataset(name, data=col, compression="gzip", compression_opts=4)
        return path


def _typed(name: str, values: List[str]) -> np.ndarray:
    if name in schema.STRINGS:
        return np.array(values, dtype=object)
    if name in schema.BOOLEANS:
        return np.array([v not in ("0", "", "false", "False") for v in values], dtype=bool)
    if name in schema.INTEGERS:
        return np.array([int(v) for v in values], dtype=np.int64)
    try:
        return np.array([float(v) if v != "" else np.nan for v in values], dtype=float)
    except ValueError:
        return np.array(values, dtype=object)  # a column this reader does not know: as text


def read_csv(path: str, meta: Optional[dict] = None) -> Run:
    """A state.csv (shoulderd, `shoulderctl stream`) or a shoulder-sim run file, schema 1 or 2."""
    meta = meta or {}
    version = meta.get("schema_version")
    if version is not None and not (isinstance(version, int) and 1 <= version <= schema.VERSION):
        raise RecordingError(f"{path}: schema_version {version!r} in its meta.json; this reader knows 1 to "
                             f"{schema.VERSION} (upgrade hasel_shoulder to read it)")
    with open(path, newline="") as f:
        rows = csv.reader(f)
        header = next(rows, None)
        if not header:
            raise RecordingError(f"{path}: empty: no header row")
        if "reference_x_mm" in header:
            names = header
        elif "ref_x_mm" in header:  # schema 1: before issue 15
            names = [schema.v2_name(h) for h in header]
        else:
            raise RecordingError(f"{path}: not a hasel-shoulder recording: its header has neither reference_x_mm "
                                 f"(schema {schema.VERSION}) nor ref_x_mm (schema 1); it starts {','.join(header[:4])}")
        data: List[List[str]] = [[] for _ in names]
        for n, row in enumerate(rows, start=2):
            if len(row) != len(names):
                if n > 2 and len(row) < len(names):
                    break  # a last row cut short (a killed writer): the rows before it stand
                raise RecordingError(f"{path}: line {n} has {len(row)} fields, the header {len(names)}")
            for col, v in zip(data, row):
                col.append(v)
    return Run({name: _typed(name, col) for name, col in zip(names, data)}, meta, path)


def _meta_beside(csv_path: str) -> dict:
    d, base = os.path.split(csv_path)
    for candidate in ((os.path.join(d, "meta.json") if base == "state.csv" else None),
                      os.path.splitext(csv_path)[0] + ".json"):
        if candidate and os.path.isfile(candidate):
            with open(candidate) as f:
                try:
                    return json.load(f)
                except json.JSONDecodeError as e:
                    raise RecordingError(f"{candidate}: not JSON ({e})") from e
    return {}


def load_run(path_or_id: Union[str, os.PathLike], *, shoulder=None, runs_dir: Optional[str] = None,
             frame: bool = False):
    """A recorded run with its metadata, as a `Run` (numpy arrays; `frame=True`: a DataFrame with
    `attrs["meta"]`). `path_or_id` is one of:
    - a run directory (state.csv + meta.json), its state.csv, or a shoulder-sim run file
      (`lemniscate-mocap-paper.csv`, with its `.json` beside it when shoulder-sim wrote one);
    - a run id ("20261224T062006Z-1"): looked up in `runs_dir` (default $HASEL_RUNS_DIR, else
      ./runs), or, with `shoulder=Shoulder(...)`, downloaded from shoulderd.
    Reads schema 1 (older recordings) and 2 (docs/DATA.md); anything else is a RecordingError."""
    p = os.fspath(path_or_id)
    if not os.path.exists(p):
        if shoulder is not None:
            return _download(shoulder, p, frame)
        base = runs_dir or os.environ.get("HASEL_RUNS_DIR", "runs")
        if os.path.isdir(os.path.join(base, p)):
            p = os.path.join(base, p)
        else:
            raise RecordingError(f"{p}: no such file or run (looked in {os.path.abspath(base)}; pass runs_dir=, set "
                                 f"HASEL_RUNS_DIR, or shoulder= to download it)")
    csv_path = os.path.join(p, "state.csv") if os.path.isdir(p) else p
    if not os.path.isfile(csv_path):
        raise RecordingError(f"{p}: a directory without a state.csv")
    run = read_csv(csv_path, _meta_beside(csv_path))
    return run.to_pandas() if frame else run


def _download(shoulder, run_id: str, frame: bool):
    import tempfile
    d = os.path.join(tempfile.mkdtemp(prefix="hasel-run-"), run_id)
    os.makedirs(d)
    shoulder.download_run(run_id, os.path.join(d, "state.csv"), "state.csv")
    shoulder.download_run(run_id, os.path.join(d, "meta.json"), "meta.json")
    return load_run(d, frame=frame)


def from_states(states: Iterable, meta: Optional[dict] = None) -> Run:
    """A Run of typed `State`s (what `record()` gathers), in docs/DATA.md's columns."""
    rows = list(states)
    cols: Dict[str, np.ndarray] = {
        "sequence": np.array([s.sequence for s in rows], dtype=np.int64),
        "t_s": np.array([s.t_s for s in rows], dtype=float),
        "state": np.array([s.state for s in rows], dtype=object)}
    for group, attr in (("reference", "reference_mm"), ("estimate", "estimate_mm"), ("mocap", "mocap_mm")):
        a = np.array([getattr(s, attr) for s in rows], dtype=float).reshape(len(rows), 3)
        for i, ax in enumerate(schema.AXES):
            cols[f"{group}_{ax}_mm"] = a[:, i]
    for name in ("estimate_valid", "estimate_in_range", "mocap_valid"):
        cols[name] = np.array([getattr(s, name) for s in rows], dtype=bool)
    for group, unit, attr in (("q_ref", "mm", "q_ref_mm"), ("q_est", "mm", "q_est_mm"),
                              ("commanded", "kV", "commanded_kV"), ("sensing", "V", "sensing_V")):
        a = np.array([getattr(s, attr) for s in rows], dtype=float).reshape(len(rows), 4)
        for i, c in enumerate(schema.CHANNELS):
            cols[f"{group}_{c}_{unit}"] = a[:, i]
    cols["latched_fault"] = np.array([s.latched_fault for s in rows], dtype=object)
    cols["latched_fault_channel"] = np.array([s.latched_fault_channel for s in rows], dtype=object)
    cols["tick_compute_s"] = np.array([s.tick_compute_s for s in rows], dtype=float)
    cols["overruns"] = np.array([s.overruns for s in rows], dtype=np.int64)
    assert list(cols) == schema.CORE, "from_states must write _schema.CORE's columns in order"
    return Run(cols, dict(meta or {}, schema_version=schema.VERSION), "record()")
