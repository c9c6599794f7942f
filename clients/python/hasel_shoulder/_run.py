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
        `meta_json`; `recording`: where the run was read from). A file at `path` that is not HDF5
        is refused, never overwritten. Returns the path."""
        try:
            import h5py
        except ImportError as e:
            raise ImportError("Run.to_hdf5() needs h5py: apt-get install python3-h5py (Debian), or "
                              "pip install h5py in a venv") from e
        if os.path.exists(path):
            with open(path, "rb") as f:
                if f.read(8) != b"\x89HDF\r\n\x1a\n":
                    raise RecordingError(f"{path}: exists and is not an HDF5 file: not overwritten (an outside "
                                         f"test exported a run over its own state.csv)")
        with h5py.File(path, "w") as f:
            # meta.json's keys first, then this file's own, which no key of meta.json may shadow.
            for k, v in self.meta.items():
                f.attrs[k] = v if isinstance(v, (int, float, str, bool)) else json.dumps(v)
            f.attrs["schema_version"] = int(self.meta.get("schema_version", schema.VERSION))
            f.attrs["meta_json"] = json.dumps(self.meta)
            f.attrs["recording"] = self.source  # where it was read from
            g = f.create_group("ticks")
            for name, col in self._columns.items():
                if col.dtype.kind in "OU":
                    g.create_dataset(name, data=np.array(col, dtype=object), dtype=h5py.string_dtype())
                else:
                    g.create_dataset(name, data=col, compression="gzip", compression_opts=4)
        return path


def _typed(path: str, name: str, values: List[str]) -> np.ndarray:
    """A column as its schema type. A cell that does not read as that type is a RecordingError
    naming the file, the line, the column and the cell (an outside test: one bad number turned the
    whole column into text, and the plot then died on it)."""
    def bad(i: int, why: str):
        raise RecordingError(f"{path}: line {i + 2}: {name} = {values[i]!r} {why}")
    if name in schema.STRINGS:
        return np.array(values, dtype=object)
    if name in schema.BOOLEANS:
        for i, v in enumerate(values):
            if v not in ("0", "1"):
                bad(i, "is not 0 or 1")
        return np.array([v == "1" for v in values], dtype=bool)
    if name in schema.INTEGERS:
        out = np.empty(len(values), dtype=np.int64)
        for i, v in enumerate(values):
            try:
                out[i] = int(v)
            except (ValueError, OverflowError):
                bad(i, "is not an integer")
        return out
    known = name in _SCHEMA_COLUMNS
    out = np.empty(len(values), dtype=float)
    for i, v in enumerate(values):
        try:
            out[i] = float(v) if v != "" else np.nan
        except ValueError:
            if known:
                bad(i, "is not a number")
            return np.array(values, dtype=object)  # a column this reader does not know: as text
    return out


_SCHEMA_COLUMNS = frozenset(schema.CORE + schema.SIMULATION + schema.LIVE)


def read_csv(path: str, meta: Optional[dict] = None) -> Run:
    """A state.csv (shoulderd, `shoulderctl stream`) or a shoulder-sim run file, schema 1 or 2."""
    meta = meta if meta is not None else {}
    if not isinstance(meta, dict):
        raise RecordingError(f"{path}: its metadata is a JSON {type(meta).__name__}, not an object")
    version = meta.get("schema_version")
    if version is not None and not (type(version) is int and 1 <= version <= schema.VERSION):
        raise RecordingError(f"{path}: schema_version {version!r} in its metadata: this reader knows the "
                             f"integers 1 to {schema.VERSION} (a newer one: upgrade hasel_shoulder)")
    try:
        with open(path, newline="", encoding="utf-8") as f:
            lines = list(csv.reader(f))
    except UnicodeDecodeError as e:
        raise RecordingError(f"{path}: not a hasel-shoulder recording: not UTF-8 text ({e.reason} at byte "
                             f"{e.start})") from e
    except csv.Error as e:
        raise RecordingError(f"{path}: not CSV: {e}") from e
    header = lines[0] if lines else None
    if not header:
        raise RecordingError(f"{path}: empty: no header row")
    if "reference_x_mm" in header:
        names = header
    elif "ref_x_mm" in header:  # schema 1: before issue 15
        names = [schema.v2_name(h) for h in header]
    else:
        raise RecordingError(f"{path}: not a hasel-shoulder recording: its header has neither reference_x_mm "
                             f"(schema {schema.VERSION}) nor ref_x_mm (schema 1); it starts {','.join(header[:4])}")
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise RecordingError(f"{path}: the header names {', '.join(dup)} twice")
    rows = lines[1:]
    # Only the last row may be cut short: a writer killed mid-line (shoulderd flushes whole rows,
    # docs/SERVICE.md). A short or blank row anywhere else is damage, not an end, and is refused
    # rather than silently dropping every row after it (an outside test).
    if rows and len(rows[-1]) < len(names):
        rows = rows[:-1]
    data: List[List[str]] = [[] for _ in names]
    for n, row in enumerate(rows, start=2):
        if len(row) != len(names):
            raise RecordingError(f"{path}: line {n} has {len(row)} fields, the header {len(names)}")
        for col, v in zip(data, row):
            col.append(v)
    return Run({name: _typed(path, name, col) for name, col in zip(names, data)}, meta, path)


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
    """The run's two files into a temporary directory, read, and the directory removed: nothing
    is left behind, a failed download included (an outside test found copies piling up in /tmp)."""
    import tempfile
    with tempfile.TemporaryDirectory(prefix="hasel-run-") as tmp:
        d = os.path.join(tmp, run_id)
        os.makedirs(d)
        shoulder.download_run(run_id, os.path.join(d, "state.csv"), "state.csv")
        shoulder.download_run(run_id, os.path.join(d, "meta.json"), "meta.json")
        run = read_csv(os.path.join(d, "state.csv"), _meta_beside(os.path.join(d, "state.csv")))
    run.source = f"run {run_id} from shoulderd at {shoulder.target}"
    return run.to_pandas() if frame else run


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
