"""The validation suite: Great Expectations checks on the flight table, mapped back to flights.

The flight table (see :mod:`pipeline.sources.table`) is validated in one Great Expectations run
over the whole table, so that ~44k rows take seconds, not one run per flight. Properties that
belong to a flight (time step to the previous row of the same flight, the flight's label
sequence, its fault onset) are first turned into per-row derived columns; GE's ``COMPLETE``
result format then gives the indices of the failing rows, which are mapped back to
``flight_id``. "Previous row" means the previous row of the same flight in table order. A derived
value that applies to one row only (the onset error on a flight's first faulty row) is NaN on
the others, which GE's column-map expectations leave out. Properties of a whole flight (it has
rows, one metadata row, a minimum duration) are checked by a second, tiny GE run on a frame with
one row per flight. Table-level failures (columns, dtypes, rows without a flight_id) fail every
flight.

Every check is a real GE expectation run by GE on the data:

=================  ==========================================  ============================
name               GE expectation                              on
=================  ==========================================  ============================
table_columns      ExpectTableColumnsToMatchSet (exact)        table (fails every flight)
dtype:<col>        ExpectColumnValuesToBeOfType                table (fails every flight)
not_null:<col>     ExpectColumnValuesToNotBeNull (NaN = null)  rows
t_increasing       ExpectColumnValuesToBeBetween (dt > 0)      rows, dt to the previous row
t_step             ExpectColumnValuesToBeBetween               rows, |dt - 1/rate| <= tol
t_grid             ExpectColumnValuesToBeBetween               rows, offset from t0 + k/rate
range:<col>        ExpectColumnValuesToBeBetween               rows, |rate| <= limit (rad/s)
label_values       ExpectColumnValuesToBeInSet                 rows, label in {-1, 0..8}
label_n_motors     ExpectColumnPairValuesAToBeGreaterThanB     rows, label <= flight n_motors
label_unknown_mix  ExpectColumnValuesToBeInSet                 rows, -1 rows in a labelled flight
label_sequence     ExpectColumnValuesToBeInSet                 rows, 0.. then one motor, for good
label_fault_motor  ExpectColumnValuesToBeInSet                 rows, label in {-1, 0, meta motor}
fault_onset        ExpectColumnValuesToBeBetween               first faulty row vs meta onset
flight_rows        ExpectColumnValuesToBeBetween               flights, a meta flight has rows
flight_meta        ExpectColumnValuesToBeBetween               flights, exactly one meta row
flight_duration    ExpectColumnValuesToBeBetween               flights, t_max - t_min (s)
flight_motor       ExpectColumnPairValuesAToBeGreaterThanB     flights, meta fault_motor <= n_motors
=================  ==========================================  ============================

Great Expectations is imported inside :func:`validate_flights` only (it takes seconds).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping

import numpy as np
import pandas as pd

from pipeline.common.errors import HexfdiError, ParamError
from pipeline.common.grid import SAMPLE_RATE_HZ
from pipeline.sources.table import SIGNALS, TABLE_COLUMNS, UNKNOWN_LABEL, IngestResult

MAX_MOTORS = 8  # labels allowed on a flight whose n_motors is unknown: -1, 0..8
_DERIVED_PREFIX = "_hexfdi_"

# Expected dtypes as GE's ExpectColumnValuesToBeOfType names them. GE reports every pandas
# string dtype ("str" of pandas 3 and "string") as "str", and checks object columns value by
# value, so type_="str" accepts any column of strings (STACK.md: the type-list expectation
# does not work on pandas 3 strings; this one does).
_GE_TYPES = {"flight_id": "str", "t": "float64", **{c: "float32" for c in SIGNALS}, "label": "int8"}


# ----------------------------------------------------------------------------------------- config

@dataclass
class ValidationConfig:
    """Knobs of the validation suite (params.yaml block ``validate``)."""

    sample_rate_hz: float = SAMPLE_RATE_HZ   # the flight table's grid, Hz
    grid_tolerance_s: float = 1e-3       # |dt - 1/rate| allowed, s
    rate_limit_rad_s: float = 35.0       # a gyro's range (2000 deg/s ~ 34.9 rad/s); setpoints too
    min_duration_s: float = 2.0          # t_last - t_first of a flight, s
    max_failed_fraction: float = 0.5     # the stage fails when more than this fraction fails
    max_rows_reported: int = 20          # failing row examples per expectation per flight

    @classmethod
    def from_params(cls, block: Mapping[str, Any] | None, path: str = "validate") -> "ValidationConfig":
        """Build from params.yaml's ``validate`` block; raises ParamError naming ``validate.<key>``
        for an unknown key or a bad value."""
        if block is None:
            block = {}
        if not isinstance(block, Mapping):
            raise ParamError(path, f"must be a mapping, got {type(block).__name__}")
        names = [f.name for f in dataclasses.fields(cls)]
        unknown = sorted(set(map(str, block)) - set(names))
        if unknown:
            raise ParamError(f"{path}.{unknown[0]}", f"unknown key (known: {', '.join(names)})")
        kwargs: dict[str, Any] = {}
        for f in dataclasses.fields(cls):
            if f.name not in block:
                continue
            v = block[f.name]
            key = f"{path}.{f.name}"
            if f.name == "max_rows_reported":
                if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0:
                    raise ParamError(key, f"must be a whole number >= 0, got {v!r}")
                kwargs[f.name] = int(v)
                continue
            if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
                raise ParamError(key, f"must be a number, got {v!r}")
            if not math.isfinite(float(v)):
                raise ParamError(key, f"must be finite, got {v!r}")
            kwargs[f.name] = float(v)
        cfg = cls(**kwargs)
        cfg.check(path)
        return cfg

    def check(self, path: str = "validate") -> None:
        """Raise ParamError when a value is out of its range."""
        if not self.sample_rate_hz > 0:
            raise ParamError(f"{path}.sample_rate_hz", f"must be > 0 Hz, got {self.sample_rate_hz}")
        step = 1.0 / self.sample_rate_hz
        if not 0 <= self.grid_tolerance_s < step / 2:
            raise ParamError(f"{path}.grid_tolerance_s",
                             f"must be in [0, {step / 2:g}) s (half a step), got {self.grid_tolerance_s}")
        if not self.rate_limit_rad_s > 0:
            raise ParamError(f"{path}.rate_limit_rad_s", f"must be > 0 rad/s, got {self.rate_limit_rad_s}")
        if not self.min_duration_s >= 0:
            raise ParamError(f"{path}.min_duration_s", f"must be >= 0 s, got {self.min_duration_s}")
        if not 0 <= self.max_failed_fraction <= 1:
            raise ParamError(f"{path}.max_failed_fraction", f"must be in [0, 1], got {self.max_failed_fraction}")
        if self.max_rows_reported < 0:
            raise ParamError(f"{path}.max_rows_reported", f"must be >= 0, got {self.max_rows_reported}")


# ----------------------------------------------------------------------------------------- result

@dataclass
class ValidationResult:
    """What the suite found.

    valid_ids: flights that passed every expectation, sorted.
    failed: flight_id -> failures, each {"expectation", "column", "reason", "rows" (first failing
        t values, s; None where t is not finite), "row_numbers" (their 0-based positions in the
        input table), "n_rows" (how many rows of the flight failed; 0 for table/flight-level)}.
    report: JSON-serialisable summary (see :func:`validate_flights`).
    """

    valid_ids: list[str]
    failed: dict[str, list[dict]]
    report: dict = field(default_factory=dict)

    @property
    def quarantine(self) -> list[dict]:
        """One {"flight_id", "file", "reason"} per failed flight, sorted by id."""
        flights = self.report.get("flights", {})
        return [{"flight_id": fid, "file": flights.get(fid, {}).get("file"),
                 "reason": "; ".join(f"{f['expectation']}: {f['reason']}" for f in fails)}
                for fid, fails in sorted(self.failed.items())]


def check_failed_fraction(result: ValidationResult, cfg: ValidationConfig) -> None:
    """Raise HexfdiError when no flight is valid, or when more than cfg.max_failed_fraction of
    the flights failed validation."""
    rep = result.report
    n = int(rep.get("n_flights", len(result.valid_ids) + len(result.failed)))
    n_failed = int(rep.get("n_failed", len(result.failed)))
    frac = n_failed / n if n else 1.0

    def examples() -> str:
        items = sorted(result.failed.items())[:3]
        return "; ".join(f"{fid}: {fails[0]['expectation']} ({fails[0]['reason']})" for fid, fails in items if fails)

    if n == 0:
        raise HexfdiError("validation: the flight table holds no flights")
    if not result.valid_ids:
        raise HexfdiError(f"validation: no valid flight remains (all {n} failed), e.g. {examples()}")
    if frac > cfg.max_failed_fraction:
        raise HexfdiError(f"validation: {n_failed} of {n} flights failed ({frac:.0%} > "
                          f"validate.max_failed_fraction {cfg.max_failed_fraction:.0%}), e.g. {examples()}")


# ----------------------------------------------------------------------------------------- helpers

def _d(name: str) -> str:
    return _DERIVED_PREFIX + name


def _json_float(x: Any) -> Any:
    """A JSON-safe scalar: finite floats as float, non-finite as None, ints as int."""
    if x is None or x is pd.NA:
        return None
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    try:
        f = float(x)
    except (TypeError, ValueError):
        return str(x)
    return f if math.isfinite(f) else None


def _fmt(x: Any) -> str:
    if isinstance(x, (bool, np.bool_)):
        return str(bool(x))
    try:
        f = float(x)
    except (TypeError, ValueError):
        return repr(x)
    if not math.isfinite(f):
        return str(f)
    return f"{f:.6g}"


def _meta_lookup(meta: pd.DataFrame, column: str) -> dict[str, Any]:
    """flight_id -> value of the first meta row for that flight (numeric columns coerced)."""
    if meta is None or "flight_id" not in meta.columns or column not in meta.columns or not len(meta):
        return {}
    m = meta[meta["flight_id"].notna()].drop_duplicates("flight_id", keep="first")
    vals = m[column]
    if column != "file":
        vals = pd.to_numeric(vals, errors="coerce").astype("float64")  # nullable Int64 NA -> NaN
    return dict(zip(m["flight_id"].astype(str), vals.tolist()))


@dataclass
class _Check:
    name: str
    level: str           # "table" | "rows" | "flights"
    column: str | None   # the contract column it concerns
    describe: str        # what a failure means, for the reason text ({v}: the value, flights)
    value_col: str | None = None  # the (derived) column whose value to quote
    value_name: str = ""          # how to name that value in the reason ("dt", "label", ...)


# ----------------------------------------------------------------------------------------- derived

def _derive(table: pd.DataFrame, meta: pd.DataFrame, cfg: ValidationConfig
            ) -> tuple[pd.DataFrame, np.ndarray, list[str], pd.DataFrame]:
    """The rows frame for GE (the table plus derived per-row columns), the row -> flight code
    array (-1 for rows without a flight_id), the flight ids of the codes, and the flights frame."""
    rows = table.reset_index(drop=True).copy()
    step = 1.0 / cfg.sample_rate_hz
    cols = set(rows.columns)
    codes, code_ids = _flight_codes(rows)
    n_codes = len(code_ids)

    meta_ids = []
    if meta is not None and "flight_id" in meta.columns:
        meta_ids = [str(x) for x in meta["flight_id"].dropna().tolist()]
    n_motors = _meta_lookup(meta, "n_motors")
    fault_motor = _meta_lookup(meta, "fault_motor")
    onset = _meta_lookup(meta, "fault_onset_s")

    t = pd.to_numeric(rows["t"], errors="coerce").to_numpy(dtype=float) if "t" in cols else None
    lab = pd.to_numeric(rows["label"], errors="coerce").to_numpy(dtype=float) if "label" in cols else None
    t_min = t_max = None

    if t is not None and n_codes:
        dt, resid, t_min, t_max = _time_columns(t, codes, n_codes, cfg.sample_rate_hz)
        rows[_d("dt_s")] = dt
        rows[_d("grid_offset_s")] = resid

    if lab is not None and n_codes:
        known = pd.Series((lab != UNKNOWN_LABEL) & ~np.isnan(lab))
        for name, col in _label_columns(lab, known, codes, code_ids, n_motors, fault_motor).items():
            rows[_d(name)] = col
        if t is not None:
            rows[_d("onset_error_s")] = _onset_error(t, lab, known, codes, code_ids, onset, fault_motor, t_max, step)

    flights = _flights_frame(code_ids, meta_ids, codes, t_min, t_max, n_motors, fault_motor)
    return rows, codes, code_ids, flights


def _flight_codes(rows: pd.DataFrame) -> tuple[np.ndarray, list[str]]:
    """The row -> flight code array (int64, one per row; -1 for rows without a flight_id, and for
    every row when the column is missing) and the flight ids of the codes, in order of appearance."""
    if "flight_id" in rows.columns:
        codes, uniques = pd.factorize(rows["flight_id"], use_na_sentinel=True)
        return np.asarray(codes, dtype=np.int64), [str(u) for u in uniques]
    return np.full(len(rows), -1, dtype=np.int64), []


def _per_code(lookup: dict, code_ids: list[str], default: float) -> np.ndarray:
    """The flights' values of a meta lookup by code, shape (n_codes + 1,): a missing or non-finite
    value is ``default``, and so is the last entry, which code -1 (no flight id) indexes."""
    out = np.array([lookup.get(fid, np.nan) for fid in code_ids] + [np.nan], dtype=float)
    out[~np.isfinite(out)] = default
    return out  # index -1 (no flight id) -> last entry = default


def _time_columns(t: np.ndarray, codes: np.ndarray, n_codes: int, rate_hz: float
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The per-row time columns and the flights' time span: dt to the previous row of the same
    flight (s, NaN on a flight's first row) and the offset from the flight's grid t0 + k/rate (s),
    both shape (n_rows,) and NaN on rows without a flight id; t_min and t_max (s) per code, shape
    (n_codes,)."""
    has_id = codes >= 0
    ts = pd.Series(t)
    g = ts.groupby(codes)
    dt = (ts - g.shift(1)).to_numpy(dtype=float, copy=True)
    t0 = g.transform("first").to_numpy(dtype=float)
    x = (t - t0) * rate_hz
    resid = (x - np.round(x)) / rate_hz
    dt[~has_id] = np.nan
    resid[~has_id] = np.nan
    t_min = g.min().reindex(range(n_codes)).to_numpy()
    t_max = g.max().reindex(range(n_codes)).to_numpy()
    return dt, resid, t_min, t_max


def _label_columns(lab: np.ndarray, known: pd.Series, codes: np.ndarray, code_ids: list[str],
                   n_motors: dict, fault_motor: dict) -> dict[str, np.ndarray]:
    """The per-row label columns (unprefixed name -> shape (n_rows,)), in the order they join the
    rows frame: a -1 label in a flight with known labels, the label step from the previous row
    being allowed, the flight's n_motors (MAX_MOTORS when unknown) and the label agreeing with
    meta fault_motor. ``known``: the rows whose label is neither -1 nor NaN."""
    has_id = codes >= 0
    any_known = known.groupby(codes).transform("any").to_numpy(dtype=bool)
    out = {"unknown_in_labelled": (lab == UNKNOWN_LABEL) & any_known & has_id}
    prev = pd.Series(lab).groupby(codes).shift(1).to_numpy(dtype=float)
    bad_step = (prev > 0) & (lab >= 0) & (lab != prev) & has_id
    out["label_sequence_ok"] = ~bad_step
    out["n_motors"] = _per_code(n_motors, code_ids, MAX_MOTORS)[codes]
    fm = np.array([fault_motor.get(fid, np.nan) for fid in code_ids] + [np.nan], dtype=float)[codes]
    ok = np.isnan(fm) | np.isnan(lab) | (lab == UNKNOWN_LABEL) | (lab == 0) | (lab == fm)
    out["fault_motor_ok"] = ok
    return out


def _onset_error(t: np.ndarray, lab: np.ndarray, known: pd.Series, codes: np.ndarray, code_ids: list[str],
                 onset: dict, fault_motor: dict, t_max: np.ndarray, step: float) -> np.ndarray:
    """The onset error column, shape (n_rows,): t_first_faulty - meta fault_onset_s (s) on the row
    it concerns, NaN on every other row. ``t_max``: the flights' last t by code (s); ``step``: 1/rate (s)."""
    # Onset: the first faulty row must lie within one step of meta fault_onset_s. The error
    # t_first_faulty - onset sits on that row (NaN elsewhere, which GE leaves out). A flight
    # that meta says is faulty but whose labels never turn faulty gets the error of a
    # virtual row one step past its end (0 when the onset lies beyond that) on its last row.
    n = len(t)
    has_id = codes >= 0
    err = np.full(n, np.nan)
    pos = np.arange(n)
    faulty = (lab > 0) & has_id
    first_faulty = pd.Series(pos[faulty]).groupby(codes[faulty]).min().to_dict()
    last_pos = pd.Series(pos[has_id]).groupby(codes[has_id]).max().to_dict()
    any_known_code = known.groupby(codes).any().to_dict()
    for c, fid in enumerate(code_ids):
        on = onset.get(fid, np.nan)
        fmc = fault_motor.get(fid, np.nan)
        if not np.isfinite(on) or not any_known_code.get(c, False) or fmc == 0:
            continue
        if c in first_faulty:
            p = first_faulty[c]
            err[p] = t[p] - on
        elif np.isfinite(fmc) and fmc > 0 and c in last_pos and np.isfinite(t_max[c]):
            err[last_pos[c]] = max(0.0, t_max[c] + step - on)
    return err


def _flights_frame(code_ids: list[str], meta_ids: list[str], codes: np.ndarray, t_min: np.ndarray | None,
                   t_max: np.ndarray | None, n_motors: dict, fault_motor: dict) -> pd.DataFrame:
    """The flights frame for GE, one row per flight: its row count, its meta row count, its duration
    t_max - t_min (s; NaN without t), meta fault_motor and the highest motor number it has."""
    has_id = codes >= 0
    n_codes = len(code_ids)
    # One row per flight (union of the table's and meta's ids, sorted).
    all_ids = sorted(set(code_ids) | set(meta_ids))
    n_rows = np.bincount(codes[has_id], minlength=n_codes) if n_codes else np.zeros(0, dtype=int)
    rows_of = dict(zip(code_ids, n_rows.tolist()))
    meta_count = pd.Series(meta_ids, dtype=object).value_counts().to_dict() if meta_ids else {}
    duration = {}
    if t_min is not None:
        duration = dict(zip(code_ids, (t_max - t_min).tolist()))
    motors = np.array([n_motors.get(f, np.nan) for f in all_ids], dtype=float)
    return pd.DataFrame({
        "flight_id": pd.array(all_ids, dtype="string"),
        _d("n_rows"): np.array([rows_of.get(f, 0) for f in all_ids], dtype=np.int64),
        _d("n_meta_rows"): np.array([meta_count.get(f, 0) for f in all_ids], dtype=np.int64),
        _d("duration_s"): np.array([duration.get(f, np.nan) for f in all_ids], dtype=float),
        # the motor meta says failed (NaN: unknown) and the highest motor number the flight has
        _d("fault_motor"): np.array([fault_motor.get(f, np.nan) for f in all_ids], dtype=float),
        _d("max_motor"): np.where(np.isfinite(motors), motors, float(MAX_MOTORS)),
    })


def _checks(rows: pd.DataFrame, cfg: ValidationConfig, table_columns: list[str]) -> tuple[list, list[_Check]]:
    """The GE expectations (with meta {"hexfdi": name, "batch": "rows"|"flights"}) and their
    descriptions, in report order."""
    present = set(table_columns)
    derived = [str(c) for c in rows.columns if str(c) not in present]  # added by _derive
    exps: list = []
    checks: list[_Check] = []

    def add(exp_cls, check: _Check, batch: str = "rows", **kwargs):
        exps.append(exp_cls(meta={"hexfdi": check.name, "batch": batch}, **kwargs))
        checks.append(check)

    _table_checks(add, present, derived)
    _row_checks(add, rows, present, cfg)
    _label_checks(add, rows, present, cfg)
    _flight_checks(add, present, cfg)
    return exps, checks


def _table_checks(add: Callable[..., None], present: set[str], derived: list[str]) -> None:
    """Add the table-level expectations: the exact column set (the contract's columns plus the
    ``derived`` ones) and each present contract column's dtype."""
    import great_expectations.expectations as gxe

    add(gxe.ExpectTableColumnsToMatchSet,
        _Check("table_columns", "table", None, "columns differ from the flight-table contract"),
        column_set=TABLE_COLUMNS + derived, exact_match=True)
    for c in TABLE_COLUMNS:
        if c in present:
            add(gxe.ExpectColumnValuesToBeOfType,
                _Check(f"dtype:{c}", "table", c, f"dtype is not {_GE_TYPES[c]}"), column=c, type_=_GE_TYPES[c])


def _row_checks(add: Callable[..., None], rows: pd.DataFrame, present: set[str], cfg: ValidationConfig) -> None:
    """Add the row-level expectations on values and time: no null in a contract column, the time
    step dt (s) positive and 1/rate within the tolerance, t on the flight's grid, each rate within
    +-rate_limit_rad_s."""
    import great_expectations.expectations as gxe

    step = 1.0 / cfg.sample_rate_hz
    tol = cfg.grid_tolerance_s
    lim = cfg.rate_limit_rad_s
    for c in TABLE_COLUMNS:
        if c in present:
            add(gxe.ExpectColumnValuesToNotBeNull,
                _Check(f"not_null:{c}", "rows", c, f"null/NaN {c}", c, c), column=c)
    if _d("dt_s") in rows:
        add(gxe.ExpectColumnValuesToBeBetween,
            _Check("t_increasing", "rows", "t", "t not strictly increasing (dt <= 0 s)", _d("dt_s"), "dt"),
            column=_d("dt_s"), min_value=0.0, strict_min=True)
        add(gxe.ExpectColumnValuesToBeBetween,
            _Check("t_step", "rows", "t", f"t step not {step:g} +- {tol:g} s ({cfg.sample_rate_hz:g} Hz)",
                   _d("dt_s"), "dt"),
            column=_d("dt_s"), min_value=step - tol, max_value=step + tol)
        add(gxe.ExpectColumnValuesToBeBetween,
            _Check("t_grid", "rows", "t", f"t off the grid t0 + k/{cfg.sample_rate_hz:g} Hz by more than {tol:g} s",
                   _d("grid_offset_s"), "offset"),
            column=_d("grid_offset_s"), min_value=-tol, max_value=tol)
    for c in SIGNALS:
        if c in present:
            add(gxe.ExpectColumnValuesToBeBetween,
                _Check(f"range:{c}", "rows", c, f"{c} beyond +-{lim:g} rad/s", c, c),
                column=c, min_value=-lim, max_value=lim)


def _label_checks(add: Callable[..., None], rows: pd.DataFrame, present: set[str], cfg: ValidationConfig) -> None:
    """Add the row-level expectations on labels: the allowed values, at most the flight's
    n_motors, no -1 in a labelled flight, the 0.. then one motor sequence, meta's fault motor, and
    the first faulty row within one step (1/rate, s, plus the tolerance) of meta's onset."""
    import great_expectations.expectations as gxe

    step = 1.0 / cfg.sample_rate_hz
    tol = cfg.grid_tolerance_s
    if "label" in present:
        add(gxe.ExpectColumnValuesToBeInSet,
            _Check("label_values", "rows", "label", f"label not in {{-1, 0..{MAX_MOTORS}}}", "label", "label"),
            column="label", value_set=list(range(-1, MAX_MOTORS + 1)))
    if _d("n_motors") in rows:
        add(gxe.ExpectColumnPairValuesAToBeGreaterThanB,
            _Check("label_n_motors", "rows", "label", "label above the flight's n_motors", "label", "label"),
            column_A=_d("n_motors"), column_B="label", or_equal=True, ignore_row_if="either_value_is_missing")
        add(gxe.ExpectColumnValuesToBeInSet,
            _Check("label_unknown_mix", "rows", "label", "label -1 (unknown) in a flight that has known labels",
                   "label", "label"),
            column=_d("unknown_in_labelled"), value_set=[False])
        add(gxe.ExpectColumnValuesToBeInSet,
            _Check("label_sequence", "rows", "label",
                   "label changes after a fault (must stay 0 until onset, then one motor for good)",
                   "label", "label"),
            column=_d("label_sequence_ok"), value_set=[True])
        add(gxe.ExpectColumnValuesToBeInSet,
            _Check("label_fault_motor", "rows", "label", "label names a motor other than meta fault_motor",
                   "label", "label"),
            column=_d("fault_motor_ok"), value_set=[True])
    if _d("onset_error_s") in rows:
        add(gxe.ExpectColumnValuesToBeBetween,
            _Check("fault_onset", "rows", "label",
                   f"first faulty row not within one step ({step:g} s) of meta fault_onset_s",
                   _d("onset_error_s"), "t_first_faulty - onset"),
            column=_d("onset_error_s"), min_value=-(step + tol), max_value=step + tol)


def _flight_checks(add: Callable[..., None], present: set[str], cfg: ValidationConfig) -> None:
    """Add the flight-level expectations (batch "flights"): a meta flight has rows, exactly one
    meta row, a duration of at least min_duration_s (s), and meta's fault motor is one it has."""
    import great_expectations.expectations as gxe

    if "flight_id" in present:  # without the column no row belongs to a flight (table_columns says so)
        add(gxe.ExpectColumnValuesToBeBetween,
            _Check("flight_rows", "flights", None, "flight has no rows in the table", _d("n_rows")),
            batch="flights", column=_d("n_rows"), min_value=1)
    add(gxe.ExpectColumnValuesToBeBetween,
        _Check("flight_meta", "flights", None, "flight has {v} metadata rows (needs exactly 1)", _d("n_meta_rows")),
        batch="flights", column=_d("n_meta_rows"), min_value=1, max_value=1)
    add(gxe.ExpectColumnValuesToBeBetween,
        _Check("flight_duration", "flights", "t", "duration (t_max - t_min) {v} s < %g s" % cfg.min_duration_s,
               _d("duration_s")),
        batch="flights", column=_d("duration_s"), min_value=cfg.min_duration_s)
    # a fault_motor the airframe does not have (a labels.csv row naming motor 9 on a hexa) fails
    # here even when the rows carry no fault label (unknown onset: every row -1)
    add(gxe.ExpectColumnPairValuesAToBeGreaterThanB,
        _Check("flight_motor", "flights", None,
               "meta fault_motor {v} is not a motor of the flight (above its n_motors, %d when unknown)" % MAX_MOTORS,
               _d("fault_motor")),
        batch="flights", column_A=_d("max_motor"), column_B=_d("fault_motor"), or_equal=True,
        ignore_row_if="either_value_is_missing")


def _run_ge(rows: pd.DataFrame, flights: pd.DataFrame, exps: list) -> dict[str, Any]:
    """Run the expectations (one GE run per batch); name -> ExpectationValidationResult."""
    import great_expectations as gx
    from great_expectations.data_context.types.base import ProgressBarsConfig

    ctx = gx.get_context(mode="ephemeral")
    ctx.variables.progress_bars = ProgressBarsConfig(globally=False, metric_calculations=False)
    source = ctx.data_sources.add_pandas("hexfdi")
    out: dict[str, Any] = {}
    for batch, df in (("rows", rows), ("flights", flights)):
        mine = [e for e in exps if e.meta["batch"] == batch]
        if not mine:
            continue
        bd = source.add_dataframe_asset(f"{batch}_asset").add_batch_definition_whole_dataframe(batch)
        # Expectations go in before the suite is added: add_expectation on a stored suite
        # re-serialises the whole suite each time (seconds for ~35 expectations).
        suite = ctx.suites.add(gx.ExpectationSuite(name=f"hexfdi_{batch}", expectations=mine))
        vd = ctx.validation_definitions.add(gx.ValidationDefinition(name=f"hexfdi_{batch}", data=bd, suite=suite))
        res = vd.run(batch_parameters={"dataframe": df}, result_format="COMPLETE")
        for r in res.results:
            out[r.expectation_config.meta["hexfdi"]] = r
    return out


def _exception(r: Any) -> str | None:
    info = getattr(r, "exception_info", None) or {}
    if isinstance(info, dict) and info.get("raised_exception"):
        return str(info.get("exception_message") or "raised an exception").splitlines()[0][:300]
    if isinstance(info, dict):  # GE sometimes nests {metric_id: {...}}
        for v in info.values():
            if isinstance(v, dict) and v.get("raised_exception"):
                return str(v.get("exception_message") or "raised an exception").splitlines()[0][:300]
    return None


def _table_reason(check: _Check, r: Any) -> str:
    res = r.result or {}
    if check.name == "table_columns":
        mm = (res.get("details") or {}).get("mismatched") or {}
        parts = []
        if mm.get("missing"):
            parts.append(f"missing {sorted(map(str, mm['missing']))}")
        if mm.get("unexpected"):
            parts.append(f"unexpected {sorted(map(str, mm['unexpected']))}")
        return f"{check.describe}: " + ", ".join(parts) if parts else check.describe
    observed = res.get("observed_value")
    if observed is None and res.get("unexpected_count"):
        vals = ", ".join(_fmt(v) for v in (res.get("partial_unexpected_list") or [])[:3])
        observed = f"{res['unexpected_count']} values not {_GE_TYPES.get(check.column or '', '?')} (e.g. {vals})"
    return f"{check.describe} (observed {observed})"


# ----------------------------------------------------------------------------------------- main

def validate_flights(table: pd.DataFrame, meta: pd.DataFrame, cfg: ValidationConfig | None = None
                     ) -> ValidationResult:
    """Run the suite on a flight table and its per-flight metadata.

    table: the flight table (flight_id, t [s], six rates [rad/s], label), one row per 50 Hz step.
    meta: one row per flight with at least flight_id, n_motors, fault_motor, fault_onset_s, file.

    A table-level failure (columns, dtypes, rows without flight_id) fails every flight. The
    report (JSON-serialisable, sorted ids) holds n_flights, n_valid, n_failed, failed_fraction,
    flights {flight_id: {passed, file, failures}}, table_failures, expectations (names, in suite
    order) and config.
    """
    cfg = cfg or ValidationConfig()
    cfg.check()
    if meta is None:
        meta = pd.DataFrame(columns=["flight_id"])
    rows, codes, code_ids, flights = _derive(table, meta, cfg)
    exps, checks = _checks(rows, cfg, [str(c) for c in table.columns])
    results = _run_ge(rows, flights, exps)
    t = pd.to_numeric(rows["t"], errors="coerce").to_numpy(dtype=float) if "t" in rows.columns else None
    failure = _Failure(t, cfg.max_rows_reported)
    flight_ids = flights["flight_id"].astype(str).tolist()
    per_flight: dict[str, list[dict]] = {fid: [] for fid in flight_ids}
    table_failures: list[dict] = []
    for check in checks:
        r = results.get(check.name)
        if r is None:
            table_failures.append(failure(check, "expectation produced no result"))
        elif (exc := _exception(r)) is not None:
            table_failures.append(failure(check, f"could not be evaluated: {exc}"))
        elif r.success:
            continue
        elif check.level == "table":
            table_failures.append(failure(check, _table_reason(check, r)))
        else:
            idx = np.sort(np.asarray((r.result or {}).get("unexpected_index_list") or [], dtype=np.int64))
            if check.level == "flights":
                vals = flights[check.value_col].to_numpy()
                for i in idx:
                    per_flight[flight_ids[i]].append(failure(check, check.describe.format(v=_fmt(vals[i]))))
            else:
                _row_failures(check, idx, rows, codes, code_ids, t, failure, per_flight, table_failures)
    return _result(flight_ids, per_flight, table_failures, len(rows), checks, meta, cfg)


class _Failure:
    """One failure record: the expectation, its column, the reason and the first rows (their t, s,
    and row numbers; at most ``max_rows`` of them) with the count of all."""

    def __init__(self, t: np.ndarray | None, max_rows: int):
        self.t, self.k = t, max_rows

    def __call__(self, check: _Check, reason: str, positions: np.ndarray | None = None) -> dict:
        positions = np.zeros(0, dtype=np.int64) if positions is None else positions
        shown = positions[:self.k]
        return {"expectation": check.name, "column": check.column, "reason": reason,
                "rows": [_json_float(self.t[p]) for p in shown] if self.t is not None else [],
                "row_numbers": [int(p) for p in shown], "n_rows": int(len(positions))}


def _row_failures(check: _Check, idx: np.ndarray, rows: pd.DataFrame, codes: np.ndarray, code_ids,
                  t: np.ndarray | None, failure: _Failure, per_flight: dict, table_failures: list) -> None:
    """A row-level expectation's unexpected rows ``idx`` (sorted), grouped by flight: one failure
    per flight with a few examples; rows without a flight id are a table failure."""
    vals = rows[check.value_col].to_numpy() if check.value_col in rows.columns else None
    fc = codes[idx]
    orphan = idx[fc < 0]
    if len(orphan):
        table_failures.append(failure(check, f"{len(orphan)} rows without flight_id: {check.describe}", orphan))
    idx, fc = idx[fc >= 0], fc[fc >= 0]
    order = np.argsort(fc, kind="stable")
    idx, fc = idx[order], fc[order]
    bounds = np.flatnonzero(np.diff(fc)) + 1
    for group in np.split(idx, bounds) if len(idx) else []:
        fid = code_ids[codes[group[0]]]
        eg = ", ".join((f"{check.value_name}={_fmt(vals[p])}" if vals is not None else f"row {p}")
                       + (f" at t={_fmt(t[p])} s" if t is not None else "") for p in group[:3])
        reason = f"{len(group)} row{'s' if len(group) != 1 else ''}: {check.describe} (e.g. {eg})"
        per_flight[fid].append(failure(check, reason, group))


def _result(flight_ids: list[str], per_flight: dict, table_failures: list, n_rows: int, checks, meta: pd.DataFrame,
            cfg: ValidationConfig) -> ValidationResult:
    """The valid flights, the failed ones with their failures (a table failure fails every
    flight) and the JSON report."""
    files = _meta_lookup(meta, "file")
    report_flights: dict[str, dict] = {}
    failed: dict[str, list[dict]] = {}
    valid: list[str] = []
    for fid in sorted(flight_ids):
        fails = [dict(f) for f in table_failures] + per_flight[fid]
        f = files.get(fid)
        f = None if f is None or (isinstance(f, float) and math.isnan(f)) or f is pd.NA else str(f)
        report_flights[fid] = {"passed": not fails, "file": f, "failures": fails}
        if fails:
            failed[fid] = fails
        else:
            valid.append(fid)
    n = len(flight_ids)
    report = {
        "n_flights": n,
        "n_rows": int(n_rows),
        "n_valid": len(valid),
        "n_failed": len(failed),
        "failed_fraction": (len(failed) / n) if n else 0.0,
        "expectations": [c.name for c in checks],
        "table_failures": table_failures,
        "flights": report_flights,
        "config": dataclasses.asdict(cfg),
    }
    return ValidationResult(valid_ids=valid, failed=failed, report=report)


def keep_valid(res: IngestResult, cfg: ValidationConfig | None = None) -> IngestResult:
    """A reader's result after the suite: :func:`validate_flights` (the validate stage's run) on
    its table and metadata; the flights that pass stay, and each one that fails moves to
    ``quarantine`` as ``{"file", "flight_id", "reason", "stage": "validate"}``, the reason being
    the suite's (``expectation: reason; ...``). Quarantine entries and warnings already there are
    kept. A result without flights is returned as it is (Great Expectations is not run)."""
    if not len(res.meta) and not len(res.table):
        return res
    result = validate_flights(res.table, res.meta, cfg)
    if not result.failed:
        return res
    bad = set(result.failed)
    table_ok = ~res.table["flight_id"].astype(str).isin(bad).to_numpy()
    meta_ok = ~res.meta["flight_id"].astype(str).isin(bad).to_numpy()
    files = dict(zip(res.meta["flight_id"].astype(str), res.meta["file"].astype(str))) if "file" in res.meta else {}
    failed = [{"file": q["file"] or files.get(q["flight_id"], ""), "flight_id": q["flight_id"], "reason": q["reason"],
               "stage": "validate"} for q in result.quarantine]
    return IngestResult(res.table[table_ok].reset_index(drop=True), res.meta[meta_ok].reset_index(drop=True),
                        list(res.quarantine) + failed, list(res.warnings))
