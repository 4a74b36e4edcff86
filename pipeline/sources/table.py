"""The flight table: the contract between the sources and the rest of the pipeline (DESIGN.md).

One row per 50 Hz step, one flight per ``flight_id``:

    flight_id  string   stable id (file stem for logs, ``sim-<seed>-<n>`` for simulated flights)
    t          float64  seconds since the flight's start, uniform 50 Hz grid
    roll_rate, pitch_rate, yaw_rate            float32  measured body rates, rad/s, FRD
    roll_rate_sp, pitch_rate_sp, yaw_rate_sp   float32  rate setpoints, rad/s
    label      int8     0 healthy; i = motor i failed at or before t; -1 unknown

Per-flight metadata is a second table (one row per flight) with at least META_COLUMNS.
Readers return an :class:`IngestResult`; files they cannot use go to ``quarantine`` with the
reason, never silently dropped. Where a log is cut into several flights (data gaps, stretches on
the ground) is :class:`SegmentRule` with :func:`split_segments` and :func:`drop_short_segments`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

RATES = ["roll_rate", "pitch_rate", "yaw_rate"]
SETPOINTS = ["roll_rate_sp", "pitch_rate_sp", "yaw_rate_sp"]
SIGNALS = RATES + SETPOINTS  # the six model inputs, rad/s
TABLE_COLUMNS = ["flight_id", "t"] + SIGNALS + ["label"]
TABLE_DTYPES = {"flight_id": "string", "t": "float64", **{c: "float32" for c in SIGNALS}, "label": "int8"}
META_COLUMNS = ["flight_id", "source", "airframe", "n_motors", "fault_motor", "fault_onset_s", "fault_severity",
                "split", "file"]
UNKNOWN_LABEL = -1


@dataclass
class IngestResult:
    """What a reader gives back: the rows, one metadata row per flight, and the rejects.

    quarantine: list of {"file": path, "reason": text} for inputs that could not be used; an
        entry for one flight of a file also names its "flight_id" (and "stage": "validate" when
        the validation suite failed it).
    warnings: list of {"file": path, "warning": text} for inputs used with a caveat.
    """

    table: pd.DataFrame
    meta: pd.DataFrame
    quarantine: list[dict] = field(default_factory=list)
    warnings: list[dict] = field(default_factory=list)

    @staticmethod
    def empty() -> "IngestResult":
        return IngestResult(empty_table(), pd.DataFrame(columns=META_COLUMNS))


def finite_or_none(x) -> float | None:
    """A metadata value as a finite float, or None (missing, NaN, inf or not a number)."""
    try:
        v = float(x)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def empty_table() -> pd.DataFrame:
    return pd.DataFrame({c: pd.Series(dtype=d) for c, d in TABLE_DTYPES.items()})[TABLE_COLUMNS]


def as_table(df: pd.DataFrame) -> pd.DataFrame:
    """Columns in contract order and dtypes (raises KeyError naming a missing column)."""
    missing = [c for c in TABLE_COLUMNS if c not in df.columns]
    if missing:
        raise KeyError(f"flight table misses columns {missing}")
    out = df[TABLE_COLUMNS].copy()
    for c, d in TABLE_DTYPES.items():
        out[c] = out[c].astype(d)
    return out.reset_index(drop=True)


def concat(results: list[IngestResult]) -> IngestResult:
    """Merge several readers' results. Flight ids stay unique: a flight whose id an earlier
    result already holds is left out and quarantined, naming both files."""
    tables, metas, taken = [], [], {}
    clashes: list[dict] = []
    for r in results:
        meta = r.meta
        if len(meta):
            ids = meta["flight_id"].astype(str)
            dup = ids.isin(list(taken)).to_numpy()
            for m in meta[dup].to_dict("records"):
                fid = str(m["flight_id"])
                clashes.append({"file": str(m.get("file", "")), "flight_id": fid,
                                "reason": f"flight id {fid} already taken by {taken[fid]}"})
            if dup.any():
                meta = meta[~dup]
                keep = set(meta["flight_id"].astype(str))
                tables.append(r.table[r.table["flight_id"].astype(str).isin(keep)])
            else:
                tables.append(r.table)
            files = meta["file"].astype(str) if "file" in meta.columns else pd.Series("", index=meta.index)
            taken.update(zip(meta["flight_id"].astype(str), files))
            metas.append(meta)
    tables = [t for t in tables if len(t)]
    metas = [m for m in metas if len(m)]
    table = as_table(pd.concat(tables, ignore_index=True)) if tables else empty_table()
    meta = pd.concat(metas, ignore_index=True) if metas else pd.DataFrame(columns=META_COLUMNS)
    return IngestResult(table, meta.reset_index(drop=True),
                        [q for r in results for q in r.quarantine] + clashes, [w for r in results for w in r.warnings])


def onset_index(t: np.ndarray, onset_s: float) -> int:
    """Index of the first step at or after the onset (len(t) when the onset is past the end)."""
    return int(np.searchsorted(t, onset_s - 1e-9, side="left"))


# ------------------------------------------------------------------------------- segments

@dataclass(frozen=True)
class SegmentRule:
    """Where a flight is cut into segments (the ``ingest.ulog`` values ``max_gap_s`` and
    ``min_segment_s``, which every reader shares).

    max_gap_s: a step between two consecutive kept rows longer than this (s) ends a segment.
    min_segment_s: when a flight is cut, pieces shorter than this (s, first to last t) are
        dropped with a warning.
    """

    max_gap_s: float = 0.2
    min_segment_s: float = 2.0           # params.yaml ingest.ulog


def split_segments(t: np.ndarray, keep: np.ndarray | None, rule: SegmentRule,
                   left_out: str = "rows left out") -> tuple[list[np.ndarray], list[str]]:
    """Cut one flight's rows into runs of consecutive kept rows whose t steps (s) are at most
    ``rule.max_gap_s``. ``keep``: rows to use (None: all); rows not kept between two kept ones
    also end a run, and ``left_out`` says what they are (e.g. "not airborne").

    Returns (row positions of every run, in time order; one note per cut naming the times either
    side and why). :func:`drop_short_segments` then applies ``rule.min_segment_s``.
    """
    t = np.asarray(t, dtype=np.float64)
    idx = np.arange(len(t)) if keep is None else np.flatnonzero(np.asarray(keep, dtype=bool))
    if not len(idx):
        return [], []
    gap = np.diff(t[idx]) > rule.max_gap_s
    hole = np.diff(idx) != 1
    cuts = np.flatnonzero(gap | hole)
    notes = []
    for c in cuts:
        a, b = idx[c], idx[c + 1]
        why = (f"{left_out} ({b - a - 1} rows)" if hole[c] else
               f"a data gap of {t[b] - t[a]:.3g} s (longer than max_gap_s={rule.max_gap_s:g} s)")
        notes.append(f"flight split between t={t[a]:.2f} s and t={t[b]:.2f} s: {why}")
    return np.split(idx, cuts + 1), notes


def drop_short_segments(runs: list[np.ndarray], t: np.ndarray, rule: SegmentRule
                        ) -> tuple[list[np.ndarray], list[str]]:
    """The runs of a cut flight (more than one) that last at least ``rule.min_segment_s`` (s, first
    to last t), and one note per dropped run. A single run is returned as it is, whatever its
    length: the validation suite's minimum duration judges a flight that was not cut."""
    if len(runs) <= 1:
        return list(runs), []
    t = np.asarray(t, dtype=np.float64)
    kept, notes = [], []
    for r in runs:
        t0, t1 = t[r[0]], t[r[-1]]
        if t1 - t0 + 1e-9 < rule.min_segment_s:
            notes.append(f"segment t={t0:.2f}..{t1:.2f} s ({t1 - t0:.2f} s) is shorter than "
                         f"min_segment_s={rule.min_segment_s:g} s: dropped")
        else:
            kept.append(r)
    return kept, notes


def segment_ids(stem: str, n: int) -> list[str]:
    """Flight ids of a log's ``n`` kept segments: ``<stem>`` for one, ``<stem>-seg1``, ... for more."""
    return [stem] if n == 1 else [f"{stem}-seg{i}" for i in range(1, n + 1)]


def ends_before_onset(fault_motor, onset_s, t_last_s: float) -> bool:
    """True when a segment of a faulty flight ends (last t, s) before the fault onset (s): that
    segment is healthy (fault_motor 0, no onset)."""
    fm, on = finite_or_none(fault_motor), finite_or_none(onset_s)
    return fm is not None and fm > 0 and on is not None and on > t_last_s + 1e-9
