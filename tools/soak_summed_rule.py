"""The soak's hours under a summed-probability alarm rule (docs/recovery.md, "The numbers").

The shipped rule latches after k windows in a row naming one motor at probability >= a floor.
A rule that weighs the evidence latches once a run of windows naming one motor at probability
>= ``p_min`` has a summed probability >= ``S``: sooner when each window is sure. This tool scans
the soak's simulated healthy flights (``data/soak/flights.parquet`` from stage simulate_soak)
with the shipped detector (exact probabilities, the file's start-up hold) and prints, for a grid
of (p_min, S), the alarm events the summed rule raises there (every one is false), beside the
shipped rule's.

    python tools/soak_summed_rule.py [--detector models/detector.npz] [--flights data/soak/flights.parquet]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

P_MIN = (0.5, 0.6, 0.7)
SUMS = (2.5, 3.0, 3.5, 4.0)


def summed_rule_events(cls: np.ndarray, prob: np.ndarray, p_min: float, total: float, first_window: int = 0) -> np.ndarray:
    """The windows (indices) where the summed-probability rule raises an alarm event: a run of
    consecutive windows naming one motor (cls > 0) at probability >= ``p_min`` whose summed
    probability first reaches ``total``; one event per run (a new run can raise another).
    Windows before ``first_window`` name no motor (the start-up hold). The runs are the shipped
    rule's (:func:`hexfdi_runtime.alarm_runs`). cls, prob: (n,)."""
    from hexfdi_runtime import alarm_runs

    prob = np.asarray(prob, float)
    run, _ = alarm_runs(cls, prob, 1, p_min, first_window)
    start = run == 1
    if not start.any():
        return np.zeros(0, np.int64)
    p = np.where(run > 0, prob, 0.0)
    cum = np.cumsum(p)
    run_id = np.maximum(np.cumsum(start) - 1, 0)
    within = cum - (cum - p)[start][run_id]            # the run's sum up to each window
    hit = np.flatnonzero((run > 0) & (within >= total - 1e-12))
    first_of_run = np.ones(len(hit), bool)
    first_of_run[1:] = run_id[hit[1:]] != run_id[hit[:-1]]
    return hit[first_of_run]


def main(argv: list[str] | None = None) -> int:
    import pandas as pd

    from hexfdi_runtime import Detector, alarm_runs
    from pipeline.soak.scoring import run_events, scan_flights
    from pipeline.sources.table import SIGNALS

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--detector", default="models/detector.npz")
    ap.add_argument("--flights", default="data/soak/flights.parquet")
    a = ap.parse_args(argv)
    det = Detector.load(a.detector, streaming=False)
    table = pd.read_parquet(a.flights)
    sequences = [g.sort_values("t")[SIGNALS].to_numpy(np.float64) for _, g in table.groupby("flight_id", sort=False)]
    scans = [(s.cls, s.probability) for s in
             scan_flights(det, [x for x in sequences if len(x) > det.P], workers=2, exact_probability=True)]
    first = det.startup_steps - det.P
    k, floor = int(det.alarm_config["k"]), float(det.alarm_config["min_probability"])
    hours = sum(len(c) for c, _ in scans) / 50.0 / 3600.0
    shipped = sum(len(run_events(alarm_runs(c, p, k, floor, first)[0], k)[0]) for c, p in scans)
    print(f"{len(scans)} healthy flights, {hours:.2f} h; the shipped rule (k {k}, p >= {floor:g}): {shipped} events")
    for p_min in P_MIN:
        counts = [sum(len(summed_rule_events(c, p, p_min, s, first)) for c, p in scans) for s in SUMS]
        print(f"p >= {p_min:g}: " + ", ".join(f"sum >= {s:g}: {n} events" for s, n in zip(SUMS, counts)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
