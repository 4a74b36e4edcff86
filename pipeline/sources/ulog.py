"""Reader for PX4 ULog files (``.ulg``): one log -> one or more flights of the flight table.

Signals (REFERENCE.md section 5), always multi-instance 0:

- body rates (rad/s, FRD): ``vehicle_angular_velocity.xyz[0..2]``; logs without that topic
  (PX4 v1.9 and older) use ``vehicle_attitude.rollspeed / pitchspeed / yawspeed``;
- rate setpoints (rad/s): ``vehicle_rates_setpoint.roll / pitch / yaw``.

Both topics go onto a uniform ``sample_rate_hz`` (50 Hz) grid counted from ``ULog.start_timestamp``
by zero-order hold; ``t`` is the grid time in s since the log start (the clock of labels.csv's
``fault_onset_s``); timestamps are int64 microseconds. A step is usable when both topics are at
most ``max_gap_s`` old and, with ``airborne_only``, the vehicle is airborne
(``vehicle_land_detected``, else ``vehicle_status.arming_state``); runs of usable steps are the
flights (``<stem>``, or ``<stem>-seg1``, ... in time order), runs shorter than ``min_segment_s``
are dropped. Labels: labels.csv, else PX4's failure injection in the log
(:func:`injection_from_commands`: ``vehicle_command`` 420, param1 101, param3 the 1-based motor),
else unknown (-1). Unusable files raise :class:`~pipeline.common.errors.InputFileError`
(:func:`read_ulog`) or become quarantine entries (:func:`read_ulog_paths`).

The rules in full (usable steps, segments, label precedence, metadata columns, damaged files):
docs/scoring.md#the-ulog-reader-in-full.
"""

from __future__ import annotations

import contextlib
import io
import math
import os
import struct
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Iterable, Mapping

import numpy as np
import pandas as pd
from tqdm import tqdm

from pipeline.common.errors import InputFileError, ParamError
from pipeline.common.grid import SAMPLE_RATE_HZ
from pipeline.common.parallel import ParallelConfig, in_root, map_tasks
from pipeline.sources.csv_flights import LABELS, read_labels
from pipeline.sources.table import (
    META_COLUMNS,
    RATES,
    SETPOINTS,
    TABLE_COLUMNS,
    UNKNOWN_LABEL,
    IngestResult,
    as_table,
    empty_table,
    onset_index,
)

PARAM_PREFIX = "ingest.ulog"

# Topics and fields (PX4 uORB names).
RATES_TOPIC = "vehicle_angular_velocity"
RATES_FIELDS = ["xyz[0]", "xyz[1]", "xyz[2]"]
OLD_RATES_TOPIC = "vehicle_attitude"
OLD_RATES_FIELDS = ["rollspeed", "pitchspeed", "yawspeed"]
SETPOINT_TOPIC = "vehicle_rates_setpoint"
SETPOINT_FIELDS = ["roll", "pitch", "yaw"]
LAND_TOPIC = "vehicle_land_detected"
LAND_STAGES = ("ground_contact", "maybe_landed")   # vehicle_land_detected flags set before landed
STATUS_TOPIC = "vehicle_status"
COMMAND_TOPIC = "vehicle_command"
TOPICS = [RATES_TOPIC, OLD_RATES_TOPIC, SETPOINT_TOPIC, LAND_TOPIC, STATUS_TOPIC, COMMAND_TOPIC]

ARMING_STATE_ARMED = 2  # vehicle_status.arming_state
VEHICLE_CMD_INJECT_FAILURE = 420
FAILURE_UNIT_SYSTEM_MOTOR = 101
FAILURE_TYPE_OK = 0
FAILURE_TYPE_OFF = 1
MOTORS_BY_MAV_TYPE = {2: 4, 13: 6, 14: 8}  # MAV_TYPE quadrotor, hexarotor, octorotor

US_PER_S = 1_000_000
META_EXTRA = ["label_source", "px4_version", "sys_autostart", "mav_type", "rates_topic", "t_start_s", "t_end_s",
              "duration_s", "log_duration_s"]


# --------------------------------------------------------------------------------------------
# configuration


@dataclass
class UlogConfig:
    """How ULogs become flights (the ``ingest.ulog`` block of params.yaml).

    sample_rate_hz: grid rate, Hz; its step must be a whole number of microseconds.
    max_gap_s: a grid step whose latest rate or setpoint sample is older than this (s) splits the flight.
    airborne_only: keep only airborne steps (land detector, else armed state).
    min_segment_s: segments shorter than this (s, first to last grid time) are dropped with a warning.
    """

    sample_rate_hz: float = SAMPLE_RATE_HZ
    max_gap_s: float = 0.2
    airborne_only: bool = True
    min_segment_s: float = 2.0           # params.yaml ingest.ulog; validate.min_duration_s agrees

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            name = f"{PARAM_PREFIX}.{f.name}"
            if f.type in ("bool", bool):
                if not isinstance(v, (bool, np.bool_)):
                    raise ParamError(name, f"must be true or false, got {v!r}")
                setattr(self, f.name, bool(v))
                continue
            if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, float, np.integer, np.floating)):
                raise ParamError(name, f"must be a number, got {v!r}")
            v = float(v)
            if not math.isfinite(v):
                raise ParamError(name, f"must be finite, got {v!r}")
            setattr(self, f.name, v)
        if self.sample_rate_hz <= 0:
            raise ParamError(f"{PARAM_PREFIX}.sample_rate_hz", f"must be > 0 Hz, got {self.sample_rate_hz}")
        step = US_PER_S / self.sample_rate_hz
        if abs(step - round(step)) > 1e-6:
            raise ParamError(f"{PARAM_PREFIX}.sample_rate_hz",
                             f"the grid step 1/{self.sample_rate_hz} s must be a whole number of microseconds")
        if self.max_gap_s <= 0:
            raise ParamError(f"{PARAM_PREFIX}.max_gap_s", f"must be > 0 s, got {self.max_gap_s}")
        if self.min_segment_s < 0:
            raise ParamError(f"{PARAM_PREFIX}.min_segment_s", f"must be >= 0 s, got {self.min_segment_s}")

    @property
    def step_us(self) -> int:
        """Grid step in microseconds."""
        return int(round(US_PER_S / self.sample_rate_hz))

    @property
    def max_gap_us(self) -> int:
        return int(round(self.max_gap_s * US_PER_S))

    @classmethod
    def from_params(cls, block: Mapping | None) -> "UlogConfig":
        """From the ``ingest.ulog`` params block (None or {} gives the defaults). Unknown keys and
        bad values raise :class:`ParamError` naming ``ingest.ulog.<key>``."""
        if block is None:
            return cls()
        if not isinstance(block, Mapping):
            raise ParamError(PARAM_PREFIX, f"must be a mapping, got {type(block).__name__}")
        known = [f.name for f in fields(cls)]
        for k in block:
            if k not in known:
                raise ParamError(f"{PARAM_PREFIX}.{k}", f"unknown key (known: {', '.join(known)})")
        return cls(**dict(block))


# --------------------------------------------------------------------------------------------
# pure helpers


def resample_zoh(t_us, values, grid_us, max_gap_us: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Zero-order hold: for each grid time, the latest sample at or before it.

    t_us: sample times (int, microseconds, non-decreasing); values: shape (n,) or (n, k);
    grid_us: grid times (int, microseconds); max_gap_us: a grid step whose latest sample is older
    than this is invalid (None: no limit).
    Returns (values_on_grid as float64 with NaN where invalid, valid_mask). A grid step before the
    first sample is invalid. Among samples sharing one timestamp the last one wins.
    """
    t = np.asarray(t_us).astype(np.int64)
    g = np.asarray(grid_us).astype(np.int64)
    v = np.asarray(values, dtype=np.float64)
    if v.shape[:1] != t.shape:
        raise ValueError(f"resample_zoh: {len(t)} times but values of shape {v.shape}")
    if len(t) > 1 and np.any(np.diff(t) < 0):
        raise ValueError("resample_zoh: sample times must be non-decreasing")
    idx = np.searchsorted(t, g, side="right") - 1
    valid = idx >= 0
    if max_gap_us is not None:
        age = g - t[np.clip(idx, 0, None)] if len(t) else np.zeros(len(g), dtype=np.int64)
        valid &= age <= int(max_gap_us)
    out = np.full((len(g),) + v.shape[1:], np.nan)
    out[valid] = v[idx[valid]]
    return out, valid


@dataclass(frozen=True)
class Injection:
    """A motor stop injected with PX4's failure command.

    motor: PX4 motor number (1-based); onset_s: seconds since the log start (may be < 0);
    severity: remaining thrust fraction (0 = stopped); restored_s: when an "ok" command for that
    motor followed (s since the log start), else None.
    """

    motor: int
    onset_s: float
    severity: float = 0.0
    restored_s: float | None = None


def _px4_int(x) -> int | None:
    """PX4 reads a float command parameter as static_cast<int>(x + 0.5f)."""
    x = float(x)
    if not math.isfinite(x):
        return None
    return int(math.floor(x + 0.5))


def injection_from_commands(cmd: Mapping[str, np.ndarray] | None, start_us: int) -> tuple[Injection | None, list[str]]:
    """Find PX4's motor failure injection in a ``vehicle_command`` dataset.

    cmd: dict of arrays with ``timestamp`` (us), ``command``, ``param1``, ``param2``, ``param3``
    (what pyulog gives); start_us: the log start (``ULog.start_timestamp``).
    The first "motor off" command for a single motor (param3 = N >= 1) gives the injection;
    onsets are signed seconds since the log start. Returns (injection or None, notes) where the
    notes describe commands that were seen but not used.
    """
    notes: list[str] = []
    if not cmd or "command" not in cmd or "timestamp" not in cmd:
        return None, notes
    needed = [k for k in ("param1", "param2", "param3") if k not in cmd]
    command = np.asarray(cmd["command"]).astype(np.int64)
    sel = np.nonzero(command == VEHICLE_CMD_INJECT_FAILURE)[0]
    if not len(sel):
        return None, notes
    if needed:
        notes.append(f"failure-injection command without fields {needed}: ignored")
        return None, notes
    ts = np.asarray(cmd["timestamp"]).astype(np.int64)  # uint64 -> int64 before subtracting
    rel_s = (ts - np.int64(int(start_us))) / US_PER_S
    current: Injection | None = None
    for i in sel[np.argsort(ts[sel], kind="stable")]:
        unit, ftype, inst = (_px4_int(cmd[k][i]) for k in ("param1", "param2", "param3"))
        when = float(rel_s[i])
        if unit != FAILURE_UNIT_SYSTEM_MOTOR:
            continue
        if ftype is None or inst is None:
            notes.append(f"motor failure-injection command at t={when:.3f} s with non-finite parameters: ignored")
        elif ftype == FAILURE_TYPE_OFF:
            if inst <= 0:
                notes.append(f"failure injection at t={when:.3f} s stops all motors (param3={inst}): "
                             "no single-motor label, ignored")
            elif current is None:
                current = Injection(motor=inst, onset_s=when, severity=0.0)
                if when < 0:
                    notes.append(f"failure injection of motor {inst} is {-when:.3f} s before the log start")
            elif inst != current.motor and current.restored_s is None:
                notes.append(f"second failure injection (motor {inst} off at t={when:.3f} s) ignored: "
                             f"labels name motor {current.motor}")
        elif ftype == FAILURE_TYPE_OK:
            if current is not None and current.restored_s is None and inst in (0, current.motor):
                if when < 0:  # failure and restore both before the log: nothing in the log is faulty
                    notes.append(f"motor {current.motor} was stopped and restored before the log start: ignored")
                    current = None
                else:
                    current = Injection(current.motor, current.onset_s, current.severity, restored_s=when)
        else:
            notes.append(f"failure injection type {ftype} on motor {inst} at t={when:.3f} s is not a motor stop: "
                         "ignored")
    return current, notes


def _labels_for(t: np.ndarray, motor: float, onset: float, restored: float | None = None) -> np.ndarray:
    """Per-row labels: 0 before the onset, motor from it on; -1 when unknown."""
    if motor is None or not np.isfinite(motor):
        return np.full(len(t), UNKNOWN_LABEL, dtype=np.int8)
    lab = np.zeros(len(t), dtype=np.int8)
    if motor > 0:
        if onset is None or not np.isfinite(onset):
            return np.full(len(t), UNKNOWN_LABEL, dtype=np.int8)
        lab[onset_index(t, onset):] = int(motor)
        if restored is not None:
            lab[onset_index(t, restored):] = UNKNOWN_LABEL
    return lab


# --------------------------------------------------------------------------------------------
# reading one log


_MSG_HEADER = struct.Struct("<HB")  # ULog message header: uint16 size, uint8 type


def _ends_inside_message(raw: bytes, start: int) -> bool:
    """Walk the ULog message framing from ``start``: True when the file ends inside a message
    (a truncated log). Only meaningful for a file without corruption."""
    pos, n, unpack = start, len(raw), _MSG_HEADER.unpack_from
    while pos + 3 <= n:
        pos += 3 + unpack(raw, pos)[0]
    return pos != n


def _load(path: Path):
    """Parse with pyulog; returns (ulog, damage) where damage lists what pyulog recovered from."""
    from pyulog import ULog  # imported here: importing the package stays cheap

    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise InputFileError(path, f"cannot read file: {exc.strerror or exc}") from exc
    if len(raw) == 0:
        raise InputFileError(path, "empty file")
    magic = ULog.HEADER_BYTES
    if raw[:len(magic)] != magic[:len(raw)]:
        raise InputFileError(path, f"not a ULog file (no ULog header; starts with {raw[:8]!r})")
    if len(raw) < 16:
        raise InputFileError(path, f"not a readable ULog: {len(raw)} bytes, shorter than the 16-byte file header")
    printed = io.StringIO()
    try:
        with contextlib.redirect_stdout(printed):
            ulog = ULog(io.BytesIO(raw), TOPICS, disable_str_exceptions=True)
    except Exception as exc:  # pyulog parses untrusted bytes: any failure means unreadable
        msg = str(exc).splitlines()[0][:200] if str(exc) else ""
        raise InputFileError(path, f"not a readable ULog: {type(exc).__name__}: {msg}".rstrip(": ")) from exc
    damage = []
    if ulog.file_corruption:
        said = " ".join(s.strip() for s in printed.getvalue().splitlines()[:2] if s.strip())
        damage.append("pyulog reports file corruption (file_corruption=True)" + (f": {said[:200]}" if said else ""))
    else:
        # framing restarts at the last appended-data offset, if any (pyulog keeps them private)
        offsets = [o for o in getattr(ulog, "_appended_offsets", []) or [] if 16 <= o < len(raw)]
        if _ends_inside_message(raw, max(offsets) if ulog.has_data_appended and offsets else 16):
            damage.append("the file ends inside a message (truncated log)")
    return ulog, damage


def _dataset(ulog, name: str):
    """Instance 0 of a topic as a dict of arrays, or None when absent or empty."""
    try:
        d = ulog.get_dataset(name, 0)
    except (KeyError, IndexError, ValueError):
        return None
    if "timestamp" not in d.data or len(d.data["timestamp"]) == 0:
        return None
    return d.data


def _sorted_topic(data: Mapping[str, np.ndarray], cols: list[str], name: str, warnings: list[str]):
    """(int64 timestamps, float64 values (n, k)) in time order, warning when they were not."""
    t = np.asarray(data["timestamp"]).astype(np.int64)
    v = np.column_stack([np.asarray(data[c], dtype=np.float64) for c in cols])
    if len(t) > 1 and np.any(np.diff(t) < 0):
        order = np.argsort(t, kind="stable")
        warnings.append(f"{name}: {int(np.sum(np.diff(t) < 0))} timestamps out of order; samples sorted by time")
        t, v = t[order], v[order]
    return t, v


def _covered(t: np.ndarray, max_gap_us: int) -> tuple[np.ndarray, np.ndarray]:
    """Intervals [start, end] (us) where the ZOH of samples at t is at most max_gap_us old."""
    brk = np.nonzero(np.diff(t) > max_gap_us)[0]
    starts = t[np.r_[0, brk + 1]]
    ends = t[np.r_[brk, len(t) - 1]] + max_gap_us
    return starts, ends


def _intersect(a: tuple[np.ndarray, np.ndarray], b: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Intersection of two sorted lists of disjoint closed intervals."""
    (as_, ae), (bs, be) = a, b
    i = j = 0
    out_s, out_e = [], []
    while i < len(as_) and j < len(bs):
        lo, hi = max(as_[i], bs[j]), min(ae[i], be[j])
        if lo <= hi:
            out_s.append(lo)
            out_e.append(hi)
        if ae[i] < be[j]:
            i += 1
        else:
            j += 1
    return np.asarray(out_s, dtype=np.int64), np.asarray(out_e, dtype=np.int64)


def _grid_steps(starts: np.ndarray, ends: np.ndarray, start_us: int, step_us: int) -> np.ndarray:
    """Grid indices k (time start_us + k * step_us) inside the intervals, ascending."""
    lo = -((start_us - starts) // step_us)  # ceil((s - start) / step) in integers
    hi = (ends - start_us) // step_us
    parts = [np.arange(a, b + 1, dtype=np.int64) for a, b in zip(lo, hi) if a <= b]
    return np.concatenate(parts) if parts else np.zeros(0, dtype=np.int64)


def _param(params: Mapping, name: str):
    v = params.get(name)
    if v is None:
        return None
    try:
        v = float(v)
    except (TypeError, ValueError):
        return None
    return int(v) if math.isfinite(v) and v == int(v) else None


def _px4_version(info: Mapping) -> str:
    rel = info.get("ver_sw_release")
    if isinstance(rel, (int, np.integer)) and int(rel) > 0:
        rel = int(rel)
        kind = rel & 0xFF
        suffix = ("" if kind == 255 else "-rc" if kind >= 192 else "-beta" if kind >= 128
                  else "-alpha" if kind >= 64 else "-dev")
        return f"v{(rel >> 24) & 0xFF}.{(rel >> 16) & 0xFF}.{(rel >> 8) & 0xFF}{suffix}"
    sw = info.get("ver_sw")
    return str(sw) if sw else ""


def _num(x) -> float:
    try:
        x = float(x)
    except (TypeError, ValueError):
        return float("nan")
    return x


def read_ulog(path: str | os.PathLike, cfg: UlogConfig | None = None, label_row: Mapping | None = None,
              root: str | os.PathLike | None = None) -> tuple[pd.DataFrame, pd.DataFrame, list[dict]]:
    """One ULog -> (flight-table rows, one metadata row per segment, warnings).

    label_row: the file's labels.csv row (``fault_motor``, ``fault_onset_s`` in seconds since the
    log start, optional ``fault_severity``), or None to use the log's own failure injection.
    Warnings are ``{"file", "warning"}`` dicts. Raises :class:`InputFileError` (path, reason) when
    the file cannot be used. root: the folder a relative ``path`` is read from (None: the working
    folder); the flights are named and reported by ``path``.
    """
    p = Path(path)
    ulog, damage = _load(in_root(p, root))
    return flights_from_ulog(ulog, p, cfg, label_row, damage)


def read_ulog_task(job: tuple[Path, UlogConfig, Mapping | None, str | None]) -> tuple:
    """One task of :func:`read_ulog_paths`: ``(path, cfg, label row, root)`` -> ``(rows, meta,
    warnings, None)``, or ``(None, None, None, reason)`` when the log cannot be used."""
    path, cfg, row, root = job
    try:
        return (*read_ulog(path, cfg, row, root), None)
    except InputFileError as exc:
        return None, None, None, exc.reason


class LabelProblem(ValueError):
    """A label source (labels.csv row or the log's failure injection) that cannot be used."""


@dataclass(frozen=True)
class FlightLabels:
    """What a log's flights are labelled with (:func:`resolve_labels`): fault_motor (0 healthy, i
    motor i, NaN unknown), onset_s and severity (NaN when not known), restored_s (s, the motor
    restored by an 'ok' failure command, else None), source (``labels.csv``, ``log`` or
    ``none``) and the notes to report."""

    fault_motor: float
    onset_s: float
    severity: float
    restored_s: float | None
    source: str
    notes: tuple[str, ...] = ()


def resolve_labels(label_row: Mapping | None, injection: Injection | None, n_motors: float, airframe: str,
                   mav_type, failure_enabled) -> FlightLabels:
    """The labels of one log, from its labels.csv row (which wins) or its failure injection command.

    ``n_motors``: the airframe's motor count (NaN when unknown); ``mav_type`` names it in a note;
    ``failure_enabled``: the log's SYS_FAILURE_EN (None when not logged; PX4 acts on injections
    only when it is 1). Pure: raises :class:`LabelProblem` for a row or injection that cannot be
    used (the reader turns it into the file's error)."""
    nan = float("nan")
    if label_row is not None:
        notes = []
        fm = _num(label_row.get("fault_motor"))
        if not np.isfinite(fm) or fm != int(fm) or fm < 0:
            raise LabelProblem(f"labels.csv fault_motor must be 0 (healthy) or a motor number, "
                               f"got {label_row.get('fault_motor')!r}")
        fm = int(fm)
        if np.isfinite(n_motors) and fm > n_motors:
            raise LabelProblem(f"labels.csv names motor {fm} but the airframe ({airframe}) has {int(n_motors)} motors")
        if fm > 127:
            raise LabelProblem(f"labels.csv names motor {fm}: more than the label column can hold")
        if fm > 0 and not np.isfinite(n_motors):
            notes.append(f"motor count unknown (no CA_ROTOR_COUNT, MAV_TYPE {mav_type}): motor {fm} not checked")
        onset, severity = _num(label_row.get("fault_onset_s")), _num(label_row.get("fault_severity"))
        if fm > 0 and not np.isfinite(onset):
            notes.append(f"labels.csv gives motor {fm} without fault_onset_s: labels unknown")
        if injection is not None and injection.motor != fm:
            notes.append(f"labels.csv says fault_motor {fm} but the log's failure injection stops motor "
                         f"{injection.motor} at t={injection.onset_s:.3f} s; labels.csv wins")
        return FlightLabels(float(fm), onset, severity, None, "labels.csv", tuple(notes))
    if injection is None:
        return FlightLabels(nan, nan, nan, None, "none")
    if np.isfinite(n_motors) and injection.motor > n_motors:
        return FlightLabels(nan, nan, nan, None, "none", (
            f"failure injection names motor {injection.motor} but the airframe has {int(n_motors)} motors: ignored",))
    if failure_enabled not in (None, 1):
        return FlightLabels(nan, nan, nan, None, "none", (
            f"failure injection of motor {injection.motor} ignored: SYS_FAILURE_EN is "
            f"{failure_enabled}, so PX4 does not act on it",))
    if injection.motor > 127:
        raise LabelProblem(f"failure injection names motor {injection.motor}")
    notes = ()
    if injection.restored_s is not None:
        notes = (f"motor {injection.motor} restored by an 'ok' failure command at t={injection.restored_s:.3f} s: "
                 "rows from then on are labelled unknown",)
    return FlightLabels(float(injection.motor), injection.onset_s, injection.severity, injection.restored_s, "log",
                        notes)


def _signals(ulog, fail, notes: list[str]):
    """The rate and setpoint topics, time-sorted: (rates topic name, t_r, rates, t_sp, setpoints)."""
    rates_topic = RATES_TOPIC
    rd = _dataset(ulog, RATES_TOPIC)
    rcols = RATES_FIELDS
    if rd is None:
        old = _dataset(ulog, OLD_RATES_TOPIC)
        if old is not None and all(c in old for c in OLD_RATES_FIELDS):
            rd, rcols, rates_topic = old, OLD_RATES_FIELDS, OLD_RATES_TOPIC
        else:
            fail(f"no body rates: topic {RATES_TOPIC} missing (and no {OLD_RATES_TOPIC}.rollspeed fallback)")
    missing = [c for c in rcols if c not in rd]
    if missing:
        fail(f"topic {rates_topic} lacks fields {missing}")
    sd = _dataset(ulog, SETPOINT_TOPIC)
    if sd is None:
        fail(f"no rate setpoints: topic {SETPOINT_TOPIC} missing")
    missing = [c for c in SETPOINT_FIELDS if c not in sd]
    if missing:
        fail(f"topic {SETPOINT_TOPIC} lacks fields {missing}")
    tr, vr = _sorted_topic(rd, rcols, rates_topic, notes)
    ts, vs = _sorted_topic(sd, SETPOINT_FIELDS, SETPOINT_TOPIC, notes)
    return rates_topic, tr, vr, ts, vs


def _on_grid(tr, vr, ts, vs, start: int, cfg: UlogConfig, rates_topic: str, fail):
    """The grid steps where both topics are fresh, inside their overlap: (k, grid times us, rates,
    setpoints, rates fresh, setpoints fresh)."""
    step, gap = cfg.step_us, cfg.max_gap_us
    cs, ce = _intersect(_covered(tr, gap), _covered(ts, gap))
    lo, hi = max(tr[0], ts[0]), min(tr[-1], ts[-1])
    cs, ce = np.maximum(cs, lo), np.minimum(ce, hi)
    k = _grid_steps(cs[cs <= ce], ce[cs <= ce], start, step)
    if not len(k):
        fail(f"{rates_topic} and {SETPOINT_TOPIC} never overlap within max_gap_s={cfg.max_gap_s} s")
    grid = np.int64(start) + k * np.int64(step)
    rates, ok_r = resample_zoh(tr, vr, grid, gap)
    sps, ok_s = resample_zoh(ts, vs, grid, gap)
    return k, grid, rates, sps, ok_r, ok_s


def _airborne(ulog, grid: np.ndarray, notes: list[str]) -> tuple[np.ndarray, str]:
    """Airborne grid steps (land detector, else armed state, else all) and what said so."""
    land = _dataset(ulog, LAND_TOPIC)
    status = _dataset(ulog, STATUS_TOPIC)
    if land is not None and "landed" in land:
        # PX4's land detector steps through ground_contact and maybe_landed before landed: the
        # vehicle already touches the ground there (its rates held against the setpoints)
        flags = ["landed"] + [f for f in LAND_STAGES if f in land]
        tl, vl = _sorted_topic(land, flags, LAND_TOPIC, notes)
        val, okl = resample_zoh(tl, vl, grid)
        return okl & np.all(val == 0, axis=1), " == 0 and ".join(f"{LAND_TOPIC}.{f}" for f in flags) + " == 0"
    if status is not None and "arming_state" in status:
        tl, vl = _sorted_topic(status, ["arming_state"], STATUS_TOPIC, notes)
        val, okl = resample_zoh(tl, vl, grid)
        return okl & (val[:, 0] == ARMING_STATE_ARMED), f"{STATUS_TOPIC}.arming_state == armed"
    notes.append(f"no {LAND_TOPIC} or {STATUS_TOPIC}: cannot tell the airborne part, every step kept")
    return np.ones(len(grid), dtype=bool), "none"


def _segments(k, keep, ok_r, ok_s, cfg: UlogConfig, notes: list[str], fail) -> list[np.ndarray]:
    """Runs of consecutive kept grid steps of at least min_segment_s (indices into k)."""
    idx = np.nonzero(keep)[0]
    cut = np.nonzero(np.diff(k[idx]) != 1)[0]
    runs = np.split(idx, cut + 1)
    rate = cfg.sample_rate_hz
    kept_runs = []
    for n, r in enumerate(runs):
        t0, t1 = k[r[0]] / rate, k[r[-1]] / rate
        if n > 0:
            prev = runs[n - 1][-1]
            between = k[prev:r[0] + 1]
            why = "data gap (a rate or setpoint sample older than max_gap_s)" if np.any(np.diff(between) != 1) \
                or not np.all(ok_r[prev:r[0] + 1] & ok_s[prev:r[0] + 1]) else "not airborne"
            notes.append(f"flight split between t={k[prev] / rate:.2f} s and t={t0:.2f} s: {why}")
        if t1 - t0 + 1e-9 < cfg.min_segment_s:
            notes.append(f"segment t={t0:.2f}..{t1:.2f} s ({t1 - t0:.2f} s) is shorter than "
                         f"min_segment_s={cfg.min_segment_s} s: dropped")
            continue
        kept_runs.append(r)
    if not kept_runs:
        fail(f"no segment of at least min_segment_s={cfg.min_segment_s} s ({len(runs)} shorter ones)")
    return kept_runs


def _airframe(params: Mapping):
    """(SYS_AUTOSTART, MAV_TYPE, motor count or NaN, airframe name) from the log's parameters."""
    autostart, mav_type = _param(params, "SYS_AUTOSTART"), _param(params, "MAV_TYPE")
    rotors = _param(params, "CA_ROTOR_COUNT")
    n_motors = float(rotors) if rotors and rotors > 0 else float(MOTORS_BY_MAV_TYPE.get(mav_type, np.nan))
    airframe = (f"px4_{autostart}" if autostart else f"px4_mav_type_{mav_type}" if mav_type is not None
                else "px4_unknown")
    return autostart, mav_type, n_motors, airframe


def flights_from_ulog(ulog, path: str | os.PathLike, cfg: UlogConfig | None = None, label_row: Mapping | None = None,
                      damage: Iterable[str] = ()) -> tuple[pd.DataFrame, pd.DataFrame, list[dict]]:
    """The work of :func:`read_ulog` on an already parsed ``pyulog.ULog`` (loaded with at least
    :data:`TOPICS`): tests can edit its datasets in memory first. ``path`` names the flights (its
    stem) and the errors; ``damage`` lists parse problems to report."""
    cfg = cfg or UlogConfig()
    p = Path(path)
    damage = list(damage)
    notes: list[str] = list(damage)

    def fail(reason: str):
        raise InputFileError(p, reason + (f" ({'; '.join(damage)})" if damage else ""))

    if not ulog.data_list:
        fail("no data messages in the log (header or definitions only)")
    start = int(ulog.start_timestamp)
    params = ulog.initial_parameters

    rates_topic, tr, vr, ts, vs = _signals(ulog, fail, notes)
    k, grid, rates, sps, ok_r, ok_s = _on_grid(tr, vr, ts, vs, start, cfg, rates_topic, fail)
    keep = ok_r & ok_s
    if cfg.airborne_only:
        air, state_source = _airborne(ulog, grid, notes)
        if not np.any(keep & air):
            fail(f"no airborne part ({state_source} never holds while {rates_topic} and {SETPOINT_TOPIC} are logged)")
        keep &= air
    kept_runs = _segments(k, keep, ok_r, ok_s, cfg, notes, fail)
    autostart, mav_type, n_motors, airframe = _airframe(params)

    inj, inj_notes = injection_from_commands(_dataset(ulog, COMMAND_TOPIC), start)
    notes.extend(inj_notes)
    try:
        labels = resolve_labels(label_row, inj, n_motors, airframe, mav_type, _param(params, "SYS_FAILURE_EN"))
    except LabelProblem as exc:
        fail(str(exc))
    notes.extend(labels.notes)
    fault_motor, onset, severity, restored = labels.fault_motor, labels.onset_s, labels.severity, labels.restored_s
    rate = cfg.sample_rate_hz
    last_t = k[kept_runs[-1][-1]] / rate
    if np.isfinite(fault_motor) and fault_motor > 0 and np.isfinite(onset) and onset > last_t:
        notes.append(f"fault onset t={onset:.3f} s ({labels.source}) is after the last kept step t={last_t:.2f} s: "
                     "every segment is labelled healthy")

    # rows and metadata per segment
    stem = p.stem
    tables, metas = [], []
    log_duration = (int(ulog.last_timestamp) - start) / US_PER_S
    version = _px4_version(ulog.msg_info_dict)
    for n, r in enumerate(kept_runs, start=1):
        fid = stem if len(kept_runs) == 1 else f"{stem}-seg{n}"
        t = k[r] / rate
        df = pd.DataFrame({"flight_id": fid, "t": t})
        for j, c in enumerate(RATES):
            df[c] = rates[r, j].astype(np.float32)
        for j, c in enumerate(SETPOINTS):
            df[c] = sps[r, j].astype(np.float32)
        df["label"] = _labels_for(t, fault_motor, onset, restored)
        tables.append(df)
        seg_motor, seg_onset, seg_sev = fault_motor, onset, severity
        if np.isfinite(fault_motor) and fault_motor > 0 and np.isfinite(onset) and onset > t[-1] + 1e-9:
            seg_motor, seg_onset, seg_sev = 0.0, float("nan"), float("nan")  # the fault comes after this segment
        metas.append({
            "flight_id": fid, "source": "ulog", "airframe": airframe, "n_motors": n_motors,
            "fault_motor": seg_motor, "fault_onset_s": seg_onset, "fault_severity": seg_sev, "split": "",
            "file": str(p), "label_source": labels.source, "px4_version": version,
            "sys_autostart": float(autostart) if autostart is not None else float("nan"),
            "mav_type": float(mav_type) if mav_type is not None else float("nan"),
            "rates_topic": rates_topic, "t_start_s": float(t[0]), "t_end_s": float(t[-1]),
            "duration_s": (k[r[-1]] - k[r[0]]) / rate, "log_duration_s": log_duration,
        })
    table = as_table(pd.concat(tables, ignore_index=True))
    meta = pd.DataFrame(metas, columns=META_COLUMNS + META_EXTRA)
    return table, meta, [{"file": str(p), "warning": w} for w in notes]


# --------------------------------------------------------------------------------------------
# many logs


ULOG_SUFFIXES = (".ulg", ".ulog")


def _is_ulog_name(p: Path) -> bool:
    return p.suffix.lower() in ULOG_SUFFIXES


def read_ulog_paths(paths: Iterable[str | os.PathLike], cfg: UlogConfig | None = None,
                    labels: pd.DataFrame | None = None, progress: bool | None = None,
                    parallel: ParallelConfig | None = None) -> IngestResult:
    """Read log files and folders (a folder: every ``*.ulg`` / ``*.ulog`` in it, not recursive).

    labels: a labels.csv frame (:func:`read_labels`) matched on the file name; when None, each
    log's folder's own labels.csv is used when there is one. Never raises for bad input: files
    that cannot be used, missing paths and unreadable labels.csv files go to ``quarantine``
    (``{"file", "reason"}``), caveats to ``warnings`` (``{"file", "warning"}``).
    progress: None shows a tqdm bar only on a terminal. Each log is read as one task where
    ``parallel`` says (None: here, one after the other); the result is the same.
    """
    cfg = cfg or UlogConfig()
    quarantine: list[dict] = []
    warnings: list[dict] = []
    folder_labels: dict[Path, dict | None] = {}
    given = _label_rows_by_name(labels) if labels is not None else None

    def labels_beside(folder: Path) -> dict:
        """The rows of ``folder``'s labels.csv by file name, read once ({} without a readable one)."""
        if folder not in folder_labels:
            lp = folder / LABELS
            rows = None
            if lp.is_file():
                try:
                    rows = _label_rows_by_name(read_labels(lp))
                except ValueError as exc:
                    quarantine.append({"file": str(lp), "reason": str(exc)})
            folder_labels[folder] = rows
        return folder_labels[folder] or {}

    files = _ulog_files(paths, given, labels_beside, quarantine, warnings)
    jobs, labels_notes = _ulog_jobs(files, cfg, given, labels_beside, quarantine)
    bar = tqdm(jobs, desc="ingest ulog", unit="log", disable=None if progress is None else not progress)
    return _gather_ulogs(files, labels_notes, map_tasks(read_ulog_task, bar, parallel), quarantine, warnings)


def _label_rows_by_name(frame: pd.DataFrame | None) -> dict:
    """A labels.csv frame's rows (dicts) by the file name of their ``file`` column ({} for none)."""
    if frame is None or not len(frame):
        return {}
    return {Path(str(r["file"])).name: r for r in frame.to_dict("records")}


def _ulog_files(paths: Iterable[str | os.PathLike], given: dict | None, labels_beside, quarantine: list[dict],
                warnings: list[dict]) -> list[Path]:
    """The logs to read, in the order given, each once (by resolved path): a folder's ``*.ulg`` /
    ``*.ulog`` files sorted, a file as it is. Missing paths (and, through ``labels_beside``, a
    folder's unreadable labels.csv) go to ``quarantine``; an empty folder and (when ``given`` is
    None) a folder's labels.csv rows naming no log there go to ``warnings``."""
    files: list[Path] = []
    seen: set[Path] = set()
    for item in paths:
        p = Path(item)
        if p.is_dir():
            found = sorted(q for q in p.iterdir() if q.is_file() and _is_ulog_name(q))
            if not found:
                warnings.append({"file": str(p), "warning": "no .ulg log files in this folder"})
            if given is None:
                rows = labels_beside(p)
                names = {q.name for q in found} | {q.stem for q in found}
                for name in rows:
                    if _is_ulog_name(Path(name)) and name not in names:
                        warnings.append({"file": str(p / LABELS), "warning": f"row for {name} matches no log here"})
        elif p.exists():
            found = [p]
        else:
            quarantine.append({"file": str(p), "reason": "no such file or folder"})
            continue
        for q in found:
            key = q.resolve()
            if key not in seen:
                seen.add(key)
                files.append(q)
    return files


def _ulog_jobs(files: list[Path], cfg: UlogConfig, given: dict | None, labels_beside,
               quarantine: list[dict]) -> tuple[list[tuple], list[list[dict]]]:
    """One :func:`read_ulog_task` job per log (its labels row by file name, else by stem) and, per
    log, what reading its folder's labels.csv quarantined (taken out of ``quarantine``, to be put
    back just before that log's own entries)."""
    jobs, labels_notes = [], []  # labels_notes: what reading the log's labels.csv quarantined, per log
    root = os.getcwd()
    for q in files:
        before = len(quarantine)
        rows = given if given is not None else labels_beside(q.parent)
        jobs.append((q, cfg, rows.get(q.name, rows.get(q.stem)), root))
        labels_notes.append(quarantine[before:])
        del quarantine[before:]
    return jobs, labels_notes


def _gather_ulogs(files: list[Path], labels_notes: list[list[dict]], results: Iterable[tuple],
                  quarantine: list[dict], warnings: list[dict]) -> IngestResult:
    """The logs' task results, in file order, as one :class:`IngestResult`: each log's
    ``labels_notes`` go to ``quarantine`` first, then the log itself when it cannot be used or an
    earlier log took one of its flight ids; the used logs' warnings go to ``warnings``."""
    tables, metas = [], []
    ids: dict[str, str] = {}
    for q, notes, (table, meta, warn, reason) in zip(files, labels_notes, results):
        quarantine.extend(notes)
        if reason is not None:
            quarantine.append({"file": str(q), "reason": reason})
            continue
        taken = [f for f in meta["flight_id"] if f in ids]
        if taken:
            quarantine.append({"file": str(q), "reason": f"flight id {taken[0]} already taken by {ids[taken[0]]}"})
            continue
        ids.update({f: str(q) for f in meta["flight_id"]})
        tables.append(table)
        metas.append(meta)
        warnings.extend(warn)
    table = as_table(pd.concat(tables, ignore_index=True)) if tables else empty_table()
    meta = (pd.concat(metas, ignore_index=True) if metas
            else pd.DataFrame(columns=META_COLUMNS + META_EXTRA))
    return IngestResult(table[TABLE_COLUMNS], meta, quarantine, warnings)
