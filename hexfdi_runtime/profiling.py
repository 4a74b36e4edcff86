"""Latency profiling of a detector on synthetic samples: per-sample streaming time and batch
throughput (:func:`profile_latency`, what ``hexfdi-runtime profile`` prints).

numpy and the standard library only: never import torch, sklearn, pandas, pyarrow or anything
of ``pipeline`` here (this package runs alone on the vehicle).
"""

from __future__ import annotations

import math
import sys
import time
from typing import TYPE_CHECKING

import numpy as np

from .scan import sliding_windows

if TYPE_CHECKING:
    from .detector import Detector


def profile_latency(det: "Detector", n_windows: int = 1000, batch_size: int = 1000, seed: int = 0,
                    repeats: int = 3) -> dict:
    """Latency table on synthetic samples (numpy only, the calling thread only; BLAS may use
    more threads for batches unless OPENBLAS_NUM_THREADS / OMP_NUM_THREADS are 1).

    Streaming: per-:meth:`Detector.update` wall time over ``n_windows`` windows after warm-up, in
    microseconds (mean, p50, p90, p99, max). Batch: the best of ``repeats`` runs of
    :meth:`Detector.predict_proba` on ``batch_size`` windows, as windows per second and
    microseconds per window. Samples are Gaussian with the normaliser's mean and std."""
    rng = np.random.default_rng(seed)
    n_samples = n_windows + det.P + 20
    samples = (rng.standard_normal((n_samples, det.n_inputs)) * det.norm_std + det.norm_mean).astype(np.float32)
    det.reset()
    clock = time.perf_counter_ns
    times = []
    for j in range(n_samples):
        row = samples[j]
        t0 = clock()
        det.update(row)
        t1 = clock()
        if j >= det.P + 20:
            times.append(t1 - t0)
    det.reset()
    us = np.asarray(times, np.float64) / 1e3
    W = sliding_windows(samples, det.P)[:batch_size]
    C = det.context(samples)[det.P:det.P + len(W)] if det.n_context else None
    W = np.ascontiguousarray(np.resize(W, (batch_size,) + W.shape[1:]))
    if C is not None:
        C = np.ascontiguousarray(np.resize(C, (batch_size, det.n_context)))
    best = math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        det.predict_proba(W, context=C)
        best = min(best, time.perf_counter() - t0)
    return {"streaming_us": {"mean": float(us.mean()), "p50": float(np.percentile(us, 50)),
                             "p90": float(np.percentile(us, 90)), "p99": float(np.percentile(us, 99)),
                             "max": float(us.max()), "n": int(len(us))},
            "batch": {"windows": batch_size, "seconds": best, "windows_per_s": batch_size / best,
                      "us_per_window": best / batch_size * 1e6},
            "flops_per_window": det.flops_per_window(),
            "python": sys.version.split()[0], "numpy": np.__version__}
