"""Per-window latency profiling (the thesis's Tables 3.9, 3.10 and Fig. 3.6).

Imports numpy and the standard library only, so ``hexfdi profile`` runs on a Raspberry Pi that
has nothing else; the reference path (torch + scikit-learn) and the baselines are timed only
where they are installed and given.
"""

from __future__ import annotations

import os
import platform
import time
from typing import Callable

import numpy as np


def single_thread() -> None:
    """Pin BLAS/OpenMP pools to one thread where the libraries allow it (call before timing)."""
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    try:  # optional: only present on a full install
        from threadpoolctl import threadpool_limits

        threadpool_limits(1)
    except Exception:
        pass


def time_per_window(predict_one: Callable[[np.ndarray], object], windows: np.ndarray, warmup: int = 20) -> np.ndarray:
    """Seconds per call of ``predict_one(window[None])`` for each window (n,), after a warm-up."""
    for w in windows[:warmup]:
        predict_one(w[None])
    out = np.empty(len(windows))
    clock = time.perf_counter_ns
    for i, w in enumerate(windows):
        x = w[None]
        t0 = clock()
        predict_one(x)
        out[i] = (clock() - t0) * 1e-9
    return out


def latency_stats(seconds: np.ndarray) -> dict:
    """total (s) and mean/min/max/std/p50/p99 (ms) of per-window latencies."""
    s = np.asarray(seconds, dtype=float)
    ms = s * 1e3
    return {"windows": int(len(s)), "total_s": float(s.sum()), "mean_ms": float(ms.mean()),
            "min_ms": float(ms.min()), "max_ms": float(ms.max()), "std_ms": float(ms.std()),
            "p50_ms": float(np.percentile(ms, 50)), "p99_ms": float(np.percentile(ms, 99)),
            "s_per_1000_windows": float(s.mean() * 1000)}


def latency_by_class(seconds: np.ndarray, actual: np.ndarray, predicted: np.ndarray, n_classes: int) -> list:
    """Mean latency (ms) by (actual, predicted) class, None where no window fell (Fig. 3.6)."""
    out = [[None] * n_classes for _ in range(n_classes)]
    for a in range(n_classes):
        for p in range(n_classes):
            m = (actual == a) & (predicted == p)
            if m.any():
                out[a][p] = float(np.mean(seconds[m]) * 1e3)
    return out


def machine() -> dict:
    info = {"machine": platform.machine(), "processor": platform.processor(), "system": platform.system(),
            "python": platform.python_version(), "numpy": np.__version__, "cpu_count": os.cpu_count()}
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.lower().startswith(("model name", "hardware", "model\t")):
                    info["cpu"] = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return info
