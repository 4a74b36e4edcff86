"""The monitor's loop: the link, the logic and the log together, until stopped.

:func:`run_monitor` waits on the link until the next grid step or timer, takes every waiting
message with its receipt time (running the grid steps that came before it first, so a step holds
only values received at or before it), sends what the logic asks for, and stops on ``stop``
(a :class:`threading.Event`; the command sets it on SIGINT / SIGTERM) or after ``duration_s``.
It returns a summary: counts, alarms, the events by kind, the latency percentiles, and ``loop``:
its ``iterations``, its ``empty_wakeups`` (the link was readable and held no message: a closed TCP
peer, once per connection) and the link's ``opens``.
"""

from __future__ import annotations

import math
import os
import threading
import time
from array import array
from typing import Callable

from hexfdi_runtime.context import SAMPLE_DT_S
from hexfdi_runtime.detector import Detector

from .core import MonitorCore
from .link import MavlinkLink
from .log import MonitorLog
from .settings import check_settings


class _Recorder(MonitorLog):
    """The log, also keeping the used samples' latencies (real-time us) for the summary."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.r2v, self.k2v = array("d"), array("d")
        self.verdicts = 0

    def row(self, sample, airborne, used, verdict, latched_motor, receipt_to_verdict_us, tick_to_verdict_us):
        super().row(sample, airborne, used, verdict, latched_motor, receipt_to_verdict_us, tick_to_verdict_us)
        if used:
            self.r2v.append(receipt_to_verdict_us)
            self.k2v.append(tick_to_verdict_us)
            self.verdicts += verdict is not None and not verdict.warming_up


def percentiles(values, qs=(50, 90, 99)) -> dict:
    """{"p50": ..., ...} of ``values`` (nearest rank), with mean, max and n; NaN when empty."""
    v = sorted(x for x in values if math.isfinite(x))
    if not v:
        return {**{f"p{q}": math.nan for q in qs}, "mean": math.nan, "max": math.nan, "n": 0}
    out = {f"p{q}": v[min(len(v) - 1, max(0, math.ceil(q / 100 * len(v)) - 1))] for q in qs}
    return {**out, "mean": sum(v) / len(v), "max": v[-1], "n": len(v)}


def run_monitor(model: str | os.PathLike, connect: str, *, baud: int = 57600, settings: dict | None = None,
                log_path: str | os.PathLike | None = None, stop: threading.Event | None = None,
                duration_s: float | None = None, echo: Callable[[str], None] | None = None,
                detector: Detector | None = None) -> dict:
    """Monitor the autopilot at ``connect`` with the detector ``model`` until ``stop`` is set or
    ``duration_s`` (real s) has passed; returns the summary. ``settings``: a ``monitor`` block
    (:data:`~hexfdi_monitor.settings.DEFAULT_MONITOR` under it); ``log_path``: the
    sample CSV (events beside it); ``echo``: gets each event as a line (e.g. ``print``)."""
    cfg = check_settings(settings)
    det = detector if detector is not None else Detector.load(model, streaming=True)
    stop = stop or threading.Event()
    speed = cfg["clock_speed"]
    t_start = time.monotonic()

    def clock() -> float:
        return (time.monotonic() - t_start) * speed

    rec = _Recorder(log_path, det.channels, echo)
    core = MonitorCore(det, cfg, rec, clock)
    link = MavlinkLink(connect, baud, lambda kind, message: rec.event(
        clock(), kind, message, level="info" if kind == "link_open" else "warning"), time.monotonic)
    iterations = empty_wakeups = 0
    target_seen = None
    cpu0 = time.process_time()

    def send(items) -> None:
        nonlocal target_seen
        if core.target != target_seen and core.target is not None:
            target_seen = core.target
            link.set_source_system(core.target[0])
        for item in items:
            if not link.send(item, core.target):
                core.unsent(item)

    try:
        while not stop.is_set():
            t = clock()
            if duration_s is not None and t / speed >= duration_s:
                break
            iterations += 1
            send(core.advance(t))
            due = core.next_tick * SAMPLE_DT_S if core.next_tick is not None else t + SAMPLE_DT_S
            readable = link.wait(min(due - clock(), core.next_heartbeat - clock(), SAMPLE_DT_S) / speed)
            msgs = link.read()
            empty_wakeups += readable and not msgs
            for msg in msgs:
                t_r = clock()
                send(core.advance(t_r))
                send(core.on_message(t_r, msg))
    finally:
        link.close()
        rec.close()
    wall = time.monotonic() - t_start
    cpu = time.process_time() - cpu0
    return {"connect": connect, "model": str(model), "settings": cfg, "flavour": core.flavour,
            "autopilot": list(core.target) if core.target else None, "wall_s": wall, "cpu_s": cpu,
            "cpu_share": cpu / wall if wall > 0 else math.nan, "rows": rec.n_rows, "verdicts": rec.verdicts,
            "counts": dict(core.counts), "events": dict(rec.kinds), "alarms": list(rec.alarms),
            "loop": {"iterations": iterations, "empty_wakeups": empty_wakeups, "opens": link.opens},
            "receipt_to_verdict_us": percentiles(rec.r2v), "tick_to_verdict_us": percentiles(rec.k2v),
            "log": str(rec.path) if rec.path else None}
