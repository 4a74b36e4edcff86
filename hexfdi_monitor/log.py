"""The monitor's record of a flight: every 50 Hz grid sample with its verdict (a flight CSV that
``hexfdi ingest`` and ``hexfdi score`` read back) and every event (JSON lines beside it).

``FILE.csv``: one row per grid step while the link is up. ``t`` (s, the monitor clock, a whole
number of 20 ms steps), the detector's six channels (rad/s, exactly as fed to it; NaN where no
value had come), ``airborne`` and ``usable`` (0/1: the flight CSV reader keeps the rows where both
are 1, and a row where either is 0 ends a segment, as the monitor's stream ends there), ``cls``,
``probability`` and ``run`` of the window (empty before the window is full or when the sample was
not used), ``alarm_motor`` (the monitor's latched alarm, 0 none), ``fc_time_boot_ms`` (the
autopilot's time of the rates), ``rates_age_ms`` / ``setpoints_age_ms`` (their ages at the grid
time), ``receipt_to_verdict_us`` (from the receipt of the rates to the verdict) and
``tick_to_verdict_us`` (from the grid time to the verdict), both real-time microseconds, and
``reason`` (why a sample was not usable).

``FILE.events.jsonl``: one JSON object per event: ``t``, ``kind`` (link_open, link_up, link_lost, reboot,
request, request_ack, request_not_honoured, inputs_unusable, inputs_ok, stream_reset, armed,
disarmed, alarm, action, action_ack, action_no_ack, alarm_cleared, bad_message, ...), ``level``,
``message`` and the kind's data.

Both files are line-buffered, so a power cut loses at most the row being written. An existing log
is never overwritten: the new one is named ``FILE-1.csv``, ``FILE-2.csv``, ... A write error (a full
disk) is reported once and the monitor goes on monitoring without its log.
"""

from __future__ import annotations

import csv
import json
import math
import os
from collections import deque
from pathlib import Path

COLUMNS_AFTER_CHANNELS = ["airborne", "usable", "cls", "probability", "run", "alarm_motor", "fc_time_boot_ms",
                          "rates_age_ms", "setpoints_age_ms", "receipt_to_verdict_us", "tick_to_verdict_us",
                          "reason"]


KEEP_EVENTS = 1000      # events kept in memory (the file has them all); counts and alarms are kept whole


def events_path(path: str | os.PathLike) -> Path:
    """The events file beside a sample log: ``x.csv`` -> ``x.events.jsonl``."""
    p = Path(path)
    return p.with_name(p.stem + ".events.jsonl")


def free_log_path(path: str | os.PathLike) -> Path:
    """``path``, or ``<stem>-<n><suffix>`` with the first n for which neither it nor its events
    file exists: a log is never overwritten."""
    p = Path(path)
    n = 0
    candidate = p
    while candidate.exists() or events_path(candidate).exists():
        n += 1
        candidate = p.with_name(f"{p.stem}-{n}{p.suffix}")
    return candidate


def _num(v: float, digits: int | None = None, missing: str = "nan") -> str:
    """A value as text: exact (repr: reads back to the same double) or with ``digits`` decimals;
    ``missing`` for NaN or inf."""
    if not math.isfinite(v):
        return missing
    return repr(float(v)) if digits is None else f"{v:.{digits}f}"


class MonitorLog:
    """Writes the sample rows and the events; ``echo`` (a callable taking a line) also gets each
    event as a line of text (the command prints warnings there)."""

    def __init__(self, path: str | os.PathLike | None, channels: list[str], echo=None):
        self.channels = list(channels)
        self.echo = echo
        self.events: deque[dict] = deque(maxlen=KEEP_EVENTS)
        self.kinds: dict[str, int] = {}
        self.alarms: list[dict] = []
        self._rows = self._events = None
        self.n_rows = 0
        self.path = None
        if path:
            self.path = free_log_path(path)
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._rows = open(self.path, "x", newline="", buffering=1)
            self._csv = csv.writer(self._rows)
            self._csv.writerow(["t", *self.channels, *COLUMNS_AFTER_CHANNELS])
            self._events = open(events_path(self.path), "x", buffering=1)
            if self.path != Path(path):
                self._say(f"{path} exists: logging to {self.path}")

    def _say(self, line: str) -> None:
        if self.echo is not None:
            self.echo(line)

    def _write_failed(self, e: OSError) -> None:
        """A write error: say so once, close the files, go on without them."""
        self._say(f"error: cannot write the log {self.path}: {e}; monitoring goes on without a log")
        for f in (self._rows, self._events):
            try:
                f.close()
            except OSError:
                pass
        self._rows = self._events = None

    def row(self, sample, airborne: bool, used: bool, verdict, latched_motor: int,
            receipt_to_verdict_us: float, tick_to_verdict_us: float) -> None:
        self.n_rows += 1
        if self._rows is None:
            return
        if verdict is not None and not verdict.warming_up:
            cls, prob, run = str(verdict.cls), repr(float(verdict.probability)), str(verdict.run)
        else:
            cls = prob = run = ""
        try:
            self._csv.writerow([f"{sample.t:.2f}", *(_num(v) for v in sample.values), int(airborne),
                                int(sample.usable), cls, prob, run, latched_motor, sample.fc_time_ms,
                                _num(sample.rates_age_s * 1e3, 1, ""), _num(sample.setpoints_age_s * 1e3, 1, ""),
                                _num(receipt_to_verdict_us, 1, ""), _num(tick_to_verdict_us, 1, ""), sample.reason])
        except OSError as e:
            self._write_failed(e)

    def event(self, t: float, kind: str, message: str, **data) -> None:
        rec = {"t": round(t, 4), "kind": kind, "level": data.pop("level", "info"), "message": message,
               **{k: _plain(v) for k, v in data.items()}}
        self.events.append(rec)
        self.kinds[kind] = self.kinds.get(kind, 0) + 1
        if kind == "alarm":
            self.alarms.append(rec)
        if self._events is not None:
            try:
                self._events.write(json.dumps(rec, allow_nan=False) + "\n")
            except OSError as e:
                self._write_failed(e)
        self._say(f"[{t:9.2f} s] {rec['level']}: {message}")

    def close(self) -> None:
        for f in (self._rows, self._events):
            if f is not None:
                f.close()
        self._rows = self._events = None


def _plain(v):
    """An event's data value as JSON can hold it: non-finite floats become null."""
    if isinstance(v, dict):
        return {str(k): _plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if v is None or isinstance(v, (bool, int, float, str)):
        return v
    return str(v)
