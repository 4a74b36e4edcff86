"""Reader for flights stored as CSV (the simulator's output, or any CSV with the same columns).

A folder holds one CSV per flight with ``t`` (s, strictly increasing) and the six rates (rad/s),
optionally ``label``, plus either a ``manifest.csv`` (one metadata row per flight) or a
``labels.csv`` (``file,fault_motor,fault_onset_s[,fault_severity]``), or both (labels.csv wins
for the fault columns).

Manifest rows match a CSV by ``file`` (its name; the simulator writes it), or, in a row without
``file``, by ``flight_id`` equal to the file stem. A row that matches no file, a file that no row
matches, and a manifest that matches nothing at all are reported as warnings naming them; rows
naming another reader's logs (``.ulg``) are left to it.

Labels: the rows' labels come from the file's ``label`` column when present, else from the
metadata's fault_motor and fault_onset_s, else unknown (-1). Where no metadata gives the fault
motor, the ``label`` column gives it and the onset (the first non-zero label and its ``t``; a
first non-zero label of -1 leaves the flight unknown); a faulty flight whose metadata lacks the
onset takes it from the first row labelled with that motor. ``label_source`` in the metadata
says which: ``manifest.csv``, ``labels.csv``, ``label column`` (``..., onset from the label
column`` when only the onset came from it), ``metadata`` (a row given by the caller) or ``none``.

Time: a file whose ``t`` is not strictly increasing (backwards or repeated) is refused, never
reordered. The airborne part is kept (:func:`airborne_rows`), and the flight is cut into segments
as the ULog reader cuts logs (:func:`pipeline.sources.table.split_segments` with the
``ingest.ulog`` values ``max_gap_s`` and ``min_segment_s``): a step longer than ``max_gap_s`` or a
stretch on the ground ends a segment; segments are named ``<flight_id>-seg1``, ``-seg2``, ...;
pieces of a cut flight shorter than ``min_segment_s`` are dropped; each cut and drop is a warning.
A segment that ends before a faulty flight's onset is healthy (fault_motor 0, no onset).

Content problems that the validation suite exists to judge (NaNs, a time step that is not 20 ms,
rates out of range, wrong labels) pass through to it untouched; only files that cannot be read
as a flight at all are quarantined here, each with its reason.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Iterable

import numpy as np
import pandas as pd

from pipeline.common.parallel import ParallelConfig, in_root, map_tasks
from pipeline.sources.table import (
    META_COLUMNS,
    SIGNALS,
    UNKNOWN_LABEL,
    IngestResult,
    SegmentRule,
    as_table,
    drop_short_segments,
    ends_before_onset,
    finite_or_none,
    onset_index,
    segment_ids,
    split_segments,
)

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

    def first_row(bad) -> int:               # the file's line number: the header is line 1
        return int(np.argmax(np.asarray(bad))) + 2

    no_file = df["file"].isna() | (df["file"].fillna("").str.strip() == "")
    if no_file.any():
        raise ValueError(f"{p}: every row needs a file, row {first_row(no_file)} has none")
    motor = pd.to_numeric(df["fault_motor"], errors="coerce")
    bad = motor.isna() | (motor != np.round(motor)) | (motor < -1)
    if bad.any():
        raise ValueError(f"{p}: fault_motor must be an integer (0 = healthy, 1..N the failed motor, -1 unknown), "
                         f"row {first_row(bad)} has {str(df['fault_motor'].iloc[first_row(bad) - 2])!r}")
    df["fault_motor"] = motor.astype(int)
    for col in ("fault_onset_s", "fault_severity"):
        value = pd.to_numeric(df[col], errors="coerce")
        bad = (value.isna() & df[col].notna()) | ~np.isfinite(value.fillna(0.0))
        if bad.any():
            raise ValueError(f"{p}: {col} must be a number or empty, row {first_row(bad)} has "
                             f"{str(df[col].iloc[first_row(bad) - 2])!r}")
        df[col] = value.astype(float)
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


def labels_from_column(t: np.ndarray, label: np.ndarray) -> tuple[float | None, float | None]:
    """(fault_motor, fault_onset_s) that a flight's label column gives: (0, None) when every label
    is 0; the first non-zero label and its t (s) when that label names a motor; (None, None)
    (unknown) when it is -1 or there are no rows."""
    nz = np.flatnonzero(np.asarray(label) != 0)
    if not len(label):
        return None, None
    if not len(nz):
        return 0.0, None
    first = int(label[nz[0]])
    return (float(first), float(t[nz[0]])) if first > 0 else (None, None)


def check_increasing(t: np.ndarray) -> None:
    """Raise ValueError naming the first offending step (its lines in the file, the header being
    line 1) when t (s) is not strictly increasing; rows are never reordered. NaN times are left
    to the validation suite."""
    bad = np.flatnonzero(np.diff(t) <= 0)
    if len(bad):
        i = int(bad[0])
        what = "repeats" if t[i + 1] == t[i] else "goes back to"
        raise ValueError(f"t is not strictly increasing: line {i + 3} {what} t={t[i + 1]:.6g} s after "
                         f"t={t[i]:.6g} s on line {i + 2} ({len(bad)} such step{'s' if len(bad) > 1 else ''}); "
                         "rows are not reordered")


def _read_csv_fast(path) -> pd.DataFrame:
    """pandas' pyarrow CSV reader (about twice as fast on long logs); anything it refuses is read
    again by the C reader, whose errors the callers turn into their messages."""
    try:
        return pd.read_csv(path, engine="pyarrow")
    except Exception:  # noqa: BLE001 -- malformed or unusual file: the reference reader decides
        return pd.read_csv(path)


def _flag_column(df: pd.DataFrame, col: str) -> np.ndarray:
    """A 0/1 or true/false column as booleans; ValueError naming the column and the first bad row."""
    v = df[col]
    if v.dtype == object:
        v = v.astype(str).str.strip().str.lower().map({"true": 1, "false": 0, "1": 1, "0": 0})
    v = pd.to_numeric(v, errors="coerce")
    if v.isna().any():
        raise ValueError(f"column {col} must hold 0/1 or true/false (row {int(np.argmax(v.isna().to_numpy())) + 2})")
    return v.to_numpy() != 0


def airborne_rows(df: pd.DataFrame, t: np.ndarray, meta: dict) -> tuple[np.ndarray | None, str]:
    """Which rows of a flight CSV are airborne, and from what: a column ``airborne`` (1/true in the
    air) or ``on_ground`` (1/true on the ground), else the metadata's ``liftoff_s`` (and
    ``landing_s``, s since the log start; the simulator's manifest has liftoff_s); (None, "") when
    the flight says nothing, and then all of it is used. A column ``usable`` (0/1, the monitor's
    log: a sample whose inputs were stale, slow or missing is 0) also takes its 0 rows out, so they
    end a segment as a stretch on the ground does."""
    air, source = _airborne_rows(df, t, meta)
    if "usable" in df.columns:
        usable = _flag_column(df, "usable")
        return (usable if air is None else air & usable), (f"{source} and column usable" if source else "column usable")
    return air, source


def _airborne_rows(df: pd.DataFrame, t: np.ndarray, meta: dict) -> tuple[np.ndarray | None, str]:
    for col, air_when in (("airborne", True), ("on_ground", False)):
        if col in df.columns:
            flag = _flag_column(df, col)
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


def read_flight_csv(path: str | os.PathLike, meta_row: dict | None = None, root: str | os.PathLike | None = None,
                    segments: SegmentRule | None = None) -> tuple[pd.DataFrame, list[dict], list[str]]:
    """One flight CSV -> (rows in the flight-table columns, one metadata row per segment,
    warnings). Raises ValueError with the reason when the file is not a usable flight CSV (among
    others when ``t`` is not strictly increasing). ``root``: the folder a relative ``path`` is read
    from (None: the working folder); the flight is named and reported by ``path``. ``segments``:
    where the flight is cut (None: :class:`SegmentRule` defaults); see the module docstring."""
    p = Path(path)
    rule = segments or SegmentRule()
    df = _read_flight_frame(p, root)
    meta = dict(meta_row or {})
    fid = str(meta.get("flight_id") or p.stem)
    t = df["t"].to_numpy(dtype=np.float64)
    check_increasing(t)
    label, source = _flight_labels(df, t, meta)
    out = pd.DataFrame({"flight_id": fid, "t": t, **{c: df[c].to_numpy(dtype=np.float32) for c in SIGNALS},
                        "label": label})
    kept, notes = _airborne_segments(df, t, meta, rule)
    meta.setdefault("source", "csv")
    meta.setdefault("airframe", "")
    meta.setdefault("n_motors", np.nan)
    meta.setdefault("fault_motor", np.nan)
    meta.setdefault("fault_onset_s", np.nan)
    meta.setdefault("fault_severity", np.nan)
    meta.setdefault("split", "")
    meta["label_source"] = source
    meta["file"] = str(p)
    rows, metas = _segment_rows(out, t, fid, kept, meta)
    return rows, metas, notes


def _read_flight_frame(p: Path, root: str | os.PathLike | None) -> pd.DataFrame:
    """The CSV's frame, with ``t`` and the six rates numeric; ValueError when the file is empty,
    not a CSV, has no rows, lacks one of those columns or holds a non-numeric value in one."""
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
        if not pd.api.types.is_numeric_dtype(df[c]):     # object, string or pandas 3's str: text in the column
            num = pd.to_numeric(df[c], errors="coerce")
            bad = num.isna() & df[c].notna()
            if bad.any():
                raise ValueError(f"column {c} has non-numeric values (row {int(np.argmax(bad.to_numpy())) + 2})")
            df[c] = num
    return df


def _flight_labels(df: pd.DataFrame, t: np.ndarray, meta: dict) -> tuple[np.ndarray, str]:
    """The rows' labels (int8, one per row) and the label source (see the module docstring), from
    the ``label`` column, else the metadata's fault_motor and fault_onset_s (s), else unknown (-1).
    Where the column gives the fault motor or the onset, they are written into ``meta``."""
    fault_motor = finite_or_none(meta.get("fault_motor"))
    source = (meta.get("label_source") or "metadata") if fault_motor is not None else "none"
    if "label" in df.columns:
        label = _label_column(df)
        if fault_motor is None:
            fault_motor, onset = labels_from_column(t, label)
            if fault_motor is not None:
                meta["fault_motor"] = fault_motor
                meta["fault_onset_s"] = np.nan if onset is None else onset
                source = "label column"
        elif fault_motor > 0 and finite_or_none(meta.get("fault_onset_s")) is None:
            first = np.flatnonzero(label == fault_motor)
            if len(first):
                meta["fault_onset_s"] = float(t[first[0]])
                source = f"{source}, onset from the label column"
    elif fault_motor is None:
        label = np.full(len(df), UNKNOWN_LABEL, dtype=np.int8)
    else:
        label = _label_from_row(t, int(fault_motor), float(meta.get("fault_onset_s", np.nan)))
    return label, source


def _label_column(df: pd.DataFrame) -> np.ndarray:
    """The ``label`` column as int8, one per row; ValueError on a missing or non-numeric value or
    one that is not a small integer."""
    lab = pd.to_numeric(df["label"], errors="coerce")
    if lab.isna().any():
        raise ValueError("column label has missing or non-numeric values "
                         f"(row {int(np.argmax(lab.isna().to_numpy())) + 2})")
    label = lab.to_numpy()
    if np.any(label != np.round(label)) or np.any(np.abs(label) > 127):
        raise ValueError("column label must hold small integers")
    return label.astype(np.int8)


def _airborne_segments(df: pd.DataFrame, t: np.ndarray, meta: dict, rule: SegmentRule
                       ) -> tuple[list[np.ndarray], list[str]]:
    """The row positions of each segment kept (airborne, cut at gaps, at least min_segment_s long)
    and the notes on the cuts and drops; ValueError when no row is airborne or no segment is kept.
    Writes ``airborne_from`` into ``meta`` when the flight says which rows are airborne."""
    air, air_source = airborne_rows(df, t, meta)
    if air is not None:
        if not air.any():
            raise ValueError(f"no airborne rows ({air_source})")
        meta["airborne_from"] = air_source
    runs, notes = split_segments(t, air, rule, left_out=f"not airborne ({air_source})")
    kept, dropped = drop_short_segments(runs, t, rule)
    notes += dropped
    if not kept:
        raise ValueError(f"split into {len(runs)} segments, none of at least min_segment_s={rule.min_segment_s:g} s "
                         f"({'; '.join(notes)})")
    return kept, notes


def _segment_rows(out: pd.DataFrame, t: np.ndarray, fid: str, kept: list[np.ndarray], meta: dict
                  ) -> tuple[pd.DataFrame, list[dict]]:
    """The kept segments' rows, named ``<fid>-seg1``, ... when cut, and one metadata row each
    (``meta`` with the segment's flight_id; healthy when it ends before the fault onset)."""
    parts, metas = [], []
    for sid, r in zip(segment_ids(fid, len(kept)), kept):
        m = {**meta, "flight_id": sid}
        if ends_before_onset(m["fault_motor"], m["fault_onset_s"], float(t[r[-1]])):
            m.update(fault_motor=0.0, fault_onset_s=np.nan, fault_severity=np.nan)  # the fault comes after it
        parts.append(out.iloc[r].assign(flight_id=sid))
        metas.append(m)
    rows = pd.concat(parts, ignore_index=True)
    return rows, metas


def _text(v) -> str | None:
    """A manifest cell as stripped text, or None when empty or missing."""
    if v is None or (not isinstance(v, str) and pd.isna(v)):
        return None
    v = str(v).strip()
    return v or None


def _meta_row(record: dict) -> dict:
    """A manifest row without its empty cells (fault_onset_s and fault_severity stay, as NaN)."""
    return {k: v for k, v in record.items()
            if k in ("fault_onset_s", "fault_severity") or not (v is None or (not isinstance(v, str) and pd.isna(v)))}


def match_manifest(manifest: pd.DataFrame, files: list[Path], path: Path, others: Iterable[str] = ()
                   ) -> tuple[dict[str, dict], dict[str, str], list[dict], list[dict]]:
    """Match manifest rows to flight CSVs: a row with ``file`` matches the CSV of that name (or
    stem, when ``file`` has no suffix); a row without it matches the CSV whose stem is its
    ``flight_id``. Rows naming ``others`` (other files of the folder, e.g. ULog logs, by name or
    stem) are left out.

    Returns (metadata row by CSV name, reason by CSV name for CSVs that several rows match,
    warnings, quarantine entries). Warnings name the manifest row (by its line in the file, the
    header being line 1) that matches no CSV, and the CSV that no row matches; when no row
    matches any CSV, one warning says so instead. A manifest with neither a ``file`` nor a
    ``flight_id`` column is quarantined.
    """
    if not {"file", "flight_id"} & set(map(str, manifest.columns)):
        return {}, {}, [], [{"file": str(path), "reason": "manifest has neither a file nor a flight_id column, "
                                                          "so no row can be matched to a flight CSV: not used"}]
    names = {q.name for q in files}
    stems = {q.stem: q.name for q in files}
    other = set(others) | {Path(o).stem for o in others}
    records = manifest.to_dict("records")
    hits: dict[str, list[int]] = {}
    unmatched: list[str] = []
    warnings: list[dict] = []
    for i, rec in enumerate(records):
        f, fid = _text(rec.get("file")), _text(rec.get("flight_id"))
        if f is not None:
            name = Path(f).name
            target = name if name in names else stems.get(name) if not Path(name).suffix else None
            what = f"file {f}"
        elif fid is not None:
            name, target, what = fid, stems.get(fid), f"flight_id {fid}"
        else:
            warnings.append({"file": str(path), "warning": f"line {i + 2} has neither file nor flight_id: ignored"})
            continue
        if target is not None:
            hits.setdefault(target, []).append(i)
        elif name not in other:
            unmatched.append(f"line {i + 2} ({what})")
    rows: dict[str, dict] = {}
    conflicts: dict[str, str] = {}
    for name, idx in hits.items():
        if len(idx) > 1:
            conflicts[name] = (f"{path} lines {', '.join(str(i + 2) for i in idx)} all match this file: "
                               "its metadata is ambiguous")
        else:
            rows[name] = _meta_row(records[idx[0]])
    if unmatched and not hits:
        found = f"the CSV files here ({', '.join(sorted(names)[:3])}{', ...' if len(names) > 3 else ''})" \
            if names else "no CSV file here"
        warnings.append({"file": str(path),
                         "warning": f"none of its {len(unmatched)} rows matches a flight CSV by file or by flight_id = "
                                    f"file stem (e.g. {', '.join(unmatched[:3])}; {found}): the flights are read "
                                    "without its metadata"})
        return rows, conflicts, warnings, []
    warnings += [{"file": str(path), "warning": f"{u} matches no flight CSV here"} for u in unmatched]
    warnings += [{"file": str(q), "warning": f"no row of {path} matches this file (by file, or flight_id = "
                                             f"{q.stem}): read without manifest metadata"}
                 for q in files if q.name not in hits]
    return rows, conflicts, warnings, []


def read_csv_folder(folder: str | os.PathLike, labels: pd.DataFrame | None = None,
                    default_meta: dict | None = None, parallel: ParallelConfig | None = None,
                    segments: SegmentRule | None = None) -> IngestResult:
    """Every flight CSV in ``folder`` (not recursive). Metadata from ``manifest.csv`` rows (see
    :func:`match_manifest`) and from ``labels`` (a labels.csv frame; defaults to the folder's own
    labels.csv), which wins for the fault columns. The files are read one task each where
    ``parallel`` says (None: here); ``segments``: where flights are cut (see the module docstring)."""
    folder = Path(folder)
    if not folder.is_dir():
        return IngestResult.empty()
    quarantine: list[dict] = []
    warnings: list[dict] = []
    files = sorted(p for p in folder.glob("*.csv") if p.name not in _SKIP and p.is_file())
    by_file: dict[str, dict] = {}
    if (folder / MANIFEST).exists():
        try:
            manifest = pd.read_csv(folder / MANIFEST, dtype={"flight_id": "string", "file": "string", "split": "string"})
        except Exception as exc:
            quarantine.append({"file": str(folder / MANIFEST), "reason": f"unreadable manifest: {exc}"})
        else:
            others = [q.name for q in folder.iterdir() if q.is_file() and q.suffix.lower() != ".csv"]
            by_file, conflicts, warn, bad = match_manifest(manifest, files, folder / MANIFEST, others)
            warnings += warn
            quarantine += bad
            quarantine += [{"file": str(q), "reason": conflicts[q.name]} for q in files if q.name in conflicts]
            files = [q for q in files if q.name not in conflicts]
    if labels is None and (folder / LABELS).exists():
        try:
            labels = read_labels(folder / LABELS)
        except ValueError as exc:
            quarantine.append({"file": str(folder / LABELS), "reason": str(exc)})
    label_rows = {}
    if labels is not None and len(labels):
        label_rows = {Path(str(r["file"])).name: r for r in labels.to_dict("records")}
    res = read_csv_files(files, by_file, label_rows, default_meta, quarantine, parallel, segments)
    res.warnings = warnings + res.warnings
    return res


def read_csv_files(paths: Iterable[Path], by_file: dict | None = None, label_rows: dict | None = None,
                   default_meta: dict | None = None, quarantine: list[dict] | None = None,
                   parallel: ParallelConfig | None = None, segments: SegmentRule | None = None) -> IngestResult:
    """Flight CSVs, one task each (where ``parallel`` says): metadata from ``by_file`` (manifest
    rows by file name) and ``label_rows`` (labels.csv rows by file name or stem) over
    ``default_meta``. Unusable files go to ``quarantine`` (appended to the given list's copy) in
    the order of ``paths``, and so does a file whose flight id an earlier file already gave;
    what the reader notes (cuts, dropped segments) goes to ``warnings`` naming the file."""
    paths = list(paths)
    root = os.getcwd()
    jobs = [(p, _meta_for(p, by_file, label_rows, default_meta), root, segments) for p in paths]
    tables, metas, warnings = [], [], []
    quarantine = list(quarantine or [])
    ids: dict[str, str] = {}
    for p, (df, ms, notes, reason) in zip(paths, map_tasks(read_csv_task, jobs, parallel)):
        if reason is not None:
            quarantine.append({"file": str(p), "reason": reason})
            continue
        taken = [m["flight_id"] for m in ms if m["flight_id"] in ids]
        if taken:
            quarantine.append({"file": str(p), "reason": f"flight id {taken[0]} already taken by {ids[taken[0]]}"})
            continue
        ids.update((m["flight_id"], str(p)) for m in ms)
        tables.append(df)
        metas.extend(ms)
        warnings.extend({"file": str(p), "warning": n} for n in notes)
    if not tables:
        res = IngestResult.empty()
        res.quarantine, res.warnings = quarantine, warnings
        return res
    meta = pd.DataFrame(metas)
    for c in META_COLUMNS:
        if c not in meta.columns:
            meta[c] = np.nan
    return IngestResult(as_table(pd.concat(tables, ignore_index=True)), meta, quarantine, warnings)


def _meta_for(p: Path, by_file: dict | None, label_rows: dict | None, default_meta: dict | None) -> dict:
    """The metadata row a flight CSV starts from: its manifest row, then its labels row's fault
    columns, with ``label_source`` naming the one that gave fault_motor."""
    meta = dict(default_meta or {})
    row = (by_file or {}).get(p.name)
    if row is not None:
        meta.update(row)
        if finite_or_none(row.get("fault_motor")) is not None:
            meta["label_source"] = MANIFEST
    else:
        meta.pop("flight_id", None)
    rows = label_rows or {}
    lr = rows.get(p.name, rows.get(p.stem))
    if lr is not None:
        meta.update({k: lr[k] for k in ("fault_motor", "fault_onset_s", "fault_severity") if k in lr})
        meta["label_source"] = LABELS
    return meta


def read_csv_task(job: tuple) -> tuple[pd.DataFrame | None, list[dict] | None, list[str] | None, str | None]:
    """One task of :func:`read_csv_files`: ``(path, meta row, root, segment rule)`` -> ``(rows,
    metadata rows, warnings, None)``, or ``(None, None, None, reason)`` when the file is not a
    usable flight CSV."""
    path, meta, root, segments = job
    try:
        df, ms, notes = read_flight_csv(path, meta, root, segments)
    except ValueError as exc:
        return None, None, None, str(exc)
    return df, ms, notes, None
