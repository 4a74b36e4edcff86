"""Ingest: raw folders (simulated CSV with manifest, real PX4 ULog / CSV with labels.csv) ->
one flight table and one metadata table. Unusable files are quarantined with their reason.

CSV flights are cut at data gaps with the same ``ingest.ulog`` values (``max_gap_s``,
``min_segment_s``) as ULog logs. :func:`ingest_checked` (what ``hexfdi ingest`` and ``hexfdi
score`` read through) adds the validate stage's suite on top: a flight that fails it is
quarantined with the suite's reason.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Iterable, Mapping

import numpy as np
import pandas as pd

from pipeline.common.parallel import ParallelConfig
from pipeline.sources.csv_flights import LABELS, read_csv_files, read_csv_folder, read_labels
from pipeline.sources.table import META_COLUMNS, IngestResult, SegmentRule, concat

ULOG_SUFFIXES = {".ulg", ".ulog"}


def _ulog_config(params: Mapping[str, Any] | None):
    from pipeline.sources.ulog import UlogConfig

    return UlogConfig.from_params(dict((params or {}).get("ulog") or {}))


def segment_rule(params: Mapping[str, Any] | None) -> SegmentRule:
    """Where flights of any source are cut: ``ingest.ulog.max_gap_s`` and ``min_segment_s`` (s)."""
    cfg = _ulog_config(params)
    return SegmentRule(max_gap_s=cfg.max_gap_s, min_segment_s=cfg.min_segment_s)


def _unmatched_label_rows(labels: pd.DataFrame, folder: Path) -> list[dict]:
    """Warnings for the rows of a folder's labels.csv that name no flight file in it."""
    here = {p.name for p in folder.iterdir() if p.is_file() and (p.suffix.lower() in ULOG_SUFFIXES
                                                                 or p.suffix.lower() == ".csv")}
    here |= {Path(n).stem for n in here}
    return [{"file": str(folder / LABELS), "warning": f"line {i + 2} ({name}) matches no flight file here"}
            for i, name in enumerate(Path(str(f)).name for f in labels["file"]) if name not in here]


def ingest_folder(folder: str | os.PathLike, params: Mapping[str, Any] | None = None,
                  labels: pd.DataFrame | None = None, parallel: ParallelConfig | None = None) -> IngestResult:
    """One folder: its CSV flights (manifest.csv or labels.csv for metadata) and its ULog files,
    each file read as one task where ``parallel`` says (None: here); the result is the same."""
    folder = Path(folder)
    if not folder.is_dir():
        return IngestResult.empty()
    quarantine: list[dict] = []
    warnings: list[dict] = []
    if labels is None and (folder / LABELS).exists():
        try:
            labels = read_labels(folder / LABELS)
        except ValueError as exc:
            quarantine.append({"file": str(folder / LABELS), "reason": str(exc)})
            labels = None
        else:
            warnings = _unmatched_label_rows(labels, folder)
    parts = [read_csv_folder(folder, labels, parallel=parallel, segments=segment_rule(params))]
    ulogs = sorted(p for p in folder.iterdir() if p.suffix.lower() in ULOG_SUFFIXES)
    if ulogs:
        from pipeline.sources.ulog import read_ulog_paths

        parts.append(read_ulog_paths(ulogs, _ulog_config(params), labels, parallel=parallel))
    res = concat(parts)
    res.quarantine = quarantine + res.quarantine
    res.warnings = warnings + res.warnings
    return res


def ingest_paths(paths: Iterable[str | os.PathLike], params: Mapping[str, Any] | None = None,
                 labels: pd.DataFrame | None = None, parallel: ParallelConfig | None = None) -> IngestResult:
    """Files and folders (as ``hexfdi ingest`` takes them), each file read as one task where
    ``parallel`` says (None: here)."""
    parts, loose_csv, loose_ulog, missing = [], [], [], []
    for p in map(Path, paths):
        if p.is_dir():
            parts.append(ingest_folder(p, params, labels, parallel))
        elif p.suffix.lower() in ULOG_SUFFIXES:
            loose_ulog.append(p)
        elif p.suffix.lower() == ".csv":
            loose_csv.append(p)
        elif not p.exists():
            missing.append({"file": str(p), "reason": "no such file or folder"})
        else:
            missing.append({"file": str(p), "reason": f"unknown file type {p.suffix!r} (expected .ulg or .csv)"})
    label_rows = {Path(str(r["file"])).name: r for r in labels.to_dict("records")} if labels is not None else {}
    if loose_csv:
        parts.append(read_csv_files(loose_csv, None, label_rows, parallel=parallel, segments=segment_rule(params)))
    if loose_ulog:
        from pipeline.sources.ulog import read_ulog_paths

        parts.append(read_ulog_paths(loose_ulog, _ulog_config(params), labels, parallel=parallel))
    res = concat(parts) if parts else IngestResult.empty()
    res.quarantine = missing + res.quarantine
    return res


def ingest_checked(paths: Iterable[str | os.PathLike], params: Mapping[str, Any] | None = None,
                   labels: pd.DataFrame | None = None, parallel: ParallelConfig | None = None,
                   validate: Any = None) -> IngestResult:
    """:func:`ingest_paths`, then the validate stage's suite on what was read
    (:func:`pipeline.prep.validation.keep_valid`): the result holds only the flights that pass, and
    every failing flight is in ``quarantine`` as ``{"file", "flight_id", "reason", "stage":
    "validate"}`` with the suite's reason. ``validate``: the params ``validate`` block or a
    :class:`~pipeline.prep.validation.ValidationConfig` (None: its defaults). The validation module,
    and through it Great Expectations (seconds), is imported only when this runs."""
    from pipeline.prep.validation import ValidationConfig, keep_valid

    cfg = validate if isinstance(validate, ValidationConfig) else ValidationConfig.from_params(validate)
    return keep_valid(ingest_paths(paths, params, labels, parallel), cfg)


def tidy_meta(meta: pd.DataFrame) -> pd.DataFrame:
    """Metadata with stable column order and Parquet-friendly types."""
    meta = meta.copy()
    for c in META_COLUMNS:
        if c not in meta.columns:
            meta[c] = np.nan
    for c in ("n_motors", "fault_motor", "fault_onset_s", "fault_severity"):
        meta[c] = pd.to_numeric(meta[c], errors="coerce").astype("float64")
    for c in meta.columns:
        if c not in ("n_motors", "fault_motor", "fault_onset_s", "fault_severity") and meta[c].dtype == object:
            meta[c] = meta[c].map(lambda v: "" if v is None or (isinstance(v, float) and np.isnan(v)) else str(v))
    rest = sorted(c for c in meta.columns if c not in META_COLUMNS)
    return meta[META_COLUMNS + rest].sort_values("flight_id").reset_index(drop=True)
