"""Reader for flights stored as CSV (the simulator's output, or any CSV with the same columns).

A folder holds one CSV per flight with ``t`` (s) and the six rates (rad/s), optionally ``label``,
plus either the simulator's ``manifest.csv`` (one metadata row per flight, ``file`` names the CSV)
or a ``labels.csv`` (``file,fault_motor,fault_onset_s[,fault_severity]``). Labels come from the
file's ``label`` column when present, else from the labels row, else unknown (-1).

Content problems that the validation suite exists to judge (NaNs, bad time grid, wrong labels)
pass through to it untouched; only files that cannot be read as a flight at all are quarantined
here, each with its reason.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Iterable

import numpy as np
import pandas as pd

from pipeline.parallel import ParallelConfig, in_root, map_tasks
from pipeline.sources.table import (META_COLUMNS, SIGNALS, UNKNOWN_LABEL, IngestResult, as_table, concat,
                                    finite_or_none, onset_index)

MANIFEST = "manifest.csv"
LABELS = "labels.csv"
_SKIP = {MANIFEST, LABELS}


def read_labels(path: str | os.PathLike) -> pd.DataFrame:
    """Read a labels.csv (``file,fault_motor,fault_onset_s[,fault_severity]``); raises ValueError
    naming the file and the problem."""
    p = Path(path)
    try:
        df = pd.read_csv(p, dtype={"file": "string"})
    except pd.errors.EmptyDataError:
        return pd.DataFrame(columns=["file", "fault_motor", "fault_onset_s", "fault_severity"])
    except Exception as exc:  # unreadable / not CSV
        raise ValueError(f"{p}: cannot read labels: {exc}") from exc
    missing = {"file", "fault_motor"} - set(df.columns)
    if missing:
        raise ValueError(f"{p}: labels need columns file, fault_motor, fault_onset_s; missing {sorted(missing)}")
    if "fault_onset_s" not in df.columns:
        df["fault_onset_s"] = np.nan
    if "fault_severity" not in df.columns:
        df["fault_severity"] = np.nan
    bad = pd.to_numeric(df["fault_motor"], errors="coerce").isna()
    if bad.any():
        raise ValueError(f"{p}: fault_motor must be an integer (0 = healthy), row {int(np.argmax(bad)) + 2}")
    df["fault_motor"] = df["fault_motor"].astype(int)
    dup = df["file"][df["file"].duplicated()].tolist()
    if dup:
        raise ValueError(f"{p}: more than one row for {dup[0]}")
    return df


def _label_from_row(t: np.ndarray, fault_motor: int, onset: float) -> np.ndarray:
    lab = np.zeros(len(t), dtype=np.int8)
    if fault_motor > 0:
        if onset is None or not np.isfinite(onset):
            return np.full(len(t), UNKNOWN_LABEL, dtype=np.int8)
        lab[onset_index(t, onset):] = fault_motor
    return lab


def _read_csv_fast(path) -> pd.DataFrame:
    """pandas' pyarrow CSV reader (about twice as fast on long logs); anything it refuses is read
    again by the C reader, whose errors the callers turn into their messages."""
    try:
        return pd.read_csv(path, engine="pyarrow")
    except Exception:  # noqa: BLE001 -- malformed or unusual file: the reference reader decides
        return pd.read_csv(path)


def airborne_rows(df: pd.DataFrame, t: np.ndarray, meta: dict) -> tuple[np.ndarray | None, str]:
    """Which rows of a flight CSV are airborne, and from what: a column ``airborne`` (1/true in the
    air) or ``on_ground`` (1/true on the ground), else the metadata's ``liftoff_s`` (and
    ``landing_s``, s since the log start; the simulator's manifest has liftoff_s); (None, "") when
    the flight says nothing, and then all of it is used."""
    for col, air_when in (("airborne", True), ("on_ground", False)):
        if col in df.columns:
            v = df[col]
            if v.dtype == object:
                v = v.astype(str).str.strip().str.lower().map({"true": 1, "false": 0, "1": 1, "0": 0})
            v = pd.to_numeric(v, errors="coerce")
            if v.isna().any():
                raise ValueError(f"column {col} must hold 0/1 or true/false (row {int(np.argmax(v.isna().to_numpy())) + 2})")
            flag = v.to_numpy() != 0
            return (flag if air_when else ~flag), f"column {col}"
    lift, land = finite_or_none(meta.get("liftoff_s")), finite_or_none(meta.get("landing_s"))
    if lift is None and land is None:
        return None, ""
    air = np.ones(len(t), bool)
    if lift is not None:
        air &= t >= lift - 1e-9
    if land is not None:
        air &= t <= land + 1e-9
    return air, "liftoff_s/landing_s of the metadata"


def read_flight_csv(path: str | os.PathLike, meta_row: dict | None = None,
                    root: str | os.PathLike | None = None) -> tuple[pd.DataFrame, dict]:
    """One flight CSV -> (rows in the flight-table columns, metadata row). Raises ValueError with
    the reason when the file is not a usable flight CSV. ``root``: the folder a relative ``path``
    is read from (None: the working folder); the flight is named and reported by ``path``."""
    p = Path(path)
    try:
        df = _read_csv_fast(in_root(p, root))
    except pd.errors.EmptyDataError:
        raise ValueError("empty file")
    except (UnicodeDecodeError, pd.errors.ParserError) as exc:
        raise ValueError(f"not a CSV flight file: {str(exc).splitlines()[0][:200]}")
    if len(df) == 0:
        raise ValueError("no rows")
    missing = [c for c in ["t"] + SIGNALS if c not in df.columns]
    if missing:
        raise ValueError(f"missing columns {missing}")
    for c in ["t"] + SIGNALS:
        if df[c].dtype == object or str(df[c].dtype).startswith("string"):
            num = pd.to_numeric(df[c], errors="coerce")
            bad = num.isna() & df[c].notna()
            if bad.any():
                raise ValueError(f"column {c} has non-numeric values (row {int(np.argmax(bad.to_numpy())) + 2})")
            df[c] = num
    meta = dict(meta_row or {})
    fid = str(meta.get("flight_id") or p.stem)
    t = df["t"].to_numpy(dtype=np.float64)
    if "label" in df.columns:
        lab = pd.to_numeric(df["label"], errors="coerce")
        if lab.isna().any():
            raise ValueError(f"column label has missing or non-numeric values (row {int(np.argmax(lab.isna().to_numpy())) + 2})")
        label = lab.to_numpy()
        if np.any(label != np.round(label)) or np.any(np.abs(label) > 127):
            raise ValueError("column label must hold small integers")
        label = label.astype(np.int8)
    else:
        fm = meta.get("fault_motor")
        if fm is None or (isinstance(fm, float) and math.isnan(fm)):
            label = np.full(len(df), UNKNOWN_LABEL, dtype=np.int8)
        else:
            label = _label_from_row(t, int(fm), float(meta.get("fault_onset_s", np.nan)))
    out = pd.DataFrame({"flight_id": fid, "t": t, **{c: df[c].to_numpy(dtype=np.float32) for c in SIGNALS},
                        "label": label})
    air, source = airborne_rows(df, t, meta)
    if air is not None:
        if not air.any():
            raise ValueError(f"no airborne rows ({source})")
        out = out[air].reset_index(drop=True)
        meta["airborne_from"] = source
    meta.setdefault("source", "csv")
    meta.setdefault("airframe", "")
    meta.setdefault("n_motors", np.nan)
    meta.setdefault("fault_motor", np.nan if "fault_motor" not in meta else meta["fault_motor"])
    meta.setdefault("fault_onset_s", np.nan)
    meta.setdefault("fault_severity", np.nan)
    meta.setdefault("split", "")
    meta["flight_id"] = fid
    meta["file"] = str(p)
    return out, meta


def read_csv_folder(folder: str | os.PathLike, labels: pd.DataFrame | None = None,
                    default_meta: dict | None = None, parallel: ParallelConfig | None = None) -> IngestResult:
    """Every flight CSV in ``folder`` (not recursive). Metadata from ``manifest.csv`` when present,
    else from ``labels`` (a labels.csv frame; defaults to the folder's own labels.csv). The files
    are read one task each where ``parallel`` says (None: here)."""
    folder = Path(folder)
    if not folder.is_dir():
        return IngestResult.empty()
    quarantine: list[dict] = []
    manifest = None
    if (folder / MANIFEST).exists():
        try:
            manifest = pd.read_csv(folder / MANIFEST, dtype={"flight_id": "string", "file": "string", "split": "string"})
        except Exception as exc:
            quarantine.append({"file": str(folder / MANIFEST), "reason": f"unreadable manifest: {exc}"})
    if labels is None and (folder / LABELS).exists():
        try:
            labels = read_labels(folder / LABELS)
        except ValueError as exc:
            quarantine.append({"file": str(folder / LABELS), "reason": str(exc)})
    by_file: dict[str, dict] = {}
    if manifest is not None and "file" in manifest.columns:
        by_file = {str(r["file"]): {k: v for k, v in r.items() if not (isinstance(v, float) and math.isnan(v))
                                    or k in ("fault_onset_s", "fault_severity")}
                   for r in manifest.to_dict("records")}
    label_rows = {}
    if labels is not None and len(labels):
        label_rows = {Path(str(r["file"])).name: r for r in labels.to_dict("records")}
    return read_csv_files(sorted(p for p in folder.glob("*.csv") if p.name not in _SKIP), by_file, label_rows,
                          default_meta, quarantine, parallel)


def read_csv_files(paths: Iterable[Path], by_file: dict | None = None, label_rows: dict | None = None,
                   default_meta: dict | None = None, quarantine: list[dict] | None = None,
                   parallel: ParallelConfig | None = None) -> IngestResult:
    """Flight CSVs, one task each (where ``parallel`` says): metadata from ``by_file`` (manifest
    rows by file name), else ``label_rows`` (labels.csv rows by file name) over ``default_meta``.
    Unusable files go to ``quarantine`` (appended to the given list's copy) in the order of
    ``paths``."""
    paths = list(paths)
    root = os.getcwd()
    jobs = [(p, _meta_for(p, by_file, label_rows, default_meta), root) for p in paths]
    tables, metas = [], []
    quarantine = list(quarantine or [])
    for p, (df, m, reason) in zip(paths, map_tasks(read_csv_task, jobs, parallel)):
        if reason is not None:
            quarantine.append({"file": str(p), "reason": reason})
            continue
        tables.append(df)
        metas.append(m)
    if not tables:
        res = IngestResult.empty()
        res.quarantine = quarantine
        return res
    meta = pd.DataFrame(metas)
    for c in META_COLUMNS:
        if c not in meta.columns:
            meta[c] = np.nan
    return IngestResult(as_table(pd.concat(tables, ignore_index=True)), meta, quarantine)


def _meta_for(p: Path, by_file: dict | None, label_rows: dict | None, default_meta: dict | None) -> dict:
    """The metadata row a flight CSV starts from: its manifest row, else its labels row."""
    meta = dict(default_meta or {})
    meta.update((by_file or {}).get(p.name, {}))
    lr = (label_rows or {}).get(p.name)
    if lr is not None:
        meta.update({k: lr[k] for k in ("fault_motor", "fault_onset_s", "fault_severity") if k in lr})
    if not by_file or p.name not in by_file:
        meta.pop("flight_id", None)
    return meta


def read_csv_task(job: tuple[Path, dict, str | None]) -> tuple[pd.DataFrame | None, dict | None, str | None]:
    """One task of :func:`read_csv_files`: ``(path, meta row, root)`` -> ``(rows, meta, None)``,
    or ``(None, None, reason)`` when the file is not a usable flight CSV."""
    path, meta, root = job
    try:
        df, m = read_flight_csv(path, meta, root)
    except ValueError as exc:
        return None, None, str(exc)
    return df, m, None
