"""`make bench`: the speed and size numbers, each against its target below, measured in one run.

- simulator: simulated seconds per wall second, the default dataset's wall time (target < 60 s);
  the soak's long healthy flights: flight hours per wall minute (target 10 h in 60 s);
- runtime: per-window streaming latency of the exported detector, single thread (target p50
  <= 50 us, >= 10x faster than the torch + sklearn reference path timed in the same run);
- scoring a one-hour flight log in batch (target < 1 s): a log of simulated healthy flights and a
  log of Gaussian noise (the forest's worst case), on one process and on all CPUs; detector.npz
  size (target < 5 MB);
- the live monitor on the simulated autopilot over UDP (bench/monitor.py): receipt-to-verdict
  latency p50 / p99, CPU share of one core at 50 Hz, memory, the alarm time against offline
  scoring of the same flight (target: within one sample).

The detector is the pipeline's (models/detector.npz, after `make run`) and, for comparison,
smaller LSTMs trained briefly here on the same windows (timing depends on the architecture, not
on how well it was trained). Numbers are printed, not asserted.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import platform  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from pipeline.common.params import block, load_params  # noqa: E402
from pipeline.evaluation.alarm import alarm_block  # noqa: E402
from pipeline.evaluation.profiling import latency_stats, machine, stream_latency, time_per_window  # noqa: E402
from pipeline.sim.dataset import simulate_dataset  # noqa: E402


def bench_simulator() -> dict:
    params = load_params()
    sim, airframes = block(params, "simulate"), block(params, "airframes")
    t0 = time.perf_counter()
    results = simulate_dataset(sim, airframes, progress=False)
    wall = time.perf_counter() - t0
    flown = float(sum(r.t_s[-1] for r in results))
    one = time.perf_counter()
    single = simulate_dataset(sim, airframes, flights=1, progress=False)
    wall1 = time.perf_counter() - one
    return {"default_dataset_flights": len(results), "default_dataset_wall_s": round(wall, 2),
            "default_dataset_simulated_s": round(flown, 1), "batched_sim_s_per_wall_s": round(flown / wall, 1),
            "single_flight_sim_s_per_wall_s": round(float(single[0].t_s[-1]) / wall1, 1)}


def bench_soak(hours: float | None = None) -> dict:
    """The soak's long healthy flights (params ``soak``; ``hours`` of them, default the params'):
    healthy flight hours simulated per wall minute, with the parallel block of params and the
    stage's ``soak.batches`` (target: 10 h in 60 s). The rate grows with the number of flights
    integrated together (the cost per step is mostly fixed), so a shorter soak here would
    understate it."""
    from pipeline.common.parallel import ParallelConfig
    from pipeline.soak.flights import soak_simulate_params

    params = load_params()
    soak = block(params, "soak")
    sim, n = soak_simulate_params(block(params, "simulate"), {**soak, "hours": hours or soak["hours"]})
    t0 = time.perf_counter()
    results = simulate_dataset(sim, block(params, "airframes"), flights=n, seed=int(block(params, "soak")["seed"]),
                               fault_motor=0, progress=False,
                               parallel=ParallelConfig.from_params(block(params, "parallel")),
                               batches=int(soak.get("batches", 2)))
    wall = time.perf_counter() - t0
    flown_h = float(sum(r.t_s[-1] for r in results)) / 3600.0
    return {"flights": len(results), "simulated_h": round(flown_h, 2), "wall_s": round(wall, 1),
            "hours_per_wall_minute": round(60.0 * flown_h / wall, 2)}


SIGNAL_COLUMNS = ["roll_rate", "pitch_rate", "yaw_rate", "roll_rate_sp", "pitch_rate_sp", "yaw_rate_sp"]


def _write_hour(path: Path, sig: np.ndarray) -> None:
    import pandas as pd

    n = 3600 * 50
    sig = np.resize(sig, (n, 6))
    pd.DataFrame({"t": np.arange(n) / 50.0, **{c: sig[:, i] for i, c in enumerate(SIGNAL_COLUMNS)}}).to_csv(
        path, index=False)


def _hour_log_noise(det, path: Path) -> None:
    """A one-hour CSV log (50 Hz) of Gaussian samples with the training statistics: the forest's
    worst case (no window is clear-cut, so none settles early)."""
    rng = np.random.default_rng(0)
    _write_hour(path, rng.standard_normal((3600 * 50, 6)) * det.norm_std + det.norm_mean)


def _hour_log_flights(path: Path) -> None:
    """A one-hour CSV log (50 Hz): the airborne parts of 12 simulated healthy flights of the
    default params (hover, waypoints, yaw turns, wind), one after the other, repeated."""
    params = load_params()
    res = simulate_dataset(block(params, "simulate"), block(params, "airframes"), flights=12, fault_motor=0,
                           seed=99, progress=False)
    parts = [np.hstack([r.rates_rad_s, r.rates_sp_rad_s])[r.t_s >= r.liftoff_s] for r in res]
    _write_hour(path, np.vstack(parts).astype(np.float64))


def bench_detector(npz: Path, windows: np.ndarray, reference=None, label: str = "",
                   context: np.ndarray | None = None) -> dict:
    """Latencies and one-hour scoring times of one detector file; ``reference(w, c)`` the torch +
    sklearn path; ``context``: the windows' flight context (for a detector that reads one)."""
    from hexfdi_runtime import Detector
    from pipeline.ops.scoring import score_paths

    det = Detector.load(npz)
    context = context if det.n_context else None
    out = {"detector": label or str(npz), "hidden_size": det.hidden_size, "trees": det.n_trees,
           "tree_nodes": det.n_tree_nodes, "file_mb": round(npz.stat().st_size / 2**20, 3),
           "flops_per_window": det.flops_per_window()}
    st = latency_stats(stream_latency(det, windows))
    out["runtime_streaming_p50_us"] = round(st["p50_ms"] * 1e3, 1)
    out["runtime_streaming_p99_us"] = round(st["p99_ms"] * 1e3, 1)
    b1 = latency_stats(time_per_window(lambda w, c=None: det.predict_proba(w, context=c), windows, context=context))
    out["runtime_batch_of_one_p50_us"] = round(b1["p50_ms"] * 1e3, 1)
    if reference is not None:
        ref = latency_stats(time_per_window(reference, windows, context=context))
        out["reference_p50_us"] = round(ref["p50_ms"] * 1e3, 1)
        out["speedup_p50_streaming"] = round(ref["p50_ms"] / st["p50_ms"], 1)
    with tempfile.TemporaryDirectory() as tmp:
        for name, write in (("flights", _hour_log_flights), ("noise", lambda p: _hour_log_noise(det, p))):
            log = Path(tmp) / f"hour_{name}.csv"
            write(log)
            for workers in (1, None):
                best = float("inf")
                for _ in range(2):
                    t0 = time.perf_counter()
                    rep = score_paths(npz, [log], workers=workers)
                    best = min(best, time.perf_counter() - t0)
                key = f"score_one_hour_{name}_log_s_{'1_process' if workers == 1 else 'all_cpus'}"
                out[key] = round(best, 2)
            out[f"score_one_hour_{name}_windows"] = rep["flights"][0]["windows"]
            out[f"score_one_hour_{name}_read_and_score_s_in_report"] = round(rep["seconds"], 2)
    return out


def small_detectors(hidden_sizes=(256, 64), n_train: int = 20000) -> list[tuple[int, Path, object]]:
    """Quickly trained detectors of other LSTM sizes on the pipeline's windows (for timing)."""
    import torch

    from pipeline.common.io import read_json
    from pipeline.models.export import export_detector
    from pipeline.models.hybrid import LstmForestDetector
    from pipeline.models.lstm import LstmForecaster
    from pipeline.prep.windowing import Normalizer

    torch.set_num_threads(1)
    d = np.load("data/processed/train_aug.npz")
    info = read_json("data/processed/norm.json")
    norm = Normalizer.from_dict(info)
    rng = np.random.default_rng(0)
    idx = rng.choice(len(d["y"]), size=min(n_train, len(d["y"])), replace=False)
    X, Xn, y = d["X"][idx], d["X_next"][idx], d["y"][idx]
    out = []
    tmp = Path(tempfile.mkdtemp(prefix="hexfdi-bench-"))
    for H in hidden_sizes:
        f = LstmForecaster(hidden_size=H, max_epochs=1, batch_size=256, lr=2e-3).fit(X, Xn, progress=False)
        det = LstmForestDetector(f, n_estimators=20, seed=0).fit(X, y)
        path = tmp / f"detector_h{H}.npz"
        export_detector(det, norm, int(info["P"]), "bench", int(info["n_classes"]) - 1, path,
                        alarm=alarm_block(load_params()))   # the shipped rule: scan timings depend on its floor
        out.append((H, path, det))
    return out


def main() -> None:
    m = machine()
    print(f"machine: {m.get('cpu', m['processor'])} ({m['machine']}, {m['cpu_count']} CPUs), python {m['python']}, "
          f"numpy {m['numpy']}")
    for k, v in bench_simulator().items():
        print(f"simulator.{k}: {v}")
    for k, v in bench_soak().items():
        print(f"soak_flights.{k}: {v}")
    npz = Path("models/detector.npz")
    if not npz.exists():
        print("detector: models/detector.npz not found; run `make run` first for the detector benchmarks")
        return
    import torch

    from pipeline.common.io import read_json
    from pipeline.models.hybrid import LstmForestDetector
    from pipeline.models.lstm import LstmForecaster
    from pipeline.prep.windowing import Normalizer

    torch.set_num_threads(1)
    s = np.load("models/profile_windows.npz")
    windows = s["windows"][:1000]
    context = s["context"][:1000] if "context" in s.files else None
    norm = Normalizer.from_dict(read_json("data/processed/norm.json"))
    ref = LstmForestDetector.load("models/detector", LstmForecaster.load("models/forecaster"))
    ref.forest_.n_jobs = 1
    H = read_json("models/forecaster/forecaster.json")["params"]["hidden_size"]
    rows = [bench_detector(npz, windows, lambda w, c=None: ref.predict_proba(norm.transform(w), c),
                           f"pipeline (H={H})", context=context)]
    for H, path, det in small_detectors():
        det.forest_.n_jobs = 1
        rows.append(bench_detector(path, windows, lambda w, c=None, det=det: det.predict_proba(norm.transform(w)),
                                   f"bench-trained H={H}"))
    for r in rows:
        name = r.pop("detector")
        for k, v in r.items():
            print(f"detector[{name}].{k}: {v}")
    sys.stdout.flush()
    from bench.monitor import bench_monitor

    for k, v in bench_monitor(npz).items():
        print(f"monitor.{k}: {v}")
    sys.stdout.flush()


if __name__ == "__main__":
    main()
