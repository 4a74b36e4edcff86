"""`make bench`: simulator speed (simulated seconds per wall second, default dataset time)."""

from __future__ import annotations

import platform
import time

import numpy as np

from pipeline.params import block, load_params
from pipeline.sim.dataset import simulate_dataset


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
    return {
        "default_dataset_flights": len(results),
        "default_dataset_wall_s": round(wall, 2),
        "default_dataset_simulated_s": round(flown, 1),
        "batched_sim_s_per_wall_s": round(flown / wall, 1),
        "single_flight_sim_s_per_wall_s": round(float(single[0].t_s[-1]) / wall1, 1),
    }


def main() -> None:
    print(f"machine: {platform.machine()} {platform.processor() or ''} python {platform.python_version()} "
          f"numpy {np.__version__}")
    for k, v in bench_simulator().items():
        print(f"simulator.{k}: {v}")


if __name__ == "__main__":
    main()
