"""Training cost: wall time and peak memory of a call.

Peak memory is the largest increase of the process's resident set size (RSS) over its value
before the call, sampled every ``interval_s`` by a background thread (psutil). It counts every
allocator (numpy, torch, the forest's trees), unlike tracemalloc; short spikes between samples
can be missed.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from typing import Any, Callable

import psutil


@dataclass
class Cost:
    seconds: float
    peak_rss_increase_mb: float


def measure(fn: Callable[[], Any], interval_s: float = 0.01) -> tuple[Any, Cost]:
    proc = psutil.Process()
    base = proc.memory_info().rss
    peak = [base]
    stop = threading.Event()

    def sample():
        while not stop.is_set():
            peak[0] = max(peak[0], proc.memory_info().rss)
            stop.wait(interval_s)

    th = threading.Thread(target=sample, daemon=True)
    th.start()
    t0 = time.perf_counter()
    try:
        out = fn()
    finally:
        seconds = time.perf_counter() - t0
        stop.set()
        th.join()
    peak[0] = max(peak[0], proc.memory_info().rss)
    return out, Cost(seconds, (peak[0] - base) / 2**20)
