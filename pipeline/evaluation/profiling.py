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


def time_per_window(predict_one: Callable[..., object], windows: np.ndarray, warmup: int = 20,
                    context: np.ndarray | None = None) -> np.ndarray:
    """Seconds per call of ``predict_one(window[None])`` for each window (n,), after a warm-up;
    with a ``context`` (n, c), ``predict_one(window[None], context_row[None])``."""
    args = [(w[None],) if context is None else (w[None], context[i:i + 1]) for i, w in enumerate(windows)]
    for a in args[:warmup]:
        predict_one(*a)
    out = np.empty(len(windows))
    clock = time.perf_counter_ns
    for i, a in enumerate(args):
        t0 = clock()
        predict_one(*a)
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


def stream_latency(det, windows: np.ndarray) -> np.ndarray:
    """Seconds per :meth:`Detector.update` call when the windows' samples are streamed: each
    window's last sample is fed after its first P samples warmed the stream up (n,)."""
    out = np.empty(len(windows))
    clock = time.perf_counter_ns
    for i, w in enumerate(windows):
        det.reset()
        for s in w[:-1]:
            det.update(s)
        t0 = clock()
        det.update(w[-1])
        out[i] = (clock() - t0) * 1e-9
    det.reset()
    return out


def profile(det, windows: np.ndarray, labels: np.ndarray | None, others: dict | None = None,
            context: np.ndarray | None = None, others_windows: dict | None = None) -> dict:
    """The latency report: the numpy runtime (batch-of-one predict and streaming update), and any
    ``others`` ({name: predict_one(window[None], context_row[None])}, e.g. the torch + sklearn
    reference path and the baselines), each over the same raw windows (n, P + 1, 6), single
    thread. ``context`` (n, c): the windows' flight context, for a detector that reads one
    (synthetic rows are made from the windows themselves when it is not given).
    ``others_windows`` ({name: n}): time that model on the first n windows only (a slow baseline);
    the report's ``windows_timed`` says how many each model was timed on."""
    single_thread()
    if det.n_context and context is None:
        context = np.stack([det.context(w)[-1] for w in windows]) if len(windows) else np.zeros((0, det.n_context))
    if not det.n_context:
        context = None
    report = {"machine": machine(), "windows": int(len(windows)), "models": {}, "windows_timed": {}}
    t_rt = time_per_window(lambda w, c=None: det.predict_proba(w, context=c), windows, context=context)
    report["models"]["runtime"] = latency_stats(t_rt)
    report["models"]["runtime_streaming"] = latency_stats(stream_latency(det, windows))
    for name, fn in (others or {}).items():
        n = min(int((others_windows or {}).get(name, len(windows))), len(windows))
        report["windows_timed"][name] = n
        try:
            report["models"][name] = latency_stats(time_per_window(fn, windows[:n],
                                                                   context=None if context is None else context[:n]))
        except Exception as exc:  # a model that cannot run here is reported, the rest go on
            report["models"][name] = {"error": f"{type(exc).__name__}: {exc}"}
    if labels is not None:
        pred = det.predict(windows, context=context)
        report["by_class_ms"] = {"runtime": latency_by_class(t_rt, np.asarray(labels), pred, det.n_classes)}
    ref = report["models"].get("reference", {})
    if "p50_ms" in ref:
        rt = report["models"]["runtime_streaming"]["p50_ms"]
        report["speedup_p50_reference_over_runtime_streaming"] = ref["p50_ms"] / rt
        report["speedup_p50_reference_over_runtime"] = ref["p50_ms"] / report["models"]["runtime"]["p50_ms"]
    s = det.summary()
    report["cost"] = {"n_parameters": s.get("n_parameters"), "file_bytes": s.get("file_bytes"),
                      "flops_per_window": det.flops_per_window(), "hidden_size": s.get("hidden_size"),
                      "n_trees": s.get("n_trees"), "n_tree_nodes": s.get("n_tree_nodes")}
    return report


def latency_table(report: dict) -> str:
    rows = ["| path | mean (ms) | p50 (ms) | p99 (ms) | min (ms) | max (ms) | std (ms) | s per 1000 windows |",
            "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for name, s in report["models"].items():
        if "error" in s:
            rows.append(f"| {name} | {s['error']} | | | | | | |")
            continue
        rows.append(f"| {name} | {s['mean_ms']:.4f} | {s['p50_ms']:.4f} | {s['p99_ms']:.4f} | {s['min_ms']:.4f} | "
                    f"{s['max_ms']:.4f} | {s['std_ms']:.4f} | {s['s_per_1000_windows']:.4f} |")
    m = report["machine"]
    c = report["cost"]
    head = [f"# Per-window latency ({report['windows']} windows, one thread)", "",
            f"Machine: {m.get('cpu', m.get('processor', ''))} ({m['machine']}, {m['cpu_count']} CPUs), "
            f"Python {m['python']}, numpy {m['numpy']}.", "",
            "`runtime` is the numpy-only detector called on one window; `runtime_streaming` is its "
            "`update(sample)` on a live stream (what runs on the vehicle); `reference` is torch + "
            "scikit-learn per window, as the thesis measured (Tables 3.9, 3.10)."
            + ("" if not report.get("windows_timed") else " Timed on fewer windows: " + ", ".join(
                f"{k} {v}" for k, v in report["windows_timed"].items() if v < report["windows"]) + "."), ""]
    tail = ["", f"Model: {c['n_parameters']} parameters, {c['file_bytes']} bytes (detector.npz), "
                f"{c['flops_per_window']} floating-point operations per window."]
    if "speedup_p50_reference_over_runtime_streaming" in report:
        tail.append(f"Speed-up of the runtime over the reference path (p50): "
                    f"{report['speedup_p50_reference_over_runtime_streaming']:.1f}x streaming, "
                    f"{report['speedup_p50_reference_over_runtime']:.1f}x batch-of-one.")
    return "\n".join(head + rows + tail) + "\n"
