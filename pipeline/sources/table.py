"""The flight table: the contract between the sources and the rest of the pipeline (DESIGN.md).

One row per 50 Hz step, one flight per ``flight_id``:

    flight_id  string   stable id (file stem for logs, ``sim-<seed>-<n>`` for simulated flights)
    t          float64  seconds since the flight's start, uniform 50 Hz grid
    roll_rate, pitch_rate, yaw_rate            float32  measured body rates, rad/s, FRD
    roll_rate_sp, pitch_rate_sp, yaw_rate_sp   float32  rate setpoints, rad/s
    label      int8     0 healthy; i = motor i failed at or before t; -1 unknown

Per-flight metadata is a second table (one row per flight) with at least META_COLUMNS.
Readers return an :class:`IngestResult`; files they cannot use go to ``quarantine`` with the
reason, never silently dropped.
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
SAMPLE_RATE_HZ = 50.0
UNKNOWN_LABEL = -1


@dataclass
class IngestResult:
    """What a reader gives back: the rows, one metadata row per flight, and the rejects.

    quarantine: list of {"file": path, "reason": text} for inputs that could not be used.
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
    """Merge several readers' results; flight ids must be unique across them."""
    tables = [r.table for r in results if len(r.table)]
    metas = [r.meta for r in results if len(r.meta)]
    table = as_table(pd.concat(tables, ignore_index=True)) if tables else empty_table()
    meta = pd.concat(metas, ignore_index=True) if metas else pd.DataFrame(columns=META_COLUMNS)
    dup = meta["flight_id"][meta["flight_id"].duplicated()].tolist() if len(meta) else []
    if dup:
        raise ValueError(f"duplicate flight ids across sources: {dup[:5]}")
    return IngestResult(table, meta.reset_index(drop=True),
                        [q for r in results for q in r.quarantine], [w for r in results for w in r.warnings])


def onset_index(t: np.ndarray, onset_s: float) -> int:
    """Index of the first step at or after the onset (len(t) when the onset is past the end)."""
    return int(np.searchsorted(t, onset_s - 1e-9, side="left"))
